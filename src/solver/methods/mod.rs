//! The methods, one module each, all driving the shared [`Linearizer`] and a [`LinearSolver`]
//! through the [`Engine`] (state vectors, timers, counters, observer and cancellation).
//!
//! - [`gauss_newton`]: g2o's GN (always takes the step; a failed solve ends the solve).
//! - [`levenberg_marquardt`]: g2o's λI schedule and Ceres' trust-region schedule.
//! - [`dogleg`]: g2o's Powell dogleg and Ceres' traditional dogleg.
//! - [`subspace_dogleg`]: Ceres' two-dimensional subspace dogleg.
//! - [`trust_region`]: Ceres' outer trust-region loop shared by the Ceres strategies.

pub mod dogleg;
pub mod gauss_newton;
pub mod levenberg_marquardt;
pub mod subspace_dogleg;
pub mod trust_region;

use std::time::{Duration, Instant};

use super::linear::{LinearSolver, LinearSolverError};
use super::linearization::{Evaluation, Linearizer};
use super::options::SolverOptions;
use super::problem::Problem;
use super::report::{IterationSummary, SolveControl, SolveReport, Termination, TimeSplit};

/// A trial cost above this multiple of the initial cost counts as divergence.
pub(crate) const BLOW_UP_FACTOR: f64 = 1e12;

/// Everything a method needs: the problem (read-only during the solve), the shared
/// linearisation, the linear solver, the state and the bookkeeping.
pub(crate) struct Engine<'p, 'o, 'c, 'a> {
    pub problem: &'p Problem,
    pub options: &'o SolverOptions,
    pub control: &'c mut SolveControl<'a>,
    pub lin: Linearizer,
    pub solver: Box<dyn LinearSolver>,
    /// Current state (ambient, all blocks).
    pub x: Vec<f64>,
    /// Trial state.
    pub x_trial: Vec<f64>,
    /// Tangent step.
    pub step: Vec<f64>,
    /// Right-hand side (−g usually).
    pub rhs: Vec<f64>,
    /// Tangent-sized workspace.
    pub work: Vec<f64>,
    /// Damping diagonal.
    pub damping: Vec<f64>,
    /// Cost ½Σρ of `x`.
    pub cost: f64,
    /// Σs of `x`.
    pub chi2: f64,
    pub initial: Evaluation,
    pub start: Instant,
    pub setup_time: Duration,
    pub residual_time: Duration,
    pub jacobian_time: Duration,
    pub linear_time: Duration,
    pub linear_solves: usize,
    pub successful_steps: usize,
    pub rejected_steps: usize,
    pub summaries: Vec<IterationSummary>,
    /// Start of the current iteration.
    pub iteration_start: Instant,
    /// Linear-solve time at the start of the current iteration.
    pub iteration_linear_start: Duration,
}

impl<'p, 'o, 'c, 'a> Engine<'p, 'o, 'c, 'a> {
    pub fn new(
        problem: &'p Problem,
        options: &'o SolverOptions,
        control: &'c mut SolveControl<'a>,
        lin: Linearizer,
        solver: Box<dyn LinearSolver>,
        initial: Evaluation,
        start: Instant,
    ) -> Self {
        let n = lin.tangent_dimension();
        let mut x = vec![0.0; lin.ambient_dimension()];
        lin.gather(problem, &mut x);
        let setup_time = start.elapsed();
        Self {
            problem,
            options,
            control,
            x_trial: x.clone(),
            x,
            step: vec![0.0; n],
            rhs: vec![0.0; n],
            work: vec![0.0; n],
            damping: vec![0.0; n],
            cost: initial.cost,
            chi2: initial.chi2,
            initial,
            start,
            setup_time,
            residual_time: Duration::ZERO,
            jacobian_time: Duration::ZERO,
            linear_time: Duration::ZERO,
            linear_solves: 0,
            successful_steps: 0,
            rejected_steps: 0,
            summaries: Vec::new(),
            iteration_start: Instant::now(),
            iteration_linear_start: Duration::ZERO,
            lin,
            solver,
        }
    }

    /// Dimension of the tangent space.
    pub fn dimension(&self) -> usize {
        self.step.len()
    }

    /// Linearises at `x` (cost, H, g). `None` when the evaluation fails.
    pub fn linearize(&mut self) -> Option<Evaluation> {
        let t = Instant::now();
        let e = self.lin.linearize(self.problem, &self.x);
        self.jacobian_time += t.elapsed();
        if let Some(e) = e {
            self.cost = e.cost;
            self.chi2 = e.chi2;
        }
        e
    }

    /// `x_trial = x ⊞ step` and its cost (`None` when it cannot be evaluated or diverges).
    pub fn evaluate_trial(&mut self) -> Option<Evaluation> {
        if self.step.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let t = Instant::now();
        self.lin
            .plus(self.problem, &self.x, &self.step, &mut self.x_trial);
        let e = self.lin.evaluate_cost(self.problem, &self.x_trial);
        self.residual_time += t.elapsed();
        e.filter(|e| e.cost <= BLOW_UP_FACTOR * self.initial.cost.max(1.0))
    }

    /// Makes the trial state current.
    pub fn accept_trial(&mut self, e: Evaluation) {
        std::mem::swap(&mut self.x, &mut self.x_trial);
        self.cost = e.cost;
        self.chi2 = e.chi2;
        self.successful_steps += 1;
    }

    /// Sets `rhs = −g`.
    pub fn set_rhs_to_negative_gradient(&mut self) {
        for (r, g) in self.rhs.iter_mut().zip(&self.lin.gradient) {
            *r = -g;
        }
    }

    /// Solves `(H + diag(damping)) step = rhs` (no damping when `damped` is false).
    pub fn solve_step(&mut self, damped: bool) -> Result<(), LinearSolverError> {
        let t = Instant::now();
        self.linear_solves += 1;
        let damping = if damped {
            Some(self.damping.as_slice())
        } else {
            None
        };
        let r =
            self.solver
                .factorize_and_solve(&self.lin.hessian, damping, &self.rhs, &mut self.step);
        self.linear_time += t.elapsed();
        r
    }

    /// Solves with an explicit right-hand side and output (the factorisation is redone).
    pub fn solve_into(
        &mut self,
        damped: bool,
        rhs: &[f64],
        out: &mut [f64],
    ) -> Result<(), LinearSolverError> {
        let t = Instant::now();
        self.linear_solves += 1;
        let damping = if damped {
            Some(self.damping.as_slice())
        } else {
            None
        };
        let r = self
            .solver
            .factorize_and_solve(&self.lin.hessian, damping, rhs, out);
        self.linear_time += t.elapsed();
        r
    }

    /// Max-norm of the gradient.
    pub fn gradient_max_norm(&self) -> f64 {
        self.lin.gradient.iter().fold(0.0f64, |m, g| m.max(g.abs()))
    }

    /// Ceres' projected gradient norm at `x`.
    pub fn projected_gradient_norm(&mut self) -> f64 {
        self.lin.projected_gradient_norm(self.problem, &self.x)
    }

    /// Euclidean norm of the step.
    pub fn step_norm(&self) -> f64 {
        self.step.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// `stepᵀ H step`.
    pub fn step_quadratic_form(&mut self) -> f64 {
        self.lin.hessian.quadratic_form(&self.step, &mut self.work)
    }

    /// `gᵀ step`.
    pub fn gradient_dot_step(&self) -> f64 {
        self.lin
            .gradient
            .iter()
            .zip(&self.step)
            .map(|(g, s)| g * s)
            .sum()
    }

    /// Whether `‖x_trial − x‖ ≤ ptol·(‖x‖ + ptol)` (ambient norms over the free blocks).
    pub fn parameter_tolerance_reached(&self) -> bool {
        let ptol = self.options.parameter_tolerance;
        let step = self.lin.free_difference_norm(&self.x_trial, Some(&self.x));
        step <= ptol * (self.lin.free_ambient_norm(&self.x) + ptol)
    }

    /// Cancellation or time budget, checked at the start of every iteration and between trials.
    pub fn interrupted(&self) -> Option<Termination> {
        if self.control.is_cancelled() {
            return Some(Termination::Cancelled);
        }
        if let Some(limit) = self.options.max_time {
            if self.start.elapsed() >= limit {
                return Some(Termination::MaxTime);
            }
        }
        None
    }

    /// Marks the start of an iteration.
    pub fn begin_iteration(&mut self) {
        self.iteration_start = Instant::now();
        self.iteration_linear_start = self.linear_time;
    }

    /// Records and publishes the summary of the iteration begun last.
    #[allow(clippy::too_many_arguments)]
    pub fn end_iteration(
        &mut self,
        cost_change: f64,
        gradient_max_norm: f64,
        step_norm: f64,
        lambda_or_radius: f64,
        rho: f64,
        step_accepted: bool,
    ) {
        let summary = IterationSummary {
            iteration: self.summaries.len() + 1,
            cost: self.cost,
            cost_change,
            gradient_max_norm,
            step_norm,
            lambda_or_radius,
            rho,
            step_accepted,
            linear_solve_time: self.linear_time - self.iteration_linear_start,
            iteration_time: self.iteration_start.elapsed(),
        };
        self.summaries.push(summary);
        self.control.notify(&summary);
    }

    /// Number of iterations recorded.
    pub fn iterations(&self) -> usize {
        self.summaries.len()
    }

    /// Builds the report.
    pub fn into_report(self, termination: Termination) -> (SolveReport, Vec<f64>, Linearizer) {
        let report = SolveReport {
            method: self.options.method,
            schedule: self.options.schedule,
            linear_solver: self.options.linear_solver,
            iterations: self.summaries.len(),
            successful_steps: self.successful_steps,
            rejected_steps: self.rejected_steps,
            linear_solves: self.linear_solves,
            symbolic_factorizations: self.solver.symbolic_factorizations(),
            residual_evaluations: self.lin.residual_evaluations,
            jacobian_evaluations: self.lin.jacobian_evaluations,
            residual_blocks: self.lin.residual_count(),
            free_parameter_blocks: self.lin.free_block_count(),
            tangent_dimension: self.lin.tangent_dimension(),
            initial_cost: self.initial.cost,
            final_cost: self.cost,
            initial_chi2: self.initial.chi2,
            final_chi2: self.chi2,
            termination,
            time: TimeSplit {
                total: self.start.elapsed(),
                setup: self.setup_time,
                residual_evaluation: self.residual_time,
                jacobian_evaluation: self.jacobian_time,
                linear_solve: self.linear_time,
            },
            iteration_summaries: self.summaries,
        };
        (report, self.x, self.lin)
    }
}
