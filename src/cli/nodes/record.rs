//! `fsvd record --out FILE.mcap`: every topic of the run into one MCAP file (DESIGN §5). In
//! stepped mode it is a participant: it drains everything valid up to t_k before it acks, so
//! nothing is lost; zstd chunks are closed at least every second of run time, so a kill of any
//! process, this one included, leaves the file readable to its last chunk.

use super::{no_loss, ticks, Node, NodeArgs};
use anyhow::Result;
use clap::Args;
use fsvd::bus::AnySubscriber;
use fsvd::messages::topics;
use fsvd::messages::*;
use fsvd::recording::{McapLogWriter, RunMetadata, GIT_REVISION};
use std::path::PathBuf;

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
    let mut node = Node::connect(&args.node, "record")?;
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
        inputs.push(bus.any_subscriber::<Innovation>(&topics::innovation(f))?);
        inputs.push(bus.any_subscriber::<Estimate>(&topics::estimate(f))?);
    }
    for name in &node.clock.roster().names.clone() {
        inputs.push(bus.any_subscriber::<Health>(&topics::health(name))?);
    }
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let metadata = RunMetadata {
        seed: cfg.scenario.seed,
        scenario: cfg.scenario.name.clone(),
        config_toml: cfg.to_toml(),
        clock_mode: "stepped".to_string(),
        git_revision: GIT_REVISION.to_string(),
        contract_version: CONTRACT_VERSION,
        command_line: std::env::args().collect::<Vec<_>>().join(" "),
    };
    let mut writer = McapLogWriter::create(&args.out, &metadata)?;
    node.clock.ready()?;
    let others = node.clock.others();
    let mut received = Vec::new();
    let result = (|| -> Result<()> {
        for t_k in ticks(&cfg) {
            node.clock.wait_done(&others, t_k)?;
            for input in inputs.iter_mut() {
                input.drain(&mut received)?;
                no_loss(&format!("record: {}", input.topic()), input.lost())?;
                for msg in received.drain(..) {
                    // In stepped mode the recorder receives tick k's traffic at t_k.
                    writer.write(input.topic(), &msg, t_k)?;
                }
            }
            node.tick_done(t_k)?;
        }
        Ok(())
    })();
    // Close the file whatever ended the run: a stop or an abort still leaves a whole file.
    let messages = writer.messages_written();
    let path = writer.finish()?;
    tracing::info!(messages, path = %path.display(), "recording closed");
    result
}
