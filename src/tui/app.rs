//! The application's plain-data state, its messages ([`Action`]) and the pure
//! [`update`]`(state, action) -> Vec<Effect>`: key routing (global table first, then the active
//! tab's, with pending chords for `g g`), tabs 1–4, the help overlay, quit confirmation while
//! runs are live, the too-small guard. No terminal, no clock, no I/O: the executor performs the
//! [`Effect`]s and posts their results back as Actions, so every transition is unit tested.

use crossterm::event::{KeyCode, KeyEvent};

use super::configure::{ConfigureEffect, ConfigureMsg, ConfigureState};
use super::history::{HistoryEffect, HistoryMsg, HistoryState};
use super::keymap::{help_rows, lookup, Chord, KeyBinding, KeyHelp, KeyMatch, TextKey};
use super::runs::{AttachedPoll, AttachedRun, RunsEffect, RunsMsg, RunsState, SlurmPoll};
use std::path::PathBuf;

/// The smallest terminal the layout supports.
pub const MIN_SIZE: (u16, u16) = (80, 24);

/// The four tabs, on keys 1–4.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Tab {
    /// Per-task solver forms, dataset, sweep toggles.
    #[default]
    Configure,
    /// Queued and running runs.
    Runs,
    /// The history table.
    History,
    /// Comparison of marked runs.
    Compare,
}

impl Tab {
    /// Every tab in key order.
    pub const ALL: [Tab; 4] = [Tab::Configure, Tab::Runs, Tab::History, Tab::Compare];

    /// The title in the tab bar.
    pub fn title(&self) -> &'static str {
        match self {
            Tab::Configure => "Configure",
            Tab::Runs => "Runs",
            Tab::History => "History",
            Tab::Compare => "Compare",
        }
    }
}

/// Messages of the global keymap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GlobalMsg {
    /// Quit (asks first while runs are live).
    Quit,
    /// Toggle the help overlay.
    Help,
    /// Switch tab.
    Tab(Tab),
    /// Next pane of the tab.
    NextPane,
    /// Close the topmost overlay / go back.
    Back,
}

/// What the executor found on start.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StartupInfo {
    /// Runs in the database.
    pub run_count: usize,
    /// Datasets of earlier runs and presets.
    pub datasets: Vec<PathBuf>,
    /// Runs the database says are running (other sessions' workers).
    pub running: Vec<AttachedRun>,
    /// Slurm sweeps still pending or running (their members are shown and followed).
    pub slurm_sweeps: Vec<i64>,
    /// Why the database could not be read, if it could not.
    pub error: Option<String>,
}

/// Everything that changes the state.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    /// A key press from the terminal.
    Key(KeyEvent),
    /// The terminal's new size.
    Resize {
        /// Columns.
        width: u16,
        /// Rows.
        height: u16,
    },
    /// A periodic tick (polls re-attached runs).
    Tick,
    /// What the executor found on start.
    Startup(Box<StartupInfo>),
    /// A global message (from a key or a test).
    Global(GlobalMsg),
    /// A Configure message.
    Configure(ConfigureMsg),
    /// A Runs message.
    Runs(RunsMsg),
    /// A History / Compare message.
    History(HistoryMsg),
}

/// What the executor does for the state.
#[derive(Clone, Debug, PartialEq)]
pub enum Effect {
    /// Leave the UI (the workers keep running).
    Quit,
    /// Read the database on start: run count, datasets, running runs.
    Startup,
    /// Poll the database and the progress files of these re-attached runs.
    PollAttached(Vec<AttachedPoll>),
    /// Collect and poll these Slurm sweeps (their shards, Slurm's queue, members' progress).
    PollSlurm(Vec<SlurmPoll>),
    /// Queue the runs of a submission under `ticket`.
    Submit {
        /// The session's ticket of the submission.
        ticket: u64,
        /// What to run.
        submission: Box<super::configure::Submission>,
    },
    /// A Configure effect (files, completion, dataset info).
    Configure(ConfigureEffect),
    /// A Runs effect (cancel, log).
    Runs(RunsEffect),
    /// A History effect (queries, tags, export).
    History(HistoryEffect),
}

/// The whole UI state.
#[derive(Debug, Default)]
pub struct AppState {
    /// The active tab.
    pub tab: Tab,
    /// Terminal size (columns, rows).
    pub size: (u16, u16),
    /// Chords typed so far of a multi-chord binding (`g` of `g g`).
    pub pending: Vec<Chord>,
    /// Help overlay open.
    pub help_open: bool,
    /// Lines the help overlay is scrolled down by (`j`/`k` while it is open).
    pub help_scroll: usize,
    /// Quit confirmation open.
    pub quit_confirm: bool,
    /// The UI is to quit.
    pub quitting: bool,
    /// The database is empty: offer the default experiment.
    pub offer_default: bool,
    /// Database error found on start.
    pub startup_error: Option<String>,
    /// Next submission ticket.
    pub next_ticket: u64,
    /// Configure tab.
    pub configure: ConfigureState,
    /// Runs tab.
    pub runs: RunsState,
    /// History and Compare tabs.
    pub history: HistoryState,
    /// Ticks since the start (Slurm sweeps are polled every [`SLURM_POLL_TICKS`]).
    pub ticks: u64,
}

/// Ticks between two polls of the followed Slurm sweeps (each runs `squeue`, `scontrol` and
/// `sacct` and collects finished shards).
pub const SLURM_POLL_TICKS: u64 = 5;

impl AppState {
    /// A fresh state for a terminal of `size`.
    pub fn new(size: (u16, u16)) -> AppState {
        AppState {
            size,
            next_ticket: 1,
            ..AppState::default()
        }
    }

    /// Whether the terminal is below [`MIN_SIZE`].
    pub fn too_small(&self) -> bool {
        self.size.0 < MIN_SIZE.0 || self.size.1 < MIN_SIZE.1
    }

    /// Whether the active tab has a text field taking the keys.
    pub fn text_input_active(&self) -> bool {
        match self.tab {
            Tab::Configure => self.configure.text_input_active(),
            Tab::Runs => false,
            Tab::History | Tab::Compare => self.history.text_input_active(),
        }
    }

    /// The footer's status text: the active tab's last message.
    pub fn status_line(&self) -> Option<String> {
        match self.tab {
            Tab::Configure => self.configure.message.clone(),
            Tab::Runs => self.runs.message.clone(),
            Tab::History | Tab::Compare => self.history.status_line(),
        }
        .or_else(|| self.startup_error.clone())
    }
}

/// The global keymap (checked before the active tab's).
pub const GLOBAL_BINDINGS: &[KeyBinding<GlobalMsg>] = &[
    KeyBinding {
        keys: &["q", "Ctrl-c"],
        description: "quit (asks while runs are live)",
        in_footer: true,
        message: GlobalMsg::Quit,
    },
    KeyBinding {
        keys: &["?"],
        description: "help",
        in_footer: true,
        message: GlobalMsg::Help,
    },
    KeyBinding {
        keys: &["1"],
        description: "Configure tab",
        in_footer: false,
        message: GlobalMsg::Tab(Tab::Configure),
    },
    KeyBinding {
        keys: &["2"],
        description: "Runs tab",
        in_footer: false,
        message: GlobalMsg::Tab(Tab::Runs),
    },
    KeyBinding {
        keys: &["3"],
        description: "History tab",
        in_footer: false,
        message: GlobalMsg::Tab(Tab::History),
    },
    KeyBinding {
        keys: &["4"],
        description: "Compare tab (marked runs)",
        in_footer: false,
        message: GlobalMsg::Tab(Tab::Compare),
    },
    KeyBinding {
        keys: &["Tab"],
        description: "next pane",
        in_footer: false,
        message: GlobalMsg::NextPane,
    },
    KeyBinding {
        keys: &["Esc"],
        description: "back / close",
        in_footer: false,
        message: GlobalMsg::Back,
    },
];

/// Every keymap table with its context name, for the help overlay and the README.
pub fn all_help() -> Vec<KeyHelp> {
    vec![
        help_rows("global", GLOBAL_BINDINGS),
        help_rows("configure", ConfigureState::bindings()),
        help_rows("runs", RunsState::bindings()),
        help_rows("history", HistoryState::table_bindings()),
        help_rows("compare", HistoryState::compare_bindings()),
    ]
}

/// The help sections in the order the overlay shows them: the global keys, then the active
/// tab's, then the others.
pub fn help_for_tab(tab: Tab) -> Vec<KeyHelp> {
    let active = match tab {
        Tab::Configure => "configure",
        Tab::Runs => "runs",
        Tab::History => "history",
        Tab::Compare => "compare",
    };
    let (mut first, rest): (Vec<KeyHelp>, Vec<KeyHelp>) = all_help()
        .into_iter()
        .partition(|help| help.context == "global" || help.context == active);
    first.extend(rest);
    first
}

/// While the help overlay is open, `j`/`k` (arrows, `Ctrl-d`/`Ctrl-u`, page keys) scroll it and
/// any other key closes it. The view clamps the offset to the text.
fn scroll_or_close_help(state: &mut AppState, chord: &Chord) {
    const HALF_PAGE: usize = 10;
    let control = chord.ctrl;
    match chord.code {
        KeyCode::Char('j') | KeyCode::Down if !control => state.help_scroll += 1,
        KeyCode::Char('k') | KeyCode::Up if !control => {
            state.help_scroll = state.help_scroll.saturating_sub(1);
        }
        KeyCode::Char('d') if control => state.help_scroll += HALF_PAGE,
        KeyCode::PageDown => state.help_scroll += HALF_PAGE,
        KeyCode::Char('u') if control => {
            state.help_scroll = state.help_scroll.saturating_sub(HALF_PAGE);
        }
        KeyCode::PageUp => state.help_scroll = state.help_scroll.saturating_sub(HALF_PAGE),
        _ => {
            state.help_open = false;
            state.help_scroll = 0;
        }
    }
}

/// The keys as a Markdown table (the README's keys section is this text).
pub fn keys_markdown() -> String {
    let mut text = String::from("| where | keys | does |\n|---|---|---|\n");
    for help in all_help() {
        for (keys, description) in help.entries {
            let keys = keys
                .split(" / ")
                .map(|k| format!("`{}`", k.replace('|', "\\|")))
                .collect::<Vec<_>>()
                .join(" ");
            text.push_str(&format!("| {} | {keys} | {description} |\n", help.context));
        }
    }
    text
}

/// The footer's key hints: the global and the active tab's `in_footer` bindings.
pub fn footer_hints(state: &AppState) -> Vec<(String, &'static str)> {
    fn hints<M>(bindings: &[KeyBinding<M>]) -> Vec<(String, &'static str)> {
        bindings
            .iter()
            .filter(|b| b.in_footer)
            .filter_map(|b| b.keys.first().map(|k| (k.replace(' ', ""), b.description)))
            .collect()
    }
    let mut out = hints(GLOBAL_BINDINGS);
    out.push(("1-4".into(), "tabs"));
    out.extend(match state.tab {
        Tab::Configure => hints(ConfigureState::bindings()),
        Tab::Runs => hints(RunsState::bindings()),
        Tab::History => hints(HistoryState::table_bindings()),
        Tab::Compare => hints(HistoryState::compare_bindings()),
    });
    out
}

/// Applies one action to the state; returns what the executor must do.
pub fn update(state: &mut AppState, action: Action) -> Vec<Effect> {
    match action {
        Action::Key(event) => handle_key(state, &event),
        Action::Resize { width, height } => {
            state.size = (width, height);
            Vec::new()
        }
        Action::Tick => {
            state.ticks += 1;
            let mut effects = Vec::new();
            let polls = state.runs.attached_live_polls();
            if !polls.is_empty() {
                effects.push(Effect::PollAttached(polls));
            }
            let slurm = state.runs.slurm_polls();
            if !slurm.is_empty() && state.ticks % SLURM_POLL_TICKS == 0 {
                effects.push(Effect::PollSlurm(slurm));
            }
            effects
        }
        Action::Startup(info) => {
            let info = *info;
            state.offer_default = info.run_count == 0 && info.error.is_none();
            state.startup_error = info.error;
            let mut effects = Vec::new();
            effects.extend(
                state
                    .configure
                    .update(ConfigureMsg::KnownDatasets(info.datasets))
                    .into_iter()
                    .map(Effect::Configure),
            );
            let (runs_effects, _) = state.runs.update(RunsMsg::Attached(info.running));
            effects.extend(runs_effects.into_iter().map(Effect::Runs));
            state.runs.update(RunsMsg::SlurmSweeps(info.slurm_sweeps));
            let slurm = state.runs.slurm_polls();
            if !slurm.is_empty() {
                effects.push(Effect::PollSlurm(slurm));
            }
            effects.extend(history(state, HistoryMsg::Refresh));
            effects
        }
        Action::Global(msg) => global(state, msg),
        Action::Configure(msg) => configure(state, msg),
        Action::Runs(msg) => {
            let (effects, finished) = state.runs.update(msg);
            let mut effects: Vec<Effect> = effects.into_iter().map(Effect::Runs).collect();
            if finished {
                state.offer_default = false;
                effects.extend(history(state, HistoryMsg::Refresh));
            }
            effects
        }
        Action::History(msg) => history(state, msg),
    }
}

fn history(state: &mut AppState, msg: HistoryMsg) -> Vec<Effect> {
    state
        .history
        .update(msg)
        .into_iter()
        .map(Effect::History)
        .collect()
}

fn configure(state: &mut AppState, msg: ConfigureMsg) -> Vec<Effect> {
    let effects = state.configure.update(msg);
    let mut out = Vec::new();
    for effect in effects {
        match effect {
            ConfigureEffect::Submit(submission) => {
                let ticket = state.next_ticket.max(1);
                state.next_ticket = ticket + 1;
                state.offer_default = false;
                state.tab = Tab::Runs;
                out.push(Effect::Submit { ticket, submission });
            }
            other => out.push(Effect::Configure(other)),
        }
    }
    out
}

fn global(state: &mut AppState, msg: GlobalMsg) -> Vec<Effect> {
    match msg {
        GlobalMsg::Quit => {
            if state.runs.has_live_runs() && !state.quit_confirm {
                state.quit_confirm = true;
                Vec::new()
            } else {
                state.quitting = true;
                vec![Effect::Quit]
            }
        }
        GlobalMsg::Help => {
            state.help_open = !state.help_open;
            state.help_scroll = 0;
            Vec::new()
        }
        GlobalMsg::Tab(tab) => {
            state.tab = tab;
            if tab == Tab::Compare {
                history(state, HistoryMsg::OpenCompare)
            } else {
                Vec::new()
            }
        }
        GlobalMsg::NextPane => match state.tab {
            Tab::Configure => configure(state, ConfigureMsg::SwitchPane),
            Tab::Runs | Tab::History | Tab::Compare => Vec::new(),
        },
        GlobalMsg::Back => {
            if state.help_open {
                state.help_open = false;
                return Vec::new();
            }
            match state.tab {
                Tab::Configure => {
                    state.configure.message = None;
                    Vec::new()
                }
                Tab::Runs => {
                    state.runs.update(RunsMsg::CloseLog);
                    Vec::new()
                }
                Tab::History | Tab::Compare => history(state, HistoryMsg::Back),
            }
        }
    }
}

/// Routes a key: overlays first, then text fields, then the keymaps with pending chords.
fn handle_key(state: &mut AppState, event: &KeyEvent) -> Vec<Effect> {
    let chord = Chord::from_event(event);
    if state.quit_confirm {
        state.quit_confirm = false;
        return match chord.code {
            KeyCode::Char('y') | KeyCode::Char('q') | KeyCode::Enter => {
                state.quitting = true;
                vec![Effect::Quit]
            }
            _ => Vec::new(),
        };
    }
    if state.too_small() {
        // Only quitting makes sense below the minimum size.
        return match lookup(GLOBAL_BINDINGS, &[chord]) {
            KeyMatch::Complete(GlobalMsg::Quit) => global(state, GlobalMsg::Quit),
            _ => Vec::new(),
        };
    }
    if state.help_open {
        scroll_or_close_help(state, &chord);
        return Vec::new();
    }
    if state.text_input_active() {
        let Some(key) = TextKey::from_event(event) else {
            return Vec::new();
        };
        return match state.tab {
            Tab::Configure => configure(state, ConfigureMsg::Text(key)),
            Tab::History | Tab::Compare => history(state, HistoryMsg::Text(key)),
            Tab::Runs => Vec::new(),
        };
    }
    state.pending.push(chord);
    match resolve(state) {
        Resolved::Wait => Vec::new(),
        Resolved::Run(effects) => {
            state.pending.clear();
            effects
        }
        Resolved::Nothing => {
            // An unbound sequence: retry its last chord alone (`g x` acts as `x`).
            let retry = state.pending.len() > 1;
            state.pending.clear();
            if retry {
                state.pending.push(chord);
                match resolve(state) {
                    Resolved::Wait => return Vec::new(),
                    Resolved::Run(effects) => {
                        state.pending.clear();
                        return effects;
                    }
                    Resolved::Nothing => state.pending.clear(),
                }
            }
            Vec::new()
        }
    }
}

enum Resolved {
    Wait,
    Run(Vec<Effect>),
    Nothing,
}

/// Looks the pending chords up in the global table, then in the active tab's.
fn resolve(state: &mut AppState) -> Resolved {
    let pending = state.pending.clone();
    let global_match = lookup(GLOBAL_BINDINGS, &pending);
    if let KeyMatch::Complete(msg) = global_match {
        return Resolved::Run(global(state, msg));
    }
    let mut prefix = global_match == KeyMatch::Prefix;
    match state.tab {
        Tab::Configure => match lookup(ConfigureState::bindings(), &pending) {
            KeyMatch::Complete(msg) => return Resolved::Run(configure(state, msg)),
            KeyMatch::Prefix => prefix = true,
            KeyMatch::None => {}
        },
        Tab::Runs => match lookup(RunsState::bindings(), &pending) {
            KeyMatch::Complete(msg) => {
                return Resolved::Run(update(state, Action::Runs(msg)));
            }
            KeyMatch::Prefix => prefix = true,
            KeyMatch::None => {}
        },
        Tab::History | Tab::Compare => {
            let table = if state.tab == Tab::History {
                HistoryState::table_bindings()
            } else {
                HistoryState::compare_bindings()
            };
            match lookup(table, &pending) {
                KeyMatch::Complete(msg) => return Resolved::Run(history(state, msg)),
                KeyMatch::Prefix => prefix = true,
                KeyMatch::None => {}
            }
        }
    }
    if prefix {
        Resolved::Wait
    } else {
        Resolved::Nothing
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::problems::TaskKind;
    use crate::solver::Method;
    use crate::store::RunStatus;
    use crossterm::event::KeyModifiers;

    fn key(c: char) -> Action {
        Action::Key(KeyEvent::new(KeyCode::Char(c), KeyModifiers::NONE))
    }

    fn code(code: KeyCode) -> Action {
        Action::Key(KeyEvent::new(code, KeyModifiers::NONE))
    }

    fn app() -> AppState {
        AppState::new((120, 40))
    }

    fn with_live_run(state: &mut AppState) {
        update(
            state,
            Action::Runs(RunsMsg::Queued {
                ticket: 1,
                labels: vec!["x".into()],
                dataset: "d".into(),
            }),
        );
    }

    #[test]
    fn number_keys_switch_tabs_and_compare_opens_the_comparison() {
        let mut state = app();
        for (c, tab) in [('2', Tab::Runs), ('3', Tab::History), ('1', Tab::Configure)] {
            assert!(update(&mut state, key(c)).is_empty());
            assert_eq!(state.tab, tab);
        }
        update(&mut state, key('4'));
        assert_eq!(state.tab, Tab::Compare);
        let mut expected = HistoryState::default();
        let expected_effects: Vec<Effect> = expected
            .update(HistoryMsg::OpenCompare)
            .into_iter()
            .map(Effect::History)
            .collect();
        assert_eq!(
            update(&mut state, Action::Global(GlobalMsg::Tab(Tab::Compare))),
            expected_effects
        );
    }

    #[test]
    fn quit_asks_only_while_runs_are_live() {
        let mut state = app();
        assert_eq!(update(&mut state, key('q')), vec![Effect::Quit]);
        assert!(state.quitting);

        let mut state = app();
        with_live_run(&mut state);
        assert!(update(&mut state, key('q')).is_empty());
        assert!(state.quit_confirm);
        assert!(update(&mut state, key('n')).is_empty());
        assert!(!state.quit_confirm && !state.quitting);
        update(&mut state, key('q'));
        assert_eq!(update(&mut state, key('y')), vec![Effect::Quit]);
        assert!(state.quitting);
        let mut state = app();
        with_live_run(&mut state);
        update(&mut state, Action::Global(GlobalMsg::Quit));
        assert_eq!(
            update(&mut state, Action::Global(GlobalMsg::Quit)),
            vec![Effect::Quit]
        );
    }

    #[test]
    fn help_toggles_and_any_key_or_esc_closes_it() {
        let mut state = app();
        update(&mut state, key('?'));
        assert!(state.help_open);
        // A key while help is open closes it and does nothing else.
        update(&mut state, key('2'));
        assert!(!state.help_open);
        assert_eq!(state.tab, Tab::Configure);
        update(&mut state, Action::Global(GlobalMsg::Help));
        update(&mut state, Action::Global(GlobalMsg::Back));
        assert!(!state.help_open);
    }

    #[test]
    fn too_small_terminal_ignores_everything_but_quit() {
        let mut state = AppState::new((79, 24));
        assert!(state.too_small());
        update(&mut state, key('2'));
        assert_eq!(state.tab, Tab::Configure);
        update(
            &mut state,
            Action::Resize {
                width: 80,
                height: 24,
            },
        );
        assert!(!state.too_small());
        update(
            &mut state,
            Action::Resize {
                width: 80,
                height: 23,
            },
        );
        assert!(state.too_small());
        assert_eq!(update(&mut state, key('q')), vec![Effect::Quit]);
    }

    #[test]
    fn pending_chords_wait_for_g_g_and_fall_back_to_the_last_chord() {
        let mut state = app();
        update(&mut state, key('j'));
        update(&mut state, key('j'));
        assert_eq!(state.configure.field, 2);
        update(&mut state, key('g'));
        assert_eq!(state.pending.len(), 1);
        update(&mut state, key('g'));
        assert!(state.pending.is_empty());
        assert_eq!(state.configure.field, 0);
        // `g` then `j`: no `g j` binding, so `j` acts alone.
        update(&mut state, key('g'));
        update(&mut state, key('j'));
        assert_eq!(state.configure.field, 1);
        assert!(state.pending.is_empty());
        // Unbound key: nothing happens, nothing stays pending.
        assert!(update(&mut state, key('Z')).is_empty());
        assert!(state.pending.is_empty());
    }

    #[test]
    fn editing_a_task_method_and_submitting_makes_a_submit_effect_and_shows_runs() {
        let mut state = app();
        update(&mut state, code(KeyCode::Tab)); // section list
        assert_eq!(
            state.configure.pane,
            super::super::configure::ConfigurePane::Sections
        );
        update(&mut state, key('j')); // pose
        update(&mut state, code(KeyCode::Tab)); // fields
        update(&mut state, key('j')); // method
        update(&mut state, key('l')); // levenberg-marquardt -> dogleg
        assert_eq!(
            state.configure.config.tasks.get(TaskKind::Pose).method,
            Method::Dogleg
        );
        let effects = update(&mut state, key('r'));
        match effects.as_slice() {
            [Effect::Submit { ticket, submission }] => {
                assert_eq!(*ticket, 1);
                assert_eq!(submission.run_count, 1);
                assert_eq!(submission.config.tasks.pose.method, Method::Dogleg);
            }
            other => panic!("unexpected {other:?}"),
        }
        assert_eq!(state.tab, Tab::Runs);
        assert_eq!(state.next_ticket, 2);
    }

    #[test]
    fn text_prompts_take_every_key_including_digits_and_q() {
        let mut state = app();
        update(&mut state, key('j')); // sensor
        update(&mut state, key('j')); // mode
        update(&mut state, key('j')); // seed
        update(&mut state, code(KeyCode::Enter));
        assert!(state.text_input_active());
        update(&mut state, code(KeyCode::Backspace));
        update(&mut state, key('4'));
        update(&mut state, key('2'));
        update(&mut state, key('q'));
        assert_eq!(state.tab, Tab::Configure);
        assert!(!state.quitting);
        update(&mut state, code(KeyCode::Backspace));
        update(&mut state, code(KeyCode::Enter));
        assert_eq!(state.configure.config.seed, 42);
    }

    #[test]
    fn live_slurm_sweeps_are_polled_on_start_and_every_few_ticks() {
        let mut state = app();
        let effects = update(
            &mut state,
            Action::Startup(Box::new(StartupInfo {
                run_count: 3,
                slurm_sweeps: vec![8],
                ..StartupInfo::default()
            })),
        );
        let poll = Effect::PollSlurm(vec![SlurmPoll {
            sweep_id: 8,
            offsets: Vec::new(),
        }]);
        assert!(effects.contains(&poll), "{effects:?}");
        let polled: Vec<u64> = (1..=2 * SLURM_POLL_TICKS)
            .filter(|_| update(&mut state, Action::Tick).contains(&poll))
            .collect();
        assert_eq!(polled.len(), 2);
    }

    #[test]
    fn startup_offers_the_default_experiment_on_an_empty_database() {
        let mut state = app();
        let effects = update(
            &mut state,
            Action::Startup(Box::new(StartupInfo {
                run_count: 0,
                datasets: vec![PathBuf::from("/d")],
                running: Vec::new(),
                slurm_sweeps: Vec::new(),
                error: None,
            })),
        );
        assert!(state.offer_default);
        assert!(state
            .configure
            .dataset_choices
            .contains(&Some(PathBuf::from("/d"))));
        let mut expected = HistoryState::default();
        let refresh: Vec<Effect> = expected
            .update(HistoryMsg::Refresh)
            .into_iter()
            .map(Effect::History)
            .collect();
        assert_eq!(effects, refresh);
        let effects = update(&mut state, key('d'));
        assert!(
            matches!(effects.as_slice(), [Effect::Submit { submission, .. }]
            if submission.config == crate::experiment::ExperimentConfig::default())
        );
        assert!(!state.offer_default);
    }

    #[test]
    fn ticks_poll_only_attached_live_runs() {
        let mut state = app();
        assert!(update(&mut state, Action::Tick).is_empty());
        update(
            &mut state,
            Action::Runs(RunsMsg::Attached(vec![AttachedRun {
                run_id: 9,
                label: "x".into(),
                dataset: "d".into(),
                status: RunStatus::Running,
                elapsed_s: 1.0,
                heartbeat_age_s: Some(0.5),
                out_dir: None,
                error: None,
                events: Vec::new(),
                progress_offset: 0,
                ground_truth: Vec::new(),
            }])),
        );
        assert_eq!(
            update(&mut state, Action::Tick),
            vec![Effect::PollAttached(vec![AttachedPoll {
                run_id: 9,
                progress_offset: 0
            }])]
        );
    }

    #[test]
    fn a_finished_run_refreshes_the_history() {
        let mut state = app();
        with_live_run(&mut state);
        update(
            &mut state,
            Action::Runs(RunsMsg::Started {
                ticket: 1,
                run_id: 4,
                out_dir: PathBuf::from("/o"),
            }),
        );
        let effects = update(
            &mut state,
            Action::Runs(RunsMsg::Finished {
                run_id: 4,
                status: RunStatus::Done,
                error: None,
            }),
        );
        let mut expected = HistoryState::default();
        let refresh: Vec<Effect> = expected
            .update(HistoryMsg::Refresh)
            .into_iter()
            .map(Effect::History)
            .collect();
        assert_eq!(effects, refresh);
        // Runs keys reach the Runs table on tab 2.
        update(&mut state, key('2'));
        assert_eq!(
            update(&mut state, code(KeyCode::Enter)),
            vec![Effect::Runs(RunsEffect::LoadLog {
                run_id: 4,
                out_dir: Some(PathBuf::from("/o"))
            })]
        );
        update(
            &mut state,
            Action::Runs(RunsMsg::LogLoaded {
                run_id: 4,
                lines: vec![],
            }),
        );
        update(&mut state, code(KeyCode::Esc));
        assert!(state.runs.log.is_none());
    }

    #[test]
    fn configure_effects_pass_through_and_history_messages_reach_history() {
        let mut state = app();
        let effects = update(&mut state, Action::Configure(ConfigureMsg::Load));
        assert!(effects.is_empty());
        update(
            &mut state,
            Action::Configure(ConfigureMsg::Text(TextKey::Char('a'))),
        );
        let effects = update(
            &mut state,
            Action::Configure(ConfigureMsg::Text(TextKey::Submit)),
        );
        assert_eq!(
            effects,
            vec![Effect::Configure(ConfigureEffect::LoadConfig(
                PathBuf::from("a")
            ))]
        );
        let mut expected = HistoryState::default();
        let expected_effects: Vec<Effect> = expected
            .update(HistoryMsg::Refresh)
            .into_iter()
            .map(Effect::History)
            .collect();
        assert_eq!(
            update(&mut state, Action::History(HistoryMsg::Refresh)),
            expected_effects
        );
    }

    #[test]
    fn every_keymap_parses_and_has_no_duplicate_keys_within_a_context() {
        for help in all_help() {
            let mut seen = std::collections::HashSet::new();
            for (keys, _) in &help.entries {
                for spec in keys.split(" / ") {
                    assert!(
                        seen.insert(spec.to_string()),
                        "{} twice in {}",
                        spec,
                        help.context
                    );
                }
            }
        }
        let markdown = keys_markdown();
        assert!(markdown.contains("| global | `q` `Ctrl-c` |"));
        assert!(markdown.contains("| runs | `x` | cancel run |"));
    }
}

#[cfg(test)]
mod readme_tests {
    use super::keys_markdown;

    const BEGIN: &str = "<!-- tui-keys:begin (generated from the keymap; SLAMOPT_UPDATE_README=1 cargo test readme_keys rewrites it) -->\n";
    const END: &str = "<!-- tui-keys:end -->";

    /// The README's keys table is the one generated from the keymap tables.
    #[test]
    fn readme_keys_table_matches_the_keymap() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md");
        let readme = std::fs::read_to_string(&path).expect("README.md readable");
        let generated = keys_markdown();
        let (Some(begin), Some(end)) = (readme.find(BEGIN), readme.find(END)) else {
            panic!("README.md has no `{}` … `{END}` section", BEGIN.trim());
        };
        let current = &readme[begin + BEGIN.len()..end];
        if current != generated && std::env::var_os("SLAMOPT_UPDATE_README").is_some() {
            let updated = format!(
                "{}{generated}{}",
                &readme[..begin + BEGIN.len()],
                &readme[end..]
            );
            std::fs::write(&path, updated).expect("README.md writable");
            return;
        }
        assert_eq!(
            current, generated,
            "README.md keys table differs from the keymap; rerun with SLAMOPT_UPDATE_README=1"
        );
    }
}
