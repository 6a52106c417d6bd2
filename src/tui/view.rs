//! Drawing the whole screen from [`AppState`]: the tab bar, the active tab, the status line and
//! the footer generated from the keymaps, and the overlays (help generated from the same
//! tables, quit confirmation, "terminal too small"). Only the 16 named ANSI colours.

use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Clear, Paragraph, Tabs, Wrap};
use ratatui::Frame;

use super::app::{footer_hints, help_for_tab, AppState, Tab, MIN_SIZE};
use super::configure::render_configure;
use super::history::{render_compare, render_history};
use super::runs::{centered, render_runs};

/// Draws the screen.
pub fn render(state: &AppState, frame: &mut Frame) {
    let area = frame.area();
    if state.too_small() {
        render_too_small(area, frame);
        return;
    }
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(1),
            Constraint::Min(5),
            Constraint::Length(1),
            Constraint::Length(1),
        ])
        .split(area);
    render_tab_bar(state, frame, rows[0]);
    let mut body = rows[1];
    if state.offer_default && state.tab == Tab::Configure {
        let parts = Layout::default()
            .direction(Direction::Vertical)
            .constraints([Constraint::Length(1), Constraint::Min(4)])
            .split(body);
        frame.render_widget(
            Paragraph::new(Line::from(Span::styled(
                "No runs yet: press d to run the default experiment on the embedded synthetic desk sequence.",
                Style::default().fg(Color::Black).bg(Color::Yellow),
            ))),
            parts[0],
        );
        body = parts[1];
    }
    match state.tab {
        Tab::Configure => render_configure(&state.configure, frame, body),
        Tab::Runs => render_runs(&state.runs, frame, body),
        Tab::History => render_history(&state.history, frame, body),
        Tab::Compare => render_compare(&state.history, frame, body),
    }
    let status = state.status_line().unwrap_or_default();
    frame.render_widget(
        Paragraph::new(Line::from(Span::styled(
            status,
            Style::default().fg(Color::Yellow),
        ))),
        rows[2],
    );
    render_footer(state, frame, rows[3]);
    if state.help_open {
        render_help(state, frame, area);
    }
    if state.quit_confirm {
        render_quit_confirm(state, frame, area);
    }
}

fn render_too_small(area: Rect, frame: &mut Frame) {
    let text = vec![
        Line::from(Span::styled(
            "terminal too small",
            Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
        )),
        Line::from(format!(
            "{}×{}, need at least {}×{}",
            area.width, area.height, MIN_SIZE.0, MIN_SIZE.1
        )),
        Line::from("resize, or press q to quit"),
    ];
    frame.render_widget(Paragraph::new(text).wrap(Wrap { trim: true }), area);
}

fn render_tab_bar(state: &AppState, frame: &mut Frame, area: Rect) {
    let titles: Vec<Line> = Tab::ALL
        .iter()
        .enumerate()
        .map(|(i, tab)| Line::from(format!("{} {}", i + 1, tab.title())))
        .collect();
    let selected = Tab::ALL.iter().position(|t| *t == state.tab).unwrap_or(0);
    let live = state.runs.runs.iter().filter(|r| r.is_live()).count();
    let columns = Layout::default()
        .direction(Direction::Horizontal)
        .constraints([Constraint::Min(40), Constraint::Length(26)])
        .split(area);
    frame.render_widget(
        Tabs::new(titles)
            .select(selected)
            .highlight_style(
                Style::default()
                    .fg(Color::Black)
                    .bg(Color::Cyan)
                    .add_modifier(Modifier::BOLD),
            )
            .divider("│"),
        columns[0],
    );
    let right = if live > 0 {
        format!("slamopt · {live} live run(s)")
    } else {
        "slamopt".to_string()
    };
    frame.render_widget(
        Paragraph::new(Line::from(Span::styled(
            right,
            Style::default().fg(Color::DarkGray),
        )))
        .alignment(ratatui::layout::Alignment::Right),
        columns[1],
    );
}

fn render_footer(state: &AppState, frame: &mut Frame, area: Rect) {
    let mut spans = Vec::new();
    for (keys, description) in footer_hints(state) {
        spans.push(Span::styled(
            keys,
            Style::default()
                .fg(Color::Cyan)
                .add_modifier(Modifier::BOLD),
        ));
        spans.push(Span::raw(format!(" {description}  ")));
    }
    frame.render_widget(Paragraph::new(Line::from(spans)), area);
}

fn render_help(state: &AppState, frame: &mut Frame, area: Rect) {
    let popup = centered(area, 90, 90);
    frame.render_widget(Clear, popup);
    let mut lines: Vec<Line> = Vec::new();
    for help in help_for_tab(state.tab) {
        lines.push(Line::from(Span::styled(
            help.context,
            Style::default()
                .fg(Color::Yellow)
                .add_modifier(Modifier::BOLD),
        )));
        for (keys, description) in help.entries {
            lines.push(Line::from(vec![
                Span::styled(format!("  {keys:<18}"), Style::default().fg(Color::Cyan)),
                Span::raw(description),
            ]));
        }
    }
    // Two columns when the lines do not fit in one and each column keeps its descriptions
    // readable; scrolled (j/k) when they still do not fit.
    let inner_height = usize::from(popup.height.saturating_sub(2));
    let columns = if lines.len() > inner_height && popup.width >= 100 {
        2
    } else {
        1
    };
    let capacity = inner_height * columns;
    let max_scroll = lines.len().saturating_sub(capacity);
    let scroll = state.help_scroll.min(max_scroll);
    let mut title = String::from("keys");
    if max_scroll > 0 {
        title.push_str(&format!(
            " {}-{} of {} · j/k scroll",
            scroll + 1,
            (scroll + capacity).min(lines.len()),
            lines.len()
        ));
    }
    title.push_str(" · any other key closes");
    let block = Block::default().borders(Borders::ALL).title(title);
    let inner = block.inner(popup);
    frame.render_widget(block, popup);
    let mut lines: Vec<Line> = lines.into_iter().skip(scroll).take(capacity).collect();
    if columns == 2 {
        let halves = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
            .split(inner);
        let right = lines.split_off(lines.len().min(inner_height));
        frame.render_widget(Paragraph::new(lines), halves[0]);
        frame.render_widget(Paragraph::new(right), halves[1]);
    } else {
        frame.render_widget(Paragraph::new(lines), inner);
    }
}

fn render_quit_confirm(state: &AppState, frame: &mut Frame, area: Rect) {
    let popup = centered(area, 60, 30);
    frame.render_widget(Clear, popup);
    let live = state.runs.runs.iter().filter(|r| r.is_live()).count();
    let text = vec![
        Line::from(format!("{live} run(s) are still live.")),
        Line::from("They keep running after the UI quits; the next start re-attaches."),
        Line::from(""),
        Line::from(Span::styled(
            "Quit? y / n",
            Style::default().add_modifier(Modifier::BOLD),
        )),
    ];
    frame.render_widget(
        Paragraph::new(text).wrap(Wrap { trim: true }).block(
            Block::default()
                .borders(Borders::ALL)
                .border_style(Style::default().fg(Color::Yellow))
                .title("quit"),
        ),
        popup,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problems::TaskKind;
    use crate::slam::system::{FrameResult, ProgressEvent};
    use crate::slam::tracking::TrackingState;
    use crate::tui::app::{update, Action, GlobalMsg};
    use crate::tui::configure::{ConfigureMsg, FieldId, Section};
    use crate::tui::runs::RunsMsg;
    use ratatui::backend::TestBackend;
    use std::path::PathBuf;

    const SIZES: [(u16, u16); 2] = [(80, 24), (120, 40)];

    /// The screen as text, one line per row.
    fn screen(state: &AppState, width: u16, height: u16) -> String {
        let mut terminal =
            ratatui::Terminal::new(TestBackend::new(width, height)).expect("test terminal");
        terminal.draw(|frame| render(state, frame)).expect("draws");
        let buffer = terminal.backend().buffer();
        let mut text = String::new();
        for y in 0..height {
            for x in 0..width {
                text.push_str(buffer.cell((x, y)).map_or(" ", |c| c.symbol()));
            }
            text.push('\n');
        }
        text
    }

    fn configure_state(size: (u16, u16)) -> AppState {
        let mut state = AppState::new(size);
        state.offer_default = true;
        // Local BA with dogleg: its advanced fields, a validation message on tau of pose.
        state.configure.section = Section::all()
            .iter()
            .position(|s| *s == Section::Task(TaskKind::LocalBa))
            .expect("section");
        state.configure.field = 1;
        update(&mut state, Action::Configure(ConfigureMsg::NextChoice));
        update(&mut state, Action::Configure(ConfigureMsg::TogglePermute));
        state.configure.config.tasks.local_ba.initial_radius = Some(-2.0);
        state.configure.dataset_preview = vec![
            "/data/desk · synthetic · 40 frames at 30.0 Hz · 640×480".into(),
            "ground truth 40 poses (tum), 100 % of frames covered".into(),
        ];
        let _ = FieldId::Method;
        state
    }

    fn runs_state(size: (u16, u16)) -> AppState {
        let mut state = AppState::new(size);
        state.tab = crate::tui::app::Tab::Runs;
        let post = |state: &mut AppState, msg: RunsMsg| {
            update(state, Action::Runs(msg));
        };
        post(
            &mut state,
            RunsMsg::Queued {
                ticket: 1,
                labels: vec!["pose=dl/g2o".into(), "local_ba=gn/g2o".into()],
                dataset: "desk".into(),
            },
        );
        post(
            &mut state,
            RunsMsg::Started {
                ticket: 1,
                run_id: 12,
                out_dir: PathBuf::from("/runs/12"),
            },
        );
        post(
            &mut state,
            RunsMsg::Event {
                run_id: 12,
                elapsed_s: 0.0,
                event: Box::new(ProgressEvent::Started { frames: 40 }),
            },
        );
        for index in 0..16 {
            let angle = index as f64 * 0.1;
            post(
                &mut state,
                RunsMsg::Event {
                    run_id: 12,
                    elapsed_s: 0.25 * (index + 1) as f64,
                    event: Box::new(ProgressEvent::Frame(FrameResult {
                        index,
                        timestamp: index as f64 / 30.0,
                        state: TrackingState::Ok,
                        tracking_ms: 10.0 + (index % 5) as f64,
                        mapping_ms: 2.0,
                        keyframe: index % 4 == 0,
                        keyframes: 1 + index / 4,
                        map_points: 400 + 10 * index,
                        tracked_points: 200,
                        pose_twc: Some([angle.cos(), 0.0, angle.sin(), 0.0, 0.0, 0.0, 1.0]),
                        relocalised: false,
                        loop_ms: 0.0,
                    })),
                },
            );
        }
        post(
            &mut state,
            RunsMsg::GroundTruth {
                run_id: 12,
                points: (0..40)
                    .map(|i| {
                        let a = i as f64 * 0.1;
                        [a.cos() * 1.05, 0.0, a.sin() * 1.05]
                    })
                    .collect(),
            },
        );
        state
    }

    #[test]
    fn help_overlay_at_the_minimum_size_scrolls_to_every_binding() {
        use crate::tui::app::{all_help, help_for_tab};
        use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
        let down = || Action::Key(KeyEvent::new(KeyCode::Char('j'), KeyModifiers::NONE));
        let mut state = AppState::new((80, 24));
        state.tab = Tab::History;
        // The active tab's keys come right after the global ones.
        let order: Vec<&str> = help_for_tab(Tab::History)
            .iter()
            .map(|h| h.context)
            .collect();
        assert_eq!(order[..2], ["global", "history"]);
        update(&mut state, Action::Global(GlobalMsg::Help));
        let mut seen = String::new();
        for _ in 0..80 {
            seen.push_str(&screen(&state, 80, 24));
            update(&mut state, down());
            assert!(state.help_open, "j scrolls, it does not close the help");
        }
        let last_screen = screen(&state, 80, 24);
        assert!(
            last_screen.contains("of "),
            "the title shows the scroll position"
        );
        let sections = all_help();
        for help in &sections {
            assert!(
                seen.contains(help.context),
                "section {} never shown",
                help.context
            );
        }
        // The very last binding of the last section is reachable.
        let (last_keys, last_description) = sections
            .last()
            .and_then(|h| h.entries.last())
            .expect("some binding")
            .clone();
        let prefix: String = last_description.chars().take(12).collect();
        assert!(
            last_screen.contains(&last_keys) && last_screen.contains(&prefix),
            "last binding {last_keys} ({last_description}) not on the scrolled screen:\n{last_screen}"
        );
        // Any other key closes it and resets the scroll.
        update(
            &mut state,
            Action::Key(KeyEvent::new(KeyCode::Char('x'), KeyModifiers::NONE)),
        );
        assert!(!state.help_open);
        assert_eq!(state.help_scroll, 0);
    }

    #[test]
    fn snapshots_of_the_loop_detector_lines_in_the_runs_tab() {
        use crate::slam::keyframe::KeyFrameId;
        use crate::slam::loop_closing::LoopEvent;
        use crate::slam::loop_detection::{LoopDiagnosis, LoopStage};
        for (width, height) in SIZES {
            let mut state = runs_state((width, height));
            let diagnoses = [
                (10, LoopStage::TooEarly, None, 0, 0),
                (11, LoopStage::Score, Some((3, 0.012)), 0, 0),
                (12, LoopStage::Consistency, Some((3, 0.031)), 1, 0),
                (13, LoopStage::BowMatches, Some((4, 0.034)), 3, 11),
            ];
            for (keyframe, stage, best, consistency, bow) in diagnoses {
                let mut event = LoopEvent::new(KeyFrameId(keyframe), 10 + keyframe as usize);
                event.diagnosis = Some(Box::new(LoopDiagnosis {
                    stage,
                    min_score: Some(0.017),
                    best_candidate: best.map(|b| b.0),
                    best_score: best.map(|b| b.1),
                    consistency,
                    consistency_required: 3,
                    best_bow_matches: bow,
                    ..LoopDiagnosis::default()
                }));
                update(
                    &mut state,
                    Action::Runs(RunsMsg::Event {
                        run_id: 12,
                        elapsed_s: 4.0,
                        event: Box::new(ProgressEvent::Loop(event)),
                    }),
                );
            }
            let text = screen(&state, width, height);
            assert!(text.contains("loop detector:"), "{text}");
            insta::assert_snapshot!(format!("runs_loops_{width}x{height}"), text);
        }
    }

    #[test]
    fn snapshots_of_slurm_sweep_members_in_the_runs_tab() {
        use crate::store::RunStatus;
        use crate::tui::runs::{SlurmMember, SlurmRow, SlurmSweepUpdate};
        for (width, height) in SIZES {
            let mut state = runs_state((width, height));
            let row = |member_index: usize, status, node: Option<&str>| SlurmRow {
                member: SlurmMember {
                    sweep_id: 3,
                    member_index,
                    attempt: 1,
                    job: Some(format!("4120_{member_index}")),
                },
                label: format!("grid #{member_index}"),
                dataset: "rgbd_dataset_freiburg1_rpy".into(),
                status,
                node: node.map(String::from),
                run_id: None,
                out_dir: None,
                detail: None,
                elapsed_s: 12.0,
                events: if status == RunStatus::Running {
                    vec![ProgressEvent::Started { frames: 200 }]
                } else {
                    Vec::new()
                },
                progress_offset: 0,
            };
            update(
                &mut state,
                Action::Runs(RunsMsg::Slurm(vec![SlurmSweepUpdate {
                    sweep_id: 3,
                    rows: vec![
                        row(0, RunStatus::Running, Some("node07")),
                        row(1, RunStatus::Queued, None),
                    ],
                    live: true,
                    error: None,
                }])),
            );
            update(&mut state, Action::Runs(RunsMsg::Bottom));
            update(&mut state, Action::Runs(RunsMsg::Up));
            insta::assert_snapshot!(
                format!("runs_slurm_{width}x{height}"),
                screen(&state, width, height)
            );
        }
    }

    #[test]
    fn snapshots_of_configure_runs_help_too_small_and_quit_confirm() {
        for (width, height) in SIZES {
            let suffix = format!("{width}x{height}");
            let state = configure_state((width, height));
            insta::assert_snapshot!(format!("configure_{suffix}"), screen(&state, width, height));

            let state = runs_state((width, height));
            insta::assert_snapshot!(format!("runs_{suffix}"), screen(&state, width, height));

            let mut state = runs_state((width, height));
            update(&mut state, Action::Runs(RunsMsg::ToggleFrame));
            update(
                &mut state,
                Action::Runs(RunsMsg::Thumbnail {
                    run_id: 12,
                    thumbnail: crate::tui::runs::Thumbnail {
                        width: 16,
                        height: 12,
                        pixels: (0..16 * 12).map(|i| ((i * 37) % 256) as u8).collect(),
                        keypoints: vec![(3.0, 3.0), (10.0, 8.0)],
                    },
                }),
            );
            insta::assert_snapshot!(
                format!("runs_frame_{suffix}"),
                screen(&state, width, height)
            );

            let mut state = AppState::new((width, height));
            update(&mut state, Action::Global(GlobalMsg::Help));
            insta::assert_snapshot!(format!("help_{suffix}"), screen(&state, width, height));

            let mut state = runs_state((width, height));
            update(&mut state, Action::Global(GlobalMsg::Quit));
            assert!(state.quit_confirm);
            insta::assert_snapshot!(
                format!("quit_confirm_{suffix}"),
                screen(&state, width, height)
            );
        }
        let state = AppState::new((60, 20));
        insta::assert_snapshot!("too_small_60x20", screen(&state, 60, 20));
        let state = AppState::new((79, 24));
        insta::assert_snapshot!("too_small_79x24", screen(&state, 79, 24));
    }
}
