//! The `local_ba` task: local bundle adjustment around a new keyframe (ORB-SLAM2's
//! `Optimizer::LocalBundleAdjustment`, orbslam2-problems.md §3.2).
//!
//! Variables: the local keyframes (free, except keyframe 0 when `fix_first_keyframe`), the
//! fixed keyframes (`scene.fixed_keyframes`) and the points (marginalised by the Schur
//! complement). One binary edge per observation, Huber √5.991 (mono) / √7.815 (stereo).
//! Schedule:
//!
//! 1. if the abort flag ([`TaskControl::cancel`]) is already set: return the input unchanged;
//! 2. robust pass (configuration `iterations[0]`, ORB-SLAM2: 5);
//! 3. unless aborted meanwhile: every edge with χ² above the threshold or depth ≤ 0 is
//!    deactivated (g2o level 1), all kernels are removed, and a second pass runs over the
//!    remaining edges (`iterations[1]`, ORB-SLAM2: 10);
//! 4. always: the observations whose χ² is above the threshold or whose depth is ≤ 0 at the
//!    final estimate are listed for erasure, and the free poses and the points are written back.
//!
//! χ² values are computed fresh at the current estimate (not g2o's stale cache, §2.10).

use super::ba_problem::SceneProblem;
use super::ba_types::{LocalBaInput, LocalBaOutput};
use super::pose::completed_or_failed;
use super::task::{
    orb_constants, run_round, Task, TaskControl, TaskCounts, TaskError, TaskKind, TaskOutcome,
    TaskReport, TaskSolverConfig, TaskTimer,
};
use crate::solver::RobustKernel;

/// Local bundle adjustment (see the module documentation).
#[derive(Debug, Clone, Copy, Default)]
pub struct LocalBaTask;

impl Task for LocalBaTask {
    const KIND: TaskKind = TaskKind::LocalBa;
    type Input = LocalBaInput;
    type Output = LocalBaOutput;

    fn solve(
        input: &LocalBaInput,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(LocalBaOutput, TaskReport), TaskError> {
        let task = TaskKind::LocalBa;
        let timer = TaskTimer::start();
        config.validate(task)?;
        let scene = &input.scene;
        scene.validate(task)?;
        let observations = scene.observations.len();
        let aborted = || control.cancel.as_ref().is_some_and(|c| c.is_cancelled());
        if aborted() {
            let output = LocalBaOutput {
                keyframes: scene.keyframes.clone(),
                points: scene.points.clone(),
                outliers: vec![false; observations],
                erase: Vec::new(),
            };
            let counts = TaskCounts {
                vertices: 0,
                edges: 0,
                inliers: 0,
                outliers: 0,
            };
            let report = TaskReport::new(
                task,
                config,
                &timer,
                Vec::new(),
                counts,
                TaskOutcome::Aborted,
            );
            return Ok((output, report));
        }

        let mut fixed = scene.fixed_mask();
        if input.fix_first_keyframe {
            if let Some(first) = fixed.first_mut() {
                *first = true;
            }
        }
        let mono_kernel = config.kernel(Some(orb_constants::huber_mono()));
        let stereo_kernel = config.kernel(Some(orb_constants::huber_stereo()));
        let mut built = SceneProblem::build(scene, fixed, |stereo| {
            if stereo {
                stereo_kernel
            } else {
                mono_kernel
            }
        })?;
        let iterations = config.iterations_for(task);
        let mut rounds = Vec::new();
        let mut outcome = TaskOutcome::Completed;
        if built.edges.is_empty() {
            outcome = TaskOutcome::TooFewConstraints;
        } else {
            let options = config.solver_options(task, iterations[0]);
            rounds.push(run_round(&mut built.problem, &options, control)?);
            if aborted() {
                outcome = TaskOutcome::Aborted;
            } else {
                let edges = built.edges.clone();
                for edge in &edges {
                    if built.is_bad(edge) {
                        built.problem.set_residual_active(edge.id, false);
                    }
                    built.problem.set_kernel(edge.id, RobustKernel::None);
                }
                if built.active_edges() > 0 {
                    let released = built.fix_blocks_without_active_edges();
                    let options = config.solver_options(task, iterations[1]);
                    rounds.push(run_round(&mut built.problem, &options, control)?);
                    for id in released {
                        built.problem.set_fixed(id, false);
                    }
                }
            }
        }

        if outcome == TaskOutcome::Completed {
            outcome = completed_or_failed(&rounds);
        }
        let outliers: Vec<bool> = built.edges.iter().map(|e| built.is_bad(e)).collect();
        let erase = built
            .edges
            .iter()
            .zip(&outliers)
            .filter(|(_, &bad)| bad)
            .map(|(e, _)| (e.keyframe, e.point))
            .collect::<Vec<_>>();
        let (keyframes, points) = built.write_back(scene);
        let counts = TaskCounts {
            vertices: built.vertex_count(),
            edges: built.edges.len(),
            inliers: built.edges.len() - erase.len(),
            outliers: erase.len(),
        };
        let report = TaskReport::new(task, config, &timer, rounds, counts, outcome);
        Ok((
            LocalBaOutput {
                keyframes,
                points,
                outliers,
                erase,
            },
            report,
        ))
    }
}
