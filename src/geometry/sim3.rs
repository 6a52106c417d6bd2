//! Sim(3): similarity transformations `S·X = s R X + t` with tangent `[ω, υ, σ]` (`s = e^σ`),
//! the exact exponential and logarithm, and g2o's `Sim3` formulas reproduced verbatim.

use std::ops::Mul;

use nalgebra::{Matrix3, Matrix4, Quaternion, Vector3};

use super::se3::SE3;
use super::so3::{hat, quaternion_from_rotation_matrix, vee, SO3};
use super::{check_storage, GeometryError, Matrix7, Vector7};

/// g2o's threshold on `|σ|`, `θ` and `1 − d` for its small-value branches.
const G2O_EPS: f64 = 0.00001;
/// Below this `√(θ² + σ²)` the exact `W` is summed as its power series.
const W_SERIES_RADIUS: f64 = 0.5;
/// Number of power-series terms for `W`; the remainder is below `0.5¹⁹/19! ≈ 2e-23`.
const W_SERIES_TERMS: usize = 18;
/// Below this angle (with `√(θ² + σ²) ≥ 0.5`) `A` and `B` take their θ → 0 limits (error O(θ²)).
const W_SMALL_ANGLE: f64 = 1e-6;

/// A similarity transformation: `S·X = s R X + t` with scale `s > 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    rotation: SO3,
    translation: Vector3<f64>,
    scale: f64,
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl Sim3 {
    /// The identity similarity (`R = I`, `t = 0`, `s = 1`).
    pub fn identity() -> Self {
        Self {
            rotation: SO3::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }

    /// The similarity with rotation `R`, translation `t` and scale `s`.
    pub fn new(rotation: SO3, translation: Vector3<f64>, scale: f64) -> Self {
        Self {
            rotation,
            translation,
            scale,
        }
    }

    /// The similarity `(R, t, scale)` built from a rigid transformation `(R, t)`.
    pub fn from_se3(t: &SE3, scale: f64) -> Self {
        Self::new(t.rotation(), t.translation(), scale)
    }

    /// The rotation part `R`.
    pub fn rotation(&self) -> SO3 {
        self.rotation
    }

    /// The translation part `t`.
    pub fn translation(&self) -> Vector3<f64> {
        self.translation
    }

    /// The scale `s`.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// The exact exponential of `[ω, υ, σ]`: `R = exp(ω)`, `s = e^σ`, `t = W υ` with
    /// `W = ∫₀¹ e^{στ} exp(τ[ω]×) dτ = A Ω + B Ω² + C I`.
    ///
    /// The coefficients are g2o's closed forms (`C = (s − 1)/σ`,
    /// `A = (aσ + (1 − b)θ)/(θc)`, `B = (C − ((b − 1)σ + aθ)/c)/θ²` with `a = s sin θ`,
    /// `b = s cos θ`, `c = θ² + σ²`), which are exact. Where they lose precision
    /// (`√(θ² + σ²) < 0.5`) `W` is summed as the power series `Σ Mᵏ/(k+1)!` of
    /// `M = σI + Ω`, and for θ < 1e-6 the exact θ → 0 limits are used. This differs from g2o,
    /// whose small-`σ` branch sets `C = 1` (error O(σ)); see [`Sim3::exp_g2o`] for g2o's map.
    pub fn exp(x: &Vector7<f64>) -> Self {
        let (omega, upsilon, sigma) = split7(x);
        Self {
            rotation: SO3::exp(&omega),
            translation: w_matrix(&omega, sigma) * upsilon,
            scale: sigma.exp(),
        }
    }

    /// The exact logarithm `[ω, υ, σ]`: `ω = log(R)` (‖ω‖ ≤ π), `σ = ln s`, `υ = W⁻¹ t` with the
    /// `W` of [`Sim3::exp`] (invertible unless σ = 0 and θ = 2π). A NaN or non-positive scale
    /// gives NaN components.
    pub fn log(&self) -> Vector7<f64> {
        let omega = self.rotation.log();
        let sigma = self.scale.ln();
        let upsilon = solve3(&w_matrix(&omega, sigma), &self.translation);
        stack7(&omega, &upsilon, sigma)
    }

    /// g2o's `Sim3(const Vector7d& update)` as bundled with ORB-SLAM2, verbatim, with
    /// `eps = 1e-5`:
    ///
    /// | case | C | A | B | R |
    /// |---|---|---|---|---|
    /// | \|σ\| < eps, θ < eps | 1 | ½ | ⅙ | I + Ω + Ω² |
    /// | \|σ\| < eps, θ ≥ eps | 1 | (1 − cos θ)/θ² | (θ − sin θ)/θ³ | Rodrigues |
    /// | \|σ\| ≥ eps, θ < eps | (s − 1)/σ | ((σ − 1)s + 1)/σ² | (½σ² − σ + 1)s/σ³ | I + Ω + Ω² |
    /// | \|σ\| ≥ eps, θ ≥ eps | (s − 1)/σ | (aσ + (1 − b)θ)/(θc) | (C − ((b − 1)σ + aθ)/c)/θ² | Rodrigues |
    ///
    /// Faithful to ORB-SLAM2's copy, the third row's `B` lacks the `− 1` of the true limit
    /// `((½σ² − σ + 1)s − 1)/σ³` (later g2o versions fix this and also use `I + Ω + Ω²/2`).
    /// The quaternion is taken from `R` as Eigen does and then normalised; g2o leaves it
    /// unnormalised, a difference below θ²/8 < 1.3e-11 in its norm.
    pub fn exp_g2o(x: &Vector7<f64>) -> Self {
        let (omega, upsilon, sigma) = split7(x);
        let theta = omega.norm();
        let omega_hat = hat(&omega);
        let omega_hat2 = omega_hat * omega_hat;
        let identity = Matrix3::identity();
        let s = sigma.exp();
        let rodrigues = || {
            identity
                + omega_hat * (theta.sin() / theta)
                + omega_hat2 * ((1.0 - theta.cos()) / (theta * theta))
        };
        let (a_coef, b_coef, c_coef, r);
        if sigma.abs() < G2O_EPS {
            c_coef = 1.0;
            if theta < G2O_EPS {
                a_coef = 0.5;
                b_coef = 1.0 / 6.0;
                r = identity + omega_hat + omega_hat * omega_hat;
            } else {
                let theta2 = theta * theta;
                a_coef = (1.0 - theta.cos()) / theta2;
                b_coef = (theta - theta.sin()) / (theta2 * theta);
                r = rodrigues();
            }
        } else {
            c_coef = (s - 1.0) / sigma;
            if theta < G2O_EPS {
                let sigma2 = sigma * sigma;
                a_coef = ((sigma - 1.0) * s + 1.0) / sigma2;
                b_coef = ((0.5 * sigma2 - sigma + 1.0) * s) / (sigma2 * sigma);
                r = identity + omega_hat + omega_hat2;
            } else {
                r = rodrigues();
                let a = s * theta.sin();
                let b = s * theta.cos();
                let theta2 = theta * theta;
                let sigma2 = sigma * sigma;
                let c = theta2 + sigma2;
                a_coef = (a * sigma + (1.0 - b) * theta) / (theta * c);
                b_coef = (c_coef - ((b - 1.0) * sigma + a * theta) / c) * 1.0 / theta2;
            }
        }
        let w = omega_hat * a_coef + omega_hat2 * b_coef + identity * c_coef;
        Self {
            rotation: SO3::from_raw_quaternion(quaternion_from_rotation_matrix(&r)),
            translation: w * upsilon,
            scale: s,
        }
    }

    /// g2o's `Sim3::log` as bundled with ORB-SLAM2, verbatim: the same four cases as
    /// [`Sim3::exp_g2o`] decided on `|σ| < 1e-5` and `d = ½(tr R − 1) > 1 − 1e-5`, with
    /// `ω = ½ ΔR` in the small-angle cases and `ω = θ/(2√(1 − d²)) ΔR`, `θ = acos d`, otherwise
    /// (`ΔR = (R₂₁ − R₁₂, R₀₂ − R₂₀, R₁₀ − R₀₁)`), then `υ = W⁻¹ t` by LU and `σ = ln s`.
    /// The small-angle `B` has the same missing `− 1` as in [`Sim3::exp_g2o`].
    pub fn log_g2o(&self) -> Vector7<f64> {
        let s = self.scale;
        let sigma = s.ln();
        let r = self.rotation.matrix();
        let d = 0.5 * (r[(0, 0)] + r[(1, 1)] + r[(2, 2)] - 1.0);
        let delta_r = vee(&r) * 2.0;
        let (omega, a_coef, b_coef, c_coef);
        if sigma.abs() < G2O_EPS {
            c_coef = 1.0;
            if d > 1.0 - G2O_EPS {
                omega = delta_r * 0.5;
                a_coef = 0.5;
                b_coef = 1.0 / 6.0;
            } else {
                let theta = d.acos();
                let theta2 = theta * theta;
                omega = delta_r * (theta / (2.0 * (1.0 - d * d).sqrt()));
                a_coef = (1.0 - theta.cos()) / theta2;
                b_coef = (theta - theta.sin()) / (theta2 * theta);
            }
        } else {
            c_coef = (s - 1.0) / sigma;
            if d > 1.0 - G2O_EPS {
                let sigma2 = sigma * sigma;
                omega = delta_r * 0.5;
                a_coef = ((sigma - 1.0) * s + 1.0) / sigma2;
                b_coef = ((0.5 * sigma2 - sigma + 1.0) * s) / (sigma2 * sigma);
            } else {
                let theta = d.acos();
                omega = delta_r * (theta / (2.0 * (1.0 - d * d).sqrt()));
                let theta2 = theta * theta;
                let a = s * theta.sin();
                let b = s * theta.cos();
                let c = theta2 + sigma * sigma;
                a_coef = (a * sigma + (1.0 - b) * theta) / (theta * c);
                b_coef = (c_coef - ((b - 1.0) * sigma + a * theta) / c) * 1.0 / theta2;
            }
        }
        let omega_hat = hat(&omega);
        let w = omega_hat * a_coef + omega_hat * omega_hat * b_coef + Matrix3::identity() * c_coef;
        let upsilon = solve3(&w, &self.translation);
        stack7(&omega, &upsilon, sigma)
    }

    /// The inverse `(Rᵀ, −(1/s) Rᵀ t, 1/s)`.
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self {
            rotation,
            translation: -rotation.rotate(&self.translation) / self.scale,
            scale: 1.0 / self.scale,
        }
    }

    /// Applies the similarity: `s R p + t`.
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.rotate(p) * self.scale + self.translation
    }

    /// The adjoint for tangent `[ω, υ, σ]`, so that `S·exp(x)·S⁻¹ = exp(Ad_S x)`:
    /// `[[R, 0, 0], [[t]× R, s R, −t], [0, 0, 1]]`.
    pub fn adjoint(&self) -> Matrix7<f64> {
        let r = self.rotation.matrix();
        let mut ad = Matrix7::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(hat(&self.translation) * r));
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&(r * self.scale));
        ad.fixed_view_mut::<3, 1>(3, 6)
            .copy_from(&(-self.translation));
        ad[(6, 6)] = 1.0;
        ad
    }

    /// The homogeneous 4×4 matrix `[[s R, t], [0, 1]]`.
    pub fn matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation.matrix() * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// The layout `[tx, ty, tz, qx, qy, qz, qw, s]`.
    pub fn to_storage(&self) -> [f64; 8] {
        let q = self.rotation.quaternion();
        let t = self.translation;
        [t.x, t.y, t.z, q.i, q.j, q.k, q.w, self.scale]
    }

    /// The inverse of [`Sim3::to_storage`]: reads `[tx, ty, tz, qx, qy, qz, qw, s]` and
    /// normalises the quaternion (unit length, `w >= 0`). Extra values are ignored.
    ///
    /// Unchecked, for values the program produced itself; use [`Sim3::try_from_storage`] for
    /// input from files.
    ///
    /// # Panics
    /// If `s.len() < 8` (like slice indexing).
    pub fn from_storage(s: &[f64]) -> Self {
        assert!(
            s.len() >= 8,
            "Sim3::from_storage needs [tx, ty, tz, qx, qy, qz, qw, s], got {} values",
            s.len()
        );
        Self {
            rotation: SO3::from_raw_quaternion(Quaternion::new(s[6], s[3], s[4], s[5])),
            translation: Vector3::new(s[0], s[1], s[2]),
            scale: s[7],
        }
    }

    /// Checked [`Sim3::from_storage`]: errors on a short slice, a non-finite value, a zero
    /// quaternion or a scale that is not strictly positive.
    pub fn try_from_storage(s: &[f64]) -> Result<Self, GeometryError> {
        check_storage(s, 8, "[tx, ty, tz, qx, qy, qz, qw, s]")?;
        if s[7] <= 0.0 {
            return Err(GeometryError::NonPositiveScale { scale: s[7] });
        }
        Ok(Self::from_storage(s))
    }

    /// The rigid pose `(R, t/s)` that ORB-SLAM2 recovers from a corrected `S_cw`
    /// (`OptimizeEssentialGraph`, `CorrectLoop`: `eigt *= 1/s`). It maps `X` to `S·X / s`.
    pub fn to_se3(&self) -> SE3 {
        SE3::new(self.rotation, self.translation / self.scale)
    }
}

impl Mul<Sim3> for Sim3 {
    type Output = Sim3;

    /// Composition `S₁S₂ = (R₁R₂, s₁R₁t₂ + t₁, s₁s₂)`.
    fn mul(self, rhs: Sim3) -> Sim3 {
        Sim3 {
            rotation: self.rotation * rhs.rotation,
            translation: self.rotation.rotate(&rhs.translation) * self.scale + self.translation,
            scale: self.scale * rhs.scale,
        }
    }
}

/// The exact `W(ω, σ) = ∫₀¹ e^{στ} exp(τ[ω]×) dτ` of the Sim(3) exponential (`t = W υ`).
pub(crate) fn w_matrix(omega: &Vector3<f64>, sigma: f64) -> Matrix3<f64> {
    let theta = omega.norm();
    let omega_hat = hat(omega);
    if theta.hypot(sigma) < W_SERIES_RADIUS {
        // W = Σ_k Mᵏ/(k+1)!, M = σI + Ω; term_k = term_{k−1} M/(k+1).
        let m = omega_hat + Matrix3::identity() * sigma;
        let mut term = Matrix3::identity();
        let mut w = term;
        for k in 1..=W_SERIES_TERMS {
            term = term * m / (k as f64 + 1.0);
            w += term;
        }
        return w;
    }
    let s = sigma.exp();
    let c_coef = if sigma == 0.0 {
        1.0
    } else {
        sigma.exp_m1() / sigma
    };
    let (a_coef, b_coef) = if theta < W_SMALL_ANGLE {
        // Here |σ| > 0.49, so the limits are well conditioned.
        let sigma2 = sigma * sigma;
        (
            ((sigma - 1.0) * s + 1.0) / sigma2,
            ((0.5 * sigma2 - sigma + 1.0) * s - 1.0) / (sigma2 * sigma),
        )
    } else {
        let a = s * theta.sin();
        let b = s * theta.cos();
        let theta2 = theta * theta;
        let c = theta2 + sigma * sigma;
        (
            (a * sigma + (1.0 - b) * theta) / (theta * c),
            (c_coef - ((b - 1.0) * sigma + a * theta) / c) / theta2,
        )
    };
    omega_hat * a_coef + omega_hat * omega_hat * b_coef + Matrix3::identity() * c_coef
}

/// Solves `W x = t` by LU with partial pivoting (as Eigen's `W.lu().solve(t)`); NaN when `W` is
/// singular.
fn solve3(w: &Matrix3<f64>, t: &Vector3<f64>) -> Vector3<f64> {
    w.lu().solve(t).unwrap_or_else(|| Vector3::repeat(f64::NAN))
}

/// Splits `[ω, υ, σ]`.
fn split7(x: &Vector7<f64>) -> (Vector3<f64>, Vector3<f64>, f64) {
    (
        Vector3::new(x[0], x[1], x[2]),
        Vector3::new(x[3], x[4], x[5]),
        x[6],
    )
}

/// `[ω; υ; σ]` as a 7-vector.
fn stack7(omega: &Vector3<f64>, upsilon: &Vector3<f64>, sigma: f64) -> Vector7<f64> {
    Vector7::from_column_slice(&[
        omega.x, omega.y, omega.z, upsilon.x, upsilon.y, upsilon.z, sigma,
    ])
}

#[cfg(test)]
mod tests {
    use std::f64::consts::{FRAC_PI_2, PI};

    use nalgebra::{Matrix4, Vector3, Vector6};
    use proptest::prelude::*;

    use super::super::test_support::*;
    use super::*;

    fn tangent(omega: &Vector3<f64>, upsilon: &Vector3<f64>, sigma: f64) -> Vector7<f64> {
        stack7(omega, upsilon, sigma)
    }

    #[test]
    fn hand_checked_similarity() {
        // Quarter turn about z, scale 2, shift (1, 0, 0): x ↦ 2y + (1, 0, 0).
        let s = Sim3::new(
            SO3::exp(&Vector3::new(0.0, 0.0, FRAC_PI_2)),
            Vector3::new(1.0, 0.0, 0.0),
            2.0,
        );
        let p = s.transform_point(&Vector3::x());
        assert!((p - Vector3::new(1.0, 2.0, 0.0)).amax() < 1e-15, "got {p}");
        let inverse = s.inverse();
        assert!((inverse.scale() - 0.5).abs() < 1e-16);
        assert!((inverse.transform_point(&p) - Vector3::x()).amax() < 1e-15);
        // Pure scaling: exp([0, υ, σ]) has t = (e^σ − 1)/σ υ.
        let sigma: f64 = 0.7;
        let u = Vector3::new(1.0, -2.0, 3.0);
        let pure = Sim3::exp(&tangent(&Vector3::zeros(), &u, sigma));
        let expected = u * (sigma.exp_m1() / sigma);
        assert!((pure.translation() - expected).amax() < 1e-15);
        assert!((pure.scale() - sigma.exp()).abs() < 1e-15);
    }

    #[test]
    fn w_regimes_agree_at_their_boundaries() {
        let d = Vector3::new(0.0, 0.6, 0.8);
        // The series/closed-form boundary at √(θ² + σ²) = 0.5, for a few mixtures.
        for fraction in [0.0, 0.3, 0.7, 1.0] {
            let theta = W_SERIES_RADIUS * fraction;
            let sigma = (W_SERIES_RADIUS * W_SERIES_RADIUS - theta * theta).sqrt();
            for (t, s) in [(theta, sigma), (theta, -sigma)] {
                let below = w_matrix(&(d * (t * (1.0 - 1e-12))), s * (1.0 - 1e-12));
                let above = w_matrix(&(d * (t * (1.0 + 1e-12))), s * (1.0 + 1e-12));
                let jump = max_diff(&below, &above);
                assert!(jump < 1e-12, "jump {jump} at θ = {t}, σ = {s}");
            }
        }
        // The θ → 0 limit boundary at θ = 1e-6 with large σ.
        let below = w_matrix(&(d * (W_SMALL_ANGLE * (1.0 - 1e-9))), 0.8);
        let above = w_matrix(&(d * (W_SMALL_ANGLE * (1.0 + 1e-9))), 0.8);
        assert!(max_diff(&below, &above) < 1e-14);
    }

    #[test]
    fn g2o_small_angle_coefficient_b_is_reproduced_and_is_wrong() {
        // |σ| ≥ 1e-5 and θ < 1e-5: ORB-SLAM2's bundled g2o uses B = (½σ² − σ + 1)s/σ³ where the
        // true limit is ((½σ² − σ + 1)s − 1)/σ³. With σ = 2e-5 the wrong B is ≈ 1/σ³ ≈ 1.25e14.
        let sigma: f64 = 2e-5;
        let omega = Vector3::new(0.0, 0.0, 5e-6);
        let upsilon = Vector3::new(1.0, 0.0, 0.0);
        let g2o = Sim3::exp_g2o(&tangent(&omega, &upsilon, sigma));
        let s = sigma.exp();
        let sigma2 = sigma * sigma;
        let a = ((sigma - 1.0) * s + 1.0) / sigma2;
        let b = ((0.5 * sigma2 - sigma + 1.0) * s) / (sigma2 * sigma);
        let c = (s - 1.0) / sigma;
        let w_hat = hat(&omega);
        let expected = (w_hat * a + w_hat * w_hat * b + Matrix3::identity() * c) * upsilon;
        assert_eq!(g2o.translation(), expected);
        // Ω²υ = −θ²υ here, so the translation is off by ≈ θ²/σ³ ≈ 3125 in x.
        let exact = Sim3::exp(&tangent(&omega, &upsilon, sigma));
        let error = (g2o.translation() - exact.translation()).norm();
        assert!((error - 3125.0).abs() < 1.0, "g2o error {error}");
        // g2o's log has the same coefficient, so its round trip is self-consistent.
        let back = g2o.log_g2o();
        assert!((back[3] - 1.0).abs() < 1e-6, "{back}");
    }

    #[test]
    fn g2o_log_small_angle_branch_is_far_off_when_the_scale_moves() {
        // θ = 1e-3 (< 4.47e-3, so d > 1 − 1e-5) and σ = 1e-3: the bundled log uses the wrong
        // B ≈ 1/σ³ = 1e9, so W ≈ B Ω² dominates and υ = W⁻¹ t comes out wrong.
        let x = tangent(
            &Vector3::new(0.0, 0.0, 1e-3),
            &Vector3::new(0.0, 1.0, 0.0),
            1e-3,
        );
        let s = Sim3::exp(&x);
        assert!((s.log() - x).amax() < 1e-15);
        let g2o = s.log_g2o();
        assert!((g2o[6] - x[6]).abs() < 1e-16, "σ = ln s is unaffected");
        assert!((g2o[4] - x[4]).abs() > 0.5, "υ_y = {} instead of 1", g2o[4]);
    }

    #[test]
    fn g2o_small_sigma_branch_drops_the_scale_from_w() {
        // |σ| < 1e-5: g2o sets C = 1 instead of (e^σ − 1)/σ ≈ 1 + σ/2.
        let sigma = 8e-6;
        let upsilon = Vector3::new(0.0, 0.0, 1.0);
        let x = tangent(&Vector3::new(0.3, 0.0, 0.0), &upsilon, sigma);
        let g2o = Sim3::exp_g2o(&x).translation();
        let exact = Sim3::exp(&x).translation();
        let gap = (exact - g2o).norm();
        assert!((gap - sigma / 2.0).abs() < 1e-7, "gap {gap}");
    }

    #[test]
    fn try_from_storage_rejects_bad_input() {
        assert!(matches!(
            Sim3::try_from_storage(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            Err(GeometryError::StorageLength {
                expected: 8,
                found: 7,
                ..
            })
        ));
        assert!(matches!(
            Sim3::try_from_storage(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
            Err(GeometryError::NonPositiveScale { .. })
        ));
        assert!(matches!(
            Sim3::try_from_storage(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, f64::INFINITY]),
            Err(GeometryError::NonFinite {
                index: 7,
                field: "s",
                ..
            })
        ));
        assert_eq!(
            Sim3::try_from_storage(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]),
            Ok(Sim3::identity())
        );
    }

    #[test]
    fn non_finite_input_gives_nan_without_panicking() {
        let nan = Vector7::repeat(f64::NAN);
        assert!(Sim3::exp(&nan).translation().x.is_nan());
        assert!(Sim3::exp_g2o(&nan).translation().x.is_nan());
        let bad_scale = Sim3::new(SO3::identity(), Vector3::new(1.0, 2.0, 3.0), -1.0);
        assert!(bad_scale.log()[6].is_nan());
        assert!(bad_scale.log_g2o()[6].is_nan());
        let nan_rotation = Sim3::from_storage(&[0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 1.0, 1.0]);
        assert!(nan_rotation.log()[0].is_nan());
        let se3 = SE3::exp(&Vector6::repeat(f64::NAN));
        assert!(se3.log()[0].is_nan() && se3.log_g2o()[0].is_nan());
        assert!(SE3::exp_g2o(&Vector6::repeat(f64::INFINITY))
            .translation()
            .x
            .is_nan());
    }

    proptest! {
        #[test]
        fn log_inverts_exp(x in sim3_tangent()) {
            let back = Sim3::exp(&x).log();
            let omega = Vector3::new(x[0], x[1], x[2]);
            let back_omega = Vector3::new(back[0], back[1], back[2]);
            prop_assert!(same_rotation_vector(&omega, &back_omega, 1e-13), "{x} -> {back}");
            if (back_omega - omega).amax() <= 1e-13 {
                prop_assert!((back - x).amax() < 1e-11, "{x} -> {back}");
            }
        }

        #[test]
        fn log_inverts_exp_for_tiny_angles_and_scales(
            d in direction(), a in tiny_angle(), u in translation(), sigma in tiny_angle(),
        ) {
            for s in [sigma, -sigma, 0.0] {
                let x = tangent(&(d * a), &u, s);
                let back = Sim3::exp(&x).log();
                prop_assert!((back - x).amax() < 1e-14, "{x} -> {back}");
            }
        }

        #[test]
        fn exp_inverts_log(s in sim3()) {
            let back = Sim3::exp(&s.log());
            prop_assert!(max_diff(&back.matrix(), &s.matrix()) < 1e-11);
        }

        #[test]
        fn exp_is_the_matrix_exponential(x in sim3_tangent()) {
            let (omega, upsilon, sigma) = split7(&x);
            let expected = generator(&omega, &upsilon, sigma).exp();
            let got = Sim3::exp(&x).matrix();
            prop_assert!(max_diff(&got, &expected) < 1e-12 * (1.0 + expected.amax()));
        }

        #[test]
        fn zero_log_scale_is_se3(w in rotation_vector(), u in translation(), p in translation()) {
            let sim = Sim3::exp(&tangent(&w, &u, 0.0));
            let se3 = SE3::exp(&Vector6::new(w.x, w.y, w.z, u.x, u.y, u.z));
            prop_assert!(max_diff(&sim.matrix(), &se3.matrix()) < 1e-13);
            prop_assert_eq!(sim.scale(), 1.0);
            prop_assert!((sim.transform_point(&p) - se3.transform_point(&p)).amax() < 1e-12);
            let via = Sim3::from_se3(&se3, 1.0);
            let sim_log = via.log();
            let se3_log = se3.log();
            prop_assert!((sim_log.fixed_rows::<6>(0) - se3_log).amax() < 1e-11);
            prop_assert_eq!(sim_log[6], 0.0);
        }

        #[test]
        fn g2o_exp_agrees_away_from_its_small_value_branches(
            // g2o's closed forms divide by θ² + σ², so they lose about eps/(θ² + σ²) of
            // relative accuracy: stay at θ, |σ| ≥ 1e-2 for a 1e-9 comparison.
            d in direction(), a in 1e-2..(PI - 1e-3), u in translation(),
            sigma in prop_oneof![-2.0..-1e-2f64, 1e-2..2.0f64],
        ) {
            let x = tangent(&(d * a), &u, sigma);
            let g2o = Sim3::exp_g2o(&x);
            let exact = Sim3::exp(&x);
            prop_assert!(max_diff(&g2o.matrix(), &exact.matrix()) < 1e-9);
        }

        #[test]
        fn g2o_log_agrees_away_from_its_small_value_branches(
            // g2o's log switches on d = cos θ > 1 − 1e-5, i.e. θ < 4.47e-3.
            d in direction(), a in 5e-3..(PI - 1e-2), u in translation(),
            sigma in prop_oneof![-2.0..-1e-3f64, 1e-3..2.0f64],
        ) {
            let s = Sim3::exp(&tangent(&(d * a), &u, sigma));
            prop_assert!((s.log_g2o() - s.log()).amax() < 1e-9);
        }

        #[test]
        fn inverse_and_group_axioms(a in sim3(), b in sim3(), c in sim3(), p in translation()) {
            let identity = Matrix4::identity();
            prop_assert!(max_diff(&(a * a.inverse()).matrix(), &identity) < 1e-12);
            prop_assert!(max_diff(&(a.inverse() * a).matrix(), &identity) < 1e-12);
            let left = ((a * b) * c).matrix();
            prop_assert!(max_diff(&left, &(a * (b * c)).matrix()) < 1e-12 * (1.0 + left.amax()));
            let product = a.matrix() * b.matrix();
            prop_assert!(max_diff(&(a * b).matrix(), &product) < 1e-12 * (1.0 + product.amax()));
            let composed = a.transform_point(&b.transform_point(&p));
            prop_assert!(((a * b).transform_point(&p) - composed).amax() < 1e-12 * (1.0 + composed.amax()));
        }

        #[test]
        fn transform_point_matches_matrix(s in sim3(), p in translation()) {
            let h = s.matrix() * p.push(1.0);
            prop_assert!((s.transform_point(&p) - h.xyz()).amax() < 1e-12 * (1.0 + h.amax()));
        }

        #[test]
        fn adjoint_conjugates_the_exponential(
            s in sim3(), w in rotation_vector_up_to(3.0), u in translation(), sigma in -1.0..1.0f64,
        ) {
            let x = tangent(&w, &u, sigma);
            let lhs = (s * Sim3::exp(&x) * s.inverse()).matrix();
            let rhs = Sim3::exp(&(s.adjoint() * x)).matrix();
            prop_assert!(max_diff(&lhs, &rhs) < 1e-10 * (1.0 + lhs.amax()));
        }

        #[test]
        fn to_se3_divides_the_translation_by_the_scale(s in sim3(), p in translation()) {
            let rigid = s.to_se3();
            let expected = s.transform_point(&p) / s.scale();
            prop_assert!((rigid.transform_point(&p) - expected).amax() < 1e-12 * (1.0 + expected.amax()));
            prop_assert_eq!(rigid.rotation(), s.rotation());
        }

        #[test]
        fn storage_round_trip(s in sim3()) {
            let storage = s.to_storage();
            let back = Sim3::from_storage(&storage);
            prop_assert!(max_diff(&back.matrix(), &s.matrix()) < 1e-15 * (1.0 + s.matrix().amax()));
            prop_assert_eq!(back.scale(), s.scale());
            prop_assert_eq!(Sim3::try_from_storage(&storage), Ok(back));
        }
    }
}
