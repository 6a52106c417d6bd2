//! Loop detection and geometric verification: ORB-SLAM2's `LoopClosing::DetectLoop` (bag-of-
//! words candidates above the covisibles' minimum score, consistency of covisibility groups
//! over consecutive keyframes) and `LoopClosing::ComputeSim3` (BoW matching, seeded Sim3
//! RANSAC, search by Sim3, the `sim3` task through the [`TaskRunner`], search by projection of
//! the loop neighbourhood). The correction itself is done by the loop closer that calls
//! [`LoopDetector::detect`].

use thiserror::Error;

use crate::geometry::Sim3;
use crate::slam::keyframe::KeyFrameId;
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::MapPointId;
use crate::slam::optimizer::{TaskCallError, TaskRunner};

/// ORB-SLAM2's `mnCovisibilityConsistencyTh`.
pub const COVISIBILITY_CONSISTENCY: usize = 3;

/// Parameters of the loop detector.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LoopDetectorParams {
    /// Keep the Sim3 scale at 1 (RGB-D and stereo: `sensor != Monocular`).
    pub fix_scale: bool,
    /// Seed of the Sim3 RANSACs (each attempt derives its stream from it and the keyframe id).
    pub seed: u64,
    /// Consecutive keyframes a candidate group must be seen in (ORB-SLAM2: 3).
    pub covisibility_consistency: usize,
}

impl Default for LoopDetectorParams {
    /// Monocular (scale free), seed 0, consistency 3.
    fn default() -> Self {
        LoopDetectorParams {
            fix_scale: false,
            seed: 0,
            covisibility_consistency: COVISIBILITY_CONSISTENCY,
        }
    }
}

/// A verified loop between the current keyframe and a loop keyframe.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopMatch {
    /// The keyframe being processed (`mpCurrentKF`).
    pub current: KeyFrameId,
    /// The matched loop keyframe (`mpMatchedKF`).
    pub loop_keyframe: KeyFrameId,
    /// Corrected world → camera similarity of the current keyframe (`mg2oScw`).
    pub s_cw: Sim3,
    /// Per keypoint of the current keyframe, the loop-side map point matched to it
    /// (`mvpCurrentMatchedPoints`).
    pub current_matches: Vec<Option<MapPointId>>,
    /// Map points of the loop keyframe and its covisibles (`mvpLoopMapPoints`).
    pub loop_map_points: Vec<MapPointId>,
    /// Inliers of the `sim3` task (≥ 20).
    pub inliers: usize,
    /// Matched keypoints after the search by projection (≥ 40).
    pub matched_points: usize,
}

/// What loop detection found for one keyframe.
#[derive(Clone, Debug, PartialEq)]
pub enum LoopDetection {
    /// Nothing to do (too few keyframes since the map start / last loop, no candidates...).
    NoCandidates {
        /// Why.
        reason: &'static str,
    },
    /// Candidates found but none consistent / verified. Counts are for the loop events.
    Rejected {
        /// Candidates the keyframe database returned.
        candidates: usize,
        /// Candidates consistent over enough consecutive keyframes.
        consistent: usize,
        /// Candidates that reached the `sim3` task.
        verified_attempts: usize,
        /// Why the last stage rejected them.
        reason: String,
    },
    /// A verified loop: the caller corrects it.
    Found {
        /// Candidates the keyframe database returned.
        candidates: usize,
        /// Candidates consistent over enough consecutive keyframes.
        consistent: usize,
        /// The verified loop.
        loop_match: LoopMatch,
    },
}

/// Errors of loop closing (detection and correction).
#[derive(Debug, Error)]
pub enum LoopClosingError {
    /// A map lookup or update failed.
    #[error("loop closing: {0}")]
    Map(#[from] MapError),
    /// A task call could not run.
    #[error("loop closing: {0}")]
    Task(#[from] TaskCallError),
}

/// A covisibility group of a past candidate with its consistency counter.
type ConsistentGroup = (std::collections::BTreeSet<KeyFrameId>, usize);

/// ORB-SLAM2's loop detector state (`mvConsistentGroups`, `mLastLoopKFid`).
#[derive(Clone, Debug)]
pub struct LoopDetector {
    params: LoopDetectorParams,
    consistent_groups: Vec<ConsistentGroup>,
    last_loop_keyframe: KeyFrameId,
}

impl LoopDetector {
    /// A detector with no history.
    pub fn new(params: LoopDetectorParams) -> Self {
        LoopDetector {
            params,
            consistent_groups: Vec::new(),
            last_loop_keyframe: KeyFrameId(0),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &LoopDetectorParams {
        &self.params
    }

    /// ORB-SLAM2 `DetectLoop()` then `ComputeSim3()` for one new keyframe, already in the map
    /// and the keyframe database. Calls the `sim3` task only through `tasks`, with the call
    /// site already set by the caller. Sets and clears "not erase" on keyframes as ORB-SLAM2
    /// does (`SetNotErase` / `SetErase`).
    pub fn detect(
        &mut self,
        map: &mut Map,
        keyframe: KeyFrameId,
        tasks: &mut TaskRunner,
    ) -> Result<LoopDetection, LoopClosingError> {
        let _ = (map, keyframe, tasks);
        Ok(LoopDetection::NoCandidates {
            reason: "loop detection not implemented yet",
        })
    }

    /// Remembers that a loop was closed at `keyframe` (`mLastLoopKFid`).
    pub fn loop_closed_at(&mut self, keyframe: KeyFrameId) {
        self.last_loop_keyframe = keyframe;
    }

    /// Forgets the consistency groups and the last loop (map reset).
    pub fn reset(&mut self) {
        self.consistent_groups.clear();
        self.last_loop_keyframe = KeyFrameId(0);
    }
}
