//! Tracking's matcher functions on frames, keyframes and map points (ORB-SLAM2's
//! `ORBmatcher`): `SearchByProjection` (frame ← last frame, frame ← local map points, frame ←
//! keyframe for relocalisation), `SearchByBoW` (keyframe → frame) and
//! `SearchForInitialization`, built on the generic helpers of [`crate::features::matcher`].
//!
//! A frame's association with 3-d points is a slice of [`FramePoint`] slots, one per
//! keypoint, which the tracker owns (ORB-SLAM2's `mvpMapPoints`). A slot holds either a map
//! point or a temporary visual-odometry point (ORB-SLAM2's `mlpTemporalPoints`: no observations,
//! so searches may overwrite it).
//!
//! Deliberate differences from ORB-SLAM2: points behind a camera (`z ≤ 0`) are skipped in every
//! projection search (ORB-SLAM2 only checks this in `SearchByProjection(F, LastFrame)`); erased
//! map points are skipped (ORB-SLAM2 keeps dangling pointers to bad points); the rotation
//! histogram uses the 30 bins of 12° of [`RotationHistogram`].

use std::collections::BTreeSet;

use nalgebra::{Vector2, Vector3};
use thiserror::Error;

use crate::features::matcher::{
    search_by_bow, search_in_window, BowFeatures, BowSearchOptions, FeatureSet, MatcherError,
    RotationHistogram, WindowQuery, WindowSearchOptions, TH_HIGH, TH_LOW,
};
use crate::features::{hamming_distance, Descriptor};
use crate::slam::frame::{Frame, FrustumProjection};
use crate::slam::keyframe::KeyFrameId;
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::MapPointId;

/// ORB-SLAM2's `RadiusByViewingCos`: 2.5 when the viewing cosine exceeds 0.998, else 4.0.
pub fn radius_by_viewing_cos(view_cos: f64) -> f64 {
    if view_cos > 0.998 {
        2.5
    } else {
        4.0
    }
}

/// Errors of the projection searches.
#[derive(Debug, Error, PartialEq)]
pub enum ProjectionSearchError {
    /// A frame that must have a pose has none.
    #[error("{0} has no pose")]
    NoPose(&'static str),
    /// A slot slice does not match its frame's keypoint count.
    #[error("{what}: {found} slots for {expected} keypoints")]
    SlotCount {
        /// Which slice.
        what: &'static str,
        /// Slots given.
        found: usize,
        /// Keypoints of the frame.
        expected: usize,
    },
    /// The frame has no bag-of-words vectors (call `Frame::compute_bow` first).
    #[error("the frame has no bag-of-words vectors")]
    NoBow,
    /// A map lookup failed.
    #[error(transparent)]
    Map(#[from] MapError),
    /// The generic matcher refused its input.
    #[error(transparent)]
    Matcher(#[from] MatcherError),
}

/// The 3-d point a frame keypoint is associated with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FramePoint {
    /// A map point.
    Map(MapPointId),
    /// A temporary visual-odometry point (stereo / RGB-D `UpdateLastFrame`), not in the map.
    Temporary {
        /// World position.
        position: Vector3<f64>,
        /// Descriptor of the keypoint it was made from.
        descriptor: Descriptor,
    },
}

impl FramePoint {
    /// The map point id, for a map point.
    pub fn map_point(&self) -> Option<MapPointId> {
        match self {
            FramePoint::Map(id) => Some(*id),
            FramePoint::Temporary { .. } => None,
        }
    }

    /// World position and descriptor; `None` for a map point no longer in the map.
    pub fn position_and_descriptor(&self, map: &Map) -> Option<(Vector3<f64>, Descriptor)> {
        match self {
            FramePoint::Map(id) => map.map_point(*id).ok().map(|p| (p.position, p.descriptor)),
            FramePoint::Temporary {
                position,
                descriptor,
            } => Some((*position, *descriptor)),
        }
    }
}

/// True when slot `slot` holds a map point that is still in the map (ORB-SLAM2's
/// `mvpMapPoints[i] && mvpMapPoints[i]->Observations() > 0`).
fn holds_map_point(slot: &Option<FramePoint>, map: &Map) -> bool {
    matches!(slot, Some(FramePoint::Map(id)) if !map.is_point_bad(*id))
}

fn check_slots(
    what: &'static str,
    slots: usize,
    frame: &Frame,
) -> Result<(), ProjectionSearchError> {
    if slots != frame.len() {
        return Err(ProjectionSearchError::SlotCount {
            what,
            found: slots,
            expected: frame.len(),
        });
    }
    Ok(())
}

fn in_bounds(frame: &Frame, u: f64, v: f64) -> bool {
    let b = frame.bounds();
    u >= f64::from(b.min_x)
        && u <= f64::from(b.max_x)
        && v >= f64::from(b.min_y)
        && v <= f64::from(b.max_y)
}

/// Drops the matches of `histogram` outside its dominant rotation bins (items are current-frame
/// keypoint indices); returns how many were dropped.
fn apply_rotation_check(histogram: &RotationHistogram, slots: &mut [Option<FramePoint>]) -> usize {
    let dropped = histogram.inconsistent_items();
    for &index in &dropped {
        slots[index] = None;
    }
    dropped.len()
}

/// `SearchByProjection(CurrentFrame, LastFrame, th, bMono)`: projects the last frame's
/// non-outlier points into `current` (whose pose is the motion-model prediction) and matches
/// each to the best free keypoint within `th · scale(octave)` pixels, on octaves chosen by the
/// camera's forward / backward motion (stereo and RGB-D only), with a right-coordinate check
/// for keypoints with depth, distance ≤ [`TH_HIGH`] and the rotation check. Writes into
/// `current_slots`; returns the number of matches.
#[allow(clippy::too_many_arguments)]
pub fn search_from_last_frame(
    current: &Frame,
    current_slots: &mut [Option<FramePoint>],
    last: &Frame,
    last_slots: &[Option<FramePoint>],
    last_outliers: &[bool],
    map: &Map,
    th: f64,
    monocular: bool,
) -> Result<usize, ProjectionSearchError> {
    check_slots("current slots", current_slots.len(), current)?;
    check_slots("last-frame slots", last_slots.len(), last)?;
    check_slots("last-frame outliers", last_outliers.len(), last)?;
    let pose = current
        .pose()
        .ok_or(ProjectionSearchError::NoPose("the current frame"))?;
    let last_pose = last
        .pose()
        .ok_or(ProjectionSearchError::NoPose("the last frame"))?;
    let camera = current.camera();
    let pinhole = &camera.pinhole;
    let twc = pose.inverse_translation();
    let tlc = last_pose.transform_point(&twc);
    let baseline = camera.baseline();
    let forward = tlc.z > baseline && !monocular;
    let backward = -tlc.z > baseline && !monocular;
    let mut histogram = RotationHistogram::new();
    let mut matches = 0;
    let last_keys = last.undistorted_keypoints();
    let current_keys = current.undistorted_keypoints();
    for (i, slot) in last_slots.iter().enumerate() {
        let Some(point) = slot else { continue };
        if last_outliers[i] {
            continue;
        }
        let Some((world, descriptor)) = point.position_and_descriptor(map) else {
            continue;
        };
        let pc = pose.transform_point(&world);
        if pc.z <= 0.0 {
            continue;
        }
        let inv_z = 1.0 / pc.z;
        let u = pinhole.fx * pc.x * inv_z + pinhole.cx;
        let v = pinhole.fy * pc.y * inv_z + pinhole.cy;
        if !in_bounds(current, u, v) {
            continue;
        }
        let last_octave = last.keypoints()[i].octave;
        let radius = th * f64::from(current.scale().scale_factors[usize::from(last_octave)]);
        let indices = if forward {
            current.features_in_area(u as f32, v as f32, radius as f32, last_octave, None)
        } else if backward {
            current.features_in_area(u as f32, v as f32, radius as f32, 0, Some(last_octave))
        } else {
            current.features_in_area(
                u as f32,
                v as f32,
                radius as f32,
                last_octave.saturating_sub(1),
                Some(last_octave.saturating_add(1)),
            )
        };
        let mut best = (256u32, usize::MAX);
        for i2 in indices {
            if holds_map_point(&current_slots[i2], map) {
                continue;
            }
            let ur_observed = f64::from(current.u_right()[i2]);
            if ur_observed > 0.0 {
                let ur = u - camera.bf * inv_z;
                if (ur - ur_observed).abs() > radius {
                    continue;
                }
            }
            let distance = hamming_distance(&descriptor, &current.descriptors()[i2]);
            if distance < best.0 {
                best = (distance, i2);
            }
        }
        if best.0 <= TH_HIGH {
            current_slots[best.1] = Some(*point);
            matches += 1;
            histogram.add(last_keys[i].angle, current_keys[best.1].angle, best.1);
        }
    }
    Ok(matches - apply_rotation_check(&histogram, current_slots))
}

/// A local map point predicted inside the frame (`isInFrustum` succeeded; ORB-SLAM2's
/// `mbTrackInView` with the `mTrackProj*` fields).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisiblePoint {
    /// The map point.
    pub id: MapPointId,
    /// Where and at which level it is predicted.
    pub projection: FrustumProjection,
}

/// `SearchByProjection(F, vpMapPoints, th)` of `SearchLocalPoints`: each visible point is
/// compared with the free keypoints within `r · scale(level)` of its projection (`r` from
/// [`radius_by_viewing_cos`], times `th` unless `th == 1`) on its predicted level and the one
/// below, with the right-coordinate check; accepted at distance ≤ [`TH_HIGH`] unless best and
/// second best are on the same level and fail the `nn_ratio` test. No rotation check. Writes into
/// `slots`; returns the number of matches.
pub fn search_local_points(
    frame: &Frame,
    slots: &mut [Option<FramePoint>],
    visible: &[VisiblePoint],
    map: &Map,
    th: f64,
    nn_ratio: f64,
) -> Result<usize, ProjectionSearchError> {
    check_slots("frame slots", slots.len(), frame)?;
    let scale_by_th = th != 1.0;
    let keys = frame.undistorted_keypoints();
    let mut matches = 0;
    for point in visible {
        let Ok(map_point) = map.map_point(point.id) else {
            continue;
        };
        let level = point.projection.predicted_level;
        let mut r = radius_by_viewing_cos(point.projection.view_cos);
        if scale_by_th {
            r *= th;
        }
        let window = r * f64::from(frame.scale().scale_factors[level]);
        let level_u8 = u8::try_from(level).unwrap_or(u8::MAX);
        let indices = frame.features_in_area(
            point.projection.u as f32,
            point.projection.v as f32,
            window as f32,
            level_u8.saturating_sub(1),
            Some(level_u8),
        );
        if indices.is_empty() {
            continue;
        }
        let (mut best, mut best_level, mut second, mut second_level) =
            (256u32, None::<u8>, 256u32, None::<u8>);
        let mut best_index = usize::MAX;
        for index in indices {
            if holds_map_point(&slots[index], map) {
                continue;
            }
            let ur_observed = f64::from(frame.u_right()[index]);
            if ur_observed > 0.0 && (point.projection.u_right - ur_observed).abs() > window {
                continue;
            }
            let distance = hamming_distance(&map_point.descriptor, &frame.descriptors()[index]);
            if distance < best {
                second = best;
                second_level = best_level;
                best = distance;
                best_level = Some(keys[index].octave);
                best_index = index;
            } else if distance < second {
                second = distance;
                second_level = Some(keys[index].octave);
            }
        }
        if best <= TH_HIGH {
            if best_level == second_level && f64::from(best) > nn_ratio * f64::from(second) {
                continue;
            }
            slots[best_index] = Some(FramePoint::Map(point.id));
            matches += 1;
        }
    }
    Ok(matches)
}

/// `SearchByProjection(CurrentFrame, pKF, sAlreadyFound, th, ORBdist)` of relocalisation: the
/// keyframe's map points not in `already_found` are projected with the frame's pose, checked
/// against their scale-invariance distances, and matched to the best free keypoint within
/// `th · scale(predicted level)` on levels `predicted − 1 ..= predicted + 1`; accepted at
/// distance ≤ `orb_distance`, then the rotation check. Returns the number of new matches.
pub fn search_from_keyframe(
    frame: &Frame,
    slots: &mut [Option<FramePoint>],
    keyframe: KeyFrameId,
    map: &Map,
    already_found: &BTreeSet<MapPointId>,
    th: f64,
    orb_distance: u32,
) -> Result<usize, ProjectionSearchError> {
    check_slots("frame slots", slots.len(), frame)?;
    let pose = frame
        .pose()
        .ok_or(ProjectionSearchError::NoPose("the frame"))?;
    let centre = pose.inverse_translation();
    let kf = map.keyframe(keyframe)?;
    let pinhole = &frame.camera().pinhole;
    let keys = frame.undistorted_keypoints();
    let mut histogram = RotationHistogram::new();
    let mut matches = 0;
    for (i, slot) in kf.map_point_matches().iter().enumerate() {
        let Some(id) = slot else { continue };
        if already_found.contains(id) {
            continue;
        }
        let Ok(mp) = map.map_point(*id) else { continue };
        let pc = pose.transform_point(&mp.position);
        if pc.z <= 0.0 {
            continue;
        }
        let inv_z = 1.0 / pc.z;
        let u = pinhole.fx * pc.x * inv_z + pinhole.cx;
        let v = pinhole.fy * pc.y * inv_z + pinhole.cy;
        if !in_bounds(frame, u, v) {
            continue;
        }
        let distance3d = (mp.position - centre).norm();
        if distance3d < mp.min_distance_invariance() || distance3d > mp.max_distance_invariance() {
            continue;
        }
        let level = frame.scale().predict_level(distance3d, mp.max_distance);
        let radius = th * f64::from(frame.scale().scale_factors[level]);
        let level_u8 = u8::try_from(level).unwrap_or(u8::MAX);
        let indices = frame.features_in_area(
            u as f32,
            v as f32,
            radius as f32,
            level_u8.saturating_sub(1),
            Some(level_u8.saturating_add(1)),
        );
        let mut best = (256u32, usize::MAX);
        for index in indices {
            if slots[index].is_some() {
                continue;
            }
            let distance = hamming_distance(&mp.descriptor, &frame.descriptors()[index]);
            if distance < best.0 {
                best = (distance, index);
            }
        }
        if best.0 <= orb_distance {
            slots[best.1] = Some(FramePoint::Map(*id));
            matches += 1;
            histogram.add(kf.keypoints[i].angle, keys[best.1].angle, best.1);
        }
    }
    Ok(matches - apply_rotation_check(&histogram, slots))
}

/// `SearchByBoW(pKF, F, vpMapPointMatches)`: the keyframe's features with a map point against
/// the frame's features under the same vocabulary node, distance ≤ [`TH_LOW`], ratio
/// `nn_ratio`, rotation check. Returns one slot per frame keypoint.
pub fn search_by_bow_keyframe(
    map: &Map,
    keyframe: KeyFrameId,
    frame: &Frame,
    nn_ratio: f32,
) -> Result<Vec<Option<MapPointId>>, ProjectionSearchError> {
    let kf = map.keyframe(keyframe)?;
    let frame_features = frame.feature_vector().ok_or(ProjectionSearchError::NoBow)?;
    let has_point: Vec<bool> = kf
        .map_point_matches()
        .iter()
        .map(|slot| slot.is_some_and(|id| !map.is_point_bad(id)))
        .collect();
    let a = BowFeatures {
        features: FeatureSet::new(&kf.keypoints, &kf.descriptors)?,
        feature_vector: &kf.features,
        has_map_point: Some(&has_point),
    };
    let b = BowFeatures {
        features: FeatureSet::new(frame.undistorted_keypoints(), frame.descriptors())?,
        feature_vector: frame_features,
        has_map_point: None,
    };
    let options = BowSearchOptions {
        max_distance: TH_LOW,
        nn_ratio,
        check_orientation: true,
    };
    let mut slots = vec![None; frame.len()];
    for m in search_by_bow(&a, &b, &options)? {
        slots[m.train] = kf.map_point(m.query);
    }
    Ok(slots)
}

/// `SearchForInitialization(F1, F2, vbPrevMatched, vnMatches12, windowSize)`: each octave-0
/// keypoint of `initial` is searched in `current` (octave 0 only) within `window` pixels of its
/// previous match `previous_matched[i]`, distance ≤ [`TH_LOW`], ratio 0.9, one match per current
/// keypoint, rotation check. Updates `previous_matched` to the matched positions and returns
/// `matches12[i]` = the current keypoint matched to initial keypoint `i`.
pub fn search_for_initialization(
    initial: &Frame,
    current: &Frame,
    previous_matched: &mut [Vector2<f32>],
    window: f32,
) -> Result<Vec<Option<usize>>, ProjectionSearchError> {
    if previous_matched.len() != initial.len() {
        return Err(ProjectionSearchError::SlotCount {
            what: "previous matches",
            found: previous_matched.len(),
            expected: initial.len(),
        });
    }
    let initial_keys = initial.undistorted_keypoints();
    let mut query_keypoint = Vec::new();
    let mut queries = Vec::new();
    for (i, kp) in initial_keys.iter().enumerate() {
        if kp.octave > 0 {
            continue;
        }
        query_keypoint.push(i);
        queries.push(WindowQuery {
            descriptor: initial.descriptors()[i],
            angle: kp.angle,
            x: previous_matched[i].x,
            y: previous_matched[i].y,
            radius: window,
            min_level: Some(0),
            max_level: Some(0),
        });
    }
    let area = |x: f32, y: f32, r: f32, min: Option<u8>, max: Option<u8>| {
        current.features_in_area(x, y, r, min.unwrap_or(0), max)
    };
    let train = FeatureSet::new(current.undistorted_keypoints(), current.descriptors())?;
    let options = WindowSearchOptions {
        max_distance: TH_LOW,
        nn_ratio: 0.9,
        ratio_same_level_only: false,
        check_orientation: true,
    };
    let mut matches12 = vec![None; initial.len()];
    let current_keys = current.undistorted_keypoints();
    for m in search_in_window(&queries, train, &area, &options)? {
        let i1 = query_keypoint[m.query];
        matches12[i1] = Some(m.train);
        let kp = &current_keys[m.train];
        previous_matched[i1] = Vector2::new(kp.x, kp.y);
    }
    Ok(matches12)
}
