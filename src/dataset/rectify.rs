//! Stereo rectification of raw (distorted, unaligned) camera pairs, as ORB-SLAM2's
//! `stereo_euroc` does it with OpenCV: Bouguet's method of `cv::stereoRectify`
//! ([`stereo_rectify`], flag `CALIB_ZERO_DISPARITY`), the per-pixel maps of
//! `cv::initUndistortRectifyMap` ([`RectificationMap`], radial-tangential distortion) and
//! `cv::remap(..., INTER_LINEAR, BORDER_CONSTANT 0)` ([`RectificationMap::remap`]).
//!
//! Two bilinear interpolations are offered ([`Interpolation`]):
//! - [`Interpolation::FixedPoint`] (default): OpenCV's 8-bit path of every version with
//!   `CV_16SC2` maps and of OpenCV ≤ 4.10 with float maps (the OpenCV ORB-SLAM2 ran with):
//!   map coordinates rounded to 1/32 pixel (`INTER_TAB_SIZE = 32`), integer weights scaled to
//!   `2^15` (`INTER_REMAP_COEF_BITS`), result `(Σ w·p + 2^14) >> 15`. Equal to OpenCV 5.1's
//!   `CV_16SC2` remap on every pixel of a EuRoC image.
//! - [`Interpolation::Float`]: the floating-point weights OpenCV ≥ 4.11 uses with float maps.
//!
//! The maps are computed once per sequence (≈ 15 ms for 752×480 in release builds); a remap
//! then costs about a millisecond.

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Rotation3, Vector2, Vector3};

use crate::geometry::{PinholeCamera, RadTan};

use super::frames::GreyImage;

/// What can go wrong while rectifying.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RectifyError {
    /// The two cameras coincide (zero baseline): no rectification exists.
    #[error("the two cameras have a zero baseline")]
    ZeroBaseline,
    /// A matrix that must be invertible is singular.
    #[error("{what} is singular")]
    Singular {
        /// Which matrix.
        what: &'static str,
    },
    /// A value is not finite or out of range.
    #[error("{what}: {message}")]
    BadValue {
        /// Which value.
        what: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// An image does not have the size the rectification was computed for.
    #[error("image is {found_width}x{found_height}, the rectification is for {width}x{height}")]
    SizeMismatch {
        /// Expected width.
        width: u32,
        /// Expected height.
        height: u32,
        /// Width of the image given.
        found_width: u32,
        /// Height of the image given.
        found_height: u32,
    },
}

/// One raw camera of a stereo pair: intrinsics and radial-tangential distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawCamera {
    /// Intrinsics (fx, fy, cx, cy) of the raw image.
    pub pinhole: PinholeCamera,
    /// Distortion `[k1, k2, p1, p2, k3]` of the raw image.
    pub distortion: RadTan,
}

/// A calibrated, unrectified stereo pair (the input of [`stereo_rectify`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RawStereoPair {
    /// The left camera.
    pub left: RawCamera,
    /// The right camera.
    pub right: RawCamera,
    /// Image width (both cameras), pixels.
    pub width: u32,
    /// Image height (both cameras), pixels.
    pub height: u32,
    /// `R` of `x_right = R x_left + t` (OpenCV's `R` argument).
    pub right_from_left_rotation: Matrix3<f64>,
    /// `t` of `x_right = R x_left + t`, metres (OpenCV's `T` argument).
    pub right_from_left_translation: Vector3<f64>,
}

/// One camera of a rectified pair: ORB-SLAM2's `K`, `D`, `R`, `P` settings matrices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RectifiedCamera {
    /// The raw camera matrix `K`.
    pub camera_matrix: Matrix3<f64>,
    /// The raw distortion `D`.
    pub distortion: RadTan,
    /// The rectifying rotation `R` (raw camera frame → rectified frame).
    pub rotation: Matrix3<f64>,
    /// The rectified projection `P` (3×4).
    pub projection: Matrix3x4<f64>,
}

impl RectifiedCamera {
    /// The raw camera matrix as a pinhole (skew ignored, as `initUndistortRectifyMap` does).
    pub fn raw_pinhole(&self) -> PinholeCamera {
        let k = &self.camera_matrix;
        PinholeCamera::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)])
    }

    /// The rectified pinhole (`P[0,0]`, `P[1,1]`, `P[0,2]`, `P[1,2]`).
    pub fn rectified_pinhole(&self) -> PinholeCamera {
        let p = &self.projection;
        PinholeCamera::new(p[(0, 0)], p[(1, 1)], p[(0, 2)], p[(1, 2)])
    }
}

/// A rectified stereo pair: everything `cv::stereoRectify` returns (Q via
/// [`StereoRectification::disparity_to_depth`]) plus the image size.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoRectification {
    /// The left camera (`LEFT.K|D|R|P`).
    pub left: RectifiedCamera,
    /// The right camera (`RIGHT.K|D|R|P`).
    pub right: RectifiedCamera,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl StereoRectification {
    /// The pinhole of the rectified left image (from `P1`, no distortion).
    pub fn rectified_pinhole(&self) -> PinholeCamera {
        self.left.rectified_pinhole()
    }

    /// Baseline times focal length, `bf = −P2[0,3]` (ORB-SLAM2's `Camera.bf`).
    pub fn bf(&self) -> f64 {
        -self.right.projection[(0, 3)]
    }

    /// OpenCV's disparity-to-depth matrix `Q` for a horizontal pair, from `P1` and `P2`:
    /// `[1 0 0 −cx1; 0 1 0 −cy1; 0 0 0 f; 0 0 −1/Tx (cx1 − cx2)/Tx]` with `Tx = P2[0,3] / f`.
    pub fn disparity_to_depth(&self) -> Matrix4<f64> {
        let p1 = &self.left.projection;
        let p2 = &self.right.projection;
        let focal = p1[(0, 0)];
        let tx = p2[(0, 3)] / p2[(0, 0)];
        let (cx1, cy1, cx2) = (p1[(0, 2)], p1[(1, 2)], p2[(0, 2)]);
        Matrix4::new(
            1.0,
            0.0,
            0.0,
            -cx1,
            0.0,
            1.0,
            0.0,
            -cy1,
            0.0,
            0.0,
            0.0,
            focal,
            0.0,
            0.0,
            -1.0 / tx,
            (cx1 - cx2) / tx,
        )
    }

    /// Checks that the matrices can build maps (finite, invertible `P·R`, positive focal,
    /// non-zero `bf`).
    pub fn validate(&self) -> Result<(), RectifyError> {
        for (camera, name) in [(&self.left, "left"), (&self.right, "right")] {
            let all_finite = camera.camera_matrix.iter().all(|v| v.is_finite())
                && camera.rotation.iter().all(|v| v.is_finite())
                && camera.projection.iter().all(|v| v.is_finite());
            if !all_finite {
                return Err(RectifyError::BadValue {
                    what: if name == "left" { "LEFT" } else { "RIGHT" },
                    message: "matrices must be finite".to_string(),
                });
            }
            if camera.camera_matrix[(0, 0)] <= 0.0 || camera.camera_matrix[(1, 1)] <= 0.0 {
                return Err(RectifyError::BadValue {
                    what: if name == "left" { "LEFT.K" } else { "RIGHT.K" },
                    message: "focal lengths must be > 0".to_string(),
                });
            }
            if camera.projection[(0, 0)] <= 0.0 || camera.projection[(1, 1)] <= 0.0 {
                return Err(RectifyError::BadValue {
                    what: if name == "left" { "LEFT.P" } else { "RIGHT.P" },
                    message: "focal lengths must be > 0".to_string(),
                });
            }
        }
        if self.bf() == 0.0 {
            return Err(RectifyError::ZeroBaseline);
        }
        if self.width == 0 || self.height == 0 {
            return Err(RectifyError::BadValue {
                what: "image size",
                message: format!("{}x{} is empty", self.width, self.height),
            });
        }
        Ok(())
    }

    /// Computes both per-pixel maps (`cv::initUndistortRectifyMap` with `P[:, 0..3]`).
    pub fn maps(&self, interpolation: Interpolation) -> Result<StereoRectifier, RectifyError> {
        self.validate()?;
        Ok(StereoRectifier {
            left: RectificationMap::new(&self.left, self.width, self.height, interpolation)?,
            right: RectificationMap::new(&self.right, self.width, self.height, interpolation)?,
        })
    }
}

/// The rotation vector of a rotation matrix (OpenCV's `Rodrigues`; the matrix is first
/// projected onto SO(3)).
fn rotation_vector(matrix: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix(matrix).scaled_axis()
}

/// The rotation matrix of a rotation vector (OpenCV's `Rodrigues`).
fn rotation_matrix(vector: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*vector).into_inner()
}

/// `cv::undistortPoints(p, K, D, R, P)` for one pixel: 5 fixed-point iterations in normalised
/// coordinates, then `P[:, 0..3] · R` applied homogeneously (`new_camera` `None`: normalised
/// output with `R = I`).
fn undistort_point(
    camera: &RawCamera,
    pixel: Vector2<f64>,
    rectify: Option<(&Matrix3<f64>, &Matrix3<f64>)>,
) -> Vector2<f64> {
    let normalized = camera
        .distortion
        .undistort_normalized(&camera.pinhole.normalize(&pixel));
    match rectify {
        None => normalized,
        Some((rotation, new_camera)) => {
            let mapped = new_camera * rotation * Vector3::new(normalized.x, normalized.y, 1.0);
            Vector2::new(mapped.x / mapped.z, mapped.y / mapped.z)
        }
    }
}

/// Inscribed and circumscribed rectangles (x0, y0, x1, y1) of the undistorted, rectified
/// image border (OpenCV's `getUndistortRectangles`, a 9×9 grid of points).
fn undistort_rectangles(
    camera: &RawCamera,
    rotation: &Matrix3<f64>,
    new_camera: &Matrix3<f64>,
    width: u32,
    height: u32,
) -> ([f64; 4], [f64; 4]) {
    const GRID: usize = 9;
    let (mut ix0, mut ix1, mut iy0, mut iy1) = (
        -f64::from(f32::MAX),
        f64::from(f32::MAX),
        -f64::from(f32::MAX),
        f64::from(f32::MAX),
    );
    let (mut ox0, mut ox1, mut oy0, mut oy1) = (
        f64::from(f32::MAX),
        -f64::from(f32::MAX),
        f64::from(f32::MAX),
        -f64::from(f32::MAX),
    );
    for y in 0..GRID {
        for x in 0..GRID {
            let pixel = Vector2::new(
                x as f64 * f64::from(width - 1) / (GRID - 1) as f64,
                y as f64 * f64::from(height - 1) / (GRID - 1) as f64,
            );
            let p = undistort_point(camera, pixel, Some((rotation, new_camera)));
            ox0 = ox0.min(p.x);
            ox1 = ox1.max(p.x);
            oy0 = oy0.min(p.y);
            oy1 = oy1.max(p.y);
            if x == 0 {
                ix0 = ix0.max(p.x);
            }
            if x == GRID - 1 {
                ix1 = ix1.min(p.x);
            }
            if y == 0 {
                iy0 = iy0.max(p.y);
            }
            if y == GRID - 1 {
                iy1 = iy1.min(p.y);
            }
        }
    }
    ([ix0, iy0, ix1, iy1], [ox0, oy0, ox1, oy1])
}

/// Bouguet's stereo rectification exactly as `cv::stereoRectify(K1, D1, K2, D2, size, R, T,
/// R1, R2, P1, P2, Q, CALIB_ZERO_DISPARITY, alpha)` of OpenCV 4/5 (new image size = size):
/// each camera is rotated by half the relative rotation, then both so that the baseline is the
/// x (or y) axis; the common focal length is the mean fy (fx for a vertical pair), the common
/// principal point centres the undistorted corners; `alpha` ∈ [0, 1] scales between "only valid
/// pixels" (0) and "all source pixels" (1), a negative `alpha` keeps the unscaled focal length.
pub fn stereo_rectify(
    pair: &RawStereoPair,
    alpha: f64,
) -> Result<StereoRectification, RectifyError> {
    if pair.width < 2 || pair.height < 2 {
        return Err(RectifyError::BadValue {
            what: "image size",
            message: format!("{}x{} is too small", pair.width, pair.height),
        });
    }
    let all_finite = pair.right_from_left_rotation.iter().all(|v| v.is_finite())
        && pair
            .right_from_left_translation
            .iter()
            .all(|v| v.is_finite());
    if !all_finite {
        return Err(RectifyError::BadValue {
            what: "extrinsics",
            message: "must be finite".to_string(),
        });
    }
    if alpha.is_nan() {
        return Err(RectifyError::BadValue {
            what: "alpha",
            message: "must be a number".to_string(),
        });
    }
    let translation = pair.right_from_left_translation;
    let half_rotation = rotation_matrix(&(rotation_vector(&pair.right_from_left_rotation) * -0.5));
    let t = half_rotation * translation;
    let axis = if t.x.abs() > t.y.abs() { 0 } else { 1 };
    let along = t[axis];
    let norm = t.norm();
    if norm <= 0.0 {
        return Err(RectifyError::ZeroBaseline);
    }
    let mut unit = Vector3::zeros();
    unit[axis] = if along > 0.0 { 1.0 } else { -1.0 };
    let mut spin = t.cross(&unit);
    let spin_norm = spin.norm();
    if spin_norm > 0.0 {
        spin *= (along.abs() / norm).acos() / spin_norm;
    }
    let align = rotation_matrix(&spin);
    let rotation_left = align * half_rotation.transpose();
    let rotation_right = align * half_rotation;
    let t_rectified = rotation_right * translation;

    let other = axis ^ 1;
    let (left, right) = (&pair.left, &pair.right);
    let focal_of = |camera: &RawCamera| {
        if other == 0 {
            camera.pinhole.fx
        } else {
            camera.pinhole.fy
        }
    };
    let mut focal = (focal_of(left) + focal_of(right)) * 0.5;
    let (nx, ny) = (f64::from(pair.width), f64::from(pair.height));
    let mut centres = [Vector2::zeros(); 2];
    for (k, (camera, rotation)) in [(left, &rotation_left), (right, &rotation_right)]
        .into_iter()
        .enumerate()
    {
        // OpenCV works on `Point2f`/`Point3f` here: round to f32 where it stores.
        let mut sum = Vector2::zeros();
        for corner in 0..4 {
            let pixel = Vector2::new(
                f64::from(((corner % 2) as f64 * (nx - 1.0)) as f32),
                f64::from(((corner / 2) as f64 * (ny - 1.0)) as f32),
            );
            let normalized = undistort_point(camera, pixel, None);
            let point = Vector3::new(
                f64::from(normalized.x as f32),
                f64::from(normalized.y as f32),
                1.0,
            );
            let rotated = rotation * point;
            sum += Vector2::new(
                f64::from((focal * rotated.x / rotated.z) as f32),
                f64::from((focal * rotated.y / rotated.z) as f32),
            );
        }
        let mean = sum / 4.0;
        centres[k] = Vector2::new((nx - 1.0) / 2.0 - mean.x, (ny - 1.0) / 2.0 - mean.y);
    }
    // CALIB_ZERO_DISPARITY: one principal point for both.
    let centre = (centres[0] + centres[1]) * 0.5;
    let t_axis = t_rectified[axis];
    let projection = |focal: f64, offset: f64| {
        let mut p = Matrix3x4::zeros();
        p[(0, 0)] = focal;
        p[(1, 1)] = focal;
        p[(0, 2)] = centre.x;
        p[(1, 2)] = centre.y;
        p[(2, 2)] = 1.0;
        p[(axis, 3)] = offset;
        p
    };
    let p1 = projection(focal, 0.0);
    let p2 = projection(focal, t_axis * focal);
    let mut scale = 1.0;
    if alpha >= 0.0 {
        let alpha = alpha.min(1.0);
        let new_camera = |p: &Matrix3x4<f64>| p.fixed_view::<3, 3>(0, 0).into_owned();
        let (inner1, outer1) = undistort_rectangles(
            left,
            &rotation_left,
            &new_camera(&p1),
            pair.width,
            pair.height,
        );
        let (inner2, outer2) = undistort_rectangles(
            right,
            &rotation_right,
            &new_camera(&p2),
            pair.width,
            pair.height,
        );
        let (cx, cy) = (centre.x, centre.y);
        let ratios = |rect: &[f64; 4]| {
            [
                cx / (cx - rect[0]),
                cy / (cy - rect[1]),
                (nx - 1.0 - cx) / (rect[2] - cx),
                (ny - 1.0 - cy) / (rect[3] - cy),
            ]
        };
        let s0 = ratios(&inner1)
            .into_iter()
            .chain(ratios(&inner2))
            .fold(f64::NEG_INFINITY, f64::max);
        let s1 = ratios(&outer1)
            .into_iter()
            .chain(ratios(&outer2))
            .fold(f64::INFINITY, f64::min);
        scale = s0 * (1.0 - alpha) + s1 * alpha;
    }
    focal *= scale;
    if !focal.is_finite() || focal <= 0.0 {
        return Err(RectifyError::BadValue {
            what: "rectified focal length",
            message: format!("{focal} (degenerate calibration)"),
        });
    }
    let rectification = StereoRectification {
        left: RectifiedCamera {
            camera_matrix: left.pinhole.matrix(),
            distortion: left.distortion,
            rotation: rotation_left,
            projection: projection(focal, 0.0),
        },
        right: RectifiedCamera {
            camera_matrix: right.pinhole.matrix(),
            distortion: right.distortion,
            rotation: rotation_right,
            projection: projection(focal, t_axis * focal),
        },
        width: pair.width,
        height: pair.height,
    };
    Ok(rectification)
}

/// How [`RectificationMap::remap`] interpolates (both bilinear, border constant 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Interpolation {
    /// OpenCV's 8-bit fixed point: 1/32-pixel positions, 15-bit integer weights.
    #[default]
    FixedPoint,
    /// Floating-point weights (OpenCV ≥ 4.11 with float maps).
    Float,
}

/// Bilinear weight bits of OpenCV (`INTER_BITS`): positions are rounded to 1/32 pixel.
pub const INTER_BITS: u32 = 5;
/// Sub-pixel steps per pixel (`INTER_TAB_SIZE = 2^INTER_BITS`).
pub const INTER_TAB_SIZE: i32 = 1 << INTER_BITS;
/// Bits of the fixed-point weights (`INTER_REMAP_COEF_BITS`).
pub const INTER_REMAP_COEF_BITS: u32 = 15;

/// Where one destination pixel reads from, precomputed for the fixed-point remap.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FixedSample {
    /// Integer source column (`X >> 5`).
    x: i32,
    /// Integer source row (`Y >> 5`).
    y: i32,
    /// Sub-pixel column step 0..32.
    fx: i32,
    /// Sub-pixel row step 0..32.
    fy: i32,
}

impl FixedSample {
    /// As remap's float-map conversion: `X = saturate_cast<int>(m · 32)`, then `X >> 5` and
    /// `X & 31`.
    fn of(map_x: f32, map_y: f32) -> FixedSample {
        let big_x = round_to_i32(f64::from(map_x) * f64::from(INTER_TAB_SIZE));
        let big_y = round_to_i32(f64::from(map_y) * f64::from(INTER_TAB_SIZE));
        FixedSample {
            x: big_x >> INTER_BITS,
            y: big_y >> INTER_BITS,
            fx: big_x & (INTER_TAB_SIZE - 1),
            fy: big_y & (INTER_TAB_SIZE - 1),
        }
    }
}

/// OpenCV's bilinear fixed-point weights for sub-pixel steps `fx`, `fy` (0..32):
/// `w00 = (32−fx)(32−fy)·32` etc., summing to `2^15`.
fn fixed_weights(fx: i32, fy: i32) -> [i32; 4] {
    [
        (INTER_TAB_SIZE - fx) * (INTER_TAB_SIZE - fy) * INTER_TAB_SIZE,
        fx * (INTER_TAB_SIZE - fy) * INTER_TAB_SIZE,
        (INTER_TAB_SIZE - fx) * fy * INTER_TAB_SIZE,
        fx * fy * INTER_TAB_SIZE,
    ]
}

/// The per-pixel map of one camera (`cv::initUndistortRectifyMap`, `CV_32FC1` maps): for every
/// rectified pixel, the raw-image position it samples.
#[derive(Debug, Clone, PartialEq)]
pub struct RectificationMap {
    /// Image width (source and destination), pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Raw x of every rectified pixel, row-major (OpenCV's `map1`).
    pub map_x: Vec<f32>,
    /// Raw y of every rectified pixel (OpenCV's `map2`).
    pub map_y: Vec<f32>,
    interpolation: Interpolation,
    /// Fixed point: `y * width + x` of the top-left neighbour of every pixel.
    fixed_offsets: Vec<u32>,
    /// Fixed point: `fy * 32 + fx`, plus [`BORDER_FLAG`] when a neighbour is outside.
    fixed_codes: Vec<u16>,
}

/// Marks a pixel of [`RectificationMap`] whose four neighbours are not all inside the image.
const BORDER_FLAG: u16 = 1 << 15;

/// Rounds half to even like `cvRound` (`lrint`) and saturates to `i32`.
fn round_to_i32(value: f64) -> i32 {
    let rounded = value.round_ties_even();
    if rounded >= f64::from(i32::MAX) {
        i32::MAX
    } else if rounded <= f64::from(i32::MIN) {
        i32::MIN
    } else {
        // In range (checked above); NaN becomes 0 as with saturate_cast.
        rounded as i32
    }
}

impl RectificationMap {
    /// The map of `camera` (`initUndistortRectifyMap(K, D, R, P[:, 0..3], size, CV_32F)`).
    pub fn new(
        camera: &RectifiedCamera,
        width: u32,
        height: u32,
        interpolation: Interpolation,
    ) -> Result<RectificationMap, RectifyError> {
        let new_camera = camera.projection.fixed_view::<3, 3>(0, 0).into_owned();
        let inverse = (new_camera * camera.rotation)
            .try_inverse()
            .ok_or(RectifyError::Singular { what: "P·R" })?;
        let raw = camera.raw_pinhole();
        let RadTan { k1, k2, p1, p2, k3 } = camera.distortion;
        let count = width as usize * height as usize;
        let mut map_x = Vec::with_capacity(count);
        let mut map_y = Vec::with_capacity(count);
        let ir = inverse;
        for row in 0..height {
            let i = f64::from(row);
            let mut hx = i * ir[(0, 1)] + ir[(0, 2)];
            let mut hy = i * ir[(1, 1)] + ir[(1, 2)];
            let mut hw = i * ir[(2, 1)] + ir[(2, 2)];
            for _ in 0..width {
                let w = 1.0 / hw;
                let (x, y) = (hx * w, hy * w);
                let (x2, y2) = (x * x, y * y);
                let r2 = x2 + y2;
                let two_xy = 2.0 * x * y;
                let radial = 1.0 + ((k3 * r2 + k2) * r2 + k1) * r2;
                let u = raw.fx * (x * radial + p1 * two_xy + p2 * (r2 + 2.0 * x2)) + raw.cx;
                let v = raw.fy * (y * radial + p1 * (r2 + 2.0 * y2) + p2 * two_xy) + raw.cy;
                map_x.push(u as f32);
                map_y.push(v as f32);
                hx += ir[(0, 0)];
                hy += ir[(1, 0)];
                hw += ir[(2, 0)];
            }
        }
        Ok(RectificationMap::from_maps(
            width,
            height,
            map_x,
            map_y,
            interpolation,
        ))
    }

    /// A map from explicit per-pixel source positions (`map_x`, `map_y` of `width * height`).
    ///
    /// # Panics
    /// When the maps do not hold `width * height` values (a programming error).
    pub fn from_maps(
        width: u32,
        height: u32,
        map_x: Vec<f32>,
        map_y: Vec<f32>,
        interpolation: Interpolation,
    ) -> RectificationMap {
        let count = width as usize * height as usize;
        assert!(
            map_x.len() == count && map_y.len() == count,
            "RectificationMap::from_maps: maps must hold width * height values"
        );
        let mut fixed_offsets = Vec::with_capacity(count);
        let mut fixed_codes = Vec::with_capacity(count);
        for (&mx, &my) in map_x.iter().zip(&map_y) {
            let s = FixedSample::of(mx, my);
            let inside = s.x >= 0
                && s.y >= 0
                && i64::from(s.x) < i64::from(width) - 1
                && i64::from(s.y) < i64::from(height) - 1;
            // 0 <= fx, fy < 32: the code fits 10 bits.
            let code = (s.fy * INTER_TAB_SIZE + s.fx) as u16;
            if inside {
                // Inside the image: the offset is below width * height.
                fixed_offsets.push(s.y as u32 * width + s.x as u32);
                fixed_codes.push(code);
            } else {
                fixed_offsets.push(0);
                fixed_codes.push(code | BORDER_FLAG);
            }
        }
        RectificationMap {
            width,
            height,
            map_x,
            map_y,
            interpolation,
            fixed_offsets,
            fixed_codes,
        }
    }

    /// The interpolation [`RectificationMap::remap`] uses.
    pub fn interpolation(&self) -> Interpolation {
        self.interpolation
    }

    /// Remaps `source` (`cv::remap(source, dst, map_x, map_y, INTER_LINEAR, BORDER_CONSTANT, 0)`).
    /// The source must have the map's size.
    pub fn remap(&self, source: &GreyImage) -> Result<GreyImage, RectifyError> {
        if source.width != self.width
            || source.height != self.height
            || source.pixels.len() != self.width as usize * self.height as usize
        {
            return Err(RectifyError::SizeMismatch {
                width: self.width,
                height: self.height,
                found_width: source.width,
                found_height: source.height,
            });
        }
        let pixels = match self.interpolation {
            Interpolation::FixedPoint => self.remap_fixed(source),
            Interpolation::Float => self.remap_float(source),
        };
        Ok(GreyImage {
            width: self.width,
            height: self.height,
            pixels,
        })
    }

    fn remap_fixed(&self, source: &GreyImage) -> Vec<u8> {
        let (w, h) = (self.width as i32, self.height as i32);
        let stride = self.width as usize;
        let src = &source.pixels;
        let value = |x: i32, y: i32| -> i32 {
            if x >= 0 && y >= 0 && x < w && y < h {
                i32::from(src[y as usize * stride + x as usize])
            } else {
                0
            }
        };
        const ROUND: i32 = 1 << (INTER_REMAP_COEF_BITS - 1);
        let mut out = vec![0u8; self.fixed_codes.len()];
        let pixels = out
            .iter_mut()
            .zip(self.fixed_offsets.iter().zip(&self.fixed_codes))
            .enumerate();
        for (index, (target, (&offset, &code))) in pixels {
            let sum = if code & BORDER_FLAG == 0 {
                let code = i32::from(code);
                let [w00, w01, w10, w11] = fixed_weights(code & (INTER_TAB_SIZE - 1), code >> 5);
                let at = offset as usize;
                // In bounds: `offset` is a top-left neighbour inside the image (checked when
                // the map was built, for the size `remap` checked).
                i32::from(src[at]) * w00
                    + i32::from(src[at + 1]) * w01
                    + i32::from(src[at + stride]) * w10
                    + i32::from(src[at + stride + 1]) * w11
            } else {
                let s = FixedSample::of(self.map_x[index], self.map_y[index]);
                if s.x >= w || s.x + 1 < 0 || s.y >= h || s.y + 1 < 0 {
                    0
                } else {
                    let [w00, w01, w10, w11] = fixed_weights(s.fx, s.fy);
                    value(s.x, s.y) * w00
                        + value(s.x + 1, s.y) * w01
                        + value(s.x, s.y + 1) * w10
                        + value(s.x + 1, s.y + 1) * w11
                }
            };
            // 0 <= sum <= 255 · 2^15, so the shifted value fits a u8.
            *target = ((sum + ROUND) >> INTER_REMAP_COEF_BITS) as u8;
        }
        out
    }

    fn remap_float(&self, source: &GreyImage) -> Vec<u8> {
        let (w, h) = (self.width as i64, self.height as i64);
        let stride = self.width as usize;
        let src = &source.pixels;
        let value = |x: i64, y: i64| -> f64 {
            if x >= 0 && y >= 0 && x < w && y < h {
                f64::from(src[y as usize * stride + x as usize])
            } else {
                0.0
            }
        };
        self.map_x
            .iter()
            .zip(&self.map_y)
            .map(|(&mx, &my)| {
                let (mx, my) = (f64::from(mx), f64::from(my));
                if !mx.is_finite() || !my.is_finite() {
                    return 0;
                }
                let (x0, y0) = (mx.floor(), my.floor());
                let (ax, ay) = (mx - x0, my - y0);
                // Far outside: clamp so that the integer conversion below is exact.
                let (x0, y0) = (
                    x0.clamp(-2.0, w as f64 + 1.0),
                    y0.clamp(-2.0, h as f64 + 1.0),
                );
                let (x, y) = (x0 as i64, y0 as i64);
                let v = value(x, y) * (1.0 - ax) * (1.0 - ay)
                    + value(x + 1, y) * ax * (1.0 - ay)
                    + value(x, y + 1) * (1.0 - ax) * ay
                    + value(x + 1, y + 1) * ax * ay;
                // A convex combination of u8 values: within 0..=255.
                v.round_ties_even().clamp(0.0, 255.0) as u8
            })
            .collect()
    }
}

/// The two maps of a stereo pair, ready to rectify every frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoRectifier {
    /// The left camera's map.
    pub left: RectificationMap,
    /// The right camera's map.
    pub right: RectificationMap,
}

impl StereoRectifier {
    /// Rectifies a raw left/right pair.
    pub fn rectify_pair(
        &self,
        left: &GreyImage,
        right: &GreyImage,
    ) -> Result<(GreyImage, GreyImage), RectifyError> {
        Ok((self.left.remap(left)?, self.right.remap(right)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(width: u32, height: u32, f: impl Fn(u32, u32) -> u8) -> GreyImage {
        let mut pixels = Vec::new();
        for y in 0..height {
            for x in 0..width {
                pixels.push(f(x, y));
            }
        }
        GreyImage {
            width,
            height,
            pixels,
        }
    }

    fn constant_map(width: u32, height: u32, dx: f32, dy: f32) -> (Vec<f32>, Vec<f32>) {
        let mut map_x = Vec::new();
        let mut map_y = Vec::new();
        for y in 0..height {
            for x in 0..width {
                map_x.push(x as f32 + dx);
                map_y.push(y as f32 + dy);
            }
        }
        (map_x, map_y)
    }

    #[test]
    fn identity_map_copies_the_image() {
        let source = image(7, 5, |x, y| (x * 30 + y * 7) as u8);
        for interpolation in [Interpolation::FixedPoint, Interpolation::Float] {
            let (mx, my) = constant_map(7, 5, 0.0, 0.0);
            let map = RectificationMap::from_maps(7, 5, mx, my, interpolation);
            assert_eq!(map.remap(&source).expect("same size"), source);
        }
    }

    #[test]
    fn fixed_point_quarter_pixel_shift_interpolates_a_ramp() {
        // Horizontal ramp 10 x: sampling at x + 0.25 gives 10 x + 2.5, fixed point rounds half
        // up: (10x·3/4 + 10(x+1)/4)·2^15 + 2^14 >> 15 = 10x + 3 (for x + 1 inside).
        let source = image(8, 4, |x, _| (10 * x) as u8);
        let (mx, my) = constant_map(8, 4, 0.25, 0.0);
        let map = RectificationMap::from_maps(8, 4, mx, my, Interpolation::FixedPoint);
        let out = map.remap(&source).expect("same size");
        for y in 0..4 {
            for x in 0..7 {
                assert_eq!(out.pixels[y * 8 + x], (10 * x + 3) as u8, "x {x} y {y}");
            }
            // The last column mixes in the constant-0 border: 70·3/4 = 52.5 → 53.
            assert_eq!(out.pixels[y * 8 + 7], 53);
        }
        let float = RectificationMap::from_maps(
            8,
            4,
            map.map_x.clone(),
            map.map_y.clone(),
            Interpolation::Float,
        );
        let out = float.remap(&source).expect("same size");
        // Float: 10x + 2.5 rounds half to even.
        assert_eq!(out.pixels[0], 2);
        assert_eq!(out.pixels[1], 12);
    }

    #[test]
    fn fixed_point_rounds_positions_to_one_32nd() {
        // 0.01 px rounds to 0/32: the source value itself; 0.02 px rounds to 1/32.
        let source = image(4, 2, |x, _| if x == 0 { 0 } else { 255 });
        let (mx, my) = constant_map(4, 2, 0.01, 0.0);
        let map = RectificationMap::from_maps(4, 2, mx, my, Interpolation::FixedPoint);
        assert_eq!(map.remap(&source).expect("same size").pixels[0], 0);
        let (mx, my) = constant_map(4, 2, 0.02, 0.0);
        let map = RectificationMap::from_maps(4, 2, mx, my, Interpolation::FixedPoint);
        // 255 · 1/32 = 7.97 → 8.
        assert_eq!(map.remap(&source).expect("same size").pixels[0], 8);
    }

    #[test]
    fn outside_samples_are_black_and_half_outside_blend_with_black() {
        let source = image(4, 4, |_, _| 200);
        let (mx, my) = constant_map(4, 4, -0.5, 0.0);
        let map = RectificationMap::from_maps(4, 4, mx, my, Interpolation::FixedPoint);
        let out = map.remap(&source).expect("same size");
        assert_eq!(out.pixels[0], 100);
        assert_eq!(out.pixels[1], 200);
        let (mx, my) = constant_map(4, 4, 10.0, -7.0);
        let map = RectificationMap::from_maps(4, 4, mx, my, Interpolation::FixedPoint);
        assert!(map
            .remap(&source)
            .expect("same size")
            .pixels
            .iter()
            .all(|&p| p == 0));
    }

    #[test]
    fn size_mismatch_is_an_error() {
        let (mx, my) = constant_map(4, 4, 0.0, 0.0);
        let map = RectificationMap::from_maps(4, 4, mx, my, Interpolation::FixedPoint);
        let err = map.remap(&image(5, 4, |_, _| 0)).expect_err("wrong size");
        assert!(matches!(
            err,
            RectifyError::SizeMismatch { found_width: 5, .. }
        ));
    }

    fn ideal_pair(rotation: Matrix3<f64>, translation: Vector3<f64>) -> RawStereoPair {
        let camera = RawCamera {
            pinhole: PinholeCamera::new(400.0, 400.0, 319.5, 239.5),
            distortion: RadTan::default(),
        };
        RawStereoPair {
            left: camera,
            right: camera,
            width: 640,
            height: 480,
            right_from_left_rotation: rotation,
            right_from_left_translation: translation,
        }
    }

    #[test]
    fn an_already_rectified_pair_stays_as_it_is() {
        let pair = ideal_pair(Matrix3::identity(), Vector3::new(-0.1, 0.0, 0.0));
        let rectified = stereo_rectify(&pair, 0.0).expect("valid pair");
        assert!((rectified.left.rotation - Matrix3::identity()).norm() < 1e-12);
        assert!((rectified.right.rotation - Matrix3::identity()).norm() < 1e-12);
        let pinhole = rectified.rectified_pinhole();
        assert!((pinhole.fx - 400.0).abs() < 1e-3, "{pinhole:?}");
        assert!((pinhole.cx - 319.5).abs() < 1e-3 && (pinhole.cy - 239.5).abs() < 1e-3);
        assert!((rectified.bf() - 40.0).abs() < 1e-3);
    }

    #[test]
    fn rectified_rays_of_a_rotated_pair_share_rows() {
        let rotation = Rotation3::from_euler_angles(0.02, -0.03, 0.01).into_inner();
        let pair = ideal_pair(rotation, Vector3::new(-0.11, 0.004, 0.002));
        let rectified = stereo_rectify(&pair, 0.0).expect("valid pair");
        // A world point in left-camera coordinates, seen by both rectified cameras.
        for point in [
            Vector3::new(0.3, -0.2, 2.0),
            Vector3::new(-1.0, 0.5, 5.0),
            Vector3::new(0.0, 0.0, 1.0),
        ] {
            let in_right = rotation * point + pair.right_from_left_translation;
            let left = rectified.left.projection * (rectified.left.rotation * point).push(1.0);
            // The rectified right image: P2's intrinsics on the right camera's rotated ray.
            let right = rectified.right.projection.fixed_view::<3, 3>(0, 0)
                * (rectified.right.rotation * in_right);
            let (vl, vr) = (left.y / left.z, right.y / right.z);
            assert!((vl - vr).abs() < 1e-9, "rows {vl} {vr}");
            let disparity = left.x / left.z - right.x / right.z;
            let depth = rectified.bf() / disparity;
            let rectified_depth = (rectified.left.rotation * point).z;
            assert!(
                (depth - rectified_depth).abs() < 1e-9,
                "{depth} {rectified_depth}"
            );
        }
    }

    #[test]
    fn coincident_cameras_are_rejected() {
        let pair = ideal_pair(Matrix3::identity(), Vector3::zeros());
        assert_eq!(stereo_rectify(&pair, 0.0), Err(RectifyError::ZeroBaseline));
    }

    #[test]
    fn disparity_to_depth_inverts_the_projections() {
        let pair = ideal_pair(Matrix3::identity(), Vector3::new(-0.1, 0.0, 0.0));
        let rectified = stereo_rectify(&pair, 0.0).expect("valid pair");
        let q = rectified.disparity_to_depth();
        let p = rectified.rectified_pinhole();
        let (u, v, depth) = (100.0, 50.0, 4.0);
        let disparity = rectified.bf() / depth;
        let h = q * nalgebra::Vector4::new(u, v, disparity, 1.0);
        let point = Vector3::new(h.x / h.w, h.y / h.w, h.z / h.w);
        assert!((point - p.unproject(u, v, depth)).norm() < 1e-9, "{point}");
    }
}
