//! `slamopt replay FILE`: re-solve a captured task call (see `problems::capture`) with the
//! captured solver configuration or with overrides (`--method`, `--schedule`, `--linear`,
//! `--iterations`, `--threads`), or with every method × schedule combination
//! (`--all-methods`, a comparison table or a JSON array); `--export-bal` writes a BA capture as
//! a BAL problem and `--export-g2o` a pose-graph capture as g2o text instead of solving.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context as _;
use clap::Args;
use serde::Serialize;

use slamopt::problems::ba_bal::scene_to_bal;
use slamopt::problems::capture::{replay, Capture};
use slamopt::problems::global_ba::GlobalBaTask;
use slamopt::problems::local_ba::LocalBaTask;
use slamopt::problems::pose_graph_tasks::{
    rotation_graph_to_g2o, to_g2o, EssentialGraphTask, RotationGraphTask,
};
use slamopt::problems::{Backend, TaskKind, TaskReport, TaskSolverConfig};
use slamopt::solver::{LinearSolverKind, Method, Schedule};

/// Prints a line on stdout, ignoring write errors (a closed pipe is not a failure).
macro_rules! say {
    ($($arg:tt)*) => {{
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// Every method × schedule combination that exists, in table order.
pub const ALL_METHODS: [(Method, Schedule); 7] = [
    (Method::GaussNewton, Schedule::G2o),
    (Method::LevenbergMarquardt, Schedule::G2o),
    (Method::Dogleg, Schedule::G2o),
    (Method::GaussNewton, Schedule::Ceres),
    (Method::LevenbergMarquardt, Schedule::Ceres),
    (Method::Dogleg, Schedule::Ceres),
    (Method::SubspaceDogleg, Schedule::Ceres),
];

/// Arguments of `slamopt replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The capture file (`slamopt-capture` JSON).
    pub file: PathBuf,
    /// Override the method: gauss-newton|gn, levenberg-marquardt|lm, dogleg|dl,
    /// subspace-dogleg|sdl.
    #[arg(long)]
    pub method: Option<Method>,
    /// Override the schedule: g2o or ceres.
    #[arg(long)]
    pub schedule: Option<Schedule>,
    /// Override the linear solver: dense-cholesky, sparse-cholesky, dense-schur, sparse-schur.
    #[arg(long)]
    pub linear: Option<LinearSolverKind>,
    /// Override the iterations per round, comma-separated (pose: 4 numbers, local_ba: 2,
    /// global_ba: 1).
    #[arg(long, value_delimiter = ',')]
    pub iterations: Option<Vec<usize>>,
    /// Override the worker thread count.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Override the backend: native or ceres (real Ceres Solver, needs a build with
    /// `--features ceres`); with `--all-methods` and ceres: lm, dl and sdl through Ceres.
    #[arg(long)]
    pub backend: Option<Backend>,
    /// Run every method × schedule (gn/g2o, lm/g2o, dl/g2o, gn/ceres, lm/ceres, dl/ceres,
    /// sdl/ceres) and print a comparison table (with `--json`: an array).
    #[arg(long, conflicts_with_all = ["method", "schedule"])]
    pub all_methods: bool,
    /// Write a local_ba / global_ba capture's scene as a BAL problem (pinhole, zero distortion)
    /// to this file and exit without solving.
    #[arg(long)]
    pub export_bal: Option<PathBuf>,
    /// Write an essential_graph capture as a g2o Sim(3) graph (`VERTEX_SIM3:QUAT` /
    /// `EDGE_SIM3:QUAT`) or a rotation_graph capture as an SE(3) graph with zero translations
    /// to this file and exit without solving.
    #[arg(long, conflicts_with = "export_bal")]
    pub export_g2o: Option<PathBuf>,
    /// Print JSON on stdout and nothing else.
    #[arg(long)]
    pub json: bool,
}

/// One replayed solve, as printed.
#[derive(Debug, Serialize)]
struct ReplayRow {
    task: TaskKind,
    backend: Backend,
    method: Method,
    schedule: Schedule,
    linear_solver: LinearSolverKind,
    rounds: usize,
    iterations: usize,
    initial_cost: f64,
    final_cost: f64,
    inliers: usize,
    outliers: usize,
    time_ms: f64,
    cpu_ms: f64,
    termination: Option<String>,
    outcome: String,
    /// Whether the final cost equals the captured one bit for bit (same configuration only).
    #[serde(skip_serializing_if = "Option::is_none")]
    reproduces_capture: Option<bool>,
}

impl ReplayRow {
    fn new(report: &TaskReport, captured: Option<&TaskReport>) -> Self {
        ReplayRow {
            task: report.task,
            backend: report.backend,
            method: report.method,
            schedule: report.schedule,
            linear_solver: report.linear_solver,
            rounds: report.rounds.len(),
            iterations: report.iterations,
            initial_cost: report.initial_cost,
            final_cost: report.final_cost,
            inliers: report.inliers,
            outliers: report.outliers,
            time_ms: report.wall_time_s * 1e3,
            cpu_ms: report.cpu_time_s * 1e3,
            termination: report.termination.map(|t| t.name().to_string()),
            outcome: serde_json::to_value(report.outcome)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
            reproduces_capture: captured
                .map(|c| c.final_cost.to_bits() == report.final_cost.to_bits()),
        }
    }
}

fn short_method(method: Method) -> &'static str {
    match method {
        Method::GaussNewton => "gn",
        Method::LevenbergMarquardt => "lm",
        Method::Dogleg => "dl",
        Method::SubspaceDogleg => "sdl",
    }
}

/// The capture's configuration with the command line's overrides.
fn configured(args: &ReplayArgs, base: &TaskSolverConfig) -> TaskSolverConfig {
    let mut config = base.clone();
    if let Some(method) = args.method {
        config.method = method;
        if method == Method::SubspaceDogleg && args.schedule.is_none() {
            config.schedule = Schedule::Ceres;
        }
    }
    if let Some(schedule) = args.schedule {
        config.schedule = schedule;
    }
    if let Some(linear) = args.linear {
        config.linear_solver = Some(linear);
    }
    if let Some(iterations) = &args.iterations {
        config.iterations = Some(iterations.clone());
    }
    if let Some(threads) = args.threads {
        config.threads = threads;
    }
    if let Some(backend) = args.backend {
        config.backend = backend;
    }
    config
}

fn export_bal(capture: &Capture, out: &PathBuf, json: bool) -> anyhow::Result<()> {
    let scene = match capture.task {
        TaskKind::LocalBa => capture.input::<LocalBaTask>()?.scene,
        TaskKind::GlobalBa => capture.input::<GlobalBaTask>()?.scene,
        other => {
            return Err(super::BadInput(format!(
                "--export-bal needs a local_ba or global_ba capture, this one is of task {other}"
            ))
            .into())
        }
    };
    let bal = scene_to_bal(&scene);
    bal.write(out)?;
    let stereo = scene
        .observations
        .iter()
        .filter(|o| o.u_right.is_some())
        .count();
    if json {
        let summary = serde_json::json!({
            "bal": out.display().to_string(),
            "cameras": bal.cameras.len(),
            "points": bal.points.len(),
            "observations": bal.observations.len(),
            "stereo_exported_as_mono": stereo,
            "cost": bal.cost(),
        });
        say!("{summary}");
    } else {
        say!(
            "wrote {}: {} cameras, {} points, {} observations ({} stereo exported as mono; octave weights, fixed keyframes and kernels dropped), BAL cost ½Σr² = {:.9e}",
            out.display(),
            bal.cameras.len(),
            bal.points.len(),
            bal.observations.len(),
            stereo,
            bal.cost()
        );
    }
    Ok(())
}

fn export_g2o(capture: &Capture, out: &PathBuf, json: bool) -> anyhow::Result<()> {
    let (text, input) = match capture.task {
        TaskKind::EssentialGraph => {
            let input = capture.input::<EssentialGraphTask>()?;
            (to_g2o(&input), input)
        }
        TaskKind::RotationGraph => {
            let input = capture.input::<RotationGraphTask>()?;
            (rotation_graph_to_g2o(&input), input)
        }
        other => {
            return Err(super::BadInput(format!(
                "--export-g2o needs an essential_graph or rotation_graph capture, this one is of task {other}"
            ))
            .into())
        }
    };
    std::fs::write(out, text)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", out.display()))?;
    if json {
        let summary = serde_json::json!({
            "g2o": out.display().to_string(),
            "vertices": input.poses.len(),
            "edges": input.edges.len(),
            "fixed": input.fixed,
        });
        say!("{summary}");
    } else {
        say!(
            "wrote {}: {} vertices, {} edges, vertex {} fixed",
            out.display(),
            input.poses.len(),
            input.edges.len(),
            input.fixed
        );
    }
    Ok(())
}

/// Runs `slamopt replay`.
pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    if let Some(threads) = args.threads {
        super::checks::thread_count("--threads", threads)?;
    }
    let capture = Capture::read(&args.file)?;
    let file = args.file.display().to_string();
    // Errors in the capture's content (a field the task rejects, an index out of range) name
    // the capture file.
    if let Some(out) = &args.export_g2o {
        return export_g2o(&capture, out, args.json).with_context(|| file.clone());
    }
    if let Some(out) = &args.export_bal {
        return export_bal(&capture, out, args.json).with_context(|| file.clone());
    }
    let configs: Vec<TaskSolverConfig> = if args.all_methods {
        let on_ceres = args.backend == Some(Backend::Ceres);
        ALL_METHODS
            .iter()
            // Ceres has LM, dogleg and subspace dogleg, with its own rules only.
            .filter(|&&(method, schedule)| {
                !on_ceres || (schedule == Schedule::Ceres && method != Method::GaussNewton)
            })
            .map(|&(method, schedule)| {
                let mut config = configured(args, &capture.config);
                config.method = method;
                config.schedule = schedule;
                config
            })
            .collect()
    } else {
        vec![configured(args, &capture.config)]
    };
    for config in &configs {
        config
            .validate(capture.task)
            .map_err(|e| super::BadInput(format!("{file}: {e}")))?;
        if config.threads > super::checks::MAX_THREADS {
            return Err(super::BadInput(format!(
                "{file}: {}.threads: at most {}, got {} (override with --threads)",
                capture.task,
                super::checks::MAX_THREADS,
                config.threads
            ))
            .into());
        }
    }
    let mut rows = Vec::with_capacity(configs.len());
    for config in &configs {
        let report = replay(&capture, config).with_context(|| file.clone())?;
        let same_config = *config == capture.config;
        rows.push(ReplayRow::new(
            &report,
            same_config.then_some(&capture.report),
        ));
    }
    if args.json {
        let mut stdout = std::io::stdout().lock();
        if args.all_methods {
            serde_json::to_writer(&mut stdout, &rows)?;
        } else {
            serde_json::to_writer(&mut stdout, &rows[0])?;
        }
        writeln!(stdout)?;
        return Ok(());
    }
    let captured = &capture.report;
    say!(
        "{file}: task {}, {} vertices, {} edges; captured with {}/{} ({}): cost {:.9e} → {:.9e}, {} iterations",
        capture.task,
        captured.vertices,
        captured.edges,
        short_method(captured.method),
        captured.schedule,
        captured.linear_solver,
        captured.initial_cost,
        captured.final_cost,
        captured.iterations
    );
    say!(
        "{:<7} {:<7} {:<8} {:<15} {:>6} {:>17} {:>17} {:>8} {:>9} {:>10}  {:<21} outcome",
        "backend",
        "method",
        "schedule",
        "linear",
        "iters",
        "initial cost",
        "final cost",
        "inliers",
        "outliers",
        "time ms",
        "termination"
    );
    for row in &rows {
        say!(
            "{:<7} {:<7} {:<8} {:<15} {:>6} {:>17.9e} {:>17.9e} {:>8} {:>9} {:>10.2}  {:<21} {}{}",
            row.backend.name(),
            short_method(row.method),
            row.schedule.name(),
            row.linear_solver.name(),
            row.iterations,
            row.initial_cost,
            row.final_cost,
            row.inliers,
            row.outliers,
            row.time_ms,
            row.termination.as_deref().unwrap_or("-"),
            row.outcome,
            match row.reproduces_capture {
                Some(true) => "  (final cost identical to the capture)",
                Some(false) => "  (final cost DIFFERS from the capture)",
                None => "",
            }
        );
    }
    Ok(())
}
