//! Simulation and control: the truth simulator, the flight controller, the simulated car, the
//! offline run that drives them (with the sensor emulators) tick by tick without a bus, and
//! the Monte Carlo campaign of seeded offline runs.

pub mod campaign;
pub mod car;
pub mod controller;
pub mod offline;
pub mod truth;

use crate::messages::TICK_NS;

/// Truth integration sub-steps per tick: 500 Hz.
pub const SUBSTEPS: u64 = 5;
pub const SUBSTEP_NS: u64 = TICK_NS / SUBSTEPS;
