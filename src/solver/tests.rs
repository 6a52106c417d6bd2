//! End-to-end tests of the engine on small problems with known minima.

use std::sync::Arc;

use super::linearization::Linearizer;
use super::*;

/// Rosenbrock as a 2-residual NLLS: r = (10(y − x²), 1 − x), minimum (1, 1) with cost 0.
#[derive(Debug)]
struct Rosenbrock;

impl ResidualFunction for Rosenbrock {
    fn residual_size(&self) -> usize {
        2
    }
    fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
        let (x, y) = (p[0][0], p[0][1]);
        r[0] = 10.0 * (y - x * x);
        r[1] = 1.0 - x;
        if let Some(j) = j {
            if let Some(j0) = j[0].as_deref_mut() {
                j0.copy_from_slice(&[-20.0 * x, 10.0, -1.0, 0.0]);
            }
        }
        true
    }
}

/// One sample of y = a·exp(b·t), parameters `a` and `b` as separate 1-D blocks or one 2-D
/// block, analytic or numeric.
#[derive(Debug)]
struct ExpSample {
    t: f64,
    y: f64,
    split: bool,
    numeric: bool,
}

impl ResidualFunction for ExpSample {
    fn residual_size(&self) -> usize {
        1
    }
    fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
        let (a, b) = if self.split {
            (p[0][0], p[1][0])
        } else {
            (p[0][0], p[0][1])
        };
        let e = (b * self.t).exp();
        r[0] = self.y - a * e;
        if let Some(j) = j {
            if self.split {
                if let Some(ja) = j[0].as_deref_mut() {
                    ja[0] = -e;
                }
                if let Some(jb) = j[1].as_deref_mut() {
                    jb[0] = -a * self.t * e;
                }
            } else if let Some(j0) = j[0].as_deref_mut() {
                j0[0] = -e;
                j0[1] = -a * self.t * e;
            }
        }
        true
    }
    fn differentiation(&self) -> Differentiation {
        if self.numeric {
            Differentiation::Numeric { step: 1e-6 }
        } else {
            Differentiation::Analytic
        }
    }
}

const TRUE_A: f64 = 2.0;
const TRUE_B: f64 = -0.7;

fn exp_problem(start: [f64; 2], numeric: bool) -> (Problem, ParameterBlockId) {
    let mut p = Problem::new();
    let id = p
        .add_parameter_block(&start, Arc::new(Euclidean(2)))
        .expect("block");
    for i in 0..20 {
        let t = i as f64 * 0.1;
        let f = ExpSample {
            t,
            y: TRUE_A * (TRUE_B * t).exp(),
            split: false,
            numeric,
        };
        p.add_residual_block(
            Box::new(f),
            Information::Identity,
            RobustKernel::None,
            &[id],
        )
        .expect("residual");
    }
    (p, id)
}

fn rosenbrock_problem() -> (Problem, ParameterBlockId) {
    let mut p = Problem::new();
    let id = p
        .add_parameter_block(&[-1.2, 1.0], Arc::new(Euclidean(2)))
        .expect("block");
    p.add_residual_block(
        Box::new(Rosenbrock),
        Information::Identity,
        RobustKernel::None,
        &[id],
    )
    .expect("residual");
    (p, id)
}

fn all_configurations() -> Vec<SolverOptions> {
    let mut v = Vec::new();
    for (m, s) in [
        (Method::GaussNewton, Schedule::G2o),
        (Method::GaussNewton, Schedule::Ceres),
        (Method::LevenbergMarquardt, Schedule::G2o),
        (Method::LevenbergMarquardt, Schedule::Ceres),
        (Method::Dogleg, Schedule::G2o),
        (Method::Dogleg, Schedule::Ceres),
        (Method::SubspaceDogleg, Schedule::Ceres),
    ] {
        for l in [
            LinearSolverKind::DenseCholesky,
            LinearSolverKind::SparseCholesky,
        ] {
            let mut o = SolverOptions::new(m, s).with_linear_solver(l);
            o.max_iterations = 200;
            v.push(o);
        }
    }
    v
}

#[test]
fn rosenbrock_every_method() {
    for options in all_configurations() {
        let (mut p, id) = rosenbrock_problem();
        let report = solve_simple(&mut p, &options).expect("solve");
        let x = p.parameters(id);
        assert!(
            (x[0] - 1.0).abs() < 1e-5 && (x[1] - 1.0).abs() < 1e-5,
            "{} {} {}: {x:?} {:?}",
            options.method,
            options.schedule,
            options.linear_solver,
            report.termination
        );
        assert!(report.final_cost < 1e-10, "{report:?}");
        assert!((report.initial_cost - 0.5 * (4.4f64 * 4.4 + 2.2 * 2.2)).abs() < 1e-12);
        assert!((report.final_chi2 - 2.0 * report.final_cost).abs() < 1e-15);
        assert!(
            report.termination != Termination::MaxIterations,
            "{report:?}"
        );
    }
}

#[test]
fn gauss_newton_with_the_gtsam_rule_stops_on_a_cost_increase_without_stepping() {
    // From (-1.2, 1) the first Gauss-Newton step on Rosenbrock raises the cost.
    let (mut p, id) = rosenbrock_problem();
    let mut options = SolverOptions::new(Method::GaussNewton, Schedule::G2o);
    options.stop_on_cost_increase = true;
    let report = solve_simple(&mut p, &options).expect("solve");
    assert_eq!(report.termination, Termination::Diverged);
    assert_eq!((report.successful_steps, report.rejected_steps), (0, 1));
    assert_eq!(report.final_cost, report.initial_cost);
    assert_eq!(p.parameters(id), &[-1.2, 1.0]);
}

#[test]
fn exponential_fit_every_method() {
    for options in all_configurations() {
        let (mut p, id) = exp_problem([1.0, 0.0], false);
        let report = solve_simple(&mut p, &options).expect("solve");
        let x = p.parameters(id);
        assert!(
            (x[0] - TRUE_A).abs() < 1e-6 && (x[1] - TRUE_B).abs() < 1e-6,
            "{} {}: {x:?} {:?}",
            options.method,
            options.schedule,
            report.termination
        );
        assert!(report.final_cost <= report.initial_cost);
        assert_eq!(report.iterations, report.iteration_summaries.len());
        let final_cost = evaluate_cost(&p).expect("cost");
        assert_eq!(final_cost.cost, report.final_cost);
        assert_eq!(final_cost.residual_blocks, 20);
    }
}

#[test]
fn numeric_jacobian_matches_analytic() {
    let (analytic, _) = exp_problem([1.3, -0.2], false);
    let (numeric, _) = exp_problem([1.3, -0.2], true);
    let mut la = Linearizer::new(&analytic);
    let mut ln = Linearizer::new(&numeric);
    let x = [1.3, -0.2];
    la.linearize(&analytic, &x).expect("analytic");
    ln.linearize(&numeric, &x).expect("numeric");
    for (a, n) in la.hessian.values.iter().zip(&ln.hessian.values) {
        assert!((a - n).abs() < 1e-6 * a.abs().max(1.0), "{a} vs {n}");
    }
    for (a, n) in la.gradient.iter().zip(&ln.gradient) {
        assert!((a - n).abs() < 1e-6 * a.abs().max(1.0), "{a} vs {n}");
    }
    let mut p = numeric;
    let report = solve_simple(
        &mut p,
        &SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres),
    )
    .expect("solve");
    assert!(report.final_cost < 1e-12, "{report:?}");
}

/// A residual with a full information matrix and a robust kernel, over two blocks.
#[derive(Debug)]
struct Coupled;

impl ResidualFunction for Coupled {
    fn residual_size(&self) -> usize {
        2
    }
    fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
        let (a, b) = (p[0], p[1]);
        r[0] = a[0] * b[0] - 1.0;
        r[1] = a[1].sin() + b[0] * b[0] - 0.5;
        if let Some(j) = j {
            if let Some(ja) = j[0].as_deref_mut() {
                ja.copy_from_slice(&[b[0], 0.0, 0.0, a[1].cos()]);
            }
            if let Some(jb) = j[1].as_deref_mut() {
                jb.copy_from_slice(&[a[0], 2.0 * b[0]]);
            }
        }
        true
    }
}

#[test]
fn gradient_is_the_derivative_of_the_robust_cost() {
    for kernel in [
        RobustKernel::None,
        RobustKernel::Huber { delta: 0.3 },
        RobustKernel::Cauchy { delta: 0.5 },
        RobustKernel::Tukey { delta: 3.0 },
    ] {
        let mut p = Problem::new();
        let a = p
            .add_parameter_block(&[0.7, 0.4], Arc::new(Euclidean(2)))
            .expect("a");
        let b = p
            .add_parameter_block(&[1.9], Arc::new(Euclidean(1)))
            .expect("b");
        let omega = nalgebra::DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.5, 1.0]);
        p.add_residual_block(Box::new(Coupled), Information::Full(omega), kernel, &[a, b])
            .expect("r");
        let mut lin = Linearizer::new(&p);
        let x = [0.7, 0.4, 1.9];
        lin.linearize(&p, &x).expect("lin");
        for k in 0..3 {
            let h = 1e-6;
            let mut xp = x;
            let mut xm = x;
            xp[k] += h;
            xm[k] -= h;
            let fp = lin.evaluate_cost(&p, &xp).expect("c").cost;
            let fm = lin.evaluate_cost(&p, &xm).expect("c").cost;
            let numeric = (fp - fm) / (2.0 * h);
            assert!(
                (numeric - lin.gradient[k]).abs() < 1e-6,
                "{kernel:?} {k}: {numeric} vs {}",
                lin.gradient[k]
            );
        }
        // H = ρ′ JᵀΩJ: symmetric positive semidefinite with the right size.
        let dense = lin.hessian.to_dense();
        assert_eq!(dense.nrows(), 3);
        assert!(dense.symmetric_eigenvalues().iter().all(|&e| e > -1e-12));
    }
}

#[test]
fn rank_deficient_gauss_newton_fails_cleanly() {
    for linear in [
        LinearSolverKind::DenseCholesky,
        LinearSolverKind::SparseCholesky,
    ] {
        // e = a + b − 1 determines only a + b.
        #[derive(Debug)]
        struct Sum;
        impl ResidualFunction for Sum {
            fn residual_size(&self) -> usize {
                1
            }
            fn evaluate(
                &self,
                p: &[&[f64]],
                r: &mut [f64],
                j: Option<JacobianSlots<'_, '_>>,
            ) -> bool {
                r[0] = p[0][0] + p[1][0] - 1.0;
                if let Some(j) = j {
                    for s in j.iter_mut().flatten() {
                        s[0] = 1.0;
                    }
                }
                true
            }
        }
        let mut p = Problem::new();
        let a = p
            .add_parameter_block(&[3.0], Arc::new(Euclidean(1)))
            .expect("a");
        let b = p
            .add_parameter_block(&[4.0], Arc::new(Euclidean(1)))
            .expect("b");
        p.add_residual_block(
            Box::new(Sum),
            Information::Identity,
            RobustKernel::None,
            &[a, b],
        )
        .expect("r");
        let options =
            SolverOptions::new(Method::GaussNewton, Schedule::G2o).with_linear_solver(linear);
        let report = solve_simple(&mut p, &options).expect("solve");
        assert_eq!(report.termination, Termination::LinearSolverFailure);
        assert_eq!(p.parameters(a), &[3.0]);
        assert_eq!(p.parameters(b), &[4.0]);
        assert_eq!(report.final_cost, report.initial_cost);
        // LM handles the same problem through its damping.
        for schedule in [Schedule::G2o, Schedule::Ceres] {
            let mut q = Problem::new();
            let a = q
                .add_parameter_block(&[3.0], Arc::new(Euclidean(1)))
                .expect("a");
            let b = q
                .add_parameter_block(&[4.0], Arc::new(Euclidean(1)))
                .expect("b");
            q.add_residual_block(
                Box::new(Sum),
                Information::Identity,
                RobustKernel::None,
                &[a, b],
            )
            .expect("r");
            let options = SolverOptions::new(Method::LevenbergMarquardt, schedule)
                .with_linear_solver(linear)
                .with_max_iterations(50);
            let report = solve_simple(&mut q, &options).expect("solve");
            assert!(report.final_cost < 1e-8, "{schedule}: {report:?}");
            assert!(q.parameters(a)[0].is_finite());
        }
    }
}

/// y = a·exp(b·t) scaled by 1e4 on a 3-D block `(a, b, c)` whose `c` no residual sees: H has a
/// zero row and column there (like the σ of a fixed-scale Sim(3)).
#[derive(Debug)]
struct ScaledExpWithUnusedCoordinate {
    t: f64,
    y: f64,
}

impl ResidualFunction for ScaledExpWithUnusedCoordinate {
    fn residual_size(&self) -> usize {
        1
    }
    fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
        const SCALE: f64 = 1e4;
        let (a, b) = (p[0][0], p[0][1]);
        let e = (b * self.t).exp();
        r[0] = SCALE * (self.y - a * e);
        if let Some(j) = j {
            if let Some(j0) = j[0].as_deref_mut() {
                j0.copy_from_slice(&[-SCALE * e, -SCALE * a * self.t * e, 0.0]);
            }
        }
        true
    }
}

#[test]
fn ceres_lm_steps_through_a_coordinate_no_residual_sees_with_every_solver() {
    // The unused coordinate's pivot is its damping min_lm_diagonal/μ = 1e-6/μ, far below
    // 1e-14 of H's largest diagonal (≈ 1e8·Σe²): the dense Cholesky must accept it like the
    // sparse one (and like Ceres), so both take the same steps and reach the optimum quickly.
    let mut reports = Vec::new();
    for linear in [
        LinearSolverKind::DenseCholesky,
        LinearSolverKind::SparseCholesky,
    ] {
        let mut p = Problem::new();
        let id = p
            .add_parameter_block(&[1.0, 0.0, 5.0], Arc::new(Euclidean(3)))
            .expect("x");
        for k in 0..12 {
            let t = k as f64 * 0.25;
            p.add_residual_block(
                Box::new(ScaledExpWithUnusedCoordinate {
                    t,
                    y: TRUE_A * (TRUE_B * t).exp(),
                }),
                Information::Identity,
                RobustKernel::None,
                &[id],
            )
            .expect("r");
        }
        let options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres)
            .with_linear_solver(linear)
            .with_max_iterations(100);
        let report = solve_simple(&mut p, &options).expect("solve");
        let x = p.parameters(id);
        assert!((x[0] - TRUE_A).abs() < 1e-6, "{linear}: {x:?}");
        assert!((x[1] - TRUE_B).abs() < 1e-6, "{linear}: {x:?}");
        assert_eq!(x[2], 5.0, "{linear}: the unused coordinate does not move");
        assert!(
            report.iterations <= 30,
            "{linear}: {} iterations",
            report.iterations
        );
        assert!(
            report.termination.is_converged(),
            "{linear}: {:?}",
            report.termination
        );
        reports.push(report);
    }
    let (dense, sparse) = (&reports[0], &reports[1]);
    assert_eq!(dense.iterations, sparse.iterations);
    assert_eq!(dense.rejected_steps, sparse.rejected_steps);
    assert!((dense.final_cost - sparse.final_cost).abs() <= 1e-9 * sparse.final_cost.max(1e-300));
}

#[test]
fn already_optimal_terminates_at_once() {
    for options in all_configurations() {
        let (mut p, id) = exp_problem([TRUE_A, TRUE_B], false);
        let report = solve_simple(&mut p, &options).expect("solve");
        assert_eq!(report.iterations, 0, "{report:?}");
        assert!(report.termination.is_converged(), "{report:?}");
        assert_eq!(report.termination, Termination::GradientTolerance);
        assert_eq!(p.parameters(id), &[TRUE_A, TRUE_B]);
    }
}

#[test]
fn fixed_blocks_stay_fixed() {
    for options in all_configurations() {
        let mut p = Problem::new();
        let a = p
            .add_parameter_block(&[TRUE_A], Arc::new(Euclidean(1)))
            .expect("a");
        let b = p
            .add_parameter_block(&[0.1], Arc::new(Euclidean(1)))
            .expect("b");
        p.set_fixed(a, true);
        for i in 0..10 {
            let t = i as f64 * 0.2;
            let f = ExpSample {
                t,
                y: TRUE_A * (TRUE_B * t).exp(),
                split: true,
                numeric: false,
            };
            p.add_residual_block(
                Box::new(f),
                Information::Identity,
                RobustKernel::None,
                &[a, b],
            )
            .expect("r");
        }
        let report = solve_simple(&mut p, &options).expect("solve");
        assert_eq!(p.parameters(a), &[TRUE_A]);
        assert!((p.parameters(b)[0] - TRUE_B).abs() < 1e-7, "{report:?}");
        assert_eq!(report.tangent_dimension, 1);
        assert_eq!(report.free_parameter_blocks, 1);
    }
}

#[test]
fn inactive_residuals_are_skipped() {
    let (mut p, id) = exp_problem([1.0, 0.0], false);
    // A wild outlier, switched off.
    let outlier = p
        .add_residual_block(
            Box::new(ExpSample {
                t: 0.5,
                y: 100.0,
                split: false,
                numeric: false,
            }),
            Information::Identity,
            RobustKernel::None,
            &[id],
        )
        .expect("r");
    p.set_residual_active(outlier, false);
    let report = solve_simple(
        &mut p,
        &SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres),
    )
    .expect("solve");
    assert_eq!(report.residual_blocks, 20);
    assert!((p.parameters(id)[0] - TRUE_A).abs() < 1e-6);
}

/// e = x − 10 that cannot be evaluated beyond x = 5 (so steps get rejected).
#[derive(Debug)]
struct Bounded;

impl ResidualFunction for Bounded {
    fn residual_size(&self) -> usize {
        1
    }
    fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
        if p[0][0] > 5.0 {
            return false;
        }
        r[0] = p[0][0] - 10.0;
        if let Some(j) = j {
            if let Some(j0) = j[0].as_deref_mut() {
                j0[0] = 1.0;
            }
        }
        true
    }
}

fn bounded_problem() -> (Problem, ParameterBlockId) {
    let mut p = Problem::new();
    let id = p
        .add_parameter_block(&[0.0], Arc::new(Euclidean(1)))
        .expect("x");
    p.add_residual_block(
        Box::new(Bounded),
        Information::Identity,
        RobustKernel::None,
        &[id],
    )
    .expect("r");
    (p, id)
}

#[test]
fn ceres_lm_radius_sequence_by_hand() {
    // J = 1: Jacobi scale s = 1/(1+1) = 1/2, scaled diagonal clamp(s²·1) = 1/4, so the damped
    // step is δ = 10/(1 + 1/μ) from x = 0 (beyond 5 it is rejected: μ ← μ/ν, ν ← 2ν) and the
    // residual is linear, so an accepted step has ρ = 1 and μ ← μ/max(1/3, 1−(2ρ−1)³) = μ/(1/3).
    // μ = 1e4, 5e3, 1250, 156.25, 9.765625: δ ≥ 9 > 5, rejected (ν = 2, 4, 8, 16, 32);
    // μ = 0.30517578125: δ = 10/4.2768 = 2.338, accepted; μ = 0.30517578125/(1/3):
    // δ = 7.662/(1 + 1.0923) = 3.662 → x = 6.0, rejected (ν = 2); μ/2: δ = 2.406, accepted.
    let (mut p, _) = bounded_problem();
    let options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres)
        .with_linear_solver(LinearSolverKind::DenseCholesky);
    let report = solve_simple(&mut p, &options).expect("solve");
    let third = 1.0f64 / 3.0;
    let mu6 = 1e4 / 2.0 / 4.0 / 8.0 / 16.0 / 32.0;
    assert_eq!(mu6, 0.30517578125);
    let expected = [
        (1e4, false),
        (5e3, false),
        (1250.0, false),
        (156.25, false),
        (9.765625, false),
        (mu6, true),
        (mu6 / third, false),
        (mu6 / third / 2.0, true),
    ];
    for (k, (mu, accepted)) in expected.iter().enumerate() {
        let s = report.iteration_summaries[k];
        assert_eq!(s.lambda_or_radius, *mu, "iteration {}", k + 1);
        assert_eq!(s.step_accepted, *accepted, "iteration {}", k + 1);
    }
    let s6 = report.iteration_summaries[5];
    assert!((s6.rho - 1.0).abs() < 1e-12);
    assert!((s6.step_norm - 10.0 / (1.0 + 1.0 / mu6)).abs() < 1e-12);
}

#[test]
fn g2o_lm_lambda_sequence_by_hand() {
    // H = 1, b = 10 at x = 0, λ₀ = τ·max diag H = 1e-5. Trials δ = 10/(1+λ) are rejected while
    // δ > 5 (λ ← λν, ν ← 2ν): λ = 1e-5·2·4·8·16·32·64 = 20.97152 is the 7th trial, accepted with
    // ρ = (χ²_old − χ²_new)/(δ(λδ + b) + 1e-3) and λ ← λ·clamp(1 − (2ρ−1)³, 1/3, 2/3).
    let (mut p, id) = bounded_problem();
    let mut options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::G2o)
        .with_linear_solver(LinearSolverKind::DenseCholesky);
    options.max_iterations = 2;
    let report = solve_simple(&mut p, &options).expect("solve");
    let lambda = 1e-5 * 2.0 * 4.0 * 8.0 * 16.0 * 32.0 * 64.0;
    let delta = 10.0 / (1.0 + lambda);
    let chi_new = (delta - 10.0) * (delta - 10.0);
    let rho = (100.0 - chi_new) / (delta * (lambda * delta + 10.0) + 1e-3);
    let lambda1 = lambda * (1.0 - (2.0 * rho - 1.0f64).powi(3)).clamp(1.0 / 3.0, 2.0 / 3.0);
    let s1 = report.iteration_summaries[0];
    assert!(
        (s1.lambda_or_radius - lambda1).abs() <= 1e-12 * lambda1,
        "{s1:?} vs {lambda1}"
    );
    assert!((s1.rho - rho).abs() < 1e-9);
    assert_eq!(report.rejected_steps, 6);
    // Second iteration: from x = δ, b = 10 − δ, first trial accepted if δ₂ keeps x ≤ 5.
    let x1 = delta;
    let b = 10.0 - x1;
    let delta2 = b / (1.0 + lambda1);
    assert!(x1 + delta2 <= 5.0);
    let chi_old = b * b;
    let chi_new = (x1 + delta2 - 10.0).powi(2);
    let rho2 = (chi_old - chi_new) / (delta2 * (lambda1 * delta2 + b) + 1e-3);
    let lambda2 = lambda1 * (1.0 - (2.0 * rho2 - 1.0f64).powi(3)).clamp(1.0 / 3.0, 2.0 / 3.0);
    let s2 = report.iteration_summaries[1];
    assert!((s2.lambda_or_radius - lambda2).abs() <= 1e-12 * lambda2);
    assert!((p.parameters(id)[0] - (x1 + delta2)).abs() < 1e-12);
    assert_eq!(report.termination, Termination::MaxIterations);
}

#[test]
fn g2o_lm_initial_lambda_and_trial_limit() {
    // With a user λ₀ the first trial uses it; with only 3 trials the rejected iteration ends
    // the solve with NoProgress and x unchanged.
    let (mut p, id) = bounded_problem();
    let mut options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::G2o);
    options.initial_lambda = Some(1e-16);
    options.max_trials = 3;
    let report = solve_simple(&mut p, &options).expect("solve");
    assert_eq!(report.termination, Termination::NoProgress);
    assert_eq!(report.rejected_steps, 3);
    assert_eq!(p.parameters(id), &[0.0]);
    assert_eq!(
        report.iteration_summaries[0].lambda_or_radius,
        1e-16 * 2.0 * 4.0 * 8.0
    );
}

#[test]
fn orbslam_stop_rule_ends_slow_progress() {
    // a noisy fit: the optimum has a non-zero cost, so progress slows down instead of reaching
    // an exactly zero gradient.
    let mut p = Problem::new();
    let id = p
        .add_parameter_block(&[1.0, 0.0], Arc::new(Euclidean(2)))
        .expect("block");
    for i in 0..20 {
        let t = i as f64 * 0.1;
        let f = ExpSample {
            t,
            y: TRUE_A * (TRUE_B * t).exp() + 0.01 * (7.0 * i as f64).sin(),
            split: false,
            numeric: false,
        };
        p.add_residual_block(
            Box::new(f),
            Information::Identity,
            RobustKernel::None,
            &[id],
        )
        .expect("residual");
    }
    let mut options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::G2o);
    options.orbslam_stop_rule = true;
    options.max_iterations = 100;
    let report = solve_simple(&mut p, &options).expect("solve");
    assert_eq!(
        report.termination,
        Termination::FunctionTolerance,
        "{report:?}"
    );
    let n = report.iterations;
    // the last three iterations each decreased χ² by less than 0.1 %
    for s in &report.iteration_summaries[n - 3..] {
        let before = s.cost + s.cost_change;
        assert!(s.cost_change * 1e3 < before, "{s:?}");
    }
}

#[test]
fn ceres_dogleg_reuses_gauss_newton_point_on_rejection() {
    let (mut p, _) = bounded_problem();
    let mut options = SolverOptions::new(Method::Dogleg, Schedule::Ceres)
        .with_linear_solver(LinearSolverKind::DenseCholesky);
    options.max_iterations = 30;
    let report = solve_simple(&mut p, &options).expect("solve");
    // every rejection halves Δ and re-interpolates without a new factorisation: one GN solve
    // per accepted step (plus the first).
    assert!(report.rejected_steps > 0);
    assert!(
        report.linear_solves <= report.successful_steps + 1,
        "{} solves, {} successes",
        report.linear_solves,
        report.successful_steps
    );
    for w in report.iteration_summaries.windows(2) {
        if !w[0].step_accepted {
            assert_eq!(w[1].lambda_or_radius, w[0].lambda_or_radius / 2.0);
        }
    }
    assert!(report.final_cost < report.initial_cost);
}

#[test]
fn subspace_dogleg_needs_ceres_schedule_and_schur_is_unsupported() {
    let (mut p, _) = rosenbrock_problem();
    let err = solve_simple(
        &mut p,
        &SolverOptions::new(Method::SubspaceDogleg, Schedule::G2o),
    )
    .unwrap_err();
    assert_eq!(err, SolverError::SubspaceDoglegNeedsCeres(Schedule::G2o));
    let err = solve_simple(
        &mut p,
        &SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres)
            .with_linear_solver(LinearSolverKind::SparseSchur),
    )
    .unwrap_err();
    assert!(err.to_string().contains("sparse-schur"), "{err}");
}

#[test]
fn cancellation_from_the_observer_stops_within_one_iteration() {
    for options in all_configurations() {
        let (mut p, _) = rosenbrock_problem();
        let token = CancelToken::new();
        let inside = token.clone();
        let mut seen = 0usize;
        let mut observer = |s: &IterationSummary| {
            seen = s.iteration;
            if s.iteration == 1 {
                inside.cancel();
            }
        };
        let mut control = SolveControl::with_observer(&mut observer).cancel_with(token);
        let report = solve(&mut p, &options, &mut control).expect("solve");
        assert_eq!(report.termination, Termination::Cancelled, "{options:?}");
        assert!(report.iterations <= 2);
        assert!(seen <= 2);
        let c = evaluate_cost(&p).expect("cost");
        assert_eq!(c.cost, report.final_cost);
    }
}

#[test]
fn max_time_is_honoured() {
    let (mut p, _) = rosenbrock_problem();
    let mut options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres);
    options.max_time = Some(std::time::Duration::ZERO);
    let report = solve_simple(&mut p, &options).expect("solve");
    assert_eq!(report.termination, Termination::MaxTime);
    assert_eq!(report.iterations, 0);
}

#[test]
fn dense_and_sparse_solves_agree_on_a_chain() {
    // a 1-D chain x_{i+1} − x_i = 1 with x_0 fixed: solution x_i = i.
    #[derive(Debug)]
    struct Between;
    impl ResidualFunction for Between {
        fn residual_size(&self) -> usize {
            1
        }
        fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
            r[0] = (p[1][0] - p[0][0]).sinh() - 1f64.sinh();
            let c = (p[1][0] - p[0][0]).cosh();
            if let Some(j) = j {
                if let Some(a) = j[0].as_deref_mut() {
                    a[0] = -c;
                }
                if let Some(b) = j[1].as_deref_mut() {
                    b[0] = c;
                }
            }
            true
        }
    }
    let build = || {
        let mut p = Problem::new();
        let ids: Vec<_> = (0..30)
            .map(|i| {
                p.add_parameter_block(&[0.3 * i as f64], Arc::new(Euclidean(1)))
                    .expect("x")
            })
            .collect();
        p.set_fixed(ids[0], true);
        for w in ids.windows(2) {
            p.add_residual_block(
                Box::new(Between),
                Information::Isotropic(2.0),
                RobustKernel::None,
                w,
            )
            .expect("r");
        }
        (p, ids)
    };
    let mut results = Vec::new();
    for linear in [
        LinearSolverKind::DenseCholesky,
        LinearSolverKind::SparseCholesky,
    ] {
        let (mut p, ids) = build();
        let options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres)
            .with_linear_solver(linear);
        let report = solve_simple(&mut p, &options).expect("solve");
        assert!(report.termination.is_converged(), "{report:?}");
        if linear == LinearSolverKind::SparseCholesky {
            assert_eq!(report.symbolic_factorizations, 1);
            assert!(report.linear_solves > 1);
        }
        results.push(ids.iter().map(|&i| p.parameters(i)[0]).collect::<Vec<_>>());
    }
    for (i, (a, b)) in results[0].iter().zip(&results[1]).enumerate() {
        assert!((a - i as f64).abs() < 1e-6, "{i}: {a}");
        assert!((a - b).abs() < 1e-9);
    }
}

#[test]
fn report_serializes() {
    let (mut p, _) = rosenbrock_problem();
    let report =
        solve_simple(&mut p, &SolverOptions::new(Method::Dogleg, Schedule::G2o)).expect("solve");
    let json = serde_json::to_value(&report).expect("json");
    assert_eq!(json["method"], "dogleg");
    assert_eq!(json["schedule"], "g2o");
    assert!(json["termination"].is_string());
    assert!(json["time"]["total"].is_f64());
    assert_eq!(
        Termination::LinearSolverFailure.to_string(),
        "linear-solver-failure"
    );
}

/// r = A·x − b with a fixed 3×2 A: a linear least-squares problem, so the quadratic model is
/// exact.
#[derive(Debug)]
struct Linear;

// AᵀA is not diagonal, so g and the GN step are not parallel in the scaled variables.
const LINEAR_A: [[f64; 2]; 3] = [[3.0, 1.0], [0.5, 2.0], [1.0, -1.0]];
const LINEAR_B: [f64; 3] = [1.0, -2.0, 7.0];

impl ResidualFunction for Linear {
    fn residual_size(&self) -> usize {
        3
    }
    fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
        for i in 0..3 {
            r[i] = LINEAR_A[i][0] * p[0][0] + LINEAR_A[i][1] * p[0][1] - LINEAR_B[i];
        }
        if let Some(j) = j {
            if let Some(j0) = j[0].as_deref_mut() {
                for i in 0..3 {
                    j0[2 * i] = LINEAR_A[i][0];
                    j0[2 * i + 1] = LINEAR_A[i][1];
                }
            }
        }
        true
    }
}

fn linear_problem() -> (Problem, ParameterBlockId) {
    let mut p = Problem::new();
    let id = p
        .add_parameter_block(&[0.0, 0.0], Arc::new(Euclidean(2)))
        .expect("x");
    p.add_residual_block(
        Box::new(Linear),
        Information::Identity,
        RobustKernel::None,
        &[id],
    )
    .expect("r");
    (p, id)
}

#[test]
fn ceres_lm_on_a_linear_problem_triples_the_radius() {
    // ρ = 1 on a linear problem: μ ← μ/max(1/3, 1 − 1) = μ/(1/3) after each accepted step.
    let (mut p, _) = bounded_problem_without_bound();
    let report = solve_simple(
        &mut p,
        &SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres),
    )
    .expect("solve");
    let third = 1.0f64 / 3.0;
    let radii: Vec<f64> = report
        .iteration_summaries
        .iter()
        .map(|s| s.lambda_or_radius)
        .collect();
    assert_eq!(radii, vec![1e4, 1e4 / third, 1e4 / third / third]);
    assert!(report.iteration_summaries.iter().all(|s| s.step_accepted));
    // the third step is ≈ 10/(1e4·3e4) = 3.3e-8 ≤ ptol·(‖x‖ + ptol) ≈ 1e-7
    assert_eq!(report.termination, Termination::ParameterTolerance);
    assert!(report.iteration_summaries[2].step_norm < 1e-7);
}

/// e = x − 10, no bound.
fn bounded_problem_without_bound() -> (Problem, ParameterBlockId) {
    #[derive(Debug)]
    struct Shift;
    impl ResidualFunction for Shift {
        fn residual_size(&self) -> usize {
            1
        }
        fn evaluate(&self, p: &[&[f64]], r: &mut [f64], j: Option<JacobianSlots<'_, '_>>) -> bool {
            r[0] = p[0][0] - 10.0;
            if let Some(j) = j {
                if let Some(j0) = j[0].as_deref_mut() {
                    j0[0] = 1.0;
                }
            }
            true
        }
    }
    let mut p = Problem::new();
    let id = p
        .add_parameter_block(&[0.0], Arc::new(Euclidean(1)))
        .expect("x");
    p.add_residual_block(
        Box::new(Shift),
        Information::Identity,
        RobustKernel::None,
        &[id],
    )
    .expect("r");
    (p, id)
}

#[test]
fn subspace_dogleg_solves_the_two_dimensional_trust_region_problem_exactly() {
    // In 2-D the subspace span{g, z_GN} is the whole space, so the subspace step is the exact
    // trust-region minimiser: on a linear problem (exact model) its first step must decrease
    // the cost at least as much as the traditional dogleg step of the same radius.
    let first_cost = |method| {
        let (mut p, _) = linear_problem();
        let mut options = SolverOptions::new(method, Schedule::Ceres);
        options.initial_radius = 0.05;
        options.max_iterations = 1;
        let report = solve_simple(&mut p, &options).expect("solve");
        assert!(report.iteration_summaries[0].step_accepted);
        report.iteration_summaries[0].cost
    };
    let traditional = first_cost(Method::Dogleg);
    let subspace = first_cost(Method::SubspaceDogleg);
    assert!(
        subspace < traditional - 1e-9,
        "subspace {subspace} vs traditional {traditional}"
    );
    // and both reach the least-squares solution
    for method in [Method::Dogleg, Method::SubspaceDogleg] {
        let (mut p, id) = linear_problem();
        let mut options = SolverOptions::new(method, Schedule::Ceres);
        options.initial_radius = 0.05;
        solve_simple(&mut p, &options).expect("solve");
        let a = nalgebra::Matrix3x2::from_row_slice(&[3.0, 1.0, 0.5, 2.0, 1.0, -1.0]);
        let b = nalgebra::Vector3::from_row_slice(&LINEAR_B);
        let x = (a.transpose() * a).try_inverse().expect("full rank") * a.transpose() * b;
        let got = p.parameters(id);
        assert!(
            (got[0] - x[0]).abs() < 1e-6 && (got[1] - x[1]).abs() < 1e-6,
            "{got:?} {x:?}"
        );
    }
}
