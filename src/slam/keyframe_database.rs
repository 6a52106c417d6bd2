//! The keyframe database: an inverted index from vocabulary word to the keyframes whose BoW
//! vector contains it, and ORB-SLAM2's loop and relocalisation candidate searches
//! (`KeyFrameDatabase::DetectLoopCandidates` / `DetectRelocalizationCandidates`).

use std::collections::{BTreeMap, BTreeSet, HashMap};

use crate::features::vocabulary::{BowVector, WordId};
use crate::slam::keyframe::KeyFrameId;
use crate::slam::map::{Map, MapError};

/// Inverted index word → keyframes (in insertion order).
#[derive(Clone, Debug, Default)]
pub struct KeyFrameDatabase {
    inverted: BTreeMap<WordId, Vec<KeyFrameId>>,
    words_of: BTreeMap<KeyFrameId, Vec<WordId>>,
}

impl KeyFrameDatabase {
    /// Indexes `keyframe` under every word of `bow` (re-adding replaces the old entry).
    pub fn add(&mut self, keyframe: KeyFrameId, bow: &BowVector) {
        self.erase(keyframe);
        let words: Vec<WordId> = bow.0.keys().copied().collect();
        for word in &words {
            self.inverted.entry(*word).or_default().push(keyframe);
        }
        self.words_of.insert(keyframe, words);
    }

    /// Removes `keyframe` from the index.
    pub fn erase(&mut self, keyframe: KeyFrameId) {
        if let Some(words) = self.words_of.remove(&keyframe) {
            for word in words {
                if let Some(list) = self.inverted.get_mut(&word) {
                    list.retain(|k| *k != keyframe);
                    if list.is_empty() {
                        self.inverted.remove(&word);
                    }
                }
            }
        }
    }

    /// True when `keyframe` is indexed.
    pub fn contains(&self, keyframe: KeyFrameId) -> bool {
        self.words_of.contains_key(&keyframe)
    }

    /// Number of indexed keyframes.
    pub fn len(&self) -> usize {
        self.words_of.len()
    }

    /// True when nothing is indexed.
    pub fn is_empty(&self) -> bool {
        self.words_of.is_empty()
    }

    /// Keyframes sharing words with `bow` (excluding `excluded`), with the number of shared
    /// words, in order of first encounter.
    fn sharing_words(
        &self,
        map: &Map,
        bow: &BowVector,
        excluded: &BTreeSet<KeyFrameId>,
    ) -> (Vec<KeyFrameId>, HashMap<KeyFrameId, usize>) {
        let mut order = Vec::new();
        let mut words: HashMap<KeyFrameId, usize> = HashMap::new();
        for word in bow.0.keys() {
            let Some(list) = self.inverted.get(word) else {
                continue;
            };
            for kf in list {
                if excluded.contains(kf) || map.keyframe(*kf).is_err() {
                    continue;
                }
                let count = words.entry(*kf).or_insert(0);
                if *count == 0 {
                    order.push(*kf);
                }
                *count += 1;
            }
        }
        (order, words)
    }
}

/// What a candidate search found: the candidates and, for explaining a miss, the best-scoring
/// keyframe among those scored (whether or not it reached the minimum score).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CandidateSearch {
    /// The candidates, in ORB-SLAM2's order.
    pub candidates: Vec<KeyFrameId>,
    /// The highest BoW score among the scored keyframes (more than 0.8 of the most shared
    /// words), with its keyframe.
    pub best_scored: Option<(KeyFrameId, f64)>,
    /// How many keyframes were scored.
    pub scored: usize,
}

/// The shared part of both searches: score the keyframes with ≥ 0.8·max common words, group
/// each with its 10 best covisibles, keep the best keyframe of every group whose accumulated
/// score exceeds 0.75 of the best group's.
fn candidates_from_scores(
    map: &Map,
    bow: &BowVector,
    order: &[KeyFrameId],
    words: &HashMap<KeyFrameId, usize>,
    min_score: Option<f64>,
) -> CandidateSearch {
    let max_common = order.iter().map(|k| words[k]).max().unwrap_or(0);
    let min_common = (max_common as f64 * 0.8) as usize;
    let mut scores: HashMap<KeyFrameId, f64> = HashMap::new();
    let mut scored: Vec<(f64, KeyFrameId)> = Vec::new();
    let mut best_scored: Option<(KeyFrameId, f64)> = None;
    for kf_id in order {
        if words[kf_id] <= min_common {
            continue;
        }
        let Ok(kf) = map.keyframe(*kf_id) else {
            continue;
        };
        let score = bow.score(&kf.bow);
        scores.insert(*kf_id, score);
        if best_scored.is_none_or(|(_, best)| score > best) {
            best_scored = Some((*kf_id, score));
        }
        if min_score.is_none_or(|m| score >= m) {
            scored.push((score, *kf_id));
        }
    }
    let mut search = CandidateSearch {
        candidates: Vec::new(),
        best_scored,
        scored: scores.len(),
    };
    if scored.is_empty() {
        return search;
    }
    let mut groups: Vec<(f64, KeyFrameId)> = Vec::new();
    let mut best_accumulated = min_score.unwrap_or(0.0);
    for (score, kf_id) in &scored {
        let Ok(kf) = map.keyframe(*kf_id) else {
            continue;
        };
        let mut best = (*score, *kf_id);
        let mut accumulated = *score;
        for neighbour in kf.best_covisibles(10) {
            if words.get(&neighbour).is_some_and(|w| *w > min_common) {
                if let Some(s) = scores.get(&neighbour) {
                    accumulated += s;
                    if *s > best.0 {
                        best = (*s, neighbour);
                    }
                }
            }
        }
        groups.push((accumulated, best.1));
        if accumulated > best_accumulated {
            best_accumulated = accumulated;
        }
    }
    let retain = 0.75 * best_accumulated;
    let mut seen = BTreeSet::new();
    for (accumulated, kf_id) in groups {
        if accumulated > retain && seen.insert(kf_id) {
            search.candidates.push(kf_id);
        }
    }
    search
}

impl Map {
    /// Loop candidates of `keyframe` among the indexed keyframes not connected to it
    /// (`DetectLoopCandidates`; `min_score` is the lowest BoW score of its covisibles).
    pub fn detect_loop_candidates(
        &self,
        keyframe: KeyFrameId,
        min_score: f64,
    ) -> Result<Vec<KeyFrameId>, MapError> {
        Ok(self
            .search_loop_candidates(keyframe, min_score, None)?
            .candidates)
    }

    /// [`Map::detect_loop_candidates`] with the best-scoring keyframe. "Connected" is
    /// ORB-SLAM2's `GetConnectedKeyFrames()`: every keyframe sharing a map point with it
    /// ([`crate::slam::keyframe::KeyFrame::connected_keyframes`]), not only the covisibility
    /// edges of weight ≥ 15.
    ///
    /// `revisit_after_s` (a departure from ORB-SLAM2, `None` by default): connected keyframes
    /// whose time stamp is at least that many seconds before the keyframe's stay candidates,
    /// so that a revisit tracking has already tied to the old map can still close a loop.
    pub fn search_loop_candidates(
        &self,
        keyframe: KeyFrameId,
        min_score: f64,
        revisit_after_s: Option<f64>,
    ) -> Result<CandidateSearch, MapError> {
        let kf = self.keyframe(keyframe)?;
        let excluded = self.loop_candidate_exclusions(keyframe, revisit_after_s)?;
        let (order, words) = self.database.sharing_words(self, &kf.bow, &excluded);
        if order.is_empty() {
            return Ok(CandidateSearch::default());
        }
        Ok(candidates_from_scores(
            self,
            &kf.bow,
            &order,
            &words,
            Some(min_score),
        ))
    }

    /// The keyframes that cannot be loop candidates of `keyframe`: itself and the keyframes
    /// connected to it, except (with `revisit_after_s`) those at least that much older.
    pub fn loop_candidate_exclusions(
        &self,
        keyframe: KeyFrameId,
        revisit_after_s: Option<f64>,
    ) -> Result<BTreeSet<KeyFrameId>, MapError> {
        let kf = self.keyframe(keyframe)?;
        let recent = |other: &KeyFrameId| {
            revisit_after_s.is_none_or(|gap| {
                self.keyframe(*other)
                    .map_or(true, |o| kf.timestamp - o.timestamp < gap)
            })
        };
        let mut excluded: BTreeSet<KeyFrameId> =
            kf.connected_keyframes().filter(|k| recent(k)).collect();
        excluded.insert(keyframe);
        Ok(excluded)
    }

    /// Relocalisation candidates for a frame's BoW vector (`DetectRelocalizationCandidates`).
    pub fn detect_relocalization_candidates(&self, bow: &BowVector) -> Vec<KeyFrameId> {
        let (order, words) = self.database.sharing_words(self, bow, &BTreeSet::new());
        if order.is_empty() {
            return Vec::new();
        }
        candidates_from_scores(self, bow, &order, &words, None).candidates
    }
}
