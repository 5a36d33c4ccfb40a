//! The ground vehicle: the NavBus filter and the INS/GPS on the ground aiding set, first on
//! the simulated drive against truth, then on the real comma2k19 drive imported, replayed
//! through the bus and scored against its reference. The bounds are the figures measured
//! here with a margin (README, "The ground vehicle"), so that a regression fails.

mod common;

use common::{fsvd, json_of};
use std::path::Path;

fn figure(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?} is not a number: {x}"))
}

#[test]
fn on_the_simulated_drive_both_filters_follow_truth_and_find_the_mounting_scale_and_latencies() {
    let dir = tempfile::tempdir().expect("tempdir");
    let log = dir.path().join("drive.mcap");
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/ground-drive-v1.toml");
    let sim = json_of(&[
        "sim",
        "--scenario",
        scenario.to_str().expect("path"),
        "--filters",
        "navbus,ins",
        "--aiding",
        "ground",
        "--out",
        log.to_str().expect("path"),
        "--json",
    ]);
    let eval = json_of(&["eval", log.to_str().expect("path"), "--json"]);
    assert_eq!(eval["against"], "truth");
    assert_eq!(eval["gnss_outage_s"], serde_json::json!([75.0, 95.0]));
    for f in ["navbus", "ins"] {
        let s = &sim["filters"][f];
        // Seed 1's INS/GPS: 0.738 m since the vertical bias keeps the uncertainty levelling
        // leaves in it (0.660 m before; 50 runs 0.646 -> 0.649 m, README).
        assert!(figure(s, &["pos_err_mean_m"]) < 0.8, "{f}: {s}");
        assert!(figure(s, &["vel_err_mean_mps"]) < 0.15, "{f}: {s}");
        assert!(figure(s, &["nees_pos_median"]) < 4.0, "{f}: {s}");
        let e = &eval["filters"][f];
        assert!(figure(e, &["heading_rms_deg"]) < 1.5, "{f}: {e}");
        assert!(figure(e, &["outage_hor_err_max_m"]) < 10.0, "{f}: {e}");
        let distance = figure(e, &["outage_distance_m"]);
        assert!((distance - 300.0).abs() < 1.0, "15 m/s for 20 s: {distance}");
        // The truth: mounting −3.8° pitch, 0.9° yaw; odometer scale 0.99.
        let p = &e["parameters"];
        let pitch = figure(p, &["mount_pitch_rad", "value"]).to_degrees();
        let yaw = figure(p, &["mount_yaw_rad", "value"]).to_degrees();
        let scale = figure(p, &["odometer_scale", "value"]);
        assert!((pitch + 3.8).abs() < 0.3, "{f}: pitch {pitch}°");
        assert!((yaw - 0.9).abs() < 0.3, "{f}: yaw {yaw}°");
        assert!((scale - 0.99).abs() < 0.001, "{f}: scale {scale}");
        // The emulated receiver lags 0.1 s on position, 0.16 s on velocity; the filters start
        // from 0 ± 0.1 s and must find both, within 3σ of their own and 15 ms.
        for (name, truth) in [("gnss_latency_s", 0.1), ("gnss_velocity_latency_s", 0.16)] {
            let (value, sigma) = (figure(p, &[name, "value"]), figure(p, &[name, "sigma"]));
            assert!(
                (value - truth).abs() < (3.0 * sigma).min(0.015),
                "{f}: {name} {value} ± {sigma} s (truth {truth} s)"
            );
        }
    }
    // The model-based filter is not the worse of the two on the same aids.
    let hor = |f: &str| figure(&eval["filters"][f], &["hor_rms_m"]);
    assert!(hor("navbus") <= 1.1 * hor("ins"), "{} vs {}", hor("navbus"), hor("ins"));
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn the_real_drive_imports_replays_through_the_bus_and_scores_against_its_reference() {
    let dir = tempfile::tempdir().expect("tempdir");
    let drive = dir.path().join("drive.mcap");
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/comma2k19-example1");
    let path = |name: &str| dir.path().join(name).to_string_lossy().to_string();
    let drive = drive.to_string_lossy().to_string();
    let import = json_of(&[
        "import",
        "comma2k19",
        &data.to_string_lossy(),
        "--out",
        &drive,
        "--json",
    ]);
    // The u-blox's latencies, timed against the CAN speed (no reference read): its positions
    // ≈ 0.11 s, its speed ≈ 0.16 s (against the reference, which lags the CAN and IMU by
    // 0.035 s: 0.06–0.075 s and 0.135 s).
    let lag = |which: &str| figure(&import["gnss_latency"][which], &["latency_s"]);
    assert!((0.08..0.14).contains(&lag("position")), "{import}");
    assert!((0.14..0.19).contains(&lag("velocity")), "{import}");

    // A car's log replays with the car's filters and aiding set by default.
    let scored = path("scored.mcap");
    let replay = json_of(&["replay", &drive, "--out", &scored, "--json"]);
    assert_eq!(replay["sequence_gaps"], 0, "{replay}");
    // A drive has a reference and no truth: the replay's own summary scores against it.
    assert_eq!(replay["against"], "reference", "{replay}");
    assert!(
        figure(&replay["filters"]["navbus"], &["pos_err_mean_m"]) < 2.0,
        "{replay}"
    );
    assert_eq!(
        replay["messages"]["/estimate/navbus"],
        replay["messages"]["/estimate/ins"]
    );
    let eval = json_of(&[
        "eval",
        &scored,
        "--against",
        "reference",
        "--json",
        "--plots",
        &path("plots"),
    ]);
    for plot in ["track.png", "horizontal_error.png"] {
        assert!(Path::new(&path("plots")).join(plot).exists(), "{plot}");
    }
    let gnss = &eval["gnss"];
    // The floor the fixes set (1.47 m raw, 0.28 m offset removed, 0.95° course).
    assert!((figure(gnss, &["hor_rms_m"]) - 1.47).abs() < 0.02, "{gnss}");
    let fixes_offset_removed = figure(gnss, &["hor_rms_offset_removed_m"]);
    assert!((fixes_offset_removed - 0.28).abs() < 0.01, "{gnss}");
    // The bound: within 1.05 × the fixes' own, offset removed.
    let navbus = figure(&eval["filters"]["navbus"], &["hor_rms_offset_removed_m"]);
    assert!(
        navbus <= 1.05 * fixes_offset_removed,
        "navbus {navbus} m against the fixes' {fixes_offset_removed} m"
    );
    for f in ["navbus", "ins"] {
        let e = &eval["filters"][f];
        assert!(figure(e, &["hor_rms_m"]) < 0.8, "{f}: {e}");
        assert!(figure(e, &["hor_rms_offset_removed_m"]) < 0.35, "{f}: {e}");
        // Below the raw u-blox course's 0.95° against the device's yaw (the bound).
        assert!(figure(e, &["heading_rms_deg"]) < 0.95, "{f}: {e}");
        let pitch = figure(e, &["parameters", "mount_pitch_rad", "value"]).to_degrees();
        assert!(
            (-5.5..=-3.0).contains(&pitch),
            "{f}: mounting pitch {pitch}° (reference: −3.8°)"
        );
        let scale = figure(e, &["parameters", "odometer_scale", "value"]);
        assert!(
            (scale - 0.9914).abs() < 0.003,
            "{f}: the CAN speed's scale against the reference: {scale}"
        );
        let latency = figure(e, &["parameters", "gnss_latency_s", "value"]);
        assert!(latency > 0.05 && latency < 0.15, "{f}: latency {latency} s");
        let latency = figure(e, &["parameters", "gnss_velocity_latency_s", "value"]);
        assert!(latency > 0.12 && latency < 0.2, "{f}: velocity latency {latency} s");
    }

    let outage = path("outage.mcap");
    json_of(&["replay", &drive, "--gnss-outage", "20:40", "--out", &outage, "--json"]);
    let eval = json_of(&["eval", &outage, "--json"]);
    let drift = |f: &str| figure(&eval["filters"][f], &["outage_hor_err_max_m"]);
    for f in ["navbus", "ins"] {
        let distance = figure(&eval["filters"][f], &["outage_distance_m"]);
        assert!((distance - 330.0).abs() < 15.0, "{f}: {distance} m");
        assert!(drift(f) < 7.0, "{f}: {}", eval["filters"][f]);
    }
    // The bounds: within 2 % of the distance, and within 1.1 × the INS/GPS's.
    let distance = figure(&eval["filters"]["navbus"], &["outage_distance_m"]);
    assert!(
        drift("navbus") <= 0.02 * distance,
        "{} m over {distance} m",
        drift("navbus")
    );
    assert!(
        drift("navbus") <= 1.1 * drift("ins"),
        "{} vs {}",
        drift("navbus"),
        drift("ins")
    );
}

/// A filter or aiding set that cannot run on the vehicle is refused in one line, and a car's
/// Monte Carlo runs the car's filters by default.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: runs a Monte Carlo")]
fn filters_and_aiding_sets_must_fit_the_vehicle() {
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios/ground-drive-v1.toml");
    let scenario = scenario.to_str().expect("path");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("x.mcap");
    let out = out.to_str().expect("path");
    for (args, says) in [
        (
            vec![
                "sim",
                "--scenario",
                scenario,
                "--filters",
                "fsvd",
                "--aiding",
                "ground",
                "--out",
                out,
            ],
            "on a car use `navbus`",
        ),
        (
            vec!["sim", "--scenario", scenario, "--filters", "navbus", "--out", out],
            "not `thesis`",
        ),
        (
            vec!["montecarlo", "--runs", "1", "--filters", "navbus"],
            "on the quadrotor use `fsvd`",
        ),
        (
            vec!["montecarlo", "--runs", "1", "--aiding", "ground"],
            "the quadrotor's are `thesis` and `full`",
        ),
    ] {
        let o = fsvd().args(&args).output().expect("run fsvd");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} was accepted");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: {stderr}");
    }
    let mc = json_of(&[
        "montecarlo",
        "--scenario",
        scenario,
        "--aiding",
        "ground",
        "--runs",
        "1",
        "--out",
        dir.path().to_str().expect("path"),
        "--json",
    ]);
    let names: Vec<&String> = mc["filters"].as_object().expect("filters").keys().collect();
    assert_eq!(names, ["ins", "navbus"]);
}

/// `rover-drive-v1` (README, "`rover-drive-v1`"): simulated, replayed through the bus with the
/// set without an odometer; both filters start within 30 s of the first motion (5 s) and hold
/// the position well inside the fixes' own error and the heading to 3° RMS (seed 1: 1.88°,
/// README).
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: replays through the bus")]
fn the_slow_rover_starts_within_30_s_of_moving_and_beats_its_fixes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = |name: &str| dir.path().join(name).to_string_lossy().to_string();
    json_of(&[
        "sim",
        "--scenario",
        "rover-drive-v1",
        "--out",
        &path("rover.mcap"),
        "--json",
    ]);
    let replay = json_of(&[
        "replay",
        &path("rover.mcap"),
        "--filters",
        "navbus,ins",
        "--aiding",
        "ground-no-odometer",
        "--out",
        &path("replayed.mcap"),
        "--json",
    ]);
    let eval = json_of(&["eval", &path("replayed.mcap"), "--json"]);
    let fixes = figure(&eval, &["gnss", "hor_rms_m"]);
    for f in ["navbus", "ins"] {
        let e = &eval["filters"][f];
        let started = figure(e, &["init_time_s"]);
        assert_eq!(figure(&replay, &["filters", f, "init_time_s"]), started);
        let (hor, heading) = (figure(e, &["hor_rms_m"]), figure(e, &["heading_rms_deg"]));
        eprintln!("{f}: started {started} s, horizontal {hor} m (fixes {fixes} m), heading {heading}°");
        assert!(started <= 5.0 + 30.0, "{f}: started at {started} s");
        assert!(hor <= 0.7 * fixes, "{f}: {hor} m against the fixes' {fixes} m");
        assert!(heading <= 3.0, "{f}: heading {heading}°");
    }
}
