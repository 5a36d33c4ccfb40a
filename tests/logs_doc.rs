//! LOGS.md is held to the code: its schema texts are the contract's, and its worked example
//! (a drive written by the PyPI `mcap` writer) runs and replays.

mod common;

use common::json_of;
use fsvd::messages::topics::AnyMessage;
use std::path::Path;

fn logs_md() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("LOGS.md")).expect("LOGS.md")
}

/// The fenced blocks of `doc` whose info string is `lang`, in order.
fn blocks<'a>(doc: &'a str, lang: &str) -> Vec<(&'a str, String)> {
    let mut out = Vec::new();
    let mut lines = doc.lines();
    while let Some(line) = lines.next() {
        let Some(info) = line.strip_prefix("```") else { continue };
        let body: Vec<&str> = lines.by_ref().take_while(|l| !l.starts_with("```")).collect();
        if info.starts_with(lang) {
            out.push((info, body.iter().map(|l| format!("{l}\n")).collect()));
        }
    }
    out
}

#[test]
fn the_schema_texts_logs_md_gives_are_the_contracts() {
    let doc = logs_md();
    let schemas = blocks(&doc, "fsvd_msgs/");
    assert!(schemas.len() >= 8, "{} schema blocks", schemas.len());
    for (name, text) in schemas {
        let code = AnyMessage::contract_schema_text(name).unwrap_or_else(|| panic!("{name} is no contract schema"));
        assert_eq!(text, code, "{name}");
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: runs Python, replays through the bus")]
fn the_worked_example_writes_a_drive_that_replays_and_scores() {
    let doc = logs_md();
    let python = blocks(&doc, "python");
    assert_eq!(python.len(), 1, "one Python block in LOGS.md");
    let dir = tempfile::tempdir().expect("tempdir");
    let script = dir.path().join("write_drive.py");
    std::fs::write(&script, &python[0].1).expect("write");
    let drive = dir.path().join("drive.mcap");
    let o = std::process::Command::new("python3")
        .arg(&script)
        .arg(&drive)
        .output()
        .expect("run python3 (pip install -r tools/requirements.txt)");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let scored = dir.path().join("scored.mcap");
    let replay = json_of(&[
        "replay",
        drive.to_str().expect("path"),
        "--out",
        scored.to_str().expect("path"),
        "--json",
    ]);
    assert_eq!(replay["sequence_gaps"], 0, "{replay}");
    let eval = json_of(&[
        "eval",
        scored.to_str().expect("path"),
        "--against",
        "reference",
        "--json",
    ]);
    for f in ["navbus", "ins"] {
        let e = &eval["filters"][f];
        let hor = e["hor_rms_m"].as_f64().unwrap_or(f64::NAN);
        let heading = e["heading_rms_deg"].as_f64().unwrap_or(f64::NAN);
        eprintln!("{f}: horizontal RMS {hor:.3} m, heading RMS {heading:.3}°");
        // Perfect sensors but for the fixes' rounding: the filters follow the reference.
        assert!(hor < 0.5 && heading < 1.0, "{f}: {e}");
    }
}
