//! What a scenario demands of the vehicle over time, which the flight controller follows and
//! the evaluation scores against.

pub mod trajectory;

use crate::config::{RunConfig, TrajectoryKind};
use trajectory::{reference_flight_v1, takeoff_landing_v1, Reference};

/// The reference the controller follows at t_k.
pub fn reference_at(cfg: &RunConfig, t_k: u64) -> Reference {
    match cfg.scenario.trajectory {
        TrajectoryKind::ReferenceFlightV1 => reference_flight_v1(t_k as f64 * 1e-9),
        TrajectoryKind::TakeoffLandingV1 => takeoff_landing_v1(t_k as f64 * 1e-9),
        // A car has no flight controller: the quadrotor's reference stays on the ground.
        TrajectoryKind::GroundDriveV1 | TrajectoryKind::RoverDriveV1 => reference_flight_v1(0.0),
    }
}
