//! The bad-input audit of the command line, one test per input kind: each corrupt variant of a
//! valid file (truncated, empty, binary, NaN, huge counts, wrong columns, ...) or out-of-range
//! option must exit with status 2 and a message naming the file and line or the field, never
//! panic, hang or try to allocate what a header claims; a failing command leaves an existing
//! database as it was. Everything is built in a temporary folder from committed fixtures, so
//! no test needs the shared data.

mod support;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Longest a bad-input case may take: every one of them should fail at once.
const CASE_TIMEOUT: Duration = Duration::from_secs(60);

fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh folder for one test.
fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join(format!("slamopt-bad-input-{}", std::process::id()))
        .join(test);
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Runs the binary with `args` (no stdin, a private default database), killing it after
/// [`CASE_TIMEOUT`].
fn slamopt(args: &[&str], db_dir: &Path) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .env("SLAMOPT_DB", db_dir.join("default.sqlite"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("slamopt starts");
    let start = Instant::now();
    loop {
        if child.try_wait().expect("wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if start.elapsed() > CASE_TIMEOUT {
            let _ = child.kill();
            let output = child.wait_with_output().expect("output");
            panic!(
                "slamopt {args:?} did not finish within {CASE_TIMEOUT:?}; stderr: {}",
                String::from_utf8_lossy(&output.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Asserts exit status 2 without a panic, and that stderr names every `needle`.
fn assert_bad_input(case: &str, output: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(
        output.status.code(),
        Some(2),
        "{case}: expected exit status 2; stderr: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{case}: {stderr}");
    for needle in needles {
        assert!(
            stderr.contains(needle),
            "{case}: `{needle}` not in stderr: {stderr}"
        );
    }
}

fn arg(path: &Path) -> &str {
    path.to_str().expect("UTF-8 temp path")
}

/// Writes each `(name, content)` variant as `dir/name/file_name` and returns the paths.
fn variants(dir: &Path, file_name: &str, cases: &[(&str, Vec<u8>)]) -> Vec<(String, PathBuf)> {
    cases
        .iter()
        .map(|(name, content)| {
            let folder = dir.join(name);
            fs::create_dir_all(&folder).expect("variant folder");
            let path = folder.join(file_name);
            fs::write(&path, content).expect("variant written");
            (name.to_string(), path)
        })
        .collect()
}

/// Replaces line `index` (0-based) of `text`.
fn with_line(text: &str, index: usize, line: &str) -> Vec<u8> {
    let mut lines: Vec<&str> = text.lines().collect();
    lines[index] = line;
    (lines.join("\n") + "\n").into_bytes()
}

/// Deterministic bytes that are neither UTF-8 nor any of the formats.
fn garbage() -> Vec<u8> {
    (0..3000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8 | 0x80)
        .collect()
}

/// Row counts of every table of a SQLite file.
fn row_counts(db: &Path) -> Vec<(String, i64)> {
    let conn = rusqlite::Connection::open(db).expect("db opens");
    let tables: Vec<String> = conn
        .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
        .expect("prepare")
        .query_map([], |row| row.get(0))
        .expect("query")
        .collect::<Result<_, _>>()
        .expect("names");
    tables
        .into_iter()
        .map(|table| {
            let count = conn
                .query_row(&format!("SELECT COUNT(*) FROM \"{table}\""), [], |row| {
                    row.get(0)
                })
                .expect("count");
            (table, count)
        })
        .collect()
}

#[test]
fn g2o_pose_graphs() {
    let dir = scratch("g2o");
    let valid = fs::read_to_string(manifest().join("datasets/example/grid3d.g2o")).expect("grid");
    let first_edge = valid
        .lines()
        .position(|l| l.starts_with("EDGE"))
        .expect("an edge");
    let vertex = valid.lines().nth(3).expect("vertex line");
    let edge = valid.lines().nth(first_edge).expect("edge line");
    let mut self_edge: Vec<&str> = edge.split_whitespace().collect();
    self_edge[2] = self_edge[1];
    let self_edge = self_edge.join(" ");
    let cases = [
        ("empty", Vec::new(), "no VERTEX"),
        ("binary", garbage(), "UTF-8"),
        (
            "truncated",
            with_line(&valid, 3, &vertex[..vertex.len() / 2]),
            "grid3d.g2o:4",
        ),
        (
            "nan",
            with_line(&valid, 3, &vertex.replacen(" 0.", " nan", 1)),
            "grid3d.g2o:4",
        ),
        (
            "extra_column",
            with_line(&valid, 3, &format!("{vertex} 1.0")),
            "grid3d.g2o:4",
        ),
        (
            "duplicate_vertex",
            format!("{vertex}\n{valid}").into_bytes(),
            "defined twice",
        ),
        (
            "self_edge",
            with_line(&valid, first_edge, &self_edge),
            "to itself",
        ),
        (
            "crlf_then_garbage",
            format!("{}\r\nVERTEX_SE3:QUAT x\r\n", valid.replace('\n', "\r\n")).into_bytes(),
            "grid3d.g2o:156",
        ),
    ];
    let files = variants(
        &dir,
        "grid3d.g2o",
        &cases
            .iter()
            .map(|(n, c, _)| (*n, c.clone()))
            .collect::<Vec<_>>(),
    );
    for ((name, path), (_, _, needle)) in files.iter().zip(&cases) {
        let output = slamopt(&["solve", "g2o", arg(path), "--max-iters", "2"], &dir);
        assert_bad_input(name, &output, &["grid3d.g2o", needle]);
    }
    let missing = dir.join("missing.g2o");
    let output = slamopt(&["solve", "g2o", arg(&missing)], &dir);
    assert_bad_input("missing", &output, &["missing.g2o"]);
    let output = slamopt(&["solve", "g2o", arg(&dir)], &dir);
    assert_bad_input("directory", &output, &[arg(&dir)]);
    let grid = manifest().join("datasets/example/grid3d.g2o");
    for (option, value) in [
        ("--max-time", "inf"),
        ("--max-time", "nan"),
        ("--max-time", "-1"),
        ("--function-tolerance", "nan"),
        ("--function-tolerance", "-1"),
        ("--threads", "0"),
        ("--threads", "100000"),
        ("--linear", "dense-schur"),
        ("--linear", "sparse-schur"),
    ] {
        let given = format!("{option}={value}");
        let output = slamopt(&["solve", "g2o", arg(&grid), &given], &dir);
        assert_bad_input(&given, &output, &[option]);
    }
}

/// A valid BAL file: 2 cameras, 3 points, 6 observations.
const BAL: &str = "2 3 6
0 0 -3.3e+02 2.6e+02
1 0 -2.0e+02 1.7e+02
0 1 -2.5e+02 2.0e+02
1 1 -3.3e+02 2.6e+02
0 2 -2.5e+02 1.7e+02
1 2 -2.0e+02 2.0e+02
0.0157415 -0.0127909 -0.00440085 -0.0340938 -0.107514 1.12022 399.752 -3.17706e-07 5.88205e-13
0.0159205 -0.0251834 -0.00940573 -0.00851595 -0.123323 1.10976 402.01 -3.78143e-07 9.30723e-13
-0.612 0.571759 -1.84708
1.7 0.2 -3.1
0.3 -0.5 -2.5
";

#[test]
fn bal_problems() {
    let dir = scratch("bal");
    let body = BAL.split_once('\n').map_or("", |(_, rest)| rest);
    let cases = [
        ("empty", Vec::new(), "problem.txt:1"),
        ("binary", garbage(), "UTF-8"),
        (
            "huge_observations",
            format!("2 3 1000000000000\n{body}").into_bytes(),
            "problem.txt:1",
        ),
        (
            "huge_cameras",
            format!("1000000000000 3 6\n{body}").into_bytes(),
            "problem.txt:1",
        ),
        (
            "huge_points",
            format!("2 {} 6\n{body}", usize::MAX).into_bytes(),
            "problem.txt:1",
        ),
        (
            "negative_count",
            format!("-2 3 6\n{body}").into_bytes(),
            "problem.txt:1",
        ),
        (
            "truncated",
            BAL.as_bytes()[..BAL.len() / 2].to_vec(),
            "ends early",
        ),
        ("nan", with_line(BAL, 2, "1 0 nan 1.7e+02"), "problem.txt:3"),
        (
            "missing_column",
            with_line(BAL, 2, "1 0 -2.0e+02"),
            "problem.txt:",
        ),
        (
            "camera_out_of_range",
            with_line(BAL, 2, "7 0 -2.0e+02 1.7e+02"),
            "camera index 7",
        ),
        (
            "trailing_value",
            format!("{BAL}1.0\n").into_bytes(),
            "problem.txt:13",
        ),
    ];
    let files = variants(
        &dir,
        "problem.txt",
        &cases
            .iter()
            .map(|(n, c, _)| (*n, c.clone()))
            .collect::<Vec<_>>(),
    );
    for ((name, path), (_, _, needle)) in files.iter().zip(&cases) {
        let output = slamopt(&["solve", "bal", arg(path), "--max-iters", "2"], &dir);
        assert_bad_input(name, &output, &["problem.txt", needle]);
    }
    let valid = dir.join("valid.txt");
    fs::write(&valid, BAL).expect("valid BAL");
    let output = slamopt(&["solve", "bal", arg(&valid), "--max-iters", "2"], &dir);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    for (option, value) in [
        ("--max-time", "inf"),
        ("--max-time", "nan"),
        ("--function-tolerance", "nan"),
        ("--threads", "0"),
        ("--threads", "100000"),
    ] {
        let output = slamopt(&["solve", "bal", arg(&valid), option, value], &dir);
        assert_bad_input(&format!("{option} {value}"), &output, &[option]);
    }
}

#[test]
fn trajectory_files_and_eval_options() {
    let dir = scratch("eval");
    let hostile = manifest().join("tests/data/hostile");
    let reference = hostile.join("reference.txt");
    let valid = fs::read_to_string(&reference).expect("reference");
    let pose = valid.lines().nth(3).expect("pose line");
    let cases = [
        ("empty", Vec::new(), "estimate.txt"),
        ("binary", garbage(), "estimate.txt:1"),
        (
            "nan",
            with_line(&valid, 3, &pose.replacen(" 0", " nan", 1)),
            "estimate.txt:4",
        ),
        (
            "wrong_columns",
            with_line(&valid, 3, &format!("{pose} 1")),
            "estimate.txt:4",
        ),
        (
            "non_utf8",
            [valid.as_bytes(), b"1 \xff\xfe\n"].concat(),
            "estimate.txt:14",
        ),
        (
            "zero_quaternion",
            with_line(
                &valid,
                3,
                &format!(
                    "{} 0 0 0 0",
                    pose.split_whitespace()
                        .take(4)
                        .collect::<Vec<_>>()
                        .join(" ")
                ),
            ),
            "estimate.txt:4",
        ),
        (
            "out_of_order",
            with_line(&valid, 3, valid.lines().nth(1).expect("line 2")),
            "estimate.txt:",
        ),
    ];
    let files = variants(
        &dir,
        "estimate.txt",
        &cases
            .iter()
            .map(|(n, c, _)| (*n, c.clone()))
            .collect::<Vec<_>>(),
    );
    for ((name, path), (_, _, needle)) in files.iter().zip(&cases) {
        for command in ["ape", "rpe"] {
            let output = slamopt(&["eval", command, "tum", arg(&reference), arg(path)], &dir);
            assert_bad_input(&format!("{command} {name}"), &output, &[needle]);
        }
    }
    // KITTI times files: decreasing stamps name the times file, not the pose file.
    let kitti = hostile.join("kitti_ref.txt");
    let poses = fs::read_to_string(&kitti).expect("kitti").lines().count();
    let mut stamps: Vec<String> = (0..poses).map(|i| format!("{}.0", i)).collect();
    let sorted = dir.join("times.txt");
    fs::write(&sorted, stamps.join("\n") + "\n").expect("times");
    stamps.swap(0, 1);
    let unsorted = dir.join("unsorted_times.txt");
    fs::write(&unsorted, stamps.join("\n") + "\n").expect("times");
    let k = arg(&kitti);
    let output = slamopt(
        &[
            "eval",
            "ape",
            "kitti",
            k,
            k,
            "--ref-times",
            arg(&unsorted),
            "--est-times",
            arg(&sorted),
        ],
        &dir,
    );
    assert_bad_input("unsorted times", &output, &["unsorted_times.txt:2"]);
    let r = arg(&reference);
    for (option, value) in [
        ("--t-max-diff", "nan"),
        ("--t-offset", "inf"),
        ("--save-errors", arg(&dir)),
        (
            "--save-errors",
            &format!("{}/no/such/errors.txt", arg(&dir)),
        ),
    ] {
        let output = slamopt(&["eval", "ape", "tum", r, r, option, value], &dir);
        assert_bad_input(&format!("{option} {value}"), &output, &[]);
    }
    let output = slamopt(&["eval", "rpe", "tum", r, r, "--delta", "0"], &dir);
    assert_bad_input("--delta 0", &output, &["delta"]);
}

/// A three-frame TUM RGB-D layout (grey PNGs of the KITTI fixture, no depth) with ground
/// truth and a complete `settings.yaml` (its folder name has `freiburg1` for the preset).
fn tum_layout(dir: &Path) -> PathBuf {
    let root = dir.join("layout_freiburg1");
    fs::create_dir_all(root.join("rgb")).expect("rgb folder");
    let png = manifest().join("tests/data/kitti_fixture/sequences/05/image_0/000000.png");
    let mut rgb = String::from("# timestamp filename\n");
    let mut truth = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for (i, stamp) in ["1.000000", "1.033333", "1.066667"].iter().enumerate() {
        fs::copy(&png, root.join(format!("rgb/{stamp}.png"))).expect("png");
        rgb += &format!("{stamp} rgb/{stamp}.png\n");
        let x = 0.1 * i as f64;
        truth += &format!("{stamp} {x} {} 0.0 0 0 0 1\n", 0.02 * (i * i) as f64);
    }
    truth += "1.100000 0.3 0.2 0.1 0 0 0 1\n";
    fs::write(root.join("rgb.txt"), rgb).expect("rgb.txt");
    fs::write(root.join("groundtruth.txt"), truth).expect("groundtruth.txt");
    fs::copy(
        manifest().join("datasets/TUM1.yaml"),
        root.join("settings.yaml"),
    )
    .expect("yaml");
    root
}

/// A database holding one imported run.
fn db_with_one_run(dir: &Path, layout: &Path) -> PathBuf {
    let db = dir.join("history.sqlite");
    let truth = layout.join("groundtruth.txt");
    let output = slamopt(
        &[
            "import-trajectory",
            arg(&truth),
            "--dataset",
            arg(layout),
            "--align",
            "none",
            "--db",
            arg(&db),
        ],
        dir,
    );
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    db
}

#[test]
fn dataset_folders_and_settings_leave_the_database_alone() {
    let dir = scratch("dataset");
    let layout = tum_layout(&dir);
    let db = db_with_one_run(&dir, &layout);
    let before = row_counts(&db);
    let settings = fs::read_to_string(layout.join("settings.yaml")).expect("settings");
    let replace = |field: &str, value: &str| -> Vec<u8> {
        settings
            .lines()
            .map(|l| {
                if l.starts_with(&format!("{field}:")) {
                    format!("{field}: {value}")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
            .into_bytes()
    };
    let cases = [
        ("fx_zero", replace("Camera.fx", "0"), "Camera.fx"),
        ("fx_nan", replace("Camera.fx", "nan"), "Camera.fx"),
        (
            "levels_huge",
            replace("ORBextractor.nLevels", "1000"),
            "ORBextractor.nLevels",
        ),
        (
            "features_huge",
            replace("ORBextractor.nFeatures", "50000000"),
            "ORBextractor.nFeatures",
        ),
        (
            "scale_huge",
            replace("ORBextractor.scaleFactor", "9"),
            "ORBextractor.scaleFactor",
        ),
        ("binary", garbage(), "settings.yaml"),
        (
            "truncated",
            settings.as_bytes()[..40].to_vec(),
            "settings.yaml",
        ),
    ];
    for (name, content, needle) in &cases {
        fs::write(layout.join("settings.yaml"), content).expect("settings variant");
        let output = slamopt(&["dataset", "info", arg(&layout)], &dir);
        assert_bad_input(&format!("info {name}"), &output, &["settings.yaml", needle]);
        let output = slamopt(&["run", "--dataset", arg(&layout), "--db", arg(&db)], &dir);
        assert_bad_input(&format!("run {name}"), &output, &["settings.yaml", needle]);
    }
    fs::copy(
        manifest().join("datasets/TUM1.yaml"),
        layout.join("settings.yaml"),
    )
    .expect("yaml");
    let rgb = fs::read_to_string(layout.join("rgb.txt")).expect("rgb.txt");
    for (name, content, needle) in [
        ("rgb_empty", String::new(), "rgb.txt"),
        (
            "rgb_missing_column",
            rgb.replacen(" rgb/1.033333.png", "", 1),
            "rgb.txt:3",
        ),
        (
            "rgb_missing_image",
            rgb.replacen("1.033333.png", "9.png", 1),
            "rgb.txt:3",
        ),
    ] {
        fs::write(layout.join("rgb.txt"), content).expect("rgb variant");
        let output = slamopt(&["run", "--dataset", arg(&layout), "--db", arg(&db)], &dir);
        assert_bad_input(name, &output, &[needle]);
    }
    fs::write(layout.join("rgb.txt"), &rgb).expect("rgb restored");
    // An --out that is a file is refused before a run is stored.
    let output = slamopt(
        &[
            "run",
            "--dataset",
            arg(&layout),
            "--db",
            arg(&db),
            "--out",
            arg(&layout.join("rgb.txt")),
        ],
        &dir,
    );
    assert_bad_input("--out file", &output, &["--out"]);
    let output = slamopt(&["dataset", "info", arg(&dir.join("absent"))], &dir);
    assert_bad_input("absent folder", &output, &["absent"]);
    assert_eq!(
        row_counts(&db),
        before,
        "a failed command changed the database"
    );
}

#[test]
fn experiment_configurations() {
    let dir = scratch("config");
    let layout = tum_layout(&dir);
    let db = db_with_one_run(&dir, &layout);
    let before = row_counts(&db);
    let cases: [(&str, &[u8], &str); 10] = [
        ("empty", b"", "line 1"),
        ("binary", &[0xff, 0xfe, 0x00, 0x80], "UTF-8"),
        ("truncated", b"{\"tasks\": {\"pose\": {\"meth", "line 1"),
        ("unknown_field", b"{\"foo\": 1}", "foo"),
        (
            "bad_method",
            b"{\"tasks\": {\"pose\": {\"method\": \"xx\"}}}",
            "tasks.pose.method",
        ),
        (
            "negative_iterations",
            b"{\"tasks\": {\"pose\": {\"iterations\": [-1, 1, 1, 1]}}}",
            "tasks.pose.iterations",
        ),
        (
            "nan_tolerance",
            b"{\"tasks\": {\"pose\": {\"function_tolerance\": NaN}}}",
            "line 1",
        ),
        (
            "levels_zero",
            b"{\"settings\": {\"pyramid_levels\": 0}}",
            "settings.pyramid_levels",
        ),
        ("deep", &[b'['; 5000], "recursion limit"),
        (
            "threads_huge",
            b"{\"tasks\": {\"local_ba\": {\"threads\": 100000}}}",
            "tasks.local_ba.threads",
        ),
    ];
    for (name, content, needle) in cases {
        let path = dir.join(format!("{name}.json"));
        fs::write(&path, content).expect("config variant");
        let output = slamopt(&["config", "check", arg(&path)], &dir);
        assert_bad_input(
            &format!("check {name}"),
            &output,
            &[&format!("{name}.json"), needle],
        );
        let output = slamopt(
            &[
                "run",
                "--config",
                arg(&path),
                "--dataset",
                arg(&layout),
                "--db",
                arg(&db),
            ],
            &dir,
        );
        assert_bad_input(&format!("run {name}"), &output, &[needle]);
    }
    for grid in [
        "",
        "pose.method",
        "pose.method=xx",
        "nosuch.field=1",
        "local_ba.threads=1,100000",
    ] {
        let output = slamopt(
            &[
                "sweep",
                "--grid",
                grid,
                "--datasets",
                arg(&layout),
                "--db",
                arg(&db),
            ],
            &dir,
        );
        assert_bad_input(&format!("grid {grid:?}"), &output, &["--grid"]);
    }
    for (option, value) in [("--jobs", "0"), ("--jobs", "100000"), ("--repeats", "0")] {
        let output = slamopt(
            &[
                "sweep",
                option,
                value,
                "--datasets",
                arg(&layout),
                "--db",
                arg(&db),
            ],
            &dir,
        );
        assert_bad_input(&format!("{option} {value}"), &output, &[option]);
    }
    let output = slamopt(
        &[
            "sweep-member",
            "--sweep",
            "999",
            "--index",
            "0",
            "--db",
            arg(&db),
        ],
        &dir,
    );
    assert_bad_input("sweep-member of no sweep", &output, &["--sweep 999"]);
    assert_eq!(
        row_counts(&db),
        before,
        "a failed command changed the database"
    );
}

#[test]
fn database_paths_that_are_not_databases() {
    let dir = scratch("db");
    let layout = tum_layout(&dir);
    let not_db = dir.join("notes.sqlite");
    let content = b"these are my notes, not a database\n".repeat(200);
    fs::write(&not_db, &content).expect("not a db");
    let truth = layout.join("groundtruth.txt");
    let commands: [&[&str]; 4] = [
        &["history"],
        &["show", "1"],
        &["import-trajectory", arg(&truth), "--dataset", arg(&layout)],
        &["run", "--dataset", arg(&layout)],
    ];
    for path in [not_db.clone(), dir.clone(), dir.join("absent/x.sqlite")] {
        for command in commands {
            if path.ends_with("x.sqlite") && command[0] != "history" && command[0] != "show" {
                continue; // writing commands create a missing database
            }
            let mut args = command.to_vec();
            args.extend(["--db", arg(&path)]);
            let output = slamopt(&args, &dir);
            assert_bad_input(&format!("{command:?} on {path:?}"), &output, &[arg(&path)]);
        }
    }
    assert_eq!(
        fs::read(&not_db).expect("still there"),
        content,
        "file changed"
    );
    // Another application's SQLite database: refused, and not a byte of it written.
    let foreign = dir.join("contacts.sqlite");
    {
        let conn = rusqlite::Connection::open(&foreign).expect("foreign db");
        conn.execute_batch(
            "CREATE TABLE contacts (name TEXT, phone TEXT); \
             INSERT INTO contacts VALUES ('Ada', '1815');",
        )
        .expect("foreign schema");
    }
    let before = fs::read(&foreign).expect("foreign bytes");
    for command in commands {
        let mut args = command.to_vec();
        args.extend(["--db", arg(&foreign)]);
        let output = slamopt(&args, &dir);
        assert_bad_input(
            &format!("{command:?} on another application's database"),
            &output,
            &[arg(&foreign), "not a slamopt database"],
        );
    }
    assert_eq!(
        fs::read(&foreign).expect("foreign bytes"),
        before,
        "foreign db changed"
    );
}

#[test]
fn vocabulary_files() {
    let dir = scratch("vocab");
    let valid = fs::read(manifest().join("datasets/vocabulary/synthetic-orb-k10-l5.voc"))
        .expect("committed vocabulary");
    let mut huge_version = valid.clone();
    huge_version[8..12].copy_from_slice(&[0xff, 0xff, 0xff, 0x7f]);
    let cases = [
        ("empty", Vec::new(), "x.voc:1"),
        ("header_only", valid[..64].to_vec(), "byte offset"),
        ("half", valid[..valid.len() / 2].to_vec(), "byte offset"),
        ("huge_version", huge_version, "version"),
        ("dbow2_huge", b"1000000 1000 0 0\n".to_vec(), "x.voc:1"),
        (
            "dbow2_short_node",
            b"10 6 0 0\n0 0 1 2 3\n".to_vec(),
            "x.voc:2",
        ),
    ];
    let files = variants(
        &dir,
        "x.voc",
        &cases
            .iter()
            .map(|(n, c, _)| (*n, c.clone()))
            .collect::<Vec<_>>(),
    );
    let out = dir.join("out.txt");
    for ((name, path), (_, _, needle)) in files.iter().zip(&cases) {
        let output = slamopt(&["vocab", "info", arg(path)], &dir);
        assert_bad_input(&format!("info {name}"), &output, &["x.voc", needle]);
        let output = slamopt(&["vocab", "export", arg(path), "--out", arg(&out)], &dir);
        assert_bad_input(&format!("export {name}"), &output, &["x.voc", needle]);
    }
    // The output is checked before the training, not after it.
    let sequence = manifest().join("tests/data/kitti_fixture/sequences/05");
    let output = slamopt(
        &["vocab", "train", arg(&sequence), "--out", arg(&dir)],
        &dir,
    );
    assert_bad_input("train --out folder", &output, &["--out"]);
    assert!(
        !String::from_utf8_lossy(&output.stderr).contains("training"),
        "trained before checking --out"
    );
}

#[test]
fn capture_files_for_replay() {
    use slamopt::problems::ba_synth::{SynthBa, SynthBaSpec};

    let dir = scratch("replay");
    let scene = SynthBa::generate(&SynthBaSpec {
        keyframes: 3,
        fixed_keyframes: 1,
        points: 30,
        seed: 5,
        ..SynthBaSpec::default()
    })
    .start;
    let capture = support::ba::recorded_local_ba(scene);
    let valid_path = dir.join("valid.json");
    capture.write(&valid_path).expect("capture written");
    let valid = fs::read_to_string(&valid_path).expect("capture text");
    assert!(
        valid.contains("\"task\":\"local_ba\""),
        "capture layout changed"
    );
    let cases = [
        ("empty", String::new(), "line 1"),
        ("truncated", valid[..valid.len() / 2].to_string(), "line 1"),
        (
            "wrong_format",
            valid.replacen("slamopt-capture", "other", 1),
            "not a slamopt capture",
        ),
        (
            "future_version",
            valid.replacen("\"version\":1", "\"version\":9", 1),
            "version 9",
        ),
        (
            "unknown_task",
            valid.replacen("\"task\":\"local_ba\"", "\"task\":\"foo\"", 1),
            "unknown task",
        ),
        (
            "threads_huge",
            valid.replacen("\"threads\":1", "\"threads\":100000", 1),
            "threads",
        ),
        (
            "task_of_another_input",
            valid.replacen("\"task\":\"local_ba\"", "\"task\":\"pose\"", 1),
            "input",
        ),
    ];
    for (name, content, needle) in &cases {
        let path = dir.join(format!("{name}.json"));
        fs::write(&path, content).expect("capture variant");
        let output = slamopt(&["replay", arg(&path)], &dir);
        assert_bad_input(name, &output, &[&format!("{name}.json"), needle]);
    }
    for (option, value) in [
        ("--threads", "0"),
        ("--threads", "100000"),
        ("--iterations", "1"),
    ] {
        let output = slamopt(&["replay", arg(&valid_path), option, value], &dir);
        assert_bad_input(&format!("{option} {value}"), &output, &[]);
    }
}

#[test]
fn synthetic_dataset_options() {
    let dir = scratch("synth");
    let file = dir.join("a_file");
    fs::write(&file, "x").expect("file");
    for (option, value) in [
        ("--frames", "0"),
        ("--noise", "nan"),
        ("--noise", "inf"),
        ("--blur", "0"),
        ("--blur", "100000"),
    ] {
        let out = dir.join(format!("out{option}{value}"));
        let output = slamopt(&["dataset", "synth", arg(&out), option, value], &dir);
        let field = format!("option {}", option.trim_start_matches('-'));
        assert_bad_input(&format!("{option} {value}"), &output, &[&field]);
    }
    let output = slamopt(&["dataset", "synth", arg(&file), "--frames", "2"], &dir);
    assert_bad_input("output is a file", &output, &["a_file"]);
}
