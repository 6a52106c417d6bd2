//! Dataset readers (TUM RGB-D, EuRoC ASL, KITTI odometry), ORB-SLAM2 settings YAML and the
//! synthetic sequence generator.
//!
//! [`open_sequence`] recognises a dataset folder, reads its frame lists and calibration
//! (precedence of design.md §4) into a [`Sequence`]; [`FrameReader`] decodes its images on a
//! background thread ahead of the consumer; [`summarize`] computes what `slamopt dataset info`
//! prints.
//!
//! Limitation: EuRoC images are not rectified; the stereo baseline `bf` derived from
//! `sensor.yaml` is only valid for rectified input (KITTI is rectified already).

pub mod associate;
pub mod error;
pub mod euroc;
pub mod frames;
pub mod info;
pub mod kitti;
pub mod sequence;
pub mod settings;
pub mod synth;
pub mod tum;

pub use associate::associate_stamps;
pub use error::DatasetError;
pub use frames::{DepthImage, Frame, FrameOptions, FrameReader, GreyImage, RgbImage};
pub use info::{summarize, GroundTruthCoverage, SequenceSummary};
pub use sequence::{
    open_sequence, open_sequence_as, CalibrationSource, DatasetKind, FrameEntry, GroundTruth,
    GroundTruthFrame, Sensor, Sequence,
};
pub use settings::{Calibration, OrbExtractorSettings, Settings, PRESET_NAMES};
