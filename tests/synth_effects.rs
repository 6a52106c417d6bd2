//! Image noise and motion blur do what they say: `--noise σ` adds zero-mean noise of standard
//! deviation σ grey levels (depth untouched), `--blur N` averages sub-frames (edges soften,
//! depth untouched).

mod synth_support;

use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use synth_support::*;

fn gradient_energy(grey: &[u8], width: usize) -> f64 {
    let mut energy = 0.0;
    for (i, pair) in grey.windows(2).enumerate() {
        if (i + 1) % width != 0 {
            energy += (f64::from(pair[1]) - f64::from(pair[0])).powi(2);
        }
    }
    energy / grey.len() as f64
}

#[test]
fn noise_has_the_requested_sigma_and_blur_softens_edges() {
    let base = SynthOptions {
        scene: SceneKind::LoopRoom,
        frames: Some(2),
        seed: 4,
        ..SynthOptions::default()
    };
    let (clean_dir, _) = generate("fx-clean", &base);
    let (noisy_dir, _) = generate(
        "fx-noisy",
        &SynthOptions {
            noise_sigma: 4.0,
            ..base.clone()
        },
    );
    let (blur_dir, _) = generate(
        "fx-blur",
        &SynthOptions {
            blur_subframes: 5,
            ..base.clone()
        },
    );
    // An even count has no sub-frame at the stamp: depth comes from a separate pass.
    let (even_dir, _) = generate(
        "fx-blur-even",
        &SynthOptions {
            blur_subframes: 2,
            stereo: false,
            ..base.clone()
        },
    );
    let ns = synth::stamp_ns(1);
    let stamp = synth::stamp_text(1);
    let cam0 = |dir: &std::path::Path| load_grey(&dir.join(format!("mav0/cam0/data/{ns}.png"))).2;
    let (clean, noisy, blurred) = (cam0(&clean_dir), cam0(&noisy_dir), cam0(&blur_dir));
    // Noise: compare away from saturation, where clamping would bias it.
    let differences: Vec<f64> = clean
        .iter()
        .zip(&noisy)
        .filter(|(c, _)| (20..=235).contains(*c))
        .map(|(c, n)| f64::from(*n) - f64::from(*c))
        .collect();
    let mean = differences.iter().sum::<f64>() / differences.len() as f64;
    let sigma = (differences.iter().map(|d| (d - mean).powi(2)).sum::<f64>()
        / differences.len() as f64)
        .sqrt();
    println!("noise: mean {mean:.3}, sigma {sigma:.3} (requested 4, plus rounding)");
    assert!(mean.abs() < 0.1, "zero-mean noise: {mean}");
    assert!((sigma - 4.0).abs() < 0.2, "sigma {sigma}");
    // Blur: the camera moves, so edges soften; the image stays the same scene.
    let (sharp_energy, blurred_energy) =
        (gradient_energy(&clean, 640), gradient_energy(&blurred, 640));
    let mean_abs = clean
        .iter()
        .zip(&blurred)
        .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
        .sum::<f64>()
        / clean.len() as f64;
    println!("blur: gradient energy {sharp_energy:.1} -> {blurred_energy:.1}, mean |sharp - blurred| {mean_abs:.2}");
    assert!(blurred_energy < 0.8 * sharp_energy);
    assert!(mean_abs > 0.5 && mean_abs < 20.0);
    // Depth is rendered at the stamp, without noise or blur.
    for dir in [&noisy_dir, &blur_dir, &even_dir] {
        let depth = std::fs::read(dir.join(format!("depth/{stamp}.png"))).expect("depth");
        let clean_depth =
            std::fs::read(clean_dir.join(format!("depth/{stamp}.png"))).expect("depth");
        assert!(depth == clean_depth, "depth unchanged by noise and blur");
    }
    let even_rgb = load_rgb(&even_dir.join(format!("rgb/{stamp}.png"))).2;
    let clean_rgb = load_rgb(&clean_dir.join(format!("rgb/{stamp}.png"))).2;
    assert!(
        even_rgb != clean_rgb,
        "two sub-frames blur the colour image"
    );
    for dir in [clean_dir, noisy_dir, blur_dir, even_dir] {
        let _ = std::fs::remove_dir_all(dir);
    }
}
