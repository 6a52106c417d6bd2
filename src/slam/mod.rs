//! The ORB-SLAM2-style SLAM system: map (keyframes, map points, covisibility graph, spanning
//! tree, keyframe database), tracking, local mapping, loop closing and relocalisation. Every
//! optimization goes through [`crate::problems`].
//!
//! Not yet implemented: filled by the tracking/mapping and loop-closing issues.

pub mod rng;
pub mod triangulation;
pub mod two_view;
