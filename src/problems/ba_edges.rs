//! The residual functions of the bundle-adjustment tasks with g2o's analytic Jacobians
//! (`types_six_dof_expmap.cpp`, orbslam2-problems.md §2.5):
//!
//! | type | parameters | residual |
//! |---|---|---|
//! | [`MonoProjection`] (`EdgeSE3ProjectXYZ`) | `[point (R³), pose (SE3)]` | `z − [u, v]` (2) |
//! | [`StereoProjection`] (`EdgeStereoSE3ProjectXYZ`) | `[point, pose]` | `z − [u, v, u − bf/z]` (3) |
//! | [`MonoPoseOnly`] (`EdgeSE3ProjectXYZOnlyPose`) | `[pose]`, point constant | 2 |
//! | [`StereoPoseOnly`] (`EdgeStereoSE3ProjectXYZOnlyPose`) | `[pose]`, point constant | 3 |
//!
//! With `p = T_cw·X = (x, y, z)`, `u = fx·x/z + cx`, `v = fy·y/z + cy`. Pose Jacobians are for
//! the left perturbation `T ← exp(δ)·T`, `δ = [ω, υ]`. A point at depth `z ≤ 0` is still
//! evaluated (ORB-SLAM2 keeps such edges in the solve and flags them afterwards); only a depth
//! whose magnitude is below [`MIN_ABS_DEPTH`] is replaced by ±[`MIN_ABS_DEPTH`] so that the
//! residual never becomes infinite or NaN.

use nalgebra::{Matrix2x3, Matrix2x6, Matrix3, Vector3};

use super::ba_types::BaCamera;
use crate::geometry::SE3;
use crate::solver::{
    write_row_major, Information, JacobianSlots, Problem, ResidualBlockId, ResidualFunction,
};

/// Depths closer to 0 than this are clamped (keeping the sign, + for exactly 0).
pub const MIN_ABS_DEPTH: f64 = 1e-12;

/// Intrinsics used by the projection edges.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length x.
    pub fx: f64,
    /// Focal length y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Baseline × fx.
    pub bf: f64,
}

impl From<&BaCamera> for Intrinsics {
    fn from(c: &BaCamera) -> Self {
        Intrinsics {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            bf: c.bf,
        }
    }
}

fn safe_depth(z: f64) -> f64 {
    if z.abs() >= MIN_ABS_DEPTH {
        z
    } else if z < 0.0 {
        -MIN_ABS_DEPTH
    } else {
        MIN_ABS_DEPTH
    }
}

/// `T·X` for a pose stored as `[t, q]` and a point `[x, y, z]`.
fn camera_point(pose: &[f64], point: &[f64]) -> (SE3, Vector3<f64>) {
    let t = SE3::from_storage(pose);
    let p = t.transform_point(&Vector3::new(point[0], point[1], point[2]));
    (t, p)
}

/// The monocular pose Jacobian rows of g2o (`EdgeSE3ProjectXYZ::linearizeOplus`, `_jacobianOplusXj`).
fn mono_pose_jacobian(k: &Intrinsics, p: &Vector3<f64>) -> Matrix2x6<f64> {
    let (x, y) = (p.x, p.y);
    let z = safe_depth(p.z);
    let invz = 1.0 / z;
    let invz_2 = invz * invz;
    Matrix2x6::new(
        x * y * invz_2 * k.fx,
        -(1.0 + (x * x * invz_2)) * k.fx,
        y * invz * k.fx,
        -invz * k.fx,
        0.0,
        x * invz_2 * k.fx,
        (1.0 + y * y * invz_2) * k.fy,
        -x * y * invz_2 * k.fy,
        -x * invz * k.fy,
        0.0,
        -invz * k.fy,
        y * invz_2 * k.fy,
    )
}

/// `−(1/z)·[[fx, 0, −fx·x/z], [0, fy, −fy·y/z]]` (to be multiplied by R for the point Jacobian).
fn mono_point_factor(k: &Intrinsics, p: &Vector3<f64>) -> Matrix2x3<f64> {
    let z = safe_depth(p.z);
    let z2 = z * z;
    Matrix2x3::new(
        -k.fx / z,
        0.0,
        k.fx * p.x / z2,
        0.0,
        -k.fy / z,
        k.fy * p.y / z2,
    )
}

fn project_mono(k: &Intrinsics, p: &Vector3<f64>) -> [f64; 2] {
    let z = safe_depth(p.z);
    [k.fx * p.x / z + k.cx, k.fy * p.y / z + k.cy]
}

fn project_stereo(k: &Intrinsics, p: &Vector3<f64>) -> [f64; 3] {
    let z = safe_depth(p.z);
    let u = k.fx * p.x / z + k.cx;
    [u, k.fy * p.y / z + k.cy, u - k.bf / z]
}

/// Stereo pose Jacobian: the monocular rows plus row 3 = row 1 − (bf/z²)·[y, −x, 0, 0, 0, 1].
fn stereo_pose_jacobian(k: &Intrinsics, p: &Vector3<f64>) -> nalgebra::Matrix3x6<f64> {
    let mono = mono_pose_jacobian(k, p);
    let z = safe_depth(p.z);
    let bf_z2 = k.bf / (z * z);
    let mut j = nalgebra::Matrix3x6::zeros();
    j.fixed_view_mut::<2, 6>(0, 0).copy_from(&mono);
    j[(2, 0)] = mono[(0, 0)] - bf_z2 * p.y;
    j[(2, 1)] = mono[(0, 1)] + bf_z2 * p.x;
    j[(2, 2)] = mono[(0, 2)];
    j[(2, 3)] = mono[(0, 3)];
    j[(2, 4)] = 0.0;
    j[(2, 5)] = mono[(0, 5)] - bf_z2;
    j
}

/// Stereo point Jacobian: the monocular rows plus row 3 = row 1 − (bf/z²)·R(3,:).
fn stereo_point_jacobian(k: &Intrinsics, p: &Vector3<f64>, r: &Matrix3<f64>) -> Matrix3<f64> {
    let mono = mono_point_factor(k, p) * r;
    let z = safe_depth(p.z);
    let bf_z2 = k.bf / (z * z);
    let mut j = Matrix3::zeros();
    j.fixed_view_mut::<2, 3>(0, 0).copy_from(&mono);
    for c in 0..3 {
        j[(2, c)] = mono[(0, c)] - bf_z2 * r[(2, c)];
    }
    j
}

/// Monocular projection of a point (parameter 0, R³) by a keyframe pose (parameter 1, SE3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonoProjection {
    /// Observed undistorted pixel `[u, v]`.
    pub observed: [f64; 2],
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

impl ResidualFunction for MonoProjection {
    fn residual_size(&self) -> usize {
        2
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let (pose, p) = camera_point(params[1], params[0]);
        let predicted = project_mono(&self.intrinsics, &p);
        residual[0] = self.observed[0] - predicted[0];
        residual[1] = self.observed[1] - predicted[1];
        if let Some(slots) = jacobians {
            if let Some(j) = slots[0].as_deref_mut() {
                let jp = mono_point_factor(&self.intrinsics, &p) * pose.rotation().matrix();
                write_row_major(&jp, j);
            }
            if let Some(j) = slots[1].as_deref_mut() {
                write_row_major(&mono_pose_jacobian(&self.intrinsics, &p), j);
            }
        }
        true
    }
}

/// Stereo / RGB-D projection of a point (parameter 0) by a keyframe pose (parameter 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoProjection {
    /// Observed `[u, v, u_right]`.
    pub observed: [f64; 3],
    /// Camera intrinsics and bf.
    pub intrinsics: Intrinsics,
}

impl ResidualFunction for StereoProjection {
    fn residual_size(&self) -> usize {
        3
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let (pose, p) = camera_point(params[1], params[0]);
        let predicted = project_stereo(&self.intrinsics, &p);
        for i in 0..3 {
            residual[i] = self.observed[i] - predicted[i];
        }
        if let Some(slots) = jacobians {
            if let Some(j) = slots[0].as_deref_mut() {
                let jp = stereo_point_jacobian(&self.intrinsics, &p, &pose.rotation().matrix());
                write_row_major(&jp, j);
            }
            if let Some(j) = slots[1].as_deref_mut() {
                write_row_major(&stereo_pose_jacobian(&self.intrinsics, &p), j);
            }
        }
        true
    }
}

/// Monocular projection of a constant world point by the only parameter, a pose (SE3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonoPoseOnly {
    /// The world point (constant).
    pub point: [f64; 3],
    /// Observed `[u, v]`.
    pub observed: [f64; 2],
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

impl ResidualFunction for MonoPoseOnly {
    fn residual_size(&self) -> usize {
        2
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let (_, p) = camera_point(params[0], &self.point);
        let predicted = project_mono(&self.intrinsics, &p);
        residual[0] = self.observed[0] - predicted[0];
        residual[1] = self.observed[1] - predicted[1];
        if let Some(slots) = jacobians {
            if let Some(j) = slots[0].as_deref_mut() {
                write_row_major(&mono_pose_jacobian(&self.intrinsics, &p), j);
            }
        }
        true
    }
}

/// Stereo projection of a constant world point by the only parameter, a pose (SE3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoPoseOnly {
    /// The world point (constant).
    pub point: [f64; 3],
    /// Observed `[u, v, u_right]`.
    pub observed: [f64; 3],
    /// Camera intrinsics and bf.
    pub intrinsics: Intrinsics,
}

impl ResidualFunction for StereoPoseOnly {
    fn residual_size(&self) -> usize {
        3
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let (_, p) = camera_point(params[0], &self.point);
        let predicted = project_stereo(&self.intrinsics, &p);
        for i in 0..3 {
            residual[i] = self.observed[i] - predicted[i];
        }
        if let Some(slots) = jacobians {
            if let Some(j) = slots[0].as_deref_mut() {
                write_row_major(&stereo_pose_jacobian(&self.intrinsics, &p), j);
            }
        }
        true
    }
}

/// g2o's `chi2()` of a residual block at the problem's current values: `eᵀΩe` (no kernel),
/// computed fresh (not g2o's stale cache, orbslam2-problems.md §2.10).
pub fn residual_chi2(problem: &Problem, id: ResidualBlockId) -> f64 {
    let block = problem.residual_block(id);
    let params: Vec<&[f64]> = block
        .parameters
        .iter()
        .map(|&p| problem.parameters(p))
        .collect();
    let mut residual = vec![0.0; block.function.residual_size()];
    if !block.function.evaluate(&params, &mut residual, None) {
        return f64::INFINITY;
    }
    match &block.information {
        Information::Identity => residual.iter().map(|r| r * r).sum(),
        Information::Isotropic(w) => w * residual.iter().map(|r| r * r).sum::<f64>(),
        Information::Full(m) => {
            let e = nalgebra::DVector::from_column_slice(&residual);
            (e.transpose() * m * &e)[(0, 0)]
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::solver::lie::SE3Manifold;
    use crate::solver::{Euclidean, Manifold};
    use nalgebra::Vector6;

    const K: Intrinsics = Intrinsics {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
        bf: 40.0,
    };

    /// Central differences on each block's manifold, row-major per block.
    fn numeric_jacobians(
        f: &dyn ResidualFunction,
        params: &[Vec<f64>],
        manifolds: &[Arc<dyn Manifold>],
        h: f64,
    ) -> Vec<Vec<f64>> {
        let m = f.residual_size();
        let mut out = Vec::new();
        for (b, manifold) in manifolds.iter().enumerate() {
            let n = manifold.tangent_size();
            let mut jac = vec![0.0; m * n];
            for d in 0..n {
                let eval = |sign: f64| {
                    let mut delta = vec![0.0; n];
                    delta[d] = sign * h;
                    let mut moved = params[b].clone();
                    manifold.plus(&params[b], &delta, &mut moved);
                    let mut all: Vec<Vec<f64>> = params.to_vec();
                    all[b] = moved;
                    let refs: Vec<&[f64]> = all.iter().map(|v| v.as_slice()).collect();
                    let mut r = vec![0.0; m];
                    assert!(f.evaluate(&refs, &mut r, None));
                    r
                };
                let plus = eval(1.0);
                let minus = eval(-1.0);
                for i in 0..m {
                    jac[i * n + d] = (plus[i] - minus[i]) / (2.0 * h);
                }
            }
            out.push(jac);
        }
        out
    }

    fn analytic_jacobians(
        f: &dyn ResidualFunction,
        params: &[Vec<f64>],
        manifolds: &[Arc<dyn Manifold>],
    ) -> Vec<Vec<f64>> {
        let m = f.residual_size();
        let mut jacs: Vec<Vec<f64>> = manifolds
            .iter()
            .map(|mf| vec![0.0; m * mf.tangent_size()])
            .collect();
        let refs: Vec<&[f64]> = params.iter().map(|v| v.as_slice()).collect();
        let mut r = vec![0.0; m];
        let mut slots: Vec<Option<&mut [f64]>> =
            jacs.iter_mut().map(|j| Some(j.as_mut_slice())).collect();
        assert!(f.evaluate(&refs, &mut r, Some(&mut slots)));
        assert!(r.iter().all(|v| v.is_finite()));
        jacs
    }

    fn assert_jacobians_match(
        f: &dyn ResidualFunction,
        params: &[Vec<f64>],
        manifolds: &[Arc<dyn Manifold>],
    ) {
        let analytic = analytic_jacobians(f, params, manifolds);
        let numeric = numeric_jacobians(f, params, manifolds, 1e-6);
        for (a_block, n_block) in analytic.iter().zip(&numeric) {
            let scale = n_block.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for (a, n) in a_block.iter().zip(n_block) {
                assert!(
                    (a - n).abs() <= 1e-6 * scale,
                    "analytic {a} vs numeric {n} (scale {scale})\n{analytic:?}\n{numeric:?}"
                );
            }
        }
    }

    fn test_pose() -> Vec<f64> {
        SE3::exp(&Vector6::new(0.1, -0.2, 0.05, 0.3, -0.1, 0.2))
            .to_storage()
            .to_vec()
    }

    fn manifolds_binary() -> Vec<Arc<dyn Manifold>> {
        vec![Arc::new(Euclidean(3)), Arc::new(SE3Manifold)]
    }

    #[test]
    fn mono_projection_jacobians_match_finite_differences() {
        let edge = MonoProjection {
            observed: [300.0, 200.0],
            intrinsics: K,
        };
        for point in [[0.3, -0.2, 3.0], [-1.0, 0.5, 1.5], [2.0, 1.0, 6.0]] {
            assert_jacobians_match(&edge, &[point.to_vec(), test_pose()], &manifolds_binary());
        }
    }

    #[test]
    fn stereo_projection_jacobians_match_finite_differences() {
        let edge = StereoProjection {
            observed: [300.0, 200.0, 290.0],
            intrinsics: K,
        };
        for point in [[0.3, -0.2, 3.0], [-1.0, 0.5, 1.5], [2.0, 1.0, 6.0]] {
            assert_jacobians_match(&edge, &[point.to_vec(), test_pose()], &manifolds_binary());
        }
    }

    #[test]
    fn pose_only_jacobians_match_finite_differences() {
        let manifolds: Vec<Arc<dyn Manifold>> = vec![Arc::new(SE3Manifold)];
        for point in [[0.3, -0.2, 3.0], [-1.0, 0.5, 1.5]] {
            let mono = MonoPoseOnly {
                point,
                observed: [310.0, 250.0],
                intrinsics: K,
            };
            assert_jacobians_match(&mono, &[test_pose()], &manifolds);
            let stereo = StereoPoseOnly {
                point,
                observed: [310.0, 250.0, 300.0],
                intrinsics: K,
            };
            assert_jacobians_match(&stereo, &[test_pose()], &manifolds);
        }
    }

    #[test]
    fn pose_only_and_binary_edges_agree() {
        let point = [0.4, 0.1, 2.5];
        let binary = StereoProjection {
            observed: [330.0, 260.0, 320.0],
            intrinsics: K,
        };
        let unary = StereoPoseOnly {
            point,
            observed: binary.observed,
            intrinsics: K,
        };
        let pose = test_pose();
        let jb = analytic_jacobians(
            &binary,
            &[point.to_vec(), pose.clone()],
            &manifolds_binary(),
        );
        let ju = analytic_jacobians(&unary, &[pose], &[Arc::new(SE3Manifold)]);
        assert_eq!(jb[1], ju[0]);
    }

    #[test]
    fn points_behind_or_at_the_camera_stay_finite() {
        let pose = SE3::identity().to_storage().to_vec();
        for point in [[0.2, 0.1, -2.0], [0.2, 0.1, 0.0], [0.0, 0.0, -0.0]] {
            let mono = MonoProjection {
                observed: [300.0, 200.0],
                intrinsics: K,
            };
            let j = analytic_jacobians(&mono, &[point.to_vec(), pose.clone()], &manifolds_binary());
            assert!(j.iter().flatten().all(|v| v.is_finite()));
            let stereo = StereoProjection {
                observed: [300.0, 200.0, 290.0],
                intrinsics: K,
            };
            let j = analytic_jacobians(
                &stereo,
                &[point.to_vec(), pose.clone()],
                &manifolds_binary(),
            );
            assert!(j.iter().flatten().all(|v| v.is_finite()));
        }
        // Behind the camera the residual is the plain formula with the negative depth.
        let mono = MonoPoseOnly {
            point: [1.0, 0.0, -2.0],
            observed: [0.0, 0.0],
            intrinsics: K,
        };
        let mut r = [0.0; 2];
        assert!(mono.evaluate(&[&pose], &mut r, None));
        assert_eq!(r[0], -(K.fx * 1.0 / -2.0 + K.cx));
    }
}
