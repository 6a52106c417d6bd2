//! The sparse nonlinear least-squares engine: parameter blocks on manifolds, residual blocks with
//! analytic Jacobians and robust kernels, linear solvers (dense and sparse Cholesky, Schur), and
//! the methods Gauss-Newton, Levenberg-Marquardt (g2o and Ceres schedules), dogleg and subspace
//! dogleg, with per-iteration reporting, cancellation and time budgets.

pub mod ceres;
pub mod kernel;
pub mod lie;
pub mod linear;
pub mod linearization;
pub mod manifold;
pub mod methods;
pub mod options;
mod parallel;
pub mod problem;
pub mod report;
pub mod solve;

pub use kernel::RobustKernel;
pub use manifold::Euclidean;
pub use options::{LinearSolverKind, Method, ParseOptionError, Schedule, SolverOptions};
pub use problem::{
    write_row_major, Differentiation, Information, JacobianSlots, Manifold, ParameterBlock,
    ParameterBlockId, Problem, ProblemError, ResidualBlock, ResidualBlockId, ResidualFunction,
};
pub use report::{
    CancelToken, CostSummary, IterationSummary, SolveControl, SolveReport, Termination, TimeSplit,
};
pub use solve::{evaluate_cost, solve, solve_simple, SolverError};

#[cfg(test)]
mod tests;
