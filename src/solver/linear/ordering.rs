//! Fill-reducing orderings on the BLOCK graph (one node per free parameter block), expanded to
//! scalar permutations that keep each block's columns together: approximate minimum degree
//! (faer's AMD) and a nested dissection by level-set separators with AMD on the leaves. The
//! sparse Cholesky analyses both and keeps the one with fewer factorisation flops.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::reborrow::Reborrow;
use faer::sparse::linalg::amd;
use faer::sparse::SymbolicSparseColMat;

use super::{BlockStructure, LinearSolverError};

/// Parts with at most this many blocks are ordered by AMD instead of being dissected.
const LEAF_SIZE: usize = 64;

/// Undirected block adjacency (no self loops) of the structure.
pub(crate) fn block_adjacency(s: &BlockStructure) -> Vec<Vec<usize>> {
    let mut adjacency = vec![Vec::new(); s.block_count()];
    for e in &s.entries {
        if e.row != e.col {
            adjacency[e.row].push(e.col);
            adjacency[e.col].push(e.row);
        }
    }
    adjacency
}

/// AMD order (forward: position → block) of the subgraph induced by `nodes`.
fn amd_order(
    adjacency: &[Vec<usize>],
    nodes: &[usize],
    local: &mut [usize],
) -> Result<Vec<usize>, LinearSolverError> {
    let n = nodes.len();
    if n <= 2 {
        return Ok(nodes.to_vec());
    }
    for (i, &v) in nodes.iter().enumerate() {
        local[v] = i;
    }
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0);
    for &v in nodes {
        let mut column: Vec<usize> = adjacency[v]
            .iter()
            .filter(|&&u| local[u] != usize::MAX)
            .map(|&u| local[u])
            .collect();
        column.push(local[v]);
        column.sort_unstable();
        column.dedup();
        row_idx.extend(column);
        col_ptr.push(row_idx.len());
    }
    for &v in nodes {
        local[v] = usize::MAX;
    }
    let nnz = row_idx.len();
    let graph = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, row_idx);
    let mut forward = vec![0usize; n];
    let mut inverse = vec![0usize; n];
    let mut buffer = MemBuffer::new(amd::order_scratch::<usize>(n, nnz));
    amd::order(
        &mut forward,
        &mut inverse,
        graph.rb(),
        amd::Control::default(),
        MemStack::new(&mut buffer),
    )
    .map_err(|e| LinearSolverError::Symbolic(format!("{e:?}")))?;
    Ok(forward.iter().map(|&i| nodes[i]).collect())
}

/// AMD on the whole block graph.
pub(crate) fn block_amd(adjacency: &[Vec<usize>]) -> Result<Vec<usize>, LinearSolverError> {
    let nodes: Vec<usize> = (0..adjacency.len()).collect();
    let mut local = vec![usize::MAX; adjacency.len()];
    amd_order(adjacency, &nodes, &mut local)
}

/// Breadth-first levels from `start` within the nodes marked `part` in `membership`.
fn bfs_levels(
    adjacency: &[Vec<usize>],
    start: usize,
    membership: &[usize],
    part: usize,
    level: &mut [usize],
) -> Vec<Vec<usize>> {
    let mut levels = vec![vec![start]];
    level[start] = 0;
    loop {
        let mut next = Vec::new();
        let depth = levels.len();
        for &v in levels.last().map(Vec::as_slice).unwrap_or(&[]) {
            for &u in &adjacency[v] {
                if membership[u] == part && level[u] == usize::MAX {
                    level[u] = depth;
                    next.push(u);
                }
            }
        }
        if next.is_empty() {
            break;
        }
        levels.push(next);
    }
    levels
}

/// Nested dissection order (forward: position → block) of the block graph.
pub(crate) fn nested_dissection(adjacency: &[Vec<usize>]) -> Result<Vec<usize>, LinearSolverError> {
    let n = adjacency.len();
    let mut membership = vec![0usize; n];
    let mut level = vec![usize::MAX; n];
    let mut local = vec![usize::MAX; n];
    let mut next_part = 1usize;
    let mut order = Vec::with_capacity(n);
    // Work items: Dissect(nodes) or Emit(nodes) (separators, emitted after their parts).
    enum Work {
        Dissect(Vec<usize>),
        Emit(Vec<usize>),
    }
    let mut stack = vec![Work::Dissect((0..n).collect())];
    while let Some(work) = stack.pop() {
        let nodes = match work {
            Work::Emit(nodes) => {
                order.extend(nodes);
                continue;
            }
            Work::Dissect(nodes) => nodes,
        };
        if nodes.len() <= LEAF_SIZE {
            order.extend(amd_order(adjacency, &nodes, &mut local)?);
            continue;
        }
        let part = next_part;
        next_part += 1;
        for &v in &nodes {
            membership[v] = part;
        }
        // components
        let first = bfs_levels(adjacency, nodes[0], &membership, part, &mut level);
        let reached: usize = first.iter().map(Vec::len).sum();
        if reached < nodes.len() {
            let component: Vec<usize> = first.concat();
            let rest: Vec<usize> = nodes
                .iter()
                .copied()
                .filter(|&v| level[v] == usize::MAX)
                .collect();
            for &v in &nodes {
                level[v] = usize::MAX;
            }
            stack.push(Work::Dissect(rest));
            stack.push(Work::Dissect(component));
            continue;
        }
        // pseudo-peripheral start: the last node of the deepest level
        let far = *first.last().and_then(|l| l.last()).unwrap_or(&nodes[0]);
        for &v in &nodes {
            level[v] = usize::MAX;
        }
        let levels = bfs_levels(adjacency, far, &membership, part, &mut level);
        for &v in &nodes {
            level[v] = usize::MAX;
        }
        if levels.len() < 3 {
            order.extend(amd_order(adjacency, &nodes, &mut local)?);
            continue;
        }
        // the smallest level whose two sides each hold at least 30 % of the nodes
        let total = nodes.len();
        let mut before = 0usize;
        let mut best: Option<(usize, usize)> = None;
        let mut median = 1usize;
        for (l, nodes_at) in levels.iter().enumerate() {
            let after = total - before - nodes_at.len();
            if before * 2 < total {
                median = l;
            }
            let balanced = before * 10 >= total * 3 && after * 10 >= total * 3;
            let interior = l > 0 && l + 1 < levels.len();
            if interior && balanced && best.is_none_or(|(_, size)| nodes_at.len() < size) {
                best = Some((l, nodes_at.len()));
            }
            before += nodes_at.len();
        }
        let split = best.map_or(median.clamp(1, levels.len() - 2), |(l, _)| l);
        // Only the level's nodes that touch the next level separate; the others join the
        // left part.
        let mut left: Vec<usize> = levels[..split].concat();
        for &v in &levels[split + 1] {
            level[v] = 1;
        }
        let mut separator = Vec::new();
        for &v in &levels[split] {
            if adjacency[v].iter().any(|&u| level[u] == 1) {
                separator.push(v);
            } else {
                left.push(v);
            }
        }
        for &v in &levels[split + 1] {
            level[v] = usize::MAX;
        }
        let right: Vec<usize> = levels[split + 1..].concat();
        stack.push(Work::Emit(separator));
        stack.push(Work::Dissect(right));
        stack.push(Work::Dissect(left));
    }
    Ok(order)
}

/// Expands a block order to a scalar permutation `(forward, inverse)`.
pub(crate) fn expand(s: &BlockStructure, block_order: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let n = s.dimension();
    let mut forward = Vec::with_capacity(n);
    for &b in block_order {
        forward.extend(s.block_offsets[b]..s.block_offsets[b + 1]);
    }
    let mut inverse = vec![0usize; n];
    for (position, &original) in forward.iter().enumerate() {
        inverse[original] = position;
    }
    (forward, inverse)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(w: usize, h: usize) -> Vec<Vec<usize>> {
        let mut adjacency = vec![Vec::new(); w * h];
        for y in 0..h {
            for x in 0..w {
                let v = y * w + x;
                if x + 1 < w {
                    adjacency[v].push(v + 1);
                    adjacency[v + 1].push(v);
                }
                if y + 1 < h {
                    adjacency[v].push(v + w);
                    adjacency[v + w].push(v);
                }
            }
        }
        adjacency
    }

    #[test]
    fn orders_are_permutations() {
        let mut g = grid(30, 20);
        // and a disconnected extra piece
        g.push(vec![]);
        for order in [
            nested_dissection(&g).expect("nd"),
            block_amd(&g).expect("amd"),
        ] {
            let mut seen = vec![false; g.len()];
            for &v in &order {
                assert!(!seen[v]);
                seen[v] = true;
            }
            assert!(seen.iter().all(|&s| s));
        }
    }
}
