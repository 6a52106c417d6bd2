//! A drifted Sim(3) keyframe loop shared by the loop-task tests and the Ceres backend tests:
//! biased odometry and covisibility edges, one exact loop edge, and the true poses.

use nalgebra::Vector3;
use slamopt::geometry::{Sim3, Vector7, SO3};
use slamopt::problems::pose_graph_tasks::{GraphEdge, GraphEdgeKind, PoseGraphInput};
use slamopt::problems::sim3::Sim3Maps;
use slamopt::rng::SeededRng;

use super::sim3::normal;

/// Three independent `normal(sigma)` draws.
fn vector3(rng: &mut SeededRng, sigma: f64) -> Vector3<f64> {
    Vector3::new(normal(rng, sigma), normal(rng, sigma), normal(rng, sigma))
}

/// A drifted loop: the truth, the input (initial poses from noisy, biased odometry), and
/// keyframe 0 fixed.
pub struct LoopScene {
    /// The true world → camera poses `S_iw`.
    pub truth: Vec<Sim3>,
    /// The task input.
    pub input: PoseGraphInput,
}

/// `n` keyframes on a circle of radius 4 m looking outward, world → camera poses `S_iw`
/// (s = 1). Odometry edges k → k+1 and covisibility edges k → k+2 carry noise with a bias
/// (yaw, forward and — when `mono` — scale drift); the loop edge (n−1 → 0) is exact.
/// Scale drift e^0.48 ≈ 1.62 in total.
/// Initial poses chain the noisy odometry from the fixed keyframe 0.
pub fn loop_scene(n: usize, mono: bool, seed: u64) -> LoopScene {
    let mut rng = SeededRng::new(seed);
    let truth: Vec<Sim3> = (0..n)
        .map(|k| {
            let angle = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            // Camera z axis points outward, y down: R_wc columns (x, y, z) in the world.
            let z = Vector3::new(angle.cos(), angle.sin(), 0.0);
            let y = Vector3::new(0.0, 0.0, -1.0);
            let x = y.cross(&z);
            let r_wc = nalgebra::Matrix3::from_columns(&[x, y, z]);
            let centre = Vector3::new(
                4.0 * angle.cos(),
                4.0 * angle.sin(),
                0.3 * (3.0 * angle).sin(),
            );
            let r_cw = SO3::from_matrix(&r_wc.transpose());
            Sim3::new(r_cw, -(r_cw.rotate(&centre)), 1.0)
        })
        .collect();
    // The bias accumulates to 0.48 rad of yaw, 0.4 m forward and (mono) 62 % scale drift
    // around the loop whatever n is.
    let per_step = 40.0 / n as f64;
    let noisy = |rng: &mut SeededRng| {
        let bias_rotation = Vector3::new(0.0, 0.012, 0.0) * per_step;
        let bias_translation = Vector3::new(0.0, 0.0, 0.01) * per_step;
        let w = bias_rotation + vector3(rng, 0.003);
        let v = bias_translation + vector3(rng, 0.005);
        let sigma = if mono {
            0.012 * per_step + normal(rng, 0.002)
        } else {
            0.0
        };
        Sim3::exp(&Vector7::from_column_slice(&[
            w.x, w.y, w.z, v.x, v.y, v.z, sigma,
        ]))
    };
    let mut edges = Vec::new();
    let mut odometry = Vec::new();
    for k in 0..n - 1 {
        let z = noisy(&mut rng) * truth[k + 1] * truth[k].inverse();
        odometry.push(z);
        edges.push(GraphEdge {
            i: k,
            j: k + 1,
            measurement: z.to_storage(),
            kind: GraphEdgeKind::SpanningTree,
        });
    }
    for k in 0..n - 2 {
        let z = noisy(&mut rng) * truth[k + 2] * truth[k].inverse();
        edges.push(GraphEdge {
            i: k,
            j: k + 2,
            measurement: z.to_storage(),
            kind: GraphEdgeKind::Covisibility,
        });
    }
    edges.push(GraphEdge {
        i: n - 1,
        j: 0,
        measurement: (truth[0] * truth[n - 1].inverse()).to_storage(),
        kind: GraphEdgeKind::Loop,
    });
    let mut poses = vec![truth[0]];
    for z in &odometry {
        let last = *poses.last().expect("poses start with the fixed keyframe");
        poses.push(*z * last);
    }
    LoopScene {
        truth,
        input: PoseGraphInput {
            poses: poses.iter().map(Sim3::to_storage).collect(),
            fixed: 0,
            fix_scale: !mono,
            edges,
            sim3_maps: Sim3Maps::G2o,
        },
    }
}
