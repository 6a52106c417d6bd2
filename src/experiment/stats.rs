//! Statistics for comparing two configurations over repeats and datasets: mean ± standard
//! deviation, a seeded percentile-bootstrap 95 % confidence interval of the difference of
//! means, the Wilcoxon signed-rank test for paired samples, and a plain-language verdict.
//!
//! Wilcoxon conventions (those of `scipy.stats.wilcoxon` with its defaults
//! `zero_method="wilcox"`, `correction=False`, two-sided):
//! - zero differences are dropped before ranking (Wilcoxon's treatment); `n` counts the rest;
//! - ranks of tied |differences| are averaged;
//! - with `n ≤ 25` and no ties, the p-value is exact (the null distribution of W⁺ over the `2ⁿ`
//!   sign assignments): `p = min(1, 2·min(P(W⁺ ≤ r⁺), P(W⁺ ≥ r⁺)))`;
//! - otherwise the normal approximation `z = (r⁺ − n(n+1)/4) / σ`,
//!   `σ² = (n(n+1)(2n+1) − Σ(t³ − t)/2) / 24` over tie groups of size `t`, without continuity
//!   correction, `p = 2·Φ(−|z|)`. (scipy uses a permutation test for n ≤ 13 with ties; slamopt
//!   uses the normal approximation there.)
//! - when every difference is zero the samples are identical: `p = 1` (scipy returns NaN).

use crate::rng::SeededRng;
use serde::Serialize;

/// The significance level of verdicts.
pub const ALPHA: f64 = 0.05;

/// Number of bootstrap resamples.
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;

/// Fewest pairs with which a two-sided Wilcoxon test can reach p < 0.05 (the smallest exact
/// p-value with `n` pairs is `2/2ⁿ`: 0.0625 for 5, 0.03125 for 6).
pub const MIN_PAIRS_FOR_SIGNIFICANCE: usize = 6;

/// Largest sample size (non-zero differences) for the exact Wilcoxon distribution.
pub const WILCOXON_EXACT_MAX_N: usize = 25;

/// Errors of the statistics.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StatsError {
    /// A sample is empty.
    #[error("sample {0} is empty")]
    Empty(&'static str),
    /// Paired samples of different lengths.
    #[error("paired samples differ in length ({a} vs {b})")]
    UnequalLengths {
        /// Length of the first.
        a: usize,
        /// Length of the second.
        b: usize,
    },
    /// A value is NaN or infinite.
    #[error("sample {0} holds a non-finite value")]
    NonFinite(&'static str),
}

/// Mean and sample standard deviation (`ddof = 1`; 0 for a single value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanStd {
    /// Sample size.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub std: f64,
}

impl MeanStd {
    /// Of `values`; `None` when empty.
    pub fn of(values: &[f64]) -> Option<MeanStd> {
        if values.is_empty() {
            return None;
        }
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            let ss: f64 = values.iter().map(|v| (v - mean).powi(2)).sum();
            (ss / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Some(MeanStd { n, mean, std })
    }
}

/// A confidence interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ConfidenceInterval {
    /// Lower bound.
    pub low: f64,
    /// Upper bound.
    pub high: f64,
    /// Confidence level (0.95).
    pub level: f64,
}

impl ConfidenceInterval {
    /// Whether 0 lies inside.
    pub fn contains_zero(&self) -> bool {
        self.low <= 0.0 && 0.0 <= self.high
    }
}

/// The `q`-quantile of sorted `values` with linear interpolation (numpy's default).
pub fn quantile_sorted(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let position = q.clamp(0.0, 1.0) * (values.len() - 1) as f64;
    let below = position.floor() as usize;
    let above = (below + 1).min(values.len() - 1);
    let fraction = position - below as f64;
    Some(values[below] + (values[above] - values[below]) * fraction)
}

fn check(sample: &[f64], name: &'static str) -> Result<(), StatsError> {
    if sample.is_empty() {
        return Err(StatsError::Empty(name));
    }
    if sample.iter().any(|v| !v.is_finite()) {
        return Err(StatsError::NonFinite(name));
    }
    Ok(())
}

/// Percentile-bootstrap confidence interval of `mean(b) − mean(a)`: each sample is resampled
/// with replacement, independently, `resamples` times with [`SeededRng`] seeded by `seed`
/// (deterministic), and the `(1 ± level)/2` quantiles of the resampled differences are taken.
pub fn bootstrap_difference_ci(
    a: &[f64],
    b: &[f64],
    resamples: usize,
    seed: u64,
    level: f64,
) -> Result<ConfidenceInterval, StatsError> {
    check(a, "A")?;
    check(b, "B")?;
    let mut rng = SeededRng::new(seed);
    let resample_mean = |sample: &[f64], rng: &mut SeededRng| {
        (0..sample.len())
            .map(|_| sample[rng.index(sample.len())])
            .sum::<f64>()
            / sample.len() as f64
    };
    let mut differences: Vec<f64> = (0..resamples.max(1))
        .map(|_| {
            let mean_a = resample_mean(a, &mut rng);
            let mean_b = resample_mean(b, &mut rng);
            mean_b - mean_a
        })
        .collect();
    differences.sort_by(f64::total_cmp);
    let tail = (1.0 - level) / 2.0;
    Ok(ConfidenceInterval {
        low: quantile_sorted(&differences, tail).unwrap_or(f64::NAN),
        high: quantile_sorted(&differences, 1.0 - tail).unwrap_or(f64::NAN),
        level,
    })
}

/// How a Wilcoxon p-value was computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WilcoxonMethod {
    /// Exact null distribution (n ≤ 25, no ties).
    Exact,
    /// Normal approximation with tie correction.
    Normal,
    /// Every paired difference was zero: identical samples, p = 1.
    AllZero,
}

/// The result of a Wilcoxon signed-rank test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WilcoxonResult {
    /// `min(W⁺, W⁻)` (scipy's two-sided statistic).
    pub statistic: f64,
    /// W⁺: sum of the ranks of positive differences `b − a`.
    pub rank_sum_positive: f64,
    /// Two-sided p-value.
    pub p_value: f64,
    /// Non-zero differences used.
    pub n: usize,
    /// Zero differences dropped.
    pub zeros: usize,
    /// z statistic of the normal approximation (`None` when exact).
    pub z: Option<f64>,
    /// How `p_value` was computed.
    pub method: WilcoxonMethod,
}

/// Average ranks (1-based) of `values` and the sizes of the tie groups.
fn average_ranks(values: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&i, &j| values[i].total_cmp(&values[j]));
    let mut ranks = vec![0.0; values.len()];
    let mut ties = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        let average = (start + 1 + end) as f64 / 2.0;
        for &index in &order[start..end] {
            ranks[index] = average;
        }
        ties.push(end - start);
        start = end;
    }
    (ranks, ties)
}

/// Probabilities `P(W⁺ = k)`, `k = 0..=n(n+1)/2`, under the null hypothesis.
fn wilcoxon_null_distribution(n: usize) -> Vec<f64> {
    let max = n * (n + 1) / 2;
    let mut counts = vec![0.0f64; max + 1];
    counts[0] = 1.0;
    for rank in 1..=n {
        for sum in (rank..=max).rev() {
            counts[sum] += counts[sum - rank];
        }
    }
    let total = 2f64.powi(n as i32);
    counts.iter().map(|c| c / total).collect()
}

/// Wilcoxon signed-rank test of the paired differences `b[i] − a[i]` (see the module docs for
/// the conventions).
pub fn wilcoxon_signed_rank(a: &[f64], b: &[f64]) -> Result<WilcoxonResult, StatsError> {
    check(a, "A")?;
    check(b, "B")?;
    if a.len() != b.len() {
        return Err(StatsError::UnequalLengths {
            a: a.len(),
            b: b.len(),
        });
    }
    let differences: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
    let nonzero: Vec<f64> = differences.iter().copied().filter(|d| *d != 0.0).collect();
    let zeros = differences.len() - nonzero.len();
    let n = nonzero.len();
    if n == 0 {
        return Ok(WilcoxonResult {
            statistic: 0.0,
            rank_sum_positive: 0.0,
            p_value: 1.0,
            n,
            zeros,
            z: None,
            method: WilcoxonMethod::AllZero,
        });
    }
    let magnitudes: Vec<f64> = nonzero.iter().map(|d| d.abs()).collect();
    let (ranks, ties) = average_ranks(&magnitudes);
    let r_plus: f64 = nonzero
        .iter()
        .zip(&ranks)
        .filter(|(d, _)| **d > 0.0)
        .map(|(_, r)| r)
        .sum();
    let r_total = (n * (n + 1)) as f64 / 2.0;
    let r_minus = r_total - r_plus;
    let has_ties = ties.iter().any(|&t| t > 1);
    let statistic = r_plus.min(r_minus);
    if n <= WILCOXON_EXACT_MAX_N && !has_ties {
        let pmf = wilcoxon_null_distribution(n);
        let k = r_plus.round() as usize;
        let cdf: f64 = pmf[..=k.min(pmf.len() - 1)].iter().sum();
        let sf: f64 = pmf[k.min(pmf.len())..].iter().sum();
        return Ok(WilcoxonResult {
            statistic,
            rank_sum_positive: r_plus,
            p_value: (2.0 * cdf.min(sf)).clamp(0.0, 1.0),
            n,
            zeros,
            z: None,
            method: WilcoxonMethod::Exact,
        });
    }
    let nf = n as f64;
    let mean = nf * (nf + 1.0) / 4.0;
    let tie_correction: f64 = ties
        .iter()
        .map(|&t| {
            let t = t as f64;
            t * t * t - t
        })
        .sum();
    let sigma = ((nf * (nf + 1.0) * (2.0 * nf + 1.0) - tie_correction / 2.0) / 24.0).sqrt();
    let z = (r_plus - mean) / sigma;
    Ok(WilcoxonResult {
        statistic,
        rank_sum_positive: r_plus,
        p_value: two_sided_normal_p(z),
        n,
        zeros,
        z: Some(z),
        method: WilcoxonMethod::Normal,
    })
}

/// `2·Φ(−|z|)` for a standard normal `Φ`.
pub fn two_sided_normal_p(z: f64) -> f64 {
    erfc(z.abs() / std::f64::consts::SQRT_2).min(1.0)
}

/// The complementary error function (Taylor series of erf below 1.5, continued fraction
/// above; relative error ~1e-15).
pub fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x < 1.5 {
        // erf(x) = 2/√π Σ (−1)ⁿ x^(2n+1) / (n! (2n+1))
        let mut term = x;
        let mut sum = x;
        let x2 = x * x;
        let mut k = 0.0;
        loop {
            k += 1.0;
            term *= -x2 / k;
            let contribution = term / (2.0 * k + 1.0);
            sum += contribution;
            if contribution.abs() <= 1e-17 * sum.abs() || k > 200.0 {
                break;
            }
        }
        1.0 - sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        // erfc(x) = e^(−x²)/√π · 1/(x + (1/2)/(x + 1/(x + (3/2)/(x + ...))))
        let mut fraction = x;
        for k in (1..=150).rev() {
            fraction = x + (k as f64 / 2.0) / fraction;
        }
        (-x * x).exp() / (std::f64::consts::PI.sqrt() * fraction)
    }
}

/// The verdict of a comparison at level [`ALPHA`]: "no significant difference (p = 0.43)" or
/// "significant difference (p = 0.004): B is lower".
pub fn verdict(p_value: f64, difference: f64) -> String {
    if p_value < ALPHA {
        let direction = if difference < 0.0 {
            "B is lower"
        } else {
            "B is higher"
        };
        format!(
            "significant difference (p = {}): {direction}",
            format_p(p_value)
        )
    } else {
        format!("no significant difference (p = {})", format_p(p_value))
    }
}

/// A p-value with three significant digits (`0.0312`, `1.00`, `< 1e-6`).
pub fn format_p(p: f64) -> String {
    if p < 1e-6 {
        "< 1e-6".into()
    } else if p >= 0.1 {
        format!("{p:.3}")
    } else {
        format!("{p:.3e}")
    }
}

/// Everything `compare` reports for one quantity.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleComparison {
    /// Group A.
    pub a: MeanStd,
    /// Group B.
    pub b: MeanStd,
    /// `mean(B) − mean(A)`.
    pub difference: f64,
    /// Bootstrap CI of the difference.
    pub ci: ConfidenceInterval,
    /// Wilcoxon signed-rank test on the pairs; `None` when the groups differ in size.
    pub wilcoxon: Option<WilcoxonResult>,
    /// Whether the difference is significant at [`ALPHA`] (Wilcoxon p when paired, else the CI
    /// excluding 0).
    pub significant: bool,
    /// The verdict sentence.
    pub verdict: String,
}

/// Compares two samples: mean ± std of each, bootstrap CI of the difference (seeded), Wilcoxon
/// on the pairs when both have the same size (pair `i` of A with pair `i` of B).
pub fn compare_samples(a: &[f64], b: &[f64], seed: u64) -> Result<SampleComparison, StatsError> {
    let stats_a = MeanStd::of(a).ok_or(StatsError::Empty("A"))?;
    let stats_b = MeanStd::of(b).ok_or(StatsError::Empty("B"))?;
    let ci = bootstrap_difference_ci(a, b, BOOTSTRAP_RESAMPLES, seed, 0.95)?;
    let difference = stats_b.mean - stats_a.mean;
    let wilcoxon = (a.len() == b.len())
        .then(|| wilcoxon_signed_rank(a, b))
        .transpose()?;
    let (significant, verdict_text) = match &wilcoxon {
        Some(w) if a.len() < MIN_PAIRS_FOR_SIGNIFICANCE => (
            false,
            format!(
                "{}; with {} pair(s) the Wilcoxon test cannot reach p < {ALPHA} (at least \
                 {MIN_PAIRS_FOR_SIGNIFICANCE} needed): repeat the runs",
                verdict(w.p_value, difference),
                a.len()
            ),
        ),
        Some(w) => (w.p_value < ALPHA, verdict(w.p_value, difference)),
        None => {
            let significant = !ci.contains_zero();
            let text = if significant {
                format!(
                    "significant difference (95% CI of B − A excludes 0; groups unpaired): B is {}",
                    if difference < 0.0 { "lower" } else { "higher" }
                )
            } else {
                "no significant difference (95% CI of B − A contains 0; groups unpaired)".into()
            };
            (significant, text)
        }
    };
    Ok(SampleComparison {
        a: stats_a,
        b: stats_b,
        difference,
        ci,
        wilcoxon,
        significant,
        verdict: verdict_text,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_uses_the_sample_standard_deviation() {
        let s = MeanStd::of(&[1.0, 2.0, 3.0, 4.0]).expect("non-empty");
        assert!((s.mean - 2.5).abs() < 1e-15);
        // numpy.std([1,2,3,4], ddof=1) = 1.2909944487358056
        assert!((s.std - 1.290_994_448_735_805_6).abs() < 1e-15);
        assert_eq!(MeanStd::of(&[5.0]).expect("one").std, 0.0);
        assert!(MeanStd::of(&[]).is_none());
    }

    #[test]
    fn erfc_matches_reference_values() {
        // python: math.erfc(x) for x in (0, 0.5, 1, 2, 2.9, 3.1, 5)
        let reference = [
            (0.0, 1.0),
            (0.5, 0.4795001221869535),
            (1.0, 0.15729920705028513),
            (2.0, 0.004677734981047265),
            (2.9, 4.109787809945886e-05),
            (3.1, 1.1648657367199589e-05),
            (5.0, 1.5374597944280351e-12),
        ];
        for (x, expected) in reference {
            let got = erfc(x);
            assert!(
                ((got - expected) / expected).abs() < 1e-12,
                "erfc({x}) = {got}, expected {expected}"
            );
        }
        assert!((erfc(-1.0) - (2.0 - 0.15729920705028513)).abs() < 1e-15);
    }

    #[test]
    fn bootstrap_is_deterministic_and_brackets_the_difference() {
        let a = [1.0, 1.2, 0.9, 1.1, 1.05];
        let b = [2.0, 2.1, 1.9, 2.2, 1.95];
        let first = bootstrap_difference_ci(&a, &b, 10_000, 42, 0.95).expect("valid");
        let second = bootstrap_difference_ci(&a, &b, 10_000, 42, 0.95).expect("valid");
        assert_eq!(first, second);
        assert!(first.low > 0.7 && first.high < 1.2, "{first:?}");
        assert!(!first.contains_zero());
        let same = bootstrap_difference_ci(&a, &a, 10_000, 1, 0.95).expect("valid");
        assert!(same.contains_zero());
        let constant = bootstrap_difference_ci(&[3.0; 5], &[3.0; 5], 100, 1, 0.95).expect("valid");
        assert_eq!((constant.low, constant.high), (0.0, 0.0));
    }

    #[test]
    fn wilcoxon_exact_matches_scipy() {
        // python (scipy 1.17.1):
        //   from scipy.stats import wilcoxon
        //   a = [1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30]
        //   b = [0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.15, 1.29]
        //   r = wilcoxon(b, a, method="exact"); print(r.statistic, r.pvalue)
        //   -> 5.0 0.0390625
        let a = [1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30];
        let b = [0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.15, 1.29];
        let r = wilcoxon_signed_rank(&a, &b).expect("valid");
        assert_eq!(r.method, WilcoxonMethod::Exact);
        assert_eq!(r.statistic, 5.0);
        assert!((r.p_value - 0.0390625).abs() < 1e-15, "{r:?}");
        // Swapping the samples gives the same two-sided p.
        let swapped = wilcoxon_signed_rank(&b, &a).expect("valid");
        assert!((swapped.p_value - r.p_value).abs() < 1e-15);
    }

    #[test]
    fn wilcoxon_exact_n20_and_normal_approximations_match_scipy() {
        // python (scipy 1.17.1, numpy):
        //   import numpy as np; from scipy.stats import wilcoxon
        //   rng = np.random.default_rng(5)
        //   x = np.round(rng.normal(0,1,20),3); y = np.round(x + rng.normal(0.4,1,20),3)
        //   r = wilcoxon(y, x, method="exact")          -> 97.0 0.7841262817382812
        //   x = np.round(rng.normal(0,1,30),2); y = np.round(x + rng.normal(0.3,1,30),2)
        //   r = wilcoxon(y, x, method="asymptotic")     -> 195.0 0.4405215911492053
        //   x = list(range(1, 13)); y = [2,2,4,5,5,8,9,8,12,12,13,12]
        //   r = wilcoxon(y, x, method="asymptotic")     -> 0.0 0.010320738885786614
        let x20 = [
            -0.802, -1.324, -0.248, 0.42, 1.136, 0.11, -0.553, -0.785, 0.749, 1.635, 0.273, -1.233,
            -0.958, 1.6, 0.203, -1.732, -0.084, -1.163, -0.629, -0.488,
        ];
        let y20 = [
            -1.115, -0.371, 0.089, 0.231, 1.946, 1.34, -1.796, -0.642, 0.168, 1.862, -0.616,
            -0.812, -0.596, 1.696, -0.445, -1.728, -0.775, -2.118, -0.004, -1.197,
        ];
        let r = wilcoxon_signed_rank(&x20, &y20).expect("valid");
        assert_eq!(r.method, WilcoxonMethod::Exact);
        assert_eq!(r.statistic, 97.0);
        assert!((r.p_value - 0.7841262817382812).abs() < 1e-14, "{r:?}");

        let x30 = [
            1.17, 0.72, -2.0, 0.27, -1.1, 0.03, 0.04, -1.99, -0.23, -0.26, 0.96, -1.18, 0.74, -1.1,
            -0.33, -0.84, 1.45, 0.57, 2.43, 0.64, 0.84, 0.84, -0.61, -0.07, 1.35, -0.4, 0.19,
            -0.02, 0.61, -0.36,
        ];
        let y30 = [
            1.32, 1.26, -1.6, -0.29, 0.1, -0.97, -0.86, -2.97, 1.04, -0.32, 0.29, -2.02, 1.46,
            -1.85, -1.3, 0.07, 0.55, 0.55, 2.72, 0.49, 1.09, 2.48, -0.83, -1.03, -0.19, -0.3, 0.14,
            0.55, 0.45, -0.54,
        ];
        let r = wilcoxon_signed_rank(&x30, &y30).expect("valid");
        assert_eq!(r.method, WilcoxonMethod::Normal);
        assert_eq!(r.statistic, 195.0);
        assert!((r.p_value - 0.4405215911492053).abs() < 1e-12, "{r:?}");

        let x12: Vec<f64> = (1..=12).map(f64::from).collect();
        let y12 = [
            2.0, 2.0, 4.0, 5.0, 5.0, 8.0, 9.0, 8.0, 12.0, 12.0, 13.0, 12.0,
        ];
        let r = wilcoxon_signed_rank(&x12, &y12).expect("valid");
        assert_eq!(r.method, WilcoxonMethod::Normal);
        assert_eq!((r.n, r.zeros), (8, 4));
        assert_eq!(r.statistic, 0.0);
        assert!((r.p_value - 0.010320738885786614).abs() < 1e-12, "{r:?}");
    }

    #[test]
    fn wilcoxon_all_zero_differences_mean_identical_samples() {
        let a = [0.03, 0.031, 0.029, 0.03, 0.032];
        let r = wilcoxon_signed_rank(&a, &a).expect("valid");
        assert_eq!(r.method, WilcoxonMethod::AllZero);
        assert_eq!(r.p_value, 1.0);
        assert!(verdict(r.p_value, 0.0).starts_with("no significant difference"));
    }

    #[test]
    fn wilcoxon_rejects_unpaired_samples() {
        assert_eq!(
            wilcoxon_signed_rank(&[1.0, 2.0], &[1.0]),
            Err(StatsError::UnequalLengths { a: 2, b: 1 })
        );
        assert_eq!(wilcoxon_signed_rank(&[], &[]), Err(StatsError::Empty("A")));
    }

    #[test]
    fn null_distribution_sums_to_one() {
        for n in [1, 5, 25] {
            let pmf = wilcoxon_null_distribution(n);
            assert!((pmf.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert_eq!(pmf.len(), n * (n + 1) / 2 + 1);
        }
    }

    #[test]
    fn compare_samples_reports_identical_groups_as_not_significant() {
        let a = [10.0, 11.0, 9.5, 10.2, 10.8];
        let result = compare_samples(&a, &a, 7).expect("valid");
        assert!(!result.significant);
        assert!(
            result.verdict.contains("no significant difference"),
            "{}",
            result.verdict
        );
        let single = compare_samples(&[1.0], &[2.0], 7).expect("valid");
        assert!(!single.significant);
        assert!(
            single.verdict.contains("at least 6 needed"),
            "{}",
            single.verdict
        );
        let b = [5.0, 5.5, 4.9, 5.1, 5.3, 5.2];
        let unpaired = compare_samples(&a, &b, 7).expect("valid");
        assert!(unpaired.wilcoxon.is_none());
        assert!(unpaired.significant, "{}", unpaired.verdict);
    }
}
