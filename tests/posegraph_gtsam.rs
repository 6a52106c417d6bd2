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
//!   reached the LM optimum (the engine's g2o-style GN keeps stepping and does converge there);
//! - tinyGrid3D, MIT, ais2klinik and sphere_bignoise_vertex3 (no README numbers): every method
//!   that reaches the converged GTSAM / g2o optimum from the odometry start must reach it to
//!   1e-4, g2o's LM schedule must reproduce real g2o's 100th iterate, and the rest (local
//!   minima, linear convergence, divergence) must end honestly: finite, no NaN, no panic.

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

// The four graphs the data README gives no numbers for (tinyGrid3D, MIT, ais2klinik,
// sphere_bignoise_vertex3). GTSAM numbers: `tests/posegraph_gtsam_reference.json`; g2o numbers:
// real g2o (g2opy 2.3.0, `python3 bench/posegraph_g2opy_check.py FILE ITERATIONS ALGORITHM`).

/// g2o's χ² optimum of tinyGrid3D (g2o Gauss-Newton and dogleg agree).
const TINY_GRID_G2O_CHI2: f64 = 6.727881074913916;
/// g2o's χ² at MIT's stationary point reached by g2o's Gauss-Newton and dogleg.
const MIT_G2O_CHI2: f64 = 770.6635017899437;
/// g2o's Levenberg-Marquardt χ² on MIT after exactly 100 iterations (its own stationary point).
const MIT_G2O_LM_100: f64 = 526.3310383509071;
/// g2o's χ² optimum of ais2klinik (g2o Gauss-Newton and dogleg agree).
const AIS2KLINIK_G2O_CHI2: f64 = 172.81557930711057;
/// g2o's Levenberg-Marquardt χ² on ais2klinik after exactly 100 iterations (still far from the
/// optimum: g2o's λ schedule crawls there, and so must the g2o schedule here).
const AIS2KLINIK_G2O_LM_100: f64 = 18918.043712679;
/// The lowest ½Σ eᵀΩe known on MIT: GTSAM's tight LM started from this engine's g2o-schedule
/// LM result (GTSAM's LM from the odometry start stops in the 385.12 local minimum).
const MIT_LOWEST_KNOWN_COST: f64 = 20.60347352039671;

/// Asserts an outcome is honest: finite estimate and cost, the cost not above `initial` and
/// not below `lowest` (a cost under the lowest known minimum would be a wrong cost), and a
/// termination that is a real stop reason.
fn assert_honest(label: &str, outcome: &Outcome, initial: f64, lowest: f64) {
    assert!(outcome.parameters_finite, "{label}: non-finite estimate");
    assert!(outcome.value.is_finite(), "{label}: cost {}", outcome.value);
    assert!(
        outcome.value <= initial,
        "{label}: cost {} above the initial {initial}",
        outcome.value
    );
    assert!(
        outcome.value >= lowest * (1.0 - 1e-4),
        "{label}: cost {} below the lowest known minimum {lowest}",
        outcome.value
    );
    assert!(
        !matches!(
            outcome.termination,
            Termination::Cancelled | Termination::MaxTime
        ),
        "{label}: {}",
        outcome.termination
    );
}

/// Solves `file` with each of `configs` and asserts each reaches `reference` to 1e-4.
fn each_reaches(
    dir: &std::path::Path,
    file: &str,
    convention: ResidualConvention,
    configs: &[(Method, Schedule)],
    reference: f64,
) {
    for &(method, schedule) in configs {
        let outcome = solve_file(dir, file, convention, method, schedule);
        assert_reaches(
            &format!("{file} {convention} {method}/{schedule}"),
            &outcome,
            reference,
            1e-4,
        );
    }
}

fn assert_reaches(label: &str, outcome: &Outcome, reference: f64, tolerance: f64) {
    let relative = (outcome.value - reference).abs() / reference;
    eprintln!(
        "{label}: {:.9} vs {reference} (rel {relative:.1e}), {} iterations, {}",
        outcome.value, outcome.iterations, outcome.termination
    );
    assert!(
        relative < tolerance && outcome.parameters_finite,
        "{label}: {} vs {reference} ({})",
        outcome.value,
        outcome.termination
    );
}

#[test]
fn tiny_grid_3d_parity() {
    check_parity(
        "tinyGrid3D",
        reference_error("tinyGrid3D"),
        TINY_GRID_G2O_CHI2,
    );
}

/// MIT has several stationary points on the way from its odometry start (385.12, where GTSAM's
/// LM, Gauss-Newton and the g2o dogleg end; 1065.5 and 238.5 for the Ceres-schedule methods;
/// ≤ 20.60, which GTSAM's LM confirms from a better start). Gauss-Newton and the g2o dogleg
/// must reach GTSAM's and g2o's optimum; g2o's LM schedule must reproduce real g2o's 100th
/// iterate; the rest must end honestly.
#[test]
fn mit_reaches_the_reference_optima_where_the_method_does() {
    let Some(dir) = data_dir() else { return };
    let gtsam = reference_error("MIT");
    let initial = reference_value("MIT", "lm", "initial_error");
    let gn_and_g2o_dogleg = [
        (Method::GaussNewton, Schedule::G2o),
        (Method::Dogleg, Schedule::G2o),
    ];
    each_reaches(
        &dir,
        "MIT",
        ResidualConvention::Log,
        &gn_and_g2o_dogleg,
        gtsam,
    );
    each_reaches(
        &dir,
        "MIT",
        ResidualConvention::G2o,
        &gn_and_g2o_dogleg,
        MIT_G2O_CHI2,
    );
    let lm = solve_file(
        &dir,
        "MIT",
        ResidualConvention::G2o,
        Method::LevenbergMarquardt,
        Schedule::G2o,
    );
    assert_reaches("MIT g2o lm/g2o vs real g2o", &lm, MIT_G2O_LM_100, 1e-6);
    for (method, schedule) in [
        (Method::LevenbergMarquardt, Schedule::G2o),
        (Method::LevenbergMarquardt, Schedule::Ceres),
        (Method::Dogleg, Schedule::Ceres),
        (Method::SubspaceDogleg, Schedule::Ceres),
    ] {
        let outcome = solve_file(&dir, "MIT", ResidualConvention::Log, method, schedule);
        let label = format!("MIT log {method}/{schedule}");
        eprintln!(
            "{label}: {:.9} after {} iterations, {}",
            outcome.value, outcome.iterations, outcome.termination
        );
        assert_honest(&label, &outcome, initial, MIT_LOWEST_KNOWN_COST);
    }
}

/// ais2klinik: the Ceres LM and Gauss-Newton reach GTSAM's converged optimum (GTSAM's default
/// LM stops at 86.601, 2.2e-3 above it); g2o's Gauss-Newton and dogleg optimum is reached with
/// `--residual g2o`, and g2o's LM schedule reproduces real g2o's slow 100th iterate. The
/// Ceres dogleg converges linearly here (its GN point is regularised by μ·D² with μ ≥ 1e-8,
/// as in Ceres): after 100 iterations it must be within 1e-2 and still descending honestly.
#[test]
fn ais2klinik_reaches_the_reference_optima_where_the_method_does() {
    let Some(dir) = data_dir() else { return };
    let gtsam = reference_error("ais2klinik");
    let initial = reference_value("ais2klinik", "lm", "initial_error");
    each_reaches(
        &dir,
        "ais2klinik",
        ResidualConvention::Log,
        &[
            (Method::LevenbergMarquardt, Schedule::Ceres),
            (Method::GaussNewton, Schedule::G2o),
        ],
        gtsam,
    );
    each_reaches(
        &dir,
        "ais2klinik",
        ResidualConvention::G2o,
        &[
            (Method::Dogleg, Schedule::G2o),
            (Method::GaussNewton, Schedule::G2o),
        ],
        AIS2KLINIK_G2O_CHI2,
    );
    let lm = solve_file(
        &dir,
        "ais2klinik",
        ResidualConvention::G2o,
        Method::LevenbergMarquardt,
        Schedule::G2o,
    );
    assert_reaches(
        "ais2klinik g2o lm/g2o vs real g2o",
        &lm,
        AIS2KLINIK_G2O_LM_100,
        1e-6,
    );
    let dogleg = solve_file(
        &dir,
        "ais2klinik",
        ResidualConvention::Log,
        Method::Dogleg,
        Schedule::Ceres,
    );
    assert_reaches("ais2klinik log dogleg/ceres", &dogleg, gtsam, 1e-2);
    assert_honest("ais2klinik log dogleg/ceres", &dogleg, initial, gtsam);
}

/// sphere_bignoise_vertex3: Gauss-Newton's first step from the odometry start raises the cost
/// to GTSAM's first GN iterate; with GTSAM's stop rule GN must report `Diverged` with the step
/// unapplied. A short LM run must descend with a finite estimate (the graph needs hundreds of
/// iterations; GTSAM's converged LM ends at 3.758e6, a local minimum: this engine's Ceres LM
/// reaches 3.6026e6 in 122 iterations).
#[test]
fn sphere_bignoise_gauss_newton_diverges_honestly() {
    let Some(dir) = data_dir() else { return };
    let file = "sphere_bignoise_vertex3";
    let graph = read_g2o(&dir.join(format!("{file}.g2o"))).expect("file parses");
    let mut built = graph
        .build_problem(ResidualConvention::Log)
        .expect("problem builds");
    let one_step = SolverOptions::new(Method::GaussNewton, Schedule::G2o).with_max_iterations(1);
    let report = solve_simple(&mut built.problem, &one_step).expect("solve runs");
    let gtsam_first = reference_value(file, "gn_first_iterate", "final_error");
    let relative = (report.final_cost - gtsam_first).abs() / gtsam_first;
    eprintln!(
        "{file} GN first iterate: {} vs GTSAM {gtsam_first} (rel {relative:.1e}); initial {}",
        report.final_cost, report.initial_cost
    );
    assert!(relative < 1e-4, "{file}: first GN iterate");
    assert!(report.final_cost > report.initial_cost, "{file}: GN climbs");

    let mut built = graph
        .build_problem(ResidualConvention::Log)
        .expect("problem builds");
    let mut gtsam_rule = SolverOptions::new(Method::GaussNewton, Schedule::G2o);
    gtsam_rule.stop_on_cost_increase = true;
    let report = solve_simple(&mut built.problem, &gtsam_rule).expect("solve runs");
    assert_eq!(report.termination, Termination::Diverged, "{file}: GN");
    assert_eq!(report.successful_steps, 0, "{file}: step not applied");
    assert_eq!(report.final_cost, report.initial_cost, "{file}: unchanged");

    let mut built = graph
        .build_problem(ResidualConvention::Log)
        .expect("problem builds");
    let short =
        SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres).with_max_iterations(10);
    let report = solve_simple(&mut built.problem, &short).expect("solve runs");
    let all_finite = built
        .problem
        .parameter_blocks()
        .iter()
        .all(|b| b.values.iter().all(|v| v.is_finite()));
    eprintln!(
        "{file} LM/ceres 10 iterations: {} → {}, {}",
        report.initial_cost, report.final_cost, report.termination
    );
    assert!(all_finite, "{file}: finite estimate");
    assert_eq!(report.termination, Termination::MaxIterations);
    // GTSAM's default LM needs 72 iterations to reach 3.761e6; ten Ceres-LM iterations
    // must at least cut the odometry cost by an order of magnitude.
    assert!(
        report.final_cost.is_finite() && report.final_cost < 0.1 * report.initial_cost,
        "{file}: LM from {} to {}",
        report.initial_cost,
        report.final_cost
    );
}
