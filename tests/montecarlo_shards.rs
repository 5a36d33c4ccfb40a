//! A Monte Carlo flown in shards and merged is the campaign flown at once: the same
//! `summary.json`, `mean_curves.csv` and `runs.csv` byte for byte once the timing figures are
//! set aside; shards that do not make one campaign are refused in one line.

mod common;

use common::assert_one_line_error;
use std::path::Path;
use std::process::{Command, Output};

fn fsvd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fsvd"))
        .args(args)
        .output()
        .expect("run fsvd")
}

fn succeeds(args: &[&str]) {
    let out = fsvd(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `summary.json` without the figures that time the run (wall time, tick CPU time).
fn untimed_summary(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    let mut json: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let object = json.as_object_mut().expect("an object");
    assert!(object.remove("wall_s").is_some());
    for figures in object["filters"].as_object_mut().expect("filters").values_mut() {
        let figures = figures.as_object_mut().expect("figures");
        assert!(figures.remove("tick_us_median").is_some() && figures.remove("tick_us_p99").is_some());
    }
    json.to_string()
}

fn assert_same_campaign(plain: &Path, merged: &Path) {
    assert_eq!(untimed_summary(plain), untimed_summary(merged));
    for file in ["mean_curves.csv", "runs.csv"] {
        let read = |dir: &Path| std::fs::read(dir.join(file)).expect(file);
        assert!(read(plain) == read(merged), "{file} differs");
    }
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: runs Monte Carlo")]
fn shards_merged_are_the_campaign_flown_at_once_and_mismatched_shards_are_refused() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = |name: &str| dir.path().join(name).to_str().expect("utf-8").to_string();
    // 6 runs as 3 shards of 2, and 8 as shards of 2, 3 and 3, given in any order.
    for (runs, order) in [(6, [1, 2, 0]), (8, [2, 0, 1])] {
        let n = runs.to_string();
        succeeds(&["montecarlo", "--runs", &n, "--out", &path(&format!("plain-{runs}"))]);
        let mut shards = Vec::new();
        for i in 0..3 {
            let shard = path(&format!("shard-{runs}-{i}"));
            succeeds(&[
                "montecarlo",
                "--runs",
                &n,
                "--shard",
                &format!("{i}/3"),
                "--out",
                &shard,
            ]);
            shards.push(shard);
        }
        let merged = path(&format!("merged-{runs}"));
        let mut args = vec!["montecarlo", "merge"];
        args.extend(order.iter().map(|i| shards[*i].as_str()));
        args.extend(["--out", &merged]);
        succeeds(&args);
        assert_same_campaign(&dir.path().join(format!("plain-{runs}")), Path::new(&merged));
    }

    let shard = |runs: usize, i: usize| path(&format!("shard-{runs}-{i}"));
    let (s0, s1, s2) = (shard(8, 0), shard(8, 1), shard(8, 2));
    let refused = |shards: &[&str], expect: &str| {
        let out = path("refused");
        let mut args = vec!["montecarlo", "merge"];
        args.extend(shards);
        args.extend(["--out", &out]);
        assert_one_line_error(&fsvd(&args), expect);
        assert!(!Path::new(&out).exists(), "a refused merge wrote {out}");
    };
    refused(&[&s0, &s2], "seeds 3..=5 of the 8 runs are in no shard given");
    refused(&[&s0, &s1, &s1, &s2], "overlap: both hold seed 3");
    refused(&[&s0, &shard(6, 1), &s2], "its runs is 6, not 8");
    let ins = path("ins-0");
    succeeds(&[
        "montecarlo",
        "--runs",
        "8",
        "--shard",
        "0/3",
        "--filters",
        "ins",
        "--out",
        &ins,
    ]);
    refused(&[&ins, &s1, &s2], "its filters is fsvd,ins, not ins");
    // One byte changed, or the file cut short: damaged, whichever byte.
    let bytes = std::fs::read(Path::new(&s1).join("shard.bin")).expect("shard");
    let damaged = path("damaged.bin");
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x10;
    std::fs::write(&damaged, &flipped).expect("write");
    refused(
        &[&s0, &damaged, &s2],
        "damaged.bin is not a Monte Carlo shard, or is damaged",
    );
    std::fs::write(&damaged, &bytes[..bytes.len() - 7]).expect("write");
    refused(&[&s0, &damaged, &s2], "is damaged");
}

#[test]
fn a_shard_of_no_run_and_a_file_that_is_no_shard_are_refused_in_one_line() {
    assert_one_line_error(
        &fsvd(&["montecarlo", "--runs", "2", "--shard", "0/3"]),
        "--shard of 3 shards over 2 runs: a shard would hold no run",
    );
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("merged");
    assert_one_line_error(
        &fsvd(&[
            "montecarlo",
            "merge",
            "Cargo.toml",
            "--out",
            out.to_str().expect("utf-8"),
        ]),
        "Cargo.toml is not a Monte Carlo shard, or is damaged: no shard header",
    );
}
