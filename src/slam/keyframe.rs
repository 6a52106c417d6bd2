//! Keyframes of the SLAM map: pose with cached inverse and centre, undistorted keypoints with
//! stereo coordinates, descriptors, bag-of-words vectors, the per-keypoint map-point
//! association, the camera and scale pyramid, a feature grid for area queries, and the
//! covisibility / spanning-tree / loop-edge links (maintained by [`crate::slam::map::Map`]).

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Vector3;

use crate::features::vocabulary::{BowVector, FeatureVector};
use crate::features::{Descriptor, KeyPoint};
use crate::geometry::SE3;
use crate::slam::map_point::MapPointId;

/// Typed index of a keyframe in the map's arena (ORB-SLAM2's `mnId`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct KeyFrameId(pub u32);

/// Columns of the keyframe feature grid (ORB-SLAM2's `FRAME_GRID_COLS`).
pub const GRID_COLS: usize = 64;
/// Rows of the keyframe feature grid (ORB-SLAM2's `FRAME_GRID_ROWS`).
pub const GRID_ROWS: usize = 48;

/// Rectified pinhole intrinsics, stereo baseline × fx and the undistorted image bounds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyFrameCamera {
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Baseline × fx (`mbf`); 0 for monocular.
    pub bf: f64,
    /// Smallest undistorted x (`mnMinX`).
    pub min_x: f64,
    /// Largest undistorted x (`mnMaxX`).
    pub max_x: f64,
    /// Smallest undistorted y (`mnMinY`).
    pub min_y: f64,
    /// Largest undistorted y (`mnMaxY`).
    pub max_y: f64,
}

/// The ORB scale pyramid: scale factor, σ² and inverse σ² per level.
#[derive(Clone, Debug, PartialEq)]
pub struct ScalePyramid {
    /// Scale factor per level (`mvScaleFactors`), level 0 is 1.
    pub scale_factors: Vec<f64>,
    /// σ² per level (`mvLevelSigma2`).
    pub level_sigma2: Vec<f64>,
    /// 1/σ² per level (`mvInvLevelSigma2`).
    pub inv_level_sigma2: Vec<f64>,
    /// ln of the scale factor between levels (`mfLogScaleFactor`).
    pub log_scale_factor: f64,
}

impl ScalePyramid {
    /// The pyramid of `levels` levels with ratio `scale_factor` (ORB-SLAM2: 8 and 1.2).
    pub fn new(levels: usize, scale_factor: f64) -> Self {
        let mut scale_factors = Vec::with_capacity(levels);
        let mut s = 1.0;
        for _ in 0..levels.max(1) {
            scale_factors.push(s);
            s *= scale_factor;
        }
        let level_sigma2: Vec<f64> = scale_factors.iter().map(|f| f * f).collect();
        let inv_level_sigma2 = level_sigma2.iter().map(|s2| 1.0 / s2).collect();
        ScalePyramid {
            scale_factors,
            level_sigma2,
            inv_level_sigma2,
            log_scale_factor: scale_factor.ln(),
        }
    }

    /// Number of levels.
    pub fn levels(&self) -> usize {
        self.scale_factors.len()
    }
}

/// Everything the tracker hands over to create a keyframe from a frame.
#[derive(Clone, Debug)]
pub struct KeyFrameData {
    /// Id of the frame the keyframe is made from.
    pub frame_id: u64,
    /// Timestamp, seconds.
    pub timestamp: f64,
    /// Pose `T_cw`.
    pub pose: SE3,
    /// Undistorted keypoints.
    pub keypoints: Vec<KeyPoint>,
    /// Right-image u per keypoint, -1 when none (monocular).
    pub u_right: Vec<f64>,
    /// Depth per keypoint, -1 when none.
    pub depth: Vec<f64>,
    /// Descriptor per keypoint.
    pub descriptors: Vec<Descriptor>,
    /// Bag-of-words vector.
    pub bow: BowVector,
    /// Feature vector (vocabulary node → keypoint indices).
    pub features: FeatureVector,
    /// Camera.
    pub camera: KeyFrameCamera,
    /// Scale pyramid.
    pub pyramid: ScalePyramid,
}

/// A keyframe stored in the map.
#[derive(Clone, Debug)]
pub struct KeyFrame {
    /// This keyframe's id.
    pub id: KeyFrameId,
    /// Id of the source frame.
    pub frame_id: u64,
    /// Timestamp, seconds.
    pub timestamp: f64,
    pose: SE3,
    pose_inverse: SE3,
    /// Undistorted keypoints.
    pub keypoints: Vec<KeyPoint>,
    /// Right-image u per keypoint, -1 when none.
    pub u_right: Vec<f64>,
    /// Depth per keypoint, -1 when none.
    pub depth: Vec<f64>,
    /// Descriptor per keypoint.
    pub descriptors: Vec<Descriptor>,
    /// Bag-of-words vector.
    pub bow: BowVector,
    /// Feature vector.
    pub features: FeatureVector,
    /// Camera.
    pub camera: KeyFrameCamera,
    /// Scale pyramid.
    pub pyramid: ScalePyramid,
    pub(crate) map_points: Vec<Option<MapPointId>>,
    grid: Vec<Vec<usize>>,
    pub(crate) bad: bool,
    pub(crate) not_erase: bool,
    pub(crate) to_be_erased: bool,
    pub(crate) loop_edges: BTreeSet<KeyFrameId>,
    pub(crate) connections: BTreeMap<KeyFrameId, usize>,
    pub(crate) ordered_connections: Vec<(KeyFrameId, usize)>,
    /// ORB-SLAM2's `mConnectedKeyFrameWeights`: every keyframe sharing at least one map point
    /// at this keyframe's last `UpdateConnections`, plus the edges others added to it. Always
    /// holds every key of `connections` (both are written together).
    pub(crate) shared_point_counts: BTreeMap<KeyFrameId, usize>,
    pub(crate) first_connection: bool,
    pub(crate) parent: Option<KeyFrameId>,
    pub(crate) children: BTreeSet<KeyFrameId>,
    pub(crate) pose_relative_to_parent: Option<SE3>,
}

impl KeyFrame {
    /// Builds a keyframe; fails when the per-keypoint arrays disagree in length.
    pub(crate) fn new(id: KeyFrameId, data: KeyFrameData) -> Result<Self, String> {
        let n = data.keypoints.len();
        for (name, len) in [
            ("u_right", data.u_right.len()),
            ("depth", data.depth.len()),
            ("descriptors", data.descriptors.len()),
        ] {
            if len != n {
                return Err(format!("{name} has {len} entries for {n} keypoints"));
            }
        }
        let grid = build_grid(&data.keypoints, &data.camera);
        Ok(KeyFrame {
            id,
            frame_id: data.frame_id,
            timestamp: data.timestamp,
            pose_inverse: data.pose.inverse(),
            pose: data.pose,
            keypoints: data.keypoints,
            u_right: data.u_right,
            depth: data.depth,
            descriptors: data.descriptors,
            bow: data.bow,
            features: data.features,
            camera: data.camera,
            pyramid: data.pyramid,
            map_points: vec![None; n],
            grid,
            bad: false,
            not_erase: false,
            to_be_erased: false,
            loop_edges: BTreeSet::new(),
            connections: BTreeMap::new(),
            ordered_connections: Vec::new(),
            shared_point_counts: BTreeMap::new(),
            first_connection: true,
            parent: None,
            children: BTreeSet::new(),
            pose_relative_to_parent: None,
        })
    }

    /// Pose `T_cw`.
    pub fn pose(&self) -> &SE3 {
        &self.pose
    }

    /// Inverse pose `T_wc`.
    pub fn pose_inverse(&self) -> &SE3 {
        &self.pose_inverse
    }

    /// Camera centre in world coordinates (`Ow`).
    pub fn camera_centre(&self) -> Vector3<f64> {
        self.pose_inverse.translation()
    }

    /// Sets `T_cw` and refreshes the cached inverse.
    pub fn set_pose(&mut self, pose: SE3) {
        self.pose_inverse = pose.inverse();
        self.pose = pose;
    }

    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// True when the keyframe has no keypoints.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// The map point associated with keypoint `index`, if any.
    pub fn map_point(&self, index: usize) -> Option<MapPointId> {
        self.map_points.get(index).copied().flatten()
    }

    /// The per-keypoint map-point association.
    pub fn map_point_matches(&self) -> &[Option<MapPointId>] {
        &self.map_points
    }

    /// True once the keyframe was erased from the map (kept for its relative pose to the parent).
    pub fn is_bad(&self) -> bool {
        self.bad
    }

    /// True while loop closing protects the keyframe from erasure.
    pub fn is_not_erase(&self) -> bool {
        self.not_erase
    }

    /// Loop edges of this keyframe.
    pub fn loop_edges(&self) -> &BTreeSet<KeyFrameId> {
        &self.loop_edges
    }

    /// Spanning-tree parent (none for the root and bad keyframes without one).
    pub fn parent(&self) -> Option<KeyFrameId> {
        self.parent
    }

    /// Spanning-tree children.
    pub fn children(&self) -> &BTreeSet<KeyFrameId> {
        &self.children
    }

    /// For a bad keyframe: `T_cp`, its pose relative to its parent at erasure (`mTcp`).
    pub fn pose_relative_to_parent(&self) -> Option<&SE3> {
        self.pose_relative_to_parent.as_ref()
    }

    /// Covisible keyframes with their weights (shared map points).
    pub fn connections(&self) -> &BTreeMap<KeyFrameId, usize> {
        &self.connections
    }

    /// ORB-SLAM2's `GetConnectedKeyFrames()`: every keyframe that shared at least one map
    /// point with this one at its last connection update (or linked itself to it since), a
    /// superset of the covisibility edges ([`KeyFrame::connections`], weight ≥ 15). Loop
    /// detection excludes these from the candidates and groups a candidate with them.
    pub fn connected_keyframes(&self) -> impl Iterator<Item = KeyFrameId> + '_ {
        self.shared_point_counts.keys().copied()
    }

    /// Covisible keyframes, strongest first (`GetVectorCovisibleKeyFrames`).
    pub fn covisibles(&self) -> impl Iterator<Item = KeyFrameId> + '_ {
        self.ordered_connections.iter().map(|(id, _)| *id)
    }

    /// The `n` strongest covisible keyframes (`GetBestCovisibilityKeyFrames`).
    pub fn best_covisibles(&self, n: usize) -> Vec<KeyFrameId> {
        self.covisibles().take(n).collect()
    }

    /// Covisible keyframes with weight ≥ `w`, strongest first (`GetCovisiblesByWeight`).
    pub fn covisibles_by_weight(&self, w: usize) -> Vec<KeyFrameId> {
        self.ordered_connections
            .iter()
            .take_while(|(_, weight)| *weight >= w)
            .map(|(id, _)| *id)
            .collect()
    }

    /// The covisibility weight to `other`, 0 when not connected.
    pub fn weight(&self, other: KeyFrameId) -> usize {
        self.connections.get(&other).copied().unwrap_or(0)
    }

    /// Sets the connection weight to `other` and re-sorts (`AddConnection`).
    pub(crate) fn add_connection(&mut self, other: KeyFrameId, weight: usize) {
        self.connections.insert(other, weight);
        self.shared_point_counts.insert(other, weight);
        self.update_best_covisibles();
    }

    /// Removes the connection to `other` (`EraseConnection`).
    pub(crate) fn erase_connection(&mut self, other: KeyFrameId) {
        self.shared_point_counts.remove(&other);
        if self.connections.remove(&other).is_some() {
            self.update_best_covisibles();
        }
    }

    /// Re-sorts the connections by weight, strongest first, ties by id.
    pub(crate) fn update_best_covisibles(&mut self) {
        let mut ordered: Vec<(KeyFrameId, usize)> =
            self.connections.iter().map(|(k, w)| (*k, *w)).collect();
        ordered.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        self.ordered_connections = ordered;
    }

    /// Keypoint indices within the square of half-side `radius` around `(x, y)` whose octave is
    /// in `[min_level, max_level]` (`max_level: None` = no upper bound) — `GetFeaturesInArea`.
    pub fn features_in_area(
        &self,
        x: f64,
        y: f64,
        radius: f64,
        min_level: usize,
        max_level: Option<usize>,
    ) -> Vec<usize> {
        let mut found = Vec::new();
        let (inv_w, inv_h) = grid_inverse_cell_size(&self.camera);
        let min_cx = ((x - self.camera.min_x - radius) * inv_w).floor().max(0.0);
        if min_cx >= GRID_COLS as f64 {
            return found;
        }
        let max_cx = ((x - self.camera.min_x + radius) * inv_w)
            .ceil()
            .min(GRID_COLS as f64 - 1.0);
        if max_cx < 0.0 {
            return found;
        }
        let min_cy = ((y - self.camera.min_y - radius) * inv_h).floor().max(0.0);
        if min_cy >= GRID_ROWS as f64 {
            return found;
        }
        let max_cy = ((y - self.camera.min_y + radius) * inv_h)
            .ceil()
            .min(GRID_ROWS as f64 - 1.0);
        if max_cy < 0.0 {
            return found;
        }
        for cx in (min_cx as usize)..=(max_cx as usize) {
            for cy in (min_cy as usize)..=(max_cy as usize) {
                for &index in &self.grid[cx * GRID_ROWS + cy] {
                    let kp = &self.keypoints[index];
                    let octave = usize::from(kp.octave);
                    if octave < min_level || max_level.is_some_and(|m| octave > m) {
                        continue;
                    }
                    if (f64::from(kp.x) - x).abs() < radius && (f64::from(kp.y) - y).abs() < radius
                    {
                        found.push(index);
                    }
                }
            }
        }
        found
    }

    /// Drops the per-keypoint data of a bad keyframe (only its pose and tree links stay useful).
    pub(crate) fn release_features(&mut self) {
        self.map_points.iter_mut().for_each(|m| *m = None);
    }
}

fn grid_inverse_cell_size(camera: &KeyFrameCamera) -> (f64, f64) {
    let width = (camera.max_x - camera.min_x).max(f64::EPSILON);
    let height = (camera.max_y - camera.min_y).max(f64::EPSILON);
    (GRID_COLS as f64 / width, GRID_ROWS as f64 / height)
}

fn build_grid(keypoints: &[KeyPoint], camera: &KeyFrameCamera) -> Vec<Vec<usize>> {
    let mut grid = vec![Vec::new(); GRID_COLS * GRID_ROWS];
    let (inv_w, inv_h) = grid_inverse_cell_size(camera);
    for (index, kp) in keypoints.iter().enumerate() {
        let cx = ((f64::from(kp.x) - camera.min_x) * inv_w).round();
        let cy = ((f64::from(kp.y) - camera.min_y) * inv_h).round();
        if cx < 0.0 || cx >= GRID_COLS as f64 || cy < 0.0 || cy >= GRID_ROWS as f64 {
            continue;
        }
        grid[cx as usize * GRID_ROWS + cy as usize].push(index);
    }
    grid
}

/// A keyframe tracking has just created, handed to local mapping.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NewKeyFrame {
    /// The keyframe.
    pub id: KeyFrameId,
    /// Map points tracking created with this keyframe (stereo/RGB-D close points), which local
    /// mapping adds to its recently-added list for culling.
    pub points_created_by_tracking: Vec<crate::slam::map_point::MapPointId>,
}
