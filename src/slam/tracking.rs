//! ORB-SLAM2's `Tracking`: per frame, initialise (stereo / RGB-D from depth, monocular from two
//! views), track with the motion model or the reference keyframe or relocalise, track the local
//! map, decide whether a new keyframe is needed and create it (with the stereo / RGB-D close
//! points). Every optimisation goes through [`TaskRunner`] (`pose`; `global_ba` at monocular
//! initialisation).
//!
//! Follows `Tracking.cc` of ORB-SLAM2 closely (constants and control flow), in one thread; the
//! frame ids of ORB-SLAM2 (`mnId`, reset to 0 with the map) are counted internally, one per
//! [`Tracking::track`] call. What differs and why:
//! - local mapping is not a thread object here: its state arrives as [`MappingStatus`]
//!   (`AcceptKeyFrames`, `KeyframesInQueue`); `InterruptBA` and `SetNotStop` have no
//!   counterpart (the system interleaves tracking and mapping).
//! - `UpdateLastFrame` creates temporary visual-odometry points only in ORB-SLAM2's
//!   localisation-only mode, which slamopt does not have; [`TrackingParams::visual_odometry_points`]
//!   turns them on for stereo / RGB-D (default off = ORB-SLAM2's SLAM mode).
//! - `CreateNewKeyFrame` adds the keyframe's observations itself, for every map point of the
//!   frame including the `pose` outliers of `TrackLocalMap` (as ORB-SLAM2, which copies them into
//!   the keyframe so that local BA decides; `ProcessNewKeyFrame` adds their observations there).
//! - after the monocular median-depth normalisation the points' normals and depth ranges are
//!   recomputed (ORB-SLAM2 leaves the unscaled distances until local mapping refreshes them).
//! - a failed `pose` task call (the configured method refused the instance or produced a
//!   non-finite pose) is a tracking failure of that step (the frame ends `Lost`), not an error;
//!   [`Tracking::last_pose_failure`] tells why.
//! - `UpdateLocalKeyFrames` keeps ORB-SLAM2's `break` after adding a parent, which ends the
//!   whole extension loop (only keyframes listed before the loop are extended).

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::dataset::settings::Settings;
use crate::dataset::Sensor;
use crate::features::vocabulary::Vocabulary;
use crate::geometry::{SE3, SO3};
use crate::problems::ba_types::{BaCamera, FrameObservation, PoseInput};
use crate::problems::global_ba::GlobalBaTask;
use crate::problems::pose::PoseTask;
use crate::problems::task::TaskControl;
use crate::rng::SeededRng;
use crate::slam::frame::{Frame, TRACKING_VIEW_COS_LIMIT};
use crate::slam::keyframe::{KeyFrameCamera, KeyFrameData, KeyFrameId, NewKeyFrame, ScalePyramid};
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::MapPointId;
use crate::slam::optimizer::{TaskCallError, TaskRunner};
use crate::slam::pnp::{PnpCorrespondence, PnpError, PnpRansac, PnpRansacParams};
use crate::slam::projection_search::{
    search_by_bow_keyframe, search_for_initialization, search_from_keyframe,
    search_from_last_frame, search_local_points, FramePoint, ProjectionSearchError, VisiblePoint,
};
use crate::slam::two_view::{self, TwoViewOptions};

/// Keypoints a stereo / RGB-D frame needs to initialise the map (`N > 500`).
pub const STEREO_INIT_MIN_KEYPOINTS: usize = 500;
/// Keypoints a monocular frame needs to start or continue an initialisation (`> 100`).
pub const MONO_INIT_MIN_KEYPOINTS: usize = 100;
/// `SearchForInitialization` matches below which the initialisation restarts.
pub const MONO_INIT_MIN_MATCHES: usize = 100;
/// `SearchForInitialization` window in pixels.
pub const MONO_INIT_WINDOW: f32 = 100.0;
/// Tracked points the second initial keyframe needs after global BA (`TrackedMapPoints(1)`).
pub const MONO_INIT_MIN_TRACKED: usize = 100;
/// Iterations of the global BA of the monocular initial map.
pub const MONO_INIT_GLOBAL_BA_ITERATIONS: usize = 20;
/// Inliers the local-map tracking needs right after relocalisation.
pub const INLIERS_AFTER_RELOCALISATION: usize = 50;
/// Inliers the local-map tracking needs normally.
pub const INLIERS_NORMAL: usize = 30;
/// Keyframes at or below which losing tracking resets the map.
pub const RESET_IF_LOST_WITH_KEYFRAMES: usize = 5;
/// Closest-depth points a new stereo / RGB-D keyframe keeps at least (ORB-SLAM2's 100).
pub const CLOSE_POINTS_PER_KEYFRAME: usize = 100;

/// Errors of tracking (map inconsistencies, unusable inputs; a frame that cannot be tracked is
/// a [`TrackingState::Lost`] outcome, not an error).
#[derive(Debug, Error)]
pub enum TrackingError {
    /// A map operation failed.
    #[error(transparent)]
    Map(#[from] MapError),
    /// A matcher function refused its input.
    #[error(transparent)]
    Search(#[from] ProjectionSearchError),
    /// A task call failed where tracking cannot treat it as a lost frame.
    #[error(transparent)]
    Task(#[from] TaskCallError),
    /// The relocalisation PnP RANSAC could not be set up.
    #[error(transparent)]
    Pnp(#[from] PnpError),
    /// A frame without the data the sensor needs.
    #[error("frame {frame}: {reason}")]
    BadFrame {
        /// The frame id.
        frame: u64,
        /// What is missing.
        reason: String,
    },
}

/// What tracking needs from the settings and the run.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackingParams {
    /// The sensor.
    pub sensor: Sensor,
    /// Close/far depth threshold in metres (ORB-SLAM2's `mThDepth = bf · ThDepth / fx`).
    pub th_depth: f64,
    /// Frame rate (ORB-SLAM2's `mMaxFrames`; 30 when the settings have none).
    pub fps: f64,
    /// Seed of the RANSACs (two-view initialisation, relocalisation PnP).
    pub seed: u64,
    /// The monocular two-view initialiser's options (ORB-SLAM2's: σ 1, 200 iterations).
    pub two_view: TwoViewOptions,
    /// Create temporary visual-odometry points in `UpdateLastFrame` (stereo / RGB-D; ORB-SLAM2
    /// only in localisation mode, so off by default).
    pub visual_odometry_points: bool,
    /// The choices a run configures ([`TrackingOptions`]).
    pub options: TrackingOptions,
}

/// The tracking choices a run configures (configuration key `tracking`); the default is
/// ORB-SLAM2's behaviour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingOptions {
    /// Map points the second keyframe of a monocular initial map must track after its global
    /// BA, else the map is reset and initialisation starts over (`TrackedMapPoints(1)`):
    /// ORB-SLAM2 100 (the default), ORB-SLAM3 50 — a departure from ORB-SLAM2 when set lower.
    pub mono_init_min_points: usize,
}

impl Default for TrackingOptions {
    fn default() -> Self {
        TrackingOptions {
            mono_init_min_points: MONO_INIT_MIN_TRACKED,
        }
    }
}

impl TrackingOptions {
    /// Whether these are ORB-SLAM2's choices.
    pub fn is_default(&self) -> bool {
        *self == TrackingOptions::default()
    }

    /// Checks the values (at least 1 point).
    pub fn validate(&self) -> Result<(), String> {
        if self.mono_init_min_points == 0 {
            return Err("mono_init_min_points must be at least 1".into());
        }
        Ok(())
    }
}

impl TrackingParams {
    /// The parameters of an ORB-SLAM2 settings file: `ThDepth` converted to metres with
    /// `Camera.bf` and `Camera.fx`, `Camera.fps` (30 when absent or not positive).
    pub fn from_settings(settings: &Settings, sensor: Sensor, seed: u64) -> Self {
        let calibration = &settings.calibration;
        let bf = calibration.bf.unwrap_or(0.0);
        let th_depth = bf * settings.th_depth.unwrap_or(0.0) / calibration.fx;
        let fps = calibration.fps.filter(|f| *f > 0.0).unwrap_or(30.0);
        TrackingParams {
            sensor,
            th_depth: if th_depth.is_finite() { th_depth } else { 0.0 },
            fps,
            seed,
            two_view: TwoViewOptions::default(),
            visual_odometry_points: false,
            options: TrackingOptions::default(),
        }
    }

    fn max_frames(&self) -> u64 {
        self.fps.max(0.0) as u64
    }

    fn monocular(&self) -> bool {
        self.sensor == Sensor::Monocular
    }
}

/// Tracking's state (ORB-SLAM2's `NOT_INITIALIZED` / `OK` / `LOST`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrackingState {
    /// No map yet (or it was reset).
    NotInitialized,
    /// The last frame was tracked.
    Ok,
    /// The last frame could not be tracked; the next ones try to relocalise.
    Lost,
}

/// What tracking knows about local mapping when it decides on a keyframe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MappingStatus {
    /// Local mapping is idle and accepts a keyframe (`AcceptKeyFrames`).
    pub accepts_keyframes: bool,
    /// Keyframes waiting in its queue (`KeyframesInQueue`).
    pub queued_keyframes: usize,
}

impl MappingStatus {
    /// Local mapping idle with an empty queue (always so in deterministic mode).
    pub fn idle() -> Self {
        MappingStatus {
            accepts_keyframes: true,
            queued_keyframes: 0,
        }
    }
}

/// The result of tracking one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackOutcome {
    /// The state after this frame.
    pub state: TrackingState,
    /// This frame's pose `T_cw` when tracked.
    pub pose_cw: Option<SE3>,
    /// The reference keyframe (for the final trajectory, ORB-SLAM2's `mlpReferences`).
    pub reference_keyframe: Option<KeyFrameId>,
    /// `T_cr = T_cw · T_rw⁻¹` (ORB-SLAM2's `mlRelativeFramePoses`), when tracked.
    pub relative_pose: Option<SE3>,
    /// The keyframe created with this frame, for local mapping.
    pub new_keyframe: Option<NewKeyFrame>,
    /// This frame was relocalised.
    pub relocalised: bool,
    /// Tracking cleared the map (monocular initialisation failure or loss with few keyframes).
    pub map_reset: bool,
    /// Inlier map-point matches of the frame.
    pub tracked_points: usize,
}

impl TrackOutcome {
    fn untracked(state: TrackingState) -> Self {
        TrackOutcome {
            state,
            pose_cw: None,
            reference_keyframe: None,
            relative_pose: None,
            new_keyframe: None,
            relocalised: false,
            map_reset: false,
            tracked_points: 0,
        }
    }
}

/// A frame with the tracker's per-keypoint associations (ORB-SLAM2's `Frame` members
/// `mvpMapPoints`, `mvbOutlier`, `mpReferenceKF`).
#[derive(Clone, Debug)]
struct TrackedFrame {
    frame: Frame,
    index: u64,
    slots: Vec<Option<FramePoint>>,
    outliers: Vec<bool>,
    reference: Option<KeyFrameId>,
    relative_pose: Option<SE3>,
}

impl TrackedFrame {
    fn new(frame: Frame, index: u64) -> Self {
        let n = frame.len();
        TrackedFrame {
            frame,
            index,
            slots: vec![None; n],
            outliers: vec![false; n],
            reference: None,
            relative_pose: None,
        }
    }

    fn clear_slots(&mut self) {
        self.slots.iter_mut().for_each(|s| *s = None);
        self.outliers.iter_mut().for_each(|o| *o = false);
    }
}

/// The monocular initialiser's reference frame and the running matched positions.
#[derive(Clone, Debug)]
struct MonoInitializer {
    initial: TrackedFrame,
    previous_matched: Vec<Vector2<f32>>,
}

/// ORB-SLAM2's tracker (see the module documentation).
#[derive(Clone, Debug)]
pub struct Tracking {
    params: TrackingParams,
    state: TrackingState,
    next_index: u64,
    rng: SeededRng,
    last: Option<TrackedFrame>,
    velocity: Option<SE3>,
    reference_keyframe: Option<KeyFrameId>,
    last_keyframe: Option<KeyFrameId>,
    last_keyframe_index: u64,
    last_relocalisation_index: u64,
    local_keyframes: Vec<KeyFrameId>,
    local_points: Vec<MapPointId>,
    seen_this_frame: BTreeSet<MapPointId>,
    matches_inliers: usize,
    initializer: Option<MonoInitializer>,
    last_pose_failure: Option<String>,
}

impl Tracking {
    /// A tracker waiting for its first frame.
    pub fn new(params: TrackingParams) -> Self {
        let rng = SeededRng::new(params.seed);
        Tracking {
            params,
            state: TrackingState::NotInitialized,
            next_index: 0,
            rng,
            last: None,
            velocity: None,
            reference_keyframe: None,
            last_keyframe: None,
            last_keyframe_index: 0,
            last_relocalisation_index: 0,
            local_keyframes: Vec::new(),
            local_points: Vec::new(),
            seen_this_frame: BTreeSet::new(),
            matches_inliers: 0,
            initializer: None,
            last_pose_failure: None,
        }
    }

    /// Forgets everything but the parameters, the RNG stream and the last pose-task failure
    /// Keypoints (raw image pixels) of the last tracked frame matched to a map point and not
    /// rejected as outliers: what ORB-SLAM2's frame viewer marks as tracked.
    pub fn tracked_keypoints(&self) -> Vec<(f32, f32)> {
        let Some(last) = &self.last else {
            return Vec::new();
        };
        let keypoints = last.frame.keypoints();
        last.slots
            .iter()
            .zip(&last.outliers)
            .zip(keypoints)
            .filter(|((slot, outlier), _)| matches!(slot, Some(FramePoint::Map(_))) && !**outlier)
            .map(|(_, keypoint)| (keypoint.x, keypoint.y))
            .collect()
    }

    /// (ORB-SLAM2's `Reset` of the tracker; the caller clears the map).
    pub fn reset(&mut self) {
        let params = self.params.clone();
        let rng = self.rng.clone();
        let failure = self.last_pose_failure.take();
        *self = Tracking::new(params);
        self.rng = rng;
        self.last_pose_failure = failure;
    }

    /// The parameters.
    pub fn params(&self) -> &TrackingParams {
        &self.params
    }

    /// The current state.
    pub fn state(&self) -> TrackingState {
        self.state
    }

    /// True while the next frame should be extracted with the initialisation extractor
    /// (ORB-SLAM2's `mpIniORBextractor`, twice the features): monocular and not initialised.
    pub fn wants_init_extractor(&self) -> bool {
        self.params.monocular() && self.state == TrackingState::NotInitialized
    }

    /// The current reference keyframe.
    pub fn reference_keyframe(&self) -> Option<KeyFrameId> {
        self.reference_keyframe
    }

    /// The local keyframes of the last tracked frame.
    pub fn local_keyframes(&self) -> &[KeyFrameId] {
        &self.local_keyframes
    }

    /// Why the last failed `pose` task call failed, if one did.
    pub fn last_pose_failure(&self) -> Option<&str> {
        self.last_pose_failure.as_deref()
    }

    /// Tracks one frame (ORB-SLAM2's `Track`). The frame's BoW vectors are computed here when
    /// needed. `mapping` tells the keyframe decision what local mapping can take.
    pub fn track(
        &mut self,
        frame: Frame,
        map: &mut Map,
        vocabulary: &Vocabulary,
        tasks: &mut TaskRunner,
        mapping: MappingStatus,
    ) -> Result<TrackOutcome, TrackingError> {
        let index = self.next_index;
        self.next_index += 1;
        self.seen_this_frame.clear();
        let mut current = TrackedFrame::new(frame, index);
        if self.state == TrackingState::NotInitialized {
            return if self.params.monocular() {
                self.monocular_initialization(current, map, vocabulary, tasks)
            } else {
                self.stereo_initialization(current, map, vocabulary)
            };
        }

        let mut relocalised = false;
        let mut ok = if self.state == TrackingState::Ok {
            self.check_replaced_in_last_frame(map);
            if self.velocity.is_none() || index < self.last_relocalisation_index + 2 {
                self.track_reference_keyframe(&mut current, map, vocabulary, tasks)?
            } else {
                self.track_with_motion_model(&mut current, map, tasks)?
                    || self.track_reference_keyframe(&mut current, map, vocabulary, tasks)?
            }
        } else {
            relocalised = self.relocalization(&mut current, map, vocabulary, tasks)?;
            relocalised
        };
        current.reference = self.reference_keyframe;
        if ok {
            ok = self.track_local_map(&mut current, map, tasks)?;
        }
        self.state = if ok {
            TrackingState::Ok
        } else {
            TrackingState::Lost
        };

        let mut new_keyframe = None;
        if ok {
            self.velocity = match (
                current.frame.pose(),
                self.last.as_ref().and_then(|l| l.frame.pose()),
            ) {
                (Some(pose), Some(last_pose)) => Some(*pose * last_pose.inverse()),
                _ => None,
            };
            for (slot, outlier) in current.slots.iter_mut().zip(current.outliers.iter_mut()) {
                if matches!(slot, Some(FramePoint::Temporary { .. })) {
                    *slot = None;
                    *outlier = false;
                }
            }
            if self.need_new_keyframe(&current, map, mapping) {
                new_keyframe = Some(self.create_new_keyframe(&mut current, map, vocabulary)?);
            }
            for (slot, outlier) in current.slots.iter_mut().zip(current.outliers.iter()) {
                if *outlier {
                    *slot = None;
                }
            }
        }

        if self.state == TrackingState::Lost && map.keyframe_count() <= RESET_IF_LOST_WITH_KEYFRAMES
        {
            map.clear();
            self.reset();
            let mut outcome = TrackOutcome::untracked(TrackingState::Lost);
            outcome.map_reset = true;
            return Ok(outcome);
        }
        if current.reference.is_none() {
            current.reference = self.reference_keyframe;
        }
        let mut outcome = TrackOutcome::untracked(self.state);
        outcome.relocalised = relocalised && ok;
        if ok {
            let pose = current.frame.pose().copied();
            let relative = match (pose, current.reference) {
                (Some(pose), Some(reference)) => map
                    .keyframe_any(reference)
                    .map(|kf| pose * *kf.pose_inverse()),
                _ => None,
            };
            current.relative_pose = relative;
            outcome.pose_cw = pose;
            outcome.reference_keyframe = current.reference;
            outcome.relative_pose = relative;
            outcome.tracked_points = self.matches_inliers;
            outcome.new_keyframe = new_keyframe;
        }
        self.last = Some(current);
        Ok(outcome)
    }

    // ----- initialisation -------------------------------------------------------------------

    fn stereo_initialization(
        &mut self,
        mut current: TrackedFrame,
        map: &mut Map,
        vocabulary: &Vocabulary,
    ) -> Result<TrackOutcome, TrackingError> {
        if current.frame.len() <= STEREO_INIT_MIN_KEYPOINTS {
            return Ok(TrackOutcome::untracked(TrackingState::NotInitialized));
        }
        current.frame.set_pose(SE3::identity());
        current.frame.compute_bow(vocabulary);
        let keyframe = map.add_keyframe(keyframe_data(&current.frame)?)?;
        let mut created = Vec::new();
        for i in 0..current.frame.len() {
            if current.frame.depth()[i] <= 0.0 {
                continue;
            }
            let Some(position) = current.frame.unproject_stereo(i) else {
                continue;
            };
            let id = new_point(map, position, keyframe, i)?;
            current.slots[i] = Some(FramePoint::Map(id));
            created.push(id);
        }
        self.last_keyframe_index = current.index;
        self.last_keyframe = Some(keyframe);
        self.local_keyframes = vec![keyframe];
        self.local_points = map.map_points();
        self.reference_keyframe = Some(keyframe);
        current.reference = Some(keyframe);
        current.relative_pose = Some(SE3::identity());
        map.set_reference_map_points(self.local_points.clone());
        self.state = TrackingState::Ok;
        self.matches_inliers = created.len();
        let outcome = TrackOutcome {
            state: TrackingState::Ok,
            pose_cw: Some(SE3::identity()),
            reference_keyframe: Some(keyframe),
            relative_pose: Some(SE3::identity()),
            new_keyframe: Some(NewKeyFrame {
                id: keyframe,
                points_created_by_tracking: created.clone(),
            }),
            relocalised: false,
            map_reset: false,
            tracked_points: created.len(),
        };
        self.last = Some(current);
        Ok(outcome)
    }

    fn monocular_initialization(
        &mut self,
        mut current: TrackedFrame,
        map: &mut Map,
        vocabulary: &Vocabulary,
        tasks: &mut TaskRunner,
    ) -> Result<TrackOutcome, TrackingError> {
        let waiting = TrackOutcome::untracked(TrackingState::NotInitialized);
        let Some(mut initializer) = self.initializer.take() else {
            if current.frame.keypoints().len() > MONO_INIT_MIN_KEYPOINTS {
                let previous_matched = current
                    .frame
                    .undistorted_keypoints()
                    .iter()
                    .map(|kp| Vector2::new(kp.x, kp.y))
                    .collect();
                self.last = Some(current.clone());
                self.initializer = Some(MonoInitializer {
                    initial: current,
                    previous_matched,
                });
            }
            return Ok(waiting);
        };
        if current.frame.keypoints().len() <= MONO_INIT_MIN_KEYPOINTS {
            return Ok(waiting);
        }
        let mut matches = search_for_initialization(
            &initializer.initial.frame,
            &current.frame,
            &mut initializer.previous_matched,
            MONO_INIT_WINDOW,
        )?;
        if matches.iter().flatten().count() < MONO_INIT_MIN_MATCHES {
            return Ok(waiting);
        }
        let to_f64 = |frame: &Frame| -> Vec<Vector2<f64>> {
            frame
                .undistorted_keypoints()
                .iter()
                .map(|kp| Vector2::new(f64::from(kp.x), f64::from(kp.y)))
                .collect()
        };
        let keypoints1 = to_f64(&initializer.initial.frame);
        let keypoints2 = to_f64(&current.frame);
        let reconstruction = match two_view::initialize(
            &current.frame.camera().pinhole,
            &keypoints1,
            &keypoints2,
            &matches,
            &self.params.two_view,
            &mut self.rng,
        ) {
            Ok(reconstruction) => reconstruction,
            Err(_) => {
                // ORB-SLAM2 keeps the initial frame and tries again with the next one.
                self.initializer = Some(initializer);
                return Ok(waiting);
            }
        };
        for (i, m) in matches.iter_mut().enumerate() {
            if m.is_some() && !reconstruction.triangulated.get(i).copied().unwrap_or(false) {
                *m = None;
            }
        }
        let mut initial = initializer.initial;
        initial.frame.set_pose(SE3::identity());
        current.frame.set_pose(SE3::new(
            SO3::from_matrix(&reconstruction.rotation),
            reconstruction.translation,
        ));
        self.create_initial_map_monocular(
            initial,
            current,
            &matches,
            &reconstruction.points,
            map,
            vocabulary,
            tasks,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn create_initial_map_monocular(
        &mut self,
        mut initial: TrackedFrame,
        mut current: TrackedFrame,
        matches: &[Option<usize>],
        points: &[Option<Vector3<f64>>],
        map: &mut Map,
        vocabulary: &Vocabulary,
        tasks: &mut TaskRunner,
    ) -> Result<TrackOutcome, TrackingError> {
        initial.frame.compute_bow(vocabulary);
        current.frame.compute_bow(vocabulary);
        let kf_initial = map.add_keyframe(keyframe_data(&initial.frame)?)?;
        let kf_current = map.add_keyframe(keyframe_data(&current.frame)?)?;
        let mut created = Vec::new();
        for (i, m) in matches.iter().enumerate() {
            let (Some(j), Some(Some(position))) = (m, points.get(i)) else {
                continue;
            };
            let id = map.add_map_point(*position, kf_current)?;
            map.add_observation(id, kf_initial, i)?;
            map.add_observation(id, kf_current, *j)?;
            map.compute_distinctive_descriptor(id)?;
            map.update_normal_and_depth(id)?;
            current.slots[*j] = Some(FramePoint::Map(id));
            current.outliers[*j] = false;
            created.push(id);
        }
        map.update_connections(kf_initial)?;
        map.update_connections(kf_current)?;

        let (input, mapping) = map.global_ba_input(true, MONO_INIT_GLOBAL_BA_ITERATIONS)?;
        let ba_ok = match tasks.run::<GlobalBaTask>(&input, &TaskControl::default()) {
            Ok((output, _)) => map.apply_global_ba_output(&mapping, &output).is_ok(),
            Err(e) => {
                self.last_pose_failure = Some(e.to_string());
                false
            }
        };
        let median = scene_median_depth(map, kf_initial, 2)?;
        let tracked = tracked_map_points(map, kf_current, 1)?;
        let min_tracked = self.params.options.mono_init_min_points;
        let Some(median) = median.filter(|m| ba_ok && *m > 0.0 && tracked >= min_tracked) else {
            map.clear();
            self.reset();
            let mut outcome = TrackOutcome::untracked(TrackingState::NotInitialized);
            outcome.map_reset = true;
            return Ok(outcome);
        };
        let inverse_median = 1.0 / median;
        let pose = *map.keyframe(kf_current)?.pose();
        let scaled = SE3::new(pose.rotation(), pose.translation() * inverse_median);
        map.keyframe_mut(kf_current)?.set_pose(scaled);
        let initial_points: Vec<MapPointId> = map
            .keyframe(kf_initial)?
            .map_point_matches()
            .iter()
            .flatten()
            .copied()
            .collect();
        for id in &initial_points {
            if let Ok(mp) = map.map_point_mut(*id) {
                mp.position *= inverse_median;
            }
        }
        for id in &initial_points {
            if !map.is_point_bad(*id) {
                map.update_normal_and_depth(*id)?;
            }
        }
        current.frame.set_pose(scaled);
        self.last_keyframe_index = current.index;
        self.last_keyframe = Some(kf_current);
        self.local_keyframes = vec![kf_current, kf_initial];
        self.local_points = map.map_points();
        self.reference_keyframe = Some(kf_current);
        current.reference = Some(kf_current);
        current.relative_pose = Some(SE3::identity());
        map.set_reference_map_points(self.local_points.clone());
        self.state = TrackingState::Ok;
        self.matches_inliers = tracked;
        self.initializer = None;
        let outcome = TrackOutcome {
            state: TrackingState::Ok,
            pose_cw: Some(scaled),
            reference_keyframe: Some(kf_current),
            relative_pose: Some(SE3::identity()),
            new_keyframe: Some(NewKeyFrame {
                id: kf_current,
                points_created_by_tracking: created
                    .into_iter()
                    .filter(|p| !map.is_point_bad(*p))
                    .collect(),
            }),
            relocalised: false,
            map_reset: false,
            tracked_points: tracked,
        };
        self.last = Some(current);
        Ok(outcome)
    }

    // ----- frame-to-frame tracking ----------------------------------------------------------

    fn check_replaced_in_last_frame(&mut self, map: &Map) {
        let Some(last) = self.last.as_mut() else {
            return;
        };
        for slot in &mut last.slots {
            let Some(FramePoint::Map(id)) = *slot else {
                continue;
            };
            let resolved = map.replaced(id).unwrap_or(id);
            *slot = (!map.is_point_bad(resolved)).then_some(FramePoint::Map(resolved));
        }
    }

    fn update_last_frame(&mut self, map: &Map) {
        let Some(last) = self.last.as_mut() else {
            return;
        };
        if let (Some(reference), Some(relative)) = (last.reference, last.relative_pose) {
            if let Some(kf) = map.keyframe_any(reference) {
                last.frame.set_pose(relative * *kf.pose());
            }
        }
        if self.last_keyframe_index == last.index
            || self.params.monocular()
            || !self.params.visual_odometry_points
        {
            return;
        }
        let by_depth = last.frame.keypoints_by_depth();
        let mut points = 0;
        for (depth, i) in by_depth {
            let create =
                !matches!(last.slots[i], Some(FramePoint::Map(id)) if !map.is_point_bad(id));
            if create {
                if let Some(position) = last.frame.unproject_stereo(i) {
                    last.slots[i] = Some(FramePoint::Temporary {
                        position,
                        descriptor: last.frame.descriptors()[i],
                    });
                }
            }
            points += 1;
            if f64::from(depth) > self.params.th_depth && points > CLOSE_POINTS_PER_KEYFRAME {
                break;
            }
        }
    }

    fn track_with_motion_model(
        &mut self,
        current: &mut TrackedFrame,
        map: &Map,
        tasks: &mut TaskRunner,
    ) -> Result<bool, TrackingError> {
        self.update_last_frame(map);
        let (Some(last), Some(velocity)) = (self.last.as_ref(), self.velocity) else {
            return Ok(false);
        };
        let Some(last_pose) = last.frame.pose().copied() else {
            return Ok(false);
        };
        current.frame.set_pose(velocity * last_pose);
        current.clear_slots();
        let th = if self.params.sensor == Sensor::Stereo {
            7.0
        } else {
            15.0
        };
        let monocular = self.params.monocular();
        let search = |current: &mut TrackedFrame, th: f64| {
            search_from_last_frame(
                &current.frame,
                &mut current.slots,
                &last.frame,
                &last.slots,
                &last.outliers,
                map,
                th,
                monocular,
            )
        };
        let mut found = search(current, th)?;
        if found < 20 {
            current.clear_slots();
            found = search(current, 2.0 * th)?;
        }
        if found < 20 {
            return Ok(false);
        }
        if self.optimize_pose(current, map, tasks).is_none() {
            return Ok(false);
        }
        let (matches, _) = self.discard_outliers(current, map);
        Ok(matches >= 10)
    }

    fn track_reference_keyframe(
        &mut self,
        current: &mut TrackedFrame,
        map: &Map,
        vocabulary: &Vocabulary,
        tasks: &mut TaskRunner,
    ) -> Result<bool, TrackingError> {
        current.frame.compute_bow(vocabulary);
        let Some(reference) = self.reference_keyframe.filter(|k| map.keyframe(*k).is_ok()) else {
            return Ok(false);
        };
        let matches = search_by_bow_keyframe(map, reference, &current.frame, 0.7)?;
        if matches.iter().flatten().count() < 15 {
            return Ok(false);
        }
        current.clear_slots();
        for (slot, m) in current.slots.iter_mut().zip(&matches) {
            *slot = m.map(FramePoint::Map);
        }
        let start = self
            .last
            .as_ref()
            .and_then(|l| l.frame.pose().copied())
            .unwrap_or(*map.keyframe(reference)?.pose());
        current.frame.set_pose(start);
        if self.optimize_pose(current, map, tasks).is_none() {
            return Ok(false);
        }
        let (_, matches_map) = self.discard_outliers(current, map);
        Ok(matches_map >= 10)
    }

    /// Drops the outlier matches (marking their map points as handled for this frame); returns
    /// the remaining matches and how many of them are map points.
    fn discard_outliers(&mut self, current: &mut TrackedFrame, map: &Map) -> (usize, usize) {
        let (mut matches, mut matches_map) = (0, 0);
        for (slot, outlier) in current.slots.iter_mut().zip(current.outliers.iter_mut()) {
            let Some(point) = *slot else { continue };
            if *outlier {
                if let FramePoint::Map(id) = point {
                    self.seen_this_frame.insert(id);
                }
                *slot = None;
                *outlier = false;
            } else {
                matches += 1;
                if matches!(point, FramePoint::Map(id) if !map.is_point_bad(id)) {
                    matches_map += 1;
                }
            }
        }
        (matches, matches_map)
    }

    /// The `pose` task on the frame's current matches: sets the pose and the outlier flags and
    /// returns the inliers, or `None` when the call failed.
    fn optimize_pose(
        &mut self,
        current: &mut TrackedFrame,
        map: &Map,
        tasks: &mut TaskRunner,
    ) -> Option<usize> {
        match optimize_pose(current, map, tasks) {
            Ok(inliers) => Some(inliers),
            Err(reason) => {
                self.last_pose_failure = Some(reason);
                None
            }
        }
    }

    // ----- relocalisation -------------------------------------------------------------------

    fn relocalization(
        &mut self,
        current: &mut TrackedFrame,
        map: &Map,
        vocabulary: &Vocabulary,
        tasks: &mut TaskRunner,
    ) -> Result<bool, TrackingError> {
        current.frame.compute_bow(vocabulary);
        let Some(bow) = current.frame.bow_vector() else {
            return Ok(false);
        };
        let candidates = map.detect_relocalization_candidates(bow);
        if candidates.is_empty() {
            return Ok(false);
        }
        struct Candidate {
            keyframe: KeyFrameId,
            matches: Vec<Option<MapPointId>>,
            keypoint_of: Vec<usize>,
            ransac: PnpRansac,
            discarded: bool,
        }
        let pinhole = current.frame.camera().pinhole;
        let sigma2 = &current.frame.scale().level_sigma2;
        let mut active = Vec::new();
        for keyframe in candidates {
            if map.keyframe(keyframe).is_err() {
                continue;
            }
            let matches = search_by_bow_keyframe(map, keyframe, &current.frame, 0.75)?;
            if matches.iter().flatten().count() < 15 {
                continue;
            }
            let mut correspondences = Vec::new();
            let mut keypoint_of = Vec::new();
            for (i, m) in matches.iter().enumerate() {
                let Some(mp) = m.and_then(|id| map.map_point(id).ok()) else {
                    continue;
                };
                let kp = &current.frame.undistorted_keypoints()[i];
                correspondences.push(PnpCorrespondence {
                    point_world: mp.position,
                    pixel: Vector2::new(f64::from(kp.x), f64::from(kp.y)),
                    sigma2: f64::from(sigma2[usize::from(kp.octave)]),
                });
                keypoint_of.push(i);
            }
            let ransac = PnpRansac::new(&pinhole, &correspondences, &PnpRansacParams::default())?;
            active.push(Candidate {
                keyframe,
                matches,
                keypoint_of,
                ransac,
                discarded: false,
            });
        }
        let mut remaining = active.len();
        let mut matched = false;
        while remaining > 0 && !matched {
            for candidate in active.iter_mut() {
                if candidate.discarded {
                    continue;
                }
                let result = candidate.ransac.iterate(5, &mut self.rng);
                if result.no_more {
                    candidate.discarded = true;
                    remaining -= 1;
                }
                let Some(pose) = result.pose else { continue };
                current.frame.set_pose(pose);
                current.clear_slots();
                let mut found = BTreeSet::new();
                for (j, inlier) in result.inliers.iter().enumerate() {
                    if !inlier {
                        continue;
                    }
                    let i = candidate.keypoint_of[j];
                    if let Some(id) = candidate.matches[i] {
                        current.slots[i] = Some(FramePoint::Map(id));
                        found.insert(id);
                    }
                }
                let Some(mut good) = self.optimize_pose(current, map, tasks) else {
                    continue;
                };
                if good < 10 {
                    continue;
                }
                drop_outlier_slots(current);
                if good < 50 {
                    let additional = search_from_keyframe(
                        &current.frame,
                        &mut current.slots,
                        candidate.keyframe,
                        map,
                        &found,
                        10.0,
                        100,
                    )?;
                    if additional + good >= 50 {
                        good = self.optimize_pose(current, map, tasks).unwrap_or(0);
                        if good > 30 && good < 50 {
                            found = current
                                .slots
                                .iter()
                                .flatten()
                                .filter_map(FramePoint::map_point)
                                .collect();
                            let additional = search_from_keyframe(
                                &current.frame,
                                &mut current.slots,
                                candidate.keyframe,
                                map,
                                &found,
                                3.0,
                                64,
                            )?;
                            if good + additional >= 50 {
                                good = self.optimize_pose(current, map, tasks).unwrap_or(0);
                                drop_outlier_slots(current);
                            }
                        }
                    }
                }
                if good >= 50 {
                    matched = true;
                    break;
                }
            }
        }
        if matched {
            self.last_relocalisation_index = current.index;
        }
        Ok(matched)
    }

    // ----- local map ------------------------------------------------------------------------

    fn track_local_map(
        &mut self,
        current: &mut TrackedFrame,
        map: &mut Map,
        tasks: &mut TaskRunner,
    ) -> Result<bool, TrackingError> {
        self.update_local_keyframes(current, map);
        self.update_local_points(map);
        map.set_reference_map_points(self.local_points.clone());
        self.search_local_points(current, map)?;
        let Some(_) = self.optimize_pose(current, map, tasks) else {
            return Ok(false);
        };
        let mut inliers = 0;
        for (slot, outlier) in current.slots.iter_mut().zip(current.outliers.iter()) {
            let Some(point) = *slot else { continue };
            if !outlier {
                if let FramePoint::Map(id) = point {
                    if let Ok(mp) = map.map_point_mut(id) {
                        mp.increase_found(1);
                        inliers += 1;
                    }
                }
            } else if self.params.sensor == Sensor::Stereo {
                *slot = None;
            }
        }
        self.matches_inliers = inliers;
        if current.index < self.last_relocalisation_index + self.params.max_frames()
            && inliers < INLIERS_AFTER_RELOCALISATION
        {
            return Ok(false);
        }
        Ok(inliers >= INLIERS_NORMAL)
    }

    fn update_local_keyframes(&mut self, current: &mut TrackedFrame, map: &Map) {
        let mut counter: BTreeMap<KeyFrameId, usize> = BTreeMap::new();
        for slot in current.slots.iter_mut() {
            let Some(FramePoint::Map(id)) = *slot else {
                continue;
            };
            match map.map_point(id) {
                Ok(mp) => {
                    for kf in mp.observations().keys() {
                        *counter.entry(*kf).or_insert(0) += 1;
                    }
                }
                Err(_) => *slot = None,
            }
        }
        if counter.is_empty() {
            return;
        }
        let mut marked = BTreeSet::new();
        let mut local = Vec::with_capacity(3 * counter.len());
        let (mut max, mut best) = (0, None);
        for (kf, count) in counter {
            if map.keyframe(kf).is_err() {
                continue;
            }
            if count > max {
                max = count;
                best = Some(kf);
            }
            local.push(kf);
            marked.insert(kf);
        }
        let first_ring = local.len();
        'extend: for i in 0..first_ring {
            if local.len() > 80 {
                break;
            }
            let Ok(kf) = map.keyframe(local[i]) else {
                continue;
            };
            for neighbour in kf.best_covisibles(10) {
                if map.keyframe(neighbour).is_ok() && marked.insert(neighbour) {
                    local.push(neighbour);
                    break;
                }
            }
            for child in kf.children() {
                if map.keyframe(*child).is_ok() && marked.insert(*child) {
                    local.push(*child);
                    break;
                }
            }
            if let Some(parent) = kf.parent() {
                if map.keyframe(parent).is_ok() && marked.insert(parent) {
                    local.push(parent);
                    break 'extend;
                }
            }
        }
        if let Some(best) = best {
            self.reference_keyframe = Some(best);
            current.reference = Some(best);
        }
        self.local_keyframes = local;
    }

    fn update_local_points(&mut self, map: &Map) {
        let mut marked = BTreeSet::new();
        self.local_points.clear();
        for kf in &self.local_keyframes {
            let Ok(kf) = map.keyframe(*kf) else { continue };
            for id in kf.map_point_matches().iter().flatten() {
                if !map.is_point_bad(*id) && marked.insert(*id) {
                    self.local_points.push(*id);
                }
            }
        }
    }

    fn search_local_points(
        &mut self,
        current: &mut TrackedFrame,
        map: &mut Map,
    ) -> Result<(), TrackingError> {
        for slot in current.slots.iter_mut() {
            let Some(FramePoint::Map(id)) = *slot else {
                continue;
            };
            match map.map_point_mut(id) {
                Ok(mp) => {
                    mp.increase_visible(1);
                    self.seen_this_frame.insert(id);
                }
                Err(_) => *slot = None,
            }
        }
        let mut visible = Vec::new();
        for id in &self.local_points {
            if self.seen_this_frame.contains(id) {
                continue;
            }
            let Ok(mp) = map.map_point(*id) else { continue };
            let projection = current.frame.project_in_frustum(
                &mp.position,
                mp.min_distance,
                mp.max_distance,
                &mp.normal,
                TRACKING_VIEW_COS_LIMIT,
            );
            if let Some(projection) = projection {
                visible.push(VisiblePoint {
                    id: *id,
                    projection,
                });
            }
        }
        for point in &visible {
            map.map_point_mut(point.id)?.increase_visible(1);
        }
        if visible.is_empty() {
            return Ok(());
        }
        let mut th = 1.0;
        if self.params.sensor == Sensor::RgbD {
            th = 3.0;
        }
        if current.index < self.last_relocalisation_index + 2 {
            th = 5.0;
        }
        search_local_points(&current.frame, &mut current.slots, &visible, map, th, 0.8)?;
        Ok(())
    }

    // ----- keyframes ------------------------------------------------------------------------

    fn need_new_keyframe(&self, current: &TrackedFrame, map: &Map, mapping: MappingStatus) -> bool {
        let keyframes = map.keyframe_count();
        let max_frames = self.params.max_frames();
        if current.index < self.last_relocalisation_index + max_frames
            && keyframes as u64 > max_frames
        {
            return false;
        }
        let min_observations = if keyframes <= 2 { 2 } else { 3 };
        let reference_matches = self
            .reference_keyframe
            .and_then(|kf| tracked_map_points(map, kf, min_observations).ok())
            .unwrap_or(0);
        let idle = mapping.accepts_keyframes;
        let monocular = self.params.monocular();
        let (mut tracked_close, mut non_tracked_close) = (0usize, 0usize);
        if !monocular {
            for (i, depth) in current.frame.depth().iter().enumerate() {
                let depth = f64::from(*depth);
                if depth > 0.0 && depth < self.params.th_depth {
                    if current.slots[i].is_some() && !current.outliers[i] {
                        tracked_close += 1;
                    } else {
                        non_tracked_close += 1;
                    }
                }
            }
        }
        let need_close = tracked_close < 100 && non_tracked_close > 70;
        let mut th_ref_ratio = 0.75;
        if keyframes < 2 {
            th_ref_ratio = 0.4;
        }
        if monocular {
            th_ref_ratio = 0.9;
        }
        let inliers = self.matches_inliers as f64;
        let reference = reference_matches as f64;
        let c1a = current.index >= self.last_keyframe_index + max_frames;
        let c1b = current.index >= self.last_keyframe_index && idle;
        let c1c = !monocular && (inliers < reference * 0.25 || need_close);
        let c2 = (inliers < reference * th_ref_ratio || need_close) && inliers > 15.0;
        if (c1a || c1b || c1c) && c2 {
            if idle {
                true
            } else {
                !monocular && mapping.queued_keyframes < 3
            }
        } else {
            false
        }
    }

    fn create_new_keyframe(
        &mut self,
        current: &mut TrackedFrame,
        map: &mut Map,
        vocabulary: &Vocabulary,
    ) -> Result<NewKeyFrame, TrackingError> {
        current.frame.compute_bow(vocabulary);
        let keyframe = map.add_keyframe(keyframe_data(&current.frame)?)?;
        for i in 0..current.slots.len() {
            if let Some(FramePoint::Map(id)) = current.slots[i] {
                if !map.is_point_bad(id) {
                    map.add_observation(id, keyframe, i)?;
                }
            }
        }
        self.reference_keyframe = Some(keyframe);
        current.reference = Some(keyframe);
        let mut created = Vec::new();
        if !self.params.monocular() {
            let by_depth = current.frame.keypoints_by_depth();
            let mut points = 0;
            for (depth, i) in by_depth {
                let has_point =
                    matches!(current.slots[i], Some(FramePoint::Map(id)) if !map.is_point_bad(id));
                if !has_point {
                    if let Some(position) = current.frame.unproject_stereo(i) {
                        let id = new_point(map, position, keyframe, i)?;
                        current.slots[i] = Some(FramePoint::Map(id));
                        current.outliers[i] = false;
                        created.push(id);
                    }
                }
                points += 1;
                if f64::from(depth) > self.params.th_depth && points > CLOSE_POINTS_PER_KEYFRAME {
                    break;
                }
            }
        }
        self.last_keyframe_index = current.index;
        self.last_keyframe = Some(keyframe);
        Ok(NewKeyFrame {
            id: keyframe,
            points_created_by_tracking: created,
        })
    }
}

/// Slots flagged as outliers become empty.
fn drop_outlier_slots(current: &mut TrackedFrame) {
    for (slot, outlier) in current.slots.iter_mut().zip(current.outliers.iter()) {
        if *outlier {
            *slot = None;
        }
    }
}

/// A new map point at `position` seen by keypoint `index` of `keyframe`, with its descriptor,
/// normal and depth range.
fn new_point(
    map: &mut Map,
    position: Vector3<f64>,
    keyframe: KeyFrameId,
    index: usize,
) -> Result<MapPointId, MapError> {
    let id = map.add_map_point(position, keyframe)?;
    map.add_observation(id, keyframe, index)?;
    map.compute_distinctive_descriptor(id)?;
    map.update_normal_and_depth(id)?;
    Ok(id)
}

/// The `pose` task on the frame's matches (ORB-SLAM2's `PoseOptimization`): sets the frame's
/// pose and outlier flags; returns the inliers, or why the call failed.
fn optimize_pose(
    current: &mut TrackedFrame,
    map: &Map,
    tasks: &mut TaskRunner,
) -> Result<usize, String> {
    let frame = &current.frame;
    let pose = *frame.pose().ok_or("the frame has no initial pose")?;
    let pinhole = &frame.camera().pinhole;
    let mut points = Vec::new();
    let mut observations = Vec::new();
    let mut slot_of = Vec::new();
    for (i, slot) in current.slots.iter().enumerate() {
        let Some((position, _)) = slot.and_then(|p| p.position_and_descriptor(map)) else {
            continue;
        };
        let kp = &frame.undistorted_keypoints()[i];
        let u_right = f64::from(frame.u_right()[i]);
        observations.push(FrameObservation {
            point: points.len(),
            u: f64::from(kp.x),
            v: f64::from(kp.y),
            octave: usize::from(kp.octave),
            u_right: (u_right >= 0.0).then_some(u_right),
        });
        points.push([position.x, position.y, position.z]);
        slot_of.push(i);
    }
    let input = PoseInput {
        camera: BaCamera {
            fx: pinhole.fx,
            fy: pinhole.fy,
            cx: pinhole.cx,
            cy: pinhole.cy,
            bf: frame.camera().bf,
        },
        inv_sigma2: frame
            .scale()
            .inv_level_sigma2
            .iter()
            .map(|s| f64::from(*s))
            .collect(),
        pose: pose.to_storage(),
        points,
        observations,
    };
    let (output, _) = tasks
        .run::<PoseTask>(&input, &TaskControl::default())
        .map_err(|e| e.to_string())?;
    if output.outliers.len() != slot_of.len() || !output.pose.iter().all(|c| c.is_finite()) {
        return Err(format!(
            "pose task returned an unusable result ({} outlier flags for {} observations, pose {:?})",
            output.outliers.len(),
            slot_of.len(),
            output.pose
        ));
    }
    let new_pose = SE3::try_from_storage(&output.pose).map_err(|e| e.to_string())?;
    current.frame.set_pose(new_pose);
    current.outliers.iter_mut().for_each(|o| *o = false);
    for (k, i) in slot_of.iter().enumerate() {
        current.outliers[*i] = output.outliers[k];
    }
    Ok(output.inliers)
}

/// The keyframe data of a frame with a pose and BoW vectors.
pub(crate) fn keyframe_data(frame: &Frame) -> Result<KeyFrameData, TrackingError> {
    let bad = |reason: &str| TrackingError::BadFrame {
        frame: frame.id(),
        reason: reason.to_string(),
    };
    let pose = *frame.pose().ok_or_else(|| bad("no pose for a keyframe"))?;
    let bow = frame
        .bow_vector()
        .cloned()
        .ok_or_else(|| bad("no bag-of-words vector for a keyframe"))?;
    let features = frame
        .feature_vector()
        .cloned()
        .ok_or_else(|| bad("no feature vector for a keyframe"))?;
    let pinhole = &frame.camera().pinhole;
    let bounds = frame.bounds();
    let scale = frame.scale();
    let to_f64 = |v: &[f32]| v.iter().map(|x| f64::from(*x)).collect::<Vec<f64>>();
    Ok(KeyFrameData {
        frame_id: frame.id(),
        timestamp: frame.timestamp(),
        pose,
        keypoints: frame.undistorted_keypoints().to_vec(),
        u_right: to_f64(frame.u_right()),
        depth: to_f64(frame.depth()),
        descriptors: frame.descriptors().to_vec(),
        bow,
        features,
        camera: KeyFrameCamera {
            fx: pinhole.fx,
            fy: pinhole.fy,
            cx: pinhole.cx,
            cy: pinhole.cy,
            bf: frame.camera().bf,
            min_x: f64::from(bounds.min_x),
            max_x: f64::from(bounds.max_x),
            min_y: f64::from(bounds.min_y),
            max_y: f64::from(bounds.max_y),
        },
        pyramid: ScalePyramid {
            scale_factors: to_f64(&scale.scale_factors),
            level_sigma2: to_f64(&scale.level_sigma2),
            inv_level_sigma2: to_f64(&scale.inv_level_sigma2),
            log_scale_factor: f64::from(scale.log_scale_factor),
        },
    })
}

/// `KeyFrame::TrackedMapPoints(minObs)`: the keyframe's map points with at least
/// `min_observations` observations (ORB-SLAM2 counting; all when 0).
pub fn tracked_map_points(
    map: &Map,
    keyframe: KeyFrameId,
    min_observations: usize,
) -> Result<usize, MapError> {
    let kf = map.keyframe(keyframe)?;
    Ok(kf
        .map_point_matches()
        .iter()
        .flatten()
        .filter(|id| {
            map.map_point(**id)
                .is_ok_and(|mp| mp.observation_count() >= min_observations)
        })
        .count())
}

/// `KeyFrame::ComputeSceneMedianDepth(q)`: the depth of the keyframe's points at rank
/// `(n − 1) / q` in ascending order; `None` without points.
pub fn scene_median_depth(
    map: &Map,
    keyframe: KeyFrameId,
    q: usize,
) -> Result<Option<f64>, MapError> {
    let kf = map.keyframe(keyframe)?;
    let pose = *kf.pose();
    let mut depths: Vec<f64> = kf
        .map_point_matches()
        .iter()
        .flatten()
        .filter_map(|id| map.map_point(*id).ok())
        .map(|mp| pose.transform_point(&mp.position).z)
        .collect();
    if depths.is_empty() {
        return Ok(None);
    }
    depths.sort_by(f64::total_cmp);
    Ok(Some(depths[(depths.len() - 1) / q.max(1)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problems::task::{TaskConfigs, TaskKind};
    use crate::slam::projection_search::test_frames::{extractor, rgbd_frame, PLANE_DEPTH};

    fn vocabulary() -> Vocabulary {
        crate::slam::vocabularies::VocabularySource::Builtin("synthetic")
            .load()
            .expect("the built-in vocabulary loads")
            .vocabulary
    }

    fn rgbd_params() -> TrackingParams {
        TrackingParams {
            sensor: Sensor::RgbD,
            th_depth: 40.0 * 40.0 / 500.0,
            fps: 30.0,
            seed: 1,
            two_view: TwoViewOptions::default(),
            visual_odometry_points: false,
            options: TrackingOptions::default(),
        }
    }

    #[test]
    fn params_from_the_tum1_settings() {
        let settings = Settings::preset("TUM1").expect("TUM1 preset");
        let params = TrackingParams::from_settings(&settings, Sensor::RgbD, 5);
        let calibration = &settings.calibration;
        let expected = calibration.bf.expect("TUM1 has bf")
            * settings.th_depth.expect("TUM1 has ThDepth")
            / calibration.fx;
        assert!((params.th_depth - expected).abs() < 1e-12);
        assert!(
            params.th_depth > 2.0 && params.th_depth < 4.0,
            "{}",
            params.th_depth
        );
        assert_eq!(params.fps, 30.0);
        assert_eq!(params.seed, 5);
        assert!(!params.visual_odometry_points);
        assert_eq!(params.max_frames(), 30);
    }

    #[test]
    fn tracking_state_serialises_kebab_case() {
        let text = serde_json::to_string(&[
            TrackingState::NotInitialized,
            TrackingState::Ok,
            TrackingState::Lost,
        ])
        .expect("serialises");
        assert_eq!(text, r#"["not-initialized","ok","lost"]"#);
    }

    #[test]
    fn stereo_initialisation_needs_more_than_500_keypoints() {
        let vocabulary = vocabulary();
        let mut tracking = Tracking::new(rgbd_params());
        assert!(!tracking.wants_init_extractor());
        let mut map = Map::new();
        let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
        let few = rgbd_frame(0, 0, &mut extractor(400));
        assert!(few.len() <= STEREO_INIT_MIN_KEYPOINTS);
        let outcome = tracking
            .track(
                few,
                &mut map,
                &vocabulary,
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        assert_eq!(outcome.state, TrackingState::NotInitialized);
        assert!(outcome.new_keyframe.is_none());
        assert_eq!(map.keyframe_count(), 0);
    }

    #[test]
    fn rgbd_initialisation_then_tracking_a_moved_camera() {
        let vocabulary = vocabulary();
        let mut ex = extractor(1000);
        let mut tracking = Tracking::new(rgbd_params());
        let mut map = Map::new();
        let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
        let first = rgbd_frame(0, 0, &mut ex);
        let with_depth = first.depth_count();
        let with_right = (0..first.len())
            .filter(|i| first.depth()[*i] > 0.0 && first.u_right()[*i] >= 0.0)
            .count();
        let outcome = tracking
            .track(
                first,
                &mut map,
                &vocabulary,
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        assert_eq!(outcome.state, TrackingState::Ok);
        assert_eq!(outcome.pose_cw, Some(SE3::identity()));
        let keyframe = outcome.new_keyframe.expect("initial keyframe handed over");
        assert_eq!(keyframe.points_created_by_tracking.len(), with_depth);
        assert_eq!(map.map_point_count(), with_depth);
        assert_eq!(outcome.reference_keyframe, Some(keyframe.id));
        let median = scene_median_depth(&map, keyframe.id, 2)
            .expect("keyframe")
            .expect("points");
        assert!((median - f64::from(PLANE_DEPTH)).abs() < 1e-6);
        // RGB-D observations count twice (ORB-SLAM2's `Observations()`), unless the virtual
        // right coordinate falls left of the image (then the observation is monocular).
        assert_eq!(
            tracked_map_points(&map, keyframe.id, 1).expect("kf"),
            with_depth
        );
        assert_eq!(
            tracked_map_points(&map, keyframe.id, 2).expect("kf"),
            with_right
        );
        assert_eq!(tracked_map_points(&map, keyframe.id, 3).expect("kf"), 0);
        for id in &keyframe.points_created_by_tracking {
            let mp = map.map_point(*id).expect("point");
            assert!((mp.normal.norm() - 1.0).abs() < 1e-9, "normal set");
            assert_eq!(mp.observations().len(), 1);
        }

        // The camera moves along x so that the plane shifts by 4 then 8 pixels.
        for (index, shift) in [(1u64, 4i64), (2, 8)] {
            let frame = rgbd_frame(index, shift, &mut ex);
            let outcome = tracking
                .track(
                    frame,
                    &mut map,
                    &vocabulary,
                    &mut tasks,
                    MappingStatus::idle(),
                )
                .expect("tracking runs");
            assert_eq!(outcome.state, TrackingState::Ok, "frame {index}");
            let expected_x = shift as f64 * f64::from(PLANE_DEPTH) / 500.0;
            let centre = outcome.pose_cw.expect("pose").inverse().translation();
            assert!(
                (centre.x - expected_x).abs() < 2e-3,
                "frame {index}: {centre:?}"
            );
            assert!(centre.y.abs() < 2e-3 && centre.z.abs() < 5e-3, "{centre:?}");
            assert!(outcome.tracked_points >= INLIERS_AFTER_RELOCALISATION);
            let relative = outcome.relative_pose.expect("relative pose");
            let reference = map
                .keyframe(outcome.reference_keyframe.expect("reference"))
                .expect("reference keyframe");
            let recomposed = relative * *reference.pose();
            assert!(
                (recomposed.translation() - outcome.pose_cw.expect("pose").translation()).norm()
                    < 1e-9
            );
        }
        assert!(tasks
            .calls()
            .iter()
            .all(|c| c.report.task == TaskKind::Pose));
        assert!(tasks.calls().len() >= 4, "two pose calls per tracked frame");
    }

    #[test]
    fn reset_forgets_the_map_state() {
        let vocabulary = vocabulary();
        let mut tracking = Tracking::new(rgbd_params());
        let mut map = Map::new();
        let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
        let frame = rgbd_frame(0, 0, &mut extractor(1000));
        tracking
            .track(
                frame,
                &mut map,
                &vocabulary,
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        assert_eq!(tracking.state(), TrackingState::Ok);
        assert!(tracking.reference_keyframe().is_some());
        tracking.reset();
        assert_eq!(tracking.state(), TrackingState::NotInitialized);
        assert!(tracking.reference_keyframe().is_none());
        assert!(tracking.local_keyframes().is_empty());
    }
}
