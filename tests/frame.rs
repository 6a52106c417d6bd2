//! The SLAM `Frame` on a synthetic `desk` sequence (rendered into a temp folder with exact
//! depth and a rectified stereo pair): stereo depths against the rendered depth, RGB-D right
//! coordinates, undistortion, grid search, BoW with the committed vocabulary, bad input.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::Vector2;
use slamopt::dataset::frames::{decode_depth, decode_grey, DepthImage, GreyImage};
use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use slamopt::features::vocabulary::Vocabulary;
use slamopt::features::{ImageView, OrbExtractor, OrbParams};
use slamopt::geometry::RadTan;
use slamopt::slam::frame::{DepthMap, Frame, FrameCamera, FrameError};

const FRAMES: usize = 3;

/// The synthetic desk sequence, generated once per test binary.
fn sequence() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // Under cargo's per-target temp folder, replaced on every run (no litter in /tmp).
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("frame-desk");
        let _ = std::fs::remove_dir_all(&dir);
        let options = SynthOptions {
            scene: SceneKind::Desk,
            frames: Some(FRAMES),
            ..SynthOptions::default()
        };
        synth::generate(&options, &dir).expect("synthetic desk renders");
        dir
    })
}

fn left(index: usize) -> GreyImage {
    let path = sequence().join(format!("mav0/cam0/data/{}.png", synth::stamp_ns(index)));
    decode_grey(&path).expect("left image decodes")
}

fn right(index: usize) -> GreyImage {
    let path = sequence().join(format!("mav0/cam1/data/{}.png", synth::stamp_ns(index)));
    decode_grey(&path).expect("right image decodes")
}

fn depth(index: usize) -> DepthImage {
    let path = sequence().join(format!("depth/{}.png", synth::stamp_text(index)));
    decode_depth(&path, synth::DEPTH_FACTOR).expect("depth decodes")
}

fn view(image: &GreyImage) -> ImageView<'_> {
    ImageView::new(image.width as usize, image.height as usize, &image.pixels).expect("valid image")
}

fn camera() -> FrameCamera {
    FrameCamera::new(
        synth::camera(),
        RadTan::new(0.0, 0.0, 0.0, 0.0, 0.0),
        synth::STEREO_BF,
        40.0,
    )
}

fn extractor() -> OrbExtractor {
    OrbExtractor::new(OrbParams::default()).expect("default ORB parameters are valid")
}

fn depth_at(depth: &DepthImage, x: f32, y: f32) -> f32 {
    depth.metres[y as usize * depth.width as usize + x as usize]
}

#[test]
fn stereo_depths_agree_with_the_rendered_depth() {
    let (mut left_extractor, mut right_extractor) = (extractor(), extractor());
    for index in 0..FRAMES {
        let (l, r, d) = (left(index), right(index), depth(index));
        let frame = Frame::stereo(
            index as u64,
            view(&l),
            view(&r),
            index as f64 / 30.0,
            &mut left_extractor,
            &mut right_extractor,
            &camera(),
        )
        .expect("stereo frame");
        let mut relative_errors = Vec::new();
        let mut signed_level0 = Vec::new();
        for i in 0..frame.len() {
            let kp = frame.keypoints()[i];
            let stereo_depth = frame.depth()[i];
            let rendered = depth_at(&d, kp.x, kp.y);
            if stereo_depth > 0.0 && rendered > 0.0 {
                relative_errors.push((stereo_depth - rendered).abs() / rendered);
                if kp.octave == 0 {
                    signed_level0.push((stereo_depth - rendered) / rendered);
                }
                let disparity = kp.x - frame.u_right()[i];
                assert!(
                    (stereo_depth - 40.0 / disparity).abs() <= 1e-4 * stereo_depth,
                    "depth = bf / disparity"
                );
            }
        }
        relative_errors.sort_by(f32::total_cmp);
        signed_level0.sort_by(f32::total_cmp);
        println!(
            "level 0: {} with depth, signed relative error median {:.4}",
            signed_level0.len(),
            signed_level0
                .get(signed_level0.len() / 2)
                .copied()
                .unwrap_or(f32::NAN)
        );
        let matched = frame.depth_count() as f64 / frame.len() as f64;
        let median = relative_errors[relative_errors.len() / 2];
        let p90 = relative_errors[relative_errors.len() * 9 / 10];
        println!(
            "frame {index}: {} keypoints, {:.1} % with stereo depth, relative depth error median {:.4} p90 {:.4}",
            frame.len(),
            100.0 * matched,
            median,
            p90
        );
        assert!(frame.len() > 500, "{} keypoints", frame.len());
        // Measured on desk frames 0–2: 50–51 % matched, median 1.2 %, p90 4.6 % (upper-level
        // keypoints carry their level's quantisation; level 0 is unbiased to 0.2 %).
        assert!(matched >= 0.4, "only {:.1} % matched", 100.0 * matched);
        assert!(median < 0.02, "median relative depth error {median}");
        assert!(p90 < 0.08, "p90 relative depth error {p90}");
    }
}

#[test]
fn stereo_does_not_depend_on_extractor_reuse() {
    let (l, r) = (left(1), right(1));
    let run = |warm: bool| {
        let (mut a, mut b) = (extractor(), extractor());
        if warm {
            let (l0, r0) = (left(0), right(0));
            let _ = Frame::stereo(0, view(&r0), view(&l0), 0.0, &mut a, &mut b, &camera());
        }
        Frame::stereo(1, view(&l), view(&r), 0.0, &mut a, &mut b, &camera()).expect("stereo")
    };
    let (cold, warm) = (run(false), run(true));
    assert_eq!(cold.keypoints(), warm.keypoints());
    assert_eq!(cold.u_right(), warm.u_right());
    assert_eq!(cold.depth(), warm.depth());
}

#[test]
fn rgbd_right_coordinate_is_u_minus_bf_over_depth() {
    let (l, d) = (left(0), depth(0));
    let mut extractor = extractor();
    let frame = Frame::rgbd(
        0,
        view(&l),
        DepthMap::Metres(&d.metres),
        0.0,
        &mut extractor,
        &camera(),
    )
    .expect("rgbd frame");
    let mut with_depth = 0;
    for i in 0..frame.len() {
        let kp = frame.keypoints()[i];
        let rendered = depth_at(&d, kp.x, kp.y);
        if rendered > 0.0 {
            with_depth += 1;
            assert_eq!(frame.depth()[i], rendered);
            let expected = frame.undistorted_keypoints()[i].x - 40.0f32 / rendered;
            assert_eq!(frame.u_right()[i], expected);
        } else {
            assert_eq!(frame.depth()[i], -1.0);
            assert_eq!(frame.u_right()[i], -1.0);
        }
    }
    assert!(
        with_depth * 10 > frame.len() * 9,
        "{with_depth} of {}",
        frame.len()
    );
    assert_eq!(frame.depth_count(), with_depth);

    // Raw 16-bit depth with the DepthMapFactor gives the same depths.
    let raw: Vec<u16> = d
        .metres
        .iter()
        .map(|&m| (f64::from(m) * synth::DEPTH_FACTOR).round() as u16)
        .collect();
    let raw_frame = Frame::rgbd(
        0,
        view(&l),
        DepthMap::Raw {
            values: &raw,
            depth_map_factor: synth::DEPTH_FACTOR,
        },
        0.0,
        &mut extractor,
        &camera(),
    )
    .expect("rgbd frame from raw depth");
    for (a, b) in raw_frame.depth().iter().zip(frame.depth()) {
        assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{a} vs {b}");
    }

    // Unprojection with the identity pose gives back the depth along z.
    let mut posed = frame.clone();
    assert!(posed.unproject_stereo(0).is_none() || frame.depth()[0] <= 0.0);
    posed.set_pose(slamopt::geometry::SE3::identity());
    let i = (0..frame.len())
        .find(|&i| frame.depth()[i] > 0.0)
        .expect("a keypoint with depth");
    let point = posed.unproject_stereo(i).expect("depth and pose");
    assert!((point.z - f64::from(frame.depth()[i])).abs() < 1e-9);
}

#[test]
fn undistortion_matches_undistort_point() {
    let l = left(0);
    let mut distorted = camera();
    distorted.distortion = RadTan::new(-0.28, 0.07, 0.0002, 0.00002, 0.001);
    let frame = Frame::monocular(0, view(&l), 0.0, &mut extractor(), &distorted).expect("frame");
    assert!(!frame.is_empty());
    for (raw, undistorted) in frame.keypoints().iter().zip(frame.undistorted_keypoints()) {
        let expected = distorted.distortion.undistort_point(
            &distorted.pinhole,
            &Vector2::new(f64::from(raw.x), f64::from(raw.y)),
        );
        assert_eq!(undistorted.x, expected.x as f32);
        assert_eq!(undistorted.y, expected.y as f32);
        assert_eq!(undistorted.octave, raw.octave);
        assert_eq!(undistorted.angle, raw.angle);
    }
    let bounds = frame.bounds();
    assert!(bounds.min_x < 0.0 && bounds.max_x > 640.0, "{bounds:?}");

    let plain = Frame::monocular(0, view(&l), 0.0, &mut extractor(), &camera()).expect("frame");
    assert_eq!(plain.keypoints(), plain.undistorted_keypoints());
}

#[test]
fn grid_search_returns_the_linear_search_result() {
    let l = left(2);
    let mut distorted = camera();
    distorted.distortion = RadTan::new(-0.1, 0.01, 0.0, 0.0, 0.0);
    for camera in [camera(), distorted] {
        let frame = Frame::monocular(0, view(&l), 0.0, &mut extractor(), &camera).expect("frame");
        let b = frame.bounds();
        let mut total = 0;
        for &(x, y, r, min_level, max_level) in &[
            (320.0, 240.0, 30.0, 0, None),
            (100.0, 100.0, 60.0, 1, Some(3)),
            (600.0, 400.0, 100.0, 0, Some(0)),
            (320.0, 240.0, 1000.0, 0, None),
        ] {
            let mut found = frame.features_in_area(x, y, r, min_level, max_level);
            found.sort_unstable();
            let expected: Vec<usize> = frame
                .undistorted_keypoints()
                .iter()
                .enumerate()
                .filter(|(_, k)| {
                    k.x >= b.min_x
                        && k.y >= b.min_y
                        && (k.x - x).abs() < r
                        && (k.y - y).abs() < r
                        && k.octave >= min_level
                        && max_level.is_none_or(|m| k.octave <= m)
                })
                .map(|(i, _)| i)
                .collect();
            total += expected.len();
            assert_eq!(found, expected, "area ({x}, {y}) r {r}");
        }
        assert!(total > frame.len(), "the windows cover keypoints");
    }
}

#[test]
fn bow_with_the_committed_vocabulary() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/vocabulary/synthetic-orb-k10-l5.voc");
    let vocabulary = Vocabulary::load_any(&path).expect("committed vocabulary loads");
    let mut extractor = extractor();
    let mut frames: Vec<Frame> = (0..2)
        .map(|i| {
            let l = left(i);
            Frame::monocular(i as u64, view(&l), 0.0, &mut extractor, &camera()).expect("frame")
        })
        .collect();
    assert!(frames[0].bow_vector().is_none());
    for frame in &mut frames {
        frame.compute_bow(&vocabulary);
    }
    let bow0 = frames[0].bow_vector().expect("computed");
    let features0 = frames[0].feature_vector().expect("computed");
    assert!(bow0.len() > 50, "{} words", bow0.len());
    // The direct index sits at ORB-SLAM2's depth 2 below the root: 3 levels up in this
    // 5-level vocabulary (ORBvoc.txt's 4 of 6), up to 10² nodes.
    assert_eq!(vocabulary.direct_index_levels_up(), 3);
    let (expected_bow, expected_features) = vocabulary.transform(frames[0].descriptors(), 3);
    assert_eq!(bow0, &expected_bow);
    assert_eq!(features0, &expected_features);
    assert!(features0.0.len() > 10, "{} nodes", features0.0.len());
    let indexed: usize = features0.0.values().map(Vec::len).sum();
    assert!(indexed > frames[0].len() / 2 && indexed <= frames[0].len());
    let self_score = vocabulary.score(bow0, bow0);
    let neighbour_score = vocabulary.score(bow0, frames[1].bow_vector().expect("computed"));
    println!("BoW self score {self_score:.3}, consecutive frames {neighbour_score:.3}");
    assert!((self_score - 1.0).abs() < 1e-9);
    // Measured 0.146 for desk frames 0 and 1 (L1 scores of a 10⁵-word vocabulary are small).
    assert!(neighbour_score > 0.05 && neighbour_score < 1.0);
}

#[test]
fn mismatched_sizes_are_errors() {
    let (l, d) = (left(0), depth(0));
    let half = &d.metres[..d.metres.len() / 2];
    let err = Frame::rgbd(
        0,
        view(&l),
        DepthMap::Metres(half),
        0.0,
        &mut extractor(),
        &camera(),
    )
    .expect_err("short depth map");
    assert!(matches!(err, FrameError::DepthLength { .. }), "{err}");
    let cropped: Vec<u8> = l.pixels[..320 * 480].to_vec();
    let cropped_view = ImageView::new(320, 480, &cropped).expect("valid image");
    let err = Frame::stereo(
        0,
        view(&l),
        cropped_view,
        0.0,
        &mut extractor(),
        &mut extractor(),
        &camera(),
    )
    .expect_err("right image of another size");
    assert!(
        matches!(
            err,
            FrameError::SizeMismatch {
                what: "right image",
                ..
            }
        ),
        "{err}"
    );
    let err = Frame::rgbd(
        0,
        view(&l),
        DepthMap::Raw {
            values: &vec![0u16; 640 * 480],
            depth_map_factor: 0.0,
        },
        0.0,
        &mut extractor(),
        &camera(),
    )
    .expect_err("zero DepthMapFactor");
    assert!(err.to_string().contains("DepthMapFactor"), "{err}");
}
