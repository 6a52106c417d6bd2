//! The synthetic 3-D scenes: a room (the inside of an axis-aligned box) with solid axis-aligned
//! boxes as furniture, every face carrying its own procedural texture; analytic ray casting and
//! view-independent (Lambertian) shading from one point light, so that a surface point has the
//! same colour from every viewpoint.
//!
//! World frame: `x`, `y` horizontal, `z` up, metres; the floor is `z = 0`.

use nalgebra::Vector3;

use super::rng::SplitMix64;
use super::texture::{Rgb, Texture, TextureStyle};
use super::SceneKind;

/// An axis-aligned box `[min, max]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: Vector3<f64>,
    /// Upper corner.
    pub max: Vector3<f64>,
}

impl Aabb {
    /// The box with corners `min` and `max`.
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Self {
        Self {
            min: Vector3::from(min),
            max: Vector3::from(max),
        }
    }

    /// The signed distance of `p` to the box surface: negative inside.
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        let outside = Vector3::from_fn(|i, _| (self.min[i] - p[i]).max(p[i] - self.max[i]));
        let max_component = outside.max();
        if max_component <= 0.0 {
            max_component
        } else {
            outside.map(|c| c.max(0.0)).norm()
        }
    }

    /// Width and height in metres of the texture of face `axis` (the two other axes in order).
    fn face_extent(&self, axis: usize) -> (f64, f64) {
        let (a, b) = other_axes(axis);
        (self.max[a] - self.min[a], self.max[b] - self.min[b])
    }

    /// Surface coordinates of `p` on face `axis`, relative to the box's lower corner.
    fn face_coordinates(&self, axis: usize, p: &Vector3<f64>) -> (f64, f64) {
        let (a, b) = other_axes(axis);
        (p[a] - self.min[a], p[b] - self.min[b])
    }
}

fn other_axes(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// A ray hit: distance parameter, face, normal towards the viewer and texture lookup.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Hit {
    /// Ray parameter `t` of `origin + t · direction`.
    pub t: f64,
    /// Index of the hit face's texture in [`Scene::textures`].
    pub texture: usize,
    /// Surface coordinates in metres on that face.
    pub coordinates: (f64, f64),
    /// Unit normal facing the ray origin.
    pub normal: Vector3<f64>,
}

/// A scene: the room, its furniture, one texture per face, and the light.
#[derive(Debug)]
pub struct Scene {
    /// The room: the camera is inside this box and sees its inner faces.
    pub room: Aabb,
    /// Solid boxes inside the room.
    pub boxes: Vec<Aabb>,
    /// Texture indices of the room faces, `[axis * 2 + (0 = min face, 1 = max face)]`.
    room_faces: [usize; 6],
    /// Texture indices of each box's faces, same order.
    box_faces: Vec<[usize; 6]>,
    textures: Vec<Texture>,
    light: Vector3<f64>,
    /// The boxes as plain `[min, max]` arrays for the ray-casting inner loop.
    slabs: Vec<[[f64; 3]; 2]>,
}

impl Scene {
    /// Builds `kind` with textures drawn from `seed`.
    pub fn build(kind: SceneKind, seed: u64) -> Scene {
        let (room, boxes, light) = match kind {
            SceneKind::LoopRoom => (
                Aabb::new([-3.0, -2.5, 0.0], [3.0, 2.5, 3.0]),
                vec![
                    Aabb::new([2.2, -1.8, 0.0], [2.9, -1.0, 0.9]),
                    Aabb::new([-2.9, 0.5, 0.0], [-2.3, 1.3, 1.2]),
                    Aabb::new([-0.6, 1.9, 0.0], [0.4, 2.4, 0.7]),
                    Aabb::new([0.8, -2.4, 0.0], [1.5, -1.9, 1.0]),
                    Aabb::new([-1.5, -2.5, 1.2], [-0.3, -2.2, 1.5]),
                    Aabb::new([2.6, 0.8, 1.0], [3.0, 1.6, 1.8]),
                    Aabb::new([-2.4, -2.2, 0.0], [-1.9, -1.6, 0.5]),
                    Aabb::new([1.6, 1.8, 0.9], [2.4, 2.5, 1.3]),
                ],
                Vector3::new(0.3, -0.2, 2.6),
            ),
            SceneKind::Desk => {
                let mut boxes = vec![
                    // Table top and legs.
                    Aabb::new([-0.6, -0.4, 0.72], [0.6, 0.4, 0.75]),
                    Aabb::new([-0.58, -0.38, 0.0], [-0.53, -0.33, 0.72]),
                    Aabb::new([0.53, -0.38, 0.0], [0.58, -0.33, 0.72]),
                    Aabb::new([-0.58, 0.33, 0.0], [-0.53, 0.38, 0.72]),
                    Aabb::new([0.53, 0.33, 0.0], [0.58, 0.38, 0.72]),
                ];
                // Objects on the table: books, a box, a tall box, a flat tray.
                boxes.extend([
                    Aabb::new([-0.45, -0.1, 0.75], [-0.2, 0.25, 0.81]),
                    Aabb::new([-0.05, 0.05, 0.75], [0.15, 0.25, 0.95]),
                    Aabb::new([0.25, -0.25, 0.75], [0.4, -0.1, 0.87]),
                    Aabb::new([0.3, 0.1, 0.75], [0.5, 0.3, 0.78]),
                    Aabb::new([-0.3, -0.32, 0.75], [-0.1, -0.2, 0.83]),
                ]);
                // Furniture along the walls.
                boxes.extend([
                    Aabb::new([-1.9, 1.3, 0.0], [-0.9, 2.0, 1.6]),
                    Aabb::new([0.8, 1.6, 0.0], [1.8, 2.0, 0.9]),
                ]);
                (
                    Aabb::new([-2.0, -2.2, 0.0], [2.0, 2.0, 2.6]),
                    boxes,
                    Vector3::new(0.4, -0.6, 2.3),
                )
            }
        };
        let mut textures = Vec::new();
        let mut stream = 0u64;
        let mut make_faces = |aabb: &Aabb, style: TextureStyle, textures: &mut Vec<Texture>| {
            let mut faces = [0usize; 6];
            for (axis, pair) in faces.chunks_mut(2).enumerate() {
                let (w, h) = aabb.face_extent(axis);
                for slot in pair.iter_mut() {
                    stream += 1;
                    let mut rng = SplitMix64::stream(seed, stream);
                    textures.push(Texture::procedural(w, h, style, &mut rng));
                    *slot = textures.len() - 1;
                }
            }
            faces
        };
        let wall_style = TextureStyle {
            texel_size: 0.006,
            shapes_per_m2: 60.0,
            shape_size: (0.03, 0.5),
        };
        let object_style = TextureStyle {
            texel_size: 0.003,
            shapes_per_m2: 300.0,
            shape_size: (0.012, 0.15),
        };
        let room_faces = make_faces(&room, wall_style, &mut textures);
        let box_faces = boxes
            .iter()
            .map(|b| make_faces(b, object_style, &mut textures))
            .collect();
        let slabs = boxes
            .iter()
            .map(|b| [[b.min.x, b.min.y, b.min.z], [b.max.x, b.max.y, b.max.z]])
            .collect();
        Scene {
            slabs,
            room,
            boxes,
            room_faces,
            box_faces,
            textures,
            light,
        }
    }

    /// The first surface hit by `origin + t · direction`, `t > 0`.
    #[cfg(test)]
    pub(crate) fn cast(&self, origin: &Vector3<f64>, direction: &Vector3<f64>) -> Option<Hit> {
        let all: Vec<usize> = (0..self.slabs.len()).collect();
        self.cast_among(origin, direction, &all)
    }

    /// [`Scene::cast`] testing only the boxes `candidates` (the caller has culled the others:
    /// they cannot be hit by this ray).
    pub(crate) fn cast_among(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        candidates: &[usize],
    ) -> Option<Hit> {
        let inverse = [1.0 / direction.x, 1.0 / direction.y, 1.0 / direction.z];
        let o = [origin.x, origin.y, origin.z];
        // Room: the exit face of the slab intervals.
        let mut best: Option<(f64, usize, usize)> = None; // (t, axis, side)
        for axis in 0..3 {
            let d = direction[axis];
            if d == 0.0 {
                continue;
            }
            let (bound, side) = if d > 0.0 {
                (self.room.max[axis], 1)
            } else {
                (self.room.min[axis], 0)
            };
            let t = (bound - o[axis]) * inverse[axis];
            if t > 0.0 && best.is_none_or(|(bt, _, _)| t < bt) {
                best = Some((t, axis, side));
            }
        }
        let (mut t_best, mut axis_best, mut side_best) = best?;
        let mut hit_box: Option<usize> = None;
        for &index in candidates {
            let slab = &self.slabs[index];
            // Branch-free slab test; the entry face is recovered below for the winner only.
            let mut t_near = f64::NEG_INFINITY;
            let mut t_far = f64::INFINITY;
            for axis in 0..3 {
                let t0 = (slab[0][axis] - o[axis]) * inverse[axis];
                let t1 = (slab[1][axis] - o[axis]) * inverse[axis];
                t_near = t_near.max(t0.min(t1));
                t_far = t_far.min(t0.max(t1));
            }
            if t_near <= t_far && t_near > 0.0 && t_near < t_best {
                t_best = t_near;
                hit_box = Some(index);
            }
        }
        if let Some(index) = hit_box {
            let slab = &self.slabs[index];
            let mut t_near = f64::NEG_INFINITY;
            for axis in 0..3 {
                let t0 = (slab[0][axis] - o[axis]) * inverse[axis];
                let t1 = (slab[1][axis] - o[axis]) * inverse[axis];
                let (entry, side) = if t0 < t1 { (t0, 0) } else { (t1, 1) };
                if entry > t_near {
                    t_near = entry;
                    axis_best = axis;
                    side_best = side;
                }
            }
        }
        let point = origin + direction * t_best;
        let (aabb, faces, normal_sign) = match hit_box {
            // Room faces look inwards: the max face's normal is −axis.
            None => (
                &self.room,
                &self.room_faces,
                if side_best == 1 { -1.0 } else { 1.0 },
            ),
            Some(i) => (
                &self.boxes[i],
                &self.box_faces[i],
                if side_best == 1 { 1.0 } else { -1.0 },
            ),
        };
        let mut normal = Vector3::zeros();
        normal[axis_best] = normal_sign;
        Some(Hit {
            t: t_best,
            texture: faces[axis_best * 2 + side_best],
            coordinates: aabb.face_coordinates(axis_best, &point),
            normal,
        })
    }

    /// The shaded colour of a hit seen with a pixel footprint of `footprint` metres.
    pub(crate) fn shade(&self, hit: &Hit, point: &Vector3<f64>, footprint: f64) -> Rgb {
        let albedo =
            self.textures[hit.texture].sample(hit.coordinates.0, hit.coordinates.1, footprint);
        let to_light = self.light - point;
        let distance2 = to_light.norm_squared();
        let lambert = (hit.normal.dot(&to_light) / distance2.sqrt()).max(0.0);
        let intensity = (0.45 + 0.75 * lambert / (1.0 + 0.04 * distance2)) as f32;
        albedo.map(|c| (c * intensity).min(1.0))
    }

    /// The smallest distance from `p` to any surface (room walls or furniture); negative when
    /// `p` is outside the room or inside a box.
    pub fn clearance(&self, p: &Vector3<f64>) -> f64 {
        let room = -self.room.signed_distance(p);
        self.boxes
            .iter()
            .map(|b| b.signed_distance(p))
            .fold(room, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_walls_and_boxes_at_the_analytic_distance() {
        let scene = Scene::build(SceneKind::LoopRoom, 0);
        let origin = Vector3::new(0.0, 0.0, 1.5);
        // Along +x at height 1.5: the wall x = 3 (the box at x ∈ [2.6, 3] spans y ∈ [0.8, 1.6]).
        let hit = scene
            .cast(&origin, &Vector3::new(2.0, 0.0, 0.0))
            .expect("closed room");
        assert!((hit.t - 1.5).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(-1.0, 0.0, 0.0));
        // Down: the floor at t = 1.5.
        let hit = scene
            .cast(&origin, &Vector3::new(0.0, 0.0, -1.0))
            .expect("closed room");
        assert!((hit.t - 1.5).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(0.0, 0.0, 1.0));
        // Towards the first box's top face from above.
        let above = Vector3::new(2.5, -1.4, 2.0);
        let hit = scene
            .cast(&above, &Vector3::new(0.0, 0.0, -1.0))
            .expect("box");
        assert!((hit.t - 1.1).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(0.0, 0.0, 1.0));
        // Its side face from the room centre side.
        let side = Vector3::new(1.5, -1.4, 0.5);
        let hit = scene
            .cast(&side, &Vector3::new(1.0, 0.0, 0.0))
            .expect("box");
        assert!((hit.t - 0.7).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(-1.0, 0.0, 0.0));
    }

    #[test]
    fn signed_distance_and_clearance() {
        let b = Aabb::new([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]);
        assert!((b.signed_distance(&Vector3::new(0.5, 0.5, 0.5)) + 0.5).abs() < 1e-12);
        assert!((b.signed_distance(&Vector3::new(2.0, 0.5, 0.5)) - 1.0).abs() < 1e-12);
        assert!((b.signed_distance(&Vector3::new(2.0, 2.0, 0.5)) - 2f64.sqrt()).abs() < 1e-12);
        let scene = Scene::build(SceneKind::Desk, 0);
        assert!(scene.clearance(&Vector3::new(0.05, 0.15, 0.85)) < 0.0); // inside the tall box
        assert!(scene.clearance(&Vector3::new(0.0, -1.0, 1.2)) > 0.5);
    }
}
