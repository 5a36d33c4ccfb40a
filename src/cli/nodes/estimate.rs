//! `fsvd estimate --filter NAME`: the estimator daemon — any filter of the library, fed by the
//! sensors and the motor commands, fusing in canonical order through the shared scheduler.

use super::{ClockMode, Node, NodeArgs};
use anyhow::Result;
use clap::Args;
use fsvd::bus::AnySubscriber;
use fsvd::filters::make_filter;
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::*;
use fsvd::sim::offline::{filter_context, Estimator};
use fsvd::sim::TICK_NS;

#[derive(Args, Debug, Clone)]
pub struct EstimateArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// The filter to run (fsvd | ins).
    #[arg(long)]
    pub filter: String,
}

pub fn run(args: EstimateArgs) -> Result<()> {
    let cfg = args.node.run.config()?;
    let ctx = filter_context(&cfg, args.node.run.aiding);
    let filter = make_filter(&args.filter, &ctx).map_err(anyhow::Error::msg)?;
    let mut estimator = Estimator::new(filter);
    estimator.keep_tick_cpu = false;
    let name = format!("estimate-{}", args.filter);
    let mut node = Node::connect(&args.node, &name)?;
    let roster = node.clock.roster().clone();
    let sensors = roster.sensor_producers();
    let control = roster
        .command_producer()
        .ok_or_else(|| anyhow::anyhow!("{name}: the run has no producer of motor commands"))?;
    let mut inputs: Vec<Box<dyn AnySubscriber>> = vec![
        node.bus.any_subscriber::<Imu>(topics::IMU)?,
        node.bus.any_subscriber::<MotorSpeed>(topics::MOTOR_SPEED)?,
        node.bus.any_subscriber::<Baro>(topics::BARO)?,
        node.bus.any_subscriber::<Mag>(topics::MAG)?,
        node.bus.any_subscriber::<Gps>(topics::GPS)?,
        node.bus.any_subscriber::<MotorCommand>(topics::MOTOR_COMMAND)?,
    ];
    let mut estimate_out = node.bus.publisher::<Estimate>(&topics::estimate(&args.filter))?;
    let mut innovation_out = node.bus.publisher::<Innovation>(&topics::innovation(&args.filter))?;
    // Subscribed before the announcement, so the first tick reaches it.
    let mut clock_in = node.bus.subscriber::<Clock>(topics::CLOCK)?;
    node.clock.ready()?;
    let mut received = Vec::new();
    let mut lost_before = vec![0; inputs.len()];
    let last_tick = cfg.scenario.ticks() * TICK_NS;
    let mut t_k = 0;
    loop {
        match node.mode {
            // The sensors' samples for t_k, and the command the controller stamped for t_k a
            // tick ago (a replayer's watermark covers both).
            ClockMode::Stepped => {
                node.clock.wait_done(&sensors, t_k)?;
                if t_k > 0 {
                    node.clock.wait_done(&[control], t_k - TICK_NS)?;
                }
            }
            // The replayer publishes a tick's samples before the tick itself.
            _ => t_k = node.next_clock(&mut clock_in)?.t_valid_ns,
        }
        for (input, before) in inputs.iter_mut().zip(lost_before.iter_mut()) {
            input.drain(&mut received)?;
            node.losses(&format!("{name}: {}", input.topic()), input.lost(), before)?;
        }
        for msg in received.drain(..) {
            estimator.offer(msg);
        }
        estimator.tick(t_k, |_, msg| -> Result<()> {
            match msg {
                AnyMessage::Estimate(e) => estimate_out.send(e, t_k)?,
                AnyMessage::Innovation(i) => innovation_out.send(i, t_k)?,
                _ => {}
            }
            Ok(())
        })?;
        node.tick_done(t_k)?;
        if t_k >= last_tick {
            return Ok(());
        }
        t_k += TICK_NS;
    }
}
