//! Provenance of a run: slamopt version, git commit and dirty flag of the checkout the binary
//! was built from (when it is still there), host, CPU model, OS, and a content hash of the
//! dataset folder.

use std::path::Path;
use std::process::Command;

use super::config::fnv1a64;
use crate::store::{current_host, Provenance};

/// Files up to this size are hashed by content; larger ones (images) by relative path and size.
pub const CONTENT_HASH_MAX_FILE_BYTES: u64 = 1 << 20;

/// The provenance of a run on `dataset` (hash computed here) with the given configuration
/// hash, sensor and seed.
pub fn collect(
    dataset: Option<&Path>,
    config_hash: Option<String>,
    sensor: Option<String>,
    seed: Option<u64>,
) -> Provenance {
    let (git_commit, git_dirty) = git_state();
    Provenance {
        slamopt_version: env!("CARGO_PKG_VERSION").to_string(),
        git_commit,
        git_dirty,
        host: current_host(),
        cpu_model: cpu_model(),
        os: os_description(),
        config_hash,
        dataset_path: dataset.map(|d| {
            std::fs::canonicalize(d)
                .unwrap_or_else(|_| d.to_path_buf())
                .display()
                .to_string()
        }),
        dataset_hash: dataset.and_then(|d| dataset_content_hash(d).ok()),
        sensor,
        seed,
        vocabulary: None,
        vocabulary_hash: None,
    }
}

/// `git rev-parse HEAD` and whether `git status --porcelain` lists changes, in the source
/// checkout of this binary (`CARGO_MANIFEST_DIR` at build time); `(None, None)` when git or
/// the checkout is unavailable.
pub fn git_state() -> (Option<String>, Option<bool>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !dir.is_dir() {
        return (None, None);
    }
    let run = |args: &[&str]| {
        Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = run(&["rev-parse", "HEAD"]).filter(|c| !c.is_empty());
    let dirty = commit
        .as_ref()
        .and_then(|_| run(&["status", "--porcelain", "--untracked-files=no"]))
        .map(|s| !s.is_empty());
    (commit, dirty)
}

/// The "model name" of `/proc/cpuinfo`.
pub fn cpu_model() -> Option<String> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    text.lines()
        .find(|line| line.starts_with("model name"))
        .and_then(|line| line.split_once(':'))
        .map(|(_, value)| value.trim().to_string())
}

/// `linux 6.1.0-...` (OS and kernel release when known).
pub fn os_description() -> String {
    let release = std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_string())
        .unwrap_or_default();
    if release.is_empty() {
        std::env::consts::OS.to_string()
    } else {
        format!("{} {release}", std::env::consts::OS)
    }
}

/// FNV-1a 64 (hex) over every file under `dir` in sorted relative-path order: the path, the
/// size, and the content of files up to [`CONTENT_HASH_MAX_FILE_BYTES`] (lists, calibration,
/// ground truth); large files (images) count by path and size only, so hashing stays fast.
pub fn dataset_content_hash(dir: &Path) -> std::io::Result<String> {
    let mut files = Vec::new();
    collect_files(dir, dir, &mut files)?;
    files.sort();
    let mut bytes = Vec::new();
    for relative in &files {
        let path = dir.join(relative);
        let size = std::fs::metadata(&path)?.len();
        bytes.extend_from_slice(relative.as_bytes());
        bytes.push(0);
        bytes.extend_from_slice(&size.to_le_bytes());
        if size <= CONTENT_HASH_MAX_FILE_BYTES {
            bytes.extend_from_slice(&std::fs::read(&path)?);
        }
    }
    Ok(format!("{:016x}", fnv1a64(&bytes)))
}

fn collect_files(root: &Path, dir: &Path, out: &mut Vec<String>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let path = entry.path();
        let kind = entry.file_type()?;
        if kind.is_dir() {
            collect_files(root, &path, out)?;
        } else if kind.is_file() {
            if let Ok(relative) = path.strip_prefix(root) {
                out.push(relative.to_string_lossy().replace('\\', "/"));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dataset_hash_changes_with_content_and_not_with_nothing() {
        let dir = std::env::temp_dir().join(format!("slamopt-prov-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("rgb")).expect("temp dir");
        std::fs::write(dir.join("rgb.txt"), "1.0 rgb/1.png\n").expect("write");
        std::fs::write(dir.join("rgb/1.png"), [0u8; 10]).expect("write");
        let first = dataset_content_hash(&dir).expect("hash");
        assert_eq!(first, dataset_content_hash(&dir).expect("hash"));
        std::fs::write(dir.join("rgb.txt"), "2.0 rgb/1.png\n").expect("write");
        let second = dataset_content_hash(&dir).expect("hash");
        assert_ne!(first, second);
        std::fs::remove_dir_all(&dir).expect("cleanup");
        assert!(dataset_content_hash(&dir).is_err());
    }

    #[test]
    fn provenance_has_version_host_and_os() {
        let p = collect(None, Some("abc".into()), Some("rgbd".into()), Some(3));
        assert_eq!(p.slamopt_version, env!("CARGO_PKG_VERSION"));
        assert!(!p.host.is_empty());
        assert!(p.os.starts_with(std::env::consts::OS));
        assert_eq!(p.config_hash.as_deref(), Some("abc"));
        assert_eq!(p.seed, Some(3));
    }
}
