//! Helpers shared by the integration tests: where the shared real data lives.

#![allow(dead_code)] // each test binary uses a subset

use std::path::PathBuf;

pub mod ba;
pub mod loop_graph;
pub mod sim3;
pub mod slam;

/// The shared data folder: `$SLAMOPT_DATA`, else `../shared/data` beside the checkout.
pub fn data_root() -> PathBuf {
    std::env::var_os("SLAMOPT_DATA").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
        PathBuf::from,
    )
}

/// `data_root()/relative` when that file or folder exists; otherwise prints why the calling
/// test skips and returns `None`.
pub fn shared_data(relative: &str) -> Option<PathBuf> {
    let path = data_root().join(relative);
    if path.exists() {
        Some(path)
    } else {
        eprintln!(
            "skipping: {} not found (set SLAMOPT_DATA to the shared data folder)",
            path.display()
        );
        None
    }
}
