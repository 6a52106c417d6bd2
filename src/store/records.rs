//! The typed rows of the experiment store: what is written with [`super::Store`]'s insert
//! functions and read back by its queries. Plain data; no SQL here.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::eval::Evaluation;

/// The life cycle of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    /// Waiting for a worker.
    Queued,
    /// A worker process is running it (see `pid` and `heartbeat_at`).
    Running,
    /// Finished; the trajectory covers the sequence.
    Done,
    /// Finished, but tracking was lost (a result, not a failure).
    Lost,
    /// The run could not complete (see `error`).
    Failed,
    /// Stopped by the user.
    Cancelled,
    /// Was `running`, but its process died or stopped heart-beating.
    Stale,
}

impl RunStatus {
    /// Every status, in life-cycle order.
    pub const ALL: [RunStatus; 7] = [
        RunStatus::Queued,
        RunStatus::Running,
        RunStatus::Done,
        RunStatus::Lost,
        RunStatus::Failed,
        RunStatus::Cancelled,
        RunStatus::Stale,
    ];

    /// The name stored in the database and printed.
    pub fn as_str(&self) -> &'static str {
        match self {
            RunStatus::Queued => "queued",
            RunStatus::Running => "running",
            RunStatus::Done => "done",
            RunStatus::Lost => "lost",
            RunStatus::Failed => "failed",
            RunStatus::Cancelled => "cancelled",
            RunStatus::Stale => "stale",
        }
    }

    /// Whether the run will not change any more.
    pub fn is_final(&self) -> bool {
        !matches!(self, RunStatus::Queued | RunStatus::Running)
    }
}

impl fmt::Display for RunStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A status name that is not one of [`RunStatus::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown run status '{0}' (expected queued, running, done, lost, failed, cancelled or stale)"
)]
pub struct UnknownStatus(pub String);

impl FromStr for RunStatus {
    type Err = UnknownStatus;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RunStatus::ALL
            .into_iter()
            .find(|status| status.as_str() == s.trim())
            .ok_or_else(|| UnknownStatus(s.to_string()))
    }
}

/// Where a run's result came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunKind {
    /// slamopt's own SLAM system ran the sequence.
    Slam,
    /// An external trajectory imported with `slamopt import-trajectory`.
    Import,
}

impl RunKind {
    /// The stored name.
    pub fn as_str(&self) -> &'static str {
        match self {
            RunKind::Slam => "slam",
            RunKind::Import => "import",
        }
    }
}

/// Where and with what a run was made; recorded on every run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// `CARGO_PKG_VERSION` of the binary.
    pub slamopt_version: String,
    /// `git rev-parse HEAD` of the checkout the binary was built from, when available.
    pub git_commit: Option<String>,
    /// Whether that checkout had uncommitted changes.
    pub git_dirty: Option<bool>,
    /// Host name.
    pub host: String,
    /// CPU model (`/proc/cpuinfo` "model name").
    pub cpu_model: Option<String>,
    /// Operating system (and kernel release when known).
    pub os: String,
    /// Hash of the run's configuration ([`ConfigRecord::hash`]); `None` for imports.
    pub config_hash: Option<String>,
    /// The dataset folder.
    pub dataset_path: Option<String>,
    /// Content hash of the dataset folder.
    pub dataset_hash: Option<String>,
    /// Sensor configuration (`mono`, `rgbd`, `stereo`).
    pub sensor: Option<String>,
    /// RNG seed.
    pub seed: Option<u64>,
    /// The bag-of-words vocabulary (`builtin:NAME` or the file's path); `None` for imports
    /// and runs stored before it was recorded.
    pub vocabulary: Option<String>,
    /// FNV-1a 64 of the vocabulary's bytes (16 hex digits).
    pub vocabulary_hash: Option<String>,
}

/// A run to insert.
#[derive(Clone, Debug, PartialEq)]
pub struct NewRun {
    /// Human-readable name (file stem of an import, config summary of a SLAM run).
    pub name: String,
    /// Origin of the result.
    pub kind: RunKind,
    /// Initial status (usually `queued`, `done` for imports).
    pub status: RunStatus,
    /// The experiment it belongs to.
    pub experiment_id: Option<i64>,
    /// The configuration row ([`super::Store::insert_config`]).
    pub config_id: Option<i64>,
    /// Output folder of the run.
    pub out_dir: Option<String>,
    /// Provenance.
    pub provenance: Provenance,
}

/// A stored run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunRecord {
    /// Row id (the `ID` of the CLI).
    pub id: i64,
    /// Name.
    pub name: String,
    /// Origin.
    pub kind: RunKind,
    /// Status.
    pub status: RunStatus,
    /// Error text of a failed run.
    pub error: Option<String>,
    /// Worker process id while running.
    pub pid: Option<i64>,
    /// Last heartbeat (Unix s).
    pub heartbeat_at: Option<f64>,
    /// Insertion time (Unix s).
    pub created_at: f64,
    /// Start of the work (Unix s).
    pub started_at: Option<f64>,
    /// End of the work (Unix s).
    pub finished_at: Option<f64>,
    /// Output folder.
    pub out_dir: Option<String>,
    /// Experiment.
    pub experiment_id: Option<i64>,
    /// Configuration row.
    pub config_id: Option<i64>,
    /// Provenance.
    pub provenance: Provenance,
}

/// Filters of [`super::Store::list_runs`]; `None` fields do not filter.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunFilter {
    /// Only runs with this status.
    pub status: Option<RunStatus>,
    /// Only runs whose dataset path contains this text.
    pub dataset: Option<String>,
    /// Only runs carrying this tag.
    pub tag: Option<String>,
    /// Only runs of this configuration hash.
    pub config_hash: Option<String>,
    /// At most this many (newest first).
    pub limit: Option<usize>,
}

/// An experiment (a named group of runs).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExperimentRecord {
    /// Row id.
    pub id: i64,
    /// Unique name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// Creation time (Unix s).
    pub created_at: f64,
}

/// A deduplicated configuration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConfigRecord {
    /// Row id.
    pub id: i64,
    /// Stable hash of `canonical_json`.
    pub hash: String,
    /// Canonical JSON (sorted keys, defaults filled).
    pub canonical_json: String,
}

/// The tracking time of one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTiming {
    /// Frame index in the sequence.
    pub frame_index: usize,
    /// Frame stamp (s).
    pub stamp: f64,
    /// Tracking time (ms).
    pub tracking_ms: f64,
    /// Whether tracking succeeded on this frame.
    pub tracked: bool,
}

/// One pose of a TUM trajectory: `stamp tx ty tz qx qy qz qw`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TumRow {
    /// Stamp (s).
    pub stamp: f64,
    /// Translation.
    pub translation: [f64; 3],
    /// Rotation quaternion `[qx, qy, qz, qw]`.
    pub quaternion_xyzw: [f64; 4],
}

/// Which trajectory of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryKind {
    /// Every tracked frame.
    Camera,
    /// Keyframes only.
    Keyframe,
}

impl TrajectoryKind {
    /// The stored name.
    pub fn as_str(&self) -> &'static str {
        match self {
            TrajectoryKind::Camera => "camera",
            TrajectoryKind::Keyframe => "keyframe",
        }
    }
}

/// A stored trajectory: the rows, and the file they came from or were written to.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrajectoryRecord {
    /// Which trajectory.
    pub kind: TrajectoryKind,
    /// The file, when there is one.
    pub file_path: Option<String>,
    /// The poses (may be empty when only the file is recorded).
    pub rows: Vec<TumRow>,
}

/// APE or RPE.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Metric {
    /// Absolute pose error.
    Ape,
    /// Relative pose error.
    Rpe,
}

impl Metric {
    /// The stored name.
    pub fn as_str(&self) -> &'static str {
        match self {
            Metric::Ape => "ape",
            Metric::Rpe => "rpe",
        }
    }
}

/// A stored APE/RPE result with its alignment metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluationRecord {
    /// APE or RPE.
    pub metric: Metric,
    /// Pose relation key (`trans_part`, ...).
    pub relation: String,
    /// Alignment label (evo's, e.g. "with SE(3) Umeyama alignment").
    pub alignment: String,
    /// Matched poses.
    pub matched: usize,
    /// Largest possible number of matches.
    pub max_matches: usize,
    /// Root mean square error.
    pub rmse: f64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// Standard deviation (population, as evo).
    pub std: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
    /// Sum of squared errors.
    pub sse: f64,
    /// Umeyama scale (1 for SE(3)); `None` without Umeyama alignment.
    pub scale: Option<f64>,
    /// The 4×4 transform applied to the estimate, row-major.
    pub alignment_matrix: Option<[[f64; 4]; 4]>,
    /// Association tolerance (s).
    pub t_max_diff: f64,
    /// Time offset added to the estimate (s).
    pub t_offset: f64,
    /// RPE delta.
    pub delta: Option<f64>,
    /// RPE delta unit (`f`, `m`, `d`, `r`).
    pub delta_unit: Option<String>,
    /// RPE pose pairs.
    pub pairs: Option<usize>,
    /// Path length of the matched reference (m).
    pub ref_path_length: f64,
    /// Path length of the aligned matched estimate (m).
    pub est_path_length: f64,
    /// The reference (ground-truth) file.
    pub reference_path: Option<String>,
}

impl EvaluationRecord {
    /// The record of an `eval` result computed with association tolerance `t_max_diff` and
    /// offset `t_offset` against `reference_path`.
    pub fn from_evaluation(
        metric: Metric,
        evaluation: &Evaluation,
        t_max_diff: f64,
        t_offset: f64,
        reference_path: Option<String>,
    ) -> EvaluationRecord {
        let stats = &evaluation.stats;
        let matrix = evaluation.alignment_matrix.map(|m| {
            let mut rows = [[0.0; 4]; 4];
            for (r, row) in rows.iter_mut().enumerate() {
                for (c, value) in row.iter_mut().enumerate() {
                    *value = m[(r, c)];
                }
            }
            rows
        });
        let rpe = evaluation.rpe_options.as_ref();
        EvaluationRecord {
            metric,
            relation: evaluation.relation.key().to_string(),
            alignment: evaluation.alignment.label().to_string(),
            matched: evaluation.matched,
            max_matches: evaluation.max_matches,
            rmse: stats.rmse,
            mean: stats.mean,
            median: stats.median,
            std: stats.std,
            min: stats.min,
            max: stats.max,
            sse: stats.sse,
            scale: evaluation.scale,
            alignment_matrix: matrix,
            t_max_diff,
            t_offset,
            delta: rpe.map(|o| o.delta),
            delta_unit: rpe.map(|o| o.delta_unit.label().to_string()),
            pairs: rpe.map(|_| evaluation.pairs.len()),
            ref_path_length: evaluation.ref_path_length,
            est_path_length: evaluation.est_path_length,
            reference_path,
        }
    }

    /// The JSON object of design.md §3 (`matched, rmse, mean, median, std, min, max, sse,
    /// scale, alignment`, plus the metadata).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "matched": self.matched,
            "max_matches": self.max_matches,
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "sse": self.sse,
            "scale": self.scale,
            "alignment": self.alignment,
            "alignment_matrix": self.alignment_matrix,
            "relation": self.relation,
            "t_max_diff": self.t_max_diff,
            "t_offset": self.t_offset,
            "delta": self.delta,
            "delta_unit": self.delta_unit,
            "pairs": self.pairs,
            "ref_path_length": self.ref_path_length,
            "est_path_length": self.est_path_length,
            "reference": self.reference_path,
        })
    }
}

/// Run-level metrics; `None` where not measured (e.g. imported trajectories).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Frames of the sequence processed.
    pub frames: Option<usize>,
    /// Frames tracked.
    pub tracked_frames: Option<usize>,
    /// Frames lost.
    pub lost_frames: Option<usize>,
    /// Keyframes in the final map.
    pub keyframes: Option<usize>,
    /// Map points in the final map.
    pub map_points: Option<usize>,
    /// Loops closed.
    pub loops: Option<usize>,
    /// Tracking time per frame, mean (ms).
    pub tracking_ms_mean: Option<f64>,
    /// Median (ms).
    pub tracking_ms_median: Option<f64>,
    /// 90th percentile (ms).
    pub tracking_ms_p90: Option<f64>,
    /// Maximum (ms).
    pub tracking_ms_max: Option<f64>,
    /// Total local-mapping time (ms).
    pub mapping_ms: Option<f64>,
    /// Total loop-closing time (ms).
    pub loop_ms: Option<f64>,
    /// CPU user time of the run's process (s).
    pub cpu_user_s: Option<f64>,
    /// CPU system time (s).
    pub cpu_sys_s: Option<f64>,
    /// Peak resident set size (MiB).
    pub peak_rss_mb: Option<f64>,
    /// Path length of the estimate (m).
    pub est_path_length: Option<f64>,
    /// Path length of the ground truth over the same span (m).
    pub ref_path_length: Option<f64>,
}

/// Status of a sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SweepStatus {
    /// Expanded, nothing ran yet.
    Pending,
    /// Members are running.
    Running,
    /// Every member reached a final status.
    Done,
    /// Stopped before the end; resumable.
    Interrupted,
}

impl SweepStatus {
    /// The stored name.
    pub fn as_str(&self) -> &'static str {
        match self {
            SweepStatus::Pending => "pending",
            SweepStatus::Running => "running",
            SweepStatus::Done => "done",
            SweepStatus::Interrupted => "interrupted",
        }
    }
}

/// A stored sweep.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SweepRecord {
    /// Row id.
    pub id: i64,
    /// Name.
    pub name: String,
    /// The sweep specification (grid, datasets, repeats) as given, JSON.
    pub spec_json: String,
    /// Status.
    pub status: SweepStatus,
    /// Creation time (Unix s).
    pub created_at: f64,
}

/// One member of a sweep to insert: a configuration on a dataset, one repeat.
#[derive(Clone, Debug, PartialEq)]
pub struct NewSweepMember {
    /// The configuration row.
    pub config_id: i64,
    /// The dataset folder.
    pub dataset_path: Option<String>,
    /// Repeat number (0-based).
    pub repeat_index: usize,
}

/// A stored sweep member.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SweepMemberRecord {
    /// Row id.
    pub id: i64,
    /// Sweep.
    pub sweep_id: i64,
    /// Position in the expansion.
    pub member_index: usize,
    /// Configuration row.
    pub config_id: i64,
    /// Dataset folder.
    pub dataset_path: Option<String>,
    /// Repeat number.
    pub repeat_index: usize,
    /// Status (of its latest run).
    pub status: RunStatus,
    /// Its latest run.
    pub run_id: Option<i64>,
    /// Runs started for it so far.
    pub attempts: usize,
}

/// A note attached to a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NoteRecord {
    /// Row id.
    pub id: i64,
    /// Text.
    pub text: String,
    /// Creation time (Unix s).
    pub created_at: f64,
}
