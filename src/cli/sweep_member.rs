//! `slamopt sweep-member`: what one Slurm array task runs. Finds the sweep folder beside the
//! database (which it never opens: many writers on a network file system would corrupt it),
//! runs member `--index` as attempt `--attempt` into its own shard with the SLAM system, and
//! records where it ran (`SLURM_JOB_ID`, `SLURM_ARRAY_JOB_ID`, `SLURM_ARRAY_TASK_ID`,
//! `SLURMD_NODENAME`). SIGINT/SIGTERM (scancel, a time limit) store what the run has as
//! `cancelled`. Exit status 1 when the member failed (so Slurm's accounting shows it too).

use std::path::PathBuf;

use clap::Args;
use slamopt::experiment::shard::{placement_from_env, run_member, SweepFolder};
use slamopt::experiment::slam_engine::SystemEngine;
use slamopt::solver::CancelToken;
use slamopt::store::RunStatus;

use super::history::DbArg;

/// `sweep-member`.
#[derive(Debug, Args)]
pub struct SweepMemberArgs {
    /// The sweep.
    #[arg(long, value_name = "ID")]
    sweep: i64,
    /// The member's position in the expansion.
    #[arg(long, value_name = "I")]
    index: usize,
    /// The attempt (1 for the first submission).
    #[arg(long, default_value_t = 1)]
    attempt: usize,
    /// The sweep folder (the array scripts pass it; default: `<db stem>.sweeps/ID` beside
    /// the database).
    #[arg(long, value_name = "DIR")]
    folder: Option<PathBuf>,
    #[command(flatten)]
    db: DbArg,
}

/// Runs `sweep-member`.
pub fn run(args: &SweepMemberArgs) -> anyhow::Result<()> {
    let folder = match &args.folder {
        Some(root) => SweepFolder { root: root.clone() },
        None => SweepFolder::beside_db(&args.db.path(), args.sweep),
    };
    if !folder.root.is_dir() {
        return Err(super::BadInput(format!(
            "--sweep {}: no sweep folder {} (check the sweep id, or pass --folder)",
            args.sweep,
            folder.root.display()
        ))
        .into());
    }
    let cancel = CancelToken::new();
    {
        let cancel = cancel.clone();
        if ctrlc::set_handler(move || cancel.cancel()).is_err() {
            eprintln!("warning: cannot install the SIGINT/SIGTERM handler");
        }
    }
    let placement = placement_from_env();
    eprintln!(
        "sweep {} member {} attempt {} on {} (job {})",
        args.sweep,
        args.index,
        args.attempt,
        placement.node.as_deref().unwrap_or("?"),
        placement.job_id.as_deref().unwrap_or("-")
    );
    let result = run_member(
        &folder,
        args.index,
        args.attempt,
        &placement,
        &SystemEngine,
        &cancel,
    )?;
    eprintln!(
        "member {} {}{}",
        args.index,
        result.status,
        result
            .error
            .as_deref()
            .map_or_else(String::new, |e| format!(": {e}"))
    );
    if result.status == RunStatus::Failed {
        return Err(anyhow::anyhow!("member {} failed", args.index));
    }
    Ok(())
}
