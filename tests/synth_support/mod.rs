//! Helpers shared by the `synth_*` integration tests: fresh temporary folders, PNG loading,
//! ground-truth reading through the evaluator's TUM reader.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use slamopt::dataset::synth::{self, SynthOptions, SynthSummary};
use slamopt::eval::{read_trajectory, TrajectoryFormat};

/// A fresh (removed and absent) folder under the system temp folder.
pub fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-synth-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Generates into a fresh folder.
pub fn generate(name: &str, options: &SynthOptions) -> (PathBuf, SynthSummary) {
    let dir = fresh_dir(name);
    let summary = synth::generate(options, &dir).expect("generation succeeds");
    (dir, summary)
}

/// An 8-bit RGB image as `(width, height, bytes)`.
pub fn load_rgb(path: &Path) -> (usize, usize, Vec<u8>) {
    let image = image::open(path).expect("rgb png decodes");
    let image = image.as_rgb8().expect("8-bit RGB").clone();
    (
        image.width() as usize,
        image.height() as usize,
        image.into_raw(),
    )
}

/// An 8-bit grey image.
pub fn load_grey(path: &Path) -> (usize, usize, Vec<u8>) {
    let image = image::open(path).expect("grey png decodes");
    let image = image.as_luma8().expect("8-bit grey").clone();
    (
        image.width() as usize,
        image.height() as usize,
        image.into_raw(),
    )
}

/// A 16-bit depth image in metres (0 = no depth).
pub fn load_depth(path: &Path) -> (usize, usize, Vec<f64>) {
    let image = image::open(path).expect("depth png decodes");
    let image = image.as_luma16().expect("16-bit grey").clone();
    let (w, h) = (image.width() as usize, image.height() as usize);
    let metres = image
        .into_raw()
        .into_iter()
        .map(|d| f64::from(d) / 5000.0)
        .collect();
    (w, h, metres)
}

/// Grey value of an RGB image (BT.601 luma), per pixel.
pub fn rgb_to_grey(rgb: &[u8]) -> Vec<f64> {
    rgb.chunks_exact(3)
        .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
        .collect()
}

/// Bilinear lookup in a `width`-wide single-channel image; `None` outside the interior.
pub fn bilinear(values: &[f64], width: usize, height: usize, u: f64, v: f64) -> Option<f64> {
    if !(0.0..(width - 1) as f64).contains(&u) || !(0.0..(height - 1) as f64).contains(&v) {
        return None;
    }
    let (u0, v0) = (u.floor() as usize, v.floor() as usize);
    let (a, b) = (u - u0 as f64, v - v0 as f64);
    let at = |x: usize, y: usize| values[y * width + x];
    Some(
        (1.0 - a) * (1.0 - b) * at(u0, v0)
            + a * (1.0 - b) * at(u0 + 1, v0)
            + (1.0 - a) * b * at(u0, v0 + 1)
            + a * b * at(u0 + 1, v0 + 1),
    )
}

/// A camera-to-world pose as `(R, t)`.
pub type RigidPose = (Matrix3<f64>, Vector3<f64>);

/// Camera-to-world poses `(R, t)` and stamps of a TUM ground-truth file, via the evaluator.
pub fn read_groundtruth(path: &Path) -> (Vec<f64>, Vec<RigidPose>) {
    let trajectory = read_trajectory(path, TrajectoryFormat::Tum).expect("TUM ground truth");
    let stamps = trajectory.stamps.expect("TUM has stamps");
    let poses = trajectory
        .poses
        .iter()
        .map(|p| (p.rotation, p.translation))
        .collect();
    (stamps, poses)
}

/// The rows of a TUM list file (`rgb.txt`, `depth.txt`) after its three comment lines.
pub fn read_list(path: &Path) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(path).expect("list file");
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() >= 3, "{}: three comment lines", path.display());
    assert!(lines[..3].iter().all(|l| l.starts_with("# ")));
    lines[3..]
        .iter()
        .map(|line| {
            let mut parts = line.split(' ');
            let stamp = parts.next().expect("stamp").to_string();
            let file = parts.next().expect("file name").to_string();
            assert!(parts.next().is_none(), "two columns: {line}");
            (stamp, file)
        })
        .collect()
}
