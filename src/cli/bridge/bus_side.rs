//! What both bridges do on the bus side: yield the CPU to the run, subscribe to every topic of
//! it, follow its time from `/clock` and stay a while after its end, and say what serving cost.

use crate::cli::nodes::{Inputs, NodeArgs};
use anyhow::Result;
use fsvd::bus::{AnySubscriber, Bus, BusLimits};
use fsvd::messages::topics;
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::*;
use fsvd::runtime::realtime::monotonic_ns;
use fsvd::runtime::{stop_requested, Roster};
use std::time::{Duration, Instant};

/// How long the bridge stays after the run's last tick for the estimators' last outputs.
const FINAL_DRAIN: Duration = Duration::from_millis(500);
/// A bridge is a viewer: it yields the CPU to the run's loops (niceness, inherited by its threads).
const NICENESS: libc::c_int = 10;

/// The bridge `process` on `node`'s run: its priority lowered, the bus opened and every topic
/// subscribed (`subscribers`), before anything else of the bridge starts, so that its
/// subscribers hold what the run publishes meanwhile.
pub fn tap(process: &str, node: &NodeArgs) -> Result<(Bus, Vec<Box<dyn AnySubscriber>>)> {
    // SAFETY: setpriority on this process's calling thread only, before any other starts.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, NICENESS) } != 0 {
        tracing::info!("{process}: cannot lower its priority (niceness {NICENESS}); it runs at the default");
    }
    let bus = Bus::new(&node.prefix, BusLimits::default())?;
    let inputs = subscribers(&bus, node)?;
    Ok((bus, inputs))
}

/// CPU time this process has used, user and system, s: what serving a viewer cost the machine.
pub fn cpu_seconds() -> f64 {
    // SAFETY: getrusage writes one rusage we own.
    let usage = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        u
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(usage.ru_utime) + s(usage.ru_stime)
}

/// Every contract topic of the run, as the recorder takes them (health: of every process
/// of its roster).
fn subscribers(bus: &Bus, node: &NodeArgs) -> Result<Vec<Box<dyn AnySubscriber>>> {
    let mut inputs: Vec<Box<dyn AnySubscriber>> = vec![
        bus.any_subscriber::<Clock>(topics::CLOCK)?,
        // The truth before the estimates, so that an estimate finds the truth of its time.
        bus.any_subscriber::<TruthState>(topics::TRUTH_STATE)?,
        bus.any_subscriber::<TruthImuError>(topics::TRUTH_IMU_ERROR)?,
        bus.any_subscriber::<TruthBaroError>(topics::TRUTH_BARO_ERROR)?,
        bus.any_subscriber::<ReferenceState>(topics::REFERENCE_STATE)?,
        bus.any_subscriber::<Imu>(topics::IMU)?,
        bus.any_subscriber::<MotorSpeed>(topics::MOTOR_SPEED)?,
        bus.any_subscriber::<Baro>(topics::BARO)?,
        bus.any_subscriber::<Mag>(topics::MAG)?,
        bus.any_subscriber::<Gps>(topics::GPS)?,
        bus.any_subscriber::<Odometer>(topics::ODOMETER)?,
        bus.any_subscriber::<MotorCommand>(topics::MOTOR_COMMAND)?,
    ];
    for f in &node.run.filters {
        inputs.push(bus.any_subscriber::<Estimate>(&topics::estimate(f.name()))?);
        inputs.push(bus.any_subscriber::<Innovation>(&topics::innovation(f.name()))?);
    }
    let roster = match node.run.inputs {
        Inputs::Sim => Roster::quadrotor(&node.run.filters, node.run.external_controller),
        Inputs::Replay => Roster::replay(&node.run.filters),
    };
    for name in roster.names() {
        inputs.push(bus.any_subscriber::<Health>(&topics::health(&name))?);
    }
    Ok(inputs)
}

/// How long a bridge waits for a run's first `/clock` before it says it is waiting.
const FIRST_CLOCK_PATIENCE: Duration = Duration::from_secs(5);

/// A bridge's view of the run's time, from the `/clock` samples it passes on: the latest tick,
/// the run's epoch on the host's clock (a wall run), and when the run is over for the bridge —
/// its last tick passed and its last outputs with it, a stop asked for, or its clock silent.
pub struct RunWatch {
    /// The bridge's name, for what it says.
    process: &'static str,
    prefix: String,
    wall: bool,
    last_tick_ns: u64,
    silence: Duration,
    started: Instant,
    latest_tick_ns: Option<u64>,
    last_clock: Instant,
    epoch_ns: Option<u64>,
    ended: Option<Instant>,
    waiting_said: bool,
}

impl RunWatch {
    pub fn new(process: &'static str, node: &NodeArgs, last_tick_ns: u64) -> Result<Self> {
        Ok(Self {
            process,
            prefix: node.prefix.clone(),
            wall: node.run.clock == crate::cli::nodes::ClockMode::Wall,
            last_tick_ns,
            silence: node.run.ack_timeout()?,
            started: Instant::now(),
            latest_tick_ns: None,
            last_clock: Instant::now(),
            epoch_ns: None,
            ended: None,
            waiting_said: false,
        })
    }

    /// Takes the run's time from `message` where it is a `/clock` sample.
    pub fn saw(&mut self, message: &AnyMessage) {
        if let AnyMessage::Clock(c) = message {
            self.latest_tick_ns = Some(self.latest_tick_ns.unwrap_or(0).max(c.t_valid_ns));
            // The least delayed `/clock` sample gives the run's epoch, as the recorder's.
            let candidate = monotonic_ns().saturating_sub(c.t_valid_ns);
            self.epoch_ns = Some(self.epoch_ns.map_or(candidate, |e| e.min(candidate)));
            self.last_clock = Instant::now();
        }
    }

    pub fn latest_tick_ns(&self) -> Option<u64> {
        self.latest_tick_ns
    }

    /// The run's time now, ns: the host's clock since the epoch in a wall run, else the latest
    /// tick.
    pub fn now_ns(&self) -> u64 {
        match (self.wall, self.epoch_ns) {
            (true, Some(e)) => monotonic_ns().saturating_sub(e),
            _ => self.latest_tick_ns.unwrap_or(0),
        }
    }

    /// The tick reached since `previous` (the latest tick before this round), if a new one,
    /// and whether the bridge's health is due at it: once a second of run time, and at the
    /// last tick with the final counts.
    pub fn new_tick(&mut self, previous: Option<u64>) -> Option<(u64, bool)> {
        let t = self.latest_tick_ns.filter(|t| Some(*t) != previous)?;
        if t >= self.last_tick_ns && self.ended.is_none() {
            self.ended = Some(Instant::now());
        }
        let due = previous.is_none_or(|p| p / 1_000_000_000 != t / 1_000_000_000) || t >= self.last_tick_ns;
        Some((t, due))
    }

    /// Whether the bridge should close now; says once that it waits for a run that has not
    /// started, and why it closes on a run whose clock fell silent.
    pub fn over(&mut self) -> bool {
        if self.ended.is_some_and(|e| e.elapsed() >= FINAL_DRAIN) || stop_requested() {
            return true;
        }
        match self.latest_tick_ns {
            None if !self.waiting_said && self.started.elapsed() > FIRST_CLOCK_PATIENCE => {
                tracing::warn!(
                    "{}: no /clock on `{}` yet: waiting for the run",
                    self.process,
                    self.prefix
                );
                self.waiting_said = true;
                false
            }
            Some(_) if self.ended.is_none() && self.last_clock.elapsed() > self.silence => {
                tracing::warn!(
                    "{}: no /clock for {:.0} s: the run has ended or died; closing",
                    self.process,
                    self.silence.as_secs_f64()
                );
                true
            }
            _ => false,
        }
    }
}
