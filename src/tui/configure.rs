//! The Configure tab: the experiment configuration as a form. A "General" section (dataset with
//! path completion and a `dataset info` preview, sensor, mode, seed, repeats, capture) and one
//! section per optimization task (backend, method, schedule and only the advanced fields that
//! apply to the chosen method and schedule). Values are edited in an [`ExperimentConfig`] through
//! its JSON form, validated by the configuration loader's own [`ExperimentConfig::validate`], and
//! the message is shown next to the field it names. Per-field "permute" toggles expand into a
//! sweep through [`expand_sweep`], with a preview of the number of runs; `r` submits.
//!
//! Pure state and messages: no file system, no clock (the app's executor does those).

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph, Wrap};
use ratatui::Frame;
use serde_json::Value;

use super::keymap::{KeyBinding, TextEdit, TextInput, TextKey};
use crate::experiment::config::{expand_sweep, GridAxis, METHOD_CHOICES};
use crate::experiment::{ConfigFileError, ExperimentConfig};
use crate::problems::TaskKind;
use crate::slam::vocabularies::{default_source_for, VocabularySource};
use crate::solver::{Method, Schedule};

/// A section of the form: the run-wide fields or one task's solver.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Section {
    /// Dataset, sensor, mode, seed, repeats, capture.
    General,
    /// One optimization task.
    Task(TaskKind),
}

impl Section {
    /// Every section in display order.
    pub fn all() -> Vec<Section> {
        std::iter::once(Section::General)
            .chain(TaskKind::ALL.into_iter().map(Section::Task))
            .collect()
    }

    /// The label in the section list.
    pub fn label(&self) -> &'static str {
        match self {
            Section::General => "general",
            Section::Task(task) => task.key(),
        }
    }
}

/// A field of the form.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FieldId {
    /// Dataset folder.
    Dataset,
    /// Sensor.
    Sensor,
    /// Execution mode.
    Mode,
    /// Seed.
    Seed,
    /// Runs per configuration.
    Repeats,
    /// Capture every task call.
    Capture,
    /// Bag-of-words vocabulary (`builtin:NAME` or a file).
    Vocabulary,
    /// Task backend.
    Backend,
    /// Task method.
    Method,
    /// Task schedule.
    Schedule,
    /// Iterations per round.
    Iterations,
    /// g2o LM λ₀.
    LambdaInit,
    /// g2o LM τ.
    Tau,
    /// Trust-region radius Δ₀ / μ₀.
    InitialRadius,
    /// g2o inner trials.
    MaxTrials,
    /// Relative cost-change tolerance.
    FunctionTolerance,
    /// Gradient tolerance.
    GradientTolerance,
    /// Step tolerance.
    ParameterTolerance,
    /// Time budget per round.
    MaxTime,
    /// Linear solver.
    LinearSolver,
    /// Robust kernel family.
    RobustKernel,
    /// Kernel width.
    KernelDelta,
    /// Numeric Jacobians of Sim3 / pose-graph edges.
    NumericJacobians,
    /// ORB-SLAM2's LM stop rule.
    OrbslamStopRule,
    /// g2o's pose-only dogleg model.
    G2oPoseOnlyDogleg,
    /// Worker threads.
    Threads,
}

/// How a field is edited.
#[derive(Clone, Debug, PartialEq)]
pub enum FieldKind {
    /// One of these JSON values (`h`/`l` cycle; `Null` shows as "default").
    Choice(Vec<Value>),
    /// Free text (a number, a list, a path), parsed as JSON when it is JSON; empty = default.
    Text,
}

impl FieldId {
    /// The label shown in the form.
    pub fn label(&self) -> &'static str {
        match self {
            FieldId::Dataset => "dataset",
            FieldId::Sensor => "sensor",
            FieldId::Mode => "mode",
            FieldId::Seed => "seed",
            FieldId::Repeats => "repeats",
            FieldId::Capture => "capture",
            FieldId::Vocabulary => "vocabulary",
            FieldId::Backend => "backend",
            FieldId::Method => "method",
            FieldId::Schedule => "schedule",
            FieldId::Iterations => "iterations",
            FieldId::LambdaInit => "lambda_init",
            FieldId::Tau => "tau",
            FieldId::InitialRadius => "initial_radius",
            FieldId::MaxTrials => "max_trials",
            FieldId::FunctionTolerance => "function_tolerance",
            FieldId::GradientTolerance => "gradient_tolerance",
            FieldId::ParameterTolerance => "parameter_tolerance",
            FieldId::MaxTime => "max_time_s",
            FieldId::LinearSolver => "linear_solver",
            FieldId::RobustKernel => "robust_kernel",
            FieldId::KernelDelta => "kernel_delta",
            FieldId::NumericJacobians => "numeric_jacobians",
            FieldId::OrbslamStopRule => "orbslam_stop_rule",
            FieldId::G2oPoseOnlyDogleg => "g2o_pose_only_dogleg_model",
            FieldId::Threads => "threads",
        }
    }

    /// How the field is edited.
    pub fn kind(&self) -> FieldKind {
        let strings = |names: &[&str]| names.iter().map(|n| Value::from(*n)).collect::<Vec<_>>();
        let optional = |names: &[&str]| {
            std::iter::once(Value::Null)
                .chain(names.iter().map(|n| Value::from(*n)))
                .collect::<Vec<_>>()
        };
        let boolean = vec![Value::Bool(false), Value::Bool(true)];
        match self {
            FieldId::Sensor => FieldKind::Choice(strings(&["auto", "mono", "rgbd", "stereo"])),
            FieldId::Mode => FieldKind::Choice(strings(&["deterministic", "concurrent"])),
            FieldId::Backend => FieldKind::Choice(strings(&["native", "ceres"])),
            FieldId::Method => FieldKind::Choice(strings(&[
                "gauss-newton",
                "levenberg-marquardt",
                "dogleg",
                "subspace-dogleg",
            ])),
            FieldId::Schedule => FieldKind::Choice(strings(&["g2o", "ceres"])),
            FieldId::LinearSolver => FieldKind::Choice(optional(&[
                "dense-cholesky",
                "sparse-cholesky",
                "dense-schur",
                "sparse-schur",
            ])),
            FieldId::RobustKernel => {
                FieldKind::Choice(optional(&["none", "huber", "cauchy", "tukey"]))
            }
            FieldId::Capture
            | FieldId::NumericJacobians
            | FieldId::OrbslamStopRule
            | FieldId::G2oPoseOnlyDogleg => FieldKind::Choice(boolean),
            _ => FieldKind::Text,
        }
    }

    /// The JSON path of the field in an [`ExperimentConfig`] (`None` for repeats, which is not
    /// part of a configuration).
    pub fn config_path(&self, section: Section) -> Option<Vec<String>> {
        let top = |name: &str| Some(vec![name.to_string()]);
        match (section, self) {
            (_, FieldId::Repeats) => None,
            (Section::General, FieldId::Dataset) => top("dataset"),
            (Section::General, FieldId::Sensor) => top("sensor"),
            (Section::General, FieldId::Mode) => top("mode"),
            (Section::General, FieldId::Seed) => top("seed"),
            (Section::General, FieldId::Capture) => top("capture"),
            (Section::General, FieldId::Vocabulary) => top("vocabulary"),
            (Section::Task(task), field) => Some(vec![
                "tasks".to_string(),
                task.key().to_string(),
                field.label().to_string(),
            ]),
            (Section::General, _) => None,
        }
    }
}

/// The fields of `section` that apply to `config` (advanced fields follow method and schedule).
pub fn fields_for(section: Section, config: &ExperimentConfig) -> Vec<FieldId> {
    let task = match section {
        Section::General => {
            return vec![
                FieldId::Dataset,
                FieldId::Sensor,
                FieldId::Mode,
                FieldId::Seed,
                FieldId::Repeats,
                FieldId::Capture,
                FieldId::Vocabulary,
            ]
        }
        Section::Task(task) => task,
    };
    let c = config.tasks.get(task);
    let mut fields = vec![
        FieldId::Backend,
        FieldId::Method,
        FieldId::Schedule,
        FieldId::Iterations,
    ];
    let g2o = c.schedule == Schedule::G2o;
    match c.method {
        Method::GaussNewton => {}
        Method::LevenbergMarquardt if g2o => {
            fields.extend([
                FieldId::LambdaInit,
                FieldId::Tau,
                FieldId::MaxTrials,
                FieldId::OrbslamStopRule,
            ]);
        }
        Method::LevenbergMarquardt => fields.push(FieldId::InitialRadius),
        Method::Dogleg | Method::SubspaceDogleg => {
            fields.push(FieldId::InitialRadius);
            if g2o {
                fields.extend([FieldId::MaxTrials, FieldId::G2oPoseOnlyDogleg]);
            }
        }
    }
    if !g2o {
        fields.extend([
            FieldId::FunctionTolerance,
            FieldId::GradientTolerance,
            FieldId::ParameterTolerance,
        ]);
    }
    fields.extend([
        FieldId::MaxTime,
        FieldId::LinearSolver,
        FieldId::RobustKernel,
    ]);
    if c.robust_kernel != Some(crate::problems::task::KernelKind::None) {
        fields.push(FieldId::KernelDelta);
    }
    if matches!(
        task,
        TaskKind::Sim3 | TaskKind::EssentialGraph | TaskKind::RotationGraph
    ) {
        fields.push(FieldId::NumericJacobians);
    }
    fields.push(FieldId::Threads);
    fields
}

/// The value at `path` of `config`'s JSON (`Null` when absent).
fn value_at(config: &ExperimentConfig, path: &[String]) -> Value {
    let mut node = serde_json::to_value(config).unwrap_or(Value::Null);
    for segment in path {
        node = match node {
            Value::Object(mut object) => object.remove(segment).unwrap_or(Value::Null),
            _ => Value::Null,
        };
    }
    node
}

/// `config` with `value` at `path` (parsed back through serde: wrong types are errors).
fn with_value(
    config: &ExperimentConfig,
    path: &[String],
    value: Value,
) -> Result<ExperimentConfig, String> {
    let mut root = serde_json::to_value(config).map_err(|e| e.to_string())?;
    let Some((last, parents)) = path.split_last() else {
        return Err("empty field path".into());
    };
    let mut node = &mut root;
    for segment in parents {
        let object = node
            .as_object_mut()
            .ok_or_else(|| format!("{segment}: not an object"))?;
        node = object
            .entry(segment.clone())
            .or_insert_with(|| Value::Object(serde_json::Map::new()));
    }
    let object = node
        .as_object_mut()
        .ok_or_else(|| format!("{last}: not an object"))?;
    if value.is_null() {
        object.remove(last);
    } else {
        object.insert(last.clone(), value);
    }
    serde_json::from_value(root).map_err(|e| e.to_string())
}

/// A JSON value shown in a form cell.
pub fn value_text(value: &Value) -> String {
    match value {
        Value::Null => "default".into(),
        Value::Bool(true) => "on".into(),
        Value::Bool(false) => "off".into(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Which pane of the tab has the focus.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ConfigurePane {
    /// The section list.
    Sections,
    /// The fields of the selected section.
    #[default]
    Fields,
}

/// What a text prompt of the tab is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PromptPurpose {
    /// Editing the selected field's value.
    EditField,
    /// Path of the configuration file to save to.
    SavePath,
    /// Path of the configuration file to load (slamopt JSON or data.json).
    LoadPath,
    /// The values a free-text field sweeps (`p` on a text field), separated by spaces.
    SweepValues,
}

/// An open text prompt.
#[derive(Clone, Debug, PartialEq)]
pub struct Prompt {
    /// What the text is for.
    pub purpose: PromptPurpose,
    /// The text being edited.
    pub input: TextInput,
    /// Completion candidates of the last Tab (path entry).
    pub candidates: Vec<String>,
}

/// What the user submits with `r`: one run, or a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Submission {
    /// The base configuration (dataset `None`: the embedded synthetic sequence).
    pub config: ExperimentConfig,
    /// Grid axes of the permuted choice fields.
    pub grid: Vec<GridAxis>,
    /// Tasks whose methods are permuted (every (method, schedule) pair).
    pub permute_methods: Vec<TaskKind>,
    /// Runs per configuration.
    pub repeats: usize,
    /// How many runs the submission makes.
    pub run_count: usize,
}

impl Submission {
    /// Whether the submission is a sweep (more than one configuration, or repeats).
    pub fn is_sweep(&self) -> bool {
        !self.grid.is_empty() || !self.permute_methods.is_empty() || self.repeats > 1
    }
}

/// The Configure tab's state.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigureState {
    /// The configuration being edited.
    pub config: ExperimentConfig,
    /// Runs per configuration.
    pub repeats: usize,
    /// Selected section.
    pub section: usize,
    /// Selected field within the section.
    pub field: usize,
    /// Focused pane.
    pub pane: ConfigurePane,
    /// Open prompt.
    pub prompt: Option<Prompt>,
    /// Text the user typed that did not parse, per field (kept to show the message).
    pub parse_errors: BTreeMap<(Section, FieldId), String>,
    /// Fields whose every choice is swept.
    pub permuted: BTreeSet<(Section, FieldId)>,
    /// Free-text fields swept over the values the user typed (`p` on a text field).
    pub swept_values: BTreeMap<(Section, FieldId), Vec<String>>,
    /// Known datasets to cycle through (`None`: the embedded synthetic sequence).
    pub dataset_choices: Vec<Option<PathBuf>>,
    /// `dataset info` of the current dataset (lines), or why there is none.
    pub dataset_preview: Vec<String>,
    /// Last message (saved, loaded, refused submit...).
    pub message: Option<String>,
    /// The file the configuration was loaded from or saved to.
    pub config_file: Option<PathBuf>,
}

impl Default for ConfigureState {
    fn default() -> Self {
        ConfigureState {
            config: ExperimentConfig::default(),
            repeats: 1,
            section: 0,
            field: 0,
            pane: ConfigurePane::Fields,
            prompt: None,
            parse_errors: BTreeMap::new(),
            permuted: BTreeSet::new(),
            swept_values: BTreeMap::new(),
            dataset_choices: vec![None],
            dataset_preview: vec![
                "embedded synthetic desk sequence (generated on first run)".into()
            ],
            message: None,
            config_file: None,
        }
    }
}

/// Messages of the Configure tab.
#[derive(Clone, Debug, PartialEq)]
pub enum ConfigureMsg {
    /// Next field (or section, when the section list has the focus).
    Down,
    /// Previous field or section.
    Up,
    /// First field.
    Top,
    /// Last field.
    Bottom,
    /// Next choice of the selected field.
    NextChoice,
    /// Previous choice of the selected field.
    PrevChoice,
    /// Open the text prompt of the selected field.
    Edit,
    /// Toggle "permute" of the selected field (sweep every choice).
    TogglePermute,
    /// Switch between the section list and the fields.
    SwitchPane,
    /// Submit the run(s).
    Submit,
    /// Prompt for a path and save the configuration there.
    Save,
    /// Prompt for a path and load a configuration from there.
    Load,
    /// A key for the open prompt.
    Text(TextKey),
    /// Completion candidates for the path prompt (from the executor).
    Completions(Vec<String>),
    /// `dataset info` text of a dataset (from the executor).
    DatasetInfo(Vec<String>),
    /// A configuration file was read (from the executor).
    Loaded(PathBuf, Result<Box<ExperimentConfig>, String>),
    /// A configuration file was written (from the executor).
    Saved(Result<PathBuf, String>),
    /// Datasets of earlier runs and presets (from the executor).
    KnownDatasets(Vec<PathBuf>),
    /// Submit the default experiment (ORB-SLAM2's methods on the embedded synthetic sequence).
    RunDefault,
}

/// Effects of the Configure tab.
#[derive(Clone, Debug, PartialEq)]
pub enum ConfigureEffect {
    /// Queue the run(s).
    Submit(Box<Submission>),
    /// Complete a path prefix.
    CompletePath(String),
    /// Summarise a dataset (`None`: the embedded synthetic one).
    DatasetInfo(Option<PathBuf>),
    /// Write `json` to `path`.
    SaveConfig {
        /// Target file.
        path: PathBuf,
        /// Pretty JSON.
        json: String,
    },
    /// Read a configuration file.
    LoadConfig(PathBuf),
}

/// The validation message of every field that has one: parse errors first, then the loader's
/// validation (which stops at the first invalid field).
pub fn field_messages(state: &ConfigureState) -> BTreeMap<(Section, FieldId), String> {
    let mut messages = state.parse_errors.clone();
    if state.repeats == 0 {
        messages.insert(
            (Section::General, FieldId::Repeats),
            "must be at least 1".into(),
        );
    }
    if let Err(ConfigFileError::Invalid { field, reason, .. }) = state.config.validate("form") {
        if let Some(key) = field_of_path(&field) {
            messages.entry(key).or_insert(reason);
        }
    }
    messages
}

/// The form field a validation path (`tasks.pose.method`, `dataset`) names.
fn field_of_path(path: &str) -> Option<(Section, FieldId)> {
    for section in Section::all() {
        let every = [
            FieldId::Dataset,
            FieldId::Sensor,
            FieldId::Mode,
            FieldId::Seed,
            FieldId::Capture,
            FieldId::Vocabulary,
            FieldId::Backend,
            FieldId::Method,
            FieldId::Schedule,
            FieldId::Iterations,
            FieldId::LambdaInit,
            FieldId::Tau,
            FieldId::InitialRadius,
            FieldId::MaxTrials,
            FieldId::FunctionTolerance,
            FieldId::GradientTolerance,
            FieldId::ParameterTolerance,
            FieldId::MaxTime,
            FieldId::LinearSolver,
            FieldId::RobustKernel,
            FieldId::KernelDelta,
            FieldId::NumericJacobians,
            FieldId::OrbslamStopRule,
            FieldId::G2oPoseOnlyDogleg,
            FieldId::Threads,
        ];
        for field in every {
            if field.config_path(section).map(|p| p.join(".")).as_deref() == Some(path) {
                return Some((section, field));
            }
        }
    }
    None
}

impl ConfigureState {
    /// The selected section.
    pub fn current_section(&self) -> Section {
        Section::all()
            .get(self.section)
            .copied()
            .unwrap_or(Section::General)
    }

    /// The fields of the selected section.
    pub fn current_fields(&self) -> Vec<FieldId> {
        fields_for(self.current_section(), &self.config)
    }

    /// The selected field.
    pub fn current_field(&self) -> Option<FieldId> {
        self.current_fields().get(self.field).copied()
    }

    /// Whether a text prompt takes the keys.
    pub fn text_input_active(&self) -> bool {
        self.prompt.is_some()
    }

    /// The text a field shows.
    pub fn field_text(&self, section: Section, field: FieldId) -> String {
        match field {
            FieldId::Repeats => self.repeats.to_string(),
            FieldId::Dataset if self.config.dataset.is_none() => "embedded synthetic desk".into(),
            FieldId::Vocabulary if self.config.vocabulary.is_none() => {
                // The embedded default dataset is rendered, like every `dataset synth` folder.
                let source = match &self.config.dataset {
                    Some(dir) => default_source_for(Some(dir)),
                    None => VocabularySource::Builtin("synthetic"),
                };
                match source {
                    VocabularySource::Builtin(name) => format!("builtin:{name} (default)"),
                    VocabularySource::File(path) => path.display().to_string(),
                }
            }
            _ => field.config_path(section).map_or_else(String::new, |path| {
                value_text(&value_at(&self.config, &path))
            }),
        }
    }

    /// The grid axes, permuted tasks and run count of the current form.
    pub fn submission(&self) -> Result<Submission, String> {
        if let Some(((section, field), message)) = field_messages(self).into_iter().next() {
            return Err(format!("{} {}: {message}", section.label(), field.label()));
        }
        let mut grid = Vec::new();
        let mut permute_methods = Vec::new();
        for &(section, field) in &self.permuted {
            if let (Section::Task(task), FieldId::Method) = (section, field) {
                permute_methods.push(task);
                continue;
            }
            let (FieldKind::Choice(values), Some(path)) =
                (field.kind(), field.config_path(section))
            else {
                continue;
            };
            let field_name = path.join(".");
            grid.push(GridAxis {
                field: field_name,
                values: values
                    .iter()
                    .filter(|v| !v.is_null())
                    .map(|v| match v {
                        Value::String(s) => s.clone(),
                        other => other.to_string(),
                    })
                    .collect(),
            });
        }
        for (&(section, field), values) in &self.swept_values {
            if let Some(path) = field.config_path(section) {
                grid.push(GridAxis {
                    field: path.join("."),
                    values: values.clone(),
                });
            }
        }
        // A permuted method implies its schedule: the schedule axis would duplicate pairs.
        grid.retain(|axis| {
            !permute_methods
                .iter()
                .any(|task| axis.field == format!("tasks.{}.schedule", task.key()))
        });
        let configs = expand_sweep(
            &self.config,
            (!grid.is_empty()).then_some(grid.as_slice()),
            &[],
        )
        .map_err(|e| e.to_string())?;
        let per_config = METHOD_CHOICES
            .len()
            .checked_pow(u32::try_from(permute_methods.len()).unwrap_or(u32::MAX))
            .unwrap_or(usize::MAX);
        let run_count = configs
            .len()
            .saturating_mul(per_config)
            .saturating_mul(self.repeats);
        Ok(Submission {
            config: self.config.clone(),
            grid,
            permute_methods,
            repeats: self.repeats,
            run_count,
        })
    }

    fn move_field(&mut self, delta: isize) {
        match self.pane {
            ConfigurePane::Sections => {
                let count = Section::all().len();
                self.section = step(self.section, delta, count);
                self.field = 0;
            }
            ConfigurePane::Fields => {
                let count = self.current_fields().len();
                self.field = step(self.field, delta, count);
            }
        }
    }

    fn cycle_choice(&mut self, delta: isize) -> Vec<ConfigureEffect> {
        let section = self.current_section();
        let Some(field) = self.current_field() else {
            return Vec::new();
        };
        if field == FieldId::Dataset {
            let count = self.dataset_choices.len();
            let index = self
                .dataset_choices
                .iter()
                .position(|d| *d == self.config.dataset)
                .unwrap_or(0);
            let next = step_wrapping(index, delta, count);
            self.config.dataset = self.dataset_choices.get(next).cloned().flatten();
            self.parse_errors.remove(&(section, field));
            return vec![ConfigureEffect::DatasetInfo(self.config.dataset.clone())];
        }
        if field == FieldId::Repeats {
            self.repeats = if delta < 0 {
                self.repeats.saturating_sub(1).max(1)
            } else {
                self.repeats + 1
            };
            return Vec::new();
        }
        let (FieldKind::Choice(values), Some(path)) = (field.kind(), field.config_path(section))
        else {
            return Vec::new();
        };
        let current = value_at(&self.config, &path);
        let index = values.iter().position(|v| *v == current).unwrap_or(0);
        let next = step_wrapping(index, delta, values.len());
        if let Some(value) = values.get(next) {
            match with_value(&self.config, &path, value.clone()) {
                Ok(config) => {
                    self.config = config;
                    self.parse_errors.remove(&(section, field));
                }
                Err(e) => {
                    self.parse_errors.insert((section, field), e);
                }
            }
        }
        // The field list may have changed (method switch): keep the cursor on this field.
        if let Some(position) = self.current_fields().iter().position(|f| *f == field) {
            self.field = position;
        }
        Vec::new()
    }

    fn apply_field_text(&mut self, text: &str) -> Vec<ConfigureEffect> {
        let section = self.current_section();
        let Some(field) = self.current_field() else {
            return Vec::new();
        };
        let key = (section, field);
        let text = text.trim();
        if field == FieldId::Repeats {
            match text.parse::<usize>() {
                Ok(n) => {
                    self.repeats = n;
                    self.parse_errors.remove(&key);
                }
                Err(_) => {
                    self.parse_errors
                        .insert(key, format!("'{text}' is not a whole number"));
                }
            }
            return Vec::new();
        }
        let Some(path) = field.config_path(section) else {
            return Vec::new();
        };
        let value = if text.is_empty() || text == "default" {
            Value::Null
        } else if field == FieldId::Dataset {
            Value::String(text.to_string())
        } else {
            serde_json::from_str(text).unwrap_or_else(|_| Value::String(text.to_string()))
        };
        match with_value(&self.config, &path, value) {
            Ok(config) => {
                self.config = config;
                self.parse_errors.remove(&key);
            }
            Err(e) => {
                self.parse_errors.insert(key, first_clause(&e));
            }
        }
        if field == FieldId::Dataset {
            if let Some(dir) = &self.config.dataset {
                if !self.dataset_choices.contains(&Some(dir.clone())) {
                    self.dataset_choices.push(Some(dir.clone()));
                }
            }
            return vec![ConfigureEffect::DatasetInfo(self.config.dataset.clone())];
        }
        Vec::new()
    }

    fn handle_text(&mut self, key: TextKey) -> Vec<ConfigureEffect> {
        let editing_dataset = self.current_field() == Some(FieldId::Dataset);
        let Some(prompt) = self.prompt.as_mut() else {
            return Vec::new();
        };
        match prompt.input.apply(key) {
            TextEdit::Editing => Vec::new(),
            TextEdit::Cancelled => {
                self.prompt = None;
                Vec::new()
            }
            TextEdit::CompletionRequested => {
                let is_path = match prompt.purpose {
                    PromptPurpose::EditField => editing_dataset,
                    PromptPurpose::SavePath | PromptPurpose::LoadPath => true,
                    PromptPurpose::SweepValues => false,
                };
                if is_path {
                    vec![ConfigureEffect::CompletePath(prompt.input.text.clone())]
                } else {
                    Vec::new()
                }
            }
            TextEdit::Submitted => {
                let purpose = prompt.purpose;
                let text = prompt.input.text.clone();
                self.prompt = None;
                match purpose {
                    PromptPurpose::EditField => self.apply_field_text(&text),
                    PromptPurpose::SweepValues => {
                        self.apply_sweep_values(&text);
                        Vec::new()
                    }
                    PromptPurpose::SavePath if !text.trim().is_empty() => {
                        vec![ConfigureEffect::SaveConfig {
                            path: PathBuf::from(text.trim()),
                            json: self.config.to_pretty_json() + "\n",
                        }]
                    }
                    PromptPurpose::LoadPath if !text.trim().is_empty() => {
                        vec![ConfigureEffect::LoadConfig(PathBuf::from(text.trim()))]
                    }
                    _ => Vec::new(),
                }
            }
        }
    }

    /// Sweeps the selected text field over the space-separated values of `text` (JSON values:
    /// `5 10 20`, `[5,10] [3,6]`, `1e-5 1e-3`); each must give a valid configuration, else
    /// the message names the first that does not and nothing is swept. No values: no sweep.
    fn apply_sweep_values(&mut self, text: &str) {
        let section = self.current_section();
        let Some(field) = self.current_field() else {
            return;
        };
        let Some(path) = field.config_path(section) else {
            return;
        };
        let values: Vec<String> = text.split_whitespace().map(str::to_string).collect();
        if values.is_empty() {
            self.swept_values.remove(&(section, field));
            return;
        }
        let axis = GridAxis {
            field: path.join("."),
            values: values.clone(),
        };
        match expand_sweep(&self.config, Some(std::slice::from_ref(&axis)), &[]) {
            Ok(_) => {
                self.message = Some(format!(
                    "{} sweeps {} value(s)",
                    field.label(),
                    values.len()
                ));
                self.swept_values.insert((section, field), values);
            }
            Err(error) => self.message = Some(format!("not swept: {error}")),
        }
    }

    fn completions(&mut self, candidates: Vec<String>) {
        let Some(prompt) = self.prompt.as_mut() else {
            return;
        };
        if let Some(prefix) = common_prefix(&candidates) {
            if prefix.chars().count() > prompt.input.text.chars().count() {
                prompt.input = TextInput::with_text(&prefix);
            }
        }
        prompt.candidates = candidates;
    }

    /// Applies one message.
    pub fn update(&mut self, msg: ConfigureMsg) -> Vec<ConfigureEffect> {
        match msg {
            ConfigureMsg::Down => self.move_field(1),
            ConfigureMsg::Up => self.move_field(-1),
            ConfigureMsg::Top => self.move_field(isize::MIN / 2),
            ConfigureMsg::Bottom => self.move_field(isize::MAX / 2),
            ConfigureMsg::NextChoice => return self.cycle_choice(1),
            ConfigureMsg::PrevChoice => return self.cycle_choice(-1),
            ConfigureMsg::SwitchPane => {
                self.pane = match self.pane {
                    ConfigurePane::Sections => ConfigurePane::Fields,
                    ConfigurePane::Fields => ConfigurePane::Sections,
                }
            }
            ConfigureMsg::Edit => {
                if self.pane == ConfigurePane::Sections {
                    self.pane = ConfigurePane::Fields;
                    return Vec::new();
                }
                let section = self.current_section();
                if let Some(field) = self.current_field() {
                    let text = match field {
                        FieldId::Dataset => self
                            .config
                            .dataset
                            .as_ref()
                            .map_or_else(String::new, |d| d.display().to_string()),
                        _ => {
                            let shown = self.field_text(section, field);
                            if shown == "default" {
                                String::new()
                            } else {
                                shown
                            }
                        }
                    };
                    self.prompt = Some(Prompt {
                        purpose: PromptPurpose::EditField,
                        input: TextInput::with_text(&text),
                        candidates: Vec::new(),
                    });
                }
            }
            ConfigureMsg::TogglePermute => {
                let section = self.current_section();
                if let Some(field) = self.current_field() {
                    let swept = field.config_path(section).is_some();
                    match field.kind() {
                        _ if !swept => {
                            self.message = Some(format!("{} cannot be swept", field.label()));
                        }
                        FieldKind::Choice(_) => {
                            if !self.permuted.remove(&(section, field)) {
                                self.permuted.insert((section, field));
                            }
                        }
                        FieldKind::Text => {
                            if self.swept_values.remove(&(section, field)).is_none() {
                                self.prompt = Some(Prompt {
                                    purpose: PromptPurpose::SweepValues,
                                    input: TextInput::with_text(""),
                                    candidates: Vec::new(),
                                });
                            }
                        }
                    }
                }
            }
            ConfigureMsg::Submit => match self.submission() {
                Ok(submission) => {
                    self.message = Some(format!("queued {} run(s)", submission.run_count));
                    return vec![ConfigureEffect::Submit(Box::new(submission))];
                }
                Err(reason) => self.message = Some(format!("cannot submit: {reason}")),
            },
            ConfigureMsg::Save => {
                let text = self
                    .config_file
                    .as_ref()
                    .map_or_else(|| "slamopt-config.json".into(), |p| p.display().to_string());
                self.prompt = Some(Prompt {
                    purpose: PromptPurpose::SavePath,
                    input: TextInput::with_text(&text),
                    candidates: Vec::new(),
                });
            }
            ConfigureMsg::Load => {
                self.prompt = Some(Prompt {
                    purpose: PromptPurpose::LoadPath,
                    input: TextInput::default(),
                    candidates: Vec::new(),
                });
            }
            ConfigureMsg::Text(key) => return self.handle_text(key),
            ConfigureMsg::Completions(candidates) => self.completions(candidates),
            ConfigureMsg::DatasetInfo(lines) => self.dataset_preview = lines,
            ConfigureMsg::Loaded(path, result) => match result {
                Ok(config) => {
                    self.config = *config;
                    self.parse_errors.clear();
                    self.permuted.clear();
                    self.swept_values.clear();
                    self.field = 0;
                    self.message = Some(format!("loaded {}", path.display()));
                    self.config_file = Some(path);
                    return vec![ConfigureEffect::DatasetInfo(self.config.dataset.clone())];
                }
                Err(e) => self.message = Some(format!("load failed: {e}")),
            },
            ConfigureMsg::Saved(result) => match result {
                Ok(path) => {
                    self.message = Some(format!("saved {}", path.display()));
                    self.config_file = Some(path);
                }
                Err(e) => self.message = Some(format!("save failed: {e}")),
            },
            ConfigureMsg::RunDefault => {
                let defaults = ConfigureState::default();
                if let Ok(submission) = defaults.submission() {
                    self.message = Some("queued the default experiment".into());
                    return vec![ConfigureEffect::Submit(Box::new(submission))];
                }
            }
            ConfigureMsg::KnownDatasets(dirs) => {
                for dir in dirs {
                    if !self.dataset_choices.contains(&Some(dir.clone())) {
                        self.dataset_choices.push(Some(dir));
                    }
                }
            }
        }
        Vec::new()
    }

    /// The tab's key table.
    pub fn bindings() -> &'static [KeyBinding<ConfigureMsg>] {
        CONFIGURE_BINDINGS
    }
}

fn first_clause(text: &str) -> String {
    text.split(" at line ").next().unwrap_or(text).to_string()
}

fn step(index: usize, delta: isize, count: usize) -> usize {
    if count == 0 {
        return 0;
    }
    let max = count - 1;
    let moved = index as isize + delta.clamp(-(count as isize), count as isize);
    moved.clamp(0, max as isize) as usize
}

fn step_wrapping(index: usize, delta: isize, count: usize) -> usize {
    if count == 0 {
        return 0;
    }
    (index as isize + delta).rem_euclid(count as isize) as usize
}

/// The longest common prefix of `candidates` (`None` when there are none).
pub fn common_prefix(candidates: &[String]) -> Option<String> {
    let first = candidates.first()?;
    let mut prefix: &str = first;
    for candidate in &candidates[1..] {
        while !candidate.starts_with(prefix) {
            let mut chars = prefix.chars();
            chars.next_back();
            prefix = chars.as_str();
        }
    }
    Some(prefix.to_string())
}

const CONFIGURE_BINDINGS: &[KeyBinding<ConfigureMsg>] = &[
    KeyBinding {
        keys: &["j", "Down"],
        description: "next field",
        in_footer: false,
        message: ConfigureMsg::Down,
    },
    KeyBinding {
        keys: &["k", "Up"],
        description: "previous field",
        in_footer: false,
        message: ConfigureMsg::Up,
    },
    KeyBinding {
        keys: &["g g", "Home"],
        description: "first field",
        in_footer: false,
        message: ConfigureMsg::Top,
    },
    KeyBinding {
        keys: &["G", "End"],
        description: "last field",
        in_footer: false,
        message: ConfigureMsg::Bottom,
    },
    KeyBinding {
        keys: &["l", "Right"],
        description: "next choice",
        in_footer: true,
        message: ConfigureMsg::NextChoice,
    },
    KeyBinding {
        keys: &["h", "Left"],
        description: "previous choice",
        in_footer: false,
        message: ConfigureMsg::PrevChoice,
    },
    KeyBinding {
        keys: &["Enter"],
        description: "edit value",
        in_footer: true,
        message: ConfigureMsg::Edit,
    },
    KeyBinding {
        keys: &["p"],
        description: "sweep field (choices: all; text: values typed)",
        in_footer: true,
        message: ConfigureMsg::TogglePermute,
    },
    KeyBinding {
        keys: &["r"],
        description: "submit run(s)",
        in_footer: true,
        message: ConfigureMsg::Submit,
    },
    KeyBinding {
        keys: &["d"],
        description: "run the default experiment",
        in_footer: false,
        message: ConfigureMsg::RunDefault,
    },
    KeyBinding {
        keys: &["S"],
        description: "save config JSON",
        in_footer: false,
        message: ConfigureMsg::Save,
    },
    KeyBinding {
        keys: &["L"],
        description: "load config JSON / data.json",
        in_footer: false,
        message: ConfigureMsg::Load,
    },
];

/// Draws the Configure tab.
pub fn render_configure(state: &ConfigureState, frame: &mut Frame, area: Rect) {
    let compact = area.width < 100;
    let preview_height = if compact { 5 } else { 9 };
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Min(5), Constraint::Length(preview_height)])
        .split(area);
    let columns = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Length(20), Constraint::Min(20)])
        .split(rows[0]);
    let focus = |pane: ConfigurePane| {
        if state.pane == pane {
            Style::default().fg(Color::Cyan)
        } else {
            Style::default()
        }
    };
    let section_lines: Vec<Line> = Section::all()
        .iter()
        .enumerate()
        .map(|(i, section)| {
            let summary = match section {
                Section::General => String::new(),
                Section::Task(task) => {
                    let c = state.config.tasks.get(*task);
                    format!(" {}", crate::experiment::config::short_method(c.method))
                }
            };
            let text = format!("{}{summary}", section.label());
            let style = if i == state.section {
                Style::default().add_modifier(Modifier::REVERSED)
            } else {
                Style::default()
            };
            Line::from(Span::styled(text, style))
        })
        .collect();
    frame.render_widget(
        Paragraph::new(section_lines).block(
            Block::default()
                .borders(Borders::ALL)
                .border_style(focus(ConfigurePane::Sections))
                .title("sections"),
        ),
        columns[0],
    );

    let section = state.current_section();
    let messages = field_messages(state);
    let label_width = if compact { 18 } else { 28 };
    let mut field_lines: Vec<Line> = Vec::new();
    for (i, field) in state.current_fields().iter().enumerate() {
        let key = (section, *field);
        let marker = if state.permuted.contains(&key) || state.swept_values.contains_key(&key) {
            "[p]"
        } else {
            "   "
        };
        let value = match &state.prompt {
            Some(prompt)
                if i == state.field
                    && matches!(
                        prompt.purpose,
                        PromptPurpose::EditField | PromptPurpose::SweepValues
                    ) =>
            {
                format!("{}▏", prompt.input.text)
            }
            _ => match state.swept_values.get(&key) {
                Some(values) => format!("sweep {}", values.join(" ")),
                None => state.field_text(section, *field),
            },
        };
        let selected = i == state.field && state.pane == ConfigurePane::Fields;
        let mut spans = vec![
            Span::styled(
                format!("{:<label_width$}", field.label()),
                if selected {
                    Style::default().add_modifier(Modifier::REVERSED)
                } else {
                    Style::default()
                },
            ),
            Span::styled(marker, Style::default().fg(Color::Magenta)),
            Span::styled(
                value,
                if matches!(field.kind(), FieldKind::Choice(_)) {
                    Style::default().fg(Color::Yellow)
                } else {
                    Style::default()
                },
            ),
        ];
        if let Some(message) = messages.get(&key) {
            spans.push(Span::styled(
                format!("  ✗ {message}"),
                Style::default().fg(Color::Red),
            ));
        }
        field_lines.push(Line::from(spans));
    }
    let title = match section {
        Section::General => "run".to_string(),
        Section::Task(task) => format!("task {}", task.key()),
    };
    frame.render_widget(
        Paragraph::new(field_lines).block(
            Block::default()
                .borders(Borders::ALL)
                .border_style(focus(ConfigurePane::Fields))
                .title(title),
        ),
        columns[1],
    );

    let mut preview: Vec<Line> = Vec::new();
    match state.submission() {
        Ok(s) if s.is_sweep() => preview.push(Line::from(Span::styled(
            format!(
                "sweep: {} run(s) ({} permuted field(s), {} repeat(s)) — r to queue",
                s.run_count,
                state.permuted.len() + state.swept_values.len(),
                s.repeats
            ),
            Style::default().fg(Color::Green),
        ))),
        Ok(_) => preview.push(Line::from(Span::styled(
            format!("1 run: {} — r to queue", state.config.method_summary()),
            Style::default().fg(Color::Green),
        ))),
        Err(e) => preview.push(Line::from(Span::styled(
            format!("not ready: {e}"),
            Style::default().fg(Color::Red),
        ))),
    }
    if let Some(prompt) = &state.prompt {
        let what = match prompt.purpose {
            PromptPurpose::EditField => "value",
            PromptPurpose::SavePath => "save to",
            PromptPurpose::LoadPath => "load from",
            PromptPurpose::SweepValues => "sweep values (space-separated JSON, e.g. 5 10 20)",
        };
        preview.push(Line::from(format!("{what}: {}▏", prompt.input.text)));
        if !prompt.candidates.is_empty() {
            preview.push(Line::from(Span::styled(
                prompt.candidates.join("  "),
                Style::default().fg(Color::DarkGray),
            )));
        }
    }
    preview.extend(state.dataset_preview.iter().map(|l| Line::from(l.clone())));
    frame.render_widget(
        Paragraph::new(preview)
            .wrap(Wrap { trim: false })
            .block(Block::default().borders(Borders::ALL).title("preview")),
        rows[1],
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn select(state: &mut ConfigureState, section: Section, field: FieldId) {
        state.section = Section::all()
            .iter()
            .position(|s| *s == section)
            .expect("section exists");
        state.field = state
            .current_fields()
            .iter()
            .position(|f| *f == field)
            .expect("field shown");
        state.pane = ConfigurePane::Fields;
    }

    #[test]
    fn advanced_fields_follow_method_and_schedule() {
        let mut state = ConfigureState::default();
        select(&mut state, Section::Task(TaskKind::Pose), FieldId::Method);
        // LM / g2o shows λ₀, τ and the stop rule; no Ceres tolerances.
        let fields = state.current_fields();
        assert!(fields.contains(&FieldId::LambdaInit) && fields.contains(&FieldId::Tau));
        assert!(!fields.contains(&FieldId::FunctionTolerance));
        // Next choice after levenberg-marquardt is dogleg: radius appears, λ₀ disappears.
        state.update(ConfigureMsg::NextChoice);
        assert_eq!(state.config.tasks.pose.method, Method::Dogleg);
        let fields = state.current_fields();
        assert!(fields.contains(&FieldId::InitialRadius));
        assert!(!fields.contains(&FieldId::LambdaInit));
        assert_eq!(state.current_field(), Some(FieldId::Method));
        // Ceres schedule: tolerances appear.
        select(&mut state, Section::Task(TaskKind::Pose), FieldId::Schedule);
        state.update(ConfigureMsg::NextChoice);
        assert_eq!(state.config.tasks.pose.schedule, Schedule::Ceres);
        assert!(state.current_fields().contains(&FieldId::GradientTolerance));
    }

    #[test]
    fn validation_message_sits_next_to_the_field_it_names() {
        let mut state = ConfigureState::default();
        select(
            &mut state,
            Section::Task(TaskKind::LocalBa),
            FieldId::Method,
        );
        // subspace-dogleg with the g2o schedule is refused by the loader's validation.
        state.update(ConfigureMsg::PrevChoice); // gauss-newton
        state.update(ConfigureMsg::PrevChoice); // subspace-dogleg (wraps)
        assert_eq!(state.config.tasks.local_ba.method, Method::SubspaceDogleg);
        let messages = field_messages(&state);
        let message = messages
            .get(&(Section::Task(TaskKind::LocalBa), FieldId::Method))
            .expect("message on local_ba.method");
        assert!(message.contains("ceres"), "{message}");
        assert!(state.submission().is_err());
        let effects = state.update(ConfigureMsg::Submit);
        assert!(effects.is_empty());
        assert!(state
            .message
            .as_deref()
            .is_some_and(|m| m.contains("cannot submit")));
    }

    #[test]
    fn p_on_a_text_field_sweeps_the_values_typed() {
        let mut state = ConfigureState::default();
        let type_and_submit = |state: &mut ConfigureState, text: &str| {
            for c in text.chars() {
                state.update(ConfigureMsg::Text(TextKey::Char(c)));
            }
            state.update(ConfigureMsg::Text(TextKey::Submit));
        };
        select(
            &mut state,
            Section::Task(TaskKind::LocalBa),
            FieldId::Iterations,
        );
        state.update(ConfigureMsg::TogglePermute);
        assert!(state.text_input_active(), "p opens the values prompt");
        type_and_submit(&mut state, "[5,10] [3,6]  [2,4]");
        let key = (Section::Task(TaskKind::LocalBa), FieldId::Iterations);
        assert_eq!(state.swept_values[&key], vec!["[5,10]", "[3,6]", "[2,4]"]);
        select(&mut state, Section::Task(TaskKind::Pose), FieldId::Tau);
        state.update(ConfigureMsg::TogglePermute);
        type_and_submit(&mut state, "1e-5 1e-3");
        let submission = state.submission().expect("valid");
        assert_eq!(submission.run_count, 6);
        let fields: Vec<&str> = submission.grid.iter().map(|a| a.field.as_str()).collect();
        assert!(
            fields.contains(&"tasks.local_ba.iterations") && fields.contains(&"tasks.pose.tau")
        );
        // A value the configuration refuses sweeps nothing and says why.
        select(&mut state, Section::Task(TaskKind::Sim3), FieldId::Tau);
        state.update(ConfigureMsg::TogglePermute);
        type_and_submit(&mut state, "1e-3 abc");
        assert!(state
            .message
            .as_deref()
            .is_some_and(|m| m.starts_with("not swept")));
        assert_eq!(state.swept_values.len(), 2);
        // p again on a swept field removes its sweep.
        select(&mut state, Section::Task(TaskKind::Pose), FieldId::Tau);
        state.update(ConfigureMsg::TogglePermute);
        assert!(!state.text_input_active());
        assert_eq!(state.submission().expect("valid").run_count, 3);
    }

    #[test]
    fn text_fields_parse_or_keep_a_message() {
        let mut state = ConfigureState::default();
        select(&mut state, Section::Task(TaskKind::Pose), FieldId::Tau);
        state.update(ConfigureMsg::Edit);
        assert!(state.text_input_active());
        for c in "abc".chars() {
            state.update(ConfigureMsg::Text(TextKey::Char(c)));
        }
        state.update(ConfigureMsg::Text(TextKey::Submit));
        assert!(!state.text_input_active());
        assert!(field_messages(&state).contains_key(&(Section::Task(TaskKind::Pose), FieldId::Tau)));
        state.update(ConfigureMsg::Edit);
        for _ in 0..3 {
            state.update(ConfigureMsg::Text(TextKey::Backspace));
        }
        for c in "-1".chars() {
            state.update(ConfigureMsg::Text(TextKey::Char(c)));
        }
        state.update(ConfigureMsg::Text(TextKey::Submit));
        assert_eq!(state.config.tasks.pose.tau, Some(-1.0));
        let messages = field_messages(&state);
        let message = messages
            .get(&(Section::Task(TaskKind::Pose), FieldId::Tau))
            .expect("validation message");
        assert!(message.contains("positive"), "{message}");
        state.update(ConfigureMsg::Edit);
        state.update(ConfigureMsg::Text(TextKey::Home));
        state.update(ConfigureMsg::Text(TextKey::Delete));
        state.update(ConfigureMsg::Text(TextKey::Submit));
        assert_eq!(state.config.tasks.pose.tau, Some(1.0));
        assert!(field_messages(&state).is_empty());
        // Cancel leaves the value alone.
        state.update(ConfigureMsg::Edit);
        state.update(ConfigureMsg::Text(TextKey::Char('9')));
        state.update(ConfigureMsg::Text(TextKey::Cancel));
        assert_eq!(state.config.tasks.pose.tau, Some(1.0));
    }

    #[test]
    fn permute_toggles_expand_into_a_sweep_count() {
        let mut state = ConfigureState::default();
        assert_eq!(state.submission().expect("valid").run_count, 1);
        select(&mut state, Section::Task(TaskKind::Pose), FieldId::Method);
        state.update(ConfigureMsg::TogglePermute);
        select(&mut state, Section::General, FieldId::Mode);
        state.update(ConfigureMsg::TogglePermute);
        select(&mut state, Section::General, FieldId::Repeats);
        state.update(ConfigureMsg::NextChoice);
        assert_eq!(state.repeats, 2);
        let submission = state.submission().expect("valid");
        assert_eq!(submission.permute_methods, vec![TaskKind::Pose]);
        assert_eq!(submission.grid.len(), 1);
        assert_eq!(submission.run_count, 7 * 2 * 2);
        assert!(submission.is_sweep());
        // Repeats has no choices: the toggle refuses with a message.
        state.update(ConfigureMsg::TogglePermute);
        assert!(state
            .message
            .as_deref()
            .is_some_and(|m| m.contains("repeats")));
        let effects = state.update(ConfigureMsg::Submit);
        assert!(matches!(effects.as_slice(), [ConfigureEffect::Submit(s)] if s.run_count == 28));
        // Toggling again removes the axis.
        select(&mut state, Section::General, FieldId::Mode);
        state.update(ConfigureMsg::TogglePermute);
        assert_eq!(state.submission().expect("valid").run_count, 14);
    }

    #[test]
    fn dataset_choices_completion_and_preview_effects() {
        let mut state = ConfigureState::default();
        state.update(ConfigureMsg::KnownDatasets(vec![PathBuf::from("/data/a")]));
        select(&mut state, Section::General, FieldId::Dataset);
        let effects = state.update(ConfigureMsg::NextChoice);
        assert_eq!(state.config.dataset, Some(PathBuf::from("/data/a")));
        assert_eq!(
            effects,
            vec![ConfigureEffect::DatasetInfo(Some(PathBuf::from("/data/a")))]
        );
        state.update(ConfigureMsg::Edit);
        let effects = state.update(ConfigureMsg::Text(TextKey::Tab));
        assert_eq!(
            effects,
            vec![ConfigureEffect::CompletePath("/data/a".into())]
        );
        state.update(ConfigureMsg::Completions(vec![
            "/data/abc/".into(),
            "/data/abd/".into(),
        ]));
        assert_eq!(
            state.prompt.as_ref().map(|p| p.input.text.as_str()),
            Some("/data/ab")
        );
        state.update(ConfigureMsg::DatasetInfo(vec!["tum, 100 frames".into()]));
        assert_eq!(state.dataset_preview, vec!["tum, 100 frames".to_string()]);
        let effects = state.update(ConfigureMsg::Text(TextKey::Submit));
        assert_eq!(state.config.dataset, Some(PathBuf::from("/data/ab")));
        assert_eq!(
            effects,
            vec![ConfigureEffect::DatasetInfo(Some(PathBuf::from(
                "/data/ab"
            )))]
        );
    }

    #[test]
    fn save_and_load_go_through_prompts_and_effects() {
        let mut state = ConfigureState::default();
        state.update(ConfigureMsg::Save);
        let effects = state.update(ConfigureMsg::Text(TextKey::Submit));
        match effects.as_slice() {
            [ConfigureEffect::SaveConfig { path, json }] => {
                assert_eq!(path, &PathBuf::from("slamopt-config.json"));
                let back = ExperimentConfig::from_json_str(json, "saved").expect("loads back");
                assert_eq!(back, state.config);
            }
            other => panic!("unexpected effects {other:?}"),
        }
        state.update(ConfigureMsg::Saved(Ok(PathBuf::from("x.json"))));
        assert_eq!(state.config_file, Some(PathBuf::from("x.json")));
        state.update(ConfigureMsg::Saved(Err("denied".into())));
        assert!(state
            .message
            .as_deref()
            .is_some_and(|m| m.contains("denied")));
        state.update(ConfigureMsg::Load);
        for c in "d.json".chars() {
            state.update(ConfigureMsg::Text(TextKey::Char(c)));
        }
        let effects = state.update(ConfigureMsg::Text(TextKey::Submit));
        assert_eq!(
            effects,
            vec![ConfigureEffect::LoadConfig(PathBuf::from("d.json"))]
        );
        let mut loaded = ExperimentConfig::default();
        loaded.tasks.sim3.method = Method::Dogleg;
        state.update(ConfigureMsg::Loaded(
            PathBuf::from("d.json"),
            Ok(Box::new(loaded.clone())),
        ));
        assert_eq!(state.config, loaded);
        state.update(ConfigureMsg::Loaded(
            PathBuf::from("e.json"),
            Err("bad".into()),
        ));
        assert_eq!(state.config, loaded);
        assert!(state.message.as_deref().is_some_and(|m| m.contains("bad")));
    }

    #[test]
    fn navigation_moves_within_bounds_and_switches_panes() {
        let mut state = ConfigureState::default();
        state.update(ConfigureMsg::Up);
        assert_eq!(state.field, 0);
        state.update(ConfigureMsg::Bottom);
        assert_eq!(state.field, state.current_fields().len() - 1);
        state.update(ConfigureMsg::Top);
        assert_eq!(state.field, 0);
        state.update(ConfigureMsg::Down);
        assert_eq!(state.field, 1);
        state.update(ConfigureMsg::SwitchPane);
        assert_eq!(state.pane, ConfigurePane::Sections);
        state.update(ConfigureMsg::Down);
        assert_eq!(state.current_section(), Section::Task(TaskKind::Pose));
        assert_eq!(state.field, 0);
        state.update(ConfigureMsg::Edit);
        assert_eq!(state.pane, ConfigurePane::Fields);
    }
}
