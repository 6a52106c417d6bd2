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

use crate::features::hamming_distance;
use crate::features::matcher::{
    search_by_bow, BowFeatures, BowSearchOptions, FeatureSet, MatcherError, TH_HIGH, TH_LOW,
};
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
            if let Some(i2) = map
                .map_point(*point)
                .ok()
                .and_then(|p| p.index_in(keyframe2))
            {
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

/// A synthetic loop scene for the loop-closing unit tests: points on a cylinder wall, a camera
/// turning on a small circle inside it looking outwards, keyframes added one by one as the
/// system would (observations, connections, database) with their map in a drifted frame.
#[cfg(test)]
pub(crate) mod test_scene {
    use nalgebra::Vector3;

    use crate::features::vocabulary::{BowVector, FeatureVector};
    use crate::features::{Descriptor, KeyPoint};
    use crate::geometry::{Sim3, SE3, SO3};
    use crate::rng::SeededRng;
    use crate::slam::keyframe::{KeyFrameCamera, KeyFrameData, KeyFrameId, ScalePyramid};
    use crate::slam::map::Map;
    use crate::slam::map_point::MapPointId;
    use crate::slam::test_support::{random_descriptors, test_camera};

    /// Nearest and farthest radius of the wall points (depth variety).
    const WALL_RADII: (f64, f64) = (4.0, 5.5);
    /// Radius of the camera's circle (the baseline makes a monocular scale observable).
    const CAMERA_RADIUS: f64 = 1.0;

    /// World points with one random descriptor each.
    pub struct Scene {
        /// World positions.
        pub points: Vec<Vector3<f64>>,
        /// Descriptor of each point.
        pub descriptors: Vec<Descriptor>,
    }

    /// `n` points evenly around the wall at random heights and distances from the axis.
    pub fn wall(n: usize, seed: u64) -> Scene {
        let mut rng = SeededRng::new(seed);
        let points = (0..n)
            .map(|i| {
                let phi = (i as f64 / n as f64) * std::f64::consts::TAU;
                let h = rng.uniform_range(-1.5, 1.5);
                let r = rng.uniform_range(WALL_RADII.0, WALL_RADII.1);
                Vector3::new(r * phi.sin(), h, r * phi.cos())
            })
            .collect();
        let descriptors = random_descriptors(n, &mut rng);
        Scene {
            points,
            descriptors,
        }
    }

    /// The camera of the scene (640 × 480, f = 500).
    pub fn camera() -> KeyFrameCamera {
        test_camera()
    }

    /// True `T_cw` of the camera looking outwards at `yaw_deg` (degrees, may exceed 360).
    pub fn pose_at_yaw(yaw_deg: f64) -> SE3 {
        let yaw = yaw_deg.to_radians();
        let r_wc = SO3::exp(&Vector3::new(0.0, yaw, 0.0));
        let centre = Vector3::new(yaw.cos(), 0.0, -yaw.sin()) * CAMERA_RADIUS;
        let r_cw = r_wc.inverse();
        SE3::new(r_cw, -(r_cw.matrix() * centre))
    }

    /// The pose a keyframe has in a map drifted by `drift` (points at `drift·X`): camera
    /// coordinates are those of the truth times the drift's scale, `R' = R·R_dᵀ`,
    /// `t' = s·t − R'·t_d`.
    pub fn drifted_pose(truth: &SE3, drift: &Sim3) -> SE3 {
        let rotation = truth.rotation() * drift.rotation().inverse();
        let translation =
            truth.translation() * drift.scale() - rotation.matrix() * drift.translation();
        SE3::new(rotation, translation)
    }

    /// Adds the keyframe seeing the scene from `truth` in the map drifted by `drift`: one
    /// keypoint per visible point (projection + `noise_px` Gaussian noise, octave 0, angle 0,
    /// the point's descriptor, word = point, vocabulary node = point / 8); observations of the
    /// map point `copies[i]` (created at `drift·X` on first sight); then the connections and
    /// the database, as local mapping does. Returns the keyframe.
    pub fn add_view(
        map: &mut Map,
        scene: &Scene,
        truth: &SE3,
        drift: &Sim3,
        copies: &mut [Option<MapPointId>],
        noise_px: f64,
        rng: &mut SeededRng,
    ) -> KeyFrameId {
        let cam = camera();
        let mut keypoints = Vec::new();
        let mut descriptors = Vec::new();
        let mut features = FeatureVector::default();
        let mut bow = BowVector::default();
        let mut visible = Vec::new();
        for (i, x) in scene.points.iter().enumerate() {
            let c = truth.transform_point(x);
            if c.z <= 0.1 {
                continue;
            }
            let u = cam.fx * c.x / c.z + cam.cx + noise_px * rng.gaussian();
            let v = cam.fy * c.y / c.z + cam.cy + noise_px * rng.gaussian();
            if !((1.0..639.0).contains(&u) && (1.0..479.0).contains(&v)) {
                continue;
            }
            features.add_feature((i / 8) as u32, keypoints.len());
            bow.add_weight(i as u32, 1.0);
            keypoints.push(KeyPoint {
                x: u as f32,
                y: v as f32,
                size: 31.0,
                angle: 0.0,
                response: 1.0,
                octave: 0,
            });
            descriptors.push(scene.descriptors[i]);
            visible.push(i);
        }
        bow.normalize_l1();
        let n = keypoints.len();
        let keyframe = map
            .add_keyframe(KeyFrameData {
                frame_id: map.keyframe_count() as u64,
                timestamp: 0.0,
                pose: drifted_pose(truth, drift),
                keypoints,
                u_right: vec![-1.0; n],
                depth: vec![-1.0; n],
                descriptors,
                bow,
                features,
                camera: cam,
                pyramid: ScalePyramid::new(8, 1.2),
            })
            .expect("consistent keyframe data");
        for (index, i) in visible.iter().enumerate() {
            let point = match copies[*i] {
                Some(p) => p,
                None => {
                    let p = map
                        .add_map_point(drift.transform_point(&scene.points[*i]), keyframe)
                        .expect("keyframe exists");
                    copies[*i] = Some(p);
                    p
                }
            };
            map.add_observation(point, keyframe, index)
                .expect("keypoint exists");
        }
        for i in &visible {
            let point = copies[*i].expect("created above");
            map.compute_distinctive_descriptor(point)
                .expect("point exists");
            map.update_normal_and_depth(point).expect("point exists");
        }
        map.update_connections(keyframe).expect("keyframe exists");
        map.add_to_database(keyframe).expect("keyframe exists");
        keyframe
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::test_scene::{add_view, pose_at_yaw, wall};
    use super::*;
    use crate::geometry::{Sim3, SO3};
    use crate::rng::SeededRng;

    /// Two keyframes seeing the same wall part, each with its own map points, the second's
    /// map drifted by `drift`; returns the map, both keyframes and the true `S₁₂`.
    fn two_views(drift: &Sim3) -> (Map, KeyFrameId, KeyFrameId, Sim3) {
        let scene = wall(1080, 3);
        let mut map = Map::new();
        let mut rng = SeededRng::new(8);
        let (truth1, truth2) = (pose_at_yaw(20.0), pose_at_yaw(26.0));
        let mut copies1 = vec![None; scene.points.len()];
        let mut copies2 = vec![None; scene.points.len()];
        let kf1 = add_view(
            &mut map,
            &scene,
            &truth1,
            &Sim3::identity(),
            &mut copies1,
            0.3,
            &mut rng,
        );
        let kf2 = add_view(
            &mut map,
            &scene,
            &truth2,
            drift,
            &mut copies2,
            0.3,
            &mut rng,
        );
        // p₁ = T₁·X and p₂ = s·T₂·X, so S₁₂ = T₁·T₂⁻¹·(1/s).
        let relative = truth1 * truth2.inverse();
        let s12 = Sim3::from_se3(&relative, 1.0)
            * Sim3::new(SO3::identity(), Vector3::zeros(), 1.0 / drift.scale());
        (map, kf1, kf2, s12)
    }

    fn drift() -> Sim3 {
        Sim3::new(
            SO3::exp(&Vector3::new(0.01, 0.05, -0.02)),
            Vector3::new(0.2, -0.05, 0.1),
            0.9,
        )
    }

    #[test]
    fn search_by_bow_pairs_the_two_keyframes_points_of_the_same_world_point() {
        let (map, kf1, kf2, _) = two_views(&drift());
        let matches = search_by_bow_keyframes(&map, kf1, kf2, LOOP_BOW_RATIO).expect("in map");
        let (k1, k2) = (
            map.keyframe(kf1).expect("kf1"),
            map.keyframe(kf2).expect("kf2"),
        );
        let matched: Vec<(usize, MapPointId)> = matches
            .iter()
            .enumerate()
            .filter_map(|(i, m)| m.map(|m| (i, m)))
            .collect();
        assert!(matched.len() > 100, "{} BoW matches", matched.len());
        for (i1, point) in matched {
            let i2 = map
                .map_point(point)
                .expect("point")
                .index_in(kf2)
                .expect("observed");
            assert_eq!(k1.descriptors[i1], k2.descriptors[i2]);
        }
        let wrong_size = search_by_sim3(&map, kf1, kf2, &mut [None], &Sim3::identity(), 7.5);
        assert!(matches!(wrong_size, Err(LoopSearchError::SlotCount { .. })));
    }

    #[test]
    fn search_by_sim3_recovers_the_matches_under_the_true_similarity_only() {
        let (map, kf1, kf2, s12) = two_views(&drift());
        let (k1, k2) = (
            map.keyframe(kf1).expect("kf1"),
            map.keyframe(kf2).expect("kf2"),
        );
        // Pairs expected: keypoints of both keyframes made from the same world point.
        let truth: Vec<Option<usize>> = (0..k1.len())
            .map(|i1| (0..k2.len()).find(|i2| k2.descriptors[*i2] == k1.descriptors[i1]))
            .collect();
        let expected = truth.iter().flatten().count();
        assert!(expected > 100, "{expected} common points");
        // Seed with the first 10 true pairs; the search must find (nearly) all others.
        let mut matches = vec![None; k1.len()];
        let mut seeded = 0;
        for (i1, i2) in truth.iter().enumerate() {
            if let Some(i2) = i2 {
                if seeded < 10 {
                    matches[i1] = k2.map_point(*i2);
                    seeded += 1;
                }
            }
        }
        let added = search_by_sim3(&map, kf1, kf2, &mut matches, &s12, SIM3_SEARCH_RADIUS)
            .expect("valid input");
        assert!(
            added + seeded >= expected * 9 / 10,
            "{added} added + {seeded} seeded of {expected}"
        );
        for (i1, m) in matches.iter().enumerate() {
            if let Some(point) = m {
                let i2 = map.map_point(*point).expect("point").index_in(kf2);
                assert_eq!(i2, truth[i1], "keypoint {i1} matched to the wrong point");
            }
        }
        // A similarity off by 15° finds (almost) nothing.
        let wrong = Sim3::from_se3(
            &crate::geometry::SE3::new(SO3::exp(&Vector3::new(0.0, 0.26, 0.0)), Vector3::zeros()),
            1.0,
        ) * s12;
        let mut none = vec![None; k1.len()];
        let added = search_by_sim3(&map, kf1, kf2, &mut none, &wrong, SIM3_SEARCH_RADIUS)
            .expect("valid input");
        assert!(added < 5, "{added} matches under a wrong similarity");
    }

    #[test]
    fn search_by_projection_with_the_corrected_pose_matches_the_other_map() {
        let d = drift();
        let (map, kf1, kf2, _) = two_views(&d);
        // Points of keyframe 2's (drifted) map projected into keyframe 1 with the corrected
        // S_1w' = T₁·D⁻¹ (keyframe 1 expressed in the drifted world).
        let s_cw = Sim3::from_se3(map.keyframe(kf1).expect("kf1").pose(), 1.0) * d.inverse();
        let points: Vec<MapPointId> = map
            .keyframe(kf2)
            .expect("kf2")
            .map_point_matches()
            .iter()
            .flatten()
            .copied()
            .collect();
        let k1 = map.keyframe(kf1).expect("kf1");
        let mut matched = vec![None; k1.len()];
        let added = search_by_projection_sim3(
            &map,
            kf1,
            &s_cw,
            &points,
            &mut matched,
            LOOP_PROJECTION_RADIUS,
        )
        .expect("valid input");
        assert!(added > 100, "{added} matches");
        let k2 = map.keyframe(kf2).expect("kf2");
        for (i1, m) in matched.iter().enumerate() {
            if let Some(point) = m {
                let i2 = map
                    .map_point(*point)
                    .expect("point")
                    .index_in(kf2)
                    .expect("seen");
                assert_eq!(k1.descriptors[i1], k2.descriptors[i2]);
            }
        }
        // Already matched points are not matched twice.
        let again = search_by_projection_sim3(
            &map,
            kf1,
            &s_cw,
            &points,
            &mut matched,
            LOOP_PROJECTION_RADIUS,
        )
        .expect("valid input");
        assert_eq!(again, 0);
    }
}
