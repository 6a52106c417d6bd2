//! Times the NLLS engine on the pose graphs of `$SLAMOPT_DATA/posegraph` (Lie-log residuals,
//! GTSAM's convention) for every method/schedule, printing cost, iterations, termination and
//! the time split. Usage:
//! `cargo run --release --example solver_timing [FILE...] [--method M --schedule S --linear L]`

use std::path::PathBuf;

use slamopt::problems::posegraph::{read_g2o, ResidualConvention};
use slamopt::solver::{solve_simple, LinearSolverKind, Method, Schedule, SolverOptions};

fn main() -> anyhow::Result<()> {
    let root = std::env::var_os("SLAMOPT_DATA").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
        PathBuf::from,
    );
    let mut files = Vec::new();
    let mut configs = Vec::new();
    let mut linear = LinearSolverKind::SparseCholesky;
    let mut args = std::env::args().skip(1);
    let (mut method, mut schedule) = (None, None);
    let mut verbose = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--verbose" => verbose = true,
            "--method" => method = args.next().map(|m| m.parse::<Method>()).transpose()?,
            "--schedule" => schedule = args.next().map(|s| s.parse::<Schedule>()).transpose()?,
            "--linear" => {
                linear = args
                    .next()
                    .map(|s| s.parse::<LinearSolverKind>())
                    .transpose()?
                    .unwrap_or(linear)
            }
            _ => files.push(a),
        }
    }
    if files.is_empty() {
        files = ["sphere2500", "M3500", "city10000", "torus3D"]
            .map(String::from)
            .to_vec();
    }
    match (method, schedule) {
        (Some(m), Some(s)) => configs.push((m, s)),
        _ => {
            configs.extend([
                (Method::LevenbergMarquardt, Schedule::G2o),
                (Method::LevenbergMarquardt, Schedule::Ceres),
                (Method::Dogleg, Schedule::G2o),
                (Method::Dogleg, Schedule::Ceres),
                (Method::SubspaceDogleg, Schedule::Ceres),
                (Method::GaussNewton, Schedule::G2o),
            ]);
        }
    }
    for file in &files {
        let graph = read_g2o(&root.join("posegraph").join(format!("{file}.g2o")))?;
        {
            let built = graph.build_problem(ResidualConvention::Log)?;
            let lin = slamopt::solver::linearization::Linearizer::new(&built.problem);
            let mut lin = lin;
            let t = std::time::Instant::now();
            let mut sparse = slamopt::solver::linear::SparseCholesky::new(lin.structure())?;
            let analysis = t.elapsed();
            let mut x = vec![0.0; lin.ambient_dimension()];
            lin.gather(&built.problem, &mut x);
            let t = std::time::Instant::now();
            lin.linearize(&built.problem, &x);
            let linearize = t.elapsed();
            let damping = vec![1e-3; lin.tangent_dimension()];
            let mut best = f64::INFINITY;
            let mut best_solve = f64::INFINITY;
            let rhs = lin.gradient.clone();
            let mut out = rhs.clone();
            use slamopt::solver::linear::LinearSolver;
            for _ in 0..8 {
                let t = std::time::Instant::now();
                sparse.factorize(&lin.hessian, Some(&damping))?;
                best = best.min(t.elapsed().as_secs_f64());
                let t = std::time::Instant::now();
                sparse.solve(&rhs, &mut out)?;
                best_solve = best_solve.min(t.elapsed().as_secs_f64());
            }
            println!(
                "{file:>14} linearize {:.4}s factorize {best:.4}s solve {best_solve:.4}s",
                linearize.as_secs_f64()
            );
            println!(
                "{file:>14} sparse analysis {:.3}s: ordering {:?}, supernodal {}, nnz(L) {}, flops {:.3e}",
                analysis.as_secs_f64(),
                sparse.ordering(),
                sparse.is_supernodal(),
                sparse.factor_nonzeros(),
                sparse.factor_flops()
            );
        }
        for &(m, s) in &configs {
            let mut built = graph.build_problem(ResidualConvention::Log)?;
            let mut options = SolverOptions::new(m, s)
                .with_max_iterations(100)
                .with_linear_solver(linear);
            if s == Schedule::G2o {
                options.function_tolerance = 1e-10;
            }
            let report = solve_simple(&mut built.problem, &options)?;
            if verbose {
                for s in &report.iteration_summaries {
                    println!(
                        "  it {:>3} cost {:.10e} change {:.3e} |g| {:.3e} step {:.3e} radius {:.3e} rho {:.4} {} lin {:.4}s it {:.4}s",
                        s.iteration, s.cost, s.cost_change, s.gradient_max_norm, s.step_norm,
                        s.lambda_or_radius, s.rho, s.step_accepted,
                        s.linear_solve_time.as_secs_f64(), s.iteration_time.as_secs_f64()
                    );
                }
            }
            println!(
                "{file:>14} {:>20} {:>5}: cost {:.8e} -> {:.8e} it {:>3} ({} ok, {} rej) {:<22} total {:.3}s setup {:.3}s jac {:.3}s res {:.3}s lin {:.3}s",
                m.to_string(),
                s.to_string(),
                report.initial_cost,
                report.final_cost,
                report.iterations,
                report.successful_steps,
                report.rejected_steps,
                report.termination.to_string(),
                report.time.total.as_secs_f64(),
                report.time.setup.as_secs_f64(),
                report.time.jacobian_evaluation.as_secs_f64(),
                report.time.residual_evaluation.as_secs_f64(),
                report.time.linear_solve.as_secs_f64(),
            );
        }
    }
    Ok(())
}
