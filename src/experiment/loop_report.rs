//! What a run's loop detector saw, kept in the run folder (`loops.json`: every
//! [`LoopEvent`] with its [`LoopDiagnosis`]) and summarised for the run JSON
//! (`loop_detection`: keyframes seen, candidates considered, how many keyframes each stage
//! rejected, the loops closed), so that a missed loop can be explained: which keyframe the
//! database ranked best, its BoW score against the covisibles' minimum, the consistency
//! counter, and the stage that stopped it.
//!
//! [`ground_truth_check`] compares each keyframe's best candidate with the ground truth
//! (within a distance and an angle: a true revisit), for place-recognition precision and recall.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::eval::matching_time_indices;
use crate::geometry::SE3;
use crate::slam::loop_closing::{LoopEvent, LoopOutcome};
use crate::slam::loop_detection::{LoopDiagnosis, LoopStage};

/// The file of a run folder holding every loop event.
pub const LOOP_FILE: &str = "loops.json";

/// Errors reading or writing the loop file.
#[derive(Debug, thiserror::Error)]
pub enum LoopFileError {
    /// The file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a JSON array of loop events.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// serde's message (with line and column).
        message: String,
    },
}

/// Writes `events` to `dir/loops.json` (pretty JSON array).
pub fn write_loop_file(dir: &Path, events: &[LoopEvent]) -> Result<PathBuf, LoopFileError> {
    let path = dir.join(LOOP_FILE);
    let text = serde_json::to_string_pretty(events).map_err(|e| LoopFileError::Format {
        path: path.clone(),
        message: e.to_string(),
    })?;
    std::fs::write(&path, text + "\n").map_err(|source| LoopFileError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// Reads `dir/loops.json`; `Ok(None)` when the run folder has none (imports, older runs).
pub fn read_loop_file(dir: &Path) -> Result<Option<Vec<LoopEvent>>, LoopFileError> {
    let path = dir.join(LOOP_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(LoopFileError::Io { path, source }),
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| LoopFileError::Format {
            path,
            message: e.to_string(),
        })
}

/// A closed loop, for the summary.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClosedLoop {
    /// The keyframe that closed it.
    pub keyframe: u32,
    /// The loop keyframe.
    pub loop_keyframe: Option<u32>,
    /// The frame during which it was closed.
    pub frame_index: usize,
    /// Inliers of the accepted `sim3` call.
    pub inliers: usize,
    /// Matches after the search by projection.
    pub matched_points: usize,
}

/// The run JSON's `loop_detection`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LoopSummary {
    /// Keyframes loop closing processed.
    pub keyframes: usize,
    /// Keyframes the database was queried for (not too early).
    pub queried: usize,
    /// Candidates the database returned, summed over the keyframes.
    pub candidates: usize,
    /// Candidates that reached `ComputeSim3`, summed.
    pub consistent: usize,
    /// Keyframes per stage that stopped them (`accepted` for loops), every stage listed.
    pub stages: BTreeMap<&'static str, usize>,
    /// The loops closed.
    pub closed: Vec<ClosedLoop>,
}

/// Summarises a run's loop events.
pub fn summarize(events: &[LoopEvent]) -> LoopSummary {
    let mut summary = LoopSummary {
        keyframes: events.len(),
        stages: LoopStage::ALL.iter().map(|s| (s.name(), 0)).collect(),
        ..LoopSummary::default()
    };
    for event in events {
        let stage = event.diagnosis.as_ref().map(|d| d.stage);
        if let Some(stage) = stage {
            *summary.stages.entry(stage.name()).or_insert(0) += 1;
            if stage != LoopStage::TooEarly {
                summary.queried += 1;
            }
        }
        summary.candidates += event.candidates;
        summary.consistent += event.consistent;
        if event.outcome == LoopOutcome::Closed {
            summary.closed.push(ClosedLoop {
                keyframe: event.keyframe,
                loop_keyframe: event.loop_keyframe,
                frame_index: event.frame_index,
                inliers: event.inliers,
                matched_points: event.matched_points,
            });
        }
    }
    summary
}

/// How the best candidate of one keyframe compares with the ground truth (`eval loops`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CandidateTruth {
    /// The keyframe.
    pub keyframe: u32,
    /// Its time stamp.
    pub timestamp: f64,
    /// The best candidate (id).
    pub candidate: u32,
    /// Its time stamp.
    pub candidate_timestamp: f64,
    /// The candidate's BoW score.
    pub score: f64,
    /// Whether it reached the covisibles' minimum score.
    pub above_min_score: bool,
    /// Ground-truth distance between the two camera centres (m).
    pub distance: f64,
    /// Ground-truth angle between the two camera orientations (degrees).
    pub angle_deg: f64,
    /// Within the distance and angle limits.
    pub true_revisit: bool,
    /// The stage that stopped the keyframe.
    pub stage: LoopStage,
}

/// For every queried keyframe with a best candidate: the ground-truth distance and angle to
/// it and whether that is a true revisit (≤ `max_distance` m and ≤ `max_angle_deg`).
/// `ground_truth` holds camera-to-world poses sorted by time; a stamp is given the nearest
/// ground-truth pose as evo associates ([`matching_time_indices`]), and a keyframe whose stamp
/// or candidate stamp is farther than `max_dt` from every ground-truth stamp is skipped.
pub fn ground_truth_check(
    events: &[LoopEvent],
    ground_truth: &[(f64, SE3)],
    max_dt: f64,
    max_distance: f64,
    max_angle_deg: f64,
) -> Vec<CandidateTruth> {
    // The keyframes with a best candidate, and both stamps of each, associated in one pass.
    let judged: Vec<(&LoopEvent, &LoopDiagnosis, u32, f64, f64)> = events
        .iter()
        .filter_map(|event| {
            let d = event.diagnosis.as_deref()?;
            Some((
                event,
                d,
                d.best_candidate?,
                d.best_candidate_timestamp?,
                d.best_score?,
            ))
        })
        .collect();
    let pairs: Vec<(f64, f64)> = judged
        .iter()
        .map(|(_, d, _, candidate_timestamp, _)| (d.timestamp, *candidate_timestamp))
        .collect();
    let truths = pair_truths(&pairs, ground_truth, max_dt);
    let mut rows = Vec::new();
    for (k, (event, d, candidate, candidate_timestamp, score)) in judged.into_iter().enumerate() {
        let Some((distance, angle_deg)) = truths[k] else {
            continue;
        };
        rows.push(CandidateTruth {
            keyframe: event.keyframe,
            timestamp: d.timestamp,
            candidate,
            candidate_timestamp,
            score,
            above_min_score: d.min_score.is_none_or(|m| score >= m),
            distance,
            angle_deg,
            true_revisit: distance <= max_distance && angle_deg <= max_angle_deg,
            stage: d.stage,
        });
    }
    rows
}

/// The ground-truth distance (m) and angle (degrees) between the camera poses at the two
/// stamps of each pair; `None` for a pair with a stamp farther than `max_dt` from every
/// ground-truth stamp. `ground_truth` is sorted by time.
fn pair_truths(
    pairs: &[(f64, f64)],
    ground_truth: &[(f64, SE3)],
    max_dt: f64,
) -> Vec<Option<(f64, f64)>> {
    let queries: Vec<f64> = pairs.iter().flat_map(|(a, b)| [*a, *b]).collect();
    let stamps: Vec<f64> = ground_truth.iter().map(|(t, _)| *t).collect();
    let mut pose_of: Vec<Option<&SE3>> = vec![None; queries.len()];
    let (query_indices, truth_indices) = matching_time_indices(&queries, &stamps, max_dt, 0.0);
    for (q, t) in query_indices.into_iter().zip(truth_indices) {
        pose_of[q] = ground_truth.get(t).map(|(_, pose)| pose);
    }
    (0..pairs.len())
        .map(|k| {
            let (a, b) = (pose_of[2 * k]?, pose_of[2 * k + 1]?);
            let relative = a.inverse() * *b;
            Some((
                relative.translation().norm(),
                relative.rotation().angle().to_degrees(),
            ))
        })
        .collect()
}

/// How a closed loop's two keyframes compare with the ground truth (`eval loops`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClosedLoopTruth {
    /// The keyframe that closed the loop.
    pub keyframe: u32,
    /// The loop keyframe.
    pub loop_keyframe: u32,
    /// The frame during which it was closed.
    pub frame_index: usize,
    /// Ground-truth distance between the two camera centres (m).
    pub distance: f64,
    /// Ground-truth angle between the two camera orientations (degrees).
    pub angle_deg: f64,
    /// Within the distance and angle limits.
    pub true_revisit: bool,
}

/// Every closed loop of `events` judged by the ground truth as [`ground_truth_check`] judges
/// candidates. A keyframe's time stamp comes from its own event (every keyframe loop closing
/// processed has one) or else from an event naming it as the best candidate; a loop whose keyframes have no stamp or no ground truth within
/// `max_dt` is skipped.
pub fn closed_loop_truths(
    events: &[LoopEvent],
    ground_truth: &[(f64, SE3)],
    max_dt: f64,
    max_distance: f64,
    max_angle_deg: f64,
) -> Vec<ClosedLoopTruth> {
    let mut stamp_of: BTreeMap<u32, f64> = BTreeMap::new();
    for d in events.iter().filter_map(|e| e.diagnosis.as_deref()) {
        if let (Some(candidate), Some(stamp)) = (d.best_candidate, d.best_candidate_timestamp) {
            stamp_of.insert(candidate, stamp);
        }
    }
    for event in events {
        if let Some(d) = event.diagnosis.as_deref() {
            stamp_of.insert(event.keyframe, d.timestamp);
        }
    }
    let closed: Vec<(&LoopEvent, u32, f64, f64)> = events
        .iter()
        .filter(|e| e.outcome == LoopOutcome::Closed)
        .filter_map(|e| {
            let loop_keyframe = e.loop_keyframe?;
            Some((
                e,
                loop_keyframe,
                *stamp_of.get(&e.keyframe)?,
                *stamp_of.get(&loop_keyframe)?,
            ))
        })
        .collect();
    let pairs: Vec<(f64, f64)> = closed.iter().map(|(_, _, a, b)| (*a, *b)).collect();
    let truths = pair_truths(&pairs, ground_truth, max_dt);
    closed
        .into_iter()
        .zip(truths)
        .filter_map(|((event, loop_keyframe, _, _), truth)| {
            let (distance, angle_deg) = truth?;
            Some(ClosedLoopTruth {
                keyframe: event.keyframe,
                loop_keyframe,
                frame_index: event.frame_index,
                distance,
                angle_deg,
                true_revisit: distance <= max_distance && angle_deg <= max_angle_deg,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SO3;
    use crate::slam::keyframe::KeyFrameId;
    use crate::slam::loop_detection::LoopDiagnosis;
    use nalgebra::Vector3;

    fn event(keyframe: u32, stage: LoopStage, best: Option<(u32, f64, f64)>) -> LoopEvent {
        let mut event = LoopEvent::new(KeyFrameId(keyframe), keyframe as usize * 10);
        let mut diagnosis = LoopDiagnosis {
            timestamp: f64::from(keyframe),
            stage,
            min_score: Some(0.05),
            ..LoopDiagnosis::default()
        };
        if let Some((candidate, stamp, score)) = best {
            diagnosis.best_candidate = Some(candidate);
            diagnosis.best_candidate_timestamp = Some(stamp);
            diagnosis.best_score = Some(score);
        }
        event.diagnosis = Some(Box::new(diagnosis));
        if stage == LoopStage::Accepted {
            event.outcome = LoopOutcome::Closed;
            event.loop_keyframe = best.map(|b| b.0);
            event.candidates = 1;
            event.consistent = 1;
        }
        event
    }

    #[test]
    fn the_summary_counts_every_stage_and_lists_the_loops() {
        let events = vec![
            event(0, LoopStage::TooEarly, None),
            event(11, LoopStage::Score, Some((2, 2.0, 0.03))),
            event(12, LoopStage::Consistency, Some((2, 2.0, 0.08))),
            event(13, LoopStage::Accepted, Some((3, 3.0, 0.2))),
        ];
        let summary = summarize(&events);
        assert_eq!(summary.keyframes, 4);
        assert_eq!(summary.queried, 3);
        assert_eq!(summary.stages.len(), LoopStage::ALL.len());
        assert_eq!(summary.stages["score"], 1);
        assert_eq!(summary.stages["too-early"], 1);
        assert_eq!(summary.stages["sim3-inliers"], 0);
        assert_eq!(summary.closed.len(), 1);
        assert_eq!(summary.closed[0].loop_keyframe, Some(3));
        assert_eq!(summary.closed[0].frame_index, 130);
    }

    #[test]
    fn the_loop_file_round_trips_and_a_missing_one_is_none() {
        let dir = std::env::temp_dir().join(format!("slamopt-loopfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        assert!(read_loop_file(&dir).expect("readable").is_none());
        let events = vec![event(12, LoopStage::Consistency, Some((2, 2.0, 0.08)))];
        write_loop_file(&dir, &events).expect("written");
        assert_eq!(read_loop_file(&dir).expect("read"), Some(events));
        std::fs::write(dir.join(LOOP_FILE), "[{\"keyframe\": 1}").expect("write");
        let error = read_loop_file(&dir).expect_err("truncated");
        assert!(error.to_string().contains(LOOP_FILE), "{error}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn candidates_are_judged_by_ground_truth_distance_and_angle() {
        let pose = |x: f64, yaw_deg: f64| {
            SE3::new(
                SO3::exp(&Vector3::new(0.0, 0.0, yaw_deg.to_radians())),
                Vector3::new(x, 0.0, 0.0),
            )
        };
        let ground_truth = vec![
            (1.0, pose(0.0, 0.0)),
            (2.0, pose(1.0, 0.0)),
            (3.0, pose(0.1, 10.0)),
            (4.0, pose(0.1, 60.0)),
        ];
        let events = vec![
            event(3, LoopStage::Consistency, Some((1, 1.0, 0.1))),
            event(4, LoopStage::Score, Some((1, 1.0, 0.01))),
            event(2, LoopStage::Score, Some((1, 1.0, 0.1))),
            event(9, LoopStage::Score, Some((1, 100.0, 0.1))),
        ];
        let rows = ground_truth_check(&events, &ground_truth, 0.01, 0.3, 30.0);
        assert_eq!(
            rows.len(),
            3,
            "the candidate without ground truth is skipped"
        );
        assert!(rows[0].true_revisit);
        assert!((rows[0].angle_deg - 10.0).abs() < 1e-9);
        assert!((rows[0].distance - 0.1).abs() < 1e-9);
        assert!(!rows[1].true_revisit, "60 degrees apart");
        assert!(!rows[1].above_min_score);
        assert!(!rows[2].true_revisit, "1 m apart");
    }
}
