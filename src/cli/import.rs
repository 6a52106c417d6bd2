//! `slamopt import-trajectory FILE --dataset DIR`: an external system's trajectory becomes a run
//! (status `done`, provenance, the trajectory rows) with APE and RPE (delta 1 frame) against
//! the dataset's ground truth, computed exactly as evo.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use slamopt::dataset::{open_sequence, GroundTruthFrame};
use slamopt::eval::{self, Alignment, EvalOptions, RpeOptions, TrajectoryFormat};
use slamopt::experiment::{provenance, report::run_json};
use slamopt::store::{
    EvaluationRecord, Metric, NewRun, RunKind, RunStatus, TrajectoryKind, TrajectoryRecord, TumRow,
};

use super::history::DbArg;
use super::BadInput;

/// Trajectory file formats accepted by `import-trajectory`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ImportFormat {
    /// TUM (`t tx ty tz qx qy qz qw`).
    Tum,
}

/// Alignment of the estimate before APE/RPE.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AlignArg {
    /// SE(3) Umeyama (evo `-a`).
    Se3,
    /// Sim(3) Umeyama (evo `-a -s`), for monocular estimates.
    Sim3,
    /// None.
    None,
}

/// `import-trajectory`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The trajectory file.
    file: PathBuf,
    /// The dataset folder whose ground truth the trajectory is evaluated against.
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// File format.
    #[arg(long, value_enum, default_value = "tum")]
    format: ImportFormat,
    /// Run name (default: the file name).
    #[arg(long)]
    name: Option<String>,
    /// Alignment for APE and RPE.
    #[arg(long, value_enum, default_value = "se3")]
    align: AlignArg,
    /// Maximum time difference (s) for associating stamps.
    #[arg(long = "t-max-diff", default_value_t = 0.01, value_name = "S")]
    t_max_diff: f64,
    #[command(flatten)]
    db: DbArg,
    /// Print the run JSON.
    #[arg(long)]
    json: bool,
}

/// The TUM rows of `path` as written (lines of 8 numbers; `#` comments and blank lines
/// skipped), so an export reproduces the file's numbers exactly. `None` when the file does not
/// have that simple shape (the caller then uses the parsed poses).
fn raw_tum_rows(path: &Path) -> Option<Vec<TumRow>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut rows = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let numbers: Vec<f64> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .map(str::parse)
            .collect::<Result<_, _>>()
            .ok()?;
        let [stamp, x, y, z, qx, qy, qz, qw] = numbers.as_slice() else {
            return None;
        };
        rows.push(TumRow {
            stamp: *stamp,
            translation: [*x, *y, *z],
            quaternion_xyzw: [*qx, *qy, *qz, *qw],
        });
    }
    Some(rows)
}

/// Runs `import-trajectory`.
pub fn run(args: ImportArgs) -> anyhow::Result<()> {
    let ImportFormat::Tum = args.format;
    let estimate = eval::read_trajectory(&args.file, TrajectoryFormat::Tum)?;
    let sequence = open_sequence(&args.dataset, None)?;
    let ground_truth = sequence.ground_truth.as_ref().ok_or_else(|| {
        BadInput(format!(
            "--dataset {}: no ground truth found in the folder",
            args.dataset.display()
        ))
    })?;
    if ground_truth.frame == GroundTruthFrame::Body {
        eprintln!(
            "warning: {} describes the IMU body, not the camera; APE compares it as is",
            ground_truth.path.display()
        );
    }
    let reference = ground_truth.read()?;
    let options = EvalOptions {
        alignment: match args.align {
            AlignArg::Se3 => Alignment::Se3,
            AlignArg::Sim3 => Alignment::Sim3,
            AlignArg::None => Alignment::None,
        },
        t_max_diff: args.t_max_diff,
        ..EvalOptions::default()
    };
    let ape = eval::ape(&reference, &estimate, &options)?;
    let rpe = eval::rpe(&reference, &estimate, &options, &RpeOptions::default())?;
    for warning in ape.warnings.iter() {
        eprintln!("warning: {warning}");
    }

    let rows = raw_tum_rows(&args.file)
        .filter(|rows| rows.len() == estimate.len())
        .unwrap_or_else(|| {
            let stamps = estimate.stamps.clone().unwrap_or_default();
            estimate
                .poses
                .iter()
                .zip(stamps)
                .map(|(pose, stamp)| {
                    let [w, x, y, z] = pose.quaternion_wxyz();
                    let t = pose.translation;
                    TumRow {
                        stamp,
                        translation: [t.x, t.y, t.z],
                        quaternion_xyzw: [x, y, z, w],
                    }
                })
                .collect()
        });
    let file_path = std::fs::canonicalize(&args.file)
        .unwrap_or_else(|_| args.file.clone())
        .display()
        .to_string();
    let name = args.name.clone().unwrap_or_else(|| {
        args.file
            .file_name()
            .map_or_else(|| file_path.clone(), |n| n.to_string_lossy().into_owned())
    });
    let reference_path = Some(ground_truth.path.display().to_string());

    let mut store = args.db.open_or_create()?;
    let run_id = store.insert_run(&NewRun {
        name,
        kind: RunKind::Import,
        status: RunStatus::Done,
        experiment_id: None,
        config_id: None,
        out_dir: None,
        provenance: provenance::collect(Some(&args.dataset), None, None, None),
    })?;
    store.insert_trajectory(
        run_id,
        &TrajectoryRecord {
            kind: TrajectoryKind::Camera,
            file_path: Some(file_path),
            rows,
        },
    )?;
    for (metric, evaluation) in [(Metric::Ape, &ape), (Metric::Rpe, &rpe)] {
        store.insert_evaluation(
            run_id,
            &EvaluationRecord::from_evaluation(
                metric,
                evaluation,
                options.t_max_diff,
                options.t_offset,
                reference_path.clone(),
            ),
        )?;
    }
    let run = store.get_run(run_id)?;
    if args.json {
        println!("{}", run_json(&store, &run)?);
    } else {
        println!(
            "imported run {run_id}: APE rmse {:.6} m ({} matched, {}), RPE rmse {:.6} m",
            ape.stats.rmse,
            ape.matched,
            ape.alignment.label(),
            rpe.stats.rmse
        );
    }
    Ok(())
}
