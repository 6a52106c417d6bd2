//! What every SLAM optimization task shares: its key ([`TaskKind`]), the per-task solver
//! configuration ([`TaskSolverConfig`], serde JSON, validated with errors naming the field), the
//! report of one task call ([`TaskReport`]) and the control handed to a call ([`TaskControl`]).
//!
//! A task call usually runs several solver *rounds* (ORB-SLAM2's `optimize(n)` calls, with
//! outlier classification in between); [`TaskSolverConfig::solver_options`] turns the task's
//! configuration into the [`SolverOptions`] of one round, starting from the schedule's defaults
//! and ORB-SLAM2's per-task values (iterations, λ₀, linear solver, kernel widths).

use std::fmt;
use std::str::FromStr;
use std::time::{Duration, Instant};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::solver::ceres::{self, CeresError, CeresOptions};
use crate::solver::{
    solve, CancelToken, LinearSolverKind, Method, Problem, RobustKernel, Schedule, SolveControl,
    SolverError, SolverOptions, Termination,
};

/// The six optimization tasks of the SLAM system (keys used in config, DB, CLI and UI).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TaskKind {
    /// Motion-only BA of one frame (ORB-SLAM2 `PoseOptimization`).
    Pose,
    /// Local bundle adjustment around a new keyframe (`LocalBundleAdjustment`).
    LocalBa,
    /// Bundle adjustment of the whole map (`GlobalBundleAdjustemnt`).
    GlobalBa,
    /// Relative Sim(3) between two loop keyframes (`OptimizeSim3`).
    Sim3,
    /// Sim(3) pose graph over the essential graph (`OptimizeEssentialGraph`).
    EssentialGraph,
    /// SO(3) rotation-only pose graph over the essential-graph edges (orbslam2-problems.md §3.6).
    RotationGraph,
}

impl TaskKind {
    /// All six tasks in pipeline order.
    pub const ALL: [TaskKind; 6] = [
        TaskKind::Pose,
        TaskKind::LocalBa,
        TaskKind::GlobalBa,
        TaskKind::Sim3,
        TaskKind::EssentialGraph,
        TaskKind::RotationGraph,
    ];

    /// The key: `pose`, `local_ba`, `global_ba`, `sim3`, `essential_graph`, `rotation_graph`.
    pub fn key(&self) -> &'static str {
        match self {
            TaskKind::Pose => "pose",
            TaskKind::LocalBa => "local_ba",
            TaskKind::GlobalBa => "global_ba",
            TaskKind::Sim3 => "sim3",
            TaskKind::EssentialGraph => "essential_graph",
            TaskKind::RotationGraph => "rotation_graph",
        }
    }

    /// ORB-SLAM2's iterations per round: pose 4 × 10; local BA 5 + 10; global BA 20 (10 after a
    /// loop: the caller passes its count); Sim3 5, then 10 when outliers were removed else 5;
    /// both pose graphs 20.
    pub fn default_iterations(&self) -> &'static [usize] {
        match self {
            TaskKind::Pose => &[10, 10, 10, 10],
            TaskKind::LocalBa => &[5, 10],
            TaskKind::GlobalBa => &[20],
            TaskKind::Sim3 => &[5, 10, 5],
            TaskKind::EssentialGraph | TaskKind::RotationGraph => &[20],
        }
    }

    /// What the `iterations` list of this task means (for error messages and docs).
    pub fn iterations_meaning(&self) -> &'static str {
        match self {
            TaskKind::Pose => "4 rounds: [r1, r2, r3, r4]",
            TaskKind::LocalBa => "2 passes: [robust pass, pass without outliers and kernel]",
            TaskKind::GlobalBa => "1 solve: [iterations]",
            TaskKind::Sim3 => {
                "3 numbers: [first solve, second solve after outlier removal, second solve when none was removed]"
            }
            TaskKind::EssentialGraph | TaskKind::RotationGraph => "1 solve: [iterations]",
        }
    }

    /// The linear solver ORB-SLAM2's g2o setup corresponds to: dense for the one-vertex
    /// problems (pose, Sim3), the Schur complement for bundle adjustment (points marginalised),
    /// sparse Cholesky for the pose graphs.
    pub fn default_linear_solver(&self) -> LinearSolverKind {
        match self {
            TaskKind::Pose | TaskKind::Sim3 => LinearSolverKind::DenseCholesky,
            TaskKind::LocalBa | TaskKind::GlobalBa => LinearSolverKind::SparseSchur,
            TaskKind::EssentialGraph | TaskKind::RotationGraph => LinearSolverKind::SparseCholesky,
        }
    }

    /// ORB-SLAM2's user λ₀ for g2o's LM (`setUserLambdaInit`): 1e-16 for the pose graphs, none
    /// (λ₀ = τ·max diag H) elsewhere.
    pub fn default_lambda_init(&self) -> Option<f64> {
        match self {
            TaskKind::EssentialGraph | TaskKind::RotationGraph => Some(1e-16),
            _ => None,
        }
    }
}

impl fmt::Display for TaskKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key())
    }
}

/// An unknown task key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown task '{0}' (expected one of: pose, local_ba, global_ba, sim3, essential_graph, rotation_graph)")]
pub struct UnknownTask(pub String);

impl FromStr for TaskKind {
    type Err = UnknownTask;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TaskKind::ALL
            .into_iter()
            .find(|t| t.key() == s.trim())
            .ok_or_else(|| UnknownTask(s.to_string()))
    }
}

impl Serialize for TaskKind {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.key())
    }
}

impl<'de> Deserialize<'de> for TaskKind {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Which framework solves a task.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// slamopt's own NLLS engine.
    #[default]
    Native,
    /// Ceres Solver through the `ceres-solver` crate (cargo feature `ceres`).
    Ceres,
}

impl Backend {
    /// The name used in configuration.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Native => "native",
            Backend::Ceres => "ceres",
        }
    }
}

impl FromStr for Backend {
    type Err = crate::solver::ParseOptionError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "native" => Ok(Backend::Native),
            "ceres" => Ok(Backend::Ceres),
            _ => Err(crate::solver::ParseOptionError {
                what: "backend",
                given: s.to_string(),
                expected: "native, ceres",
            }),
        }
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The family of a robust kernel, without its width (the width is per edge type unless
/// `kernel_delta` overrides it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KernelKind {
    /// No kernel: plain least squares.
    None,
    /// Huber (ORB-SLAM2's choice).
    Huber,
    /// Cauchy.
    Cauchy,
    /// Tukey.
    Tukey,
}

impl KernelKind {
    /// The kernel of this family with width `delta`.
    pub fn with_delta(&self, delta: f64) -> RobustKernel {
        match self {
            KernelKind::None => RobustKernel::None,
            KernelKind::Huber => RobustKernel::Huber { delta },
            KernelKind::Cauchy => RobustKernel::Cauchy { delta },
            KernelKind::Tukey => RobustKernel::Tukey { delta },
        }
    }
}

/// The most worker threads a task may ask for: each one is spawned, and a configuration
/// asking for 100000 would stall the machine.
pub const MAX_TASK_THREADS: usize = 1024;

/// The solver configuration of one task. Every field is optional in JSON; an absent field means
/// ORB-SLAM2's behaviour for the task (LM with the g2o schedule) or the schedule's default.
/// Unknown fields and unknown names are errors, never silently ignored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskSolverConfig {
    /// Which framework solves the task.
    pub backend: Backend,
    /// The method (`gauss-newton`/`gn`, `levenberg-marquardt`/`lm`, `dogleg`/`dl`,
    /// `subspace-dogleg`/`sdl`).
    pub method: Method,
    /// Whose rules the method follows (`g2o`, `ceres`).
    pub schedule: Schedule,
    /// Iterations per round (see [`TaskKind::iterations_meaning`]); `None`: ORB-SLAM2's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iterations: Option<Vec<usize>>,
    /// g2o LM user λ₀; `None`: the task's default (1e-16 for pose graphs, else τ·max diag H).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lambda_init: Option<f64>,
    /// g2o LM τ of λ₀ = τ·max diag H.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tau: Option<f64>,
    /// Initial trust-region radius (dogleg Δ₀; Ceres LM μ₀).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_radius: Option<f64>,
    /// g2o inner trials per iteration (LM 10, dogleg 100).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_trials: Option<usize>,
    /// Relative cost-change tolerance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub function_tolerance: Option<f64>,
    /// Gradient max-norm tolerance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gradient_tolerance: Option<f64>,
    /// Relative step tolerance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parameter_tolerance: Option<f64>,
    /// Wall-clock budget of one solver round, seconds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_time_s: Option<f64>,
    /// Linear solver; `None`: the task's default ([`TaskKind::default_linear_solver`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub linear_solver: Option<LinearSolverKind>,
    /// Robust kernel family; `None`: ORB-SLAM2's (Huber, none for the pose graphs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robust_kernel: Option<KernelKind>,
    /// Kernel width δ for every edge; `None`: ORB-SLAM2's per edge type (√5.991 mono, √7.815
    /// stereo, √5.99 mono in global BA, √10 Sim3).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kernel_delta: Option<f64>,
    /// Differentiate the Sim3 and pose-graph edges numerically with g2o's central differences
    /// (h = 1e-9) as ORB-SLAM2 does, instead of the analytic Jacobians.
    pub numeric_jacobians: bool,
    /// g2o LM: ORB-SLAM2's bundled stop rule (3 iterations below 0.1 % χ² decrease).
    pub orbslam_stop_rule: bool,
    /// g2o dogleg with Schur: the H_pp-only Cauchy step and gain, as g2o computes them.
    pub g2o_pose_only_dogleg_model: bool,
    /// Worker threads for linearisation and Schur accumulation (results identical for any N);
    /// Ceres' `num_threads` with backend `ceres` unless `ceres.num_threads` says otherwise.
    pub threads: usize,
    /// Ceres-only options (minimizer, dogleg type, line search, Ceres linear solver type,
    /// threads, non-monotonic steps); only with backend `ceres`.
    #[serde(skip_serializing_if = "CeresOptions::is_default")]
    pub ceres: CeresOptions,
}

impl Default for TaskSolverConfig {
    fn default() -> Self {
        TaskSolverConfig {
            backend: Backend::Native,
            method: Method::LevenbergMarquardt,
            schedule: Schedule::G2o,
            iterations: None,
            lambda_init: None,
            tau: None,
            initial_radius: None,
            max_trials: None,
            function_tolerance: None,
            gradient_tolerance: None,
            parameter_tolerance: None,
            max_time_s: None,
            linear_solver: None,
            robust_kernel: None,
            kernel_delta: None,
            numeric_jacobians: false,
            orbslam_stop_rule: false,
            g2o_pose_only_dogleg_model: false,
            threads: 1,
            ceres: CeresOptions::default(),
        }
    }
}

/// The solver configurations of all six tasks (each task reads only its own entry). In JSON an
/// object keyed by task key; absent tasks get [`TaskSolverConfig::default`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskConfigs {
    /// `pose`.
    pub pose: TaskSolverConfig,
    /// `local_ba`.
    pub local_ba: TaskSolverConfig,
    /// `global_ba`.
    pub global_ba: TaskSolverConfig,
    /// `sim3`.
    pub sim3: TaskSolverConfig,
    /// `essential_graph`.
    pub essential_graph: TaskSolverConfig,
    /// `rotation_graph`.
    pub rotation_graph: TaskSolverConfig,
}

impl TaskConfigs {
    /// The configuration of `task`.
    pub fn get(&self, task: TaskKind) -> &TaskSolverConfig {
        match task {
            TaskKind::Pose => &self.pose,
            TaskKind::LocalBa => &self.local_ba,
            TaskKind::GlobalBa => &self.global_ba,
            TaskKind::Sim3 => &self.sim3,
            TaskKind::EssentialGraph => &self.essential_graph,
            TaskKind::RotationGraph => &self.rotation_graph,
        }
    }

    /// The configuration of `task`, mutable.
    pub fn get_mut(&mut self, task: TaskKind) -> &mut TaskSolverConfig {
        match task {
            TaskKind::Pose => &mut self.pose,
            TaskKind::LocalBa => &mut self.local_ba,
            TaskKind::GlobalBa => &mut self.global_ba,
            TaskKind::Sim3 => &mut self.sim3,
            TaskKind::EssentialGraph => &mut self.essential_graph,
            TaskKind::RotationGraph => &mut self.rotation_graph,
        }
    }

    /// Validates all six; the first error names `task.field`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        TaskKind::ALL
            .into_iter()
            .try_for_each(|task| self.get(task).validate(task))
    }
}

/// A configuration value that is out of range or inconsistent; names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct ConfigError {
    /// The field, as a path (`local_ba.iterations`).
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

impl TaskSolverConfig {
    /// A configuration with this method and schedule and everything else at its default.
    pub fn with_method(method: Method, schedule: Schedule) -> Self {
        TaskSolverConfig {
            method,
            schedule,
            ..TaskSolverConfig::default()
        }
    }

    /// Checks ranges and combinations for `task`. Field paths in errors are prefixed with the
    /// task key (`pose.iterations`).
    pub fn validate(&self, task: TaskKind) -> Result<(), ConfigError> {
        let err = |field: &str, reason: String| ConfigError {
            field: format!("{}.{field}", task.key()),
            reason,
        };
        match self.backend {
            Backend::Native => {
                if self.method == Method::SubspaceDogleg && self.schedule != Schedule::Ceres {
                    return Err(err(
                        "method",
                        "subspace-dogleg exists only with schedule \"ceres\" (as in Ceres)".into(),
                    ));
                }
                if !self.ceres.is_default() {
                    return Err(err(
                        "ceres",
                        "the Ceres-only options apply with backend \"ceres\" only".into(),
                    ));
                }
            }
            Backend::Ceres => self.validate_ceres(task)?,
        }
        if let Some(iterations) = &self.iterations {
            let expected = task.default_iterations().len();
            if iterations.len() != expected {
                return Err(err(
                    "iterations",
                    format!(
                        "expected {expected} numbers ({}), got {}",
                        task.iterations_meaning(),
                        iterations.len()
                    ),
                ));
            }
            if iterations.contains(&0) {
                return Err(err("iterations", "every round needs at least 1".into()));
            }
        }
        let positive = [
            ("lambda_init", self.lambda_init),
            ("tau", self.tau),
            ("initial_radius", self.initial_radius),
            ("max_time_s", self.max_time_s),
            ("kernel_delta", self.kernel_delta),
        ];
        for (field, value) in positive {
            if let Some(v) = value {
                if !(v.is_finite() && v > 0.0) {
                    return Err(err(field, format!("must be a positive number, got {v}")));
                }
            }
        }
        let non_negative = [
            ("function_tolerance", self.function_tolerance),
            ("gradient_tolerance", self.gradient_tolerance),
            ("parameter_tolerance", self.parameter_tolerance),
        ];
        for (field, value) in non_negative {
            if let Some(v) = value {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(err(field, format!("must be ≥ 0, got {v}")));
                }
            }
        }
        if self.max_trials == Some(0) {
            return Err(err("max_trials", "must be at least 1".into()));
        }
        if self.threads == 0 {
            return Err(err("threads", "must be at least 1".into()));
        }
        if self.threads > MAX_TASK_THREADS {
            return Err(err(
                "threads",
                format!("at most {MAX_TASK_THREADS}, got {}", self.threads),
            ));
        }
        Ok(())
    }

    /// The checks of backend `ceres`: the build has it, no g2o-only field is set, and the
    /// Ceres options form a combination Ceres accepts ([`CeresOptions::plan`]).
    fn validate_ceres(&self, task: TaskKind) -> Result<(), ConfigError> {
        let err = |field: &str, reason: String| ConfigError {
            field: format!("{}.{field}", task.key()),
            reason,
        };
        if !ceres::AVAILABLE {
            return Err(err(
                "backend",
                "\"ceres\" is not available in this build of slamopt (only \"native\"; \
                 rebuild with `cargo build --release --features ceres`)"
                    .into(),
            ));
        }
        let g2o_only = [
            ("lambda_init", self.lambda_init.is_some()),
            ("tau", self.tau.is_some()),
            ("max_trials", self.max_trials.is_some()),
            ("orbslam_stop_rule", self.orbslam_stop_rule),
            (
                "g2o_pose_only_dogleg_model",
                self.g2o_pose_only_dogleg_model,
            ),
        ];
        if let Some((field, _)) = g2o_only.iter().find(|(_, set)| *set) {
            return Err(err(
                field,
                "is an option of slamopt's g2o schedule; Ceres has no such setting".into(),
            ));
        }
        let linear_solver = self
            .linear_solver
            .unwrap_or_else(|| task.default_linear_solver());
        match self
            .ceres
            .plan(self.method, linear_solver, self.threads.max(1))
        {
            Ok(_) => Ok(()),
            Err(CeresError::InvalidOption { field, reason }) => Err(err(field, reason)),
            Err(other) => Err(err("ceres", other.to_string())),
        }
    }

    /// The schedule a report names: Ceres' own rules for backend `ceres`, else the configured
    /// one.
    pub fn effective_schedule(&self) -> Schedule {
        match self.backend {
            Backend::Native => self.schedule,
            Backend::Ceres => Schedule::Ceres,
        }
    }

    /// Iterations of each round: the configured list or ORB-SLAM2's.
    pub fn iterations_for(&self, task: TaskKind) -> Vec<usize> {
        self.iterations
            .clone()
            .unwrap_or_else(|| task.default_iterations().to_vec())
    }

    /// The solver options of one round of `task` running `max_iterations` iterations: the
    /// schedule's defaults, then the task's ORB-SLAM2 values, then this configuration's
    /// overrides.
    pub fn solver_options(&self, task: TaskKind, max_iterations: usize) -> SolverOptions {
        let mut options = SolverOptions::new(self.method, self.effective_schedule());
        options.max_iterations = max_iterations;
        options.linear_solver = self
            .linear_solver
            .unwrap_or_else(|| task.default_linear_solver());
        if options.schedule == Schedule::G2o {
            options.initial_lambda = self.lambda_init.or(task.default_lambda_init());
        } else {
            options.initial_lambda = self.lambda_init;
        }
        if let Some(tau) = self.tau {
            options.tau = tau;
        }
        if let Some(radius) = self.initial_radius {
            options.initial_radius = radius;
        }
        if let Some(trials) = self.max_trials {
            options.max_trials = trials;
        }
        if let Some(t) = self.function_tolerance {
            options.function_tolerance = t;
        }
        if let Some(t) = self.gradient_tolerance {
            options.gradient_tolerance = t;
        }
        if let Some(t) = self.parameter_tolerance {
            options.parameter_tolerance = t;
        }
        options.max_time = self.max_time_s.map(Duration::from_secs_f64);
        options.orbslam_stop_rule = self.orbslam_stop_rule;
        options.g2o_pose_only_dogleg_model = self.g2o_pose_only_dogleg_model;
        options.threads = self.threads;
        if self.backend == Backend::Ceres {
            options.ceres = Some(self.ceres.clone());
        }
        options
    }

    /// The robust kernel of an edge whose ORB-SLAM2 kernel is `orb_default` (`None` for the
    /// pose graphs, else Huber with the edge type's δ).
    pub fn kernel(&self, orb_default: Option<f64>) -> RobustKernel {
        let family = self.robust_kernel.unwrap_or(if orb_default.is_some() {
            KernelKind::Huber
        } else {
            KernelKind::None
        });
        let delta = self.kernel_delta.or(orb_default).unwrap_or(1.0);
        family.with_delta(delta)
    }
}

/// ORB-SLAM2's Huber widths and χ² thresholds (orbslam2-problems.md §2.7–2.8).
pub mod orb_constants {
    /// χ²(2) 95 % quantile: monocular outlier threshold.
    pub const CHI2_MONO: f64 = 5.991;
    /// χ²(3) 95 % quantile: stereo outlier threshold.
    pub const CHI2_STEREO: f64 = 7.815;
    /// Sim3 outlier threshold th2 passed by `LoopClosing::ComputeSim3`.
    pub const CHI2_SIM3: f64 = 10.0;
    /// Huber δ of monocular edges (everywhere but global BA): √5.991.
    pub fn huber_mono() -> f64 {
        CHI2_MONO.sqrt()
    }
    /// Huber δ of monocular edges in global BA: √5.99 (sic).
    pub fn huber_mono_global_ba() -> f64 {
        5.99f64.sqrt()
    }
    /// Huber δ of stereo edges: √7.815.
    pub fn huber_stereo() -> f64 {
        CHI2_STEREO.sqrt()
    }
}

/// The control handed to a task call: cancellation (ORB-SLAM2's `mbAbortBA` / `mbStopGBA`,
/// polled by the solver before each iteration).
#[derive(Debug, Clone, Default)]
pub struct TaskControl {
    /// When triggered, the running round stops and the task returns what it has.
    pub cancel: Option<CancelToken>,
}

/// Why a task call ended, beyond the last round's solver termination.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskOutcome {
    /// All rounds ran (their terminations are in the round reports).
    Completed,
    /// Too few correspondences or edges to optimise (ORB-SLAM2 returns early; nothing changed).
    TooFewConstraints,
    /// Stopped by the caller's cancellation (abort flag).
    Aborted,
    /// A round's solver failed to produce a step; the estimate is the last accepted state.
    SolverFailed,
}

/// One solver round of a task call.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoundReport {
    /// Iteration limit of the round.
    pub max_iterations: usize,
    /// Iterations run.
    pub iterations: usize,
    /// ½Σρ at the start of the round.
    pub initial_cost: f64,
    /// ½Σρ at the end of the round.
    pub final_cost: f64,
    /// Active residual blocks in the round.
    pub active_edges: usize,
    /// Why the round's solve stopped.
    pub termination: Termination,
    /// Wall time of the round, seconds.
    pub time_s: f64,
}

/// What one task call reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskReport {
    /// Which task.
    pub task: TaskKind,
    /// The backend that solved it.
    pub backend: Backend,
    /// The method that solved it.
    pub method: Method,
    /// The schedule it followed.
    pub schedule: Schedule,
    /// The linear solver used.
    pub linear_solver: LinearSolverKind,
    /// Wall time of the whole call (building, all rounds, classification), seconds.
    pub wall_time_s: f64,
    /// CPU time of the calling thread during the call, seconds (solver worker threads excluded).
    pub cpu_time_s: f64,
    /// One entry per solver round run.
    pub rounds: Vec<RoundReport>,
    /// Iterations over all rounds.
    pub iterations: usize,
    /// ½Σρ at the start of the first round.
    pub initial_cost: f64,
    /// ½Σρ at the end of the last round.
    pub final_cost: f64,
    /// Variables (parameter blocks), fixed ones included.
    pub vertices: usize,
    /// Residual blocks (edges) built.
    pub edges: usize,
    /// Edges classified as inliers at the end (all edges for tasks without outlier logic).
    pub inliers: usize,
    /// Edges classified as outliers at the end.
    pub outliers: usize,
    /// How the call ended.
    pub outcome: TaskOutcome,
    /// The last round's solver termination (`None` when no round ran).
    pub termination: Option<Termination>,
}

/// Why a task call could not run (a call that ran reports its [`TaskOutcome`] instead).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskError {
    /// The task's solver configuration is invalid.
    #[error("invalid solver configuration: {0}")]
    Config(#[from] ConfigError),
    /// The input is inconsistent (an index out of range, a non-finite value...); names the field.
    #[error("invalid {task} input: {field}: {reason}")]
    Input {
        /// The task.
        task: TaskKind,
        /// The offending field (`observations[12].point`).
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The solver could not run.
    #[error("solver: {0}")]
    Solver(#[from] SolverError),
}

/// One of the six tasks: a plain, serialisable input, an output, and the solve that follows
/// ORB-SLAM2's schedule with the task's own solver configuration. Capture and replay are
/// generic over this trait.
pub trait Task {
    /// Which task this is.
    const KIND: TaskKind;
    /// Everything the task needs, independent of any SLAM map (capturable).
    type Input: Serialize + DeserializeOwned + Clone + fmt::Debug;
    /// The updated estimates and per-observation flags.
    type Output: Serialize + DeserializeOwned + Clone + fmt::Debug;
    /// Solves one call of the task.
    fn solve(
        input: &Self::Input,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(Self::Output, TaskReport), TaskError>;
}

/// CPU time consumed so far by the calling thread (`CLOCK_THREAD_CPUTIME_ID`, nanosecond
/// resolution); `None` where the platform has no per-thread CPU clock.
pub fn thread_cpu_time() -> Option<Duration> {
    cpu_time::ThreadTime::try_now()
        .ok()
        .map(|t| t.as_duration())
}

/// Wall and thread-CPU stopwatch of one task call.
#[derive(Debug, Clone, Copy)]
pub struct TaskTimer {
    wall_start: Instant,
    cpu_start: Option<Duration>,
}

impl TaskTimer {
    /// Starts both clocks.
    pub fn start() -> Self {
        TaskTimer {
            wall_start: Instant::now(),
            cpu_start: thread_cpu_time(),
        }
    }

    /// `(wall, cpu)` seconds since [`TaskTimer::start`] (cpu 0 when unavailable).
    pub fn elapsed_s(&self) -> (f64, f64) {
        let wall = self.wall_start.elapsed().as_secs_f64();
        let cpu = match (self.cpu_start, thread_cpu_time()) {
            (Some(start), Some(now)) => now.saturating_sub(start).as_secs_f64(),
            _ => 0.0,
        };
        (wall, cpu)
    }
}

/// Runs one solver round (one ORB-SLAM2 `optimize(n)`) on `problem` with `options`, honouring
/// the control's cancellation, and reports it. The problem holds the round's result.
pub fn run_round(
    problem: &mut Problem,
    options: &SolverOptions,
    control: &TaskControl,
) -> Result<RoundReport, SolverError> {
    let mut solve_control = SolveControl::none();
    if let Some(token) = &control.cancel {
        solve_control = solve_control.cancel_with(token.clone());
    }
    let report = solve(problem, options, &mut solve_control)?;
    Ok(RoundReport {
        max_iterations: options.max_iterations,
        iterations: report.iterations,
        initial_cost: report.initial_cost,
        final_cost: report.final_cost,
        active_edges: report.residual_blocks,
        termination: report.termination,
        time_s: report.time.total.as_secs_f64(),
    })
}

/// The counts a task knows at the end of a call, for [`TaskReport::new`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskCounts {
    /// Variables, fixed ones included.
    pub vertices: usize,
    /// Edges built.
    pub edges: usize,
    /// Edges classified as inliers at the end.
    pub inliers: usize,
    /// Edges classified as outliers at the end.
    pub outliers: usize,
}

impl TaskReport {
    /// Assembles the report of a call from its rounds: iterations summed, initial cost of the
    /// first round, final cost and termination of the last; the outcome is `Aborted` when the
    /// last round was cancelled, else `outcome`.
    pub fn new(
        task: TaskKind,
        config: &TaskSolverConfig,
        timer: &TaskTimer,
        rounds: Vec<RoundReport>,
        counts: TaskCounts,
        outcome: TaskOutcome,
    ) -> Self {
        let (wall_time_s, cpu_time_s) = timer.elapsed_s();
        let termination = rounds.last().map(|r| r.termination);
        let outcome = if termination == Some(Termination::Cancelled) {
            TaskOutcome::Aborted
        } else {
            outcome
        };
        TaskReport {
            task,
            backend: config.backend,
            method: config.method,
            schedule: config.effective_schedule(),
            linear_solver: config
                .linear_solver
                .unwrap_or_else(|| task.default_linear_solver()),
            wall_time_s,
            cpu_time_s,
            iterations: rounds.iter().map(|r| r.iterations).sum(),
            initial_cost: rounds.first().map_or(0.0, |r| r.initial_cost),
            final_cost: rounds.last().map_or(0.0, |r| r.final_cost),
            rounds,
            vertices: counts.vertices,
            edges: counts.edges,
            inliers: counts.inliers,
            outliers: counts.outliers,
            outcome,
            termination,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_keys_round_trip() {
        for task in TaskKind::ALL {
            assert_eq!(task.key().parse::<TaskKind>(), Ok(task));
            let json = serde_json::to_string(&task).unwrap();
            assert_eq!(serde_json::from_str::<TaskKind>(&json).unwrap(), task);
        }
        assert!("posegraph".parse::<TaskKind>().is_err());
    }

    #[test]
    fn empty_json_is_orbslam2_behaviour() {
        let config: TaskSolverConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(config, TaskSolverConfig::default());
        assert_eq!(config.method, Method::LevenbergMarquardt);
        assert_eq!(config.schedule, Schedule::G2o);
        let options = config.solver_options(TaskKind::EssentialGraph, 20);
        assert_eq!(options.initial_lambda, Some(1e-16));
        assert_eq!(options.max_iterations, 20);
        assert_eq!(options.linear_solver, LinearSolverKind::SparseCholesky);
        let options = config.solver_options(TaskKind::Pose, 10);
        assert_eq!(options.initial_lambda, None);
        assert_eq!(options.tau, 1e-5);
        assert_eq!(options.linear_solver, LinearSolverKind::DenseCholesky);
        assert_eq!(config.iterations_for(TaskKind::Pose), vec![10, 10, 10, 10]);
    }

    #[test]
    fn aliases_and_overrides_parse() {
        let config: TaskSolverConfig = serde_json::from_str(
            r#"{"method": "dl", "schedule": "ceres", "iterations": [3, 4], "linear_solver": "dense-schur",
                "robust_kernel": "cauchy", "kernel_delta": 2.0, "max_time_s": 0.5}"#,
        )
        .unwrap();
        assert_eq!(config.method, Method::Dogleg);
        config.validate(TaskKind::LocalBa).unwrap();
        let options = config.solver_options(TaskKind::LocalBa, 4);
        assert_eq!(options.linear_solver, LinearSolverKind::DenseSchur);
        assert_eq!(options.max_time, Some(Duration::from_millis(500)));
        assert_eq!(
            config.kernel(Some(1.0)),
            RobustKernel::Cauchy { delta: 2.0 }
        );
        let json = serde_json::to_string(&config).unwrap();
        assert_eq!(
            serde_json::from_str::<TaskSolverConfig>(&json).unwrap(),
            config
        );
    }

    #[test]
    fn unknown_names_and_fields_are_errors() {
        let err = serde_json::from_str::<TaskSolverConfig>(r#"{"method": "newton"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown method 'newton'"), "{err}");
        let err = serde_json::from_str::<TaskSolverConfig>(r#"{"metod": "lm"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown field `metod`"), "{err}");
        let err = serde_json::from_str::<TaskSolverConfig>(r#"{"robust_kernel": "welsch"}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("welsch"), "{err}");
    }

    #[test]
    fn validation_names_the_field() {
        let mut config = TaskSolverConfig::with_method(Method::SubspaceDogleg, Schedule::G2o);
        assert_eq!(
            config.validate(TaskKind::Pose).unwrap_err().field,
            "pose.method"
        );
        config.schedule = Schedule::Ceres;
        config.validate(TaskKind::Pose).unwrap();
        config.iterations = Some(vec![10, 10]);
        let err = config.validate(TaskKind::Pose).unwrap_err();
        assert_eq!(err.field, "pose.iterations");
        assert!(err.reason.contains("expected 4"), "{err}");
        let config = TaskSolverConfig {
            tau: Some(-1.0),
            ..TaskSolverConfig::default()
        };
        assert_eq!(
            config.validate(TaskKind::Sim3).unwrap_err().field,
            "sim3.tau"
        );
        for (threads, valid) in [(0, false), (MAX_TASK_THREADS, true), (100_000, false)] {
            let config = TaskSolverConfig {
                threads,
                ..TaskSolverConfig::default()
            };
            match config.validate(TaskKind::LocalBa) {
                Ok(()) => assert!(valid, "{threads} threads accepted"),
                Err(err) => {
                    assert!(!valid, "{threads} threads refused: {err}");
                    assert_eq!(err.field, "local_ba.threads");
                }
            }
        }
        let config = TaskSolverConfig {
            backend: Backend::Ceres,
            ..TaskSolverConfig::default()
        };
        if ceres::AVAILABLE {
            config.validate(TaskKind::GlobalBa).unwrap();
        } else {
            assert_eq!(
                config.validate(TaskKind::GlobalBa).unwrap_err().field,
                "global_ba.backend"
            );
        }
    }

    #[test]
    fn ceres_backend_configuration_is_validated() {
        let native_with_ceres_options: TaskSolverConfig =
            serde_json::from_str(r#"{"ceres": {"use_nonmonotonic_steps": true}}"#).unwrap();
        assert_eq!(
            native_with_ceres_options
                .validate(TaskKind::Pose)
                .unwrap_err()
                .field,
            "pose.ceres"
        );
        let config: TaskSolverConfig = serde_json::from_str(
            r#"{"backend": "ceres", "method": "sdl", "ceres": {"linear_solver_type": "dense-qr"}}"#,
        )
        .unwrap();
        let options = config.solver_options(TaskKind::Sim3, 5);
        assert_eq!(options.schedule, Schedule::Ceres);
        assert_eq!(options.function_tolerance, 1e-6);
        assert_eq!(options.ceres, Some(config.ceres.clone()));
        assert_eq!(config.effective_schedule(), Schedule::Ceres);
        if !ceres::AVAILABLE {
            let err = config.validate(TaskKind::Sim3).unwrap_err();
            assert_eq!(err.field, "sim3.backend");
            assert!(err.reason.contains("--features ceres"), "{err}");
            return;
        }
        config.validate(TaskKind::Sim3).unwrap();
        let gauss_newton = TaskSolverConfig {
            method: Method::GaussNewton,
            ..config.clone()
        };
        assert_eq!(
            gauss_newton.validate(TaskKind::Sim3).unwrap_err().field,
            "sim3.method"
        );
        let tau = TaskSolverConfig {
            tau: Some(1e-5),
            ..config.clone()
        };
        assert_eq!(tau.validate(TaskKind::Sim3).unwrap_err().field, "sim3.tau");
        let iterative_dogleg: TaskSolverConfig = serde_json::from_str(
            r#"{"backend": "ceres", "method": "dl", "ceres": {"linear_solver_type": "cgnr"}}"#,
        )
        .unwrap();
        assert_eq!(
            iterative_dogleg
                .validate(TaskKind::LocalBa)
                .unwrap_err()
                .field,
            "local_ba.ceres.linear_solver_type"
        );
    }

    #[test]
    fn task_configs_are_per_task() {
        let configs: TaskConfigs =
            serde_json::from_str(r#"{"local_ba": {"method": "gn"}, "sim3": {"method": "dl"}}"#)
                .unwrap();
        assert_eq!(configs.get(TaskKind::LocalBa).method, Method::GaussNewton);
        assert_eq!(configs.get(TaskKind::Sim3).method, Method::Dogleg);
        assert_eq!(
            configs.get(TaskKind::Pose).method,
            Method::LevenbergMarquardt
        );
        configs.validate().unwrap();
        let err = serde_json::from_str::<TaskConfigs>(r#"{"posegraph": {}}"#).unwrap_err();
        assert!(
            err.to_string().contains("unknown field `posegraph`"),
            "{err}"
        );
    }

    #[test]
    fn thread_cpu_time_advances_with_work() {
        let Some(before) = thread_cpu_time() else {
            eprintln!("skipping: no per-thread CPU clock on this platform");
            return;
        };
        // Busy work until the clock moves, for at most 10 s of wall time so a starved machine
        // cannot hang the test.
        let wall = Instant::now();
        let mut x = 0u64;
        let mut after = before;
        while after <= before && wall.elapsed() < Duration::from_secs(10) {
            for i in 0..1_000_000u64 {
                x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(i));
            }
            after = thread_cpu_time().unwrap();
        }
        assert!(
            after > before,
            "thread CPU time did not advance in 10 s of busy work"
        );
    }

    #[test]
    fn kernel_defaults_follow_orbslam2() {
        let config = TaskSolverConfig::default();
        assert_eq!(
            config.kernel(Some(orb_constants::huber_mono())),
            RobustKernel::Huber {
                delta: 5.991f64.sqrt()
            }
        );
        assert_eq!(config.kernel(None), RobustKernel::None);
    }
}
