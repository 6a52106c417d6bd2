//! Camera pose from 3-D–2-D correspondences: EPnP (Lepetit, Moreno-Noguer, Fua 2009, as in
//! ORB-SLAM2's `PnPsolver`: 4 control points, the 1/2/3-vector null-space approximations of the
//! betas refined by Gauss-Newton, the lowest reprojection error wins) inside ORB-SLAM2's RANSAC
//! (`SetRansacParameters`, `iterate` in calls of a few iterations, `Refine` on the inliers).
//! Used by relocalisation; the pose is `T_cw` (world → camera).

use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, SymmetricEigen, Vector2, Vector3, Vector4};
use thiserror::Error;

use crate::geometry::{PinholeCamera, SE3, SO3};
use crate::rng::SeededRng;
use crate::slam::ransac::iterate_until_found;
use crate::slam::triangulation::is_positive;

/// Plain Gauss-Newton steps on the betas (ORB-SLAM2's `gauss_newton`: 5).
const BETA_GAUSS_NEWTON_ITERATIONS: usize = 5;
/// Further Gauss-Newton steps, each kept only if it lowers the residual.
const BETA_EXTRA_ITERATIONS: usize = 15;
/// Pairs of control points whose distances constrain the betas, in EPnP's order.
const CONTROL_POINT_PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
/// Below this ratio of the smallest to the largest spread of the 3-D points (the square root
/// of the eigenvalue ratio of their covariance) the points are treated as planar or collinear.
const MIN_SPREAD_RATIO: f64 = 1e-6;

/// One 3-D–2-D correspondence: a world point, the pixel it was observed at (undistorted) and
/// the variance of that observation (`σ²` of its pyramid level).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PnpCorrespondence {
    /// The world point.
    pub point_world: Vector3<f64>,
    /// The observed pixel.
    pub pixel: Vector2<f64>,
    /// The observation variance in pixels² (ORB-SLAM2: `mvLevelSigma2[octave]`).
    pub sigma2: f64,
}

/// The EPnP pose `T_cw` from at least 4 correspondences (weights ignored). `None` for fewer
/// than 4 points, non-finite input, (nearly) planar or collinear 3-D points, or a failed
/// decomposition.
pub fn epnp(
    camera: &PinholeCamera,
    points_world: &[Vector3<f64>],
    pixels: &[Vector2<f64>],
) -> Option<SE3> {
    epnp_with_error(camera, points_world, pixels).map(|(pose, _)| pose)
}

/// EPnP as [`epnp`], also returning the mean reprojection error (pixels) of the chosen solution.
pub fn epnp_with_error(
    camera: &PinholeCamera,
    points_world: &[Vector3<f64>],
    pixels: &[Vector2<f64>],
) -> Option<(SE3, f64)> {
    let n = points_world.len();
    if n < 4 || pixels.len() != n {
        return None;
    }
    let finite = points_world.iter().all(|p| p.iter().all(|v| v.is_finite()))
        && pixels.iter().all(|p| p.x.is_finite() && p.y.is_finite());
    if !finite {
        return None;
    }
    let control_world = choose_control_points(points_world)?;
    let alphas = barycentric_coordinates(points_world, &control_world)?;
    // M x = 0 with x the 12 camera coordinates of the control points.
    let mut m = DMatrix::<f64>::zeros(2 * n, 12);
    for (i, (alpha, pixel)) in alphas.iter().zip(pixels).enumerate() {
        for j in 0..4 {
            m[(2 * i, 3 * j)] = alpha[j] * camera.fx;
            m[(2 * i, 3 * j + 2)] = alpha[j] * (camera.cx - pixel.x);
            m[(2 * i + 1, 3 * j + 1)] = alpha[j] * camera.fy;
            m[(2 * i + 1, 3 * j + 2)] = alpha[j] * (camera.cy - pixel.y);
        }
    }
    let mtm = m.transpose() * &m;
    let eigen = SymmetricEigen::try_new(mtm, f64::EPSILON, 1000)?;
    let mut order: Vec<usize> = (0..12).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    // null_space[k] is the eigenvector of the (k+1)-th smallest eigenvalue (ORB-SLAM2's
    // `ut + 12 * (11 - k)`).
    let null_space: Vec<DVector<f64>> = order[..4]
        .iter()
        .map(|&index| eigen.eigenvectors.column(index).into_owned())
        .collect();
    let l = l_6x10(&null_space);
    let rho = rho(&control_world);

    let mut best: Option<(SE3, f64)> = None;
    let approximations: [BetaApproximation; 3] = [betas_approx_1, betas_approx_2, betas_approx_3];
    for approximation in approximations {
        let Some(mut betas) = approximation(&l, &rho) else {
            continue;
        };
        gauss_newton_betas(&l, &rho, &mut betas);
        let Some(pose) = pose_from_betas(&null_space, &betas, &alphas, points_world) else {
            continue;
        };
        let error = mean_reprojection_error(camera, &pose, points_world, pixels);
        if error.is_finite() && best.as_ref().is_none_or(|(_, e)| error < *e) {
            best = Some((pose, error));
        }
    }
    best
}

/// One of EPnP's initial estimates of the betas from `L` and `ρ`.
type BetaApproximation = fn(&SMatrix<f64, 6, 10>, &SMatrix<f64, 6, 1>) -> Option<Vector4<f64>>;

/// EPnP's control points: the centroid and the centroid plus the principal axes scaled by the
/// standard deviation along each. `None` when the points do not span 3-D.
fn choose_control_points(points: &[Vector3<f64>]) -> Option<[Vector3<f64>; 4]> {
    let n = points.len() as f64;
    let centroid = points.iter().fold(Vector3::zeros(), |acc, p| acc + p) / n;
    let covariance = points.iter().fold(Matrix3::zeros(), |acc, p| {
        let d = p - centroid;
        acc + d * d.transpose()
    });
    let eigen = SymmetricEigen::try_new(covariance, f64::EPSILON, 1000)?;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let largest = eigen.eigenvalues[order[0]];
    let smallest = eigen.eigenvalues[order[2]];
    if !is_positive(largest) || smallest.max(0.0).sqrt() <= MIN_SPREAD_RATIO * largest.sqrt() {
        return None;
    }
    let mut control = [centroid; 4];
    for (k, &index) in order.iter().enumerate() {
        let axis: Vector3<f64> = eigen.eigenvectors.column(index).into_owned();
        control[k + 1] = centroid + axis * (eigen.eigenvalues[index] / n).sqrt();
    }
    Some(control)
}

/// Each point's barycentric coordinates `α` with respect to the control points (`Σ α = 1`).
fn barycentric_coordinates(
    points: &[Vector3<f64>],
    control: &[Vector3<f64>; 4],
) -> Option<Vec<Vector4<f64>>> {
    let cc = Matrix3::from_columns(&[
        control[1] - control[0],
        control[2] - control[0],
        control[3] - control[0],
    ]);
    let cc_inv = cc.try_inverse()?;
    Some(
        points
            .iter()
            .map(|p| {
                let a = cc_inv * (p - control[0]);
                Vector4::new(1.0 - a.x - a.y - a.z, a.x, a.y, a.z)
            })
            .collect(),
    )
}

/// Control point `j` (3-vector) of null-space vector `v`.
fn control_of(v: &DVector<f64>, j: usize) -> Vector3<f64> {
    Vector3::new(v[3 * j], v[3 * j + 1], v[3 * j + 2])
}

/// EPnP's `L` (6×10): the squared control-point distances as linear functions of the beta
/// products `[β₁₁ β₁₂ β₂₂ β₁₃ β₂₃ β₃₃ β₁₄ β₂₄ β₃₄ β₄₄]`.
fn l_6x10(null_space: &[DVector<f64>]) -> SMatrix<f64, 6, 10> {
    let mut l = SMatrix::<f64, 6, 10>::zeros();
    for (row, &(a, b)) in CONTROL_POINT_PAIRS.iter().enumerate() {
        let dv: Vec<Vector3<f64>> = null_space
            .iter()
            .map(|v| control_of(v, a) - control_of(v, b))
            .collect();
        let values = [
            dv[0].dot(&dv[0]),
            2.0 * dv[0].dot(&dv[1]),
            dv[1].dot(&dv[1]),
            2.0 * dv[0].dot(&dv[2]),
            2.0 * dv[1].dot(&dv[2]),
            dv[2].dot(&dv[2]),
            2.0 * dv[0].dot(&dv[3]),
            2.0 * dv[1].dot(&dv[3]),
            2.0 * dv[2].dot(&dv[3]),
            dv[3].dot(&dv[3]),
        ];
        for (col, value) in values.iter().enumerate() {
            l[(row, col)] = *value;
        }
    }
    l
}

/// The squared distances between the world control points, in [`CONTROL_POINT_PAIRS`] order.
fn rho(control: &[Vector3<f64>; 4]) -> SMatrix<f64, 6, 1> {
    SMatrix::<f64, 6, 1>::from_fn(|row, _| {
        let (a, b) = CONTROL_POINT_PAIRS[row];
        (control[a] - control[b]).norm_squared()
    })
}

/// Least-squares solution of `L[:, columns] x = ρ`.
fn solve_columns(
    l: &SMatrix<f64, 6, 10>,
    rho: &SMatrix<f64, 6, 1>,
    columns: &[usize],
) -> Option<DVector<f64>> {
    let sub = DMatrix::from_fn(6, columns.len(), |r, c| l[(r, columns[c])]);
    let rhs = DVector::from_column_slice(rho.as_slice());
    let svd = sub.try_svd(true, true, f64::EPSILON, 1000)?;
    let x = svd.solve(&rhs, 1e-12).ok()?;
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Null space of dimension 4 approximated with `β₁₁ β₁₂ β₁₃ β₁₄` (EPnP's `find_betas_approx_1`).
fn betas_approx_1(l: &SMatrix<f64, 6, 10>, rho: &SMatrix<f64, 6, 1>) -> Option<Vector4<f64>> {
    let b4 = solve_columns(l, rho, &[0, 1, 3, 6])?;
    let b0 = b4[0].abs().sqrt();
    if b0 == 0.0 {
        return None;
    }
    let sign = if b4[0] < 0.0 { -1.0 } else { 1.0 };
    Some(Vector4::new(
        b0,
        sign * b4[1] / b0,
        sign * b4[2] / b0,
        sign * b4[3] / b0,
    ))
}

/// Null space of dimension 2: `β₁₁ β₁₂ β₂₂` (EPnP's `find_betas_approx_2`).
fn betas_approx_2(l: &SMatrix<f64, 6, 10>, rho: &SMatrix<f64, 6, 1>) -> Option<Vector4<f64>> {
    let b3 = solve_columns(l, rho, &[0, 1, 2])?;
    let (mut b0, b1) = two_betas(b3[0], b3[2]);
    if b3[1] < 0.0 {
        b0 = -b0;
    }
    Some(Vector4::new(b0, b1, 0.0, 0.0))
}

/// Null space of dimension 3: `β₁₁ β₁₂ β₂₂ β₁₃ β₂₃` (EPnP's `find_betas_approx_3`).
fn betas_approx_3(l: &SMatrix<f64, 6, 10>, rho: &SMatrix<f64, 6, 1>) -> Option<Vector4<f64>> {
    let b5 = solve_columns(l, rho, &[0, 1, 2, 3, 4])?;
    let (mut b0, b1) = two_betas(b5[0], b5[2]);
    if b5[1] < 0.0 {
        b0 = -b0;
    }
    if b0 == 0.0 {
        return None;
    }
    Some(Vector4::new(b0, b1, b5[3] / b0, 0.0))
}

/// `β₁ = √|β₁₁|` and `β₂ = √|β₂₂|` when `β₂₂` has the sign of `β₁₁`, else 0 (EPnP's rule).
fn two_betas(b11: f64, b22: f64) -> (f64, f64) {
    if b11 < 0.0 {
        ((-b11).sqrt(), if b22 < 0.0 { (-b22).sqrt() } else { 0.0 })
    } else {
        (b11.sqrt(), if b22 > 0.0 { b22.sqrt() } else { 0.0 })
    }
}

/// The products `β̂ = [β₁₁ β₁₂ β₂₂ β₁₃ β₂₃ β₃₃ β₁₄ β₂₄ β₃₄ β₄₄]` of the betas.
fn beta_products(b: &Vector4<f64>) -> [f64; 10] {
    [
        b[0] * b[0],
        b[0] * b[1],
        b[1] * b[1],
        b[0] * b[2],
        b[1] * b[2],
        b[2] * b[2],
        b[0] * b[3],
        b[1] * b[3],
        b[2] * b[3],
        b[3] * b[3],
    ]
}

/// `ρ − L·β̂` for the betas `b`.
fn beta_residual(
    l: &SMatrix<f64, 6, 10>,
    rho: &SMatrix<f64, 6, 1>,
    b: &Vector4<f64>,
) -> SMatrix<f64, 6, 1> {
    let products = beta_products(b);
    SMatrix::<f64, 6, 1>::from_fn(|i, _| {
        rho[i] - (0..10).map(|c| l[(i, c)] * products[c]).sum::<f64>()
    })
}

/// Gauss-Newton on `‖L·β̂ − ρ‖²` over the 4 betas (EPnP's `gauss_newton`): ORB-SLAM2's 5 plain
/// steps, then up to [`BETA_EXTRA_ITERATIONS`] more while they lower the residual (so that
/// exact data give a pose exact to rounding also for the 4-point minimal sets, where 5 steps
/// can stop short at ~1e-5).
fn gauss_newton_betas(l: &SMatrix<f64, 6, 10>, rho: &SMatrix<f64, 6, 1>, betas: &mut Vector4<f64>) {
    let mut residual = beta_residual(l, rho, betas);
    for iteration in 0..BETA_GAUSS_NEWTON_ITERATIONS + BETA_EXTRA_ITERATIONS {
        let b = *betas;
        let mut a = SMatrix::<f64, 6, 4>::zeros();
        for i in 0..6 {
            let r = |c: usize| l[(i, c)];
            a[(i, 0)] = 2.0 * r(0) * b[0] + r(1) * b[1] + r(3) * b[2] + r(6) * b[3];
            a[(i, 1)] = r(1) * b[0] + 2.0 * r(2) * b[1] + r(4) * b[2] + r(7) * b[3];
            a[(i, 2)] = r(3) * b[0] + r(4) * b[1] + 2.0 * r(5) * b[2] + r(8) * b[3];
            a[(i, 3)] = r(6) * b[0] + r(7) * b[1] + r(8) * b[2] + 2.0 * r(9) * b[3];
        }
        let Some(svd) = a.try_svd(true, true, f64::EPSILON, 1000) else {
            return;
        };
        let Ok(step) = svd.solve(&residual, 1e-12) else {
            return;
        };
        if !step.iter().all(|v| v.is_finite()) {
            return;
        }
        let candidate = b + step;
        let candidate_residual = beta_residual(l, rho, &candidate);
        let plain = iteration < BETA_GAUSS_NEWTON_ITERATIONS;
        if !plain && candidate_residual.norm_squared() >= residual.norm_squared() {
            return;
        }
        *betas = candidate;
        residual = candidate_residual;
    }
}

/// The pose from the camera control points `Σ βₖ vₖ` (EPnP's `compute_R_and_t`): camera
/// points from the barycentric coordinates, sign fixed so depths are positive, then the
/// absolute orientation between world and camera points.
fn pose_from_betas(
    null_space: &[DVector<f64>],
    betas: &Vector4<f64>,
    alphas: &[Vector4<f64>],
    points_world: &[Vector3<f64>],
) -> Option<SE3> {
    let mut control_camera = [Vector3::zeros(); 4];
    for (j, control) in control_camera.iter_mut().enumerate() {
        *control = (0..4)
            .map(|k| control_of(&null_space[k], j) * betas[k])
            .sum();
    }
    let mut points_camera: Vec<Vector3<f64>> = alphas
        .iter()
        .map(|a| (0..4).map(|j| control_camera[j] * a[j]).sum())
        .collect();
    if points_camera[0].z < 0.0 {
        for p in &mut points_camera {
            *p = -*p;
        }
    }
    rigid_alignment(points_world, &points_camera)
}

/// The rigid transformation `T` minimising `Σ ‖T·wᵢ − cᵢ‖²` (SVD/Kabsch, reflection-safe).
pub fn rigid_alignment(world: &[Vector3<f64>], camera: &[Vector3<f64>]) -> Option<SE3> {
    let n = world.len() as f64;
    if world.is_empty() || world.len() != camera.len() {
        return None;
    }
    let world_mean = world.iter().fold(Vector3::zeros(), |acc, p| acc + p) / n;
    let camera_mean = camera.iter().fold(Vector3::zeros(), |acc, p| acc + p) / n;
    let cross = world
        .iter()
        .zip(camera)
        .fold(Matrix3::zeros(), |acc, (w, c)| {
            acc + (c - camera_mean) * (w - world_mean).transpose()
        });
    if !cross.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = cross.try_svd(true, true, f64::EPSILON, 1000)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    d[(2, 2)] = (u * v_t).determinant().signum();
    let r = u * d * v_t;
    let t = camera_mean - r * world_mean;
    Some(SE3::new(SO3::from_matrix(&r), t))
}

/// Mean reprojection error in pixels (points behind the camera count as infinite).
fn mean_reprojection_error(
    camera: &PinholeCamera,
    pose: &SE3,
    points: &[Vector3<f64>],
    pixels: &[Vector2<f64>],
) -> f64 {
    let total: f64 = points
        .iter()
        .zip(pixels)
        .map(
            |(p, pixel)| match camera.project(&pose.transform_point(p)) {
                Some(projected) => (projected - pixel).norm(),
                None => f64::INFINITY,
            },
        )
        .sum();
    total / points.len() as f64
}

/// ORB-SLAM2's `PnPsolver::SetRansacParameters` arguments.
#[derive(Clone, Debug, PartialEq)]
pub struct PnpRansacParams {
    /// Probability of drawing at least one outlier-free set (0.99).
    pub probability: f64,
    /// Minimum inliers of an accepted pose (relocalisation: 10).
    pub min_inliers: usize,
    /// Maximum RANSAC iterations (300).
    pub max_iterations: usize,
    /// Minimal set size (4).
    pub min_set: usize,
    /// Expected inlier ratio (relocalisation: 0.5).
    pub epsilon: f64,
    /// χ² threshold scaled by each point's σ² (5.991).
    pub chi2_threshold: f64,
}

impl Default for PnpRansacParams {
    /// Relocalisation's `SetRansacParameters(0.99, 10, 300, 4, 0.5, 5.991)`.
    fn default() -> Self {
        Self {
            probability: 0.99,
            min_inliers: 10,
            max_iterations: 300,
            min_set: 4,
            epsilon: 0.5,
            chi2_threshold: 5.991,
        }
    }
}

/// Why a PnP RANSAC could not be set up.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum PnpError {
    /// A parameter is out of range.
    #[error("invalid PnP RANSAC parameter {field}: {reason}")]
    InvalidParameter {
        /// The parameter.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A correspondence has a non-finite coordinate or a non-positive σ².
    #[error("PnP correspondence {index} is not finite or has σ² ≤ 0")]
    BadCorrespondence {
        /// Index of the correspondence.
        index: usize,
    },
}

/// The result of one [`PnpRansac::iterate`] call.
#[derive(Clone, Debug, PartialEq)]
pub struct PnpIteration {
    /// `T_cw` when a pose was found in this call (refined, or the best when exhausted).
    pub pose: Option<SE3>,
    /// Per correspondence: inlier of the returned pose (all false without a pose).
    pub inliers: Vec<bool>,
    /// Number of inliers of the returned pose.
    pub inlier_count: usize,
    /// The RANSAC is exhausted (ORB-SLAM2's `bNoMore`): no further call can succeed.
    pub no_more: bool,
}

/// A final PnP RANSAC pose with its inliers.
#[derive(Clone, Debug, PartialEq)]
pub struct PnpSolution {
    /// `T_cw`.
    pub pose: SE3,
    /// Per correspondence: inlier.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub inlier_count: usize,
    /// RANSAC iterations used.
    pub iterations: usize,
}

/// ORB-SLAM2's `PnPsolver`: RANSAC over EPnP minimal sets with per-point thresholds
/// `σᵢ²·χ²`, stateful across [`iterate`](Self::iterate) calls.
#[derive(Clone, Debug)]
pub struct PnpRansac {
    camera: PinholeCamera,
    correspondences: Vec<PnpCorrespondence>,
    max_errors: Vec<f64>,
    min_inliers: usize,
    min_set: usize,
    max_iterations: usize,
    iterations_done: usize,
    best_inlier_count: usize,
    best_inliers: Vec<bool>,
    best_pose: Option<SE3>,
}

impl PnpRansac {
    /// Sets up the RANSAC like `SetRansacParameters`: the minimum inliers become
    /// `max(min_inliers, ⌊N·ε⌋, min_set)`, ε is raised to `min_inliers / N`, and the iteration
    /// budget is `ceil(log(1−p) / log(1−ε³))` (ORB-SLAM2's exponent 3, although the minimal
    /// set has 4 points) capped at `max_iterations`, at least 1. Per-point thresholds are
    /// `σᵢ²·χ²`.
    pub fn new(
        camera: &PinholeCamera,
        correspondences: &[PnpCorrespondence],
        params: &PnpRansacParams,
    ) -> Result<Self, PnpError> {
        if !(params.probability > 0.0 && params.probability < 1.0) {
            return Err(PnpError::InvalidParameter {
                field: "probability",
                reason: "must be in (0, 1)",
            });
        }
        if params.min_set < 4 {
            return Err(PnpError::InvalidParameter {
                field: "min_set",
                reason: "EPnP needs at least 4 points",
            });
        }
        if !(params.epsilon > 0.0 && params.epsilon <= 1.0) {
            return Err(PnpError::InvalidParameter {
                field: "epsilon",
                reason: "must be in (0, 1]",
            });
        }
        if !is_positive(params.chi2_threshold) {
            return Err(PnpError::InvalidParameter {
                field: "chi2_threshold",
                reason: "must be positive",
            });
        }
        for (index, c) in correspondences.iter().enumerate() {
            let finite = c.point_world.iter().all(|v| v.is_finite())
                && c.pixel.iter().all(|v| v.is_finite());
            if !finite || !is_positive(c.sigma2) {
                return Err(PnpError::BadCorrespondence { index });
            }
        }
        let n = correspondences.len();
        let min_inliers = params
            .min_inliers
            .max((n as f64 * params.epsilon) as usize)
            .max(params.min_set);
        let epsilon = if n > 0 {
            params.epsilon.max(min_inliers as f64 / n as f64)
        } else {
            params.epsilon
        };
        let iterations = if min_inliers == n {
            1
        } else {
            let value = ((1.0 - params.probability).ln() / (1.0 - epsilon.powi(3)).ln()).ceil();
            if value.is_finite() && value > 0.0 {
                value as usize
            } else {
                1
            }
        };
        let max_iterations = iterations.min(params.max_iterations).max(1);
        Ok(Self {
            camera: *camera,
            max_errors: correspondences
                .iter()
                .map(|c| c.sigma2 * params.chi2_threshold)
                .collect(),
            correspondences: correspondences.to_vec(),
            min_inliers,
            min_set: params.min_set,
            max_iterations,
            iterations_done: 0,
            best_inlier_count: 0,
            best_inliers: vec![false; n],
            best_pose: None,
        })
    }

    /// The iteration budget after `SetRansacParameters`' adjustment.
    pub fn max_iterations(&self) -> usize {
        self.max_iterations
    }

    /// The minimum inliers after `SetRansacParameters`' adjustment.
    pub fn min_inliers(&self) -> usize {
        self.min_inliers
    }

    /// Runs up to `iterations` more RANSAC iterations (ORB-SLAM2's `iterate`): each draws a
    /// minimal set, solves EPnP, counts inliers; a hypothesis with at least the minimum inliers
    /// is refined on its inliers and returned if the refinement keeps more than the minimum.
    /// When the budget is spent the best hypothesis so far is returned if good enough.
    pub fn iterate(&mut self, iterations: usize, rng: &mut SeededRng) -> PnpIteration {
        let n = self.correspondences.len();
        let failure = |no_more: bool| PnpIteration {
            pose: None,
            inliers: vec![false; n],
            inlier_count: 0,
            no_more,
        };
        if n < self.min_inliers {
            return failure(true);
        }
        let all: Vec<usize> = (0..n).collect();
        let mut current = 0;
        // ORB-SLAM2's loop condition is `mnIterations < mRansacMaxIts || nCurrentIterations <
        // nIterations`: a call keeps going until the whole budget is spent (or a pose is
        // refined), and once it is spent every further call still runs `iterations` more.
        while self.iterations_done < self.max_iterations || current < iterations {
            current += 1;
            self.iterations_done += 1;
            let set = rng.draw_set(&all, self.min_set);
            let Some(pose) = self.solve_subset(&set) else {
                continue;
            };
            let (count, inliers) = self.check_inliers(&pose);
            if count >= self.min_inliers {
                if count > self.best_inlier_count {
                    self.best_inlier_count = count;
                    self.best_inliers = inliers;
                    self.best_pose = Some(pose);
                }
                if let Some(refined) = self.refine() {
                    return refined;
                }
            }
        }
        if self.iterations_done >= self.max_iterations {
            if let (Some(pose), true) = (self.best_pose, self.best_inlier_count >= self.min_inliers)
            {
                return PnpIteration {
                    pose: Some(pose),
                    inliers: self.best_inliers.clone(),
                    inlier_count: self.best_inlier_count,
                    no_more: true,
                };
            }
            return failure(true);
        }
        failure(false)
    }

    /// EPnP on the correspondences `set`.
    fn solve_subset(&self, set: &[usize]) -> Option<SE3> {
        let world: Vec<Vector3<f64>> = set
            .iter()
            .map(|&i| self.correspondences[i].point_world)
            .collect();
        let pixels: Vec<Vector2<f64>> =
            set.iter().map(|&i| self.correspondences[i].pixel).collect();
        epnp(&self.camera, &world, &pixels)
    }

    /// Inliers of `pose`: squared reprojection error below `σᵢ²·χ²` (ORB-SLAM2's `CheckInliers`).
    fn check_inliers(&self, pose: &SE3) -> (usize, Vec<bool>) {
        let inliers: Vec<bool> = self
            .correspondences
            .iter()
            .zip(&self.max_errors)
            .map(|(c, max_error)| {
                let p = pose.transform_point(&c.point_world);
                let inv_z = 1.0 / p.z;
                let u = self.camera.cx + self.camera.fx * p.x * inv_z;
                let v = self.camera.cy + self.camera.fy * p.y * inv_z;
                let error2 = (c.pixel.x - u).powi(2) + (c.pixel.y - v).powi(2);
                error2 < *max_error
            })
            .collect();
        (inliers.iter().filter(|&&b| b).count(), inliers)
    }

    /// EPnP on all inliers of the best hypothesis; accepted when it keeps more than the
    /// minimum inliers (ORB-SLAM2's `Refine`).
    fn refine(&self) -> Option<PnpIteration> {
        let set: Vec<usize> = (0..self.best_inliers.len())
            .filter(|&i| self.best_inliers[i])
            .collect();
        let pose = self.solve_subset(&set)?;
        let (count, inliers) = self.check_inliers(&pose);
        (count > self.min_inliers).then_some(PnpIteration {
            pose: Some(pose),
            inliers,
            inlier_count: count,
            no_more: false,
        })
    }

    /// RANSAC iterations done so far.
    pub fn iterations_done(&self) -> usize {
        self.iterations_done
    }

    /// Inliers of the best hypothesis so far that reached the minimum (0 if none did).
    pub fn best_inlier_count(&self) -> usize {
        self.best_inlier_count
    }
}

/// Relocalisation's use of the PnP RANSAC: calls of `iterations_per_call` (ORB-SLAM2: 5)
/// until a pose is found or the RANSAC is exhausted; `Ok(None)` when no pose was found.
pub fn solve_pnp_ransac(
    camera: &PinholeCamera,
    correspondences: &[PnpCorrespondence],
    params: &PnpRansacParams,
    iterations_per_call: usize,
    rng: &mut SeededRng,
) -> Result<Option<PnpSolution>, PnpError> {
    let mut ransac = PnpRansac::new(camera, correspondences, params)?;
    let per_call = iterations_per_call.max(1);
    Ok(iterate_until_found(|| {
        let result = ransac.iterate(per_call, rng);
        let solution = result.pose.map(|pose| PnpSolution {
            pose,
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
    fn rigid_alignment_recovers_a_rotation_and_translation() {
        let truth = SE3::new(
            SO3::exp(&Vector3::new(0.3, -0.2, 0.9)),
            Vector3::new(0.1, 2.0, -1.0),
        );
        let world = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.2),
            Vector3::new(0.0, 1.0, -0.3),
            Vector3::new(0.5, 0.5, 1.0),
        ];
        let camera: Vec<Vector3<f64>> = world.iter().map(|p| truth.transform_point(p)).collect();
        let estimate = rigid_alignment(&world, &camera).unwrap();
        assert_relative_eq!(estimate.matrix(), truth.matrix(), epsilon = 1e-12);
    }

    #[test]
    fn ransac_parameters_follow_orbslam2() {
        let camera = PinholeCamera::new(500.0, 500.0, 320.0, 240.0);
        let correspondences: Vec<PnpCorrespondence> = (0..12)
            .map(|i| PnpCorrespondence {
                point_world: Vector3::new(i as f64, 0.0, 5.0),
                pixel: Vector2::new(i as f64, 0.0),
                sigma2: 1.44,
            })
            .collect();
        // 12 correspondences: min inliers max(10, 6, 4) = 10, ε = 10/12.
        let ransac =
            PnpRansac::new(&camera, &correspondences, &PnpRansacParams::default()).unwrap();
        assert_eq!(ransac.min_inliers(), 10);
        let expected = ((0.01f64).ln() / (1.0 - (10.0f64 / 12.0).powi(3)).ln()).ceil() as usize;
        assert_eq!(ransac.max_iterations(), expected);
        let params = PnpRansacParams {
            min_set: 3,
            ..PnpRansacParams::default()
        };
        assert!(PnpRansac::new(&camera, &correspondences, &params).is_err());
    }
}
