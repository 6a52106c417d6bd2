//! Bundle adjustment on the real BAL problems of `$SLAMOPT_DATA/bal` with the engine and the
//! Schur complement solvers: Trafalgar 21-11315 with LM (Ceres schedule) reaches Ceres'
//! 30378.65 (± 0.01 %) within 10 iterations on dense-schur and sparse-schur, dogleg and
//! subspace dogleg reach ≤ 30378.65, Ladybug 49-7776 ends below 13409 with LM, Trafalgar 39 with
//! LM matches the Ceres cost recorded in `tests/data/ceres_bal_reference.json`. Skips with a
//! printed reason when the data is absent.

mod support;

use std::path::PathBuf;

use slamopt::problems::bal::BalProblem;
use slamopt::solver::{solve_simple, LinearSolverKind, Method, Schedule, SolverOptions};

fn bal_file(name: &str) -> Option<PathBuf> {
    support::shared_data(&format!("bal/{name}"))
}

/// Ceres 2.2.0's final cost on Trafalgar 21-11315 (LM, re-evaluated with the exact objective).
const TRAFALGAR_21_CERES: f64 = 30378.65;

/// Solves and returns (final cost from the report, cost re-evaluated on the BAL problem,
/// iterations).
fn run(bal: &BalProblem, method: Method, linear: LinearSolverKind) -> (f64, f64, usize) {
    let mut built = bal.to_problem().expect("builds");
    let options = SolverOptions::new(method, Schedule::Ceres).with_linear_solver(linear);
    let report = solve_simple(&mut built.problem, &options).expect("solves");
    let mut solved = bal.clone();
    solved.update_from_problem(&built);
    (report.final_cost, solved.cost(), report.iterations)
}

#[test]
fn trafalgar_21_lm_reaches_ceres_cost_within_10_iterations() {
    let Some(path) = bal_file("problem-21-11315-pre.txt") else {
        return;
    };
    let bal = BalProblem::read(&path).expect("valid BAL file");
    for linear in [LinearSolverKind::SparseSchur, LinearSolverKind::DenseSchur] {
        let (cost, exact, iterations) = run(&bal, Method::LevenbergMarquardt, linear);
        assert!(
            ((cost - TRAFALGAR_21_CERES) / TRAFALGAR_21_CERES).abs() < 1e-4,
            "{linear}: final cost {cost}"
        );
        assert!((exact - cost).abs() < 1e-9 * cost, "{exact} vs {cost}");
        assert!(iterations <= 10, "{linear}: {iterations} iterations");
    }
}

#[test]
fn trafalgar_21_dogleg_and_subspace_dogleg_reach_ceres_cost() {
    let Some(path) = bal_file("problem-21-11315-pre.txt") else {
        return;
    };
    let bal = BalProblem::read(&path).expect("valid BAL file");
    for method in [Method::Dogleg, Method::SubspaceDogleg] {
        let (cost, exact, _) = run(&bal, method, LinearSolverKind::SparseSchur);
        assert!(cost <= TRAFALGAR_21_CERES, "{method}: final cost {cost}");
        assert!((exact - cost).abs() < 1e-9 * cost, "{exact} vs {cost}");
    }
}

#[test]
fn ladybug_49_lm_ends_below_13409() {
    let Some(path) = bal_file("problem-49-7776-pre.txt") else {
        return;
    };
    let bal = BalProblem::read(&path).expect("valid BAL file");
    let (cost, exact, _) = run(
        &bal,
        Method::LevenbergMarquardt,
        LinearSolverKind::SparseSchur,
    );
    assert!(cost < 13409.0, "final cost {cost}");
    assert!((exact - cost).abs() < 1e-9 * cost, "{exact} vs {cost}");
}

#[test]
fn trafalgar_39_lm_matches_the_recorded_ceres_cost() {
    let Some(path) = bal_file("problem-39-18060-pre.txt") else {
        return;
    };
    // written by bench/bal_vs_ceres.py --write-reference
    let reference: serde_json::Value =
        serde_json::from_str(include_str!("data/ceres_bal_reference.json"))
            .expect("valid reference JSON");
    let runs = reference["problems"]["problem-39-18060-pre.txt"]["runs"]
        .as_array()
        .expect("runs");
    let ceres_lm = runs
        .iter()
        .find(|r| r["method"] == "lm" && r["linear_solver"] == "SPARSE_SCHUR")
        .and_then(|r| r["exact_final_cost"].as_f64())
        .expect("Ceres LM sparse-schur run");
    let bal = BalProblem::read(&path).expect("valid BAL file");
    let (cost, _, iterations) = run(
        &bal,
        Method::LevenbergMarquardt,
        LinearSolverKind::SparseSchur,
    );
    assert!(
        ((cost - ceres_lm) / ceres_lm).abs() < 1e-5,
        "slamopt {cost} vs Ceres {ceres_lm}"
    );
    assert!(iterations <= 50, "{iterations} iterations");
}
