//! `slamopt dataset synth`: renders a synthetic sequence (TUM layout plus an EuRoC-like stereo
//! pair) with progress on stderr and a one-line summary on stdout.

use std::io::Write as _;
use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};
use slamopt::dataset::synth::{self, SceneKind, SynthError, SynthOptions};

/// Dataset subcommands.
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Render a synthetic sequence with exact ground truth (deterministic by seed).
    Synth(SynthArgs),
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

/// True when a cause of `err` is a synth error caused by bad options or paths.
pub fn is_bad_input(err: &anyhow::Error) -> bool {
    err.chain()
        .filter_map(|cause| cause.downcast_ref::<SynthError>())
        .any(SynthError::is_bad_input)
}

/// Runs a dataset subcommand.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<()> {
    match cmd {
        DatasetCommand::Synth(args) => run_synth(&args),
    }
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
