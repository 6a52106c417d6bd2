//! Reading and writing g2o pose-graph files: `VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`,
//! `VERTEX_SE2`, `EDGE_SE2` and `FIX` lines. Blank lines and `#` comments are skipped; any
//! other line is an error naming the file and line.

use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::DMatrix;

use super::{Edge, PoseDimension, PoseGraph, PoseGraphError, Vertex};

/// Parses the whitespace-separated numeric fields of one line.
struct LineFields<'a> {
    file: &'a str,
    line: usize,
    tag: &'a str,
    fields: Vec<&'a str>,
}

impl LineFields<'_> {
    fn error(&self, message: impl Into<String>) -> PoseGraphError {
        PoseGraphError::Parse {
            file: self.file.to_string(),
            line: self.line,
            message: message.into(),
        }
    }

    fn expect_count(&self, count: usize) -> Result<(), PoseGraphError> {
        if self.fields.len() == count {
            Ok(())
        } else {
            Err(self.error(format!(
                "{} needs {count} fields after the tag, found {}",
                self.tag,
                self.fields.len()
            )))
        }
    }

    fn id(&self, index: usize) -> Result<usize, PoseGraphError> {
        let text = self.fields[index];
        text.parse::<usize>().map_err(|_| {
            self.error(format!(
                "{}: field {} must be a vertex id (a non-negative integer), found {text:?}",
                self.tag,
                index + 1
            ))
        })
    }

    fn number(&self, index: usize) -> Result<f64, PoseGraphError> {
        let text = self.fields[index];
        match text.parse::<f64>() {
            Ok(value) if value.is_finite() => Ok(value),
            _ => Err(self.error(format!(
                "{}: field {} must be a finite number, found {text:?}",
                self.tag,
                index + 1
            ))),
        }
    }

    fn numbers(&self, start: usize, count: usize) -> Result<Vec<f64>, PoseGraphError> {
        (start..start + count).map(|i| self.number(i)).collect()
    }

    fn upper_triangular(&self, start: usize, size: usize) -> Result<DMatrix<f64>, PoseGraphError> {
        let mut m = DMatrix::zeros(size, size);
        let mut index = start;
        for r in 0..size {
            for c in r..size {
                let value = self.number(index)?;
                m[(r, c)] = value;
                m[(c, r)] = value;
                index += 1;
            }
        }
        Ok(m)
    }
}

/// Reads a g2o pose-graph file (see [`parse_g2o`]).
pub fn read_g2o(path: &Path) -> Result<PoseGraph, PoseGraphError> {
    let text = std::fs::read_to_string(path).map_err(|source| PoseGraphError::Io {
        file: path.display().to_string(),
        source,
    })?;
    parse_g2o(&text, &path.display().to_string())
}

/// Parses g2o pose-graph text; `file` names the source in error messages. Vertices that
/// edges mention but no `VERTEX_*` line gives are initialised by chaining edges (see
/// [`PoseGraph::initialise_missing_vertices`]).
pub fn parse_g2o(text: &str, file: &str) -> Result<PoseGraph, PoseGraphError> {
    let mut dimension: Option<(PoseDimension, usize)> = None;
    let mut vertices = Vec::new();
    let mut seen = HashSet::new();
    let mut edges = Vec::new();
    let mut fixed = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line_number = index + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        let mut tokens = content.split_whitespace();
        let Some(tag) = tokens.next() else {
            continue;
        };
        let fields = LineFields {
            file,
            line: line_number,
            tag,
            fields: tokens.collect(),
        };
        let line_dimension = match tag {
            "VERTEX_SE3:QUAT" | "EDGE_SE3:QUAT" => Some(PoseDimension::Three),
            "VERTEX_SE2" | "EDGE_SE2" => Some(PoseDimension::Two),
            "FIX" => None,
            other => {
                return Err(fields.error(format!(
                    "unsupported element {other:?} (expected VERTEX_SE3:QUAT, EDGE_SE3:QUAT, \
                     VERTEX_SE2, EDGE_SE2 or FIX)"
                )))
            }
        };
        if let Some(d) = line_dimension {
            match dimension {
                None => dimension = Some((d, line_number)),
                Some((existing, first_line)) if existing != d => {
                    return Err(fields.error(format!(
                        "{tag} mixes {} poses into a graph of {} poses (line {first_line})",
                        d.name(),
                        existing.name()
                    )))
                }
                Some(_) => {}
            }
        }
        match tag {
            "VERTEX_SE3:QUAT" | "VERTEX_SE2" => {
                let size = line_dimension.map_or(0, PoseDimension::storage_size);
                fields.expect_count(1 + size)?;
                let id = fields.id(0)?;
                let estimate = fields.numbers(1, size)?;
                if tag == "VERTEX_SE3:QUAT" {
                    check_quaternion(&fields, &estimate[3..7])?;
                }
                if !seen.insert(id) {
                    return Err(fields.error(format!("vertex {id} is defined twice")));
                }
                vertices.push(Vertex { id, estimate });
            }
            "EDGE_SE3:QUAT" | "EDGE_SE2" => {
                let d = line_dimension.unwrap_or(PoseDimension::Two);
                let size = d.storage_size();
                let tangent = d.tangent_size();
                let info_count = tangent * (tangent + 1) / 2;
                fields.expect_count(2 + size + info_count)?;
                let from = fields.id(0)?;
                let to = fields.id(1)?;
                if from == to {
                    return Err(fields.error(format!("edge connects vertex {from} to itself")));
                }
                let measurement = fields.numbers(2, size)?;
                if tag == "EDGE_SE3:QUAT" {
                    check_quaternion(&fields, &measurement[3..7])?;
                }
                let information = fields.upper_triangular(2 + size, tangent)?;
                edges.push(Edge {
                    from,
                    to,
                    measurement,
                    information,
                });
            }
            _ => {
                if fields.fields.is_empty() {
                    return Err(fields.error("FIX needs at least one vertex id"));
                }
                for i in 0..fields.fields.len() {
                    fixed.push(fields.id(i)?);
                }
            }
        }
    }
    let Some((dimension, _)) = dimension else {
        return Err(PoseGraphError::Empty {
            file: file.to_string(),
        });
    };
    let mut graph = PoseGraph {
        dimension,
        vertices,
        edges,
        fixed,
        initialised_vertices: 0,
    };
    graph.initialise_missing_vertices();
    for id in &graph.fixed {
        if graph.vertex_index(*id).is_none() {
            return Err(PoseGraphError::UnknownVertex {
                file: file.to_string(),
                id: *id,
            });
        }
    }
    Ok(graph)
}

fn check_quaternion(fields: &LineFields<'_>, q: &[f64]) -> Result<(), PoseGraphError> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if norm < 1e-9 {
        Err(fields.error(format!("{}: quaternion has zero norm", fields.tag)))
    } else {
        Ok(())
    }
}

/// Formats a graph as g2o text (vertices, `FIX` line, edges with their original,
/// unrepaired information matrices). Numbers use Rust's shortest round-trip form.
pub fn to_g2o_string(graph: &PoseGraph) -> String {
    let (vertex_tag, edge_tag) = match graph.dimension {
        PoseDimension::Two => ("VERTEX_SE2", "EDGE_SE2"),
        PoseDimension::Three => ("VERTEX_SE3:QUAT", "EDGE_SE3:QUAT"),
    };
    let mut out = String::new();
    for vertex in &graph.vertices {
        let _ = write!(out, "{vertex_tag} {}", vertex.id);
        for v in &vertex.estimate {
            let _ = write!(out, " {v}");
        }
        out.push('\n');
    }
    if !graph.fixed.is_empty() {
        out.push_str("FIX");
        for id in &graph.fixed {
            let _ = write!(out, " {id}");
        }
        out.push('\n');
    }
    for edge in &graph.edges {
        let _ = write!(out, "{edge_tag} {} {}", edge.from, edge.to);
        for v in &edge.measurement {
            let _ = write!(out, " {v}");
        }
        let n = edge.information.nrows();
        for r in 0..n {
            for c in r..n {
                let _ = write!(out, " {}", edge.information[(r, c)]);
            }
        }
        out.push('\n');
    }
    out
}

/// Writes a graph to a g2o file (see [`to_g2o_string`]).
pub fn write_g2o(graph: &PoseGraph, path: &Path) -> Result<(), PoseGraphError> {
    std::fs::write(path, to_g2o_string(graph)).map_err(|source| PoseGraphError::Io {
        file: path.display().to_string(),
        source,
    })
}
