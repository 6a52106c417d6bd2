//! The files follow the TUM RGB-D and EuRoC layouts: lists with TUM's three comment lines and
//! 6-decimal stamps 1/30 s apart, ground truth readable by the evaluator's TUM and EuRoC
//! readers (and equal to each other), PNGs of the right type and size, ORB-SLAM2 settings keys.

mod synth_support;

use slamopt::dataset::synth::{self, SceneKind, SynthOptions, Trajectory};
use slamopt::eval::{read_trajectory, TrajectoryFormat};
use synth_support::*;

#[test]
fn tum_and_euroc_layouts_parse_back() {
    let frames = 4;
    let options = SynthOptions {
        scene: SceneKind::LoopRoom,
        frames: Some(frames),
        seed: 2,
        ..SynthOptions::default()
    };
    let (dir, summary) = generate("layout", &options);
    assert_eq!(summary.frames, frames);
    assert_eq!(
        summary.stamps_ns,
        (1_000_000_000_000_000_000, 1_000_000_000_100_000_000)
    );

    let rgb = read_list(&dir.join("rgb.txt"));
    let depth = read_list(&dir.join("depth.txt"));
    assert_eq!(rgb.len(), frames);
    assert_eq!(depth.len(), frames);
    let header = std::fs::read_to_string(dir.join("rgb.txt")).expect("rgb.txt");
    assert!(header.starts_with("# color images\n# file: '"));
    assert!(header.lines().nth(2) == Some("# timestamp filename"));
    for (i, ((stamp, file), (depth_stamp, depth_file))) in rgb.iter().zip(&depth).enumerate() {
        assert_eq!(stamp, depth_stamp);
        assert_eq!(
            stamp.split('.').nth(1).map(str::len),
            Some(6),
            "6 decimals: {stamp}"
        );
        let seconds: f64 = stamp.parse().expect("stamp is a number");
        assert!((seconds - (1e9 + i as f64 / 30.0)).abs() < 1e-6);
        assert_eq!(file, &format!("rgb/{stamp}.png"));
        assert_eq!(depth_file, &format!("depth/{stamp}.png"));
        let (w, h, _) = load_rgb(&dir.join(file));
        assert_eq!((w, h), (640, 480));
        let (w, h, depth) = load_depth(&dir.join(depth_file));
        assert_eq!((w, h), (640, 480));
        // A closed room: every pixel has depth, within the room's diagonal.
        assert!(depth.iter().all(|&z| z > 0.3 && z < 8.0));
    }

    // Ground truth through the evaluator's TUM reader: stamps of the frames, unit quaternions,
    // and the pose of the library's trajectory.
    let (stamps, poses) = read_groundtruth(&dir.join("groundtruth.txt"));
    assert_eq!(stamps.len(), frames);
    let trajectory = Trajectory::new(SceneKind::LoopRoom, 2);
    for (i, (stamp, (rotation, translation))) in stamps.iter().zip(&poses).enumerate() {
        assert!((stamp - rgb[i].0.parse::<f64>().expect("number")).abs() < 1e-9);
        let expected = trajectory.pose(i as f64 / 30.0);
        assert!((translation - expected.translation()).norm() < 1e-8);
        assert!((rotation - expected.rotation().matrix()).amax() < 1e-8);
    }
    let gt_text = std::fs::read_to_string(dir.join("groundtruth.txt")).expect("gt");
    assert!(gt_text.lines().take(3).all(|l| l.starts_with("# ")));
    assert_eq!(
        gt_text.lines().nth(2),
        Some("# timestamp tx ty tz qx qy qz qw")
    );

    // EuRoC-like stereo layout.
    let mav0 = dir.join("mav0");
    for cam in ["cam0", "cam1"] {
        let csv = std::fs::read_to_string(mav0.join(cam).join("data.csv")).expect("data.csv");
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some("#timestamp [ns],filename"));
        let rows: Vec<&str> = lines.collect();
        assert_eq!(rows.len(), frames);
        for (i, row) in rows.iter().enumerate() {
            let ns = synth::stamp_ns(i);
            assert_eq!(*row, format!("{ns},{ns}.png"));
            let (w, h, _) = load_grey(&mav0.join(cam).join("data").join(format!("{ns}.png")));
            assert_eq!((w, h), (640, 480));
        }
        let sensor =
            std::fs::read_to_string(mav0.join(cam).join("sensor.yaml")).expect("sensor.yaml");
        for key in [
            "T_BS:",
            "rate_hz: 30",
            "resolution: [640, 480]",
            "camera_model: pinhole",
            "intrinsics: [525.0, 525.0, 319.5, 239.5]",
            "distortion_model: radial-tangential",
            "distortion_coefficients: [0.0, 0.0, 0.0, 0.0]",
        ] {
            assert!(sensor.contains(key), "{cam}/sensor.yaml lacks {key}");
        }
    }
    let cam1 = std::fs::read_to_string(mav0.join("cam1/sensor.yaml")).expect("sensor.yaml");
    assert!(
        cam1.contains("data: [1.0, 0.0, 0.0, 0.076190476,"),
        "cam1 T_BS baseline 40/525"
    );
    let euroc = read_trajectory(
        &mav0.join("state_groundtruth_estimate0/data.csv"),
        TrajectoryFormat::EurocCsv,
    )
    .expect("EuRoC csv");
    let euroc_stamps = euroc.stamps.as_ref().expect("stamps");
    assert_eq!(euroc.poses.len(), frames);
    for (i, pose) in euroc.poses.iter().enumerate() {
        assert!((euroc_stamps[i] - stamps[i]).abs() < 1e-6);
        assert!((pose.translation - poses[i].1).norm() < 1e-12);
        assert!((pose.rotation - poses[i].0).amax() < 1e-12);
    }

    // ORB-SLAM2 settings.
    let settings = std::fs::read_to_string(dir.join("settings.yaml")).expect("settings.yaml");
    assert!(settings.starts_with("%YAML:1.0\n"));
    for (key, value) in [
        ("Camera.fx", 525.0),
        ("Camera.fy", 525.0),
        ("Camera.cx", 319.5),
        ("Camera.cy", 239.5),
        ("Camera.k1", 0.0),
        ("Camera.fps", 30.0),
        ("Camera.bf", 40.0),
        ("ThDepth", 40.0),
        ("DepthMapFactor", 5000.0),
        ("ORBextractor.nFeatures", 1000.0),
        ("ORBextractor.scaleFactor", 1.2),
        ("ORBextractor.nLevels", 8.0),
        ("ORBextractor.iniThFAST", 20.0),
        ("ORBextractor.minThFAST", 7.0),
    ] {
        let line = settings
            .lines()
            .find(|l| l.starts_with(&format!("{key}:")))
            .unwrap_or_else(|| panic!("settings lack {key}"));
        let parsed: f64 = line
            .split(':')
            .nth(1)
            .expect("value")
            .trim()
            .parse()
            .expect("number");
        assert_eq!(parsed, value, "{key}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_stereo_writes_only_the_tum_layout() {
    let options = SynthOptions {
        scene: SceneKind::Desk,
        frames: Some(1),
        stereo: false,
        ..SynthOptions::default()
    };
    let (dir, summary) = generate("nostereo", &options);
    assert!(!dir.join("mav0").exists());
    assert!(dir.join("rgb.txt").exists() && dir.join("groundtruth.txt").exists());
    assert_eq!(summary.files_written, 2 + 5);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn default_sequences_are_one_trajectory_period_and_the_loop_closes() {
    for scene in [SceneKind::LoopRoom, SceneKind::Desk] {
        let trajectory = Trajectory::new(scene, 0);
        let frames = scene.default_frames();
        assert_eq!(frames as f64 / 30.0, trajectory.period());
        let start = trajectory.pose(0.0);
        let after_last = trajectory.pose(frames as f64 / 30.0);
        assert!((start.translation() - after_last.translation()).norm() < 1e-9);
        // The last frame is 1/30 s before the start: within 2 cm and 1.5°.
        let last = trajectory.pose((frames - 1) as f64 / 30.0);
        assert!((start.translation() - last.translation()).norm() < 0.02);
        assert!(
            (start.rotation().inverse() * last.rotation())
                .angle()
                .to_degrees()
                < 1.5
        );
    }
    assert_eq!(SceneKind::LoopRoom.default_frames(), 600);
    assert_eq!(SceneKind::Desk.default_frames(), 150);
}

#[test]
fn the_camera_stays_clear_of_every_surface() {
    for scene_kind in [SceneKind::LoopRoom, SceneKind::Desk] {
        let scene = synth::Scene::build(scene_kind, 0);
        for seed in [0, 1, 2] {
            let trajectory = Trajectory::new(scene_kind, seed);
            let frames = scene_kind.default_frames();
            let closest = (0..frames * 4)
                .map(|i| scene.clearance(&trajectory.pose(i as f64 / 120.0).translation()))
                .fold(f64::INFINITY, f64::min);
            assert!(
                closest > 0.3,
                "{scene_kind:?} seed {seed}: {closest} m from a surface"
            );
        }
    }
}

#[test]
fn synthetic_folders_open_through_the_dataset_readers() {
    use slamopt::dataset::{
        open_sequence, open_sequence_as, CalibrationSource, DatasetKind, Sensor,
    };
    let options = SynthOptions {
        scene: SceneKind::Desk,
        frames: Some(3),
        seed: 8,
        ..SynthOptions::default()
    };
    let (dir, _) = generate("readers", &options);
    let tum = open_sequence(&dir, None).expect("opens as TUM");
    assert_eq!(tum.kind, DatasetKind::TumRgbd);
    assert_eq!(tum.default_sensor(), Sensor::RgbD);
    assert_eq!(tum.frames_for(Sensor::RgbD).len(), 3);
    assert!(matches!(
        tum.calibration_source,
        CalibrationSource::DatasetSettings(_)
    ));
    let calibration = &tum.settings.calibration;
    assert_eq!(
        (
            calibration.fx,
            calibration.fy,
            calibration.cx,
            calibration.cy
        ),
        (525.0, 525.0, 319.5, 239.5)
    );
    assert_eq!(calibration.bf, Some(40.0));
    assert_eq!(tum.settings.depth_map_factor, Some(5000.0));
    for (i, frame) in tum.frames.iter().enumerate() {
        assert!((frame.stamp - (1e9 + i as f64 / 30.0)).abs() < 1e-6);
        assert_eq!(frame.depth_stamp, Some(frame.stamp));
    }
    let euroc = open_sequence_as(&dir, Some(DatasetKind::Euroc), None).expect("opens as EuRoC");
    assert_eq!(euroc.kind, DatasetKind::Euroc);
    assert_eq!(euroc.default_sensor(), Sensor::Stereo);
    let pairs = euroc.frames_for(Sensor::Stereo);
    assert_eq!(pairs.len(), 3);
    assert!(pairs
        .iter()
        .all(|f| f.right.as_ref().is_some_and(|r| r.exists()) && f.image.exists()));
    assert!(euroc.ground_truth.is_some());
    let _ = std::fs::remove_dir_all(&dir);
}
