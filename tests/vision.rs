//! Multi-view geometry of the SLAM system on synthetic scenes with ground truth: the monocular
//! two-view initializer (homography vs fundamental), EPnP and its RANSAC, Horn's similarity and
//! the Sim3 RANSAC, with pixel noise σ = 1 px and 10–30 % outliers, degenerate inputs and
//! determinism.

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use slamopt::geometry::PinholeCamera;
use slamopt::slam::rng::SeededRng;
use slamopt::slam::two_view::{
    initialize, TwoViewError, TwoViewModel, TwoViewOptions, TwoViewReconstruction,
};

const WIDTH: f64 = 640.0;
const HEIGHT: f64 = 480.0;

fn camera() -> PinholeCamera {
    PinholeCamera::new(520.0, 520.0, 320.0, 240.0)
}

fn in_image(p: &Vector2<f64>) -> bool {
    p.x >= 0.0 && p.x < WIDTH && p.y >= 0.0 && p.y < HEIGHT
}

fn rotation_angle_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let c = ((a.transpose() * b).trace() - 1.0) / 2.0;
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

fn angle_between_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a.dot(b) / (a.norm() * b.norm()))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// A two-view scene: camera 1 at the origin, camera 2 with `p₂ = R p₁ + t`.
struct TwoViewScene {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    points: Vec<Vector3<f64>>,
    keypoints1: Vec<Vector2<f64>>,
    keypoints2: Vec<Vector2<f64>>,
    matches: Vec<Option<usize>>,
    outlier: Vec<bool>,
}

/// `planar`: points on the plane `z = 4 + tilt·y`; otherwise spread in depth 3–8 m. Camera 2's
/// centre is `baseline·(1, 0.1, forward)`. Pixel noise σ, a
/// fraction of matches replaced by random pixels, and a few unmatched keypoints.
fn two_view_scene(
    seed: u64,
    forward: f64,
    tilt: f64,
    count: usize,
    planar: bool,
    noise: f64,
    outlier_fraction: f64,
    baseline: f64,
) -> TwoViewScene {
    let mut rng = SeededRng::new(seed);
    let cam = camera();
    let rotation = *Rotation3::from_euler_angles(0.03, -0.06, 0.02).matrix();
    let center2 = Vector3::new(baseline, 0.1 * baseline, forward * baseline);
    let translation = -rotation * center2;
    let mut points = Vec::new();
    let mut keypoints1 = Vec::new();
    let mut keypoints2 = Vec::new();
    let mut matches = Vec::new();
    let mut outlier = Vec::new();
    while points.len() < count {
        let u = rng.uniform_range(0.0, WIDTH);
        let v = rng.uniform_range(0.0, HEIGHT);
        let ray = Vector3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
        let depth = if planar {
            // Depth along the ray solves d = 4 + tilt·d·ray.y.
            4.0 / (1.0 - tilt * ray.y)
        } else {
            rng.uniform_range(3.0, 8.0)
        };
        let point = ray * depth;
        let Some(x2) = cam.project(&(rotation * point + translation)) else {
            continue;
        };
        if !in_image(&x2) {
            continue;
        }
        let x1 = cam.project(&point).unwrap();
        let is_outlier = rng.uniform() < outlier_fraction;
        let noisy = |rng: &mut SeededRng, x: Vector2<f64>| {
            x + Vector2::new(rng.gaussian(), rng.gaussian()) * noise
        };
        let k1 = noisy(&mut rng, x1);
        let k2 = if is_outlier {
            Vector2::new(
                rng.uniform_range(0.0, WIDTH),
                rng.uniform_range(0.0, HEIGHT),
            )
        } else {
            noisy(&mut rng, x2)
        };
        points.push(point);
        keypoints1.push(k1);
        keypoints2.push(k2);
        matches.push(Some(keypoints2.len() - 1));
        outlier.push(is_outlier);
    }
    // A few unmatched keypoints in each view (they only enter the normalisation).
    for _ in 0..10 {
        keypoints1.push(Vector2::new(
            rng.uniform_range(0.0, WIDTH),
            rng.uniform_range(0.0, HEIGHT),
        ));
        matches.push(None);
        keypoints2.push(Vector2::new(
            rng.uniform_range(0.0, WIDTH),
            rng.uniform_range(0.0, HEIGHT),
        ));
    }
    TwoViewScene {
        rotation,
        translation,
        points,
        keypoints1,
        keypoints2,
        matches,
        outlier,
    }
}

fn run_two_view(
    scene: &TwoViewScene,
    seed: u64,
    options: &TwoViewOptions,
) -> Result<TwoViewReconstruction, TwoViewError> {
    initialize(
        &camera(),
        &scene.keypoints1,
        &scene.keypoints2,
        &scene.matches,
        options,
        &mut SeededRng::new(seed),
    )
}

fn refit_options() -> TwoViewOptions {
    TwoViewOptions {
        refit_inliers: true,
        ..TwoViewOptions::default()
    }
}

fn check_two_view_motion(
    scene: &TwoViewScene,
    expected: TwoViewModel,
    seed: u64,
    options: &TwoViewOptions,
) -> TwoViewReconstruction {
    let result = run_two_view(scene, seed, options).expect("initialisation succeeds");
    let ratio = result.score_homography / (result.score_homography + result.score_fundamental);
    let rot_err = rotation_angle_deg(&result.rotation, &scene.rotation);
    let t_err = angle_between_deg(&result.translation, &scene.translation);
    println!(
        "{expected:?} scene: chose {:?}, R_H {ratio:.3}, rotation error {rot_err:.4}°, \
         translation direction error {t_err:.4}°, parallax {:.2}°, good {}",
        result.model, result.parallax_deg, result.good_points
    );
    assert_eq!(result.model, expected, "R_H = {ratio}");
    assert!(rot_err <= 0.5, "rotation error {rot_err}°");
    assert!(t_err <= 2.0, "translation direction error {t_err}°");
    assert!((result.translation.norm() - 1.0).abs() < 1e-9);
    // Triangulated points: up to the unknown scale ‖t_true‖, close to the truth.
    let scale = scene.translation.norm();
    let mut count = 0;
    let mut outliers_triangulated = 0;
    let mut relative_errors = Vec::new();
    for (i, point) in result.points.iter().enumerate() {
        let Some(p) = point else { continue };
        assert!(result.triangulated[i]);
        count += 1;
        if i < scene.outlier.len() && scene.outlier[i] {
            outliers_triangulated += 1;
            continue;
        }
        let truth = scene.points[i];
        relative_errors.push((p * scale - truth).norm() / truth.norm());
    }
    relative_errors.sort_by(f64::total_cmp);
    let median = relative_errors[relative_errors.len() / 2];
    println!("  triangulated {count}, of them outliers {outliers_triangulated}, median relative point error {median:.4}");
    let inliers = scene.outlier.iter().filter(|&&o| !o).count();
    assert!(
        count as f64 >= 0.65 * inliers as f64,
        "{count} of {inliers}"
    );
    assert!(outliers_triangulated as f64 <= 0.02 * count as f64);
    assert!(median < 0.05, "median relative error {median}");
    result
}

#[test]
fn general_scene_selects_fundamental_and_recovers_motion() {
    for (seed, outliers) in [(1, 0.1), (2, 0.2), (3, 0.3)] {
        let scene = two_view_scene(seed, 0.2, 0.0, 300, false, 1.0, outliers, 1.0);
        check_two_view_motion(
            &scene,
            TwoViewModel::Fundamental,
            seed + 100,
            &refit_options(),
        );
    }
}

#[test]
fn planar_scene_selects_homography_and_recovers_motion() {
    for (seed, outliers) in [(4, 0.1), (5, 0.2), (6, 0.3)] {
        let scene = two_view_scene(seed, 0.0, 0.8, 300, true, 1.0, outliers, 1.0);
        check_two_view_motion(
            &scene,
            TwoViewModel::Homography,
            seed + 100,
            &refit_options(),
        );
    }
}
