//! `slamopt compare A B [--json]`: two groups of runs (each a run id, a configuration hash or a
//! tag) compared on tracking time, per-task time and APE: mean ± std, 95 % bootstrap CI of the
//! difference B − A, Wilcoxon signed-rank p on the pairs, and a plain verdict.

use std::collections::BTreeMap;

use clap::Args;
use serde_json::json;
use slamopt::experiment::report::compared_quantities;
use slamopt::experiment::stats::{compare_samples, format_p, SampleComparison};
use slamopt::store::{RunFilter, RunRecord, Store};

use super::history::{print_table, DbArg};
use super::BadInput;

/// `compare`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Group A: a run id, a configuration hash, or a tag.
    a: String,
    /// Group B: a run id, a configuration hash, or a tag.
    b: String,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    db: DbArg,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The runs a selector names: a run id, else a configuration hash, else a tag. Runs are
/// ordered by dataset, then id, so that the i-th runs of two groups pair up.
fn select(store: &Store, selector: &str) -> anyhow::Result<(String, Vec<RunRecord>)> {
    let selector = selector.trim();
    if let Ok(id) = selector.parse::<i64>() {
        return Ok((format!("run {id}"), vec![store.get_run(id)?]));
    }
    let mut runs = store.list_runs(&RunFilter {
        config_hash: Some(selector.to_string()),
        ..RunFilter::default()
    })?;
    let mut label = format!("config {selector}");
    if runs.is_empty() {
        runs = store.list_runs(&RunFilter {
            tag: Some(selector.to_string()),
            ..RunFilter::default()
        })?;
        label = format!("tag '{selector}'");
    }
    if runs.is_empty() {
        return Err(BadInput(format!("no run, config hash or tag '{selector}'")).into());
    }
    runs.sort_by(|x, y| {
        (x.provenance.dataset_path.as_deref(), x.id)
            .cmp(&(y.provenance.dataset_path.as_deref(), y.id))
    });
    Ok((label, runs))
}

/// The compared quantities of one run: name → value.
fn quantities(store: &Store, run: &RunRecord) -> anyhow::Result<BTreeMap<String, f64>> {
    Ok(compared_quantities(store, run)?)
}

/// Runs `compare`.
pub fn run(args: CompareArgs) -> anyhow::Result<()> {
    let store = args.db.open_existing()?;
    let (label_a, runs_a) = select(&store, &args.a)?;
    let (label_b, runs_b) = select(&store, &args.b)?;
    let values_a: Vec<BTreeMap<String, f64>> = runs_a
        .iter()
        .map(|r| quantities(&store, r))
        .collect::<Result<_, _>>()?;
    let values_b: Vec<BTreeMap<String, f64>> = runs_b
        .iter()
        .map(|r| quantities(&store, r))
        .collect::<Result<_, _>>()?;
    let names: Vec<String> = values_a
        .iter()
        .chain(&values_b)
        .flat_map(|m| m.keys().cloned())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .filter(|name| {
            values_a
                .iter()
                .chain(&values_b)
                .all(|m| m.contains_key(name))
        })
        .collect();
    if names.is_empty() {
        return Err(BadInput(format!(
            "{label_a} and {label_b} have no measured quantity in common (APE, tracking time, task time)"
        ))
        .into());
    }
    let mut results: BTreeMap<String, SampleComparison> = BTreeMap::new();
    for name in &names {
        let a: Vec<f64> = values_a
            .iter()
            .filter_map(|m| m.get(name).copied())
            .collect();
        let b: Vec<f64> = values_b
            .iter()
            .filter_map(|m| m.get(name).copied())
            .collect();
        results.insert(name.clone(), compare_samples(&a, &b, args.seed)?);
    }
    if args.json {
        let ids = |runs: &[RunRecord]| runs.iter().map(|r| r.id).collect::<Vec<_>>();
        println!(
            "{}",
            json!({
                "a": {"selector": args.a, "label": label_a, "runs": ids(&runs_a)},
                "b": {"selector": args.b, "label": label_b, "runs": ids(&runs_b)},
                "alpha": slamopt::experiment::stats::ALPHA,
                "quantities": results,
            })
        );
        return Ok(());
    }
    println!(
        "A = {label_a} ({} runs), B = {label_b} ({} runs)",
        runs_a.len(),
        runs_b.len()
    );
    let header: Vec<String> = [
        "quantity",
        "A mean ± std",
        "B mean ± std",
        "B − A",
        "95% CI of B − A",
        "Wilcoxon p",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rows: Vec<Vec<String>> = results
        .iter()
        .map(|(name, r)| {
            vec![
                name.clone(),
                format!("{:.6} ± {:.6}", r.a.mean, r.a.std),
                format!("{:.6} ± {:.6}", r.b.mean, r.b.std),
                format!("{:+.6}", r.difference),
                format!("[{:+.6}, {:+.6}]", r.ci.low, r.ci.high),
                r.wilcoxon
                    .map_or_else(|| "n/a (unpaired)".into(), |w| format_p(w.p_value)),
            ]
        })
        .collect();
    print_table(&header, &rows);
    println!();
    for (name, r) in &results {
        println!("{name}: {}", r.verdict);
    }
    Ok(())
}
