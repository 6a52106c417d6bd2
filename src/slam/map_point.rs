//! Map points of the SLAM map: world position, representative descriptor, viewing normal and
//! scale-invariance distances, observations (keyframe → keypoint index) and the tracking
//! counters. The bookkeeping that touches keyframes too lives in [`crate::slam::map::Map`].

use std::collections::BTreeMap;

use nalgebra::Vector3;

use crate::features::Descriptor;
use crate::slam::keyframe::{KeyFrameId, ScalePyramid};

/// Typed index of a map point in the map's arena (ORB-SLAM2's `mnId`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct MapPointId(pub u32);

/// A 3-d point of the map.
#[derive(Clone, Debug)]
pub struct MapPoint {
    /// This point's id.
    pub id: MapPointId,
    /// World position.
    pub position: Vector3<f64>,
    /// Mean viewing direction (unit), `mNormalVector`.
    pub normal: Vector3<f64>,
    /// Representative descriptor (`mDescriptor`).
    pub descriptor: Descriptor,
    pub(crate) min_distance: f64,
    pub(crate) max_distance: f64,
    pub(crate) observations: BTreeMap<KeyFrameId, usize>,
    pub(crate) observation_count: usize,
    pub(crate) reference_keyframe: KeyFrameId,
    /// Id of the keyframe that created the point (`mnFirstKFid`).
    pub first_keyframe: KeyFrameId,
    pub(crate) visible: usize,
    pub(crate) found: usize,
}

impl MapPoint {
    pub(crate) fn new(
        id: MapPointId,
        position: Vector3<f64>,
        reference_keyframe: KeyFrameId,
        descriptor: Descriptor,
    ) -> Self {
        MapPoint {
            id,
            position,
            normal: Vector3::zeros(),
            descriptor,
            min_distance: 0.0,
            max_distance: 0.0,
            observations: BTreeMap::new(),
            observation_count: 0,
            reference_keyframe,
            first_keyframe: reference_keyframe,
            visible: 1,
            found: 1,
        }
    }

    /// Observations: keyframe → keypoint index.
    pub fn observations(&self) -> &BTreeMap<KeyFrameId, usize> {
        &self.observations
    }

    /// ORB-SLAM2's `Observations()`: monocular observations count 1, stereo ones 2.
    pub fn observation_count(&self) -> usize {
        self.observation_count
    }

    /// The keypoint index in `keyframe` observing this point (`GetIndexInKeyFrame`).
    pub fn index_in(&self, keyframe: KeyFrameId) -> Option<usize> {
        self.observations.get(&keyframe).copied()
    }

    /// Reference keyframe.
    pub fn reference_keyframe(&self) -> KeyFrameId {
        self.reference_keyframe
    }

    /// Minimum scale-invariance distance (`GetMinDistanceInvariance`: 0.8·min).
    pub fn min_distance_invariance(&self) -> f64 {
        0.8 * self.min_distance
    }

    /// Maximum scale-invariance distance (`GetMaxDistanceInvariance`: 1.2·max).
    pub fn max_distance_invariance(&self) -> f64 {
        1.2 * self.max_distance
    }

    /// Increases the "predicted visible" counter (`IncreaseVisible`).
    pub fn increase_visible(&mut self, n: usize) {
        self.visible += n;
    }

    /// Increases the "found in a frame" counter (`IncreaseFound`).
    pub fn increase_found(&mut self, n: usize) {
        self.found += n;
    }

    /// Visible counter.
    pub fn visible(&self) -> usize {
        self.visible
    }

    /// Found counter.
    pub fn found(&self) -> usize {
        self.found
    }

    /// found / visible (`GetFoundRatio`).
    pub fn found_ratio(&self) -> f64 {
        self.found as f64 / self.visible.max(1) as f64
    }

    /// The pyramid level at which the point should appear at `distance` (`PredictScale`).
    pub fn predict_scale(&self, distance: f64, pyramid: &ScalePyramid) -> usize {
        let ratio = self.max_distance / distance;
        let level = (ratio.ln() / pyramid.log_scale_factor).ceil();
        if level.is_nan() || level < 0.0 {
            return 0;
        }
        (level as usize).min(pyramid.levels().saturating_sub(1))
    }
}
