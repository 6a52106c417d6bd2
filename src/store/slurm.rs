//! Store additions for sweeps executed as Slurm job arrays (migration `0002_slurm`): the Slurm
//! options of a sweep, its `sbatch` submissions (job ids, array specs, attempts), and the
//! collected shards with each member's placement (job, array job, array task, node).
//!
//! [`Store::import_shard_run`] copies one finished member's run out of its shard database (same
//! schema, written by `slamopt sweep-member` on a compute node) into this database in one
//! transaction, keyed by (sweep, member index, attempt), so collecting twice adds nothing.

use std::collections::HashSet;
use std::path::Path;

use rusqlite::{params, OptionalExtension, TransactionBehavior};
use serde::{Deserialize, Serialize};

use super::records::RunStatus;
use super::{unix_now, Store, StoreError};

/// The Slurm options a sweep was submitted with.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmSweepRecord {
    /// The sweep.
    pub sweep_id: i64,
    /// The sweep's folder (scripts, member configurations, logs, shards).
    pub folder: String,
    /// The slamopt binary the array tasks run (absolute path).
    pub program: String,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--max-parallel` (the `%N` of the arrays).
    pub max_parallel: Option<usize>,
    /// Extra `sbatch` arguments, in order.
    pub sbatch_args: Vec<String>,
}

/// One `sbatch` call to record.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmSubmission {
    /// The sweep.
    pub sweep_id: i64,
    /// Attempt number of the members it runs (1 = first submission).
    pub attempt: usize,
    /// The array job id `sbatch` returned.
    pub job_id: String,
    /// Array task `t` runs member `index_offset + t`.
    pub index_offset: usize,
    /// The `--array` value (`0-999%8`, `3,7-9`).
    pub array_spec: String,
    /// The member indices this array runs.
    pub member_indices: Vec<usize>,
    /// The submitted script.
    pub script_path: String,
}

/// Where a member ran on the cluster (its provenance beyond the run's host).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmPlacement {
    /// `SLURM_JOB_ID` (the task's own job id).
    pub job_id: Option<String>,
    /// `SLURM_ARRAY_JOB_ID`.
    pub array_job_id: Option<String>,
    /// `SLURM_ARRAY_TASK_ID`.
    pub array_task_id: Option<usize>,
    /// `SLURMD_NODENAME`.
    pub node: Option<String>,
}

/// The key of a shard: one attempt of one member of one sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ShardKey {
    /// The sweep.
    pub sweep_id: i64,
    /// The member's position in the expansion.
    pub member_index: usize,
    /// The attempt.
    pub attempt: usize,
}

/// A shard already collected into this database.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CollectedShard {
    /// Its key.
    pub key: ShardKey,
    /// The run it became (`None` when the member failed before a run existed, or the run was
    /// deleted since).
    pub run_id: Option<i64>,
    /// The member's final status in that attempt.
    pub status: RunStatus,
    /// Its error text.
    pub error: Option<String>,
    /// Where it ran.
    pub placement: SlurmPlacement,
    /// The shard folder.
    pub shard_path: String,
    /// When it was collected (Unix s).
    pub collected_at: f64,
}

/// What one shard carries into [`Store::import_shard_run`].
#[derive(Clone, Debug, PartialEq)]
pub struct ShardImport<'a> {
    /// The shard's key.
    pub key: ShardKey,
    /// The shard database and the run in it, when the member got as far as a run.
    pub run: Option<(&'a Path, i64)>,
    /// The member's final status.
    pub status: RunStatus,
    /// Its error text.
    pub error: Option<&'a str>,
    /// Where it ran.
    pub placement: &'a SlurmPlacement,
    /// The shard folder (recorded).
    pub shard_path: &'a str,
}

/// Columns of `runs` copied from a shard (all but `id`, `experiment_id` and `config_id`).
const RUN_COPY_COLUMNS: &str = "name, kind, status, error, pid, heartbeat_at, created_at, \
    started_at, finished_at, out_dir, slamopt_version, git_commit, git_dirty, host, cpu_model, \
    os, config_hash, dataset_path, dataset_hash, sensor, seed, vocabulary, vocabulary_hash";

/// Columns of `task_calls` copied (all but `id` and `run_id`).
const TASK_CALL_COLUMNS: &str = "seq, task, backend, method, schedule, linear_solver, \
    wall_time_s, cpu_time_s, iterations, initial_cost, final_cost, vertices, edges, inliers, \
    outliers, outcome, termination, rounds_json";

/// Columns of `evaluations` copied (all but `id` and `run_id`).
const EVALUATION_COLUMNS: &str = "metric, relation, alignment, matched, max_matches, rmse, mean, \
    median, std, min, max, sse, scale, alignment_matrix_json, t_max_diff, t_offset, delta, \
    delta_unit, pairs, ref_path_length, est_path_length, reference_path";

/// Columns of `run_metrics` copied (all but `run_id`).
const METRIC_COLUMNS: &str = "frames, tracked_frames, lost_frames, keyframes, map_points, loops, \
    tracking_ms_mean, tracking_ms_median, tracking_ms_p90, tracking_ms_max, mapping_ms, \
    loop_ms, cpu_user_s, cpu_sys_s, peak_rss_mb, est_path_length, ref_path_length";

fn sql_error<'a>(path: &'a Path, context: &'a str) -> impl Fn(rusqlite::Error) -> StoreError + 'a {
    move |source| StoreError::Sqlite {
        path: path.to_path_buf(),
        context: context.to_string(),
        source,
    }
}

fn to_i64(value: usize) -> i64 {
    i64::try_from(value).unwrap_or(i64::MAX)
}

fn to_usize(value: i64) -> usize {
    usize::try_from(value).unwrap_or(0)
}

impl Store {
    /// Folds the write-ahead log into the database file and leaves WAL mode
    /// (`journal_mode = DELETE`), then closes: the file is then complete on its own, as a shard
    /// on a network file system must be before another host reads it (WAL needs shared memory
    /// on one host). Needs to be the only connection.
    pub fn close_as_single_file(self) -> Result<(), StoreError> {
        let mode: String = self
            .conn
            .query_row("PRAGMA journal_mode = DELETE", [], |row| row.get(0))
            .map_err(sql_error(&self.path, "leaving WAL mode"))?;
        if !mode.eq_ignore_ascii_case("delete") {
            return Err(StoreError::Open {
                path: self.path.clone(),
                reason: format!("cannot leave WAL mode (journal mode stays {mode})"),
            });
        }
        Ok(())
    }

    /// Records the Slurm options of sweep `record.sweep_id` (replacing earlier ones).
    pub fn set_slurm_sweep(&mut self, record: &SlurmSweepRecord) -> Result<(), StoreError> {
        let args = serde_json::to_string(&record.sbatch_args).map_err(|e| StoreError::Invalid {
            field: "sbatch arguments".into(),
            reason: e.to_string(),
        })?;
        self.conn
            .execute(
                "INSERT OR REPLACE INTO slurm_sweeps (sweep_id, folder, program, partition, \
                 max_parallel, sbatch_args_json, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![
                    record.sweep_id,
                    record.folder,
                    record.program,
                    record.partition,
                    record.max_parallel.map(to_i64),
                    args,
                    unix_now()
                ],
            )
            .map_err(sql_error(&self.path, "recording a Slurm sweep"))?;
        Ok(())
    }

    /// The Slurm options of a sweep; `None` for a sweep of the local executor.
    pub fn slurm_sweep(&self, sweep_id: i64) -> Result<Option<SlurmSweepRecord>, StoreError> {
        let row = self
            .conn
            .query_row(
                "SELECT folder, program, partition, max_parallel, sbatch_args_json \
                 FROM slurm_sweeps WHERE sweep_id = ?1",
                [sweep_id],
                |row| {
                    Ok((
                        row.get::<_, String>(0)?,
                        row.get::<_, String>(1)?,
                        row.get::<_, Option<String>>(2)?,
                        row.get::<_, Option<i64>>(3)?,
                        row.get::<_, String>(4)?,
                    ))
                },
            )
            .optional()
            .map_err(sql_error(&self.path, "reading a Slurm sweep"))?;
        let Some((folder, program, partition, max_parallel, args)) = row else {
            return Ok(None);
        };
        let sbatch_args = serde_json::from_str(&args).map_err(|e| StoreError::Decode {
            path: self.path.clone(),
            table: "slurm_sweeps",
            column: "sbatch_args_json",
            reason: e.to_string(),
        })?;
        Ok(Some(SlurmSweepRecord {
            sweep_id,
            folder,
            program,
            partition,
            max_parallel: max_parallel.map(to_usize),
            sbatch_args,
        }))
    }

    /// The Slurm sweeps whose members may still change (status `pending` or `running`), as
    /// (sweep id, name), oldest first: what the TUI follows in its Runs tab.
    pub fn live_slurm_sweeps(&self) -> Result<Vec<(i64, String)>, StoreError> {
        let mut statement = self
            .conn
            .prepare(
                "SELECT s.id, s.name FROM sweeps s JOIN slurm_sweeps ss ON ss.sweep_id = s.id \
                 WHERE s.status IN ('pending', 'running') ORDER BY s.id",
            )
            .map_err(sql_error(&self.path, "listing live Slurm sweeps"))?;
        let rows = statement
            .query_map([], |row| {
                Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?))
            })
            .map_err(sql_error(&self.path, "listing live Slurm sweeps"))?;
        rows.collect::<Result<Vec<_>, _>>()
            .map_err(sql_error(&self.path, "listing live Slurm sweeps"))
    }

    /// Records one `sbatch` submission; returns its row id.
    pub fn insert_slurm_submission(
        &mut self,
        submission: &SlurmSubmission,
    ) -> Result<i64, StoreError> {
        let members =
            serde_json::to_string(&submission.member_indices).map_err(|e| StoreError::Invalid {
                field: "member indices".into(),
                reason: e.to_string(),
            })?;
        self.conn
            .execute(
                "INSERT INTO slurm_submissions (sweep_id, attempt, job_id, index_offset, \
                 array_spec, member_indices_json, script_path, submitted_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    submission.sweep_id,
                    to_i64(submission.attempt),
                    submission.job_id,
                    to_i64(submission.index_offset),
                    submission.array_spec,
                    members,
                    submission.script_path,
                    unix_now()
                ],
            )
            .map_err(sql_error(&self.path, "recording a Slurm submission"))?;
        Ok(self.conn.last_insert_rowid())
    }

    /// The submissions of a sweep, oldest first.
    pub fn slurm_submissions(&self, sweep_id: i64) -> Result<Vec<SlurmSubmission>, StoreError> {
        let context = "reading Slurm submissions";
        let mut statement = self
            .conn
            .prepare(
                "SELECT attempt, job_id, index_offset, array_spec, member_indices_json, \
                 script_path FROM slurm_submissions WHERE sweep_id = ?1 ORDER BY id",
            )
            .map_err(sql_error(&self.path, context))?;
        let rows = statement
            .query_map([sweep_id], |row| {
                Ok((
                    row.get::<_, i64>(0)?,
                    row.get::<_, String>(1)?,
                    row.get::<_, i64>(2)?,
                    row.get::<_, String>(3)?,
                    row.get::<_, String>(4)?,
                    row.get::<_, String>(5)?,
                ))
            })
            .map_err(sql_error(&self.path, context))?;
        let mut submissions = Vec::new();
        for row in rows {
            let (attempt, job_id, offset, array_spec, members, script_path) =
                row.map_err(sql_error(&self.path, context))?;
            let member_indices =
                serde_json::from_str(&members).map_err(|e| StoreError::Decode {
                    path: self.path.clone(),
                    table: "slurm_submissions",
                    column: "member_indices_json",
                    reason: e.to_string(),
                })?;
            submissions.push(SlurmSubmission {
                sweep_id,
                attempt: to_usize(attempt),
                job_id,
                index_offset: to_usize(offset),
                array_spec,
                member_indices,
                script_path,
            });
        }
        Ok(submissions)
    }

    /// The shards of a sweep already collected, by member index then attempt.
    pub fn collected_shards(&self, sweep_id: i64) -> Result<Vec<CollectedShard>, StoreError> {
        let context = "reading collected shards";
        let mut statement = self
            .conn
            .prepare(
                "SELECT member_index, attempt, run_id, status, error, job_id, array_job_id, \
                 array_task_id, node, shard_path, collected_at FROM slurm_member_runs \
                 WHERE sweep_id = ?1 ORDER BY member_index, attempt",
            )
            .map_err(sql_error(&self.path, context))?;
        let rows = statement
            .query_map([sweep_id], |row| {
                let status: String = row.get(3)?;
                let status = status.parse::<RunStatus>().map_err(|e| {
                    rusqlite::Error::FromSqlConversionFailure(
                        3,
                        rusqlite::types::Type::Text,
                        e.to_string().into(),
                    )
                })?;
                Ok(CollectedShard {
                    key: ShardKey {
                        sweep_id,
                        member_index: to_usize(row.get(0)?),
                        attempt: to_usize(row.get(1)?),
                    },
                    run_id: row.get(2)?,
                    status,
                    error: row.get(4)?,
                    placement: SlurmPlacement {
                        job_id: row.get(5)?,
                        array_job_id: row.get(6)?,
                        array_task_id: row.get::<_, Option<i64>>(7)?.map(to_usize),
                        node: row.get(8)?,
                    },
                    shard_path: row.get(9)?,
                    collected_at: row.get(10)?,
                })
            })
            .map_err(sql_error(&self.path, context))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql_error(&self.path, context))
    }

    /// The keys of the collected shards of a sweep.
    pub fn collected_shard_keys(&self, sweep_id: i64) -> Result<HashSet<ShardKey>, StoreError> {
        let context = "reading collected shard keys";
        let mut statement = self
            .conn
            .prepare("SELECT member_index, attempt FROM slurm_member_runs WHERE sweep_id = ?1")
            .map_err(sql_error(&self.path, context))?;
        let rows = statement
            .query_map([sweep_id], |row| {
                Ok(ShardKey {
                    sweep_id,
                    member_index: to_usize(row.get(0)?),
                    attempt: to_usize(row.get(1)?),
                })
            })
            .map_err(sql_error(&self.path, context))?;
        rows.collect::<Result<_, _>>()
            .map_err(sql_error(&self.path, context))
    }

    /// The Slurm placement of a run collected from a shard (`None` for other runs).
    pub fn slurm_placement(&self, run_id: i64) -> Result<Option<SlurmPlacement>, StoreError> {
        self.conn
            .query_row(
                "SELECT job_id, array_job_id, array_task_id, node FROM slurm_member_runs \
                 WHERE run_id = ?1",
                [run_id],
                |row| {
                    Ok(SlurmPlacement {
                        job_id: row.get(0)?,
                        array_job_id: row.get(1)?,
                        array_task_id: row.get::<_, Option<i64>>(2)?.map(to_usize),
                        node: row.get(3)?,
                    })
                },
            )
            .optional()
            .map_err(sql_error(&self.path, "reading a Slurm placement"))
    }

    /// Copies one shard into this database in one transaction: its run (row, configuration,
    /// task configurations, frame timings, task calls, trajectories, evaluations, metrics,
    /// tags, notes) when it has one, the placement, and the sweep member's new status and run.
    /// Returns the new run id (`Ok(Some(None))` for a shard without a run), or `Ok(None)` when
    /// this key was collected before (nothing is added).
    pub fn import_shard_run(
        &mut self,
        shard: &ShardImport<'_>,
    ) -> Result<Option<Option<i64>>, StoreError> {
        let path = self.path.clone();
        if let Some((shard_db, _)) = shard.run {
            let shard_db = shard_db.display().to_string();
            self.conn
                .execute("ATTACH DATABASE ?1 AS shard", [&shard_db])
                .map_err(sql_error(&path, "attaching a shard database"))?;
        }
        let result = self.import_attached(shard);
        if shard.run.is_some() {
            // Detaching fails only when a statement is still open, which none is here.
            let detached = self
                .conn
                .execute("DETACH DATABASE shard", [])
                .map_err(sql_error(&path, "detaching a shard database"));
            if result.is_ok() {
                detached?;
            }
        }
        result
    }

    fn import_attached(
        &mut self,
        shard: &ShardImport<'_>,
    ) -> Result<Option<Option<i64>>, StoreError> {
        let path = self.path.clone();
        let err = |context: &'static str| sql_error(&path, context);
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(err("beginning a transaction"))?;
        let key = shard.key;
        let inserted = tx
            .execute(
                "INSERT OR IGNORE INTO slurm_member_runs (sweep_id, member_index, attempt, \
                 status, error, job_id, array_job_id, array_task_id, node, shard_path, \
                 collected_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                params![
                    key.sweep_id,
                    to_i64(key.member_index),
                    to_i64(key.attempt),
                    shard.status.as_str(),
                    shard.error,
                    shard.placement.job_id,
                    shard.placement.array_job_id,
                    shard.placement.array_task_id.map(to_i64),
                    shard.placement.node,
                    shard.shard_path,
                    unix_now()
                ],
            )
            .map_err(err("recording a collected shard"))?;
        if inserted == 0 {
            // Collected before: the transaction is dropped (rolled back) unchanged.
            return Ok(None);
        }
        let run_id = match shard.run {
            None => None,
            Some((_, old)) => {
                tx.execute(
                    "INSERT OR IGNORE INTO main.configs (hash, canonical_json, created_at) \
                     SELECT c.hash, c.canonical_json, c.created_at FROM shard.configs c \
                     JOIN shard.runs r ON r.config_id = c.id WHERE r.id = ?1",
                    [old],
                )
                .map_err(err("copying a shard's configuration"))?;
                let copied = tx
                    .execute(
                        &format!(
                            "INSERT INTO main.runs (experiment_id, config_id, {RUN_COPY_COLUMNS}) \
                             SELECT NULL, (SELECT m.id FROM main.configs m JOIN shard.configs c \
                             ON m.hash = c.hash WHERE c.id = r.config_id), {RUN_COPY_COLUMNS} \
                             FROM shard.runs r WHERE r.id = ?1"
                        ),
                        [old],
                    )
                    .map_err(err("copying a shard's run"))?;
                if copied != 1 {
                    return Err(StoreError::NotFound {
                        what: "run in shard",
                        id: format!("{old} ({})", shard.shard_path),
                    });
                }
                let new = tx.last_insert_rowid();
                let copies: [(&str, String); 7] = [
                    (
                        "copying task configurations",
                        "INSERT INTO main.task_configs (run_id, task, config_json) \
                         SELECT ?2, task, config_json FROM shard.task_configs WHERE run_id = ?1"
                            .into(),
                    ),
                    (
                        "copying frame timings",
                        "INSERT INTO main.frame_timings (run_id, frame_index, stamp, tracking_ms, \
                         tracked) SELECT ?2, frame_index, stamp, tracking_ms, tracked \
                         FROM shard.frame_timings WHERE run_id = ?1"
                            .into(),
                    ),
                    (
                        "copying task calls",
                        format!(
                            "INSERT INTO main.task_calls (run_id, {TASK_CALL_COLUMNS}) \
                             SELECT ?2, {TASK_CALL_COLUMNS} FROM shard.task_calls \
                             WHERE run_id = ?1 ORDER BY seq"
                        ),
                    ),
                    (
                        "copying evaluations",
                        format!(
                            "INSERT INTO main.evaluations (run_id, {EVALUATION_COLUMNS}) \
                             SELECT ?2, {EVALUATION_COLUMNS} FROM shard.evaluations \
                             WHERE run_id = ?1 ORDER BY id"
                        ),
                    ),
                    (
                        "copying run metrics",
                        format!(
                            "INSERT INTO main.run_metrics (run_id, {METRIC_COLUMNS}) \
                             SELECT ?2, {METRIC_COLUMNS} FROM shard.run_metrics WHERE run_id = ?1"
                        ),
                    ),
                    (
                        "copying tags",
                        "INSERT INTO main.tags (run_id, tag) SELECT ?2, tag FROM shard.tags \
                         WHERE run_id = ?1"
                            .into(),
                    ),
                    (
                        "copying notes",
                        "INSERT INTO main.notes (run_id, text, created_at) \
                         SELECT ?2, text, created_at FROM shard.notes WHERE run_id = ?1 \
                         ORDER BY id"
                            .into(),
                    ),
                ];
                for (context, statement) in &copies {
                    tx.execute(statement, params![old, new])
                        .map_err(err(context))?;
                }
                let trajectories: Vec<(i64, String, Option<String>)> = {
                    let mut statement = tx
                        .prepare(
                            "SELECT id, kind, file_path FROM shard.trajectories \
                             WHERE run_id = ?1 ORDER BY id",
                        )
                        .map_err(err("reading a shard's trajectories"))?;
                    let rows = statement
                        .query_map([old], |row| Ok((row.get(0)?, row.get(1)?, row.get(2)?)))
                        .map_err(err("reading a shard's trajectories"))?;
                    rows.collect::<Result<_, _>>()
                        .map_err(err("reading a shard's trajectories"))?
                };
                for (old_trajectory, kind, file_path) in trajectories {
                    tx.execute(
                        "INSERT INTO main.trajectories (run_id, kind, file_path) \
                         VALUES (?1, ?2, ?3)",
                        params![new, kind, file_path],
                    )
                    .map_err(err("copying a trajectory"))?;
                    let trajectory = tx.last_insert_rowid();
                    tx.execute(
                        "INSERT INTO main.trajectory_poses (trajectory_id, idx, stamp, tx, ty, \
                         tz, qx, qy, qz, qw) SELECT ?2, idx, stamp, tx, ty, tz, qx, qy, qz, qw \
                         FROM shard.trajectory_poses WHERE trajectory_id = ?1",
                        params![old_trajectory, trajectory],
                    )
                    .map_err(err("copying trajectory poses"))?;
                }
                tx.execute(
                    "UPDATE slurm_member_runs SET run_id = ?4 \
                     WHERE sweep_id = ?1 AND member_index = ?2 AND attempt = ?3",
                    params![
                        key.sweep_id,
                        to_i64(key.member_index),
                        to_i64(key.attempt),
                        new
                    ],
                )
                .map_err(err("recording a collected shard"))?;
                Some(new)
            }
        };
        // The member shows its latest attempt: an older attempt collected late changes nothing.
        tx.execute(
            "UPDATE sweep_members SET status = ?3, run_id = COALESCE(?4, run_id), attempts = ?5 \
             WHERE sweep_id = ?1 AND member_index = ?2 AND attempts <= ?5",
            params![
                key.sweep_id,
                to_i64(key.member_index),
                shard.status.as_str(),
                run_id,
                to_i64(key.attempt)
            ],
        )
        .map_err(err("updating a sweep member"))?;
        tx.commit().map_err(err("commit"))?;
        Ok(Some(run_id))
    }
}
