//! The Schur complement solvers (dense-schur, sparse-schur) give the same damped step as plain
//! sparse and dense Cholesky of the full system on small synthetic bundle adjustments: with the
//! point blocks after the cameras (the `BalProblem::to_problem` layout), with the points first
//! (the couplings stored transposed), with a fixed camera, and with mixed reduced block sizes
//! (the generic elimination path).

mod support;

use std::sync::Arc;

use slamopt::solver::linear::{
    DenseCholesky, LinearSolver, SchurComplement, SchurFactorization, SparseCholesky,
};
use slamopt::solver::linearization::Linearizer;
use slamopt::solver::{
    solve_simple, Euclidean, Information, LinearSolverKind, Method, Problem, RobustKernel,
    Schedule, SolverOptions,
};
use support::ba::{points_first, synthetic_ba};

/// Linearises `problem` and checks that all solvers agree on `(H + D)⁻¹ g` for two dampings.
fn assert_same_steps(problem: &Problem) {
    let mut lin = Linearizer::new(problem);
    let mut x = vec![0.0; lin.ambient_dimension()];
    lin.gather(problem, &mut x);
    lin.linearize(problem, &x).expect("linearises");
    let h = &lin.hessian;
    let n = h.dimension();
    let mut diagonal = vec![0.0; n];
    h.diagonal(&mut diagonal);
    let structure = lin.structure().clone();
    let mut solvers: Vec<Box<dyn LinearSolver>> = vec![
        Box::new(SparseCholesky::new(&structure).expect("sparse")),
        Box::new(DenseCholesky::new(n)),
        Box::new(SchurComplement::new(&structure, SchurFactorization::Dense).expect("schur")),
        Box::new(SchurComplement::new(&structure, SchurFactorization::Sparse).expect("schur")),
    ];
    for scale in [1e-4, 1.0] {
        let damping: Vec<f64> = diagonal.iter().map(|d| scale * d.max(1e-6)).collect();
        let mut steps = Vec::new();
        for solver in solvers.iter_mut() {
            let mut step = vec![0.0; n];
            solver
                .factorize_and_solve(h, Some(&damping), &lin.gradient, &mut step)
                .unwrap_or_else(|e| panic!("{}: {e}", solver.name()));
            steps.push((solver.name(), step));
        }
        let reference = &steps[0].1;
        let norm = reference.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(norm > 0.0);
        for (name, step) in &steps[1..] {
            let diff = step
                .iter()
                .zip(reference)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            assert!(
                diff <= 1e-8 * norm,
                "{name} vs sparse-cholesky at damping scale {scale}: |Δ| {diff:e}, |step| {norm:e}"
            );
        }
        // and the step really solves the damped system
        let mut hx = vec![0.0; n];
        h.multiply(reference, &mut hx);
        for i in 0..n {
            hx[i] += damping[i] * reference[i];
        }
        let residual = hx
            .iter()
            .zip(&lin.gradient)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        let g_norm = lin.gradient.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!(residual <= 1e-8 * g_norm, "{residual:e} vs {g_norm:e}");
    }
    assert_eq!(solvers[3].symbolic_factorizations(), 1);
}

#[test]
fn schur_and_cholesky_give_the_same_step_cameras_first() {
    let bal = synthetic_ba(5, 40, 11, 1.0);
    let built = bal.to_problem().expect("builds");
    assert_same_steps(&built.problem);
}

#[test]
fn schur_and_cholesky_give_the_same_step_points_first() {
    let bal = synthetic_ba(4, 25, 23, 1.0);
    assert_same_steps(&points_first(&bal, RobustKernel::None));
}

#[test]
fn schur_and_cholesky_give_the_same_step_with_a_fixed_camera() {
    let bal = synthetic_ba(6, 30, 5, 1.0);
    let mut built = bal.to_problem().expect("builds");
    built.problem.set_fixed(built.camera_blocks[0], true);
    assert_same_steps(&built.problem);
}

#[test]
fn schur_needs_marginalizable_blocks() {
    let bal = synthetic_ba(3, 10, 1, 1.0);
    let mut built = bal.to_problem().expect("builds");
    for id in built.point_blocks.clone() {
        built.problem.set_marginalizable(id, false);
    }
    let lin = Linearizer::new(&built.problem);
    let err = SchurComplement::new(lin.structure(), SchurFactorization::Sparse)
        .expect_err("nothing to eliminate");
    assert!(err.to_string().contains("sparse-schur"), "{err}");
}

/// A linear residual `e = x_a + M·p − c` tying a 2-D block to a point (so that the reduced
/// blocks have mixed sizes and the generic elimination path is used).
#[derive(Debug)]
struct TieToPoint {
    target: [f64; 2],
}

impl slamopt::solver::ResidualFunction for TieToPoint {
    fn residual_size(&self) -> usize {
        2
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<slamopt::solver::JacobianSlots<'_, '_>>,
    ) -> bool {
        let (a, p) = (params[0], params[1]);
        residual[0] = a[0] + 0.5 * p[0] - 0.25 * p[2] - self.target[0];
        residual[1] = a[1] + 0.75 * p[1] + 0.1 * p[2] - self.target[1];
        if let Some(slots) = jacobians {
            if let Some(Some(j)) = slots.get_mut(0) {
                j.copy_from_slice(&[1.0, 0.0, 0.0, 1.0]);
            }
            if let Some(Some(j)) = slots.get_mut(1) {
                j.copy_from_slice(&[0.5, 0.0, -0.25, 0.0, 0.75, 0.1]);
            }
        }
        true
    }
}

#[test]
fn schur_and_cholesky_give_the_same_step_with_mixed_block_sizes() {
    let bal = synthetic_ba(4, 20, 31, 1.0);
    let mut built = bal.to_problem().expect("builds");
    for (k, point) in built
        .point_blocks
        .clone()
        .into_iter()
        .enumerate()
        .step_by(3)
    {
        let extra = built
            .problem
            .add_parameter_block(&[0.1 * k as f64, -0.2], Arc::new(Euclidean(2)))
            .expect("2-D block");
        built
            .problem
            .add_residual_block(
                Box::new(TieToPoint {
                    target: [1.0, -1.0],
                }),
                Information::Identity,
                RobustKernel::None,
                &[extra, point],
            )
            .expect("tie residual");
    }
    assert_same_steps(&built.problem);
}

/// g2o's Schur quirk (`g2o_pose_only_dogleg_model`): with a Schur solver, g2o's dogleg scores
/// its Cauchy step and predicted gain with the camera-camera blocks only. The flag must change
/// the iterates of g2o's dogleg on bundle adjustment (while both still descend), and change
/// nothing with a Cholesky solver, where g2o has no such shortcut.
#[test]
fn g2o_pose_only_dogleg_model_changes_only_the_schur_dogleg() {
    let bal = synthetic_ba(6, 60, 7, 1.0);
    let run = |linear: LinearSolverKind, pose_only: bool| {
        let mut built = bal.to_problem().expect("problem");
        let mut options = SolverOptions::new(Method::Dogleg, Schedule::G2o)
            .with_linear_solver(linear)
            .with_max_iterations(10);
        options.g2o_pose_only_dogleg_model = pose_only;
        solve_simple(&mut built.problem, &options).expect("solve")
    };
    let full = run(LinearSolverKind::SparseSchur, false);
    let quirk = run(LinearSolverKind::SparseSchur, true);
    assert!(full.final_cost < full.initial_cost && quirk.final_cost < quirk.initial_cost);
    let rhos = |r: &slamopt::solver::SolveReport| -> Vec<u64> {
        r.iteration_summaries
            .iter()
            .map(|i| i.rho.to_bits())
            .collect()
    };
    assert_ne!(
        rhos(&full),
        rhos(&quirk),
        "the H_pp-only model must change the gain ratios"
    );
    let cholesky = run(LinearSolverKind::SparseCholesky, false);
    let cholesky_flag = run(LinearSolverKind::SparseCholesky, true);
    assert_eq!(
        cholesky.final_cost.to_bits(),
        cholesky_flag.final_cost.to_bits()
    );
    assert_eq!(rhos(&cholesky), rhos(&cholesky_flag));
}
