//! Lie groups SO(3), SE(3) and Sim(3) with the conventions of g2o (the copy bundled with
//! ORB-SLAM2), which every optimisation task of slamopt is written against.
//!
//! # Conventions
//!
//! * **Rotations** are stored as unit quaternions normalised so that `w >= 0` (g2o's
//!   `normalizeRotation`). The matrix of a rotation is the usual `R` with `p' = R p`.
//! * **Poses** `T_ab` map coordinates of frame `b` into frame `a`: `p_a = R p_b + t`. ORB-SLAM2
//!   stores keyframe and frame poses as **`T_cw`** (world → camera): `p_c = R X_w + t`; the camera
//!   centre in the world is `−Rᵀ t`.
//! * **Similarities** act as `S·X = s R X + t`; composition is `S₁S₂ = (R₁R₂, s₁R₁t₂ + t₁, s₁s₂)`
//!   and the inverse is `(Rᵀ, −(1/s) Rᵀ t, 1/s)`.
//! * **Tangent vectors put the rotation first**: SO(3) `ω`, SE(3) `ξ = [ω, υ]`, Sim(3)
//!   `[ω, υ, σ]` with `s = e^σ`. `exp` is the true group exponential (`SE3::exp(ξ)` is the matrix
//!   exponential of `[[ω]×, υ; 0, 0]`), so the translation of `exp(ξ)` is `J_l(ω) υ`, not `υ`.
//! * **Updates are left-multiplicative**, as in g2o's `VertexSE3Expmap::oplusImpl` and
//!   `VertexSim3Expmap::oplusImpl`: `x ← exp(δ)·x`.
//! * **Adjoints** satisfy `T·exp(ξ)·T⁻¹ = exp(Ad_T ξ)` in the tangent order above.
//! * Every composition, inverse and constructor renormalises the quaternion (g2o's `SE3Quat`
//!   does the same; its `Sim3` does not, a difference at rounding level).
//! * **Jacobians**: `SO3::left_jacobian(ω)` satisfies `exp(ω + δ) ≈ exp(J_l δ)·exp(ω)` (it is
//!   also the `V` of `SE3::exp`); right Jacobians satisfy `exp(ξ + δ) ≈ exp(ξ)·exp(J_r δ)`.
//! * **Storage** (the order used in g2o files): SE(3) `[tx, ty, tz, qx, qy, qz, qw]`, Sim(3)
//!   `[tx, ty, tz, qx, qy, qz, qw, s]`.
//!
//! # Exact maps and g2o's verbatim maps
//!
//! `exp`/`log` are exact and numerically stable everywhere (Taylor series near 0, quaternion
//! based logarithm that stays accurate up to π). `SE3::exp_g2o`/`SE3::log_g2o` and
//! `Sim3::exp_g2o`/`Sim3::log_g2o` reproduce g2o's formulas verbatim, including the first-order
//! small-angle branch (`R = V = I + Ω + Ω²` for θ < 1e-5) and, for Sim(3), the small-angle
//! coefficient `B` of ORB-SLAM2's bundled copy (see [`Sim3::exp_g2o`]); use them only when
//! bit-for-bit faithfulness to ORB-SLAM2 matters more than accuracy.
//!
//! That `B` lacks a `− 1` (`(½σ² − σ + 1)s/σ³` instead of `((½σ² − σ + 1)s − 1)/σ³`; fixed in
//! later g2o). It is used whenever `|σ| ≥ 1e-5` and the rotation is small — θ < 1e-5 in `exp`,
//! θ < 4.47e-3 (`d > 1 − 1e-5`) in `log` — and there it is ≈ 1/σ³: `exp_g2o` of
//! `[0, 0, 5e-6, 1, 0, 0, 2e-5]` is off by ≈ 3125 in translation, and `log_g2o` of the exact
//! `exp([0, 0, 1e-3, 0, 1, 0, 1e-3])` returns `υ ≈ (5e-7, −1e-3, 0)` instead of `(0, 1, 0)`.
//! ORB-SLAM2's `EdgeSim3::computeError` is `(S_ji·S_iw·S_jw⁻¹).log()`, so monocular essential-graph
//! residuals (scale not fixed) of nearly aligned keyframes go through that branch.
//!
//! # Cameras
//!
//! [`PinholeCamera`], OpenCV's radial-tangential [`RadTan`] distortion (with the 5-iteration
//! inverse of `cv::undistortPoints`) and the rectified [`StereoCamera`] projecting to
//! `[u, v, u − bf/z]`.

mod camera;
pub mod se2;
mod se3;
mod sim3;
mod so3;
#[cfg(test)]
mod test_support;

pub use camera::{PinholeCamera, RadTan, StereoCamera};
pub use se3::SE3;
pub use sim3::Sim3;
pub use so3::{hat, vee, SO3};

/// A 7-vector of `f64`: the Sim(3) tangent `[ω, υ, σ]`.
pub type Vector7<T = f64> = nalgebra::SVector<T, 7>;
/// A 7×7 matrix of `f64`: the Sim(3) adjoint and Sim(3) Jacobians.
pub type Matrix7<T = f64> = nalgebra::SMatrix<T, 7, 7>;

/// Errors of the checked constructors (`try_from_storage`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// The storage slice is shorter than the group's storage layout.
    #[error("storage has {found} values, expected at least {expected} ({layout})")]
    StorageLength {
        /// Number of values needed.
        expected: usize,
        /// Number of values given.
        found: usize,
        /// The layout that was expected, e.g. `"[tx, ty, tz, qx, qy, qz, qw]"`.
        layout: &'static str,
    },
    /// A storage value is NaN or infinite.
    #[error("storage value {index} ({field}) is not finite: {value}")]
    NonFinite {
        /// Position in the storage slice.
        index: usize,
        /// Name of the field at that position.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// The quaternion has (numerically) zero norm and cannot be normalised.
    #[error("quaternion [qx, qy, qz, qw] has zero norm and cannot be normalised")]
    DegenerateQuaternion,
    /// A camera intrinsic is unusable.
    #[error("camera intrinsic {field} = {value} is invalid: {reason}")]
    InvalidIntrinsic {
        /// Name of the intrinsic (`fx`, `fy`, `cx`, `cy`).
        field: &'static str,
        /// The offending value.
        value: f64,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// A Sim(3) scale is not strictly positive.
    #[error("Sim(3) scale must be > 0, got {scale}")]
    NonPositiveScale {
        /// The offending scale.
        scale: f64,
    },
}

/// Field names of the SE(3)/Sim(3) storage layouts, for error messages.
const STORAGE_FIELDS: [&str; 8] = ["tx", "ty", "tz", "qx", "qy", "qz", "qw", "s"];

/// Checks that `s` holds at least `expected` finite values of the given layout.
fn check_storage(s: &[f64], expected: usize, layout: &'static str) -> Result<(), GeometryError> {
    if s.len() < expected {
        return Err(GeometryError::StorageLength {
            expected,
            found: s.len(),
            layout,
        });
    }
    for (index, (&value, field)) in s.iter().zip(STORAGE_FIELDS).take(expected).enumerate() {
        if !value.is_finite() {
            return Err(GeometryError::NonFinite {
                index,
                field,
                value,
            });
        }
    }
    let quaternion_norm_squared: f64 = s[3..7].iter().map(|v| v * v).sum();
    if quaternion_norm_squared < f64::MIN_POSITIVE {
        return Err(GeometryError::DegenerateQuaternion);
    }
    Ok(())
}
