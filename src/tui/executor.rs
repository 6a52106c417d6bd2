//! The thin asynchronous shell around the pure [`update`]: a tokio loop that receives Actions
//! (keys and resizes from a crossterm input thread, a periodic tick, results of effects),
//! applies them, performs the returned [`Effect`]s off the loop (blocking work on threads, the
//! runs through [`crate::experiment::runner`] exactly as `slamopt run` / `sweep` do), and
//! redraws at most [`FRAME_INTERVAL`] apart. The terminal is restored on exit and on panic.
//! Workers are process groups of their own: quitting the UI leaves them running, and the next
//! start re-attaches to the runs the database says are running.

use std::collections::{HashMap, HashSet};
use std::io::{BufRead, Stdout};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossterm::event::{Event, KeyEventKind};
use crossterm::execute;
use crossterm::terminal::{
    disable_raw_mode, enable_raw_mode, EnterAlternateScreen, LeaveAlternateScreen,
};
use ratatui::backend::CrosstermBackend;
use ratatui::Terminal;
use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver, UnboundedSender};

use super::app::{update, Action, AppState, Effect, StartupInfo};
use super::configure::{ConfigureEffect, ConfigureMsg, Submission};
use super::runs::{
    AttachedPoll, AttachedRun, RunsEffect, RunsMsg, SlurmMember, SlurmPoll, SlurmRow,
    SlurmSweepUpdate,
};
use super::{TuiError, TuiOptions};
use crate::experiment::runner::{
    self, default_out_dir, execute_run, run_sweep_members, signal_running_worker, CancelGroup,
    RunRequest, SweepJob, WorkerCommand, WorkerSignal,
};
use crate::experiment::slurm::{self, Cluster, MemberPhase, SlurmCommands};
use crate::experiment::sweeps::{plan_sweep, store_sweep as plan_store, SweepRequest};
use crate::experiment::worker::PROGRESS_FILE;
use crate::experiment::ExperimentConfig;
use crate::slam::system::ProgressEvent;
use crate::store::{unix_now, RunFilter, RunStatus, Store, SweepStatus, DEFAULT_STALE_AFTER_S};

/// The shortest time between two redraws (≈ 12 frames per second).
pub const FRAME_INTERVAL: Duration = Duration::from_millis(83);

/// How often re-attached runs are polled.
pub const TICK_INTERVAL: Duration = Duration::from_secs(2);

/// Lines of a run's log shown.
const LOG_LINES: usize = 500;

type Sender = UnboundedSender<Action>;

/// Cancel groups of this session's runs, by run id.
type Groups = Arc<Mutex<HashMap<i64, CancelGroup>>>;

/// Puts the terminal back: raw mode off, main screen, cursor shown.
fn restore_terminal() {
    let _ = disable_raw_mode();
    let _ = execute!(
        std::io::stdout(),
        LeaveAlternateScreen,
        crossterm::cursor::Show
    );
}

/// Runs the UI until the user quits.
pub fn run_app(options: TuiOptions) -> Result<(), TuiError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_time()
        .build()
        .map_err(TuiError::Runtime)?;
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        restore_terminal();
        default_hook(info);
    }));
    enable_raw_mode().map_err(TuiError::Terminal)?;
    if let Err(e) = execute!(std::io::stdout(), EnterAlternateScreen) {
        restore_terminal();
        return Err(TuiError::Terminal(e));
    }
    let result = Terminal::new(CrosstermBackend::new(std::io::stdout()))
        .map_err(TuiError::Terminal)
        .and_then(|mut terminal| runtime.block_on(event_loop(&mut terminal, &options)));
    restore_terminal();
    // Blocking effects (a worker being watched) must not hold the exit: the workers go on.
    runtime.shutdown_background();
    result
}

async fn event_loop(
    terminal: &mut Terminal<CrosstermBackend<Stdout>>,
    options: &TuiOptions,
) -> Result<(), TuiError> {
    let size = terminal.size().map_err(TuiError::Terminal)?;
    let mut state = AppState::new((size.width, size.height));
    let (sender, mut receiver): (Sender, UnboundedReceiver<Action>) = unbounded_channel();
    spawn_input_thread(sender.clone());
    {
        let sender = sender.clone();
        tokio::spawn(async move {
            let mut interval = tokio::time::interval(TICK_INTERVAL);
            loop {
                interval.tick().await;
                if sender.send(Action::Tick).is_err() {
                    break;
                }
            }
        });
    }
    let groups: Groups = Arc::default();
    let context = Context {
        db_path: options.db_path.clone(),
        sender: sender.clone(),
        groups,
    };
    let mut pending = vec![Effect::Startup];
    let mut dirty = true;
    let mut last_draw = Instant::now() - FRAME_INTERVAL;
    loop {
        for effect in pending.drain(..) {
            if effect == Effect::Quit {
                return Ok(());
            }
            context.perform(effect);
        }
        if dirty && last_draw.elapsed() >= FRAME_INTERVAL {
            terminal
                .draw(|frame| super::view::render(&state, frame))
                .map_err(TuiError::Terminal)?;
            last_draw = Instant::now();
            dirty = false;
        }
        let wait = if dirty {
            FRAME_INTERVAL.saturating_sub(last_draw.elapsed())
        } else {
            Duration::from_secs(3600)
        };
        match tokio::time::timeout(wait, receiver.recv()).await {
            Ok(Some(action)) => {
                pending = update(&mut state, action);
                // Drain what is already queued before drawing (bursts of progress events).
                while let Ok(action) = receiver.try_recv() {
                    pending.extend(update(&mut state, action));
                }
                dirty = true;
            }
            Ok(None) => return Ok(()),
            Err(_) => {}
        }
        if state.quitting {
            return Ok(());
        }
    }
}

fn spawn_input_thread(sender: Sender) {
    std::thread::spawn(move || loop {
        let action = match crossterm::event::read() {
            Ok(Event::Key(key)) if key.kind != KeyEventKind::Release => Action::Key(key),
            Ok(Event::Resize(width, height)) => Action::Resize { width, height },
            Ok(_) => continue,
            Err(_) => break,
        };
        if sender.send(action).is_err() {
            break;
        }
    });
}

/// What effects need: the database, the way back to the loop, the session's cancel groups.
#[derive(Clone)]
struct Context {
    db_path: PathBuf,
    sender: Sender,
    groups: Groups,
}

impl Context {
    fn post(&self, action: Action) {
        // The loop is gone only when the UI quits; nobody needs the result then.
        let _ = self.sender.send(action);
    }

    /// Runs `work` on a blocking thread and posts its Action.
    fn blocking(&self, work: impl FnOnce(&Path) -> Action + Send + 'static) {
        let context = self.clone();
        tokio::task::spawn_blocking(move || {
            let action = work(&context.db_path);
            context.post(action);
        });
    }

    fn perform(&self, effect: Effect) {
        match effect {
            Effect::Quit => {}
            Effect::Startup => self.blocking(|db| Action::Startup(Box::new(startup(db)))),
            Effect::PollAttached(polls) => {
                self.blocking(move |db| Action::Runs(RunsMsg::Attached(poll(db, &polls))))
            }
            Effect::PollSlurm(polls) => self.blocking(move |db| {
                Action::Runs(RunsMsg::Slurm(poll_slurm(db, &SlurmCommands, &polls)))
            }),
            Effect::Runs(RunsEffect::CancelSlurmTask { sweep_id, job }) => {
                self.blocking(move |_| {
                    Action::Runs(RunsMsg::Notice(
                        match SlurmCommands.cancel(std::slice::from_ref(&job)) {
                            Ok(()) => format!("Slurm sweep {sweep_id}: scancel {job} sent"),
                            Err(e) => format!("Slurm sweep {sweep_id}: {e}"),
                        },
                    ))
                })
            }
            Effect::Runs(RunsEffect::CancelSlurmSweep(sweep_id)) => self.blocking(move |db| {
                let outcome = Store::open_existing(db)
                    .map_err(|e| e.to_string())
                    .and_then(|mut store| {
                        slurm::cancel_sweep(&mut store, &SlurmCommands, sweep_id)
                            .map_err(|e| e.to_string())
                    });
                Action::Runs(RunsMsg::Notice(match outcome {
                    Ok(jobs) => format!(
                        "Slurm sweep {sweep_id} cancelled (scancel {}); `slamopt sweep --resume {sweep_id} --retry-failed` resubmits",
                        jobs.join(" ")
                    ),
                    Err(e) => format!("Slurm sweep {sweep_id}: {e}"),
                }))
            }),
            Effect::Submit { ticket, submission } => {
                let context = self.clone();
                // A plain thread: the UI may quit while it watches the worker.
                std::thread::spawn(move || {
                    if let Err(error) = context.submit(ticket, &submission) {
                        context.post(Action::Runs(RunsMsg::SubmitFailed { ticket, error }));
                    }
                });
            }
            Effect::Runs(RunsEffect::Cancel(run_id)) => {
                let in_session = self
                    .groups
                    .lock()
                    .ok()
                    .and_then(|groups| groups.get(&run_id).map(|g| g.cancel_run(run_id)));
                if in_session.is_none() {
                    // A run of another session: signal its worker process.
                    self.blocking(move |db| {
                        Action::Runs(RunsMsg::Notice(signal_attached(db, run_id)))
                    });
                }
            }
            Effect::Runs(RunsEffect::CancelSweep(run_id)) => {
                if let Ok(groups) = self.groups.lock() {
                    if let Some(group) = groups.get(&run_id) {
                        group.cancel();
                    }
                }
            }
            Effect::Runs(RunsEffect::LoadLog { run_id, out_dir }) => self.blocking(move |db| {
                Action::Runs(RunsMsg::LogLoaded {
                    run_id,
                    lines: read_log(db, run_id, out_dir),
                })
            }),
            Effect::Configure(effect) => self.configure(effect),
            Effect::History(effect) => {
                self.blocking(move |db| Action::History(super::history::execute(effect, db)))
            }
        }
    }

    fn configure(&self, effect: ConfigureEffect) {
        match effect {
            ConfigureEffect::Submit(_) => {}
            ConfigureEffect::CompletePath(prefix) => self.blocking(move |_| {
                Action::Configure(ConfigureMsg::Completions(complete_path(&prefix)))
            }),
            ConfigureEffect::DatasetInfo(dir) => self.blocking(move |_| {
                Action::Configure(ConfigureMsg::DatasetInfo(dataset_info(dir.as_deref())))
            }),
            ConfigureEffect::SaveConfig { path, json } => self.blocking(move |_| {
                let result = std::fs::write(&path, json)
                    .map(|()| path.clone())
                    .map_err(|e| format!("{}: {e}", path.display()));
                Action::Configure(ConfigureMsg::Saved(result))
            }),
            ConfigureEffect::LoadConfig(path) => self.blocking(move |_| {
                let result = ExperimentConfig::from_file(&path)
                    .map(Box::new)
                    .map_err(|e| e.to_string());
                Action::Configure(ConfigureMsg::Loaded(path, result))
            }),
        }
    }

    /// Queues the runs of a submission and watches their workers (blocking).
    fn submit(&self, ticket: u64, submission: &Submission) -> Result<(), String> {
        let resolved =
            runner::resolve_config(submission.config.clone(), "configure tab", &|_, _| {})
                .map_err(|e| e.to_string())?;
        let dataset_dir = resolved
            .dataset
            .clone()
            .ok_or_else(|| "dataset: not resolved".to_string())?;
        let dataset_label = dataset_dir.file_name().map_or_else(
            || dataset_dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        let ground_truth = ground_truth_points(&dataset_dir);
        let command = WorkerCommand::this_binary(&self.db_path).map_err(|e| e.to_string())?;
        let first_seen: Mutex<HashMap<i64, Instant>> = Mutex::new(HashMap::new());
        let on_event = |group: &CancelGroup, run_id: i64, event: &ProgressEvent| {
            let elapsed = {
                let Ok(mut seen) = first_seen.lock() else {
                    return;
                };
                let fresh = !seen.contains_key(&run_id);
                let start = *seen.entry(run_id).or_insert_with(Instant::now);
                if fresh {
                    if let Ok(mut groups) = self.groups.lock() {
                        groups.insert(run_id, group.clone());
                    }
                    self.post(Action::Runs(RunsMsg::Started {
                        ticket,
                        run_id,
                        out_dir: default_out_dir(&self.db_path, run_id),
                    }));
                    self.post(Action::Runs(RunsMsg::GroundTruth {
                        run_id,
                        points: ground_truth.clone(),
                    }));
                }
                start.elapsed().as_secs_f64()
            };
            self.post(Action::Runs(RunsMsg::Event {
                run_id,
                elapsed_s: elapsed,
                event: Box::new(event.clone()),
            }));
        };
        let group = CancelGroup::new();
        if !submission.is_sweep() {
            self.post(Action::Runs(RunsMsg::Queued {
                ticket,
                labels: vec![resolved.method_summary()],
                dataset: dataset_label,
            }));
            let mut store = Store::open(&self.db_path).map_err(|e| e.to_string())?;
            let _ = store.mark_stale_runs(DEFAULT_STALE_AFTER_S);
            let outcome = execute_run::<ProgressEvent>(
                &mut store,
                &command,
                &resolved,
                &RunRequest {
                    tags: vec!["tui".into()],
                    ..RunRequest::default()
                },
                &group,
                &mut |run_id, event| on_event(&group, run_id, event),
            )
            .map_err(|e| e.to_string())?;
            self.post(Action::Runs(RunsMsg::Finished {
                run_id: outcome.run_id,
                status: outcome.status,
                error: outcome.error,
            }));
            return Ok(());
        }
        let (sweep_id, jobs) = self.store_sweep(submission, &resolved, &dataset_dir)?;
        self.post(Action::Runs(RunsMsg::Queued {
            ticket,
            labels: jobs.iter().map(|j| j.config.method_summary()).collect(),
            dataset: dataset_label,
        }));
        let tags = vec!["tui".to_string()];
        run_sweep_members::<ProgressEvent>(
            &self.db_path,
            &command,
            sweep_id,
            jobs,
            &tags,
            1,
            &group,
            &|run_id, event| on_event(&group, run_id, event),
            &|outcome| {
                self.post(Action::Runs(RunsMsg::Finished {
                    run_id: outcome.run_id,
                    status: outcome.status,
                    error: outcome.error.clone(),
                }))
            },
        )
        .map_err(|e| e.to_string())?;
        Ok(())
    }

    /// Stores a sweep through the application layer `slamopt sweep` uses
    /// ([`crate::experiment::sweeps`]: same checks, same specification, so `slamopt sweep
    /// --resume` works on it) and returns its jobs.
    fn store_sweep(
        &self,
        submission: &Submission,
        resolved: &ExperimentConfig,
        dataset_dir: &Path,
    ) -> Result<(i64, Vec<SweepJob>), String> {
        let mut plan = plan_sweep(&SweepRequest {
            base: submission.config.clone(),
            grid: submission.grid.clone(),
            permute_methods: submission.permute_methods.clone(),
            datasets: vec![dataset_dir.to_path_buf()],
            repeats: submission.repeats,
            seed: resolved.seed,
            vary_seed: false,
            tags: vec!["tui".into()],
            name: None,
            source_name: "configure tab".into(),
        })
        .map_err(|e| e.to_string())?;
        plan.name = format!("tui: {}", plan.name);
        let mut store = Store::open(&self.db_path).map_err(|e| e.to_string())?;
        let _ = store.mark_stale_runs(DEFAULT_STALE_AFTER_S);
        let stored = plan_store(&mut store, &plan).map_err(|e| e.to_string())?;
        Ok((stored.sweep_id, stored.jobs))
    }
}

fn startup(db_path: &Path) -> StartupInfo {
    let mut store = match Store::open(db_path) {
        Ok(store) => store,
        Err(e) => {
            return StartupInfo {
                error: Some(format!("database {}: {e}", db_path.display())),
                ..StartupInfo::default()
            }
        }
    };
    let _ = store.mark_stale_runs(DEFAULT_STALE_AFTER_S);
    let runs = store.list_runs(&RunFilter::default()).unwrap_or_default();
    let mut seen = HashSet::new();
    let mut datasets: Vec<PathBuf> = runs
        .iter()
        .filter_map(|r| r.provenance.dataset_path.clone())
        .filter(|p| seen.insert(p.clone()))
        .take(20)
        .map(PathBuf::from)
        .collect();
    if let Ok(root) = std::env::var("SLAMOPT_DATA") {
        if let Ok(entries) = std::fs::read_dir(&root) {
            let mut presets: Vec<PathBuf> = entries
                .filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.is_dir())
                .collect();
            presets.sort();
            presets.retain(|p| !datasets.contains(p));
            datasets.extend(presets);
        }
    }
    let now = unix_now();
    let running = runs
        .iter()
        .filter(|r| r.status == RunStatus::Running)
        .map(|r| {
            let mut found = attached(r, now);
            if let Some(dataset) = &r.provenance.dataset_path {
                found.ground_truth = ground_truth_points(Path::new(dataset));
            }
            found
        })
        .collect();
    StartupInfo {
        run_count: runs.len(),
        datasets,
        running,
        slurm_sweeps: store
            .live_slurm_sweeps()
            .unwrap_or_default()
            .into_iter()
            .map(|(id, _)| id)
            .collect(),
        error: None,
    }
}

/// The run status a Slurm member's phase shows as.
fn member_status(phase: MemberPhase) -> RunStatus {
    match phase {
        MemberPhase::Queued => RunStatus::Queued,
        MemberPhase::Running => RunStatus::Running,
        MemberPhase::Done => RunStatus::Done,
        MemberPhase::Lost => RunStatus::Lost,
        MemberPhase::Failed | MemberPhase::Unknown => RunStatus::Failed,
        MemberPhase::Cancelled => RunStatus::Cancelled,
    }
}

/// Collects the finished shards of each polled Slurm sweep into the database (as `sweep
/// --collect` does), then reads its members' states and, for running members, the progress
/// their workers appended since the last poll.
fn poll_slurm(db_path: &Path, cluster: &dyn Cluster, polls: &[SlurmPoll]) -> Vec<SlurmSweepUpdate> {
    let failed = |sweep_id: i64, error: String| SlurmSweepUpdate {
        sweep_id,
        rows: Vec::new(),
        live: true,
        error: Some(error),
    };
    let mut store = match Store::open_existing(db_path) {
        Ok(store) => store,
        Err(e) => {
            return polls
                .iter()
                .map(|p| failed(p.sweep_id, e.to_string()))
                .collect()
        }
    };
    let now = unix_now();
    polls
        .iter()
        .map(|poll| {
            let sweep_id = poll.sweep_id;
            let states = match slurm::refresh(&mut store, cluster, sweep_id) {
                Ok((_, states)) => states,
                Err(e) => return failed(sweep_id, e.to_string()),
            };
            let (sweep, record, members) = match (
                store.get_sweep(sweep_id),
                store.slurm_sweep(sweep_id),
                store.sweep_members(sweep_id),
            ) {
                (Ok(sweep), Ok(Some(record)), Ok(members)) => (sweep, record, members),
                (Err(e), _, _) | (_, Err(e), _) | (_, _, Err(e)) => {
                    return failed(sweep_id, e.to_string())
                }
                (_, Ok(None), _) => return failed(sweep_id, "not a Slurm sweep".into()),
            };
            let folder = PathBuf::from(&record.folder);
            let rows = states
                .into_iter()
                .map(|state| {
                    let dataset = members
                        .iter()
                        .find(|m| m.member_index == state.member_index)
                        .and_then(|m| m.dataset_path.as_deref())
                        .and_then(|p| Path::new(p).file_name())
                        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
                    let progress =
                        slurm::member_progress_path(&folder, state.member_index, state.attempt);
                    let offset = poll
                        .offsets
                        .iter()
                        .find(|&&(index, attempt, _)| {
                            index == state.member_index && attempt == state.attempt
                        })
                        .map_or(0, |&(_, _, offset)| offset);
                    let (events, progress_offset) = if state.attempt > 0 {
                        read_progress(&progress, offset)
                    } else {
                        (Vec::new(), offset)
                    };
                    // The progress file is created when the worker starts.
                    let elapsed_s = std::fs::metadata(&progress)
                        .and_then(|m| m.created())
                        .ok()
                        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                        .map_or(0.0, |t| (now - t.as_secs_f64()).max(0.0));
                    SlurmRow {
                        label: format!("{} #{}", sweep.name, state.member_index),
                        dataset,
                        status: member_status(state.phase),
                        node: state.node,
                        run_id: state.run_id,
                        out_dir: progress.parent().map(Path::to_path_buf),
                        detail: state.detail,
                        elapsed_s,
                        events,
                        progress_offset,
                        member: SlurmMember {
                            sweep_id,
                            member_index: state.member_index,
                            attempt: state.attempt,
                            job: state.job,
                        },
                    }
                })
                .collect();
            SlurmSweepUpdate {
                sweep_id,
                rows,
                live: matches!(sweep.status, SweepStatus::Pending | SweepStatus::Running),
                error: None,
            }
        })
        .collect()
}

fn attached(run: &crate::store::RunRecord, now: f64) -> AttachedRun {
    AttachedRun {
        run_id: run.id,
        label: run.name.clone(),
        dataset: run
            .provenance
            .dataset_path
            .as_deref()
            .and_then(|p| Path::new(p).file_name())
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        status: run.status,
        elapsed_s: run.started_at.map_or(0.0, |t| now - t),
        heartbeat_age_s: run.heartbeat_at.map(|t| now - t),
        out_dir: run.out_dir.as_ref().map(PathBuf::from),
        error: run.error.clone(),
        events: Vec::new(),
        progress_offset: 0,
        ground_truth: Vec::new(),
    }
}

fn poll(db_path: &Path, polls: &[AttachedPoll]) -> Vec<AttachedRun> {
    let Ok(mut store) = Store::open_existing(db_path) else {
        return Vec::new();
    };
    let _ = store.mark_stale_runs(DEFAULT_STALE_AFTER_S);
    let now = unix_now();
    polls
        .iter()
        .filter_map(|poll| {
            let run = store.get_run(poll.run_id).ok()?;
            let mut found = attached(&run, now);
            let (events, offset) = match &found.out_dir {
                Some(dir) => read_progress(&dir.join(PROGRESS_FILE), poll.progress_offset),
                None => (Vec::new(), poll.progress_offset),
            };
            found.events = events;
            found.progress_offset = offset;
            Some(found)
        })
        .collect()
}

/// The progress events a worker appended to its progress file after byte `offset`, and the
/// offset after the last complete line (a line being written is read by the next poll). A
/// missing file (a worker of an older version) gives no events; lines that are not events are
/// skipped.
fn read_progress(path: &Path, offset: u64) -> (Vec<ProgressEvent>, u64) {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut file) = std::fs::File::open(path) else {
        return (Vec::new(), offset);
    };
    let mut bytes = Vec::new();
    if file.seek(SeekFrom::Start(offset)).is_err() || file.read_to_end(&mut bytes).is_err() {
        return (Vec::new(), offset);
    }
    let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let events = bytes[..complete]
        .split(|&b| b == b'\n')
        .filter_map(|line| serde_json::from_slice::<ProgressEvent>(line).ok())
        .collect();
    (events, offset + complete as u64)
}

/// Cancels a run of another session through its worker's process id; the message-bar text.
fn signal_attached(db_path: &Path, run_id: i64) -> String {
    let outcome = Store::open_existing(db_path)
        .map_err(|e| e.to_string())
        .and_then(|store| signal_running_worker(&store, run_id).map_err(|e| e.to_string()));
    match outcome {
        Ok(WorkerSignal::Sent { pid }) => format!("run {run_id}: SIGTERM sent to process {pid}"),
        Ok(WorkerSignal::NotPossible(why)) => format!("cannot cancel: {why}"),
        Err(error) => format!("cannot cancel run {run_id}: {error}"),
    }
}

fn read_log(db_path: &Path, run_id: i64, out_dir: Option<PathBuf>) -> Vec<String> {
    let out_dir = out_dir.or_else(|| {
        Store::open_existing(db_path)
            .ok()
            .and_then(|s| s.get_run(run_id).ok())
            .and_then(|r| r.out_dir.map(PathBuf::from))
    });
    let Some(dir) = out_dir else {
        return vec![format!("run {run_id} has no output folder")];
    };
    let path = dir.join("log.txt");
    match std::fs::File::open(&path) {
        Ok(file) => {
            let lines: Vec<String> = std::io::BufReader::new(file)
                .lines()
                .map_while(Result::ok)
                .collect();
            let skip = lines.len().saturating_sub(LOG_LINES);
            lines.into_iter().skip(skip).collect()
        }
        Err(e) => vec![format!("{}: {e}", path.display())],
    }
}

/// Entries of the folder of `prefix` whose names start with its last component (folders end
/// with `/`), sorted, at most 50.
pub fn complete_path(prefix: &str) -> Vec<String> {
    let expanded = match prefix.strip_prefix("~/") {
        Some(rest) => {
            std::env::var("HOME").map_or_else(|_| prefix.to_string(), |h| format!("{h}/{rest}"))
        }
        None => prefix.to_string(),
    };
    let (dir, stem) = match expanded.rfind('/') {
        Some(i) => (expanded[..=i].to_string(), expanded[i + 1..].to_string()),
        None => (String::new(), expanded.clone()),
    };
    let read_from = if dir.is_empty() { "." } else { dir.as_str() };
    let Ok(entries) = std::fs::read_dir(read_from) else {
        return Vec::new();
    };
    let mut out: Vec<String> = entries
        .filter_map(Result::ok)
        .filter_map(|entry| {
            let name = entry.file_name().to_string_lossy().into_owned();
            if !name.starts_with(&stem) || (name.starts_with('.') && !stem.starts_with('.')) {
                return None;
            }
            let slash = if entry.path().is_dir() { "/" } else { "" };
            Some(format!("{dir}{name}{slash}"))
        })
        .collect();
    out.sort();
    out.truncate(50);
    out
}

/// `dataset info` of a folder as a few lines (the embedded synthetic sequence when `None`).
pub fn dataset_info(dir: Option<&Path>) -> Vec<String> {
    let default_dir;
    let dir = match dir {
        Some(dir) => dir,
        None => {
            default_dir = crate::experiment::default_dataset::default_dataset_dir();
            if !default_dir.join("synth.json").is_file() {
                return vec!["embedded synthetic desk sequence (generated on first run)".into()];
            }
            &default_dir
        }
    };
    let summary = crate::dataset::open_sequence(dir, None)
        .and_then(|sequence| crate::dataset::summarize(&sequence));
    match summary {
        Ok(s) => {
            let mut lines = vec![
                format!(
                    "{} · {} · {} frames at {:.1} Hz · {}×{}",
                    s.path, s.kind, s.frames, s.rate_hz, s.resolution[0], s.resolution[1]
                ),
                format!(
                    "sensors {} · fx {:.1} fy {:.1} · {} ORB features",
                    s.sensors
                        .iter()
                        .map(|x| x.to_string())
                        .collect::<Vec<_>>()
                        .join("/"),
                    s.calibration.intrinsics[0],
                    s.calibration.intrinsics[1],
                    s.calibration.orb_features
                ),
            ];
            lines.push(match &s.ground_truth {
                Some(gt) => format!(
                    "ground truth {} poses ({}), {:.0} % of frames covered",
                    gt.poses,
                    gt.format,
                    gt.fraction_covered * 100.0
                ),
                None => "no ground truth".into(),
            });
            lines
        }
        Err(e) => vec![format!("dataset: {e}")],
    }
}

/// Ground-truth positions expressed in the first ground-truth pose's frame (where a run's
/// estimate starts for RGB-D and stereo), for the live canvas; empty without ground truth.
fn ground_truth_points(dataset_dir: &Path) -> Vec<[f64; 3]> {
    let Ok(sequence) = crate::dataset::open_sequence(dataset_dir, None) else {
        return Vec::new();
    };
    let Some(gt) = &sequence.ground_truth else {
        return Vec::new();
    };
    let Ok(trajectory) = crate::eval::read_trajectory(&gt.path, gt.format) else {
        return Vec::new();
    };
    let Some(first) = trajectory.poses.first() else {
        return Vec::new();
    };
    let rotation_t = first.rotation.transpose();
    trajectory
        .poses
        .iter()
        .map(|pose| {
            let p = rotation_t * (pose.translation - first.translation);
            [p.x, p.y, p.z]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::NewSweepMember;

    #[test]
    fn progress_is_read_by_complete_lines_from_the_last_offset() {
        let dir =
            std::env::temp_dir().join(format!("slamopt-progress-read-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("mkdir");
        let path = dir.as_path().join(PROGRESS_FILE);
        let started = "{\"event\":\"started\",\"frames\":40}\n";
        let lost = "{\"event\":\"lost\",\"index\":3,\"timestamp\":0.1}\n";
        // A second line half written: only the first is read.
        std::fs::write(&path, format!("{started}{}", &lost[..10])).expect("write");
        let (events, offset) = read_progress(&path, 0);
        assert_eq!(events, vec![ProgressEvent::Started { frames: 40 }]);
        assert_eq!(offset, started.len() as u64);
        std::fs::write(&path, format!("{started}{lost}not json\n")).expect("write");
        let (events, offset) = read_progress(&path, offset);
        assert_eq!(events.len(), 1);
        assert!(matches!(events[0], ProgressEvent::Lost { .. }));
        assert_eq!(offset, (started.len() + lost.len() + 9) as u64);
        // No file: nothing, offset kept.
        assert_eq!(
            read_progress(&dir.as_path().join("none"), 7),
            (Vec::new(), 7)
        );
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn path_completion_lists_matching_entries_with_folder_slashes() {
        let dir = std::env::temp_dir().join(format!("slamopt-complete-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("alpha")).expect("mkdir");
        std::fs::write(dir.join("alps.txt"), "x").expect("write");
        std::fs::write(dir.join("beta"), "x").expect("write");
        let prefix = format!("{}/al", dir.display());
        let found = complete_path(&prefix);
        assert_eq!(
            found,
            vec![
                format!("{}/alpha/", dir.display()),
                format!("{}/alps.txt", dir.display())
            ]
        );
        assert!(complete_path(&format!("{}/zz", dir.display())).is_empty());
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn runs_found_running_at_startup_bring_their_ground_truth() {
        use crate::dataset::synth::{generate, SynthOptions};
        use crate::store::{NewRun, Provenance, RunKind};
        let dir = std::env::temp_dir().join(format!("slamopt-startup-gt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let dataset = dir.join("synthetic");
        let options = SynthOptions {
            frames: Some(6),
            ..SynthOptions::default()
        };
        generate(&options, &dataset).expect("synthetic dataset");
        let db = dir.join("history.db");
        let mut store = Store::open(&db).expect("db");
        let id = store
            .insert_run(&NewRun {
                name: "other session".into(),
                kind: RunKind::Slam,
                status: RunStatus::Queued,
                experiment_id: None,
                config_id: None,
                out_dir: None,
                provenance: Provenance {
                    dataset_path: Some(dataset.display().to_string()),
                    host: crate::store::current_host(),
                    ..Provenance::default()
                },
            })
            .expect("insert");
        store.start_run(id, std::process::id()).expect("start");
        drop(store);
        let info = startup(&db);
        assert_eq!(info.running.len(), 1, "{:?}", info.error);
        let ground_truth = &info.running[0].ground_truth;
        assert_eq!(ground_truth.len(), 6);
        // In the first pose's frame: the plot starts where the estimate starts.
        assert!(ground_truth[0].iter().all(|v| v.abs() < 1e-9));
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn slurm_sweeps_show_their_members_with_live_progress() {
        use crate::experiment::slurm::{
            register_sweep, submit_members, SchedulerState, SlurmError, TaskState,
        };
        /// Array job 77: task 0 runs on n1, task 1 waits.
        struct Queue;
        impl Cluster for Queue {
            fn max_array_size(&self) -> Result<usize, SlurmError> {
                Ok(1001)
            }
            fn submit(&self, _: &Path, _: &[String]) -> Result<String, SlurmError> {
                Ok("77".into())
            }
            fn task_states(&self, _: &[String]) -> Result<Vec<TaskState>, SlurmError> {
                let task = |task_id, state, name: &str, node: Option<&str>| TaskState {
                    array_job_id: "77".into(),
                    task_id,
                    state,
                    slurm_state: name.into(),
                    node: node.map(String::from),
                };
                Ok(vec![
                    task(0, SchedulerState::Running, "RUNNING", Some("n1")),
                    task(1, SchedulerState::Queued, "PENDING", None),
                ])
            }
            fn cancel(&self, _: &[String]) -> Result<(), SlurmError> {
                Ok(())
            }
        }
        let dir = std::env::temp_dir().join(format!("slamopt-tui-slurm-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let db = dir.join("history.db");
        let mut store = Store::open(&db).expect("db");
        let config_id = store.insert_config("h", "{}").expect("config");
        let members: Vec<NewSweepMember> = (0..2)
            .map(|repeat_index| NewSweepMember {
                config_id,
                dataset_path: Some("/data/fr1_rpy".into()),
                repeat_index,
            })
            .collect();
        let sweep_id = store.insert_sweep("grid", "{}", &members).expect("sweep");
        let folder = register_sweep(
            &mut store,
            sweep_id,
            Path::new("/opt/slamopt"),
            None,
            None,
            Vec::new(),
        )
        .expect("register");
        submit_members(&mut store, &Queue, sweep_id, &[0, 1]).expect("submit");
        assert_eq!(startup(&db).slurm_sweeps, vec![sweep_id]);
        // Member 0's worker (attempt 1) has started: one progress line so far.
        let progress = slurm::member_progress_path(&folder.root, 0, 1);
        std::fs::create_dir_all(progress.parent().expect("run folder")).expect("mkdir");
        let started = "{\"event\":\"started\",\"frames\":40}\n";
        std::fs::write(&progress, started).expect("write");
        drop(store);

        let first = SlurmPoll {
            sweep_id,
            offsets: Vec::new(),
        };
        let updates = poll_slurm(&db, &Queue, &[first]);
        assert_eq!(updates.len(), 1);
        let update = &updates[0];
        assert!(update.error.is_none(), "{:?}", update.error);
        assert!(update.live);
        let running = &update.rows[0];
        assert_eq!(running.status, RunStatus::Running);
        assert_eq!(running.member.job.as_deref(), Some("77_0"));
        assert_eq!(running.node.as_deref(), Some("n1"));
        assert_eq!(
            (running.label.as_str(), running.dataset.as_str()),
            ("grid #0", "fr1_rpy")
        );
        assert_eq!(running.events, vec![ProgressEvent::Started { frames: 40 }]);
        assert_eq!(running.progress_offset, started.len() as u64);
        assert_eq!(update.rows[1].status, RunStatus::Queued);
        assert!(update.rows[1].events.is_empty());
        // The next poll continues after what was read.
        let again = SlurmPoll {
            sweep_id,
            offsets: vec![(0, 1, running.progress_offset)],
        };
        let updates = poll_slurm(&db, &Queue, &[again]);
        assert!(updates[0].rows[0].events.is_empty());
        // A sweep that is not Slurm's is an error of its poll, not of the UI.
        let updates = poll_slurm(
            &db,
            &Queue,
            &[SlurmPoll {
                sweep_id: 999,
                offsets: Vec::new(),
            }],
        );
        assert!(updates[0].error.is_some());
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn dataset_info_names_a_missing_folder() {
        let lines = dataset_info(Some(Path::new("/nonexistent/slamopt-dataset")));
        assert_eq!(lines.len(), 1);
        assert!(
            lines[0].contains("/nonexistent/slamopt-dataset"),
            "{lines:?}"
        );
    }
}
