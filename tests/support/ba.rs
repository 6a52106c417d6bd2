//! Synthetic bundle adjustments shared by the Schur and threading tests.

use std::sync::Arc;

use slamopt::problems::ba_types::{BaScene, LocalBaInput};
use slamopt::problems::bal::{BalObservation, BalProblem, BalReprojection};
use slamopt::problems::capture::Capture;
use slamopt::problems::local_ba::LocalBaTask;
use slamopt::problems::{TaskControl, TaskSolverConfig};
use slamopt::solver::{Euclidean, Information, Problem, RobustKernel};

/// A deterministic pseudo-random generator in [-0.5, 0.5).
pub struct Lcg(pub u64);

impl Lcg {
    pub fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    }
}

/// Cameras on a ring looking at points near the origin (BAL cameras look down −z), with
/// observations from the true projection plus uniform noise of width `noise` px, and then
/// perturbed parameters.
pub fn synthetic_ba(cameras: usize, points: usize, seed: u64, noise: f64) -> BalProblem {
    let mut rng = Lcg(seed);
    let mut cams = Vec::new();
    for c in 0..cameras {
        let angle = 0.4 * rng.next();
        cams.push([
            0.1 * rng.next(),
            angle,
            0.1 * rng.next(),
            0.5 * rng.next(),
            0.5 * rng.next(),
            -8.0 - c as f64 * 0.3,
            500.0 + 50.0 * rng.next(),
            -0.05 * rng.next(),
            0.01 * rng.next(),
        ]);
    }
    let pts: Vec<[f64; 3]> = (0..points)
        .map(|_| [4.0 * rng.next(), 4.0 * rng.next(), 2.0 * rng.next()])
        .collect();
    let mut observations = Vec::new();
    for p in 0..points {
        // each point is seen by 2..=cameras cameras, starting at a varying camera
        let count = 2 + p % (cameras - 1);
        for k in 0..count {
            observations.push(BalObservation {
                camera: (p + k) % cameras,
                point: p,
                observed: [0.0, 0.0],
            });
        }
    }
    let mut bal = BalProblem {
        cameras: cams,
        points: pts,
        observations,
    };
    for k in 0..bal.observations.len() {
        let r = bal.observation_residual(&bal.observations[k]);
        bal.observations[k].observed = [r[0] + noise * rng.next(), r[1] + noise * rng.next()];
    }
    for cam in &mut bal.cameras {
        for v in cam.iter_mut().take(6) {
            *v += 0.01 * rng.next();
        }
    }
    for p in &mut bal.points {
        for v in p.iter_mut() {
            *v += 0.05 * rng.next();
        }
    }
    bal
}

/// `bal` as a problem with the point blocks added before the camera blocks (the Schur couplings
/// stored transposed), every residual with `kernel`.
pub fn points_first(bal: &BalProblem, kernel: RobustKernel) -> Problem {
    let mut problem = Problem::new();
    let points: Vec<_> = bal
        .points
        .iter()
        .map(|p| {
            let id = problem
                .add_parameter_block(p, Arc::new(Euclidean(3)))
                .expect("point");
            problem.set_marginalizable(id, true);
            id
        })
        .collect();
    let cameras: Vec<_> = bal
        .cameras
        .iter()
        .map(|c| {
            problem
                .add_parameter_block(c, Arc::new(Euclidean(9)))
                .expect("camera")
        })
        .collect();
    for o in &bal.observations {
        problem
            .add_residual_block(
                Box::new(BalReprojection::new(o.observed)),
                Information::Identity,
                kernel,
                &[cameras[o.camera], points[o.point]],
            )
            .expect("residual");
    }
    problem
}

/// The capture of local BA on `scene` (no keyframe fixed beyond the scene's own) with the
/// default configuration: a valid replay file for the replay and bad-input tests.
pub fn recorded_local_ba(scene: BaScene) -> Capture {
    let input = LocalBaInput {
        scene,
        fix_first_keyframe: false,
    };
    let (_, _, capture) = Capture::solve_and_record::<LocalBaTask>(
        &input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .expect("synthetic local BA solves");
    capture
}
