//! `fsvd import rosbag2`: the comma2k19 drive written as a ROS 2 bag of the standard types by
//! the PyPI `mcap-ros2-support` writer (tests/rosbag2/ros2_bag.py: ENU/FLU, the CAN speed as
//! a TwistStamped) imports to the direct import's figures, and a bag without GNSS velocity and
//! wheel speed imports, says what it lacks, and replays on the set without the odometer.

mod common;

use common::json_of;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The bare drive's figures against its reference (offset removed, heading), as measured with
/// a margin: NavBus 0.385 m, 0.94°; INS/GPS 0.340 m, 1.03° (with the velocity: 0.210 m, 0.76°).
const HOR_BOUND_M: f64 = 0.45;
const HEADING_BOUND_DEG: f64 = 1.2;

fn drive() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/comma2k19-example1")
}

/// Writes the drive as a bag at `out` with the helper's `flags`; returns the datum it used.
fn write_bag(out: &Path, flags: &[&str]) -> String {
    let helper = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/rosbag2/ros2_bag.py");
    let o = Command::new("python3")
        .arg(helper)
        .arg("comma2k19")
        .arg(drive())
        .arg(out)
        .args(flags)
        .output()
        .expect("run python3 (pip install -r tools/requirements.txt)");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).trim().to_string()
}

fn figure(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?} is not a number: {v}"))
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: writes a bag in Python, replays two drives through the bus"
)]
fn the_comma2k19_drive_as_a_ros2_bag_scores_within_2_percent_of_the_direct_import() {
    let dir = tempfile::tempdir().expect("tempdir");
    let at = |name: &str| dir.path().join(name);
    let datum = write_bag(&at("bag.mcap"), &[]);
    // TwistStamped and Odometry could each be two inputs: those are mapped, the rest by type.
    let bag_import = json_of(&[
        "import",
        "rosbag2",
        path(&at("bag.mcap")),
        "--out",
        path(&at("bag-drive.mcap")),
        "--map",
        "gnss_velocity=/gnss/vel,wheel_speed=/vehicle/speed,reference=/reference/odom",
        "--datum",
        &datum,
        "--json",
    ]);
    let direct_import = json_of(&[
        "import",
        "comma2k19",
        path(&drive()),
        "--out",
        path(&at("direct-drive.mcap")),
        "--json",
    ]);
    assert_eq!(bag_import["messages"], direct_import["messages"], "{bag_import}");
    assert_eq!(bag_import["sources"]["/sensor/imu"], "/imu/data (sensor_msgs/msg/Imu)");
    // The latencies timed against the wheel speed, as the direct import times them.
    for which in ["position", "velocity"] {
        let (b, d) = (
            figure(&bag_import["gnss_latency"][which], &["latency_s"]),
            figure(&direct_import["gnss_latency"][which], &["latency_s"]),
        );
        assert!((b - d).abs() <= 0.001, "{which}: {b} s against {d} s");
    }

    let mut scores = Vec::new();
    for name in ["bag", "direct"] {
        let scored = at(&format!("{name}-scored.mcap"));
        json_of(&[
            "replay",
            path(&at(&format!("{name}-drive.mcap"))),
            "--out",
            path(&scored),
            "--json",
        ]);
        scores.push(json_of(&["eval", path(&scored), "--against", "reference", "--json"]));
    }
    for f in ["navbus", "ins"] {
        for fig in ["hor_rms_offset_removed_m", "heading_rms_deg", "hor_rms_m"] {
            let (b, d) = (
                figure(&scores[0]["filters"][f], &[fig]),
                figure(&scores[1]["filters"][f], &[fig]),
            );
            let off = (b - d).abs() / d;
            eprintln!("{f} {fig}: bag {b:.4}, direct {d:.4} ({:+.2} %)", 100.0 * (b - d) / d);
            assert!(off <= 0.02, "{f} {fig}: bag {b} against direct {d}");
        }
    }
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: writes a bag in Python, replays it through the bus"
)]
fn a_bag_without_gnss_velocity_or_wheel_speed_says_so_and_replays_without_the_odometer() {
    let dir = tempfile::tempdir().expect("tempdir");
    let at = |name: &str| dir.path().join(name);
    let datum = write_bag(&at("bare.mcap"), &["--no-gnss-velocity", "--no-wheel-speed"]);
    let import = json_of(&[
        "import",
        "rosbag2",
        path(&at("bare.mcap")),
        "--out",
        path(&at("drive.mcap")),
        "--map",
        "reference=/reference/odom",
        "--datum",
        &datum,
        "--json",
    ]);
    let missing: Vec<&str> = import["missing"]
        .as_array()
        .expect("missing")
        .iter()
        .filter_map(|m| m.as_str())
        .collect();
    let said = missing.join("\n");
    assert!(
        said.contains("GNSS velocity: the fixes carry no speed or course"),
        "{said}"
    );
    assert!(said.contains("wheel speed: no odometer"), "{said}");
    assert!(
        !said.contains("wheel_speed: not mapped"),
        "the reference's topic is no candidate: {said}"
    );
    for which in ["position", "velocity"] {
        let e = import["gnss_latency"][which]["error"].as_str().expect("not timed");
        assert!(e.contains("no wheel-speed"), "{e}");
    }
    assert_eq!(import["messages"].get("/sensor/odometer"), None);

    // No odometer samples, yet a car's log: the ground set without the odometer is taken.
    let scored = at("scored.mcap");
    let replay = json_of(&[
        "replay",
        path(&at("drive.mcap")),
        "--aiding",
        "ground-no-odometer",
        "--out",
        path(&scored),
        "--json",
    ]);
    assert_eq!(replay["sequence_gaps"], 0, "{replay}");
    assert_eq!(
        replay["messages"]["/estimate/navbus"],
        replay["messages"]["/estimate/ins"]
    );
    // Without a velocity the fixes give no course, and the phone's magnetometer no heading
    // good to 10° (its tilt leak): both filters start from the chord of fixes a few metres
    // apart (`filters::ground::CarAiding::start`) within the first second, and are scored.
    let eval = json_of(&["eval", path(&scored), "--against", "reference", "--json"]);
    for f in ["navbus", "ins"] {
        let e = &eval["filters"][f];
        let started = figure(e, &["init_time_s"]);
        eprintln!("{f}: started at {started} s, {e}");
        assert!(started < 1.0, "{f}: started at {started} s");
        let hor = figure(e, &["hor_rms_offset_removed_m"]);
        let heading = figure(e, &["heading_rms_deg"]);
        assert!(
            hor < HOR_BOUND_M && heading < HEADING_BOUND_DEG,
            "{f}: {hor} m, {heading}°"
        );
    }
}
