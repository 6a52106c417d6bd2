//! The loop tasks `sim3`, `essential_graph` and `rotation_graph` on synthetic problems with
//! known ground truth: drifted keyframe loops closed by one loop edge, and Sim(3) alignments
//! between two keyframes with planted outlier matches.

use nalgebra::Vector3;
use slamopt::geometry::{Sim3, SO3};
use slamopt::problems::capture::{replay, Capture};
use slamopt::problems::pose_graph_tasks::{
    essential_graph_guess_from_rotations, reanchor_points, rotation_graph_to_g2o, to_g2o,
    AnchoredPoint, EssentialGraphTask, PoseGraphInput, RotationGraphTask,
};
use slamopt::problems::posegraph::parse_g2o;
use slamopt::problems::sim3::{Sim3Input, Sim3Maps, Sim3Task};
use slamopt::problems::{Backend, Task, TaskControl, TaskKind, TaskOutcome, TaskSolverConfig};
use slamopt::solver::{Method, Schedule, Termination};

mod support;
use support::loop_graph::loop_scene;
use support::sim3::sim3_scene;

fn centre(s: &Sim3) -> Vector3<f64> {
    -(s.rotation().inverse().rotate(&s.translation())) / s.scale()
}

/// Mean camera-centre error against the truth, metres.
fn centre_error(poses: &[[f64; 8]], truth: &[Sim3]) -> f64 {
    poses
        .iter()
        .zip(truth)
        .map(|(p, t)| (centre(&Sim3::from_storage(p)) - centre(t)).norm())
        .sum::<f64>()
        / truth.len() as f64
}

/// Mean rotation error against the truth, radians.
fn rotation_error(rotations: impl Iterator<Item = SO3>, truth: &[Sim3]) -> f64 {
    rotations
        .zip(truth)
        .map(|(r, t)| (r * t.rotation().inverse()).log().norm())
        .sum::<f64>()
        / truth.len() as f64
}

fn converging_configs() -> Vec<TaskSolverConfig> {
    vec![
        TaskSolverConfig::default(),
        TaskSolverConfig::with_method(Method::Dogleg, Schedule::G2o),
        TaskSolverConfig::with_method(Method::LevenbergMarquardt, Schedule::Ceres),
        TaskSolverConfig::with_method(Method::Dogleg, Schedule::Ceres),
        TaskSolverConfig::with_method(Method::SubspaceDogleg, Schedule::Ceres),
    ]
}

fn describe(config: &TaskSolverConfig) -> String {
    format!("{}/{}", config.method, config.schedule)
}

#[test]
fn essential_graph_closes_a_drifted_monocular_loop_with_every_method() {
    let scene = loop_scene(40, true, 7);
    let before = centre_error(&scene.input.poses, &scene.truth);
    assert!(
        before > 0.5,
        "the scene should drift (mean centre error {before})"
    );
    for maps in [Sim3Maps::G2o, Sim3Maps::Exact] {
        let input = PoseGraphInput {
            sim3_maps: maps,
            ..scene.input.clone()
        };
        for config in converging_configs() {
            let (output, report) =
                EssentialGraphTask::solve(&input, &config, &TaskControl::default()).unwrap();
            let after = centre_error(&output.poses, &scene.truth);
            println!(
                "{maps:?} {}: centre error {before:.4} → {after:.4} m, cost {:.3e} → {:.3e}, {} iterations",
                describe(&config),
                report.initial_cost,
                report.final_cost,
                report.iterations
            );
            assert_eq!(
                report.outcome,
                TaskOutcome::Completed,
                "{}",
                describe(&config)
            );
            assert!(
                after < 0.15 * before,
                "{maps:?} {}: centre error {before} → {after}",
                describe(&config)
            );
            assert_eq!(
                output.poses[0], input.poses[0],
                "the loop keyframe must stay fixed"
            );
            assert!(report.final_cost < 1e-2 * report.initial_cost);
            assert_eq!(report.method, config.method);
            assert_eq!(report.vertices, 40);
            assert_eq!(report.edges, input.edges.len());
            assert!(report.iterations <= 20);
        }
    }
}

#[test]
fn essential_graph_with_numeric_jacobians_matches_the_analytic_solution() {
    let scene = loop_scene(30, true, 11);
    let analytic = TaskSolverConfig::default();
    let numeric = TaskSolverConfig {
        numeric_jacobians: true,
        ..TaskSolverConfig::default()
    };
    let input = PoseGraphInput {
        sim3_maps: Sim3Maps::Exact,
        ..scene.input.clone()
    };
    let (a, _) = EssentialGraphTask::solve(&input, &analytic, &TaskControl::default()).unwrap();
    let (n, report) = EssentialGraphTask::solve(&input, &numeric, &TaskControl::default()).unwrap();
    let before = centre_error(&input.poses, &scene.truth);
    let after = centre_error(&n.poses, &scene.truth);
    assert!(after < 0.15 * before, "numeric: {before} → {after}");
    for (p, q) in a.poses.iter().zip(&n.poses) {
        let d = (Sim3::from_storage(p).inverse() * Sim3::from_storage(q))
            .log()
            .norm();
        assert!(d < 1e-4, "analytic and numeric solutions differ by {d}");
    }
    assert_eq!(report.outcome, TaskOutcome::Completed);
    // ORB-SLAM2's own configuration: g2o's maps and numeric Jacobians.
    let faithful = PoseGraphInput {
        sim3_maps: Sim3Maps::G2o,
        ..scene.input.clone()
    };
    let (g, _) = EssentialGraphTask::solve(&faithful, &numeric, &TaskControl::default()).unwrap();
    let after = centre_error(&g.poses, &scene.truth);
    assert!(
        after < 0.15 * before,
        "numeric with g2o maps: {before} → {after}"
    );
}

#[test]
fn loop_tasks_are_deterministic() {
    let scene = loop_scene(30, true, 13);
    let config = TaskSolverConfig::default();
    let (a, ra) =
        EssentialGraphTask::solve(&scene.input, &config, &TaskControl::default()).unwrap();
    let (b, rb) =
        EssentialGraphTask::solve(&scene.input, &config, &TaskControl::default()).unwrap();
    assert_eq!(a, b);
    assert_eq!(ra.final_cost.to_bits(), rb.final_cost.to_bits());
    let sim3 = sim3_scene(50, 5, 1.2, 13).input;
    let (a, ra) = Sim3Task::solve(&sim3, &config, &TaskControl::default()).unwrap();
    let (b, rb) = Sim3Task::solve(&sim3, &config, &TaskControl::default()).unwrap();
    assert_eq!(a, b);
    assert_eq!(ra.final_cost.to_bits(), rb.final_cost.to_bits());
}

#[test]
fn essential_graph_of_realistic_size_times_every_method() {
    // §3.8: N keyframes, a few edges each (here 2N − 2). With g2o's bundled Sim(3) maps the
    // monocular residuals of nearly aligned keyframes go through the small-angle branch with
    // the coefficient bug (see `geometry`): the cost is distorted there, and Ceres-style LM
    // stalls on it (centre error barely reduced), also with g2o's numeric Jacobians (ORB-SLAM2's
    // own configuration, where g2o's LM stops early too); with the exact maps every method
    // converges to the same solution.
    let scene = loop_scene(300, true, 31);
    let before = centre_error(&scene.input.poses, &scene.truth);
    for (maps, numeric_jacobians) in [
        (Sim3Maps::Exact, false),
        (Sim3Maps::G2o, false),
        (Sim3Maps::G2o, true),
    ] {
        let input = PoseGraphInput {
            sim3_maps: maps,
            ..scene.input.clone()
        };
        for config in converging_configs() {
            let config = TaskSolverConfig {
                numeric_jacobians,
                ..config
            };
            let (output, report) =
                EssentialGraphTask::solve(&input, &config, &TaskControl::default()).unwrap();
            let after = centre_error(&output.poses, &scene.truth);
            println!(
                "essential graph N=300, {} edges, {maps:?} maps, numeric {numeric_jacobians}, {}: {:.1} ms wall, {} iterations ({:?}), cost {:.3e} → {:.3e}, centre error {before:.3} → {after:.3} m",
                report.edges,
                describe(&config),
                report.wall_time_s * 1e3,
                report.iterations,
                report.termination,
                report.initial_cost,
                report.final_cost
            );
            let ceres_lm =
                config.method == Method::LevenbergMarquardt && config.schedule == Schedule::Ceres;
            if maps == Sim3Maps::Exact || !ceres_lm {
                assert!(
                    after < 0.3 * before,
                    "{maps:?} {}: {before} → {after}",
                    describe(&config)
                );
            }
        }
    }
}

#[test]
fn essential_graph_with_fixed_scale_keeps_every_scale_at_one() {
    let scene = loop_scene(36, false, 3);
    let before = centre_error(&scene.input.poses, &scene.truth);
    for config in converging_configs() {
        let (output, report) =
            EssentialGraphTask::solve(&scene.input, &config, &TaskControl::default()).unwrap();
        let after = centre_error(&output.poses, &scene.truth);
        println!(
            "fix_scale {}: centre error {before:.4} → {after:.4} m",
            describe(&config)
        );
        assert!(
            after < 0.15 * before,
            "{}: {before} → {after}",
            describe(&config)
        );
        assert!(
            output.poses.iter().all(|p| p[7] == 1.0),
            "{}",
            describe(&config)
        );
        assert_eq!(output.poses[0], scene.input.poses[0]);
        // The corrected SE(3) pose is [R | t/s] = the Sim(3) itself when s = 1.
        for (s, t) in output.poses.iter().zip(&output.corrected) {
            let difference = s[..7]
                .iter()
                .zip(t)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(difference < 1e-14, "{s:?} vs {t:?}");
        }
        assert_eq!(report.outcome, TaskOutcome::Completed);
    }
}

#[test]
fn essential_graph_gauss_newton_with_fixed_scale_does_not_panic() {
    // §3.5: with the scale locked the σ columns are zero, H is singular and plain
    // Gauss-Newton's Cholesky is expected to fail; whatever happens must be reported.
    let scene = loop_scene(30, false, 5);
    let config = TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
    let (output, report) =
        EssentialGraphTask::solve(&scene.input, &config, &TaskControl::default()).unwrap();
    println!(
        "GN with fix_scale: outcome {:?}, termination {:?}, {} iterations",
        report.outcome, report.termination, report.iterations
    );
    match report.outcome {
        TaskOutcome::SolverFailed => assert_eq!(output.poses, scene.input.poses),
        TaskOutcome::Completed => {
            assert!(output.poses.iter().all(|p| p[7] == 1.0));
            assert!(report.final_cost <= report.initial_cost);
        }
        other => panic!("unexpected outcome {other:?}"),
    }
    // Without the scale lock Gauss-Newton converges.
    let mono = loop_scene(30, true, 5);
    let input = PoseGraphInput {
        sim3_maps: Sim3Maps::Exact,
        ..mono.input.clone()
    };
    let (output, report) =
        EssentialGraphTask::solve(&input, &config, &TaskControl::default()).unwrap();
    assert_eq!(report.outcome, TaskOutcome::Completed);
    let before = centre_error(&input.poses, &mono.truth);
    let after = centre_error(&output.poses, &mono.truth);
    assert!(after < 0.15 * before, "GN mono: {before} → {after}");
}

#[test]
fn rotation_graph_reduces_the_rotation_error_and_seeds_the_essential_graph() {
    let scene = loop_scene(40, true, 21);
    let initial_rotations = scene
        .input
        .poses
        .iter()
        .map(|p| Sim3::from_storage(p).rotation());
    let before = rotation_error(initial_rotations, &scene.truth);
    for config in converging_configs() {
        let (output, report) =
            RotationGraphTask::solve(&scene.input, &config, &TaskControl::default()).unwrap();
        let rotations = output
            .rotations
            .iter()
            .map(|q| slamopt::solver::lie::SO3Manifold::from_storage(q));
        let after = rotation_error(rotations, &scene.truth);
        println!(
            "rotation graph {}: {before:.4} → {after:.4} rad",
            describe(&config)
        );
        assert!(
            after < 0.2 * before,
            "{}: {before} → {after}",
            describe(&config)
        );
        assert_eq!(output.rotations[0][..], scene.input.poses[0][3..7]);
        assert_eq!(report.outcome, TaskOutcome::Completed);
    }
    let (rotations, _) = RotationGraphTask::solve(
        &scene.input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    let guess = essential_graph_guess_from_rotations(&scene.input, &rotations).unwrap();
    // Same camera centres, better rotations.
    let guessed = centre_error(&guess.poses, &scene.truth);
    let initial = centre_error(&scene.input.poses, &scene.truth);
    assert!((guessed - initial).abs() < 1e-9);
    let (output, _) = EssentialGraphTask::solve(
        &guess,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    let after = centre_error(&output.poses, &scene.truth);
    assert!(
        after < 0.15 * initial,
        "seeded essential graph: {initial} → {after}"
    );
}

#[test]
fn map_points_move_with_their_reference_keyframes() {
    let scene = loop_scene(30, true, 9);
    let (output, _) = EssentialGraphTask::solve(
        &scene.input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    // A point 3 m in front of keyframe 20, placed with the drifted pose, ends up near the same
    // point placed with the true pose.
    let r = 20;
    let in_camera = Vector3::new(0.2, -0.1, 3.0);
    let drifted = Sim3::from_storage(&scene.input.poses[r])
        .inverse()
        .transform_point(&in_camera);
    let truth = scene.truth[r].inverse().transform_point(&in_camera);
    let moved = reanchor_points(
        &scene.input,
        &output,
        &[AnchoredPoint {
            reference: r,
            position: [drifted.x, drifted.y, drifted.z],
        }],
    )
    .unwrap();
    let moved = Vector3::from(moved[0]);
    assert!(
        (moved - truth).norm() < 0.2 * (drifted - truth).norm(),
        "{drifted} → {moved}, truth {truth}"
    );
    let err = reanchor_points(
        &scene.input,
        &output,
        &[AnchoredPoint {
            reference: 99,
            position: [0.0; 3],
        }],
    )
    .unwrap_err();
    assert!(err.to_string().contains("points[0].reference"), "{err}");
}

#[test]
fn graph_inputs_export_to_g2o_text() {
    let scene = loop_scene(12, true, 1);
    let text = to_g2o(&scene.input);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 12 + 1 + scene.input.edges.len());
    assert!(lines[0].starts_with("VERTEX_SIM3:QUAT 0 "));
    assert_eq!(lines[0].split_whitespace().count(), 2 + 8);
    assert_eq!(lines[12], "FIX 0");
    let edge: Vec<&str> = lines[13].split_whitespace().collect();
    assert_eq!(edge[0], "EDGE_SIM3:QUAT");
    assert_eq!(edge.len(), 3 + 8 + 28);
    let value: f64 = edge[3].parse().unwrap();
    assert_eq!(value, scene.input.edges[0].measurement[0]);

    // The rotation graph is a standard SE(3) graph that slamopt reads back.
    let graph = parse_g2o(&rotation_graph_to_g2o(&scene.input), "rotation.g2o").unwrap();
    assert_eq!(graph.vertices.len(), 12);
    assert_eq!(graph.edges.len(), scene.input.edges.len());
    assert_eq!(graph.fixed, vec![0]);
    assert!(graph.vertices.iter().all(|v| v.estimate[..3] == [0.0; 3]));
}

#[test]
fn graph_inputs_round_trip_through_json() {
    let scene = loop_scene(8, true, 2);
    let json = serde_json::to_string(&scene.input).unwrap();
    let back: PoseGraphInput = serde_json::from_str(&json).unwrap();
    assert_eq!(back, scene.input);
    assert!(json.contains("\"spanning-tree\"") && json.contains("\"loop\""));
    let err =
        serde_json::from_str::<PoseGraphInput>(&json.replace("\"fixed\"", "\"fixd\"")).unwrap_err();
    assert!(err.to_string().contains("fixd"), "{err}");
}

fn sim3_distance(a: &Sim3, b: &Sim3) -> f64 {
    (a.inverse() * *b).log().norm()
}

#[test]
fn sim3_recovers_a_scaled_alignment_and_rejects_planted_outliers() {
    let scene = sim3_scene(80, 12, 1.35, 17);
    let start = Sim3::from_storage(&scene.input.s12);
    for config in converging_configs() {
        let (output, report) =
            Sim3Task::solve(&scene.input, &config, &TaskControl::default()).unwrap();
        let result = Sim3::from_storage(&output.s12);
        let error = sim3_distance(&result, &scene.truth);
        println!(
            "sim3 {}: distance to truth {:.2e} → {error:.2e}, scale {:.5} (true 1.35), {} inliers, rounds {:?}",
            describe(&config),
            sim3_distance(&start, &scene.truth),
            result.scale(),
            output.n_inliers,
            report.rounds.iter().map(|r| r.max_iterations).collect::<Vec<_>>()
        );
        assert!(error < 5e-3, "{}: {error}", describe(&config));
        assert!((result.scale() - 1.35).abs() < 5e-3);
        for (k, (&inlier, &outlier)) in output.inliers.iter().zip(&scene.outliers).enumerate() {
            if outlier {
                assert!(!inlier, "{}: planted outlier {k} kept", describe(&config));
            }
        }
        assert!(
            output.n_inliers >= 80 - 12 - 4,
            "{} inliers",
            output.n_inliers
        );
        assert_eq!(
            output.n_inliers,
            output.inliers.iter().filter(|b| **b).count()
        );
        // Outliers were removed, so the second round had 10 iterations.
        assert_eq!(report.rounds.len(), 2);
        assert_eq!(report.rounds[0].max_iterations, 5);
        assert_eq!(report.rounds[1].max_iterations, 10);
        assert_eq!(report.edges, 160);
        assert_eq!(report.inliers, 2 * output.n_inliers);
        assert_eq!(report.method, config.method);
    }
}

#[test]
fn sim3_with_fixed_scale_keeps_the_scale_and_runs_five_more_iterations_without_outliers() {
    let scene = sim3_scene(60, 0, 1.0, 4);
    for numeric_jacobians in [false, true] {
        let config = TaskSolverConfig {
            numeric_jacobians,
            ..TaskSolverConfig::default()
        };
        let (output, report) =
            Sim3Task::solve(&scene.input, &config, &TaskControl::default()).unwrap();
        let result = Sim3::from_storage(&output.s12);
        assert_eq!(result.scale(), 1.0, "numeric={numeric_jacobians}");
        assert!(sim3_distance(&result, &scene.truth) < 5e-3);
        assert!(output.n_inliers >= 57, "{}", output.n_inliers);
        if output.n_inliers == 60 && report.rounds.len() == 2 {
            // No pair removed after the first round: the second round has 5 iterations.
            assert_eq!(report.rounds[1].max_iterations, 5);
        }
    }
}

#[test]
fn sim3_honours_configured_iterations() {
    let scene = sim3_scene(40, 5, 1.2, 8);
    let config = TaskSolverConfig {
        iterations: Some(vec![3, 7, 2]),
        ..TaskSolverConfig::default()
    };
    let (_, report) = Sim3Task::solve(&scene.input, &config, &TaskControl::default()).unwrap();
    assert_eq!(report.rounds[0].max_iterations, 3);
    assert_eq!(report.rounds[1].max_iterations, 7);
}

#[test]
fn sim3_returns_zero_with_fewer_than_ten_correspondences() {
    // Only 8 matches: ORB-SLAM2 optimises once, then gives up.
    let few = sim3_scene(8, 0, 1.3, 5);
    let (output, report) = Sim3Task::solve(
        &few.input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    assert_eq!(output.n_inliers, 0);
    assert!(output.inliers.iter().all(|b| !b));
    assert_eq!(output.s12, few.input.s12, "S12 is left unchanged");
    assert_eq!(report.outcome, TaskOutcome::TooFewConstraints);
    assert_eq!(report.rounds.len(), 1);

    // 30 matches of which 24 are outliers: fewer than 10 survive the first round.
    let noisy = sim3_scene(30, 24, 1.3, 6);
    let (output, report) = Sim3Task::solve(
        &noisy.input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    assert_eq!(output.n_inliers, 0);
    assert_eq!(report.outcome, TaskOutcome::TooFewConstraints);
    assert_eq!(output.s12, noisy.input.s12);
}

#[test]
fn sim3_input_round_trips_through_json_with_default_threshold() {
    let scene = sim3_scene(10, 0, 1.1, 3);
    let json = serde_json::to_string(&scene.input).unwrap();
    let back: Sim3Input = serde_json::from_str(&json).unwrap();
    assert_eq!(back, scene.input);
    let mut value: serde_json::Value = serde_json::from_str(&json).unwrap();
    let object = value.as_object_mut().unwrap();
    object.remove("th2");
    object.remove("sim3_maps");
    let back: Sim3Input = serde_json::from_value(value).unwrap();
    assert_eq!(back.th2, 10.0);
    assert_eq!(back.sim3_maps, Sim3Maps::G2o);
}

#[test]
fn each_loop_task_reads_its_own_method() {
    let graph = loop_scene(10, true, 1).input;
    let sim3 = sim3_scene(20, 0, 1.1, 1).input;
    let dl = TaskSolverConfig::with_method(Method::Dogleg, Schedule::G2o);
    let sdl = TaskSolverConfig::with_method(Method::SubspaceDogleg, Schedule::Ceres);
    let gn = TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
    let control = TaskControl::default();
    assert_eq!(
        Sim3Task::solve(&sim3, &gn, &control).unwrap().1.method,
        Method::GaussNewton
    );
    assert_eq!(
        EssentialGraphTask::solve(&graph, &dl, &control)
            .unwrap()
            .1
            .method,
        Method::Dogleg
    );
    assert_eq!(
        RotationGraphTask::solve(&graph, &sdl, &control)
            .unwrap()
            .1
            .method,
        Method::SubspaceDogleg
    );
    let bad = TaskSolverConfig::with_method(Method::SubspaceDogleg, Schedule::G2o);
    let err = EssentialGraphTask::solve(&graph, &bad, &control).unwrap_err();
    assert!(err.to_string().contains("essential_graph.method"), "{err}");
}

#[test]
fn sim3_gauss_newton_with_fixed_scale_reports_instead_of_panicking() {
    // The σ column is zero with the scale locked: the 7×7 normal matrix is singular and
    // Gauss-Newton's Cholesky fails; LM's damping copes.
    let scene = sim3_scene(40, 0, 1.0, 12);
    let gn = TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
    let (output, report) = Sim3Task::solve(&scene.input, &gn, &TaskControl::default()).unwrap();
    println!(
        "sim3 GN fix_scale: outcome {:?}, termination {:?}, {} inliers",
        report.outcome, report.termination, output.n_inliers
    );
    match report.outcome {
        TaskOutcome::SolverFailed => assert_eq!(output.s12, scene.input.s12),
        TaskOutcome::Completed => assert_eq!(Sim3::from_storage(&output.s12).scale(), 1.0),
        other => panic!("unexpected outcome {other:?}"),
    }
    let exact = Sim3Input {
        sim3_maps: Sim3Maps::Exact,
        ..scene.input.clone()
    };
    let (output, report) = Sim3Task::solve(
        &exact,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    assert_eq!(report.outcome, TaskOutcome::Completed);
    // 40 matches with octave noise up to 3.6 px: the minimum itself is ≈ 1e-2 from the truth.
    assert!(sim3_distance(&Sim3::from_storage(&output.s12), &scene.truth) < 3e-2);
    assert_eq!(Sim3::from_storage(&output.s12).scale(), 1.0);
    assert_eq!(output.n_inliers, 40);
}

#[test]
fn the_fixed_keyframe_comes_back_bit_for_bit_even_when_not_normalised() {
    let mut scene = loop_scene(20, true, 19);
    let control = TaskControl::default();
    let config = TaskSolverConfig::default();
    let (normalised, _) = EssentialGraphTask::solve(&scene.input, &config, &control).unwrap();
    // A quaternion stored with norm 2 (as a file might hold it) is the same rotation.
    for v in &mut scene.input.poses[0][3..7] {
        *v *= 2.0;
    }
    let (output, _) = EssentialGraphTask::solve(&scene.input, &config, &control).unwrap();
    assert_eq!(output.poses[0], scene.input.poses[0]);
    for (a, b) in output.poses.iter().zip(&normalised.poses).skip(1) {
        let d = (Sim3::from_storage(a).inverse() * Sim3::from_storage(b))
            .log()
            .norm();
        assert!(d < 1e-9, "same problem, different solution ({d})");
    }
    let (rotations, _) = RotationGraphTask::solve(&scene.input, &config, &control).unwrap();
    assert_eq!(rotations.rotations[0][..], scene.input.poses[0][3..7]);
}

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-tasks-graph-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

#[test]
fn captured_loop_tasks_replay_bit_for_bit() {
    let graph = loop_scene(25, true, 23).input;
    let sim3 = sim3_scene(40, 4, 1.2, 23).input;
    let config = TaskSolverConfig::default();
    let control = TaskControl::default();
    let captures = [
        Capture::solve_and_record::<EssentialGraphTask>(&graph, &config, &control)
            .unwrap()
            .2,
        Capture::solve_and_record::<RotationGraphTask>(&graph, &config, &control)
            .unwrap()
            .2,
        Capture::solve_and_record::<Sim3Task>(&sim3, &config, &control)
            .unwrap()
            .2,
    ];
    for capture in captures {
        let text = capture.to_json().unwrap();
        let back = Capture::from_json(&text, "capture.json").unwrap();
        let report = replay(&back, &back.config).unwrap();
        assert_eq!(
            report.final_cost.to_bits(),
            capture.report.final_cost.to_bits(),
            "{}",
            capture.task
        );
        assert_eq!(report.iterations, capture.report.iterations);
    }
}

#[test]
fn replay_exports_graph_captures_to_g2o_and_runs_all_methods() {
    let graph = loop_scene(15, true, 29).input;
    let control = TaskControl::default();
    let (_, _, capture) = Capture::solve_and_record::<EssentialGraphTask>(
        &graph,
        &TaskSolverConfig::default(),
        &control,
    )
    .unwrap();
    let path = scratch("essential.json");
    capture.write(&path).unwrap();
    let out_path = scratch("essential.g2o");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args([
            "replay",
            path.to_str().unwrap(),
            "--export-g2o",
            out_path.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read_to_string(&out_path).unwrap(), to_g2o(&graph));

    let out = std::process::Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(["replay", path.to_str().unwrap(), "--all-methods", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rows.len(), 7);

    // A Sim3 capture has no graph to export: exit status 2 with a message.
    let (_, _, sim3) = Capture::solve_and_record::<Sim3Task>(
        &sim3_scene(20, 0, 1.1, 2).input,
        &TaskSolverConfig::default(),
        &control,
    )
    .unwrap();
    let sim3_path = scratch("sim3.json");
    sim3.write(&sim3_path).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args([
            "replay",
            sim3_path.to_str().unwrap(),
            "--export-g2o",
            out_path.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--export-g2o needs"));
}

/// One `TaskConfigs` with six different method/schedule pairs: each of the six tasks, handed
/// its own entry, reports the method and schedule of that entry and no other.
#[test]
fn all_six_tasks_read_their_own_entry_of_one_task_configs() {
    use slamopt::problems::ba_synth::{SynthBa, SynthBaSpec};
    use slamopt::problems::ba_types::{GlobalBaInput, LocalBaInput};
    use slamopt::problems::global_ba::GlobalBaTask;
    use slamopt::problems::local_ba::LocalBaTask;
    use slamopt::problems::pose::PoseTask;
    use slamopt::problems::{TaskConfigs, TaskKind, TaskReport};

    let configs: TaskConfigs = serde_json::from_str(
        r#"{"pose": {"method": "gn", "schedule": "g2o"},
            "local_ba": {"method": "lm", "schedule": "ceres"},
            "global_ba": {"method": "dl", "schedule": "g2o"},
            "sim3": {"method": "dl", "schedule": "ceres"},
            "essential_graph": {"method": "sdl", "schedule": "ceres"},
            "rotation_graph": {"method": "gn", "schedule": "ceres"}}"#,
    )
    .unwrap();
    configs.validate().unwrap();
    let synth = SynthBa::generate(&SynthBaSpec {
        keyframes: 6,
        fixed_keyframes: 1,
        points: 150,
        seed: 5,
        ..SynthBaSpec::default()
    });
    let control = TaskControl::default();
    let graph = loop_scene(10, true, 2).input;
    let sim3 = sim3_scene(20, 0, 1.1, 2).input;
    let (pose_input, _) = synth.pose_input(2, &nalgebra::Vector6::zeros());
    let local = LocalBaInput {
        scene: synth.start.clone(),
        fix_first_keyframe: true,
    };
    let global = GlobalBaInput {
        scene: synth.start.clone(),
        robust: true,
        iterations: 10,
    };
    let reports: Vec<TaskReport> = vec![
        PoseTask::solve(&pose_input, configs.get(TaskKind::Pose), &control)
            .unwrap()
            .1,
        LocalBaTask::solve(&local, configs.get(TaskKind::LocalBa), &control)
            .unwrap()
            .1,
        GlobalBaTask::solve(&global, configs.get(TaskKind::GlobalBa), &control)
            .unwrap()
            .1,
        Sim3Task::solve(&sim3, configs.get(TaskKind::Sim3), &control)
            .unwrap()
            .1,
        EssentialGraphTask::solve(&graph, configs.get(TaskKind::EssentialGraph), &control)
            .unwrap()
            .1,
        RotationGraphTask::solve(&graph, configs.get(TaskKind::RotationGraph), &control)
            .unwrap()
            .1,
    ];
    let expected = [
        (TaskKind::Pose, Method::GaussNewton, Schedule::G2o),
        (
            TaskKind::LocalBa,
            Method::LevenbergMarquardt,
            Schedule::Ceres,
        ),
        (TaskKind::GlobalBa, Method::Dogleg, Schedule::G2o),
        (TaskKind::Sim3, Method::Dogleg, Schedule::Ceres),
        (
            TaskKind::EssentialGraph,
            Method::SubspaceDogleg,
            Schedule::Ceres,
        ),
        (
            TaskKind::RotationGraph,
            Method::GaussNewton,
            Schedule::Ceres,
        ),
    ];
    for (report, (task, method, schedule)) in reports.iter().zip(expected) {
        assert_eq!(
            (report.task, report.method, report.schedule),
            (task, method, schedule)
        );
        assert!(report.iterations > 0, "{task}: no iteration ran");
    }
}

/// The fixed-scale `sim3` task with the native engine's Ceres schedules: the σ column of every
/// Jacobian is zero, so H has a zero row and column that only the damping fills. Each round
/// must converge (function tolerance) in a few iterations, at the cost real Ceres reaches on
/// the same input (104.137 in 9 iterations, `tests/ceres_backend.rs`); before the dense
/// Cholesky stopped applying its rank floor to damped systems, LM stalled at 104.343 after 200
/// iterations and dogleg failed.
#[test]
fn fixed_scale_sim3_converges_with_every_ceres_method() {
    let mut costs = Vec::new();
    for method in [
        Method::LevenbergMarquardt,
        Method::Dogleg,
        Method::SubspaceDogleg,
    ] {
        let input = sim3_scene(60, 4, 1.0, 3).input;
        let config = TaskSolverConfig {
            backend: Backend::Native,
            iterations: Some(vec![200; TaskKind::Sim3.default_iterations().len()]),
            function_tolerance: Some(1e-14),
            gradient_tolerance: Some(1e-14),
            parameter_tolerance: Some(1e-14),
            ..TaskSolverConfig::with_method(method, Schedule::Ceres)
        };
        let (output, report) =
            Sim3Task::solve(&input, &config, &TaskControl::default()).expect("solves");
        for round in &report.rounds {
            assert_eq!(
                round.termination,
                Termination::FunctionTolerance,
                "{method}: {report:?}"
            );
            assert!(
                round.iterations <= 20,
                "{method}: {} iterations",
                round.iterations
            );
        }
        assert_eq!(Sim3::from_storage(&output.s12).scale(), 1.0);
        assert!(
            (report.final_cost - 104.1368).abs() < 1e-3,
            "{method}: {}",
            report.final_cost
        );
        costs.push(report.final_cost);
    }
    assert!(costs
        .iter()
        .all(|c| (c - costs[0]).abs() <= 1e-9 * costs[0]));
}
