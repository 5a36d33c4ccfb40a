//! `fsvd eval --json` of fixed logs against stored copies, byte for byte: the committed golden
//! log, and the comma2k19 drive imported and replayed (with and without a GNSS outage), so a
//! change that moves evaluation code (or its figures) shows here. When a change is meant to
//! move them, write the copies anew (README, "The golden log").

mod common;

use common::{fsvd, json_of, run_fsvd};
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Asserts that `fsvd eval LOG --json` prints the stored copy `tests/golden/<stored>` with
/// this invocation's `file` and (empty) `plots` put back, byte for byte: the same keys in the
/// same (sorted) order and the same values.
fn assert_eval_is_the_stored_copy(log: &Path, stored: &str) {
    let file = log.to_str().expect("utf-8 path");
    let (ok, stdout, stderr) = run_fsvd(&["eval", file, "--json"]);
    assert!(ok, "fsvd eval {file} failed: {stderr}");
    assert_eq!(
        stdout.lines().count(),
        1,
        "--json must print exactly one line: {stdout}"
    );
    let copy = std::fs::read_to_string(root().join("tests/golden").join(stored)).expect("stored copy");
    let mut expected: serde_json::Value = serde_json::from_str(&copy).expect("stored copy is JSON");
    let fields = expected.as_object_mut().expect("the stored copy is an object");
    // Where the file lies and where plots went depend on the invocation, not the figures.
    fields.insert("file".into(), file.into());
    fields.insert("plots".into(), serde_json::json!([]));
    // serde_json's maps keep their keys sorted, and floats print as the shortest text that
    // reads back to the same bits: this is the stored output's exact text.
    assert_eq!(
        stdout.trim_end(),
        expected.to_string(),
        "fsvd eval --json of {file} differs from its stored copy {stored}"
    );
}

#[test]
fn eval_of_the_golden_log_matches_its_stored_copy() {
    assert_eval_is_the_stored_copy(
        &root().join("tests/data/golden-stepped-4s.mcap"),
        "eval-golden-stepped-4s.json",
    );
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn eval_of_the_comma2k19_replays_matches_their_stored_copies() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = |name: &str| -> PathBuf { dir.path().join(name) };
    let text = |p: &Path| p.to_str().expect("utf-8 path").to_string();
    let (drive, scored, outage) = (path("drive.mcap"), path("scored.mcap"), path("outage.mcap"));
    let data = root().join("tests/data/comma2k19-example1");
    let import = fsvd()
        .args(["import", "comma2k19", &text(&data), "--out", &text(&drive)])
        .output()
        .expect("run fsvd import");
    assert!(import.status.success(), "{}", String::from_utf8_lossy(&import.stderr));
    // A car's log replays with the car's filters and aiding set by default.
    json_of(&["replay", &text(&drive), "--out", &text(&scored), "--json"]);
    assert_eval_is_the_stored_copy(&scored, "eval-comma2k19-replay.json");
    json_of(&[
        "replay",
        &text(&drive),
        "--gnss-outage",
        "20:40",
        "--out",
        &text(&outage),
        "--json",
    ]);
    assert_eval_is_the_stored_copy(&outage, "eval-comma2k19-replay-outage-20-40.json");
}
