//! A flight controller in Python (`examples/python_flight_controller.py`), built on the module
//! `fsvd contract --python` generates and the PyPI `iceoryx2` package alone, flies the
//! simulated vehicle of `fsvd launch --clock wall --external-controller` on the INS estimate:
//! a take-off to 5 m and a hover there.

mod common;

use common::{fsvd, unique};
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::{STATUS_INITIALISING, STATUS_INVALID};
use fsvd::recording::McapLog;
use std::path::Path;
use std::process::{Command, Stdio};

/// The run's length, and the hover window the truth must hold its height in: the example
/// takes off at 3 s and climbs for 6 s.
const RUN_S: &str = "25";
const HOVER_FROM_S: f64 = 12.0;
const HOVER_FOR_S: f64 = 10.0;
const HEIGHT_M: f64 = 5.0;
const TOLERANCE_M: f64 = 1.0;

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: wall clock, 25 s of flight")]
fn a_python_controller_on_the_generated_bindings_takes_off_and_hovers_on_the_ins_estimate() {
    let dir = tempfile::tempdir().expect("tempdir");
    let module = fsvd().args(["contract", "--python"]).output().expect("fsvd contract");
    assert!(module.status.success(), "{}", String::from_utf8_lossy(&module.stderr));
    std::fs::write(dir.path().join("fsvd_contract.py"), &module.stdout).expect("write the module");

    let out = dir.path().join("python.mcap");
    let prefix = unique("python-fc");
    let launch = fsvd()
        .args(["launch", "--clock", "wall", "--external-controller", "--json"])
        .args(["--duration", RUN_S, "--prefix", &prefix, "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start launch");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let controller = Command::new("python3")
        .arg(root.join("examples/python_flight_controller.py"))
        .args(["--prefix", &prefix, "--duration", RUN_S, "--estimate", "/estimate/ins"])
        .arg("--vehicle")
        .arg(root.join("config/vehicles/quadrotor.toml"))
        .env("PYTHONPATH", dir.path())
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("run python3 (the iceoryx2 package: pip install -r tools/requirements.txt)");
    let launched = launch.wait_with_output().expect("launch");
    assert!(
        controller.status.success(),
        "python controller: {}",
        String::from_utf8_lossy(&controller.stderr)
    );
    assert!(
        launched.status.success(),
        "launch: {}",
        String::from_utf8_lossy(&launched.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&launched.stdout).expect("one JSON line");
    assert!(
        summary["processes"].get("control").is_none(),
        "fsvd's controller must not run"
    );

    let messages = McapLog::open(&out).expect("log").messages().expect("read");
    let truth: Vec<(f64, f64)> = messages
        .iter()
        .filter_map(|m| match m.message {
            AnyMessage::TruthState(t) if m.topic == topics::TRUTH_STATE => {
                Some((t.t_valid_ns as f64 * 1e-9, -t.p_n_m[2]))
            }
            _ => None,
        })
        .collect();
    let hover: Vec<f64> = truth
        .iter()
        .filter(|(t, _)| (HOVER_FROM_S..=HOVER_FROM_S + HOVER_FOR_S).contains(t))
        .map(|&(_, h)| h)
        .collect();
    assert!(hover.len() > 4000, "{} truth samples in the hover window", hover.len());
    let (low, high) = hover.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &h| {
        (lo.min(h), hi.max(h))
    });
    eprintln!(
        "truth height over {HOVER_FROM_S}–{} s: {low:.3} to {high:.3} m",
        HOVER_FROM_S + HOVER_FOR_S
    );
    assert!(
        (HEIGHT_M - TOLERANCE_M..=HEIGHT_M + TOLERANCE_M).contains(&low)
            && (HEIGHT_M - TOLERANCE_M..=HEIGHT_M + TOLERANCE_M).contains(&high),
        "the truth left {HEIGHT_M} ± {TOLERANCE_M} m in the hover: {low:.3} to {high:.3} m"
    );
    // Flown on the estimate, which stayed usable; the commands are the controller's own.
    let commands = messages
        .iter()
        .filter(|m| {
            m.topic == topics::MOTOR_COMMAND && matches!(m.message, AnyMessage::MotorCommand(c) if c.landed == 0)
        })
        .count();
    assert!(commands > 1500, "{commands} airborne commands recorded");
    let unusable = messages
        .iter()
        .filter_map(|m| match m.message {
            AnyMessage::Estimate(e) if m.topic == topics::estimate("ins") && e.t_valid_ns > 1_000_000_000 => Some(e),
            _ => None,
        })
        .filter(|e| e.status == STATUS_INVALID || e.status == STATUS_INITIALISING)
        .count();
    assert_eq!(unusable, 0, "INS estimates invalid or initialising after 1 s");
}
