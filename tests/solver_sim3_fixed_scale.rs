//! The fixed-scale `sim3` task with the native engine's Ceres schedules: the σ column of every
//! Jacobian is zero, so H has a zero row and column that only the damping fills. Each round
//! must converge (function tolerance) in a few iterations, at the cost real Ceres reaches on
//! the same input (104.137 in 9 iterations, `bench/backend_native_vs_ceres.md`); before the
//! dense Cholesky stopped applying its rank floor to damped systems, LM stalled at 104.343
//! after 200 iterations and dogleg failed.
use nalgebra::{Vector2, Vector3};
use slamopt::geometry::{Sim3, Vector7, SO3};
use slamopt::problems::sim3::{Intrinsics, Sim3Input, Sim3Maps, Sim3Match, Sim3Task};
use slamopt::problems::{Backend, Task, TaskControl, TaskKind, TaskSolverConfig};
use slamopt::rng::SeededRng;
use slamopt::solver::{Method, Schedule, Termination};

struct Rng(SeededRng);
impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self, sigma: f64) -> f64 {
        (0..12).map(|_| self.uniform(0.0, 1.0)).sum::<f64>() * sigma - 6.0 * sigma
    }
}

fn sim3_input(matches: usize, outliers: usize, scale: f64, seed: u64) -> Sim3Input {
    let mut rng = Rng(SeededRng::new(seed));
    let truth = Sim3::new(
        SO3::exp(&Vector3::new(0.05, -0.2, 0.03)),
        Vector3::new(0.3, -0.05, 0.2),
        scale,
    );
    let k = Intrinsics {
        fx: 517.3,
        fy: 516.5,
        cx: 318.6,
        cy: 255.3,
    };
    let mut list = Vec::new();
    for m in 0..matches {
        let p1 = Vector3::new(
            rng.uniform(-1.5, 1.5),
            rng.uniform(-1.0, 1.0),
            rng.uniform(2.0, 6.0),
        );
        let p2 = truth.inverse().transform_point(&p1);
        let (octave1, octave2) = (
            (rng.0.next_u64() % 8) as usize,
            (rng.0.next_u64() % 8) as usize,
        );
        let mut noise = |octave: usize| {
            let sigma = 1.2f64.powi(octave as i32);
            Vector2::new(rng.normal(sigma), rng.normal(sigma))
        };
        let mut x1 = k.project(&p1) + noise(octave1);
        let x2 = k.project(&p2) + noise(octave2);
        if m < outliers {
            x1 = Vector2::new(rng.uniform(0.0, 640.0), rng.uniform(0.0, 480.0));
        }
        list.push(Sim3Match {
            p1: p1.into(),
            p2: p2.into(),
            x1: x1.into(),
            octave1,
            x2: x2.into(),
            octave2,
        });
    }
    let start = Sim3::exp(&Vector7::from_column_slice(&[
        0.03,
        -0.02,
        0.04,
        0.05,
        0.04,
        -0.06,
        if scale == 1.0 { 0.0 } else { 0.08 },
    ])) * truth;
    Sim3Input {
        k1: k,
        k2: k,
        s12: start.to_storage(),
        fix_scale: scale == 1.0,
        matches: list,
        inv_sigma2: (0..8).map(|level| 1.2f64.powi(-2 * level)).collect(),
        th2: 10.0,
        sim3_maps: Sim3Maps::G2o,
    }
}

#[test]
fn fixed_scale_sim3_converges_with_every_ceres_method() {
    let mut costs = Vec::new();
    for method in [
        Method::LevenbergMarquardt,
        Method::Dogleg,
        Method::SubspaceDogleg,
    ] {
        let input = sim3_input(60, 4, 1.0, 3);
        let config = TaskSolverConfig {
            backend: Backend::Native,
            iterations: Some(vec![200; TaskKind::Sim3.default_iterations().len()]),
            function_tolerance: Some(1e-14),
            gradient_tolerance: Some(1e-14),
            parameter_tolerance: Some(1e-14),
            ..TaskSolverConfig::with_method(method, Schedule::Ceres)
        };
        let (output, report) =
            Sim3Task::solve(&input, &config, &TaskControl::default()).expect("solves");
        for round in &report.rounds {
            assert_eq!(
                round.termination,
                Termination::FunctionTolerance,
                "{method}: {report:?}"
            );
            assert!(
                round.iterations <= 20,
                "{method}: {} iterations",
                round.iterations
            );
        }
        assert_eq!(Sim3::from_storage(&output.s12).scale(), 1.0);
        assert!(
            (report.final_cost - 104.1368).abs() < 1e-3,
            "{method}: {}",
            report.final_cost
        );
        costs.push(report.final_cost);
    }
    assert!(costs
        .iter()
        .all(|c| (c - costs[0]).abs() <= 1e-9 * costs[0]));
}
