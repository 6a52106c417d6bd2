//! The BA tasks `pose`, `local_ba`, `global_ba` on synthetic scenes with known truth: recovery
//! from perturbed starts with every method that should converge, planted outliers, mono and
//! stereo edges, fixed poses, abort flag, capture/replay determinism.

use nalgebra::Vector6;
use slamopt::problems::ba_synth::{pose_error, SynthBa, SynthBaSpec};
use slamopt::problems::ba_types::{GlobalBaInput, LocalBaInput, PoseInput};
use slamopt::problems::capture::{replay, Capture};
use slamopt::problems::global_ba::GlobalBaTask;
use slamopt::problems::local_ba::LocalBaTask;
use slamopt::problems::pose::PoseTask;
use slamopt::problems::{Task, TaskControl, TaskKind, TaskOutcome, TaskSolverConfig};
use slamopt::solver::{CancelToken, Method, Schedule};

/// The combinations expected to converge on a well-posed BA.
const CONVERGING: [(Method, Schedule); 6] = [
    (Method::GaussNewton, Schedule::G2o),
    (Method::LevenbergMarquardt, Schedule::G2o),
    (Method::Dogleg, Schedule::G2o),
    (Method::LevenbergMarquardt, Schedule::Ceres),
    (Method::Dogleg, Schedule::Ceres),
    (Method::SubspaceDogleg, Schedule::Ceres),
];

fn max_pose_errors(a: &[[f64; 7]], b: &[[f64; 7]]) -> (f64, f64) {
    a.iter().zip(b).fold((0.0f64, 0.0f64), |(r, t), (x, y)| {
        let (er, et) = pose_error(x, y);
        (r.max(er), t.max(et))
    })
}

fn rms_point_error(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>())
        .sum();
    (sum / a.len() as f64).sqrt()
}

fn scene(outlier_fraction: f64, stereo_fraction: f64, seed: u64) -> SynthBa {
    SynthBa::generate(&SynthBaSpec {
        keyframes: 8,
        fixed_keyframes: 2,
        points: 250,
        outlier_fraction,
        stereo_fraction,
        seed,
        ..SynthBaSpec::default()
    })
}

#[test]
fn pose_recovers_truth_and_flags_planted_outliers() {
    for stereo_fraction in [0.0, 0.5] {
        let synth = scene(0.08, stereo_fraction, 3);
        let delta = Vector6::new(0.02, -0.015, 0.01, 0.08, -0.05, 0.06);
        let (input, planted) = synth.pose_input(4, &delta);
        assert!(input.observations.len() > 50);
        assert!(planted.iter().any(|&p| p));
        let truth = synth.truth.keyframes[4];
        for (method, schedule) in CONVERGING {
            let config = TaskSolverConfig::with_method(method, schedule);
            let (out, report) = PoseTask::solve(&input, &config, &TaskControl::default()).unwrap();
            let (er, et) = pose_error(&out.pose, &truth);
            assert!(
                er < 2e-3 && et < 1e-2,
                "{method}/{schedule} stereo {stereo_fraction}: rotation {er}, translation {et}"
            );
            assert_eq!(out.outliers, planted, "{method}/{schedule}");
            assert_eq!(
                out.inliers,
                planted.iter().filter(|&&p| !p).count(),
                "{method}/{schedule}"
            );
            assert_eq!(report.rounds.len(), 4);
            assert_eq!(report.method, method);
            assert_eq!(report.outcome, TaskOutcome::Completed);
            // Round 4 has no kernel and no outliers: its cost is the plain χ²/2 of the inliers.
            assert_eq!(report.rounds[3].active_edges, out.inliers);
        }
    }
}

#[test]
fn pose_early_return_and_small_problem_break() {
    let synth = scene(0.0, 0.0, 5);
    let (mut input, _) = synth.pose_input(2, &Vector6::new(0.01, 0.0, 0.0, 0.02, 0.0, 0.0));
    let full = input.clone();
    input.observations.truncate(2);
    let (out, report) = PoseTask::solve(
        &input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    assert_eq!(out.pose, input.pose);
    assert_eq!(out.inliers, 0);
    assert_eq!(report.outcome, TaskOutcome::TooFewConstraints);
    assert!(report.rounds.is_empty());
    let mut few = full;
    few.observations.truncate(8);
    let (_, report) =
        PoseTask::solve(&few, &TaskSolverConfig::default(), &TaskControl::default()).unwrap();
    assert_eq!(
        report.rounds.len(),
        1,
        "fewer than 10 edges: stop after round 1"
    );
}

fn local_input(synth: &SynthBa) -> LocalBaInput {
    LocalBaInput {
        scene: synth.start.clone(),
        fix_first_keyframe: false,
    }
}

#[test]
fn local_ba_recovers_truth_flags_outliers_and_keeps_fixed_poses() {
    let synth = scene(0.05, 0.3, 11);
    let input = local_input(&synth);
    let (start_r, start_t) = max_pose_errors(&input.scene.keyframes, &synth.truth.keyframes);
    let start_points = rms_point_error(&input.scene.points, &synth.truth.points);
    let truth_start = LocalBaInput {
        scene: synth.truth.clone(),
        fix_first_keyframe: false,
    };
    for (method, schedule) in CONVERGING {
        let config = TaskSolverConfig::with_method(method, schedule);
        let (out, report) = LocalBaTask::solve(&input, &config, &TaskControl::default()).unwrap();
        let (er, et) = max_pose_errors(&out.keyframes, &synth.truth.keyframes);
        let ep = rms_point_error(&out.points, &synth.truth.points);
        assert!(
            er < 3e-3 && et < 2e-2 && ep < 0.06,
            "{method}/{schedule}: rotation {er} (start {start_r}), translation {et} (start {start_t}), points {ep} (start {start_points})"
        );
        // The same optimum as when starting from the truth: the error left is the noise's.
        let (from_truth, _) =
            LocalBaTask::solve(&truth_start, &config, &TaskControl::default()).unwrap();
        let (dr, dt) = max_pose_errors(&out.keyframes, &from_truth.keyframes);
        let dp = rms_point_error(&out.points, &from_truth.points);
        assert!(
            dr < 1e-4 && dt < 1e-3 && dp < 2e-3,
            "{method}/{schedule}: distance to the optimum from the truth: {dr} {dt} {dp}"
        );
        for k in &input.scene.fixed_keyframes {
            assert_eq!(
                out.keyframes[*k], input.scene.keyframes[*k],
                "fixed KF moved"
            );
        }
        assert_eq!(out.outliers, synth.planted_outliers, "{method}/{schedule}");
        let erase: Vec<(usize, usize)> = input
            .scene
            .observations
            .iter()
            .zip(&synth.planted_outliers)
            .filter(|(_, &p)| p)
            .map(|(o, _)| (o.keyframe, o.point))
            .collect();
        assert_eq!(out.erase, erase);
        assert_eq!(report.rounds.len(), 2);
        assert_eq!(report.rounds[0].max_iterations, 5);
        assert_eq!(report.rounds[1].max_iterations, 10);
        assert_eq!(report.outliers, erase.len());
    }
}

#[test]
fn local_ba_fix_first_keyframe_flag_holds_keyframe_zero() {
    let mut synth = scene(0.0, 0.5, 13);
    synth.start.fixed_keyframes = vec![1];
    synth.start.keyframes[0] = synth.truth.keyframes[0];
    let mut input = local_input(&synth);
    input.fix_first_keyframe = true;
    let (out, _) = LocalBaTask::solve(
        &input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    assert_eq!(out.keyframes[0], input.scene.keyframes[0]);
    assert_eq!(out.keyframes[1], input.scene.keyframes[1]);
    input.fix_first_keyframe = false;
    let (out, _) = LocalBaTask::solve(
        &input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    assert_ne!(out.keyframes[0], input.scene.keyframes[0]);
}

#[test]
fn local_ba_abort_flag() {
    let synth = scene(0.05, 0.3, 17);
    let input = local_input(&synth);
    let token = CancelToken::new();
    token.cancel();
    let control = TaskControl {
        cancel: Some(token),
    };
    let (out, report) = LocalBaTask::solve(&input, &TaskSolverConfig::default(), &control).unwrap();
    assert_eq!(out.keyframes, input.scene.keyframes);
    assert_eq!(out.points, input.scene.points);
    assert!(out.erase.is_empty());
    assert_eq!(report.outcome, TaskOutcome::Aborted);
    assert!(report.rounds.is_empty());
}

#[test]
fn global_ba_recovers_truth_mono_and_stereo() {
    for (stereo_fraction, robust) in [(0.0, true), (0.4, false)] {
        let synth = scene(0.0, stereo_fraction, 23);
        let mut start = synth.start.clone();
        // An unobserved point is skipped and returned unchanged.
        start.points.push([1.0, 2.0, 3.0]);
        let input = GlobalBaInput {
            scene: start,
            robust,
            iterations: 20,
        };
        for (method, schedule) in CONVERGING {
            let config = TaskSolverConfig::with_method(method, schedule);
            let (out, report) =
                GlobalBaTask::solve(&input, &config, &TaskControl::default()).unwrap();
            let (er, et) = max_pose_errors(&out.keyframes, &synth.truth.keyframes);
            let n = synth.truth.points.len();
            let ep = rms_point_error(&out.points[..n], &synth.truth.points);
            assert!(
                er < 3e-3 && et < 2e-2 && ep < 0.06,
                "{method}/{schedule} stereo {stereo_fraction}: {er} {et} {ep}"
            );
            let mut truth_start = input.clone();
            truth_start.scene.keyframes = synth.truth.keyframes.clone();
            truth_start.scene.points[..n].copy_from_slice(&synth.truth.points);
            let (from_truth, _) =
                GlobalBaTask::solve(&truth_start, &config, &TaskControl::default()).unwrap();
            let (dr, dt) = max_pose_errors(&out.keyframes, &from_truth.keyframes);
            let dp = rms_point_error(&out.points[..n], &from_truth.points[..n]);
            assert!(
                dr < 1e-4 && dt < 1e-3 && dp < 2e-3,
                "{method}/{schedule}: distance to the optimum from the truth: {dr} {dt} {dp}"
            );
            assert_eq!(out.points[n], [1.0, 2.0, 3.0]);
            assert!(!out.optimized_points[n] && out.optimized_points[..n].iter().all(|&o| o));
            for k in &input.scene.fixed_keyframes {
                assert_eq!(out.keyframes[*k], input.scene.keyframes[*k]);
            }
            assert_eq!(report.rounds.len(), 1);
            assert_eq!(report.rounds[0].max_iterations, 20);
            assert_eq!(report.outliers, 0);
        }
    }
}

#[test]
fn each_task_reads_its_own_configuration() {
    let synth = scene(0.0, 0.3, 29);
    let (pose_input, _): (PoseInput, _) = synth.pose_input(3, &Vector6::zeros());
    let pose_config = TaskSolverConfig::with_method(Method::Dogleg, Schedule::Ceres);
    let local_config = TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
    let global_config = TaskSolverConfig::with_method(Method::SubspaceDogleg, Schedule::Ceres);
    let control = TaskControl::default();
    let (_, r) = PoseTask::solve(&pose_input, &pose_config, &control).unwrap();
    assert_eq!(
        (r.task, r.method, r.schedule),
        (TaskKind::Pose, Method::Dogleg, Schedule::Ceres)
    );
    let (_, r) = LocalBaTask::solve(&local_input(&synth), &local_config, &control).unwrap();
    assert_eq!((r.task, r.method), (TaskKind::LocalBa, Method::GaussNewton));
    let input = GlobalBaInput {
        scene: synth.start.clone(),
        robust: true,
        iterations: 10,
    };
    let (_, r) = GlobalBaTask::solve(&input, &global_config, &control).unwrap();
    assert_eq!(
        (r.task, r.method),
        (TaskKind::GlobalBa, Method::SubspaceDogleg)
    );
    assert_eq!(r.rounds[0].max_iterations, 10);
}

#[test]
fn replaying_a_capture_reproduces_the_final_cost_bit_for_bit() {
    let dir = std::env::temp_dir().join(format!("slamopt-tasks-ba-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let synth = scene(0.05, 0.3, 31);
    let config = TaskSolverConfig::default();
    let control = TaskControl::default();

    let input = local_input(&synth);
    let (output, report, capture) =
        Capture::solve_and_record::<LocalBaTask>(&input, &config, &control).unwrap();
    let path = dir.join("local_ba.json");
    capture.write(&path).unwrap();
    let read = Capture::read(&path).unwrap();
    assert_eq!(read, capture);
    assert_eq!(read.input::<LocalBaTask>().unwrap(), input);
    assert_eq!(read.output::<LocalBaTask>().unwrap(), output);
    let replayed = replay(&read, &read.config).unwrap();
    assert_eq!(replayed.final_cost.to_bits(), report.final_cost.to_bits());
    assert_eq!(
        replayed.initial_cost.to_bits(),
        report.initial_cost.to_bits()
    );
    assert_eq!(replayed.iterations, report.iterations);

    let (pose_input, _) = synth.pose_input(5, &Vector6::new(0.01, 0.0, 0.0, 0.0, 0.03, 0.0));
    let (_, report, capture) =
        Capture::solve_and_record::<PoseTask>(&pose_input, &config, &control).unwrap();
    let path = dir.join("pose.json");
    capture.write(&path).unwrap();
    let replayed = replay(&Capture::read(&path).unwrap(), &config).unwrap();
    assert_eq!(replayed.final_cost.to_bits(), report.final_cost.to_bits());

    let gba = GlobalBaInput {
        scene: synth.start.clone(),
        robust: true,
        iterations: 20,
    };
    let (_, report, capture) =
        Capture::solve_and_record::<GlobalBaTask>(&gba, &config, &control).unwrap();
    let path = dir.join("global_ba.json");
    capture.write(&path).unwrap();
    let replayed = replay(&Capture::read(&path).unwrap(), &config).unwrap();
    assert_eq!(replayed.final_cost.to_bits(), report.final_cost.to_bits());
    assert!(
        read.input::<PoseTask>().is_err(),
        "wrong task must be refused"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_capture_files_name_the_file() {
    let dir = std::env::temp_dir().join(format!("slamopt-bad-capture-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("broken.json");
    std::fs::write(&path, "{\"format\": \"slamopt-capture\", \"version\": 1, ").unwrap();
    let err = Capture::read(&path).unwrap_err();
    assert!(err.is_bad_input());
    assert!(err.to_string().contains("broken.json"), "{err}");
    std::fs::write(&path, "{\"format\": \"other\"}").unwrap();
    let err = Capture::read(&path).unwrap_err().to_string();
    assert!(
        err.contains("broken.json") && err.contains("not a slamopt capture"),
        "{err}"
    );
    std::fs::write(&path, "{\"format\": \"slamopt-capture\", \"version\": 9}").unwrap();
    let err = Capture::read(&path).unwrap_err().to_string();
    assert!(err.contains("version 9"), "{err}");
    let missing = dir.join("missing.json");
    let err = Capture::read(&missing).unwrap_err().to_string();
    assert!(err.contains("missing.json"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn local_ba_erases_observations_behind_the_camera() {
    let synth = scene(0.0, 0.3, 37);
    let mut input = local_input(&synth);
    // Move point 0 behind every camera that sees it: its observations must all be erased,
    // whatever their χ².
    let point = 0;
    input.scene.points[point][2] = -5.0;
    let observing: Vec<(usize, usize)> = input
        .scene
        .observations
        .iter()
        .filter(|o| o.point == point)
        .map(|o| (o.keyframe, o.point))
        .collect();
    assert!(observing.len() >= 2);
    let (out, report) = LocalBaTask::solve(
        &input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    for pair in &observing {
        assert!(
            out.erase.contains(pair),
            "{pair:?} not erased: {:?}",
            out.erase
        );
    }
    assert!(report.final_cost.is_finite());
    // The other points are unaffected by the deactivated edges of point 0.
    let others: Vec<(usize, usize)> = out
        .erase
        .iter()
        .filter(|(_, p)| *p != point)
        .copied()
        .collect();
    assert!(others.len() <= 2, "{others:?}");
}

#[test]
fn replay_of_a_mislabelled_capture_is_a_clear_error() {
    let synth = scene(0.0, 0.0, 43);
    let (pose_input, _) = synth.pose_input(1, &Vector6::zeros());
    let (_, _, mut capture) = Capture::solve_and_record::<PoseTask>(
        &pose_input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .unwrap();
    // Every task replays now; a pose input relabelled as sim3 is a clear content error.
    capture.task = TaskKind::Sim3;
    let err = replay(&capture, &TaskSolverConfig::default()).unwrap_err();
    assert!(err.is_bad_input());
    assert!(
        err.to_string().starts_with("capture of task sim3: input: "),
        "{err}"
    );
}
