//! Bulk read queries for history views (the TUI's History tab): every run with its metrics,
//! first APE/RPE, task configurations, per-task call totals, tags and notes, read with one
//! query per table instead of one per run, so a history of 10,000 runs loads in well under a
//! second.

use std::collections::HashMap;

use super::records::{RunFilter, RunMetrics, RunRecord};
use super::{Store, StoreError};
use crate::problems::{TaskConfigs, TaskKind, TaskSolverConfig};

/// Calls of one task in a run and their total wall time.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TaskCallTotal {
    /// Number of calls.
    pub calls: usize,
    /// Sum of wall times (s).
    pub wall_time_s: f64,
}

/// One run as a history view shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSummary {
    /// The run row.
    pub run: RunRecord,
    /// Its metrics, when stored.
    pub metrics: Option<RunMetrics>,
    /// rmse of its first APE.
    pub ape_rmse: Option<f64>,
    /// rmse of its first RPE.
    pub rpe_rmse: Option<f64>,
    /// The task configurations, when stored (imports have none).
    pub task_configs: Option<TaskConfigs>,
    /// Calls and time per task, in [`TaskKind::ALL`] order.
    pub task_totals: [TaskCallTotal; 6],
    /// Tags, sorted.
    pub tags: Vec<String>,
    /// Note texts, oldest first.
    pub notes: Vec<String>,
}

fn task_index(task: TaskKind) -> usize {
    TaskKind::ALL
        .iter()
        .position(|known| *known == task)
        .unwrap_or(0)
}

impl Store {
    /// Every run (newest first) with what a history table shows, read in one pass per table.
    pub fn run_summaries(&self) -> Result<Vec<RunSummary>, StoreError> {
        let runs = self.list_runs(&RunFilter::default())?;
        let mut metrics: HashMap<i64, RunMetrics> = HashMap::new();
        {
            let context = "reading run metrics";
            let mut statement = self
                .conn
                .prepare(
                    "SELECT run_id, frames, tracked_frames, lost_frames, keyframes, map_points, \
                     loops, tracking_ms_mean, tracking_ms_median, tracking_ms_p90, \
                     tracking_ms_max, mapping_ms, loop_ms, cpu_user_s, cpu_sys_s, peak_rss_mb, \
                     est_path_length, ref_path_length FROM run_metrics",
                )
                .map_err(self.sql_error(context))?;
            let count = |value: Option<i64>| value.map(|v| usize::try_from(v).unwrap_or(0));
            let rows = statement
                .query_map([], |row| {
                    Ok((
                        row.get::<_, i64>(0)?,
                        RunMetrics {
                            frames: count(row.get(1)?),
                            tracked_frames: count(row.get(2)?),
                            lost_frames: count(row.get(3)?),
                            keyframes: count(row.get(4)?),
                            map_points: count(row.get(5)?),
                            loops: count(row.get(6)?),
                            tracking_ms_mean: row.get(7)?,
                            tracking_ms_median: row.get(8)?,
                            tracking_ms_p90: row.get(9)?,
                            tracking_ms_max: row.get(10)?,
                            mapping_ms: row.get(11)?,
                            loop_ms: row.get(12)?,
                            cpu_user_s: row.get(13)?,
                            cpu_sys_s: row.get(14)?,
                            peak_rss_mb: row.get(15)?,
                            est_path_length: row.get(16)?,
                            ref_path_length: row.get(17)?,
                        },
                    ))
                })
                .map_err(self.sql_error(context))?;
            for row in rows {
                let (id, value) = row.map_err(self.sql_error(context))?;
                metrics.insert(id, value);
            }
        }
        let mut first_rmse: HashMap<(i64, String), f64> = HashMap::new();
        {
            let context = "reading evaluations";
            let mut statement = self
                .conn
                .prepare("SELECT run_id, metric, rmse FROM evaluations ORDER BY id")
                .map_err(self.sql_error(context))?;
            let rows = statement
                .query_map([], |row| {
                    Ok((
                        row.get::<_, i64>(0)?,
                        row.get::<_, String>(1)?,
                        row.get::<_, f64>(2)?,
                    ))
                })
                .map_err(self.sql_error(context))?;
            for row in rows {
                let (id, metric, rmse) = row.map_err(self.sql_error(context))?;
                first_rmse.entry((id, metric)).or_insert(rmse);
            }
        }
        let mut configs: HashMap<i64, TaskConfigs> = HashMap::new();
        {
            let context = "reading task configs";
            let mut statement = self
                .conn
                .prepare("SELECT run_id, task, config_json FROM task_configs")
                .map_err(self.sql_error(context))?;
            let rows = statement
                .query_map([], |row| {
                    Ok((
                        row.get::<_, i64>(0)?,
                        row.get::<_, String>(1)?,
                        row.get::<_, String>(2)?,
                    ))
                })
                .map_err(self.sql_error(context))?;
            for row in rows {
                let (id, task, json) = row.map_err(self.sql_error(context))?;
                let decode_error = |reason: String| StoreError::Decode {
                    path: self.path.clone(),
                    table: "task_configs",
                    column: "config_json",
                    reason: format!("run {id} task {task}: {reason}"),
                };
                let kind: TaskKind = task
                    .parse()
                    .map_err(|e: crate::problems::task::UnknownTask| decode_error(e.to_string()))?;
                let config: TaskSolverConfig =
                    serde_json::from_str(&json).map_err(|e| decode_error(e.to_string()))?;
                *configs.entry(id).or_default().get_mut(kind) = config;
            }
        }
        let mut totals: HashMap<i64, [TaskCallTotal; 6]> = HashMap::new();
        {
            let context = "reading task call totals";
            let mut statement = self
                .conn
                .prepare(
                    "SELECT run_id, task, COUNT(*), SUM(wall_time_s) FROM task_calls \
                     GROUP BY run_id, task",
                )
                .map_err(self.sql_error(context))?;
            let rows = statement
                .query_map([], |row| {
                    Ok((
                        row.get::<_, i64>(0)?,
                        row.get::<_, String>(1)?,
                        row.get::<_, i64>(2)?,
                        row.get::<_, f64>(3)?,
                    ))
                })
                .map_err(self.sql_error(context))?;
            for row in rows {
                let (id, task, calls, seconds) = row.map_err(self.sql_error(context))?;
                if let Ok(kind) = task.parse::<TaskKind>() {
                    totals.entry(id).or_default()[task_index(kind)] = TaskCallTotal {
                        calls: usize::try_from(calls).unwrap_or(0),
                        wall_time_s: seconds,
                    };
                }
            }
        }
        let mut tags: HashMap<i64, Vec<String>> = HashMap::new();
        let mut notes: HashMap<i64, Vec<String>> = HashMap::new();
        for (query, target, context) in [
            (
                "SELECT run_id, tag FROM tags ORDER BY run_id, tag",
                &mut tags,
                "reading tags",
            ),
            (
                "SELECT run_id, text FROM notes ORDER BY id",
                &mut notes,
                "reading notes",
            ),
        ] {
            let mut statement = self.conn.prepare(query).map_err(self.sql_error(context))?;
            let rows = statement
                .query_map([], |row| {
                    Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?))
                })
                .map_err(self.sql_error(context))?;
            for row in rows {
                let (id, text) = row.map_err(self.sql_error(context))?;
                target.entry(id).or_default().push(text);
            }
        }
        Ok(runs
            .into_iter()
            .map(|run| {
                let id = run.id;
                RunSummary {
                    metrics: metrics.remove(&id),
                    ape_rmse: first_rmse.get(&(id, "ape".to_string())).copied(),
                    rpe_rmse: first_rmse.get(&(id, "rpe".to_string())).copied(),
                    task_configs: configs.remove(&id),
                    task_totals: totals.remove(&id).unwrap_or_default(),
                    tags: tags.remove(&id).unwrap_or_default(),
                    notes: notes.remove(&id).unwrap_or_default(),
                    run,
                }
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problems::Backend;
    use crate::solver::Method;
    use crate::store::{NewRun, Provenance, RunKind, RunStatus};

    #[test]
    fn summaries_gather_every_table_per_run() {
        let mut store = Store::open_in_memory().expect("in-memory store");
        let new_run = |name: &str| NewRun {
            name: name.into(),
            kind: RunKind::Slam,
            status: RunStatus::Done,
            experiment_id: None,
            config_id: None,
            out_dir: None,
            provenance: Provenance {
                dataset_path: Some("/data/fr1_rpy".into()),
                sensor: Some("rgbd".into()),
                ..Provenance::default()
            },
        };
        let first = store.insert_run(&new_run("a")).expect("insert");
        let second = store.insert_run(&new_run("b")).expect("insert");
        let mut tasks = TaskConfigs::default();
        tasks.local_ba.method = Method::Dogleg;
        tasks.sim3.backend = Backend::Ceres;
        store.set_task_configs(first, &tasks).expect("configs");
        store
            .set_run_metrics(
                first,
                &RunMetrics {
                    keyframes: Some(12),
                    tracking_ms_mean: Some(9.5),
                    ..RunMetrics::default()
                },
            )
            .expect("metrics");
        store.add_tag(first, "baseline").expect("tag");
        store.add_tag(first, "alpha").expect("tag");
        store.add_note(first, "first note").expect("note");
        let summaries = store.run_summaries().expect("summaries");
        assert_eq!(summaries.len(), 2);
        assert_eq!(summaries[0].run.id, second, "newest first");
        assert!(summaries[0].task_configs.is_none());
        assert!(summaries[0].metrics.is_none());
        let a = &summaries[1];
        assert_eq!(a.run.id, first);
        let configs = a.task_configs.as_ref().expect("configs stored");
        assert_eq!(configs.local_ba.method, Method::Dogleg);
        assert_eq!(configs.sim3.backend, Backend::Ceres);
        assert_eq!(a.metrics.as_ref().and_then(|m| m.keyframes), Some(12));
        assert_eq!(a.tags, vec!["alpha".to_string(), "baseline".to_string()]);
        assert_eq!(a.notes, vec!["first note".to_string()]);
        assert_eq!(a.ape_rmse, None);
        assert_eq!(a.task_totals, [TaskCallTotal::default(); 6]);
    }
}
