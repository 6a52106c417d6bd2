//! `slamopt sweep`: expands a grid over configuration fields (`--grid`), optionally the full
//! cartesian product of methods of some tasks (`--permute-methods`), over datasets and repeats;
//! stores the expansion (a sweep and its members) before running anything; runs the members
//! with up to `--jobs` concurrent worker processes; prints a summary table. `--resume ID`
//! reruns the members of an interrupted sweep that did not finish (`queued`, `stale`,
//! `cancelled`; with `--retry-failed` also `failed`).
//!
//! With `--executor slurm` the members run as Slurm job arrays instead
//! ([`slamopt::experiment::slurm`]): the expansion is stored as usual, the array scripts are
//! submitted with `sbatch`, and the command returns; `--status ID` shows the members' states
//! (database, shards, `squeue`/`scontrol`/`sacct`), `--collect ID` merges finished shards into
//! the database, `--resume ID --retry-failed` resubmits failed members, `--cancel ID` calls
//! `scancel`, `--wait` polls and collects until every member finished.
//!
//! Bad input (grid, config, datasets) exits 2 before the database is touched.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use clap::{Args, ValueEnum};
use serde_json::{json, Value};
use slamopt::experiment::config::{parse_grid, parse_permute_tasks};
use slamopt::experiment::report::first_evaluation;
use slamopt::experiment::runner::{
    run_sweep_members, CancelGroup, SweepJob, WorkerCommand, WorkerOutcome,
};
use slamopt::experiment::shard::{self, write_member_files, CollectReport};
use slamopt::experiment::slurm::{self, MemberState, SlurmCommands};
use slamopt::experiment::sweeps::{plan_sweep, resume_sweep, store_sweep, SweepRequest, SweepSpec};
use slamopt::experiment::ExperimentConfig;
use slamopt::slam::system::ProgressEvent;
use slamopt::store::{Metric, RunStatus, Store, DEFAULT_STALE_AFTER_S};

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
    /// With --resume: also rerun failed members (Slurm sweeps: also cancelled ones and those
    /// whose job vanished).
    #[arg(long, requires = "resume")]
    retry_failed: bool,
    /// Where the members run: `local` worker processes (`--jobs N`), or Slurm job arrays.
    #[arg(long, value_enum, default_value_t = Executor::Local)]
    executor: Executor,
    /// Slurm: the partition to submit to (default: the cluster's default partition).
    #[arg(long, value_name = "P")]
    partition: Option<String>,
    /// Slurm: at most N array tasks of the sweep at a time (`--array=...%N`).
    #[arg(long, value_name = "N")]
    max_parallel: Option<usize>,
    /// Slurm: one more sbatch option for the array scripts, e.g.
    /// `--sbatch-arg=--time=02:00:00 --sbatch-arg=--mem=4G` (repeatable).
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    sbatch_args: Vec<String>,
    /// Slurm sweep ID: merge its finished shards into the database (idempotent).
    #[arg(long, value_name = "ID", conflicts_with_all = ["grid", "permute_methods", "datasets", "resume", "status", "cancel"])]
    collect: Option<i64>,
    /// Slurm sweep ID: show each member's state (queued, running, done, failed, cancelled).
    #[arg(long, value_name = "ID", conflicts_with_all = ["grid", "permute_methods", "datasets", "resume", "cancel"])]
    status: Option<i64>,
    /// Slurm sweep ID: cancel its jobs (`scancel`).
    #[arg(long, value_name = "ID", conflicts_with_all = ["grid", "permute_methods", "datasets", "resume"])]
    cancel: Option<i64>,
    /// Slurm: after submitting (or with --resume), poll until every member finished,
    /// collecting as they finish, then print the summary.
    #[arg(long)]
    wait: bool,
    #[command(flatten)]
    db: DbArg,
    /// Print one JSON object (the sweep and its members) on stdout.
    #[arg(long)]
    json: bool,
}

/// Where a sweep's members run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Executor {
    /// Worker processes on this machine (`--jobs N` at a time).
    Local,
    /// Slurm job arrays (`sbatch`); results come back with `--collect`.
    Slurm,
}

/// How often `--wait` asks Slurm.
const WAIT_POLL: std::time::Duration = std::time::Duration::from_secs(3);

/// Most concurrent worker processes `--jobs` may ask for: each holds open files and a
/// database connection, and far more than the machine's cores only slows every run down.
const MAX_JOBS: usize = 256;

/// Runs `sweep`.
pub fn run(args: SweepArgs) -> anyhow::Result<()> {
    if args.jobs == 0 {
        return Err(BadInput("--jobs: must be at least 1".into()).into());
    }
    if args.jobs > MAX_JOBS {
        return Err(BadInput(format!(
            "--jobs {}: at most {MAX_JOBS} concurrent workers",
            args.jobs
        ))
        .into());
    }
    let db_path = args.db.path();
    if let Some(id) = args.collect {
        return collect_command(&db_path, id, args.json);
    }
    if let Some(id) = args.status {
        return status_command(&db_path, id, args.json);
    }
    if let Some(id) = args.cancel {
        let mut store = Store::open_existing(&db_path)?;
        let jobs = slurm::cancel_sweep(&mut store, &SlurmCommands, id)?;
        eprintln!("sweep {id}: scancel {}", jobs.join(" "));
        return Ok(());
    }
    if let Some(id) = args.resume {
        let is_slurm = Store::open_existing(&db_path)?.slurm_sweep(id)?.is_some();
        if is_slurm {
            let mut store = Store::open_existing(&db_path)?;
            let submissions = slurm::resubmit(&mut store, &SlurmCommands, id, args.retry_failed)?;
            report_submissions(id, &submissions);
            return finish_slurm(&db_path, id, args.wait, args.json);
        }
    }
    if args.executor == Executor::Slurm && args.resume.is_none() {
        return submit_new(&args, &db_path);
    }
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

/// `--executor slurm` for a new sweep: expands and stores it, writes the member files and
/// the array scripts, submits them.
fn submit_new(args: &SweepArgs, db_path: &Path) -> anyhow::Result<()> {
    if args.max_parallel == Some(0) {
        return Err(BadInput("--max-parallel: must be at least 1".into()).into());
    }
    slurm::check_sbatch_args(&args.sbatch_args)?;
    let (sweep_id, jobs, spec) = new_sweep(args, db_path)?;
    let program = std::env::current_exe()?;
    let mut store = Store::open_existing(db_path)?;
    let folder = slurm::register_sweep(
        &mut store,
        sweep_id,
        &program,
        args.partition.clone(),
        args.max_parallel,
        args.sbatch_args.clone(),
    )?;
    write_member_files(&folder, sweep_id, &jobs, &spec.tags)?;
    let indices: Vec<usize> = jobs.iter().map(|job| job.member.member_index).collect();
    let submissions = slurm::submit_members(&mut store, &SlurmCommands, sweep_id, &indices)?;
    eprintln!(
        "sweep {sweep_id}: {} member(s), folder {}",
        indices.len(),
        folder.root.display()
    );
    report_submissions(sweep_id, &submissions);
    finish_slurm(db_path, sweep_id, args.wait, args.json)
}

fn report_submissions(sweep_id: i64, submissions: &[slamopt::store::slurm::SlurmSubmission]) {
    if submissions.is_empty() {
        eprintln!("sweep {sweep_id}: nothing to submit");
    }
    for submission in submissions {
        eprintln!(
            "  submitted job {} (attempt {}, --array={}, members {}..={}): {}",
            submission.job_id,
            submission.attempt,
            submission.array_spec,
            submission.member_indices.first().copied().unwrap_or(0),
            submission.member_indices.last().copied().unwrap_or(0),
            submission.script_path
        );
    }
}

/// After a submission: with `--wait`, polls until every member finished (collecting), then
/// prints the summary; otherwise says how to follow the sweep.
fn finish_slurm(db_path: &Path, sweep_id: i64, wait: bool, as_json: bool) -> anyhow::Result<()> {
    if !wait {
        eprintln!(
            "follow with `slamopt sweep --status {sweep_id}`; bring results in with \
             `slamopt sweep --collect {sweep_id}`"
        );
        if as_json {
            let store = Store::open_existing(db_path)?;
            let states = slurm::sweep_status(&store, &SlurmCommands, sweep_id)?;
            print_status_json(&store, sweep_id, &states)?;
        }
        return Ok(());
    }
    let mut last_line = String::new();
    loop {
        let mut store = Store::open_existing(db_path)?;
        let (_, states) = slurm::refresh(&mut store, &SlurmCommands, sweep_id)?;
        let line = phase_counts(&states);
        if line != last_line {
            eprintln!("  sweep {sweep_id}: {line}");
            last_line = line;
        }
        if states.iter().all(|s| s.phase.is_final()) {
            break;
        }
        std::thread::sleep(WAIT_POLL);
    }
    let store = Store::open_existing(db_path)?;
    summarize(&store, sweep_id, as_json)
}

/// `queued 3, running 2, done 5` of the members' states.
fn phase_counts(states: &[MemberState]) -> String {
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for state in states {
        *counts.entry(state.phase.as_str()).or_default() += 1;
    }
    counts
        .iter()
        .map(|(phase, n)| format!("{phase} {n}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `--collect ID`.
fn collect_command(db_path: &Path, sweep_id: i64, as_json: bool) -> anyhow::Result<()> {
    let mut store = Store::open_existing(db_path)?;
    let started = std::time::Instant::now();
    let report: CollectReport = shard::collect(&mut store, sweep_id)?;
    eprintln!(
        "sweep {sweep_id}: collected {} shard(s) in {:.2} s ({} already collected, {} unfinished)",
        report.collected,
        started.elapsed().as_secs_f64(),
        report.already,
        report.unfinished
    );
    if as_json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    summarize(&store, sweep_id, false)
}

/// `--status ID`.
fn status_command(db_path: &Path, sweep_id: i64, as_json: bool) -> anyhow::Result<()> {
    let store = Store::open_existing(db_path)?;
    let states = slurm::sweep_status(&store, &SlurmCommands, sweep_id)?;
    if as_json {
        return print_status_json(&store, sweep_id, &states);
    }
    let sweep = store.get_sweep(sweep_id)?;
    println!(
        "sweep {} ({}): {}; members {}",
        sweep.id,
        sweep.name,
        sweep.status.as_str(),
        phase_counts(&states)
    );
    let header: Vec<String> = [
        "member",
        "state",
        "attempt",
        "job",
        "node",
        "run",
        "collected",
        "detail",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rows: Vec<Vec<String>> = states
        .iter()
        .map(|s| {
            vec![
                s.member_index.to_string(),
                s.phase.as_str().to_string(),
                s.attempt.to_string(),
                s.job.clone().unwrap_or_else(|| "-".into()),
                s.node.clone().unwrap_or_else(|| "-".into()),
                s.run_id.map_or_else(|| "-".into(), |r| r.to_string()),
                if s.collected { "yes" } else { "no" }.to_string(),
                s.detail
                    .as_deref()
                    .map_or_else(String::new, |d| first_line(d).to_string()),
            ]
        })
        .collect();
    print_table(&header, &rows);
    Ok(())
}

fn print_status_json(store: &Store, sweep_id: i64, states: &[MemberState]) -> anyhow::Result<()> {
    let sweep = store.get_sweep(sweep_id)?;
    let submissions = store.slurm_submissions(sweep_id)?;
    println!(
        "{}",
        json!({
            "id": sweep.id,
            "name": sweep.name,
            "status": sweep.status.as_str(),
            "executor": "slurm",
            "submissions": submissions,
            "members": states,
        })
    );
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
    let mut base = match &args.config {
        Some(path) => ExperimentConfig::from_file(path)?,
        None => ExperimentConfig::default(),
    };
    let grid = args
        .grid
        .as_deref()
        .map(parse_grid)
        .transpose()?
        .unwrap_or_default();
    let permute_methods = args
        .permute_methods
        .as_deref()
        .map(parse_permute_tasks)
        .transpose()?
        .unwrap_or_default();
    if let Some(sensor) = args.sensor {
        base.sensor = sensor.choice();
    }
    // The datasets, each checked and resolved (default dataset generated when needed).
    let datasets: Vec<PathBuf> = if args.datasets.is_empty() {
        let resolved = resolve_config(args.config.as_deref(), None, None, None, None)?;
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
    let plan = plan_sweep(&SweepRequest {
        seed: args.seed.unwrap_or(base.seed),
        base,
        grid,
        permute_methods,
        datasets,
        repeats: args.repeats,
        vary_seed: args.vary_seed,
        tags: args.tag.clone(),
        name: args.name.clone(),
        source_name: "--grid".into(),
    })?;
    let mut store = Store::open(db_path)?;
    let stale = store.mark_stale_runs(DEFAULT_STALE_AFTER_S)?;
    if !stale.is_empty() {
        eprintln!("marked stale (worker gone): runs {stale:?}");
    }
    let stored = store_sweep(&mut store, &plan)?;
    Ok((stored.sweep_id, stored.jobs, stored.spec))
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
    let resumed = resume_sweep(&store, sweep_id, retry_failed)?;
    if resumed.still_running > 0 {
        eprintln!(
            "{} member(s) still running in another process: left alone",
            resumed.still_running
        );
    }
    let sweep = resumed.sweep;
    Ok((sweep.sweep_id, sweep.jobs, sweep.spec))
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
