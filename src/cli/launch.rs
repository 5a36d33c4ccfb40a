//! `fsvd launch`: the whole run as separate processes on one bus — truth, five sensor
//! emulators, the controller, one estimator per filter and the recorder — supervised until
//! the end, then summarised from the recording.

use super::nodes::{ClockMode, RunArgs};
use super::summary::{print_filter_lines, window_figures};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::bus::{Bus, BusLimits};
use fsvd::eval::montecarlo::RunResult;
use fsvd::eval::step_errors;
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::{Clock, TruthImuError, TruthState};
use fsvd::recording::McapLog;
use fsvd::runtime::{install_stop_handlers, stop_requested, Roster};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct LaunchArgs {
    #[command(flatten)]
    run: RunArgs,
    /// The run's MCAP file (default `logs/<run>/<run>.mcap`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Prefix of the run's iceoryx2 services (default: unique per launch).
    #[arg(long)]
    prefix: Option<String>,
    /// Print the summary as one JSON object on one line, the only output on stdout.
    #[arg(long)]
    json: bool,
}

struct Process {
    name: String,
    child: Child,
    status: Option<ExitStatus>,
}

fn unique_run_name(args: &RunArgs, scenario: &str, seed: u64) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let clock = match args.clock {
        ClockMode::Stepped => "stepped",
        ClockMode::Wall => "wall",
    };
    format!(
        "{scenario}-s{seed}-{clock}-{}-{}",
        std::process::id(),
        nanos % 1_000_000_000
    )
}

/// The arguments every process of the run gets.
fn common_args(run: &RunArgs, prefix: &str, log_dir: &Path) -> Vec<String> {
    let mut a = vec!["--scenario".to_string(), run.scenario.clone()];
    if let Some(seed) = run.seed {
        a.extend(["--seed".to_string(), seed.to_string()]);
    }
    if let Some(d) = run.duration {
        a.extend(["--duration".to_string(), d.to_string()]);
    }
    a.extend([
        "--filters".to_string(),
        run.filters.join(","),
        "--aiding".to_string(),
        run.aiding.name().to_string(),
        "--clock".to_string(),
        "stepped".to_string(),
        "--ack-timeout".to_string(),
        run.ack_timeout.to_string(),
        "--prefix".to_string(),
        prefix.to_string(),
        "--log-dir".to_string(),
        log_dir.display().to_string(),
    ]);
    a
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: kill(2) on the pid of a child we spawned and have not yet reaped.
    unsafe {
        libc::kill(child.id() as libc::pid_t, sig);
    }
}

/// Stops every process still running: SIGTERM, then SIGKILL after a grace period.
fn stop_all(processes: &mut [Process]) {
    for p in processes.iter().filter(|p| p.status.is_none()) {
        signal(&p.child, libc::SIGTERM);
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline && processes.iter().any(|p| p.status.is_none()) {
        for p in processes.iter_mut().filter(|p| p.status.is_none()) {
            p.status = p.child.try_wait().ok().flatten();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for p in processes.iter_mut().filter(|p| p.status.is_none()) {
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
    }
}

pub fn run(args: LaunchArgs) -> Result<()> {
    let cfg = args.run.config()?;
    anyhow::ensure!(
        args.run.clock == ClockMode::Stepped,
        "--clock wall is not available yet: the wall-clock loop is the real-time issue's work"
    );
    // An unknown filter is refused here, in one line, rather than by a child mid-start.
    let ctx = fsvd::sim::offline::filter_context(&cfg, args.run.aiding);
    for f in &args.run.filters {
        fsvd::filters::make_filter(f, &ctx).map_err(anyhow::Error::msg)?;
    }
    args.run.ack_timeout()?;
    let run_name = unique_run_name(&args.run, &cfg.scenario.name, cfg.scenario.seed);
    let run_dir = PathBuf::from("logs").join(&run_name);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| run_dir.join(format!("{run_name}.mcap")));
    let log_dir = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or(run_dir);
    std::fs::create_dir_all(&log_dir).with_context(|| format!("cannot create {}", log_dir.display()))?;
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| format!("fsvd-{}", run_name.replace('.', "_")));
    // Validate the prefix here, in one line, rather than in ten children.
    let observer = Bus::new(&prefix, BusLimits::default())?;
    let mut clock_in = observer.subscriber::<Clock>(topics::CLOCK)?;

    let exe = std::env::current_exe().context("cannot find the fsvd executable")?;
    let common = common_args(&args.run, &prefix, &log_dir);
    let roster = Roster::quadrotor(&args.run.filters);
    install_stop_handlers();
    let started = Instant::now();
    let mut processes = Vec::new();
    for name in &roster.names {
        let mut cmd = Command::new(&exe);
        match name.as_str() {
            "truth" => cmd.arg("truth"),
            "control" => cmd.arg("control"),
            "record" => cmd.args(["record", "--out"]).arg(&out),
            n if n.starts_with("sensor-") => cmd.args(["sensor", "--kind", &n["sensor-".len()..]]),
            n => cmd.args(["estimate", "--filter", &n["estimate-".len()..]]),
        };
        cmd.args(&common).stdin(Stdio::null()).stdout(Stdio::null());
        let child = match cmd.spawn() {
            Ok(child) => child,
            Err(e) => {
                // Those already started would otherwise wait for the rest until they time out.
                stop_all(&mut processes);
                return Err(e).with_context(|| format!("cannot start `{name}`"));
            }
        };
        eprintln!("fsvd launch: {name} pid {}", child.id());
        processes.push(Process {
            name: name.clone(),
            child,
            status: None,
        });
    }

    let ticks = cfg.scenario.ticks();
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(ticks)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{bar:40}] {pos}/{len} ticks, {elapsed} elapsed")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(format!("{} stepped", cfg.scenario.name));
    let failure = loop {
        if stop_requested() {
            break Some("interrupted (SIGINT/SIGTERM)".to_string());
        }
        let mut failed = None;
        for p in processes.iter_mut().filter(|p| p.status.is_none()) {
            if let Some(status) = p.child.try_wait().ok().flatten() {
                p.status = Some(status);
                if !status.success() && failed.is_none() {
                    failed = Some(format!(
                        "`{}` exited with {status} (its log: {})",
                        p.name,
                        log_dir.join(format!("{}.log", p.name)).display()
                    ));
                }
            }
        }
        if failed.is_some() {
            break failed;
        }
        if processes.iter().all(|p| p.status.is_some()) {
            break None;
        }
        // Progress from the run's own clock; a missed sample only delays the bar.
        let _ = clock_in.wait(Duration::from_millis(100));
        let mut latest = None;
        while let Ok(Some(c)) = clock_in.try_receive() {
            latest = Some(c.tick);
        }
        if let Some(tick) = latest {
            bar.set_position(tick);
        }
    };
    bar.finish_and_clear();
    if let Some(reason) = failure {
        stop_all(&mut processes);
        anyhow::bail!("run aborted: {reason}; the recording so far is {}", out.display());
    }
    let wall_s = started.elapsed().as_secs_f64();
    summarise(&args, &cfg, &out, &processes, wall_s)
}

fn summarise(
    args: &LaunchArgs,
    cfg: &fsvd::config::RunConfig,
    out: &Path,
    processes: &[Process],
    wall_s: f64,
) -> Result<()> {
    let log = McapLog::open(out)?;
    let messages = log.messages()?;
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut truth: HashMap<u64, TruthState> = HashMap::new();
    let mut imu_error: HashMap<u64, TruthImuError> = HashMap::new();
    // Every recorded topic has one publisher: a jump in its sequence is a lost sample.
    let mut next_seq: HashMap<&str, u64> = HashMap::new();
    let mut gaps = 0;
    for m in &messages {
        *counts.entry(m.topic.clone()).or_default() += 1;
        let seq = m.message.seq();
        if let Some(expected) = next_seq.insert(&m.topic, seq + 1) {
            gaps += seq.saturating_sub(expected);
        }
        match m.message {
            AnyMessage::TruthState(t) => {
                truth.insert(t.t_valid_ns, t);
            }
            AnyMessage::TruthImuError(e) => {
                imu_error.insert(e.t_valid_ns, e);
            }
            _ => {}
        }
    }
    let filters = &args.run.filters;
    let mut errors = vec![Vec::new(); filters.len()];
    for m in &messages {
        let AnyMessage::Estimate(e) = m.message else { continue };
        let Some(i) = filters.iter().position(|f| topics::estimate(f) == m.topic) else {
            continue;
        };
        if let Some(t) = truth.get(&e.t_valid_ns) {
            errors[i].push(step_errors(&e, t, imu_error.get(&e.t_valid_ns)));
        }
    }
    // The estimators' tick times stay in their processes (their health topics, later).
    let result = RunResult {
        errors,
        tick_cpu_ns: vec![Vec::new(); filters.len()],
    };
    let figures = window_figures(cfg, args.run.aiding, filters, result);
    let pids: BTreeMap<&str, u32> = processes.iter().map(|p| (p.name.as_str(), p.child.id())).collect();
    if args.json {
        let summary = serde_json::json!({
            "scenario": cfg.scenario.name,
            "seed": cfg.scenario.seed,
            "clock": "stepped",
            "duration_s": cfg.scenario.duration_s,
            "wall_s": wall_s,
            "out": out.display().to_string(),
            "window_s": cfg.scenario.evaluation_window_s,
            "processes": pids,
            "messages": counts,
            "sequence_gaps": gaps,
            "filters": figures,
        });
        println!("{summary}");
        return Ok(());
    }
    let total: u64 = counts.values().sum();
    eprintln!(
        "fsvd launch: {} seed {} — {:.0} s stepped across {} processes in {:.1} s wall; {} messages, {} sequence gaps → {}",
        cfg.scenario.name,
        cfg.scenario.seed,
        cfg.scenario.duration_s,
        processes.len(),
        wall_s,
        total,
        gaps,
        out.display()
    );
    print_filter_lines(cfg, &figures);
    for (topic, n) in &counts {
        eprintln!("  {topic:<24} {n:>7}");
    }
    Ok(())
}
