//! `fsvd truth`: the truth simulator at 500 Hz and the coordinator of the stepped clock.

use super::{clock_sample, ticks, ClockMode, Node, NodeArgs};
use anyhow::Result;
use fsvd::messages::topics::{CLOCK, MOTOR_COMMAND, TRUTH_STATE};
use fsvd::messages::TICK_NS;
use fsvd::messages::{Clock, MotorCommand, TruthState};
use fsvd::models::geodesy::run_frame;
use fsvd::runtime::realtime::{monotonic_ns, sleep_until_ns};
use fsvd::runtime::stepped::SteppedError;
use fsvd::sim::truth::initial_truth;
use std::collections::BTreeMap;

pub fn run(args: NodeArgs) -> Result<()> {
    let cfg = args.run.config()?;
    let mut node = Node::connect(&args, &cfg, "truth")?;
    let (_, gravity) = run_frame(&cfg);
    let mut truth = initial_truth(&cfg, gravity);
    let mut truth_out = node.bus.publisher::<TruthState>(TRUTH_STATE)?;
    let mut clock_out = node.bus.publisher::<Clock>(CLOCK)?;
    let mut commands_in = node.bus.subscriber::<MotorCommand>(MOTOR_COMMAND)?;
    // Commands by the start of the tick they apply to.
    let mut pending: BTreeMap<u64, MotorCommand> = BTreeMap::new();
    let mut commands_lost = 0;
    node.clock.ready()?;
    let others = node.clock.others();
    node.clock.wait_ready(&others)?;
    tracing::info!(
        participants = node.clock.roster().len(),
        "every participant connected; time starts"
    );
    let wall = node.mode == ClockMode::Wall;
    // Wall clock: t = 0 a moment from now, so the first `/clock` finds everyone waiting.
    let epoch = monotonic_ns() + WALL_START_LEAD_NS;
    if wall {
        node.epoch_ns = Some(epoch);
    }
    let mut applied: Option<MotorCommand> = None;
    let mut late_commands = 0u64;
    let mut last_t = 0;
    for t_k in ticks(&cfg) {
        if wall {
            let woke = sleep_until_ns(epoch + t_k).ok_or(SteppedError::Stopped)?;
            node.deadlines.wake_late.add(woke - (epoch + t_k).min(woke));
        } else if t_k > 0 {
            // Tick k starts only when every participant is done with t_{k−1}.
            node.clock.wait_done(&others, t_k - TICK_NS)?;
        }
        while let Some(c) = commands_in.try_receive()? {
            pending.insert(c.t_valid_ns, c);
        }
        node.losses("/cmd/motor_voltage", commands_in.lost, &mut commands_lost)?;
        if t_k == 0 {
            truth_out.send(truth.sample(), node.run_time_ns(0))?;
        } else {
            // (t_{k−1}, t_k] is flown with the command valid from t_{k−1} (zero-order hold).
            let due = t_k - TICK_NS;
            let command = match pending.remove(&due) {
                Some(c) => c,
                // Live, a command that has not arrived by its tick is late: the last one holds.
                None if wall => {
                    late_commands += 1;
                    if late_commands.is_power_of_two() {
                        tracing::warn!(
                            "truth: no motor command for t = {:.2} s by its tick ({late_commands} so far): holding the last",
                            due as f64 * 1e-9
                        );
                    }
                    // Before any command, the motors stand still and the vehicle on the ground.
                    applied.unwrap_or(MotorCommand {
                        landed: 1,
                        ..Default::default()
                    })
                }
                None => anyhow::bail!(
                    "truth: no motor command for t = {:.2} s (the controller published none)",
                    due as f64 * 1e-9
                ),
            };
            applied = Some(command);
            pending.retain(|&t, _| t >= t_k);
            let t_pub = node.run_time_ns(t_k);
            for sample in truth.step_tick(&command.voltage_v) {
                truth_out.send(sample, t_pub)?;
            }
        }
        clock_out.send(clock_sample(t_k, node.mode, 1.0), node.run_time_ns(t_k))?;
        node.late_samples = late_commands;
        node.tick_done(t_k)?;
        last_t = t_k;
    }
    // The run ends when everyone is done with the last tick.
    if !wall {
        node.clock.wait_done(&others, last_t)?;
    }
    node.linger_after_last_tick();
    tracing::info!(ticks = node.ticks, late_commands, "run complete");
    Ok(())
}

/// How far ahead of the moment everyone is connected the wall clock's t = 0 is set.
const WALL_START_LEAD_NS: u64 = 200_000_000;
