//! Output files of the synthetic generator: the folder layout, deterministic PNG encoding
//! (fixed compression and filter), and the TUM / EuRoC / ORB-SLAM2 text files.

use std::fmt::Write as _;
use std::fs;
use std::io::BufWriter;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

use super::{
    camera, stamp_ns, stamp_text, ImageSize, SynthError, SynthOptions, DEPTH_FACTOR, FRAME_RATE,
    IMAGE_SIZE, STEREO_BF,
};
use crate::geometry::SE3;

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Checks that `out_dir` is absent or an empty folder, and creates the layout's folders.
pub(crate) fn prepare_output(out_dir: &Path, stereo: bool) -> Result<(), SynthError> {
    if out_dir.exists() {
        if !out_dir.is_dir() {
            return Err(SynthError::BadOutputDir {
                path: out_dir.to_path_buf(),
                reason: "exists and is not a folder",
            });
        }
        let mut entries = fs::read_dir(out_dir).map_err(io_error(out_dir))?;
        if entries.next().is_some() {
            return Err(SynthError::BadOutputDir {
                path: out_dir.to_path_buf(),
                reason: "is not empty (refusing to mix sequences)",
            });
        }
    }
    let mut folders = vec![out_dir.join("rgb"), out_dir.join("depth")];
    if stereo {
        let mav0 = out_dir.join("mav0");
        folders.extend([
            mav0.join("cam0/data"),
            mav0.join("cam1/data"),
            mav0.join("state_groundtruth_estimate0"),
        ]);
    }
    for folder in folders {
        fs::create_dir_all(&folder).map_err(io_error(&folder))?;
    }
    Ok(())
}

fn write_png(
    path: &Path,
    size: ImageSize,
    bytes: &[u8],
    colour: ExtendedColorType,
) -> Result<(), SynthError> {
    let file = fs::File::create(path).map_err(io_error(path))?;
    let encoder = PngEncoder::new_with_quality(
        BufWriter::new(file),
        CompressionType::Fast,
        FilterType::Paeth,
    );
    encoder
        .write_image(bytes, size.width as u32, size.height as u32, colour)
        .map_err(|source| SynthError::Encode {
            path: path.to_path_buf(),
            source,
        })
}

/// Writes an 8-bit RGB PNG.
pub(crate) fn write_png_rgb(path: &Path, size: ImageSize, rgb: &[u8]) -> Result<(), SynthError> {
    write_png(path, size, rgb, ExtendedColorType::Rgb8)
}

/// Writes an 8-bit grey PNG.
pub(crate) fn write_png_grey(path: &Path, size: ImageSize, grey: &[u8]) -> Result<(), SynthError> {
    write_png(path, size, grey, ExtendedColorType::L8)
}

/// Writes a 16-bit grey PNG (depth).
pub(crate) fn write_png_depth(
    path: &Path,
    size: ImageSize,
    depth: &[u16],
) -> Result<(), SynthError> {
    let bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_ne_bytes()).collect();
    write_png(path, size, &bytes, ExtendedColorType::L16)
}

fn write_text(path: &Path, text: &str) -> Result<(), SynthError> {
    fs::write(path, text).map_err(io_error(path))
}

/// `[x, y, z, qx, qy, qz, qw]` of a pose, with `qw ≥ 0`.
fn pose_numbers(pose: &SE3) -> ([f64; 3], [f64; 4]) {
    let t = pose.translation();
    let q = pose.rotation().quaternion();
    let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
    (
        [t.x, t.y, t.z],
        [sign * q.i, sign * q.j, sign * q.k, sign * q.w],
    )
}

/// Writes `rgb.txt`, `depth.txt`, `groundtruth.txt`, `settings.yaml`, `synth.json` and, with
/// stereo, the EuRoC-like csv and yaml files. Returns how many files were written.
pub(crate) fn write_text_files(
    out_dir: &Path,
    options: &SynthOptions,
    poses: &[SE3],
) -> Result<usize, SynthError> {
    let bag = format!(
        "slamopt-synth-{}-seed{}.bag",
        options.scene.name(),
        options.seed
    );
    let mut rgb = format!("# color images\n# file: '{bag}'\n# timestamp filename\n");
    let mut depth = format!("# depth maps\n# file: '{bag}'\n# timestamp filename\n");
    let mut groundtruth =
        format!("# ground truth trajectory\n# file: '{bag}'\n# timestamp tx ty tz qx qy qz qw\n");
    let mut euroc_gt = String::from(
        "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n",
    );
    let mut cam_csv = String::from("#timestamp [ns],filename\n");
    for (index, pose) in poses.iter().enumerate() {
        let stamp = stamp_text(index);
        let ns = stamp_ns(index);
        let ([x, y, z], [qx, qy, qz, qw]) = pose_numbers(pose);
        // Writing to a String cannot fail.
        let _ = writeln!(rgb, "{stamp} rgb/{stamp}.png");
        let _ = writeln!(depth, "{stamp} depth/{stamp}.png");
        let _ = writeln!(
            groundtruth,
            "{stamp} {x:.9} {y:.9} {z:.9} {qx:.9} {qy:.9} {qz:.9} {qw:.9}"
        );
        let _ = writeln!(
            euroc_gt,
            "{ns},{x:.9},{y:.9},{z:.9},{qw:.9},{qx:.9},{qy:.9},{qz:.9}"
        );
        let _ = writeln!(cam_csv, "{ns},{ns}.png");
    }
    write_text(&out_dir.join("rgb.txt"), &rgb)?;
    write_text(&out_dir.join("depth.txt"), &depth)?;
    write_text(&out_dir.join("groundtruth.txt"), &groundtruth)?;
    write_text(&out_dir.join("settings.yaml"), &settings_yaml())?;
    let provenance = serde_json::json!({
        "generator": "slamopt dataset synth",
        "version": env!("CARGO_PKG_VERSION"),
        "scene": options.scene.name(),
        "frames": poses.len(),
        "seed": options.seed,
        "noise_sigma": options.noise_sigma,
        "blur_subframes": options.blur_subframes,
        "stereo": options.stereo,
        "frame_rate_hz": FRAME_RATE,
        "depth_factor": DEPTH_FACTOR,
    });
    write_text(
        &out_dir.join(super::SYNTH_MARKER_FILE),
        &format!("{provenance:#}\n"),
    )?;
    let mut written = 5;
    if options.stereo {
        let mav0 = out_dir.join("mav0");
        write_text(&mav0.join("cam0/data.csv"), &cam_csv)?;
        write_text(&mav0.join("cam1/data.csv"), &cam_csv)?;
        write_text(
            &mav0.join("cam0/sensor.yaml"),
            &sensor_yaml("cam0 (left)", 0.0),
        )?;
        let baseline = STEREO_BF / camera().fx;
        write_text(
            &mav0.join("cam1/sensor.yaml"),
            &sensor_yaml("cam1 (right)", baseline),
        )?;
        write_text(
            &mav0.join("state_groundtruth_estimate0/data.csv"),
            &euroc_gt,
        )?;
        written += 5;
    }
    Ok(written)
}

/// ORB-SLAM2 settings for both the RGB-D and the stereo sequence.
fn settings_yaml() -> String {
    let c = camera();
    format!(
        "%YAML:1.0\n\
         # slamopt synthetic camera (dataset synth): pinhole, no distortion, rectified stereo.\n\
         Camera.fx: {fx:.1}\nCamera.fy: {fy:.1}\nCamera.cx: {cx:.1}\nCamera.cy: {cy:.1}\n\
         Camera.k1: 0.0\nCamera.k2: 0.0\nCamera.p1: 0.0\nCamera.p2: 0.0\nCamera.k3: 0.0\n\
         Camera.width: {w}\nCamera.height: {h}\n\
         Camera.fps: {fps:.1}\n\
         # stereo baseline times fx (baseline {baseline:.7} m)\nCamera.bf: {bf:.1}\n\
         # colour order of the images (0: BGR, 1: RGB)\nCamera.RGB: 1\n\
         ThDepth: 40.0\n\
         DepthMapFactor: {factor:.1}\n\
         ORBextractor.nFeatures: 1000\nORBextractor.scaleFactor: 1.2\nORBextractor.nLevels: 8\n\
         ORBextractor.iniThFAST: 20\nORBextractor.minThFAST: 7\n\
         Viewer.KeyFrameSize: 0.05\nViewer.KeyFrameLineWidth: 1\nViewer.GraphLineWidth: 0.9\n\
         Viewer.PointSize: 2\nViewer.CameraSize: 0.08\nViewer.CameraLineWidth: 3\n\
         Viewer.ViewpointX: 0\nViewer.ViewpointY: -0.7\nViewer.ViewpointZ: -1.8\nViewer.ViewpointF: 500\n",
        fx = c.fx,
        fy = c.fy,
        cx = c.cx,
        cy = c.cy,
        w = IMAGE_SIZE.width,
        h = IMAGE_SIZE.height,
        fps = FRAME_RATE,
        baseline = STEREO_BF / c.fx,
        bf = STEREO_BF,
        factor = DEPTH_FACTOR,
    )
}

/// An EuRoC `sensor.yaml`: the body frame is the left camera, so `T_BS` is the identity for
/// cam0 and a translation of `baseline` along `x` for cam1.
fn sensor_yaml(comment: &str, baseline: f64) -> String {
    let c = camera();
    format!(
        "%YAML:1.0\n\
         # General sensor definitions.\n\
         sensor_type: camera\n\
         comment: slamopt synthetic {comment}\n\n\
         # Sensor extrinsics wrt. the body-frame (the body is cam0).\n\
         T_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, {baseline:.9},\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\n\n\
         # Camera specific definitions.\n\
         rate_hz: {rate}\n\
         resolution: [{w}, {h}]\n\
         camera_model: pinhole\n\
         intrinsics: [{fx:.1}, {fy:.1}, {cx:.1}, {cy:.1}] #fu, fv, cu, cv\n\
         distortion_model: radial-tangential\n\
         distortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n",
        rate = FRAME_RATE as u32,
        w = IMAGE_SIZE.width,
        h = IMAGE_SIZE.height,
        fx = c.fx,
        fy = c.fy,
        cx = c.cx,
        cy = c.cy,
    )
}
