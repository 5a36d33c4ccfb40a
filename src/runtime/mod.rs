//! The run-time around the library: the tick, the estimator's core every run drives, who takes
//! part in a run, the stepped clock's protocol (docs/design.md, "Clocks"), health publication
//! and clean stops on SIGINT/SIGTERM. Processes are thin shells over this and the library;
//! nothing here knows a model, and a filter only through its trait and tick scheduler.

pub mod clock;
pub mod deadline;
pub mod due;
pub mod estimator;
pub mod realtime;
pub mod stepped;

use crate::filters::FilterKind;
use crate::sensors::SensorKind;
use std::sync::atomic::{AtomicBool, Ordering};

/// One process of a run, by what it does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Participant {
    /// The truth simulator, coordinator of a simulated run's stepped clock.
    Truth,
    Sensor(SensorKind),
    /// The flight controller.
    Control,
    Estimator(FilterKind),
    Record,
    /// The replayer of a log, coordinator of a replay's stepped clock.
    Replayer,
}

impl Participant {
    /// Its name in the run: its health topic, its log file, what its messages call it.
    pub fn name(&self) -> String {
        match self {
            Self::Truth => "truth".to_string(),
            Self::Sensor(kind) => format!("sensor-{kind}"),
            Self::Control => "control".to_string(),
            Self::Estimator(filter) => format!("estimate-{filter}"),
            Self::Record => "record".to_string(),
            Self::Replayer => REPLAYER.to_string(),
        }
    }
}

/// The participants of a run, in a fixed order every process derives from the same filter
/// list: the index is the `Ack::participant` field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Roster {
    pub participants: Vec<Participant>,
}

impl Roster {
    /// The simulated quadrotor's run; `external_controller`: the motor commands come from a
    /// flight controller outside the run (CONTRACT.md), so `control` is not a participant.
    pub fn quadrotor(filters: &[FilterKind], external_controller: bool) -> Self {
        let mut participants = vec![Participant::Truth];
        participants.extend(
            <SensorKind as clap::ValueEnum>::value_variants()
                .iter()
                .map(|s| Participant::Sensor(*s)),
        );
        if !external_controller {
            participants.push(Participant::Control);
        }
        participants.extend(filters.iter().map(|f| Participant::Estimator(*f)));
        participants.push(Participant::Record);
        Self { participants }
    }

    /// A replay: one replayer publishes every recorded input, the estimators and the
    /// recorder run as in a live run.
    pub fn replay(filters: &[FilterKind]) -> Self {
        let mut participants = vec![Participant::Replayer];
        participants.extend(filters.iter().map(|f| Participant::Estimator(*f)));
        participants.push(Participant::Record);
        Self { participants }
    }

    /// Every participant's name, in roster order.
    pub fn names(&self) -> Vec<String> {
        self.participants.iter().map(Participant::name).collect()
    }

    /// Indices of the participants whose watermark says a tick's sensor samples are out:
    /// the sensor emulators, or the replayer.
    pub fn sensor_producers(&self) -> Vec<usize> {
        match self.position(Participant::Replayer) {
            Some(i) => vec![i],
            None => self.sensors(),
        }
    }

    /// Index of the participant that publishes the motor commands: the controller, or the
    /// replayer.
    pub fn command_producer(&self) -> Option<usize> {
        self.position(Participant::Control)
            .or_else(|| self.position(Participant::Replayer))
    }

    pub fn position(&self, participant: Participant) -> Option<usize> {
        self.participants.iter().position(|p| *p == participant)
    }

    /// The index of the participant called `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.participants.iter().position(|p| p.name() == name)
    }

    pub fn len(&self) -> usize {
        self.participants.len()
    }

    pub fn is_empty(&self) -> bool {
        self.participants.is_empty()
    }

    /// Indices of the sensor emulators.
    pub fn sensors(&self) -> Vec<usize> {
        (0..self.len())
            .filter(|&i| matches!(self.participants[i], Participant::Sensor(_)))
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
