//! The common description of a dataset sequence (kind, frames with stamps and image paths,
//! sensors, calibration and where it came from, ground truth), and [`open_sequence`], which
//! recognises the layout and applies the calibration precedence of design.md §4:
//! `--settings FILE`, then `settings.yaml` in the folder, then what the dataset implies
//! (TUM: `freiburg1|2|3` in the folder name selects the TUM1/2/3 preset; EuRoC:
//! `mav0/cam*/sensor.yaml`; KITTI: `calib.txt`).
//!
//! Stereo rectification ([`SequenceRectification`]): the `LEFT/RIGHT` matrices of the settings
//! file when it has them, else for EuRoC the Bouguet rectification of the two sensor.yaml
//! files. [`Sequence::settings_for`] gives the calibration a sensor runs with (stereo: the
//! rectified pinhole, no distortion, `bf = −P2[0,3]`) and [`Sequence::frame_reader`] the frames
//! (stereo: rectified images).

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Matrix4;

use crate::eval::TrajectoryFormat;
use crate::geometry::SE3;

use super::error::DatasetError;
use super::frames::{FrameOptions, FrameReader};
use super::rectify::{Interpolation, StereoRectification};
use super::settings::Settings;
use super::{euroc, kitti, tum};

/// The dataset layouts slamopt reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum DatasetKind {
    /// TUM RGB-D (`rgb.txt`, `depth.txt`, `groundtruth.txt`).
    #[serde(rename = "tum")]
    TumRgbd,
    /// EuRoC MAV, ASL layout (`mav0/cam0`, `mav0/cam1`).
    #[serde(rename = "euroc")]
    Euroc,
    /// KITTI odometry (`image_0`, `image_1`, `times.txt`, `calib.txt`).
    #[serde(rename = "kitti")]
    Kitti,
}

impl fmt::Display for DatasetKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DatasetKind::TumRgbd => "TUM RGB-D",
            DatasetKind::Euroc => "EuRoC MAV (ASL)",
            DatasetKind::Kitti => "KITTI odometry",
        })
    }
}

/// Sensor configurations a sequence can be run with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Sensor {
    /// One camera.
    Monocular,
    /// Two cameras (left/right pairs).
    Stereo,
    /// Colour plus registered depth.
    #[serde(rename = "rgbd")]
    RgbD,
}

impl fmt::Display for Sensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Sensor::Monocular => "monocular",
            Sensor::Stereo => "stereo",
            Sensor::RgbD => "rgbd",
        })
    }
}

/// One frame of a sequence: its stamp and image files (all paths absolute or relative to the
/// current directory, i.e. already joined with the dataset folder).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    /// 0-based index in the sequence.
    pub index: usize,
    /// Stamp in seconds (EuRoC: nanoseconds / 1e9).
    pub stamp: f64,
    /// Colour (TUM) or left grey image.
    pub image: PathBuf,
    /// Right image of a stereo pair, when paired.
    pub right: Option<PathBuf>,
    /// Associated depth image (TUM), when associated.
    pub depth: Option<PathBuf>,
    /// Stamp of the associated depth image.
    pub depth_stamp: Option<f64>,
}

/// Where the calibration of a sequence came from (first match of the precedence wins).
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationSource {
    /// `--settings FILE`.
    SettingsOption(PathBuf),
    /// `settings.yaml` in the dataset folder.
    DatasetSettings(PathBuf),
    /// An embedded preset implied by the folder name.
    Preset {
        /// The preset name (e.g. `TUM1`).
        name: String,
        /// Why it was chosen.
        reason: String,
    },
    /// EuRoC `mav0/cam0/sensor.yaml` (ORB parameters: ORB-SLAM2's EuRoC defaults).
    EurocSensorYaml(PathBuf),
    /// KITTI `calib.txt` (intrinsics, bf) with the ORB parameters of a preset.
    KittiCalib {
        /// The `calib.txt` file.
        path: PathBuf,
        /// The preset supplying ORB parameters and ThDepth.
        preset: String,
    },
}

impl fmt::Display for CalibrationSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibrationSource::SettingsOption(path) => {
                write!(f, "--settings {}", path.display())
            }
            CalibrationSource::DatasetSettings(path) => write!(f, "{}", path.display()),
            CalibrationSource::Preset { name, reason } => {
                write!(f, "preset {name} ({reason})")
            }
            CalibrationSource::EurocSensorYaml(path) => write!(f, "{}", path.display()),
            CalibrationSource::KittiCalib { path, preset } => {
                write!(
                    f,
                    "{} (ORB parameters from preset {preset})",
                    path.display()
                )
            }
        }
    }
}

/// Which body a ground-truth trajectory describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum GroundTruthFrame {
    /// The (left) camera.
    Camera,
    /// The IMU body (EuRoC `state_groundtruth_estimate0`): apply `T_BS` to compare with a camera.
    Body,
}

/// A ground-truth trajectory file of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// The file.
    pub path: PathBuf,
    /// Its format (for [`crate::eval::read_trajectory`]).
    pub format: TrajectoryFormat,
    /// What it describes.
    pub frame: GroundTruthFrame,
    /// KITTI: the times file giving one stamp per pose line.
    pub times: Option<PathBuf>,
}

impl GroundTruth {
    /// Reads the trajectory, with the stamps of the times file when there is one.
    pub fn read(&self) -> Result<crate::eval::Trajectory, crate::eval::EvalError> {
        let mut trajectory = crate::eval::read_trajectory(&self.path, self.format)?;
        if let Some(times) = &self.times {
            trajectory.set_stamps_from_times_file(times)?;
        }
        Ok(trajectory)
    }
}

/// What a layout reader found, before the calibration precedence is applied.
#[derive(Debug)]
pub(crate) struct LayoutScan {
    pub(crate) frames: Vec<FrameEntry>,
    pub(crate) sensors: Vec<Sensor>,
    pub(crate) ground_truth: Option<GroundTruth>,
    pub(crate) notes: Vec<String>,
}

/// `ORBextractor.nFeatures` of ORB-SLAM2's stereo `EuRoC.yaml`.
pub const EUROC_STEREO_FEATURES: u32 = 1200;

/// The stereo rectification of a sequence and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceRectification {
    /// `R1 R2 P1 P2` and the raw intrinsics of both cameras.
    pub rectification: StereoRectification,
    /// The settings file it was read from, or the files it was computed from (EuRoC:
    /// `mav0/cam0|cam1/sensor.yaml`).
    pub source: PathBuf,
    /// True when computed by [`super::rectify::stereo_rectify`], false when read from the
    /// settings' `LEFT/RIGHT` matrices.
    pub computed: bool,
}

impl fmt::Display for SequenceRectification {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.computed {
            write!(
                f,
                "stereo rectified: cv::stereoRectify (Bouguet, CALIB_ZERO_DISPARITY, alpha {}) of {}",
                super::euroc::STEREO_RECTIFY_ALPHA,
                self.source.display()
            )
        } else {
            write!(
                f,
                "stereo rectified with LEFT/RIGHT.K|D|R|P of {}",
                self.source.display()
            )
        }
    }
}

/// A dataset sequence ready to be iterated.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// The layout.
    pub kind: DatasetKind,
    /// The dataset folder.
    pub root: PathBuf,
    /// All frames, in stamp order.
    pub frames: Vec<FrameEntry>,
    /// Sensor configurations available (RGB-D when TUM has depth, stereo with two cameras,
    /// monocular always), the default first.
    pub sensors: Vec<Sensor>,
    /// Calibration and ORB parameters.
    pub settings: Settings,
    /// Where [`Sequence::settings`] came from.
    pub calibration_source: CalibrationSource,
    /// EuRoC: `T_BS` of cam0 (camera to body), row-major 4×4.
    pub body_from_camera: Option<Matrix4<f64>>,
    /// Ground truth, when the folder has one.
    pub ground_truth: Option<GroundTruth>,
    /// Stereo rectification, when the calibration has one (see the module docs).
    pub rectification: Option<SequenceRectification>,
    /// Remarks found while reading (ignored rows, skipped settings blocks...).
    pub notes: Vec<String>,
}

impl Sequence {
    /// The ground truth as camera-to-world poses with their stamps, sorted by time (`None`
    /// without ground truth). Body poses (EuRoC) are composed with the calibration's
    /// body-camera transform when there is one; a ground truth without stamps (KITTI without
    /// its times file) is an error naming the file.
    pub fn ground_truth_camera_poses(
        &self,
    ) -> Result<Option<Vec<(f64, SE3)>>, crate::eval::EvalError> {
        let Some(ground_truth) = self.ground_truth.as_ref() else {
            return Ok(None);
        };
        let reference = ground_truth.read()?;
        let stamps = reference
            .stamps
            .as_ref()
            .ok_or_else(|| crate::eval::EvalError::Empty {
                path: ground_truth.path.clone(),
                what: "ground truth without time stamps".into(),
            })?;
        let body_from_camera = (ground_truth.frame == GroundTruthFrame::Body)
            .then_some(self.body_from_camera)
            .flatten()
            .map(|m| SE3::from_matrix(&m));
        let mut poses: Vec<(f64, SE3)> = stamps
            .iter()
            .zip(&reference.poses)
            .map(|(t, pose)| {
                let world_body = SE3::from_matrix(&pose.to_matrix());
                (*t, body_from_camera.map_or(world_body, |b| world_body * b))
            })
            .collect();
        poses.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(Some(poses))
    }

    /// The default sensor configuration (design.md §4).
    pub fn default_sensor(&self) -> Sensor {
        self.sensors.first().copied().unwrap_or(Sensor::Monocular)
    }

    /// The frames usable with `sensor`: RGB-D needs an associated depth image, stereo a right image.
    pub fn frames_for(&self, sensor: Sensor) -> Vec<FrameEntry> {
        self.frames
            .iter()
            .filter(|frame| match sensor {
                Sensor::Monocular => true,
                Sensor::Stereo => frame.right.is_some(),
                Sensor::RgbD => frame.depth.is_some(),
            })
            .cloned()
            .collect()
    }

    /// The settings a run with `sensor` uses: for stereo with a rectification, the rectified
    /// pinhole of `P1` (no distortion), `bf = −P2[0,3]`, the rectified image size, and `ThDepth`
    /// 35 (ORB-SLAM2's stereo EuRoC value) when the settings have none; with the calibration
    /// implied by EuRoC's sensor.yaml also ORB-SLAM2's stereo `EuRoC.yaml` feature count
    /// (1200; its monocular file has 1000). Otherwise [`Sequence::settings`] unchanged.
    pub fn settings_for(&self, sensor: Sensor) -> Settings {
        let mut settings = self.settings.clone();
        if let (Sensor::Stereo, Some(rectified)) = (sensor, &self.rectification) {
            let rectification = &rectified.rectification;
            let pinhole = rectification.rectified_pinhole();
            let c = &mut settings.calibration;
            (c.fx, c.fy, c.cx, c.cy) = (pinhole.fx, pinhole.fy, pinhole.cx, pinhole.cy);
            (c.k1, c.k2, c.p1, c.p2, c.k3) = (0.0, 0.0, 0.0, 0.0, 0.0);
            c.bf = Some(rectification.bf());
            c.width = Some(rectification.width);
            c.height = Some(rectification.height);
            settings.th_depth = settings.th_depth.or(Some(35.0));
            if matches!(
                self.calibration_source,
                CalibrationSource::EurocSensorYaml(_)
            ) {
                settings.orb.n_features = EUROC_STEREO_FEATURES;
            }
        }
        settings
    }

    /// A frame reader over [`Sequence::frames_for`]`(sensor)`; for stereo with a
    /// rectification it computes the maps once and rectifies every left and right image
    /// (OpenCV's fixed-point `INTER_LINEAR`).
    pub fn frame_reader(
        &self,
        sensor: Sensor,
        options: FrameOptions,
    ) -> Result<FrameReader, DatasetError> {
        let rectifier = match (sensor, &self.rectification) {
            (Sensor::Stereo, Some(rectified)) => Some(Arc::new(
                rectified
                    .rectification
                    .maps(Interpolation::default())
                    .map_err(|err| DatasetError::Rectification {
                        path: rectified.source.clone(),
                        message: err.to_string(),
                    })?,
            )),
            _ => None,
        };
        Ok(FrameReader::with_rectifier(
            self.frames_for(sensor),
            options,
            rectifier,
        ))
    }

    /// Raw depth units per metre: `DepthMapFactor` of the settings, else TUM's 5000.
    pub fn depth_factor(&self) -> f64 {
        self.settings.depth_map_factor.unwrap_or(5000.0)
    }

    /// The frame stamps in seconds.
    pub fn stamps(&self) -> Vec<f64> {
        self.frames.iter().map(|frame| frame.stamp).collect()
    }
}

/// Recognises the layout of `dir`, reads its frame lists and ground-truth location, and its
/// calibration by the precedence of design.md §4 (`settings_option` is `--settings FILE`).
/// A folder holding both a TUM layout and an EuRoC-like `mav0/` (as `slamopt dataset synth`
/// writes) opens as TUM; use [`open_sequence_as`] for the other one.
pub fn open_sequence(dir: &Path, settings_option: Option<&Path>) -> Result<Sequence, DatasetError> {
    open_sequence_as(dir, None, settings_option)
}

/// [`open_sequence`] with the layout forced (`None`: recognise it).
pub fn open_sequence_as(
    dir: &Path,
    layout: Option<DatasetKind>,
    settings_option: Option<&Path>,
) -> Result<Sequence, DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::Read {
            path: dir.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "not a folder"),
        });
    }
    let kind = match layout {
        Some(kind) => kind,
        None => detect_kind(dir)?,
    };
    let scan = match kind {
        DatasetKind::TumRgbd => tum::scan(dir)?,
        DatasetKind::Euroc => euroc::scan(dir)?,
        DatasetKind::Kitti => kitti::scan(dir)?,
    };
    let body_from_camera = match kind {
        DatasetKind::Euroc => euroc::body_from_camera(dir)?,
        _ => None,
    };
    let dataset_settings = dir.join("settings.yaml");
    let (settings, calibration_source) = if let Some(path) = settings_option {
        (
            Settings::read(path)?,
            CalibrationSource::SettingsOption(path.to_path_buf()),
        )
    } else if dataset_settings.is_file() {
        (
            Settings::read(&dataset_settings)?,
            CalibrationSource::DatasetSettings(dataset_settings),
        )
    } else {
        match kind {
            DatasetKind::TumRgbd => tum::implied_calibration(dir)?,
            DatasetKind::Euroc => euroc::implied_calibration(dir)?,
            DatasetKind::Kitti => kitti::implied_calibration(dir)?,
        }
    };
    let rectification = match (&settings.rectification, kind) {
        (Some(rectification), _) => Some(SequenceRectification {
            rectification: rectification.clone(),
            source: match &calibration_source {
                CalibrationSource::SettingsOption(path)
                | CalibrationSource::DatasetSettings(path) => path.clone(),
                _ => dir.to_path_buf(),
            },
            computed: false,
        }),
        (None, DatasetKind::Euroc) if scan.sensors.contains(&Sensor::Stereo) => {
            euroc::implied_rectification(dir)?.map(|(rectification, source)| {
                SequenceRectification {
                    rectification,
                    source,
                    computed: true,
                }
            })
        }
        _ => None,
    };
    let mut notes = scan.notes;
    if let Some(rectified) = &rectification {
        let size = (
            settings
                .calibration
                .width
                .unwrap_or(rectified.rectification.width),
            settings
                .calibration
                .height
                .unwrap_or(rectified.rectification.height),
        );
        if size
            != (
                rectified.rectification.width,
                rectified.rectification.height,
            )
        {
            notes.push(format!(
                "the rectification is for {}x{} images, the calibration says {}x{}",
                rectified.rectification.width, rectified.rectification.height, size.0, size.1
            ));
        }
    }
    if layout.is_none() && kind == DatasetKind::TumRgbd && dir.join("mav0").is_dir() {
        notes.push(
            "the folder also has an EuRoC-like mav0/ (open it with layout euroc)".to_string(),
        );
    }
    for key in &settings.skipped {
        notes.push(format!(
            "settings: `{key}` (a nested block, e.g. !!opencv-matrix) is not used by slamopt"
        ));
    }
    Ok(Sequence {
        kind,
        root: dir.to_path_buf(),
        frames: scan.frames,
        sensors: scan.sensors,
        settings,
        calibration_source,
        body_from_camera,
        ground_truth: scan.ground_truth,
        rectification,
        notes,
    })
}

fn detect_kind(dir: &Path) -> Result<DatasetKind, DatasetError> {
    let exists = |name: &str| dir.join(name).exists();
    if exists("rgb.txt") || exists("depth.txt") || exists("groundtruth.txt") || exists("rgb") {
        Ok(DatasetKind::TumRgbd)
    } else if exists("mav0") {
        Ok(DatasetKind::Euroc)
    } else if exists("times.txt") || exists("image_0") || exists("calib.txt") {
        Ok(DatasetKind::Kitti)
    } else {
        Err(DatasetError::UnknownLayout {
            path: dir.to_path_buf(),
            message: "looked for mav0/, rgb.txt or depth.txt, times.txt or image_0/".to_string(),
        })
    }
}

/// Reads a whole text file, naming it on failure.
pub(crate) fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|source| DatasetError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Fails with [`DatasetError::MissingImage`] unless `image` is a file.
pub(crate) fn require_image(image: &Path, list: &Path, line: usize) -> Result<(), DatasetError> {
    if image.is_file() {
        Ok(())
    } else {
        Err(DatasetError::MissingImage {
            path: image.to_path_buf(),
            list: list.to_path_buf(),
            line,
        })
    }
}
