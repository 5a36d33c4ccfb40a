//! Simulation and control: the scenario's demanded trajectory, the truth simulator, the
//! flight controller, and the offline run that drives them (with the sensor emulators) tick by
//! tick without a bus.

pub mod car;
pub mod controller;
pub mod offline;
pub mod trajectory;
pub mod truth;

/// One control tick: 10 ms (DESIGN §3).
pub const TICK_NS: u64 = 10_000_000;

/// The wall-clock estimator's defaults (DESIGN §3): it wakes this long after each tick, so
/// the tick's samples have arrived, and its estimate is due this long after the tick.
pub const DEFAULT_GRACE_MS: f64 = 1.0;
pub const DEFAULT_BUDGET_MS: f64 = 2.0;
/// Truth integration sub-steps per tick: 500 Hz.
pub const SUBSTEPS: u64 = 5;
pub const SUBSTEP_NS: u64 = TICK_NS / SUBSTEPS;
