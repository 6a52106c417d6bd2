//! Ceres' outer trust-region loop (`TrustRegionMinimizer::Minimize`), shared by the Ceres LM,
//! traditional dogleg and subspace dogleg strategies:
//!
//! 1. iteration 0: linearise; Jacobi column scaling `s_j = 1/(1 + ‖J_j‖)` computed once
//!    (‖J_j‖² = H_jj of the ρ′-weighted system);
//! 2. each iteration: stop on time / iteration limit / projected gradient (after a successful
//!    step) / radius below the minimum; ask the strategy for a step; an invalid step (failed
//!    solve, non-positive model decrease) goes to the strategy's invalid-step handler and counts
//!    against `max_consecutive_invalid_steps`;
//! 3. evaluate `x ⊞ δ` (failure = +∞ cost), ρ = (F − F⁺)/Δm with Δm = −(gᵀδ + ½δᵀHδ);
//! 4. parameter tolerance (after at least one successful step), then function tolerance
//!    `|F − F⁺| ≤ ftol·F` BEFORE accept/reject; when they stop the solve, a better candidate is
//!    kept, a worse one is not;
//! 5. accept when ρ > `min_relative_decrease` (re-linearise there), else reject.

use super::Engine;
use crate::solver::report::Termination;

/// What a strategy's step computation produced.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StepOutcome {
    /// `engine.step` holds the step.
    Computed,
    /// The linear solve failed.
    Failed,
}

/// A Ceres trust-region strategy.
pub(crate) trait CeresStrategy {
    /// Computes the (unscaled) step into `engine.step`.
    fn compute_step(&mut self, engine: &mut Engine<'_, '_, '_, '_>, scaling: &[f64])
        -> StepOutcome;
    /// The step was accepted with quality ρ.
    fn step_accepted(&mut self, rho: f64, step_norm: f64);
    /// The step was rejected.
    fn step_rejected(&mut self);
    /// The step was invalid (failed solve, bad model decrease).
    fn step_invalid(&mut self);
    /// Current radius (μ for LM, Δ for dogleg).
    fn radius(&self) -> f64;
}

/// Runs Ceres' trust-region loop with `strategy`.
pub(crate) fn run(
    engine: &mut Engine<'_, '_, '_, '_>,
    strategy: &mut dyn CeresStrategy,
) -> Termination {
    let options = engine.options;
    if engine.linearize().is_none() {
        return Termination::Diverged;
    }
    let n = engine.dimension();
    let mut scaling = vec![1.0; n];
    if options.jacobi_scaling {
        engine.lin.hessian.diagonal(&mut scaling);
        for s in scaling.iter_mut() {
            *s = 1.0 / (1.0 + s.max(0.0).sqrt());
        }
    }
    let mut check_gradient = true;
    let mut consecutive_invalid = 0usize;
    loop {
        if let Some(t) = engine.interrupted() {
            return t;
        }
        if engine.iterations() >= options.max_iterations {
            return Termination::MaxIterations;
        }
        if check_gradient && engine.projected_gradient_norm() <= options.gradient_tolerance {
            return Termination::GradientTolerance;
        }
        if strategy.radius() <= options.min_radius {
            return Termination::NoProgress;
        }
        engine.begin_iteration();
        let gradient_max_norm = engine.gradient_max_norm();
        let outcome = strategy.compute_step(engine, &scaling);
        let step_finite = engine.step.iter().all(|v| v.is_finite());
        let model_decrease = if outcome == StepOutcome::Computed && step_finite {
            -(engine.gradient_dot_step() + 0.5 * engine.step_quadratic_form())
        } else {
            f64::NAN
        };
        if model_decrease.is_nan() || model_decrease <= 0.0 || !model_decrease.is_finite() {
            consecutive_invalid += 1;
            engine.rejected_steps += 1;
            let radius_before = strategy.radius();
            strategy.step_invalid();
            engine.end_iteration(0.0, gradient_max_norm, 0.0, radius_before, f64::NAN, false);
            check_gradient = false;
            if consecutive_invalid >= options.max_consecutive_invalid_steps {
                return if outcome == StepOutcome::Failed {
                    Termination::LinearSolverFailure
                } else {
                    Termination::NoProgress
                };
            }
            continue;
        }
        consecutive_invalid = 0;
        let step_norm = engine.step_norm();
        let trial = engine.evaluate_trial();
        let new_cost = trial.map_or(f64::INFINITY, |e| e.cost);
        let rho = (engine.cost - new_cost) / model_decrease;
        let radius_before = strategy.radius();
        let better = trial.filter(|e| e.cost < engine.cost);

        let parameter_stop =
            engine.successful_steps > 0 && trial.is_some() && engine.parameter_tolerance_reached();
        let function_stop =
            (engine.cost - new_cost).abs() <= options.function_tolerance * engine.cost;
        if parameter_stop || function_stop {
            let old_cost = engine.cost;
            let accepted = better.is_some();
            if let Some(e) = better {
                engine.accept_trial(e);
            } else {
                engine.rejected_steps += 1;
            }
            engine.end_iteration(
                old_cost - engine.cost,
                gradient_max_norm,
                step_norm,
                radius_before,
                rho,
                accepted,
            );
            return if parameter_stop {
                Termination::ParameterTolerance
            } else {
                Termination::FunctionTolerance
            };
        }

        if rho > options.min_relative_decrease {
            let Some(e) = trial else {
                return Termination::Diverged;
            };
            let old_cost = engine.cost;
            engine.accept_trial(e);
            if engine.linearize().is_none() {
                engine.end_iteration(
                    old_cost - engine.cost,
                    gradient_max_norm,
                    step_norm,
                    radius_before,
                    rho,
                    true,
                );
                return Termination::Diverged;
            }
            strategy.step_accepted(rho, step_norm);
            check_gradient = true;
            engine.end_iteration(
                old_cost - engine.cost,
                gradient_max_norm,
                step_norm,
                radius_before,
                rho,
                true,
            );
        } else {
            engine.rejected_steps += 1;
            strategy.step_rejected();
            check_gradient = false;
            engine.end_iteration(0.0, gradient_max_norm, step_norm, radius_before, rho, false);
        }
    }
}
