//! Writes the capture of a synthetic local bundle adjustment of realistic size (default: 20
//! local + 6 fixed keyframes, 3000 points, ≈ 20000 observations, 30 % stereo, 2 % planted
//! outliers), solved once with ORB-SLAM2's configuration (LM, g2o schedule), for
//! `slamopt replay --all-methods` to time every method on (see `bench/local_ba_methods.sh`).
//!
//! Usage: `cargo run --release --example local_ba_bench -- OUT.json [--local N] [--fixed N]
//! [--points N] [--probability P] [--seed S]`

use std::process::ExitCode;

use slamopt::problems::ba_synth::{SynthBa, SynthBaSpec};
use slamopt::problems::ba_types::LocalBaInput;
use slamopt::problems::capture::Capture;
use slamopt::problems::local_ba::LocalBaTask;
use slamopt::problems::{TaskControl, TaskSolverConfig};

fn parse_args() -> Result<(String, SynthBaSpec), String> {
    let mut args = std::env::args().skip(1);
    let out = args
        .next()
        .ok_or("usage: local_ba_bench OUT.json [--local N] [--fixed N] [--points N] [--probability P] [--seed S]")?;
    let mut local = 20usize;
    let mut spec = SynthBaSpec {
        fixed_keyframes: 6,
        points: 3000,
        observation_probability: 0.36,
        stereo_fraction: 0.3,
        pixel_noise: 1.0,
        outlier_fraction: 0.02,
        keyframe_spacing: 0.25,
        seed: 2026,
        ..SynthBaSpec::default()
    };
    while let Some(flag) = args.next() {
        let value = args.next().ok_or(format!("{flag} needs a value"))?;
        let bad = |e: &dyn std::fmt::Display| format!("{flag} {value}: {e}");
        match flag.as_str() {
            "--local" => local = value.parse().map_err(|e| bad(&e))?,
            "--fixed" => spec.fixed_keyframes = value.parse().map_err(|e| bad(&e))?,
            "--points" => spec.points = value.parse().map_err(|e| bad(&e))?,
            "--probability" => spec.observation_probability = value.parse().map_err(|e| bad(&e))?,
            "--seed" => spec.seed = value.parse().map_err(|e| bad(&e))?,
            _ => return Err(format!("unknown option {flag}")),
        }
    }
    spec.keyframes = spec.fixed_keyframes + local;
    Ok((out, spec))
}

fn main() -> ExitCode {
    let (out, spec) = match parse_args() {
        Ok(parsed) => parsed,
        Err(message) => {
            eprintln!("error: {message}");
            return ExitCode::from(2);
        }
    };
    let synth = SynthBa::generate(&spec);
    let input = LocalBaInput {
        scene: synth.start,
        fix_first_keyframe: false,
    };
    let stereo = input
        .scene
        .observations
        .iter()
        .filter(|o| o.u_right.is_some())
        .count();
    let result = Capture::solve_and_record::<LocalBaTask>(
        &input,
        &TaskSolverConfig::default(),
        &TaskControl::default(),
    )
    .and_then(|(_, report, capture)| capture.write(&out).map(|()| report));
    match result {
        Ok(report) => {
            println!(
                "{out}: {} keyframes ({} fixed), {} points, {} observations ({stereo} stereo, {} planted outliers); captured lm/g2o: cost {:.6e} -> {:.6e} in {:.1} ms",
                input.scene.keyframes.len(),
                input.scene.fixed_keyframes.len(),
                input.scene.points.len(),
                input.scene.observations.len(),
                synth.planted_outliers.iter().filter(|&&o| o).count(),
                report.initial_cost,
                report.final_cost,
                report.wall_time_s * 1e3
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}
