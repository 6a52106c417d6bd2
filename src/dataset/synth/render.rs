//! The per-pixel ray caster: one ray through each pixel centre (integer pixel coordinates, as
//! OpenCV), albedo prefiltered by the mip pyramid for the pixel's footprint, z-depth of the hit.

use nalgebra::Vector3;

use super::scene::Scene;
use crate::geometry::PinholeCamera;
use crate::geometry::SE3;

/// An image size in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageSize {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

/// Renders the view of `camera` at `pose` (camera-to-world) and adds it, times `weight`, to
/// `rgb` (`width × height × 3`, linear in `[0, 1]`); writes the z-depth of each pixel's hit
/// (0 when the ray hits nothing) to `depth` when given.
pub(crate) fn render_into(
    scene: &Scene,
    camera: &PinholeCamera,
    size: ImageSize,
    pose: &SE3,
    weight: f32,
    rgb: &mut [f32],
    mut depth: Option<&mut [f32]>,
) {
    let rotation = pose.rotation().matrix();
    let origin = pose.translation();
    for v in 0..size.height {
        for u in 0..size.width {
            let index = v * size.width + u;
            // Camera-frame ray with z = 1: the hit parameter t is then the z-depth.
            let ray_camera = Vector3::new(
                (u as f64 - camera.cx) / camera.fx,
                (v as f64 - camera.cy) / camera.fy,
                1.0,
            );
            let ray_world = rotation * ray_camera;
            let Some(hit) = scene.cast(&origin, &ray_world) else {
                if let Some(depth) = depth.as_deref_mut() {
                    depth[index] = 0.0;
                }
                continue;
            };
            let ray_length = ray_camera.norm();
            let distance = hit.t * ray_length;
            let cos_incidence = (hit.normal.dot(&ray_world).abs() / ray_length).max(0.05);
            // Isotropic footprint: geometric mean of the along/across-slope pixel extents.
            let footprint = distance / camera.fx / cos_incidence.sqrt();
            let point = origin + ray_world * hit.t;
            let colour = scene.shade(&hit, &point, footprint);
            for c in 0..3 {
                rgb[3 * index + c] += weight * colour[c];
            }
            if let Some(depth) = depth.as_deref_mut() {
                depth[index] = hit.t as f32;
            }
        }
    }
}
