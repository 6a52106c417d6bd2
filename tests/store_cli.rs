//! The history CLI end to end: `import-trajectory` reproduces evo's APE on the shared TUM data,
//! then history → show → export (CSV, JSON, TUM, evo_res) → tag/note → compare → delete; and
//! bad input (corrupted or absent database, missing id) exits 2 naming it.

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn slamopt(db: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .arg("--db")
        .arg(db)
        .env_remove("SLAMOPT_DB")
        .output()
        .expect("run slamopt")
}

fn ok_stdout(output: &Output) -> String {
    assert!(
        output.status.success(),
        "status {:?}\nstderr: {}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout.clone()).expect("utf-8")
}

fn json_of(output: &Output) -> Value {
    serde_json::from_str(&ok_stdout(output)).expect("one JSON object")
}

fn close(a: f64, b: f64, tolerance: f64) -> bool {
    (a - b).abs() <= tolerance
}

fn import(db: &Path, estimate: &Path, dataset: &Path, extra: &[&str]) -> Value {
    let mut args = vec![
        "import-trajectory",
        estimate.to_str().expect("utf-8 path"),
        "--dataset",
        dataset.to_str().expect("utf-8 path"),
        "--json",
    ];
    args.extend_from_slice(extra);
    json_of(&slamopt(db, &args))
}

#[test]
fn import_history_show_export_compare_round_trip() {
    let (Some(estimate), Some(dataset)) = (
        support::shared_data("tum/fr1_rpy_first100_dvo_estimate.txt"),
        support::shared_data("tum/rgbd_dataset_freiburg1_rpy"),
    ) else {
        return;
    };
    let dir = temp_dir("roundtrip");
    let db = dir.join("history.sqlite");

    // evo_ape tum groundtruth.txt fr1_rpy_first100_dvo_estimate.txt -a (data README).
    let run = import(&db, &estimate, &dataset, &["--name", "dvo"]);
    let ape = &run["ape"];
    assert_eq!(ape["matched"], 100);
    for (key, expected) in [
        ("rmse", 0.033098),
        ("mean", 0.031299),
        ("median", 0.033586),
        ("std", 0.010764),
        ("min", 0.005870),
        ("max", 0.049348),
        ("sse", 0.109548),
    ] {
        let value = ape[key].as_f64().expect(key);
        assert!(
            close(value, expected, 5e-7),
            "{key}: {value} vs evo {expected}"
        );
    }
    assert_eq!(ape["alignment"], "with SE(3) Umeyama alignment");
    assert!(close(ape["scale"].as_f64().expect("scale"), 1.0, 1e-12));
    assert_eq!(run["rpe"]["delta"], 1.0);
    assert_eq!(run["rpe"]["pairs"], 99);
    assert_eq!(run["status"], "done");
    assert_eq!(run["kind"], "import");
    let id = run["id"].as_i64().expect("id");
    let provenance = &run["provenance"];
    assert!(provenance["dataset_hash"]
        .as_str()
        .is_some_and(|h| h.len() == 16));
    assert!(provenance["dataset_path"]
        .as_str()
        .is_some_and(|p| p.ends_with("rgbd_dataset_freiburg1_rpy")));
    assert!(provenance["host"].as_str().is_some_and(|h| !h.is_empty()));

    // Sim(3): evo -as gives rmse 0.023810, scale 0.587731.
    let sim3 = import(
        &db,
        &estimate,
        &dataset,
        &["--align", "sim3", "--name", "dvo-sim3"],
    );
    assert!(close(
        sim3["ape"]["rmse"].as_f64().expect("rmse"),
        0.023810,
        5e-7
    ));
    assert!(close(
        sim3["ape"]["scale"].as_f64().expect("scale"),
        0.587731,
        5e-7
    ));
    let sim3_id = sim3["id"].as_i64().expect("id");

    // history: JSON, CSV, table, filters.
    let history = json_of(&slamopt(&db, &["history", "--json"]));
    let runs = history["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["id"], sim3_id, "newest first");
    let csv = ok_stdout(&slamopt(&db, &["history", "--csv"]));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "id,status,kind,name,dataset,config_hash,ape_rmse_m,tracking_ms_mean,created_at,tags"
    );
    assert_eq!(lines.len(), 3);
    assert!(
        lines[2].starts_with(&format!(
            "{id},done,import,dvo,rgbd_dataset_freiburg1_rpy,,0.033098,"
        )),
        "{}",
        lines[2]
    );
    let table = ok_stdout(&slamopt(&db, &["history"]));
    assert!(
        table.contains("dvo-sim3") && table.contains("0.023810"),
        "{table}"
    );
    let limited = json_of(&slamopt(
        &db,
        &[
            "history",
            "--json",
            "--limit",
            "1",
            "--status",
            "done",
            "--dataset",
            "freiburg1",
        ],
    ));
    assert_eq!(limited["runs"].as_array().expect("runs").len(), 1);
    let none = json_of(&slamopt(&db, &["history", "--json", "--status", "failed"]));
    assert!(none["runs"].as_array().expect("runs").is_empty());

    // show: the design.md §3 keys.
    let shown = json_of(&slamopt(&db, &["show", &id.to_string(), "--json"]));
    for key in [
        "id",
        "status",
        "frames",
        "tracked_frames",
        "keyframes",
        "map_points",
        "loops",
        "tracking_ms",
        "ape",
        "tasks",
        "cpu_s",
        "peak_rss_mb",
        "trajectory",
        "keyframe_trajectory",
        "out_dir",
    ] {
        assert!(shown.get(key).is_some(), "show --json lacks {key}");
    }
    assert_eq!(shown["ape"], run["ape"]);
    let text = ok_stdout(&slamopt(&db, &["show", &id.to_string()]));
    assert!(text.contains("rmse 0.033098"), "{text}");

    // export: TUM reproduces the file's rows exactly; JSON and CSV parse back.
    let tum_path = dir.join("exported.txt");
    ok_stdout(&slamopt(
        &db,
        &[
            "export",
            &id.to_string(),
            "--format",
            "tum",
            "--out",
            tum_path.to_str().expect("utf-8"),
        ],
    ));
    let parse_rows = |text: &str| -> Vec<Vec<f64>> {
        text.lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
            .map(|l| {
                l.split_whitespace()
                    .map(|v| v.parse::<f64>().expect("number"))
                    .collect()
            })
            .collect()
    };
    let original = parse_rows(&std::fs::read_to_string(&estimate).expect("read estimate"));
    let exported = parse_rows(&std::fs::read_to_string(&tum_path).expect("read export"));
    assert_eq!(original.len(), 100);
    assert_eq!(exported, original);
    let exported_json = json_of(&slamopt(
        &db,
        &["export", &id.to_string(), "--format", "json"],
    ));
    assert_eq!(exported_json["ape"], run["ape"]);
    assert_eq!(
        exported_json["trajectory_tum"]
            .as_array()
            .expect("rows")
            .len(),
        100
    );
    let all_json: Value = serde_json::from_str(&ok_stdout(&slamopt(
        &db,
        &["export", "--all", "--format", "json"],
    )))
    .expect("json");
    assert_eq!(all_json.as_array().expect("array").len(), 2);
    let csv = ok_stdout(&slamopt(&db, &["export", "--all", "--format", "csv"]));
    assert_eq!(csv.lines().count(), 3);
    let evo_res = ok_stdout(&slamopt(&db, &["export", "--all", "--format", "evo-res"]));
    let evo_lines: Vec<&str> = evo_res.lines().collect();
    assert_eq!(evo_lines[0], ",rmse,mean,median,std,min,max,sse");
    let first: Vec<&str> = evo_lines[1].split(',').collect();
    assert!(first[0].contains("dvo"));
    assert!(close(first[1].parse().expect("rmse"), 0.033098, 5e-7));
    let tum_all = slamopt(&db, &["export", "--all", "--format", "tum"]);
    assert_eq!(tum_all.status.code(), Some(2));

    // tag, note; compare two identical groups (the same import repeated).
    for _ in 0..3 {
        let a = import(&db, &estimate, &dataset, &[]);
        let b = import(&db, &estimate, &dataset, &[]);
        ok_stdout(&slamopt(&db, &["tag", &a["id"].to_string(), "group-a"]));
        ok_stdout(&slamopt(&db, &["tag", &b["id"].to_string(), "group-b"]));
    }
    ok_stdout(&slamopt(
        &db,
        &["note", &id.to_string(), "reference DVO estimate"],
    ));
    let tagged = json_of(&slamopt(&db, &["history", "--json", "--tag", "group-a"]));
    assert_eq!(tagged["runs"].as_array().expect("runs").len(), 3);
    let shown = json_of(&slamopt(&db, &["show", &id.to_string(), "--json"]));
    assert_eq!(shown["notes"][0]["text"], "reference DVO estimate");

    let comparison = json_of(&slamopt(&db, &["compare", "group-a", "group-b", "--json"]));
    let ape_cmp = &comparison["quantities"]["ape_rmse_m"];
    assert_eq!(ape_cmp["significant"], false);
    assert!(ape_cmp["verdict"]
        .as_str()
        .expect("verdict")
        .starts_with("no significant difference"));
    assert_eq!(ape_cmp["wilcoxon"]["p_value"], 1.0);
    assert_eq!(ape_cmp["difference"], 0.0);
    let text = ok_stdout(&slamopt(&db, &["compare", "group-a", "group-b"]));
    assert!(text.contains("no significant difference"), "{text}");
    // SE(3) vs Sim(3) of the same estimate differ; one run each is not enough to call it.
    let text = ok_stdout(&slamopt(
        &db,
        &["compare", &id.to_string(), &sim3_id.to_string()],
    ));
    assert!(text.contains("ape_rmse_m"), "{text}");
    let unknown = slamopt(&db, &["compare", "group-a", "no-such-tag"]);
    assert_eq!(unknown.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("no-such-tag"));

    // delete cascades; the id is then unknown.
    ok_stdout(&slamopt(&db, &["delete", &id.to_string()]));
    let missing = slamopt(&db, &["show", &id.to_string()]);
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains(&format!("no run {id}")));
}

#[test]
fn bad_databases_and_ids_exit_2_naming_them() {
    let dir = temp_dir("bad");
    let corrupt = dir.join("corrupt.sqlite");
    std::fs::write(&corrupt, vec![b'x'; 4096]).expect("write");
    for args in [vec!["history"], vec!["show", "1"]] {
        let output = slamopt(&corrupt, &args);
        assert_eq!(output.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(stderr.contains("corrupt.sqlite"), "{stderr}");
    }
    let absent = dir.join("absent.sqlite");
    let output = slamopt(&absent, &["history"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("absent.sqlite"));
    assert!(
        !absent.exists(),
        "a reading command must not create a database"
    );

    // An empty but valid database: a missing id says "no run N".
    let db = dir.join("empty.sqlite");
    slamopt::store::Store::open(&db).expect("create");
    for args in [
        vec!["show", "7"],
        vec!["delete", "7"],
        vec!["tag", "7", "x"],
        vec!["note", "7", "hi"],
        vec!["export", "7", "--format", "json"],
    ] {
        let output = slamopt(&db, &args);
        assert_eq!(output.status.code(), Some(2), "{args:?}");
        assert!(
            String::from_utf8_lossy(&output.stderr).contains("no run 7"),
            "{args:?}"
        );
    }
    let output = slamopt(&db, &["history", "--status", "finished"]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--status"));
}

#[test]
fn import_errors_name_the_file_or_folder() {
    let dir = temp_dir("import-bad");
    let db = dir.join("h.sqlite");
    let estimate = dir.join("est.txt");
    std::fs::write(&estimate, "1.0 0 0 0 0 0 0 1\n2.0 0 0 zero 0 0 0 1\n").expect("write");
    let Some(dataset) = support::shared_data("tum/rgbd_dataset_freiburg1_rpy") else {
        return;
    };
    let output = slamopt(
        &db,
        &[
            "import-trajectory",
            estimate.to_str().expect("utf-8"),
            "--dataset",
            dataset.to_str().expect("utf-8"),
        ],
    );
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("est.txt") && stderr.contains('2'),
        "{stderr}"
    );

    let good = dir.join("good.txt");
    std::fs::write(&good, "1305031102.175304 0 0 0 0 0 0 1\n").expect("write");
    let missing = dir.join("no-such-dataset");
    let output = slamopt(
        &db,
        &[
            "import-trajectory",
            good.to_str().expect("utf-8"),
            "--dataset",
            missing.to_str().expect("utf-8"),
        ],
    );
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("no-such-dataset"));
    assert!(
        !db.exists()
            || slamopt::store::Store::open_existing(&db)
                .expect("open")
                .count_rows("runs")
                .expect("count")
                == 0
    );
}

fn slamopt_plain(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .output()
        .expect("run slamopt")
}

#[test]
fn config_check_and_expand_name_bad_fields_and_exit_2() {
    let dir = temp_dir("config");
    let good = dir.join("good.json");
    std::fs::write(
        &good,
        r#"{"tasks": {"local_ba": {"method": "dl"}}, "seed": 4}"#,
    )
    .expect("write");
    let checked = json_of(&slamopt_plain(&[
        "config",
        "check",
        good.to_str().expect("utf-8"),
        "--json",
    ]));
    assert_eq!(checked["hash"].as_str().map(str::len), Some(16));
    assert_eq!(checked["config"]["tasks"]["local_ba"]["method"], "dogleg");

    let cases = [
        (
            "syntax.json",
            "{\"seed\": 1,\n  \"tasks\": }",
            "syntax.json",
        ),
        (
            "method.json",
            r#"{"tasks": {"local_ba": {"method": "newton"}}}"#,
            "tasks.local_ba.method",
        ),
        (
            "field.json",
            r#"{"tasks": {"pose": {"lambda": 1}}}"#,
            "lambda",
        ),
        (
            "dataset.json",
            r#"{"dataset": "/no/such/slamopt/dataset"}"#,
            "dataset",
        ),
        (
            "data.json",
            r#"{"PoseOptimization": {"main": ["ceres", "Dogleg"]}}"#,
            "tasks.pose.backend",
        ),
    ];
    for (name, text, expected) in cases {
        if name == "data.json" && slamopt::solver::ceres::AVAILABLE {
            continue; // with the ceres feature a data.json ceres task is valid
        }
        let path = dir.join(name);
        std::fs::write(&path, text).expect("write");
        let output = slamopt_plain(&["config", "check", path.to_str().expect("utf-8")]);
        assert_eq!(output.status.code(), Some(2), "{name}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains(name) && stderr.contains(expected),
            "{name}: {stderr}"
        );
        assert!(output.stdout.is_empty(), "{name}: nothing on stdout");
    }
    let absent = slamopt_plain(&["config", "check", "/no/such/config.json"]);
    assert_eq!(absent.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&absent.stderr).contains("/no/such/config.json"));

    let expanded = json_of(&slamopt_plain(&[
        "config",
        "expand",
        "--grid",
        "local_ba.method=lm,dl;pose.method=lm,gn",
        "--json",
    ]));
    let configs = expanded["configs"].as_array().expect("configs");
    assert_eq!(configs.len(), 4);
    assert_eq!(
        configs[1]["config"]["tasks"]["pose"]["method"],
        "gauss-newton"
    );
    let permuted = json_of(&slamopt_plain(&[
        "config",
        "expand",
        "--permute-methods",
        "sim3",
        "--json",
    ]));
    assert_eq!(permuted["configs"].as_array().expect("configs").len(), 7);
    let bad = slamopt_plain(&["config", "expand", "--grid", "local_ba.method=lm,newton"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("tasks.local_ba.method"));
}

#[test]
fn concurrent_import_processes_lose_no_rows() {
    let (Some(estimate), Some(dataset)) = (
        support::shared_data("tum/fr1_rpy_first100_dvo_estimate.txt"),
        support::shared_data("tum/rgbd_dataset_freiburg1_rpy"),
    ) else {
        return;
    };
    let dir = temp_dir("processes");
    let db = dir.join("shared.sqlite");
    const PROCESSES: usize = 4;
    let children: Vec<std::process::Child> = (0..PROCESSES)
        .map(|i| {
            Command::new(env!("CARGO_BIN_EXE_slamopt"))
                .arg("import-trajectory")
                .arg(&estimate)
                .arg("--dataset")
                .arg(&dataset)
                .args(["--name", &format!("writer{i}"), "--db"])
                .arg(&db)
                .stdout(std::process::Stdio::null())
                .spawn()
                .expect("spawn import")
        })
        .collect();
    for mut child in children {
        assert!(child.wait().expect("wait").success());
    }
    let store = slamopt::store::Store::open_existing(&db).expect("open");
    assert_eq!(store.count_rows("runs").expect("count"), PROCESSES);
    assert_eq!(
        store.count_rows("evaluations").expect("count"),
        2 * PROCESSES
    );
    assert_eq!(
        store.count_rows("trajectory_poses").expect("count"),
        100 * PROCESSES
    );
    assert_eq!(store.integrity_check().expect("check"), "ok");
}
