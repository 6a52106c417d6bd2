//! Hostile inputs to `slamopt eval`: each must give exit status 2 and a message naming the
//! file (and the line, where a line is at fault), never a panic and nothing on stdout.
//! Files live in `tests/data/hostile/`. A property test feeds random text to the readers
//! and random trajectories to the pipeline.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use proptest::prelude::*;
use slamopt::eval::{self, formats::parse_trajectory, Alignment, EvalOptions, TrajectoryFormat};

fn hostile_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/hostile")
}

fn slamopt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .current_dir(hostile_dir())
        .output()
        .expect("slamopt runs")
}

/// Runs `slamopt eval ...` (also with `--json`) and checks status 2, the message and no panic.
fn assert_bad_input(args: &[&str], expected: &[&str]) {
    for json in [false, true] {
        let mut full = vec!["eval"];
        full.extend_from_slice(args);
        if json {
            full.push("--json");
        }
        let output = slamopt(&full);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{full:?}: stderr {stderr}");
        assert!(!stderr.contains("panicked"), "{full:?} panicked: {stderr}");
        assert!(output.stdout.is_empty(), "{full:?} printed on stdout");
        for part in expected {
            assert!(
                stderr.contains(part),
                "{full:?}: stderr lacks '{part}': {stderr}"
            );
        }
    }
}

#[test]
fn empty_files_are_refused() {
    assert_bad_input(
        &["ape", "tum", "reference.txt", "empty.txt"],
        &["empty.txt: no poses"],
    );
    assert_bad_input(
        &["ape", "tum", "comments_only.txt", "reference.txt"],
        &["comments_only.txt: no poses"],
    );
}

#[test]
fn non_finite_values_name_file_and_line() {
    assert_bad_input(
        &["ape", "tum", "reference.txt", "nan.txt"],
        &["nan.txt:4:", "column 3", "non-finite"],
    );
    assert_bad_input(
        &["ape", "tum", "reference.txt", "inf.txt", "-a"],
        &["inf.txt:6:", "column 2", "non-finite"],
    );
}

#[test]
fn decreasing_stamps_name_file_and_line() {
    assert_bad_input(
        &["ape", "tum", "reference.txt", "non_monotonic.txt"],
        &["non_monotonic.txt:6:", "earlier than", "--allow-unsorted"],
    );
    // With --allow-unsorted evo's linear fallback associates every pose.
    let output = slamopt(&[
        "eval",
        "ape",
        "tum",
        "reference.txt",
        "non_monotonic.txt",
        "--allow-unsorted",
        "--json",
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("one JSON object");
    assert_eq!(json["matched"], 12);
    assert_eq!(
        json["max"], 0.0,
        "the swapped lines keep their own stamps and poses"
    );
}

#[test]
fn wrong_column_counts_name_file_and_line() {
    assert_bad_input(
        &["ape", "tum", "reference.txt", "wrong_columns.txt"],
        &["wrong_columns.txt:3:", "expected 8", "found 7"],
    );
    assert_bad_input(
        &["ape", "kitti", "kitti_ref.txt", "kitti_wrong_columns.txt"],
        &["kitti_wrong_columns.txt:4:", "expected 12", "found 11"],
    );
    assert_bad_input(
        &["ape", "kitti", "kitti_ref.txt", "kitti_not_rotation.txt"],
        &["kitti_not_rotation.txt:3:", "not a rotation matrix"],
    );
    assert_bad_input(
        &["ape", "euroc", "euroc_short_row.csv", "reference.txt"],
        &["euroc_short_row.csv:3:", "at least 8", "found 6"],
    );
}

#[test]
fn text_garbage_and_binary_files_name_file_and_line() {
    assert_bad_input(
        &["ape", "tum", "garbage.txt", "reference.txt"],
        &["garbage.txt:1:", "'Lorem' is not a number"],
    );
    assert_bad_input(
        &["ape", "tum", "reference.txt", "binary.bin"],
        &["binary.bin:1:", "UTF-8"],
    );
    assert_bad_input(
        &["ape", "tum", "reference.txt", "zero_quaternion.txt"],
        &["zero_quaternion.txt:7:", "zero norm"],
    );
}

#[test]
fn nanoseconds_against_seconds_is_diagnosed() {
    assert_bad_input(
        &["ape", "tum", "reference.txt", "ns_stamps.txt"],
        &[
            "found no matching timestamps",
            "--t-max-diff",
            "--t-offset",
            "unit mix-up",
            "nanoseconds",
        ],
    );
    assert_bad_input(
        &["rpe", "tum", "reference.txt", "disjoint_stamps.txt"],
        &[
            "found no matching timestamps",
            "do not overlap",
            "--t-offset of about -1000",
        ],
    );
}

#[test]
fn nanosecond_stamps_on_both_sides_work_with_a_warning() {
    let output = slamopt(&[
        "eval",
        "ape",
        "tum",
        "ns_stamps.txt",
        "ns_stamps.txt",
        "--json",
    ]);
    assert!(output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("look like nanoseconds"), "{stderr}");
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("one JSON object");
    assert_eq!(json["matched"], 12);
}

#[test]
fn too_few_or_degenerate_poses_refuse_to_align() {
    assert_bad_input(
        &["ape", "tum", "reference.txt", "two_poses.txt", "-a"],
        &["only 2 pose(s)", "at least 3"],
    );
    assert_bad_input(
        &[
            "ape",
            "tum",
            "reference.txt",
            "identical_positions.txt",
            "-as",
        ],
        &["Umeyama alignment is not possible"],
    );
    assert_bad_input(
        &["rpe", "tum", "reference.txt", "collinear.txt", "-a"],
        &["Umeyama alignment is not possible"],
    );
    assert_bad_input(
        &[
            "ape",
            "tum",
            "reference.txt",
            "reference.txt",
            "-a",
            "--n-to-align",
            "2",
        ],
        &["only 2 pose(s)"],
    );
    // Without alignment two poses are a valid (if small) APE.
    let output = slamopt(&[
        "eval",
        "ape",
        "tum",
        "reference.txt",
        "two_poses.txt",
        "--json",
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

#[test]
fn bad_options_and_missing_files_are_bad_input() {
    assert_bad_input(
        &["ape", "tum", "missing.txt", "reference.txt"],
        &["missing.txt: cannot read"],
    );
    assert_bad_input(
        &["ape", "kitti", "kitti_ref.txt", "kitti_short.txt"],
        &[
            "kitti_ref.txt has 6 poses",
            "kitti_short.txt has 5",
            "--ref-times",
        ],
    );
    assert_bad_input(
        &[
            "rpe",
            "tum",
            "reference.txt",
            "reference.txt",
            "--delta",
            "0",
        ],
        &["--delta must be a positive number"],
    );
    assert_bad_input(
        &[
            "rpe",
            "tum",
            "reference.txt",
            "reference.txt",
            "--delta",
            "1.5",
        ],
        &["must be an integer"],
    );
    assert_bad_input(
        &[
            "rpe",
            "tum",
            "reference.txt",
            "reference.txt",
            "--delta",
            "100",
        ],
        &["empty index list"],
    );
    assert_bad_input(
        &[
            "ape",
            "tum",
            "reference.txt",
            "reference.txt",
            "-a",
            "--align-origin",
        ],
        &["cannot be combined"],
    );
    assert_bad_input(
        &[
            "ape",
            "tum",
            "reference.txt",
            "reference.txt",
            "--t-max-diff=-1",
        ],
        &["--t-max-diff must be"],
    );
    assert_bad_input(
        &[
            "ape",
            "kitti",
            "kitti_ref.txt",
            "kitti_ref.txt",
            "--ref-times",
            "reference.txt",
        ],
        &["give both --ref-times and --est-times"],
    );
    assert_bad_input(
        &[
            "ape",
            "kitti",
            "kitti_ref.txt",
            "kitti_ref.txt",
            "--ref-times",
            "two_poses.txt",
            "--est-times",
            "two_poses.txt",
        ],
        &["two_poses.txt:1:", "expected 1 numbers"],
    );
}

#[test]
fn hand_built_inconsistent_trajectories_are_refused() {
    let good = parse_trajectory(
        Path::new("good.txt"),
        b"1 0 0 0 0 0 0 1\n2 1 0 0 0 0 0 1\n3 1 1 0 0 0 0 1\n",
        TrajectoryFormat::Tum,
    )
    .expect("well-formed");
    let mut short_stamps = good.clone();
    short_stamps.stamps = Some(vec![1.0]);
    let mut no_poses = good.clone();
    no_poses.poses.clear();
    let mut nan_pose = good.clone();
    nan_pose.poses[1].translation.x = f64::NAN;
    let rebuilt = eval::Trajectory::new("rebuilt", good.poses.clone(), good.stamps.clone());
    let same = eval::ape(&good, &rebuilt, &EvalOptions::default()).expect("consistent");
    assert_eq!((same.matched, same.stats.max), (3, 0.0));
    for bad in [short_stamps, no_poses, nan_pose] {
        let options = EvalOptions::default();
        assert!(eval::ape(&good, &bad, &options).is_err());
        assert!(eval::rpe(&bad, &good, &options, &eval::RpeOptions::default()).is_err());
    }
}

fn synthetic_trajectory(stamps: &[f64], positions: &[[f64; 3]]) -> String {
    stamps
        .iter()
        .zip(positions)
        .map(|(t, p)| format!("{t} {} {} {} 0 0 0 1\n", p[0], p[1], p[2]))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn readers_never_panic_on_arbitrary_text(text in "[ -~\\n\\t,#]{0,400}") {
        for format in [TrajectoryFormat::Tum, TrajectoryFormat::Kitti, TrajectoryFormat::EurocCsv] {
            let _ = parse_trajectory(Path::new("fuzz.txt"), text.as_bytes(), format);
        }
    }

    #[test]
    fn pipeline_never_panics_on_arbitrary_trajectories(
        ref_stamps in prop::collection::vec(-5.0f64..5.0, 1..12),
        est_stamps in prop::collection::vec(-5.0f64..5.0, 1..12),
        positions in prop::collection::vec(prop::array::uniform3(-1e3f64..1e3), 12),
        alignment in 0usize..5,
        max_diff in 0.0f64..3.0,
    ) {
        let reference = parse_trajectory(
            Path::new("ref.txt"),
            synthetic_trajectory(&ref_stamps, &positions).as_bytes(),
            TrajectoryFormat::Tum,
        ).expect("well-formed");
        let estimate = parse_trajectory(
            Path::new("est.txt"),
            synthetic_trajectory(&est_stamps, &positions[1..]).as_bytes(),
            TrajectoryFormat::Tum,
        ).expect("well-formed");
        let options = EvalOptions {
            alignment: [Alignment::None, Alignment::Se3, Alignment::Sim3, Alignment::ScaleOnly,
                        Alignment::Origin][alignment],
            t_max_diff: max_diff,
            allow_unsorted: true,
            ..EvalOptions::default()
        };
        if let Ok(result) = eval::ape(&reference, &estimate, &options) {
            prop_assert!(result.matched >= 1 && result.matched <= result.max_matches);
            prop_assert_eq!(result.errors.len(), result.matched);
        }
        let _ = eval::rpe(&reference, &estimate, &options, &eval::RpeOptions::default());
    }
}
