//! Shards of a sweep run on a cluster: the sweep's folder beside the database
//! ([`SweepFolder`]: member configurations, scripts, logs, shards), what one array task does
//! ([`run_member`]: runs one member into its own small SQLite shard with the same schema plus
//! its files folder, then writes `result.json`), and [`collect`]: merges finished shards into
//! the main database, idempotently (keyed by sweep, member index and attempt).
//!
//! Members never open the main database: many writers on a network file system would corrupt
//! it. They read their configuration from `members/`, write only inside their shard folder.
//!
//! Layout of `<db folder>/<db file stem>.sweeps/<sweep id>/`:
//! `sweep.json` (sweep id, tags), `members/<index>.json` (each member's configuration),
//! `slurm/*.sbatch`, `logs/<array job>_<task>.out`, and
//! `shards/<index>-a<attempt>/{shard.sqlite, run/, result.json}`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::{ConfigFileError, ExperimentConfig};
use super::runner::{prepare_run, RunRequest, RunnerError, SweepJob};
use super::worker::{run_worker, SlamEngine, WorkerArgs, WorkerError};
use crate::solver::CancelToken;
use crate::store::slurm::{ShardImport, ShardKey, SlurmPlacement};
use crate::store::{unix_now, RunStatus, Store, StoreError, SweepStatus};

/// The run folder of a member's worker inside its shard directory.
pub const MEMBER_RUN_DIR: &str = "run";

/// Errors of shards and member files.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file of the sweep folder is malformed.
    #[error("{path}: {reason}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// Why (with line and column).
        reason: String,
    },
    /// A member's configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigFileError),
    /// A store (main or shard) refused a read or write.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The run could not be prepared in the shard.
    #[error(transparent)]
    Runner(#[from] RunnerError),
    /// The worker could not store its results in the shard.
    #[error(transparent)]
    Worker(#[from] WorkerError),
    /// The sweep has no Slurm folder.
    #[error("sweep {0} was not run by the Slurm executor (no sweep folder recorded)")]
    NotSlurm(i64),
}

impl ShardError {
    /// Whether the error is caused by bad input (exit status 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            ShardError::Malformed { .. } | ShardError::NotSlurm(_) => true,
            ShardError::Config(e) => e.is_bad_input(),
            ShardError::Store(e) => e.is_bad_input(),
            ShardError::Runner(e) => e.is_bad_input(),
            _ => false,
        }
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ShardError + '_ {
    move |source| ShardError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The folder of a sweep run on a cluster.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SweepFolder {
    /// `<db folder>/sweeps/<sweep id>`.
    pub root: PathBuf,
}

impl SweepFolder {
    /// The folder of sweep `sweep_id` beside the database `db_path`:
    /// `<db folder>/<db file stem>.sweeps/<sweep id>` (several databases may share a folder).
    pub fn beside_db(db_path: &Path, sweep_id: i64) -> SweepFolder {
        let base = db_path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        let stem = db_path
            .file_stem()
            .map_or_else(|| "slamopt".into(), |s| s.to_string_lossy().into_owned());
        SweepFolder {
            root: base
                .join(format!("{stem}.sweeps"))
                .join(sweep_id.to_string()),
        }
    }

    /// A fresh folder for sweep `sweep_id` beside `db_path`: [`SweepFolder::beside_db`], or
    /// with a suffix (`7-2`, `7-3`, ...) when that exists already (left by a deleted database
    /// whose sweep had the same id: its shards must not be collected into this one). Created.
    pub fn create_beside_db(db_path: &Path, sweep_id: i64) -> Result<SweepFolder, ShardError> {
        let first = SweepFolder::beside_db(db_path, sweep_id);
        let mut folder = first.clone();
        let mut suffix = 1;
        while folder.root.exists() {
            suffix += 1;
            folder.root = first.root.with_file_name(format!("{sweep_id}-{suffix}"));
        }
        std::fs::create_dir_all(&folder.root).map_err(io(&folder.root))?;
        Ok(folder)
    }

    /// `sweep.json`.
    pub fn manifest_path(&self) -> PathBuf {
        self.root.join("sweep.json")
    }

    /// The configuration file of member `index`.
    pub fn member_config_path(&self, index: usize) -> PathBuf {
        self.root.join("members").join(format!("{index:06}.json"))
    }

    /// `shards/`.
    pub fn shards_dir(&self) -> PathBuf {
        self.root.join("shards")
    }

    /// The shard folder of one attempt of a member.
    pub fn shard_dir(&self, index: usize, attempt: usize) -> PathBuf {
        self.shards_dir().join(format!("{index:06}-a{attempt}"))
    }

    /// `slurm/` (the array scripts).
    pub fn scripts_dir(&self) -> PathBuf {
        self.root.join("slurm")
    }

    /// `logs/` (each array task's stdout and stderr).
    pub fn logs_dir(&self) -> PathBuf {
        self.root.join("logs")
    }
}

/// `(member index, attempt)` of a shard folder name `000012-a3`.
pub fn parse_shard_name(name: &str) -> Option<(usize, usize)> {
    let (index, attempt) = name.split_once("-a")?;
    Some((index.parse().ok()?, attempt.parse().ok()?))
}

/// `sweep.json`: what every member of the sweep shares.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SweepManifest {
    /// The sweep.
    pub sweep_id: i64,
    /// Tags given to every run.
    pub tags: Vec<String>,
    /// Number of members.
    pub members: usize,
}

/// `result.json` of a shard, written last (atomically): the member's outcome and placement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardResult {
    /// The sweep.
    pub sweep_id: i64,
    /// The member.
    pub member_index: usize,
    /// The attempt.
    pub attempt: usize,
    /// The run in `shard.sqlite` (`None` when the member failed before a run existed).
    pub run_id: Option<i64>,
    /// Final status.
    pub status: RunStatus,
    /// Error text of a failed member.
    pub error: Option<String>,
    /// Where it ran.
    pub placement: SlurmPlacement,
    /// End time (Unix s).
    pub finished_at: f64,
}

fn write_json_atomically(path: &Path, value: &impl Serialize) -> Result<(), ShardError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| ShardError::Malformed {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let temporary = path.with_extension("json.tmp");
    std::fs::write(&temporary, text + "\n").map_err(io(&temporary))?;
    std::fs::rename(&temporary, path).map_err(io(path))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, ShardError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| ShardError::Malformed {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// The `result.json` of a shard folder; `None` while the member has not finished.
pub fn read_shard_result(shard_dir: &Path) -> Result<Option<ShardResult>, ShardError> {
    let path = shard_dir.join("result.json");
    if !path.is_file() {
        return Ok(None);
    }
    read_json(&path).map(Some)
}

/// Writes `sweep.json` and every member's configuration (dataset and seed resolved) into the
/// sweep folder, so members need nothing from the database.
pub fn write_member_files(
    folder: &SweepFolder,
    sweep_id: i64,
    jobs: &[SweepJob],
    tags: &[String],
) -> Result<(), ShardError> {
    let members = folder.root.join("members");
    std::fs::create_dir_all(&members).map_err(io(&members))?;
    for job in jobs {
        let path = folder.member_config_path(job.member.member_index);
        std::fs::write(&path, job.config.to_pretty_json() + "\n").map_err(io(&path))?;
    }
    write_json_atomically(
        &folder.manifest_path(),
        &SweepManifest {
            sweep_id,
            tags: tags.to_vec(),
            members: jobs.len(),
        },
    )
}

/// The placement of this process from Slurm's environment (`SLURM_JOB_ID`,
/// `SLURM_ARRAY_JOB_ID`, `SLURM_ARRAY_TASK_ID`, `SLURMD_NODENAME`).
pub fn placement_from_env() -> SlurmPlacement {
    let var = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
    SlurmPlacement {
        job_id: var("SLURM_JOB_ID"),
        array_job_id: var("SLURM_ARRAY_JOB_ID"),
        array_task_id: var("SLURM_ARRAY_TASK_ID").and_then(|v| v.parse().ok()),
        node: var("SLURMD_NODENAME").or_else(|| Some(crate::store::current_host())),
    }
}

/// Runs one attempt of member `index` of the sweep in `folder` into its own shard: a fresh
/// `shard.sqlite` with the run (configuration, provenance, results) and the run's files in
/// `run/`, then `result.json`. A failure of the run itself (bad dataset, SLAM error) is a
/// `failed` result with its text, not an error; an error means even that could not be written.
/// A shard that already has a result (a requeued task) is returned as it is.
pub fn run_member(
    folder: &SweepFolder,
    index: usize,
    attempt: usize,
    placement: &SlurmPlacement,
    engine: &dyn SlamEngine,
    cancel: &CancelToken,
) -> Result<ShardResult, ShardError> {
    let manifest: SweepManifest = read_json(&folder.manifest_path())?;
    let dir = folder.shard_dir(index, attempt);
    if let Some(result) = read_shard_result(&dir)? {
        return Ok(result);
    }
    // A half-written shard of an earlier start of this very attempt is replaced.
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(io(&dir))?;
    }
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let finish = |run_id, status, error| -> Result<ShardResult, ShardError> {
        let result = ShardResult {
            sweep_id: manifest.sweep_id,
            member_index: index,
            attempt,
            run_id,
            status,
            error,
            placement: placement.clone(),
            finished_at: unix_now(),
        };
        write_json_atomically(&dir.join("result.json"), &result)?;
        Ok(result)
    };
    let config_path = folder.member_config_path(index);
    let config = match ExperimentConfig::from_file(&config_path) {
        Ok(config) => config,
        Err(error) => return finish(None, RunStatus::Failed, Some(error.to_string())),
    };
    let shard_db = dir.join("shard.sqlite");
    let mut store = Store::open(&shard_db)?;
    let prepared = prepare_run(
        &mut store,
        &config,
        &RunRequest {
            out_dir: Some(dir.join(MEMBER_RUN_DIR)),
            tags: manifest.tags.clone(),
            ..RunRequest::default()
        },
    )?;
    let status = run_worker(
        &WorkerArgs {
            run_id: prepared.run_id,
            db_path: shard_db,
            config_path: prepared.config_path,
            out_dir: prepared.out_dir,
            sweep_member: None,
        },
        engine,
        cancel,
    )?;
    let error = store.get_run(prepared.run_id)?.error;
    // The shard becomes one self-contained file before the result announces it.
    store.close_as_single_file()?;
    finish(Some(prepared.run_id), status, error)
}

/// What [`collect`] did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CollectReport {
    /// Shards merged now.
    pub collected: usize,
    /// Shards merged before (skipped).
    pub already: usize,
    /// Shard folders without a result yet (running, or died mid-way).
    pub unfinished: usize,
    /// The runs added now.
    pub runs: Vec<i64>,
}

/// Merges every finished, not yet collected shard of sweep `sweep_id` into `store` (one
/// transaction per shard), in member then attempt order. Collecting twice adds nothing. When
/// every member then has a final status, the sweep is `done`.
pub fn collect(store: &mut Store, sweep_id: i64) -> Result<CollectReport, ShardError> {
    let record = store
        .slurm_sweep(sweep_id)?
        .ok_or(ShardError::NotSlurm(sweep_id))?;
    let folder = SweepFolder {
        root: PathBuf::from(&record.folder),
    };
    let collected = store.collected_shard_keys(sweep_id)?;
    let mut report = CollectReport::default();
    let shards_dir = folder.shards_dir();
    let mut found: Vec<(usize, usize, PathBuf)> = Vec::new();
    if shards_dir.is_dir() {
        for entry in std::fs::read_dir(&shards_dir).map_err(io(&shards_dir))? {
            let entry = entry.map_err(io(&shards_dir))?;
            let name = entry.file_name();
            if let Some((index, attempt)) = name.to_str().and_then(parse_shard_name) {
                found.push((index, attempt, entry.path()));
            }
        }
    }
    found.sort();
    for (member_index, attempt, dir) in found {
        let key = ShardKey {
            sweep_id,
            member_index,
            attempt,
        };
        if collected.contains(&key) {
            report.already += 1;
            continue;
        }
        let Some(result) = read_shard_result(&dir)? else {
            report.unfinished += 1;
            continue;
        };
        if result.sweep_id != sweep_id
            || result.member_index != member_index
            || result.attempt != attempt
        {
            return Err(ShardError::Malformed {
                path: dir.join("result.json"),
                reason: format!(
                    "names sweep {} member {} attempt {}, but lies in the folder of sweep \
                     {sweep_id} member {member_index} attempt {attempt}",
                    result.sweep_id, result.member_index, result.attempt
                ),
            });
        }
        let shard_db = dir.join("shard.sqlite");
        let shard_path = dir.display().to_string();
        let imported = store.import_shard_run(&ShardImport {
            key,
            run: result.run_id.map(|run| (shard_db.as_path(), run)),
            status: result.status,
            error: result.error.as_deref(),
            placement: &result.placement,
            shard_path: &shard_path,
        })?;
        match imported {
            Some(run) => {
                report.collected += 1;
                report.runs.extend(run);
            }
            None => report.already += 1,
        }
    }
    let members = store.sweep_members(sweep_id)?;
    if !members.is_empty() && members.iter().all(|m| m.status.is_final()) {
        store.set_sweep_status(sweep_id, SweepStatus::Done)?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::synth::{SceneKind, SynthOptions};
    use crate::experiment::config::SensorChoice;
    use crate::experiment::default_dataset::ensure_synthetic;
    use crate::experiment::runner::member_config;
    use crate::experiment::slurm::register_sweep;
    use crate::experiment::worker::test_engine::GroundTruthEngine;
    use crate::store::{Metric, NewSweepMember, TrajectoryKind};

    /// A Slurm sweep of two members in a fresh folder: member 0 on a real (6-frame) dataset,
    /// member 1 on a folder that does not exist.
    fn two_member_sweep(name: &str) -> (PathBuf, Store, i64, SweepFolder) {
        let root =
            std::env::temp_dir().join(format!("slamopt-shard-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let options = SynthOptions {
            scene: SceneKind::Desk,
            frames: Some(6),
            stereo: false,
            ..SynthOptions::default()
        };
        let data = ensure_synthetic(&root.join("desk6"), &options, &|_, _| {}).expect("synth");
        let mut store = Store::open(&root.join("db.sqlite")).expect("db");
        let config = ExperimentConfig {
            sensor: SensorChoice::Rgbd,
            ..ExperimentConfig::default()
        };
        let canonical = config.canonical();
        let config_id = store
            .insert_config(&canonical.hash, &canonical.json)
            .expect("config");
        let members = [data.clone(), root.join("missing")]
            .iter()
            .map(|dir| NewSweepMember {
                config_id,
                dataset_path: Some(dir.display().to_string()),
                repeat_index: 0,
            })
            .collect::<Vec<_>>();
        let sweep_id = store.insert_sweep("two", "{}", &members).expect("sweep");
        let folder = register_sweep(
            &mut store,
            sweep_id,
            Path::new("/usr/bin/slamopt"),
            None,
            None,
            Vec::new(),
        )
        .expect("register");
        let jobs: Vec<SweepJob> = store
            .sweep_members(sweep_id)
            .expect("members")
            .into_iter()
            .map(|member| {
                let config = member_config(&store, &member, 0, false).expect("config");
                SweepJob { member, config }
            })
            .collect();
        write_member_files(&folder, sweep_id, &jobs, &["cluster".to_string()]).expect("files");
        (root, store, sweep_id, folder)
    }

    #[test]
    fn members_write_shards_and_collect_merges_them_once() {
        let (root, mut store, sweep_id, folder) = two_member_sweep("collect");
        let placement = SlurmPlacement {
            job_id: Some("101".into()),
            array_job_id: Some("100".into()),
            array_task_id: Some(0),
            node: Some("node7".into()),
        };
        let cancel = CancelToken::new();
        let done = run_member(
            &folder,
            0,
            1,
            &placement,
            &GroundTruthEngine { untracked: 0 },
            &cancel,
        )
        .expect("member 0");
        assert_eq!(done.status, RunStatus::Done);
        // The shard is one self-contained file (no WAL) once its result is written.
        let shard = folder.shard_dir(0, 1);
        assert!(shard.join("shard.sqlite").is_file());
        assert!(!shard.join("shard.sqlite-wal").exists());
        assert!(shard.join("run").join("trajectory.txt").is_file());
        let failed = run_member(
            &folder,
            1,
            1,
            &placement,
            &GroundTruthEngine { untracked: 0 },
            &cancel,
        )
        .expect("member 1");
        assert_eq!(failed.status, RunStatus::Failed);
        let error = failed.error.clone().expect("error text");
        assert!(error.contains("missing"), "{error}");
        // A requeued task finds its result and does not run again.
        assert_eq!(
            run_member(
                &folder,
                0,
                1,
                &placement,
                &GroundTruthEngine { untracked: 0 },
                &cancel
            )
            .expect("again"),
            done
        );
        // The main database was never written by the members.
        assert_eq!(store.count_rows("runs").expect("runs"), 0);

        let report = collect(&mut store, sweep_id).expect("collect");
        assert_eq!((report.collected, report.already), (2, 0));
        assert_eq!(report.runs.len(), 2);
        let again = collect(&mut store, sweep_id).expect("collect again");
        assert_eq!((again.collected, again.already), (0, 2));
        assert_eq!(store.count_rows("runs").expect("runs"), 2);

        let members = store.sweep_members(sweep_id).expect("members");
        assert_eq!(members[0].status, RunStatus::Done);
        assert_eq!(members[1].status, RunStatus::Failed);
        assert_eq!(members[0].attempts, 1);
        let run = members[0].run_id.expect("run");
        assert_eq!(store.tags(run).expect("tags"), vec!["cluster".to_string()]);
        let evaluations = store.evaluations(run).expect("evaluations");
        assert_eq!(evaluations[0].metric, Metric::Ape);
        assert!(evaluations[0].rmse < 1e-6);
        let trajectory = store
            .trajectory(run, TrajectoryKind::Camera)
            .expect("trajectory")
            .expect("stored");
        assert_eq!(trajectory.rows.len(), 6);
        assert_eq!(store.frame_timings(run).expect("timings").len(), 6);
        assert_eq!(
            store
                .run_metrics(run)
                .expect("metrics")
                .and_then(|m| m.frames),
            Some(6)
        );
        let placement_back = store.slurm_placement(run).expect("placement");
        assert_eq!(placement_back, Some(placement));
        let failed_run = store.get_run(members[1].run_id.expect("run")).expect("run");
        assert_eq!(failed_run.error, Some(error));
        // The run's files stay in the shard folder on the shared file system.
        let files = store.get_run(run).expect("run").out_dir.expect("out dir");
        assert!(Path::new(&files).join("trajectory.txt").is_file());
        assert_eq!(
            store.get_sweep(sweep_id).expect("sweep").status,
            SweepStatus::Done
        );
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn a_later_attempt_replaces_the_members_state_and_an_unfinished_shard_waits() {
        let (root, mut store, sweep_id, folder) = two_member_sweep("attempts");
        let cancel = CancelToken::new();
        let placement = SlurmPlacement::default();
        // Attempt 2 of member 1 "ran" after its dataset was fixed: its shard is a copy of
        // member 0's successful one.
        run_member(
            &folder,
            0,
            1,
            &placement,
            &GroundTruthEngine { untracked: 0 },
            &cancel,
        )
        .expect("member 0");
        let fixed = folder.shard_dir(1, 2);
        std::fs::create_dir_all(&fixed).expect("dir");
        std::fs::copy(
            folder.shard_dir(0, 1).join("shard.sqlite"),
            fixed.join("shard.sqlite"),
        )
        .expect("copy");
        let mut result = read_shard_result(&folder.shard_dir(0, 1))
            .expect("read")
            .expect("result");
        result.member_index = 1;
        result.attempt = 2;
        write_json_atomically(&fixed.join("result.json"), &result).expect("write");
        // An attempt still running has a folder but no result yet.
        std::fs::create_dir_all(folder.shard_dir(1, 3)).expect("unfinished");
        let report = collect(&mut store, sweep_id).expect("collect");
        assert_eq!((report.collected, report.unfinished), (2, 1));
        // Attempt 1 (failed) finishes and is collected after attempt 2: it must not hide it.
        run_member(
            &folder,
            1,
            1,
            &placement,
            &GroundTruthEngine { untracked: 0 },
            &cancel,
        )
        .expect("attempt 1");
        let report = collect(&mut store, sweep_id).expect("collect");
        assert_eq!((report.collected, report.already), (1, 2));
        let members = store.sweep_members(sweep_id).expect("members");
        assert_eq!(members[1].status, RunStatus::Done);
        assert_eq!(members[1].attempts, 2);
        let collected = store.collected_shards(sweep_id).expect("shards");
        assert_eq!(collected.len(), 3);
        assert_eq!(
            (collected[1].key.attempt, collected[1].status),
            (1, RunStatus::Failed)
        );
        // A result.json claiming another member is refused, naming the file.
        let bad = folder.shard_dir(0, 9);
        std::fs::create_dir_all(&bad).expect("dir");
        write_json_atomically(&bad.join("result.json"), &result).expect("write");
        let message = collect(&mut store, sweep_id)
            .expect_err("mismatch")
            .to_string();
        assert!(message.contains("000000-a9/result.json"), "{message}");
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn shard_names_parse() {
        assert_eq!(parse_shard_name("000012-a3"), Some((12, 3)));
        assert_eq!(parse_shard_name("12-a"), None);
        assert_eq!(parse_shard_name("notes"), None);
        let folder = SweepFolder::beside_db(Path::new("/x/db/slamopt.sqlite"), 4);
        assert_eq!(folder.root, PathBuf::from("/x/db/slamopt.sweeps/4"));
        assert_eq!(
            folder.shard_dir(12, 3),
            PathBuf::from("/x/db/slamopt.sweeps/4/shards/000012-a3")
        );
        // A folder left by an earlier database gets a fresh sibling.
        let root = std::env::temp_dir().join(format!("slamopt-shard-fresh-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let db = root.join("h.sqlite");
        let first = SweepFolder::create_beside_db(&db, 3).expect("first");
        assert_eq!(first.root, root.join("h.sweeps/3"));
        let second = SweepFolder::create_beside_db(&db, 3).expect("second");
        assert_eq!(second.root, root.join("h.sweeps/3-2"));
        let _ = std::fs::remove_dir_all(root);
    }
}
