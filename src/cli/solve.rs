//! `slamopt solve g2o FILE`: read a g2o pose graph, optimise it with the configured method and
//! schedule, print a per-iteration table (like Ceres' log) and a summary, or one JSON object
//! with `--json`; optionally write the optimised graph.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Subcommand};
use serde::Serialize;

use slamopt::problems::posegraph::{read_g2o, write_g2o, ResidualConvention};
use slamopt::problems::Backend;
use slamopt::solver::ceres::{self as ceres_backend, CeresOptions};
use slamopt::solver::{
    evaluate_cost, solve, IterationSummary, LinearSolverKind, Method, Schedule, SolveControl,
    SolveReport, SolverOptions,
};

/// Prints a line on stdout, ignoring write errors (a closed pipe, e.g. `| head`, is not a
/// failure of the solve).
macro_rules! say {
    ($($arg:tt)*) => {{
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// The kinds of problem file `solve` reads.
#[derive(Debug, Subcommand)]
pub enum SolveCommand {
    /// A g2o pose graph (VERTEX_SE3:QUAT / EDGE_SE3:QUAT or VERTEX_SE2 / EDGE_SE2).
    G2o(G2oArgs),
    /// A BAL bundle-adjustment problem (`problem-*.txt`).
    Bal(super::solve_bal::BalArgs),
}

/// Arguments of `slamopt solve g2o`.
#[derive(Debug, Args)]
pub struct G2oArgs {
    /// The g2o file.
    pub file: PathBuf,
    /// gauss-newton|gn, levenberg-marquardt|lm, dogleg|dl, subspace-dogleg|sdl.
    #[arg(long, default_value = "lm")]
    pub method: Method,
    /// g2o or ceres (default g2o; ceres for subspace-dogleg, which only exists there, and for
    /// `--backend ceres`).
    #[arg(long)]
    pub schedule: Option<Schedule>,
    /// native (slamopt's engine) or ceres (real Ceres Solver: LM, dogleg or subspace dogleg
    /// with Ceres' own rules; needs a build with `--features ceres`).
    #[arg(long, default_value = "native")]
    pub backend: Backend,
    /// Residual convention: log (Lie log, GTSAM's BetweenFactor) or g2o (EdgeSE3 / EdgeSE2).
    #[arg(long, default_value = "log")]
    pub residual: ResidualConvention,
    /// dense-cholesky or sparse-cholesky.
    #[arg(long, default_value = "sparse-cholesky")]
    pub linear: LinearSolverKind,
    /// Worker threads for the residual/Jacobian evaluation (1: no pool; results are
    /// bit-identical for every count).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Iteration limit (GTSAM's default of 100 unless given).
    #[arg(long, default_value_t = 100)]
    pub max_iters: usize,
    /// Relative function tolerance `|ΔF| ≤ ftol·F` (default: the schedule's; g2o's is 0).
    #[arg(long)]
    pub function_tolerance: Option<f64>,
    /// Wall-clock budget in seconds.
    #[arg(long)]
    pub max_time: Option<f64>,
    /// Gauss-Newton: always take the step, as g2o's GN does. By default GN stops as GTSAM's
    /// does when a step raises the cost (`diverged`, step not applied; a rise within the
    /// function tolerance or round-off counts as converged / no progress).
    #[arg(long)]
    pub always_step: bool,
    /// Write the optimised graph to this g2o file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout and nothing else.
    #[arg(long)]
    pub json: bool,
}

/// The `--json` object.
#[derive(Debug, Serialize)]
struct SolveJson {
    file: String,
    #[serde(flatten)]
    report: ReportJson,
    initial_chi2: f64,
    final_chi2: f64,
    /// design.md's `"chi2"` (= `final_chi2`, Σ eᵀΩe).
    chi2: f64,
    residual: String,
    vertices: usize,
    edges: usize,
    non_pd_information: usize,
}

/// The fields of a `--json` summary that every `solve` kind shares, taken from its report.
#[derive(Debug, Serialize)]
pub(super) struct ReportJson {
    pub(super) initial_cost: f64,
    pub(super) final_cost: f64,
    pub(super) iterations: usize,
    pub(super) successful_steps: usize,
    pub(super) rejected_steps: usize,
    pub(super) termination: String,
    pub(super) time_s: f64,
    pub(super) time_linear_solve_s: f64,
    pub(super) time_jacobian_s: f64,
    pub(super) time_residual_s: f64,
    pub(super) method: String,
    pub(super) schedule: String,
    pub(super) linear_solver: String,
    /// Worker threads of the solve.
    pub(super) threads: usize,
    /// `native` or `ceres`.
    pub(super) backend: String,
}

impl ReportJson {
    /// The shared fields of `report`, solved by `backend` with `threads` worker threads.
    pub(super) fn new(report: &SolveReport, threads: usize, backend: Backend) -> Self {
        Self {
            initial_cost: report.initial_cost,
            final_cost: report.final_cost,
            iterations: report.iterations,
            successful_steps: report.successful_steps,
            rejected_steps: report.rejected_steps,
            termination: report.termination.to_string(),
            time_s: report.time.total.as_secs_f64(),
            time_linear_solve_s: report.time.linear_solve.as_secs_f64(),
            time_jacobian_s: report.time.jacobian_evaluation.as_secs_f64(),
            time_residual_s: report.time.residual_evaluation.as_secs_f64(),
            method: report.method.to_string(),
            schedule: report.schedule.to_string(),
            linear_solver: report.linear_solver.to_string(),
            threads,
            backend: backend.name().to_string(),
        }
    }
}

/// The schedule and Ceres options of a `solve` run on `backend`: backend `ceres` follows Ceres'
/// own rules (schedule `ceres`; `--schedule g2o` is refused), needs a build with the feature,
/// and gets the method and linear solver checked as Ceres would; backend `native` keeps
/// `schedule`.
pub(super) fn backend_setup(
    backend: Backend,
    method: Method,
    schedule: Schedule,
    linear: LinearSolverKind,
    threads: usize,
) -> Result<(Schedule, Option<CeresOptions>), super::BadInput> {
    match backend {
        Backend::Native => Ok((schedule, None)),
        Backend::Ceres => {
            if !ceres_backend::AVAILABLE {
                return Err(super::BadInput(
                    "--backend ceres: this build of slamopt has no Ceres (rebuild with \
                     `cargo build --release --features ceres`)"
                        .into(),
                ));
            }
            if schedule == Schedule::G2o {
                return Err(super::BadInput(
                    "--backend ceres runs Ceres' own rules: --schedule g2o does not apply".into(),
                ));
            }
            let options = CeresOptions::default();
            options
                .plan(method, linear, threads)
                .map_err(|e| super::BadInput(format!("--backend ceres: {e}")))?;
            Ok((Schedule::Ceres, Some(options)))
        }
    }
}

/// Runs a `solve` subcommand.
pub fn run(cmd: SolveCommand) -> anyhow::Result<()> {
    match cmd {
        SolveCommand::G2o(args) => run_g2o(&args),
        SolveCommand::Bal(args) => super::solve_bal::run_bal(&args),
    }
}

fn run_g2o(args: &G2oArgs) -> anyhow::Result<()> {
    let mut graph = read_g2o(&args.file)?;
    let schedule = args.schedule.unwrap_or(
        if args.method == Method::SubspaceDogleg || args.backend == Backend::Ceres {
            Schedule::Ceres
        } else {
            Schedule::G2o
        },
    );
    if args.method == Method::SubspaceDogleg && schedule != Schedule::Ceres {
        return Err(super::BadInput(format!(
            "--method subspace-dogleg exists only with --schedule ceres (got {schedule})"
        ))
        .into());
    }
    if matches!(
        args.linear,
        LinearSolverKind::DenseSchur | LinearSolverKind::SparseSchur
    ) {
        return Err(super::BadInput(format!(
            "--linear {}: a pose graph has no landmarks to eliminate; use dense-cholesky or \
             sparse-cholesky",
            args.linear
        ))
        .into());
    }
    let (function_tolerance, max_time) =
        super::checks::solve_limits(args.threads, args.function_tolerance, args.max_time)?;
    let (schedule, ceres) = backend_setup(
        args.backend,
        args.method,
        schedule,
        args.linear,
        args.threads,
    )?;
    let mut options = SolverOptions::new(args.method, schedule)
        .with_linear_solver(args.linear)
        .with_max_iterations(args.max_iters)
        .with_threads(args.threads);
    options.ceres = ceres;
    if let Some(ftol) = function_tolerance {
        options.function_tolerance = ftol;
    }
    if max_time.is_some() {
        options.max_time = max_time;
    }
    // The pose-graph reference is GTSAM: its Gauss-Newton stops when the error rises.
    options.stop_on_cost_increase = !args.always_step;
    let mut built = graph.build_problem(args.residual)?;
    if !args.json {
        say!(
            "{}: {} {} vertices ({} initialised from edges), {} edges, residual {}, \
             {} information matrices not positive definite (projected to PSD)",
            args.file.display(),
            graph.vertices.len(),
            graph.dimension.name(),
            graph.initialised_vertices,
            graph.edges.len(),
            args.residual,
            built.non_pd_information,
        );
    }
    let mut table = IterationTable::new(args.json);
    if !args.json {
        table.print_header(evaluate_cost(&built.problem)?.cost);
    }
    let mut print_row = |s: &IterationSummary| table.print_row(s);
    let mut control = SolveControl::with_observer(&mut print_row);
    let report = solve(&mut built.problem, &options, &mut control)?;
    graph.update_from_problem(&built);
    if let Some(out) = &args.out {
        write_g2o(&graph, out)?;
    }
    let summary = SolveJson {
        file: args.file.display().to_string(),
        report: ReportJson::new(&report, args.threads, args.backend),
        initial_chi2: report.initial_chi2,
        final_chi2: report.final_chi2,
        chi2: report.final_chi2,
        residual: args.residual.to_string(),
        vertices: graph.vertices.len(),
        edges: graph.edges.len(),
        non_pd_information: built.non_pd_information,
    };
    if args.json {
        let mut stdout = std::io::stdout().lock();
        serde_json::to_writer(&mut stdout, &summary)?;
        writeln!(stdout)?;
    } else {
        print_summary(&report, &summary);
    }
    Ok(())
}

fn print_summary(report: &SolveReport, summary: &SolveJson) {
    say!();
    say!(
        "method {} (schedule {}, linear solver {}), residual {}",
        summary.report.method,
        summary.report.schedule,
        summary.report.linear_solver,
        summary.residual
    );
    say!(
        "cost (½Σ eᵀΩe) {:.9e} → {:.9e}; chi2 (Σ eᵀΩe) {:.9e} → {:.9e}",
        report.initial_cost,
        report.final_cost,
        report.initial_chi2,
        report.final_chi2
    );
    say!(
        "iterations {} ({} successful, {} rejected), termination {}",
        report.iterations,
        report.successful_steps,
        report.rejected_steps,
        report.termination
    );
    say!(
        "time {:.4} s (residuals {:.4} s, jacobians {:.4} s, linear solver {:.4} s)",
        report.time.total.as_secs_f64(),
        report.time.residual_evaluation.as_secs_f64(),
        report.time.jacobian_evaluation.as_secs_f64(),
        report.time.linear_solve.as_secs_f64()
    );
    say!(
        "non-positive-definite information matrices projected: {}",
        summary.non_pd_information
    );
}

/// The Ceres-style per-iteration table both `solve` kinds print on stdout (nothing with
/// `--json`): header and iteration 0 first, then one row per [`IterationSummary`].
pub(super) struct IterationTable {
    quiet: bool,
    total: Duration,
}

impl IterationTable {
    /// A table that prints nothing when `quiet`.
    pub(super) fn new(quiet: bool) -> Self {
        Self {
            quiet,
            total: Duration::ZERO,
        }
    }

    /// Prints the header and the row of iteration 0.
    pub(super) fn print_header(&self, initial_cost: f64) {
        if self.quiet {
            return;
        }
        say!(
            "{:>4} {:>14} {:>11} {:>10} {:>10} {:>10} {:>12} {:>4} {:>10} {:>10}",
            "iter",
            "cost",
            "cost_change",
            "|gradient|",
            "|step|",
            "tr_ratio",
            "tr_radius/λ",
            "acc",
            "iter_time",
            "total_time"
        );
        say!(
            "{:>4} {:>14.6e} {:>11.2e} {:>10} {:>10.2e} {:>10} {:>12} {:>4} {:>10} {:>10}",
            0,
            initial_cost,
            0.0,
            "-",
            0.0,
            "-",
            "-",
            "-",
            "-",
            "-"
        );
    }

    /// Prints one iteration's row.
    pub(super) fn print_row(&mut self, s: &IterationSummary) {
        self.total += s.iteration_time;
        if self.quiet {
            return;
        }
        say!(
            "{:>4} {:>14.6e} {:>11.2e} {:>10.2e} {:>10.2e} {:>10.2e} {:>12.2e} {:>4} {:>10.2e} {:>10.2e}",
            s.iteration,
            s.cost,
            s.cost_change,
            s.gradient_max_norm,
            s.step_norm,
            s.rho,
            s.lambda_or_radius,
            if s.step_accepted { "yes" } else { "no" },
            s.iteration_time.as_secs_f64(),
            self.total.as_secs_f64(),
        );
    }
}
