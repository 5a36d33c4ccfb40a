//! `fsvd sensor --kind NAME`: one sensor emulator, sampling the truth at the end of each tick.

use super::{ClockMode, Node, NodeArgs};
use anyhow::Result;
use clap::Args;
use fsvd::messages::topics::{self, AnyMessage, TRUTH_STATE};
use fsvd::messages::TICK_NS;
use fsvd::messages::*;
use fsvd::models::geodesy::run_frame;
use fsvd::runtime::Participant;
use fsvd::sensors::{SensorKind, SensorSuite};
use std::collections::BTreeMap;

#[derive(Args, Debug, Clone)]
pub struct SensorArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// The sensor to emulate.
    #[arg(long, value_enum)]
    pub kind: SensorKind,
}

/// Publishes one topic's samples at a publication time.
type Send = Box<dyn FnMut(AnyMessage, u64) -> Result<()>>;

/// The publishers one emulator needs, by topic.
struct Outputs {
    bus_topics: Vec<(&'static str, Send)>,
}

fn output<M>(node: &Node, topic: &'static str) -> Result<(&'static str, Send)>
where
    M: Message + core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + TryFrom<AnyMessage>,
{
    let mut publisher = node.bus.publisher::<M>(topic)?;
    Ok((
        topic,
        Box::new(move |msg: AnyMessage, t_pub: u64| {
            let Ok(m) = M::try_from(msg) else {
                anyhow::bail!("sensor: a {topic} sample of another type");
            };
            publisher.send(m, t_pub)?;
            Ok(())
        }),
    ))
}

pub fn run(args: SensorArgs) -> Result<()> {
    let cfg = args.node.run.config()?;
    let kind = args.kind;
    let (frame, _) = run_frame(&cfg);
    let mut suite = SensorSuite::only(kind, &cfg.sensors, frame, cfg.scenario.seed);
    let name = Participant::Sensor(kind).name();
    let mut node = Node::connect(&args.node, &cfg, &name)?;
    let mut outputs = Outputs {
        bus_topics: match kind {
            SensorKind::Imu => vec![
                output::<Imu>(&node, topics::IMU)?,
                output::<TruthImuError>(&node, topics::TRUTH_IMU_ERROR)?,
            ],
            SensorKind::Baro => vec![
                output::<Baro>(&node, topics::BARO)?,
                output::<TruthBaroError>(&node, topics::TRUTH_BARO_ERROR)?,
            ],
            SensorKind::Mag => vec![output::<Mag>(&node, topics::MAG)?],
            SensorKind::Gps => vec![output::<Gps>(&node, topics::GPS)?],
            SensorKind::MotorSpeed => vec![output::<MotorSpeed>(&node, topics::MOTOR_SPEED)?],
        },
    };
    let mut truth_in = node.bus.subscriber::<TruthState>(TRUTH_STATE)?;
    let mut clock_in = node.bus.subscriber::<Clock>(topics::CLOCK)?;
    let truth_index = node.clock.roster().position(Participant::Truth).unwrap_or(0);
    node.clock.ready()?;
    let mut truth_by_time: BTreeMap<u64, TruthState> = BTreeMap::new();
    let mut samples = Vec::new();
    let mut lost_before = 0;
    let last_tick = cfg.scenario.ticks() * TICK_NS;
    let mut t_k = 0;
    loop {
        // The truth publishes a tick's samples before its watermark and its `/clock`.
        t_k = node.next_tick(&mut clock_in, &[truth_index], t_k)?;
        // By time: a follower that fell a tick behind the wall clock catches up tick by tick.
        while let Some(t) = truth_in.try_receive()? {
            truth_by_time.insert(t.t_valid_ns, t);
        }
        node.losses("/truth/state", truth_in.lost, &mut lost_before)?;
        if !truth_by_time.contains_key(&t_k) {
            anyhow::ensure!(
                node.mode == ClockMode::Wall,
                "{name}: no truth sample for t = {:.2} s",
                t_k as f64 * 1e-9
            );
            // Live, a lost truth sample costs this tick's sample, not the emulator.
            tracing::warn!(
                "{name}: no truth sample for t = {:.2} s: no sample this tick",
                t_k as f64 * 1e-9
            );
            node.tick_done(t_k)?;
            t_k += TICK_NS;
            continue;
        }
        // Every truth sample of the tick, in order: a sensor faster than the tick samples
        // between its ticks as offline.
        for state in truth_by_time.range(..=t_k).map(|(_, s)| s) {
            suite.sample(state, &mut samples);
        }
        truth_by_time.retain(|&t, _| t > t_k);
        let t_pub = node.run_time_ns(t_k);
        for (topic, msg) in samples.drain(..) {
            let (_, send) = outputs
                .bus_topics
                .iter_mut()
                .find(|(t, _)| *t == topic)
                .ok_or_else(|| anyhow::anyhow!("{name}: no publisher for {topic}"))?;
            send(msg, t_pub)?;
        }
        node.tick_done(t_k)?;
        if t_k >= last_tick {
            node.linger_after_last_tick();
            return Ok(());
        }
        t_k += TICK_NS;
    }
}
