//! Rectifies the first stereo pair of a EuRoC sequence, writes the two rectified images as PNG
//! (for `bench/rectify_opencv_reference.py --compare`), and times the map computation and the
//! remap of one 752×480 image (both interpolations). Usage:
//! `SLAMOPT_DATA=... cargo run --release --example rectify_euroc [OUT_DIR]`

use std::path::PathBuf;
use std::time::Instant;

use slamopt::dataset::frames::decode_grey;
use slamopt::dataset::{self, Interpolation, Sensor};

fn main() -> anyhow::Result<()> {
    let root = std::env::var_os("SLAMOPT_DATA").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
        PathBuf::from,
    );
    let out_dir = std::env::args()
        .nth(1)
        .map_or_else(std::env::temp_dir, PathBuf::from);
    let sequence = dataset::open_sequence(&root.join("euroc/V1_01_easy_micro"), None)?;
    let rectified = sequence
        .rectification
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("the sequence has no stereo rectification"))?;
    let entry = sequence
        .frames_for(Sensor::Stereo)
        .into_iter()
        .next()
        .ok_or_else(|| anyhow::anyhow!("no stereo pair"))?;
    let right_path = entry
        .right
        .clone()
        .ok_or_else(|| anyhow::anyhow!("no right image"))?;
    let (left, right) = (decode_grey(&entry.image)?, decode_grey(&right_path)?);
    for interpolation in [Interpolation::FixedPoint, Interpolation::Float] {
        let start = Instant::now();
        let rectifier = rectified.rectification.maps(interpolation)?;
        let maps_ms = start.elapsed().as_secs_f64() * 1e3;
        let (left_out, right_out) = rectifier.rectify_pair(&left, &right)?;
        const REPEATS: u32 = 200;
        let start = Instant::now();
        for _ in 0..REPEATS {
            std::hint::black_box(rectifier.left.remap(std::hint::black_box(&left))?);
        }
        let remap_ms = start.elapsed().as_secs_f64() * 1e3 / f64::from(REPEATS);
        println!(
            "{interpolation:?}: maps (both cameras) {maps_ms:.1} ms, remap of one {}x{} image {remap_ms:.3} ms",
            left.width, left.height
        );
        for (name, image) in [("left", &left_out), ("right", &right_out)] {
            let path = out_dir.join(format!("rectified_{name}_{interpolation:?}.png"));
            image::GrayImage::from_raw(image.width, image.height, image.pixels.clone())
                .ok_or_else(|| anyhow::anyhow!("image buffer size"))?
                .save(&path)?;
            println!("wrote {}", path.display());
        }
    }
    Ok(())
}
