//! A Sim(3) alignment test scene shared by the loop-task tests and the Ceres backend tests:
//! two keyframes' matched points under a known Sim(3), octave-scaled pixel noise, the first
//! `outliers` matches replaced by random pixels, and a perturbed start.

use nalgebra::{Vector2, Vector3};
use slamopt::geometry::{Sim3, Vector7, SO3};
use slamopt::problems::sim3::{Intrinsics, Sim3Input, Sim3Maps, Sim3Match};
use slamopt::rng::SeededRng;

/// The scene: the true Sim(3), the task input and which matches are planted outliers.
pub struct Sim3Scene {
    /// The true S12.
    pub truth: Sim3,
    /// The `sim3` task input (start perturbed from `truth`).
    pub input: Sim3Input,
    /// Per match: a planted outlier.
    pub outliers: Vec<bool>,
}

/// The TUM freiburg1 pinhole camera used for both keyframes.
pub fn camera() -> Intrinsics {
    Intrinsics {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
    }
}

/// ORB-SLAM2's inverse level variances for 8 levels of scale 1.2.
pub fn inv_sigma2() -> Vec<f64> {
    (0..8).map(|level| 1.2f64.powi(-2 * level)).collect()
}

/// Uniform in [lo, hi).
pub fn uniform(rng: &mut SeededRng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// Approximately normal (sum of 12 uniforms − 6), standard deviation `sigma`.
pub fn normal(rng: &mut SeededRng, sigma: f64) -> f64 {
    (0..12).map(|_| uniform(rng, 0.0, 1.0)).sum::<f64>() * sigma - 6.0 * sigma
}

/// `matches` correspondences (the first `outliers` of them planted outliers) under a Sim(3) of
/// scale `scale`; the scale is fixed in the input when `scale == 1`.
pub fn sim3_scene(matches: usize, outliers: usize, scale: f64, seed: u64) -> Sim3Scene {
    let mut rng = SeededRng::new(seed);
    let truth = Sim3::new(
        SO3::exp(&Vector3::new(0.05, -0.2, 0.03)),
        Vector3::new(0.3, -0.05, 0.2),
        scale,
    );
    let k = camera();
    let mut list = Vec::new();
    let mut flags = Vec::new();
    for m in 0..matches {
        let p1 = Vector3::new(
            uniform(&mut rng, -1.5, 1.5),
            uniform(&mut rng, -1.0, 1.0),
            uniform(&mut rng, 2.0, 6.0),
        );
        let p2 = truth.inverse().transform_point(&p1);
        let (octave1, octave2) = ((rng.next_u64() % 8) as usize, (rng.next_u64() % 8) as usize);
        let noise = |rng: &mut SeededRng, octave: usize| {
            let sigma = 1.2f64.powi(octave as i32);
            Vector2::new(normal(rng, sigma), normal(rng, sigma))
        };
        let mut x1 = k.project(&p1) + noise(&mut rng, octave1);
        let x2 = k.project(&p2) + noise(&mut rng, octave2);
        let outlier = m < outliers;
        if outlier {
            x1 = Vector2::new(uniform(&mut rng, 0.0, 640.0), uniform(&mut rng, 0.0, 480.0));
        }
        flags.push(outlier);
        list.push(Sim3Match {
            p1: p1.into(),
            p2: p2.into(),
            x1: x1.into(),
            octave1,
            x2: x2.into(),
            octave2,
        });
    }
    let start = Sim3::exp(&Vector7::from_column_slice(&[
        0.03,
        -0.02,
        0.04,
        0.05,
        0.04,
        -0.06,
        if scale == 1.0 { 0.0 } else { 0.08 },
    ])) * truth;
    Sim3Scene {
        truth,
        input: Sim3Input {
            k1: k,
            k2: k,
            s12: start.to_storage(),
            fix_scale: scale == 1.0,
            matches: list,
            inv_sigma2: inv_sigma2(),
            th2: 10.0,
            sim3_maps: Sim3Maps::G2o,
        },
        outliers: flags,
    }
}
