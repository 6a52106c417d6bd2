//! Sparse Cholesky (faer): the block pattern of H is expanded once into a scalar CSC upper
//! triangle, ordered with AMD and analysed symbolically ONCE (faer picks supernodal or
//! simplicial by its flop ratio); every iteration only scatters the block values (plus the
//! damping diagonal) into the CSC value array and refactors numerically, with no allocation.

use std::sync::Arc;

use super::ordering;
use faer::dyn_stack::{MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltError;
use faer::perm::PermRef;
use faer::reborrow::Reborrow;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky,
    SymbolicCholeskyRaw, SymmetricOrdering,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};

use super::{BlockSparseMatrix, BlockStructure, LinearSolver, LinearSolverError, Workspace};

/// The fill-reducing ordering chosen for the sparse factor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OrderingKind {
    /// Approximate minimum degree on the block graph.
    Amd,
    /// Nested dissection (level-set separators) with AMD leaves, on the block graph.
    NestedDissection,
}

/// Σ (column count)² of the factor: proportional to the numeric factorisation's work.
fn factor_flops(symbolic: &SymbolicCholesky<usize>) -> f64 {
    match symbolic.raw() {
        SymbolicCholeskyRaw::Supernodal(sn) => {
            let mut flops = 0.0f64;
            let begin = sn.supernode_begin();
            let end = sn.supernode_end();
            let ptr = sn.col_ptr_for_row_idx();
            for k in 0..sn.n_supernodes() {
                let width = end[k] - begin[k];
                let below = ptr[k + 1] - ptr[k];
                for c in 0..width {
                    let count = (width - c + below) as f64;
                    flops += count * count;
                }
            }
            flops
        }
        SymbolicCholeskyRaw::Simplicial(sm) => sm
            .col_ptr()
            .windows(2)
            .map(|w| {
                let count = (w[1] - w[0]) as f64;
                count * count
            })
            .sum(),
    }
}

/// Sparse LLᵀ with a cached symbolic factorisation.
#[derive(Debug)]
pub struct SparseCholesky {
    pattern: SymbolicSparseColMat<usize>,
    /// For each CSC value, the index into the block value array it comes from.
    scatter: Vec<usize>,
    /// CSC value index of each diagonal entry.
    diagonal_positions: Vec<usize>,
    csc_values: Vec<f64>,
    symbolic: SymbolicCholesky<usize>,
    factor_values: Vec<f64>,
    scratch: Workspace,
    factorized: bool,
    symbolic_factorizations: usize,
    flops: f64,
    ordering_kind: OrderingKind,
    numeric_factorizations: usize,
}

impl SparseCholesky {
    /// Expands `structure` into a scalar pattern and runs the symbolic factorisation.
    pub fn new(structure: &Arc<BlockStructure>) -> Result<Self, LinearSolverError> {
        let s = structure;
        let n = s.dimension();
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut scatter = Vec::new();
        let mut diagonal_positions = vec![0; n];
        col_ptr.push(0);
        for b in 0..s.block_count() {
            let nc = s.block_sizes[b];
            let c0 = s.block_offsets[b];
            let blocks = &s.entries[s.column_starts[b]..s.column_starts[b + 1]];
            for j in 0..nc {
                for e in blocks {
                    let nr = s.block_sizes[e.row];
                    let r0 = s.block_offsets[e.row];
                    let rows = if e.row == b { j + 1 } else { nr };
                    for i in 0..rows {
                        if r0 + i == c0 + j {
                            diagonal_positions[c0 + j] = row_idx.len();
                        }
                        row_idx.push(r0 + i);
                        scatter.push(e.offset + i * nc + j);
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
        let adjacency = ordering::block_adjacency(s);
        let mut best: Option<(SymbolicCholesky<usize>, f64, OrderingKind)> = None;
        for kind in [OrderingKind::Amd, OrderingKind::NestedDissection] {
            let block_order = match kind {
                OrderingKind::Amd => ordering::block_amd(&adjacency)?,
                OrderingKind::NestedDissection => ordering::nested_dissection(&adjacency)?,
            };
            let (forward, inverse) = ordering::expand(s, &block_order);
            let symbolic = factorize_symbolic_cholesky(
                pattern.rb(),
                Side::Upper,
                SymmetricOrdering::Custom(PermRef::new_checked(&forward, &inverse, n)),
                CholeskySymbolicParams::default(),
            )
            .map_err(|e| LinearSolverError::Symbolic(format!("{e:?}")))?;
            let flops = factor_flops(&symbolic);
            if best.as_ref().is_none_or(|(_, f, _)| flops < *f) {
                best = Some((symbolic, flops, kind));
            }
        }
        let (symbolic, flops, ordering_kind) =
            best.ok_or_else(|| LinearSolverError::Symbolic("no ordering computed".into()))?;
        let req = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(1, Par::Seq),
        ]);
        let factor_values = vec![0.0; symbolic.len_val()];
        Ok(Self {
            pattern,
            scatter,
            diagonal_positions,
            csc_values: vec![0.0; nnz],
            symbolic,
            factor_values,
            scratch: Workspace::new(req),
            factorized: false,
            symbolic_factorizations: 1,
            flops,
            ordering_kind,
            numeric_factorizations: 0,
        })
    }

    /// Number of numeric factorisations performed.
    pub fn numeric_factorizations(&self) -> usize {
        self.numeric_factorizations
    }

    /// Whether faer chose the supernodal factorisation.
    pub fn is_supernodal(&self) -> bool {
        matches!(self.symbolic.raw(), SymbolicCholeskyRaw::Supernodal(_))
    }

    /// Estimated multiply-adds of one numeric factorisation (Σ column count²).
    pub fn factor_flops(&self) -> f64 {
        self.flops
    }

    /// The fill-reducing ordering that was kept.
    pub fn ordering(&self) -> OrderingKind {
        self.ordering_kind
    }

    /// Non-zeros of the factor L.
    pub fn factor_nonzeros(&self) -> usize {
        self.symbolic.len_val()
    }
}

impl LinearSolver for SparseCholesky {
    fn factorize(
        &mut self,
        h: &BlockSparseMatrix,
        damping: Option<&[f64]>,
    ) -> Result<(), LinearSolverError> {
        self.factorized = false;
        self.numeric_factorizations += 1;
        for (v, &src) in self.csc_values.iter_mut().zip(&self.scatter) {
            *v = h.values[src];
        }
        if let Some(d) = damping {
            for (&p, di) in self.diagonal_positions.iter().zip(d) {
                self.csc_values[p] += di;
            }
        }
        let matrix = SparseColMatRef::new(self.pattern.rb(), &self.csc_values);
        let stack = MemStack::new(&mut self.scratch.0);
        match self.symbolic.factorize_numeric_llt::<f64>(
            &mut self.factor_values,
            matrix,
            Side::Upper,
            Default::default(),
            Par::Seq,
            stack,
            Default::default(),
        ) {
            Ok(_) => {
                self.factorized = true;
                Ok(())
            }
            Err(LltError::NonPositivePivot { index }) => {
                Err(LinearSolverError::NotPositiveDefinite { column: index })
            }
        }
    }

    fn solve(&mut self, rhs: &[f64], out: &mut [f64]) -> Result<(), LinearSolverError> {
        if !self.factorized {
            return Err(LinearSolverError::NotFactorized);
        }
        let n = rhs.len();
        out.copy_from_slice(rhs);
        let stack = MemStack::new(&mut self.scratch.0);
        LltRef::new(&self.symbolic, &self.factor_values).solve_in_place_with_conj(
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
        self.symbolic_factorizations
    }

    fn name(&self) -> &'static str {
        "sparse-cholesky"
    }
}
