//! Camera models: the pinhole projection with its Jacobian, OpenCV's radial-tangential
//! ("plumb bob") distortion with `cv::undistortPoints`' iterative inverse, and the rectified
//! stereo / RGB-D projection `[u, v, u − bf/z]` of ORB-SLAM2.
//!
//! All points are in the camera frame (`z` forward, `x` right, `y` down); pixels are `(u, v)`.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};

use super::GeometryError;

/// A pinhole camera `u = fx x/z + cx`, `v = fy y/z + cy` (intrinsics in pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    /// Focal length along `u`, in pixels.
    pub fx: f64,
    /// Focal length along `v`, in pixels.
    pub fy: f64,
    /// Principal point `u` coordinate, in pixels.
    pub cx: f64,
    /// Principal point `v` coordinate, in pixels.
    pub cy: f64,
}

impl PinholeCamera {
    /// A camera with the given intrinsics (unchecked; see [`PinholeCamera::try_new`]).
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { fx, fy, cx, cy }
    }

    /// A camera with checked intrinsics: all finite, focal lengths strictly positive.
    pub fn try_new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self, GeometryError> {
        for (field, value) in [("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)] {
            if !value.is_finite() {
                return Err(GeometryError::InvalidIntrinsic {
                    field,
                    value,
                    reason: "not finite",
                });
            }
        }
        for (field, value) in [("fx", fx), ("fy", fy)] {
            if value <= 0.0 {
                return Err(GeometryError::InvalidIntrinsic {
                    field,
                    value,
                    reason: "a focal length must be > 0",
                });
            }
        }
        Ok(Self::new(fx, fy, cx, cy))
    }

    /// The calibration matrix `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a camera-frame point to pixels; `None` when it is not in front (`z <= 0`, or NaN).
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        // Written so that a NaN depth is rejected too.
        if p.z.is_nan() || p.z <= 0.0 {
            return None;
        }
        let inverse_z = 1.0 / p.z;
        Some(Vector2::new(
            self.fx * p.x * inverse_z + self.cx,
            self.fy * p.y * inverse_z + self.cy,
        ))
    }

    /// The camera-frame point at pixel `(u, v)` with depth `z = depth`.
    pub fn unproject(&self, u: f64, v: f64, depth: f64) -> Vector3<f64> {
        Vector3::new(
            (u - self.cx) / self.fx * depth,
            (v - self.cy) / self.fy * depth,
            depth,
        )
    }

    /// The Jacobian `∂(u, v)/∂p = [[fx/z, 0, −fx x/z²], [0, fy/z, −fy y/z²]]` of
    /// [`PinholeCamera::project`] (ORB-SLAM2's edges use its negative, as `e = z_obs − π(p)`).
    pub fn projection_jacobian(&self, p: &Vector3<f64>) -> Matrix2x3<f64> {
        let inverse_z = 1.0 / p.z;
        let inverse_z2 = inverse_z * inverse_z;
        Matrix2x3::new(
            self.fx * inverse_z,
            0.0,
            -self.fx * p.x * inverse_z2,
            0.0,
            self.fy * inverse_z,
            -self.fy * p.y * inverse_z2,
        )
    }

    /// Pixel to normalised image coordinates `((u − cx)/fx, (v − cy)/fy)`.
    pub fn normalize(&self, pixel: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy)
    }

    /// Normalised image coordinates to pixels `(fx x + cx, fy y + cy)`.
    pub fn denormalize(&self, normalized: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(
            self.fx * normalized.x + self.cx,
            self.fy * normalized.y + self.cy,
        )
    }
}

/// OpenCV's radial-tangential distortion with coefficients `[k1, k2, p1, p2, k3]` (the order of
/// ORB-SLAM2's settings files and of `cv::undistortPoints`' `distCoeffs`).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct RadTan {
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
}

impl RadTan {
    /// Iterations of `cv::undistortPoints` with its default criteria
    /// (`TermCriteria(COUNT, 5, 0.01)`: exactly 5 fixed-point iterations, no convergence test).
    pub const OPENCV_UNDISTORT_ITERATIONS: usize = 5;

    /// The coefficients `[k1, k2, p1, p2, k3]`.
    pub fn new(k1: f64, k2: f64, p1: f64, p2: f64, k3: f64) -> Self {
        Self { k1, k2, p1, p2, k3 }
    }

    /// True when all coefficients are zero (ORB-SLAM2 then skips undistortion).
    pub fn is_zero(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
            .iter()
            .all(|&c| c == 0.0)
    }

    /// Distorts normalised coordinates (as `cv::projectPoints`): with `r² = x² + y²` and
    /// `ρ = 1 + k1 r² + k2 r⁴ + k3 r⁶`,
    /// `x_d = x ρ + 2 p1 x y + p2 (r² + 2x²)`, `y_d = y ρ + p1 (r² + 2y²) + 2 p2 x y`.
    pub fn distort(&self, normalized: &Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (normalized.x, normalized.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// The Jacobian `∂x_d/∂x` of [`RadTan::distort`] (2×2).
    pub fn distortion_jacobian(&self, normalized: &Vector2<f64>) -> Matrix2<f64> {
        let (x, y) = (normalized.x, normalized.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // dρ/dr² = k1 + 2 k2 r² + 3 k3 r⁴, and dr²/dx = 2x.
        let radial_slope = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2);
        let dxd_dx = radial + 2.0 * x * x * radial_slope + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
        let dxd_dy = 2.0 * x * y * radial_slope + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyd_dx = 2.0 * x * y * radial_slope + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyd_dy = radial + 2.0 * y * y * radial_slope + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
        Matrix2::new(dxd_dx, dxd_dy, dyd_dx, dyd_dy)
    }

    /// Inverts [`RadTan::distort`] on normalised coordinates like `cv::undistortPoints` with its
    /// default criteria: [`RadTan::OPENCV_UNDISTORT_ITERATIONS`] (5) fixed-point iterations
    /// `x ← (x_d − δ(x)) / ρ(x)` from `x = x_d`. Not converged for strong distortion near the
    /// image corners (≈ 0.3 px left for EuRoC's corners); see
    /// [`RadTan::undistort_normalized_iterations`].
    pub fn undistort_normalized(&self, distorted: &Vector2<f64>) -> Vector2<f64> {
        self.undistort_normalized_iterations(distorted, Self::OPENCV_UNDISTORT_ITERATIONS)
    }

    /// The fixed-point iteration of [`RadTan::undistort_normalized`] with a chosen number of
    /// iterations. As OpenCV ≥ 4 does, a negative inverse radial factor (the iteration has left
    /// the region where the model is invertible) stops it and returns the distorted input.
    pub fn undistort_normalized_iterations(
        &self,
        distorted: &Vector2<f64>,
        iterations: usize,
    ) -> Vector2<f64> {
        let (x0, y0) = (distorted.x, distorted.y);
        let (mut x, mut y) = (x0, y0);
        for _ in 0..iterations {
            let r2 = x * x + y * y;
            let inverse_radial = 1.0 / (1.0 + ((self.k3 * r2 + self.k2) * r2 + self.k1) * r2);
            if inverse_radial < 0.0 {
                return *distorted;
            }
            let delta_x = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let delta_y = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            x = (x0 - delta_x) * inverse_radial;
            y = (y0 - delta_y) * inverse_radial;
        }
        Vector2::new(x, y)
    }

    /// Undistorts a pixel like ORB-SLAM2's `cv::undistortPoints(p, K, D, Mat(), K)`: normalise
    /// with `camera`, run [`RadTan::undistort_normalized`] (5 iterations), map back with the same
    /// `camera`. (ORB-SLAM2 passes the points as `float`; this works in `f64`.)
    pub fn undistort_point(&self, camera: &PinholeCamera, pixel: &Vector2<f64>) -> Vector2<f64> {
        camera.denormalize(&self.undistort_normalized(&camera.normalize(pixel)))
    }

    /// Distorts an ideal (undistorted) pixel: the forward model of [`RadTan::undistort_point`].
    pub fn distort_point(&self, camera: &PinholeCamera, pixel: &Vector2<f64>) -> Vector2<f64> {
        camera.denormalize(&self.distort(&camera.normalize(pixel)))
    }
}

/// A rectified stereo (or RGB-D with a virtual baseline) camera: a pinhole camera plus
/// `bf = baseline × fx`, projecting to `[u, v, u − bf/z]` (ORB-SLAM2's stereo observation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoCamera {
    /// The left camera.
    pub pinhole: PinholeCamera,
    /// Baseline times `fx`, in pixel·metres (`Camera.bf` in ORB-SLAM2 settings).
    pub bf: f64,
}

impl StereoCamera {
    /// A stereo camera from the left pinhole camera and `bf`.
    pub fn new(pinhole: PinholeCamera, bf: f64) -> Self {
        Self { pinhole, bf }
    }

    /// The baseline `bf / fx` in metres.
    pub fn baseline(&self) -> f64 {
        self.bf / self.pinhole.fx
    }

    /// Projects to `[u, v, u_R]` with `u_R = u − bf/z`; `None` when `z <= 0` (or NaN).
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector3<f64>> {
        let left = self.pinhole.project(p)?;
        Some(Vector3::new(left.x, left.y, left.x - self.bf / p.z))
    }

    /// The Jacobian `∂[u, v, u_R]/∂p`: the pinhole rows, and row 3 = row 1 + `[0, 0, bf/z²]`.
    pub fn projection_jacobian(&self, p: &Vector3<f64>) -> Matrix3<f64> {
        let pinhole = self.pinhole.projection_jacobian(p);
        let mut jacobian = Matrix3::zeros();
        jacobian.fixed_view_mut::<2, 3>(0, 0).copy_from(&pinhole);
        jacobian.set_row(2, &pinhole.row(0));
        jacobian[(2, 2)] += self.bf / (p.z * p.z);
        jacobian
    }

    /// The right-image `u` of a left pixel `u` at depth `z`: `u − bf/z` (ORB-SLAM2's
    /// `ComputeStereoFromRGBD`).
    pub fn right_u(&self, u: f64, depth: f64) -> f64 {
        u - self.bf / depth
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// ORB-SLAM2's `TUM1.yaml` calibration.
    fn tum1() -> (PinholeCamera, RadTan) {
        (
            PinholeCamera::new(517.306408, 516.469215, 318.643040, 255.313989),
            RadTan::new(0.262383, -0.953104, -0.005358, 0.002628, 1.163314),
        )
    }

    /// EuRoC `cam0/sensor.yaml` calibration.
    fn euroc() -> (PinholeCamera, RadTan) {
        (
            PinholeCamera::new(458.654, 457.296, 367.215, 248.375),
            RadTan::new(-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0),
        )
    }

    const PIXELS: [(f64, f64); 5] = [
        (10.0, 15.0),
        (320.0, 240.0),
        (600.0, 30.0),
        (100.0, 460.0),
        (639.0, 479.0),
    ];

    #[test]
    fn pinhole_by_hand() {
        let camera = PinholeCamera::new(500.0, 400.0, 320.0, 240.0);
        let p = Vector3::new(0.2, -0.1, 2.0);
        let pixel = camera.project(&p).expect("point is in front");
        assert!((pixel - Vector2::new(370.0, 220.0)).amax() < 1e-12);
        assert_eq!(camera.project(&Vector3::new(0.0, 0.0, 0.0)), None);
        assert_eq!(camera.project(&Vector3::new(1.0, 0.0, -1.0)), None);
        assert_eq!(camera.project(&Vector3::new(1.0, 0.0, f64::NAN)), None);
        let back = camera.unproject(370.0, 220.0, 2.0);
        assert!((back - p).amax() < 1e-15);
        assert_eq!(
            camera.matrix() * Vector3::new(0.1, -0.05, 1.0),
            Vector3::new(370.0, 220.0, 1.0)
        );
    }

    #[test]
    fn try_new_rejects_bad_intrinsics() {
        assert!(PinholeCamera::try_new(500.0, 500.0, 320.0, 240.0).is_ok());
        assert!(matches!(
            PinholeCamera::try_new(0.0, 500.0, 320.0, 240.0),
            Err(GeometryError::InvalidIntrinsic { field: "fx", .. })
        ));
        assert!(matches!(
            PinholeCamera::try_new(500.0, 500.0, f64::NAN, 240.0),
            Err(GeometryError::InvalidIntrinsic { field: "cx", .. })
        ));
    }

    #[test]
    fn stereo_by_hand() {
        // TUM RGB-D: bf = 40, so at 2 m depth the virtual right image is 20 px to the left.
        let stereo = StereoCamera::new(tum1().0, 40.0);
        let p = Vector3::new(0.1, 0.2, 2.0);
        let obs = stereo.project(&p).expect("point is in front");
        let left = stereo.pinhole.project(&p).expect("point is in front");
        assert_eq!(obs.xy(), left);
        assert!((obs.z - (left.x - 20.0)).abs() < 1e-12);
        assert!((stereo.right_u(left.x, 2.0) - obs.z).abs() < 1e-12);
        assert!((stereo.baseline() - 40.0 / 517.306408).abs() < 1e-15);
        assert_eq!(stereo.project(&Vector3::new(0.1, 0.2, -2.0)), None);
    }

    #[test]
    fn distort_matches_opencv_project_points() {
        // cv2.projectPoints(points, 0, 0, I, D) with OpenCV 5.1.0 (opencv-python-headless).
        let cases = [
            (
                tum1().1,
                [
                    ((0.1, -0.2), (0.101_486_460_425_000_01, -0.202_978_020_85)),
                    (
                        (-0.5, 0.35),
                        (-0.508_639_967_979_578_1, 0.354_737_373_585_704_6),
                    ),
                    (
                        (0.6, 0.45),
                        (0.632_317_454_355_468_7, 0.470_115_528_266_601_5),
                    ),
                ],
            ),
            (
                euroc().1,
                [
                    ((0.1, -0.2), (0.098_594_938_927_298, -0.197_178_436_483_456)),
                    (
                        (-0.5, 0.35),
                        (-0.452_398_765_290_147_3, 0.316_755_842_057_100_6),
                    ),
                    (
                        (0.6, 0.45),
                        (0.518_517_564_667_683_1, 0.388_989_634_981_890_43),
                    ),
                ],
            ),
        ];
        for (distortion, points) in cases {
            for ((x, y), (xd, yd)) in points {
                let got = distortion.distort(&Vector2::new(x, y));
                assert!(
                    (got - Vector2::new(xd, yd)).amax() < 1e-15,
                    "{got} vs ({xd}, {yd})"
                );
            }
        }
    }

    #[test]
    fn undistort_point_matches_opencv_undistort_points() {
        // cv2.undistortPoints(pixels, K, D, None, K) with OpenCV 5.1.0 (default criteria: 5
        // iterations).
        let tum1_expected = [
            (22.562_701_100_976_37, 26.699_098_615_556_41),
            (319.998_034_700_172_7, 240.011_059_240_150_44),
            (589.091_501_216_705_2, 39.460_068_852_858_03),
            (103.467_076_265_997_6, 457.232_574_860_662_1),
            (625.297_649_965_902, 471.309_563_986_064_3),
        ];
        let euroc_expected = [
            (-118.432_617_794_953_61, -69.088_440_666_459_97),
            (319.852_156_202_706_57, 239.972_814_312_015_3),
            (644.353_553_357_46, -11.686_603_723_794_235),
            (39.787_152_872_419_426, 507.590_092_757_854),
            (707.664_679_741_072, 537.169_050_105_321),
        ];
        for ((camera, distortion), expected) in [(tum1(), tum1_expected), (euroc(), euroc_expected)]
        {
            for ((u, v), (eu, ev)) in PIXELS.iter().zip(expected) {
                let got = distortion.undistort_point(&camera, &Vector2::new(*u, *v));
                assert!(
                    (got - Vector2::new(eu, ev)).amax() < 1e-9,
                    "({u}, {v}) -> {got}, OpenCV ({eu}, {ev})"
                );
            }
        }
    }

    #[test]
    fn five_iterations_leave_a_corner_error_that_more_iterations_remove() {
        // OpenCV 5.1.0 with TermCriteria(COUNT, 200, 0): EuRoC pixel (639, 479) converges to
        // (707.9750614878483, 537.431817181706), 0.3 px from the 5-iteration answer.
        let (camera, distortion) = euroc();
        let pixel = Vector2::new(639.0, 479.0);
        let converged_opencv = Vector2::new(707.975_061_487_848_3, 537.431_817_181_706);
        let five = distortion.undistort_point(&camera, &pixel);
        let many = camera.denormalize(
            &distortion.undistort_normalized_iterations(&camera.normalize(&pixel), 200),
        );
        assert!((many - converged_opencv).amax() < 1e-9);
        assert!((five - converged_opencv).norm() > 0.25);
        // The converged point re-distorts onto the input pixel.
        assert!((distortion.distort_point(&camera, &many) - pixel).amax() < 1e-9);
    }

    #[test]
    fn zero_distortion_is_the_identity() {
        let none = RadTan::default();
        assert!(none.is_zero());
        assert!(!tum1().1.is_zero());
        let p = Vector2::new(0.3, -0.2);
        assert_eq!(none.distort(&p), p);
        assert_eq!(none.undistort_normalized(&p), p);
    }

    fn in_front_point() -> impl Strategy<Value = Vector3<f64>> {
        (-3.0..3.0f64, -3.0..3.0f64, 0.2..20.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    proptest! {
        #[test]
        fn unproject_inverts_project(p in in_front_point()) {
            let (camera, _) = tum1();
            let pixel = camera.project(&p).expect("z > 0");
            let back = camera.unproject(pixel.x, pixel.y, p.z);
            prop_assert!((back - p).amax() < 1e-12 * (1.0 + p.amax()));
        }

        #[test]
        fn projection_jacobians_match_finite_differences(p in in_front_point()) {
            let stereo = StereoCamera::new(tum1().0, 40.0);
            let pinhole_jacobian = stereo.pinhole.projection_jacobian(&p);
            let stereo_jacobian = stereo.projection_jacobian(&p);
            let h = 1e-6 * p.z;
            for k in 0..3 {
                let e = Vector3::ith(k, h);
                let plus = stereo.project(&(p + e)).expect("z stays > 0");
                let minus = stereo.project(&(p - e)).expect("z stays > 0");
                let numeric = (plus - minus) / (2.0 * h);
                let scale = 1.0 + stereo_jacobian.column(k).amax();
                prop_assert!((numeric - stereo_jacobian.column(k)).amax() < 1e-6 * scale);
                prop_assert!((numeric.xy() - pinhole_jacobian.column(k)).amax() < 1e-6 * scale);
            }
        }

        #[test]
        fn distortion_jacobian_matches_finite_differences(x in -0.6..0.6f64, y in -0.5..0.5f64) {
            for distortion in [tum1().1, euroc().1] {
                let p = Vector2::new(x, y);
                let analytic = distortion.distortion_jacobian(&p);
                let h = 1e-7;
                for k in 0..2 {
                    let e = Vector2::ith(k, h);
                    let numeric = (distortion.distort(&(p + e)) - distortion.distort(&(p - e))) / (2.0 * h);
                    prop_assert!((numeric - analytic.column(k)).amax() < 1e-7);
                }
            }
        }

        #[test]
        fn undistort_inverts_distort_inside_the_image(u in 0.0..640.0f64, v in 0.0..480.0f64) {
            // Round trip on pixels of a 640×480 image: undistort (OpenCV's 5 iterations, then 50)
            // and re-distort onto the original pixel. On a 4-px grid the 5-iteration error peaks
            // at 0.142 px (TUM1) and 0.291 px (EuRoC) in the corners; 50 iterations reach 2.3e-13.
            for (camera, distortion) in [tum1(), euroc()] {
                let pixel = Vector2::new(u, v);
                let five = distortion.undistort_point(&camera, &pixel);
                let five_error = (distortion.distort_point(&camera, &five) - pixel).norm();
                prop_assert!(five_error < 0.35, "5 iterations: {five_error} px at ({u}, {v})");
                let fifty = camera.denormalize(
                    &distortion.undistort_normalized_iterations(&camera.normalize(&pixel), 50),
                );
                let fifty_error = (distortion.distort_point(&camera, &fifty) - pixel).norm();
                prop_assert!(fifty_error < 1e-9, "50 iterations: {fifty_error} px at ({u}, {v})");
            }
        }

        #[test]
        fn distort_then_undistort_round_trip(x in -0.5..0.5f64, y in -0.4..0.4f64) {
            for (_, distortion) in [tum1(), euroc()] {
                let p = Vector2::new(x, y);
                let back = distortion.undistort_normalized_iterations(&distortion.distort(&p), 100);
                prop_assert!((back - p).amax() < 1e-10, "{p} -> {back}");
            }
        }
    }
}
