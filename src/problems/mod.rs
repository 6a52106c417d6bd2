//! The six ORB-SLAM2 optimization tasks (`pose`, `local_ba`, `global_ba`, `sim3`,
//! `essential_graph`, `rotation_graph`) as builders over plain input structs, with capture and
//! replay of every instance, and the BAL and g2o file formats.
//!
//! Benchmark problem files: [`posegraph`] (g2o pose graphs with the `log` and `g2o` residual
//! conventions) and [`bal`] (BAL bundle adjustment with the exact BAL projection).
//! Bundle-adjustment tasks: [`pose`], [`local_ba`], [`global_ba`] over the inputs of
//! [`ba_types`], with the projection edges of [`ba_edges`], synthetic scenes in [`ba_synth`] and
//! the BAL export in [`ba_bal`]. Loop tasks: [`sim3`] and, in [`pose_graph_tasks`],
//! `essential_graph` and `rotation_graph` with their g2o export. [`capture`] writes and
//! replays one task call.

pub mod ba_bal;
pub mod ba_edges;
mod ba_problem;
pub mod ba_synth;
pub mod ba_types;
pub mod bal;
pub mod capture;
pub mod global_ba;
pub mod local_ba;
pub mod pose;
pub mod pose_graph_tasks;
pub mod posegraph;
pub mod sim3;
pub mod task;

pub use task::{
    orb_constants, run_round, Backend, ConfigError, KernelKind, RoundReport, Task, TaskConfigs,
    TaskControl, TaskCounts, TaskError, TaskKind, TaskOutcome, TaskReport, TaskSolverConfig,
    TaskTimer,
};
