//! The two loop pose-graph tasks over keyframe poses: `essential_graph` (ORB-SLAM2's
//! `OptimizeEssentialGraph`, a Sim(3) pose graph, orbslam2-problems.md §3.5) and
//! `rotation_graph` (the SO(3)-only graph proposed in §3.6), their shared plain input
//! ([`PoseGraphInput`]), the recovery helpers (corrected SE(3) poses, map-point re-anchoring,
//! rotation result → essential-graph initial guess) and the export to g2o text.
//!
//! # Essential graph
//! Vertices `S_iw` (world → camera, `S·X = s R X + t`; s = 1 and `fix_scale` for stereo /
//! RGB-D), the loop keyframe fixed, one 7-d edge per (i, j) with measurement `S_ji`:
//! `e = log(S_ji·S_iw·S_jw⁻¹)` in `[ω, υ, σ]` order, Ω = I₇, no kernel, one round of 20
//! iterations with g2o's LM and λ₀ = 1e-16 (the configuration defaults).
//!
//! Analytic Jacobians for the left updates `S ← exp(δ)·S`, with `E = S_ji·S_iw·S_jw⁻¹`:
//! - `S_iw ← exp(δ)S_iw` gives `E ← E·exp(Ad(S_jw·S_iw⁻¹)·δ)`, so `J_i = J_r⁻¹(e)·Ad(S_jw·S_iw⁻¹)`;
//! - `S_jw ← exp(δ)S_jw` gives `E ← E·exp(−δ)`, so `J_j = −J_r⁻¹(e)`;
//!
//! where `J_r⁻¹` is the inverse right Jacobian of Sim(3) ([`sim3_right_jacobian_inverse`]).
//! With `fix_scale` the σ columns are zero, as central differences through the fixed-scale
//! manifold give: H is then singular along every vertex's σ direction, which LM's λ and
//! dogleg's damping absorb while plain Gauss-Newton's Cholesky fails (§3.5 scale note; the
//! task then reports [`TaskOutcome::SolverFailed`] and the last accepted poses).
//! `numeric_jacobians` selects g2o's central differences with h = 1e-9 instead.
//!
//! Sim(3) maps: by default ([`Sim3Maps::G2o`]) the residual uses g2o's bundled `log` and the
//! update g2o's bundled `exp`, as ORB-SLAM2 (including the small-angle coefficient bug of its
//! copy, see [`crate::geometry`]); the analytic Jacobians are those of the exact maps, which
//! agree with g2o's except inside that bug's branch. [`Sim3Maps::Exact`] uses the exact maps.
//! The bug matters for monocular graphs: near the optimum the relative errors have small
//! rotations and non-zero σ, exactly the broken branch, so g2o's log under-reports their
//! translation part. On a synthetic 300-keyframe loop (`tests/tasks_graph.rs`) every method
//! reaches the same optimum with the exact maps (mean centre error 1.38 → 0.063 m), while
//! with g2o's maps the methods stop at 0.107–0.145 m and Ceres-style LM stalls near the start
//! (≈ 1.1 m). Choose `"sim3_maps": "exact"` in the input unless faithfulness to ORB-SLAM2 is
//! the point. Stereo / RGB-D graphs (σ = 0 everywhere) are unaffected.
//!
//! # Rotation graph
//! Vertices `R_iw ∈ SO(3)` (the rotations of the same `S_iw`), `R ← Exp(δ)·R`, residual
//! `e = Log(R_ji·R_iw·R_jwᵀ)` with the rotations of the same edge measurements, Ω = I₃, loop
//! keyframe fixed, 20 iterations, λ₀ = 1e-16. Jacobians: `J_i = J_r⁻¹(e)·R_jw·R_iwᵀ`,
//! `J_j = −J_r⁻¹(e)`. [`essential_graph_guess_from_rotations`] replaces the rotations of an
//! essential-graph input by the result and **keeps every camera centre** (translations are
//! recomputed so that the centre `−Rᵀt/s` is unchanged), scale untouched.

use std::fmt::Write as _;
use std::sync::Arc;

use nalgebra::{DMatrix, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::posegraph::{to_g2o_string, Edge, PoseDimension, PoseGraph, Vertex};
use super::sim3::{differentiation_for, input_error, outcome_of, sim3_from_input, Sim3Maps};
use super::task::{
    run_round, Task, TaskControl, TaskCounts, TaskError, TaskKind, TaskOutcome, TaskReport,
    TaskSolverConfig, TaskTimer,
};
use crate::geometry::{hat, Matrix7, Sim3, Vector7, SE3, SO3};
use crate::solver::lie::SO3Manifold;
use crate::solver::{
    write_row_major, Differentiation, Information, JacobianSlots, ParameterBlockId, Problem,
    ResidualFunction,
};

/// Why an edge is in the essential graph (for reporting; all kinds are solved alike).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GraphEdgeKind {
    /// A new loop connection (measurement from the corrected poses).
    Loop,
    /// Keyframe → its spanning-tree parent.
    SpanningTree,
    /// A loop edge of an earlier loop closure.
    ExistingLoop,
    /// A strong covisibility edge (weight ≥ 100).
    Covisibility,
}

/// One edge between keyframes `i` and `j` (indices into [`PoseGraphInput::poses`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphEdge {
    /// Vertex 0 of the g2o edge.
    pub i: usize,
    /// Vertex 1 of the g2o edge.
    pub j: usize,
    /// The measurement `S_ji = S_jw·S_iw⁻¹`, storage `[tx, ty, tz, qx, qy, qz, qw, s]`.
    pub measurement: [f64; 8],
    /// Why the edge exists.
    pub kind: GraphEdgeKind,
}

/// The input of both loop pose-graph tasks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseGraphInput {
    /// Initial keyframe poses `S_iw`, storage `[tx, ty, tz, qx, qy, qz, qw, s]`.
    pub poses: Vec<[f64; 8]>,
    /// Index of the fixed (loop) keyframe.
    pub fixed: usize,
    /// Keep every scale constant (stereo / RGB-D).
    pub fix_scale: bool,
    /// The edges.
    pub edges: Vec<GraphEdge>,
    /// Which Sim(3) exponential / logarithm the essential graph uses (default g2o's).
    #[serde(default)]
    pub sim3_maps: Sim3Maps,
}

/// The input of the `essential_graph` task.
pub type EssentialGraphInput = PoseGraphInput;
/// The input of the `rotation_graph` task (only the rotations of poses and measurements are
/// used).
pub type RotationGraphInput = PoseGraphInput;

/// The validated Sim(3) values of a [`PoseGraphInput`].
struct ParsedGraph {
    poses: Vec<Sim3>,
    measurements: Vec<Sim3>,
}

impl PoseGraphInput {
    fn parse(&self, task: TaskKind) -> Result<ParsedGraph, TaskError> {
        let poses = self
            .poses
            .iter()
            .enumerate()
            .map(|(k, p)| sim3_from_input(task, || format!("poses[{k}]"), p))
            .collect::<Result<Vec<_>, _>>()?;
        let n = poses.len();
        if self.fixed >= n {
            return Err(input_error(
                task,
                "fixed".into(),
                format!("index {} out of range ({n} poses)", self.fixed),
            ));
        }
        let mut measurements = Vec::with_capacity(self.edges.len());
        for (k, edge) in self.edges.iter().enumerate() {
            for (name, index) in [("i", edge.i), ("j", edge.j)] {
                if index >= n {
                    return Err(input_error(
                        task,
                        format!("edges[{k}].{name}"),
                        format!("pose index {index} out of range ({n} poses)"),
                    ));
                }
            }
            if edge.i == edge.j {
                return Err(input_error(
                    task,
                    format!("edges[{k}]"),
                    format!("connects pose {} to itself", edge.i),
                ));
            }
            measurements.push(sim3_from_input(
                task,
                || format!("edges[{k}].measurement"),
                &edge.measurement,
            )?);
        }
        Ok(ParsedGraph {
            poses,
            measurements,
        })
    }

    /// Checks indices and values (errors name the field, e.g. `edges[3].j`).
    pub fn validate(&self, task: TaskKind) -> Result<(), TaskError> {
        self.parse(task).map(|_| ())
    }
}

/// The output of the `essential_graph` task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EssentialGraphOutput {
    /// Optimised `S_iw`, storage `[tx, ty, tz, qx, qy, qz, qw, s]`.
    pub poses: Vec<[f64; 8]>,
    /// The corrected rigid poses `T_iw = [R | t/s]`, storage `[tx, ty, tz, qx, qy, qz, qw]`.
    pub corrected: Vec<[f64; 7]>,
}

/// The output of the `rotation_graph` task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RotationGraphOutput {
    /// Optimised `R_iw`, storage `[qx, qy, qz, qw]`.
    pub rotations: Vec<[f64; 4]>,
}

/// The Sim(3) `ad` matrix for tangent `[ω, υ, σ]`:
/// `[[ [ω]×, 0, 0 ], [ [υ]×, [ω]× + σI, −υ ], [0, 0, 0]]`, so that `ad_x·y = [x, y]`.
pub fn sim3_ad(xi: &Vector7<f64>) -> Matrix7<f64> {
    let omega = Vector3::new(xi[0], xi[1], xi[2]);
    let upsilon = Vector3::new(xi[3], xi[4], xi[5]);
    let sigma = xi[6];
    let mut ad = Matrix7::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat(&omega));
    ad.fixed_view_mut::<3, 3>(3, 0).copy_from(&hat(&upsilon));
    ad.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(hat(&omega) + Matrix3::identity() * sigma));
    ad.fixed_view_mut::<3, 1>(3, 6).copy_from(&(-upsilon));
    ad
}

/// The right Jacobian of Sim(3), `exp(ξ + δ) ≈ exp(ξ)·exp(J_r(ξ)·δ)`, summed as its power
/// series `Σ (−ad_ξ)ᵏ/(k+1)!` (an entire function: converges for every ξ) until the terms
/// fall below 1e-17 relative.
pub fn sim3_right_jacobian(xi: &Vector7<f64>) -> Matrix7<f64> {
    let minus_ad = -sim3_ad(xi);
    let mut term = Matrix7::identity();
    let mut sum = Matrix7::identity();
    for k in 1..200 {
        term = term * minus_ad / (k as f64 + 1.0);
        sum += term;
        if term.abs().max() <= 1e-17 * sum.abs().max() {
            break;
        }
    }
    sum
}

/// The inverse right Jacobian of Sim(3): `log(exp(ξ)·exp(δ)) ≈ ξ + J_r⁻¹(ξ)·δ`; `None` where
/// `J_r` is singular (rotation angle a non-zero multiple of 2π).
pub fn sim3_right_jacobian_inverse(xi: &Vector7<f64>) -> Option<Matrix7<f64>> {
    sim3_right_jacobian(xi).try_inverse()
}

/// The essential-graph edge `e = log(S_ji·S_iw·S_jw⁻¹)` (g2o `EdgeSim3`) over `[S_iw, S_jw]`.
#[derive(Clone, Debug)]
pub struct Sim3RelativeEdge {
    /// The measurement `S_ji`.
    pub measurement: Sim3,
    /// Which logarithm the residual uses.
    pub maps: Sim3Maps,
    /// Zero the σ columns of the Jacobians.
    pub fix_scale: bool,
    /// Analytic or numeric Jacobians.
    pub differentiation: Differentiation,
}

impl ResidualFunction for Sim3RelativeEdge {
    fn residual_size(&self) -> usize {
        7
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let s_iw = Sim3::from_storage(params[0]);
        let s_jw = Sim3::from_storage(params[1]);
        let error = self.measurement * s_iw * s_jw.inverse();
        let e = self.maps.log(&error);
        residual[..7].copy_from_slice(e.as_slice());
        if !e.iter().all(|v| v.is_finite()) {
            return false;
        }
        if let Some(slots) = jacobians {
            let Some(jr_inv) = sim3_right_jacobian_inverse(&e) else {
                return false;
            };
            let mut jj = -jr_inv;
            let mut ji = jr_inv * (s_jw * s_iw.inverse()).adjoint();
            if self.fix_scale {
                ji.column_mut(6).fill(0.0);
                jj.column_mut(6).fill(0.0);
            }
            if let Some(out) = slots[0].as_deref_mut() {
                write_row_major(&ji, out);
            }
            if let Some(out) = slots[1].as_deref_mut() {
                write_row_major(&jj, out);
            }
        }
        true
    }

    fn differentiation(&self) -> Differentiation {
        self.differentiation
    }
}

/// The rotation-graph edge `e = Log(R_ji·R_iw·R_jwᵀ)` over `[R_iw, R_jw]`.
#[derive(Clone, Debug)]
pub struct So3RelativeEdge {
    /// The measurement `R_ji`.
    pub measurement: SO3,
    /// Analytic or numeric Jacobians.
    pub differentiation: Differentiation,
}

impl ResidualFunction for So3RelativeEdge {
    fn residual_size(&self) -> usize {
        3
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let r_iw = SO3Manifold::from_storage(params[0]);
        let r_jw = SO3Manifold::from_storage(params[1]);
        let e = (self.measurement * r_iw * r_jw.inverse()).log();
        residual[..3].copy_from_slice(e.as_slice());
        if !e.iter().all(|v| v.is_finite()) {
            return false;
        }
        if let Some(slots) = jacobians {
            let jr_inv = SO3::right_jacobian_inverse(&e);
            if let Some(out) = slots[0].as_deref_mut() {
                let ji = jr_inv * (r_jw * r_iw.inverse()).matrix();
                write_row_major(&ji, out);
            }
            if let Some(out) = slots[1].as_deref_mut() {
                write_row_major(&(-jr_inv), out);
            }
        }
        true
    }

    fn differentiation(&self) -> Differentiation {
        self.differentiation
    }
}

/// The first N stored values of a parameter block.
fn copy_storage<const N: usize>(values: &[f64]) -> [f64; N] {
    let mut out = [0.0; N];
    out.copy_from_slice(&values[..N]);
    out
}

fn build_error(task: TaskKind) -> impl Fn(crate::solver::ProblemError) -> TaskError {
    move |e| {
        input_error(
            task,
            "edges".into(),
            format!("cannot build the problem: {e}"),
        )
    }
}

/// Runs the single round of a pose-graph task over an already built problem; returns the
/// rounds, whether the result may be used, and the outcome.
fn run_single_round(
    task: TaskKind,
    problem: &mut Problem,
    config: &TaskSolverConfig,
    control: &TaskControl,
) -> Result<(Vec<super::task::RoundReport>, TaskOutcome), TaskError> {
    let iterations = config.iterations_for(task);
    let round = run_round(
        problem,
        &config.solver_options(task, iterations[0]),
        control,
    )?;
    let outcome = outcome_of(round.termination);
    Ok((vec![round], outcome))
}

/// The `essential_graph` task (`Optimizer::OptimizeEssentialGraph`).
#[derive(Clone, Copy, Debug, Default)]
pub struct EssentialGraphTask;

impl Task for EssentialGraphTask {
    const KIND: TaskKind = TaskKind::EssentialGraph;
    type Input = EssentialGraphInput;
    type Output = EssentialGraphOutput;

    fn solve(
        input: &PoseGraphInput,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(EssentialGraphOutput, TaskReport), TaskError> {
        let task = Self::KIND;
        config.validate(task)?;
        let timer = TaskTimer::start();
        let graph = input.parse(task)?;
        let mut problem = Problem::new();
        let manifold = input.sim3_maps.manifold(input.fix_scale);
        let mut ids: Vec<ParameterBlockId> = Vec::with_capacity(graph.poses.len());
        // The validated input values are used verbatim, so the fixed keyframe comes back bit
        // for bit (Sim3::from_storage normalises the quaternion at every evaluation).
        for pose in &input.poses {
            ids.push(
                problem
                    .add_parameter_block(pose, Arc::clone(&manifold))
                    .map_err(build_error(task))?,
            );
        }
        problem.set_fixed(ids[input.fixed], true);
        let kernel = config.kernel(None);
        let differentiation = differentiation_for(config);
        for (edge, measurement) in input.edges.iter().zip(&graph.measurements) {
            let function = Sim3RelativeEdge {
                measurement: *measurement,
                maps: input.sim3_maps,
                fix_scale: input.fix_scale,
                differentiation,
            };
            problem
                .add_residual_block(
                    Box::new(function),
                    Information::Identity,
                    kernel,
                    &[ids[edge.i], ids[edge.j]],
                )
                .map_err(build_error(task))?;
        }
        let counts = TaskCounts {
            vertices: ids.len(),
            edges: input.edges.len(),
            inliers: input.edges.len(),
            outliers: 0,
        };
        let (rounds, outcome) = if input.edges.is_empty() {
            (Vec::new(), TaskOutcome::TooFewConstraints)
        } else {
            run_single_round(task, &mut problem, config, control)?
        };
        // The last accepted estimate (the initial one when the first step already failed).
        let poses: Vec<[f64; 8]> = ids
            .iter()
            .map(|id| copy_storage(problem.parameters(*id)))
            .collect();
        let output = EssentialGraphOutput {
            corrected: poses
                .iter()
                .map(|s| Sim3::from_storage(s).to_se3().to_storage())
                .collect(),
            poses,
        };
        let report = TaskReport::new(task, config, &timer, rounds, counts, outcome);
        Ok((output, report))
    }
}

/// The `rotation_graph` task (orbslam2-problems.md §3.6 proposal).
#[derive(Clone, Copy, Debug, Default)]
pub struct RotationGraphTask;

impl Task for RotationGraphTask {
    const KIND: TaskKind = TaskKind::RotationGraph;
    type Input = RotationGraphInput;
    type Output = RotationGraphOutput;

    fn solve(
        input: &PoseGraphInput,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(RotationGraphOutput, TaskReport), TaskError> {
        let task = Self::KIND;
        config.validate(task)?;
        let timer = TaskTimer::start();
        let graph = input.parse(task)?;
        let mut problem = Problem::new();
        let manifold = Arc::new(SO3Manifold);
        let initial: Vec<[f64; 4]> = input.poses.iter().map(|s| copy_storage(&s[3..7])).collect();
        let mut ids = Vec::with_capacity(initial.len());
        for rotation in &initial {
            ids.push(
                problem
                    .add_parameter_block(rotation, manifold.clone())
                    .map_err(build_error(task))?,
            );
        }
        problem.set_fixed(ids[input.fixed], true);
        let kernel = config.kernel(None);
        let differentiation = differentiation_for(config);
        for (edge, measurement) in input.edges.iter().zip(&graph.measurements) {
            let function = So3RelativeEdge {
                measurement: measurement.rotation(),
                differentiation,
            };
            problem
                .add_residual_block(
                    Box::new(function),
                    Information::Identity,
                    kernel,
                    &[ids[edge.i], ids[edge.j]],
                )
                .map_err(build_error(task))?;
        }
        let counts = TaskCounts {
            vertices: ids.len(),
            edges: input.edges.len(),
            inliers: input.edges.len(),
            outliers: 0,
        };
        let (rounds, outcome) = if input.edges.is_empty() {
            (Vec::new(), TaskOutcome::TooFewConstraints)
        } else {
            run_single_round(task, &mut problem, config, control)?
        };
        let rotations = ids
            .iter()
            .map(|id| copy_storage(problem.parameters(*id)))
            .collect();
        let report = TaskReport::new(task, config, &timer, rounds, counts, outcome);
        Ok((RotationGraphOutput { rotations }, report))
    }
}

/// ORB-SLAM2's map-point correction after the essential graph:
/// `X' = (S_rw^opt)⁻¹·(S_rw^init·X)` for a point whose reference keyframe r had `initial` and
/// now has `optimised`.
pub fn reanchor_point(initial: &Sim3, optimised: &Sim3, point: &Vector3<f64>) -> Vector3<f64> {
    optimised
        .inverse()
        .transform_point(&initial.transform_point(point))
}

/// A map point and the index of its reference keyframe, for [`reanchor_points`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AnchoredPoint {
    /// Index into the graph's poses of the keyframe the point moves with.
    pub reference: usize,
    /// World position before the correction.
    pub position: [f64; 3],
}

/// Re-anchors every point with [`reanchor_point`], using the initial poses of `input` and
/// the optimised ones of `output`.
pub fn reanchor_points(
    input: &EssentialGraphInput,
    output: &EssentialGraphOutput,
    points: &[AnchoredPoint],
) -> Result<Vec<[f64; 3]>, TaskError> {
    let task = TaskKind::EssentialGraph;
    if output.poses.len() != input.poses.len() {
        return Err(input_error(
            task,
            "output.poses".into(),
            format!(
                "{} poses, the input has {}",
                output.poses.len(),
                input.poses.len()
            ),
        ));
    }
    points
        .iter()
        .enumerate()
        .map(|(k, point)| {
            let r = point.reference;
            if r >= input.poses.len() {
                return Err(input_error(
                    task,
                    format!("points[{k}].reference"),
                    format!("pose index {r} out of range ({} poses)", input.poses.len()),
                ));
            }
            let initial = sim3_from_input(task, || format!("poses[{r}]"), &input.poses[r])?;
            let optimised =
                sim3_from_input(task, || format!("output.poses[{r}]"), &output.poses[r])?;
            let moved = reanchor_point(&initial, &optimised, &Vector3::from(point.position));
            Ok([moved.x, moved.y, moved.z])
        })
        .collect()
}

/// An essential-graph initial guess from a rotation-graph result: each `S_iw = (R, t, s)`
/// gets the optimised rotation R′ and the translation `t′ = −s·R′·c` that keeps its camera
/// centre `c = −Rᵀt/s`; scales, edges and the fixed keyframe are unchanged.
pub fn essential_graph_guess_from_rotations(
    input: &PoseGraphInput,
    rotations: &RotationGraphOutput,
) -> Result<PoseGraphInput, TaskError> {
    let task = TaskKind::RotationGraph;
    if rotations.rotations.len() != input.poses.len() {
        return Err(input_error(
            task,
            "rotations".into(),
            format!(
                "{} rotations for {} poses",
                rotations.rotations.len(),
                input.poses.len()
            ),
        ));
    }
    let mut guess = input.clone();
    for (k, (pose, rotation)) in guess.poses.iter_mut().zip(&rotations.rotations).enumerate() {
        let s = sim3_from_input(task, || format!("poses[{k}]"), pose)?;
        if !rotation.iter().all(|v| v.is_finite()) || rotation.iter().all(|v| *v == 0.0) {
            return Err(input_error(
                task,
                format!("rotations[{k}]"),
                format!("not a usable quaternion: {rotation:?}"),
            ));
        }
        let new_rotation = SO3Manifold::from_storage(rotation);
        let centre = -(s.rotation().inverse().rotate(&s.translation())) / s.scale();
        let translation = -(new_rotation.rotate(&centre)) * s.scale();
        *pose = Sim3::new(new_rotation, translation, s.scale()).to_storage();
    }
    Ok(guess)
}

/// Shortest round-trip formatting of a list of numbers, space separated, each preceded by a
/// space.
fn push_numbers(out: &mut String, values: &[f64]) {
    for v in values {
        let _ = write!(out, " {v}");
    }
}

/// The essential graph as g2o text: `VERTEX_SIM3:QUAT id tx ty tz qx qy qz qw s` per pose
/// (`S_iw`, world → camera, id = pose index), `FIX id` for the loop keyframe, and
/// `EDGE_SIM3:QUAT i j tx ty tz qx qy qz qw s` + the 28 upper-triangular entries of Ω = I₇
/// per edge, the measurement being `S_ji` with error `log(S_ji·S_iw·S_jw⁻¹)` (g2o's
/// `EdgeSim3` convention, vertex 0 = i). `fix_scale`, the edge kinds and the Sim(3) maps are
/// not representable and are left out. (g2o's own `VERTEX_SIM3:EXPMAP` stores the log of the
/// inverse; the `:QUAT` tags here store the group elements directly.)
pub fn to_g2o(input: &EssentialGraphInput) -> String {
    let mut out = String::new();
    for (id, pose) in input.poses.iter().enumerate() {
        let _ = write!(out, "VERTEX_SIM3:QUAT {id}");
        push_numbers(&mut out, pose);
        out.push('\n');
    }
    let _ = writeln!(out, "FIX {}", input.fixed);
    for edge in &input.edges {
        let _ = write!(out, "EDGE_SIM3:QUAT {} {}", edge.i, edge.j);
        push_numbers(&mut out, &edge.measurement);
        for r in 0..7 {
            for c in r..7 {
                out.push_str(if r == c { " 1" } else { " 0" });
            }
        }
        out.push('\n');
    }
    out
}

/// The rotation graph as a standard SE(3) g2o graph that slamopt's (and g2o's) readers load:
/// `VERTEX_SE3:QUAT` with the camera-to-world rotation `R_wi = R_iwᵀ` and zero translation,
/// `FIX` for the loop keyframe, and `EDGE_SE3:QUAT i j` with measurement `T_ij = R_jiᵀ` and
/// Ω = I₆. With every translation zero and consistent, the translations stay 0 and the
/// rotation part of g2o's error `log(T_ij⁻¹·X_i⁻¹·X_j) = Log(R_ji·R_iw·R_jwᵀ)` is exactly this
/// task's residual (with the `log` residual convention; g2o's own `EdgeSE3` uses the
/// quaternion vector ≈ ω/2 instead).
pub fn rotation_graph_to_g2o(input: &RotationGraphInput) -> String {
    let rotation_of = |storage: &[f64; 8]| SO3Manifold::from_storage(&storage[3..7]);
    let vertices = input
        .poses
        .iter()
        .enumerate()
        .map(|(id, pose)| Vertex {
            id,
            estimate: SE3::new(rotation_of(pose).inverse(), Vector3::zeros())
                .to_storage()
                .to_vec(),
        })
        .collect();
    let edges = input
        .edges
        .iter()
        .map(|edge| Edge {
            from: edge.i,
            to: edge.j,
            measurement: SE3::new(rotation_of(&edge.measurement).inverse(), Vector3::zeros())
                .to_storage()
                .to_vec(),
            information: DMatrix::identity(6, 6),
        })
        .collect();
    let graph = PoseGraph {
        dimension: PoseDimension::Three,
        vertices,
        edges,
        fixed: vec![input.fixed],
        initialised_vertices: 0,
    };
    to_g2o_string(&graph)
}

#[cfg(test)]
mod tests {
    use super::super::sim3::jacobian_check::{analytic, assert_close, numeric};
    use super::*;
    use crate::solver::Manifold;

    fn pose(w: [f64; 3], t: [f64; 3], s: f64) -> Sim3 {
        Sim3::new(SO3::exp(&Vector3::from(w)), Vector3::from(t), s)
    }

    #[test]
    fn right_jacobian_matches_finite_differences() {
        for xi in [
            Vector7::from_column_slice(&[0.3, -0.2, 0.5, 1.0, -0.5, 0.2, 0.3]),
            Vector7::from_column_slice(&[1e-7, 0.0, 2e-7, 0.1, 0.2, 0.3, -1e-6]),
            Vector7::from_column_slice(&[2.0, 0.5, -1.0, 3.0, 1.0, -2.0, -0.7]),
        ] {
            let jr = sim3_right_jacobian(&xi);
            let base = Sim3::exp(&xi);
            let h = 1e-6;
            for k in 0..7 {
                let mut d = Vector7::zeros();
                d[k] = h;
                // exp(ξ)·exp(J_r δ) = exp(ξ + δ)  ⇔  J_r δ ≈ log(exp(ξ)⁻¹·exp(ξ + δ)).
                let plus = (base.inverse() * Sim3::exp(&(xi + d))).log();
                let minus = (base.inverse() * Sim3::exp(&(xi - d))).log();
                let column = (plus - minus) / (2.0 * h);
                assert!(
                    (column - jr.column(k)).norm() < 1e-6,
                    "ξ = {xi:?}, column {k}: {column} vs {}",
                    jr.column(k)
                );
            }
            let inverse = sim3_right_jacobian_inverse(&xi).unwrap();
            assert!((inverse * jr - Matrix7::identity()).abs().max() < 1e-10);
        }
    }

    #[test]
    fn ad_is_the_lie_bracket_and_exponentiates_to_the_adjoint() {
        let x = Vector7::from_column_slice(&[0.3, -0.2, 0.5, 1.0, -0.5, 0.2, 0.3]);
        // exp(ad_x) = Ad(exp(x)).
        let mut term = Matrix7::identity();
        let mut sum = Matrix7::identity();
        for k in 1..60 {
            term = term * sim3_ad(&x) / k as f64;
            sum += term;
        }
        assert!((sum - Sim3::exp(&x).adjoint()).abs().max() < 1e-10);
    }

    #[test]
    fn sim3_relative_jacobians_match_central_differences() {
        let s_iw = pose([0.1, 0.4, -0.2], [1.0, -2.0, 0.5], 1.3);
        let s_jw = pose([-0.3, 0.2, 0.1], [0.5, 1.0, -1.5], 0.8);
        // A measurement near and one far from the current relative pose.
        for noise in [
            [0.01, -0.02, 0.01, 0.05, 0.02, -0.03, 0.02],
            [0.4, -0.3, 0.6, 1.0, -2.0, 0.5, 0.4],
        ] {
            let z = Sim3::exp(&Vector7::from_column_slice(&noise)) * s_jw * s_iw.inverse();
            for fix_scale in [false, true] {
                let f = Sim3RelativeEdge {
                    measurement: z,
                    maps: Sim3Maps::Exact,
                    fix_scale,
                    differentiation: Differentiation::Analytic,
                };
                let manifold = Sim3Maps::Exact.manifold(fix_scale);
                let (xi, xj) = (s_iw.to_storage(), s_jw.to_storage());
                for block in 0..2 {
                    let a = analytic(&f, &[&xi, &xj], block, 7);
                    let n = numeric(&f, manifold.as_ref(), &[&xi, &xj], block, 1e-6);
                    assert_close(
                        &a,
                        &n,
                        1e-6,
                        &format!("block {block} fix_scale={fix_scale} noise={noise:?}"),
                    );
                }
            }
        }
    }

    #[test]
    fn so3_relative_jacobians_match_central_differences() {
        let r_iw = SO3::exp(&Vector3::new(0.3, -1.0, 0.4));
        let r_jw = SO3::exp(&Vector3::new(-0.5, 0.2, 1.1));
        for noise in [[0.01, 0.02, -0.01], [0.8, -0.5, 0.9]] {
            let z = SO3::exp(&Vector3::from(noise)) * r_jw * r_iw.inverse();
            let f = So3RelativeEdge {
                measurement: z,
                differentiation: Differentiation::Analytic,
            };
            let (xi, xj) = (
                SO3Manifold::to_storage(&r_iw),
                SO3Manifold::to_storage(&r_jw),
            );
            for block in 0..2 {
                let a = analytic(&f, &[&xi, &xj], block, 3);
                let n = numeric(&f, &SO3Manifold as &dyn Manifold, &[&xi, &xj], block, 1e-6);
                assert_close(&a, &n, 1e-6, &format!("block {block}"));
            }
        }
    }

    #[test]
    fn reanchoring_follows_the_reference_keyframe() {
        let initial = pose([0.1, 0.2, 0.3], [1.0, 0.0, 0.0], 1.0);
        let optimised = pose([0.15, 0.2, 0.25], [1.1, -0.1, 0.0], 1.2);
        let x = Vector3::new(0.5, -1.0, 4.0);
        let moved = reanchor_point(&initial, &optimised, &x);
        // The point keeps its coordinates in the reference camera (up to the scale change).
        let before = initial.transform_point(&x);
        let after = optimised.transform_point(&moved);
        assert!((before - after).norm() < 1e-12);
    }

    #[test]
    fn guess_from_rotations_keeps_camera_centres() {
        let s = pose([0.1, 0.2, 0.3], [1.0, 2.0, -1.0], 1.5);
        let input = PoseGraphInput {
            poses: vec![s.to_storage()],
            fixed: 0,
            fix_scale: false,
            edges: vec![],
            sim3_maps: Sim3Maps::G2o,
        };
        let new_rotation = SO3::exp(&Vector3::new(-0.2, 0.1, 0.4));
        let rotations = RotationGraphOutput {
            rotations: vec![SO3Manifold::to_storage(&new_rotation)],
        };
        let guess = essential_graph_guess_from_rotations(&input, &rotations).unwrap();
        let g = Sim3::from_storage(&guess.poses[0]);
        let centre = |p: &Sim3| -(p.rotation().inverse().rotate(&p.translation())) / p.scale();
        assert!((centre(&g) - centre(&s)).norm() < 1e-12);
        assert!((g.rotation().matrix() - new_rotation.matrix()).abs().max() < 1e-12);
        assert_eq!(g.scale(), s.scale());
    }

    #[test]
    fn bad_indices_name_the_field() {
        let s = Sim3::identity().to_storage();
        let input = PoseGraphInput {
            poses: vec![s, s],
            fixed: 0,
            fix_scale: false,
            edges: vec![GraphEdge {
                i: 0,
                j: 2,
                measurement: s,
                kind: GraphEdgeKind::SpanningTree,
            }],
            sim3_maps: Sim3Maps::G2o,
        };
        let err = input
            .validate(TaskKind::EssentialGraph)
            .unwrap_err()
            .to_string();
        assert!(err.contains("edges[0].j"), "{err}");
        let input = PoseGraphInput {
            fixed: 5,
            edges: vec![],
            ..input
        };
        let err = input
            .validate(TaskKind::RotationGraph)
            .unwrap_err()
            .to_string();
        assert!(err.contains("fixed"), "{err}");
    }
}
