//! Experiments: configuration (JSON, also the published `data.json` shape), the runner (one child
//! process per run with progress events), per-run metrics, sweeps and statistics.
//!
//! Not yet implemented: filled by the experiments issue.
