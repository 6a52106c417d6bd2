//! Range checks of numeric command-line options shared by the subcommands. Each failure is a
//! [`BadInput`] (exit status 2) naming the option and the value, so that an out-of-range
//! number never reaches a library call that would panic, hang or silently misread it.

use std::path::Path;
use std::time::Duration;

use slamopt::problems::TaskConfigs;

use super::BadInput;

/// Most worker threads an option may ask for: far above any machine this runs on, and low
/// enough that a typo (`--threads 100000`) cannot stall the process spawning threads.
pub const MAX_THREADS: usize = slamopt::problems::task::MAX_TASK_THREADS;

/// A worker thread count given as `flag`: within `1..=MAX_THREADS`.
pub fn thread_count(flag: &str, threads: usize) -> Result<usize, BadInput> {
    if threads == 0 {
        return Err(BadInput(format!("{flag} 0: at least 1 thread is needed")));
    }
    if threads > MAX_THREADS {
        return Err(BadInput(format!(
            "{flag} {threads}: at most {MAX_THREADS} threads"
        )));
    }
    Ok(threads)
}

/// The per-task thread counts of a configuration read from `source`: each within
/// `1..=MAX_THREADS` (a configuration asking for 100000 threads would spawn them all).
pub fn task_threads(configs: &TaskConfigs, source: &str) -> Result<(), BadInput> {
    slamopt::experiment::config::check_task_threads(configs, source)
        .map_err(|e| BadInput(e.to_string()))
}

/// A wall-clock budget in seconds given as `flag`: a finite number ≥ 0.
pub fn time_budget(flag: &str, seconds: f64) -> Result<Duration, BadInput> {
    if !seconds.is_finite() || seconds < 0.0 {
        return Err(BadInput(format!(
            "{flag} {seconds}: must be a finite number of seconds ≥ 0"
        )));
    }
    Duration::try_from_secs_f64(seconds).map_err(|err| BadInput(format!("{flag} {seconds}: {err}")))
}

/// The limits every `solve` command takes: `--threads`, `--function-tolerance` and
/// `--max-time`, each checked (the tolerance and the budget as given, or `None`).
pub fn solve_limits(
    threads: usize,
    function_tolerance: Option<f64>,
    max_time: Option<f64>,
) -> Result<(Option<f64>, Option<Duration>), BadInput> {
    thread_count("--threads", threads)?;
    let function_tolerance = function_tolerance
        .map(|ftol| tolerance("--function-tolerance", ftol))
        .transpose()?;
    let max_time = max_time
        .map(|seconds| time_budget("--max-time", seconds))
        .transpose()?;
    Ok((function_tolerance, max_time))
}

/// A tolerance given as `flag`: a finite number ≥ 0.
pub fn tolerance(flag: &str, value: f64) -> Result<f64, BadInput> {
    if !value.is_finite() || value < 0.0 {
        return Err(BadInput(format!(
            "{flag} {value}: must be a finite number ≥ 0"
        )));
    }
    Ok(value)
}

/// An output file given as `flag`, checked before any work is done: not an existing folder,
/// and its parent folder exists.
pub fn output_file(flag: &str, path: &Path) -> Result<(), BadInput> {
    if path.is_dir() {
        return Err(BadInput(format!(
            "{flag} {}: is a folder, expected a file name",
            path.display()
        )));
    }
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() && !parent.is_dir() => {
            Err(BadInput(format!(
                "{flag} {}: the folder {} does not exist",
                path.display(),
                parent.display()
            )))
        }
        _ => Ok(()),
    }
}

/// An output folder given as `flag`: a folder, created (with its parents) when absent.
pub fn output_folder(flag: &str, path: &Path) -> Result<(), BadInput> {
    if path.exists() && !path.is_dir() {
        return Err(BadInput(format!(
            "{flag} {}: exists and is not a folder",
            path.display()
        )));
    }
    std::fs::create_dir_all(path)
        .map_err(|err| BadInput(format!("{flag} {}: cannot create: {err}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_values_name_the_flag() {
        assert_eq!(thread_count("--threads", 4).ok(), Some(4));
        for bad in [0, MAX_THREADS + 1, usize::MAX] {
            let err = thread_count("--threads", bad).expect_err("out of range");
            assert!(err.0.starts_with("--threads "), "{}", err.0);
        }
        assert_eq!(
            time_budget("--max-time", 1.5).ok(),
            Some(Duration::from_millis(1500))
        );
        assert_eq!(time_budget("--max-time", 0.0).ok(), Some(Duration::ZERO));
        for bad in [f64::NAN, f64::INFINITY, -1.0, 1e300] {
            let err = time_budget("--max-time", bad).expect_err("out of range");
            assert!(err.0.starts_with("--max-time "), "{}", err.0);
        }
        let here = Path::new(env!("CARGO_MANIFEST_DIR"));
        assert!(output_file("--out", &here.join("new.txt")).is_ok());
        assert!(output_file("--out", Path::new("relative.txt")).is_ok());
        assert!(output_file("--out", here).is_err());
        assert!(output_file("--out", &here.join("no/such/folder/x.txt")).is_err());
        assert!(output_folder("--out", here).is_ok());
        assert!(output_folder("--out", Path::new("/proc/no-such-folder")).is_err());
        assert!(output_folder("--out", &here.join("Cargo.toml")).is_err());
        assert_eq!(tolerance("--function-tolerance", 1e-6).ok(), Some(1e-6));
        for bad in [f64::NAN, f64::NEG_INFINITY, -1e-9] {
            let err = tolerance("--function-tolerance", bad).expect_err("out of range");
            assert!(err.0.starts_with("--function-tolerance "), "{}", err.0);
        }
    }
}
