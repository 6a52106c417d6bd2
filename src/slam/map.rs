//! The SLAM map: arenas of keyframes and map points addressed by typed ids, with the
//! observation bookkeeping between them (add/erase observations, fusion, erasure) kept
//! consistent so that no id ever dangles. The covisibility graph and spanning tree are in
//! [`crate::slam::covisibility`], the BA exporters in [`crate::slam::map_ba`].
//!
//! Single-threaded: ORB-SLAM2's mutexes become `&mut self`; a concurrent mode can wrap the
//! whole map in a `Mutex`.

use nalgebra::Vector3;
use thiserror::Error;

use crate::features::hamming_distance;
use crate::features::Descriptor;
use crate::slam::keyframe::{KeyFrame, KeyFrameData, KeyFrameId};
use crate::slam::keyframe_database::KeyFrameDatabase;
use crate::slam::map_point::{MapPoint, MapPointId};

/// Errors of map operations (bad ids or inconsistent input).
#[derive(Debug, Error, PartialEq)]
pub enum MapError {
    /// The keyframe id is unknown or the keyframe is bad.
    #[error("keyframe {0:?} is not in the map")]
    NoKeyFrame(KeyFrameId),
    /// The map point id is unknown or was erased.
    #[error("map point {0:?} is not in the map")]
    NoMapPoint(MapPointId),
    /// A keypoint index beyond the keyframe's keypoints.
    #[error("keyframe {keyframe:?} has no keypoint {index}")]
    NoKeypoint {
        /// The keyframe.
        keyframe: KeyFrameId,
        /// The index.
        index: usize,
    },
    /// Keyframe data with inconsistent per-keypoint arrays.
    #[error("keyframe data: {0}")]
    BadKeyFrameData(String),
    /// A BA output that does not fit the input it was built from.
    #[error("BA output field {field}: {reason}")]
    BadBaOutput {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
}

/// Counts describing the map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct MapStatistics {
    /// Keyframes in the map (not bad).
    pub keyframes: usize,
    /// Map points in the map.
    pub map_points: usize,
    /// Keyframe–point observations.
    pub observations: usize,
}

/// The map: keyframes, map points, their links and the keyframe database.
#[derive(Debug, Default)]
pub struct Map {
    pub(crate) keyframes: Vec<Option<KeyFrame>>,
    pub(crate) points: Vec<Option<MapPoint>>,
    pub(crate) replaced: Vec<Option<MapPointId>>,
    pub(crate) reference_points: Vec<MapPointId>,
    pub(crate) database: KeyFrameDatabase,
    max_keyframe_id: Option<KeyFrameId>,
}

impl Map {
    /// An empty map.
    pub fn new() -> Self {
        Map::default()
    }

    /// Removes everything; ids restart at 0 (ORB-SLAM2's reset).
    pub fn clear(&mut self) {
        *self = Map::default();
    }

    /// Adds a keyframe built from `data` (no map points yet, not in the database).
    pub fn add_keyframe(&mut self, data: KeyFrameData) -> Result<KeyFrameId, MapError> {
        let id = KeyFrameId(self.keyframes.len() as u32);
        let keyframe = KeyFrame::new(id, data).map_err(MapError::BadKeyFrameData)?;
        self.keyframes.push(Some(keyframe));
        self.max_keyframe_id = Some(id);
        Ok(id)
    }

    /// Adds a map point at `position` created by `reference` (no observations yet).
    pub fn add_map_point(
        &mut self,
        position: Vector3<f64>,
        reference: KeyFrameId,
    ) -> Result<MapPointId, MapError> {
        self.keyframe(reference)?;
        let id = MapPointId(self.points.len() as u32);
        self.points
            .push(Some(MapPoint::new(id, position, reference, [0; 32])));
        self.replaced.push(None);
        Ok(id)
    }

    /// The keyframe `id` if it is in the map (not bad).
    pub fn keyframe(&self, id: KeyFrameId) -> Result<&KeyFrame, MapError> {
        match self.keyframes.get(id.0 as usize) {
            Some(Some(kf)) if !kf.bad => Ok(kf),
            _ => Err(MapError::NoKeyFrame(id)),
        }
    }

    /// The keyframe `id`, bad ones included (they keep their relative pose to the parent).
    pub fn keyframe_any(&self, id: KeyFrameId) -> Option<&KeyFrame> {
        self.keyframes.get(id.0 as usize).and_then(Option::as_ref)
    }

    /// Mutable keyframe `id` if in the map.
    pub fn keyframe_mut(&mut self, id: KeyFrameId) -> Result<&mut KeyFrame, MapError> {
        match self.keyframes.get_mut(id.0 as usize) {
            Some(Some(kf)) if !kf.bad => Ok(kf),
            _ => Err(MapError::NoKeyFrame(id)),
        }
    }

    /// The map point `id` if in the map.
    pub fn map_point(&self, id: MapPointId) -> Result<&MapPoint, MapError> {
        self.points
            .get(id.0 as usize)
            .and_then(Option::as_ref)
            .ok_or(MapError::NoMapPoint(id))
    }

    /// Mutable map point `id` if in the map.
    pub fn map_point_mut(&mut self, id: MapPointId) -> Result<&mut MapPoint, MapError> {
        self.points
            .get_mut(id.0 as usize)
            .and_then(Option::as_mut)
            .ok_or(MapError::NoMapPoint(id))
    }

    /// True when the point was erased or fused away (`isBad`).
    pub fn is_point_bad(&self, id: MapPointId) -> bool {
        self.map_point(id).is_err()
    }

    /// The point that `id` was fused into, following the chain (`GetReplaced`); `None` when
    /// `id` was not replaced.
    pub fn replaced(&self, id: MapPointId) -> Option<MapPointId> {
        let mut current = *self.replaced.get(id.0 as usize)?;
        let mut result = None;
        while let Some(next) = current {
            result = Some(next);
            current = self.replaced.get(next.0 as usize).copied().flatten();
        }
        result
    }

    /// Ids of all keyframes in the map, ascending.
    pub fn keyframes_in_map(&self) -> Vec<KeyFrameId> {
        self.keyframes
            .iter()
            .flatten()
            .filter(|kf| !kf.bad)
            .map(|kf| kf.id)
            .collect()
    }

    /// Ids of all map points, ascending.
    pub fn map_points(&self) -> Vec<MapPointId> {
        self.points.iter().flatten().map(|p| p.id).collect()
    }

    /// Number of keyframes in the map.
    pub fn keyframe_count(&self) -> usize {
        self.keyframes.iter().flatten().filter(|kf| !kf.bad).count()
    }

    /// Number of map points.
    pub fn map_point_count(&self) -> usize {
        self.points.iter().flatten().count()
    }

    /// The largest keyframe id ever added (`GetMaxKFid`).
    pub fn max_keyframe_id(&self) -> Option<KeyFrameId> {
        self.max_keyframe_id
    }

    /// Sets the reference map points (the tracker's local map, for drawing).
    pub fn set_reference_map_points(&mut self, points: Vec<MapPointId>) {
        self.reference_points = points;
    }

    /// The reference map points that are still in the map.
    pub fn reference_map_points(&self) -> Vec<MapPointId> {
        self.reference_points
            .iter()
            .copied()
            .filter(|p| !self.is_point_bad(*p))
            .collect()
    }

    /// Keyframe, point and observation counts.
    pub fn statistics(&self) -> MapStatistics {
        MapStatistics {
            keyframes: self.keyframe_count(),
            map_points: self.map_point_count(),
            observations: self
                .points
                .iter()
                .flatten()
                .map(|p| p.observations.len())
                .sum(),
        }
    }

    /// Links keypoint `index` of `keyframe` and `point` both ways (`AddMapPoint` +
    /// `AddObservation`). A point already seen by the keyframe keeps its old index.
    pub fn add_observation(
        &mut self,
        point: MapPointId,
        keyframe: KeyFrameId,
        index: usize,
    ) -> Result<(), MapError> {
        self.map_point(point)?;
        let kf = self.keyframe_mut(keyframe)?;
        if index >= kf.map_points.len() {
            return Err(MapError::NoKeypoint { keyframe, index });
        }
        let stereo = kf.u_right[index] >= 0.0;
        let previous = kf.map_points[index];
        if self.map_point(point)?.observations.contains_key(&keyframe) {
            return Ok(());
        }
        if let Some(previous) = previous {
            if previous != point {
                self.erase_observation(previous, keyframe)?;
            }
        }
        let mp = self.map_point_mut(point)?;
        mp.observations.insert(keyframe, index);
        mp.observation_count += if stereo { 2 } else { 1 };
        self.keyframe_mut(keyframe)?.map_points[index] = Some(point);
        Ok(())
    }

    /// Removes the observation of `point` by `keyframe` both ways (`EraseMapPointMatch` +
    /// `EraseObservation`): re-elects the reference keyframe and erases the point when at most
    /// two observations (ORB-SLAM2 counting) remain.
    pub fn erase_observation(
        &mut self,
        point: MapPointId,
        keyframe: KeyFrameId,
    ) -> Result<(), MapError> {
        let mp = self.map_point_mut(point)?;
        let Some(index) = mp.observations.remove(&keyframe) else {
            return Ok(());
        };
        let stereo = self
            .keyframes
            .get(keyframe.0 as usize)
            .and_then(Option::as_ref)
            .is_some_and(|kf| kf.u_right.get(index).is_some_and(|u| *u >= 0.0));
        let mp = self.map_point_mut(point)?;
        mp.observation_count = mp
            .observation_count
            .saturating_sub(if stereo { 2 } else { 1 });
        if mp.reference_keyframe == keyframe {
            if let Some((first, _)) = mp.observations.iter().next() {
                mp.reference_keyframe = *first;
            }
        }
        let erase_point = mp.observation_count <= 2;
        if let Some(Some(kf)) = self.keyframes.get_mut(keyframe.0 as usize) {
            if kf.map_points.get(index) == Some(&Some(point)) {
                kf.map_points[index] = None;
            }
        }
        if erase_point {
            self.erase_map_point(point)?;
        }
        Ok(())
    }

    /// Erases `point` and all its observations (`MapPoint::SetBadFlag` + `EraseMapPoint`).
    pub fn erase_map_point(&mut self, point: MapPointId) -> Result<(), MapError> {
        let mp = self
            .points
            .get_mut(point.0 as usize)
            .and_then(Option::take)
            .ok_or(MapError::NoMapPoint(point))?;
        for (kf_id, index) in mp.observations {
            if let Some(Some(kf)) = self.keyframes.get_mut(kf_id.0 as usize) {
                if kf.map_points.get(index) == Some(&Some(point)) {
                    kf.map_points[index] = None;
                }
            }
        }
        Ok(())
    }

    /// Fuses `old` into `new` (`MapPoint::Replace`): moves the observations of `old` that `new`
    /// lacks, drops the others, adds the counters and erases `old`.
    pub fn replace_map_point(&mut self, old: MapPointId, new: MapPointId) -> Result<(), MapError> {
        if old == new {
            return Ok(());
        }
        self.map_point(new)?;
        let old_point = self
            .points
            .get_mut(old.0 as usize)
            .and_then(Option::take)
            .ok_or(MapError::NoMapPoint(old))?;
        self.replaced[old.0 as usize] = Some(new);
        for (kf_id, index) in &old_point.observations {
            let Some(Some(kf)) = self.keyframes.get_mut(kf_id.0 as usize) else {
                continue;
            };
            if kf.map_points.get(*index) == Some(&Some(old)) {
                kf.map_points[*index] = None;
            }
            let already = self
                .map_point(new)
                .is_ok_and(|p| p.observations.contains_key(kf_id));
            if !already {
                self.add_observation(new, *kf_id, *index)?;
            }
        }
        let mp = self.map_point_mut(new)?;
        mp.found += old_point.found;
        mp.visible += old_point.visible;
        self.compute_distinctive_descriptor(new)?;
        Ok(())
    }

    /// Picks the observation descriptor with the least median Hamming distance to the others
    /// (`ComputeDistinctiveDescriptors`).
    pub fn compute_distinctive_descriptor(&mut self, point: MapPointId) -> Result<(), MapError> {
        let mp = self.map_point(point)?;
        let descriptors: Vec<Descriptor> = mp
            .observations
            .iter()
            .filter_map(|(kf, index)| {
                self.keyframe(*kf)
                    .ok()
                    .and_then(|kf| kf.descriptors.get(*index).copied())
            })
            .collect();
        if descriptors.is_empty() {
            return Ok(());
        }
        let n = descriptors.len();
        let mut best = (u32::MAX, 0usize);
        for i in 0..n {
            let mut row: Vec<u32> = (0..n)
                .map(|j| hamming_distance(&descriptors[i], &descriptors[j]))
                .collect();
            row.sort_unstable();
            let median = row[(n - 1) / 2];
            if median < best.0 {
                best = (median, i);
            }
        }
        self.map_point_mut(point)?.descriptor = descriptors[best.1];
        Ok(())
    }

    /// Recomputes the mean viewing normal and the scale-invariance distances from the
    /// reference keyframe (`UpdateNormalAndDepth`).
    pub fn update_normal_and_depth(&mut self, point: MapPointId) -> Result<(), MapError> {
        let mp = self.map_point(point)?;
        if mp.observations.is_empty() {
            return Ok(());
        }
        let mut normal = Vector3::zeros();
        let mut count = 0.0;
        for kf_id in mp.observations.keys() {
            if let Ok(kf) = self.keyframe(*kf_id) {
                let ray = mp.position - kf.camera_centre();
                let norm = ray.norm();
                if norm > 0.0 {
                    normal += ray / norm;
                    count += 1.0;
                }
            }
        }
        let reference = self.keyframe(mp.reference_keyframe)?;
        let Some(index) = mp.observations.get(&mp.reference_keyframe).copied() else {
            return Ok(());
        };
        let distance = (mp.position - reference.camera_centre()).norm();
        let level = usize::from(reference.keypoints[index].octave)
            .min(reference.pyramid.levels().saturating_sub(1));
        let max_distance = distance * reference.pyramid.scale_factors[level];
        let top = reference
            .pyramid
            .scale_factors
            .last()
            .copied()
            .unwrap_or(1.0);
        let mp = self.map_point_mut(point)?;
        mp.max_distance = max_distance;
        mp.min_distance = max_distance / top;
        if count > 0.0 {
            mp.normal = normal / count;
        }
        Ok(())
    }

    /// The keyframe database (inverted index).
    pub fn database(&self) -> &KeyFrameDatabase {
        &self.database
    }

    /// Adds `keyframe` to the keyframe database (ORB-SLAM2 does it after the loop check).
    pub fn add_to_database(&mut self, keyframe: KeyFrameId) -> Result<(), MapError> {
        let kf = self.keyframes[self.keyframe(keyframe)?.id.0 as usize]
            .as_ref()
            .ok_or(MapError::NoKeyFrame(keyframe))?;
        self.database.add(keyframe, &kf.bow);
        Ok(())
    }

    /// Marks keyframes protected from erasure during loop closing (`SetNotErase`).
    pub fn set_not_erase(&mut self, keyframe: KeyFrameId) -> Result<(), MapError> {
        self.keyframe_mut(keyframe)?.not_erase = true;
        Ok(())
    }

    /// Lifts the protection (`SetErase`): when the keyframe has no loop edges and an erase was
    /// requested meanwhile, erases it now.
    pub fn set_erase(&mut self, keyframe: KeyFrameId) -> Result<(), MapError> {
        let kf = self.keyframe_mut(keyframe)?;
        if kf.loop_edges.is_empty() {
            kf.not_erase = false;
        }
        if kf.to_be_erased {
            self.set_bad_keyframe(keyframe)?;
        }
        Ok(())
    }

    /// Adds a loop edge between `a` and `b` (both protected from erasure, as in ORB-SLAM2).
    pub fn add_loop_edge(&mut self, a: KeyFrameId, b: KeyFrameId) -> Result<(), MapError> {
        self.keyframe(b)?;
        let kf = self.keyframe_mut(a)?;
        kf.not_erase = true;
        kf.loop_edges.insert(b);
        let kf = self.keyframe_mut(b)?;
        kf.not_erase = true;
        kf.loop_edges.insert(a);
        Ok(())
    }
}
