//! The `slamopt eval` command line beyond parity: the evo-like table, `--save-errors`,
//! KITTI with times files, evo's underscore flag spellings and the JSON contract.
//! Needs the evo trajectories under `$SLAMOPT_DATA` (default `../shared/data`); skips with
//! a printed reason when they are absent.

mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn evo_dir() -> Option<PathBuf> {
    support::shared_data("trajectories/evo")
}

fn run(dir: &Path, args: &[&str]) -> (String, String) {
    let output = Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("slamopt runs");
    let stdout = String::from_utf8(output.stdout).expect("UTF-8");
    let stderr = String::from_utf8(output.stderr).expect("UTF-8");
    assert!(output.status.success(), "{args:?}: {stderr}");
    (stdout, stderr)
}

fn json(dir: &Path, args: &[&str]) -> Value {
    let mut full = args.to_vec();
    full.push("--json");
    let (stdout, _) = run(dir, &full);
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "exactly one line of JSON: {stdout}"
    );
    serde_json::from_str(stdout.trim()).expect("one JSON object")
}

#[test]
fn table_looks_like_evo() {
    let Some(dir) = evo_dir() else { return };
    let (stdout, _) = run(
        &dir,
        &[
            "eval",
            "ape",
            "tum",
            "fr2_desk_groundtruth.txt",
            "fr2_desk_ORB.txt",
            "-a",
        ],
    );
    assert!(
        stdout.contains("Found 2174 of max. 2893 possible matching timestamps"),
        "{stdout}"
    );
    assert!(
        stdout.contains("APE w.r.t. translation part (m)\n(with SE(3) Umeyama alignment)\n\n"),
        "{stdout}"
    );
    // evo prints the statistics sorted by name, right-aligned to 10, a tab, 6 decimals.
    let stats: Vec<&str> = stdout.lines().rev().take(7).collect();
    assert_eq!(
        stats,
        [
            "       std\t0.003129",
            "       sse\t0.143305",
            "      rmse\t0.008119",
            "       min\t0.000350",
            "    median\t0.007415",
            "      mean\t0.007492",
            "       max\t0.024300",
        ]
    );
}

#[test]
fn save_errors_writes_the_per_pose_series() {
    let Some(dir) = evo_dir() else { return };
    let out = std::env::temp_dir().join(format!("slamopt_errors_{}.txt", std::process::id()));
    let out_arg = out.to_str().expect("UTF-8 temp path");
    let result = json(
        &dir,
        &[
            "eval",
            "rpe",
            "tum",
            "fr2_desk_groundtruth.txt",
            "fr2_desk_ORB.txt",
            "-a",
            "--save-errors",
            out_arg,
        ],
    );
    let text = std::fs::read_to_string(&out).expect("errors written");
    std::fs::remove_file(&out).ok();
    let rows: Vec<(f64, f64)> = text
        .lines()
        .filter(|line| !line.starts_with('#'))
        .map(|line| {
            let mut fields = line.split(' ').map(|f| f.parse::<f64>().expect("number"));
            (fields.next().expect("stamp"), fields.next().expect("error"))
        })
        .collect();
    assert_eq!(rows.len() as u64, result["pairs"].as_u64().expect("pairs"));
    let sse: f64 = rows.iter().map(|(_, e)| e * e).sum();
    let expected = result["sse"].as_f64().expect("sse");
    assert!(
        (sse - expected).abs() <= 1e-9 * expected,
        "{sse} vs {expected}"
    );
    assert!(rows.windows(2).all(|w| w[1].0 > w[0].0), "stamps increase");
    assert!(rows[0].0 > 1.3e9, "stamps are the estimate's, in seconds");
}

#[test]
fn kitti_with_times_files_equals_index_matching() {
    let Some(dir) = evo_dir() else { return };
    let by_index = json(
        &dir,
        &[
            "eval",
            "ape",
            "kitti",
            "KITTI_00_gt.txt",
            "KITTI_00_ORB.txt",
            "-a",
        ],
    );
    let by_time = json(
        &dir,
        &[
            "eval",
            "ape",
            "kitti",
            "KITTI_00_gt.txt",
            "KITTI_00_ORB.txt",
            "-a",
            "--ref-times",
            "KITTI_00_gt_times.txt",
            "--est-times",
            "KITTI_00_gt_times.txt",
        ],
    );
    for key in [
        "matched",
        "max_matches",
        "rmse",
        "mean",
        "median",
        "std",
        "min",
        "max",
        "sse",
    ] {
        assert_eq!(by_index[key], by_time[key], "{key}");
    }
    assert_eq!(by_index["matched"], 4541);
    // Shifting the estimate by half a frame period (~0.05 s) with the default tolerance
    // of 0.01 s leaves no match at all.
    let output = Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args([
            "eval",
            "ape",
            "kitti",
            "KITTI_00_gt.txt",
            "KITTI_00_ORB.txt",
            "--ref-times",
            "KITTI_00_gt_times.txt",
            "--est-times",
            "KITTI_00_gt_times.txt",
            "--t-offset",
            "0.05",
        ])
        .current_dir(&dir)
        .output()
        .expect("slamopt runs");
    assert_eq!(output.status.code(), Some(2));
}

#[test]
fn evo_flag_spellings_are_accepted() {
    let Some(dir) = evo_dir() else { return };
    let hyphen = json(
        &dir,
        &[
            "eval",
            "ape",
            "tum",
            "fr2_desk_groundtruth.txt",
            "fr2_desk_ORB.txt",
            "-as",
            "--t-max-diff",
            "0.02",
            "--n-to-align",
            "500",
        ],
    );
    let underscore = json(
        &dir,
        &[
            "eval",
            "ape",
            "tum",
            "fr2_desk_groundtruth.txt",
            "fr2_desk_ORB.txt",
            "-a",
            "--correct_scale",
            "--t_max_diff",
            "0.02",
            "--n_to_align",
            "500",
        ],
    );
    assert_eq!(hyphen, underscore);
    assert_eq!(hyphen["matched"], 2225);
    assert_eq!(hyphen["alignment"], "with Sim(3) Umeyama alignment");
    assert_eq!(hyphen["relation"], "trans_part");
    let matrix = hyphen["alignment_matrix"].as_array().expect("4x4");
    assert_eq!(matrix.len(), 4);
    assert_eq!(matrix[3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
}

#[test]
fn unaligned_json_has_null_scale_and_matrix_and_path_lengths() {
    let Some(dir) = evo_dir() else { return };
    let result = json(
        &dir,
        &["eval", "ape", "euroc", "V102_groundtruth.csv", "V102.txt"],
    );
    assert!(result["scale"].is_null());
    assert!(result["alignment_matrix"].is_null());
    assert_eq!(result["alignment"], "not aligned");
    let ref_length = result["ref_path_length"].as_f64().expect("length");
    let est_length = result["est_path_length"].as_f64().expect("length");
    assert!(
        ref_length > 1.0 && est_length > 1.0,
        "{ref_length} {est_length}"
    );
    assert_eq!(
        result["max_matches"].as_u64(),
        Some(807),
        "the estimate (807 poses) is the shorter trajectory"
    );
}
