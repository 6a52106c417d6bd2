//! Test fixtures shared by the map-level unit tests (local mapping, loop search, loop
//! closing): the 640 × 480 test camera and random worlds of points with descriptors.

use nalgebra::Vector3;

use crate::features::Descriptor;
use crate::rng::SeededRng;
use crate::slam::keyframe::KeyFrameCamera;

/// Stereo `bf` of [`test_camera`] (pixel·metres).
pub const TEST_BF: f64 = 40.0;

/// The test camera: 640 × 480, f = 500, principal point at the centre, `bf` = [`TEST_BF`].
pub fn test_camera() -> KeyFrameCamera {
    KeyFrameCamera {
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
        bf: TEST_BF,
        min_x: 0.0,
        max_x: 640.0,
        min_y: 0.0,
        max_y: 480.0,
    }
}

/// `n` random ORB descriptors drawn from `rng`.
pub fn random_descriptors(n: usize, rng: &mut SeededRng) -> Vec<Descriptor> {
    (0..n)
        .map(|_| {
            let mut d = [0u8; 32];
            d.iter_mut().for_each(|b| *b = rng.next_u64() as u8);
            d
        })
        .collect()
}

/// World points with one random descriptor each.
#[derive(Debug)]
pub struct World {
    /// World positions.
    pub points: Vec<Vector3<f64>>,
    /// Descriptor of each point.
    pub descriptors: Vec<Descriptor>,
}

/// `n` points uniform in `[-half_x, half_x] × [-half_y, half_y] × [3, 6]` (positions from
/// `seed`, descriptors from `descriptor_seed`).
pub fn box_world(n: usize, seed: u64, half_x: f64, half_y: f64, descriptor_seed: u64) -> World {
    let mut rng = SeededRng::new(seed);
    let mut uniform = |lo: f64, hi: f64| lo + (hi - lo) * (rng.next_u64() as f64 / u64::MAX as f64);
    let points = (0..n)
        .map(|_| {
            Vector3::new(
                uniform(-half_x, half_x),
                uniform(-half_y, half_y),
                uniform(3.0, 6.0),
            )
        })
        .collect();
    let descriptors = random_descriptors(n, &mut SeededRng::new(descriptor_seed));
    World {
        points,
        descriptors,
    }
}
