//! The built-in vocabularies, loaded once per test binary: the synthetic one for the rendered
//! sequences most tests run on (what a run on a `dataset synth` folder uses by default), the
//! real one for camera sequences.

use std::path::Path;
use std::sync::{Arc, OnceLock};

use slamopt::dataset::frames::decode_grey;
use slamopt::features::vocabulary::{BowVector, Vocabulary};
use slamopt::features::{ImageView, OrbExtractor};
use slamopt::slam::vocabularies::{default_source_for, VocabularySource};

fn load(name: &'static str) -> Arc<Vocabulary> {
    Arc::new(
        VocabularySource::Builtin(name)
            .load()
            .expect("the built-in vocabulary loads")
            .vocabulary,
    )
}

fn synthetic() -> &'static Arc<Vocabulary> {
    static VOCABULARY: OnceLock<Arc<Vocabulary>> = OnceLock::new();
    VOCABULARY.get_or_init(|| load("synthetic"))
}

fn real() -> &'static Arc<Vocabulary> {
    static VOCABULARY: OnceLock<Arc<Vocabulary>> = OnceLock::new();
    VOCABULARY.get_or_init(|| load("real"))
}

/// The vocabulary of rendered sequences (`builtin:synthetic`).
pub fn vocabulary() -> &'static Vocabulary {
    synthetic()
}

/// The vocabulary of rendered sequences as the shared handle the SLAM system takes.
pub fn vocabulary_arc() -> Arc<Vocabulary> {
    Arc::clone(synthetic())
}

/// The vocabulary a run on `dataset` uses by default (synthetic for rendered folders, real
/// otherwise), as the shared handle the SLAM system takes.
pub fn vocabulary_for(dataset: &Path) -> Arc<Vocabulary> {
    match default_source_for(Some(dataset)) {
        VocabularySource::Builtin("synthetic") => Arc::clone(synthetic()),
        _ => Arc::clone(real()),
    }
}

/// The bag-of-words vector of an image file (decoded to grey as the dataset readers do, ORB
/// features of `extractor`), as tracking computes it.
pub fn bow_of(vocabulary: &Vocabulary, extractor: &mut OrbExtractor, image: &Path) -> BowVector {
    let grey = decode_grey(image).expect("image decodes");
    let view = ImageView::new(grey.width as usize, grey.height as usize, &grey.pixels)
        .expect("image view");
    let (_, descriptors) = extractor.extract(view).expect("orb extraction");
    vocabulary
        .transform(&descriptors, vocabulary.direct_index_levels_up())
        .0
}
