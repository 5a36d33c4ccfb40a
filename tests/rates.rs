//! Sensors at their own rate (issue #21): a configuration takes any IMU rate to 1 kHz and
//! GNSS at 1–20 Hz, the other sensors at any rate to 500 Hz; a stepped bus run at 250 Hz, its
//! barometer, magnetometer, motor-speed sensor and odometer off the ticks, is the offline run's bits; logs whose IMU
//! runs at 200 Hz, or jitters ±20 % about 5 ms, written by the PyPI `mcap` writer
//! (tests/rates/imu_logs.py) and saying nothing of that rate, replay with every filter and score.

mod common;

use common::{assert_same_filter_outputs, fsvd, json_of, unique};
use fsvd::config::RunConfig;
use fsvd::recording::McapLog;
use std::path::{Path, PathBuf};
use std::process::Stdio;

/// A scenario of the reference flight whose sensors file is `sensors`.
fn scenario(dir: &Path, name: &str, sensors: &str) -> PathBuf {
    std::fs::write(dir.join(format!("{name}-sensors.toml")), sensors).expect("write");
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(
        &path,
        format!("name = \"{name}\"\nsensors_file = \"{name}-sensors.toml\"\n"),
    )
    .expect("write");
    path
}

#[test]
fn any_imu_rate_to_a_kilohertz_gnss_at_1_to_20_hz_and_the_others_to_500_hz_are_accepted() {
    let dir = tempfile::tempdir().expect("tempdir");
    for rate in ["200.0", "250.0", "333.0", "1000.0", "1.0"] {
        let path = scenario(dir.path(), "imu", &format!("[imu]\nrate_hz = {rate}\n"));
        let cfg = RunConfig::resolve(path.to_str().expect("path")).unwrap_or_else(|e| panic!("{rate} Hz: {e}"));
        assert_eq!(cfg.sensors.imu.rate_hz.to_string(), rate.trim_end_matches(".0"));
    }
    for (imu, expect) in [
        ("[imu]\nrate_hz = 1500.0", "`imu.rate_hz`: must lie in [1, 1000] Hz"),
        ("[imu]\nrate_hz = 0.5", "`imu.rate_hz`: must lie in [1, 1000] Hz"),
        ("[imu]\njitter = 0.5", "`imu.jitter`: must lie in [0, 0.5)"),
        ("[baro]\nrate_hz = 501.0", "`baro.rate_hz`: must lie in [1, 500] Hz"),
        (
            "[odometer]\nrate_hz = 0.5",
            "`odometer.rate_hz`: must lie in [1, 500] Hz",
        ),
    ] {
        let path = scenario(dir.path(), "bad", imu);
        let e = RunConfig::resolve(path.to_str().expect("path"))
            .expect_err(imu)
            .to_string();
        assert!(e.contains(expect), "{imu}: {e}");
    }
    std::fs::write(dir.path().join("gps-sensors.toml"), "[gps]\nrate_hz = 3.0\n").expect("write");
    let gps = dir.path().join("gps.toml");
    std::fs::write(&gps, "name = \"gps\"\nsensors_file = \"gps-sensors.toml\"\n").expect("write");
    assert!(RunConfig::resolve(gps.to_str().expect("path")).is_ok(), "GNSS at 3 Hz");
    std::fs::write(dir.path().join("gps-sensors.toml"), "[gps]\nrate_hz = 25.0\n").expect("write");
    let e = RunConfig::resolve(gps.to_str().expect("path"))
        .expect_err("25 Hz")
        .to_string();
    assert!(e.contains("`gps.rate_hz`: must lie in [1, 20] Hz"), "{e}");
    let path = scenario(dir.path(), "slow", OFF_THE_TICKS);
    let cfg = RunConfig::resolve(path.to_str().expect("path")).expect("rates off the ticks");
    let s = &cfg.sensors;
    let rates = [s.baro.rate_hz, s.mag.rate_hz, s.motor_speed.rate_hz, s.odometer.rate_hz];
    assert_eq!(rates, [40.0, 30.0, 75.0, 33.3]);
}

/// The barometer, magnetometer, motor-speed sensor and odometer at rates whose periods are no
/// whole number of ticks (the odometer's not even of the truth's 2 ms steps).
const OFF_THE_TICKS: &str =
    "[baro]\nrate_hz = 40.0\n[mag]\nrate_hz = 30.0\n[motor_speed]\nrate_hz = 75.0\n[odometer]\nrate_hz = 33.3\n";

/// The times of validity of a log's samples on `topic`, in order.
fn times_on(path: &Path, topic: &str) -> Vec<u64> {
    let log = McapLog::open(path).expect("open");
    let mut t: Vec<u64> = log
        .messages()
        .expect("read")
        .into_iter()
        .filter(|m| m.topic == topic)
        .map(|m| m.message.t_valid_ns())
        .collect();
    t.sort_unstable();
    t
}

fn imu_times(path: &Path) -> Vec<u64> {
    times_on(path, "/sensor/imu")
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_stepped_launch_at_250_hz_with_sensors_off_the_ticks_gives_the_offline_runs_bits() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = scenario(
        dir.path(),
        "imu-250",
        &format!("[imu]\nrate_hz = 250.0\n{OFF_THE_TICKS}"),
    );
    let s = s.to_str().expect("path");
    let filters = "fsvd,exvd,emvd,ins";
    let offline = dir.path().join("sim.mcap");
    let status = fsvd()
        .args([
            "sim",
            "--scenario",
            s,
            "--seed",
            "1",
            "--duration",
            "40",
            "--filters",
            filters,
            "--out",
        ])
        .arg(&offline)
        .stderr(Stdio::null())
        .status()
        .expect("run fsvd sim");
    assert!(status.success());
    let times = imu_times(&offline);
    assert_eq!(times.len(), 10_001, "40 s at 250 Hz");
    assert!(times.windows(2).all(|w| w[1] - w[0] == 4_000_000));
    let mag = times_on(&offline, "/sensor/mag");
    assert_eq!(mag.len(), 1_201, "40 s at 30 Hz");
    assert!(mag.iter().any(|t| t % 10_000_000 != 0), "samples between the ticks");
    let out = dir.path().join("stepped.mcap");
    let output = fsvd()
        .args([
            "launch",
            "--clock",
            "stepped",
            "--scenario",
            s,
            "--seed",
            "1",
            "--duration",
            "40",
        ])
        .args([
            "--filters",
            filters,
            "--prefix",
            &unique("rates-250"),
            "--json",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run fsvd launch");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    // 4 filters × 4 000 ticks of estimates, and their innovations.
    assert_same_filter_outputs(&offline, &out, 16_000);
}

/// Runs tests/rates/imu_logs.py with `args`.
fn python(args: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/rates/imu_logs.py");
    let o = std::process::Command::new("python3")
        .arg(script)
        .args(args)
        .output()
        .expect("run python3 (pip install -r tools/requirements.txt)");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The IMU intervals of `log`, ms: (least, largest, mean).
fn intervals_ms(log: &Path) -> (f64, f64, f64) {
    let t = imu_times(log);
    let d: Vec<f64> = t.windows(2).map(|w| (w[1] - w[0]) as f64 * 1e-6).collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    (
        d.iter().copied().fold(f64::INFINITY, f64::min),
        d.iter().copied().fold(0.0, f64::max),
        mean,
    )
}

/// Replays `log` with `filters` (`--filters`, or the log's defaults) and scores it.
fn replay_and_eval(log: &Path, filters: Option<&str>, against: &[&str]) -> serde_json::Value {
    let scored = log.with_extension("scored.mcap");
    let mut args = vec![
        "replay",
        log.to_str().expect("path"),
        "--out",
        scored.to_str().expect("path"),
        "--json",
    ];
    if let Some(f) = filters {
        args.extend(["--filters", f]);
    }
    let replay = json_of(&args);
    assert_eq!(replay["sequence_gaps"], 0, "{replay}");
    let mut eval = vec!["eval", scored.to_str().expect("path"), "--json"];
    eval.extend(against);
    json_of(&eval)
}

/// A 40 s reference flight with the IMU emulated at 500 Hz, and that log with its IMU read at
/// 5 ms ± `jitter` by the PyPI `mcap` writer, the configuration it carries saying 100 Hz.
fn resampled_flight(dir: &Path, jitter: &str) -> PathBuf {
    let s = scenario(dir, "imu-500", "[imu]\nrate_hz = 500.0\n");
    let source = dir.join("imu-500.mcap");
    let status = fsvd()
        .args([
            "sim",
            "--scenario",
            s.to_str().expect("path"),
            "--seed",
            "3",
            "--duration",
            "40",
            "--out",
        ])
        .arg(&source)
        .stderr(Stdio::null())
        .status()
        .expect("run fsvd sim");
    assert!(status.success());
    let log = dir.join(format!("flight-{jitter}.mcap"));
    python(&[
        "resample",
        source.to_str().expect("path"),
        log.to_str().expect("path"),
        "5",
        jitter,
        "21",
    ]);
    log
}

/// Every quadrotor filter scores on `log` (window 30–40 s): the same bounds as at 100 Hz.
fn assert_quadrotor_filters_score(log: &Path) {
    let eval = replay_and_eval(log, Some("fsvd,exvd,emvd,ins"), &[]);
    for (filter, bound_m, bound_mps) in [
        ("fsvd", 1.0, 0.5),
        ("exvd", 1.5, 0.5),
        ("emvd", 1.5, 0.5),
        ("ins", 5.0, 1.5),
    ] {
        let p = eval["filters"][filter]["pos_err_mean_m"].as_f64().unwrap_or(f64::NAN);
        let v = eval["filters"][filter]["vel_err_mean_mps"].as_f64().unwrap_or(f64::NAN);
        eprintln!("{filter}: {p:.3} m, {v:.4} m/s");
        assert!(p < bound_m && v < bound_mps, "{filter}: {}", eval["filters"][filter]);
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: runs Python, replays through the bus")]
fn a_200_hz_imu_log_replays_with_every_filter_without_a_configuration_change() {
    let dir = tempfile::tempdir().expect("tempdir");
    let flight = resampled_flight(dir.path(), "0");
    let (lo, hi, _) = intervals_ms(&flight);
    assert!((lo - 5.0).abs() < 1e-6 && (hi - 5.0).abs() < 1e-6, "{lo} … {hi} ms");
    let meta = McapLog::open(&flight)
        .expect("open")
        .run_metadata()
        .expect("read")
        .expect("a record");
    let imu = meta["config"].split("[sensors.imu]").nth(1).expect("[sensors.imu]");
    assert!(
        imu.trim_start().starts_with("rate_hz = 100.0"),
        "the log does not say 200 Hz: {imu}"
    );
    assert_quadrotor_filters_score(&flight);
    let drive = dir.path().join("drive.mcap");
    python(&["drive", drive.to_str().expect("path"), "5", "0", "21"]);
    assert_car_filters_score(&drive);
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: runs Python, replays through the bus")]
fn an_imu_jittering_20_percent_about_5_ms_replays_with_every_filter_and_scores() {
    let dir = tempfile::tempdir().expect("tempdir");
    let flight = resampled_flight(dir.path(), "0.2");
    let (lo, hi, mean) = intervals_ms(&flight);
    eprintln!("IMU intervals {lo:.3} … {hi:.3} ms, mean {mean:.4} ms");
    assert!(lo >= 4.0 && hi <= 6.0 && lo < 4.1 && hi > 5.9, "{lo} … {hi} ms");
    assert!((mean - 5.0).abs() < 0.01, "mean {mean} ms");
    assert_quadrotor_filters_score(&flight);
    let drive = dir.path().join("drive.mcap");
    python(&["drive", drive.to_str().expect("path"), "5", "0.2", "21"]);
    assert_car_filters_score(&drive);
}

/// The car's filters on LOGS.md's straight drive: they follow the reference as at 100 Hz.
fn assert_car_filters_score(drive: &Path) {
    let eval = replay_and_eval(drive, None, &["--against", "reference"]);
    for f in ["navbus", "ins"] {
        let e = &eval["filters"][f];
        let hor = e["hor_rms_m"].as_f64().unwrap_or(f64::NAN);
        let heading = e["heading_rms_deg"].as_f64().unwrap_or(f64::NAN);
        eprintln!("{f}: horizontal RMS {hor:.3} m, heading RMS {heading:.3}°");
        assert!(hor < 0.5 && heading < 1.0, "{f}: {e}");
    }
}
