//! The `global_ba` task: bundle adjustment of the whole map (ORB-SLAM2's
//! `Optimizer::GlobalBundleAdjustemnt`, orbslam2-problems.md §3.3).
//!
//! All keyframes (those in `scene.fixed_keyframes` held constant; ORB-SLAM2 fixes keyframe
//! id 0), all observed points (marginalised; points without observations are left out and
//! returned unchanged, and so are keyframes without observations), one binary edge per observation with Huber √5.99 (mono, sic) /
//! √7.815 (stereo) when `robust` is set and no kernel otherwise. A single solve of
//! `input.iterations` iterations (the configuration's `iterations`, when set, wins); no outlier
//! rejection. The abort flag ([`TaskControl::cancel`], ORB-SLAM2's `mbStopGBA`) stops the solve.

use super::ba_problem::SceneProblem;
use super::ba_types::{GlobalBaInput, GlobalBaOutput};
use super::pose::completed_or_failed;
use super::task::{
    orb_constants, run_round, Task, TaskControl, TaskCounts, TaskError, TaskKind, TaskOutcome,
    TaskReport, TaskSolverConfig, TaskTimer,
};
use crate::solver::RobustKernel;

/// Global bundle adjustment (see the module documentation).
#[derive(Debug, Clone, Copy, Default)]
pub struct GlobalBaTask;

impl Task for GlobalBaTask {
    const KIND: TaskKind = TaskKind::GlobalBa;
    type Input = GlobalBaInput;
    type Output = GlobalBaOutput;

    fn solve(
        input: &GlobalBaInput,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(GlobalBaOutput, TaskReport), TaskError> {
        let task = TaskKind::GlobalBa;
        let timer = TaskTimer::start();
        config.validate(task)?;
        let scene = &input.scene;
        scene.validate(task)?;
        if input.iterations == 0 && config.iterations.is_none() {
            return Err(TaskError::Input {
                task,
                field: "iterations".into(),
                reason: "must be at least 1".into(),
            });
        }
        let (mono_kernel, stereo_kernel) = if input.robust {
            (
                config.kernel(Some(orb_constants::huber_mono_global_ba())),
                config.kernel(Some(orb_constants::huber_stereo())),
            )
        } else {
            (RobustKernel::None, RobustKernel::None)
        };
        let mut built = SceneProblem::build(scene, scene.fixed_mask(), |stereo| {
            if stereo {
                stereo_kernel
            } else {
                mono_kernel
            }
        })?;
        let iterations = config
            .iterations
            .as_ref()
            .and_then(|list| list.first().copied())
            .unwrap_or(input.iterations);
        let mut rounds = Vec::new();
        let outcome = if built.edges.is_empty() {
            TaskOutcome::TooFewConstraints
        } else {
            let options = config.solver_options(task, iterations);
            rounds.push(run_round(&mut built.problem, &options, control)?);
            completed_or_failed(&rounds)
        };
        let (keyframes, points) = built.write_back(scene);
        let optimized_points = built.point_blocks.iter().map(Option::is_some).collect();
        let counts = TaskCounts {
            vertices: built.vertex_count(),
            edges: built.edges.len(),
            inliers: built.edges.len(),
            outliers: 0,
        };
        let report = TaskReport::new(task, config, &timer, rounds, counts, outcome);
        Ok((
            GlobalBaOutput {
                keyframes,
                points,
                optimized_points,
            },
            report,
        ))
    }
}
