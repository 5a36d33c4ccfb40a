//! Sensor emulators (docs/design.md, "Sensors"): deterministic measurement models plus white
//! noise, a random-constant initial bias and a Gauss-Markov drift, each sensor on its own
//! random stream derived from (scenario seed, sensor id) so that adding a sensor or a filter
//! never changes another sensor's noise.
//!
//! An emulator turns a truth sample valid at t into a measurement valid at t; it knows
//! nothing about the bus or the clock.

mod emulators;
pub mod noise;
mod suite;

pub use emulators::*;
pub use suite::{SensorKind, SensorSuite};
