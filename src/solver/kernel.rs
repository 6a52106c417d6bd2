//! Robust kernels ρ(s) applied to the squared Mahalanobis error s = eᵀΩe, as g2o applies them.
//!
//! The engine uses only the first derivative (g2o's first-order weighting): a residual block
//! contributes `ρ′·JᵀΩJ` to H and `ρ′·JᵀΩe` to the gradient, and `ρ(s)` to the objective.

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

impl RobustKernel {
    /// Returns `(ρ(s), ρ′(s))` for a squared error `s ≥ 0`, with g2o's formulas.
    pub fn evaluate(&self, s: f64) -> (f64, f64) {
        match *self {
            RobustKernel::None => (s, 1.0),
            RobustKernel::Huber { delta } => {
                let delta_squared = delta * delta;
                if s <= delta_squared {
                    (s, 1.0)
                } else {
                    let root = s.sqrt();
                    (2.0 * root * delta - delta_squared, delta / root)
                }
            }
            RobustKernel::Cauchy { delta } => {
                let delta_squared = delta * delta;
                let aux = s / delta_squared + 1.0;
                (delta_squared * aux.ln(), 1.0 / aux)
            }
            RobustKernel::Tukey { delta } => {
                let delta_squared = delta * delta;
                if s.sqrt() <= delta {
                    let one_minus = 1.0 - s / delta_squared;
                    (
                        delta_squared * (1.0 - one_minus.powi(3)) / 3.0,
                        one_minus * one_minus,
                    )
                } else {
                    (delta_squared / 3.0, 0.0)
                }
            }
        }
    }

    /// ρ(s) alone.
    pub fn rho(&self, s: f64) -> f64 {
        self.evaluate(s).0
    }

    /// A short name for reports and configuration ("none", "huber", "cauchy", "tukey").
    pub fn name(&self) -> &'static str {
        match self {
            RobustKernel::None => "none",
            RobustKernel::Huber { .. } => "huber",
            RobustKernel::Cauchy { .. } => "cauchy",
            RobustKernel::Tukey { .. } => "tukey",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kernels() -> [RobustKernel; 4] {
        [
            RobustKernel::None,
            RobustKernel::Huber { delta: 1.5 },
            RobustKernel::Cauchy { delta: 0.7 },
            RobustKernel::Tukey { delta: 2.0 },
        ]
    }

    #[test]
    fn known_values() {
        let huber = RobustKernel::Huber { delta: 2.0 };
        assert_eq!(huber.evaluate(3.0), (3.0, 1.0));
        let (rho, d) = huber.evaluate(9.0);
        assert!((rho - (2.0 * 2.0 * 3.0 - 4.0)).abs() < 1e-15);
        assert!((d - 2.0 / 3.0).abs() < 1e-15);
        let cauchy = RobustKernel::Cauchy { delta: 1.0 };
        let (rho, d) = cauchy.evaluate(1.0);
        assert!((rho - 2f64.ln()).abs() < 1e-15);
        assert!((d - 0.5).abs() < 1e-15);
        let tukey = RobustKernel::Tukey { delta: 2.0 };
        let (rho, d) = tukey.evaluate(2.0);
        assert!((rho - 4.0 * (1.0 - 0.125) / 3.0).abs() < 1e-15);
        assert!((d - 0.25).abs() < 1e-15);
        assert_eq!(tukey.evaluate(5.0), (4.0 / 3.0, 0.0));
    }

    #[test]
    fn derivative_matches_finite_differences() {
        for kernel in kernels() {
            for &s in &[0.01f64, 0.3, 1.0, 2.2, 3.9, 7.5, 20.0] {
                let h = 1e-6 * s.max(1.0);
                let numeric = (kernel.rho(s + h) - kernel.rho(s - h)) / (2.0 * h);
                let (_, analytic) = kernel.evaluate(s);
                assert!(
                    (numeric - analytic).abs() < 1e-6,
                    "{kernel:?} at s={s}: {numeric} vs {analytic}"
                );
            }
        }
    }

    #[test]
    fn kernels_agree_with_least_squares_near_zero() {
        for kernel in kernels() {
            let (rho, d) = kernel.evaluate(1e-10);
            assert!((rho - 1e-10).abs() < 1e-15, "{kernel:?}");
            assert!((d - 1.0).abs() < 1e-9, "{kernel:?}");
        }
    }
}
