//! KITTI odometry reader: `times.txt` (one stamp in seconds per line), `image_0/NNNNNN.png`
//! (left) and `image_1/NNNNNN.png` (right), `calib.txt` (`P0:`/`P1:` 3×4 projection matrices
//! of the rectified cameras → fx, fy, cx, cy and bf = −P1\[0,3\]), ground truth
//! `poses/NN.txt` (KITTI format, one pose per frame).

use std::path::{Path, PathBuf};

use crate::eval::TrajectoryFormat;

use super::error::DatasetError;
use super::sequence::{
    read_text, require_image, CalibrationSource, FrameEntry, GroundTruth, GroundTruthFrame,
    LayoutScan, Sensor,
};
use super::settings::Settings;

/// Parses `times.txt`: one stamp (seconds) per non-blank line; returns (stamp, line).
pub fn parse_times(path: &Path, text: &str) -> Result<Vec<(f64, usize)>, DatasetError> {
    let mut stamps = Vec::new();
    for (index, raw_line) in text.lines().enumerate() {
        let trimmed = raw_line.trim();
        if trimmed.is_empty() {
            continue;
        }
        let stamp = trimmed
            .parse::<f64>()
            .ok()
            .filter(|stamp| stamp.is_finite())
            .ok_or_else(|| DatasetError::Malformed {
                path: path.to_path_buf(),
                line: index + 1,
                message: format!("`{trimmed}` is not a timestamp"),
            })?;
        stamps.push((stamp, index + 1));
    }
    Ok(stamps)
}

/// The projection matrices of `calib.txt` slamopt uses (row-major 3×4).
#[derive(Debug, Clone, PartialEq)]
pub struct KittiCalib {
    /// Left camera `P0`.
    pub p0: [f64; 12],
    /// Right camera `P1`, when present.
    pub p1: Option<[f64; 12]>,
}

/// Parses `calib.txt` (`Pn: 12 numbers` lines; other keys such as `Tr:` are ignored).
pub fn parse_calib(path: &Path, text: &str) -> Result<KittiCalib, DatasetError> {
    let mut p0 = None;
    let mut p1 = None;
    for (index, raw_line) in text.lines().enumerate() {
        let trimmed = raw_line.trim();
        if trimmed.is_empty() {
            continue;
        }
        let malformed = |message: String| DatasetError::Malformed {
            path: path.to_path_buf(),
            line: index + 1,
            message,
        };
        let Some((key, values)) = trimmed.split_once(':') else {
            return Err(malformed(format!(
                "expected `KEY: numbers`, found `{trimmed}`"
            )));
        };
        let target = match key.trim() {
            "P0" => &mut p0,
            "P1" => &mut p1,
            _ => continue,
        };
        let parsed: Vec<f64> = values
            .split_whitespace()
            .map(|item| {
                item.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| malformed(format!("`{item}` is not a finite number")))
            })
            .collect::<Result<_, _>>()?;
        let matrix: [f64; 12] = parsed.as_slice().try_into().map_err(|_| {
            malformed(format!(
                "{}: expected 12 numbers, found {}",
                key.trim(),
                parsed.len()
            ))
        })?;
        *target = Some(matrix);
    }
    let p0 = p0.ok_or_else(|| DatasetError::BadField {
        path: path.to_path_buf(),
        field: "P0".to_string(),
        message: "missing".to_string(),
    })?;
    if p0[0] <= 0.0 || p0[5] <= 0.0 {
        return Err(DatasetError::BadField {
            path: path.to_path_buf(),
            field: "P0".to_string(),
            message: "focal lengths P0[0,0], P0[1,1] must be > 0".to_string(),
        });
    }
    Ok(KittiCalib { p0, p1 })
}

fn sequence_name(dir: &Path) -> String {
    dir.canonicalize()
        .unwrap_or_else(|_| dir.to_path_buf())
        .file_name()
        .map(|name| name.to_string_lossy().into_owned())
        .unwrap_or_default()
}

pub(crate) fn scan(dir: &Path) -> Result<LayoutScan, DatasetError> {
    let times_path = dir.join("times.txt");
    let times = parse_times(&times_path, &read_text(&times_path)?)?;
    if times.is_empty() {
        return Err(DatasetError::NoFrames { path: times_path });
    }
    let has_right = dir.join("image_1").is_dir();
    let mut frames = Vec::with_capacity(times.len());
    for (index, &(stamp, line)) in times.iter().enumerate() {
        let name = format!("{index:06}.png");
        let image = dir.join("image_0").join(&name);
        require_image(&image, &times_path, line)?;
        let right = if has_right {
            let right = dir.join("image_1").join(&name);
            require_image(&right, &times_path, line)?;
            Some(right)
        } else {
            None
        };
        frames.push(FrameEntry {
            index,
            stamp,
            image,
            right,
            depth: None,
            depth_stamp: None,
        });
    }
    let sensors = if has_right {
        vec![Sensor::Stereo, Sensor::Monocular]
    } else {
        vec![Sensor::Monocular]
    };
    let name = sequence_name(dir);
    let candidates: [PathBuf; 3] = [
        dir.join("poses").join(format!("{name}.txt")),
        dir.join("../../poses").join(format!("{name}.txt")),
        dir.join("poses.txt"),
    ];
    let ground_truth = candidates
        .into_iter()
        .find(|path| path.is_file())
        .map(|path| GroundTruth {
            path,
            format: TrajectoryFormat::Kitti,
            frame: GroundTruthFrame::Camera,
            times: Some(times_path.clone()),
        });
    Ok(LayoutScan {
        frames,
        sensors,
        ground_truth,
        notes: Vec::new(),
    })
}

/// The preset whose ORB parameters ORB-SLAM2 uses for a KITTI sequence number.
fn preset_for(name: &str) -> &'static str {
    match name.parse::<u32>() {
        Ok(0..=2) => "KITTI00-02",
        Ok(3) => "KITTI03",
        _ => "KITTI04-12",
    }
}

pub(crate) fn implied_calibration(
    dir: &Path,
) -> Result<(Settings, CalibrationSource), DatasetError> {
    let path = dir.join("calib.txt");
    if !path.is_file() {
        return Err(DatasetError::NoCalibration {
            path: dir.to_path_buf(),
            message: "no settings.yaml and no calib.txt".to_string(),
        });
    }
    let calib = parse_calib(&path, &read_text(&path)?)?;
    let preset = preset_for(&sequence_name(dir));
    let mut settings = Settings::preset(preset)?;
    let c = &mut settings.calibration;
    c.fx = calib.p0[0];
    c.fy = calib.p0[5];
    c.cx = calib.p0[2];
    c.cy = calib.p0[6];
    c.k1 = 0.0;
    c.k2 = 0.0;
    c.p1 = 0.0;
    c.p2 = 0.0;
    c.k3 = 0.0;
    // Image sizes differ between KITTI sequences: read from the images instead.
    c.width = None;
    c.height = None;
    c.bf = match calib.p1 {
        Some(p1) if p1[3] < 0.0 => Some(-p1[3]),
        Some(p1) => {
            return Err(DatasetError::BadField {
                path,
                field: "P1".to_string(),
                message: format!("P1[0,3] = -fx·baseline must be < 0, found {}", p1[3]),
            })
        }
        None => None,
    };
    Ok((
        settings,
        CalibrationSource::KittiCalib {
            path,
            preset: preset.to_string(),
        },
    ))
}
