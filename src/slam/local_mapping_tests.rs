//! Tests of local mapping on small hand-made maps: `SearchForTriangulation`, `Fuse`,
//! triangulation of a match, map-point culling and keyframe culling.

use nalgebra::Vector3;

use crate::dataset::Sensor;
use crate::features::vocabulary::{BowVector, FeatureVector};
use crate::features::KeyPoint;
use crate::geometry::{SE3, SO3};
use crate::slam::keyframe::{KeyFrameData, KeyFrameId, ScalePyramid};
use crate::slam::map::Map;
use crate::slam::map_point::MapPointId;
use crate::slam::mapping_search::{
    fundamental_between, fuse, search_for_triangulation, TriangulationSearchOptions,
};

use super::{triangulate_match, LocalMapping, LocalMappingError, LocalMappingParams};
use crate::problems::task::{TaskConfigs, TaskControl};
use crate::slam::keyframe::NewKeyFrame;
use crate::slam::map::MapError;
use crate::slam::optimizer::TaskRunner;

use crate::slam::test_support::{box_world, test_camera as camera, World, TEST_BF as BF};

/// The local-mapping test world: points in ±1.5 × ±1.0 × [3, 6] m.
fn world(n: usize, seed: u64) -> World {
    box_world(n, seed, 1.5, 1.0, seed ^ 0xdead_beef)
}

/// A keyframe at `pose` (`T_cw`) with one keypoint per visible world point (exact projection,
/// octave `octave`, angle 0, the point's descriptor, vocabulary node `point % 3`), stereo
/// coordinates when `stereo`. Returns the data and the world point of each keypoint.
fn view(world: &World, pose: SE3, stereo: bool, octave: u8) -> (KeyFrameData, Vec<usize>) {
    let cam = camera();
    let mut keypoints = Vec::new();
    let mut descriptors = Vec::new();
    let mut u_right = Vec::new();
    let mut depth = Vec::new();
    let mut features = FeatureVector::default();
    let mut bow = BowVector::default();
    let mut point_of = Vec::new();
    for (i, p) in world.points.iter().enumerate() {
        let c = pose.transform_point(p);
        if c.z <= 0.1 {
            continue;
        }
        let u = cam.fx * c.x / c.z + cam.cx;
        let v = cam.fy * c.y / c.z + cam.cy;
        if !((1.0..639.0).contains(&u) && (1.0..479.0).contains(&v)) {
            continue;
        }
        let index = keypoints.len();
        keypoints.push(KeyPoint {
            x: u as f32,
            y: v as f32,
            size: 31.0,
            angle: 0.0,
            response: 1.0,
            octave,
        });
        descriptors.push(world.descriptors[i]);
        u_right.push(if stereo { u - BF / c.z } else { -1.0 });
        depth.push(if stereo { c.z } else { -1.0 });
        features.add_feature((i % 3) as u32, index);
        bow.add_weight((i % 3) as u32, 1.0);
        point_of.push(i);
    }
    bow.normalize_l1();
    (
        KeyFrameData {
            frame_id: 0,
            timestamp: 0.0,
            pose,
            keypoints,
            u_right,
            depth,
            descriptors,
            bow,
            features,
            camera: cam,
            pyramid: ScalePyramid::new(8, 1.2),
        },
        point_of,
    )
}

/// `T_cw` of a camera at world position `centre` with a small yaw.
fn pose_at(centre: Vector3<f64>, yaw: f64) -> SE3 {
    let rotation = SO3::exp(&Vector3::new(0.0, yaw, 0.0));
    let t = -(rotation.matrix() * centre);
    SE3::new(rotation, t)
}

/// A point at its true position observed by `views` (keyframe, keypoint), with normal,
/// depth range and descriptor computed.
fn observed_point(
    map: &mut Map,
    position: Vector3<f64>,
    views: &[(KeyFrameId, usize)],
) -> MapPointId {
    let point = map
        .add_map_point(position, views[0].0)
        .expect("reference exists");
    for (kf, index) in views {
        map.add_observation(point, *kf, *index)
            .expect("keypoint exists");
    }
    map.compute_distinctive_descriptor(point)
        .expect("point exists");
    map.update_normal_and_depth(point).expect("point exists");
    point
}

fn index_of(point_of: &[usize], world_point: usize) -> usize {
    point_of
        .iter()
        .position(|p| *p == world_point)
        .expect("world point visible")
}

#[test]
fn search_for_triangulation_pairs_keypoints_of_the_same_world_point() {
    let w = world(80, 1);
    let mut map = Map::new();
    let (data_a, points_a) = view(&w, pose_at(Vector3::zeros(), 0.0), false, 0);
    let (mut data_b, points_b) = view(&w, pose_at(Vector3::new(0.4, 0.05, 0.0), -0.05), false, 0);
    // Keypoint of world point `off` in B moved 25 px across its epipolar line (vertically,
    // the baseline is mostly horizontal): same descriptor, wrong place.
    let off = points_b[3];
    let off_index = index_of(&points_b, off);
    data_b.keypoints[off_index].y += 25.0;
    let a = map.add_keyframe(data_a).expect("valid keyframe");
    let b = map.add_keyframe(data_b).expect("valid keyframe");
    // A keypoint that already has a map point is not matched again.
    let tracked = points_a[0];
    let tracked_index = index_of(&points_a, tracked);
    let existing = map
        .add_map_point(w.points[tracked], a)
        .expect("reference exists");
    map.add_observation(existing, a, tracked_index)
        .expect("keypoint exists");

    let f12 = fundamental_between(
        map.keyframe(a).expect("in map"),
        map.keyframe(b).expect("in map"),
    )
    .expect("regular intrinsics");
    let matches =
        search_for_triangulation(&map, a, b, &f12, &TriangulationSearchOptions::default())
            .expect("valid keyframes");
    let common = points_a.iter().filter(|p| points_b.contains(p)).count();
    // Every common point but the tracked one and the displaced one.
    assert_eq!(matches.len(), common - 2);
    for m in &matches {
        assert_eq!(points_a[m.index1], points_b[m.index2], "{m:?}");
        assert_ne!(m.index1, tracked_index, "a tracked keypoint was matched");
        assert_ne!(
            points_a[m.index1], off,
            "an off-epipolar keypoint was matched"
        );
    }
    let mut second: Vec<usize> = matches.iter().map(|m| m.index2).collect();
    second.sort_unstable();
    second.dedup();
    assert_eq!(second.len(), matches.len(), "a keypoint of B matched twice");
}

#[test]
fn search_for_triangulation_rotation_check_drops_the_odd_angles() {
    let w = world(60, 2);
    let mut map = Map::new();
    let (data_a, points_a) = view(&w, pose_at(Vector3::zeros(), 0.0), false, 0);
    let (mut data_b, _) = view(&w, pose_at(Vector3::new(0.4, 0.0, 0.0), 0.0), false, 0);
    for kp in data_b.keypoints.iter_mut().take(3) {
        kp.angle = 90.0;
    }
    let a = map.add_keyframe(data_a).expect("valid keyframe");
    let b = map.add_keyframe(data_b).expect("valid keyframe");
    let f12 = fundamental_between(
        map.keyframe(a).expect("in map"),
        map.keyframe(b).expect("in map"),
    )
    .expect("regular intrinsics");
    let plain = search_for_triangulation(&map, a, b, &f12, &TriangulationSearchOptions::default())
        .expect("valid keyframes");
    let checked = search_for_triangulation(
        &map,
        a,
        b,
        &f12,
        &TriangulationSearchOptions {
            only_stereo: false,
            check_orientation: true,
        },
    )
    .expect("valid keyframes");
    assert!(plain.iter().filter(|m| m.index2 < 3).count() == 3);
    assert_eq!(checked.len(), plain.len() - 3);
    assert!(checked.iter().all(|m| m.index2 >= 3));
    assert!(points_a.len() >= plain.len());
}

#[test]
fn fuse_adds_observations_and_merges_duplicates_keeping_the_better_observed_point() {
    let w = world(60, 3);
    let mut map = Map::new();
    let (da, pa) = view(&w, pose_at(Vector3::zeros(), 0.0), false, 0);
    let (db, pb) = view(&w, pose_at(Vector3::new(0.3, 0.0, 0.0), 0.0), false, 0);
    let (dc, pc) = view(&w, pose_at(Vector3::new(0.15, 0.1, 0.0), 0.02), false, 0);
    let (dd, pd) = view(&w, pose_at(Vector3::new(-0.2, 0.0, 0.0), 0.0), false, 0);
    let a = map.add_keyframe(da).expect("valid");
    let b = map.add_keyframe(db).expect("valid");
    let c = map.add_keyframe(dc).expect("valid");
    let (de, pe) = view(&w, pose_at(Vector3::new(0.0, -0.2, 0.0), 0.0), false, 0);
    let d = map.add_keyframe(dd).expect("valid");
    let e = map.add_keyframe(de).expect("valid");
    let shared: Vec<usize> = pa
        .iter()
        .copied()
        .filter(|p| pb.contains(p) && pc.contains(p) && pd.contains(p) && pe.contains(p))
        .collect();
    assert!(shared.len() > 20, "{} shared points", shared.len());
    let mut points = Vec::new();
    for &p in &shared {
        points.push(observed_point(
            &mut map,
            w.points[p],
            &[(a, index_of(&pa, p)), (b, index_of(&pb, p))],
        ));
    }
    // Duplicate of shared[0], seen by C only: fewer observations, so it is replaced.
    let weak = observed_point(
        &mut map,
        w.points[shared[0]],
        &[(c, index_of(&pc, shared[0]))],
    );
    // Duplicate of shared[1], seen by C, D and E: more observations, so it wins.
    let strong = observed_point(
        &mut map,
        w.points[shared[1]],
        &[
            (c, index_of(&pc, shared[1])),
            (d, index_of(&pd, shared[1])),
            (e, index_of(&pe, shared[1])),
        ],
    );
    // A point far off C's view does not fuse.
    let hidden = map
        .add_map_point(Vector3::new(50.0, 0.0, 1.0), a)
        .expect("reference exists");
    let candidates: Vec<Option<MapPointId>> =
        points.iter().copied().chain([hidden]).map(Some).collect();
    let fused = fuse(&mut map, c, &candidates, 3.0).expect("valid keyframe");
    assert_eq!(fused, shared.len());
    assert!(map.is_point_bad(weak));
    assert_eq!(map.replaced(weak), Some(points[0]));
    assert!(map.is_point_bad(points[1]));
    assert_eq!(map.replaced(points[1]), Some(strong));
    let kf_c = map.keyframe(c).expect("in map");
    assert_eq!(kf_c.map_point(index_of(&pc, shared[0])), Some(points[0]));
    assert_eq!(kf_c.map_point(index_of(&pc, shared[1])), Some(strong));
    for (k, &p) in shared.iter().enumerate().skip(2) {
        assert_eq!(kf_c.map_point(index_of(&pc, p)), Some(points[k]));
        assert_eq!(
            map.map_point(points[k]).expect("kept").index_in(c),
            Some(index_of(&pc, p))
        );
    }
    // The merged point took over the observations of the replaced one.
    let merged = map.map_point(strong).expect("kept");
    assert!(merged.index_in(a).is_some() && merged.index_in(b).is_some());
    assert!(map
        .map_point(hidden)
        .expect("untouched")
        .observations()
        .is_empty());
    // Fusing again finds nothing new to do for points already in C.
    let again: Vec<Option<MapPointId>> = vec![Some(points[0]), Some(strong)];
    assert_eq!(fuse(&mut map, c, &again, 3.0).expect("valid"), 0);
}

#[test]
fn triangulation_recovers_the_point_and_rejects_low_parallax_and_wrong_pairs() {
    let w = world(30, 4);
    let mut map = Map::new();
    let (da, pa) = view(&w, pose_at(Vector3::zeros(), 0.0), false, 0);
    let (db, pb) = view(&w, pose_at(Vector3::new(0.5, 0.0, 0.1), -0.05), false, 0);
    let (dc, pc) = view(&w, pose_at(Vector3::new(0.002, 0.0, 0.0), 0.0), false, 0);
    let a = map.add_keyframe(da).expect("valid");
    let b = map.add_keyframe(db).expect("valid");
    let c = map.add_keyframe(dc).expect("valid");
    let (ka, kb, kc) = (
        map.keyframe(a).expect("in map"),
        map.keyframe(b).expect("in map"),
        map.keyframe(c).expect("in map"),
    );
    let p = pa[0];
    let x = triangulate_match(ka, kb, index_of(&pa, p), index_of(&pb, p)).expect("triangulates");
    assert!((x - w.points[p]).norm() < 1e-4, "{x} vs {}", w.points[p]);
    // 2 mm of baseline: parallax far below 1.15°, no stereo to fall back on.
    assert!(triangulate_match(ka, kc, index_of(&pa, p), index_of(&pc, p)).is_none());
    // Two different world points do not reproject.
    let q = pb
        .iter()
        .copied()
        .find(|q| *q != p && pa.contains(q))
        .expect("another point");
    assert!(triangulate_match(ka, kb, index_of(&pa, p), index_of(&pb, q)).is_none());
}

#[test]
fn low_parallax_stereo_pairs_take_the_stereo_unprojection() {
    let w = world(30, 5);
    let mut map = Map::new();
    let (da, pa) = view(&w, pose_at(Vector3::zeros(), 0.0), true, 0);
    let (dc, pc) = view(&w, pose_at(Vector3::new(0.002, 0.0, 0.0), 0.0), true, 0);
    let a = map.add_keyframe(da).expect("valid");
    let c = map.add_keyframe(dc).expect("valid");
    let p = pa[2];
    let x = triangulate_match(
        map.keyframe(a).expect("in map"),
        map.keyframe(c).expect("in map"),
        index_of(&pa, p),
        index_of(&pc, p),
    )
    .expect("stereo unprojection");
    assert!((x - w.points[p]).norm() < 1e-4, "{x} vs {}", w.points[p]);
}

#[test]
fn map_point_culling_follows_found_ratio_observations_and_age() {
    let w = world(10, 6);
    let mut map = Map::new();
    let mut ids = Vec::new();
    let mut point_of = Vec::new();
    for k in 0..5 {
        let (data, points) = view(
            &w,
            pose_at(Vector3::new(0.1 * k as f64, 0.0, 0.0), 0.0),
            false,
            0,
        );
        ids.push(map.add_keyframe(data).expect("valid"));
        point_of.push(points);
    }
    let at = |k: usize, p: usize| (ids[k], index_of(&point_of[k], p));
    // All created at keyframe 1.
    let low_ratio = observed_point(&mut map, w.points[0], &[at(1, 0), at(0, 0), at(2, 0)]);
    map.map_point_mut(low_ratio)
        .expect("exists")
        .increase_visible(9);
    let few = observed_point(&mut map, w.points[1], &[at(1, 1), at(0, 1)]);
    let good = observed_point(&mut map, w.points[2], &[at(1, 2), at(0, 2), at(2, 2)]);
    let mut mapping = LocalMapping::new(LocalMappingParams::new(Sensor::Monocular));
    mapping.recent_points = vec![low_ratio, few, good];

    assert_eq!(mapping.map_point_culling(&mut map, ids[2]).expect("ok"), 1);
    assert!(map.is_point_bad(low_ratio));
    assert_eq!(mapping.recent_points(), &[few, good]);
    assert_eq!(mapping.map_point_culling(&mut map, ids[3]).expect("ok"), 1);
    assert!(
        map.is_point_bad(few),
        "two observations two keyframes later"
    );
    assert_eq!(mapping.recent_points(), &[good]);
    assert_eq!(mapping.map_point_culling(&mut map, ids[4]).expect("ok"), 0);
    assert!(!map.is_point_bad(good));
    assert!(
        mapping.recent_points().is_empty(),
        "dropped after three keyframes"
    );

    // Stereo / RGB-D needs more than three observations.
    let three = observed_point(&mut map, w.points[3], &[at(1, 3), at(0, 3), at(2, 3)]);
    let mut stereo = LocalMapping::new(LocalMappingParams::new(Sensor::RgbD));
    stereo.recent_points = vec![three];
    assert_eq!(stereo.map_point_culling(&mut map, ids[3]).expect("ok"), 1);
    assert!(map.is_point_bad(three));
    stereo.recent_points = vec![good];
    stereo.reset();
    assert!(stereo.recent_points().is_empty());
}

/// Five keyframes seeing the same 40 points; keyframe `coarse_from` onwards sees them at
/// octave 3 (the earlier ones at octave 0).
fn redundant_map(coarse_from: usize) -> (Map, Vec<KeyFrameId>) {
    let w = world(40, 7);
    let mut map = Map::new();
    let mut ids = Vec::new();
    let mut views = Vec::new();
    for k in 0..5 {
        let octave = if k >= coarse_from { 3 } else { 0 };
        let (data, points) = view(
            &w,
            pose_at(Vector3::new(0.02 * k as f64, 0.0, 0.0), 0.0),
            false,
            octave,
        );
        ids.push(map.add_keyframe(data).expect("valid"));
        views.push(points);
    }
    for p in 0..w.points.len() {
        if views.iter().all(|v| v.contains(&p)) {
            let obs: Vec<(KeyFrameId, usize)> =
                (0..5).map(|k| (ids[k], index_of(&views[k], p))).collect();
            observed_point(&mut map, w.points[p], &obs);
        }
    }
    for id in &ids {
        map.update_connections(*id).expect("in map");
    }
    (map, ids)
}

#[test]
fn keyframe_culling_erases_redundant_keyframes_but_never_the_first() {
    let (mut map, ids) = redundant_map(5);
    let mut mapping = LocalMapping::new(LocalMappingParams::new(Sensor::Monocular));
    let culled = mapping.keyframe_culling(&mut map, ids[4]).expect("ok");
    // Keyframe 1: every point seen by 4 others; keyframe 2 (after 1 is gone) by 3 others;
    // keyframe 3 then by only 2 others (observation count 3 is not > 3).
    assert_eq!(culled, vec![ids[1], ids[2]]);
    assert!(map.keyframe(ids[0]).is_ok() && map.keyframe(ids[3]).is_ok());
    assert!(map.keyframe(ids[1]).is_err());
}

#[test]
fn keyframe_culling_only_counts_observations_at_the_same_or_finer_scale() {
    // Keyframes 0 and 1 see the points at octave 0, keyframes 2–4 at octave 3: for
    // keyframe 1 only keyframe 0 is at a comparable scale, so it stays.
    let (mut map, ids) = redundant_map(2);
    let mut mapping = LocalMapping::new(LocalMappingParams::new(Sensor::Monocular));
    let culled = mapping.keyframe_culling(&mut map, ids[4]).expect("ok");
    assert!(!culled.contains(&ids[1]), "{culled:?}");
    assert!(culled.contains(&ids[2]), "{culled:?}");
}

#[test]
fn an_unknown_or_erased_keyframe_is_an_error_naming_it() {
    let (mut map, ids) = redundant_map(5);
    let mut mapping = LocalMapping::new(LocalMappingParams::new(Sensor::Monocular));
    let mut runner = TaskRunner::new(TaskConfigs::default(), false);
    let control = TaskControl::default();
    let unknown = NewKeyFrame {
        id: KeyFrameId(99),
        points_created_by_tracking: Vec::new(),
    };
    let error = mapping
        .process_keyframe(&mut map, &unknown, &mut runner, &control)
        .expect_err("no such keyframe");
    assert!(matches!(
        error,
        LocalMappingError::Map(MapError::NoKeyFrame(KeyFrameId(99)))
    ));
    assert!(error.to_string().contains("KeyFrameId(99)"), "{error}");
    assert!(map.set_bad_keyframe(ids[2]).expect("in map"));
    let erased = NewKeyFrame {
        id: ids[2],
        points_created_by_tracking: Vec::new(),
    };
    assert!(mapping
        .process_keyframe(&mut map, &erased, &mut runner, &control)
        .is_err());
    assert!(runner.calls().is_empty());
}

#[test]
fn a_queued_keyframe_skips_fusion_local_ba_and_keyframe_culling() {
    let (mut map, ids) = redundant_map(5);
    let mut mapping = LocalMapping::new(LocalMappingParams::new(Sensor::Monocular));
    let mut runner = TaskRunner::new(TaskConfigs::default(), false);
    let control = TaskControl::default();
    let newest = NewKeyFrame {
        id: ids[4],
        points_created_by_tracking: Vec::new(),
    };
    let queued = mapping
        .process_keyframe_with_queue(&mut map, &newest, &mut runner, &control, 1)
        .expect("runs");
    assert!(queued.local_ba.is_none() && queued.culled_keyframes.is_empty());
    assert!(runner.calls().is_empty());
    assert!(map.database().contains(ids[0]) && map.database().contains(ids[4]));
    let full = mapping
        .process_keyframe(&mut map, &newest, &mut runner, &control)
        .expect("runs");
    assert!(full.local_ba.is_some());
    assert_eq!(full.culled_keyframes, vec![ids[1], ids[2]]);
    assert_eq!(runner.calls().len(), 1);
    assert_eq!(runner.calls()[0].site.keyframe, Some(ids[4].0));
    assert_eq!(
        runner.site().keyframe,
        None,
        "the runner's site is restored"
    );
}
