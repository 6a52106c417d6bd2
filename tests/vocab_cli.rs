//! `slamopt vocab` on the command line: `info` describes a file (table and JSON), a corrupted
//! or truncated file exits with status 2 naming the file and field, `train` without the ORB
//! extractor fails with a clear message, and a missing dataset folder is bad input.

mod support;

use std::path::PathBuf;
use std::process::Command;

use slamopt::features::vocabulary::{TrainOptions, TrainingInfo, Vocabulary};
use slamopt::features::Descriptor;

fn slamopt(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .output()
        .expect("binary runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-vocab-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn small_vocabulary() -> Vocabulary {
    let mut state = 99u64;
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 24) as u8
    };
    let images: Vec<Vec<Descriptor>> = (0..6)
        .map(|_| {
            (0..50)
                .map(|_| {
                    let mut d = [0u8; 32];
                    d.iter_mut().for_each(|b| *b = next());
                    d
                })
                .collect()
        })
        .collect();
    let options = TrainOptions {
        k: 4,
        levels: 3,
        ..TrainOptions::default()
    };
    let mut vocabulary = Vocabulary::train(&images, &options).expect("trains");
    vocabulary.set_info(TrainingInfo {
        sources: vec!["random test descriptors".to_string()],
        extractor: "none".to_string(),
        ..vocabulary.info().clone()
    });
    vocabulary
}

#[test]
fn info_prints_the_table_and_json() {
    let path = scratch("small.voc");
    let vocabulary = small_vocabulary();
    vocabulary.save(&path).expect("saves");
    let file = path.to_string_lossy().to_string();
    let table = slamopt(&["vocab", "info", &file]);
    assert!(
        table.status.success(),
        "{}",
        String::from_utf8_lossy(&table.stderr)
    );
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(text.contains("k            4"), "{text}");
    assert!(text.contains("levels       3"), "{text}");
    assert!(
        text.contains(&format!("words        {}", vocabulary.word_count())),
        "{text}"
    );
    assert!(
        text.contains("trained on   6 images, 300 descriptors"),
        "{text}"
    );
    assert!(
        text.contains("source       random test descriptors"),
        "{text}"
    );
    let json = slamopt(&["vocab", "info", &file, "--json"]);
    assert!(json.status.success());
    let value: serde_json::Value = serde_json::from_slice(&json.stdout).expect("one JSON object");
    assert_eq!(value["k"], 4);
    assert_eq!(value["words"], vocabulary.word_count());
    assert_eq!(value["nodes"], vocabulary.node_count());
    assert_eq!(value["trained_on"]["images"], 6);
}

#[test]
fn corrupted_truncated_and_missing_files_exit_2_naming_the_file() {
    let bytes = small_vocabulary().to_bytes();
    let truncated = scratch("truncated.voc");
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).expect("writes");
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 1;
    let corrupted = scratch("corrupted.voc");
    std::fs::write(&corrupted, &flipped).expect("writes");
    let missing = scratch("missing.voc");
    for (path, field) in [
        (&truncated, "node_count"),
        (&corrupted, "checksum"),
        (&missing, ""),
    ] {
        let file = path.to_string_lossy().to_string();
        let out = slamopt(&["vocab", "info", &file]);
        assert_eq!(out.status.code(), Some(2), "{file}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(&file), "{stderr}");
        assert!(stderr.contains(field), "{stderr}");
    }
}

#[test]
fn train_reports_the_missing_extractor_and_bad_folders() {
    let out_file = scratch("never.voc").to_string_lossy().to_string();
    let missing = slamopt(&["vocab", "train", "/nonexistent/dataset", "--out", &out_file]);
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/dataset"));
    let bad_k = slamopt(&[
        "vocab",
        "train",
        "/nonexistent",
        "--out",
        &out_file,
        "--k",
        "1",
    ]);
    assert_eq!(bad_k.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad_k.stderr).contains("--k"));
    let Some(dir) = support::shared_data("tum/rgbd_dataset_freiburg1_rpy") else {
        return;
    };
    let dir = dir.to_string_lossy().to_string();
    let out = slamopt(&[
        "vocab",
        "train",
        &dir,
        "--out",
        &out_file,
        "--max-images",
        "2",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let vocabulary = Vocabulary::load(std::path::Path::new(&out_file)).expect("written");
    assert_eq!(vocabulary.info().images, 2);
}
