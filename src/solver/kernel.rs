//! Robust kernels ρ(s) applied to the squared Mahalanobis error s = eᵀΩe, as g2o applies them.
//!
//! The NLLS-engine issue fills in the kernel functions.

/// A robust kernel and its width δ.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum RobustKernel {
    /// ρ(s) = s.
    #[default]
    None,
    /// g2o's Huber: ρ(s) = s for s ≤ δ², 2δ√s − δ² beyond.
    Huber {
        /// Width δ.
        delta: f64,
    },
    /// g2o's Cauchy: ρ(s) = δ² log(1 + s/δ²).
    Cauchy {
        /// Width δ.
        delta: f64,
    },
    /// g2o's Tukey.
    Tukey {
        /// Width δ.
        delta: f64,
    },
}
