//! `slamopt dataset synth` on the command line: success writes the layout; bad options and a
//! non-empty output folder exit with status 2 naming the option or the path.

mod synth_support;

use std::process::Command;

fn slamopt(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_slamopt"))
        .args(args)
        .output()
        .expect("binary runs")
}

#[test]
fn synth_runs_and_rejects_bad_input_with_status_2() {
    let dir = synth_support::fresh_dir("cli");
    let path = dir.to_string_lossy().to_string();
    let ok = slamopt(&[
        "dataset",
        "synth",
        &path,
        "--scene",
        "desk",
        "--frames",
        "2",
        "--no-stereo",
        "--seed",
        "4",
    ]);
    assert!(
        ok.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(
        stdout.contains("wrote 2 frames of desk (seed 4)"),
        "{stdout}"
    );
    assert!(String::from_utf8_lossy(&ok.stderr).contains("rendering frame 2/2"));
    assert_eq!(synth_support::read_list(&dir.join("rgb.txt")).len(), 2);

    // Not empty any more.
    let again = slamopt(&["dataset", "synth", &path, "--frames", "1"]);
    assert_eq!(again.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains(&path) && stderr.contains("not empty"),
        "{stderr}"
    );

    let fresh = synth_support::fresh_dir("cli-bad");
    let fresh_path = fresh.to_string_lossy().to_string();
    for (flag, value, field) in [
        ("--frames", "0", "frames"),
        ("--noise", "-1", "noise"),
        ("--blur", "0", "blur"),
    ] {
        let bad = slamopt(&["dataset", "synth", &fresh_path, &format!("{flag}={value}")]);
        assert_eq!(bad.status.code(), Some(2), "{flag} {value}");
        let stderr = String::from_utf8_lossy(&bad.stderr);
        assert!(
            stderr.contains(&format!("invalid synth option {field}")),
            "{stderr}"
        );
        assert!(!fresh.exists(), "nothing written for bad options");
    }
    // A path that is a file.
    let file = synth_support::fresh_dir("cli-file");
    std::fs::write(&file, "x").expect("temp file");
    let bad = slamopt(&["dataset", "synth", &file.to_string_lossy(), "--frames", "1"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not a folder"));
    let _ = std::fs::remove_file(&file);
    let _ = std::fs::remove_dir_all(&dir);
}
