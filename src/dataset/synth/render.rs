//! The per-pixel ray caster: one ray through each pixel centre (integer pixel coordinates, as
//! OpenCV), albedo prefiltered by the mip pyramid for the pixel's footprint, z-depth of the hit.

use nalgebra::{Matrix3, Vector3};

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
    let world_to_camera = pose.inverse();
    // Screen rectangles of the boxes: a box entirely in front of the camera projects inside
    // the bounding rectangle of its projected corners; one reaching behind it may cover all.
    let rects: Vec<[f64; 4]> = scene
        .boxes
        .iter()
        .map(|b| {
            let mut rect = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for corner in 0..8 {
                let p = Vector3::new(
                    if corner & 1 == 0 { b.min.x } else { b.max.x },
                    if corner & 2 == 0 { b.min.y } else { b.max.y },
                    if corner & 4 == 0 { b.min.z } else { b.max.z },
                );
                let q = world_to_camera.transform_point(&p);
                if q.z <= 1e-6 {
                    return [
                        f64::NEG_INFINITY,
                        f64::NEG_INFINITY,
                        f64::INFINITY,
                        f64::INFINITY,
                    ];
                }
                let u = camera.fx * q.x / q.z + camera.cx;
                let v = camera.fy * q.y / q.z + camera.cy;
                rect = [
                    rect[0].min(u),
                    rect[1].min(v),
                    rect[2].max(u),
                    rect[3].max(v),
                ];
            }
            rect
        })
        .collect();
    let mut candidates = Vec::with_capacity(rects.len());
    for tile_v in (0..size.height).step_by(TILE) {
        for tile_u in (0..size.width).step_by(TILE) {
            let (u_end, v_end) = (
                (tile_u + TILE).min(size.width),
                (tile_v + TILE).min(size.height),
            );
            candidates.clear();
            // One pixel of margin on each side against rounding.
            candidates.extend(rects.iter().enumerate().filter_map(|(i, r)| {
                let overlaps = r[0] <= u_end as f64 + 1.0
                    && r[2] >= tile_u as f64 - 1.0
                    && r[1] <= v_end as f64 + 1.0
                    && r[3] >= tile_v as f64 - 1.0;
                overlaps.then_some(i)
            }));
            for v in tile_v..v_end {
                for u in tile_u..u_end {
                    shade_pixel(
                        scene,
                        camera,
                        size,
                        &rotation,
                        &origin,
                        &candidates,
                        u,
                        v,
                        weight,
                        rgb,
                        depth.as_deref_mut(),
                    );
                }
            }
        }
    }
}

/// Side of the square screen tiles that share one list of candidate boxes.
const TILE: usize = 16;

/// Casts and shades pixel `(u, v)`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn shade_pixel(
    scene: &Scene,
    camera: &PinholeCamera,
    size: ImageSize,
    rotation: &Matrix3<f64>,
    origin: &Vector3<f64>,
    candidates: &[usize],
    u: usize,
    v: usize,
    weight: f32,
    rgb: &mut [f32],
    depth: Option<&mut [f32]>,
) {
    let index = v * size.width + u;
    // Camera-frame ray with z = 1: the hit parameter t is then the z-depth.
    let ray_camera = Vector3::new(
        (u as f64 - camera.cx) / camera.fx,
        (v as f64 - camera.cy) / camera.fy,
        1.0,
    );
    let ray_world = rotation * ray_camera;
    let Some(hit) = scene.cast_among(origin, &ray_world, candidates) else {
        if let Some(depth) = depth {
            depth[index] = 0.0;
        }
        return;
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
    if let Some(depth) = depth {
        depth[index] = hit.t as f32;
    }
}
