//! Experiments: configuration (JSON, also the published `data.json` shape, canonical form and
//! hash, sweep expansion), per-run metrics and statistics for comparing configurations.
//!
//! Built so far: [`config`], [`metrics`], [`stats`] and [`provenance`]. The runner (one child
//! process per run with progress events) and `slamopt run`/`sweep` come with the SLAM system;
//! they store their results through [`crate::store`].

pub mod config;
pub mod metrics;
pub mod provenance;
pub mod report;
pub mod stats;

pub use config::{
    expand_grid, expand_sweep, parse_grid, parse_permute_tasks, CanonicalConfig, ConfigFileError,
    ExecutionMode, ExperimentConfig, GridAxis, SensorChoice, SettingsOverrides,
};
