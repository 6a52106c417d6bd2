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
//! Speed: each row is first screened with a branch-free test that the compiler vectorises
//! (four consecutive even circle pixels, e.g. 2/4/6/8, must all be brighter, or all darker —
//! every 9-arc contains such a run); only the survivors get the full 16-pixel test. Scores go into a
//! byte map (0 = no corner) that the suppression step then reads.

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

/// Whether a 16-bit circular mask has 9 contiguous set bits.
#[inline]
fn has_arc_of_nine(mask: u32) -> bool {
    let m = mask | (mask << 16);
    let two = m & (m >> 1);
    let four = two & (two >> 2);
    let eight = four & (four >> 4);
    (eight & (m >> 8) & 0xffff) != 0
}

/// The best 9-arc's smallest difference, minus 1 (differences signed so that the arc's
/// direction is positive).
#[inline]
fn arc_score(differences: &[i16; 16]) -> u8 {
    let mut extended = [0i16; 24];
    for (k, e) in extended.iter_mut().enumerate() {
        *e = differences[k & 15];
    }
    let mut two = [0i16; 23];
    for (k, t) in two.iter_mut().enumerate() {
        *t = extended[k].min(extended[k + 1]);
    }
    let mut four = [0i16; 21];
    for (k, f) in four.iter_mut().enumerate() {
        *f = two[k].min(two[k + 2]);
    }
    let mut best = i16::MIN;
    for k in 0..16 {
        let nine = four[k].min(four[k + 4]).min(extended[k + 8]);
        best = best.max(nine);
    }
    (best - 1).clamp(1, 255) as u8
}

/// Packs 16 bytes of 0/1 into a 16-bit mask (bit k = byte k) with one multiplication per
/// half (the product gathers each byte's low bit into the top byte).
#[inline(always)]
fn byte_mask(bits: [u8; 16]) -> u32 {
    const GATHER: u64 = 0x0102_0408_1020_4080;
    let mut low = [0u8; 8];
    let mut high = [0u8; 8];
    low.copy_from_slice(&bits[..8]);
    high.copy_from_slice(&bits[8..]);
    let pack = |half: [u8; 8]| (u64::from_le_bytes(half).wrapping_mul(GATHER) >> 56) as u32;
    pack(low) | (pack(high) << 8)
}

/// Screening flag bit: four consecutive even circle pixels are brighter.
const MAYBE_BRIGHTER: u8 = 1;
/// Screening flag bit: four consecutive even circle pixels are darker.
const MAYBE_DARKER: u8 = 2;

/// Full FAST test and score of the pixel at `center` (an index into `pixels`) for the
/// directions its screening `flag` allows; 0 when it is not a corner at `threshold`.
#[inline(always)]
fn full_test(pixels: &[u8], center: usize, offsets: &[isize; 16], threshold: u8, flag: u8) -> u8 {
    let c = pixels[center];
    let circle: [u8; 16] = std::array::from_fn(|k| pixels[center.wrapping_add_signed(offsets[k])]);
    let mut sign = 0i16;
    if flag & MAYBE_BRIGHTER != 0 {
        let hi = c.saturating_add(threshold);
        let brighter = byte_mask(circle.map(|p| u8::from(p > hi)));
        if has_arc_of_nine(brighter) {
            sign = 1;
        }
    }
    if sign == 0 && flag & MAYBE_DARKER != 0 {
        let lo = c.saturating_sub(threshold);
        let darker = byte_mask(circle.map(|p| u8::from(p < lo)));
        if has_arc_of_nine(darker) {
            sign = -1;
        }
    }
    if sign == 0 {
        return 0;
    }
    let c = i16::from(c);
    let differences: [i16; 16] = circle.map(|p| sign * (i16::from(p) - c));
    arc_score(&differences)
}

/// Reusable scratch of the detector (one screening flag per column).
#[derive(Clone, Debug, Default)]
pub struct FastScratch {
    flags: Vec<u8>,
}

/// Computes the FAST score at `threshold` (≥ 1) of every position of `region` into `scores`
/// (the image's size, row-major; 0 = not a corner). Positions outside the region are not
/// touched. The region is clipped to the positions whose circle lies inside the image.
pub fn score_region(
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
    scratch.flags.resize(n, 0);
    let stride = width as isize;
    let offsets = CIRCLE.map(|(dx, dy)| dx + dy * stride);
    for y in region.y0..region.y1 {
        let start = y * width + region.x0;
        let at = |dx: isize, dy: isize| -> &[u8] {
            let first = start.wrapping_add_signed(dx + dy * stride);
            &pixels[first..first + n]
        };
        // The even circle pixels 0, 2, …, 14 (every 9-arc holds 4 consecutive ones).
        let (e0, e2, e4, e6) = (at(0, 3), at(2, 2), at(3, 0), at(2, -2));
        let (e8, e10, e12, e14) = (at(0, -3), at(-2, -2), at(-3, 0), at(-2, 2));
        let mid = at(0, 0);
        let flags = &mut scratch.flags[..n];
        for i in 0..n {
            let c = mid[i];
            let hi = c.saturating_add(threshold);
            let lo = c.saturating_sub(threshold);
            let even = [e0[i], e2[i], e4[i], e6[i], e8[i], e10[i], e12[i], e14[i]];
            // Saturated differences are non-zero exactly where a pixel is brighter than
            // c + t (darker than c − t); a run of four is non-zero when its minimum is.
            let bright = even.map(|p| p.saturating_sub(hi));
            let dark = even.map(|p| lo.saturating_sub(p));
            let mut flag = 0u8;
            for (d, bit) in [(bright, MAYBE_BRIGHTER), (dark, MAYBE_DARKER)] {
                let pairs: [u8; 8] = std::array::from_fn(|j| d[j].min(d[(j + 1) & 7]));
                let mut best = 0u8;
                for j in 0..8 {
                    best = best.max(pairs[j].min(pairs[(j + 2) & 7]));
                }
                flag |= u8::from(best != 0) * bit;
            }
            flags[i] = flag;
        }
        let score_row = &mut scores[start..][..n];
        score_row.fill(0);
        let mut offset = 0;
        let mut chunks = flags.chunks_exact(8);
        for chunk in &mut chunks {
            let mut word = u64::from_le_bytes(chunk.try_into().unwrap_or([0; 8]));
            while word != 0 {
                let i = (word.trailing_zeros() / 8) as usize;
                let flag = (word >> (8 * i)) as u8;
                word &= !(0xffu64 << (8 * i));
                let x = offset + i;
                score_row[x] = full_test(pixels, start + x, &offsets, threshold, flag);
            }
            offset += 8;
        }
        for (i, &flag) in chunks.remainder().iter().enumerate() {
            if flag != 0 {
                let x = offset + i;
                score_row[x] = full_test(pixels, start + x, &offsets, threshold, flag);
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
    if region.is_empty() {
        return;
    }
    let threshold = threshold.max(1);
    let at = |x: usize, y: usize| -> u8 {
        if x >= region.x0 && x < region.x1 && y >= region.y0 && y < region.y1 {
            let score = scores[y * width + x];
            if score >= threshold {
                score
            } else {
                0
            }
        } else {
            0
        }
    };
    for y in region.y0..region.y1 {
        let row_start = y * width + region.x0;
        let row = &scores[row_start..y * width + region.x1];
        let check = |i: usize, score: u8, out: &mut Vec<Corner>| {
            let x = region.x0 + i;
            let mut is_max = true;
            'neighbours: for ny in y - 1..=y + 1 {
                for nx in x - 1..=x + 1 {
                    if (nx, ny) != (x, y) && at(nx, ny) >= score {
                        is_max = false;
                        break 'neighbours;
                    }
                }
            }
            if is_max {
                out.push(Corner {
                    x: x as u32,
                    y: y as u32,
                    score,
                });
            }
        };
        let mut chunks = row.chunks_exact(8);
        let mut offset = 0;
        for chunk in &mut chunks {
            let word = u64::from_le_bytes(chunk.try_into().unwrap_or([0; 8]));
            if word != 0 {
                for (i, &score) in chunk.iter().enumerate() {
                    if score >= threshold {
                        check(offset + i, score, out);
                    }
                }
            }
            offset += 8;
        }
        for (i, &score) in chunks.remainder().iter().enumerate() {
            if score >= threshold {
                check(offset + i, score, out);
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
        let mut scores = vec![0u8; w * h];
        let region = Region {
            x0: 3,
            x1: w - 3,
            y0: 3,
            y1: h - 3,
        };
        score_region(
            &image,
            w,
            h,
            region,
            10,
            &mut scores,
            &mut FastScratch::default(),
        );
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
        let mut low = vec![0u8; w * h];
        score_region(
            &image,
            w,
            h,
            region,
            7,
            &mut low,
            &mut FastScratch::default(),
        );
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
    fn byte_mask_packs_low_bits() {
        let mut bits = [0u8; 16];
        for (k, b) in bits.iter_mut().enumerate() {
            *b = u8::from(k % 3 == 0);
        }
        assert_eq!(byte_mask(bits), 0b1001_0010_0100_1001);
        assert_eq!(byte_mask([1; 16]), 0xffff);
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
