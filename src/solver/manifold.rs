//! The Euclidean manifold ℝⁿ for parameter blocks with additive updates (points, intrinsics,
//! plain vectors). The Lie groups live in `lie.rs`.

use super::problem::Manifold;

/// ℝⁿ with `x ⊞ δ = x + δ`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Euclidean(pub usize);

impl Manifold for Euclidean {
    fn ambient_size(&self) -> usize {
        self.0
    }

    fn tangent_size(&self) -> usize {
        self.0
    }

    fn plus(&self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        for ((o, a), d) in out.iter_mut().zip(x).zip(delta) {
            *o = a + d;
        }
    }

    fn name(&self) -> &'static str {
        match self.0 {
            1 => "R1",
            2 => "R2",
            3 => "R3",
            4 => "R4",
            6 => "R6",
            9 => "R9",
            _ => "Rn",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plus_adds() {
        let m = Euclidean(3);
        let mut out = [0.0; 3];
        m.plus(&[1.0, 2.0, 3.0], &[0.5, -1.0, 2.0], &mut out);
        assert_eq!(out, [1.5, 1.0, 5.0]);
        assert_eq!(m.ambient_size(), 3);
        assert_eq!(m.tangent_size(), 3);
        assert_eq!(m.name(), "R3");
    }
}
