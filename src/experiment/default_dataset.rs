//! The embedded default dataset: the synthetic `desk` scene (one period of its trajectory,
//! [`DEFAULT_FRAMES`] frames, seed 0, TUM layout with depth and ground truth plus the stereo
//! pair), generated once on first use into `datasets/` of the checkout (else the user data
//! folder) and reused afterwards. Generation writes to a temporary sibling folder and renames
//! it, so concurrent first runs never see a half-written sequence.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::dataset::synth::{self, SceneKind, SynthError, SynthOptions};
use crate::store::{find_checkout, user_data_dir};

/// The scene of the default dataset.
pub const DEFAULT_SCENE: SceneKind = SceneKind::Desk;

/// Frames of the default dataset (one period of the desk trajectory at 30 Hz).
pub const DEFAULT_FRAMES: usize = 150;

/// Seed of the default dataset.
pub const DEFAULT_SEED: u64 = 0;

/// The file whose presence marks a complete generated sequence.
const COMPLETE_MARKER: &str = "synth.json";

/// Where the default dataset lives: `<checkout>/datasets/synthetic-desk` when the current
/// folder is inside a slamopt checkout, else `<user data folder>/datasets/synthetic-desk`.
pub fn default_dataset_dir() -> PathBuf {
    let base = std::env::current_dir()
        .ok()
        .and_then(|cwd| find_checkout(&cwd))
        .unwrap_or_else(user_data_dir);
    base.join("datasets")
        .join(format!("synthetic-{}", DEFAULT_SCENE.name()))
}

/// The default generation options.
pub fn default_options() -> SynthOptions {
    SynthOptions {
        scene: DEFAULT_SCENE,
        frames: Some(DEFAULT_FRAMES),
        seed: DEFAULT_SEED,
        ..SynthOptions::default()
    }
}

/// Returns `dir` after making sure it holds a generated sequence of `options` (generating it
/// when absent; `progress(done, total)` is called per frame).
pub fn ensure_synthetic(
    dir: &Path,
    options: &SynthOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<PathBuf, SynthError> {
    if dir.join(COMPLETE_MARKER).is_file() {
        return Ok(dir.to_path_buf());
    }
    let name = dir
        .file_name()
        .map_or_else(|| "synthetic".into(), |n| n.to_string_lossy().into_owned());
    static ATTEMPT: AtomicUsize = AtomicUsize::new(0);
    let attempt = ATTEMPT.fetch_add(1, Ordering::Relaxed);
    let staging = dir.with_file_name(format!(".{name}.partial-{}-{attempt}", std::process::id()));
    let io_error = |path: &Path, source: std::io::Error| SynthError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(parent) = staging.parent() {
        std::fs::create_dir_all(parent).map_err(|e| io_error(parent, e))?;
    }
    synth::generate_with_progress(options, &staging, progress)?;
    match std::fs::rename(&staging, dir) {
        Ok(()) => Ok(dir.to_path_buf()),
        // Another process finished first: use its copy.
        Err(_) if dir.join(COMPLETE_MARKER).is_file() => {
            let _ = std::fs::remove_dir_all(&staging);
            Ok(dir.to_path_buf())
        }
        Err(error) => Err(io_error(dir, error)),
    }
}
