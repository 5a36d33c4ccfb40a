//! Logs that survive damage: a message or a channel that cannot be decoded is skipped,
//! counted and reported per topic while the rest replays to the end; a log without its
//! summary section (cut, its recorder killed, its writer never finished) still has its
//! configuration; a chunk that cannot be read is skipped.

mod common;

use common::{fsvd, json_of, rewrite_log, run_fsvd, t_valid_of, unique};
use fsvd::messages::topics::AnyMessage;
use fsvd::recording::{McapLog, McapLogWriter, RunMetadata, RunSetup};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

fn path_str(p: &Path) -> String {
    p.display().to_string()
}

/// A 5 s reference flight without filters, recorded by `fsvd sim`.
fn short_flight(dir: &Path) -> std::path::PathBuf {
    let log = dir.join("flight.mcap");
    json_of(&["sim", "--duration", "5", "--json", "--out", &path_str(&log)]);
    log
}

/// Warning lines of a command's stderr that mention `what`.
fn warnings_about<'a>(stderr: &'a str, what: &str) -> Vec<&'a str> {
    stderr
        .lines()
        .filter(|l| l.contains("warning") && l.contains(what))
        .collect()
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn one_malformed_message_is_skipped_and_reported_and_the_log_replays_to_its_end() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intact = short_flight(dir.path());
    let damaged = dir.path().join("short-mag.mcap");
    // The magnetometer sample valid at 1 s, 8 bytes short.
    let mut shortened = 0;
    rewrite_log(&intact, &damaged, &|_| "cdr".to_string(), &mut |topic, data| {
        if topic == "/sensor/mag" && t_valid_of(data) == 1_000_000_000 {
            data.truncate(data.len() - 8);
            shortened += 1;
        }
    });
    assert_eq!(shortened, 1);

    let replayed = dir.path().join("replayed.mcap");
    let (ok, stdout, stderr) = run_fsvd(&["replay", &path_str(&damaged), "--json", "--out", &path_str(&replayed)]);
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON");
    // One line for the topic, naming the count; nothing else is damaged.
    let lines = warnings_about(&stderr, "/sensor/mag");
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(lines[0].contains("1 message"), "{}", lines[0]);
    assert!(!stderr.contains("damaged"), "{stderr}");
    // To the end: 5 s of estimates at 100 Hz, every magnetometer sample but that one.
    for filter in ["fsvd", "ins"] {
        assert_eq!(summary["messages"][format!("/estimate/{filter}")], 501, "{summary}");
    }
    assert_eq!(summary["messages"]["/sensor/mag"], 100, "{summary}");
    assert_eq!(summary["messages"]["/sensor/imu"], 501, "{summary}");

    let inspect = json_of(&["inspect", &path_str(&damaged), "--json"]);
    assert_eq!(inspect["skipped"]["/sensor/mag"]["count"], 1, "{inspect}");
    assert_eq!(inspect["complete"], true, "{inspect}");
    assert_eq!(inspect["topics"]["/sensor/mag"]["count"], 100, "{inspect}");
    assert_eq!(inspect["topics"]["/truth/state"]["count"], 2501, "{inspect}");
    // The independent reader finds the same: one message it cannot decode, the rest read.
    let salvage = std::process::Command::new("python3")
        .args(["tools/salvage_mcap.py", &path_str(&damaged)])
        .output()
        .expect("python3");
    assert!(salvage.status.success(), "{}", String::from_utf8_lossy(&salvage.stderr));
    let salvage: serde_json::Value = serde_json::from_slice(&salvage.stdout).expect("JSON");
    assert_eq!(salvage["skipped"]["/sensor/mag"], 1, "{salvage}");
    assert_eq!(salvage["topics"]["/sensor/mag"], 100, "{salvage}");
    assert_eq!(salvage["complete"], true, "{salvage}");
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_channel_in_another_encoding_is_skipped_and_reported_and_the_rest_replays() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intact = short_flight(dir.path());
    let json_mag = dir.path().join("json-mag.mcap");
    let encoding = |topic: &str| if topic == "/sensor/mag" { "json" } else { "cdr" }.to_string();
    rewrite_log(&intact, &json_mag, &encoding, &mut |topic, data| {
        if topic == "/sensor/mag" {
            *data = format!("{{\"t_valid_ns\": {}}}", t_valid_of(data)).into_bytes();
        }
    });
    let replayed = dir.path().join("replayed.mcap");
    let (ok, stdout, stderr) = run_fsvd(&["replay", &path_str(&json_mag), "--json", "--out", &path_str(&replayed)]);
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON");
    let lines = warnings_about(&stderr, "/sensor/mag");
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(
        lines[0].contains("101 messages") && lines[0].contains("`json`"),
        "{}",
        lines[0]
    );
    assert_eq!(summary["messages"]["/sensor/imu"], 501, "{summary}");
    assert_eq!(summary["messages"]["/estimate/fsvd"], 501, "{summary}");
    assert!(summary["messages"].get("/sensor/mag").is_none(), "{summary}");
}

/// Copies a log through the recorder's own writer up to log time `stop_ns` and never finishes
/// it: what a recorder killed with SIGKILL then leaves behind — the chunks it had flushed, no
/// summary section.
fn write_unfinished(src: &Path, dst: &Path, stop_ns: u64) {
    let source = std::fs::read(src).expect("read");
    let log = McapLog::open(src).expect("open");
    let meta = log.run_metadata().expect("metadata").expect("has metadata");
    let field = |k: &str| meta.get(k).cloned().unwrap_or_default();
    let metadata = RunMetadata {
        seed: field("seed").parse().expect("seed"),
        scenario: field("scenario"),
        config_toml: field("config"),
        clock_mode: field("clock_mode"),
        git_revision: field("git_revision"),
        contract_version: field("contract_version").parse().expect("version"),
        command_line: field("command_line"),
        feedback: meta.get("feedback").cloned(),
        setup: RunSetup::from_record(&meta).expect("run setup"),
    };
    let mut writer = McapLogWriter::create(dst, &metadata).expect("create");
    for item in mcap::MessageStream::new(&source).expect("stream") {
        let m = item.expect("message");
        if m.log_time > stop_ns {
            break;
        }
        let schema = m.channel.schema.as_ref().expect("schema");
        let message = AnyMessage::decode(&schema.name, &m.data).expect("decode");
        writer.write(&m.channel.topic, &message, m.log_time).expect("write");
    }
    // No finish, no drop: nothing after the last flushed chunk reaches the file.
    std::mem::forget(writer);
}

fn figure(summary: &serde_json::Value, filter: &str, key: &str) -> f64 {
    summary["filters"][filter][key]
        .as_f64()
        .unwrap_or_else(|| panic!("no {filter}.{key} in {summary}"))
}

/// The simulated drive's first `duration` seconds, both car filters beside it, by `fsvd sim`.
fn car_log(dir: &Path, duration: &str) -> std::path::PathBuf {
    let log = dir.join(format!("car-{duration}s.mcap"));
    json_of(&[
        "sim",
        "--scenario",
        "config/scenarios/ground-drive-v1.toml",
        "--filters",
        "navbus,ins",
        "--aiding",
        "ground",
        "--duration",
        duration,
        "--json",
        "--out",
        &path_str(&log),
    ]);
    log
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_car_log_cut_by_one_byte_or_never_finished_replays_with_its_own_configuration() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intact = car_log(dir.path(), "15");
    let bytes = std::fs::read(&intact).expect("read");
    let cut = dir.path().join("car-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 1]).expect("write");
    let unfinished = dir.path().join("car-unfinished.mcap");
    write_unfinished(&intact, &unfinished, u64::MAX);
    let killed = dir.path().join("car-killed.mcap");
    write_unfinished(&intact, &killed, 12_500_000_000);

    let replay = |log: &Path, name: &str| {
        let out = dir.path().join(format!("{name}-replay.mcap"));
        let (ok, stdout, stderr) = run_fsvd(&["replay", &path_str(log), "--json", "--out", &path_str(&out)]);
        assert!(ok, "{name}: {stderr}");
        assert!(!stderr.contains("records no configuration"), "{name}: {stderr}");
        let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON");
        assert_eq!(summary["scenario"], "ground-drive-v1", "{name}: {summary}");
        summary
    };
    let whole = replay(&intact, "intact");
    for (name, log) in [
        ("cut by one byte", &cut),
        ("never finished", &unfinished),
        ("killed at 12.5 s", &killed),
    ] {
        let summary = replay(log, name);
        // Against the intact drive of the span the damaged log still holds (its window too).
        let span = summary["duration_s"].as_f64().expect("duration");
        let reference = if (span - 15.0).abs() < 0.1 {
            whole.clone()
        } else {
            let shorter = car_log(dir.path(), &format!("{span}"));
            replay(&shorter, &format!("intact {span} s"))
        };
        for filter in ["navbus", "ins"] {
            for key in ["pos_err_mean_m", "vel_err_mean_mps"] {
                let (got, want) = (figure(&summary, filter, key), figure(&reference, filter, key));
                eprintln!("{name} ({span} s): {filter} {key} {got:.4} (intact {want:.4})");
                assert!(
                    (got - want).abs() <= 0.05 * want,
                    "{name}: {filter} {key} {got} against the intact log's {want}"
                );
            }
        }
    }
    // The unfinished files lost what their writer had not flushed, and say so.
    let intact_count = json_of(&["inspect", &path_str(&intact), "--json"])["messages"].as_u64();
    for log in [&unfinished, &killed] {
        let inspect = json_of(&["inspect", &path_str(log), "--json"]);
        eprintln!(
            "{}: {} of {intact_count:?} messages, to {} s of log",
            log.display(),
            inspect["messages"],
            inspect["end_s"]
        );
        assert!(inspect["messages"].as_u64() < intact_count, "{inspect}");
        assert_eq!(inspect["complete"], false, "{inspect}");
        assert!(inspect["summary_section"].is_null(), "{inspect}");
        assert_eq!(inspect["metadata"]["scenario"], "ground-drive-v1", "{inspect}");
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_launch_log_whose_recorder_was_killed_replays_with_its_own_configuration() {
    let dir = tempfile::tempdir().expect("tempdir");
    let log = dir.path().join("killed.mcap");
    let prefix = unique("killed-recorder");
    let mut launch = fsvd()
        .args([
            "launch",
            "--scenario",
            "tests/fixtures/config/valid-short-noisy.toml",
            "--clock",
            "stepped",
            "--prefix",
            &prefix,
            "--json",
            "--out",
            &path_str(&log),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch");
    let stderr = launch.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    let recorder: i32 = loop {
        let line = lines.next().expect("the launcher names the recorder").expect("line");
        if let Some(pid) = line.strip_prefix("fsvd launch: record pid ") {
            break pid.trim().parse().expect("pid");
        }
    };
    // SIGKILL once a few of its one-second chunks are on disk, well before the 40 s end.
    let started = Instant::now();
    while std::fs::metadata(&log).map(|m| m.len()).unwrap_or(0) < 600_000 {
        assert!(started.elapsed() < Duration::from_secs(60), "the recording never grew");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: kill(2) on the recorder's pid, a child of the launcher we started.
    unsafe {
        libc::kill(recorder, libc::SIGKILL);
    }
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = launch.wait().expect("wait");
    assert!(!status.success(), "the launch survived its recorder: {rest:?}");

    let inspect = json_of(&["inspect", &path_str(&log), "--json"]);
    assert!(inspect["summary_section"].is_null(), "{inspect}");
    assert_eq!(inspect["metadata"]["seed"], "7", "{inspect}");
    let end_s = inspect["end_s"].as_f64().expect("end");
    assert!(end_s > 1.0 && end_s < 39.0, "killed at {end_s} s of log");

    let replayed = dir.path().join("replayed.mcap");
    let (ok, stdout, stderr) = run_fsvd(&["replay", &path_str(&log), "--json", "--out", &path_str(&replayed)]);
    assert!(ok, "{stderr}");
    assert!(!stderr.contains("records no configuration"), "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON");
    assert_eq!(summary["scenario"], "short-noisy", "{summary}");
    assert_eq!(summary["seed"], 7, "{summary}");
    let estimates = summary["messages"]["/estimate/fsvd"].as_f64().expect("estimates");
    assert!(
        (estimates - end_s * 100.0).abs() < 110.0,
        "{estimates} estimates for {end_s} s"
    );
    // The replay ran on the recorded sensors' configuration (10 Hz GPS, not the built-in 4 Hz).
    let recorded = McapLog::open(&replayed)
        .expect("open")
        .run_metadata()
        .expect("meta")
        .expect("has");
    let cfg: fsvd::config::RunConfig = toml::from_str(&recorded["config"]).expect("config");
    assert_eq!(cfg.sensors.gps.rate_hz, 10.0);
}

#[test]
fn a_chunk_that_cannot_be_read_is_skipped_and_the_reading_goes_on() {
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/golden-stepped-4s.mcap");
    let mut bytes = std::fs::read(&golden).expect("read");
    let intact = McapLog::open(&golden).expect("open").read();
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("finished");
    assert!(
        summary.chunk_indexes.len() >= 3,
        "{} chunks",
        summary.chunk_indexes.len()
    );
    let chunk = &summary.chunk_indexes[1];
    let middle = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    bytes[middle] ^= 0x5a;
    let dir = tempfile::tempdir().expect("tempdir");
    let damaged = dir.path().join("flipped.mcap");
    std::fs::write(&damaged, &bytes).expect("write");
    let contents = McapLog::open(&damaged).expect("open").read();
    assert_eq!(contents.lost_chunks.len(), 1, "{:?}", contents.lost_chunks);
    assert!(contents.damage.is_none(), "{:?}", contents.damage);
    // Only that chunk's messages are missing: the last chunk's are there.
    let last = |c: &fsvd::recording::LogContents| c.messages.iter().map(|m| m.log_time_ns).max();
    assert_eq!(last(&contents), last(&intact));
    assert!(contents.messages.len() < intact.messages.len());
    let (_, _, stderr) = run_fsvd(&["inspect", &path_str(&damaged)]);
    assert_eq!(warnings_about(&stderr, "chunk").len(), 1, "{stderr}");
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn every_reader_warns_once_per_topic_when_time_runs_backwards() {
    let dir = tempfile::tempdir().expect("tempdir");
    let intact = dir.path().join("flight.mcap");
    json_of(&[
        "sim",
        "--duration",
        "5",
        "--filters",
        "ins",
        "--json",
        "--out",
        &path_str(&intact),
    ]);
    let reversed = dir.path().join("reversed.mcap");
    // Two IMU samples stamped a second early.
    rewrite_log(&intact, &reversed, &|_| "cdr".to_string(), &mut |topic, data| {
        let t = t_valid_of(data);
        if topic == "/sensor/imu" && (t == 2_000_000_000 || t == 3_000_000_000) {
            data[4..12].copy_from_slice(&(t - 1_000_000_000).to_le_bytes());
        }
    });
    let log = path_str(&reversed);
    for args in [vec!["inspect", log.as_str()], vec!["eval", log.as_str(), "--json"]] {
        let (ok, _, stderr) = run_fsvd(&args);
        assert!(ok, "{args:?}: {stderr}");
        let lines = warnings_about(&stderr, "backwards");
        assert_eq!(lines.len(), 1, "{args:?}: {stderr}");
        assert!(
            lines[0].contains("/sensor/imu") && lines[0].contains("2 times"),
            "{}",
            lines[0]
        );
    }
    let inspect = json_of(&["inspect", &log, "--json"]);
    assert_eq!(inspect["time_reversals"]["/sensor/imu"]["count"], 2, "{inspect}");
    let replayed = dir.path().join("replayed.mcap");
    let (ok, _, stderr) = run_fsvd(&["replay", &log, "--out", &path_str(&replayed)]);
    assert!(ok, "{stderr}");
    assert_eq!(warnings_about(&stderr, "backwards").len(), 1, "{stderr}");
}
