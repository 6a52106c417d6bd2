//! `slamopt eval ape|rpe`: trajectory evaluation on the command line.

use clap::Subcommand;

/// Trajectory evaluation subcommands.
#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// Absolute pose error.
    Ape,
    /// Relative pose error.
    Rpe,
}

/// Runs an evaluation subcommand.
pub fn run(cmd: EvalCommand) -> anyhow::Result<()> {
    anyhow::bail!("eval {cmd:?} is being implemented")
}
