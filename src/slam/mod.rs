//! The ORB-SLAM2-style SLAM system: map (keyframes, map points, covisibility graph, spanning
//! tree, keyframe database), tracking, local mapping, loop closing and relocalisation. Every
//! optimization goes through [`crate::problems`].
//!
//! Implemented so far:
//! - [`frame`]: ORB-SLAM2's `Frame` (monocular, RGB-D and stereo constructors with
//!   `ComputeStereoMatches`, undistortion, image bounds and feature grid, `UnprojectStereo`,
//!   `isInFrustum`, `ComputeBoW`);
//! - the map — [`map`] (one arena-owning `Map` with typed ids), [`keyframe`], [`map_point`],
//!   [`covisibility`] (weights, spanning tree, keyframe erasure), [`keyframe_database`] (loop and
//!   relocalisation candidates) and [`map_ba`] (exports to and write-back from the BA tasks);
//! - the multi-view geometry that tracking, relocalisation and loop closing call, as pure
//!   functions over plain inputs, every RANSAC seeded with [`crate::rng::SeededRng`] —
//!   [`triangulation`] (DLT triangulation, parallax and reprojection checks), [`two_view`]
//!   (ORB-SLAM2's monocular initializer: H/F RANSAC, model selection, motion recovery), [`pnp`]
//!   (EPnP + ORB-SLAM2's PnP RANSAC), [`ransac`] (their incremental calling pattern) and
//!   [`sim3_solver`] (Horn's similarity + ORB-SLAM2's Sim3
//!   RANSAC);
//! - [`tracking`] (ORB-SLAM2's `Tracking`: initialisation, motion model, reference keyframe,
//!   relocalisation, local map, keyframe decision and creation) with its matcher functions in
//!   [`projection_search`] (`SearchByProjection`, `SearchByBoW`, `SearchForInitialization`);
//! - [`local_mapping`] (ORB-SLAM2's `LocalMapping`: keyframe processing, point culling, new
//!   points by triangulation, duplicate fusion, local BA, keyframe culling) with its matcher
//!   functions in [`mapping_search`] (`SearchForTriangulation`, `Fuse`);
//! - [`optimizer`]: [`optimizer::TaskRunner`], the only door to the six tasks (configured
//!   solver, call log, capture);
//! - [`system`]: the [`system::System`] that owns map, tracking, local mapping, extractors and
//!   vocabulary, in deterministic or concurrent mode, and [`system::run_sequence`] over a
//!   dataset.
//!
//! - loop closing: [`loop_detection`] (`DetectLoop`, `ComputeSim3`) with its matchers in
//!   [`loop_search`], and [`loop_closing`] (`CorrectLoop`, `SearchAndFuse`, the essential
//!   graph, optionally initialised by the rotation graph, and the loop global BA with its
//!   propagation to keyframes created meanwhile), run by the system after local mapping.

pub mod covisibility;
pub mod frame;
pub mod keyframe;
pub mod keyframe_database;
pub mod local_mapping;
pub mod loop_closing;
pub mod loop_detection;
pub mod loop_search;
pub mod map;
pub mod map_ba;
pub mod map_point;
pub mod mapping_search;
pub mod optimizer;
pub mod pnp;
pub mod projection_search;
pub mod ransac;
pub mod sim3_solver;
pub mod system;
pub mod tracking;
pub mod triangulation;
pub mod two_view;
pub mod vocabularies;

#[cfg(test)]
mod map_tests;
#[cfg(test)]
pub(crate) mod test_support;
