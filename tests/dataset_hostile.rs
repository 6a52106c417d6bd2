//! Hostile dataset folders, built in a temporary directory from the committed KITTI fixture's
//! tiny PNGs: a missing image, a truncated PNG, a bad settings field, a missing `rgb.txt`,
//! malformed lists and calibration files. Each must give exit status 2 through the CLI with
//! the file (and field) named, never a panic; the library returns the error as a value.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use slamopt::dataset::{self, DatasetError, FrameOptions, FrameReader, Sensor};

fn grey_png() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/kitti_fixture/sequences/05/image_0/000000.png")
}

/// A fresh, empty folder named after the test (its name contains `freiburg1` so that TUM
/// layouts get the TUM1 preset).
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join(format!("slamopt_hostile_{}", std::process::id()))
        .join(format!("{name}_freiburg1"));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// A two-frame TUM layout with grey PNGs as colour images and no depth.
fn tum_layout(name: &str) -> PathBuf {
    let dir = scratch(name);
    fs::create_dir_all(dir.join("rgb")).expect("rgb dir");
    for stamp in ["1.000000", "1.033000"] {
        fs::copy(grey_png(), dir.join(format!("rgb/{stamp}.png"))).expect("copy png");
    }
    fs::write(
        dir.join("rgb.txt"),
        "# color images\n# file: 'x.bag'\n# timestamp filename\n1.000000 rgb/1.000000.png\n1.033000 rgb/1.033000.png\n",
    )
    .expect("rgb.txt");
    dir
}

fn slamopt(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .arg(dir)
        .output()
        .expect("runs")
}

/// Asserts exit status 2 and that stderr names every `needle`.
fn assert_bad_input(output: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "`{needle}` not in: {stderr}");
    }
}

#[test]
fn a_valid_scratch_layout_is_accepted() {
    // The baseline for the hostile variants below: the same layout unmodified works.
    let dir = tum_layout("valid");
    let output = slamopt(&["dataset", "info", "--check"], &dir);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(text.contains("preset TUM1"), "{text}");
    assert!(text.contains("2 frames decoded (monocular)"), "{text}");
}

#[test]
fn missing_image_is_named() {
    let dir = tum_layout("missing_image");
    fs::remove_file(dir.join("rgb/1.033000.png")).expect("remove");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["rgb/1.033000.png", "rgb.txt:5", "does not exist"],
    );
}

#[test]
fn truncated_png_is_named() {
    let dir = tum_layout("truncated_png");
    let image = dir.join("rgb/1.033000.png");
    let bytes = fs::read(&image).expect("read");
    fs::write(&image, &bytes[..bytes.len() / 2]).expect("truncate");
    // `info` alone reads only the first header; `--check` decodes every frame.
    assert_bad_input(
        &slamopt(&["dataset", "info", "--check"], &dir),
        &["1.033000.png", "cannot decode"],
    );
    // The library yields the first frame, then the error as a value, then stops.
    let sequence = dataset::open_sequence(&dir, None).expect("opens");
    let results: Vec<_> = FrameReader::new(
        sequence.frames_for(Sensor::Monocular),
        FrameOptions::default(),
    )
    .collect();
    assert_eq!(results.len(), 2);
    assert!(results[0].is_ok());
    match &results[1] {
        Err(err @ DatasetError::Decode { path, .. }) => {
            assert_eq!(path, &image);
            assert!(err.is_bad_input());
        }
        other => panic!("expected a decode error, got {other:?}"),
    }
}

#[test]
fn truncated_first_image_fails_plain_info() {
    let dir = tum_layout("truncated_header");
    let image = dir.join("rgb/1.000000.png");
    fs::write(&image, &fs::read(&image).expect("read")[..10]).expect("truncate");
    assert_bad_input(&slamopt(&["dataset", "info"], &dir), &["1.000000.png"]);
}

#[test]
fn bad_settings_field_is_named() {
    let dir = tum_layout("bad_settings");
    fs::write(
        dir.join("settings.yaml"),
        "%YAML:1.0\nCamera.fx: 517.3\nCamera.fy: five hundred\nCamera.cx: 318.6\nCamera.cy: 255.3\n",
    )
    .expect("settings");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["settings.yaml", "Camera.fy", "line 3"],
    );
    // The same file through --settings, on an otherwise fine folder.
    let good = tum_layout("bad_settings_option");
    let settings = dir.join("settings.yaml");
    let output = Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(["dataset", "info", "--settings"])
        .arg(&settings)
        .arg(&good)
        .output()
        .expect("runs");
    assert_bad_input(&output, &["settings.yaml", "Camera.fy"]);
}

#[test]
fn out_of_range_settings_field_is_named() {
    let dir = tum_layout("range_settings");
    fs::write(
        dir.join("settings.yaml"),
        "Camera.fx: 517.3\nCamera.fy: 516.4\nCamera.cx: 318.6\nCamera.cy: 255.3\nORBextractor.nLevels: 0\n",
    )
    .expect("settings");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["settings.yaml", "ORBextractor.nLevels"],
    );
}

#[test]
fn missing_rgb_txt_is_named() {
    let dir = tum_layout("missing_rgb_txt");
    fs::remove_file(dir.join("rgb.txt")).expect("remove");
    fs::write(dir.join("depth.txt"), "# depth maps\n").expect("depth.txt");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["rgb.txt", "cannot read"],
    );
}

#[test]
fn malformed_list_line_is_named() {
    let dir = tum_layout("bad_stamp");
    fs::write(
        dir.join("rgb.txt"),
        "# c\n1.0 rgb/1.000000.png\nabc rgb/1.033000.png\n",
    )
    .expect("rgb.txt");
    assert_bad_input(&slamopt(&["dataset", "info"], &dir), &["rgb.txt:3", "abc"]);
}

#[test]
fn eight_bit_depth_is_rejected_by_name() {
    let dir = tum_layout("eight_bit_depth");
    fs::create_dir_all(dir.join("depth")).expect("depth dir");
    fs::copy(grey_png(), dir.join("depth/1.000010.png")).expect("copy");
    fs::write(dir.join("depth.txt"), "1.000010 depth/1.000010.png\n").expect("depth.txt");
    assert_bad_input(
        &slamopt(&["dataset", "info", "--check"], &dir),
        &["depth/1.000010.png", "16-bit"],
    );
}

#[test]
fn no_calibration_and_unknown_layout_are_bad_input() {
    let dir = std::env::temp_dir()
        .join(format!("slamopt_hostile_{}", std::process::id()))
        .join("plain_tum");
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(dir.join("rgb")).expect("dir");
    fs::copy(grey_png(), dir.join("rgb/1.png")).expect("copy");
    fs::write(dir.join("rgb.txt"), "1.0 rgb/1.png\n").expect("rgb.txt");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["no calibration", "--settings"],
    );

    let empty = scratch("empty");
    assert_bad_input(&slamopt(&["dataset", "info"], &empty), &["not a TUM RGB-D"]);
    assert_bad_input(
        &slamopt(&["dataset", "info"], &empty.join("does_not_exist")),
        &["does_not_exist"],
    );
}

fn euroc_layout(name: &str) -> PathBuf {
    let dir = scratch(name);
    let cam0 = dir.join("mav0/cam0");
    fs::create_dir_all(cam0.join("data")).expect("cam0");
    fs::copy(grey_png(), cam0.join("data/100.png")).expect("copy");
    fs::write(
        cam0.join("data.csv"),
        "#timestamp [ns],filename\n100,100.png\n",
    )
    .expect("csv");
    fs::write(
        cam0.join("sensor.yaml"),
        "%YAML:1.0\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1, 0, 0, 0,\n         0, 1, 0, 0,\n         0, 0, 1, 0,\n         0, 0, 0, 1]\nrate_hz: 20\nresolution: [16, 8]\nintrinsics: [458.6, 457.3, 8.0, 4.0]\ndistortion_model: radial-tangential\ndistortion_coefficients: [-0.28, 0.07, 0.0002, 0.00002]\n",
    )
    .expect("sensor.yaml");
    dir
}

#[test]
fn euroc_hostile_inputs() {
    let dir = euroc_layout("euroc_ok");
    let output = slamopt(&["dataset", "info", "--check"], &dir);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );

    let dir = euroc_layout("euroc_bad_csv");
    fs::write(
        dir.join("mav0/cam0/data.csv"),
        "#h\n100,100.png\n1e3x,x.png\n",
    )
    .expect("csv");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["data.csv:3", "1e3x"],
    );

    let dir = euroc_layout("euroc_bad_sensor");
    let sensor = dir.join("mav0/cam0/sensor.yaml");
    let text = fs::read_to_string(&sensor).expect("read");
    fs::write(
        &sensor,
        text.replace("[458.6, 457.3, 8.0, 4.0]", "[458.6, 457.3, 8.0]"),
    )
    .expect("write");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["sensor.yaml", "intrinsics", "expected 4 numbers"],
    );

    let dir = euroc_layout("euroc_missing_image");
    fs::remove_file(dir.join("mav0/cam0/data/100.png")).expect("remove");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["100.png", "data.csv:2"],
    );
}

#[test]
fn kitti_hostile_inputs() {
    let source =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/kitti_fixture/sequences/05");
    let make = |name: &str| {
        let dir = scratch(name);
        for camera in ["image_0", "image_1"] {
            fs::create_dir_all(dir.join(camera)).expect("dir");
            for i in 0..3 {
                let file = format!("{camera}/{i:06}.png");
                fs::copy(source.join(&file), dir.join(&file)).expect("copy");
            }
        }
        for file in ["times.txt", "calib.txt"] {
            fs::copy(source.join(file), dir.join(file)).expect("copy");
        }
        dir
    };
    let dir = make("kitti_no_p0");
    let calib = fs::read_to_string(dir.join("calib.txt")).expect("read");
    let without_p0: String = calib
        .lines()
        .filter(|l| !l.starts_with("P0"))
        .map(|l| format!("{l}\n"))
        .collect();
    fs::write(dir.join("calib.txt"), without_p0).expect("write");
    assert_bad_input(&slamopt(&["dataset", "info"], &dir), &["calib.txt", "P0"]);

    let dir = make("kitti_short_p1");
    fs::write(
        dir.join("calib.txt"),
        calib.replace("P1: 7.070912000000e+02 ", "P1: "),
    )
    .expect("write");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["calib.txt:2", "12 numbers"],
    );

    let dir = make("kitti_missing_right");
    fs::remove_file(dir.join("image_1/000002.png")).expect("remove");
    assert_bad_input(
        &slamopt(&["dataset", "info"], &dir),
        &["image_1/000002.png", "times.txt:3"],
    );
}

#[test]
fn folder_with_tum_and_euroc_layouts_opens_as_tum_unless_forced() {
    // `slamopt dataset synth` writes both layouts into one folder.
    let dir = euroc_layout("both_layouts");
    fs::create_dir_all(dir.join("rgb")).expect("rgb dir");
    fs::copy(grey_png(), dir.join("rgb/1.000000.png")).expect("copy");
    fs::write(dir.join("rgb.txt"), "1.000000 rgb/1.000000.png\n").expect("rgb.txt");
    let tum = dataset::open_sequence(&dir, None).expect("tum");
    assert_eq!(tum.kind, dataset::DatasetKind::TumRgbd);
    assert!(
        tum.notes.iter().any(|n| n.contains("mav0")),
        "{:?}",
        tum.notes
    );
    let euroc =
        dataset::open_sequence_as(&dir, Some(dataset::DatasetKind::Euroc), None).expect("euroc");
    assert_eq!(euroc.kind, dataset::DatasetKind::Euroc);
    assert!((euroc.frames[0].stamp - 100e-9).abs() < 1e-18);
    let output = Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(["dataset", "info", "--layout", "euroc"])
        .arg(&dir)
        .output()
        .expect("runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(String::from_utf8_lossy(&output.stdout).contains("EuRoC"));
}

#[test]
fn missing_settings_option_file_is_named() {
    let dir = tum_layout("missing_settings_option");
    let output = Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(["dataset", "info", "--settings", "/nonexistent/ORB.yaml"])
        .arg(&dir)
        .output()
        .expect("runs");
    assert_bad_input(&output, &["/nonexistent/ORB.yaml", "cannot read"]);
}
