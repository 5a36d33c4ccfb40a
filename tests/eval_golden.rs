//! `fsvd eval --json` of the committed golden log against a stored copy: the same keys and the
//! same values, so a change that moves evaluation code (or its figures) shows here. When a
//! change is meant to move them, regenerate the copy (README, "The golden log").

mod common;

use common::json_of;
use std::path::Path;

#[test]
fn eval_of_the_golden_log_matches_its_stored_copy() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let log = root.join("tests/data/golden-stepped-4s.mcap");
    let mut got = json_of(&["eval", log.to_str().expect("utf-8 path"), "--json"]);
    // Where the file lies and where plots went depend on the invocation, not the figures.
    if let Some(fields) = got.as_object_mut() {
        fields.remove("file");
        fields.remove("plots");
    }
    let stored = std::fs::read_to_string(root.join("tests/golden/eval-golden-stepped-4s.json")).expect("stored copy");
    let stored: serde_json::Value = serde_json::from_str(&stored).expect("stored copy is JSON");
    assert_eq!(
        got, stored,
        "fsvd eval --json of the golden log differs from its stored copy"
    );
}
