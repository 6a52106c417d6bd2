//! Trajectory evaluation exactly as evo 1.38.1: trajectory formats ([`formats`]), time
//! association ([`association`]), Umeyama alignment ([`align`]), APE and RPE pose errors
//! ([`metrics`]), statistics ([`stats`]) and the `evo_ape` / `evo_rpe` pipeline
//! ([`evaluate`]).
//!
//! Depends on nothing but nalgebra. Every failure is an [`EvalError`] that names the file
//! and line (or the option) at fault; no input makes this module panic.
//!
//! ```no_run
//! use slamopt::eval::{ape, read_trajectory, Alignment, EvalOptions, TrajectoryFormat};
//! # fn main() -> Result<(), slamopt::eval::EvalError> {
//! let reference = read_trajectory("gt.txt".as_ref(), TrajectoryFormat::Tum)?;
//! let estimate = read_trajectory("est.txt".as_ref(), TrajectoryFormat::Tum)?;
//! let options = EvalOptions { alignment: Alignment::Se3, ..EvalOptions::default() };
//! let result = ape(&reference, &estimate, &options)?;
//! println!("{} of max. {}: rmse {}", result.matched, result.max_matches, result.stats.rmse);
//! # Ok(()) }
//! ```

pub mod align;
pub mod association;
mod error;
pub mod evaluate;
pub mod formats;
pub mod metrics;
pub mod stats;

pub use align::{umeyama_alignment, Similarity};
pub use association::{associate, matching_time_indices, Association};
pub use error::EvalError;
pub use evaluate::{
    ape, rpe, synchronize, Alignment, EvalOptions, Evaluation, RpeOptions, Synchronized,
};
pub use formats::{read_times_file, read_trajectory, Pose, Trajectory, TrajectoryFormat};
pub use metrics::{DeltaUnit, PoseRelation};
pub use stats::Statistics;
