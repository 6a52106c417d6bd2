//! The entry points: [`solve`], [`solve_simple`] and [`evaluate_cost`].

use std::sync::Arc;
use std::time::Instant;

use super::linear::{make_linear_solver, LinearSolverError};
use super::linearization::Linearizer;
use super::methods::{self, Engine};
use super::options::{Method, Schedule, SolverOptions};
use super::problem::Problem;
use super::report::{CostSummary, SolveControl, SolveReport, Termination, TimeSplit};

/// Why a solve could not run at all (a solve that ran reports its [`Termination`] instead).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolverError {
    /// Subspace dogleg exists only with Ceres' rules.
    #[error("subspace-dogleg exists only with the ceres schedule (got schedule '{0}')")]
    SubspaceDoglegNeedsCeres(Schedule),
    /// An option value is out of range.
    #[error("invalid solver option {field}: {reason}")]
    InvalidOption {
        /// The field name.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The linear solver could not be set up (unsupported kind, symbolic analysis failed).
    #[error("linear solver setup failed: {0}")]
    LinearSolver(#[from] LinearSolverError),
    /// The solve's worker thread pool could not be built.
    #[error("cannot build the pool of {threads} worker threads: {reason}")]
    ThreadPool {
        /// The requested thread count.
        threads: usize,
        /// The pool builder's error.
        reason: String,
    },
    /// The Ceres backend could not run (not built, options Ceres rejects, no chart).
    #[error(transparent)]
    Ceres(#[from] super::ceres::CeresError),
    /// Some residual block fails or is not finite at the initial values.
    #[error("the problem cannot be evaluated at its initial values (a residual failed or is not finite)")]
    InitialEvaluation,
}

fn validate(options: &SolverOptions) -> Result<(), SolverError> {
    if options.method == Method::SubspaceDogleg && options.schedule != Schedule::Ceres {
        return Err(SolverError::SubspaceDoglegNeedsCeres(options.schedule));
    }
    let non_negative = [
        ("function_tolerance", options.function_tolerance),
        ("gradient_tolerance", options.gradient_tolerance),
        ("parameter_tolerance", options.parameter_tolerance),
        ("tau", options.tau),
        ("min_relative_decrease", options.min_relative_decrease),
        ("min_radius", options.min_radius),
    ];
    for (field, value) in non_negative {
        if value.is_nan() || value < 0.0 || !value.is_finite() {
            return Err(SolverError::InvalidOption {
                field,
                reason: format!("must be a finite number ≥ 0, got {value}"),
            });
        }
    }
    let positive = [
        ("initial_radius", options.initial_radius),
        ("max_radius", options.max_radius),
        ("min_lm_diagonal", options.min_lm_diagonal),
        ("max_lm_diagonal", options.max_lm_diagonal),
    ];
    for (field, value) in positive {
        if value.is_nan() || value <= 0.0 {
            return Err(SolverError::InvalidOption {
                field,
                reason: format!("must be > 0, got {value}"),
            });
        }
    }
    if let Some(l) = options.initial_lambda {
        if l.is_nan() || l < 0.0 || !l.is_finite() {
            return Err(SolverError::InvalidOption {
                field: "initial_lambda",
                reason: format!("must be a finite number ≥ 0, got {l}"),
            });
        }
    }
    if options.max_trials == 0 {
        return Err(SolverError::InvalidOption {
            field: "max_trials",
            reason: "must be at least 1".into(),
        });
    }
    if options.threads == 0 {
        return Err(SolverError::InvalidOption {
            field: "threads",
            reason: "must be at least 1".into(),
        });
    }
    if options.max_consecutive_invalid_steps == 0 {
        return Err(SolverError::InvalidOption {
            field: "max_consecutive_invalid_steps",
            reason: "must be at least 1".into(),
        });
    }
    Ok(())
}

/// Minimises `½ Σ ρ(eᵀΩe)` over the free parameter blocks of `problem` and writes the result
/// back into it. The final values are always a finite, evaluated state (a failed or diverging
/// step is never applied). `control` carries an observer and a cancellation token.
pub fn solve(
    problem: &mut Problem,
    options: &SolverOptions,
    control: &mut SolveControl<'_>,
) -> Result<SolveReport, SolverError> {
    if let Some(ceres) = &options.ceres {
        return super::ceres::solve(problem, options, ceres, control);
    }
    let start = Instant::now();
    validate(options)?;
    let mut lin = Linearizer::new(problem);
    let pool = thread_pool(options.threads)?;
    if let Some(pool) = &pool {
        lin.enable_parallelism(pool.clone());
    }
    let mut x = vec![0.0; lin.ambient_dimension()];
    lin.gather(problem, &mut x);
    let t = Instant::now();
    let initial = lin
        .evaluate_cost(problem, &x)
        .ok_or(SolverError::InitialEvaluation)?;
    let initial_evaluation_time = t.elapsed();
    if lin.tangent_dimension() == 0 {
        return Ok(SolveReport {
            method: options.method,
            schedule: options.schedule,
            linear_solver: options.linear_solver,
            iterations: 0,
            successful_steps: 0,
            rejected_steps: 0,
            linear_solves: 0,
            symbolic_factorizations: 0,
            residual_evaluations: 1,
            jacobian_evaluations: 0,
            residual_blocks: lin.residual_count(),
            free_parameter_blocks: 0,
            tangent_dimension: 0,
            initial_cost: initial.cost,
            final_cost: initial.cost,
            initial_chi2: initial.chi2,
            final_chi2: initial.chi2,
            termination: Termination::GradientTolerance,
            time: TimeSplit {
                total: start.elapsed(),
                residual_evaluation: initial_evaluation_time,
                ..TimeSplit::default()
            },
            iteration_summaries: Vec::new(),
        });
    }
    let mut solver = make_linear_solver(options.linear_solver, lin.structure())?;
    if let Some(pool) = &pool {
        solver.use_thread_pool(pool.clone());
    }
    let (report, x, lin) = {
        let shared: &Problem = problem;
        let mut engine = Engine::new(shared, options, control, lin, solver, initial, start);
        engine.residual_time += initial_evaluation_time;
        let termination = match (options.method, options.schedule) {
            (Method::GaussNewton, _) => methods::gauss_newton::run(&mut engine),
            (Method::LevenbergMarquardt, Schedule::G2o) => {
                methods::levenberg_marquardt::run_g2o(&mut engine)
            }
            (Method::LevenbergMarquardt, Schedule::Ceres) => {
                let mut strategy =
                    methods::levenberg_marquardt::CeresLevenbergMarquardt::new(&engine);
                methods::trust_region::run(&mut engine, &mut strategy)
            }
            (Method::Dogleg, Schedule::G2o) => methods::dogleg::run_g2o(&mut engine),
            (Method::Dogleg, Schedule::Ceres) | (Method::SubspaceDogleg, _) => {
                let subspace = options.method == Method::SubspaceDogleg;
                let mut strategy = methods::dogleg::CeresDogleg::new(&engine, subspace);
                methods::trust_region::run(&mut engine, &mut strategy)
            }
        };
        engine.into_report(termination)
    };
    lin.scatter(&x, problem);
    Ok(report)
}

/// The solve-local pool of `threads` workers, or `None` for the single-threaded path.
fn thread_pool(threads: usize) -> Result<Option<Arc<rayon::ThreadPool>>, SolverError> {
    if threads <= 1 {
        return Ok(None);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("slamopt-solve-{i}"))
        .build()
        .map(|pool| Some(Arc::new(pool)))
        .map_err(|e| SolverError::ThreadPool {
            threads,
            reason: e.to_string(),
        })
}

/// [`solve`] without observer or cancellation.
pub fn solve_simple(
    problem: &mut Problem,
    options: &SolverOptions,
) -> Result<SolveReport, SolverError> {
    solve(problem, options, &mut SolveControl::none())
}

/// The cost `½Σρ(eᵀΩe)`, `χ² = Σ eᵀΩe` and the number of active residual blocks at the
/// problem's current values.
pub fn evaluate_cost(problem: &Problem) -> Result<CostSummary, SolverError> {
    let mut lin = Linearizer::new(problem);
    let mut x = vec![0.0; lin.ambient_dimension()];
    lin.gather(problem, &mut x);
    let e = lin
        .evaluate_cost(problem, &x)
        .ok_or(SolverError::InitialEvaluation)?;
    Ok(CostSummary {
        cost: e.cost,
        chi2: e.chi2,
        residual_blocks: lin.residual_count(),
    })
}
