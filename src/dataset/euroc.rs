//! EuRoC MAV reader (ASL layout): `mav0/cam0|cam1/data.csv` (`ns,filename`), images in
//! `data/`, and `sensor.yaml` (intrinsics, radial-tangential distortion, `T_BS`, resolution,
//! rate). Left and right frames are paired by identical nanosecond stamps (the cameras are
//! hardware-synchronised); right rows without a left partner are ignored and noted.
//!
//! Stereo: [`implied_rectification`] runs Bouguet's rectification ([`stereo_rectify`],
//! `CALIB_ZERO_DISPARITY`, alpha [`STEREO_RECTIFY_ALPHA`]) on the two sensor.yaml files (the
//! right-from-left transform is `T_BS(cam1)⁻¹ · T_BS(cam0)`), giving the rectified pinhole and
//! `bf = −P2[0,3]` used for stereo runs, whose images the frame reader rectifies. The rotations
//! equal those of ORB-SLAM2's stereo `EuRoC.yaml` to 1e-12; its `P` (fx 435.205, cx 367.452,
//! cy 252.201, bf 47.906) came from an older OpenCV and differs from OpenCV 4/5's alpha-0 result
//! (fx 436.244, cx 364.441, cy 256.952, bf 48.021) by 0.24 % in focal length. Monocular runs use
//! the raw cam0 image and distortion (as ORB-SLAM2's `mono_euroc`); the raw calibration's `bf`
//! is the `T_BS` baseline times the raw fx, an approximation kept for reference.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use crate::geometry::{PinholeCamera, RadTan};

use crate::eval::TrajectoryFormat;

use super::error::DatasetError;
use super::rectify::{stereo_rectify, RawCamera, RawStereoPair, RectifyError, StereoRectification};
use super::sequence::{
    read_text, require_image, CalibrationSource, FrameEntry, GroundTruth, GroundTruthFrame,
    LayoutScan, Sensor,
};
use super::settings::{parse_number_list, Calibration, OrbExtractorSettings, Settings};

/// One row of a camera `data.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRow {
    /// Stamp in nanoseconds.
    pub stamp_ns: u64,
    /// Image file name inside `data/`.
    pub file_name: String,
    /// 1-based line in `data.csv`.
    pub line: usize,
}

/// Parses a camera `data.csv` (`#` header, then `ns,filename`).
pub fn parse_camera_csv(path: &Path, text: &str) -> Result<Vec<CameraRow>, DatasetError> {
    let mut rows = Vec::new();
    for (index, raw_line) in text.lines().enumerate() {
        let line = index + 1;
        let trimmed = raw_line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let malformed = |message: String| DatasetError::Malformed {
            path: path.to_path_buf(),
            line,
            message,
        };
        let Some((stamp, file_name)) = trimmed.split_once(',') else {
            return Err(malformed(format!(
                "expected `ns,filename`, found `{trimmed}`"
            )));
        };
        let stamp_ns = stamp
            .trim()
            .parse::<u64>()
            .map_err(|_| malformed(format!("`{}` is not a nanosecond stamp", stamp.trim())))?;
        let file_name = file_name.trim();
        if file_name.is_empty() {
            return Err(malformed("empty file name".to_string()));
        }
        rows.push(CameraRow {
            stamp_ns,
            file_name: file_name.to_string(),
            line,
        });
    }
    Ok(rows)
}

/// The fields of a camera `sensor.yaml` slamopt uses.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSensor {
    /// `intrinsics: [fu, fv, cu, cv]`.
    pub intrinsics: [f64; 4],
    /// `distortion_coefficients: [k1, k2, p1, p2]` (radial-tangential).
    pub distortion: [f64; 4],
    /// `resolution: [width, height]`.
    pub resolution: [u32; 2],
    /// `rate_hz`.
    pub rate_hz: f64,
    /// `T_BS.data`: camera to body, 4×4.
    pub body_from_sensor: Matrix4<f64>,
}

/// Flattens a sensor.yaml into `key` / `parent.key` → (value text, line); `[...]` values may
/// span several lines.
fn flatten_sensor_yaml(
    path: &Path,
    text: &str,
) -> Result<BTreeMap<String, (String, usize)>, DatasetError> {
    let mut values = BTreeMap::new();
    let mut parent: Option<String> = None;
    let mut open: Option<(String, String, usize)> = None;
    for (index, raw_line) in text.lines().enumerate() {
        let line = index + 1;
        let content = raw_line.split('#').next().unwrap_or("");
        if let Some((key, mut value, start)) = open.take() {
            value.push(' ');
            value.push_str(content.trim());
            if value.contains(']') {
                values.insert(key, (value, start));
            } else {
                open = Some((key, value, start));
            }
            continue;
        }
        let trimmed = content.trim();
        if trimmed.is_empty() || trimmed.starts_with('%') || trimmed == "---" {
            continue;
        }
        let Some((key, value)) = trimmed.split_once(':') else {
            return Err(DatasetError::Malformed {
                path: path.to_path_buf(),
                line,
                message: format!("expected `key: value`, found `{trimmed}`"),
            });
        };
        let indented = content.starts_with([' ', '\t']);
        let key = match (&parent, indented) {
            (Some(parent), true) => format!("{parent}.{}", key.trim()),
            _ => key.trim().to_string(),
        };
        let value = value.trim().to_string();
        if !indented {
            parent = value.is_empty().then(|| key.clone());
        }
        if value.starts_with('[') && !value.contains(']') {
            open = Some((key, value, line));
        } else {
            values.insert(key, (value, line));
        }
    }
    if let Some((key, _, start)) = open {
        return Err(DatasetError::Malformed {
            path: path.to_path_buf(),
            line: start,
            message: format!("`{key}`: unterminated `[` list"),
        });
    }
    Ok(values)
}

fn numbers(
    path: &Path,
    values: &BTreeMap<String, (String, usize)>,
    field: &str,
    count: usize,
) -> Result<Vec<f64>, DatasetError> {
    let bad = |message: String| DatasetError::BadField {
        path: path.to_path_buf(),
        field: field.to_string(),
        message,
    };
    let (text, line) = values
        .get(field)
        .ok_or_else(|| bad("missing".to_string()))?;
    let inner = text.trim().trim_start_matches('[').trim_end_matches(']');
    let parsed = parse_number_list(inner)
        .map_err(|item| bad(format!("line {line}: `{item}` is not a finite number")))?;
    if parsed.len() != count {
        return Err(bad(format!(
            "line {line}: expected {count} numbers, found {}",
            parsed.len()
        )));
    }
    Ok(parsed)
}

/// Reads a camera `sensor.yaml`.
pub fn read_camera_sensor(path: &Path) -> Result<CameraSensor, DatasetError> {
    let values = flatten_sensor_yaml(path, &read_text(path)?)?;
    let bad = |field: &str, message: String| DatasetError::BadField {
        path: path.to_path_buf(),
        field: field.to_string(),
        message,
    };
    let intrinsics = numbers(path, &values, "intrinsics", 4)?;
    if intrinsics[0] <= 0.0 || intrinsics[1] <= 0.0 {
        return Err(bad("intrinsics", "focal lengths must be > 0".to_string()));
    }
    if let Some((model, _)) = values.get("distortion_model") {
        if model != "radial-tangential" {
            return Err(bad(
                "distortion_model",
                format!("`{model}` is not supported (only radial-tangential)"),
            ));
        }
    }
    let distortion = numbers(path, &values, "distortion_coefficients", 4)?;
    let resolution = numbers(path, &values, "resolution", 2)?;
    if resolution
        .iter()
        .any(|&v| v < 1.0 || v.fract() != 0.0 || v > f64::from(u32::MAX))
    {
        return Err(bad(
            "resolution",
            "must be two positive integers".to_string(),
        ));
    }
    let rate_hz = numbers(path, &values, "rate_hz", 1)?[0];
    if rate_hz <= 0.0 {
        return Err(bad("rate_hz", format!("must be > 0, found {rate_hz}")));
    }
    let t_bs = numbers(path, &values, "T_BS.data", 16)?;
    Ok(CameraSensor {
        intrinsics: [intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]],
        distortion: [distortion[0], distortion[1], distortion[2], distortion[3]],
        // Integral and in range (checked above).
        resolution: [resolution[0] as u32, resolution[1] as u32],
        rate_hz,
        body_from_sensor: Matrix4::from_row_slice(&t_bs),
    })
}

fn camera_dir(dir: &Path, camera: &str) -> PathBuf {
    dir.join("mav0").join(camera)
}

fn read_camera_rows(dir: &Path, camera: &str) -> Result<(PathBuf, Vec<CameraRow>), DatasetError> {
    let csv = camera_dir(dir, camera).join("data.csv");
    let rows = parse_camera_csv(&csv, &read_text(&csv)?)?;
    Ok((csv, rows))
}

pub(crate) fn scan(dir: &Path) -> Result<LayoutScan, DatasetError> {
    let (left_csv, mut left) = read_camera_rows(dir, "cam0")?;
    if left.is_empty() {
        return Err(DatasetError::NoFrames { path: left_csv });
    }
    left.sort_by_key(|row| row.stamp_ns);
    let left_images = camera_dir(dir, "cam0").join("data");
    let mut notes = Vec::new();
    let mut right_by_stamp: HashMap<u64, CameraRow> = HashMap::new();
    let mut right_csv = None;
    if camera_dir(dir, "cam1").join("data.csv").is_file() {
        let (csv, rows) = read_camera_rows(dir, "cam1")?;
        right_by_stamp = rows.into_iter().map(|row| (row.stamp_ns, row)).collect();
        right_csv = Some(csv);
    }
    let right_images = camera_dir(dir, "cam1").join("data");
    let mut frames = Vec::with_capacity(left.len());
    let mut paired = 0;
    for (index, row) in left.iter().enumerate() {
        let image = left_images.join(&row.file_name);
        require_image(&image, &left_csv, row.line)?;
        let right = match (right_by_stamp.remove(&row.stamp_ns), &right_csv) {
            (Some(right_row), Some(csv)) => {
                let right_image = right_images.join(&right_row.file_name);
                require_image(&right_image, csv, right_row.line)?;
                paired += 1;
                Some(right_image)
            }
            _ => None,
        };
        frames.push(FrameEntry {
            index,
            // Seconds; exact to well below a microsecond for EuRoC's 1.4e18 ns stamps.
            stamp: row.stamp_ns as f64 * 1e-9,
            image,
            right,
            depth: None,
            depth_stamp: None,
        });
    }
    let mut sensors = vec![Sensor::Monocular];
    if let Some(csv) = &right_csv {
        if !right_by_stamp.is_empty() {
            notes.push(format!(
                "{}: {} rows have no cam0 frame with the same stamp (ignored)",
                csv.display(),
                right_by_stamp.len()
            ));
        }
        if paired < frames.len() {
            notes.push(format!(
                "{} of {} cam0 frames have no cam1 partner",
                frames.len() - paired,
                frames.len()
            ));
        }
        if paired > 0 {
            sensors.insert(0, Sensor::Stereo);
        }
    }
    Ok(LayoutScan {
        frames,
        sensors,
        ground_truth: find_ground_truth(dir)?,
        notes,
    })
}

/// Left-camera ground truth (`*.tum` in the folder, e.g. `V101_GT_left_cam.tum`) first, else
/// the body ground truth `mav0/state_groundtruth_estimate0/data.csv`.
fn find_ground_truth(dir: &Path) -> Result<Option<GroundTruth>, DatasetError> {
    let entries = std::fs::read_dir(dir).map_err(|source| DatasetError::Read {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut tum_files: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|entry| entry.path())
        .filter(|path| path.is_file() && path.extension().is_some_and(|ext| ext == "tum"))
        .collect();
    tum_files.sort();
    if let Some(path) = tum_files.into_iter().next() {
        return Ok(Some(GroundTruth {
            path,
            format: TrajectoryFormat::Tum,
            frame: GroundTruthFrame::Camera,
            times: None,
        }));
    }
    let body = dir.join("mav0/state_groundtruth_estimate0/data.csv");
    Ok(body.is_file().then_some(GroundTruth {
        path: body,
        format: TrajectoryFormat::EurocCsv,
        frame: GroundTruthFrame::Body,
        times: None,
    }))
}

pub(crate) fn body_from_camera(dir: &Path) -> Result<Option<Matrix4<f64>>, DatasetError> {
    let path = camera_dir(dir, "cam0").join("sensor.yaml");
    if !path.is_file() {
        return Ok(None);
    }
    Ok(Some(read_camera_sensor(&path)?.body_from_sensor))
}

pub(crate) fn implied_calibration(
    dir: &Path,
) -> Result<(Settings, CalibrationSource), DatasetError> {
    let path = camera_dir(dir, "cam0").join("sensor.yaml");
    if !path.is_file() {
        return Err(DatasetError::NoCalibration {
            path: dir.to_path_buf(),
            message: format!("no settings.yaml and no {}", path.display()),
        });
    }
    let left = read_camera_sensor(&path)?;
    let right_path = camera_dir(dir, "cam1").join("sensor.yaml");
    let bf = if right_path.is_file() {
        let right = read_camera_sensor(&right_path)?;
        let baseline = (right.body_from_sensor.fixed_view::<3, 1>(0, 3)
            - left.body_from_sensor.fixed_view::<3, 1>(0, 3))
        .norm();
        (baseline > 0.0).then_some(baseline * left.intrinsics[0])
    } else {
        None
    };
    let [fx, fy, cx, cy] = left.intrinsics;
    let [k1, k2, p1, p2] = left.distortion;
    let settings = Settings {
        calibration: Calibration {
            fx,
            fy,
            cx,
            cy,
            k1,
            k2,
            p1,
            p2,
            k3: 0.0,
            width: Some(left.resolution[0]),
            height: Some(left.resolution[1]),
            fps: Some(left.rate_hz),
            bf,
            rgb_order: Some(true),
        },
        // ORB-SLAM2's stereo EuRoC.yaml: ThDepth 35.
        th_depth: bf.map(|_| 35.0),
        depth_map_factor: None,
        orb: OrbExtractorSettings::default(),
        skipped: Vec::new(),
        rectification: None,
    };
    Ok((settings, CalibrationSource::EurocSensorYaml(path)))
}

/// The `alpha` of `cv::stereoRectify` slamopt uses for EuRoC: 0 (only valid pixels; the
/// closest to ORB-SLAM2's published `EuRoC.yaml`, see the module docs).
pub const STEREO_RECTIFY_ALPHA: f64 = 0.0;

/// The raw stereo pair described by two sensor.yaml files (right from left =
/// `T_BS(right)⁻¹ · T_BS(left)`).
pub fn raw_stereo_pair(
    left: &CameraSensor,
    right: &CameraSensor,
) -> Result<RawStereoPair, RectifyError> {
    if left.resolution != right.resolution {
        return Err(RectifyError::BadValue {
            what: "resolution",
            message: format!(
                "cam0 is {}x{}, cam1 {}x{} (one image size is supported)",
                left.resolution[0], left.resolution[1], right.resolution[0], right.resolution[1]
            ),
        });
    }
    let sensor_from_body = right
        .body_from_sensor
        .try_inverse()
        .ok_or(RectifyError::Singular { what: "cam1 T_BS" })?;
    let right_from_left = sensor_from_body * left.body_from_sensor;
    let camera = |sensor: &CameraSensor| {
        let [fx, fy, cx, cy] = sensor.intrinsics;
        let [k1, k2, p1, p2] = sensor.distortion;
        RawCamera {
            pinhole: PinholeCamera::new(fx, fy, cx, cy),
            distortion: RadTan::new(k1, k2, p1, p2, 0.0),
        }
    };
    Ok(RawStereoPair {
        left: camera(left),
        right: camera(right),
        width: left.resolution[0],
        height: left.resolution[1],
        right_from_left_rotation: right_from_left.fixed_view::<3, 3>(0, 0).into_owned(),
        right_from_left_translation: right_from_left.fixed_view::<3, 1>(0, 3).into_owned(),
    })
}

/// The stereo rectification implied by `mav0/cam0|cam1/sensor.yaml`, with the path
/// `DIR/mav0/cam0|cam1/sensor.yaml` naming its source; `None` without both sensor.yaml files. A degenerate pair (zero baseline, bad resolution)
/// is an error naming cam1's sensor.yaml.
pub fn implied_rectification(
    dir: &Path,
) -> Result<Option<(StereoRectification, PathBuf)>, DatasetError> {
    let left_path = camera_dir(dir, "cam0").join("sensor.yaml");
    let right_path = camera_dir(dir, "cam1").join("sensor.yaml");
    if !left_path.is_file() || !right_path.is_file() {
        return Ok(None);
    }
    let left = read_camera_sensor(&left_path)?;
    let right = read_camera_sensor(&right_path)?;
    let rectification = raw_stereo_pair(&left, &right)
        .and_then(|pair| stereo_rectify(&pair, STEREO_RECTIFY_ALPHA))
        .map_err(|err| DatasetError::Rectification {
            path: right_path.clone(),
            message: err.to_string(),
        })?;
    Ok(Some((
        rectification,
        dir.join("mav0/cam0|cam1/sensor.yaml"),
    )))
}
