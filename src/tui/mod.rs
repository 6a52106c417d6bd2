//! The ratatui terminal interface: pure state + update, view, keymap, async effect executor.
//! The only module that depends on ratatui and crossterm.
//!
//! Not yet implemented: filled by the terminal-UI issue.
