//! `fsvd launch`: the whole run as separate processes on one bus — truth, five sensor
//! emulators, the controller, one estimator per filter and the recorder — supervised until
//! the end, then summarised from the recording.

use super::nodes::{flag_value, ClockMode, NodeArgs, RunArgs};
use super::side_process::SideProcess;
use super::summary::{print_filter_lines, print_tracking_line, window_figures};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::bus::{Bus, BusLimits};
use fsvd::config::RunConfig;
use fsvd::eval::log::{errors_against, scored_against, Against, Traffic};
use fsvd::eval::tracking::tracking_of_log;
use fsvd::filters::{check_aiding, check_vehicle, AidingSet, FilterKind};
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::{Clock, Health};
use fsvd::recording::McapLog;
use fsvd::runtime::{install_stop_handlers, stop_requested, Participant, Roster};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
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
    /// Overwrite an existing output file.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    foxglove: super::bridge::foxglove::FoxgloveArgs,
    #[command(flatten)]
    zenoh: super::bridge::zenoh::ZenohArgs,
}

pub struct Process {
    /// `None` for a side process (the bridge): not of the roster.
    participant: Option<Participant>,
    name: String,
    child: Child,
    status: Option<ExitStatus>,
}

pub fn unique_run_name(args: &RunArgs, scenario: &str, seed: u64) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let clock = args.clock.name();
    format!(
        "{scenario}-s{seed}-{clock}-{}-{}",
        std::process::id(),
        nanos % 1_000_000_000
    )
}

/// The subcommand that runs participant `p`, with the flag naming its sensor or filter.
fn subcommand(p: Participant) -> Vec<String> {
    let with = |command: &str, flag: &str, value: String| vec![command.to_string(), flag.to_string(), value];
    match p {
        Participant::Truth => vec!["truth".to_string()],
        Participant::Sensor(kind) => with("sensor", "--kind", flag_value(&kind)),
        Participant::Control => vec!["control".to_string()],
        Participant::Estimator(filter) => with("estimate", "--filter", flag_value(&filter)),
        Participant::Record => vec!["record".to_string()],
        Participant::Replayer => vec!["play".to_string()],
    }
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

pub fn run(mut args: LaunchArgs) -> Result<()> {
    // Refuses `--feedback` with `--external-controller` before any child starts.
    let cfg = args.run.config()?;
    args.run.add_feedback_filter();
    anyhow::ensure!(
        !cfg.scenario.trajectory.is_car(),
        "{}: the car drive runs offline (fsvd sim) and its log replays through the bus (fsvd replay); the bus truth simulator flies the quadrotor",
        cfg.scenario.name
    );
    anyhow::ensure!(
        args.run.clock != ClockMode::Scaled,
        "--clock scaled is a replay's clock (fsvd replay --clock scaled --speed X); a simulated run is stepped or wall"
    );
    let wall = args.run.clock == ClockMode::Wall;
    // A filter or aiding set the quadrotor cannot fly with is refused here, in one line,
    // rather than by a child mid-start.
    check_aiding(args.run.aiding, false)?;
    for f in &args.run.filters {
        check_vehicle(*f, false)?;
    }
    args.run.validate()?;
    let run_name = unique_run_name(&args.run, &cfg.scenario.name, cfg.scenario.seed);
    let run_dir = PathBuf::from("logs").join(&run_name);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| run_dir.join(format!("{run_name}.mcap")));
    super::checks::output_file(
        &out,
        &super::checks::scenario_inputs(&args.run.scenario, &cfg),
        args.force,
    )?;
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
    // Validate the prefix here, in one line, rather than in ten children, and claim it before
    // any of them joins a service.
    let observer = Bus::new(&prefix, BusLimits::default())?;
    let _claim = fsvd::bus::claim::PrefixClaim::whole_run(&prefix)?;

    let roster = Roster::quadrotor(&args.run.filters, args.run.external_controller);
    let side = super::bridge::side_processes(&args.foxglove, &args.zenoh)?;
    let common = NodeArgs {
        run: args.run.clone(),
        prefix,
        log_dir: Some(log_dir.clone()),
    };
    let started = Instant::now();
    let processes = run_roster(
        &roster,
        |p, cmd| {
            if p == Participant::Record {
                cmd.arg("--out").arg(&out);
            }
        },
        &side,
        &common,
        &observer,
        &RunProgress {
            who: "fsvd launch",
            filters: &args.run.filters,
            // docs/design.md, "Clocks": in wall mode sensors and the controller may die; in
            // stepped mode any missing ack aborts anyway.
            survivable: &|p: Participant| wall && matches!(p, Participant::Sensor(_) | Participant::Control),
            ticks: cfg.scenario.ticks(),
            label: format!("{} {}", cfg.scenario.name, args.run.clock.name()),
            hidden: args.json,
            out: &out,
            log_dir: &log_dir,
        },
    )?;
    let wall_s = started.elapsed().as_secs_f64();
    let flown_on = if args.run.external_controller {
        "by the controller outside the run".to_string()
    } else {
        format!("on {}", cfg.controller.feedback)
    };
    let header = format!(
        "fsvd launch: {} seed {} — {:.0} s {}, flown {flown_on}",
        cfg.scenario.name,
        cfg.scenario.seed,
        cfg.scenario.duration_s,
        args.run.clock.name()
    );
    summarise(&Summary {
        header,
        clock: args.run.clock,
        json: args.json,
        cfg: &cfg,
        aiding: args.run.aiding,
        filters: &args.run.filters,
        out: &out,
        processes: &processes,
        wall_s,
        // A launch is scored against its own truth, sampled every tick.
        reference_gap_ns: fsvd::eval::ground::DEFAULT_REFERENCE_GAP_NS,
    })
}

/// How a run's progress is shown and where its files are.
pub struct RunProgress<'a> {
    /// The command, as it names itself in its messages (`fsvd launch`).
    pub who: &'static str,
    /// Filters whose live error against the truth the progress line shows.
    pub filters: &'a [FilterKind],
    /// Processes whose death the run survives (reported, not fatal).
    pub survivable: &'a dyn Fn(Participant) -> bool,
    pub ticks: u64,
    pub label: String,
    pub hidden: bool,
    pub out: &'a Path,
    pub log_dir: &'a Path,
}

/// How long a launch waits for a side process to say it is ready before it starts without it.
const SIDE_READY_WAIT: Duration = Duration::from_secs(10);

/// Waits for side process `name` to publish its first health sample, until it exits, a stop is
/// asked for or `SIDE_READY_WAIT` has passed; only the first is an answer, the rest are said.
fn wait_ready(
    name: &str,
    mut health: fsvd::bus::BusSubscriber<Health>,
    processes: &mut [Process],
    who: &str,
) -> Result<()> {
    let deadline = Instant::now() + SIDE_READY_WAIT;
    loop {
        if health.try_receive()?.is_some() || stop_requested() {
            return Ok(());
        }
        if let Some(p) = processes.iter_mut().find(|p| p.name == name) {
            if let Some(status) = p.child.try_wait().ok().flatten() {
                p.status = Some(status);
                eprintln!("{who}: `{name}` exited with {status} before it was ready; the run goes on without it");
                return Ok(());
            }
        }
        if Instant::now() >= deadline {
            eprintln!(
                "{who}: `{name}` not ready after {} s; the run starts without waiting for it",
                SIDE_READY_WAIT.as_secs()
            );
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Starts the `side` processes, then one process per participant of `roster`, each with its
/// subcommand, what `extra` adds for it and the run's `common` flags; supervises them with a
/// progress bar from the run's `/clock` until every participant has exited (then stops the
/// side processes), and stops them all when a participant fails or a stop is requested.
pub fn run_roster(
    roster: &Roster,
    extra: impl Fn(Participant, &mut Command),
    side: &[SideProcess],
    common: &NodeArgs,
    observer: &Bus,
    progress: &RunProgress,
) -> Result<Vec<Process>> {
    let mut clock_in = observer.subscriber::<Clock>(topics::CLOCK)?;
    let mut live = LiveFigures::new(observer, progress.filters, roster)?;
    let exe = std::env::current_exe().context("cannot find the fsvd executable")?;
    install_stop_handlers();
    let common = common.to_args();
    let mut processes = Vec::new();
    // Subscribed before they start, so that their first sample is not missed.
    let mut readiness = side
        .iter()
        .filter(|s| s.ready_first)
        .map(|s| Ok((s.name.clone(), observer.subscriber::<Health>(&topics::health(&s.name))?)))
        .collect::<Result<Vec<_>>>()?;
    // The side processes first, so that a viewer sees the run from its first tick.
    let commands = side
        .iter()
        .map(|s| (None, s.name.clone(), s.args.clone()))
        .chain(roster.participants.iter().map(|&p| (Some(p), p.name(), subcommand(p))));
    for (participant, name, args) in commands {
        if participant.is_some() {
            for (side_name, health) in readiness.drain(..) {
                wait_ready(&side_name, health, &mut processes, progress.who)?;
            }
        }
        let mut cmd = Command::new(&exe);
        cmd.args(args);
        if let Some(p) = participant {
            extra(p, &mut cmd);
        }
        cmd.args(&common)
            .env(super::LAUNCHED_ENV, std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        let child = match cmd.spawn() {
            Ok(child) => child,
            Err(e) => {
                // Those already started would otherwise wait for the rest until they time out.
                stop_all(&mut processes);
                return Err(e).with_context(|| format!("cannot start `{name}`"));
            }
        };
        eprintln!("{}: {name} pid {}", progress.who, child.id());
        processes.push(Process {
            participant,
            name,
            child,
            status: None,
        });
    }
    let (out, log_dir) = (progress.out, progress.log_dir);
    let bar = if progress.hidden {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(progress.ticks)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{bar:40}] {pos}/{len} ticks, {elapsed} elapsed")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(progress.label.clone());
    let failure = loop {
        if stop_requested() {
            break Some("interrupted (SIGINT/SIGTERM)".to_string());
        }
        let mut failed = None;
        for p in processes.iter_mut().filter(|p| p.status.is_none()) {
            if let Some(status) = p.child.try_wait().ok().flatten() {
                p.status = Some(status);
                let log = log_dir.join(format!("{}.log", p.name));
                if status.success() {
                    continue;
                }
                if p.participant.is_none_or(|p| (progress.survivable)(p)) {
                    // Live, a sensor or the controller may die: the estimators flag it and go on.
                    bar.suspend(|| {
                        eprintln!(
                            "{}: `{}` exited with {status} (its log: {}); the run goes on without it",
                            progress.who,
                            p.name,
                            log.display()
                        )
                    });
                } else if failed.is_none() {
                    failed = Some(format!(
                        "`{}` exited with {status} (its log: {})",
                        p.name,
                        log.display()
                    ));
                }
            }
        }
        if failed.is_some() {
            break failed;
        }
        if processes.iter().all(|p| p.status.is_some() || p.participant.is_none()) {
            // The run is over: a side process still serving it is stopped.
            stop_all(&mut processes);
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
        if let Some(line) = live.update()? {
            bar.set_message(format!("{} | {line}", progress.label));
        }
    };
    bar.finish_and_clear();
    if let Some(reason) = failure {
        stop_all(&mut processes);
        anyhow::bail!("run aborted: {reason}; the recording so far is {}", out.display());
    }
    Ok(processes)
}

/// What a run's summary is made of.
pub struct Summary<'a> {
    pub header: String,
    pub clock: ClockMode,
    pub json: bool,
    pub cfg: &'a RunConfig,
    pub aiding: AidingSet,
    pub filters: &'a [FilterKind],
    pub out: &'a Path,
    pub processes: &'a [Process],
    pub wall_s: f64,
    /// The largest gap between reference samples interpolated across, ns.
    pub reference_gap_ns: u64,
}

/// The summary of a finished run, from its recording: message counts, sequence gaps and
/// every filter's figures against the recorded truth (or, without one, the reference).
pub fn summarise(s: &Summary) -> Result<()> {
    let log = McapLog::open(s.out)?;
    let messages = log.messages()?;
    let traffic = Traffic::of(&messages);
    // A replayed drive has a reference and no truth: its figures are against the reference.
    let has_truth = messages.iter().any(|m| m.topic == fsvd::messages::topics::TRUTH_STATE);
    let against = if has_truth { Against::Truth } else { Against::Reference };
    let filters = FilterKind::names(s.filters);
    let mut result = errors_against(
        s.cfg,
        &messages,
        &filters,
        &scored_against(&messages, against, s.reference_gap_ns),
        against,
    );
    if against == Against::Truth {
        result.tracking = tracking_of_log(s.cfg, &messages);
    }
    let tracking = result.tracking;
    let mut figures = window_figures(s.cfg, s.aiding, &filters, result);
    let never = super::summary::starts(s.cfg, s.aiding, s.filters, &messages, &mut figures);
    let pids: BTreeMap<&str, u32> = s.processes.iter().map(|p| (p.name.as_str(), p.child.id())).collect();
    let gaps: u64 = traffic.sequence_gaps.values().sum();
    // Per process, from its health reports: final losses and, on the scaled clock, the
    // lateness of its ticks (median of the per-second medians, worst p99, worst).
    let mut reports: BTreeMap<String, Vec<fsvd::messages::Health>> = BTreeMap::new();
    for m in &messages {
        if let AnyMessage::Health(h) = m.message {
            reports
                .entry(m.topic.trim_start_matches("/health/").to_string())
                .or_default()
                .push(h);
        }
    }
    let mut health = serde_json::Map::new();
    let machine_late = (s.clock == ClockMode::Wall).then(|| machine_late_wakes(&messages));
    for (process, r) in &reports {
        let Some(last) = r.last() else { continue };
        let us = |f: fn(&fsvd::messages::Health) -> u64| r.iter().map(|h| f(h) as f64 * 1e-3).collect::<Vec<_>>();
        let worst = |v: Vec<f64>| v.into_iter().fold(0.0, f64::max);
        let mut entry = serde_json::json!({
            "ticks": last.ticks,
            "drops": last.drops,
            "skipped_ticks": last.skipped_ticks,
            "wake_late_p50_us": fsvd::eval::stats::median(&us(|h| h.wake_late_p50_ns)),
            "wake_late_p99_us": worst(us(|h| h.wake_late_p99_ns)),
            "wake_late_max_us": worst(us(|h| h.wake_late_max_ns)),
        });
        if let (Some(machine), true) = (machine_late, process.starts_with("estimate-")) {
            entry["deadline_missed"] = last.deadline_missed.into();
            entry["missed_late_wake"] = last.missed_late_wake.into();
            entry["missed_long_compute"] = last.missed_long_compute.into();
            entry["ticks_started_without_a_due_input"] = last.missed_late_input.into();
            entry["machine_late_wakes"] = machine.into();
            entry["input_to_estimate_p50_us"] = (last.input_to_estimate_p50_ns as f64 * 1e-3).into();
            entry["input_to_estimate_p99_us"] = (last.input_to_estimate_p99_ns as f64 * 1e-3).into();
            entry["status"] = last.status.into();
            entry["late_samples"] = last.late_samples.into();
            entry["rejected"] = last.rejected_by_reason().into_iter().collect();
        }
        health.insert(process.clone(), entry);
    }
    if s.json {
        let summary = serde_json::json!({
            "scenario": s.cfg.scenario.name,
            "seed": s.cfg.scenario.seed,
            "clock": s.clock.name(),
            "duration_s": s.cfg.scenario.duration_s,
            "wall_s": s.wall_s,
            "out": s.out.display().to_string(),
            "window_s": s.cfg.scenario.evaluation_window_s,
            "against": against.name(),
            "processes": pids,
            "messages": traffic.counts,
            "sequence_gaps": gaps,
            "health": health,
            "tracking": tracking.map(|t| t.to_json()),
            "filters": figures,
            "never_started": never,
        });
        return super::print_line(&summary.to_string());
    }
    let total: u64 = traffic.counts.values().sum();
    eprintln!(
        "{} across {} processes in {:.1} s wall; {} messages, {} sequence gaps → {}",
        s.header,
        s.processes.len(),
        s.wall_s,
        total,
        gaps,
        s.out.display()
    );
    // A filter that never started has no figures to print, only its reason.
    let started = figures.iter().filter(|(name, _)| !never.contains_key(*name));
    print_filter_lines(s.cfg, started, against);
    for (name, why) in &never {
        eprintln!("  {name:>5}: no estimate: never started: {why}");
    }
    print_tracking_line(s.cfg, tracking.as_ref());
    if s.clock == ClockMode::Scaled {
        if let Some(h) = health.get(fsvd::runtime::REPLAYER) {
            eprintln!(
                "  scaled clock: ticks published late by median {:.0} µs, p99 {:.0} µs, max {:.0} µs",
                h["wake_late_p50_us"].as_f64().unwrap_or(f64::NAN),
                h["wake_late_p99_us"].as_f64().unwrap_or(f64::NAN),
                h["wake_late_max_us"].as_f64().unwrap_or(f64::NAN)
            );
        }
    }
    for (topic, n) in &traffic.counts {
        eprintln!("  {topic:<24} {n:>7}");
    }
    Ok(())
}

/// Ticks at which the truth simulator itself woke more than 1 ms late, from its recorded
/// publications (it stamps the state valid at t_k with its run time as it wakes for t_k, on
/// the epoch it set): what the machine did to every process of the run, against which an
/// estimator's late wake-ups are judged.
fn machine_late_wakes(messages: &[fsvd::recording::LoggedMessage]) -> u64 {
    const LATE_NS: u64 = 1_000_000;
    messages
        .iter()
        .filter(|m| m.topic == fsvd::messages::topics::TRUTH_STATE)
        .filter(|m| {
            let (valid, published) = (m.message.t_valid_ns(), m.message.t_pub_ns());
            valid.is_multiple_of(fsvd::messages::TICK_NS) && published > valid + LATE_NS
        })
        .count() as u64
}

/// What the progress line shows while a run goes: each filter's position error against the
/// truth at its latest estimate, and the estimators' missed deadlines from their health.
struct LiveFigures {
    truth_in: fsvd::bus::BusSubscriber<fsvd::messages::TruthState>,
    estimates_in: Vec<(String, fsvd::bus::BusSubscriber<fsvd::messages::Estimate>)>,
    health_in: Vec<fsvd::bus::BusSubscriber<fsvd::messages::Health>>,
    truth: std::collections::VecDeque<fsvd::messages::TruthState>,
    errors: BTreeMap<String, f64>,
    missed: BTreeMap<u32, u64>,
}

impl LiveFigures {
    fn new(bus: &Bus, filters: &[FilterKind], roster: &Roster) -> Result<Self> {
        Ok(Self {
            truth_in: bus.subscriber(topics::TRUTH_STATE)?,
            estimates_in: filters
                .iter()
                .map(|f| Ok((f.name().to_string(), bus.subscriber(&topics::estimate(f.name()))?)))
                .collect::<Result<_>>()?,
            health_in: roster
                .participants
                .iter()
                .filter(|p| matches!(p, Participant::Estimator(_)))
                .map(|p| Ok(bus.subscriber(&topics::health(&p.name()))?))
                .collect::<Result<_>>()?,
            truth: Default::default(),
            errors: BTreeMap::new(),
            missed: BTreeMap::new(),
        })
    }

    /// Takes in what arrived; the progress line's figures when there is anything to show.
    fn update(&mut self) -> Result<Option<String>> {
        while let Some(t) = self.truth_in.try_receive()? {
            self.truth.push_back(t);
            // Two seconds of truth at 500 Hz: estimates are never older than that.
            if self.truth.len() > 1000 {
                self.truth.pop_front();
            }
        }
        for (name, sub) in &mut self.estimates_in {
            while let Some(e) = sub.try_receive()? {
                if let Some(t) = self.truth.iter().rev().find(|t| t.t_valid_ns == e.t_valid_ns) {
                    let err = (0..3).map(|i| (e.p_n_m[i] - t.p_n_m[i]).powi(2)).sum::<f64>().sqrt();
                    self.errors.insert(name.clone(), err);
                }
            }
        }
        for sub in &mut self.health_in {
            while let Some(h) = sub.try_receive()? {
                self.missed.insert(h.pid, h.deadline_missed);
            }
        }
        if self.errors.is_empty() {
            return Ok(None);
        }
        let errors: Vec<String> = self.errors.iter().map(|(f, e)| format!("{f} {e:.2} m")).collect();
        Ok(Some(format!(
            "{} | deadlines missed {}",
            errors.join(", "),
            self.missed.values().sum::<u64>()
        )))
    }
}
