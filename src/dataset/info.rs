//! What `slamopt dataset info` reports about a sequence: kind, frame count, rate (median
//! Δt), resolution (from the first image's header), sensors, calibration (of the default
//! sensor: the rectified pinhole for EuRoC stereo) and its source, the stereo rectification,
//! and ground-truth coverage (first/last ground-truth stamp against the frames, and the
//! fraction of frames with a ground-truth stamp within 0.02 s; KITTI poses match by index).

use crate::eval::{self, TrajectoryFormat};

use super::error::DatasetError;
use super::sequence::{GroundTruthFrame, Sensor, Sequence};

/// Largest frame/ground-truth stamp difference counted as covered, seconds.
pub const COVERAGE_MAX_DIFFERENCE: f64 = 0.02;

/// Ground-truth coverage of the frames.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GroundTruthCoverage {
    /// The ground-truth file.
    pub path: String,
    /// `tum`, `euroc` or `kitti`.
    pub format: String,
    /// What the poses describe (camera or body).
    pub frame: GroundTruthFrame,
    /// Number of poses.
    pub poses: usize,
    /// First ground-truth stamp (s).
    pub first_stamp: f64,
    /// Last ground-truth stamp (s).
    pub last_stamp: f64,
    /// Frames with a ground-truth stamp within [`COVERAGE_MAX_DIFFERENCE`] (KITTI: by index).
    pub frames_covered: usize,
    /// `frames_covered / frames`.
    pub fraction_covered: f64,
}

/// The calibration values reported.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CalibrationSummary {
    /// Where the calibration came from.
    pub source: String,
    /// `[fx, fy, cx, cy]`.
    pub intrinsics: [f64; 4],
    /// `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
    /// Stereo baseline × fx, when known.
    pub bf: Option<f64>,
    /// Depth factor (TUM), when set.
    pub depth_map_factor: Option<f64>,
    /// ORB features per image.
    pub orb_features: u32,
    /// The sensor these values are for (the default one; stereo values are the rectified ones).
    pub sensor: Sensor,
    /// How stereo pairs are rectified, when they are (e.g. `stereo rectified (Bouguet, ...)`).
    pub rectification: Option<String>,
}

/// Everything `slamopt dataset info` prints.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SequenceSummary {
    /// The dataset folder.
    pub path: String,
    /// `tum`, `euroc` or `kitti`.
    pub kind: super::DatasetKind,
    /// Number of frames (colour frames for TUM, left frames for stereo).
    pub frames: usize,
    /// TUM: frames with an associated depth image.
    pub depth_pairs: Option<usize>,
    /// Stereo: frames with a right image.
    pub stereo_pairs: Option<usize>,
    /// First frame stamp (s).
    pub first_stamp: f64,
    /// Last frame stamp (s).
    pub last_stamp: f64,
    /// Median frame interval (s); 0 for a single frame.
    pub median_dt: f64,
    /// 1 / median interval (Hz); 0 for a single frame.
    pub rate_hz: f64,
    /// `[width, height]` of the first image.
    pub resolution: [u32; 2],
    /// Available sensor configurations, the default first.
    pub sensors: Vec<Sensor>,
    /// Calibration and its source.
    pub calibration: CalibrationSummary,
    /// Ground-truth coverage, when the folder has ground truth.
    pub ground_truth: Option<GroundTruthCoverage>,
    /// Remarks of the readers.
    pub notes: Vec<String>,
}

fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let mid = values.len() / 2;
    if values.len() % 2 == 1 {
        values[mid]
    } else {
        0.5 * (values[mid - 1] + values[mid])
    }
}

fn format_name(format: TrajectoryFormat) -> &'static str {
    match format {
        TrajectoryFormat::Tum => "tum",
        TrajectoryFormat::EurocCsv => "euroc",
        TrajectoryFormat::Kitti => "kitti",
    }
}

/// Fraction of `stamps` with a value of the sorted `reference` within `max_difference`.
pub fn count_covered(stamps: &[f64], reference_sorted: &[f64], max_difference: f64) -> usize {
    stamps
        .iter()
        .filter(|&&stamp| {
            let at = reference_sorted.partition_point(|&r| r < stamp);
            let after = reference_sorted.get(at).map(|&r| r - stamp);
            let before = at
                .checked_sub(1)
                .and_then(|i| reference_sorted.get(i))
                .map(|&r| stamp - r);
            [after, before]
                .into_iter()
                .flatten()
                .any(|diff| diff <= max_difference)
        })
        .count()
}

fn coverage(sequence: &Sequence) -> Result<Option<GroundTruthCoverage>, DatasetError> {
    let Some(ground_truth) = &sequence.ground_truth else {
        return Ok(None);
    };
    let trajectory = eval::read_trajectory(&ground_truth.path, ground_truth.format)?;
    let frame_stamps = sequence.stamps();
    let (stamps, covered) = match ground_truth.format {
        TrajectoryFormat::Kitti => {
            // One pose per frame line: the pose stamps are the first frame stamps.
            let n = trajectory.len().min(frame_stamps.len());
            (frame_stamps[..n].to_vec(), n)
        }
        _ => {
            let mut stamps = trajectory.stamps.clone().unwrap_or_default();
            stamps.sort_by(f64::total_cmp);
            let covered = count_covered(&frame_stamps, &stamps, COVERAGE_MAX_DIFFERENCE);
            (stamps, covered)
        }
    };
    let first_stamp = stamps.first().copied().unwrap_or(f64::NAN);
    let last_stamp = stamps.last().copied().unwrap_or(f64::NAN);
    Ok(Some(GroundTruthCoverage {
        path: ground_truth.path.display().to_string(),
        format: format_name(ground_truth.format).to_string(),
        frame: ground_truth.frame,
        poses: trajectory.len(),
        first_stamp,
        last_stamp,
        frames_covered: covered,
        fraction_covered: covered as f64 / frame_stamps.len().max(1) as f64,
    }))
}

/// Summarises a sequence (reads the first image's header and the ground-truth file).
pub fn summarize(sequence: &Sequence) -> Result<SequenceSummary, DatasetError> {
    let first = sequence
        .frames
        .first()
        .ok_or_else(|| DatasetError::NoFrames {
            path: sequence.root.clone(),
        })?;
    let (width, height) =
        image::image_dimensions(&first.image).map_err(|err| DatasetError::Decode {
            path: first.image.clone(),
            message: err.to_string(),
        })?;
    let stamps = sequence.stamps();
    let mut intervals: Vec<f64> = stamps.windows(2).map(|pair| pair[1] - pair[0]).collect();
    let median_dt = median(&mut intervals);
    let sensor = sequence.default_sensor();
    let settings = sequence.settings_for(sensor);
    let c = &settings.calibration;
    let has = |sensor: Sensor| sequence.sensors.contains(&sensor);
    Ok(SequenceSummary {
        path: sequence.root.display().to_string(),
        kind: sequence.kind,
        frames: sequence.frames.len(),
        depth_pairs: has(Sensor::RgbD)
            .then(|| sequence.frames.iter().filter(|f| f.depth.is_some()).count()),
        stereo_pairs: has(Sensor::Stereo)
            .then(|| sequence.frames.iter().filter(|f| f.right.is_some()).count()),
        first_stamp: stamps.first().copied().unwrap_or(f64::NAN),
        last_stamp: stamps.last().copied().unwrap_or(f64::NAN),
        median_dt,
        rate_hz: if median_dt > 0.0 {
            1.0 / median_dt
        } else {
            0.0
        },
        resolution: [width, height],
        sensors: sequence.sensors.clone(),
        calibration: CalibrationSummary {
            source: sequence.calibration_source.to_string(),
            intrinsics: [c.fx, c.fy, c.cx, c.cy],
            distortion: [c.k1, c.k2, c.p1, c.p2, c.k3],
            bf: c.bf,
            depth_map_factor: settings.depth_map_factor,
            orb_features: settings.orb.n_features,
            sensor,
            rectification: sequence.rectification.as_ref().map(ToString::to_string),
        },
        ground_truth: coverage(sequence)?,
        notes: sequence.notes.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_counts_nearest_within_window() {
        let reference = [1.0, 2.0, 3.0];
        assert_eq!(
            count_covered(&[0.99, 1.5, 2.019, 3.021, 10.0], &reference, 0.02),
            2
        );
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(&mut []), 0.0);
    }
}
