//! Pose graphs from g2o files (2-D `SE2` and 3-D `SE3:QUAT`), turned into engine
//! [`Problem`]s with one of two residual conventions, and written back after optimisation.
//!
//! - [`ResidualConvention::Log`]: `e = log(Z⁻¹·Xi⁻¹·Xj)`, GTSAM's `BetweenFactor` error.
//!   GTSAM's Pose3 tangent is `[ω, υ]` while g2o's information is ordered `[t, q]`, so the
//!   information blocks are swapped exactly as `gtsam.readG2o` does; GTSAM's `Pose2` tangent
//!   `[x, y, θ]` already matches `EDGE_SE2`'s order. `cost = ½ Σ eᵀΩe` is then GTSAM's graph
//!   error.
//! - [`ResidualConvention::G2o`]: g2o's own `EdgeSE3` (`[Δt, Δq.xyz]`) and `EdgeSE2`
//!   (`[Δt, Δθ]`) errors with the information as stored; `chi2 = Σ eᵀΩe` is g2o's χ².
//!
//! Pose updates: 3-D poses use the engine's `exp(δ)·X` ([`SE3Manifold`]); 2-D poses use the
//! update of the library each convention mirrors — GTSAM's `Pose2::retract` `X·exp(δ)`
//! ([`SE2RightManifold`]) for `Log`, g2o's `VertexSE2` world-frame increment
//! ([`SE2G2oManifold`]) for `G2o` — so that the iterates (not only the optimum) follow the
//! reference from a poor start (MIT, ais2klinik, city10000: the g2o schedules reproduce real
//! g2o's iterates).
//!
//! Gauge: the vertices of `FIX` lines are held fixed, else the first vertex of the file.
//! Vertices without a `VERTEX_*` line are initialised by chaining edges breadth-first over a
//! spanning tree (see [`PoseGraph::initialise_missing_vertices`]).
//!
//! Information policy: an information matrix that is not positive definite (cubicle.g2o has
//! 5021) is replaced by its nearest positive-semidefinite matrix in the Frobenius norm, i.e.
//! its negative eigenvalues are clamped to 0 (Higham 1988); the number of matrices that were
//! not positive definite is reported as `non_pd_information`. The graph itself keeps the
//! original matrices, so writing it back reproduces the file's information.

pub mod format;
pub mod residuals;

use std::collections::{BTreeSet, HashMap, VecDeque};
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use nalgebra::{DMatrix, SymmetricEigen};

pub use format::{parse_g2o, read_g2o, to_g2o_string, write_g2o};
pub use residuals::{Se2Chart, Se2G2oBetween, Se2LogBetween, Se3G2oBetween, Se3LogBetween};

use crate::geometry::se2::SE2;
use crate::geometry::SE3;
use crate::solver::lie::{SE2G2oManifold, SE2RightManifold, SE3Manifold};
use crate::solver::{
    Information, Manifold, ParameterBlockId, Problem, ProblemError, ResidualFunction, RobustKernel,
};

/// Errors reading a pose graph or building its problem.
#[derive(Debug, thiserror::Error)]
pub enum PoseGraphError {
    /// The file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A malformed line.
    #[error("{file}:{line}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The file holds no vertices and no edges.
    #[error("{file}: no VERTEX_SE2/VERTEX_SE3:QUAT or EDGE_SE2/EDGE_SE3:QUAT lines")]
    Empty {
        /// The file.
        file: String,
    },
    /// A `FIX` line names a vertex that does not exist.
    #[error("{file}: FIX names vertex {id}, which no vertex or edge defines")]
    UnknownVertex {
        /// The file.
        file: String,
        /// The vertex id.
        id: usize,
    },
    /// The engine rejected the problem.
    #[error("building the pose-graph problem: {0}")]
    Problem(#[from] ProblemError),
}

impl PoseGraphError {
    /// Whether the error describes bad input (a missing or malformed file), exit status 2.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, Self::Problem(_))
    }
}

/// Whether a graph holds planar (SE(2)) or spatial (SE(3)) poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseDimension {
    /// `VERTEX_SE2` / `EDGE_SE2`: storage `[x, y, θ]`.
    Two,
    /// `VERTEX_SE3:QUAT` / `EDGE_SE3:QUAT`: storage `[tx, ty, tz, qx, qy, qz, qw]`.
    Three,
}

impl PoseDimension {
    /// Number of stored values per pose.
    pub fn storage_size(self) -> usize {
        match self {
            Self::Two => 3,
            Self::Three => 7,
        }
    }

    /// Tangent (and residual) size.
    pub fn tangent_size(self) -> usize {
        match self {
            Self::Two => 3,
            Self::Three => 6,
        }
    }

    /// "SE2" or "SE3".
    pub fn name(self) -> &'static str {
        match self {
            Self::Two => "SE2",
            Self::Three => "SE3",
        }
    }
}

/// A pose of the graph.
#[derive(Clone, Debug, PartialEq)]
pub struct Vertex {
    /// The g2o vertex id.
    pub id: usize,
    /// Storage values (see [`PoseDimension`]).
    pub estimate: Vec<f64>,
}

/// A relative-pose measurement `Z = T_from,to` between two vertices.
#[derive(Clone, Debug, PartialEq)]
pub struct Edge {
    /// Id of vertex i.
    pub from: usize,
    /// Id of vertex j.
    pub to: usize,
    /// Storage values of Z.
    pub measurement: Vec<f64>,
    /// Information matrix in g2o's ordering (`[t, q]` for SE3, `[x, y, θ]` for SE2), as read.
    pub information: DMatrix<f64>,
}

/// A pose graph as read from a g2o file.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseGraph {
    /// SE(2) or SE(3).
    pub dimension: PoseDimension,
    /// Vertices: those of the file in file order, then any initialised from edges.
    pub vertices: Vec<Vertex>,
    /// Edges in file order.
    pub edges: Vec<Edge>,
    /// Ids from `FIX` lines (plus the roots of components initialised from edges).
    pub fixed: Vec<usize>,
    /// How many vertices had no `VERTEX_*` line and were initialised by chaining edges.
    pub initialised_vertices: usize,
}

/// Which residual an edge becomes (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ResidualConvention {
    /// Lie logarithm of the relative error (GTSAM `BetweenFactor`).
    #[default]
    Log,
    /// g2o's `EdgeSE3` / `EdgeSE2` error.
    G2o,
}

impl FromStr for ResidualConvention {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "log" => Ok(Self::Log),
            "g2o" => Ok(Self::G2o),
            other => Err(format!("unknown residual {other:?} (expected log or g2o)")),
        }
    }
}

impl fmt::Display for ResidualConvention {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Log => "log",
            Self::G2o => "g2o",
        })
    }
}

/// Result of [`project_information_to_psd`].
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectedInformation {
    /// The nearest positive-semidefinite matrix (the input when it already was PD).
    pub matrix: DMatrix<f64>,
    /// The input was not positive definite (smallest eigenvalue ≤ 0).
    pub was_not_positive_definite: bool,
}

/// The information policy: symmetric matrices that are not positive definite are replaced by
/// their nearest PSD matrix (negative eigenvalues clamped to 0).
pub fn project_information_to_psd(information: &DMatrix<f64>) -> ProjectedInformation {
    let symmetric = (information + information.transpose()) * 0.5;
    let eigen = SymmetricEigen::new(symmetric.clone());
    let min = eigen
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    if min > 0.0 {
        return ProjectedInformation {
            matrix: symmetric,
            was_not_positive_definite: false,
        };
    }
    let clamped = eigen.eigenvalues.map(|v| v.max(0.0));
    let v = &eigen.eigenvectors;
    let m = v * DMatrix::from_diagonal(&clamped) * v.transpose();
    ProjectedInformation {
        matrix: (&m + m.transpose()) * 0.5,
        was_not_positive_definite: true,
    }
}

/// A pose graph turned into an engine problem.
#[derive(Debug)]
pub struct PoseGraphProblem {
    /// The problem (one parameter block per vertex, one residual block per edge).
    pub problem: Problem,
    /// Parameter block of each vertex, parallel to [`PoseGraph::vertices`].
    pub vertex_blocks: Vec<ParameterBlockId>,
    /// Number of information matrices that were not positive definite and were projected.
    pub non_pd_information: usize,
    /// The residual convention used.
    pub convention: ResidualConvention,
}

impl PoseGraph {
    /// Index into [`PoseGraph::vertices`] of a vertex id.
    pub fn vertex_index(&self, id: usize) -> Option<usize> {
        self.vertices.iter().position(|v| v.id == id)
    }

    /// Gives every vertex mentioned by an edge but lacking an estimate one by chaining edge
    /// measurements breadth-first from the vertices that have estimates (edges are followed in
    /// both directions, `X_j = X_i·Z` forward and `X_i = X_j·Z⁻¹` backward). When no vertex has
    /// an estimate, or a connected component has none, the component's smallest id starts at
    /// the identity and is added to [`PoseGraph::fixed`] (it anchors that component's gauge).
    /// Returns the number of vertices initialised.
    pub fn initialise_missing_vertices(&mut self) -> usize {
        let mut known: HashMap<usize, Vec<f64>> = self
            .vertices
            .iter()
            .map(|v| (v.id, v.estimate.clone()))
            .collect();
        let mut adjacency: HashMap<usize, Vec<(usize, bool)>> = HashMap::new();
        let mut all_ids = BTreeSet::new();
        for (index, edge) in self.edges.iter().enumerate() {
            adjacency.entry(edge.from).or_default().push((index, true));
            adjacency.entry(edge.to).or_default().push((index, false));
            all_ids.insert(edge.from);
            all_ids.insert(edge.to);
        }
        let missing: Vec<usize> = all_ids
            .iter()
            .copied()
            .filter(|id| !known.contains_key(id))
            .collect();
        if missing.is_empty() {
            return 0;
        }
        let mut queue: VecDeque<usize> = self.vertices.iter().map(|v| v.id).collect();
        let mut initialised = Vec::new();
        loop {
            while let Some(id) = queue.pop_front() {
                let Some(base) = known.get(&id).cloned() else {
                    continue;
                };
                for &(edge_index, forward) in adjacency.get(&id).map_or(&[][..], |v| v) {
                    let edge = &self.edges[edge_index];
                    let other = if forward { edge.to } else { edge.from };
                    if known.contains_key(&other) {
                        continue;
                    }
                    let estimate = self.chain(&base, &edge.measurement, forward);
                    known.insert(other, estimate);
                    initialised.push(other);
                    queue.push_back(other);
                }
            }
            let Some(root) = missing.iter().copied().find(|id| !known.contains_key(id)) else {
                break;
            };
            known.insert(root, self.identity_storage());
            initialised.push(root);
            self.fixed.push(root);
            queue.push_back(root);
        }
        initialised.sort_unstable();
        let count = initialised.len();
        for id in initialised {
            if let Some(estimate) = known.remove(&id) {
                self.vertices.push(Vertex { id, estimate });
            }
        }
        self.initialised_vertices += count;
        count
    }

    fn identity_storage(&self) -> Vec<f64> {
        match self.dimension {
            PoseDimension::Two => SE2::identity().to_storage().to_vec(),
            PoseDimension::Three => SE3::identity().to_storage().to_vec(),
        }
    }

    /// `base·Z` (forward) or `base·Z⁻¹` (backward), in storage form.
    fn chain(&self, base: &[f64], measurement: &[f64], forward: bool) -> Vec<f64> {
        match self.dimension {
            PoseDimension::Two => {
                let z = SE2::from_storage(measurement);
                let z = if forward { z } else { z.inverse() };
                (SE2::from_storage(base) * z).to_storage().to_vec()
            }
            PoseDimension::Three => {
                let z = SE3::from_storage(measurement);
                let z = if forward { z } else { z.inverse() };
                (SE3::from_storage(base) * z).to_storage().to_vec()
            }
        }
    }

    /// Builds the engine problem for `convention` (see the module docs for gauge and
    /// information policy).
    pub fn build_problem(
        &self,
        convention: ResidualConvention,
    ) -> Result<PoseGraphProblem, PoseGraphError> {
        let mut problem = Problem::new();
        // 2-D poses take the update of the library each convention mirrors (GTSAM's
        // right-multiplicative `Pose2::retract`, g2o's world-frame `VertexSE2` increment):
        // the optimum is the same for every update, the path from a poor start is not.
        let (manifold, se2_chart): (Arc<dyn Manifold>, Se2Chart) =
            match (self.dimension, convention) {
                (PoseDimension::Two, ResidualConvention::Log) => {
                    (Arc::new(SE2RightManifold), Se2Chart::Right)
                }
                (PoseDimension::Two, ResidualConvention::G2o) => {
                    (Arc::new(SE2G2oManifold), Se2Chart::G2o)
                }
                (PoseDimension::Three, _) => (Arc::new(SE3Manifold), Se2Chart::Left),
            };
        let mut index_of = HashMap::with_capacity(self.vertices.len());
        let mut vertex_blocks = Vec::with_capacity(self.vertices.len());
        for vertex in &self.vertices {
            // Normalise the stored pose (unit quaternion, wrapped angle).
            let storage = match self.dimension {
                PoseDimension::Two => SE2::from_storage(&vertex.estimate).to_storage().to_vec(),
                PoseDimension::Three => SE3::from_storage(&vertex.estimate).to_storage().to_vec(),
            };
            let block = problem.add_parameter_block(&storage, manifold.clone())?;
            index_of.insert(vertex.id, block);
            vertex_blocks.push(block);
        }
        let fixed: Vec<usize> = if self.fixed.is_empty() {
            self.vertices.first().map(|v| v.id).into_iter().collect()
        } else {
            self.fixed.clone()
        };
        for id in fixed {
            if let Some(block) = index_of.get(&id) {
                problem.set_fixed(*block, true);
            }
        }
        let mut non_pd_information = 0;
        for edge in &self.edges {
            let (Some(&i), Some(&j)) = (index_of.get(&edge.from), index_of.get(&edge.to)) else {
                // Every edge endpoint has a vertex after `initialise_missing_vertices`.
                return Err(ProblemError::UnknownParameterBlock(edge.from.max(edge.to)).into());
            };
            let projected = project_information_to_psd(&edge.information);
            non_pd_information += usize::from(projected.was_not_positive_definite);
            let mut information = projected.matrix;
            let function: Box<dyn ResidualFunction> = match (self.dimension, convention) {
                (PoseDimension::Two, ResidualConvention::Log) => Box::new(
                    Se2LogBetween::with_chart(&SE2::from_storage(&edge.measurement), se2_chart),
                ),
                (PoseDimension::Two, ResidualConvention::G2o) => Box::new(
                    Se2G2oBetween::with_chart(&SE2::from_storage(&edge.measurement), se2_chart),
                ),
                (PoseDimension::Three, ResidualConvention::Log) => {
                    information = swap_se3_information_blocks(&information);
                    Box::new(Se3LogBetween::new(&SE3::from_storage(&edge.measurement)))
                }
                (PoseDimension::Three, ResidualConvention::G2o) => {
                    Box::new(Se3G2oBetween::new(&SE3::from_storage(&edge.measurement)))
                }
            };
            problem.add_residual_block(
                function,
                Information::Full(information),
                RobustKernel::None,
                &[i, j],
            )?;
        }
        Ok(PoseGraphProblem {
            problem,
            vertex_blocks,
            non_pd_information,
            convention,
        })
    }

    /// Copies the estimates of a (solved) problem built from this graph back into it.
    pub fn update_from_problem(&mut self, built: &PoseGraphProblem) {
        for (vertex, block) in self.vertices.iter_mut().zip(&built.vertex_blocks) {
            vertex.estimate.clear();
            vertex
                .estimate
                .extend_from_slice(built.problem.parameters(*block));
        }
    }
}

/// Reorders a 6×6 SE(3) information matrix from g2o's `[t, q]` to the `[ω, υ]` order of
/// the Lie-log residual (swaps the 3×3 blocks, as `gtsam.readG2o` does).
pub fn swap_se3_information_blocks(information: &DMatrix<f64>) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(6, 6);
    for r in 0..6 {
        for c in 0..6 {
            out[((r + 3) % 6, (c + 3) % 6)] = information[(r, c)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL_SE3: &str = "\
# a tiny graph
VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 1 1 0 0 0 0 0 1
EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 2 0 0 2 0 2
";

    fn error_line(text: &str) -> usize {
        match parse_g2o(text, "t.g2o") {
            Err(PoseGraphError::Parse { line, .. }) => line,
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn parses_vertices_edges_and_upper_triangular_information() {
        let graph = parse_g2o(SMALL_SE3, "t.g2o").expect("valid graph");
        assert_eq!(graph.dimension, PoseDimension::Three);
        assert_eq!(graph.vertices.len(), 2);
        assert_eq!(graph.edges.len(), 1);
        let info = &graph.edges[0].information;
        assert_eq!(info[(0, 0)], 1.0);
        assert_eq!(info[(3, 3)], 2.0);
        assert_eq!(info[(5, 5)], 2.0);
        assert_eq!(info, &info.transpose());
    }

    #[test]
    fn malformed_lines_name_their_line() {
        assert_eq!(error_line("VERTEX_SE2 0 1 2\n"), 1);
        assert_eq!(error_line("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 x 1 2 3\n"), 2);
        assert_eq!(
            error_line("VERTEX_SE2 0 0 0 0\n\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 nan\n"),
            3
        );
        assert_eq!(
            error_line("VERTEX_SE2 0 0 0 0\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 1\n"),
            2
        );
        assert_eq!(error_line("VERTEX_XYZ 0 0 0 0\n"), 1);
        assert_eq!(error_line("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 0 1 0 0\n"), 2);
        assert_eq!(error_line("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n"), 1);
        let message = parse_g2o("VERTEX_SE2 0 1 2\n", "dir/t.g2o")
            .expect_err("malformed")
            .to_string();
        assert!(message.starts_with("dir/t.g2o:1:"), "{message}");
        assert!(matches!(
            parse_g2o("# nothing\n", "t.g2o"),
            Err(PoseGraphError::Empty { .. })
        ));
        assert!(matches!(
            parse_g2o("VERTEX_SE2 0 0 0 0\nFIX 7\n", "t.g2o"),
            Err(PoseGraphError::UnknownVertex { id: 7, .. })
        ));
    }

    #[test]
    fn write_read_round_trip() {
        let mut graph = parse_g2o(SMALL_SE3, "t.g2o").expect("valid graph");
        graph.fixed = vec![1];
        let text = to_g2o_string(&graph);
        let back = parse_g2o(&text, "back.g2o").expect("own output parses");
        assert_eq!(back, graph);
    }

    #[test]
    fn edges_without_vertices_are_chained_breadth_first() {
        // 0 →(x+1) 1 →(rotate 90°, x+1) 2, and 3 → 2 given backwards.
        let text = "\
EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1
EDGE_SE2 1 2 1 0 1.5707963267948966 1 0 0 1 0 1
EDGE_SE2 3 2 0 1 0 1 0 0 1 0 1
";
        let graph = parse_g2o(text, "t.g2o").expect("valid graph");
        assert_eq!(graph.initialised_vertices, 4);
        assert_eq!(graph.fixed, vec![0]);
        let pose = |id| {
            SE2::from_storage(&graph.vertices[graph.vertex_index(id).expect("vertex")].estimate)
        };
        assert!(pose(0).translation().norm() < 1e-12);
        assert!((pose(2).translation() - nalgebra::Vector2::new(2.0, 0.0)).norm() < 1e-12);
        // X3 = X2 · Z⁻¹ with Z = (0, 1, 0): X3 = (2, 0, 90°)·(0, −1) = (3, 0).
        assert!((pose(3).translation() - nalgebra::Vector2::new(3.0, 0.0)).norm() < 1e-12);
        let built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem");
        assert_eq!(built.problem.parameter_blocks().len(), 4);
        assert!(built.problem.parameter_blocks()[built.vertex_blocks[0].0].fixed);
    }

    #[test]
    fn partially_given_vertices_are_completed_from_known_ones() {
        let text = "VERTEX_SE2 5 1 1 0\nEDGE_SE2 5 6 1 0 0 1 0 0 1 0 1\n";
        let graph = parse_g2o(text, "t.g2o").expect("valid graph");
        assert_eq!(graph.initialised_vertices, 1);
        assert!(graph.fixed.is_empty());
        assert_eq!(graph.vertices[1].estimate, vec![2.0, 1.0, 0.0]);
    }

    #[test]
    fn first_vertex_fixed_unless_fix_given() {
        let graph = parse_g2o(SMALL_SE3, "t.g2o").expect("valid graph");
        let built = graph
            .build_problem(ResidualConvention::G2o)
            .expect("problem");
        let fixed: Vec<bool> = built
            .problem
            .parameter_blocks()
            .iter()
            .map(|b| b.fixed)
            .collect();
        assert_eq!(fixed, vec![true, false]);
        let with_fix = format!("{SMALL_SE3}FIX 1\n");
        let graph = parse_g2o(&with_fix, "t.g2o").expect("valid graph");
        let built = graph
            .build_problem(ResidualConvention::G2o)
            .expect("problem");
        let fixed: Vec<bool> = built
            .problem
            .parameter_blocks()
            .iter()
            .map(|b| b.fixed)
            .collect();
        assert_eq!(fixed, vec![false, true]);
    }

    #[test]
    fn indefinite_information_is_projected_and_counted() {
        let m = DMatrix::from_row_slice(2, 2, &[10.0, 84022.3, 84022.3, 10.0]);
        let p = project_information_to_psd(&m);
        assert!(p.was_not_positive_definite);
        let eig = SymmetricEigen::new(p.matrix.clone()).eigenvalues;
        assert!(eig.iter().all(|v| *v >= -1e-9), "{eig}");
        // Nearest PSD of [[a, b], [b, a]] with b > a > 0 is ((a + b)/2)·[[1, 1], [1, 1]].
        let expected = (10.0 + 84022.3) / 2.0;
        assert!((p.matrix[(0, 1)] - expected).abs() < 1e-6);
        let pd = DMatrix::from_row_slice(2, 2, &[2.0, 1.0, 1.0, 2.0]);
        let q = project_information_to_psd(&pd);
        assert!(!q.was_not_positive_definite);
        assert_eq!(q.matrix, pd);
    }

    #[test]
    fn log_convention_swaps_information_blocks() {
        let graph = parse_g2o(SMALL_SE3, "t.g2o").expect("valid graph");
        let built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem");
        let Information::Full(m) = &built.problem.residual_blocks()[0].information else {
            panic!("full information expected");
        };
        assert_eq!(m[(0, 0)], 2.0);
        assert_eq!(m[(3, 3)], 1.0);
    }

    #[test]
    fn residual_convention_parses() {
        assert_eq!(
            "log".parse::<ResidualConvention>(),
            Ok(ResidualConvention::Log)
        );
        assert_eq!(
            "g2o".parse::<ResidualConvention>(),
            Ok(ResidualConvention::G2o)
        );
        assert!("lie".parse::<ResidualConvention>().is_err());
    }

    #[test]
    fn gauss_newton_on_rank_deficient_information_fails_cleanly() {
        use crate::solver::{solve_simple, Method, Schedule, SolverOptions, Termination};
        // The indefinite information diag(1, −1, −1) projects to diag(1, 0, 0): vertex 1 is
        // constrained in x only, so H is singular while the gradient is not zero.
        let text = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1.5 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 -1 0 -1\n";
        let graph = parse_g2o(text, "t.g2o").expect("valid graph");
        let mut built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem");
        assert_eq!(built.non_pd_information, 1);
        let options = SolverOptions::new(Method::GaussNewton, Schedule::G2o);
        let report = solve_simple(&mut built.problem, &options).expect("solve runs");
        assert_eq!(report.termination, Termination::LinearSolverFailure);
        assert_eq!(
            built.problem.parameters(built.vertex_blocks[1]),
            &[1.5, 0.0, 0.0]
        );
        // LM's damping copes: the x error is removed.
        let mut built = graph
            .build_problem(ResidualConvention::Log)
            .expect("problem");
        let options = SolverOptions::new(Method::LevenbergMarquardt, Schedule::Ceres);
        let report = solve_simple(&mut built.problem, &options).expect("solve runs");
        assert!(report.final_cost < 1e-12, "{}", report.final_cost);
        assert!((built.problem.parameters(built.vertex_blocks[1])[0] - 1.0).abs() < 1e-6);
    }
}
