//! SE(3): rigid-body transformations `T_ab` (`p_a = R p_b + t`) with tangent `[ω, υ]`, the exact
//! exponential and logarithm, and g2o's `SE3Quat::exp`/`log` reproduced verbatim.

use std::ops::Mul;

use nalgebra::{Matrix3, Matrix4, Matrix6, Quaternion, Vector3, Vector6};

use super::so3::{hat, quaternion_from_rotation_matrix, vee, SO3};
use super::{check_storage, GeometryError};

/// Angle below which g2o's `SE3Quat::exp` uses its first-order branch `R = V = I + Ω + Ω²`.
pub(crate) const G2O_EXP_SMALL_ANGLE: f64 = 0.00001;
/// `d = ½(tr R − 1)` above which g2o's `SE3Quat::log` uses its small-angle branch.
const G2O_LOG_COS_THRESHOLD: f64 = 0.99999;

/// A rigid-body transformation `T_ab`: `p_a = R p_b + t` (ORB-SLAM2 poses are `T_cw`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SE3 {
    rotation: SO3,
    translation: Vector3<f64>,
}

impl Default for SE3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl SE3 {
    /// The identity transformation.
    pub fn identity() -> Self {
        Self {
            rotation: SO3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// The transformation with rotation `R` and translation `t`.
    pub fn new(rotation: SO3, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// From a homogeneous 4×4 matrix `[[R, t], [0, 1]]`; the rotation block is re-orthonormalised
    /// ([`SO3::from_matrix`]) and the bottom row is ignored.
    pub fn from_matrix(m: &Matrix4<f64>) -> Self {
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        Self {
            rotation: SO3::from_matrix(&r),
            translation: m.fixed_view::<3, 1>(0, 3).into_owned(),
        }
    }

    /// The homogeneous 4×4 matrix `[[R, t], [0, 1]]`.
    pub fn matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// The rotation part `R`.
    pub fn rotation(&self) -> SO3 {
        self.rotation
    }

    /// The translation part `t`.
    pub fn translation(&self) -> Vector3<f64> {
        self.translation
    }

    /// The exact exponential of `ξ = [ω, υ]` (rotation first): `(exp(ω), J_l(ω) υ)`, i.e. the
    /// matrix exponential of `[[ω]×, υ; 0, 0]`.
    pub fn exp(xi: &Vector6<f64>) -> Self {
        let omega: Vector3<f64> = xi.fixed_rows::<3>(0).into_owned();
        let upsilon: Vector3<f64> = xi.fixed_rows::<3>(3).into_owned();
        Self {
            rotation: SO3::exp(&omega),
            translation: SO3::left_jacobian(&omega) * upsilon,
        }
    }

    /// The exact logarithm `[ω, υ]` with `‖ω‖ ∈ [0, π]` and `υ = J_l(ω)⁻¹ t`.
    pub fn log(&self) -> Vector6<f64> {
        let omega = self.rotation.log();
        let upsilon = SO3::left_jacobian_inverse(&omega) * self.translation;
        stack6(&omega, &upsilon)
    }

    /// g2o's `SE3Quat::exp`, verbatim. With `θ = ‖ω‖`, `Ω = [ω]×`:
    /// for θ < 1e-5 the first-order hack `R = I + Ω + Ω²`, `V = R`; otherwise Rodrigues for `R`
    /// and `V = I + (1 − cos θ)/θ² Ω + (θ − sin θ)/θ³ Ω²`. The quaternion is taken from `R` as
    /// Eigen does and then normalised (`normalizeRotation`); the translation is `V υ`.
    pub fn exp_g2o(xi: &Vector6<f64>) -> Self {
        let omega: Vector3<f64> = xi.fixed_rows::<3>(0).into_owned();
        let upsilon: Vector3<f64> = xi.fixed_rows::<3>(3).into_owned();
        let theta = omega.norm();
        let omega_hat = hat(&omega);
        let identity = Matrix3::identity();
        let (r, v) = if theta < G2O_EXP_SMALL_ANGLE {
            let r = identity + omega_hat + omega_hat * omega_hat;
            (r, r)
        } else {
            let omega_hat2 = omega_hat * omega_hat;
            let r = identity
                + omega_hat * (theta.sin() / theta)
                + omega_hat2 * ((1.0 - theta.cos()) / (theta * theta));
            let v = identity
                + omega_hat * ((1.0 - theta.cos()) / (theta * theta))
                + omega_hat2 * ((theta - theta.sin()) / theta.powi(3));
            (r, v)
        };
        Self {
            rotation: SO3::from_raw_quaternion(quaternion_from_rotation_matrix(&r)),
            translation: v * upsilon,
        }
    }

    /// g2o's `SE3Quat::log`, verbatim. With `d = ½(tr R − 1)` and
    /// `ΔR = (R₂₁ − R₁₂, R₀₂ − R₂₀, R₁₀ − R₀₁)`: if `d > 0.99999`, `ω = ½ ΔR` and
    /// `V⁻¹ = I − ½Ω + Ω²/12`; otherwise `θ = acos d`, `ω = θ/(2√(1 − d²)) ΔR` and
    /// `V⁻¹ = I − ½Ω + (1 − θ/(2 tan(θ/2)))/θ² Ω²`. Then `υ = V⁻¹ t`.
    ///
    /// Like g2o it loses accuracy as θ → π and returns NaN when rounding pushes `d` below −1.
    pub fn log_g2o(&self) -> Vector6<f64> {
        let r = self.rotation.matrix();
        let d = 0.5 * (r[(0, 0)] + r[(1, 1)] + r[(2, 2)] - 1.0);
        // g2o's deltaR(R) = (R21 − R12, R02 − R20, R10 − R01) = 2 vee(R).
        let delta_r = vee(&r) * 2.0;
        let identity = Matrix3::identity();
        let (omega, v_inv) = if d > G2O_LOG_COS_THRESHOLD {
            let omega = delta_r * 0.5;
            let omega_hat = hat(&omega);
            (
                omega,
                identity - omega_hat * 0.5 + (omega_hat * omega_hat) * (1.0 / 12.0),
            )
        } else {
            let theta = d.acos();
            let omega = delta_r * (theta / (2.0 * (1.0 - d * d).sqrt()));
            let omega_hat = hat(&omega);
            (
                omega,
                identity - omega_hat * 0.5
                    + (omega_hat * omega_hat)
                        * ((1.0 - theta / (2.0 * (theta / 2.0).tan())) / (theta * theta)),
            )
        };
        stack6(&omega, &(v_inv * self.translation))
    }

    /// The inverse `(Rᵀ, −Rᵀ t)`.
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self {
            rotation,
            translation: -rotation.rotate(&self.translation),
        }
    }

    /// Applies the transformation: `R p + t`.
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.rotate(p) + self.translation
    }

    /// The adjoint for tangent `[ω, υ]`: `[[R, 0], [[t]× R, R]]`, so that
    /// `T·exp(ξ)·T⁻¹ = exp(Ad_T ξ)` (g2o's `SE3Quat::adj`).
    pub fn adjoint(&self) -> Matrix6<f64> {
        let r = self.rotation.matrix();
        let mut ad = Matrix6::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(hat(&self.translation) * r));
        ad
    }

    /// The g2o file layout `[tx, ty, tz, qx, qy, qz, qw]`.
    pub fn to_storage(&self) -> [f64; 7] {
        let q = self.rotation.quaternion();
        let t = self.translation;
        [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
    }

    /// The inverse of [`SE3::to_storage`]: reads `[tx, ty, tz, qx, qy, qz, qw]` and normalises the
    /// quaternion (to unit length with `w >= 0`). Extra values are ignored.
    ///
    /// This is the unchecked constructor for values the program produced itself: a zero or
    /// non-finite quaternion yields NaN. Use [`SE3::try_from_storage`] for input from files.
    ///
    /// # Panics
    /// If `s.len() < 7` (like slice indexing).
    pub fn from_storage(s: &[f64]) -> Self {
        assert!(
            s.len() >= 7,
            "SE3::from_storage needs [tx, ty, tz, qx, qy, qz, qw], got {} values",
            s.len()
        );
        Self {
            rotation: SO3::from_raw_quaternion(Quaternion::new(s[6], s[3], s[4], s[5])),
            translation: Vector3::new(s[0], s[1], s[2]),
        }
    }

    /// Checked [`SE3::from_storage`]: errors on a short slice, a non-finite value or a zero
    /// quaternion.
    pub fn try_from_storage(s: &[f64]) -> Result<Self, GeometryError> {
        check_storage(s, 7, "[tx, ty, tz, qx, qy, qz, qw]")?;
        Ok(Self::from_storage(s))
    }

    /// The translation `−Rᵀ t` of the inverse; for a world-to-camera pose `T_cw` this is the
    /// camera centre in the world (ORB-SLAM2's `GetCameraCenter`).
    pub fn inverse_translation(&self) -> Vector3<f64> {
        -self.rotation.inverse().rotate(&self.translation)
    }

    /// The left Jacobian of SE(3) for `ξ = [ω, υ]`: `[[J, 0], [Q, J]]` with `J = J_l(ω)` and
    /// Barfoot's `Q(ω, υ)`, so that `exp(ξ + δ) ≈ exp(J_l(ξ) δ)·exp(ξ)`.
    pub fn left_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
        let omega: Vector3<f64> = xi.fixed_rows::<3>(0).into_owned();
        let upsilon: Vector3<f64> = xi.fixed_rows::<3>(3).into_owned();
        let j = SO3::left_jacobian(&omega);
        let mut jacobian = Matrix6::zeros();
        jacobian.fixed_view_mut::<3, 3>(0, 0).copy_from(&j);
        jacobian.fixed_view_mut::<3, 3>(3, 3).copy_from(&j);
        jacobian
            .fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&barfoot_q(&omega, &upsilon));
        jacobian
    }

    /// The inverse of [`SE3::left_jacobian`]: `[[J⁻¹, 0], [−J⁻¹ Q J⁻¹, J⁻¹]]`.
    pub fn left_jacobian_inverse(xi: &Vector6<f64>) -> Matrix6<f64> {
        let omega: Vector3<f64> = xi.fixed_rows::<3>(0).into_owned();
        let upsilon: Vector3<f64> = xi.fixed_rows::<3>(3).into_owned();
        let j_inv = SO3::left_jacobian_inverse(&omega);
        let mut jacobian = Matrix6::zeros();
        jacobian.fixed_view_mut::<3, 3>(0, 0).copy_from(&j_inv);
        jacobian.fixed_view_mut::<3, 3>(3, 3).copy_from(&j_inv);
        jacobian
            .fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(-j_inv * barfoot_q(&omega, &upsilon) * j_inv));
        jacobian
    }

    /// The right Jacobian `J_r(ξ) = J_l(−ξ)`, so that `exp(ξ + δ) ≈ exp(ξ)·exp(J_r(ξ) δ)`.
    pub fn right_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
        Self::left_jacobian(&(-xi))
    }

    /// The inverse of the right Jacobian, `J_r⁻¹(ξ) = J_l⁻¹(−ξ)`.
    pub fn right_jacobian_inverse(xi: &Vector6<f64>) -> Matrix6<f64> {
        Self::left_jacobian_inverse(&(-xi))
    }
}

impl Mul<SE3> for SE3 {
    type Output = SE3;

    /// Composition `T_ac = T_ab · T_bc = (R₁R₂, R₁t₂ + t₁)`.
    fn mul(self, rhs: SE3) -> SE3 {
        SE3 {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation.rotate(&rhs.translation) + self.translation,
        }
    }
}

/// Below this angle the coefficients of Barfoot's `Q` use their Taylor series.
const Q_TAYLOR_ANGLE: f64 = 0.5;

/// Barfoot's `Q(ω, υ)` (State Estimation for Robotics, eq. 7.86, with `φ = ω`, `ρ = υ`): the
/// lower-left block of the SE(3) left Jacobian.
fn barfoot_q(omega: &Vector3<f64>, upsilon: &Vector3<f64>) -> Matrix3<f64> {
    let theta = omega.norm();
    let (c1, c2, c3) = if theta < Q_TAYLOR_ANGLE {
        q_coefficients_series(theta)
    } else {
        q_coefficients_closed(theta)
    };
    let w = hat(omega);
    let u = hat(upsilon);
    let wu = w * u;
    let uw = u * w;
    let wuw = wu * w;
    u * 0.5 + (wu + uw + wuw) * c1 + (w * wu + uw * w - wuw * 3.0) * c2 + (wuw * w + w * wuw) * c3
}

/// Taylor series (to θ¹²) of the three coefficients of [`barfoot_q`]; below θ = 0.5 the
/// remainder is under 1e-19 relative, while the closed forms lose up to 1e-9 to cancellation.
fn q_coefficients_series(theta: f64) -> (f64, f64, f64) {
    let t2 = theta * theta;
    let poly = |c: [f64; 7]| {
        c.iter()
            .rev()
            .fold(0.0, |acc, &coefficient| acc * t2 + coefficient)
    };
    (
        poly([
            1.0 / 6.0,
            -1.0 / 120.0,
            1.0 / 5040.0,
            -1.0 / 362880.0,
            1.0 / 39916800.0,
            -1.0 / 6227020800.0,
            1.0 / 1307674368000.0,
        ]),
        poly([
            1.0 / 24.0,
            -1.0 / 720.0,
            1.0 / 40320.0,
            -1.0 / 3628800.0,
            1.0 / 479001600.0,
            -1.0 / 87178291200.0,
            1.0 / 20922789888000.0,
        ]),
        poly([
            1.0 / 120.0,
            -1.0 / 2520.0,
            1.0 / 120960.0,
            -1.0 / 9979200.0,
            1.0 / 1245404160.0,
            -1.0 / 217945728000.0,
            1.0 / 50812489728000.0,
        ]),
    )
}

/// Closed forms of the three coefficients of [`barfoot_q`]:
/// `(θ − sin θ)/θ³`, `(θ² + 2 cos θ − 2)/(2θ⁴)`, `(2θ − 3 sin θ + θ cos θ)/(2θ⁵)`.
fn q_coefficients_closed(theta: f64) -> (f64, f64, f64) {
    let (sin, cos) = theta.sin_cos();
    let t2 = theta * theta;
    let t4 = t2 * t2;
    (
        (theta - sin) / (t2 * theta),
        (t2 + 2.0 * cos - 2.0) / (2.0 * t4),
        (2.0 * theta - 3.0 * sin + theta * cos) / (2.0 * t4 * theta),
    )
}

/// `[a; b]` as a 6-vector.
fn stack6(a: &Vector3<f64>, b: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

#[cfg(test)]
mod tests {
    use std::f64::consts::FRAC_PI_2;

    use nalgebra::{Matrix4, Matrix6, UnitQuaternion, Vector3, Vector6};
    use proptest::prelude::*;

    use super::super::test_support::*;
    use super::super::GeometryError;
    use super::*;

    fn xi(omega: &Vector3<f64>, upsilon: &Vector3<f64>) -> Vector6<f64> {
        stack6(omega, upsilon)
    }

    #[test]
    fn hand_checked_transform() {
        // Quarter turn about z, then shift by (1, 2, 3): x ↦ y + t.
        let t = SE3::new(
            SO3::exp(&Vector3::new(0.0, 0.0, FRAC_PI_2)),
            Vector3::new(1.0, 2.0, 3.0),
        );
        let p = t.transform_point(&Vector3::x());
        assert!((p - Vector3::new(1.0, 3.0, 3.0)).amax() < 1e-15, "got {p}");
        let back = t.inverse().transform_point(&p);
        assert!((back - Vector3::x()).amax() < 1e-15);
        // Pure translation: exp([0, υ]) = (I, υ).
        let pure = SE3::exp(&xi(&Vector3::zeros(), &Vector3::new(1.0, -2.0, 0.5)));
        assert_eq!(pure.translation(), Vector3::new(1.0, -2.0, 0.5));
        assert_eq!(pure.rotation(), SO3::identity());
    }

    #[test]
    fn screw_motion_by_hand() {
        // Rotating by π/2 about z while moving with υ = (1, 0, 0): t = J_l υ with
        // J_l = I + (1 − cos θ)/θ² Ω + (θ − sin θ)/θ³ Ω², so t = (sin θ/θ, (1 − cos θ)/θ, 0).
        let theta = FRAC_PI_2;
        let t = SE3::exp(&xi(&Vector3::new(0.0, 0.0, theta), &Vector3::x()));
        let expected = Vector3::new(theta.sin() / theta, (1.0 - theta.cos()) / theta, 0.0);
        assert!((t.translation() - expected).amax() < 1e-15);
    }

    #[test]
    fn g2o_exp_small_angle_hack_is_reproduced() {
        // θ = 1e-6 < 1e-5: g2o uses R = V = I + Ω + Ω².
        let omega = Vector3::new(2e-7, -6e-7, 7.483314773547883e-7);
        let upsilon = Vector3::new(1.0, 2.0, -3.0);
        let t = SE3::exp_g2o(&xi(&omega, &upsilon));
        let w_hat = hat(&omega);
        let hack = Matrix3::identity() + w_hat + w_hat * w_hat;
        assert_eq!(t.translation(), hack * upsilon);
        // Eigen's quaternion of I + Ω + Ω² (trace > 0 branch): w = ½√(1 + tr), v = ω/(2w)
        // (the Ω² part is symmetric), then normalised.
        let w = 0.5 * (1.0 + hack.trace()).sqrt();
        let raw = nalgebra::Quaternion::new(
            w,
            omega.x / (2.0 * w),
            omega.y / (2.0 * w),
            omega.z / (2.0 * w),
        );
        let expected = UnitQuaternion::from_quaternion(raw);
        let got = t.rotation().quaternion();
        assert!((got.into_inner() - expected.into_inner()).norm() < 1e-16);
        // The hack's V is first-order wrong: exact V = I + ½Ω + …, so the translations differ
        // by ≈ ½ ω × υ.
        let exact = SE3::exp(&xi(&omega, &upsilon));
        let difference = t.translation() - exact.translation();
        let predicted = omega.cross(&upsilon) * 0.5;
        assert!(predicted.norm() > 5e-7);
        assert!(
            (difference - predicted).norm() < 1e-11,
            "{difference} vs {predicted}"
        );
    }

    #[test]
    fn g2o_exp_switches_branch_at_1e_5() {
        let d = Vector3::new(0.6, 0.0, 0.8);
        let upsilon = Vector3::new(0.0, 1.0, 0.0);
        let inside = d * 0.99e-5;
        let outside = d * 1.01e-5;
        let gap_inside = (SE3::exp_g2o(&xi(&inside, &upsilon)).translation()
            - SE3::exp(&xi(&inside, &upsilon)).translation())
        .norm();
        let gap_outside = (SE3::exp_g2o(&xi(&outside, &upsilon)).translation()
            - SE3::exp(&xi(&outside, &upsilon)).translation())
        .norm();
        assert!(gap_inside > 4e-6, "inside the hack region: {gap_inside}");
        // Outside, only g2o's rounding of 1 − cos θ at θ ≈ 1e-5 remains (≈ 2e-12 here).
        assert!(
            gap_outside < 1e-10,
            "outside the hack region: {gap_outside}"
        );
    }

    #[test]
    fn g2o_log_small_angle_branch_is_reproduced() {
        // θ = 1e-3: d = cos θ > 0.99999, so ω = ½ΔR = sin θ·n and V⁻¹ = I − ½Ω + Ω²/12.
        let n = Vector3::new(0.0, 0.6, 0.8);
        let theta = 1e-3;
        let translation = Vector3::new(3.0, -1.0, 2.0);
        let t = SE3::new(SO3::exp(&(n * theta)), translation);
        let log = t.log_g2o();
        let omega = Vector3::new(log[0], log[1], log[2]);
        assert!((omega - n * theta.sin()).amax() < 1e-16);
        let w_hat = hat(&omega);
        let v_inv = Matrix3::identity() - w_hat * 0.5 + w_hat * w_hat / 12.0;
        let upsilon = Vector3::new(log[3], log[4], log[5]);
        assert!((upsilon - v_inv * translation).amax() < 1e-15);
        // …which is off from the exact logarithm by θ³/6 in the rotation.
        let exact = t.log();
        assert!(((exact[1] - log[1]) - 0.6 * theta.powi(3) / 6.0).abs() < 1e-15);
    }

    #[test]
    fn q_series_and_closed_forms_agree_at_the_switch() {
        let series = q_coefficients_series(Q_TAYLOR_ANGLE);
        let closed = q_coefficients_closed(Q_TAYLOR_ANGLE);
        for (s, c) in [
            (series.0, closed.0),
            (series.1, closed.1),
            (series.2, closed.2),
        ] {
            assert!(((s - c) / c).abs() < 1e-13, "series {s} vs closed form {c}");
        }
        // And both are the limits at 0 / the true values at 1 (checked by hand: 1/6, 1/24, 1/120).
        assert_eq!(
            q_coefficients_series(0.0),
            (1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0)
        );
        let (c1, c2, c3) = q_coefficients_closed(1.0);
        let (sin1, cos1) = 1.0f64.sin_cos();
        assert!((c1 - (1.0 - sin1)).abs() < 1e-16);
        assert!((c2 - (1.0 + 2.0 * cos1 - 2.0) / 2.0).abs() < 1e-16);
        assert!((c3 - (2.0 - 3.0 * sin1 + cos1) / 2.0).abs() < 1e-16);
    }

    #[test]
    fn storage_layout_is_g2o_order() {
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.5, 0.5, 0.5, 0.5));
        let t = SE3::new(SO3::from_quaternion(q), Vector3::new(1.0, 2.0, 3.0));
        let s = t.to_storage();
        assert!((s[0] - 1.0).abs() + (s[1] - 2.0).abs() + (s[2] - 3.0).abs() < 1e-15);
        for v in &s[3..7] {
            assert!((v - 0.5).abs() < 1e-15);
        }
        // A negative-w quaternion describes the same pose and is canonicalised.
        let flipped = SE3::from_storage(&[1.0, 2.0, 3.0, -0.5, -0.5, -0.5, -0.5]);
        assert!(max_diff(&flipped.matrix(), &t.matrix()) < 1e-15);
        assert!(flipped.rotation().quaternion().w > 0.0);
        // Unnormalised input is normalised.
        let scaled = SE3::from_storage(&[1.0, 2.0, 3.0, 2.0, 2.0, 2.0, 2.0]);
        assert!(max_diff(&scaled.matrix(), &t.matrix()) < 1e-15);
    }

    #[test]
    fn try_from_storage_rejects_bad_input() {
        assert!(matches!(
            SE3::try_from_storage(&[0.0; 6]),
            Err(GeometryError::StorageLength {
                expected: 7,
                found: 6,
                ..
            })
        ));
        assert!(matches!(
            SE3::try_from_storage(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 1.0]),
            Err(GeometryError::NonFinite {
                index: 1,
                field: "ty",
                ..
            })
        ));
        assert_eq!(
            SE3::try_from_storage(&[0.0; 7]),
            Err(GeometryError::DegenerateQuaternion)
        );
        assert_eq!(
            SE3::try_from_storage(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            Ok(SE3::identity())
        );
    }

    proptest! {
        #[test]
        fn log_inverts_exp(w in rotation_vector(), u in translation()) {
            let x = xi(&w, &u);
            let back = SE3::exp(&x).log();
            let back_omega = Vector3::new(back[0], back[1], back[2]);
            prop_assert!(same_rotation_vector(&w, &back_omega, 1e-13), "{x} -> {back}");
            if (back_omega - w).amax() <= 1e-13 {
                prop_assert!((back - x).amax() < 1e-12, "{x} -> {back}");
            }
        }

        #[test]
        fn exp_inverts_log(t in se3()) {
            let back = SE3::exp(&t.log());
            prop_assert!(max_diff(&back.matrix(), &t.matrix()) < 1e-12);
        }

        #[test]
        fn exp_is_the_matrix_exponential(w in rotation_vector(), u in translation()) {
            let expected = generator(&w, &u, 0.0).exp();
            prop_assert!(max_diff(&SE3::exp(&xi(&w, &u)).matrix(), &expected) < 1e-12);
        }

        #[test]
        fn g2o_exp_agrees_outside_the_hack_region(
            d in direction(), a in 1e-4..(std::f64::consts::PI - 1e-3), u in translation(),
        ) {
            let x = xi(&(d * a), &u);
            prop_assert!(max_diff(&SE3::exp_g2o(&x).matrix(), &SE3::exp(&x).matrix()) < 1e-10);
        }

        #[test]
        fn g2o_log_agrees_in_its_generic_branch(
            d in direction(), a in 0.01..(std::f64::consts::PI - 0.01), u in translation(),
        ) {
            let t = SE3::exp(&xi(&(d * a), &u));
            prop_assert!((t.log_g2o() - t.log()).amax() < 1e-10);
        }

        #[test]
        fn inverse_and_group_axioms(a in se3(), b in se3(), c in se3(), p in translation()) {
            let identity = Matrix4::identity();
            prop_assert!(max_diff(&(a * a.inverse()).matrix(), &identity) < 1e-13);
            prop_assert!(max_diff(&(a.inverse() * a).matrix(), &identity) < 1e-13);
            prop_assert!(max_diff(&((a * b) * c).matrix(), &(a * (b * c)).matrix()) < 1e-12);
            prop_assert!(max_diff(&(a * SE3::identity()).matrix(), &a.matrix()) < 1e-15);
            prop_assert!(max_diff(&(a * b).matrix(), &(a.matrix() * b.matrix())) < 1e-12);
            prop_assert!(
                ((a * b).transform_point(&p) - a.transform_point(&b.transform_point(&p))).amax() < 1e-12
            );
        }

        #[test]
        fn transform_point_matches_matrix(t in se3(), p in translation()) {
            let h = t.matrix() * p.push(1.0);
            prop_assert!((t.transform_point(&p) - h.xyz()).amax() < 1e-12);
        }

        #[test]
        fn adjoint_conjugates_the_exponential(
            t in se3(), w in rotation_vector_up_to(3.0), u in translation(),
        ) {
            let x = xi(&w, &u);
            let lhs = t * SE3::exp(&x) * t.inverse();
            let rhs = SE3::exp(&(t.adjoint() * x));
            prop_assert!(max_diff(&lhs.matrix(), &rhs.matrix()) < 1e-10);
        }

        #[test]
        fn left_and_right_jacobians_match_finite_differences(
            w in prop_oneof![
                rotation_vector_up_to(3.0),
                (direction(), tiny_angle()).prop_map(|(d, a)| d * a),
            ],
            u in translation(),
        ) {
            // exp(ξ + δ) ≈ exp(J_l δ)·exp(ξ) ≈ exp(ξ)·exp(J_r δ), by central differences.
            let x = xi(&w, &u);
            let base = SE3::exp(&x);
            let base_inverse = base.inverse();
            let left = SE3::left_jacobian(&x);
            let right = SE3::right_jacobian(&x);
            let h = 1e-6;
            for k in 0..6 {
                let e = Vector6::ith(k, h);
                let plus = SE3::exp(&(x + e));
                let minus = SE3::exp(&(x - e));
                let numeric_left = ((plus * base_inverse).log() - (minus * base_inverse).log()) / (2.0 * h);
                let numeric_right = ((base_inverse * plus).log() - (base_inverse * minus).log()) / (2.0 * h);
                prop_assert!((numeric_left - left.column(k)).amax() < 1e-7, "left column {k}: {numeric_left} vs {}", left.column(k));
                prop_assert!((numeric_right - right.column(k)).amax() < 1e-7, "right column {k}: {numeric_right} vs {}", right.column(k));
            }
            let identity = Matrix6::identity();
            prop_assert!(max_diff(&(left * SE3::left_jacobian_inverse(&x)), &identity) < 1e-11);
            prop_assert!(max_diff(&(right * SE3::right_jacobian_inverse(&x)), &identity) < 1e-11);
        }

        #[test]
        fn inverse_translation_is_the_camera_centre(t in se3()) {
            let centre = t.inverse_translation();
            prop_assert!((centre - t.inverse().translation()).amax() < 1e-15 * (1.0 + centre.amax()));
            // The centre maps to the origin of the target frame.
            prop_assert!(t.transform_point(&centre).amax() < 1e-13);
        }

        #[test]
        fn matrix_round_trip(t in se3()) {
            let back = SE3::from_matrix(&t.matrix());
            prop_assert!(max_diff(&back.matrix(), &t.matrix()) < 1e-14);
        }

        #[test]
        fn storage_round_trip(t in se3()) {
            let back = SE3::from_storage(&t.to_storage());
            prop_assert!(max_diff(&back.matrix(), &t.matrix()) < 1e-15);
            prop_assert_eq!(SE3::try_from_storage(&t.to_storage()), Ok(back));
        }
    }
}
