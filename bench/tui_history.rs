//! Benchmark of the TUI's History tab on a large history (not a timed test): generates a
//! database of N synthetic runs through `Store` in a temporary directory (metrics, APE/RPE,
//! task configurations with varied methods, tags, notes), then measures
//!
//! * load: `Store::open_existing` + `Store::run_summaries` + conversion to table rows,
//! * first paint: `Loaded` applied to a fresh `HistoryState` and one draw into a 120×40
//!   `TestBackend`,
//! * filter: the last keystroke of `ape<0.02 and local_ba=dl` (parse + filter + sort of all rows),
//!   and a free-text filter,
//! * sort: one `s` (re-sort of all rows by dataset).
//!
//! Run: `cargo run --release --example tui_history -- [RUNS]` (default 10000). Results are in
//! `bench/tui_history.md`.

use std::time::Instant;

use ratatui::backend::TestBackend;
use ratatui::Terminal;
use slamopt::problems::TaskConfigs;
use slamopt::solver::{Method, Schedule};
use slamopt::store::{
    EvaluationRecord, Metric, NewRun, Provenance, RunKind, RunMetrics, RunStatus, Store,
};
use slamopt::tui::history::{execute, render_history, HistoryEffect, HistoryMsg, HistoryState};
use slamopt::tui::keymap::TextKey;

fn evaluation(metric: Metric, rmse: f64) -> EvaluationRecord {
    EvaluationRecord {
        metric,
        relation: "trans_part".into(),
        alignment: "with SE(3) Umeyama alignment".into(),
        matched: 700,
        max_matches: 723,
        rmse,
        mean: rmse * 0.9,
        median: rmse * 0.85,
        std: rmse * 0.3,
        min: 0.0,
        max: rmse * 3.0,
        sse: rmse * rmse * 700.0,
        scale: Some(1.0),
        alignment_matrix: None,
        t_max_diff: 0.01,
        t_offset: 0.0,
        delta: None,
        delta_unit: None,
        pairs: None,
        ref_path_length: 1.5,
        est_path_length: 1.5,
        reference_path: None,
    }
}

fn millis(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

fn main() -> anyhow::Result<()> {
    let runs: usize = match std::env::args().nth(1) {
        Some(text) => text
            .parse()
            .map_err(|e| anyhow::anyhow!("RUNS must be a count, got '{text}': {e}"))?,
        None => 10_000,
    };
    let dir =
        std::env::temp_dir().join(format!("slamopt-tui-history-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let db = dir.join("history.db");
    let methods = [
        Method::LevenbergMarquardt,
        Method::GaussNewton,
        Method::Dogleg,
        Method::SubspaceDogleg,
    ];
    let datasets = ["fr1_rpy", "fr1_xyz", "desk", "loop-room", "MH_01_easy"];
    let start = Instant::now();
    {
        let mut store = Store::open(&db)?;
        for i in 0..runs {
            let id = store.insert_run(&NewRun {
                name: format!("bench-{i}"),
                kind: RunKind::Slam,
                status: if i % 50 == 0 {
                    RunStatus::Failed
                } else {
                    RunStatus::Done
                },
                experiment_id: None,
                config_id: None,
                out_dir: Some(format!("/runs/{i}")),
                provenance: Provenance {
                    dataset_path: Some(format!("/data/{}", datasets[i % datasets.len()])),
                    sensor: Some(if i % 3 == 0 { "mono" } else { "rgbd" }.into()),
                    config_hash: Some(format!("{:016x}", i % 97)),
                    ..Provenance::default()
                },
            })?;
            let mut tasks = TaskConfigs::default();
            tasks.pose.method = methods[i % 4];
            tasks.local_ba.method = methods[(i / 4) % 4];
            tasks.global_ba.schedule = if i % 7 == 0 {
                Schedule::Ceres
            } else {
                Schedule::G2o
            };
            store.set_task_configs(id, &tasks)?;
            let wobble = ((i * 7919) % 1000) as f64 / 1000.0;
            store.set_run_metrics(
                id,
                &RunMetrics {
                    frames: Some(723),
                    keyframes: Some(40 + i % 30),
                    map_points: Some(3000 + i % 1000),
                    loops: Some(i % 2),
                    tracking_ms_mean: Some(10.0 + 5.0 * wobble),
                    tracking_ms_median: Some(9.0 + 5.0 * wobble),
                    ..RunMetrics::default()
                },
            )?;
            store.insert_evaluation(id, &evaluation(Metric::Ape, 0.01 + 0.03 * wobble))?;
            store.insert_evaluation(id, &evaluation(Metric::Rpe, 0.005 + 0.01 * wobble))?;
            if i % 10 == 0 {
                store.add_tag(id, "baseline")?;
            }
            if i % 25 == 0 {
                store.add_note(id, "checked by hand")?;
            }
        }
    }
    let generate_ms = millis(start);

    let start = Instant::now();
    let loaded = execute(HistoryEffect::LoadRuns, &db);
    let load_ms = millis(start);
    let HistoryMsg::Loaded(Ok(rows)) = &loaded else {
        anyhow::bail!("loading failed: {loaded:?}");
    };
    let row_count = rows.len();

    let start = Instant::now();
    let mut state = HistoryState::default();
    state.update(loaded);
    let mut terminal = Terminal::new(TestBackend::new(120, 40))?;
    terminal.draw(|frame| render_history(&state, frame, frame.area()))?;
    let first_paint_ms = millis(start);

    state.update(HistoryMsg::StartFilter);
    let expression = "ape<0.02 and local_ba=dl";
    for c in expression.chars().take(expression.chars().count() - 1) {
        state.update(HistoryMsg::Text(TextKey::Char(c)));
    }
    let start = Instant::now();
    state.update(HistoryMsg::Text(TextKey::Char('l')));
    let filter_ms = millis(start);
    let filtered = state.visible.len();
    let start = Instant::now();
    terminal.draw(|frame| render_history(&state, frame, frame.area()))?;
    let filtered_paint_ms = millis(start);
    state.update(HistoryMsg::Text(TextKey::Submit));

    state.update(HistoryMsg::Back);
    state.update(HistoryMsg::StartFilter);
    for c in "checked".chars().take(6) {
        state.update(HistoryMsg::Text(TextKey::Char(c)));
    }
    let start = Instant::now();
    state.update(HistoryMsg::Text(TextKey::Char('d')));
    let free_text_ms = millis(start);
    let free_text_rows = state.visible.len();
    state.update(HistoryMsg::Text(TextKey::Cancel));

    let start = Instant::now();
    state.update(HistoryMsg::CycleSort);
    let sort_ms = millis(start);

    println!("runs generated          {row_count} in {generate_ms:.0} ms");
    println!("load (open + summaries) {load_ms:.1} ms");
    println!("first paint 120x40      {first_paint_ms:.1} ms");
    println!("filter `{expression}`  {filter_ms:.2} ms ({filtered} rows)");
    println!("paint after filter      {filtered_paint_ms:.2} ms");
    println!("free text `checked`     {free_text_ms:.2} ms ({free_text_rows} rows)");
    println!("sort by dataset         {sort_ms:.2} ms");
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
