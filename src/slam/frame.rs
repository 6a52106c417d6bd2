//! ORB-SLAM2's `Frame`: the observation data of one image (or stereo pair / RGB-D pair) that
//! tracking works on — keypoints (raw and undistorted), descriptors, per-keypoint right
//! coordinate and depth, the 64 × 48 feature grid over the undistorted image bounds, the scale
//! pyramid, the optional bag-of-words vectors and the camera pose `T_cw` once estimated.
//!
//! What follows ORB-SLAM2's `Frame.cc`:
//! - undistortion with `cv::undistortPoints(K, D, P = K)` ([`RadTan::undistort_point`]) when the
//!   distortion is non-zero, and `ComputeImageBounds` from the four undistorted image corners;
//! - `ComputeStereoFromRGBD`: depth read at the *raw* keypoint pixel (coordinates truncated),
//!   `u_R = u_undistorted − bf / d` for `d > 0`;
//! - `ComputeStereoMatches`: right keypoints indexed by rows `±2·scale` of their level; for each
//!   left keypoint the best Hamming match among right keypoints of the levels `l − 1 ..= l + 1`
//!   with `u_R ∈ [u_L − fx, u_L]` (`maxD = bf / minZ`, `minZ = baseline`), kept when the distance
//!   is below `(TH_HIGH + TH_LOW) / 2 = 75`; then an 11 × 11 SAD window (intensities minus the
//!   centre pixel) on the keypoint's level slid over ±5 px, rejected when the best shift is at
//!   the ends, a parabola fit through the three SAD values around the best, rejected when
//!   `|Δ| > 1`; disparity in `[0, maxD)` (0 → 0.01); finally matches whose SAD distance is at
//!   least `1.5 · 1.4 · median` are dropped.
//! - `UnprojectStereo`, `isInFrustum` (with the map point's distances and normal passed as plain
//!   arguments, the 0.8 / 1.2 invariance factors and `PredictScale`) and `ComputeBoW`
//!   (the direct index at ORB-SLAM2's depth,
//!   [`crate::features::vocabulary::ORB_SLAM2_DIRECT_INDEX_DEPTH`]: 4 levels up with ORBvoc.txt).
//!
//! Deliberate differences from ORB-SLAM2, where it has undefined behaviour or a bound bug: rows
//! of the stereo row table are clamped to the image; the SAD windows are bounds-checked on both
//! sides (ORB-SLAM2 checks `scaleduR0 + L − w < 0`, i.e. the wrong side, and lets OpenCV assert);
//! an empty match list skips the median filter; points at depth `≤ 0` are outside the frustum.

use nalgebra::Vector3;
use thiserror::Error;

use crate::dataset::settings::Settings;
use crate::features::matcher::{TH_HIGH, TH_LOW};
use crate::features::pyramid::ImageBuffer;
use crate::features::vocabulary::{BowVector, FeatureVector, Vocabulary};
use crate::features::{
    hamming_distance, Descriptor, FeatureGrid, GridBounds, ImageView, KeyPoint, OrbError,
    OrbExtractor,
};
use crate::geometry::{PinholeCamera, RadTan, SE3};

/// Half side of the stereo SAD window (ORB-SLAM2's `w`): the window is 11 × 11 pixels.
pub const STEREO_SAD_HALF_WINDOW: i32 = 5;
/// Half range of the SAD slide in pixels at the keypoint's level (ORB-SLAM2's `L`).
pub const STEREO_SAD_SLIDE: i32 = 5;
/// Largest Hamming distance of a stereo descriptor match (`(TH_HIGH + TH_LOW) / 2`).
pub const STEREO_ORB_DISTANCE: u32 = (TH_HIGH + TH_LOW) / 2;
/// ORB-SLAM2's `isInFrustum` viewing-angle limit used by tracking (cos 60°).
pub const TRACKING_VIEW_COS_LIMIT: f64 = 0.5;

/// Errors building a frame.
#[derive(Debug, Error, PartialEq)]
pub enum FrameError {
    /// Two images of one frame differ in size.
    #[error("{what} is {found_width}×{found_height} but the left image is {width}×{height}")]
    SizeMismatch {
        /// Which image (`right image`, `depth map`).
        what: &'static str,
        /// Left image width.
        width: usize,
        /// Left image height.
        height: usize,
        /// The other image's width.
        found_width: usize,
        /// The other image's height.
        found_height: usize,
    },
    /// A depth map has the wrong number of values.
    #[error("depth map has {found} values but the image has {expected} pixels")]
    DepthLength {
        /// `width · height` of the grey image.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// A camera parameter the constructor needs is missing or out of range.
    #[error("camera parameter `{field}`: {reason}")]
    InvalidCamera {
        /// The settings key (`Camera.bf`, `DepthMapFactor`, ...).
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The left and right extractors do not build the same pyramid.
    #[error("left and right ORB extractors differ in levels or scale factor")]
    MismatchedExtractors,
    /// Feature extraction failed (malformed image or parameters).
    #[error(transparent)]
    Orb(#[from] OrbError),
}

/// The camera model a frame needs (ORB-SLAM2's `K`, `DistCoef`, `bf` and `ThDepth`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameCamera {
    /// Intrinsics of the (left) camera.
    pub pinhole: PinholeCamera,
    /// Radial-tangential distortion of the (left) camera (zero for rectified stereo).
    pub distortion: RadTan,
    /// Stereo baseline × fx (pixel·metres); 0 for monocular.
    pub bf: f64,
    /// `ThDepth` of the settings: the close/far threshold in baselines.
    pub th_depth_baselines: f64,
}

impl FrameCamera {
    /// A camera from its parts.
    pub fn new(
        pinhole: PinholeCamera,
        distortion: RadTan,
        bf: f64,
        th_depth_baselines: f64,
    ) -> Self {
        FrameCamera {
            pinhole,
            distortion,
            bf,
            th_depth_baselines,
        }
    }

    /// The camera of an ORB-SLAM2 settings file; `Camera.bf` and `ThDepth` default to 0 when
    /// absent (then only [`Frame::monocular`] accepts the camera).
    pub fn from_settings(settings: &Settings) -> Self {
        let calibration = &settings.calibration;
        FrameCamera {
            pinhole: calibration.pinhole(),
            distortion: calibration.distortion(),
            bf: calibration.bf.unwrap_or(0.0),
            th_depth_baselines: settings.th_depth.unwrap_or(0.0),
        }
    }

    /// Stereo baseline in metres (`bf / fx`, ORB-SLAM2's `mb`).
    pub fn baseline(&self) -> f64 {
        self.bf / self.pinhole.fx
    }

    /// The close/far depth threshold in metres (`bf · ThDepth / fx`, ORB-SLAM2's `mThDepth`).
    pub fn th_depth_metres(&self) -> f64 {
        self.bf * self.th_depth_baselines / self.pinhole.fx
    }

    fn require_stereo(&self) -> Result<(), FrameError> {
        if !(self.bf.is_finite() && self.bf > 0.0) {
            return Err(FrameError::InvalidCamera {
                field: "Camera.bf",
                reason: format!(
                    "must be a positive number for stereo and RGB-D, got {}",
                    self.bf
                ),
            });
        }
        Ok(())
    }
}

/// The scale pyramid of the extractor that produced a frame's keypoints.
#[derive(Clone, Debug, PartialEq)]
pub struct ScalePyramid {
    /// Scale factor between levels (`mfScaleFactor`).
    pub scale_factor: f32,
    /// `ln(scale_factor)` (`mfLogScaleFactor`).
    pub log_scale_factor: f32,
    /// `s^l` per level (`mvScaleFactors`).
    pub scale_factors: Vec<f32>,
    /// `1 / s^l` per level (`mvInvScaleFactors`).
    pub inv_scale_factors: Vec<f32>,
    /// `s^{2l}` per level (`mvLevelSigma2`).
    pub level_sigma2: Vec<f32>,
    /// `1 / s^{2l}` per level (`mvInvLevelSigma2`).
    pub inv_level_sigma2: Vec<f32>,
}

impl ScalePyramid {
    /// The pyramid of `extractor`.
    pub fn of_extractor(extractor: &OrbExtractor) -> Self {
        let scale_factor = extractor.params().scale_factor;
        ScalePyramid {
            scale_factor,
            log_scale_factor: scale_factor.ln(),
            scale_factors: extractor.scale_factors().to_vec(),
            inv_scale_factors: extractor.inv_scale_factors().to_vec(),
            level_sigma2: extractor.level_sigma2().to_vec(),
            inv_level_sigma2: extractor.inv_sigma2().to_vec(),
        }
    }

    /// Number of levels.
    pub fn levels(&self) -> usize {
        self.scale_factors.len()
    }

    /// ORB-SLAM2's `MapPoint::PredictScale`: `ceil(ln(max_distance / distance) / ln s)` clamped
    /// to `0 ..= levels − 1`.
    pub fn predict_level(&self, distance: f64, max_distance: f64) -> usize {
        let ratio = (max_distance / distance) as f32;
        let level = (ratio.ln() / self.log_scale_factor).ceil();
        let top = self.levels().saturating_sub(1);
        if level.is_nan() || level < 0.0 {
            0
        } else if level >= top as f32 {
            top
        } else {
            level as usize
        }
    }
}

/// A depth map for [`Frame::rgbd`], row-major with the grey image's size.
#[derive(Clone, Copy, Debug)]
pub enum DepthMap<'a> {
    /// Depths in metres (≤ 0 or NaN = none).
    Metres(&'a [f32]),
    /// Raw 16-bit depths (0 = none), `metres = raw / depth_map_factor` (ORB-SLAM2's
    /// `DepthMapFactor`, 5000 for TUM).
    Raw {
        /// The raw values.
        values: &'a [u16],
        /// Raw units per metre.
        depth_map_factor: f64,
    },
}

impl DepthMap<'_> {
    fn len(&self) -> usize {
        match self {
            DepthMap::Metres(values) => values.len(),
            DepthMap::Raw { values, .. } => values.len(),
        }
    }
}

/// Where a world point lands in a frame ([`Frame::project_in_frustum`]; the map point's
/// `mTrackProj*` fields in ORB-SLAM2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrustumProjection {
    /// Column in the undistorted image.
    pub u: f64,
    /// Row in the undistorted image.
    pub v: f64,
    /// Predicted right-image column `u − bf / z`.
    pub u_right: f64,
    /// Predicted pyramid level.
    pub predicted_level: usize,
    /// Cosine between the viewing ray and the point's mean normal.
    pub view_cos: f64,
}

/// One frame's observation data (ORB-SLAM2's `Frame`, without the map-point slots, which the
/// tracker keeps).
#[derive(Clone, Debug)]
pub struct Frame {
    id: u64,
    timestamp: f64,
    camera: FrameCamera,
    width: usize,
    height: usize,
    keypoints: Vec<KeyPoint>,
    undistorted: Vec<KeyPoint>,
    descriptors: Vec<Descriptor>,
    right_keypoints: Vec<KeyPoint>,
    right_descriptors: Vec<Descriptor>,
    u_right: Vec<f32>,
    depth: Vec<f32>,
    grid: FeatureGrid,
    scale: ScalePyramid,
    bow: Option<(BowVector, FeatureVector)>,
    pose_cw: Option<SE3>,
}

impl Frame {
    /// A monocular frame: ORB features of `grey`, undistorted, bucketed; no depth.
    pub fn monocular(
        id: u64,
        grey: ImageView<'_>,
        timestamp: f64,
        extractor: &mut OrbExtractor,
        camera: &FrameCamera,
    ) -> Result<Frame, FrameError> {
        let (keypoints, descriptors) = extractor.extract(grey)?;
        let n = keypoints.len();
        Ok(Frame::assemble(
            id,
            timestamp,
            camera,
            (grey.width(), grey.height()),
            (keypoints, descriptors),
            ScalePyramid::of_extractor(extractor),
            (vec![-1.0; n], vec![-1.0; n]),
            (Vec::new(), Vec::new()),
        ))
    }

    /// An RGB-D frame: as [`Frame::monocular`], plus ORB-SLAM2's `ComputeStereoFromRGBD` from
    /// `depth` (registered to `grey`).
    pub fn rgbd(
        id: u64,
        grey: ImageView<'_>,
        depth: DepthMap<'_>,
        timestamp: f64,
        extractor: &mut OrbExtractor,
        camera: &FrameCamera,
    ) -> Result<Frame, FrameError> {
        camera.require_stereo()?;
        let (width, height) = (grey.width(), grey.height());
        if depth.len() != width * height {
            return Err(FrameError::DepthLength {
                expected: width * height,
                found: depth.len(),
            });
        }
        if let DepthMap::Raw {
            depth_map_factor, ..
        } = depth
        {
            if !(depth_map_factor.is_finite() && depth_map_factor > 0.0) {
                return Err(FrameError::InvalidCamera {
                    field: "DepthMapFactor",
                    reason: format!("must be a positive number, got {depth_map_factor}"),
                });
            }
        }
        let mut frame = Frame::monocular(id, grey, timestamp, extractor, camera)?;
        frame.compute_stereo_from_rgbd(depth);
        Ok(frame)
    }

    /// A stereo frame from a rectified pair: ORB features of both images (extracted in
    /// parallel with `rayon::join`; each extractor is used by one image only, so the result
    /// does not depend on it), then ORB-SLAM2's `ComputeStereoMatches`.
    pub fn stereo(
        id: u64,
        left: ImageView<'_>,
        right: ImageView<'_>,
        timestamp: f64,
        left_extractor: &mut OrbExtractor,
        right_extractor: &mut OrbExtractor,
        camera: &FrameCamera,
    ) -> Result<Frame, FrameError> {
        camera.require_stereo()?;
        let (width, height) = (left.width(), left.height());
        if (right.width(), right.height()) != (width, height) {
            return Err(FrameError::SizeMismatch {
                what: "right image",
                width,
                height,
                found_width: right.width(),
                found_height: right.height(),
            });
        }
        if left_extractor.levels() != right_extractor.levels()
            || left_extractor.params().scale_factor != right_extractor.params().scale_factor
        {
            return Err(FrameError::MismatchedExtractors);
        }
        let (left_features, right_features) = rayon::join(
            || left_extractor.extract(left),
            || right_extractor.extract(right),
        );
        let (keypoints, descriptors) = left_features?;
        let (right_keypoints, right_descriptors) = right_features?;
        let n = keypoints.len();
        let mut frame = Frame::assemble(
            id,
            timestamp,
            camera,
            (width, height),
            (keypoints, descriptors),
            ScalePyramid::of_extractor(left_extractor),
            (vec![-1.0; n], vec![-1.0; n]),
            (right_keypoints, right_descriptors),
        );
        frame.compute_stereo_matches(left_extractor.pyramid(), right_extractor.pyramid());
        Ok(frame)
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        id: u64,
        timestamp: f64,
        camera: &FrameCamera,
        (width, height): (usize, usize),
        (keypoints, descriptors): (Vec<KeyPoint>, Vec<Descriptor>),
        scale: ScalePyramid,
        (u_right, depth): (Vec<f32>, Vec<f32>),
        (right_keypoints, right_descriptors): (Vec<KeyPoint>, Vec<Descriptor>),
    ) -> Frame {
        let undistorted = undistort_keypoints(camera, &keypoints);
        let bounds = image_bounds(camera, width, height);
        let grid = FeatureGrid::new(bounds, &undistorted);
        Frame {
            id,
            timestamp,
            camera: *camera,
            width,
            height,
            keypoints,
            undistorted,
            descriptors,
            right_keypoints,
            right_descriptors,
            u_right,
            depth,
            grid,
            scale,
            bow: None,
            pose_cw: None,
        }
    }

    fn compute_stereo_from_rgbd(&mut self, depth: DepthMap<'_>) {
        let bf = self.camera.bf as f32;
        for (i, kp) in self.keypoints.iter().enumerate() {
            // OpenCV's `at<float>(v, u)` with float arguments truncates them.
            let (col, row) = (kp.x as usize, kp.y as usize);
            if col >= self.width || row >= self.height {
                continue;
            }
            let index = row * self.width + col;
            let d = match depth {
                DepthMap::Metres(values) => values[index],
                DepthMap::Raw {
                    values,
                    depth_map_factor,
                } => f32::from(values[index]) * (1.0 / depth_map_factor) as f32,
            };
            if d > 0.0 {
                self.depth[i] = d;
                self.u_right[i] = self.undistorted[i].x - bf / d;
            }
        }
    }

    fn compute_stereo_matches(
        &mut self,
        left_pyramid: &[ImageBuffer],
        right_pyramid: &[ImageBuffer],
    ) {
        let rows = self.height;
        let mut row_table: Vec<Vec<usize>> = vec![Vec::new(); rows];
        for (ir, kp) in self.right_keypoints.iter().enumerate() {
            let r = 2.0 * self.scale.scale_factors[usize::from(kp.octave)];
            let max_row = (kp.y + r).ceil();
            let min_row = (kp.y - r).floor().max(0.0);
            if rows == 0 || max_row < 0.0 {
                continue;
            }
            let max_row = (max_row as usize).min(rows - 1);
            for row in &mut row_table[min_row as usize..=max_row] {
                row.push(ir);
            }
        }
        let bf = self.camera.bf as f32;
        let min_z = bf / self.camera.pinhole.fx as f32;
        let min_d = 0.0f32;
        let max_d = bf / min_z;
        let w = STEREO_SAD_HALF_WINDOW;
        let slide = STEREO_SAD_SLIDE;
        let mut distance_index: Vec<(i32, usize)> = Vec::with_capacity(self.keypoints.len());
        for (il, kp_l) in self.keypoints.iter().enumerate() {
            let level = usize::from(kp_l.octave);
            let (u_l, v_l) = (kp_l.x, kp_l.y);
            let Some(candidates) = row_table.get(v_l as usize) else {
                continue;
            };
            if candidates.is_empty() {
                continue;
            }
            let min_u = u_l - max_d;
            let max_u = u_l - min_d;
            if max_u < 0.0 {
                continue;
            }
            let mut best_distance = TH_HIGH;
            let mut best_right = 0usize;
            let descriptor_l = &self.descriptors[il];
            for &ir in candidates {
                let kp_r = &self.right_keypoints[ir];
                if i32::from(kp_r.octave) < i32::from(kp_l.octave) - 1
                    || i32::from(kp_r.octave) > i32::from(kp_l.octave) + 1
                {
                    continue;
                }
                if kp_r.x >= min_u && kp_r.x <= max_u {
                    let distance = hamming_distance(descriptor_l, &self.right_descriptors[ir]);
                    if distance < best_distance {
                        best_distance = distance;
                        best_right = ir;
                    }
                }
            }
            if best_distance >= STEREO_ORB_DISTANCE {
                continue;
            }
            let (Some(image_l), Some(image_r)) =
                (left_pyramid.get(level), right_pyramid.get(level))
            else {
                continue;
            };
            let u_r0 = self.right_keypoints[best_right].x;
            let inv_scale = self.scale.inv_scale_factors[level];
            let scaled_ul = (u_l * inv_scale).round() as i32;
            let scaled_vl = (v_l * inv_scale).round() as i32;
            let scaled_ur0 = (u_r0 * inv_scale).round() as i32;
            let rows_ok = scaled_vl - w >= 0
                && scaled_vl + w < image_l.height as i32
                && scaled_vl + w < image_r.height as i32;
            let left_ok = scaled_ul - w >= 0 && scaled_ul + w < image_l.width as i32;
            let right_ok =
                scaled_ur0 - slide - w >= 0 && scaled_ur0 + slide + w < image_r.width as i32;
            if !(rows_ok && left_ok && right_ok) {
                continue;
            }
            let mut sad = [0i32; (2 * STEREO_SAD_SLIDE + 1) as usize];
            let mut best_sad = i32::MAX;
            let mut best_shift = 0i32;
            for shift in -slide..=slide {
                let value = window_sad(
                    image_l,
                    (scaled_ul, scaled_vl),
                    image_r,
                    (scaled_ur0 + shift, scaled_vl),
                    w,
                );
                if value < best_sad {
                    best_sad = value;
                    best_shift = shift;
                }
                sad[(slide + shift) as usize] = value;
            }
            if best_shift == -slide || best_shift == slide {
                continue;
            }
            let centre = (slide + best_shift) as usize;
            let dist1 = sad[centre - 1] as f32;
            let dist2 = sad[centre] as f32;
            let dist3 = sad[centre + 1] as f32;
            let delta = (dist1 - dist3) / (2.0 * (dist1 + dist3 - 2.0 * dist2));
            if !(-1.0..=1.0).contains(&delta) {
                continue;
            }
            let mut best_ur =
                self.scale.scale_factors[level] * (scaled_ur0 as f32 + best_shift as f32 + delta);
            let mut disparity = u_l - best_ur;
            if disparity >= min_d && disparity < max_d {
                if disparity <= 0.0 {
                    disparity = 0.01;
                    best_ur = u_l - 0.01;
                }
                self.depth[il] = bf / disparity;
                self.u_right[il] = best_ur;
                distance_index.push((best_sad, il));
            }
        }
        if distance_index.is_empty() {
            return;
        }
        distance_index.sort_unstable();
        let median = distance_index[distance_index.len() / 2].0 as f32;
        let threshold = 1.5 * 1.4 * median;
        for &(distance, il) in distance_index.iter().rev() {
            if (distance as f32) < threshold {
                break;
            }
            self.u_right[il] = -1.0;
            self.depth[il] = -1.0;
        }
    }

    /// Computes the bag-of-words vector and the feature vector (direct index at ORB-SLAM2's
    /// depth, [`Vocabulary::direct_index_levels_up`]) once; later calls keep the first result.
    pub fn compute_bow(&mut self, vocabulary: &Vocabulary) {
        if self.bow.is_none() {
            self.bow =
                Some(vocabulary.transform(&self.descriptors, vocabulary.direct_index_levels_up()));
        }
    }

    /// The bag-of-words vector, once [`Frame::compute_bow`] ran.
    pub fn bow_vector(&self) -> Option<&BowVector> {
        self.bow.as_ref().map(|(bow, _)| bow)
    }

    /// The feature vector (vocabulary node → keypoint indices), once [`Frame::compute_bow`] ran.
    pub fn feature_vector(&self) -> Option<&FeatureVector> {
        self.bow.as_ref().map(|(_, features)| features)
    }

    /// The frame id given at construction.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Timestamp in seconds.
    pub fn timestamp(&self) -> f64 {
        self.timestamp
    }

    /// The camera model.
    pub fn camera(&self) -> &FrameCamera {
        &self.camera
    }

    /// Image size `(width, height)`.
    pub fn image_size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Number of keypoints (ORB-SLAM2's `N`).
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// True when no keypoint was found.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Keypoints as detected (`mvKeys`).
    pub fn keypoints(&self) -> &[KeyPoint] {
        &self.keypoints
    }

    /// Undistorted keypoints (`mvKeysUn`; equal to [`Frame::keypoints`] without distortion).
    pub fn undistorted_keypoints(&self) -> &[KeyPoint] {
        &self.undistorted
    }

    /// Descriptors, one per keypoint.
    pub fn descriptors(&self) -> &[Descriptor] {
        &self.descriptors
    }

    /// Right-image keypoints of a stereo frame (empty otherwise).
    pub fn right_keypoints(&self) -> &[KeyPoint] {
        &self.right_keypoints
    }

    /// Right-image descriptors of a stereo frame (empty otherwise).
    pub fn right_descriptors(&self) -> &[Descriptor] {
        &self.right_descriptors
    }

    /// Right-image column per keypoint, −1 when none (`mvuRight`).
    pub fn u_right(&self) -> &[f32] {
        &self.u_right
    }

    /// Depth in metres per keypoint, −1 when none (`mvDepth`).
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// `(depth, index)` of the keypoints with a positive depth, nearest first (ties by index):
    /// the order in which ORB-SLAM2 creates close points (`CreateNewKeyFrame`, `UpdateLastFrame`).
    pub fn keypoints_by_depth(&self) -> Vec<(f32, usize)> {
        let mut by_depth: Vec<(f32, usize)> = self
            .depth
            .iter()
            .enumerate()
            .filter(|(_, d)| **d > 0.0)
            .map(|(i, d)| (*d, i))
            .collect();
        by_depth.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        by_depth
    }

    /// Number of keypoints with a depth.
    pub fn depth_count(&self) -> usize {
        self.depth.iter().filter(|&&d| d > 0.0).count()
    }

    /// True when keypoint `i` has a depth below the close/far threshold (ORB-SLAM2's close
    /// points, `depth < mThDepth`).
    pub fn is_close(&self, i: usize) -> bool {
        self.depth
            .get(i)
            .is_some_and(|&d| d > 0.0 && f64::from(d) < self.camera.th_depth_metres())
    }

    /// The feature grid over the undistorted image bounds.
    pub fn grid(&self) -> &FeatureGrid {
        &self.grid
    }

    /// The undistorted image bounds (`mnMinX` … `mnMaxY`).
    pub fn bounds(&self) -> GridBounds {
        self.grid.bounds()
    }

    /// Indices of the undistorted keypoints in the `r`-window around `(x, y)` with octave in
    /// `min_level ..= max_level` ([`FeatureGrid::features_in_area`]).
    pub fn features_in_area(
        &self,
        x: f32,
        y: f32,
        r: f32,
        min_level: u8,
        max_level: Option<u8>,
    ) -> Vec<usize> {
        self.grid.features_in_area(x, y, r, min_level, max_level)
    }

    /// The scale pyramid.
    pub fn scale(&self) -> &ScalePyramid {
        &self.scale
    }

    /// The pose `T_cw` (world to camera), once set.
    pub fn pose(&self) -> Option<&SE3> {
        self.pose_cw.as_ref()
    }

    /// Sets the pose `T_cw`.
    pub fn set_pose(&mut self, pose_cw: SE3) {
        self.pose_cw = Some(pose_cw);
    }

    /// The camera centre in world coordinates (`mOw = −Rᵀ t`), once the pose is set.
    pub fn camera_center(&self) -> Option<Vector3<f64>> {
        self.pose_cw.as_ref().map(SE3::inverse_translation)
    }

    /// ORB-SLAM2's `UnprojectStereo`: the world point of keypoint `i` from its depth and
    /// undistorted position; `None` without depth, without pose or for an index out of range.
    pub fn unproject_stereo(&self, i: usize) -> Option<Vector3<f64>> {
        let z = f64::from(*self.depth.get(i)?);
        if z <= 0.0 {
            return None;
        }
        let pose = self.pose_cw.as_ref()?;
        let kp = &self.undistorted[i];
        let camera_point = self
            .camera
            .pinhole
            .unproject(f64::from(kp.x), f64::from(kp.y), z);
        Some(pose.inverse().transform_point(&camera_point))
    }

    /// ORB-SLAM2's `isInFrustum` with the map point's data as plain arguments: `world` point,
    /// its `min_distance` / `max_distance` (`mfMinDistance` / `mfMaxDistance`; the accepted
    /// range is `[0.8 · min, 1.2 · max]` as `Get*DistanceInvariance`), its mean viewing
    /// `normal` (unit) and the cosine limit (tracking uses [`TRACKING_VIEW_COS_LIMIT`]).
    /// `None` when the pose is unset, the point is not in front of the camera, projects outside
    /// the undistorted bounds, is out of the distance range or seen at too oblique an angle.
    pub fn project_in_frustum(
        &self,
        world: &Vector3<f64>,
        min_distance: f64,
        max_distance: f64,
        normal: &Vector3<f64>,
        view_cos_limit: f64,
    ) -> Option<FrustumProjection> {
        let pose = self.pose_cw.as_ref()?;
        let pc = pose.transform_point(world);
        if pc.z <= 0.0 {
            return None;
        }
        let inv_z = 1.0 / pc.z;
        let pinhole = &self.camera.pinhole;
        let u = pinhole.fx * pc.x * inv_z + pinhole.cx;
        let v = pinhole.fy * pc.y * inv_z + pinhole.cy;
        let bounds = self.bounds();
        if u < f64::from(bounds.min_x) || u > f64::from(bounds.max_x) {
            return None;
        }
        if v < f64::from(bounds.min_y) || v > f64::from(bounds.max_y) {
            return None;
        }
        let offset = world - pose.inverse_translation();
        let distance = offset.norm();
        if distance < 0.8 * min_distance || distance > 1.2 * max_distance {
            return None;
        }
        let view_cos = offset.dot(normal) / distance;
        if view_cos < view_cos_limit {
            return None;
        }
        Some(FrustumProjection {
            u,
            v,
            u_right: u - self.camera.bf * inv_z,
            predicted_level: self.scale.predict_level(distance, max_distance),
            view_cos,
        })
    }
}

/// SAD of the `(2w + 1)²` windows centred at `left_centre` / `right_centre`, each with its
/// centre intensity subtracted (ORB-SLAM2's `IL − IL(w, w)` normalisation). Callers keep the
/// windows inside the images.
fn window_sad(
    left: &ImageBuffer,
    (lx, ly): (i32, i32),
    right: &ImageBuffer,
    (rx, ry): (i32, i32),
    w: i32,
) -> i32 {
    let at = |image: &ImageBuffer, x: i32, y: i32| {
        i32::from(image.pixels[y as usize * image.width + x as usize])
    };
    let centre_l = at(left, lx, ly);
    let centre_r = at(right, rx, ry);
    let mut sum = 0;
    for dy in -w..=w {
        for dx in -w..=w {
            let a = at(left, lx + dx, ly + dy) - centre_l;
            let b = at(right, rx + dx, ry + dy) - centre_r;
            sum += (a - b).abs();
        }
    }
    sum
}

/// ORB-SLAM2's `UndistortKeyPoints`: the keypoints with undistorted positions (other fields
/// kept); a copy when the distortion is zero.
pub fn undistort_keypoints(camera: &FrameCamera, keypoints: &[KeyPoint]) -> Vec<KeyPoint> {
    if camera.distortion.is_zero() {
        return keypoints.to_vec();
    }
    keypoints
        .iter()
        .map(|kp| {
            let pixel = nalgebra::Vector2::new(f64::from(kp.x), f64::from(kp.y));
            let undistorted = camera.distortion.undistort_point(&camera.pinhole, &pixel);
            KeyPoint {
                x: undistorted.x as f32,
                y: undistorted.y as f32,
                ..*kp
            }
        })
        .collect()
}

/// ORB-SLAM2's `ComputeImageBounds`: `[0, width] × [0, height]` without distortion, else the
/// bounds of the four undistorted corners `(0, 0)`, `(width, 0)`, `(0, height)`, `(width, height)`.
pub fn image_bounds(camera: &FrameCamera, width: usize, height: usize) -> GridBounds {
    if camera.distortion.is_zero() {
        return GridBounds::of_image(width, height);
    }
    let (w, h) = (width as f64, height as f64);
    let corner = |x: f64, y: f64| {
        let p = camera
            .distortion
            .undistort_point(&camera.pinhole, &nalgebra::Vector2::new(x, y));
        (p.x as f32, p.y as f32)
    };
    GridBounds::from_undistorted_corners([
        corner(0.0, 0.0),
        corner(w, 0.0),
        corner(0.0, h),
        corner(w, h),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::OrbParams;
    use approx::assert_relative_eq;

    fn camera() -> FrameCamera {
        FrameCamera::new(
            PinholeCamera::new(500.0, 500.0, 320.0, 240.0),
            RadTan::new(0.0, 0.0, 0.0, 0.0, 0.0),
            40.0,
            35.0,
        )
    }

    fn textured_image(width: usize, height: usize, shift: usize) -> Vec<u8> {
        let mut state = 12345u32;
        let mut noise = vec![0u8; (width + 64) * height];
        for p in &mut noise {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            *p = (state >> 24) as u8;
        }
        // Blocky texture so FAST finds corners; the right image is the left shifted by `shift`.
        let mut image = vec![0u8; width * height];
        for y in 0..height {
            for x in 0..width {
                let sx = (x + shift) / 4;
                image[y * width + x] = noise[(y / 4) * (width + 64) + sx];
            }
        }
        image
    }

    #[test]
    fn depth_threshold_and_baseline_follow_orb_slam2() {
        let camera = camera();
        assert_relative_eq!(camera.baseline(), 0.08);
        assert_relative_eq!(camera.th_depth_metres(), 40.0 * 35.0 / 500.0);
    }

    #[test]
    fn camera_from_the_tum1_preset() {
        let settings = Settings::preset("TUM1").expect("embedded preset");
        let camera = FrameCamera::from_settings(&settings);
        assert_eq!(camera.pinhole, settings.calibration.pinhole());
        assert!(!camera.distortion.is_zero());
        assert_eq!(camera.bf, 40.0);
        assert_relative_eq!(
            camera.th_depth_metres(),
            40.0 * 40.0 / settings.calibration.fx
        );
    }

    #[test]
    fn predicted_level_is_clamped_and_grows_as_points_get_closer() {
        let extractor = OrbExtractor::new(OrbParams::default()).expect("default params");
        let scale = ScalePyramid::of_extractor(&extractor);
        assert_eq!(scale.predict_level(10.0, 10.0), 0);
        assert_eq!(scale.predict_level(20.0, 10.0), 0);
        // ratio 1.2² → exactly level 2 up to rounding; 1.3 → ceil(1.44) = 2.
        assert_eq!(scale.predict_level(10.0 / 1.3, 10.0), 2);
        assert_eq!(scale.predict_level(1e-6, 10.0), 7);
    }

    #[test]
    fn distorted_bounds_use_the_undistorted_corners() {
        let mut camera = camera();
        camera.distortion = RadTan::new(-0.28, 0.07, 0.0002, 0.00002, 0.0);
        let bounds = image_bounds(&camera, 640, 480);
        let tl = camera
            .distortion
            .undistort_point(&camera.pinhole, &nalgebra::Vector2::new(0.0, 0.0));
        let bl = camera
            .distortion
            .undistort_point(&camera.pinhole, &nalgebra::Vector2::new(0.0, 480.0));
        assert_eq!(bounds.min_x, (tl.x as f32).min(bl.x as f32));
        // Barrel distortion: the undistorted corners lie outside the image.
        assert!(bounds.min_x < 0.0 && bounds.max_x > 640.0);
        assert!(bounds.min_y < 0.0 && bounds.max_y > 480.0);
    }

    #[test]
    fn shifted_pair_gives_the_shift_as_disparity() {
        let (width, height, shift) = (320, 240, 8);
        // right(x) = left(x + shift): a left feature at u_L is seen at u_R = u_L − shift.
        let left = textured_image(width, height, 0);
        let right = textured_image(width, height, shift);
        let params = OrbParams {
            features: 500,
            ..OrbParams::default()
        };
        let mut left_extractor = OrbExtractor::new(params).expect("valid params");
        let mut right_extractor = OrbExtractor::new(params).expect("valid params");
        let camera = camera();
        let frame = Frame::stereo(
            0,
            ImageView::new(width, height, &left).expect("sizes match"),
            ImageView::new(width, height, &right).expect("sizes match"),
            0.0,
            &mut left_extractor,
            &mut right_extractor,
            &camera,
        )
        .expect("valid frame");
        let matched: Vec<usize> = (0..frame.len())
            .filter(|&i| frame.depth()[i] > 0.0)
            .collect();
        assert!(
            matched.len() * 2 > frame.len(),
            "{} of {} matched",
            matched.len(),
            frame.len()
        );
        let mut errors: Vec<f32> = matched
            .iter()
            .map(|&i| (frame.keypoints()[i].x - frame.u_right()[i] - shift as f32).abs())
            .collect();
        errors.sort_by(f32::total_cmp);
        // Blocky texture resampled on the upper levels biases the parabola fit a little.
        let median = errors[errors.len() / 2];
        assert!(median < 0.5, "median disparity error {median}");
        let p90 = errors[errors.len() * 9 / 10];
        assert!(p90 < 1.5, "90th percentile disparity error {p90}");
        for &i in &matched {
            assert_relative_eq!(
                frame.depth()[i],
                40.0 / (frame.keypoints()[i].x - frame.u_right()[i]),
                max_relative = 1e-5
            );
        }
    }

    #[test]
    fn frustum_projection_of_a_point_in_front() {
        let params = OrbParams {
            features: 100,
            ..OrbParams::default()
        };
        let mut extractor = OrbExtractor::new(params).expect("valid params");
        let image = textured_image(640, 480, 0);
        let mut frame = Frame::monocular(
            3,
            ImageView::new(640, 480, &image).expect("sizes match"),
            1.5,
            &mut extractor,
            &camera(),
        )
        .expect("valid frame");
        let point = Vector3::new(0.1, -0.05, 2.0);
        assert!(frame
            .project_in_frustum(&point, 1.0, 3.0, &Vector3::z(), 0.5)
            .is_none());
        frame.set_pose(SE3::identity());
        let projection = frame
            .project_in_frustum(&point, 1.0, 3.0, &Vector3::z(), 0.5)
            .expect("in view");
        assert_relative_eq!(projection.u, 500.0 * 0.05 + 320.0);
        assert_relative_eq!(projection.v, -500.0 * 0.025 + 240.0);
        assert_relative_eq!(projection.u_right, projection.u - 40.0 / 2.0);
        assert!(projection.view_cos > 0.99);
        // Behind, out of the distance range, too oblique, outside the bounds.
        let none = |p: Vector3<f64>, n: Vector3<f64>| {
            frame.project_in_frustum(&p, 1.0, 3.0, &n, 0.5).is_none()
        };
        assert!(none(Vector3::new(0.0, 0.0, -2.0), Vector3::z()));
        assert!(none(Vector3::new(0.0, 0.0, 4.0), Vector3::z()));
        assert!(none(point, Vector3::x()));
        assert!(none(Vector3::new(2.0, 0.0, 2.0), Vector3::x()));
    }

    #[test]
    fn stereo_and_rgbd_need_a_baseline_and_matching_sizes() {
        let mut extractor = OrbExtractor::new(OrbParams::default()).expect("valid params");
        let mut right_extractor = OrbExtractor::new(OrbParams::default()).expect("valid params");
        let image = vec![0u8; 64 * 48];
        let small = vec![0u8; 32 * 48];
        let view = ImageView::new(64, 48, &image).expect("sizes match");
        let mut mono = camera();
        mono.bf = 0.0;
        let err = Frame::rgbd(0, view, DepthMap::Metres(&[]), 0.0, &mut extractor, &mono)
            .expect_err("no bf");
        assert!(matches!(
            err,
            FrameError::InvalidCamera {
                field: "Camera.bf",
                ..
            }
        ));
        let err = Frame::rgbd(
            0,
            view,
            DepthMap::Metres(&[1.0; 10]),
            0.0,
            &mut extractor,
            &camera(),
        )
        .expect_err("short depth");
        assert_eq!(
            err,
            FrameError::DepthLength {
                expected: 64 * 48,
                found: 10
            }
        );
        let err = Frame::stereo(
            0,
            view,
            ImageView::new(32, 48, &small).expect("sizes match"),
            0.0,
            &mut extractor,
            &mut right_extractor,
            &camera(),
        )
        .expect_err("size mismatch");
        assert!(err.to_string().contains("right image is 32×48"), "{err}");
    }
}
