//! fsvd — Full State Vehicle Dynamics navigation (A. Sendobry, TU Darmstadt, 2013) beside a
//! conventional INS/GPS, as one library under thin process shells.
//!
//! The folders show the architecture (docs/design.md describes it):
//! - `messages` — the versioned message contract (bus and log types, topics);
//! - `config` — TOML configuration with defaults and validation;
//! - `models` — vehicle physics, gravity, geodesy and the run's frame, magnetic field, atmosphere, rotations;
//! - `sensors` — sensor emulators, their stochastic models and a vehicle's sensor suite;
//! - `scenario` — the demanded trajectories and the reference a run follows at each tick;
//! - `filters` — the EKF core, the tick scheduler, the measurement models, FSVD, NavBus, INS/GPS;
//! - `sim` — truth simulator, flight controller, simulated car, the offline run, Monte Carlo runs;
//! - `eval` — errors and NEES against truth, statistics over runs, a log's evaluation, plots;
//! - `recording` — MCAP writing and reading, the replay plan, the comma2k19 import;
//! - `bus` — the contract's topics as iceoryx2 services;
//! - `runtime` — the tick, the estimator's core, the roster, the stepped and wall clocks, stops.
//! - `view` — the Foxglove view of a run: well-known schemas derived from contract messages, a log exported with them.
//!
//! Only `bus` and `runtime` know about the bus or the clock; the process shells in `src/cli`
//! wire them to the rest.

pub mod bus;
pub mod config;
pub mod eval;
pub mod filters;
pub mod messages;
pub mod models;
pub mod recording;
pub mod runtime;
pub mod scenario;
pub mod sensors;
pub mod sim;
pub mod view;
