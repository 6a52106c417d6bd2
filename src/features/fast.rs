//! FAST-9 corner detection on the 16-pixel Bresenham circle of radius 3, as OpenCV's
//! `FAST(..., type = TYPE_9_16, nonmaxSuppression = true)`.
//!
//! A pixel `c` is a corner at threshold `t` when 9 contiguous circle pixels are all brighter
//! than `c + t` or all darker than `c − t`. Its score is OpenCV's `cornerScore<16>`: the largest
//! `t'` for which it is still a corner (the best 9-arc's smallest absolute difference, minus 1).
//! Non-maximum suppression keeps a corner whose score is strictly greater than the scores of
//! its 8 neighbours; as with OpenCV run on a sub-image, neighbours outside the detection
//! region count as 0.
//!
//! Speed: each row is tested branch-free over whole slices (the compiler vectorises it): per
//! pixel, 16-bit masks of the circle pixels brighter than `c + t` and darker than `c − t`
//! are accumulated offset by offset, and the 9-arc test on a mask is a few rotations and
//! ANDs. Only the corners found get the scalar score. Scores go into a byte map
//! (0 = no corner) that the suppression step then reads.

use super::simd;

/// The circle offsets `(dx, dy)` in OpenCV's order (pixel 0 is 3 rows below the centre).
pub const CIRCLE: [(isize, isize); 16] = [
    (0, 3),
    (1, 3),
    (2, 2),
    (3, 1),
    (3, 0),
    (3, -1),
    (2, -2),
    (1, -3),
    (0, -3),
    (-1, -3),
    (-2, -2),
    (-3, -1),
    (-3, 0),
    (-3, 1),
    (-2, 2),
    (-1, 3),
];

/// A rectangle of candidate corner positions, half-open: `x0 ≤ x < x1`, `y0 ≤ y < y1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    /// First column.
    pub x0: usize,
    /// One past the last column.
    pub x1: usize,
    /// First row.
    pub y0: usize,
    /// One past the last row.
    pub y1: usize,
}

impl Region {
    /// The region clipped to the positions whose whole circle lies in a `width × height` image.
    pub fn clipped(self, width: usize, height: usize) -> Region {
        let x0 = self.x0.max(3);
        let y0 = self.y0.max(3);
        let x1 = self.x1.min(width.saturating_sub(3)).max(x0);
        let y1 = self.y1.min(height.saturating_sub(3)).max(y0);
        Region { x0, x1, y0, y1 }
    }

    /// Whether the region holds no position.
    pub fn is_empty(&self) -> bool {
        self.x0 >= self.x1 || self.y0 >= self.y1
    }
}

/// A detected corner: position in the image it was detected on and its FAST score.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Corner {
    /// Column.
    pub x: u32,
    /// Row.
    pub y: u32,
    /// FAST score (≥ the detection threshold, ≥ 1).
    pub score: u8,
}

/// Whether a 16-bit circular mask has 9 contiguous set bits, with rotations only (the same
/// operations on every lane of a row, so the compiler vectorises a loop of them).
#[inline(always)]
fn has_arc_of_nine_u16(mask: u16) -> bool {
    let two = mask & mask.rotate_right(1);
    let four = two & two.rotate_right(2);
    let eight = four & four.rotate_right(4);
    (eight & mask.rotate_right(8)) != 0
}

/// Arc flag bit: 9 contiguous circle pixels are brighter than the centre plus the threshold.
const ARC_BRIGHTER: u8 = 1;
/// Arc flag bit: 9 contiguous circle pixels are darker than the centre minus the threshold.
const ARC_DARKER: u8 = 2;

/// Corners scored together, one per lane of 16-bit values (one SSE2 register).
const SCORE_LANES: usize = 8;

/// Lane-wise minimum.
#[inline(always)]
fn lane_min(a: [i16; SCORE_LANES], b: [i16; SCORE_LANES]) -> [i16; SCORE_LANES] {
    std::array::from_fn(|l| a[l].min(b[l]))
}

/// Scores of 8 corners at the pixel indices `centres`, each known to be a corner in the
/// direction of its sign (+1 brighter arc, −1 darker arc): the best 9-arc's smallest signed
/// difference, minus 1 (clamped to 1..=255). The arc minima are computed for the 8 corners
/// at once, lane by lane.
#[inline(always)]
fn corner_scores(
    pixels: &[u8],
    centres: &[usize; SCORE_LANES],
    signs: &[i16; SCORE_LANES],
    offsets: &[isize; 16],
) -> [u8; SCORE_LANES] {
    let mut differences = [[0i16; SCORE_LANES]; 16];
    for (lane, (&centre, &sign)) in centres.iter().zip(signs).enumerate() {
        let c = i16::from(pixels[centre]);
        for (difference, &offset) in differences.iter_mut().zip(offsets) {
            difference[lane] = sign * (i16::from(pixels[centre.wrapping_add_signed(offset)]) - c);
        }
    }
    // Minima over circular runs of 2, 4, 8 and 9 circle pixels starting at k.
    let two: [[i16; SCORE_LANES]; 16] =
        std::array::from_fn(|k| lane_min(differences[k], differences[(k + 1) & 15]));
    let four: [[i16; SCORE_LANES]; 16] =
        std::array::from_fn(|k| lane_min(two[k], two[(k + 2) & 15]));
    let mut best = [i16::MIN; SCORE_LANES];
    for k in 0..16 {
        let nine = lane_min(
            lane_min(four[k], four[(k + 4) & 15]),
            differences[(k + 8) & 15],
        );
        best = std::array::from_fn(|l| best[l].max(nine[l]));
    }
    best.map(|b| (b - 1).clamp(1, 255) as u8)
}

/// Bytes tested at once when the suppression skips runs without a high enough score.
const LANES: usize = 16;

/// Bytes per AVX2 register: rows are processed in multiples of it.
const VECTOR: usize = 32;

/// The bounds `c + t` and `c − t` (saturated) of a row of centres.
#[inline(always)]
fn bounds_row(centre: &[u8], threshold: u8, upper: &mut [u8], lower: &mut [u8]) {
    for ((u, l), &c) in upper.iter_mut().zip(lower.iter_mut()).zip(centre) {
        *u = c.saturating_add(threshold);
        *l = c.saturating_sub(threshold);
    }
}

/// ORs `bit` into `brighter` where `shifted > upper` and into `darker` where
/// `shifted < lower` (after clearing both when `first` is set). Separate slices, so the
/// compiler knows they do not alias and vectorises without run-time checks.
#[inline(always)]
fn accumulate_row(
    shifted: &[u8],
    upper: &[u8],
    lower: &[u8],
    bit: u8,
    first: bool,
    brighter: &mut [u8],
    darker: &mut [u8],
) {
    let rows = brighter
        .iter_mut()
        .zip(darker.iter_mut())
        .zip(shifted)
        .zip(upper)
        .zip(lower);
    if first {
        for ((((b, d), &p), &u), &l) in rows {
            *b = if p > u { bit } else { 0 };
            *d = if p < l { bit } else { 0 };
        }
    } else {
        for ((((b, d), &p), &u), &l) in rows {
            *b |= if p > u { bit } else { 0 };
            *d |= if p < l { bit } else { 0 };
        }
    }
}

/// Arc flags of a row from its byte masks of brighter and darker circle pixels.
#[inline(always)]
fn arcs_row(
    brighter_low: &[u8],
    brighter_high: &[u8],
    darker_low: &[u8],
    darker_high: &[u8],
    flags: &mut [u8],
) {
    for ((((f, &bl), &bh), &dl), &dh) in flags
        .iter_mut()
        .zip(brighter_low)
        .zip(brighter_high)
        .zip(darker_low)
        .zip(darker_high)
    {
        let b = u16::from(bl) | (u16::from(bh) << 8);
        let d = u16::from(dl) | (u16::from(dh) << 8);
        *f = (u8::from(has_arc_of_nine_u16(b)) * ARC_BRIGHTER)
            | (u8::from(has_arc_of_nine_u16(d)) * ARC_DARKER);
    }
}

/// Reusable scratch of the detector, per column of one row: the centres' bounds `c ± t`, the
/// masks of brighter and darker circle pixels (0–7 and 8–15), the arc flags, and the corners
/// found in the row.
#[derive(Clone, Debug, Default)]
pub struct FastScratch {
    flags: Vec<u8>,
    upper: Vec<u8>,
    lower: Vec<u8>,
    brighter_low: Vec<u8>,
    brighter_high: Vec<u8>,
    darker_low: Vec<u8>,
    darker_high: Vec<u8>,
    found: Vec<(usize, u8)>,
}

/// Computes the FAST score at `threshold` (≥ 1) of every position of `region` into `scores`
/// (the image's size, row-major; 0 = not a corner). Positions outside the region are not
/// touched. The region is clipped to the positions whose circle lies inside the image.
///
/// Each row is tested branch-free over whole slices (loops the compiler vectorises, 16 bytes
/// per SSE2 instruction): for each of the 16 circle offsets the shifted row is compared with
/// the centres' bounds, accumulating per-pixel byte masks of brighter and darker circle
/// pixels; the 9-arc test on a 16-bit mask is a few rotations and ANDs.
/// Only the corners found get the (scalar) score.
pub fn score_region(
    pixels: &[u8],
    width: usize,
    height: usize,
    region: Region,
    threshold: u8,
    scores: &mut [u8],
    scratch: &mut FastScratch,
) {
    simd::dispatch(ScoreRegion {
        pixels,
        width,
        height,
        region,
        threshold,
        scores,
        scratch,
    })
}

/// [`score_region`]'s arguments, as an operation pulp compiles per instruction set.
struct ScoreRegion<'a> {
    pixels: &'a [u8],
    width: usize,
    height: usize,
    region: Region,
    threshold: u8,
    scores: &'a mut [u8],
    scratch: &'a mut FastScratch,
}

impl pulp::WithSimd for ScoreRegion<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        score_region_inlined(
            self.pixels,
            self.width,
            self.height,
            self.region,
            self.threshold,
            self.scores,
            self.scratch,
        );
    }
}

/// The body of [`score_region`], inlined into each instruction-set version.
#[inline(always)]
pub(crate) fn score_region_inlined(
    pixels: &[u8],
    width: usize,
    height: usize,
    region: Region,
    threshold: u8,
    scores: &mut [u8],
    scratch: &mut FastScratch,
) {
    let region = region.clipped(width, height);
    if region.is_empty() || pixels.len() < width * height || scores.len() < width * height {
        return;
    }
    let threshold = threshold.max(1);
    let n = region.x1 - region.x0;
    // Rows are processed in whole vectors: the columns past the region's end (up to
    // `VECTOR - 1`) get flags that are never read, as long as their reads stay in the image.
    let padded = n.div_ceil(VECTOR) * VECTOR;
    for buffer in [
        &mut scratch.flags,
        &mut scratch.upper,
        &mut scratch.lower,
        &mut scratch.brighter_low,
        &mut scratch.brighter_high,
        &mut scratch.darker_low,
        &mut scratch.darker_high,
    ] {
        buffer.resize(padded, 0);
    }
    let stride = width as isize;
    let offsets = CIRCLE.map(|(dx, dy)| dx + dy * stride);
    let reach = 3 * width + 3;
    for y in region.y0..region.y1 {
        let start = y * width + region.x0;
        let m = if start + reach + padded <= pixels.len() {
            padded
        } else {
            n
        };
        let centre = &pixels[start..start + m];
        bounds_row(
            centre,
            threshold,
            &mut scratch.upper[..m],
            &mut scratch.lower[..m],
        );
        for (k, &offset) in offsets.iter().enumerate() {
            let first = start.wrapping_add_signed(offset);
            let shifted = &pixels[first..first + m];
            let bit = 1u8 << (k & 7);
            let (brighter, darker) = if k < 8 {
                (&mut scratch.brighter_low, &mut scratch.darker_low)
            } else {
                (&mut scratch.brighter_high, &mut scratch.darker_high)
            };
            accumulate_row(
                shifted,
                &scratch.upper[..m],
                &scratch.lower[..m],
                bit,
                k & 7 == 0,
                &mut brighter[..m],
                &mut darker[..m],
            );
        }
        arcs_row(
            &scratch.brighter_low[..m],
            &scratch.brighter_high[..m],
            &scratch.darker_low[..m],
            &scratch.darker_high[..m],
            &mut scratch.flags[..m],
        );
        let flags = &scratch.flags[..n];
        let found = &mut scratch.found;
        found.clear();
        let mut offset = 0;
        let mut chunks = flags.chunks_exact(8);
        for chunk in &mut chunks {
            let mut word = u64::from_le_bytes(chunk.try_into().unwrap_or([0; 8]));
            while word != 0 {
                let i = (word.trailing_zeros() / 8) as usize;
                let flag = (word >> (8 * i)) as u8;
                word &= !(0xffu64 << (8 * i));
                found.push((offset + i, flag));
            }
            offset += 8;
        }
        for (i, &flag) in chunks.remainder().iter().enumerate() {
            if flag != 0 {
                found.push((offset + i, flag));
            }
        }
        let score_row = &mut scores[start..][..n];
        score_row.fill(0);
        for batch in found.chunks(SCORE_LANES) {
            // Unused lanes repeat the first corner; their scores are dropped.
            let centres: [usize; SCORE_LANES] =
                std::array::from_fn(|l| start + batch.get(l).unwrap_or(&batch[0]).0);
            let signs: [i16; SCORE_LANES] = std::array::from_fn(|l| {
                if batch.get(l).unwrap_or(&batch[0]).1 & ARC_BRIGHTER != 0 {
                    1
                } else {
                    -1
                }
            });
            let batch_scores = corner_scores(pixels, &centres, &signs, &offsets);
            for (&(x, _), &score) in batch.iter().zip(&batch_scores) {
                score_row[x] = score;
            }
        }
    }
}

/// Appends to `out`, in row-major order, the corners at threshold `threshold` of `region`
/// that survive 3×3 non-maximum suppression on `scores`: only scores ≥ `threshold` count
/// (a corner at threshold t is exactly a pixel of score ≥ t, so one score map computed at the
/// lowest threshold serves every higher one), and neighbours outside `region` count as 0.
pub fn suppress_in_region(
    scores: &[u8],
    width: usize,
    region: Region,
    threshold: u8,
    out: &mut Vec<Corner>,
) {
    simd::dispatch(SuppressInRegion {
        scores,
        width,
        region,
        threshold,
        out,
    })
}

/// [`suppress_in_region`]'s arguments, as an operation pulp compiles per instruction set.
struct SuppressInRegion<'a> {
    scores: &'a [u8],
    width: usize,
    region: Region,
    threshold: u8,
    out: &'a mut Vec<Corner>,
}

impl pulp::WithSimd for SuppressInRegion<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        suppress_in_region_inlined(
            self.scores,
            self.width,
            self.region,
            self.threshold,
            self.out,
        );
    }
}

/// The body of [`suppress_in_region`], inlined into each instruction-set version.
#[inline(always)]
pub(crate) fn suppress_in_region_inlined(
    scores: &[u8],
    width: usize,
    region: Region,
    threshold: u8,
    out: &mut Vec<Corner>,
) {
    if region.is_empty() {
        return;
    }
    let threshold = threshold.max(1);
    let n = region.x1 - region.x0;
    let row_of = |y: usize| &scores[y * width + region.x0..][..n];
    for y in region.y0..region.y1 {
        let row = row_of(y);
        let above = (y > region.y0).then(|| row_of(y - 1));
        let below = (y + 1 < region.y1).then(|| row_of(y + 1));
        // A neighbour at least as high as a score ≥ the threshold is itself ≥ the threshold,
        // so only the region's bounds decide which neighbours count.
        let mut check = |i: usize, score: u8| {
            let (from, to) = (i.saturating_sub(1), (i + 2).min(n));
            let beaten = |neighbours: Option<&[u8]>| {
                neighbours.is_some_and(|r| r[from..to].iter().any(|&v| v >= score))
            };
            let left = i > 0 && row[i - 1] >= score;
            let right = i + 1 < n && row[i + 1] >= score;
            if !(left || right || beaten(above) || beaten(below)) {
                out.push(Corner {
                    x: (region.x0 + i) as u32,
                    y: y as u32,
                    score,
                });
            }
        };
        let mut chunks = row.chunks_exact(LANES);
        let mut offset = 0;
        for chunk in &mut chunks {
            if chunk.iter().fold(0, |m, &s| m.max(s)) >= threshold {
                for (i, &score) in chunk.iter().enumerate() {
                    if score >= threshold {
                        check(offset + i, score);
                    }
                }
            }
            offset += LANES;
        }
        for (i, &score) in chunks.remainder().iter().enumerate() {
            if score >= threshold {
                check(offset + i, score);
            }
        }
    }
}

/// Reusable scratch of [`suppress_cells`]: per column of the grid, the masks of neighbours
/// in the same cell, and a row of zeros.
#[derive(Clone, Debug, Default)]
pub struct CellSuppressScratch {
    left_inside: Vec<u8>,
    right_inside: Vec<u8>,
    inside: Vec<u8>,
    zeros: Vec<u8>,
}

/// 3×3 non-maximum suppression of every cell of a grid at once: for each position of each
/// cell, `maxima` (the image's size) gets its score when that is strictly greater than the
/// scores of its 8 neighbours in the same cell (neighbours outside the cell count as 0, as
/// with [`suppress_in_region`] on the cell), else 0. The cells are the products of the
/// half-open `columns` and `rows` spans (ascending, not overlapping; empty spans are
/// skipped). Positions outside every cell are not written.
///
/// A neighbour at least as high as a score ≥ a threshold passes the threshold too, so the
/// result serves every threshold: the corners of a cell at threshold `t` are its positions
/// with `maxima ≥ t` ([`collect_maxima`]). Branch-free over whole rows of the grid (the
/// compiler vectorises it).
pub fn suppress_cells(
    scores: &[u8],
    width: usize,
    columns: &[(usize, usize)],
    rows: &[(usize, usize)],
    maxima: &mut [u8],
    scratch: &mut CellSuppressScratch,
) {
    simd::dispatch(SuppressCells {
        scores,
        width,
        columns,
        rows,
        maxima,
        scratch,
    });
}

/// [`suppress_cells`]'s arguments, as an operation pulp compiles per instruction set.
struct SuppressCells<'a> {
    scores: &'a [u8],
    width: usize,
    columns: &'a [(usize, usize)],
    rows: &'a [(usize, usize)],
    maxima: &'a mut [u8],
    scratch: &'a mut CellSuppressScratch,
}

impl pulp::WithSimd for SuppressCells<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        suppress_cells_inlined(
            self.scores,
            self.width,
            self.columns,
            self.rows,
            self.maxima,
            self.scratch,
        );
    }
}

/// The body of [`suppress_cells`], inlined into each instruction-set version.
#[inline(always)]
pub(crate) fn suppress_cells_inlined(
    scores: &[u8],
    width: usize,
    columns: &[(usize, usize)],
    rows: &[(usize, usize)],
    maxima: &mut [u8],
    scratch: &mut CellSuppressScratch,
) {
    let columns_used = columns.iter().filter(|(x0, x1)| x0 < x1);
    let (Some(x_first), Some(x_last)) = (
        columns_used.clone().map(|c| c.0).min(),
        columns_used.clone().map(|c| c.1).max(),
    ) else {
        return;
    };
    let height = scores.len() / width.max(1);
    if x_first == 0 || x_last >= width || maxima.len() < scores.len() {
        return;
    }
    let n = x_last - x_first;
    for buffer in [
        &mut scratch.left_inside,
        &mut scratch.right_inside,
        &mut scratch.inside,
    ] {
        buffer.clear();
        buffer.resize(n, 0);
    }
    scratch.zeros.clear();
    scratch.zeros.resize(n + 2, 0);
    for &(x0, x1) in columns_used {
        for x in x0..x1 {
            let i = x - x_first;
            scratch.inside[i] = 0xff;
            scratch.left_inside[i] = if x > x0 { 0xff } else { 0 };
            scratch.right_inside[i] = if x + 1 < x1 { 0xff } else { 0 };
        }
    }
    for &(y0, y1) in rows {
        if y0 == 0 || y1 >= height {
            continue;
        }
        for y in y0..y1 {
            let around = |row: usize| &scores[row * width + x_first - 1..][..n + 2];
            let centre = around(y);
            let above = if y > y0 {
                around(y - 1)
            } else {
                &scratch.zeros
            };
            let below = if y + 1 < y1 {
                around(y + 1)
            } else {
                &scratch.zeros
            };
            maxima_row(
                above,
                centre,
                below,
                &scratch.left_inside,
                &scratch.right_inside,
                &scratch.inside,
                &mut maxima[y * width + x_first..][..n],
            );
        }
    }
}

/// One row of [`suppress_cells`]: `above`, `centre` and `below` are the rows above, at and
/// below the centres, each with one extra column on both sides (`out.len() + 2` bytes);
/// the masks (0xff or 0 per centre) say whether the left and right neighbours are in the
/// centre's cell and whether the centre is in a cell.
#[inline(always)]
fn maxima_row(
    above: &[u8],
    centre: &[u8],
    below: &[u8],
    left_inside: &[u8],
    right_inside: &[u8],
    inside: &[u8],
    out: &mut [u8],
) {
    let n = out.len();
    let (above, centre, below) = (&above[..n + 2], &centre[..n + 2], &below[..n + 2]);
    let (left_inside, right_inside, inside) = (&left_inside[..n], &right_inside[..n], &inside[..n]);
    for i in 0..n {
        let left = centre[i].max(above[i]).max(below[i]) & left_inside[i];
        let right = centre[i + 2].max(above[i + 2]).max(below[i + 2]) & right_inside[i];
        let highest = left.max(right).max(above[i + 1]).max(below[i + 1]);
        let score = centre[i + 1];
        // All ones when the centre is strictly the highest.
        let keep = 0u8.wrapping_sub(u8::from(score > highest));
        out[i] = score & keep & inside[i];
    }
}

/// Appends to `out`, in row-major order, the positions of `region` whose `maxima` (from
/// [`suppress_cells`]) reach `threshold` (≥ 1).
pub fn collect_maxima(
    maxima: &[u8],
    width: usize,
    region: Region,
    threshold: u8,
    out: &mut Vec<Corner>,
) {
    if region.is_empty() {
        return;
    }
    let threshold = threshold.max(1);
    let n = region.x1 - region.x0;
    for y in region.y0..region.y1 {
        let row = &maxima[y * width + region.x0..][..n];
        if row.iter().fold(0, |m, &s| m.max(s)) < threshold {
            continue;
        }
        for (i, &score) in row.iter().enumerate() {
            if score >= threshold {
                out.push(Corner {
                    x: (region.x0 + i) as u32,
                    y: y as u32,
                    score,
                });
            }
        }
    }
}

/// FAST-9 with non-maximum suppression over a whole image (all positions at least 3 px from
/// the border), as OpenCV's `FAST(image, keypoints, threshold, true)`.
pub fn detect(pixels: &[u8], width: usize, height: usize, threshold: u8) -> Vec<Corner> {
    let mut scores = vec![0u8; width * height];
    let region = Region {
        x0: 3,
        x1: width,
        y0: 3,
        y1: height,
    }
    .clipped(width, height);
    score_region(
        pixels,
        width,
        height,
        region,
        threshold,
        &mut scores,
        &mut FastScratch::default(),
    );
    let mut corners = Vec::new();
    suppress_in_region(&scores, width, region, threshold, &mut corners);
    corners
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: a corner at `t` iff some 9-arc is entirely > c + t or < c − t.
    fn is_corner_brute(pixels: &[u8], w: usize, x: usize, y: usize, t: i32) -> bool {
        let c = i32::from(pixels[y * w + x]);
        let circle: Vec<i32> = CIRCLE
            .iter()
            .map(|&(dx, dy)| {
                i32::from(pixels[(y as isize + dy) as usize * w + (x as isize + dx) as usize])
            })
            .collect();
        (0..16).any(|start| {
            (0..9).all(|k| circle[(start + k) % 16] > c + t)
                || (0..9).all(|k| circle[(start + k) % 16] < c - t)
        })
    }

    /// Brute-force score: the largest threshold at which the pixel is still a corner.
    fn score_brute(pixels: &[u8], w: usize, x: usize, y: usize) -> i32 {
        (0..=255)
            .rev()
            .find(|&t| is_corner_brute(pixels, w, x, y, t))
            .unwrap_or(-1)
    }

    fn detect_brute(pixels: &[u8], w: usize, h: usize, threshold: i32) -> Vec<Corner> {
        let mut score = vec![0i32; w * h];
        for y in 3..h - 3 {
            for x in 3..w - 3 {
                if is_corner_brute(pixels, w, x, y, threshold) {
                    score[y * w + x] = score_brute(pixels, w, x, y);
                }
            }
        }
        let mut out = Vec::new();
        for y in 3..h - 3 {
            for x in 3..w - 3 {
                let s = score[y * w + x];
                if s == 0 {
                    continue;
                }
                let neighbours_lower = (y - 1..=y + 1).all(|ny| {
                    (x - 1..=x + 1).all(|nx| (nx, ny) == (x, y) || score[ny * w + nx] < s)
                });
                if neighbours_lower {
                    out.push(Corner {
                        x: x as u32,
                        y: y as u32,
                        score: s as u8,
                    });
                }
            }
        }
        out
    }

    /// The FAST score map of `region` at `threshold` (a fresh buffer and scratch).
    fn score_map(image: &[u8], w: usize, h: usize, region: Region, threshold: u8) -> Vec<u8> {
        let mut scores = vec![0u8; w * h];
        score_region(
            image,
            w,
            h,
            region,
            threshold,
            &mut scores,
            &mut FastScratch::default(),
        );
        scores
    }

    fn random_image(w: usize, h: usize, seed: u64, blocky: bool) -> Vec<u8> {
        let mut state = seed;
        let mut next = move || {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        };
        let cells: Vec<u8> = (0..w * h).map(|_| (next() >> 56) as u8).collect();
        if blocky {
            // 4×4 blocks of constant intensity: many clean corners.
            (0..w * h)
                .map(|i| cells[(i / w / 4) * w + (i % w) / 4])
                .collect()
        } else {
            cells
        }
    }

    #[test]
    fn fast_matches_a_brute_force_reference_on_random_images() {
        for (seed, blocky, threshold) in [
            (1, false, 20),
            (2, false, 7),
            (3, true, 20),
            (4, true, 7),
            (5, false, 60),
        ] {
            let (w, h) = (71, 53);
            let image = random_image(w, h, seed, blocky);
            let fast = detect(&image, w, h, threshold);
            let brute = detect_brute(&image, w, h, i32::from(threshold));
            assert!(!brute.is_empty(), "seed {seed}: the test image has corners");
            assert_eq!(fast, brute, "seed {seed} threshold {threshold}");
        }
    }

    #[test]
    fn scores_match_the_brute_force_score_without_suppression() {
        let (w, h) = (40, 30);
        let image = random_image(w, h, 9, false);
        let region = Region {
            x0: 3,
            x1: w - 3,
            y0: 3,
            y1: h - 3,
        };
        let scores = score_map(&image, w, h, region, 10);
        let mut corners = 0;
        for y in 3..h - 3 {
            for x in 3..w - 3 {
                let expected = if is_corner_brute(&image, w, x, y, 10) {
                    corners += 1;
                    score_brute(&image, w, x, y)
                } else {
                    0
                };
                assert_eq!(i32::from(scores[y * w + x]), expected, "({x}, {y})");
            }
        }
        assert!(corners > 10);
    }

    #[test]
    fn a_low_threshold_score_map_serves_higher_thresholds() {
        let (w, h) = (64, 48);
        let image = random_image(w, h, 17, true);
        let region = Region {
            x0: 3,
            x1: w - 3,
            y0: 3,
            y1: h - 3,
        };
        let low = score_map(&image, w, h, region, 7);
        for threshold in [7u8, 20, 40] {
            let mut corners = Vec::new();
            suppress_in_region(&low, w, region, threshold, &mut corners);
            assert_eq!(
                corners,
                detect(&image, w, h, threshold),
                "threshold {threshold}"
            );
        }
    }

    #[test]
    fn cell_suppression_matches_suppression_cell_by_cell() {
        let (w, h) = (97, 83);
        let mut corners = 0;
        for (seed, blocky) in [(21, true), (22, false), (23, false)] {
            let image = random_image(w, h, seed, blocky);
            let whole = Region {
                x0: 3,
                x1: w - 3,
                y0: 3,
                y1: h - 3,
            };
            let scores = score_map(&image, w, h, whole, 7);
            // Uneven cells, a gap between two columns, an empty row span.
            let columns = [(4, 20), (20, 41), (41, 60), (66, 93)];
            let rows = [(5, 19), (19, 19), (19, 50), (50, 79)];
            let mut maxima = vec![0u8; w * h];
            suppress_cells(
                &scores,
                w,
                &columns,
                &rows,
                &mut maxima,
                &mut CellSuppressScratch::default(),
            );
            for &(y0, y1) in &rows {
                for &(x0, x1) in &columns {
                    let cell = Region { x0, x1, y0, y1 };
                    for threshold in [7u8, 20, 35] {
                        let (mut expected, mut got) = (Vec::new(), Vec::new());
                        suppress_in_region(&scores, w, cell, threshold, &mut expected);
                        collect_maxima(&maxima, w, cell, threshold, &mut got);
                        assert_eq!(got, expected, "seed {seed} cell {cell:?} t {threshold}");
                    }
                }
            }
            let mut found = Vec::new();
            collect_maxima(&maxima, w, whole, 7, &mut found);
            corners += found.len();
        }
        assert!(corners > 50, "the cells hold corners ({corners})");
    }

    #[test]
    fn the_dispatched_and_the_baseline_builds_agree() {
        // The `_inlined` bodies called from here are compiled for the baseline instruction
        // set; the public functions run the best one of this CPU (AVX2 on most machines).
        let (w, h) = (131, 77);
        let image = random_image(w, h, 31, false);
        let whole = Region {
            x0: 3,
            x1: w - 3,
            y0: 3,
            y1: h - 3,
        };
        let (mut dispatched, mut baseline) = (vec![0u8; w * h], vec![0u8; w * h]);
        score_region(
            &image,
            w,
            h,
            whole,
            7,
            &mut dispatched,
            &mut FastScratch::default(),
        );
        score_region_inlined(
            &image,
            w,
            h,
            whole,
            7,
            &mut baseline,
            &mut FastScratch::default(),
        );
        assert_eq!(dispatched, baseline);
        assert!(dispatched.iter().filter(|&&s| s > 0).count() > 100);
        let columns = [(5, 40), (40, 90), (90, 125)];
        let rows = [(4, 30), (30, 70)];
        let (mut maxima_dispatched, mut maxima_baseline) = (vec![0u8; w * h], vec![0u8; w * h]);
        let mut scratch = CellSuppressScratch::default();
        suppress_cells(
            &dispatched,
            w,
            &columns,
            &rows,
            &mut maxima_dispatched,
            &mut scratch,
        );
        suppress_cells_inlined(
            &dispatched,
            w,
            &columns,
            &rows,
            &mut maxima_baseline,
            &mut scratch,
        );
        assert_eq!(maxima_dispatched, maxima_baseline);
        let (mut corners_dispatched, mut corners_baseline) = (Vec::new(), Vec::new());
        suppress_in_region(&dispatched, w, whole, 20, &mut corners_dispatched);
        suppress_in_region_inlined(&dispatched, w, whole, 20, &mut corners_baseline);
        assert_eq!(corners_dispatched, corners_baseline);
    }

    #[test]
    fn arc_test_matches_a_brute_force_search_on_every_mask() {
        for mask in 0..=u16::MAX {
            let brute = (0..16).any(|start| (0..9).all(|k| mask >> ((start + k) % 16) & 1 == 1));
            assert_eq!(has_arc_of_nine_u16(mask), brute, "mask {mask:#018b}");
        }
    }

    #[test]
    fn isolated_bright_dots_are_the_only_corners() {
        let (w, h) = (40, 30);
        let mut image = vec![10u8; w * h];
        let dots = [(8usize, 7usize, 200u8), (20, 15, 90), (31, 22, 255)];
        for &(x, y, v) in &dots {
            image[y * w + x] = v;
        }
        let corners = detect(&image, w, h, 20);
        let expected: Vec<Corner> = dots
            .iter()
            .map(|&(x, y, v)| Corner {
                x: x as u32,
                y: y as u32,
                score: v - 10 - 1,
            })
            .collect();
        assert_eq!(corners, expected);
    }
}
