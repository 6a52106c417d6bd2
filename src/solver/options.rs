//! Solver configuration: the method, the schedule (whose rules and constants the method follows:
//! g2o 2017 as bundled with ORB-SLAM2, or Ceres 2.x), the linear solver and the tolerances.

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use serde::{Deserialize, Deserializer, Serialize};

/// The nonlinear least-squares method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Gauss-Newton: always takes the undamped step.
    GaussNewton,
    /// Levenberg-Marquardt.
    LevenbergMarquardt,
    /// Powell's (traditional) dogleg.
    Dogleg,
    /// Ceres' two-dimensional subspace dogleg (Byrd–Schnabel).
    SubspaceDogleg,
}

impl Method {
    /// The long kebab-case name ("levenberg-marquardt").
    pub fn name(&self) -> &'static str {
        match self {
            Method::GaussNewton => "gauss-newton",
            Method::LevenbergMarquardt => "levenberg-marquardt",
            Method::Dogleg => "dogleg",
            Method::SubspaceDogleg => "subspace-dogleg",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown name given for an option value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} '{given}' (expected one of: {expected})")]
pub struct ParseOptionError {
    /// Which option ("method", "schedule", "linear solver").
    pub what: &'static str,
    /// The text given.
    pub given: String,
    /// The accepted names.
    pub expected: &'static str,
}

impl FromStr for Method {
    type Err = ParseOptionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "gauss-newton" | "gn" => Ok(Method::GaussNewton),
            "levenberg-marquardt" | "lm" => Ok(Method::LevenbergMarquardt),
            "dogleg" | "dl" => Ok(Method::Dogleg),
            "subspace-dogleg" | "sdl" => Ok(Method::SubspaceDogleg),
            _ => Err(ParseOptionError {
                what: "method",
                given: s.to_string(),
                expected: "gauss-newton|gn, levenberg-marquardt|lm, dogleg|dl, subspace-dogleg|sdl",
            }),
        }
    }
}

/// Whose rules and constants a method follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// g2o 2017 (ORB-SLAM2's bundled copy): λI damping, χ² gain ratios, fixed iteration counts.
    G2o,
    /// Ceres 2.x trust-region rules: Jacobi scaling, Marquardt damping, relative tolerances.
    Ceres,
}

impl Schedule {
    /// The name used in configuration ("g2o", "ceres").
    pub fn name(&self) -> &'static str {
        match self {
            Schedule::G2o => "g2o",
            Schedule::Ceres => "ceres",
        }
    }
}

impl fmt::Display for Schedule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Schedule {
    type Err = ParseOptionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "g2o" => Ok(Schedule::G2o),
            "ceres" => Ok(Schedule::Ceres),
            _ => Err(ParseOptionError {
                what: "schedule",
                given: s.to_string(),
                expected: "g2o, ceres",
            }),
        }
    }
}

/// The linear solver for the (damped) normal equations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LinearSolverKind {
    /// Dense Cholesky (LLᵀ) of the whole system.
    DenseCholesky,
    /// Sparse supernodal/simplicial Cholesky with an AMD ordering; symbolic analysis once.
    SparseCholesky,
    /// Schur complement on the marginalisable blocks, dense reduced system (not built yet).
    DenseSchur,
    /// Schur complement on the marginalisable blocks, sparse reduced system (not built yet).
    SparseSchur,
}

impl LinearSolverKind {
    /// The kebab-case name.
    pub fn name(&self) -> &'static str {
        match self {
            LinearSolverKind::DenseCholesky => "dense-cholesky",
            LinearSolverKind::SparseCholesky => "sparse-cholesky",
            LinearSolverKind::DenseSchur => "dense-schur",
            LinearSolverKind::SparseSchur => "sparse-schur",
        }
    }
}

impl fmt::Display for LinearSolverKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for LinearSolverKind {
    type Err = ParseOptionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "dense-cholesky" => Ok(LinearSolverKind::DenseCholesky),
            "sparse-cholesky" => Ok(LinearSolverKind::SparseCholesky),
            "dense-schur" => Ok(LinearSolverKind::DenseSchur),
            "sparse-schur" => Ok(LinearSolverKind::SparseSchur),
            _ => Err(ParseOptionError {
                what: "linear solver",
                given: s.to_string(),
                expected: "dense-cholesky, sparse-cholesky, dense-schur, sparse-schur",
            }),
        }
    }
}

/// Deserialises an option enum through its `FromStr`, so configuration files accept the same
/// names and aliases as the command line and an unknown name is an error listing the valid ones.
macro_rules! deserialize_via_from_str {
    ($($ty:ty),*) => {$(
        impl<'de> Deserialize<'de> for $ty {
            fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                let text = String::deserialize(deserializer)?;
                text.parse().map_err(serde::de::Error::custom)
            }
        }
    )*};
}

deserialize_via_from_str!(Method, Schedule, LinearSolverKind);

/// All solver settings. Build with [`SolverOptions::new`] to get the schedule's defaults, then
/// override fields.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SolverOptions {
    /// The method.
    pub method: Method,
    /// The schedule.
    pub schedule: Schedule,
    /// The linear solver.
    pub linear_solver: LinearSolverKind,
    /// Iteration limit. g2o: linearisations (each with its inner λ/Δ trials);
    /// Ceres: step attempts, accepted or not.
    pub max_iterations: usize,
    /// Stop when `|ΔF| ≤ function_tolerance·F` (g2o default 0: only an exactly unchanged cost).
    pub function_tolerance: f64,
    /// Stop when the max-norm of the projected gradient `‖x − x ⊞ (−g)‖∞` is at most this.
    pub gradient_tolerance: f64,
    /// Stop when `‖Δx‖ ≤ parameter_tolerance·(‖x‖ + parameter_tolerance)` (ambient norms).
    pub parameter_tolerance: f64,
    /// Wall-clock budget; checked every iteration.
    pub max_time: Option<Duration>,
    /// g2o LM: user λ₀ (g2o's `initialLambda`; ORB-SLAM2's essential graph uses 1e-16). When
    /// `None`, λ₀ = τ·max diag H.
    pub initial_lambda: Option<f64>,
    /// g2o LM: τ of λ₀ = τ·max diag H.
    pub tau: f64,
    /// Initial trust-region radius: Ceres LM μ₀ and Ceres/g2o dogleg Δ₀.
    pub initial_radius: f64,
    /// Upper bound of the trust-region radius (Ceres).
    pub max_radius: f64,
    /// The solve stops when the radius falls below this (Ceres).
    pub min_radius: f64,
    /// g2o: λ or Δ trials per iteration (LM 10, dogleg 100).
    pub max_trials: usize,
    /// g2o LM: ORB-SLAM2's bundled stop rule (3 iterations with a relative χ² decrease
    /// below 0.1 % end the solve).
    pub orbslam_stop_rule: bool,
    /// Ceres: ρ threshold for accepting a step.
    pub min_relative_decrease: f64,
    /// Ceres LM: lower clamp of the damping diagonal.
    pub min_lm_diagonal: f64,
    /// Ceres LM: upper clamp of the damping diagonal.
    pub max_lm_diagonal: f64,
    /// Ceres: Jacobi column scaling computed at iteration 0.
    pub jacobi_scaling: bool,
    /// Ceres: consecutive invalid steps (failed solves, non-positive model decrease) before
    /// the solve gives up.
    pub max_consecutive_invalid_steps: usize,
    /// Gauss-Newton: a step that raises the cost ends the solve and is not applied — GTSAM's
    /// Gauss-Newton rule (it stops when the error increases). The termination is `Diverged`
    /// unless the rise is within the function tolerance or round-off of the cost
    /// (`FunctionTolerance` / `NoProgress`). Off by default in both schedules: g2o's GN always
    /// takes its step (the SLAM tasks run g2o's); `slamopt solve g2o` turns it on.
    pub stop_on_cost_increase: bool,
    /// Worker threads for the residual/Jacobian evaluation and the Schur accumulation. 1 (the
    /// default) is the single-threaded path without any thread pool; N > 1 builds one local
    /// rayon pool of N threads per solve. Results are bit-identical for every N.
    pub threads: usize,
    /// g2o dogleg with a Schur solver: evaluate the Cauchy step length α = ‖b‖²/(bᵀHb) and the
    /// predicted gain 2bᵀh − hᵀHh with the pose–pose blocks H_pp only, as g2o's
    /// `BlockSolver::multiplyHessian` does when landmarks are marginalised (orbslam2-problems.md
    /// §4.4: g2o's dogleg is then not a true dogleg on bundle adjustment). Off by default: the
    /// full H is used. It changes nothing on problems without marginalizable blocks or with a
    /// Cholesky linear solver.
    pub g2o_pose_only_dogleg_model: bool,
    /// Solve with real Ceres (cargo feature `ceres`) with these Ceres-only options instead of
    /// the native engine; `None` (the default): the native engine.
    pub ceres: Option<super::ceres::CeresOptions>,
}

impl SolverOptions {
    /// The defaults of `schedule` for `method`.
    pub fn new(method: Method, schedule: Schedule) -> Self {
        match schedule {
            Schedule::G2o => SolverOptions {
                method,
                schedule,
                linear_solver: LinearSolverKind::SparseCholesky,
                max_iterations: 20,
                function_tolerance: 0.0,
                gradient_tolerance: 0.0,
                parameter_tolerance: 0.0,
                max_time: None,
                initial_lambda: None,
                tau: 1e-5,
                initial_radius: 1e4,
                max_radius: 1e16,
                min_radius: 0.0,
                max_trials: if method == Method::LevenbergMarquardt {
                    10
                } else {
                    100
                },
                orbslam_stop_rule: false,
                min_relative_decrease: 0.0,
                min_lm_diagonal: 1e-6,
                max_lm_diagonal: 1e32,
                jacobi_scaling: false,
                max_consecutive_invalid_steps: 5,
                stop_on_cost_increase: false,
                threads: 1,
                g2o_pose_only_dogleg_model: false,
                ceres: None,
            },
            Schedule::Ceres => SolverOptions {
                method,
                schedule,
                linear_solver: LinearSolverKind::SparseCholesky,
                max_iterations: 50,
                function_tolerance: 1e-6,
                gradient_tolerance: 1e-10,
                parameter_tolerance: 1e-8,
                max_time: None,
                initial_lambda: None,
                tau: 1e-5,
                initial_radius: 1e4,
                max_radius: 1e16,
                min_radius: 1e-32,
                max_trials: 10,
                orbslam_stop_rule: false,
                min_relative_decrease: 1e-3,
                min_lm_diagonal: 1e-6,
                max_lm_diagonal: 1e32,
                jacobi_scaling: true,
                max_consecutive_invalid_steps: 5,
                stop_on_cost_increase: false,
                threads: 1,
                g2o_pose_only_dogleg_model: false,
                ceres: None,
            },
        }
    }

    /// Sets the linear solver (builder style).
    pub fn with_linear_solver(mut self, linear_solver: LinearSolverKind) -> Self {
        self.linear_solver = linear_solver;
        self
    }

    /// Sets the number of worker threads (builder style).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads;
        self
    }

    /// Sets the iteration limit (builder style).
    pub fn with_max_iterations(mut self, max_iterations: usize) -> Self {
        self.max_iterations = max_iterations;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for m in [
            Method::GaussNewton,
            Method::LevenbergMarquardt,
            Method::Dogleg,
            Method::SubspaceDogleg,
        ] {
            assert_eq!(m.to_string().parse::<Method>(), Ok(m));
        }
        assert_eq!("gn".parse::<Method>(), Ok(Method::GaussNewton));
        assert_eq!("LM".parse::<Method>(), Ok(Method::LevenbergMarquardt));
        assert_eq!("dl".parse::<Method>(), Ok(Method::Dogleg));
        assert_eq!("sdl".parse::<Method>(), Ok(Method::SubspaceDogleg));
        assert!("newton".parse::<Method>().is_err());
        assert_eq!("ceres".parse::<Schedule>(), Ok(Schedule::Ceres));
        assert_eq!("g2o".parse::<Schedule>(), Ok(Schedule::G2o));
        assert!("gtsam".parse::<Schedule>().is_err());
        for l in [
            LinearSolverKind::DenseCholesky,
            LinearSolverKind::SparseCholesky,
            LinearSolverKind::DenseSchur,
            LinearSolverKind::SparseSchur,
        ] {
            assert_eq!(l.to_string().parse::<LinearSolverKind>(), Ok(l));
        }
        let err = "qr".parse::<LinearSolverKind>().unwrap_err();
        assert!(err.to_string().contains("'qr'"));
    }

    #[test]
    fn schedule_defaults() {
        let g2o = SolverOptions::new(Method::LevenbergMarquardt, Schedule::G2o);
        assert_eq!(g2o.tau, 1e-5);
        assert_eq!(g2o.max_trials, 10);
        let dl = SolverOptions::new(Method::Dogleg, Schedule::G2o);
        assert_eq!(dl.max_trials, 100);
        assert_eq!(dl.initial_radius, 1e4);
        let ceres = SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres);
        assert_eq!(ceres.max_iterations, 50);
        assert_eq!(ceres.function_tolerance, 1e-6);
        assert_eq!(ceres.gradient_tolerance, 1e-10);
        assert_eq!(ceres.parameter_tolerance, 1e-8);
        assert_eq!(ceres.min_relative_decrease, 1e-3);
        assert!(ceres.jacobi_scaling);
    }
}
