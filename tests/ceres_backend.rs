//! Real Ceres as a per-task backend (issue 6's "must show"), run when the cargo feature `ceres`
//! is on: on synthetic and captured problems of each of the six tasks the Ceres backend reaches
//! the final cost of the native engine with the `ceres` schedule within 1e-6 relative; on BAL
//! Trafalgar 21-11315 it reaches Ceres' own 30378.65 ± 0.01 %; the SLAM system with every task
//! on Ceres tracks the synthetic `desk` to the end; the CLI runs `solve bal|g2o --backend
//! ceres` and `replay --backend ceres`. Without the feature, one test checks that asking for
//! Ceres is a clear bad-input error (exit status 2).

mod support;

use std::path::PathBuf;
use std::process::Command;

fn slamopt(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .output()
        .expect("slamopt runs")
}

#[cfg(not(feature = "ceres"))]
#[test]
fn asking_for_ceres_without_the_feature_is_bad_input() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ceres-backend-absent");
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let config = dir.join("config.json");
    std::fs::write(&config, r#"{"tasks": {"local_ba": {"backend": "ceres"}}}"#)
        .expect("config written");
    let output = slamopt(&["config", "check", config.to_str().expect("utf-8")]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("local_ba.backend") && stderr.contains("--features ceres"),
        "{stderr}"
    );
    let graph = dir.join("tiny.g2o");
    std::fs::write(
        &graph,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n",
    )
    .expect("graph written");
    let output = slamopt(&[
        "solve",
        "g2o",
        graph.to_str().expect("utf-8"),
        "--backend",
        "ceres",
    ]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("--features ceres"));
}

#[cfg(feature = "ceres")]
mod with_ceres {
    use super::support::loop_graph::loop_scene;
    use super::*;

    use nalgebra::{Vector3, Vector6};
    use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
    use slamopt::dataset::{open_sequence, Sensor};
    use slamopt::geometry::{Sim3, SO3};
    use slamopt::problems::ba_synth::{SynthBa, SynthBaSpec};
    use slamopt::problems::ba_types::{GlobalBaInput, LocalBaInput};
    use slamopt::problems::bal::BalProblem;
    use slamopt::problems::capture::replay;
    use slamopt::problems::global_ba::GlobalBaTask;
    use slamopt::problems::local_ba::LocalBaTask;
    use slamopt::problems::pose::PoseTask;
    use slamopt::problems::pose_graph_tasks::{EssentialGraphTask, RotationGraphTask};
    use slamopt::problems::sim3::{Sim3Maps, Sim3Task};
    use slamopt::problems::{Backend, Task, TaskControl, TaskKind, TaskReport, TaskSolverConfig};
    use slamopt::rng::SeededRng;
    use slamopt::slam::system::{run_sequence, SystemConfig};
    use slamopt::slam::tracking::TrackingState;
    use slamopt::solver::ceres::CeresOptions;
    use slamopt::solver::{
        solve_simple, CancelToken, LinearSolverKind, Method, Schedule, SolverOptions, Termination,
    };

    /// The three methods Ceres has.
    const METHODS: [Method; 3] = [
        Method::LevenbergMarquardt,
        Method::Dogleg,
        Method::SubspaceDogleg,
    ];

    /// Tight tolerances and many iterations per round, so that both frameworks converge to
    /// the optimum of each round (the comparison is of optima, not of truncated runs).
    fn converged(task: TaskKind, method: Method, backend: Backend) -> TaskSolverConfig {
        TaskSolverConfig {
            backend,
            iterations: Some(vec![200; task.default_iterations().len()]),
            function_tolerance: Some(1e-14),
            gradient_tolerance: Some(1e-14),
            parameter_tolerance: Some(1e-14),
            ..TaskSolverConfig::with_method(method, Schedule::Ceres)
        }
    }

    fn relative(a: f64, b: f64) -> f64 {
        (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
    }

    /// Solves `input` with the native engine (ceres schedule) and with Ceres for each method,
    /// asserts the same final cost within 1e-6 relative and returns the two reports of LM.
    fn compare<T: Task>(name: &str, input: &T::Input) -> (TaskReport, TaskReport) {
        let control = TaskControl::default();
        let mut lm = None;
        for method in METHODS {
            let native_config = converged(T::KIND, method, Backend::Native);
            let ceres_config = converged(T::KIND, method, Backend::Ceres);
            ceres_config.validate(T::KIND).expect("valid ceres config");
            let (_, native) = T::solve(input, &native_config, &control).expect("native solves");
            let (_, ceres) = T::solve(input, &ceres_config, &control).expect("ceres solves");
            let gap = relative(native.final_cost, ceres.final_cost);
            eprintln!(
                "{name} {method}: native {:.12e} ({} it, {:.2} ms) ceres {:.12e} ({} it, {:.2} ms) rel {gap:.1e}",
                native.final_cost,
                native.iterations,
                native.wall_time_s * 1e3,
                ceres.final_cost,
                ceres.iterations,
                ceres.wall_time_s * 1e3,
            );
            assert_eq!(ceres.backend, Backend::Ceres);
            assert_eq!(ceres.schedule, Schedule::Ceres);
            assert!(
                ceres.iterations > 0,
                "{name} {method}: ceres ran no iteration"
            );
            assert!(
                ceres.final_cost < ceres.initial_cost,
                "{name} {method}: ceres did not reduce the cost"
            );
            assert_eq!(
                (native.inliers, native.outliers),
                (ceres.inliers, ceres.outliers),
                "{name} {method}: same classification"
            );
            assert!(
                gap < 1e-6,
                "{name} {method}: native {} vs ceres {} (relative {gap:e})",
                native.final_cost,
                ceres.final_cost
            );
            if method == Method::LevenbergMarquardt {
                lm = Some((native, ceres));
            }
        }
        lm.expect("LM is among the methods")
    }

    fn ba_scene(seed: u64, outliers: f64) -> SynthBa {
        SynthBa::generate(&SynthBaSpec {
            keyframes: 6,
            fixed_keyframes: 1,
            points: 150,
            outlier_fraction: outliers,
            seed,
            ..SynthBaSpec::default()
        })
    }

    #[test]
    fn pose_matches_native_ceres_schedule() {
        let synth = ba_scene(5, 0.05);
        let (input, _) = synth.pose_input(3, &Vector6::new(0.02, -0.01, 0.015, 0.05, -0.03, 0.04));
        compare::<PoseTask>("pose", &input);
    }

    #[test]
    fn local_ba_matches_native_ceres_schedule() {
        let synth = ba_scene(6, 0.03);
        let input = LocalBaInput {
            scene: synth.start.clone(),
            fix_first_keyframe: true,
        };
        compare::<LocalBaTask>("local_ba", &input);
    }

    #[test]
    fn global_ba_matches_native_ceres_schedule() {
        let synth = ba_scene(7, 0.0);
        let input = GlobalBaInput {
            scene: synth.start.clone(),
            robust: true,
            iterations: 200,
        };
        compare::<GlobalBaTask>("global_ba", &input);
    }

    #[test]
    fn sim3_matches_native_ceres_schedule() {
        let input = support::sim3::sim3_scene(60, 4, 1.3, 3).input;
        compare::<Sim3Task>("sim3 free scale", &input);
    }

    /// With a fixed scale (σ column of every Jacobian zero, its pivot only Ceres' damping) both
    /// engines must converge to the same optimum. The native engine used to stall here at
    /// 104.343 (its dense Cholesky rejected the damped σ pivot) where Ceres reaches 104.137.
    #[test]
    fn sim3_with_fixed_scale_reaches_the_native_optimum() {
        let input = support::sim3::sim3_scene(60, 4, 1.0, 3).input;
        let control = TaskControl::default();
        let native_config = converged(TaskKind::Sim3, Method::LevenbergMarquardt, Backend::Native);
        let ceres_config = converged(TaskKind::Sim3, Method::LevenbergMarquardt, Backend::Ceres);
        let (_, native) = Sim3Task::solve(&input, &native_config, &control).expect("solves");
        let (ceres_output, ceres) =
            Sim3Task::solve(&input, &ceres_config, &control).expect("solves");
        eprintln!(
            "sim3 fixed scale lm: native {:.12e} ({} it) ceres {:.12e} ({} it, {:?})",
            native.final_cost,
            native.iterations,
            ceres.final_cost,
            ceres.iterations,
            ceres.termination
        );
        assert!(
            (ceres.final_cost - native.final_cost).abs() <= 1e-5 * native.final_cost,
            "same optimum: native {} ceres {}",
            native.final_cost,
            ceres.final_cost
        );
        assert!(native.termination.is_some_and(|t| t.is_converged()));
        assert!(
            ceres.termination.is_some_and(|t| t.is_converged()),
            "{:?}",
            ceres.termination
        );
        let s12 = Sim3::from_storage(&ceres_output.s12);
        assert!(
            (s12.scale() - 1.0).abs() < 1e-12,
            "scale stays fixed: {}",
            s12.scale()
        );
    }

    #[test]
    fn essential_graph_matches_native_ceres_schedule() {
        for mono in [true, false] {
            let input = loop_scene(30, mono, 4).input;
            compare::<EssentialGraphTask>(&format!("essential_graph mono={mono}"), &input);
        }
    }

    #[test]
    fn rotation_graph_matches_native_ceres_schedule() {
        let input = loop_scene(30, true, 9).input;
        compare::<RotationGraphTask>("rotation_graph", &input);
    }

    #[test]
    fn numeric_jacobians_reach_the_same_cost_through_ceres() {
        // Exact Sim(3) maps: with g2o's (ORB-SLAM2's small-angle bug in `log`) the analytic
        // Jacobians, those of the exact maps, differ from differences of the residual inside
        // the bug's branch, and the two may stop at different points.
        let mut input = loop_scene(20, true, 11).input;
        input.sim3_maps = Sim3Maps::Exact;
        let control = TaskControl::default();
        let mut analytic = converged(
            TaskKind::EssentialGraph,
            Method::LevenbergMarquardt,
            Backend::Ceres,
        );
        let (_, a) = EssentialGraphTask::solve(&input, &analytic, &control).expect("solves");
        analytic.numeric_jacobians = true;
        let (_, n) = EssentialGraphTask::solve(&input, &analytic, &control).expect("solves");
        assert!(
            relative(a.final_cost, n.final_cost) < 1e-6,
            "{} vs {}",
            a.final_cost,
            n.final_cost
        );
    }

    #[test]
    fn ceres_options_reach_ceres_and_bad_combinations_are_named() {
        let input = LocalBaInput {
            scene: ba_scene(8, 0.0).start,
            fix_first_keyframe: true,
        };
        let control = TaskControl::default();
        let mut reference = None;
        for linear in [
            "dense-qr",
            "dense-schur",
            "sparse-schur",
            "sparse-normal-cholesky",
            "iterative-schur",
        ] {
            let config: TaskSolverConfig = serde_json::from_value(serde_json::json!({
                "backend": "ceres", "schedule": "ceres", "iterations": [200, 200],
                "function_tolerance": 1e-14, "gradient_tolerance": 1e-14,
                "parameter_tolerance": 1e-14,
                "ceres": {"linear_solver_type": linear, "use_nonmonotonic_steps": true}
            }))
            .expect("config parses");
            config.validate(TaskKind::LocalBa).expect("valid");
            let (_, report) = LocalBaTask::solve(&input, &config, &control).expect("solves");
            eprintln!(
                "local_ba ceres {linear}: {:.12e} in {} it",
                report.final_cost, report.iterations
            );
            let reference = *reference.get_or_insert(report.final_cost);
            assert!(relative(reference, report.final_cost) < 1e-6, "{linear}");
        }
        let line_search: TaskSolverConfig = serde_json::from_value(serde_json::json!({
            "backend": "ceres", "iterations": [100, 100],
            "ceres": {"minimizer": "line-search", "line_search_direction": "lbfgs"}
        }))
        .expect("parses");
        // Ceres has no Gauss-Newton trust region; the line-search minimizer ignores `method`.
        line_search.validate(TaskKind::LocalBa).expect("valid");
        let (_, report) = LocalBaTask::solve(&input, &line_search, &control).expect("solves");
        assert!(
            report.final_cost < report.initial_cost,
            "line search made progress"
        );

        let rejected: TaskSolverConfig = serde_json::from_value(serde_json::json!({
            "backend": "ceres", "method": "dl", "ceres": {"linear_solver_type": "iterative-schur"}
        }))
        .expect("parses");
        let err = rejected.validate(TaskKind::LocalBa).unwrap_err();
        assert_eq!(err.field, "local_ba.ceres.linear_solver_type", "{err}");
        let err = LocalBaTask::solve(&input, &rejected, &control).unwrap_err();
        assert!(err.to_string().contains("linear_solver_type"), "{err}");
    }

    #[test]
    fn trafalgar_21_reaches_ceres_own_cost() {
        let Some(path) = support::shared_data("bal/problem-21-11315-pre.txt") else {
            return;
        };
        let bal = BalProblem::read(&path).expect("BAL parses");
        for (method, linear) in [
            (Method::LevenbergMarquardt, LinearSolverKind::SparseSchur),
            (Method::LevenbergMarquardt, LinearSolverKind::DenseSchur),
            (Method::Dogleg, LinearSolverKind::SparseSchur),
            (Method::SubspaceDogleg, LinearSolverKind::SparseSchur),
        ] {
            let mut built = bal.to_problem().expect("builds");
            let mut options =
                SolverOptions::new(method, Schedule::Ceres).with_linear_solver(linear);
            options.ceres = Some(CeresOptions::default());
            let report = solve_simple(&mut built.problem, &options).expect("ceres solves");
            eprintln!(
                "trafalgar 21 ceres {method} {linear}: {:.6} in {} iterations, {:.3} s, {}",
                report.final_cost,
                report.iterations,
                report.time.total.as_secs_f64(),
                report.termination
            );
            let expected = 30378.65;
            assert!(
                relative(report.final_cost, expected) < 1e-4,
                "{method} {linear}: {} vs {expected}",
                report.final_cost
            );
            assert!(report.termination.is_converged(), "{}", report.termination);
            assert!(report.time.linear_solve > std::time::Duration::ZERO);
        }
    }

    fn desk_dir() -> PathBuf {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ceres-backend-desk-40");
        let marker = dir.join("rendered.ok");
        if !marker.exists() {
            let _ = std::fs::remove_dir_all(&dir);
            let options = SynthOptions {
                scene: SceneKind::Desk,
                frames: Some(40),
                ..SynthOptions::default()
            };
            synth::generate(&options, &dir).expect("synthetic scene renders");
            std::fs::write(&marker, b"ok").expect("marker written");
        }
        dir
    }

    #[test]
    fn slam_with_every_task_on_ceres_tracks_the_desk_to_the_end() {
        let sequence = open_sequence(&desk_dir(), None).expect("desk opens");
        let mut config = SystemConfig::new(Sensor::RgbD);
        for kind in TaskKind::ALL {
            config.tasks.get_mut(kind).backend = Backend::Ceres;
        }
        config.capture = true;
        config.tasks.validate().expect("valid");
        let outputs = run_sequence(
            &sequence,
            &sequence.settings_for(config.sensor),
            support::slam::vocabulary_arc(),
            &config,
            &mut |_| {},
            &CancelToken::new(),
        )
        .expect("the run completes");
        let tracked = outputs
            .frames
            .iter()
            .filter(|f| f.state == TrackingState::Ok)
            .count();
        eprintln!(
            "desk rgbd, every task on ceres: {tracked}/{} tracked, {} task calls",
            outputs.frames.len(),
            outputs.task_calls.len()
        );
        assert_eq!(outputs.frames.len(), 40);
        assert_eq!(tracked, 40, "every frame tracked");
        assert!(outputs
            .task_calls
            .iter()
            .any(|c| c.report.task == TaskKind::LocalBa));
        assert!(outputs
            .task_calls
            .iter()
            .all(|c| c.report.backend == Backend::Ceres));

        // The captured calls, replayed on both frameworks to convergence, agree.
        let mut compared = 0;
        for kind in [TaskKind::Pose, TaskKind::LocalBa] {
            let Some(capture) = outputs.captures.iter().rev().find(|c| c.task == kind) else {
                continue;
            };
            let mut costs = Vec::new();
            for backend in [Backend::Native, Backend::Ceres] {
                let config = converged(kind, Method::LevenbergMarquardt, backend);
                costs.push(replay(capture, &config).expect("replays").final_cost);
            }
            eprintln!(
                "captured {kind}: native {:.12e} ceres {:.12e}",
                costs[0], costs[1]
            );
            assert!(
                relative(costs[0], costs[1]) < 1e-6,
                "captured {kind}: {costs:?}"
            );
            compared += 1;
        }
        assert_eq!(compared, 2, "pose and local_ba captures compared");

        // `slamopt replay --backend ceres` on a captured local BA.
        let capture = outputs
            .captures
            .iter()
            .rev()
            .find(|c| c.task == TaskKind::LocalBa)
            .expect("a local_ba capture");
        let file = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ceres-backend-local-ba.json");
        capture.write(&file).expect("capture written");
        let output = slamopt(&[
            "replay",
            file.to_str().expect("utf-8"),
            "--backend",
            "ceres",
            "--all-methods",
            "--json",
        ]);
        assert!(
            output.status.success(),
            "{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let rows: Vec<serde_json::Value> =
            serde_json::from_slice(&output.stdout).expect("JSON array");
        assert_eq!(rows.len(), 3, "lm, dl, sdl through Ceres");
        assert!(rows.iter().all(|r| r["backend"] == "ceres"));
    }

    #[test]
    fn solve_cli_runs_both_frameworks() {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ceres-backend-cli");
        std::fs::create_dir_all(&dir).expect("scratch dir");
        let graph = dir.join("loop.g2o");
        std::fs::write(&graph, se3_loop_g2o(12)).expect("graph written");
        let mut costs = Vec::new();
        for backend in ["native", "ceres"] {
            let output = slamopt(&[
                "solve",
                "g2o",
                graph.to_str().expect("utf-8"),
                "--method",
                "lm",
                "--schedule",
                "ceres",
                "--backend",
                backend,
                "--function-tolerance",
                "1e-14",
                "--json",
            ]);
            assert!(
                output.status.success(),
                "{}",
                String::from_utf8_lossy(&output.stderr)
            );
            let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
            assert_eq!(json["backend"], backend);
            costs.push(json["final_cost"].as_f64().expect("final cost"));
        }
        assert!(relative(costs[0], costs[1]) < 1e-6, "{costs:?}");
        let output = slamopt(&[
            "solve",
            "g2o",
            graph.to_str().expect("utf-8"),
            "--method",
            "gn",
            "--backend",
            "ceres",
        ]);
        assert_eq!(output.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&output.stderr).contains("gauss-newton"));
        let output = slamopt(&[
            "solve",
            "g2o",
            graph.to_str().expect("utf-8"),
            "--schedule",
            "g2o",
            "--backend",
            "ceres",
        ]);
        assert_eq!(output.status.code(), Some(2));

        if let Some(bal) = support::shared_data("bal/problem-21-11315-pre.txt") {
            let output = slamopt(&[
                "solve",
                "bal",
                bal.to_str().expect("utf-8"),
                "--backend",
                "ceres",
                "--json",
            ]);
            assert!(
                output.status.success(),
                "{}",
                String::from_utf8_lossy(&output.stderr)
            );
            let json: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
            let cost = json["final_cost"].as_f64().expect("final cost");
            assert!(relative(cost, 30378.65) < 1e-4, "{cost}");
            assert_eq!(json["backend"], "ceres");
            assert_ne!(json["termination"], Termination::NoProgress.name());
        }
    }

    /// An SE(3) loop of `n` poses on a circle with noisy odometry and one loop edge, as g2o
    /// text (`VERTEX_SE3:QUAT` / `EDGE_SE3:QUAT`, identity information).
    fn se3_loop_g2o(n: usize) -> String {
        let mut rng = SeededRng::new(21);
        let mut noise =
            |sigma: f64| sigma * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
        let pose = |k: usize| {
            let angle = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            (
                Vector3::new(3.0 * angle.cos(), 3.0 * angle.sin(), 0.0),
                SO3::exp(&Vector3::new(0.0, 0.0, angle)),
            )
        };
        let mut text = String::new();
        for k in 0..n {
            let (t, r) = pose(k);
            let q = r.quaternion();
            let t = t + Vector3::new(noise(0.6), noise(0.6), noise(0.2));
            text += &format!(
                "VERTEX_SE3:QUAT {k} {} {} {} {} {} {} {}\n",
                t.x, t.y, t.z, q.i, q.j, q.k, q.w
            );
        }
        let info = "1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1";
        for k in 0..n {
            let j = (k + 1) % n;
            let ((ti, ri), (tj, rj)) = (pose(k), pose(j));
            let r = ri.inverse() * rj;
            let t = ri.inverse().rotate(&(tj - ti));
            let q = r.quaternion();
            text += &format!(
                "EDGE_SE3:QUAT {k} {j} {} {} {} {} {} {} {} {info}\n",
                t.x + noise(0.05),
                t.y + noise(0.05),
                t.z,
                q.i,
                q.j,
                q.k,
                q.w
            );
        }
        text += "FIX 0\n";
        text
    }
}
