//! `slamopt vocab train DIR... --out FILE`: trains a bag-of-words vocabulary on the images of
//! dataset folders (read with `dataset::open_sequence`, features from the ORB extractor);
//! `slamopt vocab info FILE`: prints what a vocabulary file holds;
//! `slamopt vocab export FILE --format dbow2 --out OUT`: writes a vocabulary in DBoW2's text
//! format (what ORB-SLAM2/3 load as `ORBvoc.txt`).
//!
//! The feature extractor is reached through one function, [`extract_descriptors`] (marked
//! `ORB EXTRACTOR HOOK` below); the training pipeline takes it as a parameter so that tests can
//! drive it with another extractor.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use clap::{Args, Subcommand};
use slamopt::dataset::{self, FrameEntry, FrameOptions, FrameReader, GreyImage};
use slamopt::features::vocabulary::{TrainOptions, TrainingInfo, Vocabulary};
use slamopt::features::{Descriptor, ImageView, OrbExtractor, OrbParams};

use super::BadInput;

/// Vocabulary subcommands.
#[derive(Debug, Subcommand)]
pub enum VocabCommand {
    /// Train a vocabulary (hierarchical k-means, TF-IDF) on the images of dataset folders.
    Train(TrainArgs),
    /// Describe a vocabulary file (k, levels, words, training metadata); slamopt's binary
    /// format or DBoW2's text format (`ORBvoc.txt`).
    Info(InfoArgs),
    /// Write a vocabulary file (slamopt's binary format or DBoW2 text) in another format, e.g.
    /// DBoW2's text format for ORB-SLAM2/3 (`bench/orbslam3_reference.py`).
    Export(ExportArgs),
}

/// Formats `vocab export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// DBoW2's text format (`saveToTextFile`, ORB-SLAM's `loadFromTextFile`).
    Dbow2,
}

/// Arguments of `vocab export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The vocabulary file to read.
    pub file: PathBuf,
    /// The format to write.
    #[arg(long, value_enum, default_value_t = ExportFormat::Dbow2)]
    pub format: ExportFormat,
    /// The file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `vocab train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Dataset folders (TUM RGB-D, EuRoC, KITTI, or `dataset synth` output).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// The vocabulary file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Branching factor.
    #[arg(long, default_value_t = 10)]
    pub k: u32,
    /// Depth of the tree.
    #[arg(long, default_value_t = 5)]
    pub levels: u32,
    /// Images per folder, evenly spaced over the sequence (default: all).
    #[arg(long)]
    pub max_images: Option<usize>,
    /// Features extracted per image.
    #[arg(long, default_value_t = 1000)]
    pub features: usize,
    /// Seed of the k-means++ seeding.
    #[arg(long, default_value_t = TrainOptions::default().seed)]
    pub seed: u64,
    /// Cap on k-means iterations per node.
    #[arg(long, default_value_t = TrainOptions::default().max_iterations)]
    pub max_iterations: u32,
}

/// Arguments of `vocab info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The vocabulary file.
    pub file: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Runs a vocab subcommand.
pub fn run(cmd: VocabCommand) -> anyhow::Result<()> {
    match cmd {
        VocabCommand::Train(args) => {
            // Before the (long) training, not after it.
            super::checks::output_file("--out", &args.out)?;
            let vocabulary = train(&args, &extract_descriptors)?;
            println!(
                "wrote {}: k {}, levels {}, {} words, {} nodes, from {} images ({} descriptors)",
                args.out.display(),
                vocabulary.k(),
                vocabulary.levels(),
                vocabulary.word_count(),
                vocabulary.node_count(),
                vocabulary.info().images,
                vocabulary.info().descriptors
            );
            Ok(())
        }
        VocabCommand::Info(args) => info(&args),
        VocabCommand::Export(args) => export(&args),
    }
}

/// `vocab export`: reads any vocabulary file and writes it in the requested format.
fn export(args: &ExportArgs) -> anyhow::Result<()> {
    super::checks::output_file("--out", &args.out)?;
    let vocabulary = Vocabulary::load_any(&args.file)?;
    let text = match args.format {
        ExportFormat::Dbow2 => vocabulary.to_dbow2_text(),
    };
    std::fs::write(&args.out, text).with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "wrote {} (DBoW2 text): k {}, levels {}, {} words, {} nodes",
        args.out.display(),
        vocabulary.k(),
        vocabulary.levels(),
        vocabulary.word_count(),
        vocabulary.node_count()
    );
    Ok(())
}

// ───────────────────────────── ORB EXTRACTOR HOOK ─────────────────────────────
/// Name recorded in the vocabulary file for the extractor below.
const EXTRACTOR_NAME: &str = "slamopt ORB";

/// Extracts up to `features` ORB descriptors from a grey image with slamopt's ORB-SLAM2-style
/// extractor (default pyramid: 8 levels, scale 1.2, FAST thresholds 20 / 7). This is the one
/// place the vocabulary CLI calls the extractor.
fn extract_descriptors(image: &GreyImage, features: usize) -> anyhow::Result<Vec<Descriptor>> {
    let params = OrbParams {
        features,
        ..OrbParams::default()
    };
    let view = ImageView::new(image.width as usize, image.height as usize, &image.pixels)?;
    Ok(OrbExtractor::new(params)?.extract(view)?.1)
}
// ──────────────────────────────────────────────────────────────────────────────

/// An extractor: grey image and feature budget → descriptors.
type Extractor<'a> = &'a dyn Fn(&GreyImage, usize) -> anyhow::Result<Vec<Descriptor>>;

/// Every `step`-th frame so that at most `max` frames are kept, evenly spread.
fn evenly_spaced(frames: Vec<FrameEntry>, max: Option<usize>) -> Vec<FrameEntry> {
    match max {
        Some(max) if max < frames.len() => {
            let count = frames.len();
            (0..max).map(|i| frames[i * count / max].clone()).collect()
        }
        _ => frames,
    }
}

/// Reads the images of the folders, extracts their descriptors, trains and writes the
/// vocabulary. Progress goes to stderr.
fn train(args: &TrainArgs, extract: Extractor<'_>) -> anyhow::Result<Vocabulary> {
    let options = TrainOptions {
        k: args.k,
        levels: args.levels,
        seed: args.seed,
        max_iterations: args.max_iterations,
    };
    if options.k < 2 {
        return Err(BadInput(format!("--k must be at least 2, got {}", options.k)).into());
    }
    if !(1..=16).contains(&options.levels) {
        return Err(BadInput(format!(
            "--levels must be within 1..=16, got {}",
            options.levels
        ))
        .into());
    }
    if args.max_images == Some(0) || args.features == 0 || options.max_iterations == 0 {
        return Err(BadInput(
            "--max-images, --features and --max-iterations must be at least 1".to_string(),
        )
        .into());
    }
    let mut sequences = Vec::with_capacity(args.dirs.len());
    for dir in &args.dirs {
        sequences.push(dataset::open_sequence(dir, None)?);
    }
    let start = Instant::now();
    let mut images: Vec<Vec<Descriptor>> = Vec::new();
    for (dir, sequence) in args.dirs.iter().zip(sequences) {
        let frames = evenly_spaced(sequence.frames, args.max_images);
        let count = frames.len();
        for (done, frame) in FrameReader::new(frames, FrameOptions::default()).enumerate() {
            let frame = frame?;
            let descriptors = extract(&frame.grey, args.features)
                .with_context(|| format!("{}: frame {}", dir.display(), frame.index))?;
            images.push(descriptors);
            if (done + 1) % 20 == 0 || done + 1 == count {
                eprintln!("{}: {}/{count} images", dir.display(), done + 1);
            }
        }
    }
    let descriptors: usize = images.iter().map(Vec::len).sum();
    eprintln!(
        "extracted {descriptors} descriptors from {} images in {:.1} s; training...",
        images.len(),
        start.elapsed().as_secs_f64()
    );
    let training_start = Instant::now();
    let mut vocabulary = Vocabulary::train(&images, &options)?;
    eprintln!("trained in {:.1} s", training_start.elapsed().as_secs_f64());
    vocabulary.set_info(TrainingInfo {
        sources: args.dirs.iter().map(|d| d.display().to_string()).collect(),
        extractor: format!("{EXTRACTOR_NAME}, {} features", args.features),
        ..vocabulary.info().clone()
    });
    vocabulary.save(&args.out)?;
    Ok(vocabulary)
}

/// What `vocab info --json` prints.
#[derive(Debug, serde::Serialize)]
struct InfoJson<'a> {
    file: String,
    bytes: u64,
    k: u32,
    levels: u32,
    nodes: usize,
    words: usize,
    trained_on: &'a TrainingInfo,
}

fn info(args: &InfoArgs) -> anyhow::Result<()> {
    let vocabulary = Vocabulary::load_any(&args.file)?;
    let bytes = file_size(&args.file);
    let summary = InfoJson {
        file: args.file.display().to_string(),
        bytes,
        k: vocabulary.k(),
        levels: vocabulary.levels(),
        nodes: vocabulary.node_count(),
        words: vocabulary.word_count(),
        trained_on: vocabulary.info(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    let trained = summary.trained_on;
    println!("vocabulary   {} ({} bytes)", summary.file, summary.bytes);
    println!("k            {}", summary.k);
    println!("levels       {}", summary.levels);
    println!("nodes        {}", summary.nodes);
    println!("words        {}", summary.words);
    println!(
        "trained on   {} images, {} descriptors",
        trained.images, trained.descriptors
    );
    println!(
        "seed         {} (k-means cap {} iterations)",
        trained.seed, trained.max_iterations
    );
    if !trained.extractor.is_empty() {
        println!("extractor    {}", trained.extractor);
    }
    for source in &trained.sources {
        println!("source       {source}");
    }
    Ok(())
}

fn file_size(path: &Path) -> u64 {
    std::fs::metadata(path).map_or(0, |m| m.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stand-in extractor for tests: 256 intensity comparisons of point pairs around the
    /// points of a regular grid (BRIEF without detection or orientation), real image content.
    fn grid_brief(image: &GreyImage, features: usize) -> anyhow::Result<Vec<Descriptor>> {
        let (width, height) = (image.width as usize, image.height as usize);
        let margin = 16;
        anyhow::ensure!(width > 2 * margin && height > 2 * margin, "image too small");
        let area = ((width - 2 * margin) * (height - 2 * margin)) as f64;
        let step = ((area / features as f64).sqrt().ceil() as usize).max(1);
        let mut state = 0x1234_5678_u64;
        let mut offset = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 33) % 31) as isize - 15
        };
        let pairs: Vec<[isize; 4]> = (0..256)
            .map(|_| [offset(), offset(), offset(), offset()])
            .collect();
        let pixel = |x: usize, y: usize, dx: isize, dy: isize| {
            let px = (x as isize + dx) as usize;
            let py = (y as isize + dy) as usize;
            image.pixels[py * width + px]
        };
        let mut descriptors = Vec::new();
        for y in (margin..height - margin).step_by(step) {
            for x in (margin..width - margin).step_by(step) {
                let mut d = [0u8; 32];
                for (bit, [ax, ay, bx, by]) in pairs.iter().enumerate() {
                    if pixel(x, y, *ax, *ay) < pixel(x, y, *bx, *by) {
                        d[bit / 8] |= 1 << (bit % 8);
                    }
                }
                descriptors.push(d);
            }
        }
        descriptors.truncate(features);
        Ok(descriptors)
    }

    fn tum_dir() -> Option<PathBuf> {
        let root = std::env::var_os("SLAMOPT_DATA").map_or_else(
            || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
            PathBuf::from,
        );
        let dir = root.join("tum/rgbd_dataset_freiburg1_rpy");
        if dir.is_dir() {
            Some(dir)
        } else {
            eprintln!("skipping: {} not found (set SLAMOPT_DATA)", dir.display());
            None
        }
    }

    fn args(dir: PathBuf, out: PathBuf, max_images: usize, levels: u32) -> TrainArgs {
        TrainArgs {
            dirs: vec![dir],
            out,
            k: 10,
            levels,
            max_images: Some(max_images),
            features: 1000,
            seed: 7,
            max_iterations: 100,
        }
    }

    #[test]
    fn evenly_spaced_keeps_first_and_spreads() {
        let dir = PathBuf::from("/x");
        let frames: Vec<FrameEntry> = (0..10)
            .map(|i| FrameEntry {
                index: i,
                stamp: i as f64,
                image: dir.join(format!("{i}.png")),
                right: None,
                depth: None,
                depth_stamp: None,
            })
            .collect();
        let kept: Vec<usize> = evenly_spaced(frames.clone(), Some(4))
            .iter()
            .map(|f| f.index)
            .collect();
        assert_eq!(kept, vec![0, 2, 5, 7]);
        assert_eq!(evenly_spaced(frames.clone(), None).len(), 10);
        assert_eq!(evenly_spaced(frames, Some(20)).len(), 10);
    }

    #[test]
    fn training_on_real_images_writes_a_loadable_vocabulary() {
        let Some(dir) = tum_dir() else { return };
        let out = std::env::temp_dir().join(format!("slamopt-vocab-{}.voc", std::process::id()));
        let start = Instant::now();
        let vocabulary =
            train(&args(dir.clone(), out.clone(), 100, 5), &grid_brief).expect("trains");
        eprintln!(
            "100 images x ~1000 grid-BRIEF features, k 10, L 5: {:.1} s (decode + extract + train), {} words",
            start.elapsed().as_secs_f64(),
            vocabulary.word_count()
        );
        assert_eq!(vocabulary.info().images, 100);
        assert!(vocabulary.info().descriptors >= 90_000);
        assert!(vocabulary.word_count() > 1000);
        let loaded = Vocabulary::load(&out).expect("loads");
        assert_eq!(loaded, vocabulary);
        assert_eq!(loaded.info().sources, vec![dir.display().to_string()]);
        let _ = std::fs::remove_file(&out);
    }

    #[test]
    fn the_orb_hook_gives_orb_descriptors() {
        let Some(dir) = tum_dir() else { return };
        let out =
            std::env::temp_dir().join(format!("slamopt-vocab-orb-{}.voc", std::process::id()));
        let vocabulary =
            train(&args(dir, out.clone(), 2, 2), &extract_descriptors).expect("trains");
        assert_eq!(vocabulary.info().images, 2);
        // 1000 features per image by default, ±the quadtree's rounding.
        assert!(
            vocabulary.info().descriptors >= 1900,
            "{:?}",
            vocabulary.info()
        );
        let _ = std::fs::remove_file(&out);
    }

    #[test]
    fn bad_options_are_bad_input() {
        let mut bad = args(
            PathBuf::from("/nonexistent"),
            PathBuf::from("/tmp/x.voc"),
            1,
            5,
        );
        bad.k = 1;
        let err = train(&bad, &grid_brief).expect_err("k = 1");
        assert!(err.is::<BadInput>());
        bad.k = 10;
        bad.levels = 0;
        assert!(train(&bad, &grid_brief)
            .expect_err("levels 0")
            .is::<BadInput>());
        bad.levels = 5;
        let err = train(&bad, &grid_brief).expect_err("missing folder");
        assert_eq!(super::super::exit_status(&err), 2, "{err:#}");
    }

    #[test]
    fn export_writes_the_committed_vocabulary_as_dbow2_text_that_reads_back() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("datasets/vocabulary/synthetic-orb-k10-l5.voc");
        let out =
            std::env::temp_dir().join(format!("slamopt-vocab-export-{}.txt", std::process::id()));
        let args = ExportArgs {
            file: file.clone(),
            format: ExportFormat::Dbow2,
            out: out.clone(),
        };
        export(&args).expect("exports");
        let original = Vocabulary::load(&file).expect("committed vocabulary loads");
        let text = std::fs::read_to_string(&out).expect("written");
        assert!(
            text.starts_with("10 5 0 0\n"),
            "{}",
            &text[..20.min(text.len())]
        );
        let exported = Vocabulary::load_any(&out).expect("reads back");
        assert_eq!(exported.node_count(), original.node_count());
        assert_eq!(exported.word_count(), original.word_count());
        for word in [0, 1, 777, original.word_count() as u32 - 1] {
            assert_eq!(exported.word_weight(word), original.word_weight(word));
            assert_eq!(exported.word_node(word), original.word_node(word));
        }
        let probes: Vec<Descriptor> = (0u8..50)
            .map(|seed| std::array::from_fn(|i| seed.wrapping_mul(37) ^ (i as u8 * 11)))
            .collect();
        assert_eq!(
            exported.transform(&probes, 4),
            original.transform(&probes, 4)
        );
        let _ = std::fs::remove_file(&out);

        let missing = ExportArgs {
            file: PathBuf::from("/nonexistent/vocabulary.voc"),
            format: ExportFormat::Dbow2,
            out,
        };
        let err = export(&missing).expect_err("missing file");
        assert_eq!(super::super::exit_status(&err), 2, "{err:#}");
    }
}
