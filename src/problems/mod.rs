//! The six ORB-SLAM2 optimization tasks (`pose`, `local_ba`, `global_ba`, `sim3`,
//! `essential_graph`, `rotation_graph`) as builders over plain input structs, with capture and
//! replay of every instance, and the BAL and g2o file formats.
//!
//! Not yet implemented: filled by the SLAM-problems issue.

pub mod bal;
pub mod posegraph;
