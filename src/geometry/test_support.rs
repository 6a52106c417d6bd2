//! Proptest strategies and comparison helpers shared by the geometry tests.

use std::f64::consts::PI;

use nalgebra::{Matrix4, SMatrix, Vector3};
use proptest::prelude::*;

use super::{Sim3, Vector7, SE3, SO3};

/// A uniformly distributed unit vector (Archimedes: uniform height and azimuth), plus the
/// coordinate axes, whose many exact zeros exercise special cases.
pub fn direction() -> impl Strategy<Value = Vector3<f64>> {
    prop_oneof![
        8 => (-1.0..=1.0f64, 0.0..(2.0 * PI)).prop_map(|(z, phi)| {
            let r = (1.0 - z * z).max(0.0).sqrt();
            Vector3::new(r * phi.cos(), r * phi.sin(), z)
        }),
        1 => (0..3usize, any::<bool>()).prop_map(|(axis, negative)| {
            Vector3::ith(axis, if negative { -1.0 } else { 1.0 })
        }),
    ]
}

/// Tiny angles, log-uniform in [1e-12, 1e-6].
pub fn tiny_angle() -> impl Strategy<Value = f64> {
    (-12.0..-6.0f64).prop_map(|e| 10f64.powf(e))
}

/// Angles within 1e-9 of π (below it).
pub fn near_pi_angle() -> impl Strategy<Value = f64> {
    (0.0..1e-9f64).prop_map(|e| PI - e)
}

/// Angles from all regimes: generic in [0, π − 1e-6), tiny, near π, and exactly 0.
pub fn angle() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => 0.0..(PI - 1e-6),
        2 => tiny_angle(),
        2 => near_pi_angle(),
        1 => Just(0.0),
    ]
}

/// A rotation vector with an angle from [`angle`].
pub fn rotation_vector() -> impl Strategy<Value = Vector3<f64>> {
    (direction(), angle()).prop_map(|(d, a)| d * a)
}

/// A rotation vector with an angle up to `max_angle` (generic regime only).
pub fn rotation_vector_up_to(max_angle: f64) -> impl Strategy<Value = Vector3<f64>> {
    (direction(), 0.0..max_angle).prop_map(|(d, a)| d * a)
}

/// A vector with components in [-10, 10].
pub fn translation() -> impl Strategy<Value = Vector3<f64>> {
    [-10.0..10.0f64, -10.0..10.0f64, -10.0..10.0f64].prop_map(|[x, y, z]| Vector3::new(x, y, z))
}

/// Log-scales from all regimes: generic in [-2, 2], tiny (±1e-12..1e-6) and exactly 0.
pub fn log_scale() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -2.0..2.0f64,
        1 => (tiny_angle(), any::<bool>()).prop_map(|(v, negative)| if negative { -v } else { v }),
        1 => Just(0.0),
    ]
}

/// A rotation from any angle regime.
pub fn so3() -> impl Strategy<Value = SO3> {
    rotation_vector().prop_map(|w| SO3::exp(&w))
}

/// A rigid transformation.
pub fn se3() -> impl Strategy<Value = SE3> {
    (so3(), translation()).prop_map(|(r, t)| SE3::new(r, t))
}

/// A similarity transformation.
pub fn sim3() -> impl Strategy<Value = Sim3> {
    (so3(), translation(), log_scale()).prop_map(|(r, t, sigma)| Sim3::new(r, t, sigma.exp()))
}

/// A Sim(3) tangent vector `[ω, υ, σ]` from all regimes.
pub fn sim3_tangent() -> impl Strategy<Value = Vector7<f64>> {
    (rotation_vector(), translation(), log_scale())
        .prop_map(|(w, u, s)| Vector7::from_column_slice(&[w.x, w.y, w.z, u.x, u.y, u.z, s]))
}

/// Largest absolute componentwise difference.
pub fn max_diff<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
) -> f64 {
    (a - b).amax()
}

/// Rotation vectors that describe the same rotation: equal, or (only when the angle is within
/// rounding of π) antipodal.
pub fn same_rotation_vector(expected: &Vector3<f64>, actual: &Vector3<f64>, tol: f64) -> bool {
    (expected - actual).amax() <= tol
        || (expected.norm() > PI - 1e-12 && (expected + actual).amax() <= tol)
}

/// The 4×4 generator `[[ω]× + σI, υ], [0, 0]]` of a Sim(3) tangent (σ = 0 gives SE(3)).
pub fn generator(omega: &Vector3<f64>, upsilon: &Vector3<f64>, sigma: f64) -> Matrix4<f64> {
    let mut g = Matrix4::zeros();
    g.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(super::hat(omega) + nalgebra::Matrix3::identity() * sigma));
    g.fixed_view_mut::<3, 1>(0, 3).copy_from(upsilon);
    g
}
