//! Descriptor matching: the building blocks of ORB-SLAM2's `ORBmatcher`, without map types.
//!
//! - Thresholds [`TH_HIGH`] / [`TH_LOW`] (Hamming distances 100 / 50) and the nearest /
//!   second-nearest ratio test (`nn_ratio`, strict: `best < ratio · second`, with the second
//!   best starting at 256 as in ORB-SLAM2, so a lone candidate passes).
//! - [`RotationHistogram`]: 30 bins of the keypoint-angle difference and `ComputeThreeMaxima`;
//!   matches outside the (up to) three fullest bins are dropped (a second / third maximum below
//!   10 % of the first is not kept). ORB-SLAM2 computes the bin as `round(rot · 1/30)`, which
//!   spreads [0°, 360°) over 13 bins of 30°; slamopt uses the 30 bins of 12° the constant names
//!   (`round(rot · 30/360)`, 30 wrapping to 0).
//! - [`search_in_window`]: each query is compared with the train features inside its window
//!   (a [`FeaturesInArea`] index, e.g. the feature grid, or [`KeyPointsInArea`]); a train feature
//!   keeps only its closest query (`SearchForInitialization`'s replacement rule).
//! - [`brute_force_match`]: every query against every train descriptor, with the ratio test.
//! - [`search_by_bow`]: `SearchByBoW` — only descriptors under the same vocabulary node of the
//!   direct index ([`FeatureVector`]) are compared; optional masks of which features have a map
//!   point.
//! - Epipolar helpers: [`epipolar_distance_squared`], [`check_dist_epipolar_line`]
//!   (`CheckDistEpipolarLine`: squared distance < 3.84 σ² of the octave), [`fundamental_12`]
//!   (`ComputeF12`) and [`level_sigma2`].
//!
//! Hamming distances use [`hamming_distance`] (u64 `count_ones`); in release builds for the
//! default x86-64 target (no `popcnt` target feature) `count_ones` compiles to the SWAR
//! bit-count sequence, which is portable; `-C target-cpu` is deliberately not used.

use nalgebra::{Matrix3, Vector3};

use super::keypoint::{hamming_distance, Descriptor, KeyPoint};
use super::vocabulary::FeatureVector;

/// The strict Hamming threshold of ORB-SLAM2 (BoW search, initialisation, fusion).
pub const TH_LOW: u32 = 50;
/// The loose Hamming threshold of ORB-SLAM2 (search by projection).
pub const TH_HIGH: u32 = 100;
/// Bins of the rotation histogram.
pub const HISTO_LENGTH: usize = 30;
/// The χ² (1 degree of freedom, 95 %) bound of the epipolar check, in units of σ².
pub const EPIPOLAR_CHI2: f32 = 3.84;

/// Errors of the matching functions (inconsistent inputs).
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MatcherError {
    /// Two inputs that describe the same features have different lengths.
    #[error("{what}: {left} entries but {right} expected")]
    LengthMismatch {
        /// Which input.
        what: &'static str,
        /// Its length.
        left: usize,
        /// The length it must have.
        right: usize,
    },
    /// A feature vector or area index names a feature that does not exist.
    #[error("{what}: feature index {index} out of range (0..{count})")]
    IndexOutOfRange {
        /// Which input.
        what: &'static str,
        /// The bad index.
        index: usize,
        /// The number of features.
        count: usize,
    },
}

/// A match between query feature `query` and train feature `train`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Match {
    /// Index into the query features.
    pub query: usize,
    /// Index into the train features.
    pub train: usize,
    /// Hamming distance of the two descriptors.
    pub distance: u32,
}

/// A set of features: keypoints and their descriptors, index-aligned.
#[derive(Debug, Clone, Copy)]
pub struct FeatureSet<'a> {
    /// The keypoints (angles for the rotation check, octaves for the level checks).
    pub keypoints: &'a [KeyPoint],
    /// The descriptors, one per keypoint.
    pub descriptors: &'a [Descriptor],
}

impl<'a> FeatureSet<'a> {
    /// Pairs keypoints and descriptors, checking that their counts agree.
    pub fn new(
        keypoints: &'a [KeyPoint],
        descriptors: &'a [Descriptor],
    ) -> Result<FeatureSet<'a>, MatcherError> {
        if keypoints.len() != descriptors.len() {
            return Err(MatcherError::LengthMismatch {
                what: "descriptors",
                left: descriptors.len(),
                right: keypoints.len(),
            });
        }
        Ok(FeatureSet {
            keypoints,
            descriptors,
        })
    }

    /// Number of features.
    pub fn len(&self) -> usize {
        self.descriptors.len()
    }

    /// Whether there are no features.
    pub fn is_empty(&self) -> bool {
        self.descriptors.is_empty()
    }
}

/// Best and second-best distances of a candidate search (ORB-SLAM2 starts both at 256).
#[derive(Debug, Clone, Copy)]
struct BestTwo {
    best: u32,
    best_index: usize,
    best_level: u8,
    second: u32,
    second_level: u8,
}

impl BestTwo {
    fn new() -> BestTwo {
        BestTwo {
            best: 256,
            best_index: usize::MAX,
            best_level: 0,
            second: 256,
            second_level: 0,
        }
    }

    fn offer(&mut self, distance: u32, index: usize, level: u8) {
        if distance < self.best {
            self.second = self.best;
            self.second_level = self.best_level;
            self.best = distance;
            self.best_index = index;
            self.best_level = level;
        } else if distance < self.second {
            self.second = distance;
            self.second_level = level;
        }
    }

    fn found(&self) -> bool {
        self.best_index != usize::MAX
    }
}

/// The ratio test: `best < ratio · second` (strict, as ORB-SLAM2).
pub fn passes_ratio(best: u32, second: u32, nn_ratio: f32) -> bool {
    (best as f32) < nn_ratio * second as f32
}

/// The 30-bin histogram of keypoint-angle differences of matches (ORB-SLAM2's `rotHist`).
#[derive(Debug, Clone, PartialEq)]
pub struct RotationHistogram {
    bins: Vec<Vec<usize>>,
}

impl Default for RotationHistogram {
    fn default() -> Self {
        RotationHistogram::new()
    }
}

impl RotationHistogram {
    /// An empty histogram of [`HISTO_LENGTH`] bins.
    pub fn new() -> RotationHistogram {
        RotationHistogram {
            bins: vec![Vec::new(); HISTO_LENGTH],
        }
    }

    /// The bin of the rotation `angle_a − angle_b` (degrees, wrapped to [0°, 360°)).
    pub fn bin_of(angle_a: f32, angle_b: f32) -> usize {
        let rotation = (angle_a - angle_b).rem_euclid(360.0);
        let bin = (rotation * (HISTO_LENGTH as f32 / 360.0)).round() as usize;
        bin % HISTO_LENGTH
    }

    /// Records `item` (e.g. a match index) with the rotation `angle_a − angle_b`.
    pub fn add(&mut self, angle_a: f32, angle_b: f32, item: usize) {
        self.bins[RotationHistogram::bin_of(angle_a, angle_b)].push(item);
    }

    /// The items of each bin.
    pub fn bins(&self) -> &[Vec<usize>] {
        &self.bins
    }

    /// ORB-SLAM2's `ComputeThreeMaxima`: the fullest bin, and the second and third fullest
    /// unless they hold less than 10 % of the first (the third is also dropped when the second
    /// is). Earlier bins win ties; empty bins are never maxima.
    pub fn three_maxima(&self) -> [Option<usize>; 3] {
        let (mut max1, mut max2, mut max3) = (0usize, 0usize, 0usize);
        let (mut ind1, mut ind2, mut ind3) = (None, None, None);
        for (bin, items) in self.bins.iter().enumerate() {
            let size = items.len();
            if size > max1 {
                (max3, ind3) = (max2, ind2);
                (max2, ind2) = (max1, ind1);
                (max1, ind1) = (size, Some(bin));
            } else if size > max2 {
                (max3, ind3) = (max2, ind2);
                (max2, ind2) = (size, Some(bin));
            } else if size > max3 {
                (max3, ind3) = (size, Some(bin));
            }
        }
        let tenth = 0.1 * max1 as f32;
        if (max2 as f32) < tenth {
            ind2 = None;
            ind3 = None;
        } else if (max3 as f32) < tenth {
            ind3 = None;
        }
        [ind1, ind2, ind3]
    }

    /// The items outside the bins kept by [`RotationHistogram::three_maxima`], sorted.
    pub fn inconsistent_items(&self) -> Vec<usize> {
        let kept = self.three_maxima();
        let mut items: Vec<usize> = self
            .bins
            .iter()
            .enumerate()
            .filter(|(bin, _)| !kept.contains(&Some(*bin)))
            .flat_map(|(_, items)| items.iter().copied())
            .collect();
        items.sort_unstable();
        items
    }
}

/// Keeps the matches whose rotation `angle(query) − angle(train)` falls into the dominant bins
/// of their [`RotationHistogram`]; order is preserved.
pub fn filter_by_rotation(
    matches: Vec<Match>,
    query_keypoints: &[KeyPoint],
    train_keypoints: &[KeyPoint],
) -> Result<Vec<Match>, MatcherError> {
    let query_angles = matches
        .iter()
        .map(|m| {
            query_keypoints
                .get(m.query)
                .map(|kp| kp.angle)
                .ok_or(MatcherError::IndexOutOfRange {
                    what: "query keypoints",
                    index: m.query,
                    count: query_keypoints.len(),
                })
        })
        .collect::<Result<Vec<f32>, MatcherError>>()?;
    let mut histogram = RotationHistogram::new();
    for (item, (m, query_angle)) in matches.iter().zip(query_angles).enumerate() {
        let train_angle = train_keypoints
            .get(m.train)
            .ok_or(MatcherError::IndexOutOfRange {
                what: "train keypoints",
                index: m.train,
                count: train_keypoints.len(),
            })?
            .angle;
        histogram.add(query_angle, train_angle, item);
    }
    Ok(keep_consistent(matches, &histogram))
}

/// The matches whose item index is in the dominant bins of `histogram`.
fn keep_consistent(matches: Vec<Match>, histogram: &RotationHistogram) -> Vec<Match> {
    let dropped = histogram.inconsistent_items();
    matches
        .into_iter()
        .enumerate()
        .filter(|(item, _)| dropped.binary_search(item).is_err())
        .map(|(_, m)| m)
        .collect()
}

/// An index answering "which features lie in this window" (ORB-SLAM2's
/// `Frame::GetFeaturesInArea`): indices of features within the square of half-side `radius`
/// around (`x`, `y`) whose octave is ≥ `min_level` and ≤ `max_level` (`None`: unbounded).
pub trait FeaturesInArea {
    /// The indices of the features in the window.
    fn features_in_area(
        &self,
        x: f32,
        y: f32,
        radius: f32,
        min_level: Option<u8>,
        max_level: Option<u8>,
    ) -> Vec<usize>;
}

impl<F> FeaturesInArea for F
where
    F: Fn(f32, f32, f32, Option<u8>, Option<u8>) -> Vec<usize>,
{
    fn features_in_area(
        &self,
        x: f32,
        y: f32,
        radius: f32,
        min_level: Option<u8>,
        max_level: Option<u8>,
    ) -> Vec<usize> {
        self(x, y, radius, min_level, max_level)
    }
}

/// A [`FeaturesInArea`] by a linear scan of keypoints (for small sets and tests; the feature
/// grid is the fast one).
#[derive(Debug, Clone, Copy)]
pub struct KeyPointsInArea<'a>(pub &'a [KeyPoint]);

impl FeaturesInArea for KeyPointsInArea<'_> {
    fn features_in_area(
        &self,
        x: f32,
        y: f32,
        radius: f32,
        min_level: Option<u8>,
        max_level: Option<u8>,
    ) -> Vec<usize> {
        self.0
            .iter()
            .enumerate()
            .filter(|(_, kp)| {
                (kp.x - x).abs() < radius
                    && (kp.y - y).abs() < radius
                    && min_level.is_none_or(|level| kp.octave >= level)
                    && max_level.is_none_or(|level| kp.octave <= level)
            })
            .map(|(index, _)| index)
            .collect()
    }
}

/// One feature to look for in a window of the train set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowQuery {
    /// Its descriptor.
    pub descriptor: Descriptor,
    /// Its keypoint angle in degrees (for the rotation check).
    pub angle: f32,
    /// Window centre (predicted position in the train image), pixels.
    pub x: f32,
    /// Window centre, pixels.
    pub y: f32,
    /// Half side of the window, pixels.
    pub radius: f32,
    /// Lowest train octave accepted (`None`: any).
    pub min_level: Option<u8>,
    /// Highest train octave accepted (`None`: any).
    pub max_level: Option<u8>,
}

/// Options of [`search_in_window`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowSearchOptions {
    /// Largest accepted distance ([`TH_LOW`] for initialisation, [`TH_HIGH`] for projection).
    pub max_distance: u32,
    /// Ratio of the ratio test.
    pub nn_ratio: f32,
    /// Apply the ratio test only when best and second best are on the same octave
    /// (`SearchByProjection`); otherwise always (`SearchForInitialization`).
    pub ratio_same_level_only: bool,
    /// Drop matches outside the dominant rotation bins.
    pub check_orientation: bool,
}

impl Default for WindowSearchOptions {
    /// `SearchForInitialization`'s settings in ORB-SLAM2's monocular initialiser.
    fn default() -> Self {
        WindowSearchOptions {
            max_distance: TH_LOW,
            nn_ratio: 0.9,
            ratio_same_level_only: false,
            check_orientation: true,
        }
    }
}

/// Matches each query against the train features its window contains. A train feature is
/// matched at most once: a later query with a strictly smaller distance takes it over, and
/// candidates already matched at a smaller or equal distance are skipped
/// (`SearchForInitialization`). Matches are returned in query order.
pub fn search_in_window<A: FeaturesInArea + ?Sized>(
    queries: &[WindowQuery],
    train: FeatureSet<'_>,
    area: &A,
    options: &WindowSearchOptions,
) -> Result<Vec<Match>, MatcherError> {
    if train.keypoints.len() != train.descriptors.len() {
        return Err(MatcherError::LengthMismatch {
            what: "train keypoints",
            left: train.keypoints.len(),
            right: train.descriptors.len(),
        });
    }
    let mut match_of_query: Vec<Option<(usize, u32)>> = vec![None; queries.len()];
    let mut query_of_train: Vec<Option<usize>> = vec![None; train.len()];
    let mut distance_of_train: Vec<u32> = vec![u32::MAX; train.len()];
    for (query_index, query) in queries.iter().enumerate() {
        let candidates = area.features_in_area(
            query.x,
            query.y,
            query.radius,
            query.min_level,
            query.max_level,
        );
        let mut best = BestTwo::new();
        for candidate in candidates {
            let descriptor =
                train
                    .descriptors
                    .get(candidate)
                    .ok_or(MatcherError::IndexOutOfRange {
                        what: "features_in_area",
                        index: candidate,
                        count: train.len(),
                    })?;
            let distance = hamming_distance(&query.descriptor, descriptor);
            if distance_of_train[candidate] <= distance {
                continue;
            }
            best.offer(distance, candidate, train.keypoints[candidate].octave);
        }
        if !best.found() || best.best > options.max_distance {
            continue;
        }
        let ratio_applies = !options.ratio_same_level_only || best.best_level == best.second_level;
        if ratio_applies && !passes_ratio(best.best, best.second, options.nn_ratio) {
            continue;
        }
        if let Some(previous) = query_of_train[best.best_index] {
            match_of_query[previous] = None;
        }
        match_of_query[query_index] = Some((best.best_index, best.best));
        query_of_train[best.best_index] = Some(query_index);
        distance_of_train[best.best_index] = best.best;
    }
    let matches: Vec<Match> = match_of_query
        .iter()
        .enumerate()
        .filter_map(|(query, found)| {
            found.map(|(train, distance)| Match {
                query,
                train,
                distance,
            })
        })
        .collect();
    if !options.check_orientation {
        return Ok(matches);
    }
    let mut histogram = RotationHistogram::new();
    for (item, m) in matches.iter().enumerate() {
        histogram.add(queries[m.query].angle, train.keypoints[m.train].angle, item);
    }
    Ok(keep_consistent(matches, &histogram))
}

/// Matches every query descriptor against all train descriptors: the nearest one is accepted
/// when its distance is ≤ `max_distance` and it passes the ratio test. A train descriptor
/// keeps only its closest query (the earlier one on ties). Matches are in query order.
pub fn brute_force_match(
    query: &[Descriptor],
    train: &[Descriptor],
    max_distance: u32,
    nn_ratio: f32,
) -> Vec<Match> {
    let mut query_of_train: Vec<Option<(usize, u32)>> = vec![None; train.len()];
    for (query_index, descriptor) in query.iter().enumerate() {
        let mut best = BestTwo::new();
        for (train_index, candidate) in train.iter().enumerate() {
            best.offer(hamming_distance(descriptor, candidate), train_index, 0);
        }
        if !best.found()
            || best.best > max_distance
            || !passes_ratio(best.best, best.second, nn_ratio)
        {
            continue;
        }
        let slot = &mut query_of_train[best.best_index];
        if slot.is_none_or(|(_, distance)| best.best < distance) {
            *slot = Some((query_index, best.best));
        }
    }
    let mut matches: Vec<Match> = query_of_train
        .iter()
        .enumerate()
        .filter_map(|(train, found)| {
            found.map(|(query, distance)| Match {
                query,
                train,
                distance,
            })
        })
        .collect();
    matches.sort_by_key(|m| m.query);
    matches
}

/// A feature set with its direct index, for [`search_by_bow`].
#[derive(Debug, Clone, Copy)]
pub struct BowFeatures<'a> {
    /// Keypoints and descriptors.
    pub features: FeatureSet<'a>,
    /// The direct index of `features` (from [`super::vocabulary::Vocabulary::transform`]).
    pub feature_vector: &'a FeatureVector,
    /// Which features have a map point (`None`: all count). Features without one are not
    /// matched.
    pub has_map_point: Option<&'a [bool]>,
}

/// Options of [`search_by_bow`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BowSearchOptions {
    /// Largest accepted distance (ORB-SLAM2: [`TH_LOW`]).
    pub max_distance: u32,
    /// Ratio of the ratio test (ORB-SLAM2: 0.7 in tracking and relocalisation, 0.75 for loops).
    pub nn_ratio: f32,
    /// Drop matches outside the dominant rotation bins.
    pub check_orientation: bool,
}

impl Default for BowSearchOptions {
    /// ORB-SLAM2's `TrackReferenceKeyFrame` settings.
    fn default() -> Self {
        BowSearchOptions {
            max_distance: TH_LOW,
            nn_ratio: 0.7,
            check_orientation: true,
        }
    }
}

fn check_bow_input(set: &BowFeatures<'_>, what: &'static str) -> Result<(), MatcherError> {
    let count = set.features.len();
    if set.features.keypoints.len() != count {
        return Err(MatcherError::LengthMismatch {
            what,
            left: set.features.keypoints.len(),
            right: count,
        });
    }
    if let Some(mask) = set.has_map_point {
        if mask.len() != count {
            return Err(MatcherError::LengthMismatch {
                what: "has_map_point",
                left: mask.len(),
                right: count,
            });
        }
    }
    for &index in set.feature_vector.0.values().flatten() {
        if index >= count {
            return Err(MatcherError::IndexOutOfRange { what, index, count });
        }
    }
    Ok(())
}

/// ORB-SLAM2's `SearchByBoW`: for every vocabulary node present in both direct indices, each
/// feature of `a` (with a map point) is compared with the not yet matched features of `b`
/// (with a map point) under the same node; the nearest is accepted when ≤ `max_distance` and
/// it passes the ratio test. Nodes are visited in id order, features in index order, so a `b`
/// feature goes to the first `a` feature that claims it. `query` indexes `a`, `train` `b`;
/// matches are sorted by `query`.
pub fn search_by_bow(
    a: &BowFeatures<'_>,
    b: &BowFeatures<'_>,
    options: &BowSearchOptions,
) -> Result<Vec<Match>, MatcherError> {
    check_bow_input(a, "a.feature_vector")?;
    check_bow_input(b, "b.feature_vector")?;
    let usable = |set: &BowFeatures<'_>, index: usize| set.has_map_point.is_none_or(|m| m[index]);
    let mut b_matched = vec![false; b.features.len()];
    let mut matches = Vec::new();
    let mut a_nodes = a.feature_vector.0.iter().peekable();
    let mut b_nodes = b.feature_vector.0.iter().peekable();
    while let (Some(&(&node_a, a_indices)), Some(&(&node_b, b_indices))) =
        (a_nodes.peek(), b_nodes.peek())
    {
        match node_a.cmp(&node_b) {
            std::cmp::Ordering::Less => {
                a_nodes.next();
                continue;
            }
            std::cmp::Ordering::Greater => {
                b_nodes.next();
                continue;
            }
            std::cmp::Ordering::Equal => {}
        }
        for &index_a in a_indices {
            if !usable(a, index_a) {
                continue;
            }
            let descriptor = &a.features.descriptors[index_a];
            let mut best = BestTwo::new();
            for &index_b in b_indices {
                if b_matched[index_b] || !usable(b, index_b) {
                    continue;
                }
                let distance = hamming_distance(descriptor, &b.features.descriptors[index_b]);
                best.offer(distance, index_b, 0);
            }
            if best.found()
                && best.best <= options.max_distance
                && passes_ratio(best.best, best.second, options.nn_ratio)
            {
                b_matched[best.best_index] = true;
                matches.push(Match {
                    query: index_a,
                    train: best.best_index,
                    distance: best.best,
                });
            }
        }
        a_nodes.next();
        b_nodes.next();
    }
    if options.check_orientation {
        matches = filter_by_rotation(matches, a.features.keypoints, b.features.keypoints)?;
    }
    matches.sort_by_key(|m| m.query);
    Ok(matches)
}

/// σ² of every pyramid level: `scale_factor^(2·level)` (ORB-SLAM2's `mvLevelSigma2`).
pub fn level_sigma2(scale_factor: f32, levels: usize) -> Vec<f32> {
    let mut sigma2 = Vec::with_capacity(levels);
    let mut scale = 1.0f32;
    for _ in 0..levels {
        sigma2.push(scale * scale);
        scale *= scale_factor;
    }
    sigma2
}

/// The epipolar line in image 2 of point (`x1`, `y1`) of image 1, `l = x₁ᵀ F₁₂`, as
/// `[a, b, c]` with `a·x + b·y + c = 0` (`F₁₂` maps image-2 points to lines of image 1 and
/// satisfies `x₁ᵀ F₁₂ x₂ = 0`).
pub fn epipolar_line(x1: f32, y1: f32, f12: &Matrix3<f32>) -> [f32; 3] {
    let line = Vector3::new(x1, y1, 1.0).transpose() * f12;
    [line[0], line[1], line[2]]
}

/// Squared pixel distance of point 2 to the epipolar line of point 1 (`None` when the line
/// is degenerate, a = b = 0).
pub fn epipolar_distance_squared(
    x1: f32,
    y1: f32,
    x2: f32,
    y2: f32,
    f12: &Matrix3<f32>,
) -> Option<f32> {
    let [a, b, c] = epipolar_line(x1, y1, f12);
    let denominator = a * a + b * b;
    if denominator == 0.0 {
        return None;
    }
    let numerator = a * x2 + b * y2 + c;
    Some(numerator * numerator / denominator)
}

/// ORB-SLAM2's `CheckDistEpipolarLine`: whether `kp2` lies within the 95 % χ² bound
/// (3.84 σ²) of the epipolar line of `kp1`, σ² being that of `kp2`'s octave
/// (see [`level_sigma2`]). A degenerate line fails.
pub fn check_dist_epipolar_line(
    kp1: &KeyPoint,
    kp2: &KeyPoint,
    f12: &Matrix3<f32>,
    sigma2_of_kp2_octave: f32,
) -> bool {
    epipolar_distance_squared(kp1.x, kp1.y, kp2.x, kp2.y, f12)
        .is_some_and(|distance2| distance2 < EPIPOLAR_CHI2 * sigma2_of_kp2_octave)
}

/// ORB-SLAM2's `ComputeF12`: the fundamental matrix with `x₁ᵀ F₁₂ x₂ = 0` from the
/// world-to-camera rotations and translations of both cameras and their intrinsic matrices:
/// `F₁₂ = K₁⁻ᵀ [t₁₂]ₓ R₁₂ K₂⁻¹`, `R₁₂ = R₁w R₂wᵀ`, `t₁₂ = −R₁₂ t₂w + t₁w`. `None` when an
/// intrinsic matrix is singular.
pub fn fundamental_12(
    rotation_1w: &Matrix3<f32>,
    translation_1w: &Vector3<f32>,
    rotation_2w: &Matrix3<f32>,
    translation_2w: &Vector3<f32>,
    intrinsics_1: &Matrix3<f32>,
    intrinsics_2: &Matrix3<f32>,
) -> Option<Matrix3<f32>> {
    let rotation_12 = rotation_1w * rotation_2w.transpose();
    let translation_12 = -rotation_12 * translation_2w + translation_1w;
    let skew = translation_12.cross_matrix();
    let inverse_1 = intrinsics_1.try_inverse()?;
    let inverse_2 = intrinsics_2.try_inverse()?;
    Some(inverse_1.transpose() * skew * rotation_12 * inverse_2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::vocabulary::{TrainOptions, Vocabulary};

    /// A small deterministic generator for test descriptors.
    struct TestRng(u64);

    impl TestRng {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }

        fn descriptor(&mut self) -> Descriptor {
            let mut d = [0u8; 32];
            for chunk in d.chunks_exact_mut(8) {
                chunk.copy_from_slice(&self.next().to_le_bytes());
            }
            d
        }

        /// `d` with `bits` distinct bits flipped.
        fn flip(&mut self, d: &Descriptor, bits: u32) -> Descriptor {
            let mut out = *d;
            while hamming_distance(&out, d) < bits {
                let bit = (self.next() % 256) as usize;
                out[bit / 8] |= 1 << (bit % 8);
                if hamming_distance(&out, d) > bits {
                    out[bit / 8] ^= 1 << (bit % 8);
                }
                if out[bit / 8] & (1 << (bit % 8)) == d[bit / 8] & (1 << (bit % 8)) {
                    out[bit / 8] ^= 1 << (bit % 8);
                }
            }
            out
        }
    }

    fn keypoint(x: f32, y: f32, angle: f32, octave: u8) -> KeyPoint {
        KeyPoint {
            x,
            y,
            size: 31.0,
            angle,
            response: 1.0,
            octave,
        }
    }

    #[test]
    fn flip_flips_exactly_the_requested_bits() {
        let mut rng = TestRng(1);
        let d = rng.descriptor();
        for bits in [0, 1, 3, 40, 100] {
            assert_eq!(hamming_distance(&rng.flip(&d, bits), &d), bits);
        }
    }

    #[test]
    fn rotation_bins_wrap_and_round() {
        assert_eq!(RotationHistogram::bin_of(0.0, 0.0), 0);
        assert_eq!(RotationHistogram::bin_of(13.0, 0.0), 1);
        assert_eq!(RotationHistogram::bin_of(5.0, 10.0), 0); // −5° → 355° → bin 29.6 → 30 → 0
        assert_eq!(RotationHistogram::bin_of(0.0, 20.0), 28); // 340° / 12 = 28.3
        assert_eq!(RotationHistogram::bin_of(190.0, 10.0), 15);
    }

    #[test]
    fn rotation_consistency_keeps_the_dominant_bins() {
        let mut histogram = RotationHistogram::new();
        let mut item = 0;
        let mut add = |histogram: &mut RotationHistogram, rotation: f32, count: usize| {
            let mut items = Vec::new();
            for _ in 0..count {
                histogram.add(rotation + 100.0, 100.0, item);
                items.push(item);
                item += 1;
            }
            items
        };
        let dominant = add(&mut histogram, 24.0, 50);
        let second = add(&mut histogram, 204.0, 20);
        let third = add(&mut histogram, 96.0, 6);
        let stray: Vec<usize> = [300.0, 60.0, 144.0]
            .iter()
            .flat_map(|&rotation| add(&mut histogram, rotation, 2))
            .collect();
        assert_eq!(histogram.three_maxima(), [Some(2), Some(17), Some(8)]);
        assert_eq!(histogram.inconsistent_items(), stray);
        let _ = (dominant, second, third);

        // A second maximum below 10 % of the first drops both the second and the third.
        let mut weak = RotationHistogram::new();
        for i in 0..50 {
            weak.add(0.0, 0.0, i);
        }
        for i in 50..54 {
            weak.add(120.0, 0.0, i);
        }
        for i in 54..57 {
            weak.add(240.0, 0.0, i);
        }
        assert_eq!(weak.three_maxima(), [Some(0), None, None]);
        assert_eq!(weak.inconsistent_items(), (50..57).collect::<Vec<_>>());
        // A third maximum below 10 % drops only the third.
        let mut third_weak = RotationHistogram::new();
        for i in 0..50 {
            third_weak.add(0.0, 0.0, i);
        }
        for i in 50..60 {
            third_weak.add(120.0, 0.0, i);
        }
        for i in 60..64 {
            third_weak.add(240.0, 0.0, i);
        }
        assert_eq!(third_weak.three_maxima(), [Some(0), Some(10), None]);
        assert_eq!(RotationHistogram::new().three_maxima(), [None, None, None]);
    }

    #[test]
    fn filter_by_rotation_drops_matches_with_an_odd_rotation() {
        let query: Vec<KeyPoint> = (0..20)
            .map(|i| keypoint(i as f32, 0.0, (i * 17 % 360) as f32, 0))
            .collect();
        let mut train = query.clone();
        for kp in &mut train {
            kp.angle = (kp.angle + 30.0) % 360.0;
        }
        train[3].angle = (query[3].angle + 170.0) % 360.0;
        train[11].angle = (query[11].angle + 90.0) % 360.0;
        let matches: Vec<Match> = (0..20)
            .map(|i| Match {
                query: i,
                train: i,
                distance: 0,
            })
            .collect();
        let kept = filter_by_rotation(matches, &query, &train).expect("valid indices");
        let kept: Vec<usize> = kept.iter().map(|m| m.query).collect();
        let expected: Vec<usize> = (0..20).filter(|&i| i != 3 && i != 11).collect();
        assert_eq!(kept, expected);
        let bad = vec![Match {
            query: 25,
            train: 0,
            distance: 0,
        }];
        assert!(filter_by_rotation(bad, &query, &train).is_err());
    }

    #[test]
    fn ratio_test_rejects_ambiguous_matches() {
        let mut rng = TestRng(2);
        let query = rng.descriptor();
        let close = rng.flip(&query, 10);
        let ambiguous = rng.flip(&query, 12);
        let far = rng.flip(&query, 40);
        assert!(brute_force_match(&[query], &[close, ambiguous], TH_LOW, 0.6).is_empty());
        let accepted = brute_force_match(&[query], &[far, close], TH_LOW, 0.6);
        assert_eq!(
            accepted,
            vec![Match {
                query: 0,
                train: 1,
                distance: 10
            }]
        );
        // A lone candidate is compared with ORB-SLAM2's initial second best, 256.
        assert_eq!(brute_force_match(&[query], &[close], TH_LOW, 0.6).len(), 1);
        // The threshold applies.
        assert!(brute_force_match(&[query], &[far], 30, 0.6).is_empty());
        assert!(passes_ratio(59, 100, 0.6) && !passes_ratio(61, 100, 0.6));
    }

    #[test]
    fn brute_force_finds_planted_matches_one_to_one() {
        let mut rng = TestRng(3);
        let train: Vec<Descriptor> = (0..300).map(|_| rng.descriptor()).collect();
        let planted: Vec<usize> = (0..300).step_by(7).collect();
        let mut query: Vec<Descriptor> = planted.iter().map(|&t| rng.flip(&train[t], 8)).collect();
        // Two queries near the same train descriptor: only the closer one keeps it.
        query.push(rng.flip(&train[planted[0]], 3));
        let matches = brute_force_match(&query, &train, TH_LOW, 0.8);
        assert_eq!(matches.len(), planted.len());
        for m in &matches {
            let expected = if m.query == planted.len() {
                planted[0]
            } else {
                planted[m.query]
            };
            assert_eq!(m.train, expected);
            assert_eq!(
                m.distance,
                hamming_distance(&query[m.query], &train[m.train])
            );
        }
        assert!(matches.iter().all(|m| m.query != 0));
    }

    #[test]
    fn window_search_matches_inside_the_window_and_levels_only() {
        let mut rng = TestRng(4);
        let mut train_keypoints = Vec::new();
        let mut train_descriptors = Vec::new();
        let mut queries = Vec::new();
        for i in 0..10 {
            let x = 30.0 + 50.0 * i as f32;
            let d = rng.descriptor();
            train_keypoints.push(keypoint(x + 3.0, 100.0 - 2.0, 45.0, (i % 3) as u8));
            train_descriptors.push(rng.flip(&d, 5));
            queries.push(WindowQuery {
                descriptor: d,
                angle: 60.0,
                x,
                y: 100.0,
                radius: 10.0,
                min_level: None,
                max_level: None,
            });
        }
        // An exact copy of query 0's descriptor outside its window must not be chosen.
        train_keypoints.push(keypoint(400.0, 400.0, 45.0, 0));
        train_descriptors.push(queries[0].descriptor);
        let train = FeatureSet::new(&train_keypoints, &train_descriptors).expect("same lengths");
        let area = KeyPointsInArea(&train_keypoints);
        let options = WindowSearchOptions::default();
        let matches = search_in_window(&queries, train, &area, &options).expect("valid");
        assert_eq!(matches.len(), 10);
        assert!(matches
            .iter()
            .all(|m| m.query == m.train && m.distance == 5));

        // Level bounds: query 1's train feature is on octave 1.
        let mut restricted = queries.clone();
        restricted[1].min_level = Some(2);
        restricted[2].max_level = Some(1); // octave 2: excluded
        restricted[4].min_level = Some(1);
        restricted[4].max_level = Some(1); // octave 1: kept
        let matches = search_in_window(&restricted, train, &area, &options).expect("valid");
        let found: Vec<usize> = matches.iter().map(|m| m.query).collect();
        assert_eq!(found, vec![0, 3, 4, 5, 6, 7, 8, 9]);

        // The same closure interface works (e.g. a feature grid).
        let closure = |x: f32, y: f32, r: f32, min: Option<u8>, max: Option<u8>| {
            KeyPointsInArea(&train_keypoints).features_in_area(x, y, r, min, max)
        };
        assert_eq!(
            search_in_window(&queries, train, &closure, &options)
                .expect("valid")
                .len(),
            10
        );
        // A bad index from the area index is an error, not a panic.
        let broken = |_: f32, _: f32, _: f32, _: Option<u8>, _: Option<u8>| vec![99];
        assert!(search_in_window(&queries, train, &broken, &options).is_err());
    }

    #[test]
    fn window_search_gives_a_train_feature_to_its_closest_query() {
        let mut rng = TestRng(5);
        let target = rng.descriptor();
        let train_keypoints = vec![keypoint(50.0, 50.0, 0.0, 0)];
        let train_descriptors = vec![target];
        let query = |descriptor| WindowQuery {
            descriptor,
            angle: 0.0,
            x: 50.0,
            y: 50.0,
            radius: 5.0,
            min_level: None,
            max_level: None,
        };
        let queries = [
            query(rng.flip(&target, 20)),
            query(rng.flip(&target, 6)),
            query(rng.flip(&target, 30)),
        ];
        let train = FeatureSet::new(&train_keypoints, &train_descriptors).expect("same lengths");
        let matches = search_in_window(
            &queries,
            train,
            &KeyPointsInArea(&train_keypoints),
            &WindowSearchOptions::default(),
        )
        .expect("valid");
        assert_eq!(
            matches,
            vec![Match {
                query: 1,
                train: 0,
                distance: 6
            }]
        );
    }

    #[test]
    fn window_search_ratio_only_on_the_same_level_when_asked() {
        let mut rng = TestRng(6);
        let d = rng.descriptor();
        let train_keypoints = vec![keypoint(10.0, 10.0, 0.0, 0), keypoint(11.0, 10.0, 0.0, 3)];
        let train_descriptors = vec![rng.flip(&d, 20), rng.flip(&d, 22)];
        let queries = [WindowQuery {
            descriptor: d,
            angle: 0.0,
            x: 10.0,
            y: 10.0,
            radius: 5.0,
            min_level: None,
            max_level: None,
        }];
        let train = FeatureSet::new(&train_keypoints, &train_descriptors).expect("same lengths");
        let area = KeyPointsInArea(&train_keypoints);
        let mut options = WindowSearchOptions {
            max_distance: TH_HIGH,
            nn_ratio: 0.8,
            ratio_same_level_only: false,
            check_orientation: false,
        };
        assert!(search_in_window(&queries, train, &area, &options)
            .expect("valid")
            .is_empty());
        options.ratio_same_level_only = true;
        let matches = search_in_window(&queries, train, &area, &options).expect("valid");
        assert_eq!(matches.len(), 1);
        assert_eq!(matches[0].train, 0);
    }

    /// A vocabulary and two frames: `b` holds noisy copies of the first `planted` features of
    /// `a` (rotated by 40°), near-duplicates that the ratio test must reject, and unrelated
    /// distractors.
    struct BowScene {
        vocabulary: Vocabulary,
        a: (Vec<KeyPoint>, Vec<Descriptor>),
        b: (Vec<KeyPoint>, Vec<Descriptor>),
        /// `b` index of the copy of `a` feature i (i < planted).
        copy_of: Vec<usize>,
    }

    fn bow_scene(planted: usize) -> BowScene {
        let mut rng = TestRng(7);
        let centres: Vec<Descriptor> = (0..200).map(|_| rng.descriptor()).collect();
        let sample = |rng: &mut TestRng, i: usize| {
            let centre = centres[i % centres.len()];
            // 40 bits: two samples of one centre are ~70 bits apart, beyond TH_LOW.
            rng.flip(&centre, 40)
        };
        // Each training image sees 40 of the 200 centres, so that no word is in every image
        // (a word in every image has IDF 0 and is left out of the direct index, as in DBoW2).
        let training: Vec<Vec<Descriptor>> = (0..40)
            .map(|image| {
                (0..200)
                    .map(|i| sample(&mut rng, image * 13 + i % 40))
                    .collect()
            })
            .collect();
        let vocabulary = Vocabulary::train(
            &training,
            &TrainOptions {
                k: 6,
                levels: 4,
                seed: 1,
                max_iterations: 100,
            },
        )
        .expect("trains");
        let a_descriptors: Vec<Descriptor> = (0..300).map(|i| sample(&mut rng, i)).collect();
        let a_keypoints: Vec<KeyPoint> = (0..300)
            .map(|i| keypoint(i as f32, 0.0, (i * 37 % 360) as f32, 0))
            .collect();
        let mut b_descriptors = Vec::new();
        let mut b_keypoints = Vec::new();
        let mut copy_of = Vec::new();
        for i in 0..planted {
            // A distractor at 30 bits first (so index order does not favour the copy).
            b_descriptors.push(rng.flip(&a_descriptors[i], 30));
            b_keypoints.push(keypoint(0.0, 0.0, 5.0, 0));
            copy_of.push(b_descriptors.len());
            b_descriptors.push(rng.flip(&a_descriptors[i], 3));
            b_keypoints.push(keypoint(
                0.0,
                0.0,
                (a_keypoints[i].angle + 320.0) % 360.0,
                0,
            ));
        }
        for i in 0..200 {
            b_descriptors.push(sample(&mut rng, i + 1000));
            b_keypoints.push(keypoint(0.0, 0.0, 123.0, 0));
        }
        BowScene {
            vocabulary,
            a: (a_keypoints, a_descriptors),
            b: (b_keypoints, b_descriptors),
            copy_of,
        }
    }

    #[test]
    fn bow_search_finds_planted_matches_among_distractors() {
        let planted = 100;
        let scene = bow_scene(planted);
        let (_, fv_a) = scene.vocabulary.transform(&scene.a.1, 2);
        let (_, fv_b) = scene.vocabulary.transform(&scene.b.1, 2);
        let a = BowFeatures {
            features: FeatureSet::new(&scene.a.0, &scene.a.1).expect("same lengths"),
            feature_vector: &fv_a,
            has_map_point: None,
        };
        let b = BowFeatures {
            features: FeatureSet::new(&scene.b.0, &scene.b.1).expect("same lengths"),
            feature_vector: &fv_b,
            has_map_point: None,
        };
        let options = BowSearchOptions::default();
        let matches = search_by_bow(&a, &b, &options).expect("valid");
        let correct = matches
            .iter()
            .filter(|m| m.query < planted && m.train == scene.copy_of[m.query])
            .count();
        assert!(
            correct >= 90,
            "{correct} of {planted} planted matches found"
        );
        assert_eq!(correct, matches.len(), "every match is a planted one");
        let mut trains: Vec<usize> = matches.iter().map(|m| m.train).collect();
        trains.sort_unstable();
        trains.dedup();
        assert_eq!(trains.len(), matches.len(), "one to one");

        // Features of `a` without a map point are not matched.
        let mask: Vec<bool> = (0..scene.a.1.len()).map(|i| i % 2 == 0).collect();
        let masked = BowFeatures {
            has_map_point: Some(&mask),
            ..a
        };
        let matches = search_by_bow(&masked, &b, &options).expect("valid");
        assert!(!matches.is_empty());
        assert!(matches.iter().all(|m| m.query % 2 == 0));

        // A mask of the wrong length is an error.
        let short = [true; 3];
        let bad = BowFeatures {
            has_map_point: Some(&short),
            ..a
        };
        assert!(search_by_bow(&bad, &b, &options).is_err());
    }

    #[test]
    fn bow_search_ratio_test_rejects_ambiguous_copies() {
        let scene = bow_scene(0);
        let mut rng = TestRng(8);
        // Two copies of every `a` feature, at 3 and 4 bits: ratio 0.75 > 0.7.
        let b_descriptors: Vec<Descriptor> = scene
            .a
            .1
            .iter()
            .flat_map(|d| [rng.flip(d, 3), rng.flip(d, 4)])
            .collect();
        let b_keypoints: Vec<KeyPoint> = scene.a.0.iter().flat_map(|kp| [*kp, *kp]).collect();
        let (_, fv_a) = scene.vocabulary.transform(&scene.a.1, 2);
        let (_, fv_b) = scene.vocabulary.transform(&b_descriptors, 2);
        let a = BowFeatures {
            features: FeatureSet::new(&scene.a.0, &scene.a.1).expect("same lengths"),
            feature_vector: &fv_a,
            has_map_point: None,
        };
        let b = BowFeatures {
            features: FeatureSet::new(&b_keypoints, &b_descriptors).expect("same lengths"),
            feature_vector: &fv_b,
            has_map_point: None,
        };
        let matches = search_by_bow(&a, &b, &BowSearchOptions::default()).expect("valid");
        // Only features whose two copies fell under different nodes can pass.
        assert!(matches.len() <= scene.a.1.len() / 5, "{}", matches.len());
        let node_of = |d: &Descriptor| scene.vocabulary.transform_one(d, 2).2;
        for m in &matches {
            let sibling = m.train ^ 1;
            assert_ne!(
                node_of(&b_descriptors[m.train]),
                node_of(&b_descriptors[sibling])
            );
        }
        let loose = BowSearchOptions {
            nn_ratio: 0.8,
            ..BowSearchOptions::default()
        };
        let loose_matches = search_by_bow(&a, &b, &loose).expect("valid");
        assert!(
            loose_matches.len() >= scene.a.1.len() * 9 / 10,
            "{}",
            loose_matches.len()
        );
    }

    #[test]
    fn bow_search_orientation_check_drops_inconsistent_rotations() {
        let planted = 100;
        let mut scene = bow_scene(planted);
        // Turn 8 of the copies by odd rotations, each different.
        for i in 0..8 {
            let copy = scene.copy_of[i * 10];
            let odd_rotation = 100.0 + 25.0 * i as f32;
            scene.b.0[copy].angle = (scene.a.0[i * 10].angle + odd_rotation) % 360.0;
        }
        let (_, fv_a) = scene.vocabulary.transform(&scene.a.1, 2);
        let (_, fv_b) = scene.vocabulary.transform(&scene.b.1, 2);
        let a = BowFeatures {
            features: FeatureSet::new(&scene.a.0, &scene.a.1).expect("same lengths"),
            feature_vector: &fv_a,
            has_map_point: None,
        };
        let b = BowFeatures {
            features: FeatureSet::new(&scene.b.0, &scene.b.1).expect("same lengths"),
            feature_vector: &fv_b,
            has_map_point: None,
        };
        let with = search_by_bow(&a, &b, &BowSearchOptions::default()).expect("valid");
        let without = search_by_bow(
            &a,
            &b,
            &BowSearchOptions {
                check_orientation: false,
                ..BowSearchOptions::default()
            },
        )
        .expect("valid");
        let turned: Vec<usize> = (0..8).map(|i| i * 10).collect();
        assert!(with.iter().all(|m| !turned.contains(&m.query)));
        let turned_found = without.iter().filter(|m| turned.contains(&m.query)).count();
        assert!(turned_found >= 6, "{turned_found}");
        // The check only removes matches: the turned copies and wrong matches (e.g. a
        // near-duplicate distractor, when the copy fell under another node), never a correct
        // match with the common rotation.
        assert!(with.iter().all(|m| without.contains(m)));
        for m in without.iter().filter(|m| !with.contains(m)) {
            let correct_untouched = m.query < planted
                && m.train == scene.copy_of[m.query]
                && !turned.contains(&m.query);
            assert!(!correct_untouched, "{m:?} dropped");
        }
        assert!(with.len() >= 85, "{}", with.len());
    }

    #[test]
    fn epipolar_check_accepts_true_correspondences_within_the_octave_bound() {
        let intrinsics = Matrix3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0);
        let rotation_1w = Matrix3::identity();
        let translation_1w = Vector3::zeros();
        let angle = 0.1f32;
        let rotation_2w = Matrix3::new(
            angle.cos(),
            0.0,
            angle.sin(),
            0.0,
            1.0,
            0.0,
            -angle.sin(),
            0.0,
            angle.cos(),
        );
        let translation_2w = Vector3::new(-0.3, 0.05, 0.02);
        let f12 = fundamental_12(
            &rotation_1w,
            &translation_1w,
            &rotation_2w,
            &translation_2w,
            &intrinsics,
            &intrinsics,
        )
        .expect("invertible intrinsics");
        let project = |rotation: &Matrix3<f32>, translation: &Vector3<f32>, p: &Vector3<f32>| {
            let c = rotation * p + translation;
            let u = intrinsics * (c / c.z);
            (u.x, u.y)
        };
        let sigma2 = level_sigma2(1.2, 8);
        assert_eq!(sigma2[0], 1.0);
        assert!((sigma2[4] - 1.2f32.powi(8)).abs() < 1e-4);
        for point in [
            Vector3::new(0.2, -0.1, 3.0),
            Vector3::new(-0.5, 0.3, 5.0),
            Vector3::new(0.0, 0.0, 2.0),
        ] {
            let (x1, y1) = project(&rotation_1w, &translation_1w, &point);
            let (x2, y2) = project(&rotation_2w, &translation_2w, &point);
            let d2 = epipolar_distance_squared(x1, y1, x2, y2, &f12).expect("line");
            assert!(d2 < 1e-3, "{d2}");
            // Move point 2 perpendicular to its epipolar line by 3 px.
            let [a, b, _] = epipolar_line(x1, y1, &f12);
            let norm = (a * a + b * b).sqrt();
            let (xs, ys) = (x2 + 3.0 * a / norm, y2 + 3.0 * b / norm);
            let shifted = epipolar_distance_squared(x1, y1, xs, ys, &f12).expect("line");
            assert!((shifted - 9.0).abs() < 0.05, "{shifted}");
            let kp1 = keypoint(x1, y1, 0.0, 0);
            let on_line = keypoint(x2, y2, 0.0, 0);
            let off_line = keypoint(xs, ys, 0.0, 0);
            assert!(check_dist_epipolar_line(&kp1, &on_line, &f12, sigma2[0]));
            // 9 px² > 3.84 at octave 0, < 3.84 · 1.2⁸ ≈ 16.5 at octave 4.
            assert!(!check_dist_epipolar_line(&kp1, &off_line, &f12, sigma2[0]));
            assert!(check_dist_epipolar_line(&kp1, &off_line, &f12, sigma2[4]));
        }
        assert_eq!(
            epipolar_distance_squared(1.0, 1.0, 2.0, 2.0, &Matrix3::zeros()),
            None
        );
    }
}
