//! The Runs tab: the queued and running runs of this session and the running runs the database
//! knows of (re-attached on start), each with a progress gauge (frame i/N and ETA), a live
//! tracking-time sparkline, keyframes / map points / loops, per-task time so far, and a live
//! trajectory canvas with the ground truth in another colour. `x` cancels, `Enter` opens the
//! run's log, `v` toggles the current-frame view (half-block thumbnail with tracked keypoints
//! when the worker sends them), `p` cycles the plot plane.
//!
//! Pure state: progress events arrive as messages stamped with the executor's clock.

use std::collections::BTreeMap;
use std::path::PathBuf;

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Clear, Gauge, Paragraph, Wrap};
use ratatui::Frame;

use super::keymap::KeyBinding;
use super::plot::{sparkline_text, PlotPlane, PlotSeries, TrajectoryPlot};
use crate::problems::TaskKind;
use crate::slam::loop_closing::LoopOutcome;
use crate::slam::loop_detection::{LoopDiagnosis, LoopStage};
use crate::slam::system::ProgressEvent;
use crate::slam::tracking::TrackingState;
use crate::store::RunStatus;

/// Where a live run's progress comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunSource {
    /// Started by this session: progress events from its worker's stdout.
    Session,
    /// Found running in the database on start: progress from its heartbeat only.
    Attached,
    /// A member of a Slurm sweep: state from the sweep's shards and Slurm, progress from the
    /// member's progress file on the shared file system.
    Slurm,
}

/// Which member of which Slurm sweep a row shows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SlurmMember {
    /// The sweep.
    pub sweep_id: i64,
    /// The member's position in the sweep's expansion.
    pub member_index: usize,
    /// The attempt shown (a resubmission starts a new one).
    pub attempt: usize,
    /// Its array task (`123_4`), once submitted.
    pub job: Option<String>,
}

/// A grey thumbnail of the current frame with the tracked keypoints (pixel coordinates of the
/// thumbnail).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Thumbnail {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major grey values.
    pub pixels: Vec<u8>,
    /// Tracked keypoints (x, y) in thumbnail pixels.
    pub keypoints: Vec<(f32, f32)>,
}

/// One queued, running or just finished run.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveRun {
    /// Run id (`None` while queued and not yet stored).
    pub run_id: Option<i64>,
    /// The session's ticket of the submission that made this run.
    pub ticket: u64,
    /// Label: method summary.
    pub label: String,
    /// Dataset shown.
    pub dataset: String,
    /// Status.
    pub status: RunStatus,
    /// Where progress comes from.
    pub source: RunSource,
    /// Frames to process (0: not started).
    pub frames_total: usize,
    /// Frames processed.
    pub frames_done: usize,
    /// Seconds since the worker started (executor clock) at the last event.
    pub elapsed_s: f64,
    /// Tracking time per frame, ms.
    pub tracking_ms: Vec<f64>,
    /// Keyframes in the map.
    pub keyframes: usize,
    /// Map points in the map.
    pub map_points: usize,
    /// Loop closures (essential-graph optimizations).
    pub loops: usize,
    /// Frames tracking lost.
    pub lost_events: usize,
    /// Keyframes per loop-detection stage that stopped them (`accepted` for loops).
    pub loop_stages: BTreeMap<LoopStage, usize>,
    /// What the loop detector saw for the last keyframe it was queried for.
    pub last_loop_query: Option<(u32, LoopDiagnosis)>,
    /// Time spent per task so far, ms, and calls.
    pub task_ms: BTreeMap<TaskKind, (f64, usize)>,
    /// Camera positions of tracked frames.
    pub trajectory: Vec<[f64; 3]>,
    /// Ground-truth positions in the run's first-frame coordinates.
    pub ground_truth: Vec<[f64; 3]>,
    /// Tracking state of the last frame.
    pub last_state: Option<TrackingState>,
    /// Current frame thumbnail.
    pub thumbnail: Option<Thumbnail>,
    /// The run's output folder (for the log).
    pub out_dir: Option<PathBuf>,
    /// Error text of a failed run.
    pub error: Option<String>,
    /// Seconds since the last heartbeat (attached runs).
    pub heartbeat_age_s: Option<f64>,
    /// Bytes of the worker's progress file already replayed (attached runs).
    pub progress_offset: u64,
    /// The Slurm sweep member this row shows ([`RunSource::Slurm`] rows).
    pub slurm: Option<SlurmMember>,
}

impl LiveRun {
    /// A run waiting for its worker.
    pub fn queued(ticket: u64, label: String, dataset: String) -> LiveRun {
        LiveRun {
            run_id: None,
            ticket,
            label,
            dataset,
            status: RunStatus::Queued,
            source: RunSource::Session,
            frames_total: 0,
            frames_done: 0,
            elapsed_s: 0.0,
            tracking_ms: Vec::new(),
            keyframes: 0,
            map_points: 0,
            loops: 0,
            lost_events: 0,
            loop_stages: BTreeMap::new(),
            last_loop_query: None,
            task_ms: BTreeMap::new(),
            trajectory: Vec::new(),
            ground_truth: Vec::new(),
            last_state: None,
            thumbnail: None,
            out_dir: None,
            error: None,
            heartbeat_age_s: None,
            progress_offset: 0,
            slurm: None,
        }
    }

    /// Fraction done in 0..=1.
    pub fn fraction(&self) -> f64 {
        if self.frames_total == 0 {
            0.0
        } else {
            (self.frames_done as f64 / self.frames_total as f64).clamp(0.0, 1.0)
        }
    }

    /// Estimated seconds to the end (from the mean time per frame so far).
    pub fn eta_s(&self) -> Option<f64> {
        (self.frames_done > 0 && self.frames_total > self.frames_done).then(|| {
            self.elapsed_s / self.frames_done as f64 * (self.frames_total - self.frames_done) as f64
        })
    }

    /// Whether the run still needs its worker.
    pub fn is_live(&self) -> bool {
        matches!(self.status, RunStatus::Queued | RunStatus::Running)
    }

    fn apply(&mut self, event: &ProgressEvent, elapsed_s: f64) {
        self.elapsed_s = elapsed_s;
        self.status = RunStatus::Running;
        match event {
            ProgressEvent::Started { frames } => self.frames_total = *frames,
            ProgressEvent::Frame(frame) => {
                self.frames_done = frame.index + 1;
                self.tracking_ms.push(frame.tracking_ms);
                self.keyframes = frame.keyframes;
                self.map_points = frame.map_points;
                self.last_state = Some(frame.state);
                if let Some(pose) = frame.pose_twc {
                    self.trajectory.push([pose[0], pose[1], pose[2]]);
                }
            }
            ProgressEvent::Lost { .. } => self.lost_events += 1,
            ProgressEvent::Relocalised { .. } => {}
            ProgressEvent::TaskCall(call) => {
                let entry = self.task_ms.entry(call.report.task).or_insert((0.0, 0));
                entry.0 += call.report.wall_time_s * 1000.0;
                entry.1 += 1;
            }
            ProgressEvent::Thumbnail(thumbnail) => {
                self.thumbnail = Some(Thumbnail {
                    width: thumbnail.width,
                    height: thumbnail.height,
                    pixels: thumbnail.pixels.clone(),
                    keypoints: thumbnail.keypoints.clone(),
                });
            }
            ProgressEvent::Loop(event) => {
                if event.outcome == LoopOutcome::Closed {
                    self.loops += 1;
                }
                if let Some(diagnosis) = &event.diagnosis {
                    *self.loop_stages.entry(diagnosis.stage).or_insert(0) += 1;
                    if diagnosis.stage != LoopStage::TooEarly {
                        self.last_loop_query = Some((event.keyframe, (**diagnosis).clone()));
                    }
                }
            }
            ProgressEvent::Finished { .. } => {}
        }
    }
}

/// `loop detector: score 12 · consistency 3 · accepted 1`: keyframes per stage that stopped
/// them, in stage order, stages without keyframes left out.
pub fn loop_stages_line(stages: &BTreeMap<LoopStage, usize>) -> String {
    let parts: Vec<String> = stages
        .iter()
        .filter(|(_, count)| **count > 0)
        .map(|(stage, count)| format!("{} {count}", stage.name()))
        .collect();
    format!("loop detector: {}", parts.join(" · "))
}

/// `kf 46: best kf 23 score 0.023 (min 0.017), consistency 3/3 → bow-matches (11 < 20)`: one
/// queried keyframe's diagnosis in a line (the stage that stopped it, or `accepted`).
pub fn loop_query_line(keyframe: u32, d: &LoopDiagnosis) -> String {
    let best = match (d.best_candidate, d.best_score) {
        (Some(candidate), Some(score)) => format!(
            "best kf {candidate} score {score:.3} (min {:.3})",
            d.min_score.unwrap_or(0.0)
        ),
        _ => "no unconnected keyframe shares a word".to_string(),
    };
    let detail = match d.stage {
        LoopStage::BowMatches => format!(" ({} BoW matches < 20)", d.best_bow_matches),
        LoopStage::Sim3Inliers => format!(" ({} inliers < 20)", d.best_sim3_inliers),
        LoopStage::ProjectionMatches => format!(" ({} matches < 40)", d.projection_matches),
        _ => String::new(),
    };
    format!(
        "kf {keyframe}: {best}, consistency {}/{} → {}{detail}",
        d.consistency,
        d.consistency_required,
        d.stage.name()
    )
}

/// A run the database says is running (for re-attaching).
#[derive(Clone, Debug, PartialEq)]
pub struct AttachedRun {
    /// Run id.
    pub run_id: i64,
    /// Name.
    pub label: String,
    /// Dataset path.
    pub dataset: String,
    /// Status now.
    pub status: RunStatus,
    /// Seconds since the worker started.
    pub elapsed_s: f64,
    /// Seconds since the last heartbeat.
    pub heartbeat_age_s: Option<f64>,
    /// Output folder.
    pub out_dir: Option<PathBuf>,
    /// Error text.
    pub error: Option<String>,
    /// Progress events read from the worker's progress file since the last poll.
    pub events: Vec<ProgressEvent>,
    /// Bytes of the progress file read so far (where the next poll continues).
    pub progress_offset: u64,
    /// Ground-truth positions of its dataset in the first pose's frame (read once, when the
    /// run is first found; empty on later polls and without ground truth).
    pub ground_truth: Vec<[f64; 3]>,
}

/// What a poll of a re-attached run needs: its id and how far its progress file was read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttachedPoll {
    /// Run id.
    pub run_id: i64,
    /// Bytes of the worker's progress file already replayed.
    pub progress_offset: u64,
}

/// A member of a Slurm sweep as a poll found it.
#[derive(Clone, Debug, PartialEq)]
pub struct SlurmRow {
    /// Which member, which attempt, which array task.
    pub member: SlurmMember,
    /// Row label (sweep name and member).
    pub label: String,
    /// Dataset shown.
    pub dataset: String,
    /// Its state as a run status.
    pub status: RunStatus,
    /// The node it runs or ran on.
    pub node: Option<String>,
    /// Its run in the database, once collected.
    pub run_id: Option<i64>,
    /// The worker's run folder (its log and progress file).
    pub out_dir: Option<PathBuf>,
    /// The error text, or what Slurm says.
    pub detail: Option<String>,
    /// Seconds since the member's worker started (0 when unknown).
    pub elapsed_s: f64,
    /// Progress events read from the member's progress file since the last poll.
    pub events: Vec<ProgressEvent>,
    /// Bytes of that file read so far.
    pub progress_offset: u64,
}

/// One poll of a Slurm sweep: its members, and whether it is still live.
#[derive(Clone, Debug, PartialEq)]
pub struct SlurmSweepUpdate {
    /// The sweep.
    pub sweep_id: i64,
    /// Its members.
    pub rows: Vec<SlurmRow>,
    /// Whether members may still change (the sweep is pending or running).
    pub live: bool,
    /// Why the poll failed, if it did (Slurm or the database unreachable).
    pub error: Option<String>,
}

/// What a poll of a Slurm sweep needs: the sweep and how far each member attempt's
/// progress file was read.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SlurmPoll {
    /// The sweep.
    pub sweep_id: i64,
    /// (member index, attempt, bytes read) of the rows shown.
    pub offsets: Vec<(usize, usize, u64)>,
}

/// The Runs tab's state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunsState {
    /// Runs in submission order.
    pub runs: Vec<LiveRun>,
    /// Selected run.
    pub selected: usize,
    /// Show the current frame instead of the trajectory.
    pub show_frame: bool,
    /// Plot plane of the trajectory canvas.
    pub plane: PlotPlaneChoice,
    /// The open log (run id, lines).
    pub log: Option<(i64, Vec<String>)>,
    /// Last message.
    pub message: Option<String>,
    /// The Slurm sweeps followed (live ones found on start; dropped when they end).
    pub slurm_sweeps: Vec<i64>,
}

/// A [`PlotPlane`] with a default (xz: the ground plane of camera-frame trajectories).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlotPlaneChoice(pub PlotPlane);

impl Default for PlotPlaneChoice {
    fn default() -> Self {
        PlotPlaneChoice(PlotPlane::Xz)
    }
}

/// Messages of the Runs tab.
#[derive(Clone, Debug, PartialEq)]
pub enum RunsMsg {
    /// Select the next run.
    Down,
    /// Select the previous run.
    Up,
    /// First run.
    Top,
    /// Last run.
    Bottom,
    /// Cancel the selected run (only it, also when it is a sweep's member).
    Cancel,
    /// Cancel the sweep (the whole submission) the selected run belongs to.
    CancelSweep,
    /// A line for the message bar (from the executor).
    Notice(String),
    /// Open the selected run's log.
    OpenLog,
    /// Close the log.
    CloseLog,
    /// Toggle the current-frame view.
    ToggleFrame,
    /// Next plot plane.
    CyclePlane,
    /// Runs of a submission were queued (ticket, labels and dataset of each run).
    Queued {
        /// Submission ticket.
        ticket: u64,
        /// Label of each run.
        labels: Vec<String>,
        /// Dataset shown.
        dataset: String,
    },
    /// A worker of submission `ticket` started run `run_id`.
    Started {
        /// Submission ticket.
        ticket: u64,
        /// Run id.
        run_id: i64,
        /// Output folder.
        out_dir: PathBuf,
    },
    /// A progress event of run `run_id`, `elapsed_s` after its start.
    Event {
        /// Run id.
        run_id: i64,
        /// Seconds since the worker started.
        elapsed_s: f64,
        /// The event.
        event: Box<ProgressEvent>,
    },
    /// Ground truth of run `run_id` in its first-frame coordinates.
    GroundTruth {
        /// Run id.
        run_id: i64,
        /// Positions.
        points: Vec<[f64; 3]>,
    },
    /// A frame thumbnail of run `run_id`.
    Thumbnail {
        /// Run id.
        run_id: i64,
        /// The thumbnail.
        thumbnail: Thumbnail,
    },
    /// Run `run_id` ended.
    Finished {
        /// Run id.
        run_id: i64,
        /// Final status.
        status: RunStatus,
        /// Error text.
        error: Option<String>,
    },
    /// A submission failed before its runs could start (every queued run of the ticket).
    SubmitFailed {
        /// Submission ticket.
        ticket: u64,
        /// Why.
        error: String,
    },
    /// Running runs found in the database (start and polls).
    Attached(Vec<AttachedRun>),
    /// Live Slurm sweeps found in the database on start (to follow).
    SlurmSweeps(Vec<i64>),
    /// Polls of followed Slurm sweeps.
    Slurm(Vec<SlurmSweepUpdate>),
    /// The log text of a run.
    LogLoaded {
        /// Run id.
        run_id: i64,
        /// Lines (or the reason there are none).
        lines: Vec<String>,
    },
}

/// Effects of the Runs tab.
#[derive(Clone, Debug, PartialEq)]
pub enum RunsEffect {
    /// Cancel run `run_id` only: its worker in this session, or a worker of another session
    /// through its process id.
    Cancel(i64),
    /// Cancel the sweep of this session that run `run_id` belongs to: no member starts any more
    /// and the running ones are cancelled.
    CancelSweep(i64),
    /// Cancel one array task (`123_4`) of Slurm sweep `sweep_id` (`scancel`).
    CancelSlurmTask {
        /// The sweep.
        sweep_id: i64,
        /// The array task.
        job: String,
    },
    /// Cancel every job of Slurm sweep `sweep_id` (`scancel`; the sweep becomes interrupted).
    CancelSlurmSweep(i64),
    /// Read `log.txt` of the run.
    LoadLog {
        /// Run id.
        run_id: i64,
        /// Output folder (`None`: ask the database).
        out_dir: Option<PathBuf>,
    },
}

impl RunsState {
    /// Whether any run still needs its worker on this machine (Slurm members run on the
    /// cluster whatever the UI does).
    pub fn has_live_runs(&self) -> bool {
        self.runs
            .iter()
            .any(|r| r.source != RunSource::Slurm && r.is_live())
    }

    /// The followed Slurm sweeps with how far each member's progress was read (to poll).
    pub fn slurm_polls(&self) -> Vec<SlurmPoll> {
        self.slurm_sweeps
            .iter()
            .map(|&sweep_id| SlurmPoll {
                sweep_id,
                offsets: self
                    .runs
                    .iter()
                    .filter_map(|r| r.slurm.as_ref().map(|m| (m, r.progress_offset)))
                    .filter(|(m, _)| m.sweep_id == sweep_id)
                    .map(|(m, offset)| (m.member_index, m.attempt, offset))
                    .collect(),
            })
            .collect()
    }

    /// Applies one poll of a Slurm sweep; returns whether a member reached its end.
    fn apply_slurm(&mut self, update: SlurmSweepUpdate) -> bool {
        if let Some(error) = update.error {
            self.message = Some(format!("Slurm sweep {}: {error}", update.sweep_id));
            return false;
        }
        let mut any_finished = false;
        for row in update.rows {
            let position = self.runs.iter().position(|r| {
                r.slurm.as_ref().is_some_and(|m| {
                    m.sweep_id == row.member.sweep_id && m.member_index == row.member.member_index
                })
            });
            let index = match position {
                // A resubmission is a new attempt: its progress starts afresh.
                Some(index)
                    if self.runs[index].slurm.as_ref().map(|m| m.attempt)
                        == Some(row.member.attempt) =>
                {
                    index
                }
                Some(index) => {
                    self.runs[index] = LiveRun::queued(0, String::new(), String::new());
                    index
                }
                None => {
                    self.runs
                        .push(LiveRun::queued(0, String::new(), String::new()));
                    self.runs.len() - 1
                }
            };
            let run = &mut self.runs[index];
            let was_live = run.slurm.is_some() && run.is_live();
            run.source = RunSource::Slurm;
            for event in &row.events {
                run.apply(event, row.elapsed_s);
            }
            run.elapsed_s = run.elapsed_s.max(row.elapsed_s);
            run.progress_offset = row.progress_offset;
            run.label = match (&row.member.job, &row.node) {
                (Some(job), Some(node)) => format!("{} · {job} on {node}", row.label),
                (Some(job), None) => format!("{} · {job}", row.label),
                _ => row.label.clone(),
            };
            run.dataset = row.dataset;
            run.status = row.status;
            run.run_id = row.run_id;
            run.out_dir = row.out_dir;
            run.error = row.detail;
            run.slurm = Some(row.member);
            any_finished |= was_live && !run.is_live();
        }
        if !update.live {
            self.slurm_sweeps.retain(|&id| id != update.sweep_id);
        }
        any_finished
    }

    /// Ids of the attached runs still running (to poll).
    pub fn attached_live_polls(&self) -> Vec<AttachedPoll> {
        self.runs
            .iter()
            .filter(|r| r.source == RunSource::Attached && r.is_live())
            .filter_map(|r| {
                r.run_id.map(|run_id| AttachedPoll {
                    run_id,
                    progress_offset: r.progress_offset,
                })
            })
            .collect()
    }

    fn by_id(&mut self, run_id: i64) -> Option<&mut LiveRun> {
        self.runs.iter_mut().find(|r| r.run_id == Some(run_id))
    }

    /// The selected run.
    pub fn selected_run(&self) -> Option<&LiveRun> {
        self.runs.get(self.selected)
    }

    /// Applies one message; returns effects and whether a run finished (History refreshes).
    pub fn update(&mut self, msg: RunsMsg) -> (Vec<RunsEffect>, bool) {
        let count = self.runs.len();
        match msg {
            RunsMsg::Down => self.selected = (self.selected + 1).min(count.saturating_sub(1)),
            RunsMsg::Up => self.selected = self.selected.saturating_sub(1),
            RunsMsg::Top => self.selected = 0,
            RunsMsg::Bottom => self.selected = count.saturating_sub(1),
            RunsMsg::Cancel => match self.selected_run() {
                Some(run) if run.is_live() && run.source == RunSource::Slurm => {
                    match run
                        .slurm
                        .as_ref()
                        .and_then(|m| m.job.clone().map(|j| (m.sweep_id, j)))
                    {
                        Some((sweep_id, job)) => {
                            self.message = Some(format!("cancelling Slurm task {job}"));
                            return (vec![RunsEffect::CancelSlurmTask { sweep_id, job }], false);
                        }
                        None => self.message = Some("the member is not submitted yet".into()),
                    }
                }
                Some(run) if run.is_live() => match run.run_id {
                    Some(id) => {
                        self.message = Some(format!("cancelling run {id}"));
                        return (vec![RunsEffect::Cancel(id)], false);
                    }
                    None => self.message = Some("the run has not started yet".into()),
                },
                Some(_) => self.message = Some("the run has ended".into()),
                None => self.message = Some("no run selected".into()),
            },
            RunsMsg::CancelSweep => {
                let Some(selected) = self.selected_run() else {
                    self.message = Some("no run selected".into());
                    return (Vec::new(), false);
                };
                if let Some(member) = selected.slurm.as_ref() {
                    let sweep_id = member.sweep_id;
                    self.message = Some(format!("cancelling Slurm sweep {sweep_id}"));
                    return (vec![RunsEffect::CancelSlurmSweep(sweep_id)], false);
                }
                if selected.source == RunSource::Attached {
                    self.message = Some(
                        "a run of another session: x cancels it, its sweep is not here".into(),
                    );
                    return (Vec::new(), false);
                }
                let ticket = selected.ticket;
                let started = self
                    .runs
                    .iter()
                    .filter(|r| r.ticket == ticket && r.source == RunSource::Session)
                    .find_map(|r| r.run_id.filter(|_| r.is_live()));
                match started {
                    Some(id) => {
                        self.message = Some(format!("cancelling the sweep of run {id}"));
                        return (vec![RunsEffect::CancelSweep(id)], false);
                    }
                    None => self.message = Some("no run of this submission is running".into()),
                }
            }
            RunsMsg::Notice(text) => self.message = Some(text),
            RunsMsg::OpenLog => {
                if let Some(run) = self.selected_run() {
                    if let Some(id) = run.run_id {
                        return (
                            vec![RunsEffect::LoadLog {
                                run_id: id,
                                out_dir: run.out_dir.clone(),
                            }],
                            false,
                        );
                    }
                    self.message = Some("the run has no log yet".into());
                }
            }
            RunsMsg::CloseLog => self.log = None,
            RunsMsg::ToggleFrame => self.show_frame = !self.show_frame,
            RunsMsg::CyclePlane => self.plane = PlotPlaneChoice(self.plane.0.next()),
            RunsMsg::Queued {
                ticket,
                labels,
                dataset,
            } => {
                for label in labels {
                    self.runs
                        .push(LiveRun::queued(ticket, label, dataset.clone()));
                }
            }
            RunsMsg::Started {
                ticket,
                run_id,
                out_dir,
            } => {
                if self.by_id(run_id).is_none() {
                    let slot = self
                        .runs
                        .iter_mut()
                        .find(|r| r.ticket == ticket && r.run_id.is_none());
                    match slot {
                        Some(run) => run.run_id = Some(run_id),
                        None => {
                            let mut run =
                                LiveRun::queued(ticket, format!("run {run_id}"), "".into());
                            run.run_id = Some(run_id);
                            self.runs.push(run);
                        }
                    }
                }
                if let Some(run) = self.by_id(run_id) {
                    run.status = RunStatus::Running;
                    run.out_dir = Some(out_dir);
                }
            }
            RunsMsg::Event {
                run_id,
                elapsed_s,
                event,
            } => {
                if let Some(run) = self.by_id(run_id) {
                    run.apply(&event, elapsed_s);
                }
            }
            RunsMsg::GroundTruth { run_id, points } => {
                if let Some(run) = self.by_id(run_id) {
                    run.ground_truth = points;
                }
            }
            RunsMsg::Thumbnail { run_id, thumbnail } => {
                if let Some(run) = self.by_id(run_id) {
                    run.thumbnail = Some(thumbnail);
                }
            }
            RunsMsg::Finished {
                run_id,
                status,
                error,
            } => {
                if let Some(run) = self.by_id(run_id) {
                    run.status = status;
                    run.error = error;
                }
                return (Vec::new(), true);
            }
            RunsMsg::SubmitFailed { ticket, error } => {
                for run in self
                    .runs
                    .iter_mut()
                    .filter(|r| r.ticket == ticket && r.is_live() && r.run_id.is_none())
                {
                    run.status = RunStatus::Failed;
                    run.error = Some(error.clone());
                }
                self.message = Some(format!("submission failed: {error}"));
            }
            RunsMsg::Attached(found) => {
                let mut any_finished = false;
                for attached in found {
                    let known = self
                        .runs
                        .iter()
                        .position(|r| r.run_id == Some(attached.run_id));
                    let index = match known {
                        Some(index) if self.runs[index].source == RunSource::Attached => index,
                        Some(_) => continue,
                        None if !attached.status.is_final() => {
                            let mut run = LiveRun::queued(
                                0,
                                attached.label.clone(),
                                attached.dataset.clone(),
                            );
                            run.run_id = Some(attached.run_id);
                            run.source = RunSource::Attached;
                            run.out_dir = attached.out_dir.clone();
                            self.runs.push(run);
                            self.runs.len() - 1
                        }
                        None => continue,
                    };
                    let run = &mut self.runs[index];
                    if run.ground_truth.is_empty() {
                        run.ground_truth = attached.ground_truth;
                    }
                    any_finished |= attached.status.is_final() && run.is_live();
                    // Replay the worker's progress since the last poll, then take the
                    // database's word for the status.
                    for event in &attached.events {
                        run.apply(event, attached.elapsed_s);
                    }
                    run.progress_offset = attached.progress_offset;
                    run.status = attached.status;
                    run.elapsed_s = attached.elapsed_s;
                    run.heartbeat_age_s = attached.heartbeat_age_s;
                    run.error = attached.error;
                }
                return (Vec::new(), any_finished);
            }
            RunsMsg::LogLoaded { run_id, lines } => self.log = Some((run_id, lines)),
            RunsMsg::SlurmSweeps(ids) => {
                for id in ids {
                    if !self.slurm_sweeps.contains(&id) {
                        self.slurm_sweeps.push(id);
                    }
                }
            }
            RunsMsg::Slurm(updates) => {
                let mut any_finished = false;
                for update in updates {
                    any_finished |= self.apply_slurm(update);
                }
                return (Vec::new(), any_finished);
            }
        }
        (Vec::new(), false)
    }

    /// The tab's key table.
    pub fn bindings() -> &'static [KeyBinding<RunsMsg>] {
        RUNS_BINDINGS
    }
}

const RUNS_BINDINGS: &[KeyBinding<RunsMsg>] = &[
    KeyBinding {
        keys: &["j", "Down"],
        description: "next run",
        in_footer: false,
        message: RunsMsg::Down,
    },
    KeyBinding {
        keys: &["k", "Up"],
        description: "previous run",
        in_footer: false,
        message: RunsMsg::Up,
    },
    KeyBinding {
        keys: &["g g", "Home"],
        description: "first run",
        in_footer: false,
        message: RunsMsg::Top,
    },
    KeyBinding {
        keys: &["G", "End"],
        description: "last run",
        in_footer: false,
        message: RunsMsg::Bottom,
    },
    KeyBinding {
        keys: &["x"],
        description: "cancel run",
        in_footer: true,
        message: RunsMsg::Cancel,
    },
    KeyBinding {
        keys: &["X"],
        description: "cancel the run's whole sweep",
        in_footer: false,
        message: RunsMsg::CancelSweep,
    },
    KeyBinding {
        keys: &["Enter"],
        description: "open log",
        in_footer: true,
        message: RunsMsg::OpenLog,
    },
    KeyBinding {
        keys: &["v"],
        description: "frame / trajectory view",
        in_footer: true,
        message: RunsMsg::ToggleFrame,
    },
    KeyBinding {
        keys: &["p"],
        description: "plot plane xy/xz/yz",
        in_footer: false,
        message: RunsMsg::CyclePlane,
    },
];

/// `m:ss` of a duration in seconds.
pub fn format_duration(seconds: f64) -> String {
    let total = seconds.max(0.0).round() as u64;
    format!("{}:{:02}", total / 60, total % 60)
}

fn status_color(status: RunStatus) -> Color {
    match status {
        RunStatus::Done => Color::Green,
        RunStatus::Running => Color::Cyan,
        RunStatus::Queued => Color::Yellow,
        RunStatus::Lost => Color::Magenta,
        _ => Color::Red,
    }
}

/// Draws the Runs tab.
pub fn render_runs(state: &RunsState, frame: &mut Frame, area: Rect) {
    if state.runs.is_empty() {
        let text = vec![
            Line::from("No runs in this session."),
            Line::from("Press 1 (Configure) and r to queue a run; running runs of other sessions appear here."),
        ];
        frame.render_widget(
            Paragraph::new(text).block(Block::default().borders(Borders::ALL).title("runs")),
            area,
        );
        return;
    }
    let compact = area.height < 30;
    let list_height = (state.runs.len() as u16 + 2).min(if compact { 6 } else { 10 });
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(list_height),
            Constraint::Length(1),
            Constraint::Min(6),
        ])
        .split(area);
    let list: Vec<Line> = state
        .runs
        .iter()
        .enumerate()
        .map(|(i, run)| {
            let id = run
                .run_id
                .map_or_else(|| "   -".to_string(), |id| format!("{id:>4}"));
            let progress = if run.frames_total > 0 {
                format!("{}/{}", run.frames_done, run.frames_total)
            } else if run.source == RunSource::Attached {
                run.heartbeat_age_s
                    .map_or_else(|| "attached".into(), |a| format!("heartbeat {a:.0}s ago"))
            } else if run.source == RunSource::Slurm {
                "slurm".into()
            } else {
                String::new()
            };
            let style = if i == state.selected {
                Style::default().add_modifier(Modifier::REVERSED)
            } else {
                Style::default()
            };
            Line::from(vec![
                Span::styled(format!("{id} "), style),
                Span::styled(
                    format!("{:<9}", run.status.as_str()),
                    Style::default().fg(status_color(run.status)),
                ),
                Span::raw(format!("{progress:>9}  {}  {}", run.label, run.dataset)),
            ])
        })
        .collect();
    frame.render_widget(
        Paragraph::new(list).block(Block::default().borders(Borders::ALL).title("queue")),
        rows[0],
    );
    let Some(run) = state.selected_run() else {
        return;
    };
    let eta = run
        .eta_s()
        .map_or_else(String::new, |s| format!(", ETA {}", format_duration(s)));
    let label = format!(
        "frame {}/{}  {}{eta}",
        run.frames_done,
        run.frames_total,
        format_duration(run.elapsed_s)
    );
    frame.render_widget(
        Gauge::default()
            .gauge_style(Style::default().fg(status_color(run.status)))
            .ratio(run.fraction())
            .label(label),
        rows[1],
    );
    let columns = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Percentage(45), Constraint::Percentage(55)])
        .split(rows[2]);
    let spark_width = usize::from(columns[0].width.saturating_sub(2));
    let mut stats = vec![
        Line::from(format!(
            "keyframes {}  points {}  loops {}  lost {}",
            run.keyframes, run.map_points, run.loops, run.lost_events
        )),
        Line::from(format!(
            "tracking ms: last {:.1}  mean {:.1}",
            run.tracking_ms.last().copied().unwrap_or(0.0),
            mean(&run.tracking_ms)
        )),
        Line::from(Span::styled(
            sparkline_text(&run.tracking_ms, spark_width),
            Style::default().fg(Color::Cyan),
        )),
    ];
    if !run.loop_stages.is_empty() {
        stats.push(Line::from(loop_stages_line(&run.loop_stages)));
    }
    if let Some((keyframe, diagnosis)) = &run.last_loop_query {
        stats.push(Line::from(Span::styled(
            loop_query_line(*keyframe, diagnosis),
            Style::default().fg(Color::DarkGray),
        )));
    }
    for (task, (ms, calls)) in &run.task_ms {
        stats.push(Line::from(format!(
            "{:<16}{:>5} calls {:>9.1} ms",
            task.key(),
            calls,
            ms
        )));
    }
    if let Some(error) = &run.error {
        stats.push(Line::from(Span::styled(
            error.lines().next().unwrap_or("").to_string(),
            Style::default().fg(Color::Red),
        )));
    }
    frame.render_widget(
        Paragraph::new(stats)
            .wrap(Wrap { trim: false })
            .block(Block::default().borders(Borders::ALL).title("live")),
        columns[0],
    );
    if state.show_frame {
        render_thumbnail(run.thumbnail.as_ref(), frame, columns[1]);
    } else {
        let mut series = vec![PlotSeries {
            name: "estimate",
            points: &run.trajectory,
            color: Color::Cyan,
        }];
        if !run.ground_truth.is_empty() {
            series.insert(
                0,
                PlotSeries {
                    name: "ground truth",
                    points: &run.ground_truth,
                    color: Color::DarkGray,
                },
            );
        }
        frame.render_widget(
            TrajectoryPlot {
                series,
                plane: state.plane.0,
                title: "trajectory",
            },
            columns[1],
        );
    }
    if let Some((run_id, lines)) = &state.log {
        let popup = centered(area, 90, 80);
        frame.render_widget(Clear, popup);
        let skip = lines
            .len()
            .saturating_sub(usize::from(popup.height.saturating_sub(2)));
        let text: Vec<Line> = lines
            .iter()
            .skip(skip)
            .map(|l| Line::from(l.clone()))
            .collect();
        frame.render_widget(
            Paragraph::new(text).block(
                Block::default()
                    .borders(Borders::ALL)
                    .title(format!("log of run {run_id} (Esc closes)")),
            ),
            popup,
        );
    }
}

fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        0.0
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

/// A rectangle of `percent_x` × `percent_y` of `area`, centred.
pub fn centered(area: Rect, percent_x: u16, percent_y: u16) -> Rect {
    let width = area.width * percent_x / 100;
    let height = area.height * percent_y / 100;
    Rect {
        x: area.x + (area.width - width) / 2,
        y: area.y + (area.height - height) / 2,
        width,
        height,
    }
}

/// Draws a thumbnail in half-block characters (two grey pixels per cell, `▀` with foreground
/// the upper and background the lower pixel, in the 16-colour grey ramp), keypoints as `+`.
fn render_thumbnail(thumbnail: Option<&Thumbnail>, frame: &mut Frame, area: Rect) {
    let block = Block::default().borders(Borders::ALL).title("frame");
    let inner = block.inner(area);
    frame.render_widget(block, area);
    let Some(t) = thumbnail.filter(|t| t.width > 0 && t.height > 0) else {
        frame.render_widget(
            Paragraph::new("no frame received yet (the worker sends one every few frames)"),
            inner,
        );
        return;
    };
    let cols = usize::from(inner.width).min(t.width);
    let rows = usize::from(inner.height).min(t.height.div_ceil(2));
    if cols == 0 || rows == 0 {
        return;
    }
    let grey = |x: usize, y: usize| -> Color {
        let sx = (x * t.width / cols).min(t.width - 1);
        let sy = (y * t.height / (rows * 2)).min(t.height - 1);
        let value = t.pixels.get(sy * t.width + sx).copied().unwrap_or(0);
        match value {
            0..=63 => Color::Black,
            64..=127 => Color::DarkGray,
            128..=191 => Color::Gray,
            _ => Color::White,
        }
    };
    let buffer = frame.buffer_mut();
    for row in 0..rows {
        for col in 0..cols {
            let position = (inner.x + col as u16, inner.y + row as u16);
            if let Some(cell) = buffer.cell_mut(position) {
                cell.set_symbol("▀")
                    .set_fg(grey(col, row * 2))
                    .set_bg(grey(col, row * 2 + 1));
            }
        }
    }
    for &(x, y) in &t.keypoints {
        let col = (x as usize * cols / t.width).min(cols - 1);
        let row = (y as usize * rows * 2 / t.height / 2).min(rows - 1);
        let position = (inner.x + col as u16, inner.y + row as u16);
        if let Some(cell) = buffer.cell_mut(position) {
            cell.set_symbol("+").set_fg(Color::LightGreen);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::loop_closing::LoopEvent;
    use crate::slam::system::FrameResult;

    fn frame_event(index: usize, pose: Option<[f64; 7]>) -> ProgressEvent {
        ProgressEvent::Frame(FrameResult {
            index,
            timestamp: index as f64 * 0.1,
            state: TrackingState::Ok,
            tracking_ms: 10.0 + index as f64,
            mapping_ms: 1.0,
            keyframe: false,
            keyframes: 3,
            map_points: 120,
            tracked_points: 80,
            pose_twc: pose,
            relocalised: false,
            loop_ms: 0.0,
        })
    }

    fn started_state() -> RunsState {
        let mut state = RunsState::default();
        state.update(RunsMsg::Queued {
            ticket: 1,
            labels: vec!["default (lm/g2o)".into()],
            dataset: "desk".into(),
        });
        state.update(RunsMsg::Started {
            ticket: 1,
            run_id: 7,
            out_dir: PathBuf::from("/tmp/runs/7"),
        });
        state
    }

    #[test]
    fn events_move_the_gauge_and_the_eta() {
        let mut state = started_state();
        assert_eq!(state.runs[0].status, RunStatus::Running);
        state.update(RunsMsg::Event {
            run_id: 7,
            elapsed_s: 0.0,
            event: Box::new(ProgressEvent::Started { frames: 40 }),
        });
        state.update(RunsMsg::Event {
            run_id: 7,
            elapsed_s: 2.0,
            event: Box::new(frame_event(9, Some([1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0]))),
        });
        let run = &state.runs[0];
        assert_eq!((run.frames_done, run.frames_total), (10, 40));
        assert!((run.fraction() - 0.25).abs() < 1e-12);
        assert!((run.eta_s().expect("eta") - 6.0).abs() < 1e-12);
        assert_eq!(run.trajectory, vec![[1.0, 2.0, 3.0]]);
        assert_eq!(run.tracking_ms, vec![19.0]);
        assert!(state.has_live_runs());
        let (_, finished) = state.update(RunsMsg::Finished {
            run_id: 7,
            status: RunStatus::Done,
            error: None,
        });
        assert!(finished);
        assert!(!state.has_live_runs());
    }

    #[test]
    fn x_cancels_one_member_and_shift_x_the_whole_sweep() {
        let mut state = RunsState::default();
        state.update(RunsMsg::Queued {
            ticket: 4,
            labels: vec!["a".into(), "b".into(), "c".into()],
            dataset: "d".into(),
        });
        state.update(RunsMsg::Started {
            ticket: 4,
            run_id: 20,
            out_dir: PathBuf::from("/o/20"),
        });
        state.update(RunsMsg::Started {
            ticket: 4,
            run_id: 21,
            out_dir: PathBuf::from("/o/21"),
        });
        state.selected = 1;
        assert_eq!(
            state.update(RunsMsg::Cancel).0,
            vec![RunsEffect::Cancel(21)]
        );
        // The third member has not started: X still reaches the sweep through a started one.
        state.selected = 2;
        assert_eq!(state.update(RunsMsg::Cancel).0, Vec::new());
        assert_eq!(
            state.update(RunsMsg::CancelSweep).0,
            vec![RunsEffect::CancelSweep(20)]
        );
        state.update(RunsMsg::Notice("run 7: SIGTERM sent".into()));
        assert_eq!(state.message.as_deref(), Some("run 7: SIGTERM sent"));
    }

    #[test]
    fn cancel_and_log_need_a_started_selected_run() {
        let mut state = RunsState::default();
        assert_eq!(state.update(RunsMsg::Cancel).0, Vec::new());
        state.update(RunsMsg::Queued {
            ticket: 2,
            labels: vec!["a".into()],
            dataset: "d".into(),
        });
        assert_eq!(state.update(RunsMsg::Cancel).0, Vec::new());
        assert_eq!(state.update(RunsMsg::OpenLog).0, Vec::new());
        state.update(RunsMsg::Started {
            ticket: 2,
            run_id: 3,
            out_dir: PathBuf::from("/o"),
        });
        assert_eq!(state.update(RunsMsg::Cancel).0, vec![RunsEffect::Cancel(3)]);
        assert_eq!(
            state.update(RunsMsg::OpenLog).0,
            vec![RunsEffect::LoadLog {
                run_id: 3,
                out_dir: Some(PathBuf::from("/o"))
            }]
        );
        state.update(RunsMsg::LogLoaded {
            run_id: 3,
            lines: vec!["hello".into()],
        });
        assert!(state.log.is_some());
        state.update(RunsMsg::CloseLog);
        assert!(state.log.is_none());
    }

    #[test]
    fn task_calls_loops_ground_truth_thumbnail_view_and_plane() {
        use crate::problems::{Backend, TaskOutcome, TaskReport};
        use crate::slam::optimizer::{CallSite, TaskCall};
        use crate::solver::{LinearSolverKind, Method, Schedule};
        let mut state = started_state();
        let report = TaskReport {
            task: TaskKind::EssentialGraph,
            backend: Backend::Native,
            method: Method::LevenbergMarquardt,
            schedule: Schedule::G2o,
            linear_solver: LinearSolverKind::SparseCholesky,
            wall_time_s: 0.5,
            cpu_time_s: 0.5,
            rounds: Vec::new(),
            iterations: 20,
            initial_cost: 1.0,
            final_cost: 0.5,
            vertices: 10,
            edges: 20,
            inliers: 20,
            outliers: 0,
            outcome: TaskOutcome::Completed,
            termination: None,
        };
        let call = TaskCall {
            sequence: 0,
            site: CallSite::default(),
            report,
        };
        state.update(RunsMsg::Event {
            run_id: 7,
            elapsed_s: 1.0,
            event: Box::new(ProgressEvent::TaskCall(call)),
        });
        assert_eq!(state.runs[0].loops, 0, "a task call alone is not a loop");
        for outcome in [LoopOutcome::Rejected, LoopOutcome::Closed] {
            let event = LoopEvent {
                keyframe: 12,
                frame_index: 300,
                candidates: 2,
                consistent: 1,
                verified_attempts: 1,
                outcome,
                diagnosis: Some(Box::new(LoopDiagnosis {
                    stage: if outcome == LoopOutcome::Closed {
                        LoopStage::Accepted
                    } else {
                        LoopStage::BowMatches
                    },
                    best_candidate: Some(1),
                    best_score: Some(0.0234),
                    min_score: Some(0.017),
                    consistency: 3,
                    consistency_required: 3,
                    best_bow_matches: 11,
                    ..LoopDiagnosis::default()
                })),
                reason: None,
                loop_keyframe: Some(1),
                inliers: 40,
                matched_points: 80,
                correction_translation: 0.1,
                correction_rotation_deg: 1.0,
                correction_scale: 1.0,
                fused_points: 10,
                essential_graph_edges: 30,
                task_ms: BTreeMap::new(),
                task_outcomes: BTreeMap::new(),
                failures: Vec::new(),
                total_ms: 5.0,
            };
            state.update(RunsMsg::Event {
                run_id: 7,
                elapsed_s: 1.0,
                event: Box::new(ProgressEvent::Loop(event)),
            });
        }
        assert_eq!(state.runs[0].loops, 1, "only a closed loop counts");
        assert_eq!(
            loop_stages_line(&state.runs[0].loop_stages),
            "loop detector: bow-matches 1 · accepted 1"
        );
        let (keyframe, diagnosis) = state.runs[0].last_loop_query.clone().expect("queried");
        assert_eq!(
            loop_query_line(keyframe, &diagnosis),
            "kf 12: best kf 1 score 0.023 (min 0.017), consistency 3/3 → accepted"
        );
        let rejected = LoopDiagnosis {
            stage: LoopStage::BowMatches,
            ..diagnosis
        };
        assert!(
            loop_query_line(12, &rejected).ends_with("→ bow-matches (11 BoW matches < 20)"),
            "{}",
            loop_query_line(12, &rejected)
        );
        assert_eq!(
            state.runs[0].task_ms.get(&TaskKind::EssentialGraph),
            Some(&(500.0, 1))
        );
        state.update(RunsMsg::GroundTruth {
            run_id: 7,
            points: vec![[0.0; 3]],
        });
        assert_eq!(state.runs[0].ground_truth.len(), 1);
        state.update(RunsMsg::Thumbnail {
            run_id: 7,
            thumbnail: Thumbnail {
                width: 2,
                height: 2,
                pixels: vec![0, 255, 255, 0],
                keypoints: vec![(1.0, 1.0)],
            },
        });
        assert!(state.runs[0].thumbnail.is_some());
        state.update(RunsMsg::ToggleFrame);
        assert!(state.show_frame);
        state.update(RunsMsg::CyclePlane);
        assert_ne!(state.plane, PlotPlaneChoice::default());
    }

    #[test]
    fn attached_runs_are_added_once_and_followed_to_their_end() {
        let mut state = RunsState::default();
        let attached = AttachedRun {
            run_id: 11,
            label: "other session".into(),
            dataset: "/d".into(),
            status: RunStatus::Running,
            elapsed_s: 5.0,
            heartbeat_age_s: Some(1.0),
            out_dir: None,
            error: None,
            events: Vec::new(),
            progress_offset: 0,
            ground_truth: vec![[0.0, 0.0, 0.0], [0.5, 0.0, 0.1]],
        };
        state.update(RunsMsg::Attached(vec![attached.clone()]));
        // Later polls carry no ground truth: the first one's stays for the plot.
        state.update(RunsMsg::Attached(vec![AttachedRun {
            ground_truth: Vec::new(),
            ..attached.clone()
        }]));
        assert_eq!(state.runs.len(), 1);
        assert_eq!(state.runs[0].ground_truth, attached.ground_truth);
        let polls = |state: &RunsState| -> Vec<(i64, u64)> {
            state
                .attached_live_polls()
                .iter()
                .map(|p| (p.run_id, p.progress_offset))
                .collect()
        };
        assert_eq!(polls(&state), vec![(11, 0)]);
        // The worker's progress file replays into the gauge; the next poll continues after it.
        let frame = |index: usize| {
            ProgressEvent::Frame(crate::slam::system::FrameResult {
                index,
                timestamp: index as f64,
                state: TrackingState::Ok,
                tracking_ms: 10.0,
                mapping_ms: 0.0,
                loop_ms: 0.0,
                keyframe: false,
                keyframes: 2,
                map_points: 300,
                tracked_points: 100,
                pose_twc: None,
                relocalised: false,
            })
        };
        state.update(RunsMsg::Attached(vec![AttachedRun {
            events: vec![ProgressEvent::Started { frames: 40 }, frame(0), frame(1)],
            progress_offset: 321,
            ..attached.clone()
        }]));
        let run = &state.runs[0];
        assert_eq!((run.frames_done, run.frames_total), (2, 40));
        assert_eq!(run.tracking_ms.len(), 2);
        assert_eq!(run.status, RunStatus::Running);
        assert_eq!(polls(&state), vec![(11, 321)]);
        let (_, finished) = state.update(RunsMsg::Attached(vec![AttachedRun {
            status: RunStatus::Done,
            ..attached
        }]));
        assert!(finished);
        assert!(state.attached_live_polls().is_empty());
    }

    #[test]
    fn slurm_members_are_rows_followed_to_the_end_of_their_sweep() {
        let row = |member_index: usize, attempt: usize, status: RunStatus| SlurmRow {
            member: SlurmMember {
                sweep_id: 4,
                member_index,
                attempt,
                job: Some(format!("77_{member_index}")),
            },
            label: format!("grid #{member_index}"),
            dataset: "fr1".into(),
            status,
            node: (status == RunStatus::Running).then(|| "n1".to_string()),
            run_id: None,
            out_dir: None,
            detail: None,
            elapsed_s: 3.0,
            events: Vec::new(),
            progress_offset: 0,
        };
        let mut state = RunsState::default();
        state.update(RunsMsg::SlurmSweeps(vec![4, 4]));
        assert_eq!(state.slurm_sweeps, vec![4]);
        let mut running = row(0, 1, RunStatus::Running);
        running.events = vec![ProgressEvent::Started { frames: 40 }];
        running.progress_offset = 31;
        let update = |rows, live| {
            RunsMsg::Slurm(vec![SlurmSweepUpdate {
                sweep_id: 4,
                rows,
                live,
                error: None,
            }])
        };
        state.update(update(vec![running, row(1, 1, RunStatus::Queued)], true));
        state.update(update(vec![row(0, 1, RunStatus::Running)], true));
        assert_eq!(state.runs.len(), 2, "one row per member");
        assert_eq!(state.runs[0].label, "grid #0 · 77_0 on n1");
        assert_eq!(state.runs[0].frames_total, 40);
        assert_eq!(
            state.slurm_polls(),
            vec![SlurmPoll {
                sweep_id: 4,
                offsets: vec![(0, 1, 0), (1, 1, 0)]
            }]
        );
        // The cluster runs them whatever the UI does: quitting does not ask.
        assert!(!state.has_live_runs());
        // x cancels the selected member's array task, X the whole Slurm sweep.
        let (effects, _) = state.update(RunsMsg::Cancel);
        assert_eq!(
            effects,
            vec![RunsEffect::CancelSlurmTask {
                sweep_id: 4,
                job: "77_0".into()
            }]
        );
        let (effects, _) = state.update(RunsMsg::CancelSweep);
        assert_eq!(effects, vec![RunsEffect::CancelSlurmSweep(4)]);
        // A resubmission (attempt 2) starts the member's progress afresh.
        let (_, finished) = state.update(update(vec![row(0, 2, RunStatus::Queued)], true));
        assert!(!finished);
        assert_eq!(state.runs[0].frames_total, 0);
        assert_eq!(state.runs[0].slurm.as_ref().map(|m| m.attempt), Some(2));
        // Members that end refresh History; a sweep that ended is no longer followed.
        let (_, finished) = state.update(update(
            vec![row(0, 2, RunStatus::Done), row(1, 1, RunStatus::Failed)],
            false,
        ));
        assert!(finished);
        assert!(state.slurm_polls().is_empty());
        // A failed poll says why and keeps the rows.
        state.update(RunsMsg::SlurmSweeps(vec![5]));
        state.update(RunsMsg::Slurm(vec![SlurmSweepUpdate {
            sweep_id: 5,
            rows: Vec::new(),
            live: true,
            error: Some("squeue: not found".into()),
        }]));
        assert!(state
            .message
            .as_deref()
            .is_some_and(|m| m.contains("squeue")));
        assert_eq!(state.runs.len(), 2);
    }

    #[test]
    fn a_failed_submission_fails_its_queued_runs_and_selection_stays_in_bounds() {
        let mut state = RunsState::default();
        state.update(RunsMsg::Queued {
            ticket: 5,
            labels: vec!["a".into(), "b".into()],
            dataset: "d".into(),
        });
        state.update(RunsMsg::SubmitFailed {
            ticket: 5,
            error: "no dataset".into(),
        });
        assert!(state.runs.iter().all(|r| r.status == RunStatus::Failed));
        state.update(RunsMsg::Bottom);
        assert_eq!(state.selected, 1);
        state.update(RunsMsg::Down);
        assert_eq!(state.selected, 1);
        state.update(RunsMsg::Top);
        state.update(RunsMsg::Up);
        assert_eq!(state.selected, 0);
    }
}
