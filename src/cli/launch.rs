//! `fsvd launch`: the whole run as separate processes on one bus — truth, five sensor
//! emulators, the controller, one estimator per filter and the recorder — supervised until
//! the end, then summarised from the recording.

use super::nodes::{ClockMode, RunArgs};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::bus::{Bus, BusLimits};
use fsvd::eval::montecarlo::{Case, MonteCarlo, RunResult};
use fsvd::eval::step_errors;
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::{Clock, Health, TruthImuError, TruthState};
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
    for f in &args.run.filters {
        fsvd::filters::make_filter(f, &fsvd::sim::offline::filter_context(&cfg, args.run.aiding))
            .map_err(anyhow::Error::msg)?;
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
        let child = cmd.spawn().with_context(|| format!("cannot start `{name}`"))?;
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
    let mut last_health: BTreeMap<String, Health> = BTreeMap::new();
    for m in &messages {
        *counts.entry(m.topic.clone()).or_default() += 1;
        match m.message {
            AnyMessage::TruthState(t) => {
                truth.insert(t.t_valid_ns, t);
            }
            AnyMessage::TruthImuError(e) => {
                imu_error.insert(e.t_valid_ns, e);
            }
            AnyMessage::Health(h) => {
                last_health.insert(m.topic.clone(), h);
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
    let mut evaluation = MonteCarlo::new(cfg, Case::Identical, args.run.aiding, filters, 1);
    evaluation.add(RunResult {
        errors,
        tick_cpu_ns: vec![Vec::new(); filters.len()],
    });
    let figures: serde_json::Map<String, serde_json::Value> = evaluation
        .filters
        .iter()
        .map(|f| {
            let mut fig = evaluation.figures(f);
            fig.retain(|k, _| !k.starts_with("tick_us"));
            (f.name.clone(), serde_json::json!(fig))
        })
        .collect();
    let gaps: u64 = last_health.values().map(|h| h.sequence_gaps).sum();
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
    let [t0, t1] = cfg.scenario.evaluation_window_s;
    for (name, f) in &figures {
        let v = |k: &str| f[k].as_f64().unwrap_or(f64::NAN);
        eprintln!(
            "  {name:>5}: position {:.3} m, velocity {:.3} m/s, attitude {:.3}° against truth ({t0:.0}–{t1:.0} s); NEES {:.1}/{:.1}/{:.1}",
            v("pos_err_mean_m"),
            v("vel_err_mean_mps"),
            v("att_err_mean_deg"),
            v("nees_pos_median"),
            v("nees_vel_median"),
            v("nees_att_median"),
        );
    }
    for (topic, n) in &counts {
        eprintln!("  {topic:<24} {n:>7}");
    }
    Ok(())
}
