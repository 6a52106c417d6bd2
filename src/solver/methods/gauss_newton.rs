//! Gauss-Newton as g2o runs it: linearise, solve `H·Δ = −g`, always take the step. A failed
//! solve (not positive definite) ends the solve with `LinearSolverFailure` WITHOUT applying
//! anything (g2o would apply whatever is in its buffer); a non-finite or exploding trial ends it
//! with `Diverged`, also without applying it. With `stop_on_cost_increase` (GTSAM's
//! rule, off by default) a step that raises the cost also ends the solve unapplied: `Diverged`
//! when the rise is real, `FunctionTolerance` / `NoProgress` when it is within the function
//! tolerance / round-off of the cost (a GN step at a minimum moves the cost by round-off either
//! way; GTSAM too counts a relative change within its tolerance, rise or fall, as converged).

use super::Engine;
use crate::solver::options::Schedule;
use crate::solver::report::Termination;

/// Relative cost rise that is round-off of the cost sum rather than divergence: a Gauss-Newton
/// step at a minimum changes a sum of thousands of terms by ~1e-13 of itself, either way.
const ROUNDOFF_RELATIVE_RISE: f64 = 1e-10;

/// How GTSAM's rule ends a solve whose step raised the cost from `old_cost` by `rise` > 0:
/// within the function tolerance it is convergence, within round-off no progress is possible,
/// beyond both the iteration diverged.
fn cost_rise_termination(rise: f64, old_cost: f64, function_tolerance: f64) -> Termination {
    if rise <= function_tolerance * old_cost {
        Termination::FunctionTolerance
    } else if rise <= ROUNDOFF_RELATIVE_RISE * old_cost {
        Termination::NoProgress
    } else {
        Termination::Diverged
    }
}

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
        if options.stop_on_cost_increase && trial.cost > old_cost {
            engine.rejected_steps += 1;
            let rise = trial.cost - old_cost;
            engine.end_iteration(-rise, gradient_max_norm, step_norm, 0.0, f64::NAN, false);
            return cost_rise_termination(rise, old_cost, options.function_tolerance);
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cost_rise_is_divergence_only_beyond_tolerance_and_roundoff() {
        // g2o's schedule has no function tolerance: only round-off separates the two.
        assert_eq!(
            cost_rise_termination(1e-12, 675.7, 0.0),
            Termination::NoProgress
        );
        assert_eq!(
            cost_rise_termination(1.47e6, 2.4e6, 0.0),
            Termination::Diverged
        );
        // Within Ceres' 1e-6 it counts as converged, as GTSAM counts a tiny rise.
        assert_eq!(
            cost_rise_termination(1e-4, 675.7, 1e-6),
            Termination::FunctionTolerance
        );
        assert_eq!(
            cost_rise_termination(1e-2, 675.7, 1e-6),
            Termination::Diverged
        );
    }
}
