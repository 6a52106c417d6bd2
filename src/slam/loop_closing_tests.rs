//! Tests of the loop closer on a small hand-made map with a planted loop: two keyframes at
//! their true poses (the loop side), three keyframes that drifted by one rigid transform W
//! (their points are duplicates of the loop side's points, moved by W), and a [`LoopMatch`]
//! carrying the true pose of the last keyframe, as the detector would compute it.

use std::collections::BTreeMap;

use nalgebra::Vector3;

use super::*;
use crate::features::vocabulary::{BowVector, FeatureVector};
use crate::features::KeyPoint;
use crate::geometry::SO3;
use crate::problems::task::{TaskConfigs, TaskSolverConfig};
use crate::slam::keyframe::{KeyFrameData, ScalePyramid};
use crate::solver::{Method, Schedule};

use crate::slam::test_support::{box_world, test_camera as camera, World, TEST_BF as BF};

/// The loop-closing test world: points in ±2.0 × ±1.5 × [3, 6] m.
fn world(n: usize, seed: u64) -> World {
    box_world(n, seed, 2.0, 1.5, seed ^ 0x5eed)
}

/// `T_cw` of a camera at `centre` with yaw `yaw`.
fn pose_at(centre: Vector3<f64>, yaw: f64) -> SE3 {
    let rotation = SO3::exp(&Vector3::new(0.0, yaw, 0.0));
    SE3::new(rotation, -(rotation.matrix() * centre))
}

/// A keyframe whose keypoints are the exact projections of the world points seen from
/// `truth` but whose pose estimate is `estimate`; returns it with the world point of each
/// keypoint.
fn add_view(
    map: &mut Map,
    w: &World,
    truth: SE3,
    estimate: SE3,
    stereo: bool,
) -> (KeyFrameId, Vec<usize>) {
    let cam = camera();
    let mut data = KeyFrameData {
        frame_id: 0,
        timestamp: 0.0,
        pose: estimate,
        keypoints: Vec::new(),
        u_right: Vec::new(),
        depth: Vec::new(),
        descriptors: Vec::new(),
        bow: BowVector::default(),
        features: FeatureVector::default(),
        camera: cam,
        pyramid: ScalePyramid::new(8, 1.2),
    };
    let mut point_of = Vec::new();
    for (i, p) in w.points.iter().enumerate() {
        let c = truth.transform_point(p);
        if c.z <= 0.1 {
            continue;
        }
        let u = cam.fx * c.x / c.z + cam.cx;
        let v = cam.fy * c.y / c.z + cam.cy;
        if !((1.0..639.0).contains(&u) && (1.0..479.0).contains(&v)) {
            continue;
        }
        data.keypoints.push(KeyPoint {
            x: u as f32,
            y: v as f32,
            size: 31.0,
            angle: 0.0,
            response: 1.0,
            octave: 0,
        });
        data.descriptors.push(w.descriptors[i]);
        data.u_right.push(if stereo { u - BF / c.z } else { -1.0 });
        data.depth.push(if stereo { c.z } else { -1.0 });
        point_of.push(i);
    }
    let id = map.add_keyframe(data).expect("consistent keyframe data");
    (id, point_of)
}

struct Planted {
    map: Map,
    loop_match: LoopMatch,
    truth: Vec<SE3>,
    early_point_of: BTreeMap<usize, MapPointId>,
}

/// Keyframes 0, 1 at their true poses (the loop side), 2, 3, 4 drifted by W; keyframe 4 is
/// back at keyframe 0's place. Points seen by ≥ 2 of {0, 1, 2} are created at their true
/// position (keyframe 2 sees them through its drifted pose, the bridge of the drift), points
/// seen by 3 and 4 at W·X. The spanning tree is the chain 0 ← 1 ← 2 ← 3 ← 4.
fn planted_loop(stereo: bool) -> Planted {
    let w = world(400, 7);
    let truth = vec![
        pose_at(Vector3::new(0.0, 0.0, 0.0), 0.0),
        pose_at(Vector3::new(0.3, 0.0, 0.0), 0.03),
        pose_at(Vector3::new(0.6, 0.0, 0.1), 0.06),
        pose_at(Vector3::new(0.3, 0.02, 0.05), 0.03),
        pose_at(Vector3::new(0.02, 0.0, 0.03), 0.005),
    ];
    let drift = SE3::new(
        SO3::exp(&Vector3::new(0.0, 0.04, 0.01)),
        Vector3::new(0.12, -0.02, 0.06),
    );
    let mut map = Map::new();
    let mut views = Vec::new();
    for (k, pose) in truth.iter().enumerate() {
        let estimate = if k < 2 {
            *pose
        } else {
            *pose * drift.inverse()
        };
        views.push(add_view(&mut map, &w, *pose, estimate, stereo));
    }
    let index_in = |k: usize, point: usize| views[k].1.iter().position(|p| *p == point);
    let mut early_point_of = BTreeMap::new();
    for (i, x) in w.points.iter().enumerate() {
        let early: Vec<(KeyFrameId, usize)> = (0..3)
            .filter_map(|k| index_in(k, i).map(|index| (views[k].0, index)))
            .collect();
        if early.len() >= 2 {
            let point = map.add_map_point(*x, early[0].0).expect("reference");
            for (kf, index) in &early {
                map.add_observation(point, *kf, *index).expect("keypoint");
            }
            early_point_of.insert(i, point);
        }
        let late: Vec<(KeyFrameId, usize)> = (3..5)
            .filter_map(|k| index_in(k, i).map(|index| (views[k].0, index)))
            .collect();
        if late.len() == 2 {
            let point = map
                .add_map_point(drift.transform_point(x), late[0].0)
                .expect("reference");
            for (kf, index) in &late {
                map.add_observation(point, *kf, *index).expect("keypoint");
            }
        }
    }
    for point in map.map_points() {
        map.compute_distinctive_descriptor(point).expect("point");
        map.update_normal_and_depth(point).expect("point");
    }
    for k in 0..5 {
        map.update_connections(KeyFrameId(k)).expect("keyframe");
    }
    for k in 1..5 {
        map.change_parent(KeyFrameId(k), KeyFrameId(k - 1))
            .expect("keyframes");
    }
    let current = views[4].0;
    let current_matches = views[4]
        .1
        .iter()
        .map(|world_point| {
            index_in(0, *world_point).and_then(|_| early_point_of.get(world_point).copied())
        })
        .collect();
    let loop_map_points: Vec<MapPointId> = early_point_of.values().copied().collect();
    let loop_match = LoopMatch {
        current,
        loop_keyframe: views[0].0,
        s_cw: Sim3::from_se3(&truth[4], 1.0),
        current_matches,
        loop_map_points,
        inliers: 50,
        matched_points: 80,
    };
    Planted {
        map,
        loop_match,
        truth,
        early_point_of,
    }
}

fn centre_error(map: &Map, keyframe: usize, truth: &SE3) -> f64 {
    let kf = map.keyframe(KeyFrameId(keyframe as u32)).expect("keyframe");
    (kf.camera_centre() - truth.inverse().translation()).norm()
}

fn correct(
    planted: &mut Planted,
    params: LoopClosingParams,
    configs: TaskConfigs,
) -> (LoopEvent, TaskRunner) {
    let mut closer = LoopCloser::new(params);
    let mut tasks = TaskRunner::new(configs, false);
    let mut event = LoopEvent::new(planted.loop_match.current, 0);
    closer
        .correct_loop(
            &mut planted.map,
            &planted.loop_match,
            &mut tasks,
            &mut event,
        )
        .expect("the correction runs");
    (event, tasks)
}

#[test]
fn correcting_a_planted_loop_moves_the_drifted_side_back_and_fuses_the_duplicates() {
    let mut planted = planted_loop(false);
    let before_error = centre_error(&planted.map, 4, &planted.truth[4]);
    let points_before = planted.map.map_point_count();
    let (event, tasks) = correct(
        &mut planted,
        LoopClosingParams::for_sensor(Sensor::Monocular, 0),
        TaskConfigs::default(),
    );
    let after_error = centre_error(&planted.map, 4, &planted.truth[4]);
    eprintln!("centre error of keyframe 4: {before_error:.4} -> {after_error:.4}; event {event:?}");
    assert!(before_error > 0.1, "the drift is planted: {before_error}");
    assert!(after_error < 0.02, "corrected: {after_error}");
    assert!(
        (event.correction_translation - before_error).abs() < 1e-9,
        "the correction size is the move of the current keyframe"
    );
    assert!(event.correction_rotation_deg > 1.0);
    assert!(event.failures.is_empty(), "{:?}", event.failures);
    assert!(event.fused_points > 20, "fused {}", event.fused_points);
    assert!(planted.map.map_point_count() < points_before);
    // The loop keyframe's points are now the current keyframe's.
    let kf4 = planted.map.keyframe(KeyFrameId(4)).expect("current");
    let shared = kf4
        .map_point_matches()
        .iter()
        .flatten()
        .filter(|p| planted.early_point_of.values().any(|e| e == *p))
        .count();
    assert!(shared > 20, "{shared} loop points in the current keyframe");
    let loop_kf = planted.map.keyframe(KeyFrameId(0)).expect("loop keyframe");
    assert!(loop_kf.loop_edges().contains(&KeyFrameId(4)));
    assert!(
        loop_kf.weight(KeyFrameId(4)) > 0,
        "connected across the loop"
    );
    let kinds: Vec<TaskKind> = tasks.calls().iter().map(|c| c.report.task).collect();
    assert_eq!(kinds, vec![TaskKind::EssentialGraph]);
    assert_eq!(
        event.task_outcomes.get("essential_graph"),
        Some(&TaskOutcome::Completed)
    );
    assert!(event.essential_graph_edges >= 5);
}

#[test]
fn the_rotation_graph_runs_first_when_enabled() {
    let mut planted = planted_loop(true);
    let params = LoopClosingParams {
        rotation_graph: true,
        ..LoopClosingParams::for_sensor(Sensor::RgbD, 0)
    };
    let (event, tasks) = correct(&mut planted, params, TaskConfigs::default());
    let kinds: Vec<TaskKind> = tasks.calls().iter().map(|c| c.report.task).collect();
    assert_eq!(
        kinds,
        vec![TaskKind::RotationGraph, TaskKind::EssentialGraph]
    );
    assert!(event.task_ms.contains_key("rotation_graph"));
    let after_error = centre_error(&planted.map, 4, &planted.truth[4]);
    assert!(after_error < 0.02, "corrected: {after_error}");
}

#[test]
fn gauss_newton_on_a_fixed_scale_essential_graph_is_a_reported_failure() {
    let mut planted = planted_loop(true);
    let mut configs = TaskConfigs::default();
    *configs.get_mut(TaskKind::EssentialGraph) =
        TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
    let (event, tasks) = correct(
        &mut planted,
        LoopClosingParams::for_sensor(Sensor::RgbD, 0),
        configs,
    );
    assert_eq!(tasks.calls().len(), 1, "the failed call is logged");
    assert_eq!(tasks.calls()[0].report.method, Method::GaussNewton);
    assert_eq!(
        event.task_outcomes.get("essential_graph"),
        Some(&TaskOutcome::SolverFailed)
    );
    assert!(
        event.failures.iter().any(|f| f.contains("essential_graph")),
        "{:?}",
        event.failures
    );
    // The map keeps the corrected neighbourhood poses (from before the call).
    let current = planted.map.keyframe(KeyFrameId(4)).expect("current");
    let difference = (current.pose().inverse() * planted.truth[4]).log().norm();
    assert!(difference < 1e-9, "{difference}");
    assert!(planted
        .map
        .keyframe(KeyFrameId(0))
        .expect("loop")
        .loop_edges()
        .contains(&KeyFrameId(4)));
}

#[test]
fn the_essential_graph_has_the_tree_the_loop_pair_and_fixes_the_loop_keyframe() {
    let planted = planted_loop(false);
    let map = &planted.map;
    let corrected = BTreeMap::new();
    let mut loop_connections = BTreeMap::new();
    loop_connections.insert(
        KeyFrameId(4),
        [KeyFrameId(0)].into_iter().collect::<BTreeSet<_>>(),
    );
    let graph = essential_graph_input(
        map,
        &EssentialGraphSpec {
            loop_keyframe: KeyFrameId(0),
            current: KeyFrameId(4),
            corrected: &corrected,
            non_corrected: &corrected,
            loop_connections: &loop_connections,
            fix_scale: false,
            sim3_maps: Sim3Maps::Exact,
        },
    )
    .expect("exports");
    assert_eq!(graph.input.fixed, 0);
    assert_eq!(graph.keyframes.len(), 5);
    let count = |kind: GraphEdgeKind| graph.input.edges.iter().filter(|e| e.kind == kind).count();
    assert_eq!(count(GraphEdgeKind::SpanningTree), 4);
    assert_eq!(
        count(GraphEdgeKind::Loop),
        1,
        "the (current, loop) pair whatever its weight"
    );
    assert_eq!(graph.input.edges[0].i, 4);
    assert_eq!(graph.input.edges[0].j, 0);
    for edge in &graph.input.edges {
        if edge.kind == GraphEdgeKind::Covisibility {
            assert!(edge.j < edge.i, "covisibility edges go to lower ids");
        }
    }
}

#[test]
fn a_global_ba_result_propagates_to_keyframes_and_points_created_meanwhile() {
    let mut planted = planted_loop(false);
    let map = &mut planted.map;
    // A job over keyframes 0..=3 only: erase keyframe 4's view of the map by making the job
    // first and then treating keyframe 4 as created during the global BA.
    let job = GlobalBaJob::from_map(map, KeyFrameId(3), 10).expect("job");
    // Pretend keyframe 4 was not in the copy.
    let position = job
        .mapping
        .keyframes
        .iter()
        .position(|k| *k == KeyFrameId(4))
        .expect("in the job");
    let mut job = job;
    job.mapping.keyframes.remove(position);
    job.input.scene.keyframes.remove(position);
    // The "optimised" result moves keyframe 3 by a known correction, the rest unchanged.
    let correction = SE3::new(
        SO3::exp(&Vector3::new(0.0, 0.02, 0.0)),
        Vector3::new(0.05, 0.0, 0.0),
    );
    let mut keyframes = job.input.scene.keyframes.clone();
    let index3 = job
        .mapping
        .keyframes
        .iter()
        .position(|k| *k == KeyFrameId(3))
        .expect("in the job");
    let old3 = *map.keyframe(KeyFrameId(3)).expect("kf").pose();
    let new3 = old3 * correction;
    keyframes[index3] = new3.to_storage();
    let output = GlobalBaOutput {
        keyframes,
        points: job.input.scene.points.clone(),
        optimized_points: vec![false; job.mapping.points.len()],
    };
    let old4 = *map.keyframe(KeyFrameId(4)).expect("kf").pose();
    let point4 = map
        .map_points()
        .into_iter()
        .find(|p| {
            map.map_point(*p)
                .is_ok_and(|mp| mp.reference_keyframe() == KeyFrameId(3))
        })
        .expect("a point referenced by keyframe 3");
    let old_position = map.map_point(point4).expect("point").position;
    let propagated = apply_global_ba(map, &job, &output).expect("applies");
    assert_eq!(propagated, 1, "keyframe 4 followed its parent");
    let new4 = *map.keyframe(KeyFrameId(4)).expect("kf").pose();
    let expected4 = old4 * old3.inverse() * new3;
    assert!((new4.inverse() * expected4).log().norm() < 1e-12);
    let moved = map.map_point(point4).expect("point").position;
    let expected = new3
        .inverse()
        .transform_point(&old3.transform_point(&old_position));
    assert!((moved - expected).norm() < 1e-12);
    let kf0 = map.keyframe(KeyFrameId(0)).expect("kf");
    assert!((kf0.pose().inverse() * planted.truth[0]).log().norm() < 1e-12);
}

#[test]
fn fusing_with_the_true_similarity_finds_the_duplicates() {
    let mut planted = planted_loop(false);
    let points = planted.loop_match.loop_map_points.clone();
    let s_cw = Sim3::from_se3(&planted.truth[4], 1.0);
    let (fused, replacements) =
        fuse_with_similarity(&mut planted.map, KeyFrameId(4), &s_cw, &points, 4.0).expect("fuses");
    let replaced = replacements.iter().flatten().count();
    assert!(
        fused > 20 && replaced > 20,
        "{fused} fused, {replaced} to replace"
    );
    // With the drifted pose the projections miss.
    let drifted = Sim3::from_se3(planted.map.keyframe(KeyFrameId(4)).expect("kf").pose(), 1.0);
    let mut planted = planted_loop(false);
    let (fused_drifted, _) =
        fuse_with_similarity(&mut planted.map, KeyFrameId(4), &drifted, &points, 4.0)
            .expect("fuses");
    assert!(fused_drifted < fused / 4, "{fused_drifted} vs {fused}");
}
