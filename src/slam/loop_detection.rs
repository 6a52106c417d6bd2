//! Loop detection and geometric verification: ORB-SLAM2's `LoopClosing::DetectLoop` (bag-of-
//! words candidates above the covisibles' minimum score, consistency of covisibility groups
//! over consecutive keyframes) and `LoopClosing::ComputeSim3` (BoW matching, seeded Sim3
//! RANSAC, search by Sim3, the `sim3` task through the [`TaskRunner`], search by projection of
//! the loop neighbourhood). The correction itself is done by the loop closer that calls
//! [`LoopDetector::detect`].

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::geometry::{PinholeCamera, Sim3};
use crate::problems::sim3::{Intrinsics, Sim3Input, Sim3Maps, Sim3Task};
use crate::problems::task::{orb_constants, TaskControl, TaskError, TaskOutcome};
use crate::rng::SeededRng;
use crate::slam::keyframe::{KeyFrame, KeyFrameId};
use crate::slam::loop_search::{
    search_by_bow_keyframes, search_by_projection_sim3, search_by_sim3, LoopSearchError,
    LOOP_BOW_RATIO, LOOP_PROJECTION_RADIUS, SIM3_SEARCH_RADIUS,
};
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::MapPointId;
use crate::slam::optimizer::{TaskCallError, TaskRunner};
use crate::slam::sim3_solver::{Sim3Match, Sim3Ransac, Sim3RansacParams, Sim3SolverError};

/// ORB-SLAM2's `mnCovisibilityConsistencyTh`.
pub const COVISIBILITY_CONSISTENCY: usize = 3;
/// No detection before this many keyframes after the map start or the last loop
/// (`mpCurrentKF->mnId < mLastLoopKFid + 10`).
pub const MIN_KEYFRAMES_SINCE_LOOP: u32 = 10;
/// A candidate needs this many BoW matches to get a Sim3 RANSAC.
pub const MIN_BOW_MATCHES: usize = 20;
/// RANSAC iterations per candidate and round (`pSolver->iterate(5, ...)`).
pub const RANSAC_ITERATIONS_PER_ROUND: usize = 5;
/// The `sim3` task must keep this many inliers.
pub const MIN_SIM3_INLIERS: usize = 20;
/// The loop is accepted with this many matches after the search by projection.
pub const MIN_PROJECTION_MATCHES: usize = 40;

/// The loop-detection choices a run configures (configuration key `loop_detection`); the
/// default is ORB-SLAM2's behaviour.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopDetectionOptions {
    /// Consecutive keyframes whose candidate groups must overlap before a candidate is
    /// verified (ORB-SLAM2's `mnCovisibilityConsistencyTh`, 3).
    pub consistency: usize,
    /// Departure from ORB-SLAM2, off (`None`) by default: keyframes connected to the current
    /// one (sharing map points) but at least this many seconds older stay loop candidates.
    /// ORB-SLAM2 excludes every connected keyframe, so a revisit that tracking already tied
    /// to the old map (common in small hand-held RGB-D scenes) never closes a loop.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub revisit_after_s: Option<f64>,
    /// Which old keyframe a verified loop is closed with (ORB-SLAM2: the verified candidate).
    #[serde(skip_serializing_if = "LoopKeyframeChoice::is_verified")]
    pub loop_keyframe: LoopKeyframeChoice,
}

/// Which old keyframe a verified loop is closed with: the loop edge's far end, the keyframe
/// the essential graph holds fixed, the pair a loop is reported as.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopKeyframeChoice {
    /// ORB-SLAM2's `mpMatchedKF`: the candidate whose Sim3 was verified first. The candidate
    /// is the best-scoring keyframe of its covisibility group, which on a slow hand-held
    /// revisit is often a neighbour of the view the camera really returned to.
    #[default]
    Verified,
    /// Departure from ORB-SLAM2 (in the spirit of ORB-SLAM3's `pMostBoWMatchesKF` in
    /// `DetectCommonRegionsFromBoW`, which also looks past the candidate into its
    /// covisibles): once the loop is verified, the keyframe whose camera centre is nearest
    /// the current keyframe's corrected pose, among the keyframes that could have been
    /// candidates and observe at least [`NEAREST_MIN_SHARED_POINTS`] of the matched loop
    /// points. The similarity of the current keyframe is the same; only the loop keyframe
    /// changes.
    Nearest,
}

/// The matched loop points a keyframe must observe to be chosen by
/// [`LoopKeyframeChoice::Nearest`] (ORB-SLAM2's `sim3` inlier minimum).
pub const NEAREST_MIN_SHARED_POINTS: usize = MIN_SIM3_INLIERS;

impl LoopKeyframeChoice {
    /// Whether this is ORB-SLAM2's choice.
    pub fn is_verified(&self) -> bool {
        *self == LoopKeyframeChoice::Verified
    }
}

impl Default for LoopDetectionOptions {
    fn default() -> Self {
        LoopDetectionOptions {
            consistency: COVISIBILITY_CONSISTENCY,
            revisit_after_s: None,
            loop_keyframe: LoopKeyframeChoice::Verified,
        }
    }
}

impl LoopDetectionOptions {
    /// Whether these are ORB-SLAM2's choices.
    pub fn is_default(&self) -> bool {
        *self == LoopDetectionOptions::default()
    }

    /// Checks the values: consistency ≥ 1, a finite positive revisit gap.
    pub fn validate(&self) -> Result<(), String> {
        if self.consistency == 0 {
            return Err("consistency must be at least 1".into());
        }
        if let Some(gap) = self.revisit_after_s {
            if !(gap.is_finite() && gap > 0.0) {
                return Err(format!(
                    "revisit_after_s must be a positive number of seconds, got {gap}"
                ));
            }
        }
        Ok(())
    }
}

/// Parameters of the loop detector.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopDetectorParams {
    /// Keep the Sim3 scale at 1 (RGB-D and stereo: `sensor != Monocular`).
    pub fix_scale: bool,
    /// Seed of the Sim3 RANSACs (each attempt derives its stream from it and the keyframe id).
    pub seed: u64,
    /// Consecutive keyframes a candidate group must be seen in (ORB-SLAM2: 3).
    pub covisibility_consistency: usize,
    /// See [`LoopDetectionOptions::revisit_after_s`] (ORB-SLAM2: `None`).
    pub revisit_after_s: Option<f64>,
    /// See [`LoopDetectionOptions::loop_keyframe`] (ORB-SLAM2: the verified candidate).
    pub loop_keyframe: LoopKeyframeChoice,
}

impl Default for LoopDetectorParams {
    /// Monocular (scale free), seed 0, consistency 3.
    fn default() -> Self {
        LoopDetectorParams {
            fix_scale: false,
            seed: 0,
            covisibility_consistency: COVISIBILITY_CONSISTENCY,
            revisit_after_s: None,
            loop_keyframe: LoopKeyframeChoice::Verified,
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

/// How far a keyframe got through loop detection: the stage that rejected its best candidate,
/// in the order of `DetectLoop` / `ComputeSim3`.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum LoopStage {
    /// Fewer than 10 keyframes since the map start or the last loop: not queried.
    #[default]
    TooEarly,
    /// Every keyframe sharing a word with it is connected to it (shares map points), or none
    /// shares a word: nothing to score.
    AllConnected,
    /// No keyframe (group) scored at least the covisibles' minimum BoW score.
    Score,
    /// Candidates, but none whose covisibility group was seen in enough consecutive
    /// keyframes.
    Consistency,
    /// Consistent candidates, none with 20 BoW matches.
    BowMatches,
    /// The Sim3 RANSACs found no hypothesis.
    Sim3Ransac,
    /// The `sim3` task kept fewer than 20 inliers (or failed).
    Sim3Inliers,
    /// The search by projection matched fewer than 40 points.
    ProjectionMatches,
    /// Verified: the loop is corrected.
    Accepted,
}

impl LoopStage {
    /// The kebab-case name (as in JSON).
    pub fn name(self) -> &'static str {
        match self {
            LoopStage::TooEarly => "too-early",
            LoopStage::AllConnected => "all-connected",
            LoopStage::Score => "score",
            LoopStage::Consistency => "consistency",
            LoopStage::BowMatches => "bow-matches",
            LoopStage::Sim3Ransac => "sim3-ransac",
            LoopStage::Sim3Inliers => "sim3-inliers",
            LoopStage::ProjectionMatches => "projection-matches",
            LoopStage::Accepted => "accepted",
        }
    }

    /// Every stage, in order.
    pub const ALL: [LoopStage; 9] = [
        LoopStage::TooEarly,
        LoopStage::AllConnected,
        LoopStage::Score,
        LoopStage::Consistency,
        LoopStage::BowMatches,
        LoopStage::Sim3Ransac,
        LoopStage::Sim3Inliers,
        LoopStage::ProjectionMatches,
        LoopStage::Accepted,
    ];
}

/// Why one keyframe did (or did not) close a loop: what `DetectLoop` and `ComputeSim3` saw.
/// Time stamps let an evaluator compare the keyframe and its best candidate with the ground
/// truth.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopDiagnosis {
    /// Time stamp of the keyframe.
    pub timestamp: f64,
    /// The stage that rejected it ([`LoopStage::Accepted`] for a loop).
    pub stage: LoopStage,
    /// The lowest BoW score between the keyframe and its covisibles (`minScore`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_score: Option<f64>,
    /// Keyframes the database scored (sharing > 0.8 of the most shared words, not connected).
    pub scored: usize,
    /// The best-scoring of them (id), whether or not it reached `min_score`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_candidate: Option<u32>,
    /// Its time stamp.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_candidate_timestamp: Option<f64>,
    /// Its BoW score.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_score: Option<f64>,
    /// Candidates after the covisibility accumulation (`DetectLoopCandidates`).
    pub candidates: usize,
    /// The highest consistency counter of this keyframe's candidate groups (a candidate goes
    /// on to `ComputeSim3` when it reaches the threshold).
    pub consistency: usize,
    /// The threshold (`mnCovisibilityConsistencyTh`).
    pub consistency_required: usize,
    /// Candidates that reached `ComputeSim3`.
    pub consistent: usize,
    /// Most BoW matches of a consistent candidate.
    pub best_bow_matches: usize,
    /// Sim3 RANSAC hypotheses found.
    pub ransac_hypotheses: usize,
    /// Most inliers the `sim3` task kept.
    pub best_sim3_inliers: usize,
    /// Matches after the search by projection (0 when not reached).
    pub projection_matches: usize,
    /// The candidate that went farthest through verification (id).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verified_candidate: Option<u32>,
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
    /// A matcher refused its input.
    #[error("loop closing: {0}")]
    Search(#[from] LoopSearchError),
    /// The Sim3 RANSAC refused its input.
    #[error("loop closing: Sim3 RANSAC: {0}")]
    Sim3Solver(#[from] Sim3SolverError),
}

/// A covisibility group (a candidate and its connected keyframes) with its consistency
/// counter (ORB-SLAM2's `ConsistentGroup`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConsistentGroup {
    /// The keyframes of the group.
    pub keyframes: BTreeSet<KeyFrameId>,
    /// In how many consecutive keyframes' candidate groups it was seen, minus one.
    pub consistency: usize,
}

/// The consistency step of `DetectLoop`: each candidate's group (the candidate and its
/// connected keyframes, `groups[i]` for `candidates[i]`) is compared with the `previous`
/// groups; sharing a keyframe with previous group `g` continues `g` with counter + 1 (each
/// previous group continued once), a group continuing none starts at 0. Candidates whose
/// continued counter reaches `threshold` are returned (once each), with the new groups.
pub fn update_consistent_groups(
    previous: &[ConsistentGroup],
    candidates: &[KeyFrameId],
    groups: &[BTreeSet<KeyFrameId>],
    threshold: usize,
) -> (Vec<ConsistentGroup>, Vec<KeyFrameId>) {
    let mut current: Vec<ConsistentGroup> = Vec::new();
    let mut enough: Vec<KeyFrameId> = Vec::new();
    let mut continued = vec![false; previous.len()];
    for (candidate, group) in candidates.iter().zip(groups) {
        let mut enough_consistent = false;
        let mut consistent_for_some = false;
        for (g, previous_group) in previous.iter().enumerate() {
            if group.is_disjoint(&previous_group.keyframes) {
                continue;
            }
            consistent_for_some = true;
            let consistency = previous_group.consistency + 1;
            if !continued[g] {
                current.push(ConsistentGroup {
                    keyframes: group.clone(),
                    consistency,
                });
                continued[g] = true;
            }
            if consistency >= threshold && !enough_consistent {
                enough.push(*candidate);
                enough_consistent = true;
            }
        }
        if !consistent_for_some {
            current.push(ConsistentGroup {
                keyframes: group.clone(),
                consistency: 0,
            });
        }
    }
    (current, enough)
}

/// ORB-SLAM2's loop detector state (`mvConsistentGroups`, `mLastLoopKFid`).
#[derive(Clone, Debug)]
pub struct LoopDetector {
    params: LoopDetectorParams,
    consistent_groups: Vec<ConsistentGroup>,
    last_loop_keyframe: KeyFrameId,
    diagnosis: LoopDiagnosis,
}

/// A candidate of `ComputeSim3` with its BoW matches and RANSAC.
struct Sim3Candidate {
    keyframe: KeyFrameId,
    bow_matches: Vec<Option<MapPointId>>,
    /// Keypoint of the current keyframe of each RANSAC match.
    ransac_keypoints: Vec<usize>,
    ransac: Option<Sim3Ransac>,
}

/// Tallies of `ComputeSim3` for the rejection reason.
#[derive(Default)]
struct VerificationTally {
    bad_candidates: usize,
    few_bow_matches: usize,
    best_bow_matches: usize,
    ransac_hypotheses: usize,
    task_attempts: usize,
    task_failures: Vec<String>,
    best_inliers: usize,
}

impl VerificationTally {
    fn reason(&self, candidates: usize) -> String {
        let mut parts = vec![format!("{candidates} consistent candidate(s)")];
        if self.bad_candidates > 0 {
            parts.push(format!("{} erased", self.bad_candidates));
        }
        if self.few_bow_matches > 0 {
            parts.push(format!(
                "{} with < {MIN_BOW_MATCHES} BoW matches",
                self.few_bow_matches
            ));
        }
        parts.push(format!("at most {} BoW matches", self.best_bow_matches));
        parts.push(format!(
            "{} RANSAC hypothesis(es), {} sim3 call(s), best {} inlier(s) (< {MIN_SIM3_INLIERS})",
            self.ransac_hypotheses, self.task_attempts, self.best_inliers
        ));
        for failure in &self.task_failures {
            parts.push(format!("sim3 failed: {failure}"));
        }
        parts.join(", ")
    }
}

/// The pinhole camera of a keyframe.
fn pinhole(keyframe: &KeyFrame) -> PinholeCamera {
    let c = &keyframe.camera;
    PinholeCamera::new(c.fx, c.fy, c.cx, c.cy)
}

/// The `sim3` task intrinsics of a keyframe.
fn intrinsics(keyframe: &KeyFrame) -> Intrinsics {
    let c = &keyframe.camera;
    Intrinsics {
        fx: c.fx,
        fy: c.fy,
        cx: c.cx,
        cy: c.cy,
    }
}

/// `Sim3Solver`'s correspondences between `current` (keyframe 1) and `candidate` (keyframe 2):
/// per BoW match whose two points are in the map and observed by their keyframes, the points
/// in camera coordinates, their projections and level σ². Returns them with the keypoint of
/// `current` each came from.
fn ransac_matches(
    map: &Map,
    current: &KeyFrame,
    candidate: &KeyFrame,
    matches12: &[Option<MapPointId>],
) -> (Vec<Sim3Match>, Vec<usize>) {
    let (camera1, camera2) = (pinhole(current), pinhole(candidate));
    let mut matches = Vec::new();
    let mut keypoints = Vec::new();
    for (i1, slot) in matches12.iter().enumerate() {
        let Some(id2) = slot else { continue };
        let Some(point1) = current.map_point(i1).and_then(|id| map.map_point(id).ok()) else {
            continue;
        };
        let Ok(point2) = map.map_point(*id2) else {
            continue;
        };
        let Some(i2) = point2.index_in(candidate.id) else {
            continue;
        };
        let level1 = usize::from(current.keypoints[i1].octave);
        let level2 = usize::from(candidate.keypoints[i2].octave);
        let (Some(sigma2_1), Some(sigma2_2)) = (
            current.pyramid.level_sigma2.get(level1),
            candidate.pyramid.level_sigma2.get(level2),
        ) else {
            continue;
        };
        let built = Sim3Match::from_points(
            current.pose().transform_point(&point1.position),
            candidate.pose().transform_point(&point2.position),
            *sigma2_1,
            *sigma2_2,
            &camera1,
            &camera2,
        );
        if let Some(m) = built {
            matches.push(m);
            keypoints.push(i1);
        }
    }
    (matches, keypoints)
}

/// The `sim3` task input of `OptimizeSim3(pKF1, pKF2, vpMatches1, S12, th2, bFixScale)`
/// with the keypoint of keyframe 1 of each correspondence.
fn sim3_input(
    map: &Map,
    current: &KeyFrame,
    candidate: &KeyFrame,
    matches12: &[Option<MapPointId>],
    s12: &Sim3,
    fix_scale: bool,
) -> (Sim3Input, Vec<usize>) {
    let mut matches = Vec::new();
    let mut keypoints = Vec::new();
    let levels = current.pyramid.levels().min(candidate.pyramid.levels());
    for (i1, slot) in matches12.iter().enumerate() {
        let Some(id2) = slot else { continue };
        let Some(point1) = current.map_point(i1).and_then(|id| map.map_point(id).ok()) else {
            continue;
        };
        let Ok(point2) = map.map_point(*id2) else {
            continue;
        };
        let Some(i2) = point2.index_in(candidate.id) else {
            continue;
        };
        let (kp1, kp2) = (&current.keypoints[i1], &candidate.keypoints[i2]);
        let (octave1, octave2) = (usize::from(kp1.octave), usize::from(kp2.octave));
        if octave1 >= levels || octave2 >= levels {
            continue;
        }
        let p1 = current.pose().transform_point(&point1.position);
        let p2 = candidate.pose().transform_point(&point2.position);
        matches.push(crate::problems::sim3::Sim3Match {
            p1: [p1.x, p1.y, p1.z],
            p2: [p2.x, p2.y, p2.z],
            x1: [f64::from(kp1.x), f64::from(kp1.y)],
            octave1,
            x2: [f64::from(kp2.x), f64::from(kp2.y)],
            octave2,
        });
        keypoints.push(i1);
    }
    let input = Sim3Input {
        k1: intrinsics(current),
        k2: intrinsics(candidate),
        s12: s12.to_storage(),
        fix_scale,
        matches,
        inv_sigma2: current.pyramid.inv_level_sigma2[..levels].to_vec(),
        th2: orb_constants::CHI2_SIM3,
        sim3_maps: Sim3Maps::default(),
    };
    (input, keypoints)
}

/// Releases the "not erase" protection of `keyframe` if it is still in the map.
fn release(map: &mut Map, keyframe: KeyFrameId) -> Result<(), MapError> {
    if map.keyframe(keyframe).is_ok() {
        map.set_erase(keyframe)?;
    }
    Ok(())
}

impl LoopDetector {
    /// A detector with no history.
    pub fn new(params: LoopDetectorParams) -> Self {
        LoopDetector {
            params,
            consistent_groups: Vec::new(),
            last_loop_keyframe: KeyFrameId(0),
            diagnosis: LoopDiagnosis::default(),
        }
    }

    /// What the last [`LoopDetector::detect`] saw (see [`LoopDiagnosis`]).
    pub fn diagnosis(&self) -> &LoopDiagnosis {
        &self.diagnosis
    }

    /// The parameters.
    pub fn params(&self) -> &LoopDetectorParams {
        &self.params
    }

    /// The covisibility groups kept from the last detection (`mvConsistentGroups`).
    pub fn consistent_groups(&self) -> &[ConsistentGroup] {
        &self.consistent_groups
    }

    /// ORB-SLAM2 `DetectLoop()` then `ComputeSim3()` for one new keyframe, already in the map
    /// and the keyframe database. Calls the `sim3` task only through `tasks`, with the call
    /// site already set by the caller. Sets and clears "not erase" on keyframes as ORB-SLAM2
    /// does (`SetNotErase` / `SetErase`); on [`LoopDetection::Found`] the current and the loop
    /// keyframe stay protected (the corrector's loop edge keeps them).
    ///
    /// A `sim3` call whose solver fails (or that cannot run with the configured solver) rejects
    /// its candidate; only a map inconsistency or an invalid task input is an error.
    pub fn detect(
        &mut self,
        map: &mut Map,
        keyframe: KeyFrameId,
        tasks: &mut TaskRunner,
    ) -> Result<LoopDetection, LoopClosingError> {
        self.diagnosis = LoopDiagnosis {
            timestamp: map.keyframe(keyframe)?.timestamp,
            consistency_required: self.params.covisibility_consistency,
            ..LoopDiagnosis::default()
        };
        map.set_not_erase(keyframe)?;
        if keyframe.0 < self.last_loop_keyframe.0 + MIN_KEYFRAMES_SINCE_LOOP {
            map.set_erase(keyframe)?;
            return Ok(LoopDetection::NoCandidates {
                reason: "fewer than 10 keyframes since the map start or the last loop",
            });
        }
        let current = map.keyframe(keyframe)?;
        let mut min_score: f64 = 1.0;
        for covisible in current.covisibles() {
            if let Ok(other) = map.keyframe(covisible) {
                min_score = min_score.min(current.bow.score(&other.bow));
            }
        }
        let search =
            map.search_loop_candidates(keyframe, min_score, self.params.revisit_after_s)?;
        self.diagnosis.min_score = Some(min_score);
        self.diagnosis.scored = search.scored;
        if let Some((best, score)) = search.best_scored {
            self.diagnosis.best_candidate = Some(best.0);
            self.diagnosis.best_candidate_timestamp = map.keyframe(best).ok().map(|k| k.timestamp);
            self.diagnosis.best_score = Some(score);
        }
        let candidates = search.candidates;
        self.diagnosis.candidates = candidates.len();
        if candidates.is_empty() {
            self.consistent_groups.clear();
            map.set_erase(keyframe)?;
            self.diagnosis.stage = if search.scored == 0 {
                LoopStage::AllConnected
            } else {
                LoopStage::Score
            };
            return Ok(LoopDetection::NoCandidates {
                reason: "no keyframe-database candidate above the covisibles' minimum score",
            });
        }
        let mut groups = Vec::with_capacity(candidates.len());
        for candidate in &candidates {
            let mut group: BTreeSet<KeyFrameId> =
                map.keyframe(*candidate)?.connected_keyframes().collect();
            group.insert(*candidate);
            groups.push(group);
        }
        let (groups, consistent) = update_consistent_groups(
            &self.consistent_groups,
            &candidates,
            &groups,
            self.params.covisibility_consistency,
        );
        self.diagnosis.consistency = groups.iter().map(|g| g.consistency).max().unwrap_or(0);
        self.diagnosis.consistent = consistent.len();
        self.consistent_groups = groups;
        if consistent.is_empty() {
            self.diagnosis.stage = LoopStage::Consistency;
            map.set_erase(keyframe)?;
            return Ok(LoopDetection::Rejected {
                candidates: candidates.len(),
                consistent: 0,
                verified_attempts: 0,
                reason: format!(
                    "{} candidate(s), none with its covisibility group continued over {} consecutive keyframes",
                    candidates.len(),
                    self.params.covisibility_consistency
                ),
            });
        }
        self.compute_sim3(map, keyframe, tasks, candidates.len(), &consistent)
    }

    /// ORB-SLAM2's `ComputeSim3()` over the consistent candidates (round-robin RANSAC).
    fn compute_sim3(
        &mut self,
        map: &mut Map,
        keyframe: KeyFrameId,
        tasks: &mut TaskRunner,
        candidate_count: usize,
        consistent: &[KeyFrameId],
    ) -> Result<LoopDetection, LoopClosingError> {
        let mut tally = VerificationTally::default();
        let mut states: Vec<Sim3Candidate> = Vec::with_capacity(consistent.len());
        for candidate in consistent {
            let mut state = Sim3Candidate {
                keyframe: *candidate,
                bow_matches: Vec::new(),
                ransac_keypoints: Vec::new(),
                ransac: None,
            };
            if map.keyframe(*candidate).is_err() {
                tally.bad_candidates += 1;
                states.push(state);
                continue;
            }
            map.set_not_erase(*candidate)?;
            let matches = search_by_bow_keyframes(map, keyframe, *candidate, LOOP_BOW_RATIO)?;
            let bow_matches = matches.iter().flatten().count();
            tally.best_bow_matches = tally.best_bow_matches.max(bow_matches);
            if bow_matches < MIN_BOW_MATCHES {
                tally.few_bow_matches += 1;
                states.push(state);
                continue;
            }
            let current = map.keyframe(keyframe)?;
            let other = map.keyframe(*candidate)?;
            let (ransac_matches, ransac_keypoints) = ransac_matches(map, current, other, &matches);
            state.ransac = Some(Sim3Ransac::new(
                &pinhole(current),
                &pinhole(other),
                &ransac_matches,
                self.params.fix_scale,
                &Sim3RansacParams::default(),
            )?);
            state.bow_matches = matches;
            state.ransac_keypoints = ransac_keypoints;
            states.push(state);
        }
        let mut rng = SeededRng::stream(self.params.seed, u64::from(keyframe.0));
        let mut active = states.iter().filter(|s| s.ransac.is_some()).count();
        let ransac_candidates = active;
        let mut found: Option<(KeyFrameId, Sim3, Vec<Option<MapPointId>>, usize)> = None;
        'rounds: while active > 0 {
            for state in states.iter_mut() {
                let Some(ransac) = state.ransac.as_mut() else {
                    continue;
                };
                let result = ransac.iterate(RANSAC_ITERATIONS_PER_ROUND, &mut rng);
                if result.no_more {
                    state.ransac = None;
                    active -= 1;
                }
                let Some(s12) = result.sim3 else { continue };
                tally.ransac_hypotheses += 1;
                let current = map.keyframe(keyframe)?;
                let mut matches = vec![None; current.len()];
                for (j, inlier) in result.inliers.iter().enumerate() {
                    if *inlier {
                        let i1 = state.ransac_keypoints[j];
                        matches[i1] = state.bow_matches[i1];
                    }
                }
                search_by_sim3(
                    map,
                    keyframe,
                    state.keyframe,
                    &mut matches,
                    &s12,
                    SIM3_SEARCH_RADIUS,
                )?;
                let other = map.keyframe(state.keyframe)?;
                let (input, keypoints) =
                    sim3_input(map, current, other, &matches, &s12, self.params.fix_scale);
                tally.task_attempts += 1;
                let (output, report) = match tasks.run::<Sim3Task>(&input, &TaskControl::default())
                {
                    Ok(solved) => solved,
                    Err(TaskCallError::Task {
                        source: source @ (TaskError::Solver(_) | TaskError::Config(_)),
                        ..
                    }) => {
                        tally.task_failures.push(source.to_string());
                        continue;
                    }
                    Err(e) => return Err(e.into()),
                };
                if matches!(
                    report.outcome,
                    TaskOutcome::SolverFailed | TaskOutcome::Aborted
                ) {
                    tally
                        .task_failures
                        .push(format!("{:?} with {:?}", report.outcome, report.method));
                    continue;
                }
                tally.best_inliers = tally.best_inliers.max(output.n_inliers);
                if output.n_inliers < MIN_SIM3_INLIERS {
                    continue;
                }
                let s12 = Sim3::from_storage(&output.s12);
                // OptimizeSim3 nulls the outlier correspondences.
                let mut inlier_matches = vec![None; matches.len()];
                for (k, i1) in keypoints.iter().enumerate() {
                    if output.inliers.get(k).copied().unwrap_or(false) {
                        inlier_matches[*i1] = matches[*i1];
                    }
                }
                found = Some((state.keyframe, s12, inlier_matches, output.n_inliers));
                break 'rounds;
            }
        }
        self.diagnosis.best_bow_matches = tally.best_bow_matches;
        self.diagnosis.ransac_hypotheses = tally.ransac_hypotheses;
        self.diagnosis.best_sim3_inliers = tally.best_inliers;
        self.diagnosis.stage = if ransac_candidates == 0 {
            LoopStage::BowMatches
        } else if tally.ransac_hypotheses == 0 {
            LoopStage::Sim3Ransac
        } else {
            LoopStage::Sim3Inliers
        };
        let Some((loop_keyframe, s12, mut current_matches, inliers)) = found else {
            for candidate in consistent {
                release(map, *candidate)?;
            }
            map.set_erase(keyframe)?;
            return Ok(LoopDetection::Rejected {
                candidates: candidate_count,
                consistent: consistent.len(),
                verified_attempts: tally.task_attempts,
                reason: tally.reason(consistent.len()),
            });
        };
        let loop_kf = map.keyframe(loop_keyframe)?;
        let s_mw = Sim3::from_se3(loop_kf.pose(), 1.0);
        let s_cw = s12 * s_mw;
        let mut neighbourhood: Vec<KeyFrameId> = loop_kf.covisibles().collect();
        neighbourhood.push(loop_keyframe);
        let mut seen: BTreeSet<MapPointId> = BTreeSet::new();
        let mut loop_map_points = Vec::new();
        for id in neighbourhood {
            let Ok(kf) = map.keyframe(id) else { continue };
            for point in kf.map_point_matches().iter().flatten() {
                if !map.is_point_bad(*point) && seen.insert(*point) {
                    loop_map_points.push(*point);
                }
            }
        }
        search_by_projection_sim3(
            map,
            keyframe,
            &s_cw,
            &loop_map_points,
            &mut current_matches,
            LOOP_PROJECTION_RADIUS,
        )?;
        let matched_points = current_matches.iter().flatten().count();
        self.diagnosis.verified_candidate = Some(loop_keyframe.0);
        self.diagnosis.projection_matches = matched_points;
        self.diagnosis.stage = if matched_points >= MIN_PROJECTION_MATCHES {
            LoopStage::Accepted
        } else {
            LoopStage::ProjectionMatches
        };
        if matched_points >= MIN_PROJECTION_MATCHES {
            let loop_keyframe = match self.params.loop_keyframe {
                LoopKeyframeChoice::Verified => loop_keyframe,
                LoopKeyframeChoice::Nearest => {
                    let chosen =
                        self.nearest_loop_keyframe(map, keyframe, &s_cw, &current_matches)?;
                    let chosen = chosen.unwrap_or(loop_keyframe);
                    map.set_not_erase(chosen)?;
                    chosen
                }
            };
            for candidate in consistent {
                if *candidate != loop_keyframe {
                    release(map, *candidate)?;
                }
            }
            Ok(LoopDetection::Found {
                candidates: candidate_count,
                consistent: consistent.len(),
                loop_match: LoopMatch {
                    current: keyframe,
                    loop_keyframe,
                    s_cw,
                    current_matches,
                    loop_map_points,
                    inliers,
                    matched_points,
                },
            })
        } else {
            for candidate in consistent {
                release(map, *candidate)?;
            }
            map.set_erase(keyframe)?;
            Ok(LoopDetection::Rejected {
                candidates: candidate_count,
                consistent: consistent.len(),
                verified_attempts: tally.task_attempts,
                reason: format!(
                    "keyframe {} verified with {inliers} sim3 inliers but only {matched_points} \
                     matches after the search by projection (< {MIN_PROJECTION_MATCHES})",
                    loop_keyframe.0
                ),
            })
        }
    }

    /// [`LoopKeyframeChoice::Nearest`]: among the keyframes that could have been loop
    /// candidates of `keyframe` and observe at least [`NEAREST_MIN_SHARED_POINTS`] of its
    /// matched loop points, the one whose camera centre is nearest the corrected centre of
    /// `s_cw` (ties: more shared points, then the lower id). `None` when there is none.
    fn nearest_loop_keyframe(
        &self,
        map: &Map,
        keyframe: KeyFrameId,
        s_cw: &Sim3,
        current_matches: &[Option<MapPointId>],
    ) -> Result<Option<KeyFrameId>, LoopClosingError> {
        let excluded = map.loop_candidate_exclusions(keyframe, self.params.revisit_after_s)?;
        let mut shared: BTreeMap<KeyFrameId, usize> = BTreeMap::new();
        for point in current_matches.iter().flatten() {
            let Ok(map_point) = map.map_point(*point) else {
                continue;
            };
            for observer in map_point.observations().keys() {
                if !excluded.contains(observer) {
                    *shared.entry(*observer).or_insert(0) += 1;
                }
            }
        }
        let centre = s_cw.inverse().translation();
        let mut best: Option<(f64, usize, KeyFrameId)> = None;
        for (observer, count) in shared {
            if count < NEAREST_MIN_SHARED_POINTS {
                continue;
            }
            let Ok(other) = map.keyframe(observer) else {
                continue;
            };
            let distance = (other.pose().inverse_translation() - centre).norm();
            let better = best.is_none_or(|(d, c, _)| distance < d || (distance == d && count > c));
            if better {
                best = Some((distance, count, observer));
            }
        }
        Ok(best.map(|(_, _, observer)| observer))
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

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::geometry::SO3;
    use crate::problems::task::{TaskConfigs, TaskKind, TaskSolverConfig};
    use crate::slam::loop_search::test_scene::{add_view, pose_at_yaw, wall};
    use crate::solver::{Method, Schedule};

    fn group(ids: &[u32]) -> BTreeSet<KeyFrameId> {
        ids.iter().map(|i| KeyFrameId(*i)).collect()
    }

    #[test]
    fn a_candidate_needs_its_group_continued_over_consecutive_keyframes() {
        // The same place seen again and again: counters 0, 1, 2, then 3 = the threshold.
        let mut previous = Vec::new();
        let candidate = [KeyFrameId(5)];
        let mut accepted_at = None;
        for (step, ids) in [[4u32, 5, 6], [5, 6, 7], [6, 7, 8], [7, 8, 9]]
            .iter()
            .enumerate()
        {
            let (groups, enough) =
                update_consistent_groups(&previous, &candidate, &[group(ids)], 3);
            assert_eq!(groups.len(), 1);
            assert_eq!(groups[0].consistency, step);
            if !enough.is_empty() {
                assert_eq!(enough, candidate.to_vec());
                accepted_at.get_or_insert(step);
            }
            previous = groups;
        }
        assert_eq!(accepted_at, Some(3));
        // A group sharing nothing with the previous ones starts again at 0.
        let (groups, enough) =
            update_consistent_groups(&previous, &[KeyFrameId(30)], &[group(&[29, 30])], 3);
        assert_eq!(groups[0].consistency, 0);
        assert!(enough.is_empty());
        // Each previous group is continued once; a candidate continuing two groups takes the
        // first's counter for the new group and is accepted once.
        let previous = vec![
            ConsistentGroup {
                keyframes: group(&[1, 2]),
                consistency: 2,
            },
            ConsistentGroup {
                keyframes: group(&[3]),
                consistency: 4,
            },
        ];
        let (groups, enough) = update_consistent_groups(
            &previous,
            &[KeyFrameId(2), KeyFrameId(3)],
            &[group(&[2, 3]), group(&[3])],
            3,
        );
        assert_eq!(enough, vec![KeyFrameId(2), KeyFrameId(3)]);
        let counters: Vec<usize> = groups.iter().map(|g| g.consistency).collect();
        assert_eq!(counters, vec![3, 5]);
    }

    /// What happened over a sequence of keyframes.
    struct Run {
        map: Map,
        tasks: TaskRunner,
        /// Per keyframe processed: the detection.
        detections: Vec<(KeyFrameId, LoopDetection)>,
        /// True `T_cw` per keyframe.
        truth: Vec<crate::geometry::SE3>,
    }

    /// Keyframes every 10° of yaw from 0° to `first_lap_end`°, then (when `revisit`) eight
    /// more from 365° with fresh map points in a map drifted by `drift`, each processed by
    /// the detector right after it is added; stops at the first loop found.
    fn run(first_lap_end: u32, revisit: bool, drift: &Sim3, params: LoopDetectorParams) -> Run {
        run_with(
            first_lap_end,
            revisit,
            drift,
            params,
            TaskConfigs::default(),
        )
    }

    fn run_with(
        first_lap_end: u32,
        revisit: bool,
        drift: &Sim3,
        params: LoopDetectorParams,
        configs: TaskConfigs,
    ) -> Run {
        let scene = wall(1080, 11);
        let mut map = Map::new();
        let mut tasks = TaskRunner::new(configs, false);
        let mut detector = LoopDetector::new(params);
        let mut rng = SeededRng::new(12);
        let mut first = vec![None; scene.points.len()];
        let mut second = vec![None; scene.points.len()];
        let mut yaws: Vec<(f64, bool)> = (0..=first_lap_end / 10)
            .map(|k| (f64::from(k * 10), false))
            .collect();
        if revisit {
            yaws.extend((0..8).map(|k| (365.0 + 10.0 * f64::from(k), true)));
        }
        let mut detections = Vec::new();
        let mut truth = Vec::new();
        for (yaw, second_lap) in yaws {
            let pose = pose_at_yaw(yaw);
            let (map_drift, copies) = if second_lap {
                (*drift, &mut second)
            } else {
                (Sim3::identity(), &mut first)
            };
            let kf = add_view(&mut map, &scene, &pose, &map_drift, copies, 0.5, &mut rng);
            truth.push(pose);
            let detection = detector.detect(&mut map, kf, &mut tasks).expect("no error");
            let found = matches!(detection, LoopDetection::Found { .. });
            detections.push((kf, detection));
            if found {
                break;
            }
        }
        Run {
            map,
            tasks,
            detections,
            truth,
        }
    }

    fn scale_drift() -> Sim3 {
        Sim3::new(
            SO3::exp(&Vector3::new(0.02, 0.08, -0.01)),
            Vector3::new(0.25, 0.05, -0.15),
            0.85,
        )
    }

    fn rigid_drift() -> Sim3 {
        let d = scale_drift();
        Sim3::new(d.rotation(), d.translation(), 1.0)
    }

    fn params(fix_scale: bool) -> LoopDetectorParams {
        LoopDetectorParams {
            fix_scale,
            seed: 7,
            covisibility_consistency: COVISIBILITY_CONSISTENCY,
            revisit_after_s: None,
            loop_keyframe: LoopKeyframeChoice::Verified,
        }
    }

    /// The found loop, checked against the truth: the corrected pose is the true pose of the
    /// current keyframe in the first lap's frame, times the drift's scale.
    fn assert_true_loop(run: &Run, drift: &Sim3) -> LoopMatch {
        let Some((kf, LoopDetection::Found { loop_match, .. })) = run.detections.last() else {
            panic!("no loop found: {:?}", run.detections.last());
        };
        assert_eq!(loop_match.current, *kf);
        let truth = &run.truth[kf.0 as usize];
        let expected = Sim3::new(
            truth.rotation(),
            truth.translation() * drift.scale(),
            drift.scale(),
        );
        let s = &loop_match.s_cw;
        let rotation_error = (s.rotation().inverse() * expected.rotation()).log().norm();
        assert!(rotation_error < 2e-3, "rotation error {rotation_error} rad");
        assert!(
            (s.scale() - expected.scale()).abs() < 0.015,
            "scale {} vs {}",
            s.scale(),
            expected.scale()
        );
        let centre = |x: &Sim3| x.to_se3().inverse().translation();
        let centre_error = (centre(s) - centre(&expected)).norm();
        eprintln!(
            "loop {:?} -> {:?}: rotation error {rotation_error:.2e} rad, scale {:.4} (true {:.4}), \
             centre error {centre_error:.4} m, {} sim3 inliers, {} matched points",
            loop_match.current,
            loop_match.loop_keyframe,
            s.scale(),
            expected.scale(),
            loop_match.inliers,
            loop_match.matched_points
        );
        assert!(centre_error < 0.02, "camera centre error {centre_error} m");
        // The loop keyframe is a first-lap keyframe near the same yaw.
        let loop_yaw = 10.0 * f64::from(loop_match.loop_keyframe.0);
        let current_yaw = 365.0 + 10.0 * f64::from(kf.0 - 36) - 360.0;
        assert!(
            (loop_yaw - current_yaw).abs() <= 35.0,
            "loop keyframe at {loop_yaw}° for a keyframe at {current_yaw}°"
        );
        assert!(loop_match.inliers >= MIN_SIM3_INLIERS);
        assert!(loop_match.matched_points >= MIN_PROJECTION_MATCHES);
        assert_eq!(
            loop_match.matched_points,
            loop_match.current_matches.iter().flatten().count()
        );
        // Matches pair a second-lap keypoint with the first-lap point of the same world point.
        let current = run.map.keyframe(*kf).expect("current");
        for (i, m) in loop_match.current_matches.iter().enumerate() {
            if let Some(point) = m {
                let p = run.map.map_point(*point).expect("loop point");
                let (other, index) = p.observations().iter().next().expect("observed");
                assert!(
                    other.0 < 36,
                    "loop point seen by second-lap keyframe {other:?}"
                );
                let other = run.map.keyframe(*other).expect("kf");
                assert_eq!(other.descriptors[*index], current.descriptors[i]);
            }
        }
        assert!(run.map.keyframe(*kf).expect("kf").is_not_erase());
        assert!(run
            .map
            .keyframe(loop_match.loop_keyframe)
            .expect("kf")
            .is_not_erase());
        loop_match.clone()
    }

    #[test]
    fn the_nearest_choice_closes_with_the_first_lap_keyframe_nearest_the_current_one() {
        let drift = rigid_drift();
        let verified = run(350, true, &drift, params(true));
        let verified = assert_true_loop(&verified, &drift);
        let nearest_params = LoopDetectorParams {
            loop_keyframe: LoopKeyframeChoice::Nearest,
            ..params(true)
        };
        let run = run(350, true, &drift, nearest_params.clone());
        let nearest = assert_true_loop(&run, &drift);
        // The same verification, the same corrected pose; only the loop keyframe can differ.
        assert_eq!(nearest.current, verified.current);
        assert_eq!(nearest.s_cw, verified.s_cw);
        let current_yaw = 365.0 + 10.0 * f64::from(nearest.current.0 - 36) - 360.0;
        let yaw_gap = |kf: KeyFrameId| (10.0 * f64::from(kf.0) - current_yaw).abs();
        eprintln!(
            "verified {:?} ({}° away), nearest {:?} ({}° away)",
            verified.loop_keyframe,
            yaw_gap(verified.loop_keyframe),
            nearest.loop_keyframe,
            yaw_gap(nearest.loop_keyframe)
        );
        // Keyframes are 10° apart: the nearest is at most 5° from the current one.
        assert!(yaw_gap(nearest.loop_keyframe) <= 5.0 + 1e-9);
        assert!(yaw_gap(nearest.loop_keyframe) <= yaw_gap(verified.loop_keyframe));
        // Placed elsewhere on the first lap, the current keyframe closes with the keyframe
        // nearest that place among those seeing at least 20 of its matched points.
        let detector = LoopDetector::new(nearest_params);
        for target_yaw in [20.0, 30.0, 60.0] {
            let s_cw = Sim3::from_se3(&pose_at_yaw(target_yaw), 1.0);
            let chosen = detector
                .nearest_loop_keyframe(&run.map, nearest.current, &s_cw, &nearest.current_matches)
                .expect("map consistent")
                .expect("a keyframe shares the matched points");
            let mut shared: BTreeMap<KeyFrameId, usize> = BTreeMap::new();
            for point in nearest.current_matches.iter().flatten() {
                for observer in run
                    .map
                    .map_point(*point)
                    .expect("point")
                    .observations()
                    .keys()
                {
                    *shared.entry(*observer).or_insert(0) += 1;
                }
            }
            let expected = shared
                .iter()
                .filter(|(kf, count)| kf.0 < 36 && **count >= NEAREST_MIN_SHARED_POINTS)
                .map(|(kf, _)| *kf)
                .min_by(|a, b| {
                    let gap = |kf: &KeyFrameId| (10.0 * f64::from(kf.0) - target_yaw).abs();
                    gap(a).total_cmp(&gap(b))
                })
                .expect("sharers");
            assert_eq!(chosen, expected, "placed at {target_yaw}°");
        }
    }

    #[test]
    fn the_revisit_is_found_with_the_true_similarity_monocular() {
        let drift = scale_drift();
        let run = run(350, true, &drift, params(false));
        let found = assert_true_loop(&run, &drift);
        // Four consecutive second-lap keyframes with consistent candidates, the first of
        // which has no covisible keyframe yet.
        assert_eq!(found.current, KeyFrameId(40));
        for (kf, detection) in &run.detections[36..] {
            eprintln!("{kf:?}: {detection:?}");
        }
        assert!(matches!(
            run.detections[36].1,
            LoopDetection::NoCandidates { .. }
        ));
        for (kf, detection) in &run.detections[37..40] {
            assert!(
                matches!(
                    detection,
                    LoopDetection::Rejected { candidates, consistent: 0, verified_attempts: 0, .. }
                        if *candidates > 0
                ),
                "{kf:?}: {detection:?}"
            );
        }
        let calls = run.tasks.calls();
        assert!(calls.iter().all(|c| c.report.task == TaskKind::Sim3));
        assert!(!calls.is_empty());
        // Nothing in the first lap: no revisit there.
        for (kf, detection) in &run.detections[..36] {
            assert!(
                !matches!(detection, LoopDetection::Found { .. }),
                "{kf:?}: {detection:?}"
            );
        }
    }

    #[test]
    fn the_revisit_is_found_with_scale_fixed_for_rgbd_and_stereo() {
        let drift = rigid_drift();
        let run = run(350, true, &drift, params(true));
        let found = assert_true_loop(&run, &drift);
        assert_eq!(found.s_cw.scale(), 1.0);
    }

    #[test]
    fn detection_is_deterministic() {
        let drift = scale_drift();
        let a = run(350, true, &drift, params(false));
        let b = run(350, true, &drift, params(false));
        assert_eq!(a.detections, b.detections);
    }

    #[test]
    fn no_loop_without_a_revisit() {
        let run = run(280, false, &Sim3::identity(), params(false));
        assert_eq!(run.detections.len(), 29);
        for (kf, detection) in &run.detections[10..] {
            eprintln!("{kf:?}: {detection:?}");
        }
        for (kf, detection) in &run.detections {
            assert!(
                !matches!(detection, LoopDetection::Found { .. }),
                "{kf:?}: {detection:?}"
            );
        }
        // The first ten keyframes are never checked.
        for (_, detection) in &run.detections[..10] {
            assert!(matches!(
                detection,
                LoopDetection::NoCandidates { reason } if reason.contains("10 keyframes")
            ));
        }
        assert!(run.tasks.calls().is_empty());
    }

    #[test]
    fn sim3_runs_with_its_configured_method_and_a_failing_solver_rejects() {
        let drift = rigid_drift();
        let mut configs = TaskConfigs::default();
        *configs.get_mut(TaskKind::Sim3) =
            TaskSolverConfig::with_method(Method::Dogleg, Schedule::G2o);
        let run = run_with(350, true, &drift, params(true), configs);
        assert_true_loop(&run, &drift);
        assert!(run
            .tasks
            .calls()
            .iter()
            .all(|c| c.report.method == Method::Dogleg));
        // Gauss-Newton cannot solve the fixed-scale problem (singular normal matrix): every
        // candidate is rejected, nothing is an error.
        let mut configs = TaskConfigs::default();
        *configs.get_mut(TaskKind::Sim3) =
            TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
        let run = run_with(350, true, &drift, params(true), configs);
        assert!(!run.tasks.calls().is_empty());
        let rejected: Vec<&LoopDetection> = run
            .detections
            .iter()
            .map(|(_, d)| d)
            .filter(|d| matches!(d, LoopDetection::Rejected { verified_attempts, .. } if *verified_attempts > 0))
            .collect();
        assert!(!rejected.is_empty());
        for (kf, detection) in &run.detections {
            assert!(
                !matches!(detection, LoopDetection::Found { .. }),
                "{kf:?}: {detection:?}"
            );
        }
        let LoopDetection::Rejected { reason, .. } = rejected[0] else {
            unreachable!("filtered above");
        };
        assert!(reason.contains("sim3 failed"), "{reason}");
    }
}
