//! `fsvd truth`: the truth simulator at 500 Hz and the coordinator of the stepped clock.

use super::{clock_sample, no_loss, ticks, ClockMode, Node, NodeArgs};
use anyhow::Result;
use fsvd::messages::topics::{CLOCK, MOTOR_COMMAND, TRUTH_STATE};
use fsvd::messages::{Clock, MotorCommand, TruthState};
use fsvd::sim::offline::{initial_truth, run_frame};
use fsvd::sim::TICK_NS;
use std::collections::BTreeMap;

pub fn run(args: NodeArgs) -> Result<()> {
    let cfg = args.run.config()?;
    let mut node = Node::connect(&args, "truth")?;
    let (_, gravity) = run_frame(&cfg);
    let mut truth = initial_truth(&cfg, gravity);
    let mut truth_out = node.bus.publisher::<TruthState>(TRUTH_STATE)?;
    let mut clock_out = node.bus.publisher::<Clock>(CLOCK)?;
    let mut commands_in = node.bus.subscriber::<MotorCommand>(MOTOR_COMMAND)?;
    // Commands by the start of the tick they apply to.
    let mut pending: BTreeMap<u64, MotorCommand> = BTreeMap::new();
    node.clock.ready()?;
    let others = node.clock.others();
    node.clock.wait_ready(&others)?;
    tracing::info!(
        participants = node.clock.roster().len(),
        "every participant connected; time starts"
    );
    let mut last_t = 0;
    for t_k in ticks(&cfg) {
        if t_k == 0 {
            truth_out.send(truth.sample(), 0)?;
        } else {
            // Tick k starts only when every participant is done with t_{k−1}.
            node.clock.wait_done(&others, t_k - TICK_NS)?;
            while let Some(c) = commands_in.try_receive()? {
                pending.insert(c.t_valid_ns, c);
            }
            no_loss("truth: /cmd/motor_voltage", commands_in.lost)?;
            // (t_{k−1}, t_k] is flown with the command valid from t_{k−1} (zero-order hold).
            let command = pending.remove(&(t_k - TICK_NS)).ok_or_else(|| {
                anyhow::anyhow!(
                    "truth: no motor command for t = {:.2} s (the controller published none)",
                    (t_k - TICK_NS) as f64 * 1e-9
                )
            })?;
            pending.retain(|&t, _| t >= t_k);
            for sample in truth.step_tick(&command.voltage_v) {
                truth_out.send(sample, t_k)?;
            }
        }
        clock_out.send(clock_sample(t_k, ClockMode::Stepped, 1.0), t_k)?;
        node.tick_done(t_k)?;
        last_t = t_k;
    }
    // The run ends when everyone is done with the last tick.
    node.clock.wait_done(&others, last_t)?;
    tracing::info!(ticks = node.ticks, "run complete");
    Ok(())
}
