//! `slamopt eval ape|rpe`: trajectory evaluation on the command line, with evo's flags
//! (also accepted in evo's underscore spelling, e.g. `--t_max_diff`). Prints an evo-like
//! table, or with `--json` exactly one JSON object on stdout; warnings go to stderr.
//!
//! `slamopt eval loops`: a run's loop diagnoses (`loops.json`) judged by the dataset's ground
//! truth (see [`slamopt::experiment::loop_report`]).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use slamopt::eval::{
    self, Alignment, DeltaUnit, EvalError, EvalOptions, Evaluation, PoseRelation, RpeOptions,
    Trajectory, TrajectoryFormat,
};

/// Trajectory evaluation subcommands.
#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// Absolute pose error (as evo_ape).
    Ape(CommonArgs),
    /// Relative pose error (as evo_rpe).
    Rpe(RpeArgs),
    /// Place recognition of a run against the ground truth: each keyframe's best loop
    /// candidate (from the run folder's loops.json) judged a true revisit or not.
    Loops(LoopsArgs),
}

/// Arguments of `eval loops`.
#[derive(Debug, Args)]
pub struct LoopsArgs {
    /// A run folder (its `loops.json`) or a `loops.json` file.
    pub run: PathBuf,
    /// The dataset folder whose ground truth judges the candidates.
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// A true revisit is at most this far (m) between the two camera centres.
    #[arg(long, default_value_t = 0.3)]
    pub max_distance: f64,
    /// ... and at most this angle (degrees) between the two orientations.
    #[arg(long, default_value_t = 30.0)]
    pub max_angle: f64,
    /// Largest stamp difference (s) between a keyframe and its ground-truth pose.
    #[arg(long, alias = "t_max_diff", default_value_t = 0.02)]
    pub t_max_diff: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// File formats of `REF EST`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum FormatArg {
    /// Both files TUM (`t tx ty tz qx qy qz qw`).
    Tum,
    /// Reference EuRoC ground-truth csv (ns), estimate TUM.
    Euroc,
    /// Both files KITTI (12 numbers a line), matched by index unless times files are given.
    Kitti,
}

/// Pose relations (`-r`).
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RelationArg {
    /// Translation part (m).
    #[value(name = "trans_part")]
    TransPart,
    /// Rotation part ‖R − I‖_F (unit-less).
    #[value(name = "rot_part")]
    RotPart,
    /// Full transformation ‖T − I‖_F (unit-less).
    #[value(name = "full")]
    Full,
    /// Rotation angle in degrees.
    #[value(name = "angle_deg")]
    AngleDeg,
    /// Rotation angle in radians.
    #[value(name = "angle_rad")]
    AngleRad,
}

impl RelationArg {
    fn relation(self) -> PoseRelation {
        match self {
            RelationArg::TransPart => PoseRelation::TranslationPart,
            RelationArg::RotPart => PoseRelation::RotationPart,
            RelationArg::Full => PoseRelation::FullTransformation,
            RelationArg::AngleDeg => PoseRelation::AngleDeg,
            RelationArg::AngleRad => PoseRelation::AngleRad,
        }
    }
}

/// Units of `--delta`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum DeltaUnitArg {
    /// Frames.
    F,
    /// Metres of travelled path.
    M,
    /// Degrees of rotation.
    D,
    /// Radians of rotation.
    R,
}

/// Flags shared by `ape` and `rpe`.
#[derive(Debug, Args)]
pub struct CommonArgs {
    /// Format of the files: tum, euroc (reference csv, estimate TUM) or kitti.
    #[arg(value_enum)]
    format: FormatArg,
    /// Reference (ground-truth) trajectory file.
    reference: PathBuf,
    /// Estimated trajectory file.
    estimate: PathBuf,
    /// Align with Umeyama's method, SE(3) (Sim(3) together with -s).
    #[arg(short = 'a', long = "align")]
    align: bool,
    /// Correct the scale with Umeyama's method (alone: scale only).
    #[arg(short = 's', long = "correct-scale", alias = "correct_scale")]
    correct_scale: bool,
    /// Estimate the alignment from the first N synchronised poses only.
    #[arg(long = "n-to-align", alias = "n_to_align", value_name = "N")]
    n_to_align: Option<usize>,
    /// Maximum time difference (s) for associating stamps.
    #[arg(
        long = "t-max-diff",
        alias = "t_max_diff",
        default_value_t = 0.01,
        value_name = "S"
    )]
    t_max_diff: f64,
    /// Time offset (s) added to the estimate's stamps.
    #[arg(
        long = "t-offset",
        alias = "t_offset",
        default_value_t = 0.0,
        value_name = "S",
        allow_negative_numbers = true
    )]
    t_offset: f64,
    /// Pose relation.
    #[arg(
        short = 'r',
        long = "pose-relation",
        alias = "pose_relation",
        value_enum,
        default_value = "trans_part"
    )]
    pose_relation: RelationArg,
    /// Align the first pose of the estimate to the first pose of the reference.
    #[arg(long = "align-origin", alias = "align_origin")]
    align_origin: bool,
    /// Stamps (s) of the KITTI reference, one per line (e.g. times.txt).
    #[arg(long = "ref-times", value_name = "FILE")]
    ref_times: Option<PathBuf>,
    /// Stamps (s) of the KITTI estimate, one per line.
    #[arg(long = "est-times", value_name = "FILE")]
    est_times: Option<PathBuf>,
    /// Accept decreasing stamps (associated by linear search, as evo does).
    #[arg(long = "allow-unsorted")]
    allow_unsorted: bool,
    /// Write the per-pose error series (`stamp error` lines) to FILE.
    #[arg(long = "save-errors", value_name = "FILE")]
    save_errors: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    json: bool,
}

/// Flags of `rpe`.
#[derive(Debug, Args)]
pub struct RpeArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Distance between the poses of a pair.
    #[arg(short = 'd', long, default_value_t = 1.0)]
    delta: f64,
    /// Unit of --delta: f (frames), m (metres of path), d (degrees) or r (radians).
    #[arg(
        short = 'u',
        long = "delta-unit",
        alias = "delta_unit",
        value_enum,
        default_value = "f"
    )]
    delta_unit: DeltaUnitArg,
    /// Relative delta tolerance for --all-pairs with metres or angles.
    #[arg(
        short = 't',
        long = "delta-tol",
        alias = "delta_tol",
        default_value_t = 0.1
    )]
    delta_tol: f64,
    /// Use all pairs instead of consecutive pairs.
    #[arg(long = "all-pairs", alias = "all_pairs")]
    all_pairs: bool,
    /// Choose the pose pairs on the reference instead of the estimate.
    #[arg(long = "pairs-from-reference", alias = "pairs_from_reference")]
    pairs_from_reference: bool,
}

/// Runs an evaluation subcommand.
pub fn run(cmd: EvalCommand) -> anyhow::Result<()> {
    match cmd {
        EvalCommand::Loops(args) => loops(&args),
        EvalCommand::Ape(args) => {
            let (reference, estimate, options) = prepare(&args)?;
            let result = eval::ape(&reference, &estimate, &options)?;
            report(&args, &result)
        }
        EvalCommand::Rpe(args) => {
            let (reference, estimate, options) = prepare(&args.common)?;
            let rpe_options = RpeOptions {
                delta: args.delta,
                delta_unit: match args.delta_unit {
                    DeltaUnitArg::F => DeltaUnit::Frames,
                    DeltaUnitArg::M => DeltaUnit::Meters,
                    DeltaUnitArg::D => DeltaUnit::Degrees,
                    DeltaUnitArg::R => DeltaUnit::Radians,
                },
                delta_tol: args.delta_tol,
                all_pairs: args.all_pairs,
                pairs_from_reference: args.pairs_from_reference,
            };
            let result = eval::rpe(&reference, &estimate, &options, &rpe_options)?;
            report(&args.common, &result)
        }
    }
}

fn prepare(args: &CommonArgs) -> Result<(Trajectory, Trajectory, EvalOptions), EvalError> {
    let alignment = Alignment::from_flags(args.align, args.correct_scale, args.align_origin)?;
    let (reference_format, estimate_format) = match args.format {
        FormatArg::Tum => (TrajectoryFormat::Tum, TrajectoryFormat::Tum),
        FormatArg::Euroc => (TrajectoryFormat::EurocCsv, TrajectoryFormat::Tum),
        FormatArg::Kitti => (TrajectoryFormat::Kitti, TrajectoryFormat::Kitti),
    };
    let is_kitti = matches!(args.format, FormatArg::Kitti);
    if !is_kitti && (args.ref_times.is_some() || args.est_times.is_some()) {
        return Err(EvalError::InvalidOption(
            "--ref-times and --est-times are for kitti files only".into(),
        ));
    }
    if is_kitti && args.ref_times.is_some() != args.est_times.is_some() {
        return Err(EvalError::InvalidOption(
            "give both --ref-times and --est-times, or neither (then poses are matched by index)"
                .into(),
        ));
    }
    let mut reference = eval::read_trajectory(&args.reference, reference_format)?;
    let mut estimate = eval::read_trajectory(&args.estimate, estimate_format)?;
    if let (Some(ref_times), Some(est_times)) = (&args.ref_times, &args.est_times) {
        for (trajectory, times) in [(&mut reference, ref_times), (&mut estimate, est_times)] {
            if !args.allow_unsorted {
                refuse_decreasing_times(times)?;
            }
            trajectory.set_stamps_from_times_file(times)?;
        }
    }
    let options = EvalOptions {
        alignment,
        n_to_align: args.n_to_align,
        t_max_diff: args.t_max_diff,
        t_offset: args.t_offset,
        relation: args.pose_relation.relation(),
        allow_unsorted: args.allow_unsorted,
    };
    Ok((reference, estimate, options))
}

/// Names the times file (and its line) whose stamps decrease: once the stamps are moved onto
/// the trajectory, the evaluator could only name the pose file.
fn refuse_decreasing_times(times: &Path) -> Result<(), EvalError> {
    let (stamps, lines) = eval::read_times_file(times)?;
    if let Some(index) = stamps.windows(2).position(|pair| pair[1] < pair[0]) {
        return Err(EvalError::NonMonotonic {
            path: times.to_path_buf(),
            line: lines.get(index + 1).copied().unwrap_or(index + 2),
            stamp: stamps[index + 1],
            previous: stamps[index],
        });
    }
    Ok(())
}

fn report(args: &CommonArgs, result: &Evaluation) -> anyhow::Result<()> {
    for warning in &result.warnings {
        eprintln!("warning: {warning}");
    }
    if let Some(path) = &args.save_errors {
        result
            .write_errors(path)
            .with_context(|| format!("saving the error series to {}", path.display()))?;
    }
    if args.json {
        println!("{}", result.to_json());
    } else {
        print!("{}", table_of(args, result));
    }
    Ok(())
}

fn table_of(args: &CommonArgs, result: &Evaluation) -> String {
    let mut text = String::new();
    if matches!(args.format, FormatArg::Kitti) && args.ref_times.is_none() {
        text.push_str(&format!(
            "Matched {} poses by index (KITTI)\n",
            result.matched
        ));
    } else {
        text.push_str(&format!(
            "Found {} of max. {} possible matching timestamps between\n\t{}\nand:\t{}\n\
             ..with max. time diff.: {} (s) and time offset: {} (s).\n",
            result.matched,
            result.max_matches,
            display(&args.reference),
            display(&args.estimate),
            args.t_max_diff,
            args.t_offset
        ));
    }
    if let Some(scale) = result.scale {
        text.push_str(&format!("Scale correction: {scale}\n"));
    }
    if let Some(matrix) = result.alignment_matrix {
        text.push_str("Alignment transformation:\n");
        for row in 0..4 {
            let cells: Vec<String> = (0..4)
                .map(|col| format!("{:>12.8}", matrix[(row, col)]))
                .collect();
            text.push_str(&format!("  {}\n", cells.join(" ")));
        }
    }
    if let Some(options) = &result.rpe_options {
        text.push_str(&format!(
            "Compared {} relative pose pairs, delta = {} ({}).\n",
            result.pairs.len(),
            options.delta,
            options.delta_unit.label()
        ));
    }
    text.push_str(&format!(
        "Path length: reference {:.3} m, estimate {:.3} m\n\n{}\n\n",
        result.ref_path_length, result.est_path_length, result.title
    ));
    for (name, value) in result.stats.named() {
        text.push_str(&format!("{name:>10}\t{value:.6}\n"));
    }
    text
}

fn display(path: &Path) -> String {
    path.display().to_string()
}

/// `eval loops`: the best candidate of every queried keyframe against the ground truth, and
/// the closed loops.
fn loops(args: &LoopsArgs) -> anyhow::Result<()> {
    use slamopt::experiment::loop_report::{
        closed_loop_truths, ground_truth_check, read_loop_file, summarize, LOOP_FILE,
    };

    for (name, value) in [
        ("--max-distance", args.max_distance),
        ("--max-angle", args.max_angle),
        ("--t-max-diff", args.t_max_diff),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(
                super::BadInput(format!("{name} must be a number ≥ 0, got {value}")).into(),
            );
        }
    }
    let dir = if args.run.is_dir() {
        args.run.clone()
    } else {
        args.run
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."))
    };
    if !args.run.is_dir() && args.run.file_name().is_some_and(|n| n != LOOP_FILE) {
        return Err(super::BadInput(format!(
            "{}: expected a run folder or its {LOOP_FILE}",
            args.run.display()
        ))
        .into());
    }
    let events = read_loop_file(&dir)
        .map_err(|e| super::BadInput(e.to_string()))?
        .ok_or_else(|| {
            super::BadInput(format!(
                "{}: no {LOOP_FILE} (a run with loop closing writes one)",
                dir.display()
            ))
        })?;
    let sequence = slamopt::dataset::open_sequence(&args.dataset, None)?;
    let poses = sequence.ground_truth_camera_poses()?.ok_or_else(|| {
        super::BadInput(format!(
            "{}: the dataset has no ground truth",
            args.dataset.display()
        ))
    })?;
    let rows = ground_truth_check(
        &events,
        &poses,
        args.t_max_diff,
        args.max_distance,
        args.max_angle,
    );
    let true_revisits = rows.iter().filter(|r| r.true_revisit).count();
    let closed = closed_loop_truths(
        &events,
        &poses,
        args.t_max_diff,
        args.max_distance,
        args.max_angle,
    );
    let loops_closed = summarize(&events).closed.len();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "keyframes": events.len(),
                "judged": rows.len(),
                "true_revisits": true_revisits,
                "precision": (!rows.is_empty()).then(|| true_revisits as f64 / rows.len() as f64),
                "max_distance": args.max_distance,
                "max_angle_deg": args.max_angle,
                "candidates": rows,
                "loops_closed": loops_closed,
                "closed": closed,
            })
        );
        return Ok(());
    }
    println!(
        "{:>5} {:>5} {:>7} {:>7} {:>8} {:>7}  {:<5} stage",
        "kf", "best", "score", "min", "dist m", "angle°", "true"
    );
    for event in &events {
        let Some(row) = rows.iter().find(|r| r.keyframe == event.keyframe) else {
            continue;
        };
        let min = event
            .diagnosis
            .as_ref()
            .and_then(|d| d.min_score)
            .unwrap_or(0.0);
        println!(
            "{:>5} {:>5} {:>7.4} {:>7.4} {:>8.3} {:>7.1}  {:<5} {}",
            row.keyframe,
            row.candidate,
            row.score,
            min,
            row.distance,
            row.angle_deg,
            if row.true_revisit { "yes" } else { "no" },
            row.stage.name()
        );
    }
    for truth in &closed {
        println!(
            "loop at keyframe {} (frame {}) with keyframe {}: {:.3} m, {:.1}°, {}",
            truth.keyframe,
            truth.frame_index,
            truth.loop_keyframe,
            truth.distance,
            truth.angle_deg,
            if truth.true_revisit {
                "a true revisit"
            } else {
                "not a true revisit"
            }
        );
    }
    println!(
        "{} keyframes, {} with a best candidate judged by the ground truth, {} true revisits \
         (≤ {} m, ≤ {}°); {} loop(s) closed, {} at a true revisit",
        events.len(),
        rows.len(),
        true_revisits,
        args.max_distance,
        args.max_angle,
        loops_closed,
        closed.iter().filter(|t| t.true_revisit).count()
    );
    Ok(())
}
