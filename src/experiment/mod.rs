//! Experiments: configuration (JSON, also the published `data.json` shape, canonical form and
//! hash, sweep expansion), per-run metrics and statistics for comparing configurations.
//!
//! Built: [`config`], [`metrics`], [`stats`], [`provenance`], [`report`], the [`runner`] (the
//! parent side: one child process per run, progress events, cancellation, sweeps with N
//! concurrent workers), the sweep requests both front ends make ([`sweeps`]: plan, store,
//! resume) and the [`worker`] (the child side: heartbeats, the SLAM run, storing
//! results through [`crate::store`]), and the Slurm executor of sweeps ([`slurm`]: job-array
//! scripts, submission, member states; [`shard`]: one member per shard, collect).

pub mod config;
pub mod default_dataset;
pub mod loop_report;
pub mod metrics;
pub mod provenance;
pub mod report;
pub mod runner;
pub mod shard;
pub mod slam_engine;
pub mod slurm;
pub mod stats;
pub mod sweeps;
pub mod worker;

pub use config::{
    expand_grid, expand_sweep, parse_grid, parse_permute_tasks, CanonicalConfig, ConfigFileError,
    ExecutionMode, ExperimentConfig, GridAxis, SensorChoice, SettingsOverrides,
};
