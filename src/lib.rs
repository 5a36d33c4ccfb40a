//! fsvd — Full State Vehicle Dynamics navigation (A. Sendobry, TU Darmstadt, 2013) beside a
//! conventional INS/GPS, as one library under thin process shells.
//!
//! The folders show the architecture:
//! - `messages` — the versioned message contract (bus and log types, topics);
//! - `config` — TOML configuration with defaults and validation;
//! - `models` — vehicle physics, gravity, geodesy, atmosphere, rotations;
//! - `sensors` — sensor emulators and their stochastic models;
//! - `sim` — trajectory, truth simulator, flight controller, the offline run;
//! - `recording` — MCAP writing and reading;
//! - `bus` and `runtime` — iceoryx2 services, the stepped clock, health and stops, which
//!   the process shells in `src/cli` wire to the library.
//!
//! None of them knows about the bus or the clock: processes wire them up.

pub mod bus;
pub mod config;
pub mod eval;
pub mod filters;
pub mod messages;
pub mod models;
pub mod recording;
pub mod runtime;
pub mod sensors;
pub mod sim;
