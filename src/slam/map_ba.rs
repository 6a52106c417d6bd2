//! Exporters from the map to the plain bundle-adjustment task inputs
//! ([`crate::problems::ba_types`]) and the write-back of their outputs, with the index ↔ id
//! mapping in between (ORB-SLAM2's `Optimizer::LocalBundleAdjustment` /
//! `GlobalBundleAdjustemnt` set-up and recovery).

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Vector3;

use crate::geometry::SE3;
use crate::problems::ba_types::{
    BaCamera, BaScene, GlobalBaInput, GlobalBaOutput, LocalBaInput, LocalBaOutput, Observation,
    PoseStorage,
};
use crate::slam::keyframe::{KeyFrame, KeyFrameId};
use crate::slam::map::{Map, MapError};
use crate::slam::map_point::MapPointId;

/// Which map objects the scene indices stand for.
#[derive(Clone, Debug, PartialEq)]
pub struct BaMapping {
    /// Scene keyframe index → keyframe id.
    pub keyframes: Vec<KeyFrameId>,
    /// Scene point index → map point id.
    pub points: Vec<MapPointId>,
    /// Scene keyframe indices held fixed.
    pub fixed: BTreeSet<usize>,
}

fn camera_of(kf: &KeyFrame) -> BaCamera {
    BaCamera {
        fx: kf.camera.fx,
        fy: kf.camera.fy,
        cx: kf.camera.cx,
        cy: kf.camera.cy,
        bf: kf.camera.bf,
    }
}

impl Map {
    /// The scene of `keyframes` (first ones first) and `points`, with every observation of
    /// those points by those keyframes, point by point in keyframe-id order.
    fn scene(
        &self,
        keyframes: &[KeyFrameId],
        fixed: &BTreeSet<usize>,
        points: &[MapPointId],
    ) -> Result<BaScene, MapError> {
        let first = keyframes
            .first()
            .ok_or(MapError::NoKeyFrame(KeyFrameId(0)))?;
        let first_kf = self.keyframe(*first)?;
        let index_of: BTreeMap<KeyFrameId, usize> =
            keyframes.iter().enumerate().map(|(i, k)| (*k, i)).collect();
        let mut observations = Vec::new();
        let mut positions = Vec::with_capacity(points.len());
        for (point_index, point) in points.iter().enumerate() {
            let mp = self.map_point(*point)?;
            positions.push([mp.position.x, mp.position.y, mp.position.z]);
            for (kf_id, kp_index) in &mp.observations {
                let Some(kf_index) = index_of.get(kf_id) else {
                    continue;
                };
                let kf = self.keyframe(*kf_id)?;
                let kp = kf.keypoints[*kp_index];
                let u_right = kf.u_right[*kp_index];
                observations.push(Observation {
                    keyframe: *kf_index,
                    point: point_index,
                    u: f64::from(kp.x),
                    v: f64::from(kp.y),
                    octave: usize::from(kp.octave),
                    u_right: (u_right >= 0.0).then_some(u_right),
                });
            }
        }
        let poses = keyframes
            .iter()
            .map(|k| self.keyframe(*k).map(|kf| kf.pose().to_storage()))
            .collect::<Result<Vec<PoseStorage>, MapError>>()?;
        Ok(BaScene {
            camera: camera_of(first_kf),
            inv_sigma2: first_kf.pyramid.inv_level_sigma2.clone(),
            keyframes: poses,
            fixed_keyframes: fixed.iter().copied().collect(),
            points: positions,
            observations,
        })
    }

    /// The local BA around `keyframe`: local keyframes = it and its covisibles, local points =
    /// their points, fixed keyframes = the other keyframes observing those points. When the
    /// map's first keyframe (id 0) is local it is put at index 0 and `fix_first_keyframe` set.
    pub fn local_ba_input(
        &self,
        keyframe: KeyFrameId,
    ) -> Result<(LocalBaInput, BaMapping), MapError> {
        let kf = self.keyframe(keyframe)?;
        let mut local: Vec<KeyFrameId> = vec![keyframe];
        local.extend(kf.covisibles().filter(|k| self.keyframe(*k).is_ok()));
        let local_set: BTreeSet<KeyFrameId> = local.iter().copied().collect();
        let mut points = Vec::new();
        let mut seen = BTreeSet::new();
        for k in &local {
            for point in self.keyframe(*k)?.map_points.iter().flatten() {
                if !self.is_point_bad(*point) && seen.insert(*point) {
                    points.push(*point);
                }
            }
        }
        let mut fixed_ids = BTreeSet::new();
        for point in &points {
            for k in self.map_point(*point)?.observations.keys() {
                if !local_set.contains(k) && self.keyframe(*k).is_ok() {
                    fixed_ids.insert(*k);
                }
            }
        }
        let root = KeyFrameId(0);
        let fix_first_keyframe = if let Some(pos) = local.iter().position(|k| *k == root) {
            local.swap(0, pos);
            true
        } else {
            false
        };
        let local_count = local.len();
        let mut keyframes = local;
        keyframes.extend(fixed_ids.iter().copied());
        let fixed: BTreeSet<usize> = (local_count..keyframes.len()).collect();
        let scene = self.scene(&keyframes, &fixed, &points)?;
        let mut fixed_all = fixed;
        if fix_first_keyframe {
            fixed_all.insert(0);
        }
        Ok((
            LocalBaInput {
                scene,
                fix_first_keyframe,
            },
            BaMapping {
                keyframes,
                points,
                fixed: fixed_all,
            },
        ))
    }

    /// Writes a local BA result back: erases the outlier observations first, then sets the
    /// free keyframes' poses and the surviving points' positions (refreshing normal and depth).
    pub fn apply_local_ba_output(
        &mut self,
        mapping: &BaMapping,
        output: &LocalBaOutput,
    ) -> Result<(), MapError> {
        self.check_lengths(mapping, &output.keyframes, output.points.len())?;
        for (i, (kf_index, point_index)) in output.erase.iter().enumerate() {
            let (Some(kf), Some(point)) = (
                mapping.keyframes.get(*kf_index),
                mapping.points.get(*point_index),
            ) else {
                return Err(MapError::BadBaOutput {
                    field: format!("erase[{i}]"),
                    reason: format!("index pair ({kf_index}, {point_index}) out of range"),
                });
            };
            if !self.is_point_bad(*point) {
                self.erase_observation(*point, *kf)?;
            }
        }
        self.write_back(mapping, &output.keyframes, &output.points, None)
    }

    /// The global BA of the whole map: all keyframes (id order), all points, keyframe id 0
    /// fixed, with ORB-SLAM2's `robust` flag and iteration count.
    pub fn global_ba_input(
        &self,
        robust: bool,
        iterations: usize,
    ) -> Result<(GlobalBaInput, BaMapping), MapError> {
        let keyframes = self.keyframes_in_map();
        let points = self.map_points();
        let fixed: BTreeSet<usize> = keyframes
            .iter()
            .position(|k| k.0 == 0)
            .into_iter()
            .collect();
        let scene = self.scene(&keyframes, &fixed, &points)?;
        Ok((
            GlobalBaInput {
                scene,
                robust,
                iterations,
            },
            BaMapping {
                keyframes,
                points,
                fixed,
            },
        ))
    }

    /// Writes a global BA result back (poses of free keyframes, optimised points).
    pub fn apply_global_ba_output(
        &mut self,
        mapping: &BaMapping,
        output: &GlobalBaOutput,
    ) -> Result<(), MapError> {
        self.check_lengths(mapping, &output.keyframes, output.points.len())?;
        if output.optimized_points.len() != mapping.points.len() {
            return Err(MapError::BadBaOutput {
                field: "optimized_points".into(),
                reason: format!(
                    "{} entries for {} points",
                    output.optimized_points.len(),
                    mapping.points.len()
                ),
            });
        }
        self.write_back(
            mapping,
            &output.keyframes,
            &output.points,
            Some(&output.optimized_points),
        )
    }

    fn check_lengths(
        &self,
        mapping: &BaMapping,
        keyframes: &[PoseStorage],
        points: usize,
    ) -> Result<(), MapError> {
        if keyframes.len() != mapping.keyframes.len() {
            return Err(MapError::BadBaOutput {
                field: "keyframes".into(),
                reason: format!(
                    "{} poses for {} keyframes",
                    keyframes.len(),
                    mapping.keyframes.len()
                ),
            });
        }
        if points != mapping.points.len() {
            return Err(MapError::BadBaOutput {
                field: "points".into(),
                reason: format!("{points} points for {}", mapping.points.len()),
            });
        }
        Ok(())
    }

    fn write_back(
        &mut self,
        mapping: &BaMapping,
        poses: &[PoseStorage],
        points: &[[f64; 3]],
        optimized: Option<&[bool]>,
    ) -> Result<(), MapError> {
        for (i, (kf_id, storage)) in mapping.keyframes.iter().zip(poses).enumerate() {
            if mapping.fixed.contains(&i) {
                continue;
            }
            let pose = SE3::try_from_storage(storage).map_err(|e| MapError::BadBaOutput {
                field: format!("keyframes[{i}]"),
                reason: e.to_string(),
            })?;
            if let Ok(kf) = self.keyframe_mut(*kf_id) {
                kf.set_pose(pose);
            }
        }
        for (i, (point, p)) in mapping.points.iter().zip(points).enumerate() {
            if optimized.is_some_and(|o| !o[i]) || self.is_point_bad(*point) {
                continue;
            }
            if !p.iter().all(|c| c.is_finite()) {
                return Err(MapError::BadBaOutput {
                    field: format!("points[{i}]"),
                    reason: "not finite".into(),
                });
            }
            self.map_point_mut(*point)?.position = Vector3::new(p[0], p[1], p[2]);
            self.update_normal_and_depth(*point)?;
        }
        Ok(())
    }
}
