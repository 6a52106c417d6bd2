//! The SLAM system: owns the map, tracking, local mapping, the ORB extractors and the
//! vocabulary, and turns images into a trajectory (ORB-SLAM2's `System`).
//!
//! Per frame, [`System::track`] extracts ORB features with the extractors the settings describe
//! (monocular: an initial extractor with twice the features until the map is initialised, as
//! ORB-SLAM2's `mpIniORBextractor`; stereo: one extractor per image), runs [`Tracking::track`]
//! (which computes the bag-of-words vector when it needs it) and hands a new keyframe to
//! [`LocalMapping`]:
//! - [`ExecutionMode::Deterministic`] (default): local mapping runs right after the tracking
//!   step in the same thread, so a configuration on a dataset always gives the same result;
//!   the frame's tracking time covers the tracking step only (design.md §3);
//! - [`ExecutionMode::Concurrent`]: local mapping runs on its own thread as in ORB-SLAM2; the
//!   map and the task runner sit behind one mutex with the keyframe queue; tracking learns
//!   [`MappingStatus`] from the queue and, when it inserts a keyframe, raises the abort flag
//!   of the local BA in progress ([`TaskControl::cancel`]).
//!
//! With [`SystemConfig::loop_closing`] (default on) every keyframe local mapping processed goes
//! to the [`LoopCloser`]: in deterministic mode right after local mapping in the same thread
//! (detection, correction and the loop global BA synchronously); in concurrent mode on a
//! loop-closing thread that detects and corrects under the map lock (local mapping waits, as
//! ORB-SLAM2's `RequestStop`) and runs each loop's global BA on a thread of its own over a copy
//! of the map, outside the lock; a new loop aborts it (`mbStopGBA`), and a finished one is
//! applied with ORB-SLAM2's propagation to the keyframes and points created meanwhile. Every
//! [`LoopEvent`] is a [`ProgressEvent::Loop`] and part of [`RunOutputs::loops`].
//!
//! [`System::finish`] builds the final trajectory as ORB-SLAM2's `SaveTrajectoryTUM`: every
//! tracked frame's pose is its reference keyframe's (final) pose composed with the relative
//! pose recorded when it was tracked; a reference keyframe culled since is followed up the
//! spanning tree; lost frames are skipped. [`run_sequence`] runs a whole
//! [`crate::dataset::Sequence`].

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::dataset::frames::FrameOptions;
use crate::dataset::{DatasetError, Sensor, Sequence, Settings};
use crate::features::vocabulary::{Vocabulary, VocabularyError};
use crate::features::{ImageError, ImageView, OrbError, OrbExtractor, OrbParams};
use crate::geometry::SE3;
use crate::problems::ba_types::GlobalBaOutput;
use crate::problems::capture::Capture;
use crate::problems::task::{ConfigError, TaskConfigs, TaskControl, TaskOutcome, TaskReport};
use crate::slam::frame::{DepthMap, Frame, FrameCamera, FrameError};
use crate::slam::keyframe::{KeyFrameId, NewKeyFrame};
use crate::slam::local_mapping::{LocalMapping, LocalMappingError, LocalMappingParams};
use crate::slam::loop_closing::{
    apply_global_ba, GlobalBaJob, LoopCloser, LoopClosingParams, LoopEvent, LoopOutcome,
};
use crate::slam::loop_detection::{LoopClosingError, LoopDetectionOptions};
use crate::slam::map::{Map, MapStatistics};
use crate::slam::optimizer::{CallSite, TaskCall, TaskCallError, TaskRunner};
use crate::slam::tracking::{
    MappingStatus, TrackOutcome, Tracking, TrackingError, TrackingOptions, TrackingParams,
    TrackingState,
};
use crate::solver::CancelToken;

/// The default vocabulary of camera sequences (`builtin:real`), relative to the crate root.
pub const DEFAULT_VOCABULARY_PATH: &str = "datasets/vocabulary/real-orb-k10-l5.voc";

/// Loads the default vocabulary of camera sequences (the built-in copy of
/// [`DEFAULT_VOCABULARY_PATH`]; rendered sequences default to `builtin:synthetic`, see
/// [`crate::slam::vocabularies`]).
pub fn load_default_vocabulary() -> Result<Vocabulary, VocabularyError> {
    crate::slam::vocabularies::default_source_for(None)
        .load()
        .map(|loaded| loaded.vocabulary)
}

/// How tracking and local mapping are scheduled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExecutionMode {
    /// Tracking and local mapping interleaved in one thread: reproducible results.
    #[default]
    Deterministic,
    /// Local mapping on its own thread, as ORB-SLAM2 (realistic timing; results may vary).
    Concurrent,
}

/// What a [`System`] runs.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SystemConfig {
    /// Sensor configuration.
    pub sensor: Sensor,
    /// Scheduling of tracking and local mapping.
    pub mode: ExecutionMode,
    /// The solver of each of the six tasks.
    pub tasks: TaskConfigs,
    /// Keep every task instance for replay.
    pub capture: bool,
    /// Seed of every RANSAC.
    pub seed: u64,
    /// Run ORB-SLAM2's loop closing after local mapping (default on).
    pub loop_closing: bool,
    /// Run the `rotation_graph` task as the initialiser of each loop's `essential_graph`
    /// (default off; see [`crate::slam::loop_closing`]).
    pub rotation_graph: bool,
    /// Loop-detection choices (ORB-SLAM2's by default).
    pub loop_detection: LoopDetectionOptions,
    /// Tracking choices (ORB-SLAM2's by default).
    pub tracking: TrackingOptions,
}

impl SystemConfig {
    /// Deterministic mode, default task solvers, no capture, seed 0, loop closing on without
    /// the rotation-graph initialiser.
    pub fn new(sensor: Sensor) -> Self {
        SystemConfig {
            sensor,
            mode: ExecutionMode::Deterministic,
            tasks: TaskConfigs::default(),
            capture: false,
            seed: 0,
            loop_closing: true,
            rotation_graph: false,
            loop_detection: LoopDetectionOptions::default(),
            tracking: TrackingOptions::default(),
        }
    }

    /// The loop closer's parameters for this configuration.
    pub fn loop_closing_params(&self) -> LoopClosingParams {
        LoopClosingParams {
            enabled: self.loop_closing,
            rotation_graph: self.rotation_graph,
            detection: self.loop_detection,
            ..LoopClosingParams::for_sensor(self.sensor, self.seed)
        }
    }
}

/// The images of one frame.
#[derive(Clone, Copy, Debug)]
pub enum FrameImages<'a> {
    /// One grey image.
    Monocular(ImageView<'a>),
    /// A grey image and its registered depth map.
    Rgbd(ImageView<'a>, DepthMap<'a>),
    /// A rectified left/right pair.
    Stereo(ImageView<'a>, ImageView<'a>),
}

impl FrameImages<'_> {
    fn sensor(&self) -> Sensor {
        match self {
            FrameImages::Monocular(_) => Sensor::Monocular,
            FrameImages::Rgbd(..) => Sensor::RgbD,
            FrameImages::Stereo(..) => Sensor::Stereo,
        }
    }
}

/// What happened to one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameResult {
    /// 0-based index of the frame in the input.
    pub index: usize,
    /// Stamp in seconds.
    pub timestamp: f64,
    /// Tracking state after the frame.
    pub state: TrackingState,
    /// Wall time of the tracking step (frame construction, BoW, tracking) in ms.
    pub tracking_ms: f64,
    /// Wall time of local mapping run for this frame's keyframe in ms (deterministic mode;
    /// concurrent mode: the keyframes local mapping finished since the previous frame).
    pub mapping_ms: f64,
    /// Wall time of loop closing for this frame's keyframe in ms (deterministic mode; 0 in
    /// concurrent mode, where loop closing has its own thread).
    #[serde(default)]
    pub loop_ms: f64,
    /// Whether the frame became a keyframe.
    pub keyframe: bool,
    /// Keyframes in the map after the frame.
    pub keyframes: usize,
    /// Map points in the map after the frame.
    pub map_points: usize,
    /// Inlier map-point matches of the frame.
    pub tracked_points: usize,
    /// Camera-to-world pose when tracked: `tx ty tz qx qy qz qw`.
    pub pose_twc: Option<[f64; 7]>,
    /// Whether the frame was relocalised.
    pub relocalised: bool,
}

/// Progress of a run, for the runner and the UI.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "kebab-case")]
pub enum ProgressEvent {
    /// The run starts with this many frames.
    Started {
        /// Frames to process.
        frames: usize,
    },
    /// A frame was processed.
    Frame(FrameResult),
    /// Tracking was lost at this frame (emitted once per loss).
    Lost {
        /// Frame index.
        index: usize,
        /// Frame stamp.
        timestamp: f64,
    },
    /// Tracking was regained by relocalisation.
    Relocalised {
        /// Frame index.
        index: usize,
    },
    /// An optimization task was called.
    TaskCall(TaskCall),
    /// Loop closing processed a keyframe (candidates, verification, correction, task times).
    Loop(LoopEvent),
    /// A downscaled copy of a frame with its tracked keypoints, every
    /// [`THUMBNAIL_EVERY`]-th frame (for the terminal UI's frame view).
    Thumbnail(FrameThumbnail),
    /// The run ended.
    Finished {
        /// Frames tracked.
        tracked: usize,
        /// Frames not tracked (lost or not initialised).
        lost: usize,
    },
}

/// Every how many frames [`run_sequence`] sends a [`ProgressEvent::Thumbnail`].
pub const THUMBNAIL_EVERY: usize = 5;

/// The largest thumbnail: 80 × 48 grey pixels (an 80-column terminal in half blocks).
pub const THUMBNAIL_MAX: (usize, usize) = (80, 48);

/// A frame downscaled by box filtering, with the tracked keypoints in thumbnail pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameThumbnail {
    /// Frame index.
    pub index: usize,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major grey values.
    pub pixels: Vec<u8>,
    /// Tracked keypoints (x, y) in thumbnail pixels.
    pub keypoints: Vec<(f32, f32)>,
}

impl FrameThumbnail {
    /// Downscales `image` (keeping its aspect ratio) to fit `max_size`, averaging the source
    /// pixels of each thumbnail pixel; `keypoints` are in full-image pixels.
    pub fn from_image(
        index: usize,
        image: &ImageView<'_>,
        keypoints: &[(f32, f32)],
        max_size: (usize, usize),
    ) -> FrameThumbnail {
        let (source_width, source_height) = (image.width(), image.height());
        if source_width == 0 || source_height == 0 || max_size.0 == 0 || max_size.1 == 0 {
            return FrameThumbnail {
                index,
                width: 0,
                height: 0,
                pixels: Vec::new(),
                keypoints: Vec::new(),
            };
        }
        let scale = (max_size.0 as f64 / source_width as f64)
            .min(max_size.1 as f64 / source_height as f64)
            .min(1.0);
        let width = ((source_width as f64 * scale).round() as usize).clamp(1, max_size.0);
        let height = ((source_height as f64 * scale).round() as usize).clamp(1, max_size.1);
        let source = image.pixels();
        let mut pixels = Vec::with_capacity(width * height);
        for y in 0..height {
            let (y0, y1) = (y * source_height / height, (y + 1) * source_height / height);
            for x in 0..width {
                let (x0, x1) = (x * source_width / width, (x + 1) * source_width / width);
                let mut sum = 0u64;
                for row in y0..y1.max(y0 + 1) {
                    for column in x0..x1.max(x0 + 1) {
                        sum += u64::from(source[row * source_width + column]);
                    }
                }
                let count = ((y1.max(y0 + 1) - y0) * (x1.max(x0 + 1) - x0)) as u64;
                pixels.push((sum / count) as u8);
            }
        }
        let (sx, sy) = (
            width as f32 / source_width as f32,
            height as f32 / source_height as f32,
        );
        FrameThumbnail {
            index,
            width,
            height,
            pixels,
            keypoints: keypoints.iter().map(|&(x, y)| (x * sx, y * sy)).collect(),
        }
    }
}

/// Everything a run produced.
#[derive(Clone, Debug)]
pub struct RunOutputs {
    /// Camera-to-world pose of every tracked frame (stamp, `T_wc`), ORB-SLAM2's
    /// `SaveTrajectoryTUM`.
    pub trajectory: Vec<(f64, SE3)>,
    /// Camera-to-world pose of every keyframe left in the map (stamp, `T_wc`).
    pub keyframe_trajectory: Vec<(f64, SE3)>,
    /// Per-frame results.
    pub frames: Vec<FrameResult>,
    /// Every task call, in order.
    pub task_calls: Vec<TaskCall>,
    /// Captured task instances (empty unless capture is on).
    pub captures: Vec<Capture>,
    /// Frames at which tracking was lost (index, stamp).
    pub lost_events: Vec<(usize, f64)>,
    /// Map statistics at the end.
    pub map: MapStatistics,
    /// Total local-mapping wall time in ms.
    pub mapping_ms_total: f64,
    /// Frames whose tracking or mapping step failed with an error (index, message); each such
    /// frame counts as lost.
    pub failures: Vec<(usize, String)>,
    /// CPU time of the tracking step per frame in ms (the tracking thread's CPU time over the
    /// same span as [`FrameResult::tracking_ms`]; insensitive to other processes on the core).
    pub tracking_cpu_ms: Vec<f64>,
    /// What loop closing did for every keyframe it processed, in order (empty with loop
    /// closing off).
    pub loops: Vec<LoopEvent>,
    /// Total loop-closing wall time in ms (detection, correction and global BA).
    pub loop_ms_total: f64,
}

impl RunOutputs {
    /// Number of loops closed.
    pub fn loops_closed(&self) -> usize {
        self.loops
            .iter()
            .filter(|event| event.outcome == LoopOutcome::Closed)
            .count()
    }

    /// The trajectory as TUM text (`stamp tx ty tz qx qy qz qw`, one line per pose).
    pub fn trajectory_tum(&self) -> String {
        tum_text(&self.trajectory)
    }

    /// The keyframe trajectory as TUM text.
    pub fn keyframe_trajectory_tum(&self) -> String {
        tum_text(&self.keyframe_trajectory)
    }
}

/// Poses `(stamp, T_wc)` as an in-memory [`crate::eval::Trajectory`] named `source`, for
/// [`crate::eval::ape`] / [`crate::eval::rpe`].
pub fn eval_trajectory(source: &str, poses: &[(f64, SE3)]) -> crate::eval::Trajectory {
    let stamps = poses.iter().map(|(stamp, _)| *stamp).collect();
    let poses = poses
        .iter()
        .map(|(_, pose)| crate::eval::Pose {
            rotation: pose.rotation().matrix(),
            translation: pose.translation(),
        })
        .collect();
    crate::eval::Trajectory::new(source, poses, Some(stamps))
}

fn tum_text(poses: &[(f64, SE3)]) -> String {
    let mut text = String::new();
    for (stamp, pose) in poses {
        // `+ 0.0` turns -0 into 0, so that an identity pose prints without minus signs.
        let s = pose.to_storage().map(|v| v + 0.0);
        text.push_str(&format!(
            "{stamp:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
            s[0], s[1], s[2], s[3], s[4], s[5], s[6]
        ));
    }
    text
}

/// Errors of the SLAM system.
#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    /// The settings give an ORB extractor or camera the system cannot use.
    #[error("settings: {0}")]
    Orb(#[from] OrbError),
    /// The task configurations are invalid.
    #[error("task configuration: {0}")]
    Config(#[from] ConfigError),
    /// A frame could not be built from its images.
    #[error("frame {index}: {source}")]
    Frame {
        /// Frame index.
        index: usize,
        /// Why.
        source: FrameError,
    },
    /// An image buffer is malformed.
    #[error("frame {index}: {source}")]
    Image {
        /// Frame index.
        index: usize,
        /// Why.
        source: ImageError,
    },
    /// The images do not match the configured sensor.
    #[error("frame {index}: {found} images given to a {expected} system")]
    WrongImages {
        /// Frame index.
        index: usize,
        /// The configured sensor.
        expected: Sensor,
        /// What the images are.
        found: Sensor,
    },
    /// Tracking failed with an error (not a loss).
    #[error("frame {index}: tracking: {source}")]
    Tracking {
        /// Frame index.
        index: usize,
        /// Why.
        source: TrackingError,
    },
    /// Local mapping failed with an error.
    #[error("frame {index}: local mapping: {source}")]
    LocalMapping {
        /// Frame index.
        index: usize,
        /// Why.
        source: LocalMappingError,
    },
    /// The local-mapping thread stopped (concurrent mode).
    #[error("local mapping thread: {0}")]
    MappingThread(String),
    /// Loop closing failed with an error (a failed task call is a status in the loop event).
    #[error("frame {index}: loop closing: {source}")]
    LoopClosing {
        /// Frame index.
        index: usize,
        /// Why.
        source: LoopClosingError,
    },
    /// The dataset could not be read (the error names the file).
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A frame of the sequence lacks an image the sensor needs.
    #[error("{path}: frame {index} has no {what}")]
    MissingImage {
        /// The frame's (left) image.
        path: PathBuf,
        /// Frame index.
        index: usize,
        /// `right image` or `depth image`.
        what: &'static str,
    },
    /// The sequence has no frame usable with the sensor.
    #[error("{root}: no frames usable with sensor {sensor}")]
    NoFrames {
        /// The dataset folder.
        root: PathBuf,
        /// The sensor.
        sensor: Sensor,
    },
}

impl SlamError {
    /// Whether the error is a failure inside the SLAM pipeline (tracking / local mapping), as
    /// opposed to unusable input; [`run_sequence`] records such failures as lost frames.
    pub fn is_pipeline_failure(&self) -> bool {
        matches!(
            self,
            SlamError::Tracking { .. }
                | SlamError::LocalMapping { .. }
                | SlamError::LoopClosing { .. }
        )
    }
}

/// What the system remembers of a tracked frame to build the final trajectory
/// (ORB-SLAM2's `mlpReferences`, `mlRelativeFramePoses`, `mlbLost`).
#[derive(Clone, Copy, Debug)]
struct FrameRecord {
    timestamp: f64,
    reference: KeyFrameId,
    relative_pose: SE3,
}

/// State shared with the local-mapping thread (concurrent mode).
#[derive(Debug)]
struct Shared {
    map: Map,
    tasks: TaskRunner,
    queue: VecDeque<NewKeyFrame>,
    reset_requested: bool,
    finished: bool,
    abort: CancelToken,
    mapping_ms_pending: f64,
    mapping_ms_total: f64,
    error: Option<String>,
    /// Keyframes local mapping processed, for the loop-closing thread.
    loop_queue: VecDeque<KeyFrameId>,
    loop_reset_requested: bool,
    /// Set by the local-mapping thread when it has ended.
    mapping_finished: bool,
    loop_events: Vec<LoopEvent>,
    loop_ms_total: f64,
    /// Loop-closing errors (the run goes on; reported as failures).
    loop_failures: Vec<String>,
}

#[derive(Debug)]
struct SharedState {
    state: Mutex<Shared>,
    wake: Condvar,
}

impl SharedState {
    fn lock(&self) -> MutexGuard<'_, Shared> {
        // A poisoned lock means the mapping thread panicked; its state is still the map, so
        // keep going with it (the panic is reported by the join in `finish`).
        self.state
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// Where the map lives (one per system, so the size difference of the variants is irrelevant).
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum Backend {
    /// Deterministic mode: everything in this thread.
    Inline {
        map: Map,
        tasks: TaskRunner,
        mapping: LocalMapping,
        mapping_ms_total: f64,
        loop_closer: Option<LoopCloser>,
        loop_ms_total: f64,
        loop_events: Vec<LoopEvent>,
    },
    /// Concurrent mode: local mapping and loop closing on their own threads.
    Threaded {
        shared: Arc<SharedState>,
        worker: Option<JoinHandle<()>>,
        loop_worker: Option<JoinHandle<()>>,
    },
}

/// The SLAM system (ORB-SLAM2's `System` without the viewer).
#[derive(Debug)]
pub struct System {
    config: SystemConfig,
    camera: FrameCamera,
    vocabulary: Arc<Vocabulary>,
    extractor: OrbExtractor,
    right_extractor: Option<OrbExtractor>,
    initial_extractor: Option<OrbExtractor>,
    tracking: Tracking,
    backend: Backend,
    records: Vec<Option<FrameRecord>>,
    frames: Vec<FrameResult>,
    tracking_cpu_ms: Vec<f64>,
    lost_events: Vec<(usize, f64)>,
    failures: Vec<(usize, String)>,
    last_state: TrackingState,
    frames_built: u64,
    calls_reported: usize,
    loops_reported: usize,
}

fn orb_params(settings: &Settings, features_factor: usize) -> Result<OrbParams, OrbError> {
    let orb = &settings.orb;
    let threshold = |field: &'static str, value: u32| {
        u8::try_from(value).map_err(|_| OrbError::InvalidParameter {
            field,
            reason: format!("must be in 1..=254, found {value}"),
        })
    };
    Ok(OrbParams {
        features: orb.n_features as usize * features_factor,
        scale_factor: orb.scale_factor as f32,
        levels: orb.n_levels as usize,
        ini_threshold: threshold("iniThFAST", orb.ini_th_fast)?,
        min_threshold: threshold("minThFAST", orb.min_th_fast)?,
    })
}

impl System {
    /// A system for `settings` (camera, ORB extractor, ThDepth) with `vocabulary`.
    pub fn new(
        settings: &Settings,
        vocabulary: Arc<Vocabulary>,
        config: SystemConfig,
    ) -> Result<Self, SlamError> {
        config.tasks.validate()?;
        let camera = FrameCamera::from_settings(settings);
        let extractor = OrbExtractor::new(orb_params(settings, 1)?)?;
        let right_extractor = match config.sensor {
            Sensor::Stereo => Some(OrbExtractor::new(orb_params(settings, 1)?)?),
            _ => None,
        };
        let initial_extractor = match config.sensor {
            Sensor::Monocular => Some(OrbExtractor::new(orb_params(settings, 2)?)?),
            _ => None,
        };
        let tracking = Tracking::new(TrackingParams {
            options: config.tracking,
            ..TrackingParams::from_settings(settings, config.sensor, config.seed)
        });
        let mapping = LocalMapping::new(LocalMappingParams::from_settings(settings, config.sensor));
        let tasks = TaskRunner::new(config.tasks.clone(), config.capture);
        let loop_closer = config
            .loop_closing
            .then(|| LoopCloser::new(config.loop_closing_params()));
        let backend = match config.mode {
            ExecutionMode::Deterministic => Backend::Inline {
                map: Map::new(),
                tasks,
                mapping,
                mapping_ms_total: 0.0,
                loop_closer,
                loop_ms_total: 0.0,
                loop_events: Vec::new(),
            },
            ExecutionMode::Concurrent => {
                let shared = Arc::new(SharedState {
                    state: Mutex::new(Shared {
                        map: Map::new(),
                        tasks,
                        queue: VecDeque::new(),
                        reset_requested: false,
                        finished: false,
                        abort: CancelToken::new(),
                        mapping_ms_pending: 0.0,
                        mapping_ms_total: 0.0,
                        error: None,
                        loop_queue: VecDeque::new(),
                        loop_reset_requested: false,
                        mapping_finished: false,
                        loop_events: Vec::new(),
                        loop_ms_total: 0.0,
                        loop_failures: Vec::new(),
                    }),
                    wake: Condvar::new(),
                });
                let loops = loop_closer.is_some();
                let thread_shared = Arc::clone(&shared);
                let worker = std::thread::Builder::new()
                    .name("slamopt-local-mapping".to_string())
                    .spawn(move || local_mapping_thread(&thread_shared, mapping, loops))
                    .map_err(|e| SlamError::MappingThread(format!("cannot start: {e}")))?;
                let loop_worker = match loop_closer {
                    Some(closer) => {
                        let thread_shared = Arc::clone(&shared);
                        let runner = GlobalBaRunner {
                            configs: config.tasks.clone(),
                            capture: config.capture,
                        };
                        Some(
                            std::thread::Builder::new()
                                .name("slamopt-loop-closing".to_string())
                                .spawn(move || loop_closing_thread(&thread_shared, closer, runner))
                                .map_err(|e| {
                                    SlamError::MappingThread(format!(
                                        "cannot start the loop-closing thread: {e}"
                                    ))
                                })?,
                        )
                    }
                    None => None,
                };
                Backend::Threaded {
                    shared,
                    worker: Some(worker),
                    loop_worker,
                }
            }
        };
        Ok(System {
            config,
            camera,
            vocabulary,
            extractor,
            right_extractor,
            initial_extractor,
            tracking,
            backend,
            records: Vec::new(),
            frames: Vec::new(),
            tracking_cpu_ms: Vec::new(),
            lost_events: Vec::new(),
            failures: Vec::new(),
            last_state: TrackingState::NotInitialized,
            frames_built: 0,
            calls_reported: 0,
            loops_reported: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SystemConfig {
        &self.config
    }

    /// Builds the frame of `images` with the extractor(s) the sensor and state call for (the
    /// BoW vector is computed by tracking when it needs it, as in ORB-SLAM2).
    fn build_frame(
        &mut self,
        index: usize,
        timestamp: f64,
        images: FrameImages<'_>,
    ) -> Result<Frame, SlamError> {
        if images.sensor() != self.config.sensor {
            return Err(SlamError::WrongImages {
                index,
                expected: self.config.sensor,
                found: images.sensor(),
            });
        }
        let id = self.frames_built;
        self.frames_built += 1;
        let camera = self.camera;
        let frame_error = |source| SlamError::Frame { index, source };
        let frame = match images {
            FrameImages::Monocular(grey) => {
                let extractor = match &mut self.initial_extractor {
                    Some(initial) if self.tracking.wants_init_extractor() => initial,
                    _ => &mut self.extractor,
                };
                Frame::monocular(id, grey, timestamp, extractor, &camera).map_err(frame_error)?
            }
            FrameImages::Rgbd(grey, depth) => {
                Frame::rgbd(id, grey, depth, timestamp, &mut self.extractor, &camera)
                    .map_err(frame_error)?
            }
            FrameImages::Stereo(left, right) => {
                let Some(right_extractor) = self.right_extractor.as_mut() else {
                    return Err(SlamError::WrongImages {
                        index,
                        expected: self.config.sensor,
                        found: Sensor::Stereo,
                    });
                };
                Frame::stereo(
                    id,
                    left,
                    right,
                    timestamp,
                    &mut self.extractor,
                    right_extractor,
                    &camera,
                )
                .map_err(frame_error)?
            }
        };
        Ok(frame)
    }

    /// Tracks one frame: features, tracking (BoW when needed), then (deterministic mode) local mapping of
    /// the keyframe tracking created. Lost tracking is a [`TrackingState`], not an error; an
    /// `Err` is unusable input or a failure inside tracking / local mapping.
    pub fn track(
        &mut self,
        index: usize,
        timestamp: f64,
        images: FrameImages<'_>,
    ) -> Result<FrameResult, SlamError> {
        let started = Instant::now();
        let started_cpu = cpu_time::ThreadTime::try_now().ok();
        let frame = self.build_frame(index, timestamp, images)?;
        let site = CallSite {
            frame_index: index,
            keyframe: None,
        };
        let (outcome, tracking_ms, mapping_ms, loop_ms, statistics) = match &mut self.backend {
            Backend::Inline {
                map,
                tasks,
                mapping,
                mapping_ms_total,
                loop_closer,
                loop_ms_total,
                loop_events,
            } => {
                tasks.set_site(site);
                let status = MappingStatus::idle();
                let outcome = self
                    .tracking
                    .track(frame, map, &self.vocabulary, tasks, status)
                    .map_err(|source| SlamError::Tracking { index, source })?;
                let tracking_ms = started.elapsed().as_secs_f64() * 1e3;
                self.tracking_cpu_ms
                    .push(cpu_ms_since(started_cpu.as_ref(), tracking_ms));
                if outcome.map_reset {
                    mapping.reset();
                    if let Some(closer) = loop_closer.as_mut() {
                        closer.reset();
                    }
                }
                let mut mapping_ms = 0.0;
                let mut loop_ms = 0.0;
                if let Some(keyframe) = &outcome.new_keyframe {
                    let mapping_started = Instant::now();
                    tasks.set_site(CallSite {
                        frame_index: index,
                        keyframe: Some(keyframe.id.0),
                    });
                    mapping
                        .process_keyframe(map, keyframe, tasks, &TaskControl::default())
                        .map_err(|source| SlamError::LocalMapping { index, source })?;
                    tasks.set_site(site);
                    mapping_ms = mapping_started.elapsed().as_secs_f64() * 1e3;
                    *mapping_ms_total += mapping_ms;
                    if let Some(closer) = loop_closer.as_mut() {
                        let loop_started = Instant::now();
                        tasks.set_site(CallSite {
                            frame_index: index,
                            keyframe: Some(keyframe.id.0),
                        });
                        let result = closer.process_keyframe(
                            map,
                            keyframe.id,
                            tasks,
                            &TaskControl::default(),
                        );
                        tasks.set_site(site);
                        let event =
                            result.map_err(|source| SlamError::LoopClosing { index, source })?;
                        loop_ms = loop_started.elapsed().as_secs_f64() * 1e3;
                        *loop_ms_total += loop_ms;
                        loop_events.push(event);
                    }
                }
                (outcome, tracking_ms, mapping_ms, loop_ms, map.statistics())
            }
            Backend::Threaded { shared, .. } => {
                let mut guard = shared.lock();
                if let Some(error) = guard.error.take() {
                    return Err(SlamError::MappingThread(error));
                }
                let state = &mut *guard;
                state.tasks.set_site(site);
                let status = MappingStatus {
                    accepts_keyframes: state.queue.is_empty(),
                    queued_keyframes: state.queue.len(),
                };
                let outcome = self
                    .tracking
                    .track(
                        frame,
                        &mut state.map,
                        &self.vocabulary,
                        &mut state.tasks,
                        status,
                    )
                    .map_err(|source| SlamError::Tracking { index, source })?;
                if outcome.map_reset {
                    state.queue.clear();
                    state.reset_requested = true;
                    state.loop_queue.clear();
                    state.loop_reset_requested = true;
                }
                if let Some(keyframe) = &outcome.new_keyframe {
                    state.queue.push_back(keyframe.clone());
                    // ORB-SLAM2's InterruptBA: a new keyframe aborts the local BA in progress.
                    state.abort.cancel();
                }
                let mapping_ms = std::mem::take(&mut state.mapping_ms_pending);
                let statistics = state.map.statistics();
                drop(guard);
                shared.wake.notify_all();
                let tracking_ms = started.elapsed().as_secs_f64() * 1e3;
                self.tracking_cpu_ms
                    .push(cpu_ms_since(started_cpu.as_ref(), tracking_ms));
                (outcome, tracking_ms, mapping_ms, 0.0, statistics)
            }
        };
        Ok(self.record(
            index,
            timestamp,
            &outcome,
            [tracking_ms, mapping_ms, loop_ms],
            statistics,
        ))
    }

    fn record(
        &mut self,
        index: usize,
        timestamp: f64,
        outcome: &TrackOutcome,
        [tracking_ms, mapping_ms, loop_ms]: [f64; 3],
        statistics: MapStatistics,
    ) -> FrameResult {
        if outcome.map_reset {
            // ORB-SLAM2's Reset clears the recorded references with the map.
            self.records.iter_mut().for_each(|record| *record = None);
        }
        let tracked = outcome.state == TrackingState::Ok;
        let record = match (tracked, outcome.reference_keyframe, outcome.relative_pose) {
            (true, Some(reference), Some(relative_pose)) => Some(FrameRecord {
                timestamp,
                reference,
                relative_pose,
            }),
            _ => None,
        };
        self.records.push(record);
        if outcome.state == TrackingState::Lost && self.last_state != TrackingState::Lost {
            self.lost_events.push((index, timestamp));
        }
        self.last_state = outcome.state;
        let result = FrameResult {
            index,
            timestamp,
            state: outcome.state,
            tracking_ms,
            mapping_ms,
            loop_ms,
            keyframe: outcome.new_keyframe.is_some(),
            keyframes: statistics.keyframes,
            map_points: statistics.map_points,
            tracked_points: outcome.tracked_points,
            pose_twc: outcome
                .pose_cw
                .filter(|_| tracked)
                .map(|pose| pose.inverse().to_storage()),
            relocalised: outcome.relocalised,
        };
        self.frames.push(result.clone());
        result
    }

    /// Records a frame whose tracking or mapping step failed with an error as lost, so that a
    /// run goes on (the error is kept in [`RunOutputs::failures`]).
    pub fn record_failure(
        &mut self,
        index: usize,
        timestamp: f64,
        error: &SlamError,
    ) -> FrameResult {
        self.failures.push((index, error.to_string()));
        self.tracking_cpu_ms.push(0.0);
        self.records.push(None);
        if self.last_state != TrackingState::Lost {
            self.lost_events.push((index, timestamp));
        }
        self.last_state = TrackingState::Lost;
        let statistics = self.with_map(|map| map.statistics());
        let result = FrameResult {
            index,
            timestamp,
            state: TrackingState::Lost,
            tracking_ms: 0.0,
            mapping_ms: 0.0,
            loop_ms: 0.0,
            keyframe: false,
            keyframes: statistics.keyframes,
            map_points: statistics.map_points,
            tracked_points: 0,
            pose_twc: None,
            relocalised: false,
        };
        self.frames.push(result.clone());
        result
    }

    fn with_map<R>(&self, f: impl FnOnce(&Map) -> R) -> R {
        match &self.backend {
            Backend::Inline { map, .. } => f(map),
            Backend::Threaded { shared, .. } => f(&shared.lock().map),
        }
    }

    /// The task calls logged since the previous call of this method (for progress events).
    pub fn new_task_calls(&mut self) -> Vec<TaskCall> {
        let from = self.calls_reported;
        let calls: Vec<TaskCall> = match &self.backend {
            Backend::Inline { tasks, .. } => tasks.calls().get(from..).unwrap_or(&[]).to_vec(),
            Backend::Threaded { shared, .. } => shared
                .lock()
                .tasks
                .calls()
                .get(from..)
                .unwrap_or(&[])
                .to_vec(),
        };
        self.calls_reported += calls.len();
        calls
    }

    /// The loop events since the previous call of this method (for progress events).
    pub fn new_loop_events(&mut self) -> Vec<LoopEvent> {
        let from = self.loops_reported;
        let events: Vec<LoopEvent> = match &self.backend {
            Backend::Inline { loop_events, .. } => loop_events.get(from..).unwrap_or(&[]).to_vec(),
            Backend::Threaded { shared, .. } => shared
                .lock()
                .loop_events
                .get(from..)
                .unwrap_or(&[])
                .to_vec(),
        };
        self.loops_reported += events.len();
        events
    }

    /// Map statistics now.
    pub fn map_statistics(&self) -> MapStatistics {
        self.with_map(|map| map.statistics())
    }

    /// Ends the run (concurrent mode: local mapping finishes its queue first) and builds the
    /// outputs; the trajectory follows ORB-SLAM2's `SaveTrajectoryTUM`.
    pub fn finish(self) -> RunOutputs {
        let System {
            backend,
            records,
            frames,
            tracking_cpu_ms,
            lost_events,
            mut failures,
            ..
        } = self;
        let (map, tasks, mapping_ms_total, loops, loop_ms_total) = match backend {
            Backend::Inline {
                map,
                tasks,
                mapping_ms_total,
                loop_events,
                loop_ms_total,
                ..
            } => (map, tasks, mapping_ms_total, loop_events, loop_ms_total),
            Backend::Threaded {
                shared,
                worker,
                loop_worker,
            } => {
                shared.lock().finished = true;
                shared.wake.notify_all();
                if let Some(worker) = worker {
                    if worker.join().is_err() {
                        failures.push((frames.len(), "local mapping thread panicked".to_string()));
                    }
                }
                {
                    shared.lock().mapping_finished = true;
                    shared.wake.notify_all();
                }
                if let Some(loop_worker) = loop_worker {
                    if loop_worker.join().is_err() {
                        failures.push((frames.len(), "loop closing thread panicked".to_string()));
                    }
                }
                let mut guard = shared.lock();
                if let Some(error) = guard.error.take() {
                    failures.push((frames.len(), error));
                }
                for error in std::mem::take(&mut guard.loop_failures) {
                    failures.push((frames.len(), error));
                }
                let map = std::mem::take(&mut guard.map);
                let tasks = std::mem::replace(
                    &mut guard.tasks,
                    TaskRunner::new(TaskConfigs::default(), false),
                );
                let loops = std::mem::take(&mut guard.loop_events);
                (
                    map,
                    tasks,
                    guard.mapping_ms_total,
                    loops,
                    guard.loop_ms_total,
                )
            }
        };
        let trajectory = final_trajectory(&map, &records);
        let mut keyframe_trajectory: Vec<(f64, SE3)> = map
            .keyframes_in_map()
            .into_iter()
            .filter_map(|id| map.keyframe(id).ok())
            .map(|kf| (kf.timestamp, *kf.pose_inverse()))
            .collect();
        keyframe_trajectory.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut tasks = tasks;
        let captures = tasks.take_captures();
        RunOutputs {
            trajectory,
            keyframe_trajectory,
            frames,
            task_calls: tasks.calls().to_vec(),
            captures,
            lost_events,
            map: map.statistics(),
            mapping_ms_total,
            failures,
            tracking_cpu_ms,
            loops,
            loop_ms_total,
        }
    }
}

/// CPU milliseconds of this thread since `start`; `fallback` when the CPU clock is unavailable.
fn cpu_ms_since(start: Option<&cpu_time::ThreadTime>, fallback: f64) -> f64 {
    start.map_or(fallback, |t| t.elapsed().as_secs_f64() * 1e3)
}

/// `T_wc` of every recorded frame: reference keyframe's pose (culled references followed up
/// the spanning tree with their pose relative to the parent) composed with the relative pose.
fn final_trajectory(map: &Map, records: &[Option<FrameRecord>]) -> Vec<(f64, SE3)> {
    let mut trajectory = Vec::with_capacity(records.len());
    for record in records.iter().flatten() {
        let mut reference_from_world = SE3::identity();
        let mut current = map.keyframe_any(record.reference);
        // A spanning tree has no cycles, but a corrupt one must not hang the run.
        let mut steps = 0usize;
        let pose_cw = loop {
            let Some(keyframe) = current else {
                break None;
            };
            if !keyframe.is_bad() {
                break Some(record.relative_pose * reference_from_world * *keyframe.pose());
            }
            let (Some(relative), Some(parent)) =
                (keyframe.pose_relative_to_parent(), keyframe.parent())
            else {
                break None;
            };
            reference_from_world = reference_from_world * *relative;
            current = map.keyframe_any(parent);
            steps += 1;
            if steps > records.len() + map.keyframe_count() + 1 {
                break None;
            }
        };
        if let Some(pose_cw) = pose_cw {
            trajectory.push((record.timestamp, pose_cw.inverse()));
        }
    }
    trajectory
}

/// The local-mapping thread of concurrent mode: takes keyframes from the queue until finished;
/// with `loops`, hands every processed keyframe to the loop-closing thread.
fn local_mapping_thread(shared: &SharedState, mut mapping: LocalMapping, loops: bool) {
    let mut guard = shared.lock();
    loop {
        if guard.reset_requested {
            mapping.reset();
            guard.reset_requested = false;
        }
        let Some(keyframe) = guard.queue.pop_front() else {
            if guard.finished {
                return;
            }
            guard = shared
                .wake
                .wait(guard)
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            continue;
        };
        let abort = CancelToken::new();
        guard.abort = abort.clone();
        let control = TaskControl {
            cancel: Some(abort),
        };
        let started = Instant::now();
        let state = &mut *guard;
        let frame_index = state.tasks.site().frame_index;
        state.tasks.set_site(CallSite {
            frame_index,
            keyframe: Some(keyframe.id.0),
        });
        let result =
            mapping.process_keyframe(&mut state.map, &keyframe, &mut state.tasks, &control);
        state.tasks.set_site(CallSite {
            frame_index,
            keyframe: None,
        });
        let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
        state.mapping_ms_pending += elapsed_ms;
        state.mapping_ms_total += elapsed_ms;
        match result {
            Err(error) => state.error = Some(format!("keyframe {}: {error}", keyframe.id.0)),
            Ok(_) if loops => {
                state.loop_queue.push_back(keyframe.id);
                shared.wake.notify_all();
            }
            Ok(_) => {}
        }
        // Let tracking in between keyframes.
        drop(guard);
        std::thread::yield_now();
        guard = shared.lock();
    }
}

/// What the concurrent loop global BA needs to solve on its own thread: a task runner of its
/// own with the run's configurations (its calls join the run's log when the BA is collected).
#[derive(Clone, Debug)]
struct GlobalBaRunner {
    configs: TaskConfigs,
    capture: bool,
}

/// What a global BA thread hands back: the job, the runner holding its call, and the result.
type GlobalBaResult = (
    GlobalBaJob,
    TaskRunner,
    Result<(GlobalBaOutput, TaskReport), TaskCallError>,
);

/// A loop global BA running on its own thread over a copy of the map.
struct RunningGlobalBa {
    cancel: CancelToken,
    handle: JoinHandle<GlobalBaResult>,
}

impl GlobalBaRunner {
    /// Starts `job` on a new thread, its call logged at `site`.
    fn start(&self, job: GlobalBaJob, site: CallSite) -> std::io::Result<RunningGlobalBa> {
        let cancel = CancelToken::new();
        let control = TaskControl {
            cancel: Some(cancel.clone()),
        };
        let mut tasks = TaskRunner::new(self.configs.clone(), self.capture);
        tasks.set_site(site);
        let handle = std::thread::Builder::new()
            .name("slamopt-global-ba".to_string())
            .spawn(move || {
                let result = job.run(&mut tasks, &control);
                (job, tasks, result)
            })?;
        Ok(RunningGlobalBa { cancel, handle })
    }
}

/// Collects a finished (or aborted) global BA into the shared state: its call joins the log,
/// a completed result is applied with ORB-SLAM2's propagation to the keyframes and points
/// created meanwhile ([`apply_global_ba`]), an aborted one is dropped.
fn collect_global_ba(state: &mut Shared, joined: std::thread::Result<GlobalBaResult>) {
    let Ok((job, runner, result)) = joined else {
        state
            .loop_failures
            .push("global BA thread panicked".to_string());
        return;
    };
    state.tasks.absorb(runner);
    match result {
        Ok((output, report)) => {
            state.loop_ms_total += report.wall_time_s * 1e3;
            if let Some(event) = state
                .loop_events
                .iter_mut()
                .rev()
                .find(|e| e.keyframe == job.loop_keyframe.0 && e.outcome == LoopOutcome::Closed)
            {
                let key = report.task.key().to_string();
                *event.task_ms.entry(key.clone()).or_insert(0.0) += report.wall_time_s * 1e3;
                event.task_outcomes.insert(key, report.outcome);
            }
            if report.outcome == TaskOutcome::Completed {
                if let Err(error) = apply_global_ba(&mut state.map, &job, &output) {
                    state.loop_failures.push(format!(
                        "global BA of the loop at keyframe {}: {error}",
                        job.loop_keyframe.0
                    ));
                }
            }
        }
        Err(error) => state.loop_failures.push(error.to_string()),
    }
}

/// The loop-closing thread of concurrent mode: takes the keyframes local mapping processed,
/// detects and corrects loops under the map lock (local mapping, which needs the lock, is
/// stopped meanwhile, as ORB-SLAM2's `RequestStop`), runs each loop's global BA on its own
/// thread outside the lock (a new loop aborts the running one, as `mbStopGBA`), and collects
/// the result when it is done. Ends when local mapping has ended and both queues are empty,
/// after waiting for the last global BA.
fn loop_closing_thread(shared: &SharedState, mut closer: LoopCloser, runner: GlobalBaRunner) {
    let mut running: Option<RunningGlobalBa> = None;
    let mut aborted: Vec<JoinHandle<GlobalBaResult>> = Vec::new();
    let mut guard = shared.lock();
    loop {
        if guard.loop_reset_requested {
            guard.loop_reset_requested = false;
            closer.reset();
            if let Some(previous) = running.take() {
                previous.cancel.cancel();
                aborted.push(previous.handle);
            }
        }
        if running.as_ref().is_some_and(|r| r.handle.is_finished()) {
            if let Some(finished) = running.take() {
                let joined = finished.handle.join();
                collect_global_ba(&mut guard, joined);
            }
        }
        let Some(keyframe) = guard.loop_queue.pop_front() else {
            if guard.mapping_finished {
                let Some(last) = running.take() else {
                    break;
                };
                drop(guard);
                let joined = last.handle.join();
                guard = shared.lock();
                collect_global_ba(&mut guard, joined);
                continue;
            }
            guard = if running.is_some() {
                shared
                    .wake
                    .wait_timeout(guard, std::time::Duration::from_millis(5))
                    .map(|(guard, _)| guard)
                    .unwrap_or_else(|poisoned| poisoned.into_inner().0)
            } else {
                shared
                    .wake
                    .wait(guard)
                    .unwrap_or_else(|poisoned| poisoned.into_inner())
            };
            continue;
        };
        let started = Instant::now();
        let state = &mut *guard;
        let frame_index = state.tasks.site().frame_index;
        let site = CallSite {
            frame_index,
            keyframe: Some(keyframe.0),
        };
        state.tasks.set_site(site);
        let result = closer.detect_and_correct(&mut state.map, keyframe, &mut state.tasks);
        state.tasks.set_site(CallSite {
            frame_index,
            keyframe: None,
        });
        match result {
            Ok(step) => {
                if let Some(job) = step.global_ba {
                    if let Some(previous) = running.take() {
                        previous.cancel.cancel();
                        aborted.push(previous.handle);
                    }
                    match runner.start(job, site) {
                        Ok(started) => running = Some(started),
                        Err(error) => state
                            .loop_failures
                            .push(format!("cannot start the global BA thread: {error}")),
                    }
                }
                let mut event = step.event;
                event.total_ms = started.elapsed().as_secs_f64() * 1e3;
                state.loop_ms_total += event.total_ms;
                state.loop_events.push(event);
            }
            Err(error) => state
                .loop_failures
                .push(format!("loop closing at keyframe {}: {error}", keyframe.0)),
        }
        drop(guard);
        std::thread::yield_now();
        guard = shared.lock();
    }
    for handle in aborted {
        let joined = handle.join();
        if let Ok((job, runner, _)) = joined {
            // The aborted call is logged (outcome aborted); its result is dropped.
            guard.tasks.absorb(runner);
            drop(job);
        }
    }
}

/// Runs a whole dataset sequence (decoding frames with [`Sequence::frame_reader`], which
/// rectifies stereo pairs when the sequence has a rectification), calling `observer` for every
/// event; `cancel` stops it between frames (the outputs so far are returned). `settings` should
/// be [`Sequence::settings_for`]`(config.sensor)` (for rectified stereo: the rectified camera).
/// Lost tracking and failures inside tracking or local mapping are statuses in the outputs;
/// `Err` means unusable input (the error names the file).
pub fn run_sequence(
    sequence: &Sequence,
    settings: &Settings,
    vocabulary: Arc<Vocabulary>,
    config: &SystemConfig,
    observer: &mut dyn FnMut(&ProgressEvent),
    cancel: &CancelToken,
) -> Result<RunOutputs, SlamError> {
    let entries = sequence.frames_for(config.sensor);
    if entries.is_empty() {
        return Err(SlamError::NoFrames {
            root: sequence.root.clone(),
            sensor: config.sensor,
        });
    }
    let options = FrameOptions {
        rgb: false,
        right: config.sensor == Sensor::Stereo,
        depth: config.sensor == Sensor::RgbD,
        depth_factor: settings
            .depth_map_factor
            .unwrap_or_else(|| sequence.depth_factor()),
        prefetch: 4,
    };
    let mut system = System::new(settings, vocabulary, config.clone())?;
    observer(&ProgressEvent::Started {
        frames: entries.len(),
    });
    let paths: Vec<PathBuf> = entries.iter().map(|e| e.image.clone()).collect();
    // Stereo sequences with a rectification (EuRoC) are rectified here.
    let reader = sequence.frame_reader(config.sensor, options)?;
    for (position, decoded) in reader.enumerate() {
        if cancel.is_cancelled() {
            break;
        }
        let decoded = decoded?;
        let index = decoded.index;
        let path = || paths.get(position).cloned().unwrap_or_default();
        let image_error = |source| SlamError::Image { index, source };
        let grey = &decoded.grey;
        let left = ImageView::new(grey.width as usize, grey.height as usize, &grey.pixels)
            .map_err(image_error)?;
        let images = match config.sensor {
            Sensor::Monocular => FrameImages::Monocular(left),
            Sensor::RgbD => {
                let depth = decoded
                    .depth
                    .as_ref()
                    .ok_or_else(|| SlamError::MissingImage {
                        path: path(),
                        index,
                        what: "depth image",
                    })?;
                FrameImages::Rgbd(left, DepthMap::Metres(&depth.metres))
            }
            Sensor::Stereo => {
                let right = decoded
                    .right
                    .as_ref()
                    .ok_or_else(|| SlamError::MissingImage {
                        path: path(),
                        index,
                        what: "right image",
                    })?;
                let right =
                    ImageView::new(right.width as usize, right.height as usize, &right.pixels)
                        .map_err(image_error)?;
                FrameImages::Stereo(left, right)
            }
        };
        let previous_state = system.last_state;
        let result = match system.track(index, decoded.stamp, images) {
            Ok(result) => result,
            Err(error) if error.is_pipeline_failure() => {
                system.record_failure(index, decoded.stamp, &error)
            }
            Err(SlamError::Frame { index, source }) => {
                return Err(SlamError::Dataset(DatasetError::Decode {
                    path: path(),
                    message: format!("frame {index}: {source}"),
                }))
            }
            Err(error) => return Err(error),
        };
        for call in system.new_task_calls() {
            observer(&ProgressEvent::TaskCall(call));
        }
        for event in system.new_loop_events() {
            observer(&ProgressEvent::Loop(event));
        }
        observer(&ProgressEvent::Frame(result.clone()));
        if index % THUMBNAIL_EVERY == 0 {
            observer(&ProgressEvent::Thumbnail(FrameThumbnail::from_image(
                index,
                &left,
                &system.tracking.tracked_keypoints(),
                THUMBNAIL_MAX,
            )));
        }
        if result.state == TrackingState::Lost && previous_state != TrackingState::Lost {
            observer(&ProgressEvent::Lost {
                index,
                timestamp: result.timestamp,
            });
        }
        if result.relocalised {
            observer(&ProgressEvent::Relocalised { index });
        }
    }
    let outputs = system.finish();
    let tracked = outputs
        .frames
        .iter()
        .filter(|f| f.state == TrackingState::Ok)
        .count();
    observer(&ProgressEvent::Finished {
        tracked,
        lost: outputs.frames.len() - tracked,
    });
    Ok(outputs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::vocabulary::{BowVector, FeatureVector};
    use crate::geometry::SO3;
    use crate::slam::keyframe::{KeyFrameCamera, KeyFrameData, ScalePyramid};
    use nalgebra::Vector3;

    fn pose(angle: f64, x: f64) -> SE3 {
        SE3::new(
            SO3::exp(&Vector3::new(0.0, angle, 0.0)),
            Vector3::new(x, 0.1 * x, 0.0),
        )
    }

    fn keyframe(timestamp: f64, pose_cw: SE3) -> KeyFrameData {
        KeyFrameData {
            frame_id: 0,
            timestamp,
            pose: pose_cw,
            keypoints: Vec::new(),
            u_right: Vec::new(),
            depth: Vec::new(),
            descriptors: Vec::new(),
            bow: BowVector::default(),
            features: FeatureVector::default(),
            camera: KeyFrameCamera {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
                bf: 40.0,
                min_x: 0.0,
                max_x: 640.0,
                min_y: 0.0,
                max_y: 480.0,
            },
            pyramid: ScalePyramid::new(8, 1.2),
        }
    }

    fn assert_close(a: &SE3, b: &SE3) {
        let difference = (a.inverse() * *b).log();
        assert!(difference.norm() < 1e-12, "{a:?} vs {b:?}");
    }

    #[test]
    fn a_culled_reference_keyframe_is_followed_up_the_spanning_tree() {
        let mut map = Map::new();
        let root = map
            .add_keyframe(keyframe(0.0, pose(0.0, 0.0)))
            .expect("root");
        let culled = map
            .add_keyframe(keyframe(1.0, pose(0.1, 0.2)))
            .expect("second");
        map.change_parent(culled, root).expect("parent");
        let relative = pose(0.05, 0.03);
        let records = vec![
            Some(FrameRecord {
                timestamp: 1.5,
                reference: culled,
                relative_pose: relative,
            }),
            None,
            Some(FrameRecord {
                timestamp: 2.0,
                reference: root,
                relative_pose: relative,
            }),
        ];
        let culled_from_root = *map.keyframe(culled).expect("kf").pose()
            * map.keyframe(root).expect("kf").pose().inverse();
        assert!(map.set_bad_keyframe(culled).expect("culling runs"));
        // A later correction of the root (e.g. a BA) moves the frame tracked against the
        // culled keyframe with it.
        let corrected_root = pose(-0.2, 0.5);
        map.keyframe_mut(root)
            .expect("root")
            .set_pose(corrected_root);
        let trajectory = final_trajectory(&map, &records);
        assert_eq!(trajectory.len(), 2, "the untracked frame is skipped");
        assert_eq!(trajectory[0].0, 1.5);
        assert_close(
            &trajectory[0].1,
            &(relative * culled_from_root * corrected_root).inverse(),
        );
        assert_close(&trajectory[1].1, &(relative * corrected_root).inverse());
    }

    #[test]
    fn a_reference_keyframe_missing_from_the_map_drops_the_frame() {
        let map = Map::new();
        let records = vec![Some(FrameRecord {
            timestamp: 0.0,
            reference: KeyFrameId(3),
            relative_pose: SE3::identity(),
        })];
        assert!(final_trajectory(&map, &records).is_empty());
    }

    #[test]
    fn thumbnails_average_pixels_and_scale_keypoints() {
        // 160 × 96 image: left half 0, right half 200 → 80 × 48 thumbnail, same split.
        let pixels: Vec<u8> = (0..160 * 96)
            .map(|i| if i % 160 < 80 { 0 } else { 200 })
            .collect();
        let image = ImageView::new(160, 96, &pixels).expect("valid image");
        let thumbnail =
            FrameThumbnail::from_image(7, &image, &[(80.0, 48.0), (0.0, 0.0)], THUMBNAIL_MAX);
        assert_eq!((thumbnail.width, thumbnail.height), (80, 48));
        assert_eq!(thumbnail.pixels.len(), 80 * 48);
        assert_eq!(thumbnail.pixels[0], 0);
        assert_eq!(thumbnail.pixels[79], 200);
        assert_eq!(thumbnail.keypoints, vec![(40.0, 24.0), (0.0, 0.0)]);
        // A 640 × 480 frame keeps its aspect ratio: 64 × 48.
        let big = vec![9u8; 640 * 480];
        let image = ImageView::new(640, 480, &big).expect("valid image");
        let thumbnail = FrameThumbnail::from_image(0, &image, &[], THUMBNAIL_MAX);
        assert_eq!((thumbnail.width, thumbnail.height), (64, 48));
        assert!(thumbnail.pixels.iter().all(|&p| p == 9));
        let json = serde_json::to_string(&ProgressEvent::Thumbnail(thumbnail)).expect("json");
        assert!(json.starts_with(r#"{"event":"thumbnail""#), "{json}");
    }

    #[test]
    fn progress_events_are_tagged_json() {
        let event = ProgressEvent::Lost {
            index: 4,
            timestamp: 1.25,
        };
        let text = serde_json::to_string(&event).expect("serialises");
        assert_eq!(text, r#"{"event":"lost","index":4,"timestamp":1.25}"#);
        let back: ProgressEvent = serde_json::from_str(&text).expect("parses");
        assert_eq!(back, event);
        let mode: ExecutionMode = serde_json::from_str(r#""concurrent""#).expect("parses");
        assert_eq!(mode, ExecutionMode::Concurrent);
    }

    #[test]
    fn the_default_vocabulary_loads() {
        let vocabulary = load_default_vocabulary().expect("embedded vocabulary loads");
        assert_eq!((vocabulary.k(), vocabulary.levels()), (10, 5));
    }

    #[test]
    fn tum_text_has_no_negative_zero() {
        let text = tum_text(&[(1.0, SE3::identity())]);
        assert_eq!(
            text,
            "1.000000 0.000000000 0.000000000 0.000000000 0.000000000 0.000000000 0.000000000 1.000000000\n"
        );
    }
}
