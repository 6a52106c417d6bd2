//! The child side of a run (`slamopt run --worker ...`): marks the run `running` with its pid,
//! heartbeats into the database every [`HEARTBEAT_INTERVAL`] from a thread of its own, runs the
//! SLAM system through a [`SlamEngine`] (progress events as JSON lines on stdout), and at the
//! end stores everything: frame timings, task calls, the camera and keyframe trajectories
//! (database and `trajectory.txt` / `keyframes.txt`), APE (SE(3) for RGB-D and stereo, Sim(3)
//! for monocular) and RPE against the dataset's ground truth, the run metrics, the capture
//! files, and the final status (`done`, `lost`, `cancelled` or `failed` with its error).
//! Everything it says also goes to `log.txt` in the run's folder.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::dataset::{open_sequence, open_sequence_as, DatasetKind, Sensor, Sequence, Settings};
use crate::eval::{self, Alignment, EvalOptions, Pose, RpeOptions, Trajectory};
use crate::geometry::SE3;
use crate::problems::capture::Capture;
use crate::slam::optimizer::TaskCall;
use crate::solver::CancelToken;
use crate::store::{
    EvaluationRecord, FrameTiming, Metric, RunMetrics, RunStatus, Store, StoreError,
    TrajectoryKind, TrajectoryRecord, TumRow,
};

use super::config::{ConfigFileError, ExperimentConfig, SensorChoice, SettingsOverrides};
use super::metrics::{frame_metrics, process_usage};

/// How often a worker writes its heartbeat.
pub const HEARTBEAT_INTERVAL: Duration = Duration::from_secs(2);

/// Association tolerance of the run's APE/RPE (s).
pub const EVAL_T_MAX_DIFF: f64 = 0.01;

/// What a SLAM run produced, in the runner's terms (the system's `RunOutputs` converts into it).
#[derive(Clone, Debug, Default)]
pub struct RunResults {
    /// Camera-to-world pose of every tracked frame, with its stamp.
    pub trajectory: Vec<(f64, SE3)>,
    /// Camera-to-world pose of every keyframe of the final map, with its stamp.
    pub keyframe_trajectory: Vec<(f64, SE3)>,
    /// Tracking time and state of every processed frame.
    pub frames: Vec<FrameTiming>,
    /// Every task call, in call order.
    pub task_calls: Vec<TaskCall>,
    /// The captured task instances (capture on), in call order.
    pub captures: Vec<Capture>,
    /// Keyframes in the final map.
    pub keyframes: usize,
    /// Map points in the final map.
    pub map_points: usize,
    /// Loops closed.
    pub loops: Option<usize>,
    /// What loop closing did for every keyframe it processed (written to `loops.json`).
    pub loop_events: Vec<crate::slam::loop_closing::LoopEvent>,
    /// Total local-mapping time (ms).
    pub mapping_ms: f64,
    /// Total loop-closing time (ms), when loop closing ran.
    pub loop_ms: Option<f64>,
    /// Times tracking was lost.
    pub lost_events: usize,
    /// Remarks for the run's log (e.g. frames whose processing failed).
    pub notes: Vec<String>,
}

impl RunResults {
    /// Whether the last processed frame was tracked (a run whose tracking ends lost is `lost`).
    pub fn ends_tracked(&self) -> bool {
        self.frames.last().is_some_and(|frame| frame.tracked)
    }
}

/// Everything a [`SlamEngine`] needs to run one sequence.
#[derive(Debug)]
pub struct EngineInput<'a> {
    /// The run's configuration.
    pub config: &'a ExperimentConfig,
    /// The dataset.
    pub sequence: &'a Sequence,
    /// Calibration and ORB settings with the configuration's overrides applied.
    pub settings: &'a Settings,
    /// The sensor configuration.
    pub sensor: Sensor,
}

/// Runs the SLAM system over a sequence. The real one is [`super::slam_engine::SystemEngine`];
/// the seam lets the worker's bookkeeping be tested on its own.
pub trait SlamEngine {
    /// Runs `input`, calling `emit` with every progress event (already as JSON) and stopping
    /// between frames when `cancel` is triggered (returning the results so far).
    fn run(
        &self,
        input: &EngineInput<'_>,
        emit: &mut dyn FnMut(serde_json::Value),
        cancel: &CancelToken,
    ) -> Result<RunResults, String>;
}

/// Errors of the worker's own bookkeeping (the SLAM run's errors become a `failed` status).
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The database refused a read or write.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The configuration file is invalid.
    #[error(transparent)]
    Config(#[from] ConfigFileError),
    /// A file of the run could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

/// The worker's command-line arguments.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WorkerArgs {
    /// The run (already stored by the parent).
    pub run_id: i64,
    /// The database.
    pub db_path: PathBuf,
    /// The run's `config.json`.
    pub config_path: PathBuf,
    /// The run's output folder.
    pub out_dir: PathBuf,
    /// The sweep member the run belongs to.
    pub sweep_member: Option<i64>,
}

/// Appends lines to `log.txt` and echoes them on stderr.
#[derive(Debug)]
struct RunLog {
    file: Option<std::fs::File>,
}

impl RunLog {
    fn open(out_dir: &Path) -> RunLog {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(out_dir.join("log.txt"))
            .ok();
        RunLog { file }
    }

    fn line(&mut self, text: &str) {
        eprintln!("{text}");
        if let Some(file) = self.file.as_mut() {
            // The log is best effort; the database holds the results and the error text.
            let _ = writeln!(file, "{text}");
        }
    }
}

/// The progress copy in a run's output folder: every progress event except frame thumbnails,
/// one JSON object per line as on the worker's stdout, so that a UI attaching to a running run
/// later (its parent's pipe is gone) can replay the progress so far.
pub const PROGRESS_FILE: &str = "progress.jsonl";

/// Writes the [`PROGRESS_FILE`]; best effort like the log (the results go to the database).
struct ProgressCopy {
    file: Option<std::fs::File>,
}

impl ProgressCopy {
    fn create(out_dir: &Path) -> ProgressCopy {
        ProgressCopy {
            file: std::fs::File::create(out_dir.join(PROGRESS_FILE)).ok(),
        }
    }

    fn write(&mut self, event: &serde_json::Value) {
        // Thumbnails are large and only the current one is ever shown.
        if event.get("event").and_then(serde_json::Value::as_str) == Some("thumbnail") {
            return;
        }
        if let Some(file) = self.file.as_mut() {
            // One write per line, so a reader never sees half an event followed by another.
            let _ = file.write_all(format!("{event}\n").as_bytes());
        }
    }
}

/// Writes a heartbeat for `run_id` every [`HEARTBEAT_INTERVAL`] on its own connection until
/// dropped.
#[derive(Debug)]
struct Heartbeat {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Heartbeat {
    fn start(db_path: &Path, run_id: i64) -> Heartbeat {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let path = db_path.to_path_buf();
        let thread = std::thread::spawn(move || {
            let Ok(mut store) = Store::open_existing(&path) else {
                return;
            };
            let step = Duration::from_millis(100);
            let mut last = Instant::now();
            while !flag.load(Ordering::SeqCst) {
                std::thread::sleep(step);
                if last.elapsed() >= HEARTBEAT_INTERVAL {
                    // A missed beat is retried at the next interval (busy database).
                    let _ = store.heartbeat(run_id);
                    last = Instant::now();
                }
            }
        });
        Heartbeat {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Applies the configuration's ORB overrides to the dataset's settings.
pub fn apply_overrides(settings: &mut Settings, overrides: &SettingsOverrides) {
    let orb = &mut settings.orb;
    if let Some(n) = overrides.orb_features {
        orb.n_features = u32::try_from(n).unwrap_or(u32::MAX);
    }
    if let Some(levels) = overrides.pyramid_levels {
        orb.n_levels = u32::try_from(levels).unwrap_or(u32::MAX);
    }
    if let Some(scale) = overrides.scale_factor {
        orb.scale_factor = scale;
    }
    if let Some(threshold) = overrides.fast_initial_threshold {
        orb.ini_th_fast = threshold;
    }
    if let Some(threshold) = overrides.fast_min_threshold {
        orb.min_th_fast = threshold;
    }
}

/// The sensor a configuration runs `sequence` with: its choice, or the dataset's default for
/// `auto`; an error naming `sensor` when the dataset cannot provide it.
pub fn resolve_sensor(
    choice: SensorChoice,
    sequence: &Sequence,
    source_name: &str,
) -> Result<Sensor, ConfigFileError> {
    let sensor = match choice {
        SensorChoice::Auto => return Ok(sequence.default_sensor()),
        SensorChoice::Mono => Sensor::Monocular,
        SensorChoice::Rgbd => Sensor::RgbD,
        SensorChoice::Stereo => Sensor::Stereo,
    };
    if sequence.sensors.contains(&sensor) {
        Ok(sensor)
    } else {
        let available: Vec<String> = sequence.sensors.iter().map(ToString::to_string).collect();
        Err(ConfigFileError::Invalid {
            source_name: source_name.to_string(),
            field: "sensor".into(),
            reason: format!(
                "{} has no {sensor} data (available: {})",
                sequence.root.display(),
                available.join(", ")
            ),
        })
    }
}

/// Opens `dir` for `choice`: as recognised, and when that view has no stereo pair but the
/// folder also holds an EuRoC-like `mav0/` (as `slamopt dataset synth` writes), `--sensor
/// stereo` opens that one. Returns the sequence and the resolved sensor; errors are bad input.
pub fn open_for_sensor(
    dir: &Path,
    choice: SensorChoice,
    source_name: &str,
) -> Result<(Sequence, Sensor), WorkerSetupError> {
    let sequence = open_sequence(dir, None)?;
    let wants_stereo = choice == SensorChoice::Stereo;
    if wants_stereo
        && !sequence.sensors.contains(&Sensor::Stereo)
        && sequence.kind != DatasetKind::Euroc
        && dir.join("mav0").is_dir()
    {
        let euroc = open_sequence_as(dir, Some(DatasetKind::Euroc), None)?;
        let sensor = resolve_sensor(choice, &euroc, source_name)?;
        return Ok((euroc, sensor));
    }
    let sensor = resolve_sensor(choice, &sequence, source_name)?;
    Ok((sequence, sensor))
}

/// Why a dataset cannot be opened for a run (both are bad input).
#[derive(Debug, thiserror::Error)]
pub enum WorkerSetupError {
    /// The dataset folder is unreadable or malformed.
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    /// The configuration asks for a sensor the dataset lacks.
    #[error(transparent)]
    Config(#[from] ConfigFileError),
}

impl WorkerSetupError {
    /// Whether the error is caused by bad input (exit status 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            WorkerSetupError::Dataset(e) => e.is_bad_input(),
            WorkerSetupError::Config(e) => e.is_bad_input(),
        }
    }
}

/// The sensor choice matching a resolved sensor.
pub fn sensor_choice(sensor: Sensor) -> SensorChoice {
    match sensor {
        Sensor::Monocular => SensorChoice::Mono,
        Sensor::RgbD => SensorChoice::Rgbd,
        Sensor::Stereo => SensorChoice::Stereo,
    }
}

/// The TUM rows of a camera-to-world trajectory.
pub fn tum_rows(poses: &[(f64, SE3)]) -> Vec<TumRow> {
    poses
        .iter()
        .map(|(stamp, pose)| {
            let [tx, ty, tz, qx, qy, qz, qw] = pose.to_storage();
            TumRow {
                stamp: *stamp,
                translation: [tx, ty, tz],
                quaternion_xyzw: [qx, qy, qz, qw],
            }
        })
        .collect()
}

/// TUM text (`stamp tx ty tz qx qy qz qw`, full precision) of the rows.
pub fn tum_file_text(rows: &[TumRow]) -> String {
    let mut text = String::new();
    for row in rows {
        let [x, y, z] = row.translation;
        let [qx, qy, qz, qw] = row.quaternion_xyzw;
        text.push_str(&format!(
            "{:.6} {x:.9} {y:.9} {z:.9} {qx:.9} {qy:.9} {qz:.9} {qw:.9}\n",
            row.stamp
        ));
    }
    text
}

/// The evaluator's trajectory of TUM rows.
fn eval_trajectory(source: &Path, rows: &[TumRow]) -> Trajectory {
    let poses = rows
        .iter()
        .map(|row| {
            let [qx, qy, qz, qw] = row.quaternion_xyzw;
            let [x, y, z] = row.translation;
            Pose::from_quaternion_wxyz([qw, qx, qy, qz], nalgebra::Vector3::new(x, y, z))
        })
        .collect();
    let stamps = rows.iter().map(|row| row.stamp).collect();
    Trajectory::new(source, poses, Some(stamps))
}

/// APE (SE(3) alignment, Sim(3) for monocular) and RPE (1 frame, same alignment) of the camera
/// trajectory against the sequence's ground truth; `Ok(None)` when the dataset has none.
pub fn evaluate_against_ground_truth(
    sequence: &Sequence,
    sensor: Sensor,
    trajectory_file: &Path,
    rows: &[TumRow],
) -> Result<Option<[EvaluationRecord; 2]>, eval::EvalError> {
    let Some(ground_truth) = sequence.ground_truth.as_ref() else {
        return Ok(None);
    };
    let reference = ground_truth.read()?;
    let estimate = eval_trajectory(trajectory_file, rows);
    let options = EvalOptions {
        alignment: if sensor == Sensor::Monocular {
            Alignment::Sim3
        } else {
            Alignment::Se3
        },
        t_max_diff: EVAL_T_MAX_DIFF,
        ..EvalOptions::default()
    };
    let ape = eval::ape(&reference, &estimate, &options)?;
    let rpe = eval::rpe(&reference, &estimate, &options, &RpeOptions::default())?;
    let reference_path = Some(ground_truth.path.display().to_string());
    let record = |metric, evaluation| {
        EvaluationRecord::from_evaluation(
            metric,
            evaluation,
            options.t_max_diff,
            options.t_offset,
            reference_path.clone(),
        )
    };
    Ok(Some([record(Metric::Ape, &ape), record(Metric::Rpe, &rpe)]))
}

fn write_file(path: &Path, text: &str) -> Result<(), WorkerError> {
    std::fs::write(path, text).map_err(|source| WorkerError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Stores what a run produced (frame timings, task calls, trajectories and their files, capture
/// files, APE/RPE, metrics) and returns its final status: `cancelled` when `cancelled`, `lost`
/// when tracking did not end tracked, else `done`. A failed evaluation (e.g. too few matched
/// poses) is logged, not fatal.
fn store_results(
    store: &mut Store,
    args: &WorkerArgs,
    sequence: &Sequence,
    sensor: Sensor,
    results: &RunResults,
    cancelled: bool,
    log: &mut RunLog,
) -> Result<RunStatus, WorkerError> {
    let run_id = args.run_id;
    store.insert_frame_timings(run_id, &results.frames)?;
    let reports: Vec<_> = results
        .task_calls
        .iter()
        .map(|c| c.report.clone())
        .collect();
    store.insert_task_calls(run_id, &reports)?;

    let camera_rows = tum_rows(&results.trajectory);
    let keyframe_rows = tum_rows(&results.keyframe_trajectory);
    let trajectory_file = args.out_dir.join("trajectory.txt");
    let keyframe_file = args.out_dir.join("keyframes.txt");
    write_file(&trajectory_file, &tum_file_text(&camera_rows))?;
    write_file(&keyframe_file, &tum_file_text(&keyframe_rows))?;
    for (kind, file, rows) in [
        (
            TrajectoryKind::Camera,
            &trajectory_file,
            camera_rows.clone(),
        ),
        (TrajectoryKind::Keyframe, &keyframe_file, keyframe_rows),
    ] {
        store.insert_trajectory(
            run_id,
            &TrajectoryRecord {
                kind,
                file_path: Some(file.display().to_string()),
                rows,
            },
        )?;
    }

    if !results.captures.is_empty() {
        let dir = args.out_dir.join("captures");
        std::fs::create_dir_all(&dir).map_err(|source| WorkerError::Io {
            path: dir.clone(),
            source,
        })?;
        for (index, capture) in results.captures.iter().enumerate() {
            let path = dir.join(format!("{index:05}_{}.json", capture.task.key()));
            if let Err(error) = capture.write(&path) {
                log.line(&format!("warning: capture {}: {error}", path.display()));
            }
        }
    }

    if results.loops.is_some() {
        if let Err(error) = super::loop_report::write_loop_file(&args.out_dir, &results.loop_events)
        {
            log.line(&format!("warning: {error}"));
        }
    }

    let mut metrics = RunMetrics {
        keyframes: Some(results.keyframes),
        map_points: Some(results.map_points),
        loops: results.loops,
        mapping_ms: Some(results.mapping_ms),
        loop_ms: results.loop_ms,
        ..frame_metrics(&results.frames)
    };
    if camera_rows.len() >= 2 {
        match evaluate_against_ground_truth(sequence, sensor, &trajectory_file, &camera_rows) {
            Ok(Some(records)) => {
                metrics.est_path_length = Some(records[0].est_path_length);
                metrics.ref_path_length = Some(records[0].ref_path_length);
                for record in &records {
                    store.insert_evaluation(run_id, record)?;
                }
                log.line(&format!(
                    "APE rmse {:.6} m ({} matched, {}), RPE rmse {:.6} m",
                    records[0].rmse, records[0].matched, records[0].alignment, records[1].rmse
                ));
            }
            Ok(None) => log.line("no ground truth: APE/RPE not computed"),
            Err(error) => log.line(&format!("warning: APE/RPE not computed: {error}")),
        }
    } else {
        log.line("fewer than 2 tracked frames: APE/RPE not computed");
    }
    match process_usage(None) {
        Ok(usage) => {
            metrics.cpu_user_s = Some(usage.cpu_user_s);
            metrics.cpu_sys_s = Some(usage.cpu_sys_s);
            metrics.peak_rss_mb = Some(usage.peak_rss_mb);
        }
        Err(error) => log.line(&format!("warning: CPU/memory not measured: {error}")),
    }
    store.set_run_metrics(run_id, &metrics)?;
    Ok(if cancelled {
        RunStatus::Cancelled
    } else if results.ends_tracked() {
        RunStatus::Done
    } else {
        RunStatus::Lost
    })
}

/// Writes one progress line on stdout. A parent that went away (closed pipe) does not stop
/// the run: the results still go to the database.
fn emit_line(stdout: &Mutex<std::io::Stdout>, value: &serde_json::Value) {
    if let Ok(mut out) = stdout.lock() {
        let _ = writeln!(out, "{value}").and_then(|()| out.flush());
    }
}

/// Runs the worker of `args.run_id` with `engine`; `cancel` is triggered by the caller (a
/// `cancel` line on stdin, SIGINT/SIGTERM). Returns the final status stored. Errors of the run
/// (dataset, SLAM, storing results) are stored as status `failed` with their text; only
/// when even that is impossible (no database) does this return an error.
pub fn run_worker(
    args: &WorkerArgs,
    engine: &dyn SlamEngine,
    cancel: &CancelToken,
) -> Result<RunStatus, WorkerError> {
    let mut store = Store::open_existing(&args.db_path)?;
    store.start_run(args.run_id, std::process::id())?;
    let mut log = RunLog::open(&args.out_dir);
    log.line(&format!(
        "run {} started (pid {}), config {}",
        args.run_id,
        std::process::id(),
        args.config_path.display()
    ));
    let heartbeat = Heartbeat::start(&args.db_path, args.run_id);
    let outcome = execute(&mut store, args, engine, cancel, &mut log);
    drop(heartbeat);
    let (status, error) = match outcome {
        Ok(status) => (status, None),
        Err(text) => (RunStatus::Failed, Some(text)),
    };
    if let Some(text) = &error {
        log.line(&format!("run failed: {text}"));
    }
    store.finish_run(args.run_id, status, error.as_deref())?;
    if let Some(member) = args.sweep_member {
        store.set_sweep_member_status(member, status)?;
    }
    log.line(&format!("run {} {status}", args.run_id));
    Ok(status)
}

/// The run itself; an error is the run's error text.
fn execute(
    store: &mut Store,
    args: &WorkerArgs,
    engine: &dyn SlamEngine,
    cancel: &CancelToken,
    log: &mut RunLog,
) -> Result<RunStatus, String> {
    let config = ExperimentConfig::from_file(&args.config_path).map_err(|e| e.to_string())?;
    let source_name = args.config_path.display().to_string();
    let dataset = config.dataset.clone().ok_or_else(|| {
        format!("{source_name}: dataset: missing (the parent resolves the default dataset)")
    })?;
    let (sequence, sensor) =
        open_for_sensor(&dataset, config.sensor, &source_name).map_err(|e| e.to_string())?;
    let mut settings = sequence.settings.clone();
    apply_overrides(&mut settings, &config.settings);
    log.line(&format!(
        "dataset {} ({} frames), sensor {sensor}, mode {:?}, seed {}",
        dataset.display(),
        sequence.frames_for(sensor).len(),
        config.mode,
        config.seed
    ));
    let stdout = Mutex::new(std::io::stdout());
    let mut progress_copy = ProgressCopy::create(&args.out_dir);
    let started = Instant::now();
    let results = engine.run(
        &EngineInput {
            config: &config,
            sequence: &sequence,
            settings: &settings,
            sensor,
        },
        &mut |event| {
            emit_line(&stdout, &event);
            progress_copy.write(&event);
        },
        cancel,
    )?;
    for note in &results.notes {
        log.line(note);
    }
    log.line(&format!(
        "{} frames in {:.1} s: {} tracked, {} keyframes, {} map points, {} task calls",
        results.frames.len(),
        started.elapsed().as_secs_f64(),
        results.frames.iter().filter(|f| f.tracked).count(),
        results.keyframes,
        results.map_points,
        results.task_calls.len()
    ));
    store_results(
        store,
        args,
        &sequence,
        sensor,
        &results,
        cancel.is_cancelled(),
        log,
    )
    .map_err(|e| format!("storing the results: {e}"))
}

/// A test engine for the worker and the Slurm shards: no SLAM, the ground truth replayed.
#[cfg(test)]
pub(crate) mod test_engine {
    use super::*;

    /// Replays the sequence's ground truth as the "estimate", the last `untracked` frames lost.
    pub(crate) struct GroundTruthEngine {
        /// Frames at the end reported lost.
        pub untracked: usize,
    }

    impl SlamEngine for GroundTruthEngine {
        fn run(
            &self,
            input: &EngineInput<'_>,
            emit: &mut dyn FnMut(serde_json::Value),
            _cancel: &CancelToken,
        ) -> Result<RunResults, String> {
            let gt = input
                .sequence
                .ground_truth
                .as_ref()
                .ok_or("no ground truth")?;
            let reference =
                eval::read_trajectory(&gt.path, gt.format).map_err(|e| e.to_string())?;
            let stamps = reference.stamps.clone().unwrap_or_default();
            let tracked = reference.len() - self.untracked;
            emit(serde_json::json!({"event": "started", "frames": reference.len()}));
            let mut results = RunResults::default();
            for (index, (pose, stamp)) in reference.poses.iter().zip(&stamps).enumerate() {
                let ok = index < tracked;
                results.frames.push(FrameTiming {
                    frame_index: index,
                    stamp: *stamp,
                    tracking_ms: 1.0 + index as f64,
                    tracked: ok,
                });
                if ok {
                    let matrix = pose.to_matrix();
                    results.trajectory.push((*stamp, SE3::from_matrix(&matrix)));
                }
            }
            results.keyframes = 2;
            results.map_points = 10;
            results.keyframe_trajectory = results.trajectory[..2].to_vec();
            // Loop closing ran on both keyframes, too early to query the database.
            results.loops = Some(0);
            results.loop_events = (0..2)
                .map(|k| {
                    let mut event = crate::slam::loop_closing::LoopEvent::new(
                        crate::slam::keyframe::KeyFrameId(k),
                        k as usize,
                    );
                    event.diagnosis = Some(Box::default());
                    event
                })
                .collect();
            Ok(results)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::test_engine::GroundTruthEngine;
    use super::*;
    use crate::dataset::synth::{SceneKind, SynthOptions};
    use crate::experiment::default_dataset::ensure_synthetic;
    use crate::experiment::runner::{prepare_run, RunRequest};

    fn setup(name: &str) -> (PathBuf, Store, WorkerArgs) {
        let root =
            std::env::temp_dir().join(format!("slamopt-worker-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let options = SynthOptions {
            scene: SceneKind::Desk,
            frames: Some(6),
            stereo: false,
            ..SynthOptions::default()
        };
        let data = ensure_synthetic(&root.join("desk6"), &options, &|_, _| {}).expect("synth");
        let db = root.join("db.sqlite");
        let mut store = Store::open(&db).expect("db");
        let config = ExperimentConfig {
            dataset: Some(data),
            sensor: SensorChoice::Rgbd,
            settings: SettingsOverrides {
                orb_features: Some(500),
                ..SettingsOverrides::default()
            },
            ..ExperimentConfig::default()
        };
        let run = prepare_run(&mut store, &config, &RunRequest::default()).expect("prepare");
        let args = WorkerArgs {
            run_id: run.run_id,
            db_path: db,
            config_path: run.config_path,
            out_dir: run.out_dir,
            sweep_member: None,
        };
        (root, store, args)
    }

    #[test]
    fn worker_stores_trajectories_evaluation_metrics_and_status() {
        let (_root, store, args) = setup("done");
        let status = run_worker(
            &args,
            &GroundTruthEngine { untracked: 0 },
            &CancelToken::new(),
        )
        .expect("worker");
        assert_eq!(status, RunStatus::Done);
        let run = store.get_run(args.run_id).expect("run");
        assert_eq!(run.status, RunStatus::Done);
        assert!(run.pid.is_some() && run.heartbeat_at.is_some());
        let evaluations = store.evaluations(args.run_id).expect("evaluations");
        assert_eq!(evaluations.len(), 2);
        let ape = &evaluations[0];
        assert_eq!(ape.metric, Metric::Ape);
        assert_eq!(ape.matched, 6);
        assert_eq!(ape.alignment, "with SE(3) Umeyama alignment");
        assert!(ape.rmse < 1e-6, "ground truth against itself: {}", ape.rmse);
        let metrics = store
            .run_metrics(args.run_id)
            .expect("metrics")
            .expect("stored");
        assert_eq!(metrics.frames, Some(6));
        assert_eq!(metrics.tracked_frames, Some(6));
        assert_eq!(metrics.tracking_ms_max, Some(6.0));
        assert_eq!(metrics.keyframes, Some(2));
        assert!(metrics.cpu_user_s.is_some() && metrics.peak_rss_mb.is_some());
        let text = std::fs::read_to_string(args.out_dir.join("trajectory.txt")).expect("file");
        assert_eq!(text.lines().count(), 6);
        let keyframes = store
            .trajectory(args.run_id, TrajectoryKind::Keyframe)
            .expect("keyframes")
            .expect("stored");
        assert_eq!(keyframes.rows.len(), 2);
        assert_eq!(store.frame_timings(args.run_id).expect("timings").len(), 6);
        // Every loop event goes to loops.json; the run JSON summarises it.
        let events = crate::experiment::loop_report::read_loop_file(&args.out_dir)
            .expect("readable")
            .expect("written");
        assert_eq!(events.len(), 2);
        let json = crate::experiment::report::run_json(&store, &run).expect("run json");
        assert_eq!(json["loop_detection"]["keyframes"], 2);
        assert_eq!(json["loop_detection"]["stages"]["too-early"], 2);
        assert_eq!(json["loops"], 0);
        // A rendered dataset without a vocabulary choice runs with the synthetic one.
        assert_eq!(
            run.provenance.vocabulary.as_deref(),
            Some("builtin:synthetic")
        );
        assert_eq!(
            run.provenance.vocabulary_hash.as_ref().map(String::len),
            Some(16)
        );
        // The progress copy holds the same events as stdout, for a UI attaching later.
        let progress = std::fs::read_to_string(args.out_dir.join(PROGRESS_FILE)).expect("file");
        let first: serde_json::Value =
            serde_json::from_str(progress.lines().next().expect("a line")).expect("json");
        assert_eq!(first["event"], "started");
    }

    #[test]
    fn the_progress_copy_skips_thumbnails() {
        let dir =
            std::env::temp_dir().join(format!("slamopt-progress-copy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("mkdir");
        let mut copy = ProgressCopy::create(dir.as_path());
        copy.write(&serde_json::json!({"event": "started", "frames": 3}));
        copy.write(&serde_json::json!({"event": "thumbnail", "width": 1}));
        copy.write(&serde_json::json!({"event": "lost", "frame": 2}));
        let text = std::fs::read_to_string(dir.as_path().join(PROGRESS_FILE)).expect("file");
        let events: Vec<&str> = text.lines().collect();
        assert_eq!(events.len(), 2, "{text}");
        assert!(events[1].contains("lost"));
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn a_track_that_ends_lost_is_a_lost_run_and_a_cancel_is_cancelled() {
        let (_root, mut store, args) = setup("lost");
        let status = run_worker(
            &args,
            &GroundTruthEngine { untracked: 2 },
            &CancelToken::new(),
        )
        .expect("worker");
        assert_eq!(status, RunStatus::Lost);
        let metrics = store
            .run_metrics(args.run_id)
            .expect("metrics")
            .expect("stored");
        assert_eq!(
            (metrics.tracked_frames, metrics.lost_frames),
            (Some(4), Some(2))
        );
        assert_eq!(store.evaluations(args.run_id).expect("eval")[0].matched, 4);

        // A second run of the same configuration, cancelled (here: before it starts).
        let config = ExperimentConfig::from_file(&args.config_path).expect("config");
        let run = prepare_run(&mut store, &config, &RunRequest::default()).expect("prepare");
        let second = WorkerArgs {
            run_id: run.run_id,
            config_path: run.config_path,
            out_dir: run.out_dir,
            ..args.clone()
        };
        let cancel = CancelToken::new();
        cancel.cancel();
        let status =
            run_worker(&second, &GroundTruthEngine { untracked: 0 }, &cancel).expect("worker");
        assert_eq!(status, RunStatus::Cancelled);
        assert_eq!(
            store.get_run(second.run_id).expect("run").status,
            RunStatus::Cancelled
        );
    }

    #[test]
    fn an_engine_error_is_a_failed_run_with_its_text() {
        struct Failing;
        impl SlamEngine for Failing {
            fn run(
                &self,
                _: &EngineInput<'_>,
                _: &mut dyn FnMut(serde_json::Value),
                _: &CancelToken,
            ) -> Result<RunResults, String> {
                Err("frame 3: broken image".into())
            }
        }
        let (_root, store, args) = setup("failed");
        let status = run_worker(&args, &Failing, &CancelToken::new()).expect("worker");
        assert_eq!(status, RunStatus::Failed);
        let run = store.get_run(args.run_id).expect("run");
        assert_eq!(run.error.as_deref(), Some("frame 3: broken image"));
    }

    #[test]
    fn overrides_and_sensor_resolution() {
        let mut settings = Settings::preset("TUM1").expect("preset");
        apply_overrides(
            &mut settings,
            &SettingsOverrides {
                orb_features: Some(1500),
                pyramid_levels: Some(4),
                scale_factor: Some(1.5),
                fast_initial_threshold: Some(30),
                fast_min_threshold: Some(5),
            },
        );
        let orb = &settings.orb;
        assert_eq!(
            (
                orb.n_features,
                orb.n_levels,
                orb.scale_factor,
                orb.ini_th_fast,
                orb.min_th_fast
            ),
            (1500, 4, 1.5, 30, 5)
        );
        let (root, _store, args) = setup("sensor");
        let config = ExperimentConfig::from_file(&args.config_path).expect("config");
        let data = config.dataset.expect("dataset");
        let (_, sensor) = open_for_sensor(&data, SensorChoice::Auto, "c").expect("auto");
        assert_eq!(sensor, Sensor::RgbD);
        let (_, sensor) = open_for_sensor(&data, SensorChoice::Mono, "c").expect("mono");
        assert_eq!(sensor, Sensor::Monocular);
        // Rendered without the stereo pair: stereo is refused, naming the field.
        let message = open_for_sensor(&data, SensorChoice::Stereo, "c.json")
            .expect_err("no stereo")
            .to_string();
        assert!(message.contains("c.json: sensor"), "{message}");
        let _ = std::fs::remove_dir_all(root);
    }
}
