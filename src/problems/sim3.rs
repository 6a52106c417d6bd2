//! The `sim3` task: ORB-SLAM2's `OptimizeSim3` (orbslam2-problems.md §3.4), the relative
//! similarity `S12` (camera 2 → camera 1) between the two keyframes of a loop candidate,
//! refined from matched map points seen in both.
//!
//! Per match there are two 2-d projection edges with Ω = invσ²(octave)·I₂ and Huber δ = √th2:
//! `e12 = x1 − K1·π(S12·P2)` and `e21 = x2 − K2·π(S12⁻¹·P1)`, π(p) = (x/z, y/z), no depth
//! test. The schedule is exactly ORB-SLAM2's: one round (5 iterations), then every pair with
//! χ² > th2 on either edge is removed; with fewer than 10 pairs left the call returns 0 inliers
//! and leaves S12 unchanged; otherwise a second round (10 iterations if any pair was removed,
//! else 5) with the kernels kept, and the pairs with both χ² ≤ th2 are the inliers.
//!
//! Differences from g2o, on purpose:
//! - Jacobians are analytic (derived below) unless `numeric_jacobians` asks for g2o's central
//!   differences with h = 1e-9.
//! - The χ² used for classification is recomputed at the round's final estimate; g2o reads its
//!   error cache, which lags one evaluation behind (§2.10).
//!
//! Sim(3) maps: with [`Sim3Maps::G2o`] (the default, as ORB-SLAM2) the vertex is updated with
//! g2o's bundled `exp` ([`crate::geometry::Sim3::exp_g2o`], small-angle coefficient bug
//! included); [`Sim3Maps::Exact`] uses the exact exponential. The projection edges need no log.
//!
//! With `fix_scale` the σ column of every Jacobian is zero, so Gauss-Newton's normal matrix is
//! singular: its Cholesky fails and the call reports [`TaskOutcome::SolverFailed`] with S12
//! unchanged (LM and dogleg are damped and work). Counts in the report: 1 vertex (the points
//! are constants of the edges, not fixed vertices as in g2o), 2 edges per match, inliers and
//! outliers counted in edges.

use std::sync::Arc;

use nalgebra::{Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::task::{
    run_round, Task, TaskControl, TaskCounts, TaskError, TaskKind, TaskOutcome, TaskReport,
    TaskSolverConfig, TaskTimer,
};
use crate::geometry::{hat, Sim3, Vector7};
use crate::solver::lie::{Sim3G2oManifold, Sim3Manifold};
use crate::solver::{
    write_row_major, Differentiation, Information, JacobianSlots, Manifold, ParameterBlockId,
    Problem, ResidualBlockId, ResidualFunction, Termination,
};

/// g2o's central-difference step (`base_binary_edge.hpp`, `base_unary_edge.hpp`).
pub const G2O_NUMERIC_STEP: f64 = 1e-9;

/// ORB-SLAM2's minimum number of correspondences left after outlier removal.
pub const MIN_CORRESPONDENCES: usize = 10;

/// Which Sim(3) exponential / logarithm the loop tasks use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sim3Maps {
    /// g2o's maps as bundled with ORB-SLAM2 (`Sim3::exp_g2o` / `Sim3::log_g2o`), faithful to
    /// ORB-SLAM2 including the small-angle coefficient bug.
    #[default]
    G2o,
    /// The exact, numerically stable maps (`Sim3::exp` / `Sim3::log`).
    Exact,
}

impl Sim3Maps {
    /// The vertex manifold: left update with this exponential, σ zeroed when `fix_scale`.
    pub fn manifold(self, fix_scale: bool) -> Arc<dyn Manifold> {
        match self {
            Sim3Maps::G2o => Arc::new(Sim3G2oManifold { fix_scale }),
            Sim3Maps::Exact => Arc::new(Sim3Manifold { fix_scale }),
        }
    }

    /// The logarithm `[ω, υ, σ]` with this convention.
    pub fn log(self, s: &Sim3) -> Vector7<f64> {
        match self {
            Sim3Maps::G2o => s.log_g2o(),
            Sim3Maps::Exact => s.log(),
        }
    }
}

/// The differentiation a loop-task edge uses: analytic, or g2o's numeric h = 1e-9.
pub fn differentiation_for(config: &TaskSolverConfig) -> Differentiation {
    if config.numeric_jacobians {
        Differentiation::Numeric {
            step: G2O_NUMERIC_STEP,
        }
    } else {
        Differentiation::Analytic
    }
}

/// Pinhole intrinsics of one keyframe (pixels): `u = fx·x/z + cx`, `v = fy·y/z + cy`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length x.
    pub fx: f64,
    /// Focal length y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

impl Intrinsics {
    /// `K·π(p)`.
    pub fn project(&self, p: &Vector3<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// `∂(K·π(p))/∂p`.
    pub fn projection_jacobian(&self, p: &Vector3<f64>) -> Matrix2x3<f64> {
        let inv_z = 1.0 / p.z;
        Matrix2x3::new(
            self.fx * inv_z,
            0.0,
            -self.fx * p.x * inv_z * inv_z,
            0.0,
            self.fy * inv_z,
            -self.fy * p.y * inv_z * inv_z,
        )
    }

    fn validate(&self, field: &str) -> Result<(), TaskError> {
        for (name, value, positive) in [
            ("fx", self.fx, true),
            ("fy", self.fy, true),
            ("cx", self.cx, false),
            ("cy", self.cy, false),
        ] {
            if !value.is_finite() || (positive && value <= 0.0) {
                return Err(input_error(
                    TaskKind::Sim3,
                    format!("{field}.{name}"),
                    format!(
                        "must be a finite{} number, got {value}",
                        if positive { " positive" } else { "" }
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// A [`TaskError::Input`] for `task`.
pub(crate) fn input_error(task: TaskKind, field: String, reason: String) -> TaskError {
    TaskError::Input {
        task,
        field,
        reason,
    }
}

/// Reads a Sim(3) storage `[tx, ty, tz, qx, qy, qz, qw, s]` from input, naming `field` on error.
pub(crate) fn sim3_from_input(
    task: TaskKind,
    field: impl FnOnce() -> String,
    storage: &[f64; 8],
) -> Result<Sim3, TaskError> {
    Sim3::try_from_storage(storage).map_err(|e| input_error(task, field(), e.to_string()))
}

fn check_finite(values: &[f64], field: impl FnOnce() -> String) -> Result<(), TaskError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(input_error(
            TaskKind::Sim3,
            field(),
            format!("must be finite, got {values:?}"),
        ))
    }
}

/// One map-point correspondence between the two keyframes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sim3Match {
    /// The KF1 map point in camera-1 coordinates (`R1w·X1 + t1w`).
    pub p1: [f64; 3],
    /// The KF2 map point in camera-2 coordinates (`R2w·X2 + t2w`).
    pub p2: [f64; 3],
    /// The undistorted keypoint of the match in KF1, pixels.
    pub x1: [f64; 2],
    /// The octave of that keypoint.
    pub octave1: usize,
    /// The undistorted keypoint of the match in KF2, pixels.
    pub x2: [f64; 2],
    /// The octave of that keypoint.
    pub octave2: usize,
}

fn default_th2() -> f64 {
    super::task::orb_constants::CHI2_SIM3
}

/// Everything `OptimizeSim3` needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sim3Input {
    /// Intrinsics of KF1.
    pub k1: Intrinsics,
    /// Intrinsics of KF2.
    pub k2: Intrinsics,
    /// Initial S12 (RANSAC hypothesis), storage `[tx, ty, tz, qx, qy, qz, qw, s]`.
    pub s12: [f64; 8],
    /// Keep the scale at its initial value (stereo / RGB-D: `bFixScale`).
    pub fix_scale: bool,
    /// The correspondences.
    pub matches: Vec<Sim3Match>,
    /// invσ² per octave (index = octave).
    pub inv_sigma2: Vec<f64>,
    /// χ² threshold of both edges and Huber δ² (ORB-SLAM2: 10).
    #[serde(default = "default_th2")]
    pub th2: f64,
    /// Which Sim(3) exponential updates the vertex (default g2o's).
    #[serde(default)]
    pub sim3_maps: Sim3Maps,
}

impl Sim3Input {
    /// Checks the input; returns the initial S12.
    pub fn validate(&self) -> Result<Sim3, TaskError> {
        let task = TaskKind::Sim3;
        self.k1.validate("k1")?;
        self.k2.validate("k2")?;
        let s12 = sim3_from_input(task, || "s12".into(), &self.s12)?;
        if !(self.th2.is_finite() && self.th2 > 0.0) {
            return Err(input_error(
                task,
                "th2".into(),
                format!("must be a positive number, got {}", self.th2),
            ));
        }
        for (level, w) in self.inv_sigma2.iter().enumerate() {
            if !(w.is_finite() && *w > 0.0) {
                return Err(input_error(
                    task,
                    format!("inv_sigma2[{level}]"),
                    format!("must be a positive number, got {w}"),
                ));
            }
        }
        let levels = self.inv_sigma2.len();
        for (i, m) in self.matches.iter().enumerate() {
            check_finite(&m.p1, || format!("matches[{i}].p1"))?;
            check_finite(&m.p2, || format!("matches[{i}].p2"))?;
            check_finite(&m.x1, || format!("matches[{i}].x1"))?;
            check_finite(&m.x2, || format!("matches[{i}].x2"))?;
            for (name, octave) in [("octave1", m.octave1), ("octave2", m.octave2)] {
                if octave >= levels {
                    return Err(input_error(
                        task,
                        format!("matches[{i}].{name}"),
                        format!("octave {octave} has no inv_sigma2 entry ({levels} levels)"),
                    ));
                }
            }
        }
        Ok(s12)
    }
}

/// What `OptimizeSim3` returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sim3Output {
    /// The optimised S12 (the initial one when fewer than 10 correspondences survived).
    pub s12: [f64; 8],
    /// Per match: both edges within th2 at the end.
    pub inliers: Vec<bool>,
    /// Number of inlier matches (ORB-SLAM2's return value; 0 when fewer than 10 survived).
    pub n_inliers: usize,
}

/// `∂(exp(δ)·p)/∂δ` at δ = 0 for δ = `[ω, υ, σ]`: `[−[p]×, I, p]`.
fn left_action_jacobian(p: &Vector3<f64>) -> SMatrix<f64, 3, 7> {
    let mut d = SMatrix::<f64, 3, 7>::zeros();
    d.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-hat(p)));
    d.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    d.fixed_view_mut::<3, 1>(0, 6).copy_from(p);
    d
}

/// Which direction a Sim(3) projection edge maps its point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProjectionDirection {
    /// `e12 = x1 − K1·π(S12·P2)` (g2o `EdgeSim3ProjectXYZ`).
    Forward,
    /// `e21 = x2 − K2·π(S12⁻¹·P1)` (g2o `EdgeInverseSim3ProjectXYZ`).
    Inverse,
}

/// A Sim(3) projection edge on the S12 vertex with analytic Jacobians for the left update
/// `S12 ← exp(δ)·S12`:
/// - forward, `q = S12·P2`: `∂e/∂δ = −∂(Kπ)/∂q · [−[q]×, I, q]`;
/// - inverse, `q = S12⁻¹·P1`: `(exp(δ)S12)⁻¹P1 = S12⁻¹·exp(−δ)·P1`, so
///   `∂e/∂δ = +∂(Kπ)/∂q · (1/s)Rᵀ · [−[P1]×, I, P1]`.
///
/// With `fix_scale` the σ column is zero (what central differences through the fixed-scale
/// manifold give).
#[derive(Clone, Debug)]
pub struct Sim3Projection {
    /// Forward or inverse.
    pub direction: ProjectionDirection,
    /// The camera the point is projected into.
    pub camera: Intrinsics,
    /// The point (camera-2 coordinates for forward, camera-1 for inverse).
    pub point: Vector3<f64>,
    /// The observed pixel.
    pub observed: Vector2<f64>,
    /// Zero the σ column.
    pub fix_scale: bool,
    /// Analytic or numeric Jacobians.
    pub differentiation: Differentiation,
}

impl ResidualFunction for Sim3Projection {
    fn residual_size(&self) -> usize {
        2
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let s12 = Sim3::from_storage(params[0]);
        let (q, dq) = match self.direction {
            ProjectionDirection::Forward => {
                let q = s12.transform_point(&self.point);
                (q, left_action_jacobian(&q))
            }
            ProjectionDirection::Inverse => {
                let inverse = s12.inverse();
                let q = inverse.transform_point(&self.point);
                let linear = inverse.rotation().matrix() * inverse.scale();
                (q, -(linear * left_action_jacobian(&self.point)))
            }
        };
        let e = self.observed - self.camera.project(&q);
        residual[..2].copy_from_slice(e.as_slice());
        if !(e.x.is_finite() && e.y.is_finite()) {
            return false;
        }
        if let Some(slots) = jacobians {
            if let Some(out) = slots[0].as_deref_mut() {
                let mut j: SMatrix<f64, 2, 7> = -(self.camera.projection_jacobian(&q) * dq);
                if self.fix_scale {
                    j.column_mut(6).fill(0.0);
                }
                write_row_major(&j, out);
            }
        }
        true
    }

    fn differentiation(&self) -> Differentiation {
        self.differentiation
    }
}

/// The `sim3` task (`Optimizer::OptimizeSim3`).
#[derive(Clone, Copy, Debug, Default)]
pub struct Sim3Task;

/// χ² = invσ²·‖e‖² of a residual block at the problem's current estimate (∞ when it cannot
/// be evaluated).
pub(crate) fn block_chi2(
    problem: &Problem,
    block: ResidualBlockId,
    parameters: &[ParameterBlockId],
    weight: f64,
) -> f64 {
    let residual_block = problem.residual_block(block);
    let values: Vec<&[f64]> = parameters.iter().map(|p| problem.parameters(*p)).collect();
    let mut e = vec![0.0; residual_block.function.residual_size()];
    if residual_block.function.evaluate(&values, &mut e, None) {
        weight * e.iter().map(|v| v * v).sum::<f64>()
    } else {
        f64::INFINITY
    }
}

/// The task outcome after the last round: a failed linear solve or divergence is reported as
/// [`TaskOutcome::SolverFailed`].
pub(crate) fn outcome_of(termination: Termination) -> TaskOutcome {
    match termination {
        Termination::LinearSolverFailure | Termination::Diverged => TaskOutcome::SolverFailed,
        _ => TaskOutcome::Completed,
    }
}

impl Task for Sim3Task {
    const KIND: TaskKind = TaskKind::Sim3;
    type Input = Sim3Input;
    type Output = Sim3Output;

    fn solve(
        input: &Sim3Input,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(Sim3Output, TaskReport), TaskError> {
        let task = TaskKind::Sim3;
        config.validate(task)?;
        let timer = TaskTimer::start();
        // Validated, then used verbatim (an unchanged S12 comes back bit for bit).
        input.validate()?;
        let iterations = config.iterations_for(task);
        let problem_error = |e: crate::solver::ProblemError| {
            input_error(task, "s12".into(), format!("cannot build the problem: {e}"))
        };
        let mut problem = Problem::new();
        let vertex = problem
            .add_parameter_block(&input.s12, input.sim3_maps.manifold(input.fix_scale))
            .map_err(problem_error)?;
        let kernel = config.kernel(Some(input.th2.sqrt()));
        let differentiation = differentiation_for(config);
        let mut pairs: Vec<[(ResidualBlockId, f64); 2]> = Vec::with_capacity(input.matches.len());
        for m in &input.matches {
            let forward = Sim3Projection {
                direction: ProjectionDirection::Forward,
                camera: input.k1,
                point: Vector3::from(m.p2),
                observed: Vector2::from(m.x1),
                fix_scale: input.fix_scale,
                differentiation,
            };
            let inverse = Sim3Projection {
                direction: ProjectionDirection::Inverse,
                camera: input.k2,
                point: Vector3::from(m.p1),
                observed: Vector2::from(m.x2),
                fix_scale: input.fix_scale,
                differentiation,
            };
            let w12 = input.inv_sigma2[m.octave1];
            let w21 = input.inv_sigma2[m.octave2];
            let e12 = problem
                .add_residual_block(
                    Box::new(forward),
                    Information::Isotropic(w12),
                    kernel,
                    &[vertex],
                )
                .map_err(problem_error)?;
            let e21 = problem
                .add_residual_block(
                    Box::new(inverse),
                    Information::Isotropic(w21),
                    kernel,
                    &[vertex],
                )
                .map_err(problem_error)?;
            pairs.push([(e12, w12), (e21, w21)]);
        }
        let edges = 2 * pairs.len();
        let chi2_within = |problem: &Problem, pair: &[(ResidualBlockId, f64); 2]| {
            pair.iter()
                .all(|(id, w)| block_chi2(problem, *id, &[vertex], *w) <= input.th2)
        };
        let unchanged = |rounds, outcome| {
            let output = Sim3Output {
                s12: input.s12,
                inliers: vec![false; pairs.len()],
                n_inliers: 0,
            };
            let counts = TaskCounts {
                vertices: 1,
                edges,
                inliers: 0,
                outliers: edges,
            };
            (
                output,
                TaskReport::new(task, config, &timer, rounds, counts, outcome),
            )
        };
        if pairs.is_empty() {
            // ORB-SLAM2 runs the first round even with few matches and returns 0 after it;
            // with none there is nothing to run.
            return Ok(unchanged(Vec::new(), TaskOutcome::TooFewConstraints));
        }

        let mut rounds = vec![run_round(
            &mut problem,
            &config.solver_options(task, iterations[0]),
            control,
        )?];
        let first = rounds[0].termination;
        if first != Termination::Cancelled && outcome_of(first) == TaskOutcome::Completed {
            let mut removed = 0usize;
            for pair in &pairs {
                if !chi2_within(&problem, pair) {
                    for (id, _) in pair {
                        problem.set_residual_active(*id, false);
                    }
                    removed += 1;
                }
            }
            if pairs.len() - removed < MIN_CORRESPONDENCES {
                return Ok(unchanged(rounds, TaskOutcome::TooFewConstraints));
            }
            let second = if removed > 0 {
                iterations[1]
            } else {
                iterations[2]
            };
            rounds.push(run_round(
                &mut problem,
                &config.solver_options(task, second),
                control,
            )?);
        }
        let last = rounds.last().map_or(first, |r| r.termination);
        let inliers: Vec<bool> = pairs
            .iter()
            .map(|pair| problem.residual_block(pair[0].0).active && chi2_within(&problem, pair))
            .collect();
        let n_inliers = inliers.iter().filter(|b| **b).count();
        let mut s12 = [0.0; 8];
        s12.copy_from_slice(problem.parameters(vertex));
        let output = Sim3Output {
            s12,
            inliers,
            n_inliers,
        };
        let counts = TaskCounts {
            vertices: 1,
            edges,
            inliers: 2 * n_inliers,
            outliers: edges - 2 * n_inliers,
        };
        let report = TaskReport::new(task, config, &timer, rounds, counts, outcome_of(last));
        Ok((output, report))
    }
}

/// Finite-difference checks shared by the loop tasks' unit tests.
#[cfg(test)]
pub(crate) mod jacobian_check {
    use nalgebra::DMatrix;

    use crate::solver::{Manifold, ResidualFunction};

    /// The analytic Jacobian of block `block` (row-major → matrix).
    pub fn analytic(
        function: &dyn ResidualFunction,
        params: &[&[f64]],
        block: usize,
        tangent: usize,
    ) -> DMatrix<f64> {
        let n = function.residual_size();
        let mut storage: Vec<Vec<f64>> = params.iter().map(|_| vec![0.0; n * tangent]).collect();
        let mut residual = vec![0.0; n];
        {
            let mut slots: Vec<Option<&mut [f64]>> =
                storage.iter_mut().map(|s| Some(s.as_mut_slice())).collect();
            assert!(function.evaluate(params, &mut residual, Some(&mut slots)));
        }
        DMatrix::from_row_slice(n, tangent, &storage[block])
    }

    /// Central differences on the manifold with step `h`.
    pub fn numeric(
        function: &dyn ResidualFunction,
        manifold: &dyn Manifold,
        params: &[&[f64]],
        block: usize,
        h: f64,
    ) -> DMatrix<f64> {
        let n = function.residual_size();
        let t = manifold.tangent_size();
        let mut jacobian = DMatrix::zeros(n, t);
        for d in 0..t {
            let mut column = [vec![0.0; n], vec![0.0; n]];
            for (side, sign) in [1.0, -1.0].into_iter().enumerate() {
                let mut delta = vec![0.0; t];
                delta[d] = sign * h;
                let mut moved = vec![0.0; manifold.ambient_size()];
                manifold.plus(params[block], &delta, &mut moved);
                let mut replaced: Vec<&[f64]> = params.to_vec();
                replaced[block] = &moved;
                assert!(function.evaluate(&replaced, &mut column[side], None));
            }
            for r in 0..n {
                jacobian[(r, d)] = (column[0][r] - column[1][r]) / (2.0 * h);
            }
        }
        jacobian
    }

    /// Asserts analytic ≈ numeric (relative to the Jacobian's size).
    pub fn assert_close(
        analytic: &DMatrix<f64>,
        numeric: &DMatrix<f64>,
        tolerance: f64,
        what: &str,
    ) {
        let diff = (analytic - numeric).abs().max();
        let scale = 1.0 + numeric.abs().max();
        assert!(
            diff <= tolerance * scale,
            "{what}: max |analytic − numeric| = {diff:e}\nanalytic {analytic}\nnumeric {numeric}"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::jacobian_check::{analytic, assert_close, numeric};
    use super::*;
    use crate::geometry::SO3;

    fn s12() -> Sim3 {
        Sim3::new(
            SO3::exp(&Vector3::new(0.2, -0.1, 0.3)),
            Vector3::new(0.4, -0.2, 0.1),
            1.4,
        )
    }

    fn camera() -> Intrinsics {
        Intrinsics {
            fx: 520.0,
            fy: 515.0,
            cx: 320.0,
            cy: 240.0,
        }
    }

    fn edge(direction: ProjectionDirection, fix_scale: bool) -> Sim3Projection {
        Sim3Projection {
            direction,
            camera: camera(),
            point: Vector3::new(0.3, -0.4, 3.0),
            observed: Vector2::new(300.0, 250.0),
            fix_scale,
            differentiation: Differentiation::Analytic,
        }
    }

    #[test]
    fn projection_jacobians_match_central_differences_both_directions() {
        for maps in [Sim3Maps::Exact, Sim3Maps::G2o] {
            for fix_scale in [false, true] {
                let manifold = maps.manifold(fix_scale);
                for direction in [ProjectionDirection::Forward, ProjectionDirection::Inverse] {
                    let f = edge(direction, fix_scale);
                    let x = s12().to_storage();
                    let a = analytic(&f, &[&x], 0, 7);
                    let n = numeric(&f, manifold.as_ref(), &[&x], 0, 1e-6);
                    assert_close(
                        &a,
                        &n,
                        1e-6,
                        &format!("{direction:?} {maps:?} fix_scale={fix_scale}"),
                    );
                    if fix_scale {
                        assert!(a.column(6).iter().all(|v| *v == 0.0));
                    } else if direction == ProjectionDirection::Inverse {
                        // Scaling moves S12⁻¹·P1 off its ray (t ≠ 0); for the forward edge it
                        // moves S12·P2 along the ray, which does not change the projection.
                        assert!(a.column(6).abs().max() > 1.0, "σ column should be non-zero");
                    }
                }
            }
        }
    }

    #[test]
    fn residual_is_zero_at_consistent_correspondence() {
        let s = s12();
        let p2 = Vector3::new(0.1, 0.2, 2.5);
        let p1 = s.transform_point(&p2);
        let k = camera();
        let forward = Sim3Projection {
            observed: k.project(&p1),
            point: p2,
            ..edge(ProjectionDirection::Forward, false)
        };
        let inverse = Sim3Projection {
            observed: k.project(&p2),
            point: p1,
            ..edge(ProjectionDirection::Inverse, false)
        };
        for f in [forward, inverse] {
            let mut r = [1.0; 2];
            assert!(f.evaluate(&[&s.to_storage()], &mut r, None));
            assert!(r.iter().all(|v| v.abs() < 1e-9), "{r:?}");
        }
    }

    #[test]
    fn invalid_input_names_the_field() {
        let input = Sim3Input {
            k1: camera(),
            k2: Intrinsics {
                fx: -1.0,
                ..camera()
            },
            s12: s12().to_storage(),
            fix_scale: false,
            matches: vec![],
            inv_sigma2: vec![1.0],
            th2: 10.0,
            sim3_maps: Sim3Maps::G2o,
        };
        let err = input.validate().unwrap_err().to_string();
        assert!(err.contains("k2.fx"), "{err}");
        let input = Sim3Input {
            k2: camera(),
            matches: vec![Sim3Match {
                p1: [0.0, 0.0, 1.0],
                p2: [0.0, 0.0, 1.0],
                x1: [1.0, 1.0],
                octave1: 0,
                x2: [1.0, 1.0],
                octave2: 3,
            }],
            ..input
        };
        let err = input.validate().unwrap_err().to_string();
        assert!(err.contains("matches[0].octave2"), "{err}");
    }
}
