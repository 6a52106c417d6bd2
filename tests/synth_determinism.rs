//! The same options (seed included) give byte-identical files, whatever the thread count; a
//! different seed gives different images and a different trajectory wobble.

mod synth_support;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use slamopt::dataset::synth::{SceneKind, SynthOptions};
use synth_support::*;

/// Every file under `root`, by relative path, with its bytes.
fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("readable folder") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let bytes = std::fs::read(&path).expect("readable file");
                out.insert(
                    path.strip_prefix(root).expect("under root").to_path_buf(),
                    bytes,
                );
            }
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_different_seed_different_bytes() {
    let base = SynthOptions {
        scene: SceneKind::Desk,
        frames: Some(3),
        seed: 5,
        noise_sigma: 2.0,
        blur_subframes: 3,
        ..SynthOptions::default()
    };
    let (a_dir, _) = generate(
        "det-a",
        &SynthOptions {
            threads: Some(1),
            ..base.clone()
        },
    );
    let (b_dir, _) = generate(
        "det-b",
        &SynthOptions {
            threads: Some(2),
            ..base.clone()
        },
    );
    let (c_dir, _) = generate(
        "det-c",
        &SynthOptions {
            seed: 6,
            ..base.clone()
        },
    );
    let (a, b, c) = (files(&a_dir), files(&b_dir), files(&c_dir));
    // 3 frames × 4 images + rgb, depth, groundtruth, settings, synth.json + 5 EuRoC files.
    assert_eq!(a.len(), 3 * 4 + 10);
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (path, bytes) in &a {
        assert!(
            bytes == &b[path],
            "{} differs between two runs of seed 5",
            path.display()
        );
    }
    // Seed 6: same layout, but every image and the ground truth differ.
    assert_eq!(a.keys().collect::<Vec<_>>(), c.keys().collect::<Vec<_>>());
    for (path, bytes) in &a {
        let name = path.to_string_lossy().replace('\\', "/");
        let seed_dependent = name.ends_with(".png")
            || name == "groundtruth.txt"
            || name == "mav0/state_groundtruth_estimate0/data.csv"
            || name == "synth.json"
            // The comment line names the seed.
            || name == "rgb.txt"
            || name == "depth.txt";
        if seed_dependent {
            assert!(bytes != &c[path], "{name} is the same for seeds 5 and 6");
        } else {
            assert!(bytes == &c[path], "{name} should not depend on the seed");
        }
    }
    for dir in [a_dir, b_dir, c_dir] {
        let _ = std::fs::remove_dir_all(dir);
    }
}
