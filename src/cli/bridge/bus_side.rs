//! What both bridges do on the bus side: subscribe to every topic of the run, stay a while
//! after its end, yield the CPU to the run, and say what serving cost.

use crate::cli::nodes::{Inputs, NodeArgs};
use anyhow::Result;
use fsvd::bus::{AnySubscriber, Bus};
use fsvd::messages::topics;
use fsvd::messages::*;
use fsvd::runtime::Roster;
use std::time::Duration;

/// How long the bridge stays after the run's last tick for the estimators' last outputs.
pub const FINAL_DRAIN: Duration = Duration::from_millis(500);
/// A bridge is a viewer: it yields the CPU to the run's loops (niceness, inherited by its threads).
pub const NICENESS: libc::c_int = 10;

/// CPU time this process has used, user and system, s: what serving a viewer cost the machine.
pub fn cpu_seconds() -> f64 {
    // SAFETY: getrusage writes one rusage we own.
    let usage = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_SELF, &mut u);
        u
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(usage.ru_utime) + s(usage.ru_stime)
}

/// Every contract topic of the run, as the recorder takes them (health: of every process
/// of its roster).
pub fn subscribers(bus: &Bus, node: &NodeArgs) -> Result<Vec<Box<dyn AnySubscriber>>> {
    let mut inputs: Vec<Box<dyn AnySubscriber>> = vec![
        bus.any_subscriber::<Clock>(topics::CLOCK)?,
        // The truth before the estimates, so that an estimate finds the truth of its time.
        bus.any_subscriber::<TruthState>(topics::TRUTH_STATE)?,
        bus.any_subscriber::<TruthImuError>(topics::TRUTH_IMU_ERROR)?,
        bus.any_subscriber::<TruthBaroError>(topics::TRUTH_BARO_ERROR)?,
        bus.any_subscriber::<ReferenceState>(topics::REFERENCE_STATE)?,
        bus.any_subscriber::<Imu>(topics::IMU)?,
        bus.any_subscriber::<MotorSpeed>(topics::MOTOR_SPEED)?,
        bus.any_subscriber::<Baro>(topics::BARO)?,
        bus.any_subscriber::<Mag>(topics::MAG)?,
        bus.any_subscriber::<Gps>(topics::GPS)?,
        bus.any_subscriber::<Odometer>(topics::ODOMETER)?,
        bus.any_subscriber::<MotorCommand>(topics::MOTOR_COMMAND)?,
    ];
    for f in &node.run.filters {
        inputs.push(bus.any_subscriber::<Estimate>(&topics::estimate(f.name()))?);
        inputs.push(bus.any_subscriber::<Innovation>(&topics::innovation(f.name()))?);
    }
    let roster = match node.run.inputs {
        Inputs::Sim => Roster::quadrotor(&node.run.filters, node.run.external_controller),
        Inputs::Replay => Roster::replay(&node.run.filters),
    };
    for name in roster.names() {
        inputs.push(bus.any_subscriber::<Health>(&topics::health(&name))?);
    }
    Ok(inputs)
}
