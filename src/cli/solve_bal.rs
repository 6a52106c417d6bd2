//! `slamopt solve bal FILE`: read a BAL `problem-*.txt`, run bundle adjustment with the
//! configured method, schedule and linear solver (default: LM, Ceres schedule, sparse-schur),
//! print a Ceres-like per-iteration table and a summary (time in residuals, Jacobians, linear
//! solver; observations behind their camera before and after), or one JSON object with
//! `--json`; optionally write the optimised problem as BAL.

use std::io::Write as _;
use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use super::solve::{backend_setup, IterationTable, ReportJson};
use slamopt::problems::bal::BalProblem;
use slamopt::problems::Backend;
use slamopt::solver::{
    solve, IterationSummary, LinearSolverKind, Method, Schedule, SolveControl, SolverOptions,
};

/// Prints a line on stdout, ignoring write errors (a closed pipe is not a failure).
macro_rules! say {
    ($($arg:tt)*) => {{
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// Arguments of `slamopt solve bal`.
#[derive(Debug, Args)]
pub struct BalArgs {
    /// The BAL file (`problem-<cameras>-<points>-pre.txt`).
    pub file: PathBuf,
    /// gauss-newton|gn, levenberg-marquardt|lm, dogleg|dl, subspace-dogleg|sdl.
    #[arg(long, default_value = "lm")]
    pub method: Method,
    /// ceres (default) or g2o.
    #[arg(long, default_value = "ceres")]
    pub schedule: Schedule,
    /// native (slamopt's engine) or ceres (real Ceres Solver with its own rules; needs a build
    /// with `--features ceres`).
    #[arg(long, default_value = "native")]
    pub backend: Backend,
    /// dense-schur, sparse-schur, sparse-cholesky or dense-cholesky.
    #[arg(long, default_value = "sparse-schur")]
    pub linear: LinearSolverKind,
    /// Worker threads for evaluation and the Schur accumulation (1: no pool; results are
    /// bit-identical for every count).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Iteration limit (Ceres' default of 50).
    #[arg(long, default_value_t = 50)]
    pub max_iters: usize,
    /// g2o dogleg with a Schur solver: compute the Cauchy step and the predicted gain with the
    /// camera-camera blocks only, as g2o does (faithful to g2o, not a true dogleg).
    #[arg(long)]
    pub g2o_pose_only_dogleg: bool,
    /// Relative function tolerance (default: the schedule's; Ceres' is 1e-6).
    #[arg(long)]
    pub function_tolerance: Option<f64>,
    /// Wall-clock budget in seconds.
    #[arg(long)]
    pub max_time: Option<f64>,
    /// Write the optimised problem to this BAL file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON object on stdout and nothing else.
    #[arg(long)]
    pub json: bool,
}

/// The `--json` object.
#[derive(Debug, Serialize)]
struct BalSolveJson {
    file: String,
    cameras: usize,
    points: usize,
    observations: usize,
    #[serde(flatten)]
    report: ReportJson,
    behind_camera_initial: usize,
    behind_camera_final: usize,
}

/// Runs `slamopt solve bal`.
pub fn run_bal(args: &BalArgs) -> anyhow::Result<()> {
    let (function_tolerance, max_time) =
        super::checks::solve_limits(args.threads, args.function_tolerance, args.max_time)?;
    if args.method == Method::SubspaceDogleg && args.schedule != Schedule::Ceres {
        return Err(super::BadInput(format!(
            "--method subspace-dogleg exists only with --schedule ceres (got {})",
            args.schedule
        ))
        .into());
    }
    let (schedule, ceres) = backend_setup(
        args.backend,
        args.method,
        args.schedule,
        args.linear,
        args.threads,
    )?;
    let mut bal = BalProblem::read(&args.file)?;
    let mut options = SolverOptions::new(args.method, schedule)
        .with_linear_solver(args.linear)
        .with_max_iterations(args.max_iters)
        .with_threads(args.threads);
    options.ceres = ceres;
    options.g2o_pose_only_dogleg_model = args.g2o_pose_only_dogleg;
    if let Some(ftol) = function_tolerance {
        options.function_tolerance = ftol;
    }
    if max_time.is_some() {
        options.max_time = max_time;
    }
    let behind_initial = bal.behind_camera_count();
    let mut built = bal.to_problem()?;
    if !args.json {
        say!(
            "{}: {} cameras, {} points, {} observations ({} behind their camera, kept in the objective)",
            args.file.display(),
            bal.cameras.len(),
            bal.points.len(),
            bal.observations.len(),
            behind_initial
        );
    }
    let mut table = IterationTable::new(args.json);
    if !args.json {
        table.print_header(bal.cost());
    }
    let mut print_row = |s: &IterationSummary| table.print_row(s);
    let mut control = SolveControl::with_observer(&mut print_row);
    let report = solve(&mut built.problem, &options, &mut control)?;
    bal.update_from_problem(&built);
    if let Some(out) = &args.out {
        bal.write(out)?;
    }
    let summary = BalSolveJson {
        file: args.file.display().to_string(),
        cameras: bal.cameras.len(),
        points: bal.points.len(),
        observations: bal.observations.len(),
        report: ReportJson::new(&report, args.threads, args.backend),
        behind_camera_initial: behind_initial,
        behind_camera_final: bal.behind_camera_count(),
    };
    if args.json {
        let mut stdout = std::io::stdout().lock();
        serde_json::to_writer(&mut stdout, &summary)?;
        writeln!(stdout)?;
    } else {
        say!();
        say!(
            "backend {}, method {} (schedule {}, linear solver {}), {} thread(s)",
            summary.report.backend,
            summary.report.method,
            summary.report.schedule,
            summary.report.linear_solver,
            summary.report.threads
        );
        say!(
            "cost (½Σr², exact BAL objective) {:.9e} → {:.9e}",
            summary.report.initial_cost,
            summary.report.final_cost
        );
        say!(
            "iterations {} ({} successful, {} rejected), termination {}",
            summary.report.iterations,
            summary.report.successful_steps,
            summary.report.rejected_steps,
            summary.report.termination
        );
        say!(
            "time {:.4} s (residuals {:.4} s, jacobians {:.4} s, linear solver {:.4} s)",
            summary.report.time_s,
            summary.report.time_residual_s,
            summary.report.time_jacobian_s,
            summary.report.time_linear_solve_s
        );
        say!(
            "observations behind their camera: {} initially, {} finally",
            summary.behind_camera_initial,
            summary.behind_camera_final
        );
    }
    Ok(())
}
