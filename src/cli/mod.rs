//! Command-line definitions (clap) and dispatch to the library. Each subcommand has its own
//! file; they only translate arguments and print results.
//!
//! Exit status: 0 success, 1 failure of the work, 2 bad input (see [`BadInput`]).

mod bench;
mod checks;
mod compare;
mod config;
mod dataset;
mod eval;
mod history;
mod import;
mod replay;
mod run;
mod solve;
mod solve_bal;
mod sweep;
mod sweep_member;
mod vocab;

use clap::{Parser, Subcommand};

/// slamopt: which nonlinear optimization method, per optimization task of a visual SLAM system,
/// is fastest and most accurate on a dataset?
#[derive(Debug, Parser)]
#[command(name = "slamopt", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Database the terminal UI opens when no subcommand is given (default: $SLAMOPT_DB, else
    /// db/slamopt.sqlite in a checkout, else the user data folder).
    #[arg(long, value_name = "PATH")]
    db: Option<std::path::PathBuf>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Evaluate a trajectory against a reference (APE / RPE, exactly as evo 1.38.1).
    #[command(subcommand)]
    Eval(eval::EvalCommand),
    /// Datasets: render a synthetic sequence (`synth`).
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Solve a problem file (`g2o` pose graphs) and report per-iteration progress.
    #[command(subcommand)]
    Solve(solve::SolveCommand),
    /// Re-solve a captured task call, with other methods or all of them; export BA captures to BAL.
    Replay(replay::ReplayArgs),
    /// Run the SLAM system on a dataset (default: the embedded synthetic desk sequence).
    Run(run::RunArgs),
    /// Run a grid of configurations × datasets × repeats with N concurrent workers.
    Sweep(sweep::SweepArgs),
    /// Internal (Slurm array task): run one member of a Slurm sweep into its own shard.
    SweepMember(sweep_member::SweepMemberArgs),
    /// Import an external TUM trajectory as a run, with APE/RPE against the dataset's ground truth.
    ImportTrajectory(import::ImportArgs),
    /// List the runs of the history (table, --csv, --json; filters).
    History(history::HistoryArgs),
    /// Show one run.
    Show(history::ShowArgs),
    /// Export runs (csv, json, tum trajectory, evo_res-like table).
    Export(history::ExportArgs),
    /// Tag a run.
    Tag(history::TagArgs),
    /// Attach a note to a run.
    Note(history::NoteArgs),
    /// Delete a run and everything attached to it.
    Delete(history::DeleteArgs),
    /// Experiment configurations: validate (`check`), expand a sweep grid (`expand`).
    #[command(subcommand)]
    Config(config::ConfigCommand),
    /// Compare two runs or groups of runs (ids, config hashes or tags) with statistics.
    Compare(compare::CompareArgs),
    /// Bag-of-words vocabulary: `train` on dataset images, `info` about a file.
    #[command(subcommand)]
    Vocab(vocab::VocabCommand),
    /// Benchmarks: time ORB feature extraction per frame (`orb`).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// Marks an error as caused by bad input (a malformed file, a bad field): exit status 2.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// Runs the parsed command.
pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    let Some(command) = cli.command else {
        // No subcommand: the terminal UI on the default database.
        let db_path = cli.db.unwrap_or_else(slamopt::store::default_db_path);
        return Ok(slamopt::tui::run(slamopt::tui::TuiOptions { db_path })?);
    };
    match command {
        Command::Eval(cmd) => eval::run(cmd),
        Command::Dataset(cmd) => dataset::run(cmd),
        Command::Solve(cmd) => solve::run(cmd),
        Command::Replay(args) => replay::run(&args),
        Command::Run(args) => run::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::SweepMember(args) => sweep_member::run(&args),
        Command::ImportTrajectory(args) => import::run(args),
        Command::History(args) => history::history(args),
        Command::Show(args) => history::show(args),
        Command::Export(args) => history::export(args),
        Command::Tag(args) => history::tag(args),
        Command::Note(args) => history::note(args),
        Command::Delete(args) => history::delete(args),
        Command::Compare(args) => compare::run(args),
        Command::Config(cmd) => config::run(cmd),
        Command::Vocab(cmd) => vocab::run(cmd),
        Command::Bench(cmd) => bench::run(cmd),
    }
}

/// Exit status for an error: 2 when any cause in the chain is bad input, else 1.
pub fn exit_status(err: &anyhow::Error) -> u8 {
    use slamopt::dataset::{synth::SynthError, DatasetError};
    use slamopt::eval::EvalError;
    use slamopt::experiment::runner::RunnerError;
    use slamopt::experiment::shard::ShardError;
    use slamopt::experiment::slurm::SlurmError;
    use slamopt::experiment::worker::WorkerSetupError;
    use slamopt::experiment::ConfigFileError;
    use slamopt::features::vocabulary::VocabularyError;
    use slamopt::problems::{bal::BalError, capture::CaptureError, posegraph::PoseGraphError};
    use slamopt::store::StoreError;

    // Each library error type that can describe bad input is listed here.
    let bad_input = err.chain().any(|cause| {
        cause.is::<BadInput>()
            || is_bad::<EvalError>(cause, EvalError::is_bad_input)
            || is_bad::<PoseGraphError>(cause, PoseGraphError::is_bad_input)
            || is_bad::<BalError>(cause, BalError::is_bad_input)
            || is_bad::<CaptureError>(cause, CaptureError::is_bad_input)
            || is_bad::<DatasetError>(cause, DatasetError::is_bad_input)
            || is_bad::<SynthError>(cause, SynthError::is_bad_input)
            || is_bad::<StoreError>(cause, StoreError::is_bad_input)
            || is_bad::<ConfigFileError>(cause, ConfigFileError::is_bad_input)
            || is_bad::<RunnerError>(cause, RunnerError::is_bad_input)
            || is_bad::<WorkerSetupError>(cause, WorkerSetupError::is_bad_input)
            || is_bad::<VocabularyError>(cause, VocabularyError::is_bad_input)
            || is_bad::<SlurmError>(cause, SlurmError::is_bad_input)
            || is_bad::<ShardError>(cause, ShardError::is_bad_input)
            || cause.is::<slamopt::features::ImageError>()
    });
    if bad_input {
        2
    } else {
        1
    }
}

/// Whether `cause` is an `E` that `bad_input` classifies as bad input.
fn is_bad<E: std::error::Error + 'static>(
    cause: &(dyn std::error::Error + 'static),
    bad_input: fn(&E) -> bool,
) -> bool {
    cause.downcast_ref::<E>().is_some_and(bad_input)
}
