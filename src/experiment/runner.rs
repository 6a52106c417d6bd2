//! The parent side of a run: a run is a child process of the same binary
//! (`slamopt run --worker --run-id ID --db PATH --config FILE --out DIR`). [`prepare_run`]
//! stores the run (`queued`, its configuration, task configs, provenance) and writes its
//! `config.json`; [`spawn_worker`] starts the child; [`WorkerHandle::watch`] forwards the
//! child's progress events (one JSON object per line on its stdout) to a callback, keeps the
//! tail of its stderr, waits for it and turns a crash (exit without a final status in the
//! database) into a `failed` run carrying that stderr tail. [`WorkerCanceller`] asks the child
//! to stop (a `cancel` line on its stdin; the worker then stores what it has as `cancelled`).
//!
//! [`run_sweep_members`] runs a list of prepared sweep members with up to N concurrent children.
//!
//! The worker itself (what the child does) is [`super::worker`].

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use serde::de::DeserializeOwned;

use super::config::{ConfigFileError, ExperimentConfig, SensorChoice};
use super::provenance;
use crate::slam::vocabularies::VocabularySource;
use crate::store::{NewRun, RunKind, RunStatus, Store, StoreError, SweepMemberRecord, SweepStatus};

/// Lines of the child's stderr kept for the error text of a crashed run.
pub const STDERR_TAIL_LINES: usize = 20;

/// The line a parent writes on a worker's stdin to cancel it.
pub const CANCEL_LINE: &str = "cancel";

/// Errors of the parent side of a run.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    /// The store refused a read or write.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The configuration is not valid.
    #[error(transparent)]
    Config(#[from] ConfigFileError),
    /// A file or folder of the run could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The worker process could not be started.
    #[error("cannot start the worker {program}: {source}")]
    Spawn {
        /// The program.
        program: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The dataset cannot be opened for the configured sensor.
    #[error(transparent)]
    Setup(#[from] super::worker::WorkerSetupError),
    /// The default synthetic dataset could not be generated.
    #[error("generating the default dataset: {0}")]
    Synth(#[from] crate::dataset::synth::SynthError),
    /// A sweep's stored specification cannot be read back.
    #[error("sweep {sweep_id}: stored specification unreadable: {reason}")]
    SweepSpec {
        /// The sweep.
        sweep_id: i64,
        /// Why.
        reason: String,
    },
    /// A sweep's specification could not be written as JSON.
    #[error("sweep specification: {0}")]
    SweepSpecJson(#[source] serde_json::Error),
    /// A sweep member has no stored configuration JSON that parses.
    #[error("sweep member {member}: stored configuration {config_id} is unreadable: {reason}")]
    MemberConfig {
        /// Member id.
        member: i64,
        /// Config row.
        config_id: i64,
        /// Why.
        reason: String,
    },
}

impl RunnerError {
    /// Whether the error is caused by bad input (exit status 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            RunnerError::Store(e) => e.is_bad_input(),
            RunnerError::Config(e) => e.is_bad_input(),
            RunnerError::Setup(e) => e.is_bad_input(),
            RunnerError::Synth(e) => e.is_bad_input(),
            RunnerError::SweepSpec { .. } => true,
            _ => false,
        }
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> RunnerError + '_ {
    move |source| RunnerError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The short sensor name stored in provenance and accepted by `--sensor`.
pub fn sensor_name(sensor: SensorChoice) -> &'static str {
    match sensor {
        SensorChoice::Auto => "auto",
        SensorChoice::Mono => "mono",
        SensorChoice::Rgbd => "rgbd",
        SensorChoice::Stereo => "stereo",
    }
}

/// Where a run's files go: `out` when given, else `runs/<id>/` beside the database.
pub fn default_out_dir(db_path: &Path, run_id: i64) -> PathBuf {
    let base = db_path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    base.join("runs").join(run_id.to_string())
}

/// A run stored and ready for a worker.
#[derive(Clone, Debug, PartialEq)]
pub struct PreparedRun {
    /// Run id.
    pub run_id: i64,
    /// The run's output folder (exists; holds `config.json`).
    pub out_dir: PathBuf,
    /// The configuration file the worker reads (`out_dir/config.json`).
    pub config_path: PathBuf,
    /// The sweep member the run belongs to.
    pub sweep_member: Option<i64>,
}

/// What [`prepare_run`] needs besides the configuration.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunRequest {
    /// Run name (default: the configuration's method summary).
    pub name: Option<String>,
    /// Output folder (default: [`default_out_dir`]).
    pub out_dir: Option<PathBuf>,
    /// Experiment the run belongs to.
    pub experiment_id: Option<i64>,
    /// Sweep member the run is an attempt of.
    pub sweep_member: Option<i64>,
    /// Tags given to the run.
    pub tags: Vec<String>,
}

/// Stores a `queued` run of `config` (its dataset and sensor already resolved: `dataset` set,
/// `sensor` not `auto`), with its deduplicated configuration, task configurations and
/// provenance; creates its output folder and writes `config.json` there. With
/// `request.sweep_member`, the member is attached to the run (`running`, one more attempt).
pub fn prepare_run(
    store: &mut Store,
    config: &ExperimentConfig,
    request: &RunRequest,
) -> Result<PreparedRun, RunnerError> {
    let canonical = config.canonical();
    let config_id = store.insert_config(&canonical.hash, &canonical.json)?;
    let mut provenance = provenance::collect(
        config.dataset.as_deref(),
        Some(canonical.hash.clone()),
        Some(sensor_name(config.sensor).to_string()),
        Some(config.seed),
    );
    // A vocabulary that cannot be read now fails the run in its worker, which records why.
    if let Ok(identity) =
        VocabularySource::for_dataset(config.vocabulary.as_deref(), config.dataset.as_deref())
            .map_err(|e| e.to_string())
            .and_then(|source| source.identity().map_err(|e| e.to_string()))
    {
        provenance.vocabulary = Some(identity.name);
        provenance.vocabulary_hash = Some(identity.hash);
    }
    let name = request
        .name
        .clone()
        .unwrap_or_else(|| config.method_summary());
    let run_id = store.insert_run(&NewRun {
        name,
        kind: RunKind::Slam,
        status: RunStatus::Queued,
        experiment_id: request.experiment_id,
        config_id: Some(config_id),
        out_dir: None,
        provenance,
    })?;
    store.set_task_configs(run_id, &config.tasks)?;
    for tag in &request.tags {
        store.add_tag(run_id, tag)?;
    }
    let out_dir = request
        .out_dir
        .clone()
        .unwrap_or_else(|| default_out_dir(store.path(), run_id));
    std::fs::create_dir_all(&out_dir).map_err(io_error(&out_dir))?;
    let out_dir = std::fs::canonicalize(&out_dir).unwrap_or(out_dir);
    let config_path = out_dir.join("config.json");
    std::fs::write(&config_path, config.to_pretty_json() + "\n").map_err(io_error(&config_path))?;
    store.set_out_dir(run_id, &out_dir.display().to_string())?;
    if let Some(member) = request.sweep_member {
        store.start_sweep_member(member, run_id)?;
    }
    Ok(PreparedRun {
        run_id,
        out_dir,
        config_path,
        sweep_member: request.sweep_member,
    })
}

/// Resolves a configuration for a run: its dataset (`config.dataset`, else the embedded default,
/// generated on first use with `progress(done, total)` per frame) checked and made absolute,
/// its sensor resolved against the dataset (`auto` → the dataset's default). `source_name`
/// names the configuration's origin in errors. Touches no database.
pub fn resolve_config(
    mut config: ExperimentConfig,
    source_name: &str,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ExperimentConfig, RunnerError> {
    let dataset_dir = match &config.dataset {
        Some(dir) => {
            config.check_dataset(source_name)?;
            dir.clone()
        }
        None => super::default_dataset::ensure_synthetic(
            &super::default_dataset::default_dataset_dir(),
            &super::default_dataset::default_options(),
            progress,
        )?,
    };
    config.check_vocabulary(source_name)?;
    if let Ok(VocabularySource::File(path)) = VocabularySource::parse(config.vocabulary.as_deref())
    {
        // The worker runs in another folder: record the file by its absolute path.
        if let Ok(absolute) = std::fs::canonicalize(&path) {
            config.vocabulary = Some(absolute.display().to_string());
        }
    }
    let dataset_dir = std::fs::canonicalize(&dataset_dir).unwrap_or(dataset_dir);
    let (_, sensor) = super::worker::open_for_sensor(&dataset_dir, config.sensor, source_name)?;
    config.dataset = Some(dataset_dir);
    config.sensor = super::worker::sensor_choice(sensor);
    Ok(config)
}

/// Prepares, starts and watches one run (what `slamopt run` does, and the TUI): returns its
/// outcome; `on_event` receives its progress events; the worker joins `group` while it runs,
/// so cancelling the group cancels it.
pub fn execute_run<E: DeserializeOwned>(
    store: &mut Store,
    command: &WorkerCommand,
    config: &ExperimentConfig,
    request: &RunRequest,
    group: &CancelGroup,
    on_event: &mut dyn FnMut(i64, &E),
) -> Result<WorkerOutcome, RunnerError> {
    let prepared = prepare_run(store, config, request)?;
    let worker = spawn_worker(command, &prepared)?;
    let canceller = worker.canceller();
    group.register(canceller.clone());
    let run_id = prepared.run_id;
    let outcome = worker.watch::<E>(store, &mut |event| on_event(run_id, event));
    group.unregister(&canceller);
    outcome
}

/// How to start a worker: the program (normally this binary) and the database path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WorkerCommand {
    /// The program (`std::env::current_exe()` in the CLI).
    pub program: PathBuf,
    /// Arguments put before the run's own (`["run", "--worker"]` for slamopt).
    pub leading_args: Vec<String>,
    /// The database file the worker writes to.
    pub db_path: PathBuf,
}

impl WorkerCommand {
    /// Workers of this very binary (`current_exe() run --worker ...`) on `db_path`.
    pub fn this_binary(db_path: &Path) -> Result<WorkerCommand, RunnerError> {
        let program = std::env::current_exe().map_err(|source| RunnerError::Spawn {
            program: PathBuf::from("(current executable)"),
            source,
        })?;
        Ok(WorkerCommand {
            program,
            leading_args: vec!["run".into(), "--worker".into()],
            db_path: db_path.to_path_buf(),
        })
    }

    /// The command line of the worker of `run`.
    pub fn command(&self, run: &PreparedRun) -> Command {
        let mut command = Command::new(&self.program);
        command
            .args(&self.leading_args)
            .arg("--run-id")
            .arg(run.run_id.to_string())
            .arg("--db")
            .arg(&self.db_path)
            .arg("--config")
            .arg(&run.config_path)
            .arg("--out")
            .arg(&run.out_dir);
        if let Some(member) = run.sweep_member {
            command.arg("--sweep-member").arg(member.to_string());
        }
        command
    }
}

/// Asks a running worker to stop: it finishes the current frame, stores what it has and ends
/// with status `cancelled`. Cloneable; usable from another thread (a signal handler, the TUI).
#[derive(Clone, Debug)]
pub struct WorkerCanceller {
    run_id: i64,
    stdin: Arc<Mutex<Option<ChildStdin>>>,
    requested: Arc<AtomicBool>,
}

impl WorkerCanceller {
    /// Sends the cancel request (once; later calls do nothing).
    pub fn cancel(&self) {
        if self.requested.swap(true, Ordering::SeqCst) {
            return;
        }
        if let Ok(mut guard) = self.stdin.lock() {
            if let Some(stdin) = guard.as_mut() {
                // A worker that already exited has closed its stdin: nothing to cancel then.
                let _ = writeln!(stdin, "{CANCEL_LINE}").and_then(|()| stdin.flush());
            }
        }
    }

    /// Whether cancellation was requested.
    pub fn is_requested(&self) -> bool {
        self.requested.load(Ordering::SeqCst)
    }
}

/// How [`signal_running_worker`] went.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WorkerSignal {
    /// SIGTERM was sent to the worker's process: it stores what it has and ends `cancelled`.
    Sent {
        /// The worker's process id.
        pid: i64,
    },
    /// Not possible; the reason says why (not running, another host, no process id).
    NotPossible(String),
}

/// Cancels the worker of a run started by ANOTHER process (another UI session, a `slamopt
/// run`): sends SIGTERM (the worker's handler cancels as a `cancel` line would) to the process
/// the database names, when the run is `running` on this host.
pub fn signal_running_worker(store: &Store, run_id: i64) -> Result<WorkerSignal, RunnerError> {
    let run = store.get_run(run_id)?;
    if run.status != RunStatus::Running {
        return Ok(WorkerSignal::NotPossible(format!(
            "run {run_id} is {}",
            run.status
        )));
    }
    if run.provenance.host != crate::store::current_host() {
        return Ok(WorkerSignal::NotPossible(format!(
            "run {run_id} runs on host {}",
            run.provenance.host
        )));
    }
    let Some(pid) = run.pid else {
        return Ok(WorkerSignal::NotPossible(format!(
            "run {run_id} has no process id"
        )));
    };
    Ok(send_sigterm(pid, run_id))
}

/// SIGTERM to process `pid` (the worker of `run_id`) through the `kill(2)` call; process ids
/// ≤ 1 are refused (0 and −1 would signal a whole process group or every process).
#[cfg(unix)]
fn send_sigterm(pid: i64, run_id: i64) -> WorkerSignal {
    use nix::errno::Errno;
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
    let Some(raw) = i32::try_from(pid).ok().filter(|p| *p > 1) else {
        return WorkerSignal::NotPossible(format!(
            "run {run_id} names process id {pid}, which is not a worker's"
        ));
    };
    match kill(Pid::from_raw(raw), Signal::SIGTERM) {
        Ok(()) => WorkerSignal::Sent { pid },
        Err(Errno::ESRCH) => {
            WorkerSignal::NotPossible(format!("process {pid} of run {run_id} is gone"))
        }
        Err(error) => WorkerSignal::NotPossible(format!("process {pid} of run {run_id}: {error}")),
    }
}

/// Without Unix signals another process's worker cannot be told to stop.
#[cfg(not(unix))]
fn send_sigterm(pid: i64, run_id: i64) -> WorkerSignal {
    WorkerSignal::NotPossible(format!(
        "process {pid} of run {run_id}: signals need a Unix system"
    ))
}

/// A started worker.
#[derive(Debug)]
pub struct WorkerHandle {
    child: Child,
    run: PreparedRun,
    canceller: WorkerCanceller,
}

/// How a watched worker ended.
#[derive(Clone, Debug, PartialEq)]
pub struct WorkerOutcome {
    /// Run id.
    pub run_id: i64,
    /// The run's final status in the database.
    pub status: RunStatus,
    /// The run's error text.
    pub error: Option<String>,
    /// The child's exit status (`None` when it could not be waited for).
    pub exit: Option<ExitStatus>,
    /// Progress lines that were not valid events (kept for the log).
    pub unparsed_lines: usize,
}

/// Starts the worker of `run` (its own process group, so a terminal's Ctrl-C or hang-up
/// reaches only the parent, which decides; stdin, stdout and stderr piped).
pub fn spawn_worker(
    command: &WorkerCommand,
    run: &PreparedRun,
) -> Result<WorkerHandle, RunnerError> {
    use std::os::unix::process::CommandExt;
    let child = command
        .command(run)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .map_err(|source| RunnerError::Spawn {
            program: command.program.clone(),
            source,
        })?;
    let mut child = child;
    let stdin = child.stdin.take();
    Ok(WorkerHandle {
        child,
        run: run.clone(),
        canceller: WorkerCanceller {
            run_id: run.run_id,
            stdin: Arc::new(Mutex::new(stdin)),
            requested: Arc::new(AtomicBool::new(false)),
        },
    })
}

/// Keeps the last `capacity` lines of a stream.
fn read_tail(stream: impl Read, capacity: usize) -> VecDeque<String> {
    let mut tail = VecDeque::with_capacity(capacity);
    for line in BufReader::new(stream).lines() {
        let Ok(line) = line else { break };
        if tail.len() == capacity {
            tail.pop_front();
        }
        tail.push_back(line);
    }
    tail
}

impl WorkerHandle {
    /// The run.
    pub fn run(&self) -> &PreparedRun {
        &self.run
    }

    /// The worker's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// A handle that cancels this worker.
    pub fn canceller(&self) -> WorkerCanceller {
        self.canceller.clone()
    }

    /// Forwards every progress event of the child to `on_event`, waits for it, and returns its
    /// outcome as stored in `store`. A child that ended without a final status (a crash, a
    /// kill) leaves the run `failed` with its exit status and stderr tail (also appended to
    /// `log.txt`).
    pub fn watch<E: DeserializeOwned>(
        mut self,
        store: &mut Store,
        on_event: &mut dyn FnMut(&E),
    ) -> Result<WorkerOutcome, RunnerError> {
        let stderr = self.child.stderr.take();
        let tail_thread =
            stderr.map(|stream| std::thread::spawn(move || read_tail(stream, STDERR_TAIL_LINES)));
        let mut unparsed_lines = 0;
        if let Some(stdout) = self.child.stdout.take() {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if line.trim().is_empty() {
                    continue;
                }
                match serde_json::from_str::<E>(&line) {
                    Ok(event) => on_event(&event),
                    Err(_) => unparsed_lines += 1,
                }
            }
        }
        let exit = self.child.wait().ok();
        // The child is gone: nobody reads its stdin any more.
        if let Ok(mut guard) = self.canceller.stdin.lock() {
            guard.take();
        }
        let tail: Vec<String> = tail_thread
            .and_then(|thread| thread.join().ok())
            .map(Vec::from)
            .unwrap_or_default();
        let record = store.get_run(self.run.run_id)?;
        let (status, error) = if record.status.is_final() {
            (record.status, record.error)
        } else {
            let how = exit.map_or_else(
                || "could not be waited for".to_string(),
                |status| format!("exited ({status})"),
            );
            let text = if tail.is_empty() {
                format!("worker {how} without finishing the run")
            } else {
                format!(
                    "worker {how} without finishing the run; stderr:\n{}",
                    tail.join("\n")
                )
            };
            store.finish_run(self.run.run_id, RunStatus::Failed, Some(&text))?;
            if let Some(member) = self.run.sweep_member {
                store.set_sweep_member_status(member, RunStatus::Failed)?;
            }
            let log = self.run.out_dir.join("log.txt");
            if let Ok(mut file) = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&log)
            {
                // The log is a convenience copy; the error text is in the database.
                let _ = writeln!(file, "{text}");
            }
            (RunStatus::Failed, Some(text))
        };
        Ok(WorkerOutcome {
            run_id: self.run.run_id,
            status,
            error,
            exit,
            unparsed_lines,
        })
    }
}

/// Cancellation of a group of workers (a sweep, or the one run of `slamopt run`): stops taking
/// new members and cancels the running workers. Cloneable, shareable with a signal handler.
#[derive(Clone, Debug, Default)]
pub struct CancelGroup {
    stopped: Arc<AtomicBool>,
    active: Arc<Mutex<Vec<WorkerCanceller>>>,
}

impl CancelGroup {
    /// A control not yet cancelled.
    pub fn new() -> Self {
        Self::default()
    }

    /// Stops the sweep: no new member starts, running workers are cancelled.
    pub fn cancel(&self) {
        self.stopped.store(true, Ordering::SeqCst);
        if let Ok(active) = self.active.lock() {
            for worker in active.iter() {
                worker.cancel();
            }
        }
    }

    /// Cancels only the worker of run `run_id`; the other members go on and later members still
    /// start. Returns whether that worker was running in this group.
    pub fn cancel_run(&self, run_id: i64) -> bool {
        let Ok(active) = self.active.lock() else {
            return false;
        };
        let mut found = false;
        for worker in active.iter().filter(|w| w.run_id == run_id) {
            worker.cancel();
            found = true;
        }
        found
    }

    /// Whether [`CancelGroup::cancel`] was called.
    pub fn is_cancelled(&self) -> bool {
        self.stopped.load(Ordering::SeqCst)
    }

    /// Adds a running worker to the group (cancelled at once when the group already is).
    pub fn register(&self, worker: WorkerCanceller) {
        if let Ok(mut active) = self.active.lock() {
            active.push(worker.clone());
        }
        // A cancel that raced with the start of this worker still reaches it.
        if self.is_cancelled() {
            worker.cancel();
        }
    }

    /// Removes a worker that ended.
    pub fn unregister(&self, worker: &WorkerCanceller) {
        if let Ok(mut active) = self.active.lock() {
            active.retain(|w| !Arc::ptr_eq(&w.requested, &worker.requested));
        }
    }
}

/// The configuration a sweep member runs: its stored canonical configuration with the
/// member's dataset and a seed (`base_seed + repeat_index`, so repeats differ only by seed
/// when `vary_seed`, otherwise `base_seed`).
pub fn member_config(
    store: &Store,
    member: &SweepMemberRecord,
    base_seed: u64,
    vary_seed: bool,
) -> Result<ExperimentConfig, RunnerError> {
    let record = store.get_config(member.config_id)?;
    let mut config =
        ExperimentConfig::from_json_str(&record.canonical_json, "stored configuration").map_err(
            |e| RunnerError::MemberConfig {
                member: member.id,
                config_id: member.config_id,
                reason: e.to_string(),
            },
        )?;
    config.dataset = member.dataset_path.as_ref().map(PathBuf::from);
    config.seed = if vary_seed {
        base_seed.wrapping_add(member.repeat_index as u64)
    } else {
        base_seed
    };
    Ok(config)
}

/// One member of a sweep to run: its record and the configuration to run it with (dataset
/// and sensor resolved).
#[derive(Clone, Debug)]
pub struct SweepJob {
    /// The member.
    pub member: SweepMemberRecord,
    /// What to run.
    pub config: ExperimentConfig,
}

/// Runs `jobs` of sweep `sweep_id` with up to `parallel` concurrent workers, each thread with
/// its own database connection; `on_event(run_id, event)` receives every worker's progress
/// events, `on_finished` every outcome. Sets the sweep `running`, then `done` when every member
/// ended `done`, `lost` or `failed`, else `interrupted` (cancelled or stale members remain to
/// resume). Returns the outcomes in completion order.
#[allow(clippy::too_many_arguments)]
pub fn run_sweep_members<E: DeserializeOwned>(
    db_path: &Path,
    command: &WorkerCommand,
    sweep_id: i64,
    jobs: Vec<SweepJob>,
    tags: &[String],
    parallel: usize,
    cancel: &CancelGroup,
    on_event: &(dyn Fn(i64, &E) + Sync),
    on_finished: &(dyn Fn(&WorkerOutcome) + Sync),
) -> Result<Vec<WorkerOutcome>, RunnerError> {
    {
        let mut store = Store::open_existing(db_path)?;
        store.set_sweep_status(sweep_id, SweepStatus::Running)?;
    }
    let queue = Mutex::new(VecDeque::from(jobs));
    let outcomes = Mutex::new(Vec::new());
    let first_error: Mutex<Option<RunnerError>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..parallel.max(1) {
            scope.spawn(|| {
                let result = (|| -> Result<(), RunnerError> {
                    let mut store = Store::open_existing(db_path)?;
                    loop {
                        if cancel.is_cancelled() {
                            return Ok(());
                        }
                        let job = match queue.lock() {
                            Ok(mut queue) => queue.pop_front(),
                            Err(_) => None,
                        };
                        let Some(job) = job else { return Ok(()) };
                        let run = prepare_run(
                            &mut store,
                            &job.config,
                            &RunRequest {
                                sweep_member: Some(job.member.id),
                                tags: tags.to_vec(),
                                ..RunRequest::default()
                            },
                        )?;
                        let worker = spawn_worker(command, &run)?;
                        let canceller = worker.canceller();
                        cancel.register(canceller.clone());
                        let run_id = run.run_id;
                        let outcome = worker.watch::<E>(&mut store, &mut |event| {
                            on_event(run_id, event);
                        });
                        cancel.unregister(&canceller);
                        let outcome = outcome?;
                        store.set_sweep_member_status(job.member.id, outcome.status)?;
                        on_finished(&outcome);
                        if let Ok(mut outcomes) = outcomes.lock() {
                            outcomes.push(outcome);
                        }
                    }
                })();
                if let Err(error) = result {
                    cancel.cancel();
                    if let Ok(mut slot) = first_error.lock() {
                        slot.get_or_insert(error);
                    }
                }
            });
        }
    });
    if let Some(error) = first_error.into_inner().ok().flatten() {
        let mut store = Store::open_existing(db_path)?;
        store.set_sweep_status(sweep_id, SweepStatus::Interrupted)?;
        return Err(error);
    }
    let mut store = Store::open_existing(db_path)?;
    let all_final = store.sweep_members(sweep_id)?.iter().all(|m| {
        matches!(
            m.status,
            RunStatus::Done | RunStatus::Lost | RunStatus::Failed
        )
    });
    store.set_sweep_status(
        sweep_id,
        if all_final {
            SweepStatus::Done
        } else {
            SweepStatus::Interrupted
        },
    )?;
    Ok(outcomes.into_inner().unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("slamopt-runner-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        dir
    }

    /// A worker stand-in: `sh -c SCRIPT` (the run's own arguments follow as `$@`).
    fn shell_worker(db_path: &Path, script: &str) -> WorkerCommand {
        WorkerCommand {
            program: PathBuf::from("/bin/sh"),
            leading_args: vec!["-c".into(), script.into(), "worker".into()],
            db_path: db_path.to_path_buf(),
        }
    }

    fn prepared(dir: &Path) -> (Store, PreparedRun) {
        let db = dir.join("db.sqlite");
        let mut store = Store::open(&db).expect("db");
        let config = ExperimentConfig {
            dataset: Some(dir.to_path_buf()),
            sensor: SensorChoice::Rgbd,
            ..ExperimentConfig::default()
        };
        let run = prepare_run(
            &mut store,
            &config,
            &RunRequest {
                tags: vec!["t1".into()],
                ..RunRequest::default()
            },
        )
        .expect("prepare");
        (store, run)
    }

    #[test]
    fn prepare_stores_a_queued_run_with_its_config_file() {
        let dir = temp_dir("prepare");
        let (store, run) = prepared(&dir);
        let record = store.get_run(run.run_id).expect("run");
        assert_eq!(record.status, RunStatus::Queued);
        assert_eq!(record.provenance.sensor.as_deref(), Some("rgbd"));
        assert_eq!(
            store.tags(run.run_id).expect("tags"),
            vec!["t1".to_string()]
        );
        assert_eq!(
            run.out_dir,
            std::fs::canonicalize(dir.join("runs").join(run.run_id.to_string())).expect("out")
        );
        let written = ExperimentConfig::from_file(&run.config_path).expect("config.json parses");
        assert_eq!(written.sensor, SensorChoice::Rgbd);
        assert_eq!(
            record.out_dir.as_deref(),
            Some(run.out_dir.display().to_string().as_str())
        );
    }

    #[test]
    fn a_crashing_worker_leaves_a_failed_run_with_its_stderr_tail() {
        let dir = temp_dir("crash");
        let (mut store, run) = prepared(&dir);
        let script = r#"echo '{"event":"started","frames":3}'; echo 'not json'; echo "boom: $1 $2" >&2; exit 3"#;
        let command = shell_worker(&dir.join("db.sqlite"), script);
        let worker = spawn_worker(&command, &run).expect("spawn");
        let mut events = Vec::new();
        let outcome = worker
            .watch::<serde_json::Value>(&mut store, &mut |event| events.push(event.clone()))
            .expect("watch");
        assert_eq!(events.len(), 1);
        assert_eq!(events[0]["event"], "started");
        assert_eq!(outcome.unparsed_lines, 1);
        assert_eq!(outcome.status, RunStatus::Failed);
        assert_eq!(outcome.exit.and_then(|s| s.code()), Some(3));
        let error = outcome.error.expect("error text");
        assert!(error.contains("exit status: 3"), "{error}");
        // The script saw the run's own arguments: `--run-id ID`.
        assert!(
            error.contains(&format!("boom: --run-id {}", run.run_id)),
            "{error}"
        );
        let record = store.get_run(run.run_id).expect("run");
        assert_eq!(record.status, RunStatus::Failed);
        let log = std::fs::read_to_string(run.out_dir.join("log.txt")).expect("log");
        assert!(log.contains("boom"), "{log}");
    }

    #[test]
    fn cancel_reaches_the_worker_on_stdin() {
        let dir = temp_dir("cancel");
        let (mut store, run) = prepared(&dir);
        // Echoes what arrives on stdin, then exits without a final status.
        let script = r#"read line; echo "{\"got\":\"$line\"}""#;
        let command = shell_worker(&dir.join("db.sqlite"), script);
        let worker = spawn_worker(&command, &run).expect("spawn");
        let group = CancelGroup::new();
        let canceller = worker.canceller();
        group.register(canceller.clone());
        group.cancel();
        assert!(canceller.is_requested());
        let mut got = Vec::new();
        let outcome = worker
            .watch::<serde_json::Value>(&mut store, &mut |event| got.push(event.clone()))
            .expect("watch");
        assert_eq!(got, vec![serde_json::json!({"got": CANCEL_LINE})]);
        assert_eq!(
            outcome.status,
            RunStatus::Failed,
            "no final status was stored"
        );
        // Registering after the group was cancelled cancels at once.
        let late = spawn_worker(&command, &run).expect("spawn");
        group.register(late.canceller());
        assert!(late.canceller().is_requested());
        let _ = late.watch::<serde_json::Value>(&mut store, &mut |_| {});
    }

    #[test]
    fn a_run_of_another_process_is_cancelled_by_signal() {
        let dir = temp_dir("signal");
        let (mut store, run) = prepared(&dir);
        assert!(matches!(
            signal_running_worker(&store, run.run_id).expect("read"),
            WorkerSignal::NotPossible(_)
        ));
        let mut sleeper = Command::new("sleep").arg("30").spawn().expect("sleep");
        store.start_run(run.run_id, sleeper.id()).expect("start");
        assert_eq!(
            signal_running_worker(&store, run.run_id).expect("signal"),
            WorkerSignal::Sent {
                pid: i64::from(sleeper.id())
            }
        );
        let status = sleeper.wait().expect("wait");
        assert!(!status.success(), "the process got SIGTERM");
        // The process is gone (and reaped): nothing is signalled.
        match signal_running_worker(&store, run.run_id).expect("read") {
            WorkerSignal::NotPossible(reason) => assert!(reason.contains("gone"), "{reason}"),
            other => panic!("signalled a reaped process: {other:?}"),
        }
    }

    #[test]
    fn cancel_run_reaches_only_that_worker_of_the_group() {
        let dir = temp_dir("cancel-one");
        let (mut store, run) = prepared(&dir);
        let mut other_run = run.clone();
        other_run.run_id = run.run_id + 1000;
        let script = r#"read line; echo "{\"got\":\"$line\"}""#;
        let command = shell_worker(&dir.join("db.sqlite"), script);
        let first = spawn_worker(&command, &run).expect("spawn");
        let second = spawn_worker(&command, &other_run).expect("spawn");
        let group = CancelGroup::new();
        group.register(first.canceller());
        group.register(second.canceller());
        assert!(group.cancel_run(run.run_id));
        assert!(first.canceller().is_requested());
        assert!(!second.canceller().is_requested());
        assert!(!group.is_cancelled(), "the sweep goes on");
        assert!(!group.cancel_run(run.run_id + 5000), "not in the group");
        let _ = first.watch::<serde_json::Value>(&mut store, &mut |_| {});
        // Let the second worker end too.
        group.cancel();
        let _ = second.watch::<serde_json::Value>(&mut store, &mut |_| {});
    }

    #[test]
    fn default_out_dir_is_beside_the_database() {
        assert_eq!(
            default_out_dir(Path::new("/x/db/slamopt.sqlite"), 7),
            PathBuf::from("/x/db/runs/7")
        );
        assert_eq!(
            default_out_dir(Path::new("a.sqlite"), 2),
            PathBuf::from("./runs/2")
        );
    }
}
