//! Trajectory evaluation exactly as evo 1.38.1: trajectory formats, association, Umeyama
//! alignment, APE, RPE and statistics.
//!
//! Being built by the foundation issue.
