//! Sweep requests: the application layer `slamopt sweep` and the TUI's configure tab both
//! call, so that a sweep is expanded, checked and stored one way.
//!
//! A [`SweepRequest`] is plain data: the base configuration, the grid axes and the permuted
//! tasks (parsed by the front end: `--grid`, `--permute-methods`, the configure form), the
//! dataset folders, repeats, seeds, tags and a name. [`plan_sweep`]
//! expands and checks it without touching the database (a task both in the grid and in the
//! permutation, thread counts, vocabularies, the sensor of every dataset), so bad input is an
//! error before anything is stored; [`store_sweep`] then stores the sweep, its configurations
//! and members and returns the jobs to run. [`resume_sweep`] rebuilds the jobs of a stored
//! sweep from its [`SweepSpec`].

use std::collections::HashMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::config::{
    check_task_threads, expand_sweep, format_grid, format_permute_tasks, ConfigFileError,
    ExperimentConfig, GridAxis, SensorChoice,
};
use super::runner::{member_config, RunnerError, SweepJob};
use super::worker::{open_for_sensor, sensor_choice};
use crate::problems::TaskKind;
use crate::store::{NewSweepMember, RunStatus, Store};

/// What a front end asks for.
#[derive(Clone, Debug)]
pub struct SweepRequest {
    /// The configuration every member starts from (its `dataset` is ignored: see `datasets`).
    pub base: ExperimentConfig,
    /// The grid over configuration fields (empty: the base configuration alone).
    pub grid: Vec<GridAxis>,
    /// The tasks whose method × schedule pairs are permuted.
    pub permute_methods: Vec<TaskKind>,
    /// The dataset folders, already resolved (each member runs on each).
    pub datasets: Vec<PathBuf>,
    /// Runs per configuration and dataset (≥ 1).
    pub repeats: usize,
    /// The members' seed (`seed + repeat` with `vary_seed`).
    pub seed: u64,
    /// Whether repeats differ by seed.
    pub vary_seed: bool,
    /// Tags of every member's run.
    pub tags: Vec<String>,
    /// The sweep's name (default: the grid, the permutation and the repeats).
    pub name: Option<String>,
    /// Where the request came from, for error messages (`--grid`, `configure tab`).
    pub source_name: String,
}

/// The stored specification of a sweep: what resuming it needs, and what it was asked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// The grid text.
    pub grid: Option<String>,
    /// The permuted tasks' text.
    pub permute_methods: Option<String>,
    /// The dataset folders.
    pub datasets: Vec<String>,
    /// Runs per configuration and dataset.
    pub repeats: usize,
    /// The base seed.
    pub seed: u64,
    /// Whether repeats differ by seed.
    pub vary_seed: bool,
    /// Tags of the members' runs.
    pub tags: Vec<String>,
}

/// An expanded and checked request, not stored yet.
#[derive(Clone, Debug)]
pub struct SweepPlan {
    /// The sweep's name.
    pub name: String,
    /// Its specification.
    pub spec: SweepSpec,
    /// Every configuration (sensor resolved, no dataset) with the folder it runs on; each is
    /// stored `spec.repeats` times.
    pub configurations: Vec<(ExperimentConfig, PathBuf)>,
}

/// A stored sweep with the jobs to run.
#[derive(Clone, Debug)]
pub struct StoredSweep {
    /// The sweep's id.
    pub sweep_id: i64,
    /// The members to run, with their configurations.
    pub jobs: Vec<SweepJob>,
    /// Its specification.
    pub spec: SweepSpec,
}

/// A resumed sweep: the members still to run, and how many are running elsewhere.
#[derive(Clone, Debug)]
pub struct ResumedSweep {
    /// The sweep with the members to run again.
    pub sweep: StoredSweep,
    /// Members still running in another process, left alone.
    pub still_running: usize,
}

/// The default name of a sweep: `GRID; permute TASKS × N repeat(s)` (`base configuration`
/// without either).
fn sweep_name(grid: Option<&str>, permute: Option<&str>, repeats: usize) -> String {
    let mut parts = Vec::new();
    if let Some(grid) = grid {
        parts.push(grid.to_string());
    }
    if let Some(permute) = permute {
        parts.push(format!("permute {permute}"));
    }
    if parts.is_empty() {
        parts.push("base configuration".into());
    }
    format!("{} × {repeats} repeat(s)", parts.join("; "))
}

/// Expands and checks `request` without touching the database.
pub fn plan_sweep(request: &SweepRequest) -> Result<SweepPlan, RunnerError> {
    let source = request.source_name.as_str();
    if request.repeats == 0 {
        return Err(ConfigFileError::Invalid {
            source_name: source.to_string(),
            field: "repeats".into(),
            reason: "must be at least 1".into(),
        }
        .into());
    }
    let mut base = request.base.clone();
    base.dataset = None;
    let grid = (!request.grid.is_empty()).then_some(request.grid.as_slice());
    let configs = expand_sweep(&base, grid, &request.permute_methods)?;
    for config in &configs {
        check_task_threads(&config.tasks, source)?;
        config.check_vocabulary(source)?;
    }
    let mut configurations = Vec::new();
    for dir in &request.datasets {
        // Each dataset is opened once per distinct sensor choice, not once per configuration.
        let mut resolved: HashMap<SensorChoice, SensorChoice> = HashMap::new();
        for (index, config) in configs.iter().enumerate() {
            let mut config = config.clone();
            let sensor = match resolved.get(&config.sensor) {
                Some(sensor) => *sensor,
                None => {
                    let source = format!("sweep configuration {index}");
                    let (_, sensor) = open_for_sensor(dir, config.sensor, &source)?;
                    resolved.insert(config.sensor, sensor_choice(sensor));
                    sensor_choice(sensor)
                }
            };
            config.sensor = sensor;
            config.dataset = None;
            configurations.push((config, dir.clone()));
        }
    }
    let grid_text = grid.map(format_grid);
    let permute_text = (!request.permute_methods.is_empty())
        .then(|| format_permute_tasks(&request.permute_methods));
    let spec = SweepSpec {
        grid: grid_text,
        permute_methods: permute_text,
        datasets: request
            .datasets
            .iter()
            .map(|d| d.display().to_string())
            .collect(),
        repeats: request.repeats,
        seed: request.seed,
        vary_seed: request.vary_seed,
        tags: request.tags.clone(),
    };
    let name = request.name.clone().unwrap_or_else(|| {
        sweep_name(
            spec.grid.as_deref(),
            spec.permute_methods.as_deref(),
            request.repeats,
        )
    });
    Ok(SweepPlan {
        name,
        spec,
        configurations,
    })
}

/// Stores a planned sweep (its configurations, then the sweep with `repeats` members per
/// configuration) and returns its jobs.
pub fn store_sweep(store: &mut Store, plan: &SweepPlan) -> Result<StoredSweep, RunnerError> {
    let mut members = Vec::new();
    for (config, dir) in &plan.configurations {
        let canonical = config.canonical();
        let config_id = store.insert_config(&canonical.hash, &canonical.json)?;
        for repeat_index in 0..plan.spec.repeats {
            members.push(NewSweepMember {
                config_id,
                dataset_path: Some(dir.display().to_string()),
                repeat_index,
            });
        }
    }
    let spec_json = serde_json::to_string(&plan.spec).map_err(RunnerError::SweepSpecJson)?;
    let sweep_id = store.insert_sweep(&plan.name, &spec_json, &members)?;
    let jobs = jobs_of(store, sweep_id, &plan.spec, |_| true)?;
    Ok(StoredSweep {
        sweep_id,
        jobs,
        spec: plan.spec.clone(),
    })
}

/// The members of stored sweep `sweep_id` still to run: `queued`, `stale` and `cancelled`
/// ones, and `failed` ones with `retry_failed`; members running in another process are left
/// alone (counted).
pub fn resume_sweep(
    store: &Store,
    sweep_id: i64,
    retry_failed: bool,
) -> Result<ResumedSweep, RunnerError> {
    let sweep = store.get_sweep(sweep_id)?;
    let spec: SweepSpec =
        serde_json::from_str(&sweep.spec_json).map_err(|e| RunnerError::SweepSpec {
            sweep_id,
            reason: e.to_string(),
        })?;
    let still_running = store
        .sweep_members(sweep_id)?
        .iter()
        .filter(|m| m.status == RunStatus::Running)
        .count();
    let jobs = jobs_of(store, sweep_id, &spec, |status| match status {
        RunStatus::Queued | RunStatus::Stale | RunStatus::Cancelled => true,
        RunStatus::Failed => retry_failed,
        _ => false,
    })?;
    Ok(ResumedSweep {
        sweep: StoredSweep {
            sweep_id,
            jobs,
            spec,
        },
        still_running,
    })
}

/// The jobs of the members of `sweep_id` whose status `wanted` accepts.
fn jobs_of(
    store: &Store,
    sweep_id: i64,
    spec: &SweepSpec,
    wanted: impl Fn(RunStatus) -> bool,
) -> Result<Vec<SweepJob>, RunnerError> {
    store
        .sweep_members(sweep_id)?
        .into_iter()
        .filter(|member| wanted(member.status))
        .map(|member| {
            let config = member_config(store, &member, spec.seed, spec.vary_seed)?;
            Ok(SweepJob { member, config })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::config::{parse_grid, parse_permute_tasks};

    fn request(grid: Option<&str>, permute: Option<&str>) -> SweepRequest {
        SweepRequest {
            base: ExperimentConfig::default(),
            grid: grid
                .map(|text| parse_grid(text).expect("grid"))
                .unwrap_or_default(),
            permute_methods: permute
                .map(|text| parse_permute_tasks(text).expect("tasks"))
                .unwrap_or_default(),
            datasets: Vec::new(),
            repeats: 2,
            seed: 5,
            vary_seed: true,
            tags: vec!["t".into()],
            name: None,
            source_name: "--grid".into(),
        }
    }

    #[test]
    fn a_task_in_the_grid_and_the_permutation_is_refused_before_anything_is_stored() {
        let error = plan_sweep(&request(Some("tasks.pose.method=lm,gn"), Some("pose")))
            .expect_err("pose twice");
        assert!(error.is_bad_input(), "{error}");
        assert!(error.to_string().contains("pose"), "{error}");
    }

    #[test]
    fn zero_repeats_and_bad_threads_name_their_field() {
        let mut zero = request(None, None);
        zero.repeats = 0;
        let error = plan_sweep(&zero).expect_err("no repeats");
        assert!(error.to_string().contains("repeats"), "{error}");
        let error = plan_sweep(&request(Some("tasks.pose.threads=100000"), None))
            .expect_err("too many threads");
        assert!(
            error.to_string().contains("--grid: tasks.pose.threads"),
            "{error}"
        );
    }

    #[test]
    fn the_plan_holds_the_specification_and_a_default_name() {
        let plan = plan_sweep(&request(Some("seed=1,2"), None)).expect("plans");
        assert_eq!(plan.name, "seed=1,2 × 2 repeat(s)");
        assert_eq!(plan.spec.repeats, 2);
        assert!(plan.spec.vary_seed);
        assert!(plan.configurations.is_empty(), "no dataset folders given");
        let text = serde_json::to_string(&plan.spec).expect("serialises");
        let back: SweepSpec = serde_json::from_str(&text).expect("parses");
        assert_eq!(back, plan.spec);
        assert_eq!(
            plan_sweep(&request(None, None)).expect("plans").name,
            "base configuration × 2 repeat(s)"
        );
    }
}
