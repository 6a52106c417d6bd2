//! `slamopt dataset info`: describes a dataset folder (kind, frames, rate, resolution,
//! sensors, calibration and its source, ground-truth coverage); `--check` also decodes every
//! frame through the background frame reader. With `--json`, exactly one JSON object on stdout.
//! `slamopt dataset synth`: renders a synthetic sequence (TUM layout plus an EuRoC-like stereo
//! pair) with progress on stderr and a one-line summary on stdout.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Subcommand, ValueEnum};
use slamopt::dataset::synth::{self, SceneKind, SynthOptions};
use slamopt::dataset::{self, DatasetKind, FrameOptions, Sensor, SequenceSummary};

/// Dataset subcommands.
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Describe a TUM RGB-D, EuRoC or KITTI folder.
    Info(InfoArgs),
    /// Render a synthetic sequence with exact ground truth (deterministic by seed).
    Synth(SynthArgs),
}

/// Arguments of `dataset info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// The dataset folder.
    pub dir: PathBuf,
    /// Force the layout instead of recognising it (a `dataset synth` folder holds both TUM
    /// and EuRoC-like layouts and opens as TUM by default).
    #[arg(long, value_enum)]
    pub layout: Option<LayoutArg>,
    /// ORB-SLAM2 settings YAML overriding the dataset's own calibration.
    #[arg(long)]
    pub settings: Option<PathBuf>,
    /// Decode every frame (default sensor) to check that all images are readable.
    #[arg(long)]
    pub check: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Dataset layouts of `--layout`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum LayoutArg {
    /// TUM RGB-D.
    Tum,
    /// EuRoC MAV (ASL `mav0/`).
    Euroc,
    /// KITTI odometry.
    Kitti,
}

impl LayoutArg {
    fn kind(self) -> DatasetKind {
        match self {
            LayoutArg::Tum => DatasetKind::TumRgbd,
            LayoutArg::Euroc => DatasetKind::Euroc,
            LayoutArg::Kitti => DatasetKind::Kitti,
        }
    }
}

/// Result of `--check`.
#[derive(Debug, serde::Serialize)]
struct CheckReport {
    sensor: Sensor,
    frames_decoded: usize,
    seconds: f64,
}

/// Runs a dataset subcommand.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<()> {
    match cmd {
        DatasetCommand::Info(args) => info(args),
        DatasetCommand::Synth(args) => run_synth(&args),
    }
}

fn info(args: InfoArgs) -> anyhow::Result<()> {
    let sequence = dataset::open_sequence_as(
        &args.dir,
        args.layout.map(LayoutArg::kind),
        args.settings.as_deref(),
    )?;
    let summary = dataset::summarize(&sequence)?;
    let check = if args.check {
        let sensor = sequence.default_sensor();
        let options = FrameOptions {
            rgb: sensor == Sensor::RgbD,
            right: sensor == Sensor::Stereo,
            depth: sensor == Sensor::RgbD,
            depth_factor: sequence.depth_factor(),
            prefetch: 4,
        };
        let start = Instant::now();
        let mut frames_decoded = 0;
        for frame in sequence.frame_reader(sensor, options)? {
            frame?;
            frames_decoded += 1;
        }
        Some(CheckReport {
            sensor,
            frames_decoded,
            seconds: start.elapsed().as_secs_f64(),
        })
    } else {
        None
    };
    if args.json {
        let mut value = serde_json::to_value(&summary)?;
        if let (Some(check), Some(object)) = (&check, value.as_object_mut()) {
            object.insert("check".to_string(), serde_json::to_value(check)?);
        }
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print_table(&summary);
        if let Some(check) = check {
            println!(
                "check        {} frames decoded ({}) in {:.2} s",
                check.frames_decoded, check.sensor, check.seconds
            );
        }
    }
    Ok(())
}

fn print_table(s: &SequenceSummary) {
    println!("dataset      {}", s.path);
    println!("kind         {}", s.kind);
    let mut frames = format!("{}", s.frames);
    if let Some(pairs) = s.depth_pairs {
        frames.push_str(&format!(" (with depth: {pairs})"));
    }
    if let Some(pairs) = s.stereo_pairs {
        frames.push_str(&format!(" (stereo pairs: {pairs})"));
    }
    println!("frames       {frames}");
    println!("stamps       {:.6} .. {:.6} s", s.first_stamp, s.last_stamp);
    println!(
        "rate         {:.3} Hz (median dt {:.6} s)",
        s.rate_hz, s.median_dt
    );
    println!("resolution   {}x{}", s.resolution[0], s.resolution[1]);
    let sensors: Vec<String> = s.sensors.iter().map(ToString::to_string).collect();
    println!(
        "sensors      {} (default {})",
        sensors.join(", "),
        sensors.first().map_or("-", String::as_str)
    );
    let c = &s.calibration;
    println!("calibration  {} ({})", c.source, c.sensor);
    if let Some(rectification) = &c.rectification {
        println!("  rectification     {rectification}");
    }
    println!(
        "  fx fy cx cy       {} {} {} {}",
        c.intrinsics[0], c.intrinsics[1], c.intrinsics[2], c.intrinsics[3]
    );
    println!(
        "  k1 k2 p1 p2 k3    {} {} {} {} {}",
        c.distortion[0], c.distortion[1], c.distortion[2], c.distortion[3], c.distortion[4]
    );
    if let Some(bf) = c.bf {
        println!("  bf                {bf}");
    }
    if let Some(factor) = c.depth_map_factor {
        println!("  depth factor      {factor}");
    }
    println!("  ORB features      {}", c.orb_features);
    match &s.ground_truth {
        None => println!("ground truth none"),
        Some(gt) => {
            println!(
                "ground truth {} ({}, {}): {} poses, {:.6} .. {:.6} s",
                gt.path,
                gt.format,
                match gt.frame {
                    dataset::GroundTruthFrame::Camera => "camera",
                    dataset::GroundTruthFrame::Body => "body",
                },
                gt.poses,
                gt.first_stamp,
                gt.last_stamp
            );
            println!(
                "  coverage          {} of {} frames ({:.1} %) within {} s",
                gt.frames_covered,
                s.frames,
                100.0 * gt.fraction_covered,
                dataset::info::COVERAGE_MAX_DIFFERENCE
            );
        }
    }
    for note in &s.notes {
        println!("note         {note}");
    }
}

/// Scenes of `--scene`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SceneArg {
    /// A textured 6 × 5 × 3 m room with furniture; one loop of 600 frames.
    LoopRoom,
    /// A cluttered table; a 150-frame sweep.
    Desk,
}

/// Arguments of `dataset synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Output folder (created; must be absent or empty).
    pub out_dir: PathBuf,
    /// Scene to render.
    #[arg(long, value_enum, default_value = "loop-room")]
    pub scene: SceneArg,
    /// Number of frames (default: one trajectory period: 600 for loop-room, 150 for desk).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Seed of textures, trajectory wobble and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Gaussian image noise sigma in grey levels.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Motion blur: number of sub-frames averaged over half a frame interval (1 = none).
    #[arg(long, default_value_t = 1)]
    pub blur: usize,
    /// Do not write the stereo pair (`mav0/`).
    #[arg(long)]
    pub no_stereo: bool,
}

fn run_synth(args: &SynthArgs) -> anyhow::Result<()> {
    let options = SynthOptions {
        scene: match args.scene {
            SceneArg::LoopRoom => SceneKind::LoopRoom,
            SceneArg::Desk => SceneKind::Desk,
        },
        frames: args.frames,
        seed: args.seed,
        noise_sigma: args.noise,
        blur_subframes: args.blur,
        stereo: !args.no_stereo,
        threads: None,
    };
    let started = std::time::Instant::now();
    let progress = |done: usize, total: usize| {
        if done == total || done % 25 == 0 {
            let mut stderr = std::io::stderr().lock();
            let _ = write!(stderr, "\rrendering frame {done}/{total}");
            if done == total {
                let _ = writeln!(stderr);
            }
        }
    };
    let summary = synth::generate_with_progress(&options, &args.out_dir, &progress)?;
    println!(
        "wrote {} frames of {} (seed {}) to {}: {} files, path {:.2} m, {:.1} s",
        summary.frames,
        summary.scene.name(),
        options.seed,
        summary.out_dir.display(),
        summary.files_written,
        summary.path_length,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
