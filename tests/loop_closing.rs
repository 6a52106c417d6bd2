//! Loop closing end to end (issue 9's "must show"): on the synthetic `loop-room` (monocular,
//! RGB-D, stereo) the loop is detected and closed (`sim3`, `essential_graph` and `global_ba`
//! calls in the log) and the APE is lower than with loop closing off; each loop task honours
//! its own method, and Gauss-Newton on the RGB-D essential graph is a reported failure of that
//! call while the run goes on; two runs with loop closing on give byte-identical trajectories;
//! no loop is closed on TUM fr1_rpy (200 frames) nor on the EuRoC V1_01 excerpt; on the real
//! 7-Scenes excerpt in RGB-D the revisit departures close loops at revisits.
//!
//! The scene is rendered once per test binary under cargo's per-target temp folder; each
//! configuration runs once per binary and is shared by the tests that need it.

mod support;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use slamopt::dataset::{open_sequence, open_sequence_as, DatasetKind, Sensor, Sequence};
use slamopt::eval::{self, Alignment, EvalOptions, TrajectoryFormat};
use slamopt::experiment::loop_report::closed_loop_truths;
use slamopt::problems::task::{TaskKind, TaskOutcome, TaskSolverConfig};
use slamopt::slam::loop_closing::{LoopEvent, LoopOutcome};
use slamopt::slam::loop_detection::{LoopDetectionOptions, LoopKeyframeChoice};
use slamopt::slam::system::{
    eval_trajectory, run_sequence, ExecutionMode, ProgressEvent, RunOutputs, SystemConfig,
};
use slamopt::solver::{CancelToken, Method, Schedule};

/// Frames of `loop-room`: the loop is back at its start at frame 600; the rest revisits the
/// start so that enough keyframes see the loop side for the consistency check.
const LOOP_ROOM_FRAMES: usize = 760;

fn loop_room() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("loop-closing-loop-room-{LOOP_ROOM_FRAMES}"));
        let marker = dir.join("rendered.ok");
        if !marker.exists() {
            let _ = std::fs::remove_dir_all(&dir);
            let options = SynthOptions {
                scene: SceneKind::LoopRoom,
                frames: Some(LOOP_ROOM_FRAMES),
                ..SynthOptions::default()
            };
            synth::generate(&options, &dir).expect("loop-room renders");
            std::fs::write(&marker, b"ok").expect("marker written");
        }
        dir
    })
}

/// A finished run with the loop events seen in the progress stream.
struct Run {
    outputs: RunOutputs,
    streamed_loops: Vec<LoopEvent>,
    ape_rmse: f64,
}

fn alignment_for(sensor: Sensor) -> Alignment {
    if sensor == Sensor::Monocular {
        Alignment::Sim3
    } else {
        Alignment::Se3
    }
}

fn run(sequence: &Sequence, groundtruth: &Path, config: &SystemConfig) -> Run {
    let mut streamed_loops = Vec::new();
    let outputs = run_sequence(
        sequence,
        &sequence.settings_for(config.sensor),
        support::slam::vocabulary_for(&sequence.root),
        config,
        &mut |event| {
            if let ProgressEvent::Loop(event) = event {
                streamed_loops.push(event.clone());
            }
        },
        &CancelToken::new(),
    )
    .expect("the run completes");
    let reference =
        eval::read_trajectory(groundtruth, TrajectoryFormat::Tum).expect("ground truth reads");
    let estimate = eval_trajectory("slam", &outputs.trajectory);
    let options = EvalOptions {
        alignment: alignment_for(config.sensor),
        ..EvalOptions::default()
    };
    let ape_rmse = eval::ape(&reference, &estimate, &options)
        .expect("APE computes")
        .stats
        .rmse;
    Run {
        outputs,
        streamed_loops,
        ape_rmse,
    }
}

fn describe(name: &str, run: &Run) {
    let outputs = &run.outputs;
    let closed: Vec<&LoopEvent> = outputs
        .loops
        .iter()
        .filter(|e| e.outcome == LoopOutcome::Closed)
        .collect();
    let rejected = outputs
        .loops
        .iter()
        .filter(|e| e.outcome == LoopOutcome::Rejected)
        .count();
    let candidates: usize = outputs.loops.iter().map(|e| e.candidates).sum();
    let mut calls: BTreeMap<&str, usize> = BTreeMap::new();
    for call in &outputs.task_calls {
        *calls.entry(call.report.task.key()).or_insert(0) += 1;
    }
    eprintln!(
        "{name}: {} frames, {} keyframes, APE rmse {:.4} m, loop events {}, candidates {candidates}, \
         rejected {rejected}, closed {}, loop {:.0} ms, calls {calls:?}, failures {:?}",
        outputs.frames.len(),
        outputs.map.keyframes,
        run.ape_rmse,
        outputs.loops.len(),
        closed.len(),
        outputs.loop_ms_total,
        outputs.failures
    );
    for event in outputs
        .loops
        .iter()
        .filter(|e| e.outcome != LoopOutcome::NoCandidates)
    {
        eprintln!(
            "  kf {} frame {}: {:?} candidates {} consistent {} attempts {} loop kf {:?} inliers {} \
             matched {} correction {:.4} m {:.3} deg scale {:.4} fused {} graph edges {} ms {:?} \
             outcomes {:?} failures {:?} reason {:?}",
            event.keyframe,
            event.frame_index,
            event.outcome,
            event.candidates,
            event.consistent,
            event.verified_attempts,
            event.loop_keyframe,
            event.inliers,
            event.matched_points,
            event.correction_translation,
            event.correction_rotation_deg,
            event.correction_scale,
            event.fused_points,
            event.essential_graph_edges,
            event.task_ms,
            event.task_outcomes,
            event.failures,
            event.reason
        );
    }
}

/// A run computed once and shared by the tests that need it.
type SharedRun = Arc<OnceLock<Arc<Run>>>;

/// Each configuration of `loop-room` runs once per test binary.
fn loop_room_run(key: &str, config: SystemConfig) -> Arc<Run> {
    static RUNS: OnceLock<Mutex<BTreeMap<String, SharedRun>>> = OnceLock::new();
    let cell = {
        let mut runs = RUNS
            .get_or_init(|| Mutex::new(BTreeMap::new()))
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        Arc::clone(runs.entry(key.to_string()).or_default())
    };
    Arc::clone(cell.get_or_init(|| {
        let dir = loop_room();
        // The stereo pair is the EuRoC layout (`mav0/`) of the same rendering.
        let sequence = if config.sensor == Sensor::Stereo {
            open_sequence_as(dir, Some(DatasetKind::Euroc), None)
        } else {
            open_sequence(dir, None)
        }
        .expect("loop-room opens");
        let run = Arc::new(run(&sequence, &dir.join("groundtruth.txt"), &config));
        describe(&format!("loop-room {key}"), &run);
        run
    }))
}

fn config(sensor: Sensor, loop_closing: bool) -> SystemConfig {
    SystemConfig {
        loop_closing,
        ..SystemConfig::new(sensor)
    }
}

fn calls_of(outputs: &RunOutputs, task: TaskKind) -> usize {
    outputs
        .task_calls
        .iter()
        .filter(|c| c.report.task == task)
        .count()
}

fn assert_loop_closed_and_ape_lower(sensor: Sensor) {
    let name = sensor.to_string();
    let on = loop_room_run(&format!("{name} on"), config(sensor, true));
    let off = loop_room_run(&format!("{name} off"), config(sensor, false));
    eprintln!(
        "loop-room {name}: APE rmse {:.4} m with loop closing, {:.4} m without",
        on.ape_rmse, off.ape_rmse
    );
    assert!(on.outputs.loops_closed() >= 1, "{name}: a loop is closed");
    for task in [TaskKind::Sim3, TaskKind::EssentialGraph, TaskKind::GlobalBa] {
        assert!(
            calls_of(&on.outputs, task) >= 1,
            "{name}: {task:?} was called"
        );
    }
    assert_eq!(
        calls_of(&off.outputs, TaskKind::Sim3) + calls_of(&off.outputs, TaskKind::EssentialGraph),
        0,
        "{name}: no loop task without loop closing"
    );
    assert!(off.outputs.loops.is_empty());
    assert_eq!(
        on.streamed_loops, on.outputs.loops,
        "{name}: every loop event is in the progress stream"
    );
    assert!(
        on.ape_rmse < off.ape_rmse,
        "{name}: APE {:.4} with loop closing vs {:.4} without",
        on.ape_rmse,
        off.ape_rmse
    );
}

#[test]
fn monocular_loop_room_closes_the_loop_and_lowers_the_ape() {
    assert_loop_closed_and_ape_lower(Sensor::Monocular);
}

#[test]
fn rgbd_loop_room_closes_the_loop_and_lowers_the_ape() {
    assert_loop_closed_and_ape_lower(Sensor::RgbD);
}

#[test]
fn stereo_loop_room_closes_the_loop_and_lowers_the_ape() {
    assert_loop_closed_and_ape_lower(Sensor::Stereo);
}

#[test]
fn two_runs_with_loop_closing_give_byte_identical_trajectories() {
    let first = loop_room_run("rgbd on", config(Sensor::RgbD, true));
    let second = loop_room_run("rgbd on (repeat)", config(Sensor::RgbD, true));
    assert!(first.outputs.loops_closed() >= 1, "a loop is closed");
    assert_eq!(
        first.outputs.trajectory_tum(),
        second.outputs.trajectory_tum()
    );
    assert_eq!(
        first.outputs.keyframe_trajectory_tum(),
        second.outputs.keyframe_trajectory_tum()
    );
    assert_eq!(first.outputs.loops.len(), second.outputs.loops.len());
}

/// One RGB-D run shows both: `sim3` = dogleg, `essential_graph` = Gauss-Newton and
/// `global_ba` = subspace dogleg appear in the log, and Gauss-Newton on the fixed-scale graph
/// (singular in every σ direction) is a failed call reported in the loop event.
#[test]
fn each_loop_task_honours_its_method_and_gauss_newton_on_rgbd_is_a_reported_failure() {
    let mut config = config(Sensor::RgbD, true);
    *config.tasks.get_mut(TaskKind::Sim3) =
        TaskSolverConfig::with_method(Method::Dogleg, Schedule::G2o);
    *config.tasks.get_mut(TaskKind::EssentialGraph) =
        TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
    *config.tasks.get_mut(TaskKind::GlobalBa) =
        TaskSolverConfig::with_method(Method::SubspaceDogleg, Schedule::Ceres);
    let run = loop_room_run("rgbd sim3=dl essential_graph=gn global_ba=sdl", config);
    let outputs = &run.outputs;
    assert!(outputs.loops_closed() >= 1, "a loop is closed");
    let expected = [
        (TaskKind::Sim3, Method::Dogleg, Schedule::G2o),
        (TaskKind::EssentialGraph, Method::GaussNewton, Schedule::G2o),
        (TaskKind::GlobalBa, Method::SubspaceDogleg, Schedule::Ceres),
    ];
    for (task, method, schedule) in expected {
        let calls: Vec<_> = outputs
            .task_calls
            .iter()
            .filter(|c| c.report.task == task)
            .collect();
        assert!(!calls.is_empty(), "{task:?} was called");
        // Global BA also runs at a monocular initialisation only; RGB-D calls are all loops.
        for call in calls {
            assert_eq!(
                (call.report.method, call.report.schedule),
                (method, schedule),
                "{task:?}"
            );
        }
    }
    let closed: Vec<&LoopEvent> = outputs
        .loops
        .iter()
        .filter(|e| e.outcome == LoopOutcome::Closed)
        .collect();
    for event in &closed {
        assert_eq!(
            event.task_outcomes.get("essential_graph"),
            Some(&TaskOutcome::SolverFailed),
            "Gauss-Newton fails on the singular fixed-scale graph"
        );
        assert!(
            event.failures.iter().any(|f| f.contains("essential_graph")),
            "{:?}",
            event.failures
        );
    }
    assert!(
        outputs.failures.is_empty(),
        "the run goes on: {:?}",
        outputs.failures
    );
    assert_eq!(outputs.frames.len(), LOOP_ROOM_FRAMES);
}

/// Concurrent mode: loop closing on its own thread, the global BA on another.
#[test]
fn concurrent_mode_closes_the_loop_with_the_global_ba_on_its_own_thread() {
    let config = SystemConfig {
        mode: ExecutionMode::Concurrent,
        ..config(Sensor::RgbD, true)
    };
    let run = loop_room_run("rgbd concurrent", config);
    assert!(
        run.outputs.failures.is_empty(),
        "{:?}",
        run.outputs.failures
    );
    assert!(run.outputs.loops_closed() >= 1, "a loop is closed");
    assert!(calls_of(&run.outputs, TaskKind::GlobalBa) >= 1);
    let sequences: Vec<usize> = run.outputs.task_calls.iter().map(|c| c.sequence).collect();
    assert_eq!(
        sequences,
        (0..run.outputs.task_calls.len()).collect::<Vec<_>>(),
        "the global BA's call joins the log in order"
    );
}

fn assert_no_loop_closed(name: &str, sequence: &Sequence, groundtruth: &Path, sensor: Sensor) {
    let run = run(sequence, groundtruth, &config(sensor, true));
    describe(name, &run);
    let outputs = &run.outputs;
    let considered: usize = outputs.loops.iter().map(|e| e.candidates).sum();
    let rejected = outputs
        .loops
        .iter()
        .filter(|e| e.outcome == LoopOutcome::Rejected)
        .count();
    eprintln!(
        "{name}: {} keyframes checked, {considered} candidates considered, {rejected} keyframes \
         with candidates rejected, {} loops closed",
        outputs.loops.len(),
        outputs.loops_closed()
    );
    assert!(!outputs.loops.is_empty(), "loop closing ran");
    assert_eq!(outputs.loops_closed(), 0, "no false loop");
    assert_eq!(calls_of(outputs, TaskKind::EssentialGraph), 0);
}

#[test]
fn no_loop_is_closed_on_tum_fr1_rpy() {
    let Some(dir) = support::shared_data("tum/rgbd_dataset_freiburg1_rpy") else {
        return;
    };
    let sequence = open_sequence(&dir, None).expect("fr1_rpy opens");
    assert_no_loop_closed(
        "fr1_rpy rgbd",
        &sequence,
        &dir.join("groundtruth.txt"),
        Sensor::RgbD,
    );
}

#[test]
fn no_loop_is_closed_on_euroc_v101_micro() {
    let Some(dir) = support::shared_data("euroc/V1_01_easy_micro") else {
        return;
    };
    let sequence = open_sequence_as(&dir, Some(DatasetKind::Euroc), None).expect("EuRoC opens");
    assert_no_loop_closed(
        "V1_01 micro stereo",
        &sequence,
        &dir.join("V101_GT_left_cam.tum"),
        Sensor::Stereo,
    );
}

/// The real 7-Scenes excerpt in RGB-D. ORB-SLAM2's rules close no loop there (as real
/// ORB-SLAM3 on the same frames: tracking has tied every revisit to the old map, so the old
/// keyframes are connected); with the departures `revisit_after_s` and `loop_keyframe:
/// nearest` loops close at revisits (no false loop: each pair within 0.5 m and 30° by the
/// ground truth, where the best BoW candidates of this scene that are not revisits lie
/// 0.7–1.7 m away), every frame stays tracked, the loop tasks run, and the APE of the frames
/// and of the keyframes is not higher than without loops.
#[test]
fn seven_scenes_rgbd_closes_loops_at_revisits_with_the_revisit_departures() {
    let Some(dir) = support::shared_data("7scenes/kinect_office_600") else {
        return;
    };
    let sequence = open_sequence(&dir, None).expect("7-Scenes opens");
    let groundtruth = dir.join("groundtruth.txt");
    let faithful = run(&sequence, &groundtruth, &config(Sensor::RgbD, true));
    describe("7-Scenes rgbd, ORB-SLAM2's loop detection", &faithful);
    let mut departures = config(Sensor::RgbD, true);
    departures.loop_detection = LoopDetectionOptions {
        revisit_after_s: Some(5.0),
        loop_keyframe: LoopKeyframeChoice::Nearest,
        ..LoopDetectionOptions::default()
    };
    let revisits = run(&sequence, &groundtruth, &departures);
    describe("7-Scenes rgbd, revisit_after_s 5 + nearest", &revisits);

    let frames = sequence.frames.len();
    assert_eq!(
        faithful.outputs.trajectory.len(),
        frames,
        "every frame tracked"
    );
    assert_eq!(
        revisits.outputs.trajectory.len(),
        frames,
        "every frame tracked"
    );
    assert_eq!(
        faithful.outputs.loops_closed(),
        0,
        "ORB-SLAM2's rules close none"
    );
    assert!(revisits.outputs.loops_closed() >= 1);
    for task in [TaskKind::Sim3, TaskKind::EssentialGraph, TaskKind::GlobalBa] {
        assert!(
            calls_of(&revisits.outputs, task) >= 1,
            "{task:?} was called"
        );
    }

    let poses = sequence
        .ground_truth_camera_poses()
        .expect("ground truth reads")
        .expect("ground truth");
    let judged = closed_loop_truths(&revisits.outputs.loops, &poses, 0.02, 0.5, 30.0);
    for loop_truth in &judged {
        eprintln!(
            "  loop kf {} -> {} at frame {}: {:.3} m, {:.1} deg by the ground truth",
            loop_truth.keyframe,
            loop_truth.loop_keyframe,
            loop_truth.frame_index,
            loop_truth.distance,
            loop_truth.angle_deg
        );
    }
    assert_eq!(
        judged.len(),
        revisits.outputs.loops_closed(),
        "every loop judged"
    );
    assert!(
        judged.iter().all(|t| t.true_revisit),
        "every loop at a revisit (≤ 0.5 m, ≤ 30°)"
    );

    let keyframe_ape = |run: &Run| {
        let reference =
            eval::read_trajectory(&groundtruth, TrajectoryFormat::Tum).expect("ground truth reads");
        let estimate = eval_trajectory("keyframes", &run.outputs.keyframe_trajectory);
        eval::ape(
            &reference,
            &estimate,
            &EvalOptions {
                alignment: Alignment::Se3,
                ..EvalOptions::default()
            },
        )
        .expect("APE computes")
        .stats
        .rmse
    };
    let (with_loops, without) = (keyframe_ape(&revisits), keyframe_ape(&faithful));
    eprintln!(
        "7-Scenes rgbd APE: keyframes {with_loops:.4} m with loops, {without:.4} m without; \
         frames {:.4} m with loops, {:.4} m without",
        revisits.ape_rmse, faithful.ape_rmse
    );
    assert!(
        with_loops <= without,
        "keyframe APE {with_loops} vs {without}"
    );
    assert!(
        revisits.ape_rmse <= faithful.ape_rmse,
        "frame APE {} vs {}",
        revisits.ape_rmse,
        faithful.ape_rmse
    );
}
