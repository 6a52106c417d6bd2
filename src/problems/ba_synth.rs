//! Synthetic bundle-adjustment scenes with known ground truth, for tests and benchmarks of the
//! `pose`, `local_ba` and `global_ba` tasks: keyframes on a gently wobbling path along +x,
//! looking down +z at random points in a box in front of them; observations are the true
//! projections plus Gaussian pixel noise of σ·1.2^octave (so that ORB-SLAM2's invσ² weights
//! are the right ones), a share of them stereo, a share of them planted outliers (offsets of
//! 15–40 px); the start values perturb the free poses and all points.
//!
//! Deterministic: the same [`SynthBaSpec`] (seed included) gives the same scene bit for bit.

use crate::rng::SeededRng;
use nalgebra::{Vector3, Vector6};

use super::ba_types::{
    BaCamera, BaScene, FrameObservation, Observation, PointStorage, PoseInput, PoseStorage,
};
use crate::geometry::{SE3, SO3};

/// What to generate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SynthBaSpec {
    /// Keyframes in total.
    pub keyframes: usize,
    /// The first this many keyframes are fixed (not perturbed, listed in `fixed_keyframes`).
    pub fixed_keyframes: usize,
    /// Points.
    pub points: usize,
    /// Probability that a keyframe which sees a point observes it (at least 2 per point are
    /// always kept).
    pub observation_probability: f64,
    /// Share of observations that are stereo (have `u_right`).
    pub stereo_fraction: f64,
    /// Pixel noise σ at octave 0.
    pub pixel_noise: f64,
    /// Share of observations replaced by planted outliers.
    pub outlier_fraction: f64,
    /// σ of the rotation perturbation of free poses, radians.
    pub rotation_perturbation: f64,
    /// σ of the translation perturbation of free poses, metres.
    pub translation_perturbation: f64,
    /// σ of the point perturbation, metres.
    pub point_perturbation: f64,
    /// Distance between consecutive keyframes, metres.
    pub keyframe_spacing: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for SynthBaSpec {
    fn default() -> Self {
        SynthBaSpec {
            keyframes: 8,
            fixed_keyframes: 2,
            points: 300,
            observation_probability: 1.0,
            stereo_fraction: 0.3,
            pixel_noise: 0.5,
            outlier_fraction: 0.0,
            rotation_perturbation: 0.01,
            translation_perturbation: 0.05,
            point_perturbation: 0.05,
            keyframe_spacing: 0.25,
            seed: 1,
        }
    }
}

/// A generated scene.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthBa {
    /// True poses and points, with the (noisy) observations.
    pub truth: BaScene,
    /// Perturbed start: same camera, observations and fixed keyframes, perturbed free poses
    /// and points.
    pub start: BaScene,
    /// Per observation: a planted outlier.
    pub planted_outliers: Vec<bool>,
}

/// Image width of the synthetic camera, pixels.
pub const IMAGE_WIDTH: f64 = 640.0;
/// Image height of the synthetic camera, pixels.
pub const IMAGE_HEIGHT: f64 = 480.0;

/// The synthetic camera (fx = fy, so the BAL export is exact; TUM's bf = 40).
pub fn synthetic_camera() -> BaCamera {
    BaCamera {
        fx: 500.0,
        fy: 500.0,
        cx: 320.0,
        cy: 240.0,
        bf: 40.0,
    }
}

/// ORB-SLAM2's invσ² for scale factor 1.2 and 8 levels.
pub fn orb_inv_sigma2() -> Vec<f64> {
    (0..8).map(|l| 1.0 / 1.2f64.powi(2 * l)).collect()
}

fn project(camera: &BaCamera, pose: &SE3, point: &Vector3<f64>) -> Option<(f64, f64, f64)> {
    let p = pose.transform_point(point);
    if p.z < 0.5 {
        return None;
    }
    let u = camera.fx * p.x / p.z + camera.cx;
    let v = camera.fy * p.y / p.z + camera.cy;
    let inside = (0.0..IMAGE_WIDTH).contains(&u) && (0.0..IMAGE_HEIGHT).contains(&v);
    inside.then_some((u, v, p.z))
}

impl SynthBa {
    /// Generates the scene of `spec`.
    pub fn generate(spec: &SynthBaSpec) -> Self {
        let mut rng = SeededRng::new(spec.seed ^ 0x5EED_BA5E_0000_0000);
        let camera = synthetic_camera();
        let inv_sigma2 = orb_inv_sigma2();
        let poses: Vec<SE3> = (0..spec.keyframes)
            .map(|k| {
                let x = k as f64 * spec.keyframe_spacing;
                let centre = Vector3::new(x, 0.1 * (0.7 * k as f64).sin(), 0.05 * k as f64);
                let rotation = SO3::exp(&Vector3::new(
                    0.02 * (0.5 * k as f64).cos(),
                    -0.03 * (k as f64 - spec.keyframes as f64 / 2.0) / spec.keyframes as f64,
                    0.01 * (0.3 * k as f64).sin(),
                ));
                // T_wc = (R, centre) → T_cw = T_wc⁻¹.
                SE3::new(rotation, centre).inverse()
            })
            .collect();
        let path_length = spec.keyframes.saturating_sub(1) as f64 * spec.keyframe_spacing;
        let mut points = Vec::with_capacity(spec.points);
        let mut observations = Vec::new();
        let mut planted = Vec::new();
        let octave_weights = [0.4, 0.3, 0.2, 0.1];
        while points.len() < spec.points {
            let point = Vector3::new(
                rng.uniform_range(-1.5, path_length + 1.5),
                rng.uniform_range(-2.0, 2.0),
                rng.uniform_range(4.0, 9.0),
            );
            let visible: Vec<(usize, (f64, f64, f64))> = poses
                .iter()
                .enumerate()
                .filter_map(|(k, pose)| project(&camera, pose, &point).map(|uvz| (k, uvz)))
                .collect();
            if visible.len() < 2 {
                continue;
            }
            let kept: Vec<bool> = visible
                .iter()
                .map(|_| rng.uniform() < spec.observation_probability)
                .collect();
            let kept_count = kept.iter().filter(|&&k| k).count();
            let index = points.len();
            for (i, &(k, (u, v, z))) in visible.iter().enumerate() {
                if !(kept[i] || (kept_count < 2 && i < 2)) {
                    continue;
                }
                let draw = rng.uniform();
                let mut octave = 0;
                let mut acc = 0.0;
                for (l, w) in octave_weights.iter().enumerate() {
                    acc += w;
                    if draw < acc {
                        octave = l;
                        break;
                    }
                }
                let sigma = spec.pixel_noise * 1.2f64.powi(octave as i32);
                let stereo = rng.uniform() < spec.stereo_fraction;
                let mut u_obs = u + sigma * rng.gaussian();
                let mut v_obs = v + sigma * rng.gaussian();
                let mut u_right = stereo.then(|| u - camera.bf / z + sigma * rng.gaussian());
                let outlier = rng.uniform() < spec.outlier_fraction;
                if outlier {
                    let mut offset = || {
                        let magnitude = rng.uniform_range(15.0, 40.0);
                        if rng.uniform() < 0.5 {
                            -magnitude
                        } else {
                            magnitude
                        }
                    };
                    u_obs += offset();
                    v_obs += offset();
                    if let Some(ur) = u_right.as_mut() {
                        *ur += offset();
                    }
                }
                observations.push(Observation {
                    keyframe: k,
                    point: index,
                    u: u_obs,
                    v: v_obs,
                    octave,
                    u_right,
                });
                planted.push(outlier);
            }
            points.push(point);
        }
        let fixed_count = spec.fixed_keyframes.min(spec.keyframes);
        let truth = BaScene {
            camera,
            inv_sigma2,
            keyframes: poses.iter().map(SE3::to_storage).collect(),
            fixed_keyframes: (0..fixed_count).collect(),
            points: points.iter().map(|p| [p.x, p.y, p.z]).collect(),
            observations,
        };
        let mut start = truth.clone();
        for (k, pose) in start.keyframes.iter_mut().enumerate().skip(fixed_count) {
            let delta = Vector6::new(
                spec.rotation_perturbation * rng.gaussian(),
                spec.rotation_perturbation * rng.gaussian(),
                spec.rotation_perturbation * rng.gaussian(),
                spec.translation_perturbation * rng.gaussian(),
                spec.translation_perturbation * rng.gaussian(),
                spec.translation_perturbation * rng.gaussian(),
            );
            *pose = (SE3::exp(&delta) * poses[k]).to_storage();
        }
        for point in &mut start.points {
            for c in point.iter_mut() {
                *c += spec.point_perturbation * rng.gaussian();
            }
        }
        SynthBa {
            truth,
            start,
            planted_outliers: planted,
        }
    }

    /// A `pose` task input from keyframe `keyframe`'s observations of the *true* points, the
    /// pose perturbed by `exp(delta)`; with the planted-outlier flag of each correspondence.
    pub fn pose_input(&self, keyframe: usize, delta: &Vector6<f64>) -> (PoseInput, Vec<bool>) {
        let mut points: Vec<PointStorage> = Vec::new();
        let mut observations = Vec::new();
        let mut planted = Vec::new();
        for (o, &outlier) in self.truth.observations.iter().zip(&self.planted_outliers) {
            if o.keyframe != keyframe {
                continue;
            }
            observations.push(FrameObservation {
                point: points.len(),
                u: o.u,
                v: o.v,
                octave: o.octave,
                u_right: o.u_right,
            });
            points.push(self.truth.points[o.point]);
            planted.push(outlier);
        }
        let truth_pose = SE3::from_storage(&self.truth.keyframes[keyframe]);
        let pose: PoseStorage = (SE3::exp(delta) * truth_pose).to_storage();
        (
            PoseInput {
                camera: self.truth.camera,
                inv_sigma2: self.truth.inv_sigma2.clone(),
                pose,
                points,
                observations,
            },
            planted,
        )
    }
}

/// Rotation angle (radians) and translation distance between two `T_cw` poses, compared as
/// camera-to-world transforms (`‖log(R₁ᵀR₂)‖`, `‖c₁ − c₂‖` of the camera centres).
pub fn pose_error(a: &PoseStorage, b: &PoseStorage) -> (f64, f64) {
    let a = SE3::from_storage(a);
    let b = SE3::from_storage(b);
    let rotation = (a.rotation().inverse() * b.rotation()).angle();
    let translation = (a.inverse_translation() - b.inverse_translation()).norm();
    (rotation, translation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_deterministic_and_consistent() {
        let spec = SynthBaSpec {
            outlier_fraction: 0.05,
            ..SynthBaSpec::default()
        };
        let a = SynthBa::generate(&spec);
        let b = SynthBa::generate(&spec);
        assert_eq!(a, b);
        assert_eq!(a.truth.points.len(), spec.points);
        assert_eq!(a.truth.observations.len(), a.planted_outliers.len());
        a.truth
            .validate(super::super::task::TaskKind::LocalBa)
            .unwrap();
        let planted = a.planted_outliers.iter().filter(|&&o| o).count();
        assert!(planted > 0 && planted < a.planted_outliers.len() / 5);
        for k in 0..spec.fixed_keyframes {
            assert_eq!(a.start.keyframes[k], a.truth.keyframes[k]);
        }
        assert_ne!(a.start.keyframes[3], a.truth.keyframes[3]);
    }
}
