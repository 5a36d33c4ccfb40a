//! `fsvd control`: the flight controller at 100 Hz, on truth or on a filter's estimate.

use super::{no_loss, ticks, Node, NodeArgs};
use anyhow::Result;
use fsvd::messages::topics::{self, MOTOR_COMMAND, TRUTH_STATE};
use fsvd::messages::{Estimate, MotorCommand, TruthState, STATUS_INITIALISING};
use fsvd::sim::controller::{Feedback, FlightController};
use fsvd::sim::offline::{reference_at, run_frame};

pub fn run(args: NodeArgs) -> Result<()> {
    let cfg = args.run.config()?;
    let (_, gravity) = run_frame(&cfg);
    let mut controller = FlightController::new(&cfg.controller, &cfg.vehicle, gravity);
    let mut node = Node::connect(&args, "control")?;
    let feedback = cfg.controller.feedback.clone();
    let roster = node.clock.roster().clone();
    let truth_index = roster.index("truth").unwrap_or(0);
    let mut deps = vec![truth_index];
    let mut estimate_in = None;
    if feedback != "truth" {
        let index = roster.index(&format!("estimate-{feedback}")).ok_or_else(|| {
            anyhow::anyhow!("controller feedback `{feedback}` is not among the running filters (add it to --filters, or use `truth`)")
        })?;
        deps.push(index);
        estimate_in = Some(node.bus.subscriber::<Estimate>(&topics::estimate(&feedback))?);
    }
    let mut truth_in = node.bus.subscriber::<TruthState>(TRUTH_STATE)?;
    let mut command_out = node.bus.publisher::<MotorCommand>(MOTOR_COMMAND)?;
    // The initial command must reach every subscriber, so it goes out once all are connected;
    // this participant's own announcement follows it, and time starts only after that.
    let others = node.clock.others();
    node.clock.wait_ready(&others)?;
    command_out.send(controller.initial_command(), 0)?;
    node.clock.ready()?;
    let mut last_truth: Option<TruthState> = None;
    let mut last_estimate: Option<Estimate> = None;
    for t_k in ticks(&cfg) {
        node.clock.wait_done(&deps, t_k)?;
        while let Some(t) = truth_in.try_receive()? {
            last_truth = Some(t);
        }
        no_loss("control: /truth/state", truth_in.lost)?;
        if let Some(sub) = estimate_in.as_mut() {
            while let Some(e) = sub.try_receive()? {
                last_estimate = Some(e);
            }
            no_loss("control: estimate", sub.lost)?;
        }
        let truth = last_truth
            .filter(|t| t.t_valid_ns == t_k)
            .ok_or_else(|| anyhow::anyhow!("control: no truth sample for t = {:.2} s", t_k as f64 * 1e-9))?;
        let fb = match last_estimate.filter(|e| e.t_valid_ns == t_k) {
            Some(e) if e.status != STATUS_INITIALISING => Feedback::from_estimate(&e),
            _ => Feedback::from_truth(&truth),
        };
        let command = controller.step(t_k, &reference_at(&cfg, t_k), &fb);
        command_out.send(command, t_k)?;
        node.tick_done(t_k)?;
    }
    Ok(())
}
