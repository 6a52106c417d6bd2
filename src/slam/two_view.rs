//! ORB-SLAM2's monocular initializer (`Initializer.cc`): from the matches between two views it
//! estimates a homography (normalised DLT) and a fundamental matrix (normalised 8-point with
//! rank-2 enforcement) by RANSAC over the same 200 sets of 8 matches, scores both with
//! symmetric transfer errors under χ² thresholds, picks the homography when
//! `R_H = S_H / (S_H + S_F) > 0.40`, and recovers the relative motion `(R₂₁, t₂₁)` with
//! triangulated points: Faugeras' 8 hypotheses for the homography, the 4 decompositions of
//! `E = Kᵀ F K` for the fundamental matrix, each checked by triangulation (`CheckRT`).
//!
//! Conventions: `x₂ ≃ H₂₁ x₁`, `x₂ᵀ F₂₁ x₁ = 0`, and the motion maps camera-1 coordinates to
//! camera-2 coordinates, `p₂ = R₂₁ p₁ + t₂₁` with `‖t₂₁‖ = 1`. Points are in camera-1 coordinates.
//! As in ORB-SLAM2 every keypoint gets the same measurement σ (default 1 px); the octave is not
//! used by the initializer.

use nalgebra::{DMatrix, Matrix3, Vector2, Vector3};
use thiserror::Error;

use crate::geometry::PinholeCamera;
use crate::rng::SeededRng;
use crate::slam::triangulation::{
    is_positive, null_vector, parallax_cosine, projection_matrix, triangulate,
};

/// χ² (2 dof, 95 %) threshold for the homography transfer errors and the fundamental score.
pub const CHI2_TWO_DOF: f64 = 5.991;
/// χ² (1 dof, 95 %) threshold for the point-to-epipolar-line distances.
pub const CHI2_ONE_DOF: f64 = 3.841;
/// Points with a parallax cosine at or above this are "at infinity" (ORB-SLAM2's 0.99998).
pub const INFINITY_PARALLAX_COSINE: f64 = 0.99998;
/// Minimal set size of both models (8 matches).
pub const MINIMAL_SET: usize = 8;
/// Maximum number of inlier refits of a model when [`TwoViewOptions::refit_inliers`] is on.
pub const MAX_REFITS: usize = 10;

/// The tuning of [`initialize`]; the defaults are ORB-SLAM2's.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewOptions {
    /// Measurement standard deviation in pixels (ORB-SLAM2: 1.0).
    pub sigma: f64,
    /// Number of RANSAC sets of 8 matches (ORB-SLAM2's `mMaxIterations` = 200).
    pub max_iterations: usize,
    /// Minimum parallax in degrees of the reconstruction (ORB-SLAM2: 1.0).
    pub min_parallax_deg: f64,
    /// Minimum number of triangulated points (ORB-SLAM2: 50).
    pub min_triangulated: usize,
    /// The homography is chosen when `S_H / (S_H + S_F)` exceeds this (ORB-SLAM2: 0.40).
    pub homography_score_ratio: f64,
    /// After the RANSAC, re-estimate the best model from all its inliers and keep the refit while
    /// it scores higher (at most [`MAX_REFITS`] times). ORB-SLAM2 does not do this (`false`
    /// reproduces it); with σ ≈ 1 px noise the minimal-set models are too coarse for its
    /// 90 %-of-inliers triangulation rule, and the refit makes initialisation succeed reliably.
    pub refit_inliers: bool,
    /// Run the homography and fundamental RANSACs on two threads (`rayon::join`). The sets
    /// are drawn before, so the result is identical to the sequential run.
    pub parallel: bool,
}

impl Default for TwoViewOptions {
    fn default() -> Self {
        Self {
            sigma: 1.0,
            max_iterations: 200,
            min_parallax_deg: 1.0,
            min_triangulated: 50,
            homography_score_ratio: 0.40,
            refit_inliers: false,
            parallel: true,
        }
    }
}

/// Which model the initializer reconstructed the motion from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TwoViewModel {
    /// The homography (planar or low-parallax scene).
    Homography,
    /// The fundamental matrix (general scene).
    Fundamental,
}

/// A successful two-view initialisation.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewReconstruction {
    /// The model the motion was recovered from.
    pub model: TwoViewModel,
    /// `R₂₁`: rotation from camera-1 to camera-2 coordinates.
    pub rotation: Matrix3<f64>,
    /// `t₂₁`, unit norm.
    pub translation: Vector3<f64>,
    /// Per keypoint of view 1: its triangulated point in camera-1 coordinates when it is
    /// matched, passed every check and has enough parallax; `None` otherwise.
    pub points: Vec<Option<Vector3<f64>>>,
    /// Per keypoint of view 1: `points[i].is_some()` (ORB-SLAM2's `vbTriangulated`).
    pub triangulated: Vec<bool>,
    /// The best homography RANSAC score `S_H`.
    pub score_homography: f64,
    /// The best fundamental RANSAC score `S_F`.
    pub score_fundamental: f64,
    /// The parallax (degrees) of the 50th most-parallax good point of the chosen hypothesis.
    pub parallax_deg: f64,
    /// Points of the chosen hypothesis that passed the checks, parallax ignored (`nGood`).
    pub good_points: usize,
}

/// Why two-view initialisation failed (ORB-SLAM2 returns `false` in all these cases).
#[derive(Clone, Debug, PartialEq, Error)]
pub enum TwoViewError {
    /// Fewer matches than the minimal set.
    #[error("two-view initialisation needs at least {needed} matches, got {found}")]
    TooFewMatches {
        /// Matches given.
        found: usize,
        /// Matches needed.
        needed: usize,
    },
    /// The match list is not one entry per keypoint of view 1.
    #[error("the match list has {matches} entries but view 1 has {keypoints} keypoints")]
    MatchListLength {
        /// Entries in the match list.
        matches: usize,
        /// Keypoints of view 1.
        keypoints: usize,
    },
    /// A match points past the keypoints of view 2.
    #[error("keypoint {index1} of view 1 is matched to keypoint {index2} of view 2, which has only {len2}")]
    MatchOutOfRange {
        /// Keypoint of view 1.
        index1: usize,
        /// The out-of-range keypoint index of view 2.
        index2: usize,
        /// Keypoints of view 2.
        len2: usize,
    },
    /// A keypoint coordinate is NaN or infinite.
    #[error("keypoint {index} of view {view} has a non-finite coordinate")]
    NonFiniteKeypoint {
        /// View (1 or 2).
        view: u8,
        /// Keypoint index.
        index: usize,
    },
    /// The keypoints of a view all coincide (or the camera is invalid), so they cannot be
    /// normalised.
    #[error("the keypoints of view {view} have no spread; they cannot be normalised")]
    DegenerateKeypoints {
        /// View (1 or 2).
        view: u8,
    },
    /// No sampled set gave a usable model.
    #[error("no {model:?} model could be estimated from the sampled sets")]
    NoModel {
        /// The model.
        model: TwoViewModel,
    },
    /// The homography's singular values are (nearly) repeated, so Faugeras' decomposition is
    /// undefined (`d₁/d₂` or `d₂/d₃` < 1.00001).
    #[error("the homography has (nearly) repeated singular values; its motion is undefined")]
    RepeatedSingularValues,
    /// No motion hypothesis is a clear winner with enough good points.
    #[error("{model:?}: no clear motion hypothesis (best {best} good points, second {second}, needed {needed})")]
    NoClearWinner {
        /// The model.
        model: TwoViewModel,
        /// Good points of the best hypothesis.
        best: usize,
        /// Good points of the runner-up.
        second: usize,
        /// Good points needed.
        needed: usize,
    },
    /// The best hypothesis has too little parallax.
    #[error("{model:?}: parallax {parallax_deg:.3}° is below the minimum {min_deg:.3}°")]
    LowParallax {
        /// The model.
        model: TwoViewModel,
        /// Parallax of the best hypothesis, degrees.
        parallax_deg: f64,
        /// Minimum parallax, degrees.
        min_deg: f64,
    },
}

/// A model's RANSAC result: the matrix, its score and per-match inlier flags.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelEstimate {
    /// `H₂₁` or `F₂₁` in pixel coordinates.
    pub matrix: Matrix3<f64>,
    /// Sum over the matches of `(threshold − χ²)` for the transfer errors under threshold.
    pub score: f64,
    /// Per match (in the order of the match pairs): inlier of this model.
    pub inliers: Vec<bool>,
}

/// The result of checking one motion hypothesis by triangulation (ORB-SLAM2's `CheckRT`).
#[derive(Clone, Debug, PartialEq)]
pub struct MotionCheck {
    /// Points passing cheirality and reprojection checks (`nGood`), parallax ignored.
    pub good: usize,
    /// Parallax (degrees) of the 50th largest-parallax good point (0 when there is none).
    pub parallax_deg: f64,
    /// Per keypoint of view 1: triangulated point (camera 1) of every good point.
    pub points: Vec<Option<Vector3<f64>>>,
    /// Per keypoint of view 1: good and with parallax cosine below 0.99998.
    pub triangulated: Vec<bool>,
}

/// ORB-SLAM2's monocular initialisation between view 1 (reference) and view 2 (current).
///
/// `keypoints1`/`keypoints2` are undistorted pixel positions; `matches12[i]` is the keypoint
/// of view 2 matched to keypoint `i` of view 1. The 200 sets of 8 matches are drawn from `rng`
/// before the two RANSACs run, so the result depends only on the inputs and the RNG state.
pub fn initialize(
    camera: &PinholeCamera,
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    matches12: &[Option<usize>],
    options: &TwoViewOptions,
    rng: &mut SeededRng,
) -> Result<TwoViewReconstruction, TwoViewError> {
    let pairs = validate_matches(keypoints1, keypoints2, matches12)?;
    let all: Vec<usize> = (0..pairs.len()).collect();
    let sets: Vec<Vec<usize>> = (0..options.max_iterations)
        .map(|_| rng.draw_set(&all, MINIMAL_SET))
        .collect();
    let (sigma, refit) = (options.sigma, options.refit_inliers);
    let run_h = || find_homography(keypoints1, keypoints2, &pairs, &sets, sigma, refit);
    let run_f = || find_fundamental(keypoints1, keypoints2, &pairs, &sets, sigma, refit);
    let (homography, fundamental) = if options.parallel {
        rayon::join(run_h, run_f)
    } else {
        (run_h(), run_f())
    };
    let homography = homography?;
    let fundamental = fundamental?;
    let score_homography = homography.score;
    let score_fundamental = fundamental.score;
    let total = score_homography + score_fundamental;
    let ratio = if total > 0.0 {
        score_homography / total
    } else {
        0.0
    };
    let k = camera.matrix();
    let (model, motion) = if ratio > options.homography_score_ratio {
        let motion =
            reconstruct_homography(&homography, &k, keypoints1, keypoints2, &pairs, options)?;
        (TwoViewModel::Homography, motion)
    } else {
        let motion =
            reconstruct_fundamental(&fundamental, &k, keypoints1, keypoints2, &pairs, options)?;
        (TwoViewModel::Fundamental, motion)
    };
    let (rotation, translation, check) = motion;
    let points = check
        .points
        .iter()
        .zip(&check.triangulated)
        .map(|(p, &ok)| if ok { *p } else { None })
        .collect();
    Ok(TwoViewReconstruction {
        model,
        rotation,
        translation,
        points,
        triangulated: check.triangulated,
        score_homography,
        score_fundamental,
        parallax_deg: check.parallax_deg,
        good_points: check.good,
    })
}

/// The valid matches as `(index1, index2)` pairs, or the first problem found.
fn validate_matches(
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    matches12: &[Option<usize>],
) -> Result<Vec<(usize, usize)>, TwoViewError> {
    if matches12.len() != keypoints1.len() {
        return Err(TwoViewError::MatchListLength {
            matches: matches12.len(),
            keypoints: keypoints1.len(),
        });
    }
    for (view, keypoints) in [(1u8, keypoints1), (2u8, keypoints2)] {
        if let Some(index) = keypoints
            .iter()
            .position(|p| !(p.x.is_finite() && p.y.is_finite()))
        {
            return Err(TwoViewError::NonFiniteKeypoint { view, index });
        }
    }
    let mut pairs = Vec::new();
    for (index1, m) in matches12.iter().enumerate() {
        if let Some(index2) = *m {
            if index2 >= keypoints2.len() {
                return Err(TwoViewError::MatchOutOfRange {
                    index1,
                    index2,
                    len2: keypoints2.len(),
                });
            }
            pairs.push((index1, index2));
        }
    }
    if pairs.len() < MINIMAL_SET {
        return Err(TwoViewError::TooFewMatches {
            found: pairs.len(),
            needed: MINIMAL_SET,
        });
    }
    Ok(pairs)
}

/// ORB-SLAM2's `Normalize`: translate to zero mean and scale each axis to unit mean absolute
/// deviation. Returns the normalised points and the transform `T` (`x̂ = T x`).
pub fn normalize_points(points: &[Vector2<f64>]) -> Option<(Vec<Vector2<f64>>, Matrix3<f64>)> {
    if points.is_empty() {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector2::zeros(), |acc, p| acc + p) / n;
    let deviation = points
        .iter()
        .fold(Vector2::zeros(), |acc: Vector2<f64>, p| {
            acc + (p - mean).abs()
        })
        / n;
    if !(deviation.x > 0.0 && deviation.y > 0.0) {
        return None;
    }
    let scale = Vector2::new(1.0 / deviation.x, 1.0 / deviation.y);
    let normalized = points
        .iter()
        .map(|p| (p - mean).component_mul(&scale))
        .collect();
    let t = Matrix3::new(
        scale.x,
        0.0,
        -mean.x * scale.x,
        0.0,
        scale.y,
        -mean.y * scale.y,
        0.0,
        0.0,
        1.0,
    );
    Some((normalized, t))
}

/// DLT homography `H₂₁` from at least 4 correspondences (ORB-SLAM2's `ComputeH21`).
pub fn compute_h21(points1: &[Vector2<f64>], points2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = points1.len().min(points2.len());
    let mut a = DMatrix::zeros(2 * n, 9);
    for (i, (p1, p2)) in points1.iter().zip(points2).enumerate() {
        let (u1, v1, u2, v2) = (p1.x, p1.y, p2.x, p2.y);
        let row0 = [0.0, 0.0, 0.0, -u1, -v1, -1.0, v2 * u1, v2 * v1, v2];
        let row1 = [u1, v1, 1.0, 0.0, 0.0, 0.0, -u2 * u1, -u2 * v1, -u2];
        for j in 0..9 {
            a[(2 * i, j)] = row0[j];
            a[(2 * i + 1, j)] = row1[j];
        }
    }
    let h = null_vector(&a)?;
    Some(Matrix3::from_row_slice(h.as_slice()))
}

/// 8-point fundamental matrix `F₂₁` with rank 2 enforced (ORB-SLAM2's `ComputeF21`).
pub fn compute_f21(points1: &[Vector2<f64>], points2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let n = points1.len().min(points2.len());
    let mut a = DMatrix::zeros(n, 9);
    for (i, (p1, p2)) in points1.iter().zip(points2).enumerate() {
        let (u1, v1, u2, v2) = (p1.x, p1.y, p2.x, p2.y);
        let row = [u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, 1.0];
        for (j, value) in row.iter().enumerate() {
            a[(i, j)] = *value;
        }
    }
    let f = null_vector(&a)?;
    let f_pre = Matrix3::from_row_slice(f.as_slice());
    let svd = f_pre.try_svd(true, true, f64::EPSILON, 1000)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut w = svd.singular_values;
    w[2] = 0.0;
    Some(u * Matrix3::from_diagonal(&w) * v_t)
}

/// The homography score (ORB-SLAM2's `CheckHomography`): for each match the χ² of the transfer
/// error in both images; each one under 5.991 adds `5.991 − χ²`; inliers pass both.
pub fn check_homography(
    h21: &Matrix3<f64>,
    h12: &Matrix3<f64>,
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    pairs: &[(usize, usize)],
    sigma: f64,
) -> (f64, Vec<bool>) {
    let inv_sigma2 = 1.0 / (sigma * sigma);
    let mut score = 0.0;
    let mut inliers = vec![false; pairs.len()];
    for (flag, &(i1, i2)) in inliers.iter_mut().zip(pairs) {
        let (p1, p2) = (keypoints1[i1], keypoints2[i2]);
        let mut inlier = true;
        for (from, to, h) in [(&p2, &p1, h12), (&p1, &p2, h21)] {
            let w = 1.0 / (h[(2, 0)] * from.x + h[(2, 1)] * from.y + h[(2, 2)]);
            let u = (h[(0, 0)] * from.x + h[(0, 1)] * from.y + h[(0, 2)]) * w;
            let v = (h[(1, 0)] * from.x + h[(1, 1)] * from.y + h[(1, 2)]) * w;
            let chi2 = ((to.x - u).powi(2) + (to.y - v).powi(2)) * inv_sigma2;
            if chi2 > CHI2_TWO_DOF || chi2.is_nan() {
                inlier = false;
            } else {
                score += CHI2_TWO_DOF - chi2;
            }
        }
        *flag = inlier;
    }
    (score, inliers)
}

/// The fundamental score (ORB-SLAM2's `CheckFundamental`): for each match the χ² of the
/// distances to the epipolar lines in both images; inliers are under 3.841 in both, and each
/// distance under 3.841 adds `5.991 − χ²`.
pub fn check_fundamental(
    f21: &Matrix3<f64>,
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    pairs: &[(usize, usize)],
    sigma: f64,
) -> (f64, Vec<bool>) {
    let inv_sigma2 = 1.0 / (sigma * sigma);
    let mut score = 0.0;
    let mut inliers = vec![false; pairs.len()];
    for (flag, &(i1, i2)) in inliers.iter_mut().zip(pairs) {
        let (p1, p2) = (keypoints1[i1], keypoints2[i2]);
        let x1 = Vector3::new(p1.x, p1.y, 1.0);
        let x2 = Vector3::new(p2.x, p2.y, 1.0);
        // Line in image 2 (F x₁), then line in image 1 (Fᵀ x₂).
        let line2 = f21 * x1;
        let line1 = f21.transpose() * x2;
        let mut inlier = true;
        for (line, point) in [(line2, x2), (line1, x1)] {
            let num = line.dot(&point);
            let chi2 = num * num / (line.x * line.x + line.y * line.y) * inv_sigma2;
            if chi2 > CHI2_ONE_DOF || chi2.is_nan() {
                inlier = false;
            } else {
                score += CHI2_TWO_DOF - chi2;
            }
        }
        *flag = inlier;
    }
    (score, inliers)
}

/// Normalised points of both views and their transforms, or the view that cannot be normalised.
type Normalized = (
    Vec<Vector2<f64>>,
    Matrix3<f64>,
    Vec<Vector2<f64>>,
    Matrix3<f64>,
);

fn normalize_both(
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
) -> Result<Normalized, TwoViewError> {
    let (n1, t1) =
        normalize_points(keypoints1).ok_or(TwoViewError::DegenerateKeypoints { view: 1 })?;
    let (n2, t2) =
        normalize_points(keypoints2).ok_or(TwoViewError::DegenerateKeypoints { view: 2 })?;
    Ok((n1, t1, n2, t2))
}

/// Gathers the normalised points of one set of match indices.
fn set_points(
    set: &[usize],
    pairs: &[(usize, usize)],
    n1: &[Vector2<f64>],
    n2: &[Vector2<f64>],
) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    set.iter()
        .map(|&m| (n1[pairs[m].0], n2[pairs[m].1]))
        .unzip()
}

/// ORB-SLAM2's `FindHomography`: the best-scoring homography over the given sets of matches
/// (indices into `pairs`), optionally refitted from its inliers.
pub fn find_homography(
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    pairs: &[(usize, usize)],
    sets: &[Vec<usize>],
    sigma: f64,
    refit_inliers: bool,
) -> Result<ModelEstimate, TwoViewError> {
    let (n1, t1, n2, t2) = normalize_both(keypoints1, keypoints2)?;
    let t2_inv = t2
        .try_inverse()
        .ok_or(TwoViewError::DegenerateKeypoints { view: 2 })?;
    let estimate = |set: &[usize]| {
        let (s1, s2) = set_points(set, pairs, &n1, &n2);
        let h21 = t2_inv * compute_h21(&s1, &s2)? * t1;
        let h12 = h21.try_inverse()?;
        let (score, inliers) = check_homography(&h21, &h12, keypoints1, keypoints2, pairs, sigma);
        Some(ModelEstimate {
            matrix: h21,
            score,
            inliers,
        })
    };
    let best = ransac_best(sets, refit_inliers, estimate);
    best.ok_or(TwoViewError::NoModel {
        model: TwoViewModel::Homography,
    })
}

/// The best-scoring model over `sets` (first one wins ties, as ORB-SLAM2's `>`), then, when
/// `refit_inliers`, refits from its inliers while the score improves.
fn ransac_best(
    sets: &[Vec<usize>],
    refit_inliers: bool,
    estimate: impl Fn(&[usize]) -> Option<ModelEstimate>,
) -> Option<ModelEstimate> {
    let mut best: Option<ModelEstimate> = None;
    for set in sets {
        let Some(candidate) = estimate(set) else {
            continue;
        };
        if best.as_ref().is_none_or(|b| candidate.score > b.score) {
            best = Some(candidate);
        }
    }
    if refit_inliers {
        for _ in 0..MAX_REFITS {
            let Some(current) = best.as_ref() else { break };
            let inlier_set: Vec<usize> = (0..current.inliers.len())
                .filter(|&i| current.inliers[i])
                .collect();
            if inlier_set.len() < MINIMAL_SET {
                break;
            }
            match estimate(&inlier_set) {
                Some(refit) if refit.score > current.score => best = Some(refit),
                _ => break,
            }
        }
    }
    best
}

/// ORB-SLAM2's `FindFundamental`: the best-scoring fundamental matrix over the given sets,
/// optionally refitted from its inliers.
pub fn find_fundamental(
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    pairs: &[(usize, usize)],
    sets: &[Vec<usize>],
    sigma: f64,
    refit_inliers: bool,
) -> Result<ModelEstimate, TwoViewError> {
    let (n1, t1, n2, t2) = normalize_both(keypoints1, keypoints2)?;
    let t2_t = t2.transpose();
    let estimate = |set: &[usize]| {
        let (s1, s2) = set_points(set, pairs, &n1, &n2);
        let f21 = t2_t * compute_f21(&s1, &s2)? * t1;
        let (score, inliers) = check_fundamental(&f21, keypoints1, keypoints2, pairs, sigma);
        Some(ModelEstimate {
            matrix: f21,
            score,
            inliers,
        })
    };
    let best = ransac_best(sets, refit_inliers, estimate);
    best.ok_or(TwoViewError::NoModel {
        model: TwoViewModel::Fundamental,
    })
}

/// ORB-SLAM2's `CheckRT`: triangulates every inlier match under the motion `(R, t)` and counts
/// the points in front of both cameras (unless at infinity) whose squared reprojection errors
/// are at most `th2` in both images.
#[allow(clippy::too_many_arguments)]
pub fn check_rt(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    pairs: &[(usize, usize)],
    inliers: &[bool],
    k: &Matrix3<f64>,
    th2: f64,
) -> MotionCheck {
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    let p1 = projection_matrix(k, &Matrix3::identity(), &Vector3::zeros());
    let p2 = projection_matrix(k, r, t);
    let o1 = Vector3::zeros();
    let o2 = -r.transpose() * t;
    let mut points = vec![None; keypoints1.len()];
    let mut triangulated = vec![false; keypoints1.len()];
    let mut cos_parallaxes = Vec::new();
    let project = |p: &Vector3<f64>| Vector2::new(fx * p.x / p.z + cx, fy * p.y / p.z + cy);
    for (&(i1, i2), _) in pairs.iter().zip(inliers).filter(|(_, &inlier)| inlier) {
        let (kp1, kp2) = (keypoints1[i1], keypoints2[i2]);
        let Some(p_c1) = triangulate(&kp1, &kp2, &p1, &p2) else {
            continue;
        };
        let cos_parallax = parallax_cosine(&p_c1, &o1, &o2);
        if !cos_parallax.is_finite() {
            continue;
        }
        if p_c1.z <= 0.0 && cos_parallax < INFINITY_PARALLAX_COSINE {
            continue;
        }
        let p_c2 = r * p_c1 + t;
        if p_c2.z <= 0.0 && cos_parallax < INFINITY_PARALLAX_COSINE {
            continue;
        }
        // ORB-SLAM2 projects without a sign check here (points at infinity may have z ≤ 0).
        if (project(&p_c1) - kp1).norm_squared() > th2
            || (project(&p_c2) - kp2).norm_squared() > th2
        {
            continue;
        }
        cos_parallaxes.push(cos_parallax);
        points[i1] = Some(p_c1);
        if cos_parallax < INFINITY_PARALLAX_COSINE {
            triangulated[i1] = true;
        }
    }
    let good = cos_parallaxes.len();
    let parallax_deg = if good > 0 {
        cos_parallaxes.sort_by(f64::total_cmp);
        let index = 50.min(good - 1);
        cos_parallaxes[index].clamp(-1.0, 1.0).acos().to_degrees()
    } else {
        0.0
    };
    MotionCheck {
        good,
        parallax_deg,
        points,
        triangulated,
    }
}

/// The two rotations and the unit translation (up to sign) of an essential matrix (ORB-SLAM2's
/// `DecomposeE`).
pub fn decompose_essential(e: &Matrix3<f64>) -> Option<(Matrix3<f64>, Matrix3<f64>, Vector3<f64>)> {
    if !e.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = e.try_svd(true, true, f64::EPSILON, 1000)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let t: Vector3<f64> = u.column(2).into_owned();
    let t = t.try_normalize(0.0)?;
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let mut r1 = u * w * v_t;
    if r1.determinant() < 0.0 {
        r1 = -r1;
    }
    let mut r2 = u * w.transpose() * v_t;
    if r2.determinant() < 0.0 {
        r2 = -r2;
    }
    Some((r1, r2, t))
}

/// A recovered motion `(R₂₁, t₂₁)` with its triangulation check.
type Motion = (Matrix3<f64>, Vector3<f64>, MotionCheck);

/// ORB-SLAM2's `ReconstructF`: `E = Kᵀ F K`, its 4 motions checked by [`check_rt`]; accepted
/// when the best has at least `max(0.9 N, min_triangulated)` good points, no other has more
/// than 70 % of its count, and its parallax exceeds the minimum.
pub fn reconstruct_fundamental(
    estimate: &ModelEstimate,
    k: &Matrix3<f64>,
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    pairs: &[(usize, usize)],
    options: &TwoViewOptions,
) -> Result<Motion, TwoViewError> {
    let model = TwoViewModel::Fundamental;
    let inlier_count = estimate.inliers.iter().filter(|&&b| b).count();
    let e21 = k.transpose() * estimate.matrix * k;
    let (r1, r2, t) = decompose_essential(&e21).ok_or(TwoViewError::NoModel { model })?;
    let th2 = 4.0 * options.sigma * options.sigma;
    let hypotheses = [(r1, t), (r2, t), (r1, -t), (r2, -t)];
    let checks: Vec<MotionCheck> = hypotheses
        .iter()
        .map(|(r, t)| {
            check_rt(
                r,
                t,
                keypoints1,
                keypoints2,
                pairs,
                &estimate.inliers,
                k,
                th2,
            )
        })
        .collect();
    let max_good = checks.iter().map(|c| c.good).max().unwrap_or(0);
    let min_good = ((0.9 * inlier_count as f64) as usize).max(options.min_triangulated);
    let similar = checks
        .iter()
        .filter(|c| c.good as f64 > 0.7 * max_good as f64)
        .count();
    let best_index = checks.iter().position(|c| c.good == max_good).unwrap_or(0);
    if max_good < min_good || similar > 1 {
        let second = checks
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != best_index)
            .map(|(_, c)| c.good)
            .max()
            .unwrap_or(0);
        return Err(TwoViewError::NoClearWinner {
            model,
            best: max_good,
            second,
            needed: min_good,
        });
    }
    let check = checks[best_index].clone();
    if check.parallax_deg <= options.min_parallax_deg {
        return Err(TwoViewError::LowParallax {
            model,
            parallax_deg: check.parallax_deg,
            min_deg: options.min_parallax_deg,
        });
    }
    let (r, t) = hypotheses[best_index];
    Ok((r, t, check))
}

/// One motion hypothesis of a homography: `(R₂₁, t₂₁` (unit)`, plane normal n)`.
pub type HomographyHypothesis = (Matrix3<f64>, Vector3<f64>, Vector3<f64>);

/// Faugeras' 8 motion hypotheses `(R, t, n)` of a calibrated homography `A = K⁻¹ H K` with
/// singular values `d₁ > d₂ > d₃` (ORB-SLAM2's `ReconstructH`, cases `d' = d₂` and `d' = −d₂`).
pub fn homography_hypotheses(
    h21: &Matrix3<f64>,
    k: &Matrix3<f64>,
) -> Result<Vec<HomographyHypothesis>, TwoViewError> {
    let model = TwoViewModel::Homography;
    let k_inv = k.try_inverse().ok_or(TwoViewError::NoModel { model })?;
    let a = k_inv * h21 * k;
    if !a.iter().all(|v| v.is_finite()) {
        return Err(TwoViewError::NoModel { model });
    }
    let svd = a
        .try_svd(true, true, f64::EPSILON, 1000)
        .ok_or(TwoViewError::NoModel { model })?;
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return Err(TwoViewError::NoModel { model }),
    };
    let v = v_t.transpose();
    let s = u.determinant() * v_t.determinant();
    let (d1, d2, d3) = (
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    );
    if d1 / d2 < 1.00001 || d2 / d3 < 1.00001 || !is_positive(d3) {
        return Err(TwoViewError::RepeatedSingularValues);
    }
    let aux1 = ((d1 * d1 - d2 * d2) / (d1 * d1 - d3 * d3)).sqrt();
    let aux3 = ((d2 * d2 - d3 * d3) / (d1 * d1 - d3 * d3)).sqrt();
    let x1 = [aux1, aux1, -aux1, -aux1];
    let x3 = [aux3, -aux3, aux3, -aux3];
    let root = ((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)).sqrt();
    let mut hypotheses = Vec::with_capacity(8);
    // Case d' = d2.
    let aux_stheta = root / ((d1 + d3) * d2);
    let ctheta = (d2 * d2 + d1 * d3) / ((d1 + d3) * d2);
    let stheta = [aux_stheta, -aux_stheta, -aux_stheta, aux_stheta];
    for i in 0..4 {
        let rp = Matrix3::new(
            ctheta, 0.0, -stheta[i], 0.0, 1.0, 0.0, stheta[i], 0.0, ctheta,
        );
        let r = s * u * rp * v_t;
        let tp = Vector3::new(x1[i], 0.0, -x3[i]) * (d1 - d3);
        let t = (u * tp).normalize();
        let mut n = v * Vector3::new(x1[i], 0.0, x3[i]);
        if n.z < 0.0 {
            n = -n;
        }
        hypotheses.push((r, t, n));
    }
    // Case d' = -d2.
    let aux_sphi = root / ((d1 - d3) * d2);
    let cphi = (d1 * d3 - d2 * d2) / ((d1 - d3) * d2);
    let sphi = [aux_sphi, -aux_sphi, -aux_sphi, aux_sphi];
    for i in 0..4 {
        let rp = Matrix3::new(cphi, 0.0, sphi[i], 0.0, -1.0, 0.0, sphi[i], 0.0, -cphi);
        let r = s * u * rp * v_t;
        let tp = Vector3::new(x1[i], 0.0, x3[i]) * (d1 + d3);
        let t = (u * tp).normalize();
        let mut n = v * Vector3::new(x1[i], 0.0, x3[i]);
        if n.z < 0.0 {
            n = -n;
        }
        hypotheses.push((r, t, n));
    }
    Ok(hypotheses)
}

/// ORB-SLAM2's `ReconstructH`: the 8 hypotheses of [`homography_hypotheses`] checked by
/// [`check_rt`]; accepted when the runner-up has fewer than 75 % of the best's good points, the
/// best has more than `min_triangulated` and more than 90 % of the inliers, and enough parallax.
pub fn reconstruct_homography(
    estimate: &ModelEstimate,
    k: &Matrix3<f64>,
    keypoints1: &[Vector2<f64>],
    keypoints2: &[Vector2<f64>],
    pairs: &[(usize, usize)],
    options: &TwoViewOptions,
) -> Result<Motion, TwoViewError> {
    let model = TwoViewModel::Homography;
    let inlier_count = estimate.inliers.iter().filter(|&&b| b).count();
    let hypotheses = homography_hypotheses(&estimate.matrix, k)?;
    let th2 = 4.0 * options.sigma * options.sigma;
    let mut best: Option<(usize, MotionCheck)> = None;
    let mut second_good = 0usize;
    for (index, (r, t, _)) in hypotheses.iter().enumerate() {
        let check = check_rt(
            r,
            t,
            keypoints1,
            keypoints2,
            pairs,
            &estimate.inliers,
            k,
            th2,
        );
        let best_good = best.as_ref().map_or(0, |(_, b)| b.good);
        if check.good > best_good {
            second_good = best_good;
            best = Some((index, check));
        } else if check.good > second_good {
            second_good = check.good;
        }
    }
    let Some((index, check)) = best else {
        return Err(TwoViewError::NoClearWinner {
            model,
            best: 0,
            second: 0,
            needed: options.min_triangulated + 1,
        });
    };
    let good = check.good as f64;
    let clear = (second_good as f64) < 0.75 * good
        && check.good > options.min_triangulated
        && good > 0.9 * inlier_count as f64;
    if !clear {
        return Err(TwoViewError::NoClearWinner {
            model,
            best: check.good,
            second: second_good,
            needed: options
                .min_triangulated
                .max((0.9 * inlier_count as f64) as usize)
                + 1,
        });
    }
    if check.parallax_deg < options.min_parallax_deg {
        return Err(TwoViewError::LowParallax {
            model,
            parallax_deg: check.parallax_deg,
            min_deg: options.min_parallax_deg,
        });
    }
    let (r, t, _) = hypotheses[index];
    Ok((r, t, check))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Rotation3;

    fn k() -> Matrix3<f64> {
        PinholeCamera::new(500.0, 500.0, 320.0, 240.0).matrix()
    }

    fn grid() -> Vec<Vector2<f64>> {
        (0..5)
            .flat_map(|i| {
                (0..4).map(move |j| {
                    Vector2::new(40.0 + 120.0 * i as f64 + j as f64, 30.0 + 100.0 * j as f64)
                })
            })
            .collect()
    }

    #[test]
    fn normalisation_gives_zero_mean_unit_mean_deviation() {
        let (points, t) = normalize_points(&grid()).unwrap();
        let n = points.len() as f64;
        let mean = points.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
        let dev = points
            .iter()
            .fold(Vector2::zeros(), |a: Vector2<f64>, p| a + p.abs())
            / n;
        assert_relative_eq!(mean, Vector2::zeros(), epsilon = 1e-12);
        assert_relative_eq!(dev, Vector2::new(1.0, 1.0), epsilon = 1e-12);
        let p = grid()[3];
        let mapped = t * Vector3::new(p.x, p.y, 1.0);
        assert_relative_eq!(Vector2::new(mapped.x, mapped.y), points[3], epsilon = 1e-12);
        assert!(normalize_points(&[Vector2::new(1.0, 1.0); 4]).is_none());
    }

    #[test]
    fn dlt_homography_is_exact_on_exact_correspondences() {
        let h = Matrix3::new(1.1, 0.02, 5.0, -0.03, 0.95, -3.0, 1e-4, -2e-4, 1.0);
        let p1 = grid();
        let p2: Vec<Vector2<f64>> = p1
            .iter()
            .map(|p| {
                let q = h * Vector3::new(p.x, p.y, 1.0);
                Vector2::new(q.x / q.z, q.y / q.z)
            })
            .collect();
        let (n1, t1) = normalize_points(&p1).unwrap();
        let (n2, t2) = normalize_points(&p2).unwrap();
        let estimate = t2.try_inverse().unwrap() * compute_h21(&n1[..8], &n2[..8]).unwrap() * t1;
        let estimate = estimate / estimate[(2, 2)];
        assert_relative_eq!(estimate, h, epsilon = 1e-9);
        let pairs: Vec<(usize, usize)> = (0..p1.len()).map(|i| (i, i)).collect();
        let (score, inliers) =
            check_homography(&h, &h.try_inverse().unwrap(), &p1, &p2, &pairs, 1.0);
        assert!(inliers.iter().all(|&b| b));
        assert_relative_eq!(score, 2.0 * CHI2_TWO_DOF * p1.len() as f64, epsilon = 1e-6);
    }

    #[test]
    fn eight_point_fundamental_has_rank_two_and_satisfies_the_epipolar_constraint() {
        let r = *Rotation3::from_euler_angles(0.05, -0.1, 0.02).matrix();
        let t = Vector3::new(-0.5, 0.1, 0.05);
        let k = k();
        let mut p1 = Vec::new();
        let mut p2 = Vec::new();
        for i in 0..12 {
            let x = Vector3::new(
                -1.0 + 0.2 * i as f64,
                0.5 - 0.09 * (i * i % 7) as f64,
                3.0 + 0.4 * (i % 5) as f64,
            );
            let a = k * x;
            let b = k * (r * x + t);
            p1.push(Vector2::new(a.x / a.z, a.y / a.z));
            p2.push(Vector2::new(b.x / b.z, b.y / b.z));
        }
        let (n1, t1) = normalize_points(&p1).unwrap();
        let (n2, t2) = normalize_points(&p2).unwrap();
        let f = t2.transpose() * compute_f21(&n1, &n2).unwrap() * t1;
        assert!(f.determinant().abs() < 1e-12 * f.norm().powi(3));
        for (a, b) in p1.iter().zip(&p2) {
            let residual = Vector3::new(b.x, b.y, 1.0).dot(&(f * Vector3::new(a.x, a.y, 1.0)));
            assert!(residual.abs() < 1e-9 * f.norm(), "{residual}");
        }
        // The essential matrix decomposes into the true rotation among its two candidates and
        // the true translation direction up to sign.
        let (r1, r2, t_unit) = decompose_essential(&(k.transpose() * f * k)).unwrap();
        let close = |a: &Matrix3<f64>| (a - r).norm() < 1e-6;
        assert!(close(&r1) || close(&r2));
        assert!((t_unit.dot(&t.normalize()).abs() - 1.0).abs() < 1e-9);
    }
}
