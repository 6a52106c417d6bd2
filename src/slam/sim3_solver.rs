//! The similarity between two keyframes from matched 3-D points (loop closing's geometric
//! verification): Horn's closed-form absolute orientation with unit quaternions (scale
//! optional: fixed to 1 for RGB-D and stereo) inside ORB-SLAM2's `Sim3Solver` RANSAC (3-point
//! sets, inliers must reproject in both images under per-point thresholds `9.210·σ²`,
//! `SetRansacParameters(0.99, 20, 300)`, `iterate(5)`).
//!
//! Convention: `S₁₂` maps camera-2 coordinates to camera-1 coordinates, `p₁ = s R p₂ + t`.

use nalgebra::{Matrix3, Matrix4, Quaternion, SymmetricEigen, UnitQuaternion, Vector2, Vector3};
use thiserror::Error;

use crate::geometry::{PinholeCamera, Sim3, SO3};
use crate::rng::SeededRng;
use crate::slam::ransac::iterate_until_found;
use crate::slam::triangulation::is_positive;

/// χ² (2 dof, 99 %) threshold of the reprojection check, scaled by each point's σ².
pub const SIM3_CHI2: f64 = 9.210;
/// Below this ratio of the second to the largest spread (square root of the covariance
/// eigenvalues) the points are treated as collinear: the rotation about their line is free.
const MIN_SPREAD_RATIO: f64 = 1e-6;
/// Size of the minimal set.
pub const SIM3_MINIMAL_SET: usize = 3;

/// One match between two keyframes: the same map point seen from camera 1 and camera 2.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3Match {
    /// The point in camera-1 coordinates.
    pub point1: Vector3<f64>,
    /// The point in camera-2 coordinates.
    pub point2: Vector3<f64>,
    /// Its pixel in image 1 (ORB-SLAM2 uses the projection of `point1`).
    pub pixel1: Vector2<f64>,
    /// Its pixel in image 2 (ORB-SLAM2 uses the projection of `point2`).
    pub pixel2: Vector2<f64>,
    /// Variance (pixels²) of the observation in image 1 (its level's σ²).
    pub sigma2_1: f64,
    /// Variance (pixels²) of the observation in image 2.
    pub sigma2_2: f64,
}

impl Sim3Match {
    /// A match whose pixels are the projections of its points, as ORB-SLAM2's `Sim3Solver`
    /// builds them (`FromCameraToImage`). `None` when a point is not in front of its camera.
    pub fn from_points(
        point1: Vector3<f64>,
        point2: Vector3<f64>,
        sigma2_1: f64,
        sigma2_2: f64,
        camera1: &PinholeCamera,
        camera2: &PinholeCamera,
    ) -> Option<Self> {
        Some(Self {
            point1,
            point2,
            pixel1: camera1.project(&point1)?,
            pixel2: camera2.project(&point2)?,
            sigma2_1,
            sigma2_2,
        })
    }
}

/// Horn's closed-form similarity `S₁₂` minimising `Σ ‖p₁ᵢ − S₁₂ p₂ᵢ‖²` over the rotation and
/// translation, with ORB-SLAM2's scale `s = Σ p̃₁·(R p̃₂) / Σ ‖p̃₂‖²` on the centred points (or
/// `s = 1` when `fixed_scale`). `None` for fewer than 3 points, different lengths, non-finite
/// input, or (nearly) collinear or coincident points.
pub fn horn_similarity(
    points1: &[Vector3<f64>],
    points2: &[Vector3<f64>],
    fixed_scale: bool,
) -> Option<Sim3> {
    let n = points1.len();
    if n < SIM3_MINIMAL_SET || points2.len() != n {
        return None;
    }
    if !points1
        .iter()
        .chain(points2)
        .all(|p| p.iter().all(|v| v.is_finite()))
    {
        return None;
    }
    let centroid1 = points1.iter().fold(Vector3::zeros(), |acc, p| acc + p) / n as f64;
    let centroid2 = points2.iter().fold(Vector3::zeros(), |acc, p| acc + p) / n as f64;
    let centred1: Vec<Vector3<f64>> = points1.iter().map(|p| p - centroid1).collect();
    let centred2: Vec<Vector3<f64>> = points2.iter().map(|p| p - centroid2).collect();
    if !spans_a_plane(&centred1) || !spans_a_plane(&centred2) {
        return None;
    }
    // M = Σ p̃₂ p̃₁ᵀ; Horn's symmetric 4×4 matrix whose top eigenvector is the quaternion of R₁₂.
    let m = centred2
        .iter()
        .zip(&centred1)
        .fold(Matrix3::zeros(), |acc, (a, b)| acc + a * b.transpose());
    let (sxx, sxy, sxz) = (m[(0, 0)], m[(0, 1)], m[(0, 2)]);
    let (syx, syy, syz) = (m[(1, 0)], m[(1, 1)], m[(1, 2)]);
    let (szx, szy, szz) = (m[(2, 0)], m[(2, 1)], m[(2, 2)]);
    let horn = Matrix4::new(
        sxx + syy + szz,
        syz - szy,
        szx - sxz,
        sxy - syx,
        syz - szy,
        sxx - syy - szz,
        sxy + syx,
        szx + sxz,
        szx - sxz,
        sxy + syx,
        -sxx + syy - szz,
        syz + szy,
        sxy - syx,
        szx + sxz,
        syz + szy,
        -sxx - syy + szz,
    );
    let eigen = SymmetricEigen::try_new(horn, f64::EPSILON, 1000)?;
    let top = (0..4).max_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]))?;
    let q = eigen.eigenvectors.column(top);
    let quaternion = UnitQuaternion::try_new(Quaternion::new(q[0], q[1], q[2], q[3]), 1e-12)?;
    let rotation = SO3::from_quaternion(quaternion);
    let r = rotation.matrix();
    let scale = if fixed_scale {
        1.0
    } else {
        let numerator: f64 = centred1
            .iter()
            .zip(&centred2)
            .map(|(a, b)| a.dot(&(r * b)))
            .sum();
        let denominator: f64 = centred2.iter().map(|b| b.norm_squared()).sum();
        let scale = numerator / denominator;
        if !(scale > 0.0 && scale.is_finite()) {
            return None;
        }
        scale
    };
    let translation = centroid1 - scale * (r * centroid2);
    Some(Sim3::new(rotation, translation, scale))
}

/// Whether centred points span at least a plane (their second principal spread is not
/// negligible against the first).
fn spans_a_plane(centred: &[Vector3<f64>]) -> bool {
    let covariance = centred
        .iter()
        .fold(Matrix3::zeros(), |acc, p| acc + p * p.transpose());
    let Some(eigen) = SymmetricEigen::try_new(covariance, f64::EPSILON, 1000) else {
        return false;
    };
    let mut values: Vec<f64> = eigen.eigenvalues.iter().map(|v| v.max(0.0)).collect();
    values.sort_by(|a, b| b.total_cmp(a));
    values[0] > 0.0 && values[1].sqrt() > MIN_SPREAD_RATIO * values[0].sqrt()
}

/// ORB-SLAM2's `Sim3Solver::SetRansacParameters` arguments.
#[derive(Clone, Debug, PartialEq)]
pub struct Sim3RansacParams {
    /// Probability of drawing at least one outlier-free set (0.99).
    pub probability: f64,
    /// An accepted similarity needs more inliers than this (loop closing: 20).
    pub min_inliers: usize,
    /// Maximum RANSAC iterations (300).
    pub max_iterations: usize,
    /// χ² threshold scaled by each observation's σ² (9.210).
    pub chi2_threshold: f64,
}

impl Default for Sim3RansacParams {
    /// Loop closing's `SetRansacParameters(0.99, 20, 300)`.
    fn default() -> Self {
        Self {
            probability: 0.99,
            min_inliers: 20,
            max_iterations: 300,
            chi2_threshold: SIM3_CHI2,
        }
    }
}

/// Why a Sim3 RANSAC could not be set up.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum Sim3SolverError {
    /// A parameter is out of range.
    #[error("invalid Sim3 RANSAC parameter {field}: {reason}")]
    InvalidParameter {
        /// The parameter.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A match has a non-finite value or a non-positive σ².
    #[error("Sim3 match {index} is not finite or has σ² ≤ 0")]
    BadMatch {
        /// Index of the match.
        index: usize,
    },
}

/// The result of one [`Sim3Ransac::iterate`] call.
#[derive(Clone, Debug, PartialEq)]
pub struct Sim3Iteration {
    /// `S₁₂` when this call found one with more than the minimum inliers.
    pub sim3: Option<Sim3>,
    /// Per match: inlier of the returned similarity (all false without one).
    pub inliers: Vec<bool>,
    /// Number of inliers of the returned similarity.
    pub inlier_count: usize,
    /// The RANSAC is exhausted (ORB-SLAM2's `bNoMore`).
    pub no_more: bool,
}

/// A final Sim3 RANSAC result.
#[derive(Clone, Debug, PartialEq)]
pub struct Sim3Solution {
    /// `S₁₂` (camera 2 → camera 1).
    pub sim3: Sim3,
    /// Per match: inlier.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub inlier_count: usize,
    /// RANSAC iterations used.
    pub iterations: usize,
}

/// ORB-SLAM2's `Sim3Solver`: RANSAC over Horn's similarity of 3 matches, inliers checked by
/// reprojection in both images; stateful across [`iterate`](Self::iterate) calls.
#[derive(Clone, Debug)]
pub struct Sim3Ransac {
    camera1: PinholeCamera,
    camera2: PinholeCamera,
    matches: Vec<Sim3Match>,
    fixed_scale: bool,
    max_errors1: Vec<f64>,
    max_errors2: Vec<f64>,
    min_inliers: usize,
    max_iterations: usize,
    iterations_done: usize,
    best_inlier_count: usize,
    best: Option<(Sim3, Vec<bool>)>,
}

impl Sim3Ransac {
    /// Sets up the RANSAC like `SetRansacParameters`: `ε = min_inliers / N` and the budget
    /// `ceil(log(1−p) / log(1−ε³))` capped at `max_iterations` (1 when `min_inliers = N`).
    pub fn new(
        camera1: &PinholeCamera,
        camera2: &PinholeCamera,
        matches: &[Sim3Match],
        fixed_scale: bool,
        params: &Sim3RansacParams,
    ) -> Result<Self, Sim3SolverError> {
        if !(params.probability > 0.0 && params.probability < 1.0) {
            return Err(Sim3SolverError::InvalidParameter {
                field: "probability",
                reason: "must be in (0, 1)",
            });
        }
        if !is_positive(params.chi2_threshold) {
            return Err(Sim3SolverError::InvalidParameter {
                field: "chi2_threshold",
                reason: "must be positive",
            });
        }
        for (index, m) in matches.iter().enumerate() {
            let finite = m
                .point1
                .iter()
                .chain(m.point2.iter())
                .chain(m.pixel1.iter())
                .chain(m.pixel2.iter())
                .all(|v| v.is_finite());
            if !finite || !is_positive(m.sigma2_1) || !is_positive(m.sigma2_2) {
                return Err(Sim3SolverError::BadMatch { index });
            }
        }
        let n = matches.len();
        let iterations = if params.min_inliers == n || n == 0 {
            1
        } else {
            let epsilon = (params.min_inliers as f64 / n as f64).min(1.0);
            let value = ((1.0 - params.probability).ln() / (1.0 - epsilon.powi(3)).ln()).ceil();
            if value.is_finite() && value > 0.0 {
                value as usize
            } else {
                1
            }
        };
        Ok(Self {
            camera1: *camera1,
            camera2: *camera2,
            max_errors1: matches
                .iter()
                .map(|m| params.chi2_threshold * m.sigma2_1)
                .collect(),
            max_errors2: matches
                .iter()
                .map(|m| params.chi2_threshold * m.sigma2_2)
                .collect(),
            matches: matches.to_vec(),
            fixed_scale,
            min_inliers: params.min_inliers,
            max_iterations: iterations.min(params.max_iterations).max(1),
            iterations_done: 0,
            best_inlier_count: 0,
            best: None,
        })
    }

    /// The iteration budget after `SetRansacParameters`' adjustment.
    pub fn max_iterations(&self) -> usize {
        self.max_iterations
    }

    /// RANSAC iterations done so far.
    pub fn iterations_done(&self) -> usize {
        self.iterations_done
    }

    /// The best hypothesis so far (ORB-SLAM2's `GetEstimatedRotation/Translation/Scale`) with
    /// its inlier flags.
    pub fn best(&self) -> Option<&(Sim3, Vec<bool>)> {
        self.best.as_ref()
    }

    /// Runs up to `iterations` more iterations (ORB-SLAM2's `iterate`, loop condition `&&`):
    /// the first hypothesis at least as good as the best so far with more than the minimum
    /// inliers is returned.
    pub fn iterate(&mut self, iterations: usize, rng: &mut SeededRng) -> Sim3Iteration {
        let n = self.matches.len();
        let failure = |no_more: bool| Sim3Iteration {
            sim3: None,
            inliers: vec![false; n],
            inlier_count: 0,
            no_more,
        };
        if n < self.min_inliers || n < SIM3_MINIMAL_SET {
            return failure(true);
        }
        let all: Vec<usize> = (0..n).collect();
        let mut current = 0;
        while self.iterations_done < self.max_iterations && current < iterations {
            current += 1;
            self.iterations_done += 1;
            let set = rng.draw_set(&all, SIM3_MINIMAL_SET);
            let points1: Vec<Vector3<f64>> = set.iter().map(|&i| self.matches[i].point1).collect();
            let points2: Vec<Vector3<f64>> = set.iter().map(|&i| self.matches[i].point2).collect();
            let Some(s12) = horn_similarity(&points1, &points2, self.fixed_scale) else {
                continue;
            };
            let (count, inliers) = self.check_inliers(&s12);
            if count >= self.best_inlier_count {
                self.best_inlier_count = count;
                self.best = Some((s12, inliers.clone()));
                if count > self.min_inliers {
                    return Sim3Iteration {
                        sim3: Some(s12),
                        inliers,
                        inlier_count: count,
                        no_more: false,
                    };
                }
            }
        }
        failure(self.iterations_done >= self.max_iterations)
    }

    /// Inliers of `s12`: camera-2 points reproject into image 1 under `S₁₂` and camera-1
    /// points into image 2 under `S₂₁`, each within its σ²-scaled threshold. Points that land
    /// behind the other camera are outliers.
    pub fn check_inliers(&self, s12: &Sim3) -> (usize, Vec<bool>) {
        let s21 = s12.inverse();
        let inliers: Vec<bool> = self
            .matches
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let in1 = self.camera1.project(&s12.transform_point(&m.point2));
                let in2 = self.camera2.project(&s21.transform_point(&m.point1));
                match (in1, in2) {
                    (Some(in1), Some(in2)) => {
                        (m.pixel1 - in1).norm_squared() < self.max_errors1[i]
                            && (m.pixel2 - in2).norm_squared() < self.max_errors2[i]
                    }
                    _ => false,
                }
            })
            .collect();
        (inliers.iter().filter(|&&b| b).count(), inliers)
    }
}

/// Loop closing's use of the Sim3 RANSAC: calls of `iterations_per_call` (ORB-SLAM2: 5) until
/// a similarity is found or the RANSAC is exhausted; `Ok(None)` when none was found.
pub fn solve_sim3_ransac(
    camera1: &PinholeCamera,
    camera2: &PinholeCamera,
    matches: &[Sim3Match],
    fixed_scale: bool,
    params: &Sim3RansacParams,
    iterations_per_call: usize,
    rng: &mut SeededRng,
) -> Result<Option<Sim3Solution>, Sim3SolverError> {
    let mut ransac = Sim3Ransac::new(camera1, camera2, matches, fixed_scale, params)?;
    let per_call = iterations_per_call.max(1);
    Ok(iterate_until_found(|| {
        let result = ransac.iterate(per_call, rng);
        let solution = result.sim3.map(|sim3| Sim3Solution {
            sim3,
            inliers: result.inliers,
            inlier_count: result.inlier_count,
            iterations: ransac.iterations_done(),
        });
        (solution, result.no_more)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn horn_is_exact_for_three_points_with_and_without_scale() {
        let truth = Sim3::new(
            SO3::exp(&Vector3::new(0.2, 0.1, -0.4)),
            Vector3::new(1.0, -2.0, 0.5),
            2.5,
        );
        let p2 = [
            Vector3::new(0.0, 0.0, 4.0),
            Vector3::new(1.0, 0.0, 5.0),
            Vector3::new(0.0, 1.0, 3.0),
        ];
        let p1: Vec<Vector3<f64>> = p2.iter().map(|p| truth.transform_point(p)).collect();
        let s = horn_similarity(&p1, &p2, false).unwrap();
        assert_relative_eq!(s.matrix(), truth.matrix(), epsilon = 1e-10);
        let rigid = Sim3::new(truth.rotation(), truth.translation(), 1.0);
        let p1: Vec<Vector3<f64>> = p2.iter().map(|p| rigid.transform_point(p)).collect();
        let s = horn_similarity(&p1, &p2, true).unwrap();
        assert_relative_eq!(s.matrix(), rigid.matrix(), epsilon = 1e-10);
    }

    #[test]
    fn ransac_parameters_follow_orbslam2() {
        let camera = PinholeCamera::new(500.0, 500.0, 320.0, 240.0);
        let matches: Vec<Sim3Match> = (0..40)
            .filter_map(|i| {
                let p = Vector3::new(0.1 * i as f64, -0.05 * i as f64, 3.0 + 0.1 * (i % 3) as f64);
                Sim3Match::from_points(p, p, 1.0, 1.0, &camera, &camera)
            })
            .collect();
        let ransac = Sim3Ransac::new(
            &camera,
            &camera,
            &matches,
            true,
            &Sim3RansacParams::default(),
        )
        .unwrap();
        // ε = 20/40, ceil(ln 0.01 / ln(1 − 0.125)) = 35.
        assert_eq!(ransac.max_iterations(), 35);
        let mut bad = matches.clone();
        bad[2].sigma2_2 = -1.0;
        let error = Sim3Ransac::new(&camera, &camera, &bad, true, &Sim3RansacParams::default())
            .unwrap_err();
        assert_eq!(error, Sim3SolverError::BadMatch { index: 2 });
    }
}
