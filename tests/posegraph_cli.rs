//! `slamopt solve g2o` on the command line: the `--json` object, the per-iteration table,
//! `--out`, and exit status 2 naming file and line for malformed input.

mod support;

use std::path::PathBuf;
use std::process::Command;

fn slamopt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-posegraph-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

/// A square loop with noisy odometry: 4 poses, 4 edges.
const SQUARE: &str = "\
VERTEX_SE2 0 0 0 0
VERTEX_SE2 1 1.1 0.1 1.5
VERTEX_SE2 2 1.0 1.2 3.0
VERTEX_SE2 3 -0.1 0.9 -1.6
EDGE_SE2 0 1 1 0 1.5707963 100 0 0 100 0 400
EDGE_SE2 1 2 1 0 1.5707963 100 0 0 100 0 400
EDGE_SE2 2 3 1 0 1.5707963 100 0 0 100 0 400
EDGE_SE2 3 0 1 0 1.5707963 100 0 0 100 0 400
";

#[test]
fn json_object_has_the_contract_keys() {
    let input = scratch("square.g2o");
    std::fs::write(&input, SQUARE).expect("write input");
    let out = scratch("square-opt.g2o");
    let output = slamopt()
        .args(["solve", "g2o"])
        .arg(&input)
        .args(["--method", "lm", "--schedule", "ceres", "--json", "--out"])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8(output.stdout).expect("utf-8");
    assert_eq!(
        stdout.lines().count(),
        1,
        "exactly one line of JSON: {stdout}"
    );
    let json: serde_json::Value = serde_json::from_str(&stdout).expect("valid JSON");
    for key in [
        "initial_cost",
        "final_cost",
        "initial_chi2",
        "final_chi2",
        "iterations",
        "successful_steps",
        "rejected_steps",
        "termination",
        "time_s",
        "method",
        "schedule",
        "residual",
        "vertices",
        "edges",
        "non_pd_information",
    ] {
        assert!(json.get(key).is_some(), "missing key {key}: {json}");
    }
    assert_eq!(json["vertices"], 4);
    assert_eq!(json["edges"], 4);
    assert_eq!(json["residual"], "log");
    assert_eq!(json["method"], "levenberg-marquardt");
    let initial = json["initial_cost"].as_f64().expect("number");
    let final_cost = json["final_cost"].as_f64().expect("number");
    assert!(final_cost < 1e-6 * initial, "{initial} → {final_cost}");
    let chi2 = json["final_chi2"].as_f64().expect("number");
    assert!((chi2 - 2.0 * final_cost).abs() <= 1e-12 * (1.0 + chi2));
    let written = slamopt::problems::posegraph::read_g2o(&out).expect("--out file parses");
    assert_eq!(written.vertices.len(), 4);
    // The optimised square closes: vertex 2 sits at (1, 1) relative to vertex 0.
    let v2 = &written.vertices[2].estimate;
    assert!(
        (v2[0] - 1.0).abs() < 1e-4 && (v2[1] - 1.0).abs() < 1e-4,
        "{v2:?}"
    );
}

#[test]
fn table_and_summary_without_json() {
    let input = scratch("square-table.g2o");
    std::fs::write(&input, SQUARE).expect("write input");
    let output = slamopt()
        .args(["solve", "g2o"])
        .arg(&input)
        .args(["--method", "dl", "--residual", "g2o"])
        .output()
        .expect("runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8(output.stdout).expect("utf-8");
    assert!(
        stdout.contains("iter") && stdout.contains("tr_ratio"),
        "{stdout}"
    );
    assert!(stdout.contains("termination"), "{stdout}");
    assert!(stdout.contains("non-positive-definite information matrices projected: 0"));
}

#[test]
fn malformed_file_exits_2_naming_file_and_line() {
    let input = scratch("broken.g2o");
    std::fs::write(
        &input,
        "VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0 zero 1 0 0 1 0 1\n",
    )
    .expect("write input");
    let output = slamopt()
        .args(["solve", "g2o"])
        .arg(&input)
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(&format!("{}:2:", input.display())),
        "{stderr}"
    );
    let missing = slamopt()
        .args(["solve", "g2o", "/nonexistent/graph.g2o"])
        .output()
        .expect("runs");
    assert_eq!(missing.status.code(), Some(2));
}

#[test]
fn subspace_dogleg_with_g2o_schedule_is_bad_input() {
    let input = scratch("square-sdl.g2o");
    std::fs::write(&input, SQUARE).expect("write input");
    let output = slamopt()
        .args(["solve", "g2o"])
        .arg(&input)
        .args(["--method", "sdl", "--schedule", "g2o", "--json"])
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(2));
    assert!(output.stdout.is_empty());
    // Without --schedule, subspace dogleg picks the ceres schedule.
    let output = slamopt()
        .args(["solve", "g2o"])
        .arg(&input)
        .args(["--method", "sdl", "--json"])
        .output()
        .expect("runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("valid JSON");
    assert_eq!(json["schedule"], "ceres");
}

#[test]
fn cli_reaches_gtsam_and_g2o_references_on_intel() {
    let Some(file) = support::shared_data("posegraph/intel.g2o") else {
        return;
    };
    // Data README: GTSAM err 22.502117 (½Σ, log residual), g2o χ² 45.004696 (Σ, g2o residual).
    for (residual, key, reference) in [
        ("log", "final_cost", 22.502117),
        ("g2o", "final_chi2", 45.004696),
    ] {
        let output = slamopt()
            .args(["solve", "g2o"])
            .arg(&file)
            .args([
                "--method",
                "lm",
                "--schedule",
                "ceres",
                "--residual",
                residual,
                "--json",
            ])
            .output()
            .expect("runs");
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
        let value = json[key].as_f64().expect("number");
        assert!(
            (value - reference).abs() / reference < 1e-4,
            "{residual}: {key} {value} vs {reference}"
        );
        assert_eq!(json["residual"], residual);
    }
}

#[test]
fn two_threads_give_the_single_thread_result_and_zero_is_bad_input() {
    let input = scratch("square-threads.g2o");
    std::fs::write(&input, SQUARE).expect("write input");
    let run = |threads: &str| {
        let output = slamopt()
            .args(["solve", "g2o"])
            .arg(&input)
            .args(["--method", "lm", "--threads", threads, "--json"])
            .output()
            .expect("runs");
        assert!(output.status.success(), "{output:?}");
        let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("json");
        assert_eq!(
            json["threads"].as_u64(),
            Some(threads.parse().expect("count"))
        );
        (json["final_cost"].as_f64(), json["iterations"].as_u64())
    };
    let single = run("1");
    assert!(single.0.is_some() && single.1.is_some());
    assert_eq!(run("2"), single);
    let output = slamopt()
        .args(["solve", "g2o"])
        .arg(&input)
        .args(["--threads", "0"])
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    assert!(String::from_utf8_lossy(&output.stderr).contains("--threads 0"));
}

/// `solve g2o --json` on a shared-data graph with extra arguments, as parsed JSON.
fn solve_shared_json(file: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let output = slamopt()
        .args(["solve", "g2o"])
        .arg(file)
        .args(args)
        .arg("--json")
        .output()
        .expect("runs");
    assert!(
        output.status.success(),
        "{}: {}",
        file.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("valid JSON")
}

#[test]
fn gauss_newton_stops_as_gtsam_does_when_the_cost_rises() {
    // From the odometry start the first GN step raises the cost on torus3D and cubicle (data
    // README): GTSAM's rule, the command's default, ends `diverged` with the step unapplied.
    for name in ["torus3D", "cubicle"] {
        let Some(file) = support::shared_data(&format!("posegraph/{name}.g2o")) else {
            return;
        };
        let json = solve_shared_json(&file, &["--method", "gn"]);
        assert_eq!(json["termination"], "diverged", "{name}: {json}");
        let (initial, last) = (
            json["initial_cost"].as_f64().expect("number"),
            json["final_cost"].as_f64().expect("number"),
        );
        assert!(
            last.is_finite() && last == initial,
            "{name}: {initial} → {last}"
        );
        assert_eq!(json["successful_steps"], 0, "{name}");
    }
    // Where GN converges it still reaches GTSAM's optimum (22.502117), with either rule; at the
    // minimum a round-off rise is not reported as divergence.
    let Some(intel) = support::shared_data("posegraph/intel.g2o") else {
        return;
    };
    for args in [
        &["--method", "gn"][..],
        &["--method", "gn", "--always-step"],
    ] {
        let json = solve_shared_json(&intel, args);
        let cost = json["final_cost"].as_f64().expect("number");
        assert!(
            (cost - 22.502117).abs() / 22.502117 < 1e-4,
            "{args:?}: {cost}"
        );
        assert_ne!(json["termination"], "diverged", "{args:?}");
    }
}
