//! Export of a bundle-adjustment scene ([`BaScene`], from a `local_ba` or `global_ba` capture)
//! as a BAL problem ([`BalProblem`]): pinhole cameras with zero distortion.
//!
//! Conventions differ: ORB-SLAM2 cameras look down +z with `u = fx·x/z + cx`, `v = fy·y/z + cy`;
//! BAL cameras look down −z with `p = −P_xy/P_z`, prediction `f·p`, image origin at the centre
//! and y up. With `F = diag(1, −1, −1)` (a rotation by π about x), the BAL camera of `T_cw =
//! (R, t)` is `(F·R, F·t)` and predicts `f·(x/z, −y/z)`, so each BAL camera gets
//! `[angle-axis(F·R), F·t, fx, 0, 0]` and each observation `(u − cx, −(fx/fy)·(v − cy))`. Then
//! the BAL residual is `(−e_u, (fx/fy)·e_v)` for the ORB-SLAM2 residual `e`: for `fx = fy` the
//! squared norms agree exactly.
//!
//! What BAL cannot hold is dropped: stereo observations are exported as their monocular (left)
//! part, the information weights invσ²(octave) (BAL has none), the fixed keyframes (BAL has no
//! fixed cameras) and the robust kernels.

use super::ba_types::BaScene;
use super::bal::{BalObservation, BalProblem};
use crate::geometry::{SE3, SO3};
use nalgebra::Matrix3;

/// The BAL problem of `scene` (see the module documentation for the conversion).
pub fn scene_to_bal(scene: &BaScene) -> BalProblem {
    let c = &scene.camera;
    let flip = SO3::from_matrix(&Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0));
    let cameras = scene
        .keyframes
        .iter()
        .map(|storage| {
            let pose = SE3::from_storage(storage);
            let rotation = flip * pose.rotation();
            let omega = rotation.log();
            let t = pose.translation();
            [omega.x, omega.y, omega.z, t.x, -t.y, -t.z, c.fx, 0.0, 0.0]
        })
        .collect();
    let observations = scene
        .observations
        .iter()
        .map(|o| BalObservation {
            camera: o.keyframe,
            point: o.point,
            observed: [o.u - c.cx, -(c.fx / c.fy) * (o.v - c.cy)],
        })
        .collect();
    BalProblem {
        cameras,
        points: scene.points.clone(),
        observations,
    }
}
