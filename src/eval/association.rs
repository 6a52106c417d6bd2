//! Time association exactly as evo 1.38.1 (`core/sync.py`): the stamps of the shorter
//! trajectory are matched against the longer one, each to its nearest stamp found by binary
//! search (`searchsorted(side="right")`, a tie goes to the lower neighbour), accepted when
//! `|Δt| ≤ max_diff`; unsorted stamps fall back to a linear argmin. The time offset is added
//! to the estimate's (the second trajectory's) stamps. One reference pose may be matched
//! more than once (no one-to-one constraint).

/// The result of associating two stamp lists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Association {
    /// Indices into the first (reference) trajectory, one per match.
    pub first_indices: Vec<usize>,
    /// Indices into the second (estimate) trajectory, one per match.
    pub second_indices: Vec<usize>,
    /// The largest possible number of matches: the length of the shorter trajectory.
    pub max_matches: usize,
}

impl Association {
    /// Number of matched pairs.
    pub fn matched(&self) -> usize {
        self.first_indices.len()
    }
}

/// True when the stamps never decrease (evo's `np.all(np.diff(stamps) >= 0)`).
pub fn is_sorted(stamps: &[f64]) -> bool {
    stamps.windows(2).all(|pair| pair[1] - pair[0] >= 0.0)
}

/// evo's `matching_time_indices`: for every stamp of `stamps_1`, the index of the nearest
/// stamp of `stamps_2 + offset_2` within `max_diff`. Returns the matched index lists
/// `(indices into stamps_1, indices into stamps_2)`.
pub fn matching_time_indices(
    stamps_1: &[f64],
    stamps_2: &[f64],
    max_diff: f64,
    offset_2: f64,
) -> (Vec<usize>, Vec<usize>) {
    let shifted: Vec<f64> = stamps_2.iter().map(|stamp| stamp + offset_2).collect();
    let mut matches_1 = Vec::with_capacity(stamps_1.len());
    let mut matches_2 = Vec::with_capacity(stamps_1.len());
    let (Some(&first), Some(&last)) = (shifted.first(), shifted.last()) else {
        return (matches_1, matches_2);
    };
    if !is_sorted(&shifted) {
        for (index_1, &stamp_1) in stamps_1.iter().enumerate() {
            let mut best = 0usize;
            let mut best_diff = f64::INFINITY;
            for (index_2, &stamp_2) in shifted.iter().enumerate() {
                let diff = (stamp_2 - stamp_1).abs();
                if diff < best_diff {
                    best_diff = diff;
                    best = index_2;
                }
            }
            if best_diff <= max_diff {
                matches_1.push(index_1);
                matches_2.push(best);
            }
        }
        return (matches_1, matches_2);
    }
    for (index_1, &stamp_1) in stamps_1.iter().enumerate() {
        if stamp_1 < first - max_diff || stamp_1 > last + max_diff {
            continue;
        }
        let insertion = shifted.partition_point(|&stamp_2| stamp_2 <= stamp_1);
        let upper = insertion.min(shifted.len() - 1);
        let diff_upper = shifted[upper] - stamp_1;
        let diff_lower = if upper > 0 {
            stamp_1 - shifted[upper - 1]
        } else {
            f64::INFINITY
        };
        let best = if diff_upper <= max_diff && diff_upper < diff_lower {
            upper
        } else if diff_lower <= max_diff && diff_lower <= diff_upper {
            upper - 1
        } else {
            continue;
        };
        matches_1.push(index_1);
        matches_2.push(best);
    }
    (matches_1, matches_2)
}

/// evo's `associate_trajectories`: matches the shorter stamp list against the longer one
/// (the estimate counts as the shorter one when both have the same length), with
/// `offset_2` added to the second (estimate) stamps.
pub fn associate(
    first_stamps: &[f64],
    second_stamps: &[f64],
    max_diff: f64,
    offset_2: f64,
) -> Association {
    let second_longer = second_stamps.len() > first_stamps.len();
    if second_longer {
        let (first_indices, second_indices) =
            matching_time_indices(first_stamps, second_stamps, max_diff, offset_2);
        Association {
            first_indices,
            second_indices,
            max_matches: first_stamps.len(),
        }
    } else {
        let (second_indices, first_indices) =
            matching_time_indices(second_stamps, first_stamps, max_diff, -offset_2);
        Association {
            first_indices,
            second_indices,
            max_matches: second_stamps.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_stamp_within_tolerance() {
        let (a, b) = matching_time_indices(&[0.0, 1.04, 2.0, 5.0], &[0.0, 1.0, 2.001], 0.05, 0.0);
        assert_eq!(a, vec![0, 1, 2]);
        assert_eq!(b, vec![0, 1, 2]);
    }

    #[test]
    fn tie_goes_to_the_lower_neighbour() {
        // 1.5 is exactly between 1.0 and 2.0 (both representable, difference 0.5 each side).
        let (a, b) = matching_time_indices(&[1.5], &[1.0, 2.0], 0.5, 0.0);
        assert_eq!((a, b), (vec![0], vec![0]));
        // A stamp equal to one in the list matches it, not the one after it.
        let (_, b) = matching_time_indices(&[2.0], &[1.0, 2.0, 3.0], 0.5, 0.0);
        assert_eq!(b, vec![1]);
    }

    #[test]
    fn duplicate_matches_are_allowed() {
        let (a, b) = matching_time_indices(&[1.0, 1.001], &[0.0, 1.0, 2.0], 0.01, 0.0);
        assert_eq!(a, vec![0, 1]);
        assert_eq!(b, vec![1, 1]);
    }

    #[test]
    fn unsorted_stamps_fall_back_to_linear_search() {
        let stamps_2 = [3.0, 1.0, 2.0, 1.0];
        assert!(!is_sorted(&stamps_2));
        let (a, b) = matching_time_indices(&[1.0, 2.004, 9.0], &stamps_2, 0.01, 0.0);
        // The first minimum wins on ties (np.argmin).
        assert_eq!(a, vec![0, 1]);
        assert_eq!(b, vec![1, 2]);
    }

    #[test]
    fn offset_is_applied_to_the_second_trajectory() {
        // Estimate is longer: its stamps are shifted by +offset.
        let assoc = associate(&[10.0, 11.0], &[9.5, 10.5, 11.5], 0.01, 0.5);
        assert_eq!(assoc.first_indices, vec![0, 1]);
        assert_eq!(assoc.second_indices, vec![0, 1]);
        assert_eq!(assoc.max_matches, 2);
        // Estimate is shorter: the reference is shifted by -offset instead.
        let assoc = associate(&[9.0, 10.0, 11.0], &[9.5, 10.5], 0.01, 0.5);
        assert_eq!(assoc.first_indices, vec![1, 2]);
        assert_eq!(assoc.second_indices, vec![0, 1]);
        assert_eq!(assoc.matched(), 2);
    }

    #[test]
    fn stamps_outside_the_range_are_skipped() {
        let (a, _) = matching_time_indices(&[-1.0, 0.005, 10.02], &[0.0, 10.0], 0.01, 0.0);
        assert_eq!(a, vec![1]);
    }
}
