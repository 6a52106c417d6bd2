//! What the history shows about a run: the run JSON of design.md §3 (`show --json`, `export
//! --format json`, the TUI detail view), history rows (table, CSV) and exports (TUM, evo_res-like
//! CSV), all read from the [`Store`].

use serde_json::{json, Value};

use super::metrics::aggregate_tasks;
use crate::problems::TaskKind;
use crate::store::{
    format_utc, EvaluationRecord, Metric, RunRecord, Store, StoreError, TrajectoryKind,
    TrajectoryRecord,
};

/// The first stored APE of a run.
pub fn first_evaluation(
    store: &Store,
    run_id: i64,
    metric: Metric,
) -> Result<Option<EvaluationRecord>, StoreError> {
    Ok(store
        .evaluations(run_id)?
        .into_iter()
        .find(|e| e.metric == metric))
}

/// The run JSON of design.md §3: `id, status, frames, tracked_frames, keyframes, map_points,
/// loops, tracking_ms{mean,median,p90,max}, ape{...}, rpe{...}, tasks{<key>{backend, method,
/// schedule, calls, time_ms, iterations}}, cpu_s, peak_rss_mb, trajectory,
/// keyframe_trajectory, out_dir`, plus `name, kind, error, created_at, started_at,
/// finished_at, mapping_ms, loop_ms, lost_frames, provenance, tags, notes`. Unknown values are
/// `null`.
pub fn run_json(store: &Store, run: &RunRecord) -> Result<Value, StoreError> {
    let metrics = store.run_metrics(run.id)?.unwrap_or_default();
    let ape = first_evaluation(store, run.id, Metric::Ape)?;
    let rpe = first_evaluation(store, run.id, Metric::Rpe)?;
    let calls = store.task_calls(run.id)?;
    let aggregates = aggregate_tasks(&calls);
    let configured = store.task_configs(run.id)?;
    let has_task_configs = run.config_id.is_some();
    let mut tasks = serde_json::Map::new();
    for task in TaskKind::ALL {
        if let Some(a) = aggregates.get(&task) {
            tasks.insert(
                task.key().into(),
                json!({
                    "backend": a.backend, "method": a.method, "schedule": a.schedule,
                    "calls": a.calls, "time_ms": a.total_ms, "mean_ms": a.mean_ms,
                    "iterations": a.iterations, "terminations": a.terminations,
                    "inliers": a.inliers, "outliers": a.outliers,
                }),
            );
        } else if has_task_configs {
            let c = configured.get(task);
            tasks.insert(
                task.key().into(),
                json!({
                    "backend": c.backend.name(), "method": c.method.name(),
                    "schedule": c.schedule.name(), "calls": 0, "time_ms": 0.0, "iterations": 0,
                }),
            );
        }
    }
    let trajectory_path = |kind| -> Result<Option<String>, StoreError> {
        Ok(store.trajectory(run.id, kind)?.and_then(|t| t.file_path))
    };
    let tracking = metrics.tracking_ms_mean.map(|mean| {
        json!({
            "mean": mean, "median": metrics.tracking_ms_median,
            "p90": metrics.tracking_ms_p90, "max": metrics.tracking_ms_max,
        })
    });
    let cpu_s = match (metrics.cpu_user_s, metrics.cpu_sys_s) {
        (Some(user), Some(sys)) => Some(user + sys),
        (user, sys) => user.or(sys),
    };
    let notes: Vec<Value> = store
        .notes(run.id)?
        .into_iter()
        .map(|n| json!({"id": n.id, "text": n.text, "created_at": format_utc(n.created_at)}))
        .collect();
    Ok(json!({
        "id": run.id,
        "name": run.name,
        "kind": run.kind.as_str(),
        "status": run.status.as_str(),
        "error": run.error,
        "frames": metrics.frames,
        "tracked_frames": metrics.tracked_frames,
        "lost_frames": metrics.lost_frames,
        "keyframes": metrics.keyframes,
        "map_points": metrics.map_points,
        "loops": metrics.loops,
        "tracking_ms": tracking,
        "mapping_ms": metrics.mapping_ms,
        "loop_ms": metrics.loop_ms,
        "ape": ape.as_ref().map(EvaluationRecord::to_json),
        "rpe": rpe.as_ref().map(EvaluationRecord::to_json),
        "tasks": tasks,
        "cpu_s": cpu_s,
        "cpu_user_s": metrics.cpu_user_s,
        "cpu_sys_s": metrics.cpu_sys_s,
        "peak_rss_mb": metrics.peak_rss_mb,
        "trajectory": trajectory_path(TrajectoryKind::Camera)?,
        "keyframe_trajectory": trajectory_path(TrajectoryKind::Keyframe)?,
        "out_dir": run.out_dir,
        "dataset": run.provenance.dataset_path,
        "config_hash": run.provenance.config_hash,
        "created_at": format_utc(run.created_at),
        "started_at": run.started_at.map(format_utc),
        "finished_at": run.finished_at.map(format_utc),
        "loop_detection": loop_detection(run),
        "provenance": run.provenance,
        "tags": store.tags(run.id)?,
        "notes": notes,
    }))
}

/// The `loop_detection` summary of a run from its folder's `loops.json` (`null` when the run
/// has none; `{"error": ...}` when the file is unreadable).
fn loop_detection(run: &RunRecord) -> Value {
    let Some(dir) = run.out_dir.as_deref() else {
        return Value::Null;
    };
    match super::loop_report::read_loop_file(std::path::Path::new(dir)) {
        Ok(Some(events)) => {
            let mut value =
                serde_json::to_value(super::loop_report::summarize(&events)).unwrap_or(Value::Null);
            if let Some(object) = value.as_object_mut() {
                object.insert(
                    "file".into(),
                    json!(std::path::Path::new(dir)
                        .join(super::loop_report::LOOP_FILE)
                        .display()
                        .to_string()),
                );
            }
            value
        }
        Ok(None) => Value::Null,
        Err(error) => json!({"error": error.to_string()}),
    }
}

/// The columns of a history row (table and CSV).
pub const HISTORY_COLUMNS: [&str; 10] = [
    "id",
    "status",
    "kind",
    "name",
    "dataset",
    "config_hash",
    "ape_rmse_m",
    "tracking_ms_mean",
    "created_at",
    "tags",
];

/// One history row, as text cells in [`HISTORY_COLUMNS`] order.
pub fn history_row(store: &Store, run: &RunRecord) -> Result<Vec<String>, StoreError> {
    let ape = first_evaluation(store, run.id, Metric::Ape)?;
    let metrics = store.run_metrics(run.id)?;
    let dataset = run
        .provenance
        .dataset_path
        .as_deref()
        .map(|p| {
            std::path::Path::new(p)
                .file_name()
                .map_or_else(|| p.to_string(), |n| n.to_string_lossy().into_owned())
        })
        .unwrap_or_default();
    Ok(vec![
        run.id.to_string(),
        run.status.as_str().into(),
        run.kind.as_str().into(),
        run.name.clone(),
        dataset,
        run.provenance.config_hash.clone().unwrap_or_default(),
        ape.map(|e| format!("{:.6}", e.rmse)).unwrap_or_default(),
        metrics
            .and_then(|m| m.tracking_ms_mean)
            .map(|t| format!("{t:.3}"))
            .unwrap_or_default(),
        format_utc(run.created_at),
        store.tags(run.id)?.join(" "),
    ])
}

/// Quotes a CSV cell when it needs it (RFC 4180).
pub fn csv_cell(cell: &str) -> String {
    if cell.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", cell.replace('"', "\"\""))
    } else {
        cell.to_string()
    }
}

/// A CSV line of cells.
pub fn csv_line(cells: &[String]) -> String {
    cells
        .iter()
        .map(|c| csv_cell(c))
        .collect::<Vec<_>>()
        .join(",")
}

/// A trajectory as TUM text (`t tx ty tz qx qy qz qw`, shortest round-trip numbers).
pub fn tum_text(trajectory: &TrajectoryRecord) -> String {
    let mut out = String::new();
    for row in &trajectory.rows {
        let [x, y, z] = row.translation;
        let [qx, qy, qz, qw] = row.quaternion_xyzw;
        out.push_str(&format!("{} {x} {y} {z} {qx} {qy} {qz} {qw}\n", row.stamp));
    }
    out
}

/// The header of the evo_res-like table (`evo_res --save_table`: index column, then the
/// statistics).
pub const EVO_RES_HEADER: &str = ",rmse,mean,median,std,min,max,sse";

/// One evo_res-like row of a run's first APE (`None` without APE).
pub fn evo_res_row(store: &Store, run: &RunRecord) -> Result<Option<String>, StoreError> {
    let Some(ape) = first_evaluation(store, run.id, Metric::Ape)? else {
        return Ok(None);
    };
    let label = if run.name.is_empty() {
        format!("run {}", run.id)
    } else {
        format!("{} (run {})", run.name, run.id)
    };
    Ok(Some(format!(
        "{},{},{},{},{},{},{},{}",
        csv_cell(&label),
        ape.rmse,
        ape.mean,
        ape.median,
        ape.std,
        ape.min,
        ape.max,
        ape.sse
    )))
}

/// The quantities `slamopt compare` and the TUI's Compare tab compare, name → value:
/// `ape_rmse_m` (first APE), `tracking_ms_mean`, and `<task>_time_ms` (total wall time of the
/// task's calls) for every task the run called. Absent quantities are left out.
pub fn compared_quantities(
    store: &Store,
    run: &RunRecord,
) -> Result<std::collections::BTreeMap<String, f64>, StoreError> {
    let mut out = std::collections::BTreeMap::new();
    if let Some(ape) = first_evaluation(store, run.id, Metric::Ape)? {
        out.insert("ape_rmse_m".to_string(), ape.rmse);
    }
    if let Some(mean) = store.run_metrics(run.id)?.and_then(|m| m.tracking_ms_mean) {
        out.insert("tracking_ms_mean".to_string(), mean);
    }
    let calls = store.task_calls(run.id)?;
    for task in TaskKind::ALL {
        if calls.iter().any(|c| c.task == task) {
            let total: f64 = calls
                .iter()
                .filter(|c| c.task == task)
                .map(|c| c.wall_time_s * 1e3)
                .sum();
            out.insert(format!("{}_time_ms", task.key()), total);
        }
    }
    Ok(out)
}
