//! The `pose` task: motion-only bundle adjustment of one frame (ORB-SLAM2's
//! `Optimizer::PoseOptimization`, orbslam2-problems.md §3.1).
//!
//! One SE3 vertex (the frame's `T_cw`), one unary edge per correspondence (monocular 2-d or
//! stereo 3-d, Ω = invσ²(octave)·I, Huber √5.991 / √7.815 unless the configuration says
//! otherwise). Four rounds (iterations from the configuration, ORB-SLAM2: 10 each); each round
//!
//! 1. resets the pose to the initial one,
//! 2. solves with the edges currently classified as inliers only (g2o level 0),
//! 3. classifies every edge by its χ² against 5.991 (mono) / 7.815 (stereo); classification is
//!    reversible: an outlier can become an inlier again in a later round,
//! 4. after round index 2 removes the robust kernel from every edge,
//! 5. stops when there are fewer than 10 edges in total (outliers included).
//!
//! With fewer than 3 correspondences nothing is solved and the pose is returned unchanged.
//! Unlike g2o, the χ² used for classification is computed fresh at the round's final pose for
//! every edge (g2o reads a cache that may be one iterate behind, §2.10).

use std::sync::Arc;

use super::ba_edges::{residual_chi2, Intrinsics, MonoPoseOnly, StereoPoseOnly};
use super::ba_types::{PoseInput, PoseOutput};
use super::task::{
    orb_constants, run_round, Task, TaskControl, TaskCounts, TaskError, TaskKind, TaskOutcome,
    TaskReport, TaskSolverConfig, TaskTimer,
};
use crate::solver::lie::SE3Manifold;
use crate::solver::{Information, Problem, ResidualBlockId, ResidualFunction, RobustKernel};

/// Fewer correspondences than this: ORB-SLAM2 returns 0 without optimising.
pub const MIN_CORRESPONDENCES: usize = 3;
/// Fewer edges than this after a round: ORB-SLAM2 stops the rounds.
pub const MIN_EDGES_TO_CONTINUE: usize = 10;
/// The round index after whose classification the kernel is removed.
pub const KERNEL_REMOVAL_ROUND: usize = 2;

/// Motion-only BA of one frame (see the module documentation).
#[derive(Debug, Clone, Copy, Default)]
pub struct PoseTask;

impl Task for PoseTask {
    const KIND: TaskKind = TaskKind::Pose;
    type Input = PoseInput;
    type Output = PoseOutput;

    fn solve(
        input: &PoseInput,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(PoseOutput, TaskReport), TaskError> {
        let task = TaskKind::Pose;
        let timer = TaskTimer::start();
        config.validate(task)?;
        input.validate()?;
        let n = input.observations.len();
        if n < MIN_CORRESPONDENCES {
            let output = PoseOutput {
                pose: input.pose,
                outliers: vec![false; n],
                inliers: 0,
            };
            let counts = TaskCounts {
                vertices: 1,
                edges: n,
                inliers: n,
                outliers: 0,
            };
            let report = TaskReport::new(
                task,
                config,
                &timer,
                Vec::new(),
                counts,
                TaskOutcome::TooFewConstraints,
            );
            return Ok((output, report));
        }

        let intrinsics = Intrinsics::from(&input.camera);
        let mut problem = Problem::new();
        let pose_id = problem
            .add_parameter_block(&input.pose, Arc::new(SE3Manifold))
            .map_err(solver_build_error)?;
        let mut edges: Vec<(ResidualBlockId, f64)> = Vec::with_capacity(n);
        for o in &input.observations {
            let point = input.points[o.point];
            let (function, kernel, threshold): (Box<dyn ResidualFunction>, RobustKernel, f64) =
                match o.u_right {
                    None => (
                        Box::new(MonoPoseOnly {
                            point,
                            observed: [o.u, o.v],
                            intrinsics,
                        }),
                        config.kernel(Some(orb_constants::huber_mono())),
                        orb_constants::CHI2_MONO,
                    ),
                    Some(ur) => (
                        Box::new(StereoPoseOnly {
                            point,
                            observed: [o.u, o.v, ur],
                            intrinsics,
                        }),
                        config.kernel(Some(orb_constants::huber_stereo())),
                        orb_constants::CHI2_STEREO,
                    ),
                };
            let information = Information::Isotropic(input.inv_sigma2[o.octave]);
            let id = problem
                .add_residual_block(function, information, kernel, &[pose_id])
                .map_err(solver_build_error)?;
            edges.push((id, threshold));
        }

        let mut outliers = vec![false; n];
        let mut bad = 0;
        let mut rounds = Vec::new();
        for (round, &iterations) in config.iterations_for(task).iter().enumerate() {
            problem.set_parameters(pose_id, &input.pose);
            for (i, (id, _)) in edges.iter().enumerate() {
                problem.set_residual_active(*id, !outliers[i]);
            }
            if outliers.iter().all(|&o| o) {
                break;
            }
            let options = config.solver_options(task, iterations);
            rounds.push(run_round(&mut problem, &options, control)?);
            bad = 0;
            for (i, (id, threshold)) in edges.iter().enumerate() {
                let chi2 = residual_chi2(&problem, *id);
                outliers[i] = chi2 > *threshold;
                if outliers[i] {
                    bad += 1;
                }
            }
            if round == KERNEL_REMOVAL_ROUND {
                for (id, _) in &edges {
                    problem.set_kernel(*id, RobustKernel::None);
                }
            }
            if edges.len() < MIN_EDGES_TO_CONTINUE {
                break;
            }
        }

        let mut pose = [0.0; 7];
        pose.copy_from_slice(problem.parameters(pose_id));
        let output = PoseOutput {
            pose,
            outliers,
            inliers: n - bad,
        };
        let counts = TaskCounts {
            vertices: 1,
            edges: n,
            inliers: n - bad,
            outliers: bad,
        };
        let outcome = completed_or_failed(&rounds);
        let report = TaskReport::new(task, config, &timer, rounds, counts, outcome);
        Ok((output, report))
    }
}

/// `SolverFailed` when some round's linear solver failed (the estimate is that round's last
/// accepted state), else `Completed`.
pub(crate) fn completed_or_failed(rounds: &[super::task::RoundReport]) -> TaskOutcome {
    let failed = rounds
        .iter()
        .any(|r| r.termination == crate::solver::Termination::LinearSolverFailure);
    if failed {
        TaskOutcome::SolverFailed
    } else {
        TaskOutcome::Completed
    }
}

/// A problem-building error: the input passed validation, so this is an internal inconsistency
/// reported as a solver-setup error rather than a panic.
pub(crate) fn solver_build_error(e: crate::solver::ProblemError) -> TaskError {
    TaskError::Solver(crate::solver::SolverError::InvalidOption {
        field: "problem",
        reason: e.to_string(),
    })
}
