//! The crate's one random number generator: a small deterministic SplitMix64 (Steele, Lea and
//! Flood 2014) for every RANSAC, k-means seeding, bootstrap and synthetic test scene, so that a
//! seed fixes the result. It depends on nothing else in the crate, so every layer may use it. ORB-SLAM2 draws its minimal sets with
//! `DUtils::Random::RandomInt` over `rand()`; [`SeededRng::draw_set`] reproduces its drawing
//! scheme (pick a random index among the available ones, replace it by the last one, shrink).

/// SplitMix64's golden-ratio increment.
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// A seeded SplitMix64 generator. Cheap to copy; the same seed always yields the same sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SeededRng {
    state: u64,
}

impl SeededRng {
    /// A generator whose sequence is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// An independent stream number `stream` derived from `seed` (different streams of one seed
    /// do not overlap in practice: their starting states are themselves SplitMix64 outputs).
    pub fn stream(seed: u64, stream: u64) -> Self {
        let mut mixer = Self::new(seed ^ mix(stream.wrapping_add(GOLDEN_GAMMA)));
        Self::new(mixer.next_u64())
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix(self.state)
    }

    /// A uniform integer in `0..bound` (unbiased, by rejection); `0` when `bound == 0`.
    pub fn below(&mut self, bound: usize) -> usize {
        if bound <= 1 {
            return 0;
        }
        let bound = bound as u64;
        // Reject the top partial copy of [0, bound) so every residue is equally likely.
        let zone = u64::MAX - (u64::MAX % bound) - 1;
        loop {
            let value = self.next_u64();
            if value <= zone {
                return (value % bound) as usize;
            }
        }
    }

    /// A uniform index in `0..n` by Lemire's multiply-shift (one draw, bias below n/2⁶⁴); `0`
    /// when `n == 0`. Faster than [`SeededRng::below`] and what the vocabulary's k-means++
    /// seeding and the bootstrap use.
    pub fn index(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }

    /// A uniform integer in `min..=max` (ORB-SLAM2's `RandomInt(min, max)`); `min` if `max < min`.
    pub fn random_int(&mut self, min: usize, max: usize) -> usize {
        if max <= min {
            return min;
        }
        min + self.below(max - min + 1)
    }

    /// A uniform real in `[0, 1)` with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform real in `(0, 1]` with 53 random bits (safe to take the logarithm of).
    pub fn uniform_open_closed(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform real in `[low, high)`.
    pub fn uniform_range(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.uniform()
    }

    /// A standard normal sample (Box–Muller; one of the pair is discarded for simplicity).
    pub fn gaussian(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // in (0, 1], so ln is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// `count` distinct elements of `pool`, drawn like ORB-SLAM2's RANSACs: a random position
    /// among the still available elements is taken and replaced by the last available one.
    /// Returns fewer than `count` elements only when `pool` is shorter than `count`.
    pub fn draw_set(&mut self, pool: &[usize], count: usize) -> Vec<usize> {
        let mut available = pool.to_vec();
        let mut set = Vec::with_capacity(count.min(pool.len()));
        for _ in 0..count {
            if available.is_empty() {
                break;
            }
            let position = self.random_int(0, available.len() - 1);
            set.push(available.swap_remove(position));
        }
        set
    }
}

/// SplitMix64's output function (a bijective 64-bit mixer).
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_matches_the_reference_sequence() {
        // Reference values of SplitMix64 seeded with 1234567 (Vigna's splitmix64.c).
        let mut rng = SeededRng::new(1_234_567);
        assert_eq!(rng.next_u64(), 6_457_827_717_110_365_317);
        assert_eq!(rng.next_u64(), 3_203_168_211_198_807_973);
    }

    #[test]
    fn same_seed_same_sequence_and_streams_differ() {
        let a: Vec<u64> = (0..5)
            .map({
                let mut r = SeededRng::new(7);
                move |_| r.next_u64()
            })
            .collect();
        let b: Vec<u64> = (0..5)
            .map({
                let mut r = SeededRng::new(7);
                move |_| r.next_u64()
            })
            .collect();
        assert_eq!(a, b);
        let mut s0 = SeededRng::stream(7, 0);
        let mut s1 = SeededRng::stream(7, 1);
        assert_ne!(s0.next_u64(), s1.next_u64());
    }

    #[test]
    fn below_stays_in_range_and_covers_it() {
        let mut rng = SeededRng::new(3);
        let mut seen = [0usize; 7];
        for _ in 0..7000 {
            seen[rng.below(7)] += 1;
        }
        assert!(seen.iter().all(|&n| n > 800 && n < 1200), "{seen:?}");
        assert_eq!(rng.below(0), 0);
        assert_eq!(rng.random_int(5, 5), 5);
    }

    #[test]
    fn draw_set_gives_distinct_members_of_the_pool() {
        let mut rng = SeededRng::new(11);
        let pool: Vec<usize> = (10..30).collect();
        for _ in 0..100 {
            let mut set = rng.draw_set(&pool, 8);
            assert_eq!(set.len(), 8);
            assert!(set.iter().all(|i| pool.contains(i)));
            set.sort_unstable();
            set.dedup();
            assert_eq!(set.len(), 8);
        }
        assert_eq!(rng.draw_set(&pool[..3], 8).len(), 3);
    }

    #[test]
    fn gaussian_has_unit_variance() {
        let mut rng = SeededRng::new(5);
        let samples: Vec<f64> = (0..20000).map(|_| rng.gaussian()).collect();
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / samples.len() as f64;
        assert!(mean.abs() < 0.03, "{mean}");
        assert!((var - 1.0).abs() < 0.05, "{var}");
    }
}
