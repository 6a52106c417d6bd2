//! `slamopt sweep`: expands a grid over configuration fields (`--grid`), optionally the full
//! cartesian product of methods of some tasks (`--permute-methods`), over datasets and repeats;
//! stores the expansion (a sweep and its members) before running anything; runs the members
//! with up to `--jobs` concurrent worker processes; prints a summary table. `--resume ID`
//! reruns the members of an interrupted sweep that did not finish (`queued`, `stale`,
//! `cancelled`; with `--retry-failed` also `failed`).
//!
//! Bad input (grid, config, datasets) exits 2 before the database is touched.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use clap::Args;
use serde_json::{json, Value};
use slamopt::experiment::config::{expand_sweep, parse_grid, parse_permute_tasks};
use slamopt::experiment::report::first_evaluation;
use slamopt::experiment::runner::{
    member_config, run_sweep_members, CancelGroup, SweepJob, WorkerCommand, WorkerOutcome,
};
use slamopt::experiment::worker::{open_for_sensor, sensor_choice};
use slamopt::experiment::ExperimentConfig;
use slamopt::slam::system::ProgressEvent;
use slamopt::store::{
    Metric, NewSweepMember, RunStatus, Store, SweepMemberRecord, DEFAULT_STALE_AFTER_S,
};

use super::history::{print_table, DbArg};
use super::run::{install_interrupt_handler, resolve_config, SensorArg};
use super::BadInput;

/// `sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Grid over configuration fields: `FIELD=V1,V2;FIELD=...`, e.g.
    /// `local_ba.method=lm,dl;pose.method=lm,gn` (task fields may omit the `tasks.` prefix).
    #[arg(long, value_name = "GRID")]
    grid: Option<String>,
    /// Every (method, schedule) combination for these tasks (`pose,local_ba` or `all`).
    #[arg(long, value_name = "TASKS")]
    permute_methods: Option<String>,
    /// Dataset folders, comma-separated (default: the configuration's, else the embedded
    /// synthetic sequence).
    #[arg(long, value_name = "A,B", value_delimiter = ',')]
    datasets: Vec<PathBuf>,
    /// Runs per configuration and dataset.
    #[arg(long, default_value_t = 1)]
    repeats: usize,
    /// Seed of repeat 0 (default: the configuration's).
    #[arg(long)]
    seed: Option<u64>,
    /// Give repeat i the seed `seed + i` (default: every repeat uses the same seed, so
    /// repeats of a deterministic configuration differ only in timing).
    #[arg(long)]
    vary_seed: bool,
    /// Concurrent worker processes.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Base configuration (slamopt JSON or data.json).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Sensor configuration (default: the configuration's, else each dataset's default).
    #[arg(long, value_enum)]
    sensor: Option<SensorArg>,
    /// Sweep name.
    #[arg(long)]
    name: Option<String>,
    /// Tag every run of the sweep.
    #[arg(long, value_name = "TAG")]
    tag: Vec<String>,
    /// Resume sweep ID: rerun its members that did not finish.
    #[arg(long, value_name = "ID", conflicts_with_all = ["grid", "permute_methods", "datasets", "repeats", "config", "sensor"])]
    resume: Option<i64>,
    /// With --resume: also rerun failed members.
    #[arg(long, requires = "resume")]
    retry_failed: bool,
    #[command(flatten)]
    db: DbArg,
    /// Print one JSON object (the sweep and its members) on stdout.
    #[arg(long)]
    json: bool,
}

/// The stored specification of a sweep (what `--resume` needs to rebuild the members' runs).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct SweepSpec {
    grid: Option<String>,
    permute_methods: Option<String>,
    datasets: Vec<String>,
    repeats: usize,
    seed: u64,
    vary_seed: bool,
    tags: Vec<String>,
}

/// Runs `sweep`.
pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    if args.jobs == 0 {
        return Err(BadInput("--jobs: must be at least 1".into()).into());
    }
    let db_path = args.db.path();
    let (sweep_id, jobs, spec) = match args.resume {
        Some(id) => resume_jobs(&db_path, id, args.retry_failed)?,
        None => new_sweep(&args, &db_path)?,
    };
    let total = jobs.len();
    eprintln!(
        "sweep {sweep_id}: {total} run(s) to do with {} worker(s)",
        args.jobs
    );
    let command = WorkerCommand::this_binary(&db_path)?;
    let group = CancelGroup::new();
    install_interrupt_handler(&group);
    let finished = Mutex::new(0usize);
    let on_event = |run_id: i64, event: &ProgressEvent| {
        if let ProgressEvent::Started { frames } = event {
            eprintln!("  run {run_id} started ({frames} frames)");
        }
    };
    let on_finished = |outcome: &WorkerOutcome| {
        let done = finished.lock().map_or(0, |mut n| {
            *n += 1;
            *n
        });
        eprintln!(
            "  [{done}/{total}] run {} {}{}",
            outcome.run_id,
            outcome.status,
            outcome
                .error
                .as_deref()
                .map_or_else(String::new, |e| format!(": {}", first_line(e)))
        );
    };
    run_sweep_members::<ProgressEvent>(
        &db_path,
        &command,
        sweep_id,
        jobs,
        &spec.tags,
        args.jobs,
        &group,
        &on_event,
        &on_finished,
    )?;
    let store = Store::open_existing(&db_path)?;
    summarize(&store, sweep_id, args.json)?;
    if group.is_cancelled() {
        return Err(anyhow::anyhow!(
            "sweep {sweep_id} interrupted; continue it with `slamopt sweep --resume {sweep_id}`"
        ));
    }
    Ok(())
}

fn first_line(text: &str) -> &str {
    text.lines().next().unwrap_or("")
}

/// Validates and expands a new sweep, then stores it (only then is the database touched).
fn new_sweep(args: &SweepArgs, db_path: &Path) -> anyhow::Result<(i64, Vec<SweepJob>, SweepSpec)> {
    if args.repeats == 0 {
        return Err(BadInput("--repeats: must be at least 1".into()).into());
    }
    let base = match &args.config {
        Some(path) => ExperimentConfig::from_file(path)?,
        None => ExperimentConfig::default(),
    };
    let axes = args.grid.as_deref().map(parse_grid).transpose()?;
    let permute = args
        .permute_methods
        .as_deref()
        .map(parse_permute_tasks)
        .transpose()?
        .unwrap_or_default();
    let mut base = base;
    if let Some(sensor) = args.sensor {
        base.sensor = sensor.choice();
    }
    let seed = args.seed.unwrap_or(base.seed);
    let configs = expand_sweep(&base, axes.as_deref(), &permute)?;
    // The datasets, each checked and resolved (default dataset generated when needed).
    let dataset_dirs: Vec<PathBuf> = if args.datasets.is_empty() {
        let resolved = resolve_config(args.config.as_deref(), None, None, None)?;
        resolved.dataset.into_iter().collect()
    } else {
        args.datasets
            .iter()
            .map(|dir| {
                if !dir.is_dir() {
                    return Err(
                        BadInput(format!("--datasets: {} is not a folder", dir.display())).into(),
                    );
                }
                Ok(std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone()))
            })
            .collect::<anyhow::Result<_>>()?
    };
    let mut resolved: Vec<(ExperimentConfig, PathBuf)> = Vec::new();
    for dir in &dataset_dirs {
        for (index, config) in configs.iter().enumerate() {
            let mut config = config.clone();
            let source = format!("sweep configuration {index}");
            let (_, sensor) = open_for_sensor(dir, config.sensor, &source)?;
            config.sensor = sensor_choice(sensor);
            config.dataset = None;
            resolved.push((config, dir.clone()));
        }
    }
    let spec = SweepSpec {
        grid: args.grid.clone(),
        permute_methods: args.permute_methods.clone(),
        datasets: dataset_dirs
            .iter()
            .map(|d| d.display().to_string())
            .collect(),
        repeats: args.repeats,
        seed,
        vary_seed: args.vary_seed,
        tags: args.tag.clone(),
    };
    let spec_json = serde_json::to_string(&spec)?;

    let mut store = Store::open(db_path)?;
    let stale = store.mark_stale_runs(DEFAULT_STALE_AFTER_S)?;
    if !stale.is_empty() {
        eprintln!("marked stale (worker gone): runs {stale:?}");
    }
    let mut members = Vec::new();
    for (config, dir) in &resolved {
        let canonical = config.canonical();
        let config_id = store.insert_config(&canonical.hash, &canonical.json)?;
        for repeat_index in 0..args.repeats {
            members.push(NewSweepMember {
                config_id,
                dataset_path: Some(dir.display().to_string()),
                repeat_index,
            });
        }
    }
    let name = args.name.clone().unwrap_or_else(|| {
        let mut parts = Vec::new();
        if let Some(grid) = &args.grid {
            parts.push(grid.clone());
        }
        if let Some(permute) = &args.permute_methods {
            parts.push(format!("permute {permute}"));
        }
        if parts.is_empty() {
            parts.push("base configuration".into());
        }
        format!("{} × {} repeat(s)", parts.join("; "), args.repeats)
    });
    let sweep_id = store.insert_sweep(&name, &spec_json, &members)?;
    let jobs = store
        .sweep_members(sweep_id)?
        .into_iter()
        .map(|member| job(&store, member, &spec))
        .collect::<anyhow::Result<_>>()?;
    Ok((sweep_id, jobs, spec))
}

fn job(store: &Store, member: SweepMemberRecord, spec: &SweepSpec) -> anyhow::Result<SweepJob> {
    let config = member_config(store, &member, spec.seed, spec.vary_seed)?;
    Ok(SweepJob { member, config })
}

/// The members of sweep `sweep_id` still to run.
fn resume_jobs(
    db_path: &Path,
    sweep_id: i64,
    retry_failed: bool,
) -> anyhow::Result<(i64, Vec<SweepJob>, SweepSpec)> {
    let mut store = Store::open_existing(db_path)?;
    let stale = store.mark_stale_runs(DEFAULT_STALE_AFTER_S)?;
    if !stale.is_empty() {
        eprintln!("marked stale (worker gone): runs {stale:?}");
    }
    let sweep = store.get_sweep(sweep_id)?;
    let spec: SweepSpec = serde_json::from_str(&sweep.spec_json).map_err(|e| {
        BadInput(format!(
            "sweep {sweep_id}: stored specification unreadable: {e}"
        ))
    })?;
    let members = store.sweep_members(sweep_id)?;
    let skipped_running = members
        .iter()
        .filter(|m| m.status == RunStatus::Running)
        .count();
    if skipped_running > 0 {
        eprintln!("{skipped_running} member(s) still running in another process: left alone");
    }
    let jobs = members
        .into_iter()
        .filter(|m| match m.status {
            RunStatus::Queued | RunStatus::Stale | RunStatus::Cancelled => true,
            RunStatus::Failed => retry_failed,
            _ => false,
        })
        .map(|member| job(&store, member, &spec))
        .collect::<anyhow::Result<_>>()?;
    Ok((sweep_id, jobs, spec))
}

/// APE rmse, mean tracking time and status of one member's run.
type MemberResult = (Option<f64>, Option<f64>, RunStatus);

/// Prints the members' table and the per-configuration summary (or the JSON object).
fn summarize(store: &Store, sweep_id: i64, as_json: bool) -> anyhow::Result<()> {
    let sweep = store.get_sweep(sweep_id)?;
    let members = store.sweep_members(sweep_id)?;
    let mut member_rows = Vec::new();
    let mut groups: BTreeMap<(String, String), Vec<MemberResult>> = BTreeMap::new();
    for member in &members {
        let config = store.get_config(member.config_id)?;
        let label = ExperimentConfig::from_json_str(&config.canonical_json, "stored")
            .map_or_else(|_| config.hash.clone(), |c| c.method_summary());
        let (ape, tracking) = match member.run_id {
            Some(run_id) => (
                first_evaluation(store, run_id, Metric::Ape)?.map(|e| e.rmse),
                store.run_metrics(run_id)?.and_then(|m| m.tracking_ms_mean),
            ),
            None => (None, None),
        };
        let dataset = member
            .dataset_path
            .as_deref()
            .and_then(|p| Path::new(p).file_name())
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        groups
            .entry((label.clone(), dataset.clone()))
            .or_default()
            .push((ape, tracking, member.status));
        member_rows.push(json!({
            "member": member.member_index,
            "config": label,
            "config_hash": config.hash,
            "dataset": member.dataset_path,
            "repeat": member.repeat_index,
            "status": member.status.as_str(),
            "run": member.run_id,
            "attempts": member.attempts,
            "ape_rmse": ape,
            "tracking_ms_mean": tracking,
        }));
    }
    if as_json {
        println!(
            "{}",
            json!({
                "id": sweep.id,
                "name": sweep.name,
                "status": sweep.status.as_str(),
                "members": member_rows,
            })
        );
        return Ok(());
    }
    println!(
        "sweep {} ({}): {}",
        sweep.id,
        sweep.name,
        sweep.status.as_str()
    );
    let header: Vec<String> = [
        "config",
        "dataset",
        "runs",
        "done",
        "APE rmse (m) mean ± std",
        "tracking ms mean",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rows: Vec<Vec<String>> = groups
        .iter()
        .map(|((label, dataset), runs)| {
            let apes: Vec<f64> = runs.iter().filter_map(|r| r.0).collect();
            let times: Vec<f64> = runs.iter().filter_map(|r| r.1).collect();
            let done = runs
                .iter()
                .filter(|r| matches!(r.2, RunStatus::Done | RunStatus::Lost))
                .count();
            vec![
                label.clone(),
                dataset.clone(),
                runs.len().to_string(),
                done.to_string(),
                mean_std_text(&apes, 6),
                mean_std_text(&times, 2),
            ]
        })
        .collect();
    print_table(&header, &rows);
    let unfinished: Vec<String> = member_rows
        .iter()
        .filter(|m| {
            !matches!(
                m.get("status").and_then(Value::as_str),
                Some("done") | Some("lost")
            )
        })
        .map(|m| {
            format!(
                "member {} {}",
                m.get("member").unwrap_or(&Value::Null),
                m.get("status").and_then(Value::as_str).unwrap_or("?")
            )
        })
        .collect();
    if !unfinished.is_empty() {
        println!("not finished: {}", unfinished.join(", "));
    }
    Ok(())
}

fn mean_std_text(values: &[f64], decimals: usize) -> String {
    match slamopt::experiment::stats::MeanStd::of(values) {
        Some(s) => format!("{:.*} ± {:.*}", decimals, s.mean, decimals, s.std),
        None => "-".into(),
    }
}
