//! The ONE evaluation/linearisation path shared by every method: evaluates the residual blocks
//! (and their Jacobians, analytic or by central differences on the manifold), applies the
//! information matrix and the robust kernel (g2o's first-order ρ′ weighting) and assembles the
//! block-sparse H = Σ ρ′JᵀΩJ over the free parameter blocks and the gradient g = Σ ρ′JᵀΩe.
//!
//! The structure (which blocks are free, which H blocks exist, where each residual's products
//! go) is computed once in [`Linearizer::new`]; evaluations reuse preallocated buffers.
//!
//! With [`Linearizer::enable_parallelism`] (`--threads N > 1`, a pool owned by the solve) the
//! residual blocks are evaluated in parallel over chunks into per-residual buffers allocated
//! once, and H and g are accumulated in parallel over ranges of block columns, each range
//! walking the residuals in order: every H/g entry receives the same additions in the same
//! order as in the single-threaded pass, so results are bit-identical for every thread count
//! (including 1, which uses the original sequential loop and no pool at all).
//!
//! The engine keeps its own state vector `x` (all blocks' ambient values concatenated), so
//! trial points are evaluated without touching the [`Problem`] until the solve ends.

use std::sync::Arc;

use rayon::ThreadPool;

use super::linear::{BlockSparseMatrix, BlockStructure};
use super::problem::{Differentiation, Information, Problem};
use crate::solver::parallel::{balanced_boundaries, run_chunks, splitter};

/// Residual blocks with up to this many parameter blocks are evaluated without allocation.
const INLINE_PARAMETERS: usize = 8;

/// One H-block update of a residual: `H[lo, hi] += J_loᵀ · W · J_hi`.
#[derive(Clone, Copy, Debug)]
struct PairTask {
    /// Residual-local parameter index with the smaller free index.
    lo: usize,
    /// Residual-local parameter index with the larger (or equal) free index.
    hi: usize,
    /// Index into the block structure's entries.
    entry: usize,
}

#[derive(Clone, Copy, Debug)]
struct ResidualLayout {
    /// Index of the residual block in the problem.
    id: usize,
    /// Start of its parameter ids in `flat_parameters`.
    parameter_start: usize,
    /// Number of parameter blocks.
    parameter_count: usize,
    /// Residual size.
    size: usize,
    /// Range in `pair_tasks`.
    pair_start: usize,
    pair_end: usize,
}

/// Cost of one evaluation pass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Evaluation {
    /// ½Σρ(s).
    pub cost: f64,
    /// Σs.
    pub chi2: f64,
}

/// The shared evaluator and assembler. See the module documentation.
#[derive(Debug)]
pub struct Linearizer {
    ambient_offsets: Vec<usize>,
    ambient_sizes: Vec<usize>,
    tangent_sizes: Vec<usize>,
    free_index: Vec<Option<usize>>,
    free_blocks: Vec<usize>,
    tangent_offsets: Vec<usize>,
    residuals: Vec<ResidualLayout>,
    flat_parameters: Vec<usize>,
    pair_tasks: Vec<PairTask>,
    structure: Arc<BlockStructure>,
    /// H over the free blocks (upper blocks).
    pub hessian: BlockSparseMatrix,
    /// g = Σ ρ′JᵀΩe (the gradient of the cost ½Σρ).
    pub gradient: Vec<f64>,
    residual: Vec<f64>,
    weighted_residual: Vec<f64>,
    jacobians: Vec<f64>,
    weighted_jacobians: Vec<f64>,
    jacobian_offsets: Vec<usize>,
    scratch: DifferenceScratch,
    /// The parallel path's pool and buffers (`None`: the single-threaded path).
    parallel: Option<ParallelState>,
    /// Number of cost-only passes.
    pub residual_evaluations: usize,
    /// Number of linearisation passes.
    pub jacobian_evaluations: usize,
}

impl Linearizer {
    /// Analyses the problem's structure (active residuals, free blocks, H pattern).
    pub fn new(problem: &Problem) -> Self {
        let blocks = problem.parameter_blocks();
        let mut ambient_offsets = Vec::with_capacity(blocks.len() + 1);
        let mut ambient_sizes = Vec::with_capacity(blocks.len());
        let mut tangent_sizes = Vec::with_capacity(blocks.len());
        let mut free_index = Vec::with_capacity(blocks.len());
        let mut free_blocks = Vec::new();
        let mut tangent_offsets = vec![0];
        let mut ambient = 0;
        let mut max_ambient = 0;
        let mut max_tangent = 0;
        for (i, b) in blocks.iter().enumerate() {
            ambient_offsets.push(ambient);
            let (a, t) = (b.manifold.ambient_size(), b.manifold.tangent_size());
            ambient += a;
            max_ambient = max_ambient.max(a);
            max_tangent = max_tangent.max(t);
            ambient_sizes.push(a);
            tangent_sizes.push(t);
            if b.fixed || t == 0 {
                free_index.push(None);
            } else {
                free_index.push(Some(free_blocks.len()));
                free_blocks.push(i);
                let last = tangent_offsets.last().copied().unwrap_or(0);
                tangent_offsets.push(last + t);
            }
        }
        ambient_offsets.push(ambient);

        let mut residuals = Vec::new();
        let mut flat_parameters = Vec::new();
        let mut pairs = Vec::new();
        let mut max_residual = 0;
        let mut max_jacobian = 0;
        let mut max_parameters = 0;
        for (id, r) in problem.residual_blocks().iter().enumerate() {
            if !r.active {
                continue;
            }
            let size = r.function.residual_size();
            max_residual = max_residual.max(size);
            max_parameters = max_parameters.max(r.parameters.len());
            let mut jac = 0;
            let free: Vec<usize> = r
                .parameters
                .iter()
                .filter_map(|p| free_index[p.0])
                .collect();
            for p in &r.parameters {
                if free_index[p.0].is_some() {
                    jac += size * tangent_sizes[p.0];
                }
            }
            max_jacobian = max_jacobian.max(jac);
            for (i, &a) in free.iter().enumerate() {
                for &b in &free[i + 1..] {
                    pairs.push((a, b));
                }
            }
            residuals.push(ResidualLayout {
                id,
                parameter_start: flat_parameters.len(),
                parameter_count: r.parameters.len(),
                size,
                pair_start: 0,
                pair_end: 0,
            });
            flat_parameters.extend(r.parameters.iter().map(|p| p.0));
        }
        let free_sizes: Vec<usize> = free_blocks.iter().map(|&b| tangent_sizes[b]).collect();
        let marginalizable = free_blocks
            .iter()
            .map(|&b| blocks[b].marginalizable)
            .collect();
        let structure = Arc::new(BlockStructure::new(free_sizes, marginalizable, &mut pairs));

        let mut pair_tasks = Vec::new();
        for layout in residuals.iter_mut() {
            layout.pair_start = pair_tasks.len();
            let ids = &flat_parameters
                [layout.parameter_start..layout.parameter_start + layout.parameter_count];
            for i in 0..ids.len() {
                for j in i..ids.len() {
                    let (Some(fi), Some(fj)) = (free_index[ids[i]], free_index[ids[j]]) else {
                        continue;
                    };
                    let (lo, hi, row, col) = if fi <= fj {
                        (i, j, fi, fj)
                    } else {
                        (j, i, fj, fi)
                    };
                    let entry = structure
                        .find(row, col)
                        .expect("every coupled pair was added to the block structure");
                    pair_tasks.push(PairTask { lo, hi, entry });
                }
            }
            layout.pair_end = pair_tasks.len();
        }
        let dimension = structure.dimension();
        Self {
            ambient_offsets,
            ambient_sizes,
            tangent_sizes,
            free_index,
            free_blocks,
            tangent_offsets,
            residuals,
            flat_parameters,
            pair_tasks,
            hessian: BlockSparseMatrix::zeros(structure.clone()),
            structure,
            gradient: vec![0.0; dimension],
            residual: vec![0.0; max_residual],
            weighted_residual: vec![0.0; max_residual],
            jacobians: vec![0.0; max_jacobian],
            weighted_jacobians: vec![0.0; max_jacobian],
            jacobian_offsets: vec![usize::MAX; max_parameters],
            scratch: DifferenceScratch::new(max_residual, max_ambient, max_tangent),
            parallel: None,
            residual_evaluations: 0,
            jacobian_evaluations: 0,
        }
    }

    /// The block structure of H.
    pub fn structure(&self) -> &Arc<BlockStructure> {
        &self.structure
    }

    /// Dimension of the free tangent space.
    pub fn tangent_dimension(&self) -> usize {
        self.structure.dimension()
    }

    /// Number of active residual blocks.
    pub fn residual_count(&self) -> usize {
        self.residuals.len()
    }

    /// Number of free parameter blocks.
    pub fn free_block_count(&self) -> usize {
        self.free_blocks.len()
    }

    /// Length of the full ambient state vector.
    pub fn ambient_dimension(&self) -> usize {
        self.ambient_offsets.last().copied().unwrap_or(0)
    }

    /// Copies the problem's values into a state vector.
    pub fn gather(&self, problem: &Problem, x: &mut [f64]) {
        for (i, b) in problem.parameter_blocks().iter().enumerate() {
            let o = self.ambient_offsets[i];
            x[o..o + self.ambient_sizes[i]].copy_from_slice(&b.values);
        }
    }

    /// Writes the free blocks of a state vector back into the problem.
    pub fn scatter(&self, x: &[f64], problem: &mut Problem) {
        for &b in &self.free_blocks {
            let o = self.ambient_offsets[b];
            problem.parameter_blocks_mut()[b]
                .values
                .copy_from_slice(&x[o..o + self.ambient_sizes[b]]);
        }
    }

    /// `out = x ⊞ δ` for the free blocks (fixed blocks are copied).
    pub fn plus(&self, problem: &Problem, x: &[f64], delta: &[f64], out: &mut [f64]) {
        out.copy_from_slice(x);
        let blocks = problem.parameter_blocks();
        for (f, &b) in self.free_blocks.iter().enumerate() {
            let (o, a) = (self.ambient_offsets[b], self.ambient_sizes[b]);
            let t0 = self.tangent_offsets[f];
            blocks[b].manifold.plus(
                &x[o..o + a],
                &delta[t0..t0 + self.tangent_sizes[b]],
                &mut out[o..o + a],
            );
        }
    }

    /// Ceres' projected-gradient max-norm `‖x − x ⊞ (−g)‖∞` over the free blocks.
    pub fn projected_gradient_norm(&mut self, problem: &Problem, x: &[f64]) -> f64 {
        let blocks = problem.parameter_blocks();
        let mut norm = 0.0f64;
        for (f, &b) in self.free_blocks.iter().enumerate() {
            let (o, a, t) = (
                self.ambient_offsets[b],
                self.ambient_sizes[b],
                self.tangent_sizes[b],
            );
            let t0 = self.tangent_offsets[f];
            let scratch = &mut self.scratch;
            for d in 0..t {
                scratch.unit_step[d] = -self.gradient[t0 + d];
            }
            blocks[b].manifold.plus(
                &x[o..o + a],
                &scratch.unit_step[..t],
                &mut scratch.perturbed[..a],
            );
            for k in 0..a {
                norm = norm.max((x[o + k] - scratch.perturbed[k]).abs());
            }
        }
        norm
    }

    /// Euclidean norm of the free blocks' ambient values (Ceres' parameter tolerance).
    pub fn free_ambient_norm(&self, x: &[f64]) -> f64 {
        self.free_difference_norm(x, None)
    }

    /// `‖x − y‖` over the free blocks' ambient values (or `‖x‖` when `y` is `None`).
    pub fn free_difference_norm(&self, x: &[f64], y: Option<&[f64]>) -> f64 {
        let mut sum = 0.0;
        for &b in &self.free_blocks {
            let (o, a) = (self.ambient_offsets[b], self.ambient_sizes[b]);
            for k in o..o + a {
                let v = x[k] - y.map_or(0.0, |y| y[k]);
                sum += v * v;
            }
        }
        sum.sqrt()
    }

    /// Cost at `x` without Jacobians. `None` when a residual cannot be evaluated or is not
    /// finite.
    pub fn evaluate_cost(&mut self, problem: &Problem, x: &[f64]) -> Option<Evaluation> {
        self.residual_evaluations += 1;
        self.pass(problem, x, false)
    }

    /// Cost, H and g at `x`. `None` when a residual or Jacobian cannot be evaluated or is not
    /// finite.
    pub fn linearize(&mut self, problem: &Problem, x: &[f64]) -> Option<Evaluation> {
        self.jacobian_evaluations += 1;
        self.hessian.set_zero();
        self.gradient.iter_mut().for_each(|g| *g = 0.0);
        let e = self.pass(problem, x, true);
        self.mirror_diagonal_blocks();
        e
    }

    /// Copies the upper triangle of every diagonal block into its lower triangle.
    fn mirror_diagonal_blocks(&mut self) {
        let s = &self.structure;
        for (b, &e) in s.diagonal_entries.iter().enumerate() {
            let n = s.block_sizes[b];
            let block = &mut self.hessian.values[s.entries[e].offset..][..n * n];
            for i in 0..n {
                for j in 0..i {
                    block[i * n + j] = block[j * n + i];
                }
            }
        }
    }

    fn pass(&mut self, problem: &Problem, x: &[f64], linearize: bool) -> Option<Evaluation> {
        if self.parallel.is_some() {
            return self.parallel_pass(problem, x, linearize);
        }
        let mut cost = 0.0;
        let mut chi2 = 0.0;
        for r in 0..self.residuals.len() {
            let (s, rho) = self.residual_term(problem, r, x, linearize)?;
            cost += 0.5 * rho;
            chi2 += s;
        }
        if cost.is_finite() && chi2.is_finite() {
            Some(Evaluation { cost, chi2 })
        } else {
            None
        }
    }

    /// Evaluates residual `r` (and assembles it when `linearize`); returns `(s, ρ(s))`.
    fn residual_term(
        &mut self,
        problem: &Problem,
        r: usize,
        x: &[f64],
        linearize: bool,
    ) -> Option<(f64, f64)> {
        let layout = self.residuals[r];
        let m = layout.size;
        let ids = &self.flat_parameters
            [layout.parameter_start..layout.parameter_start + layout.parameter_count];

        // Jacobian layout for this residual.
        let mut jac_len = 0;
        for (i, &p) in ids.iter().enumerate() {
            if self.free_index[p].is_some() {
                self.jacobian_offsets[i] = jac_len;
                jac_len += m * self.tangent_sizes[p];
            } else {
                self.jacobian_offsets[i] = usize::MAX;
            }
        }
        let shape = BlockShape {
            ambient_offsets: &self.ambient_offsets,
            ambient_sizes: &self.ambient_sizes,
            tangent_sizes: &self.tangent_sizes,
            free_index: &self.free_index,
        };
        let buffers = ResidualBuffers {
            residual: &mut self.residual[..m],
            weighted_residual: &mut self.weighted_residual[..m],
            jacobians: &mut self.jacobians[..jac_len],
            weighted_jacobians: &mut self.weighted_jacobians[..jac_len],
        };
        let (s, rho) = evaluate_residual_block(
            problem,
            x,
            shape,
            &layout,
            ids,
            &self.jacobian_offsets[..ids.len()],
            buffers,
            &mut self.scratch,
            linearize,
        )?;
        if !linearize {
            return Some((s, rho));
        }

        // gradient += Jᵀ(ρ′Ωe).
        for (i, &p) in ids.iter().enumerate() {
            let Some(f) = self.free_index[p] else {
                continue;
            };
            let t = self.tangent_sizes[p];
            let off = self.jacobian_offsets[i];
            let jac = &self.jacobians[off..off + m * t];
            let g0 = self.tangent_offsets[f];
            accumulate_gradient(
                m,
                t,
                jac,
                &self.weighted_residual[..m],
                &mut self.gradient[g0..g0 + t],
            );
        }

        // H blocks: H[lo, hi] += J_loᵀ (W J_hi).
        for task in &self.pair_tasks[layout.pair_start..layout.pair_end] {
            let (plo, phi) = (ids[task.lo], ids[task.hi]);
            let (nlo, nhi) = (self.tangent_sizes[plo], self.tangent_sizes[phi]);
            let jlo = &self.jacobians[self.jacobian_offsets[task.lo]..][..m * nlo];
            let wjhi = &self.weighted_jacobians[self.jacobian_offsets[task.hi]..][..m * nhi];
            let entry = self.structure.entries[task.entry];
            let target = &mut self.hessian.values[entry.offset..entry.offset + nlo * nhi];
            // A diagonal block only gets its upper triangle here (mirrored after the pass).
            accumulate_block(m, nlo, nhi, task.lo == task.hi, jlo, wjhi, target);
        }
        Some((s, rho))
    }
}

/// The per-parameter-block size tables of a [`Linearizer`] (shared, read-only).
#[derive(Clone, Copy, Debug)]
struct BlockShape<'a> {
    ambient_offsets: &'a [usize],
    ambient_sizes: &'a [usize],
    tangent_sizes: &'a [usize],
    free_index: &'a [Option<usize>],
}

/// Central-difference scratch of one evaluating thread.
#[derive(Clone, Debug)]
struct DifferenceScratch {
    residual_plus: Vec<f64>,
    residual_minus: Vec<f64>,
    perturbed: Vec<f64>,
    unit_step: Vec<f64>,
}

impl DifferenceScratch {
    fn new(max_residual: usize, max_ambient: usize, max_tangent: usize) -> Self {
        Self {
            residual_plus: vec![0.0; max_residual],
            residual_minus: vec![0.0; max_residual],
            perturbed: vec![0.0; max_ambient],
            unit_step: vec![0.0; max_tangent],
        }
    }
}

/// Where one residual block's evaluation goes: e (m), ρ′Ωe (m), J and ρ′ΩJ (per free
/// parameter block, m × tangent row-major, at the residual's Jacobian offsets).
#[derive(Debug)]
struct ResidualBuffers<'a> {
    residual: &'a mut [f64],
    weighted_residual: &'a mut [f64],
    jacobians: &'a mut [f64],
    weighted_jacobians: &'a mut [f64],
}

/// Evaluates one residual block at `x`: e, s = eᵀΩe, ρ(s) and, when `linearize`, J, ρ′ΩJ
/// and ρ′Ωe into `out`. Returns `(s, ρ(s))`, or `None` when the block fails or is not
/// finite. Shared by the sequential and the parallel pass (same arithmetic, same bits).
#[allow(clippy::too_many_arguments)]
fn evaluate_residual_block(
    problem: &Problem,
    x: &[f64],
    shape: BlockShape<'_>,
    layout: &ResidualLayout,
    ids: &[usize],
    jacobian_offsets: &[usize],
    out: ResidualBuffers<'_>,
    scratch: &mut DifferenceScratch,
    linearize: bool,
) -> Option<(f64, f64)> {
    let block = &problem.residual_blocks()[layout.id];
    let m = layout.size;
    let jac_len = out.jacobians.len();

    let mut inline: [&[f64]; INLINE_PARAMETERS] = Default::default();
    let mut heap: Vec<&[f64]> = Vec::new();
    let params: &[&[f64]] = if ids.len() <= INLINE_PARAMETERS {
        for (slot, &p) in inline.iter_mut().zip(ids) {
            let o = shape.ambient_offsets[p];
            *slot = &x[o..o + shape.ambient_sizes[p]];
        }
        &inline[..ids.len()]
    } else {
        heap.extend(ids.iter().map(|&p| {
            let o = shape.ambient_offsets[p];
            &x[o..o + shape.ambient_sizes[p]]
        }));
        &heap[..]
    };

    let residual = &mut out.residual[..m];
    let ok = if !linearize {
        block.function.evaluate(params, residual, None)
    } else {
        match block.function.differentiation() {
            Differentiation::Analytic => {
                let mut rest: &mut [f64] = &mut out.jacobians[..jac_len];
                let mut inline_slots: [Option<&mut [f64]>; INLINE_PARAMETERS] = Default::default();
                let mut heap_slots: Vec<Option<&mut [f64]>> = Vec::new();
                if ids.len() > INLINE_PARAMETERS {
                    heap_slots.resize_with(ids.len(), || None);
                }
                let slots: &mut [Option<&mut [f64]>] = if ids.len() <= INLINE_PARAMETERS {
                    &mut inline_slots[..ids.len()]
                } else {
                    &mut heap_slots[..]
                };
                for (i, &p) in ids.iter().enumerate() {
                    if shape.free_index[p].is_some() {
                        let (head, tail) = rest.split_at_mut(m * shape.tangent_sizes[p]);
                        slots[i] = Some(head);
                        rest = tail;
                    }
                }
                block.function.evaluate(params, residual, Some(slots))
            }
            Differentiation::Numeric { step } => {
                let mut ok = block.function.evaluate(params, residual, None);
                let blocks = problem.parameter_blocks();
                for (i, &p) in ids.iter().enumerate() {
                    if !ok {
                        break;
                    }
                    if shape.free_index[p].is_none() {
                        continue;
                    }
                    let (a, t) = (shape.ambient_sizes[p], shape.tangent_sizes[p]);
                    let o = shape.ambient_offsets[p];
                    let original = &x[o..o + a];
                    let manifold = &blocks[p].manifold;
                    let jac = &mut out.jacobians[jacobian_offsets[i]..jacobian_offsets[i] + m * t];
                    for d in 0..t {
                        for sign in [1.0, -1.0] {
                            scratch.unit_step[..t].iter_mut().for_each(|v| *v = 0.0);
                            scratch.unit_step[d] = sign * step;
                            manifold.plus(
                                original,
                                &scratch.unit_step[..t],
                                &mut scratch.perturbed[..a],
                            );
                            let target = if sign > 0.0 {
                                &mut scratch.residual_plus[..m]
                            } else {
                                &mut scratch.residual_minus[..m]
                            };
                            ok &= evaluate_with_replaced(
                                block.function.as_ref(),
                                params,
                                i,
                                &scratch.perturbed[..a],
                                target,
                            );
                        }
                        for row in 0..m {
                            jac[row * t + d] = (scratch.residual_plus[row]
                                - scratch.residual_minus[row])
                                / (2.0 * step);
                        }
                    }
                }
                ok
            }
        }
    };
    if !ok {
        return None;
    }
    let residual = &out.residual[..m];
    if residual.iter().any(|v| !v.is_finite()) {
        return None;
    }

    // s = eᵀΩe and Ωe.
    let weighted = &mut out.weighted_residual[..m];
    match &block.information {
        Information::Identity => weighted.copy_from_slice(residual),
        Information::Isotropic(w) => {
            for (o, e) in weighted.iter_mut().zip(residual) {
                *o = w * e;
            }
        }
        Information::Full(omega) => {
            for (row, o) in weighted.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (col, e) in residual.iter().enumerate() {
                    acc += omega[(row, col)] * e;
                }
                *o = acc;
            }
        }
    }
    let s: f64 = residual
        .iter()
        .zip(weighted.iter())
        .map(|(a, b)| a * b)
        .sum();
    let (rho, rho_prime) = block.kernel.evaluate(s.max(0.0));
    if !linearize {
        return Some((s, rho));
    }
    if out.jacobians[..jac_len].iter().any(|v| !v.is_finite()) {
        return None;
    }
    weighted.iter_mut().for_each(|v| *v *= rho_prime);

    // W·J per free block, W = ρ′Ω.
    for (i, &p) in ids.iter().enumerate() {
        if shape.free_index[p].is_none() {
            continue;
        }
        let t = shape.tangent_sizes[p];
        let off = jacobian_offsets[i];
        let jac = &out.jacobians[off..off + m * t];
        let wjac = &mut out.weighted_jacobians[off..off + m * t];
        match &block.information {
            Information::Identity => {
                for (o, j) in wjac.iter_mut().zip(jac) {
                    *o = rho_prime * j;
                }
            }
            Information::Isotropic(w) => {
                let scale = rho_prime * w;
                for (o, j) in wjac.iter_mut().zip(jac) {
                    *o = scale * j;
                }
            }
            Information::Full(omega) => {
                // Ω is column-major; (ρ′Ω J)[row, :] = Σ_k ρ′Ω[row, k] J[k, :]
                let om = omega.as_slice();
                for row in 0..m {
                    let dst = &mut wjac[row * t..(row + 1) * t];
                    dst.iter_mut().for_each(|d| *d = 0.0);
                    for k in 0..m {
                        let w = rho_prime * om[k * m + row];
                        if w == 0.0 {
                            continue;
                        }
                        for (d, j) in dst.iter_mut().zip(&jac[k * t..(k + 1) * t]) {
                            *d += w * j;
                        }
                    }
                }
            }
        }
    }
    Some((s, rho))
}

/// `gradient (t) += Jᵀ · we` with `J` m × t row-major.
#[inline]
fn accumulate_gradient(
    m: usize,
    t: usize,
    jac: &[f64],
    weighted_residual: &[f64],
    gradient: &mut [f64],
) {
    for row in 0..m {
        let we = weighted_residual[row];
        let jrow = &jac[row * t..(row + 1) * t];
        for (g, j) in gradient.iter_mut().zip(jrow) {
            *g += j * we;
        }
    }
}

/// Evaluates `function` (residual only) with parameter `index` replaced by `replacement`.
fn evaluate_with_replaced(
    function: &dyn super::problem::ResidualFunction,
    params: &[&[f64]],
    index: usize,
    replacement: &[f64],
    out: &mut [f64],
) -> bool {
    if params.len() <= INLINE_PARAMETERS {
        let mut local: [&[f64]; INLINE_PARAMETERS] = Default::default();
        local[..params.len()].copy_from_slice(params);
        local[index] = replacement;
        function.evaluate(&local[..params.len()], out, None)
    } else {
        let mut local = params.to_vec();
        local[index] = replacement;
        function.evaluate(&local, out, None)
    }
}

/// `target (nlo × nhi) += aᵀ·b` with `a` m × nlo and `b` m × nhi (row-major); only the upper
/// triangle when `diagonal`. Common sizes are dispatched to fixed-size code the compiler
/// unrolls.
fn accumulate_block(
    m: usize,
    nlo: usize,
    nhi: usize,
    diagonal: bool,
    a: &[f64],
    b: &[f64],
    target: &mut [f64],
) {
    macro_rules! fixed {
        ($($m:literal, $l:literal, $h:literal);*) => {
            match (m, nlo, nhi) {
                $(($m, $l, $h) => accumulate_fixed::<$m, $l, $h>(diagonal, a, b, target),)*
                _ => accumulate_dynamic(m, nlo, nhi, diagonal, a, b, target),
            }
        };
    }
    fixed!(6, 6, 6; 3, 3, 3; 7, 7, 7; 2, 6, 6; 2, 6, 3; 2, 3, 6; 2, 3, 3; 3, 6, 6; 3, 6, 3; 3, 3, 6;
        2, 7, 7; 2, 7, 3; 2, 3, 7; 1, 1, 1; 2, 2, 2; 1, 2, 2)
}

#[inline(always)]
fn accumulate_fixed<const M: usize, const L: usize, const H: usize>(
    diagonal: bool,
    a: &[f64],
    b: &[f64],
    target: &mut [f64],
) {
    let (Some(a), Some(b), true) = (a.get(..M * L), b.get(..M * H), target.len() >= L * H) else {
        return accumulate_dynamic(M, L, H, diagonal, a, b, target);
    };
    let mut block = [[0.0f64; H]; L];
    for row in 0..M {
        for p in 0..L {
            let ap = a[row * L + p];
            for q in 0..H {
                block[p][q] += ap * b[row * H + q];
            }
        }
    }
    for p in 0..L {
        let start = if diagonal { p } else { 0 };
        for q in start..H {
            target[p * H + q] += block[p][q];
        }
    }
}

fn accumulate_dynamic(
    m: usize,
    nlo: usize,
    nhi: usize,
    diagonal: bool,
    a: &[f64],
    b: &[f64],
    target: &mut [f64],
) {
    for row in 0..m {
        let a = &a[row * nlo..(row + 1) * nlo];
        let b = &b[row * nhi..(row + 1) * nhi];
        for (p, &ap) in a.iter().enumerate() {
            if ap == 0.0 {
                continue;
            }
            let start = if diagonal { p } else { 0 };
            let dst = &mut target[p * nhi + start..(p + 1) * nhi];
            for (d, &bq) in dst.iter_mut().zip(&b[start..]) {
                *d += ap * bq;
            }
        }
    }
}

/// The parallel path: the pool and every residual's own output buffers. Evaluation runs in
/// parallel over chunks of residuals; H and g are then accumulated in parallel over ranges of
/// block columns, each range by one thread that walks all residuals in order and applies only
/// the products landing in its columns — exactly the additions, in exactly the order, of the
/// single-threaded pass, so the result is bit-identical to it for every thread count.
#[derive(Debug)]
struct ParallelState {
    pool: Arc<ThreadPool>,
    /// Residual `r`'s e and ρ′Ωe are at `residual_starts[r]..residual_starts[r + 1]`.
    residual_starts: Vec<usize>,
    /// Residual `r`'s J and ρ′ΩJ are at `jacobian_starts[r]..jacobian_starts[r + 1]`.
    jacobian_starts: Vec<usize>,
    /// Per entry of `flat_parameters`: its Jacobian's offset inside its residual's Jacobian
    /// buffer (`usize::MAX` for a fixed block).
    jacobian_offsets: Vec<usize>,
    residuals: Vec<f64>,
    weighted_residuals: Vec<f64>,
    jacobians: Vec<f64>,
    weighted_jacobians: Vec<f64>,
    /// `(s, ρ(s))` of every residual of the last pass (`None`: it failed).
    terms: Vec<Option<(f64, f64)>>,
    /// Chunk boundaries over the residuals.
    residual_chunks: Vec<usize>,
    /// Central-difference scratch, one per residual chunk.
    scratch: Vec<DifferenceScratch>,
    /// Boundaries of the accumulation's ranges of free blocks (H block columns and g blocks).
    column_chunks: Vec<usize>,
}

/// Chunks per thread (load balance against uneven residual costs).
const CHUNKS_PER_THREAD: usize = 8;

/// The H values and gradient entries of the block columns from `first` on (a contiguous
/// range of both, since H is stored column by column).
#[derive(Debug)]
struct ColumnRangeMut<'a> {
    first: usize,
    hessian: &'a mut [f64],
    gradient: &'a mut [f64],
}

/// Offset in H's values of the first block of column `column` (the value count past the end).
fn column_offset(structure: &BlockStructure, column: usize) -> usize {
    structure
        .column_starts
        .get(column)
        .and_then(|&e| structure.entries.get(e))
        .map_or(structure.value_count, |entry| entry.offset)
}

/// The mutable outputs of a contiguous range of residuals (starting at residual `first`) and
/// the scratch of its chunks.
#[derive(Debug)]
struct ResidualRangeMut<'a> {
    first: usize,
    residuals: &'a mut [f64],
    weighted_residuals: &'a mut [f64],
    jacobians: &'a mut [f64],
    weighted_jacobians: &'a mut [f64],
    terms: &'a mut [Option<(f64, f64)>],
    scratch: &'a mut [DifferenceScratch],
}

impl Linearizer {
    /// Switches this linearizer to the parallel path on `pool` (allocates every residual's
    /// output buffers and the accumulation maps once). Results stay bit-identical to the
    /// single-threaded path.
    pub fn enable_parallelism(&mut self, pool: Arc<ThreadPool>) {
        let threads = pool.current_num_threads().max(1);
        let chunks = threads * CHUNKS_PER_THREAD;
        let n = self.residuals.len();
        let mut residual_starts = Vec::with_capacity(n + 1);
        let mut jacobian_starts = Vec::with_capacity(n + 1);
        let mut jacobian_offsets = vec![usize::MAX; self.flat_parameters.len()];
        let mut residual_weights = Vec::with_capacity(n);
        let (mut residual_len, mut jacobian_len) = (0, 0);
        for layout in &self.residuals {
            residual_starts.push(residual_len);
            jacobian_starts.push(jacobian_len);
            let mut local = 0;
            let params = layout.parameter_start..layout.parameter_start + layout.parameter_count;
            for (offset, &p) in jacobian_offsets[params.clone()]
                .iter_mut()
                .zip(&self.flat_parameters[params])
            {
                if self.free_index[p].is_some() {
                    *offset = local;
                    local += layout.size * self.tangent_sizes[p];
                }
            }
            residual_len += layout.size;
            jacobian_len += local;
            residual_weights.push(layout.size + local);
        }
        residual_starts.push(residual_len);
        jacobian_starts.push(jacobian_len);

        // accumulation work per block column (H products landing there, gradient rows)
        let free_count = self.free_blocks.len();
        let mut column_weights = vec![1usize; free_count];
        for task in &self.pair_tasks {
            let entry = self.structure.entries[task.entry];
            column_weights[entry.col] +=
                self.structure.block_sizes[entry.row] * self.structure.block_sizes[entry.col];
        }
        for layout in &self.residuals {
            for k in layout.parameter_start..layout.parameter_start + layout.parameter_count {
                if let Some(f) = self.free_index[self.flat_parameters[k]] {
                    column_weights[f] += layout.size * self.structure.block_sizes[f];
                }
            }
        }
        let max_residual = self.residual.len();
        let max_ambient = self.scratch.perturbed.len();
        let max_tangent = self.scratch.unit_step.len();
        self.parallel = Some(ParallelState {
            pool,
            residual_starts,
            jacobian_starts,
            jacobian_offsets,
            residuals: vec![0.0; residual_len],
            weighted_residuals: vec![0.0; residual_len],
            jacobians: vec![0.0; jacobian_len],
            weighted_jacobians: vec![0.0; jacobian_len],
            terms: vec![None; n],
            residual_chunks: balanced_boundaries(residual_weights.iter().copied(), chunks),
            scratch: vec![DifferenceScratch::new(max_residual, max_ambient, max_tangent); chunks],
            column_chunks: balanced_boundaries(column_weights.iter().copied(), threads),
        });
    }

    /// Whether the parallel path is active.
    pub fn is_parallel(&self) -> bool {
        self.parallel.is_some()
    }

    /// [`Self::pass`] on the pool: parallel evaluation into per-residual buffers, then the cost
    /// summed in residual order and H and g accumulated per block in residual order.
    fn parallel_pass(
        &mut self,
        problem: &Problem,
        x: &[f64],
        linearize: bool,
    ) -> Option<Evaluation> {
        let par = self.parallel.as_mut()?;
        let shape = BlockShape {
            ambient_offsets: &self.ambient_offsets,
            ambient_sizes: &self.ambient_sizes,
            tangent_sizes: &self.tangent_sizes,
            free_index: &self.free_index,
        };
        let residual_layouts = &self.residuals;
        let flat_parameters = &self.flat_parameters;
        let residual_starts = &par.residual_starts;
        let jacobian_starts = &par.jacobian_starts;
        let jacobian_offsets = &par.jacobian_offsets;
        let residual_chunks = &par.residual_chunks;
        let chunk_count = par.scratch.len();
        let view = ResidualRangeMut {
            first: 0,
            residuals: &mut par.residuals,
            weighted_residuals: &mut par.weighted_residuals,
            jacobians: &mut par.jacobians,
            weighted_jacobians: &mut par.weighted_jacobians,
            terms: &mut par.terms,
            scratch: &mut par.scratch,
        };
        let split = splitter::<ResidualRangeMut<'_>, _>(|v, c0, mid| {
            let at = residual_chunks[mid];
            let r = residual_starts[at] - residual_starts[v.first];
            let j = jacobian_starts[at] - jacobian_starts[v.first];
            let (r0, r1) = v.residuals.split_at_mut(r);
            let (w0, w1) = v.weighted_residuals.split_at_mut(r);
            let (j0, j1) = v.jacobians.split_at_mut(j);
            let (k0, k1) = v.weighted_jacobians.split_at_mut(j);
            let (t0, t1) = v.terms.split_at_mut(at - v.first);
            let (s0, s1) = v.scratch.split_at_mut(mid - c0);
            (
                ResidualRangeMut {
                    first: v.first,
                    residuals: r0,
                    weighted_residuals: w0,
                    jacobians: j0,
                    weighted_jacobians: k0,
                    terms: t0,
                    scratch: s0,
                },
                ResidualRangeMut {
                    first: at,
                    residuals: r1,
                    weighted_residuals: w1,
                    jacobians: j1,
                    weighted_jacobians: k1,
                    terms: t1,
                    scratch: s1,
                },
            )
        });
        let leaf = |v: ResidualRangeMut<'_>, c: usize| {
            let (r_base, j_base) = (residual_starts[v.first], jacobian_starts[v.first]);
            let Some(scratch) = v.scratch.first_mut() else {
                return;
            };
            for r in residual_chunks[c]..residual_chunks[c + 1] {
                let layout = &residual_layouts[r];
                let params =
                    layout.parameter_start..layout.parameter_start + layout.parameter_count;
                let (rs, re) = (residual_starts[r] - r_base, residual_starts[r + 1] - r_base);
                let (js, je) = (jacobian_starts[r] - j_base, jacobian_starts[r + 1] - j_base);
                let out = ResidualBuffers {
                    residual: &mut v.residuals[rs..re],
                    weighted_residual: &mut v.weighted_residuals[rs..re],
                    jacobians: &mut v.jacobians[js..je],
                    weighted_jacobians: &mut v.weighted_jacobians[js..je],
                };
                v.terms[r - v.first] = evaluate_residual_block(
                    problem,
                    x,
                    shape,
                    layout,
                    &flat_parameters[params.clone()],
                    &jacobian_offsets[params],
                    out,
                    scratch,
                    linearize,
                );
            }
        };
        par.pool
            .install(|| run_chunks(0, chunk_count, view, &split, &leaf));

        let mut cost = 0.0;
        let mut chi2 = 0.0;
        for term in &par.terms {
            let (s, rho) = (*term)?;
            cost += 0.5 * rho;
            chi2 += s;
        }
        if !(cost.is_finite() && chi2.is_finite()) {
            return None;
        }
        if linearize {
            let structure = &self.structure;
            let tangent_offsets = &self.tangent_offsets;
            let free_index = &self.free_index;
            let pair_tasks = &self.pair_tasks;
            let par: &ParallelState = par;
            let view = ColumnRangeMut {
                first: 0,
                hessian: &mut self.hessian.values,
                gradient: &mut self.gradient,
            };
            let split = splitter::<ColumnRangeMut<'_>, _>(|v, _c0, mid| {
                let at = par.column_chunks[mid];
                let (h_first, g_first) =
                    (column_offset(structure, v.first), tangent_offsets[v.first]);
                let h_at = column_offset(structure, at);
                let (h0, h1) = v.hessian.split_at_mut(h_at - h_first);
                let (g0, g1) = v.gradient.split_at_mut(tangent_offsets[at] - g_first);
                (
                    ColumnRangeMut {
                        first: v.first,
                        hessian: h0,
                        gradient: g0,
                    },
                    ColumnRangeMut {
                        first: at,
                        hessian: h1,
                        gradient: g1,
                    },
                )
            });
            let leaf = |v: ColumnRangeMut<'_>, c: usize| {
                let columns = par.column_chunks[c]..par.column_chunks[c + 1];
                if columns.is_empty() {
                    return;
                }
                let (h_first, g_first) =
                    (column_offset(structure, v.first), tangent_offsets[v.first]);
                for (r, layout) in residual_layouts.iter().enumerate() {
                    let m = layout.size;
                    let j0 = par.jacobian_starts[r];
                    let ps = layout.parameter_start;
                    // gradient rows of this range's blocks, residual order
                    for local in 0..layout.parameter_count {
                        let Some(f) = free_index[flat_parameters[ps + local]] else {
                            continue;
                        };
                        if !columns.contains(&f) {
                            continue;
                        }
                        let (t0, t1) = (tangent_offsets[f], tangent_offsets[f + 1]);
                        let t = t1 - t0;
                        let j = j0 + par.jacobian_offsets[ps + local];
                        let rs = par.residual_starts[r];
                        accumulate_gradient(
                            m,
                            t,
                            &par.jacobians[j..j + m * t],
                            &par.weighted_residuals[rs..rs + m],
                            &mut v.gradient[t0 - g_first..t1 - g_first],
                        );
                    }
                    // H products landing in this range's columns, residual order
                    for task in &pair_tasks[layout.pair_start..layout.pair_end] {
                        let entry = structure.entries[task.entry];
                        if !columns.contains(&entry.col) {
                            continue;
                        }
                        let (nlo, nhi) = (
                            structure.block_sizes[entry.row],
                            structure.block_sizes[entry.col],
                        );
                        let lo = j0 + par.jacobian_offsets[ps + task.lo];
                        let hi = j0 + par.jacobian_offsets[ps + task.hi];
                        let target = &mut v.hessian[entry.offset - h_first..][..nlo * nhi];
                        accumulate_block(
                            m,
                            nlo,
                            nhi,
                            task.lo == task.hi,
                            &par.jacobians[lo..lo + m * nlo],
                            &par.weighted_jacobians[hi..hi + m * nhi],
                            target,
                        );
                    }
                }
            };
            let chunk_count = par.column_chunks.len() - 1;
            par.pool
                .install(|| run_chunks(0, chunk_count, view, &split, &leaf));
        }
        Some(Evaluation { cost, chi2 })
    }
}
