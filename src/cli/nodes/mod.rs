//! The processes of a bus run (docs/design.md, "Processes"), one subcommand each: thin shells
//! that wire bus endpoints and the stepped clock to the same library pieces the offline run
//! steps, in the same order, so that both give the same bits.

pub mod control;
pub mod estimate;
pub mod record;
pub mod replay;
pub mod sensor;
pub mod truth;

use super::feedback::{add_feedback_filter, set_feedback, FeedbackSource};
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use fsvd::bus::claim::PrefixClaim;
use fsvd::bus::{Bus, BusLimits, BusPublisher, BusSubscriber};
use fsvd::config::{number, RunConfig, Validate, Validator};
use fsvd::filters::{AidingSet, FilterKind};
use fsvd::messages::topics;
use fsvd::messages::{Clock, Health, CLOCK_MODE_SCALED, CLOCK_MODE_STEPPED, CONTRACT_VERSION};
use fsvd::runtime::deadline::DeadlineMonitor;
use fsvd::runtime::realtime::{self, monotonic_ns, RealtimeOptions};
use fsvd::runtime::stepped::{Stepped, SteppedError};
use fsvd::runtime::stop_requested;
use fsvd::runtime::Roster;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockMode {
    /// Lockstep ticks, deterministic, as fast as the machine allows.
    Stepped,
    /// Ticks on `/clock` as the replayer drives it at `--speed X` times real time.
    Scaled,
    /// CLOCK_MONOTONIC, live (the real-time issue).
    Wall,
}

impl ClockMode {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Stepped => "stepped",
            Self::Scaled => "scaled",
            Self::Wall => "wall",
        }
    }
}

/// What produces a run's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Inputs {
    /// The truth simulator, the sensor emulators and the controller.
    Sim,
    /// One replayer of a recorded log.
    Replay,
}

/// What every process of a run is told, identically.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct RunArgs {
    /// Built-in scenario name or path to a scenario TOML file.
    #[arg(long, default_value = "reference-flight-v1")]
    pub scenario: String,
    /// Seed of every random stream (overrides the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Duration in seconds (overrides the scenario's).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Comma-separated filters of the run.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [FilterKind::Fsvd, FilterKind::Ins])]
    pub filters: Vec<FilterKind>,
    /// Aiding set of the filters: thesis or full on the quadrotor, ground or ground-no-odometer on a car.
    #[arg(long, value_enum, default_value_t = AidingSet::Thesis)]
    pub aiding: AidingSet,
    /// Clock mode.
    #[arg(long, value_enum, default_value_t = ClockMode::Stepped)]
    pub clock: ClockMode,
    /// Speed of the scaled clock: run seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Wall clock: how long after each tick the estimator wakes, ms (its samples arrive by then).
    #[arg(long, default_value_t = fsvd::runtime::clock::DEFAULT_GRACE_MS)]
    pub grace_ms: f64,
    /// Wall clock: how long after its tick an estimate is due, ms.
    #[arg(long, default_value_t = fsvd::runtime::clock::DEFAULT_BUDGET_MS)]
    pub budget_ms: f64,
    /// Wall clock: how far ahead of the run's time a sample may be stamped, ms; beyond it a
    /// sample is refused (and counted), never fused and never moving the clock.
    #[arg(long, default_value_t = DEFAULT_FUTURE_HORIZON_MS)]
    pub future_horizon_ms: f64,
    /// Wall clock: SCHED_FIFO priority (1–99) for every process's loop; refused → a warning.
    /// Without it the estimators alone take priority 10 where the system permits it.
    #[arg(long)]
    pub rt_priority: Option<i32>,
    /// Wall clock: lock every process's memory (mlockall); refused → a warning.
    #[arg(long)]
    pub lock_memory: bool,
    /// Wall clock: timer slack of every loop, ns (the kernel's default is 50 000).
    #[arg(long)]
    pub timer_slack_ns: Option<u64>,
    /// The motor commands come from a flight controller outside the run (CONTRACT.md): no
    /// `fsvd control` is started or waited for. Wall clock only.
    #[arg(long)]
    pub external_controller: bool,
    /// What the run's flight controller flies on, over the controller file's `feedback`; the
    /// named filter joins `--filters` when missing. Not with `--external-controller`.
    #[arg(long, value_enum)]
    pub feedback: Option<FeedbackSource>,
    /// What produces the inputs: the simulation, or a replayer.
    #[arg(long, value_enum, default_value_t = Inputs::Sim)]
    pub inputs: Inputs,
    /// Seconds a participant may take to ack a tick before the run aborts.
    #[arg(long, default_value_t = 5.0)]
    pub ack_timeout: f64,
}

/// How far ahead of the run's time a sample may be stamped on the wall clock by default: a
/// sensor's sample is never valid after it arrives, so this only allows for clock differences
/// between machines; anything beyond is refused and counted in `/health` `rejected_samples`.
pub const DEFAULT_FUTURE_HORIZON_MS: f64 = 500.0;
/// The span, from the first sample, over which the wall-clock epoch takes the least delayed
/// arrival; after it the epoch is fixed.
const EPOCH_SETTLE_NS: u64 = 200_000_000;

/// The SCHED_FIFO priority of a wall-clock estimator's loop without `--rt-priority`: above
/// every normally scheduled process, below the kernel's own real-time threads.
const ESTIMATOR_FIFO_PRIORITY: i32 = 10;

/// Where a process of a run connects and logs.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct NodeArgs {
    #[command(flatten)]
    pub run: RunArgs,
    /// Prefix of this run's iceoryx2 services (letters, digits, `-`, `_`).
    #[arg(long)]
    pub prefix: String,
    /// Folder for this process's log file.
    #[arg(long)]
    pub log_dir: Option<PathBuf>,
}

/// The text clap parses back into `value`.
pub fn flag_value<T: ValueEnum>(value: &T) -> String {
    value
        .to_possible_value()
        .map(|v| v.get_name().to_string())
        .expect("only a variant marked `#[value(skip)]` has no flag value, and none is")
}

impl NodeArgs {
    /// The flags a launcher gives each process of its run: every field, in the text its
    /// parser reads back into the same value (a test holds them to that; a new field does not
    /// compile until it is written here).
    pub fn to_args(&self) -> Vec<String> {
        let RunArgs {
            scenario,
            seed,
            duration,
            filters,
            aiding,
            clock,
            speed,
            grace_ms,
            budget_ms,
            future_horizon_ms,
            rt_priority,
            lock_memory,
            timer_slack_ns,
            external_controller,
            feedback,
            inputs,
            ack_timeout,
        } = &self.run;
        let mut a: Vec<String> = Vec::new();
        let mut flag = |name: &str, value: Option<String>| {
            if let Some(v) = value {
                a.extend([name.to_string(), v]);
            }
        };
        flag("--scenario", Some(scenario.clone()));
        flag("--seed", seed.map(|s| s.to_string()));
        flag("--duration", duration.map(|d| d.to_string()));
        let filters: Vec<String> = filters.iter().map(flag_value).collect();
        flag("--filters", Some(filters.join(",")));
        flag("--aiding", Some(flag_value(aiding)));
        flag("--clock", Some(flag_value(clock)));
        flag("--speed", Some(speed.to_string()));
        flag("--grace-ms", Some(grace_ms.to_string()));
        flag("--budget-ms", Some(budget_ms.to_string()));
        flag("--future-horizon-ms", Some(future_horizon_ms.to_string()));
        flag("--rt-priority", rt_priority.map(|p| p.to_string()));
        flag("--timer-slack-ns", timer_slack_ns.map(|n| n.to_string()));
        flag("--feedback", feedback.as_ref().map(flag_value));
        flag("--inputs", Some(flag_value(inputs)));
        flag("--ack-timeout", Some(ack_timeout.to_string()));
        let NodeArgs {
            run: _,
            prefix,
            log_dir,
        } = self;
        flag("--prefix", Some(prefix.clone()));
        flag("--log-dir", log_dir.as_ref().map(|d| d.display().to_string()));
        for (set, name) in [
            (lock_memory, "--lock-memory"),
            (external_controller, "--external-controller"),
        ] {
            if *set {
                a.push(name.to_string());
            }
        }
        a
    }
}

impl RunArgs {
    /// The scenario with the command line's overrides, `--feedback` included.
    pub fn config(&self) -> Result<RunConfig> {
        let mut cfg = resolve_config(&self.scenario, self.seed, self.duration)?;
        if let Some(source) = self.feedback {
            anyhow::ensure!(
                !self.external_controller,
                "--feedback {} sets what the run's own flight controller flies on: with --external-controller the controller outside the run decides",
                source.name()
            );
            set_feedback(&mut cfg, source)?;
        }
        Ok(cfg)
    }

    /// The filters of the run, with the one the controller flies on added when missing.
    pub fn add_feedback_filter(&mut self) {
        add_feedback_filter(self.feedback, &mut self.filters);
    }

    pub fn ack_timeout(&self) -> Result<Duration> {
        anyhow::ensure!(
            self.ack_timeout.is_finite() && self.ack_timeout > 0.0 && self.ack_timeout <= MAX_ACK_TIMEOUT_S,
            "--ack-timeout must lie in (0, {MAX_ACK_TIMEOUT_S}] s (got {})",
            number(self.ack_timeout)
        );
        Ok(Duration::from_secs_f64(self.ack_timeout))
    }

    /// Every flag of the run, checked once in the launcher before any child starts (and again
    /// in each child, which may be started by hand).
    pub fn validate(&self) -> Result<()> {
        super::checks::distinct_filters(&self.filters)?;
        anyhow::ensure!(
            !self.external_controller || self.clock == ClockMode::Wall,
            "--external-controller needs --clock wall: an outside controller does not take part in the stepped clock's acks"
        );
        anyhow::ensure!(
            self.clock != ClockMode::Wall || self.inputs == Inputs::Sim,
            "--clock wall is a live run's clock: replay on stepped or scaled"
        );
        anyhow::ensure!(
            self.speed.is_finite() && self.speed > 0.0 && self.speed <= MAX_SPEED,
            "--speed must lie in (0, {MAX_SPEED}] (got {})",
            number(self.speed)
        );
        anyhow::ensure!(
            self.grace_ms >= 0.0 && self.budget_ms > self.grace_ms && self.budget_ms < 10.0,
            "--grace-ms {} and --budget-ms {} must satisfy 0 ≤ grace < budget < 10 ms (one tick)",
            number(self.grace_ms),
            number(self.budget_ms)
        );
        anyhow::ensure!(
            self.future_horizon_ms.is_finite() && self.future_horizon_ms > 0.0,
            "--future-horizon-ms {}: must be a positive number of milliseconds",
            number(self.future_horizon_ms)
        );
        if let Some(p) = self.rt_priority {
            anyhow::ensure!(
                (1..=99).contains(&p),
                "--rt-priority must lie in [1, 99] (SCHED_FIFO's range; got {p})"
            );
        }
        self.ack_timeout()?;
        Ok(())
    }
}

/// Longest `--ack-timeout`: a participant silent for a day is dead.
const MAX_ACK_TIMEOUT_S: f64 = 86_400.0;

/// Fastest scaled replay asked for: a tick every 10 µs of wall time.
const MAX_SPEED: f64 = 1000.0;

/// The scenario with the command line's overrides.
pub fn resolve_config(scenario: &str, seed: Option<u64>, duration: Option<f64>) -> Result<RunConfig> {
    let mut cfg = RunConfig::resolve(scenario)?;
    if let Some(seed) = seed {
        cfg.scenario.seed = seed;
    }
    if let Some(duration) = duration {
        cfg.scenario.set_duration(duration);
        // The flag is held to the range of the field it sets, as a file's duration_s is.
        cfg.scenario.validate(&Validator::new("--duration"))?;
    }
    Ok(cfg)
}

/// A process's connection to its run: the bus, the clock protocol and its health topic.
/// On the stepped clock the participants ack every tick; on the scaled clock they use the
/// same protocol only to connect, then follow `/clock`.
pub struct Node {
    pub bus: Bus,
    pub clock: Stepped,
    pub mode: ClockMode,
    health: BusPublisher<Health>,
    pub ticks: u64,
    /// Scaled and wall clock: samples lost to full buffers.
    pub drops: u64,
    /// Ticks of `/clock` never seen, lost to a full buffer.
    lost_clock_ticks: u64,
    /// The loop's deadlines (a loop of its own: the truth simulator's, the replayer's, the
    /// estimator's in wall mode), for the health topic.
    pub deadlines: DeadlineMonitor,
    /// Inputs that went silent past their timeout, and samples that came too late to fuse.
    pub input_timeouts: u64,
    pub late_samples: u64,
    /// Wall clock: CLOCK_MONOTONIC at the run's t = 0, as the earliest `/clock` sample says
    /// (it is published at epoch + t_k; the earliest arrival is the least delayed).
    pub epoch_ns: Option<u64>,
    /// When the first sample set the epoch: it settles over `EPOCH_SETTLE_NS`, then is fixed.
    epoch_first_ns: Option<u64>,
    /// Samples stamped beyond `future_horizon_ns` ahead of the run's time, refused.
    pub future_samples: u64,
    /// `--future-horizon-ms`.
    pub future_horizon_ns: u64,
    /// Per input (`SOURCE_*`), samples dropped before the filter: copies, ones sent after
    /// later ones, and a flooding publisher's.
    pub duplicate_by_input: [u64; 8],
    pub out_of_order_by_input: [u64; 8],
    pub flood_by_input: [u64; 8],
    /// The filter's own refusals by verdict (`Estimate.rejected_count` is their sum).
    pub refused_gate: u64,
    pub refused_not_finite: u64,
    pub refused_bad_variance: u64,
    /// `STATUS_*` of the process's latest output (an estimator's estimate).
    pub status: u8,
    time_started: bool,
    last_tick_ns: u64,
    /// The process's name in the run, for its messages.
    name: String,
    _claim: Option<PrefixClaim>,
}

/// Health goes out once per second of run time.
const HEALTH_EVERY_TICKS: u64 = 100;

impl Node {
    /// Connects process `name` of the run that `cfg` (the resolved `args.run`) describes.
    pub fn connect(args: &NodeArgs, cfg: &RunConfig, name: &str) -> Result<Self> {
        anyhow::ensure!(
            args.run.clock != ClockMode::Scaled || args.run.inputs == Inputs::Replay,
            "--clock scaled needs a replayer to drive /clock (fsvd replay --clock scaled)"
        );
        args.run.validate()?;
        if args.run.clock == ClockMode::Wall {
            let options = RealtimeOptions {
                // The recorder's zstd chunks would take the CPU from the loops for milliseconds
                // at a time: it stays on normal scheduling. The estimators, whose deadlines are
                // the run's, get the priority; the producers that feed them one below.
                fifo_priority: args.run.rt_priority.filter(|_| name != "record").map(|p| {
                    if name.starts_with("estimate-") {
                        p
                    } else {
                        (p - 1).max(1)
                    }
                }),
                lock_memory: args.run.lock_memory,
                timer_slack_ns: args.run.timer_slack_ns,
            };
            for refused in realtime::apply(&options) {
                tracing::warn!("{name}: {refused}");
            }
            // Unasked, an estimator still takes a low real-time priority where the system
            // permits it: at each tick every process of the run wakes at once on two cores,
            // and under the fair scheduler the estimator, the heaviest of them, got the CPU
            // last, 2–5 ms late where the truth woke in time.
            if args.run.rt_priority.is_none() && name.starts_with("estimate-") {
                let default = RealtimeOptions {
                    fifo_priority: Some(ESTIMATOR_FIFO_PRIORITY),
                    ..Default::default()
                };
                for refused in realtime::apply(&default) {
                    tracing::info!("{name}: {refused}");
                }
            }
        }
        let bus = Bus::new(&args.prefix, BusLimits::default())?;
        // The launcher holds its run's prefix for its children; started by hand, a process
        // holds its own name on it.
        let claim = match std::env::var_os(crate::cli::LAUNCHED_ENV) {
            Some(_) => None,
            None => Some(PrefixClaim::participant(&args.prefix, name)?),
        };
        let roster = match args.run.inputs {
            Inputs::Sim => Roster::quadrotor(&args.run.filters, args.run.external_controller),
            Inputs::Replay => Roster::replay(&args.run.filters),
        };
        let clock = Stepped::new(&bus, &roster, name, args.run.ack_timeout()?)?;
        let health = bus.publisher::<Health>(&topics::health(name))?;
        Ok(Self {
            bus,
            clock,
            mode: args.run.clock,
            health,
            ticks: 0,
            drops: 0,
            lost_clock_ticks: 0,
            deadlines: DeadlineMonitor::default(),
            input_timeouts: 0,
            late_samples: 0,
            epoch_ns: None,
            epoch_first_ns: None,
            future_samples: 0,
            future_horizon_ns: (args.run.future_horizon_ms * 1e6) as u64,
            duplicate_by_input: [0; 8],
            out_of_order_by_input: [0; 8],
            flood_by_input: [0; 8],
            refused_gate: 0,
            refused_not_finite: 0,
            refused_bad_variance: 0,
            status: fsvd::messages::STATUS_VALID,
            time_started: false,
            last_tick_ns: cfg.scenario.ticks() * fsvd::messages::TICK_NS,
            name: name.to_string(),
            _claim: claim,
        })
    }

    /// A subscriber's losses: an error on the stepped clock, where nothing may be lost; on the
    /// scaled clock a count for the health topic and one warning per new loss.
    /// Called every tick for every input: it formats nothing unless something was lost.
    pub fn losses(&mut self, topic: &str, lost_now: u64, lost_before: &mut u64) -> Result<()> {
        if self.mode == ClockMode::Stepped {
            anyhow::ensure!(
                lost_now == 0,
                "{}: {topic}: {lost_now} samples lost in stepped mode (a subscriber buffer overflowed)",
                self.name
            );
            return Ok(());
        }
        if lost_now > *lost_before {
            tracing::warn!(
                "{}: {topic}: {} samples lost to a full buffer",
                self.name,
                lost_now - *lost_before
            );
            self.drops += lost_now - *lost_before;
            *lost_before = lost_now;
        }
        Ok(())
    }

    /// An input's samples dropped before the filter (`InputDrops`, the subscriber's counts
    /// now and as last seen): counted per input, and warned of when a count passes a power of
    /// two, however many came at once.
    pub fn dropped(&mut self, topic: &str, rank: usize, now: InputDrops, seen: &mut InputDrops) {
        if now == *seen {
            return;
        }
        let name = &self.name;
        let count = |by_input: &mut [u64; 8], now: u64, before: u64, what: &str| {
            let Some(slot) = by_input.get_mut(rank) else { return };
            let total = *slot + now.saturating_sub(before);
            if slot.checked_ilog2() != total.checked_ilog2() {
                tracing::warn!("{name}: {topic}: {what}: dropped ({total} so far)");
            }
            *slot = total;
        };
        count(
            &mut self.duplicate_by_input,
            now.duplicates,
            seen.duplicates,
            "a sample whose sequence number its publisher had sent before (a copy)",
        );
        count(
            &mut self.out_of_order_by_input,
            now.out_of_order,
            seen.out_of_order,
            "a sample whose sequence number its publisher had passed (out of order)",
        );
        count(
            &mut self.flood_by_input,
            now.flooded,
            seen.flooded,
            "a sample of a publisher flooding the input beyond its rate",
        );
        *seen = now;
    }

    /// The refusals of the filter in its innovation records, by verdict.
    pub fn refused_by_filter(&mut self, verdict: u8) {
        use fsvd::messages::{VERDICT_REJECTED_BAD_VARIANCE, VERDICT_REJECTED_GATE, VERDICT_REJECTED_NOT_FINITE};
        match verdict {
            VERDICT_REJECTED_GATE => self.refused_gate += 1,
            VERDICT_REJECTED_NOT_FINITE => self.refused_not_finite += 1,
            VERDICT_REJECTED_BAD_VARIANCE => self.refused_bad_variance += 1,
            _ => {}
        }
    }

    /// The next tick this process handles after `t_k` was due: on the stepped clock `t_k`
    /// itself, once `producers` have acked it; on the others the next tick `/clock` announces.
    pub fn next_tick(&mut self, clock_in: &mut BusSubscriber<Clock>, producers: &[usize], t_k: u64) -> Result<u64> {
        if self.mode == ClockMode::Stepped {
            self.clock.wait_done(producers, t_k)?;
            return Ok(t_k);
        }
        Ok(self.next_clock(clock_in)?.t_valid_ns)
    }

    /// Scaled and wall clock: the next tick on `/clock`, or `None` once a stop is requested. Until time
    /// starts the participant keeps announcing its ports; after that, a silent `/clock` for
    /// longer than the ack timeout means the replayer died.
    pub fn next_clock(&mut self, clock_in: &mut BusSubscriber<Clock>) -> Result<Clock> {
        let started = Instant::now();
        let limit = if self.time_started {
            self.clock.timeout()
        } else {
            self.clock.connect_timeout()
        };
        loop {
            if let Some(c) = clock_in.try_receive()? {
                let skipped = clock_in.lost.saturating_sub(self.lost_clock_ticks);
                if skipped > 0 {
                    tracing::warn!(
                        "{skipped} ticks of /clock lost before t = {:.2} s: not handled",
                        c.t_valid_ns as f64 * 1e-9
                    );
                    self.lost_clock_ticks = clock_in.lost;
                    self.deadlines.skipped_ticks += skipped;
                }
                self.observe_epoch(c.t_valid_ns);
                self.time_started = true;
                return Ok(c);
            }
            if stop_requested() {
                return Err(SteppedError::Stopped.into());
            }
            anyhow::ensure!(
                started.elapsed() < limit,
                "no /clock for {:.0} s: the replayer stopped or died",
                limit.as_secs_f64()
            );
            if !self.time_started {
                self.clock.announce_if_due()?;
            }
            clock_in.wait(Duration::from_millis(50))?;
        }
    }

    /// Publishes `/health/<process>` at t_k when a second has passed, then acks t_k on the
    /// stepped clock.
    pub fn tick_done(&mut self, t_k: u64) -> Result<()> {
        // The last tick reports too, before its ack, so the recording has the final counts.
        if self.ticks.is_multiple_of(HEALTH_EVERY_TICKS) || t_k >= self.last_tick_ns {
            self.report(t_k)?;
        }
        self.ticks += 1;
        if self.mode == ClockMode::Stepped {
            self.clock.ack(t_k)?;
        }
        Ok(())
    }

    /// A sample valid at `t_valid_ns` arrived now: on the wall clock, the run's epoch is at
    /// most now − t_valid. The epoch settles over the samples of its first `EPOCH_SETTLE_NS`
    /// and is fixed after, so no later sample can move it; a sample stamped more than
    /// `--future-horizon-ms` ahead of the run's time (or before the machine's boot) is
    /// implausible: counted and refused (`false`).
    pub fn observe_epoch(&mut self, t_valid_ns: u64) -> bool {
        if self.mode != ClockMode::Wall {
            return true;
        }
        let now = monotonic_ns();
        let plausible = match self.epoch_ns {
            None => t_valid_ns <= now,
            Some(e) => t_valid_ns <= now.saturating_sub(e).saturating_add(self.future_horizon_ns),
        };
        if !plausible {
            self.future_samples += 1;
            return false;
        }
        let candidate = now - t_valid_ns.min(now);
        match (self.epoch_ns, self.epoch_first_ns) {
            (None, _) => {
                self.epoch_ns = Some(candidate);
                self.epoch_first_ns = Some(now);
            }
            (Some(e), Some(first)) if now < first + EPOCH_SETTLE_NS => self.epoch_ns = Some(e.min(candidate)),
            _ => {}
        }
        true
    }

    /// The run's time now on the wall clock (CLOCK_MONOTONIC − epoch), or `t_k` otherwise.
    pub fn run_time_ns(&self, t_k: u64) -> u64 {
        match (self.mode, self.epoch_ns) {
            (ClockMode::Wall, Some(e)) => monotonic_ns().saturating_sub(e),
            _ => t_k,
        }
    }

    /// Health now: counts and the loop's run percentiles so far.
    fn report(&mut self, t_k: u64) -> Result<()> {
        let d = &self.deadlines;
        let (duplicates, out_of_order, flood) = (
            self.duplicate_by_input.iter().sum::<u64>(),
            self.out_of_order_by_input.iter().sum::<u64>(),
            self.flood_by_input.iter().sum::<u64>(),
        );
        let health = Health {
            t_valid_ns: t_k,
            ticks: self.ticks,
            deadline_missed: d.missed,
            missed_late_wake: d.missed_late_wake,
            missed_long_compute: d.missed_long_compute,
            missed_late_input: d.late_inputs,
            overruns: d.overruns,
            skipped_ticks: d.skipped_ticks,
            wake_late_p50_ns: d.wake_late.percentile_ns(50.0),
            wake_late_p99_ns: d.wake_late.percentile_ns(99.0),
            wake_late_max_ns: d.wake_late.max_ns(),
            compute_p99_ns: d.compute_cpu.percentile_ns(99.0),
            compute_max_ns: d.compute_cpu.max_ns(),
            input_timeouts: self.input_timeouts,
            late_samples: self.late_samples,
            rejected_samples: self.future_samples
                + duplicates
                + out_of_order
                + flood
                + self.refused_gate
                + self.refused_not_finite
                + self.refused_bad_variance,
            // Stepped mode ends the run at the first gap (`losses`); the others count them.
            sequence_gaps: self.drops,
            drops: self.drops,
            rejected_future: self.future_samples,
            rejected_duplicate: duplicates,
            rejected_out_of_order: out_of_order,
            rejected_flood: flood,
            rejected_not_finite: self.refused_not_finite,
            rejected_gate: self.refused_gate,
            rejected_bad_variance: self.refused_bad_variance,
            input_to_estimate_p50_ns: d.input_to_output.percentile_ns(50.0),
            input_to_estimate_p99_ns: d.input_to_output.percentile_ns(99.0),
            input_to_estimate_max_ns: d.input_to_output.max_ns(),
            duplicate_by_input: self.duplicate_by_input,
            out_of_order_by_input: self.out_of_order_by_input,
            flood_by_input: self.flood_by_input,
            pid: std::process::id(),
            contract_version: CONTRACT_VERSION,
            status: self.status,
            ..Default::default()
        };
        let t_pub = self.run_time_ns(t_k);
        self.health.send(health, t_pub)?;
        Ok(())
    }
}

/// An input subscriber's counts of samples it dropped before the filter.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputDrops {
    pub duplicates: u64,
    pub out_of_order: u64,
    pub flooded: u64,
}

/// How long a producer stays after the last tick on the wall clock: tearing its ports down
/// (unmapping the shared memory) stalls the machine for milliseconds — measured: both
/// estimators woke 6–8 ms late at the last tick when the producers exited at once.
const WALL_LINGER: Duration = Duration::from_millis(50);

impl Node {
    /// On the wall clock, waits until the estimators have had the last tick to themselves.
    pub fn linger_after_last_tick(&self) {
        if self.mode == ClockMode::Wall {
            std::thread::sleep(WALL_LINGER);
        }
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        // Before the ports are torn down (fields drop after this).
        if self.mode == ClockMode::Wall {
            realtime::relinquish();
        }
    }
}

/// The coordinator's `/clock` sample for tick t_k.
pub fn clock_sample(t_k: u64, mode: ClockMode, speed: f64) -> Clock {
    Clock {
        t_valid_ns: t_k,
        tick: t_k / fsvd::messages::TICK_NS,
        speed: if mode == ClockMode::Scaled { speed } else { 1.0 },
        mode: if mode == ClockMode::Scaled {
            CLOCK_MODE_SCALED
        } else {
            CLOCK_MODE_STEPPED
        },
        ..Default::default()
    }
}

/// The run's ticks: t_0 = 0 … t_N = duration.
pub fn ticks(cfg: &RunConfig) -> impl Iterator<Item = u64> {
    (0..=cfg.scenario.ticks()).map(|k| k * fsvd::messages::TICK_NS)
}

pub fn log_file(args: &NodeArgs, name: &str) -> Result<Option<std::fs::File>> {
    let Some(dir) = &args.log_dir else { return Ok(None) };
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create log folder {}", dir.display()))?;
    let path = dir.join(format!("{name}.log"));
    let file = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
    Ok(Some(file))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Child {
        #[command(flatten)]
        node: NodeArgs,
    }

    fn parsed(args: &NodeArgs) -> NodeArgs {
        Child::parse_from(std::iter::once("fsvd".to_string()).chain(args.to_args())).node
    }

    /// What a launcher tells its children is what they parse: every field, defaults or not.
    #[test]
    fn a_childs_flags_parse_back_into_the_launchers_values() {
        let defaults = Child::parse_from(["fsvd", "--prefix", "run-1"]).node;
        assert_eq!(parsed(&defaults), defaults);
        let mut every = defaults.clone();
        every.log_dir = Some(PathBuf::from("logs/a run"));
        let r = &mut every.run;
        r.scenario = "config/scenarios/my flight.toml".to_string();
        r.seed = Some(7);
        r.duration = Some(0.1 + 0.2);
        r.filters = vec![FilterKind::FsvdPeMass, FilterKind::Navbus, FilterKind::Ins];
        r.aiding = AidingSet::GroundNoOdometer;
        r.clock = ClockMode::Wall;
        r.speed = 1.0 / 3.0;
        r.grace_ms = 0.7;
        r.budget_ms = 2.5;
        r.rt_priority = Some(80);
        r.lock_memory = true;
        r.timer_slack_ns = Some(1000);
        r.external_controller = true;
        r.feedback = Some(FeedbackSource(Some(FilterKind::FsvdPe)));
        r.inputs = Inputs::Replay;
        r.ack_timeout = 1e-3;
        assert_eq!(parsed(&every), every);
    }

    /// The names runs, logs and summaries show are the flag values.
    #[test]
    fn clock_inputs_and_feedback_names_are_their_flag_values() {
        for c in ClockMode::value_variants() {
            assert_eq!(flag_value(c), c.name());
        }
        let sources: Vec<_> = FeedbackSource::value_variants().iter().map(|f| f.name()).collect();
        assert_eq!(
            sources,
            ["truth", "fsvd", "fsvd-pe", "fsvd-pe-mass", "ins", "exvd", "emvd"]
        );
        for f in FeedbackSource::value_variants() {
            assert_eq!(flag_value(f), f.name());
            assert_eq!(
                f.filter().map(|f| f.name()),
                (*f != FeedbackSource::TRUTH).then(|| f.name())
            );
        }
        for s in <fsvd::sensors::SensorKind as ValueEnum>::value_variants() {
            assert_eq!(flag_value(s), s.name());
        }
    }
}
