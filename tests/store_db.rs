//! The experiment store on real files: migrations, round trip of every record type, config
//! deduplication, stale detection, cascading delete and concurrent writers under WAL.

use std::path::PathBuf;

use slamopt::experiment::ExperimentConfig;
use slamopt::problems::{
    Backend, RoundReport, TaskConfigs, TaskKind, TaskOutcome, TaskReport, TaskSolverConfig,
};
use slamopt::solver::{LinearSolverKind, Method, Schedule, Termination};
use slamopt::store::*;

fn temp_db(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-store-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join("test.sqlite")
}

fn provenance() -> Provenance {
    Provenance {
        slamopt_version: "0.1.0".into(),
        git_commit: Some("abc123".into()),
        git_dirty: Some(true),
        host: current_host(),
        cpu_model: Some("Test CPU".into()),
        os: "linux 6.1".into(),
        config_hash: Some("00ff00ff00ff00ff".into()),
        dataset_path: Some("/data/rgbd_dataset_freiburg1_rpy".into()),
        dataset_hash: Some("1234".into()),
        sensor: Some("rgbd".into()),
        seed: Some(u64::MAX),
        vocabulary: Some("builtin:real".into()),
        vocabulary_hash: Some("0123456789abcdef".into()),
    }
}

fn new_run(status: RunStatus) -> NewRun {
    NewRun {
        name: "lm everywhere".into(),
        kind: RunKind::Slam,
        status,
        experiment_id: None,
        config_id: None,
        out_dir: Some("runs/1".into()),
        provenance: provenance(),
    }
}

fn task_report(task: TaskKind) -> TaskReport {
    TaskReport {
        task,
        backend: Backend::Native,
        method: Method::Dogleg,
        schedule: Schedule::Ceres,
        linear_solver: LinearSolverKind::SparseSchur,
        wall_time_s: 0.0123,
        cpu_time_s: 0.011,
        rounds: vec![RoundReport {
            max_iterations: 5,
            iterations: 4,
            initial_cost: 100.5,
            final_cost: 3.25,
            active_edges: 321,
            termination: Termination::FunctionTolerance,
            time_s: 0.01,
        }],
        iterations: 4,
        initial_cost: 100.5,
        final_cost: 3.25,
        vertices: 12,
        edges: 321,
        inliers: 300,
        outliers: 21,
        outcome: TaskOutcome::Completed,
        termination: Some(Termination::FunctionTolerance),
    }
}

#[test]
fn migrations_apply_on_an_empty_db_and_are_idempotent() {
    let path = temp_db("migrate");
    {
        let store = Store::open(&path).expect("create");
        assert_eq!(store.schema_version().expect("version"), 3);
        assert_eq!(store.count_rows("schema_migrations").expect("count"), 3);
    }
    for _ in 0..2 {
        let mut store = Store::open_existing(&path).expect("reopen");
        store.migrate().expect("again");
        assert_eq!(store.schema_version().expect("version"), 3);
        assert_eq!(store.count_rows("schema_migrations").expect("count"), 3);
        assert_eq!(store.integrity_check().expect("check"), "ok");
    }
}

#[test]
fn every_record_type_round_trips() {
    let mut store = Store::open(&temp_db("roundtrip")).expect("open");
    let experiment = store
        .ensure_experiment("methods", "LM vs DL")
        .expect("experiment");
    assert_eq!(
        store.ensure_experiment("methods", "").expect("same"),
        experiment
    );
    assert_eq!(
        store.list_experiments().expect("list")[0].description,
        "LM vs DL"
    );

    let canonical = ExperimentConfig::default().canonical();
    let config_id = store
        .insert_config(&canonical.hash, &canonical.json)
        .expect("config");
    let config = store.get_config(config_id).expect("get");
    assert_eq!(
        (config.hash.as_str(), config.canonical_json.as_str()),
        (canonical.hash.as_str(), canonical.json.as_str())
    );

    let mut run = new_run(RunStatus::Queued);
    run.experiment_id = Some(experiment);
    run.config_id = Some(config_id);
    let id = store.insert_run(&run).expect("run");
    let stored = store.get_run(id).expect("get run");
    assert_eq!(stored.provenance, provenance());
    assert_eq!(stored.status, RunStatus::Queued);
    assert_eq!(stored.experiment_id, Some(experiment));
    assert_eq!(stored.out_dir.as_deref(), Some("runs/1"));

    store.start_run(id, 4242).expect("start");
    store.heartbeat(id).expect("beat");
    let running = store.get_run(id).expect("get");
    assert_eq!(
        (running.status, running.pid),
        (RunStatus::Running, Some(4242))
    );
    assert!(running.heartbeat_at.is_some() && running.started_at.is_some());
    store
        .finish_run(id, RunStatus::Lost, Some("tracking lost at frame 80"))
        .expect("finish");
    let finished = store.get_run(id).expect("get");
    assert_eq!(finished.status, RunStatus::Lost);
    assert_eq!(finished.error.as_deref(), Some("tracking lost at frame 80"));
    assert!(finished.finished_at.is_some());

    let mut tasks = TaskConfigs {
        local_ba: TaskSolverConfig::with_method(Method::Dogleg, Schedule::G2o),
        ..TaskConfigs::default()
    };
    tasks.pose.iterations = Some(vec![5, 5, 5, 5]);
    store.set_task_configs(id, &tasks).expect("task configs");
    assert_eq!(store.task_configs(id).expect("read"), tasks);

    let timings: Vec<FrameTiming> = (0..5)
        .map(|i| FrameTiming {
            frame_index: i,
            stamp: 1305031102.175304 + i as f64 / 30.0,
            tracking_ms: 12.5 + i as f64,
            tracked: i != 3,
        })
        .collect();
    store.insert_frame_timings(id, &timings).expect("timings");
    assert_eq!(store.frame_timings(id).expect("read"), timings);

    let reports: Vec<TaskReport> = TaskKind::ALL.into_iter().map(task_report).collect();
    store.insert_task_calls(id, &reports[..2]).expect("calls");
    store
        .insert_task_calls(id, &reports[2..])
        .expect("more calls");
    let mut no_round = task_report(TaskKind::Sim3);
    no_round.termination = None;
    no_round.outcome = TaskOutcome::TooFewConstraints;
    no_round.rounds.clear();
    store
        .insert_task_calls(id, std::slice::from_ref(&no_round))
        .expect("call");
    let mut expected = reports.clone();
    expected.push(no_round);
    assert_eq!(store.task_calls(id).expect("read"), expected);

    let trajectory = TrajectoryRecord {
        kind: TrajectoryKind::Camera,
        file_path: Some("runs/1/trajectory.txt".into()),
        rows: vec![
            TumRow {
                stamp: 1.5,
                translation: [0.1, -0.2, 0.3],
                quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
            TumRow {
                stamp: 1.6,
                translation: [1e-17, 2.0, 3.0],
                quaternion_xyzw: [0.5, 0.5, 0.5, 0.5],
            },
        ],
    };
    store
        .insert_trajectory(id, &trajectory)
        .expect("trajectory");
    assert_eq!(
        store.trajectory(id, TrajectoryKind::Camera).expect("read"),
        Some(trajectory.clone())
    );
    assert_eq!(
        store
            .trajectory(id, TrajectoryKind::Keyframe)
            .expect("read"),
        None
    );
    // Replacing keeps one trajectory of the kind.
    store.insert_trajectory(id, &trajectory).expect("again");
    assert_eq!(store.count_rows("trajectory_poses").expect("count"), 2);

    let evaluation = EvaluationRecord {
        metric: Metric::Ape,
        relation: "trans_part".into(),
        alignment: "with SE(3) Umeyama alignment".into(),
        matched: 100,
        max_matches: 100,
        rmse: 0.033098,
        mean: 0.031299,
        median: 0.033586,
        std: 0.010764,
        min: 0.005870,
        max: 0.049348,
        sse: 0.109548,
        scale: Some(1.0),
        alignment_matrix: Some([
            [1.0, 0.0, 0.0, 0.1],
            [0.0, 1.0, 0.0, 0.2],
            [0.0, 0.0, 1.0, 0.3],
            [0.0, 0.0, 0.0, 1.0],
        ]),
        t_max_diff: 0.01,
        t_offset: 0.0,
        delta: None,
        delta_unit: None,
        pairs: None,
        ref_path_length: 1.5,
        est_path_length: 1.4,
        reference_path: Some("groundtruth.txt".into()),
    };
    let rpe = EvaluationRecord {
        metric: Metric::Rpe,
        delta: Some(1.0),
        delta_unit: Some("f".into()),
        pairs: Some(99),
        scale: None,
        alignment_matrix: None,
        ..evaluation.clone()
    };
    store.insert_evaluation(id, &evaluation).expect("ape");
    store.insert_evaluation(id, &rpe).expect("rpe");
    assert_eq!(store.evaluations(id).expect("read"), vec![evaluation, rpe]);

    let metrics = RunMetrics {
        frames: Some(100),
        tracked_frames: Some(98),
        lost_frames: Some(2),
        keyframes: Some(12),
        map_points: Some(3456),
        loops: Some(0),
        tracking_ms_mean: Some(20.5),
        tracking_ms_median: Some(19.0),
        tracking_ms_p90: Some(30.0),
        tracking_ms_max: Some(55.5),
        mapping_ms: Some(1234.0),
        loop_ms: None,
        cpu_user_s: Some(3.5),
        cpu_sys_s: Some(0.25),
        peak_rss_mb: Some(210.0),
        est_path_length: Some(1.4),
        ref_path_length: Some(1.5),
    };
    store.set_run_metrics(id, &metrics).expect("metrics");
    assert_eq!(store.run_metrics(id).expect("read"), Some(metrics));

    let members = [
        NewSweepMember {
            config_id,
            dataset_path: Some("/d1".into()),
            repeat_index: 0,
        },
        NewSweepMember {
            config_id,
            dataset_path: Some("/d1".into()),
            repeat_index: 1,
        },
    ];
    let sweep = store
        .insert_sweep("grid", r#"{"grid":"pose.method=lm"}"#, &members)
        .expect("sweep");
    assert_eq!(
        store.get_sweep(sweep).expect("get").status,
        SweepStatus::Pending
    );
    store
        .set_sweep_status(sweep, SweepStatus::Running)
        .expect("status");
    let stored_members = store.sweep_members(sweep).expect("members");
    assert_eq!(stored_members.len(), 2);
    assert_eq!(stored_members[1].repeat_index, 1);
    store
        .start_sweep_member(stored_members[0].id, id)
        .expect("start member");
    store
        .set_sweep_member_status(stored_members[0].id, RunStatus::Failed)
        .expect("fail");
    assert_eq!(
        store.resumable_members(sweep, false).expect("resume").len(),
        1
    );
    let retry = store.resumable_members(sweep, true).expect("retry");
    assert_eq!(retry.len(), 2);
    assert_eq!((retry[0].attempts, retry[0].run_id), (1, Some(id)));

    store.add_tag(id, "baseline").expect("tag");
    store.add_tag(id, "baseline").expect("same tag twice");
    store.add_tag(id, "fr1").expect("tag");
    assert_eq!(store.tags(id).expect("tags"), vec!["baseline", "fr1"]);
    assert!(store.remove_tag(id, "fr1").expect("remove"));
    store.add_note(id, "LM diverged once").expect("note");
    assert_eq!(store.notes(id).expect("notes")[0].text, "LM diverged once");

    let filtered = store
        .list_runs(&RunFilter {
            tag: Some("baseline".into()),
            status: Some(RunStatus::Lost),
            dataset: Some("freiburg1".into()),
            ..RunFilter::default()
        })
        .expect("filter");
    assert_eq!(filtered.len(), 1);
    assert!(store
        .list_runs(&RunFilter {
            status: Some(RunStatus::Done),
            ..RunFilter::default()
        })
        .expect("filter")
        .is_empty());

    // Delete cascades to every child table; the sweep member keeps its row without the run.
    store.delete_run(id).expect("delete");
    for table in [
        "task_configs",
        "frame_timings",
        "task_calls",
        "trajectories",
        "trajectory_poses",
        "evaluations",
        "run_metrics",
        "tags",
        "notes",
        "runs",
    ] {
        assert_eq!(store.count_rows(table).expect("count"), 0, "{table}");
    }
    assert_eq!(store.sweep_members(sweep).expect("members")[0].run_id, None);
    assert!(matches!(
        store.get_run(id),
        Err(StoreError::NotFound { .. })
    ));
    assert_eq!(
        store.delete_run(id).expect_err("gone").to_string(),
        format!("no run {id}")
    );
}

#[test]
fn configs_are_deduplicated_by_hash() {
    let mut store = Store::open(&temp_db("dedup")).expect("open");
    let a =
        ExperimentConfig::from_json_str(r#"{"seed": 1, "tasks": {"pose": {"method": "lm"}}}"#, "a")
            .expect("valid");
    let b = ExperimentConfig::from_json_str(r#"{"seed": 2, "dataset": "/elsewhere"}"#, "b")
        .expect("valid");
    let c = ExperimentConfig::from_json_str(r#"{"tasks": {"pose": {"method": "gn"}}}"#, "c")
        .expect("valid");
    let id_a = store
        .insert_config(&a.canonical().hash, &a.canonical().json)
        .expect("a");
    let id_b = store
        .insert_config(&b.canonical().hash, &b.canonical().json)
        .expect("b");
    let id_c = store
        .insert_config(&c.canonical().hash, &c.canonical().json)
        .expect("c");
    assert_eq!(id_a, id_b);
    assert_ne!(id_a, id_c);
    assert_eq!(store.count_configs().expect("count"), 2);
    assert!(store
        .insert_config(&a.canonical().hash, "{\"other\":1}")
        .is_err());
    assert_eq!(
        store
            .config_by_hash(&c.canonical().hash)
            .expect("by hash")
            .map(|r| r.id),
        Some(id_c)
    );
}

#[test]
fn a_running_run_with_a_dead_pid_or_old_heartbeat_becomes_stale() {
    let mut store = Store::open(&temp_db("stale")).expect("open");
    // A child that exits at once gives a pid that is certainly dead after wait().
    let mut child = std::process::Command::new("true")
        .spawn()
        .expect("spawn true");
    let dead_pid = child.id();
    child.wait().expect("wait");
    let dead = store.insert_run(&new_run(RunStatus::Queued)).expect("run");
    store.start_run(dead, dead_pid).expect("start");
    let alive = store.insert_run(&new_run(RunStatus::Queued)).expect("run");
    store.start_run(alive, std::process::id()).expect("start");
    let done = store.insert_run(&new_run(RunStatus::Done)).expect("run");

    let members = [NewSweepMember {
        config_id: store.insert_config("h", "{}").expect("config"),
        dataset_path: None,
        repeat_index: 0,
    }];
    let sweep = store.insert_sweep("s", "{}", &members).expect("sweep");
    let member = store.sweep_members(sweep).expect("members")[0].id;
    store.start_sweep_member(member, dead).expect("member");

    assert_eq!(store.mark_stale_runs(3600.0).expect("stale"), vec![dead]);
    assert_eq!(store.get_run(dead).expect("get").status, RunStatus::Stale);
    assert!(store.get_run(dead).expect("get").error.is_some());
    assert_eq!(
        store.get_run(alive).expect("get").status,
        RunStatus::Running
    );
    assert_eq!(store.get_run(done).expect("get").status, RunStatus::Done);
    assert_eq!(
        store.sweep_members(sweep).expect("members")[0].status,
        RunStatus::Stale
    );

    // An alive process whose heartbeat is too old is stale as well.
    std::thread::sleep(std::time::Duration::from_millis(50));
    assert_eq!(store.mark_stale_runs(0.01).expect("stale"), vec![alive]);
}

#[test]
fn concurrent_writers_lose_no_rows() {
    let path = temp_db("concurrent");
    Store::open(&path).expect("create");
    const PER_WRITER: usize = 150;
    let writers: Vec<_> = (0..3)
        .map(|writer| {
            let path = path.clone();
            std::thread::spawn(move || {
                let mut store = Store::open(&path).expect("open in thread");
                for i in 0..PER_WRITER {
                    let id = store.insert_run(&new_run(RunStatus::Done)).expect("insert");
                    store.add_tag(id, &format!("writer{writer}")).expect("tag");
                    store
                        .insert_task_calls(id, &[task_report(TaskKind::Pose)])
                        .expect("call");
                    if i % 10 == 0 {
                        store
                            .list_runs(&RunFilter {
                                limit: Some(5),
                                ..RunFilter::default()
                            })
                            .expect("read");
                    }
                }
            })
        })
        .collect();
    for writer in writers {
        writer.join().expect("writer thread");
    }
    let store = Store::open_existing(&path).expect("open");
    assert_eq!(store.count_rows("runs").expect("count"), 3 * PER_WRITER);
    assert_eq!(
        store.count_rows("task_calls").expect("count"),
        3 * PER_WRITER
    );
    for writer in 0..3 {
        let tagged = store
            .list_runs(&RunFilter {
                tag: Some(format!("writer{writer}")),
                ..RunFilter::default()
            })
            .expect("list");
        assert_eq!(tagged.len(), PER_WRITER);
    }
    assert_eq!(store.integrity_check().expect("check"), "ok");
}

#[test]
fn corrupted_and_absent_databases_are_named_errors() {
    let path = temp_db("corrupt");
    std::fs::write(&path, b"this is not a database, just some text that is long enough ........................................").expect("write");
    let error = Store::open(&path).expect_err("not a database");
    assert!(error.is_bad_input());
    let message = error.to_string();
    assert!(message.contains(&path.display().to_string()), "{message}");
    assert!(message.contains("not a SQLite database"), "{message}");

    let absent = path.with_file_name("absent.sqlite");
    let error = Store::open_existing(&absent).expect_err("absent");
    assert!(error.is_bad_input());
    assert!(error.to_string().contains("absent.sqlite"), "{error}");
}

#[test]
fn default_db_path_prefers_the_checkout() {
    // Inside this checkout (cargo runs tests from the crate root), the default is db/slamopt.sqlite
    // unless SLAMOPT_DB is set.
    let root = find_checkout(&std::env::current_dir().expect("cwd")).expect("inside the checkout");
    assert_eq!(root, PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    if std::env::var_os("SLAMOPT_DB").is_none() {
        assert_eq!(default_db_path(), root.join("db/slamopt.sqlite"));
    }
    assert!(find_checkout(&std::env::temp_dir()).is_none());
}
