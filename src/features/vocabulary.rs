//! The bag-of-words vocabulary for place recognition and BoW matching, after DBoW2's
//! `TemplatedVocabulary` with ORB descriptors (`FORB`), as ORB-SLAM2 uses it.
//!
//! # Training
//! Hierarchical k-means ([`Vocabulary::train`]): the descriptors of all training images are
//! clustered into `k` groups, each group again into `k`, down to `levels` levels (the root is
//! level 0, the words are the leaves, at depth ≤ `levels`). As DBoW2:
//! - seeding is k-means++ from a seeded RNG, with probabilities proportional to the squared
//!   Hamming distance to the nearest centre chosen so far (Arthur & Vassilvitskii; DBoW2 uses
//!   the distance itself, which too often puts two seeds into one tight cluster);
//! - a group with at most `k` descriptors gets one cluster per descriptor;
//! - the centre of a cluster is the per-bit majority of its descriptors (a bit is set when at
//!   least half of the descriptors have it: `FORB::meanValue`);
//! - iterations stop when no assignment changes. Unlike DBoW2 there is also an iteration cap
//!   ([`TrainOptions::max_iterations`]), and clusters that end up empty are dropped instead of
//!   becoming words without descriptors; a cluster whose descriptors are all equal is not split.
//! - word weights are TF-IDF: `idf(w) = ln(N / N_w)` with `N` training images and `N_w` the
//!   images having at least one descriptor in `w`.
//!
//! Node ids follow DBoW2's creation order (all children of a node get consecutive ids, then each
//! child's subtree is built in turn, depth first), word ids are the leaves in node-id order.
//! Subtrees are built in parallel with rayon, and every k-means step draws from an RNG seeded by
//! the training seed and its position in the tree, so the result (and the file bytes) do not
//! depend on the number of threads.
//!
//! # Use
//! [`Vocabulary::transform`] turns the descriptors of a frame into a [`BowVector`] (word →
//! TF-IDF weight, L1-normalised) and a [`FeatureVector`] (the direct index: node at
//! `levels − levels_up` → feature indices; ORB-SLAM2 uses `levels_up = 4`).
//! [`BowVector::score`] is DBoW2's L1 score `1 − ½‖v − w‖₁` of two L1-normalised vectors,
//! 1 for equal vectors, 0 for vectors without a common word.
//!
//! # File format (version 1, little-endian)
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `b"SLAMVOC\0"` |
//! | 8 | 4 | `version` (u32, 1) |
//! | 12 | 4 | `k` (u32, branching factor) |
//! | 16 | 4 | `levels` (u32, depth of the tree) |
//! | 20 | 1 | `scoring` (u8, 0 = L1) |
//! | 21 | 1 | `weighting` (u8, 0 = TF-IDF) |
//! | 22 | 2 | reserved, 0 |
//! | 24 | 4 | `node_count` (u32, root included) |
//! | 28 | 4 | `word_count` (u32, the number of leaves) |
//! | 32 | 4 | `info_length` (u32) |
//! | 36 | `info_length` | `info`: UTF-8 JSON of [`TrainingInfo`] |
//! | … | 40 per node | for node ids 1 … `node_count − 1`: `parent` (u32, < id), `descriptor` (32 bytes), `weight` (f32; 0 for inner nodes) |
//! | end − 8 | 8 | `checksum` (u64, FNV-1a 64 of all preceding bytes) |
//!
//! [`Vocabulary::from_dbow2_text`] also reads DBoW2's text format (ORB-SLAM2's `ORBvoc.txt`:
//! a line `k L scoring weighting`, then one line `parent isLeaf d0 … d31 weight` per node in id
//! order, the root implicit); only L1 scoring with TF-IDF weights (`0 0`) is accepted.
//! [`Vocabulary::load_any`] picks the format by the magic bytes.
//!
//! The root (id 0) has no record. Children of a node are its records in id order, the words are
//! the nodes without children in id order. A load error names the file, the byte offset and the
//! field.

use crate::rng::SeededRng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::keypoint::{hamming_distance, Descriptor};

/// Index of a node of the vocabulary tree (0 is the root).
pub type NodeId = u32;
/// Index of a word (a leaf) of the vocabulary.
pub type WordId = u32;

/// The depth below the root of ORB-SLAM2's direct index: ORBvoc.txt has 6 levels and ORB-SLAM2
/// builds the index 4 levels above the words, at depth 2 (10² nodes for k = 10). Matching by
/// BoW (`SearchByBoW`, `SearchForTriangulation`) compares only features under the same node,
/// so the depth, not the distance from the words, is what keeps those searches as selective
/// as ORB-SLAM2's with a vocabulary of another depth.
pub const ORB_SLAM2_DIRECT_INDEX_DEPTH: u32 = 2;

/// Magic bytes that start a vocabulary file.
pub const FILE_MAGIC: &[u8; 8] = b"SLAMVOC\0";
/// The file format version this code writes and reads.
pub const FILE_VERSION: u32 = 1;

const HEADER_LENGTH: usize = 36;
const NODE_RECORD_LENGTH: usize = 4 + 32 + 4;
const CHECKSUM_LENGTH: usize = 8;
/// Groups larger than this are assigned to centres in parallel.
const PARALLEL_ASSIGNMENT_THRESHOLD: usize = 8192;

/// Errors of training, loading and saving a vocabulary.
#[derive(Debug, thiserror::Error)]
pub enum VocabularyError {
    /// The vocabulary file could not be read.
    #[error("{path}: cannot read")]
    Read {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The vocabulary file could not be written.
    #[error("{path}: cannot write")]
    Write {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid vocabulary.
    #[error("{path}: byte offset {offset}, field `{field}`: {message}")]
    Format {
        /// The file (or the origin given to [`Vocabulary::from_bytes`]).
        path: PathBuf,
        /// Byte offset of the bad field.
        offset: usize,
        /// The field name of the module doc's table.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A line of a DBoW2 text vocabulary (`ORBvoc.txt`) is malformed.
    #[error("{path}:{line}: {message}")]
    TextFormat {
        /// The file.
        path: PathBuf,
        /// The 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// Bad training options or training data.
    #[error("vocabulary training: {0}")]
    Training(String),
    /// A direct-index depth outside the tree.
    #[error("direct index depth {depth} is outside the vocabulary's 1..={levels} levels")]
    DirectIndexDepth {
        /// The depth asked for.
        depth: u32,
        /// The vocabulary's levels.
        levels: u32,
    },
}

impl VocabularyError {
    /// Whether the error is caused by bad input (a bad file or bad options) rather than by I/O.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            VocabularyError::Read { .. }
                | VocabularyError::Format { .. }
                | VocabularyError::TextFormat { .. }
                | VocabularyError::Training(_)
                | VocabularyError::DirectIndexDepth { .. }
        )
    }
}

/// Options of [`Vocabulary::train`].
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    /// Branching factor (DBoW2 / ORB-SLAM2: 10).
    pub k: u32,
    /// Depth of the tree (ORB-SLAM2's ORBvoc: 6).
    pub levels: u32,
    /// Seed of the k-means++ seeding.
    pub seed: u64,
    /// Cap on the k-means iterations of one node (DBoW2 has none).
    pub max_iterations: u32,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            k: 10,
            levels: 5,
            seed: 0x5eed_b0b0,
            max_iterations: 100,
        }
    }
}

/// What a vocabulary was trained on (stored in the file).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TrainingInfo {
    /// Number of training images.
    pub images: u64,
    /// Number of training descriptors.
    pub descriptors: u64,
    /// The k-means seed.
    pub seed: u64,
    /// The iteration cap used.
    pub max_iterations: u32,
    /// Where the images came from (dataset folders), free text.
    #[serde(default)]
    pub sources: Vec<String>,
    /// The feature extractor, free text (e.g. `slamopt ORB, 1000 features`).
    #[serde(default)]
    pub extractor: String,
}

/// One node of the tree.
#[derive(Debug, Clone, PartialEq)]
struct Node {
    parent: NodeId,
    children: Vec<NodeId>,
    descriptor: Descriptor,
    /// TF-IDF weight (words only; 0 for inner nodes).
    weight: f32,
    /// The word id of a leaf.
    word: Option<WordId>,
    depth: u32,
}

/// A bag-of-words vector: word → weight, sorted by word id.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BowVector(pub BTreeMap<WordId, f64>);

impl BowVector {
    /// Adds `weight` to the entry of `word`.
    pub fn add_weight(&mut self, word: WordId, weight: f64) {
        *self.0.entry(word).or_insert(0.0) += weight;
    }

    /// Scales the vector to unit L1 norm (no change when it is zero).
    pub fn normalize_l1(&mut self) {
        let norm: f64 = self.0.values().map(|value| value.abs()).sum();
        if norm > 0.0 {
            for value in self.0.values_mut() {
                *value /= norm;
            }
        }
    }

    /// DBoW2's L1 score of two L1-normalised vectors:
    /// `½ Σ_{common words} (|vᵢ| + |wᵢ| − |vᵢ − wᵢ|)` = `1 − ½‖v − w‖₁`, in [0, 1].
    pub fn score(&self, other: &BowVector) -> f64 {
        let mut sum = 0.0;
        let mut left = self.0.iter().peekable();
        let mut right = other.0.iter().peekable();
        while let (Some(&(&word_a, &a)), Some(&(&word_b, &b))) = (left.peek(), right.peek()) {
            match word_a.cmp(&word_b) {
                std::cmp::Ordering::Less => {
                    left.next();
                }
                std::cmp::Ordering::Greater => {
                    right.next();
                }
                std::cmp::Ordering::Equal => {
                    sum += a.abs() + b.abs() - (a - b).abs();
                    left.next();
                    right.next();
                }
            }
        }
        0.5 * sum
    }

    /// Number of words with a weight.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether no word has a weight.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// The direct index: vocabulary node → indices of the features under it, sorted by node id
/// (features in input order within a node).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FeatureVector(pub BTreeMap<NodeId, Vec<usize>>);

impl FeatureVector {
    /// Records feature `index` under `node`.
    pub fn add_feature(&mut self, node: NodeId, index: usize) {
        self.0.entry(node).or_default().push(index);
    }
}

/// A trained hierarchical vocabulary of binary descriptors.
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    k: u32,
    levels: u32,
    nodes: Vec<Node>,
    words: Vec<NodeId>,
    info: TrainingInfo,
    /// Depth below the root of the direct index the SLAM system builds with this vocabulary
    /// ([`ORB_SLAM2_DIRECT_INDEX_DEPTH`] unless set; not stored in the file).
    direct_index_depth: u32,
}

/// Entry of a built subtree: parent (0 = the subtree's root, j ≥ 1 = the subtree's (j−1)-th
/// entry), centre, and the training descriptors under it.
type SubtreeEntry = (u32, Descriptor);

/// A built subtree: its entries, and (descriptor index, local leaf id) of its descriptors.
type Subtree = (Vec<SubtreeEntry>, Vec<(u32, u32)>);

impl Vocabulary {
    /// Trains a vocabulary on the descriptors of training images (one list per image; the
    /// per-image grouping sets the IDF weights).
    pub fn train(
        images: &[Vec<Descriptor>],
        options: &TrainOptions,
    ) -> Result<Vocabulary, VocabularyError> {
        Vocabulary::train_with_leaves(images, options).map(|(vocabulary, _)| vocabulary)
    }

    /// [`Vocabulary::train`], also returning the node id of the leaf each training descriptor
    /// (in image order, flattened) was clustered into.
    fn train_with_leaves(
        images: &[Vec<Descriptor>],
        options: &TrainOptions,
    ) -> Result<(Vocabulary, Vec<NodeId>), VocabularyError> {
        if options.k < 2 {
            return Err(VocabularyError::Training(format!(
                "k must be at least 2, got {}",
                options.k
            )));
        }
        if !(1..=16).contains(&options.levels) {
            return Err(VocabularyError::Training(format!(
                "levels must be within 1..=16, got {}",
                options.levels
            )));
        }
        if options.max_iterations == 0 {
            return Err(VocabularyError::Training(
                "max_iterations must be at least 1".to_string(),
            ));
        }
        let data: Vec<Descriptor> = images.iter().flatten().copied().collect();
        if data.is_empty() {
            return Err(VocabularyError::Training(
                "no training descriptors".to_string(),
            ));
        }
        if u32::try_from(data.len()).is_err() {
            return Err(VocabularyError::Training(format!(
                "too many training descriptors ({})",
                data.len()
            )));
        }
        let indices: Vec<u32> = (0..data.len() as u32).collect();
        let (entries, leaf_of) = build_subtree(&data, indices, 1, options, options.seed);
        let mut leaves = vec![0; data.len()];
        for (index, leaf) in leaf_of {
            leaves[index as usize] = leaf;
        }
        let mut parents = Vec::with_capacity(entries.len());
        let mut descriptors = Vec::with_capacity(entries.len());
        for (parent, descriptor) in entries {
            parents.push(parent);
            descriptors.push(descriptor);
        }
        let info = TrainingInfo {
            images: images.len() as u64,
            descriptors: data.len() as u64,
            seed: options.seed,
            max_iterations: options.max_iterations,
            sources: Vec::new(),
            extractor: String::new(),
        };
        let weights = vec![0.0; parents.len()];
        let mut vocabulary = assemble(
            options.k,
            options.levels,
            &parents,
            &descriptors,
            &weights,
            info,
        )
        .map_err(|(_, _, message)| {
            VocabularyError::Training(format!("internal tree inconsistency: {message}"))
        })?;
        vocabulary.set_idf_weights(images);
        Ok((vocabulary, leaves))
    }

    /// Sets the word weights to `ln(N / N_w)` over the training images.
    fn set_idf_weights(&mut self, images: &[Vec<Descriptor>]) {
        let per_image_words: Vec<Vec<WordId>> = images
            .par_iter()
            .map(|descriptors| {
                let mut words: Vec<WordId> = descriptors
                    .iter()
                    .map(|descriptor| self.descend(descriptor, None).0)
                    .collect();
                words.sort_unstable();
                words.dedup();
                words
            })
            .collect();
        let mut images_with_word = vec![0u64; self.words.len()];
        for words in &per_image_words {
            for &word in words {
                images_with_word[word as usize] += 1;
            }
        }
        let image_count = images.len() as f64;
        for (word, &count) in images_with_word.iter().enumerate() {
            let weight = if count > 0 {
                (image_count / count as f64).ln()
            } else {
                0.0
            };
            let node = self.words[word] as usize;
            self.nodes[node].weight = weight as f32;
        }
    }

    /// Branching factor.
    pub fn k(&self) -> u32 {
        self.k
    }

    /// Depth of the tree.
    pub fn levels(&self) -> u32 {
        self.levels
    }

    /// Number of words (leaves).
    pub fn word_count(&self) -> usize {
        self.words.len()
    }

    /// Number of nodes, root included.
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// What the vocabulary was trained on.
    pub fn info(&self) -> &TrainingInfo {
        &self.info
    }

    /// Replaces the training metadata (e.g. to record the sources and the extractor).
    pub fn set_info(&mut self, info: TrainingInfo) {
        self.info = info;
    }

    /// The TF-IDF weight of a word (`None` for an unknown id).
    pub fn word_weight(&self, word: WordId) -> Option<f32> {
        let node = *self.words.get(word as usize)?;
        Some(self.nodes[node as usize].weight)
    }

    /// The node id of a word (`None` for an unknown id).
    pub fn word_node(&self, word: WordId) -> Option<NodeId> {
        self.words.get(word as usize).copied()
    }

    /// The centre descriptor of a node (`None` for an unknown id).
    pub fn node_descriptor(&self, node: NodeId) -> Option<&Descriptor> {
        self.nodes.get(node as usize).map(|node| &node.descriptor)
    }

    /// The parent of a node (`None` for the root and unknown ids).
    pub fn node_parent(&self, node: NodeId) -> Option<NodeId> {
        if node == 0 {
            return None;
        }
        self.nodes.get(node as usize).map(|node| node.parent)
    }

    /// The depth below the root of the direct index (feature vector) the SLAM system builds
    /// with this vocabulary: [`ORB_SLAM2_DIRECT_INDEX_DEPTH`] unless set otherwise.
    pub fn direct_index_depth(&self) -> u32 {
        self.direct_index_depth
    }

    /// This vocabulary with the direct index at `depth` below the root (1 ≤ depth ≤ levels).
    pub fn with_direct_index_depth(mut self, depth: u32) -> Result<Vocabulary, VocabularyError> {
        if depth == 0 || depth > self.levels {
            return Err(VocabularyError::DirectIndexDepth {
                depth,
                levels: self.levels,
            });
        }
        self.direct_index_depth = depth;
        Ok(self)
    }

    /// The `levels_up` that puts the direct index at [`Vocabulary::direct_index_depth`]:
    /// with ORB-SLAM2's depth 2, its 4 for a 6-level vocabulary such as ORBvoc.txt and 3 for
    /// 5 levels.
    pub fn direct_index_levels_up(&self) -> u32 {
        self.levels.saturating_sub(self.direct_index_depth)
    }

    /// Descends the tree with one descriptor (nearest child at every level; the first in id
    /// order on ties) and returns its word, the word's weight, and the node passed at depth
    /// `levels − levels_up` (the root when that is ≤ 0; the word itself when the word is
    /// shallower).
    pub fn transform_one(&self, descriptor: &Descriptor, levels_up: u32) -> (WordId, f32, NodeId) {
        let (word, node) = self.descend(descriptor, Some(levels_up));
        let weight = self.nodes[self.words[word as usize] as usize].weight;
        (word, weight, node)
    }

    fn descend(&self, descriptor: &Descriptor, levels_up: Option<u32>) -> (WordId, NodeId) {
        let index_depth = levels_up.map_or(0, |up| self.levels.saturating_sub(up));
        let mut current: NodeId = 0;
        let mut index_node: NodeId = 0;
        loop {
            let node = &self.nodes[current as usize];
            if let Some(word) = node.word {
                return (word, index_node);
            }
            let mut best = node.children[0];
            let mut best_distance =
                hamming_distance(descriptor, &self.nodes[best as usize].descriptor);
            for &child in &node.children[1..] {
                let distance = hamming_distance(descriptor, &self.nodes[child as usize].descriptor);
                if distance < best_distance {
                    best_distance = distance;
                    best = child;
                }
            }
            current = best;
            if self.nodes[current as usize].depth <= index_depth {
                index_node = current;
            }
        }
    }

    /// The bag-of-words vector (TF-IDF, L1-normalised) and the direct index at
    /// `levels − levels_up` of a frame's descriptors, as DBoW2's `transform`.
    pub fn transform(
        &self,
        descriptors: &[Descriptor],
        levels_up: u32,
    ) -> (BowVector, FeatureVector) {
        let mut bow = BowVector::default();
        let mut features = FeatureVector::default();
        for (index, descriptor) in descriptors.iter().enumerate() {
            let (word, weight, node) = self.transform_one(descriptor, levels_up);
            if weight > 0.0 {
                bow.add_weight(word, f64::from(weight));
                features.add_feature(node, index);
            }
        }
        bow.normalize_l1();
        (bow, features)
    }

    /// The L1 score of two bag-of-words vectors ([`BowVector::score`]).
    pub fn score(&self, a: &BowVector, b: &BowVector) -> f64 {
        a.score(b)
    }

    /// The file bytes (format in the module doc).
    pub fn to_bytes(&self) -> Vec<u8> {
        let info = serde_json::to_vec(&self.info).unwrap_or_default();
        let mut bytes = Vec::with_capacity(
            HEADER_LENGTH + info.len() + NODE_RECORD_LENGTH * self.nodes.len() + CHECKSUM_LENGTH,
        );
        bytes.extend_from_slice(FILE_MAGIC);
        bytes.extend_from_slice(&FILE_VERSION.to_le_bytes());
        bytes.extend_from_slice(&self.k.to_le_bytes());
        bytes.extend_from_slice(&self.levels.to_le_bytes());
        bytes.extend_from_slice(&[0, 0, 0, 0]);
        bytes.extend_from_slice(&(self.nodes.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&(self.words.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&(info.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&info);
        for node in &self.nodes[1..] {
            bytes.extend_from_slice(&node.parent.to_le_bytes());
            bytes.extend_from_slice(&node.descriptor);
            bytes.extend_from_slice(&node.weight.to_le_bytes());
        }
        let checksum = fnv1a64(&bytes);
        bytes.extend_from_slice(&checksum.to_le_bytes());
        bytes
    }

    /// Parses file bytes; `origin` names the source in errors.
    pub fn from_bytes(bytes: &[u8], origin: &Path) -> Result<Vocabulary, VocabularyError> {
        let error = |offset: usize, field: &'static str, message: String| VocabularyError::Format {
            path: origin.to_path_buf(),
            offset,
            field,
            message,
        };
        let mut reader = ByteReader { bytes, offset: 0 };
        let magic = reader
            .take(8, "magic")
            .map_err(|(o, f, m)| error(o, f, m))?;
        if magic != FILE_MAGIC {
            return Err(error(
                0,
                "magic",
                "not a slamopt vocabulary file".to_string(),
            ));
        }
        let read_u32 =
            |reader: &mut ByteReader, field| reader.u32(field).map_err(|(o, f, m)| error(o, f, m));
        let version = read_u32(&mut reader, "version")?;
        if version != FILE_VERSION {
            return Err(error(
                8,
                "version",
                format!("unsupported version {version} (this build reads {FILE_VERSION})"),
            ));
        }
        let k = read_u32(&mut reader, "k")?;
        if k < 2 {
            return Err(error(12, "k", format!("must be at least 2, got {k}")));
        }
        let levels = read_u32(&mut reader, "levels")?;
        if !(1..=16).contains(&levels) {
            return Err(error(
                16,
                "levels",
                format!("must be within 1..=16, got {levels}"),
            ));
        }
        let flags = reader
            .take(4, "scoring")
            .map_err(|(o, f, m)| error(o, f, m))?;
        if flags[0] != 0 {
            return Err(error(
                20,
                "scoring",
                format!("unknown scoring {} (0 = L1)", flags[0]),
            ));
        }
        if flags[1] != 0 {
            return Err(error(
                21,
                "weighting",
                format!("unknown weighting {} (0 = TF-IDF)", flags[1]),
            ));
        }
        if flags[2] != 0 || flags[3] != 0 {
            return Err(error(22, "reserved", "must be 0".to_string()));
        }
        let node_count = read_u32(&mut reader, "node_count")? as usize;
        if node_count < 2 {
            return Err(error(
                24,
                "node_count",
                format!("must be at least 2, got {node_count}"),
            ));
        }
        let word_count = read_u32(&mut reader, "word_count")? as usize;
        let info_length = read_u32(&mut reader, "info_length")? as usize;
        let expected = HEADER_LENGTH
            .checked_add(info_length)
            .and_then(|n| n.checked_add(NODE_RECORD_LENGTH.checked_mul(node_count - 1)?))
            .and_then(|n| n.checked_add(CHECKSUM_LENGTH));
        match expected {
            Some(length) if length == bytes.len() => {}
            Some(length) => {
                return Err(error(
                    bytes.len().min(length),
                    "node_count",
                    format!(
                        "the header announces {length} bytes ({node_count} nodes, {info_length} info bytes) but the file has {}",
                        bytes.len()
                    ),
                ))
            }
            None => return Err(error(24, "node_count", "sizes overflow".to_string())),
        }
        let checksum_offset = bytes.len() - CHECKSUM_LENGTH;
        let mut stored = [0u8; 8];
        stored.copy_from_slice(&bytes[checksum_offset..]);
        let stored = u64::from_le_bytes(stored);
        let computed = fnv1a64(&bytes[..checksum_offset]);
        if stored != computed {
            return Err(error(
                checksum_offset,
                "checksum",
                format!("stored {stored:#018x}, computed {computed:#018x}: the file is corrupted"),
            ));
        }
        let info_bytes = reader
            .take(info_length, "info")
            .map_err(|(o, f, m)| error(o, f, m))?;
        let info: TrainingInfo = serde_json::from_slice(info_bytes)
            .map_err(|err| error(HEADER_LENGTH, "info", format!("bad JSON: {err}")))?;
        let mut parents = Vec::with_capacity(node_count - 1);
        let mut descriptors = Vec::with_capacity(node_count - 1);
        let mut weights = Vec::with_capacity(node_count - 1);
        let records_offset = reader.offset;
        for _ in 1..node_count {
            parents.push(read_u32(&mut reader, "parent")?);
            let mut descriptor = [0u8; 32];
            descriptor.copy_from_slice(
                reader
                    .take(32, "descriptor")
                    .map_err(|(o, f, m)| error(o, f, m))?,
            );
            descriptors.push(descriptor);
            let weight = f32::from_bits(read_u32(&mut reader, "weight")?);
            if !weight.is_finite() || weight < 0.0 {
                return Err(error(
                    reader.offset - 4,
                    "weight",
                    format!("must be finite and ≥ 0, got {weight}"),
                ));
            }
            weights.push(weight);
        }
        let vocabulary = assemble(k, levels, &parents, &descriptors, &weights, info).map_err(
            |(record, field, message)| {
                error(records_offset + record * NODE_RECORD_LENGTH, field, message)
            },
        )?;
        if vocabulary.words.len() != word_count {
            return Err(error(
                28,
                "word_count",
                format!(
                    "announces {word_count} words, the tree has {}",
                    vocabulary.words.len()
                ),
            ));
        }
        Ok(vocabulary)
    }

    /// Parses DBoW2's text format (ORB-SLAM2's `ORBvoc.txt`); `origin` names the source in
    /// errors, which carry the 1-based line.
    pub fn from_dbow2_text(text: &str, origin: &Path) -> Result<Vocabulary, VocabularyError> {
        let error = |line: usize, message: String| VocabularyError::TextFormat {
            path: origin.to_path_buf(),
            line,
            message,
        };
        let mut lines = text.lines().enumerate().map(|(i, line)| (i + 1, line));
        let (_, header) = lines.next().ok_or_else(|| {
            error(
                1,
                "empty file; expected `k L scoring weighting`".to_string(),
            )
        })?;
        let (k, levels) = parse_dbow2_header(header).map_err(|message| error(1, message))?;
        let mut parents = Vec::new();
        let mut descriptors = Vec::new();
        let mut weights = Vec::new();
        let mut leaf_flags = Vec::new();
        let mut line_of_record = Vec::new();
        for (number, line) in lines {
            let fields: Vec<&str> = line.split_whitespace().collect();
            if fields.is_empty() {
                continue;
            }
            if fields.len() != 35 {
                return Err(error(
                    number,
                    format!(
                        "expected 35 fields (parent isLeaf 32 bytes weight), got {}",
                        fields.len()
                    ),
                ));
            }
            let parent: u32 = fields[0]
                .parse()
                .map_err(|_| error(number, format!("parent `{}` is not an integer", fields[0])))?;
            let leaf = match fields[1] {
                "0" => false,
                "1" => true,
                other => return Err(error(number, format!("isLeaf `{other}` is not 0 or 1"))),
            };
            let mut descriptor = [0u8; 32];
            for (byte, field) in descriptor.iter_mut().zip(&fields[2..34]) {
                *byte = field.parse().map_err(|_| {
                    error(
                        number,
                        format!("descriptor byte `{field}` is not within 0..=255"),
                    )
                })?;
            }
            let weight: f32 = fields[34]
                .parse()
                .ok()
                .filter(|w: &f32| w.is_finite() && *w >= 0.0)
                .ok_or_else(|| {
                    error(
                        number,
                        format!("weight `{}` is not a finite number ≥ 0", fields[34]),
                    )
                })?;
            parents.push(parent);
            descriptors.push(descriptor);
            weights.push(if leaf { weight } else { 0.0 });
            leaf_flags.push(leaf);
            line_of_record.push(number);
        }
        let info = TrainingInfo {
            extractor: "DBoW2 text vocabulary".to_string(),
            sources: vec![origin.display().to_string()],
            ..TrainingInfo::default()
        };
        let line_of = |record: usize| line_of_record.get(record).copied().unwrap_or(2);
        let vocabulary = assemble(k, levels, &parents, &descriptors, &weights, info).map_err(
            |(record, field, message)| error(line_of(record), format!("{field}: {message}")),
        )?;
        for (record, &leaf) in leaf_flags.iter().enumerate() {
            if leaf != vocabulary.nodes[record + 1].word.is_some() {
                return Err(error(
                    line_of(record),
                    format!(
                        "isLeaf {} disagrees with the tree (node {} has {} children)",
                        u8::from(leaf),
                        record + 1,
                        vocabulary.nodes[record + 1].children.len()
                    ),
                ));
            }
        }
        Ok(vocabulary)
    }

    /// Checks the first bytes of a vocabulary file — slamopt's magic, or DBoW2's header line
    /// `k L scoring weighting` — without reading the tree, so that a file that is no vocabulary
    /// is refused before a run is stored, and returns its number of levels. The tree itself is
    /// checked when the run loads it.
    pub fn check_file_header(path: &Path) -> Result<u32, VocabularyError> {
        use std::io::Read as _;
        let read_error = |source| VocabularyError::Read {
            path: path.to_path_buf(),
            source,
        };
        let mut head = Vec::with_capacity(4096);
        std::fs::File::open(path)
            .map_err(read_error)?
            .take(4096)
            .read_to_end(&mut head)
            .map_err(read_error)?;
        Vocabulary::header_levels(&head, path)
    }

    /// The number of levels from the first bytes of a vocabulary (`head`, read from `origin`):
    /// slamopt's header after its magic, or DBoW2's header line.
    pub fn header_levels(head: &[u8], origin: &Path) -> Result<u32, VocabularyError> {
        if head.starts_with(FILE_MAGIC) {
            let mut reader = ByteReader {
                bytes: head,
                offset: FILE_MAGIC.len(),
            };
            let field_error = |(offset, field, message)| VocabularyError::Format {
                path: origin.to_path_buf(),
                offset,
                field,
                message,
            };
            reader.u32("version").map_err(field_error)?;
            reader.u32("k").map_err(field_error)?;
            return reader.u32("levels").map_err(field_error);
        }
        let text_error = |message: String| VocabularyError::TextFormat {
            path: origin.to_path_buf(),
            line: 1,
            message,
        };
        let line = head.split(|b| *b == b'\n').next().unwrap_or_default();
        let header = std::str::from_utf8(line).map_err(|_| {
            text_error("neither a slamopt vocabulary nor a DBoW2 text vocabulary".to_string())
        })?;
        if header.trim().is_empty() {
            return Err(text_error(
                "empty first line; expected `k L scoring weighting`".to_string(),
            ));
        }
        parse_dbow2_header(header.trim_end_matches('\r'))
            .map(|(_, levels)| levels)
            .map_err(text_error)
    }

    /// Reads a vocabulary file in slamopt's binary format or DBoW2's text format (by the
    /// magic bytes).
    pub fn load_any(path: &Path) -> Result<Vocabulary, VocabularyError> {
        let bytes = std::fs::read(path).map_err(|source| VocabularyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Vocabulary::from_file_bytes(&bytes, path)
    }

    /// Parses the bytes of a vocabulary file in slamopt's binary format or DBoW2's text format
    /// (by the magic bytes); `origin` names the file in errors.
    pub fn from_file_bytes(bytes: &[u8], origin: &Path) -> Result<Vocabulary, VocabularyError> {
        if bytes.starts_with(FILE_MAGIC) {
            return Vocabulary::from_bytes(bytes, origin);
        }
        let text = std::str::from_utf8(bytes).map_err(|err| VocabularyError::Format {
            path: origin.to_path_buf(),
            offset: err.valid_up_to(),
            field: "magic",
            message: "neither a slamopt vocabulary nor a DBoW2 text vocabulary".to_string(),
        })?;
        Vocabulary::from_dbow2_text(text, origin)
    }

    /// The vocabulary in DBoW2's text format, as DBoW2's `saveToTextFile` writes it and
    /// ORB-SLAM's `loadFromTextFile` reads it: a line `k L 0 0` (L1 scoring, TF-IDF), then
    /// one line `parent isLeaf d0 … d31 weight` per node in id order (the root implicit; the
    /// weight is 0 for inner nodes). There is no newline after the last line: ORB-SLAM's
    /// reader loops `while(!f.eof())` and would turn an empty last line into a node.
    /// [`Vocabulary::from_dbow2_text`] reads it back to the same tree and weights.
    pub fn to_dbow2_text(&self) -> String {
        let mut lines = Vec::with_capacity(self.nodes.len());
        lines.push(format!("{} {} 0 0", self.k, self.levels));
        for node in self.nodes.iter().skip(1) {
            let bytes: Vec<String> = node.descriptor.iter().map(u8::to_string).collect();
            lines.push(format!(
                "{} {} {} {}",
                node.parent,
                u8::from(node.word.is_some()),
                bytes.join(" "),
                node.weight
            ));
        }
        lines.join("\n")
    }

    /// Writes the vocabulary file.
    pub fn save(&self, path: &Path) -> Result<(), VocabularyError> {
        std::fs::write(path, self.to_bytes()).map_err(|source| VocabularyError::Write {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads a vocabulary file.
    pub fn load(path: &Path) -> Result<Vocabulary, VocabularyError> {
        let bytes = std::fs::read(path).map_err(|source| VocabularyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Vocabulary::from_bytes(&bytes, path)
    }
}

/// Builds the tree from per-node records of ids 1…n (parent, descriptor, weight). Errors carry
/// the record index (node id − 1) and the field.
fn assemble(
    k: u32,
    levels: u32,
    parents: &[u32],
    descriptors: &[Descriptor],
    weights: &[f32],
    info: TrainingInfo,
) -> Result<Vocabulary, (usize, &'static str, String)> {
    let mut nodes = Vec::with_capacity(parents.len() + 1);
    nodes.push(Node {
        parent: 0,
        children: Vec::new(),
        descriptor: [0; 32],
        weight: 0.0,
        word: None,
        depth: 0,
    });
    for (record, ((&parent, descriptor), &weight)) in
        parents.iter().zip(descriptors).zip(weights).enumerate()
    {
        let id = record + 1;
        if parent as usize >= id {
            return Err((
                record,
                "parent",
                format!("node {id} has parent {parent}, which is not an earlier node"),
            ));
        }
        let depth = nodes[parent as usize].depth + 1;
        if depth > levels {
            return Err((
                record,
                "parent",
                format!("node {id} is at depth {depth}, deeper than levels = {levels}"),
            ));
        }
        nodes[parent as usize].children.push(id as NodeId);
        if nodes[parent as usize].children.len() > k as usize {
            return Err((
                record,
                "parent",
                format!("node {parent} has more than k = {k} children"),
            ));
        }
        nodes.push(Node {
            parent,
            children: Vec::new(),
            descriptor: *descriptor,
            weight,
            word: None,
            depth,
        });
    }
    let mut words = Vec::new();
    for (id, node) in nodes.iter_mut().enumerate().skip(1) {
        if node.children.is_empty() {
            node.word = Some(words.len() as WordId);
            words.push(id as NodeId);
        } else if node.weight != 0.0 {
            return Err((
                id - 1,
                "weight",
                format!("inner node {id} has a weight ({})", node.weight),
            ));
        }
    }
    if nodes[0].children.is_empty() {
        return Err((0, "parent", "the root has no children".to_string()));
    }
    Ok(Vocabulary {
        k,
        levels,
        nodes,
        words,
        info,
        direct_index_depth: ORB_SLAM2_DIRECT_INDEX_DEPTH,
    })
}

/// Builds the subtree below a node holding `indices` at `depth` (its children's depth), in
/// DBoW2's id order: the node's children first, then each child's subtree. Also returns, for
/// every descriptor index, the local id of the leaf it was clustered into.
fn build_subtree(
    data: &[Descriptor],
    indices: Vec<u32>,
    depth: u32,
    options: &TrainOptions,
    seed: u64,
) -> Subtree {
    let clusters = kmeans(
        data,
        &indices,
        options.k as usize,
        options.max_iterations,
        seed,
    );
    drop(indices);
    let subtrees: Vec<Option<Subtree>> = clusters
        .par_iter()
        .enumerate()
        .map(|(child, (centre, members))| {
            let splittable = depth < options.levels
                && members.len() > 1
                && members.iter().any(|&m| data[m as usize] != *centre);
            splittable.then(|| {
                let child_seed = split_seed(seed, child as u64);
                build_subtree(data, members.clone(), depth + 1, options, child_seed)
            })
        })
        .collect();
    let mut entries: Vec<SubtreeEntry> = clusters.iter().map(|(centre, _)| (0, *centre)).collect();
    let mut leaves: Vec<(u32, u32)> = Vec::new();
    for (child, (subtree, (_, members))) in subtrees.into_iter().zip(&clusters).enumerate() {
        // Local id of entry j of `entries` is j + 1; the child's own local id is child + 1.
        let child_id = child as u32 + 1;
        match subtree {
            None => leaves.extend(members.iter().map(|&m| (m, child_id))),
            Some((subtree, subtree_leaves)) => {
                let offset = entries.len() as u32;
                entries.extend(subtree.into_iter().map(|(parent, centre)| {
                    let parent = if parent == 0 {
                        child_id
                    } else {
                        parent + offset
                    };
                    (parent, centre)
                }));
                leaves.extend(
                    subtree_leaves
                        .into_iter()
                        .map(|(m, leaf)| (m, leaf + offset)),
                );
            }
        }
    }
    (entries, leaves)
}

/// One k-means step of DBoW2 (`HKmeansStep` without the recursion): the non-empty clusters as
/// (centre, member indices), in cluster order.
fn kmeans(
    data: &[Descriptor],
    indices: &[u32],
    k: usize,
    max_iterations: u32,
    seed: u64,
) -> Vec<(Descriptor, Vec<u32>)> {
    if indices.len() <= k {
        return indices
            .iter()
            .map(|&i| (data[i as usize], vec![i]))
            .collect();
    }
    let mut rng = SeededRng::new(seed);
    let mut centres = kmeans_plus_plus(data, indices, k, &mut rng);
    let mut assignment = assign(data, indices, &centres);
    for _ in 1..max_iterations {
        let groups = group_members(indices, &assignment, centres.len());
        for (centre, members) in centres.iter_mut().zip(&groups) {
            if let Some(mean) = majority(members.iter().map(|&i| &data[i as usize])) {
                *centre = mean;
            }
        }
        let next = assign(data, indices, &centres);
        if next == assignment {
            break;
        }
        assignment = next;
    }
    let members = group_members(indices, &assignment, centres.len());
    centres
        .into_iter()
        .zip(members)
        .filter(|(_, members)| !members.is_empty())
        .collect()
}

/// k-means++ seeding: the first centre uniformly, each next one with probability proportional
/// to the squared Hamming distance to the nearest chosen centre; stops early (as DBoW2) when
/// every descriptor equals a centre.
fn kmeans_plus_plus(
    data: &[Descriptor],
    indices: &[u32],
    k: usize,
    rng: &mut SeededRng,
) -> Vec<Descriptor> {
    let first = indices[rng.index(indices.len())];
    let mut centres = vec![data[first as usize]];
    let mut nearest: Vec<u32> = indices
        .iter()
        .map(|&i| hamming_distance(&data[i as usize], &centres[0]))
        .collect();
    while centres.len() < k {
        let total: u64 = nearest.iter().map(|&d| u64::from(d * d)).sum();
        if total == 0 {
            break;
        }
        let cut = rng.index(total as usize) as u64 + 1;
        let mut running = 0u64;
        let mut chosen = indices.len() - 1;
        for (position, &distance) in nearest.iter().enumerate() {
            running += u64::from(distance * distance);
            if running >= cut {
                chosen = position;
                break;
            }
        }
        let centre = data[indices[chosen] as usize];
        centres.push(centre);
        for (distance, &i) in nearest.iter_mut().zip(indices) {
            *distance = (*distance).min(hamming_distance(&data[i as usize], &centre));
        }
    }
    centres
}

/// The members of every cluster, in input order.
fn group_members(indices: &[u32], assignment: &[u32], clusters: usize) -> Vec<Vec<u32>> {
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); clusters];
    for (&index, &cluster) in indices.iter().zip(assignment) {
        members[cluster as usize].push(index);
    }
    members
}

/// Nearest centre of every descriptor (first in order on ties).
fn assign(data: &[Descriptor], indices: &[u32], centres: &[Descriptor]) -> Vec<u32> {
    let nearest = |&i: &u32| -> u32 {
        let descriptor = &data[i as usize];
        let mut best = 0;
        let mut best_distance = u32::MAX;
        for (cluster, centre) in centres.iter().enumerate() {
            let distance = hamming_distance(descriptor, centre);
            if distance < best_distance {
                best_distance = distance;
                best = cluster as u32;
            }
        }
        best
    };
    if indices.len() > PARALLEL_ASSIGNMENT_THRESHOLD {
        indices.par_iter().with_min_len(1024).map(nearest).collect()
    } else {
        indices.iter().map(nearest).collect()
    }
}

/// Per-bit majority of binary descriptors (DBoW2's `FORB::meanValue`: a bit is set when at least
/// half of the descriptors have it); `None` for no descriptors.
pub fn majority<'a>(descriptors: impl IntoIterator<Item = &'a Descriptor>) -> Option<Descriptor> {
    const LANE_ONES: u64 = 0x0101_0101_0101_0101;
    // lanes[word][bit]: byte lane j counts bit `bit` of byte 8·word + j, for up to 255
    // descriptors before it is flushed into `counts` (bit index 8·byte + bit).
    let mut counts = [0u32; 256];
    let mut lanes = [[0u64; 8]; 4];
    let mut pending = 0u32;
    let mut n = 0u32;
    let flush = |lanes: &mut [[u64; 8]; 4], counts: &mut [u32; 256]| {
        for (word, bits) in lanes.iter_mut().enumerate() {
            for (bit, lane) in bits.iter_mut().enumerate() {
                for (j, count) in lane.to_le_bytes().iter().enumerate() {
                    counts[(8 * word + j) * 8 + bit] += u32::from(*count);
                }
                *lane = 0;
            }
        }
    };
    for descriptor in descriptors {
        for (word, chunk) in descriptor.chunks_exact(8).enumerate() {
            let mut bytes = [0u8; 8];
            bytes.copy_from_slice(chunk);
            let value = u64::from_le_bytes(bytes);
            for (bit, lane) in lanes[word].iter_mut().enumerate() {
                *lane += (value >> bit) & LANE_ONES;
            }
        }
        n += 1;
        pending += 1;
        if pending == 255 {
            flush(&mut lanes, &mut counts);
            pending = 0;
        }
    }
    if n == 0 {
        return None;
    }
    flush(&mut lanes, &mut counts);
    let mut mean = [0u8; 32];
    for (bit, &count) in counts.iter().enumerate() {
        if 2 * count >= n {
            mean[bit / 8] |= 1 << (bit % 8);
        }
    }
    Some(mean)
}

/// The seed of child `child` of a node seeded with `seed`.
fn split_seed(seed: u64, child: u64) -> u64 {
    SeededRng::new(seed ^ (child + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15)).next_u64()
}

/// `k` and `L` of DBoW2's header line `k L scoring weighting`, or why it is not one.
fn parse_dbow2_header(header: &str) -> Result<(u32, u32), String> {
    let fields: Vec<&str> = header.split_whitespace().collect();
    let numbers: Option<Vec<u32>> = fields.iter().map(|f| f.parse().ok()).collect();
    let [k, levels, scoring, weighting] = match numbers.as_deref() {
        Some(&[k, levels, scoring, weighting]) => [k, levels, scoring, weighting],
        _ => {
            return Err(format!(
                "expected `k L scoring weighting` (4 integers), got `{header}`"
            ))
        }
    };
    if k < 2 || !(1..=16).contains(&levels) {
        return Err(format!(
            "k = {k} must be ≥ 2 and L = {levels} within 1..=16"
        ));
    }
    if scoring != 0 || weighting != 0 {
        return Err(format!(
            "scoring {scoring} / weighting {weighting}: only 0 0 (L1, TF-IDF) is supported"
        ));
    }
    Ok((k, levels))
}

/// The content hash a run records of its vocabulary file: FNV-1a 64 of the bytes, 16 lowercase
/// hex digits.
pub fn content_hash(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a64(bytes))
}

/// FNV-1a, 64 bits.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for &byte in bytes {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

/// Sequential little-endian reader with offsets for errors.
struct ByteReader<'a> {
    bytes: &'a [u8],
    offset: usize,
}

impl<'a> ByteReader<'a> {
    fn take(
        &mut self,
        length: usize,
        field: &'static str,
    ) -> Result<&'a [u8], (usize, &'static str, String)> {
        let end = self
            .offset
            .checked_add(length)
            .filter(|&end| end <= self.bytes.len());
        match end {
            Some(end) => {
                let slice = &self.bytes[self.offset..end];
                self.offset = end;
                Ok(slice)
            }
            None => Err((
                self.offset,
                field,
                format!(
                    "file ends after {} bytes, {length} more needed",
                    self.bytes.len()
                ),
            )),
        }
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, (usize, &'static str, String)> {
        let slice = self.take(4, field)?;
        let mut word = [0u8; 4];
        word.copy_from_slice(slice);
        Ok(u32::from_le_bytes(word))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `clusters` random centres, `per_cluster` members each with `noise` random bits flipped,
    /// spread over `images` images round-robin. Returns the images and each descriptor's cluster.
    pub(crate) fn clustered(
        clusters: usize,
        per_cluster: usize,
        noise: usize,
        images: usize,
        seed: u64,
    ) -> (Vec<Vec<Descriptor>>, Vec<Vec<usize>>) {
        let mut rng = SeededRng::new(seed);
        let centres: Vec<Descriptor> = (0..clusters).map(|_| random_descriptor(&mut rng)).collect();
        let mut out = vec![Vec::new(); images];
        let mut labels = vec![Vec::new(); images];
        let mut n = 0;
        for (label, centre) in centres.iter().enumerate() {
            for _ in 0..per_cluster {
                let mut d = *centre;
                for _ in 0..noise {
                    let bit = rng.index(256);
                    d[bit / 8] ^= 1 << (bit % 8);
                }
                out[n % images].push(d);
                labels[n % images].push(label);
                n += 1;
            }
        }
        (out, labels)
    }

    fn random_descriptor(rng: &mut SeededRng) -> Descriptor {
        let mut d = [0u8; 32];
        for chunk in d.chunks_exact_mut(8) {
            chunk.copy_from_slice(&rng.next_u64().to_le_bytes());
        }
        d
    }

    fn options(k: u32, levels: u32, seed: u64) -> TrainOptions {
        TrainOptions {
            k,
            levels,
            seed,
            max_iterations: 100,
        }
    }

    #[test]
    fn kmeans_recovers_planted_clusters() {
        for seed in 0..5 {
            let (images, labels) = clustered(10, 100, 6, 20, 100 + seed);
            let vocabulary = Vocabulary::train(&images, &options(10, 1, seed)).expect("trains");
            assert_eq!(vocabulary.word_count(), 10, "seed {seed}");
            let mut word_of_cluster = [None; 10];
            for (descriptors, labels) in images.iter().zip(&labels) {
                for (descriptor, &label) in descriptors.iter().zip(labels) {
                    let (word, _, _) = vocabulary.transform_one(descriptor, 0);
                    let expected = *word_of_cluster[label].get_or_insert(word);
                    assert_eq!(word, expected, "seed {seed}: cluster {label} split");
                }
            }
            let mut words: Vec<_> = word_of_cluster.iter().flatten().copied().collect();
            words.sort_unstable();
            words.dedup();
            assert_eq!(words.len(), 10, "seed {seed}: clusters merged");
        }
    }

    #[test]
    fn majority_matches_a_naive_bit_count_beyond_the_lane_flush() {
        let mut rng = SeededRng::new(5);
        for n in [1usize, 2, 254, 255, 256, 511, 1000] {
            let descriptors: Vec<Descriptor> =
                (0..n).map(|_| random_descriptor(&mut rng)).collect();
            let mut expected = [0u8; 32];
            for bit in 0..256 {
                let count = descriptors
                    .iter()
                    .filter(|d| d[bit / 8] & (1 << (bit % 8)) != 0)
                    .count();
                if 2 * count >= n {
                    expected[bit / 8] |= 1 << (bit % 8);
                }
            }
            assert_eq!(majority(&descriptors), Some(expected), "n = {n}");
        }
    }

    #[test]
    fn majority_is_per_bit_with_ties_set() {
        let a = [0b0000_0011u8; 32];
        let b = [0b0000_0001u8; 32];
        let c = [0b0000_0100u8; 32];
        assert_eq!(majority([&a, &b, &c]), Some([0b0000_0001; 32]));
        assert_eq!(majority([&a, &c]), Some([0b0000_0111; 32]));
        assert_eq!(majority(std::iter::empty()), None);
    }

    #[test]
    fn idf_weights_are_ln_of_images_over_images_with_the_word() {
        let (images, _) = clustered(40, 30, 20, 12, 7);
        let vocabulary = Vocabulary::train(&images, &options(4, 4, 1)).expect("trains");
        assert!(vocabulary.word_count() > 16);
        // IDF by hand for every word.
        let n = images.len() as f64;
        for word in 0..vocabulary.word_count() as WordId {
            let containing = images
                .iter()
                .filter(|image| {
                    image
                        .iter()
                        .any(|d| vocabulary.transform_one(d, 0).0 == word)
                })
                .count();
            let expected = if containing == 0 {
                0.0
            } else {
                (n / containing as f64).ln()
            };
            let weight = vocabulary.word_weight(word).expect("word exists");
            assert!((f64::from(weight) - expected).abs() < 1e-6, "word {word}");
        }
    }

    #[test]
    fn transform_of_every_training_descriptor_lands_in_the_leaf_it_was_clustered_into() {
        let (images, _) = clustered(50, 40, 30, 10, 23);
        let (vocabulary, leaves) =
            Vocabulary::train_with_leaves(&images, &options(5, 4, 9)).expect("trains");
        assert!(vocabulary.word_count() > 100);
        for (descriptor, &leaf) in images.iter().flatten().zip(&leaves) {
            let (word, _, _) = vocabulary.transform_one(descriptor, 0);
            assert_eq!(vocabulary.word_node(word), Some(leaf));
        }
    }

    #[test]
    fn few_descriptors_become_one_word_each() {
        // With levels = 1 and at most k descriptors each descriptor becomes its own word.
        let (images, _) = clustered(8, 1, 0, 2, 3);
        let vocabulary = Vocabulary::train(&images, &options(10, 3, 0)).expect("trains");
        assert_eq!(vocabulary.word_count(), 8);
        let mut seen = std::collections::BTreeSet::new();
        for descriptor in images.iter().flatten() {
            let (word, _, _) = vocabulary.transform_one(descriptor, 0);
            let node = vocabulary.word_node(word).expect("word exists");
            assert_eq!(vocabulary.node_descriptor(node), Some(descriptor));
            assert!(seen.insert(word));
        }
    }

    #[test]
    fn score_of_self_is_one_disjoint_is_zero_and_matches_hand_computation() {
        let mut a = BowVector::default();
        a.add_weight(1, 2.0);
        a.add_weight(3, 1.0);
        a.add_weight(5, 1.0);
        a.normalize_l1(); // 0.5, 0.25, 0.25
        let mut b = BowVector::default();
        b.add_weight(3, 1.0);
        b.add_weight(5, 3.0);
        b.add_weight(7, 4.0);
        b.normalize_l1(); // 0.125, 0.375, 0.5
        assert!((a.score(&a) - 1.0).abs() < 1e-12);
        let mut c = BowVector::default();
        c.add_weight(2, 1.0);
        c.normalize_l1();
        assert_eq!(a.score(&c), 0.0);
        // 1 − ½‖a − b‖₁ = 1 − ½(0.5 + 0.125 + 0.125 + 0.5) = 0.375 = min(.25,.125) + min(.25,.375)
        assert!((a.score(&b) - 0.375).abs() < 1e-12);
        assert!((b.score(&a) - 0.375).abs() < 1e-12);
    }

    #[test]
    fn transform_builds_a_normalised_bow_vector_and_the_direct_index() {
        let (images, _) = clustered(30, 40, 15, 10, 11);
        let vocabulary = Vocabulary::train(&images, &options(3, 4, 5)).expect("trains");
        let frame = &images[0];
        let (bow, features) = vocabulary.transform(frame, 2);
        let norm: f64 = bow.0.values().sum();
        assert!((norm - 1.0).abs() < 1e-9);
        assert!((vocabulary.score(&bow, &bow) - 1.0).abs() < 1e-9);
        let mut indexed: Vec<usize> = features.0.values().flatten().copied().collect();
        indexed.sort_unstable();
        let weighted: Vec<usize> = (0..frame.len())
            .filter(|&i| vocabulary.transform_one(&frame[i], 2).1 > 0.0)
            .collect();
        assert_eq!(indexed, weighted);
        for (&node, members) in &features.0 {
            assert!(vocabulary.nodes[node as usize].depth <= 2);
            for &i in members {
                // The indexed node is an ancestor (or self) of the feature's word.
                let (word, _, _) = vocabulary.transform_one(&frame[i], 2);
                let mut walk = vocabulary.word_node(word).expect("word exists");
                while walk != node && walk != 0 {
                    walk = vocabulary.nodes[walk as usize].parent;
                }
                assert_eq!(walk, node);
            }
        }
    }

    #[test]
    fn file_round_trip_is_exact() {
        let (images, _) = clustered(20, 30, 20, 8, 13);
        let mut vocabulary = Vocabulary::train(&images, &options(5, 3, 2)).expect("trains");
        vocabulary.set_info(TrainingInfo {
            sources: vec!["synthetic".to_string()],
            extractor: "test".to_string(),
            ..vocabulary.info().clone()
        });
        let bytes = vocabulary.to_bytes();
        let loaded = Vocabulary::from_bytes(&bytes, Path::new("mem.voc")).expect("loads");
        assert_eq!(loaded, vocabulary);
        assert_eq!(loaded.to_bytes(), bytes);
    }

    #[test]
    fn truncated_or_corrupted_files_give_errors_naming_offset_and_field() {
        let (images, _) = clustered(10, 20, 20, 4, 17);
        let bytes = Vocabulary::train(&images, &options(4, 2, 2))
            .expect("trains")
            .to_bytes();
        let origin = Path::new("bad.voc");
        for length in [
            0,
            5,
            8,
            20,
            35,
            HEADER_LENGTH + 3,
            bytes.len() / 2,
            bytes.len() - 1,
        ] {
            let err = Vocabulary::from_bytes(&bytes[..length], origin).expect_err("truncated");
            let text = err.to_string();
            assert!(text.starts_with("bad.voc: byte offset"), "{text}");
            assert!(err.is_bad_input());
        }
        for position in [0, 9, 13, 17, 20, 25, 40, bytes.len() / 2, bytes.len() - 1] {
            let mut corrupted = bytes.clone();
            corrupted[position] ^= 0x40;
            let err = Vocabulary::from_bytes(&corrupted, origin).expect_err("corrupted");
            assert!(matches!(err, VocabularyError::Format { .. }), "{err}");
        }
        let mut wrong_magic = bytes.clone();
        wrong_magic[0] = b'X';
        let text = Vocabulary::from_bytes(&wrong_magic, origin)
            .expect_err("magic")
            .to_string();
        assert!(text.contains("field `magic`"), "{text}");
        let mut bad_parent = bytes.clone();
        let info_length = u32::from_le_bytes([bytes[32], bytes[33], bytes[34], bytes[35]]) as usize;
        let first_record = HEADER_LENGTH + info_length;
        bad_parent[first_record..first_record + 4].copy_from_slice(&7u32.to_le_bytes());
        let end = bad_parent.len() - CHECKSUM_LENGTH;
        let checksum = fnv1a64(&bad_parent[..end]);
        bad_parent[end..].copy_from_slice(&checksum.to_le_bytes());
        let text = Vocabulary::from_bytes(&bad_parent, origin)
            .expect_err("parent")
            .to_string();
        assert!(
            text.contains(&format!("byte offset {first_record}, field `parent`")),
            "{text}"
        );
    }

    /// The DBoW2 text lines of a vocabulary (as `saveToTextFile` writes them).
    fn dbow2_text(vocabulary: &Vocabulary) -> String {
        let mut text = format!("{} {} 0 0\n", vocabulary.k, vocabulary.levels);
        for node in &vocabulary.nodes[1..] {
            let bytes: Vec<String> = node.descriptor.iter().map(u8::to_string).collect();
            text.push_str(&format!(
                "{} {} {} {}\n",
                node.parent,
                u8::from(node.word.is_some()),
                bytes.join(" "),
                node.weight
            ));
        }
        text
    }

    #[test]
    fn dbow2_text_writer_round_trips_and_ends_without_a_newline() {
        let (images, _) = clustered(20, 30, 20, 8, 31);
        let vocabulary = Vocabulary::train(&images, &options(4, 3, 2)).expect("trains");
        let text = vocabulary.to_dbow2_text();
        assert!(!text.ends_with('\n'));
        assert_eq!(text, dbow2_text(&vocabulary).trim_end());
        assert_eq!(text.lines().count(), vocabulary.node_count());
        let loaded = Vocabulary::from_dbow2_text(&text, Path::new("out.txt")).expect("loads");
        assert_eq!(loaded.nodes, vocabulary.nodes);
        assert_eq!(loaded.words, vocabulary.words);
    }

    #[test]
    fn dbow2_text_vocabularies_load_with_the_same_tree_and_weights() {
        let (images, _) = clustered(20, 30, 20, 8, 29);
        let vocabulary = Vocabulary::train(&images, &options(4, 3, 2)).expect("trains");
        let text = dbow2_text(&vocabulary);
        let loaded = Vocabulary::from_dbow2_text(&text, Path::new("ORBvoc.txt")).expect("loads");
        assert_eq!(loaded.nodes, vocabulary.nodes);
        assert_eq!(loaded.words, vocabulary.words);
        let probe = &images[0];
        assert_eq!(loaded.transform(probe, 1), vocabulary.transform(probe, 1));

        let origin = Path::new("ORBvoc.txt");
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        let message = |lines: &[String]| {
            Vocabulary::from_dbow2_text(&lines.join("\n"), origin)
                .expect_err("malformed")
                .to_string()
        };
        let mut bad = lines.clone();
        bad[0] = "10 6 1 0".to_string();
        assert!(
            message(&bad).starts_with("ORBvoc.txt:1: scoring 1"),
            "{}",
            message(&bad)
        );
        bad = lines.clone();
        bad[3] = bad[3].replacen(' ', " 300 ", 2).replacen(" 300 ", " ", 1);
        assert!(
            message(&bad).starts_with("ORBvoc.txt:4:"),
            "{}",
            message(&bad)
        );
        bad = lines.clone();
        bad[2] = format!("{} extra", bad[2]);
        assert!(
            message(&bad).contains("ORBvoc.txt:3: expected 35 fields"),
            "{}",
            message(&bad)
        );
        // A leaf flag contradicting the tree: the first node has children.
        let first: Vec<&str> = lines[1].split_whitespace().collect();
        let mut flipped: Vec<String> = first.iter().map(|f| f.to_string()).collect();
        flipped[1] = "1".to_string();
        lines[1] = flipped.join(" ");
        assert!(
            message(&lines).contains("ORBvoc.txt:2: isLeaf 1 disagrees"),
            "{}",
            message(&lines)
        );
    }

    #[test]
    fn training_is_deterministic_for_any_thread_count() {
        let (images, _) = clustered(60, 300, 40, 30, 19);
        let train_with = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                Vocabulary::train(&images, &options(10, 3, 42))
                    .expect("trains")
                    .to_bytes()
            })
        };
        let one = train_with(1);
        let two = train_with(2);
        let again = train_with(2);
        assert_eq!(one, two);
        assert_eq!(two, again);
        let other_seed = Vocabulary::train(&images, &options(10, 3, 43))
            .expect("trains")
            .to_bytes();
        assert_ne!(one, other_seed);
    }

    #[test]
    fn bad_options_and_empty_data_are_errors() {
        let (images, _) = clustered(2, 2, 0, 1, 1);
        assert!(Vocabulary::train(&images, &options(1, 3, 0)).is_err());
        assert!(Vocabulary::train(&images, &options(10, 0, 0)).is_err());
        assert!(Vocabulary::train(&[Vec::new()], &options(10, 3, 0)).is_err());
    }

    #[test]
    fn the_direct_index_sits_at_its_depth_below_the_root() {
        let (images, _) = clustered(20, 30, 20, 8, 13);
        let vocabulary = Vocabulary::train(&images, &options(3, 4, 2)).expect("trains");
        assert_eq!(
            vocabulary.direct_index_depth(),
            ORB_SLAM2_DIRECT_INDEX_DEPTH
        );
        assert_eq!(vocabulary.direct_index_levels_up(), 2, "4 levels, depth 2");
        let probe = &images[0];
        for depth in 1..=4 {
            let at = vocabulary
                .clone()
                .with_direct_index_depth(depth)
                .expect("inside the tree");
            assert_eq!(at.direct_index_levels_up(), 4 - depth);
            let (bow, features) = at.transform(probe, at.direct_index_levels_up());
            assert_eq!(
                bow,
                vocabulary.transform(probe, 0).0,
                "the words do not change"
            );
            // Every feature is filed under a node `depth` below the root (or under its word,
            // where a branch ends higher).
            let depth_of = |node: NodeId| {
                let mut up = 0;
                let mut current = node;
                while let Some(parent) = at.node_parent(current) {
                    current = parent;
                    up += 1;
                }
                up
            };
            let depths: Vec<u32> = features.0.keys().map(|node| depth_of(*node)).collect();
            assert!(depths.iter().all(|d| *d <= depth), "{depths:?}");
            assert!(depths.contains(&depth), "{depths:?}");
        }
        for bad in [0, 5] {
            let error = vocabulary
                .clone()
                .with_direct_index_depth(bad)
                .expect_err("outside the tree");
            assert!(error.to_string().contains("1..=4"), "{error}");
        }
    }
}
