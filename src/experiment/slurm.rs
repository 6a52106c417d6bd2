//! The Slurm executor of sweeps: a sweep's members run as Slurm job arrays instead of local
//! worker processes. slamopt schedules nothing itself: it writes job-array scripts under the
//! sweep's folder (`#SBATCH --array=0-K%N`, chunked into several arrays when the sweep exceeds
//! the cluster's `MaxArraySize`), submits them with `sbatch`, records the job ids, and reads
//! member states back from `squeue`, `scontrol` and `sacct`; `scancel` cancels.
//!
//! Each array task runs `slamopt sweep-member --db DB --folder DIR --sweep ID --attempt A
//! --index I`, which writes its result into its own shard ([`super::shard`]);
//! [`super::shard::collect`] merges finished shards into the database.
//!
//! The Slurm commands sit behind the [`Cluster`] trait ([`SlurmCommands`] runs the real ones),
//! so chunking, scripts, parsing and member states are unit-tested without a cluster.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::Serialize;

use super::shard::{self, read_shard_result, ShardError, SweepFolder};
use crate::store::slurm::{SlurmSubmission, SlurmSweepRecord};
use crate::store::{RunStatus, Store, StoreError, SweepStatus};

/// Slurm's `MaxArraySize` when `scontrol show config` does not say (Slurm's default).
pub const DEFAULT_MAX_ARRAY_SIZE: usize = 1001;

/// Errors of the Slurm executor.
#[derive(Debug, thiserror::Error)]
pub enum SlurmError {
    /// A Slurm command could not be started or failed.
    #[error("{command}: {reason}")]
    Command {
        /// The command line (program and the arguments that matter).
        command: String,
        /// Why (stderr, or the start error).
        reason: String,
    },
    /// A Slurm command's output is not what it should be.
    #[error("{command}: unexpected output: {output}")]
    Parse {
        /// The command.
        command: String,
        /// The output.
        output: String,
    },
    /// The store refused a read or write.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A shard or member file could not be read or written.
    #[error(transparent)]
    Shard(#[from] ShardError),
    /// A file of the sweep folder could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The sweep was not submitted through the Slurm executor.
    #[error("sweep {0} was not run by the Slurm executor (it has no Slurm submission)")]
    NotSlurm(i64),
    /// An option is not valid.
    #[error("{field}: {reason}")]
    Invalid {
        /// The option.
        field: String,
        /// Why.
        reason: String,
    },
}

impl SlurmError {
    /// Whether the error is caused by bad input (exit status 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            SlurmError::Store(e) => e.is_bad_input(),
            SlurmError::Shard(e) => e.is_bad_input(),
            SlurmError::NotSlurm(_) | SlurmError::Invalid { .. } => true,
            _ => false,
        }
    }
}

/// What Slurm says about one array task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SchedulerState {
    /// Waiting (pending, held, requeued, suspended).
    Queued,
    /// Running (or completing).
    Running,
    /// Ended with exit status 0.
    Completed,
    /// Ended badly (failed, timeout, out of memory, node failure, preempted).
    Failed,
    /// Cancelled (`scancel`, or by an administrator).
    Cancelled,
}

impl SchedulerState {
    /// The state of a Slurm state name (`PENDING`, `CANCELLED by 0`, `OUT_OF_MEMORY`, ...);
    /// `None` for a name Slurm does not use.
    pub fn from_slurm(name: &str) -> Option<SchedulerState> {
        let word = name
            .split_whitespace()
            .next()
            .unwrap_or("")
            .trim_end_matches('+');
        Some(match word {
            "PENDING" | "REQUEUED" | "REQUEUE_HOLD" | "REQUEUE_FED" | "SUSPENDED" | "RESIZING"
            | "CONFIGURING" | "SIGNALING" | "STOPPED" | "RESV_DEL_HOLD" | "SPECIAL_EXIT" => {
                SchedulerState::Queued
            }
            "RUNNING" | "COMPLETING" | "STAGE_OUT" => SchedulerState::Running,
            "COMPLETED" => SchedulerState::Completed,
            "FAILED" | "TIMEOUT" | "OUT_OF_MEMORY" | "NODE_FAIL" | "BOOT_FAIL" | "DEADLINE"
            | "PREEMPTED" | "REVOKED" => SchedulerState::Failed,
            "CANCELLED" => SchedulerState::Cancelled,
            _ => return None,
        })
    }
}

/// One array task as Slurm reports it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct TaskState {
    /// The array job id.
    pub array_job_id: String,
    /// The array task id.
    pub task_id: usize,
    /// Its state.
    pub state: SchedulerState,
    /// Slurm's own state name (`PENDING`, `TIMEOUT`).
    pub slurm_state: String,
    /// The node it runs or ran on.
    pub node: Option<String>,
}

/// The Slurm commands slamopt uses. [`SlurmCommands`] runs the real ones; tests use a fake.
pub trait Cluster {
    /// The cluster's `MaxArraySize` (array task ids are below it).
    fn max_array_size(&self) -> Result<usize, SlurmError>;
    /// Submits `script` with extra command-line arguments; returns the job id.
    fn submit(&self, script: &Path, extra_args: &[String]) -> Result<String, SlurmError>;
    /// The states of the array tasks of these array jobs that Slurm still knows.
    fn task_states(&self, job_ids: &[String]) -> Result<Vec<TaskState>, SlurmError>;
    /// Cancels these jobs (every task of each array).
    fn cancel(&self, job_ids: &[String]) -> Result<(), SlurmError>;
}

/// The real Slurm commands (`sbatch`, `squeue`, `scontrol`, `sacct`, `scancel` on `PATH`).
#[derive(Clone, Copy, Debug, Default)]
pub struct SlurmCommands;

/// Runs a command; its stdout, or an error with its stderr.
fn run_command(program: &str, args: &[String]) -> Result<String, SlurmError> {
    let line = format!("{program} {}", args.join(" "));
    let output = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| SlurmError::Command {
            command: line.clone(),
            reason: if e.kind() == std::io::ErrorKind::NotFound {
                format!("{program} not found (is this a Slurm login node?)")
            } else {
                e.to_string()
            },
        })?;
    if !output.status.success() {
        return Err(SlurmError::Command {
            command: line,
            reason: format!(
                "{}: {}",
                output.status,
                String::from_utf8_lossy(&output.stderr).trim()
            ),
        });
    }
    Ok(String::from_utf8_lossy(&output.stdout).into_owned())
}

impl Cluster for SlurmCommands {
    fn max_array_size(&self) -> Result<usize, SlurmError> {
        let output = run_command("scontrol", &["show".into(), "config".into()])?;
        Ok(parse_max_array_size(&output).unwrap_or(DEFAULT_MAX_ARRAY_SIZE))
    }

    fn submit(&self, script: &Path, extra_args: &[String]) -> Result<String, SlurmError> {
        let mut args = vec!["--parsable".to_string()];
        args.extend(extra_args.iter().cloned());
        args.push(script.display().to_string());
        let output = run_command("sbatch", &args)?;
        parse_sbatch_job_id(&output).ok_or_else(|| SlurmError::Parse {
            command: "sbatch --parsable".into(),
            output: output.trim().to_string(),
        })
    }

    fn task_states(&self, job_ids: &[String]) -> Result<Vec<TaskState>, SlurmError> {
        if job_ids.is_empty() {
            return Ok(Vec::new());
        }
        let mut known: BTreeMap<(String, usize), TaskState> = BTreeMap::new();
        // Queued and running tasks; squeue fails as a whole when one id is already purged,
        // which the per-job queries below then cover.
        let squeue_args = vec![
            "-h".to_string(),
            "-r".into(),
            "-j".into(),
            job_ids.join(","),
            "-o".into(),
            "%F|%K|%T|%N".into(),
        ];
        if let Ok(output) = run_command("squeue", &squeue_args) {
            for task in parse_squeue(&output) {
                known.insert((task.array_job_id.clone(), task.task_id), task);
            }
        }
        // Finished tasks: scontrol while the controller remembers them (MinJobAge), else the
        // accounting database.
        for job_id in job_ids {
            let tasks = match run_command(
                "scontrol",
                &["-o".into(), "show".into(), "job".into(), job_id.clone()],
            ) {
                Ok(output) => parse_scontrol_jobs(&output),
                Err(_) => run_command(
                    "sacct",
                    &[
                        "-n".into(),
                        "-P".into(),
                        "-X".into(),
                        "-j".into(),
                        job_id.clone(),
                        "-o".into(),
                        "JobID,State,NodeList".into(),
                    ],
                )
                .map(|output| parse_sacct(&output))
                .unwrap_or_default(),
            };
            for task in tasks {
                known
                    .entry((task.array_job_id.clone(), task.task_id))
                    .or_insert(task);
            }
        }
        Ok(known.into_values().collect())
    }

    fn cancel(&self, job_ids: &[String]) -> Result<(), SlurmError> {
        if job_ids.is_empty() {
            return Ok(());
        }
        run_command("scancel", job_ids).map(|_| ())
    }
}

/// `MaxArraySize` of `scontrol show config` output.
pub fn parse_max_array_size(output: &str) -> Option<usize> {
    output.lines().find_map(|line| {
        let (key, value) = line.split_once('=')?;
        (key.trim() == "MaxArraySize")
            .then(|| value.trim().parse().ok())
            .flatten()
    })
}

/// The job id of `sbatch --parsable` output (`123` or `123;cluster`).
pub fn parse_sbatch_job_id(output: &str) -> Option<String> {
    let line = output.lines().map(str::trim).rfind(|l| !l.is_empty())?;
    let id = line.split(';').next()?.trim();
    (!id.is_empty() && id.chars().all(|c| c.is_ascii_digit())).then(|| id.to_string())
}

/// Task ids of an array index expression: `3`, `0-4`, `1,3-5`, `[2-9%2]`, `0-8:2`.
pub fn expand_task_ids(spec: &str) -> Vec<usize> {
    let spec = spec.trim().trim_start_matches('[').trim_end_matches(']');
    let spec = spec.split('%').next().unwrap_or("");
    let mut ids = Vec::new();
    for part in spec.split(',').filter(|p| !p.is_empty()) {
        let (range, step) = match part.split_once(':') {
            Some((range, step)) => (range, step.parse::<usize>().unwrap_or(1).max(1)),
            None => (part, 1),
        };
        match range.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    ids.extend((a..=b).step_by(step));
                }
            }
            None => {
                if let Ok(id) = range.parse() {
                    ids.push(id);
                }
            }
        }
    }
    ids
}

fn node_of(text: &str) -> Option<String> {
    let text = text.trim();
    (!text.is_empty() && text != "(null)" && text != "None assigned").then(|| text.to_string())
}

/// Tasks of `squeue -h -r -o '%F|%K|%T|%N'` output (array job id, task id, state, node).
pub fn parse_squeue(output: &str) -> Vec<TaskState> {
    output
        .lines()
        .filter_map(|line| {
            let fields: Vec<&str> = line.trim().split('|').collect();
            let [job, tasks, state, node] = fields[..] else {
                return None;
            };
            let scheduler = SchedulerState::from_slurm(state)?;
            Some(
                expand_task_ids(tasks)
                    .into_iter()
                    .map(|task_id| TaskState {
                        array_job_id: job.trim().to_string(),
                        task_id,
                        state: scheduler,
                        slurm_state: state.trim().to_string(),
                        node: node_of(node),
                    })
                    .collect::<Vec<_>>(),
            )
        })
        .flatten()
        .collect()
}

/// Tasks of `scontrol -o show job ID` output (one job record per line; `ArrayJobId`,
/// `ArrayTaskId` — a single id or the pending rest `3-5%2` —, `JobState`, `NodeList`).
pub fn parse_scontrol_jobs(output: &str) -> Vec<TaskState> {
    let mut tasks = Vec::new();
    for line in output.lines() {
        let fields: HashMap<&str, &str> = line
            .split_whitespace()
            .filter_map(|token| token.split_once('='))
            .collect();
        let (Some(job), Some(ids), Some(state)) = (
            fields.get("ArrayJobId"),
            fields.get("ArrayTaskId"),
            fields.get("JobState"),
        ) else {
            continue;
        };
        let Some(scheduler) = SchedulerState::from_slurm(state) else {
            continue;
        };
        for task_id in expand_task_ids(ids) {
            tasks.push(TaskState {
                array_job_id: job.to_string(),
                task_id,
                state: scheduler,
                slurm_state: state.to_string(),
                node: fields.get("NodeList").and_then(|n| node_of(n)),
            });
        }
    }
    tasks
}

/// Tasks of `sacct -n -P -X -o JobID,State,NodeList` output (`123_4|COMPLETED|node`,
/// `123_[5-9%2]|PENDING|None assigned`).
pub fn parse_sacct(output: &str) -> Vec<TaskState> {
    output
        .lines()
        .filter_map(|line| {
            let fields: Vec<&str> = line.trim().split('|').collect();
            let [job, state, node] = fields[..] else {
                return None;
            };
            let (array_job, tasks) = job.split_once('_')?;
            let scheduler = SchedulerState::from_slurm(state)?;
            Some(
                expand_task_ids(tasks)
                    .into_iter()
                    .map(|task_id| TaskState {
                        array_job_id: array_job.to_string(),
                        task_id,
                        state: scheduler,
                        slurm_state: state.split_whitespace().next().unwrap_or("").to_string(),
                        node: node_of(node),
                    })
                    .collect::<Vec<_>>(),
            )
        })
        .flatten()
        .collect()
}

/// One job array of a submission: array task `t` runs member `offset + t`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ArrayChunk {
    /// The member index of array task 0.
    pub offset: usize,
    /// The member indices it runs, ascending.
    pub members: Vec<usize>,
}

impl ArrayChunk {
    /// The `--array` value: the task ids as ranges (`0-999`, `1,4-6`), then `%N` for at most
    /// `max_parallel` tasks at a time.
    pub fn array_spec(&self, max_parallel: Option<usize>) -> String {
        let mut parts = Vec::new();
        let mut iter = self.members.iter().map(|m| m - self.offset).peekable();
        while let Some(start) = iter.next() {
            let mut end = start;
            while iter.peek() == Some(&(end + 1)) {
                end += 1;
                iter.next();
            }
            parts.push(if end == start {
                start.to_string()
            } else {
                format!("{start}-{end}")
            });
        }
        let mut spec = parts.join(",");
        if let Some(n) = max_parallel {
            spec.push_str(&format!("%{n}"));
        }
        spec
    }
}

/// Splits member indices into job arrays whose task ids stay below `max_array_size`
/// (Slurm's `MaxArraySize`: the largest task id is `MaxArraySize - 1`). Indices are sorted and
/// deduplicated; each chunk starts at its first member.
pub fn chunk_members(indices: &[usize], max_array_size: usize) -> Vec<ArrayChunk> {
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    let largest_task_id = max_array_size.max(1) - 1;
    let mut chunks: Vec<ArrayChunk> = Vec::new();
    for index in sorted {
        match chunks.last_mut() {
            Some(chunk) if index - chunk.offset <= largest_task_id => chunk.members.push(index),
            _ => chunks.push(ArrayChunk {
                offset: index,
                members: vec![index],
            }),
        }
    }
    chunks
}

/// `text` quoted for a POSIX shell.
pub fn shell_quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

/// What an array script needs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScriptSpec<'a> {
    /// The slamopt binary (absolute).
    pub program: &'a Path,
    /// The database (absolute; the members never write it, they find the sweep folder by it).
    pub db_path: &'a Path,
    /// The sweep.
    pub sweep_id: i64,
    /// The attempt the members run as.
    pub attempt: usize,
    /// The chunk.
    pub chunk: &'a ArrayChunk,
    /// `%N` of the array.
    pub max_parallel: Option<usize>,
    /// `--partition`.
    pub partition: Option<&'a str>,
    /// Extra `#SBATCH` arguments.
    pub sbatch_args: &'a [String],
    /// The sweep folder (working directory; logs in `logs/`).
    pub folder: &'a SweepFolder,
}

/// The job-array script of one chunk.
pub fn array_script(spec: &ScriptSpec<'_>) -> String {
    let mut text = String::from("#!/bin/sh\n");
    let mut directive = |arg: String| text.push_str(&format!("#SBATCH {arg}\n"));
    directive(format!("--job-name=slamopt-sweep-{}", spec.sweep_id));
    directive(format!(
        "--array={}",
        spec.chunk.array_spec(spec.max_parallel)
    ));
    directive(format!("--chdir={}", spec.folder.root.display()));
    directive(format!(
        "--output={}",
        spec.folder.logs_dir().join("%A_%a.out").display()
    ));
    if let Some(partition) = spec.partition {
        directive(format!("--partition={partition}"));
    }
    for arg in spec.sbatch_args {
        directive(arg.clone());
    }
    text.push_str(&format!(
        "# slamopt sweep {}, attempt {}: array task t runs member {} + t.\n",
        spec.sweep_id, spec.attempt, spec.chunk.offset
    ));
    text.push_str(&format!(
        "exec {} sweep-member --db {} --folder {} --sweep {} --attempt {} --index \"$(( {} + SLURM_ARRAY_TASK_ID ))\"\n",
        shell_quote(&spec.program.display().to_string()),
        shell_quote(&spec.db_path.display().to_string()),
        shell_quote(&spec.folder.root.display().to_string()),
        spec.sweep_id,
        spec.attempt,
        spec.chunk.offset
    ));
    text
}

/// Checks `--sbatch-arg` values: each an option (`--time=02:00:00`), on one line.
pub fn check_sbatch_args(args: &[String]) -> Result<(), SlurmError> {
    for arg in args {
        if !arg.starts_with('-') || arg.contains('\n') || arg.contains('\r') {
            return Err(SlurmError::Invalid {
                field: "--sbatch-arg".into(),
                reason: format!(
                    "'{arg}' is not one sbatch option (write e.g. --sbatch-arg=--time=02:00:00)"
                ),
            });
        }
    }
    Ok(())
}

/// Submits members `indices` of Slurm sweep `sweep_id` as the next attempt: chunks them by the
/// cluster's `MaxArraySize`, writes each chunk's script into the sweep folder's `slurm/`,
/// submits it (with `--max-parallel`, each chunk waits for the previous one, so the throttle
/// holds across chunks), records the submissions and marks the sweep `running`.
pub fn submit_members(
    store: &mut Store,
    cluster: &dyn Cluster,
    sweep_id: i64,
    indices: &[usize],
) -> Result<Vec<SlurmSubmission>, SlurmError> {
    let record = store
        .slurm_sweep(sweep_id)?
        .ok_or(SlurmError::NotSlurm(sweep_id))?;
    check_sbatch_args(&record.sbatch_args)?;
    if indices.is_empty() {
        return Ok(Vec::new());
    }
    let folder = SweepFolder {
        root: PathBuf::from(&record.folder),
    };
    let scripts = folder.scripts_dir();
    for dir in [&scripts, &folder.logs_dir()] {
        std::fs::create_dir_all(dir).map_err(|source| SlurmError::Io {
            path: dir.clone(),
            source,
        })?;
    }
    let attempt = store
        .slurm_submissions(sweep_id)?
        .iter()
        .map(|s| s.attempt)
        .max()
        .unwrap_or(0)
        + 1;
    let chunks = chunk_members(indices, cluster.max_array_size()?);
    let db_path = std::fs::canonicalize(store.path()).unwrap_or_else(|_| store.path().into());
    let program = PathBuf::from(&record.program);
    let mut submissions = Vec::new();
    let mut previous: Option<String> = None;
    for (number, chunk) in chunks.iter().enumerate() {
        let script = array_script(&ScriptSpec {
            program: &program,
            db_path: &db_path,
            sweep_id,
            attempt,
            chunk,
            max_parallel: record.max_parallel,
            partition: record.partition.as_deref(),
            sbatch_args: &record.sbatch_args,
            folder: &folder,
        });
        let path = scripts.join(format!("attempt-{attempt}-array-{number}.sbatch"));
        std::fs::write(&path, script).map_err(|source| SlurmError::Io {
            path: path.clone(),
            source,
        })?;
        let extra: Vec<String> = match (&previous, record.max_parallel) {
            (Some(job), Some(_)) => vec![format!("--dependency=afterany:{job}")],
            _ => Vec::new(),
        };
        let job_id = cluster.submit(&path, &extra)?;
        let submission = SlurmSubmission {
            sweep_id,
            attempt,
            job_id: job_id.clone(),
            index_offset: chunk.offset,
            array_spec: chunk.array_spec(record.max_parallel),
            member_indices: chunk.members.clone(),
            script_path: path.display().to_string(),
        };
        store.insert_slurm_submission(&submission)?;
        submissions.push(submission);
        previous = Some(job_id);
    }
    store.set_sweep_status(sweep_id, SweepStatus::Running)?;
    Ok(submissions)
}

/// Records a new sweep as a Slurm sweep (its folder beside the database, the binary the tasks
/// run, the options). Returns the sweep folder.
pub fn register_sweep(
    store: &mut Store,
    sweep_id: i64,
    program: &Path,
    partition: Option<String>,
    max_parallel: Option<usize>,
    sbatch_args: Vec<String>,
) -> Result<SweepFolder, SlurmError> {
    check_sbatch_args(&sbatch_args)?;
    if max_parallel == Some(0) {
        return Err(SlurmError::Invalid {
            field: "--max-parallel".into(),
            reason: "must be at least 1".into(),
        });
    }
    let db_path = std::fs::canonicalize(store.path()).unwrap_or_else(|_| store.path().into());
    let folder = SweepFolder::create_beside_db(&db_path, sweep_id)?;
    store.set_slurm_sweep(&SlurmSweepRecord {
        sweep_id,
        folder: folder.root.display().to_string(),
        program: program.display().to_string(),
        partition,
        max_parallel,
        sbatch_args,
    })?;
    Ok(folder)
}

/// The state of a member of a Slurm sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum MemberPhase {
    /// Not submitted yet, or waiting in the queue.
    Queued,
    /// Running on a node.
    Running,
    /// Finished; tracking covered the sequence.
    Done,
    /// Finished with tracking lost.
    Lost,
    /// Failed (the run's error, or the job's end without a shard).
    Failed,
    /// Cancelled.
    Cancelled,
    /// Slurm no longer knows the job and it left no shard.
    Unknown,
}

impl MemberPhase {
    /// The printed name.
    pub fn as_str(&self) -> &'static str {
        match self {
            MemberPhase::Queued => "queued",
            MemberPhase::Running => "running",
            MemberPhase::Done => "done",
            MemberPhase::Lost => "lost",
            MemberPhase::Failed => "failed",
            MemberPhase::Cancelled => "cancelled",
            MemberPhase::Unknown => "unknown",
        }
    }

    /// Whether the member will not change any more (until resubmitted).
    pub fn is_final(&self) -> bool {
        !matches!(self, MemberPhase::Queued | MemberPhase::Running)
    }

    /// Whether `--retry-failed` resubmits a member in this state.
    pub fn is_retryable(&self) -> bool {
        matches!(
            self,
            MemberPhase::Failed | MemberPhase::Cancelled | MemberPhase::Unknown
        )
    }

    fn of_run(status: RunStatus) -> MemberPhase {
        match status {
            RunStatus::Queued => MemberPhase::Queued,
            RunStatus::Running => MemberPhase::Running,
            RunStatus::Done => MemberPhase::Done,
            RunStatus::Lost => MemberPhase::Lost,
            RunStatus::Failed | RunStatus::Stale => MemberPhase::Failed,
            RunStatus::Cancelled => MemberPhase::Cancelled,
        }
    }
}

/// One member of a Slurm sweep: the database's state joined with its shard and Slurm's.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MemberState {
    /// Position in the expansion.
    pub member_index: usize,
    /// The member's row id.
    pub member_id: i64,
    /// Its state.
    pub phase: MemberPhase,
    /// Its latest attempt (0: never submitted).
    pub attempt: usize,
    /// The array task (`123_4`) of that attempt.
    pub job: Option<String>,
    /// The node it ran or runs on.
    pub node: Option<String>,
    /// Its run in the database (once collected).
    pub run_id: Option<i64>,
    /// Whether the latest attempt's shard is in the database.
    pub collected: bool,
    /// The error text, or what Slurm says.
    pub detail: Option<String>,
}

/// The state of every member of Slurm sweep `sweep_id`, in expansion order: collected
/// attempts from the database, finished but uncollected ones from their shard, the rest from
/// Slurm (`squeue`, `scontrol`, `sacct`). Reads only; [`refresh`] also collects.
pub fn sweep_status(
    store: &Store,
    cluster: &dyn Cluster,
    sweep_id: i64,
) -> Result<Vec<MemberState>, SlurmError> {
    let record = store
        .slurm_sweep(sweep_id)?
        .ok_or(SlurmError::NotSlurm(sweep_id))?;
    let folder = SweepFolder {
        root: PathBuf::from(&record.folder),
    };
    let members = store.sweep_members(sweep_id)?;
    let submissions = store.slurm_submissions(sweep_id)?;
    // The latest submission of each member.
    let mut latest: HashMap<usize, &SlurmSubmission> = HashMap::new();
    for submission in &submissions {
        for &index in &submission.member_indices {
            latest.insert(index, submission);
        }
    }
    let collected: HashMap<(usize, usize), _> = store
        .collected_shards(sweep_id)?
        .into_iter()
        .map(|c| ((c.key.member_index, c.key.attempt), c))
        .collect();
    // Ask Slurm only about members without a result.
    let mut asked: Vec<String> = Vec::new();
    let mut states: Vec<MemberState> = Vec::with_capacity(members.len());
    let mut pending_slurm: Vec<usize> = Vec::new();
    for member in &members {
        let mut state = MemberState {
            member_index: member.member_index,
            member_id: member.id,
            phase: MemberPhase::Queued,
            attempt: 0,
            job: None,
            node: None,
            run_id: member.run_id,
            collected: false,
            detail: None,
        };
        let Some(submission) = latest.get(&member.member_index) else {
            state.detail = Some("not submitted".into());
            states.push(state);
            continue;
        };
        state.attempt = submission.attempt;
        let task = member.member_index - submission.index_offset;
        state.job = Some(format!("{}_{task}", submission.job_id));
        if let Some(shard) = collected.get(&(member.member_index, submission.attempt)) {
            state.phase = MemberPhase::of_run(shard.status);
            state.collected = true;
            state.run_id = shard.run_id.or(member.run_id);
            state.node = shard.placement.node.clone();
            state.detail = shard.error.clone();
        } else if let Some(result) =
            read_shard_result(&folder.shard_dir(member.member_index, submission.attempt))?
        {
            state.phase = MemberPhase::of_run(result.status);
            state.node = result.placement.node.clone();
            state.detail = result.error.clone();
        } else {
            if !asked.contains(&submission.job_id) {
                asked.push(submission.job_id.clone());
            }
            pending_slurm.push(states.len());
        }
        states.push(state);
    }
    if !pending_slurm.is_empty() {
        let tasks: HashMap<String, TaskState> = cluster
            .task_states(&asked)?
            .into_iter()
            .map(|t| (format!("{}_{}", t.array_job_id, t.task_id), t))
            .collect();
        for position in pending_slurm {
            let state = &mut states[position];
            let job = state.job.clone().unwrap_or_default();
            let log = log_path_of(&folder, &job);
            match tasks.get(&job) {
                Some(task) => {
                    state.node = task.node.clone();
                    state.phase = match task.state {
                        SchedulerState::Queued => MemberPhase::Queued,
                        SchedulerState::Running => MemberPhase::Running,
                        SchedulerState::Cancelled => MemberPhase::Cancelled,
                        SchedulerState::Completed | SchedulerState::Failed => {
                            // The shard is written before the task ends: a finished task
                            // without one failed outside the run (binary, file system).
                            MemberPhase::Failed
                        }
                    };
                    if matches!(
                        task.state,
                        SchedulerState::Completed | SchedulerState::Failed
                    ) {
                        state.detail = Some(format!(
                            "job {job} ended {} without writing its shard; see {}",
                            task.slurm_state,
                            log.display()
                        ));
                    } else if task.state == SchedulerState::Cancelled {
                        state.detail = Some(format!("job {job} {}", task.slurm_state));
                    }
                }
                None => {
                    state.phase = MemberPhase::Unknown;
                    state.detail = Some(format!(
                        "Slurm no longer knows job {job} and it left no shard; see {}",
                        log.display()
                    ));
                }
            }
        }
    }
    Ok(states)
}

/// The progress file (`progress.jsonl`) the worker of `member_index`'s attempt `attempt`
/// appends to while it runs, in Slurm sweep folder `folder` (on the file system the cluster
/// shares, the TUI reads it live).
pub fn member_progress_path(folder: &Path, member_index: usize, attempt: usize) -> PathBuf {
    SweepFolder {
        root: folder.to_path_buf(),
    }
    .shard_dir(member_index, attempt)
    .join(super::shard::MEMBER_RUN_DIR)
    .join(super::worker::PROGRESS_FILE)
}

/// The log file of array task `job` (`123_4`).
fn log_path_of(folder: &SweepFolder, job: &str) -> PathBuf {
    folder.logs_dir().join(format!("{job}.out"))
}

/// What the TUI calls on a timer: collects the finished shards of `sweep_id`, then returns the
/// members' states (see [`sweep_status`]).
pub fn refresh(
    store: &mut Store,
    cluster: &dyn Cluster,
    sweep_id: i64,
) -> Result<(shard::CollectReport, Vec<MemberState>), SlurmError> {
    let report = shard::collect(store, sweep_id)?;
    let states = sweep_status(store, cluster, sweep_id)?;
    Ok((report, states))
}

/// Cancels every job of Slurm sweep `sweep_id` (`scancel`) and marks the sweep `interrupted`
/// (`--resume ID --retry-failed` resubmits the cancelled members). Returns the job ids.
pub fn cancel_sweep(
    store: &mut Store,
    cluster: &dyn Cluster,
    sweep_id: i64,
) -> Result<Vec<String>, SlurmError> {
    store
        .slurm_sweep(sweep_id)?
        .ok_or(SlurmError::NotSlurm(sweep_id))?;
    let mut jobs: Vec<String> = store
        .slurm_submissions(sweep_id)?
        .into_iter()
        .map(|s| s.job_id)
        .collect();
    jobs.dedup();
    cluster.cancel(&jobs)?;
    store.set_sweep_status(sweep_id, SweepStatus::Interrupted)?;
    Ok(jobs)
}

/// Collects, then resubmits the members of Slurm sweep `sweep_id` that need it: never
/// submitted ones, and with `retry_failed` failed, cancelled and unknown ones (as a new
/// attempt). Members queued, running or finished are left alone. Returns the submissions.
pub fn resubmit(
    store: &mut Store,
    cluster: &dyn Cluster,
    sweep_id: i64,
    retry_failed: bool,
) -> Result<Vec<SlurmSubmission>, SlurmError> {
    let (_, states) = refresh(store, cluster, sweep_id)?;
    let indices: Vec<usize> = states
        .iter()
        .filter(|s| s.attempt == 0 || (retry_failed && s.phase.is_retryable()))
        .map(|s| s.member_index)
        .collect();
    submit_members(store, cluster, sweep_id, &indices)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn five_thousand_members_chunk_below_max_array_size() {
        let indices: Vec<usize> = (0..5000).collect();
        let chunks = chunk_members(&indices, 1001);
        assert_eq!(chunks.len(), 5);
        let offsets: Vec<usize> = chunks.iter().map(|c| c.offset).collect();
        assert_eq!(offsets, vec![0, 1001, 2002, 3003, 4004]);
        let mut covered = Vec::new();
        for chunk in &chunks {
            assert!(chunk.members.iter().all(|m| m - chunk.offset <= 1000));
            covered.extend(chunk.members.iter().copied());
        }
        assert_eq!(covered, indices);
        assert_eq!(chunks[0].array_spec(Some(8)), "0-1000%8");
        assert_eq!(chunks[4].array_spec(None), "0-995");
        // A small cluster limit.
        let small = chunk_members(&(0..10).collect::<Vec<_>>(), 4);
        assert_eq!(
            small.iter().map(|c| c.array_spec(None)).collect::<Vec<_>>(),
            vec!["0-3", "0-3", "0-1"]
        );
    }

    #[test]
    fn retry_sets_become_ranges_relative_to_their_offset() {
        let chunks = chunk_members(&[7, 3, 4, 5, 9, 3], 1001);
        assert_eq!(chunks.len(), 1);
        assert_eq!(chunks[0].offset, 3);
        assert_eq!(chunks[0].members, vec![3, 4, 5, 7, 9]);
        assert_eq!(chunks[0].array_spec(Some(2)), "0-2,4,6%2");
        // Sparse indices far apart start new chunks at the first member beyond the limit.
        let chunks = chunk_members(&[0, 5, 1500, 1501, 4000], 1001);
        let specs: Vec<(usize, String)> = chunks
            .iter()
            .map(|c| (c.offset, c.array_spec(None)))
            .collect();
        assert_eq!(
            specs,
            vec![
                (0, "0,5".to_string()),
                (1500, "0-1".to_string()),
                (4000, "0".to_string())
            ]
        );
        assert!(chunk_members(&[], 1001).is_empty());
    }

    #[test]
    fn script_runs_sweep_member_with_the_absolute_binary() {
        let folder = SweepFolder {
            root: PathBuf::from("/shared/db/sweeps/7"),
        };
        let chunk = ArrayChunk {
            offset: 1001,
            members: (1001..2002).collect(),
        };
        let args = vec!["--time=01:00:00".to_string(), "--mem=4G".to_string()];
        let text = array_script(&ScriptSpec {
            program: Path::new("/opt/slam opt/slamopt"),
            db_path: Path::new("/shared/db/it's.sqlite"),
            sweep_id: 7,
            attempt: 2,
            chunk: &chunk,
            max_parallel: Some(16),
            partition: Some("gpu"),
            sbatch_args: &args,
            folder: &folder,
        });
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "#!/bin/sh");
        assert!(lines.contains(&"#SBATCH --array=0-1000%16"), "{text}");
        assert!(lines.contains(&"#SBATCH --partition=gpu"));
        assert!(lines.contains(&"#SBATCH --time=01:00:00"));
        assert!(lines.contains(&"#SBATCH --mem=4G"));
        assert!(lines.contains(&"#SBATCH --output=/shared/db/sweeps/7/logs/%A_%a.out"));
        assert!(lines.contains(&"#SBATCH --chdir=/shared/db/sweeps/7"));
        let last = lines.last().copied().unwrap_or("");
        assert_eq!(
            last,
            "exec '/opt/slam opt/slamopt' sweep-member --db '/shared/db/it'\\''s.sqlite' \
             --folder '/shared/db/sweeps/7' --sweep 7 --attempt 2 --index \"$(( 1001 + SLURM_ARRAY_TASK_ID ))\""
        );
        // Every #SBATCH line comes before the first command (sbatch stops reading there).
        let first_command = lines
            .iter()
            .position(|l| !l.starts_with('#'))
            .unwrap_or(lines.len());
        assert!(lines[first_command..]
            .iter()
            .all(|l| !l.starts_with("#SBATCH")));
        assert!(check_sbatch_args(&args).is_ok());
        assert!(check_sbatch_args(&["time=1".to_string()]).is_err());
        assert!(check_sbatch_args(&["--a\n#SBATCH --b".to_string()]).is_err());
    }

    #[test]
    fn slurm_outputs_parse() {
        let config = "Configuration data as of 2026-12-13T17:00:00\nMaxArraySize            = 1001\nMaxJobCount = 10000\n";
        assert_eq!(parse_max_array_size(config), Some(1001));
        assert_eq!(parse_max_array_size("nothing"), None);
        assert_eq!(parse_sbatch_job_id("42\n").as_deref(), Some("42"));
        assert_eq!(parse_sbatch_job_id("42;cluster\n").as_deref(), Some("42"));
        assert_eq!(parse_sbatch_job_id("Submitted batch job 42"), None);

        let squeue = "12|0|RUNNING|vm\n12|1|PENDING|\n";
        let tasks = parse_squeue(squeue);
        assert_eq!(tasks.len(), 2);
        assert_eq!(tasks[0].state, SchedulerState::Running);
        assert_eq!(tasks[0].node.as_deref(), Some("vm"));
        assert_eq!((tasks[1].task_id, tasks[1].node.clone()), (1, None));

        let scontrol = "JobId=12 ArrayJobId=12 ArrayTaskId=2-4%2 ArrayTaskThrottle=2 JobState=PENDING Reason=JobHeldUser ReqNodeList=(null) ExcNodeList=(null) NodeList=(null) BatchHost=x\n\
                        JobId=14 ArrayJobId=12 ArrayTaskId=1 JobState=COMPLETED ReqNodeList=(null) NodeList=vm\n\
                        JobId=13 ArrayJobId=12 ArrayTaskId=0 JobState=TIMEOUT NodeList=vm\n";
        let tasks = parse_scontrol_jobs(scontrol);
        let summary: Vec<(usize, SchedulerState, Option<String>)> = tasks
            .iter()
            .map(|t| (t.task_id, t.state, t.node.clone()))
            .collect();
        assert_eq!(
            summary,
            vec![
                (2, SchedulerState::Queued, None),
                (3, SchedulerState::Queued, None),
                (4, SchedulerState::Queued, None),
                (1, SchedulerState::Completed, Some("vm".into())),
                (0, SchedulerState::Failed, Some("vm".into())),
            ]
        );

        let sacct = "12_0|COMPLETED|vm\n12_1|CANCELLED by 0|vm\n12_[2-3%2]|PENDING|None assigned\n";
        let tasks = parse_sacct(sacct);
        assert_eq!(tasks.len(), 4);
        assert_eq!(tasks[1].state, SchedulerState::Cancelled);
        assert_eq!(tasks[1].slurm_state, "CANCELLED");
        assert_eq!(tasks[3].task_id, 3);
        assert_eq!(tasks[3].node, None);
        assert_eq!(expand_task_ids("0-6:3"), vec![0, 3, 6]);
        assert_eq!(SchedulerState::from_slurm("BOGUS"), None);
    }

    /// A cluster that records submissions and reports the task states it is given.
    #[derive(Default)]
    struct FakeCluster {
        max_array_size: usize,
        submitted: std::cell::RefCell<Vec<(PathBuf, Vec<String>)>>,
        tasks: std::cell::RefCell<Vec<TaskState>>,
        cancelled: std::cell::RefCell<Vec<String>>,
    }

    impl Cluster for FakeCluster {
        fn max_array_size(&self) -> Result<usize, SlurmError> {
            Ok(self.max_array_size)
        }
        fn submit(&self, script: &Path, extra_args: &[String]) -> Result<String, SlurmError> {
            let mut submitted = self.submitted.borrow_mut();
            submitted.push((script.to_path_buf(), extra_args.to_vec()));
            Ok((100 + submitted.len()).to_string())
        }
        fn task_states(&self, job_ids: &[String]) -> Result<Vec<TaskState>, SlurmError> {
            Ok(self
                .tasks
                .borrow()
                .iter()
                .filter(|t| job_ids.contains(&t.array_job_id))
                .cloned()
                .collect())
        }
        fn cancel(&self, job_ids: &[String]) -> Result<(), SlurmError> {
            self.cancelled.borrow_mut().extend(job_ids.iter().cloned());
            Ok(())
        }
    }

    fn task(job: &str, task_id: usize, state: &str) -> TaskState {
        TaskState {
            array_job_id: job.into(),
            task_id,
            state: SchedulerState::from_slurm(state).expect("state"),
            slurm_state: state.into(),
            node: Some("n1".into()),
        }
    }

    #[test]
    fn states_join_the_database_shards_and_slurm_and_retry_resubmits_failures() {
        use crate::store::NewSweepMember;
        let root =
            std::env::temp_dir().join(format!("slamopt-slurm-states-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let mut store = Store::open(&root.join("db.sqlite")).expect("db");
        let config_id = store.insert_config("h", "{}").expect("config");
        let members: Vec<NewSweepMember> = (0..5)
            .map(|repeat_index| NewSweepMember {
                config_id,
                dataset_path: None,
                repeat_index,
            })
            .collect();
        let sweep_id = store.insert_sweep("s", "{}", &members).expect("sweep");
        let cluster = FakeCluster {
            max_array_size: 3,
            ..FakeCluster::default()
        };
        assert!(matches!(
            submit_members(&mut store, &cluster, sweep_id, &[0]),
            Err(SlurmError::NotSlurm(_))
        ));
        let folder = register_sweep(
            &mut store,
            sweep_id,
            Path::new("/opt/slamopt"),
            Some("debug".into()),
            Some(2),
            vec!["--time=00:10:00".into()],
        )
        .expect("register");
        // A registered Slurm sweep is live (the TUI follows it) until it ends.
        assert_eq!(
            store.live_slurm_sweeps().expect("live"),
            vec![(sweep_id, "s".to_string())]
        );
        let submissions =
            submit_members(&mut store, &cluster, sweep_id, &[0, 1, 2, 3, 4]).expect("submit");
        // MaxArraySize 3: two arrays; the second waits for the first (throttle across arrays).
        assert_eq!(submissions.len(), 2);
        assert_eq!(
            (
                submissions[0].job_id.as_str(),
                submissions[0].array_spec.as_str()
            ),
            ("101", "0-2%2")
        );
        assert_eq!(
            (
                submissions[1].index_offset,
                submissions[1].array_spec.as_str()
            ),
            (3, "0-1%2")
        );
        let submitted = cluster.submitted.borrow().clone();
        assert!(submitted[0].1.is_empty());
        assert_eq!(
            submitted[1].1,
            vec!["--dependency=afterany:101".to_string()]
        );
        let script = std::fs::read_to_string(&submitted[1].0).expect("script");
        assert!(
            script.contains("--index \"$(( 3 + SLURM_ARRAY_TASK_ID ))\""),
            "{script}"
        );
        assert!(script.contains("#SBATCH --partition=debug"));

        // Member 0 finished (shard result, not collected), 1 runs, 2 ended without a shard,
        // 3 was cancelled, 4 is unknown to Slurm.
        let shard = folder.shard_dir(0, 1);
        std::fs::create_dir_all(&shard).expect("shard");
        let result = super::shard::ShardResult {
            sweep_id,
            member_index: 0,
            attempt: 1,
            run_id: None,
            status: RunStatus::Done,
            error: None,
            placement: crate::store::slurm::SlurmPlacement::default(),
            finished_at: 0.0,
        };
        std::fs::write(
            shard.join("result.json"),
            serde_json::to_string(&result).expect("json"),
        )
        .expect("write");
        cluster.tasks.borrow_mut().extend([
            task("101", 0, "COMPLETED"),
            task("101", 1, "RUNNING"),
            task("101", 2, "OUT_OF_MEMORY"),
            task("102", 0, "CANCELLED by 0"),
        ]);
        let states = sweep_status(&store, &cluster, sweep_id).expect("status");
        let phases: Vec<MemberPhase> = states.iter().map(|s| s.phase).collect();
        assert_eq!(
            phases,
            vec![
                MemberPhase::Done,
                MemberPhase::Running,
                MemberPhase::Failed,
                MemberPhase::Cancelled,
                MemberPhase::Unknown
            ]
        );
        assert_eq!(states[1].job.as_deref(), Some("101_1"));
        assert_eq!(states[3].job.as_deref(), Some("102_0"));
        let detail = states[2].detail.clone().unwrap_or_default();
        assert!(
            detail.contains("OUT_OF_MEMORY") && detail.contains("logs/101_2.out"),
            "{detail}"
        );
        assert!(!states[0].collected);

        // Without --retry-failed nothing is resubmitted; with it, members 2, 3 and 4 are, as
        // attempt 2, in one array starting at member 2.
        assert!(resubmit(&mut store, &cluster, sweep_id, false)
            .expect("resume")
            .is_empty());
        let retry = resubmit(&mut store, &cluster, sweep_id, true).expect("retry");
        assert_eq!(retry.len(), 1);
        assert_eq!(retry[0].attempt, 2);
        assert_eq!(retry[0].member_indices, vec![2, 3, 4]);
        assert_eq!(
            (retry[0].index_offset, retry[0].array_spec.as_str()),
            (2, "0-2%2")
        );
        let states = sweep_status(&store, &cluster, sweep_id).expect("status");
        assert_eq!(states[2].attempt, 2);
        assert_eq!(
            states[2].phase,
            MemberPhase::Unknown,
            "job 103 not known yet"
        );
        assert_eq!(states[1].attempt, 1);

        let cancelled = cancel_sweep(&mut store, &cluster, sweep_id).expect("cancel");
        assert_eq!(cancelled, vec!["101", "102", "103"]);
        assert_eq!(
            store.get_sweep(sweep_id).expect("sweep").status,
            SweepStatus::Interrupted
        );
        assert!(store.live_slurm_sweeps().expect("live").is_empty());
        let _ = std::fs::remove_dir_all(root);
    }
}
