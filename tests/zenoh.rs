//! `fsvd launch --zenoh`: the run's bus on Zenoh for a peer on the PyPI `eclipse-zenoh`
//! package (`tools/zenoh_peer.py`) — every estimate out, with the bytes a log records, and a
//! remote controller's motor commands in, reaching `fsvd estimate` on the wall clock.

mod common;

use common::{assert_one_line_error, fsvd, unique};
use fsvd::messages::topics::{self, AnyMessage, SensorRank};
use fsvd::messages::STATUS_VALID;
use fsvd::recording::McapLog;
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, Stdio};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// `tools/zenoh_peer.py MODE ARGS` started with the generated module beside it, once it says
/// it listens.
fn peer(dir: &Path, args: &[&str]) -> Child {
    let module = fsvd().args(["contract", "--python"]).output().expect("fsvd contract");
    assert!(module.status.success(), "{}", String::from_utf8_lossy(&module.stderr));
    std::fs::write(dir.join("fsvd_contract.py"), &module.stdout).expect("write the module");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut child = Command::new("python3")
        .arg(root.join("tools/zenoh_peer.py"))
        .args(args)
        .env("PYTHONPATH", dir)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run python3 (eclipse-zenoh: pip install -r tools/requirements.txt)");
    let mut first = String::new();
    let stdout = child.stdout.as_mut().expect("stdout");
    let mut reader = BufReader::new(stdout);
    reader.read_line(&mut first).expect("the peer's first line");
    if first.trim() != "listening" {
        let mut err = String::new();
        let _ = child.stderr.take().map(|mut e| e.read_to_string(&mut err));
        panic!("the Zenoh peer did not start: {first} {err}");
    }
    child
}

fn launch(args: &[&str], prefix: &str, out: &Path) -> Value {
    let launched = fsvd()
        .arg("launch")
        .args(args)
        .args(["--json", "--prefix", prefix, "--out"])
        .arg(out)
        .output()
        .expect("run launch");
    assert!(
        launched.status.success(),
        "launch: {}",
        String::from_utf8_lossy(&launched.stderr)
    );
    serde_json::from_slice(&launched.stdout).expect("the launch's JSON summary")
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: a 10 s stepped launch with a Zenoh subscriber"
)]
fn a_zenoh_subscriber_gets_every_estimate_of_a_stepped_run_as_recorded() {
    let dir = tempfile::tempdir().expect("tempdir");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let listener = peer(dir.path(), &["listen", "--endpoint", &endpoint]);
    let out = dir.path().join("stepped.mcap");
    let summary = launch(
        &[
            "--clock",
            "stepped",
            "--duration",
            "10",
            "--zenoh",
            "--zenoh-connect",
            &endpoint,
        ],
        &unique("zenoh-stepped"),
        &out,
    );
    let heard = listener.wait_with_output().expect("the listener");
    assert!(heard.status.success(), "{}", String::from_utf8_lossy(&heard.stderr));
    let report: Value = serde_json::from_slice(&heard.stdout).expect("the listener's JSON");

    let recorded: BTreeMap<u64, (u64, [f64; 3])> = McapLog::open(&out)
        .expect("log")
        .messages()
        .expect("read")
        .into_iter()
        .filter_map(|m| match m.message {
            AnyMessage::Estimate(e) if m.topic == topics::estimate("fsvd") => Some((e.t_valid_ns, (e.seq, e.p_n_m))),
            _ => None,
        })
        .collect();
    let received = report["received"].as_array().expect("received");
    for r in received {
        let t = r["t_valid_ns"].as_u64().expect("t_valid_ns");
        let (seq, p) = recorded
            .get(&t)
            .unwrap_or_else(|| panic!("t = {t} ns: not in the recording"));
        let got: Vec<f64> = r["p_n_m"]
            .as_array()
            .expect("p_n_m")
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        assert_eq!(got, p.to_vec(), "t = {t} ns");
        assert_eq!(r["seq"].as_u64(), Some(*seq), "t = {t} ns");
    }
    let health = &summary["health"]["bridge-zenoh"];
    eprintln!(
        "{} of {} estimates received over Zenoh; bridge health {health}",
        received.len(),
        recorded.len()
    );
    assert!(recorded.len() >= 1000, "{} estimates recorded", recorded.len());
    assert_eq!(report["malformed"].as_array().map(Vec::len), Some(0), "{report}");
    // The bridge never holds the stepped run back, so it may drop; on a loopback it should
    // not, and anything missing must be one it counted.
    let missing = recorded.len() - received.len();
    let drops = health["drops"].as_u64().expect("the bridge's recorded health");
    assert!(
        missing as u64 <= drops,
        "{missing} estimates missing, {drops} drops counted"
    );
    assert_eq!(missing, 0, "{missing} estimates missing ({drops} drops counted)");
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: a 5 s wall launch flown over Zenoh")]
fn a_controller_on_zenoh_drives_the_estimator_through_the_bridge() {
    let dir = tempfile::tempdir().expect("tempdir");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let controller = peer(
        dir.path(),
        &["command", "--endpoint", &endpoint, "--duration", "5", "--garbage"],
    );
    let out = dir.path().join("zenoh-fc.mcap");
    let summary = launch(
        &[
            "--clock",
            "wall",
            "--duration",
            "5",
            "--external-controller",
            "--zenoh",
            "--zenoh-connect",
            &endpoint,
        ],
        &unique("zenoh-fc"),
        &out,
    );
    let flown = controller.wait_with_output().expect("the controller");
    assert!(flown.status.success(), "{}", String::from_utf8_lossy(&flown.stderr));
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
    let last = messages
        .iter()
        .rev()
        .find_map(|m| match m.message {
            AnyMessage::Estimate(e) if m.topic == topics::estimate("fsvd") => Some(e),
            _ => None,
        })
        .expect("estimates");
    assert_eq!(
        last.status, STATUS_VALID,
        "the FSVD predicts from the commands over Zenoh"
    );
    assert_ne!(last.fresh_inputs & (1 << SensorRank::MotorCommand as u32), 0);
    assert!(last.t_valid_ns >= 4_900_000_000);
    // The garbage the peer put first is said once, where it came from, and the run went on.
    let log = std::fs::read_to_string(dir.path().join("bridge-zenoh.log")).expect("the bridge's log");
    assert!(
        log.contains("fsvd/cmd/motor_voltage: a sample of 13 bytes is not a fsvd_msgs/MotorCommand"),
        "{log}"
    );
}

#[test]
fn a_malformed_zenoh_flag_is_one_line_before_any_process_starts() {
    for (flags, says) in [
        (&["--zenoh"][..], "--zenoh-connect ENDPOINT or --zenoh-listen ENDPOINT"),
        (
            &["--zenoh", "--zenoh-connect", "127.0.0.1:7447"][..],
            "--zenoh-connect 127.0.0.1:7447: not a Zenoh endpoint",
        ),
        (
            &[
                "--zenoh",
                "--zenoh-connect",
                "tcp/127.0.0.1:7447",
                "--zenoh-prefix",
                "fsvd/*",
            ][..],
            "--zenoh-prefix fsvd/*",
        ),
    ] {
        let out = fsvd()
            .args(["launch", "--duration", "1"])
            .args(flags)
            .args(["--prefix", &unique("zenoh-flags")])
            .output()
            .expect("run launch");
        assert_one_line_error(&out, says);
    }
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("a port");
    let port = taken.local_addr().expect("address").port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let out = fsvd()
        .args(["launch", "--duration", "1", "--zenoh", "--zenoh-listen", &endpoint])
        .args(["--prefix", &unique("zenoh-port")])
        .output()
        .expect("run launch");
    assert_one_line_error(
        &out,
        &format!("--zenoh-listen {endpoint}: cannot listen on 127.0.0.1:{port}"),
    );
}
