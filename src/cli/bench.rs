//! `slamopt bench orb DIR`: times ORB extraction (ORB-SLAM2's extractor, one thread) per frame
//! of a TUM / EuRoC / KITTI / synthetic sequence. All frames are decoded first, so only the
//! extraction is timed; prints median / mean / p90 milliseconds, keypoints per frame and per
//! level, and the mean time of each stage. The median CPU time of the thread per frame is
//! reported too: on a shared machine it is less disturbed by other processes than wall time.
//! With `--repeat N` the frames are extracted in N passes and each frame's times are its
//! fastest pass. With `--json`, exactly one JSON object on stdout.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::Serialize;
use slamopt::dataset::{self, FrameOptions, FrameReader, GreyImage};
use slamopt::features::orb::StageTimes;
use slamopt::features::{ImageView, OrbExtractor, OrbParams};

/// Benchmark subcommands.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time ORB feature extraction per frame (after decoding).
    Orb(OrbArgs),
}

/// Arguments of `bench orb`.
#[derive(Debug, Args)]
pub struct OrbArgs {
    /// The dataset folder (TUM RGB-D, EuRoC, KITTI or a `dataset synth` output).
    pub dir: PathBuf,
    /// Features per frame (ORB-SLAM2's nFeatures); scale 1.2, 8 levels, FAST 20 / 7.
    #[arg(long, default_value_t = 1000)]
    pub features: usize,
    /// Number of frames from the start of the sequence.
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Passes over the frames; each frame's time is its fastest pass (a shared machine's
    /// other processes only ever add time).
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The JSON report of `bench orb`.
#[derive(Debug, Serialize)]
struct OrbReport {
    frames: usize,
    features: usize,
    median_ms: f64,
    cpu_median_ms: f64,
    mean_ms: f64,
    p90_ms: f64,
    keypoints_mean: f64,
    keypoints_per_level_mean: Vec<f64>,
    stages_mean_ms: StagesMs,
}

/// Mean stage times, milliseconds.
#[derive(Debug, Default, Serialize)]
struct StagesMs {
    pyramid: f64,
    fast: f64,
    distribute: f64,
    orientation: f64,
    blur: f64,
    descriptor: f64,
}

/// Runs a bench subcommand.
pub fn run(command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::Orb(args) => run_orb(&args),
    }
}

/// The value at quantile `q` (linear interpolation between order statistics, as numpy).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let position = q * (sorted.len() - 1) as f64;
    let (low, high) = (position.floor() as usize, position.ceil() as usize);
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

fn run_orb(args: &OrbArgs) -> anyhow::Result<()> {
    if args.frames == 0 {
        return Err(super::BadInput("--frames 0: at least one frame is needed".into()).into());
    }
    let params = OrbParams {
        features: args.features,
        ..OrbParams::default()
    };
    let mut extractor =
        OrbExtractor::new(params).map_err(|err| super::BadInput(format!("--features: {err}")))?;
    let sequence = dataset::open_sequence(&args.dir, None)
        .with_context(|| format!("opening {}", args.dir.display()))?;
    let frames: Vec<_> = sequence.frames.iter().take(args.frames).cloned().collect();
    if frames.is_empty() {
        return Err(super::BadInput(format!("{}: no frames", args.dir.display())).into());
    }
    let images: Vec<GreyImage> = FrameReader::new(frames, FrameOptions::default())
        .map(|frame| frame.map(|f| f.grey))
        .collect::<Result<_, _>>()?;

    let levels = extractor.levels();
    if args.repeat == 0 {
        return Err(super::BadInput("--repeat 0: at least one pass is needed".into()).into());
    }
    let mut times = vec![f64::INFINITY; images.len()];
    let mut cpu_times = vec![f64::INFINITY; images.len()];
    let mut keypoint_total = 0usize;
    let mut level_totals = vec![0usize; levels];
    let (mut keypoints, mut descriptors) = (Vec::new(), Vec::new());
    for pass in 0..args.repeat {
        for (i, image) in images.iter().enumerate() {
            let view = ImageView::new(image.width as usize, image.height as usize, &image.pixels)?;
            let start = Instant::now();
            let cpu_start = cpu_time::ThreadTime::now();
            extractor.extract_into(view, &mut keypoints, &mut descriptors)?;
            cpu_times[i] = cpu_times[i].min(cpu_start.elapsed().as_secs_f64() * 1e3);
            times[i] = times[i].min(start.elapsed().as_secs_f64() * 1e3);
            if pass == 0 {
                keypoint_total += keypoints.len();
                for (total, &count) in level_totals.iter_mut().zip(extractor.level_counts()) {
                    *total += count;
                }
            }
        }
    }
    // A second pass with stage timing (its overhead stays out of the numbers above).
    extractor.set_stage_timing(true);
    let mut stages = StagesMs::default();
    for image in &images {
        let view = ImageView::new(image.width as usize, image.height as usize, &image.pixels)?;
        extractor.extract_into(view, &mut keypoints, &mut descriptors)?;
        let StageTimes {
            pyramid_ms,
            fast_ms,
            distribute_ms,
            orientation_ms,
            blur_ms,
            descriptor_ms,
        } = extractor.stage_times();
        stages.pyramid += pyramid_ms;
        stages.fast += fast_ms;
        stages.distribute += distribute_ms;
        stages.orientation += orientation_ms;
        stages.blur += blur_ms;
        stages.descriptor += descriptor_ms;
    }
    let n = images.len() as f64;
    for stage in [
        &mut stages.pyramid,
        &mut stages.fast,
        &mut stages.distribute,
        &mut stages.orientation,
        &mut stages.blur,
        &mut stages.descriptor,
    ] {
        *stage /= n;
    }
    let mean_ms = times.iter().sum::<f64>() / n;
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    cpu_times.sort_by(f64::total_cmp);
    let report = OrbReport {
        frames: images.len(),
        features: args.features,
        median_ms: quantile(&sorted, 0.5),
        cpu_median_ms: quantile(&cpu_times, 0.5),
        mean_ms,
        p90_ms: quantile(&sorted, 0.9),
        keypoints_mean: keypoint_total as f64 / n,
        keypoints_per_level_mean: level_totals.iter().map(|&t| t as f64 / n).collect(),
        stages_mean_ms: stages,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "ORB extraction, {} frames of {}",
        report.frames,
        args.dir.display()
    );
    println!(
        "  features {}  (scale 1.2, 8 levels, FAST 20/7, one thread)",
        report.features
    );
    println!(
        "  time per frame: median {:.3} ms  mean {:.3} ms  p90 {:.3} ms",
        report.median_ms, report.mean_ms, report.p90_ms
    );
    println!(
        "  CPU time per frame: median {:.3} ms",
        report.cpu_median_ms
    );
    println!("  keypoints per frame: {:.1}", report.keypoints_mean);
    let per_level: Vec<String> = report
        .keypoints_per_level_mean
        .iter()
        .enumerate()
        .map(|(level, count)| format!("L{level} {count:.1}"))
        .collect();
    println!("  per level: {}", per_level.join("  "));
    let s = &report.stages_mean_ms;
    println!(
        "  stages (mean ms): pyramid {:.3}  fast {:.3}  distribute {:.3}  orientation {:.3}  blur {:.3}  descriptor {:.3}",
        s.pyramid, s.fast, s.distribute, s.orientation, s.blur, s.descriptor
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::quantile;

    #[test]
    fn quantile_interpolates_like_numpy() {
        let sorted = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&sorted, 0.5), 2.5);
        assert!((quantile(&sorted, 0.9) - 3.7).abs() < 1e-12);
        assert_eq!(quantile(&[5.0], 0.9), 5.0);
    }
}
