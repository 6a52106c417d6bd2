//! Loop closing's matcher functions between keyframes (ORB-SLAM2's `ORBmatcher`):
//! `SearchByBoW(pKF1, pKF2)` (map points of two keyframes under the same vocabulary node),
//! `SearchBySim3` (mutual projection search under a relative similarity) and
//! `SearchByProjection(pKF, Scw, vpPoints, vpMatched)` (map points projected into a keyframe
//! with a corrected similarity pose).
//!
//! A keyframe-to-keyframe association is a slice with one slot per keypoint of keyframe 1
//! holding the map point of keyframe 2 matched to it (ORB-SLAM2's `vpMatches12`).
//!
//! Deliberate differences from ORB-SLAM2: each keyframe's own intrinsics project into it
//! (ORB-SLAM2 uses keyframe 1's for both, the same camera in practice); points exactly at
//! `z = 0` are skipped too.

use std::collections::BTreeSet;

use nalgebra::Vector3;
use thiserror::Error;

use crate::features::matcher::{
    search_by_bow, BowFeatures, BowSearchOptions, FeatureSet, MatcherError, TH_HIGH, TH_LOW,
};
use crate::features::hamming_distance;
use crate::geometry::Sim3;
use crate::slam::keyframe::{KeyFrame, KeyFrameId};
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::{MapPoint, MapPointId};

/// ORB-SLAM2's ratio for loop-closing BoW matching (`ORBmatcher matcher(0.75, true)`).
pub const LOOP_BOW_RATIO: f32 = 0.75;
/// `SearchBySim3` window factor of `ComputeSim3`.
pub const SIM3_SEARCH_RADIUS: f64 = 7.5;
/// `SearchByProjection(pKF, Scw, ...)` window factor of `ComputeSim3`.
pub const LOOP_PROJECTION_RADIUS: f64 = 10.0;

/// Errors of the loop searches.
#[derive(Debug, Error, PartialEq)]
pub enum LoopSearchError {
    /// A slot slice does not match its keyframe's keypoint count.
    #[error("{what}: {found} slots for {expected} keypoints of keyframe {keyframe:?}")]
    SlotCount {
        /// Which slice.
        what: &'static str,
        /// The keyframe the slots belong to.
        keyframe: KeyFrameId,
        /// Slots given.
        found: usize,
        /// Keypoints of the keyframe.
        expected: usize,
    },
    /// A map lookup failed.
    #[error(transparent)]
    Map(#[from] MapError),
    /// The generic matcher refused its input.
    #[error(transparent)]
    Matcher(#[from] MatcherError),
}

fn check_slots(
    what: &'static str,
    slots: usize,
    keyframe: &KeyFrame,
) -> Result<(), LoopSearchError> {
    if slots != keyframe.len() {
        return Err(LoopSearchError::SlotCount {
            what,
            keyframe: keyframe.id,
            found: slots,
            expected: keyframe.len(),
        });
    }
    Ok(())
}

/// `KeyFrame::IsInImage`.
fn in_image(keyframe: &KeyFrame, u: f64, v: f64) -> bool {
    let c = &keyframe.camera;
    u >= c.min_x && u < c.max_x && v >= c.min_y && v < c.max_y
}

/// Pixel of camera point `p` in `keyframe` (`None` behind or on the image plane).
fn project(keyframe: &KeyFrame, p: &Vector3<f64>) -> Option<(f64, f64)> {
    if p.z <= 0.0 {
        return None;
    }
    let inv_z = 1.0 / p.z;
    let c = &keyframe.camera;
    Some((c.fx * p.x * inv_z + c.cx, c.fy * p.y * inv_z + c.cy))
}

/// The keypoint of `keyframe` nearest in descriptor distance to `point` among those within
/// `th · scale(predicted level)` of `(u, v)` on the predicted level or the one below, that
/// `skip` does not exclude. Returns `(distance, index)`.
fn best_in_window(
    keyframe: &KeyFrame,
    point: &MapPoint,
    (u, v): (f64, f64),
    distance3d: f64,
    th: f64,
    skip: impl Fn(usize) -> bool,
) -> Option<(u32, usize)> {
    let level = point.predict_scale(distance3d, &keyframe.pyramid);
    let radius = th * keyframe.pyramid.scale_factors[level];
    let mut best: Option<(u32, usize)> = None;
    for index in keyframe.features_in_area(u, v, radius, 0, None) {
        if skip(index) {
            continue;
        }
        let octave = usize::from(keyframe.keypoints[index].octave);
        if octave + 1 < level || octave > level {
            continue;
        }
        let distance = hamming_distance(&point.descriptor, &keyframe.descriptors[index]);
        if best.is_none_or(|(d, _)| distance < d) {
            best = Some((distance, index));
        }
    }
    best
}

/// `SearchByBoW(pKF1, pKF2, vpMatches12)`: keypoints of `keyframe1` with a map point against
/// keypoints of `keyframe2` with a map point under the same vocabulary node, distance below
/// [`TH_LOW`], ratio `nn_ratio` ([`LOOP_BOW_RATIO`] in loop closing), rotation check. Returns
/// one slot per keypoint of `keyframe1` holding the matched map point of `keyframe2`.
pub fn search_by_bow_keyframes(
    map: &Map,
    keyframe1: KeyFrameId,
    keyframe2: KeyFrameId,
    nn_ratio: f32,
) -> Result<Vec<Option<MapPointId>>, LoopSearchError> {
    let kf1 = map.keyframe(keyframe1)?;
    let kf2 = map.keyframe(keyframe2)?;
    let has_point = |kf: &KeyFrame| -> Vec<bool> {
        kf.map_point_matches()
            .iter()
            .map(|slot| slot.is_some_and(|id| !map.is_point_bad(id)))
            .collect()
    };
    let (points1, points2) = (has_point(kf1), has_point(kf2));
    let a = BowFeatures {
        features: FeatureSet::new(&kf1.keypoints, &kf1.descriptors)?,
        feature_vector: &kf1.features,
        has_map_point: Some(&points1),
    };
    let b = BowFeatures {
        features: FeatureSet::new(&kf2.keypoints, &kf2.descriptors)?,
        feature_vector: &kf2.features,
        has_map_point: Some(&points2),
    };
    let options = BowSearchOptions {
        // ORB-SLAM2's keyframe-keyframe BoW search accepts `bestDist1 < TH_LOW` (strict).
        max_distance: TH_LOW - 1,
        nn_ratio,
        check_orientation: true,
    };
    let mut matches12 = vec![None; kf1.len()];
    for m in search_by_bow(&a, &b, &options)? {
        matches12[m.query] = kf2.map_point(m.train);
    }
    Ok(matches12)
}

/// `SearchBySim3(pKF1, pKF2, vpMatches12, s12, R12, t12, th)`: with `s12` mapping camera-2 to
/// camera-1 coordinates, projects the unmatched map points of `keyframe1` into `keyframe2`
/// (through `S₂₁`) and those of `keyframe2` into `keyframe1` (through `S₁₂`), each matched to
/// the nearest keypoint within `th · scale(predicted level)` (levels `predicted − 1 ..=
/// predicted`, distance ≤ [`TH_HIGH`], inside the point's scale-invariance distances); a pair
/// is added to `matches12` only when both directions agree. Returns the number added.
pub fn search_by_sim3(
    map: &Map,
    keyframe1: KeyFrameId,
    keyframe2: KeyFrameId,
    matches12: &mut [Option<MapPointId>],
    s12: &Sim3,
    th: f64,
) -> Result<usize, LoopSearchError> {
    let kf1 = map.keyframe(keyframe1)?;
    let kf2 = map.keyframe(keyframe2)?;
    check_slots("matches12", matches12.len(), kf1)?;
    let s21 = s12.inverse();
    let mut already1 = vec![false; kf1.len()];
    let mut already2 = vec![false; kf2.len()];
    for (i1, slot) in matches12.iter().enumerate() {
        if let Some(point) = slot {
            already1[i1] = true;
            if let Some(i2) = map.map_point(*point).ok().and_then(|p| p.index_in(keyframe2)) {
                if i2 < already2.len() {
                    already2[i2] = true;
                }
            }
        }
    }
    // One direction: points of `from` (camera coordinates by `from`'s pose, then `transform`)
    // searched in `into`; returns per keypoint of `from` the matched keypoint of `into`.
    let search = |from: &KeyFrame, into: &KeyFrame, transform: &Sim3, skip: &[bool]| {
        let mut found: Vec<Option<usize>> = vec![None; from.len()];
        for (i, slot) in from.map_point_matches().iter().enumerate() {
            let Some(id) = slot else { continue };
            if skip[i] {
                continue;
            }
            let Ok(point) = map.map_point(*id) else {
                continue;
            };
            let p_into = transform.transform_point(&from.pose().transform_point(&point.position));
            let Some(uv) = project(into, &p_into) else {
                continue;
            };
            if !in_image(into, uv.0, uv.1) {
                continue;
            }
            let distance3d = p_into.norm();
            if distance3d < point.min_distance_invariance()
                || distance3d > point.max_distance_invariance()
            {
                continue;
            }
            if let Some((distance, index)) =
                best_in_window(into, point, uv, distance3d, th, |_| false)
            {
                if distance <= TH_HIGH {
                    found[i] = Some(index);
                }
            }
        }
        found
    };
    let match1 = search(kf1, kf2, &s21, &already1);
    let match2 = search(kf2, kf1, s12, &already2);
    let mut added = 0;
    for (i1, m) in match1.iter().enumerate() {
        let Some(i2) = *m else { continue };
        if match2[i2] == Some(i1) {
            if let Some(point) = kf2.map_point(i2) {
                matches12[i1] = Some(point);
                added += 1;
            }
        }
    }
    Ok(added)
}

/// `SearchByProjection(pKF, Scw, vpPoints, vpMatched, th)`: projects `points` not already in
/// `matched` into `keyframe` with the similarity pose `s_cw` (its rigid part `[R | t/s]`),
/// keeping those inside the image, inside their scale-invariance distances and seen within
/// 60° of their mean viewing direction; each takes the nearest free keypoint within
/// `th · scale(predicted level)` (levels `predicted − 1 ..= predicted`) at distance ≤
/// [`TH_LOW`]. Writes into `matched` (one slot per keypoint); returns the number of new matches.
pub fn search_by_projection_sim3(
    map: &Map,
    keyframe: KeyFrameId,
    s_cw: &Sim3,
    points: &[MapPointId],
    matched: &mut [Option<MapPointId>],
    th: f64,
) -> Result<usize, LoopSearchError> {
    let kf = map.keyframe(keyframe)?;
    check_slots("matched", matched.len(), kf)?;
    let pose = s_cw.to_se3();
    let centre = pose.inverse().translation();
    let already: BTreeSet<MapPointId> = matched.iter().flatten().copied().collect();
    let mut added = 0;
    for id in points {
        if already.contains(id) {
            continue;
        }
        let Ok(point) = map.map_point(*id) else {
            continue;
        };
        let pc = pose.transform_point(&point.position);
        let Some(uv) = project(kf, &pc) else {
            continue;
        };
        if !in_image(kf, uv.0, uv.1) {
            continue;
        }
        let ray = point.position - centre;
        let distance3d = ray.norm();
        if distance3d < point.min_distance_invariance()
            || distance3d > point.max_distance_invariance()
        {
            continue;
        }
        if ray.dot(&point.normal) < 0.5 * distance3d {
            continue;
        }
        let best = best_in_window(kf, point, uv, distance3d, th, |index| {
            matched[index].is_some()
        });
        if let Some((distance, index)) = best {
            if distance <= TH_LOW {
                matched[index] = Some(*id);
                added += 1;
            }
        }
    }
    Ok(added)
}
