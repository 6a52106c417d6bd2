//! Monocular SLAM keeps its scale on real hand-held data (the first 200 frames of the 7-Scenes
//! excerpt, `builtin:real`). The local scale is the ground-truth distance travelled over 30
//! frames divided by the estimated distance, sampled every 15 frames; a monocular map may be
//! off by any constant factor but should not drift by orders of magnitude (real ORB-SLAM3 on
//! these frames: 5–10 throughout the 600).
//!
//! With the bag-of-words direct index at ORB-SLAM2's depth (2 below the vocabulary's root) the
//! local scale stays within a factor 2 here. With depth 1 (what slamopt did before: 10 groups
//! instead of 100 for BoW-guided matching) wrong triangulation matches pull new points towards
//! the camera and the local scale grew from 1.8 to 770 within these 200 frames (measured with
//! `"direct_index_depth": 1`, `bench/loop_closing.md`).

mod support;

use std::sync::Arc;

use slamopt::dataset::{open_sequence, Sensor};
use slamopt::eval::{self, Alignment, EvalOptions};
use slamopt::geometry::SE3;
use slamopt::slam::system::{eval_trajectory, run_sequence, RunOutputs, SystemConfig};
use slamopt::slam::tracking::TrackingOptions;
use slamopt::solver::CancelToken;

const FRAMES: usize = 200;
/// Frames per window and between window starts.
const WINDOW: usize = 30;
const STEP: usize = 15;

/// The local scales of a camera-to-world trajectory against the ground truth (matched by
/// stamp).
fn local_scales(trajectory: &[(f64, SE3)], truth: &[(f64, SE3)]) -> Vec<f64> {
    let truth_at = |t: f64| {
        truth
            .iter()
            .find(|(s, _)| (s - t).abs() < 1e-4)
            .map(|(_, pose)| pose.translation())
    };
    let mut scales = Vec::new();
    let mut start = 0;
    while start + WINDOW < trajectory.len() {
        let (ta, a) = &trajectory[start];
        let (tb, b) = &trajectory[start + WINDOW];
        if let (Some(ga), Some(gb)) = (truth_at(*ta), truth_at(*tb)) {
            let estimated = (b.translation() - a.translation()).norm();
            scales.push((gb - ga).norm() / estimated.max(1e-12));
        }
        start += STEP;
    }
    scales
}

fn spread(scales: &[f64]) -> f64 {
    let max = scales.iter().copied().fold(f64::MIN, f64::max);
    let min = scales.iter().copied().fold(f64::MAX, f64::min);
    max / min
}

#[test]
fn monocular_seven_scenes_keeps_its_scale_with_the_direct_index_at_depth_two() {
    let Some(dir) = support::shared_data("7scenes/kinect_office_600") else {
        return;
    };
    let mut sequence = open_sequence(&dir, None).expect("7-Scenes opens");
    sequence.frames.truncate(FRAMES);
    let truth = sequence
        .ground_truth_camera_poses()
        .expect("ground truth reads")
        .expect("ground truth");
    let reference = sequence
        .ground_truth
        .as_ref()
        .expect("ground truth")
        .read()
        .expect("ground truth reads");
    // ORB-SLAM3's initialiser threshold: with ORB-SLAM2's 100 points the map starts after
    // frame 200 on this excerpt.
    let config = SystemConfig {
        tracking: TrackingOptions {
            mono_init_min_points: 50,
        },
        ..SystemConfig::new(Sensor::Monocular)
    };
    let vocabulary = support::slam::vocabulary_for(&sequence.root);
    assert_eq!(vocabulary.direct_index_depth(), 2, "builtin:real");
    let run = |vocabulary: Arc<slamopt::features::vocabulary::Vocabulary>| -> RunOutputs {
        run_sequence(
            &sequence,
            &sequence.settings_for(Sensor::Monocular),
            vocabulary,
            &config,
            &mut |_| {},
            &CancelToken::new(),
        )
        .expect("the run completes")
    };
    let ape = |outputs: &RunOutputs| {
        eval::ape(
            &reference,
            &eval_trajectory("mono", &outputs.trajectory),
            &EvalOptions {
                alignment: Alignment::Sim3,
                ..EvalOptions::default()
            },
        )
        .expect("APE computes")
        .stats
        .rmse
    };

    let depth_two = run(Arc::clone(&vocabulary));
    let scales = local_scales(&depth_two.trajectory, &truth);
    eprintln!(
        "depth 2: {} of {FRAMES} frames tracked, APE Sim(3) {:.4} m, local scales {scales:.1?}",
        depth_two.trajectory.len(),
        ape(&depth_two)
    );
    assert!(depth_two.trajectory.len() >= FRAMES / 2, "the map starts");
    assert!(scales.len() >= 5, "{} windows", scales.len());
    assert!(spread(&scales) < 3.0, "local scale drifts: {scales:?}");
    assert!(ape(&depth_two) < 0.06);
}
