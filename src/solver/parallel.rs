//! Deterministic fork-join helpers for the solve-local rayon pool: splitting work into chunks
//! of about equal weight and running a leaf per chunk on disjoint mutable views. Used by the
//! linearisation and the Schur complement, whose results must not depend on the thread count.

/// `chunks + 1` non-decreasing boundaries over `weights.len()` items, each chunk carrying about
/// the same total weight.
pub(crate) fn balanced_boundaries(
    weights: impl ExactSizeIterator<Item = usize> + Clone,
    chunks: usize,
) -> Vec<usize> {
    let n = weights.len();
    let total: usize = weights.clone().sum();
    let chunks = chunks.max(1);
    let mut boundaries = Vec::with_capacity(chunks + 1);
    boundaries.push(0);
    let (mut acc, mut next) = (0usize, 1);
    for (i, w) in weights.enumerate() {
        acc += w;
        while next < chunks && acc * chunks >= next * total {
            boundaries.push(i + 1);
            next += 1;
        }
    }
    while boundaries.len() < chunks {
        boundaries.push(n);
    }
    boundaries.push(n);
    boundaries
}

/// Runs `leaf(view, c)` for every chunk `c` in `c0..c1`, splitting `view` with
/// `split(view, c0, mid)` into the parts for `c0..mid` and `mid..c1` and recursing with
/// `rayon::join` (no allocation).
pub(crate) fn run_chunks<T, S, L>(c0: usize, c1: usize, view: T, split: &S, leaf: &L)
where
    T: Send,
    S: Fn(T, usize, usize) -> (T, T) + Sync,
    L: Fn(T, usize) + Sync,
{
    if c1 <= c0 {
        return;
    }
    if c1 - c0 == 1 {
        leaf(view, c0);
        return;
    }
    let mid = c0 + (c1 - c0) / 2;
    let (left, right) = split(view, c0, mid);
    rayon::join(
        || run_chunks(c0, mid, left, split, leaf),
        || run_chunks(mid, c1, right, split, leaf),
    );
}

/// Pins the view type of a [`run_chunks`] split closure (one lifetime, not higher-ranked).
pub(crate) fn splitter<T, F: Fn(T, usize, usize) -> (T, T)>(split: F) -> F {
    split
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boundaries_balance_weight_and_cover_every_item() {
        let weights = [5usize, 1, 1, 1, 1, 1, 5, 5];
        let b = balanced_boundaries(weights.iter().copied(), 3);
        assert_eq!(b.first(), Some(&0));
        assert_eq!(b.last(), Some(&weights.len()));
        assert_eq!(b.len(), 4);
        assert!(b.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(
            balanced_boundaries([1usize, 1].iter().copied(), 4),
            vec![0, 1, 1, 2, 2]
        );
    }
}
