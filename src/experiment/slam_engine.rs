//! The worker's [`SlamEngine`] over slamopt's own SLAM system: builds the
//! [`SystemConfig`] from the experiment configuration, loads the configured vocabulary, runs
//! [`run_sequence`] (every [`ProgressEvent`](crate::slam::system::ProgressEvent) forwarded as JSON) and converts its
//! [`RunOutputs`] into the runner's [`RunResults`].

use std::sync::Arc;

use crate::slam::system::{run_sequence, FrameResult, RunOutputs, SystemConfig};
use crate::slam::tracking::TrackingState;
use crate::slam::vocabularies::load_vocabulary;
use crate::solver::CancelToken;
use crate::store::FrameTiming;

use super::worker::{EngineInput, RunResults, SlamEngine};

/// The SLAM system as the worker's engine.
#[derive(Clone, Copy, Debug, Default)]
pub struct SystemEngine;

/// The system configuration of an engine input.
pub fn system_config(input: &EngineInput<'_>) -> SystemConfig {
    SystemConfig {
        sensor: input.sensor,
        mode: input.config.mode,
        tasks: input.config.tasks.clone(),
        capture: input.config.capture,
        seed: input.config.seed,
        loop_closing: input.config.loop_closing,
        rotation_graph: input.config.rotation_graph,
        loop_detection: input.config.loop_detection,
        tracking: input.config.tracking,
    }
}

/// The stored timing of a frame result (tracked when its state is `Ok`).
pub fn frame_timing(frame: &FrameResult) -> FrameTiming {
    FrameTiming {
        frame_index: frame.index,
        stamp: frame.timestamp,
        tracking_ms: frame.tracking_ms,
        tracked: frame.state == TrackingState::Ok,
    }
}

/// The runner's view of a system run.
pub fn run_results(outputs: RunOutputs) -> RunResults {
    let loops = outputs.loops_closed();
    RunResults {
        frames: outputs.frames.iter().map(frame_timing).collect(),
        trajectory: outputs.trajectory,
        keyframe_trajectory: outputs.keyframe_trajectory,
        task_calls: outputs.task_calls,
        captures: outputs.captures,
        keyframes: outputs.map.keyframes,
        map_points: outputs.map.map_points,
        loops: Some(loops),
        loop_events: outputs.loops,
        mapping_ms: outputs.mapping_ms_total,
        loop_ms: Some(outputs.loop_ms_total),
        lost_events: outputs.lost_events.len(),
        notes: outputs
            .failures
            .iter()
            .map(|(index, message)| format!("frame {index} failed: {message}"))
            .collect(),
    }
}

impl SlamEngine for SystemEngine {
    fn run(
        &self,
        input: &EngineInput<'_>,
        emit: &mut dyn FnMut(serde_json::Value),
        cancel: &CancelToken,
    ) -> Result<RunResults, String> {
        let mut vocabulary = load_vocabulary(
            input.config.vocabulary.as_deref(),
            Some(input.sequence.root.as_path()),
        )
        .map_err(|e| format!("vocabulary: {e}"))?
        .vocabulary;
        if let Some(depth) = input.config.direct_index_depth {
            vocabulary = vocabulary
                .with_direct_index_depth(depth)
                .map_err(|e| format!("direct_index_depth: {e}"))?;
        }
        let vocabulary = Arc::new(vocabulary);
        let config = system_config(input);
        let outputs = run_sequence(
            input.sequence,
            input.settings,
            vocabulary,
            &config,
            &mut |event| {
                if let Ok(value) = serde_json::to_value(event) {
                    emit(value);
                }
            },
            cancel,
        )
        .map_err(|e| e.to_string())?;
        Ok(run_results(outputs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::keyframe::KeyFrameId;
    use crate::slam::loop_closing::{LoopEvent, LoopOutcome};
    use crate::slam::map::MapStatistics;

    #[test]
    fn run_results_count_the_closed_loops_and_total_the_loop_time() {
        let mut closed = LoopEvent::new(KeyFrameId(9), 120);
        closed.outcome = LoopOutcome::Closed;
        let mut rejected = LoopEvent::new(KeyFrameId(7), 100);
        rejected.outcome = LoopOutcome::Rejected;
        let outputs = RunOutputs {
            trajectory: Vec::new(),
            keyframe_trajectory: Vec::new(),
            frames: Vec::new(),
            task_calls: Vec::new(),
            captures: Vec::new(),
            lost_events: Vec::new(),
            map: MapStatistics::default(),
            mapping_ms_total: 1.0,
            failures: Vec::new(),
            tracking_cpu_ms: Vec::new(),
            loops: vec![rejected, closed],
            loop_ms_total: 42.5,
        };
        let results = run_results(outputs);
        assert_eq!(results.loops, Some(1));
        assert_eq!(results.loop_ms, Some(42.5));
    }
}
