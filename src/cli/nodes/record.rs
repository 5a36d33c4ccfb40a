//! `fsvd record --out FILE.mcap`: every topic of the run into one MCAP file (docs/design.md,
//! "Recording"). In stepped mode it is a participant: it drains everything valid up to t_k
//! before it acks, so nothing is lost; zstd chunks are closed at least every second of run
//! time, so a kill of any process, this one included, leaves the file readable to its last
//! chunk.

use super::{ticks, ClockMode, Node, NodeArgs};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::bus::AnySubscriber;
use fsvd::config::RunConfig;
use fsvd::messages::topics;
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::*;
use fsvd::recording::{McapLogWriter, RunMetadata, RunSetup, GIT_REVISION};
use fsvd::runtime::stepped::SteppedError;
use fsvd::runtime::stop_requested;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args, Debug, Clone)]
pub struct RecordArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: RecordArgs) -> Result<()> {
    let cfg = args.node.run.config()?;
    let mut node = Node::connect(&args.node, &cfg, "record")?;
    let bus = &node.bus;
    let mut inputs: Vec<Box<dyn AnySubscriber>> = vec![
        bus.any_subscriber::<TruthState>(topics::TRUTH_STATE)?,
        bus.any_subscriber::<TruthImuError>(topics::TRUTH_IMU_ERROR)?,
        bus.any_subscriber::<TruthBaroError>(topics::TRUTH_BARO_ERROR)?,
        bus.any_subscriber::<Imu>(topics::IMU)?,
        bus.any_subscriber::<MotorSpeed>(topics::MOTOR_SPEED)?,
        bus.any_subscriber::<Baro>(topics::BARO)?,
        bus.any_subscriber::<Mag>(topics::MAG)?,
        bus.any_subscriber::<Gps>(topics::GPS)?,
        bus.any_subscriber::<ReferenceState>(topics::REFERENCE_STATE)?,
        bus.any_subscriber::<Odometer>(topics::ODOMETER)?,
        bus.any_subscriber::<MotorCommand>(topics::MOTOR_COMMAND)?,
        bus.any_subscriber::<Clock>(topics::CLOCK)?,
    ];
    for f in &args.node.run.filters {
        inputs.push(bus.any_subscriber::<Innovation>(&topics::innovation(f.name()))?);
        inputs.push(bus.any_subscriber::<Estimate>(&topics::estimate(f.name()))?);
    }
    for name in node.clock.roster().names() {
        inputs.push(bus.any_subscriber::<Health>(&topics::health(&name))?);
    }
    // A bridge beside the run is no participant, but its drops belong in the log.
    for bridge in [
        crate::cli::bridge::foxglove::PROCESS,
        crate::cli::bridge::zenoh::PROCESS,
    ] {
        inputs.push(bus.any_subscriber::<Health>(&topics::health(bridge))?);
    }
    // The log is what was on the bus, a peer's repeated samples too.
    for input in &mut inputs {
        input.keep_repeats();
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create the recording's folder {}", dir.display()))?;
    }
    let metadata = RunMetadata {
        seed: cfg.scenario.seed,
        scenario: cfg.scenario.name.clone(),
        config_toml: cfg.to_toml(),
        clock_mode: args.node.run.clock.name().to_string(),
        git_revision: GIT_REVISION.to_string(),
        contract_version: CONTRACT_VERSION,
        command_line: std::env::args().collect::<Vec<_>>().join(" "),
        feedback: crate::cli::feedback::recorded_feedback(
            &cfg,
            args.node.run.inputs == super::Inputs::Sim && !args.node.run.external_controller,
        ),
        setup: RunSetup::of_run(&cfg, args.node.run.aiding, &args.node.run.filters),
    };
    let mut writer = McapLogWriter::create(&args.out, &metadata)?;
    node.clock.ready()?;
    let result = match node.mode {
        ClockMode::Stepped => record_stepped(&mut node, &cfg, &mut inputs, &mut writer),
        _ => record_following_clock(&mut node, &cfg, &mut inputs, &mut writer),
    };
    // Close the file whatever ended the run: a stop or an abort still leaves a whole file.
    // After a failed write the writer refuses every call; the write's own error (the OS's
    // `No space left on device`) is the one to report, not the refusal.
    let messages = writer.messages_written();
    match (result, writer.finish()) {
        (Err(e), Err(closing)) => {
            tracing::info!("the recording is left without its summary section: {closing}");
            Err(e)
        }
        (result, Ok(path)) => {
            tracing::info!(messages, path = %path.display(), "recording closed");
            result
        }
        (Ok(()), Err(closing)) => Err(closing.into()),
    }
}

type Inputs = Vec<Box<dyn AnySubscriber>>;

fn record_stepped(node: &mut Node, cfg: &RunConfig, inputs: &mut Inputs, writer: &mut McapLogWriter) -> Result<()> {
    let others = node.clock.others();
    let mut received = Vec::new();
    let mut lost_before = vec![0; inputs.len()];
    for t_k in ticks(cfg) {
        node.clock.wait_done(&others, t_k)?;
        for (input, before) in inputs.iter_mut().zip(lost_before.iter_mut()) {
            input.drain(&mut received)?;
            node.losses(input.topic(), input.lost(), before)?;
            for msg in received.drain(..) {
                // In stepped mode the recorder receives tick k's traffic at t_k.
                writer.write(input.topic(), &msg, t_k)?;
            }
        }
        node.tick_done(t_k)?;
    }
    Ok(())
}

/// How long the recorder keeps draining after the last tick for the estimators' last outputs.
const FINAL_DRAIN: Duration = Duration::from_millis(500);

/// On the scaled and the wall clock the recorder drains every topic every millisecond and
/// stamps each message with the time it arrived by: the latest tick seen on `/clock` (scaled),
/// or the run's time now (wall: CLOCK_MONOTONIC − the epoch `/clock` gives).
fn record_following_clock(
    node: &mut Node,
    cfg: &RunConfig,
    inputs: &mut Inputs,
    writer: &mut McapLogWriter,
) -> Result<()> {
    let last_tick = cfg.scenario.ticks() * fsvd::messages::TICK_NS;
    let mut lost_before = vec![0; inputs.len()];
    let mut received = Vec::new();
    let mut round: Vec<(usize, AnyMessage)> = Vec::new();
    let mut latest_tick: Option<u64> = None;
    let mut quiet_since = Instant::now();
    let mut ended: Option<Instant> = None;
    loop {
        for (i, input) in inputs.iter_mut().enumerate() {
            input.drain(&mut received)?;
            round.extend(received.drain(..).map(|m| (i, m)));
        }
        for (input, before) in inputs.iter().zip(lost_before.iter_mut()) {
            node.losses(input.topic(), input.lost(), before)?;
        }
        let previous = latest_tick;
        for (_, m) in &round {
            if let AnyMessage::Clock(c) = m {
                latest_tick = Some(latest_tick.unwrap_or(0).max(c.t_valid_ns));
                node.observe_epoch(c.t_valid_ns);
            }
        }
        let log_time = node.run_time_ns(latest_tick.unwrap_or(0));
        for (i, m) in round.drain(..) {
            writer.write(inputs[i].topic(), &m, log_time)?;
            quiet_since = Instant::now();
        }
        if let Some(t) = latest_tick.filter(|t| Some(*t) != previous) {
            node.tick_done(t)?;
            if t >= last_tick && ended.is_none() {
                ended = Some(Instant::now());
            }
        }
        if ended.is_some_and(|e| e.elapsed() >= FINAL_DRAIN) && quiet_since.elapsed() >= FINAL_DRAIN / 5 {
            return Ok(());
        }
        if stop_requested() {
            return Err(SteppedError::Stopped.into());
        }
        match latest_tick {
            None => {
                node.clock.announce_if_due()?;
                anyhow::ensure!(
                    quiet_since.elapsed() < node.clock.connect_timeout(),
                    "record: no /clock within {:.0} s: the replayer never started",
                    node.clock.connect_timeout().as_secs_f64()
                );
            }
            Some(_) if ended.is_none() => anyhow::ensure!(
                quiet_since.elapsed() < node.clock.timeout(),
                "record: no traffic for {:.0} s: the replayer stopped or died",
                node.clock.timeout().as_secs_f64()
            ),
            _ => {}
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
