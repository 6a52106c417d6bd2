//! Relative-pose residuals of pose-graph edges, with analytic Jacobians for the
//! left-multiplicative updates of [`crate::solver::lie`].
//!
//! For an edge i → j with measurement Z the relative error is `E = Z⁻¹·Xi⁻¹·Xj`. Perturbing
//! `Xj ← exp(δ)·Xj` gives `E ← E·exp(Ad(Xj⁻¹)·δ)` and perturbing `Xi ← exp(δ)·Xi` gives
//! `E ← E·exp(−Ad(Xj⁻¹)·δ)`, so every residual here has `J_i = −J_j = −D(E)·Ad(Xj⁻¹)`, where
//! `D(E)` is the derivative of the error vector under a right perturbation of E:
//!
//! | residual | error vector | D(E) |
//! |---|---|---|
//! | [`Se3LogBetween`] | `log(E) = [ω, υ]` (GTSAM `BetweenFactor<Pose3>`) | `J_r⁻¹(log E)` |
//! | [`Se3G2oBetween`] | `[t_E, q_E.xyz]`, q with w ≥ 0 (g2o `EdgeSE3`) | `[[0, R_E], [½(wI + [q.xyz]×), 0]]` |
//! | [`Se2LogBetween`] | `log(E) = [υx, υy, ω]` (GTSAM `BetweenFactor<Pose2>`) | `J_r⁻¹(log E)` |
//! | [`Se2G2oBetween`] | `[t_E, θ_E]` (g2o `EdgeSE2`) | `[[R_E, 0], [0, 1]]` |
//!
//! The SE(2) residuals can also be differentiated for the charts of the libraries they mirror
//! ([`Se2Chart`]): a chart step δ of a pose X is the left step `T(X)·δ`, so the Jacobians are
//! `J_j = M·T(Xj)` and `J_i = −M·T(Xi)` with the left-update `M = D(E)·Ad(Xj⁻¹)`.

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3};

use crate::geometry::se2::SE2;
use crate::geometry::{hat, SE3};
use crate::solver::{write_row_major, JacobianSlots, ResidualFunction};

/// Writes `J_j = m` and `J_i = −m` (row-major) into the requested slots.
fn write_jacobians<const N: usize>(
    jacobians: Option<JacobianSlots<'_, '_>>,
    m: &SMatrix<f64, N, N>,
) {
    let Some(slots) = jacobians else {
        return;
    };
    for (slot_index, slot) in slots.iter_mut().enumerate() {
        let Some(out) = slot.as_deref_mut() else {
            continue;
        };
        write_row_major(m, out);
        if slot_index == 0 {
            out[..N * N].iter_mut().for_each(|v| *v = -*v);
        }
    }
}

/// Writes `J_i = −m·T(Xi)` and `J_j = m·T(Xj)` (row-major) for the SE(2) chart `chart`.
fn write_se2_jacobians(
    jacobians: Option<JacobianSlots<'_, '_>>,
    m: &Matrix3<f64>,
    chart: Se2Chart,
    xi: &SE2,
    xj: &SE2,
) {
    match chart {
        Se2Chart::Left => write_jacobians(jacobians, m),
        Se2Chart::Right | Se2Chart::G2o => {
            let Some(slots) = jacobians else {
                return;
            };
            for (slot_index, slot) in slots.iter_mut().enumerate() {
                let Some(out) = slot.as_deref_mut() else {
                    continue;
                };
                if slot_index == 0 {
                    write_row_major(&(-m * chart.left_from_chart(xi)), out);
                } else {
                    write_row_major(&(m * chart.left_from_chart(xj)), out);
                }
            }
        }
    }
}

/// The update of the SE(2) poses the Jacobians of [`Se2LogBetween`] and [`Se2G2oBetween`]
/// are taken for (it must match the parameter blocks' manifold).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Se2Chart {
    /// `X ← exp(δ)·X` ([`crate::solver::lie::SE2Manifold`]).
    #[default]
    Left,
    /// `X ← X·exp(δ)` ([`crate::solver::lie::SE2RightManifold`], GTSAM's `Pose2::retract`).
    Right,
    /// `[x + δx, y + δy, θ + δθ]` ([`crate::solver::lie::SE2G2oManifold`], g2o's `VertexSE2`).
    G2o,
}

impl Se2Chart {
    /// `T(X)`: the left step equal (to first order) to the chart step δ at X.
    fn left_from_chart(self, x: &SE2) -> Matrix3<f64> {
        match self {
            Se2Chart::Left => Matrix3::identity(),
            // X·exp(δ) = exp(Ad(X)·δ)·X
            Se2Chart::Right => x.adjoint(),
            // exp([υ, ω])·X moves t by υ + ω·(−t_y, t_x), so υ = δt − δθ·(−t_y, t_x).
            Se2Chart::G2o => Matrix3::new(
                1.0,
                0.0,
                x.translation().y,
                0.0,
                1.0,
                -x.translation().x,
                0.0,
                0.0,
                1.0,
            ),
        }
    }
}

fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// SE(3) edge residual `log(Z⁻¹·Xi⁻¹·Xj)` in `[ω, υ]` order (GTSAM's `BetweenFactor<Pose3>`).
#[derive(Clone, Debug)]
pub struct Se3LogBetween {
    measurement_inverse: SE3,
}

impl Se3LogBetween {
    /// A residual for measurement Z (`T_ij`).
    pub fn new(measurement: &SE3) -> Self {
        Self {
            measurement_inverse: measurement.inverse(),
        }
    }
}

impl ResidualFunction for Se3LogBetween {
    fn residual_size(&self) -> usize {
        6
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let xi = SE3::from_storage(params[0]);
        let xj_inverse = SE3::from_storage(params[1]).inverse();
        let error = self.measurement_inverse * xi.inverse() * xj_inverse.inverse();
        let e = error.log();
        residual[..6].copy_from_slice(e.as_slice());
        if !all_finite(e.as_slice()) {
            return false;
        }
        if jacobians.is_some() {
            let jj = SE3::right_jacobian_inverse(&e) * xj_inverse.adjoint();
            write_jacobians(jacobians, &jj);
        }
        true
    }
}

/// SE(3) edge residual of g2o's `EdgeSE3`: `[t, q.xyz]` of `Z⁻¹·Xi⁻¹·Xj` with q.w ≥ 0.
#[derive(Clone, Debug)]
pub struct Se3G2oBetween {
    measurement_inverse: SE3,
}

impl Se3G2oBetween {
    /// A residual for measurement Z (`T_ij`).
    pub fn new(measurement: &SE3) -> Self {
        Self {
            measurement_inverse: measurement.inverse(),
        }
    }
}

impl ResidualFunction for Se3G2oBetween {
    fn residual_size(&self) -> usize {
        6
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let xi = SE3::from_storage(params[0]);
        let xj_inverse = SE3::from_storage(params[1]).inverse();
        let error = self.measurement_inverse * xi.inverse() * xj_inverse.inverse();
        let t = error.translation();
        let q = error.rotation().quaternion();
        let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
        let qv = Vector3::new(q.i, q.j, q.k) * sign;
        residual[..3].copy_from_slice(t.as_slice());
        residual[3..6].copy_from_slice(qv.as_slice());
        if !all_finite(&residual[..6]) {
            return false;
        }
        if jacobians.is_some() {
            // D(E) = [[0, R_E], [½(wI + [v]×), 0]] for rows [t; q], columns [ω; υ].
            let mut d = Matrix6::zeros();
            d.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&error.rotation().matrix());
            d.fixed_view_mut::<3, 3>(3, 0)
                .copy_from(&(0.5 * (Matrix3::identity() * (sign * q.w) + hat(&qv))));
            let jj = d * xj_inverse.adjoint();
            write_jacobians(jacobians, &jj);
        }
        true
    }
}

/// SE(2) edge residual `log(Z⁻¹·Xi⁻¹·Xj)` in `[υx, υy, ω]` order (GTSAM's
/// `BetweenFactor<Pose2>`, which uses the exact `Pose2::Logmap` in GTSAM 4.3).
#[derive(Clone, Debug)]
pub struct Se2LogBetween {
    measurement_inverse: SE2,
    chart: Se2Chart,
}

impl Se2LogBetween {
    /// A residual for measurement Z, Jacobians for the left update ([`Se2Chart::Left`]).
    pub fn new(measurement: &SE2) -> Self {
        Self::with_chart(measurement, Se2Chart::Left)
    }

    /// A residual for measurement Z with Jacobians for the poses' update `chart`.
    pub fn with_chart(measurement: &SE2, chart: Se2Chart) -> Self {
        Self {
            measurement_inverse: measurement.inverse(),
            chart,
        }
    }
}

impl ResidualFunction for Se2LogBetween {
    fn residual_size(&self) -> usize {
        3
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let xi = SE2::from_storage(params[0]);
        let xj_inverse = SE2::from_storage(params[1]).inverse();
        let error = self.measurement_inverse * xi.inverse() * xj_inverse.inverse();
        let (e, right_jacobian_inverse) = error.log_with_right_jacobian_inverse();
        residual[..3].copy_from_slice(e.as_slice());
        if !all_finite(e.as_slice()) {
            return false;
        }
        if jacobians.is_some() {
            let jj = right_jacobian_inverse * xj_inverse.adjoint();
            write_se2_jacobians(jacobians, &jj, self.chart, &xi, &xj_inverse.inverse());
        }
        true
    }
}

/// SE(2) edge residual of g2o's `EdgeSE2`: `[t_E, θ_E]` of `Z⁻¹·Xi⁻¹·Xj`, θ in (−π, π].
#[derive(Clone, Debug)]
pub struct Se2G2oBetween {
    measurement_inverse: SE2,
    chart: Se2Chart,
}

impl Se2G2oBetween {
    /// A residual for measurement Z, Jacobians for the left update ([`Se2Chart::Left`]).
    pub fn new(measurement: &SE2) -> Self {
        Self::with_chart(measurement, Se2Chart::Left)
    }

    /// A residual for measurement Z with Jacobians for the poses' update `chart`.
    pub fn with_chart(measurement: &SE2, chart: Se2Chart) -> Self {
        Self {
            measurement_inverse: measurement.inverse(),
            chart,
        }
    }
}

impl ResidualFunction for Se2G2oBetween {
    fn residual_size(&self) -> usize {
        3
    }

    fn evaluate(
        &self,
        params: &[&[f64]],
        residual: &mut [f64],
        jacobians: Option<JacobianSlots<'_, '_>>,
    ) -> bool {
        let xi = SE2::from_storage(params[0]);
        let xj_inverse = SE2::from_storage(params[1]).inverse();
        let error = self.measurement_inverse * xi.inverse() * xj_inverse.inverse();
        residual[..3].copy_from_slice(&error.to_storage());
        if !all_finite(&residual[..3]) {
            return false;
        }
        if jacobians.is_some() {
            let r = error.rotation_matrix();
            let d = Matrix3::new(
                r[(0, 0)],
                r[(0, 1)],
                0.0,
                r[(1, 0)],
                r[(1, 1)],
                0.0,
                0.0,
                0.0,
                1.0,
            );
            let jj = d * xj_inverse.adjoint();
            write_se2_jacobians(jacobians, &jj, self.chart, &xi, &xj_inverse.inverse());
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::lie::{SE2G2oManifold, SE2Manifold, SE2RightManifold, SE3Manifold};
    use crate::solver::Manifold;
    use nalgebra::{DMatrix, Vector2, Vector6};
    use proptest::prelude::*;

    /// Compares the analytic Jacobians with central differences on the manifold.
    fn check_jacobians(
        function: &dyn ResidualFunction,
        manifold: &dyn Manifold,
        xi: &[f64],
        xj: &[f64],
        tolerance: f64,
    ) -> Result<(), String> {
        let n = function.residual_size();
        let t = manifold.tangent_size();
        let mut residual = vec![0.0; n];
        let mut ji = vec![0.0; n * t];
        let mut jj = vec![0.0; n * t];
        {
            let mut slots = [Some(ji.as_mut_slice()), Some(jj.as_mut_slice())];
            if !function.evaluate(&[xi, xj], &mut residual, Some(&mut slots)) {
                return Err("evaluation failed".into());
            }
        }
        let h = 1e-6;
        for (block, analytic) in [(0usize, &ji), (1usize, &jj)] {
            let base = if block == 0 { xi } else { xj };
            let analytic = DMatrix::from_row_slice(n, t, analytic);
            let mut numeric = DMatrix::zeros(n, t);
            for k in 0..t {
                let mut delta = vec![0.0; t];
                let mut plus = vec![0.0; manifold.ambient_size()];
                let mut minus = plus.clone();
                delta[k] = h;
                manifold.plus(base, &delta, &mut plus);
                delta[k] = -h;
                manifold.plus(base, &delta, &mut minus);
                let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
                let (pi, pj) = if block == 0 {
                    (&plus[..], xj)
                } else {
                    (xi, &plus[..])
                };
                function.evaluate(&[pi, pj], &mut rp, None);
                let (mi, mj) = if block == 0 {
                    (&minus[..], xj)
                } else {
                    (xi, &minus[..])
                };
                function.evaluate(&[mi, mj], &mut rm, None);
                for r in 0..n {
                    numeric[(r, k)] = (rp[r] - rm[r]) / (2.0 * h);
                }
            }
            let diff = (&analytic - &numeric).abs().max();
            if diff > tolerance * (1.0 + numeric.abs().max()) {
                return Err(format!(
                    "block {block}: max |analytic − numeric| = {diff}\n{analytic}\n{numeric}"
                ));
            }
        }
        Ok(())
    }

    /// Every SE(2) chart with the manifold whose update it differentiates.
    fn se2_charts() -> [(Se2Chart, &'static dyn Manifold); 3] {
        [
            (Se2Chart::Left, &SE2Manifold),
            (Se2Chart::Right, &SE2RightManifold),
            (Se2Chart::G2o, &SE2G2oManifold),
        ]
    }

    fn se3_pose() -> impl Strategy<Value = SE3> {
        prop::array::uniform6(-1.5..1.5f64).prop_map(|v| {
            SE3::exp(&Vector6::new(
                v[0],
                v[1],
                v[2],
                3.0 * v[3],
                3.0 * v[4],
                3.0 * v[5],
            ))
        })
    }

    fn se2_pose() -> impl Strategy<Value = SE2> {
        (-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64)
            .prop_map(|(x, y, t)| SE2::new(t, Vector2::new(x, y)))
    }

    /// A measurement near the true relative pose (small residual) or far from it.
    fn near(x: &SE3, noise: &[f64; 6]) -> SE3 {
        *x * SE3::exp(&Vector6::from_column_slice(noise))
    }

    proptest! {
        #[test]
        fn se3_log_jacobians(xi in se3_pose(), xj in se3_pose(), noise in prop::array::uniform6(-0.5..0.5f64)) {
            let z = near(&(xi.inverse() * xj), &noise);
            let f = Se3LogBetween::new(&z);
            let r = check_jacobians(&f, &SE3Manifold, &xi.to_storage(), &xj.to_storage(), 1e-5);
            prop_assert!(r.is_ok(), "{:?}", r);
        }

        #[test]
        fn se3_g2o_jacobians(xi in se3_pose(), xj in se3_pose(), noise in prop::array::uniform6(-0.5..0.5f64)) {
            let z = near(&(xi.inverse() * xj), &noise);
            let f = Se3G2oBetween::new(&z);
            let r = check_jacobians(&f, &SE3Manifold, &xi.to_storage(), &xj.to_storage(), 1e-5);
            prop_assert!(r.is_ok(), "{:?}", r);
        }

        #[test]
        fn se2_log_jacobians(xi in se2_pose(), xj in se2_pose(), z in se2_pose()) {
            // Skip configurations where the error angle sits at the ±π cut.
            let e = (z.inverse() * xi.inverse() * xj).angle();
            prop_assume!(e.abs() < 3.0);
            for (chart, manifold) in se2_charts() {
                let f = Se2LogBetween::with_chart(&z, chart);
                let r = check_jacobians(&f, manifold, &xi.to_storage(), &xj.to_storage(), 1e-5);
                prop_assert!(r.is_ok(), "{:?}: {:?}", chart, r);
            }
        }

        #[test]
        fn se2_g2o_jacobians(xi in se2_pose(), xj in se2_pose(), z in se2_pose()) {
            let e = (z.inverse() * xi.inverse() * xj).angle();
            prop_assume!(e.abs() < 3.0);
            for (chart, manifold) in se2_charts() {
                let f = Se2G2oBetween::with_chart(&z, chart);
                let r = check_jacobians(&f, manifold, &xi.to_storage(), &xj.to_storage(), 1e-5);
                prop_assert!(r.is_ok(), "{:?}: {:?}", chart, r);
            }
        }

        #[test]
        fn geometry_se3_right_jacobian_inverse_matches_finite_differences(v in prop::array::uniform6(-1.0..1.0f64), scale in prop_oneof![Just(1.0), Just(1e-5)]) {
            let xi = Vector6::from_column_slice(&v) * scale;
            // exp(ξ)·exp(δ) = exp(ξ + J_r⁻¹ δ) to first order.
            let j_inv = SE3::right_jacobian_inverse(&xi);
            let base = SE3::exp(&xi);
            let h = 1e-6;
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let plus = (base * SE3::exp(&d)).log();
                let minus = (base * SE3::exp(&(-d))).log();
                let col = (plus - minus) / (2.0 * h);
                prop_assert!((col - j_inv.column(k)).norm() < 1e-6, "column {k}: {col} vs {}", j_inv.column(k));
            }
        }
    }

    #[test]
    fn zero_error_at_consistent_measurement() {
        let xi = SE3::exp(&Vector6::new(0.1, 0.2, 0.3, 1.0, -1.0, 0.5));
        let xj = SE3::exp(&Vector6::new(-0.3, 0.2, 0.1, 0.0, 2.0, -0.5));
        let z = xi.inverse() * xj;
        for f in [
            Box::new(Se3LogBetween::new(&z)) as Box<dyn ResidualFunction>,
            Box::new(Se3G2oBetween::new(&z)),
        ] {
            let mut r = [1.0; 6];
            assert!(f.evaluate(&[&xi.to_storage(), &xj.to_storage()], &mut r, None));
            assert!(r.iter().all(|v| v.abs() < 1e-12), "{r:?}");
        }
    }

    #[test]
    fn g2o_rotation_error_is_half_the_log_angle() {
        // For a pure small rotation error the quaternion vector part is ≈ ω/2.
        let z = SE3::identity();
        let xj = SE3::exp(&Vector6::new(0.0, 0.0, 0.02, 0.0, 0.0, 0.0));
        let x0 = SE3::identity().to_storage();
        let (mut log, mut g2o) = ([0.0; 6], [0.0; 6]);
        Se3LogBetween::new(&z).evaluate(&[&x0, &xj.to_storage()], &mut log, None);
        Se3G2oBetween::new(&z).evaluate(&[&x0, &xj.to_storage()], &mut g2o, None);
        assert!((log[2] - 0.02).abs() < 1e-12);
        assert!((g2o[5] - 0.01f64.sin()).abs() < 1e-12);
    }
}
