//! The run as separate processes on the bus (`fsvd launch --clock stepped`): the same bits as
//! the offline run, processes really separate, a recorder killed mid-run leaving a readable
//! file, two runs at once not seeing each other, and a participant that stops acking
//! aborting the run with its name. Every launch gets its own service prefix.

mod common;

use common::{assert_same_filter_outputs, fsvd, unique};
use fsvd::messages::topics::AnyMessage;
use fsvd::recording::McapLog;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Each test here is a run of 10 processes, stepped as fast as they go or stopped on purpose;
/// two at once on a 2-core machine starved one's truth past its 4 s ack limit (CI, once), so
/// they take turns.
fn one_run_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static RUN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    // A test that failed holding it leaves it poisoned; the next run is still alone.
    RUN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn launch_json(dir: &Path, name: &str, extra: &[&str]) -> serde_json::Value {
    let out = dir.join(format!("{name}.mcap"));
    let output = fsvd()
        .arg("launch")
        .args(extra)
        .args(["--prefix", &unique(name), "--json", "--out"])
        .arg(&out)
        .output()
        .expect("run fsvd launch");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "launch failed: {}\n{}",
        stdout,
        String::from_utf8_lossy(&output.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "--json must print exactly one line: {stdout}");
    serde_json::from_str(lines[0]).expect("one JSON object")
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn stepped_launch_gives_the_offline_runs_bits_from_separate_processes() {
    let _alone = one_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let offline = dir.path().join("sim.mcap");
    let status = fsvd()
        .args(["sim", "--seed", "1", "--filters", "fsvd,ins", "--out"])
        .arg(&offline)
        .stderr(Stdio::null())
        .status()
        .expect("run fsvd sim");
    assert!(status.success());
    let started = Instant::now();
    let summary = launch_json(dir.path(), "stepped", &["--clock", "stepped", "--seed", "1"]);
    let wall = started.elapsed().as_secs_f64();
    eprintln!("100 s stepped launch: {wall:.1} s wall");

    assert_same_filter_outputs(&offline, Path::new(summary["out"].as_str().expect("out")), 20_000);
    assert_eq!(summary["sequence_gaps"], 0);

    // Really separate processes: one pid per participant in the health topics.
    let log = McapLog::open(Path::new(summary["out"].as_str().expect("out"))).expect("open");
    let mut pids: BTreeMap<String, BTreeSet<u32>> = BTreeMap::new();
    for m in log.messages().expect("read") {
        if let AnyMessage::Health(h) = m.message {
            pids.entry(m.topic.clone()).or_default().insert(h.pid);
        }
    }
    assert_eq!(pids.len(), 10, "{pids:?}");
    let distinct: BTreeSet<u32> = pids.values().flatten().copied().collect();
    assert_eq!(distinct.len(), 10, "{pids:?}");
    assert!(pids.values().all(|p| p.len() == 1));
    assert!(!distinct.contains(&std::process::id()));
}

/// The same with the dissertation's four filters, the ExVD and EmVD each a daemon of its own.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn stepped_launch_of_the_four_filters_gives_the_offline_runs_bits() {
    let _alone = one_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let offline = dir.path().join("sim.mcap");
    let filters = "fsvd,exvd,emvd,ins";
    let status = fsvd()
        .args(["sim", "--seed", "1", "--filters", filters, "--out"])
        .arg(&offline)
        .stderr(Stdio::null())
        .status()
        .expect("run fsvd sim");
    assert!(status.success());
    let summary = launch_json(
        dir.path(),
        "stepped4",
        &["--clock", "stepped", "--seed", "1", "--filters", filters],
    );
    // 4 filters × 10 000 ticks of estimates, and their innovations.
    assert_same_filter_outputs(&offline, Path::new(summary["out"].as_str().expect("out")), 40_000);
    assert_eq!(summary["sequence_gaps"], 0);
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn two_launches_at_once_on_different_prefixes_do_not_cross_talk() {
    let _alone = one_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let (d1, d2) = (dir.path().to_path_buf(), dir.path().to_path_buf());
    let first = std::thread::spawn(move || launch_json(&d1, "first", &["--seed", "3", "--duration", "8"]));
    let second = std::thread::spawn(move || launch_json(&d2, "second", &["--seed", "4", "--duration", "8"]));
    let (a, b) = (first.join().expect("first"), second.join().expect("second"));
    for s in [&a, &b] {
        // 8 s: 801 ticks; the truth at 500 Hz, the IMU at 100 Hz, one estimate per tick.
        assert_eq!(s["messages"]["/truth/state"], 4001, "{s}");
        assert_eq!(s["messages"]["/sensor/imu"], 801);
        assert_eq!(s["messages"]["/estimate/fsvd"], 801);
        assert_eq!(s["sequence_gaps"], 0);
    }
    let truth = |s: &serde_json::Value| -> Vec<[f64; 3]> {
        let log = McapLog::open(Path::new(s["out"].as_str().expect("out"))).expect("open");
        log.messages()
            .expect("read")
            .into_iter()
            .filter_map(|m| match m.message {
                AnyMessage::Imu(i) => Some(i.accel_b_mps2),
                _ => None,
            })
            .collect()
    };
    assert_ne!(truth(&a), truth(&b), "different seeds must give different IMU samples");
}

/// Starts a launch in the background and returns it with the pid of every process it names.
fn launch_background(dir: &Path, name: &str, extra: &[&str]) -> (std::process::Child, BTreeMap<String, u32>, PathBuf) {
    launch_background_on(dir, name, &unique(name), extra)
}

fn launch_background_on(
    dir: &Path,
    name: &str,
    prefix: &str,
    extra: &[&str],
) -> (std::process::Child, BTreeMap<String, u32>, PathBuf) {
    let out = dir.join(format!("{name}.mcap"));
    let mut child = fsvd()
        .arg("launch")
        .args(extra)
        .args(["--prefix", prefix, "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn launch");
    let stderr = child.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    let mut pids = BTreeMap::new();
    while pids.len() < 10 {
        let line = lines.next().expect("launch output").expect("line");
        if let Some(rest) = line.strip_prefix("fsvd launch: ") {
            let parts: Vec<&str> = rest.split(' ').collect();
            if parts.len() == 3 && parts[1] == "pid" {
                pids.insert(parts[0].to_string(), parts[2].parse().expect("pid"));
            }
        }
    }
    // Keep draining so the launcher never blocks on a full pipe.
    std::thread::spawn(move || lines.map_while(Result::ok).for_each(drop));
    (child, pids, out)
}

/// A second launch on a prefix in use is refused before any of its participants joins a
/// service, and so is an estimator started by hand there: the first run's recording holds its
/// own run only (a second launch's recorder used to join it and log the first run's samples).
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_prefix_in_use_is_refused_before_anything_joins_it() {
    let _alone = one_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let prefix = unique("claimed");
    let (mut first, pids, out) =
        launch_background_on(dir.path(), "first", &prefix, &["--clock", "stepped", "--seed", "1"]);
    let holder = format!("prefix `{prefix}` is in use by pid {}", first.id());
    let second_out = dir.path().join("second.mcap");
    let second = fsvd()
        .args([
            "launch",
            "--clock",
            "stepped",
            "--seed",
            "2",
            "--duration",
            "5",
            "--prefix",
            &prefix,
            "--out",
        ])
        .arg(&second_out)
        .output()
        .expect("second launch");
    common::assert_one_line_error(&second, &holder);
    assert!(!second_out.exists(), "the refused launch wrote a recording");
    let by_hand = fsvd()
        .args([
            "estimate", "--filter", "fsvd", "--clock", "stepped", "--prefix", &prefix,
        ])
        .output()
        .expect("estimator by hand");
    let stderr = String::from_utf8_lossy(&by_hand.stderr);
    assert!(!by_hand.status.success() && stderr.contains(&holder), "{stderr}");

    assert!(wait_with_timeout(&mut first, Duration::from_secs(120)).success());
    let log = McapLog::open(&out).expect("open");
    let meta = log.run_metadata().expect("metadata").expect("has run metadata");
    let config = fsvd::config::RunConfig::from_recorded("recorded", &meta["config"]).expect("configuration");
    assert_eq!(config.scenario.seed, 1);
    let ours: BTreeSet<u32> = pids.values().copied().collect();
    for m in log.messages().expect("read") {
        if let AnyMessage::Health(h) = m.message {
            assert!(
                ours.contains(&h.pid),
                "{}: pid {} is not the first run's",
                m.topic,
                h.pid
            );
        }
    }
}

fn wait_with_timeout(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status;
        }
        assert!(started.elapsed() < limit, "launch did not end within {limit:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_recorder_killed_mid_run_leaves_a_file_an_independent_reader_reads_to_its_last_chunk() {
    let _alone = one_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut child, pids, out) = launch_background(dir.path(), "killed", &["--seed", "2"]);
    // Let a few seconds of run time be recorded, then kill the recorder outright.
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY: kill(2) on a pid the launcher reported for its recorder child.
    unsafe {
        libc::kill(pids["record"] as libc::pid_t, libc::SIGKILL);
    }
    let status = wait_with_timeout(&mut child, Duration::from_secs(30));
    assert!(
        !status.success(),
        "the recorder is critical: its death must fail the run"
    );
    let output = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tools/salvage_mcap.py"))
        .arg(&out)
        .output()
        .expect("python3");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("json");
    assert_eq!(report["complete"], false, "{report}");
    let truth = report["topics"]["/truth/state"].as_u64().unwrap_or(0);
    let last_s = report["last_t_valid_ns"].as_u64().unwrap_or(0) as f64 * 1e-9;
    eprintln!(
        "salvaged: {truth} truth samples up to t = {last_s:.2} s ({})",
        report["ended"]
    );
    assert!(truth > 500 && last_s >= 1.0, "{report}");
    assert!(
        report["topics"]["/estimate/fsvd"].as_u64().unwrap_or(0) > 100,
        "{report}"
    );
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_participant_that_stops_acking_aborts_the_run_with_its_name() {
    let _alone = one_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("stalled.mcap");
    let mut child = fsvd()
        .args([
            "launch",
            "--seed",
            "5",
            "--ack-timeout",
            "2",
            "--prefix",
            &unique("stalled"),
            "--out",
        ])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn launch");
    let mut lines = BufReader::new(child.stderr.take().expect("stderr")).lines();
    let mut gps = None;
    let mut seen = Vec::new();
    for line in lines.by_ref() {
        let line = line.expect("line");
        if let Some(pid) = line.strip_prefix("fsvd launch: sensor-gps pid ") {
            gps = pid.trim().parse::<i32>().ok();
        }
        seen.push(line);
        if seen.iter().any(|l| l.starts_with("fsvd launch: record pid")) {
            break;
        }
    }
    let gps = gps.expect("gps pid");
    std::thread::sleep(Duration::from_millis(1000));
    // SAFETY: kill(2) on the pid the launcher reported for its GPS emulator.
    unsafe {
        libc::kill(gps, libc::SIGSTOP);
    }
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = wait_with_timeout(&mut child, Duration::from_secs(30));
    // SAFETY: as above; the launcher has already killed it, this only avoids a stopped orphan.
    unsafe {
        libc::kill(gps, libc::SIGKILL);
    }
    let text = rest.join("\n");
    assert!(!status.success(), "{text}");
    assert!(
        text.contains("`sensor-gps` did not ack"),
        "the abort must name the stalled participant:\n{text}"
    );
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn sigterm_to_the_launcher_stops_every_process_cleanly_and_closes_the_recording() {
    let _alone = one_run_at_a_time();
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut child, pids, out) = launch_background(dir.path(), "sigterm", &["--seed", "6"]);
    std::thread::sleep(Duration::from_millis(2000));
    // SAFETY: kill(2) on the launcher we spawned.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    let status = wait_with_timeout(&mut child, Duration::from_secs(20));
    assert!(!status.success(), "an interrupted run is not a successful one");
    for (name, pid) in &pids {
        // SAFETY: signal 0 only asks whether the process exists.
        let alive = unsafe { libc::kill(*pid as libc::pid_t, 0) } == 0;
        assert!(!alive, "{name} (pid {pid}) survived the launcher");
    }
    let output = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tools/salvage_mcap.py"))
        .arg(&out)
        .output()
        .expect("python3");
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("json");
    assert_eq!(
        report["complete"], true,
        "the recorder must close its file on SIGTERM: {report}"
    );
    assert!(
        report["topics"]["/estimate/fsvd"].as_u64().unwrap_or(0) > 10,
        "{report}"
    );
}
