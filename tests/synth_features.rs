//! The synthetic images are feature rich everywhere: a FAST-9 corner count (threshold 20, as
//! ORB-SLAM2's initial threshold) on the full-resolution grey image, per cell of a 4 × 4 grid.

mod synth_support;

use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use synth_support::*;

/// The 16 offsets of the radius-3 Bresenham circle of FAST.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// FAST-9: 9 contiguous circle pixels all brighter than `centre + threshold` or all darker
/// than `centre − threshold`.
fn is_fast_corner(grey: &[u8], width: usize, x: usize, y: usize, threshold: i32) -> bool {
    let centre = i32::from(grey[y * width + x]);
    let ring: Vec<i32> = CIRCLE
        .iter()
        .map(|&(dx, dy)| {
            i32::from(grey[(y as i32 + dy) as usize * width + (x as i32 + dx) as usize])
        })
        .collect();
    for sign in [1, -1] {
        let mut run = 0;
        for k in 0..32 {
            if sign * (ring[k % 16] - centre) > threshold {
                run += 1;
                if run >= 9 {
                    return true;
                }
            } else {
                run = 0;
            }
        }
    }
    false
}

/// FAST corners (after 3 × 3 thinning: at most one per 3 × 3 block) per cell of a 4 × 4 grid.
fn corner_grid(grey: &[u8], width: usize, height: usize) -> [[usize; 4]; 4] {
    let mut grid = [[0usize; 4]; 4];
    for by in (3..height - 3).step_by(3) {
        for bx in (3..width - 3).step_by(3) {
            let found = (by..(by + 3).min(height - 3)).any(|y| {
                (bx..(bx + 3).min(width - 3)).any(|x| is_fast_corner(grey, width, x, y, 20))
            });
            if found {
                grid[by * 4 / height][bx * 4 / width] += 1;
            }
        }
    }
    grid
}

#[test]
fn fast_corners_cover_every_image_region() {
    for scene in [SceneKind::LoopRoom, SceneKind::Desk] {
        let options = SynthOptions {
            scene,
            frames: Some(1),
            seed: 1,
            ..SynthOptions::default()
        };
        let (dir, _) = generate(&format!("features-{}", scene.name()), &options);
        let (w, h, grey) =
            load_grey(&dir.join(format!("mav0/cam0/data/{}.png", synth::stamp_ns(0))));
        let grid = corner_grid(&grey, w, h);
        let total: usize = grid.iter().flatten().sum();
        let weakest = grid.iter().flatten().copied().min().unwrap_or(0);
        println!(
            "{}: {total} FAST-9 corner blocks, weakest of 16 cells {weakest}, grid {grid:?}",
            scene.name()
        );
        assert!(total >= 5000, "{}: {total} corners", scene.name());
        assert!(
            weakest >= 150,
            "{}: a cell has only {weakest} corners: {grid:?}",
            scene.name()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_flat_image_has_no_fast_corners() {
    // The detector itself can fail: a constant and a smooth ramp image give no corners.
    let (w, h) = (64, 48);
    let flat = vec![128u8; w * h];
    let ramp: Vec<u8> = (0..w * h).map(|i| (i % w) as u8).collect();
    assert_eq!(corner_grid(&flat, w, h).iter().flatten().sum::<usize>(), 0);
    assert_eq!(corner_grid(&ramp, w, h).iter().flatten().sum::<usize>(), 0);
    let mut spot = flat.clone();
    spot[20 * w + 30] = 255;
    assert!(corner_grid(&spot, w, h).iter().flatten().sum::<usize>() >= 1);
}
