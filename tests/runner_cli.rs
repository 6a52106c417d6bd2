//! End-to-end tests of `slamopt run` and `slamopt sweep` on a short synthetic desk sequence
//! (the real SLAM system in worker processes): run → history → show → export round trip; a
//! two-member sweep with two concurrent workers; a sweep killed with SIGKILL (database intact,
//! the killed run `stale`, `--resume` finishes it); bad input exits 2 and writes nothing;
//! `compare` over 5 repeats.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use serde_json::Value;
use slamopt::dataset::synth::{SceneKind, SynthOptions};
use slamopt::experiment::default_dataset::ensure_synthetic;
use slamopt::store::{RunFilter, RunStatus, Store, SweepStatus};

/// Frames of the test sequence: enough for RGB-D tracking, a few keyframes and local BAs.
const TEST_FRAMES: usize = 24;

fn slamopt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
}

/// The test sequence (desk, 24 frames), rendered once per test binary.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("runner-desk24");
        let options = SynthOptions {
            scene: SceneKind::Desk,
            frames: Some(TEST_FRAMES),
            seed: 0,
            ..SynthOptions::default()
        };
        ensure_synthetic(&dir, &options, &|_, _| {}).expect("render the test sequence")
    })
}

/// A fresh folder for one test's database and runs.
fn work_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("runner-cli-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("work dir");
    dir
}

fn run_ok(command: &mut Command) -> Output {
    let output = command.output().expect("slamopt runs");
    assert!(
        output.status.success(),
        "{:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        command,
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn stdout_json(output: &Output) -> Value {
    serde_json::from_slice(&output.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}):\n{}",
            String::from_utf8_lossy(&output.stdout)
        )
    })
}

fn non_comment_lines(text: &str) -> Vec<&str> {
    text.lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .collect()
}

fn numbers(line: &str) -> Vec<f64> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().expect("number"))
        .collect()
}

#[test]
fn run_history_show_export_round_trip() {
    let dir = work_dir("round-trip");
    let db = dir.join("db.sqlite");
    let output = run_ok(
        slamopt()
            .args(["run", "--json", "--dataset"])
            .arg(dataset())
            .arg("--db")
            .arg(&db),
    );
    let run = stdout_json(&output);
    assert_eq!(run["status"], "done", "{run:#}");
    assert_eq!(run["frames"], TEST_FRAMES);
    assert_eq!(run["tracked_frames"], TEST_FRAMES);
    let keyframes = run["keyframes"].as_u64().expect("keyframes");
    assert!(keyframes >= 2, "{keyframes} keyframes");
    assert!(run["map_points"].as_u64().expect("map points") > 100);
    for key in ["mean", "median", "p90", "max"] {
        let value = run["tracking_ms"][key].as_f64().expect("tracking_ms");
        assert!(
            value > 0.0 && value < 10_000.0,
            "tracking_ms.{key} = {value}"
        );
    }
    let tracking = &run["tracking_ms"];
    assert!(tracking["median"].as_f64() <= tracking["max"].as_f64());
    // RGB-D: SE(3) alignment, every frame matched, millimetre-level error on clean synthetic
    // images (a broken pipeline is off by decimetres).
    let ape = &run["ape"];
    assert_eq!(ape["alignment"], "with SE(3) Umeyama alignment");
    assert_eq!(ape["matched"], TEST_FRAMES);
    let rmse = ape["rmse"].as_f64().expect("rmse");
    assert!(rmse > 0.0 && rmse < 0.02, "APE rmse {rmse}");
    assert!(run["rpe"]["rmse"].as_f64().expect("rpe") < 0.02);
    assert!(run["tasks"]["pose"]["calls"].as_u64().expect("pose calls") >= TEST_FRAMES as u64);
    assert_eq!(run["tasks"]["pose"]["method"], "levenberg-marquardt");
    assert!(
        run["tasks"]["local_ba"]["calls"]
            .as_u64()
            .expect("local ba calls")
            >= 1
    );
    assert!(run["cpu_s"].as_f64().expect("cpu") > 0.0);
    assert!(run["peak_rss_mb"].as_f64().expect("rss") > 1.0);
    assert_eq!(run["provenance"]["sensor"], "rgbd");

    let id = run["id"].as_i64().expect("id");
    let out_dir = PathBuf::from(run["out_dir"].as_str().expect("out_dir"));
    assert_eq!(
        out_dir,
        std::fs::canonicalize(dir.join("runs").join(id.to_string())).expect("runs/<id>")
    );
    let trajectory =
        std::fs::read_to_string(out_dir.join("trajectory.txt")).expect("trajectory.txt");
    assert_eq!(non_comment_lines(&trajectory).len(), TEST_FRAMES);
    let keyframe_file =
        std::fs::read_to_string(out_dir.join("keyframes.txt")).expect("keyframes.txt");
    assert_eq!(non_comment_lines(&keyframe_file).len() as u64, keyframes);
    assert!(out_dir.join("config.json").is_file());
    let log = std::fs::read_to_string(out_dir.join("log.txt")).expect("log.txt");
    assert!(log.contains("APE rmse"), "{log}");

    // history lists it.
    let history = stdout_json(&run_ok(
        slamopt().args(["history", "--json", "--db"]).arg(&db),
    ));
    let runs = history["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0]["id"], id);
    assert_eq!(runs[0]["status"], "done");
    // show gives the same run object.
    let shown = stdout_json(&run_ok(
        slamopt()
            .args(["show", &id.to_string(), "--json", "--db"])
            .arg(&db),
    ));
    for key in [
        "id",
        "status",
        "frames",
        "keyframes",
        "map_points",
        "ape",
        "tracking_ms",
        "out_dir",
    ] {
        assert_eq!(shown[key], run[key], "show --json differs in {key}");
    }
    // export tum reproduces trajectory.txt.
    let exported = run_ok(
        slamopt()
            .args(["export", &id.to_string(), "--format", "tum", "--db"])
            .arg(&db),
    );
    let exported = String::from_utf8_lossy(&exported.stdout).into_owned();
    let exported_lines = non_comment_lines(&exported);
    let file_lines = non_comment_lines(&trajectory);
    assert_eq!(exported_lines.len(), file_lines.len());
    for (a, b) in exported_lines.iter().zip(&file_lines) {
        for (x, y) in numbers(a).iter().zip(numbers(b)) {
            assert!((x - y).abs() < 1e-6, "export {a} vs file {b}");
        }
    }
    // export csv has the run.
    let csv = run_ok(
        slamopt()
            .args(["export", &id.to_string(), "--format", "csv", "--db"])
            .arg(&db),
    );
    let csv = String::from_utf8_lossy(&csv.stdout).into_owned();
    assert!(csv.lines().count() >= 2, "{csv}");
    assert!(
        csv.lines()
            .nth(1)
            .is_some_and(|l| l.starts_with(&id.to_string())),
        "{csv}"
    );
}

#[test]
fn sweep_of_two_members_runs_them_concurrently() {
    let dir = work_dir("sweep2");
    let db = dir.join("db.sqlite");
    let output = run_ok(
        slamopt()
            .args([
                "sweep",
                "--grid",
                "pose.method=lm,gn",
                "--jobs",
                "2",
                "--json",
                "--datasets",
            ])
            .arg(dataset())
            .arg("--db")
            .arg(&db),
    );
    let sweep = stdout_json(&output);
    assert_eq!(sweep["status"], "done", "{sweep:#}");
    let members = sweep["members"].as_array().expect("members");
    assert_eq!(members.len(), 2);
    for member in members {
        assert_eq!(member["status"], "done", "{member}");
        assert_eq!(member["attempts"], 1);
        assert!(member["ape_rmse"].as_f64().expect("ape") < 0.02);
    }
    assert_ne!(members[0]["config_hash"], members[1]["config_hash"]);

    let store = Store::open_existing(&db).expect("db");
    let mut runs = store.list_runs(&RunFilter::default()).expect("runs");
    runs.sort_by_key(|r| r.id);
    assert_eq!(runs.len(), 2);
    let mut methods: Vec<String> = runs
        .iter()
        .map(|r| {
            store
                .task_configs(r.id)
                .expect("task configs")
                .pose
                .method
                .name()
                .to_string()
        })
        .collect();
    methods.sort();
    assert_eq!(methods, ["gauss-newton", "levenberg-marquardt"]);
    // Two workers at once: the two runs overlap in time, in different processes.
    let (a, b) = (&runs[0], &runs[1]);
    let a_end = a.finished_at.expect("finished");
    let b_start = b.started_at.expect("started");
    assert!(
        b_start < a_end,
        "runs did not overlap: {b_start} >= {a_end}"
    );
    assert_ne!(a.pid, b.pid);
    assert_eq!(store.integrity_check().expect("check"), "ok");
}

fn kill_9(pid: i64) {
    // The process may already be gone; that is fine.
    let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
}

#[test]
fn sigkilled_sweep_leaves_a_sound_database_and_resumes() {
    let dir = work_dir("kill");
    let db = dir.join("db.sqlite");
    let mut sweep = slamopt()
        .args([
            "sweep",
            "--grid",
            "pose.method=lm,gn",
            "--jobs",
            "1",
            "--datasets",
        ])
        .arg(dataset())
        .arg("--db")
        .arg(&db)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("sweep starts");
    // Wait until the first member's worker is running (it has stored its pid).
    let deadline = Instant::now() + Duration::from_secs(60);
    let worker_pid = loop {
        assert!(Instant::now() < deadline, "no run started within 60 s");
        if let Ok(store) = Store::open_existing(&db) {
            let running = store
                .list_runs(&RunFilter {
                    status: Some(RunStatus::Running),
                    ..RunFilter::default()
                })
                .unwrap_or_default();
            if let Some(pid) = running.first().and_then(|r| r.pid) {
                break pid;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // Kill the sweep and its worker mid-run (as a crash or `kill -9` of the session would).
    kill_9(i64::from(sweep.id()));
    kill_9(worker_pid);
    let _ = sweep.wait();
    // SIGKILL is asynchronous: wait until the worker is really gone (or a zombie).
    let deadline = Instant::now() + Duration::from_secs(10);
    while slamopt::store::process_alive(worker_pid) {
        assert!(
            Instant::now() < deadline,
            "worker {worker_pid} survived SIGKILL"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    let store = Store::open_existing(&db).expect("db");
    assert_eq!(store.integrity_check().expect("integrity"), "ok");
    let killed = store.list_runs(&RunFilter::default()).expect("runs");
    assert_eq!(killed.len(), 1, "only the first member had started");
    let killed_id = killed[0].id;
    assert_eq!(
        killed[0].status,
        RunStatus::Running,
        "nobody finished the killed run"
    );
    drop(store);

    let output = run_ok(
        slamopt()
            .args(["sweep", "--resume", "1", "--json", "--db"])
            .arg(&db),
    );
    let resumed = stdout_json(&output);
    assert_eq!(resumed["status"], "done", "{resumed:#}");
    let members = resumed["members"].as_array().expect("members");
    assert_eq!(members.len(), 2);
    assert!(members.iter().all(|m| m["status"] == "done"), "{resumed:#}");
    assert_eq!(members[0]["attempts"], 2, "the killed member ran again");
    assert_eq!(members[1]["attempts"], 1);

    let store = Store::open_existing(&db).expect("db");
    let killed = store.get_run(killed_id).expect("killed run");
    assert_eq!(killed.status, RunStatus::Stale);
    assert!(killed.error.is_some_and(|e| e.contains("died")));
    assert_eq!(store.get_sweep(1).expect("sweep").status, SweepStatus::Done);
    assert_eq!(store.integrity_check().expect("integrity"), "ok");
}

/// Runs `slamopt` expecting exit status 2; returns stderr.
fn bad_input(args: &[&str], db: &Path) -> String {
    let output = slamopt()
        .args(args)
        .arg("--db")
        .arg(db)
        .output()
        .expect("slamopt runs");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
    assert!(output.stdout.is_empty(), "{args:?} printed on stdout");
    stderr
}

#[test]
fn bad_input_exits_2_naming_the_field_and_writes_nothing() {
    let dir = work_dir("bad");
    let db = dir.join("db.sqlite");
    let data = dataset().display().to_string();

    let unknown_method = dir.join("unknown-method.json");
    std::fs::write(
        &unknown_method,
        r#"{"tasks": {"local_ba": {"method": "newton"}}}"#,
    )
    .expect("write");
    let message = bad_input(
        &[
            "run",
            "--dataset",
            &data,
            "--config",
            unknown_method.to_str().expect("path"),
        ],
        &db,
    );
    assert!(message.contains("unknown-method.json"), "{message}");
    assert!(message.contains("tasks.local_ba.method"), "{message}");
    assert!(message.contains("newton"), "{message}");

    let bad_json = dir.join("bad.json");
    std::fs::write(&bad_json, "{\n  \"seed\": 1,\n  \"tasks\": {\n").expect("write");
    let message = bad_input(
        &[
            "run",
            "--dataset",
            &data,
            "--config",
            bad_json.to_str().expect("path"),
        ],
        &db,
    );
    assert!(message.contains("bad.json"), "{message}");
    assert!(message.contains("line 4"), "{message}");

    let missing = dir.join("no-such-dataset");
    let message = bad_input(&["run", "--dataset", missing.to_str().expect("path")], &db);
    assert!(message.contains("no-such-dataset"), "{message}");
    assert!(message.contains("dataset"), "{message}");

    let message = bad_input(
        &["sweep", "--grid", "pose.methd=lm,gn", "--datasets", &data],
        &db,
    );
    assert!(message.contains("tasks.pose.methd"), "{message}");
    let message = bad_input(
        &[
            "sweep",
            "--grid",
            "pose.method=lm",
            "--datasets",
            missing.to_str().expect("path"),
        ],
        &db,
    );
    assert!(message.contains("no-such-dataset"), "{message}");
    let message = bad_input(
        &[
            "sweep",
            "--grid",
            "local_ba.method=lm,newton",
            "--datasets",
            &data,
        ],
        &db,
    );
    assert!(message.contains("local_ba.method"), "{message}");

    assert!(!db.exists(), "bad input created the database");
    assert!(!dir.join("runs").exists(), "bad input created run folders");
}

fn compare_json(db: &Path, a: &str, b: &str) -> Value {
    stdout_json(&run_ok(
        slamopt().args(["compare", a, b, "--json", "--db"]).arg(db),
    ))
}

#[test]
fn compare_over_five_repeats_reports_cis_p_values_and_no_difference_for_identical_configs() {
    let dir = work_dir("compare");
    let db = dir.join("db.sqlite");
    let sweep = |grid: &str, tag: &str| {
        run_ok(
            slamopt()
                .args([
                    "sweep",
                    "--grid",
                    grid,
                    "--repeats",
                    "5",
                    "--jobs",
                    "2",
                    "--tag",
                    tag,
                ])
                .arg("--datasets")
                .arg(dataset())
                .arg("--db")
                .arg(&db),
        );
    };
    sweep("pose.method=lm", "a");
    sweep("pose.method=lm", "b");
    sweep("pose.method=gn", "c");

    // Identical deterministic configurations: identical trajectories, no significant difference.
    let same = compare_json(&db, "a", "b");
    assert_eq!(same["a"]["runs"].as_array().map(Vec::len), Some(5));
    assert_eq!(same["b"]["runs"].as_array().map(Vec::len), Some(5));
    let ape = &same["quantities"]["ape_rmse_m"];
    assert_eq!(
        ape["a"]["std"], 0.0,
        "repeats of a deterministic config differ: {ape}"
    );
    assert_eq!(ape["difference"], 0.0, "{ape}");
    assert_eq!(ape["significant"], false);
    assert!(ape["verdict"]
        .as_str()
        .is_some_and(|v| v.starts_with("no significant difference")));
    for (name, quantity) in same["quantities"].as_object().expect("quantities") {
        assert_eq!(quantity["significant"], false, "{name}: {quantity}");
    }

    // Two configurations: the table shows means, CIs and Wilcoxon p-values.
    let text = run_ok(slamopt().args(["compare", "a", "c", "--db"]).arg(&db));
    let text = String::from_utf8_lossy(&text.stdout).into_owned();
    assert!(text.contains("95% CI of B − A"), "{text}");
    assert!(text.contains("Wilcoxon p"), "{text}");
    assert!(text.contains("ape_rmse_m"), "{text}");
    assert!(text.contains("pose_time_ms"), "{text}");
    let different = compare_json(&db, "a", "c");
    let pose = &different["quantities"]["pose_time_ms"];
    assert!(
        pose["ci"]["low"].as_f64() <= pose["ci"]["high"].as_f64(),
        "{pose}"
    );
    let p = pose["wilcoxon"]["p_value"].as_f64().expect("p-value");
    assert!((0.0..=1.0).contains(&p), "{pose}");
}

#[test]
fn sigint_cancels_a_run_cleanly() {
    let dir = work_dir("sigint");
    let db = dir.join("db.sqlite");
    let run = slamopt()
        .args(["run", "--json", "--dataset"])
        .arg(dataset())
        .arg("--db")
        .arg(&db)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("run starts");
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(
            Instant::now() < deadline,
            "the run did not start within 60 s"
        );
        let running = Store::open_existing(&db).ok().and_then(|store| {
            store
                .list_runs(&RunFilter {
                    status: Some(RunStatus::Running),
                    ..RunFilter::default()
                })
                .ok()
        });
        if running.is_some_and(|runs| !runs.is_empty()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let status = Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let output = run.wait_with_output().expect("run ends");
    assert_eq!(output.status.code(), Some(1), "a cancelled run exits 1");
    let json = stdout_json(&output);
    assert_eq!(json["status"], "cancelled", "{json:#}");
    // What was processed before the cancel is stored, files included.
    let frames = json["frames"].as_u64().expect("frames");
    assert!(
        frames < TEST_FRAMES as u64,
        "{frames} frames: the cancel came too late"
    );
    let out_dir = PathBuf::from(json["out_dir"].as_str().expect("out_dir"));
    let trajectory = std::fs::read_to_string(out_dir.join("trajectory.txt")).expect("trajectory");
    assert_eq!(
        non_comment_lines(&trajectory).len() as u64,
        json["tracked_frames"].as_u64().expect("tracked")
    );
    let store = Store::open_existing(&db).expect("db");
    assert_eq!(store.integrity_check().expect("check"), "ok");
}
