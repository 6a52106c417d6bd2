//! The SQLite experiment history: migrations, queries, export and import. The only module that
//! depends on rusqlite.
//!
//! Not yet implemented: filled by the experiments issue.
