//! Times the FAST stage of the ORB extractor (score map at threshold 7 and the cell-wise
//! suppression, on every pyramid level) over the first frames of a TUM sequence, and prints a
//! fingerprint of the whole extraction (keypoints and descriptors) so that two versions of
//! the extractor can be checked to give identical results. Usage:
//! `SLAMOPT_DATA=... cargo run --release --example orb_timing [FRAMES]`

use std::hash::{Hash, Hasher};
use std::path::PathBuf;
use std::time::Instant;

use slamopt::dataset::{self, FrameOptions, FrameReader, GreyImage};
use slamopt::features::fast::{self, FastScratch, Region};
use slamopt::features::{ImageView, OrbExtractor, OrbParams};

fn main() -> anyhow::Result<()> {
    let root = std::env::var_os("SLAMOPT_DATA").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
        PathBuf::from,
    );
    let frames: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(100);
    let sequence = dataset::open_sequence(&root.join("tum/rgbd_dataset_freiburg1_rpy"), None)?;
    let entries: Vec<_> = sequence.frames.iter().take(frames).cloned().collect();
    let images: Vec<GreyImage> = FrameReader::new(entries, FrameOptions::default())
        .map(|frame| frame.map(|f| f.grey))
        .collect::<Result<_, _>>()?;
    let mut extractor = OrbExtractor::new(OrbParams::default())?;
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    let mut pyramids = Vec::new();
    for image in &images {
        let view = ImageView::new(image.width as usize, image.height as usize, &image.pixels)?;
        let (keypoints, descriptors) = extractor.extract(view)?;
        for k in &keypoints {
            for v in [k.x, k.y, k.size, k.angle, k.response] {
                v.to_bits().hash(&mut hasher);
            }
            k.octave.hash(&mut hasher);
        }
        descriptors.hash(&mut hasher);
        let levels: Vec<(usize, usize, Vec<u8>)> = extractor
            .pyramid()
            .iter()
            .map(|l| {
                let v = l.view();
                (v.width(), v.height(), v.pixels().to_vec())
            })
            .collect();
        pyramids.push(levels);
    }
    println!("fingerprint {:016x}", hasher.finish());

    let mut scratch = FastScratch::default();
    let mut scores = Vec::new();
    let mut corners = Vec::new();
    let (mut best_score, mut best_suppress) = (f64::MAX, f64::MAX);
    for round in 0..7 {
        let (mut score_s, mut suppress_s, mut count) = (0.0, 0.0, 0usize);
        for levels in &pyramids {
            for (w, h, pixels) in levels {
                let (w, h) = (*w, *h);
                if w <= 39 || h <= 39 {
                    continue;
                }
                scores.resize(w * h, 0);
                let whole = Region {
                    x0: 19,
                    x1: w - 19,
                    y0: 19,
                    y1: h - 19,
                };
                let start = Instant::now();
                fast::score_region(pixels, w, h, whole, 7, &mut scores, &mut scratch);
                let mid = Instant::now();
                corners.clear();
                fast::suppress_in_region(&scores, w, whole, 20, &mut corners);
                fast::suppress_in_region(&scores, w, whole, 7, &mut corners);
                suppress_s += mid.elapsed().as_secs_f64();
                score_s += (mid - start).as_secs_f64();
                count += corners.len();
            }
        }
        let n = pyramids.len() as f64;
        println!(
            "round {round}: score map {:.3} ms/frame, suppression (whole level at 20 and 7) {:.3} ms/frame, {:.0} corners/frame",
            score_s * 1e3 / n,
            suppress_s * 1e3 / n,
            count as f64 / n
        );
        best_score = best_score.min(score_s * 1e3 / n);
        best_suppress = best_suppress.min(suppress_s * 1e3 / n);
    }
    println!("best: score map {best_score:.3} ms/frame, suppression {best_suppress:.3} ms/frame");
    Ok(())
}
