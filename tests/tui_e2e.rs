//! End-to-end test of the terminal UI: the real `slamopt` binary in a tmux pane (its own tmux
//! server socket), driven with `send-keys` and read with `capture-pane`. Start on an empty
//! temporary database, point the dataset at a 40-frame synthetic desk sequence, change the pose
//! task's method, submit, watch the gauge move, submit a second run, see both finished runs in
//! History with their APE, mark them, open Compare. Every wait polls the pane with a timeout.
//!
//! Skips (with a printed reason) when tmux is not installed.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

const BINARY: &str = env!("CARGO_BIN_EXE_slamopt");

/// A tmux server of its own, killed on drop.
struct Tmux {
    socket: String,
    session: String,
}

impl Tmux {
    fn command(&self) -> Command {
        let mut command = Command::new("tmux");
        command.arg("-L").arg(&self.socket);
        command
    }

    fn run(&self, args: &[&str]) -> String {
        let output = self.command().args(args).output().expect("tmux runs");
        assert!(
            output.status.success(),
            "tmux {args:?}: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        String::from_utf8_lossy(&output.stdout).into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", self.session.as_str()];
        args.extend_from_slice(keys);
        self.run(&args);
    }

    fn text(&self, text: &str) {
        self.run(&["send-keys", "-t", &self.session, "-l", text]);
    }

    fn capture(&self) -> String {
        self.run(&["capture-pane", "-p", "-t", &self.session])
    }

    /// Polls the pane until `ready` holds; panics with the last screen after `timeout`.
    fn wait_for(&self, what: &str, timeout: Duration, ready: impl Fn(&str) -> bool) -> String {
        let start = Instant::now();
        loop {
            let screen = self.capture();
            if ready(&screen) {
                return screen;
            }
            assert!(
                start.elapsed() < timeout,
                "timed out after {timeout:?} waiting for {what}; screen:\n{screen}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.command().arg("kill-server").output();
    }
}

fn tmux_available() -> bool {
    Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Every `frame N/40` count on the screen.
fn frame_counts(screen: &str) -> Vec<usize> {
    screen
        .split("frame ")
        .skip(1)
        .filter_map(|rest| {
            let (done, total) = rest.split_once('/')?;
            let total: String = total.chars().take_while(char::is_ascii_digit).collect();
            (total == "40").then(|| done.trim().parse().ok()).flatten()
        })
        .collect()
}

/// Lines of the History table of finished runs that carry a decimal number (the APE column).
fn done_rows_with_numbers(screen: &str) -> usize {
    screen
        .lines()
        .filter(|line| line.contains("done"))
        .filter(|line| {
            line.split_whitespace()
                .any(|token| token.contains('.') && token.parse::<f64>().is_ok_and(|v| v > 0.0))
        })
        .count()
}

fn temp_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("slamopt-tui-e2e-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn synth_desk(dir: &Path) -> PathBuf {
    let out = dir.join("desk");
    let status = Command::new(BINARY)
        .args(["dataset", "synth"])
        .arg(&out)
        .args(["--scene", "desk", "--frames", "40"])
        .output()
        .expect("slamopt dataset synth runs");
    assert!(
        status.status.success(),
        "dataset synth: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    out
}

#[test]
fn configure_submit_watch_history_mark_and_compare() {
    if !tmux_available() {
        println!("skipped: tmux is not installed (apt-get install -y tmux)");
        return;
    }
    let dir = temp_dir();
    let dataset = synth_desk(&dir);
    let db = dir.join("history.sqlite");
    let tmux = Tmux {
        socket: format!("slamopt-e2e-{}", std::process::id()),
        session: "tui".into(),
    };
    let command = format!(
        "env LANG=C.UTF-8 LC_ALL=C.UTF-8 '{BINARY}' --db '{}' 2>'{}'",
        db.display(),
        dir.join("stderr.txt").display()
    );
    tmux.run(&[
        "new-session",
        "-d",
        "-s",
        &tmux.session,
        "-x",
        "120",
        "-y",
        "40",
        &command,
    ]);
    let long = Duration::from_secs(240);
    let short = Duration::from_secs(20);
    tmux.wait_for("the Configure tab", short, |s| {
        s.contains("1 Configure") && s.contains("No runs yet")
    });

    // Dataset: path entry with Tab completion of the folder.
    tmux.keys(&["Enter"]);
    let parent = dataset.parent().expect("parent").display().to_string();
    tmux.text(&format!("{parent}/des"));
    tmux.keys(&["Tab"]);
    tmux.wait_for("path completion", short, |s| {
        s.contains(&format!("{}/", dataset.display()))
    });
    tmux.keys(&["Enter"]);
    tmux.wait_for("the dataset info preview", short, |s| {
        s.contains("40 frames")
    });

    // The pose task's method: section list, down to pose, fields, down to method, next choice.
    tmux.keys(&["Tab", "j", "Tab", "j", "l"]);
    tmux.wait_for("pose method dogleg", short, |s| {
        s.contains("task pose") && s.contains("dogleg") && s.contains("initial_radius")
    });

    // Submit: the Runs tab shows the gauge moving.
    tmux.keys(&["r"]);
    let mut seen = std::collections::BTreeSet::new();
    let start = Instant::now();
    loop {
        let screen = tmux.capture();
        seen.extend(frame_counts(&screen));
        if screen.contains(" done ") {
            break;
        }
        assert!(
            start.elapsed() < long,
            "run did not finish; screen:\n{screen}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let moving: Vec<usize> = seen.iter().copied().filter(|n| *n < 40).collect();
    assert!(
        !moving.is_empty(),
        "the gauge never showed a frame count below 40/40: {seen:?}"
    );
    println!("gauge frame counts seen: {seen:?}");

    // A second run with the default configuration of the form as it is.
    tmux.keys(&["1", "r"]);
    tmux.wait_for("the second run done", long, |s| {
        s.lines().filter(|l| l.contains(" done ")).count() >= 2
    });

    // History: both runs with an APE number.
    tmux.keys(&["3"]);
    let history = tmux.wait_for("two finished runs with APE in History", short, |s| {
        s.contains("APE") && done_rows_with_numbers(s) >= 2
    });
    println!("{history}");

    // Mark both, open Compare.
    tmux.keys(&["g", "g", "Space", "j", "Space"]);
    tmux.keys(&["4"]);
    let compare = tmux.wait_for("Compare of runs 1 and 2", short, |s| {
        s.contains("run 1") && s.contains("run 2")
    });
    println!("{compare}");

    // Quit (no live runs: no confirmation).
    tmux.keys(&["q"]);
    let _ = std::fs::remove_dir_all(&dir);
}
