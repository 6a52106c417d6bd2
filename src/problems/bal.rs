//! Bundle Adjustment in the Large (BAL): the `problem-*.txt` reader and writer, the exact BAL
//! reprojection residual with analytic Jacobians, and the conversion to a solver [`Problem`].
//!
//! The BAL model (Snavely's, as in Ceres' `snavely_reprojection_error.h`): a camera has nine
//! values `[ω (angle-axis, 3), t (3), f, k1, k2]`, a point three. For an observation
//! `P = R(ω)·X + t`, `p = −P_xy / P_z`, `r(p) = 1 + k1‖p‖² + k2‖p‖⁴`, the prediction is
//! `f·r(p)·p` and the residual is `prediction − observed`. The objective is `½ Σ ‖residual‖²`
//! with **no** cheirality masking: observations with `P_z ≥ 0` (behind the camera, because the
//! BAL camera looks down −z) stay in the objective; [`BalProblem::behind_camera_count`] counts
//! them so that reports can show them.
//!
//! Like Ceres' BAL example, the camera's nine values are one Euclidean block updated additively
//! (angle-axis included, no rotation manifold) and each point is a Euclidean 3-block, marked
//! marginalizable for the Schur complement solver.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;

use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};

use crate::solver::{
    write_row_major, Euclidean, Information, JacobianSlots, ParameterBlockId, Problem,
    ProblemError, ResidualFunction, RobustKernel,
};

/// Number of values of a BAL camera: angle-axis (3), translation (3), f, k1, k2.
pub const CAMERA_SIZE: usize = 9;
/// Number of values of a BAL point.
pub const POINT_SIZE: usize = 3;

/// Errors reading or writing BAL files.
#[derive(Debug, thiserror::Error)]
pub enum BalError {
    /// The file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid BAL problem.
    #[error("{file}:{line}: {message}")]
    Parse {
        /// The file (or the name given to [`BalProblem::parse`]).
        file: String,
        /// 1-based line number (the line after the last one for a truncated file).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// Building the solver problem failed.
    #[error("building the BAL problem: {0}")]
    Problem(#[from] ProblemError),
}

impl BalError {
    /// True for errors caused by the input (a malformed or unreadable file), as opposed to
    /// internal errors; the CLI maps these to exit code 2.
    pub fn is_bad_input(&self) -> bool {
        matches!(self, BalError::Io { .. } | BalError::Parse { .. })
    }
}

/// One observation: camera `camera` sees point `point` at pixel `observed`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BalObservation {
    /// Camera index.
    pub camera: usize,
    /// Point index.
    pub point: usize,
    /// Observed image coordinates `[x, y]` (BAL: origin at the image centre).
    pub observed: [f64; 2],
}

/// A BAL problem as stored in a `problem-*.txt` file.
#[derive(Clone, Debug, PartialEq)]
pub struct BalProblem {
    /// Cameras, nine values each: `[ω, t, f, k1, k2]`.
    pub cameras: Vec<[f64; CAMERA_SIZE]>,
    /// Points, three values each.
    pub points: Vec<[f64; POINT_SIZE]>,
    /// Observations in file order.
    pub observations: Vec<BalObservation>,
}

/// Reads whitespace-separated tokens with their 1-based line numbers.
struct Tokens<'a> {
    file: &'a str,
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    current: std::str::SplitWhitespace<'a>,
    line: usize,
    last_line: usize,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str, file: &'a str) -> Self {
        Self {
            file,
            lines: text.lines().enumerate(),
            current: "".split_whitespace(),
            line: 0,
            last_line: text.lines().count(),
        }
    }

    fn error(&self, line: usize, message: impl Into<String>) -> BalError {
        BalError::Parse {
            file: self.file.to_string(),
            line,
            message: message.into(),
        }
    }

    /// The next token and its line, or `None` at the end of the text.
    fn next_token(&mut self) -> Option<(&'a str, usize)> {
        loop {
            if let Some(token) = self.current.next() {
                return Some((token, self.line));
            }
            let (index, line) = self.lines.next()?;
            self.line = index + 1;
            self.current = line.split_whitespace();
        }
    }

    fn expect_token(&mut self, what: &str) -> Result<(&'a str, usize), BalError> {
        let end = self.last_line + 1;
        self.next_token()
            .ok_or_else(|| self.error(end, format!("file ends early: expected {what}")))
    }

    fn index(&mut self, what: &str) -> Result<(usize, usize), BalError> {
        let (token, line) = self.expect_token(what)?;
        token.parse::<usize>().map(|v| (v, line)).map_err(|_| {
            self.error(
                line,
                format!("{what} must be a non-negative integer, found {token:?}"),
            )
        })
    }

    fn number(&mut self, what: &str) -> Result<f64, BalError> {
        let (token, line) = self.expect_token(what)?;
        match token.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.error(
                line,
                format!("{what} must be a finite number, found {token:?}"),
            )),
        }
    }

    /// Requires that the current line has no tokens left.
    fn end_of_line(&mut self, what: &str) -> Result<(), BalError> {
        match self.current.next() {
            None => Ok(()),
            Some(extra) => Err(self.error(self.line, format!("unexpected {extra:?} after {what}"))),
        }
    }
}

impl BalProblem {
    /// Reads a BAL `problem-*.txt` file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, BalError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| BalError::Io {
            file: file.clone(),
            source,
        })?;
        Self::parse(&text, &file)
    }

    /// Parses the text of a BAL file; `file` names it in errors.
    ///
    /// Layout: a header `num_cameras num_points num_observations`, one line
    /// `camera point x y` per observation, then the camera values (nine per camera) and the
    /// point values (three per point), whitespace separated (BAL puts one per line).
    pub fn parse(text: &str, file: &str) -> Result<Self, BalError> {
        let mut tokens = Tokens::new(text, file);
        let (num_cameras, header_line) = tokens.index("the number of cameras")?;
        let (num_points, _) = tokens.index("the number of points")?;
        let (num_observations, _) = tokens.index("the number of observations")?;
        tokens.end_of_line("the header `num_cameras num_points num_observations`")?;
        if num_cameras == 0 || num_points == 0 {
            return Err(tokens.error(
                header_line,
                format!("header has {num_cameras} cameras and {num_points} points; both must be positive"),
            ));
        }
        // Each observation takes 4 tokens, each camera 9 and each point 3, and every token
        // takes at least 2 bytes (a character and a separator): a header announcing more than
        // the text can hold is refused before anything is allocated for it.
        let needed_tokens = num_observations
            .saturating_mul(4)
            .saturating_add(num_cameras.saturating_mul(CAMERA_SIZE))
            .saturating_add(num_points.saturating_mul(POINT_SIZE));
        if needed_tokens > text.len() / 2 + 1 {
            return Err(tokens.error(
                header_line,
                format!(
                    "the header declares {num_cameras} cameras, {num_points} points and {num_observations} observations \
                     ({needed_tokens} values), more than the file's {} bytes can hold",
                    text.len()
                ),
            ));
        }
        let mut observations = Vec::with_capacity(num_observations);
        for k in 0..num_observations {
            let what = format!("observation {k} (`camera point x y`)");
            let (camera, line) = tokens.index(&what)?;
            let (point, _) = tokens.index(&what)?;
            let x = tokens.number(&what)?;
            let y = tokens.number(&what)?;
            tokens.end_of_line(&what)?;
            if camera >= num_cameras {
                return Err(tokens.error(
                    line,
                    format!("observation {k}: camera index {camera} out of range (the header declares {num_cameras} cameras)"),
                ));
            }
            if point >= num_points {
                return Err(tokens.error(
                    line,
                    format!("observation {k}: point index {point} out of range (the header declares {num_points} points)"),
                ));
            }
            observations.push(BalObservation {
                camera,
                point,
                observed: [x, y],
            });
        }
        let mut cameras = Vec::with_capacity(num_cameras);
        for c in 0..num_cameras {
            let mut values = [0.0; CAMERA_SIZE];
            for (i, v) in values.iter_mut().enumerate() {
                *v = tokens.number(&format!("value {i} of camera {c}"))?;
            }
            cameras.push(values);
        }
        let mut points = Vec::with_capacity(num_points);
        for p in 0..num_points {
            let mut values = [0.0; POINT_SIZE];
            for (i, v) in values.iter_mut().enumerate() {
                *v = tokens.number(&format!("coordinate {i} of point {p}"))?;
            }
            points.push(values);
        }
        if let Some((extra, line)) = tokens.next_token() {
            return Err(tokens.error(
                line,
                format!("unexpected {extra:?} after the last point (the header declares {num_cameras} cameras and {num_points} points)"),
            ));
        }
        Ok(Self {
            cameras,
            points,
            observations,
        })
    }

    /// The problem in BAL text format (values in shortest round-trip form, so
    /// `parse(to_bal_string())` gives back exactly the same numbers).
    pub fn to_bal_string(&self) -> String {
        let mut out = String::with_capacity(64 * (self.observations.len() + self.points.len()));
        // Writing to a String cannot fail.
        let _ = writeln!(
            out,
            "{} {} {}",
            self.cameras.len(),
            self.points.len(),
            self.observations.len()
        );
        for o in &self.observations {
            let _ = writeln!(
                out,
                "{} {} {:e} {:e}",
                o.camera, o.point, o.observed[0], o.observed[1]
            );
        }
        for camera in &self.cameras {
            for v in camera {
                let _ = writeln!(out, "{v:e}");
            }
        }
        for point in &self.points {
            for v in point {
                let _ = writeln!(out, "{v:e}");
            }
        }
        out
    }

    /// Writes the problem as a BAL file.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), BalError> {
        let path = path.as_ref();
        std::fs::write(path, self.to_bal_string()).map_err(|source| BalError::Io {
            file: path.display().to_string(),
            source,
        })
    }

    /// The residual of one observation at the current values.
    pub fn observation_residual(&self, observation: &BalObservation) -> [f64; 2] {
        let (residual, _) = reproject(
            &self.cameras[observation.camera],
            &self.points[observation.point],
            &observation.observed,
        );
        [residual.x, residual.y]
    }

    /// The exact BAL objective `½ Σ ‖residual‖²` over all observations (no masking).
    pub fn cost(&self) -> f64 {
        0.5 * self
            .observations
            .iter()
            .map(|o| {
                let r = self.observation_residual(o);
                r[0] * r[0] + r[1] * r[1]
            })
            .sum::<f64>()
    }

    /// Number of observations whose point is behind its camera (`P_z ≥ 0` in the BAL camera
    /// frame, which looks down −z). They are kept in the objective.
    pub fn behind_camera_count(&self) -> usize {
        self.observations
            .iter()
            .filter(|o| {
                let camera = &self.cameras[o.camera];
                let point = Vector3::from(self.points[o.point]);
                let omega = Vector3::new(camera[0], camera[1], camera[2]);
                let p = angle_axis_rotate(&omega, &point).z + camera[5];
                p >= 0.0
            })
            .count()
    }

    /// Builds the solver problem: one 9-value Euclidean block per camera (additive update of
    /// angle-axis, t, f, k1, k2, as Ceres' BAL example), one marginalizable Euclidean 3-block
    /// per point, one [`BalReprojection`] residual per observation over `[camera, point]`
    /// with Ω = I and no robust kernel.
    pub fn to_problem(&self) -> Result<BalSolverProblem, BalError> {
        let mut problem = Problem::new();
        let camera_manifold = Arc::new(Euclidean(CAMERA_SIZE));
        let point_manifold = Arc::new(Euclidean(POINT_SIZE));
        let mut camera_blocks = Vec::with_capacity(self.cameras.len());
        for camera in &self.cameras {
            camera_blocks.push(problem.add_parameter_block(camera, camera_manifold.clone())?);
        }
        let mut point_blocks = Vec::with_capacity(self.points.len());
        for point in &self.points {
            let id = problem.add_parameter_block(point, point_manifold.clone())?;
            problem.set_marginalizable(id, true);
            point_blocks.push(id);
        }
        for o in &self.observations {
            problem.add_residual_block(
                Box::new(BalReprojection::new(o.observed)),
                Information::Identity,
                RobustKernel::None,
                &[camera_blocks[o.camera], point_blocks[o.point]],
            )?;
        }
        Ok(BalSolverProblem {
            problem,
            camera_blocks,
            point_blocks,
        })
    }

    /// Copies the camera and point values of a solved problem back into this BAL problem.
    pub fn update_from_problem(&mut self, solved: &BalSolverProblem) {
        for (camera, id) in self.cameras.iter_mut().zip(&solved.camera_blocks) {
            camera.copy_from_slice(solved.problem.parameters(*id));
        }
        for (point, id) in self.points.iter_mut().zip(&solved.point_blocks) {
            point.copy_from_slice(solved.problem.parameters(*id));
        }
    }
}

/// A BAL problem converted to a solver [`Problem`], with the block ids of cameras and points.
#[derive(Debug)]
pub struct BalSolverProblem {
    /// The solver problem.
    pub problem: Problem,
    /// Block id of each camera, by camera index.
    pub camera_blocks: Vec<ParameterBlockId>,
    /// Block id of each point, by point index.
    pub point_blocks: Vec<ParameterBlockId>,
}

/// `θ²` below which the rotation uses its first-order form `X + ω × X` (Ceres' threshold).
const SMALL_ANGLE_SQUARED: f64 = f64::EPSILON;
/// `θ` below which the left-Jacobian coefficients use their Taylor series.
const SERIES_ANGLE: f64 = 1e-4;

/// `R(ω)·X` by Rodrigues' formula, exactly as Ceres' `AngleAxisRotatePoint`.
fn angle_axis_rotate(omega: &Vector3<f64>, x: &Vector3<f64>) -> Vector3<f64> {
    let theta2 = omega.norm_squared();
    if theta2 > SMALL_ANGLE_SQUARED {
        let theta = theta2.sqrt();
        let (sin, cos) = theta.sin_cos();
        let w = omega / theta;
        let w_cross_x = w.cross(x);
        x * cos + w_cross_x * sin + w * (w.dot(x) * (1.0 - cos))
    } else {
        x + omega.cross(x)
    }
}

/// The skew-symmetric matrix `[v]×`.
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `R(ω)·X` together with `∂(R(ω)·X)/∂ω = −[R·X]× J_l(ω)` and `R(ω)` itself, where `J_l` is
/// the left Jacobian of SO(3): `exp(ω + δ) ≈ exp(J_l(ω)δ)·exp(ω)`.
fn angle_axis_rotate_with_jacobians(
    omega: &Vector3<f64>,
    x: &Vector3<f64>,
) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let theta2 = omega.norm_squared();
    let theta = theta2.sqrt();
    let omega_hat = skew(omega);
    let omega_hat2 = omega_hat * omega_hat;
    // R = I + a·[ω]× + b·[ω]×², J_l = I + b·[ω]× + c·[ω]×²
    let (a, b, c) = if theta < SERIES_ANGLE {
        (
            1.0 - theta2 / 6.0,
            0.5 - theta2 / 24.0,
            1.0 / 6.0 - theta2 / 120.0,
        )
    } else {
        let (sin, cos) = theta.sin_cos();
        (
            sin / theta,
            (1.0 - cos) / theta2,
            (theta - sin) / (theta2 * theta),
        )
    };
    let rotation = Matrix3::identity() + omega_hat * a + omega_hat2 * b;
    let rotated = rotation * x;
    let left_jacobian = Matrix3::identity() + omega_hat * b + omega_hat2 * c;
    let d_rotated_d_omega = -skew(&rotated) * left_jacobian;
    (rotated, d_rotated_d_omega, rotation)
}

/// The exact BAL residual `f·r(p)·p − observed` of `point` seen by `camera`, and the camera
/// point `P` (whose `z ≥ 0` means behind the camera).
fn reproject(
    camera: &[f64; CAMERA_SIZE],
    point: &[f64; POINT_SIZE],
    observed: &[f64; 2],
) -> (Vector2<f64>, Vector3<f64>) {
    let omega = Vector3::new(camera[0], camera[1], camera[2]);
    let t = Vector3::new(camera[3], camera[4], camera[5]);
    let big_p = angle_axis_rotate(&omega, &Vector3::from(*point)) + t;
    let p = Vector2::new(-big_p.x / big_p.z, -big_p.y / big_p.z);
    let n = p.norm_squared();
    let radial = 1.0 + camera[7] * n + camera[8] * n * n;
    let residual = p * (camera[6] * radial) - Vector2::new(observed[0], observed[1]);
    (residual, big_p)
}

/// The BAL reprojection residual of one observation over `[camera (9), point (3)]`, with
/// analytic Jacobians (2×9 camera, 2×3 point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BalReprojection {
    observed: [f64; 2],
}

impl BalReprojection {
    /// The residual of an observation at pixel `observed`.
    pub fn new(observed: [f64; 2]) -> Self {
        Self { observed }
    }

    /// Residual and Jacobians for fixed-size inputs: returns `(e, ∂e/∂camera, ∂e/∂point)`.
    pub fn evaluate_fixed(
        &self,
        camera: &[f64; CAMERA_SIZE],
        point: &[f64; POINT_SIZE],
    ) -> (Vector2<f64>, SMatrix<f64, 2, 9>, Matrix2x3<f64>) {
        let omega = Vector3::new(camera[0], camera[1], camera[2]);
        let t = Vector3::new(camera[3], camera[4], camera[5]);
        let (f, k1, k2) = (camera[6], camera[7], camera[8]);
        let (rotated, d_rotated_d_omega, rotation) =
            angle_axis_rotate_with_jacobians(&omega, &Vector3::from(*point));
        let big_p = rotated + t;
        let inv_z = 1.0 / big_p.z;
        let p = Vector2::new(-big_p.x * inv_z, -big_p.y * inv_z);
        let n = p.norm_squared();
        let radial = 1.0 + k1 * n + k2 * n * n;
        let residual = p * (f * radial) - Vector2::new(self.observed[0], self.observed[1]);
        // ∂e/∂p = f (r I + 2 (k1 + 2 k2 n) p pᵀ)
        let d_radial_coefficient = 2.0 * (k1 + 2.0 * k2 * n);
        let d_e_d_p = (Matrix2::identity() * radial + p * p.transpose() * d_radial_coefficient) * f;
        // ∂p/∂P = [[−1/z, 0, x/z²], [0, −1/z, y/z²]]  (p = −P_xy / z)
        let d_p_d_big_p = Matrix2x3::new(-inv_z, 0.0, -p.x * inv_z, 0.0, -inv_z, -p.y * inv_z);
        let d_e_d_big_p = d_e_d_p * d_p_d_big_p;
        let d_e_d_point = d_e_d_big_p * rotation;
        let d_e_d_omega = d_e_d_big_p * d_rotated_d_omega;
        let mut d_e_d_camera = SMatrix::<f64, 2, 9>::zeros();
        d_e_d_camera
            .fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&d_e_d_omega);
        d_e_d_camera
            .fixed_view_mut::<2, 3>(0, 3)
            .copy_from(&d_e_d_big_p);
        let d_e_d_f = p * radial;
        let d_e_d_k1 = p * (f * n);
        let d_e_d_k2 = p * (f * n * n);
        d_e_d_camera.set_column(6, &d_e_d_f);
        d_e_d_camera.set_column(7, &d_e_d_k1);
        d_e_d_camera.set_column(8, &d_e_d_k2);
        (residual, d_e_d_camera, d_e_d_point)
    }
}

impl ResidualFunction for BalReprojection {
    fn residual_size(&self) -> usize {
        2
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let (Some(camera), Some(point)) = (params.first(), params.get(1)) else {
            return false;
        };
        let (Ok(camera), Ok(point)) = (
            <&[f64; CAMERA_SIZE]>::try_from(*camera),
            <&[f64; POINT_SIZE]>::try_from(*point),
        ) else {
            return false;
        };
        match jacobians {
            None => {
                let (e, _) = reproject(camera, point, &self.observed);
                residual[0] = e.x;
                residual[1] = e.y;
                e.x.is_finite() && e.y.is_finite()
            }
            Some(slots) => {
                let (e, d_camera, d_point) = self.evaluate_fixed(camera, point);
                residual[0] = e.x;
                residual[1] = e.y;
                if let Some(Some(out)) = slots.get_mut(0) {
                    write_row_major(&d_camera, out);
                }
                if let Some(Some(out)) = slots.get_mut(1) {
                    write_row_major(&d_point, out);
                }
                e.x.is_finite() && e.y.is_finite()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "2 3 4
0 0 -1.5e+01 2.0e+00
1 0 3.0 -4.0
0 1 1.0 1.0
1 2 0.5 0.25
0.01
-0.02
0.03
0.1
0.2
-5.0
500.0
-1e-7
2e-13
-0.2
0.1
0.05
-0.3
0.4
-6.0
600.0
1e-7
-1e-13
0.5
0.6
0.7
-0.5
1.2
0.3
2.0
-1.0
0.1
";

    fn small() -> BalProblem {
        BalProblem::parse(SMALL, "small.txt").expect("valid")
    }

    #[test]
    fn parses_counts_and_values() {
        let bal = small();
        assert_eq!(bal.cameras.len(), 2);
        assert_eq!(bal.points.len(), 3);
        assert_eq!(bal.observations.len(), 4);
        assert_eq!(bal.observations[0].observed, [-15.0, 2.0]);
        assert_eq!(bal.cameras[1][6], 600.0);
        assert_eq!(bal.points[2], [2.0, -1.0, 0.1]);
    }

    #[test]
    fn round_trip_is_exact() {
        let bal = small();
        let again = BalProblem::parse(&bal.to_bal_string(), "again").expect("valid");
        assert_eq!(bal, again);
    }

    fn parse_error(text: &str) -> (usize, String) {
        match BalProblem::parse(text, "bad.txt") {
            Err(BalError::Parse {
                file,
                line,
                message,
            }) => {
                assert_eq!(file, "bad.txt");
                (line, message)
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn malformed_input_names_the_line() {
        let (line, message) = parse_error("2 3\n");
        assert_eq!(line, 2);
        assert!(message.contains("observations"), "{message}");
        let bad_index = SMALL.replacen("1 2 0.5 0.25", "1 7 0.5 0.25", 1);
        let (line, message) = parse_error(&bad_index);
        assert_eq!(line, 5);
        assert!(message.contains("point index 7"), "{message}");
        let bad_number = SMALL.replacen("500.0", "5x0", 1);
        let (line, message) = parse_error(&bad_number);
        assert_eq!(line, 12);
        assert!(message.contains("camera 0"), "{message}");
        let (line, message) = parse_error(&SMALL[..SMALL.len() - 4]);
        assert_eq!(line, 32);
        assert!(message.contains("point 2"), "{message}");
        let (line, _) = parse_error(&format!("{SMALL}7\n"));
        assert_eq!(line, 33);
        let (line, message) = parse_error(&SMALL.replacen("3.0 -4.0", "3.0 -4.0 9", 1));
        assert_eq!(line, 3);
        assert!(message.contains("observation 1"), "{message}");
        let (line, _) = parse_error(&SMALL.replacen("0.03", "nan", 1));
        assert_eq!(line, 8);
    }

    #[test]
    fn huge_header_counts_are_refused_before_allocating() {
        // 10^12 observations (or cameras, points) would need terabytes: the header line is named
        // instead of an allocation failure.
        let body = SMALL.split_once('\n').map_or("", |(_, rest)| rest);
        for header in [
            "2 3 1000000000000",
            "1000000000000 3 4",
            "2 1000000000000 4",
        ] {
            let (line, message) = parse_error(&format!("{header}\n{body}"));
            assert_eq!(line, 1, "{message}");
            assert!(message.contains("more than the file"), "{message}");
        }
        let (line, message) = parse_error(&format!("{} 1 1\n", usize::MAX));
        assert_eq!(line, 1);
        assert!(message.contains("more than the file"), "{message}");
    }

    #[test]
    fn residual_matches_the_formula_written_out() {
        let bal = small();
        let camera = bal.cameras[0];
        let x = Vector3::from(bal.points[1]);
        // rotation by nalgebra's own angle-axis
        let rot = nalgebra::Rotation3::new(Vector3::new(camera[0], camera[1], camera[2]));
        let big_p = rot * x + Vector3::new(camera[3], camera[4], camera[5]);
        let p = -big_p.xy() / big_p.z;
        let n = p.norm_squared();
        let predicted = p * camera[6] * (1.0 + camera[7] * n + camera[8] * n * n);
        let r = bal.observation_residual(&bal.observations[2]);
        assert!((r[0] - (predicted.x - 1.0)).abs() < 1e-9);
        assert!((r[1] - (predicted.y - 1.0)).abs() < 1e-9);
    }

    fn central_difference_check(camera: [f64; 9], point: [f64; 3]) {
        let residual = BalReprojection::new([3.0, -2.0]);
        let (_, d_camera, d_point) = residual.evaluate_fixed(&camera, &point);
        let value = |c: &[f64; 9], x: &[f64; 3]| reproject(c, x, &[3.0, -2.0]).0;
        for i in 0..9 {
            let h = 1e-6 * camera[i].abs().max(1.0);
            let (mut plus, mut minus) = (camera, camera);
            plus[i] += h;
            minus[i] -= h;
            let numeric = (value(&plus, &point) - value(&minus, &point)) / (2.0 * h);
            for r in 0..2 {
                let scale = numeric[r].abs().max(1.0);
                assert!(
                    (numeric[r] - d_camera[(r, i)]).abs() < 1e-6 * scale,
                    "camera column {i} row {r}: numeric {} analytic {}",
                    numeric[r],
                    d_camera[(r, i)]
                );
            }
        }
        for i in 0..3 {
            let h = 1e-6 * point[i].abs().max(1.0);
            let (mut plus, mut minus) = (point, point);
            plus[i] += h;
            minus[i] -= h;
            let numeric = (value(&camera, &plus) - value(&camera, &minus)) / (2.0 * h);
            for r in 0..2 {
                let scale = numeric[r].abs().max(1.0);
                assert!(
                    (numeric[r] - d_point[(r, i)]).abs() < 1e-6 * scale,
                    "point column {i} row {r}: numeric {} analytic {}",
                    numeric[r],
                    d_point[(r, i)]
                );
            }
        }
    }

    #[test]
    fn analytic_jacobians_match_central_differences() {
        let bal = small();
        for o in &bal.observations {
            central_difference_check(bal.cameras[o.camera], bal.points[o.point]);
        }
        // a large rotation and strong distortion
        central_difference_check(
            [1.2, -0.7, 2.1, 0.3, -0.2, -4.0, 800.0, -0.3, 0.05],
            [0.4, -0.3, 1.0],
        );
        // a rotation inside the Taylor-series range of the left Jacobian
        central_difference_check(
            [3e-5, -2e-5, 1e-5, 0.3, -0.2, -4.0, 800.0, -0.3, 0.05],
            [0.4, -0.3, 1.0],
        );
        // zero rotation (the first-order branch of the rotation)
        central_difference_check(
            [0.0, 0.0, 0.0, 0.3, -0.2, -4.0, 800.0, -0.3, 0.05],
            [0.4, -0.3, 1.0],
        );
    }

    #[test]
    fn trait_evaluation_fills_row_major_slots() {
        let bal = small();
        let o = bal.observations[3];
        let residual = BalReprojection::new(o.observed);
        let (e, d_camera, d_point) =
            residual.evaluate_fixed(&bal.cameras[o.camera], &bal.points[o.point]);
        let mut r = [0.0; 2];
        let mut jc = [0.0; 18];
        let mut jp = [0.0; 6];
        {
            let mut slots = [Some(&mut jc[..]), Some(&mut jp[..])];
            assert!(residual.evaluate(
                &[&bal.cameras[o.camera], &bal.points[o.point]],
                &mut r,
                Some(&mut slots),
            ));
        }
        assert_eq!(r, [e.x, e.y]);
        assert_eq!(jc[9 + 4], d_camera[(1, 4)]);
        assert_eq!(jp[3 + 2], d_point[(1, 2)]);
        assert!(!residual.evaluate(&[&bal.cameras[0]], &mut r, None));
    }

    #[test]
    fn behind_camera_observations_are_counted_not_masked() {
        let mut bal = small();
        let before = bal.behind_camera_count();
        let cost_before = bal.cost();
        // move point 0 to the other side of camera 0 (camera looks down −z)
        bal.cameras[0][5] = 50.0;
        assert!(bal.behind_camera_count() > before);
        assert!(bal.cost().is_finite());
        assert_ne!(bal.cost(), cost_before);
    }

    #[test]
    fn to_problem_marks_points_marginalizable_and_round_trips_values() {
        let mut bal = small();
        let mut built = bal.to_problem().expect("builds");
        assert_eq!(built.problem.parameter_blocks().len(), 5);
        assert_eq!(built.problem.residual_blocks().len(), 4);
        for id in &built.point_blocks {
            assert!(built.problem.parameter_blocks()[id.0].marginalizable);
        }
        for id in &built.camera_blocks {
            assert!(!built.problem.parameter_blocks()[id.0].marginalizable);
        }
        let cost = crate::solver::evaluate_cost(&built.problem).expect("evaluates");
        assert!((cost.cost - bal.cost()).abs() < 1e-9 * bal.cost());
        built
            .problem
            .set_parameters(built.point_blocks[1], &[9.0, 8.0, 7.0]);
        bal.update_from_problem(&built);
        assert_eq!(bal.points[1], [9.0, 8.0, 7.0]);
    }
}
