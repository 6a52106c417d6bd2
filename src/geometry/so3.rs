//! SO(3): rotations stored as unit quaternions with `w >= 0`, with exact, numerically stable
//! exponential, logarithm and left Jacobian.

use std::ops::Mul;

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Below this angle the exponential uses its Taylor series.
const EXP_TAYLOR_ANGLE: f64 = 1e-4;
/// Below this angle the left Jacobian (and its inverse) use their Taylor series.
const JACOBIAN_TAYLOR_ANGLE: f64 = 0.1;

/// The skew-symmetric matrix `[v]×` with `[v]× p = v × p`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The inverse of [`hat`] for skew-symmetric matrices: `vee([v]×) = v`.
///
/// For a general matrix it returns the vector of its skew-symmetric part,
/// `½ (m₂₁ − m₁₂, m₀₂ − m₂₀, m₁₀ − m₀₁)`.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// A 3-D rotation, stored as a unit quaternion normalised so that `w >= 0` (as g2o does).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SO3 {
    quaternion: UnitQuaternion<f64>,
}

impl Default for SO3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl SO3 {
    /// The identity rotation.
    pub fn identity() -> Self {
        Self {
            quaternion: UnitQuaternion::identity(),
        }
    }

    /// Wraps a unit quaternion; it is renormalised and its sign flipped so that `w >= 0`.
    pub fn from_quaternion(q: UnitQuaternion<f64>) -> Self {
        Self::from_raw_quaternion(q.into_inner())
    }

    /// Normalises an arbitrary (non-zero) quaternion to unit length with `w >= 0`.
    ///
    /// A zero or non-finite quaternion gives NaN components (NaN in, NaN out).
    pub(crate) fn from_raw_quaternion(q: Quaternion<f64>) -> Self {
        let signed = if q.w < 0.0 { -q } else { q };
        Self {
            quaternion: UnitQuaternion::new_unchecked(signed / signed.norm()),
        }
    }

    /// The rotation closest (in the Frobenius norm) to `r`, found by SVD: `U diag(1, 1, det) Vᵀ`.
    ///
    /// A matrix that is already a rotation is returned unchanged up to rounding. Non-finite input
    /// gives a NaN rotation.
    pub fn from_matrix(r: &Matrix3<f64>) -> Self {
        let nan = Self {
            quaternion: UnitQuaternion::new_unchecked(Quaternion::new(
                f64::NAN,
                f64::NAN,
                f64::NAN,
                f64::NAN,
            )),
        };
        if !r.iter().all(|v| v.is_finite()) {
            return nan;
        }
        let Some(svd) = r.try_svd(true, true, f64::EPSILON, 500) else {
            return nan;
        };
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return nan;
        };
        let mut correction = Matrix3::identity();
        correction[(2, 2)] = (u * v_t).determinant().signum();
        let rotation = u * correction * v_t;
        Self::from_raw_quaternion(quaternion_from_rotation_matrix(&rotation))
    }

    /// The exponential map: rotation by angle `‖ω‖` about `ω/‖ω‖`. Exact; uses the Taylor
    /// series of `sin(θ/2)/θ` for θ < 1e-4. For θ > π the result is the same rotation expressed
    /// with `w >= 0` (its logarithm has angle `2π − θ`).
    pub fn exp(omega: &Vector3<f64>) -> Self {
        let theta_squared = omega.norm_squared();
        let theta = theta_squared.sqrt();
        let (w, factor) = if theta < EXP_TAYLOR_ANGLE {
            // cos(θ/2) and sin(θ/2)/θ to O(θ⁶).
            (
                1.0 - theta_squared / 8.0 + theta_squared * theta_squared / 384.0,
                0.5 - theta_squared / 48.0 + theta_squared * theta_squared / 3840.0,
            )
        } else {
            let half = 0.5 * theta;
            (half.cos(), half.sin() / theta)
        };
        let v = omega * factor;
        Self::from_raw_quaternion(Quaternion::new(w, v.x, v.y, v.z))
    }

    /// The logarithm map: the rotation vector `ω` with `‖ω‖ ∈ [0, π]` and `exp(ω) = self`.
    ///
    /// Computed from the quaternion as `2 atan2(‖v‖, w) v/‖v‖`, which is accurate both near 0
    /// (series of `atan(x)/x`) and near π (no division by `sin θ`). At exactly π either sign of
    /// the axis is a valid answer.
    pub fn log(&self) -> Vector3<f64> {
        let q = self.quaternion.quaternion();
        let v = q.imag();
        let w = q.w;
        let n = v.norm();
        let factor = if n < 1e-6 * w {
            // 2 atan(x)/n with x = n/w, x ≤ 1e-6: 2/w (1 − x²/3 + x⁴/5).
            let x2 = (n / w) * (n / w);
            2.0 / w * (1.0 - x2 / 3.0 + x2 * x2 / 5.0)
        } else {
            2.0 * n.atan2(w) / n
        };
        v * factor
    }

    /// The inverse rotation `Rᵀ`.
    pub fn inverse(&self) -> Self {
        Self::from_raw_quaternion(self.quaternion.conjugate().into_inner())
    }

    /// The unit quaternion (with `w >= 0`).
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        self.quaternion
    }

    /// The rotation matrix `R`.
    pub fn matrix(&self) -> Matrix3<f64> {
        self.quaternion.to_rotation_matrix().into_inner()
    }

    /// Rotates a point: `R p`.
    pub fn rotate(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.quaternion.transform_vector(p)
    }

    /// The rotation angle `‖log(R)‖ ∈ [0, π]`.
    pub fn angle(&self) -> f64 {
        let q = self.quaternion.quaternion();
        2.0 * q.imag().norm().atan2(q.w)
    }

    /// The adjoint: `R` (so that `R exp(ω) Rᵀ = exp(R ω)`).
    pub fn adjoint(&self) -> Matrix3<f64> {
        self.matrix()
    }

    /// The left Jacobian `J_l(ω) = I + (1 − cos θ)/θ² Ω + (θ − sin θ)/θ³ Ω²` with `Ω = [ω]×`,
    /// so that `exp(ω + δ) ≈ exp(J_l(ω) δ)·exp(ω)`. It is also the `V` of the SE(3) exponential.
    pub fn left_jacobian(omega: &Vector3<f64>) -> Matrix3<f64> {
        let theta_squared = omega.norm_squared();
        let theta = theta_squared.sqrt();
        let (a, b) = if theta < JACOBIAN_TAYLOR_ANGLE {
            let t2 = theta_squared;
            (
                0.5 - t2 / 24.0 + t2 * t2 / 720.0 - t2 * t2 * t2 / 40320.0
                    + t2 * t2 * t2 * t2 / 3628800.0,
                1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2 * t2 * t2 / 362880.0
                    + t2 * t2 * t2 * t2 / 39916800.0,
            )
        } else {
            let half_sin = (0.5 * theta).sin();
            (
                2.0 * half_sin * half_sin / theta_squared,
                (theta - theta.sin()) / (theta_squared * theta),
            )
        };
        let omega_hat = hat(omega);
        Matrix3::identity() + omega_hat * a + omega_hat * omega_hat * b
    }

    /// The inverse of the left Jacobian,
    /// `J_l⁻¹(ω) = I − ½ Ω + (1 − (θ/2) cot(θ/2))/θ² Ω²`; finite for θ < 2π.
    pub fn left_jacobian_inverse(omega: &Vector3<f64>) -> Matrix3<f64> {
        let theta_squared = omega.norm_squared();
        let theta = theta_squared.sqrt();
        let c = if theta < JACOBIAN_TAYLOR_ANGLE {
            let t2 = theta_squared;
            1.0 / 12.0
                + t2 / 720.0
                + t2 * t2 / 30240.0
                + t2 * t2 * t2 / 1209600.0
                + t2 * t2 * t2 * t2 / 47900160.0
        } else {
            let half = 0.5 * theta;
            (1.0 - half * half.cos() / half.sin()) / theta_squared
        };
        let omega_hat = hat(omega);
        Matrix3::identity() - omega_hat * 0.5 + omega_hat * omega_hat * c
    }

    /// The right Jacobian `J_r(ω) = J_l(−ω) = J_l(ω)ᵀ`, so that
    /// `exp(ω + δ) ≈ exp(ω)·exp(J_r(ω) δ)`.
    pub fn right_jacobian(omega: &Vector3<f64>) -> Matrix3<f64> {
        Self::left_jacobian(&(-omega))
    }

    /// The inverse of the right Jacobian, `J_r⁻¹(ω) = J_l⁻¹(−ω)`.
    pub fn right_jacobian_inverse(omega: &Vector3<f64>) -> Matrix3<f64> {
        Self::left_jacobian_inverse(&(-omega))
    }
}

impl Mul<SO3> for SO3 {
    type Output = SO3;

    /// Composition: `(R₁ R₂)`.
    fn mul(self, rhs: SO3) -> SO3 {
        SO3::from_raw_quaternion(self.quaternion.into_inner() * rhs.quaternion.into_inner())
    }
}

/// Quaternion of a rotation matrix by Shepperd's method (the algorithm of Eigen's
/// `Quaterniond(const Matrix3d&)`, which g2o uses). The result is not normalised, so for a
/// matrix that is not orthonormal (g2o's `I + Ω + Ω²`) it reproduces Eigen's value exactly.
pub(crate) fn quaternion_from_rotation_matrix(m: &Matrix3<f64>) -> Quaternion<f64> {
    let trace = m.trace();
    if trace > 0.0 {
        let root = (trace + 1.0).sqrt();
        let w = 0.5 * root;
        let f = 0.5 / root;
        Quaternion::new(
            w,
            (m[(2, 1)] - m[(1, 2)]) * f,
            (m[(0, 2)] - m[(2, 0)]) * f,
            (m[(1, 0)] - m[(0, 1)]) * f,
        )
    } else {
        let mut i = 0;
        if m[(1, 1)] > m[(0, 0)] {
            i = 1;
        }
        if m[(2, 2)] > m[(i, i)] {
            i = 2;
        }
        let j = (i + 1) % 3;
        let k = (j + 1) % 3;
        let root = (m[(i, i)] - m[(j, j)] - m[(k, k)] + 1.0).sqrt();
        let f = 0.5 / root;
        let mut xyz = [0.0; 3];
        xyz[i] = 0.5 * root;
        xyz[j] = (m[(j, i)] + m[(i, j)]) * f;
        xyz[k] = (m[(k, i)] + m[(i, k)]) * f;
        let w = (m[(k, j)] - m[(j, k)]) * f;
        Quaternion::new(w, xyz[0], xyz[1], xyz[2])
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::{FRAC_PI_2, PI};

    use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
    use proptest::prelude::*;

    use super::super::test_support::*;
    use super::*;

    #[test]
    fn quarter_turn_about_z_maps_x_to_y() {
        let r = SO3::exp(&Vector3::new(0.0, 0.0, FRAC_PI_2));
        let y = r.rotate(&Vector3::x());
        assert!((y - Vector3::y()).amax() < 1e-15, "got {y}");
        let expected = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        assert!(max_diff(&r.matrix(), &expected) < 1e-15);
        assert!((r.log() - Vector3::new(0.0, 0.0, FRAC_PI_2)).amax() < 1e-15);
        let q = r.quaternion();
        let half = FRAC_PI_2 / 2.0;
        assert!((q.w - half.cos()).abs() < 1e-15 && (q.k - half.sin()).abs() < 1e-15);
    }

    #[test]
    fn half_turn_about_x_flips_y_and_z() {
        let r = SO3::exp(&Vector3::new(PI, 0.0, 0.0));
        assert!((r.rotate(&Vector3::y()) + Vector3::y()).amax() < 1e-15);
        assert!((r.rotate(&Vector3::z()) + Vector3::z()).amax() < 1e-15);
        assert!((r.log().x.abs() - PI).abs() < 1e-15);
        assert!((r.angle() - PI).abs() < 1e-15);
    }

    #[test]
    fn hat_is_the_cross_product_and_vee_inverts_it() {
        let v = Vector3::new(1.0, -2.0, 3.0);
        let p = Vector3::new(-0.5, 4.0, 2.0);
        assert_eq!(hat(&v) * p, v.cross(&p));
        assert_eq!(vee(&hat(&v)), v);
        assert_eq!(hat(&v).transpose(), -hat(&v));
    }

    #[test]
    fn identity_and_composition_by_hand() {
        let rx = SO3::exp(&Vector3::new(FRAC_PI_2, 0.0, 0.0));
        let rz = SO3::exp(&Vector3::new(0.0, 0.0, FRAC_PI_2));
        // Rz·Rx applied to y: Rx y = z, Rz z = z.
        assert!(((rz * rx).rotate(&Vector3::y()) - Vector3::z()).amax() < 1e-15);
        // Rx·Rz applied to x: Rz x = y, Rx y = z.
        assert!(((rx * rz).rotate(&Vector3::x()) - Vector3::z()).amax() < 1e-15);
        assert_eq!(SO3::identity().log(), Vector3::zeros());
        assert_eq!(SO3::exp(&Vector3::zeros()), SO3::identity());
    }

    #[test]
    fn from_quaternion_canonicalises_the_sign() {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(-0.5, 0.5, -0.5, 0.5));
        let r = SO3::from_quaternion(q);
        assert!(r.quaternion().w > 0.0);
        assert!(max_diff(&r.matrix(), &q.to_rotation_matrix().into_inner()) < 1e-15);
    }

    #[test]
    fn from_matrix_of_non_finite_input_is_nan() {
        let mut m = Matrix3::identity();
        m[(1, 2)] = f64::NAN;
        assert!(SO3::from_matrix(&m).quaternion().w.is_nan());
    }

    #[test]
    fn taylor_branches_are_continuous() {
        let d = Vector3::new(0.3, -0.5, 0.8).normalize();
        for threshold in [EXP_TAYLOR_ANGLE, JACOBIAN_TAYLOR_ANGLE] {
            // The two sides differ by 2e-12·threshold in angle; all derivatives are O(1).
            let below = d * (threshold * (1.0 - 1e-12));
            let above = d * (threshold * (1.0 + 1e-12));
            let tol = 4e-12 * threshold + 1e-15;
            let r = max_diff(&SO3::exp(&below).matrix(), &SO3::exp(&above).matrix());
            assert!(r < tol, "exp jump {r} at {threshold}");
            let jl = max_diff(&SO3::left_jacobian(&below), &SO3::left_jacobian(&above));
            assert!(jl < tol, "left Jacobian jump {jl} at {threshold}");
            let jli = max_diff(
                &SO3::left_jacobian_inverse(&below),
                &SO3::left_jacobian_inverse(&above),
            );
            assert!(jli < tol, "inverse left Jacobian jump {jli} at {threshold}");
        }
    }

    #[test]
    fn shepperd_covers_every_branch() {
        // Half turns about each axis make the trace negative and pick each diagonal branch.
        for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
            let r = SO3::exp(&(axis * (PI - 0.1)));
            let q = quaternion_from_rotation_matrix(&r.matrix());
            let back = SO3::from_raw_quaternion(q);
            assert!(max_diff(&back.matrix(), &r.matrix()) < 1e-14, "axis {axis}");
        }
    }

    proptest! {
        #[test]
        fn log_inverts_exp(w in rotation_vector()) {
            let back = SO3::exp(&w).log();
            prop_assert!(same_rotation_vector(&w, &back, 1e-13), "{w} -> {back}");
        }

        #[test]
        fn log_inverts_exp_for_tiny_angles(d in direction(), a in tiny_angle()) {
            let w = d * a;
            let back = SO3::exp(&w).log();
            prop_assert!((back - w).amax() <= 1e-15 * a, "{w} -> {back}");
        }

        #[test]
        fn log_inverts_exp_near_pi(d in direction(), a in near_pi_angle()) {
            let w = d * a;
            let back = SO3::exp(&w).log();
            prop_assert!(same_rotation_vector(&w, &back, 1e-13), "{w} -> {back}");
        }

        #[test]
        fn exp_inverts_log(r in so3()) {
            let back = SO3::exp(&r.log());
            prop_assert!(max_diff(&back.matrix(), &r.matrix()) < 1e-14);
        }

        #[test]
        fn exp_is_the_matrix_exponential(w in rotation_vector()) {
            let expected = hat(&w).exp();
            prop_assert!(max_diff(&SO3::exp(&w).matrix(), &expected) < 1e-13);
        }

        #[test]
        fn quaternion_is_canonical_and_unit(r in so3(), s in so3()) {
            for q in [r.quaternion(), (r * s).quaternion(), r.inverse().quaternion()] {
                prop_assert!(q.w >= 0.0);
                prop_assert!((q.norm() - 1.0).abs() < 1e-15);
            }
        }

        #[test]
        fn matrix_quaternion_round_trip(r in so3()) {
            let m = r.matrix();
            prop_assert!(max_diff(&(m.transpose() * m), &Matrix3::identity()) < 1e-14);
            prop_assert!((m.determinant() - 1.0).abs() < 1e-14);
            let back = SO3::from_matrix(&m);
            prop_assert!(max_diff(&back.matrix(), &m) < 1e-14);
            prop_assert!(back.quaternion().w >= 0.0);
            let q = back.quaternion().into_inner() - r.quaternion().into_inner();
            // Equal quaternions, except that at w = 0 (angle π) both signs are canonical.
            prop_assert!(q.norm() < 1e-14 || r.quaternion().w < 1e-9);
            let via_quaternion = SO3::from_quaternion(r.quaternion());
            prop_assert!(max_diff(&via_quaternion.matrix(), &r.matrix()) < 1e-15);
        }

        #[test]
        fn from_matrix_reorthonormalises(
            r in so3(),
            noise in proptest::array::uniform9(-1e-3..1e-3f64),
            scale in 0.5..2.0f64,
        ) {
            let perturbed = r.matrix() * scale + Matrix3::from_row_slice(&noise);
            let fixed = SO3::from_matrix(&perturbed).matrix();
            prop_assert!(max_diff(&(fixed.transpose() * fixed), &Matrix3::identity()) < 1e-14);
            prop_assert!((fixed.determinant() - 1.0).abs() < 1e-14);
            prop_assert!(max_diff(&fixed, &r.matrix()) < 1e-2);
            // A reflected input still yields a proper rotation (det = +1).
            let reflected = SO3::from_matrix(&(-perturbed)).matrix();
            prop_assert!((reflected.determinant() - 1.0).abs() < 1e-14);
            // The closest rotation to a scaled rotation is that rotation.
            let unscaled = SO3::from_matrix(&(r.matrix() * scale)).matrix();
            prop_assert!(max_diff(&unscaled, &r.matrix()) < 1e-14);
        }

        #[test]
        fn group_axioms(a in so3(), b in so3(), c in so3(), p in translation()) {
            prop_assert!(max_diff(&((a * b) * c).matrix(), &(a * (b * c)).matrix()) < 1e-14);
            prop_assert!(max_diff(&(a * a.inverse()).matrix(), &Matrix3::identity()) < 1e-15);
            prop_assert!(max_diff(&(a.inverse() * a).matrix(), &Matrix3::identity()) < 1e-15);
            prop_assert!(max_diff(&(a * SO3::identity()).matrix(), &a.matrix()) < 1e-15);
            prop_assert!(max_diff(&a.inverse().matrix(), &a.matrix().transpose()) < 1e-15);
            prop_assert!(((a * b).rotate(&p) - a.rotate(&b.rotate(&p))).amax() < 1e-13);
            prop_assert!((a.rotate(&p) - a.matrix() * p).amax() < 1e-13);
        }

        #[test]
        fn adjoint_conjugates_the_exponential(r in so3(), w in rotation_vector_up_to(3.0)) {
            let lhs = r * SO3::exp(&w) * r.inverse();
            let rhs = SO3::exp(&(r.adjoint() * w));
            prop_assert!(max_diff(&lhs.matrix(), &rhs.matrix()) < 1e-14);
        }

        #[test]
        fn left_jacobian_matches_finite_differences(
            w in prop_oneof![rotation_vector_up_to(3.0), (direction(), tiny_angle()).prop_map(|(d, a)| d * a)],
        ) {
            // exp(ω + δ) ≈ exp(J_l(ω) δ)·exp(ω): column k of J_l is the derivative of
            // log(exp(ω + h e_k)·exp(ω)⁻¹) at h = 0 (central differences).
            let h = 1e-6;
            let base_inverse = SO3::exp(&w).inverse();
            let jl = SO3::left_jacobian(&w);
            for k in 0..3 {
                let e = Vector3::ith(k, h);
                let plus = (SO3::exp(&(w + e)) * base_inverse).log();
                let minus = (SO3::exp(&(w - e)) * base_inverse).log();
                let numeric = (plus - minus) / (2.0 * h);
                let analytic = jl.column(k).into_owned();
                prop_assert!((numeric - analytic).amax() < 1e-8, "column {k}: {numeric} vs {analytic}");
            }
        }

        #[test]
        fn right_jacobian_matches_finite_differences(w in rotation_vector_up_to(3.0)) {
            // exp(ω + δ) ≈ exp(ω)·exp(J_r(ω) δ).
            let h = 1e-6;
            let base_inverse = SO3::exp(&w).inverse();
            let jr = SO3::right_jacobian(&w);
            for k in 0..3 {
                let e = Vector3::ith(k, h);
                let plus = (base_inverse * SO3::exp(&(w + e))).log();
                let minus = (base_inverse * SO3::exp(&(w - e))).log();
                let numeric = (plus - minus) / (2.0 * h);
                prop_assert!((numeric - jr.column(k)).amax() < 1e-8);
            }
            let product = jr * SO3::right_jacobian_inverse(&w);
            prop_assert!(max_diff(&product, &Matrix3::identity()) < 1e-12);
        }

        #[test]
        fn left_jacobian_inverse_inverts(w in rotation_vector()) {
            let product = SO3::left_jacobian(&w) * SO3::left_jacobian_inverse(&w);
            prop_assert!(max_diff(&product, &Matrix3::identity()) < 1e-12);
        }
    }
}
