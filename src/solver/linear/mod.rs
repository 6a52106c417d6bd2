//! The linear-system layer: a block-sparse symmetric matrix (upper blocks over the free
//! parameter blocks, structure fixed per problem) and the [`LinearSolver`] trait that factors
//! `H + diag(d)` and solves with it. Dense and sparse Cholesky live here; a Schur complement
//! solver plugs in through the same trait (it sees the block structure and the
//! `marginalizable` flags).

pub mod dense;
mod ordering;
pub mod schur;
pub mod sparse;

use std::sync::Arc;

pub use dense::DenseCholesky;
pub use schur::{SchurComplement, SchurFactorization};
pub use sparse::{OrderingKind, SparseCholesky};

/// A linear solve failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LinearSolverError {
    /// The (damped) system is not positive definite.
    #[error("system is not positive definite (non-positive pivot at column {column})")]
    NotPositiveDefinite {
        /// The column (in the solver's ordering) where factorisation broke down.
        column: usize,
    },
    /// The solution has non-finite entries.
    #[error("linear solve produced non-finite values")]
    NonFinite,
    /// Solve was called without a successful factorisation.
    #[error("solve called before a successful factorisation")]
    NotFactorized,
    /// The symbolic analysis failed.
    #[error("symbolic analysis failed: {0}")]
    Symbolic(String),
    /// The solver kind is not available.
    #[error("linear solver '{0}' is not implemented yet")]
    Unsupported(&'static str),
}

/// A preallocated faer workspace (so solvers allocate nothing per iteration).
pub(crate) struct Workspace(pub(crate) faer::dyn_stack::MemBuffer);

impl Workspace {
    pub(crate) fn new(req: faer::dyn_stack::StackReq) -> Self {
        Self(faer::dyn_stack::MemBuffer::new(req))
    }
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Workspace")
    }
}

/// One stored block `(row, col)` with `row ≤ col` (block indices over free parameter blocks).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockEntry {
    /// Block row.
    pub row: usize,
    /// Block column.
    pub col: usize,
    /// Offset of the block's values (row-major, `size(row) × size(col)`) in the value array.
    pub offset: usize,
}

/// The block pattern of the upper triangle of a symmetric matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockStructure {
    /// Size of each block row/column.
    pub block_sizes: Vec<usize>,
    /// Scalar offset of each block (length `blocks + 1`).
    pub block_offsets: Vec<usize>,
    /// Stored blocks sorted by (col, row); every diagonal block is present.
    pub entries: Vec<BlockEntry>,
    /// `entries[column_starts[b]..column_starts[b+1]]` are the blocks of block column `b`.
    pub column_starts: Vec<usize>,
    /// Index into `entries` of each diagonal block.
    pub diagonal_entries: Vec<usize>,
    /// Which block rows may be eliminated by a Schur complement solver.
    pub marginalizable: Vec<bool>,
    /// Total number of stored values.
    pub value_count: usize,
}

impl BlockStructure {
    /// Builds the structure from block sizes and the set of off-diagonal pairs `(a, b)`
    /// (any order, duplicates allowed). Diagonal blocks are always added.
    pub fn new(
        block_sizes: Vec<usize>,
        marginalizable: Vec<bool>,
        pairs: &mut Vec<(usize, usize)>,
    ) -> Self {
        let n = block_sizes.len();
        let mut block_offsets = Vec::with_capacity(n + 1);
        let mut acc = 0;
        block_offsets.push(0);
        for &s in &block_sizes {
            acc += s;
            block_offsets.push(acc);
        }
        for pair in pairs.iter_mut() {
            if pair.0 > pair.1 {
                *pair = (pair.1, pair.0);
            }
        }
        pairs.extend((0..n).map(|i| (i, i)));
        // sort by column then row
        pairs.sort_unstable_by_key(|&(r, c)| (c, r));
        pairs.dedup();
        let mut entries = Vec::with_capacity(pairs.len());
        let mut column_starts = vec![0; n + 1];
        let mut diagonal_entries = vec![0; n];
        let mut offset = 0;
        for &(row, col) in pairs.iter() {
            if row == col {
                diagonal_entries[col] = entries.len();
            }
            column_starts[col + 1] += 1;
            entries.push(BlockEntry { row, col, offset });
            offset += block_sizes[row] * block_sizes[col];
        }
        for b in 0..n {
            column_starts[b + 1] += column_starts[b];
        }
        Self {
            block_sizes,
            block_offsets,
            entries,
            column_starts,
            diagonal_entries,
            marginalizable,
            value_count: offset,
        }
    }

    /// Number of block rows/columns.
    pub fn block_count(&self) -> usize {
        self.block_sizes.len()
    }

    /// Scalar dimension.
    pub fn dimension(&self) -> usize {
        self.block_offsets.last().copied().unwrap_or(0)
    }

    /// Index into `entries` of block `(row, col)`, `row ≤ col`, if stored.
    pub fn find(&self, row: usize, col: usize) -> Option<usize> {
        let range = self.column_starts[col]..self.column_starts[col + 1];
        self.entries[range.clone()]
            .binary_search_by_key(&row, |e| e.row)
            .ok()
            .map(|i| i + range.start)
    }
}

/// A symmetric matrix stored as its upper blocks over a shared [`BlockStructure`].
#[derive(Clone, Debug, PartialEq)]
pub struct BlockSparseMatrix {
    /// The pattern.
    pub structure: Arc<BlockStructure>,
    /// Block values, row-major per block, at `BlockEntry::offset`.
    pub values: Vec<f64>,
}

impl BlockSparseMatrix {
    /// A zero matrix with the given structure.
    pub fn zeros(structure: Arc<BlockStructure>) -> Self {
        let values = vec![0.0; structure.value_count];
        Self { structure, values }
    }

    /// Scalar dimension.
    pub fn dimension(&self) -> usize {
        self.structure.dimension()
    }

    /// Sets all values to zero.
    pub fn set_zero(&mut self) {
        self.values.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Writes the diagonal into `out`.
    pub fn diagonal(&self, out: &mut [f64]) {
        let s = &self.structure;
        for (b, &e) in s.diagonal_entries.iter().enumerate() {
            let n = s.block_sizes[b];
            let off = s.entries[e].offset;
            let base = s.block_offsets[b];
            for i in 0..n {
                out[base + i] = self.values[off + i * n + i];
            }
        }
    }

    /// `out = H·v` using both triangles.
    pub fn multiply(&self, v: &[f64], out: &mut [f64]) {
        out.iter_mut().for_each(|o| *o = 0.0);
        let s = &self.structure;
        for e in &s.entries {
            let (nr, nc) = (s.block_sizes[e.row], s.block_sizes[e.col]);
            let (r0, c0) = (s.block_offsets[e.row], s.block_offsets[e.col]);
            let block = &self.values[e.offset..e.offset + nr * nc];
            for i in 0..nr {
                let row = &block[i * nc..(i + 1) * nc];
                let mut acc = 0.0;
                for (j, h) in row.iter().enumerate() {
                    acc += h * v[c0 + j];
                }
                out[r0 + i] += acc;
            }
            if e.row != e.col {
                for i in 0..nr {
                    let vi = v[r0 + i];
                    let row = &block[i * nc..(i + 1) * nc];
                    for (j, h) in row.iter().enumerate() {
                        out[c0 + j] += h * vi;
                    }
                }
            }
        }
    }

    /// `v_pᵀ·H_pp·v_p`: the quadratic form over the blocks that are not marginalizable only
    /// (landmark rows, columns and the cross terms left out) — what g2o's
    /// `BlockSolver::multiplyHessian` computes when landmarks are eliminated by Schur.
    pub fn quadratic_form_without_marginalizable(&self, v: &[f64]) -> f64 {
        let s = &self.structure;
        let mut total = 0.0;
        for e in &s.entries {
            if s.marginalizable[e.row] || s.marginalizable[e.col] {
                continue;
            }
            let (nr, nc) = (s.block_sizes[e.row], s.block_sizes[e.col]);
            let (r0, c0) = (s.block_offsets[e.row], s.block_offsets[e.col]);
            let block = &self.values[e.offset..e.offset + nr * nc];
            let mut form = 0.0;
            for i in 0..nr {
                let row = &block[i * nc..(i + 1) * nc];
                let hv: f64 = row.iter().zip(&v[c0..c0 + nc]).map(|(h, x)| h * x).sum();
                form += v[r0 + i] * hv;
            }
            total += if e.row == e.col { form } else { 2.0 * form };
        }
        total
    }

    /// `vᵀ·H·v`, using `scratch` (dimension-sized) as workspace.
    pub fn quadratic_form(&self, v: &[f64], scratch: &mut [f64]) -> f64 {
        self.multiply(v, scratch);
        v.iter().zip(scratch.iter()).map(|(a, b)| a * b).sum()
    }

    /// The matrix as a dense symmetric `nalgebra` matrix (tests, small problems).
    pub fn to_dense(&self) -> nalgebra::DMatrix<f64> {
        let n = self.dimension();
        let mut m = nalgebra::DMatrix::zeros(n, n);
        let s = &self.structure;
        for e in &s.entries {
            let (nr, nc) = (s.block_sizes[e.row], s.block_sizes[e.col]);
            let (r0, c0) = (s.block_offsets[e.row], s.block_offsets[e.col]);
            for i in 0..nr {
                for j in 0..nc {
                    let v = self.values[e.offset + i * nc + j];
                    m[(r0 + i, c0 + j)] = v;
                    m[(c0 + j, r0 + i)] = v;
                }
            }
        }
        m
    }
}

/// Factors `H + diag(damping)` and solves with the factor. Implementations keep their
/// symbolic analysis for the lifetime of the solver (one problem structure).
pub trait LinearSolver: Send + std::fmt::Debug {
    /// Factors `H + diag(damping)` (no damping when `None`). `H` itself is not modified.
    fn factorize(
        &mut self,
        h: &BlockSparseMatrix,
        damping: Option<&[f64]>,
    ) -> Result<(), LinearSolverError>;

    /// Solves with the last successful factorisation: `out = (H + D)⁻¹ rhs`.
    fn solve(&mut self, rhs: &[f64], out: &mut [f64]) -> Result<(), LinearSolverError>;

    /// Number of symbolic factorisations performed so far.
    fn symbolic_factorizations(&self) -> usize;

    /// Short name.
    fn name(&self) -> &'static str;

    /// Lets the solver use a solve-local thread pool (the Schur complement accumulates S on
    /// it); solvers without a parallel path ignore it. Results must not depend on it.
    fn use_thread_pool(&mut self, _pool: Arc<rayon::ThreadPool>) {}

    /// Factors and solves in one call.
    fn factorize_and_solve(
        &mut self,
        h: &BlockSparseMatrix,
        damping: Option<&[f64]>,
        rhs: &[f64],
        out: &mut [f64],
    ) -> Result<(), LinearSolverError> {
        self.factorize(h, damping)?;
        self.solve(rhs, out)
    }
}

/// Builds the linear solver of `kind` for `structure` (symbolic analysis happens here).
pub fn make_linear_solver(
    kind: crate::solver::options::LinearSolverKind,
    structure: &Arc<BlockStructure>,
) -> Result<Box<dyn LinearSolver>, LinearSolverError> {
    use crate::solver::options::LinearSolverKind as K;
    match kind {
        K::DenseCholesky => Ok(Box::new(DenseCholesky::new(structure.dimension()))),
        K::SparseCholesky => Ok(Box::new(SparseCholesky::new(structure)?)),
        K::DenseSchur => Ok(Box::new(SchurComplement::new(
            structure,
            SchurFactorization::Dense,
        )?)),
        K::SparseSchur => Ok(Box::new(SchurComplement::new(
            structure,
            SchurFactorization::Sparse,
        )?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3-block system (sizes 2, 1, 3) with couplings (0,1), (1,2), filled with a random SPD
    /// matrix restricted to that pattern plus a strong diagonal.
    pub(crate) fn sample_matrix() -> BlockSparseMatrix {
        let mut pairs = vec![(1, 0), (1, 2)];
        let s = Arc::new(BlockStructure::new(
            vec![2, 1, 3],
            vec![false; 3],
            &mut pairs,
        ));
        let mut m = BlockSparseMatrix::zeros(s.clone());
        let mut seed = 7u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as f64 / (1u64 << 31) as f64) - 0.5
        };
        for e in &s.entries {
            let (nr, nc) = (s.block_sizes[e.row], s.block_sizes[e.col]);
            for i in 0..nr {
                for j in 0..nc {
                    let v = next();
                    m.values[e.offset + i * nc + j] = v;
                }
            }
            if e.row == e.col {
                // symmetrise and make dominant
                for i in 0..nr {
                    for j in 0..i {
                        m.values[e.offset + i * nc + j] = m.values[e.offset + j * nc + i];
                    }
                    m.values[e.offset + i * nc + i] = 4.0 + i as f64;
                }
            }
        }
        m
    }

    #[test]
    fn quadratic_form_without_marginalizable_is_the_pose_block_form() {
        let sample = sample_matrix();
        let mut pairs = vec![(1, 0), (1, 2)];
        // Block 1 (size 1) is eliminated: only blocks 0 and 2 (no coupling) remain.
        let s = Arc::new(BlockStructure::new(
            vec![2, 1, 3],
            vec![false, true, false],
            &mut pairs,
        ));
        let mut m = BlockSparseMatrix::zeros(s);
        m.values.copy_from_slice(&sample.values);
        let dense = m.to_dense();
        let v: Vec<f64> = (0..6).map(|i| 0.7 * i as f64 - 1.9).collect();
        let kept = [0usize, 1, 3, 4, 5];
        let mut expected = 0.0;
        for &i in &kept {
            for &j in &kept {
                expected += v[i] * dense[(i, j)] * v[j];
            }
        }
        let got = m.quadratic_form_without_marginalizable(&v);
        assert!((got - expected).abs() < 1e-12, "{got} vs {expected}");
        let mut scratch = vec![0.0; 6];
        assert!((m.quadratic_form(&v, &mut scratch) - got).abs() > 1e-6);
    }

    #[test]
    fn structure_and_products() {
        let m = sample_matrix();
        let s = &m.structure;
        assert_eq!(s.dimension(), 6);
        assert_eq!(s.entries.len(), 5);
        assert!(s.find(0, 1).is_some());
        assert!(s.find(0, 2).is_none());
        let dense = m.to_dense();
        let v: Vec<f64> = (0..6).map(|i| i as f64 - 2.5).collect();
        let mut out = vec![0.0; 6];
        m.multiply(&v, &mut out);
        let expected = &dense * nalgebra::DVector::from_vec(v.clone());
        for i in 0..6 {
            assert!((out[i] - expected[i]).abs() < 1e-12);
        }
        let mut d = vec![0.0; 6];
        m.diagonal(&mut d);
        for i in 0..6 {
            assert_eq!(d[i], dense[(i, i)]);
        }
    }

    #[test]
    fn dense_and_sparse_agree() {
        let m = sample_matrix();
        let rhs: Vec<f64> = (0..6).map(|i| (i as f64).sin()).collect();
        let damping = vec![0.1; 6];
        let mut dense = DenseCholesky::new(6);
        let mut sparse = SparseCholesky::new(&m.structure).expect("symbolic");
        let mut a = vec![0.0; 6];
        let mut b = vec![0.0; 6];
        for _ in 0..3 {
            dense
                .factorize_and_solve(&m, Some(&damping), &rhs, &mut a)
                .expect("dense");
            sparse
                .factorize_and_solve(&m, Some(&damping), &rhs, &mut b)
                .expect("sparse");
        }
        let mut damped = m.to_dense();
        for i in 0..6 {
            damped[(i, i)] += 0.1;
        }
        let x = damped
            .cholesky()
            .expect("spd")
            .solve(&nalgebra::DVector::from_vec(rhs.clone()));
        for i in 0..6 {
            assert!((a[i] - x[i]).abs() < 1e-12, "dense {i}");
            assert!((b[i] - x[i]).abs() < 1e-12, "sparse {i}");
        }
        assert_eq!(sparse.symbolic_factorizations(), 1);
        assert_eq!(sparse.numeric_factorizations(), 3);
    }

    #[test]
    fn not_positive_definite_is_an_error() {
        let mut m = sample_matrix();
        let s = m.structure.clone();
        let e = s.entries[s.diagonal_entries[1]];
        m.values[e.offset] = -10.0;
        let mut dense = DenseCholesky::new(6);
        let mut sparse = SparseCholesky::new(&s).expect("symbolic");
        let mut out = vec![0.0; 6];
        let rhs = vec![1.0; 6];
        assert!(matches!(
            dense.factorize_and_solve(&m, None, &rhs, &mut out),
            Err(LinearSolverError::NotPositiveDefinite { .. })
        ));
        assert!(matches!(
            sparse.factorize_and_solve(&m, None, &rhs, &mut out),
            Err(LinearSolverError::NotPositiveDefinite { .. })
        ));
        assert_eq!(
            sparse.solve(&rhs, &mut out),
            Err(LinearSolverError::NotFactorized)
        );
        // a zero row (an unconstrained variable) is not positive definite either
        let mut z = sample_matrix();
        for v in z.values.iter_mut() {
            *v = 0.0;
        }
        assert!(dense.factorize(&z, None).is_err());
        assert!(sparse.factorize(&z, None).is_err());
    }
}
