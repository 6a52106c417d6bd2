//! The Ceres solve (cargo feature `ceres`): translates a [`Problem`] into a `ceres-solver`
//! problem — one cost function per active residual block with slamopt's analytic (or
//! slamopt-differentiated numeric) Jacobians, whitened by the square root of the information
//! matrix, Ceres' stock Huber / Cauchy / Tukey losses (the same ρ as slamopt's kernels), fixed
//! blocks held constant and manifold blocks through the chart of the parent module — solves it
//! and writes the result back.

use std::sync::Arc;
use std::time::Instant;

use ceres_solver::loss::LossFunction;
use ceres_solver::nlls_problem::NllsProblem;
use ceres_solver::parameter_block::{ParameterBlock as CeresBlock, ParameterBlockOrIndex};
use ceres_solver::solver::{
    DoglegType, LineSearchDirectionType, LineSearchType, LinearSolverType, LoggingType,
    MinimizerType, SolverOptions as CeresSolverOptions, TrustRegionStrategyType,
};
use ceres_solver::CostFunctionType;
use nalgebra::{DMatrix, SymmetricEigen};

use super::{
    parse_full_report, CeresDoglegType, CeresError, CeresLineSearchDirection, CeresLineSearchType,
    CeresLinearSolver, CeresMinimizer, CeresOptions, CeresPlan, CeresTrustRegionStrategy, Chart,
};
use crate::solver::kernel::RobustKernel;
use crate::solver::options::SolverOptions;
use crate::solver::problem::{Differentiation, Information, Manifold, Problem, ResidualFunction};
use crate::solver::report::{SolveControl, SolveReport, Termination, TimeSplit};
use crate::solver::solve::{evaluate_cost, SolverError};

/// A parameter block as Ceres sees it: its chart around the anchor.
struct BlockLink {
    chart: Chart,
    anchor: Vec<f64>,
    manifold: Arc<dyn Manifold>,
    ambient: usize,
    tangent: usize,
}

impl BlockLink {
    /// The ambient value at Ceres' parameter vector `values`.
    fn ambient_at(&self, values: &[f64]) -> Vec<f64> {
        match self.chart {
            Chart::Identity => values.to_vec(),
            _ => {
                let mut out = vec![0.0; self.ambient];
                self.manifold.plus(&self.anchor, values, &mut out);
                out
            }
        }
    }

    /// Ceres' starting vector: the values (identity chart) or δ = 0.
    fn initial(&self) -> Vec<f64> {
        match self.chart {
            Chart::Identity => self.anchor.clone(),
            _ => vec![0.0; self.tangent],
        }
    }
}

/// `W` with `WᵀW = Ω`, applied to residuals and Jacobians.
enum Whitening {
    Identity,
    Scalar(f64),
    Matrix(DMatrix<f64>),
}

impl Whitening {
    fn of(information: &Information) -> Self {
        match information {
            Information::Identity => Whitening::Identity,
            Information::Isotropic(w) => Whitening::Scalar(w.max(0.0).sqrt()),
            Information::Full(omega) => {
                // Ω = V Λ Vᵀ → W = Λ^½ Vᵀ (eigenvalues clamped at 0: a PSD Ω is fine).
                let eigen = SymmetricEigen::new(omega.clone());
                let mut w = eigen.eigenvectors.transpose();
                for (r, lambda) in eigen.eigenvalues.iter().enumerate() {
                    let root = lambda.max(0.0).sqrt();
                    w.row_mut(r).scale_mut(root);
                }
                Whitening::Matrix(w)
            }
        }
    }

    fn residual(&self, e: &[f64], out: &mut [f64]) {
        match self {
            Whitening::Identity => out.copy_from_slice(e),
            Whitening::Scalar(s) => out.iter_mut().zip(e).for_each(|(o, v)| *o = s * v),
            Whitening::Matrix(w) => {
                for (r, o) in out.iter_mut().enumerate() {
                    *o = (0..e.len()).map(|c| w[(r, c)] * e[c]).sum();
                }
            }
        }
    }

    fn jacobian(&self, j: DMatrix<f64>) -> DMatrix<f64> {
        match self {
            Whitening::Identity => j,
            Whitening::Scalar(s) => j * *s,
            Whitening::Matrix(w) => w * j,
        }
    }
}

/// Everything a residual block's cost function needs.
struct ResidualLink<'p> {
    function: &'p dyn ResidualFunction,
    residual_size: usize,
    params: Vec<usize>,
    whitening: Whitening,
}

impl ResidualLink<'_> {
    /// Ceres' cost function body: residuals and the requested Jacobians at Ceres' `values`.
    fn evaluate(
        &self,
        links: &[BlockLink],
        values: &[&[f64]],
        residuals: &mut [f64],
        jacobians: Option<&mut [Option<&mut [&mut [f64]]>]>,
    ) -> bool {
        let m = self.residual_size;
        let ambient: Vec<Vec<f64>> = self
            .params
            .iter()
            .zip(values)
            .map(|(&p, v)| links[p].ambient_at(v))
            .collect();
        let refs: Vec<&[f64]> = ambient.iter().map(Vec::as_slice).collect();
        let wanted: Vec<bool> = match &jacobians {
            Some(slots) => slots.iter().map(Option::is_some).collect(),
            None => vec![false; self.params.len()],
        };
        let mut error = vec![0.0; m];
        let mut raw: Vec<Vec<f64>> = self
            .params
            .iter()
            .zip(&wanted)
            .map(|(&p, &w)| {
                if w {
                    vec![0.0; m * links[p].tangent]
                } else {
                    Vec::new()
                }
            })
            .collect();
        let ok = if !wanted.iter().any(|&w| w) {
            self.function.evaluate(&refs, &mut error, None)
        } else {
            match self.function.differentiation() {
                Differentiation::Analytic => {
                    let mut slots: Vec<Option<&mut [f64]>> = raw
                        .iter_mut()
                        .zip(&wanted)
                        .map(|(v, &w)| if w { Some(v.as_mut_slice()) } else { None })
                        .collect();
                    self.function
                        .evaluate(&refs, &mut error, Some(&mut slots[..]))
                }
                Differentiation::Numeric { step } => {
                    self.function.evaluate(&refs, &mut error, None)
                        && self.numeric_jacobians(links, &ambient, &wanted, step, &mut raw)
                }
            }
        };
        if !ok || error.iter().any(|v| !v.is_finite()) {
            return false;
        }
        self.whitening.residual(&error, residuals);
        let Some(slots) = jacobians else {
            return true;
        };
        for (i, slot) in slots.iter_mut().enumerate() {
            let Some(rows) = slot else {
                continue;
            };
            let link = &links[self.params[i]];
            let t = link.tangent;
            let mut j = self
                .whitening
                .jacobian(DMatrix::from_row_slice(m, t, &raw[i]));
            if let Some(d) = link.chart.jacobian(values[i]) {
                j *= d;
            }
            for (r, row) in rows.iter_mut().enumerate() {
                for (c, value) in row.iter_mut().enumerate() {
                    *value = j[(r, c)];
                }
            }
            if j.iter().any(|v| !v.is_finite()) {
                return false;
            }
        }
        true
    }

    /// Central differences on the manifold at the ambient values, as the native engine does:
    /// column d = (e(x ⊞ h·e_d) − e(x ⊞ −h·e_d)) / 2h.
    fn numeric_jacobians(
        &self,
        links: &[BlockLink],
        ambient: &[Vec<f64>],
        wanted: &[bool],
        step: f64,
        raw: &mut [Vec<f64>],
    ) -> bool {
        let m = self.residual_size;
        let mut plus = vec![0.0; m];
        let mut minus = vec![0.0; m];
        for (i, &p) in self.params.iter().enumerate() {
            if !wanted[i] {
                continue;
            }
            let link = &links[p];
            let t = link.tangent;
            for d in 0..t {
                for (sign, target) in [(1.0, &mut plus), (-1.0, &mut minus)] {
                    let mut unit = vec![0.0; t];
                    unit[d] = sign * step;
                    let mut perturbed = vec![0.0; link.ambient];
                    link.manifold.plus(&ambient[i], &unit, &mut perturbed);
                    let refs: Vec<&[f64]> = ambient
                        .iter()
                        .enumerate()
                        .map(|(k, v)| {
                            if k == i {
                                perturbed.as_slice()
                            } else {
                                v.as_slice()
                            }
                        })
                        .collect();
                    if !self.function.evaluate(&refs, target, None) {
                        return false;
                    }
                }
                for r in 0..m {
                    raw[i][r * t + d] = (plus[r] - minus[r]) / (2.0 * step);
                }
            }
        }
        true
    }
}

fn loss_of(kernel: &RobustKernel) -> Option<LossFunction> {
    match *kernel {
        RobustKernel::None => None,
        RobustKernel::Huber { delta } => Some(LossFunction::huber(delta)),
        RobustKernel::Cauchy { delta } => Some(LossFunction::cauchy(delta)),
        RobustKernel::Tukey { delta } => Some(LossFunction::tukey(delta)),
    }
}

fn to_i32(field: &'static str, value: usize) -> Result<i32, CeresError> {
    i32::try_from(value).map_err(|_| CeresError::InvalidOption {
        field,
        reason: format!("{value} is too large for Ceres"),
    })
}

/// Ceres' solver options for `plan` and slamopt's `options`.
fn ceres_options(
    plan: &CeresPlan,
    options: &SolverOptions,
) -> Result<CeresSolverOptions, CeresError> {
    let mut builder = CeresSolverOptions::builder()
        .minimizer_type(match plan.minimizer {
            CeresMinimizer::TrustRegion => MinimizerType::TRUST_REGION,
            CeresMinimizer::LineSearch => MinimizerType::LINE_SEARCH,
        })
        .trust_region_strategy_type(match plan.trust_region_strategy {
            CeresTrustRegionStrategy::LevenbergMarquardt => {
                TrustRegionStrategyType::LEVENBERG_MARQUARDT
            }
            CeresTrustRegionStrategy::Dogleg => TrustRegionStrategyType::DOGLEG,
        })
        .dogleg_type(match plan.dogleg_type {
            CeresDoglegType::Traditional => DoglegType::TRADITIONAL_DOGLEG,
            CeresDoglegType::Subspace => DoglegType::SUBSPACE_DOGLEG,
        })
        .line_search_direction_type(match plan.line_search_direction {
            CeresLineSearchDirection::SteepestDescent => LineSearchDirectionType::STEEPEST_DESCENT,
            CeresLineSearchDirection::NonlinearConjugateGradient => {
                LineSearchDirectionType::NONLINEAR_CONJUGATE_GRADIENT
            }
            CeresLineSearchDirection::Lbfgs => LineSearchDirectionType::LBFGS,
            CeresLineSearchDirection::Bfgs => LineSearchDirectionType::BFGS,
        })
        .line_search_type(match plan.line_search_type {
            CeresLineSearchType::Armijo => LineSearchType::ARMIJO,
            CeresLineSearchType::Wolfe => LineSearchType::WOLFE,
        })
        .linear_solver_type(match plan.linear_solver {
            CeresLinearSolver::DenseQr => LinearSolverType::DENSE_QR,
            CeresLinearSolver::DenseNormalCholesky => LinearSolverType::DENSE_NORMAL_CHOLESKY,
            CeresLinearSolver::DenseSchur => LinearSolverType::DENSE_SCHUR,
            CeresLinearSolver::SparseSchur => LinearSolverType::SPARSE_SCHUR,
            CeresLinearSolver::SparseNormalCholesky => LinearSolverType::SPARSE_NORMAL_CHOLESKY,
            CeresLinearSolver::IterativeSchur => LinearSolverType::ITERATIVE_SCHUR,
            CeresLinearSolver::Cgnr => LinearSolverType::CGNR,
        })
        .use_nonmonotonic_steps(plan.use_nonmonotonic_steps)
        .max_consecutive_nonmonotonic_steps(to_i32(
            "ceres.max_consecutive_nonmonotonic_steps",
            plan.max_consecutive_nonmonotonic_steps,
        )?)
        .num_threads(to_i32("threads", plan.num_threads)?)
        .max_num_iterations(to_i32("max_iterations", options.max_iterations)?)
        .function_tolerance(options.function_tolerance)
        .gradient_tolerance(options.gradient_tolerance)
        .parameter_tolerance(options.parameter_tolerance)
        .initial_trust_region_radius(options.initial_radius)
        .max_trust_region_radius(options.max_radius)
        .min_trust_region_radius(options.min_radius)
        .min_relative_decrease(options.min_relative_decrease)
        .min_lm_diagonal(options.min_lm_diagonal)
        .max_lm_diagonal(options.max_lm_diagonal)
        .max_num_consecutive_invalid_steps(to_i32(
            "max_consecutive_invalid_steps",
            options.max_consecutive_invalid_steps,
        )?)
        .logging_type(LoggingType::SILENT)
        .minimizer_progress_to_stdout(false);
    if let Some(budget) = options.max_time {
        builder = builder.max_solver_time_in_seconds(budget.as_secs_f64());
    }
    builder.build().map_err(|e| CeresError::InvalidOption {
        field: "ceres",
        reason: e.to_string(),
    })
}

/// See [`super::solve`].
pub(super) fn solve_with_ceres(
    problem: &mut Problem,
    options: &SolverOptions,
    ceres: &CeresOptions,
    control: &mut SolveControl<'_>,
) -> Result<SolveReport, SolverError> {
    let start = Instant::now();
    let plan = ceres.plan(options.method, options.linear_solver, options.threads)?;
    let solver_options = ceres_options(&plan, options)?;
    let initial = evaluate_cost(problem)?;
    let mut report = SolveReport {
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
        residual_blocks: initial.residual_blocks,
        free_parameter_blocks: 0,
        tangent_dimension: 0,
        initial_cost: initial.cost,
        final_cost: initial.cost,
        initial_chi2: initial.chi2,
        final_chi2: initial.chi2,
        termination: Termination::GradientTolerance,
        time: TimeSplit::default(),
        iteration_summaries: Vec::new(),
    };
    if control.cancel.as_ref().is_some_and(|c| c.is_cancelled()) {
        report.termination = Termination::Cancelled;
        report.time.total = start.elapsed();
        return Ok(report);
    }

    let blocks = problem.parameter_blocks();
    let mut links = Vec::with_capacity(blocks.len());
    for (index, block) in blocks.iter().enumerate() {
        let manifold = block.manifold.clone();
        let (ambient, tangent) = (manifold.ambient_size(), manifold.tangent_size());
        let chart = Chart::for_manifold(manifold.name(), ambient, tangent).ok_or(
            CeresError::UnsupportedManifold {
                block: index,
                manifold: manifold.name(),
            },
        )?;
        links.push(BlockLink {
            chart,
            anchor: block.values.clone(),
            manifold,
            ambient,
            tangent,
        });
    }
    let active: Vec<_> = problem
        .residual_blocks()
        .iter()
        .filter(|r| r.active)
        .collect();
    let residual_links: Vec<ResidualLink<'_>> = active
        .iter()
        .map(|r| ResidualLink {
            function: r.function.as_ref(),
            residual_size: r.function.residual_size(),
            params: r.parameters.iter().map(|p| p.0).collect(),
            whitening: Whitening::of(&r.information),
        })
        .collect();

    // Ceres' parameter index of each slamopt block, in order of first use.
    let mut ceres_index: Vec<Option<usize>> = vec![None; blocks.len()];
    let mut ceres_blocks: Vec<usize> = Vec::new();
    let solution = {
        let links_ref = &links;
        let mut nlls = NllsProblem::new();
        for (residual, link) in active.iter().zip(&residual_links) {
            let mut parameters: Vec<ParameterBlockOrIndex> = Vec::with_capacity(link.params.len());
            for &p in &link.params {
                match ceres_index[p] {
                    Some(i) => parameters.push(i.into()),
                    None => {
                        ceres_index[p] = Some(ceres_blocks.len());
                        ceres_blocks.push(p);
                        parameters.push(CeresBlock::new(links_ref[p].initial()).into());
                    }
                }
            }
            let cost: CostFunctionType<'_> = Box::new(
                move |values: &[&[f64]],
                      residuals: &mut [f64],
                      jacobians: Option<&mut [Option<&mut [&mut [f64]]>]>| {
                    link.evaluate(links_ref, values, residuals, jacobians)
                },
            );
            let mut builder = nlls
                .residual_block_builder()
                .set_cost(cost, link.residual_size)
                .set_parameters(parameters);
            if let Some(loss) = loss_of(&residual.kernel) {
                builder = builder.set_loss(loss);
            }
            nlls = builder
                .build_into_problem()
                .map_err(|e| CeresError::Crate(e.to_string()))?
                .0;
        }
        if ceres_blocks.is_empty() {
            report.time.total = start.elapsed();
            return Ok(report);
        }
        for (i, &p) in ceres_blocks.iter().enumerate() {
            if blocks[p].fixed {
                nlls.set_parameter_block_constant(i)
                    .map_err(|e| CeresError::Crate(e.to_string()))?;
            }
        }
        nlls.solve(&solver_options)
            .map_err(|e| CeresError::Crate(e.to_string()))?
    };
    let free: Vec<usize> = ceres_blocks
        .iter()
        .copied()
        .filter(|&p| !problem.parameter_blocks()[p].fixed)
        .collect();
    report.free_parameter_blocks = free.len();
    report.tangent_dimension = free.iter().map(|&p| links[p].tangent).sum();
    for (i, &p) in ceres_blocks.iter().enumerate() {
        if problem.parameter_blocks()[p].fixed {
            continue;
        }
        let values = links[p].ambient_at(&solution.parameters[i]);
        if values.iter().all(|v| v.is_finite()) {
            problem.parameter_blocks_mut()[p].values = values;
        }
    }
    let summary = &solution.summary;
    let parsed = parse_full_report(&summary.full_report());
    let final_cost = evaluate_cost(problem)?;
    let successful = usize::try_from(summary.num_successful_steps()).unwrap_or(0);
    let rejected = usize::try_from(summary.num_unsuccessful_steps()).unwrap_or(0);
    report.iterations = successful + rejected;
    report.successful_steps = successful;
    report.rejected_steps = rejected;
    report.linear_solves = parsed.linear_solves;
    report.residual_evaluations = parsed.residual_evaluations;
    report.jacobian_evaluations = parsed.jacobian_evaluations;
    report.final_cost = final_cost.cost;
    report.final_chi2 = final_cost.chi2;
    report.termination = parsed.termination;
    report.time = TimeSplit {
        total: start.elapsed(),
        ..parsed.time
    };
    Ok(report)
}
