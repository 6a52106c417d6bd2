//! The Compare tab's data and drawing: the marked runs' configuration diff (only differing
//! fields unless `D`), metrics side by side with the best value highlighted, statistics of
//! repeated configurations (bootstrap CI and Wilcoxon p from [`crate::experiment::stats`],
//! the same numbers as `slamopt compare`), the trajectory overlay against ground truth, the
//! APE-over-time chart, the per-task time bars, and the CSV / Markdown export.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Bar, BarChart, BarGroup, Block, Borders, Chart, Dataset, GraphType, Paragraph, Row, Table,
};
use ratatui::Frame;

use super::history::HistoryRow;
use super::plot::{PlotPlane, PlotSeries, TrajectoryPlot};
use crate::eval::{self, Alignment, EvalOptions, Pose, Trajectory, TrajectoryFormat};
use crate::experiment::report::compared_quantities;
use crate::experiment::stats::{compare_samples, format_p, SampleComparison};
use crate::problems::TaskKind;
use crate::store::{Metric, Store, StoreError, TrajectoryKind};

/// Colours of the compared runs, in mark order (16-colour palette only).
pub const RUN_COLORS: [Color; 6] = [
    Color::Cyan,
    Color::Yellow,
    Color::Magenta,
    Color::Green,
    Color::Blue,
    Color::Red,
];

/// Colour of the ground truth.
pub const GROUND_TRUTH_COLOR: Color = Color::Gray;

/// The colour of the `index`-th compared run.
pub fn run_color(index: usize) -> Color {
    RUN_COLORS[index % RUN_COLORS.len()]
}

/// Errors and positions of one run against its ground truth.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ApeSeries {
    /// Seconds since the first matched pose, per error.
    pub times: Vec<f64>,
    /// APE (m) per matched pose.
    pub errors: Vec<f64>,
    /// The estimate's positions after the evaluation's alignment (ground-truth frame).
    pub aligned_positions: Vec<[f64; 3]>,
    /// The ground-truth positions.
    pub ground_truth: Vec<[f64; 3]>,
}

/// Everything the Compare tab shows of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct CompareRun {
    /// The history row.
    pub row: HistoryRow,
    /// Flattened configuration: `tasks.local_ba.method` → `"dogleg"`.
    pub config: BTreeMap<String, String>,
    /// The compared quantities of `slamopt compare` (`ape_rmse_m`, `tracking_ms_mean`,
    /// `<task>_time_ms`).
    pub quantities: BTreeMap<String, f64>,
    /// Total wall time per task (ms), in [`TaskKind::ALL`] order.
    pub task_time_ms: [f64; 6],
    /// Estimated camera positions as stored (no alignment), when there is no ground truth.
    pub positions: Vec<[f64; 3]>,
    /// APE per pose and aligned positions, when the ground truth could be read.
    pub ape: Option<ApeSeries>,
    /// Why the APE series is missing, when it is.
    pub ape_note: Option<String>,
}

/// Statistics of one quantity between two groups of repeated runs.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupStatistic {
    /// Label of group A (`config 1a2b…` or `run 7`).
    pub group_a: String,
    /// Label of group B.
    pub group_b: String,
    /// The quantity (`ape_rmse_m`).
    pub quantity: String,
    /// The comparison (CI, Wilcoxon p, verdict).
    pub comparison: SampleComparison,
}

/// The loaded comparison of the marked runs.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct CompareData {
    /// The runs, in mark order.
    pub runs: Vec<CompareRun>,
    /// Group statistics when some configuration was repeated (empty otherwise).
    pub statistics: Vec<GroupStatistic>,
}

/// A metric row of the side-by-side table.
struct MetricRow {
    label: &'static str,
    value: fn(&CompareRun) -> Option<f64>,
    decimals: usize,
    lower_is_better: bool,
}

const METRIC_ROWS: &[MetricRow] = &[
    MetricRow {
        label: "APE rmse (m)",
        value: |run| run.row.ape,
        decimals: 4,
        lower_is_better: true,
    },
    MetricRow {
        label: "RPE rmse",
        value: |run| run.row.rpe,
        decimals: 4,
        lower_is_better: true,
    },
    MetricRow {
        label: "tracking mean (ms)",
        value: |run| run.row.tracking_mean,
        decimals: 2,
        lower_is_better: true,
    },
    MetricRow {
        label: "tracking median (ms)",
        value: |run| run.row.tracking_median,
        decimals: 2,
        lower_is_better: true,
    },
    MetricRow {
        label: "frames",
        value: |run| run.row.frames,
        decimals: 0,
        lower_is_better: false,
    },
    MetricRow {
        label: "keyframes",
        value: |run| run.row.keyframes,
        decimals: 0,
        lower_is_better: false,
    },
    MetricRow {
        label: "map points",
        value: |run| run.row.map_points,
        decimals: 0,
        lower_is_better: false,
    },
    MetricRow {
        label: "loops",
        value: |run| run.row.loops,
        decimals: 0,
        lower_is_better: false,
    },
];

/// Flattens a JSON value into `prefix.key` → text leaves.
pub fn flatten_json(prefix: &str, value: &serde_json::Value, out: &mut BTreeMap<String, String>) {
    match value {
        serde_json::Value::Object(map) => {
            for (key, child) in map {
                let path = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                flatten_json(&path, child, out);
            }
        }
        serde_json::Value::String(text) => {
            out.insert(prefix.to_string(), text.clone());
        }
        other => {
            out.insert(prefix.to_string(), other.to_string());
        }
    }
}

/// The configuration fields to show: every field when `show_all`, else only those whose
/// value differs between the runs (a field missing from a run counts as a value).
pub fn config_fields(runs: &[CompareRun], show_all: bool) -> Vec<String> {
    let names: BTreeSet<&String> = runs.iter().flat_map(|run| run.config.keys()).collect();
    names
        .into_iter()
        .filter(|name| {
            show_all || {
                let values: BTreeSet<Option<&String>> =
                    runs.iter().map(|run| run.config.get(*name)).collect();
                values.len() > 1
            }
        })
        .cloned()
        .collect()
}

/// The index of the best value of a row (lowest when lower is better), if two runs or more
/// have values and they are not all equal.
fn best_index(values: &[Option<f64>], lower_is_better: bool) -> Option<usize> {
    if !lower_is_better {
        return None;
    }
    let present: Vec<(usize, f64)> = values
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.filter(|x| x.is_finite()).map(|x| (i, x)))
        .collect();
    if present.len() < 2 || present.iter().all(|(_, v)| *v == present[0].1) {
        return None;
    }
    present
        .into_iter()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

fn format_value(value: Option<f64>, decimals: usize) -> String {
    value.map_or_else(|| "—".to_string(), |v| format!("{v:.decimals$}"))
}

fn run_label(run: &CompareRun) -> String {
    format!("run {}", run.row.id)
}

/// The comparison as a table of text: header, then metric rows, per-task time rows and the
/// differing configuration fields (all fields when `show_all`).
pub fn comparison_table(data: &CompareData, show_all: bool) -> Vec<Vec<String>> {
    let mut rows = Vec::new();
    let mut header = vec!["quantity".to_string()];
    header.extend(data.runs.iter().map(run_label));
    rows.push(header);
    for metric in METRIC_ROWS {
        let mut row = vec![metric.label.to_string()];
        row.extend(
            data.runs
                .iter()
                .map(|run| format_value((metric.value)(run), metric.decimals)),
        );
        rows.push(row);
    }
    for (index, task) in TaskKind::ALL.iter().enumerate() {
        let mut row = vec![format!("{} time (ms)", task.key())];
        row.extend(
            data.runs
                .iter()
                .map(|run| format!("{:.1}", run.task_time_ms[index])),
        );
        rows.push(row);
    }
    for field in config_fields(&data.runs, show_all) {
        let mut row = vec![field.clone()];
        row.extend(data.runs.iter().map(|run| {
            run.config
                .get(&field)
                .cloned()
                .unwrap_or_else(|| "—".to_string())
        }));
        rows.push(row);
    }
    rows
}

/// The comparison as CSV (RFC 4180 quoting), with the statistics appended as rows.
pub fn export_csv(data: &CompareData, show_all: bool) -> String {
    let mut out = String::new();
    for row in comparison_table(data, show_all) {
        out.push_str(&crate::experiment::report::csv_line(&row));
        out.push('\n');
    }
    if !data.statistics.is_empty() {
        out.push('\n');
        out.push_str("group_a,group_b,quantity,mean_a,mean_b,difference,ci_low,ci_high,p\n");
        for stat in &data.statistics {
            let c = &stat.comparison;
            let cells = vec![
                stat.group_a.clone(),
                stat.group_b.clone(),
                stat.quantity.clone(),
                c.a.mean.to_string(),
                c.b.mean.to_string(),
                c.difference.to_string(),
                c.ci.low.to_string(),
                c.ci.high.to_string(),
                c.wilcoxon
                    .map_or_else(String::new, |w| w.p_value.to_string()),
            ];
            out.push_str(&crate::experiment::report::csv_line(&cells));
            out.push('\n');
        }
    }
    out
}

fn markdown_cell(cell: &str) -> String {
    cell.replace('|', "\\|")
}

/// The comparison as a Markdown table (and a statistics table when there are repeats).
pub fn export_markdown(data: &CompareData, show_all: bool) -> String {
    let mut out = String::new();
    let table = comparison_table(data, show_all);
    for (index, row) in table.iter().enumerate() {
        let cells: Vec<String> = row.iter().map(|c| markdown_cell(c)).collect();
        out.push_str(&format!("| {} |\n", cells.join(" | ")));
        if index == 0 {
            out.push_str(&format!("|{}\n", "---|".repeat(row.len())));
        }
    }
    if !data.statistics.is_empty() {
        out.push_str(
            "\n| A | B | quantity | A mean ± std | B mean ± std | B − A | 95% CI | Wilcoxon p |\n",
        );
        out.push_str("|---|---|---|---|---|---|---|---|\n");
        for stat in &data.statistics {
            let c = &stat.comparison;
            out.push_str(&format!(
                "| {} | {} | {} | {:.6} ± {:.6} | {:.6} ± {:.6} | {:+.6} | [{:+.6}, {:+.6}] | {} |\n",
                markdown_cell(&stat.group_a),
                markdown_cell(&stat.group_b),
                stat.quantity,
                c.a.mean,
                c.a.std,
                c.b.mean,
                c.b.std,
                c.difference,
                c.ci.low,
                c.ci.high,
                c.wilcoxon
                    .map_or_else(|| "n/a (unpaired)".into(), |w| format_p(w.p_value)),
            ));
        }
    }
    out
}

/// Group statistics: runs grouped by configuration hash (a run without one is its own
/// group); when some group has two runs or more, the first group is compared with each other
/// group on every quantity all their runs have (seeded bootstrap, seed 0, as `slamopt compare`).
pub fn group_statistics(
    runs: &[CompareRun],
    config_hashes: &[Option<String>],
) -> Vec<GroupStatistic> {
    let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
    for (index, hash) in config_hashes.iter().enumerate() {
        let label = hash.as_ref().map_or_else(
            || format!("run {}", runs[index].row.id),
            |h| format!("config {}", &h[..h.len().min(8)]),
        );
        match groups.iter_mut().find(|(known, _)| *known == label) {
            Some((_, members)) => members.push(index),
            None => groups.push((label, vec![index])),
        }
    }
    if groups.len() < 2 || groups.iter().all(|(_, members)| members.len() < 2) {
        return Vec::new();
    }
    let mut out = Vec::new();
    let (label_a, members_a) = &groups[0];
    for (label_b, members_b) in &groups[1..] {
        let quantities: BTreeSet<&String> = members_a
            .iter()
            .chain(members_b)
            .flat_map(|&i| runs[i].quantities.keys())
            .collect();
        for quantity in quantities {
            let sample = |members: &[usize]| -> Option<Vec<f64>> {
                members
                    .iter()
                    .map(|&i| runs[i].quantities.get(quantity).copied())
                    .collect()
            };
            let (Some(a), Some(b)) = (sample(members_a), sample(members_b)) else {
                continue;
            };
            if let Ok(comparison) = compare_samples(&a, &b, 0) {
                out.push(GroupStatistic {
                    group_a: label_a.clone(),
                    group_b: label_b.clone(),
                    quantity: quantity.clone(),
                    comparison,
                });
            }
        }
    }
    out
}

fn trajectory_of_rows(rows: &[crate::store::TumRow]) -> Trajectory {
    let poses = rows
        .iter()
        .map(|row| {
            let [qx, qy, qz, qw] = row.quaternion_xyzw;
            let [x, y, z] = row.translation;
            Pose::from_quaternion_wxyz([qw, qx, qy, qz], nalgebra::Vector3::new(x, y, z))
        })
        .collect();
    Trajectory::new(
        "stored trajectory",
        poses,
        Some(rows.iter().map(|row| row.stamp).collect()),
    )
}

/// Reads a ground-truth file in the format its name suggests (`.csv`: EuRoC; else TUM, then
/// KITTI).
fn read_ground_truth(path: &Path) -> Result<Trajectory, String> {
    if path.extension().is_some_and(|ext| ext == "csv") {
        return eval::read_trajectory(path, TrajectoryFormat::EurocCsv).map_err(|e| e.to_string());
    }
    eval::read_trajectory(path, TrajectoryFormat::Tum)
        .or_else(|_| eval::read_trajectory(path, TrajectoryFormat::Kitti))
        .map_err(|e| e.to_string())
}

/// APE per pose of a run against the ground truth its first APE was computed with (Sim(3)
/// alignment for monocular runs, SE(3) otherwise, as the worker evaluates). `Ok(None)` with
/// a reason when the run has no trajectory or no evaluated ground truth.
pub fn ape_series(
    store: &Store,
    run_id: i64,
    sensor: &str,
) -> Result<Result<ApeSeries, String>, StoreError> {
    let Some(trajectory) = store.trajectory(run_id, TrajectoryKind::Camera)? else {
        return Ok(Err("no camera trajectory stored".into()));
    };
    let evaluation = store
        .evaluations(run_id)?
        .into_iter()
        .find(|e| e.metric == Metric::Ape);
    let Some(reference_path) = evaluation.as_ref().and_then(|e| e.reference_path.clone()) else {
        return Ok(Err("no APE against a ground truth stored".into()));
    };
    let reference = match read_ground_truth(Path::new(&reference_path)) {
        Ok(reference) => reference,
        Err(reason) => return Ok(Err(format!("ground truth {reference_path}: {reason}"))),
    };
    let estimate = trajectory_of_rows(&trajectory.rows);
    let options = EvalOptions {
        alignment: if sensor == "mono" {
            Alignment::Sim3
        } else {
            Alignment::Se3
        },
        t_max_diff: evaluation.as_ref().map_or(0.01, |e| e.t_max_diff),
        t_offset: evaluation.as_ref().map_or(0.0, |e| e.t_offset),
        ..EvalOptions::default()
    };
    let result = match eval::ape(&reference, &estimate, &options) {
        Ok(result) => result,
        Err(e) => return Ok(Err(e.to_string())),
    };
    let times = match &result.error_stamps {
        Some(stamps) => {
            let first = stamps.first().copied().unwrap_or(0.0);
            stamps.iter().map(|s| s - first).collect()
        }
        None => (0..result.errors.len()).map(|i| i as f64).collect(),
    };
    let matrix = result
        .alignment_matrix
        .unwrap_or_else(nalgebra::Matrix4::identity);
    let aligned_positions = estimate
        .poses
        .iter()
        .map(|pose| {
            let p = matrix
                * nalgebra::Vector4::new(
                    pose.translation.x,
                    pose.translation.y,
                    pose.translation.z,
                    1.0,
                );
            [p.x, p.y, p.z]
        })
        .collect();
    let ground_truth = reference
        .poses
        .iter()
        .map(|pose| [pose.translation.x, pose.translation.y, pose.translation.z])
        .collect();
    Ok(Ok(ApeSeries {
        times,
        errors: result.errors,
        aligned_positions,
        ground_truth,
    }))
}

/// Loads the comparison of `rows` (the marked runs, in mark order) from the store.
pub fn load_compare(store: &Store, rows: Vec<HistoryRow>) -> Result<CompareData, StoreError> {
    let mut runs = Vec::new();
    let mut hashes = Vec::new();
    for row in rows {
        let record = store.get_run(row.id)?;
        let mut config = BTreeMap::new();
        if let Some(config_id) = record.config_id {
            let stored = store.get_config(config_id)?;
            if let Ok(value) = serde_json::from_str::<serde_json::Value>(&stored.canonical_json) {
                flatten_json("", &value, &mut config);
            }
        } else if let Ok(value) = serde_json::to_value(store.task_configs(row.id)?) {
            flatten_json("tasks", &value, &mut config);
        }
        config.insert("dataset".into(), row.dataset.clone());
        config.insert("sensor".into(), row.sensor.clone());
        let quantities = compared_quantities(store, &record)?;
        let mut task_time_ms = [0.0; 6];
        for (index, total) in row.task_totals.iter().enumerate() {
            task_time_ms[index] = total.wall_time_s * 1e3;
        }
        let positions = store
            .trajectory(row.id, TrajectoryKind::Camera)?
            .map(|t| t.rows.iter().map(|r| r.translation).collect())
            .unwrap_or_default();
        let (ape, ape_note) = match ape_series(store, row.id, &row.sensor)? {
            Ok(series) => (Some(series), None),
            Err(note) => (None, Some(note)),
        };
        hashes.push(record.provenance.config_hash.clone());
        runs.push(CompareRun {
            row,
            config,
            quantities,
            task_time_ms,
            positions,
            ape,
            ape_note,
        });
    }
    let statistics = group_statistics(&runs, &hashes);
    Ok(CompareData { runs, statistics })
}

/// What the Compare tab draws from: the data, the diff toggle, the plot plane, the scroll.
#[derive(Clone, Copy, Debug)]
pub struct CompareView<'a> {
    /// The loaded comparison.
    pub data: &'a CompareData,
    /// `D`: show every configuration field.
    pub show_all: bool,
    /// `p`: the trajectory plane.
    pub plane: PlotPlane,
    /// First row of the table shown.
    pub scroll: usize,
}

fn best_style(is_best: bool) -> Style {
    if is_best {
        Style::default()
            .fg(Color::Green)
            .add_modifier(Modifier::BOLD)
    } else {
        Style::default()
    }
}

/// Metric and per-task time rows, the best value of each highlighted.
fn metric_rows(data: &CompareData) -> Vec<Row<'static>> {
    let mut rows = Vec::new();
    for metric in METRIC_ROWS {
        let values: Vec<Option<f64>> = data.runs.iter().map(|run| (metric.value)(run)).collect();
        let best = best_index(&values, metric.lower_is_better);
        let mut cells = vec![Span::raw(metric.label)];
        for (index, value) in values.iter().enumerate() {
            cells.push(Span::styled(
                format_value(*value, metric.decimals),
                best_style(Some(index) == best),
            ));
        }
        rows.push(Row::new(cells));
    }
    for (task_index, task) in TaskKind::ALL.iter().enumerate() {
        let values: Vec<Option<f64>> = data
            .runs
            .iter()
            .map(|run| Some(run.task_time_ms[task_index]).filter(|t| *t > 0.0))
            .collect();
        let best = best_index(&values, true);
        let mut cells = vec![Span::raw(format!("{} ms", task.key()))];
        for (index, value) in values.iter().enumerate() {
            cells.push(Span::styled(
                format_value(*value, 1),
                best_style(Some(index) == best),
            ));
        }
        rows.push(Row::new(cells));
    }
    rows
}

/// Configuration rows: the differing fields (every field when `show_all`).
fn config_rows(data: &CompareData, show_all: bool) -> Vec<Row<'static>> {
    let fields = config_fields(&data.runs, show_all);
    if fields.is_empty() {
        return vec![Row::new(vec![Span::raw("(identical configurations)")])];
    }
    fields
        .into_iter()
        .map(|field| {
            let mut cells = vec![Span::raw(field.clone())];
            for run in &data.runs {
                cells.push(Span::styled(
                    run.config
                        .get(&field)
                        .cloned()
                        .unwrap_or_else(|| "—".into()),
                    Style::default().fg(Color::Yellow),
                ));
            }
            Row::new(cells)
        })
        .collect()
}

fn config_title(show_all: bool) -> &'static str {
    if show_all {
        " config: all fields (D: differing only) "
    } else {
        " config: differing fields (D: all) "
    }
}

/// A table of rows with one column per run, headed by the run labels in their colours.
fn draw_rows(
    data: &CompareData,
    rows: Vec<Row<'static>>,
    scroll: usize,
    title: &str,
    frame: &mut Frame,
    area: Rect,
) {
    let visible: Vec<Row> = rows.into_iter().skip(scroll).collect();
    let run_count = u16::try_from(data.runs.len()).unwrap_or(u16::MAX).max(1);
    let label_width = (area.width / 3).clamp(12, 30);
    let value_width =
        (area.width.saturating_sub(label_width + 2 + run_count) / run_count).clamp(6, 24);
    let mut widths = vec![Constraint::Length(label_width)];
    widths.extend(std::iter::repeat_n(
        Constraint::Length(value_width),
        data.runs.len(),
    ));
    let header = Row::new(
        std::iter::once(Span::raw("")).chain(data.runs.iter().enumerate().map(|(i, run)| {
            Span::styled(
                run_label(run),
                Style::default()
                    .fg(run_color(i))
                    .add_modifier(Modifier::BOLD),
            )
        })),
    );
    let table = Table::new(visible, widths)
        .header(header)
        .column_spacing(1)
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title(title.to_string()),
        );
    frame.render_widget(table, area);
}

/// The top of the Compare tab: metrics and configuration side by side when wide; one
/// scrollable table (configuration first, as the diff is what a comparison is about) when
/// narrow.
fn draw_table(view: &CompareView<'_>, frame: &mut Frame, area: Rect) {
    if area.width >= 100 {
        let [left, right] = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
            .areas(area);
        draw_rows(
            view.data,
            metric_rows(view.data),
            0,
            " metrics ",
            frame,
            left,
        );
        draw_rows(
            view.data,
            config_rows(view.data, view.show_all),
            view.scroll,
            config_title(view.show_all),
            frame,
            right,
        );
    } else {
        let mut rows = config_rows(view.data, view.show_all);
        rows.push(Row::new(vec![Span::styled(
            "metrics",
            Style::default().add_modifier(Modifier::BOLD),
        )]));
        rows.extend(metric_rows(view.data));
        draw_rows(
            view.data,
            rows,
            view.scroll,
            config_title(view.show_all),
            frame,
            area,
        );
    }
}

fn draw_statistics(view: &CompareView<'_>, frame: &mut Frame, area: Rect) {
    let lines: Vec<Line> = if view.data.statistics.is_empty() {
        vec![Line::from(
            "no repeats: mark several runs of the same configuration for CI and p-values",
        )]
    } else {
        view.data
            .statistics
            .iter()
            .map(|stat| {
                let c = &stat.comparison;
                let p = c.wilcoxon.map_or_else(
                    || "unpaired".into(),
                    |w| format!("p={}", format_p(w.p_value)),
                );
                let style = if c.significant {
                    Style::default().fg(Color::Green)
                } else {
                    Style::default()
                };
                Line::from(Span::styled(
                    format!(
                        "{} vs {} {}: B−A {:+.4} CI [{:+.4}, {:+.4}] {p}",
                        stat.group_a.trim_start_matches("config "),
                        stat.group_b.trim_start_matches("config "),
                        stat.quantity,
                        c.difference,
                        c.ci.low,
                        c.ci.high
                    ),
                    style,
                ))
            })
            .collect()
    };
    frame.render_widget(
        Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" statistics ")),
        area,
    );
}

fn draw_trajectories(view: &CompareView<'_>, frame: &mut Frame, area: Rect) {
    let data = view.data;
    let names: Vec<String> = data.runs.iter().map(run_label).collect();
    let ground_truth = data
        .runs
        .iter()
        .find_map(|run| run.ape.as_ref().map(|a| a.ground_truth.as_slice()));
    let mut series = Vec::new();
    if let Some(points) = ground_truth {
        series.push(PlotSeries {
            name: "ground truth",
            points,
            color: GROUND_TRUTH_COLOR,
        });
    }
    for (index, run) in data.runs.iter().enumerate() {
        let points = run
            .ape
            .as_ref()
            .map_or(run.positions.as_slice(), |a| a.aligned_positions.as_slice());
        series.push(PlotSeries {
            name: &names[index],
            points,
            color: run_color(index),
        });
    }
    frame.render_widget(
        TrajectoryPlot {
            series,
            plane: view.plane,
            title: "trajectories (p: plane)",
        },
        area,
    );
}

fn draw_ape_chart(view: &CompareView<'_>, frame: &mut Frame, area: Rect) {
    let data = view.data;
    let points: Vec<Vec<(f64, f64)>> = data
        .runs
        .iter()
        .map(|run| {
            run.ape.as_ref().map_or_else(Vec::new, |a| {
                a.times
                    .iter()
                    .copied()
                    .zip(a.errors.iter().copied())
                    .collect()
            })
        })
        .collect();
    let max_time = points
        .iter()
        .flatten()
        .map(|p| p.0)
        .fold(0.0_f64, f64::max)
        .max(1e-9);
    let max_error = points
        .iter()
        .flatten()
        .map(|p| p.1)
        .fold(0.0_f64, f64::max)
        .max(1e-9);
    let names: Vec<String> = data.runs.iter().map(run_label).collect();
    let datasets: Vec<Dataset> = points
        .iter()
        .enumerate()
        .filter(|(_, p)| !p.is_empty())
        .map(|(index, p)| {
            Dataset::default()
                .name(names[index].clone())
                .marker(ratatui::symbols::Marker::Braille)
                .graph_type(GraphType::Line)
                .style(Style::default().fg(run_color(index)))
                .data(p)
        })
        .collect();
    let block = Block::default()
        .borders(Borders::ALL)
        .title(" APE over time (m) ");
    if datasets.is_empty() {
        let note = data
            .runs
            .iter()
            .find_map(|run| run.ape_note.clone())
            .unwrap_or_else(|| "no APE".into());
        frame.render_widget(Paragraph::new(note).block(block), area);
        return;
    }
    let chart = Chart::new(datasets)
        .block(block)
        .x_axis(Axis::default().bounds([0.0, max_time]).labels(vec![
            Span::raw("0 s"),
            Span::raw(format!("{max_time:.0} s")),
        ]))
        .y_axis(
            Axis::default()
                .bounds([0.0, max_error])
                .labels(vec![Span::raw("0"), Span::raw(format!("{max_error:.3}"))]),
        );
    frame.render_widget(chart, area);
}

/// Short labels of the tasks for bar groups.
const TASK_SHORT: [&str; 6] = ["pose", "lba", "gba", "sim3", "ess", "rot"];

fn draw_task_bars(view: &CompareView<'_>, frame: &mut Frame, area: Rect) {
    let data = view.data;
    let mut chart = BarChart::default()
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title(" task time (ms) "),
        )
        .bar_width(1)
        .bar_gap(0)
        .group_gap(1);
    for (task_index, label) in TASK_SHORT.iter().enumerate() {
        let bars: Vec<Bar> = data
            .runs
            .iter()
            .enumerate()
            .map(|(index, run)| {
                let ms = run.task_time_ms[task_index];
                Bar::default()
                    .value(ms.round().max(0.0) as u64)
                    .text_value(String::new())
                    .style(Style::default().fg(run_color(index)))
            })
            .collect();
        chart = chart.data(BarGroup::default().label(Line::from(*label)).bars(&bars));
    }
    frame.render_widget(chart, area);
}

/// Draws the Compare tab: metrics and config diff (top), statistics, then the trajectory
/// overlay, the APE chart and (when wide enough) the task time bars.
pub fn draw_compare(view: &CompareView<'_>, frame: &mut Frame, area: Rect) {
    let statistics_height = if view.data.statistics.is_empty() {
        3
    } else {
        u16::try_from(view.data.statistics.len().min(4)).unwrap_or(4) + 2
    };
    let [top, statistics, bottom] = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Percentage(45),
            Constraint::Length(statistics_height),
            Constraint::Min(6),
        ])
        .areas(area);
    draw_table(view, frame, top);
    draw_statistics(view, frame, statistics);
    if area.width >= 100 {
        let [left, middle, right] = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([
                Constraint::Percentage(35),
                Constraint::Percentage(40),
                Constraint::Percentage(25),
            ])
            .areas(bottom);
        draw_trajectories(view, frame, left);
        draw_ape_chart(view, frame, middle);
        draw_task_bars(view, frame, right);
    } else {
        let [left, right] = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
            .areas(bottom);
        draw_trajectories(view, frame, left);
        draw_ape_chart(view, frame, right);
    }
}
