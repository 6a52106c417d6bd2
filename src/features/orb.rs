//! ORB-SLAM2's ORB extractor (`ORBextractor`): pyramid, FAST on ~30 px cells with the
//! threshold fallback, quadtree distribution per level, orientation by intensity centroid and
//! steered 256-bit BRIEF on the Gaussian-smoothed level.
//!
//! Per frame, for every level `l` of scale `s^l` (`s` = 1.2 by default):
//! 1. the level is the previous one resized bilinearly ([`crate::features::pyramid`]);
//! 2. FAST-9 at `ini_threshold` (20) runs over the level minus a 19 px margin
//!    (ORB-SLAM2's `EDGE_THRESHOLD`), cut into cells of about 30 px; a cell without a corner
//!    after non-maximum suppression is searched again at `min_threshold` (7);
//! 3. the corners are distributed with ORB-SLAM2's quadtree to the level's share of the
//!    features (a geometric series over levels proportional to their area,
//!    `N (1 − 1/s) / (1 − (1/s)^L)` on level 0);
//! 4. the orientation is the intensity centroid's angle over a disc of radius 15
//!    (ORB-SLAM2's `umax` rows);
//! 5. the level is smoothed with a 7×7 Gaussian of σ = 2 (separable, 8-bit fixed-point
//!    weights per axis, each pass rounded to 8 bits), and a 256-bit BRIEF descriptor is computed with the sampling
//!    pattern rotated by the keypoint's angle (rotated offsets rounded half to even).
//!
//! Keypoints are returned level by level, at level-0 coordinates (`x · s^l`), with
//! `size = 31 s^l`, `octave = l` and the FAST score as response, as ORB-SLAM2 stores them.
//!
//! The sampling pattern is slamopt's own: 256 pairs of integer points drawn from an isotropic
//! Gaussian of σ = 31/5 = 6.2 px (Calonder et al.'s BRIEF "G II" sampling) by Box–Muller from
//! the crate's SplitMix64 ([`crate::rng::SeededRng`]) seeded with [`BRIEF_PATTERN_SEED`]; each
//! point is rounded to the nearest pixel and redrawn while it lies outside the radius-15 patch disc (so that every
//! rotation of it stays inside the patch), and a pair is redrawn when its two points coincide.
//! Bit `j` of byte `i` is `I(p) < I(q)` for pair `8i + j`.

use crate::rng::SeededRng;
use thiserror::Error;

use super::fast::{self, CellSuppressScratch, Corner, FastScratch, Region};
use super::keypoint::{Descriptor, KeyPoint};
use super::pyramid::{
    level_size, resize_bilinear_inlined, ImageBuffer, ImageError, ImageView, ResizeScratch,
};
use super::quadtree::{self, Candidate, QuadtreeScratch};
use super::simd;

/// ORB-SLAM2's `EDGE_THRESHOLD`: keypoints are at least this far from a level's border.
pub const EDGE_THRESHOLD: usize = 19;
/// ORB-SLAM2's `PATCH_SIZE` (diameter of the orientation and descriptor patch at level 0).
pub const PATCH_SIZE: usize = 31;
/// ORB-SLAM2's `HALF_PATCH_SIZE`.
pub const HALF_PATCH_SIZE: usize = 15;
/// Side of the FAST cells in pixels (ORB-SLAM2's `W`).
pub const CELL_SIZE: f32 = 30.0;
/// Seed of slamopt's BRIEF sampling pattern.
pub const BRIEF_PATTERN_SEED: u64 = 0x0005_1a30_0b71_ef00;
/// Standard deviation of the pattern's Gaussian, pixels (PATCH_SIZE / 5).
pub const BRIEF_PATTERN_SIGMA: f64 = PATCH_SIZE as f64 / 5.0;

/// Errors of the extractor.
#[derive(Debug, Error, PartialEq)]
pub enum OrbError {
    /// A parameter is out of its range.
    #[error("ORB parameter `{field}`: {reason}")]
    InvalidParameter {
        /// The parameter's name (as in the settings file's `ORBextractor.*` keys).
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The input image is malformed.
    #[error(transparent)]
    Image(#[from] ImageError),
}

/// The extractor's parameters (ORB-SLAM2's `ORBextractor.*` settings).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbParams {
    /// Total number of features over all levels (`nFeatures`, 1000).
    pub features: usize,
    /// Scale factor between levels (`scaleFactor`, 1.2).
    pub scale_factor: f32,
    /// Number of pyramid levels (`nLevels`, 8).
    pub levels: usize,
    /// FAST threshold tried first on every cell (`iniThFAST`, 20).
    pub ini_threshold: u8,
    /// FAST threshold of cells without a corner at the first (`minThFAST`, 7).
    pub min_threshold: u8,
}

impl Default for OrbParams {
    fn default() -> Self {
        OrbParams {
            features: 1000,
            scale_factor: 1.2,
            levels: 8,
            ini_threshold: 20,
            min_threshold: 7,
        }
    }
}

impl OrbParams {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), OrbError> {
        let invalid = |field, reason: &str| {
            Err(OrbError::InvalidParameter {
                field,
                reason: reason.to_string(),
            })
        };
        if self.features == 0 || self.features > 1_000_000 {
            return invalid("nFeatures", "must be in 1..=1000000");
        }
        if !self.scale_factor.is_finite() || !(1.001..=4.0).contains(&self.scale_factor) {
            return invalid("scaleFactor", "must be in (1, 4]");
        }
        if !(1..=32).contains(&self.levels) {
            return invalid("nLevels", "must be in 1..=32");
        }
        if self.ini_threshold == 0 || self.ini_threshold == 255 {
            return invalid("iniThFAST", "must be in 1..=254");
        }
        if self.min_threshold == 0 || self.min_threshold > self.ini_threshold {
            return invalid("minThFAST", "must be in 1..=iniThFAST");
        }
        Ok(())
    }
}

/// One isotropic Gaussian point (Box–Muller on two draws in (0, 1]) of standard deviation
/// `sigma`.
fn gaussian_point(rng: &mut SeededRng, sigma: f64) -> (f64, f64) {
    let radius = sigma * (-2.0 * rng.uniform_open_closed().ln()).sqrt();
    let angle = std::f64::consts::TAU * rng.uniform_open_closed();
    (radius * angle.cos(), radius * angle.sin())
}

/// slamopt's BRIEF sampling pattern: 512 integer points `(x, y)`, pairs `(2k, 2k + 1)`, all
/// within the radius-15 disc (see the module documentation).
pub fn brief_pattern() -> Vec<[i8; 2]> {
    let mut rng = SeededRng::new(BRIEF_PATTERN_SEED);
    let radius2 = (HALF_PATCH_SIZE * HALF_PATCH_SIZE) as i32;
    let mut draw = || loop {
        let (x, y) = gaussian_point(&mut rng, BRIEF_PATTERN_SIGMA);
        let (x, y) = (x.round() as i32, y.round() as i32);
        if x * x + y * y <= radius2 {
            // |x|, |y| ≤ 15 here.
            return [x as i8, y as i8];
        }
    };
    let mut points = Vec::with_capacity(512);
    while points.len() < 512 {
        let p = draw();
        let q = draw();
        if p != q {
            points.push(p);
            points.push(q);
        }
    }
    points
}

/// ORB-SLAM2's `umax`: the half-width of each row `v = 0..=15` of the circular patch.
pub fn patch_umax() -> [usize; HALF_PATCH_SIZE + 1] {
    let half = HALF_PATCH_SIZE as f64;
    let mut umax = [0usize; HALF_PATCH_SIZE + 1];
    let vmax = (half * std::f64::consts::SQRT_2 / 2.0 + 1.0).floor() as usize;
    let vmin = (half * std::f64::consts::SQRT_2 / 2.0).ceil() as usize;
    let hp2 = half * half;
    for (v, u) in umax.iter_mut().enumerate().take(vmax + 1) {
        *u = (hp2 - (v * v) as f64).sqrt().round_ties_even() as usize;
    }
    // Make the disc symmetric under swapping rows and columns.
    let mut v0 = 0;
    for v in (vmin..=HALF_PATCH_SIZE).rev() {
        while umax[v0] == umax[v0 + 1] {
            v0 += 1;
        }
        umax[v] = v0;
        v0 += 1;
    }
    umax
}

/// Features per level: ORB-SLAM2's geometric series proportional to the level areas.
pub fn features_per_level(features: usize, scale_factor: f32, levels: usize) -> Vec<usize> {
    let factor = 1.0 / scale_factor;
    let mut desired = features as f32 * (1.0 - factor) / (1.0 - factor.powi(levels as i32));
    let mut out = Vec::with_capacity(levels);
    let mut sum = 0usize;
    for _ in 0..levels.saturating_sub(1) {
        let n = desired.round_ties_even().max(0.0) as usize;
        out.push(n);
        sum += n;
        desired *= factor;
    }
    out.push(features.saturating_sub(sum));
    out
}

/// The 7-tap Gaussian of σ = 2 in 8-bit fixed point (weights sum to 256), centre last:
/// `[w3, w2, w1, w0]` for offsets ±3, ±2, ±1, 0.
fn gaussian_weights() -> [u32; 4] {
    let raw: Vec<f64> = (0..4).map(|k| (-(k * k) as f64 / 8.0).exp()).collect();
    let total = raw[0] + 2.0 * (raw[1] + raw[2] + raw[3]);
    let w: Vec<u32> = raw
        .iter()
        .map(|r| (r / total * 256.0).round() as u32)
        .collect();
    let centre = 256 - 2 * (w[1] + w[2] + w[3]);
    [w[3], w[2], w[1], centre]
}

/// One 7-tap pass of the symmetric Gaussian over `n` outputs: `taps[k][i]` is the input at
/// offset `k − 3` of output `i`; rounds to 8 bits (weights sum to 256, so every sum fits u16).
#[inline(always)]
fn gaussian_taps(taps: [&[u8]; 7], out: &mut [u8], weights: [u16; 4]) {
    let n = out.len();
    let [a, b, c, d, e, f, g] = taps.map(|t| &t[..n]);
    let [w3, w2, w1, w0] = weights;
    for i in 0..n {
        let sum = w3 * (u16::from(a[i]) + u16::from(g[i]))
            + w2 * (u16::from(b[i]) + u16::from(f[i]))
            + w1 * (u16::from(c[i]) + u16::from(e[i]))
            + w0 * u16::from(d[i]);
        // sum ≤ 255 · 256 − 128 never overflows: 255 · 256 = 65280 and the rounding adds 128.
        out[i] = (sum.saturating_add(128) >> 8) as u8;
    }
}

/// Smooths `source` into `blurred` with the separable 7×7 Gaussian of σ = 2 (8-bit weights,
/// the horizontal pass rounded to 8 bits before the vertical one). Rows within 3 of the
/// top and bottom are copied unsmoothed, columns within 3 of the sides are only smoothed
/// vertically (the extractor never reads either: its reads stay 4 px inside the level).
#[inline(always)]
fn gaussian_blur(
    source: ImageView<'_>,
    blurred: &mut ImageBuffer,
    horizontal: &mut Vec<u8>,
    weights: [u32; 4],
) {
    let (w, h) = (source.width(), source.height());
    blurred.reshape(w, h);
    if w < 7 || h < 7 {
        blurred.pixels.copy_from_slice(source.pixels());
        return;
    }
    let weights = weights.map(|x| x as u16);
    let n = w - 6;
    horizontal.resize(w * h, 0);
    for (src, dst) in source
        .pixels()
        .chunks_exact(w)
        .zip(horizontal.chunks_exact_mut(w))
    {
        dst[..3].copy_from_slice(&src[..3]);
        dst[n + 3..].copy_from_slice(&src[n + 3..]);
        let taps: [&[u8]; 7] = std::array::from_fn(|k| &src[k..k + n]);
        gaussian_taps(taps, &mut dst[3..n + 3], weights);
    }
    let border = 3 * w;
    blurred.pixels[..border].copy_from_slice(&source.pixels()[..border]);
    let end = (h - 3) * w;
    blurred.pixels[end..].copy_from_slice(&source.pixels()[end..]);
    for y in 3..h - 3 {
        let taps: [&[u8]; 7] = std::array::from_fn(|k| &horizontal[(y + k - 3) * w..][..w]);
        gaussian_taps(taps, &mut blurred.pixels[y * w..][..w], weights);
    }
}

/// Intensity-centroid orientation in degrees `[0, 360)` of the disc of radius 15 around
/// `(x, y)`; the disc must lie inside the image.
#[inline(always)]
pub fn intensity_centroid_angle(
    image: ImageView<'_>,
    x: usize,
    y: usize,
    umax: &[usize; HALF_PATCH_SIZE + 1],
) -> f32 {
    let w = image.width();
    let pixels = image.pixels();
    let half = HALF_PATCH_SIZE;
    let centre_row = &pixels[y * w + x - half..][..2 * half + 1];
    let mut m10: i32 = 0;
    let mut m01: i32 = 0;
    for (u, &p) in (-(half as i32)..).zip(centre_row) {
        m10 += u * i32::from(p);
    }
    for (v, &d) in umax.iter().enumerate().skip(1) {
        let below = &pixels[(y + v) * w + x - d..][..2 * d + 1];
        let above = &pixels[(y - v) * w + x - d..][..2 * d + 1];
        let mut v_sum = 0i32;
        for ((u, &p), &m) in (-(d as i32)..).zip(below).zip(above) {
            let (p, m) = (i32::from(p), i32::from(m));
            v_sum += p - m;
            m10 += u * (p + m);
        }
        m01 += v as i32 * v_sum;
    }
    angle_of_moments(m01, m10)
}

/// Columns of the fixed window [`CentroidWeights`] reads per patch row (one AVX2 register
/// of bytes; the patch's 31 columns plus one of weight 0).
const CENTROID_WINDOW: usize = 32;

/// The disc of [`intensity_centroid_angle`] as per-row weight vectors over a 32-column window
/// starting 15 columns left of the centre: `column[v][i]` is the column offset `i − 15`
/// inside the disc's row `v` and 0 outside, `row[v][i]` is `v` inside and 0 outside. With
/// them the moments are fixed-length integer dot products the compiler vectorises.
#[derive(Clone, Debug)]
pub struct CentroidWeights {
    column: [[i32; CENTROID_WINDOW]; HALF_PATCH_SIZE + 1],
    row: [[i32; CENTROID_WINDOW]; HALF_PATCH_SIZE + 1],
}

impl CentroidWeights {
    /// The weights of the disc whose row half-widths are `umax`.
    pub fn new(umax: &[usize; HALF_PATCH_SIZE + 1]) -> Self {
        let half = HALF_PATCH_SIZE as i32;
        let mut column = [[0i32; CENTROID_WINDOW]; HALF_PATCH_SIZE + 1];
        let mut row = [[0i32; CENTROID_WINDOW]; HALF_PATCH_SIZE + 1];
        for (v, &d) in umax.iter().enumerate() {
            for i in 0..CENTROID_WINDOW {
                let u = i as i32 - half;
                if u.unsigned_abs() as usize <= d {
                    column[v][i] = u;
                    row[v][i] = v as i32;
                }
            }
        }
        CentroidWeights { column, row }
    }
}

/// [`intensity_centroid_angle`] with fixed 32-column windows (the same integer moments,
/// so the same angle); needs `x + 17 ≤ width` besides the disc lying inside the image.
#[inline(always)]
fn intensity_centroid_angle_windowed(
    image: ImageView<'_>,
    x: usize,
    y: usize,
    weights: &CentroidWeights,
) -> f32 {
    let w = image.width();
    let pixels = image.pixels();
    let half = HALF_PATCH_SIZE;
    let window = |row: usize| -> [i32; CENTROID_WINDOW] {
        let start = row * w + x - half;
        let bytes = &pixels[start..start + CENTROID_WINDOW];
        std::array::from_fn(|i| i32::from(bytes[i]))
    };
    let centre = window(y);
    let mut m10_lanes: [i32; CENTROID_WINDOW] =
        std::array::from_fn(|i| weights.column[0][i] * centre[i]);
    let mut m01_lanes = [0i32; CENTROID_WINDOW];
    for v in 1..=half {
        let below = window(y + v);
        let above = window(y - v);
        let (column, row) = (&weights.column[v], &weights.row[v]);
        for i in 0..CENTROID_WINDOW {
            m10_lanes[i] += column[i] * (below[i] + above[i]);
            m01_lanes[i] += row[i] * (below[i] - above[i]);
        }
    }
    let m10: i32 = m10_lanes.iter().sum();
    let m01: i32 = m01_lanes.iter().sum();
    angle_of_moments(m01, m10)
}

/// The angle in degrees `[0, 360)` of the moment vector `(m10, m01)`.
#[inline(always)]
fn angle_of_moments(m01: i32, m10: i32) -> f32 {
    let angle = (m01 as f32).atan2(m10 as f32).to_degrees();
    if angle < 0.0 {
        angle + 360.0
    } else if angle >= 360.0 {
        angle - 360.0
    } else {
        angle
    }
}

/// 1.5 · 2^23: adding it to an f32 of magnitude below 2^22 rounds to an integer (half to
/// even, as `cvRound`) that sits in the low mantissa bits.
const ROUNDING_MAGIC: f32 = 12_582_912.0;

/// Rounds half to even for |v| < 2^22 with plain SSE2 arithmetic, so loops over the pattern
/// vectorise without SSE4.1's `roundps`.
#[inline(always)]
fn round_half_even(v: f32) -> f32 {
    (v + ROUNDING_MAGIC) - ROUNDING_MAGIC
}

/// `v` (an integer-valued f32 of magnitude below 2^22) as i32, by integer arithmetic on its
/// bits (no saturating float conversion).
#[inline(always)]
fn integer_of(v: f32) -> i32 {
    (v + ROUNDING_MAGIC).to_bits() as i32 - ROUNDING_MAGIC.to_bits() as i32
}

/// Steered BRIEF of the keypoint at `(x, y)` (level pixels) with orientation `angle_degrees`,
/// on the smoothed level `image`; `pattern_x`/`pattern_y` are the 512 pattern coordinates.
#[inline(always)]
fn steered_brief(
    image: ImageView<'_>,
    x: usize,
    y: usize,
    angle_degrees: f32,
    pattern_x: &[f32; 512],
    pattern_y: &[f32; 512],
    offsets: &mut [i32; 512],
) -> Descriptor {
    let angle = angle_degrees.to_radians();
    let (b, a) = angle.sin_cos();
    // Level widths are far below 2^16, so dy · stride + dx is exact in f32.
    let stride = image.width() as f32;
    for ((o, &px), &py) in offsets.iter_mut().zip(pattern_x).zip(pattern_y) {
        let dx = round_half_even(px * a - py * b);
        let dy = round_half_even(px * b + py * a);
        *o = integer_of(dy * stride + dx);
    }
    let pixels = image.pixels();
    let centre = (y * image.width() + x) as i32;
    let mut descriptor = [0u8; 32];
    for (byte, pairs) in descriptor.iter_mut().zip(offsets.chunks_exact(16)) {
        let mut value = 0u8;
        for (bit, pair) in pairs.chunks_exact(2).enumerate() {
            let t0 = pixels[(centre + pair[0]) as usize];
            let t1 = pixels[(centre + pair[1]) as usize];
            value |= u8::from(t0 < t1) << bit;
        }
        *byte = value;
    }
    descriptor
}

/// Wall-clock time of the extractor's stages over its last frame, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Building the pyramid.
    pub pyramid_ms: f64,
    /// FAST scores, suppression and the threshold fallback.
    pub fast_ms: f64,
    /// Quadtree distribution.
    pub distribute_ms: f64,
    /// Orientation.
    pub orientation_ms: f64,
    /// Gaussian smoothing.
    pub blur_ms: f64,
    /// Descriptors.
    pub descriptor_ms: f64,
}

/// ORB-SLAM2's ORB extractor. Owns its pyramid and scratch buffers, reused across frames.
#[derive(Debug)]
pub struct OrbExtractor {
    params: OrbParams,
    scale_factors: Vec<f32>,
    inv_scale_factors: Vec<f32>,
    level_sigma2: Vec<f32>,
    inv_level_sigma2: Vec<f32>,
    features_per_level: Vec<usize>,
    umax: [usize; HALF_PATCH_SIZE + 1],
    centroid_weights: Box<CentroidWeights>,
    pattern_x: Box<[f32; 512]>,
    pattern_y: Box<[f32; 512]>,
    blur_weights: [u32; 4],
    pyramid: Vec<ImageBuffer>,
    blurred: ImageBuffer,
    blur_horizontal: Vec<u8>,
    scores: Vec<u8>,
    maxima: Vec<u8>,
    cell_columns: Vec<(usize, usize)>,
    cell_rows: Vec<(usize, usize)>,
    cell_scratch: CellSuppressScratch,
    resize_scratch: ResizeScratch,
    fast_scratch: FastScratch,
    quadtree_scratch: QuadtreeScratch,
    corners: Vec<Corner>,
    candidates: Vec<Candidate>,
    kept: Vec<usize>,
    offsets: Box<[i32; 512]>,
    level_counts: Vec<usize>,
    stage_times: StageTimes,
    time_stages: bool,
}

impl OrbExtractor {
    /// An extractor with `params` (validated).
    pub fn new(params: OrbParams) -> Result<Self, OrbError> {
        params.validate()?;
        let mut scale_factors = Vec::with_capacity(params.levels);
        let mut scale = 1.0f32;
        for _ in 0..params.levels {
            scale_factors.push(scale);
            scale *= params.scale_factor;
        }
        let inv_scale_factors = scale_factors.iter().map(|s| 1.0 / s).collect();
        let level_sigma2: Vec<f32> = scale_factors.iter().map(|s| s * s).collect();
        let inv_level_sigma2 = level_sigma2.iter().map(|s| 1.0 / s).collect();
        let pattern = brief_pattern();
        let mut pattern_x = Box::new([0f32; 512]);
        let mut pattern_y = Box::new([0f32; 512]);
        for ((px, py), p) in pattern_x.iter_mut().zip(pattern_y.iter_mut()).zip(&pattern) {
            *px = f32::from(p[0]);
            *py = f32::from(p[1]);
        }
        Ok(OrbExtractor {
            params,
            scale_factors,
            inv_scale_factors,
            level_sigma2,
            inv_level_sigma2,
            features_per_level: features_per_level(
                params.features,
                params.scale_factor,
                params.levels,
            ),
            umax: patch_umax(),
            centroid_weights: Box::new(CentroidWeights::new(&patch_umax())),
            pattern_x,
            pattern_y,
            blur_weights: gaussian_weights(),
            pyramid: vec![ImageBuffer::default(); params.levels],
            blurred: ImageBuffer::default(),
            blur_horizontal: Vec::new(),
            scores: Vec::new(),
            maxima: Vec::new(),
            cell_columns: Vec::new(),
            cell_rows: Vec::new(),
            cell_scratch: CellSuppressScratch::default(),
            resize_scratch: ResizeScratch::default(),
            fast_scratch: FastScratch::default(),
            quadtree_scratch: QuadtreeScratch::default(),
            corners: Vec::new(),
            candidates: Vec::new(),
            kept: Vec::new(),
            offsets: Box::new([0i32; 512]),
            level_counts: vec![0; params.levels],
            stage_times: StageTimes::default(),
            time_stages: false,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &OrbParams {
        &self.params
    }

    /// Number of pyramid levels.
    pub fn levels(&self) -> usize {
        self.params.levels
    }

    /// Scale of each level relative to level 0 (`s^l`; ORB-SLAM2's `mvScaleFactor`).
    pub fn scale_factors(&self) -> &[f32] {
        &self.scale_factors
    }

    /// `1 / s^l` per level (`mvInvScaleFactor`).
    pub fn inv_scale_factors(&self) -> &[f32] {
        &self.inv_scale_factors
    }

    /// `s^{2l}` per level (`mvLevelSigma2`).
    pub fn level_sigma2(&self) -> &[f32] {
        &self.level_sigma2
    }

    /// `1 / s^{2l}` per level (`mvInvLevelSigma2`, the information weight of an observation).
    pub fn inv_sigma2(&self) -> &[f32] {
        &self.inv_level_sigma2
    }

    /// The number of features each level is distributed to.
    pub fn features_per_level(&self) -> &[usize] {
        &self.features_per_level
    }

    /// Keypoints per level of the last frame.
    pub fn level_counts(&self) -> &[usize] {
        &self.level_counts
    }

    /// The pyramid of the last frame (level images, unsmoothed).
    pub fn pyramid(&self) -> &[ImageBuffer] {
        &self.pyramid
    }

    /// Measure per-stage times (a little overhead per frame); see [`Self::stage_times`].
    pub fn set_stage_timing(&mut self, enabled: bool) {
        self.time_stages = enabled;
    }

    /// Stage times of the last frame when stage timing is on (zeros otherwise).
    pub fn stage_times(&self) -> StageTimes {
        self.stage_times
    }

    /// Extracts keypoints and descriptors from an 8-bit grey image.
    pub fn extract(
        &mut self,
        image: ImageView<'_>,
    ) -> Result<(Vec<KeyPoint>, Vec<Descriptor>), OrbError> {
        let mut keypoints = Vec::with_capacity(self.params.features + 8);
        let mut descriptors = Vec::with_capacity(self.params.features + 8);
        self.extract_into(image, &mut keypoints, &mut descriptors)?;
        Ok((keypoints, descriptors))
    }

    /// [`Self::extract`] into caller-owned vectors (cleared first).
    pub fn extract_into(
        &mut self,
        image: ImageView<'_>,
        keypoints: &mut Vec<KeyPoint>,
        descriptors: &mut Vec<Descriptor>,
    ) -> Result<(), OrbError> {
        simd::dispatch(ExtractFrame {
            extractor: self,
            image,
            keypoints,
            descriptors,
        });
        Ok(())
    }

    /// The body of [`Self::extract_into`], inlined into each instruction-set version.
    #[inline(always)]
    fn extract_into_inlined(
        &mut self,
        image: ImageView<'_>,
        keypoints: &mut Vec<KeyPoint>,
        descriptors: &mut Vec<Descriptor>,
    ) {
        keypoints.clear();
        descriptors.clear();
        self.stage_times = StageTimes::default();
        let mut clock = StageClock::new(self.time_stages);
        self.build_pyramid(image);
        self.stage_times.pyramid_ms += clock.lap();
        for level in 0..self.params.levels {
            let first = keypoints.len();
            self.detect_level(level, keypoints, &mut clock);
            self.level_counts[level] = keypoints.len() - first;
            if keypoints.len() == first {
                continue;
            }
            let level_image = self.pyramid[level].view();
            gaussian_blur(
                level_image,
                &mut self.blurred,
                &mut self.blur_horizontal,
                self.blur_weights,
            );
            self.stage_times.blur_ms += clock.lap();
            let scale = self.scale_factors[level];
            for keypoint in &mut keypoints[first..] {
                let descriptor = steered_brief(
                    self.blurred.view(),
                    keypoint.x as usize,
                    keypoint.y as usize,
                    keypoint.angle,
                    &self.pattern_x,
                    &self.pattern_y,
                    &mut self.offsets,
                );
                descriptors.push(descriptor);
                if level != 0 {
                    keypoint.x *= scale;
                    keypoint.y *= scale;
                }
            }
            self.stage_times.descriptor_ms += clock.lap();
        }
    }

    #[inline(always)]
    fn build_pyramid(&mut self, image: ImageView<'_>) {
        let (w, h) = (image.width(), image.height());
        let level0 = &mut self.pyramid[0];
        level0.reshape(w, h);
        level0.pixels.copy_from_slice(image.pixels());
        for level in 1..self.params.levels {
            let (lw, lh) = level_size(w, h, self.inv_scale_factors[level]);
            let (done, rest) = self.pyramid.split_at_mut(level);
            let destination = &mut rest[0];
            destination.reshape(lw, lh);
            resize_bilinear_inlined(
                done[level - 1].view(),
                destination,
                &mut self.resize_scratch,
            );
        }
    }

    /// FAST on cells, quadtree distribution and orientation of one level; appends the
    /// keypoints (level coordinates, final size and octave) to `keypoints`.
    #[inline(always)]
    fn detect_level(
        &mut self,
        level: usize,
        keypoints: &mut Vec<KeyPoint>,
        clock: &mut StageClock,
    ) {
        let image = self.pyramid[level].view();
        let (w, h) = (image.width(), image.height());
        // ORB-SLAM2's borders: cells span [16, size − 16), FAST sees 3 px less on each side.
        let min_border = EDGE_THRESHOLD - 3;
        if w <= 2 * EDGE_THRESHOLD + 1 || h <= 2 * EDGE_THRESHOLD + 1 {
            return;
        }
        let (max_border_x, max_border_y) = (w - min_border, h - min_border);
        let (area_w, area_h) = (max_border_x - min_border, max_border_y - min_border);
        let columns = ((area_w as f32 / CELL_SIZE) as usize).max(1);
        let rows = ((area_h as f32 / CELL_SIZE) as usize).max(1);
        let cell_w = (area_w as f32 / columns as f32).ceil() as usize;
        let cell_h = (area_h as f32 / rows as f32).ceil() as usize;

        // One score map at the lower threshold serves both: a corner at the initial
        // threshold is a pixel whose score reaches it.
        self.scores.resize(w * h, 0);
        let whole = Region {
            x0: EDGE_THRESHOLD,
            x1: w - EDGE_THRESHOLD,
            y0: EDGE_THRESHOLD,
            y1: h - EDGE_THRESHOLD,
        };
        fast::score_region_inlined(
            image.pixels(),
            w,
            h,
            whole,
            self.params.min_threshold,
            &mut self.scores,
            &mut self.fast_scratch,
        );
        // The cells' spans (ORB-SLAM2's cell loop; FAST sees 3 px less on each side of a
        // cell image): they tile the detection area.
        self.cell_columns.clear();
        self.cell_columns.extend((0..columns).filter_map(|j| {
            let ini_x = min_border + j * cell_w;
            (ini_x + 6 < max_border_x)
                .then(|| (ini_x + 3, (ini_x + cell_w + 6).min(max_border_x) - 3))
        }));
        self.cell_rows.clear();
        self.cell_rows.extend((0..rows).filter_map(|i| {
            let ini_y = min_border + i * cell_h;
            (ini_y + 3 < max_border_y)
                .then(|| (ini_y + 3, (ini_y + cell_h + 6).min(max_border_y) - 3))
        }));
        self.maxima.resize(w * h, 0);
        fast::suppress_cells_inlined(
            &self.scores,
            w,
            &self.cell_columns,
            &self.cell_rows,
            &mut self.maxima,
            &mut self.cell_scratch,
        );
        self.corners.clear();
        for &(y0, y1) in &self.cell_rows {
            for &(x0, x1) in &self.cell_columns {
                let cell = Region { x0, x1, y0, y1 };
                let before = self.corners.len();
                fast::collect_maxima(
                    &self.maxima,
                    w,
                    cell,
                    self.params.ini_threshold,
                    &mut self.corners,
                );
                if self.corners.len() == before {
                    fast::collect_maxima(
                        &self.maxima,
                        w,
                        cell,
                        self.params.min_threshold,
                        &mut self.corners,
                    );
                }
            }
        }
        self.stage_times.fast_ms += clock.lap();

        self.candidates.clear();
        self.candidates
            .extend(self.corners.iter().map(|c| Candidate {
                x: (c.x as usize - min_border) as f32,
                y: (c.y as usize - min_border) as f32,
                response: f32::from(c.score),
            }));
        quadtree::distribute(
            &self.candidates,
            area_w as f32,
            area_h as f32,
            self.features_per_level[level],
            &mut self.quadtree_scratch,
            &mut self.kept,
        );
        self.stage_times.distribute_ms += clock.lap();

        let size = PATCH_SIZE as f32 * self.scale_factors[level];
        for &k in &self.kept {
            let corner = self.corners[k];
            let (x, y) = (corner.x as usize, corner.y as usize);
            keypoints.push(KeyPoint {
                x: x as f32,
                y: y as f32,
                size,
                angle: if x + CENTROID_WINDOW - HALF_PATCH_SIZE <= w {
                    intensity_centroid_angle_windowed(image, x, y, &self.centroid_weights)
                } else {
                    intensity_centroid_angle(image, x, y, &self.umax)
                },
                response: f32::from(corner.score),
                octave: level as u8,
            });
        }
        self.stage_times.orientation_ms += clock.lap();
    }
}

/// [`OrbExtractor::extract_into`]'s arguments, as an operation pulp compiles per
/// instruction set.
struct ExtractFrame<'a, 'i> {
    extractor: &'a mut OrbExtractor,
    image: ImageView<'i>,
    keypoints: &'a mut Vec<KeyPoint>,
    descriptors: &'a mut Vec<Descriptor>,
}

impl pulp::WithSimd for ExtractFrame<'_, '_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        self.extractor
            .extract_into_inlined(self.image, self.keypoints, self.descriptors);
    }
}

/// Laps of wall-clock time, or nothing when disabled.
struct StageClock {
    last: Option<std::time::Instant>,
}

impl StageClock {
    fn new(enabled: bool) -> Self {
        StageClock {
            last: enabled.then(std::time::Instant::now),
        }
    }

    /// Milliseconds since the previous lap (0 when disabled).
    fn lap(&mut self) -> f64 {
        match self.last.as_mut() {
            Some(last) => {
                let now = std::time::Instant::now();
                let ms = (now - *last).as_secs_f64() * 1e3;
                *last = now;
                ms
            }
            None => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_half_even_matches_the_standard_library() {
        for i in -4000..4000 {
            let v = i as f32 * 0.0625 + 0.001 * (i % 7) as f32;
            assert_eq!(round_half_even(v), v.round_ties_even(), "{v}");
        }
        assert_eq!(round_half_even(2.5), 2.0);
        for i in -70_000..70_000 {
            assert_eq!(integer_of(i as f32), i);
        }
        assert_eq!(round_half_even(-3.5), -4.0);
    }

    /// `n` pseudo-random bytes: the top byte of a 64-bit LCG started at `seed`.
    fn lcg_bytes(n: usize, seed: u64) -> Vec<u8> {
        let mut state = seed;
        (0..n)
            .map(|_| {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1);
                (state >> 56) as u8
            })
            .collect()
    }

    #[test]
    fn windowed_orientation_equals_the_row_by_row_moments() {
        let (w, h) = (80, 70);
        let pixels = lcg_bytes(w * h, 0x1234_5678);
        let image = ImageView::new(w, h, &pixels).expect("sized");
        let umax = patch_umax();
        let weights = CentroidWeights::new(&umax);
        for y in 15..h - 15 {
            for x in 15..w - 17 {
                let reference = intensity_centroid_angle(image, x, y, &umax);
                let windowed = intensity_centroid_angle_windowed(image, x, y, &weights);
                assert_eq!(windowed.to_bits(), reference.to_bits(), "({x}, {y})");
            }
        }
    }

    #[test]
    fn the_dispatched_and_the_baseline_extraction_agree() {
        // `extract_into_inlined` called from here is compiled for the baseline instruction
        // set; `extract` runs the best one of this CPU (AVX2 on most machines).
        let (w, h) = (320, 240);
        let cells = lcg_bytes((w / 4) * (h / 4), 0x9e37_79b9);
        let pixels: Vec<u8> = (0..w * h)
            .map(|i| cells[(i / w / 4) * (w / 4) + (i % w) / 4])
            .collect();
        let image = ImageView::new(w, h, &pixels).expect("sized");
        let params = OrbParams {
            features: 500,
            ..OrbParams::default()
        };
        let mut extractor = OrbExtractor::new(params).expect("valid");
        let (keypoints, descriptors) = extractor.extract(image).expect("extracts");
        let (mut baseline_keypoints, mut baseline_descriptors) = (Vec::new(), Vec::new());
        extractor.extract_into_inlined(image, &mut baseline_keypoints, &mut baseline_descriptors);
        assert!(keypoints.len() > 300, "{} keypoints", keypoints.len());
        assert_eq!(keypoints, baseline_keypoints);
        assert_eq!(descriptors, baseline_descriptors);
    }

    #[test]
    fn umax_is_orb_slam2s() {
        assert_eq!(
            patch_umax(),
            [15, 15, 15, 15, 14, 14, 14, 13, 13, 12, 11, 10, 9, 8, 6, 3]
        );
    }

    #[test]
    fn features_per_level_is_the_geometric_series() {
        let n = features_per_level(1000, 1.2, 8);
        assert_eq!(n.iter().sum::<usize>(), 1000);
        assert_eq!(n[0], 217);
        assert!(n.windows(2).all(|w| w[0] >= w[1]));
    }

    #[test]
    fn pattern_is_fixed_inside_the_patch_and_gaussian() {
        let pattern = brief_pattern();
        assert_eq!(pattern.len(), 512);
        assert_eq!(pattern, brief_pattern());
        assert!(pattern
            .iter()
            .all(|p| i32::from(p[0]).pow(2) + i32::from(p[1]).pow(2) <= 225));
        assert!(pattern.chunks_exact(2).all(|pair| pair[0] != pair[1]));
        let n = pattern.len() as f64;
        let var_x = pattern.iter().map(|p| f64::from(p[0]).powi(2)).sum::<f64>() / n;
        let var_y = pattern.iter().map(|p| f64::from(p[1]).powi(2)).sum::<f64>() / n;
        // σ = 6.2 clipped at radius 15: a little below 6.2² = 38.4.
        for var in [var_x, var_y] {
            assert!((28.0..40.0).contains(&var), "variance {var}");
        }
    }

    #[test]
    fn gaussian_weights_sum_to_256_and_decrease() {
        let [w3, w2, w1, w0] = gaussian_weights();
        assert_eq!(2 * (w3 + w2 + w1) + w0, 256);
        assert!(w3 < w2 && w2 < w1 && w1 < w0);
    }

    #[test]
    fn invalid_parameters_are_named() {
        let bad = OrbParams {
            scale_factor: 1.0,
            ..OrbParams::default()
        };
        assert!(matches!(
            OrbExtractor::new(bad),
            Err(OrbError::InvalidParameter {
                field: "scaleFactor",
                ..
            })
        ));
        let bad = OrbParams {
            min_threshold: 30,
            ..OrbParams::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(OrbError::InvalidParameter {
                field: "minThFAST",
                ..
            })
        ));
    }

    #[test]
    fn a_tiny_image_gives_no_keypoints() {
        let mut extractor = OrbExtractor::new(OrbParams::default()).expect("valid");
        let pixels = vec![0u8; 30 * 30];
        let view = ImageView::new(30, 30, &pixels).expect("sized");
        let (k, d) = extractor.extract(view).expect("extracts");
        assert!(k.is_empty() && d.is_empty());
    }
}
