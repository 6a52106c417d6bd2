//! Multi-view geometry of the SLAM system on synthetic scenes with ground truth: the monocular
//! two-view initializer (homography vs fundamental), EPnP and its RANSAC, Horn's similarity and
//! the Sim3 RANSAC, with pixel noise σ = 1 px and 10–30 % outliers, degenerate inputs and
//! determinism.

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use slamopt::geometry::{PinholeCamera, Sim3, SE3, SO3};
use slamopt::rng::SeededRng;
use slamopt::slam::pnp::{epnp, solve_pnp_ransac, PnpCorrespondence, PnpRansac, PnpRansacParams};
use slamopt::slam::sim3_solver::{horn_similarity, solve_sim3_ransac, Sim3Match, Sim3RansacParams};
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
#[allow(clippy::too_many_arguments)]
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
        let x1 = cam
            .project(&point)
            .expect("a point on a ray of camera 1 at positive depth projects");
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

#[test]
fn two_view_parallel_equals_sequential_and_is_deterministic() {
    let scene = two_view_scene(9, 0.2, 0.0, 250, false, 1.0, 0.2, 1.0);
    let parallel = run_two_view(&scene, 42, &refit_options());
    let sequential = run_two_view(
        &scene,
        42,
        &TwoViewOptions {
            parallel: false,
            ..refit_options()
        },
    );
    let again = run_two_view(&scene, 42, &refit_options());
    assert_eq!(parallel, sequential);
    assert_eq!(parallel, again);
    // ORB-SLAM2's exact rules (no refit) are deterministic too, success or failure alike.
    let faithful = run_two_view(&scene, 42, &TwoViewOptions::default());
    assert_eq!(
        faithful,
        run_two_view(&scene, 42, &TwoViewOptions::default())
    );
}

#[test]
fn two_view_orbslam2_rules_on_low_noise() {
    // ORB-SLAM2's exact rules (no inlier refit) judge the minimal-set models directly; they
    // need small keypoint noise (here 0.1 px) to pass the 90 %-of-inliers triangulation rule.
    for (seed, planar, model) in [
        (21, false, TwoViewModel::Fundamental),
        (23, false, TwoViewModel::Fundamental),
        (24, false, TwoViewModel::Fundamental),
        (22, true, TwoViewModel::Homography),
        (25, true, TwoViewModel::Homography),
        (26, true, TwoViewModel::Homography),
    ] {
        let scene = if planar {
            two_view_scene(seed, 0.0, 0.8, 300, true, 0.1, 0.2, 1.0)
        } else {
            two_view_scene(seed, 0.2, 0.0, 300, false, 0.1, 0.2, 1.0)
        };
        check_two_view_motion(&scene, model, seed, &TwoViewOptions::default());
    }
}

#[test]
fn two_view_degenerate_inputs_fail_cleanly() {
    let cam = camera();
    let options = refit_options();
    // Too few matches.
    let few: Vec<Vector2<f64>> = (0..5).map(|i| Vector2::new(10.0 * i as f64, 3.0)).collect();
    let matches: Vec<Option<usize>> = (0..5).map(Some).collect();
    let result = initialize(&cam, &few, &few, &matches, &options, &mut SeededRng::new(1));
    assert!(
        matches!(
            result,
            Err(TwoViewError::TooFewMatches {
                found: 5,
                needed: 8
            })
        ),
        "{result:?}"
    );
    // Zero baseline: pure rotation, no parallax, so no reconstruction.
    let scene = two_view_scene(30, 0.0, 0.0, 200, false, 1.0, 0.1, 0.0);
    let result = run_two_view(&scene, 3, &options);
    println!("zero baseline: {result:?}");
    assert!(result.is_err());
    // All keypoints collinear in both views.
    let line1: Vec<Vector2<f64>> = (0..100)
        .map(|i| Vector2::new(3.0 * i as f64, 2.0 * i as f64))
        .collect();
    let line2: Vec<Vector2<f64>> = (0..100)
        .map(|i| Vector2::new(3.0 * i as f64 + 5.0, 2.0 * i as f64 + 1.0))
        .collect();
    let matches: Vec<Option<usize>> = (0..100).map(Some).collect();
    let result = initialize(
        &cam,
        &line1,
        &line2,
        &matches,
        &options,
        &mut SeededRng::new(1),
    );
    println!("collinear: {result:?}");
    assert!(result.is_err());
    // Identical keypoints everywhere.
    let same = vec![Vector2::new(100.0, 100.0); 50];
    let matches: Vec<Option<usize>> = (0..50).map(Some).collect();
    let result = initialize(
        &cam,
        &same,
        &same,
        &matches,
        &options,
        &mut SeededRng::new(1),
    );
    assert!(
        matches!(result, Err(TwoViewError::DegenerateKeypoints { view: 1 })),
        "{result:?}"
    );
    // Bad match index and NaN keypoint.
    let kps: Vec<Vector2<f64>> = (0..20)
        .map(|i| Vector2::new(i as f64, (i * i) as f64))
        .collect();
    let mut matches: Vec<Option<usize>> = (0..20).map(Some).collect();
    matches[3] = Some(99);
    let result = initialize(&cam, &kps, &kps, &matches, &options, &mut SeededRng::new(1));
    assert!(matches!(
        result,
        Err(TwoViewError::MatchOutOfRange {
            index1: 3,
            index2: 99,
            len2: 20
        })
    ));
    let mut nan_kps = kps.clone();
    nan_kps[7].x = f64::NAN;
    let matches: Vec<Option<usize>> = (0..20).map(Some).collect();
    let result = initialize(
        &cam,
        &nan_kps,
        &kps,
        &matches,
        &options,
        &mut SeededRng::new(1),
    );
    assert!(matches!(
        result,
        Err(TwoViewError::NonFiniteKeypoint { view: 1, index: 7 })
    ));
    let result = initialize(
        &cam,
        &kps,
        &kps,
        &matches[..10],
        &options,
        &mut SeededRng::new(1),
    );
    assert!(matches!(
        result,
        Err(TwoViewError::MatchListLength {
            matches: 10,
            keypoints: 20
        })
    ));
}

// ---------------------------------------------------------------------------------------------
// PnP

fn random_pose(rng: &mut SeededRng) -> SE3 {
    let omega = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * 0.5;
    let t = Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian());
    SE3::new(SO3::exp(&omega), t)
}

/// World points whose camera coordinates under `pose` are in front at depth 2–10 m and inside
/// the image; returns (world point, exact pixel).
fn visible_points(
    rng: &mut SeededRng,
    pose: &SE3,
    count: usize,
) -> Vec<(Vector3<f64>, Vector2<f64>)> {
    let cam = camera();
    let inverse = pose.inverse();
    (0..count)
        .map(|_| {
            let pixel = Vector2::new(
                rng.uniform_range(0.0, WIDTH),
                rng.uniform_range(0.0, HEIGHT),
            );
            let depth = rng.uniform_range(2.0, 10.0);
            let point_camera = cam.unproject(pixel.x, pixel.y, depth);
            (inverse.transform_point(&point_camera), pixel)
        })
        .collect()
}

fn pose_errors(estimate: &SE3, truth: &SE3) -> (f64, f64) {
    let rotation = (estimate.rotation().inverse() * truth.rotation()).angle();
    let translation = (estimate.translation() - truth.translation()).norm();
    (rotation, translation)
}

#[test]
fn epnp_recovers_the_pose_exactly_on_noiseless_data() {
    let cam = camera();
    let mut rng = SeededRng::new(77);
    for count in [5, 6, 10, 50, 300] {
        let mut worst: (f64, f64) = (0.0, 0.0);
        for _ in 0..10 {
            let truth = random_pose(&mut rng);
            let data = visible_points(&mut rng, &truth, count);
            let (world, pixels): (Vec<_>, Vec<_>) = data.into_iter().unzip();
            let estimate =
                epnp(&cam, &world, &pixels).expect("EPnP solves a general configuration");
            let (rot, trans) = pose_errors(&estimate, &truth);
            worst = (worst.0.max(rot), worst.1.max(trans));
            assert!(
                rot < 1e-6 && trans < 1e-6,
                "n = {count}: rotation {rot:e} rad, translation {trans:e} m"
            );
        }
        println!(
            "EPnP n = {count}: worst rotation {:e} rad, translation {:e} m",
            worst.0, worst.1
        );
    }
}

#[test]
fn epnp_minimal_sets_are_mostly_exact() {
    // With 4 points EPnP's null space has dimension 4 and its linearised betas are only a start
    // for Gauss-Newton, which can settle in a wrong minimum; RANSAC absorbs those sets.
    let cam = camera();
    let mut rng = SeededRng::new(78);
    let trials = 100;
    let mut exact = 0;
    for _ in 0..trials {
        let truth = random_pose(&mut rng);
        let (world, pixels): (Vec<_>, Vec<_>) =
            visible_points(&mut rng, &truth, 4).into_iter().unzip();
        if let Some(estimate) = epnp(&cam, &world, &pixels) {
            let (rot, trans) = pose_errors(&estimate, &truth);
            if rot < 1e-6 && trans < 1e-6 {
                exact += 1;
            }
        }
    }
    println!("EPnP n = 4: {exact}/{trials} exact to 1e-6");
    // Measured 72/100 (ORB-SLAM2's 5 plain steps alone: 22/100).
    assert!(exact >= 65, "{exact}/{trials}");
}

#[test]
fn epnp_degenerate_inputs_give_none() {
    let cam = camera();
    let line: Vec<Vector3<f64>> = (0..10)
        .map(|i| Vector3::new(0.1 * i as f64, 0.2 * i as f64, 5.0 + 0.1 * i as f64))
        .collect();
    let pixels: Vec<Vector2<f64>> = line.iter().map(|p| cam.project(p).unwrap()).collect();
    assert!(epnp(&cam, &line, &pixels).is_none(), "collinear points");
    assert!(
        epnp(&cam, &line[..3], &pixels[..3]).is_none(),
        "three points"
    );
    assert!(epnp(&cam, &line, &pixels[..5]).is_none(), "length mismatch");
    let same = vec![Vector3::new(1.0, 2.0, 5.0); 8];
    let same_px = vec![Vector2::new(100.0, 100.0); 8];
    assert!(epnp(&cam, &same, &same_px).is_none(), "coincident points");
    let mut nan = line.clone();
    nan[2].y = f64::NAN;
    assert!(epnp(&cam, &nan, &pixels).is_none(), "NaN");
    // RANSAC over collinear points: a clean "not found", not a panic.
    let corr: Vec<PnpCorrespondence> = line
        .iter()
        .zip(&pixels)
        .map(|(p, x)| PnpCorrespondence {
            point_world: *p,
            pixel: *x,
            sigma2: 1.0,
        })
        .collect();
    let params = PnpRansacParams {
        min_inliers: 5,
        ..PnpRansacParams::default()
    };
    let result = solve_pnp_ransac(&cam, &corr, &params, 5, &mut SeededRng::new(1)).unwrap();
    assert!(result.is_none());
    // Too few correspondences for the minimum inliers.
    let result = solve_pnp_ransac(
        &cam,
        &corr[..6],
        &PnpRansacParams::default(),
        5,
        &mut SeededRng::new(1),
    )
    .unwrap();
    assert!(result.is_none());
    // Bad σ² is an error naming the correspondence.
    let mut bad = corr.clone();
    bad[4].sigma2 = 0.0;
    let error = PnpRansac::new(&cam, &bad, &params).unwrap_err();
    assert!(error.to_string().contains("correspondence 4"), "{error}");
}

/// Correspondences with octave-scaled noise (σ = 1.2^octave px) and a fraction of outliers.
fn pnp_data(
    seed: u64,
    count: usize,
    outlier_fraction: f64,
) -> (SE3, Vec<PnpCorrespondence>, Vec<bool>) {
    let mut rng = SeededRng::new(seed);
    let truth = random_pose(&mut rng);
    let data = visible_points(&mut rng, &truth, count);
    let mut outlier = Vec::new();
    let corr = data
        .into_iter()
        .map(|(point_world, pixel)| {
            let octave = rng.below(4) as i32;
            let sigma = 1.2f64.powi(octave);
            let is_outlier = rng.uniform() < outlier_fraction;
            outlier.push(is_outlier);
            let observed = if is_outlier {
                Vector2::new(
                    rng.uniform_range(0.0, WIDTH),
                    rng.uniform_range(0.0, HEIGHT),
                )
            } else {
                pixel + Vector2::new(rng.gaussian(), rng.gaussian()) * sigma
            };
            PnpCorrespondence {
                point_world,
                pixel: observed,
                sigma2: sigma * sigma,
            }
        })
        .collect();
    (truth, corr, outlier)
}

#[test]
fn pnp_ransac_with_outliers_recovers_the_pose_and_flags_outliers() {
    let cam = camera();
    let seeds = 20u64;
    // ORB-SLAM2's parameters need ⌊0.5·N⌋ inliers within a 35-iteration budget; with 30 %
    // outliers and σ = 1 px some scenes exhaust it (relocalisation then tries the next
    // candidate keyframe). Required successes per outlier fraction:
    for (fraction, required) in [(0.1, seeds), (0.2, seeds), (0.3, 14)] {
        let mut found = 0;
        let (mut worst_rot, mut worst_trans, mut kept, mut lost, mut total_in) =
            (0.0f64, 0.0f64, 0, 0, 0);
        for seed in 0..seeds {
            let (truth, corr, outlier) = pnp_data(seed + 50, 200, fraction);
            let Some(solution) = solve_pnp_ransac(
                &cam,
                &corr,
                &PnpRansacParams::default(),
                5,
                &mut SeededRng::new(seed),
            )
            .unwrap() else {
                continue;
            };
            found += 1;
            let (rot, trans) = pose_errors(&solution.pose, &truth);
            let outliers_kept = outlier
                .iter()
                .zip(&solution.inliers)
                .filter(|(&o, &i)| o && i)
                .count();
            let inliers_lost = outlier
                .iter()
                .zip(&solution.inliers)
                .filter(|(&o, &i)| !o && !i)
                .count();
            let n_in = outlier.iter().filter(|&&o| !o).count();
            assert_eq!(
                solution.inlier_count,
                solution.inliers.iter().filter(|&&b| b).count()
            );
            assert!(
                rot.to_degrees() < 0.5,
                "rotation error {}°",
                rot.to_degrees()
            );
            assert!(trans < 0.1, "translation error {trans} m");
            assert!(outliers_kept <= 2, "{outliers_kept} outliers accepted");
            // The refined pose is EPnP on the inliers (algebraic, not reprojection-optimal), so
            // some true inliers near the σ²-scaled threshold fall out.
            assert!(
                (inliers_lost as f64) < 0.3 * n_in as f64,
                "{inliers_lost} of {n_in} inliers rejected"
            );
            worst_rot = worst_rot.max(rot.to_degrees());
            worst_trans = worst_trans.max(trans);
            kept += outliers_kept;
            lost += inliers_lost;
            total_in += n_in;
        }
        println!(
            "PnP {:.0}% outliers: found {found}/{seeds}, worst rotation {worst_rot:.4}°, worst translation \
             {worst_trans:.4} m, outliers accepted {kept} in total, inliers rejected {lost}/{total_in}",
            fraction * 100.0
        );
        assert!(found >= required, "found {found}/{seeds}");
    }
}

#[test]
fn pnp_ransac_follows_orbslam2_parameters_and_is_deterministic() {
    let cam = camera();
    let (_, corr, _) = pnp_data(8, 100, 0.2);
    let ransac = PnpRansac::new(&cam, &corr, &PnpRansacParams::default()).unwrap();
    // min inliers max(10, 100·0.5) = 50, ε = 0.5, budget ceil(ln 0.01 / ln(1 − 0.5³)) = 35.
    assert_eq!(ransac.min_inliers(), 50);
    assert_eq!(ransac.max_iterations(), 35);
    let a = solve_pnp_ransac(
        &cam,
        &corr,
        &PnpRansacParams::default(),
        5,
        &mut SeededRng::new(5),
    )
    .unwrap();
    let b = solve_pnp_ransac(
        &cam,
        &corr,
        &PnpRansacParams::default(),
        5,
        &mut SeededRng::new(5),
    )
    .unwrap();
    assert_eq!(a, b);
    assert!(a.is_some());
}

// ---------------------------------------------------------------------------------------------
// Sim3

fn sim3_errors(estimate: &Sim3, truth: &Sim3) -> (f64, f64, f64) {
    let rotation = (estimate.rotation().inverse() * truth.rotation()).angle();
    let translation = (estimate.translation() - truth.translation()).norm();
    let scale = (estimate.scale() / truth.scale() - 1.0).abs();
    (rotation, translation, scale)
}

fn true_sim3(scale: f64) -> Sim3 {
    Sim3::new(
        SO3::exp(&Vector3::new(0.3, -0.5, 0.2)),
        Vector3::new(0.4, -0.2, 1.1),
        scale,
    )
}

/// Points in camera 2 at depth 2–8 that are also in front of camera 1 under `s12`.
fn sim3_points(rng: &mut SeededRng, s12: &Sim3, count: usize) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    let cam = camera();
    let mut points = Vec::new();
    while points.len() < count {
        let p2 = cam.unproject(
            rng.uniform_range(0.0, WIDTH),
            rng.uniform_range(0.0, HEIGHT),
            rng.uniform_range(2.0, 8.0),
        );
        let p1 = s12.transform_point(&p2);
        if p1.z > 0.5 {
            points.push((p1, p2));
        }
    }
    points
}

#[test]
fn horn_recovers_a_known_similarity_exactly() {
    let mut rng = SeededRng::new(12);
    for (scale, fixed) in [(1.7, false), (0.4, false), (1.0, true)] {
        let truth = true_sim3(scale);
        for count in [3, 4, 20, 200] {
            let (p1, p2): (Vec<_>, Vec<_>) =
                sim3_points(&mut rng, &truth, count).into_iter().unzip();
            let estimate = horn_similarity(&p1, &p2, fixed).expect("general points");
            let (rot, trans, sc) = sim3_errors(&estimate, &truth);
            assert!(
                rot < 1e-9 && trans < 1e-9 && sc < 1e-9,
                "s {scale}, n {count}: {rot:e} {trans:e} {sc:e}"
            );
        }
    }
}

#[test]
fn horn_degenerate_inputs_give_none() {
    let line: Vec<Vector3<f64>> = (0..5)
        .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 3.0))
        .collect();
    let other: Vec<Vector3<f64>> = line.iter().map(|p| p * 2.0).collect();
    assert!(horn_similarity(&line, &other, false).is_none(), "collinear");
    assert!(
        horn_similarity(&line[..2], &other[..2], false).is_none(),
        "two points"
    );
    assert!(
        horn_similarity(&line, &other[..4], false).is_none(),
        "length mismatch"
    );
    let same = vec![Vector3::new(1.0, 1.0, 1.0); 4];
    assert!(horn_similarity(&same, &same, true).is_none(), "coincident");
    let cam = camera();
    let matches: Vec<Sim3Match> = line
        .iter()
        .zip(&other)
        .filter_map(|(a, b)| Sim3Match::from_points(*a, *b, 1.0, 1.0, &cam, &cam))
        .collect();
    let params = Sim3RansacParams {
        min_inliers: 2,
        ..Sim3RansacParams::default()
    };
    let result = solve_sim3_ransac(
        &cam,
        &cam,
        &matches,
        false,
        &params,
        5,
        &mut SeededRng::new(1),
    )
    .unwrap();
    assert!(result.is_none(), "collinear matches give no similarity");
    let result = solve_sim3_ransac(
        &cam,
        &cam,
        &matches,
        false,
        &Sim3RansacParams::default(),
        5,
        &mut SeededRng::new(1),
    )
    .unwrap();
    assert!(result.is_none(), "fewer matches than the minimum inliers");
}

/// Matches with 3-D noise (`noise` m per coordinate) whose pixels are the projections of the
/// noisy points (as ORB-SLAM2 builds them), σ² from a random octave, and a fraction of
/// outliers whose camera-1 point is unrelated.
fn sim3_data(
    seed: u64,
    scale: f64,
    count: usize,
    outlier_fraction: f64,
    noise: f64,
) -> (Sim3, Vec<Sim3Match>, Vec<bool>) {
    let cam = camera();
    let mut rng = SeededRng::new(seed);
    let truth = true_sim3(scale);
    let mut matches = Vec::new();
    let mut outlier = Vec::new();
    for (p1, p2) in sim3_points(&mut rng, &truth, count) {
        let is_outlier = rng.uniform() < outlier_fraction;
        let jitter = |rng: &mut SeededRng| {
            Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * noise
        };
        let p1 = if is_outlier {
            cam.unproject(
                rng.uniform_range(0.0, WIDTH),
                rng.uniform_range(0.0, HEIGHT),
                rng.uniform_range(1.0, 10.0),
            )
        } else {
            p1 + jitter(&mut rng) * scale
        };
        let p2 = p2 + jitter(&mut rng);
        let sigma2_1 = 1.2f64.powi(2 * rng.below(4) as i32);
        let sigma2_2 = 1.2f64.powi(2 * rng.below(4) as i32);
        if let Some(m) = Sim3Match::from_points(p1, p2, sigma2_1, sigma2_2, &cam, &cam) {
            matches.push(m);
            outlier.push(is_outlier);
        }
    }
    (truth, matches, outlier)
}

#[test]
fn sim3_ransac_with_outliers_recovers_the_similarity() {
    let cam = camera();
    for (seed, scale, fixed, fraction) in [
        (1u64, 1.7, false, 0.1),
        (2, 0.6, false, 0.3),
        (3, 1.0, true, 0.2),
        (4, 1.0, true, 0.3),
    ] {
        let (truth, matches, outlier) = sim3_data(seed, scale, 150, fraction, 0.005);
        let solution = solve_sim3_ransac(
            &cam,
            &cam,
            &matches,
            fixed,
            &Sim3RansacParams::default(),
            5,
            &mut SeededRng::new(seed),
        )
        .unwrap()
        .expect("a similarity is found");
        let (rot, trans, sc) = sim3_errors(&solution.sim3, &truth);
        let outliers_kept = outlier
            .iter()
            .zip(&solution.inliers)
            .filter(|(&o, &i)| o && i)
            .count();
        let n_out = outlier.iter().filter(|&&o| o).count();
        println!(
            "Sim3 s={scale} fixed={fixed} {:.0}% outliers: rotation {:.4}°, translation {:.4} m, scale {:.4} %, \
             {} iterations, {} inliers, outliers accepted {outliers_kept}/{n_out}",
            fraction * 100.0,
            rot.to_degrees(),
            trans,
            sc * 100.0,
            solution.iterations,
            solution.inlier_count,
        );
        assert!(solution.inlier_count > 20);
        assert!(
            rot.to_degrees() < 1.0,
            "rotation error {}°",
            rot.to_degrees()
        );
        assert!(trans < 0.1, "translation error {trans}");
        assert!(sc < 0.03, "scale error {sc}");
        if fixed {
            assert_eq!(solution.sim3.scale(), 1.0);
        }
        assert!(outliers_kept <= 2, "{outliers_kept} outliers accepted");
        let again = solve_sim3_ransac(
            &cam,
            &cam,
            &matches,
            fixed,
            &Sim3RansacParams::default(),
            5,
            &mut SeededRng::new(seed),
        )
        .unwrap();
        assert_eq!(again.as_ref(), Some(&solution), "deterministic with a seed");
    }
}

#[test]
fn two_view_success_rates_at_one_pixel_noise() {
    // ORB-SLAM2's exact rules versus the optional inlier refit, σ = 1 px, 20 % outliers.
    let trials = 10u64;
    let mut rates = Vec::new();
    for planar in [false, true] {
        for refit in [false, true] {
            let options = TwoViewOptions {
                refit_inliers: refit,
                ..TwoViewOptions::default()
            };
            let mut correct = 0;
            for seed in 0..trials {
                let scene = if planar {
                    two_view_scene(200 + seed, 0.0, 0.8, 300, true, 1.0, 0.2, 1.0)
                } else {
                    two_view_scene(300 + seed, 0.2, 0.0, 300, false, 1.0, 0.2, 1.0)
                };
                if let Ok(r) = run_two_view(&scene, seed, &options) {
                    let good = rotation_angle_deg(&r.rotation, &scene.rotation) <= 0.5
                        && angle_between_deg(&r.translation, &scene.translation) <= 2.0;
                    correct += usize::from(good);
                }
            }
            println!("two-view planar={planar} refit={refit}: {correct}/{trials} within 0.5° / 2°");
            rates.push(correct);
        }
    }
    assert!(rates[1] >= rates[0] && rates[3] >= rates[2], "{rates:?}");
    assert!(rates[1] >= 8 && rates[3] >= 7, "{rates:?}");
}
