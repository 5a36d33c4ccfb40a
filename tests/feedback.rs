//! `--feedback` as a user meets it: it reaches the controller, the filter list and the log's
//! metadata, is refused where it cannot apply, and the Monte Carlo reports what the vehicle
//! flew on, how it tracked the demand and which runs crashed.

mod common;

use common::{assert_one_line_error, assert_same_filter_outputs, filter_outputs, fsvd, json_of, unique};
use fsvd::config::RunConfig;
use fsvd::recording::McapLog;
use std::path::Path;

fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn the_feedback_reaches_the_logs_metadata_and_its_filter_runs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("ins.mcap");
    let summary = json_of(&[
        "sim",
        "--feedback",
        "ins",
        "--duration",
        "5",
        "--json",
        "--out",
        path_str(&out),
    ]);
    assert_eq!(summary["feedback"], "ins");
    let log = McapLog::open(&out).expect("open");
    let meta = log.run_metadata().expect("metadata").expect("has run metadata");
    assert_eq!(meta.get("feedback").map(String::as_str), Some("ins"), "{meta:?}");
    let recorded = RunConfig::from_recorded("recorded", &meta["config"]).expect("recorded configuration");
    assert_eq!(recorded.controller.feedback, "ins");
    // No --filters: the filter flown on joined the run.
    let messages = log.messages().expect("read");
    assert!(messages.iter().any(|m| m.topic == "/estimate/ins"), "no INS estimate");
}

#[test]
fn feedback_with_an_external_controller_is_refused_before_any_child_starts() {
    let out = fsvd()
        .args([
            "launch",
            "--clock",
            "wall",
            "--external-controller",
            "--feedback",
            "fsvd",
        ])
        .args(["--prefix", &unique("feedback-external")])
        .output()
        .expect("run fsvd launch");
    assert_one_line_error(&out, "with --external-controller");
}

#[test]
fn feedback_on_a_car_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("car.mcap");
    let run = fsvd()
        .args([
            "sim",
            "--scenario",
            "config/scenarios/ground-drive-v1.toml",
            "--feedback",
            "ins",
        ])
        .args(["--out", path_str(&out)])
        .output()
        .expect("run fsvd sim");
    assert_one_line_error(&run, "has no flight controller");
}

/// The launcher hands `--feedback` to the controller process and adds the filter: the
/// stepped run gives the offline run's bits, which differ from truth feedback's once the
/// vehicle flies (take-off at 25 s).
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_stepped_launch_flies_on_the_feedback_it_is_given() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = |name: &str, feedback: &str| {
        let out = dir.path().join(format!("{name}.mcap"));
        json_of(&[
            "sim",
            "--duration",
            "27",
            "--filters",
            "ins",
            "--feedback",
            feedback,
            "--json",
            "--out",
            path_str(&out),
        ]);
        out
    };
    let on_fsvd = sim("sim-fsvd", "fsvd");
    let on_truth = sim("sim-truth", "truth");
    let launched = dir.path().join("launch.mcap");
    let summary = json_of(&[
        "launch",
        "--clock",
        "stepped",
        "--duration",
        "27",
        "--filters",
        "ins",
        "--feedback",
        "fsvd",
        "--prefix",
        &unique("feedback-launch"),
        "--json",
        "--out",
        path_str(&launched),
    ]);
    assert!(summary["filters"].get("fsvd").is_some(), "fsvd not added: {summary}");
    assert_same_filter_outputs(&on_fsvd, &launched, 2 * 2700);
    assert!(
        filter_outputs(&on_truth) != filter_outputs(&launched),
        "truth feedback gave the same estimates: the test cannot see the feedback"
    );
    let meta = McapLog::open(&launched)
        .expect("open")
        .run_metadata()
        .expect("metadata")
        .expect("has run metadata");
    assert_eq!(meta.get("feedback").map(String::as_str), Some("fsvd"), "{meta:?}");
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: Monte Carlo")]
fn monte_carlo_reports_the_feedback_the_crashes_and_the_tracking() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mc = |feedback: &str| {
        let out = dir.path().join(feedback);
        let json = json_of(&[
            "montecarlo",
            "--runs",
            "2",
            "--filters",
            "ins",
            "--feedback",
            feedback,
            "--json",
            "--out",
            path_str(&out),
        ]);
        (json, out)
    };
    let (on_ins, out) = mc("ins");
    assert_eq!(on_ins["feedback"], "ins");
    let crashed = on_ins["crashed_runs"].as_u64().expect("crashed_runs");
    assert!(crashed <= 2);
    assert_eq!(on_ins["crashed_seeds"].as_array().map(Vec::len), Some(crashed as usize));
    let mean = on_ins["track_err_mean_m"].as_f64().expect("track_err_mean_m");
    let max = on_ins["track_err_max_m"].as_f64().expect("track_err_max_m");
    assert!(mean > 0.0 && max >= mean, "{mean} / {max}");
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary.json")).expect("JSON");
    assert_eq!(file["crashed_runs"], on_ins["crashed_runs"]);
    let markdown = std::fs::read_to_string(out.join("summary.md")).expect("summary.md");
    assert!(
        markdown.contains("Flown on `ins`") && markdown.contains("Crashed runs"),
        "{markdown}"
    );
    let runs = std::fs::read_to_string(out.join("runs.csv")).expect("runs.csv");
    let rows: Vec<&str> = runs.lines().collect();
    assert_eq!(rows.len(), 3, "{runs}");
    assert!(
        rows[0].starts_with("seed,crashed,")
            && rows[0].contains("track_err_mean_m")
            && rows[0].contains("ins.pos_err_mean_m"),
        "{runs}"
    );
    assert!(rows[1].starts_with("1,") && rows[2].starts_with("2,"), "{runs}");
    // The INS is ≈ 1.5 m off: flown on it, the truth tracks the demand worse than on truth.
    let (on_truth, _) = mc("truth");
    assert_eq!(on_truth["feedback"], "truth");
    let truth_mean = on_truth["track_err_mean_m"].as_f64().expect("track_err_mean_m");
    assert!(
        truth_mean < mean,
        "truth feedback {truth_mean} m, INS feedback {mean} m"
    );
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: Monte Carlo")]
fn a_car_has_no_feedback_crash_or_tracking_figures() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("car");
    let json = json_of(&[
        "montecarlo",
        "--runs",
        "1",
        "--scenario",
        "config/scenarios/ground-drive-v1.toml",
        "--filters",
        "ins",
        "--aiding",
        "ground",
        "--json",
        "--out",
        path_str(&out),
    ]);
    for key in ["feedback", "crashed_runs", "track_err_mean_m", "track_err_max_m"] {
        assert!(json[key].is_null(), "{key}: {}", json[key]);
    }
}

#[test]
fn takeoff_landing_v1_flies_through_both_touch_downs_on_truth() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("tl.mcap");
    let summary = json_of(&[
        "sim",
        "--scenario",
        "takeoff-landing-v1",
        "--json",
        "--out",
        path_str(&out),
    ]);
    assert_eq!(summary["duration_s"], 130.0);
    let tracking = &summary["tracking"];
    assert_eq!(tracking["crashed"], false, "{tracking}");
    let mean = tracking["track_err_mean_m"].as_f64().expect("track_err_mean_m");
    assert!(mean < 0.5, "{tracking}");
}
