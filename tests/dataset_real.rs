//! Dataset readers on the real data of `$SLAMOPT_DATA` (default `../shared/data` relative
//! to the crate root): TUM RGB-D fr1/rpy (200-frame excerpt) and EuRoC V1_01 (95-frame
//! excerpt). Skips with a printed reason when the data is absent.
//!
//! Expected TUM numbers come from `python3 bench/tum_associate_reference.py
//! $SLAMOPT_DATA/tum/rgbd_dataset_freiburg1_rpy` (associate.py's greedy logic):
//! rgb 200, depth 201, pairs 200, first pair 1305031229.528748/1305031229.528784, last pair
//! 1305031236.161670/1305031236.170933. EuRoC numbers are from the folder's README and
//! `mav0/cam0/data.csv` (95 frames, 1403715273262142976 .. 1403715277962142976 ns;
//! 74 frames with an identical left-camera ground-truth stamp).

mod support;

use std::path::PathBuf;
use std::process::Command;

use slamopt::dataset::{self, CalibrationSource, DatasetKind, FrameOptions, FrameReader, Sensor};

fn data_dir(relative: &str) -> Option<PathBuf> {
    support::shared_data(relative)
}

/// A stamp as written in the list files (parsed the way the readers parse it).
fn stamp(text: &str) -> f64 {
    text.parse().expect("stamp literal")
}

const TUM: &str = "tum/rgbd_dataset_freiburg1_rpy";
const EUROC: &str = "euroc/V1_01_easy_micro";

#[test]
fn tum_frames_association_and_calibration() {
    let Some(dir) = data_dir(TUM) else { return };
    let sequence = dataset::open_sequence(&dir, None).expect("opens");
    assert_eq!(sequence.kind, DatasetKind::TumRgbd);
    assert_eq!(sequence.frames.len(), 200);
    assert_eq!(sequence.sensors, vec![Sensor::RgbD, Sensor::Monocular]);
    let first = &sequence.frames[0];
    let last = &sequence.frames[199];
    assert_eq!(first.stamp, stamp("1305031229.528748"));
    assert_eq!(last.stamp, stamp("1305031236.161670"));
    let pairs = sequence.frames_for(Sensor::RgbD);
    assert_eq!(pairs.len(), 200);
    assert_eq!(first.depth_stamp, Some(stamp("1305031229.528784")));
    assert_eq!(last.depth_stamp, Some(stamp("1305031236.170933")));
    assert!(first
        .depth
        .as_ref()
        .expect("depth")
        .ends_with("depth/1305031229.528784.png"));
    for frame in &pairs {
        let dt = (frame.stamp - frame.depth_stamp.expect("associated")).abs();
        assert!(dt < 0.02, "frame {} dt {dt}", frame.index);
    }
    assert_eq!(
        sequence.calibration_source,
        CalibrationSource::Preset {
            name: "TUM1".to_string(),
            reason: "`freiburg1` in the folder name".to_string()
        }
    );
    assert_eq!(sequence.settings.calibration.fx, 517.306408);
    assert_eq!(sequence.depth_factor(), 5000.0);

    let summary = dataset::summarize(&sequence).expect("summary");
    assert_eq!(summary.resolution, [640, 480]);
    assert_eq!(summary.depth_pairs, Some(200));
    assert!(
        (summary.rate_hz - 30.0).abs() < 2.0,
        "rate {}",
        summary.rate_hz
    );
    let gt = summary.ground_truth.expect("ground truth");
    assert_eq!(gt.poses, 2742);
    assert_eq!(gt.first_stamp, stamp("1305031225.9334"));
    assert_eq!(gt.frames_covered, 200);
}

#[test]
fn tum_frames_decode_to_grey_rgb_and_metres() {
    let Some(dir) = data_dir(TUM) else { return };
    let sequence = dataset::open_sequence(&dir, None).expect("opens");
    let frames: Vec<_> = sequence
        .frames_for(Sensor::RgbD)
        .into_iter()
        .take(3)
        .collect();
    let options = FrameOptions {
        rgb: true,
        depth: true,
        depth_factor: sequence.depth_factor(),
        ..FrameOptions::default()
    };
    let decoded: Vec<_> = FrameReader::new(frames, options)
        .collect::<Result<_, _>>()
        .expect("decodes");
    assert_eq!(decoded.len(), 3);
    for frame in &decoded {
        let rgb = frame.rgb.as_ref().expect("rgb");
        assert_eq!((frame.grey.width, frame.grey.height), (640, 480));
        for (i, &grey) in frame.grey.pixels.iter().enumerate().step_by(997) {
            let p = &rgb.pixels[3 * i..3 * i + 3];
            assert_eq!(grey, dataset::frames::grey_from_rgb(p[0], p[1], p[2]));
        }
        let depth = frame.depth.as_ref().expect("depth");
        let valid: Vec<f32> = depth.metres.iter().copied().filter(|&d| d > 0.0).collect();
        // A desk scene seen by a Kinect: most pixels between 0.4 and 6.5 m.
        assert!(valid.len() > depth.metres.len() / 2);
        assert!(valid.iter().all(|&d| d > 0.3 && d < 13.2));
    }
    // Depth value = raw / 5000, checked against an independent decode of one pixel.
    let raw = image::open(sequence.frames[0].depth.as_ref().expect("depth"))
        .expect("png")
        .into_luma16();
    let expected = f32::from(raw.get_pixel(320, 240)[0]) / 5000.0;
    let got = decoded[0].depth.as_ref().expect("depth").metres[240 * 640 + 320];
    assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
}

#[test]
fn euroc_frames_stereo_pairs_and_sensor_yaml() {
    let Some(dir) = data_dir(EUROC) else { return };
    let sequence = dataset::open_sequence(&dir, None).expect("opens");
    assert_eq!(sequence.kind, DatasetKind::Euroc);
    assert_eq!(sequence.frames.len(), 95);
    assert_eq!(sequence.sensors, vec![Sensor::Stereo, Sensor::Monocular]);
    assert_eq!(sequence.frames_for(Sensor::Stereo).len(), 95);
    assert_eq!(
        sequence.frames[0].stamp,
        1403715273262142976u64 as f64 * 1e-9
    );
    assert_eq!(
        sequence.frames[94].stamp,
        1403715277962142976u64 as f64 * 1e-9
    );
    assert!(sequence.frames[0]
        .image
        .ends_with("cam0/data/1403715273262142976.png"));
    assert!(sequence.frames[0]
        .right
        .as_ref()
        .expect("right")
        .ends_with("cam1/data/1403715273262142976.png"));
    // cam1/data.csv lists 4 more stamps than there are images: ignored and noted.
    assert!(
        sequence
            .notes
            .iter()
            .any(|n| n.contains("4 rows have no cam0 frame")),
        "{:?}",
        sequence.notes
    );
    assert!(matches!(
        sequence.calibration_source,
        CalibrationSource::EurocSensorYaml(_)
    ));
    let c = &sequence.settings.calibration;
    assert_eq!(
        [c.fx, c.fy, c.cx, c.cy],
        [458.654, 457.296, 367.215, 248.375]
    );
    assert_eq!(
        [c.k1, c.k2, c.p1, c.p2],
        [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
    );
    assert_eq!(
        (c.width, c.height, c.fps),
        (Some(752), Some(480), Some(20.0))
    );
    // Baseline ≈ 0.110 m (the T_BS translations), so bf ≈ 0.110 × 458.654.
    let bf = c.bf.expect("bf");
    assert!((bf / c.fx - 0.110).abs() < 0.001, "baseline {}", bf / c.fx);
    let t_bs = sequence.body_from_camera.expect("T_BS");
    assert_eq!(t_bs[(0, 3)], -0.0216401454975);
    assert_eq!(t_bs[(1, 0)], 0.999557249008);

    let summary = dataset::summarize(&sequence).expect("summary");
    assert_eq!(summary.resolution, [752, 480]);
    // The ns stamps alternate 50000128 / 49999872 ns intervals; f64 seconds add ~0.2 µs.
    assert!(
        (summary.rate_hz - 20.0).abs() < 1e-3,
        "rate {}",
        summary.rate_hz
    );
    let gt = summary.ground_truth.expect("ground truth");
    assert_eq!(gt.poses, 2871);
    assert_eq!(gt.frames_covered, 74);
    assert!((gt.first_stamp - 1403715274.312143).abs() < 1e-5);

    let options = FrameOptions {
        right: true,
        ..FrameOptions::default()
    };
    let frames: Vec<_> = sequence
        .frames_for(Sensor::Stereo)
        .into_iter()
        .take(2)
        .collect();
    for frame in FrameReader::new(frames, options) {
        let frame = frame.expect("decodes");
        assert_eq!((frame.grey.width, frame.grey.height), (752, 480));
        let right = frame.right.expect("right");
        assert_eq!((right.width, right.height), (752, 480));
        assert_ne!(frame.grey.pixels, right.pixels);
    }
}

#[test]
fn settings_option_overrides_the_dataset_calibration() {
    let Some(dir) = data_dir(EUROC) else { return };
    let settings = dir.join("calibration_EuRoC_mono_from_ORB_SLAM2.yaml");
    let sequence = dataset::open_sequence(&dir, Some(&settings)).expect("opens");
    assert_eq!(
        sequence.calibration_source,
        CalibrationSource::SettingsOption(settings.clone())
    );
    assert_eq!(sequence.settings.calibration.fx, 458.654);
    assert_eq!(sequence.settings.calibration.bf, None);
}

#[test]
fn cli_info_json_on_both_datasets() {
    for (relative, kind, frames) in [(TUM, "tum", 200), (EUROC, "euroc", 95)] {
        let Some(dir) = data_dir(relative) else {
            return;
        };
        let output = Command::new(env!("CARGO_BIN_EXE_slamopt"))
            .args(["dataset", "info", "--json", "--check"])
            .arg(&dir)
            .output()
            .expect("runs");
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let value: serde_json::Value =
            serde_json::from_slice(&output.stdout).expect("one JSON object");
        assert_eq!(value["kind"], kind);
        assert_eq!(value["frames"], frames);
        assert_eq!(value["check"]["frames_decoded"], frames);
        assert!(value["calibration"]["source"].is_string());
        assert!(
            value["ground_truth"]["fraction_covered"]
                .as_f64()
                .expect("f64")
                > 0.7
        );
    }
}

/// associate.py with `--offset` on the real lists: offsets make neighbouring frames compete
/// for the same depth image, so the greedy order matters. Expected (pairs, checksum) from
/// `python3 bench/tum_associate_reference.py $SLAMOPT_DATA/tum/rgbd_dataset_freiburg1_rpy
/// OFFSET`; checksum = Σ (1000 · rank of rgb stamp + rank of depth stamp) over the matches.
#[test]
fn tum_association_matches_associate_py_with_offsets() {
    let Some(dir) = data_dir(TUM) else { return };
    let sorted_stamps = |name: &str| {
        let path = dir.join(name);
        let text = std::fs::read_to_string(&path).expect("list");
        let mut stamps: Vec<f64> = dataset::tum::parse_list(&path, &text)
            .expect("parses")
            .iter()
            .map(|entry| entry.stamp)
            .collect();
        stamps.sort_by(f64::total_cmp);
        stamps
    };
    let rgb = sorted_stamps("rgb.txt");
    let depth = sorted_stamps("depth.txt");
    assert_eq!((rgb.len(), depth.len()), (200, 201));
    for (offset, pairs, checksum) in [
        (0.0, 200, 19_919_900),
        (0.016, 194, 19_815_616),
        (-0.016, 193, 19_761_749),
        (0.03, 199, 19_919_701),
    ] {
        let matches = dataset::associate_stamps(&rgb, &depth, offset, 0.02);
        let sum: usize = matches.iter().map(|&(i, j)| 1000 * i + j).sum();
        assert_eq!((matches.len(), sum), (pairs, checksum), "offset {offset}");
    }
}

/// The embedded EuRoC preset carries the same values as ORB-SLAM2's monocular EuRoC settings
/// file shipped with the data (it adds only Camera.width/height from sensor.yaml).
#[test]
fn euroc_preset_matches_orb_slam2_file() {
    let Some(dir) = data_dir(EUROC) else { return };
    let file = dataset::Settings::read(&dir.join("calibration_EuRoC_mono_from_ORB_SLAM2.yaml"))
        .expect("reads");
    let mut preset = dataset::Settings::preset("EuRoC").expect("preset");
    assert_eq!(preset.calibration.width, Some(752));
    assert_eq!(preset.calibration.height, Some(480));
    preset.calibration.width = None;
    preset.calibration.height = None;
    assert_eq!(preset, file);
    // Keypoint undistortion through the calibration (OpenCV's 5 fixed-point iterations, as
    // ORB-SLAM2): a pixel towards the top-left moves outwards (barrel distortion, k1 < 0) and
    // re-distorts to itself within the iterations' residual.
    let c = &file.calibration;
    let corner = nalgebra::Vector2::new(150.0, 100.0);
    let undistorted = c.undistort_keypoint(&corner);
    assert!(
        undistorted.x < corner.x && undistorted.y < corner.y,
        "{undistorted:?}"
    );
    let back = c.distortion().distort_point(&c.pinhole(), &undistorted);
    assert!((back - corner).norm() < 0.05, "{back:?}");
}
