//! The History tab (the runs table: sort, filter, marks, tags, notes, sparkline cells, a
//! detail pane) and the state of the Compare tab (tab 4), as a plain-data [`HistoryState`]
//! with a pure [`HistoryState::update`]; data loads and writes are [`HistoryEffect`]s run by
//! the blocking [`execute`].
//!
//! Method codes of the `methods` column, in the task order pose / local_ba / global_ba / sim3
//! / essential_graph / rotation_graph: `GN` Gauss-Newton, `LM` Levenberg-Marquardt, `DL`
//! Powell's dogleg, `SDL` subspace dogleg; suffix `c` for the Ceres schedule on slamopt's
//! engine, `*` for the Ceres library backend; `-` for a task the run never called (or a run
//! without task configuration, such as an import). Example: `LM/GN/LM/DLc/LM/-`.

use std::cell::Cell;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph, Row, Table, TableState, Wrap};
use ratatui::Frame;

use super::compare::{self, CompareData, CompareView};
use super::filter::{parse_filter, Expr, FilterError, FilterSubject, NumericField, TextField};
use super::keymap::{KeyBinding, TextEdit, TextInput, TextKey};
use super::plot::{sparkline_text, PlotPlane};
use crate::experiment::config::short_method;
use crate::problems::{Backend, TaskKind, TaskSolverConfig};
use crate::solver::Schedule;
use crate::store::summaries::{RunSummary, TaskCallTotal};
use crate::store::{format_utc, Store};

/// The compact code of one task's method (`LM`, `DLc`, `GN*`), or `-` when not run.
pub fn method_code(
    config: Option<&TaskSolverConfig>,
    total: TaskCallTotal,
    finished: bool,
) -> String {
    let Some(config) = config else {
        return "-".into();
    };
    if finished && total.calls == 0 {
        return "-".into();
    }
    let mut code = short_method(config.method).to_ascii_uppercase();
    if config.backend == Backend::Ceres {
        code.push('*');
    } else if config.schedule == Schedule::Ceres {
        code.push('c');
    }
    code
}

/// One row of the runs table, built from a [`RunSummary`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HistoryRow {
    /// Run id.
    pub id: i64,
    /// Run name.
    pub name: String,
    /// Dataset folder name (`fr1_rpy`; `synthetic` when none).
    pub dataset: String,
    /// Dataset path as stored.
    pub dataset_path: String,
    /// Sensor (`mono`, `rgbd`, `stereo`).
    pub sensor: String,
    /// Status (`done`, `failed`, ...).
    pub status: String,
    /// Method code per task ([`method_code`]).
    pub methods: [String; 6],
    /// Long method name per task (`levenberg-marquardt`), empty without configuration.
    pub method_names: [String; 6],
    /// Calls and time per task.
    pub task_totals: [TaskCallTotal; 6],
    /// Mean tracking time (ms).
    pub tracking_mean: Option<f64>,
    /// Median tracking time (ms).
    pub tracking_median: Option<f64>,
    /// APE rmse (m).
    pub ape: Option<f64>,
    /// RPE rmse.
    pub rpe: Option<f64>,
    /// Frames processed.
    pub frames: Option<f64>,
    /// Keyframes.
    pub keyframes: Option<f64>,
    /// Map points.
    pub map_points: Option<f64>,
    /// Loops closed.
    pub loops: Option<f64>,
    /// Creation time (Unix s).
    pub created_at: f64,
    /// Tags.
    pub tags: Vec<String>,
    /// Notes.
    pub notes: Vec<String>,
    /// Output folder (holds the run's log).
    pub out_dir: Option<String>,
    /// Error text of a failed run.
    pub error: Option<String>,
    /// Configuration hash.
    pub config_hash: Option<String>,
}

impl HistoryRow {
    /// The row of a stored run.
    pub fn from_summary(summary: &RunSummary) -> HistoryRow {
        let run = &summary.run;
        let dataset_path = run.provenance.dataset_path.clone().unwrap_or_default();
        let dataset = if dataset_path.is_empty() {
            "synthetic".to_string()
        } else {
            Path::new(&dataset_path).file_name().map_or_else(
                || dataset_path.clone(),
                |n| n.to_string_lossy().into_owned(),
            )
        };
        let finished = run.status.is_final();
        let mut methods: [String; 6] = Default::default();
        let mut method_names: [String; 6] = Default::default();
        for (index, task) in TaskKind::ALL.iter().enumerate() {
            let config = summary.task_configs.as_ref().map(|c| c.get(*task));
            methods[index] = method_code(config, summary.task_totals[index], finished);
            method_names[index] = config.map_or_else(String::new, |c| c.method.name().to_string());
        }
        let metrics = summary.metrics.clone().unwrap_or_default();
        let count = |value: Option<usize>| value.map(|v| v as f64);
        HistoryRow {
            id: run.id,
            name: run.name.clone(),
            dataset,
            dataset_path,
            sensor: run.provenance.sensor.clone().unwrap_or_default(),
            status: run.status.as_str().to_string(),
            methods,
            method_names,
            task_totals: summary.task_totals,
            tracking_mean: metrics.tracking_ms_mean,
            tracking_median: metrics.tracking_ms_median,
            ape: summary.ape_rmse,
            rpe: summary.rpe_rmse,
            frames: count(metrics.frames),
            keyframes: count(metrics.keyframes),
            map_points: count(metrics.map_points),
            loops: count(metrics.loops),
            created_at: run.created_at,
            tags: summary.tags.clone(),
            notes: summary.notes.clone(),
            out_dir: run.out_dir.clone(),
            error: run.error.clone(),
            config_hash: run.provenance.config_hash.clone(),
        }
    }

    /// The `methods` column: codes joined by `/`.
    pub fn method_codes(&self) -> String {
        self.methods.join("/")
    }
}

impl FilterSubject for HistoryRow {
    fn number(&self, field: NumericField) -> Option<f64> {
        match field {
            NumericField::Ape => self.ape,
            NumericField::Rpe => self.rpe,
            NumericField::Tracking => self.tracking_mean,
            NumericField::TrackingMedian => self.tracking_median,
            NumericField::Keyframes => self.keyframes,
            NumericField::MapPoints => self.map_points,
            NumericField::Loops => self.loops,
            NumericField::Frames => self.frames,
            NumericField::Id => Some(self.id as f64),
            NumericField::Date => Some(self.created_at),
        }
    }

    fn texts(&self, field: TextField) -> Vec<String> {
        match field {
            TextField::Dataset => vec![
                self.dataset.to_lowercase(),
                self.dataset_path.to_lowercase(),
            ],
            TextField::Sensor => vec![self.sensor.to_lowercase()],
            TextField::Status => vec![self.status.to_lowercase()],
            TextField::Tag => self.tags.iter().map(|t| t.to_lowercase()).collect(),
            TextField::Task(index) => {
                let code = self
                    .methods
                    .get(index)
                    .cloned()
                    .unwrap_or_default()
                    .to_lowercase();
                let mut spellings = vec![code.clone()];
                let bare = code.trim_end_matches(['c', '*']).to_string();
                if bare != code {
                    spellings.push(bare);
                }
                if let Some(name) = self.method_names.get(index).filter(|n| !n.is_empty()) {
                    spellings.push(name.clone());
                    if let Ok(method) = name.parse::<crate::solver::Method>() {
                        spellings.push(short_method(method).to_string());
                    }
                }
                spellings
            }
        }
    }

    fn contains_text(&self, needle: &str) -> bool {
        let contains = |text: &str| text.to_lowercase().contains(needle);
        self.tags.iter().any(|t| contains(t))
            || self.notes.iter().any(|n| contains(n))
            || contains(&self.dataset_path)
            || contains(&self.dataset)
            || contains(&self.name)
    }
}

/// A sortable column of the runs table; `s` cycles them in this order.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SortColumn {
    /// Run id (the default, newest first).
    #[default]
    Id,
    /// Dataset name.
    Dataset,
    /// Sensor.
    Sensor,
    /// Method codes.
    Methods,
    /// Mean tracking time.
    Tracking,
    /// Median tracking time.
    TrackingMedian,
    /// APE rmse.
    Ape,
    /// Status.
    Status,
    /// Creation date.
    Date,
}

impl SortColumn {
    const ORDER: [SortColumn; 9] = [
        SortColumn::Id,
        SortColumn::Dataset,
        SortColumn::Sensor,
        SortColumn::Methods,
        SortColumn::Tracking,
        SortColumn::TrackingMedian,
        SortColumn::Ape,
        SortColumn::Status,
        SortColumn::Date,
    ];

    /// The next column of the cycle.
    pub fn next(self) -> SortColumn {
        let index = Self::ORDER.iter().position(|c| *c == self).unwrap_or(0);
        Self::ORDER[(index + 1) % Self::ORDER.len()]
    }

    /// The header label.
    pub fn label(self) -> &'static str {
        match self {
            SortColumn::Id => "id",
            SortColumn::Dataset => "dataset",
            SortColumn::Sensor => "sensor",
            SortColumn::Methods => "methods",
            SortColumn::Tracking => "track ms",
            SortColumn::TrackingMedian => "median",
            SortColumn::Ape => "APE m",
            SortColumn::Status => "status",
            SortColumn::Date => "date",
        }
    }

    fn compare(self, a: &HistoryRow, b: &HistoryRow) -> std::cmp::Ordering {
        // Missing numbers sort after present ones in ascending order.
        let numbers = |x: Option<f64>, y: Option<f64>| match (x, y) {
            (Some(x), Some(y)) => x.total_cmp(&y),
            (Some(_), None) => std::cmp::Ordering::Less,
            (None, Some(_)) => std::cmp::Ordering::Greater,
            (None, None) => std::cmp::Ordering::Equal,
        };
        let primary = match self {
            SortColumn::Id => a.id.cmp(&b.id),
            SortColumn::Dataset => a.dataset.cmp(&b.dataset),
            SortColumn::Sensor => a.sensor.cmp(&b.sensor),
            SortColumn::Methods => a.methods.cmp(&b.methods),
            SortColumn::Tracking => numbers(a.tracking_mean, b.tracking_mean),
            SortColumn::TrackingMedian => numbers(a.tracking_median, b.tracking_median),
            SortColumn::Ape => numbers(a.ape, b.ape),
            SortColumn::Status => a.status.cmp(&b.status),
            SortColumn::Date => a.created_at.total_cmp(&b.created_at),
        };
        primary.then(a.id.cmp(&b.id))
    }
}

/// The per-frame series of a run shown as sparkline cells, loaded lazily for visible rows.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunSeries {
    /// Tracking time per frame (ms).
    pub tracking_ms: Vec<f64>,
    /// APE per matched pose (m); empty without ground truth.
    pub ape: Vec<f64>,
}

/// What a text entry of the History tab edits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum InputMode {
    /// No text entry.
    #[default]
    None,
    /// `/`: the filter expression (applied as you type).
    Filter,
    /// `t`: a tag for the marked runs (or the run under the cursor).
    Tag,
    /// `n`: a note for the run under the cursor.
    Note,
}

/// Export formats of the comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormat {
    /// Comma-separated values.
    Csv,
    /// A Markdown table.
    Markdown,
}

impl ExportFormat {
    fn extension(self) -> &'static str {
        match self {
            ExportFormat::Csv => "csv",
            ExportFormat::Markdown => "md",
        }
    }
}

/// Messages of the History and Compare tabs.
#[derive(Clone, Debug, PartialEq)]
pub enum HistoryMsg {
    /// Reload the runs (the app sends it on start and whenever a run finished).
    Refresh,
    /// A key while [`HistoryState::text_input_active`].
    Text(TextKey),
    /// The user switched to the Compare tab: load the marked runs.
    OpenCompare,
    /// Esc: close the detail pane, else clear the filter.
    Back,
    /// Cursor one row up.
    Up,
    /// Cursor one row down.
    Down,
    /// Half a page up.
    HalfPageUp,
    /// Half a page down.
    HalfPageDown,
    /// First row.
    Top,
    /// Last row.
    Bottom,
    /// Sort by the next column.
    CycleSort,
    /// Reverse the sort order.
    ReverseSort,
    /// Start editing the filter.
    StartFilter,
    /// Start entering a tag.
    StartTag,
    /// Start entering a note.
    StartNote,
    /// Mark or unmark the run under the cursor.
    ToggleMark,
    /// Unmark every run.
    ClearMarks,
    /// Open or close the detail pane of the run under the cursor.
    ToggleDetail,
    /// Compare tab: show every configuration field or only the differing ones.
    ToggleDiff,
    /// Compare tab: next trajectory plane.
    CyclePlane,
    /// Compare tab: scroll the table down.
    CompareScrollDown,
    /// Compare tab: scroll the table up.
    CompareScrollUp,
    /// Compare tab: export the comparison.
    Export(ExportFormat),
    /// Result of [`HistoryEffect::LoadRuns`].
    Loaded(Result<Vec<HistoryRow>, String>),
    /// Result of [`HistoryEffect::LoadSeries`].
    SeriesLoaded(Result<Vec<(i64, RunSeries)>, String>),
    /// Result of [`HistoryEffect::LoadCompare`].
    CompareLoaded(Result<CompareData, String>),
    /// Result of a tag or note write: a message for the status line, or the error.
    Saved(Result<String, String>),
    /// Result of [`HistoryEffect::WriteExport`]: the written file.
    Exported(Result<PathBuf, String>),
}

/// Work the History tab asks the executor to do (see [`execute`]).
#[derive(Clone, Debug, PartialEq)]
pub enum HistoryEffect {
    /// Read every run's summary.
    LoadRuns,
    /// Read the sparkline series of these runs.
    LoadSeries(Vec<i64>),
    /// Read the comparison of these rows (mark order).
    LoadCompare(Vec<HistoryRow>),
    /// Tag these runs.
    AddTag {
        /// The runs.
        run_ids: Vec<i64>,
        /// The tag.
        tag: String,
    },
    /// Attach a note to a run.
    AddNote {
        /// The run.
        run_id: i64,
        /// The text.
        text: String,
    },
    /// Write an export file beside the database.
    WriteExport {
        /// File name (no directory).
        file_name: String,
        /// Contents.
        contents: String,
    },
}

/// The Compare tab's part of the state.
#[derive(Debug, Default, PartialEq)]
pub struct CompareState {
    /// The runs being compared (ids, mark order).
    pub ids: Vec<i64>,
    /// The loaded comparison.
    pub data: Option<CompareData>,
    /// Loading in progress.
    pub loading: bool,
    /// `D`: show all configuration fields.
    pub show_all: bool,
    /// `p`: trajectory plane.
    pub plane: PlotPlane,
    /// First table row shown.
    pub scroll: usize,
}

/// Rows the cursor half-page moves by before the first draw.
const DEFAULT_VIEWPORT_ROWS: usize = 20;

/// Sparkline cell width (characters).
const SPARK_WIDTH: usize = 10;

/// The state of the History and Compare tabs.
#[derive(Debug, Default)]
pub struct HistoryState {
    /// Every loaded run (newest first as stored).
    pub rows: Vec<HistoryRow>,
    /// Indices into `rows` that pass the filter, in sort order.
    pub visible: Vec<usize>,
    /// Cursor position in `visible`.
    pub cursor: usize,
    /// Sort column.
    pub sort: SortColumn,
    /// Sort descending (the default for id: newest first).
    pub descending: bool,
    /// Whether the sort was set (before that: id descending).
    sort_set: bool,
    /// The applied filter text.
    pub filter_text: String,
    /// The applied filter.
    pub filter: Option<Expr>,
    /// The error of the filter being typed.
    pub filter_error: Option<FilterError>,
    /// The filter text before editing started (restored by Esc).
    filter_before_edit: String,
    /// The text entry in progress.
    pub input_mode: InputMode,
    /// Its text.
    pub input: TextInput,
    /// Marked run ids, in mark order.
    pub marked_order: Vec<i64>,
    /// Detail pane open.
    pub detail_open: bool,
    /// A load is in progress.
    pub loading: bool,
    /// Runs loaded at least once.
    pub loaded: bool,
    /// Last error or confirmation, for the footer.
    pub status: Option<String>,
    /// Sparkline series per run.
    pub series: HashMap<i64, RunSeries>,
    /// Runs whose series were requested.
    requested_series: HashSet<i64>,
    /// The Compare tab.
    pub compare: CompareState,
    /// Table rows the last draw showed (for half-page moves and lazy loading).
    pub viewport_rows: Cell<usize>,
    /// First visible row of the last draw.
    pub scroll_offset: Cell<usize>,
}

/// The History tab's keys.
static TABLE_BINDINGS: &[KeyBinding<HistoryMsg>] = &[
    KeyBinding {
        keys: &["j", "Down"],
        description: "next run",
        in_footer: false,
        message: HistoryMsg::Down,
    },
    KeyBinding {
        keys: &["k", "Up"],
        description: "previous run",
        in_footer: false,
        message: HistoryMsg::Up,
    },
    KeyBinding {
        keys: &["g g", "Home"],
        description: "first run",
        in_footer: false,
        message: HistoryMsg::Top,
    },
    KeyBinding {
        keys: &["G", "End"],
        description: "last run",
        in_footer: false,
        message: HistoryMsg::Bottom,
    },
    KeyBinding {
        keys: &["Ctrl-d", "PageDown"],
        description: "half page down",
        in_footer: false,
        message: HistoryMsg::HalfPageDown,
    },
    KeyBinding {
        keys: &["Ctrl-u", "PageUp"],
        description: "half page up",
        in_footer: false,
        message: HistoryMsg::HalfPageUp,
    },
    KeyBinding {
        keys: &["/"],
        description: "filter",
        in_footer: true,
        message: HistoryMsg::StartFilter,
    },
    KeyBinding {
        keys: &["s"],
        description: "sort column",
        in_footer: true,
        message: HistoryMsg::CycleSort,
    },
    KeyBinding {
        keys: &["S"],
        description: "reverse sort",
        in_footer: false,
        message: HistoryMsg::ReverseSort,
    },
    KeyBinding {
        keys: &["Space"],
        description: "mark run",
        in_footer: true,
        message: HistoryMsg::ToggleMark,
    },
    KeyBinding {
        keys: &["u"],
        description: "unmark all",
        in_footer: false,
        message: HistoryMsg::ClearMarks,
    },
    KeyBinding {
        keys: &["t"],
        description: "tag marked runs",
        in_footer: true,
        message: HistoryMsg::StartTag,
    },
    KeyBinding {
        keys: &["n"],
        description: "note on run",
        in_footer: true,
        message: HistoryMsg::StartNote,
    },
    KeyBinding {
        keys: &["Enter"],
        description: "run details",
        in_footer: true,
        message: HistoryMsg::ToggleDetail,
    },
    KeyBinding {
        keys: &["R"],
        description: "reload history",
        in_footer: false,
        message: HistoryMsg::Refresh,
    },
    KeyBinding {
        keys: &["Esc"],
        description: "close details / clear filter",
        in_footer: false,
        message: HistoryMsg::Back,
    },
];

/// The Compare tab's keys.
static COMPARE_BINDINGS: &[KeyBinding<HistoryMsg>] = &[
    KeyBinding {
        keys: &["j", "Down"],
        description: "scroll down",
        in_footer: false,
        message: HistoryMsg::CompareScrollDown,
    },
    KeyBinding {
        keys: &["k", "Up"],
        description: "scroll up",
        in_footer: false,
        message: HistoryMsg::CompareScrollUp,
    },
    KeyBinding {
        keys: &["D"],
        description: "all / differing config",
        in_footer: true,
        message: HistoryMsg::ToggleDiff,
    },
    KeyBinding {
        keys: &["p"],
        description: "plot plane xy/xz/yz",
        in_footer: true,
        message: HistoryMsg::CyclePlane,
    },
    KeyBinding {
        keys: &["e"],
        description: "export CSV",
        in_footer: true,
        message: HistoryMsg::Export(ExportFormat::Csv),
    },
    KeyBinding {
        keys: &["E"],
        description: "export Markdown",
        in_footer: true,
        message: HistoryMsg::Export(ExportFormat::Markdown),
    },
    KeyBinding {
        keys: &["R"],
        description: "reload comparison",
        in_footer: false,
        message: HistoryMsg::OpenCompare,
    },
];

impl HistoryState {
    /// The History tab's keymap.
    pub fn table_bindings() -> &'static [KeyBinding<HistoryMsg>] {
        TABLE_BINDINGS
    }

    /// The Compare tab's keymap.
    pub fn compare_bindings() -> &'static [KeyBinding<HistoryMsg>] {
        COMPARE_BINDINGS
    }

    /// Whether a text entry (filter, tag, note) takes the keys: the app then sends every key
    /// as [`HistoryMsg::Text`].
    pub fn text_input_active(&self) -> bool {
        self.input_mode != InputMode::None
    }

    /// The marked run ids, in mark order.
    pub fn marked(&self) -> Vec<i64> {
        self.marked_order.clone()
    }

    /// The last error or confirmation, for the footer.
    pub fn status_line(&self) -> Option<String> {
        self.status.clone()
    }

    /// The row under the cursor.
    pub fn current(&self) -> Option<&HistoryRow> {
        self.visible
            .get(self.cursor)
            .and_then(|&i| self.rows.get(i))
    }

    fn half_page(&self) -> usize {
        let rows = self.viewport_rows.get();
        let rows = if rows == 0 {
            DEFAULT_VIEWPORT_ROWS
        } else {
            rows
        };
        (rows / 2).max(1)
    }

    /// Recomputes `visible` from filter and sort, keeping the cursor on the same run.
    fn rebuild_visible(&mut self) {
        let current_id = self.current().map(|row| row.id);
        let mut visible: Vec<usize> = (0..self.rows.len())
            .filter(|&i| {
                self.filter
                    .as_ref()
                    .is_none_or(|f| f.matches(&self.rows[i]))
            })
            .collect();
        let (column, descending) = if self.sort_set {
            (self.sort, self.descending)
        } else {
            (SortColumn::Id, true)
        };
        visible.sort_by(|&a, &b| {
            let ordering = column.compare(&self.rows[a], &self.rows[b]);
            if descending {
                ordering.reverse()
            } else {
                ordering
            }
        });
        self.visible = visible;
        self.cursor = current_id
            .and_then(|id| self.visible.iter().position(|&i| self.rows[i].id == id))
            .unwrap_or(0)
            .min(self.visible.len().saturating_sub(1));
    }

    /// Series requests for rows around the cursor not loaded or requested yet.
    fn request_series(&mut self) -> Vec<HistoryEffect> {
        let window = self.viewport_rows.get().max(DEFAULT_VIEWPORT_ROWS);
        let start = self.scroll_offset.get().min(self.cursor);
        let start = start
            .min(self.cursor.saturating_sub(window / 2))
            .max(self.cursor.saturating_sub(window));
        let ids: Vec<i64> = self
            .visible
            .iter()
            .skip(start)
            .take(window * 2)
            .map(|&i| self.rows[i].id)
            .filter(|id| !self.series.contains_key(id) && !self.requested_series.contains(id))
            .collect();
        if ids.is_empty() {
            return Vec::new();
        }
        self.requested_series.extend(ids.iter().copied());
        vec![HistoryEffect::LoadSeries(ids)]
    }

    fn move_cursor(&mut self, target: usize) -> Vec<HistoryEffect> {
        self.cursor = target.min(self.visible.len().saturating_sub(1));
        self.request_series()
    }

    fn apply_filter_text(&mut self, text: &str) {
        match parse_filter(text) {
            Ok(filter) => {
                self.filter = filter;
                self.filter_error = None;
                self.filter_text = text.to_string();
                self.rebuild_visible();
            }
            Err(error) => self.filter_error = Some(error),
        }
    }

    fn target_ids(&self) -> Vec<i64> {
        if self.marked_order.is_empty() {
            self.current().map(|row| vec![row.id]).unwrap_or_default()
        } else {
            self.marked_order.clone()
        }
    }

    fn text_key(&mut self, key: TextKey) -> Vec<HistoryEffect> {
        let edit = self.input.apply(key);
        let mode = self.input_mode;
        match (mode, edit) {
            (InputMode::None, _) => Vec::new(),
            (InputMode::Filter, TextEdit::Editing | TextEdit::CompletionRequested) => {
                let text = self.input.text.clone();
                self.apply_filter_text(&text);
                self.request_series()
            }
            (InputMode::Filter, TextEdit::Submitted) => {
                let text = self.input.text.clone();
                self.apply_filter_text(&text);
                if self.filter_error.is_none() {
                    self.input_mode = InputMode::None;
                }
                self.request_series()
            }
            (InputMode::Filter, TextEdit::Cancelled) => {
                let before = self.filter_before_edit.clone();
                self.input_mode = InputMode::None;
                self.filter_error = None;
                self.apply_filter_text(&before);
                self.request_series()
            }
            (_, TextEdit::Editing | TextEdit::CompletionRequested) => Vec::new(),
            (_, TextEdit::Cancelled) => {
                self.input_mode = InputMode::None;
                Vec::new()
            }
            (InputMode::Tag, TextEdit::Submitted) => {
                self.input_mode = InputMode::None;
                let tag = self.input.text.trim().to_string();
                let run_ids = self.target_ids();
                if tag.is_empty() || run_ids.is_empty() {
                    self.status = Some("no tag added (empty tag or no run)".into());
                    return Vec::new();
                }
                vec![HistoryEffect::AddTag { run_ids, tag }]
            }
            (InputMode::Note, TextEdit::Submitted) => {
                self.input_mode = InputMode::None;
                let text = self.input.text.trim().to_string();
                let Some(run_id) = self.current().map(|row| row.id) else {
                    self.status = Some("no run to attach a note to".into());
                    return Vec::new();
                };
                if text.is_empty() {
                    self.status = Some("empty note not added".into());
                    return Vec::new();
                }
                vec![HistoryEffect::AddNote { run_id, text }]
            }
        }
    }

    fn compare_rows(&self) -> Vec<HistoryRow> {
        self.marked_order
            .iter()
            .filter_map(|id| self.rows.iter().find(|row| row.id == *id).cloned())
            .collect()
    }

    /// Applies a message; returns the effects to execute. Pure: no I/O.
    pub fn update(&mut self, msg: HistoryMsg) -> Vec<HistoryEffect> {
        match msg {
            HistoryMsg::Refresh => {
                self.loading = true;
                vec![HistoryEffect::LoadRuns]
            }
            HistoryMsg::Text(key) => self.text_key(key),
            HistoryMsg::OpenCompare => {
                let rows = self.compare_rows();
                self.compare.ids = rows.iter().map(|row| row.id).collect();
                self.compare.scroll = 0;
                if rows.is_empty() {
                    self.compare.data = None;
                    self.compare.loading = false;
                    return Vec::new();
                }
                self.compare.loading = true;
                vec![HistoryEffect::LoadCompare(rows)]
            }
            HistoryMsg::Back => {
                if self.detail_open {
                    self.detail_open = false;
                } else if !self.filter_text.is_empty() {
                    self.apply_filter_text("");
                    return self.request_series();
                }
                Vec::new()
            }
            HistoryMsg::Up => self.move_cursor(self.cursor.saturating_sub(1)),
            HistoryMsg::Down => self.move_cursor(self.cursor + 1),
            HistoryMsg::HalfPageUp => {
                self.move_cursor(self.cursor.saturating_sub(self.half_page()))
            }
            HistoryMsg::HalfPageDown => self.move_cursor(self.cursor + self.half_page()),
            HistoryMsg::Top => self.move_cursor(0),
            HistoryMsg::Bottom => self.move_cursor(self.visible.len().saturating_sub(1)),
            HistoryMsg::CycleSort => {
                self.sort = if self.sort_set {
                    self.sort.next()
                } else {
                    SortColumn::Id.next()
                };
                self.sort_set = true;
                self.descending = false;
                self.rebuild_visible();
                self.request_series()
            }
            HistoryMsg::ReverseSort => {
                if !self.sort_set {
                    self.sort = SortColumn::Id;
                    self.descending = true;
                    self.sort_set = true;
                }
                self.descending = !self.descending;
                self.rebuild_visible();
                self.request_series()
            }
            HistoryMsg::StartFilter => {
                self.input_mode = InputMode::Filter;
                self.filter_before_edit = self.filter_text.clone();
                self.input = TextInput::with_text(&self.filter_text);
                Vec::new()
            }
            HistoryMsg::StartTag => {
                if self.target_ids().is_empty() {
                    self.status = Some("no run to tag".into());
                    return Vec::new();
                }
                self.input_mode = InputMode::Tag;
                self.input = TextInput::default();
                Vec::new()
            }
            HistoryMsg::StartNote => {
                if self.current().is_none() {
                    self.status = Some("no run to attach a note to".into());
                    return Vec::new();
                }
                self.input_mode = InputMode::Note;
                self.input = TextInput::default();
                Vec::new()
            }
            HistoryMsg::ToggleMark => {
                if let Some(id) = self.current().map(|row| row.id) {
                    if let Some(position) = self.marked_order.iter().position(|m| *m == id) {
                        self.marked_order.remove(position);
                    } else {
                        self.marked_order.push(id);
                    }
                    return self.move_cursor(self.cursor + 1);
                }
                Vec::new()
            }
            HistoryMsg::ClearMarks => {
                self.marked_order.clear();
                Vec::new()
            }
            HistoryMsg::ToggleDetail => {
                self.detail_open = !self.detail_open && self.current().is_some();
                Vec::new()
            }
            HistoryMsg::ToggleDiff => {
                self.compare.show_all = !self.compare.show_all;
                self.compare.scroll = 0;
                Vec::new()
            }
            HistoryMsg::CyclePlane => {
                self.compare.plane = self.compare.plane.next();
                Vec::new()
            }
            HistoryMsg::CompareScrollDown => {
                let rows = self.compare.data.as_ref().map_or(0, |data| {
                    compare::comparison_table(data, self.compare.show_all).len()
                });
                self.compare.scroll = (self.compare.scroll + 1).min(rows.saturating_sub(1));
                Vec::new()
            }
            HistoryMsg::CompareScrollUp => {
                self.compare.scroll = self.compare.scroll.saturating_sub(1);
                Vec::new()
            }
            HistoryMsg::Export(format) => {
                let Some(data) = &self.compare.data else {
                    self.status = Some("nothing to export: mark runs and open Compare (4)".into());
                    return Vec::new();
                };
                let contents = match format {
                    ExportFormat::Csv => compare::export_csv(data, self.compare.show_all),
                    ExportFormat::Markdown => compare::export_markdown(data, self.compare.show_all),
                };
                let ids: Vec<String> = data.runs.iter().map(|run| run.row.id.to_string()).collect();
                let file_name = format!("compare-{}.{}", ids.join("-"), format.extension());
                vec![HistoryEffect::WriteExport {
                    file_name,
                    contents,
                }]
            }
            HistoryMsg::Loaded(Ok(rows)) => {
                self.loading = false;
                self.loaded = true;
                let ids: HashSet<i64> = rows.iter().map(|row| row.id).collect();
                self.marked_order.retain(|id| ids.contains(id));
                // Series of runs that may have changed (running ones) are reloaded.
                for row in &rows {
                    if row.status == "running" || row.status == "queued" {
                        self.series.remove(&row.id);
                        self.requested_series.remove(&row.id);
                    }
                }
                self.rows = rows;
                self.rebuild_visible();
                self.request_series()
            }
            HistoryMsg::Loaded(Err(error)) => {
                self.loading = false;
                self.status = Some(format!("history: {error}"));
                Vec::new()
            }
            HistoryMsg::SeriesLoaded(Ok(series)) => {
                for (id, values) in series {
                    self.series.insert(id, values);
                }
                Vec::new()
            }
            HistoryMsg::SeriesLoaded(Err(error)) => {
                self.status = Some(format!("sparklines: {error}"));
                Vec::new()
            }
            HistoryMsg::CompareLoaded(Ok(data)) => {
                self.compare.loading = false;
                self.compare.data = Some(data);
                Vec::new()
            }
            HistoryMsg::CompareLoaded(Err(error)) => {
                self.compare.loading = false;
                self.status = Some(format!("compare: {error}"));
                Vec::new()
            }
            HistoryMsg::Saved(Ok(message)) => {
                self.status = Some(message);
                self.loading = true;
                vec![HistoryEffect::LoadRuns]
            }
            HistoryMsg::Saved(Err(error)) => {
                self.status = Some(error);
                Vec::new()
            }
            HistoryMsg::Exported(Ok(path)) => {
                self.status = Some(format!("exported {}", path.display()));
                Vec::new()
            }
            HistoryMsg::Exported(Err(error)) => {
                self.status = Some(format!("export failed: {error}"));
                Vec::new()
            }
        }
    }
}

/// Runs one effect against the database at `db_path` (blocking; the executor calls it with
/// `spawn_blocking`) and returns the message to post back.
pub fn execute(effect: HistoryEffect, db_path: &Path) -> HistoryMsg {
    let open = || Store::open_existing(db_path).map_err(|e| e.to_string());
    match effect {
        HistoryEffect::LoadRuns => HistoryMsg::Loaded(open().and_then(|store| {
            store
                .run_summaries()
                .map(|summaries| summaries.iter().map(HistoryRow::from_summary).collect())
                .map_err(|e| e.to_string())
        })),
        HistoryEffect::LoadSeries(ids) => HistoryMsg::SeriesLoaded(open().and_then(|store| {
            ids.iter()
                .map(|&id| {
                    let run = store.get_run(id).map_err(|e| e.to_string())?;
                    let tracking_ms = store
                        .frame_timings(id)
                        .map_err(|e| e.to_string())?
                        .iter()
                        .map(|t| t.tracking_ms)
                        .collect();
                    let sensor = run.provenance.sensor.unwrap_or_default();
                    let ape = compare::ape_series(&store, id, &sensor)
                        .map_err(|e| e.to_string())?
                        .map(|series| series.errors)
                        .unwrap_or_default();
                    Ok((id, RunSeries { tracking_ms, ape }))
                })
                .collect()
        })),
        HistoryEffect::LoadCompare(rows) => HistoryMsg::CompareLoaded(
            open().and_then(|store| compare::load_compare(&store, rows).map_err(|e| e.to_string())),
        ),
        HistoryEffect::AddTag { run_ids, tag } => {
            HistoryMsg::Saved(open().and_then(|mut store| {
                for id in &run_ids {
                    store.add_tag(*id, &tag).map_err(|e| e.to_string())?;
                }
                Ok(format!("tagged {} run(s) '{tag}'", run_ids.len()))
            }))
        }
        HistoryEffect::AddNote { run_id, text } => {
            HistoryMsg::Saved(open().and_then(|mut store| {
                store.add_note(run_id, &text).map_err(|e| e.to_string())?;
                Ok(format!("note added to run {run_id}"))
            }))
        }
        HistoryEffect::WriteExport {
            file_name,
            contents,
        } => {
            let directory = db_path
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            let path = directory.join(file_name);
            HistoryMsg::Exported(
                std::fs::write(&path, contents)
                    .map(|()| path.clone())
                    .map_err(|e| format!("{}: {e}", path.display())),
            )
        }
    }
}

/// A column of the runs table: header, width, and the lowest terminal width it shows at.
struct Column {
    header: &'static str,
    width: u16,
    min_terminal_width: u16,
    sort: Option<SortColumn>,
}

const COLUMNS: &[Column] = &[
    Column {
        header: " ",
        width: 1,
        min_terminal_width: 0,
        sort: None,
    },
    Column {
        header: "id",
        width: 5,
        min_terminal_width: 0,
        sort: Some(SortColumn::Id),
    },
    Column {
        header: "dataset",
        width: 12,
        min_terminal_width: 0,
        sort: Some(SortColumn::Dataset),
    },
    Column {
        header: "sensor",
        width: 6,
        min_terminal_width: 100,
        sort: Some(SortColumn::Sensor),
    },
    Column {
        header: "methods",
        width: 21,
        min_terminal_width: 0,
        sort: Some(SortColumn::Methods),
    },
    Column {
        header: "track",
        width: 6,
        min_terminal_width: 0,
        sort: Some(SortColumn::Tracking),
    },
    Column {
        header: "median",
        width: 6,
        min_terminal_width: 100,
        sort: Some(SortColumn::TrackingMedian),
    },
    Column {
        header: "APE m",
        width: 7,
        min_terminal_width: 0,
        sort: Some(SortColumn::Ape),
    },
    Column {
        header: "status",
        width: 6,
        min_terminal_width: 0,
        sort: Some(SortColumn::Status),
    },
    Column {
        header: "date",
        width: 16,
        min_terminal_width: 100,
        sort: Some(SortColumn::Date),
    },
    Column {
        header: "trk/frame",
        width: SPARK_WIDTH as u16,
        min_terminal_width: 0,
        sort: None,
    },
    Column {
        header: "APE/pose",
        width: SPARK_WIDTH as u16,
        min_terminal_width: 110,
        sort: None,
    },
];

fn optional(value: Option<f64>, decimals: usize) -> String {
    value.map_or_else(String::new, |v| format!("{v:.decimals$}"))
}

fn status_style(status: &str) -> Style {
    match status {
        "done" => Style::default().fg(Color::Green),
        "running" | "queued" => Style::default().fg(Color::Yellow),
        "failed" | "lost" | "stale" => Style::default().fg(Color::Red),
        _ => Style::default().fg(Color::DarkGray),
    }
}

fn cells_of(state: &HistoryState, row: &HistoryRow, columns: &[&Column]) -> Vec<Span<'static>> {
    let series = state.series.get(&row.id);
    columns
        .iter()
        .map(|column| match column.header {
            " " => Span::styled(
                if state.marked_order.contains(&row.id) {
                    "●"
                } else {
                    " "
                },
                Style::default().fg(Color::Magenta),
            ),
            "id" => Span::raw(row.id.to_string()),
            "dataset" => Span::raw(row.dataset.clone()),
            "sensor" => Span::raw(row.sensor.clone()),
            "methods" => Span::raw(row.method_codes()),
            "track" => Span::raw(optional(row.tracking_mean, 1)),
            "median" => Span::raw(optional(row.tracking_median, 1)),
            "APE m" => Span::raw(optional(row.ape, 4)),
            "status" => Span::styled(row.status.clone(), status_style(&row.status)),
            "date" => Span::raw(
                format_utc(row.created_at)
                    .chars()
                    .take(16)
                    .collect::<String>(),
            ),
            "trk/frame" => Span::styled(
                series.map_or_else(String::new, |s| sparkline_text(&s.tracking_ms, SPARK_WIDTH)),
                Style::default().fg(Color::Cyan),
            ),
            // "APE/pose", the last column.
            _ => Span::styled(
                series.map_or_else(String::new, |s| sparkline_text(&s.ape, SPARK_WIDTH)),
                Style::default().fg(Color::Yellow),
            ),
        })
        .collect()
}

fn draw_input(state: &HistoryState, frame: &mut Frame, area: Rect) -> u16 {
    let (prompt, active) = match state.input_mode {
        InputMode::Filter => ("/", true),
        InputMode::Tag => ("tag: ", true),
        InputMode::Note => ("note: ", true),
        InputMode::None => ("/", false),
    };
    if !active && state.filter_text.is_empty() {
        return 0;
    }
    let text = if active {
        state.input.text.clone()
    } else {
        state.filter_text.clone()
    };
    let mut lines = vec![Line::from(vec![
        Span::styled(
            prompt,
            Style::default()
                .fg(Color::Cyan)
                .add_modifier(Modifier::BOLD),
        ),
        Span::raw(text),
    ])];
    if state.input_mode == InputMode::Filter {
        if let Some(error) = &state.filter_error {
            let indent = " ".repeat(prompt.len() + error.column.saturating_sub(1));
            lines.push(Line::from(Span::styled(
                format!("{indent}^ column {}: {}", error.column, error.message),
                Style::default().fg(Color::Red),
            )));
        }
    }
    // The error line wraps (up to three rows in all) so narrow terminals show all of it.
    let width = usize::from(area.width.max(1));
    let wrapped_rows: usize = lines
        .iter()
        .map(|line| line.width().max(1).div_ceil(width))
        .sum();
    let height = u16::try_from(wrapped_rows.min(3)).unwrap_or(1);
    let input_area = Rect {
        height: height.min(area.height),
        ..area
    };
    frame.render_widget(Paragraph::new(lines).wrap(Wrap { trim: false }), input_area);
    if active {
        let x = area.x + u16::try_from(prompt.len() + state.input.cursor).unwrap_or(0);
        if x < area.x + area.width {
            frame.set_cursor_position((x, area.y));
        }
    }
    height
}

fn draw_detail(row: &HistoryRow, frame: &mut Frame, area: Rect) {
    let mut lines = vec![
        Line::from(vec![
            Span::styled(
                format!("run {}", row.id),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!(
                "  {}  {}  {}",
                row.name,
                row.status,
                format_utc(row.created_at)
            )),
        ]),
        Line::from(format!(
            "dataset {}  sensor {}  config {}",
            if row.dataset_path.is_empty() {
                "(synthetic)"
            } else {
                &row.dataset_path
            },
            row.sensor,
            row.config_hash.as_deref().unwrap_or("—")
        )),
    ];
    let tasks: Vec<String> = TaskKind::ALL
        .iter()
        .enumerate()
        .map(|(i, task)| {
            let name = if row.method_names[i].is_empty() {
                "-"
            } else {
                &row.method_names[i]
            };
            format!(
                "{} {} ({} calls, {:.1} ms)",
                task.key(),
                name,
                row.task_totals[i].calls,
                row.task_totals[i].wall_time_s * 1e3
            )
        })
        .collect();
    lines.push(Line::from(tasks[..3].join(" · ")));
    lines.push(Line::from(tasks[3..].join(" · ")));
    lines.push(Line::from(format!(
        "frames {}  keyframes {}  map points {}  loops {}  tracking mean {} ms, median {} ms  APE {} m  RPE {}",
        optional(row.frames, 0),
        optional(row.keyframes, 0),
        optional(row.map_points, 0),
        optional(row.loops, 0),
        optional(row.tracking_mean, 2),
        optional(row.tracking_median, 2),
        optional(row.ape, 4),
        optional(row.rpe, 4),
    )));
    if let Some(error) = &row.error {
        lines.push(Line::from(Span::styled(
            format!("error: {error}"),
            Style::default().fg(Color::Red),
        )));
    }
    lines.push(Line::from(format!("tags: {}", row.tags.join(", "))));
    for note in &row.notes {
        lines.push(Line::from(format!("note: {note}")));
    }
    let log = row.out_dir.as_ref().map_or_else(
        || "—".to_string(),
        |dir| format!("{}/run.log", dir.trim_end_matches('/')),
    );
    lines.push(Line::from(format!("log: {log}")));
    frame.render_widget(
        Paragraph::new(lines).wrap(Wrap { trim: false }).block(
            Block::default()
                .borders(Borders::ALL)
                .title(" run details (Esc closes) "),
        ),
        area,
    );
}

/// Draws the History tab into `area`.
pub fn render_history(state: &HistoryState, frame: &mut Frame, area: Rect) {
    let [body, summary] = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Min(3), Constraint::Length(1)])
        .areas(area);
    let input_height = draw_input(state, frame, body);
    let body = Rect {
        y: body.y + input_height,
        height: body.height.saturating_sub(input_height),
        ..body
    };
    let (table_area, detail_area) = match state.current() {
        Some(row) if state.detail_open => {
            let [table_area, detail_area] = Layout::default()
                .direction(Direction::Vertical)
                .constraints([Constraint::Percentage(45), Constraint::Percentage(55)])
                .areas(body);
            (table_area, Some((detail_area, row)))
        }
        _ => (body, None),
    };
    if state.rows.is_empty() {
        let text = if state.loading || !state.loaded {
            "loading history…".to_string()
        } else {
            "no runs yet: configure one in tab 1 and press r".to_string()
        };
        frame.render_widget(
            Paragraph::new(text).block(Block::default().borders(Borders::ALL).title(" history ")),
            table_area,
        );
    } else {
        let mut columns: Vec<&Column> = COLUMNS
            .iter()
            .filter(|c| area.width >= c.min_terminal_width)
            .collect();
        let spacing = 1;
        while columns.len() > 2
            && columns.iter().map(|c| c.width + spacing).sum::<u16>()
                > table_area.width.saturating_sub(3)
        {
            columns.pop();
        }
        let (sort_column, descending) = if state.sort_set {
            (state.sort, state.descending)
        } else {
            (SortColumn::Id, true)
        };
        let header = Row::new(columns.iter().map(|c| {
            let arrow = if c.sort == Some(sort_column) {
                if descending {
                    "↓"
                } else {
                    "↑"
                }
            } else {
                ""
            };
            Span::styled(
                format!("{}{arrow}", c.header),
                Style::default().add_modifier(Modifier::BOLD),
            )
        }));
        let inner_rows = usize::from(table_area.height.saturating_sub(3)).max(1);
        state.viewport_rows.set(inner_rows);
        let mut offset = state.scroll_offset.get();
        if state.cursor < offset {
            offset = state.cursor;
        } else if state.cursor >= offset + inner_rows {
            offset = state.cursor + 1 - inner_rows;
        }
        offset = offset.min(state.visible.len().saturating_sub(1));
        state.scroll_offset.set(offset);
        let rows: Vec<Row> = state
            .visible
            .iter()
            .skip(offset)
            .take(inner_rows)
            .map(|&i| Row::new(cells_of(state, &state.rows[i], &columns)))
            .collect();
        let widths: Vec<Constraint> = columns
            .iter()
            .map(|c| Constraint::Length(c.width))
            .collect();
        let title = format!(" history: {} runs ", state.rows.len());
        let table = Table::new(rows, widths)
            .header(header)
            .column_spacing(spacing)
            .row_highlight_style(Style::default().add_modifier(Modifier::REVERSED))
            .highlight_symbol("▸")
            .block(Block::default().borders(Borders::ALL).title(title));
        let mut table_state = TableState::default().with_selected(Some(state.cursor - offset));
        frame.render_stateful_widget(table, table_area, &mut table_state);
    }
    if let Some((detail_area, row)) = detail_area {
        draw_detail(row, frame, detail_area);
    }
    let sort_label = if state.sort_set {
        state.sort.label()
    } else {
        "id"
    };
    let summary_text = format!(
        "{} shown · {} marked · sort {} {}",
        state.visible.len(),
        state.marked_order.len(),
        sort_label,
        if !state.sort_set || state.descending {
            "↓"
        } else {
            "↑"
        }
    );
    frame.render_widget(
        Paragraph::new(Span::styled(
            summary_text,
            Style::default().fg(Color::DarkGray),
        )),
        summary,
    );
}

/// Draws the Compare tab into `area`.
pub fn render_compare(state: &HistoryState, frame: &mut Frame, area: Rect) {
    let block = Block::default().borders(Borders::ALL).title(" compare ");
    if state.compare.loading {
        frame.render_widget(Paragraph::new("loading comparison…").block(block), area);
        return;
    }
    match &state.compare.data {
        Some(data) if !data.runs.is_empty() => compare::draw_compare(
            &CompareView {
                data,
                show_all: state.compare.show_all,
                plane: state.compare.plane,
                scroll: state.compare.scroll,
            },
            frame,
            area,
        ),
        _ => frame.render_widget(
            Paragraph::new("mark runs with Space in History (3), then open Compare (4)")
                .block(block),
            area,
        ),
    }
}

#[cfg(test)]
mod tests;
