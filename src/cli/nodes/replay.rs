//! `fsvd play --log FILE.mcap`: the replayer process — the coordinator of a replay's stepped
//! clock, publishing each tick the recorded inputs (and truth, for evaluation) that the plan
//! assigns to it, in place of the truth simulator, the sensor emulators and the controller.

use super::{clock_sample, ticks, ClockMode, Node, NodeArgs};
use anyhow::Result;
use clap::Args;
use fsvd::bus::AnyPublisher;
use fsvd::messages::topics::CLOCK;
use fsvd::messages::TICK_NS;
use fsvd::messages::*;
use fsvd::recording::replay::{Outage, ReplayPlan, Withheld, REPLAYED_TOPICS};
use fsvd::recording::McapLog;
use fsvd::runtime::realtime::{monotonic_ns, sleep_until_ns};
use fsvd::runtime::stepped::SteppedError;
use fsvd::runtime::REPLAYER;
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct PlayArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// The recorded log to replay.
    #[arg(long)]
    pub log: PathBuf,
    /// Withhold the GNSS samples valid in START:END, seconds from the log's start.
    #[arg(long)]
    pub gnss_outage: Option<Outage>,
    /// Withhold the GNSS and barometer samples valid in [START, END), seconds from the log's start.
    #[arg(long)]
    pub aid_outage: Option<Outage>,
}

pub fn run(args: PlayArgs) -> Result<()> {
    let cfg = args.node.run.config()?;
    let log = McapLog::open(&args.log)?;
    let withheld = Withheld {
        gnss: args.gnss_outage,
        aids: args.aid_outage,
    };
    let plan = ReplayPlan::from_log(&log, withheld)?;
    // The launcher has printed the plan's warnings; the log file keeps them too.
    for w in &plan.warnings {
        tracing::info!("{w}");
    }
    let mut node = Node::connect(&args.node, &cfg, REPLAYER)?;
    let bus = &node.bus;
    let mut publishers: Vec<Box<dyn AnyPublisher>> = Vec::new();
    for (topic, schema) in REPLAYED_TOPICS {
        publishers.push(match schema {
            "fsvd_msgs/TruthState" => bus.any_publisher::<TruthState>(topic)?,
            "fsvd_msgs/TruthImuError" => bus.any_publisher::<TruthImuError>(topic)?,
            "fsvd_msgs/TruthBaroError" => bus.any_publisher::<TruthBaroError>(topic)?,
            "fsvd_msgs/ReferenceState" => bus.any_publisher::<ReferenceState>(topic)?,
            "fsvd_msgs/Imu" => bus.any_publisher::<Imu>(topic)?,
            "fsvd_msgs/MotorSpeed" => bus.any_publisher::<MotorSpeed>(topic)?,
            "fsvd_msgs/Baro" => bus.any_publisher::<Baro>(topic)?,
            "fsvd_msgs/Mag" => bus.any_publisher::<Mag>(topic)?,
            "fsvd_msgs/Gps" => bus.any_publisher::<Gps>(topic)?,
            "fsvd_msgs/Odometer" => bus.any_publisher::<Odometer>(topic)?,
            _ => bus.any_publisher::<MotorCommand>(topic)?,
        });
    }
    let mut clock_out = bus.publisher::<Clock>(CLOCK)?;
    node.clock.ready()?;
    let others = node.clock.others();
    node.clock.wait_ready(&others)?;
    tracing::info!(
        messages = plan.messages.len(),
        last_tick_s = plan.last_tick_ns as f64 * 1e-9,
        "every participant connected; replay starts"
    );
    let (mode, speed) = (node.mode, args.node.run.speed);
    let mut cursor = 0;
    let mut last_t = 0;
    let started = monotonic_ns();
    for t_k in ticks(&cfg) {
        match mode {
            // As the truth simulator does: tick k starts when everyone is done with t_{k−1}.
            ClockMode::Stepped if t_k > 0 => node.clock.wait_done(&others, t_k - TICK_NS)?,
            // Each tick at its own absolute deadline, so lateness never accumulates.
            ClockMode::Scaled => {
                let deadline = started + (t_k as f64 / speed) as u64;
                let woke = sleep_until_ns(deadline).ok_or(SteppedError::Stopped)?;
                node.deadlines.wake_late.add(woke.saturating_sub(deadline));
            }
            _ => {}
        }
        for &(_, index, msg) in plan.tick(&mut cursor, t_k) {
            publishers[index].send(msg, t_k)?;
        }
        clock_out.send(clock_sample(t_k, mode, speed), t_k)?;
        node.tick_done(t_k)?;
        last_t = t_k;
    }
    if mode == ClockMode::Stepped {
        node.clock.wait_done(&others, last_t)?;
    } else {
        let late = &node.deadlines.wake_late;
        tracing::info!(
            "scaled clock at {speed}×: ticks published late by median {} µs, p99 {} µs, max {} µs",
            late.percentile_ns(50.0) / 1000,
            late.percentile_ns(99.0) / 1000,
            late.max_ns() / 1000
        );
    }
    tracing::info!(ticks = node.ticks, "replay complete");
    Ok(())
}
