//! GTSAM / g2o parity of the pose-graph problems on the real graphs of
//! `$SLAMOPT_DATA/posegraph` (default `../shared/data`; skipped with a printed reason when
//! absent).
//!
//! - `--residual log` must reach GTSAM 4.3.0's optimum (½ Σ eᵀΩe, the data README's "GTSAM err")
//!   and `--residual g2o` g2o's χ² (Σ eᵀΩe, the README's "g2o χ²"), to relative 1e-4, with
//!   LM (g2o and Ceres schedules), dogleg (both), subspace dogleg and Gauss-Newton;
//! - torus3D, cubicle and city10000 must reach the converged GTSAM optima (tight-tolerance LM)
//!   of `tests/posegraph_gtsam_reference.json` (written by
//!   `bench/posegraph_vs_gtsam_reference.py`);
//! - Gauss-Newton from the odometry start on torus3D and cubicle: with GTSAM's stop rule
//!   (`stop_on_cost_increase`) it must end `Diverged` (the first step raises the cost), the
//!   step unapplied; with g2o's always-step rule its first iterate must equal
//!   GTSAM's (the cost rises, which is where GTSAM's GN stops); the full run must end without
//!   panic or NaN, and unless it reports `Diverged` / `LinearSolverFailure` it must have
//!   reached the LM optimum (the engine's g2o-style GN keeps stepping and does converge there).

mod support;

use std::path::PathBuf;

use slamopt::problems::posegraph::{read_g2o, ResidualConvention};
use slamopt::solver::{solve_simple, Method, Schedule, SolverOptions, Termination};

fn data_dir() -> Option<PathBuf> {
    support::shared_data("posegraph")
}

/// The configurations every parity file is solved with.
const CONFIGS: [(Method, Schedule); 6] = [
    (Method::LevenbergMarquardt, Schedule::G2o),
    (Method::LevenbergMarquardt, Schedule::Ceres),
    (Method::Dogleg, Schedule::G2o),
    (Method::Dogleg, Schedule::Ceres),
    (Method::SubspaceDogleg, Schedule::Ceres),
    (Method::GaussNewton, Schedule::G2o),
];

fn options(method: Method, schedule: Schedule) -> SolverOptions {
    let mut options = SolverOptions::new(method, schedule).with_max_iterations(100);
    if schedule == Schedule::G2o {
        // g2o itself runs a fixed number of iterations; stop once the cost stalls.
        options.function_tolerance = 1e-10;
    }
    options
}

struct Outcome {
    value: f64,
    iterations: usize,
    termination: Termination,
    parameters_finite: bool,
}

/// Solves `file` and returns ½Σ eᵀΩe (log) or Σ eᵀΩe (g2o).
fn solve_file(
    dir: &std::path::Path,
    file: &str,
    convention: ResidualConvention,
    method: Method,
    schedule: Schedule,
) -> Outcome {
    let graph = read_g2o(&dir.join(format!("{file}.g2o"))).expect("file parses");
    let mut built = graph.build_problem(convention).expect("problem builds");
    let report = solve_simple(&mut built.problem, &options(method, schedule)).expect("solve runs");
    let parameters_finite = built
        .problem
        .parameter_blocks()
        .iter()
        .all(|b| b.values.iter().all(|v| v.is_finite()));
    Outcome {
        value: match convention {
            ResidualConvention::Log => report.final_cost,
            ResidualConvention::G2o => report.final_chi2,
        },
        iterations: report.iterations,
        termination: report.termination,
        parameters_finite,
    }
}

/// Asserts every configuration reaches both references (GTSAM err for log, g2o χ² for g2o).
fn check_parity(file: &str, gtsam_error: f64, g2o_chi2: f64) {
    let Some(dir) = data_dir() else { return };
    let mut failures = Vec::new();
    for (convention, reference) in [
        (ResidualConvention::Log, gtsam_error),
        (ResidualConvention::G2o, g2o_chi2),
    ] {
        for (method, schedule) in CONFIGS {
            let outcome = solve_file(&dir, file, convention, method, schedule);
            let relative = (outcome.value - reference).abs() / reference;
            eprintln!(
                "{file} {convention} {method}/{schedule}: {:.9} vs {reference} (rel {relative:.1e}), \
                 {} iterations, {}",
                outcome.value, outcome.iterations, outcome.termination
            );
            if relative.is_nan() || relative >= 1e-4 || !outcome.parameters_finite {
                failures.push(format!(
                    "{convention} {method}/{schedule}: {} vs {reference} ({})",
                    outcome.value, outcome.termination
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{file}: {failures:#?}");
}

#[test]
fn sphere2500_parity() {
    check_parity("sphere2500", 675.70096, 727.149247);
}

#[test]
fn parking_garage_parity() {
    check_parity("parking-garage", 0.6341924, 1.2386839);
}

#[test]
fn small_grid_3d_parity() {
    check_parity("smallGrid3D", 517.92533, 458.15379);
}

#[test]
fn m3500_parity() {
    check_parity("M3500", 68.957439, 137.91295);
}

#[test]
fn intel_parity() {
    check_parity("intel", 22.502117, 45.004696);
}

#[test]
fn ring_parity() {
    check_parity("ring", 5.581551, 11.163101);
}

/// A number from the GTSAM reference file: `files.<file>.<run>.<key>`.
fn reference_value(file: &str, run: &str, key: &str) -> f64 {
    let reference: serde_json::Value =
        serde_json::from_str(include_str!("posegraph_gtsam_reference.json"))
            .expect("reference JSON parses");
    reference["files"][file][run][key]
        .as_f64()
        .unwrap_or_else(|| panic!("reference files.{file}.{run}.{key} missing"))
}

fn reference_error(file: &str) -> f64 {
    reference_value(file, "lm_tight", "final_error")
}

/// The held-back graphs against this repository's own GTSAM reference run.
fn check_reference(file: &str, configs: &[(Method, Schedule)]) {
    let Some(dir) = data_dir() else { return };
    let reference = reference_error(file);
    for &(method, schedule) in configs {
        let outcome = solve_file(&dir, file, ResidualConvention::Log, method, schedule);
        let relative = (outcome.value - reference).abs() / reference;
        eprintln!(
            "{file} log {method}/{schedule}: {:.9} vs GTSAM {reference} (rel {relative:.1e}), \
             {} iterations, {}",
            outcome.value, outcome.iterations, outcome.termination
        );
        assert!(
            relative < 1e-4 && outcome.parameters_finite,
            "{file} {method}/{schedule}: {} vs GTSAM {reference} ({})",
            outcome.value,
            outcome.termination
        );
    }
}

#[test]
fn torus3d_reaches_gtsam_optimum() {
    check_reference(
        "torus3D",
        &[
            (Method::LevenbergMarquardt, Schedule::Ceres),
            (Method::Dogleg, Schedule::Ceres),
        ],
    );
}

#[test]
fn cubicle_reaches_gtsam_optimum() {
    check_reference(
        "cubicle",
        &[
            (Method::LevenbergMarquardt, Schedule::Ceres),
            (Method::Dogleg, Schedule::Ceres),
        ],
    );
}

#[test]
fn city10000_reaches_gtsam_optimum() {
    check_reference(
        "city10000",
        &[
            (Method::LevenbergMarquardt, Schedule::Ceres),
            (Method::Dogleg, Schedule::Ceres),
            (Method::GaussNewton, Schedule::G2o),
        ],
    );
}

#[test]
fn gauss_newton_from_odometry_on_torus3d_and_cubicle() {
    let Some(dir) = data_dir() else { return };
    for file in ["torus3D", "cubicle"] {
        let graph = read_g2o(&dir.join(format!("{file}.g2o"))).expect("file parses");
        // One Gauss-Newton step: the same (worse) iterate GTSAM's GN stops at.
        let mut built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem builds");
        let one_step =
            SolverOptions::new(Method::GaussNewton, Schedule::G2o).with_max_iterations(1);
        let report = solve_simple(&mut built.problem, &one_step).expect("solve runs");
        let gtsam_first = reference_value(file, "gn_first_iterate", "final_error");
        let relative = (report.final_cost - gtsam_first).abs() / gtsam_first;
        eprintln!(
            "{file} GN first iterate: {} vs GTSAM {gtsam_first} (rel {relative:.1e}); initial {}",
            report.final_cost, report.initial_cost
        );
        assert!(
            relative < 1e-4,
            "{file}: first GN iterate {} vs GTSAM {gtsam_first}",
            report.final_cost
        );
        assert!(
            report.final_cost > report.initial_cost,
            "{file}: the first GN step raises the cost"
        );

        // With GTSAM's rule (stop when the error increases) GN stops at once, reporting
        // divergence, with the step not applied.
        let mut built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem builds");
        let mut gtsam_rule = SolverOptions::new(Method::GaussNewton, Schedule::G2o);
        gtsam_rule.stop_on_cost_increase = true;
        let report = solve_simple(&mut built.problem, &gtsam_rule).expect("solve runs");
        assert_eq!(
            report.termination,
            Termination::Diverged,
            "{file}: GN, GTSAM's rule"
        );
        assert_eq!(
            report.successful_steps, 0,
            "{file}: the diverging step is not applied"
        );
        assert_eq!(
            report.final_cost, report.initial_cost,
            "{file}: estimate unchanged"
        );
        let all_finite = built
            .problem
            .parameter_blocks()
            .iter()
            .all(|b| b.values.iter().all(|v| v.is_finite()));
        assert!(all_finite, "{file}: parameters stay finite");

        // g2o's GN always takes its step: it climbs first, then must either report a failure
        // or recover to the optimum — never return NaN.
        let outcome = solve_file(
            &dir,
            file,
            ResidualConvention::Log,
            Method::GaussNewton,
            Schedule::G2o,
        );
        eprintln!(
            "{file} GN: {} after {} iterations, cost {}",
            outcome.termination, outcome.iterations, outcome.value
        );
        assert!(outcome.parameters_finite, "{file}: non-finite parameters");
        assert!(!outcome.value.is_nan(), "{file}: NaN cost returned");
        if !matches!(
            outcome.termination,
            Termination::Diverged | Termination::LinearSolverFailure
        ) {
            let optimum = reference_error(file);
            assert!(
                (outcome.value - optimum).abs() / optimum < 1e-4,
                "{file}: Gauss-Newton ended with {} at cost {}, neither a reported failure nor \
                 the optimum {optimum}",
                outcome.termination,
                outcome.value
            );
        }
    }
}
