//! ORB-SLAM2's `LocalMapping`, one keyframe at a time: `ProcessNewKeyFrame`,
//! `MapPointCulling`, `CreateNewMapPoints`, `SearchInNeighbors`, `LocalBundleAdjustment`
//! (through [`TaskRunner::run`] with [`LocalBaTask`], fed by [`Map::local_ba_input`] and
//! written back by [`Map::apply_local_ba_output`]) and `KeyFrameCulling`.
//!
//! Hand-over from tracking (see [`NewKeyFrame`]): the keyframe is already in the map and every
//! tracked map point already has its observation; local mapping refreshes those points'
//! normal, depth range and distinctive descriptor, puts the points tracking created with the
//! keyframe on the recently-added list, updates the covisibility links and adds the keyframe
//! (and any older keyframe not indexed yet, e.g. the first keyframe of a monocular
//! initialisation, which tracking does not hand over) to the keyframe database.
//!
//! The threading of ORB-SLAM2 (queue, `CheckNewKeyFrames` short-cuts, stop requests) belongs to
//! the system; the abort flag of the local BA comes in through [`TaskControl`].

use std::collections::BTreeSet;
use std::time::Instant;

use nalgebra::{Matrix3, Vector2, Vector3};
use thiserror::Error;

use crate::dataset::{Sensor, Settings};
use crate::problems::local_ba::LocalBaTask;
use crate::problems::task::{TaskControl, TaskReport};
use crate::slam::frame::FrameCamera;
use crate::slam::keyframe::{KeyFrame, KeyFrameId, NewKeyFrame};
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::MapPointId;
use crate::slam::mapping_search::{
    fundamental_between, fuse, search_for_triangulation, TriangulationSearchOptions, CHI2_MONO,
    CHI2_STEREO, FUSE_RADIUS,
};
use crate::slam::optimizer::{CallSite, TaskCallError, TaskRunner};
use crate::slam::triangulation::{projection_matrix, triangulate};

#[cfg(test)]
#[path = "local_mapping_tests.rs"]
mod tests;

/// Recently added points with a found/visible ratio below this are culled.
pub const MIN_FOUND_RATIO: f64 = 0.25;
/// Cosine of the smallest parallax for a monocular triangulation (≈ 1.15°).
pub const MAX_PARALLAX_COSINE: f64 = 0.9998;
/// Smallest baseline / median-depth ratio of a monocular keyframe pair.
pub const MIN_BASELINE_DEPTH_RATIO: f64 = 0.01;
/// A keyframe is redundant when more than this fraction of its points is seen elsewhere.
pub const REDUNDANT_FRACTION: f64 = 0.9;
/// Observations elsewhere (at the same or a finer scale) that make a point redundant.
pub const REDUNDANT_OBSERVATIONS: usize = 3;

/// Errors of local mapping.
#[derive(Debug, Error)]
pub enum LocalMappingError {
    /// A map operation failed (unknown keyframe or point, inconsistent BA output).
    #[error("local mapping: {0}")]
    Map(#[from] MapError),
    /// The local BA call failed.
    #[error("local mapping: {0}")]
    Task(#[from] TaskCallError),
}

/// Parameters of local mapping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalMappingParams {
    /// The sensor; monocular changes the neighbour counts, culling and baseline checks.
    pub sensor: Sensor,
    /// Close/far depth threshold in metres (ORB-SLAM2's `mThDepth`); keyframe culling of
    /// stereo / RGB-D maps only counts the close points.
    pub th_depth: f64,
}

impl LocalMappingParams {
    /// Parameters for `sensor` with no close/far threshold (every point with depth is close).
    pub fn new(sensor: Sensor) -> Self {
        LocalMappingParams {
            sensor,
            th_depth: f64::INFINITY,
        }
    }

    /// Parameters for `sensor` with the settings' `ThDepth` (`bf · ThDepth / fx` metres).
    pub fn from_settings(settings: &Settings, sensor: Sensor) -> Self {
        let th_depth = FrameCamera::from_settings(settings).th_depth_metres();
        LocalMappingParams {
            sensor,
            th_depth: if th_depth > 0.0 {
                th_depth
            } else {
                f64::INFINITY
            },
        }
    }

    fn monocular(&self) -> bool {
        self.sensor == Sensor::Monocular
    }
}

/// What processing one keyframe did.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct MappingReport {
    /// Map points triangulated by `CreateNewMapPoints`.
    pub new_points: usize,
    /// Recently added points erased by `MapPointCulling`.
    pub culled_points: usize,
    /// Matches of `Fuse` in `SearchInNeighbors` (new observations and merged duplicates).
    pub fused_points: usize,
    /// Keyframes erased by `KeyFrameCulling`.
    pub culled_keyframes: Vec<KeyFrameId>,
    /// The local BA's report, when it ran (the map had more than 2 keyframes).
    pub local_ba: Option<TaskReport>,
    /// Wall time of the whole processing, seconds.
    pub time_s: f64,
    /// Wall time of each step, seconds.
    pub stages: MappingStageTimes,
}

/// Wall time of each local-mapping step for one keyframe, seconds (0 for a skipped step).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct MappingStageTimes {
    /// `ProcessNewKeyFrame` (point updates, connections, database).
    pub process_new_keyframe_s: f64,
    /// `MapPointCulling`.
    pub map_point_culling_s: f64,
    /// `CreateNewMapPoints`.
    pub create_new_map_points_s: f64,
    /// `SearchInNeighbors`.
    pub search_in_neighbors_s: f64,
    /// The local BA: export, task call and write-back.
    pub local_ba_s: f64,
    /// `KeyFrameCulling`.
    pub keyframe_culling_s: f64,
}

/// ORB-SLAM2's local mapping (its state is the recently-added point list).
#[derive(Clone, Debug)]
pub struct LocalMapping {
    params: LocalMappingParams,
    recent_points: Vec<MapPointId>,
}

impl LocalMapping {
    /// Local mapping with `params` and an empty recently-added list.
    pub fn new(params: LocalMappingParams) -> Self {
        LocalMapping {
            params,
            recent_points: Vec::new(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &LocalMappingParams {
        &self.params
    }

    /// The recently added map points still under probation (`mlpRecentAddedMapPoints`).
    pub fn recent_points(&self) -> &[MapPointId] {
        &self.recent_points
    }

    /// ProcessNewKeyFrame, MapPointCulling, CreateNewMapPoints, SearchInNeighbors,
    /// LocalBundleAdjustment (via [`LocalBaTask`], `control` carries the abort flag; only when
    /// the map has more than 2 keyframes), KeyFrameCulling — for one keyframe. The task call
    /// is logged with the runner's current frame index and this keyframe.
    pub fn process_keyframe(
        &mut self,
        map: &mut Map,
        keyframe: &NewKeyFrame,
        tasks: &mut TaskRunner,
        control: &TaskControl,
    ) -> Result<MappingReport, LocalMappingError> {
        self.process_keyframe_with_queue(map, keyframe, tasks, control, 0)
    }

    /// [`LocalMapping::process_keyframe`] knowing that `queued_keyframes` more keyframes wait
    /// (concurrent mode): as ORB-SLAM2's `CheckNewKeyFrames` short-cuts, with a non-empty queue
    /// `CreateNewMapPoints` stops after the first neighbour and `SearchInNeighbors`, the local
    /// BA and `KeyFrameCulling` are skipped.
    pub fn process_keyframe_with_queue(
        &mut self,
        map: &mut Map,
        keyframe: &NewKeyFrame,
        tasks: &mut TaskRunner,
        control: &TaskControl,
        queued_keyframes: usize,
    ) -> Result<MappingReport, LocalMappingError> {
        let start = Instant::now();
        let current = keyframe.id;
        let queue_empty = queued_keyframes == 0;
        let mut report = MappingReport::default();
        let mut lap = Instant::now();
        let mut split = || {
            let seconds = lap.elapsed().as_secs_f64();
            lap = Instant::now();
            seconds
        };
        self.process_new_keyframe(map, keyframe)?;
        report.stages.process_new_keyframe_s = split();
        report.culled_points = self.map_point_culling(map, current)?;
        report.stages.map_point_culling_s = split();
        report.new_points = self.create_new_map_points(map, current, !queue_empty)?;
        report.stages.create_new_map_points_s = split();
        if !queue_empty {
            report.time_s = start.elapsed().as_secs_f64();
            return Ok(report);
        }
        report.fused_points = self.search_in_neighbors(map, current)?;
        report.stages.search_in_neighbors_s = split();
        if map.keyframe_count() > 2 {
            let previous_site = tasks.site();
            tasks.set_site(CallSite {
                frame_index: previous_site.frame_index,
                keyframe: Some(current.0),
            });
            let result = local_bundle_adjustment(map, current, tasks, control);
            tasks.set_site(previous_site);
            report.local_ba = Some(result?);
        }
        report.stages.local_ba_s = split();
        report.culled_keyframes = self.keyframe_culling(map, current)?;
        report.stages.keyframe_culling_s = split();
        report.time_s = start.elapsed().as_secs_f64();
        Ok(report)
    }

    /// Forgets the recently-added list (the map is reset by its owner).
    pub fn reset(&mut self) {
        self.recent_points.clear();
    }

    /// `ProcessNewKeyFrame` under the hand-over rule.
    fn process_new_keyframe(
        &mut self,
        map: &mut Map,
        keyframe: &NewKeyFrame,
    ) -> Result<(), LocalMappingError> {
        let current = keyframe.id;
        let matches: Vec<(usize, MapPointId)> = map
            .keyframe(current)?
            .map_point_matches()
            .iter()
            .enumerate()
            .filter_map(|(index, p)| p.map(|p| (index, p)))
            .collect();
        for (index, point) in matches {
            if map.is_point_bad(point) {
                continue;
            }
            if map.map_point(point)?.index_in(current).is_none() {
                // Tolerate a tracker that only set the keyframe side of the association.
                map.add_observation(point, current, index)?;
            }
            if map.is_point_bad(point) {
                continue;
            }
            map.update_normal_and_depth(point)?;
            map.compute_distinctive_descriptor(point)?;
        }
        let created: BTreeSet<MapPointId> = self.recent_points.iter().copied().collect();
        for point in &keyframe.points_created_by_tracking {
            if !map.is_point_bad(*point) && !created.contains(point) {
                self.recent_points.push(*point);
            }
        }
        map.update_connections(current)?;
        for id in map.keyframes_in_map() {
            if id <= current && !map.database().contains(id) {
                map.add_to_database(id)?;
            }
        }
        Ok(())
    }

    /// `MapPointCulling`: returns the number of points erased.
    fn map_point_culling(
        &mut self,
        map: &mut Map,
        current: KeyFrameId,
    ) -> Result<usize, LocalMappingError> {
        let max_observations = if self.params.monocular() { 2 } else { 3 };
        let mut culled = 0;
        let mut kept = Vec::with_capacity(self.recent_points.len());
        for point in std::mem::take(&mut self.recent_points) {
            let Ok(mp) = map.map_point(point) else {
                continue;
            };
            let age = i64::from(current.0) - i64::from(mp.first_keyframe.0);
            if mp.found_ratio() < MIN_FOUND_RATIO
                || (age >= 2 && mp.observation_count() <= max_observations)
            {
                map.erase_map_point(point)?;
                culled += 1;
            } else if age < 3 {
                kept.push(point);
            }
        }
        self.recent_points = kept;
        Ok(culled)
    }

    /// `CreateNewMapPoints` (only with the best neighbour when `first_neighbour_only`):
    /// returns the number of points created.
    fn create_new_map_points(
        &mut self,
        map: &mut Map,
        current: KeyFrameId,
        first_neighbour_only: bool,
    ) -> Result<usize, LocalMappingError> {
        let monocular = self.params.monocular();
        let mut neighbours =
            map.keyframe(current)?
                .best_covisibles(if monocular { 20 } else { 10 });
        if first_neighbour_only {
            neighbours.truncate(1);
        }
        let mut created = 0;
        for neighbour in neighbours {
            let (Ok(kf1), Ok(kf2)) = (map.keyframe(current), map.keyframe(neighbour)) else {
                continue;
            };
            let baseline = (kf2.camera_centre() - kf1.camera_centre()).norm();
            if monocular {
                let Some(median_depth) = scene_median_depth(map, kf2, 2) else {
                    continue;
                };
                if baseline / median_depth < MIN_BASELINE_DEPTH_RATIO {
                    continue;
                }
            } else if baseline < kf2.camera.bf / kf2.camera.fx {
                continue;
            }
            let Some(f12) = fundamental_between(kf1, kf2) else {
                continue;
            };
            let matches = search_for_triangulation(
                map,
                current,
                neighbour,
                &f12,
                &TriangulationSearchOptions {
                    only_stereo: false,
                    check_orientation: false,
                },
            )?;
            let mut new_points = Vec::new();
            for m in matches {
                if let Some(position) = triangulate_match(kf1, kf2, m.index1, m.index2) {
                    new_points.push((position, m.index1, m.index2));
                }
            }
            for (position, index1, index2) in new_points {
                let point = map.add_map_point(position, current)?;
                map.add_observation(point, current, index1)?;
                map.add_observation(point, neighbour, index2)?;
                map.compute_distinctive_descriptor(point)?;
                map.update_normal_and_depth(point)?;
                self.recent_points.push(point);
                created += 1;
            }
        }
        Ok(created)
    }

    /// `SearchInNeighbors`: returns the number of `Fuse` matches.
    fn search_in_neighbors(
        &mut self,
        map: &mut Map,
        current: KeyFrameId,
    ) -> Result<usize, LocalMappingError> {
        let nn = if self.params.monocular() { 20 } else { 10 };
        let mut targets: Vec<KeyFrameId> = Vec::new();
        let mut seen: BTreeSet<KeyFrameId> = BTreeSet::from([current]);
        for neighbour in map.keyframe(current)?.best_covisibles(nn) {
            let Ok(kf) = map.keyframe(neighbour) else {
                continue;
            };
            if seen.insert(neighbour) {
                targets.push(neighbour);
            }
            for second in kf.best_covisibles(5) {
                if map.keyframe(second).is_ok() && seen.insert(second) {
                    targets.push(second);
                }
            }
        }
        let mut fused = 0;
        let own_points: Vec<Option<MapPointId>> =
            map.keyframe(current)?.map_point_matches().to_vec();
        for target in &targets {
            if map.keyframe(*target).is_ok() {
                fused += fuse(map, *target, &own_points, FUSE_RADIUS)?;
            }
        }
        let mut candidates: Vec<Option<MapPointId>> = Vec::new();
        let mut candidate_set = BTreeSet::new();
        for target in &targets {
            let Ok(kf) = map.keyframe(*target) else {
                continue;
            };
            for point in kf.map_point_matches().iter().flatten() {
                if !map.is_point_bad(*point) && candidate_set.insert(*point) {
                    candidates.push(Some(*point));
                }
            }
        }
        fused += fuse(map, current, &candidates, FUSE_RADIUS)?;
        let points: Vec<MapPointId> = map
            .keyframe(current)?
            .map_point_matches()
            .iter()
            .flatten()
            .copied()
            .collect();
        for point in points {
            if !map.is_point_bad(point) {
                map.compute_distinctive_descriptor(point)?;
                map.update_normal_and_depth(point)?;
            }
        }
        map.update_connections(current)?;
        Ok(fused)
    }

    /// `KeyFrameCulling`: erases the covisible keyframes (never id 0) of which more than 90 %
    /// of the (close, for stereo / RGB-D) points are seen by at least 3 other keyframes at the
    /// same or a finer scale (octave ≤ own + 1). Returns the erased keyframes.
    fn keyframe_culling(
        &mut self,
        map: &mut Map,
        current: KeyFrameId,
    ) -> Result<Vec<KeyFrameId>, LocalMappingError> {
        let local: Vec<KeyFrameId> = map.keyframe(current)?.covisibles().collect();
        let mut culled = Vec::new();
        for id in local {
            if id.0 == 0 {
                continue;
            }
            let Ok(kf) = map.keyframe(id) else {
                continue;
            };
            if is_redundant(map, kf, &self.params) && map.set_bad_keyframe(id)? {
                culled.push(id);
            }
        }
        Ok(culled)
    }
}

/// The redundancy test of `KeyFrameCulling` for one keyframe.
fn is_redundant(map: &Map, kf: &KeyFrame, params: &LocalMappingParams) -> bool {
    let mut points = 0usize;
    let mut redundant = 0usize;
    for (index, point) in kf.map_point_matches().iter().enumerate() {
        let Some(Ok(mp)) = point.map(|p| map.map_point(p)) else {
            continue;
        };
        if !params.monocular() {
            let depth = kf.depth[index];
            if depth > params.th_depth || depth < 0.0 {
                continue;
            }
        }
        points += 1;
        if mp.observation_count() <= REDUNDANT_OBSERVATIONS {
            continue;
        }
        let level = usize::from(kf.keypoints[index].octave);
        let mut observations = 0;
        for (other, other_index) in mp.observations() {
            if *other == kf.id {
                continue;
            }
            let Some(other_kf) = map.keyframe_any(*other) else {
                continue;
            };
            let Some(other_kp) = other_kf.keypoints.get(*other_index) else {
                continue;
            };
            if usize::from(other_kp.octave) <= level + 1 {
                observations += 1;
                if observations >= REDUNDANT_OBSERVATIONS {
                    break;
                }
            }
        }
        if observations >= REDUNDANT_OBSERVATIONS {
            redundant += 1;
        }
    }
    redundant as f64 > REDUNDANT_FRACTION * points as f64
}

/// ORB-SLAM2's `ComputeSceneMedianDepth(q)`: the `(n−1)/q`-th smallest camera depth of the
/// keyframe's map points; `None` without points.
pub fn scene_median_depth(map: &Map, kf: &KeyFrame, q: usize) -> Option<f64> {
    let rotation = kf.pose().rotation().matrix();
    let row = rotation.row(2);
    let tz = kf.pose().translation().z;
    let mut depths: Vec<f64> = kf
        .map_point_matches()
        .iter()
        .flatten()
        .filter_map(|p| map.map_point(*p).ok())
        .map(|mp| row.dot(&mp.position.transpose()) + tz)
        .collect();
    if depths.is_empty() {
        return None;
    }
    depths.sort_by(f64::total_cmp);
    Some(depths[(depths.len() - 1) / q.max(1)])
}

/// The world point of keypoint `index` of `kf` from its depth (`KeyFrame::UnprojectStereo`,
/// on the undistorted keypoint); `None` without depth.
pub fn unproject_stereo(kf: &KeyFrame, index: usize) -> Option<Vector3<f64>> {
    let z = *kf.depth.get(index)?;
    if z <= 0.0 {
        return None;
    }
    let kp = kf.keypoints.get(index)?;
    let x = (f64::from(kp.x) - kf.camera.cx) * z / kf.camera.fx;
    let y = (f64::from(kp.y) - kf.camera.cy) * z / kf.camera.fy;
    Some(kf.pose_inverse().transform_point(&Vector3::new(x, y, z)))
}

/// The triangulation of one `SearchForTriangulation` match as `CreateNewMapPoints` does it:
/// DLT when the rays' parallax beats the stereo parallax (and, without stereo, exceeds
/// ≈ 1.15°), else the stereo unprojection of the keyframe with the larger stereo parallax;
/// then positive depth in both, reprojection χ² (5.991 mono / 7.8 stereo) in both and scale
/// consistency (distance ratio within `1.5 · scale factor` of the octave ratio).
pub fn triangulate_match(
    kf1: &KeyFrame,
    kf2: &KeyFrame,
    index1: usize,
    index2: usize,
) -> Option<Vector3<f64>> {
    let kp1 = kf1.keypoints.get(index1)?;
    let kp2 = kf2.keypoints.get(index2)?;
    let u_right1 = *kf1.u_right.get(index1)?;
    let u_right2 = *kf2.u_right.get(index2)?;
    let stereo1 = u_right1 >= 0.0;
    let stereo2 = u_right2 >= 0.0;
    let normalised = |kf: &KeyFrame, x: f32, y: f32| {
        Vector3::new(
            (f64::from(x) - kf.camera.cx) / kf.camera.fx,
            (f64::from(y) - kf.camera.cy) / kf.camera.fy,
            1.0,
        )
    };
    let xn1 = normalised(kf1, kp1.x, kp1.y);
    let xn2 = normalised(kf2, kp2.x, kp2.y);
    let rotation1 = kf1.pose().rotation().matrix();
    let rotation2 = kf2.pose().rotation().matrix();
    let ray1 = rotation1.transpose() * xn1;
    let ray2 = rotation2.transpose() * xn2;
    let cos_rays = ray1.dot(&ray2) / (ray1.norm() * ray2.norm());

    let stereo_cosine = |kf: &KeyFrame, index: usize| {
        let baseline = kf.camera.bf / kf.camera.fx;
        (2.0 * (baseline / 2.0).atan2(kf.depth[index])).cos()
    };
    let mut cos_stereo1 = cos_rays + 1.0;
    let mut cos_stereo2 = cos_rays + 1.0;
    if stereo1 {
        cos_stereo1 = stereo_cosine(kf1, index1);
    } else if stereo2 {
        cos_stereo2 = stereo_cosine(kf2, index2);
    }
    let cos_stereo = cos_stereo1.min(cos_stereo2);

    let position = if cos_rays < cos_stereo
        && cos_rays > 0.0
        && (stereo1 || stereo2 || cos_rays < MAX_PARALLAX_COSINE)
    {
        let identity = Matrix3::identity();
        let p1 = projection_matrix(&identity, &rotation1, &kf1.pose().translation());
        let p2 = projection_matrix(&identity, &rotation2, &kf2.pose().translation());
        triangulate(
            &Vector2::new(xn1.x, xn1.y),
            &Vector2::new(xn2.x, xn2.y),
            &p1,
            &p2,
        )?
    } else if stereo1 && cos_stereo1 < cos_stereo2 {
        unproject_stereo(kf1, index1)?
    } else if stereo2 && cos_stereo2 < cos_stereo1 {
        unproject_stereo(kf2, index2)?
    } else {
        return None;
    };

    if !reprojects(kf1, index1, &position) || !reprojects(kf2, index2, &position) {
        return None;
    }
    let distance1 = (position - kf1.camera_centre()).norm();
    let distance2 = (position - kf2.camera_centre()).norm();
    if distance1 == 0.0 || distance2 == 0.0 {
        return None;
    }
    let scale_factor = kf1.pyramid.log_scale_factor.exp();
    let ratio_factor = 1.5 * scale_factor;
    let ratio_distance = distance2 / distance1;
    let ratio_octave = kf1.pyramid.scale_factors.get(usize::from(kp1.octave))?
        / kf2.pyramid.scale_factors.get(usize::from(kp2.octave))?;
    if ratio_distance * ratio_factor < ratio_octave || ratio_distance > ratio_octave * ratio_factor
    {
        return None;
    }
    Some(position)
}

/// Positive depth and the reprojection χ² test of `CreateNewMapPoints` for one view.
fn reprojects(kf: &KeyFrame, index: usize, position: &Vector3<f64>) -> bool {
    let camera_point = kf.pose().transform_point(position);
    if camera_point.z <= 0.0 {
        return false;
    }
    let kp = &kf.keypoints[index];
    let Some(sigma2) = kf.pyramid.level_sigma2.get(usize::from(kp.octave)) else {
        return false;
    };
    let inv_z = 1.0 / camera_point.z;
    let cam = &kf.camera;
    let u = cam.fx * camera_point.x * inv_z + cam.cx;
    let v = cam.fy * camera_point.y * inv_z + cam.cy;
    let ex = u - f64::from(kp.x);
    let ey = v - f64::from(kp.y);
    let u_right = kf.u_right[index];
    if u_right >= 0.0 {
        let er = u - cam.bf * inv_z - u_right;
        ex * ex + ey * ey + er * er <= CHI2_STEREO * sigma2
    } else {
        ex * ex + ey * ey <= CHI2_MONO * sigma2
    }
}

/// The local BA around `current` through the task runner, written back into the map.
fn local_bundle_adjustment(
    map: &mut Map,
    current: KeyFrameId,
    tasks: &mut TaskRunner,
    control: &TaskControl,
) -> Result<TaskReport, LocalMappingError> {
    let (input, mapping) = map.local_ba_input(current)?;
    let (output, report) = tasks.run::<LocalBaTask>(&input, control)?;
    map.apply_local_ba_output(&mapping, &output)?;
    Ok(report)
}
