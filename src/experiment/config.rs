//! The experiment configuration: what one run does (dataset, sensor, ORB settings overrides,
//! execution mode, seed, capture, and the solver configuration of each of the six tasks), read
//! from slamopt's JSON or from the published ComparisonFramework `data.json` shape; its
//! canonical form and hash (for deduplication in the store); and the sweep expansion
//! (`--grid`, `--permute-methods`) into a list of configurations.
//!
//! Every error names the file and the field (`tasks.local_ba.method`, `dataset`,
//! `PoseOptimization.main[1]`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::problems::{Backend, TaskConfigs, TaskKind, TaskSolverConfig};
pub use crate::slam::loop_detection::{LoopDetectionOptions, LoopKeyframeChoice};
pub use crate::slam::tracking::TrackingOptions;
use crate::solver::{Method, Schedule};

/// Which sensor configuration a run uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensorChoice {
    /// The dataset's default (RGB-D when a TUM folder has depth, stereo with two cameras, else
    /// monocular).
    #[default]
    Auto,
    /// Monocular.
    Mono,
    /// RGB-D.
    Rgbd,
    /// Stereo.
    Stereo,
}

/// How tracking, local mapping and loop closing are scheduled: the SLAM system's own mode
/// (`deterministic` or `concurrent` in JSON).
pub use crate::slam::system::ExecutionMode;

/// Overrides of the ORB extractor settings of the dataset's settings file; absent fields keep
/// the file's values.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SettingsOverrides {
    /// `ORBextractor.nFeatures`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orb_features: Option<usize>,
    /// `ORBextractor.nLevels`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pyramid_levels: Option<usize>,
    /// `ORBextractor.scaleFactor`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale_factor: Option<f64>,
    /// `ORBextractor.iniThFAST`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fast_initial_threshold: Option<u32>,
    /// `ORBextractor.minThFAST`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fast_min_threshold: Option<u32>,
}

/// The configuration of one run. Every field is optional in JSON; unknown fields are errors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Dataset folder; `None`: the embedded synthetic sequence.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dataset: Option<PathBuf>,
    /// Sensor configuration.
    pub sensor: SensorChoice,
    /// ORB settings overrides.
    pub settings: SettingsOverrides,
    /// Execution mode.
    pub mode: ExecutionMode,
    /// Seed of every RNG of the run (RANSAC...).
    pub seed: u64,
    /// Write one problem file per task call (`captures/`).
    pub capture: bool,
    /// Solver configuration per task.
    pub tasks: TaskConfigs,
    /// Run loop closing (JSON `"loop_closing"`, default true; written only when false, so the
    /// canonical form and hash of configurations from before the field are unchanged).
    #[serde(skip_serializing_if = "is_true")]
    pub loop_closing: bool,
    /// Run the `rotation_graph` task as each loop's essential-graph initialiser (default
    /// false; written only when true).
    #[serde(skip_serializing_if = "is_false")]
    pub rotation_graph: bool,
    /// The bag-of-words vocabulary: absent for the default (`builtin:real`), `builtin:NAME`
    /// for another built-in one, else a file in slamopt's binary or DBoW2's text format
    /// ([`crate::slam::vocabularies`]). Written only when set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vocabulary: Option<String>,
    /// Depth below the vocabulary's root of the direct index BoW-guided matching groups
    /// features by: absent for the vocabulary's own (ORB-SLAM2's 2 for `builtin:real` and
    /// every file, 1 for `builtin:synthetic`; see [`crate::slam::vocabularies`]). Written only
    /// when set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub direct_index_depth: Option<u32>,
    /// Loop-detection choices (`{"consistency": 3, "revisit_after_s": null}` =
    /// ORB-SLAM2's, the default; written only when different).
    #[serde(skip_serializing_if = "LoopDetectionOptions::is_default")]
    pub loop_detection: LoopDetectionOptions,
    /// Tracking choices (`{"mono_init_min_points": 100}` = ORB-SLAM2's, the default; written
    /// only when different).
    #[serde(skip_serializing_if = "TrackingOptions::is_default")]
    pub tracking: TrackingOptions,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        ExperimentConfig {
            dataset: None,
            sensor: SensorChoice::default(),
            settings: SettingsOverrides::default(),
            mode: ExecutionMode::default(),
            seed: 0,
            capture: false,
            tasks: TaskConfigs::default(),
            loop_closing: true,
            rotation_graph: false,
            vocabulary: None,
            direct_index_depth: None,
            loop_detection: LoopDetectionOptions::default(),
            tracking: TrackingOptions::default(),
        }
    }
}

fn is_true(value: &bool) -> bool {
    *value
}

fn is_false(value: &bool) -> bool {
    !*value
}

/// An error reading or validating a configuration; names the file and the field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Not valid JSON, or a field of the wrong type or name.
    #[error("{source_name}: {field}{message} (line {line}, column {column})", field = field_prefix(.field))]
    Json {
        /// File name (or `--grid`).
        source_name: String,
        /// The field path, when known.
        field: Option<String>,
        /// serde's message.
        message: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
    },
    /// A value out of range or inconsistent.
    #[error("{source_name}: {field}: {reason}")]
    Invalid {
        /// File name (or `--grid`).
        source_name: String,
        /// The field path (`tasks.pose.method`).
        field: String,
        /// Why.
        reason: String,
    },
}

fn field_prefix(field: &Option<String>) -> String {
    field
        .as_ref()
        .filter(|f| !f.is_empty() && f.as_str() != ".")
        .map(|f| format!("{f}: "))
        .unwrap_or_default()
}

impl ConfigFileError {
    /// Every configuration error is bad input (exit status 2).
    pub fn is_bad_input(&self) -> bool {
        true
    }

    fn invalid(source_name: &str, field: impl Into<String>, reason: impl Into<String>) -> Self {
        ConfigFileError::Invalid {
            source_name: source_name.to_string(),
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// The top-level keys of ComparisonFramework's `data.json` and the task each one configures.
pub const DATA_JSON_KEYS: [(&str, TaskKind); 4] = [
    ("PoseOptimization", TaskKind::Pose),
    ("LocalBundleAdjustment", TaskKind::LocalBa),
    ("Sim3Optimization", TaskKind::Sim3),
    ("EssentialGraphOptimization", TaskKind::EssentialGraph),
];

/// The (method, schedule) pairs `--permute-methods` goes through for each task: every
/// combination the native backend supports.
pub const METHOD_CHOICES: [(Method, Schedule); 7] = [
    (Method::GaussNewton, Schedule::G2o),
    (Method::LevenbergMarquardt, Schedule::G2o),
    (Method::Dogleg, Schedule::G2o),
    (Method::GaussNewton, Schedule::Ceres),
    (Method::LevenbergMarquardt, Schedule::Ceres),
    (Method::Dogleg, Schedule::Ceres),
    (Method::SubspaceDogleg, Schedule::Ceres),
];

/// The canonical form of a configuration: its JSON with sorted keys and defaults filled, without
/// `dataset` and `seed` (recorded per run), and the FNV-1a 64 hash of that text.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CanonicalConfig {
    /// Canonical JSON.
    pub json: String,
    /// 16 lowercase hex digits.
    pub hash: String,
}

/// FNV-1a 64-bit hash of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for &byte in bytes {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

/// Deserializes `T` from `text`, with errors naming the field path, line and column.
fn deserialize_text<T: serde::de::DeserializeOwned>(
    text: &str,
    source_name: &str,
) -> Result<T, ConfigFileError> {
    let mut deserializer = serde_json::Deserializer::from_str(text);
    let result: Result<T, _> = serde_path_to_error::deserialize(&mut deserializer);
    let value = result.map_err(|error| {
        let field = error.path().to_string();
        let inner = error.inner();
        ConfigFileError::Json {
            source_name: source_name.to_string(),
            field: Some(field),
            message: inner
                .to_string()
                .split(" at line ")
                .next()
                .unwrap_or("")
                .to_string(),
            line: inner.line(),
            column: inner.column(),
        }
    })?;
    deserializer
        .end()
        .map_err(|e| json_error(source_name, &e))?;
    Ok(value)
}

fn json_error(source_name: &str, error: &serde_json::Error) -> ConfigFileError {
    ConfigFileError::Json {
        source_name: source_name.to_string(),
        field: None,
        message: error
            .to_string()
            .split(" at line ")
            .next()
            .unwrap_or("")
            .to_string(),
        line: error.line(),
        column: error.column(),
    }
}

/// Deserializes `T` from a JSON value, with errors naming the field path.
fn deserialize_value<T: serde::de::DeserializeOwned>(
    value: Value,
    source_name: &str,
) -> Result<T, ConfigFileError> {
    serde_path_to_error::deserialize(value).map_err(|error| {
        let field = error.path().to_string();
        ConfigFileError::invalid(source_name, field, error.inner().to_string())
    })
}

impl ExperimentConfig {
    /// Reads and validates a configuration file (slamopt's shape or `data.json`'s).
    pub fn from_file(path: &Path) -> Result<ExperimentConfig, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        ExperimentConfig::from_json_str(&text, &path.display().to_string())
    }

    /// Parses and validates a configuration; `source_name` names the origin in errors. The
    /// `data.json` shape is recognised by its top-level keys ([`DATA_JSON_KEYS`]).
    pub fn from_json_str(
        text: &str,
        source_name: &str,
    ) -> Result<ExperimentConfig, ConfigFileError> {
        let value: Value = serde_json::from_str(text).map_err(|e| json_error(source_name, &e))?;
        let is_data_json = value.as_object().is_some_and(|object| {
            DATA_JSON_KEYS
                .iter()
                .any(|(key, _)| object.contains_key(*key))
        });
        let config = if is_data_json {
            ExperimentConfig::from_data_json(&value, source_name)?
        } else {
            deserialize_text(text, source_name)?
        };
        config.validate(source_name)?;
        Ok(config)
    }

    /// Reads the ComparisonFramework `data.json` shape (orbslam2-problems.md §1.3): each task
    /// `{"main": [library, method], "advanced": {...}}`. `g2o` maps to the native backend with
    /// the g2o schedule and the named method; `ceres` to the ceres backend with its advanced
    /// options (the method then comes from `advanced`, as in the framework). Tasks absent from
    /// the file (global BA, rotation graph) keep their defaults.
    pub fn from_data_json(
        value: &Value,
        source_name: &str,
    ) -> Result<ExperimentConfig, ConfigFileError> {
        let object = value.as_object().ok_or_else(|| {
            ConfigFileError::invalid(source_name, "(top level)", "expected a JSON object")
        })?;
        let mut config = ExperimentConfig::default();
        for (key, entry) in object {
            let Some(&(_, task)) = DATA_JSON_KEYS.iter().find(|(k, _)| k == key) else {
                return Err(ConfigFileError::invalid(
                    source_name,
                    key.as_str(),
                    "unknown key (expected PoseOptimization, LocalBundleAdjustment, \
                     Sim3Optimization or EssentialGraphOptimization)",
                ));
            };
            *config.tasks.get_mut(task) = data_json_task(entry, key, source_name)?;
        }
        Ok(config)
    }

    /// Checks ranges and combinations; errors name the field (`tasks.local_ba.method`,
    /// `settings.scale_factor`).
    pub fn validate(&self, source_name: &str) -> Result<(), ConfigFileError> {
        self.tasks.validate().map_err(|e| {
            ConfigFileError::invalid(source_name, format!("tasks.{}", e.field), e.reason)
        })?;
        self.loop_detection
            .validate()
            .map_err(|reason| ConfigFileError::invalid(source_name, "loop_detection", reason))?;
        self.tracking
            .validate()
            .map_err(|reason| ConfigFileError::invalid(source_name, "tracking", reason))?;
        if self.direct_index_depth == Some(0) {
            return Err(ConfigFileError::invalid(
                source_name,
                "direct_index_depth",
                "must be at least 1 (the root's children)",
            ));
        }
        let s = &self.settings;
        if s.orb_features == Some(0) {
            return Err(ConfigFileError::invalid(
                source_name,
                "settings.orb_features",
                "must be at least 1",
            ));
        }
        if let Some(levels) = s.pyramid_levels {
            if !(1..=32).contains(&levels) {
                return Err(ConfigFileError::invalid(
                    source_name,
                    "settings.pyramid_levels",
                    format!("must be within 1..=32, got {levels}"),
                ));
            }
        }
        if let Some(scale) = s.scale_factor {
            if !(scale.is_finite() && scale > 1.0) {
                return Err(ConfigFileError::invalid(
                    source_name,
                    "settings.scale_factor",
                    format!("must be a number > 1, got {scale}"),
                ));
            }
        }
        if let (Some(initial), Some(min)) = (s.fast_initial_threshold, s.fast_min_threshold) {
            if min > initial {
                return Err(ConfigFileError::invalid(
                    source_name,
                    "settings.fast_min_threshold",
                    format!(
                        "must not exceed settings.fast_initial_threshold ({initial}), got {min}"
                    ),
                ));
            }
        }
        if let Some(dataset) = &self.dataset {
            if dataset.as_os_str().is_empty() {
                return Err(ConfigFileError::invalid(
                    source_name,
                    "dataset",
                    "must not be empty",
                ));
            }
        }
        Ok(())
    }

    /// Checks that the vocabulary names a built-in one or an existing file whose first bytes
    /// are a vocabulary's, and that `direct_index_depth` lies inside its tree (a separate step,
    /// as for the dataset).
    pub fn check_vocabulary(&self, source_name: &str) -> Result<(), ConfigFileError> {
        use crate::slam::vocabularies::VocabularySource;
        let invalid = |reason: String| ConfigFileError::invalid(source_name, "vocabulary", reason);
        let source = VocabularySource::parse(self.vocabulary.as_deref())
            .map_err(|e| invalid(e.to_string()))?;
        if let VocabularySource::File(path) = &source {
            if !path.is_file() {
                return Err(invalid(format!("{} is not a file", path.display())));
            }
        }
        let levels = source.header_levels().map_err(|e| invalid(e.to_string()))?;
        match self.direct_index_depth {
            Some(depth) if depth > levels => Err(ConfigFileError::invalid(
                source_name,
                "direct_index_depth",
                format!("{depth} is deeper than the vocabulary's {levels} levels"),
            )),
            _ => Ok(()),
        }
    }

    /// Checks that the dataset folder exists (a separate step: a configuration may be written
    /// before its data is in place).
    pub fn check_dataset(&self, source_name: &str) -> Result<(), ConfigFileError> {
        match &self.dataset {
            Some(dir) if !dir.is_dir() => Err(ConfigFileError::invalid(
                source_name,
                "dataset",
                format!("{} is not a folder", dir.display()),
            )),
            _ => Ok(()),
        }
    }

    /// The canonical form and its hash. Two configurations that mean the same (e.g. iterations
    /// given explicitly at ORB-SLAM2's values vs. absent) have the same hash.
    pub fn canonical(&self) -> CanonicalConfig {
        let mut normalized = self.clone();
        normalized.dataset = None;
        normalized.seed = 0;
        for task in TaskKind::ALL {
            let config = normalized.tasks.get_mut(task);
            if config.iterations.as_deref() == Some(task.default_iterations()) {
                config.iterations = None;
            }
        }
        let mut value = serde_json::to_value(&normalized).unwrap_or(Value::Null);
        if let Some(object) = value.as_object_mut() {
            object.remove("seed");
        }
        let json = sort_keys(value).to_string();
        let hash = format!("{:016x}", fnv1a64(json.as_bytes()));
        CanonicalConfig { json, hash }
    }

    /// The full configuration as pretty JSON (what a run writes to `config.json`).
    pub fn to_pretty_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// A short label of the methods: `pose=lm/g2o local_ba=dl/g2o ...` for tasks that differ
    /// from the default.
    pub fn method_summary(&self) -> String {
        let default = TaskSolverConfig::default();
        let parts: Vec<String> = TaskKind::ALL
            .into_iter()
            .filter_map(|task| {
                let c = self.tasks.get(task);
                (c.method != default.method
                    || c.schedule != default.schedule
                    || c.backend != default.backend)
                    .then(|| format!("{}={}/{}", task.key(), short_method(c.method), c.schedule))
            })
            .collect();
        if parts.is_empty() {
            "default (lm/g2o)".into()
        } else {
            parts.join(" ")
        }
    }
}

/// The short name of a method (`gn`, `lm`, `dl`, `sdl`).
pub fn short_method(method: Method) -> &'static str {
    match method {
        Method::GaussNewton => "gn",
        Method::LevenbergMarquardt => "lm",
        Method::Dogleg => "dl",
        Method::SubspaceDogleg => "sdl",
    }
}

/// Rebuilds a JSON value with every object's keys sorted (independent of serde_json's map
/// implementation).
fn sort_keys(value: Value) -> Value {
    match value {
        Value::Object(map) => {
            let mut entries: Vec<(String, Value)> = map.into_iter().collect();
            entries.sort_by(|a, b| a.0.cmp(&b.0));
            Value::Object(
                entries
                    .into_iter()
                    .map(|(k, v)| (k, sort_keys(v)))
                    .collect(),
            )
        }
        Value::Array(items) => Value::Array(items.into_iter().map(sort_keys).collect()),
        other => other,
    }
}

/// Keys of a `data.json` `advanced` block (orbslam2-problems.md §1.3).
const ADVANCED_KEYS: [&str; 16] = [
    "minimizer_type",
    "trust_region_strategy_type",
    "dogleg_type",
    "initial_trust_region_radius",
    "line_search_direction_type",
    "line_search_type",
    "nonlinear_conjugate_gradient_type",
    "gradient_tolerance",
    "function_tolerance",
    "linear_solver_type",
    "max_num_iterations",
    "minimizer_progress_to_stdout",
    "num_threads",
    "eta",
    "max_solver_time_in_seconds",
    "use_nonmonotonic_steps",
];

/// One task entry of `data.json`.
fn data_json_task(
    entry: &Value,
    key: &str,
    source_name: &str,
) -> Result<TaskSolverConfig, ConfigFileError> {
    let err = |field: &str, reason: String| {
        ConfigFileError::invalid(source_name, format!("{key}{field}"), reason)
    };
    let object = entry
        .as_object()
        .ok_or_else(|| err("", "expected an object with \"main\"".into()))?;
    if let Some(unknown) = object.keys().find(|k| *k != "main" && *k != "advanced") {
        return Err(err(
            &format!(".{unknown}"),
            "unknown key (expected \"main\" and optionally \"advanced\")".into(),
        ));
    }
    let main = object
        .get("main")
        .and_then(Value::as_array)
        .filter(|items| items.len() == 2)
        .ok_or_else(|| {
            err(
                ".main",
                "expected [library, method], e.g. [\"g2o\", \"Levenberg-Marquardt\"]".into(),
            )
        })?;
    let library = main[0]
        .as_str()
        .ok_or_else(|| err(".main[0]", "expected \"g2o\" or \"ceres\"".into()))?;
    let method_name = main[1]
        .as_str()
        .ok_or_else(|| err(".main[1]", "expected a method name".into()))?;
    let method = match method_name {
        "Levenberg-Marquardt" => Method::LevenbergMarquardt,
        "Gauss-Newton" => Method::GaussNewton,
        "Dogleg" => Method::Dogleg,
        other => {
            return Err(err(
                ".main[1]",
                format!(
                "unknown method '{other}' (expected Levenberg-Marquardt, Gauss-Newton or Dogleg)"
            ),
            ))
        }
    };
    match library {
        "g2o" => Ok(TaskSolverConfig::with_method(method, Schedule::G2o)),
        "ceres" => {
            let mut config = TaskSolverConfig {
                backend: Backend::Ceres,
                ..TaskSolverConfig::with_method(Method::LevenbergMarquardt, Schedule::Ceres)
            };
            if let Some(advanced) = object.get("advanced") {
                apply_ceres_advanced(&mut config, advanced, key, source_name)?;
            }
            Ok(config)
        }
        other => Err(err(
            ".main[0]",
            format!("unknown library '{other}' (expected \"g2o\" or \"ceres\")"),
        )),
    }
}

/// Maps a `data.json` `advanced` block onto a ceres-backend task configuration.
fn apply_ceres_advanced(
    config: &mut TaskSolverConfig,
    advanced: &Value,
    key: &str,
    source_name: &str,
) -> Result<(), ConfigFileError> {
    let err = |field: &str, reason: String| {
        ConfigFileError::invalid(source_name, format!("{key}.advanced.{field}"), reason)
    };
    let object = advanced.as_object().ok_or_else(|| {
        ConfigFileError::invalid(source_name, format!("{key}.advanced"), "expected an object")
    })?;
    for field in object.keys() {
        if !ADVANCED_KEYS.contains(&field.as_str()) {
            return Err(err(field, "unknown key".into()));
        }
    }
    // Numbers are strings in data.json ("1e4"); accept plain numbers too.
    let number = |field: &str| -> Result<Option<f64>, ConfigFileError> {
        match object.get(field) {
            None => Ok(None),
            Some(Value::Number(n)) => Ok(n.as_f64()),
            Some(Value::String(s)) => s
                .trim()
                .parse::<f64>()
                .map(Some)
                .map_err(|_| err(field, format!("expected a number, got \"{s}\""))),
            Some(other) => Err(err(field, format!("expected a number, got {other}"))),
        }
    };
    let text = |field: &str| object.get(field).and_then(Value::as_str);
    if let Some(strategy) = text("trust_region_strategy_type") {
        config.method = match strategy {
            "LEVENBERG_MARQUARDT" => Method::LevenbergMarquardt,
            // The framework ignored dogleg_type: Ceres used TRADITIONAL_DOGLEG.
            "DOGLEG" => Method::Dogleg,
            other => {
                return Err(err(
                    "trust_region_strategy_type",
                    format!("unknown value '{other}' (expected LEVENBERG_MARQUARDT or DOGLEG)"),
                ))
            }
        };
    }
    config.initial_radius = number("initial_trust_region_radius")?;
    config.gradient_tolerance = number("gradient_tolerance")?;
    config.function_tolerance = number("function_tolerance")?;
    config.max_time_s = number("max_solver_time_in_seconds")?;
    if let Some(threads) = object.get("num_threads").and_then(Value::as_u64) {
        config.threads = usize::try_from(threads).unwrap_or(1);
    }
    Ok(())
}

/// One axis of a `--grid`: a field path and the values it takes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GridAxis {
    /// Field path: `local_ba.method` (a task key first means `tasks.<key>`), `seed`,
    /// `settings.orb_features`...
    pub field: String,
    /// The values, as written (parsed as JSON when they are JSON, else taken as strings).
    pub values: Vec<String>,
}

/// Parses `--grid 'local_ba.method=lm,dl;pose.method=lm,gn'`: axes separated by `;`, values by
/// `,` (commas inside `[...]` belong to a list value: `pose.iterations=[5,5,5,5],[10,10,10,10]`).
pub fn parse_grid(text: &str) -> Result<Vec<GridAxis>, ConfigFileError> {
    let mut axes: Vec<GridAxis> = Vec::new();
    for part in text.split(';').map(str::trim).filter(|p| !p.is_empty()) {
        let (field, values) = part.split_once('=').ok_or_else(|| {
            ConfigFileError::invalid("--grid", part, "expected FIELD=VALUE[,VALUE...]")
        })?;
        let field = field.trim();
        if field.is_empty() || field.split('.').any(str::is_empty) {
            return Err(ConfigFileError::invalid("--grid", part, "empty field name"));
        }
        let values = split_values(values);
        if values.is_empty() || values.iter().any(String::is_empty) {
            return Err(ConfigFileError::invalid("--grid", field, "empty value"));
        }
        if axes.iter().any(|axis| axis.field == field) {
            return Err(ConfigFileError::invalid("--grid", field, "given twice"));
        }
        axes.push(GridAxis {
            field: field.to_string(),
            values,
        });
    }
    if axes.is_empty() {
        return Err(ConfigFileError::invalid(
            "--grid",
            "(empty)",
            "no FIELD=VALUES axis",
        ));
    }
    Ok(axes)
}

/// The `--grid` text of `axes` (what [`parse_grid`] reads back): `FIELD=V1,V2;FIELD=...`.
pub fn format_grid(axes: &[GridAxis]) -> String {
    axes.iter()
        .map(|axis| format!("{}={}", axis.field, axis.values.join(",")))
        .collect::<Vec<_>>()
        .join(";")
}

/// The `--permute-methods` text of `tasks` (what [`parse_permute_tasks`] reads back).
pub fn format_permute_tasks(tasks: &[TaskKind]) -> String {
    tasks.iter().map(|t| t.key()).collect::<Vec<_>>().join(",")
}

/// Splits on commas outside brackets.
fn split_values(text: &str) -> Vec<String> {
    let mut values = Vec::new();
    let mut depth = 0usize;
    let mut current = String::new();
    for c in text.chars() {
        match c {
            '[' | '{' => {
                depth += 1;
                current.push(c);
            }
            ']' | '}' => {
                depth = depth.saturating_sub(1);
                current.push(c);
            }
            ',' if depth == 0 => values.push(std::mem::take(&mut current).trim().to_string()),
            _ => current.push(c),
        }
    }
    values.push(current.trim().to_string());
    values
}

/// Parses `--permute-methods`: `all` or a comma list of task keys.
pub fn parse_permute_tasks(text: &str) -> Result<Vec<TaskKind>, ConfigFileError> {
    if text.trim() == "all" {
        return Ok(TaskKind::ALL.to_vec());
    }
    let mut tasks = Vec::new();
    for key in text.split(',').map(str::trim).filter(|k| !k.is_empty()) {
        let task: TaskKind = key
            .parse()
            .map_err(|e: crate::problems::task::UnknownTask| {
                ConfigFileError::invalid("--permute-methods", key, e.to_string())
            })?;
        if !tasks.contains(&task) {
            tasks.push(task);
        }
    }
    if tasks.is_empty() {
        return Err(ConfigFileError::invalid(
            "--permute-methods",
            "(empty)",
            "expected task keys or \"all\"",
        ));
    }
    Ok(tasks)
}

/// The JSON path of a grid field: a leading task key goes under `tasks`.
fn grid_path(field: &str) -> Vec<String> {
    let segments: Vec<String> = field.split('.').map(str::to_string).collect();
    match segments.first() {
        Some(first) if first.parse::<TaskKind>().is_ok() => std::iter::once("tasks".to_string())
            .chain(segments)
            .collect(),
        _ => segments,
    }
}

fn set_path(target: &mut Value, path: &[String], value: Value) -> Result<(), String> {
    let Some((last, parents)) = path.split_last() else {
        return Err("empty path".into());
    };
    let mut node = target;
    for segment in parents {
        let object = node
            .as_object_mut()
            .ok_or_else(|| format!("'{segment}' is inside a value that is not an object"))?;
        node = object
            .entry(segment.clone())
            .or_insert_with(|| Value::Object(serde_json::Map::new()));
    }
    let object = node
        .as_object_mut()
        .ok_or_else(|| format!("'{last}' is inside a value that is not an object"))?;
    object.insert(last.clone(), value);
    Ok(())
}

fn grid_value(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|_| Value::String(text.to_string()))
}

/// The cartesian product of `axes` over `base` (first axis slowest), each validated; errors
/// name the axis and value (`--grid: tasks.local_ba.method: unknown method 'xx'`).
pub fn expand_grid(
    base: &ExperimentConfig,
    axes: &[GridAxis],
) -> Result<Vec<ExperimentConfig>, ConfigFileError> {
    let base_value = serde_json::to_value(base)
        .map_err(|e| ConfigFileError::invalid("--grid", "(base config)", e.to_string()))?;
    let mut values = vec![base_value];
    for axis in axes {
        let path = grid_path(&axis.field);
        let mut next = Vec::with_capacity(values.len() * axis.values.len());
        for value in &values {
            for choice in &axis.values {
                let mut v = value.clone();
                set_path(&mut v, &path, grid_value(choice)).map_err(|reason| {
                    ConfigFileError::invalid("--grid", axis.field.as_str(), reason)
                })?;
                next.push(v);
            }
        }
        values = next;
    }
    values
        .into_iter()
        .map(|value| {
            let config: ExperimentConfig = deserialize_value(value, "--grid")?;
            config.validate("--grid")?;
            Ok(config)
        })
        .collect()
}

/// For each configuration, the product over `tasks` of every [`METHOD_CHOICES`] pair (the full
/// cartesian product the ComparisonFramework paper proposed). `7^k` configurations per input.
pub fn permute_methods(configs: &[ExperimentConfig], tasks: &[TaskKind]) -> Vec<ExperimentConfig> {
    let mut out: Vec<ExperimentConfig> = configs.to_vec();
    for &task in tasks {
        let mut next = Vec::with_capacity(out.len() * METHOD_CHOICES.len());
        for config in &out {
            for (method, schedule) in METHOD_CHOICES {
                let mut c = config.clone();
                let task_config = c.tasks.get_mut(task);
                task_config.method = method;
                task_config.schedule = schedule;
                next.push(c);
            }
        }
        out = next;
    }
    out
}

/// The per-task thread counts of a configuration read from `source`: each within
/// `1..=MAX_TASK_THREADS` (a configuration asking for 100000 threads would spawn them all).
pub fn check_task_threads(configs: &TaskConfigs, source: &str) -> Result<(), ConfigFileError> {
    for task in TaskKind::ALL {
        let threads = configs.get(task).threads;
        if threads > crate::problems::task::MAX_TASK_THREADS {
            return Err(ConfigFileError::invalid(
                source,
                format!("tasks.{task}.threads"),
                format!(
                    "at most {}, got {threads}",
                    crate::problems::task::MAX_TASK_THREADS
                ),
            ));
        }
    }
    Ok(())
}

/// A sweep's configurations: the grid expansion of `base` (or `base` alone without a grid),
/// then the method permutation of `permute` tasks. A task both in the grid (`pose.method`)
/// and in `permute` is refused.
pub fn expand_sweep(
    base: &ExperimentConfig,
    grid: Option<&[GridAxis]>,
    permute: &[TaskKind],
) -> Result<Vec<ExperimentConfig>, ConfigFileError> {
    if let Some(axes) = grid {
        for axis in axes {
            let path = grid_path(&axis.field);
            if let [first, task, field] = path.as_slice() {
                let is_method = field == "method" || field == "schedule";
                if first == "tasks" && is_method && permute.iter().any(|t| t.key() == task) {
                    return Err(ConfigFileError::invalid(
                        "--grid",
                        axis.field.as_str(),
                        format!("task {task} is also in --permute-methods"),
                    ));
                }
            }
        }
    }
    let configs = match grid {
        Some(axes) => expand_grid(base, axes)?,
        None => vec![base.clone()],
    };
    Ok(permute_methods(&configs, permute))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vocabulary_and_loop_detection_are_optional_and_hashed_only_when_set() {
        let old = ExperimentConfig::from_json_str(r#"{"seed": 3}"#, "old.json").expect("parses");
        let canonical: Value = serde_json::from_str(&old.canonical().json).expect("JSON");
        assert!(canonical.get("vocabulary").is_none());
        assert!(canonical.get("loop_detection").is_none());
        assert!(canonical.get("direct_index_depth").is_none());
        assert!(old.loop_detection.is_default());
        let depth = ExperimentConfig::from_json_str(r#"{"direct_index_depth": 1}"#, "depth.json")
            .expect("parses");
        assert_eq!(depth.direct_index_depth, Some(1));
        assert_ne!(depth.canonical().hash, old.canonical().hash);
        let error = ExperimentConfig::from_json_str(r#"{"direct_index_depth": 0}"#, "zero.json")
            .expect_err("depth 0");
        assert!(
            error.to_string().contains("zero.json")
                && error.to_string().contains("direct_index_depth"),
            "{error}"
        );
        let set = ExperimentConfig::from_json_str(
            r#"{"vocabulary": "builtin:synthetic", "loop_detection": {"revisit_after_s": 5}}"#,
            "set.json",
        )
        .expect("parses");
        assert_eq!(set.vocabulary.as_deref(), Some("builtin:synthetic"));
        assert_eq!(set.loop_detection.revisit_after_s, Some(5.0));
        assert_eq!(set.loop_detection.consistency, 3);
        assert_eq!(
            set.loop_detection.loop_keyframe,
            LoopKeyframeChoice::Verified
        );
        assert_ne!(set.canonical().hash, old.canonical().hash);
        let nearest = ExperimentConfig::from_json_str(
            r#"{"loop_detection": {"loop_keyframe": "nearest"}}"#,
            "nearest.json",
        )
        .expect("parses");
        assert_eq!(
            nearest.loop_detection.loop_keyframe,
            LoopKeyframeChoice::Nearest
        );
        let canonical: Value = serde_json::from_str(&nearest.canonical().json).expect("JSON");
        assert_eq!(canonical["loop_detection"]["loop_keyframe"], "nearest");
        let error = ExperimentConfig::from_json_str(
            r#"{"loop_detection": {"loop_keyframe": "closest"}}"#,
            "typo.json",
        )
        .expect_err("unknown choice");
        assert!(error.to_string().contains("typo.json"), "{error}");
        set.check_vocabulary("set.json")
            .expect("a built-in vocabulary");
        let grid = parse_grid("vocabulary=builtin:real,builtin:synthetic").expect("grid");
        let configs = expand_sweep(&old, Some(&grid), &[]).expect("expands");
        assert_eq!(configs.len(), 2);
        assert_ne!(configs[0].canonical().hash, configs[1].canonical().hash);
    }

    #[test]
    fn grid_and_permutation_texts_read_back() {
        let text = "tasks.pose.method=lm,gn;settings.orb_features=[1,2],3";
        let axes = parse_grid(text).expect("grid");
        assert_eq!(format_grid(&axes), text);
        assert_eq!(parse_grid(&format_grid(&axes)).expect("again"), axes);
        let tasks = parse_permute_tasks("local_ba,pose").expect("tasks");
        assert_eq!(format_permute_tasks(&tasks), "local_ba,pose");
    }

    #[test]
    fn a_direct_index_below_the_vocabulary_is_refused_before_a_run() {
        let deep = ExperimentConfig {
            vocabulary: Some("builtin:real".into()),
            direct_index_depth: Some(6),
            ..ExperimentConfig::default()
        };
        let error = deep.check_vocabulary("d.json").expect_err("5 levels");
        assert!(
            error.to_string().contains("d.json: direct_index_depth")
                && error.to_string().contains("5 levels"),
            "{error}"
        );
        let inside = ExperimentConfig {
            direct_index_depth: Some(5),
            ..deep
        };
        inside.check_vocabulary("d.json").expect("the words' level");
    }

    #[test]
    fn bad_vocabulary_and_loop_detection_values_name_their_field() {
        let missing = ExperimentConfig::from_json_str(
            r#"{"vocabulary": "/nonexistent/ORBvoc.txt"}"#,
            "c.json",
        )
        .expect("parses");
        let error = missing
            .check_vocabulary("c.json")
            .expect_err("missing file");
        let text = error.to_string();
        assert!(
            text.contains("c.json: vocabulary") && text.contains("ORBvoc.txt"),
            "{text}"
        );
        let dir = std::env::temp_dir().join(format!("slamopt-voc-header-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        for (name, bytes) in [
            ("garbage.txt", b"garbage\nfile\n".as_slice()),
            ("scoring.txt", b"10 6 1 0\n0 1 1 2 3\n".as_slice()),
            ("binary.voc", [0u8, 159, 146, 150].as_slice()),
        ] {
            let path = dir.join(name);
            std::fs::write(&path, bytes).expect("write");
            let config = ExperimentConfig {
                vocabulary: Some(path.display().to_string()),
                ..ExperimentConfig::default()
            };
            let error = config.check_vocabulary("c.json").expect_err(name);
            let text = error.to_string();
            assert!(text.contains(name) && text.contains("vocabulary"), "{text}");
        }
        let header_only = dir.join("header.txt");
        std::fs::write(&header_only, b"10 6  0 0\n").expect("write");
        let config = ExperimentConfig {
            vocabulary: Some(header_only.display().to_string()),
            ..ExperimentConfig::default()
        };
        config
            .check_vocabulary("c.json")
            .expect("a DBoW2 header passes the cheap check (the tree is checked when loaded)");
        std::fs::remove_dir_all(&dir).expect("cleanup");
        let unknown = ExperimentConfig::from_json_str(r#"{"vocabulary": "builtin:x"}"#, "c.json")
            .expect("parses");
        assert!(unknown.check_vocabulary("c.json").is_err());
        for (text, field) in [
            (
                r#"{"loop_detection": {"consistency": 0}}"#,
                "loop_detection",
            ),
            (
                r#"{"loop_detection": {"revisit_after_s": -1}}"#,
                "loop_detection",
            ),
            (r#"{"loop_detection": {"gap": 1}}"#, "loop_detection"),
            (r#"{"tracking": {"mono_init_min_points": 0}}"#, "tracking"),
        ] {
            let error = ExperimentConfig::from_json_str(text, "c.json")
                .and_then(|c| c.validate("c.json").map(|_| c))
                .expect_err(text);
            assert!(error.to_string().contains(field), "{text}: {error}");
        }
    }

    #[test]
    fn loop_closing_defaults_on_and_keeps_the_canonical_form_of_older_configurations() {
        let old = ExperimentConfig::from_json_str(r#"{"seed": 3}"#, "old.json").expect("parses");
        assert!(old.loop_closing);
        assert!(!old.rotation_graph);
        let canonical: Value = serde_json::from_str(&old.canonical().json).expect("JSON");
        assert!(canonical.get("loop_closing").is_none());
        assert!(canonical.get("rotation_graph").is_none());
        assert!(canonical.get("tasks").is_some());
        let off = ExperimentConfig::from_json_str(
            r#"{"loop_closing": false, "rotation_graph": true}"#,
            "off.json",
        )
        .expect("parses");
        assert!(!off.loop_closing);
        assert!(off.rotation_graph);
        assert_ne!(off.canonical().hash, old.canonical().hash);
        let round_trip =
            ExperimentConfig::from_json_str(&off.to_pretty_json(), "round.json").expect("parses");
        assert_eq!(round_trip, off);
        let error = ExperimentConfig::from_json_str(r#"{"loop_closing": "yes"}"#, "bad.json")
            .expect_err("a string is not a switch");
        assert!(error.to_string().contains("loop_closing"), "{error}");
    }

    #[test]
    fn empty_object_is_the_default_config() {
        let config = ExperimentConfig::from_json_str("{}", "c.json").expect("valid");
        assert_eq!(config, ExperimentConfig::default());
    }

    #[test]
    fn full_config_parses() {
        let text = r#"{"dataset": "/data/fr1", "sensor": "rgbd", "mode": "concurrent", "seed": 7,
            "capture": true, "settings": {"orb_features": 1500, "scale_factor": 1.2},
            "tasks": {"local_ba": {"method": "dl"}, "pose": {"method": "gn", "iterations": [5,5,5,5]}}}"#;
        let config = ExperimentConfig::from_json_str(text, "c.json").expect("valid");
        assert_eq!(config.sensor, SensorChoice::Rgbd);
        assert_eq!(config.mode, ExecutionMode::Concurrent);
        assert_eq!(config.settings.orb_features, Some(1500));
        assert_eq!(config.tasks.local_ba.method, Method::Dogleg);
        assert_eq!(config.tasks.pose.iterations, Some(vec![5, 5, 5, 5]));
    }

    #[test]
    fn errors_name_the_field() {
        let bad_method = r#"{"tasks": {"local_ba": {"method": "newton"}}}"#;
        let message = ExperimentConfig::from_json_str(bad_method, "c.json")
            .expect_err("unknown method")
            .to_string();
        assert!(message.contains("c.json"), "{message}");
        assert!(message.contains("tasks.local_ba.method"), "{message}");

        let unknown = r#"{"tasks": {"pose": {"methd": "lm"}}}"#;
        let message = ExperimentConfig::from_json_str(unknown, "c.json")
            .expect_err("unknown field")
            .to_string();
        assert!(message.contains("methd"), "{message}");
        assert!(message.contains("tasks.pose"), "{message}");

        let range = r#"{"tasks": {"local_ba": {"method": "sdl"}}}"#;
        let message = ExperimentConfig::from_json_str(range, "c.json")
            .expect_err("sdl needs ceres schedule")
            .to_string();
        assert!(message.contains("tasks.local_ba.method"), "{message}");

        let settings = r#"{"settings": {"scale_factor": 0.5}}"#;
        let message = ExperimentConfig::from_json_str(settings, "c.json")
            .expect_err("scale < 1")
            .to_string();
        assert!(message.contains("settings.scale_factor"), "{message}");

        let syntax = "{\"seed\": 1,\n \"capture\": }";
        let message = ExperimentConfig::from_json_str(syntax, "c.json")
            .expect_err("bad JSON")
            .to_string();
        assert!(message.contains("line 2"), "{message}");
    }

    #[test]
    fn missing_dataset_is_named() {
        let config = ExperimentConfig {
            dataset: Some("/nonexistent/slamopt/dataset".into()),
            ..ExperimentConfig::default()
        };
        let message = config
            .check_dataset("c.json")
            .expect_err("absent")
            .to_string();
        assert!(message.contains("dataset"), "{message}");
        assert!(
            message.contains("/nonexistent/slamopt/dataset"),
            "{message}"
        );
    }

    #[test]
    fn data_json_g2o_maps_to_native_g2o_schedule() {
        let text = r#"{"PoseOptimization": {"main": ["g2o", "Gauss-Newton"]},
            "LocalBundleAdjustment": {"main": ["g2o", "Dogleg"]},
            "Sim3Optimization": {"main": ["g2o", "Levenberg-Marquardt"]},
            "EssentialGraphOptimization": {"main": ["g2o", "Levenberg-Marquardt"]}}"#;
        let config = ExperimentConfig::from_json_str(text, "data.json").expect("valid");
        assert_eq!(config.tasks.pose.method, Method::GaussNewton);
        assert_eq!(config.tasks.pose.schedule, Schedule::G2o);
        assert_eq!(config.tasks.pose.backend, Backend::Native);
        assert_eq!(config.tasks.local_ba.method, Method::Dogleg);
        // Global BA is not in data.json: it keeps its own default, not the pose task's method.
        assert_eq!(config.tasks.global_ba, TaskSolverConfig::default());
    }

    #[test]
    fn data_json_ceres_is_rejected_clearly_and_bad_entries_are_named() {
        let text = r#"{"PoseOptimization": {"main": ["ceres", "Levenberg-Marquardt"],
            "advanced": {"minimizer_type": "TRUST_REGION", "trust_region_strategy_type": "DOGLEG",
            "gradient_tolerance": "1e-10", "max_num_iterations": 10}}}"#;
        if crate::solver::ceres::AVAILABLE {
            let config = ExperimentConfig::from_json_str(text, "data.json").expect("ceres built");
            assert_eq!(config.tasks.pose.backend, Backend::Ceres);
        } else {
            let message = ExperimentConfig::from_json_str(text, "data.json")
                .expect_err("no ceres backend")
                .to_string();
            assert!(message.contains("tasks.pose.backend"), "{message}");
            assert!(message.contains("ceres"), "{message}");
        }

        let bad = r#"{"LocalBundleAdjustment": {"main": ["g2o", "Newton"]}}"#;
        let message = ExperimentConfig::from_json_str(bad, "data.json")
            .expect_err("bad method")
            .to_string();
        assert!(
            message.contains("LocalBundleAdjustment.main[1]"),
            "{message}"
        );

        let bad_adv =
            r#"{"Sim3Optimization": {"main": ["ceres", "Dogleg"], "advanced": {"eta_x": 1}}}"#;
        let message = ExperimentConfig::from_json_str(bad_adv, "data.json")
            .expect_err("bad key")
            .to_string();
        assert!(
            message.contains("Sim3Optimization.advanced.eta_x"),
            "{message}"
        );
    }

    #[test]
    fn canonical_form_is_sorted_and_hash_ignores_dataset_seed_and_explicit_defaults() {
        let a = ExperimentConfig::from_json_str(
            r#"{"tasks": {"pose": {"iterations": [10,10,10,10]}}, "seed": 3, "dataset": "/x"}"#,
            "a",
        )
        .expect("valid");
        let b = ExperimentConfig::default();
        assert_eq!(a.canonical(), b.canonical());
        let c = ExperimentConfig::from_json_str(r#"{"tasks": {"pose": {"method": "gn"}}}"#, "c")
            .expect("valid");
        assert_ne!(a.canonical().hash, c.canonical().hash);
        // Keys are sorted at every level.
        let json = b.canonical().json;
        let top: Vec<&str> = [
            "\"capture\"",
            "\"mode\"",
            "\"sensor\"",
            "\"settings\"",
            "\"tasks\"",
        ]
        .to_vec();
        let positions: Vec<usize> = top
            .iter()
            .map(|key| json.find(key).expect("key present"))
            .collect();
        assert!(positions.windows(2).all(|w| w[0] < w[1]), "{json}");
        assert_eq!(b.canonical().hash.len(), 16);
        assert_eq!(b.canonical(), b.clone().canonical(), "stable");
    }

    #[test]
    fn fnv1a64_matches_the_reference_vectors() {
        // FNV-1a 64 test vectors (Fowler/Noll/Vo): "" and "a".
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }

    #[test]
    fn grid_parses_and_expands_in_order() {
        let axes = parse_grid("local_ba.method=lm,dl; pose.method=lm,gn").expect("valid");
        assert_eq!(axes.len(), 2);
        assert_eq!(axes[0].field, "local_ba.method");
        assert_eq!(axes[1].values, vec!["lm", "gn"]);
        let configs = expand_grid(&ExperimentConfig::default(), &axes).expect("valid");
        let pairs: Vec<(Method, Method)> = configs
            .iter()
            .map(|c| (c.tasks.local_ba.method, c.tasks.pose.method))
            .collect();
        use Method::{Dogleg as Dl, GaussNewton as Gn, LevenbergMarquardt as Lm};
        assert_eq!(pairs, vec![(Lm, Lm), (Lm, Gn), (Dl, Lm), (Dl, Gn)]);
    }

    #[test]
    fn grid_accepts_numbers_lists_and_top_level_fields() {
        let axes = parse_grid(
            "seed=1,2;pose.iterations=[5,5,5,5],[10,10,10,10];settings.orb_features=1000",
        )
        .expect("valid");
        assert_eq!(axes[1].values, vec!["[5,5,5,5]", "[10,10,10,10]"]);
        let configs = expand_grid(&ExperimentConfig::default(), &axes).expect("valid");
        assert_eq!(configs.len(), 4);
        assert_eq!(configs[0].seed, 1);
        assert_eq!(configs[3].seed, 2);
        assert_eq!(configs[0].tasks.pose.iterations, Some(vec![5, 5, 5, 5]));
        assert_eq!(configs[0].settings.orb_features, Some(1000));
    }

    #[test]
    fn grid_errors_name_the_field() {
        for (grid, field) in [
            ("local_ba.method=lm,newton", "tasks.local_ba.method"),
            ("local_ba.methd=lm", "methd"),
            ("pose.method", "pose.method"),
            ("pose.method=", "pose.method"),
            ("local_ba.method=sdl", "tasks.local_ba.method"),
        ] {
            let message = parse_grid(grid)
                .and_then(|axes| expand_grid(&ExperimentConfig::default(), &axes))
                .expect_err(grid)
                .to_string();
            assert!(message.contains("--grid"), "{grid}: {message}");
            assert!(message.contains(field), "{grid}: {message}");
        }
    }

    #[test]
    fn permute_methods_is_the_full_product() {
        let tasks = parse_permute_tasks("pose,local_ba").expect("valid");
        let configs = expand_sweep(&ExperimentConfig::default(), None, &tasks).expect("valid");
        assert_eq!(configs.len(), 49);
        for config in &configs {
            config.validate("x").expect("every choice is valid");
        }
        let distinct: std::collections::BTreeSet<String> =
            configs.iter().map(|c| c.canonical().hash).collect();
        assert_eq!(distinct.len(), 49);
        assert_eq!(parse_permute_tasks("all").expect("valid").len(), 6);
        assert!(parse_permute_tasks("pose,loop").is_err());
        let axes = parse_grid("pose.method=lm,gn").expect("valid");
        assert!(expand_sweep(&ExperimentConfig::default(), Some(&axes), &tasks).is_err());
        let axes = parse_grid("seed=1,2").expect("valid");
        assert_eq!(
            expand_sweep(&ExperimentConfig::default(), Some(&axes), &tasks)
                .expect("valid")
                .len(),
            98
        );
    }
}
