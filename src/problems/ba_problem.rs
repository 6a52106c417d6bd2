//! Builds the solver [`Problem`] of a bundle-adjustment scene ([`BaScene`]) for the `local_ba`
//! and `global_ba` tasks: one SE3 block per observing keyframe (fixed as asked), one
//! marginalisable R³ block per observed point, one binary projection edge per observation
//! (monocular or stereo, Ω = invσ²(octave)·I), and the per-edge bookkeeping the tasks need
//! (χ² threshold, depth test, write-back).

use std::sync::Arc;

use nalgebra::Vector3;

use super::ba_edges::{residual_chi2, Intrinsics, MonoProjection, StereoProjection};
use super::ba_types::{depth_in_camera, BaScene, PointStorage, PoseStorage};
use super::pose::solver_build_error;
use super::task::{orb_constants, TaskError};
use crate::geometry::SE3;
use crate::solver::lie::SE3Manifold;
use crate::solver::{
    Euclidean, Information, ParameterBlockId, Problem, ResidualBlockId, ResidualFunction,
    RobustKernel,
};

/// One observation's edge in the built problem.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SceneEdge {
    /// The residual block.
    pub id: ResidualBlockId,
    /// χ² outlier threshold (5.991 mono, 7.815 stereo).
    pub threshold: f64,
    /// Keyframe index in the scene.
    pub keyframe: usize,
    /// Point index in the scene.
    pub point: usize,
}

/// A scene turned into a solver problem.
#[derive(Debug)]
pub(crate) struct SceneProblem {
    /// The problem.
    pub problem: Problem,
    /// Per scene keyframe: its block, `None` when it observes nothing.
    pub keyframe_blocks: Vec<Option<ParameterBlockId>>,
    /// Per scene point: its block, `None` when nothing observes it.
    pub point_blocks: Vec<Option<ParameterBlockId>>,
    /// Per scene observation: its edge.
    pub edges: Vec<SceneEdge>,
    /// Per scene keyframe: held fixed.
    pub fixed: Vec<bool>,
}

impl SceneProblem {
    /// Builds the problem; `kernel(stereo)` gives each edge's robust kernel.
    pub fn build(
        scene: &BaScene,
        fixed: Vec<bool>,
        kernel: impl Fn(bool) -> RobustKernel,
    ) -> Result<Self, TaskError> {
        let mut observed_keyframes = vec![false; scene.keyframes.len()];
        let mut observed_points = vec![false; scene.points.len()];
        for o in &scene.observations {
            observed_keyframes[o.keyframe] = true;
            observed_points[o.point] = true;
        }
        let mut problem = Problem::new();
        let se3: Arc<SE3Manifold> = Arc::new(SE3Manifold);
        let r3: Arc<Euclidean> = Arc::new(Euclidean(3));
        let mut keyframe_blocks = Vec::with_capacity(scene.keyframes.len());
        for (k, pose) in scene.keyframes.iter().enumerate() {
            if !observed_keyframes[k] {
                keyframe_blocks.push(None);
                continue;
            }
            let id = problem
                .add_parameter_block(pose, se3.clone())
                .map_err(solver_build_error)?;
            problem.set_fixed(id, fixed[k]);
            keyframe_blocks.push(Some(id));
        }
        let mut point_blocks = Vec::with_capacity(scene.points.len());
        for (p, point) in scene.points.iter().enumerate() {
            if !observed_points[p] {
                point_blocks.push(None);
                continue;
            }
            let id = problem
                .add_parameter_block(point, r3.clone())
                .map_err(solver_build_error)?;
            problem.set_marginalizable(id, true);
            point_blocks.push(Some(id));
        }
        let intrinsics = Intrinsics::from(&scene.camera);
        let mut edges = Vec::with_capacity(scene.observations.len());
        for o in &scene.observations {
            let (Some(pose_id), Some(point_id)) =
                (keyframe_blocks[o.keyframe], point_blocks[o.point])
            else {
                // Both are observed by this very observation, so both blocks exist.
                return Err(solver_build_error(
                    crate::solver::ProblemError::UnknownParameterBlock(o.point),
                ));
            };
            let (function, threshold): (Box<dyn ResidualFunction>, f64) = match o.u_right {
                None => (
                    Box::new(MonoProjection {
                        observed: [o.u, o.v],
                        intrinsics,
                    }),
                    orb_constants::CHI2_MONO,
                ),
                Some(ur) => (
                    Box::new(StereoProjection {
                        observed: [o.u, o.v, ur],
                        intrinsics,
                    }),
                    orb_constants::CHI2_STEREO,
                ),
            };
            let id = problem
                .add_residual_block(
                    function,
                    Information::Isotropic(scene.inv_sigma2[o.octave]),
                    kernel(o.u_right.is_some()),
                    &[point_id, pose_id],
                )
                .map_err(solver_build_error)?;
            edges.push(SceneEdge {
                id,
                threshold,
                keyframe: o.keyframe,
                point: o.point,
            });
        }
        Ok(SceneProblem {
            problem,
            keyframe_blocks,
            point_blocks,
            edges,
            fixed,
        })
    }

    /// Depth of the edge's point in its keyframe at the current estimate.
    pub fn depth(&self, edge: &SceneEdge) -> f64 {
        let (Some(pose), Some(point)) = (
            self.keyframe_blocks[edge.keyframe],
            self.point_blocks[edge.point],
        ) else {
            return f64::NAN;
        };
        let pose = SE3::from_storage(self.problem.parameters(pose));
        let p = self.problem.parameters(point);
        depth_in_camera(&pose, &Vector3::new(p[0], p[1], p[2]))
    }

    /// ORB-SLAM2's bad-edge test: χ² above the threshold or depth ≤ 0 (NaN depth counts as bad).
    pub fn is_bad(&self, edge: &SceneEdge) -> bool {
        let depth = self.depth(edge);
        residual_chi2(&self.problem, edge.id) > edge.threshold || depth.is_nan() || depth <= 0.0
    }

    /// Holds fixed, for the next solve, every free block none of whose edges is active (g2o's
    /// `initializeOptimization(0)` leaves such vertices out); returns the blocks so changed.
    pub fn fix_blocks_without_active_edges(&mut self) -> Vec<ParameterBlockId> {
        let blocks = self.problem.parameter_blocks().len();
        let mut active = vec![false; blocks];
        for block in self.problem.residual_blocks() {
            if block.active {
                for p in &block.parameters {
                    active[p.0] = true;
                }
            }
        }
        let mut changed = Vec::new();
        for (i, is_active) in active.iter().enumerate() {
            if !is_active && !self.problem.parameter_blocks()[i].fixed {
                self.problem.set_fixed(ParameterBlockId(i), true);
                changed.push(ParameterBlockId(i));
            }
        }
        changed
    }

    /// Number of active edges.
    pub fn active_edges(&self) -> usize {
        self.problem
            .residual_blocks()
            .iter()
            .filter(|b| b.active)
            .count()
    }

    /// Keyframe poses and points at the current estimate; fixed keyframes and unobserved
    /// keyframes or points are copied from `scene` unchanged.
    pub fn write_back(&self, scene: &BaScene) -> (Vec<PoseStorage>, Vec<PointStorage>) {
        let keyframes = scene
            .keyframes
            .iter()
            .enumerate()
            .map(|(k, original)| match self.keyframe_blocks[k] {
                Some(id) if !self.fixed[k] => {
                    let mut pose = [0.0; 7];
                    pose.copy_from_slice(self.problem.parameters(id));
                    pose
                }
                _ => *original,
            })
            .collect();
        let points = scene
            .points
            .iter()
            .enumerate()
            .map(|(p, original)| match self.point_blocks[p] {
                Some(id) => {
                    let mut point = [0.0; 3];
                    point.copy_from_slice(self.problem.parameters(id));
                    point
                }
                None => *original,
            })
            .collect();
        (keyframes, points)
    }

    /// Vertices in the problem (keyframes and points with blocks).
    pub fn vertex_count(&self) -> usize {
        self.problem.parameter_blocks().len()
    }
}
