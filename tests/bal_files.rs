//! The BAL reader, writer and exact objective on the real problems of `$SLAMOPT_DATA/bal`
//! (default `../shared/data`): counts from the file headers, the initial costs of the data
//! README (to 1e-6 relative), the observations behind their camera, writer∘reader round trip,
//! and the solver problem's cost equal to the BAL objective. Skips with a printed reason when
//! the data is absent.

mod support;

use std::path::PathBuf;

use slamopt::problems::bal::BalProblem;

fn bal_file(name: &str) -> Option<PathBuf> {
    support::shared_data(&format!("bal/{name}"))
}

/// (file, cameras, points, observations, README initial cost, observations behind a camera)
const FILES: [(&str, usize, usize, usize, f64, usize); 3] = [
    ("problem-21-11315-pre.txt", 21, 11315, 36455, 4413239.31, 0),
    ("problem-39-18060-pre.txt", 39, 18060, 63551, 8408808.60, 0),
    ("problem-49-7776-pre.txt", 49, 7776, 31843, 850912.46, 31),
];

#[test]
fn initial_costs_match_the_readme() {
    for (name, cameras, points, observations, cost, behind) in FILES {
        let Some(path) = bal_file(name) else {
            continue;
        };
        let bal = BalProblem::read(&path).expect("valid BAL file");
        assert_eq!(bal.cameras.len(), cameras, "{name}");
        assert_eq!(bal.points.len(), points, "{name}");
        assert_eq!(bal.observations.len(), observations, "{name}");
        let got = bal.cost();
        assert!(
            ((got - cost) / cost).abs() < 1e-6,
            "{name}: initial cost {got} vs README {cost}"
        );
        assert_eq!(bal.behind_camera_count(), behind, "{name}");
    }
}

#[test]
fn writer_then_reader_gives_the_same_problem() {
    let Some(path) = bal_file("problem-49-7776-pre.txt") else {
        return;
    };
    let bal = BalProblem::read(&path).expect("valid BAL file");
    let dir = std::env::temp_dir().join(format!("slamopt-bal-roundtrip-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let out = dir.join("ladybug.txt");
    bal.write(&out).expect("writes");
    let again = BalProblem::read(&out).expect("reads back");
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(bal, again);
}

#[test]
fn solver_problem_cost_equals_the_bal_objective() {
    let Some(path) = bal_file("problem-21-11315-pre.txt") else {
        return;
    };
    let bal = BalProblem::read(&path).expect("valid BAL file");
    let built = bal.to_problem().expect("builds");
    let summary = slamopt::solver::evaluate_cost(&built.problem).expect("evaluates");
    let expected = bal.cost();
    assert!(
        ((summary.cost - expected) / expected).abs() < 1e-12,
        "{} vs {expected}",
        summary.cost
    );
    assert_eq!(built.camera_blocks.len(), 21);
    assert_eq!(built.point_blocks.len(), 11315);
}

#[test]
fn missing_file_is_a_bad_input_error_naming_it() {
    let err = BalProblem::read("/nonexistent/problem-1-1.txt").expect_err("missing file");
    assert!(err.is_bad_input());
    assert!(err.to_string().contains("/nonexistent/problem-1-1.txt"));
}
