//! The error type of the dataset readers: every failure names the file (and line or settings
//! field) at fault, so that the command line can print it and exit with status 2.

use std::path::PathBuf;

/// Everything that can go wrong while opening a dataset, reading its settings or decoding frames.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file or folder could not be read (missing, unreadable).
    #[error("{path}: cannot read")]
    Read {
        /// The file that could not be read.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error("{path}: cannot write")]
    Write {
        /// The file that could not be written.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// One line of a list, csv, calibration or settings file is malformed.
    #[error("{path}:{line}: {message}")]
    Malformed {
        /// The file holding the bad line.
        path: PathBuf,
        /// The 1-based line number.
        line: usize,
        /// What is wrong with that line.
        message: String,
    },
    /// A settings field is missing or has a bad value.
    #[error("{path}: field `{field}`: {message}")]
    BadField {
        /// The settings file (or `preset:NAME`).
        path: PathBuf,
        /// The field name, e.g. `Camera.fx`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A frame list names an image that does not exist.
    #[error("{path}: image listed in {list}:{line} does not exist")]
    MissingImage {
        /// The missing image.
        path: PathBuf,
        /// The list that names it.
        list: PathBuf,
        /// The 1-based line of the list.
        line: usize,
    },
    /// An image could not be decoded (truncated, not a PNG, wrong pixel type).
    #[error("{path}: cannot decode image: {message}")]
    Decode {
        /// The image file.
        path: PathBuf,
        /// What the decoder said.
        message: String,
    },
    /// A folder is not a recognised dataset layout.
    #[error("{path}: not a TUM RGB-D, EuRoC or KITTI folder ({message})")]
    UnknownLayout {
        /// The folder.
        path: PathBuf,
        /// What was looked for.
        message: String,
    },
    /// A dataset holds no frame.
    #[error("{path}: no frames")]
    NoFrames {
        /// The frame list (or folder).
        path: PathBuf,
    },
    /// No calibration could be found by the precedence rules.
    #[error("{path}: no calibration found ({message}); pass --settings FILE")]
    NoCalibration {
        /// The dataset folder.
        path: PathBuf,
        /// Which sources were tried.
        message: String,
    },
    /// An unknown preset name.
    #[error("unknown settings preset `{name}` (known: {known})")]
    UnknownPreset {
        /// The requested name.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// The ground-truth file could not be read.
    #[error("ground truth: {0}")]
    GroundTruth(#[from] crate::eval::EvalError),
    /// Stereo rectification failed (degenerate calibration, image of the wrong size).
    #[error("{path}: stereo rectification: {message}")]
    Rectification {
        /// The calibration file or image at fault.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The background decoding thread stopped unexpectedly (a bug, not bad input).
    #[error("frame decoding thread stopped unexpectedly")]
    DecoderStopped,
}

impl DatasetError {
    /// True when the error is caused by the input (files, fields), false for internal failures.
    pub fn is_bad_input(&self) -> bool {
        !matches!(
            self,
            DatasetError::Write { .. } | DatasetError::DecoderStopped
        )
    }
}
