//! # slamopt
//!
//! A tool for SLAM researchers that answers one question with evidence: *which nonlinear
//! optimization method, for each optimization task of a feature-based visual SLAM system,
//! gives the fastest and most accurate result on a dataset?*
//!
//! ## Module map
//!
//! Data flows one way; lower layers never import higher ones
//! (`geometry` ← `solver` ← `problems` ← `slam` ← `experiment` ← `tui`).
//!
//! | module | purpose |
//! |---|---|
//! | [`geometry`] | SO(3), SE(3), Sim(3) with g2o's conventions (tangent `[ω, υ(, σ)]`, left update) |
//! | [`solver`] | the sparse nonlinear least-squares engine (GN, LM, dogleg, subspace dogleg) |
//! | [`problems`] | the six ORB-SLAM2 optimization tasks over plain input structs; capture/replay |
//! | [`features`] | image pyramid, FAST, ORB, matching, bag-of-words vocabulary |
//! | [`dataset`] | TUM RGB-D, EuRoC, KITTI readers; ORB-SLAM2 settings; synthetic generator |
//! | [`slam`] | map, tracking, local mapping, loop closing, relocalisation |
//! | [`eval`] | trajectory formats, association, Umeyama alignment, APE/RPE exactly as evo 1.38.1 |
//! | [`experiment`] | experiment config, runner, metrics, sweeps, statistics |
//! | [`store`] | the SQLite experiment history (the only module that uses rusqlite) |
//! | [`rng`] | the seeded SplitMix64 generator every layer uses (RANSAC, k-means, bootstrap) |
//! | [`tui`] | the ratatui terminal interface (the only module that uses ratatui) |
//!
//! The binary (`src/main.rs` and `src/cli/`) only parses arguments and calls into these modules.

pub mod dataset;
pub mod eval;
pub mod experiment;
pub mod features;
pub mod geometry;
pub mod problems;
pub mod rng;
pub mod slam;
pub mod solver;
pub mod store;
pub mod tui;
