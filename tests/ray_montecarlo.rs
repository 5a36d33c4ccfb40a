//! `tools/ray_montecarlo.py`: a Monte Carlo as Ray tasks, one per shard, merged by `fsvd
//! montecarlo merge`, gives the campaign flown at once even when a shard's process is killed
//! (its task is retried).

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `summary.json` without the figures that time the run.
fn untimed_summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    let mut json: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let object = json.as_object_mut().expect("an object");
    object.remove("wall_s");
    for figures in object["filters"].as_object_mut().expect("filters").values_mut() {
        let figures = figures.as_object_mut().expect("figures");
        figures.retain(|k, _| !k.starts_with("tick_us"));
    }
    json
}

/// The pid of an `fsvd` process flying `--shard <shard>` whose environment holds `tag`.
fn shard_process(shard: &str, tag: &str) -> Option<libc::pid_t> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<libc::pid_t>() else {
            continue;
        };
        let read = |what: &str| std::fs::read(entry.path().join(what)).unwrap_or_default();
        let cmdline = read("cmdline");
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        let flies_it = args.windows(2).any(|w| w[0] == b"--shard" && w[1] == shard.as_bytes());
        let ours = read("environ").split(|b| *b == 0).any(|v| v == tag.as_bytes());
        if args.first().is_some_and(|a| a.ends_with(b"/fsvd")) && flies_it && ours {
            return Some(pid);
        }
    }
    None
}

#[test]
#[cfg_attr(
    not(feature = "slow-tests"),
    ignore = "slow: runs Monte Carlo on a local Ray instance"
)]
fn a_ray_campaign_with_a_killed_shard_is_the_campaign_flown_at_once() {
    let dir = tempfile::tempdir().expect("temp dir");
    let plain = dir.path().join("plain");
    let ray = dir.path().join("ray");
    let fsvd = env!("CARGO_BIN_EXE_fsvd");
    let out = Command::new(fsvd)
        .args(["montecarlo", "--runs", "8", "--out"])
        .arg(&plain)
        .output()
        .expect("run fsvd");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // Ray's workers inherit the driver's environment: the tag tells this test's shards apart.
    let tag = format!("FSVD_RAY_TEST={}", common::unique("ray"));
    let (key, value) = tag.split_once('=').expect("a tag");
    let mut driver = Command::new("python3")
        .args([
            "tools/ray_montecarlo.py",
            "--runs",
            "8",
            "--shards",
            "4",
            "--json",
            "--fsvd",
            fsvd,
            "--out",
        ])
        .arg(&ray)
        .env(key, value)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run python3 (the ray package: pip install -r tools/requirements.txt)");
    let started = Instant::now();
    let killed = loop {
        if let Some(pid) = shard_process("1/4", &tag) {
            // SAFETY: a signal to a process this test's driver started.
            unsafe {
                libc::kill(pid, libc::SIGKILL);
            }
            break pid;
        }
        assert!(
            driver.try_wait().expect("driver").is_none(),
            "the driver ended before shard 1/4 was seen"
        );
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no shard 1/4 within 120 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    let out = driver.wait_with_output().expect("driver");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "killed {killed}, then: {stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert_eq!(report["shards"].as_array().map(Vec::len), Some(4));
    assert_eq!(report["shards"][1]["seeds"], serde_json::json!([3, 4]));
    assert_eq!(untimed_summary(&plain), untimed_summary(&ray));
    let curves = |d: &Path| std::fs::read(d.join("mean_curves.csv")).expect("mean_curves.csv");
    assert!(curves(&plain) == curves(&ray), "mean_curves.csv differs");
}
