//! The `slamopt` binary: parses the command line and hands each subcommand to the library.
//! No logic lives here; see `src/cli/` for the per-command glue.

mod cli;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::dispatch(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(cli::exit_status(&err))
        }
    }
}
