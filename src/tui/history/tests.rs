//! Tests of the History / Compare state: `update` for every message, `execute` against a
//! temporary database, and insta snapshots of every screen at 80×24 and 120×40 (fixture rows
//! with fixed ids and dates, so nothing needs masking).

use super::*;
use crate::problems::TaskConfigs;
use crate::solver::Method;
use crate::store::{NewRun, Provenance, RunKind, RunMetrics, RunStatus};
use crate::tui::compare::{group_statistics, ApeSeries, CompareRun};
use ratatui::backend::TestBackend;
use ratatui::Terminal;
use std::collections::BTreeMap;

/// 2026-01-15 10:00:00 UTC.
const FIXED_DATE: f64 = 1_768_471_200.0;

fn row(id: i64, dataset: &str, methods: [&str; 6], ape: Option<f64>, tracking: f64) -> HistoryRow {
    let names = methods.map(|code| match code.trim_end_matches(['c', '*']) {
        "GN" => "gauss-newton".to_string(),
        "LM" => "levenberg-marquardt".to_string(),
        "DL" => "dogleg".to_string(),
        "SDL" => "subspace-dogleg".to_string(),
        _ => String::new(),
    });
    HistoryRow {
        id,
        name: format!("run-{id}"),
        dataset: dataset.to_string(),
        dataset_path: format!("/data/{dataset}"),
        sensor: "rgbd".into(),
        status: if ape.is_some() { "done" } else { "failed" }.into(),
        methods: methods.map(str::to_string),
        method_names: names,
        task_totals: [TaskCallTotal {
            calls: 3,
            wall_time_s: 0.001 * id as f64,
        }; 6],
        tracking_mean: Some(tracking),
        tracking_median: Some(tracking - 0.5),
        ape,
        rpe: ape.map(|a| a / 2.0),
        frames: Some(100.0),
        keyframes: Some(10.0 + id as f64),
        map_points: Some(1000.0 + id as f64),
        loops: Some(0.0),
        created_at: FIXED_DATE + 60.0 * id as f64,
        tags: if id % 2 == 0 {
            vec!["baseline".into()]
        } else {
            vec![]
        },
        notes: if id == 3 {
            vec!["slow machine".into()]
        } else {
            vec![]
        },
        out_dir: Some(format!("/runs/{id}")),
        error: None,
        config_hash: Some(if id % 2 == 0 { "aaaa1111" } else { "bbbb2222" }.into()),
    }
}

fn fixture_rows() -> Vec<HistoryRow> {
    vec![
        row(
            5,
            "fr1_rpy",
            ["LM", "DL", "LM", "LM", "LM", "-"],
            Some(0.0279),
            13.0,
        ),
        row(
            4,
            "fr1_rpy",
            ["LM", "LM", "LM", "LM", "LM", "-"],
            Some(0.0312),
            12.5,
        ),
        row(
            3,
            "desk",
            ["GN", "LMc", "LM", "DL", "LM", "-"],
            Some(0.0150),
            9.1,
        ),
        row(
            2,
            "loop-room",
            ["LM", "SDL", "LM*", "LM", "GN", "-"],
            Some(0.0421),
            10.4,
        ),
        row(1, "desk", ["LM", "LM", "LM", "LM", "LM", "-"], None, 8.7),
    ]
}

fn loaded_state() -> HistoryState {
    let mut state = HistoryState::default();
    state.update(HistoryMsg::Refresh);
    state.update(HistoryMsg::Loaded(Ok(fixture_rows())));
    state
}

fn ids_shown(state: &HistoryState) -> Vec<i64> {
    state.visible.iter().map(|&i| state.rows[i].id).collect()
}

fn type_text(state: &mut HistoryState, text: &str) -> Vec<HistoryEffect> {
    let mut effects = Vec::new();
    for c in text.chars() {
        effects.extend(state.update(HistoryMsg::Text(TextKey::Char(c))));
    }
    effects
}

#[test]
fn method_codes_mark_schedule_backend_and_unused_tasks() {
    let mut config = TaskSolverConfig::default();
    let called = TaskCallTotal {
        calls: 2,
        wall_time_s: 0.1,
    };
    assert_eq!(method_code(Some(&config), called, true), "LM");
    config.method = Method::SubspaceDogleg;
    config.schedule = Schedule::Ceres;
    assert_eq!(method_code(Some(&config), called, true), "SDLc");
    config.backend = Backend::Ceres;
    assert_eq!(method_code(Some(&config), called, true), "SDL*");
    config = TaskSolverConfig {
        method: Method::GaussNewton,
        ..TaskSolverConfig::default()
    };
    assert_eq!(
        method_code(Some(&config), TaskCallTotal::default(), false),
        "GN",
        "running: configured"
    );
    assert_eq!(
        method_code(Some(&config), TaskCallTotal::default(), true),
        "-",
        "never called"
    );
    assert_eq!(method_code(None, called, true), "-", "no configuration");
}

#[test]
fn refresh_asks_for_runs_and_loaded_shows_newest_first() {
    let mut state = HistoryState::default();
    assert_eq!(
        state.update(HistoryMsg::Refresh),
        vec![HistoryEffect::LoadRuns]
    );
    assert!(state.loading);
    let effects = state.update(HistoryMsg::Loaded(Ok(fixture_rows())));
    assert!(!state.loading && state.loaded);
    assert_eq!(ids_shown(&state), vec![5, 4, 3, 2, 1]);
    assert_eq!(
        effects,
        vec![HistoryEffect::LoadSeries(vec![5, 4, 3, 2, 1])]
    );
    // Already requested: no second request.
    assert!(state.update(HistoryMsg::Down).is_empty());
}

#[test]
fn load_error_goes_to_the_status_line() {
    let mut state = HistoryState::default();
    state.update(HistoryMsg::Refresh);
    assert!(state
        .update(HistoryMsg::Loaded(Err("database x: locked".into())))
        .is_empty());
    assert!(!state.loading);
    assert_eq!(
        state.status_line().as_deref(),
        Some("history: database x: locked")
    );
}

#[test]
fn cursor_moves_stay_in_range() {
    let mut state = loaded_state();
    state.viewport_rows.set(4);
    state.update(HistoryMsg::Up);
    assert_eq!(state.cursor, 0);
    state.update(HistoryMsg::Down);
    state.update(HistoryMsg::Down);
    assert_eq!(state.cursor, 2);
    state.update(HistoryMsg::HalfPageDown);
    assert_eq!(state.cursor, 4);
    state.update(HistoryMsg::HalfPageDown);
    assert_eq!(state.cursor, 4, "clamped at the last row");
    state.update(HistoryMsg::HalfPageUp);
    assert_eq!(state.cursor, 2);
    state.update(HistoryMsg::Top);
    assert_eq!(state.cursor, 0);
    state.update(HistoryMsg::Bottom);
    assert_eq!(state.cursor, 4);
    assert_eq!(state.current().map(|r| r.id), Some(1));
}

#[test]
fn sort_cycles_columns_and_reverses() {
    let mut state = loaded_state();
    state.update(HistoryMsg::CycleSort);
    assert_eq!(state.sort, SortColumn::Dataset);
    assert_eq!(ids_shown(&state), vec![1, 3, 4, 5, 2], "dataset, then id");
    state.update(HistoryMsg::ReverseSort);
    assert_eq!(ids_shown(&state), vec![2, 5, 4, 3, 1]);
    for _ in 0..5 {
        state.update(HistoryMsg::CycleSort);
    }
    assert_eq!(state.sort, SortColumn::Ape);
    assert_eq!(
        ids_shown(&state),
        vec![3, 5, 4, 2, 1],
        "ascending, missing last"
    );
    for _ in 0..3 {
        state.update(HistoryMsg::CycleSort);
    }
    assert_eq!(state.sort, SortColumn::Id, "cycle wraps");
    assert_eq!(ids_shown(&state), vec![1, 2, 3, 4, 5]);
}

#[test]
fn reverse_before_any_sort_flips_the_default_newest_first() {
    let mut state = loaded_state();
    state.update(HistoryMsg::ReverseSort);
    assert_eq!(ids_shown(&state), vec![1, 2, 3, 4, 5]);
}

#[test]
fn filter_applies_while_typing_and_reports_errors_with_columns() {
    let mut state = loaded_state();
    assert!(!state.text_input_active());
    state.update(HistoryMsg::StartFilter);
    assert!(state.text_input_active());
    type_text(&mut state, "ape<0.03");
    assert_eq!(ids_shown(&state), vec![5, 3]);
    type_text(&mut state, " and local_ba=dl");
    assert_eq!(ids_shown(&state), vec![5]);
    type_text(&mut state, " and bogus>1");
    let error = state.filter_error.clone().expect("error shown");
    assert_eq!(error.column, 30);
    assert!(
        ids_shown(&state).is_empty(),
        "the last valid prefix (free text `bogus`) stays applied"
    );
    state.update(HistoryMsg::Text(TextKey::Submit));
    assert!(
        state.text_input_active(),
        "an invalid filter is not accepted"
    );
    for _ in 0.." and bogus>1".len() {
        state.update(HistoryMsg::Text(TextKey::Backspace));
    }
    state.update(HistoryMsg::Text(TextKey::Submit));
    assert!(!state.text_input_active());
    assert_eq!(state.filter_text, "ape<0.03 and local_ba=dl");
    // Esc outside text entry clears the filter.
    state.update(HistoryMsg::Back);
    assert_eq!(ids_shown(&state).len(), 5);
}

#[test]
fn cancelled_filter_edit_restores_the_previous_filter() {
    let mut state = loaded_state();
    state.update(HistoryMsg::StartFilter);
    type_text(&mut state, "baseline");
    state.update(HistoryMsg::Text(TextKey::Submit));
    assert_eq!(ids_shown(&state), vec![4, 2]);
    state.update(HistoryMsg::StartFilter);
    type_text(&mut state, " or desk");
    assert_eq!(ids_shown(&state), vec![4, 3, 2, 1]);
    state.update(HistoryMsg::Text(TextKey::Cancel));
    assert!(!state.text_input_active());
    assert_eq!(state.filter_text, "baseline");
    assert_eq!(ids_shown(&state), vec![4, 2]);
}

#[test]
fn marks_toggle_in_order_and_clear() {
    let mut state = loaded_state();
    state.update(HistoryMsg::ToggleMark); // marks 5, cursor to 4
    state.update(HistoryMsg::Down); // cursor to 3
    state.update(HistoryMsg::ToggleMark); // marks 3
    assert_eq!(state.marked(), vec![5, 3]);
    state.update(HistoryMsg::Top);
    state.update(HistoryMsg::ToggleMark);
    assert_eq!(state.marked(), vec![3], "toggled off");
    state.update(HistoryMsg::ClearMarks);
    assert!(state.marked().is_empty());
}

#[test]
fn tag_goes_to_marked_runs_or_the_current_one() {
    let mut state = loaded_state();
    state.update(HistoryMsg::StartTag);
    assert!(state.text_input_active());
    type_text(&mut state, "good");
    assert_eq!(
        state.update(HistoryMsg::Text(TextKey::Submit)),
        vec![HistoryEffect::AddTag {
            run_ids: vec![5],
            tag: "good".into()
        }]
    );
    assert!(!state.text_input_active());
    state.update(HistoryMsg::ToggleMark);
    state.update(HistoryMsg::ToggleMark);
    state.update(HistoryMsg::StartTag);
    type_text(&mut state, " pair ");
    assert_eq!(
        state.update(HistoryMsg::Text(TextKey::Submit)),
        vec![HistoryEffect::AddTag {
            run_ids: vec![5, 4],
            tag: "pair".into()
        }]
    );
    state.update(HistoryMsg::StartTag);
    assert!(
        state.update(HistoryMsg::Text(TextKey::Submit)).is_empty(),
        "empty tag"
    );
    assert!(state.status_line().is_some());
    state.update(HistoryMsg::StartTag);
    type_text(&mut state, "x");
    assert!(state.update(HistoryMsg::Text(TextKey::Cancel)).is_empty());
    assert!(!state.text_input_active());
}

#[test]
fn note_goes_to_the_current_run() {
    let mut state = loaded_state();
    state.update(HistoryMsg::Down);
    state.update(HistoryMsg::StartNote);
    type_text(&mut state, "rerun on a quiet machine");
    assert_eq!(
        state.update(HistoryMsg::Text(TextKey::Submit)),
        vec![HistoryEffect::AddNote {
            run_id: 4,
            text: "rerun on a quiet machine".into()
        }]
    );
    let mut empty = HistoryState::default();
    empty.update(HistoryMsg::StartNote);
    assert!(!empty.text_input_active(), "no run: no note entry");
    empty.update(HistoryMsg::StartTag);
    assert!(!empty.text_input_active(), "no run: no tag entry");
}

#[test]
fn saved_reloads_and_reports() {
    let mut state = loaded_state();
    assert_eq!(
        state.update(HistoryMsg::Saved(Ok("tagged 1 run(s) 'x'".into()))),
        vec![HistoryEffect::LoadRuns]
    );
    assert_eq!(state.status_line().as_deref(), Some("tagged 1 run(s) 'x'"));
    assert!(state
        .update(HistoryMsg::Saved(Err("no run 9".into())))
        .is_empty());
    assert_eq!(state.status_line().as_deref(), Some("no run 9"));
}

#[test]
fn detail_opens_and_back_closes_it() {
    let mut state = loaded_state();
    state.update(HistoryMsg::ToggleDetail);
    assert!(state.detail_open);
    state.update(HistoryMsg::Back);
    assert!(!state.detail_open);
    state.update(HistoryMsg::ToggleDetail);
    state.update(HistoryMsg::ToggleDetail);
    assert!(!state.detail_open);
    let mut empty = HistoryState::default();
    empty.update(HistoryMsg::ToggleDetail);
    assert!(!empty.detail_open, "nothing to show");
}

#[test]
fn series_arrive_in_the_cache_and_errors_are_reported() {
    let mut state = loaded_state();
    let series = RunSeries {
        tracking_ms: vec![1.0, 2.0],
        ape: vec![0.1],
    };
    assert!(state
        .update(HistoryMsg::SeriesLoaded(Ok(vec![(5, series.clone())])))
        .is_empty());
    assert_eq!(state.series.get(&5), Some(&series));
    state.update(HistoryMsg::SeriesLoaded(Err("locked".into())));
    assert_eq!(state.status_line().as_deref(), Some("sparklines: locked"));
}

#[test]
fn series_of_rows_scrolled_into_view_are_requested_once() {
    let rows: Vec<HistoryRow> = (1..=60)
        .rev()
        .map(|id| row(id, "desk", ["LM"; 6], Some(0.01), 5.0))
        .collect();
    let mut state = HistoryState::default();
    state.viewport_rows.set(10);
    let first = state.update(HistoryMsg::Loaded(Ok(rows)));
    let HistoryEffect::LoadSeries(first_ids) = &first[0] else {
        panic!("expected LoadSeries, got {first:?}");
    };
    assert_eq!(first_ids.len(), 40, "window of 2 × max(viewport, 20) rows");
    assert_eq!(first_ids[0], 60);
    let effects = state.update(HistoryMsg::Bottom);
    let HistoryEffect::LoadSeries(more) = &effects[0] else {
        panic!("expected LoadSeries, got {effects:?}");
    };
    assert!(more.contains(&1) && !more.contains(&60), "{more:?}");
    assert!(state.update(HistoryMsg::Up).is_empty(), "already requested");
}

fn compare_fixture() -> CompareData {
    let circle = |radius: f64, phase: f64| -> Vec<[f64; 3]> {
        (0..40)
            .map(|i| {
                let angle = f64::from(i) / 39.0 * std::f64::consts::TAU + phase;
                [
                    radius * angle.cos(),
                    radius * angle.sin(),
                    0.1 * angle.sin(),
                ]
            })
            .collect()
    };
    let rows = fixture_rows();
    let runs: Vec<CompareRun> = rows[..4]
        .iter()
        .enumerate()
        .map(|(index, row)| {
            let mut config = BTreeMap::new();
            config.insert("dataset".into(), row.dataset.clone());
            config.insert("sensor".into(), "rgbd".into());
            config.insert("seed".into(), "0".into());
            config.insert("tasks.local_ba.method".into(), row.method_names[1].clone());
            let mut quantities = BTreeMap::new();
            quantities.insert("ape_rmse_m".into(), row.ape.unwrap_or(0.0));
            quantities.insert("tracking_ms_mean".into(), row.tracking_mean.unwrap_or(0.0));
            let errors: Vec<f64> = (0..40)
                .map(|i| 0.01 + 0.001 * f64::from(i % 7) * (index + 1) as f64)
                .collect();
            CompareRun {
                row: row.clone(),
                config,
                quantities,
                task_time_ms: [10.0, 40.0 + 5.0 * index as f64, 0.0, 2.0, 8.0, 0.0],
                positions: circle(1.0, 0.0),
                ape: Some(ApeSeries {
                    times: (0..40).map(|i| f64::from(i) * 0.5).collect(),
                    errors,
                    aligned_positions: circle(1.0 + 0.05 * index as f64, 0.02),
                    ground_truth: circle(1.0, 0.0),
                }),
                ape_note: None,
            }
        })
        .collect();
    let hashes: Vec<Option<String>> = runs.iter().map(|r| r.row.config_hash.clone()).collect();
    let statistics = group_statistics(&runs, &hashes);
    CompareData { runs, statistics }
}

#[test]
fn open_compare_loads_marked_rows_in_mark_order() {
    let mut state = loaded_state();
    assert!(
        state.update(HistoryMsg::OpenCompare).is_empty(),
        "nothing marked"
    );
    assert!(state.compare.data.is_none());
    state.update(HistoryMsg::Down);
    state.update(HistoryMsg::ToggleMark); // 4
    state.update(HistoryMsg::Top);
    state.update(HistoryMsg::ToggleMark); // 5
    let effects = state.update(HistoryMsg::OpenCompare);
    let [HistoryEffect::LoadCompare(rows)] = effects.as_slice() else {
        panic!("expected LoadCompare, got {effects:?}");
    };
    assert_eq!(rows.iter().map(|r| r.id).collect::<Vec<_>>(), vec![4, 5]);
    assert!(state.compare.loading);
    state.update(HistoryMsg::CompareLoaded(Ok(compare_fixture())));
    assert!(!state.compare.loading && state.compare.data.is_some());
    state.update(HistoryMsg::OpenCompare);
    state.update(HistoryMsg::CompareLoaded(Err("no run 4".into())));
    assert!(!state.compare.loading);
    assert_eq!(state.status_line().as_deref(), Some("compare: no run 4"));
}

#[test]
fn compare_toggles_plane_scroll_and_export() {
    let mut state = loaded_state();
    state.update(HistoryMsg::Export(ExportFormat::Csv));
    assert!(state
        .status_line()
        .is_some_and(|s| s.starts_with("nothing to export")));
    state.update(HistoryMsg::CompareLoaded(Ok(compare_fixture())));
    state.update(HistoryMsg::ToggleDiff);
    assert!(state.compare.show_all);
    state.update(HistoryMsg::ToggleDiff);
    assert!(!state.compare.show_all);
    state.update(HistoryMsg::CyclePlane);
    assert_eq!(state.compare.plane, PlotPlane::Xz);
    state.update(HistoryMsg::CompareScrollDown);
    state.update(HistoryMsg::CompareScrollDown);
    assert_eq!(state.compare.scroll, 2);
    state.update(HistoryMsg::CompareScrollUp);
    assert_eq!(state.compare.scroll, 1);
    let effects = state.update(HistoryMsg::Export(ExportFormat::Markdown));
    let [HistoryEffect::WriteExport {
        file_name,
        contents,
    }] = effects.as_slice()
    else {
        panic!("expected WriteExport, got {effects:?}");
    };
    assert_eq!(file_name, "compare-5-4-3-2.md");
    assert!(contents
        .starts_with("| quantity | run 5 | run 4 | run 3 | run 2 |\n|---|---|---|---|---|\n"));
    assert!(contents.contains("| APE rmse (m) | 0.0279 | 0.0312 | 0.0150 | 0.0421 |"));
    assert!(
        contents.contains("tasks.local_ba.method"),
        "differing field shown"
    );
    assert!(!contents.contains("| seed |"), "equal field hidden");
    assert!(contents.contains("| config bbbb2222 | config aaaa1111 | ape_rmse_m |"));
    let effects = state.update(HistoryMsg::Export(ExportFormat::Csv));
    let [HistoryEffect::WriteExport {
        file_name,
        contents,
    }] = effects.as_slice()
    else {
        panic!("expected WriteExport, got {effects:?}");
    };
    assert_eq!(file_name, "compare-5-4-3-2.csv");
    assert!(contents.starts_with("quantity,run 5,run 4,run 3,run 2\n"));
    state.update(HistoryMsg::Exported(Ok(PathBuf::from(
        "/db/compare-5-4-3-2.csv",
    ))));
    assert_eq!(
        state.status_line().as_deref(),
        Some("exported /db/compare-5-4-3-2.csv")
    );
    state.update(HistoryMsg::Exported(Err("read-only".into())));
    assert_eq!(
        state.status_line().as_deref(),
        Some("export failed: read-only")
    );
}

#[test]
fn statistics_appear_only_with_repeats() {
    let data = compare_fixture();
    assert!(!data.statistics.is_empty());
    let ape = data
        .statistics
        .iter()
        .find(|s| s.quantity == "ape_rmse_m")
        .expect("APE compared");
    // Group A is the configuration of the first run (5 and 3), group B runs 4 and 2.
    assert_eq!(ape.group_a, "config bbbb2222");
    assert!((ape.comparison.a.mean - (0.0279 + 0.0150) / 2.0).abs() < 1e-12);
    assert!((ape.comparison.b.mean - (0.0312 + 0.0421) / 2.0).abs() < 1e-12);
    let single: Vec<CompareRun> = data.runs[..2].to_vec();
    let hashes: Vec<Option<String>> = single.iter().map(|r| r.row.config_hash.clone()).collect();
    assert!(
        group_statistics(&single, &hashes).is_empty(),
        "one run per config: no statistics"
    );
}

#[test]
fn keymaps_parse_and_do_not_clash() {
    for bindings in [
        HistoryState::table_bindings(),
        HistoryState::compare_bindings(),
    ] {
        let mut seen = std::collections::HashSet::new();
        for binding in bindings {
            for spec in binding.keys {
                let chords = crate::tui::keymap::parse_keys(spec).expect("spec parses");
                assert!(seen.insert(chords), "duplicate key {spec}");
            }
        }
    }
}

fn temp_db(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("slamopt-tui-history-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join("history.db")
}

#[test]
fn execute_reads_and_writes_the_database() {
    let db = temp_db("execute");
    let run_id = {
        let mut store = Store::open(&db).expect("create db");
        let id = store
            .insert_run(&NewRun {
                name: "fixture".into(),
                kind: RunKind::Slam,
                status: RunStatus::Done,
                experiment_id: None,
                config_id: None,
                out_dir: None,
                provenance: Provenance {
                    dataset_path: Some("/data/desk".into()),
                    sensor: Some("mono".into()),
                    ..Provenance::default()
                },
            })
            .expect("insert");
        let mut tasks = TaskConfigs::default();
        tasks.local_ba.method = Method::Dogleg;
        store.set_task_configs(id, &tasks).expect("tasks");
        store
            .set_run_metrics(
                id,
                &RunMetrics {
                    tracking_ms_mean: Some(4.0),
                    ..RunMetrics::default()
                },
            )
            .expect("metrics");
        id
    };
    let HistoryMsg::Loaded(Ok(rows)) = execute(HistoryEffect::LoadRuns, &db) else {
        panic!("load failed");
    };
    assert_eq!(rows.len(), 1);
    assert_eq!(
        rows[0].method_codes(),
        "-/-/-/-/-/-",
        "done run without calls"
    );
    assert_eq!(rows[0].method_names[1], "dogleg");
    assert_eq!(rows[0].tracking_mean, Some(4.0));
    assert_eq!(
        execute(
            HistoryEffect::AddTag {
                run_ids: vec![run_id],
                tag: "keep".into()
            },
            &db
        ),
        HistoryMsg::Saved(Ok("tagged 1 run(s) 'keep'".into()))
    );
    assert!(matches!(
        execute(
            HistoryEffect::AddNote {
                run_id,
                text: "looks right".into()
            },
            &db
        ),
        HistoryMsg::Saved(Ok(_))
    ));
    assert!(matches!(
        execute(
            HistoryEffect::AddNote {
                run_id: 999,
                text: "x".into()
            },
            &db
        ),
        HistoryMsg::Saved(Err(_))
    ));
    let HistoryMsg::Loaded(Ok(rows)) = execute(HistoryEffect::LoadRuns, &db) else {
        panic!("reload failed");
    };
    assert_eq!(rows[0].tags, vec!["keep".to_string()]);
    assert_eq!(rows[0].notes, vec!["looks right".to_string()]);
    let HistoryMsg::SeriesLoaded(Ok(series)) =
        execute(HistoryEffect::LoadSeries(vec![run_id]), &db)
    else {
        panic!("series failed");
    };
    assert_eq!(series, vec![(run_id, RunSeries::default())]);
    let HistoryMsg::CompareLoaded(Ok(data)) =
        execute(HistoryEffect::LoadCompare(rows.clone()), &db)
    else {
        panic!("compare failed");
    };
    assert_eq!(data.runs.len(), 1);
    assert_eq!(
        data.runs[0]
            .config
            .get("tasks.local_ba.method")
            .map(String::as_str),
        Some("dogleg")
    );
    assert_eq!(
        data.runs[0].ape_note.as_deref(),
        Some("no camera trajectory stored")
    );
    let HistoryMsg::Exported(Ok(path)) = execute(
        HistoryEffect::WriteExport {
            file_name: "compare-1.csv".into(),
            contents: "a,b\n".into(),
        },
        &db,
    ) else {
        panic!("export failed");
    };
    assert_eq!(path, db.with_file_name("compare-1.csv"));
    assert_eq!(std::fs::read_to_string(&path).expect("written"), "a,b\n");
    let missing = db.with_file_name("missing.db");
    assert!(matches!(
        execute(HistoryEffect::LoadRuns, &missing),
        HistoryMsg::Loaded(Err(_))
    ));
    if let Some(dir) = db.parent() {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn render(width: u16, height: u16, draw: impl Fn(&mut Frame)) -> String {
    let mut terminal = Terminal::new(TestBackend::new(width, height)).expect("test backend");
    terminal.draw(|frame| draw(frame)).expect("draw");
    let buffer = terminal.backend().buffer();
    let mut out = String::new();
    for y in 0..height {
        let line: String = (0..width)
            .map(|x| buffer[(x, y)].symbol().to_string())
            .collect();
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

fn with_series(mut state: HistoryState) -> HistoryState {
    for (index, id) in [5, 4, 3, 2].into_iter().enumerate() {
        state.series.insert(
            id,
            RunSeries {
                tracking_ms: (0..30)
                    .map(|i| f64::from((i * (index as i32 + 2)) % 9))
                    .collect(),
                ape: (0..30).map(|i| f64::from(i) * 0.001).collect(),
            },
        );
    }
    state
}

fn snapshot_history(name: &str, state: &HistoryState) {
    for (width, height) in [(80, 24), (120, 40)] {
        let text = render(width, height, |frame| {
            render_history(state, frame, frame.area())
        });
        insta::assert_snapshot!(format!("{name}_{width}x{height}"), text);
    }
}

#[test]
fn snapshot_history_with_data() {
    let mut state = with_series(loaded_state());
    state.update(HistoryMsg::Down);
    state.update(HistoryMsg::ToggleMark);
    snapshot_history("history_data", &state);
}

#[test]
fn snapshot_history_detail() {
    let mut state = with_series(loaded_state());
    state.update(HistoryMsg::Down);
    state.update(HistoryMsg::Down);
    state.update(HistoryMsg::ToggleDetail);
    snapshot_history("history_detail", &state);
}

#[test]
fn snapshot_history_empty() {
    let mut state = HistoryState::default();
    state.update(HistoryMsg::Loaded(Ok(Vec::new())));
    snapshot_history("history_empty", &state);
}

#[test]
fn snapshot_history_filter_input() {
    let mut state = with_series(loaded_state());
    state.update(HistoryMsg::StartFilter);
    type_text(&mut state, "ape<0.03 and local_ba in (dl, lm)");
    snapshot_history("history_filter_input", &state);
}

#[test]
fn snapshot_history_filter_error() {
    let mut state = with_series(loaded_state());
    state.update(HistoryMsg::StartFilter);
    type_text(&mut state, "ape<0.03 and speed>2");
    snapshot_history("history_filter_error", &state);
}

#[test]
fn snapshot_compare() {
    let mut state = loaded_state();
    state.update(HistoryMsg::CompareLoaded(Ok(compare_fixture())));
    for (width, height) in [(80, 24), (120, 40)] {
        let text = render(width, height, |frame| {
            render_compare(&state, frame, frame.area())
        });
        insta::assert_snapshot!(format!("compare_{width}x{height}"), text);
    }
    state.update(HistoryMsg::ToggleDiff);
    state.update(HistoryMsg::CyclePlane);
    let text = render(120, 40, |frame| render_compare(&state, frame, frame.area()));
    insta::assert_snapshot!("compare_all_fields_xz_120x40", text);
}

#[test]
fn snapshot_compare_empty() {
    let state = loaded_state();
    let text = render(80, 24, |frame| render_compare(&state, frame, frame.area()));
    insta::assert_snapshot!("compare_empty_80x24", text);
}
