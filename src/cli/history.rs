//! `slamopt history | show | export | tag | note | delete`: reading and curating the experiment
//! history in the SQLite store.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, ValueEnum};
use slamopt::experiment::report::{
    csv_line, evo_res_row, history_row, run_json, tum_text, EVO_RES_HEADER, HISTORY_COLUMNS,
};
use slamopt::store::{
    default_db_path, RunFilter, RunRecord, RunStatus, Store, TrajectoryKind, DEFAULT_STALE_AFTER_S,
};

use super::BadInput;

/// The database option shared by the history commands.
#[derive(Debug, Args)]
pub struct DbArg {
    /// Database file (default: $SLAMOPT_DB, else db/slamopt.sqlite in a checkout, else the user
    /// data folder).
    #[arg(long, value_name = "PATH")]
    pub db: Option<PathBuf>,
}

impl DbArg {
    /// The database path to use.
    pub fn path(&self) -> PathBuf {
        self.db.clone().unwrap_or_else(default_db_path)
    }

    /// Opens an existing database (reading commands), marking dead running runs stale.
    pub fn open_existing(&self) -> anyhow::Result<Store> {
        let mut store = Store::open_existing(&self.path())?;
        store.mark_stale_runs(DEFAULT_STALE_AFTER_S)?;
        Ok(store)
    }

    /// Opens the database, creating it when absent (writing commands).
    pub fn open_or_create(&self) -> anyhow::Result<Store> {
        Ok(Store::open(&self.path())?)
    }
}

/// `history`.
#[derive(Debug, Args)]
pub struct HistoryArgs {
    #[command(flatten)]
    db: DbArg,
    /// Print CSV instead of the table.
    #[arg(long, conflicts_with = "json")]
    csv: bool,
    /// Print one JSON object `{"runs": [...]}` with the run JSON of each run.
    #[arg(long)]
    json: bool,
    /// Only runs with this status (queued, running, done, lost, failed, cancelled, stale).
    #[arg(long, value_name = "S")]
    status: Option<String>,
    /// Only runs whose dataset path contains this text.
    #[arg(long, value_name = "D")]
    dataset: Option<String>,
    /// Only runs with this tag.
    #[arg(long, value_name = "T")]
    tag: Option<String>,
    /// At most N runs (newest first).
    #[arg(long, value_name = "N")]
    limit: Option<usize>,
}

/// `show`.
#[derive(Debug, Args)]
pub struct ShowArgs {
    /// Run id.
    id: i64,
    #[command(flatten)]
    db: DbArg,
    /// Print the run JSON.
    #[arg(long)]
    json: bool,
}

/// Export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ExportFormat {
    /// One history row per run.
    Csv,
    /// The run JSON (an array with --all), with the trajectory rows.
    Json,
    /// The camera trajectory in TUM format (one run).
    Tum,
    /// An evo_res-like table of APE statistics.
    EvoRes,
}

/// `export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Run id (or --all).
    #[arg(required_unless_present = "all", conflicts_with = "all")]
    id: Option<i64>,
    /// Export every run.
    #[arg(long)]
    all: bool,
    /// Output format.
    #[arg(long, value_enum)]
    format: ExportFormat,
    /// Write to this file instead of stdout.
    #[arg(long, value_name = "PATH")]
    out: Option<PathBuf>,
    #[command(flatten)]
    db: DbArg,
}

/// `tag`.
#[derive(Debug, Args)]
pub struct TagArgs {
    /// Run id.
    id: i64,
    /// Tag text.
    tag: String,
    /// Remove the tag instead of adding it.
    #[arg(long)]
    remove: bool,
    #[command(flatten)]
    db: DbArg,
}

/// `note`.
#[derive(Debug, Args)]
pub struct NoteArgs {
    /// Run id.
    id: i64,
    /// Note text.
    text: String,
    #[command(flatten)]
    db: DbArg,
}

/// `delete`.
#[derive(Debug, Args)]
pub struct DeleteArgs {
    /// Run id.
    id: i64,
    #[command(flatten)]
    db: DbArg,
}

/// Runs `history`.
pub fn history(args: HistoryArgs) -> anyhow::Result<()> {
    let status = args
        .status
        .as_deref()
        .map(str::parse::<RunStatus>)
        .transpose()
        .map_err(|e| BadInput(format!("--status: {e}")))?;
    let store = args.db.open_existing()?;
    let runs = store.list_runs(&RunFilter {
        status,
        dataset: args.dataset,
        tag: args.tag,
        config_hash: None,
        limit: args.limit,
    })?;
    if args.json {
        let runs: Vec<serde_json::Value> = runs
            .iter()
            .map(|run| run_json(&store, run))
            .collect::<Result<_, _>>()?;
        println!("{}", serde_json::json!({ "runs": runs }));
        return Ok(());
    }
    let rows: Vec<Vec<String>> = runs
        .iter()
        .map(|run| history_row(&store, run))
        .collect::<Result<_, _>>()?;
    let header: Vec<String> = HISTORY_COLUMNS.iter().map(|c| c.to_string()).collect();
    if args.csv {
        println!("{}", csv_line(&header));
        for row in &rows {
            println!("{}", csv_line(row));
        }
        return Ok(());
    }
    if rows.is_empty() {
        println!("no runs in {}", store.path().display());
        return Ok(());
    }
    print_table(&header, &rows);
    Ok(())
}

/// Prints left-aligned columns separated by two spaces.
pub fn print_table(header: &[String], rows: &[Vec<String>]) {
    let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    for row in rows {
        for (width, cell) in widths.iter_mut().zip(row) {
            *width = (*width).max(cell.chars().count());
        }
    }
    let line = |cells: &[String]| {
        cells
            .iter()
            .zip(&widths)
            .map(|(cell, width)| format!("{cell:<width$}"))
            .collect::<Vec<_>>()
            .join("  ")
            .trim_end()
            .to_string()
    };
    println!("{}", line(header));
    for row in rows {
        println!("{}", line(row));
    }
}

/// Runs `show`.
pub fn show(args: ShowArgs) -> anyhow::Result<()> {
    let store = args.db.open_existing()?;
    let run = store.get_run(args.id)?;
    let mut value = run_json(&store, &run)?;
    if let Some(placement) = store.slurm_placement(run.id)? {
        value["slurm"] = serde_json::to_value(&placement)?;
    }
    if args.json {
        println!("{value}");
        return Ok(());
    }
    print_run(&value);
    Ok(())
}

fn text(value: &serde_json::Value) -> String {
    match value {
        serde_json::Value::Null => "-".into(),
        serde_json::Value::String(s) => s.clone(),
        serde_json::Value::Number(n) => n
            .as_f64()
            .filter(|f| f.fract() != 0.0)
            .map_or_else(|| n.to_string(), |f| format!("{f:.6}")),
        other => other.to_string(),
    }
}

fn print_run(v: &serde_json::Value) {
    println!(
        "run {}  {}  ({})",
        v["id"],
        text(&v["status"]),
        text(&v["kind"])
    );
    println!("  name        {}", text(&v["name"]));
    println!("  dataset     {}", text(&v["dataset"]));
    println!("  config      {}", text(&v["config_hash"]));
    println!("  created     {} UTC", text(&v["created_at"]));
    if !v["error"].is_null() {
        println!("  error       {}", text(&v["error"]));
    }
    let p = &v["provenance"];
    println!(
        "  provenance  slamopt {} commit {}{} on {} ({}, {})",
        text(&p["slamopt_version"]),
        text(&p["git_commit"]),
        if p["git_dirty"] == serde_json::Value::Bool(true) {
            " (dirty)"
        } else {
            ""
        },
        text(&p["host"]),
        text(&p["cpu_model"]),
        text(&p["os"])
    );
    let slurm = &v["slurm"];
    if !slurm.is_null() {
        println!(
            "  slurm       job {} (array task {}_{}) on node {}",
            text(&slurm["job_id"]),
            text(&slurm["array_job_id"]),
            text(&slurm["array_task_id"]),
            text(&slurm["node"])
        );
    }
    if !v["frames"].is_null() {
        println!(
            "  frames      {} ({} tracked, {} lost), {} keyframes, {} map points, {} loops",
            text(&v["frames"]),
            text(&v["tracked_frames"]),
            text(&v["lost_frames"]),
            text(&v["keyframes"]),
            text(&v["map_points"]),
            text(&v["loops"])
        );
    }
    if let Some(t) = v["tracking_ms"].as_object() {
        println!(
            "  tracking    mean {} ms, median {}, p90 {}, max {}",
            text(&t["mean"]),
            text(&t["median"]),
            text(&t["p90"]),
            text(&t["max"])
        );
    }
    for metric in ["ape", "rpe"] {
        let e = &v[metric];
        if e.is_null() {
            continue;
        }
        println!(
            "  {metric}         rmse {} mean {} median {} std {} min {} max {} sse {} ({} matched, {}, scale {})",
            text(&e["rmse"]),
            text(&e["mean"]),
            text(&e["median"]),
            text(&e["std"]),
            text(&e["min"]),
            text(&e["max"]),
            text(&e["sse"]),
            text(&e["matched"]),
            text(&e["alignment"]),
            text(&e["scale"])
        );
    }
    if let Some(tasks) = v["tasks"].as_object() {
        for (key, t) in tasks {
            println!(
                "  {key:<16}{}/{}/{}: {} calls, {} ms, {} iterations",
                text(&t["backend"]),
                text(&t["method"]),
                text(&t["schedule"]),
                text(&t["calls"]),
                text(&t["time_ms"]),
                text(&t["iterations"])
            );
        }
    }
    if !v["cpu_s"].is_null() {
        println!(
            "  resources   cpu {} s, peak RSS {} MiB",
            text(&v["cpu_s"]),
            text(&v["peak_rss_mb"])
        );
    }
    println!("  trajectory  {}", text(&v["trajectory"]));
    if let Some(tags) = v["tags"].as_array().filter(|t| !t.is_empty()) {
        let tags: Vec<String> = tags.iter().map(text).collect();
        println!("  tags        {}", tags.join(" "));
    }
    if let Some(notes) = v["notes"].as_array() {
        for note in notes {
            println!(
                "  note        {} ({})",
                text(&note["text"]),
                text(&note["created_at"])
            );
        }
    }
}

/// Runs `export`.
pub fn export(args: ExportArgs) -> anyhow::Result<()> {
    let store = args.db.open_existing()?;
    let runs: Vec<RunRecord> = match args.id {
        Some(id) => vec![store.get_run(id)?],
        None => {
            let mut runs = store.list_runs(&RunFilter::default())?;
            runs.reverse();
            runs
        }
    };
    let output = match args.format {
        ExportFormat::Csv => {
            let header: Vec<String> = HISTORY_COLUMNS.iter().map(|c| c.to_string()).collect();
            let mut out = csv_line(&header) + "\n";
            for run in &runs {
                out.push_str(&csv_line(&history_row(&store, run)?));
                out.push('\n');
            }
            out
        }
        ExportFormat::Json => {
            let mut values = Vec::new();
            for run in &runs {
                let mut value = run_json(&store, run)?;
                let rows = store
                    .trajectory(run.id, TrajectoryKind::Camera)?
                    .map(|t| t.rows)
                    .unwrap_or_default();
                let rows: Vec<[f64; 8]> = rows
                    .iter()
                    .map(|r| {
                        let [x, y, z] = r.translation;
                        let [qx, qy, qz, qw] = r.quaternion_xyzw;
                        [r.stamp, x, y, z, qx, qy, qz, qw]
                    })
                    .collect();
                if let Some(object) = value.as_object_mut() {
                    object.insert("trajectory_tum".into(), serde_json::json!(rows));
                }
                values.push(value);
            }
            let value = if args.all {
                serde_json::Value::Array(values)
            } else {
                values.into_iter().next().unwrap_or_default()
            };
            format!("{value}\n")
        }
        ExportFormat::Tum => {
            let [run] = runs.as_slice() else {
                return Err(BadInput(
                    "--format tum exports one run's trajectory: give an ID, not --all".into(),
                )
                .into());
            };
            let trajectory = store
                .trajectory(run.id, TrajectoryKind::Camera)?
                .filter(|t| !t.rows.is_empty())
                .ok_or_else(|| BadInput(format!("run {} has no stored trajectory", run.id)))?;
            tum_text(&trajectory)
        }
        ExportFormat::EvoRes => {
            let mut out = format!("{EVO_RES_HEADER}\n");
            for run in &runs {
                if let Some(row) = evo_res_row(&store, run)? {
                    out.push_str(&row);
                    out.push('\n');
                }
            }
            out
        }
    };
    write_output(args.out.as_deref(), &output)
}

/// Writes `text` to `out`, or stdout.
pub fn write_output(out: Option<&Path>, text: &str) -> anyhow::Result<()> {
    match out {
        Some(path) => std::fs::write(path, text)
            .map_err(|e| BadInput(format!("{}: cannot write: {e}", path.display())))
            .context("export"),
        None => {
            print!("{text}");
            Ok(())
        }
    }
}

/// Runs `tag`.
pub fn tag(args: TagArgs) -> anyhow::Result<()> {
    let mut store = args.db.open_existing()?;
    if args.remove {
        store.get_run(args.id)?;
        if !store.remove_tag(args.id, &args.tag)? {
            eprintln!("run {} had no tag '{}'", args.id, args.tag);
        }
    } else {
        store.add_tag(args.id, &args.tag)?;
    }
    Ok(())
}

/// Runs `note`.
pub fn note(args: NoteArgs) -> anyhow::Result<()> {
    let mut store = args.db.open_existing()?;
    store.add_note(args.id, &args.text)?;
    Ok(())
}

/// Runs `delete`.
pub fn delete(args: DeleteArgs) -> anyhow::Result<()> {
    let mut store = args.db.open_existing()?;
    store.delete_run(args.id)?;
    eprintln!("deleted run {}", args.id);
    Ok(())
}
