//! The processes of a bus run (DESIGN §2), one subcommand each: thin shells that wire bus
//! endpoints and the stepped clock to the same library pieces the offline run steps, in the
//! same order, so that both give the same bits.

pub mod control;
pub mod estimate;
pub mod record;
pub mod replay;
pub mod sensor;
pub mod truth;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use fsvd::bus::{Bus, BusLimits, BusPublisher, BusSubscriber};
use fsvd::config::RunConfig;
use fsvd::filters::AidingSet;
use fsvd::messages::topics;
use fsvd::messages::{Clock, Health, CLOCK_MODE_SCALED, CLOCK_MODE_STEPPED, CONTRACT_VERSION};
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
#[derive(Args, Debug, Clone)]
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
    #[arg(long, value_delimiter = ',', default_value = "fsvd,ins")]
    pub filters: Vec<String>,
    /// Aiding set of the filters: thesis | full.
    #[arg(long, default_value = "thesis")]
    pub aiding: AidingSet,
    /// Clock mode.
    #[arg(long, value_enum, default_value = "stepped")]
    pub clock: ClockMode,
    /// Speed of the scaled clock: run seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// What produces the inputs: the simulation, or a replayer.
    #[arg(long, value_enum, default_value = "sim")]
    pub inputs: Inputs,
    /// Seconds a participant may take to ack a tick before the run aborts.
    #[arg(long, default_value_t = 5.0)]
    pub ack_timeout: f64,
}

/// Where a process of a run connects and logs.
#[derive(Args, Debug, Clone)]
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

impl RunArgs {
    pub fn config(&self) -> Result<RunConfig> {
        resolve_config(&self.scenario, self.seed, self.duration)
    }

    pub fn ack_timeout(&self) -> Result<Duration> {
        anyhow::ensure!(
            self.ack_timeout.is_finite() && self.ack_timeout > 0.0,
            "--ack-timeout must be a positive number of seconds (got {})",
            self.ack_timeout
        );
        Ok(Duration::from_secs_f64(self.ack_timeout))
    }
}

/// The scenario with the command line's overrides.
pub fn resolve_config(scenario: &str, seed: Option<u64>, duration: Option<f64>) -> Result<RunConfig> {
    let mut cfg = RunConfig::resolve(scenario)?;
    if let Some(seed) = seed {
        cfg.scenario.seed = seed;
    }
    if let Some(duration) = duration {
        anyhow::ensure!(
            duration.is_finite() && duration > 0.0,
            "--duration must be a positive number of seconds (got {duration})"
        );
        cfg.scenario.duration_s = duration;
        let window = &mut cfg.scenario.evaluation_window_s;
        window[1] = window[1].min(duration);
        // A run shorter than the window's start is scored over the whole run.
        if window[0] >= window[1] {
            window[0] = 0.0;
        }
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
    /// Scaled clock: samples lost to full buffers, and ticks of `/clock` never seen.
    pub drops: u64,
    pub skipped_ticks: u64,
    /// Scaled clock: how late each tick was published after its wall-clock deadline, ns.
    pub wake_late_ns: Vec<u64>,
    time_started: bool,
    last_tick_ns: u64,
}

/// Health goes out once per second of run time.
const HEALTH_EVERY_TICKS: u64 = 100;

impl Node {
    pub fn connect(args: &NodeArgs, name: &str) -> Result<Self> {
        anyhow::ensure!(
            args.run.clock != ClockMode::Wall,
            "--clock wall is not available yet: the wall-clock loop is the real-time issue's work"
        );
        anyhow::ensure!(
            args.run.clock == ClockMode::Stepped || args.run.inputs == Inputs::Replay,
            "--clock scaled needs a replayer to drive /clock (fsvd replay --clock scaled); the simulator runs stepped"
        );
        anyhow::ensure!(
            args.run.speed.is_finite() && args.run.speed > 0.0,
            "--speed must be a positive number (got {})",
            args.run.speed
        );
        let bus = Bus::new(&args.prefix, BusLimits::default())?;
        let roster = match args.run.inputs {
            Inputs::Sim => Roster::quadrotor(&args.run.filters),
            Inputs::Replay => Roster::replay(&args.run.filters),
        };
        let clock = Stepped::new(&bus, &roster, name, args.run.ack_timeout()?).map_err(anyhow::Error::msg)?;
        let health = bus.publisher::<Health>(&topics::health(name))?;
        Ok(Self {
            bus,
            clock,
            mode: args.run.clock,
            health,
            ticks: 0,
            drops: 0,
            skipped_ticks: 0,
            wake_late_ns: Vec::new(),
            time_started: false,
            last_tick_ns: args.run.config()?.scenario.ticks() * fsvd::sim::TICK_NS,
        })
    }

    /// A subscriber's losses: an error on the stepped clock, where nothing may be lost; on the
    /// scaled clock a count for the health topic and one warning per new loss.
    pub fn losses(&mut self, what: &str, lost_now: u64, lost_before: &mut u64) -> Result<()> {
        if self.mode == ClockMode::Stepped {
            return no_loss(what, lost_now);
        }
        if lost_now > *lost_before {
            tracing::warn!("{what}: {} samples lost to a full buffer", lost_now - *lost_before);
            self.drops += lost_now - *lost_before;
            *lost_before = lost_now;
        }
        Ok(())
    }

    /// Scaled clock: the next tick on `/clock`, or `None` once a stop is requested. Until time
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
                let skipped = clock_in.lost.saturating_sub(self.skipped_ticks);
                if skipped > 0 {
                    tracing::warn!(
                        "{skipped} ticks of /clock lost before t = {:.2} s: not estimated",
                        c.t_valid_ns as f64 * 1e-9
                    );
                    self.skipped_ticks = clock_in.lost;
                }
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

    /// Health now. Lateness figures cover the ticks since the previous report, so a daemon
    /// that runs for hours keeps no more than a second of them.
    fn report(&mut self, t_k: u64) -> Result<()> {
        let late: Vec<f64> = self.wake_late_ns.iter().map(|&n| n as f64).collect();
        let pct = |q: f64| {
            let v = fsvd::eval::stats::percentile(&late, q);
            if v.is_finite() {
                v as u64
            } else {
                0
            }
        };
        let health = Health {
            t_valid_ns: t_k,
            ticks: self.ticks,
            // Stepped mode ends the run at the first gap (`no_loss`); scaled counts them.
            sequence_gaps: self.drops,
            drops: self.drops,
            skipped_ticks: self.skipped_ticks,
            wake_late_p50_ns: pct(50.0),
            wake_late_p99_ns: pct(99.0),
            wake_late_max_ns: self.wake_late_ns.iter().copied().max().unwrap_or(0),
            pid: std::process::id(),
            contract_version: CONTRACT_VERSION,
            ..Default::default()
        };
        self.wake_late_ns.clear();
        self.health.send(health, t_k)?;
        Ok(())
    }
}

/// The coordinator's `/clock` sample for tick t_k.
pub fn clock_sample(t_k: u64, mode: ClockMode, speed: f64) -> Clock {
    Clock {
        t_valid_ns: t_k,
        tick: t_k / fsvd::sim::TICK_NS,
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
    (0..=cfg.scenario.ticks()).map(|k| k * fsvd::sim::TICK_NS)
}

/// In stepped mode a lost sample is an error, not a count (DESIGN §3).
pub fn no_loss(what: &str, lost: u64) -> Result<()> {
    anyhow::ensure!(
        lost == 0,
        "{what}: {lost} samples lost in stepped mode (a subscriber buffer overflowed)"
    );
    Ok(())
}

pub fn log_file(args: &NodeArgs, name: &str) -> Result<Option<std::fs::File>> {
    let Some(dir) = &args.log_dir else { return Ok(None) };
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create log folder {}", dir.display()))?;
    let path = dir.join(format!("{name}.log"));
    let file = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
    Ok(Some(file))
}
