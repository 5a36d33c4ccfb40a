//! A flight controller that is not fsvd's (`examples/outside_flight_controller.rs`: its own
//! struct layouts from CONTRACT.md, raw iceoryx2) flies — well, holds on the ground — the
//! simulated vehicle from its own process, while `fsvd estimate` estimates from its commands.

mod common;

use common::{fsvd, unique};
use fsvd::messages::topics::{self, AnyMessage, SensorRank};
use fsvd::messages::STATUS_VALID;
use fsvd::recording::McapLog;
use std::path::PathBuf;
use std::process::{Command, Stdio};

fn outside_controller() -> PathBuf {
    // Cargo builds the examples beside the binary for `cargo test`.
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_fsvd"));
    bin.parent()
        .expect("target dir")
        .join("examples/outside_flight_controller")
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: wall clock")]
fn an_outside_flight_controller_drives_the_run_and_the_estimator_through_the_contract() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("outside.mcap");
    let prefix = unique("outside-fc");
    let launch = fsvd()
        .args([
            "launch",
            "--clock",
            "wall",
            "--duration",
            "5",
            "--external-controller",
            "--json",
        ])
        .args(["--prefix", &prefix, "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start launch");
    let controller = Command::new(outside_controller())
        .args([&prefix, "5"])
        .output()
        .expect("run the outside controller (built by cargo test from examples/)");
    let launched = launch.wait_with_output().expect("launch");
    assert!(
        launched.status.success(),
        "launch: {}",
        String::from_utf8_lossy(&launched.stderr)
    );
    assert!(
        controller.status.success(),
        "outside controller: {}",
        String::from_utf8_lossy(&controller.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&launched.stdout).expect("one JSON line");
    assert!(
        summary["processes"].get("control").is_none(),
        "fsvd's controller must not run"
    );

    let messages = McapLog::open(&out).expect("log").messages().expect("read");
    let commands: Vec<_> = messages
        .iter()
        .filter_map(|m| match m.message {
            AnyMessage::MotorCommand(c) if m.topic == topics::MOTOR_COMMAND => Some(c),
            _ => None,
        })
        .collect();
    assert!(commands.len() >= 400, "{} commands recorded", commands.len());
    let foreign = commands.iter().find(|c| c.voltage_v != [3.0; 4] || c.landed != 1);
    assert!(foreign.is_none(), "{foreign:?}");
    let estimates: Vec<_> = messages
        .iter()
        .filter_map(|m| match m.message {
            AnyMessage::Estimate(e) if m.topic == topics::estimate("fsvd") => Some(e),
            _ => None,
        })
        .collect();
    let last = estimates.last().expect("estimates");
    assert_eq!(last.status, STATUS_VALID, "the FSVD predicts from the outside commands");
    assert_ne!(last.fresh_inputs & (1 << SensorRank::MotorCommand as u32), 0);
    assert!(last.t_valid_ns >= 4_900_000_000);
}

/// `fsvd estimate` started alone, with nothing on the bus, says within a second what it waits
/// for and ends cleanly at `--duration`, counted from its start (CONTRACT.md, "Running the
/// estimator alone"), on either clock.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: wall clock")]
fn an_estimator_started_alone_says_what_it_waits_for_and_ends_at_its_duration() {
    alone_on("wall", |first, prefix| {
        first.contains("waiting") && first.contains(&format!("{prefix}/sensor/imu")) && first.contains("/clock")
    });
    alone_on("stepped", |first, _| {
        first.contains("waiting on the stepped clock for sensor-imu") && first.contains("--clock wall")
    });
}

fn alone_on(clock: &str, says: impl Fn(&str, &str) -> bool) {
    use std::io::BufRead;
    let prefix = unique("alone");
    let started = std::time::Instant::now();
    let mut child = fsvd()
        .args(["estimate", "--filter", "ins", "--clock", clock, "--duration", "3"])
        .args(["--prefix", &prefix])
        .stderr(Stdio::piped())
        .spawn()
        .expect("start fsvd estimate");
    let stderr = child.stderr.take().expect("stderr");
    let lines = std::thread::spawn(move || {
        std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
            .map(|l| (started.elapsed(), l))
            .collect::<Vec<_>>()
    });
    let status = child.wait().expect("wait");
    let ended = started.elapsed();
    let lines = lines.join().expect("stderr reader");
    assert!(status.success(), "{status}: {lines:?}");
    let (said_at, first) = lines.first().expect("a line on stderr");
    // Said while there is still time to act on it: the notice comes 0.5 s into the wait, which
    // starts after the process has come up (1.1 s in all on a host at load 7).
    assert!(said_at.as_secs_f64() < 2.0, "first said after {said_at:?}: {first}");
    assert!(says(first, &prefix), "{clock}: {first}");
    assert!(
        (3.0..4.0).contains(&ended.as_secs_f64()),
        "{clock}: ended after {ended:?}: {lines:?}"
    );
}
