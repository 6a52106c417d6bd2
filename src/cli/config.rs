//! `slamopt config check FILE` (validate an experiment configuration, print its canonical JSON
//! and hash) and `slamopt config expand` (the configurations a sweep grid expands to).

use std::path::PathBuf;

use clap::{Args, Subcommand};
use serde_json::json;
use slamopt::experiment::{expand_sweep, parse_grid, parse_permute_tasks, ExperimentConfig};

/// Configuration subcommands.
#[derive(Debug, Subcommand)]
pub enum ConfigCommand {
    /// Validate a configuration file (slamopt JSON or ComparisonFramework data.json).
    Check(CheckArgs),
    /// Expand a sweep grid over a base configuration and list the configurations.
    Expand(ExpandArgs),
}

/// `config check`.
#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The configuration file.
    file: PathBuf,
    /// Print `{"hash", "canonical", "config"}` as JSON.
    #[arg(long)]
    json: bool,
}

/// `config expand`.
#[derive(Debug, Args)]
pub struct ExpandArgs {
    /// Base configuration file (default: the default configuration).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Grid, e.g. 'local_ba.method=lm,dl;pose.method=lm,gn'.
    #[arg(long)]
    grid: Option<String>,
    /// Every method × schedule for these tasks (comma list or `all`).
    #[arg(long = "permute-methods", value_name = "TASKS")]
    permute_methods: Option<String>,
    /// Print a JSON object `{"configs": [...]}`.
    #[arg(long)]
    json: bool,
}

/// Runs a configuration subcommand.
pub fn run(cmd: ConfigCommand) -> anyhow::Result<()> {
    match cmd {
        ConfigCommand::Check(args) => {
            let config = ExperimentConfig::from_file(&args.file)?;
            config.check_dataset(&args.file.display().to_string())?;
            super::checks::task_threads(&config.tasks, &args.file.display().to_string())?;
            let canonical = config.canonical();
            if args.json {
                let canonical_value: serde_json::Value = serde_json::from_str(&canonical.json)?;
                println!(
                    "{}",
                    json!({"hash": canonical.hash, "canonical": canonical_value, "config": config})
                );
            } else {
                println!("{}: valid; hash {}", args.file.display(), canonical.hash);
                println!("{}", config.method_summary());
            }
            Ok(())
        }
        ConfigCommand::Expand(args) => {
            let base = match &args.config {
                Some(path) => ExperimentConfig::from_file(path)?,
                None => ExperimentConfig::default(),
            };
            let axes = args.grid.as_deref().map(parse_grid).transpose()?;
            let tasks = args
                .permute_methods
                .as_deref()
                .map(parse_permute_tasks)
                .transpose()?
                .unwrap_or_default();
            let configs = expand_sweep(&base, axes.as_deref(), &tasks)?;
            if args.json {
                let list: Vec<serde_json::Value> = configs
                    .iter()
                    .map(|c| json!({"hash": c.canonical().hash, "config": c}))
                    .collect();
                println!("{}", json!({ "configs": list }));
            } else {
                for (index, config) in configs.iter().enumerate() {
                    println!(
                        "{index:>4}  {}  {}",
                        config.canonical().hash,
                        config.method_summary()
                    );
                }
            }
            Ok(())
        }
    }
}
