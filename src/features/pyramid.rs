//! The image pyramid of the ORB extractor: an 8-bit grey image view, level sizes as ORB-SLAM2
//! computes them (`round(cols / scale^level)`), and bilinear down-sampling of each level from
//! the previous one with OpenCV's `INTER_LINEAR` sample positions (`(dx + 0.5) · s − 0.5`,
//! clamped at the borders) and 11-bit fixed-point weights.
//!
//! ORB-SLAM2 pads each level with an `EDGE_THRESHOLD` (19 px) reflected border. slamopt keeps
//! the same 19 px detection margin (see [`crate::features::orb`]) but stores levels unpadded:
//! every read of detection, orientation (radius 15) and the descriptor pattern (clipped to
//! radius 15) stays inside the level, and the blur handles its own border.

use thiserror::Error;

use super::simd;

/// Errors of image views.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum ImageError {
    /// The pixel buffer does not hold `width · height` bytes.
    #[error("image of {width}×{height} needs {expected} bytes, got {actual}")]
    SizeMismatch {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// `width · height`.
        expected: usize,
        /// The buffer's length.
        actual: usize,
    },
}

/// A borrowed 8-bit grey image, row-major without padding.
#[derive(Clone, Copy, Debug)]
pub struct ImageView<'a> {
    width: usize,
    height: usize,
    pixels: &'a [u8],
}

impl<'a> ImageView<'a> {
    /// A view of `pixels` as a `width × height` image; the buffer must hold exactly
    /// `width · height` bytes.
    pub fn new(width: usize, height: usize, pixels: &'a [u8]) -> Result<Self, ImageError> {
        let expected = width.saturating_mul(height);
        if pixels.len() != expected {
            return Err(ImageError::SizeMismatch {
                width,
                height,
                expected,
                actual: pixels.len(),
            });
        }
        Ok(ImageView {
            width,
            height,
            pixels,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// All pixels, row-major.
    pub fn pixels(&self) -> &'a [u8] {
        self.pixels
    }

    /// Row `y` (panics when `y >= height`, an invariant of every caller).
    pub fn row(&self, y: usize) -> &'a [u8] {
        &self.pixels[y * self.width..(y + 1) * self.width]
    }
}

/// An owned 8-bit grey image buffer, reused across frames.
#[derive(Clone, Debug, Default)]
pub struct ImageBuffer {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width · height` pixels, row-major.
    pub pixels: Vec<u8>,
}

impl ImageBuffer {
    /// Resizes the buffer to `width × height` (contents unspecified until written).
    pub fn reshape(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.pixels.resize(width * height, 0);
    }

    /// A view of the buffer.
    pub fn view(&self) -> ImageView<'_> {
        ImageView {
            width: self.width,
            height: self.height,
            pixels: &self.pixels,
        }
    }
}

/// Size of a pyramid level of a `width × height` image whose scale is `1 / inv_scale`:
/// ORB-SLAM2's `cvRound(cols · invScale) × cvRound(rows · invScale)` in single precision.
pub fn level_size(width: usize, height: usize, inv_scale: f32) -> (usize, usize) {
    let round = |n: usize| (n as f32 * inv_scale).round_ties_even() as usize;
    (round(width), round(height))
}

/// Fixed-point bits of the bilinear weights (OpenCV's `INTER_RESIZE_COEF_BITS`).
const RESIZE_BITS: u32 = 11;
const RESIZE_ONE: u32 = 1 << RESIZE_BITS;

/// Source index pairs and fixed-point weights of one axis of a bilinear resize.
#[derive(Clone, Debug, Default)]
struct AxisMap {
    first: Vec<u32>,
    second: Vec<u32>,
    weight_first: Vec<u32>,
    weight_second: Vec<u32>,
}

impl AxisMap {
    fn build(&mut self, source: usize, destination: usize) {
        let scale = source as f64 / destination as f64;
        self.first.clear();
        self.second.clear();
        self.weight_first.clear();
        self.weight_second.clear();
        for d in 0..destination {
            let position = (d as f64 + 0.5) * scale - 0.5;
            let mut index = position.floor();
            let mut fraction = position - index;
            if index < 0.0 {
                index = 0.0;
                fraction = 0.0;
            }
            let mut index = index as usize;
            if index >= source - 1 {
                index = source - 1;
                fraction = 0.0;
            }
            let w1 = (fraction * f64::from(RESIZE_ONE)).round() as u32;
            self.first.push(index as u32);
            self.second.push((index + 1).min(source - 1) as u32);
            self.weight_first.push(RESIZE_ONE - w1);
            self.weight_second.push(w1);
        }
    }
}

/// Reusable scratch of [`resize_bilinear`].
#[derive(Clone, Debug, Default)]
pub struct ResizeScratch {
    columns: AxisMap,
    rows: AxisMap,
    upper: Vec<u32>,
    lower: Vec<u32>,
}

#[inline(always)]
fn resize_row(source_row: &[u8], map: &AxisMap, out: &mut [u32]) {
    for ((((o, &i0), &i1), &w0), &w1) in out
        .iter_mut()
        .zip(&map.first)
        .zip(&map.second)
        .zip(&map.weight_first)
        .zip(&map.weight_second)
    {
        *o = u32::from(source_row[i0 as usize]) * w0 + u32::from(source_row[i1 as usize]) * w1;
    }
}

/// Bilinear resize of `source` into `destination` (whose size is already set), with
/// OpenCV's `INTER_LINEAR` sample positions and 11-bit weights per axis.
pub fn resize_bilinear(
    source: ImageView<'_>,
    destination: &mut ImageBuffer,
    scratch: &mut ResizeScratch,
) {
    simd::dispatch(ResizeBilinear {
        source,
        destination,
        scratch,
    });
}

/// [`resize_bilinear`]'s arguments, as an operation pulp compiles per instruction set.
struct ResizeBilinear<'a, 'i> {
    source: ImageView<'i>,
    destination: &'a mut ImageBuffer,
    scratch: &'a mut ResizeScratch,
}

impl pulp::WithSimd for ResizeBilinear<'_, '_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        resize_bilinear_inlined(self.source, self.destination, self.scratch);
    }
}

/// The body of [`resize_bilinear`], inlined into each instruction-set version.
#[inline(always)]
pub(crate) fn resize_bilinear_inlined(
    source: ImageView<'_>,
    destination: &mut ImageBuffer,
    scratch: &mut ResizeScratch,
) {
    let (dw, dh) = (destination.width, destination.height);
    if dw == 0 || dh == 0 || source.width == 0 || source.height == 0 {
        return;
    }
    scratch.columns.build(source.width, dw);
    scratch.rows.build(source.height, dh);
    scratch.upper.resize(dw, 0);
    scratch.lower.resize(dw, 0);
    let (mut upper_row, mut lower_row) = (usize::MAX, usize::MAX);
    let round = 1u32 << (2 * RESIZE_BITS - 1);
    for (dy, out) in destination.pixels.chunks_exact_mut(dw).enumerate() {
        let (y0, y1) = (
            scratch.rows.first[dy] as usize,
            scratch.rows.second[dy] as usize,
        );
        if y0 != upper_row {
            if y0 == lower_row {
                std::mem::swap(&mut scratch.upper, &mut scratch.lower);
                lower_row = usize::MAX;
            } else {
                resize_row(source.row(y0), &scratch.columns, &mut scratch.upper);
            }
            upper_row = y0;
        }
        if y1 != lower_row {
            resize_row(source.row(y1), &scratch.columns, &mut scratch.lower);
            lower_row = y1;
        }
        let (w0, w1) = (
            scratch.rows.weight_first[dy],
            scratch.rows.weight_second[dy],
        );
        for ((o, &a), &b) in out.iter_mut().zip(&scratch.upper).zip(&scratch.lower) {
            // a, b ≤ 255 · 2^11, so a·w0 + b·w1 ≤ 255 · 2^22 < 2^32.
            *o = ((a * w0 + b * w1 + round) >> (2 * RESIZE_BITS)) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_sizes_follow_orb_slam2_rounding() {
        assert_eq!(level_size(640, 480, 1.0), (640, 480));
        assert_eq!(level_size(640, 480, 1.0 / 1.2), (533, 400));
        assert_eq!(level_size(640, 480, 1.0 / 1.2f32.powi(7)), (179, 134));
    }

    #[test]
    fn view_rejects_a_short_buffer() {
        let pixels = vec![0u8; 11];
        assert!(matches!(
            ImageView::new(4, 3, &pixels),
            Err(ImageError::SizeMismatch { expected: 12, .. })
        ));
    }

    #[test]
    fn resize_keeps_a_constant_image_and_interpolates_a_ramp() {
        let (w, h) = (60, 40);
        let constant = vec![77u8; w * h];
        let mut out = ImageBuffer::default();
        out.reshape(50, 33);
        let mut scratch = ResizeScratch::default();
        let view = ImageView::new(w, h, &constant).expect("sized");
        resize_bilinear(view, &mut out, &mut scratch);
        assert!(out.pixels.iter().all(|&p| p == 77));

        // A horizontal ramp p = 2x: the sample at dx is at (dx + 0.5)·1.2 − 0.5.
        let ramp: Vec<u8> = (0..w * h).map(|i| (2 * (i % w)) as u8).collect();
        let view = ImageView::new(w, h, &ramp).expect("sized");
        resize_bilinear(view, &mut out, &mut scratch);
        for dx in 1..49 {
            let expected = 2.0 * ((dx as f64 + 0.5) * 1.2 - 0.5);
            let got = f64::from(out.pixels[10 * 50 + dx]);
            assert!(
                (got - expected).abs() <= 0.5 + 1e-9,
                "dx {dx}: {got} vs {expected}"
            );
        }
    }
}
