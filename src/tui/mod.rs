//! The ratatui terminal interface: pure state + update, view, keymap, async effect executor.
//! The only module that depends on ratatui and crossterm.
//!
//! [`run`] opens the UI on a database: [`app`] holds the plain-data state and the pure
//! `update`, [`view`] draws it, [`executor`] is the tokio loop that feeds it keys and effect
//! results. Tabs: [`configure`], [`runs`], and the History / Compare tabs of `history`.

pub mod app;
pub mod compare;
pub mod configure;
pub mod executor;
pub mod filter;
pub mod history;
pub mod keymap;
pub mod plot;
pub mod runs;
pub mod view;

use std::path::PathBuf;

/// How the UI starts.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TuiOptions {
    /// The experiment database (created when absent).
    pub db_path: PathBuf,
}

/// Why the UI could not run.
#[derive(Debug, thiserror::Error)]
pub enum TuiError {
    /// The terminal refused raw mode, the alternate screen or a draw.
    #[error("terminal: {0}")]
    Terminal(#[source] std::io::Error),
    /// The async runtime could not start.
    #[error("async runtime: {0}")]
    Runtime(#[source] std::io::Error),
}

/// Opens the terminal UI on `options.db_path` and runs it until the user quits. The terminal
/// is restored on exit and on panic; runs started from the UI keep going after it quits.
pub fn run(options: TuiOptions) -> Result<(), TuiError> {
    executor::run_app(options)
}
