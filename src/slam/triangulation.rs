//! Linear (DLT) triangulation of a point seen in two views, as ORB-SLAM2's
//! `Initializer::Triangulate` and `LocalMapping::CreateNewMapPoints`, with the parallax and
//! reprojection checks both use, and the null-vector helper the other solvers share.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix3x4, Matrix4, Vector2, Vector3};

use crate::geometry::PinholeCamera;

/// The unit vector `x` minimising `‖A x‖` (right singular vector of the smallest singular
/// value; `A` is padded with zero rows so the full right basis exists). `None` when `A` has a
/// non-finite entry, no columns, or the SVD does not converge.
pub fn null_vector(a: &DMatrix<f64>) -> Option<DVector<f64>> {
    let columns = a.ncols();
    if columns == 0 || !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let padded = if a.nrows() < columns {
        let mut padded = DMatrix::zeros(columns, columns);
        padded.rows_mut(0, a.nrows()).copy_from(a);
        padded
    } else {
        a.clone()
    };
    let svd = padded.try_svd_unordered(false, true, f64::EPSILON, 1000)?;
    let v_t = svd.v_t?;
    let smallest = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(index, _)| index)?;
    Some(v_t.row(smallest).transpose())
}

/// `x > 0`, false for NaN (a readable form of the NaN-safe `!(x > 0.0)` checks).
pub fn is_positive(x: f64) -> bool {
    x > 0.0
}

/// The 3×4 projection matrix `K [R | t]` of a camera with pose `T_cw = (R, t)`.
pub fn projection_matrix(k: &Matrix3<f64>, r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix3x4<f64> {
    let mut rt = Matrix3x4::zeros();
    rt.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    rt.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
    k * rt
}

/// Linear triangulation (ORB-SLAM2's `Triangulate`): the point whose projections by `p1` and
/// `p2` are `x1` and `x2`, from the SVD of the 4×4 DLT system. The coordinates are in the frame
/// the projection matrices map from (pixels with `K[R|t]`, normalised coordinates with `[R|t]`).
/// `None` when the solution is at infinity or not finite.
pub fn triangulate(
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
    p1: &Matrix3x4<f64>,
    p2: &Matrix3x4<f64>,
) -> Option<Vector3<f64>> {
    let mut a = Matrix4::zeros();
    a.set_row(0, &(x1.x * p1.row(2) - p1.row(0)));
    a.set_row(1, &(x1.y * p1.row(2) - p1.row(1)));
    a.set_row(2, &(x2.x * p2.row(2) - p2.row(0)));
    a.set_row(3, &(x2.y * p2.row(2) - p2.row(1)));
    let a = DMatrix::from_iterator(4, 4, a.iter().copied());
    let x = null_vector(&a)?;
    let w = x[3];
    if w == 0.0 {
        return None;
    }
    let point = Vector3::new(x[0] / w, x[1] / w, x[2] / w);
    point.iter().all(|v| v.is_finite()).then_some(point)
}

/// Cosine of the parallax angle at `point` between the rays to the camera centres `center1`
/// and `center2` (1 for zero parallax). NaN when the point coincides with a centre.
pub fn parallax_cosine(
    point: &Vector3<f64>,
    center1: &Vector3<f64>,
    center2: &Vector3<f64>,
) -> f64 {
    let ray1 = point - center1;
    let ray2 = point - center2;
    ray1.dot(&ray2) / (ray1.norm() * ray2.norm())
}

/// Squared pixel distance between the projection of `point_camera` (camera coordinates) and
/// `pixel`; `None` when the point is not in front of the camera (`z ≤ 0`).
pub fn reprojection_error_squared(
    camera: &PinholeCamera,
    point_camera: &Vector3<f64>,
    pixel: &Vector2<f64>,
) -> Option<f64> {
    if point_camera.z <= 0.0 {
        return None;
    }
    let inv_z = 1.0 / point_camera.z;
    let u = camera.fx * point_camera.x * inv_z + camera.cx;
    let v = camera.fy * point_camera.y * inv_z + camera.cy;
    Some((u - pixel.x).powi(2) + (v - pixel.y).powi(2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn camera() -> PinholeCamera {
        PinholeCamera::new(500.0, 505.0, 320.0, 240.0)
    }

    #[test]
    fn triangulates_an_exact_point() {
        let cam = camera();
        let k = cam.matrix();
        let r = *nalgebra::Rotation3::from_euler_angles(0.02, -0.05, 0.01).matrix();
        let t = Vector3::new(-0.3, 0.05, 0.02);
        let p1 = projection_matrix(&k, &Matrix3::identity(), &Vector3::zeros());
        let p2 = projection_matrix(&k, &r, &t);
        let point = Vector3::new(0.4, -0.2, 3.0);
        let x1 = cam.project(&point).unwrap();
        let x2 = cam.project(&(r * point + t)).unwrap();
        let estimate = triangulate(&x1, &x2, &p1, &p2).unwrap();
        assert_relative_eq!(estimate, point, epsilon = 1e-9);
        assert!(reprojection_error_squared(&cam, &estimate, &x1).unwrap() < 1e-12);
        let center2 = -r.transpose() * t;
        let cos = parallax_cosine(&estimate, &Vector3::zeros(), &center2);
        assert!(cos < 0.999 && cos > 0.99, "{cos}");
    }

    #[test]
    fn behind_the_camera_has_no_reprojection_error() {
        let cam = camera();
        let err =
            reprojection_error_squared(&cam, &Vector3::new(0.0, 0.0, -1.0), &Vector2::zeros());
        assert!(err.is_none());
    }

    #[test]
    fn non_finite_input_gives_none() {
        let k = camera().matrix();
        let p = projection_matrix(&k, &Matrix3::identity(), &Vector3::zeros());
        let x = Vector2::new(f64::NAN, 1.0);
        assert!(triangulate(&x, &x, &p, &p).is_none());
    }

    #[test]
    fn null_vector_of_a_wide_matrix_is_in_its_kernel() {
        let a = DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 3.0, 0.0, 1.0, 1.0]);
        let x = null_vector(&a).unwrap();
        assert_relative_eq!((&a * &x).norm(), 0.0, epsilon = 1e-12);
        assert_relative_eq!(x.norm(), 1.0, epsilon = 1e-12);
    }
}
