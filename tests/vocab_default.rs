//! The committed default vocabulary (`datasets/vocabulary/synthetic-orb-k10-l5.voc`, trained on
//! synthetic scenes with seeds 101/102) loads and tells places apart on a synthetic sequence it
//! was not trained on (seed 0: the embedded default dataset's seed).

mod support;
mod synth_support;

use std::path::Path;

use slamopt::dataset::synth::{SceneKind, SynthOptions};
use slamopt::features::vocabulary::{BowVector, Vocabulary};
use slamopt::features::{OrbExtractor, OrbParams};
use support::slam::bow_of;

const DEFAULT_VOCABULARY: &str = "datasets/vocabulary/synthetic-orb-k10-l5.voc";

#[test]
fn default_vocabulary_loads_with_its_documented_shape() {
    let vocabulary = Vocabulary::load(Path::new(DEFAULT_VOCABULARY)).expect("committed file loads");
    assert_eq!(vocabulary.k(), 10);
    assert_eq!(vocabulary.levels(), 5);
    assert!(
        vocabulary.word_count() > 10_000,
        "{}",
        vocabulary.word_count()
    );
    assert_eq!(vocabulary.info().images, 300);
}

#[test]
fn default_vocabulary_scores_nearby_frames_above_distant_ones() {
    let vocabulary = Vocabulary::load(Path::new(DEFAULT_VOCABULARY)).expect("committed file loads");
    let options = SynthOptions {
        scene: SceneKind::LoopRoom,
        frames: Some(60),
        stereo: false,
        ..SynthOptions::default()
    };
    let (dir, _) = synth_support::generate("vocab-default", &options);
    let mut extractor = OrbExtractor::new(OrbParams::default()).unwrap();
    let listed: Vec<_> = std::fs::read_dir(dir.join("rgb")).unwrap().collect();
    assert_eq!(listed.len(), 60);
    let mut names: Vec<_> = listed.into_iter().map(|e| e.unwrap().path()).collect();
    names.sort();
    let bows: Vec<BowVector> = [0, 1, 30, 59]
        .iter()
        .map(|&i| bow_of(&vocabulary, &mut extractor, &names[i]))
        .collect();
    let near = bows[0].score(&bows[1]);
    let middle = bows[0].score(&bows[2]);
    let far = bows[0].score(&bows[3]);
    eprintln!("score(0,1) = {near:.4}, score(0,30) = {middle:.4}, score(0,59) = {far:.4}");
    assert!(near > 2.0 * far, "near {near} vs far {far}");
    assert!(near > middle, "near {near} vs middle {middle}");
    let _ = std::fs::remove_dir_all(&dir);
}
