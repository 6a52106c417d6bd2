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
/// `current_slots`; returns the number of slots it filled (ORB-SLAM2 counts a slot twice when a
/// temporary point it holds is overwritten by a later one).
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
    let mut filled = BTreeSet::new();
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
            filled.insert(best.1);
            histogram.add(last_keys[i].angle, current_keys[best.1].angle, best.1);
        }
    }
    apply_rotation_check(&histogram, current_slots);
    Ok(filled
        .into_iter()
        .filter(|i| current_slots[*i].is_some())
        .count())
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

#[cfg(test)]
pub(crate) mod test_frames {
    //! Frames of a procedural texture on a fronto-parallel plane, for matcher and tracking
    //! unit tests: shifting the texture by whole pixels moves every keypoint by exactly that.

    use crate::features::{ImageView, OrbExtractor, OrbParams};
    use crate::geometry::{PinholeCamera, RadTan};
    use crate::slam::frame::{DepthMap, Frame, FrameCamera};

    /// Image width.
    pub const WIDTH: usize = 640;
    /// Image height.
    pub const HEIGHT: usize = 480;
    /// Depth of the textured plane, metres.
    pub const PLANE_DEPTH: f32 = 2.0;

    /// The test camera (no distortion, `bf` 40, `ThDepth` 40).
    pub fn camera() -> FrameCamera {
        FrameCamera::new(
            PinholeCamera::new(500.0, 500.0, 320.0, 240.0),
            RadTan::new(0.0, 0.0, 0.0, 0.0, 0.0),
            40.0,
            40.0,
        )
    }

    fn hash(x: i64, y: i64) -> u8 {
        let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        h ^= h >> 29;
        h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 32;
        (h & 0xFF) as u8
    }

    /// The texture seen with the content shifted left by `shift` pixels: random grey blocks
    /// of 7 × 7 pixels, blurred by a 3 × 3 box.
    pub fn texture(shift: i64) -> Vec<u8> {
        let block = |x: i64, y: i64| i64::from(hash(x.div_euclid(7), y.div_euclid(7)));
        let mut pixels = vec![0u8; WIDTH * HEIGHT];
        for y in 0..HEIGHT as i64 {
            for x in 0..WIDTH as i64 {
                let mut sum = 0;
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        sum += block(x + shift + dx, y + dy);
                    }
                }
                pixels[(y as usize) * WIDTH + x as usize] = (sum / 9) as u8;
            }
        }
        pixels
    }

    /// An RGB-D frame of the texture shifted by `shift` pixels, everything at [`PLANE_DEPTH`].
    pub fn rgbd_frame(id: u64, shift: i64, extractor: &mut OrbExtractor) -> Frame {
        let pixels = texture(shift);
        let image = ImageView::new(WIDTH, HEIGHT, &pixels).expect("valid test image");
        let depth = vec![PLANE_DEPTH; WIDTH * HEIGHT];
        Frame::rgbd(
            id,
            image,
            DepthMap::Metres(&depth),
            id as f64 / 30.0,
            extractor,
            &camera(),
        )
        .expect("test frame builds")
    }

    /// A monocular frame of the texture shifted by `shift` pixels.
    pub fn mono_frame(id: u64, shift: i64, extractor: &mut OrbExtractor) -> Frame {
        let pixels = texture(shift);
        let image = ImageView::new(WIDTH, HEIGHT, &pixels).expect("valid test image");
        Frame::monocular(id, image, id as f64 / 30.0, extractor, &camera())
            .expect("test frame builds")
    }

    /// An extractor of `features` keypoints.
    pub fn extractor(features: usize) -> OrbExtractor {
        OrbExtractor::new(OrbParams {
            features,
            ..OrbParams::default()
        })
        .expect("valid ORB parameters")
    }
}

#[cfg(test)]
mod tests {
    use super::test_frames::{extractor, mono_frame, rgbd_frame, PLANE_DEPTH};
    use super::*;
    use crate::geometry::SE3;

    /// The camera translation (metres along x) that moves the plane's image by `shift` pixels
    /// to the left.
    fn translation_for_shift(shift: f64) -> f64 {
        shift * f64::from(PLANE_DEPTH) / 500.0
    }

    /// Fraction of matched pairs `(a, b, octave)` with `b ≈ a − shift` in x and equal y, within
    /// 1.5 pixels at the octave's scale.
    fn shifted_fraction(pairs: &[(Vector2<f32>, Vector2<f32>, u8)], shift: f32) -> f64 {
        let good = pairs
            .iter()
            .filter(|(a, b, octave)| {
                let tolerance = 1.5 * 1.2f32.powi(i32::from(*octave));
                (b.x - (a.x - shift)).abs() <= tolerance && (b.y - a.y).abs() <= tolerance
            })
            .count();
        good as f64 / pairs.len().max(1) as f64
    }

    #[test]
    fn radius_by_viewing_cos_is_orb_slam2s() {
        assert_eq!(radius_by_viewing_cos(0.999), 2.5);
        assert_eq!(radius_by_viewing_cos(0.998), 4.0);
        assert_eq!(radius_by_viewing_cos(0.5), 4.0);
    }

    #[test]
    fn search_for_initialization_follows_a_shift_and_updates_the_previous_matches() {
        let mut ex = extractor(2000);
        let initial = mono_frame(0, 0, &mut ex);
        let current = mono_frame(1, 6, &mut ex);
        let mut previous: Vec<Vector2<f32>> = initial
            .undistorted_keypoints()
            .iter()
            .map(|kp| Vector2::new(kp.x, kp.y))
            .collect();
        let matches = search_for_initialization(&initial, &current, &mut previous, 100.0)
            .expect("search runs");
        let pairs: Vec<_> = matches
            .iter()
            .enumerate()
            .filter_map(|(i, m)| {
                let a = initial.undistorted_keypoints()[i];
                let b = current.undistorted_keypoints()[(*m)?];
                Some((Vector2::new(a.x, a.y), Vector2::new(b.x, b.y), b.octave))
            })
            .collect();
        assert!(pairs.len() > 200, "{} matches", pairs.len());
        assert!(shifted_fraction(&pairs, 6.0) > 0.95);
        // One match per current keypoint, octave 0 only, previous positions updated.
        let mut used = BTreeSet::new();
        for (i, m) in matches.iter().enumerate() {
            if let Some(j) = m {
                assert!(used.insert(*j));
                assert_eq!(initial.undistorted_keypoints()[i].octave, 0);
                let kp = current.undistorted_keypoints()[*j];
                assert_eq!(previous[i], Vector2::new(kp.x, kp.y));
            }
        }
        let wrong_length =
            search_for_initialization(&initial, &current, &mut previous[1..].to_vec(), 100.0);
        assert!(matches!(
            wrong_length,
            Err(ProjectionSearchError::SlotCount { .. })
        ));
    }

    #[test]
    fn search_from_last_frame_matches_projected_points_at_the_predicted_pose() {
        let mut ex = extractor(1000);
        let mut last = rgbd_frame(0, 0, &mut ex);
        last.set_pose(SE3::identity());
        let last_slots: Vec<Option<FramePoint>> = (0..last.len())
            .map(|i| {
                last.unproject_stereo(i)
                    .map(|position| FramePoint::Temporary {
                        position,
                        descriptor: last.descriptors()[i],
                    })
            })
            .collect();
        let outliers = vec![false; last.len()];
        let map = Map::new();
        let shift = 8.0;
        let mut current = rgbd_frame(1, 8, &mut ex);
        current.set_pose(SE3::new(
            crate::geometry::SO3::identity(),
            Vector3::new(-translation_for_shift(shift), 0.0, 0.0),
        ));
        let mut slots = vec![None; current.len()];
        let found = search_from_last_frame(
            &current,
            &mut slots,
            &last,
            &last_slots,
            &outliers,
            &map,
            7.0,
            false,
        )
        .expect("search runs");
        let pairs: Vec<_> = slots
            .iter()
            .enumerate()
            .filter_map(|(j, s)| {
                let FramePoint::Temporary { position, .. } = (*s)? else {
                    return None;
                };
                let b = current.undistorted_keypoints()[j];
                // The last-frame pixel of the point (identity pose, depth 2).
                let a = Vector2::new(
                    (500.0 * position.x / position.z + 320.0) as f32,
                    (500.0 * position.y / position.z + 240.0) as f32,
                );
                Some((a, Vector2::new(b.x, b.y), b.octave))
            })
            .collect();
        assert_eq!(found, pairs.len());
        assert!(found > 300, "{found} matches");
        let fraction = shifted_fraction(&pairs, shift as f32);
        assert!(
            fraction > 0.95,
            "{:.3} of {found} follow the shift",
            fraction
        );

        // Outliers of the last frame are not projected; a far-off prediction finds little.
        let all_outliers = vec![true; last.len()];
        let mut slots = vec![None; current.len()];
        let none = search_from_last_frame(
            &current,
            &mut slots,
            &last,
            &last_slots,
            &all_outliers,
            &map,
            7.0,
            false,
        )
        .expect("search runs");
        assert_eq!(none, 0);
        current.set_pose(SE3::new(
            crate::geometry::SO3::identity(),
            Vector3::new(translation_for_shift(60.0), 0.0, 0.0),
        ));
        let mut slots = vec![None; current.len()];
        let off = search_from_last_frame(
            &current,
            &mut slots,
            &last,
            &last_slots,
            &outliers,
            &map,
            7.0,
            false,
        )
        .expect("search runs");
        assert!(off < found / 10, "{off} matches at a wrong pose");
    }

    #[test]
    fn searches_refuse_frames_without_pose_or_with_wrong_slot_counts() {
        let mut ex = extractor(500);
        let last = rgbd_frame(0, 0, &mut ex);
        let current = rgbd_frame(1, 2, &mut ex);
        let map = Map::new();
        let mut slots = vec![None; current.len()];
        let last_slots = vec![None; last.len()];
        let outliers = vec![false; last.len()];
        let err = search_from_last_frame(
            &current,
            &mut slots,
            &last,
            &last_slots,
            &outliers,
            &map,
            7.0,
            false,
        );
        assert_eq!(err, Err(ProjectionSearchError::NoPose("the current frame")));
        let mut short = vec![None; current.len() - 1];
        let err = search_local_points(&current, &mut short, &[], &map, 1.0, 0.8);
        assert!(matches!(err, Err(ProjectionSearchError::SlotCount { .. })));
        let err = search_by_bow_keyframe(&map, KeyFrameId(0), &current, 0.7);
        assert!(matches!(
            err,
            Err(ProjectionSearchError::Map(MapError::NoKeyFrame(_)))
        ));
    }
}
