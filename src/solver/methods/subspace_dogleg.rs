//! Ceres' subspace dogleg (Byrd–Schnabel): minimise the quadratic model over the
//! two-dimensional subspace span{g, z_GN} inside the trust region. The boundary problem
//! `min ½xᵀBx + ĝᵀx, ‖x‖ = Δ` is solved through its Lagrange multiplier y, a root of a quartic
//! found as the eigenvalues of the companion matrix; every real root gives a candidate
//! `x = −(B + yI)⁻¹ĝ` projected onto the circle and the lowest model value wins. A KKT check
//! (cosine between −x and Bx + ĝ at least 0.99) guards the result; on failure the caller falls
//! back to the traditional dogleg step. Rank 1 (g ∥ z_GN): step along −g to the boundary.
//!
//! Only with the `ceres` schedule (as in Ceres).

use nalgebra::{Matrix2, Matrix4, Vector2};

use super::Engine;

const KKT_COSINE_THRESHOLD: f64 = 0.99;
const RANK_TOLERANCE: f64 = 1e-10;

/// The 2-D model at one linearisation (all vectors in z-space).
#[derive(Debug, Clone)]
pub(crate) struct Subspace {
    basis: Vec<Vec<f64>>,
    hessian: Matrix2<f64>,
    gradient: Vector2<f64>,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl Subspace {
    /// Builds the orthonormal basis (pivoted Gram-Schmidt, the 2-column QR) and the projected
    /// model. `None` when both vectors vanish (rank 0).
    pub fn build(
        engine: &mut Engine<'_, '_, '_, '_>,
        w: &[f64],
        gradient_z: &[f64],
        gauss_newton_z: &[f64],
    ) -> Option<Self> {
        let (ng, nz) = (
            dot(gradient_z, gradient_z).sqrt(),
            dot(gauss_newton_z, gauss_newton_z).sqrt(),
        );
        let (first, second, n_first, n_second) = if ng >= nz {
            (gradient_z, gauss_newton_z, ng, nz)
        } else {
            (gauss_newton_z, gradient_z, nz, ng)
        };
        if n_first == 0.0 || !n_first.is_finite() {
            return None;
        }
        let u1: Vec<f64> = first.iter().map(|v| v / n_first).collect();
        let projection = dot(&u1, second);
        let residual: Vec<f64> = second
            .iter()
            .zip(&u1)
            .map(|(s, u)| s - projection * u)
            .collect();
        let n_residual = dot(&residual, &residual).sqrt();
        let mut basis = vec![u1];
        if n_residual > RANK_TOLERANCE * n_first.max(n_second) {
            basis.push(residual.iter().map(|v| v / n_residual).collect());
        }
        // B = Uᵀ W⁻¹ H W⁻¹ U, ĝ = Uᵀ g_z
        let n = w.len();
        let mut scaled = vec![vec![0.0; n]; basis.len()];
        let mut products = vec![vec![0.0; n]; basis.len()];
        for (k, u) in basis.iter().enumerate() {
            for j in 0..n {
                scaled[k][j] = u[j] / w[j];
            }
            engine.lin.hessian.multiply(&scaled[k], &mut products[k]);
        }
        let mut hessian = Matrix2::zeros();
        let mut gradient = Vector2::zeros();
        for a in 0..basis.len() {
            gradient[a] = dot(&basis[a], gradient_z);
            for b in 0..basis.len() {
                hessian[(a, b)] = dot(&scaled[a], &products[b]);
            }
        }
        let sym = 0.5 * (hessian[(0, 1)] + hessian[(1, 0)]);
        hessian[(0, 1)] = sym;
        hessian[(1, 0)] = sym;
        Some(Self {
            basis,
            hessian,
            gradient,
        })
    }

    /// Rank of the subspace (1 or 2).
    pub fn rank(&self) -> usize {
        self.basis.len()
    }

    /// The boundary step in z for radius Δ into `out`; `false` asks for the traditional
    /// fallback.
    pub fn step(&self, radius: f64, gradient_z: &[f64], out: &mut [f64]) -> bool {
        if self.rank() == 1 {
            let ng = dot(gradient_z, gradient_z).sqrt();
            if ng == 0.0 {
                return false;
            }
            for (o, g) in out.iter_mut().zip(gradient_z) {
                *o = -radius * g / ng;
            }
            return true;
        }
        let Some(x) = minimize_on_circle(&self.hessian, &self.gradient, radius) else {
            return false;
        };
        let grad = self.hessian * x + self.gradient;
        let cosine = -x.dot(&grad) / (x.norm() * grad.norm());
        if cosine.is_nan() || cosine < KKT_COSINE_THRESHOLD {
            return false;
        }
        for (j, o) in out.iter_mut().enumerate() {
            *o = x[0] * self.basis[0][j] + x[1] * self.basis[1][j];
        }
        true
    }
}

/// Minimises `½xᵀBx + gᵀx` subject to `‖x‖ = r` through the quartic in the Lagrange
/// multiplier. `None` when no real root gives a solvable system.
pub(crate) fn minimize_on_circle(
    b: &Matrix2<f64>,
    g: &Vector2<f64>,
    r: f64,
) -> Option<Vector2<f64>> {
    let trace = b[(0, 0)] + b[(1, 1)];
    let det = b[(0, 0)] * b[(1, 1)] - b[(0, 1)] * b[(1, 0)];
    let adj = Matrix2::new(b[(1, 1)], -b[(0, 1)], -b[(1, 0)], b[(0, 0)]);
    let adj_g = adj * g;
    let r2 = r * r;
    let a4 = r2;
    let a3 = 2.0 * r2 * trace;
    let a2 = r2 * (trace * trace + 2.0 * det) - g.dot(g);
    let a1 = 2.0 * r2 * det * trace - 2.0 * g.dot(&adj_g);
    let a0 = r2 * det * det - adj_g.dot(&adj_g);
    let companion = Matrix4::new(
        -a3 / a4,
        -a2 / a4,
        -a1 / a4,
        -a0 / a4,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
    );
    if !companion.iter().all(|v| v.is_finite()) {
        return None;
    }
    let roots = companion.complex_eigenvalues();
    let mut best: Option<(f64, Vector2<f64>)> = None;
    for root in roots.iter() {
        let y = root.re;
        let m = b + Matrix2::identity() * y;
        let Some(inverse) = m.try_inverse() else {
            continue;
        };
        let mut x = -(inverse * g);
        let norm = x.norm();
        if norm.is_nan() || norm <= 0.0 || !norm.is_finite() {
            continue;
        }
        x *= r / norm;
        let value = g.dot(&x) + 0.5 * x.dot(&(b * x));
        if best.as_ref().is_none_or(|(v, _)| value < *v) {
            best = Some((value, x));
        }
    }
    best.map(|(_, x)| x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_minimum_matches_brute_force() {
        let cases = [
            (
                Matrix2::new(2.0, 0.3, 0.3, 1.0),
                Vector2::new(1.0, -2.0),
                0.5,
            ),
            (
                Matrix2::new(5.0, -1.0, -1.0, 0.2),
                Vector2::new(-0.3, 0.8),
                1.5,
            ),
            (
                Matrix2::new(1.0, 0.0, 0.0, 1.0),
                Vector2::new(3.0, 4.0),
                1.0,
            ),
        ];
        for (b, g, r) in cases {
            let x = minimize_on_circle(&b, &g, r).expect("a minimum");
            assert!((x.norm() - r).abs() < 1e-9);
            let model = |x: &Vector2<f64>| g.dot(x) + 0.5 * x.dot(&(b * x));
            let mut best = f64::INFINITY;
            for k in 0..100_000 {
                let t = k as f64 / 100_000.0 * std::f64::consts::TAU;
                best = best.min(model(&Vector2::new(r * t.cos(), r * t.sin())));
            }
            assert!(model(&x) <= best + 1e-8, "{} vs {}", model(&x), best);
        }
    }
}
