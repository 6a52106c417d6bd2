//! The covisibility graph and the spanning tree of the map, as ORB-SLAM2's
//! `KeyFrame::UpdateConnections` and `KeyFrame::SetBadFlag` maintain them.
//!
//! The covisibility edges ([`crate::slam::keyframe::KeyFrame::connections`]: weight ≥ 15, or
//! the single best) are kept symmetric on both sides. ORB-SLAM2 also stores *every* keyframe
//! sharing a map point in the updated keyframe's `mConnectedKeyFrameWeights`, which its
//! `GetConnectedKeyFrames()` returns to loop detection (candidate exclusion, consistency
//! groups) and loop correction (new links); that set is kept as well
//! ([`crate::slam::keyframe::KeyFrame::connected_keyframes`]).

use std::collections::{BTreeMap, BTreeSet};

use crate::slam::keyframe::KeyFrameId;
use crate::slam::map::{Map, MapError};

/// Minimum shared map points for a covisibility edge (ORB-SLAM2's `th`).
pub const COVISIBILITY_THRESHOLD: usize = 15;

impl Map {
    /// Recomputes the covisibility edges of `keyframe` from its map points and, on the first
    /// connection, picks its spanning-tree parent (`UpdateConnections`).
    pub fn update_connections(&mut self, keyframe: KeyFrameId) -> Result<(), MapError> {
        let kf = self.keyframe(keyframe)?;
        let mut counter: BTreeMap<KeyFrameId, usize> = BTreeMap::new();
        for point in kf.map_points.iter().flatten() {
            let Ok(mp) = self.map_point(*point) else {
                continue;
            };
            for other in mp.observations.keys() {
                if *other != keyframe {
                    *counter.entry(*other).or_insert(0) += 1;
                }
            }
        }
        if counter.is_empty() {
            return Ok(());
        }
        let mut best: Option<(KeyFrameId, usize)> = None;
        for (other, weight) in &counter {
            if best.is_none_or(|(_, w)| *weight > w) {
                best = Some((*other, *weight));
            }
        }
        let mut kept: BTreeMap<KeyFrameId, usize> = counter
            .iter()
            .filter(|(_, w)| **w >= COVISIBILITY_THRESHOLD)
            .map(|(k, w)| (*k, *w))
            .collect();
        if kept.is_empty() {
            if let Some((other, weight)) = best {
                kept.insert(other, weight);
            }
        }
        let previous: Vec<KeyFrameId> = kf.connections.keys().copied().collect();
        for other in previous {
            if !kept.contains_key(&other) {
                if let Ok(o) = self.keyframe_mut(other) {
                    o.erase_connection(keyframe);
                }
            }
        }
        for (other, weight) in &kept {
            self.keyframe_mut(*other)?.add_connection(keyframe, *weight);
        }
        let kf = self.keyframe_mut(keyframe)?;
        kf.connections = kept;
        kf.shared_point_counts = counter;
        kf.update_best_covisibles();
        if kf.first_connection && keyframe.0 != 0 {
            kf.first_connection = false;
            if let Some((parent, _)) = kf.ordered_connections.first().copied() {
                kf.parent = Some(parent);
                self.keyframe_mut(parent)?.children.insert(keyframe);
            }
        }
        Ok(())
    }

    /// Erases `keyframe` (`SetBadFlag`): refuses the root (id 0), defers when protected by loop
    /// closing, removes its edges and observations, and re-parents its children: repeatedly the
    /// child with the strongest covisibility link to a parent candidate (initially the erased
    /// keyframe's parent, then every re-parented child) takes that candidate as parent; the
    /// children left over take the erased keyframe's parent. Returns whether it was erased.
    pub fn set_bad_keyframe(&mut self, keyframe: KeyFrameId) -> Result<bool, MapError> {
        let kf = self.keyframe_mut(keyframe)?;
        if keyframe.0 == 0 {
            return Ok(false);
        }
        if kf.not_erase {
            kf.to_be_erased = true;
            return Ok(false);
        }
        let connected: Vec<KeyFrameId> = kf.connected_keyframes().collect();
        let observed: Vec<_> = kf.map_points.iter().flatten().copied().collect();
        let loop_edges: Vec<KeyFrameId> = kf.loop_edges.iter().copied().collect();
        for other in connected {
            if let Ok(o) = self.keyframe_mut(other) {
                o.erase_connection(keyframe);
            }
        }
        for other in loop_edges {
            if let Ok(o) = self.keyframe_mut(other) {
                o.loop_edges.remove(&keyframe);
            }
        }
        for point in observed {
            if !self.is_point_bad(point) {
                self.erase_observation(point, keyframe)?;
            }
        }
        let kf = self.keyframe_mut(keyframe)?;
        kf.connections.clear();
        kf.shared_point_counts.clear();
        kf.ordered_connections.clear();
        kf.loop_edges.clear();
        let parent = kf.parent;
        let mut children: BTreeSet<KeyFrameId> = std::mem::take(&mut kf.children);
        children.retain(|c| self.keyframe(*c).is_ok());
        let mut candidates: BTreeSet<KeyFrameId> = parent.into_iter().collect();
        while !children.is_empty() {
            let mut best: Option<(KeyFrameId, KeyFrameId, usize)> = None;
            for child in &children {
                let child_kf = self.keyframe(*child)?;
                for neighbour in child_kf.covisibles() {
                    if candidates.contains(&neighbour) {
                        let w = child_kf.weight(neighbour);
                        if best.is_none_or(|(_, _, bw)| w > bw) {
                            best = Some((*child, neighbour, w));
                        }
                    }
                }
            }
            let Some((child, new_parent, _)) = best else {
                break;
            };
            self.change_parent(child, new_parent)?;
            candidates.insert(child);
            children.remove(&child);
        }
        for child in children {
            match parent {
                Some(p) => self.change_parent(child, p)?,
                None => self.keyframe_mut(child)?.parent = None,
            }
        }
        if let Some(p) = parent {
            let parent_pose = *self.keyframe(p)?.pose_inverse();
            if let Ok(pk) = self.keyframe_mut(p) {
                pk.children.remove(&keyframe);
            }
            let kf = self.keyframe_mut(keyframe)?;
            kf.pose_relative_to_parent = Some(*kf.pose() * parent_pose);
        }
        self.database.erase(keyframe);
        let kf = self.keyframe_mut(keyframe)?;
        kf.release_features();
        kf.bad = true;
        Ok(true)
    }

    /// Moves `child` under `parent` in the spanning tree (`ChangeParent`).
    pub fn change_parent(&mut self, child: KeyFrameId, parent: KeyFrameId) -> Result<(), MapError> {
        self.keyframe(parent)?;
        let old = self.keyframe(child)?.parent;
        if let Some(old) = old {
            if let Ok(o) = self.keyframe_mut(old) {
                o.children.remove(&child);
            }
        }
        self.keyframe_mut(child)?.parent = Some(parent);
        self.keyframe_mut(parent)?.children.insert(child);
        Ok(())
    }
}
