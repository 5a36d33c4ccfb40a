//! The run's time base, shared by every process, the offline run, replay and evaluation.

/// The wall-clock estimator's defaults (docs/design.md, "Clocks"): it wakes this long after
/// each tick, so the tick's samples have arrived, and its estimate is due this long after the
/// tick.
pub const DEFAULT_GRACE_MS: f64 = 1.0;
pub const DEFAULT_BUDGET_MS: f64 = 2.0;
