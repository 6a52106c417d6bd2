//! Capture and replay of one task call: the task's input, the solver configuration it was
//! solved with, its output and its report, in one versioned file, so that every method can be
//! compared on exactly the same problem.
//!
//! # File format (`slamopt-capture`, version 1)
//!
//! One JSON object (UTF-8):
//!
//! ```text
//! {
//!   "format":  "slamopt-capture",    // always this string
//!   "version": 1,                    // CAPTURE_VERSION; other versions are rejected
//!   "task":    "local_ba",           // the task key (pose, local_ba, global_ba, sim3, ...)
//!   "config":  { ... },              // the TaskSolverConfig the call was solved with
//!   "input":   { ... },              // the task's Input (e.g. LocalBaInput)
//!   "output":  { ... },              // the task's Output of the captured call
//!   "report":  { ... }               // the TaskReport of the captured call
//! }
//! ```
//!
//! Arrays are compact: poses are `[tx, ty, tz, qx, qy, qz, qw]`, points `[x, y, z]`,
//! observations rows `[keyframe, point, u, v, octave, u_right|null]` (see
//! [`super::ba_types`]). Floats are written in shortest round-trip form and read back exactly
//! (serde_json with `float_roundtrip`), so a replay with the same configuration repeats the
//! captured call bit for bit.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::global_ba::GlobalBaTask;
use super::local_ba::LocalBaTask;
use super::pose::PoseTask;
use super::pose_graph_tasks::{EssentialGraphTask, RotationGraphTask};
use super::sim3::Sim3Task;
use super::task::{Task, TaskControl, TaskError, TaskKind, TaskReport, TaskSolverConfig};

/// The `format` string of a capture file.
pub const CAPTURE_FORMAT: &str = "slamopt-capture";
/// The capture format version this build writes and reads.
pub const CAPTURE_VERSION: u32 = 1;

/// Why a capture could not be written, read or replayed.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid capture JSON (syntax, missing or mistyped field).
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// What is wrong, with line and column.
        message: String,
    },
    /// The file is JSON but not a capture of a format or version this build reads.
    #[error("{file}: {message}")]
    Format {
        /// The file.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// The capture's input or output does not match its task.
    #[error("capture of task {task}: {part}: {message}")]
    Content {
        /// The task key of the capture.
        task: TaskKind,
        /// `input` or `output`.
        part: &'static str,
        /// What is wrong.
        message: String,
    },
    /// The capture was asked for as another task.
    #[error("capture is of task {found}, not {expected}")]
    WrongTask {
        /// The task asked for.
        expected: TaskKind,
        /// The task in the capture.
        found: TaskKind,
    },
    /// Serialising a capture failed.
    #[error("serialising the capture: {0}")]
    Serialize(String),
    /// The replayed task call failed.
    #[error("replaying: {0}")]
    Task(#[from] TaskError),
}

impl CaptureError {
    /// True for errors caused by the file or the configuration given (the CLI exits with 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            CaptureError::Io { .. }
            | CaptureError::Parse { .. }
            | CaptureError::Format { .. }
            | CaptureError::Content { .. }
            | CaptureError::WrongTask { .. } => true,
            CaptureError::Task(e) => matches!(e, TaskError::Config(_) | TaskError::Input { .. }),
            CaptureError::Serialize(_) => false,
        }
    }
}

/// One captured task call (see the module documentation for the file format).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capture {
    /// Always [`CAPTURE_FORMAT`].
    pub format: String,
    /// [`CAPTURE_VERSION`].
    pub version: u32,
    /// Which task.
    pub task: TaskKind,
    /// The configuration the call was solved with.
    pub config: TaskSolverConfig,
    /// The task's input, as JSON.
    pub input: serde_json::Value,
    /// The task's output, as JSON.
    pub output: serde_json::Value,
    /// The call's report.
    pub report: TaskReport,
}

impl Capture {
    /// Captures one call of task `T`.
    pub fn record<T: Task>(
        input: &T::Input,
        config: &TaskSolverConfig,
        output: &T::Output,
        report: &TaskReport,
    ) -> Result<Self, CaptureError> {
        let to_value = |v: serde_json::Result<serde_json::Value>| {
            v.map_err(|e| CaptureError::Serialize(e.to_string()))
        };
        Ok(Capture {
            format: CAPTURE_FORMAT.to_string(),
            version: CAPTURE_VERSION,
            task: T::KIND,
            config: config.clone(),
            input: to_value(serde_json::to_value(input))?,
            output: to_value(serde_json::to_value(output))?,
            report: report.clone(),
        })
    }

    /// Solves `input` with task `T` and captures the call.
    pub fn solve_and_record<T: Task>(
        input: &T::Input,
        config: &TaskSolverConfig,
        control: &TaskControl,
    ) -> Result<(T::Output, TaskReport, Capture), CaptureError> {
        let (output, report) = T::solve(input, config, control)?;
        let capture = Self::record::<T>(input, config, &output, &report)?;
        Ok((output, report, capture))
    }

    /// The captured input as task `T`'s input type.
    pub fn input<T: Task>(&self) -> Result<T::Input, CaptureError> {
        self.check_task(T::KIND)?;
        serde_json::from_value(self.input.clone()).map_err(|e| CaptureError::Content {
            task: self.task,
            part: "input",
            message: e.to_string(),
        })
    }

    /// The captured output as task `T`'s output type.
    pub fn output<T: Task>(&self) -> Result<T::Output, CaptureError> {
        self.check_task(T::KIND)?;
        serde_json::from_value(self.output.clone()).map_err(|e| CaptureError::Content {
            task: self.task,
            part: "output",
            message: e.to_string(),
        })
    }

    fn check_task(&self, expected: TaskKind) -> Result<(), CaptureError> {
        if self.task == expected {
            Ok(())
        } else {
            Err(CaptureError::WrongTask {
                expected,
                found: self.task,
            })
        }
    }

    /// The capture as JSON text.
    pub fn to_json(&self) -> Result<String, CaptureError> {
        serde_json::to_string(self).map_err(|e| CaptureError::Serialize(e.to_string()))
    }

    /// Parses capture JSON; `file` names the source in errors.
    pub fn from_json(text: &str, file: &str) -> Result<Self, CaptureError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| CaptureError::Parse {
                file: file.to_string(),
                message: e.to_string(),
            })?;
        let format = value.get("format").and_then(|f| f.as_str());
        if format != Some(CAPTURE_FORMAT) {
            return Err(CaptureError::Format {
                file: file.to_string(),
                message: format!(
                    "not a slamopt capture (field \"format\" is {}, expected \"{CAPTURE_FORMAT}\")",
                    format.map_or_else(|| "missing".to_string(), |f| format!("\"{f}\""))
                ),
            });
        }
        let version = value.get("version").and_then(|v| v.as_u64());
        if version != Some(u64::from(CAPTURE_VERSION)) {
            return Err(CaptureError::Format {
                file: file.to_string(),
                message: format!(
                    "capture version {} is not supported (this build reads version {CAPTURE_VERSION})",
                    version.map_or_else(|| "missing".to_string(), |v| v.to_string())
                ),
            });
        }
        serde_json::from_str(text).map_err(|e| CaptureError::Parse {
            file: file.to_string(),
            message: e.to_string(),
        })
    }

    /// Writes the capture to `path`.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), CaptureError> {
        let path = path.as_ref();
        std::fs::write(path, self.to_json()?).map_err(|source| CaptureError::Io {
            file: path.display().to_string(),
            source,
        })
    }

    /// Reads a capture from `path`; errors name the file.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, CaptureError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| CaptureError::Io {
            file: file.clone(),
            source,
        })?;
        Self::from_json(&text, &file)
    }
}

/// Re-solves the captured call with task `T` and `config`.
fn replay_task<T: Task>(
    capture: &Capture,
    config: &TaskSolverConfig,
    control: &TaskControl,
) -> Result<(serde_json::Value, TaskReport), CaptureError> {
    let input = capture.input::<T>()?;
    let (output, report) = T::solve(&input, config, control)?;
    let output =
        serde_json::to_value(&output).map_err(|e| CaptureError::Serialize(e.to_string()))?;
    Ok((output, report))
}

/// Re-solves the captured call with `config`, dispatching on the capture's task; returns the
/// new output (as JSON) and report.
pub fn replay_with_output(
    capture: &Capture,
    config: &TaskSolverConfig,
    control: &TaskControl,
) -> Result<(serde_json::Value, TaskReport), CaptureError> {
    match capture.task {
        TaskKind::Pose => replay_task::<PoseTask>(capture, config, control),
        TaskKind::LocalBa => replay_task::<LocalBaTask>(capture, config, control),
        TaskKind::GlobalBa => replay_task::<GlobalBaTask>(capture, config, control),
        TaskKind::Sim3 => replay_task::<Sim3Task>(capture, config, control),
        TaskKind::EssentialGraph => replay_task::<EssentialGraphTask>(capture, config, control),
        TaskKind::RotationGraph => replay_task::<RotationGraphTask>(capture, config, control),
    }
}

/// Re-solves the captured call with `config` and returns its report.
pub fn replay(capture: &Capture, config: &TaskSolverConfig) -> Result<TaskReport, CaptureError> {
    replay_with_output(capture, config, &TaskControl::default()).map(|(_, report)| report)
}
