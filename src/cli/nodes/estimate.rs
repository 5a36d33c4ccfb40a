//! `fsvd estimate --filter NAME`: the estimator daemon — any filter of the library, fed by the
//! sensors and the motor commands, fusing in canonical order through the shared scheduler.

use super::{ClockMode, InputDrops, Node, NodeArgs};
use anyhow::Result;
use clap::Args;
use fsvd::bus::{AnySubscriber, BusPublisher, BusSubscriber, RateLimit};
use fsvd::filters::filter_context;
use fsvd::filters::{make_filter, FilterKind};
use fsvd::messages::topics::{self, AnyMessage, SensorRank};
use fsvd::messages::TICK_NS;
use fsvd::messages::*;
use fsvd::runtime::deadline::{MissCause, TickTiming};
use fsvd::runtime::due::DueInputs;
use fsvd::runtime::estimator::{thread_cpu_ns, Estimator};
use fsvd::runtime::realtime::{monotonic_ns, poll_readable, sleep_until_ns, wait_readable_until_ns};
use fsvd::runtime::stepped::SteppedError;
use fsvd::runtime::{stop_requested, Participant};

#[derive(Args, Debug, Clone)]
pub struct EstimateArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// The filter to run.
    #[arg(long, value_enum)]
    pub filter: FilterKind,
}

pub fn run(args: EstimateArgs) -> Result<()> {
    let started = std::time::Instant::now();
    let cfg = args.node.run.config()?;
    let ctx = filter_context(&cfg, args.node.run.aiding);
    let filter = make_filter(args.filter, &ctx);
    let mut estimator = Estimator::new(filter);
    estimator.keep_tick_cpu = false;
    let name = Participant::Estimator(args.filter).name();
    let mut node = Node::connect(&args.node, &cfg, &name)?;
    let roster = node.clock.roster().clone();
    let sensors = roster.sensor_producers();
    // On the stepped clock the commands' producer must be a participant; live, anyone may
    // publish them (an outside flight controller).
    let control = roster.command_producer();
    anyhow::ensure!(
        control.is_some() || node.mode == ClockMode::Wall,
        "{name}: the run has no producer of motor commands"
    );
    let mut inputs: Vec<Box<dyn AnySubscriber>> = vec![
        node.bus.any_subscriber::<Imu>(topics::IMU)?,
        node.bus.any_subscriber::<MotorSpeed>(topics::MOTOR_SPEED)?,
        node.bus.any_subscriber::<Baro>(topics::BARO)?,
        node.bus.any_subscriber::<Mag>(topics::MAG)?,
        node.bus.any_subscriber::<Gps>(topics::GPS)?,
        node.bus.any_subscriber::<Odometer>(topics::ODOMETER)?,
        node.bus.any_subscriber::<MotorCommand>(topics::MOTOR_COMMAND)?,
    ];
    let estimate_out = node.bus.publisher::<Estimate>(&topics::estimate(args.filter.name()))?;
    let innovation_out = node
        .bus
        .publisher::<Innovation>(&topics::innovation(args.filter.name()))?;
    // Live, anyone may publish on the inputs: a publisher over twice an input's rate floods it.
    if node.mode == ClockMode::Wall {
        for input in &mut inputs {
            input.limit_rate(flood_limit(input_period(input.topic(), &cfg)));
        }
    }
    // Subscribed before the announcement, so the first tick reaches it.
    let clock_in = node.bus.subscriber::<Clock>(topics::CLOCK)?;
    node.clock.ready()?;
    let wake_fds = inputs
        .iter()
        .map(|i| i.notification_fd())
        .chain([clock_in.notification_fd()])
        .map(|fd| libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    let mut io = Io {
        due: DueInputs::new(inputs.iter().map(|i| input_period(i.topic(), &cfg))),
        sources: inputs.iter().map(|i| source_of(i.topic())).collect(),
        lost_before: vec![0; inputs.len()],
        dropped_before: vec![InputDrops::default(); inputs.len()],
        inputs,
        estimate_out,
        innovation_out,
        clock_in,
        fresh: FreshnessWatch::default(),
        received: Vec::new(),
        arrivals: Vec::new(),
        wake_fds,
    };
    if node.mode == ClockMode::Wall {
        return run_wall(&mut node, &cfg, &args.node.run, &mut estimator, &mut io, &name, started);
    }
    let last_tick = cfg.scenario.ticks() * TICK_NS;
    // Started by itself, it ends at `--duration` from its start like the live one.
    if std::env::var_os(crate::cli::LAUNCHED_ENV).is_none() {
        node.clock
            .end_alone_after(std::time::Duration::from_nanos(last_tick).saturating_sub(started.elapsed()));
    }
    let mut t_k = 0;
    loop {
        match node.mode {
            // The sensors' samples for t_k, and the command the controller stamped for t_k a
            // tick ago (a replayer's watermark covers both).
            ClockMode::Stepped => {
                match node.clock.wait_done(&sensors, t_k) {
                    Err(SteppedError::Alone { .. }) => {
                        tracing::warn!(
                            "{name}: nobody joined the stepped run within --duration {:.1} s: ending without an estimate",
                            last_tick as f64 * 1e-9
                        );
                        return Ok(());
                    }
                    waited => waited?,
                }
                if let (true, Some(control)) = (t_k > 0, control) {
                    node.clock.wait_done(&[control], t_k - TICK_NS)?;
                }
            }
            // The replayer publishes a tick's samples before the tick itself.
            _ => t_k = node.next_clock(&mut io.clock_in)?.t_valid_ns,
        }
        io.offer_inputs(&mut node, &mut estimator)?;
        io.tick(&mut node, &mut estimator, t_k, false)?;
        node.tick_done(t_k)?;
        // A filter that has not started says why, every minute and at the end.
        if t_k >= last_tick || (t_k > 0 && t_k % NOT_STARTED_WARNING_NS == 0) {
            if let Some(reason) = estimator.filter.waiting() {
                let how = if t_k >= last_tick {
                    "never started"
                } else {
                    "not started"
                };
                tracing::warn!("{name}: {how} in {:.1} s: {reason}", t_k as f64 * 1e-9);
            }
        }
        if t_k >= last_tick {
            return Ok(());
        }
        t_k += TICK_NS;
    }
}

/// How often a filter that has not started warns why, ns of run time.
const NOT_STARTED_WARNING_NS: u64 = 60_000_000_000;

/// The estimator's ports.
struct Io {
    inputs: Vec<Box<dyn AnySubscriber>>,
    estimate_out: BusPublisher<Estimate>,
    innovation_out: BusPublisher<Innovation>,
    clock_in: BusSubscriber<Clock>,
    /// Each input's `SOURCE_*`, its slot in the health's per-input counts.
    sources: Vec<usize>,
    lost_before: Vec<u64>,
    dropped_before: Vec<InputDrops>,
    fresh: FreshnessWatch,
    /// Reused every tick: no allocation on the 100 Hz path.
    received: Vec<AnyMessage>,
    /// The input each of `received` came from.
    arrivals: Vec<usize>,
    /// Which inputs a wall-clock tick waits for.
    due: DueInputs,
    /// The inputs' notification descriptors and, last, `/clock`'s: a wall-clock tick waits on
    /// them for its inputs, so it sees each as it arrives.
    wake_fds: Vec<libc::pollfd>,
}

impl Io {
    /// Everything buffered on the inputs, to the filter's scheduler. On the wall clock the
    /// sensor samples refine the run's epoch (commands do not: they are stamped a tick ahead).
    fn offer_inputs(&mut self, node: &mut Node, estimator: &mut Estimator) -> Result<()> {
        for i in 0..self.inputs.len() {
            let input = &mut self.inputs[i];
            let from = self.received.len();
            input.drain(&mut self.received)?;
            node.losses(input.topic(), input.lost(), &mut self.lost_before[i])?;
            let dropped = InputDrops {
                duplicates: input.duplicates(),
                out_of_order: input.out_of_order(),
                flooded: input.flooded(),
            };
            node.dropped(input.topic(), self.sources[i], dropped, &mut self.dropped_before[i]);
            self.arrivals.extend((from..self.received.len()).map(|_| i));
        }
        for (m, i) in self.received.drain(..).zip(self.arrivals.drain(..)) {
            if !matches!(m, AnyMessage::MotorCommand(_)) && !node.observe_epoch(m.t_valid_ns()) {
                if node.future_samples.is_power_of_two() {
                    tracing::warn!(
                        "a sample stamped t = {:.3} s, beyond {:.1} s ahead of the run's time: refused ({} so far)",
                        m.t_valid_ns() as f64 * 1e-9,
                        node.future_horizon_ns as f64 * 1e-9,
                        node.future_samples
                    );
                }
                continue;
            }
            self.due.arrived(i, m.t_valid_ns());
            estimator.offer(m);
        }
        Ok(())
    }

    /// Wall clock: `/clock`'s ticks, for the epoch only.
    fn observe_clock(&mut self, node: &mut Node) -> Result<()> {
        while let Some(c) = self.clock_in.try_receive()? {
            node.observe_epoch(c.t_valid_ns);
        }
        Ok(())
    }

    /// Takes the notifications of every input and of `/clock` that came so far, before their
    /// samples are drained: a sample published after the drain notifies anew.
    fn take_notifications(&mut self) -> Result<()> {
        poll_readable(&mut self.wake_fds);
        let inputs = self.inputs.len();
        for (i, fd) in self.wake_fds.iter().enumerate() {
            if fd.revents == 0 {
                continue;
            }
            match self.inputs.get_mut(i) {
                Some(input) => input.clear_notifications()?,
                None if i == inputs => self.clock_in.clear_notifications()?,
                None => {}
            }
        }
        Ok(())
    }

    /// Whether a publisher floods one of the inputs now (wall clock; never otherwise).
    fn flooded(&self) -> bool {
        let now = monotonic_ns();
        self.inputs.iter().any(|i| i.flooded_until_ns() > now)
    }

    /// Fuses up to t_k and publishes the innovation records and the estimate, each stamped as
    /// it goes out (on the wall clock with the run's time then, else t_k). The filter's
    /// refusals are counted by verdict; a flooded input makes a valid estimate *degraded*.
    fn tick(&mut self, node: &mut Node, estimator: &mut Estimator, t_k: u64, flooded: bool) -> Result<()> {
        let wall_epoch = if node.mode == ClockMode::Wall {
            node.epoch_ns
        } else {
            None
        };
        let t_pub = || wall_epoch.map_or(t_k, |e| monotonic_ns().saturating_sub(e));
        let (estimate_out, innovation_out) = (&mut self.estimate_out, &mut self.innovation_out);
        estimator.tick(t_k, |_, msg| -> Result<()> {
            match msg {
                AnyMessage::Estimate(mut e) => {
                    if flooded && e.status == STATUS_VALID {
                        e.status = STATUS_DEGRADED;
                    }
                    node.status = e.status;
                    estimate_out.send(e, t_pub())?
                }
                AnyMessage::Innovation(i) => {
                    node.refused_by_filter(i.verdict);
                    innovation_out.send(i, t_pub())?
                }
                _ => {}
            }
            Ok(())
        })
    }
}

/// The `SOURCE_*` of an input topic (0, the command's, for any other).
fn source_of(topic: &str) -> usize {
    let rank = match topic {
        topics::IMU => SensorRank::Imu,
        topics::MOTOR_SPEED => SensorRank::MotorSpeed,
        topics::BARO => SensorRank::Baro,
        topics::MAG => SensorRank::Mag,
        topics::GPS => SensorRank::Gps,
        topics::ODOMETER => SensorRank::Odometer,
        _ => SensorRank::MotorCommand,
    };
    rank as usize
}

/// How long a publisher's burst may run ahead of its rate: a subscriber descheduled for half
/// a second finds an honest backlog, not a flood.
const FLOOD_BURST_NS: u64 = 500_000_000;
/// How long a publisher that flooded an input stays refused after its last sample over the
/// rate, and the estimate *degraded*.
const FLOOD_HOLD_NS: u64 = 1_000_000_000;

/// The live estimator's limit on each publisher of an input: twice the input's rate or twice
/// the tick rate, whichever is faster (a sensor at 100 Hz, or a 4 Hz receiver, may send up
/// to 200 samples a second; a motor command, with no rate, one per half tick).
fn flood_limit(period_ns: Option<u64>) -> RateLimit {
    let period = period_ns.map_or(TICK_NS, |p| p.min(TICK_NS));
    RateLimit {
        interval_ns: (period / 2).max(1),
        burst_ns: FLOOD_BURST_NS,
        hold_ns: FLOOD_HOLD_NS,
        clock: monotonic_ns,
    }
}

/// Which inputs the estimates have called fresh, to report each one going silent (and
/// coming back) once, not every tick.
#[derive(Default)]
struct FreshnessWatch {
    mask: u32,
}

impl FreshnessWatch {
    /// Compares the estimate's fresh-input mask with the last; returns inputs newly timed out.
    fn update(&mut self, name: &str, e: &Estimate) -> u64 {
        let (was, now) = (self.mask, e.fresh_inputs);
        self.mask = now;
        let mut timeouts = 0;
        for bit in 0..7u32 {
            let sensor = topics::SensorRank::name_of(bit).unwrap_or("input");
            let t = e.t_valid_ns as f64 * 1e-9;
            match (was >> bit & 1, now >> bit & 1) {
                (1, 0) => {
                    timeouts += 1;
                    tracing::warn!("{name}: {sensor} silent at t = {t:.2} s: flagged stale, estimating without it");
                }
                (0, 1) if was != 0 => tracing::info!("{name}: {sensor} fresh again at t = {t:.2} s"),
                _ => {}
            }
        }
        timeouts
    }
}

/// How long the wall-clock estimator waits for its first input before it says what it waits
/// for: well within a second, and past the moment a launched run's inputs usually begin.
const WAITING_NOTICE_AFTER: std::time::Duration = std::time::Duration::from_millis(500);

/// The configured period of an input topic; motor commands have none (stamped a tick ahead,
/// they are in before their tick).
fn input_period(topic: &str, cfg: &fsvd::config::RunConfig) -> Option<u64> {
    let s = &cfg.sensors;
    let hz = match topic {
        topics::IMU => s.imu.rate_hz,
        topics::MOTOR_SPEED => s.motor_speed.rate_hz,
        topics::BARO => s.baro.rate_hz,
        topics::MAG => s.mag.rate_hz,
        topics::GPS => s.gps.rate_hz,
        topics::ODOMETER => s.odometer.rate_hz,
        _ => return None,
    };
    Some(fsvd::sensors::period_ns(hz))
}

/// How long the wall-clock estimator waits for the run's first sample before it looks at
/// the time and the notices again.
const EPOCH_LOOK_NS: u64 = 1_000_000;

/// Warnings about missed deadlines get through at most once a second, with a count of the rest.
const MISS_LOG_EVERY_NS: u64 = 1_000_000_000;

/// The wall-clock loop (docs/design.md, "Clocks"): wakes at epoch + t_k on an absolute
/// deadline and ticks once the inputs due at t_k are in, at epoch + t_k + grace at the latest,
/// where the epoch (CLOCK_MONOTONIC at the run's t = 0) is the earliest arrival of
/// `/clock` or a sensor sample less its t_valid. Started by itself, with nobody's `/clock`, it
/// follows the sensors; fed nothing, it ends at `--duration` after `started`.
fn run_wall(
    node: &mut Node,
    cfg: &fsvd::config::RunConfig,
    run: &super::RunArgs,
    estimator: &mut Estimator,
    io: &mut Io,
    name: &str,
    started: std::time::Instant,
) -> Result<()> {
    let grace = (run.grace_ms * 1e6) as u64;
    let budget = (run.budget_ms * 1e6) as u64;
    let last_tick = cfg.scenario.ticks() * TICK_NS;
    // Time starts with the first sample: until then, announce and wait. Until a sample sets
    // the run's epoch, the run's time counts from this process's start, so an estimator fed
    // nothing ends at `--duration` like any other (CONTRACT.md, "Running the estimator alone").
    let mut told = false;
    while node.epoch_ns.is_none() {
        io.take_notifications()?;
        io.observe_clock(node)?;
        io.offer_inputs(node, estimator)?;
        if node.epoch_ns.is_some() {
            break;
        }
        let waited = started.elapsed();
        if !told && waited >= WAITING_NOTICE_AFTER {
            told = true;
            let mut awaited = vec![node.bus.service_name(topics::CLOCK)];
            awaited.extend(
                io.inputs
                    .iter()
                    .map(|i| i.topic())
                    .filter(|t| *t != topics::MOTOR_COMMAND)
                    .map(|t| node.bus.service_name(t)),
            );
            let what = format!(
                "waiting for the run's time to start: a sample on any of {} (motor commands alone do not start it); ends at --duration {:.1} s from its start if none comes",
                awaited.join(", "),
                last_tick as f64 * 1e-9
            );
            // Under the launcher the others are still connecting: that is no news for stderr.
            if node.clock.heard_from_others()? {
                tracing::info!("{name}: {what}");
            } else {
                tracing::warn!("{name}: {what}");
            }
        }
        if waited.as_nanos() >= u128::from(last_tick) {
            tracing::warn!(
                "{name}: nothing to estimate from within --duration {:.1} s: ending without an estimate",
                last_tick as f64 * 1e-9
            );
            return Ok(());
        }
        if stop_requested() {
            return Err(SteppedError::Stopped.into());
        }
        node.clock.announce_if_due()?;
        // Woken by the first sample as it arrives: its arrival less its t_valid is the
        // epoch, which a later look would set late by the time it looked later.
        wait_readable_until_ns(&mut io.wake_fds, monotonic_ns() + EPOCH_LOOK_NS).ok_or(SteppedError::Stopped)?;
    }
    let epoch = |node: &Node| node.epoch_ns.unwrap_or(0);
    // The first tick whose wake-up is still ahead.
    let mut k = (monotonic_ns().saturating_sub(epoch(node))).div_ceil(TICK_NS);
    let mut last_miss_log: Option<u64> = None;
    let mut misses_unlogged = 0u64;
    let mut was_flooded = false;
    loop {
        let t_k = k * TICK_NS;
        // No sample for t_k is out before t_k: wake then, and tick as soon as every input due
        // at t_k is in, or at the grace deadline with what there is.
        let planned_wake = epoch(node) + t_k;
        let latest_start = planned_wake + grace;
        let woke = sleep_until_ns(planned_wake).ok_or(SteppedError::Stopped)?;
        // Whether an input is due at t_k at all: the arrivals drained below are t_k's.
        let expecting = !io.due.complete(t_k);
        // When the samples drained last were received: on the first look, the planned
        // wake-up (no sample due at t_k is published before it, so a sample already in waited
        // at least from then); after that, the notification that woke the loop.
        let mut received = planned_wake;
        let (inputs_late, input_in) = loop {
            io.take_notifications()?;
            io.observe_clock(node)?;
            io.offer_inputs(node, estimator)?;
            if io.due.complete(t_k) {
                break (false, expecting.then_some(received));
            }
            if monotonic_ns() >= latest_start {
                break (true, None);
            }
            received = wait_readable_until_ns(&mut io.wake_fds, latest_start).ok_or(SteppedError::Stopped)?;
        };
        let flooded = io.flooded();
        if flooded != was_flooded {
            if flooded {
                tracing::warn!("{name}: t = {:.2} s: an input is flooded by a publisher beyond its rate: its samples refused, the estimate degraded", t_k as f64 * 1e-9);
            } else {
                tracing::info!("{name}: t = {:.2} s: no input flooded any more", t_k as f64 * 1e-9);
            }
            was_flooded = flooded;
        }
        let started = monotonic_ns();
        let cpu_start = thread_cpu_ns();
        io.tick(node, estimator, t_k, flooded)?;
        let published = monotonic_ns();
        let timing = TickTiming {
            planned_wake_ns: planned_wake,
            woke_ns: woke,
            started_ns: started,
            latest_start_ns: latest_start,
            inputs_late,
            input_in_ns: input_in,
            published_ns: published,
            due_ns: epoch(node) + t_k + budget,
            valid_ns: epoch(node) + t_k,
            cpu_ns: thread_cpu_ns().saturating_sub(cpu_start),
        };
        if let Some(cause) = node.deadlines.record(&timing) {
            let why = match cause {
                MissCause::LateWake => format!(
                    "started {:.2} ms after its tick, woke {:.2} ms late",
                    started.saturating_sub(planned_wake) as f64 * 1e-6,
                    woke.saturating_sub(planned_wake) as f64 * 1e-6
                ),
                MissCause::LongCompute => format!("computed for {:.2} ms", (published - started) as f64 * 1e-6),
            };
            if last_miss_log.is_none_or(|t| published >= t + MISS_LOG_EVERY_NS) {
                tracing::warn!(
                    "{name}: t = {:.2} s missed its deadline by {:.2} ms ({why}; {misses_unlogged} more since the last warning)",
                    t_k as f64 * 1e-9,
                    (published - timing.due_ns) as f64 * 1e-6
                );
                last_miss_log = Some(published);
                misses_unlogged = 0;
            } else {
                misses_unlogged += 1;
            }
        }
        if let Some(e) = estimator.last_estimate {
            node.input_timeouts += io.fresh.update(name, &e);
        }
        node.late_samples = estimator.late_samples();
        node.tick_done(t_k)?;
        if t_k >= last_tick {
            break;
        }
        let e = epoch(node);
        k = node.deadlines.next_tick(k, monotonic_ns(), |k| e + k * TICK_NS);
    }
    let d = &node.deadlines;
    tracing::info!(
        "{name}: {} ticks, {} deadlines missed ({} late wake-up, {} long compute), {} overruns skipping {} ticks; wake-up late median {} µs, p99 {} µs, max {} µs; compute p99 {} µs; {} input timeouts, {} late samples",
        d.ticks, d.missed, d.missed_late_wake, d.missed_long_compute, d.overruns, d.skipped_ticks,
        d.wake_late.percentile_ns(50.0) / 1000, d.wake_late.percentile_ns(99.0) / 1000, d.wake_late.max_ns() / 1000,
        d.compute_cpu.percentile_ns(99.0) / 1000, node.input_timeouts, node.late_samples
    );
    Ok(())
}
