//! Dataset readers (TUM RGB-D, EuRoC ASL, KITTI odometry), ORB-SLAM2 settings YAML and the
//! synthetic sequence generator.
//!
//! [`open_sequence`] recognises a dataset folder, reads its frame lists and calibration
//! (precedence of design.md §4) into a [`Sequence`]; [`FrameReader`] decodes its images on a
//! background thread ahead of the consumer; [`summarize`] computes what `slamopt dataset info`
//! prints.
//!
//! Stereo rectification ([`rectify`]): EuRoC stereo pairs are rectified as ORB-SLAM2's
//! `stereo_euroc` does (`cv::stereoRectify` from the two sensor.yaml files, or the `LEFT/RIGHT`
//! matrices of a settings file; `cv::initUndistortRectifyMap` + `cv::remap` INTER_LINEAR);
//! [`Sequence::settings_for`] and [`Sequence::frame_reader`] hand a stereo run the rectified
//! calibration and images. KITTI is rectified already; monocular EuRoC uses the raw images with
//! their distortion.

pub mod associate;
pub mod error;
pub mod euroc;
pub mod frames;
pub mod info;
pub mod kitti;
pub mod rectify;
pub mod sequence;
pub mod settings;
pub mod synth;
pub mod tum;

pub use associate::associate_stamps;
pub use error::DatasetError;
pub use frames::{DepthImage, Frame, FrameOptions, FrameReader, GreyImage, RgbImage};
pub use info::{summarize, GroundTruthCoverage, SequenceSummary};
pub use rectify::{Interpolation, StereoRectification, StereoRectifier};
pub use sequence::{
    open_sequence, open_sequence_as, CalibrationSource, DatasetKind, FrameEntry, GroundTruth,
    GroundTruthFrame, Sensor, Sequence, SequenceRectification,
};
pub use settings::{Calibration, OrbExtractorSettings, Settings, PRESET_NAMES};
