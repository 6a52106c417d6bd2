//! The evaluation pipeline of `evo_ape` / `evo_rpe` 1.38.1: synchronise the two trajectories
//! (association by time, or by index for KITTI files without stamps), align the estimate
//! (Umeyama SE(3) / Sim(3) / scale only, or origin alignment), compute the per-pose errors
//! of the chosen relation and their statistics.

use std::path::Path;

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::align::{umeyama_alignment, Similarity};
use super::association::associate;
use super::formats::{path_length, write_with, Pose, Trajectory};
use super::metrics::PoseRelation;
use super::metrics::{
    ape_errors, pairs_by_angle, pairs_by_index, pairs_by_path, rpe_errors, DeltaUnit,
};
use super::stats::Statistics;
use super::EvalError;

/// How the estimate is aligned to the reference before the errors are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Alignment {
    /// No alignment (evo's default).
    None,
    /// SE(3) Umeyama alignment (`-a`).
    Se3,
    /// Sim(3) Umeyama alignment (`-a -s`).
    Sim3,
    /// Umeyama scale only, no rotation or translation (`-s` alone).
    ScaleOnly,
    /// The estimate's first pose is moved onto the reference's first pose (`--align-origin`).
    Origin,
}

impl Alignment {
    /// evo's label of the alignment as it appears in the title, e.g.
    /// "with SE(3) Umeyama alignment".
    pub fn label(self) -> &'static str {
        match self {
            Alignment::None => "not aligned",
            Alignment::Se3 => "with SE(3) Umeyama alignment",
            Alignment::Sim3 => "with Sim(3) Umeyama alignment",
            Alignment::ScaleOnly => "scale corrected",
            Alignment::Origin => "with origin alignment",
        }
    }

    /// Builds the alignment from evo's flags `-a`, `-s` and `--align_origin`.
    pub fn from_flags(
        align: bool,
        correct_scale: bool,
        origin: bool,
    ) -> Result<Alignment, EvalError> {
        match (align, correct_scale, origin) {
            (false, false, false) => Ok(Alignment::None),
            (true, false, false) => Ok(Alignment::Se3),
            (true, true, false) => Ok(Alignment::Sim3),
            (false, true, false) => Ok(Alignment::ScaleOnly),
            (false, false, true) => Ok(Alignment::Origin),
            _ => Err(EvalError::InvalidOption(
                "--align-origin cannot be combined with -a or -s".into(),
            )),
        }
    }

    fn is_umeyama(self) -> bool {
        matches!(
            self,
            Alignment::Se3 | Alignment::Sim3 | Alignment::ScaleOnly
        )
    }
}

/// Options shared by APE and RPE (evo's defaults by [`Default`]).
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// The alignment of the estimate.
    pub alignment: Alignment,
    /// Estimate the Umeyama alignment from the first N synchronised poses only.
    pub n_to_align: Option<usize>,
    /// Association tolerance in seconds (default 0.01).
    pub t_max_diff: f64,
    /// Offset added to the estimate's stamps before association (default 0).
    pub t_offset: f64,
    /// The pose relation (default translation part).
    pub relation: PoseRelation,
    /// Accept decreasing stamps (evo then associates by linear search); refused by default.
    pub allow_unsorted: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            alignment: Alignment::None,
            n_to_align: None,
            t_max_diff: 0.01,
            t_offset: 0.0,
            relation: PoseRelation::TranslationPart,
            allow_unsorted: false,
        }
    }
}

/// RPE-only options (evo's defaults by [`Default`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RpeOptions {
    /// The distance between the two poses of a pair (default 1).
    pub delta: f64,
    /// Unit of `delta` (default frames).
    pub delta_unit: DeltaUnit,
    /// Relative tolerance of the delta in all-pairs mode with metres or angles (default 0.1).
    pub delta_tol: f64,
    /// Use all pairs instead of consecutive ones.
    pub all_pairs: bool,
    /// Choose the pairs on the reference instead of the estimate.
    pub pairs_from_reference: bool,
}

impl Default for RpeOptions {
    fn default() -> Self {
        RpeOptions {
            delta: 1.0,
            delta_unit: DeltaUnit::Frames,
            delta_tol: 0.1,
            all_pairs: false,
            pairs_from_reference: false,
        }
    }
}

/// Two trajectories reduced to their matched poses, pose `i` of one against pose `i` of
/// the other.
#[derive(Debug, Clone, PartialEq)]
pub struct Synchronized {
    /// Matched reference poses.
    pub reference: Vec<Pose>,
    /// Matched estimate poses.
    pub estimate: Vec<Pose>,
    /// The estimate's stamps of the matches (`None` when matched by index).
    pub stamps: Option<Vec<f64>>,
    /// Number of matches (evo's "Found N").
    pub matched: usize,
    /// Largest possible number of matches (evo's "of max. M").
    pub max_matches: usize,
}

/// The result of an APE or RPE evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// evo's title, e.g. "APE w.r.t. translation part (m)\n(with SE(3) Umeyama alignment)".
    pub title: String,
    /// The pose relation.
    pub relation: PoseRelation,
    /// The alignment used.
    pub alignment: Alignment,
    /// Number of matched poses.
    pub matched: usize,
    /// Largest possible number of matches.
    pub max_matches: usize,
    /// Statistics of `errors`.
    pub stats: Statistics,
    /// One error per matched pose (APE) or per pose pair (RPE).
    pub errors: Vec<f64>,
    /// The estimate stamp of each error (the later pose for RPE); `None` when matched by index.
    pub error_stamps: Option<Vec<f64>>,
    /// For RPE the index pairs `(i, j)` into the synchronised poses; empty for APE.
    pub pairs: Vec<(usize, usize)>,
    /// The Umeyama scale (1 for SE(3)); `None` when no Umeyama alignment was made.
    pub scale: Option<f64>,
    /// The 4x4 transform applied to the estimate; `None` when not aligned.
    pub alignment_matrix: Option<Matrix4<f64>>,
    /// Path length of the synchronised reference (metres).
    pub ref_path_length: f64,
    /// Path length of the synchronised estimate after alignment (metres).
    pub est_path_length: f64,
    /// Warnings worth showing (low match ratio, nanosecond stamps), one sentence each.
    pub warnings: Vec<String>,
    /// The RPE options used; `None` for APE.
    pub rpe_options: Option<RpeOptions>,
}

impl Evaluation {
    /// The result as the JSON object of `slamopt eval --json` (and of a run's `"ape"`):
    /// `matched, max_matches, rmse, mean, median, std, min, max, sse, scale` (null when no
    /// Umeyama alignment), `alignment` (label), `alignment_matrix` (4x4 row-major or null),
    /// `relation, title, ref_path_length, est_path_length`; RPE adds `pairs, delta,
    /// delta_unit, all_pairs`.
    pub fn to_json(&self) -> serde_json::Value {
        let stats = &self.stats;
        let matrix = self.alignment_matrix.map(|m| {
            (0..4)
                .map(|row| (0..4).map(|col| m[(row, col)]).collect::<Vec<f64>>())
                .collect::<Vec<_>>()
        });
        let mut value = serde_json::json!({
            "matched": self.matched,
            "max_matches": self.max_matches,
            "rmse": stats.rmse,
            "mean": stats.mean,
            "median": stats.median,
            "std": stats.std,
            "min": stats.min,
            "max": stats.max,
            "sse": stats.sse,
            "scale": self.scale,
            "alignment": self.alignment.label(),
            "alignment_matrix": matrix,
            "relation": self.relation.key(),
            "title": self.title,
            "ref_path_length": self.ref_path_length,
            "est_path_length": self.est_path_length,
        });
        if let (Some(options), Some(object)) = (&self.rpe_options, value.as_object_mut()) {
            object.insert("pairs".into(), self.pairs.len().into());
            object.insert("delta".into(), options.delta.into());
            object.insert("delta_unit".into(), options.delta_unit.label().into());
            object.insert("all_pairs".into(), options.all_pairs.into());
        }
        value
    }

    /// Writes the per-pose error series: one `stamp error` (or `index error` when matched by
    /// index) line per error, after a `#` header.
    pub fn write_errors(&self, path: &Path) -> Result<(), EvalError> {
        write_with(path, |out| {
            match &self.error_stamps {
                Some(stamps) => {
                    writeln!(out, "# timestamp error")?;
                    for (stamp, error) in stamps.iter().zip(&self.errors) {
                        writeln!(out, "{stamp} {error}")?;
                    }
                }
                None => {
                    writeln!(out, "# index error")?;
                    let indices: Vec<usize> = if self.pairs.is_empty() {
                        (0..self.errors.len()).collect()
                    } else {
                        self.pairs.iter().map(|&(_, j)| j).collect()
                    };
                    for (index, error) in indices.iter().zip(&self.errors) {
                        writeln!(out, "{index} {error}")?;
                    }
                }
            }
            Ok(())
        })
    }
}

/// Matches the poses of the two trajectories: by time when both have stamps (evo's
/// association), by index when neither has (KITTI).
pub fn synchronize(
    reference: &Trajectory,
    estimate: &Trajectory,
    options: &EvalOptions,
) -> Result<Synchronized, EvalError> {
    if !(options.t_max_diff >= 0.0 && options.t_max_diff.is_finite()) {
        return Err(EvalError::InvalidOption(format!(
            "--t-max-diff must be a finite number >= 0, got {}",
            options.t_max_diff
        )));
    }
    if !options.t_offset.is_finite() {
        return Err(EvalError::InvalidOption("--t-offset must be finite".into()));
    }
    reference.validate()?;
    estimate.validate()?;
    match (&reference.stamps, &estimate.stamps) {
        (Some(reference_stamps), Some(estimate_stamps)) => {
            if !options.allow_unsorted {
                for trajectory in [reference, estimate] {
                    if let Some((index, stamp, previous)) = trajectory.first_decreasing_stamp() {
                        return Err(EvalError::NonMonotonic {
                            path: trajectory.source.clone(),
                            line: trajectory.lines.get(index).copied().unwrap_or(index + 1),
                            stamp,
                            previous,
                        });
                    }
                }
            }
            let association = associate(
                reference_stamps,
                estimate_stamps,
                options.t_max_diff,
                options.t_offset,
            );
            if association.matched() == 0 {
                return Err(EvalError::NoMatches {
                    reference: reference.source.clone(),
                    estimate: estimate.source.clone(),
                    t_max_diff: options.t_max_diff,
                    t_offset: options.t_offset,
                    hint: stamp_hint(reference_stamps, estimate_stamps),
                });
            }
            Ok(Synchronized {
                reference: association
                    .first_indices
                    .iter()
                    .map(|&i| reference.poses[i])
                    .collect(),
                estimate: association
                    .second_indices
                    .iter()
                    .map(|&i| estimate.poses[i])
                    .collect(),
                stamps: Some(
                    association
                        .second_indices
                        .iter()
                        .map(|&i| estimate_stamps[i])
                        .collect(),
                ),
                matched: association.matched(),
                max_matches: association.max_matches,
            })
        }
        (None, None) => {
            if reference.len() != estimate.len() {
                return Err(EvalError::CountMismatch {
                    reference: reference.source.clone(),
                    reference_poses: reference.len(),
                    estimate: estimate.source.clone(),
                    estimate_poses: estimate.len(),
                });
            }
            Ok(Synchronized {
                reference: reference.poses.clone(),
                estimate: estimate.poses.clone(),
                stamps: None,
                matched: reference.len(),
                max_matches: reference.len(),
            })
        }
        _ => Err(EvalError::InvalidOption(format!(
            "{} and {}: one trajectory has time stamps and the other has none; give both \
             --ref-times and --est-times (KITTI) or neither",
            reference.source.display(),
            estimate.source.display()
        ))),
    }
}

/// Explains why no stamps matched: a unit mix-up (ns vs s, ms vs s) or disjoint ranges.
fn stamp_hint(reference: &[f64], estimate: &[f64]) -> String {
    let (Some(&ref_first), Some(&est_first)) = (reference.first(), estimate.first()) else {
        return String::new();
    };
    let ref_last = reference.last().copied().unwrap_or(ref_first);
    let est_last = estimate.last().copied().unwrap_or(est_first);
    let magnitude = |value: f64| value.abs().max(1e-300).log10();
    let ref_typical = reference[reference.len() / 2];
    let est_typical = estimate[estimate.len() / 2];
    let gap = magnitude(ref_typical) - magnitude(est_typical);
    if ref_typical.abs() > 1.0 && est_typical.abs() > 1.0 && gap.abs() > 2.5 {
        let factor = 10f64.powf((gap.abs() / 3.0).round() * 3.0);
        let unit = |exponent: f64| match exponent.round() as i64 {
            3 => "milliseconds",
            6 => "microseconds",
            9 => "nanoseconds",
            _ => "a different unit",
        };
        let exponent = factor.log10();
        let (larger, smaller) = if gap > 0.0 {
            ("reference", "estimate")
        } else {
            ("estimate", "reference")
        };
        return format!(
            "; likely a unit mix-up: the {larger} stamps (~{:.1e}) are about {factor:.0e} \
             times the {smaller} stamps (~{:.1e}), as if one were in {} and the other in \
             seconds",
            if gap > 0.0 { ref_typical } else { est_typical },
            if gap > 0.0 { est_typical } else { ref_typical },
            unit(exponent)
        );
    }
    if est_first > ref_last || ref_first > est_last {
        return format!(
            "; the stamp ranges do not overlap: reference [{ref_first:.6}, {ref_last:.6}] s, \
             estimate [{est_first:.6}, {est_last:.6}] s (a --t-offset of about {:.6} would \
             line up the starts)",
            ref_first - est_first
        );
    }
    format!(
        "; the ranges overlap (reference [{ref_first:.6}, {ref_last:.6}] s, estimate \
         [{est_first:.6}, {est_last:.6}] s) but no stamp is within the tolerance: different \
         rates or a constant offset"
    )
}

struct AppliedAlignment {
    scale: Option<f64>,
    matrix: Option<Matrix4<f64>>,
}

/// Aligns the synchronised estimate in place, as evo's `PosePath3D.align` / `align_origin`.
fn apply_alignment(
    sync: &mut Synchronized,
    options: &EvalOptions,
) -> Result<AppliedAlignment, EvalError> {
    let alignment = options.alignment;
    if alignment.is_umeyama() {
        let count = match options.n_to_align {
            Some(n) => n.min(sync.estimate.len()),
            None => sync.estimate.len(),
        };
        let x: Vec<Vector3<f64>> = sync.estimate[..count]
            .iter()
            .map(|p| p.translation)
            .collect();
        let y: Vec<Vector3<f64>> = sync.reference[..count]
            .iter()
            .map(|p| p.translation)
            .collect();
        let with_scale = alignment != Alignment::Se3;
        let Similarity {
            rotation,
            translation,
            scale,
        } = umeyama_alignment(&x, &y, with_scale)?;
        let applied = match alignment {
            Alignment::ScaleOnly => Similarity {
                rotation: Matrix3::identity(),
                translation: Vector3::zeros(),
                scale,
            },
            _ => Similarity {
                rotation,
                translation,
                scale,
            },
        };
        for pose in &mut sync.estimate {
            let scaled = pose.translation * applied.scale;
            pose.translation = applied.rotation * scaled + applied.translation;
            pose.rotation = applied.rotation * pose.rotation;
        }
        return Ok(AppliedAlignment {
            scale: Some(scale),
            matrix: Some(applied.to_matrix()),
        });
    }
    if alignment == Alignment::Origin {
        let (Some(estimate_origin), Some(reference_origin)) = (
            sync.estimate.first().copied(),
            sync.reference.first().copied(),
        ) else {
            return Err(EvalError::TooFewPoses { available: 0 });
        };
        let to_reference_origin = reference_origin.compose(&estimate_origin.inverse());
        for pose in &mut sync.estimate {
            *pose = to_reference_origin.compose(pose);
        }
        return Ok(AppliedAlignment {
            scale: None,
            matrix: Some(to_reference_origin.to_matrix()),
        });
    }
    Ok(AppliedAlignment {
        scale: None,
        matrix: None,
    })
}

fn alignment_title(options: &EvalOptions) -> String {
    let mut title = format!("\n({})", options.alignment.label());
    if options.alignment.is_umeyama() {
        if let Some(n) = options.n_to_align {
            title.push_str(&format!(" (aligned poses: {n})"));
        }
    }
    title
}

fn check_n_to_align(options: &EvalOptions) -> Result<(), EvalError> {
    if let Some(n) = options.n_to_align {
        if n < 3 && options.alignment.is_umeyama() {
            return Err(EvalError::TooFewPoses { available: n });
        }
    }
    Ok(())
}

/// Warnings for a successful synchronisation: a low match ratio, and stamps that look like
/// nanoseconds (evo's tolerance and offset are then in nanoseconds too).
fn warnings_for(reference: &Trajectory, estimate: &Trajectory, sync: &Synchronized) -> Vec<String> {
    let mut warnings = Vec::new();
    for trajectory in [reference, estimate] {
        let Some(stamps) = &trajectory.stamps else {
            continue;
        };
        let typical = stamps[stamps.len() / 2].abs();
        if typical > 1e14 {
            warnings.push(format!(
                "{}: stamps around {typical:.3e} look like nanoseconds; --t-max-diff and \
                 --t-offset are in the unit of the stamps",
                trajectory.source.display()
            ));
        }
    }
    if sync.max_matches > 0 && (sync.matched as f64) < 0.5 * sync.max_matches as f64 {
        warnings.push(format!(
            "only {} of max. {} poses were matched ({:.0}%); check --t-max-diff, --t-offset \
             and the stamp units",
            sync.matched,
            sync.max_matches,
            100.0 * sync.matched as f64 / sync.max_matches as f64
        ));
    }
    warnings
}

/// Absolute pose error of `estimate` against `reference`, exactly as `evo_ape`.
pub fn ape(
    reference: &Trajectory,
    estimate: &Trajectory,
    options: &EvalOptions,
) -> Result<Evaluation, EvalError> {
    check_n_to_align(options)?;
    let mut sync = synchronize(reference, estimate, options)?;
    let applied = apply_alignment(&mut sync, options)?;
    let errors = ape_errors(&sync.reference, &sync.estimate, options.relation);
    let stats = Statistics::of(&errors).ok_or(EvalError::TooFewPoses { available: 0 })?;
    let relation = options.relation;
    let title = format!(
        "APE w.r.t. {} ({}){}",
        relation.evo_name(),
        relation.unit(),
        alignment_title(options)
    );
    Ok(Evaluation {
        title,
        relation,
        alignment: options.alignment,
        matched: sync.matched,
        max_matches: sync.max_matches,
        stats,
        error_stamps: sync.stamps.clone(),
        errors,
        pairs: Vec::new(),
        scale: applied.scale,
        alignment_matrix: applied.matrix,
        ref_path_length: path_length(&sync.reference),
        est_path_length: path_length(&sync.estimate),
        warnings: warnings_for(reference, estimate, &sync),
        rpe_options: None,
    })
}

/// Formats a delta like Python's `str()` of evo's value (an int for frames, a float else).
fn delta_text(delta: f64, unit: DeltaUnit) -> String {
    match unit {
        DeltaUnit::Frames => format!("{}", delta as i64),
        _ if delta.fract() == 0.0 && delta.abs() < 1e16 => format!("{delta:.1}"),
        _ => format!("{delta}"),
    }
}

/// Relative pose error of `estimate` against `reference`, exactly as `evo_rpe`.
pub fn rpe(
    reference: &Trajectory,
    estimate: &Trajectory,
    options: &EvalOptions,
    rpe_options: &RpeOptions,
) -> Result<Evaluation, EvalError> {
    let delta = rpe_options.delta;
    if !(delta.is_finite() && delta > 0.0) {
        return Err(EvalError::InvalidOption(format!(
            "--delta must be a positive number, got {delta}"
        )));
    }
    if rpe_options.delta_unit == DeltaUnit::Frames && delta.fract() != 0.0 {
        return Err(EvalError::InvalidOption(format!(
            "--delta must be an integer for --delta-unit f, got {delta}"
        )));
    }
    if !(rpe_options.delta_tol.is_finite() && rpe_options.delta_tol >= 0.0) {
        return Err(EvalError::InvalidOption(format!(
            "--delta-tol must be a number >= 0, got {}",
            rpe_options.delta_tol
        )));
    }
    let angle_bound = match rpe_options.delta_unit {
        DeltaUnit::Degrees => Some(180.0),
        DeltaUnit::Radians => Some(std::f64::consts::PI),
        _ => None,
    };
    if let Some(bound) = angle_bound {
        if delta > bound {
            return Err(EvalError::InvalidOption(format!(
                "--delta must be within [0, {bound}] for --delta-unit {}, got {delta}",
                rpe_options.delta_unit.label()
            )));
        }
    }
    check_n_to_align(options)?;
    let mut sync = synchronize(reference, estimate, options)?;
    let applied = apply_alignment(&mut sync, options)?;
    let pair_source = if rpe_options.pairs_from_reference {
        &sync.reference
    } else {
        &sync.estimate
    };
    let pairs = match rpe_options.delta_unit {
        DeltaUnit::Frames => {
            pairs_by_index(pair_source.len(), delta as usize, rpe_options.all_pairs)
        }
        DeltaUnit::Meters => pairs_by_path(
            pair_source,
            delta,
            delta * rpe_options.delta_tol,
            rpe_options.all_pairs,
        ),
        DeltaUnit::Degrees => pairs_by_angle(
            pair_source,
            delta.to_radians(),
            (delta * rpe_options.delta_tol).to_radians(),
            rpe_options.all_pairs,
        ),
        DeltaUnit::Radians => pairs_by_angle(
            pair_source,
            delta,
            delta * rpe_options.delta_tol,
            rpe_options.all_pairs,
        ),
    };
    if pairs.is_empty() {
        return Err(EvalError::NoPairs {
            delta,
            unit: rpe_options.delta_unit.label().into(),
            poses: sync.estimate.len(),
        });
    }
    let errors = rpe_errors(&sync.reference, &sync.estimate, &pairs, options.relation);
    let stats = Statistics::of(&errors).ok_or(EvalError::NoPairs {
        delta,
        unit: rpe_options.delta_unit.label().into(),
        poses: sync.estimate.len(),
    })?;
    let relation = options.relation;
    let title = format!(
        "RPE w.r.t. {} ({})\nfor delta = {} ({}) using {} pairs{}",
        relation.evo_name(),
        relation.unit(),
        delta_text(delta, rpe_options.delta_unit),
        rpe_options.delta_unit.label(),
        if rpe_options.all_pairs {
            "all"
        } else {
            "consecutive"
        },
        alignment_title(options)
    );
    let error_stamps = sync
        .stamps
        .as_ref()
        .map(|stamps| pairs.iter().map(|&(_, j)| stamps[j]).collect());
    Ok(Evaluation {
        title,
        relation,
        alignment: options.alignment,
        matched: sync.matched,
        max_matches: sync.max_matches,
        stats,
        errors,
        error_stamps,
        pairs,
        scale: applied.scale,
        alignment_matrix: applied.matrix,
        ref_path_length: path_length(&sync.reference),
        est_path_length: path_length(&sync.estimate),
        warnings: warnings_for(reference, estimate, &sync),
        rpe_options: Some(rpe_options.clone()),
    })
}
