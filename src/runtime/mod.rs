//! The run-time around the library: the tick, the estimator's core every run drives, who takes
//! part in a run, the stepped clock's protocol (docs/design.md, "Clocks"), health publication
//! and clean stops on SIGINT/SIGTERM. Processes are thin shells over this and the library;
//! nothing here knows a model, and a filter only through its trait and tick scheduler.

pub mod clock;
pub mod deadline;
pub mod estimator;
pub mod realtime;
pub mod stepped;

use crate::filters::FilterKind;
use std::sync::atomic::{AtomicBool, Ordering};

/// The participants of a run, in a fixed order every process derives from the same filter
/// list: the index is the `Ack::participant` field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Roster {
    pub names: Vec<String>,
}

/// The sensor emulators of the quadrotor, each its own process, in canonical rank order.
pub const QUADROTOR_SENSORS: [&str; 5] = ["imu", "motor_speed", "baro", "mag", "gps"];

impl Roster {
    /// The simulated quadrotor's run; `external_controller`: the motor commands come from a
    /// flight controller outside the run (CONTRACT.md), so `control` is not a participant.
    pub fn quadrotor(filters: &[FilterKind], external_controller: bool) -> Self {
        let mut names = vec!["truth".to_string()];
        names.extend(QUADROTOR_SENSORS.iter().map(|s| format!("sensor-{s}")));
        if !external_controller {
            names.push("control".to_string());
        }
        names.extend(filters.iter().map(|f| format!("estimate-{f}")));
        names.push("record".to_string());
        Self { names }
    }

    /// A replay: one replayer publishes every recorded input, the estimators and the
    /// recorder run as in a live run.
    pub fn replay(filters: &[FilterKind]) -> Self {
        let mut names = vec![REPLAYER.to_string()];
        names.extend(filters.iter().map(|f| format!("estimate-{f}")));
        names.push("record".to_string());
        Self { names }
    }

    /// Indices of the participants whose watermark says a tick's sensor samples are out:
    /// the sensor emulators, or the replayer.
    pub fn sensor_producers(&self) -> Vec<usize> {
        match self.index(REPLAYER) {
            Some(i) => vec![i],
            None => self.sensors(),
        }
    }

    /// Index of the participant that publishes the motor commands: the controller, or the
    /// replayer.
    pub fn command_producer(&self) -> Option<usize> {
        self.index("control").or_else(|| self.index(REPLAYER))
    }

    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Indices of the sensor emulators.
    pub fn sensors(&self) -> Vec<usize> {
        (0..self.len())
            .filter(|&i| self.names[i].starts_with("sensor-"))
            .collect()
    }
}

/// The replayer's name in a replay's roster (its coordinator).
pub const REPLAYER: &str = "replay";

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn request_stop(_signal: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Installs SIGINT and SIGTERM handlers that only raise a flag: loops poll `stop_requested`
/// between ticks and end cleanly (the recorder closes its file).
pub fn install_stop_handlers() {
    let handler = request_stop as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}
