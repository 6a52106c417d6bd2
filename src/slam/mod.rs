//! The ORB-SLAM2-style SLAM system: map (keyframes, map points, covisibility graph, spanning
//! tree, keyframe database), tracking, local mapping, loop closing and relocalisation. Every
//! optimization goes through [`crate::problems`].

pub mod covisibility;
pub mod keyframe;
pub mod keyframe_database;
pub mod map;
pub mod map_ba;
pub mod map_point;

#[cfg(test)]
mod map_tests;
