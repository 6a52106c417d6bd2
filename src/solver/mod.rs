//! The sparse nonlinear least-squares engine: parameter blocks on manifolds, residual blocks with
//! analytic Jacobians and robust kernels, linear solvers (dense and sparse Cholesky, Schur), and
//! the methods Gauss-Newton, Levenberg-Marquardt (g2o and Ceres schedules), dogleg and subspace
//! dogleg, with per-iteration reporting, cancellation and time budgets.
//!
//! Being built by the NLLS-engine issue.

pub mod kernel;
pub mod lie;
pub mod problem;

pub use kernel::RobustKernel;
pub use problem::{
    Differentiation, Information, JacobianSlots, Manifold, ParameterBlock, ParameterBlockId,
    Problem, ProblemError, ResidualBlock, ResidualBlockId, ResidualFunction,
};
