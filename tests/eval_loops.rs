//! `slamopt eval loops`: a run folder's loop diagnoses judged against the dataset's ground
//! truth (the best candidate of each keyframe a true revisit or not), on a rendered desk
//! sequence whose ground truth the test reads itself; and its bad-input contract.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::{json, Value};

fn slamopt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .output()
        .expect("slamopt runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("slamopt-eval-loops-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// `(stamp, position)` of every ground-truth pose, read as the evaluator reads it.
fn ground_truth(dir: &Path) -> Vec<(f64, [f64; 3])> {
    let trajectory = slamopt::eval::read_trajectory(
        &dir.join("groundtruth.txt"),
        slamopt::eval::TrajectoryFormat::Tum,
    )
    .expect("ground truth");
    let stamps = trajectory.stamps.clone().expect("TUM stamps");
    stamps
        .into_iter()
        .zip(&trajectory.poses)
        .map(|(t, pose)| (t, pose.translation.into()))
        .collect()
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// `slamopt eval loops RUN --dataset DIR EXTRA...`.
fn eval_loops(run: &Path, dataset: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "eval",
        "loops",
        run.to_str().expect("utf-8"),
        "--dataset",
        dataset.to_str().expect("utf-8"),
    ];
    args.extend_from_slice(extra);
    slamopt(&args)
}

/// A loop event as the run folder's `loops.json` holds it.
fn event(keyframe: u32, stamp: f64, candidate: u32, candidate_stamp: f64, stage: &str) -> Value {
    json!({
        "keyframe": keyframe, "frame_index": keyframe, "candidates": 1, "consistent": 0,
        "verified_attempts": 0, "outcome": if stage == "accepted" { "closed" } else { "rejected" },
        "loop_keyframe": if stage == "accepted" { Some(candidate) } else { None },
        "diagnosis": {
            "timestamp": stamp, "stage": stage, "min_score": 0.02, "scored": 3,
            "best_candidate": candidate, "best_candidate_timestamp": candidate_stamp,
            "best_score": 0.05, "candidates": 1, "consistency": 0, "consistency_required": 3,
            "consistent": 0, "best_bow_matches": 0, "ransac_hypotheses": 0,
            "best_sim3_inliers": 0, "projection_matches": 0
        },
        "inliers": 0, "matched_points": 0, "correction_translation": 0.0,
        "correction_rotation_deg": 0.0, "correction_scale": 1.0, "fused_points": 0,
        "essential_graph_edges": 0, "task_ms": {}, "task_outcomes": {}, "failures": [],
        "total_ms": 0.0
    })
}

#[test]
fn best_candidates_are_judged_by_the_ground_truth() {
    let dir = scratch("desk");
    let data = dir.join("desk");
    let output = slamopt(&[
        "dataset",
        "synth",
        data.to_str().expect("utf-8"),
        "--scene",
        "desk",
        "--frames",
        "40",
        "--no-stereo",
    ]);
    assert!(output.status.success(), "{output:?}");
    let truth = ground_truth(&data);
    assert_eq!(truth.len(), 40);
    // The frame farthest from frame 0, and frame 1 (next to it).
    let far = (1..truth.len())
        .max_by(|&a, &b| {
            distance(truth[a].1, truth[0].1).total_cmp(&distance(truth[b].1, truth[0].1))
        })
        .expect("frames");
    let far_distance = distance(truth[far].1, truth[0].1);
    let near_distance = distance(truth[1].1, truth[0].1);
    assert!(near_distance < 0.05 && far_distance > near_distance);
    let run = dir.join("run");
    std::fs::create_dir_all(&run).expect("run dir");
    let events = json!([
        event(1, truth[1].0, 0, truth[0].0, "accepted"),
        event(2, truth[far].0, 0, truth[0].0, "consistency"),
        event(3, truth[far].0 + 100.0, 0, truth[0].0, "score"),
        // Closed with keyframe 1, not its best candidate: keyframe 1's stamp is its own event's.
        event(4, truth[2].0, 0, truth[0].0, "accepted"),
    ]);
    let mut events = events;
    events[3]["loop_keyframe"] = json!(1);
    std::fs::write(run.join("loops.json"), events.to_string()).expect("loops.json");
    let max_distance = format!("{}", (near_distance + far_distance) / 2.0);
    let output = eval_loops(
        &run,
        &data,
        &[
            "--max-distance",
            &max_distance,
            "--max-angle",
            "180",
            "--json",
        ],
    );
    assert!(output.status.success(), "{output:?}");
    let report: Value = serde_json::from_slice(&output.stdout).expect("one JSON object");
    assert_eq!(report["keyframes"], 4);
    assert_eq!(
        report["judged"], 3,
        "the keyframe without ground truth is left out"
    );
    assert_eq!(report["true_revisits"], 2);
    let candidates = report["candidates"].as_array().expect("rows");
    assert_eq!(candidates[0]["true_revisit"], true);
    let judged = candidates[1]["distance"].as_f64().expect("distance");
    assert!(
        (judged - far_distance).abs() < 1e-6,
        "{judged} vs {far_distance}"
    );
    assert_eq!(report["closed"][0]["keyframe"], 1);
    assert!(report["closed"][0]["distance"].as_f64().expect("judged") < 0.05);
    assert_eq!(report["closed"][1]["loop_keyframe"], 1);
    let closed_distance = report["closed"][1]["distance"].as_f64().expect("judged");
    assert!(
        (closed_distance - distance(truth[2].1, truth[1].1)).abs() < 1e-6,
        "{closed_distance}"
    );
    assert_eq!(report["loops_closed"], 2);
    // The table names the stages.
    let table = eval_loops(&run.join("loops.json"), &data, &[]);
    assert!(table.status.success(), "{table:?}");
    let text = String::from_utf8(table.stdout).expect("utf-8");
    assert!(
        text.contains("consistency")
            && text.contains("accepted")
            && text.contains("loop at keyframe 4 (frame 4) with keyframe 1"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_without_loops_json_or_a_bad_limit_is_bad_input() {
    let dir = scratch("bad");
    let output = eval_loops(&dir, &dir, &[]);
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("loops.json"), "{stderr}");
    std::fs::write(dir.join("loops.json"), "[{\"keyframe\": 1").expect("write");
    let output = eval_loops(&dir, &dir, &[]);
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    assert!(String::from_utf8_lossy(&output.stderr).contains("loops.json"));
    let output = eval_loops(&dir, &dir, &["--max-angle=-1"]);
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    assert!(String::from_utf8_lossy(&output.stderr).contains("--max-angle"));
    let _ = std::fs::remove_dir_all(&dir);
}
