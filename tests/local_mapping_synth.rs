//! Local mapping on keyframes built from rendered synthetic frames (`desk`, exact depth) at
//! their ground-truth poses: the first keyframe gets map points for every other keypoint from
//! the rendered depth, each later keyframe is "tracked" by projecting the map into it
//! (`Fuse`, which adds the observations as tracking's hand-over does), then
//! `LocalMapping::process_keyframe` runs. Checks: triangulated points lie close to the true
//! 3-D points (from the rendered depth), points planted with wrong positions are culled, the
//! local BA runs through the `TaskRunner` (its call log names the keyframe) and keeps the
//! ground-truth poses, and the map stays consistent.

mod support;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::{Matrix4, Vector3};
use slamopt::dataset::frames::{decode_depth, decode_grey};
use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use slamopt::dataset::Sensor;
use slamopt::eval::{read_trajectory, TrajectoryFormat};
use slamopt::features::{ImageView, OrbExtractor, OrbParams};
use slamopt::geometry::{RadTan, SE3};
use slamopt::problems::task::{TaskConfigs, TaskControl, TaskKind};
use slamopt::slam::frame::{DepthMap, Frame, FrameCamera};
use slamopt::slam::keyframe::{
    KeyFrameCamera, KeyFrameData, KeyFrameId, NewKeyFrame, ScalePyramid,
};
use slamopt::slam::local_mapping::{LocalMapping, LocalMappingParams, MappingReport};
use slamopt::slam::map::Map;
use slamopt::slam::map_point::MapPointId;
use slamopt::slam::mapping_search::fuse;
use slamopt::slam::optimizer::{CallSite, TaskRunner};

/// Frames used as keyframes.
const KEYFRAME_FRAMES: [usize; 6] = [0, 4, 8, 12, 16, 20];

/// The synthetic desk sequence (RGB-D layout), generated once per test binary.
fn sequence() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("local-mapping-desk");
        let _ = std::fs::remove_dir_all(&dir);
        let options = SynthOptions {
            scene: SceneKind::Desk,
            frames: Some(KEYFRAME_FRAMES[KEYFRAME_FRAMES.len() - 1] + 1),
            stereo: false,
            ..SynthOptions::default()
        };
        synth::generate(&options, &dir).expect("synthetic desk renders");
        dir
    })
}

/// Ground-truth world-to-camera poses of every frame.
fn ground_truth() -> Vec<SE3> {
    let trajectory = read_trajectory(&sequence().join("groundtruth.txt"), TrajectoryFormat::Tum)
        .expect("TUM ground truth");
    trajectory
        .poses
        .iter()
        .map(|p| {
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&p.rotation);
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(&p.translation);
            SE3::from_matrix(&m).inverse()
        })
        .collect()
}

fn camera() -> FrameCamera {
    FrameCamera::new(
        synth::camera(),
        RadTan::new(0.0, 0.0, 0.0, 0.0, 0.0),
        synth::STEREO_BF,
        40.0,
    )
}

/// The RGB-D frame `index` at its ground-truth pose, with BoW.
fn frame(index: usize, extractor: &mut OrbExtractor, pose_cw: SE3) -> Frame {
    let grey = decode_grey(&sequence().join(format!("rgb/{}.png", synth::stamp_text(index))))
        .expect("rgb decodes");
    let depth = decode_depth(
        &sequence().join(format!("depth/{}.png", synth::stamp_text(index))),
        synth::DEPTH_FACTOR,
    )
    .expect("depth decodes");
    let view = ImageView::new(grey.width as usize, grey.height as usize, &grey.pixels)
        .expect("valid image");
    let mut frame = Frame::rgbd(
        index as u64,
        view,
        DepthMap::Metres(&depth.metres),
        index as f64 / synth::FRAME_RATE,
        extractor,
        &camera(),
    )
    .expect("frame builds");
    frame.compute_bow(support::slam::vocabulary());
    frame.set_pose(pose_cw);
    frame
}

/// Keyframe data of `frame`; monocular drops the depth and right coordinates.
fn keyframe_data(frame: &Frame, sensor: Sensor) -> KeyFrameData {
    let stereo = sensor != Sensor::Monocular;
    let n = frame.len();
    let bounds = frame.bounds();
    let pinhole = frame.camera().pinhole;
    let scale = frame.scale();
    KeyFrameData {
        frame_id: frame.id(),
        timestamp: frame.timestamp(),
        pose: *frame.pose().expect("pose set"),
        keypoints: frame.undistorted_keypoints().to_vec(),
        u_right: if stereo {
            frame.u_right().iter().map(|u| f64::from(*u)).collect()
        } else {
            vec![-1.0; n]
        },
        depth: if stereo {
            frame.depth().iter().map(|d| f64::from(*d)).collect()
        } else {
            vec![-1.0; n]
        },
        descriptors: frame.descriptors().to_vec(),
        bow: frame.bow_vector().expect("bow computed").clone(),
        features: frame.feature_vector().expect("bow computed").clone(),
        camera: KeyFrameCamera {
            fx: pinhole.fx,
            fy: pinhole.fy,
            cx: pinhole.cx,
            cy: pinhole.cy,
            bf: if stereo { frame.camera().bf } else { 0.0 },
            min_x: f64::from(bounds.min_x),
            max_x: f64::from(bounds.max_x),
            min_y: f64::from(bounds.min_y),
            max_y: f64::from(bounds.max_y),
        },
        pyramid: ScalePyramid::new(scale.levels(), f64::from(scale.scale_factor)),
    }
}

/// The true world point of keypoint `index` of `frame` (rendered depth, ground-truth pose).
fn true_point(frame: &Frame, index: usize) -> Option<Vector3<f64>> {
    frame.unproject_stereo(index)
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn percentile(mut values: Vec<f64>, q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * q).round() as usize]
}

/// Every keypoint → point link has its back-link; every observation its keypoint.
fn check_consistency(map: &Map) {
    for kf_id in map.keyframes_in_map() {
        let kf = map.keyframe(kf_id).expect("listed");
        for (index, slot) in kf.map_point_matches().iter().enumerate() {
            if let Some(p) = slot {
                let mp = map.map_point(*p).expect("linked point exists");
                assert_eq!(
                    mp.index_in(kf_id),
                    Some(index),
                    "{p:?} back-link to {kf_id:?}"
                );
            }
        }
    }
    for p in map.map_points() {
        for (kf, index) in map.map_point(p).expect("listed").observations() {
            let keyframe = map.keyframe(*kf).expect("observing keyframe in map");
            assert_eq!(keyframe.map_point(*index), Some(p), "{p:?} seen by {kf:?}");
        }
    }
}

struct Run {
    reports: Vec<MappingReport>,
    /// Triangulation errors (metres) of the new points against the rendered depth.
    errors: Vec<f64>,
    /// Depth of those points in their first keyframe, metres.
    depths: Vec<f64>,
    planted: Vec<MapPointId>,
    map: Map,
    runner: TaskRunner,
    keyframes: Vec<KeyFrameId>,
    poses: Vec<SE3>,
}

fn run(sensor: Sensor) -> Run {
    let poses = ground_truth();
    let mut extractor = OrbExtractor::new(OrbParams::default()).expect("default ORB parameters");
    let mut map = Map::new();
    let mut runner = TaskRunner::new(TaskConfigs::default(), false);
    let mut mapping = LocalMapping::new(LocalMappingParams::new(sensor));
    let control = TaskControl::default();
    let mut frames = Vec::new();
    let mut keyframes = Vec::new();
    let mut reports = Vec::new();
    let (mut errors, mut depths) = (Vec::new(), Vec::new());
    let mut planted = Vec::new();
    for (step, &index) in KEYFRAME_FRAMES.iter().enumerate() {
        runner.set_site(CallSite {
            frame_index: index,
            keyframe: None,
        });
        let f = frame(index, &mut extractor, poses[index]);
        let id = map
            .add_keyframe(keyframe_data(&f, sensor))
            .expect("keyframe data is consistent");
        let mut created_by_tracking = Vec::new();
        if step == 0 {
            // The initial map: every other keypoint with depth, at its true position.
            for i in (0..f.len()).step_by(2) {
                if let Some(x) = true_point(&f, i) {
                    let p = map.add_map_point(x, id).expect("keyframe in map");
                    map.add_observation(p, id, i).expect("keypoint exists");
                    map.update_normal_and_depth(p).expect("point exists");
                    map.compute_distinctive_descriptor(p).expect("point exists");
                }
            }
        } else {
            // "Tracking": project the whole map into the new keyframe.
            let all: Vec<Option<MapPointId>> = map.map_points().into_iter().map(Some).collect();
            let tracked = fuse(&mut map, id, &all, 3.0).expect("keyframe in map");
            assert!(
                tracked > 50,
                "frame {index}: only {tracked} map points tracked"
            );
        }
        if step == 2 {
            // Planted points on unassociated keypoints, as if tracking had created them, that
            // tracking predicted visible in 10 frames but found in only 1 (ratio 0.1 < 0.25).
            let free: Vec<usize> = (0..f.len())
                .filter(|i| map.keyframe(id).expect("in map").map_point(*i).is_none())
                .filter(|i| true_point(&f, *i).is_some())
                .take(12)
                .collect();
            for i in free {
                let x = true_point(&f, i).expect("has depth");
                let p = map.add_map_point(x, id).expect("keyframe in map");
                map.add_observation(p, id, i).expect("keypoint exists");
                map.map_point_mut(p).expect("exists").increase_visible(9);
                created_by_tracking.push(p);
                planted.push(p);
            }
        }
        let before = map.map_points().last().map_or(0, |p| p.0 + 1);
        let report = mapping
            .process_keyframe(
                &mut map,
                &NewKeyFrame {
                    id,
                    points_created_by_tracking: created_by_tracking,
                },
                &mut runner,
                &control,
            )
            .expect("local mapping runs");
        frames.push(f);
        keyframes.push(id);
        let f = frames.last().expect("just pushed");
        // New points of this keyframe still in the map, against the rendered depth of the
        // keypoint that created them, when the rendered depths of all its observations agree
        // on one surface point (not across a depth edge, where the keypoint's depth pixel may
        // lie on the other side).
        let (mut all_new, checked_before) = (0, errors.len());
        for p in map.map_points() {
            if p.0 < before {
                continue;
            }
            let mp = map.map_point(p).expect("listed");
            let Some(i) = mp.index_in(id) else {
                continue;
            };
            let Some(x) = true_point(f, i) else {
                continue;
            };
            all_new += 1;
            let depth = f.pose().expect("set").transform_point(&x).z;
            let same_surface = mp.observations().iter().all(|(kf, index)| {
                let k = keyframes
                    .iter()
                    .position(|k| k == kf)
                    .expect("a test keyframe");
                true_point(&frames[k], *index).is_some_and(|y| (y - x).norm() < 0.01 + 0.01 * depth)
            });
            if same_surface {
                errors.push((mp.position - x).norm());
                depths.push(depth);
            }
        }
        let baseline = keyframes.len().checked_sub(2).map(|k| {
            (frames[k].camera_center().expect("set") - f.camera_center().expect("set")).norm()
        });
        println!(
            "  {} of {all_new} new points on one surface in all views; baseline to the previous keyframe {baseline:?} m",
            errors.len() - checked_before
        );
        check_consistency(&map);
        println!(
            "{sensor:?} keyframe {} (frame {index}): {} new, {} culled, {} fused, {} keyframes culled, local BA {}; map {} keyframes {} points",
            id.0,
            report.new_points,
            report.culled_points,
            report.fused_points,
            report.culled_keyframes.len(),
            report.local_ba.as_ref().map_or("skipped".to_string(), |r| format!("{:?} {:.2e} -> {:.2e}", r.method, r.initial_cost, r.final_cost)),
            map.keyframe_count(),
            map.map_point_count(),
        );
        let stages = &report.stages;
        let sum = stages.process_new_keyframe_s
            + stages.map_point_culling_s
            + stages.create_new_map_points_s
            + stages.search_in_neighbors_s
            + stages.local_ba_s
            + stages.keyframe_culling_s;
        assert!(sum <= report.time_s + 1e-9 && sum > 0.5 * report.time_s);
        println!(
            "  {:.1} ms: process {:.1}, point culling {:.1}, triangulation {:.1}, fusion {:.1}, local BA {:.1}, keyframe culling {:.1}",
            report.time_s * 1e3,
            stages.process_new_keyframe_s * 1e3,
            stages.map_point_culling_s * 1e3,
            stages.create_new_map_points_s * 1e3,
            stages.search_in_neighbors_s * 1e3,
            stages.local_ba_s * 1e3,
            stages.keyframe_culling_s * 1e3,
        );
        reports.push(report);
    }
    Run {
        reports,
        errors,
        depths,
        planted,
        map,
        runner,
        keyframes,
        poses,
    }
}

fn check(sensor: Sensor, max_median_relative: f64) {
    let run = run(sensor);
    let new_points: usize = run.reports.iter().map(|r| r.new_points).sum();
    assert!(
        new_points > 200,
        "{sensor:?}: only {new_points} points triangulated"
    );
    assert!(run.errors.len() > 100, "{} checked", run.errors.len());
    let relative: Vec<f64> = run
        .errors
        .iter()
        .zip(&run.depths)
        .map(|(e, d)| e / d)
        .collect();
    let (median_error, p90_error) = (
        median(run.errors.clone()),
        percentile(run.errors.clone(), 0.9),
    );
    let median_relative = median(relative.clone());
    let within_5_percent =
        relative.iter().filter(|r| **r < 0.05).count() as f64 / relative.len() as f64;
    println!(
        "{sensor:?}: {new_points} new points, {} checked against the rendered depth: error median {median_error:.4} m, p90 {p90_error:.4} m, median relative {median_relative:.4}, {:.0} % within 5 % of the depth",
        run.errors.len(),
        100.0 * within_5_percent
    );
    assert!(within_5_percent > 0.6, "{sensor:?}: {within_5_percent}");
    assert!(
        median_relative < max_median_relative,
        "{sensor:?}: median relative error {median_relative}"
    );
    // The planted points are culled by MapPointCulling of the keyframe that brought them.
    for p in &run.planted {
        assert!(
            run.map.is_point_bad(*p),
            "{sensor:?}: planted {p:?} survived"
        );
    }
    assert!(run.reports[2].culled_points >= run.planted.len());
    // Local BA: skipped with 2 keyframes, then once per keyframe, logged with its keyframe.
    assert!(run.reports[0].local_ba.is_none() && run.reports[1].local_ba.is_none());
    let ba_calls: Vec<_> = run
        .runner
        .calls()
        .iter()
        .filter(|c| c.report.task == TaskKind::LocalBa)
        .collect();
    assert_eq!(ba_calls.len(), KEYFRAME_FRAMES.len() - 2);
    for (call, (kf, frame)) in ba_calls
        .iter()
        .zip(run.keyframes.iter().zip(KEYFRAME_FRAMES).skip(2))
    {
        assert_eq!(call.site.keyframe, Some(kf.0));
        assert_eq!(call.site.frame_index, frame);
    }
    for r in &run.reports[2..] {
        assert!(r
            .local_ba
            .as_ref()
            .is_some_and(|b| b.final_cost <= b.initial_cost));
    }
    // Starting at the ground truth, the BA keeps the keyframes there.
    for (kf, frame) in run.keyframes.iter().zip(KEYFRAME_FRAMES) {
        let Ok(keyframe) = run.map.keyframe(*kf) else {
            continue;
        };
        let drift = (keyframe.camera_centre() - run.poses[frame].inverse_translation()).norm();
        assert!(drift < 0.02, "{sensor:?}: keyframe {kf:?} moved {drift} m");
    }
    assert!(run.map.database().contains(run.keyframes[0]));
}

#[test]
fn monocular_local_mapping_on_rendered_keyframes() {
    check(Sensor::Monocular, 0.04);
}

#[test]
fn rgbd_local_mapping_on_rendered_keyframes() {
    check(Sensor::RgbD, 0.02);
}
