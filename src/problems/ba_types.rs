//! Plain, serialisable inputs and outputs shared by the three bundle-adjustment tasks (`pose`,
//! `local_ba`, `global_ba`), independent of any SLAM map.
//!
//! Conventions (orbslam2-problems.md §2): poses are world-to-camera `T_cw` stored as
//! `[tx, ty, tz, qx, qy, qz, qw]` (the layout of [`SE3::to_storage`]); points are world XYZ;
//! pixels are undistorted; an observation with `u_right` is a stereo / RGB-D observation (3-d
//! residual), without it a monocular one (2-d). The information of an observation is
//! `inv_sigma2[octave]·I`.
//!
//! To keep captures compact, an [`Observation`] serialises as one JSON array
//! `[keyframe, point, u, v, octave, u_right|null]` and a [`FrameObservation`] as
//! `[point, u, v, octave, u_right|null]`.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::task::{TaskError, TaskKind};
use crate::geometry::SE3;

/// A pose `T_cw` as `[tx, ty, tz, qx, qy, qz, qw]`.
pub type PoseStorage = [f64; 7];
/// A world point `[x, y, z]`.
pub type PointStorage = [f64; 3];

/// The pinhole intrinsics of the (rectified) camera and the stereo baseline times fx.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaCamera {
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Baseline × fx (ORB-SLAM2's `mbf`); only used by stereo observations.
    pub bf: f64,
}

/// One observation of a map point by a keyframe.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(
    from = "(usize, usize, f64, f64, usize, Option<f64>)",
    into = "(usize, usize, f64, f64, usize, Option<f64>)"
)]
pub struct Observation {
    /// Index into the keyframe list.
    pub keyframe: usize,
    /// Index into the point list.
    pub point: usize,
    /// Undistorted pixel u (left image).
    pub u: f64,
    /// Undistorted pixel v.
    pub v: f64,
    /// Pyramid level of the keypoint (selects `inv_sigma2`).
    pub octave: usize,
    /// Right-image u for stereo / RGB-D observations; `None` for monocular ones.
    pub u_right: Option<f64>,
}

impl From<(usize, usize, f64, f64, usize, Option<f64>)> for Observation {
    fn from(row: (usize, usize, f64, f64, usize, Option<f64>)) -> Self {
        let (keyframe, point, u, v, octave, u_right) = row;
        Observation {
            keyframe,
            point,
            u,
            v,
            octave,
            u_right,
        }
    }
}

impl From<Observation> for (usize, usize, f64, f64, usize, Option<f64>) {
    fn from(o: Observation) -> Self {
        (o.keyframe, o.point, o.u, o.v, o.octave, o.u_right)
    }
}

/// One correspondence of the frame in the `pose` task: a map point (by index) seen at a pixel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(
    from = "(usize, f64, f64, usize, Option<f64>)",
    into = "(usize, f64, f64, usize, Option<f64>)"
)]
pub struct FrameObservation {
    /// Index into the point list.
    pub point: usize,
    /// Undistorted pixel u.
    pub u: f64,
    /// Undistorted pixel v.
    pub v: f64,
    /// Pyramid level of the keypoint.
    pub octave: usize,
    /// Right-image u for stereo / RGB-D; `None` for monocular.
    pub u_right: Option<f64>,
}

impl From<(usize, f64, f64, usize, Option<f64>)> for FrameObservation {
    fn from(row: (usize, f64, f64, usize, Option<f64>)) -> Self {
        let (point, u, v, octave, u_right) = row;
        FrameObservation {
            point,
            u,
            v,
            octave,
            u_right,
        }
    }
}

impl From<FrameObservation> for (usize, f64, f64, usize, Option<f64>) {
    fn from(o: FrameObservation) -> Self {
        (o.point, o.u, o.v, o.octave, o.u_right)
    }
}

/// A bundle-adjustment scene: camera, octave weights, keyframe poses, points, observations and
/// which keyframes are held fixed. Shared by `local_ba` and `global_ba`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaScene {
    /// The camera.
    pub camera: BaCamera,
    /// Inverse σ² per octave (ORB-SLAM2's `mvInvLevelSigma2`).
    pub inv_sigma2: Vec<f64>,
    /// Keyframe poses `T_cw`.
    pub keyframes: Vec<PoseStorage>,
    /// Indices of keyframes held constant (local BA: the non-local "fixed" keyframes; global
    /// BA: ORB-SLAM2 fixes keyframe id 0).
    pub fixed_keyframes: Vec<usize>,
    /// Map points, world coordinates.
    pub points: Vec<PointStorage>,
    /// Observations.
    pub observations: Vec<Observation>,
}

/// Input of the `pose` task (`PoseOptimization`): one frame's initial pose and its
/// correspondences with (constant) map points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseInput {
    /// The camera.
    pub camera: BaCamera,
    /// Inverse σ² per octave.
    pub inv_sigma2: Vec<f64>,
    /// The frame's initial pose `T_cw` (each round restarts from it).
    pub pose: PoseStorage,
    /// The map points, world coordinates (held constant).
    pub points: Vec<PointStorage>,
    /// The frame's correspondences.
    pub observations: Vec<FrameObservation>,
}

/// Output of the `pose` task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseOutput {
    /// The optimised pose (the initial one when there were fewer than 3 correspondences).
    pub pose: PoseStorage,
    /// Per correspondence: classified as outlier after the last round (`mvbOutlier`).
    pub outliers: Vec<bool>,
    /// Correspondences minus outliers (ORB-SLAM2's return value; 0 on the early return).
    pub inliers: usize,
}

/// Input of the `local_ba` task (`LocalBundleAdjustment`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalBaInput {
    /// The local keyframes, the fixed keyframes (in `scene.fixed_keyframes`), the local points
    /// and all their observations.
    pub scene: BaScene,
    /// Also hold keyframe index 0 fixed (ORB-SLAM2 fixes a local keyframe whose `mnId` is 0,
    /// i.e. the map's first keyframe; the caller sets this when keyframe 0 is that one).
    pub fix_first_keyframe: bool,
}

/// Output of the `local_ba` task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LocalBaOutput {
    /// All keyframe poses after the call (fixed ones unchanged, bit for bit).
    pub keyframes: Vec<PoseStorage>,
    /// All points after the call.
    pub points: Vec<PointStorage>,
    /// Per observation: χ² above the threshold or depth ≤ 0 at the end, so to be erased.
    pub outliers: Vec<bool>,
    /// The `(keyframe, point)` pairs whose observation is to be erased, in observation order.
    pub erase: Vec<(usize, usize)>,
}

/// Input of the `global_ba` task (`GlobalBundleAdjustemnt`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GlobalBaInput {
    /// All keyframes, all points, all observations; `scene.fixed_keyframes` is `[0]` in
    /// ORB-SLAM2.
    pub scene: BaScene,
    /// Huber kernels on (ORB-SLAM2: true at map initialisation, false after a loop).
    pub robust: bool,
    /// Iterations of the single solve (ORB-SLAM2: 20 at initialisation, 10 after a loop);
    /// the task configuration's `iterations`, when set, takes precedence.
    pub iterations: usize,
}

/// Output of the `global_ba` task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GlobalBaOutput {
    /// All keyframe poses after the call.
    pub keyframes: Vec<PoseStorage>,
    /// All points after the call (points without observations unchanged).
    pub points: Vec<PointStorage>,
    /// Per point: false for points without observations, which were left out of the solve.
    pub optimized_points: Vec<bool>,
}

/// The pose stored in `storage`, or an input error naming `field`.
pub(crate) fn checked_pose(
    task: TaskKind,
    field: &str,
    storage: &PoseStorage,
) -> Result<SE3, TaskError> {
    SE3::try_from_storage(storage).map_err(|e| TaskError::Input {
        task,
        field: field.to_string(),
        reason: e.to_string(),
    })
}

fn input_error(task: TaskKind, field: String, reason: impl Into<String>) -> TaskError {
    TaskError::Input {
        task,
        field,
        reason: reason.into(),
    }
}

/// Checks camera and octave weights: finite, positive focal lengths and weights.
pub(crate) fn validate_camera(
    task: TaskKind,
    prefix: &str,
    camera: &BaCamera,
    inv_sigma2: &[f64],
) -> Result<(), TaskError> {
    let values = [
        ("fx", camera.fx),
        ("fy", camera.fy),
        ("cx", camera.cx),
        ("cy", camera.cy),
        ("bf", camera.bf),
    ];
    for (name, value) in values {
        if !value.is_finite() {
            return Err(input_error(
                task,
                format!("{prefix}camera.{name}"),
                format!("must be finite, got {value}"),
            ));
        }
    }
    if camera.fx <= 0.0 || camera.fy <= 0.0 {
        return Err(input_error(
            task,
            format!("{prefix}camera"),
            "fx and fy must be positive",
        ));
    }
    if inv_sigma2.is_empty() {
        return Err(input_error(
            task,
            format!("{prefix}inv_sigma2"),
            "needs at least one octave",
        ));
    }
    for (i, w) in inv_sigma2.iter().enumerate() {
        if !(w.is_finite() && *w > 0.0) {
            return Err(input_error(
                task,
                format!("{prefix}inv_sigma2[{i}]"),
                format!("must be a positive number, got {w}"),
            ));
        }
    }
    Ok(())
}

fn validate_pixel(
    task: TaskKind,
    field: &str,
    u: f64,
    v: f64,
    octave: usize,
    u_right: Option<f64>,
    octaves: usize,
) -> Result<(), TaskError> {
    if !(u.is_finite() && v.is_finite() && u_right.is_none_or(f64::is_finite)) {
        return Err(input_error(
            task,
            field.to_string(),
            "pixel coordinates must be finite",
        ));
    }
    if octave >= octaves {
        return Err(input_error(
            task,
            format!("{field}.octave"),
            format!("octave {octave} but inv_sigma2 has {octaves} levels"),
        ));
    }
    Ok(())
}

fn validate_points(task: TaskKind, prefix: &str, points: &[PointStorage]) -> Result<(), TaskError> {
    for (i, p) in points.iter().enumerate() {
        if !p.iter().all(|c| c.is_finite()) {
            return Err(input_error(
                task,
                format!("{prefix}points[{i}]"),
                "coordinates must be finite",
            ));
        }
    }
    Ok(())
}

impl BaScene {
    /// Checks indices, finiteness and quaternions; errors name the field (`scene.observations[3].point`).
    pub fn validate(&self, task: TaskKind) -> Result<(), TaskError> {
        validate_camera(task, "scene.", &self.camera, &self.inv_sigma2)?;
        for (i, pose) in self.keyframes.iter().enumerate() {
            checked_pose(task, &format!("scene.keyframes[{i}]"), pose)?;
        }
        validate_points(task, "scene.", &self.points)?;
        for (i, &k) in self.fixed_keyframes.iter().enumerate() {
            if k >= self.keyframes.len() {
                return Err(input_error(
                    task,
                    format!("scene.fixed_keyframes[{i}]"),
                    format!("keyframe {k} but there are {}", self.keyframes.len()),
                ));
            }
        }
        for (i, o) in self.observations.iter().enumerate() {
            let field = format!("scene.observations[{i}]");
            if o.keyframe >= self.keyframes.len() {
                return Err(input_error(
                    task,
                    format!("{field}.keyframe"),
                    format!(
                        "keyframe {} but there are {}",
                        o.keyframe,
                        self.keyframes.len()
                    ),
                ));
            }
            if o.point >= self.points.len() {
                return Err(input_error(
                    task,
                    format!("{field}.point"),
                    format!("point {} but there are {}", o.point, self.points.len()),
                ));
            }
            validate_pixel(
                task,
                &field,
                o.u,
                o.v,
                o.octave,
                o.u_right,
                self.inv_sigma2.len(),
            )?;
        }
        Ok(())
    }

    /// Per keyframe: whether it is held fixed.
    pub fn fixed_mask(&self) -> Vec<bool> {
        let mut mask = vec![false; self.keyframes.len()];
        for &k in &self.fixed_keyframes {
            if let Some(m) = mask.get_mut(k) {
                *m = true;
            }
        }
        mask
    }
}

impl PoseInput {
    /// Checks indices, finiteness and the quaternion; errors name the field.
    pub fn validate(&self) -> Result<(), TaskError> {
        let task = TaskKind::Pose;
        validate_camera(task, "", &self.camera, &self.inv_sigma2)?;
        checked_pose(task, "pose", &self.pose)?;
        validate_points(task, "", &self.points)?;
        for (i, o) in self.observations.iter().enumerate() {
            let field = format!("observations[{i}]");
            if o.point >= self.points.len() {
                return Err(input_error(
                    task,
                    format!("{field}.point"),
                    format!("point {} but there are {}", o.point, self.points.len()),
                ));
            }
            validate_pixel(
                task,
                &field,
                o.u,
                o.v,
                o.octave,
                o.u_right,
                self.inv_sigma2.len(),
            )?;
        }
        Ok(())
    }
}

/// Depth of world point `point` in the camera of pose `T_cw` (`z` of `T_cw·X`).
pub fn depth_in_camera(pose: &SE3, point: &Vector3<f64>) -> f64 {
    pose.transform_point(point).z
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observations_serialise_as_compact_rows() {
        let o = Observation {
            keyframe: 2,
            point: 7,
            u: 0.1 + 0.2,
            v: 3.5,
            octave: 1,
            u_right: None,
        };
        let json = serde_json::to_string(&o).unwrap();
        assert_eq!(json, "[2,7,0.30000000000000004,3.5,1,null]");
        assert_eq!(serde_json::from_str::<Observation>(&json).unwrap(), o);
        let f = FrameObservation {
            point: 1,
            u: 2.0,
            v: 3.0,
            octave: 0,
            u_right: Some(1.5),
        };
        let json = serde_json::to_string(&f).unwrap();
        assert_eq!(json, "[1,2.0,3.0,0,1.5]");
        assert_eq!(serde_json::from_str::<FrameObservation>(&json).unwrap(), f);
    }

    #[test]
    fn validation_names_the_field() {
        let scene = BaScene {
            camera: BaCamera {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
                bf: 40.0,
            },
            inv_sigma2: vec![1.0],
            keyframes: vec![SE3::identity().to_storage()],
            fixed_keyframes: vec![0],
            points: vec![[0.0, 0.0, 1.0]],
            observations: vec![Observation {
                keyframe: 0,
                point: 3,
                u: 1.0,
                v: 1.0,
                octave: 0,
                u_right: None,
            }],
        };
        let err = scene.validate(TaskKind::LocalBa).unwrap_err().to_string();
        assert!(err.contains("scene.observations[0].point"), "{err}");
        let mut bad = scene.clone();
        bad.observations[0].point = 0;
        bad.observations[0].octave = 4;
        let err = bad.validate(TaskKind::LocalBa).unwrap_err().to_string();
        assert!(err.contains("scene.observations[0].octave"), "{err}");
        let mut bad = scene;
        bad.observations.clear();
        bad.keyframes[0] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let err = bad.validate(TaskKind::GlobalBa).unwrap_err().to_string();
        assert!(err.contains("scene.keyframes[0]"), "{err}");
    }
}
