//! Ground truth against rendered depth: pixels of one frame, back-projected with the depth, the
//! intrinsics and the ground-truth pose, land in another frame where that frame's depth and
//! colour agree; a perturbed pose breaks both. The stereo pair agrees through `bf`.

mod synth_support;

use nalgebra::{Matrix3, Vector3};
use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use synth_support::*;

type Pose = (Matrix3<f64>, Vector3<f64>);

/// Statistics of reprojecting frame `i` into frame `j` with pose `pose_j`.
struct Reprojection {
    /// Points that project inside frame j with a valid depth there.
    in_view: usize,
    /// Of those, points whose depth in j agrees within 1 cm + 1 %.
    consistent: usize,
    /// Points seen *behind* where they should be in j (never for a correct pose).
    behind: usize,
    /// Median |depth_j − z| over the consistent points, metres.
    median_depth_error: f64,
    /// Mean |grey_j − grey_i| over the consistent points, grey levels.
    mean_grey_error: f64,
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn reproject(
    dir: &std::path::Path,
    stamps: &[String],
    i: usize,
    j: usize,
    pose_i: &Pose,
    pose_j: &Pose,
) -> Reprojection {
    let camera = synth::camera();
    let (w, h, depth_i) = load_depth(&dir.join(format!("depth/{}.png", stamps[i])));
    let (_, _, depth_j) = load_depth(&dir.join(format!("depth/{}.png", stamps[j])));
    let grey_i = rgb_to_grey(&load_rgb(&dir.join(format!("rgb/{}.png", stamps[i]))).2);
    let grey_j = rgb_to_grey(&load_rgb(&dir.join(format!("rgb/{}.png", stamps[j]))).2);
    let (mut in_view, mut consistent, mut behind) = (0, 0, 0);
    let (mut depth_errors, mut grey_errors) = (Vec::new(), Vec::new());
    for v in (2..h - 2).step_by(5) {
        for u in (2..w - 2).step_by(5) {
            let z = depth_i[v * w + u];
            if z == 0.0 {
                continue;
            }
            let p_i = camera.unproject(u as f64, v as f64, z);
            let p_world = pose_i.0 * p_i + pose_i.1;
            let p_j = pose_j.0.transpose() * (p_world - pose_j.1);
            let Some(pixel) = camera.project(&p_j) else {
                continue;
            };
            let Some(z_j) = bilinear(&depth_j, w, h, pixel.x, pixel.y) else {
                continue;
            };
            // Skip depth discontinuities in frame j (bilinear across an edge is meaningless).
            let (u0, v0) = (pixel.x.floor() as usize, pixel.y.floor() as usize);
            let corners = [
                depth_j[v0 * w + u0],
                depth_j[v0 * w + u0 + 1],
                depth_j[(v0 + 1) * w + u0],
                depth_j[(v0 + 1) * w + u0 + 1],
            ];
            let spread = corners.iter().cloned().fold(f64::MIN, f64::max)
                - corners.iter().cloned().fold(f64::MAX, f64::min);
            if corners.contains(&0.0) || spread > 0.05 {
                continue;
            }
            in_view += 1;
            let error = (z_j - p_j.z).abs();
            let tolerance = 0.01 + 0.01 * p_j.z;
            if z_j > p_j.z + tolerance {
                behind += 1;
            }
            if error < tolerance {
                consistent += 1;
                depth_errors.push(error);
                let g = bilinear(&grey_j, w, h, pixel.x, pixel.y).expect("inside");
                grey_errors.push((g - grey_i[v * w + u]).abs());
            }
        }
    }
    Reprojection {
        in_view,
        median_depth_error: if depth_errors.is_empty() {
            f64::INFINITY
        } else {
            median(depth_errors)
        },
        mean_grey_error: if grey_errors.is_empty() {
            f64::INFINITY
        } else {
            mean(&grey_errors)
        },
        behind,
        consistent,
    }
}

#[test]
fn ground_truth_poses_reproject_depth_and_colour_between_frames() {
    for (scene, j) in [(SceneKind::LoopRoom, 12), (SceneKind::Desk, 12)] {
        let options = SynthOptions {
            scene,
            frames: Some(j + 1),
            seed: 3,
            stereo: false,
            ..SynthOptions::default()
        };
        let (dir, _) = generate(&format!("reproject-{}", scene.name()), &options);
        let (gt_stamps, poses) = read_groundtruth(&dir.join("groundtruth.txt"));
        let stamps: Vec<String> = read_list(&dir.join("rgb.txt"))
            .into_iter()
            .map(|(s, _)| s)
            .collect();
        assert_eq!(gt_stamps.len(), stamps.len());
        let good = reproject(&dir, &stamps, 0, j, &poses[0], &poses[j]);
        println!(
            "{}: 0 -> {j}: {} in view, {} consistent, {} behind, median depth error {:.5} m, mean grey error {:.2}",
            scene.name(), good.in_view, good.consistent, good.behind, good.median_depth_error, good.mean_grey_error
        );
        assert!(good.in_view > 5000, "enough overlap: {}", good.in_view);
        // Occlusion (something nearer in frame j) happens; seeing behind the surface must not.
        assert!(
            good.consistent as f64 >= 0.9 * good.in_view as f64,
            "depth agrees: {}/{}",
            good.consistent,
            good.in_view
        );
        assert!(
            good.behind as f64 <= 0.002 * good.in_view as f64,
            "points seen behind their surface: {}/{}",
            good.behind,
            good.in_view
        );
        assert!(
            good.median_depth_error < 0.002,
            "median depth error {}",
            good.median_depth_error
        );
        assert!(
            good.mean_grey_error < 6.0,
            "mean grey error {}",
            good.mean_grey_error
        );
        // A pose 3 cm and 1° off: depth and colour stop agreeing.
        let (rotation, translation) = poses[j];
        let tilt = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 1f64.to_radians())
            .into_inner();
        let wrong = (rotation * tilt, translation + Vector3::new(0.03, 0.0, 0.0));
        let bad = reproject(&dir, &stamps, 0, j, &poses[0], &wrong);
        println!(
            "{}: perturbed pose: {} consistent of {}, mean grey error {:.2}",
            scene.name(),
            bad.consistent,
            bad.in_view,
            bad.mean_grey_error
        );
        assert!(
            bad.mean_grey_error > 3.0 * good.mean_grey_error.max(1.0),
            "perturbed grey error {}",
            bad.mean_grey_error
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn the_stereo_pair_agrees_through_bf_and_cam0_is_the_rgb_luma() {
    let options = SynthOptions {
        scene: SceneKind::Desk,
        frames: Some(1),
        seed: 9,
        ..SynthOptions::default()
    };
    let (dir, _) = generate("stereo", &options);
    let stamp = synth::stamp_text(0);
    let ns = synth::stamp_ns(0);
    let (w, h, depth) = load_depth(&dir.join(format!("depth/{stamp}.png")));
    let grey_rgb = rgb_to_grey(&load_rgb(&dir.join(format!("rgb/{stamp}.png"))).2);
    let left: Vec<f64> = load_grey(&dir.join(format!("mav0/cam0/data/{ns}.png")))
        .2
        .into_iter()
        .map(f64::from)
        .collect();
    let right: Vec<f64> = load_grey(&dir.join(format!("mav0/cam1/data/{ns}.png")))
        .2
        .into_iter()
        .map(f64::from)
        .collect();
    let luma_error = grey_rgb
        .iter()
        .zip(&left)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        luma_error <= 1.5,
        "cam0 is the luma of rgb: max error {luma_error}"
    );
    let stereo = synth::stereo_camera();
    let (mut errors, mut shifted_errors) = (Vec::new(), Vec::new());
    for v in (0..h).step_by(4) {
        for u in (0..w).step_by(4) {
            let z = depth[v * w + u];
            if z == 0.0 {
                continue;
            }
            let u_right = stereo.right_u(u as f64, z);
            let (Some(g), Some(g_shifted)) = (
                bilinear(&right, w, h, u_right, v as f64),
                bilinear(&right, w, h, u_right + 3.0, v as f64),
            ) else {
                continue;
            };
            errors.push((g - left[v * w + u]).abs());
            shifted_errors.push((g_shifted - left[v * w + u]).abs());
        }
    }
    let (good, shifted) = (mean(&errors), mean(&shifted_errors));
    println!("stereo: mean |right(u - bf/z) - left(u)| = {good:.2}, with 3 px off: {shifted:.2}");
    assert!(good < 4.0, "stereo grey error {good}");
    assert!(
        shifted > 4.0 * good.max(1.0),
        "3 px off disparity {shifted}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
