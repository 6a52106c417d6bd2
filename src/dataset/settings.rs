//! ORB-SLAM2 settings files (OpenCV FileStorage YAML, `%YAML:1.0`, flat `Key.name: value`
//! lines), read and written by a small hand-written parser, and the presets of `datasets/`
//! (ORB-SLAM2's published values, embedded in the binary).
//!
//! Parsing rules: `%` directives and `---` are ignored; `#` starts a comment outside double
//! quotes; a top-level line is `key: value`. Nested blocks (a key with an empty value, or a
//! tagged value such as `!!opencv-matrix` in ORB-SLAM2's stereo `EuRoC.yaml`, followed by
//! indented lines) are skipped and listed in [`Settings::skipped`], except ORB-SLAM2's stereo
//! rectification: when all of `LEFT.K|D|R|P` and `RIGHT.K|D|R|P` (`!!opencv-matrix` blocks) and
//! `LEFT.width|height` are present they are read into [`Settings::rectification`] (shapes
//! checked: K, R 3×3, D 4 or 5 values, P 3×4), as `stereo_euroc` reads them for
//! `cv::initUndistortRectifyMap`. A repeated key keeps its last value (ORB-SLAM2's
//! `TUM2.yaml` repeats `Camera.width`). Missing `ORBextractor.*` fields take ORB-SLAM2's
//! usual values (1000, 1.2, 8, 20, 7); a missing `Camera.fx|fy|cx|cy` or any unparsable or
//! out-of-range value is an error naming the file and the field.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix3x4};

use crate::geometry::{PinholeCamera, RadTan, StereoCamera};

use super::error::DatasetError;
use super::rectify::{RectifiedCamera, StereoRectification};

/// Intrinsics, distortion and image geometry of the (left) camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Focal length in x (pixels).
    pub fx: f64,
    /// Focal length in y (pixels).
    pub fy: f64,
    /// Principal point x (pixels).
    pub cx: f64,
    /// Principal point y (pixels).
    pub cy: f64,
    /// Radial distortion k1.
    pub k1: f64,
    /// Radial distortion k2.
    pub k2: f64,
    /// Tangential distortion p1.
    pub p1: f64,
    /// Tangential distortion p2.
    pub p2: f64,
    /// Radial distortion k3 (0 when absent).
    pub k3: f64,
    /// Image width in pixels, when known.
    pub width: Option<u32>,
    /// Image height in pixels, when known.
    pub height: Option<u32>,
    /// Frame rate (Hz), when known.
    pub fps: Option<f64>,
    /// Stereo baseline times fx (pixels·m), for stereo and RGB-D.
    pub bf: Option<f64>,
    /// `Camera.RGB`: true when colour images are RGB ordered (1), false for BGR (0).
    pub rgb_order: Option<bool>,
}

impl Calibration {
    /// The pinhole model of these intrinsics.
    pub fn pinhole(&self) -> PinholeCamera {
        PinholeCamera::new(self.fx, self.fy, self.cx, self.cy)
    }

    /// The radial-tangential distortion (k1 k2 p1 p2 k3).
    pub fn distortion(&self) -> RadTan {
        RadTan::new(self.k1, self.k2, self.p1, self.p2, self.k3)
    }

    /// The rectified stereo model when `bf` is known.
    pub fn stereo(&self) -> Option<StereoCamera> {
        self.bf.map(|bf| StereoCamera::new(self.pinhole(), bf))
    }

    /// Undistorts a keypoint (pixels) with [`RadTan::undistort_point`]; identity without distortion.
    pub fn undistort_keypoint(&self, pixel: &nalgebra::Vector2<f64>) -> nalgebra::Vector2<f64> {
        let distortion = self.distortion();
        if distortion.is_zero() {
            *pixel
        } else {
            distortion.undistort_point(&self.pinhole(), pixel)
        }
    }
}

/// ORB extractor parameters (`ORBextractor.*`).
#[derive(Debug, Clone, PartialEq)]
pub struct OrbExtractorSettings {
    /// Features per image.
    pub n_features: u32,
    /// Scale factor between pyramid levels (> 1).
    pub scale_factor: f64,
    /// Number of pyramid levels.
    pub n_levels: u32,
    /// Initial FAST threshold.
    pub ini_th_fast: u32,
    /// Fallback FAST threshold.
    pub min_th_fast: u32,
}

impl Default for OrbExtractorSettings {
    fn default() -> Self {
        OrbExtractorSettings {
            n_features: 1000,
            scale_factor: 1.2,
            n_levels: 8,
            ini_th_fast: 20,
            min_th_fast: 7,
        }
    }
}

/// An ORB-SLAM2 settings file.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// Camera calibration (`Camera.*`).
    pub calibration: Calibration,
    /// Close/far depth threshold in baselines (`ThDepth`).
    pub th_depth: Option<f64>,
    /// Raw depth units per metre (`DepthMapFactor`, 5000 for TUM).
    pub depth_map_factor: Option<f64>,
    /// ORB extractor parameters.
    pub orb: OrbExtractorSettings,
    /// Keys present in the file but not interpreted (nested blocks such as `!!opencv-matrix`).
    pub skipped: Vec<String>,
    /// ORB-SLAM2's stereo rectification (`LEFT.*`, `RIGHT.*`), when the file has all of it.
    pub rectification: Option<StereoRectification>,
}

/// The `!!opencv-matrix` keys of ORB-SLAM2's stereo rectification.
const RECTIFICATION_MATRICES: [&str; 8] = [
    "LEFT.K", "LEFT.D", "LEFT.R", "LEFT.P", "RIGHT.K", "RIGHT.D", "RIGHT.R", "RIGHT.P",
];

/// A nested `!!opencv-matrix` block: its indented body lines joined, and its first line.
struct MatrixBlock {
    body: String,
    line: usize,
}

/// Names of the embedded presets (`datasets/NAME.yaml`).
pub const PRESET_NAMES: [&str; 7] = [
    "TUM1",
    "TUM2",
    "TUM3",
    "EuRoC",
    "KITTI00-02",
    "KITTI03",
    "KITTI04-12",
];

fn preset_text(name: &str) -> Option<&'static str> {
    Some(match name {
        "TUM1" => include_str!("../../datasets/TUM1.yaml"),
        "TUM2" => include_str!("../../datasets/TUM2.yaml"),
        "TUM3" => include_str!("../../datasets/TUM3.yaml"),
        "EuRoC" => include_str!("../../datasets/EuRoC.yaml"),
        "KITTI00-02" => include_str!("../../datasets/KITTI00-02.yaml"),
        "KITTI03" => include_str!("../../datasets/KITTI03.yaml"),
        "KITTI04-12" => include_str!("../../datasets/KITTI04-12.yaml"),
        _ => return None,
    })
}

/// The raw `key: value` entries of a settings file, with their line numbers.
struct RawEntries {
    path: PathBuf,
    values: BTreeMap<String, (String, usize)>,
}

impl RawEntries {
    fn bad(&self, field: &str, message: String) -> DatasetError {
        DatasetError::BadField {
            path: self.path.clone(),
            field: field.to_string(),
            message,
        }
    }

    fn real(&self, field: &str) -> Result<Option<f64>, DatasetError> {
        let Some((text, line)) = self.values.get(field) else {
            return Ok(None);
        };
        match text.parse::<f64>() {
            Ok(value) if value.is_finite() => Ok(Some(value)),
            _ => Err(self.bad(
                field,
                format!("line {line}: `{text}` is not a finite number"),
            )),
        }
    }

    fn required_real(&self, field: &str) -> Result<f64, DatasetError> {
        self.real(field)?
            .ok_or_else(|| self.bad(field, "missing".to_string()))
    }

    fn positive(&self, field: &str) -> Result<Option<f64>, DatasetError> {
        match self.real(field)? {
            Some(value) if value <= 0.0 => {
                Err(self.bad(field, format!("must be > 0, found {value}")))
            }
            other => Ok(other),
        }
    }

    fn integer(&self, field: &str, min: u32) -> Result<Option<u32>, DatasetError> {
        let Some(value) = self.real(field)? else {
            return Ok(None);
        };
        if value.fract() != 0.0 || value < f64::from(min) || value > f64::from(u32::MAX) {
            return Err(self.bad(field, format!("must be an integer >= {min}, found {value}")));
        }
        // Exact: integral and within u32 range (checked above).
        Ok(Some(value as u32))
    }
}

fn strip_comment(line: &str) -> &str {
    let mut in_quotes = false;
    for (index, ch) in line.char_indices() {
        match ch {
            '"' => in_quotes = !in_quotes,
            '#' if !in_quotes => return &line[..index],
            _ => {}
        }
    }
    line
}

/// Parses the body of an `!!opencv-matrix` block (`rows: R cols: C dt: d data: [...]`) into
/// its row-major values, checking `rows × cols` against `expected` shapes.
fn read_matrix(
    path: &Path,
    key: &str,
    block: &MatrixBlock,
    expected: &[(usize, usize)],
) -> Result<Vec<f64>, DatasetError> {
    let bad = |message: String| DatasetError::BadField {
        path: path.to_path_buf(),
        field: key.to_string(),
        message: format!("line {}: {message}", block.line),
    };
    let body = block.body.as_str();
    let count_of = |name: &str| -> Result<usize, DatasetError> {
        let at = body
            .find(&format!("{name}:"))
            .ok_or_else(|| bad(format!("`{name}` missing")))?;
        let rest = body[at + name.len() + 1..].trim_start();
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        digits
            .parse::<usize>()
            .map_err(|_| bad(format!("`{name}` is not a count")))
    };
    let rows = count_of("rows")?;
    let cols = count_of("cols")?;
    let data_at = body
        .find("data:")
        .ok_or_else(|| bad("`data` missing".to_string()))?;
    let data = &body[data_at + "data:".len()..];
    let (Some(open), Some(close)) = (data.find('['), data.find(']')) else {
        return Err(bad("`data` must be a `[...]` list".to_string()));
    };
    if close < open {
        return Err(bad("`data` must be a `[...]` list".to_string()));
    }
    let values = parse_number_list(&data[open + 1..close])
        .map_err(|item| bad(format!("`{item}` is not a finite number")))?;
    if values.len() != rows * cols {
        return Err(bad(format!(
            "{rows}x{cols} matrix with {} values",
            values.len()
        )));
    }
    if !expected
        .iter()
        .any(|&(r, c)| (r, c) == (rows, cols) || (c, r) == (rows, cols))
    {
        let shapes: Vec<String> = expected.iter().map(|(r, c)| format!("{r}x{c}")).collect();
        return Err(bad(format!(
            "expected a {} matrix, found {rows}x{cols}",
            shapes.join(" or ")
        )));
    }
    Ok(values)
}

/// The finite numbers of a comma-separated list (the inside of a YAML `[...]`; empty items
/// are skipped); `Err` holds the first item that is not a finite number.
pub(crate) fn parse_number_list(items: &str) -> Result<Vec<f64>, &str> {
    items
        .split(',')
        .map(str::trim)
        .filter(|item| !item.is_empty())
        .map(|item| {
            item.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or(item)
        })
        .collect()
}

/// Reads `LEFT|RIGHT.K|D|R|P` and `LEFT|RIGHT.width|height` (all present, checked by the caller).
fn read_rectification(
    raw: &RawEntries,
    blocks: &BTreeMap<String, MatrixBlock>,
) -> Result<StereoRectification, DatasetError> {
    let path = raw.path.as_path();
    let matrix = |key: &str, expected: &[(usize, usize)]| -> Result<Vec<f64>, DatasetError> {
        let block = blocks
            .get(key)
            .ok_or_else(|| raw.bad(key, "missing".to_string()))?;
        read_matrix(path, key, block, expected)
    };
    let camera = |side: &str| -> Result<RectifiedCamera, DatasetError> {
        let k = matrix(&format!("{side}.K"), &[(3, 3)])?;
        let d = matrix(&format!("{side}.D"), &[(1, 4), (1, 5)])?;
        let r = matrix(&format!("{side}.R"), &[(3, 3)])?;
        let p = matrix(&format!("{side}.P"), &[(3, 4)])?;
        let k3 = d.get(4).copied().unwrap_or(0.0);
        Ok(RectifiedCamera {
            camera_matrix: Matrix3::from_row_slice(&k),
            distortion: RadTan::new(d[0], d[1], d[2], d[3], k3),
            rotation: Matrix3::from_row_slice(&r),
            projection: Matrix3x4::from_row_slice(&p),
        })
    };
    let size = |field: &str| -> Result<u32, DatasetError> {
        raw.integer(field, 1)?.ok_or_else(|| {
            raw.bad(
                field,
                "missing (needed with the LEFT/RIGHT matrices)".to_string(),
            )
        })
    };
    let (width, height) = (size("LEFT.width")?, size("LEFT.height")?);
    for (field, value) in [("RIGHT.width", width), ("RIGHT.height", height)] {
        if let Some(right) = raw.integer(field, 1)? {
            if right != value {
                return Err(raw.bad(
                    field,
                    format!(
                        "{right} differs from the LEFT value {value} (one image size is supported)"
                    ),
                ));
            }
        }
    }
    let rectification = StereoRectification {
        left: camera("LEFT")?,
        right: camera("RIGHT")?,
        width,
        height,
    };
    rectification
        .validate()
        .map_err(|err| raw.bad("LEFT/RIGHT", err.to_string()))?;
    Ok(rectification)
}

/// Writes one `!!opencv-matrix` block.
fn write_matrix(out: &mut String, key: &str, rows: usize, cols: usize, values: &[f64]) {
    let data: Vec<String> = values.iter().map(|v| format!("{v:?}")).collect();
    out.push_str(&format!(
        "{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [{}]\n",
        data.join(", ")
    ));
}

impl Settings {
    /// Reads a settings file.
    pub fn read(path: &Path) -> Result<Settings, DatasetError> {
        let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Settings::parse(path, &text)
    }

    /// An embedded preset by name (see [`PRESET_NAMES`]); its path in messages is `preset:NAME`.
    pub fn preset(name: &str) -> Result<Settings, DatasetError> {
        let text = preset_text(name).ok_or_else(|| DatasetError::UnknownPreset {
            name: name.to_string(),
            known: PRESET_NAMES.join(", "),
        })?;
        Settings::parse(Path::new(&format!("preset:{name}")), text)
    }

    /// Parses settings text (`path` is only used in messages).
    pub fn parse(path: &Path, text: &str) -> Result<Settings, DatasetError> {
        let mut raw = RawEntries {
            path: path.to_path_buf(),
            values: BTreeMap::new(),
        };
        let mut skipped = Vec::new();
        let mut blocks: BTreeMap<String, MatrixBlock> = BTreeMap::new();
        let mut open_block: Option<String> = None;
        for (index, full_line) in text.lines().enumerate() {
            let line_number = index + 1;
            let line = strip_comment(full_line).trim_end();
            let trimmed = line.trim_start();
            if trimmed.is_empty() || trimmed.starts_with('%') || trimmed == "---" {
                continue;
            }
            if line.starts_with([' ', '\t']) {
                // Indented: the body of a nested block already listed in `skipped`.
                if skipped.is_empty() {
                    return Err(DatasetError::Malformed {
                        path: path.to_path_buf(),
                        line: line_number,
                        message: "indented line outside a block".to_string(),
                    });
                }
                if let Some(block) = open_block.as_ref().and_then(|key| blocks.get_mut(key)) {
                    block.body.push(' ');
                    block.body.push_str(trimmed);
                }
                continue;
            }
            open_block = None;
            let Some((key, value)) = line.split_once(':') else {
                return Err(DatasetError::Malformed {
                    path: path.to_path_buf(),
                    line: line_number,
                    message: format!("expected `key: value`, found `{line}`"),
                });
            };
            let key = key.trim();
            let value = value.trim();
            if key.is_empty() {
                return Err(DatasetError::Malformed {
                    path: path.to_path_buf(),
                    line: line_number,
                    message: "empty key".to_string(),
                });
            }
            if value.is_empty() || value.starts_with("!!") {
                skipped.push(key.to_string());
                if value.starts_with("!!opencv-matrix") {
                    blocks.insert(
                        key.to_string(),
                        MatrixBlock {
                            body: String::new(),
                            line: line_number,
                        },
                    );
                    open_block = Some(key.to_string());
                }
                continue;
            }
            let value = value.trim_matches('"').to_string();
            raw.values.insert(key.to_string(), (value, line_number));
        }
        let calibration = Calibration {
            fx: raw.required_real("Camera.fx")?,
            fy: raw.required_real("Camera.fy")?,
            cx: raw.required_real("Camera.cx")?,
            cy: raw.required_real("Camera.cy")?,
            k1: raw.real("Camera.k1")?.unwrap_or(0.0),
            k2: raw.real("Camera.k2")?.unwrap_or(0.0),
            p1: raw.real("Camera.p1")?.unwrap_or(0.0),
            p2: raw.real("Camera.p2")?.unwrap_or(0.0),
            k3: raw.real("Camera.k3")?.unwrap_or(0.0),
            width: raw.integer("Camera.width", 1)?,
            height: raw.integer("Camera.height", 1)?,
            fps: raw.positive("Camera.fps")?,
            bf: raw.positive("Camera.bf")?,
            rgb_order: match raw.integer("Camera.RGB", 0)? {
                None => None,
                Some(0) => Some(false),
                Some(1) => Some(true),
                Some(other) => {
                    return Err(raw.bad("Camera.RGB", format!("must be 0 or 1, found {other}")))
                }
            },
        };
        for field in ["Camera.fx", "Camera.fy"] {
            raw.positive(field)?;
        }
        let defaults = OrbExtractorSettings::default();
        let orb = OrbExtractorSettings {
            n_features: raw
                .integer("ORBextractor.nFeatures", 1)?
                .unwrap_or(defaults.n_features),
            scale_factor: raw
                .real("ORBextractor.scaleFactor")?
                .unwrap_or(defaults.scale_factor),
            n_levels: raw
                .integer("ORBextractor.nLevels", 1)?
                .unwrap_or(defaults.n_levels),
            ini_th_fast: raw
                .integer("ORBextractor.iniThFAST", 1)?
                .unwrap_or(defaults.ini_th_fast),
            min_th_fast: raw
                .integer("ORBextractor.minThFAST", 1)?
                .unwrap_or(defaults.min_th_fast),
        };
        if orb.scale_factor <= 1.0 {
            return Err(raw.bad(
                "ORBextractor.scaleFactor",
                format!("must be > 1, found {}", orb.scale_factor),
            ));
        }
        // The ranges the ORB extractor accepts (`features::orb::OrbParams::validate`), checked
        // here so that the settings file and field are named instead of a failed run.
        if !(1.001..=4.0).contains(&orb.scale_factor) {
            return Err(raw.bad(
                "ORBextractor.scaleFactor",
                format!("must be within 1.001..=4, found {}", orb.scale_factor),
            ));
        }
        let orb_ranges = [
            ("ORBextractor.nFeatures", orb.n_features, 1_000_000),
            ("ORBextractor.nLevels", orb.n_levels, 32),
            ("ORBextractor.iniThFAST", orb.ini_th_fast, 254),
        ];
        for (field, value, max) in orb_ranges {
            if value > max {
                return Err(raw.bad(field, format!("must be at most {max}, found {value}")));
            }
        }
        if orb.min_th_fast > orb.ini_th_fast {
            return Err(raw.bad(
                "ORBextractor.minThFAST",
                format!(
                    "must not exceed ORBextractor.iniThFAST ({} > {})",
                    orb.min_th_fast, orb.ini_th_fast
                ),
            ));
        }
        let rectification = if RECTIFICATION_MATRICES
            .iter()
            .all(|key| blocks.contains_key(*key))
        {
            skipped.retain(|key| !RECTIFICATION_MATRICES.contains(&key.as_str()));
            Some(read_rectification(&raw, &blocks)?)
        } else {
            None
        };
        Ok(Settings {
            calibration,
            th_depth: raw.positive("ThDepth")?,
            depth_map_factor: raw.positive("DepthMapFactor")?,
            orb,
            skipped,
            rectification,
        })
    }

    /// The settings as ORB-SLAM2 YAML text (only the keys slamopt interprets).
    pub fn to_yaml(&self) -> String {
        let c = &self.calibration;
        let mut out = String::from("%YAML:1.0\n# ORB-SLAM2 settings written by slamopt\n\n");
        let mut real = |key: &str, value: f64| out.push_str(&format!("{key}: {value:?}\n"));
        real("Camera.fx", c.fx);
        real("Camera.fy", c.fy);
        real("Camera.cx", c.cx);
        real("Camera.cy", c.cy);
        real("Camera.k1", c.k1);
        real("Camera.k2", c.k2);
        real("Camera.p1", c.p1);
        real("Camera.p2", c.p2);
        real("Camera.k3", c.k3);
        if let Some(fps) = c.fps {
            real("Camera.fps", fps);
        }
        if let Some(bf) = c.bf {
            real("Camera.bf", bf);
        }
        if let Some(th_depth) = self.th_depth {
            real("ThDepth", th_depth);
        }
        if let Some(factor) = self.depth_map_factor {
            real("DepthMapFactor", factor);
        }
        real("ORBextractor.scaleFactor", self.orb.scale_factor);
        let mut integer = |key: &str, value: u32| out.push_str(&format!("{key}: {value}\n"));
        if let Some(width) = c.width {
            integer("Camera.width", width);
        }
        if let Some(height) = c.height {
            integer("Camera.height", height);
        }
        if let Some(rgb) = c.rgb_order {
            integer("Camera.RGB", u32::from(rgb));
        }
        integer("ORBextractor.nFeatures", self.orb.n_features);
        integer("ORBextractor.nLevels", self.orb.n_levels);
        integer("ORBextractor.iniThFAST", self.orb.ini_th_fast);
        integer("ORBextractor.minThFAST", self.orb.min_th_fast);
        if let Some(rectification) = &self.rectification {
            for (side, camera) in [
                ("LEFT", &rectification.left),
                ("RIGHT", &rectification.right),
            ] {
                out.push_str(&format!("{side}.width: {}\n", rectification.width));
                out.push_str(&format!("{side}.height: {}\n", rectification.height));
                let row_major = |values: &[f64], rows: usize, cols: usize| -> Vec<f64> {
                    // nalgebra stores column-major.
                    (0..rows)
                        .flat_map(|r| (0..cols).map(move |c| values[c * rows + r]))
                        .collect()
                };
                let d = camera.distortion;
                write_matrix(
                    &mut out,
                    &format!("{side}.K"),
                    3,
                    3,
                    &row_major(camera.camera_matrix.as_slice(), 3, 3),
                );
                write_matrix(
                    &mut out,
                    &format!("{side}.D"),
                    1,
                    5,
                    &[d.k1, d.k2, d.p1, d.p2, d.k3],
                );
                write_matrix(
                    &mut out,
                    &format!("{side}.R"),
                    3,
                    3,
                    &row_major(camera.rotation.as_slice(), 3, 3),
                );
                write_matrix(
                    &mut out,
                    &format!("{side}.P"),
                    3,
                    4,
                    &row_major(camera.projection.as_slice(), 3, 4),
                );
            }
        }
        out
    }

    /// Writes [`Settings::to_yaml`] to a file.
    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        std::fs::write(path, self.to_yaml()).map_err(|source| DatasetError::Write {
            path: path.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_parses_with_published_values() {
        for name in PRESET_NAMES {
            let settings = Settings::preset(name).expect("preset parses");
            assert!(settings.calibration.fx > 0.0, "{name}");
        }
        let tum1 = Settings::preset("TUM1").expect("TUM1");
        assert_eq!(tum1.calibration.fx, 517.306408);
        assert_eq!(tum1.calibration.k3, 1.163314);
        assert_eq!(tum1.depth_map_factor, Some(5000.0));
        assert_eq!(tum1.calibration.bf, Some(40.0));
        let tum2 = Settings::preset("TUM2").expect("TUM2");
        assert_eq!(tum2.depth_map_factor, Some(5208.0));
        let kitti = Settings::preset("KITTI04-12").expect("KITTI04-12");
        assert_eq!(kitti.orb.ini_th_fast, 12);
        assert_eq!(kitti.orb.n_features, 2000);
        assert_eq!(kitti.calibration.bf, Some(379.8145));
        let euroc = Settings::preset("EuRoC").expect("EuRoC");
        assert_eq!(euroc.calibration.p2, 1.76187114e-05);
        assert_eq!(euroc.calibration.width, Some(752));
    }

    #[test]
    fn write_then_read_round_trips() {
        for name in PRESET_NAMES {
            let settings = Settings::preset(name).expect("preset");
            let text = settings.to_yaml();
            let again = Settings::parse(Path::new("roundtrip.yaml"), &text).expect("reparse");
            assert_eq!(again, settings, "{name}");
        }
    }

    #[test]
    fn opencv_matrix_blocks_are_skipped_and_listed() {
        let text = "%YAML:1.0\nCamera.fx: 435.2\nCamera.fy: 435.2\nCamera.cx: 367.4\nCamera.cy: 252.2\nLEFT.K: !!opencv-matrix\n   rows: 3\n   cols: 3\n   data: [1, 0, 0]\nViewer.PointSize:2\nCamera.type: \"PinHole\" # quoted\n";
        let settings = Settings::parse(Path::new("s.yaml"), text).expect("parses");
        assert_eq!(settings.skipped, vec!["LEFT.K".to_string()]);
        assert_eq!(settings.calibration.cx, 367.4);
    }

    fn stereo_text(right_p: &str) -> String {
        let block = |key: &str, rows: usize, cols: usize, data: &str| {
            format!("{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data:[{data}]\n")
        };
        let mut text = String::from(
            "%YAML:1.0\nCamera.fx: 400\nCamera.fy: 400\nCamera.cx: 320\nCamera.cy: 240\n",
        );
        for side in ["LEFT", "RIGHT"] {
            text.push_str(&format!("{side}.width: 640\n{side}.height: 480\n"));
            text.push_str(&block(
                &format!("{side}.K"),
                3,
                3,
                "410, 0, 321, 0, 411, 239, 0, 0, 1",
            ));
            text.push_str(&block(
                &format!("{side}.D"),
                1,
                5,
                "-0.28, 0.07, 0.0002, 0.00002, 0",
            ));
            text.push_str(&block(
                &format!("{side}.R"),
                3,
                3,
                "1, 0, 0, 0, 1, 0, 0, 0, 1",
            ));
        }
        text.push_str(&block(
            "LEFT.P",
            3,
            4,
            "400, 0, 320, 0, 0, 400, 240, 0, 0, 0, 1, 0",
        ));
        // A data list continued on the next line, as FileStorage writes long ones.
        text.push_str(&format!(
            "RIGHT.P: !!opencv-matrix\n   rows: 3\n   cols: 4\n   dt: d\n   data: [{right_p}\n      0, 0, 1, 0]\n"
        ));
        text.push_str("ThDepth: 35\n");
        text
    }

    #[test]
    fn left_right_matrices_are_read_and_round_trip() {
        let text = stereo_text("400, 0, 320, -44, 0, 400, 240, 0,");
        let settings = Settings::parse(Path::new("s.yaml"), &text).expect("parses");
        assert!(settings.skipped.is_empty(), "{:?}", settings.skipped);
        let rectification = settings.rectification.clone().expect("read");
        assert_eq!((rectification.width, rectification.height), (640, 480));
        assert_eq!(rectification.bf(), 44.0);
        assert_eq!(rectification.left.camera_matrix[(1, 2)], 239.0);
        assert_eq!(rectification.right.distortion.k1, -0.28);
        assert_eq!(rectification.rectified_pinhole().cx, 320.0);
        let again = Settings::parse(Path::new("again.yaml"), &settings.to_yaml()).expect("reparse");
        assert_eq!(again, settings);
    }

    #[test]
    fn bad_left_right_matrices_name_the_file_and_field() {
        let err = Settings::parse(
            Path::new("s.yaml"),
            &stereo_text("400, 0, 320, -44, 0, 400, 240,"),
        )
        .expect_err("11 values");
        let message = err.to_string();
        assert!(
            message.contains("s.yaml") && message.contains("RIGHT.P"),
            "{message}"
        );
        let err = Settings::parse(
            Path::new("s.yaml"),
            &stereo_text("400, 0, 320, 0, 0, 400, 240, 0,"),
        )
        .expect_err("zero baseline");
        assert!(err.to_string().contains("baseline"), "{err}");
        let text =
            stereo_text("400, 0, 320, -44, 0, 400, 240, 0,").replace("LEFT.width: 640\n", "");
        let err = Settings::parse(Path::new("s.yaml"), &text).expect_err("no width");
        assert!(err.to_string().contains("LEFT.width"), "{err}");
    }

    #[test]
    fn bad_fields_name_the_file_and_field() {
        let base = "Camera.fx: 500\nCamera.fy: 500\nCamera.cx: 320\nCamera.cy: 240\n";
        let cases = [
            (
                "Camera.fx: abc\nCamera.fy: 1\nCamera.cx: 1\nCamera.cy: 1\n",
                "Camera.fx",
            ),
            ("Camera.fy: 1\nCamera.cx: 1\nCamera.cy: 1\n", "Camera.fx"),
            (&format!("{base}Camera.fx: -3\n"), "Camera.fx"),
            (
                &format!("{base}ORBextractor.nLevels: 2.5\n"),
                "ORBextractor.nLevels",
            ),
            (
                &format!("{base}ORBextractor.scaleFactor: 1\n"),
                "ORBextractor.scaleFactor",
            ),
            (&format!("{base}Camera.RGB: 3\n"), "Camera.RGB"),
            (&format!("{base}DepthMapFactor: nan\n"), "DepthMapFactor"),
            (&format!("{base}Camera.width: 0\n"), "Camera.width"),
            (
                &format!("{base}ORBextractor.nLevels: 1000\n"),
                "ORBextractor.nLevels",
            ),
            (
                &format!("{base}ORBextractor.nFeatures: 5000000\n"),
                "ORBextractor.nFeatures",
            ),
            (
                &format!("{base}ORBextractor.scaleFactor: 9.0\n"),
                "ORBextractor.scaleFactor",
            ),
        ];
        for (text, field) in cases {
            let err = Settings::parse(Path::new("bad.yaml"), text).expect_err(field);
            let message = err.to_string();
            assert!(message.contains("bad.yaml"), "{message}");
            assert!(message.contains(field), "{message}");
            assert!(err.is_bad_input());
        }
        let err = Settings::parse(Path::new("bad.yaml"), "no colon here\n").expect_err("colon");
        assert!(err.to_string().contains("bad.yaml:1"), "{err}");
    }

    #[test]
    fn undistortion_inverts_distortion() {
        let calibration = Settings::preset("TUM1").expect("TUM1").calibration;
        let pixel = nalgebra::Vector2::new(100.0, 80.0);
        let undistorted = calibration.undistort_keypoint(&pixel);
        let back = calibration
            .distortion()
            .distort_point(&calibration.pinhole(), &undistorted);
        assert!((back - pixel).norm() < 1e-6, "{back:?}");
        assert!((undistorted - pixel).norm() > 1.0);
    }
}
