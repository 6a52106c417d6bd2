//! Gauss-Newton as g2o runs it: linearise, solve `H·Δ = −g`, always take the step. A failed
//! solve (not positive definite) ends the solve with `LinearSolverFailure` WITHOUT applying
//! anything (g2o would apply whatever is in its buffer); a non-finite or exploding trial ends it
//! with `Diverged`, also without applying it.

use super::Engine;
use crate::solver::options::Schedule;
use crate::solver::report::Termination;

/// Runs Gauss-Newton until a stop rule fires.
pub(crate) fn run(engine: &mut Engine<'_, '_, '_, '_>) -> Termination {
    let options = engine.options;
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
        let gradient_test = match options.schedule {
            Schedule::Ceres => engine.projected_gradient_norm(),
            Schedule::G2o => gradient_max_norm,
        };
        if gradient_test <= options.gradient_tolerance {
            return Termination::GradientTolerance;
        }
        engine.set_rhs_to_negative_gradient();
        if engine.solve_step(false).is_err() {
            engine.rejected_steps += 1;
            engine.end_iteration(0.0, gradient_max_norm, 0.0, 0.0, f64::NAN, false);
            return Termination::LinearSolverFailure;
        }
        let step_norm = engine.step_norm();
        let Some(trial) = engine.evaluate_trial() else {
            engine.rejected_steps += 1;
            engine.end_iteration(0.0, gradient_max_norm, step_norm, 0.0, f64::NAN, false);
            return Termination::Diverged;
        };
        let old_cost = engine.cost;
        let parameters_converged = engine.parameter_tolerance_reached();
        engine.accept_trial(trial);
        let change = old_cost - engine.cost;
        engine.end_iteration(change, gradient_max_norm, step_norm, 0.0, f64::NAN, true);
        if change.abs() <= options.function_tolerance * old_cost {
            return Termination::FunctionTolerance;
        }
        if parameters_converged {
            return Termination::ParameterTolerance;
        }
    }
}
