//! The `fsvd` binary as a user meets it: bad input gives one line and a non-zero exit, never a
//! panic; a good run writes a log that an independent reader decodes.

mod common;

use common::assert_one_line_error;
use std::process::{Command, Output};

fn fsvd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fsvd"))
        .args(args)
        .output()
        .expect("run fsvd")
}

/// An aid outage that is no window, or one a Monte Carlo cannot measure a drift over, is
/// refused before anything runs, the first line saying which flag and why.
#[test]
fn a_malformed_or_misplaced_aid_outage_is_refused_saying_what() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("x.mcap");
    let out = out.to_str().expect("utf-8 path");
    for window in ["70:50", "5", "a:b", "-1:3"] {
        let o = fsvd(&["sim", "--out", out, &format!("--aid-outage={window}")]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && !stderr.contains("panicked"), "{stderr}");
        let first = stderr.lines().next().unwrap_or_default();
        assert!(
            first.contains("--aid-outage") && first.contains("is not START:END"),
            "{window}: {first}"
        );
    }
    let folder = dir.path().join("mc");
    assert_one_line_error(
        &fsvd(&[
            "montecarlo",
            "--runs",
            "1",
            "--aid-outage",
            "50:170",
            "--out",
            folder.to_str().expect("utf-8 path"),
        ]),
        "--aid-outage 50:170: the drift needs the window inside the run",
    );
}

#[test]
fn unknown_scenario_missing_or_invalid_config_and_unwritable_output_are_one_line_errors() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("x.mcap");
    let out = out.to_str().expect("utf-8 path");
    assert_one_line_error(
        &fsvd(&["sim", "--scenario", "figure-eight", "--out", out]),
        "unknown scenario `figure-eight`",
    );
    assert_one_line_error(
        &fsvd(&["sim", "--scenario", "no/such/file.toml", "--out", out]),
        "no/such/file.toml: cannot read",
    );
    assert_one_line_error(
        &fsvd(&[
            "sim",
            "--scenario",
            "tests/fixtures/config/invalid-negative-mass.toml",
            "--out",
            out,
        ]),
        "`mass_kg`: must lie in (0.01, 1000]",
    );
    // A regular file where a folder should be: no user, root included, can create under it.
    let blocker = dir.path().join("a-file");
    std::fs::write(&blocker, b"").expect("write");
    let under_file = blocker.join("x.mcap");
    assert_one_line_error(
        &fsvd(&["sim", "--out", under_file.to_str().expect("utf-8")]),
        "cannot create",
    );
    assert_one_line_error(
        &fsvd(&["sim", "--duration=-3", "--out", out]),
        "--duration: `duration_s`: must lie in [0.01, 86400] (got -3)",
    );
}

#[test]
fn sim_json_summary_is_one_object_on_stdout() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("short.mcap");
    let out = fsvd(&[
        "sim",
        "--seed",
        "3",
        "--duration",
        "2",
        "--json",
        "--out",
        path.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).expect("utf-8");
    assert_eq!(stdout.lines().count(), 1, "{stdout}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).expect("JSON");
    assert_eq!(summary["seed"], 3);
    assert!(summary["messages"].as_u64().expect("count") > 2000);
    assert!(path.exists());
}

/// The Done-when check of the foundation issue, with the PyPI `mcap` reader and
/// `mcap-ros2-support` (installed by `pip install -r tools/requirements.txt`).
#[test]
fn independent_reader_decodes_a_full_flight_at_every_rate() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("x.mcap");
    let path = path.to_str().expect("utf-8");
    let out = fsvd(&["sim", "--seed", "1", "--out", path]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let check = Command::new("python3")
        .args(["tools/check_mcap.py", path, "--json"])
        .output()
        .expect("python3");
    assert!(
        check.status.success(),
        "independent reader failed (pip install -r tools/requirements.txt?): {}",
        String::from_utf8_lossy(&check.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&check.stdout).expect("JSON report");
    let topic = |name: &str| &report["topics"][name];
    for (name, rate, count) in [
        ("/truth/state", 500.0, 50_001),
        ("/cmd/motor_voltage", 100.0, 10_002),
        ("/sensor/imu", 100.0, 10_001),
        ("/sensor/baro", 100.0, 10_001),
        ("/sensor/motor_speed", 100.0, 10_001),
        ("/sensor/mag", 20.0, 2_001),
        ("/sensor/gps", 4.0, 401),
        ("/truth/imu_error", 100.0, 10_001),
        ("/truth/baro_error", 100.0, 10_001),
    ] {
        let measured = topic(name)["rate_hz"].as_f64().unwrap_or(0.0);
        assert!((measured - rate).abs() < 0.01 * rate, "{name}: {measured} Hz");
        assert_eq!(topic(name)["count"], count, "{name}");
    }
    let height = report["truth_max"]["height_m"].as_f64().expect("height");
    let north = report["truth_max"]["north_m"].as_f64().expect("north");
    assert!((height - 50.0).abs() < 1.0, "climbed to {height} m");
    assert!((north - 120.0).abs() < 1.0, "reached x = {north} m");
    let keys = report["metadata_keys"].to_string();
    for key in ["seed", "config", "git_revision", "contract_version", "clock_mode"] {
        assert!(keys.contains(key), "metadata lacks {key}: {keys}");
    }
}

/// Runs fsvd with `args`, killing it after `limit`: a command that should have been refused
/// must not run on (`--duration 1e30` wrote 3.7 GB in 120 s). Its status (`None` when killed)
/// and stderr.
fn fsvd_within(args: &[&str], limit: std::time::Duration) -> (Option<std::process::ExitStatus>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fsvd"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run fsvd");
    let mut pipe = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut pipe, &mut text);
        text
    });
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break Some(status);
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    (status, reader.join().expect("stderr reader"))
}

/// Runs fsvd with `args` and expects it to fail at once in one line containing every one of
/// `says`.
fn refused(args: &[&str], says: &[&str]) -> String {
    let (status, stderr) = fsvd_within(args, std::time::Duration::from_secs(20));
    let Some(status) = status else {
        panic!("{args:?} still ran after 20 s: {stderr}");
    };
    assert!(!status.success(), "{args:?} was accepted: {stderr}");
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: not one line: {stderr}");
    for s in says {
        assert!(stderr.contains(s), "{args:?}: `{}` lacks `{s}`", stderr.trim());
    }
    stderr
}

fn succeeds(args: &[&str]) {
    let out = fsvd(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: runs a Monte Carlo")]
fn outputs_never_replace_an_input_and_replace_an_existing_file_only_with_force() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = |name: &str| dir.path().join(name).to_str().expect("utf-8").to_string();
    let log = path("x.mcap");
    succeeds(&["sim", "--duration", "2", "--filters", "ins", "--out", &log]);
    let before = std::fs::read(&log).expect("read");

    // A replay into its own input: refused, --force or not, and the log is untouched.
    refused(
        &["replay", &log, "--out", &log],
        &["the output", "is the input", "x.mcap"],
    );
    refused(&["replay", &log, "--out", &log, "--force"], &["is the input"]);
    let link = path("link.mcap");
    std::os::unix::fs::symlink(&log, &link).expect("symlink");
    refused(
        &["replay", &log, "--out", &link, "--force"],
        &["link.mcap", "is the input"],
    );
    let same = format!("{}/./x.mcap", dir.path().display());
    refused(&["replay", &same, "--out", &log, "--force"], &["is the input"]);
    assert_eq!(std::fs::read(&log).expect("read"), before, "the input changed");

    // An existing file: refused without --force, before any work (a launch starts no child).
    refused(
        &["sim", "--duration", "2", "--out", &log],
        &["x.mcap exists", "--force"],
    );
    let notes = path("notes.txt");
    std::fs::write(&notes, "field notes\n").expect("write");
    refused(&["sim", "--duration", "1", "--out", &notes], &["notes.txt exists"]);
    let launch = refused(&["launch", "--duration", "1", "--out", &notes], &["notes.txt exists"]);
    assert!(!launch.contains(" pid "), "{launch}");
    refused(&["replay", &log, "--out", &notes], &["notes.txt exists"]);
    assert_eq!(std::fs::read_to_string(&notes).expect("read"), "field notes\n");
    succeeds(&["sim", "--duration", "1", "--out", &notes, "--force"]);
    assert_ne!(std::fs::read(&notes).expect("read"), b"field notes\n");
    // The scenario file a run reads is one of its inputs.
    let scenario = path("scenario.toml");
    std::fs::write(
        &scenario,
        "name = \"mine\"\nduration_s = 1.0\nevaluation_window_s = [0.0, 1.0]\n",
    )
    .expect("write");
    refused(
        &["sim", "--scenario", &scenario, "--out", &scenario, "--force"],
        &["is the input"],
    );

    // Folders: an evaluation's plots and a Monte Carlo's results are not overwritten either.
    let plots = path("plots");
    succeeds(&["eval", &log, "--plots", &plots]);
    refused(
        &["eval", &log, "--plots", &plots],
        &["plots", "already holds", ".png", "--force"],
    );
    succeeds(&["eval", &log, "--plots", &plots, "--force"]);
    let mc = path("mc");
    let monte_carlo = ["montecarlo", "--runs", "1", "--filters", "ins", "--out", &mc];
    succeeds(&monte_carlo);
    refused(&monte_carlo, &["mc", "already holds", "--force"]);
    succeeds(&[&monte_carlo[..], &["--force"]].concat());
}

#[test]
fn flags_and_values_are_held_to_their_fields_ranges_before_anything_starts() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("x.mcap");
    let out = out.to_str().expect("utf-8");
    // A flag gets its configuration field's range: no 3.7 GB log of a 1e30 s flight.
    refused(
        &["sim", "--duration", "1e30", "--out", out],
        &["--duration", "`duration_s`", "[0.01, 86400]", "1e30"],
    );
    assert!(!std::path::Path::new(out).exists());
    // A physically implausible value is refused with its key and range, not run to NaN.
    refused(
        &[
            "sim",
            "--scenario",
            "tests/fixtures/config/invalid-huge-mass.toml",
            "--out",
            out,
        ],
        &["`mass_kg`", "(0.01, 1000]", "1e300"],
    );
    refused(
        &["montecarlo", "--runs", "1", "--jobs", "0"],
        &["--jobs must be at least 1"],
    );
    refused(&["sim", "--filters", "ins,ins", "--out", out], &["`ins` twice"]);
    refused(&["montecarlo", "--runs", "1", "--filters", "ins,ins"], &["`ins` twice"]);
    let golden = "tests/data/golden-stepped-4s.mcap";
    refused(
        &["replay", golden, "--filters", "ins,ins", "--out", out],
        &["`ins` twice"],
    );
    // The launcher checks every flag before it starts a child: none is named with a pid.
    for (flags, says) in [
        (vec!["--clock", "wall", "--grace-ms=-1"], "--grace-ms -1"),
        (
            vec!["--clock", "wall", "--future-horizon-ms", "0"],
            "--future-horizon-ms 0: must be a positive",
        ),
        (vec!["--filters", "ins,ins"], "`ins` twice"),
        (
            vec!["--external-controller"],
            "--external-controller needs --clock wall",
        ),
        (vec!["--duration", "1e30"], "[0.01, 86400]"),
        (vec!["--ack-timeout", "1e30"], "--ack-timeout must lie in (0, 86400]"),
        (
            vec!["--clock", "wall", "--rt-priority", "0"],
            "--rt-priority must lie in [1, 99]",
        ),
    ] {
        let args = [&["launch", "--out", out][..], &flags].concat();
        let stderr = refused(&args, &[says]);
        assert!(!stderr.contains(" pid "), "{flags:?} started a child: {stderr}");
    }
}

#[test]
fn inspect_exits_2_when_nothing_in_the_file_is_readable() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut x: u64 = 7;
    let random: Vec<u8> = (0..4096)
        .map(|_| {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (x >> 56) as u8
        })
        .collect();
    for (name, bytes) in [
        ("random.bin", random),
        ("empty.mcap", Vec::new()),
        ("text.mcap", b"notes\n".to_vec()),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).expect("write");
        for json in [false, true] {
            let mut args = vec!["inspect", path.to_str().expect("utf-8")];
            if json {
                args.push("--json");
            }
            let out = fsvd(&args);
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
            assert!(out.stdout.is_empty(), "{name}: printed a report");
            assert_eq!(stderr.trim().lines().count(), 1, "{name}: {stderr}");
            assert!(stderr.contains("nothing in it is readable"), "{name}: {stderr}");
        }
    }
    assert!(fsvd(&["inspect", "tests/data/golden-stepped-4s.mcap"]).status.success());
}

#[test]
fn inspect_names_every_refusal_by_its_reason() {
    let out = fsvd(&["inspect", "tests/data/golden-stepped-4s.mcap", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let health = v["health"].as_object().expect("health");
    assert!(health.contains_key("estimate-fsvd"), "{v}");
    for (process, h) in health {
        let reasons = h["rejected"].as_object().unwrap_or_else(|| panic!("{process}: {h}"));
        assert_eq!(reasons.len(), 7, "{process}: {h}");
        let sum: u64 = reasons.values().map(|n| n.as_u64().expect("a count")).sum();
        assert_eq!(Some(sum), h["rejected_samples"].as_u64(), "{process}: {h}");
        assert!(h["rejected_by_input"].is_object(), "{process}: {h}");
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_closed_stdout_ends_a_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir().expect("temp dir");
    let golden = "tests/data/golden-stepped-4s.mcap";
    let sim_out = dir.path().join("sim.mcap");
    let launch_out = dir.path().join("launch.mcap");
    let prefix = format!("fsvd-test-closed-stdout-{}", std::process::id());
    let commands: Vec<Vec<&str>> = vec![
        vec!["inspect", golden],
        vec!["inspect", golden, "--json"],
        vec!["eval", golden, "--json"],
        vec![
            "sim",
            "--duration",
            "1",
            "--json",
            "--out",
            sim_out.to_str().expect("utf-8"),
        ],
        vec![
            "launch",
            "--duration",
            "1",
            "--json",
            "--prefix",
            &prefix,
            "--out",
            launch_out.to_str().expect("utf-8"),
        ],
    ];
    for args in commands {
        let mut child = Command::new(env!("CARGO_BIN_EXE_fsvd"))
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn");
        // The reader goes before the command writes its first line (`| head -0`).
        drop(child.stdout.take());
        let out = child.wait_with_output().expect("wait");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        let quiet = out.status.code() == Some(0) || out.status.signal() == Some(libc::SIGPIPE);
        assert!(quiet, "{args:?} ended with {}: {stderr}", out.status);
    }
}

/// A tmpfs of `kib` KiB mounted on a fresh folder, unmounted when dropped; `None` where this
/// user may not mount.
struct SmallDisk {
    dir: tempfile::TempDir,
}

impl SmallDisk {
    fn mount(kib: u32) -> Option<Self> {
        let dir = tempfile::tempdir().ok()?;
        let mounted = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(dir.path())
            .output()
            .is_ok_and(|o| o.status.success());
        mounted.then_some(Self { dir })
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: launches a bus run")]
fn a_full_disk_is_reported_with_the_os_error() {
    // A device that is always full: the offline writer says so.
    let dir = tempfile::tempdir().expect("temp dir");
    let full = dir.path().join("full.mcap");
    std::os::unix::fs::symlink("/dev/full", &full).expect("symlink");
    refused(
        &["sim", "--duration", "3", "--out", full.to_str().expect("utf-8")],
        &["No space left on device"],
    );
    // A disk that fills during a launch: the recorder's first failed write is what it reports,
    // not the writer's refusal of every write after it.
    let Some(disk) = SmallDisk::mount(400) else {
        eprintln!("no tmpfs for this user: the disk filling during a launch is not exercised");
        return;
    };
    let out = disk.dir.path().join("run.mcap");
    let prefix = format!("fsvd-test-full-disk-{}", std::process::id());
    let o = fsvd(&[
        "launch",
        "--duration",
        "20",
        "--prefix",
        &prefix,
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(
        stderr.contains("fsvd record: error:") && stderr.contains("No space left on device"),
        "{stderr}"
    );
    assert!(!stderr.contains("attempted another write"), "{stderr}");
}
