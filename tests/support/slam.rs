//! The committed default vocabulary, loaded once per test binary.

use std::sync::{Arc, OnceLock};

use slamopt::features::vocabulary::Vocabulary;
use slamopt::slam::system::load_default_vocabulary;

fn shared() -> &'static Arc<Vocabulary> {
    static VOCABULARY: OnceLock<Arc<Vocabulary>> = OnceLock::new();
    VOCABULARY.get_or_init(|| {
        Arc::new(load_default_vocabulary().expect("the committed vocabulary loads"))
    })
}

/// The default vocabulary (`datasets/vocabulary/synthetic-orb-k10-l5.voc`).
pub fn vocabulary() -> &'static Vocabulary {
    shared()
}

/// The default vocabulary as the shared handle the SLAM system takes.
pub fn vocabulary_arc() -> Arc<Vocabulary> {
    Arc::clone(shared())
}
