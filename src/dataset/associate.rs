//! Association of two stamp lists exactly like TUM's `associate.py`: every pair with
//! `|a - (b + offset)| < max_difference` is a candidate, candidates are taken greedily in
//! increasing `(|Δt|, a, b)` order, each stamp is used at most once, and the matches are
//! returned sorted by the first stamp.

/// Associates `first` with `second` (stamps in seconds); returns index pairs `(i, j)` into
/// the two slices, sorted by `first[i]`. Duplicated stamps behave as in `associate.py`,
/// whose dictionaries keep one entry per stamp: only the last occurrence can be matched.
/// Non-finite stamps are never matched.
pub fn associate_stamps(
    first: &[f64],
    second: &[f64],
    offset: f64,
    max_difference: f64,
) -> Vec<(usize, usize)> {
    let first_keys = unique_last(first);
    let mut second_sorted: Vec<(f64, usize)> = unique_last(second)
        .into_iter()
        .map(|j| (second[j] + offset, j))
        .collect();
    second_sorted.sort_by(|x, y| x.0.total_cmp(&y.0));
    // Candidates: for each a, the b + offset within the window (found by binary search).
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for &i in &first_keys {
        let a = first[i];
        let start = second_sorted.partition_point(|&(b, _)| b <= a - max_difference);
        for &(b, j) in &second_sorted[start..] {
            if b >= a + max_difference {
                break;
            }
            let diff = (a - b).abs();
            if diff < max_difference {
                candidates.push((diff, i, j));
            }
        }
    }
    // associate.py sorts tuples (diff, a, b): ties in diff break on the stamp values.
    candidates.sort_by(|x, y| {
        x.0.total_cmp(&y.0)
            .then(first[x.1].total_cmp(&first[y.1]))
            .then(second[x.2].total_cmp(&second[y.2]))
    });
    let mut first_used = vec![false; first.len()];
    let mut second_used = vec![false; second.len()];
    let mut matches = Vec::new();
    for (_, i, j) in candidates {
        if !first_used[i] && !second_used[j] {
            first_used[i] = true;
            second_used[j] = true;
            matches.push((i, j));
        }
    }
    matches.sort_by(|x, y| first[x.0].total_cmp(&first[y.0]));
    matches
}

/// Indices of the finite stamps, keeping only the last occurrence of a repeated stamp.
fn unique_last(stamps: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..stamps.len())
        .filter(|&i| stamps[i].is_finite())
        .collect();
    order.sort_by(|&x, &y| stamps[x].total_cmp(&stamps[y]).then(y.cmp(&x)));
    order.dedup_by(|later, earlier| stamps[*later] == stamps[*earlier]);
    order.sort_unstable();
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_takes_the_closest_pair_first() {
        // 1.000 is 0.004 from 1.004 and 0.011 from 0.989; 1.005 is 0.001 from 1.004.
        // Greedy: (1.005, 1.004) first, then (1.000, 0.989); a nearest-neighbour pass
        // from the first list would instead give 1.000 -> 1.004.
        let first = [1.000, 1.005];
        let second = [0.989, 1.004];
        assert_eq!(
            associate_stamps(&first, &second, 0.0, 0.02),
            vec![(0, 0), (1, 1)]
        );
    }

    #[test]
    fn window_is_strict_and_each_stamp_used_once() {
        let first = [0.0, 0.01, 5.0];
        let second = [0.02, 5.03];
        // 0.0 vs 0.02 is exactly 0.02: not < 0.02; 0.01 vs 0.02 matches; 5.0 has nothing.
        assert_eq!(associate_stamps(&first, &second, 0.0, 0.02), vec![(1, 0)]);
    }

    #[test]
    fn offset_shifts_the_second_list() {
        let first = [10.0];
        let second = [9.5];
        assert!(associate_stamps(&first, &second, 0.0, 0.02).is_empty());
        assert_eq!(associate_stamps(&first, &second, 0.5, 0.02), vec![(0, 0)]);
    }

    #[test]
    fn duplicated_stamps_keep_the_last_entry() {
        let first = [1.0, 1.0];
        let second = [1.001];
        assert_eq!(associate_stamps(&first, &second, 0.0, 0.02), vec![(1, 0)]);
    }
}
