//! Sparse Cholesky (faer). Once per problem structure: the block pattern of H is ordered on the
//! block graph (AMD or nested dissection, whichever factors with fewer flops), expanded into
//! the scalar CSC triangle of P·H·Pᵀ that faer reads, and analysed symbolically (supernodal
//! whenever the blocks are dense, else faer's choice). Every iteration only scatters the block
//! values (plus the damping diagonal) into the CSC value array and refactors numerically, with
//! no allocation.

use std::sync::Arc;

use super::ordering;
use faer::dyn_stack::{MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltError;
use faer::reborrow::Reborrow;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, simplicial, CholeskySymbolicParams, LltRef, SymbolicCholesky,
    SymbolicCholeskyRaw, SymmetricOrdering,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};

use super::{BlockSparseMatrix, BlockStructure, LinearSolver, LinearSolverError, Workspace};

/// The scalar pattern of P·H·Pᵀ (upper triangle, sorted columns) and where its values come
/// from.
struct PermutedPattern {
    pattern: SymbolicSparseColMat<usize>,
    scatter: Vec<usize>,
    diagonal_positions: Vec<usize>,
    forward: Vec<usize>,
    inverse: Vec<usize>,
}

impl PermutedPattern {
    fn new(
        n: usize,
        entries: &[(usize, usize, usize)],
        forward: Vec<usize>,
        inverse: Vec<usize>,
        side: Side,
    ) -> Self {
        // (column, row, source) of the stored triangle.
        let place = |&(r, c, src): &(usize, usize, usize)| {
            let (a, b) = (inverse[r], inverse[c]);
            let (low, high) = if a <= b { (a, b) } else { (b, a) };
            match side {
                Side::Upper => (high, low, src),
                Side::Lower => (low, high, src),
            }
        };
        // counting sort by column, then sort each (short) column by row
        let mut col_ptr = vec![0usize; n + 1];
        for e in entries {
            col_ptr[place(e).0 + 1] += 1;
        }
        for c in 0..n {
            col_ptr[c + 1] += col_ptr[c];
        }
        let mut next = col_ptr.clone();
        let mut slots = vec![(0usize, 0usize); entries.len()];
        for e in entries {
            let (c, r, src) = place(e);
            slots[next[c]] = (r, src);
            next[c] += 1;
        }
        let mut row_idx = Vec::with_capacity(entries.len());
        let mut scatter = Vec::with_capacity(entries.len());
        let mut diagonal_positions = vec![0usize; n];
        for c in 0..n {
            let column = &mut slots[col_ptr[c]..col_ptr[c + 1]];
            column.sort_unstable_by_key(|&(r, _)| r);
            for &(r, src) in column.iter() {
                if r == c {
                    diagonal_positions[forward[c]] = row_idx.len();
                }
                row_idx.push(r);
                scatter.push(src);
            }
        }
        Self {
            pattern: SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx),
            scatter,
            diagonal_positions,
            forward,
            inverse,
        }
    }
}

/// The fill-reducing ordering chosen for the sparse factor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OrderingKind {
    /// Approximate minimum degree on the block graph.
    Amd,
    /// Nested dissection (level-set separators) with AMD leaves, on the block graph.
    NestedDissection,
}

/// Estimated factorisation work of a block order: the block elimination tree's column counts
/// (faer's symbolic pre-factorisation on the permuted block graph), weighted by block sizes.
fn block_flop_estimate(s: &BlockStructure, block_order: &[usize]) -> f64 {
    let nb = s.block_count();
    let mut block_inverse = vec![0usize; nb];
    for (position, &b) in block_order.iter().enumerate() {
        block_inverse[b] = position;
    }
    let block_entries: Vec<(usize, usize, usize)> =
        s.entries.iter().map(|e| (e.row, e.col, 0)).collect();
    let graph = PermutedPattern::new(
        nb,
        &block_entries,
        block_order.to_vec(),
        block_inverse,
        Side::Upper,
    );
    let mut etree = vec![0isize; nb];
    let mut col_counts = vec![0usize; nb];
    let mut buffer = faer::dyn_stack::MemBuffer::new(
        simplicial::prefactorize_symbolic_cholesky_scratch::<usize>(nb, block_entries.len()),
    );
    simplicial::prefactorize_symbolic_cholesky(
        &mut etree,
        &mut col_counts,
        graph.pattern.rb(),
        MemStack::new(&mut buffer),
    );
    let mean = s.dimension() as f64 / nb.max(1) as f64;
    block_order
        .iter()
        .zip(&col_counts)
        .map(|(&b, &count)| {
            let rows = count as f64 * mean;
            s.block_sizes[b] as f64 * rows * rows
        })
        .sum()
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
    /// One triangle (`side`) of P·H·Pᵀ.
    pattern: SymbolicSparseColMat<usize>,
    /// Position → original scalar index.
    forward: Vec<usize>,
    /// Original scalar index → position.
    inverse: Vec<usize>,
    permuted_rhs: Vec<f64>,
    /// Which triangle `pattern` holds.
    side: Side,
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
    /// Expands `structure` into a scalar pattern, chooses the block ordering (AMD or nested
    /// dissection, whichever factors with fewer flops), stores the pattern ALREADY PERMUTED
    /// (so numeric factorisations need no permutation pass) and runs the symbolic
    /// factorisation.
    pub fn new(structure: &Arc<BlockStructure>) -> Result<Self, LinearSolverError> {
        Self::with_orderings(
            structure,
            &[OrderingKind::Amd, OrderingKind::NestedDissection],
        )
    }

    /// Like [`SparseCholesky::new`], choosing among the given orderings only.
    pub fn with_orderings(
        structure: &Arc<BlockStructure>,
        candidates: &[OrderingKind],
    ) -> Result<Self, LinearSolverError> {
        let s = structure;
        let n = s.dimension();
        // Upper-triangle scalar entries (row, col, source index in the block values).
        let mut entries = Vec::new();
        for b in 0..s.block_count() {
            let nc = s.block_sizes[b];
            let c0 = s.block_offsets[b];
            for e in &s.entries[s.column_starts[b]..s.column_starts[b + 1]] {
                let nr = s.block_sizes[e.row];
                let r0 = s.block_offsets[e.row];
                for j in 0..nc {
                    let rows = if e.row == b { j + 1 } else { nr };
                    for i in 0..rows {
                        entries.push((r0 + i, c0 + j, e.offset + i * nc + j));
                    }
                }
            }
        }
        // Dense blocks make natural supernodes: measured on the pose graphs, the supernodal
        // factorisation beats the simplicial one faer's flop heuristic picks for them
        // (parking-garage 3.5 ms vs 11 ms, M3500 2.5 ms vs 3.7 ms per factorisation).
        let params = CholeskySymbolicParams {
            supernodal_flop_ratio_threshold: if s.block_sizes.iter().any(|&b| b >= 2) {
                SupernodalThreshold::FORCE_SUPERNODAL
            } else {
                SupernodalThreshold::AUTO
            },
            ..CholeskySymbolicParams::default()
        };
        let adjacency = ordering::block_adjacency(s);
        // Choose the ordering on the block graph (cheap), then analyse only the winner.
        let mut best: Option<(Vec<usize>, f64, OrderingKind)> = None;
        for &kind in candidates {
            let block_order = match kind {
                OrderingKind::Amd => ordering::block_amd(&adjacency)?,
                OrderingKind::NestedDissection => ordering::nested_dissection(&adjacency)?,
            };
            let estimate = block_flop_estimate(s, &block_order);
            if best.as_ref().is_none_or(|(_, f, _)| estimate < *f) {
                best = Some((block_order, estimate, kind));
            }
        }
        let (block_order, _, ordering_kind) =
            best.ok_or_else(|| LinearSolverError::Symbolic("no ordering computed".into()))?;
        let (forward, inverse) = ordering::expand(s, &block_order);
        // faer's supernodal factorisation reads the lower triangle, the simplicial one the
        // upper: store the side it reads so no transposition happens per factorisation.
        // (faer's symbolic analysis with the identity ordering reads the upper triangle.)
        let first_side = Side::Upper;
        let permuted = PermutedPattern::new(n, &entries, forward, inverse, first_side);
        let symbolic = factorize_symbolic_cholesky(
            permuted.pattern.rb(),
            first_side,
            SymmetricOrdering::Identity,
            params,
        )
        .map_err(|e| LinearSolverError::Symbolic(format!("{e:?}")))?;
        let flops = factor_flops(&symbolic);
        let side = match symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(_) => Side::Lower,
            SymbolicCholeskyRaw::Simplicial(_) => Side::Upper,
        };
        let permuted = if side == first_side {
            permuted
        } else {
            PermutedPattern::new(n, &entries, permuted.forward, permuted.inverse, side)
        };
        let PermutedPattern {
            pattern,
            scatter,
            diagonal_positions,
            forward,
            inverse,
        } = permuted;
        let nnz = scatter.len();
        let req = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(1, Par::Seq),
        ]);
        let factor_values = vec![0.0; symbolic.len_val()];
        Ok(Self {
            pattern,
            forward,
            inverse,
            permuted_rhs: vec![0.0; n],
            side,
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
            self.side,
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
        for (p, &original) in self.permuted_rhs.iter_mut().zip(&self.forward) {
            *p = rhs[original];
        }
        let stack = MemStack::new(&mut self.scratch.0);
        LltRef::new(&self.symbolic, &self.factor_values).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(&mut self.permuted_rhs, n, 1),
            Par::Seq,
            stack,
        );
        for (o, &position) in out.iter_mut().zip(&self.inverse) {
            *o = self.permuted_rhs[position];
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A 12×10 grid of 3-dimensional blocks with 4-neighbour couplings, diagonally dominant.
    fn grid_matrix() -> BlockSparseMatrix {
        let (w, h) = (12, 10);
        let mut pairs = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let v = y * w + x;
                if x + 1 < w {
                    pairs.push((v, v + 1));
                }
                if y + 1 < h {
                    pairs.push((v, v + w));
                }
            }
        }
        let structure = Arc::new(BlockStructure::new(
            vec![3; w * h],
            vec![false; w * h],
            &mut pairs,
        ));
        let mut m = BlockSparseMatrix::zeros(structure.clone());
        for (k, e) in structure.entries.iter().enumerate() {
            for i in 0..3 {
                for j in 0..3 {
                    let v = if e.row == e.col {
                        if i == j {
                            20.0 + (k % 7) as f64
                        } else {
                            0.5
                        }
                    } else {
                        ((k * 7 + i * 3 + j) % 11) as f64 / 11.0 - 0.5
                    };
                    m.values[e.offset + i * 3 + j] = v;
                }
            }
        }
        m
    }

    #[test]
    fn every_ordering_solves_a_grid_exactly() {
        let m = grid_matrix();
        let n = m.dimension();
        let rhs: Vec<f64> = (0..n).map(|i| ((i * 13) % 17) as f64 - 8.0).collect();
        let dense = m.to_dense();
        let expected = dense
            .cholesky()
            .expect("spd")
            .solve(&nalgebra::DVector::from_vec(rhs.clone()));
        for kind in [OrderingKind::Amd, OrderingKind::NestedDissection] {
            let mut solver =
                SparseCholesky::with_orderings(&m.structure, &[kind]).expect("analysis");
            assert_eq!(solver.ordering(), kind);
            assert!(solver.factor_flops() > 0.0);
            let mut out = vec![0.0; n];
            for _ in 0..2 {
                solver
                    .factorize_and_solve(&m, None, &rhs, &mut out)
                    .expect("solve");
                for i in 0..n {
                    assert!((out[i] - expected[i]).abs() < 1e-10, "{kind:?} {i}");
                }
            }
            assert_eq!(solver.symbolic_factorizations(), 1);
            assert_eq!(solver.numeric_factorizations(), 2);
        }
        let best = SparseCholesky::new(&m.structure).expect("analysis");
        let amd = SparseCholesky::with_orderings(&m.structure, &[OrderingKind::Amd]).expect("amd");
        let nd = SparseCholesky::with_orderings(&m.structure, &[OrderingKind::NestedDissection])
            .expect("nd");
        assert_eq!(
            best.factor_flops(),
            amd.factor_flops().min(nd.factor_flops())
        );
    }
}
