//! Real Ceres Solver as a second backend of the engine (cargo feature `ceres`): the Ceres-only
//! options of a solve ([`CeresOptions`]) and their validation, the chart that puts slamopt's
//! manifold blocks into Ceres, and the reading of Ceres' report. The translation of a
//! [`Problem`](super::Problem) into a Ceres problem and the solve itself live in the
//! feature-gated submodule `backend`; without the feature a solve asking for Ceres fails with
//! [`CeresError::NotBuilt`].
//!
//! # The chart of a manifold block
//!
//! The `ceres-solver` crate exposes neither Ceres' `Manifold` nor `LocalParameterization`, so a
//! parameter block on a Lie group (SO(3), SE(2), SE(3), Sim(3)) enters Ceres as a plain vector
//! δ of its tangent size, starting at 0, around an *anchor* A (the block's value when the solve
//! starts): `x(δ) = exp(δ)·A`, the engine's own left-multiplicative `plus(A, δ)`. A residual
//! function's analytic Jacobian J is taken with respect to the perturbation ε of `exp(ε)·x`, so
//! the Jacobian handed to Ceres is `J·D(δ)` with the chart Jacobian `D(δ) = ∂ε/∂δ`, defined by
//! `exp(D(δ)·dδ)·exp(δ) = exp(δ + dδ)`: the left Jacobian of the group at δ (closed form for
//! SO(3) and SE(3), central differences of the group log for SE(2) and Sim(3)). Each solve (each
//! round of a task) re-anchors at the current estimate, so δ stays small. Euclidean blocks are
//! passed as their values (no chart), as Ceres' own BAL example does.
//!
//! Two consequences to keep in mind: Ceres' parameter tolerance compares a step with ‖δ‖ for
//! manifold blocks (not with the ambient values, as Ceres' own manifolds would), and Ceres'
//! Schur solvers choose their own elimination ordering (the crate cannot pass slamopt's
//! `marginalizable` flags).

use std::fmt;
use std::time::Duration;

use nalgebra::{DMatrix, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::options::{LinearSolverKind, Method, SolverOptions};
use super::problem::Problem;
use super::report::{SolveControl, SolveReport, Termination, TimeSplit};
use super::solve::SolverError;
use crate::geometry::se2::SE2;
use crate::geometry::{Sim3, Vector7, SE3, SO3};

#[cfg(feature = "ceres")]
mod backend;

/// Whether this build of slamopt carries the Ceres backend (cargo feature `ceres`).
pub const AVAILABLE: bool = cfg!(feature = "ceres");

/// Ceres' minimizer family.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CeresMinimizer {
    /// `TRUST_REGION` (Levenberg-Marquardt or dogleg).
    #[default]
    TrustRegion,
    /// `LINE_SEARCH` (steepest descent, nonlinear CG, BFGS, L-BFGS).
    LineSearch,
}

/// Ceres' trust-region strategy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CeresTrustRegionStrategy {
    /// `LEVENBERG_MARQUARDT`.
    LevenbergMarquardt,
    /// `DOGLEG`.
    Dogleg,
}

/// Ceres' dogleg variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CeresDoglegType {
    /// `TRADITIONAL_DOGLEG` (Powell).
    Traditional,
    /// `SUBSPACE_DOGLEG` (Byrd–Schnabel two-dimensional subspace).
    Subspace,
}

/// Ceres' line-search direction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CeresLineSearchDirection {
    /// `STEEPEST_DESCENT`.
    SteepestDescent,
    /// `NONLINEAR_CONJUGATE_GRADIENT` (Fletcher–Reeves, Ceres' default variant).
    NonlinearConjugateGradient,
    /// `LBFGS` (Ceres' default).
    #[default]
    Lbfgs,
    /// `BFGS`.
    Bfgs,
}

/// Ceres' line-search type.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CeresLineSearchType {
    /// `ARMIJO` (backtracking on sufficient decrease only).
    Armijo,
    /// `WOLFE` (strong Wolfe conditions; Ceres' default).
    #[default]
    Wolfe,
}

/// Ceres' linear solver types that the `ceres-solver` crate (built from its bundled sources:
/// Eigen, Eigen's sparse Cholesky, no SuiteSparse, no LAPACK, no CUDA) can run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CeresLinearSolver {
    /// `DENSE_QR`.
    DenseQr,
    /// `DENSE_NORMAL_CHOLESKY`.
    DenseNormalCholesky,
    /// `DENSE_SCHUR`.
    DenseSchur,
    /// `SPARSE_SCHUR`.
    SparseSchur,
    /// `SPARSE_NORMAL_CHOLESKY`.
    SparseNormalCholesky,
    /// `ITERATIVE_SCHUR` (Jacobi preconditioner).
    IterativeSchur,
    /// `CGNR` (Jacobi preconditioner).
    Cgnr,
}

impl CeresLinearSolver {
    /// The Ceres solver type matching one of slamopt's linear solvers.
    pub fn from_native(kind: LinearSolverKind) -> Self {
        match kind {
            LinearSolverKind::DenseCholesky => CeresLinearSolver::DenseNormalCholesky,
            LinearSolverKind::SparseCholesky => CeresLinearSolver::SparseNormalCholesky,
            LinearSolverKind::DenseSchur => CeresLinearSolver::DenseSchur,
            LinearSolverKind::SparseSchur => CeresLinearSolver::SparseSchur,
        }
    }

    /// Ceres' name (`DENSE_QR`...).
    pub fn ceres_name(&self) -> &'static str {
        match self {
            CeresLinearSolver::DenseQr => "DENSE_QR",
            CeresLinearSolver::DenseNormalCholesky => "DENSE_NORMAL_CHOLESKY",
            CeresLinearSolver::DenseSchur => "DENSE_SCHUR",
            CeresLinearSolver::SparseSchur => "SPARSE_SCHUR",
            CeresLinearSolver::SparseNormalCholesky => "SPARSE_NORMAL_CHOLESKY",
            CeresLinearSolver::IterativeSchur => "ITERATIVE_SCHUR",
            CeresLinearSolver::Cgnr => "CGNR",
        }
    }

    /// Whether Ceres solves the linear system iteratively (no dogleg with those).
    pub fn is_iterative(&self) -> bool {
        matches!(
            self,
            CeresLinearSolver::IterativeSchur | CeresLinearSolver::Cgnr
        )
    }
}

impl fmt::Display for CeresLinearSolver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.ceres_name())
    }
}

/// The Ceres-only options of a solve (design.md §1, "ceres-only"). Everything slamopt's own
/// options already say (iterations, tolerances, initial radius, time budget, threads, linear
/// solver, method) is taken from [`SolverOptions`](super::SolverOptions); these add what only
/// Ceres has. In a task's JSON configuration they are the object `"ceres"`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CeresOptions {
    /// `trust-region` (default) or `line-search`.
    pub minimizer: CeresMinimizer,
    /// `levenberg-marquardt` or `dogleg`; `None`: from the method (lm → LM, dl/sdl → dogleg).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trust_region_strategy: Option<CeresTrustRegionStrategy>,
    /// `traditional` or `subspace`; `None`: from the method (dl → traditional, sdl → subspace).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dogleg_type: Option<CeresDoglegType>,
    /// Line-search direction (`lbfgs` default, `bfgs`, `nonlinear-conjugate-gradient`,
    /// `steepest-descent`).
    pub line_search_direction: CeresLineSearchDirection,
    /// Line-search type (`wolfe` default, `armijo`).
    pub line_search_type: CeresLineSearchType,
    /// Ceres' linear solver type; `None`: the counterpart of slamopt's `linear_solver`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub linear_solver_type: Option<CeresLinearSolver>,
    /// Ceres' `num_threads`; `None`: slamopt's `threads`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub num_threads: Option<usize>,
    /// Ceres' `use_nonmonotonic_steps`.
    pub use_nonmonotonic_steps: bool,
    /// Ceres' `max_consecutive_nonmonotonic_steps` (default 5).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_consecutive_nonmonotonic_steps: Option<usize>,
}

/// What Ceres will run, once [`CeresOptions::plan`] has resolved the method and checked the
/// combination.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CeresPlan {
    /// The minimizer.
    pub minimizer: CeresMinimizer,
    /// Trust-region strategy (meaningful with the trust-region minimizer).
    pub trust_region_strategy: CeresTrustRegionStrategy,
    /// Dogleg variant (meaningful with the dogleg strategy).
    pub dogleg_type: CeresDoglegType,
    /// Line-search direction (meaningful with the line-search minimizer).
    pub line_search_direction: CeresLineSearchDirection,
    /// Line-search type.
    pub line_search_type: CeresLineSearchType,
    /// Linear solver type.
    pub linear_solver: CeresLinearSolver,
    /// Threads.
    pub num_threads: usize,
    /// Non-monotonic steps.
    pub use_nonmonotonic_steps: bool,
    /// Consecutive non-monotonic steps allowed.
    pub max_consecutive_nonmonotonic_steps: usize,
}

/// Why the Ceres backend could not run a solve.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CeresError {
    /// This build has no Ceres (cargo feature `ceres` off).
    #[error("backend \"ceres\" is not available in this build of slamopt (rebuild with `--features ceres`)")]
    NotBuilt,
    /// An option or a combination of options that Ceres rejects; names the option.
    #[error("ceres option {field}: {reason}")]
    InvalidOption {
        /// The option (`ceres.dogleg_type`, `method`...).
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A parameter block lives on a manifold the backend has no chart for.
    #[error("parameter block {block} lives on manifold {manifold}, which the Ceres backend has no chart for")]
    UnsupportedManifold {
        /// The block index.
        block: usize,
        /// The manifold's name.
        manifold: &'static str,
    },
    /// The `ceres-solver` crate refused to build the problem or the options.
    #[error("ceres-solver: {0}")]
    Crate(String),
}

impl CeresOptions {
    /// Whether every option is at its default (then a task's JSON leaves `"ceres"` out).
    pub fn is_default(&self) -> bool {
        *self == CeresOptions::default()
    }

    /// Resolves the method and checks the combination as Ceres would, before anything is built.
    /// `linear_solver` and `threads` are slamopt's settings, used where these options leave
    /// Ceres' counterparts unset.
    pub fn plan(
        &self,
        method: Method,
        linear_solver: LinearSolverKind,
        threads: usize,
    ) -> Result<CeresPlan, CeresError> {
        let invalid =
            |field: &'static str, reason: String| CeresError::InvalidOption { field, reason };
        let from_method = match method {
            Method::LevenbergMarquardt => Some((
                CeresTrustRegionStrategy::LevenbergMarquardt,
                CeresDoglegType::Traditional,
            )),
            Method::Dogleg => Some((
                CeresTrustRegionStrategy::Dogleg,
                CeresDoglegType::Traditional,
            )),
            Method::SubspaceDogleg => {
                Some((CeresTrustRegionStrategy::Dogleg, CeresDoglegType::Subspace))
            }
            Method::GaussNewton => None,
        };
        let (trust_region_strategy, dogleg_type) = match self.minimizer {
            CeresMinimizer::TrustRegion => {
                let Some((strategy, dogleg)) = from_method else {
                    return Err(invalid(
                        "method",
                        "gauss-newton has no Ceres counterpart with the trust-region minimizer \
                         (use lm, dl or sdl, or ceres.minimizer \"line-search\")"
                            .into(),
                    ));
                };
                if let Some(explicit) = self.trust_region_strategy {
                    if explicit != strategy {
                        return Err(invalid(
                            "ceres.trust_region_strategy",
                            format!("{explicit:?} contradicts method {method}"),
                        ));
                    }
                }
                if let Some(explicit) = self.dogleg_type {
                    if strategy != CeresTrustRegionStrategy::Dogleg {
                        return Err(invalid(
                            "ceres.dogleg_type",
                            format!("applies to the dogleg strategy only (method is {method})"),
                        ));
                    }
                    if explicit != dogleg {
                        return Err(invalid(
                            "ceres.dogleg_type",
                            format!("{explicit:?} contradicts method {method}"),
                        ));
                    }
                }
                (strategy, dogleg)
            }
            CeresMinimizer::LineSearch => {
                if self.trust_region_strategy.is_some() || self.dogleg_type.is_some() {
                    return Err(invalid(
                        "ceres.minimizer",
                        "line-search takes no trust_region_strategy or dogleg_type".into(),
                    ));
                }
                (
                    CeresTrustRegionStrategy::LevenbergMarquardt,
                    CeresDoglegType::Traditional,
                )
            }
        };
        if self.minimizer == CeresMinimizer::LineSearch
            && matches!(
                self.line_search_direction,
                CeresLineSearchDirection::Bfgs | CeresLineSearchDirection::Lbfgs
            )
            && self.line_search_type != CeresLineSearchType::Wolfe
        {
            return Err(invalid(
                "ceres.line_search_type",
                "Ceres needs the wolfe line search for the bfgs and lbfgs directions".into(),
            ));
        }
        let linear_solver = self
            .linear_solver_type
            .unwrap_or_else(|| CeresLinearSolver::from_native(linear_solver));
        if self.minimizer == CeresMinimizer::TrustRegion
            && trust_region_strategy == CeresTrustRegionStrategy::Dogleg
            && linear_solver.is_iterative()
        {
            return Err(invalid(
                "ceres.linear_solver_type",
                format!(
                    "Ceres' dogleg needs a factorising linear solver, not {}",
                    linear_solver.ceres_name()
                ),
            ));
        }
        let num_threads = self.num_threads.unwrap_or(threads);
        if num_threads == 0 {
            return Err(invalid("ceres.num_threads", "must be at least 1".into()));
        }
        let max_consecutive_nonmonotonic_steps =
            self.max_consecutive_nonmonotonic_steps.unwrap_or(5);
        if max_consecutive_nonmonotonic_steps == 0 {
            return Err(invalid(
                "ceres.max_consecutive_nonmonotonic_steps",
                "must be at least 1".into(),
            ));
        }
        Ok(CeresPlan {
            minimizer: self.minimizer,
            trust_region_strategy,
            dogleg_type,
            line_search_direction: self.line_search_direction,
            line_search_type: self.line_search_type,
            linear_solver,
            num_threads,
            use_nonmonotonic_steps: self.use_nonmonotonic_steps,
            max_consecutive_nonmonotonic_steps,
        })
    }
}

/// Solves `problem` with real Ceres: [`CeresOptions`] for what only Ceres has, `options` for
/// the rest (iterations, tolerances, radius, time budget, threads, linear solver, method). The
/// result is written back into `problem`; the report's costs are slamopt's own objective
/// evaluated before and after. Cancellation is honoured before the solve starts only (the crate
/// has no iteration callbacks), and the observer is not called.
pub fn solve(
    problem: &mut Problem,
    options: &SolverOptions,
    ceres: &CeresOptions,
    control: &mut SolveControl<'_>,
) -> Result<SolveReport, SolverError> {
    #[cfg(feature = "ceres")]
    {
        backend::solve_with_ceres(problem, options, ceres, control)
    }
    #[cfg(not(feature = "ceres"))]
    {
        let _ = (problem, options, ceres, control);
        Err(SolverError::Ceres(CeresError::NotBuilt))
    }
}

/// How a parameter block enters Ceres (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Chart {
    /// ℝⁿ: the values themselves.
    Identity,
    /// SO(3), `x = exp(δ)·A`.
    So3,
    /// SE(3), `x = exp(δ)·A`, δ = `[ω, υ]`.
    Se3,
    /// SE(2), `x = exp(δ)·A`.
    Se2,
    /// SE(2) with the right update (`SE2RightManifold`), `x = A·exp(δ)`.
    Se2Right,
    /// SE(2) with g2o's world-frame increment (`SE2G2oManifold`), `x = A ⊞ δ`: D = I.
    Se2G2o,
    /// Sim(3), `x = exp(δ)·A` with `Sim3::exp` (or `Sim3::exp_g2o`); σ ignored with a fixed
    /// scale.
    Sim3 {
        /// The g2o exponential (`Sim3G2oManifold`).
        g2o_exp: bool,
        /// σ ignored (`fix_scale`).
        fix_scale: bool,
    },
}

impl Chart {
    /// The chart of a manifold, from its name and sizes (`None`: no chart known).
    pub fn for_manifold(name: &str, ambient: usize, tangent: usize) -> Option<Chart> {
        if name.starts_with('R') && ambient == tangent {
            return Some(Chart::Identity);
        }
        match name {
            "SO3" => Some(Chart::So3),
            "SE3" => Some(Chart::Se3),
            "SE2" => Some(Chart::Se2),
            "SE2-right" => Some(Chart::Se2Right),
            "SE2-g2o" => Some(Chart::Se2G2o),
            "Sim3" => Some(Chart::Sim3 {
                g2o_exp: false,
                fix_scale: false,
            }),
            "Sim3(fixed scale)" => Some(Chart::Sim3 {
                g2o_exp: false,
                fix_scale: true,
            }),
            "Sim3-g2o" => Some(Chart::Sim3 {
                g2o_exp: true,
                fix_scale: false,
            }),
            "Sim3-g2o(fixed scale)" => Some(Chart::Sim3 {
                g2o_exp: true,
                fix_scale: true,
            }),
            _ => None,
        }
    }

    /// The chart Jacobian `D(δ)` (tangent × tangent, column-major nalgebra), with
    /// `exp(D(δ)·dδ)·exp(δ) = exp(δ + dδ)`; `None` for the identity chart (D = I).
    pub fn jacobian(&self, delta: &[f64]) -> Option<DMatrix<f64>> {
        match *self {
            Chart::Identity => None,
            Chart::So3 => {
                let j = SO3::left_jacobian(&Vector3::from_column_slice(&delta[..3]));
                Some(DMatrix::from_fn(3, 3, |r, c| j[(r, c)]))
            }
            Chart::Se3 => {
                let j = SE3::left_jacobian(&Vector6::from_column_slice(&delta[..6]));
                Some(DMatrix::from_fn(6, 6, |r, c| j[(r, c)]))
            }
            Chart::Se2 => Some(numeric_left_jacobian(
                delta,
                3,
                |d| {
                    let v = Vector3::from_column_slice(d);
                    SE2::exp(&v)
                },
                |a, b| (a * b.inverse()).log().as_slice().to_vec(),
            )),
            // A·exp(δ + dδ) = A·exp(δ)·exp(D·dδ): D is the right Jacobian, here by central
            // differences of log(exp(δ)⁻¹·exp(δ ± h·e_k)) (the left form on the inverses).
            Chart::Se2Right => Some(numeric_left_jacobian(
                delta,
                3,
                |d| {
                    let v = Vector3::from_column_slice(d);
                    SE2::exp(&v)
                },
                |a, b| (b.inverse() * a).log().as_slice().to_vec(),
            )),
            Chart::Se2G2o => Some(DMatrix::identity(3, 3)),
            Chart::Sim3 { g2o_exp, fix_scale } => {
                let exp = move |d: &[f64]| {
                    let mut v = Vector7::from_column_slice(d);
                    if fix_scale {
                        v[6] = 0.0;
                    }
                    if g2o_exp {
                        Sim3::exp_g2o(&v)
                    } else {
                        Sim3::exp(&v)
                    }
                };
                let log = move |a: Sim3, b: Sim3| {
                    let relative = a * b.inverse();
                    let v = if g2o_exp {
                        relative.log_g2o()
                    } else {
                        relative.log()
                    };
                    v.as_slice().to_vec()
                };
                Some(numeric_left_jacobian(delta, 7, exp, log))
            }
        }
    }
}

/// `D[:, k] = (log(exp(δ + h·e_k)·exp(δ)⁻¹) − log(exp(δ − h·e_k)·exp(δ)⁻¹)) / 2h`.
fn numeric_left_jacobian<G: Copy>(
    delta: &[f64],
    size: usize,
    exp: impl Fn(&[f64]) -> G,
    relative_log: impl Fn(G, G) -> Vec<f64>,
) -> DMatrix<f64> {
    const STEP: f64 = 1e-6;
    let base = exp(&delta[..size]);
    let mut jacobian = DMatrix::zeros(size, size);
    let mut shifted = delta[..size].to_vec();
    for k in 0..size {
        shifted[k] = delta[k] + STEP;
        let plus = relative_log(exp(&shifted), base);
        shifted[k] = delta[k] - STEP;
        let minus = relative_log(exp(&shifted), base);
        shifted[k] = delta[k];
        for r in 0..size {
            jacobian[(r, k)] = (plus[r] - minus[r]) / (2.0 * STEP);
        }
    }
    jacobian
}

/// What slamopt reads from Ceres' full report text: the `summary` accessors of the crate give
/// costs and step counts, but neither the termination type nor the time split.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParsedCeresReport {
    /// The termination, mapped onto slamopt's.
    pub termination: Termination,
    /// Preprocessor (setup), residual-only and Jacobian evaluations, linear solver, total.
    pub time: TimeSplit,
    /// Residual-only evaluations (the count after the time).
    pub residual_evaluations: usize,
    /// Jacobian evaluations.
    pub jacobian_evaluations: usize,
    /// Linear solves.
    pub linear_solves: usize,
}

/// Reads the `Termination:` line and the `Time (in seconds):` block of Ceres'
/// `Summary::FullReport()`.
pub fn parse_full_report(text: &str) -> ParsedCeresReport {
    let termination = text
        .lines()
        .find_map(|line| line.trim_start().strip_prefix("Termination:"))
        .map(|rest| termination_of(rest.trim()))
        .unwrap_or(Termination::NoProgress);
    let mut time = TimeSplit::default();
    let mut counts = [0usize; 3];
    let mut in_time_block = false;
    for line in text.lines() {
        let trimmed = line.trim();
        if trimmed.starts_with("Time (in seconds)") {
            in_time_block = true;
            continue;
        }
        if !in_time_block {
            continue;
        }
        // "<label>   <seconds> (<count>)"
        let entry = |label: &str| -> Option<(Duration, usize)> {
            let rest = trimmed.strip_prefix(label)?.trim();
            let mut words = rest.split_whitespace();
            let seconds = words
                .next()?
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)?;
            let count = words
                .next()
                .and_then(|w| w.trim_matches(|c| c == '(' || c == ')').parse().ok())
                .unwrap_or(0);
            Some((Duration::from_secs_f64(seconds), count))
        };
        let seconds = |label: &str| entry(label).map(|(d, _)| d);
        if let Some(d) = seconds("Preprocessor") {
            time.setup = d;
        } else if let Some((d, n)) = entry("Residual only evaluation") {
            time.residual_evaluation = d;
            counts[0] = n;
        } else if let Some((d, n)) = entry("Jacobian & residual evaluation") {
            time.jacobian_evaluation = d;
            counts[1] = n;
        } else if let Some((d, n)) = entry("Linear solver") {
            time.linear_solve = d;
            counts[2] = n;
        } else if let Some(d) = seconds("Total") {
            time.total = d;
        }
    }
    ParsedCeresReport {
        termination,
        time,
        residual_evaluations: counts[0],
        jacobian_evaluations: counts[1],
        linear_solves: counts[2],
    }
}

/// Maps Ceres' termination line (`CONVERGENCE (Function tolerance reached. ...)`).
fn termination_of(line: &str) -> Termination {
    let lower = line.to_ascii_lowercase();
    if lower.contains("function tolerance") {
        Termination::FunctionTolerance
    } else if lower.contains("gradient tolerance") {
        Termination::GradientTolerance
    } else if lower.contains("parameter tolerance") {
        Termination::ParameterTolerance
    } else if lower.contains("maximum number of iterations") {
        Termination::MaxIterations
    } else if lower.contains("maximum solver time") {
        Termination::MaxTime
    } else if lower.contains("linear solver") {
        Termination::LinearSolverFailure
    } else if lower.starts_with("convergence") {
        // e.g. "No non-constant parameter blocks found."
        Termination::GradientTolerance
    } else {
        Termination::NoProgress
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::lie::{
        SE2G2oManifold, SE2Manifold, SE2RightManifold, SE3Manifold, SO3Manifold, Sim3G2oManifold,
        Sim3Manifold,
    };
    use crate::solver::Manifold;

    /// `x(δ + h·e_k)` against `plus(x(δ), D(δ)·h·e_k)`: the chart Jacobian is right when the
    /// two agree to O(h²).
    fn check_chart(manifold: &dyn Manifold, anchor: &[f64], delta: &[f64]) {
        let t = manifold.tangent_size();
        let a = manifold.ambient_size();
        let chart = Chart::for_manifold(manifold.name(), a, t).expect("chart known");
        let d = chart.jacobian(delta).expect("not the identity chart");
        let mut x = vec![0.0; a];
        manifold.plus(anchor, delta, &mut x);
        let h = 1e-5;
        for k in 0..t {
            let mut shifted = delta.to_vec();
            shifted[k] += h;
            let mut direct = vec![0.0; a];
            manifold.plus(anchor, &shifted, &mut direct);
            let step: Vec<f64> = (0..t).map(|r| d[(r, k)] * h).collect();
            let mut through_jacobian = vec![0.0; a];
            manifold.plus(&x, &step, &mut through_jacobian);
            let error: f64 = direct
                .iter()
                .zip(&through_jacobian)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max);
            assert!(
                error < 1e-8,
                "{} column {k}: chart Jacobian off by {error}",
                manifold.name()
            );
        }
        // At this δ the chart Jacobian is far from the identity, so D = I would fail above.
        let off_identity = (0..t)
            .flat_map(|r| (0..t).map(move |c| (r, c)))
            .map(|(r, c)| (d[(r, c)] - if r == c { 1.0 } else { 0.0 }).abs())
            .fold(0.0, f64::max);
        assert!(
            off_identity > 0.05,
            "{}: δ too small for the test",
            manifold.name()
        );
    }

    #[test]
    fn chart_jacobians_match_the_group() {
        let delta6 = [0.3, -0.2, 0.5, 0.4, -1.1, 0.7];
        let se3 = SE3::exp(&Vector6::new(0.1, 0.7, -0.4, 2.0, -1.0, 0.5)).to_storage();
        check_chart(&SE3Manifold, &se3, &delta6);
        let so3 = SO3Manifold::to_storage(&SO3::exp(&Vector3::new(-0.6, 0.2, 0.9)));
        check_chart(&SO3Manifold, &so3, &delta6[..3]);
        let se2 = [1.0, -2.0, 0.8];
        check_chart(&SE2Manifold, &se2, &[0.4, -0.3, 0.6]);
        let sim3 = Sim3::exp(&Vector7::from_column_slice(&[
            0.1, 0.7, -0.4, 2.0, -1.0, 0.5, 0.3,
        ]))
        .to_storage();
        let delta7 = [0.3, -0.2, 0.5, 0.4, -1.1, 0.7, -0.25];
        check_chart(&Sim3Manifold { fix_scale: false }, &sim3, &delta7);
        check_chart(&Sim3Manifold { fix_scale: true }, &sim3, &delta7);
        check_chart(&Sim3G2oManifold { fix_scale: false }, &sim3, &delta7);
    }

    #[test]
    fn se2_pose_graph_charts_match_their_updates() {
        check_chart(&SE2RightManifold, &[1.0, -2.0, 0.8], &[0.4, -0.3, 0.6]);
        // g2o's increment is additive: D = I, and plus(plus(A, δ), dδ) = plus(A, δ + dδ).
        let chart = Chart::for_manifold("SE2-g2o", 3, 3).expect("chart known");
        let d = chart.jacobian(&[0.4, -0.3, 0.6]).expect("a Jacobian");
        assert_eq!(d, DMatrix::identity(3, 3));
        let mut x = [0.0; 3];
        SE2G2oManifold.plus(&[1.0, -2.0, 0.8], &[0.4, -0.3, 0.6], &mut x);
        let mut y = [0.0; 3];
        SE2G2oManifold.plus(&x, &[0.1, 0.2, -0.3], &mut y);
        let mut z = [0.0; 3];
        SE2G2oManifold.plus(&[1.0, -2.0, 0.8], &[0.5, -0.1, 0.3], &mut z);
        for (a, b) in y.iter().zip(&z) {
            assert!((a - b).abs() < 1e-12, "{y:?} vs {z:?}");
        }
    }

    #[test]
    fn euclidean_blocks_need_no_chart() {
        assert_eq!(Chart::for_manifold("R3", 3, 3), Some(Chart::Identity));
        assert_eq!(Chart::for_manifold("Rn", 9, 9), Some(Chart::Identity));
        assert_eq!(Chart::Identity.jacobian(&[1.0, 2.0, 3.0]), None);
        assert_eq!(Chart::for_manifold("Sphere", 3, 2), None);
    }

    #[test]
    fn plan_follows_the_method_and_rejects_what_ceres_rejects() {
        let options = CeresOptions::default();
        let plan = options
            .plan(Method::SubspaceDogleg, LinearSolverKind::SparseSchur, 2)
            .unwrap();
        assert_eq!(plan.trust_region_strategy, CeresTrustRegionStrategy::Dogleg);
        assert_eq!(plan.dogleg_type, CeresDoglegType::Subspace);
        assert_eq!(plan.linear_solver, CeresLinearSolver::SparseSchur);
        assert_eq!(plan.num_threads, 2);
        let plan = options
            .plan(
                Method::LevenbergMarquardt,
                LinearSolverKind::DenseCholesky,
                1,
            )
            .unwrap();
        assert_eq!(
            plan.trust_region_strategy,
            CeresTrustRegionStrategy::LevenbergMarquardt
        );
        assert_eq!(plan.linear_solver, CeresLinearSolver::DenseNormalCholesky);

        let field = |options: &CeresOptions, method| match options
            .plan(method, LinearSolverKind::SparseSchur, 1)
            .unwrap_err()
        {
            CeresError::InvalidOption { field, .. } => field,
            other => panic!("unexpected {other:?}"),
        };
        assert_eq!(field(&options, Method::GaussNewton), "method");
        let dogleg_on_lm = CeresOptions {
            dogleg_type: Some(CeresDoglegType::Subspace),
            ..CeresOptions::default()
        };
        assert_eq!(
            field(&dogleg_on_lm, Method::LevenbergMarquardt),
            "ceres.dogleg_type"
        );
        assert_eq!(field(&dogleg_on_lm, Method::Dogleg), "ceres.dogleg_type");
        let iterative = CeresOptions {
            linear_solver_type: Some(CeresLinearSolver::IterativeSchur),
            ..CeresOptions::default()
        };
        assert_eq!(
            field(&iterative, Method::Dogleg),
            "ceres.linear_solver_type"
        );
        iterative
            .plan(Method::LevenbergMarquardt, LinearSolverKind::SparseSchur, 1)
            .unwrap();
        let armijo_lbfgs = CeresOptions {
            minimizer: CeresMinimizer::LineSearch,
            line_search_type: CeresLineSearchType::Armijo,
            ..CeresOptions::default()
        };
        assert_eq!(
            field(&armijo_lbfgs, Method::GaussNewton),
            "ceres.line_search_type"
        );
        let armijo_sd = CeresOptions {
            line_search_direction: CeresLineSearchDirection::SteepestDescent,
            ..armijo_lbfgs
        };
        armijo_sd
            .plan(Method::GaussNewton, LinearSolverKind::SparseSchur, 1)
            .unwrap();
    }

    #[test]
    fn options_parse_from_json() {
        let options: CeresOptions = serde_json::from_str(
            r#"{"minimizer": "line-search", "line_search_direction": "bfgs",
                "linear_solver_type": "dense-qr", "use_nonmonotonic_steps": true}"#,
        )
        .unwrap();
        assert_eq!(options.minimizer, CeresMinimizer::LineSearch);
        assert_eq!(
            options.line_search_direction,
            CeresLineSearchDirection::Bfgs
        );
        assert_eq!(options.linear_solver_type, Some(CeresLinearSolver::DenseQr));
        let err = serde_json::from_str::<CeresOptions>(r#"{"dogleg": "subspace"}"#).unwrap_err();
        assert!(err.to_string().contains("unknown field `dogleg`"), "{err}");
    }

    #[test]
    fn full_report_termination_and_times_are_read() {
        let text = "\
Solver Summary (v 2.2.0-eigen-(3.4.0)-no_lapack-eigensparse)

                                     Original                  Reduced
Linear solver          SPARSE_SCHUR              SPARSE_SCHUR

Cost:
Initial                          4.185660e+06
Final                            3.037865e+04

Time (in seconds):
Preprocessor                         0.012345

  Residual only evaluation           0.020000 (8)
  Jacobian & residual evaluation     0.150000 (9)
  Linear solver                      0.300000 (8)
Minimizer                            0.500000

Postprocessor                        0.000100
Total                                0.512445

Termination:                      CONVERGENCE (Function tolerance reached. |cost_change|/cost: 1.2e-07 <= 1.000000e-06)
";
        let parsed = parse_full_report(text);
        assert_eq!(parsed.termination, Termination::FunctionTolerance);
        assert_eq!(parsed.time.setup, Duration::from_secs_f64(0.012345));
        assert_eq!(parsed.time.linear_solve, Duration::from_secs_f64(0.3));
        assert_eq!(
            parsed.time.jacobian_evaluation,
            Duration::from_secs_f64(0.15)
        );
        assert_eq!(
            parsed.time.residual_evaluation,
            Duration::from_secs_f64(0.02)
        );
        assert_eq!(parsed.time.total, Duration::from_secs_f64(0.512445));
        assert_eq!(
            (
                parsed.residual_evaluations,
                parsed.jacobian_evaluations,
                parsed.linear_solves
            ),
            (8, 9, 8)
        );
        let no_convergence = "Termination:                      NO_CONVERGENCE (Maximum number of iterations reached. Number of iterations: 5.)";
        assert_eq!(
            parse_full_report(no_convergence).termination,
            Termination::MaxIterations
        );
    }
}
