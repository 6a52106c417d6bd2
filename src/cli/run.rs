//! `slamopt run`: one SLAM run as a child process (`run --worker`), with a progress line on
//! stderr, its results in the database and `runs/<id>/`; with no `--dataset`, the embedded
//! synthetic `desk` sequence (generated on first use). `--json` prints the run object of
//! design.md §3. Also the worker mode itself (`--worker`, used by `run` and `sweep`).
//!
//! Exit status: 0 for `done` and `lost` (a lost track is a result), 1 for `failed` and
//! `cancelled`, 2 for bad input (nothing is written to the database then).

use std::io::{BufRead, IsTerminal, Write};
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use slamopt::experiment::default_dataset::{default_dataset_dir, default_options};
use slamopt::experiment::report::run_json;
use slamopt::experiment::runner::{
    self, execute_run, CancelGroup, RunRequest, WorkerCommand, CANCEL_LINE,
};
use slamopt::experiment::slam_engine::SystemEngine;
use slamopt::experiment::worker::{run_worker, WorkerArgs};
use slamopt::experiment::{ExperimentConfig, SensorChoice};
use slamopt::slam::loop_closing::LoopOutcome;
use slamopt::slam::system::ProgressEvent;
use slamopt::slam::tracking::TrackingState;
use slamopt::solver::CancelToken;
use slamopt::store::{RunStatus, Store, DEFAULT_STALE_AFTER_S};

use super::history::DbArg;

/// Sensor choices of `--sensor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SensorArg {
    /// Monocular.
    Mono,
    /// RGB-D.
    Rgbd,
    /// Stereo.
    Stereo,
}

impl SensorArg {
    /// The configuration's sensor choice.
    pub fn choice(self) -> SensorChoice {
        match self {
            SensorArg::Mono => SensorChoice::Mono,
            SensorArg::Rgbd => SensorChoice::Rgbd,
            SensorArg::Stereo => SensorChoice::Stereo,
        }
    }
}

/// `run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Dataset folder (TUM RGB-D, EuRoC, KITTI, `dataset synth` output); default: the
    /// configuration's, else the embedded synthetic desk sequence (generated on first use).
    #[arg(long, value_name = "DIR")]
    dataset: Option<PathBuf>,
    /// Sensor configuration (default: the configuration's, else the dataset's default).
    #[arg(long, value_enum)]
    sensor: Option<SensorArg>,
    /// Experiment configuration (slamopt JSON or ComparisonFramework data.json).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Seed (overrides the configuration's).
    #[arg(long)]
    seed: Option<u64>,
    /// Bag-of-words vocabulary (overrides the configuration's `vocabulary`): a file in
    /// slamopt's binary format or DBoW2's text format (ORBvoc.txt), or `builtin:real` (the
    /// default, trained on real images) / `builtin:synthetic`.
    #[arg(long, value_name = "FILE")]
    vocabulary: Option<String>,
    /// Output folder of the run (default: runs/<id>/ beside the database).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Run name (default: a summary of the methods).
    #[arg(long)]
    name: Option<String>,
    /// Tag the run.
    #[arg(long, value_name = "TAG")]
    tag: Vec<String>,
    #[command(flatten)]
    db: DbArg,
    /// Print the run JSON (design.md §3) on stdout.
    #[arg(long)]
    json: bool,
    /// Internal: be the worker process of an already stored run.
    #[arg(long, hide = true, requires_all = ["run_id", "config", "out"])]
    worker: bool,
    /// Internal (worker): the run id.
    #[arg(long, hide = true)]
    run_id: Option<i64>,
    /// Internal (worker): the sweep member.
    #[arg(long, hide = true)]
    sweep_member: Option<i64>,
}

/// The configuration of `--config` (or the default) with the command-line overrides, its
/// dataset resolved (the default one generated when needed, progress on stderr) and checked,
/// and its sensor resolved against the dataset. Errors are bad input; nothing touches the
/// database.
pub fn resolve_config(
    config_file: Option<&Path>,
    dataset: Option<&Path>,
    sensor: Option<SensorArg>,
    seed: Option<u64>,
    vocabulary: Option<&str>,
) -> anyhow::Result<ExperimentConfig> {
    let mut config = match config_file {
        Some(path) => ExperimentConfig::from_file(path)?,
        None => ExperimentConfig::default(),
    };
    let mut source_name =
        config_file.map_or_else(|| "command line".to_string(), |p| p.display().to_string());
    super::checks::task_threads(&config.tasks, &source_name)?;
    if let Some(dir) = dataset {
        config.dataset = Some(dir.to_path_buf());
        source_name = "--dataset".into();
    }
    if let Some(sensor) = sensor {
        config.sensor = sensor.choice();
    }
    if let Some(seed) = seed {
        config.seed = seed;
    }
    if let Some(vocabulary) = vocabulary {
        config.vocabulary = Some(vocabulary.to_string());
        config.check_vocabulary("--vocabulary")?;
    }
    if config.dataset.is_none() && !default_dataset_dir().join("synth.json").is_file() {
        let options = default_options();
        eprintln!(
            "generating the default synthetic dataset ({} scene, {} frames) into {}",
            options.scene.name(),
            options.frame_count(),
            default_dataset_dir().display()
        );
    }
    Ok(runner::resolve_config(
        config,
        &source_name,
        &|done, total| {
            if done % 25 == 0 || done == total {
                eprintln!("  rendered {done}/{total}");
            }
        },
    )?)
}

/// Installs the process's SIGINT/SIGTERM handler: cancels `group`. Later calls keep the first
/// handler (one per process).
pub fn install_interrupt_handler(group: &CancelGroup) {
    let group = group.clone();
    if ctrlc::set_handler(move || {
        eprintln!("\ninterrupted: cancelling (the runs store what they have)");
        group.cancel();
    })
    .is_err()
    {
        eprintln!("warning: cannot install the Ctrl-C handler; Ctrl-C kills without cleanup");
    }
}

/// Prints progress events of run `run_id` on stderr: a line updated in place on a terminal,
/// one line every 25 frames otherwise.
#[derive(Debug)]
pub struct ProgressPrinter {
    frames: usize,
    terminal: bool,
    prefix: String,
}

impl ProgressPrinter {
    /// A printer whose lines start with `prefix`.
    pub fn new(prefix: String) -> Self {
        ProgressPrinter {
            frames: 0,
            terminal: std::io::stderr().is_terminal(),
            prefix,
        }
    }

    /// Prints one event.
    pub fn event(&mut self, event: &ProgressEvent) {
        match event {
            ProgressEvent::Started { frames } => self.frames = *frames,
            ProgressEvent::Frame(frame) => {
                let done = frame.index + 1;
                if !self.terminal && done % 25 != 0 && done != self.frames {
                    return;
                }
                let state = match frame.state {
                    TrackingState::Ok => "ok",
                    TrackingState::Lost => "LOST",
                    TrackingState::NotInitialized => "init",
                };
                let line = format!(
                    "{}frame {done}/{} {state:>4} | track {:6.1} ms | map {:6.1} ms | kf {:3} | points {:5}",
                    self.prefix,
                    self.frames,
                    frame.tracking_ms,
                    frame.mapping_ms,
                    frame.keyframes,
                    frame.map_points
                );
                if self.terminal {
                    eprint!("\r{line}");
                    let _ = std::io::stderr().flush();
                } else {
                    eprintln!("{line}");
                }
            }
            ProgressEvent::Lost { index, .. } => {
                self.newline();
                eprintln!("{}tracking lost at frame {index}", self.prefix);
            }
            ProgressEvent::Relocalised { index } => {
                self.newline();
                eprintln!("{}relocalised at frame {index}", self.prefix);
            }
            ProgressEvent::TaskCall(_) | ProgressEvent::Thumbnail(_) => {}
            ProgressEvent::Loop(event) => {
                if event.outcome == LoopOutcome::Closed {
                    self.newline();
                    eprintln!(
                        "{}loop closed at keyframe {} with keyframe {} ({} inliers, correction {:.3} m / {:.2} deg)",
                        self.prefix,
                        event.keyframe,
                        event.loop_keyframe.map_or_else(|| "?".to_string(), |k| k.to_string()),
                        event.inliers,
                        event.correction_translation,
                        event.correction_rotation_deg
                    );
                }
            }
            ProgressEvent::Finished { tracked, lost } => {
                self.newline();
                eprintln!(
                    "{}finished: {tracked} tracked, {lost} not tracked",
                    self.prefix
                );
            }
        }
    }

    fn newline(&self) {
        if self.terminal {
            eprintln!();
        }
    }
}

/// Runs `run`.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    if args.worker {
        return worker(&args);
    }
    let config = resolve_config(
        args.config.as_deref(),
        args.dataset.as_deref(),
        args.sensor,
        args.seed,
        args.vocabulary.as_deref(),
    )?;
    if let Some(out) = &args.out {
        // Before the database is touched: a bad --out must not leave a failed run behind.
        super::checks::output_folder("--out", out)?;
    }
    let db_path = args.db.path();
    let mut store = Store::open(&db_path)?;
    let stale = store.mark_stale_runs(DEFAULT_STALE_AFTER_S)?;
    if !stale.is_empty() {
        eprintln!("marked stale (worker gone): runs {stale:?}");
    }
    eprintln!(
        "{} on {} ({})",
        config.method_summary(),
        config
            .dataset
            .as_deref()
            .map_or_else(String::new, |d| d.display().to_string()),
        runner::sensor_name(config.sensor),
    );
    let command = WorkerCommand::this_binary(&db_path)?;
    let group = CancelGroup::new();
    install_interrupt_handler(&group);
    let mut printer = ProgressPrinter::new(String::new());
    let outcome = execute_run::<ProgressEvent>(
        &mut store,
        &command,
        &config,
        &RunRequest {
            name: args.name.clone(),
            out_dir: args.out.clone(),
            tags: args.tag.clone(),
            ..RunRequest::default()
        },
        &group,
        &mut |run_id, event| {
            if let ProgressEvent::Started { .. } = event {
                eprintln!("run {run_id} started");
            }
            printer.event(event);
        },
    )?;
    let record = store.get_run(outcome.run_id)?;
    if args.json {
        println!("{}", run_json(&store, &record)?);
    } else {
        print_summary(&store, &record)?;
    }
    match outcome.status {
        RunStatus::Done | RunStatus::Lost => Ok(()),
        status => Err(anyhow::anyhow!(
            "run {} {status}{}",
            outcome.run_id,
            outcome.error.map_or_else(String::new, |e| format!(": {e}"))
        )),
    }
}

/// The human summary of a finished run (stdout).
fn print_summary(store: &Store, run: &slamopt::store::RunRecord) -> anyhow::Result<()> {
    let json = run_json(store, run)?;
    let number = |key: &str| json.get(key).and_then(serde_json::Value::as_f64);
    println!("run {} {}", run.id, run.status);
    if let (Some(frames), Some(tracked)) = (number("frames"), number("tracked_frames")) {
        println!(
            "  frames {frames} (tracked {tracked}), keyframes {}, map points {}",
            number("keyframes").unwrap_or(0.0),
            number("map_points").unwrap_or(0.0)
        );
    }
    if let Some(tracking) = json.get("tracking_ms").filter(|v| !v.is_null()) {
        let get = |k: &str| {
            tracking
                .get(k)
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(0.0)
        };
        println!(
            "  tracking ms: mean {:.2}, median {:.2}, p90 {:.2}, max {:.2}",
            get("mean"),
            get("median"),
            get("p90"),
            get("max")
        );
    }
    if let Some(ape) = json.get("ape").filter(|v| !v.is_null()) {
        println!(
            "  APE rmse {:.6} m ({} matched, {})",
            ape.get("rmse")
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(f64::NAN),
            ape.get("matched")
                .and_then(serde_json::Value::as_u64)
                .unwrap_or(0),
            ape.get("alignment")
                .and_then(serde_json::Value::as_str)
                .unwrap_or("")
        );
    }
    if let Some(tasks) = json.get("tasks").and_then(serde_json::Value::as_object) {
        for (task, entry) in tasks {
            let calls = entry
                .get("calls")
                .and_then(serde_json::Value::as_u64)
                .unwrap_or(0);
            if calls > 0 {
                println!(
                    "  {task}: {} calls, {:.1} ms, {} iterations ({}/{})",
                    calls,
                    entry
                        .get("time_ms")
                        .and_then(serde_json::Value::as_f64)
                        .unwrap_or(0.0),
                    entry
                        .get("iterations")
                        .and_then(serde_json::Value::as_u64)
                        .unwrap_or(0),
                    entry
                        .get("method")
                        .and_then(serde_json::Value::as_str)
                        .unwrap_or(""),
                    entry
                        .get("schedule")
                        .and_then(serde_json::Value::as_str)
                        .unwrap_or("")
                );
            }
        }
    }
    if let Some(error) = &run.error {
        println!("  error: {error}");
    }
    if let Some(out) = &run.out_dir {
        println!("  files: {out}");
    }
    Ok(())
}

/// The worker mode: runs the stored run, cancelled by a `cancel` line on stdin or
/// SIGINT/SIGTERM. Exit status 1 when the run failed.
fn worker(args: &RunArgs) -> anyhow::Result<()> {
    let (Some(run_id), Some(config_path), Some(out_dir)) =
        (args.run_id, args.config.clone(), args.out.clone())
    else {
        return Err(super::BadInput("--worker needs --run-id, --config and --out".into()).into());
    };
    let cancel = CancelToken::new();
    {
        let cancel = cancel.clone();
        if ctrlc::set_handler(move || cancel.cancel()).is_err() {
            eprintln!("warning: cannot install the SIGINT handler");
        }
    }
    {
        let cancel = cancel.clone();
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines() {
                match line {
                    Ok(line) if line.trim() == CANCEL_LINE => cancel.cancel(),
                    Ok(_) => {}
                    // The parent went away: the run goes on (design.md §2).
                    Err(_) => break,
                }
            }
        });
    }
    let worker_args = WorkerArgs {
        run_id,
        db_path: args.db.path(),
        config_path,
        out_dir,
        sweep_member: args.sweep_member,
    };
    let status = run_worker(&worker_args, &SystemEngine, &cancel)?;
    if status == RunStatus::Failed {
        return Err(anyhow::anyhow!("run {run_id} failed"));
    }
    Ok(())
}
