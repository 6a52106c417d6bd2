//! Dataset readers (TUM RGB-D, EuRoC ASL, KITTI odometry), ORB-SLAM2 settings YAML and the
//! synthetic sequence generator.
//!
//! Not yet implemented: filled by the visual front-end issue.

pub mod synth;
