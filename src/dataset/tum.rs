//! TUM RGB-D reader: `rgb.txt` and `depth.txt` (`stamp path` lines after `#` comments),
//! colour/depth association like TUM's `associate.py` (0.02 s), `groundtruth.txt`.

use std::path::Path;

use crate::eval::TrajectoryFormat;

use super::associate::associate_stamps;
use super::error::DatasetError;
use super::sequence::{
    read_text, require_image, CalibrationSource, FrameEntry, GroundTruth, GroundTruthFrame,
    LayoutScan, Sensor,
};
use super::settings::Settings;

/// Maximum colour/depth stamp difference of the association (associate.py's default), seconds.
pub const ASSOCIATION_MAX_DIFFERENCE: f64 = 0.02;

/// One entry of a TUM list file.
#[derive(Debug, Clone, PartialEq)]
pub struct ListEntry {
    /// Stamp in seconds.
    pub stamp: f64,
    /// Path relative to the dataset folder.
    pub relative_path: String,
    /// 1-based line in the list file.
    pub line: usize,
}

/// Parses a TUM list (`rgb.txt`, `depth.txt`) as associate.py does: `,` and tabs count as
/// spaces, lines starting with `#` and blank lines are skipped; each other line needs a stamp
/// and a path.
pub fn parse_list(path: &Path, text: &str) -> Result<Vec<ListEntry>, DatasetError> {
    let mut entries = Vec::new();
    for (index, raw_line) in text.lines().enumerate() {
        let line = index + 1;
        if raw_line.starts_with('#') || raw_line.trim().is_empty() {
            continue;
        }
        let cleaned = raw_line.replace([',', '\t'], " ");
        let fields: Vec<&str> = cleaned.split_whitespace().collect();
        let malformed = |message: String| DatasetError::Malformed {
            path: path.to_path_buf(),
            line,
            message,
        };
        if fields.len() < 2 {
            return Err(malformed(format!(
                "expected `timestamp filename`, found `{}`",
                raw_line.trim()
            )));
        }
        let stamp: f64 = fields[0]
            .parse()
            .ok()
            .filter(|stamp: &f64| stamp.is_finite())
            .ok_or_else(|| malformed(format!("`{}` is not a timestamp", fields[0])))?;
        entries.push(ListEntry {
            stamp,
            relative_path: fields[1].to_string(),
            line,
        });
    }
    Ok(entries)
}

fn read_list(dir: &Path, name: &str) -> Result<Vec<ListEntry>, DatasetError> {
    let path = dir.join(name);
    let entries = parse_list(&path, &read_text(&path)?)?;
    if entries.is_empty() {
        return Err(DatasetError::NoFrames { path });
    }
    for entry in &entries {
        require_image(&dir.join(&entry.relative_path), &path, entry.line)?;
    }
    Ok(entries)
}

pub(crate) fn scan(dir: &Path) -> Result<LayoutScan, DatasetError> {
    let mut rgb = read_list(dir, "rgb.txt")?;
    // ORB-SLAM2 and associate.py consume frames in stamp order.
    rgb.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
    let mut frames: Vec<FrameEntry> = rgb
        .iter()
        .enumerate()
        .map(|(index, entry)| FrameEntry {
            index,
            stamp: entry.stamp,
            image: dir.join(&entry.relative_path),
            right: None,
            depth: None,
            depth_stamp: None,
        })
        .collect();
    let mut notes = Vec::new();
    let mut sensors = vec![Sensor::Monocular];
    if dir.join("depth.txt").is_file() {
        let depth = read_list(dir, "depth.txt")?;
        let rgb_stamps: Vec<f64> = rgb.iter().map(|entry| entry.stamp).collect();
        let depth_stamps: Vec<f64> = depth.iter().map(|entry| entry.stamp).collect();
        let pairs = associate_stamps(&rgb_stamps, &depth_stamps, 0.0, ASSOCIATION_MAX_DIFFERENCE);
        for &(i, j) in &pairs {
            frames[i].depth = Some(dir.join(&depth[j].relative_path));
            frames[i].depth_stamp = Some(depth[j].stamp);
        }
        if pairs.len() < rgb.len() {
            notes.push(format!(
                "{} of {} colour frames have no depth within {} s",
                rgb.len() - pairs.len(),
                rgb.len(),
                ASSOCIATION_MAX_DIFFERENCE
            ));
        }
        if !pairs.is_empty() {
            sensors.insert(0, Sensor::RgbD);
        }
    } else {
        notes.push("no depth.txt: monocular only".to_string());
    }
    let groundtruth = dir.join("groundtruth.txt");
    let ground_truth = groundtruth.is_file().then_some(GroundTruth {
        path: groundtruth,
        format: TrajectoryFormat::Tum,
        frame: GroundTruthFrame::Camera,
        times: None,
    });
    Ok(LayoutScan {
        frames,
        sensors,
        ground_truth,
        notes,
    })
}

pub(crate) fn implied_calibration(
    dir: &Path,
) -> Result<(Settings, CalibrationSource), DatasetError> {
    let name = dir
        .canonicalize()
        .unwrap_or_else(|_| dir.to_path_buf())
        .file_name()
        .map(|name| name.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    for (marker, preset) in [
        ("freiburg1", "TUM1"),
        ("freiburg2", "TUM2"),
        ("freiburg3", "TUM3"),
    ] {
        if name.contains(marker) {
            return Ok((
                Settings::preset(preset)?,
                CalibrationSource::Preset {
                    name: preset.to_string(),
                    reason: format!("`{marker}` in the folder name"),
                },
            ));
        }
    }
    Err(DatasetError::NoCalibration {
        path: dir.to_path_buf(),
        message: "no settings.yaml and no freiburg1|2|3 in the folder name".to_string(),
    })
}
