//! The error type of trajectory evaluation: every failure names the file and line (or the
//! option) at fault, so that the command line can print it and exit with status 2.

use std::path::PathBuf;

/// Everything that can go wrong while reading, associating, aligning or scoring trajectories.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A file could not be read (missing, unreadable, a directory).
    #[error("{path}: cannot read")]
    Read {
        /// The file that could not be read.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written (e.g. `--save-errors`).
    #[error("{path}: cannot write")]
    Write {
        /// The file that could not be written.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// One line of a trajectory or times file is malformed.
    #[error("{path}:{line}: {message}")]
    Malformed {
        /// The file holding the bad line.
        path: PathBuf,
        /// The 1-based line number.
        line: usize,
        /// What is wrong with that line.
        message: String,
    },
    /// A file holds no pose (or no stamp) at all.
    #[error("{path}: {what}")]
    Empty {
        /// The empty file.
        path: PathBuf,
        /// What was expected, e.g. "no poses (only comments or blank lines)".
        what: String,
    },
    /// Time stamps go backwards; evo would fall back to a slow linear search, slamopt
    /// refuses unless `--allow-unsorted` is given.
    #[error(
        "{path}:{line}: time stamp {stamp} is earlier than {previous} on the line before \
         (stamps must not decrease; pass --allow-unsorted to associate anyway, as evo does)"
    )]
    NonMonotonic {
        /// The file whose stamps decrease.
        path: PathBuf,
        /// The line of the first decreasing stamp.
        line: usize,
        /// The decreasing stamp.
        stamp: f64,
        /// The stamp on the pose before it.
        previous: f64,
    },
    /// Association found no pair of stamps within the tolerance.
    #[error(
        "found no matching timestamps between {reference} and {estimate} with max. time diff \
         {t_max_diff} (s) and time offset {t_offset} (s); try a larger --t-max-diff or a \
         --t-offset{hint}"
    )]
    NoMatches {
        /// The reference file.
        reference: PathBuf,
        /// The estimate file.
        estimate: PathBuf,
        /// The tolerance used.
        t_max_diff: f64,
        /// The offset used.
        t_offset: f64,
        /// A diagnosis of the stamps (unit mix-up, disjoint ranges), starting with "; ".
        hint: String,
    },
    /// Index-matched trajectories (KITTI without times files) differ in length.
    #[error(
        "{reference} has {reference_poses} poses but {estimate} has {estimate_poses}: KITTI \
         files are matched by line index and must have the same number of poses (or give \
         --ref-times and --est-times to associate by time)"
    )]
    CountMismatch {
        /// The reference file.
        reference: PathBuf,
        /// Its number of poses.
        reference_poses: usize,
        /// The estimate file.
        estimate: PathBuf,
        /// Its number of poses.
        estimate_poses: usize,
    },
    /// Too few poses to estimate an alignment.
    #[error(
        "only {available} pose(s) available for the alignment; Umeyama alignment needs at \
         least 3 non-collinear positions"
    )]
    TooFewPoses {
        /// Number of poses that would have been used.
        available: usize,
    },
    /// The point set is degenerate (all positions identical or collinear).
    #[error(
        "degenerate covariance rank, Umeyama alignment is not possible (the {points} \
         positions used are identical or collinear)"
    )]
    Degenerate {
        /// Number of positions used.
        points: usize,
    },
    /// An option has an invalid value or combination.
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// RPE found no pose pair for the requested delta.
    #[error(
        "delta = {delta} ({unit}) produced an empty index list among {poses} poses - try lower \
         values or a less strict tolerance"
    )]
    NoPairs {
        /// The delta asked for.
        delta: f64,
        /// Its unit.
        unit: String,
        /// Number of synchronised poses.
        poses: usize,
    },
}

impl EvalError {
    /// True when the error is caused by the input (files, options, an output path that cannot
    /// be a file), false when the work itself failed. The command line exits with 2 for bad
    /// input. A write error counts as bad input when the path itself is wrong (a folder, a missing
    /// parent folder, no permission), not when the write failed midway (a full disk).
    pub fn is_bad_input(&self) -> bool {
        match self {
            EvalError::Write { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::NotFound
                    | std::io::ErrorKind::PermissionDenied
                    | std::io::ErrorKind::IsADirectory
                    | std::io::ErrorKind::NotADirectory
                    | std::io::ErrorKind::AlreadyExists
                    | std::io::ErrorKind::ReadOnlyFilesystem
            ),
            _ => true,
        }
    }
}
