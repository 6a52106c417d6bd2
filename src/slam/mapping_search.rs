//! The matcher functions of local mapping, on keyframes and map points of the [`Map`]:
//! ORB-SLAM2's `ORBmatcher::SearchForTriangulation` (matches between the keypoints of two
//! keyframes that have no map point yet, compared only under the same vocabulary node and
//! accepted when they satisfy the epipolar constraint) and `ORBmatcher::Fuse` (map points
//! projected into a keyframe: a match either adds an observation or merges two duplicate
//! points through [`Map::replace_map_point`]), plus `LocalMapping::ComputeF12`.
//!
//! Deviation: ORB-SLAM2's `SearchForTriangulation` declares but never sets `vbMatched2`, so two
//! keypoints of the first keyframe can take the same keypoint of the second (the second new
//! point then steals the observation of the first). Here a keypoint of the second keyframe is
//! matched at most once (first come, as ORB-SLAM3 does).

use nalgebra::{Matrix3, Vector3};

use crate::features::hamming_distance;
use crate::features::matcher::{
    check_dist_epipolar_line, fundamental_12, RotationHistogram, TH_LOW,
};
use crate::slam::keyframe::{KeyFrame, KeyFrameId};
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::MapPointId;

/// χ² (2 degrees of freedom, 95 %) of a monocular reprojection, in σ² (ORB-SLAM2 writes 5.99
/// in `Fuse`, 5.991 elsewhere).
pub const CHI2_MONO: f64 = 5.991;
/// χ² (3 degrees of freedom, 95 %) of a stereo reprojection, in σ² (ORB-SLAM2's 7.8).
pub const CHI2_STEREO: f64 = 7.8;
/// The search radius factor of local mapping's `Fuse` calls (ORB-SLAM2's default `th = 3`).
pub const FUSE_RADIUS: f64 = 3.0;

/// Options of [`search_for_triangulation`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct TriangulationSearchOptions {
    /// Only keypoints with a stereo / RGB-D coordinate on both sides (`bOnlyStereo`).
    pub only_stereo: bool,
    /// Drop matches outside the dominant rotation bins (the matcher's `mbCheckOrientation`;
    /// `CreateNewMapPoints` builds its matcher with `false`).
    pub check_orientation: bool,
}

/// A keypoint pair found by [`search_for_triangulation`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TriangulationMatch {
    /// Keypoint index in the first keyframe.
    pub index1: usize,
    /// Keypoint index in the second keyframe.
    pub index2: usize,
}

/// `F₁₂` of two keyframes (`LocalMapping::ComputeF12`), `x₁ᵀ F₁₂ x₂ = 0` in pixels. `None` when
/// an intrinsic matrix is singular.
pub fn fundamental_between(kf1: &KeyFrame, kf2: &KeyFrame) -> Option<Matrix3<f32>> {
    let intrinsics = |kf: &KeyFrame| {
        Matrix3::new(
            kf.camera.fx,
            0.0,
            kf.camera.cx,
            0.0,
            kf.camera.fy,
            kf.camera.cy,
            0.0,
            0.0,
            1.0,
        )
        .cast::<f32>()
    };
    let r1 = kf1.pose().rotation().matrix().cast::<f32>();
    let t1 = kf1.pose().translation().cast::<f32>();
    let r2 = kf2.pose().rotation().matrix().cast::<f32>();
    let t2 = kf2.pose().translation().cast::<f32>();
    fundamental_12(&r1, &t1, &r2, &t2, &intrinsics(kf1), &intrinsics(kf2))
}

/// ORB-SLAM2's `SearchForTriangulation`: for every vocabulary node in both keyframes' feature
/// vectors, each keypoint of `kf1` without a map point is compared with the unmatched keypoints
/// of `kf2` without a map point under the same node; the closest descriptor within
/// [`TH_LOW`] that is not too close to the epipole (monocular pairs: squared distance ≥
/// 100 · scale factor of its octave) and lies within 3.84 σ² of the epipolar line of `F₁₂` is
/// taken. Matches are returned sorted by `index1`.
pub fn search_for_triangulation(
    map: &Map,
    kf1: KeyFrameId,
    kf2: KeyFrameId,
    f12: &Matrix3<f32>,
    options: &TriangulationSearchOptions,
) -> Result<Vec<TriangulationMatch>, MapError> {
    let first = map.keyframe(kf1)?;
    let second = map.keyframe(kf2)?;
    // The epipole: the first camera centre projected into the second image.
    let centre_in_second = second.pose().transform_point(&first.camera_centre());
    let inv_z = 1.0 / centre_in_second.z;
    let epipole_x = (second.camera.fx * centre_in_second.x * inv_z + second.camera.cx) as f32;
    let epipole_y = (second.camera.fy * centre_in_second.y * inv_z + second.camera.cy) as f32;
    let sigma2_second: Vec<f32> = second
        .pyramid
        .level_sigma2
        .iter()
        .map(|s| *s as f32)
        .collect();
    let level_of = |kf: &KeyFrame, index: usize| {
        usize::from(kf.keypoints[index].octave).min(kf.pyramid.levels().saturating_sub(1))
    };

    let mut matched_second = vec![false; second.len()];
    let mut match_of_first: Vec<Option<usize>> = vec![None; first.len()];
    let mut histogram = RotationHistogram::new();
    let mut nodes_second = second.features.0.iter().peekable();
    for (node, indices_first) in &first.features.0 {
        while nodes_second.peek().is_some_and(|(n, _)| *n < node) {
            nodes_second.next();
        }
        let Some((_, indices_second)) = nodes_second.peek().filter(|(n, _)| *n == node) else {
            continue;
        };
        for &index1 in indices_first {
            if index1 >= first.len() {
                return Err(MapError::NoKeypoint {
                    keyframe: kf1,
                    index: index1,
                });
            }
            if first.map_point(index1).is_some() {
                continue;
            }
            let stereo1 = first.u_right[index1] >= 0.0;
            if options.only_stereo && !stereo1 {
                continue;
            }
            let kp1 = &first.keypoints[index1];
            let descriptor1 = &first.descriptors[index1];
            let mut best_distance = TH_LOW;
            let mut best_index = None;
            for &index2 in indices_second.iter() {
                if index2 >= second.len() {
                    return Err(MapError::NoKeypoint {
                        keyframe: kf2,
                        index: index2,
                    });
                }
                if matched_second[index2] || second.map_point(index2).is_some() {
                    continue;
                }
                let stereo2 = second.u_right[index2] >= 0.0;
                if options.only_stereo && !stereo2 {
                    continue;
                }
                let distance = hamming_distance(descriptor1, &second.descriptors[index2]);
                if distance > TH_LOW || distance > best_distance {
                    continue;
                }
                let kp2 = &second.keypoints[index2];
                let level2 = level_of(second, index2);
                if !stereo1 && !stereo2 {
                    let dx = epipole_x - kp2.x;
                    let dy = epipole_y - kp2.y;
                    if dx * dx + dy * dy < 100.0 * second.pyramid.scale_factors[level2] as f32 {
                        continue;
                    }
                }
                if check_dist_epipolar_line(kp1, kp2, f12, sigma2_second[level2]) {
                    best_index = Some(index2);
                    best_distance = distance;
                }
            }
            if let Some(index2) = best_index {
                match_of_first[index1] = Some(index2);
                matched_second[index2] = true;
                histogram.add(kp1.angle, second.keypoints[index2].angle, index1);
            }
        }
        nodes_second.next();
    }
    if options.check_orientation {
        for index1 in histogram.inconsistent_items() {
            match_of_first[index1] = None;
        }
    }
    Ok(match_of_first
        .iter()
        .enumerate()
        .filter_map(|(index1, m)| m.map(|index2| TriangulationMatch { index1, index2 }))
        .collect())
}

/// ORB-SLAM2's `Fuse(pKF, vpMapPoints, th)`: projects each good map point not yet seen by
/// `keyframe` into it (positive depth, inside the image, distance within the point's scale
/// invariance range, viewing angle < 60° from its mean normal), looks for keypoints within
/// `th · scale(predicted level)` at the predicted level or one below whose reprojection error
/// passes χ² (5.99 mono / 7.8 stereo), and takes the closest descriptor. When it is within
/// [`TH_LOW`]: a keypoint already holding a map point merges the two (the one with fewer
/// observations is replaced by the other), otherwise the point gains the observation. Returns
/// the number of fused points.
pub fn fuse(
    map: &mut Map,
    keyframe: KeyFrameId,
    points: &[Option<MapPointId>],
    th: f64,
) -> Result<usize, MapError> {
    let mut fused = 0;
    for point in points.iter().flatten() {
        let kf = map.keyframe(keyframe)?;
        let Ok(mp) = map.map_point(*point) else {
            continue;
        };
        if mp.observations().contains_key(&keyframe) {
            continue;
        }
        let Some(best) = best_fuse_candidate(kf, mp.position, mp, th) else {
            continue;
        };
        match kf.map_point(best) {
            Some(in_keyframe) => {
                if let Ok(other) = map.map_point(in_keyframe) {
                    if other.observation_count() > mp.observation_count() {
                        map.replace_map_point(*point, in_keyframe)?;
                    } else {
                        map.replace_map_point(in_keyframe, *point)?;
                    }
                }
            }
            None => map.add_observation(*point, keyframe, best)?,
        }
        fused += 1;
    }
    Ok(fused)
}

/// The keypoint of `kf` that `mp` (at world `position`) fuses with, per `Fuse`'s checks.
fn best_fuse_candidate(
    kf: &KeyFrame,
    position: Vector3<f64>,
    mp: &crate::slam::map_point::MapPoint,
    th: f64,
) -> Option<usize> {
    let camera_point = kf.pose().transform_point(&position);
    if camera_point.z < 0.0 {
        return None;
    }
    let inv_z = 1.0 / camera_point.z;
    let cam = &kf.camera;
    let u = cam.fx * camera_point.x * inv_z + cam.cx;
    let v = cam.fy * camera_point.y * inv_z + cam.cy;
    if !(u >= cam.min_x && u < cam.max_x && v >= cam.min_y && v < cam.max_y) {
        return None;
    }
    let u_right = u - cam.bf * inv_z;
    let ray = position - kf.camera_centre();
    let distance = ray.norm();
    if distance < mp.min_distance_invariance() || distance > mp.max_distance_invariance() {
        return None;
    }
    if ray.dot(&mp.normal) < 0.5 * distance {
        return None;
    }
    let predicted = mp.predict_scale(distance, &kf.pyramid);
    let radius = th * kf.pyramid.scale_factors.get(predicted).copied()?;
    let candidates = kf.features_in_area(u, v, radius, 0, None);
    let mut best_distance = 256u32;
    let mut best_index = None;
    for index in candidates {
        let kp = &kf.keypoints[index];
        let level = usize::from(kp.octave);
        if level + 1 < predicted || level > predicted {
            continue;
        }
        let inv_sigma2 = kf.pyramid.inv_level_sigma2.get(level).copied()?;
        let ex = u - f64::from(kp.x);
        let ey = v - f64::from(kp.y);
        let kp_right = kf.u_right[index];
        if kp_right >= 0.0 {
            let er = u_right - kp_right;
            if (ex * ex + ey * ey + er * er) * inv_sigma2 > CHI2_STEREO {
                continue;
            }
        } else if (ex * ex + ey * ey) * inv_sigma2 > 5.99 {
            continue;
        }
        let d = hamming_distance(&mp.descriptor, &kf.descriptors[index]);
        if d < best_distance {
            best_distance = d;
            best_index = Some(index);
        }
    }
    best_index.filter(|_| best_distance <= TH_LOW)
}
