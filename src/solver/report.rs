//! What a solve reports: per-iteration summaries, the termination reason, costs and the time
//! split; plus the observer/cancellation control handed to a solve.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde::{Serialize, Serializer};

use super::options::{LinearSolverKind, Method, Schedule};

fn seconds<S: Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(d.as_secs_f64())
}

/// Why a solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Termination {
    /// The relative cost change fell below the function tolerance.
    FunctionTolerance,
    /// The projected gradient fell below the gradient tolerance.
    GradientTolerance,
    /// The relative step fell below the parameter tolerance.
    ParameterTolerance,
    /// The iteration limit was reached.
    MaxIterations,
    /// The time budget ran out.
    MaxTime,
    /// No acceptable step could be found (trials exhausted, radius collapsed, repeated invalid
    /// steps).
    NoProgress,
    /// The linear system could not be solved (e.g. not positive definite for Gauss-Newton).
    LinearSolverFailure,
    /// The cost became non-finite or blew up.
    Diverged,
    /// The cancellation token was triggered.
    Cancelled,
}

impl Termination {
    /// The kebab-case name.
    pub fn name(&self) -> &'static str {
        match self {
            Termination::FunctionTolerance => "function-tolerance",
            Termination::GradientTolerance => "gradient-tolerance",
            Termination::ParameterTolerance => "parameter-tolerance",
            Termination::MaxIterations => "max-iterations",
            Termination::MaxTime => "max-time",
            Termination::NoProgress => "no-progress",
            Termination::LinearSolverFailure => "linear-solver-failure",
            Termination::Diverged => "diverged",
            Termination::Cancelled => "cancelled",
        }
    }

    /// Whether the solve stopped because a convergence test was met.
    pub fn is_converged(&self) -> bool {
        matches!(
            self,
            Termination::FunctionTolerance
                | Termination::GradientTolerance
                | Termination::ParameterTolerance
        )
    }
}

impl fmt::Display for Termination {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One iteration, as passed to the observer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct IterationSummary {
    /// 1-based iteration number.
    pub iteration: usize,
    /// Cost ½Σρ after the iteration (of the accepted state).
    pub cost: f64,
    /// Cost before minus cost after this iteration's step (0 when rejected).
    pub cost_change: f64,
    /// Max-norm of the gradient at the state the step was computed from.
    pub gradient_max_norm: f64,
    /// Euclidean norm of the tangent step tried.
    pub step_norm: f64,
    /// LM: λ (g2o) or μ radius (Ceres); dogleg: Δ; Gauss-Newton: 0.
    pub lambda_or_radius: f64,
    /// Step quality ρ (actual over predicted decrease); NaN for Gauss-Newton.
    pub rho: f64,
    /// Whether the step was accepted.
    pub step_accepted: bool,
    /// Time spent in linear solves during this iteration.
    #[serde(serialize_with = "seconds")]
    pub linear_solve_time: Duration,
    /// Wall time of the iteration.
    #[serde(serialize_with = "seconds")]
    pub iteration_time: Duration,
}

/// Where the time of a solve went.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TimeSplit {
    /// Whole solve, setup included.
    #[serde(serialize_with = "seconds")]
    pub total: Duration,
    /// Structure analysis (block pattern, symbolic factorisation).
    #[serde(serialize_with = "seconds")]
    pub setup: Duration,
    /// Cost-only evaluations (trial points).
    #[serde(serialize_with = "seconds")]
    pub residual_evaluation: Duration,
    /// Linearisations: residuals, Jacobians and assembly of H and g.
    #[serde(serialize_with = "seconds")]
    pub jacobian_evaluation: Duration,
    /// Numeric factorisations and solves.
    #[serde(serialize_with = "seconds")]
    pub linear_solve: Duration,
}

/// The result of a solve.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SolveReport {
    /// Method used.
    pub method: Method,
    /// Schedule used.
    pub schedule: Schedule,
    /// Linear solver used.
    pub linear_solver: LinearSolverKind,
    /// Iterations run.
    pub iterations: usize,
    /// Accepted steps.
    pub successful_steps: usize,
    /// Rejected steps (including invalid ones).
    pub rejected_steps: usize,
    /// Numeric factorisations performed.
    pub linear_solves: usize,
    /// Symbolic factorisations performed (1 for the sparse solver).
    pub symbolic_factorizations: usize,
    /// Cost-only evaluations.
    pub residual_evaluations: usize,
    /// Linearisations.
    pub jacobian_evaluations: usize,
    /// Number of active residual blocks.
    pub residual_blocks: usize,
    /// Number of free parameter blocks.
    pub free_parameter_blocks: usize,
    /// Dimension of the linear system (free tangent size).
    pub tangent_dimension: usize,
    /// ½Σρ(eᵀΩe) at the start.
    pub initial_cost: f64,
    /// ½Σρ(eᵀΩe) at the returned state.
    pub final_cost: f64,
    /// Σ eᵀΩe at the start.
    pub initial_chi2: f64,
    /// Σ eᵀΩe at the returned state.
    pub final_chi2: f64,
    /// Why the solve stopped.
    pub termination: Termination,
    /// Time split.
    pub time: TimeSplit,
    /// One entry per iteration.
    pub iteration_summaries: Vec<IterationSummary>,
}

/// Cost of a problem at its current values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CostSummary {
    /// ½Σρ(eᵀΩe) over active residual blocks.
    pub cost: f64,
    /// Σ eᵀΩe over active residual blocks.
    pub chi2: f64,
    /// Number of active residual blocks.
    pub residual_blocks: usize,
}

/// A shareable cancellation flag; clone it into another thread or an observer and call
/// [`CancelToken::cancel`]. The solve stops within one iteration (or one LM trial).
#[derive(Clone, Debug, Default)]
pub struct CancelToken(Arc<AtomicBool>);

impl CancelToken {
    /// A token not yet cancelled.
    pub fn new() -> Self {
        Self::default()
    }

    /// Requests cancellation.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    /// Whether cancellation was requested.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Per-solve control: an optional observer called after every iteration and an optional
/// cancellation token.
#[derive(Default)]
pub struct SolveControl<'a> {
    /// Called with every iteration's summary.
    pub observer: Option<&'a mut dyn FnMut(&IterationSummary)>,
    /// Checked every iteration and between trials.
    pub cancel: Option<CancelToken>,
}

impl fmt::Debug for SolveControl<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SolveControl")
            .field("observer", &self.observer.is_some())
            .field("cancel", &self.cancel)
            .finish()
    }
}

impl<'a> SolveControl<'a> {
    /// No observer, no cancellation.
    pub fn none() -> Self {
        Self::default()
    }

    /// With an observer.
    pub fn with_observer(observer: &'a mut dyn FnMut(&IterationSummary)) -> Self {
        Self {
            observer: Some(observer),
            cancel: None,
        }
    }

    /// Adds a cancellation token.
    pub fn cancel_with(mut self, token: CancelToken) -> Self {
        self.cancel = Some(token);
        self
    }

    /// Whether the token (if any) was cancelled.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.as_ref().is_some_and(CancelToken::is_cancelled)
    }

    /// Calls the observer (if any).
    pub fn notify(&mut self, summary: &IterationSummary) {
        if let Some(observer) = self.observer.as_mut() {
            observer(summary);
        }
    }
}
