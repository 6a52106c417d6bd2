//! `slamopt replay` on the command line: `--all-methods` runs all seven method × schedule
//! combinations (JSON array and table), a replay with the captured configuration reproduces the
//! final cost bit for bit, `--export-bal` writes a BAL problem whose cost at the initial values
//! equals the capture's, and bad files exit with status 2 naming the file.

mod support;

use std::path::PathBuf;
use std::process::Command;

use slamopt::problems::ba_synth::{SynthBa, SynthBaSpec};
use slamopt::problems::ba_types::GlobalBaInput;
use slamopt::problems::bal::BalProblem;
use slamopt::problems::capture::Capture;
use slamopt::problems::global_ba::GlobalBaTask;
use slamopt::problems::{TaskControl, TaskSolverConfig};

fn slamopt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-replay-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn synth() -> SynthBa {
    SynthBa::generate(&SynthBaSpec {
        keyframes: 6,
        fixed_keyframes: 2,
        points: 120,
        outlier_fraction: 0.05,
        seed: 41,
        ..SynthBaSpec::default()
    })
}

fn local_ba_capture(name: &str) -> (PathBuf, Capture) {
    let capture = support::ba::recorded_local_ba(synth().start);
    let path = scratch(name);
    capture.write(&path).expect("capture written");
    (path, capture)
}

#[test]
fn all_methods_runs_seven_combinations() {
    let (path, capture) = local_ba_capture("all.json");
    let out = slamopt()
        .args(["replay", path.to_str().unwrap(), "--all-methods", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<(String, String)> = rows
        .iter()
        .map(|r| {
            (
                r["method"].as_str().unwrap().to_string(),
                r["schedule"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let expected = [
        ("gauss-newton", "g2o"),
        ("levenberg-marquardt", "g2o"),
        ("dogleg", "g2o"),
        ("gauss-newton", "ceres"),
        ("levenberg-marquardt", "ceres"),
        ("dogleg", "ceres"),
        ("subspace-dogleg", "ceres"),
    ];
    assert_eq!(
        names,
        expected
            .iter()
            .map(|(m, s)| (m.to_string(), s.to_string()))
            .collect::<Vec<_>>()
    );
    for row in &rows {
        assert_eq!(row["task"], "local_ba");
        let initial = row["initial_cost"].as_f64().unwrap();
        let fin = row["final_cost"].as_f64().unwrap();
        assert!(fin < initial, "{row}");
    }
    // lm/g2o is the captured configuration: its final cost is the captured one, bit for bit.
    assert_eq!(rows[1]["reproduces_capture"], true);
    assert_eq!(
        rows[1]["final_cost"].as_f64().unwrap().to_bits(),
        capture.report.final_cost.to_bits()
    );

    let out = slamopt()
        .args(["replay", path.to_str().unwrap(), "--all-methods"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.lines().count(), 2 + 7, "{text}");
    assert!(text.contains("sdl"), "{text}");
}

#[test]
fn single_replay_with_overrides() {
    let (path, capture) = local_ba_capture("single.json");
    let out = slamopt()
        .args(["replay", path.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let row: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(row["reproduces_capture"], true);
    assert_eq!(
        row["final_cost"].as_f64().unwrap().to_bits(),
        capture.report.final_cost.to_bits()
    );
    let out = slamopt()
        .args([
            "replay",
            path.to_str().unwrap(),
            "--method",
            "dl",
            "--linear",
            "dense-schur",
            "--iterations",
            "3,4",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let row: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(row["method"], "dogleg");
    assert_eq!(row["linear_solver"], "dense-schur");
    assert!(row["iterations"].as_u64().unwrap() <= 7);
    let out = slamopt()
        .args(["replay", path.to_str().unwrap(), "--iterations", "3"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("local_ba.iterations"));
}

#[test]
fn export_bal_cost_equals_the_captured_initial_cost() {
    let mut scene = synth().start;
    for o in &mut scene.observations {
        o.u_right = None;
        o.octave = 0;
    }
    let input = GlobalBaInput {
        scene,
        robust: false,
        iterations: 10,
    };
    let (_, report, capture) = Capture::solve_and_record::<GlobalBaTask>(
        &input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    let path = scratch("gba.json");
    capture.write(&path).unwrap();
    let bal_path = scratch("gba_bal.txt");
    let out = slamopt()
        .args([
            "replay",
            path.to_str().unwrap(),
            "--export-bal",
            bal_path.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bal = BalProblem::read(&bal_path).unwrap();
    assert_eq!(bal.cameras.len(), input.scene.keyframes.len());
    assert_eq!(bal.observations.len(), input.scene.observations.len());
    // Mono, octave 0 (Ω = I), no kernel: the capture's initial ½χ² is the BAL objective.
    let relative = (bal.cost() - report.initial_cost).abs() / report.initial_cost;
    assert!(
        relative < 1e-9,
        "BAL {} vs capture {}",
        bal.cost(),
        report.initial_cost
    );
    assert_eq!(bal.behind_camera_count(), 0);
}

#[test]
fn bad_files_exit_2_naming_the_file() {
    let path = scratch("not_a_capture.json");
    std::fs::write(&path, "{\"format\": \"slamopt-capture\", \"version\": 1}").unwrap();
    let out = slamopt()
        .args(["replay", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not_a_capture.json"), "{err}");
    let missing = scratch("missing.json");
    let out = slamopt()
        .args(["replay", missing.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.json"));
    let (path, _) = local_ba_capture("pose_export.json");
    let mut capture = Capture::read(&path).unwrap();
    capture.task = slamopt::problems::TaskKind::Pose;
    capture.write(&path).unwrap();
    let out = slamopt()
        .args([
            "replay",
            path.to_str().unwrap(),
            "--export-bal",
            "/dev/null",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}
