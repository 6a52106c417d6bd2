//! Pose errors as evo 1.38.1 computes them (`core/metrics.py`, `core/filters.py`): the
//! pose relations of APE and RPE, the rotation angle as scipy's `Rotation.as_rotvec` norm,
//! and RPE's pose pairs by frame index or by travelled path length.

use nalgebra::{Matrix3, Matrix4};

use super::formats::Pose;

/// Which part of the error pose is measured (`-r` of evo).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseRelation {
    /// ‖p_est − p_ref‖ (APE) or ‖t(E)‖ (RPE), metres.
    TranslationPart,
    /// ‖R(E) − I₃‖_F, unit-less.
    RotationPart,
    /// ‖E − I₄‖_F, unit-less.
    FullTransformation,
    /// Rotation angle of E in degrees.
    AngleDeg,
    /// Rotation angle of E in radians.
    AngleRad,
}

impl PoseRelation {
    /// The key used on the command line and in JSON (`trans_part`, `rot_part`, ...).
    pub fn key(self) -> &'static str {
        match self {
            PoseRelation::TranslationPart => "trans_part",
            PoseRelation::RotationPart => "rot_part",
            PoseRelation::FullTransformation => "full",
            PoseRelation::AngleDeg => "angle_deg",
            PoseRelation::AngleRad => "angle_rad",
        }
    }

    /// Parses a command-line key.
    pub fn from_key(key: &str) -> Option<PoseRelation> {
        [
            PoseRelation::TranslationPart,
            PoseRelation::RotationPart,
            PoseRelation::FullTransformation,
            PoseRelation::AngleDeg,
            PoseRelation::AngleRad,
        ]
        .into_iter()
        .find(|relation| relation.key() == key)
    }

    /// evo's name of the relation, e.g. "translation part".
    pub fn evo_name(self) -> &'static str {
        match self {
            PoseRelation::TranslationPart => "translation part",
            PoseRelation::RotationPart => "rotation part",
            PoseRelation::FullTransformation => "full transformation",
            PoseRelation::AngleDeg => "rotation angle in degrees",
            PoseRelation::AngleRad => "rotation angle in radians",
        }
    }

    /// evo's unit label: "m", "unit-less", "deg" or "rad".
    pub fn unit(self) -> &'static str {
        match self {
            PoseRelation::TranslationPart => "m",
            PoseRelation::RotationPart | PoseRelation::FullTransformation => "unit-less",
            PoseRelation::AngleDeg => "deg",
            PoseRelation::AngleRad => "rad",
        }
    }

    /// The error of one error pose `E` (for APE `E = T_est⁻¹ T_ref`, for RPE the relative
    /// error); for [`PoseRelation::TranslationPart`] this is ‖t(E)‖.
    pub fn error_of(self, error_pose: &Pose) -> f64 {
        match self {
            PoseRelation::TranslationPart => error_pose.translation.norm(),
            PoseRelation::RotationPart => (error_pose.rotation - Matrix3::identity()).norm(),
            PoseRelation::FullTransformation => {
                (error_pose.to_matrix() - Matrix4::identity()).norm()
            }
            PoseRelation::AngleRad => rotation_angle(&error_pose.rotation),
            PoseRelation::AngleDeg => rotation_angle(&error_pose.rotation).to_degrees(),
        }
    }
}

/// The unit quaternion `(x, y, z, w)` of a rotation matrix as scipy's `Rotation.from_matrix`
/// computes it (projecting a non-orthogonal matrix onto SO(3) first), canonical (`w ≥ 0`).
pub fn rotation_quaternion_xyzw(matrix: &Matrix3<f64>) -> [f64; 4] {
    let gram = matrix * matrix.transpose();
    let orthogonal = (0..3).all(|i| {
        (0..3).all(|j| {
            let expected = if i == j { 1.0 } else { 0.0 };
            (gram[(i, j)] - expected).abs() <= 1e-12 + 1e-5 * f64::abs(expected)
        })
    });
    let m = if orthogonal {
        *matrix
    } else {
        match super::align::svd3(matrix) {
            Some(svd) => svd.u * svd.v_t,
            None => *matrix,
        }
    };
    let trace = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
    let decision = [m[(0, 0)], m[(1, 1)], m[(2, 2)], trace];
    let mut choice = 0;
    for (index, &value) in decision.iter().enumerate() {
        if value > decision[choice] {
            choice = index;
        }
    }
    let q = match choice {
        0 => [
            1.0 - trace + 2.0 * m[(0, 0)],
            m[(1, 0)] + m[(0, 1)],
            m[(2, 0)] + m[(0, 2)],
            m[(2, 1)] - m[(1, 2)],
        ],
        1 => [
            m[(1, 0)] + m[(0, 1)],
            1.0 - trace + 2.0 * m[(1, 1)],
            m[(2, 1)] + m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
        ],
        2 => [
            m[(2, 0)] + m[(0, 2)],
            m[(2, 1)] + m[(1, 2)],
            1.0 - trace + 2.0 * m[(2, 2)],
            m[(1, 0)] - m[(0, 1)],
        ],
        _ => [
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
            1.0 + trace,
        ],
    };
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let q = q.map(|v| v / norm);
    if q[3] < 0.0 {
        q.map(|v| -v)
    } else {
        q
    }
}

/// The rotation angle in radians, in `[0, π]` (the norm of scipy's `as_rotvec`, which evo's
/// `so3_log_angle` uses).
pub fn rotation_angle(matrix: &Matrix3<f64>) -> f64 {
    let q = rotation_quaternion_xyzw(matrix);
    let axis_norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    2.0 * axis_norm.atan2(q[3])
}

/// The APE errors of synchronised poses: for the translation part the distance of the
/// positions, otherwise the relation applied to `T_est⁻¹ T_ref`.
pub fn ape_errors(reference: &[Pose], estimate: &[Pose], relation: PoseRelation) -> Vec<f64> {
    reference
        .iter()
        .zip(estimate)
        .map(|(reference, estimate)| match relation {
            PoseRelation::TranslationPart => (estimate.translation - reference.translation).norm(),
            _ => relation.error_of(&estimate.relative_to(reference)),
        })
        .collect()
}

/// The unit of RPE's delta.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeltaUnit {
    /// Frames (pose indices).
    Frames,
    /// Metres of travelled path.
    Meters,
    /// Degrees of rotation (accumulated along the path, or direct with all pairs).
    Degrees,
    /// Radians of rotation (accumulated along the path, or direct with all pairs).
    Radians,
}

impl DeltaUnit {
    /// evo's unit label: "frames", "m", "deg" or "rad".
    pub fn label(self) -> &'static str {
        match self {
            DeltaUnit::Frames => "frames",
            DeltaUnit::Meters => "m",
            DeltaUnit::Degrees => "deg",
            DeltaUnit::Radians => "rad",
        }
    }
}

/// evo's `filter_pairs_by_index`: consecutive pairs `(0, d), (d, 2d), ...` or, with
/// `all_pairs`, every `(i, i + d)`.
pub fn pairs_by_index(count: usize, delta: usize, all_pairs: bool) -> Vec<(usize, usize)> {
    if delta == 0 {
        return Vec::new();
    }
    if all_pairs {
        (0..count.saturating_sub(delta))
            .map(|i| (i, i + delta))
            .collect()
    } else {
        let ids: Vec<usize> = (0..count).step_by(delta).collect();
        ids.windows(2).map(|pair| (pair[0], pair[1])).collect()
    }
}

/// evo's `filter_pairs_by_path`: consecutive pairs whose travelled path first reaches
/// `delta` metres, or, with `all_pairs`, for every start the end whose path distance is
/// nearest `delta`, accepted within `tolerance`.
pub fn pairs_by_path(
    poses: &[Pose],
    delta: f64,
    tolerance: f64,
    all_pairs: bool,
) -> Vec<(usize, usize)> {
    if poses.is_empty() {
        return Vec::new();
    }
    if all_pairs {
        let mut distances = Vec::with_capacity(poses.len());
        let mut accumulated = 0.0;
        distances.push(0.0);
        for pair in poses.windows(2) {
            accumulated += (pair[0].translation - pair[1].translation).norm();
            distances.push(accumulated);
        }
        let mut pairs = Vec::new();
        for i in 0..distances.len().saturating_sub(1) {
            let mut best = i + 1;
            let mut best_diff = f64::INFINITY;
            for (j, distance) in distances.iter().enumerate().skip(i + 1) {
                let diff = ((distance - distances[i]) - delta).abs();
                if diff < best_diff {
                    best_diff = diff;
                    best = j;
                }
            }
            if best_diff > tolerance {
                continue;
            }
            pairs.push((i, best));
        }
        pairs
    } else {
        let mut ids = vec![0usize];
        let mut current_path = 0.0;
        for i in 1..poses.len() {
            current_path += (poses[i].translation - poses[i - 1].translation).norm();
            if current_path >= delta {
                ids.push(i);
                current_path = 0.0;
            }
        }
        ids.windows(2).map(|pair| (pair[0], pair[1])).collect()
    }
}

/// evo's `filter_pairs_by_angle` (angles in radians): consecutive pairs whose accumulated
/// rotation angle first reaches `delta`, or, with `all_pairs`, every pair `(i, j > i)` whose
/// direct relative angle lies within `delta ± tolerance`.
pub fn pairs_by_angle(
    poses: &[Pose],
    delta: f64,
    tolerance: f64,
    all_pairs: bool,
) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    if all_pairs {
        let (lower, upper) = (delta - tolerance, delta + tolerance);
        for i in 0..poses.len() {
            let inverse = poses[i].rotation.transpose();
            for (j, pose) in poses.iter().enumerate().skip(i + 1) {
                let angle = rotation_angle(&(inverse * pose.rotation));
                if lower <= angle && angle <= upper {
                    pairs.push((i, j));
                }
            }
        }
    } else {
        let mut accumulated = 0.0;
        let mut start = 0;
        for (i, pair) in poses.windows(2).enumerate() {
            accumulated += rotation_angle(&(pair[0].rotation.transpose() * pair[1].rotation));
            if accumulated >= delta {
                pairs.push((start, i + 1));
                accumulated = 0.0;
                start = i + 1;
            }
        }
    }
    pairs
}

/// The RPE errors of pose pairs: with `Q` the reference and `P` the estimate,
/// `E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` and the relation applied to `E`.
pub fn rpe_errors(
    reference: &[Pose],
    estimate: &[Pose],
    pairs: &[(usize, usize)],
    relation: PoseRelation,
) -> Vec<f64> {
    pairs
        .iter()
        .map(|&(i, j)| {
            let reference_relative = reference[i].relative_to(&reference[j]);
            let estimate_relative = estimate[i].relative_to(&estimate[j]);
            relation.error_of(&reference_relative.relative_to(&estimate_relative))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit, Vector3};

    #[test]
    fn rotation_angle_matches_the_axis_angle() {
        for &angle in &[0.0, 1e-7, 0.3, 2.0, std::f64::consts::PI - 1e-9] {
            let axis = Unit::new_normalize(Vector3::new(0.2, -0.5, 0.9));
            let matrix = Rotation3::from_axis_angle(&axis, angle).into_inner();
            assert!((rotation_angle(&matrix) - angle).abs() < 1e-9, "{angle}");
        }
    }

    #[test]
    fn index_pairs_like_evo() {
        assert_eq!(pairs_by_index(5, 2, false), vec![(0, 2), (2, 4)]);
        assert_eq!(pairs_by_index(5, 2, true), vec![(0, 2), (1, 3), (2, 4)]);
        assert_eq!(pairs_by_index(3, 1, false), vec![(0, 1), (1, 2)]);
        assert!(pairs_by_index(3, 5, false).is_empty());
    }

    #[test]
    fn path_pairs_like_evo() {
        let poses: Vec<Pose> = [0.0, 0.4, 0.8, 1.3, 1.6, 2.6]
            .iter()
            .map(|&x| Pose {
                rotation: Matrix3::identity(),
                translation: Vector3::new(x, 0.0, 0.0),
            })
            .collect();
        assert_eq!(pairs_by_path(&poses, 1.0, 0.0, false), vec![(0, 3), (3, 5)]);
        // Expected values computed with evo 1.38.1's filters.filter_pairs_by_path.
        assert_eq!(pairs_by_path(&poses, 1.0, 0.1, true), vec![(1, 3), (4, 5)]);
        assert_eq!(
            pairs_by_path(&poses, 1.0, 0.25, true),
            vec![(0, 2), (1, 3), (2, 4), (4, 5)]
        );
    }

    #[test]
    fn angle_pairs_like_evo() {
        let poses: Vec<Pose> = [0.0, 0.1, 0.25, 0.3, 0.5, 0.55]
            .iter()
            .map(|&angle| Pose {
                rotation: Rotation3::from_euler_angles(0.0, 0.0, angle).into_inner(),
                translation: Vector3::zeros(),
            })
            .collect();
        // Expected values computed with evo 1.38.1's filters.filter_pairs_by_angle.
        assert_eq!(
            pairs_by_angle(&poses, 0.2, 0.0, false),
            vec![(0, 2), (2, 4)]
        );
        assert_eq!(
            pairs_by_angle(&poses, 0.2, 0.02, true),
            vec![(1, 3), (3, 4)]
        );
    }

    #[test]
    fn rpe_of_identical_trajectories_is_zero() {
        let poses: Vec<Pose> = (0..4)
            .map(|i| Pose {
                rotation: Rotation3::from_euler_angles(0.1 * i as f64, 0.2, 0.0).into_inner(),
                translation: Vector3::new(i as f64, 0.5, 0.0),
            })
            .collect();
        let pairs = pairs_by_index(poses.len(), 1, false);
        for relation in [
            PoseRelation::TranslationPart,
            PoseRelation::FullTransformation,
        ] {
            let errors = rpe_errors(&poses, &poses, &pairs, relation);
            assert!(errors.iter().all(|e| e.abs() < 1e-12));
        }
    }
}
