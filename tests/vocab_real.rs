//! The default vocabulary trained on real images (`datasets/vocabulary/real-orb-k10-l5.voc`,
//! `builtin:real`): its documented shape, and its place-recognition quality on the real
//! 7-Scenes excerpt against ground-truth revisits, beside the synthetic one.
//!
//! Place recognition here is what loop detection asks of the vocabulary: for a query frame,
//! the frame scoring highest among those at least `GAP` frames older. It is a hit when the
//! two are a true revisit by the ground truth (within 0.3 m and 30°). Precision: hits over
//! queries; recall: hits over the queries that have a true revisit among the older frames.

mod support;

use std::path::Path;

use slamopt::dataset::open_sequence;
use slamopt::features::vocabulary::{BowVector, Vocabulary};
use slamopt::features::{OrbExtractor, OrbParams};
use slamopt::geometry::SE3;
use slamopt::slam::vocabularies::VocabularySource;
use support::slam::bow_of;

const REAL_VOCABULARY: &str = "datasets/vocabulary/real-orb-k10-l5.voc";
/// Frames between a query and its oldest allowed match (3.3 s at 30 Hz).
const GAP: usize = 100;
/// Every STEP-th frame is used.
const STEP: usize = 4;
const MAX_DISTANCE: f64 = 0.3;
const MAX_ANGLE_DEG: f64 = 30.0;

struct Quality {
    queries: usize,
    answerable: usize,
    hits: usize,
}

fn place_recognition(vocabulary: &Vocabulary, dir: &Path) -> Quality {
    let sequence = open_sequence(dir, None).expect("7-Scenes opens");
    let poses: Vec<SE3> = sequence
        .ground_truth_camera_poses()
        .expect("ground truth reads")
        .expect("ground truth")
        .into_iter()
        .map(|(_, pose)| pose)
        .collect();
    let frames = sequence.frames;
    assert_eq!(frames.len(), poses.len(), "one ground-truth pose per frame");
    let mut extractor = OrbExtractor::new(OrbParams::default()).expect("extractor");
    let indices: Vec<usize> = (0..frames.len()).step_by(STEP).collect();
    let bows: Vec<BowVector> = indices
        .iter()
        .map(|&i| bow_of(vocabulary, &mut extractor, &frames[i].image))
        .collect();
    let revisit = |a: usize, b: usize| {
        let relative = poses[a].inverse() * poses[b];
        relative.translation().norm() <= MAX_DISTANCE
            && relative.rotation().angle().to_degrees() <= MAX_ANGLE_DEG
    };
    let mut quality = Quality {
        queries: 0,
        answerable: 0,
        hits: 0,
    };
    for (q, &i) in indices.iter().enumerate() {
        let older: Vec<usize> = (0..q).filter(|&c| indices[c] + GAP <= i).collect();
        if older.is_empty() {
            continue;
        }
        quality.queries += 1;
        let answerable = older.iter().any(|&c| revisit(i, indices[c]));
        let best = older
            .iter()
            .copied()
            .max_by(|&a, &b| bows[q].score(&bows[a]).total_cmp(&bows[q].score(&bows[b])))
            .expect("non-empty");
        if answerable {
            quality.answerable += 1;
            if revisit(i, indices[best]) {
                quality.hits += 1;
            }
        }
    }
    quality
}

#[test]
fn the_real_vocabulary_has_its_documented_shape() {
    let vocabulary = Vocabulary::load(Path::new(REAL_VOCABULARY)).expect("committed file loads");
    assert_eq!((vocabulary.k(), vocabulary.levels()), (10, 5));
    assert!(
        vocabulary.word_count() > 50_000,
        "{}",
        vocabulary.word_count()
    );
    assert_eq!(
        vocabulary.info().images,
        895,
        "TUM 200 + EuRoC 95 + 7-Scenes 600"
    );
    let builtin = VocabularySource::parse(None)
        .expect("default")
        .load()
        .expect("built in");
    assert_eq!(builtin.vocabulary.word_count(), vocabulary.word_count());
}

#[test]
fn the_real_vocabulary_finds_true_revisits_on_seven_scenes() {
    let Some(dir) = support::shared_data("7scenes/kinect_office_600") else {
        return;
    };
    let mut rows = Vec::new();
    for name in ["builtin:real", "builtin:synthetic"] {
        let loaded = VocabularySource::parse(Some(name))
            .expect("built in")
            .load()
            .expect("loads");
        let q = place_recognition(&loaded.vocabulary, &dir);
        eprintln!(
            "{name}: {} queries, {} with a true revisit ≥ {GAP} frames older, top candidate a \
             true revisit for {} (recall {:.2})",
            q.queries,
            q.answerable,
            q.hits,
            q.hits as f64 / q.answerable.max(1) as f64
        );
        rows.push(q);
    }
    let (real, synthetic) = (&rows[0], &rows[1]);
    assert!(real.answerable >= 10, "the excerpt has revisits");
    let recall = |q: &Quality| q.hits as f64 / q.answerable as f64;
    assert!(
        recall(real) >= 0.5,
        "real vocabulary recall {}",
        recall(real)
    );
    assert!(
        recall(real) >= recall(synthetic),
        "real {} vs synthetic {}",
        recall(real),
        recall(synthetic)
    );
}
