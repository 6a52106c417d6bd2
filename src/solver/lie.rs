//! Lie-group manifolds for the engine's parameter blocks: SE(2), SO(3), SE(3) and Sim(3).
//!
//! Every manifold uses the left-multiplicative update of g2o, `x ← exp(δ)·x`, with the
//! group exponential of [`crate::geometry`], except the two SE(2) charts of the 2-D pose
//! graphs, which follow the libraries they are compared with: [`SE2RightManifold`]
//! (`x ← x·exp(δ)`, GTSAM's `Pose2::retract`) and [`SE2G2oManifold`] (g2o's `VertexSE2`:
//! `[x + δx, y + δy, θ + δθ]`, θ wrapped). Storage and tangent layouts:
//!
//! | manifold | storage (ambient) | tangent |
//! |---|---|---|
//! | [`SE2Manifold`] | `[x, y, θ]` (g2o `VERTEX_SE2`) | `[υx, υy, ω]` (GTSAM `Pose2` order) |
//! | [`SE2RightManifold`] | as `SE2Manifold` | as `SE2Manifold`, right-multiplicative |
//! | [`SE2G2oManifold`] | as `SE2Manifold` | `[δx, δy, δθ]` in the world frame |
//! | [`SO3Manifold`] | `[qx, qy, qz, qw]` | `[ωx, ωy, ωz]` |
//! | [`SE3Manifold`] | `[tx, ty, tz, qx, qy, qz, qw]` (`SE3::to_storage`) | `[ω, υ]` |
//! | [`Sim3Manifold`] | `[t(3), q(4), s]` (`Sim3::to_storage`) | `[ω, υ, σ]`, `s = e^σ` |
//! | [`Sim3G2oManifold`] | as `Sim3Manifold` | as `Sim3Manifold`, updated with `Sim3::exp_g2o` |
//!
//! SE(2) takes translation first so that its tangent (and so the Lie-log residual of
//! `problems::posegraph`) lines up with GTSAM's `Pose2` and with the information ordering of
//! g2o's `EDGE_SE2`; the choice of left vs right update does not change any optimum.

use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector6};

use super::problem::Manifold;
use crate::geometry::se2::SE2;
use crate::geometry::{Sim3, Vector7, SE3, SO3};

/// SE(2) with storage `[x, y, θ]` and tangent `[υx, υy, ω]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SE2Manifold;

impl Manifold for SE2Manifold {
    fn ambient_size(&self) -> usize {
        3
    }

    fn tangent_size(&self) -> usize {
        3
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        let updated = SE2::exp(&Vector3::new(delta[0], delta[1], delta[2])) * SE2::from_storage(x);
        out[..3].copy_from_slice(&updated.to_storage());
    }

    fn name(&self) -> &'static str {
        "SE2"
    }
}

/// SE(2) with the right-multiplicative update `x ← x·exp(δ)` of GTSAM's `Pose2::retract`
/// (storage and tangent as [`SE2Manifold`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SE2RightManifold;

impl Manifold for SE2RightManifold {
    fn ambient_size(&self) -> usize {
        3
    }

    fn tangent_size(&self) -> usize {
        3
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        let updated = SE2::from_storage(x) * SE2::exp(&Vector3::new(delta[0], delta[1], delta[2]));
        out[..3].copy_from_slice(&updated.to_storage());
    }

    fn name(&self) -> &'static str {
        "SE2-right"
    }
}

/// SE(2) with g2o's `VertexSE2::oplusImpl`: the translation and the angle are incremented in
/// the world frame, `[x + δx, y + δy, θ + δθ]`, θ wrapped to (−π, π].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SE2G2oManifold;

impl Manifold for SE2G2oManifold {
    fn ambient_size(&self) -> usize {
        3
    }

    fn tangent_size(&self) -> usize {
        3
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        let updated = SE2::new(
            x[2] + delta[2],
            nalgebra::Vector2::new(x[0] + delta[0], x[1] + delta[1]),
        );
        out[..3].copy_from_slice(&updated.to_storage());
    }

    fn name(&self) -> &'static str {
        "SE2-g2o"
    }
}

/// SO(3) with storage `[qx, qy, qz, qw]` (unit quaternion, w ≥ 0) and tangent ω.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SO3Manifold;

impl SO3Manifold {
    /// The rotation stored in `x` (`[qx, qy, qz, qw]`, normalised here).
    pub fn from_storage(x: &[f64]) -> SO3 {
        SO3::from_quaternion(UnitQuaternion::from_quaternion(Quaternion::new(
            x[3], x[0], x[1], x[2],
        )))
    }

    /// Storage `[qx, qy, qz, qw]` of a rotation.
    pub fn to_storage(rotation: &SO3) -> [f64; 4] {
        let q = rotation.quaternion();
        [q.i, q.j, q.k, q.w]
    }
}

impl Manifold for SO3Manifold {
    fn ambient_size(&self) -> usize {
        4
    }

    fn tangent_size(&self) -> usize {
        3
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        let updated = SO3::exp(&Vector3::new(delta[0], delta[1], delta[2])) * Self::from_storage(x);
        out[..4].copy_from_slice(&Self::to_storage(&updated));
    }

    fn name(&self) -> &'static str {
        "SO3"
    }
}

/// SE(3) with storage `[tx, ty, tz, qx, qy, qz, qw]` and tangent `[ω, υ]`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SE3Manifold;

impl Manifold for SE3Manifold {
    fn ambient_size(&self) -> usize {
        7
    }

    fn tangent_size(&self) -> usize {
        6
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        let updated = SE3::exp(&Vector6::from_column_slice(&delta[..6])) * SE3::from_storage(x);
        out[..7].copy_from_slice(&updated.to_storage());
    }

    fn name(&self) -> &'static str {
        "SE3"
    }
}

/// Sim(3) with storage `[t(3), q(4), s]` and tangent `[ω, υ, σ]`; with `fix_scale` the σ
/// component of every update is ignored (g2o's `_fix_scale`, used for stereo / RGB-D).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sim3Manifold {
    /// Hold the scale constant (the update's σ is set to 0).
    pub fix_scale: bool,
}

impl Manifold for Sim3Manifold {
    fn ambient_size(&self) -> usize {
        8
    }

    fn tangent_size(&self) -> usize {
        7
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        sim3_left_plus(Sim3::exp, self.fix_scale, x, delta, out);
    }

    fn name(&self) -> &'static str {
        if self.fix_scale {
            "Sim3(fixed scale)"
        } else {
            "Sim3"
        }
    }
}

/// `out = exp(δ)·x` on Sim(3) storage with the given exponential; σ zeroed when `fix_scale`.
fn sim3_left_plus(
    exp: fn(&Vector7<f64>) -> Sim3,
    fix_scale: bool,
    x: &[f64],
    delta: &[f64],
    out: &mut [f64],
) {
    let mut step = Vector7::from_column_slice(&delta[..7]);
    if fix_scale {
        step[6] = 0.0;
    }
    let updated = exp(&step) * Sim3::from_storage(x);
    out[..8].copy_from_slice(&updated.to_storage());
}

/// Sim(3) like [`Sim3Manifold`] but updated with g2o's own exponential as bundled with
/// ORB-SLAM2 ([`Sim3::exp_g2o`], small-angle coefficient bug included), as
/// `VertexSim3Expmap::oplusImpl` does: `S ← exp_g2o(δ)·S`, σ zeroed when `fix_scale`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sim3G2oManifold {
    /// Hold the scale constant (the update's σ is set to 0).
    pub fix_scale: bool,
}

impl Manifold for Sim3G2oManifold {
    fn ambient_size(&self) -> usize {
        8
    }

    fn tangent_size(&self) -> usize {
        7
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        sim3_left_plus(Sim3::exp_g2o, self.fix_scale, x, delta, out);
    }

    fn name(&self) -> &'static str {
        if self.fix_scale {
            "Sim3-g2o(fixed scale)"
        } else {
            "Sim3-g2o"
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn plus(m: &dyn Manifold, x: &[f64], d: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; m.ambient_size()];
        m.plus(x, d, &mut out);
        out
    }

    #[test]
    fn zero_update_is_identity() {
        let se3 = SE3::exp(&Vector6::new(0.1, -0.2, 0.3, 1.0, 2.0, 3.0)).to_storage();
        let out = plus(&SE3Manifold, &se3, &[0.0; 6]);
        for (a, b) in out.iter().zip(se3.iter()) {
            assert_relative_eq!(a, b, epsilon = 1e-12);
        }
        let se2 = [1.0, 2.0, 0.5];
        let out = plus(&SE2Manifold, &se2, &[0.0; 3]);
        assert_relative_eq!(out.as_slice(), se2.as_slice(), epsilon = 1e-12);
    }

    #[test]
    fn se3_update_is_left_multiplicative() {
        let x = SE3::exp(&Vector6::new(0.3, 0.1, -0.4, 0.5, -1.0, 2.0));
        let d = Vector6::new(0.01, -0.02, 0.03, 0.1, 0.2, -0.3);
        let out = plus(&SE3Manifold, &x.to_storage(), d.as_slice());
        let expected = (SE3::exp(&d) * x).matrix();
        assert_relative_eq!(SE3::from_storage(&out).matrix(), expected, epsilon = 1e-12);
    }

    #[test]
    fn se2_update_is_left_multiplicative() {
        let x = SE2::new(0.7, nalgebra::Vector2::new(1.0, -2.0));
        let d = Vector3::new(0.3, -0.1, 0.2);
        let out = plus(&SE2Manifold, &x.to_storage(), d.as_slice());
        let expected = (SE2::exp(&d) * x).matrix();
        assert_relative_eq!(SE2::from_storage(&out).matrix(), expected, epsilon = 1e-12);
    }

    #[test]
    fn se2_right_update_is_right_multiplicative() {
        let x = SE2::new(0.7, nalgebra::Vector2::new(1.0, -2.0));
        let d = Vector3::new(0.3, -0.1, 0.2);
        let out = plus(&SE2RightManifold, &x.to_storage(), d.as_slice());
        let expected = (x * SE2::exp(&d)).matrix();
        assert_relative_eq!(SE2::from_storage(&out).matrix(), expected, epsilon = 1e-12);
        let left = plus(&SE2Manifold, &x.to_storage(), d.as_slice());
        assert!(
            (left[0] - out[0]).abs() > 0.1,
            "left and right updates differ"
        );
    }

    #[test]
    fn se2_g2o_update_adds_in_the_world_frame_and_wraps_the_angle() {
        let out = plus(&SE2G2oManifold, &[10.0, -20.0, 3.0], &[0.5, 0.25, 0.5]);
        assert_relative_eq!(out[0], 10.5, epsilon = 1e-12);
        assert_relative_eq!(out[1], -19.75, epsilon = 1e-12);
        assert_relative_eq!(out[2], 3.5 - 2.0 * std::f64::consts::PI, epsilon = 1e-12);
        assert_eq!(SE2G2oManifold.name(), "SE2-g2o");
        assert_eq!(SE2RightManifold.name(), "SE2-right");
    }

    #[test]
    fn so3_update_is_left_multiplicative() {
        let x = SO3::exp(&Vector3::new(0.4, -0.3, 1.2));
        let d = Vector3::new(0.05, 0.1, -0.2);
        let out = plus(&SO3Manifold, &SO3Manifold::to_storage(&x), d.as_slice());
        let expected = (SO3::exp(&d) * x).matrix();
        assert_relative_eq!(
            SO3Manifold::from_storage(&out).matrix(),
            expected,
            epsilon = 1e-12
        );
    }

    #[test]
    fn sim3_fixed_scale_ignores_sigma() {
        let x = Sim3::new(
            SO3::exp(&Vector3::new(0.1, 0.2, 0.3)),
            Vector3::new(1.0, 2.0, 3.0),
            2.0,
        );
        let d = [0.01, 0.02, 0.03, 0.1, 0.2, 0.3, 0.5];
        let fixed = plus(&Sim3Manifold { fix_scale: true }, &x.to_storage(), &d);
        assert_relative_eq!(fixed[7], 2.0, epsilon = 1e-12);
        let free = plus(&Sim3Manifold { fix_scale: false }, &x.to_storage(), &d);
        assert_relative_eq!(free[7], 2.0 * 0.5f64.exp(), epsilon = 1e-12);
        let expected = (Sim3::exp(&Vector7::from_column_slice(&d)) * x).matrix();
        assert_relative_eq!(
            Sim3::from_storage(&free).matrix(),
            expected,
            epsilon = 1e-12
        );
    }

    #[test]
    fn sizes_and_names() {
        assert_eq!(
            (SE2Manifold.ambient_size(), SE2Manifold.tangent_size()),
            (3, 3)
        );
        assert_eq!(
            (SO3Manifold.ambient_size(), SO3Manifold.tangent_size()),
            (4, 3)
        );
        assert_eq!(
            (SE3Manifold.ambient_size(), SE3Manifold.tangent_size()),
            (7, 6)
        );
        let sim3 = Sim3Manifold::default();
        assert_eq!((sim3.ambient_size(), sim3.tangent_size()), (8, 7));
        assert_eq!(SE3Manifold.name(), "SE3");
    }
}
