//! KITTI odometry reader on the committed fixture `tests/data/kitti_fixture/` (written by
//! `bench/make_kitti_fixture.py`: sequence `05`, 3 stereo frames of 16×8 grey PNGs,
//! `calib.txt` with KITTI 04-12's P0/P1, `poses/05.txt`).

use std::path::{Path, PathBuf};
use std::process::Command;

use slamopt::dataset::{self, CalibrationSource, DatasetKind, FrameOptions, FrameReader, Sensor};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/kitti_fixture/sequences/05")
}

#[test]
fn kitti_fixture_frames_calibration_and_poses() {
    let sequence = dataset::open_sequence(&fixture(), None).expect("opens");
    assert_eq!(sequence.kind, DatasetKind::Kitti);
    assert_eq!(sequence.frames.len(), 3);
    assert_eq!(sequence.sensors, vec![Sensor::Stereo, Sensor::Monocular]);
    assert_eq!(sequence.frames[0].stamp, 0.0);
    assert_eq!(sequence.frames[2].stamp, 0.2073224);
    assert!(sequence.frames[1].image.ends_with("image_0/000001.png"));
    assert!(sequence.frames[1]
        .right
        .as_ref()
        .expect("right")
        .ends_with("image_1/000001.png"));
    let c = &sequence.settings.calibration;
    assert_eq!(
        [c.fx, c.fy, c.cx, c.cy],
        [707.0912, 707.0912, 601.8873, 183.1104]
    );
    assert_eq!(c.bf, Some(379.8145));
    // Sequence 05 takes ORB-SLAM2's KITTI04-12 ORB parameters (iniThFAST 12).
    assert_eq!(sequence.settings.orb.ini_th_fast, 12);
    assert_eq!(sequence.settings.orb.n_features, 2000);
    assert!(matches!(
        &sequence.calibration_source,
        CalibrationSource::KittiCalib { preset, .. } if preset == "KITTI04-12"
    ));
    let gt = sequence.ground_truth.as_ref().expect("poses/05.txt");
    assert!(gt.path.ends_with("poses/05.txt"));

    let summary = dataset::summarize(&sequence).expect("summary");
    assert_eq!(summary.resolution, [16, 8]);
    assert_eq!(summary.stereo_pairs, Some(3));
    assert!((summary.rate_hz - 1.0 / 0.1036612).abs() < 1e-6);
    let coverage = summary.ground_truth.expect("coverage");
    assert_eq!((coverage.poses, coverage.frames_covered), (3, 3));
    assert_eq!(coverage.last_stamp, 0.2073224);
}

#[test]
fn kitti_fixture_pixels_decode_exactly() {
    let sequence = dataset::open_sequence(&fixture(), None).expect("opens");
    let options = FrameOptions {
        right: true,
        ..FrameOptions::default()
    };
    let frames: Vec<_> = FrameReader::new(sequence.frames_for(Sensor::Stereo), options)
        .collect::<Result<_, _>>()
        .expect("decodes");
    assert_eq!(frames.len(), 3);
    // bench/make_kitti_fixture.py: value(x, y) = (16 x + 8 y + 10 i + 3 c) mod 256.
    for (i, frame) in frames.iter().enumerate() {
        for (camera, image) in [(0, &frame.grey), (1, frame.right.as_ref().expect("right"))] {
            for y in 0..8usize {
                for x in 0..16usize {
                    let expected = ((16 * x + 8 * y + 10 * i + 3 * camera) % 256) as u8;
                    assert_eq!(image.pixels[y * 16 + x], expected, "frame {i} cam {camera}");
                }
            }
        }
    }
}

#[test]
fn kitti_fixture_through_the_cli() {
    let output = Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(["dataset", "info"])
        .arg(fixture())
        .output()
        .expect("runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(text.contains("KITTI odometry"), "{text}");
    assert!(
        text.contains("calib.txt (ORB parameters from preset KITTI04-12)"),
        "{text}"
    );
    assert!(text.contains("3 of 3 frames"), "{text}");
}

#[test]
fn dropping_the_reader_early_stops_the_decoder() {
    let sequence = dataset::open_sequence(&fixture(), None).expect("opens");
    // A bound of 1 frame: the decoder blocks on the second frame until it is consumed or the
    // reader is dropped; the drop must not hang.
    let options = FrameOptions {
        prefetch: 1,
        ..FrameOptions::default()
    };
    let mut reader = FrameReader::new(sequence.frames_for(Sensor::Monocular), options);
    let first = reader.next().expect("one frame").expect("decodes");
    assert_eq!(first.index, 0);
    drop(reader);
    let all: Vec<_> = FrameReader::new(
        sequence.frames_for(Sensor::Monocular),
        FrameOptions::default(),
    )
    .map(|frame| frame.expect("decodes").index)
    .collect();
    assert_eq!(all, vec![0, 1, 2]);
}
