//! The six ORB-SLAM2 optimization tasks (`pose`, `local_ba`, `global_ba`, `sim3`,
//! `essential_graph`, `rotation_graph`) as builders over plain input structs, with capture and
//! replay of every instance, and the BAL and g2o file formats.
//!
//! Implemented so far: the benchmark problem files — [`posegraph`] (g2o pose graphs with the
//! `log` and `g2o` residual conventions) and [`bal`] (BAL bundle adjustment with the exact BAL
//! projection). The six tasks and capture/replay come with the SLAM-problems issue.

pub mod bal;
pub mod pose_graph_tasks;
pub mod posegraph;
pub mod sim3;
pub mod task;

pub use task::{
    orb_constants, run_round, Backend, ConfigError, KernelKind, RoundReport, Task, TaskConfigs,
    TaskControl, TaskCounts, TaskError, TaskKind, TaskOutcome, TaskReport, TaskSolverConfig,
    TaskTimer,
};
