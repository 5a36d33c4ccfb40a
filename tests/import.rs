//! Import of the real comma2k19 drive (tests/data/comma2k19-example1, MIT; NOTES.md there):
//! the frames and the time base are checked against what the data set's notes measured, and
//! damaged input is refused in one line naming the file.

mod common;

use common::fsvd;
use fsvd::config::RunConfig;
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::{Gps, ReferenceState};
use fsvd::models::geodesy::{Geodetic, LocalFrame};
use fsvd::models::rotation::from_wxyz;
use fsvd::recording::McapLog;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

fn drive() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/comma2k19-example1")
}

fn import(dir: &Path, out: &Path) -> std::process::Output {
    fsvd()
        .args(["import", "comma2k19"])
        .arg(dir)
        .arg("--out")
        .arg(out)
        .arg("--json")
        .output()
        .expect("run fsvd import")
}

/// The reference interpolated to `t_ns`.
fn reference_at(refs: &[ReferenceState], t_ns: u64) -> Option<(Vector3<f64>, ReferenceState)> {
    let k = refs.iter().position(|r| r.t_valid_ns >= t_ns)?;
    if k == 0 {
        return None;
    }
    let (a, b) = (&refs[k - 1], &refs[k]);
    let w = (t_ns - a.t_valid_ns) as f64 / (b.t_valid_ns - a.t_valid_ns) as f64;
    let p = Vector3::from(a.p_n_m) * (1.0 - w) + Vector3::from(b.p_n_m) * w;
    Some((p, *b))
}

#[test]
fn the_drive_imports_on_one_time_base_in_ned_at_the_first_reference_fix() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("drive.mcap");
    let output = import(&drive(), &out);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("one JSON line");
    assert_eq!(report["messages"]["/sensor/imu"], 6256);
    assert_eq!(report["messages"]["/reference/state"], 1200);
    assert_eq!(report["messages"]["/sensor/gps"], 579);
    assert_eq!(report["messages"]["/sensor/odometer"], 4974);

    let log = McapLog::open(&out).expect("log");
    let cfg = RunConfig::from_recorded(
        "drive",
        &log.run_metadata().expect("metadata").expect("record")["config"],
    )
    .expect("recorded configuration");
    let o = &cfg.scenario.origin;
    let frame = LocalFrame::new(Geodetic::from_degrees(o.lat_deg, o.lon_deg, o.height_m));
    let messages = log.messages().expect("read");
    let refs: Vec<ReferenceState> = messages
        .iter()
        .filter_map(|m| {
            if let AnyMessage::ReferenceState(r) = m.message {
                Some(r)
            } else {
                None
            }
        })
        .collect();
    let fixes: Vec<Gps> = messages
        .iter()
        .filter_map(|m| {
            if let AnyMessage::Gps(g) = m.message {
                Some(g)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(refs[0].t_valid_ns, 0);
    assert!(
        Vector3::from(refs[0].p_n_m).norm() < 1e-6,
        "origin at the first reference fix"
    );

    // u-blox fixes against the reference: NOTES.md measured N −1.4 m, E −0.45 m, up +1.1 m;
    // a horizontal RMS of 1.47 m raw and 0.28 m with the mean offset removed.
    let offsets: Vec<Vector3<f64>> = fixes
        .iter()
        .filter_map(|g| {
            let (p_ref, _) = reference_at(&refs, g.t_valid_ns)?;
            Some(frame.to_ned(&Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.height_m)) - p_ref)
        })
        .collect();
    let n = offsets.len() as f64;
    let mean = offsets.iter().sum::<Vector3<f64>>() / n;
    eprintln!(
        "u-blox − reference: mean N {:.2} E {:.2} D {:.2} m over {} fixes",
        mean.x,
        mean.y,
        mean.z,
        offsets.len()
    );
    assert!(
        (mean.x + 1.4).abs() < 0.3 && (mean.y + 0.45).abs() < 0.3 && (mean.z + 1.1).abs() < 0.5,
        "{mean}"
    );
    let rms = |f: &dyn Fn(&Vector3<f64>) -> f64| (offsets.iter().map(|d| f(d).powi(2)).sum::<f64>() / n).sqrt();
    let raw = rms(&|d| d.xy().norm());
    let removed = rms(&|d| (d - mean).xy().norm());
    eprintln!("horizontal RMS {raw:.2} m raw, {removed:.2} m offset removed");
    assert!(
        (1.3..1.65).contains(&raw) && (0.2..0.36).contains(&removed),
        "{raw} {removed}"
    );

    // The reference attitude, through the frame conversion: the body-frame velocity NOTES.md
    // gives, ≈ [16.8, 0.24, −1.1] m/s (the device pitched ≈ −3.8° to the travel).
    let v_b = refs
        .iter()
        .map(|r| from_wxyz(r.q_nb).inverse() * Vector3::from(r.v_n_mps))
        .sum::<Vector3<f64>>()
        / refs.len() as f64;
    eprintln!("mean body velocity {v_b:?}");
    assert!((v_b - Vector3::new(16.8, 0.24, -1.1)).norm() < 0.4, "{v_b}");
}

#[test]
fn a_damaged_drive_is_refused_in_one_line_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let copy = dir.path().join("drive");
    let status = std::process::Command::new("cp")
        .arg("-r")
        .arg(drive())
        .arg(&copy)
        .status()
        .expect("cp");
    assert!(status.success());
    let gyro = copy.join("processed_log/IMU/gyro/value");
    let bytes = std::fs::read(&gyro).expect("read");
    std::fs::write(&gyro, &bytes[..bytes.len() / 2]).expect("truncate");
    let output = import(&copy, &dir.path().join("never.mcap"));
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("IMU/gyro/value") && stderr.contains("truncated"),
        "{stderr}"
    );
    assert!(output.stdout.is_empty());
}
