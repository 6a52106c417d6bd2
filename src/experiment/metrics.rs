//! Per-run metrics: the summary of per-frame tracking times (mean, median, p90, max), the CPU
//! time and peak memory of a process read from `/proc` (no `unsafe`), and the per-task
//! aggregation of [`TaskReport`]s (calls, time, iterations, costs, terminations, inliers).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use crate::problems::{TaskKind, TaskReport};
use crate::store::{FrameTiming, RunMetrics};

use super::stats::quantile_sorted;

/// Clock ticks per second of `/proc/<pid>/stat` times (`USER_HZ`, 100 on every Linux ABI).
pub const USER_HZ: f64 = 100.0;

/// Summary of per-frame times in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TimingSummary {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 90th percentile (linear interpolation, numpy's default).
    pub p90: f64,
    /// Maximum.
    pub max: f64,
}

impl TimingSummary {
    /// Of `values_ms`; `None` when empty.
    pub fn of(values_ms: &[f64]) -> Option<TimingSummary> {
        if values_ms.is_empty() {
            return None;
        }
        let mut sorted = values_ms.to_vec();
        sorted.sort_by(f64::total_cmp);
        Some(TimingSummary {
            mean: sorted.iter().sum::<f64>() / sorted.len() as f64,
            median: quantile_sorted(&sorted, 0.5)?,
            p90: quantile_sorted(&sorted, 0.9)?,
            max: *sorted.last()?,
        })
    }
}

/// Errors reading process statistics.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// A `/proc` file cannot be read (the process is gone, or not Linux).
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A `/proc` file has an unexpected shape.
    #[error("{path}: {reason}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What was expected.
        reason: String,
    },
}

/// CPU time and peak memory of a process.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ProcessUsage {
    /// User CPU time (s).
    pub cpu_user_s: f64,
    /// System CPU time (s).
    pub cpu_sys_s: f64,
    /// Peak resident set size (MiB; `VmHWM`).
    pub peak_rss_mb: f64,
}

/// `(utime, stime)` in clock ticks from the text of `/proc/<pid>/stat` (fields 14 and 15; the
/// command name in parentheses may contain spaces, so fields are counted after the last `)`).
pub fn parse_proc_stat(text: &str) -> Option<(u64, u64)> {
    let after_name = &text[text.rfind(')')? + 1..];
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    // after_name starts at field 3 (state): utime is field 14 → index 11.
    let utime = fields.get(11)?.parse().ok()?;
    let stime = fields.get(12)?.parse().ok()?;
    Some((utime, stime))
}

/// `VmHWM` in kB from the text of `/proc/<pid>/status`.
pub fn parse_vm_hwm_kb(text: &str) -> Option<u64> {
    text.lines()
        .find_map(|line| line.strip_prefix("VmHWM:"))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|kb| kb.parse().ok())
}

/// CPU user/system time and peak RSS of process `pid` (`None`: this process), from
/// `/proc/<pid>/stat` and `/proc/<pid>/status`. A finished child's figures are gone from
/// `/proc` once it is reaped: read them before, or let the child report its own.
pub fn process_usage(pid: Option<u32>) -> Result<ProcessUsage, MetricsError> {
    let base = match pid {
        Some(pid) => PathBuf::from(format!("/proc/{pid}")),
        None => PathBuf::from("/proc/self"),
    };
    let read = |name: &str| {
        let path = base.join(name);
        std::fs::read_to_string(&path).map_err(|source| MetricsError::Read { path, source })
    };
    let stat = read("stat")?;
    let (utime, stime) = parse_proc_stat(&stat).ok_or_else(|| MetricsError::Parse {
        path: base.join("stat"),
        reason: "expected utime and stime in fields 14 and 15".into(),
    })?;
    let status = read("status")?;
    let hwm_kb = parse_vm_hwm_kb(&status).ok_or_else(|| MetricsError::Parse {
        path: base.join("status"),
        reason: "no VmHWM line".into(),
    })?;
    Ok(ProcessUsage {
        cpu_user_s: utime as f64 / USER_HZ,
        cpu_sys_s: stime as f64 / USER_HZ,
        peak_rss_mb: hwm_kb as f64 / 1024.0,
    })
}

/// The calls of one task in a run, aggregated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskAggregate {
    /// Number of calls.
    pub calls: usize,
    /// Total wall time (ms).
    pub total_ms: f64,
    /// Mean wall time per call (ms).
    pub mean_ms: f64,
    /// Total CPU time of the calling thread (ms).
    pub cpu_ms: f64,
    /// Iterations over all calls.
    pub iterations: usize,
    /// Sum of the initial costs.
    pub initial_cost_sum: f64,
    /// Sum of the final costs.
    pub final_cost_sum: f64,
    /// Mean of `final_cost / initial_cost` over calls with a positive initial cost.
    pub mean_cost_ratio: Option<f64>,
    /// Count per last-round termination name (`none` when no round ran).
    pub terminations: BTreeMap<String, usize>,
    /// Count per call outcome.
    pub outcomes: BTreeMap<String, usize>,
    /// Inlier edges at the end, summed over calls.
    pub inliers: usize,
    /// Outlier edges at the end, summed over calls.
    pub outliers: usize,
    /// The backend/method/schedule of the calls (of the first call; calls of one run agree).
    pub backend: String,
    /// Method.
    pub method: String,
    /// Schedule.
    pub schedule: String,
}

fn serde_name<T: Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(name)) => name,
        _ => String::from("?"),
    }
}

/// Aggregates reports per task (tasks without calls are absent).
pub fn aggregate_tasks(reports: &[TaskReport]) -> BTreeMap<TaskKind, TaskAggregate> {
    let mut out: BTreeMap<TaskKind, TaskAggregate> = BTreeMap::new();
    let mut ratios: BTreeMap<TaskKind, Vec<f64>> = BTreeMap::new();
    for report in reports {
        let entry = out.entry(report.task).or_insert_with(|| TaskAggregate {
            calls: 0,
            total_ms: 0.0,
            mean_ms: 0.0,
            cpu_ms: 0.0,
            iterations: 0,
            initial_cost_sum: 0.0,
            final_cost_sum: 0.0,
            mean_cost_ratio: None,
            terminations: BTreeMap::new(),
            outcomes: BTreeMap::new(),
            inliers: 0,
            outliers: 0,
            backend: report.backend.name().to_string(),
            method: report.method.name().to_string(),
            schedule: report.schedule.name().to_string(),
        });
        entry.calls += 1;
        entry.total_ms += report.wall_time_s * 1e3;
        entry.cpu_ms += report.cpu_time_s * 1e3;
        entry.iterations += report.iterations;
        entry.initial_cost_sum += report.initial_cost;
        entry.final_cost_sum += report.final_cost;
        let termination = report
            .termination
            .map_or_else(|| "none".to_string(), |t| t.name().to_string());
        *entry.terminations.entry(termination).or_default() += 1;
        *entry
            .outcomes
            .entry(serde_name(&report.outcome))
            .or_default() += 1;
        entry.inliers += report.inliers;
        entry.outliers += report.outliers;
        if report.initial_cost > 0.0 && report.final_cost.is_finite() {
            ratios
                .entry(report.task)
                .or_default()
                .push(report.final_cost / report.initial_cost);
        }
    }
    for (task, aggregate) in out.iter_mut() {
        aggregate.mean_ms = aggregate.total_ms / aggregate.calls as f64;
        aggregate.mean_cost_ratio = ratios
            .get(task)
            .filter(|r| !r.is_empty())
            .map(|r| r.iter().sum::<f64>() / r.len() as f64);
    }
    out
}

/// The frame part of a run's metrics: frames, tracked/lost counts and the tracking-time summary.
pub fn frame_metrics(timings: &[FrameTiming]) -> RunMetrics {
    let times: Vec<f64> = timings.iter().map(|t| t.tracking_ms).collect();
    let summary = TimingSummary::of(&times);
    let tracked = timings.iter().filter(|t| t.tracked).count();
    RunMetrics {
        frames: Some(timings.len()),
        tracked_frames: Some(tracked),
        lost_frames: Some(timings.len() - tracked),
        tracking_ms_mean: summary.map(|s| s.mean),
        tracking_ms_median: summary.map(|s| s.median),
        tracking_ms_p90: summary.map(|s| s.p90),
        tracking_ms_max: summary.map(|s| s.max),
        ..RunMetrics::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problems::{Backend, TaskOutcome};
    use crate::solver::{LinearSolverKind, Method, Schedule, Termination};

    #[test]
    fn timing_summary_matches_numpy() {
        // numpy: np.mean/np.median/np.percentile(x, 90)/np.max of x = [5, 1, 4, 2, 3, 10]
        //   -> 4.166666666666667 3.5 7.5 10
        let summary = TimingSummary::of(&[5.0, 1.0, 4.0, 2.0, 3.0, 10.0]).expect("non-empty");
        assert!((summary.mean - 4.166_666_666_666_667).abs() < 1e-12);
        assert_eq!(summary.median, 3.5);
        assert!((summary.p90 - 7.5).abs() < 1e-12);
        assert_eq!(summary.max, 10.0);
        assert!(TimingSummary::of(&[]).is_none());
    }

    #[test]
    fn proc_stat_parsing_handles_names_with_spaces_and_parens() {
        let text = "1234 (my (odd) prog) S 1 1234 1234 0 -1 4194560 500 0 0 0 250 37 0 0 20 0 1 0 \
                    100 1000000 200 18446744073709551615";
        assert_eq!(parse_proc_stat(text), Some((250, 37)));
        assert_eq!(parse_proc_stat("garbage"), None);
        let status = "Name:\tslamopt\nVmPeak:\t  20000 kB\nVmHWM:\t   12345 kB\nVmRSS:\t 1000 kB\n";
        assert_eq!(parse_vm_hwm_kb(status), Some(12345));
        assert_eq!(parse_vm_hwm_kb("Name: x\n"), None);
    }

    #[test]
    fn own_process_usage_is_readable_and_grows_with_work() {
        let before = process_usage(None).expect("/proc/self is readable on Linux");
        assert!(before.peak_rss_mb > 0.0);
        let mut x = 0u64;
        let start = std::time::Instant::now();
        while start.elapsed().as_millis() < 120 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        let after = process_usage(Some(std::process::id())).expect("own pid readable");
        assert!(after.cpu_user_s + after.cpu_sys_s > before.cpu_user_s + before.cpu_sys_s);
        assert!(process_usage(Some(u32::MAX - 1)).is_err());
    }

    fn report(
        task: TaskKind,
        wall_ms: f64,
        iterations: usize,
        termination: Option<Termination>,
    ) -> TaskReport {
        TaskReport {
            task,
            backend: Backend::Native,
            method: Method::LevenbergMarquardt,
            schedule: Schedule::G2o,
            linear_solver: LinearSolverKind::DenseCholesky,
            wall_time_s: wall_ms / 1e3,
            cpu_time_s: wall_ms / 2e3,
            rounds: Vec::new(),
            iterations,
            initial_cost: 10.0,
            final_cost: 2.0,
            vertices: 1,
            edges: 50,
            inliers: 45,
            outliers: 5,
            outcome: TaskOutcome::Completed,
            termination,
        }
    }

    #[test]
    fn tasks_aggregate_per_kind() {
        let reports = [
            report(TaskKind::Pose, 2.0, 40, Some(Termination::MaxIterations)),
            report(
                TaskKind::Pose,
                4.0,
                30,
                Some(Termination::FunctionTolerance),
            ),
            report(
                TaskKind::LocalBa,
                30.0,
                15,
                Some(Termination::MaxIterations),
            ),
            report(TaskKind::Pose, 3.0, 40, Some(Termination::MaxIterations)),
        ];
        let aggregates = aggregate_tasks(&reports);
        let pose = &aggregates[&TaskKind::Pose];
        assert_eq!(pose.calls, 3);
        assert!((pose.total_ms - 9.0).abs() < 1e-9);
        assert!((pose.mean_ms - 3.0).abs() < 1e-9);
        assert!((pose.cpu_ms - 4.5).abs() < 1e-9);
        assert_eq!(pose.iterations, 110);
        assert_eq!(pose.terminations["max-iterations"], 2);
        assert_eq!(pose.terminations["function-tolerance"], 1);
        assert_eq!(pose.outcomes["completed"], 3);
        assert_eq!((pose.inliers, pose.outliers), (135, 15));
        assert!((pose.mean_cost_ratio.expect("ratio") - 0.2).abs() < 1e-12);
        assert_eq!(aggregates[&TaskKind::LocalBa].calls, 1);
        assert!(!aggregates.contains_key(&TaskKind::GlobalBa));
    }

    #[test]
    fn frame_metrics_count_lost_frames() {
        let timings: Vec<FrameTiming> = (0..10)
            .map(|i| FrameTiming {
                frame_index: i,
                stamp: i as f64 / 30.0,
                tracking_ms: 10.0 + i as f64,
                tracked: i != 4,
            })
            .collect();
        let m = frame_metrics(&timings);
        assert_eq!(
            (m.frames, m.tracked_frames, m.lost_frames),
            (Some(10), Some(9), Some(1))
        );
        assert_eq!(m.tracking_ms_max, Some(19.0));
        assert_eq!(m.tracking_ms_median, Some(14.5));
    }
}
