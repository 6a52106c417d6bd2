//! Levenberg-Marquardt with two schedules.
//!
//! **g2o** (`optimization_algorithm_levenberg.cpp`, ORB-SLAM2's bundled copy): λ₀ = τ·max diag H
//! (or the user's λ), damping `H + λI`, gain ratio ρ = (χ²_old − χ²_new)/(Δᵀ(λΔ + b) + 1e-3)
//! with χ² = Σρ(s) = 2·cost and b = −g, Nielsen's update clamped to [1/3, 2/3] on success,
//! λ ← λν, ν ← 2ν on failure (a failed solve counts as χ²_new = ∞), at most `max_trials` trials
//! per iteration (the solve ends when they run out), and the optional ORB-SLAM2 stop rule (three
//! iterations in a row with a relative decrease below 0.1 %).
//!
//! **Ceres** (`levenberg_marquardt_strategy.cc`): see [`CeresLevenbergMarquardt`]; the outer loop
//! is [`super::trust_region`].

use super::trust_region::{CeresStrategy, StepOutcome};
use super::Engine;
use crate::solver::report::Termination;

/// g2o's constant added to the predicted decrease.
const G2O_DENOMINATOR_GUARD: f64 = 1e-3;

/// Runs g2o's Levenberg-Marquardt.
pub(crate) fn run_g2o(engine: &mut Engine<'_, '_, '_, '_>) -> Termination {
    let options = engine.options;
    let mut lambda = 0.0;
    let mut nu = 2.0;
    let mut bad_iterations = 0usize;
    loop {
        if let Some(t) = engine.interrupted() {
            return t;
        }
        if engine.iterations() >= options.max_iterations {
            return Termination::MaxIterations;
        }
        engine.begin_iteration();
        if engine.linearize().is_none() {
            return Termination::Diverged;
        }
        let gradient_max_norm = engine.gradient_max_norm();
        if engine.iterations() == 0 {
            lambda = match options.initial_lambda {
                Some(l) if l > 0.0 => l,
                _ => {
                    engine.lin.hessian.diagonal(&mut engine.work);
                    let max_diagonal = engine.work.iter().fold(0.0f64, |m, d| m.max(d.abs()));
                    options.tau * max_diagonal
                }
            };
            nu = 2.0;
            bad_iterations = 0;
        }
        if gradient_max_norm <= options.gradient_tolerance {
            return Termination::GradientTolerance;
        }
        let initial_chi = 2.0 * engine.cost;
        let mut current_chi = initial_chi;
        engine.set_rhs_to_negative_gradient();
        let mut trials = 0usize;
        let mut rho;
        let mut accepted = false;
        let mut step_norm;
        let mut parameters_converged = false;
        loop {
            if let Some(t) = engine.interrupted() {
                engine.end_iteration(
                    initial_chi / 2.0 - engine.cost,
                    gradient_max_norm,
                    0.0,
                    lambda,
                    f64::NAN,
                    accepted,
                );
                return t;
            }
            engine.damping.iter_mut().for_each(|d| *d = lambda);
            let solved = engine.solve_step(true).is_ok();
            step_norm = if solved { engine.step_norm() } else { 0.0 };
            let trial = if solved {
                engine.evaluate_trial()
            } else {
                None
            };
            let new_chi = trial.map_or(f64::INFINITY, |e| 2.0 * e.cost);
            // Δᵀ(λΔ + b), b = −g
            let predicted = if solved {
                let step_squared: f64 = engine.step.iter().map(|v| v * v).sum();
                lambda * step_squared - engine.gradient_dot_step()
            } else {
                0.0
            };
            rho = (current_chi - new_chi) / (predicted + G2O_DENOMINATOR_GUARD);
            trials += 1;
            if rho > 0.0 && new_chi.is_finite() {
                if let Some(e) = trial {
                    parameters_converged = engine.parameter_tolerance_reached();
                    engine.accept_trial(e);
                }
                accepted = true;
                let alpha = 1.0 - (2.0 * rho - 1.0).powi(3);
                let scale = alpha.clamp(1.0 / 3.0, 2.0 / 3.0);
                lambda *= scale;
                nu = 2.0;
                current_chi = new_chi;
            } else {
                engine.rejected_steps += 1;
                lambda *= nu;
                nu *= 2.0;
            }
            if !(rho < 0.0 && trials < options.max_trials && lambda.is_finite()) {
                break;
            }
        }
        engine.end_iteration(
            (initial_chi - current_chi) / 2.0,
            gradient_max_norm,
            step_norm,
            lambda,
            rho,
            accepted,
        );
        if !lambda.is_finite() {
            return Termination::NoProgress;
        }
        if trials >= options.max_trials {
            return Termination::NoProgress;
        }
        if rho == 0.0
            || (initial_chi - current_chi).abs() <= options.function_tolerance * initial_chi
        {
            return Termination::FunctionTolerance;
        }
        if accepted && parameters_converged {
            return Termination::ParameterTolerance;
        }
        if options.orbslam_stop_rule {
            if (initial_chi - current_chi) * 1e3 < initial_chi {
                bad_iterations += 1;
            } else {
                bad_iterations = 0;
            }
            if bad_iterations >= 3 {
                return Termination::FunctionTolerance;
            }
        }
    }
}

/// Ceres' LM strategy: radius μ (λ = 1/μ), Marquardt damping on the Jacobi-scaled system
/// `diag(clamp(diag(J̃ᵀJ̃), min, max))/μ`, Nielsen's update on success (`μ ← μ/max(1/3,
/// 1−(2ρ−1)³)`, ν ← 2), `μ ← μ/ν, ν ← 2ν` on rejection with the diagonal reused.
///
/// The system is solved in the unscaled variables: with scaling s, `(S H S + D̃) δ̃ = −S g`
/// is the same as `(H + S⁻¹ D̃ S⁻¹) δ = −g` with `δ = S δ̃`.
#[derive(Debug)]
pub(crate) struct CeresLevenbergMarquardt {
    radius: f64,
    max_radius: f64,
    decrease_factor: f64,
    diagonal: Vec<f64>,
    reuse_diagonal: bool,
    min_diagonal: f64,
    max_diagonal: f64,
}

impl CeresLevenbergMarquardt {
    pub fn new(engine: &Engine<'_, '_, '_, '_>) -> Self {
        Self {
            radius: engine.options.initial_radius,
            max_radius: engine.options.max_radius,
            decrease_factor: 2.0,
            diagonal: vec![0.0; engine.dimension()],
            reuse_diagonal: false,
            min_diagonal: engine.options.min_lm_diagonal,
            max_diagonal: engine.options.max_lm_diagonal,
        }
    }
}

impl CeresStrategy for CeresLevenbergMarquardt {
    fn compute_step(
        &mut self,
        engine: &mut Engine<'_, '_, '_, '_>,
        scaling: &[f64],
    ) -> StepOutcome {
        if !self.reuse_diagonal {
            engine.lin.hessian.diagonal(&mut self.diagonal);
            for (d, s) in self.diagonal.iter_mut().zip(scaling) {
                *d = (*d * s * s).clamp(self.min_diagonal, self.max_diagonal);
            }
            self.reuse_diagonal = true;
        }
        for ((damping, d), s) in engine.damping.iter_mut().zip(&self.diagonal).zip(scaling) {
            *damping = d / (self.radius * s * s);
        }
        engine.set_rhs_to_negative_gradient();
        match engine.solve_step(true) {
            Ok(()) => StepOutcome::Computed,
            Err(_) => StepOutcome::Failed,
        }
    }

    fn step_accepted(&mut self, rho: f64, _step_norm_scaled: f64) {
        let factor = (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
        self.radius = (self.radius / factor).min(self.max_radius);
        self.decrease_factor = 2.0;
        self.reuse_diagonal = false;
    }

    fn step_rejected(&mut self) {
        self.radius /= self.decrease_factor;
        self.decrease_factor *= 2.0;
        self.reuse_diagonal = true;
    }

    fn step_invalid(&mut self) {
        self.step_rejected();
    }

    fn radius(&self) -> f64 {
        self.radius
    }
}
