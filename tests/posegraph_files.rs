//! The g2o reader and both residual conventions on the real pose graphs of
//! `$SLAMOPT_DATA/posegraph` (default `../shared/data`): element counts, the cubicle
//! information policy, and the initial objective against GTSAM 4.3.0's initial graph error
//! (from `tests/posegraph_gtsam_reference.json`, written by
//! `bench/posegraph_vs_gtsam_reference.py`). Skips with a printed reason when the data is absent.

mod support;

use std::path::PathBuf;

use slamopt::problems::posegraph::{
    parse_g2o, read_g2o, to_g2o_string, PoseDimension, ResidualConvention,
};
use slamopt::solver::{Information, Problem};

fn data_dir() -> Option<PathBuf> {
    support::shared_data("posegraph")
}

/// ½ Σ eᵀΩe and Σ eᵀΩe evaluated directly from the residual blocks.
fn objective(problem: &Problem) -> (f64, f64) {
    let mut chi2 = 0.0;
    for block in problem.residual_blocks() {
        let params: Vec<&[f64]> = block
            .parameters
            .iter()
            .map(|id| problem.parameters(*id))
            .collect();
        let n = block.function.residual_size();
        let mut e = vec![0.0; n];
        assert!(block.function.evaluate(&params, &mut e, None));
        let e = nalgebra::DVector::from_vec(e);
        chi2 += match &block.information {
            Information::Full(m) => (e.transpose() * m * &e)[(0, 0)],
            Information::Identity => e.norm_squared(),
            Information::Isotropic(w) => w * e.norm_squared(),
        };
    }
    (0.5 * chi2, chi2)
}

fn reference() -> serde_json::Value {
    let text = include_str!("posegraph_gtsam_reference.json");
    serde_json::from_str(text).expect("reference JSON parses")
}

#[test]
fn element_counts_and_information_policy() {
    let Some(dir) = data_dir() else { return };
    // (file, dimension, vertices, edges, non-PD information matrices)
    let expected = [
        ("sphere2500", PoseDimension::Three, 2500, 4949, 0),
        ("parking-garage", PoseDimension::Three, 1661, 6275, 0),
        ("torus3D", PoseDimension::Three, 5000, 9048, 0),
        ("cubicle", PoseDimension::Three, 5750, 16869, 5021),
        ("smallGrid3D", PoseDimension::Three, 125, 297, 0),
        ("city10000", PoseDimension::Two, 10000, 20687, 0),
        ("intel", PoseDimension::Two, 1728, 2512, 0),
        ("M3500", PoseDimension::Two, 3500, 5453, 0),
        ("ring", PoseDimension::Two, 434, 459, 0),
    ];
    for (name, dimension, vertices, edges, non_pd) in expected {
        let graph = read_g2o(&dir.join(format!("{name}.g2o"))).expect("file parses");
        assert_eq!(graph.dimension, dimension, "{name}");
        assert_eq!(graph.vertices.len(), vertices, "{name}");
        assert_eq!(graph.edges.len(), edges, "{name}");
        assert_eq!(graph.initialised_vertices, 0, "{name}");
        let built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem builds");
        assert_eq!(built.non_pd_information, non_pd, "{name}");
    }
}

#[test]
fn initial_log_objective_matches_gtsam() {
    let Some(dir) = data_dir() else { return };
    let reference = reference();
    let files = reference["files"].as_object().expect("files object");
    for (name, entry) in files {
        let graph = read_g2o(&dir.join(format!("{name}.g2o"))).expect("file parses");
        let built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem builds");
        let (cost, _) = objective(&built.problem);
        let gtsam = entry["lm"]["initial_error"]
            .as_f64()
            .expect("initial_error");
        let relative = (cost - gtsam).abs() / gtsam;
        assert!(
            relative < 1e-6,
            "{name}: initial cost {cost} vs GTSAM {gtsam} (relative {relative:e})"
        );
    }
}

#[test]
fn edge_only_file_is_initialised_by_odometry_and_round_trips() {
    let Some(dir) = data_dir() else { return };
    // Strip the vertices from M3500: the chained odometry must reproduce a connected start.
    let graph = read_g2o(&dir.join("M3500.g2o")).expect("file parses");
    let mut edges_only = graph.clone();
    edges_only.vertices.clear();
    let text = to_g2o_string(&edges_only);
    let chained = parse_g2o(&text, "M3500-edges.g2o").expect("edges-only text parses");
    assert_eq!(chained.initialised_vertices, 3500);
    assert_eq!(chained.fixed, vec![0]);
    let built = chained
        .build_problem(ResidualConvention::G2o)
        .expect("problem builds");
    let (cost, _) = objective(&built.problem);
    assert!(cost.is_finite() && cost > 0.0);
    // The odometry edges of consecutive ids are satisfied exactly by chaining.
    let odometry = &chained.edges[0];
    let i = chained.vertex_index(odometry.from).expect("vertex");
    let j = chained.vertex_index(odometry.to).expect("vertex");
    let xi = slamopt::geometry::se2::SE2::from_storage(&chained.vertices[i].estimate);
    let xj = slamopt::geometry::se2::SE2::from_storage(&chained.vertices[j].estimate);
    let z = slamopt::geometry::se2::SE2::from_storage(&odometry.measurement);
    let e = (z.inverse() * xi.inverse() * xj).log();
    assert!(e.norm() < 1e-9, "{e}");
    // Writing and re-reading the original graph is lossless.
    let back = parse_g2o(&to_g2o_string(&graph), "M3500-copy.g2o").expect("round trip");
    assert_eq!(back, graph);
}
