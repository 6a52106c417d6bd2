//! The problem model of the NLLS engine: parameter blocks living on manifolds and residual
//! blocks (a residual function, its information matrix and robust kernel) that connect them.
//!
//! Conventions (g2o's, which the SLAM tasks follow):
//! - a parameter block is stored in its *ambient* representation (e.g. a quaternion and a
//!   translation for SE(3)) and updated by its manifold's `plus(x, δ)` with δ in the tangent
//!   space (for the Lie groups: left-multiplicative, `x ← exp(δ)·x`);
//! - a residual function returns Jacobians with respect to that tangent perturbation, row-major,
//!   `residual_size × tangent_size` per parameter block;
//! - the objective is `cost = ½ Σ ρ(eᵀΩe)` (Ceres' convention); `chi2 = Σ eᵀΩe` is g2o's.

use std::fmt::Debug;
use std::sync::Arc;

use nalgebra::DMatrix;

use super::kernel::RobustKernel;

/// Identifies a parameter block within one [`Problem`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParameterBlockId(pub usize);

/// Identifies a residual block within one [`Problem`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ResidualBlockId(pub usize);

/// A smooth manifold on which a parameter block lives.
pub trait Manifold: Debug + Send + Sync {
    /// Number of stored values.
    fn ambient_size(&self) -> usize;
    /// Dimension of the tangent space (the size of an update δ).
    fn tangent_size(&self) -> usize;
    /// `out = x ⊞ δ`. `x` and `out` have `ambient_size` values, `delta` has `tangent_size`.
    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]);
    /// Short name for reports ("R3", "SE3", ...).
    fn name(&self) -> &'static str;
}

/// How the engine obtains a residual function's Jacobians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Differentiation {
    /// The function fills the Jacobians itself.
    Analytic,
    /// The engine differentiates `evaluate` by central differences on the manifold,
    /// column d = (e(x ⊞ h·e_d) − e(x ⊞ −h·e_d)) / 2h (g2o uses h = 1e-9).
    Numeric {
        /// Step h.
        step: f64,
    },
}

/// Jacobian output slots for one evaluation: one entry per parameter block of the residual,
/// `None` where the engine does not need it (fixed blocks). Each slice is row-major,
/// `residual_size × tangent_size`.
pub type JacobianSlots<'a, 'b> = &'a mut [Option<&'b mut [f64]>];

/// A residual function e(x₁, …, x_k) with (usually analytic) Jacobians.
pub trait ResidualFunction: Debug + Send + Sync {
    /// Number of residual components.
    fn residual_size(&self) -> usize;
    /// Computes the residual at `params` (ambient values of each block, in the order the block
    /// was added with) and, when `jacobians` is given, the requested Jacobians. Returns `false`
    /// when the residual cannot be evaluated there (the engine treats that as a failed
    /// evaluation, e.g. a rejected step).
    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool;
    /// How Jacobians are obtained; analytic unless overridden.
    fn differentiation(&self) -> Differentiation {
        Differentiation::Analytic
    }
}

/// Copies a fixed-size Jacobian block into its row-major slot (the layout of
/// [`JacobianSlots`]); for residual functions.
pub fn write_row_major<const R: usize, const C: usize>(
    m: &nalgebra::SMatrix<f64, R, C>,
    out: &mut [f64],
) {
    for r in 0..R {
        for c in 0..C {
            out[r * C + c] = m[(r, c)];
        }
    }
}

/// The information matrix Ω of a residual (the inverse measurement covariance).
#[derive(Clone, Debug, PartialEq)]
pub enum Information {
    /// Ω = I.
    Identity,
    /// Ω = w·I (ORB-SLAM2's invσ² per octave).
    Isotropic(f64),
    /// A full symmetric `residual_size × residual_size` matrix.
    Full(DMatrix<f64>),
}

/// A variable of the problem.
#[derive(Debug, Clone)]
pub struct ParameterBlock {
    /// Current estimate, ambient representation.
    pub values: Vec<f64>,
    /// The manifold the block lives on.
    pub manifold: Arc<dyn Manifold>,
    /// Held constant by the solver.
    pub fixed: bool,
    /// Eliminated by the Schur complement solver (points in bundle adjustment).
    pub marginalizable: bool,
}

/// A term of the objective.
#[derive(Debug)]
pub struct ResidualBlock {
    /// The residual function.
    pub function: Box<dyn ResidualFunction>,
    /// The parameter blocks it depends on, in the order `evaluate` receives them.
    pub parameters: Vec<ParameterBlockId>,
    /// Its information matrix.
    pub information: Information,
    /// Its robust kernel, applied to s = eᵀΩe.
    pub kernel: RobustKernel,
    /// Inactive blocks (g2o's level 1: outliers) are left out of the objective.
    pub active: bool,
}

/// Errors building a problem.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ProblemError {
    /// Initial values do not match the manifold's ambient size.
    #[error("parameter block has {got} values, its manifold {manifold} needs {expected}")]
    AmbientSize {
        /// Manifold name.
        manifold: &'static str,
        /// Expected number of values.
        expected: usize,
        /// Number given.
        got: usize,
    },
    /// A residual refers to a parameter block that does not exist.
    #[error("residual block refers to unknown parameter block {0}")]
    UnknownParameterBlock(usize),
    /// A full information matrix has the wrong shape.
    #[error("information matrix is {rows}x{cols}, residual size is {size}")]
    InformationShape {
        /// Rows given.
        rows: usize,
        /// Columns given.
        cols: usize,
        /// Residual size.
        size: usize,
    },
    /// A residual block lists the same parameter block twice.
    #[error("residual block lists parameter block {0} twice")]
    RepeatedParameterBlock(usize),
}

/// A nonlinear least-squares problem: parameter blocks and residual blocks.
#[derive(Debug, Default)]
pub struct Problem {
    parameter_blocks: Vec<ParameterBlock>,
    residual_blocks: Vec<ResidualBlock>,
}

impl Problem {
    /// An empty problem.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a parameter block with initial values on `manifold`.
    pub fn add_parameter_block(
        &mut self,
        initial: &[f64],
        manifold: Arc<dyn Manifold>,
    ) -> Result<ParameterBlockId, ProblemError> {
        if initial.len() != manifold.ambient_size() {
            return Err(ProblemError::AmbientSize {
                manifold: manifold.name(),
                expected: manifold.ambient_size(),
                got: initial.len(),
            });
        }
        self.parameter_blocks.push(ParameterBlock {
            values: initial.to_vec(),
            manifold,
            fixed: false,
            marginalizable: false,
        });
        Ok(ParameterBlockId(self.parameter_blocks.len() - 1))
    }

    /// Adds a residual block over `parameters`.
    pub fn add_residual_block(
        &mut self,
        function: Box<dyn ResidualFunction>,
        information: Information,
        kernel: RobustKernel,
        parameters: &[ParameterBlockId],
    ) -> Result<ResidualBlockId, ProblemError> {
        for (i, id) in parameters.iter().enumerate() {
            if id.0 >= self.parameter_blocks.len() {
                return Err(ProblemError::UnknownParameterBlock(id.0));
            }
            if parameters[..i].contains(id) {
                return Err(ProblemError::RepeatedParameterBlock(id.0));
            }
        }
        if let Information::Full(m) = &information {
            let size = function.residual_size();
            if m.nrows() != size || m.ncols() != size {
                return Err(ProblemError::InformationShape {
                    rows: m.nrows(),
                    cols: m.ncols(),
                    size,
                });
            }
        }
        self.residual_blocks.push(ResidualBlock {
            function,
            parameters: parameters.to_vec(),
            information,
            kernel,
            active: true,
        });
        Ok(ResidualBlockId(self.residual_blocks.len() - 1))
    }

    /// Holds a parameter block constant (or releases it).
    pub fn set_fixed(&mut self, id: ParameterBlockId, fixed: bool) {
        self.parameter_blocks[id.0].fixed = fixed;
    }

    /// Marks a parameter block for elimination by the Schur complement solver.
    pub fn set_marginalizable(&mut self, id: ParameterBlockId, marginalizable: bool) {
        self.parameter_blocks[id.0].marginalizable = marginalizable;
    }

    /// Includes or excludes a residual block from the objective (g2o's level 0 / 1).
    pub fn set_residual_active(&mut self, id: ResidualBlockId, active: bool) {
        self.residual_blocks[id.0].active = active;
    }

    /// Replaces a residual block's robust kernel.
    pub fn set_kernel(&mut self, id: ResidualBlockId, kernel: RobustKernel) {
        self.residual_blocks[id.0].kernel = kernel;
    }

    /// The current values of a parameter block.
    pub fn parameters(&self, id: ParameterBlockId) -> &[f64] {
        &self.parameter_blocks[id.0].values
    }

    /// Overwrites the current values of a parameter block.
    pub fn set_parameters(&mut self, id: ParameterBlockId, values: &[f64]) {
        self.parameter_blocks[id.0].values.copy_from_slice(values);
    }

    /// All parameter blocks, indexed by [`ParameterBlockId`].
    pub fn parameter_blocks(&self) -> &[ParameterBlock] {
        &self.parameter_blocks
    }

    /// Mutable access to all parameter blocks (the solver writes estimates through this).
    pub fn parameter_blocks_mut(&mut self) -> &mut [ParameterBlock] {
        &mut self.parameter_blocks
    }

    /// All residual blocks, indexed by [`ResidualBlockId`].
    pub fn residual_blocks(&self) -> &[ResidualBlock] {
        &self.residual_blocks
    }

    /// One residual block.
    pub fn residual_block(&self, id: ResidualBlockId) -> &ResidualBlock {
        &self.residual_blocks[id.0]
    }
}
