//! Tracking on the synthetic `desk` sequence (rendered once into cargo's temp folder) and, when
//! `../shared/data` is present, on TUM fr1_rpy: RGB-D tracking without local mapping follows
//! the ground truth, monocular initialisation recovers the relative pose up to scale,
//! relocalisation after a lost frame, and a pose method that cannot run gives `Lost`.
//!
//! Local mapping is not part of these tests; a minimal stand-in (`accept_keyframe`) does the
//! bookkeeping ORB-SLAM2's `ProcessNewKeyFrame` does that tracking relies on (normals and
//! depth ranges, descriptors, covisibility, keyframe database).

mod support;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use slamopt::dataset::frames::{decode_depth, decode_grey, GreyImage};
use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use slamopt::dataset::{open_sequence, Sensor, Settings};
use slamopt::features::{ImageView, OrbExtractor, OrbParams};
use slamopt::geometry::{RadTan, SE3};
use slamopt::problems::task::{TaskConfigs, TaskKind};
use slamopt::slam::frame::{DepthMap, Frame, FrameCamera};
use slamopt::slam::keyframe::NewKeyFrame;
use slamopt::slam::map::Map;
use slamopt::slam::optimizer::{CallSite, TaskRunner};
use slamopt::slam::tracking::{MappingStatus, Tracking, TrackingParams, TrackingState};
use slamopt::solver::{Method, Schedule};

/// The whole desk sweep (one period of its trajectory).
const DESK_FRAMES: usize = 150;

/// The synthetic desk sequence, generated once per test binary.
fn desk() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("slam-tracking-desk");
        let _ = std::fs::remove_dir_all(&dir);
        let options = SynthOptions {
            scene: SceneKind::Desk,
            frames: Some(DESK_FRAMES),
            stereo: true,
            ..SynthOptions::default()
        };
        synth::generate(&options, &dir).expect("synthetic desk renders");
        dir
    })
}

fn view(image: &GreyImage) -> ImageView<'_> {
    ImageView::new(image.width as usize, image.height as usize, &image.pixels).expect("valid image")
}

fn desk_camera() -> FrameCamera {
    FrameCamera::new(
        synth::camera(),
        RadTan::new(0.0, 0.0, 0.0, 0.0, 0.0),
        synth::STEREO_BF,
        40.0,
    )
}

fn extractor(features: usize) -> OrbExtractor {
    let params = OrbParams {
        features,
        ..OrbParams::default()
    };
    OrbExtractor::new(params).expect("ORB parameters are valid")
}

fn desk_grey(index: usize) -> GreyImage {
    let path = desk().join(format!("rgb/{}.png", synth::stamp_text(index)));
    decode_grey(&path).expect("rgb image decodes")
}

fn desk_rgbd_frame(index: usize, extractor: &mut OrbExtractor) -> Frame {
    let grey = desk_grey(index);
    let depth_path = desk().join(format!("depth/{}.png", synth::stamp_text(index)));
    let depth = decode_depth(&depth_path, synth::DEPTH_FACTOR).expect("depth decodes");
    Frame::rgbd(
        index as u64,
        view(&grey),
        DepthMap::Metres(&depth.metres),
        index as f64 / synth::FRAME_RATE,
        extractor,
        &desk_camera(),
    )
    .expect("RGB-D frame builds")
}

fn desk_mono_frame(index: usize, extractor: &mut OrbExtractor) -> Frame {
    let grey = desk_grey(index);
    Frame::monocular(
        index as u64,
        view(&grey),
        index as f64 / synth::FRAME_RATE,
        extractor,
        &desk_camera(),
    )
    .expect("monocular frame builds")
}

/// Camera-to-world ground truth of the desk frames.
fn desk_groundtruth() -> Vec<SE3> {
    let (_, poses) = support_groundtruth(&desk().join("groundtruth.txt"));
    poses
}

fn support_groundtruth(path: &Path) -> (Vec<f64>, Vec<SE3>) {
    let trajectory = slamopt::eval::read_trajectory(path, slamopt::eval::TrajectoryFormat::Tum)
        .expect("TUM ground truth reads");
    let stamps = trajectory.stamps.expect("TUM has stamps");
    let poses = trajectory
        .poses
        .iter()
        .map(|p| {
            SE3::new(
                slamopt::geometry::SO3::from_matrix(&p.rotation),
                p.translation,
            )
        })
        .collect();
    (stamps, poses)
}

fn desk_params(sensor: Sensor) -> TrackingParams {
    let camera = desk_camera();
    TrackingParams {
        sensor,
        th_depth: camera.th_depth_metres(),
        fps: synth::FRAME_RATE,
        seed: 7,
        two_view: Default::default(),
        visual_odometry_points: false,
        options: Default::default(),
    }
}

/// What local mapping's `ProcessNewKeyFrame` does that tracking needs: normals, depth ranges
/// and descriptors of the keyframe's points, covisibility, keyframe database.
fn accept_keyframe(map: &mut Map, keyframe: &NewKeyFrame) {
    let points: Vec<_> = map
        .keyframe(keyframe.id)
        .expect("new keyframe is in the map")
        .map_point_matches()
        .iter()
        .flatten()
        .copied()
        .collect();
    for point in points {
        if !map.is_point_bad(point) {
            map.update_normal_and_depth(point).expect("point update");
            map.compute_distinctive_descriptor(point)
                .expect("descriptor update");
        }
    }
    map.update_connections(keyframe.id)
        .expect("connections update");
    map.add_to_database(keyframe.id).expect("database insert");
}

/// Translation (m) and rotation (rad) distance between two camera-to-world poses.
fn pose_error(estimate: &SE3, truth: &SE3) -> (f64, f64) {
    let delta = truth.inverse() * *estimate;
    (delta.translation().norm(), delta.rotation().log().norm())
}

#[test]
fn rgbd_tracking_without_local_mapping_follows_the_ground_truth() {
    let truth = desk_groundtruth();
    let mut extractor = extractor(1000);
    let mut tracking = Tracking::new(desk_params(Sensor::RgbD));
    let mut map = Map::new();
    let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
    let (mut worst_t, mut worst_r, mut keyframes) = (0.0f64, 0.0f64, 0);
    for index in 0..DESK_FRAMES {
        tasks.set_site(CallSite {
            frame_index: index,
            keyframe: None,
        });
        let frame = desk_rgbd_frame(index, &mut extractor);
        let outcome = tracking
            .track(
                frame,
                &mut map,
                support::slam::vocabulary(),
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        assert_eq!(outcome.state, TrackingState::Ok, "frame {index} tracked");
        assert!(!outcome.map_reset);
        if let Some(keyframe) = &outcome.new_keyframe {
            keyframes += 1;
            accept_keyframe(&mut map, keyframe);
        }
        let pose_wc = outcome.pose_cw.expect("tracked frame has a pose").inverse();
        // The map starts at the first camera: compare with the ground truth relative to it.
        let truth_relative = truth[0].inverse() * truth[index];
        let (t, r) = pose_error(&pose_wc, &truth_relative);
        worst_t = worst_t.max(t);
        worst_r = worst_r.max(r);
        if index > 0 {
            assert!(
                outcome.tracked_points >= 30,
                "frame {index}: {}",
                outcome.tracked_points
            );
        }
    }
    println!(
        "desk RGB-D {DESK_FRAMES} frames: worst translation {:.4} m, worst rotation {:.3}°, \
         {keyframes} keyframes, {} map points, {} pose calls",
        worst_t,
        worst_r.to_degrees(),
        map.map_point_count(),
        tasks.calls().len()
    );
    assert!(worst_t < 0.02, "worst translation error {worst_t} m");
    assert!(
        worst_r.to_degrees() < 1.0,
        "worst rotation error {worst_r} rad"
    );
    assert!(keyframes >= 2, "keyframes were created");
    assert!(tasks
        .calls()
        .iter()
        .all(|c| c.report.task == TaskKind::Pose));
}

#[test]
fn a_pose_method_that_cannot_run_gives_lost_not_a_panic() {
    let mut configs = TaskConfigs::default();
    // Subspace dogleg exists only with the Ceres schedule: every pose call is refused.
    configs.pose.method = Method::SubspaceDogleg;
    configs.pose.schedule = Schedule::G2o;
    let mut extractor = extractor(1000);
    let mut tracking = Tracking::new(desk_params(Sensor::RgbD));
    let mut map = Map::new();
    let mut tasks = TaskRunner::new(configs, false);
    let first = tracking
        .track(
            desk_rgbd_frame(0, &mut extractor),
            &mut map,
            support::slam::vocabulary(),
            &mut tasks,
            MappingStatus::idle(),
        )
        .expect("initialisation runs");
    assert_eq!(
        first.state,
        TrackingState::Ok,
        "RGB-D initialisation needs no task"
    );
    let second = tracking
        .track(
            desk_rgbd_frame(1, &mut extractor),
            &mut map,
            support::slam::vocabulary(),
            &mut tasks,
            MappingStatus::idle(),
        )
        .expect("a failing pose task is not an error");
    assert_eq!(second.state, TrackingState::Lost);
    assert!(second.pose_cw.is_none());
    // One keyframe only: ORB-SLAM2 resets the map when lost this early.
    assert!(second.map_reset);
    assert_eq!(map.keyframe_count(), 0);
    assert!(tracking
        .last_pose_failure()
        .is_some_and(|reason| reason.contains("pose")));
    assert_eq!(tracking.state(), TrackingState::NotInitialized);
}

#[test]
fn monocular_initialisation_recovers_the_relative_pose_up_to_scale() {
    let truth = desk_groundtruth();
    let mut tracking = Tracking::new(desk_params(Sensor::Monocular));
    assert!(tracking.wants_init_extractor());
    let mut extractor = extractor(2000);
    let mut map = Map::new();
    let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
    let first = 0;
    let mut initialised = None;
    for index in [first, 10, 14, 18, 22, 26, 30] {
        let outcome = tracking
            .track(
                desk_mono_frame(index, &mut extractor),
                &mut map,
                support::slam::vocabulary(),
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("initialisation runs");
        if outcome.state == TrackingState::Ok {
            initialised = Some((index, outcome));
            break;
        }
        assert_eq!(outcome.state, TrackingState::NotInitialized);
    }
    let (index, outcome) = initialised.expect("monocular initialisation succeeds by frame 30");
    assert!(!tracking.wants_init_extractor());
    assert_eq!(map.keyframe_count(), 2);
    let keyframe = outcome
        .new_keyframe
        .expect("second initial keyframe handed over");
    let kf = map.keyframe(keyframe.id).expect("keyframe in the map");
    assert!(
        kf.connections().len() == 1,
        "connections of both were updated"
    );
    assert!(outcome.tracked_points >= 100);
    assert!(tasks
        .calls()
        .iter()
        .any(|c| c.report.task == TaskKind::GlobalBa));

    let estimate_wc = outcome.pose_cw.expect("pose").inverse();
    let truth_relative = truth[first].inverse() * truth[index];
    let (_, rotation_error) = pose_error(
        &SE3::new(estimate_wc.rotation(), nalgebra::Vector3::zeros()),
        &SE3::new(truth_relative.rotation(), nalgebra::Vector3::zeros()),
    );
    let direction = estimate_wc.translation().normalize();
    let truth_direction = truth_relative.translation().normalize();
    let angle = direction.dot(&truth_direction).clamp(-1.0, 1.0).acos();
    println!(
        "monocular init at frame {index}: rotation error {:.3}°, translation direction error {:.2}°, {} points",
        rotation_error.to_degrees(),
        angle.to_degrees(),
        map.map_point_count()
    );
    assert!(rotation_error.to_degrees() < 0.5);
    assert!(angle.to_degrees() < 5.0);
    // Median depth normalisation: the median scene depth of the first keyframe is 1.
    let median = slamopt::slam::tracking::scene_median_depth(
        &map,
        slamopt::slam::keyframe::KeyFrameId(0),
        2,
    )
    .expect("first keyframe")
    .expect("points");
    assert!((median - 1.0).abs() < 1e-9, "median depth {median}");

    // Monocular tracking goes on from the two-keyframe map (motion model, local map), with the
    // trajectory's scale fixed by the initial baseline. Without local mapping no new points are
    // triangulated, so only the next few frames keep the 50 inliers ORB-SLAM2 asks for.
    let scale = truth_relative.translation().norm() / estimate_wc.translation().norm();
    let mut tracker_extractor = self::extractor(1000);
    for next in index + 1..index + 6 {
        let outcome = tracking
            .track(
                desk_mono_frame(next, &mut tracker_extractor),
                &mut map,
                support::slam::vocabulary(),
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        if let Some(keyframe) = &outcome.new_keyframe {
            accept_keyframe(&mut map, keyframe);
        }
        assert_eq!(outcome.state, TrackingState::Ok, "monocular frame {next}");
        println!("monocular frame {next}: {} inliers", outcome.tracked_points);
        let pose_wc = outcome.pose_cw.expect("pose").inverse();
        let scaled = SE3::new(pose_wc.rotation(), pose_wc.translation() * scale);
        let (t, r) = pose_error(&scaled, &(truth[first].inverse() * truth[next]));
        assert!(
            t < 0.02 && r.to_degrees() < 1.0,
            "frame {next}: {t} m, {r} rad"
        );
    }
}

#[test]
fn tum_fr1_rpy_rgbd_first_frames_track() {
    let Some(dir) = support::shared_data("tum/rgbd_dataset_freiburg1_rpy") else {
        return;
    };
    let settings = Settings::preset("TUM1").expect("TUM1 preset");
    let sequence = open_sequence(&dir, None).expect("fr1_rpy opens");
    let frames = sequence.frames_for(Sensor::RgbD);
    let camera = FrameCamera::from_settings(&settings);
    let mut extractor = extractor(settings.orb.n_features as usize);
    let mut tracking = Tracking::new(TrackingParams::from_settings(&settings, Sensor::RgbD, 0));
    let mut map = Map::new();
    let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
    let factor = settings.depth_map_factor.unwrap_or(5000.0);
    let mut tracked = 0;
    let mut estimate = Vec::new();
    let mut stamps = Vec::new();
    let count = frames.len().min(50);
    for (index, entry) in frames.iter().take(count).enumerate() {
        let grey = decode_grey(&entry.image).expect("rgb decodes");
        let depth_path = entry.depth.as_ref().expect("RGB-D entry has a depth image");
        let depth = decode_depth(depth_path, factor).expect("depth decodes");
        let frame = Frame::rgbd(
            index as u64,
            view(&grey),
            DepthMap::Metres(&depth.metres),
            entry.stamp,
            &mut extractor,
            &camera,
        )
        .expect("frame builds");
        let outcome = tracking
            .track(
                frame,
                &mut map,
                support::slam::vocabulary(),
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        if let Some(keyframe) = &outcome.new_keyframe {
            accept_keyframe(&mut map, keyframe);
        }
        if outcome.state == TrackingState::Ok {
            tracked += 1;
            let pose_wc = outcome.pose_cw.expect("pose").inverse();
            estimate.push(slamopt::eval::Pose {
                rotation: pose_wc.rotation().matrix(),
                translation: pose_wc.translation(),
            });
            stamps.push(entry.stamp);
        }
    }
    let reference = slamopt::eval::read_trajectory(
        &dir.join("groundtruth.txt"),
        slamopt::eval::TrajectoryFormat::Tum,
    )
    .expect("ground truth reads");
    let lines = (1..=estimate.len()).collect();
    let estimate = slamopt::eval::Trajectory {
        source: PathBuf::from("fr1_rpy-tracking"),
        poses: estimate,
        stamps: Some(stamps),
        lines,
    };
    let options = slamopt::eval::EvalOptions {
        alignment: slamopt::eval::Alignment::Se3,
        ..Default::default()
    };
    let ape = slamopt::eval::ape(&reference, &estimate, &options).expect("APE");
    println!(
        "fr1_rpy: {tracked}/{count} frames tracked, {} keyframes, {} points, APE (SE3) rmse {:.4} m over {} poses",
        map.keyframe_count(),
        map.map_point_count(),
        ape.stats.rmse,
        ape.matched
    );
    assert_eq!(tracked, count, "every frame tracked");
}

/// The map-frame pose `T_cw` of desk frame `index` from the ground truth, the map's world
/// being the first camera.
fn desk_true_pose_cw(truth: &[SE3], index: usize) -> SE3 {
    (truth[0].inverse() * truth[index]).inverse()
}

/// Fraction of matches (frame keypoint → world point) whose point projects, with the true
/// pose, within `tolerance` pixels of the keypoint.
fn correct_fraction(
    frame: &Frame,
    true_pose_cw: &SE3,
    matches: &[(usize, nalgebra::Vector3<f64>)],
    tolerance: f64,
) -> f64 {
    let camera = synth::camera();
    let good = matches
        .iter()
        .filter(|(i, world)| {
            let pc = true_pose_cw.transform_point(world);
            let kp = &frame.undistorted_keypoints()[*i];
            let u = camera.fx * pc.x / pc.z + camera.cx;
            let v = camera.fy * pc.y / pc.z + camera.cy;
            pc.z > 0.0 && (u - f64::from(kp.x)).hypot(v - f64::from(kp.y)) < tolerance
        })
        .count();
    good as f64 / matches.len().max(1) as f64
}

/// A map initialised from desk frame 0 by RGB-D tracking (one keyframe with its points).
fn desk_initial_map(extractor: &mut OrbExtractor) -> (Map, Tracking, TaskRunner) {
    let mut tracking = Tracking::new(desk_params(Sensor::RgbD));
    let mut map = Map::new();
    let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
    let outcome = tracking
        .track(
            desk_rgbd_frame(0, extractor),
            &mut map,
            support::slam::vocabulary(),
            &mut tasks,
            MappingStatus::idle(),
        )
        .expect("initialisation runs");
    let keyframe = outcome.new_keyframe.expect("initial keyframe");
    accept_keyframe(&mut map, &keyframe);
    (map, tracking, tasks)
}

#[test]
fn projection_searches_find_correct_matches_on_the_desk() {
    use slamopt::slam::keyframe::KeyFrameId;
    use slamopt::slam::projection_search::{
        search_by_bow_keyframe, search_for_initialization, search_from_keyframe,
        search_local_points, FramePoint, VisiblePoint,
    };
    let truth = desk_groundtruth();
    let mut extractor = extractor(1000);
    let (map, _, _) = desk_initial_map(&mut extractor);
    let keyframe = KeyFrameId(0);
    let position = |id| map.map_point(id).expect("point in map").position;

    // SearchByBoW: keyframe 0 against frame 4.
    let mut frame = desk_rgbd_frame(4, &mut extractor);
    frame.compute_bow(support::slam::vocabulary());
    let true_pose = desk_true_pose_cw(&truth, 4);
    let bow = search_by_bow_keyframe(&map, keyframe, &frame, 0.7).expect("bow search");
    let bow_matches: Vec<_> = bow
        .iter()
        .enumerate()
        .filter_map(|(i, m)| m.map(|id| (i, position(id))))
        .collect();
    let bow_correct = correct_fraction(&frame, &true_pose, &bow_matches, 3.0);
    println!(
        "SearchByBoW: {} matches, {:.1} % correct",
        bow_matches.len(),
        100.0 * bow_correct
    );
    assert!(bow_matches.len() >= 50);
    assert!(bow_correct > 0.9);

    // SearchByProjection from the keyframe (relocalisation's), at the true pose.
    frame.set_pose(true_pose);
    let mut slots = vec![None; frame.len()];
    let found = search_from_keyframe(
        &frame,
        &mut slots,
        keyframe,
        &map,
        &Default::default(),
        10.0,
        100,
    )
    .expect("keyframe projection search");
    let keyframe_matches: Vec<_> = slots
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            s.and_then(|p: FramePoint| p.map_point())
                .map(|id| (i, position(id)))
        })
        .collect();
    assert_eq!(found, keyframe_matches.len());
    let keyframe_correct = correct_fraction(&frame, &true_pose, &keyframe_matches, 3.0);
    println!(
        "SearchByProjection(keyframe): {found} matches, {:.1} % correct",
        100.0 * keyframe_correct
    );
    assert!(found > bow_matches.len(), "projection finds more than BoW");
    // The coarse window (10 px, distance 100) admits mismatches; the fine one (3 px, 64) does not.
    assert!(keyframe_correct > 0.6);
    let mut fine_slots = vec![None; frame.len()];
    let fine = search_from_keyframe(
        &frame,
        &mut fine_slots,
        keyframe,
        &map,
        &Default::default(),
        3.0,
        64,
    )
    .expect("fine keyframe projection search");
    let fine_matches: Vec<_> = fine_slots
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            s.and_then(|p: FramePoint| p.map_point())
                .map(|id| (i, position(id)))
        })
        .collect();
    let fine_correct = correct_fraction(&frame, &true_pose, &fine_matches, 3.0);
    println!(
        "SearchByProjection(keyframe, fine): {fine} matches, {:.1} % correct",
        100.0 * fine_correct
    );
    assert!(fine > 200);
    assert!(fine_correct > 0.9);
    // Already-found points are not searched again and filled slots are kept.
    let already: std::collections::BTreeSet<_> = slots
        .iter()
        .flatten()
        .filter_map(FramePoint::map_point)
        .collect();
    let before = slots.clone();
    let again = search_from_keyframe(&frame, &mut slots, keyframe, &map, &already, 10.0, 100)
        .expect("second search");
    let mut new_matches = 0;
    for (old, new) in before.iter().zip(&slots) {
        match (old, new) {
            (Some(old), new) => assert_eq!(Some(*old), *new, "a filled slot was overwritten"),
            (None, Some(point)) => {
                new_matches += 1;
                let id = point.map_point().expect("a map point");
                assert!(
                    !already.contains(&id),
                    "an already-found point was matched again"
                );
            }
            (None, None) => {}
        }
    }
    assert_eq!(again, new_matches);

    // SearchByProjection of local points (TrackLocalMap's), from the frustum test.
    let mut slots = vec![None; frame.len()];
    let visible: Vec<VisiblePoint> = map
        .map_points()
        .into_iter()
        .filter_map(|id| {
            let mp = map.map_point(id).ok()?;
            let projection = frame.project_in_frustum(
                &mp.position,
                mp.min_distance_invariance() / 0.8,
                mp.max_distance_invariance() / 1.2,
                &mp.normal,
                0.5,
            )?;
            Some(VisiblePoint { id, projection })
        })
        .collect();
    let local =
        search_local_points(&frame, &mut slots, &visible, &map, 1.0, 0.8).expect("local search");
    let local_matches: Vec<_> = slots
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            s.and_then(|p: FramePoint| p.map_point())
                .map(|id| (i, position(id)))
        })
        .collect();
    let local_correct = correct_fraction(&frame, &true_pose, &local_matches, 3.0);
    println!(
        "SearchByProjection(local points): {} visible, {local} matches, {:.1} % correct",
        visible.len(),
        100.0 * local_correct
    );
    assert!(local > 200);
    assert!(local_correct > 0.9);

    // SearchForInitialization between frames 0 and 6 (monocular), checked with the depth of
    // frame 0 and the true motion; with the initialisation extractor (twice the features).
    let mut init_extractor = self::extractor(2000);
    let initial = desk_rgbd_frame(0, &mut init_extractor);
    let current = desk_rgbd_frame(6, &mut init_extractor);
    let mut previous: Vec<_> = initial
        .undistorted_keypoints()
        .iter()
        .map(|kp| nalgebra::Vector2::new(kp.x, kp.y))
        .collect();
    let matches12 = search_for_initialization(&initial, &current, &mut previous, 100.0)
        .expect("initialisation search");
    let camera = synth::camera();
    let init_matches: Vec<_> = matches12
        .iter()
        .enumerate()
        .filter_map(|(i1, m)| {
            let i2 = (*m)?;
            let depth = f64::from(initial.depth()[i1]);
            if depth <= 0.0 {
                return None;
            }
            let kp = &initial.undistorted_keypoints()[i1];
            let world = camera.unproject(f64::from(kp.x), f64::from(kp.y), depth);
            Some((i2, world))
        })
        .collect();
    let init_correct =
        correct_fraction(&current, &desk_true_pose_cw(&truth, 6), &init_matches, 3.0);
    let count = matches12.iter().flatten().count();
    println!(
        "SearchForInitialization: {count} matches, {:.1} % correct",
        100.0 * init_correct
    );
    assert!(count >= 100);
    assert!(init_correct > 0.9);
    for (i1, m) in matches12.iter().enumerate() {
        if let Some(i2) = m {
            let kp = &current.undistorted_keypoints()[*i2];
            assert_eq!(previous[i1], nalgebra::Vector2::new(kp.x, kp.y));
            assert_eq!(initial.undistorted_keypoints()[i1].octave, 0);
        }
    }
}

#[test]
fn a_lost_frame_is_relocalised_on_the_next_one() {
    let mut extractor = extractor(1000);
    let mut tracking = Tracking::new(desk_params(Sensor::RgbD));
    let mut map = Map::new();
    let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
    let truth = desk_groundtruth();
    let mut run = |frame: Frame, map: &mut Map, tracking: &mut Tracking| {
        let outcome = tracking
            .track(
                frame,
                map,
                support::slam::vocabulary(),
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        if let Some(keyframe) = &outcome.new_keyframe {
            accept_keyframe(map, keyframe);
        }
        outcome
    };
    // Every third frame: faster motion, more keyframes.
    let mut index = 0;
    while map.keyframe_count() <= 5 && index + 3 < DESK_FRAMES {
        let outcome = run(
            desk_rgbd_frame(index, &mut extractor),
            &mut map,
            &mut tracking,
        );
        assert_eq!(outcome.state, TrackingState::Ok, "frame {index}");
        index += 3;
    }
    assert!(map.keyframe_count() > 5, "enough keyframes not to reset");
    // A black frame has no keypoints: tracking is lost, the map kept.
    let black = GreyImage {
        width: 640,
        height: 480,
        pixels: vec![0; 640 * 480],
    };
    let camera = desk_camera();
    let lost_frame = Frame::rgbd(
        1000,
        view(&black),
        DepthMap::Metres(&vec![0.0; 640 * 480]),
        99.0,
        &mut extractor,
        &camera,
    )
    .expect("black frame builds");
    let lost = run(lost_frame, &mut map, &mut tracking);
    assert_eq!(lost.state, TrackingState::Lost);
    assert!(!lost.map_reset);
    assert!(lost.pose_cw.is_none());
    // The next real frame relocalises.
    let back = run(
        desk_rgbd_frame(index, &mut extractor),
        &mut map,
        &mut tracking,
    );
    assert_eq!(back.state, TrackingState::Ok);
    assert!(back.relocalised);
    let (t, r) = pose_error(
        &back.pose_cw.expect("pose").inverse(),
        &(truth[0].inverse() * truth[index]),
    );
    println!(
        "relocalised at desk frame {index}: {} inliers, error {:.4} m / {:.3}°",
        back.tracked_points,
        t,
        r.to_degrees()
    );
    assert!(t < 0.02 && r.to_degrees() < 1.0);
    // And tracking goes on.
    let next = run(
        desk_rgbd_frame(index + 1, &mut extractor),
        &mut map,
        &mut tracking,
    );
    assert_eq!(next.state, TrackingState::Ok);
    assert!(!next.relocalised);
}

fn desk_stereo_frame(index: usize, left: &mut OrbExtractor, right: &mut OrbExtractor) -> Frame {
    let image = |camera: &str| {
        let path = desk().join(format!("mav0/{camera}/data/{}.png", synth::stamp_ns(index)));
        decode_grey(&path).expect("stereo image decodes")
    };
    let (l, r) = (image("cam0"), image("cam1"));
    Frame::stereo(
        index as u64,
        view(&l),
        view(&r),
        index as f64 / synth::FRAME_RATE,
        left,
        right,
        &desk_camera(),
    )
    .expect("stereo frame builds")
}

/// Tracks `frames` of the desk with `make_frame`; returns the worst translation / rotation
/// error against the ground truth and the number of keyframes.
fn track_desk(
    params: TrackingParams,
    frames: usize,
    mut make_frame: impl FnMut(usize) -> Frame,
) -> (f64, f64, usize) {
    let truth = desk_groundtruth();
    let mut tracking = Tracking::new(params);
    let mut map = Map::new();
    let mut tasks = TaskRunner::new(TaskConfigs::default(), false);
    let (mut worst_t, mut worst_r) = (0.0f64, 0.0f64);
    for index in 0..frames {
        let outcome = tracking
            .track(
                make_frame(index),
                &mut map,
                support::slam::vocabulary(),
                &mut tasks,
                MappingStatus::idle(),
            )
            .expect("tracking runs");
        assert_eq!(outcome.state, TrackingState::Ok, "frame {index} tracked");
        if let Some(keyframe) = &outcome.new_keyframe {
            accept_keyframe(&mut map, keyframe);
        }
        let pose_wc = outcome.pose_cw.expect("pose").inverse();
        let (t, r) = pose_error(&pose_wc, &(truth[0].inverse() * truth[index]));
        worst_t = worst_t.max(t);
        worst_r = worst_r.max(r);
    }
    (worst_t, worst_r, map.keyframe_count())
}

#[test]
fn stereo_tracking_without_local_mapping_follows_the_ground_truth() {
    let (mut left, mut right) = (extractor(1000), extractor(1000));
    let frames = 60;
    let (t, r, keyframes) = track_desk(desk_params(Sensor::Stereo), frames, |index| {
        desk_stereo_frame(index, &mut left, &mut right)
    });
    println!(
        "desk stereo {frames} frames: worst translation {t:.4} m, worst rotation {:.3}°, {keyframes} keyframes",
        r.to_degrees()
    );
    assert!(t < 0.02 && r.to_degrees() < 1.0);
}

#[test]
fn rgbd_tracking_with_visual_odometry_points_follows_the_ground_truth() {
    let mut extractor = extractor(1000);
    let params = TrackingParams {
        visual_odometry_points: true,
        ..desk_params(Sensor::RgbD)
    };
    let frames = 60;
    let (t, r, keyframes) = track_desk(params, frames, |index| {
        desk_rgbd_frame(index, &mut extractor)
    });
    println!(
        "desk RGB-D with VO points {frames} frames: worst translation {t:.4} m, worst rotation {:.3}°, {keyframes} keyframes",
        r.to_degrees()
    );
    assert!(t < 0.02 && r.to_degrees() < 1.0);
}
