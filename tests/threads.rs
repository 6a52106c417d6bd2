//! `threads` (`--threads N`): the parallel evaluation and Schur accumulation give bit-identical
//! H, g, S, final costs, iteration counts and final parameters for 1, 2, 3 and 4 threads, on
//! synthetic bundle adjustments (cameras first and points first with a Huber kernel, every
//! linear solver) and on a synthetic SE(2) pose graph with both residual conventions.

mod support;

use std::fmt::Write as _;
use std::sync::Arc;

use slamopt::problems::posegraph::{parse_g2o, ResidualConvention};
use slamopt::solver::linear::{LinearSolver, SchurComplement, SchurFactorization};
use slamopt::solver::linearization::Linearizer;
use slamopt::solver::{
    solve_simple, LinearSolverKind, Method, Problem, RobustKernel, Schedule, SolverOptions,
};
use support::ba::{points_first, synthetic_ba, Lcg};

/// A ring of SE(2) poses with odometry and every-fifth-pose loop closures, noisy start.
fn ring_pose_graph(poses: usize) -> String {
    let mut rng = Lcg(11);
    let mut text = String::new();
    let step = std::f64::consts::TAU / poses as f64;
    for i in 0..poses {
        let a = step * i as f64;
        let _ = writeln!(
            text,
            "VERTEX_SE2 {i} {} {} {}",
            10.0 * a.cos() + 0.3 * rng.next(),
            10.0 * a.sin() + 0.3 * rng.next(),
            a + std::f64::consts::FRAC_PI_2 + 0.1 * rng.next()
        );
    }
    let chord = 2.0 * 10.0 * (step / 2.0).sin();
    for i in 0..poses {
        let j = (i + 1) % poses;
        let _ = writeln!(
            text,
            "EDGE_SE2 {i} {j} {} {} {} 100 0 0 100 0 400",
            chord + 0.02 * rng.next(),
            0.02 * rng.next(),
            step + 0.01 * rng.next()
        );
        if i % 5 == 0 && i + 2 < poses {
            let k = i + 2;
            let (c, s) = (step.cos(), step.sin());
            // two chords: p_k in the frame of i
            let x = chord + chord * c;
            let y = chord * s;
            let _ = writeln!(
                text,
                "EDGE_SE2 {i} {k} {} {} {} 50 0 0 50 0 200",
                x + 0.02 * rng.next(),
                y + 0.02 * rng.next(),
                2.0 * step + 0.01 * rng.next()
            );
        }
    }
    text
}

fn pose_graph_problem(convention: ResidualConvention) -> Problem {
    let graph = parse_g2o(&ring_pose_graph(40), "ring.g2o").expect("parses");
    graph.build_problem(convention).expect("builds").problem
}

/// The values of all parameter blocks, as bits.
fn parameter_bits(problem: &Problem) -> Vec<u64> {
    problem
        .parameter_blocks()
        .iter()
        .flat_map(|b| b.values.iter().map(|v| v.to_bits()))
        .collect()
}

/// Solves a fresh copy of the problem with 1, 2, 3 and 4 threads; everything must match
/// threads = 1 bit for bit.
fn assert_thread_invariant(make: &dyn Fn() -> Problem, options: &SolverOptions) {
    let mut reference = None;
    for threads in [1, 2, 3, 4] {
        let mut problem = make();
        let options = options.clone().with_threads(threads);
        let report = solve_simple(&mut problem, &options).expect("solves");
        assert!(report.iterations > 1, "{report:?}");
        assert!(report.final_cost < report.initial_cost);
        let outcome = (
            report.final_cost.to_bits(),
            report.iterations,
            report.successful_steps,
            report.termination,
            parameter_bits(&problem),
        );
        match &reference {
            None => reference = Some(outcome),
            Some(expected) => {
                assert_eq!(
                    (expected.0, expected.1, expected.2, expected.3),
                    (outcome.0, outcome.1, outcome.2, outcome.3),
                    "threads {threads}, {} / {}",
                    options.method,
                    options.linear_solver
                );
                assert!(
                    expected.4 == outcome.4,
                    "threads {threads}: parameters differ"
                );
            }
        }
    }
}

#[test]
fn bundle_adjustment_is_bit_identical_for_every_thread_count() {
    let bal = synthetic_ba(7, 150, 3, 3.0);
    let cameras_first = || bal.to_problem().expect("problem").problem;
    let points_first = || points_first(&bal, RobustKernel::Huber { delta: 1.0 });
    for linear in [
        LinearSolverKind::SparseSchur,
        LinearSolverKind::DenseSchur,
        LinearSolverKind::SparseCholesky,
    ] {
        for method in [Method::LevenbergMarquardt, Method::Dogleg] {
            let options = SolverOptions::new(method, Schedule::Ceres)
                .with_linear_solver(linear)
                .with_max_iterations(15);
            assert_thread_invariant(&cameras_first, &options);
            assert_thread_invariant(&points_first, &options);
        }
    }
}

#[test]
fn pose_graph_is_bit_identical_for_every_thread_count() {
    for convention in [ResidualConvention::Log, ResidualConvention::G2o] {
        let make = || pose_graph_problem(convention);
        for (method, schedule) in [
            (Method::GaussNewton, Schedule::G2o),
            (Method::LevenbergMarquardt, Schedule::G2o),
            (Method::LevenbergMarquardt, Schedule::Ceres),
        ] {
            let options = SolverOptions::new(method, schedule).with_max_iterations(10);
            assert_thread_invariant(&make, &options);
        }
    }
}

fn bits(values: &[f64]) -> Vec<u64> {
    values.iter().map(|v| v.to_bits()).collect()
}

fn pool(threads: usize) -> Arc<rayon::ThreadPool> {
    Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool"),
    )
}

/// H, g, the cost and the Schur complement S of the parallel path equal the single-threaded
/// ones bit for bit, at the start and at a perturbed point, for 1 to 4 pool threads.
#[test]
fn parallel_linearization_and_schur_equal_the_sequential_ones() {
    let bal = synthetic_ba(6, 120, 9, 3.0);
    for problem in [
        bal.to_problem().expect("problem").problem,
        points_first(&bal, RobustKernel::Huber { delta: 1.0 }),
    ] {
        let mut sequential = Linearizer::new(&problem);
        let mut x = vec![0.0; sequential.ambient_dimension()];
        sequential.gather(&problem, &mut x);
        let expected_cost = sequential.evaluate_cost(&problem, &x).expect("cost");
        let expected = sequential.linearize(&problem, &x).expect("linearizes");
        let h = sequential.hessian.clone();
        let mut diagonal = vec![0.0; h.dimension()];
        h.diagonal(&mut diagonal);
        let damping: Vec<f64> = diagonal.iter().map(|d| 1e-3 * d + 1e-6).collect();
        let mut schur = SchurComplement::new(sequential.structure(), SchurFactorization::Sparse)
            .expect("schur");
        schur.factorize(&h, Some(&damping)).expect("factorizes");
        let expected_s = bits(&schur.reduced_system().values);
        let mut expected_step = vec![0.0; h.dimension()];
        schur
            .solve(&sequential.gradient, &mut expected_step)
            .expect("solves");
        for threads in 1..=4 {
            let mut parallel = Linearizer::new(&problem);
            parallel.enable_parallelism(pool(threads));
            assert!(parallel.is_parallel());
            let cost = parallel.evaluate_cost(&problem, &x).expect("cost");
            assert_eq!(cost.cost.to_bits(), expected_cost.cost.to_bits());
            assert_eq!(cost.chi2.to_bits(), expected_cost.chi2.to_bits());
            for _ in 0..2 {
                // twice: the buffers are reused
                let e = parallel.linearize(&problem, &x).expect("linearizes");
                assert_eq!(e.cost.to_bits(), expected.cost.to_bits());
                assert_eq!(bits(&parallel.hessian.values), bits(&h.values));
                assert_eq!(bits(&parallel.gradient), bits(&sequential.gradient));
            }
            let mut parallel_schur =
                SchurComplement::new(parallel.structure(), SchurFactorization::Sparse)
                    .expect("schur");
            parallel_schur.use_thread_pool(pool(threads));
            for _ in 0..2 {
                parallel_schur
                    .factorize(&parallel.hessian, Some(&damping))
                    .expect("factorizes");
                assert_eq!(bits(&parallel_schur.reduced_system().values), expected_s);
                let mut step = vec![0.0; h.dimension()];
                parallel_schur
                    .solve(&parallel.gradient, &mut step)
                    .expect("solves");
                assert_eq!(bits(&step), bits(&expected_step));
            }
        }
    }
}

/// A non-positive-definite point block is reported for the same (first) point as without
/// threads.
#[test]
fn parallel_schur_reports_the_first_indefinite_point() {
    let bal = synthetic_ba(5, 40, 5, 3.0);
    let problem = bal.to_problem().expect("problem").problem;
    let mut lin = Linearizer::new(&problem);
    let mut x = vec![0.0; lin.ambient_dimension()];
    lin.gather(&problem, &mut x);
    lin.linearize(&problem, &x).expect("linearizes");
    let mut h = lin.hessian.clone();
    let structure = lin.structure().clone();
    // break two point blocks (the 10th and 30th point): C = −I
    for point in [10usize, 30] {
        let block = structure.block_count() - bal.points.len() + point;
        let entry = structure.entries[structure.diagonal_entries[block]];
        let c = &mut h.values[entry.offset..entry.offset + 9];
        c.copy_from_slice(&[-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]);
    }
    let mut sequential =
        SchurComplement::new(&structure, SchurFactorization::Dense).expect("schur");
    let expected = sequential.factorize(&h, None).expect_err("indefinite");
    let mut parallel = SchurComplement::new(&structure, SchurFactorization::Dense).expect("schur");
    parallel.use_thread_pool(pool(3));
    let got = parallel.factorize(&h, None).expect_err("indefinite");
    assert_eq!(format!("{got:?}"), format!("{expected:?}"));
    let mut out = vec![0.0; h.dimension()];
    assert!(parallel.solve(&lin.gradient, &mut out).is_err());
}

#[test]
fn zero_threads_is_an_invalid_option() {
    let mut problem = pose_graph_problem(ResidualConvention::Log);
    let options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::G2o).with_threads(0);
    let err = solve_simple(&mut problem, &options).expect_err("rejected");
    assert!(err.to_string().contains("threads"), "{err}");
}
