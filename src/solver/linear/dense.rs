//! Dense Cholesky (LLᵀ, faer) of the whole damped system: the right choice for small problems
//! (pose optimisation, Sim3, a few dozen variables).

use faer::dyn_stack::MemStack;
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::cholesky::llt::solve::solve_in_place_with_conj;
use faer::{Conj, Mat, MatMut, Par};

use super::{BlockSparseMatrix, LinearSolver, LinearSolverError, Workspace};

/// Without damping, pivots below this fraction of the largest diagonal entry count as zero
/// (rank deficiency: g2o's Gauss-Newton fails on a singular H). A damped system is only
/// required to have positive pivots, as in Ceres and g2o (Eigen's LLᵀ/LDLᵀ): a tangent
/// direction no residual sees (the σ of a fixed-scale Sim(3)) has H = 0 there and a pivot equal
/// to its damping, which Ceres' LM makes as small as `min_lm_diagonal/μ`; a relative floor
/// rejected those steps and kept μ from growing (the fixed-scale `sim3` LM then took 200
/// iterations per round instead of ≈ 10).
const RELATIVE_PIVOT_FLOOR: f64 = 1e-14;

/// Dense LLᵀ over a preallocated `n × n` matrix.
#[derive(Debug)]
pub struct DenseCholesky {
    factor: Mat<f64>,
    scratch: Workspace,
    factorized: bool,
    numeric_factorizations: usize,
}

impl DenseCholesky {
    /// A solver for systems of dimension `n`.
    pub fn new(n: usize) -> Self {
        let req = cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default());
        Self {
            factor: Mat::zeros(n, n),
            scratch: Workspace::new(req),
            factorized: false,
            numeric_factorizations: 0,
        }
    }

    /// Number of numeric factorisations performed.
    pub fn numeric_factorizations(&self) -> usize {
        self.numeric_factorizations
    }
}

impl LinearSolver for DenseCholesky {
    fn factorize(
        &mut self,
        h: &BlockSparseMatrix,
        damping: Option<&[f64]>,
    ) -> Result<(), LinearSolverError> {
        self.factorized = false;
        self.numeric_factorizations += 1;
        let n = h.dimension();
        let s = &h.structure;
        self.factor.fill(0.0);
        // Fill the lower triangle: block (r, c), r ≤ c, element (i, j) is H[r0+i, c0+j];
        // its mirror H[c0+j, r0+i] is in the lower triangle.
        for e in &s.entries {
            let (nr, nc) = (s.block_sizes[e.row], s.block_sizes[e.col]);
            let (r0, c0) = (s.block_offsets[e.row], s.block_offsets[e.col]);
            for i in 0..nr {
                for j in 0..nc {
                    let (row, col) = (c0 + j, r0 + i);
                    if row >= col {
                        self.factor[(row, col)] = h.values[e.offset + i * nc + j];
                    }
                }
            }
        }
        let mut max_diagonal = 0.0f64;
        for i in 0..n {
            if let Some(d) = damping {
                self.factor[(i, i)] += d[i];
            }
            max_diagonal = max_diagonal.max(self.factor[(i, i)].abs());
        }
        let stack = MemStack::new(&mut self.scratch.0);
        cholesky_in_place(
            self.factor.as_mut(),
            Default::default(),
            Par::Seq,
            stack,
            Default::default(),
        )
        .map_err(|e| match e {
            faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index } => {
                LinearSolverError::NotPositiveDefinite { column: index }
            }
        })?;
        let floor = if damping.is_some() {
            0.0
        } else {
            RELATIVE_PIVOT_FLOOR * max_diagonal
        };
        for i in 0..n {
            let l = self.factor[(i, i)];
            if l * l <= floor || !l.is_finite() {
                return Err(LinearSolverError::NotPositiveDefinite { column: i });
            }
        }
        self.factorized = true;
        Ok(())
    }

    fn solve(&mut self, rhs: &[f64], out: &mut [f64]) -> Result<(), LinearSolverError> {
        if !self.factorized {
            return Err(LinearSolverError::NotFactorized);
        }
        let n = rhs.len();
        out.copy_from_slice(rhs);
        let stack = MemStack::new(&mut self.scratch.0);
        solve_in_place_with_conj(
            self.factor.as_ref(),
            Conj::No,
            MatMut::from_column_major_slice_mut(out, n, 1),
            Par::Seq,
            stack,
        );
        if out.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(LinearSolverError::NonFinite)
        }
    }

    fn symbolic_factorizations(&self) -> usize {
        0
    }

    fn name(&self) -> &'static str {
        "dense-cholesky"
    }
}
