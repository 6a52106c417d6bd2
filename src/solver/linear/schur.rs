//! The Schur complement solver for bundle adjustment: the marginalizable blocks (points, 3-dof)
//! are eliminated and the reduced camera system `S = B − E C⁻¹ Eᵀ` is accumulated point by
//! point (`S_ij −= E_ip C_p⁻¹ E_jpᵀ` over the cameras i, j seeing point p), with the damping
//! added to both B and C before elimination; `S` is factored densely (`dense-schur`) or by the
//! sparse Cholesky with its symbolic analysis done once (`sparse-schur`), and the points are
//! recovered by back-substitution `Δz_p = C_p⁻¹ (w_p − Σ_i E_ipᵀ Δy_i)`.
//!
//! With a thread pool ([`LinearSolver::use_thread_pool`], `--threads N > 1`) the points'
//! C⁻¹, E and F are computed in parallel over chunks of points and S is accumulated in
//! parallel over ranges of its block columns, each range walking the points in order: S is
//! bit-identical to the single-threaded loop for every thread count. The back-substitution
//! and the factorisation of S stay single-threaded.
//!
//! All index maps (where each coupling block of H lives, where each camera pair of a point
//! lands in S) are computed once per structure; `factorize` and `solve` allocate nothing.

use std::sync::Arc;

use nalgebra::{Matrix3, SMatrix};
use rayon::ThreadPool;

use crate::solver::parallel::{balanced_boundaries, run_chunks, splitter};

use super::{
    BlockSparseMatrix, BlockStructure, DenseCholesky, LinearSolver, LinearSolverError,
    SparseCholesky,
};

/// Size of an eliminated block (a 3-D point).
const POINT_DOF: usize = 3;

/// How the reduced camera system is factored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SchurFactorization {
    /// Dense Cholesky of S (a few hundred cameras at most).
    Dense,
    /// Sparse Cholesky of S with a symbolic factorisation reused across iterations.
    Sparse,
}

impl SchurFactorization {
    /// The linear solver's name (`dense-schur`, `sparse-schur`).
    pub fn solver_name(self) -> &'static str {
        match self {
            SchurFactorization::Dense => "dense-schur",
            SchurFactorization::Sparse => "sparse-schur",
        }
    }
}

/// One camera–point coupling: the block `E_ip` of H and where its `F = E_ip C_p⁻¹` is kept.
#[derive(Clone, Copy, Debug)]
struct Coupling {
    /// Reduced (camera) block index in S.
    camera: usize,
    /// Offset of the coupling block's values in H.
    h_offset: usize,
    /// True when H stores the block as `point × camera` (the point block comes first).
    transposed: bool,
    /// Offset of `F = E C⁻¹` (`camera_size × 3`, row-major) in the F buffer.
    f_offset: usize,
}

/// One eliminated point block.
#[derive(Clone, Copy, Debug)]
struct EliminatedBlock {
    /// Offset of its diagonal block `C_p` in H.
    h_diagonal: usize,
    /// Scalar offset in the full system.
    offset: usize,
    /// Its couplings: `couplings[start..end]`.
    start: usize,
    end: usize,
    /// Its camera pairs (i ≤ j in coupling order): `pair_targets[pairs_start..]`.
    pairs_start: usize,
}

/// The Schur complement linear solver.
#[derive(Debug)]
pub struct SchurComplement {
    kind: SchurFactorization,
    /// Full-system scalar offset of each reduced block.
    reduced_full_offsets: Vec<usize>,
    /// (H offset, S offset, length) runs copying B into S.
    b_copies: Vec<(usize, usize, usize)>,
    /// (full scalar index, S value index) of each diagonal entry of B (for the damping).
    b_diagonal: Vec<(usize, usize)>,
    eliminated: Vec<EliminatedBlock>,
    couplings: Vec<Coupling>,
    /// For every eliminated block, for every pair (a ≤ b) of its couplings: offset of the S
    /// block (camera_a, camera_b) and whether S stores it transposed (camera_a > camera_b).
    pair_targets: Vec<(usize, bool)>,
    /// `E` (camera rows × 3, row-major) of every coupling that H stores point-first.
    e_values: Vec<f64>,
    /// `E C⁻¹` of every coupling, same layout.
    f_values: Vec<f64>,
    /// `C_p⁻¹` of every eliminated block.
    c_inverse: Vec<Matrix3<f64>>,
    /// The common size of all reduced blocks, if they share one (selects fixed-size code).
    uniform_camera_size: Option<usize>,
    s: BlockSparseMatrix,
    reduced_rhs: Vec<f64>,
    reduced_solution: Vec<f64>,
    inner: Box<dyn LinearSolver>,
    factorized: bool,
    /// The parallel accumulation's pool and maps (`None`: single-threaded).
    parallel: Option<ParallelSchur>,
}

/// The parallel Schur accumulation: points are prepared (C⁻¹, E, F) in parallel over chunks of
/// points, then S is accumulated in parallel over ranges of its block columns, each by one
/// thread walking all points in order and applying only the pairs landing in its range — the
/// same operations in the same order as the single-threaded loop, so S is bit-identical to it
/// for every thread count.
#[derive(Debug)]
struct ParallelSchur {
    pool: Arc<ThreadPool>,
    /// Chunk boundaries over the eliminated blocks.
    point_chunks: Vec<usize>,
    /// Per eliminated block: whether its damped C was positive definite in the last pass.
    point_ok: Vec<bool>,
    /// Boundaries of the accumulation's ranges of S block columns.
    column_chunks: Vec<usize>,
}

/// Chunks per thread (load balance).
const CHUNKS_PER_THREAD: usize = 8;

impl SchurComplement {
    /// Analyses `structure` (whose `marginalizable` blocks are eliminated) and builds the
    /// reduced system's structure and its factorisation (symbolic analysis happens here).
    ///
    /// Errors when no block is marginalizable, when an eliminated block is not 3-dimensional
    /// or when two eliminated blocks are coupled (the elimination would not be block-diagonal).
    pub fn new(
        structure: &Arc<BlockStructure>,
        kind: SchurFactorization,
    ) -> Result<Self, LinearSolverError> {
        let s = structure;
        let name = kind.solver_name();
        let n_blocks = s.block_count();
        let mut reduced_index = vec![usize::MAX; n_blocks];
        let mut reduced_sizes = Vec::new();
        let mut reduced_full_offsets = Vec::new();
        for (b, index) in reduced_index.iter_mut().enumerate() {
            if !s.marginalizable[b] {
                *index = reduced_sizes.len();
                reduced_sizes.push(s.block_sizes[b]);
                reduced_full_offsets.push(s.block_offsets[b]);
            } else if s.block_sizes[b] != POINT_DOF {
                return Err(LinearSolverError::Symbolic(format!(
                    "{name}: eliminated block {b} has size {}, only {POINT_DOF} is supported",
                    s.block_sizes[b]
                )));
            }
        }
        if reduced_sizes.len() == n_blocks {
            return Err(LinearSolverError::Symbolic(format!(
                "{name}: no marginalizable block to eliminate"
            )));
        }
        // couplings per eliminated block, and B's pattern
        let mut point_couplings: Vec<Vec<(usize, usize, bool)>> = vec![Vec::new(); n_blocks];
        let mut b_pairs = Vec::new();
        let mut b_entries = Vec::new();
        for e in &s.entries {
            let (row_m, col_m) = (s.marginalizable[e.row], s.marginalizable[e.col]);
            match (row_m, col_m) {
                (false, false) => {
                    b_entries.push(*e);
                    if e.row != e.col {
                        b_pairs.push((reduced_index[e.row], reduced_index[e.col]));
                    }
                }
                (true, true) => {
                    if e.row != e.col {
                        return Err(LinearSolverError::Symbolic(format!(
                            "{name}: eliminated blocks {} and {} are coupled",
                            e.row, e.col
                        )));
                    }
                }
                (false, true) => {
                    point_couplings[e.col].push((reduced_index[e.row], e.offset, false))
                }
                (true, false) => {
                    point_couplings[e.row].push((reduced_index[e.col], e.offset, true))
                }
            }
        }
        let mut pairs = b_pairs;
        for list in &point_couplings {
            for (a, &(ca, _, _)) in list.iter().enumerate() {
                for &(cb, _, _) in &list[a + 1..] {
                    pairs.push((ca, cb));
                }
            }
        }
        let s_structure = Arc::new(BlockStructure::new(
            reduced_sizes.clone(),
            vec![false; reduced_sizes.len()],
            &mut pairs,
        ));
        let find = |r: usize, c: usize| -> Result<usize, LinearSolverError> {
            s_structure
                .find(r, c)
                .map(|i| s_structure.entries[i].offset)
                .ok_or_else(|| LinearSolverError::Symbolic("Schur pattern is incomplete".into()))
        };
        let mut b_copies = Vec::with_capacity(b_entries.len());
        for e in &b_entries {
            let len = s.block_sizes[e.row] * s.block_sizes[e.col];
            b_copies.push((
                e.offset,
                find(reduced_index[e.row], reduced_index[e.col])?,
                len,
            ));
        }
        let mut b_diagonal = Vec::new();
        for (k, &size) in reduced_sizes.iter().enumerate() {
            let off = find(k, k)?;
            for i in 0..size {
                b_diagonal.push((reduced_full_offsets[k] + i, off + i * size + i));
            }
        }
        let mut eliminated = Vec::new();
        let mut couplings = Vec::new();
        let mut pair_targets = Vec::new();
        let mut f_len = 0;
        for (b, list) in point_couplings.iter().enumerate() {
            if !s.marginalizable[b] {
                continue;
            }
            let start = couplings.len();
            let pairs_start = pair_targets.len();
            for &(camera, h_offset, transposed) in list {
                couplings.push(Coupling {
                    camera,
                    h_offset,
                    transposed,
                    f_offset: f_len,
                });
                f_len += reduced_sizes[camera] * POINT_DOF;
            }
            for a in 0..list.len() {
                for c in a..list.len() {
                    let (ca, cb) = (list[a].0, list[c].0);
                    let target = find(ca.min(cb), ca.max(cb))?;
                    pair_targets.push((target, ca > cb));
                }
            }
            eliminated.push(EliminatedBlock {
                h_diagonal: s.entries[s.diagonal_entries[b]].offset,
                offset: s.block_offsets[b],
                start,
                end: couplings.len(),
                pairs_start,
            });
        }
        let inner: Box<dyn LinearSolver> = match kind {
            SchurFactorization::Dense => Box::new(DenseCholesky::new(s_structure.dimension())),
            SchurFactorization::Sparse => Box::new(SparseCholesky::new(&s_structure)?),
        };
        let reduced_dimension = s_structure.dimension();
        let uniform_camera_size = match reduced_sizes.first() {
            Some(&first) if reduced_sizes.iter().all(|&n| n == first) => Some(first),
            _ => None,
        };
        let n_eliminated = eliminated.len();
        Ok(Self {
            kind,
            reduced_full_offsets,
            b_copies,
            b_diagonal,
            eliminated,
            couplings,
            pair_targets,
            e_values: vec![0.0; f_len],
            f_values: vec![0.0; f_len],
            c_inverse: vec![Matrix3::zeros(); n_eliminated],
            uniform_camera_size,
            s: BlockSparseMatrix::zeros(s_structure),
            reduced_rhs: vec![0.0; reduced_dimension],
            reduced_solution: vec![0.0; reduced_dimension],
            inner,
            factorized: false,
            parallel: None,
        })
    }

    /// The reduced camera system of the last factorisation (tests, diagnostics). Like H, only
    /// the upper triangle of its diagonal blocks is meaningful (the factorisations read only
    /// that).
    pub fn reduced_system(&self) -> &BlockSparseMatrix {
        &self.s
    }

    /// Number of eliminated blocks.
    pub fn eliminated_blocks(&self) -> usize {
        self.eliminated.len()
    }
}

/// The inverse of a symmetric 3×3 matrix (upper triangle used) by cofactors, or `None` unless
/// it is positive definite (Sylvester's criterion on the leading minors, relative to the
/// diagonal's scale so that a numerically singular block is rejected too).
fn symmetric_positive_definite_inverse(c: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let (a, b, d) = (c[(0, 0)], c[(0, 1)], c[(0, 2)]);
    let (e, f, i) = (c[(1, 1)], c[(1, 2)], c[(2, 2)]);
    let scale = a.abs().max(e.abs()).max(i.abs());
    let minor2 = a * e - b * b;
    // cofactors of the symmetric matrix [[a, b, d], [b, e, f], [d, f, i]]
    let c00 = e * i - f * f;
    let c01 = d * f - b * i;
    let c02 = b * f - d * e;
    let c11 = a * i - d * d;
    let c12 = b * d - a * f;
    let det = a * c00 + b * c01 + d * c02;
    let tiny = 1e-14 * scale;
    if !(a > tiny && minor2 > tiny * scale && det > tiny * scale * scale && det.is_finite()) {
        return None;
    }
    let inv_det = 1.0 / det;
    Some(Matrix3::new(c00, c01, c02, c01, c11, c12, c02, c12, minor2) * inv_det)
}

/// `E` of a coupling (camera rows × 3, row-major): in place in H, or from the E buffer when H
/// stores the block point-first.
#[inline]
fn coupling_e<'a>(c: &Coupling, n: usize, e_values: &'a [f64], hv: &'a [f64]) -> &'a [f64] {
    if c.transposed {
        &e_values[c.f_offset..c.f_offset + n * POINT_DOF]
    } else {
        &hv[c.h_offset..c.h_offset + n * POINT_DOF]
    }
}

/// `S_ab −= F_a E_bᵀ` over all camera pairs of one point when every camera block has size
/// `N` (fixed-size products; `F_a` loaded once per camera). The S block `(a, b)` is N×N
/// row-major, or the block `(b, a)` when the pair's target is marked transposed.
#[inline]
fn subtract_point_fixed<const N: usize>(
    couplings: &[Coupling],
    pairs: &[(usize, bool)],
    f_values: &[f64],
    e_values: &[f64],
    hv: &[f64],
    sv: &mut [f64],
) {
    let mut pair = 0;
    for (a, ca) in couplings.iter().enumerate() {
        let fa = SMatrix::<f64, N, POINT_DOF>::from_row_slice(
            &f_values[ca.f_offset..ca.f_offset + N * POINT_DOF],
        );
        let fa_t = fa.transpose();
        for cb in &couplings[a..] {
            let eb = SMatrix::<f64, N, POINT_DOF>::from_row_slice(coupling_e(cb, N, e_values, hv));
            let (target, transposed) = pairs[pair];
            pair += 1;
            let out = &mut sv[target..target + N * N];
            // row-major out (a, b) is column-major (E_b F_aᵀ); row-major (b, a) is column-major
            // (F_a E_bᵀ)
            let m = if transposed {
                fa * eb.transpose()
            } else {
                eb * fa_t
            };
            for (o, v) in out.iter_mut().zip(m.as_slice()) {
                *o -= v;
            }
        }
    }
}

/// `out −= F_a E_bᵀ` for any block sizes (`F_a`: na×3, `E_b`: nb×3, row-major); `out` is the
/// S block `(a, b)` (na×nb row-major) or, when `transposed`, the block `(b, a)`.
fn subtract_dynamic(f: &[f64], e: &[f64], na: usize, nb: usize, out: &mut [f64], transposed: bool) {
    for (i, fr) in f.chunks_exact(POINT_DOF).enumerate() {
        for (j, er) in e.chunks_exact(POINT_DOF).enumerate() {
            let value = fr[0] * er[0] + fr[1] * er[1] + fr[2] * er[2];
            if transposed {
                out[j * na + i] -= value;
            } else {
                out[i * nb + j] -= value;
            }
        }
    }
}

/// The mutable per-point outputs of a contiguous range of eliminated blocks (from `first`):
/// C⁻¹, the point-first E copies and F of their couplings (from scalar `f_base`).
#[derive(Debug)]
struct PointRangeMut<'a> {
    first: usize,
    f_base: usize,
    c_inverse: &'a mut [Matrix3<f64>],
    point_ok: &'a mut [bool],
    e_values: &'a mut [f64],
    f_values: &'a mut [f64],
}

/// `E` (camera rows × 3, row-major) into `e` when H stores the coupling point-first, then
/// `F = E C⁻¹` into `f` (the single-threaded loop's arithmetic).
fn prepare_coupling(
    cp: &Coupling,
    n: usize,
    hv: &[f64],
    c_inv: &Matrix3<f64>,
    e: &mut [f64],
    f: &mut [f64],
) {
    let len = n * POINT_DOF;
    if cp.transposed {
        for k in 0..POINT_DOF {
            for i in 0..n {
                e[i * POINT_DOF + k] = hv[cp.h_offset + k * n + i];
            }
        }
    }
    let e: &[f64] = if cp.transposed {
        &e[..len]
    } else {
        &hv[cp.h_offset..cp.h_offset + len]
    };
    for (e_row, f_row) in e.chunks_exact(POINT_DOF).zip(f.chunks_exact_mut(POINT_DOF)) {
        for k in 0..POINT_DOF {
            f_row[k] =
                e_row[0] * c_inv[(0, k)] + e_row[1] * c_inv[(1, k)] + e_row[2] * c_inv[(2, k)];
        }
    }
}

/// `out −= F_a E_bᵀ` for one pair when both camera blocks have size `N`, computed exactly as
/// [`subtract_point_fixed`] does.
#[inline]
fn subtract_pair_fixed<const N: usize>(fa: &[f64], eb: &[f64], transposed: bool, out: &mut [f64]) {
    let fa = SMatrix::<f64, N, POINT_DOF>::from_row_slice(&fa[..N * POINT_DOF]);
    let fa_t = fa.transpose();
    let eb = SMatrix::<f64, N, POINT_DOF>::from_row_slice(&eb[..N * POINT_DOF]);
    let m = if transposed {
        fa * eb.transpose()
    } else {
        eb * fa_t
    };
    for (o, v) in out.iter_mut().zip(m.as_slice()) {
        *o -= v;
    }
}

impl SchurComplement {
    /// Switches the accumulation of S to the parallel path on `pool` (builds the per-S-block
    /// contribution lists once). S stays bit-identical to the single-threaded path.
    pub fn enable_parallelism(&mut self, pool: Arc<ThreadPool>) {
        let chunks = pool.current_num_threads().max(1) * CHUNKS_PER_THREAD;
        let threads = pool.current_num_threads().max(1);
        let structure = &self.s.structure;
        let mut column_weights = vec![1usize; structure.block_count()];
        for block in &self.eliminated {
            let couplings = &self.couplings[block.start..block.end];
            for (a, ca) in couplings.iter().enumerate() {
                for cb in &couplings[a..] {
                    let column = ca.camera.max(cb.camera);
                    column_weights[column] +=
                        structure.block_sizes[ca.camera] * structure.block_sizes[cb.camera];
                }
            }
        }
        let point_chunks = balanced_boundaries(
            self.eliminated.iter().map(|b| (b.end - b.start) + 1),
            chunks,
        );
        let column_chunks = balanced_boundaries(column_weights.into_iter(), threads);
        self.parallel = Some(ParallelSchur {
            pool,
            point_chunks,
            point_ok: vec![false; self.eliminated.len()],
            column_chunks,
        });
    }

    /// [`LinearSolver::factorize`] with the point preparation and the S accumulation on the
    /// pool.
    fn factorize_parallel(
        &mut self,
        h: &BlockSparseMatrix,
        damping: Option<&[f64]>,
    ) -> Result<(), LinearSolverError> {
        let Some(par) = self.parallel.as_mut() else {
            return Err(LinearSolverError::NotFactorized);
        };
        let hv = &h.values;
        let sizes = &self.s.structure.block_sizes;
        let sv = &mut self.s.values;
        sv.iter_mut().for_each(|v| *v = 0.0);
        for &(from, to, len) in &self.b_copies {
            sv[to..to + len].copy_from_slice(&hv[from..from + len]);
        }
        if let Some(d) = damping {
            for &(full, at) in &self.b_diagonal {
                sv[at] += d[full];
            }
        }
        let eliminated = &self.eliminated;
        let couplings = &self.couplings;
        let point_chunks = &par.point_chunks;
        let f_len = self.f_values.len();
        let f_start = |p: usize| {
            eliminated
                .get(p)
                .and_then(|b| couplings.get(b.start))
                .map_or(f_len, |c| c.f_offset)
        };
        // C⁻¹, E and F of every point, in parallel over chunks of points
        let view = PointRangeMut {
            first: 0,
            f_base: 0,
            c_inverse: &mut self.c_inverse,
            point_ok: &mut par.point_ok,
            e_values: &mut self.e_values,
            f_values: &mut self.f_values,
        };
        let split = splitter::<PointRangeMut<'_>, _>(|v, _c0, mid| {
            let at = point_chunks[mid];
            let f_at = f_start(at);
            let (c0, c1) = v.c_inverse.split_at_mut(at - v.first);
            let (o0, o1) = v.point_ok.split_at_mut(at - v.first);
            let (e0, e1) = v.e_values.split_at_mut(f_at - v.f_base);
            let (g0, g1) = v.f_values.split_at_mut(f_at - v.f_base);
            (
                PointRangeMut {
                    first: v.first,
                    f_base: v.f_base,
                    c_inverse: c0,
                    point_ok: o0,
                    e_values: e0,
                    f_values: g0,
                },
                PointRangeMut {
                    first: at,
                    f_base: f_at,
                    c_inverse: c1,
                    point_ok: o1,
                    e_values: e1,
                    f_values: g1,
                },
            )
        });
        let leaf = |v: PointRangeMut<'_>, c: usize| {
            let points = point_chunks[c]..point_chunks[c + 1];
            for (p, block) in points.clone().zip(&eliminated[points]) {
                let mut cm = Matrix3::from_row_slice(&hv[block.h_diagonal..block.h_diagonal + 9]);
                if let Some(d) = damping {
                    for k in 0..POINT_DOF {
                        cm[(k, k)] += d[block.offset + k];
                    }
                }
                let Some(c_inv) = symmetric_positive_definite_inverse(&cm) else {
                    v.point_ok[p - v.first] = false;
                    continue;
                };
                v.point_ok[p - v.first] = true;
                v.c_inverse[p - v.first] = c_inv;
                for cp in &couplings[block.start..block.end] {
                    let n = sizes[cp.camera];
                    let range = cp.f_offset - v.f_base..cp.f_offset - v.f_base + n * POINT_DOF;
                    prepare_coupling(
                        cp,
                        n,
                        hv,
                        &c_inv,
                        &mut v.e_values[range.clone()],
                        &mut v.f_values[range],
                    );
                }
            }
        };
        let chunk_count = point_chunks.len() - 1;
        par.pool
            .install(|| run_chunks(0, chunk_count, view, &split, &leaf));
        if let Some(p) = par.point_ok.iter().position(|ok| !ok) {
            return Err(LinearSolverError::NotPositiveDefinite {
                column: eliminated[p].offset,
            });
        }

        // S_ab −= F_a E_bᵀ, every S block in point order on one thread
        let structure = &self.s.structure;
        let (e_values, f_values) = (&self.e_values, &self.f_values);
        let uniform = self.uniform_camera_size;
        let par: &ParallelSchur = par;
        let column_offset = |column: usize| {
            structure
                .column_starts
                .get(column)
                .and_then(|&e| structure.entries.get(e))
                .map_or(structure.value_count, |entry| entry.offset)
        };
        let pair_targets = &self.pair_targets;
        let s_split = splitter::<(usize, &mut [f64]), _>(|(base, values), _c0, mid| {
            let at = column_offset(par.column_chunks[mid]);
            let (a, b) = values.split_at_mut(at - base);
            ((base, a), (at, b))
        });
        let s_leaf = |(base, values): (usize, &mut [f64]), c: usize| {
            let end = column_offset(par.column_chunks[c + 1]);
            if end == base {
                return;
            }
            for block in eliminated {
                let point_couplings = &couplings[block.start..block.end];
                let mut pair = block.pairs_start;
                for (a, ca) in point_couplings.iter().enumerate() {
                    let na = sizes[ca.camera];
                    let f = &f_values[ca.f_offset..ca.f_offset + na * POINT_DOF];
                    for cb in &point_couplings[a..] {
                        let (target, transposed) = pair_targets[pair];
                        pair += 1;
                        if target < base || target >= end {
                            continue;
                        }
                        let nb = sizes[cb.camera];
                        let eb = coupling_e(cb, nb, e_values, hv);
                        let out = &mut values[target - base..target - base + na * nb];
                        match uniform {
                            Some(9) => subtract_pair_fixed::<9>(f, eb, transposed, out),
                            Some(6) => subtract_pair_fixed::<6>(f, eb, transposed, out),
                            _ => subtract_dynamic(f, eb, na, nb, out, transposed),
                        }
                    }
                }
            }
        };
        let column_chunk_count = par.column_chunks.len() - 1;
        par.pool
            .install(|| run_chunks(0, column_chunk_count, (0, &mut sv[..]), &s_split, &s_leaf));
        self.inner.factorize(&self.s, None)?;
        self.factorized = true;
        Ok(())
    }
}

impl LinearSolver for SchurComplement {
    fn factorize(
        &mut self,
        h: &BlockSparseMatrix,
        damping: Option<&[f64]>,
    ) -> Result<(), LinearSolverError> {
        self.factorized = false;
        if self.parallel.is_some() {
            return self.factorize_parallel(h, damping);
        }
        let hv = &h.values;
        let sizes = &self.s.structure.block_sizes;
        let sv = &mut self.s.values;
        sv.iter_mut().for_each(|v| *v = 0.0);
        for &(from, to, len) in &self.b_copies {
            sv[to..to + len].copy_from_slice(&hv[from..from + len]);
        }
        if let Some(d) = damping {
            for &(full, at) in &self.b_diagonal {
                sv[at] += d[full];
            }
        }
        for (p, block) in self.eliminated.iter().enumerate() {
            let mut c = Matrix3::from_row_slice(&hv[block.h_diagonal..block.h_diagonal + 9]);
            if let Some(d) = damping {
                for k in 0..POINT_DOF {
                    c[(k, k)] += d[block.offset + k];
                }
            }
            let c_inv = symmetric_positive_definite_inverse(&c).ok_or(
                LinearSolverError::NotPositiveDefinite {
                    column: block.offset,
                },
            )?;
            self.c_inverse[p] = c_inv;
            let couplings = &self.couplings[block.start..block.end];
            // E (camera rows × 3, row-major: read in place from H when stored camera-first,
            // else transposed into the E buffer) and F = E C⁻¹ for every camera of this point
            for cp in couplings {
                let n = sizes[cp.camera];
                let len = n * POINT_DOF;
                if cp.transposed {
                    let e = &mut self.e_values[cp.f_offset..cp.f_offset + len];
                    for k in 0..POINT_DOF {
                        for i in 0..n {
                            e[i * POINT_DOF + k] = hv[cp.h_offset + k * n + i];
                        }
                    }
                }
                let e = if cp.transposed {
                    &self.e_values[cp.f_offset..cp.f_offset + len]
                } else {
                    &hv[cp.h_offset..cp.h_offset + len]
                };
                let f = &mut self.f_values[cp.f_offset..cp.f_offset + len];
                for (e_row, f_row) in e.chunks_exact(POINT_DOF).zip(f.chunks_exact_mut(POINT_DOF)) {
                    for k in 0..POINT_DOF {
                        f_row[k] = e_row[0] * c_inv[(0, k)]
                            + e_row[1] * c_inv[(1, k)]
                            + e_row[2] * c_inv[(2, k)];
                    }
                }
            }
            // S_ab −= F_a E_bᵀ
            let pairs = &self.pair_targets[block.pairs_start..];
            match self.uniform_camera_size {
                Some(9) => subtract_point_fixed::<9>(
                    couplings,
                    pairs,
                    &self.f_values,
                    &self.e_values,
                    hv,
                    sv,
                ),
                Some(6) => subtract_point_fixed::<6>(
                    couplings,
                    pairs,
                    &self.f_values,
                    &self.e_values,
                    hv,
                    sv,
                ),
                _ => {
                    let mut pair = 0;
                    for (a, ca) in couplings.iter().enumerate() {
                        let na = sizes[ca.camera];
                        let f = &self.f_values[ca.f_offset..ca.f_offset + na * POINT_DOF];
                        for cb in &couplings[a..] {
                            let nb = sizes[cb.camera];
                            let e = coupling_e(cb, nb, &self.e_values, hv);
                            let (target, transposed) = pairs[pair];
                            pair += 1;
                            let out = &mut sv[target..target + na * nb];
                            subtract_dynamic(f, e, na, nb, out, transposed);
                        }
                    }
                }
            }
        }
        self.inner.factorize(&self.s, None)?;
        self.factorized = true;
        Ok(())
    }

    fn solve(&mut self, rhs: &[f64], out: &mut [f64]) -> Result<(), LinearSolverError> {
        if !self.factorized {
            return Err(LinearSolverError::NotFactorized);
        }
        let sizes = &self.s.structure.block_sizes;
        let s_offsets = &self.s.structure.block_offsets;
        // v − Σ_p F_p w_p
        for (k, &full) in self.reduced_full_offsets.iter().enumerate() {
            let n = sizes[k];
            self.reduced_rhs[s_offsets[k]..s_offsets[k] + n].copy_from_slice(&rhs[full..full + n]);
        }
        for block in &self.eliminated {
            let w = &rhs[block.offset..block.offset + POINT_DOF];
            for cp in &self.couplings[block.start..block.end] {
                let n = sizes[cp.camera];
                let base = s_offsets[cp.camera];
                let f = &self.f_values[cp.f_offset..cp.f_offset + n * POINT_DOF];
                let r = &mut self.reduced_rhs[base..base + n];
                for (ri, fr) in r.iter_mut().zip(f.chunks_exact(POINT_DOF)) {
                    *ri -= fr[0] * w[0] + fr[1] * w[1] + fr[2] * w[2];
                }
            }
        }
        self.inner
            .solve(&self.reduced_rhs, &mut self.reduced_solution)?;
        for (k, &full) in self.reduced_full_offsets.iter().enumerate() {
            let n = sizes[k];
            out[full..full + n]
                .copy_from_slice(&self.reduced_solution[s_offsets[k]..s_offsets[k] + n]);
        }
        // Δz_p = C⁻¹ w_p − Σ_i F_ipᵀ Δy_i
        for (p, block) in self.eliminated.iter().enumerate() {
            let w = &rhs[block.offset..block.offset + POINT_DOF];
            let c_inv = &self.c_inverse[p];
            let mut z = [0.0; POINT_DOF];
            for (k, zk) in z.iter_mut().enumerate() {
                *zk = c_inv[(k, 0)] * w[0] + c_inv[(k, 1)] * w[1] + c_inv[(k, 2)] * w[2];
            }
            for cp in &self.couplings[block.start..block.end] {
                let n = sizes[cp.camera];
                let y = &self.reduced_solution[s_offsets[cp.camera]..s_offsets[cp.camera] + n];
                let f = &self.f_values[cp.f_offset..cp.f_offset + n * POINT_DOF];
                for (yi, fr) in y.iter().zip(f.chunks_exact(POINT_DOF)) {
                    z[0] -= fr[0] * yi;
                    z[1] -= fr[1] * yi;
                    z[2] -= fr[2] * yi;
                }
            }
            out[block.offset..block.offset + POINT_DOF].copy_from_slice(&z);
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(LinearSolverError::NonFinite);
        }
        Ok(())
    }

    fn symbolic_factorizations(&self) -> usize {
        self.inner.symbolic_factorizations()
    }

    fn use_thread_pool(&mut self, pool: Arc<ThreadPool>) {
        self.enable_parallelism(pool);
    }

    fn name(&self) -> &'static str {
        self.kind.solver_name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_by_three_inverse_matches_and_rejects_indefinite() {
        let c = Matrix3::new(4.0, 1.0, -0.5, 1.0, 3.0, 0.25, -0.5, 0.25, 2.0);
        let inv = symmetric_positive_definite_inverse(&c).expect("positive definite");
        let identity = c * inv;
        assert!((identity - Matrix3::identity()).norm() < 1e-14);
        let indefinite = Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(symmetric_positive_definite_inverse(&indefinite).is_none());
        let singular = Matrix3::new(1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(symmetric_positive_definite_inverse(&singular).is_none());
        assert!(symmetric_positive_definite_inverse(&Matrix3::zeros()).is_none());
    }
}
