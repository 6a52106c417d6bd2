//! The feature types the whole front end shares: a detected keypoint (OpenCV's `KeyPoint`
//! fields, as ORB-SLAM2 uses them) and a 256-bit binary descriptor.

use serde::{Deserialize, Serialize};

/// A 256-bit binary descriptor (ORB), 32 bytes.
pub type Descriptor = [u8; 32];

/// A keypoint in level-0 image coordinates (pixels), as ORB-SLAM2 stores them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyPoint {
    /// Column, pixels, in the full-resolution image.
    pub x: f32,
    /// Row, pixels, in the full-resolution image.
    pub y: f32,
    /// Diameter of the meaningful neighbourhood at level 0 (ORB-SLAM2: 31 · scale of the level).
    pub size: f32,
    /// Orientation in degrees, [0, 360), from the intensity centroid.
    pub angle: f32,
    /// FAST corner response (larger is stronger).
    pub response: f32,
    /// Pyramid level the keypoint was detected on.
    pub octave: u8,
}

/// Hamming distance between two descriptors (number of differing bits, 0–256).
#[inline]
pub fn hamming_distance(a: &Descriptor, b: &Descriptor) -> u32 {
    let mut distance = 0;
    for (wa, wb) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        let mut x = [0u8; 8];
        let mut y = [0u8; 8];
        x.copy_from_slice(wa);
        y.copy_from_slice(wb);
        distance += (u64::from_le_bytes(x) ^ u64::from_le_bytes(y)).count_ones();
    }
    distance
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hamming_counts_differing_bits() {
        let a = [0u8; 32];
        let mut b = [0u8; 32];
        assert_eq!(hamming_distance(&a, &b), 0);
        b[0] = 0b1011;
        b[31] = 0xff;
        assert_eq!(hamming_distance(&a, &b), 3 + 8);
        assert_eq!(hamming_distance(&b, &a), 11);
        assert_eq!(hamming_distance(&[0xff; 32], &a), 256);
    }
}
