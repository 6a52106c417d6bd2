//! Procedural textures for the synthetic scenes: multi-octave value noise under layers of random
//! high-contrast shapes (rectangles, discs, rings, checker and stripe patches) at several scales,
//! stored with a box-filtered mip pyramid and sampled trilinearly (no aliasing when minified).

use super::rng::{lattice_value, SplitMix64};

/// Linear RGB in `[0, 1]`.
pub(crate) type Rgb = [f32; 3];

/// One level of a mip pyramid: `width × height` RGB texels, row-major.
#[derive(Clone, Debug)]
struct MipLevel {
    width: usize,
    height: usize,
    texels: Vec<Rgb>,
}

/// `x.floor()` for the finite, moderate values of texture coordinates, without a libm call
/// (the baseline x86-64 target has no `roundsd`).
#[inline]
fn fast_floor(x: f64) -> f64 {
    let truncated = x as i64 as f64;
    if truncated > x {
        truncated - 1.0
    } else {
        truncated
    }
}

impl MipLevel {
    fn texel(&self, x: isize, y: isize) -> Rgb {
        let x = x.clamp(0, self.width as isize - 1) as usize;
        let y = y.clamp(0, self.height as isize - 1) as usize;
        self.texels[y * self.width + x]
    }

    /// Bilinear lookup at texel coordinates (texel centres at `i + 0.5`).
    fn bilinear(&self, x: f64, y: f64) -> Rgb {
        let fx = x - 0.5;
        let fy = y - 0.5;
        let x0 = fast_floor(fx);
        let y0 = fast_floor(fy);
        let ax = (fx - x0) as f32;
        let ay = (fy - y0) as f32;
        let (x0, y0) = (x0 as isize, y0 as isize);
        let t00 = self.texel(x0, y0);
        let t10 = self.texel(x0 + 1, y0);
        let t01 = self.texel(x0, y0 + 1);
        let t11 = self.texel(x0 + 1, y0 + 1);
        let mut out = [0.0; 3];
        for c in 0..3 {
            let top = t00[c] + (t10[c] - t00[c]) * ax;
            let bottom = t01[c] + (t11[c] - t01[c]) * ax;
            out[c] = top + (bottom - top) * ay;
        }
        out
    }

    /// The next coarser level: 2×2 box average (odd edges clamp).
    fn downsample(&self) -> MipLevel {
        let width = self.width.div_ceil(2).max(1);
        let height = self.height.div_ceil(2).max(1);
        let mut texels = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let (sx, sy) = (2 * x as isize, 2 * y as isize);
                let samples = [
                    self.texel(sx, sy),
                    self.texel(sx + 1, sy),
                    self.texel(sx, sy + 1),
                    self.texel(sx + 1, sy + 1),
                ];
                let mut out = [0.0; 3];
                for sample in samples {
                    for c in 0..3 {
                        out[c] += 0.25 * sample[c];
                    }
                }
                texels.push(out);
            }
        }
        MipLevel {
            width,
            height,
            texels,
        }
    }
}

/// A texture covering a `width_m × height_m` rectangle of a surface, with its mip pyramid.
#[derive(Clone, Debug)]
pub(crate) struct Texture {
    levels: Vec<MipLevel>,
    /// Size of one level-0 texel in metres.
    texel_size: f64,
}

/// The look of a surface: base colours of the noise and how dense the shapes are.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TextureStyle {
    /// Texel size in metres.
    pub texel_size: f64,
    /// Shapes per square metre.
    pub shapes_per_m2: f64,
    /// Smallest and largest shape size in metres (log-uniform in between).
    pub shape_size: (f64, f64),
}

impl Texture {
    /// Generates a texture for a `width_m × height_m` surface from `rng`.
    pub(crate) fn procedural(
        width_m: f64,
        height_m: f64,
        style: TextureStyle,
        rng: &mut SplitMix64,
    ) -> Texture {
        let width = ((width_m / style.texel_size).ceil() as usize).max(1);
        let height = ((height_m / style.texel_size).ceil() as usize).max(1);
        let mut base = MipLevel {
            width,
            height,
            texels: vec![[0.0; 3]; width * height],
        };
        paint_noise(&mut base, style.texel_size, rng);
        let area = width_m * height_m;
        let count = (area * style.shapes_per_m2).round() as usize;
        let mut shapes: Vec<Shape> = (0..count)
            .map(|_| Shape::random(width_m, height_m, style, rng))
            .collect();
        // Large shapes first, so that small ones stay visible on top of them.
        shapes.sort_by(|a, b| b.radius.total_cmp(&a.radius));
        for shape in &shapes {
            shape.paint(&mut base, style.texel_size);
        }
        let mut levels = vec![base];
        while let Some(last) = levels.last() {
            if last.width == 1 && last.height == 1 {
                break;
            }
            let next = last.downsample();
            levels.push(next);
        }
        Texture {
            levels,
            texel_size: style.texel_size,
        }
    }

    /// The colour at surface coordinates `(s, t)` in metres, prefiltered for a screen-pixel
    /// footprint of `footprint` metres on the surface (trilinear mip interpolation).
    pub(crate) fn sample(&self, s: f64, t: f64, footprint: f64) -> Rgb {
        let level = (footprint / self.texel_size).max(1.0).log2();
        let max_level = (self.levels.len() - 1) as f64;
        let level = level.min(max_level);
        let lower = level as usize; // level >= 0
        let blend = (level - lower as f64) as f32;
        let at = |index: usize| {
            let scale = self.texel_size * (1u64 << index) as f64;
            self.levels[index].bilinear(s / scale, t / scale)
        };
        let fine = at(lower);
        if blend <= 0.0 || lower + 1 >= self.levels.len() {
            return fine;
        }
        let coarse = at(lower + 1);
        [
            fine[0] + (coarse[0] - fine[0]) * blend,
            fine[1] + (coarse[1] - fine[1]) * blend,
            fine[2] + (coarse[2] - fine[2]) * blend,
        ]
    }
}

/// Smooth value noise (bicubic-smoothstep interpolation of a hashed lattice).
fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let (ix, iy) = (x0 as i64, y0 as i64);
    let v00 = lattice_value(seed, ix, iy);
    let v10 = lattice_value(seed, ix + 1, iy);
    let v01 = lattice_value(seed, ix, iy + 1);
    let v11 = lattice_value(seed, ix + 1, iy + 1);
    let top = v00 + (v10 - v00) * sx;
    let bottom = v01 + (v11 - v01) * sx;
    top + (bottom - top) * sy
}

fn random_colour(rng: &mut SplitMix64) -> Rgb {
    [
        rng.uniform() as f32,
        rng.uniform() as f32,
        rng.uniform() as f32,
    ]
}

/// A background of three octaves of value noise (0.6 m, 0.2 m, 0.05 m) between two colours.
fn paint_noise(level: &mut MipLevel, texel_size: f64, rng: &mut SplitMix64) {
    let seed = rng.next_u64();
    let dark = random_colour(rng).map(|c| 0.1 + 0.3 * c);
    let light = random_colour(rng).map(|c| 0.5 + 0.45 * c);
    let octaves = [(0.6, 0.5), (0.2, 0.3), (0.05, 0.2)];
    for y in 0..level.height {
        for x in 0..level.width {
            let (s, t) = ((x as f64 + 0.5) * texel_size, (y as f64 + 0.5) * texel_size);
            let mut value = 0.0;
            for (octave, (scale, weight)) in octaves.iter().enumerate() {
                value +=
                    weight * value_noise(seed.wrapping_add(octave as u64), s / scale, t / scale);
            }
            let a = value as f32;
            let texel = &mut level.texels[y * level.width + x];
            for c in 0..3 {
                texel[c] = dark[c] + (light[c] - dark[c]) * a;
            }
        }
    }
}

/// The kinds of shapes painted over the noise.
#[derive(Clone, Copy, Debug)]
enum ShapeKind {
    /// A filled rectangle (rotated), aspect ratio in `(0.3, 1]`.
    Rectangle { aspect: f64 },
    /// A filled disc.
    Disc,
    /// A ring with the given inner radius fraction.
    Ring { inner: f64 },
    /// A square checkerboard patch of `cells × cells`.
    Checker { cells: f64 },
    /// A square patch of parallel stripes.
    Stripes { count: f64 },
}

/// One shape: centre, half size ("radius"), rotation and two colours.
#[derive(Clone, Copy, Debug)]
struct Shape {
    kind: ShapeKind,
    centre: (f64, f64),
    radius: f64,
    angle: f64,
    colour: Rgb,
    second: Rgb,
}

/// A colour far from mid-grey, so that edges have high contrast.
fn contrast_colour(rng: &mut SplitMix64) -> Rgb {
    let bright = rng.uniform() < 0.5;
    let base = random_colour(rng);
    base.map(|c| {
        if bright {
            0.65 + 0.35 * c
        } else {
            0.02 + 0.3 * c
        }
    })
}

impl Shape {
    fn random(width_m: f64, height_m: f64, style: TextureStyle, rng: &mut SplitMix64) -> Shape {
        let (small, large) = style.shape_size;
        let radius = 0.5 * small * (large / small).powf(rng.uniform());
        let kind = match rng.below(5) {
            0 => ShapeKind::Rectangle {
                aspect: rng.range(0.3, 1.0),
            },
            1 => ShapeKind::Disc,
            2 => ShapeKind::Ring {
                inner: rng.range(0.3, 0.7),
            },
            3 => ShapeKind::Checker {
                cells: (2 + rng.below(4)) as f64,
            },
            _ => ShapeKind::Stripes {
                count: (3 + rng.below(5)) as f64,
            },
        };
        let colour = contrast_colour(rng);
        let mut second = contrast_colour(rng);
        // Make the two colours of a pattern differ in brightness.
        let luma = |c: Rgb| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
        if (luma(colour) - luma(second)).abs() < 0.3 {
            second = colour.map(|c| {
                if luma(colour) > 0.5 {
                    c * 0.2
                } else {
                    0.7 + 0.3 * c
                }
            });
        }
        Shape {
            kind,
            centre: (rng.range(0.0, width_m), rng.range(0.0, height_m)),
            radius,
            angle: rng.range(0.0, std::f64::consts::PI),
            colour,
            second,
        }
    }

    /// The colour of the shape at local coordinates (rotated frame, in units of `radius`), or
    /// `None` outside it.
    fn colour_at(&self, x: f64, y: f64) -> Option<Rgb> {
        match self.kind {
            ShapeKind::Rectangle { aspect } => {
                (x.abs() <= 1.0 && y.abs() <= aspect).then_some(self.colour)
            }
            ShapeKind::Disc => (x * x + y * y <= 1.0).then_some(self.colour),
            ShapeKind::Ring { inner } => {
                let r2 = x * x + y * y;
                (r2 <= 1.0 && r2 >= inner * inner).then_some(self.colour)
            }
            ShapeKind::Checker { cells } => {
                if x.abs() > 1.0 || y.abs() > 1.0 {
                    return None;
                }
                let cx = ((x + 1.0) * 0.5 * cells).floor() as i64;
                let cy = ((y + 1.0) * 0.5 * cells).floor() as i64;
                Some(if (cx + cy) % 2 == 0 {
                    self.colour
                } else {
                    self.second
                })
            }
            ShapeKind::Stripes { count } => {
                if x.abs() > 1.0 || y.abs() > 1.0 {
                    return None;
                }
                let band = ((x + 1.0) * 0.5 * count).floor() as i64;
                Some(if band % 2 == 0 {
                    self.colour
                } else {
                    self.second
                })
            }
        }
    }

    fn paint(&self, level: &mut MipLevel, texel_size: f64) {
        let reach = self.radius * std::f64::consts::SQRT_2;
        let to_texel = |m: f64| (m / texel_size).floor() as isize;
        let x_range = to_texel(self.centre.0 - reach).max(0)
            ..=to_texel(self.centre.0 + reach).min(level.width as isize - 1);
        let y_range = to_texel(self.centre.1 - reach).max(0)
            ..=to_texel(self.centre.1 + reach).min(level.height as isize - 1);
        let (sin, cos) = self.angle.sin_cos();
        for y in y_range {
            for x in x_range.clone() {
                let ds = (x as f64 + 0.5) * texel_size - self.centre.0;
                let dt = (y as f64 + 0.5) * texel_size - self.centre.1;
                let local_x = (cos * ds + sin * dt) / self.radius;
                let local_y = (-sin * ds + cos * dt) / self.radius;
                if let Some(colour) = self.colour_at(local_x, local_y) {
                    level.texels[y as usize * level.width + x as usize] = colour;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn style() -> TextureStyle {
        TextureStyle {
            texel_size: 0.01,
            shapes_per_m2: 40.0,
            shape_size: (0.03, 0.3),
        }
    }

    #[test]
    fn mip_pyramid_ends_at_one_texel_and_preserves_the_mean() {
        let mut rng = SplitMix64::stream(3, 0);
        let texture = Texture::procedural(1.0, 0.6, style(), &mut rng);
        let top = texture.levels.last().expect("at least one level");
        assert_eq!((top.width, top.height), (1, 1));
        let base = &texture.levels[0];
        assert_eq!((base.width, base.height), (100, 60));
        let level1 = &texture.levels[1];
        let mean = |l: &MipLevel| {
            l.texels.iter().map(|t| t[1] as f64).sum::<f64>() / l.texels.len() as f64
        };
        assert!((mean(base) - mean(level1)).abs() < 1e-3);
    }

    #[test]
    fn sampling_at_texel_centres_returns_the_texel_and_minification_smooths() {
        let mut rng = SplitMix64::stream(4, 0);
        let texture = Texture::procedural(1.0, 1.0, style(), &mut rng);
        let texel = texture.levels[0].texels[10 * 100 + 20];
        let sampled = texture.sample(0.205, 0.105, 0.001);
        assert_eq!(sampled, texel);
        // A large footprint gives nearly the image mean: neighbouring samples barely differ.
        let a = texture.sample(0.3, 0.3, 0.5);
        let b = texture.sample(0.31, 0.3, 0.5);
        assert!((a[0] - b[0]).abs() < 0.05);
    }
}
