//! SE(2): planar rigid motions, for 2-D pose graphs (g2o `VERTEX_SE2` / `EDGE_SE2`).
//!
//! Conventions (chosen so that residuals are comparable with GTSAM's `Pose2`):
//! - storage `[x, y, θ]` (g2o's file order), θ normalised to (−π, π];
//! - tangent `[υx, υy, ω]` (translation FIRST, as GTSAM's `Pose2` tangent and g2o's
//!   `EDGE_SE2` information ordering; note this differs from SE(3)'s `[ω, υ]`);
//! - `T_ab` maps points of frame b into frame a: `p_a = R(θ)·p_b + t`;
//! - `exp`/`log` are the exact group exponential and logarithm (GTSAM's `Pose2::Expmap` /
//!   `Pose2::Logmap`), with Taylor expansions near θ = 0.

use std::f64::consts::PI;
use std::ops::Mul;

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Below this |θ| the exp/log/Jacobian coefficients use their Taylor expansions.
const SMALL_ANGLE: f64 = 1e-6;

/// Wraps an angle into (−π, π].
pub fn normalize_angle(theta: f64) -> f64 {
    if theta > -PI && theta <= PI {
        return theta;
    }
    let wrapped = (theta + PI).rem_euclid(2.0 * PI) - PI;
    if wrapped <= -PI {
        wrapped + 2.0 * PI
    } else {
        wrapped
    }
}

/// A planar rigid motion (rotation angle and translation; cos θ and sin θ are cached so that
/// composition and inversion need no trigonometry).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SE2 {
    angle: f64,
    cos: f64,
    sin: f64,
    translation: Vector2<f64>,
}

/// `sin θ / θ` and `(1 − cos θ) / θ`, stable near θ = 0.
fn sinc_terms(theta: f64) -> (f64, f64) {
    if theta.abs() < SMALL_ANGLE {
        let t2 = theta * theta;
        (1.0 - t2 / 6.0, theta / 2.0 - theta * t2 / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta)
    }
}

/// `sin θ / θ` and `(1 − cos θ) / θ` from known sin θ and cos θ.
fn sinc_terms_cached(theta: f64, sin: f64, cos: f64) -> (f64, f64) {
    if theta.abs() < SMALL_ANGLE {
        sinc_terms(theta)
    } else {
        (sin / theta, (1.0 - cos) / theta)
    }
}

/// `(θ − sin θ) / θ²` and `(1 − cos θ) / θ²`, stable near θ = 0.
fn jacobian_terms(theta: f64) -> (f64, f64) {
    let (sin, cos) = theta.sin_cos();
    jacobian_terms_cached(theta, sin, cos)
}

/// [`jacobian_terms`] from known sin θ and cos θ.
fn jacobian_terms_cached(theta: f64, sin: f64, cos: f64) -> (f64, f64) {
    if theta.abs() < SMALL_ANGLE {
        let t2 = theta * theta;
        (theta / 6.0 - theta * t2 / 120.0, 0.5 - t2 / 24.0)
    } else {
        let t2 = theta * theta;
        ((theta - sin) / t2, (1.0 - cos) / t2)
    }
}

/// `J_r⁻¹` from the coefficients of [`sinc_terms`] and [`jacobian_terms`].
fn right_jacobian_inverse_from_terms(
    xi: &Vector3<f64>,
    a: f64,
    b: f64,
    f: f64,
    g: f64,
) -> Matrix3<f64> {
    // J_r = [[A, c], [0, 1]], A = [[a, b], [−b, a]] ⇒ J_r⁻¹ = [[A⁻¹, −A⁻¹c], [0, 1]].
    let (r1, r2) = (xi.x, xi.y);
    let c = Vector2::new(r1 * f - r2 * g, r1 * g + r2 * f);
    let det = a * a + b * b;
    let a_inv = Matrix2::new(a, -b, b, a) / det;
    let k = a_inv * c;
    Matrix3::new(
        a_inv[(0, 0)],
        a_inv[(0, 1)],
        -k.x,
        a_inv[(1, 0)],
        a_inv[(1, 1)],
        -k.y,
        0.0,
        0.0,
        1.0,
    )
}

impl SE2 {
    /// The identity motion.
    pub fn identity() -> Self {
        Self {
            angle: 0.0,
            cos: 1.0,
            sin: 0.0,
            translation: Vector2::zeros(),
        }
    }

    /// A motion from its angle (normalised) and translation.
    pub fn new(angle: f64, translation: Vector2<f64>) -> Self {
        let angle = normalize_angle(angle);
        let (sin, cos) = angle.sin_cos();
        Self {
            angle,
            cos,
            sin,
            translation,
        }
    }

    /// Rotation angle in (−π, π].
    pub fn angle(&self) -> f64 {
        self.angle
    }

    /// Translation.
    pub fn translation(&self) -> Vector2<f64> {
        self.translation
    }

    /// The 2×2 rotation matrix.
    pub fn rotation_matrix(&self) -> Matrix2<f64> {
        Matrix2::new(self.cos, -self.sin, self.sin, self.cos)
    }

    /// The 3×3 homogeneous matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        let r = self.rotation_matrix();
        Matrix3::new(
            r[(0, 0)],
            r[(0, 1)],
            self.translation.x,
            r[(1, 0)],
            r[(1, 1)],
            self.translation.y,
            0.0,
            0.0,
            1.0,
        )
    }

    /// Exponential of a tangent vector `[υx, υy, ω]`.
    pub fn exp(xi: &Vector3<f64>) -> Self {
        let theta = xi.z;
        let (a, b) = sinc_terms(theta);
        // V = [[a, −b], [b, a]]
        let t = Vector2::new(a * xi.x - b * xi.y, b * xi.x + a * xi.y);
        Self::new(theta, t)
    }

    /// Logarithm `[υx, υy, ω]`, the inverse of [`SE2::exp`] for |ω| < π.
    pub fn log(&self) -> Vector3<f64> {
        let theta = self.angle;
        let (a, b) = sinc_terms_cached(theta, self.sin, self.cos);
        // V⁻¹ = [[a, b], [−b, a]] / (a² + b²)
        let det = a * a + b * b;
        let t = self.translation;
        Vector3::new((a * t.x + b * t.y) / det, (-b * t.x + a * t.y) / det, theta)
    }

    /// The inverse motion.
    pub fn inverse(&self) -> Self {
        let rt = self.rotation_matrix().transpose();
        Self {
            angle: normalize_angle(-self.angle),
            cos: self.cos,
            sin: -self.sin,
            translation: -(rt * self.translation),
        }
    }

    /// Applies the motion to a point.
    pub fn transform_point(&self, p: &Vector2<f64>) -> Vector2<f64> {
        self.rotation_matrix() * p + self.translation
    }

    /// Adjoint for the `[υ, ω]` tangent: `Ad_T ξ = log(T·exp(ξ)·T⁻¹)`,
    /// `[[R, (t_y, −t_x)ᵀ], [0, 1]]`.
    pub fn adjoint(&self) -> Matrix3<f64> {
        let r = self.rotation_matrix();
        Matrix3::new(
            r[(0, 0)],
            r[(0, 1)],
            self.translation.y,
            r[(1, 0)],
            r[(1, 1)],
            -self.translation.x,
            0.0,
            0.0,
            1.0,
        )
    }

    /// Right Jacobian `J_r(ξ)`: `exp(ξ + δ) ≈ exp(ξ)·exp(J_r(ξ)·δ)`.
    pub fn right_jacobian(xi: &Vector3<f64>) -> Matrix3<f64> {
        let theta = xi.z;
        let (a, b) = sinc_terms(theta);
        let (f, g) = jacobian_terms(theta);
        let (r1, r2) = (xi.x, xi.y);
        Matrix3::new(a, b, r1 * f - r2 * g, -b, a, r1 * g + r2 * f, 0.0, 0.0, 1.0)
    }

    /// Inverse of the right Jacobian (exists for |ω| < 2π).
    pub fn right_jacobian_inverse(xi: &Vector3<f64>) -> Matrix3<f64> {
        let theta = xi.z;
        let (sin, cos) = theta.sin_cos();
        let (a, b) = sinc_terms_cached(theta, sin, cos);
        let (f, g) = jacobian_terms_cached(theta, sin, cos);
        right_jacobian_inverse_from_terms(xi, a, b, f, g)
    }

    /// `log(self)` and `J_r⁻¹(log(self))` together, reusing the cached sin θ and cos θ
    /// (the pair a Lie-log residual needs).
    pub fn log_with_right_jacobian_inverse(&self) -> (Vector3<f64>, Matrix3<f64>) {
        let theta = self.angle;
        let (a, b) = sinc_terms_cached(theta, self.sin, self.cos);
        let det = a * a + b * b;
        let t = self.translation;
        let xi = Vector3::new((a * t.x + b * t.y) / det, (-b * t.x + a * t.y) / det, theta);
        let (f, g) = jacobian_terms_cached(theta, self.sin, self.cos);
        (xi, right_jacobian_inverse_from_terms(&xi, a, b, f, g))
    }

    /// Storage `[x, y, θ]`.
    pub fn to_storage(&self) -> [f64; 3] {
        [self.translation.x, self.translation.y, self.angle]
    }

    /// Inverse of [`SE2::to_storage`] (normalises θ). `s.len() >= 3`.
    pub fn from_storage(s: &[f64]) -> Self {
        Self::new(s[2], Vector2::new(s[0], s[1]))
    }
}

impl Mul<SE2> for SE2 {
    type Output = SE2;

    fn mul(self, rhs: SE2) -> SE2 {
        SE2 {
            angle: normalize_angle(self.angle + rhs.angle),
            cos: self.cos * rhs.cos - self.sin * rhs.sin,
            sin: self.sin * rhs.cos + self.cos * rhs.sin,
            translation: self.rotation_matrix() * rhs.translation + self.translation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn tangent() -> impl Strategy<Value = Vector3<f64>> {
        (-5.0..5.0f64, -5.0..5.0f64, -3.1..3.1f64).prop_map(|(x, y, t)| Vector3::new(x, y, t))
    }

    #[test]
    fn quarter_turn_maps_x_to_y() {
        let t = SE2::new(PI / 2.0, Vector2::new(1.0, 0.0));
        let p = t.transform_point(&Vector2::new(1.0, 0.0));
        assert_relative_eq!(p, Vector2::new(1.0, 1.0), epsilon = 1e-12);
    }

    #[test]
    fn normalize_angle_range() {
        assert_relative_eq!(normalize_angle(3.0 * PI), PI, epsilon = 1e-12);
        assert_relative_eq!(normalize_angle(-PI), PI, epsilon = 1e-12);
        assert_relative_eq!(normalize_angle(0.5 - 4.0 * PI), 0.5, epsilon = 1e-12);
    }

    #[test]
    fn log_matches_gtsam_value() {
        // gtsam.Pose2.Logmap(gtsam.Pose2(1, 2, 1.0)) = [1.91524386, 1.33048772, 1.0]
        let log = SE2::new(1.0, Vector2::new(1.0, 2.0)).log();
        assert_relative_eq!(
            log,
            Vector3::new(1.91524386, 1.33048772, 1.0),
            epsilon = 1e-7
        );
    }

    proptest! {
        #[test]
        fn exp_log_round_trip(xi in tangent()) {
            let back = SE2::exp(&xi).log();
            prop_assert!((back - xi).norm() < 1e-9);
        }

        #[test]
        fn tiny_angles_round_trip(x in -1.0..1.0f64, y in -1.0..1.0f64, t in -1e-7..1e-7f64) {
            let xi = Vector3::new(x, y, t);
            prop_assert!((SE2::exp(&xi).log() - xi).norm() < 1e-12);
        }

        #[test]
        fn inverse_composes_to_identity(xi in tangent()) {
            let t = SE2::exp(&xi);
            let id = t * t.inverse();
            prop_assert!(id.angle().abs() < 1e-12 && id.translation().norm() < 1e-12);
        }

        #[test]
        fn matrix_composition(a in tangent(), b in tangent()) {
            let (ta, tb) = (SE2::exp(&a), SE2::exp(&b));
            prop_assert!(((ta * tb).matrix() - ta.matrix() * tb.matrix()).norm() < 1e-9);
        }

        #[test]
        fn adjoint_identity(a in tangent(), b in -1.0..1.0f64, c in -1.0..1.0f64, d in -1.0..1.0f64) {
            let t = SE2::exp(&a);
            let xi = Vector3::new(b, c, d);
            let lhs = (t * SE2::exp(&xi) * t.inverse()).matrix();
            let rhs = SE2::exp(&(t.adjoint() * xi)).matrix();
            prop_assert!((lhs - rhs).norm() < 1e-9);
        }

        #[test]
        fn right_jacobian_matches_finite_differences(xi in tangent()) {
            let j = SE2::right_jacobian(&xi);
            let base_inv = SE2::exp(&xi).inverse();
            let h = 1e-6;
            for k in 0..3 {
                let mut d = Vector3::zeros();
                d[k] = h;
                let plus = (base_inv * SE2::exp(&(xi + d))).log();
                let minus = (base_inv * SE2::exp(&(xi - d))).log();
                let col = (plus - minus) / (2.0 * h);
                prop_assert!((col - j.column(k)).norm() < 1e-6);
            }
            let inv = SE2::right_jacobian_inverse(&xi);
            prop_assert!((inv * j - Matrix3::identity()).norm() < 1e-9);
            let (log, inv_cached) = SE2::exp(&xi).log_with_right_jacobian_inverse();
            prop_assert!((log - xi).norm() < 1e-9);
            prop_assert!((inv_cached - inv).norm() < 1e-8);
        }
    }
}
