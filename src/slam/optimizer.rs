//! The one door through which the SLAM system calls an optimization task: [`TaskRunner`]
//! solves a task instance with the task's own configured solver, appends the call to the
//! run's call log (which task, during which frame / keyframe, with which method, its
//! [`TaskReport`]) and, when capture is on, keeps the instance for replay. Tracking, local
//! mapping and loop closing hold no solver code of their own.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::problems::capture::{Capture, CaptureError};
use crate::problems::task::{Task, TaskConfigs, TaskControl, TaskError, TaskKind, TaskReport};

/// Where in the run a task call happened.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CallSite {
    /// Index of the frame being processed (0-based, in input order).
    pub frame_index: usize,
    /// The keyframe the call is about, when there is one (local BA: the new keyframe).
    pub keyframe: Option<u32>,
}

/// One entry of the call log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskCall {
    /// 0-based sequence number of the call in the run.
    pub sequence: usize,
    /// Where it happened.
    pub site: CallSite,
    /// What the task reported (task, backend, method, schedule, rounds, costs, times...).
    pub report: TaskReport,
}

/// Why a task call failed (a call that ran but did not converge is a report, not an error).
#[derive(Debug, thiserror::Error)]
pub enum TaskCallError {
    /// The task refused its input or configuration, or the solver could not run.
    #[error("{task} call at frame {frame}: {source}")]
    Task {
        /// The task.
        task: TaskKind,
        /// The frame index of the call.
        frame: usize,
        /// The task's error.
        source: TaskError,
    },
    /// Capture was on and the instance could not be serialised.
    #[error("{task} call at frame {frame}: capture: {source}")]
    Capture {
        /// The task.
        task: TaskKind,
        /// The frame index of the call.
        frame: usize,
        /// The capture error.
        source: CaptureError,
    },
}

/// Solves task instances with their configured solvers and logs every call.
#[derive(Debug, Clone)]
pub struct TaskRunner {
    configs: TaskConfigs,
    capture: bool,
    site: CallSite,
    calls: Vec<TaskCall>,
    captures: Vec<Capture>,
}

impl TaskRunner {
    /// A runner with the six per-task configurations; `capture` keeps every instance.
    pub fn new(configs: TaskConfigs, capture: bool) -> Self {
        TaskRunner {
            configs,
            capture,
            site: CallSite::default(),
            calls: Vec::new(),
            captures: Vec::new(),
        }
    }

    /// The per-task configurations.
    pub fn configs(&self) -> &TaskConfigs {
        &self.configs
    }

    /// Sets where the following calls happen (the system sets the frame index per frame; local
    /// mapping sets the keyframe).
    pub fn set_site(&mut self, site: CallSite) {
        self.site = site;
    }

    /// Where the following calls happen.
    pub fn site(&self) -> CallSite {
        self.site
    }

    /// Solves `input` with task `T` and its configured solver, honouring `control`'s
    /// cancellation; logs (and, when capture is on, keeps) the call.
    pub fn run<T: Task>(
        &mut self,
        input: &T::Input,
        control: &TaskControl,
    ) -> Result<(T::Output, TaskReport), TaskCallError> {
        let config = self.configs.get(T::KIND).clone();
        let frame = self.site.frame_index;
        let (output, report) =
            T::solve(input, &config, control).map_err(|source| TaskCallError::Task {
                task: T::KIND,
                frame,
                source,
            })?;
        if self.capture {
            let capture =
                Capture::record::<T>(input, &config, &output, &report).map_err(|source| {
                    TaskCallError::Capture {
                        task: T::KIND,
                        frame,
                        source,
                    }
                })?;
            self.captures.push(capture);
        }
        self.calls.push(TaskCall {
            sequence: self.calls.len(),
            site: self.site,
            report: report.clone(),
        });
        Ok((output, report))
    }

    /// Appends the calls (renumbered in order) and captures of `other`, a runner that solved
    /// tasks on another thread (the concurrent loop global BA).
    pub fn absorb(&mut self, other: TaskRunner) {
        for mut call in other.calls {
            call.sequence = self.calls.len();
            self.calls.push(call);
        }
        self.captures.extend(other.captures);
    }

    /// Every call so far, in order.
    pub fn calls(&self) -> &[TaskCall] {
        &self.calls
    }

    /// The captured instances so far (empty unless capture is on), in call order.
    pub fn captures(&self) -> &[Capture] {
        &self.captures
    }

    /// Takes the captured instances out (a long run can write them out as it goes).
    pub fn take_captures(&mut self) -> Vec<Capture> {
        std::mem::take(&mut self.captures)
    }

    /// Total wall time spent in calls of `task`.
    pub fn total_time(&self, task: TaskKind) -> Duration {
        let seconds: f64 = self
            .calls
            .iter()
            .filter(|c| c.report.task == task)
            .map(|c| c.report.wall_time_s)
            .sum();
        Duration::from_secs_f64(seconds.max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SE3;
    use crate::problems::ba_types::{BaCamera, PoseInput};
    use crate::problems::pose::PoseTask;
    use crate::problems::task::TaskSolverConfig;
    use crate::solver::{Method, Schedule};

    fn tiny_pose_input() -> PoseInput {
        // No correspondences: the task returns early, which is still a logged call.
        PoseInput {
            camera: BaCamera {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
                bf: 40.0,
            },
            inv_sigma2: vec![1.0],
            pose: SE3::identity().to_storage(),
            points: Vec::new(),
            observations: Vec::new(),
        }
    }

    #[test]
    fn a_call_is_logged_with_its_site_and_the_configured_method() {
        let mut configs = TaskConfigs::default();
        *configs.get_mut(TaskKind::Pose) =
            TaskSolverConfig::with_method(Method::GaussNewton, Schedule::G2o);
        let mut runner = TaskRunner::new(configs, true);
        runner.set_site(CallSite {
            frame_index: 7,
            keyframe: None,
        });
        let (_, report) = runner
            .run::<PoseTask>(&tiny_pose_input(), &TaskControl::default())
            .expect("the call runs");
        assert_eq!(report.method, Method::GaussNewton);
        assert_eq!(runner.calls().len(), 1);
        assert_eq!(runner.calls()[0].site.frame_index, 7);
        assert_eq!(runner.calls()[0].report.task, TaskKind::Pose);
        assert_eq!(runner.captures().len(), 1);
        assert_eq!(runner.take_captures().len(), 1);
        assert!(runner.captures().is_empty());
    }
}
