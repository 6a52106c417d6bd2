//! `slamopt solve bal` on the command line: the `--json` object and `--out` on a small
//! synthetic BAL file, the per-iteration table, and exit status 2 naming file and line for
//! malformed input or `--threads 0`; `--threads 2` gives the single-thread result.

use std::path::PathBuf;
use std::process::Command;

use slamopt::problems::bal::BalProblem;

fn slamopt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-bal-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

/// Two cameras looking down −z at four points, with slightly inconsistent observations.
const TWO_VIEW: &str = "2 4 8
0 0 10.0 12.0
0 1 -15.0 8.0
0 2 5.0 -20.0
0 3 -8.0 -6.0
1 0 25.0 11.0
1 1 -2.0 9.0
1 2 19.0 -21.0
1 3 6.0 -4.0
0.0
0.0
0.0
0.0
0.0
-10.0
500.0
0.0
0.0
0.0
0.05
0.0
0.3
0.0
-10.0
500.0
0.0
0.0
-0.2
-0.24
0.0
0.3
-0.16
0.0
-0.1
0.4
0.1
0.16
0.12
0.0
";

#[test]
fn json_object_reports_the_exact_cost_and_writes_the_solution() {
    let input = scratch("two-view.txt");
    std::fs::write(&input, TWO_VIEW).expect("write input");
    let out = scratch("two-view-opt.txt");
    let output = slamopt()
        .args(["solve", "bal"])
        .arg(&input)
        .args(["--linear", "dense-schur", "--json", "--out"])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(output.status.success(), "{output:?}");
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("one JSON object");
    let initial = BalProblem::parse(TWO_VIEW, "two-view").expect("valid");
    let initial_cost = json["initial_cost"].as_f64().expect("initial_cost");
    assert!((initial_cost - initial.cost()).abs() < 1e-9 * initial.cost());
    let final_cost = json["final_cost"].as_f64().expect("final_cost");
    assert!(final_cost < initial_cost);
    assert_eq!(json["linear_solver"], "dense-schur");
    assert_eq!(json["method"], "levenberg-marquardt");
    assert_eq!(json["observations"], 8);
    assert_eq!(json["behind_camera_initial"], 0);
    for key in [
        "iterations",
        "termination",
        "time_s",
        "time_linear_solve_s",
        "time_jacobian_s",
        "time_residual_s",
        "behind_camera_final",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    let solved = BalProblem::read(&out).expect("written BAL file");
    assert!((solved.cost() - final_cost).abs() <= 1e-9 * initial_cost);
}

#[test]
fn table_and_summary_are_printed() {
    let input = scratch("two-view-table.txt");
    std::fs::write(&input, TWO_VIEW).expect("write input");
    let output = slamopt()
        .args(["solve", "bal"])
        .arg(&input)
        .args(["--method", "dogleg"])
        .output()
        .expect("runs");
    assert!(output.status.success(), "{output:?}");
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(text.contains("iter"), "{text}");
    assert!(text.contains("linear solver sparse-schur"), "{text}");
    assert!(text.contains("observations behind their camera"), "{text}");
}

#[test]
fn malformed_file_exits_2_naming_file_and_line() {
    let input = scratch("broken.txt");
    std::fs::write(
        &input,
        TWO_VIEW.replacen("1 2 19.0 -21.0", "1 9 19.0 -21.0", 1),
    )
    .expect("write input");
    let output = slamopt()
        .args(["solve", "bal"])
        .arg(&input)
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("broken.txt:8:"), "{stderr}");
    assert!(stderr.contains("point index 9"), "{stderr}");
}

#[test]
fn two_threads_give_the_single_thread_result_and_zero_is_bad_input() {
    let input = scratch("two-view-threads.txt");
    std::fs::write(&input, TWO_VIEW).expect("write input");
    let run = |threads: &str| {
        let output = slamopt()
            .args(["solve", "bal"])
            .arg(&input)
            .args(["--threads", threads, "--json"])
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
        .args(["solve", "bal"])
        .arg(&input)
        .args(["--threads", "0"])
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    assert!(String::from_utf8_lossy(&output.stderr).contains("--threads 0"));
}
