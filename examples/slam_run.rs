//! Runs the SLAM system over a dataset sequence and prints JSON statistics: frames tracked and
//! lost, tracking-time median / p90 / mean / max (ms, wall clock; `tracking_cpu_ms`: the tracking
//! thread's CPU time), local-mapping time, keyframes, map
//! points, task calls per task and, with `--groundtruth`, the APE (evo's `-a`, or `-as` with
//! `--sim3`). The benchmark `bench/slam_tracking_time.sh` calls it. Usage:
//!
//! ```text
//! cargo run --release --example slam_run -- DATASET [--sensor rgbd|stereo|monocular]
//!     [--layout tum|euroc] [--mode deterministic|concurrent] [--frames N] [--seed S]
//!     [--groundtruth FILE] [--sim3] [--trajectory OUT.txt] [--frame-poses OUT.txt]
//!     [--keyframes OUT.txt] [--settings SETTINGS.yaml]
//! ```
//!
//! `--trajectory` writes the final trajectory (TUM), `--keyframes` the keyframe trajectory,
//! `--frame-poses` the poses as tracked at each frame (before later keyframe corrections).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context};
use slamopt::dataset::{self, DatasetKind, Sensor};
use slamopt::eval::{self, Alignment, EvalOptions, TrajectoryFormat};
use slamopt::slam::system::{
    eval_trajectory, load_default_vocabulary, run_sequence, ExecutionMode, SystemConfig,
};
use slamopt::slam::tracking::TrackingState;
use slamopt::solver::CancelToken;

/// The `q`-quantile of `values` with linear interpolation (numpy's default).
fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let position = q * (sorted.len() - 1) as f64;
    let low = position.floor() as usize;
    let high = position.ceil() as usize;
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

struct Args {
    dataset: PathBuf,
    sensor: Option<Sensor>,
    layout: Option<DatasetKind>,
    mode: ExecutionMode,
    frames: Option<usize>,
    seed: u64,
    groundtruth: Option<PathBuf>,
    sim3: bool,
    trajectory: Option<PathBuf>,
    frame_poses: Option<PathBuf>,
    keyframes: Option<PathBuf>,
    settings: Option<PathBuf>,
}

fn parse_args() -> anyhow::Result<Args> {
    let mut raw = std::env::args().skip(1);
    let mut args = Args {
        dataset: PathBuf::new(),
        sensor: None,
        layout: None,
        mode: ExecutionMode::Deterministic,
        frames: None,
        seed: 0,
        groundtruth: None,
        sim3: false,
        trajectory: None,
        frame_poses: None,
        keyframes: None,
        settings: None,
    };
    let mut dataset = None;
    while let Some(arg) = raw.next() {
        let mut value = |name: &str| raw.next().with_context(|| format!("{name} needs a value"));
        match arg.as_str() {
            "--sensor" => {
                args.sensor = Some(match value("--sensor")?.as_str() {
                    "rgbd" => Sensor::RgbD,
                    "stereo" => Sensor::Stereo,
                    "monocular" | "mono" => Sensor::Monocular,
                    other => bail!("unknown sensor `{other}` (rgbd, stereo, monocular)"),
                })
            }
            "--layout" => {
                args.layout = Some(match value("--layout")?.as_str() {
                    "tum" => DatasetKind::TumRgbd,
                    "euroc" => DatasetKind::Euroc,
                    other => bail!("unknown layout `{other}` (tum, euroc)"),
                })
            }
            "--mode" => {
                args.mode = match value("--mode")?.as_str() {
                    "deterministic" => ExecutionMode::Deterministic,
                    "concurrent" => ExecutionMode::Concurrent,
                    other => bail!("unknown mode `{other}` (deterministic, concurrent)"),
                }
            }
            "--frames" => args.frames = Some(value("--frames")?.parse().context("--frames")?),
            "--seed" => args.seed = value("--seed")?.parse().context("--seed")?,
            "--groundtruth" => args.groundtruth = Some(value("--groundtruth")?.into()),
            "--sim3" => args.sim3 = true,
            "--trajectory" => args.trajectory = Some(value("--trajectory")?.into()),
            "--settings" => args.settings = Some(value("--settings")?.into()),
            "--keyframes" => args.keyframes = Some(value("--keyframes")?.into()),
            "--frame-poses" => args.frame_poses = Some(value("--frame-poses")?.into()),
            other if other.starts_with("--") => bail!("unknown option `{other}`"),
            other => dataset = Some(PathBuf::from(other)),
        }
    }
    args.dataset = dataset.context("usage: slam_run DATASET [options]")?;
    Ok(args)
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    let mut sequence =
        dataset::open_sequence_as(&args.dataset, args.layout, args.settings.as_deref())?;
    if let Some(frames) = args.frames {
        sequence.frames.truncate(frames);
    }
    let sensor = args.sensor.unwrap_or_else(|| sequence.default_sensor());
    let config = SystemConfig {
        mode: args.mode,
        seed: args.seed,
        ..SystemConfig::new(sensor)
    };
    let vocabulary = Arc::new(load_default_vocabulary()?);
    let settings = sequence.settings_for(sensor);
    let outputs = run_sequence(
        &sequence,
        &settings,
        vocabulary,
        &config,
        &mut |_| {},
        &CancelToken::new(),
    )?;
    let tracking_ms: Vec<f64> = outputs.frames.iter().map(|f| f.tracking_ms).collect();
    let tracked = outputs
        .frames
        .iter()
        .filter(|f| f.state == TrackingState::Ok)
        .count();
    let first_tracked = outputs
        .frames
        .iter()
        .find(|f| f.state == TrackingState::Ok)
        .map(|f| f.index);
    let mut calls: BTreeMap<&str, usize> = BTreeMap::new();
    for call in &outputs.task_calls {
        *calls.entry(call.report.task.key()).or_default() += 1;
    }
    let ape = match &args.groundtruth {
        Some(path) => {
            let reference = eval::read_trajectory(path, TrajectoryFormat::Tum)?;
            let estimate = eval_trajectory("slam", &outputs.trajectory);
            let options = EvalOptions {
                alignment: if args.sim3 {
                    Alignment::Sim3
                } else {
                    Alignment::Se3
                },
                ..EvalOptions::default()
            };
            // An empty or unmatched trajectory is a result of the run, not an error.
            Some(match eval::ape(&reference, &estimate, &options) {
                Ok(evaluation) => evaluation.to_json(),
                Err(error) => serde_json::json!({ "error": error.to_string() }),
            })
        }
        None => None,
    };
    if let Some(path) = &args.trajectory {
        std::fs::write(path, outputs.trajectory_tum())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.keyframes {
        std::fs::write(path, outputs.keyframe_trajectory_tum())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.frame_poses {
        let mut text = String::new();
        for frame in &outputs.frames {
            if let Some(p) = frame.pose_twc {
                text.push_str(&format!(
                    "{:.6} {} {} {} {} {} {} {}\n",
                    frame.timestamp, p[0], p[1], p[2], p[3], p[4], p[5], p[6]
                ));
            }
        }
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let tracked_points: Vec<f64> = outputs
        .frames
        .iter()
        .map(|f| f.tracked_points as f64)
        .collect();
    let mean = tracking_ms.iter().sum::<f64>() / tracking_ms.len().max(1) as f64;
    let report = serde_json::json!({
        "dataset": args.dataset.display().to_string(),
        "sensor": sensor.to_string(),
        "mode": args.mode,
        "frames": outputs.frames.len(),
        "tracked": tracked,
        "first_tracked_frame": first_tracked,
        "lost_events": outputs.lost_events,
        "failures": outputs.failures,
        "trajectory_poses": outputs.trajectory.len(),
        "keyframes": outputs.map.keyframes,
        "map_points": outputs.map.map_points,
        "tracking_ms": {
            "median": quantile(&tracking_ms, 0.5),
            "p90": quantile(&tracking_ms, 0.9),
            "mean": mean,
            "max": tracking_ms.iter().copied().fold(f64::NAN, f64::max),
        },
        "tracked_points": {
            "median": quantile(&tracked_points, 0.5),
            "p10": quantile(&tracked_points, 0.1),
        },
        "tracking_cpu_ms": {
            "median": quantile(&outputs.tracking_cpu_ms, 0.5),
            "p90": quantile(&outputs.tracking_cpu_ms, 0.9),
            "mean": outputs.tracking_cpu_ms.iter().sum::<f64>()
                / outputs.tracking_cpu_ms.len().max(1) as f64,
        },
        "mapping_ms_total": outputs.mapping_ms_total,
        "task_calls": calls,
        "ape": ape,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
