//! Replay, inspection and evaluation of logs (`fsvd replay | inspect | eval`): a stepped
//! replay gives the recorded estimates bit for bit (a fresh launch's, and the committed golden
//! log's), a GNSS outage withholds exactly its window, an aid outage the same samples offline
//! and on the bus, a log written by a program outside
//! fsvd replays and evaluates, and damaged files give errors and partial results, not panics.

mod common;

use common::{assert_same_filter_outputs, fsvd, json_of, unique};
use fsvd::messages::topics::AnyMessage;
use fsvd::recording::replay::ReplayPlan;
use fsvd::recording::McapLog;
use std::path::{Path, PathBuf};

/// The committed golden log: `fsvd launch --clock stepped --duration 4 --seed 1` (README,
/// "Replay and the golden log", says how to regenerate it when a change to the estimates is
/// intended).
fn golden() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/golden-stepped-4s.mcap")
}

fn replay_json(log: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let (log, out) = (log.display().to_string(), out.display().to_string());
    let mut args = vec!["replay", log.as_str(), "--json", "--out", out.as_str()];
    args.extend_from_slice(extra);
    json_of(&args)
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_stepped_replay_gives_the_launch_logs_estimates_bit_for_bit_and_eval_inspect_agree() {
    let dir = tempfile::tempdir().expect("tempdir");
    let recorded = dir.path().join("launch/launch.mcap");
    let (rec, prefix) = (recorded.display().to_string(), unique("replay-src"));
    let launch = json_of(&[
        "launch",
        "--clock",
        "stepped",
        "--seed",
        "2",
        "--duration",
        "40",
        "--prefix",
        &prefix,
        "--json",
        "--out",
        &rec,
    ]);
    let replayed = dir.path().join("replay/replay.mcap");
    let replay = replay_json(&recorded, &replayed, &[]);
    // 40 s × 100 Hz × 2 filters of estimates, and their innovations.
    assert_same_filter_outputs(&recorded, &replayed, 8_000);
    assert_eq!(replay["sequence_gaps"], 0);
    assert_eq!(launch["filters"], replay["filters"], "the replay's summary differs");
    for topic in ["/sensor/imu", "/sensor/gps", "/cmd/motor_voltage", "/truth/state"] {
        assert_eq!(launch["messages"][topic], replay["messages"][topic], "{topic}");
    }
    // `fsvd eval` and `fsvd inspect` give the launch summary's figures from its log.
    let eval = json_of(&["eval", &rec, "--json"]);
    for (filter, figures) in launch["filters"].as_object().expect("filters") {
        for (name, value) in figures.as_object().expect("figures") {
            assert_eq!(&eval["filters"][filter][name], value, "eval {filter}.{name}");
        }
        assert!(eval["filters"][filter]["frac_in_2sigma"].as_f64().expect("frac") > 0.5);
    }
    let inspect = json_of(&["inspect", &rec, "--json"]);
    assert_eq!(inspect["complete"], true);
    assert_eq!(inspect["sequence_gaps"], launch["sequence_gaps"]);
    for (topic, n) in launch["messages"].as_object().expect("messages") {
        assert_eq!(&inspect["topics"][topic]["count"], n, "{topic}");
    }
    let imu_rate = inspect["topics"]["/sensor/imu"]["rate_hz"].as_f64().expect("rate");
    assert!((imu_rate - 100.0).abs() < 0.01, "{imu_rate}");
    assert_eq!(inspect["metadata"]["seed"], "2");
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn the_golden_log_replays_to_its_recorded_estimates() {
    let dir = tempfile::tempdir().expect("tempdir");
    let replayed = dir.path().join("golden-replay.mcap");
    replay_json(&golden(), &replayed, &[]);
    assert_same_filter_outputs(&golden(), &replayed, 2 * 400);
}

fn count(log: &Path, topic: &str, keep: impl Fn(&AnyMessage) -> bool) -> usize {
    let log = McapLog::open(log).expect("open");
    let messages = log.messages().expect("read");
    messages.iter().filter(|m| m.topic == topic && keep(&m.message)).count()
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_gnss_outage_withholds_exactly_the_gps_samples_of_its_window() {
    let dir = tempfile::tempdir().expect("tempdir");
    let replayed = dir.path().join("outage.mcap");
    let summary = replay_json(&golden(), &replayed, &["--gnss-outage", "1:2"]);
    let inside = |m: &AnyMessage| (1_000_000_000..=2_000_000_000).contains(&m.t_valid_ns());
    let all = count(&golden(), "/sensor/gps", |_| true);
    let withheld = count(&golden(), "/sensor/gps", inside);
    assert_eq!(withheld, 5, "4 Hz fixes at 1.00, 1.25, 1.50, 1.75, 2.00 s");
    assert_eq!(summary["messages"]["/sensor/gps"], (all - withheld) as u64);
    assert_eq!(count(&replayed, "/sensor/gps", inside), 0);
    // Everything else is replayed whole.
    assert_eq!(
        count(&replayed, "/sensor/imu", |_| true),
        count(&golden(), "/sensor/imu", |_| true)
    );
}

/// `--aid-outage` withholds the same samples offline (`fsvd sim`, the emulators) and on the bus
/// (`fsvd replay` of the clean run): the GNSS fixes and barometer samples valid in [1, 2) s,
/// the magnetometer's not; both logs say so, and their estimates are the same bits.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn an_aid_outage_withholds_the_same_samples_offline_and_on_the_bus() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = |name: &str| dir.path().join(name).display().to_string();
    let (clean, offline, replayed) = (path("clean.mcap"), path("offline.mcap"), path("replayed.mcap"));
    let sim = [
        "sim",
        "--duration",
        "4",
        "--filters",
        "fsvd,exvd,emvd,ins",
        "--json",
        "--out",
    ];
    json_of(&[&sim[..], &[clean.as_str()]].concat());
    json_of(&[&sim[..], &[offline.as_str(), "--aid-outage", "1:2"]].concat());
    let summary = replay_json(Path::new(&clean), Path::new(&replayed), &["--aid-outage", "1:2"]);
    let inside = |m: &AnyMessage| (1_000_000_000..2_000_000_000).contains(&m.t_valid_ns());
    let (clean, offline, replayed) = (Path::new(&clean), Path::new(&offline), Path::new(&replayed));
    assert_eq!(
        count(clean, "/sensor/gps", inside),
        4,
        "4 Hz fixes at 1.00, 1.25, 1.50, 1.75 s"
    );
    let baro_inside = count(clean, "/sensor/baro", inside);
    assert!(baro_inside > 0);
    for log in [offline, replayed] {
        for topic in ["/sensor/gps", "/sensor/baro"] {
            assert_eq!(count(log, topic, inside), 0, "{topic} in {}", log.display());
            assert_eq!(
                count(log, topic, |_| true),
                count(clean, topic, |_| true) - count(clean, topic, inside),
                "{topic}: only the window's samples are withheld"
            );
        }
        assert_eq!(count(log, "/sensor/mag", inside), count(clean, "/sensor/mag", inside));
        let metadata = McapLog::open(log)
            .expect("open")
            .run_metadata()
            .expect("read")
            .expect("metadata");
        assert_eq!(metadata.get("aid_outages_s").map(String::as_str), Some("1:2"));
    }
    assert_eq!(
        summary["messages"]["/sensor/baro"],
        (count(clean, "/sensor/baro", |_| true) - baro_inside) as u64
    );
    assert_same_filter_outputs(offline, replayed, 4 * 400);
}

/// A log whose filters never started (no fix reached them) is no evaluation: `fsvd eval`
/// says which filter gave no estimate, exits 2, and prints no NaN figures.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn eval_of_a_log_whose_filters_never_started_says_so_and_exits_2() {
    let dir = tempfile::tempdir().expect("tempdir");
    let replayed = dir.path().join("no-fix.mcap");
    let summary = replay_json(&golden(), &replayed, &["--gnss-outage", "0:5"]);
    // The replay's summary says which filter never started and why, in the filter's words.
    assert_eq!(
        summary["never_started"]["ins"], "no GNSS fix with a position yet",
        "{summary}"
    );
    assert!(summary["filters"]["ins"]["init_time_s"].is_null(), "{summary}");
    let file = replayed.to_str().expect("utf-8 path");
    let out = fsvd().args(["eval", file]).output().expect("run fsvd eval");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("no estimate from fsvd (all 401 of its estimates initialising")
            && stderr.contains("ins (all 401 of its estimates initialising: no GNSS fix with a position yet)"),
        "{stderr}"
    );
    assert!(!stderr.contains("NaN"), "no NaN figures: {stderr}");
    let out = fsvd()
        .args(["eval", file, "--json"])
        .output()
        .expect("run fsvd eval --json");
    assert_eq!(out.status.code(), Some(2));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(json["no_estimate"], serde_json::json!(["fsvd", "ins"]));
}

/// Writes the golden log's inputs and truth as an outside program would, with the `mcap`
/// crate directly: no fsvd writer, no metadata record (unless `contract_version` is given),
/// no chunk compression, log time = the time each message is valid for, a topic of its own
/// whose schema the contract does not know, and one of a newer definition of a contract type.
fn write_outside_log(path: &Path, contract_version: Option<&str>) {
    let source = std::fs::read(golden()).expect("read golden");
    let file = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    let mut writer = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .create(file)
        .expect("writer");
    let mut channels = std::collections::HashMap::new();
    for item in mcap::MessageStream::new(&source).expect("stream") {
        let m = item.expect("message");
        let topic = m.channel.topic.clone();
        let wanted = topic.starts_with("/sensor/") || topic.starts_with("/truth/") || topic == "/cmd/motor_voltage";
        if !wanted {
            continue;
        }
        let id = common::copied_channel(&mut writer, &mut channels, &m, "cdr");
        // CDR: 4-byte encapsulation header, then t_valid_ns first (the contract's layout).
        let t_valid = u64::from_le_bytes(m.data[4..12].try_into().expect("t_valid"));
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: m.sequence,
            log_time: t_valid,
            publish_time: t_valid,
        };
        writer.write_to_known_channel(&header, &m.data).expect("write");
    }
    // Another program's topic in the same file: a schema the contract does not have.
    let camera_schema = writer
        .add_schema("vendor_msgs/CameraFrame", "ros2msg", b"uint8[] pixels")
        .expect("schema");
    let camera = writer
        .add_channel(camera_schema, "/camera/front", "cdr", &Default::default())
        .expect("channel");
    for k in 0..10u64 {
        let header = mcap::records::MessageHeader {
            channel_id: camera,
            sequence: k as u32,
            log_time: k * 100_000_000,
            publish_time: k * 100_000_000,
        };
        writer
            .write_to_known_channel(&header, &[0, 1, 0, 0, 7, 7, 7])
            .expect("write");
    }
    // A contract type's name with a definition that has a field this version does not know.
    let newer_schema = writer
        .add_schema("fsvd_msgs/Baro", "ros2msg", b"uint64 t_valid_ns\nfloat64 humidity")
        .expect("schema");
    let newer = writer
        .add_channel(newer_schema, "/sensor/baro_v2", "cdr", &Default::default())
        .expect("channel");
    for k in 0..3u64 {
        let header = mcap::records::MessageHeader {
            channel_id: newer,
            sequence: k as u32,
            log_time: k * 100_000_000,
            publish_time: k * 100_000_000,
        };
        writer
            .write_to_known_channel(&header, &[0, 1, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8])
            .expect("write");
    }
    if let Some(v) = contract_version {
        let metadata = mcap::records::Metadata {
            name: "fsvd.run".to_string(),
            metadata: [("contract_version".to_string(), v.to_string())].into_iter().collect(),
        };
        writer.write_metadata(&metadata).expect("metadata");
    }
    writer.finish().expect("finish");
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_log_written_outside_fsvd_replays_and_evaluates() {
    let dir = tempfile::tempdir().expect("tempdir");
    let outside = dir.path().join("outside.mcap");
    write_outside_log(&outside, None);
    let replayed = dir.path().join("outside-replay.mcap");
    // No configuration and no vehicle: the replay is refused until it is told which.
    let refused = fsvd()
        .args([
            "replay",
            &outside.display().to_string(),
            "--out",
            &replayed.display().to_string(),
        ])
        .output()
        .expect("run fsvd replay");
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains("records no configuration and no vehicle: say which with --vehicle quadrotor or --vehicle car"),
        "{stderr}"
    );
    let summary = replay_json(
        &outside,
        &replayed,
        &["--filters", "fsvd,ins", "--vehicle", "quadrotor"],
    );
    assert_eq!(summary["sequence_gaps"], 0);
    // The same samples, at their valid times: the filters see the same inputs by the same
    // tick, so they give the golden run's estimates.
    assert_same_filter_outputs(&golden(), &replayed, 2 * 400);
    let inspect = json_of(&["inspect", &outside.display().to_string(), "--json"]);
    assert_eq!(inspect["foreign_topics"]["/camera/front"]["count"], 10, "{inspect}");
    assert_eq!(inspect["foreign_topics"]["/sensor/baro_v2"]["count"], 3, "{inspect}");
    assert_eq!(inspect["complete"], true);
    let eval = json_of(&["eval", &replayed.display().to_string(), "--json"]);
    for filter in ["fsvd", "ins"] {
        let p = eval["filters"][filter]["pos_err_mean_m"].as_f64().expect("figure");
        assert!(p.is_finite() && p < 5.0, "{filter}: {p}");
    }
}

#[test]
fn a_log_of_another_contract_version_is_refused_in_one_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("v99.mcap");
    write_outside_log(&path, Some("99"));
    let output = fsvd()
        .args(["replay", &path.display().to_string(), "--out"])
        .arg(dir.path().join("never.mcap"))
        .output()
        .expect("run");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("contract version 99"), "{stderr}");
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_truncated_log_is_inspected_to_its_damage_and_replayed_up_to_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = std::fs::read(golden()).expect("read");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &data[..data.len() * 6 / 10]).expect("write");
    let inspect = json_of(&["inspect", &cut.display().to_string(), "--json"]);
    assert_eq!(inspect["complete"], false);
    assert!(
        inspect["damage"].as_str().expect("damage").contains("damaged"),
        "{inspect}"
    );
    let readable = inspect["messages"].as_u64().expect("count");
    assert!(readable > 1000, "{readable}");
    let replayed = dir.path().join("cut-replay.mcap");
    let summary = replay_json(&cut, &replayed, &[]);
    let estimates = summary["messages"]["/estimate/fsvd"].as_u64().expect("estimates");
    assert!(
        (50..400).contains(&estimates),
        "{estimates} estimates from the readable part"
    );
}

/// Deterministic pseudo-random offsets (a 64-bit LCG): the same damage on every run.
fn offsets(n: usize, len: usize, seed: u64) -> Vec<usize> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (x >> 33) as usize % len
        })
        .collect()
}

#[test]
fn damaged_logs_give_errors_or_partial_reads_never_panics() {
    let data = std::fs::read(golden()).expect("read");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("damaged.mcap");
    let mut cases: Vec<(String, Vec<u8>)> = Vec::new();
    for cut in offsets(40, data.len(), 1) {
        cases.push((format!("cut at {cut}"), data[..cut].to_vec()));
    }
    for at in offsets(60, data.len(), 2) {
        let mut d = data.clone();
        d[at] ^= 0x5a;
        cases.push((format!("byte {at} flipped"), d));
    }
    cases.push(("empty".to_string(), Vec::new()));
    cases.push((
        "not an MCAP file".to_string(),
        b"this is not an mcap file at all".to_vec(),
    ));
    let mut panicked = Vec::new();
    let mut damaged = 0;
    for (what, bytes) in &cases {
        std::fs::write(&path, bytes).expect("write");
        let outcome = std::panic::catch_unwind(|| {
            let log = McapLog::open(&path).expect("open");
            let _ = log.run_metadata();
            let contents = log.read();
            let _ = ReplayPlan::from_log(&log, Default::default());
            !contents.complete()
        });
        match outcome {
            Ok(true) => damaged += 1,
            Ok(false) => {}
            Err(_) => panicked.push(what.clone()),
        }
    }
    assert!(panicked.is_empty(), "readers panicked on: {panicked:?}");
    // Every cut and the two non-files are damage the readers must notice.
    assert!(
        damaged >= 42,
        "only {damaged} of {} damaged files reported",
        cases.len()
    );
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_scaled_replay_keeps_the_recorded_timing_and_gives_the_same_estimates() {
    let dir = tempfile::tempdir().expect("tempdir");
    let replayed = dir.path().join("scaled.mcap");
    let started = std::time::Instant::now();
    let summary = replay_json(&golden(), &replayed, &["--clock", "scaled", "--speed", "2"]);
    let wall = started.elapsed().as_secs_f64();
    // 4 s of log at 2×: the ticks are held to their deadlines, never run ahead of them.
    assert!(wall >= 2.0, "{wall} s");
    eprintln!("4 s log at 2×: {wall:.2} s wall");
    assert_eq!(summary["clock"], "scaled");
    assert_eq!(summary["sequence_gaps"], 0);
    let replayer = &summary["health"]["replay"];
    assert!(replayer["wake_late_max_us"].as_f64().is_some(), "{summary}");
    assert_eq!(replayer["drops"], 0);
    // Nothing lost, nothing late: the same estimates as the stepped run that recorded them.
    assert_same_filter_outputs(&golden(), &replayed, 2 * 400);
    let inspect = json_of(&["inspect", &replayed.display().to_string(), "--json"]);
    assert_eq!(inspect["metadata"]["clock_mode"], "scaled");
}

/// Copies the inputs and truth of `source` up to `until_ns` into `path` as an outside program
/// would (no fsvd writer), with a metadata record of `metadata` where it has any entries.
fn copy_inputs(source: &Path, path: &Path, until_ns: u64, metadata: &[(&str, &str)]) {
    let source = std::fs::read(source).expect("read source");
    let file = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    let mut writer = mcap::WriteOptions::new().create(file).expect("writer");
    if !metadata.is_empty() {
        let record = mcap::records::Metadata {
            name: "fsvd.run".to_string(),
            metadata: metadata.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
        };
        writer.write_metadata(&record).expect("metadata");
    }
    let mut channels = std::collections::HashMap::new();
    for item in mcap::MessageStream::new(&source).expect("stream") {
        let m = item.expect("message");
        let topic = m.channel.topic.clone();
        if !(topic.starts_with("/sensor/") || topic.starts_with("/truth/")) || m.log_time > until_ns {
            continue;
        }
        common::copy_message(&mut writer, &mut channels, &m, "cdr", &m.data);
    }
    writer.finish().expect("finish");
}

/// The first 60 s of the simulated rover (its origin is the built-in one) as an outside
/// program writes it, in `dir`.
fn rover_inputs(dir: &Path) -> PathBuf {
    let sim = dir.join("rover-sim.mcap");
    json_of(&[
        "sim",
        "--scenario",
        "rover-drive-v1",
        "--duration",
        "60",
        "--out",
        &sim.display().to_string(),
        "--json",
    ]);
    sim
}

/// A car's log with no configuration and no vehicle replays with `--vehicle car`: the car's
/// filters on the set without an odometer (it has none), on the car's defaults with a warning,
/// both started and scored against the truth it carries.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_car_log_without_configuration_replays_with_vehicle_car() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bare = dir.path().join("bare.mcap");
    copy_inputs(&rover_inputs(dir.path()), &bare, 60_000_000_000, &[]);
    let out = dir.path().join("replayed.mcap");
    let o = fsvd()
        .args(["replay", &bare.display().to_string(), "--vehicle", "car", "--json"])
        .args(["--out", &out.display().to_string()])
        .output()
        .expect("run fsvd replay");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("records no configuration: running on a car's defaults"),
        "{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    for f in ["navbus", "ins"] {
        let started = summary["filters"][f]["init_time_s"].as_f64().expect("started");
        assert!(started < 35.0, "{f}: started at {started} s: {summary}");
    }
    let eval = json_of(&["eval", &out.display().to_string(), "--json"]);
    for f in ["navbus", "ins"] {
        let hor = eval["filters"][f]["hor_rms_m"].as_f64().expect("scored");
        assert!(hor < 1.0, "{f}: {hor} m");
    }
}

/// A partial configuration (an origin and one accelerometer key, no [sensors.gps])
/// replays with every other key at the car's default and a warning for the
/// sections it leaves out; before, the first missing key (`drift_tau_s`) refused it.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn a_partial_configuration_replays_with_defaults_and_a_warning() {
    let dir = tempfile::tempdir().expect("tempdir");
    let partial = dir.path().join("partial.mcap");
    let config = "[scenario.origin]\nlat_deg = 49.861\nlon_deg = 8.681\nheight_m = 160.0\n\n[sensors.imu.accel]\nnoise = 0.058\n";
    copy_inputs(
        &rover_inputs(dir.path()),
        &partial,
        30_000_000_000,
        &[("contract_version", "2"), ("vehicle", "car"), ("config", config)],
    );
    let out = dir.path().join("replayed.mcap");
    let o = fsvd()
        .args(["replay", &partial.display().to_string(), "--json"])
        .args(["--out", &out.display().to_string()])
        .output()
        .expect("run fsvd replay");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("configuration leaves out [sensors.gps], [sensors.baro], [sensors.mag], [sensors.odometer]: those run on a car's defaults"),
        "{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    assert!(
        summary["filters"]["navbus"]["init_time_s"].as_f64().is_some(),
        "{summary}"
    );
    // The run's configuration: the key given, the rest the car's defaults.
    let run_toml = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.to_string_lossy().ends_with(".run.toml"))
        .expect("the replay's configuration file");
    let cfg = fsvd::config::RunConfig::load(&run_toml).expect("a valid configuration");
    assert_eq!(cfg.sensors.imu.accel.noise, 0.058);
    assert_eq!(cfg.sensors.imu.accel.drift_tau_s, 100.0);
    assert_eq!(cfg.sensors.gps.velocity_sigma_mps, 0.15, "the car's default");
}

/// `src` with its truth made a reference of ≈ 2 Hz (every 450 ms, 3 ms off the ticks, so no
/// sample falls on an estimate's time) and the truth taken out, written as an outside program
/// would; everything else, the estimates too, copied as it is.
fn with_slow_reference(src: &Path, path: &Path) {
    let source = std::fs::read(src).expect("read source");
    let file = std::io::BufWriter::new(std::fs::File::create(path).expect("create"));
    let mut writer = mcap::WriteOptions::new().create(file).expect("writer");
    let summary = mcap::Summary::read(&source).expect("summary").expect("a summary");
    for index in &summary.metadata_indexes {
        let record = mcap::read::metadata(&source, index).expect("metadata");
        writer.write_metadata(&record).expect("metadata");
    }
    let mut channels = std::collections::HashMap::new();
    let mut reference = None;
    let mut next_ns = 3_000_000;
    for item in mcap::MessageStream::new(&source).expect("stream") {
        let m = item.expect("message");
        let topic = m.channel.topic.clone();
        if topic == "/truth/state" {
            let schema = m.channel.schema.as_ref().expect("schema");
            let decoded = AnyMessage::decode(&schema.name, &m.data).expect("truth");
            let AnyMessage::TruthState(t) = decoded else { continue };
            // The truth moves on straight lines between its 10 ms samples: the one before a
            // reference time, moved on by its velocity, is the state there.
            if t.t_valid_ns + 10_000_000 <= next_ns || t.t_valid_ns > next_ns {
                continue;
            }
            let dt = (next_ns - t.t_valid_ns) as f64 * 1e-9;
            let r = AnyMessage::ReferenceState(fsvd::messages::ReferenceState {
                t_valid_ns: next_ns,
                t_pub_ns: next_ns,
                p_n_m: std::array::from_fn(|k| t.p_n_m[k] + t.v_n_mps[k] * dt),
                v_n_mps: t.v_n_mps,
                q_nb: t.q_nb,
                std_p_n_m: [f64::NAN; 3],
                ..Default::default()
            });
            let id = *reference.get_or_insert_with(|| {
                let schema = writer
                    .add_schema(r.schema_name(), "ros2msg", r.schema_text().as_bytes())
                    .expect("schema");
                writer
                    .add_channel(schema, "/reference/state", "cdr", &Default::default())
                    .expect("channel")
            });
            let mut data = Vec::new();
            r.encode_cdr(&mut data);
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence: (next_ns / 450_000_000) as u32,
                log_time: next_ns,
                publish_time: next_ns,
            };
            writer.write_to_known_channel(&header, &data).expect("write");
            next_ns += 450_000_000;
            continue;
        }
        if topic.starts_with("/truth/") {
            continue;
        }
        common::copy_message(&mut writer, &mut channels, &m, "cdr", &m.data);
    }
    writer.finish().expect("finish");
}

/// A reference at ≈ 2 Hz: by default (200 ms) no tick lies between two samples close enough
/// and nothing is scored; with `--reference-gap-ms 500` every tick of the drive is, to the
/// figures against the truth the reference was made from (interpolated between samples of a
/// rover at 0.2–1 m/s). A gap of 0 or beyond 10 s is refused in one line.
#[test]
fn a_slow_reference_is_scored_over_the_whole_drive_with_a_wider_gap() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = dir.path().join("rover.mcap");
    let sim_text = sim.display().to_string();
    json_of(&[
        "sim",
        "--scenario",
        "rover-drive-v1",
        "--duration",
        "60",
        "--filters",
        "navbus,ins",
        "--aiding",
        "ground-no-odometer",
        "--out",
        &sim_text,
        "--json",
    ]);
    let truth = json_of(&["eval", &sim_text, "--json"]);
    let slow = dir.path().join("slow.mcap");
    with_slow_reference(&sim, &slow);
    let slow_text = slow.display().to_string();
    let hor = |v: &serde_json::Value, f: &str| v["filters"][f]["hor_rms_m"].as_f64();
    let narrow = fsvd()
        .args(["eval", &slow_text, "--json"])
        .output()
        .expect("run fsvd eval");
    let narrow: serde_json::Value = serde_json::from_slice(&narrow.stdout).expect("one JSON object");
    assert_eq!(narrow["against"], "reference", "{narrow}");
    let wide = json_of(&["eval", &slow_text, "--json", "--reference-gap-ms", "500"]);
    for f in ["navbus", "ins"] {
        assert_eq!(
            hor(&narrow, f),
            None,
            "{f}: scored across 450 ms gaps by default: {narrow}"
        );
        let (wide, truth) = (hor(&wide, f).expect("scored"), hor(&truth, f).expect("scored"));
        assert!((wide - truth).abs() < 0.1 * truth, "{f}: {wide} m against {truth} m");
    }
    for bad in ["0", "10001", "soon"] {
        let o = fsvd()
            .args(["eval", &slow_text, "--reference-gap-ms", bad])
            .output()
            .expect("run fsvd eval");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{bad} was accepted");
        assert!(stderr.contains("--reference-gap-ms"), "{bad}: {stderr}");
    }
}
