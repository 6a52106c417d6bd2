//! Lie groups SO(3), SE(3) and Sim(3) with g2o's conventions.
//!
//! Being built by the foundation issue.
