//! ORB-SLAM2's loop closer on top of the detector of [`crate::slam::loop_detection`]: for every
//! keyframe local mapping has processed, [`LoopCloser::process_keyframe`] runs the detection
//! (`DetectLoop` + `ComputeSim3`, the `sim3` task) and, for a verified loop, the correction
//! (`CorrectLoop`), then the loop global BA (`RunGlobalBundleAdjustment`).
//!
//! The correction, step by step as ORB-SLAM2's `CorrectLoop`:
//! 1. refresh the current keyframe's connections; the current keyframe and its covisibles are
//!    the corrected neighbourhood. Each gets `S_iw^corr = S_ic·S_cw^loop` (`CorrectedSim3`; the
//!    old poses as Sim(3) with s = 1 are `NonCorrectedSim3`);
//! 2. every map point seen by the neighbourhood is moved with the first neighbourhood keyframe
//!    (in id order) that sees it: `X' = (S_iw^corr)⁻¹·S_iw·X`; the keyframes take the rigid
//!    pose `[R | t/s]` and their connections are refreshed;
//! 3. loop fusion: the loop-side points matched to the current keyframe's keypoints replace the
//!    current keyframe's points (or are added to it); `SearchAndFuse` projects the loop
//!    neighbourhood's points into every corrected keyframe with its corrected Sim(3)
//!    ([`fuse_with_similarity`], ORB-SLAM2's `Fuse(KF, Scw, points, 4)`) and replaces the
//!    keyframe's duplicates by the loop points;
//! 4. the new links (`LoopConnections`: connections after the fusion that the keyframe did not
//!    have before and that are not inside the neighbourhood);
//! 5. the essential graph ([`essential_graph_input`]: loop connections with weight ≥ 100 or the
//!    (current, loop) pair, measured from the corrected poses; spanning tree, earlier loop edges
//!    and covisibility ≥ 100, measured from the non-corrected poses; the loop keyframe fixed),
//!    solved by the `essential_graph` task through the [`TaskRunner`]. When
//!    [`LoopClosingParams::rotation_graph`] is set the `rotation_graph` task runs first on the
//!    same graph and, when it completes, its rotations (camera centres kept) are the essential
//!    graph's initial guess ([`essential_graph_guess_from_rotations`]); the map points are
//!    re-anchored from the poses *before* that guess (the poses they are consistent with), so
//!    the rotation graph only changes where the essential graph starts. A call that fails
//!    (Gauss-Newton on an RGB-D graph, singular in every scale direction: orbslam2-problems.md
//!    §3.5) is logged, reported in the [`LoopEvent`], and the map keeps the poses it had
//!    before the call;
//! 6. the loop edge between the current and the loop keyframe;
//! 7. the global BA (`global_ba` task, 10 iterations, no kernel) over a copy of the map
//!    ([`GlobalBaJob`]). Its result is applied as `RunGlobalBundleAdjustment` does
//!    ([`apply_global_ba`]): optimised keyframes take their new pose, keyframes created
//!    meanwhile follow their spanning-tree parent with their relative pose, optimised points
//!    take their new position and the others move with their reference keyframe. In the
//!    deterministic mode the job runs right away; the concurrent system runs it on its own
//!    thread outside the map lock and aborts it when a new loop is closed.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::dataset::Sensor;
use crate::features::hamming_distance;
use crate::features::matcher::TH_LOW;
use crate::geometry::{Sim3, SE3};
use crate::problems::ba_types::{GlobalBaInput, GlobalBaOutput};
use crate::problems::global_ba::GlobalBaTask;
use crate::problems::pose_graph_tasks::{
    essential_graph_guess_from_rotations, reanchor_point, EssentialGraphInput,
    EssentialGraphOutput, EssentialGraphTask, GraphEdge, GraphEdgeKind, RotationGraphTask,
};
use crate::problems::sim3::Sim3Maps;
use crate::problems::task::{TaskControl, TaskKind, TaskOutcome, TaskReport};
use crate::slam::keyframe::KeyFrameId;
use crate::slam::loop_detection::{
    LoopClosingError, LoopDetection, LoopDetectionOptions, LoopDetector, LoopDetectorParams,
    LoopDiagnosis, LoopMatch,
};
use crate::slam::map::{Map, MapError};
use crate::slam::map_ba::BaMapping;
use crate::slam::map_point::MapPointId;
use crate::slam::optimizer::{TaskCallError, TaskRunner};

/// Covisibility weight of the essential graph's edges (ORB-SLAM2's `minFeat`).
pub const ESSENTIAL_GRAPH_MIN_WEIGHT: usize = 100;
/// Search radius factor of `SearchAndFuse` (ORB-SLAM2's `Fuse(..., 4, ...)`).
pub const LOOP_FUSE_RADIUS: f64 = 4.0;
/// Iterations of the global BA after a loop (ORB-SLAM2's `GlobalBundleAdjustemnt(map, 10)`).
pub const LOOP_GLOBAL_BA_ITERATIONS: usize = 10;

/// Parameters of loop closing.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopClosingParams {
    /// Run loop closing at all (off: every keyframe gets a `no-candidates` event).
    pub enabled: bool,
    /// Keep scales at 1 (RGB-D and stereo: `sensor != Monocular`).
    pub fix_scale: bool,
    /// Seed of the detector's Sim3 RANSACs.
    pub seed: u64,
    /// Iterations of the loop global BA (10).
    pub global_ba_iterations: usize,
    /// Run the `rotation_graph` task as the essential graph's initialiser.
    pub rotation_graph: bool,
    /// Consistency threshold and revisit gap of the detector (ORB-SLAM2's by default).
    pub detection: LoopDetectionOptions,
    /// Sim(3) maps of the essential graph input. Default [`Sim3Maps::Exact`]: g2o's bundled
    /// maps carry a small-angle bug that stalls monocular graphs (see
    /// [`crate::problems::pose_graph_tasks`]); choose [`Sim3Maps::G2o`] for bit-level
    /// faithfulness to ORB-SLAM2.
    pub sim3_maps: Sim3Maps,
}

impl LoopClosingParams {
    /// Loop closing on for `sensor` (scale fixed unless monocular), seed `seed`, ORB-SLAM2's
    /// 10 global BA iterations, no rotation graph, exact Sim(3) maps.
    pub fn for_sensor(sensor: Sensor, seed: u64) -> Self {
        LoopClosingParams {
            enabled: true,
            fix_scale: sensor != Sensor::Monocular,
            seed,
            global_ba_iterations: LOOP_GLOBAL_BA_ITERATIONS,
            rotation_graph: false,
            detection: LoopDetectionOptions::default(),
            sim3_maps: Sim3Maps::Exact,
        }
    }
}

/// What loop closing concluded for one keyframe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoopOutcome {
    /// Nothing to check (too early, no candidate, loop closing off...).
    NoCandidates,
    /// Candidates were found but none was consistent or verified.
    Rejected,
    /// A loop was verified and corrected.
    Closed,
}

/// What loop closing did for one keyframe; becomes `ProgressEvent::Loop` and part of
/// `RunOutputs::loops`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoopEvent {
    /// The keyframe processed (id).
    pub keyframe: u32,
    /// Frame index during which it was processed.
    pub frame_index: usize,
    /// Candidates the keyframe database returned.
    pub candidates: usize,
    /// Candidates consistent over enough consecutive keyframes.
    pub consistent: usize,
    /// Candidates that reached the `sim3` task.
    pub verified_attempts: usize,
    /// The conclusion.
    pub outcome: LoopOutcome,
    /// What the loop detector saw for this keyframe (best candidate, scores, consistency,
    /// the stage that rejected it); absent when the detector did not run (loop closing off,
    /// keyframe erased).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnosis: Option<Box<LoopDiagnosis>>,
    /// Why nothing was closed (for `no-candidates` and `rejected`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The loop keyframe (id) of a closed loop.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loop_keyframe: Option<u32>,
    /// Inliers of the accepted `sim3` call.
    pub inliers: usize,
    /// Matched points after the search by projection.
    pub matched_points: usize,
    /// How far the loop moved the current keyframe's camera centre (map units).
    pub correction_translation: f64,
    /// How much the loop rotated the current keyframe, degrees.
    pub correction_rotation_deg: f64,
    /// Scale of the loop Sim(3) (1 for RGB-D / stereo).
    pub correction_scale: f64,
    /// Duplicates fused by the loop fusion and `SearchAndFuse`.
    pub fused_points: usize,
    /// Edges of the essential graph.
    pub essential_graph_edges: usize,
    /// Wall time per loop task (`sim3`, `rotation_graph`, `essential_graph`, `global_ba`), ms.
    pub task_ms: BTreeMap<String, f64>,
    /// Outcome per loop task called.
    pub task_outcomes: BTreeMap<String, TaskOutcome>,
    /// Task calls that failed or whose result was not applied, with the reason.
    pub failures: Vec<String>,
    /// Wall time of the whole loop-closing step for this keyframe (the global BA included when
    /// it ran synchronously), ms.
    pub total_ms: f64,
}

impl LoopEvent {
    /// The event of `keyframe` processed during frame `frame_index` before anything was found
    /// (`no-candidates`, no correction, no task).
    pub fn new(keyframe: KeyFrameId, frame_index: usize) -> Self {
        LoopEvent {
            keyframe: keyframe.0,
            frame_index,
            candidates: 0,
            consistent: 0,
            verified_attempts: 0,
            outcome: LoopOutcome::NoCandidates,
            diagnosis: None,
            reason: None,
            loop_keyframe: None,
            inliers: 0,
            matched_points: 0,
            correction_translation: 0.0,
            correction_rotation_deg: 0.0,
            correction_scale: 1.0,
            fused_points: 0,
            essential_graph_edges: 0,
            task_ms: BTreeMap::new(),
            task_outcomes: BTreeMap::new(),
            failures: Vec::new(),
            total_ms: 0.0,
        }
    }

    fn record(&mut self, report: &TaskReport) {
        let key = report.task.key().to_string();
        *self.task_ms.entry(key.clone()).or_insert(0.0) += report.wall_time_s * 1e3;
        self.task_outcomes.insert(key, report.outcome);
    }
}

/// A global BA over a copy of the map, started after a loop (ORB-SLAM2's
/// `RunGlobalBundleAdjustment(nLoopKF)`).
#[derive(Clone, Debug)]
pub struct GlobalBaJob {
    /// The keyframe whose loop started it (`nLoopKF`).
    pub loop_keyframe: KeyFrameId,
    /// The task input (all keyframes and points of the map when the job was made).
    pub input: GlobalBaInput,
    /// Which map objects the input indices stand for.
    pub mapping: BaMapping,
}

impl GlobalBaJob {
    /// The job over the whole map now: no kernel, `iterations` iterations.
    pub fn from_map(
        map: &Map,
        loop_keyframe: KeyFrameId,
        iterations: usize,
    ) -> Result<Self, MapError> {
        let (input, mapping) = map.global_ba_input(false, iterations)?;
        Ok(GlobalBaJob {
            loop_keyframe,
            input,
            mapping,
        })
    }

    /// Runs the `global_ba` task on the job through `tasks` (cancellation through `control`).
    pub fn run(
        &self,
        tasks: &mut TaskRunner,
        control: &TaskControl,
    ) -> Result<(GlobalBaOutput, TaskReport), TaskCallError> {
        tasks.run::<GlobalBaTask>(&self.input, control)
    }
}

/// What [`LoopCloser::detect_and_correct`] did: the event and, for a closed loop, the global
/// BA still to run.
#[derive(Debug)]
pub struct LoopStep {
    /// The event (without the global BA).
    pub event: LoopEvent,
    /// The global BA to run after a closed loop.
    pub global_ba: Option<GlobalBaJob>,
}

/// ORB-SLAM2's loop closer: the detector's state plus the correction.
#[derive(Clone, Debug)]
pub struct LoopCloser {
    params: LoopClosingParams,
    detector: LoopDetector,
    loops_closed: usize,
}

impl LoopCloser {
    /// A loop closer with no history.
    pub fn new(params: LoopClosingParams) -> Self {
        let detector = LoopDetector::new(LoopDetectorParams {
            fix_scale: params.fix_scale,
            seed: params.seed,
            covisibility_consistency: params.detection.consistency,
            revisit_after_s: params.detection.revisit_after_s,
            loop_keyframe: params.detection.loop_keyframe,
        });
        LoopCloser {
            params,
            detector,
            loops_closed: 0,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &LoopClosingParams {
        &self.params
    }

    /// Loops closed so far.
    pub fn loops_closed(&self) -> usize {
        self.loops_closed
    }

    /// Forgets the detector's history (map reset).
    pub fn reset(&mut self) {
        self.detector.reset();
    }

    /// Runs after local mapping processed `keyframe`: detection, correction of a verified loop
    /// and the global BA, all synchronously (deterministic mode). `control` is the global BA's
    /// abort flag. Task calls are logged at the runner's current site.
    pub fn process_keyframe(
        &mut self,
        map: &mut Map,
        keyframe: KeyFrameId,
        tasks: &mut TaskRunner,
        control: &TaskControl,
    ) -> Result<LoopEvent, LoopClosingError> {
        let started = Instant::now();
        let LoopStep {
            mut event,
            global_ba,
        } = self.detect_and_correct(map, keyframe, tasks)?;
        if let Some(job) = global_ba {
            match job.run(tasks, control) {
                Ok((output, report)) => {
                    event.record(&report);
                    if report.outcome == TaskOutcome::Completed {
                        apply_global_ba(map, &job, &output)?;
                    } else {
                        event.failures.push(format!(
                            "global_ba: outcome {:?}, result not applied",
                            report.outcome
                        ));
                    }
                }
                Err(error) => event.failures.push(error.to_string()),
            }
        }
        event.total_ms = started.elapsed().as_secs_f64() * 1e3;
        Ok(event)
    }

    /// Detection and, for a verified loop, the correction up to the loop edge; the global BA
    /// is returned as a job for the caller to run (concurrent mode: on its own thread).
    pub fn detect_and_correct(
        &mut self,
        map: &mut Map,
        keyframe: KeyFrameId,
        tasks: &mut TaskRunner,
    ) -> Result<LoopStep, LoopClosingError> {
        let started = Instant::now();
        let mut event = LoopEvent::new(keyframe, tasks.site().frame_index);
        let step = |event: LoopEvent| LoopStep {
            event,
            global_ba: None,
        };
        if !self.params.enabled {
            event.reason = Some("loop closing disabled".into());
            return Ok(step(event));
        }
        if map.keyframe(keyframe).is_err() {
            event.reason = Some("keyframe erased by local mapping".into());
            return Ok(step(event));
        }
        let calls_before = tasks.calls().len();
        let detection = self.detector.detect(map, keyframe, tasks)?;
        event.diagnosis = Some(Box::new(self.detector.diagnosis().clone()));
        let mut sim3_calls = 0;
        for call in &tasks.calls()[calls_before..] {
            if call.report.task == TaskKind::Sim3 {
                event.record(&call.report);
                sim3_calls += 1;
            }
        }
        let (candidates, consistent, loop_match) = match detection {
            LoopDetection::NoCandidates { reason } => {
                event.reason = Some(reason.to_string());
                event.total_ms = started.elapsed().as_secs_f64() * 1e3;
                return Ok(step(event));
            }
            LoopDetection::Rejected {
                candidates,
                consistent,
                verified_attempts,
                reason,
            } => {
                event.outcome = LoopOutcome::Rejected;
                event.candidates = candidates;
                event.consistent = consistent;
                event.verified_attempts = verified_attempts;
                event.reason = Some(reason);
                event.total_ms = started.elapsed().as_secs_f64() * 1e3;
                return Ok(step(event));
            }
            LoopDetection::Found {
                candidates,
                consistent,
                loop_match,
            } => (candidates, consistent, loop_match),
        };
        event.outcome = LoopOutcome::Closed;
        event.candidates = candidates;
        event.consistent = consistent;
        event.verified_attempts = sim3_calls;
        event.loop_keyframe = Some(loop_match.loop_keyframe.0);
        event.inliers = loop_match.inliers;
        event.matched_points = loop_match.matched_points;
        self.correct_loop(map, &loop_match, tasks, &mut event)?;
        self.detector.loop_closed_at(loop_match.current);
        self.loops_closed += 1;
        let job = GlobalBaJob::from_map(map, loop_match.current, self.params.global_ba_iterations)?;
        event.total_ms = started.elapsed().as_secs_f64() * 1e3;
        Ok(LoopStep {
            event,
            global_ba: Some(job),
        })
    }

    /// ORB-SLAM2's `CorrectLoop` up to the loop edge (see the module documentation); fills
    /// the correction size, fusion count, graph size, task times and failures of `event`.
    pub fn correct_loop(
        &mut self,
        map: &mut Map,
        loop_match: &LoopMatch,
        tasks: &mut TaskRunner,
        event: &mut LoopEvent,
    ) -> Result<(), LoopClosingError> {
        let current = loop_match.current;
        map.update_connections(current)?;
        let mut neighbourhood: Vec<KeyFrameId> = map
            .keyframe(current)?
            .covisibles()
            .filter(|k| map.keyframe(*k).is_ok())
            .collect();
        neighbourhood.push(current);

        // CorrectedSim3 / NonCorrectedSim3.
        let pose_cw = *map.keyframe(current)?.pose();
        let pose_wc = pose_cw.inverse();
        let mut corrected: BTreeMap<KeyFrameId, Sim3> = BTreeMap::new();
        let mut non_corrected: BTreeMap<KeyFrameId, Sim3> = BTreeMap::new();
        corrected.insert(current, loop_match.s_cw);
        for keyframe in &neighbourhood {
            let pose_iw = *map.keyframe(*keyframe)?.pose();
            if *keyframe != current {
                let pose_ic = pose_iw * pose_wc;
                corrected.insert(*keyframe, Sim3::from_se3(&pose_ic, 1.0) * loop_match.s_cw);
            }
            non_corrected.insert(*keyframe, Sim3::from_se3(&pose_iw, 1.0));
        }
        let new_pose = loop_match.s_cw.to_se3();
        event.correction_translation =
            (new_pose.inverse().translation() - pose_wc.translation()).norm();
        event.correction_rotation_deg = (new_pose.rotation() * pose_cw.rotation().inverse())
            .angle()
            .to_degrees();
        event.correction_scale = loop_match.s_cw.scale();

        // Move the neighbourhood's points and keyframes.
        let mut corrected_reference: BTreeMap<MapPointId, KeyFrameId> = BTreeMap::new();
        for (keyframe, s_iw_corrected) in &corrected {
            let s_wi_corrected = s_iw_corrected.inverse();
            let s_iw = non_corrected
                .get(keyframe)
                .copied()
                .unwrap_or_else(Sim3::identity);
            let points: Vec<MapPointId> = map
                .keyframe(*keyframe)?
                .map_point_matches()
                .iter()
                .flatten()
                .copied()
                .collect();
            for point in points {
                if map.is_point_bad(point) || corrected_reference.contains_key(&point) {
                    continue;
                }
                let position = map.map_point(point)?.position;
                map.map_point_mut(point)?.position =
                    s_wi_corrected.transform_point(&s_iw.transform_point(&position));
                corrected_reference.insert(point, *keyframe);
                map.update_normal_and_depth(point)?;
            }
            map.keyframe_mut(*keyframe)?
                .set_pose(s_iw_corrected.to_se3());
            map.update_connections(*keyframe)?;
        }

        // Loop fusion of the matched points.
        let mut fused = 0usize;
        for (index, loop_point) in loop_match.current_matches.iter().enumerate() {
            let Some(loop_point) = *loop_point else {
                continue;
            };
            if map.is_point_bad(loop_point) {
                continue;
            }
            match map.keyframe(current)?.map_point(index) {
                Some(current_point) if current_point == loop_point => {}
                Some(current_point) => {
                    if !map.is_point_bad(current_point) {
                        map.replace_map_point(current_point, loop_point)?;
                        fused += 1;
                    }
                }
                None => {
                    map.add_observation(loop_point, current, index)?;
                    map.compute_distinctive_descriptor(loop_point)?;
                }
            }
        }

        // SearchAndFuse with the corrected poses.
        for (keyframe, s_cw) in &corrected {
            if map.keyframe(*keyframe).is_err() {
                continue;
            }
            let (_, replacements) = fuse_with_similarity(
                map,
                *keyframe,
                s_cw,
                &loop_match.loop_map_points,
                LOOP_FUSE_RADIUS,
            )?;
            for (loop_point, replaced) in loop_match.loop_map_points.iter().zip(&replacements) {
                let Some(replaced) = *replaced else {
                    continue;
                };
                if replaced != *loop_point
                    && !map.is_point_bad(replaced)
                    && !map.is_point_bad(*loop_point)
                {
                    map.replace_map_point(replaced, *loop_point)?;
                    fused += 1;
                }
            }
        }
        event.fused_points = fused;

        // New links across the loop.
        let neighbourhood_set: BTreeSet<KeyFrameId> = neighbourhood.iter().copied().collect();
        let mut loop_connections: BTreeMap<KeyFrameId, BTreeSet<KeyFrameId>> = BTreeMap::new();
        for keyframe in &neighbourhood {
            if map.keyframe(*keyframe).is_err() {
                continue;
            }
            let previous: BTreeSet<KeyFrameId> = map.keyframe(*keyframe)?.covisibles().collect();
            map.update_connections(*keyframe)?;
            let mut links: BTreeSet<KeyFrameId> =
                map.keyframe(*keyframe)?.connected_keyframes().collect();
            links.retain(|k| !previous.contains(k) && !neighbourhood_set.contains(k));
            loop_connections.insert(*keyframe, links);
        }

        // The essential graph (rotation graph first when configured).
        let graph = essential_graph_input(
            map,
            &EssentialGraphSpec {
                loop_keyframe: loop_match.loop_keyframe,
                current,
                corrected: &corrected,
                non_corrected: &non_corrected,
                loop_connections: &loop_connections,
                fix_scale: self.params.fix_scale,
                sim3_maps: self.params.sim3_maps,
            },
        )?;
        event.essential_graph_edges = graph.input.edges.len();
        let mut start = graph.input.clone();
        if self.params.rotation_graph {
            match tasks.run::<RotationGraphTask>(&graph.input, &TaskControl::default()) {
                Ok((rotations, report)) => {
                    event.record(&report);
                    if report.outcome == TaskOutcome::Completed {
                        match essential_graph_guess_from_rotations(&graph.input, &rotations) {
                            Ok(guess) => start = guess,
                            Err(error) => event.failures.push(format!("rotation_graph: {error}")),
                        }
                    } else {
                        event.failures.push(format!(
                            "rotation_graph: outcome {:?}, not used as the initial guess",
                            report.outcome
                        ));
                    }
                }
                Err(error) => event.failures.push(error.to_string()),
            }
        }
        match tasks.run::<EssentialGraphTask>(&start, &TaskControl::default()) {
            Ok((output, report)) => {
                event.record(&report);
                if report.outcome == TaskOutcome::Completed {
                    apply_essential_graph(map, &graph, &output, &corrected_reference)?;
                } else {
                    event.failures.push(format!(
                        "essential_graph: outcome {:?}, the map keeps the poses before the call",
                        report.outcome
                    ));
                }
            }
            Err(error) => event.failures.push(error.to_string()),
        }

        map.add_loop_edge(loop_match.loop_keyframe, current)?;
        Ok(())
    }
}

/// What [`essential_graph_input`] builds the graph from.
#[derive(Clone, Copy, Debug)]
pub struct EssentialGraphSpec<'a> {
    /// The loop keyframe (fixed).
    pub loop_keyframe: KeyFrameId,
    /// The current keyframe.
    pub current: KeyFrameId,
    /// Corrected `S_iw` of the neighbourhood (`CorrectedSim3`).
    pub corrected: &'a BTreeMap<KeyFrameId, Sim3>,
    /// The neighbourhood's `S_iw` before the correction (`NonCorrectedSim3`).
    pub non_corrected: &'a BTreeMap<KeyFrameId, Sim3>,
    /// The new links of each neighbourhood keyframe (`LoopConnections`).
    pub loop_connections: &'a BTreeMap<KeyFrameId, BTreeSet<KeyFrameId>>,
    /// Keep scales at 1.
    pub fix_scale: bool,
    /// Sim(3) maps of the task.
    pub sim3_maps: Sim3Maps,
}

/// The essential graph of the map and which keyframe each pose index is.
#[derive(Clone, Debug)]
pub struct ExportedGraph {
    /// The task input.
    pub input: EssentialGraphInput,
    /// Pose index → keyframe.
    pub keyframes: Vec<KeyFrameId>,
}

/// ORB-SLAM2's `OptimizeEssentialGraph` set-up over the map (orbslam2-problems.md §3.5):
/// one vertex per keyframe in the map (corrected pose when corrected, else `(R, t, 1)`), the
/// loop keyframe fixed, and the edges in ORB-SLAM2's order: loop connections, then for every
/// keyframe its spanning-tree edge, its earlier loop edges and its covisibility ≥ 100 edges to
/// lower ids (not parent, child, loop edge or a pair already added).
pub fn essential_graph_input(
    map: &Map,
    spec: &EssentialGraphSpec<'_>,
) -> Result<ExportedGraph, MapError> {
    let keyframes = map.keyframes_in_map();
    let index: BTreeMap<KeyFrameId, usize> =
        keyframes.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let mut initial = Vec::with_capacity(keyframes.len());
    for keyframe in &keyframes {
        let pose = match spec.corrected.get(keyframe) {
            Some(corrected) => *corrected,
            None => Sim3::from_se3(map.keyframe(*keyframe)?.pose(), 1.0),
        };
        initial.push(pose);
    }
    let fixed = *index
        .get(&spec.loop_keyframe)
        .ok_or(MapError::NoKeyFrame(spec.loop_keyframe))?;
    let before = |keyframe: KeyFrameId, i: usize| {
        spec.non_corrected
            .get(&keyframe)
            .copied()
            .unwrap_or(initial[i])
    };
    let mut edges = Vec::new();
    let mut inserted: BTreeSet<(usize, usize)> = BTreeSet::new();
    for (keyframe, links) in spec.loop_connections {
        let Some(&i) = index.get(keyframe) else {
            continue;
        };
        let kf = map.keyframe(*keyframe)?;
        let s_wi = initial[i].inverse();
        for other in links {
            let Some(&j) = index.get(other) else {
                continue;
            };
            let loop_pair = *keyframe == spec.current && *other == spec.loop_keyframe;
            if !loop_pair && kf.weight(*other) < ESSENTIAL_GRAPH_MIN_WEIGHT {
                continue;
            }
            edges.push(GraphEdge {
                i,
                j,
                measurement: (initial[j] * s_wi).to_storage(),
                kind: GraphEdgeKind::Loop,
            });
            inserted.insert((i.min(j), i.max(j)));
        }
    }
    for (i, keyframe) in keyframes.iter().enumerate() {
        let kf = map.keyframe(*keyframe)?;
        let s_wi = before(*keyframe, i).inverse();
        let parent = kf.parent();
        if let Some(parent) = parent {
            if let Some(&j) = index.get(&parent) {
                edges.push(GraphEdge {
                    i,
                    j,
                    measurement: (before(parent, j) * s_wi).to_storage(),
                    kind: GraphEdgeKind::SpanningTree,
                });
            }
        }
        for other in kf.loop_edges() {
            if *other >= *keyframe {
                continue;
            }
            if let Some(&j) = index.get(other) {
                edges.push(GraphEdge {
                    i,
                    j,
                    measurement: (before(*other, j) * s_wi).to_storage(),
                    kind: GraphEdgeKind::ExistingLoop,
                });
            }
        }
        for other in kf.covisibles_by_weight(ESSENTIAL_GRAPH_MIN_WEIGHT) {
            if Some(other) == parent
                || kf.children().contains(&other)
                || kf.loop_edges().contains(&other)
                || other >= *keyframe
            {
                continue;
            }
            let Some(&j) = index.get(&other) else {
                continue;
            };
            if inserted.contains(&(i.min(j), i.max(j))) {
                continue;
            }
            edges.push(GraphEdge {
                i,
                j,
                measurement: (before(other, j) * s_wi).to_storage(),
                kind: GraphEdgeKind::Covisibility,
            });
        }
    }
    Ok(ExportedGraph {
        input: EssentialGraphInput {
            poses: initial.iter().map(Sim3::to_storage).collect(),
            fixed,
            fix_scale: spec.fix_scale,
            edges,
            sim3_maps: spec.sim3_maps,
        },
        keyframes,
    })
}

/// ORB-SLAM2's essential-graph recovery: every keyframe takes `[R | t/s]` of its optimised
/// `S_iw`; every map point moves with its reference keyframe r (the neighbourhood keyframe
/// that corrected it, when the loop correction did, else its reference keyframe):
/// `X' = (S_rw^opt)⁻¹·S_rw^init·X`.
pub fn apply_essential_graph(
    map: &mut Map,
    graph: &ExportedGraph,
    output: &EssentialGraphOutput,
    corrected_reference: &BTreeMap<MapPointId, KeyFrameId>,
) -> Result<(), MapError> {
    let n = graph.keyframes.len();
    if output.poses.len() != n || graph.input.poses.len() != n {
        return Err(MapError::BadBaOutput {
            field: "essential_graph.poses".into(),
            reason: format!(
                "{} poses for {n} keyframes (input {})",
                output.poses.len(),
                graph.input.poses.len()
            ),
        });
    }
    let mut optimised = Vec::with_capacity(n);
    for (i, storage) in output.poses.iter().enumerate() {
        optimised.push(
            Sim3::try_from_storage(storage).map_err(|e| MapError::BadBaOutput {
                field: format!("essential_graph.poses[{i}]"),
                reason: e.to_string(),
            })?,
        );
    }
    let index: BTreeMap<KeyFrameId, usize> = graph
        .keyframes
        .iter()
        .enumerate()
        .map(|(i, k)| (*k, i))
        .collect();
    for (keyframe, pose) in graph.keyframes.iter().zip(&optimised) {
        if let Ok(kf) = map.keyframe_mut(*keyframe) {
            kf.set_pose(pose.to_se3());
        }
    }
    for point in map.map_points() {
        let mp = map.map_point(point)?;
        let reference = corrected_reference
            .get(&point)
            .copied()
            .unwrap_or(mp.reference_keyframe());
        let Some(&r) = index.get(&reference) else {
            continue;
        };
        let initial = Sim3::from_storage(&graph.input.poses[r]);
        let moved = reanchor_point(&initial, &optimised[r], &mp.position);
        map.map_point_mut(point)?.position = moved;
        map.update_normal_and_depth(point)?;
    }
    Ok(())
}

/// ORB-SLAM2's `RunGlobalBundleAdjustment` write-back of a loop global BA: walking the spanning
/// tree from its roots, keyframes of the job take their optimised pose and keyframes created
/// since the job was made take their parent's new pose composed with their pose relative to
/// the parent; optimised points take their new position, every other point moves with its
/// reference keyframe (`X' = T_wc^new·T_cw^old·X`). Returns the number of keyframes that were
/// not in the job (propagated).
pub fn apply_global_ba(
    map: &mut Map,
    job: &GlobalBaJob,
    output: &GlobalBaOutput,
) -> Result<usize, MapError> {
    let mapping = &job.mapping;
    if output.keyframes.len() != mapping.keyframes.len()
        || output.points.len() != mapping.points.len()
        || output.optimized_points.len() != mapping.points.len()
    {
        return Err(MapError::BadBaOutput {
            field: "global_ba".into(),
            reason: format!(
                "{} poses / {} points / {} flags for {} keyframes and {} points",
                output.keyframes.len(),
                output.points.len(),
                output.optimized_points.len(),
                mapping.keyframes.len(),
                mapping.points.len()
            ),
        });
    }
    let mut new_pose: BTreeMap<KeyFrameId, SE3> = BTreeMap::new();
    for (i, (keyframe, storage)) in mapping.keyframes.iter().zip(&output.keyframes).enumerate() {
        let pose = SE3::try_from_storage(storage).map_err(|e| MapError::BadBaOutput {
            field: format!("global_ba.keyframes[{i}]"),
            reason: e.to_string(),
        })?;
        if map.keyframe(*keyframe).is_ok() {
            new_pose.insert(*keyframe, pose);
        }
    }
    let in_job = new_pose.len();
    let mut old_pose: BTreeMap<KeyFrameId, SE3> = BTreeMap::new();
    let all = map.keyframes_in_map();
    let mut queue: VecDeque<KeyFrameId> = all
        .iter()
        .copied()
        .filter(|k| map.keyframe(*k).is_ok_and(|kf| kf.parent().is_none()))
        .collect();
    let mut visited: BTreeSet<KeyFrameId> = BTreeSet::new();
    // Keyframes the walk from the roots misses (a broken tree) are still updated after it.
    let mut pending: VecDeque<KeyFrameId> = all.iter().copied().collect();
    loop {
        let keyframe = match queue.pop_front() {
            Some(k) => k,
            None => match pending.pop_front() {
                Some(k) => k,
                None => break,
            },
        };
        if !visited.insert(keyframe) {
            continue;
        }
        let kf = map.keyframe(keyframe)?;
        let pose_cw = *kf.pose();
        let pose_wc = *kf.pose_inverse();
        let children: Vec<KeyFrameId> = kf.children().iter().copied().collect();
        let updated = new_pose.get(&keyframe).copied();
        for child in children {
            let Ok(child_kf) = map.keyframe(child) else {
                continue;
            };
            if let (Some(updated), false) = (updated, new_pose.contains_key(&child)) {
                let child_from_parent = *child_kf.pose() * pose_wc;
                new_pose.insert(child, child_from_parent * updated);
            }
            queue.push_back(child);
        }
        if let Some(updated) = updated {
            old_pose.insert(keyframe, pose_cw);
            map.keyframe_mut(keyframe)?.set_pose(updated);
        }
    }
    let mut done: BTreeSet<MapPointId> = BTreeSet::new();
    for (i, (point, position)) in mapping.points.iter().zip(&output.points).enumerate() {
        if !output.optimized_points[i] || map.is_point_bad(*point) {
            continue;
        }
        if !position.iter().all(|c| c.is_finite()) {
            return Err(MapError::BadBaOutput {
                field: format!("global_ba.points[{i}]"),
                reason: "not finite".into(),
            });
        }
        map.map_point_mut(*point)?.position =
            nalgebra::Vector3::new(position[0], position[1], position[2]);
        map.update_normal_and_depth(*point)?;
        done.insert(*point);
    }
    for point in map.map_points() {
        if done.contains(&point) {
            continue;
        }
        let mp = map.map_point(point)?;
        let reference = mp.reference_keyframe();
        let (Some(old), Some(new)) = (old_pose.get(&reference), new_pose.get(&reference)) else {
            continue;
        };
        let moved = new
            .inverse()
            .transform_point(&old.transform_point(&mp.position));
        map.map_point_mut(point)?.position = moved;
        map.update_normal_and_depth(point)?;
    }
    Ok(new_pose.len().saturating_sub(in_job))
}

/// ORB-SLAM2's `Fuse(pKF, Scw, vpPoints, th, vpReplacePoint)`: projects each good point not
/// yet seen by `keyframe` with the similarity `s_cw` (its rigid part `[R | t/s]`), checks depth,
/// image bounds, the scale-invariance range and the 60° viewing angle, and takes the closest
/// descriptor among the keypoints within `th · scale(predicted level)` at the predicted level or
/// one below. Within [`TH_LOW`]: a keypoint holding a (good) point is returned as that
/// point's replacement slot (the caller replaces it by the projected point), otherwise the
/// point gains the observation. Returns the number of matches and, per input point, the point
/// to replace.
pub fn fuse_with_similarity(
    map: &mut Map,
    keyframe: KeyFrameId,
    s_cw: &Sim3,
    points: &[MapPointId],
    th: f64,
) -> Result<(usize, Vec<Option<MapPointId>>), MapError> {
    let pose = s_cw.to_se3();
    let centre = pose.inverse().translation();
    let already: BTreeSet<MapPointId> = map
        .keyframe(keyframe)?
        .map_point_matches()
        .iter()
        .flatten()
        .copied()
        .collect();
    let mut replacements = vec![None; points.len()];
    let mut fused = 0;
    for (slot, point) in points.iter().enumerate() {
        if already.contains(point) {
            continue;
        }
        let Ok(mp) = map.map_point(*point) else {
            continue;
        };
        if mp.observations().contains_key(&keyframe) {
            continue;
        }
        let kf = map.keyframe(keyframe)?;
        let camera_point = pose.transform_point(&mp.position);
        if camera_point.z < 0.0 {
            continue;
        }
        let inv_z = 1.0 / camera_point.z;
        let cam = &kf.camera;
        let u = cam.fx * camera_point.x * inv_z + cam.cx;
        let v = cam.fy * camera_point.y * inv_z + cam.cy;
        if !(u >= cam.min_x && u < cam.max_x && v >= cam.min_y && v < cam.max_y) {
            continue;
        }
        let ray = mp.position - centre;
        let distance = ray.norm();
        if distance < mp.min_distance_invariance() || distance > mp.max_distance_invariance() {
            continue;
        }
        if ray.dot(&mp.normal) < 0.5 * distance {
            continue;
        }
        let predicted = mp.predict_scale(distance, &kf.pyramid);
        let Some(scale) = kf.pyramid.scale_factors.get(predicted) else {
            continue;
        };
        let mut best: Option<(u32, usize)> = None;
        for index in kf.features_in_area(u, v, th * scale, 0, None) {
            let level = usize::from(kf.keypoints[index].octave);
            if level + 1 < predicted || level > predicted {
                continue;
            }
            let distance = hamming_distance(&mp.descriptor, &kf.descriptors[index]);
            if best.is_none_or(|(d, _)| distance < d) {
                best = Some((distance, index));
            }
        }
        let Some((distance, index)) = best else {
            continue;
        };
        if distance > TH_LOW {
            continue;
        }
        match kf.map_point(index) {
            Some(in_keyframe) => {
                if !map.is_point_bad(in_keyframe) {
                    replacements[slot] = Some(in_keyframe);
                }
            }
            None => map.add_observation(*point, keyframe, index)?,
        }
        fused += 1;
    }
    Ok((fused, replacements))
}

#[cfg(test)]
#[path = "loop_closing_tests.rs"]
mod tests;
