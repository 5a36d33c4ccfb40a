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
use fsvd::bus::{Bus, BusLimits, BusPublisher};
use fsvd::config::RunConfig;
use fsvd::filters::AidingSet;
use fsvd::messages::topics;
use fsvd::messages::{Clock, Health, CLOCK_MODE_STEPPED, CONTRACT_VERSION};
use fsvd::runtime::stepped::Stepped;
use fsvd::runtime::Roster;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockMode {
    /// Lockstep ticks, deterministic, as fast as the machine allows.
    Stepped,
    /// CLOCK_MONOTONIC, live (the real-time issue).
    Wall,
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

/// A process's connection to its run: the bus, the stepped clock and its health topic.
pub struct Node {
    pub bus: Bus,
    pub clock: Stepped,
    health: BusPublisher<Health>,
    pub ticks: u64,
}

/// Health goes out once per second of run time.
const HEALTH_EVERY_TICKS: u64 = 100;

impl Node {
    pub fn connect(args: &NodeArgs, name: &str) -> Result<Self> {
        anyhow::ensure!(
            args.run.clock == ClockMode::Stepped,
            "--clock wall is not available yet: the wall-clock loop is the real-time issue's work"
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
            health,
            ticks: 0,
        })
    }

    /// Publishes `/health/<process>` at t_k when a second has passed.
    pub fn tick_done(&mut self, t_k: u64) -> Result<()> {
        if self.ticks.is_multiple_of(HEALTH_EVERY_TICKS) {
            let health = Health {
                t_valid_ns: t_k,
                ticks: self.ticks,
                // Stepped mode ends the run at the first gap (`no_loss`): none to report.
                sequence_gaps: 0,
                pid: std::process::id(),
                contract_version: CONTRACT_VERSION,
                ..Default::default()
            };
            self.health.send(health, t_k)?;
        }
        self.ticks += 1;
        self.clock.ack(t_k)?;
        Ok(())
    }
}

/// The coordinator's `/clock` sample for tick t_k in stepped mode.
pub fn stepped_clock(t_k: u64) -> Clock {
    Clock {
        t_valid_ns: t_k,
        tick: t_k / fsvd::sim::TICK_NS,
        speed: 1.0,
        mode: CLOCK_MODE_STEPPED,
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
