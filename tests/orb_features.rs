//! The ORB extractor on images: orientation of a rotated patch, descriptor invariance to a 90°
//! rotation, spread and count of the keypoints, determinism, and the quality test of issue 7
//! (ratio-test matches between synthetic `desk` frames are geometrically correct).

mod support;
mod synth_support;

use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use slamopt::features::orb::{intensity_centroid_angle, patch_umax};
use slamopt::features::{
    hamming_distance, Descriptor, ImageView, KeyPoint, OrbExtractor, OrbParams,
};
use synth_support::*;

/// A smooth random texture: a sum of Gaussian blobs of random position, size and sign.
fn textured_image(width: usize, height: usize, seed: u64) -> Vec<u8> {
    let mut state = seed;
    let mut next = move || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut field = vec![128.0f64; width * height];
    for _ in 0..(width * height / 60) {
        let (cx, cy) = (next() * width as f64, next() * height as f64);
        let sigma = 1.5 + 4.0 * next();
        let amplitude = (next() - 0.5) * 160.0;
        let reach = (3.0 * sigma).ceil() as isize;
        for y in (cy as isize - reach).max(0)..(cy as isize + reach).min(height as isize) {
            for x in (cx as isize - reach).max(0)..(cx as isize + reach).min(width as isize) {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                field[y as usize * width + x as usize] +=
                    amplitude * (-d2 / (2.0 * sigma * sigma)).exp();
            }
        }
    }
    field
        .iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// `image` (width × height) rotated by 90°: pixel (x, y) goes to (y, width − 1 − x) of a
/// height × width image.
fn rotate_90(image: &[u8], width: usize, height: usize) -> Vec<u8> {
    let mut out = vec![0u8; width * height];
    for y in 0..height {
        for x in 0..width {
            let (xr, yr) = (y, width - 1 - x);
            out[yr * height + xr] = image[y * width + x];
        }
    }
    out
}

fn extract(pixels: &[u8], width: usize, height: usize) -> (Vec<KeyPoint>, Vec<Descriptor>) {
    let mut extractor = OrbExtractor::new(OrbParams::default()).expect("default parameters");
    let view = ImageView::new(width, height, pixels).expect("sized image");
    extractor.extract(view).expect("extraction")
}

#[test]
fn orientation_follows_a_rotated_patch() {
    let (w, h) = (64, 64);
    let umax = patch_umax();
    for degrees in (0..360).step_by(15) {
        let phi = f64::from(degrees).to_radians();
        // A bright blob 7 px from the centre in direction phi on a dark background.
        let (bx, by) = (32.0 + 7.0 * phi.cos(), 32.0 + 7.0 * phi.sin());
        let pixels: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let d2 = (x - bx).powi(2) + (y - by).powi(2);
                (20.0 + 200.0 * (-d2 / 18.0).exp()).round() as u8
            })
            .collect();
        let view = ImageView::new(w, h, &pixels).expect("sized");
        let angle = f64::from(intensity_centroid_angle(view, 32, 32, &umax));
        let error = (angle - f64::from(degrees) + 540.0).rem_euclid(360.0) - 180.0;
        assert!(
            error.abs() < 2.0,
            "patch at {degrees}°: measured {angle:.2}°"
        );
    }
}

#[test]
fn descriptors_are_invariant_to_a_90_degree_rotation() {
    let (w, h) = (320, 240);
    let image = textured_image(w, h, 11);
    let rotated = rotate_90(&image, w, h);
    let (keys, descriptors) = extract(&image, w, h);
    let (keys_r, descriptors_r) = extract(&rotated, h, w);
    let mut distances = Vec::new();
    let mut angle_errors = Vec::new();
    for (k, d) in keys.iter().zip(&descriptors).filter(|(k, _)| k.octave == 0) {
        let (xr, yr) = (k.y, (w - 1) as f32 - k.x);
        let corresponding = keys_r
            .iter()
            .zip(&descriptors_r)
            .find(|(kr, _)| kr.octave == 0 && (kr.x - xr).abs() < 0.5 && (kr.y - yr).abs() < 0.5);
        if let Some((kr, dr)) = corresponding {
            distances.push(hamming_distance(d, dr));
            // Image rotation by +90° (x → y, y → −x) turns angles by −90°.
            let error =
                (f64::from(kr.angle) - f64::from(k.angle) + 90.0 + 540.0).rem_euclid(360.0) - 180.0;
            angle_errors.push(error.abs());
        }
    }
    assert!(
        distances.len() >= 50,
        "only {} corresponding level-0 keypoints",
        distances.len()
    );
    distances.sort_unstable();
    let median = distances[distances.len() / 2];
    let p90 = distances[distances.len() * 9 / 10];
    println!(
        "{} corresponding keypoints, Hamming median {median} p90 {p90}",
        distances.len()
    );
    assert!(
        angle_errors.iter().all(|&e| e < 0.1),
        "angles turn by exactly 90°"
    );
    assert!(median <= 10, "median Hamming distance {median}");
    assert!(p90 <= 30, "90th percentile Hamming distance {p90}");
}

/// The fraction of non-empty cells of a `columns × rows` grid over the image.
fn cell_coverage(
    keys: &[KeyPoint],
    width: usize,
    height: usize,
    columns: usize,
    rows: usize,
) -> f64 {
    let mut cells = vec![false; columns * rows];
    for k in keys {
        let c = ((k.x as usize * columns) / width).min(columns - 1);
        let r = ((k.y as usize * rows) / height).min(rows - 1);
        cells[r * columns + c] = true;
    }
    cells.iter().filter(|&&c| c).count() as f64 / cells.len() as f64
}

#[test]
fn keypoints_spread_over_the_image_and_number_about_the_target() {
    let (w, h) = (640, 480);
    let image = textured_image(w, h, 5);
    let mut extractor = OrbExtractor::new(OrbParams::default()).expect("default parameters");
    let view = ImageView::new(w, h, &image).expect("sized");
    let (keys, descriptors) = extractor.extract(view).expect("extraction");
    assert_eq!(keys.len(), descriptors.len());
    let levels = extractor.levels();
    // Each level gets its share or up to 3 more (the quadtree's last split).
    assert!(
        (1000..=1000 + 3 * levels).contains(&keys.len()),
        "{} keypoints for 1000",
        keys.len()
    );
    for (level, (&count, &target)) in extractor
        .level_counts()
        .iter()
        .zip(extractor.features_per_level())
        .enumerate()
    {
        assert!(
            (target..=target + 3).contains(&count),
            "level {level}: {count} for {target}"
        );
    }
    let coverage = cell_coverage(&keys, w, h, 8, 6);
    assert!(coverage >= 0.8, "8×6 coverage {coverage}");
    for k in &keys {
        let scale = extractor.scale_factors()[usize::from(k.octave)];
        assert!((k.size - 31.0 * scale).abs() < 1e-3);
        assert!((0.0..360.0).contains(&k.angle));
        assert!(k.response >= 7.0);
        assert!(k.x >= 19.0 && k.y >= 19.0 && k.x < (w - 19) as f32 && k.y < (h - 19) as f32);
    }
    let inv = extractor.inv_sigma2();
    assert!((inv[1] - 1.0 / 1.44).abs() < 1e-6);
}

#[test]
fn extraction_is_deterministic_and_buffers_are_reused_cleanly() {
    let (w, h) = (400, 300);
    let first = textured_image(w, h, 21);
    let second = textured_image(w, h, 22);
    let mut extractor = OrbExtractor::new(OrbParams::default()).expect("default parameters");
    let run = |extractor: &mut OrbExtractor, pixels: &[u8]| {
        extractor
            .extract(ImageView::new(w, h, pixels).expect("sized"))
            .expect("extraction")
    };
    let a = run(&mut extractor, &first);
    let _ = run(&mut extractor, &second);
    let b = run(&mut extractor, &first);
    let fresh = extract(&first, w, h);
    assert!(!a.0.is_empty());
    assert_eq!(a, b);
    assert_eq!(a, fresh);
}

#[test]
fn a_tum_frame_gives_spread_keypoints() {
    let Some(dir) = support::shared_data("tum/rgbd_dataset_freiburg1_rpy") else {
        return;
    };
    let sequence = slamopt::dataset::open_sequence(&dir, None).expect("TUM folder");
    let grey = slamopt::dataset::frames::decode_grey(&sequence.frames[0].image).expect("decodes");
    let (w, h) = (grey.width as usize, grey.height as usize);
    let (keys, _) = extract(&grey.pixels, w, h);
    assert!(keys.len() >= 990, "{} keypoints", keys.len());
    let coverage = cell_coverage(&keys, w, h, 8, 6);
    println!(
        "TUM fr1/rpy frame 0: {} keypoints, 8×6 coverage {coverage:.2}",
        keys.len()
    );
    assert!(coverage >= 0.8, "8×6 coverage {coverage}");
}

/// Brute-force matching with the ratio test: `(index in a, index in b)`.
fn ratio_matches(a: &[Descriptor], b: &[Descriptor], ratio: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (i, da) in a.iter().enumerate() {
        let (mut best, mut second, mut best_j) = (u32::MAX, u32::MAX, 0);
        for (j, db) in b.iter().enumerate() {
            let d = hamming_distance(da, db);
            if d < best {
                second = best;
                best = d;
                best_j = j;
            } else if d < second {
                second = d;
            }
        }
        if best <= 100 && f64::from(best) < ratio * f64::from(second) {
            out.push((i, best_j));
        }
    }
    out
}

#[test]
fn ratio_test_matches_on_the_desk_scene_are_geometrically_correct() {
    let options = SynthOptions {
        scene: SceneKind::Desk,
        frames: Some(9),
        seed: 1,
        stereo: false,
        ..SynthOptions::default()
    };
    let (dir, _) = generate("orb-quality", &options);
    let (_, poses) = read_groundtruth(&dir.join("groundtruth.txt"));
    let stamps: Vec<String> = read_list(&dir.join("rgb.txt"))
        .into_iter()
        .map(|(s, _)| s)
        .collect();
    let camera = synth::camera();
    let mut extractor = OrbExtractor::new(OrbParams::default()).expect("default parameters");
    let mut features = Vec::new();
    for stamp in &stamps {
        let (w, h, rgb) = load_rgb(&dir.join(format!("rgb/{stamp}.png")));
        let grey: Vec<u8> = rgb
            .chunks_exact(3)
            .map(|p| slamopt::dataset::frames::grey_from_rgb(p[0], p[1], p[2]))
            .collect();
        let view = ImageView::new(w, h, &grey).expect("sized");
        features.push(extractor.extract(view).expect("extraction"));
    }
    let (mut total, mut correct) = (0usize, 0usize);
    for (i, j) in [(0, 4), (0, 8), (4, 8)] {
        let (w, h, depth_i) = load_depth(&dir.join(format!("depth/{}.png", stamps[i])));
        let (keys_i, desc_i) = &features[i];
        let (keys_j, desc_j) = &features[j];
        let matches = ratio_matches(desc_i, desc_j, 0.75);
        let (mut pair_total, mut pair_correct) = (0, 0);
        for (a, b) in matches {
            let (ki, kj) = (keys_i[a], keys_j[b]);
            let (u, v) = (ki.x.round() as usize, ki.y.round() as usize);
            let z = depth_i[v.min(h - 1) * w + u.min(w - 1)];
            if z == 0.0 {
                continue;
            }
            let p_i = camera.unproject(f64::from(ki.x), f64::from(ki.y), z);
            let p_world = poses[i].0 * p_i + poses[i].1;
            let p_j = poses[j].0.transpose() * (p_world - poses[j].1);
            pair_total += 1;
            if let Some(pixel) = camera.project(&p_j) {
                let scale = f64::from(extractor.scale_factors()[usize::from(kj.octave)]);
                let error = ((pixel.x - f64::from(kj.x)).powi(2)
                    + (pixel.y - f64::from(kj.y)).powi(2))
                .sqrt();
                if error < 3.0 * scale {
                    pair_correct += 1;
                }
            }
        }
        println!(
            "desk frames {i} -> {j}: {pair_correct} of {pair_total} ratio-test matches correct"
        );
        assert!(
            pair_total >= 100,
            "{pair_total} matches between {i} and {j}"
        );
        total += pair_total;
        correct += pair_correct;
    }
    let fraction = correct as f64 / total as f64;
    println!("overall {correct} of {total} = {fraction:.3}");
    assert!(fraction >= 0.9, "only {:.1} % correct", 100.0 * fraction);
    let _ = std::fs::remove_dir_all(&dir);
}
