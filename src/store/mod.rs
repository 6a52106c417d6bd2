//! The SQLite experiment history: opening the database (WAL, busy timeout, foreign keys),
//! numbered SQL migrations (`db/migrations/NNNN_*.sql`, embedded), typed records
//! ([`records`]) and their queries ([`Store`]'s methods). The only module that depends on
//! rusqlite.
//!
//! Layering: the store knows its own record types, [`crate::problems::task`] types (one
//! `task_calls` row per [`crate::problems::TaskReport`]) and [`crate::eval`] result types;
//! `experiment` builds on it, never the reverse.
//!
//! Concurrency: several processes may write the same file; every write runs in an
//! `IMMEDIATE` transaction and waits up to [`BUSY_TIMEOUT`] for the lock.

mod queries;
pub mod records;
pub mod slurm;
pub mod summaries;

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OpenFlags, TransactionBehavior};

pub use records::{
    ConfigRecord, EvaluationRecord, ExperimentRecord, FrameTiming, Metric, NewRun, NewSweepMember,
    NoteRecord, Provenance, RunFilter, RunKind, RunMetrics, RunRecord, RunStatus,
    SweepMemberRecord, SweepRecord, SweepStatus, TrajectoryKind, TrajectoryRecord, TumRow,
    UnknownStatus,
};

/// How long a writer waits for another writer's lock before giving up.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// A running run whose heartbeat is older than this (seconds) is considered stale.
pub const DEFAULT_STALE_AFTER_S: f64 = 60.0;

/// The numbered migrations, in order: `(version, name, SQL)`.
const MIGRATIONS: &[(i64, &str, &str)] = &[
    (
        1,
        "0001_initial",
        include_str!("../../db/migrations/0001_initial.sql"),
    ),
    (
        2,
        "0002_slurm",
        include_str!("../../db/migrations/0002_slurm.sql"),
    ),
    (
        3,
        "0003_vocabulary",
        include_str!("../../db/migrations/0003_vocabulary.sql"),
    ),
];

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database file cannot be opened or is not a slamopt database.
    #[error("database {path}: {reason}")]
    Open {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A query failed.
    #[error("database {path}: {context}: {source}")]
    Sqlite {
        /// The file.
        path: PathBuf,
        /// What was being done.
        context: String,
        /// SQLite's error.
        #[source]
        source: rusqlite::Error,
    },
    /// A row that should exist does not (`no run 7`).
    #[error("no {what} {id}")]
    NotFound {
        /// The kind of row (`run`, `sweep`).
        what: &'static str,
        /// The id asked for.
        id: String,
    },
    /// A stored value cannot be decoded (written by a newer or broken slamopt).
    #[error("database {path}: {table}.{column}: {reason}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Table.
        table: &'static str,
        /// Column.
        column: &'static str,
        /// Why.
        reason: String,
    },
    /// A value given to the store is out of range.
    #[error("{field}: {reason}")]
    Invalid {
        /// The field.
        field: String,
        /// Why.
        reason: String,
    },
}

impl StoreError {
    /// Whether the error is caused by what the user gave (a bad path, a missing id, a file that
    /// is not a database): exit status 2.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            StoreError::Open { .. } | StoreError::NotFound { .. } | StoreError::Invalid { .. }
        )
    }
}

/// An open experiment database.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

/// Now, in Unix seconds.
pub fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Formats Unix seconds as `YYYY-MM-DD HH:MM:SS` UTC (the `time` crate's calendar; a
/// moment outside years ±9999 is written as the number of seconds).
pub fn format_utc(unix_s: f64) -> String {
    let secs = unix_s.floor() as i64;
    match time::OffsetDateTime::from_unix_timestamp(secs) {
        Ok(t) => format!(
            "{:04}-{:02}-{:02} {:02}:{:02}:{:02}",
            t.year(),
            u8::from(t.month()),
            t.day(),
            t.hour(),
            t.minute(),
            t.second()
        ),
        Err(_) => format!("{secs} s after 1970-01-01"),
    }
}

/// Unix seconds of midnight UTC of a `YYYY-MM-DD` date; `None` for anything else, including
/// dates that do not exist (`2026-02-30`).
pub fn parse_utc_date(text: &str) -> Option<f64> {
    let mut parts = text.split('-');
    let year: i32 = parts.next()?.parse().ok()?;
    let month: u8 = parts.next()?.parse().ok()?;
    let day: u8 = parts.next()?.parse().ok()?;
    if parts.next().is_some() {
        return None;
    }
    let month = time::Month::try_from(month).ok()?;
    let date = time::Date::from_calendar_date(year, month, day).ok()?;
    Some(date.midnight().assume_utc().unix_timestamp() as f64)
}

/// The default database: `$SLAMOPT_DB`; else `db/slamopt.sqlite` in the slamopt checkout
/// containing the current directory (a folder whose `Cargo.toml` is this crate's); else
/// `$XDG_DATA_HOME/slamopt/slamopt.sqlite` or `~/.local/share/slamopt/slamopt.sqlite`.
pub fn default_db_path() -> PathBuf {
    if let Some(path) = std::env::var_os("SLAMOPT_DB").filter(|p| !p.is_empty()) {
        return PathBuf::from(path);
    }
    if let Some(root) = std::env::current_dir()
        .ok()
        .and_then(|cwd| find_checkout(&cwd))
    {
        return root.join("db").join("slamopt.sqlite");
    }
    user_data_dir().join("slamopt.sqlite")
}

/// The nearest folder at or above `start` whose `Cargo.toml` declares the `slamopt` package.
pub fn find_checkout(start: &Path) -> Option<PathBuf> {
    start.ancestors().find_map(|dir| {
        let manifest = std::fs::read_to_string(dir.join("Cargo.toml")).ok()?;
        manifest
            .lines()
            .any(|line| {
                let line = line.trim();
                line.starts_with("name")
                    && line.split_once('=').map(|(_, v)| v.trim()) == Some("\"slamopt\"")
            })
            .then(|| dir.to_path_buf())
    })
}

/// `$XDG_DATA_HOME/slamopt`, else `$HOME/.local/share/slamopt`, else `./slamopt-data`.
pub fn user_data_dir() -> PathBuf {
    if let Some(xdg) = std::env::var_os("XDG_DATA_HOME").filter(|p| !p.is_empty()) {
        return PathBuf::from(xdg).join("slamopt");
    }
    match std::env::var_os("HOME").filter(|p| !p.is_empty()) {
        Some(home) => PathBuf::from(home).join(".local/share/slamopt"),
        None => PathBuf::from("slamopt-data"),
    }
}

impl Store {
    /// Opens (creating when absent) the database at `path` and applies pending migrations.
    /// The parent folder is created when missing.
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| StoreError::Open {
                path: path.to_path_buf(),
                reason: format!("cannot create folder {}: {e}", parent.display()),
            })?;
        }
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_CREATE;
        Store::open_with(path, flags)
    }

    /// Opens an existing database (for reading commands: a mistyped path is an error, not a
    /// new empty database) and applies pending migrations.
    pub fn open_existing(path: &Path) -> Result<Store, StoreError> {
        if !path.is_file() {
            return Err(StoreError::Open {
                path: path.to_path_buf(),
                reason: "no such database file (import-trajectory and run create it)".into(),
            });
        }
        Store::open_with(path, OpenFlags::SQLITE_OPEN_READ_WRITE)
    }

    /// A private in-memory database (tests).
    pub fn open_in_memory() -> Result<Store, StoreError> {
        let path = PathBuf::from(":memory:");
        let conn = Connection::open_in_memory().map_err(|e| StoreError::Open {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let mut store = Store { conn, path };
        store.configure()?;
        store.migrate()?;
        Ok(store)
    }

    fn open_with(path: &Path, flags: OpenFlags) -> Result<Store, StoreError> {
        let open_error = |e: rusqlite::Error| StoreError::Open {
            path: path.to_path_buf(),
            reason: describe_open_error(&e),
        };
        let conn = Connection::open_with_flags(path, flags).map_err(open_error)?;
        let mut store = Store {
            conn,
            path: path.to_path_buf(),
        };
        store.refuse_foreign_database().map_err(|e| match e {
            StoreError::Sqlite { source, .. } => open_error(source),
            other => other,
        })?;
        store.configure().map_err(|e| match e {
            StoreError::Sqlite { source, .. } => open_error(source),
            other => other,
        })?;
        store.migrate()?;
        Ok(store)
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn sql_error(&self, context: &str) -> impl Fn(rusqlite::Error) -> StoreError + '_ {
        let context = context.to_string();
        move |source| StoreError::Sqlite {
            path: self.path.clone(),
            context: context.clone(),
            source,
        }
    }

    /// A SQLite file that has tables but no `schema_migrations` belongs to another
    /// application: refused before anything (the journal mode, slamopt's tables) is written
    /// into it. Reading the schema is also the first access to the file, so a file that is no
    /// database at all fails here.
    fn refuse_foreign_database(&self) -> Result<(), StoreError> {
        let (tables, ours): (i64, i64) = self
            .conn
            .query_row(
                "SELECT count(*), coalesce(sum(name = 'schema_migrations'), 0) \
                 FROM sqlite_master WHERE type = 'table'",
                [],
                |row| Ok((row.get(0)?, row.get(1)?)),
            )
            .map_err(self.sql_error("reading the schema"))?;
        if tables > 0 && ours == 0 {
            return Err(StoreError::Open {
                path: self.path.clone(),
                reason: format!(
                    "not a slamopt database ({tables} tables of another application and no \
                     schema_migrations); give --db a new or a slamopt file"
                ),
            });
        }
        Ok(())
    }

    fn configure(&mut self) -> Result<(), StoreError> {
        self.conn
            .busy_timeout(BUSY_TIMEOUT)
            .map_err(self.sql_error("setting the busy timeout"))?;
        // Reading the journal mode is the first access to the file: a file that is not a
        // database fails here.
        let _mode: String = self
            .conn
            .query_row("PRAGMA journal_mode = WAL", [], |row| row.get(0))
            .map_err(self.sql_error("enabling WAL"))?;
        self.conn
            .execute_batch("PRAGMA foreign_keys = ON; PRAGMA synchronous = NORMAL;")
            .map_err(self.sql_error("enabling foreign keys"))?;
        Ok(())
    }

    /// Applies every migration newer than the recorded schema version, each in its own
    /// transaction, recording it in `schema_migrations`. Idempotent.
    pub fn migrate(&mut self) -> Result<(), StoreError> {
        self.conn
            .execute_batch(
                "CREATE TABLE IF NOT EXISTS schema_migrations (
                     version    INTEGER PRIMARY KEY,
                     name       TEXT NOT NULL,
                     applied_at REAL NOT NULL
                 )",
            )
            .map_err(self.sql_error("creating schema_migrations"))?;
        let newest_known = MIGRATIONS.last().map_or(0, |m| m.0);
        for &(version, name, sql) in MIGRATIONS {
            let path = self.path.clone();
            let err = |context: &str| {
                let context = format!("migration {name}: {context}");
                let path = path.clone();
                move |source| StoreError::Sqlite {
                    path: path.clone(),
                    context: context.clone(),
                    source,
                }
            };
            let tx = self
                .conn
                .transaction_with_behavior(TransactionBehavior::Immediate)
                .map_err(err("begin"))?;
            let applied: bool = tx
                .query_row(
                    "SELECT EXISTS(SELECT 1 FROM schema_migrations WHERE version = ?1)",
                    [version],
                    |row| row.get(0),
                )
                .map_err(err("reading the schema version"))?;
            if !applied {
                tx.execute_batch(sql).map_err(err("applying"))?;
                tx.execute(
                    "INSERT INTO schema_migrations (version, name, applied_at) VALUES (?1, ?2, ?3)",
                    rusqlite::params![version, name, unix_now()],
                )
                .map_err(err("recording"))?;
            }
            tx.commit().map_err(err("commit"))?;
        }
        let current = self.schema_version()?;
        if current > newest_known {
            return Err(StoreError::Open {
                path: self.path.clone(),
                reason: format!(
                    "schema version {current} is newer than this slamopt knows ({newest_known}); \
                     use a newer slamopt"
                ),
            });
        }
        Ok(())
    }

    /// The highest applied migration.
    pub fn schema_version(&self) -> Result<i64, StoreError> {
        self.conn
            .query_row(
                "SELECT COALESCE(MAX(version), 0) FROM schema_migrations",
                [],
                |row| row.get(0),
            )
            .map_err(self.sql_error("reading the schema version"))
    }

    /// `PRAGMA integrity_check`: `"ok"` when the file is sound.
    pub fn integrity_check(&self) -> Result<String, StoreError> {
        self.conn
            .query_row("PRAGMA integrity_check", [], |row| row.get(0))
            .map_err(self.sql_error("integrity check"))
    }
}

/// A sentence for an error of opening a file.
fn describe_open_error(error: &rusqlite::Error) -> String {
    match error.sqlite_error_code() {
        Some(rusqlite::ErrorCode::NotADatabase) => {
            "not a SQLite database (corrupted or another kind of file)".into()
        }
        Some(rusqlite::ErrorCode::CannotOpen) => "cannot open the file".into(),
        Some(rusqlite::ErrorCode::DatabaseCorrupt) => "the database file is corrupted".into(),
        _ => error.to_string(),
    }
}

/// Whether process `pid` exists on this machine and is not a zombie (`/proc/<pid>/stat`
/// present, state not `Z`/`X`: a killed worker whose parent died too may stay an unreaped
/// zombie when the init process does not reap orphans).
pub fn process_alive(pid: i64) -> bool {
    if pid <= 0 {
        return false;
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            let state = stat
                .rfind(')')
                .and_then(|end| stat[end + 1..].split_whitespace().next());
            !matches!(state, Some("Z") | Some("X"))
        }
        Err(_) => Path::new(&format!("/proc/{pid}")).exists(),
    }
}

/// This machine's host name (`/proc/sys/kernel/hostname`, else `$HOSTNAME`, else `unknown`).
pub fn current_host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|s| !s.is_empty()))
        .unwrap_or_else(|| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_format_and_dates_parse_on_one_calendar() {
        assert_eq!(format_utc(0.0), "1970-01-01 00:00:00");
        assert_eq!(format_utc(951_868_800.5), "2000-03-01 00:00:00");
        assert_eq!(format_utc(-1.0), "1969-12-31 23:59:59");
        assert_eq!(format_utc(1_709_164_800.0 + 3_661.0), "2024-02-29 01:01:01");
        for date in ["1970-01-01", "2000-03-01", "2024-02-29", "2026-12-22"] {
            let midnight = parse_utc_date(date).expect("a real date");
            assert_eq!(format_utc(midnight), format!("{date} 00:00:00"));
        }
        for bad in [
            "2026-02-29",
            "2026-02-31",
            "2026-04-31",
            "2026-00-10",
            "2026-1",
            "x",
        ] {
            assert_eq!(parse_utc_date(bad), None, "{bad}");
        }
    }
}
