//! `fsvd bridge`: a run's bus served to a viewer or a peer beside the run, never part of it —
//! Foxglove over its WebSocket protocol (`foxglove`) or Zenoh for another host (`zenoh`). Both
//! tap the bus the same way (`bus_side`); a process runs one of them.

mod bus_side;
pub mod foxglove;
pub mod zenoh;

use super::nodes::NodeArgs;
use super::side_process::SideProcess;
use anyhow::Result;
use clap::Args;

/// Samples the queue to the viewer thread holds: over a second of a quadrotor run's traffic
/// (≈ 3 000 samples/s), so a viewer thread descheduled for a while loses nothing.
const DEFAULT_QUEUE: usize = 4096;

#[derive(Args, Debug, Clone)]
pub struct BridgeArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    #[command(flatten)]
    pub foxglove: foxglove::FoxgloveArgs,
    #[command(flatten)]
    pub zenoh: zenoh::ZenohArgs,
    /// Samples the bus thread may have handed to the viewer (or forwarder) thread and not yet
    /// seen taken; beyond it a new sample is dropped and counted.
    #[arg(long, default_value_t = DEFAULT_QUEUE)]
    pub queue: usize,
}

/// The process's name in the run: each kind of bridge has its own health topic and log file,
/// so that a launch may start one of each.
pub fn process_name(args: &BridgeArgs) -> &'static str {
    if args.zenoh.zenoh {
        zenoh::PROCESS
    } else {
        foxglove::PROCESS
    }
}

pub fn run(args: BridgeArgs) -> Result<()> {
    anyhow::ensure!(
        !(args.foxglove.foxglove && args.zenoh.zenoh),
        "one bridge per process: --foxglove or --zenoh (fsvd launch starts one of each)"
    );
    anyhow::ensure!(args.queue > 0, "--queue must be at least 1 sample");
    if args.zenoh.zenoh {
        return zenoh::run(&args.node, &args.zenoh, args.queue);
    }
    anyhow::ensure!(
        args.foxglove.foxglove,
        "say which bridge to run: --foxglove (the Foxglove WebSocket protocol) or --zenoh (Zenoh)"
    );
    foxglove::run(&args.node, &args.foxglove, args.queue)
}

/// The bridges a launch or a replay starts beside its roster, as its flags ask.
pub fn side_processes(foxglove: &foxglove::FoxgloveArgs, zenoh: &zenoh::ZenohArgs) -> Result<Vec<SideProcess>> {
    Ok(foxglove
        .side_process()?
        .into_iter()
        .chain(zenoh.side_process()?)
        .collect())
}
