//! The bag-of-words vocabularies a run can use, and the identity a run records of the one it
//! used (provenance).
//!
//! A vocabulary choice is a string, the configuration key `vocabulary` and `run --vocabulary`:
//! - `builtin:real`: built into the binary — `datasets/vocabulary/real-orb-k10-l5.voc`, trained
//!   on every real frame of the shared data (TUM, EuRoC, 7-Scenes;
//!   `datasets/vocabulary/README.md` has the command);
//! - `builtin:synthetic`: built in too, trained on frames rendered by `slamopt dataset synth`;
//! - absent: the one trained on images like the dataset's — `builtin:synthetic` for a folder
//!   rendered by `slamopt dataset synth` (it holds `synth.json`), `builtin:real` for every other
//!   dataset. (Each is markedly better on its own kind: on the rendered loop-room, monocular APE
//!   is 0.0096 m with the synthetic vocabulary and 0.024 m with the real one; on 7-Scenes the
//!   real one finds 12 of 20 true revisits, the synthetic one 5; `bench/loop_closing.md`.)
//! - anything else: a file, in slamopt's binary format or DBoW2's text format (`ORBvoc.txt` as
//!   ORB-SLAM2/3 ship it), told apart by its first bytes.
//!
//! The identity is the choice as written (a file as its canonical path) and the FNV-1a 64 hash
//! of the file's bytes, so two runs that name the same file but read different contents are
//! told apart.

use std::path::{Path, PathBuf};

use crate::features::vocabulary::{
    content_hash, Vocabulary, VocabularyError, ORB_SLAM2_DIRECT_INDEX_DEPTH,
};

/// The prefix of a built-in vocabulary's name (`builtin:real`).
pub const BUILTIN_PREFIX: &str = "builtin:";

/// A vocabulary built into the binary.
#[derive(Debug)]
pub struct BuiltinVocabulary {
    /// Its name after [`BUILTIN_PREFIX`].
    pub name: &'static str,
    /// The committed file it was built from, relative to the crate root.
    pub path: &'static str,
    /// The depth of its direct index (see [`BUILTIN_VOCABULARIES`]).
    pub direct_index_depth: u32,
    bytes: &'static [u8],
}

/// The built-in vocabularies: the first is the default of camera sequences, the second of
/// rendered ones ([`default_source_for`]).
///
/// The direct index (the node every feature is filed under for BoW-guided matching) sits at
/// ORB-SLAM2's depth 2 below the root for the real vocabulary and for every file (ORBvoc.txt's
/// 6 levels with `levelsup = 4`). The synthetic vocabulary keeps depth 1: with it, depth 2
/// loses so many matches on rendered scenes that the loop-room drifts twice as far (RGB-D
/// APE without loops 0.109 m against 0.063 m), while with the real vocabulary depth 2 is the
/// better one on real and rendered data alike (`bench/loop_closing.md`, "direct index").
pub static BUILTIN_VOCABULARIES: [BuiltinVocabulary; 2] = [
    BuiltinVocabulary {
        name: "real",
        path: "datasets/vocabulary/real-orb-k10-l5.voc",
        direct_index_depth: ORB_SLAM2_DIRECT_INDEX_DEPTH,
        bytes: include_bytes!("../../datasets/vocabulary/real-orb-k10-l5.voc"),
    },
    BuiltinVocabulary {
        name: "synthetic",
        path: "datasets/vocabulary/synthetic-orb-k10-l5.voc",
        direct_index_depth: 1,
        bytes: include_bytes!("../../datasets/vocabulary/synthetic-orb-k10-l5.voc"),
    },
];

/// The name of the default vocabulary of camera sequences (`builtin:real`).
pub fn default_vocabulary_name() -> String {
    format!("{BUILTIN_PREFIX}{}", BUILTIN_VOCABULARIES[0].name)
}

/// The built-in vocabulary for a dataset folder when none is chosen: `synthetic` for a
/// folder rendered by `slamopt dataset synth`, `real` for every other one (and without a
/// folder).
pub fn default_source_for(dataset: Option<&Path>) -> VocabularySource {
    if dataset.is_some_and(crate::dataset::synth::is_rendered_dataset) {
        VocabularySource::Builtin(BUILTIN_VOCABULARIES[1].name)
    } else {
        VocabularySource::Builtin(BUILTIN_VOCABULARIES[0].name)
    }
}

/// Errors of choosing and loading a vocabulary.
#[derive(Debug, thiserror::Error)]
pub enum VocabularyChoiceError {
    /// `builtin:NAME` with an unknown name.
    #[error("vocabulary `{given}`: no such built-in vocabulary (built in: {known})")]
    UnknownBuiltin {
        /// What was given.
        given: String,
        /// The known names, comma separated.
        known: String,
    },
    /// The choice is empty.
    #[error("vocabulary: empty name (leave the key out for the default, {default})", default = default_vocabulary_name())]
    Empty,
    /// The file cannot be read or parsed.
    #[error(transparent)]
    Load(#[from] VocabularyError),
}

impl VocabularyChoiceError {
    /// Every choice error is bad input (exit status 2) except an unreadable file's I/O.
    pub fn is_bad_input(&self) -> bool {
        match self {
            VocabularyChoiceError::Load(error) => error.is_bad_input(),
            _ => true,
        }
    }
}

/// Where a run's vocabulary comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum VocabularySource {
    /// A built-in vocabulary.
    Builtin(&'static str),
    /// A file.
    File(PathBuf),
}

/// What a run records of its vocabulary.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VocabularyIdentity {
    /// `builtin:NAME`, or the file's canonical path.
    pub name: String,
    /// FNV-1a 64 of the bytes, 16 hex digits.
    pub hash: String,
}

/// A loaded vocabulary with its identity.
#[derive(Debug)]
pub struct LoadedVocabulary {
    /// The vocabulary.
    pub vocabulary: Vocabulary,
    /// Its identity.
    pub identity: VocabularyIdentity,
}

impl VocabularySource {
    /// The source a choice names: `None` is `builtin:real` (use
    /// [`VocabularySource::for_dataset`] for a run's default); `builtin:NAME` must name a
    /// built-in vocabulary; anything else is a file path (checked when loaded).
    pub fn parse(choice: Option<&str>) -> Result<VocabularySource, VocabularyChoiceError> {
        Self::for_dataset(choice, None)
    }

    /// The source a run on `dataset` uses: the choice, or without one the built-in vocabulary
    /// for the dataset's kind ([`default_source_for`]).
    pub fn for_dataset(
        choice: Option<&str>,
        dataset: Option<&Path>,
    ) -> Result<VocabularySource, VocabularyChoiceError> {
        let Some(choice) = choice else {
            return Ok(default_source_for(dataset));
        };
        if choice.trim().is_empty() {
            return Err(VocabularyChoiceError::Empty);
        }
        match choice.strip_prefix(BUILTIN_PREFIX) {
            Some(name) => BUILTIN_VOCABULARIES
                .iter()
                .find(|b| b.name == name)
                .map(|b| VocabularySource::Builtin(b.name))
                .ok_or_else(|| VocabularyChoiceError::UnknownBuiltin {
                    given: choice.to_string(),
                    known: BUILTIN_VOCABULARIES
                        .iter()
                        .map(|b| format!("{BUILTIN_PREFIX}{}", b.name))
                        .collect::<Vec<_>>()
                        .join(", "),
                }),
            None => Ok(VocabularySource::File(PathBuf::from(choice))),
        }
    }

    fn builtin(name: &str) -> &'static BuiltinVocabulary {
        BUILTIN_VOCABULARIES
            .iter()
            .find(|b| b.name == name)
            .unwrap_or(&BUILTIN_VOCABULARIES[0])
    }

    /// The bytes of the vocabulary (read from disk for a file) and its identity.
    fn bytes_and_identity(
        &self,
    ) -> Result<(std::borrow::Cow<'static, [u8]>, VocabularyIdentity, PathBuf), VocabularyError>
    {
        match self {
            VocabularySource::Builtin(name) => {
                let builtin = Self::builtin(name);
                Ok((
                    std::borrow::Cow::Borrowed(builtin.bytes),
                    VocabularyIdentity {
                        name: format!("{BUILTIN_PREFIX}{}", builtin.name),
                        hash: content_hash(builtin.bytes),
                    },
                    PathBuf::from(builtin.path),
                ))
            }
            VocabularySource::File(path) => {
                let bytes = std::fs::read(path).map_err(|source| VocabularyError::Read {
                    path: path.clone(),
                    source,
                })?;
                let hash = content_hash(&bytes);
                Ok((
                    std::borrow::Cow::Owned(bytes),
                    VocabularyIdentity {
                        name: canonical_display(path),
                        hash,
                    },
                    path.clone(),
                ))
            }
        }
    }

    /// The identity without parsing the vocabulary (reads and hashes a file).
    pub fn identity(&self) -> Result<VocabularyIdentity, VocabularyError> {
        self.bytes_and_identity().map(|(_, identity, _)| identity)
    }

    /// The vocabulary's number of levels from its first bytes (a file's header is checked as
    /// [`Vocabulary::check_file_header`] does), without parsing the tree.
    pub fn header_levels(&self) -> Result<u32, VocabularyError> {
        match self {
            VocabularySource::Builtin(name) => {
                let builtin = Self::builtin(name);
                Vocabulary::header_levels(builtin.bytes, Path::new(builtin.path))
            }
            VocabularySource::File(path) => Vocabulary::check_file_header(path),
        }
    }

    /// Reads, hashes and parses the vocabulary.
    pub fn load(&self) -> Result<LoadedVocabulary, VocabularyError> {
        let (bytes, identity, origin) = self.bytes_and_identity()?;
        let mut vocabulary = Vocabulary::from_file_bytes(&bytes, &origin)?;
        if let VocabularySource::Builtin(name) = self {
            vocabulary =
                vocabulary.with_direct_index_depth(Self::builtin(name).direct_index_depth)?;
        }
        Ok(LoadedVocabulary {
            vocabulary,
            identity,
        })
    }
}

/// The canonical path of `path` when it exists, else `path` as given.
fn canonical_display(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
}

/// Loads the vocabulary `choice` names for a run on `dataset` (see the module doc).
pub fn load_vocabulary(
    choice: Option<&str>,
    dataset: Option<&Path>,
) -> Result<LoadedVocabulary, VocabularyChoiceError> {
    Ok(VocabularySource::for_dataset(choice, dataset)?.load()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absent_choice_is_the_real_builtin() {
        assert_eq!(
            VocabularySource::parse(None).expect("default"),
            VocabularySource::Builtin("real")
        );
        assert_eq!(default_vocabulary_name(), "builtin:real");
    }

    #[test]
    fn builtin_names_and_files_are_told_apart() {
        assert_eq!(
            VocabularySource::parse(Some("builtin:synthetic")).expect("known"),
            VocabularySource::Builtin("synthetic")
        );
        assert_eq!(
            VocabularySource::parse(Some("voc/ORBvoc.txt")).expect("a path"),
            VocabularySource::File(PathBuf::from("voc/ORBvoc.txt"))
        );
        let error = VocabularySource::parse(Some("builtin:orbvoc")).expect_err("unknown");
        let message = error.to_string();
        assert!(message.contains("builtin:orbvoc"), "{message}");
        assert!(
            message.contains("builtin:real, builtin:synthetic"),
            "{message}"
        );
        assert!(error.is_bad_input());
        assert!(VocabularySource::parse(Some(" ")).is_err());
    }

    #[test]
    fn every_builtin_loads_with_a_distinct_hash() {
        let mut hashes = Vec::new();
        for builtin in &BUILTIN_VOCABULARIES {
            let loaded = VocabularySource::Builtin(builtin.name)
                .load()
                .expect("a built-in vocabulary loads");
            assert!(loaded.vocabulary.word_count() > 10_000, "{}", builtin.name);
            assert_eq!(loaded.identity.hash.len(), 16);
            assert_eq!(
                loaded.identity,
                VocabularySource::Builtin(builtin.name)
                    .identity()
                    .expect("identity")
            );
            hashes.push(loaded.identity.hash);
        }
        hashes.dedup();
        assert_eq!(hashes.len(), BUILTIN_VOCABULARIES.len());
    }

    #[test]
    fn without_a_choice_a_rendered_dataset_gets_the_synthetic_vocabulary() {
        let dir = std::env::temp_dir().join(format!("slamopt-voc-default-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        assert_eq!(
            VocabularySource::for_dataset(None, Some(&dir)).expect("default"),
            VocabularySource::Builtin("real")
        );
        std::fs::write(dir.join(crate::dataset::synth::SYNTH_MARKER_FILE), "{}").expect("marker");
        assert_eq!(
            VocabularySource::for_dataset(None, Some(&dir)).expect("default"),
            VocabularySource::Builtin("synthetic")
        );
        assert_eq!(
            VocabularySource::for_dataset(Some("builtin:real"), Some(&dir)).expect("chosen"),
            VocabularySource::Builtin("real"),
            "a choice wins over the dataset's kind"
        );
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn a_missing_file_names_the_file() {
        let error = load_vocabulary(Some("/nonexistent/ORBvoc.txt"), None).expect_err("missing");
        assert!(
            error.to_string().contains("/nonexistent/ORBvoc.txt"),
            "{error}"
        );
    }
}
