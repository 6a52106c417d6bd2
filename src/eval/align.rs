//! Umeyama (1991) alignment on positions, exactly as evo 1.38.1
//! (`core/geometry.py: umeyama_alignment`): means, the (1/n) cross-covariance
//! `C = (1/n) Σ (yᵢ − ȳ)(xᵢ − x̄)ᵀ`, its SVD `U D Vᵀ`, the sign fix `S = diag(1, 1, −1)` when
//! `det(U)·det(V) < 0`, `R = U S Vᵀ`, scale `c = tr(D S) / σx²` (σx² = (1/n) Σ ‖xᵢ − x̄‖²) and
//! `t = ȳ − c R x̄`. A covariance of rank below 2 (identical or collinear points) is refused.

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::EvalError;

/// A similarity transform `y ≈ c R x + t` estimated by [`umeyama_alignment`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Rotation R.
    pub rotation: Matrix3<f64>,
    /// Translation t.
    pub translation: Vector3<f64>,
    /// Scale c (1 when the scale was not estimated).
    pub scale: f64,
}

impl Similarity {
    /// The 4x4 matrix `[[c R, t], [0, 1]]` (evo's `lie.sim3(r, t, c)`).
    pub fn to_matrix(&self) -> Matrix4<f64> {
        let mut matrix = Matrix4::identity();
        matrix
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation * self.scale));
        matrix
            .fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&self.translation);
        matrix
    }
}

/// Estimates the similarity that maps the points `x` onto `y` in the least-squares sense
/// (Umeyama). With `with_scale` false the scale is fixed to 1 (SE(3) alignment).
///
/// Errors: fewer than 3 points or `x` and `y` of different lengths
/// ([`EvalError::TooFewPoses`] / [`EvalError::InvalidOption`]), and a covariance of rank
/// below 2 ([`EvalError::Degenerate`]).
pub fn umeyama_alignment(
    x: &[Vector3<f64>],
    y: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Similarity, EvalError> {
    if x.len() != y.len() {
        return Err(EvalError::InvalidOption(format!(
            "alignment needs point lists of equal length, got {} and {}",
            x.len(),
            y.len()
        )));
    }
    let n = x.len();
    if n < 3 {
        return Err(EvalError::TooFewPoses { available: n });
    }
    let inv_n = 1.0 / n as f64;
    let mean_x = x.iter().sum::<Vector3<f64>>() * inv_n;
    let mean_y = y.iter().sum::<Vector3<f64>>() * inv_n;
    let sigma_x = inv_n * x.iter().map(|p| (p - mean_x).norm_squared()).sum::<f64>();
    let mut outer_sum = Matrix3::zeros();
    for (xi, yi) in x.iter().zip(y) {
        outer_sum += (yi - mean_y) * (xi - mean_x).transpose();
    }
    let covariance = outer_sum * inv_n;
    let Some(Svd3 {
        u,
        singular_values: d,
        v_t,
    }) = svd3(&covariance)
    else {
        return Err(EvalError::Degenerate { points: n });
    };
    let rank = d.iter().filter(|&&value| value > f64::EPSILON).count();
    // evo's test (singular values above machine epsilon, absolute), plus a relative one:
    // a collinear set of large coordinates (KITTI: kilometres) has a second singular value
    // far above epsilon in absolute terms but ~1e-16 of the first, and no defined rotation.
    let collinear = d[1] <= 1e-12 * d[0];
    if rank < 2 || collinear || !d.iter().all(|value| value.is_finite()) {
        return Err(EvalError::Degenerate { points: n });
    }
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let rotation = u * s * v_t;
    let scale = if with_scale {
        (d[0] * s[(0, 0)] + d[1] * s[(1, 1)] + d[2] * s[(2, 2)]) / sigma_x
    } else {
        1.0
    };
    let translation = mean_y - rotation * mean_x * scale;
    Ok(Similarity {
        rotation,
        translation,
        scale,
    })
}

/// A singular value decomposition `M = U diag(σ) Vᵀ` of a 3x3 matrix, σ descending.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Svd3 {
    /// Left singular vectors (columns), orthonormal.
    pub u: Matrix3<f64>,
    /// Singular values, descending, non-negative.
    pub singular_values: Vector3<f64>,
    /// Right singular vectors, transposed (rows), orthonormal.
    pub v_t: Matrix3<f64>,
}

/// SVD of a 3x3 matrix by one-sided Jacobi rotations (Hestenes), accurate to a few ulps
/// also for rank-deficient matrices (planar point sets). nalgebra's 3x3 SVD goes through
/// the eigenvectors of MᵀM and loses about half the digits on such matrices, which matters
/// for a rank test and an evo-exact rotation. `None` for a non-finite matrix.
pub fn svd3(matrix: &Matrix3<f64>) -> Option<Svd3> {
    if !matrix.iter().all(|value| value.is_finite()) {
        return None;
    }
    let mut a = *matrix;
    let mut v = Matrix3::<f64>::identity();
    for _sweep in 0..100 {
        let mut rotated = false;
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            let alpha = a.column(p).norm_squared();
            let beta = a.column(q).norm_squared();
            let gamma = a.column(p).dot(&a.column(q));
            if gamma == 0.0 || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt() {
                continue;
            }
            rotated = true;
            let zeta = (beta - alpha) / (2.0 * gamma);
            let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
            let c = 1.0 / (1.0 + t * t).sqrt();
            let s = c * t;
            for m in [&mut a, &mut v] {
                for row in 0..3 {
                    let x = m[(row, p)];
                    let y = m[(row, q)];
                    m[(row, p)] = c * x - s * y;
                    m[(row, q)] = s * x + c * y;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let mut order = [0usize, 1, 2];
    let norms = [a.column(0).norm(), a.column(1).norm(), a.column(2).norm()];
    order.sort_by(|&i, &j| norms[j].total_cmp(&norms[i]));
    let singular_values = Vector3::new(norms[order[0]], norms[order[1]], norms[order[2]]);
    let mut u = Matrix3::zeros();
    let mut v_sorted = Matrix3::zeros();
    let tiny = f64::MIN_POSITIVE.sqrt();
    let mut defined = 0;
    for (k, &i) in order.iter().enumerate() {
        v_sorted.set_column(k, &v.column(i));
        if norms[i] > tiny && norms[i] > 1e-15 * norms[order[0]] {
            u.set_column(k, &(a.column(i) / norms[i]));
            defined += 1;
        }
    }
    // Complete U to an orthonormal basis where singular values vanish.
    if defined == 0 {
        u = Matrix3::identity();
    } else {
        if defined == 1 {
            let u0: Vector3<f64> = u.column(0).into();
            let axis = if u0.x.abs() < 0.6 {
                Vector3::x()
            } else if u0.y.abs() < 0.6 {
                Vector3::y()
            } else {
                Vector3::z()
            };
            let u1 = (axis - u0 * u0.dot(&axis)).normalize();
            u.set_column(1, &u1);
        }
        if defined <= 2 {
            let u0: Vector3<f64> = u.column(0).into();
            let u1: Vector3<f64> = u.column(1).into();
            u.set_column(2, &u0.cross(&u1).normalize());
        }
    }
    Some(Svd3 {
        u,
        singular_values,
        v_t: v_sorted.transpose(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    fn points() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.2, -0.3),
            Vector3::new(-0.4, 2.0, 0.5),
            Vector3::new(0.7, -1.1, 1.9),
            Vector3::new(2.2, 0.3, 0.8),
        ]
    }

    #[test]
    fn recovers_a_synthetic_similarity_exactly() {
        let rotation =
            Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.3, -1.0, 0.5)), 1.2)
                .into_inner();
        let translation = Vector3::new(0.5, -2.0, 3.0);
        let scale = 2.5;
        let x = points();
        let y: Vec<_> = x
            .iter()
            .map(|p| rotation * p * scale + translation)
            .collect();
        let sim = umeyama_alignment(&x, &y, true).expect("well-posed");
        assert!((sim.rotation - rotation).norm() < 1e-12);
        assert!((sim.translation - translation).norm() < 1e-12);
        assert!((sim.scale - scale).abs() < 1e-12);
        let y_rigid: Vec<_> = x.iter().map(|p| rotation * p + translation).collect();
        let rigid = umeyama_alignment(&x, &y_rigid, false).expect("well-posed");
        assert!((rigid.rotation - rotation).norm() < 1e-12);
        assert!((rigid.translation - translation).norm() < 1e-12);
        assert_eq!(rigid.scale, 1.0);
    }

    #[test]
    fn sign_fix_returns_a_rotation_for_a_reflected_point_set() {
        // y is a mirror image of x: the best orthogonal map is a reflection, Umeyama's sign
        // fix must still return a proper rotation (det = +1).
        let x = points();
        let y: Vec<_> = x.iter().map(|p| Vector3::new(p.x, p.y, -p.z)).collect();
        let sim = umeyama_alignment(&x, &y, true).expect("well-posed");
        assert!((sim.rotation.determinant() - 1.0).abs() < 1e-12);
        assert!((sim.rotation * sim.rotation.transpose() - Matrix3::identity()).norm() < 1e-12);
        // Without the fix U Vᵀ would be the reflection diag(1, 1, -1) itself.
        let reflection = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        assert!((sim.rotation - reflection).norm() > 0.5);
    }

    #[test]
    fn degenerate_point_sets_are_refused() {
        let same = vec![Vector3::new(1.0, 2.0, 3.0); 4];
        assert!(matches!(
            umeyama_alignment(&same, &same, false),
            Err(EvalError::Degenerate { points: 4 })
        ));
        let line: Vec<_> = (0..5).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            umeyama_alignment(&line, &line, true),
            Err(EvalError::Degenerate { .. })
        ));
        let two = &points()[..2];
        assert!(matches!(
            umeyama_alignment(two, two, false),
            Err(EvalError::TooFewPoses { available: 2 })
        ));
    }

    #[test]
    fn jacobi_svd_reconstructs_full_and_rank_deficient_matrices() {
        let mut seed = 7u64;
        let mut random = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for k in 0..3000 {
            let mut v = || Vector3::new(random(), random(), random());
            let m = match k % 4 {
                0 => {
                    Matrix3::from_fn(|_, _| 0.0)
                        + v() * v().transpose()
                        + v() * v().transpose()
                        + v() * v().transpose()
                }
                1 => v() * v().transpose() + v() * v().transpose(),
                2 => v() * v().transpose(),
                _ => v() * v().transpose() + v() * v().transpose() * 1e-9,
            };
            let svd = svd3(&m).expect("finite");
            let rebuilt = svd.u * Matrix3::from_diagonal(&svd.singular_values) * svd.v_t;
            assert!(
                (rebuilt - m).norm() <= 1e-14 * m.norm().max(1e-300),
                "case {k}"
            );
            assert!((svd.u.transpose() * svd.u - Matrix3::identity()).norm() < 1e-14);
            assert!((svd.v_t * svd.v_t.transpose() - Matrix3::identity()).norm() < 1e-14);
            let d = svd.singular_values;
            assert!(d[0] >= d[1] && d[1] >= d[2] && d[2] >= 0.0);
            if k % 4 == 1 {
                assert!(d[2] <= 1e-15 * d[0], "rank 2: {d:?}");
            }
        }
        assert!(svd3(&Matrix3::from_element(f64::NAN)).is_none());
        let zero = svd3(&Matrix3::zeros()).expect("finite");
        assert_eq!(zero.singular_values, Vector3::zeros());
    }

    #[test]
    fn planar_points_are_accepted() {
        let plane: Vec<_> = points()
            .iter()
            .map(|p| Vector3::new(p.x, p.y, 0.0))
            .collect();
        let sim = umeyama_alignment(&plane, &plane, false).expect("rank 2 is fine");
        assert!((sim.rotation - Matrix3::identity()).norm() < 1e-9);
    }
}
