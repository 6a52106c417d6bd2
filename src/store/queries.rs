//! The queries of [`Store`]: insert, update, list with filters, get and cascading delete for
//! every record type of [`super::records`].

use rusqlite::types::Type;
use rusqlite::{params, OptionalExtension, Row, TransactionBehavior};
use serde::de::DeserializeOwned;

use super::records::*;
use super::{process_alive, unix_now, Store, StoreError};
use crate::problems::{TaskConfigs, TaskKind, TaskReport, TaskSolverConfig};

/// Columns of `runs` read by [`run_from_row`], in order.
const RUN_COLUMNS: &str = "id, name, kind, status, error, pid, heartbeat_at, created_at, \
    started_at, finished_at, out_dir, experiment_id, config_id, slamopt_version, git_commit, \
    git_dirty, host, cpu_model, os, config_hash, dataset_path, dataset_hash, sensor, seed, \
    vocabulary, vocabulary_hash";

/// A conversion error of column `index` for rusqlite.
fn conversion_error(index: usize, reason: String) -> rusqlite::Error {
    rusqlite::Error::FromSqlConversionFailure(index, Type::Text, reason.into())
}

/// Reads text column `index` and parses it with `parse`.
fn parse_column<T>(
    row: &Row<'_>,
    index: usize,
    parse: impl FnOnce(&str) -> Result<T, String>,
) -> rusqlite::Result<T> {
    let text: String = row.get(index)?;
    parse(&text).map_err(|reason| conversion_error(index, reason))
}

/// Decodes a kebab/lowercase enum name through its serde representation.
fn enum_from_name<T: DeserializeOwned>(name: &str) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(name.to_string())).map_err(|e| e.to_string())
}

/// The serde name of an enum value (`"levenberg-marquardt"`).
fn enum_name<T: serde::Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(name)) => name,
        Ok(other) => other.to_string(),
        Err(e) => format!("<{e}>"),
    }
}

fn run_kind_from_name(name: &str) -> Result<RunKind, String> {
    match name {
        "slam" => Ok(RunKind::Slam),
        "import" => Ok(RunKind::Import),
        other => Err(format!("unknown run kind '{other}'")),
    }
}

fn run_from_row(row: &Row<'_>) -> rusqlite::Result<RunRecord> {
    let seed: Option<i64> = row.get(23)?;
    Ok(RunRecord {
        id: row.get(0)?,
        name: row.get(1)?,
        kind: parse_column(row, 2, run_kind_from_name)?,
        status: parse_column(row, 3, |s| {
            s.parse().map_err(|e: UnknownStatus| e.to_string())
        })?,
        error: row.get(4)?,
        pid: row.get(5)?,
        heartbeat_at: row.get(6)?,
        created_at: row.get(7)?,
        started_at: row.get(8)?,
        finished_at: row.get(9)?,
        out_dir: row.get(10)?,
        experiment_id: row.get(11)?,
        config_id: row.get(12)?,
        provenance: Provenance {
            slamopt_version: row.get(13)?,
            git_commit: row.get(14)?,
            git_dirty: row.get(15)?,
            host: row.get(16)?,
            cpu_model: row.get(17)?,
            os: row.get(18)?,
            config_hash: row.get(19)?,
            dataset_path: row.get(20)?,
            dataset_hash: row.get(21)?,
            sensor: row.get(22)?,
            seed: seed.map(|s| s as u64),
            vocabulary: row.get(24)?,
            vocabulary_hash: row.get(25)?,
        },
    })
}

fn to_i64(value: usize) -> i64 {
    i64::try_from(value).unwrap_or(i64::MAX)
}

fn opt_to_i64(value: Option<usize>) -> Option<i64> {
    value.map(to_i64)
}

fn to_usize(value: i64) -> usize {
    usize::try_from(value).unwrap_or(0)
}

fn opt_to_usize(value: Option<i64>) -> Option<usize> {
    value.map(to_usize)
}

impl Store {
    // ----- experiments -------------------------------------------------------------------

    /// Inserts an experiment, or returns the id of the one with this name.
    pub fn ensure_experiment(&mut self, name: &str, description: &str) -> Result<i64, StoreError> {
        let tx = begin(&mut self.conn, &self.path)?;
        tx.execute(
            "INSERT OR IGNORE INTO experiments (name, description, created_at) VALUES (?1, ?2, ?3)",
            params![name, description, unix_now()],
        )
        .map_err(sql(&self.path, "inserting an experiment"))?;
        let id = tx
            .query_row(
                "SELECT id FROM experiments WHERE name = ?1",
                [name],
                |row| row.get(0),
            )
            .map_err(sql(&self.path, "reading an experiment"))?;
        tx.commit().map_err(sql(&self.path, "commit"))?;
        Ok(id)
    }

    /// All experiments, oldest first.
    pub fn list_experiments(&self) -> Result<Vec<ExperimentRecord>, StoreError> {
        let mut statement = self
            .conn
            .prepare("SELECT id, name, description, created_at FROM experiments ORDER BY id")
            .map_err(sql(&self.path, "listing experiments"))?;
        let rows = statement
            .query_map([], |row| {
                Ok(ExperimentRecord {
                    id: row.get(0)?,
                    name: row.get(1)?,
                    description: row.get(2)?,
                    created_at: row.get(3)?,
                })
            })
            .map_err(sql(&self.path, "listing experiments"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "listing experiments"))
    }

    // ----- configs -----------------------------------------------------------------------

    /// Inserts a configuration unless one with the same hash exists; returns its id either way.
    /// A different JSON under an existing hash is refused (a hash collision or a bug).
    pub fn insert_config(&mut self, hash: &str, canonical_json: &str) -> Result<i64, StoreError> {
        let tx = begin(&mut self.conn, &self.path)?;
        tx.execute(
            "INSERT OR IGNORE INTO configs (hash, canonical_json, created_at) VALUES (?1, ?2, ?3)",
            params![hash, canonical_json, unix_now()],
        )
        .map_err(sql(&self.path, "inserting a config"))?;
        let (id, stored): (i64, String) = tx
            .query_row(
                "SELECT id, canonical_json FROM configs WHERE hash = ?1",
                [hash],
                |row| Ok((row.get(0)?, row.get(1)?)),
            )
            .map_err(sql(&self.path, "reading a config"))?;
        tx.commit().map_err(sql(&self.path, "commit"))?;
        if stored != canonical_json {
            return Err(StoreError::Invalid {
                field: "config hash".into(),
                reason: format!("hash {hash} is already stored for a different configuration"),
            });
        }
        Ok(id)
    }

    /// The configuration with row id `id`.
    pub fn get_config(&self, id: i64) -> Result<ConfigRecord, StoreError> {
        self.conn
            .query_row(
                "SELECT id, hash, canonical_json FROM configs WHERE id = ?1",
                [id],
                config_from_row,
            )
            .optional()
            .map_err(sql(&self.path, "reading a config"))?
            .ok_or(StoreError::NotFound {
                what: "config",
                id: id.to_string(),
            })
    }

    /// The configuration with this hash, if stored.
    pub fn config_by_hash(&self, hash: &str) -> Result<Option<ConfigRecord>, StoreError> {
        self.conn
            .query_row(
                "SELECT id, hash, canonical_json FROM configs WHERE hash = ?1",
                [hash],
                config_from_row,
            )
            .optional()
            .map_err(sql(&self.path, "reading a config"))
    }

    /// Number of stored configurations.
    pub fn count_configs(&self) -> Result<usize, StoreError> {
        self.conn
            .query_row("SELECT COUNT(*) FROM configs", [], |row| {
                row.get::<_, i64>(0)
            })
            .map(to_usize)
            .map_err(sql(&self.path, "counting configs"))
    }

    // ----- runs --------------------------------------------------------------------------

    /// Inserts a run; returns its id.
    pub fn insert_run(&mut self, run: &NewRun) -> Result<i64, StoreError> {
        let p = &run.provenance;
        let now = unix_now();
        let finished = run.status.is_final().then_some(now);
        let tx = begin(&mut self.conn, &self.path)?;
        tx.execute(
            "INSERT INTO runs (experiment_id, config_id, name, kind, status, created_at, \
             finished_at, out_dir, slamopt_version, git_commit, git_dirty, host, cpu_model, os, \
             config_hash, dataset_path, dataset_hash, sensor, seed, vocabulary, vocabulary_hash) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, \
             ?18, ?19, ?20, ?21)",
            params![
                run.experiment_id,
                run.config_id,
                run.name,
                run.kind.as_str(),
                run.status.as_str(),
                now,
                finished,
                run.out_dir,
                p.slamopt_version,
                p.git_commit,
                p.git_dirty,
                p.host,
                p.cpu_model,
                p.os,
                p.config_hash,
                p.dataset_path,
                p.dataset_hash,
                p.sensor,
                p.seed.map(|s| s as i64),
                p.vocabulary,
                p.vocabulary_hash,
            ],
        )
        .map_err(sql(&self.path, "inserting a run"))?;
        let id = tx.last_insert_rowid();
        tx.commit().map_err(sql(&self.path, "commit"))?;
        Ok(id)
    }

    /// The run with id `id` (`no run N` when absent).
    pub fn get_run(&self, id: i64) -> Result<RunRecord, StoreError> {
        self.conn
            .query_row(
                &format!("SELECT {RUN_COLUMNS} FROM runs WHERE id = ?1"),
                [id],
                run_from_row,
            )
            .optional()
            .map_err(sql(&self.path, "reading a run"))?
            .ok_or(StoreError::NotFound {
                what: "run",
                id: id.to_string(),
            })
    }

    /// Runs matching `filter`, newest first.
    pub fn list_runs(&self, filter: &RunFilter) -> Result<Vec<RunRecord>, StoreError> {
        let mut conditions = Vec::new();
        let mut values: Vec<rusqlite::types::Value> = Vec::new();
        if let Some(status) = filter.status {
            conditions.push("status = ?");
            values.push(status.as_str().to_string().into());
        }
        if let Some(dataset) = &filter.dataset {
            conditions.push("instr(COALESCE(dataset_path, ''), ?) > 0");
            values.push(dataset.clone().into());
        }
        if let Some(tag) = &filter.tag {
            conditions.push("id IN (SELECT run_id FROM tags WHERE tag = ?)");
            values.push(tag.clone().into());
        }
        if let Some(hash) = &filter.config_hash {
            conditions.push("config_hash = ?");
            values.push(hash.clone().into());
        }
        let mut query = format!("SELECT {RUN_COLUMNS} FROM runs");
        if !conditions.is_empty() {
            query.push_str(" WHERE ");
            query.push_str(&conditions.join(" AND "));
        }
        query.push_str(" ORDER BY id DESC");
        if let Some(limit) = filter.limit {
            query.push_str(&format!(" LIMIT {limit}"));
        }
        let mut statement = self
            .conn
            .prepare(&query)
            .map_err(sql(&self.path, "listing runs"))?;
        let rows = statement
            .query_map(rusqlite::params_from_iter(values), run_from_row)
            .map_err(sql(&self.path, "listing runs"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "listing runs"))
    }

    /// Marks a run `running` in process `pid`, with a first heartbeat.
    pub fn start_run(&mut self, id: i64, pid: u32) -> Result<(), StoreError> {
        let now = unix_now();
        self.update_run(
            id,
            "UPDATE runs SET status = 'running', pid = ?2, started_at = ?3, heartbeat_at = ?3, \
             error = NULL, finished_at = NULL WHERE id = ?1",
            params![id, i64::from(pid), now],
        )
    }

    /// Records that the worker of a running run is alive.
    pub fn heartbeat(&mut self, id: i64) -> Result<(), StoreError> {
        self.update_run(
            id,
            "UPDATE runs SET heartbeat_at = ?2 WHERE id = ?1",
            params![id, unix_now()],
        )
    }

    /// Sets a run's final (or new) status and error text; a final status stamps `finished_at`.
    pub fn finish_run(
        &mut self,
        id: i64,
        status: RunStatus,
        error: Option<&str>,
    ) -> Result<(), StoreError> {
        let finished = status.is_final().then(unix_now);
        self.update_run(
            id,
            "UPDATE runs SET status = ?2, error = ?3, finished_at = ?4 WHERE id = ?1",
            params![id, status.as_str(), error, finished],
        )
    }

    /// Sets a run's output folder.
    pub fn set_out_dir(&mut self, id: i64, out_dir: &str) -> Result<(), StoreError> {
        self.update_run(
            id,
            "UPDATE runs SET out_dir = ?2 WHERE id = ?1",
            params![id, out_dir],
        )
    }

    fn update_run(
        &mut self,
        id: i64,
        statement: &str,
        values: impl rusqlite::Params,
    ) -> Result<(), StoreError> {
        self.update_one("run", id, statement, values)
    }

    /// Runs an UPDATE that must change exactly the row of `what` number `id`; `NotFound` when
    /// it changed none.
    fn update_one(
        &mut self,
        what: &'static str,
        id: i64,
        statement: &str,
        values: impl rusqlite::Params,
    ) -> Result<(), StoreError> {
        let context = format!("updating a {what}");
        let changed = self
            .conn
            .execute(statement, values)
            .map_err(sql(&self.path, &context))?;
        if changed == 0 {
            return Err(StoreError::NotFound {
                what,
                id: id.to_string(),
            });
        }
        Ok(())
    }

    /// Deletes a run and everything attached to it (task calls, trajectories, results, tags,
    /// notes...); sweep members keep their row with the run unset.
    pub fn delete_run(&mut self, id: i64) -> Result<(), StoreError> {
        let changed = self
            .conn
            .execute("DELETE FROM runs WHERE id = ?1", [id])
            .map_err(sql(&self.path, "deleting a run"))?;
        if changed == 0 {
            return Err(StoreError::NotFound {
                what: "run",
                id: id.to_string(),
            });
        }
        Ok(())
    }

    /// Marks `stale` every `running` run whose process is gone (`/proc/<pid>` absent, checked
    /// only for runs started on this host) or whose heartbeat is older than `stale_after_s`
    /// seconds. Sweep members of those runs become `stale` too. Returns the ids marked.
    pub fn mark_stale_runs(&mut self, stale_after_s: f64) -> Result<Vec<i64>, StoreError> {
        let host = super::current_host();
        let now = unix_now();
        let running = self.list_runs(&RunFilter {
            status: Some(RunStatus::Running),
            ..RunFilter::default()
        })?;
        let stale: Vec<i64> = running
            .iter()
            .filter(|run| {
                let dead =
                    run.provenance.host == host && run.pid.is_some_and(|p| !process_alive(p));
                let beat = run
                    .heartbeat_at
                    .or(run.started_at)
                    .unwrap_or(run.created_at);
                dead || now - beat > stale_after_s
            })
            .map(|run| run.id)
            .collect();
        let tx = begin(&mut self.conn, &self.path)?;
        for id in &stale {
            tx.execute(
                "UPDATE runs SET status = 'stale', finished_at = ?2, \
                 error = COALESCE(error, 'worker process died or stopped heart-beating') \
                 WHERE id = ?1 AND status = 'running'",
                params![id, now],
            )
            .map_err(sql(&self.path, "marking a run stale"))?;
            tx.execute(
                "UPDATE sweep_members SET status = 'stale' WHERE run_id = ?1 AND status = 'running'",
                [id],
            )
            .map_err(sql(&self.path, "marking a sweep member stale"))?;
        }
        tx.commit().map_err(sql(&self.path, "commit"))?;
        Ok(stale)
    }

    // ----- task configs ------------------------------------------------------------------

    /// Records the six task configurations a run uses (replacing earlier ones).
    pub fn set_task_configs(&mut self, run_id: i64, tasks: &TaskConfigs) -> Result<(), StoreError> {
        let tx = begin(&mut self.conn, &self.path)?;
        tx.execute("DELETE FROM task_configs WHERE run_id = ?1", [run_id])
            .map_err(sql(&self.path, "replacing task configs"))?;
        for task in TaskKind::ALL {
            let json = serde_json::to_string(tasks.get(task)).map_err(|e| StoreError::Invalid {
                field: format!("tasks.{task}"),
                reason: e.to_string(),
            })?;
            tx.execute(
                "INSERT INTO task_configs (run_id, task, config_json) VALUES (?1, ?2, ?3)",
                params![run_id, task.key(), json],
            )
            .map_err(sql(&self.path, "inserting task configs"))?;
        }
        tx.commit().map_err(sql(&self.path, "commit"))
    }

    /// The task configurations of a run; tasks without a row get the default.
    pub fn task_configs(&self, run_id: i64) -> Result<TaskConfigs, StoreError> {
        let mut statement = self
            .conn
            .prepare("SELECT task, config_json FROM task_configs WHERE run_id = ?1")
            .map_err(sql(&self.path, "reading task configs"))?;
        let rows = statement
            .query_map([run_id], |row| {
                Ok((row.get::<_, String>(0)?, row.get::<_, String>(1)?))
            })
            .map_err(sql(&self.path, "reading task configs"))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(sql(&self.path, "reading task configs"))?;
        let mut configs = TaskConfigs::default();
        for (task, json) in rows {
            let decode_error = |reason: String| StoreError::Decode {
                path: self.path.clone(),
                table: "task_configs",
                column: "config_json",
                reason: format!("run {run_id} task {task}: {reason}"),
            };
            let kind: TaskKind = task
                .parse()
                .map_err(|e: crate::problems::task::UnknownTask| decode_error(e.to_string()))?;
            let config: TaskSolverConfig =
                serde_json::from_str(&json).map_err(|e| decode_error(e.to_string()))?;
            *configs.get_mut(kind) = config;
        }
        Ok(configs)
    }

    // ----- frame timings -----------------------------------------------------------------

    /// Appends per-frame tracking times of a run.
    pub fn insert_frame_timings(
        &mut self,
        run_id: i64,
        timings: &[FrameTiming],
    ) -> Result<(), StoreError> {
        let tx = begin(&mut self.conn, &self.path)?;
        {
            let mut statement = tx
                .prepare(
                    "INSERT INTO frame_timings (run_id, frame_index, stamp, tracking_ms, tracked) \
                     VALUES (?1, ?2, ?3, ?4, ?5)",
                )
                .map_err(sql(&self.path, "inserting frame timings"))?;
            for timing in timings {
                statement
                    .execute(params![
                        run_id,
                        to_i64(timing.frame_index),
                        timing.stamp,
                        timing.tracking_ms,
                        timing.tracked
                    ])
                    .map_err(sql(&self.path, "inserting frame timings"))?;
            }
        }
        tx.commit().map_err(sql(&self.path, "commit"))
    }

    /// The per-frame tracking times of a run, in frame order.
    pub fn frame_timings(&self, run_id: i64) -> Result<Vec<FrameTiming>, StoreError> {
        let mut statement = self
            .conn
            .prepare(
                "SELECT frame_index, stamp, tracking_ms, tracked FROM frame_timings \
                 WHERE run_id = ?1 ORDER BY frame_index",
            )
            .map_err(sql(&self.path, "reading frame timings"))?;
        let rows = statement
            .query_map([run_id], |row| {
                Ok(FrameTiming {
                    frame_index: to_usize(row.get(0)?),
                    stamp: row.get(1)?,
                    tracking_ms: row.get(2)?,
                    tracked: row.get(3)?,
                })
            })
            .map_err(sql(&self.path, "reading frame timings"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "reading frame timings"))
    }

    // ----- task calls --------------------------------------------------------------------

    /// Appends one `task_calls` row per report, after the run's existing calls.
    pub fn insert_task_calls(
        &mut self,
        run_id: i64,
        reports: &[TaskReport],
    ) -> Result<(), StoreError> {
        let tx = begin(&mut self.conn, &self.path)?;
        {
            let next: i64 = tx
                .query_row(
                    "SELECT COALESCE(MAX(seq) + 1, 0) FROM task_calls WHERE run_id = ?1",
                    [run_id],
                    |row| row.get(0),
                )
                .map_err(sql(&self.path, "inserting task calls"))?;
            let mut statement = tx
                .prepare(
                    "INSERT INTO task_calls (run_id, seq, task, backend, method, schedule, \
                     linear_solver, wall_time_s, cpu_time_s, iterations, initial_cost, \
                     final_cost, vertices, edges, inliers, outliers, outcome, termination, \
                     rounds_json) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, \
                     ?14, ?15, ?16, ?17, ?18, ?19)",
                )
                .map_err(sql(&self.path, "inserting task calls"))?;
            for (offset, report) in reports.iter().enumerate() {
                let rounds =
                    serde_json::to_string(&report.rounds).map_err(|e| StoreError::Invalid {
                        field: "task report rounds".into(),
                        reason: e.to_string(),
                    })?;
                statement
                    .execute(params![
                        run_id,
                        next + to_i64(offset),
                        report.task.key(),
                        enum_name(&report.backend),
                        enum_name(&report.method),
                        enum_name(&report.schedule),
                        enum_name(&report.linear_solver),
                        report.wall_time_s,
                        report.cpu_time_s,
                        to_i64(report.iterations),
                        report.initial_cost,
                        report.final_cost,
                        to_i64(report.vertices),
                        to_i64(report.edges),
                        to_i64(report.inliers),
                        to_i64(report.outliers),
                        enum_name(&report.outcome),
                        report.termination.as_ref().map(enum_name),
                        rounds,
                    ])
                    .map_err(sql(&self.path, "inserting task calls"))?;
            }
        }
        tx.commit().map_err(sql(&self.path, "commit"))
    }

    /// The task calls of a run, in call order, as the reports they were made from.
    pub fn task_calls(&self, run_id: i64) -> Result<Vec<TaskReport>, StoreError> {
        let mut statement = self
            .conn
            .prepare(
                "SELECT task, backend, method, schedule, linear_solver, wall_time_s, cpu_time_s, \
                 iterations, initial_cost, final_cost, vertices, edges, inliers, outliers, \
                 outcome, termination, rounds_json FROM task_calls WHERE run_id = ?1 ORDER BY seq",
            )
            .map_err(sql(&self.path, "reading task calls"))?;
        let rows = statement
            .query_map([run_id], |row| {
                let termination: Option<String> = row.get(15)?;
                let termination = termination
                    .map(|name| enum_from_name(&name).map_err(|e| conversion_error(15, e)))
                    .transpose()?;
                Ok(TaskReport {
                    task: parse_column(row, 0, |s| s.parse().map_err(|e| format!("{e}")))?,
                    backend: parse_column(row, 1, enum_from_name)?,
                    method: parse_column(row, 2, enum_from_name)?,
                    schedule: parse_column(row, 3, enum_from_name)?,
                    linear_solver: parse_column(row, 4, enum_from_name)?,
                    wall_time_s: row.get(5)?,
                    cpu_time_s: row.get(6)?,
                    iterations: to_usize(row.get(7)?),
                    initial_cost: row.get(8)?,
                    final_cost: row.get(9)?,
                    vertices: to_usize(row.get(10)?),
                    edges: to_usize(row.get(11)?),
                    inliers: to_usize(row.get(12)?),
                    outliers: to_usize(row.get(13)?),
                    outcome: parse_column(row, 14, enum_from_name)?,
                    termination,
                    rounds: parse_column(row, 16, |s| {
                        serde_json::from_str(s).map_err(|e| e.to_string())
                    })?,
                })
            })
            .map_err(sql(&self.path, "reading task calls"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "reading task calls"))
    }

    // ----- trajectories ------------------------------------------------------------------

    /// Stores a trajectory of a run (replacing one of the same kind).
    pub fn insert_trajectory(
        &mut self,
        run_id: i64,
        trajectory: &TrajectoryRecord,
    ) -> Result<(), StoreError> {
        let tx = begin(&mut self.conn, &self.path)?;
        {
            tx.execute(
                "DELETE FROM trajectories WHERE run_id = ?1 AND kind = ?2",
                params![run_id, trajectory.kind.as_str()],
            )
            .map_err(sql(&self.path, "replacing a trajectory"))?;
            tx.execute(
                "INSERT INTO trajectories (run_id, kind, file_path) VALUES (?1, ?2, ?3)",
                params![run_id, trajectory.kind.as_str(), trajectory.file_path],
            )
            .map_err(sql(&self.path, "inserting a trajectory"))?;
            let trajectory_id = tx.last_insert_rowid();
            let mut statement = tx
                .prepare(
                    "INSERT INTO trajectory_poses (trajectory_id, idx, stamp, tx, ty, tz, qx, qy, \
                     qz, qw) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                )
                .map_err(sql(&self.path, "inserting trajectory poses"))?;
            for (index, pose) in trajectory.rows.iter().enumerate() {
                let [tx_, ty, tz] = pose.translation;
                let [qx, qy, qz, qw] = pose.quaternion_xyzw;
                statement
                    .execute(params![
                        trajectory_id,
                        to_i64(index),
                        pose.stamp,
                        tx_,
                        ty,
                        tz,
                        qx,
                        qy,
                        qz,
                        qw
                    ])
                    .map_err(sql(&self.path, "inserting trajectory poses"))?;
            }
        }
        tx.commit().map_err(sql(&self.path, "commit"))
    }

    /// The trajectory of `kind` of a run, if stored.
    pub fn trajectory(
        &self,
        run_id: i64,
        kind: TrajectoryKind,
    ) -> Result<Option<TrajectoryRecord>, StoreError> {
        let header: Option<(i64, Option<String>)> = self
            .conn
            .query_row(
                "SELECT id, file_path FROM trajectories WHERE run_id = ?1 AND kind = ?2",
                params![run_id, kind.as_str()],
                |row| Ok((row.get(0)?, row.get(1)?)),
            )
            .optional()
            .map_err(sql(&self.path, "reading a trajectory"))?;
        let Some((trajectory_id, file_path)) = header else {
            return Ok(None);
        };
        let mut statement = self
            .conn
            .prepare(
                "SELECT stamp, tx, ty, tz, qx, qy, qz, qw FROM trajectory_poses \
                 WHERE trajectory_id = ?1 ORDER BY idx",
            )
            .map_err(sql(&self.path, "reading trajectory poses"))?;
        let rows = statement
            .query_map([trajectory_id], |row| {
                Ok(TumRow {
                    stamp: row.get(0)?,
                    translation: [row.get(1)?, row.get(2)?, row.get(3)?],
                    quaternion_xyzw: [row.get(4)?, row.get(5)?, row.get(6)?, row.get(7)?],
                })
            })
            .map_err(sql(&self.path, "reading trajectory poses"))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(sql(&self.path, "reading trajectory poses"))?;
        Ok(Some(TrajectoryRecord {
            kind,
            file_path,
            rows,
        }))
    }

    // ----- evaluations -------------------------------------------------------------------

    /// Stores an APE/RPE result of a run; returns its id.
    pub fn insert_evaluation(
        &mut self,
        run_id: i64,
        evaluation: &EvaluationRecord,
    ) -> Result<i64, StoreError> {
        let matrix = evaluation
            .alignment_matrix
            .map(|m| serde_json::to_string(&m).unwrap_or_default());
        let e = evaluation;
        let tx = begin(&mut self.conn, &self.path)?;
        tx.execute(
            "INSERT INTO evaluations (run_id, metric, relation, alignment, matched, max_matches, \
             rmse, mean, median, std, min, max, sse, scale, alignment_matrix_json, t_max_diff, \
             t_offset, delta, delta_unit, pairs, ref_path_length, est_path_length, \
             reference_path) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, \
             ?14, ?15, ?16, ?17, ?18, ?19, ?20, ?21, ?22, ?23)",
            params![
                run_id,
                e.metric.as_str(),
                e.relation,
                e.alignment,
                to_i64(e.matched),
                to_i64(e.max_matches),
                e.rmse,
                e.mean,
                e.median,
                e.std,
                e.min,
                e.max,
                e.sse,
                e.scale,
                matrix,
                e.t_max_diff,
                e.t_offset,
                e.delta,
                e.delta_unit,
                opt_to_i64(e.pairs),
                e.ref_path_length,
                e.est_path_length,
                e.reference_path,
            ],
        )
        .map_err(sql(&self.path, "inserting an evaluation"))?;
        let id = tx.last_insert_rowid();
        tx.commit().map_err(sql(&self.path, "commit"))?;
        Ok(id)
    }

    /// The APE/RPE results of a run, in insertion order.
    pub fn evaluations(&self, run_id: i64) -> Result<Vec<EvaluationRecord>, StoreError> {
        let mut statement = self
            .conn
            .prepare(
                "SELECT metric, relation, alignment, matched, max_matches, rmse, mean, median, \
                 std, min, max, sse, scale, alignment_matrix_json, t_max_diff, t_offset, delta, \
                 delta_unit, pairs, ref_path_length, est_path_length, reference_path \
                 FROM evaluations WHERE run_id = ?1 ORDER BY id",
            )
            .map_err(sql(&self.path, "reading evaluations"))?;
        let rows = statement
            .query_map([run_id], |row| {
                let matrix: Option<String> = row.get(13)?;
                let alignment_matrix = matrix
                    .map(|text| {
                        serde_json::from_str(&text).map_err(|e| conversion_error(13, e.to_string()))
                    })
                    .transpose()?;
                Ok(EvaluationRecord {
                    metric: parse_column(row, 0, |s| match s {
                        "ape" => Ok(Metric::Ape),
                        "rpe" => Ok(Metric::Rpe),
                        other => Err(format!("unknown metric '{other}'")),
                    })?,
                    relation: row.get(1)?,
                    alignment: row.get(2)?,
                    matched: to_usize(row.get(3)?),
                    max_matches: to_usize(row.get(4)?),
                    rmse: row.get(5)?,
                    mean: row.get(6)?,
                    median: row.get(7)?,
                    std: row.get(8)?,
                    min: row.get(9)?,
                    max: row.get(10)?,
                    sse: row.get(11)?,
                    scale: row.get(12)?,
                    alignment_matrix,
                    t_max_diff: row.get(14)?,
                    t_offset: row.get(15)?,
                    delta: row.get(16)?,
                    delta_unit: row.get(17)?,
                    pairs: opt_to_usize(row.get(18)?),
                    ref_path_length: row.get(19)?,
                    est_path_length: row.get(20)?,
                    reference_path: row.get(21)?,
                })
            })
            .map_err(sql(&self.path, "reading evaluations"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "reading evaluations"))
    }

    // ----- run metrics -------------------------------------------------------------------

    /// Stores (replacing) the metrics of a run.
    pub fn set_run_metrics(&mut self, run_id: i64, m: &RunMetrics) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT OR REPLACE INTO run_metrics (run_id, frames, tracked_frames, lost_frames, \
                 keyframes, map_points, loops, tracking_ms_mean, tracking_ms_median, \
                 tracking_ms_p90, tracking_ms_max, mapping_ms, loop_ms, cpu_user_s, cpu_sys_s, \
                 peak_rss_mb, est_path_length, ref_path_length) VALUES (?1, ?2, ?3, ?4, ?5, ?6, \
                 ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18)",
                params![
                    run_id,
                    opt_to_i64(m.frames),
                    opt_to_i64(m.tracked_frames),
                    opt_to_i64(m.lost_frames),
                    opt_to_i64(m.keyframes),
                    opt_to_i64(m.map_points),
                    opt_to_i64(m.loops),
                    m.tracking_ms_mean,
                    m.tracking_ms_median,
                    m.tracking_ms_p90,
                    m.tracking_ms_max,
                    m.mapping_ms,
                    m.loop_ms,
                    m.cpu_user_s,
                    m.cpu_sys_s,
                    m.peak_rss_mb,
                    m.est_path_length,
                    m.ref_path_length,
                ],
            )
            .map_err(sql(&self.path, "storing run metrics"))?;
        Ok(())
    }

    /// The metrics of a run, if stored.
    pub fn run_metrics(&self, run_id: i64) -> Result<Option<RunMetrics>, StoreError> {
        self.conn
            .query_row(
                "SELECT frames, tracked_frames, lost_frames, keyframes, map_points, loops, \
                 tracking_ms_mean, tracking_ms_median, tracking_ms_p90, tracking_ms_max, \
                 mapping_ms, loop_ms, cpu_user_s, cpu_sys_s, peak_rss_mb, est_path_length, \
                 ref_path_length FROM run_metrics WHERE run_id = ?1",
                [run_id],
                |row| {
                    Ok(RunMetrics {
                        frames: opt_to_usize(row.get(0)?),
                        tracked_frames: opt_to_usize(row.get(1)?),
                        lost_frames: opt_to_usize(row.get(2)?),
                        keyframes: opt_to_usize(row.get(3)?),
                        map_points: opt_to_usize(row.get(4)?),
                        loops: opt_to_usize(row.get(5)?),
                        tracking_ms_mean: row.get(6)?,
                        tracking_ms_median: row.get(7)?,
                        tracking_ms_p90: row.get(8)?,
                        tracking_ms_max: row.get(9)?,
                        mapping_ms: row.get(10)?,
                        loop_ms: row.get(11)?,
                        cpu_user_s: row.get(12)?,
                        cpu_sys_s: row.get(13)?,
                        peak_rss_mb: row.get(14)?,
                        est_path_length: row.get(15)?,
                        ref_path_length: row.get(16)?,
                    })
                },
            )
            .optional()
            .map_err(sql(&self.path, "reading run metrics"))
    }

    // ----- sweeps ------------------------------------------------------------------------

    /// Stores a sweep and its expansion (members `queued`, in order); returns the sweep id.
    pub fn insert_sweep(
        &mut self,
        name: &str,
        spec_json: &str,
        members: &[NewSweepMember],
    ) -> Result<i64, StoreError> {
        let tx = begin(&mut self.conn, &self.path)?;
        let sweep_id = {
            tx.execute(
                "INSERT INTO sweeps (name, spec_json, status, created_at) \
                 VALUES (?1, ?2, 'pending', ?3)",
                params![name, spec_json, unix_now()],
            )
            .map_err(sql(&self.path, "inserting a sweep"))?;
            let sweep_id = tx.last_insert_rowid();
            let mut statement = tx
                .prepare(
                    "INSERT INTO sweep_members (sweep_id, member_index, config_id, dataset_path, \
                     repeat_index, status) VALUES (?1, ?2, ?3, ?4, ?5, 'queued')",
                )
                .map_err(sql(&self.path, "inserting sweep members"))?;
            for (index, member) in members.iter().enumerate() {
                statement
                    .execute(params![
                        sweep_id,
                        to_i64(index),
                        member.config_id,
                        member.dataset_path,
                        to_i64(member.repeat_index)
                    ])
                    .map_err(sql(&self.path, "inserting sweep members"))?;
            }
            sweep_id
        };
        tx.commit().map_err(sql(&self.path, "commit"))?;
        Ok(sweep_id)
    }

    /// The sweep with id `id`.
    pub fn get_sweep(&self, id: i64) -> Result<SweepRecord, StoreError> {
        self.conn
            .query_row(
                "SELECT id, name, spec_json, status, created_at FROM sweeps WHERE id = ?1",
                [id],
                |row| {
                    Ok(SweepRecord {
                        id: row.get(0)?,
                        name: row.get(1)?,
                        spec_json: row.get(2)?,
                        status: parse_column(row, 3, enum_from_name)?,
                        created_at: row.get(4)?,
                    })
                },
            )
            .optional()
            .map_err(sql(&self.path, "reading a sweep"))?
            .ok_or(StoreError::NotFound {
                what: "sweep",
                id: id.to_string(),
            })
    }

    /// Sets a sweep's status.
    pub fn set_sweep_status(&mut self, id: i64, status: SweepStatus) -> Result<(), StoreError> {
        let changed = self
            .conn
            .execute(
                "UPDATE sweeps SET status = ?2 WHERE id = ?1",
                params![id, status.as_str()],
            )
            .map_err(sql(&self.path, "updating a sweep"))?;
        if changed == 0 {
            return Err(StoreError::NotFound {
                what: "sweep",
                id: id.to_string(),
            });
        }
        Ok(())
    }

    /// The members of a sweep, in expansion order.
    pub fn sweep_members(&self, sweep_id: i64) -> Result<Vec<SweepMemberRecord>, StoreError> {
        let mut statement = self
            .conn
            .prepare(
                "SELECT id, sweep_id, member_index, config_id, dataset_path, repeat_index, status, \
                 run_id, attempts FROM sweep_members WHERE sweep_id = ?1 ORDER BY member_index",
            )
            .map_err(sql(&self.path, "reading sweep members"))?;
        let rows = statement
            .query_map([sweep_id], |row| {
                Ok(SweepMemberRecord {
                    id: row.get(0)?,
                    sweep_id: row.get(1)?,
                    member_index: to_usize(row.get(2)?),
                    config_id: row.get(3)?,
                    dataset_path: row.get(4)?,
                    repeat_index: to_usize(row.get(5)?),
                    status: parse_column(row, 6, |s| {
                        s.parse().map_err(|e: UnknownStatus| e.to_string())
                    })?,
                    run_id: row.get(7)?,
                    attempts: to_usize(row.get(8)?),
                })
            })
            .map_err(sql(&self.path, "reading sweep members"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "reading sweep members"))
    }

    /// Members still to run on resume: `queued`, and with `retry_failed` also `failed`,
    /// `stale` and `cancelled` ones.
    pub fn resumable_members(
        &self,
        sweep_id: i64,
        retry_failed: bool,
    ) -> Result<Vec<SweepMemberRecord>, StoreError> {
        Ok(self
            .sweep_members(sweep_id)?
            .into_iter()
            .filter(|m| match m.status {
                RunStatus::Queued => true,
                RunStatus::Failed | RunStatus::Stale | RunStatus::Cancelled => retry_failed,
                _ => false,
            })
            .collect())
    }

    /// Attaches a new run to a sweep member (status `running`, one more attempt).
    pub fn start_sweep_member(&mut self, member_id: i64, run_id: i64) -> Result<(), StoreError> {
        self.update_member(
            member_id,
            "UPDATE sweep_members SET run_id = ?2, status = 'running', attempts = attempts + 1 \
             WHERE id = ?1",
            params![member_id, run_id],
        )
    }

    /// Sets a sweep member's status.
    pub fn set_sweep_member_status(
        &mut self,
        member_id: i64,
        status: RunStatus,
    ) -> Result<(), StoreError> {
        self.update_member(
            member_id,
            "UPDATE sweep_members SET status = ?2 WHERE id = ?1",
            params![member_id, status.as_str()],
        )
    }

    fn update_member(
        &mut self,
        member_id: i64,
        statement: &str,
        values: impl rusqlite::Params,
    ) -> Result<(), StoreError> {
        self.update_one("sweep member", member_id, statement, values)
    }

    // ----- tags and notes ----------------------------------------------------------------

    /// Tags a run (no effect when it already has the tag).
    pub fn add_tag(&mut self, run_id: i64, tag: &str) -> Result<(), StoreError> {
        let tag = tag.trim();
        if tag.is_empty() {
            return Err(StoreError::Invalid {
                field: "TAG".into(),
                reason: "must not be empty".into(),
            });
        }
        self.get_run(run_id)?;
        self.conn
            .execute(
                "INSERT OR IGNORE INTO tags (run_id, tag) VALUES (?1, ?2)",
                params![run_id, tag],
            )
            .map_err(sql(&self.path, "tagging a run"))?;
        Ok(())
    }

    /// Removes a tag from a run; whether it had it.
    pub fn remove_tag(&mut self, run_id: i64, tag: &str) -> Result<bool, StoreError> {
        let changed = self
            .conn
            .execute(
                "DELETE FROM tags WHERE run_id = ?1 AND tag = ?2",
                params![run_id, tag],
            )
            .map_err(sql(&self.path, "removing a tag"))?;
        Ok(changed > 0)
    }

    /// The tags of a run, sorted.
    pub fn tags(&self, run_id: i64) -> Result<Vec<String>, StoreError> {
        let mut statement = self
            .conn
            .prepare("SELECT tag FROM tags WHERE run_id = ?1 ORDER BY tag")
            .map_err(sql(&self.path, "reading tags"))?;
        let rows = statement
            .query_map([run_id], |row| row.get(0))
            .map_err(sql(&self.path, "reading tags"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "reading tags"))
    }

    /// Attaches a note to a run; returns its id.
    pub fn add_note(&mut self, run_id: i64, text: &str) -> Result<i64, StoreError> {
        if text.trim().is_empty() {
            return Err(StoreError::Invalid {
                field: "TEXT".into(),
                reason: "must not be empty".into(),
            });
        }
        self.get_run(run_id)?;
        self.conn
            .execute(
                "INSERT INTO notes (run_id, text, created_at) VALUES (?1, ?2, ?3)",
                params![run_id, text, unix_now()],
            )
            .map_err(sql(&self.path, "adding a note"))?;
        Ok(self.conn.last_insert_rowid())
    }

    /// The notes of a run, oldest first.
    pub fn notes(&self, run_id: i64) -> Result<Vec<NoteRecord>, StoreError> {
        let mut statement = self
            .conn
            .prepare("SELECT id, text, created_at FROM notes WHERE run_id = ?1 ORDER BY id")
            .map_err(sql(&self.path, "reading notes"))?;
        let rows = statement
            .query_map([run_id], |row| {
                Ok(NoteRecord {
                    id: row.get(0)?,
                    text: row.get(1)?,
                    created_at: row.get(2)?,
                })
            })
            .map_err(sql(&self.path, "reading notes"))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql(&self.path, "reading notes"))
    }

    /// Number of rows of `table` (one of the store's tables), for tests and diagnostics.
    pub fn count_rows(&self, table: &str) -> Result<usize, StoreError> {
        const TABLES: &[&str] = &[
            "experiments",
            "configs",
            "runs",
            "task_configs",
            "frame_timings",
            "task_calls",
            "trajectories",
            "trajectory_poses",
            "evaluations",
            "run_metrics",
            "sweeps",
            "sweep_members",
            "tags",
            "notes",
            "schema_migrations",
        ];
        if !TABLES.contains(&table) {
            return Err(StoreError::Invalid {
                field: "table".into(),
                reason: format!("unknown table '{table}'"),
            });
        }
        self.conn
            .query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |row| {
                row.get::<_, i64>(0)
            })
            .map(to_usize)
            .map_err(sql(&self.path, "counting rows"))
    }
}

/// Begins an `IMMEDIATE` transaction (takes the write lock now, waiting up to the busy
/// timeout, so two writers never deadlock on a lock upgrade).
fn begin<'c>(
    conn: &'c mut rusqlite::Connection,
    path: &std::path::Path,
) -> Result<rusqlite::Transaction<'c>, StoreError> {
    conn.transaction_with_behavior(TransactionBehavior::Immediate)
        .map_err(sql(path, "beginning a transaction"))
}

fn config_from_row(row: &Row<'_>) -> rusqlite::Result<ConfigRecord> {
    Ok(ConfigRecord {
        id: row.get(0)?,
        hash: row.get(1)?,
        canonical_json: row.get(2)?,
    })
}

/// An error mapper for a failed query on the database at `path`.
fn sql<'a>(
    path: &'a std::path::Path,
    context: &'a str,
) -> impl Fn(rusqlite::Error) -> StoreError + 'a {
    move |source| StoreError::Sqlite {
        path: path.to_path_buf(),
        context: context.to_string(),
        source,
    }
}
