//! The Foxglove view (#26): a recorded log exported with the view's channels decodes with the
//! PyPI readers alone, one LocationFix per estimate where the estimate was; a live run's bridge
//! serves a real WebSocket client (`tools/foxglove_ws_client.py`, PyPI `websockets`) the
//! advertised well-known schemas and fixes that match the recording; a client that stops
//! reading costs the bus nothing; on the stepped clock the bridge never changes a bit.

mod common;

use common::{assert_same_filter_outputs, fsvd, json_of, unique};
use fsvd::config::RunConfig;
use fsvd::messages::topics::AnyMessage;
use fsvd::models::geodesy::run_frame;
use fsvd::recording::McapLog;
use nalgebra::Vector3;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn golden() -> PathBuf {
    root().join("tests/data/golden-stepped-4s.mcap")
}

/// Every estimate of `filter` in a log, by `t_valid_ns`: its position as latitude, longitude
/// (degrees) and height on the run's frame.
fn recorded_positions(log: &Path, cfg: &RunConfig, filter: &str) -> BTreeMap<u64, [f64; 3]> {
    let frame = run_frame(cfg).0;
    let topic = format!("/estimate/{filter}");
    McapLog::open(log)
        .expect("open log")
        .messages()
        .expect("read log")
        .into_iter()
        .filter(|m| m.topic == topic)
        .filter_map(|m| match m.message {
            AnyMessage::Estimate(e) => {
                let g = frame.to_geodetic(&Vector3::from(e.p_n_m));
                Some((
                    e.t_valid_ns,
                    [g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.height_m],
                ))
            }
            _ => None,
        })
        .collect()
}

/// Asserts that each fix `[stamp_ns, lat, lon, alt]` is the recorded estimate of its time;
/// returns how many were compared.
fn assert_fixes_match(fixes: &[Value], recorded: &BTreeMap<u64, [f64; 3]>) -> usize {
    for f in fixes {
        let t = f[0].as_u64().expect("stamp");
        let Some(p) = recorded.get(&t) else {
            panic!("a fix at t = {t} ns and no estimate of that time in the log")
        };
        let got = [1, 2, 3].map(|i| f[i].as_f64().expect("coordinate"));
        // 1e-9° is 0.1 mm on the ground.
        assert!(
            (got[0] - p[0]).abs() < 1e-9 && (got[1] - p[1]).abs() < 1e-9 && (got[2] - p[2]).abs() < 1e-4,
            "t = {t}: fix {got:?}, recorded estimate {p:?}"
        );
    }
    fixes.len()
}

fn python(args: &[&str]) -> Value {
    let out = Command::new("python3")
        .args(args)
        .current_dir(root())
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("run python3 (pip install -r tools/requirements.txt)");
    assert!(
        out.status.success(),
        "python3 {args:?} (pip install -r tools/requirements.txt?): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

/// The golden log exported: every original message copied, and beside them one LocationFix
/// per estimate (where the estimate was), a pose each, the truth's and the GNSS fixes, the
/// transforms and one error record per estimate, all decoded by the PyPI readers.
#[test]
fn the_golden_log_exported_for_foxglove_decodes_with_the_pypi_readers() {
    let dir = tempfile::tempdir().expect("tempdir");
    let view = dir.path().join("view.mcap");
    let report = json_of(&[
        "export",
        "foxglove",
        &golden().display().to_string(),
        "--out",
        &view.display().to_string(),
        "--json",
    ]);
    let original = McapLog::open(&golden()).expect("golden").messages().expect("read");
    assert_eq!(report["copied"], original.len() as u64, "{report}");
    assert_eq!(report["warnings"], serde_json::json!([]));

    let checked = python(&["tools/check_foxglove_view.py", &view.display().to_string(), "--json"]);
    let channels = &checked["channels"];
    let count = |topic: &str| channels[topic]["count"].as_u64().unwrap_or(0);
    let mut per_topic: BTreeMap<&str, u64> = BTreeMap::new();
    for m in &original {
        *per_topic.entry(m.topic.as_str()).or_default() += 1;
    }
    for (topic, n) in &per_topic {
        assert_eq!(count(topic), *n, "{topic} copied");
        assert_eq!(channels[*topic]["encoding"], "cdr", "{topic}");
    }
    let cfg = RunConfig::builtin("reference-flight-v1").expect("scenario");
    for filter in ["fsvd", "ins"] {
        let estimates = per_topic[format!("/estimate/{filter}").as_str()];
        let fix = format!("/foxglove/fix/{filter}");
        assert_eq!(channels[&fix]["schema"], "foxglove.LocationFix");
        assert_eq!(channels[&fix]["encoding"], "protobuf");
        assert_eq!(count(&fix), estimates, "one LocationFix per estimate");
        assert_eq!(count(&format!("/foxglove/pose/{filter}")), estimates);
        assert_eq!(
            count(&format!("/foxglove/error/{filter}")),
            estimates,
            "the golden log has a truth"
        );
        assert_eq!(channels[format!("/foxglove/error/{filter}")]["encoding"], "json");
        let fixes = checked["fixes"][&fix].as_array().expect("fixes");
        let recorded = recorded_positions(&golden(), &cfg, filter);
        assert_eq!(assert_fixes_match(fixes, &recorded), recorded.len());
    }
    assert_eq!(channels["/foxglove/pose/truth"]["schema"], "foxglove.PoseInFrame");
    assert_eq!(channels["/foxglove/tf"]["schema"], "foxglove.FrameTransform");
    assert_eq!(count("/foxglove/fix/gps"), per_topic["/sensor/gps"]);
    // The truth at 500 Hz shows on the estimates' 100 Hz grid.
    assert_eq!(count("/foxglove/fix/truth"), per_topic["/estimate/fsvd"]);

    // An exported log is not exported again, and the output is never the input.
    let again = fsvd()
        .args(["export", "foxglove"])
        .arg(&view)
        .arg("--out")
        .arg(dir.path().join("twice.mcap"))
        .output()
        .expect("fsvd export");
    common::assert_one_line_error(&again, "already holds the view's channels");
    let onto_itself = fsvd()
        .args(["export", "foxglove"])
        .arg(&view)
        .arg("--out")
        .arg(&view)
        .arg("--force")
        .output()
        .expect("fsvd export");
    common::assert_one_line_error(&onto_itself, "is the input");
}

/// Every topic the layout's panels name is one a run's bridge serves or its export writes: the
/// layout opens either with nothing missing.
#[test]
fn the_foxglove_layout_names_only_channels_the_view_has() {
    let text = std::fs::read_to_string(root().join("docs/foxglove-layout.json")).expect("layout");
    let layout: Value = serde_json::from_str(&text).expect("the layout is JSON");
    assert!(
        layout["configById"].as_object().is_some_and(|p| !p.is_empty()),
        "no panels"
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let view = dir.path().join("view.mcap");
    json_of(&[
        "export",
        "foxglove",
        &golden().display().to_string(),
        "--out",
        &view.display().to_string(),
        "--json",
    ]);
    let checked = python(&["tools/check_foxglove_view.py", &view.display().to_string(), "--json"]);
    let channels: BTreeSet<&str> = checked["channels"]
        .as_object()
        .expect("channels")
        .keys()
        .map(String::as_str)
        .collect();
    let mut named = BTreeSet::new();
    collect_topics(&layout["configById"], &mut named);
    assert!(named.len() >= 6, "{named:?}");
    // The bridge's own health is a live run's: no recorded run of the golden log had one.
    let live_only = ["/health/bridge"];
    let missing: Vec<_> = named
        .iter()
        .filter(|t| !channels.contains(t.as_str()) && !live_only.contains(&t.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "the layout names {missing:?}, which the view does not have"
    );
}

/// Topics a panel configuration names: message paths (`/topic.field`, `/topic{filter}.field`)
/// and topic keys alike.
fn collect_topics(v: &Value, out: &mut BTreeSet<String>) {
    let topic_of = |s: &str| -> Option<String> {
        let s = s.strip_prefix('/').map(|_| s)?;
        let end = s.find(['.', '{', '[']).unwrap_or(s.len());
        Some(s[..end].to_string()).filter(|t| t.len() > 1 && t.matches('/').count() >= 2)
    };
    match v {
        Value::String(s) => out.extend(topic_of(s)),
        Value::Array(a) => a.iter().for_each(|x| collect_topics(x, out)),
        Value::Object(o) => {
            for (k, x) in o {
                out.extend(topic_of(k));
                collect_topics(x, out);
            }
        }
        _ => {}
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// `fsvd launch --clock wall --duration 10 --foxglove --foxglove-port P` with the WebSocket
/// client `client` (its flags) reading it; the launch's summary and the client's report.
fn wall_launch_with_a_client(test: &str, out: &Path, client: &[&str]) -> (Value, Value) {
    let port = free_port().to_string();
    let prefix = unique(test);
    let launch = fsvd()
        .args([
            "launch",
            "--clock",
            "wall",
            "--duration",
            "10",
            "--foxglove",
            "--foxglove-port",
            &port,
        ])
        .args(["--json", "--prefix", &prefix, "--out"])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start launch");
    let mut args = vec!["tools/foxglove_ws_client.py", "--port", &port];
    args.extend_from_slice(client);
    let report = python(&args);
    let launched = launch.wait_with_output().expect("launch");
    let stderr = String::from_utf8_lossy(&launched.stderr);
    assert!(launched.status.success(), "launch: {stderr}");
    let summary: Value = serde_json::from_slice(&launched.stdout).expect("the launch's JSON summary");
    (summary, report)
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 10 s wall-clock launch with a WebSocket client"
)]
fn a_websocket_client_gets_the_well_known_schemas_and_the_recorded_estimates() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("live.mcap");
    let (summary, client) = wall_launch_with_a_client(
        "foxglove-live",
        &out,
        &["--topic", "/foxglove/fix/fsvd", "--seconds", "6"],
    );
    assert_eq!(client["protocol"], "foxglove.sdk.v1", "{}", client["protocol"]);
    let advertised = &client["advertised"];
    for (topic, schema, encoding) in [
        ("/foxglove/fix/fsvd", "foxglove.LocationFix", "protobuf"),
        ("/foxglove/fix/ins", "foxglove.LocationFix", "protobuf"),
        ("/foxglove/fix/gps", "foxglove.LocationFix", "protobuf"),
        ("/foxglove/fix/truth", "foxglove.LocationFix", "protobuf"),
        ("/foxglove/pose/fsvd", "foxglove.PoseInFrame", "protobuf"),
        ("/foxglove/tf", "foxglove.FrameTransform", "protobuf"),
        ("/foxglove/error/fsvd", "fsvd.EstimateError", "json"),
        ("/estimate/fsvd", "fsvd_msgs/Estimate", "cdr"),
        ("/innovation/fsvd", "fsvd_msgs/Innovation", "cdr"),
        ("/health/estimate-fsvd", "fsvd_msgs/Health", "cdr"),
    ] {
        assert_eq!(advertised[topic]["schemaName"], schema, "{topic}: {advertised}");
        assert_eq!(advertised[topic]["encoding"], encoding, "{topic}");
    }
    let fixes = client["fixes"].as_array().expect("fixes");
    let cfg = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let compared = assert_fixes_match(fixes, &recorded_positions(&out, &cfg, "fsvd"));
    // Six seconds at 100 Hz; a loaded machine may delay the client, never the match.
    assert!(compared >= 200, "only {compared} fixes received");
    assert_eq!(summary["sequence_gaps"], 0, "{summary}");
    assert!(
        summary["health"]["bridge"].is_object(),
        "the bridge's health is recorded"
    );
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 10 s wall-clock launch with a stalled WebSocket client"
)]
fn a_client_that_stops_reading_costs_the_bus_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("stalled.mcap");
    let (summary, client) = wall_launch_with_a_client("foxglove-stall", &out, &["--stall", "7"]);
    eprintln!(
        "stalled client: {} messages received, {} estimates of /estimate/fsvd missed; bridge health {}",
        client["received"]
            .as_object()
            .map_or(0, |r| r.values().filter_map(Value::as_u64).sum::<u64>()),
        client["estimate_seq_missing"],
        summary["health"]["bridge"]
    );
    // The viewer lost samples (the SDK dropped its oldest while its socket was full)...
    assert!(
        client["estimate_seq_missing"].as_u64().is_some_and(|n| n > 0),
        "the client was not stalled: {client}"
    );
    // ...and the bus nothing: the recording is whole and no process lost a sample.
    assert_eq!(summary["sequence_gaps"], 0, "{summary}");
    let health = summary["health"].as_object().expect("health");
    for (process, h) in health {
        if process != "bridge" {
            assert_eq!(h["drops"], 0, "{process}: {h}");
        }
    }
    // The bridge reports what it dropped itself (its queue, its bus buffers).
    assert!(health["bridge"]["drops"].is_u64(), "{}", health["bridge"]);
}

/// On the stepped clock a bridge beside a replay never holds it back and never changes it: the
/// golden log replays to its recorded estimates bit for bit with `--foxglove`.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_bridge_beside_a_stepped_replay_changes_no_bit() {
    let dir = tempfile::tempdir().expect("tempdir");
    let replayed = dir.path().join("replayed.mcap");
    let port = free_port().to_string();
    let summary = json_of(&[
        "replay",
        &golden().display().to_string(),
        "--json",
        "--foxglove",
        "--foxglove-port",
        &port,
        "--out",
        &replayed.display().to_string(),
    ]);
    assert!(summary["processes"]["bridge"].is_u64(), "{summary}");
    assert_same_filter_outputs(&golden(), &replayed, 2 * 400);
}
