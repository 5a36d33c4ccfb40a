//! `fsvd control`: the flight controller at 100 Hz, on truth or on a filter's estimate.

use super::{ClockMode, Node, NodeArgs};
use anyhow::Result;
use fsvd::messages::topics::{self, MOTOR_COMMAND, TRUTH_STATE};
use fsvd::messages::TICK_NS;
use fsvd::messages::{Clock, Estimate, MotorCommand, TruthState, STATUS_INITIALISING};
use fsvd::models::geodesy::run_frame;
use fsvd::runtime::Participant;
use fsvd::scenario::reference_at;
use fsvd::sim::controller::{Feedback, FlightController};

pub fn run(args: NodeArgs) -> Result<()> {
    let cfg = args.run.config()?;
    let (_, gravity) = run_frame(&cfg);
    let mut controller = FlightController::new(&cfg.controller, &cfg.vehicle, gravity);
    let mut node = Node::connect(&args, &cfg, "control")?;
    let feedback = cfg.controller.feedback.clone();
    let roster = node.clock.roster().clone();
    let truth_index = roster.position(Participant::Truth).unwrap_or(0);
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
    let mut clock_in = node.bus.subscriber::<Clock>(topics::CLOCK)?;
    // The initial command must reach every subscriber, so it goes out once all are connected;
    // this participant's own announcement follows it, and time starts only after that.
    let others = node.clock.others();
    node.clock.wait_ready(&others)?;
    command_out.send(controller.initial_command(), 0)?;
    node.clock.ready()?;
    let mut last_truth: Option<TruthState> = None;
    let mut last_estimate: Option<Estimate> = None;
    let (mut truth_lost, mut estimate_lost) = (0, 0);
    let last_tick = cfg.scenario.ticks() * TICK_NS;
    let mut t_k = 0;
    loop {
        t_k = node.next_tick(&mut clock_in, &deps, t_k)?;
        if node.mode == ClockMode::Wall {
            // Live, a command for a tick already gone is useless: act on the latest tick.
            while let Some(c) = clock_in.try_receive()? {
                t_k = t_k.max(c.t_valid_ns);
            }
        }
        while let Some(t) = truth_in.try_receive()? {
            last_truth = Some(t);
        }
        node.losses("/truth/state", truth_in.lost, &mut truth_lost)?;
        if let Some(sub) = estimate_in.as_mut() {
            while let Some(e) = sub.try_receive()? {
                last_estimate = Some(e);
            }
            node.losses("estimate", sub.lost, &mut estimate_lost)?;
        }
        let truth = match last_truth.filter(|t| t.t_valid_ns >= t_k) {
            Some(t) => t,
            None if node.mode == ClockMode::Wall => {
                // Live, a lost truth sample costs one command (the truth holds the last).
                tracing::warn!(
                    "control: no truth sample for t = {:.2} s: no command this tick",
                    t_k as f64 * 1e-9
                );
                node.tick_done(t_k)?;
                t_k += TICK_NS;
                continue;
            }
            None => anyhow::bail!("control: no truth sample for t = {:.2} s", t_k as f64 * 1e-9),
        };
        // Stepped: the estimate for t_k. Wall: the latest, at most a tick old (the estimator
        // publishes t_k a grace period after the truth does).
        let fresh =
            |e: &Estimate| e.t_valid_ns == t_k || (node.mode == ClockMode::Wall && e.t_valid_ns + TICK_NS >= t_k);
        let fb = match last_estimate.filter(fresh) {
            Some(e) if e.status != STATUS_INITIALISING => Feedback::from_estimate(&e),
            _ => Feedback::from_truth(&truth),
        };
        let command = controller.step(t_k, &reference_at(&cfg, t_k), &fb);
        command_out.send(command, node.run_time_ns(t_k))?;
        node.tick_done(t_k)?;
        if t_k >= last_tick {
            node.linger_after_last_tick();
            return Ok(());
        }
        t_k += TICK_NS;
    }
}
