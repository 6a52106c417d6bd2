//! The ratatui terminal interface: pure state + update, view, keymap, async effect executor.
//! The only module that depends on ratatui and crossterm.

pub mod compare;
pub mod configure;
pub mod filter;
pub mod history;
pub mod keymap;
pub mod plot;
pub mod runs;
