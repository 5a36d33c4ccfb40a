//! How the vehicle flew, whatever flew it: the truth's distance to the demanded position over
//! the evaluation window, and whether the run crashed. A crash is, at any time of the run:
//! touching the ground while the demanded height is above `CRASH_DEMAND_HEIGHT_M`, a tilt
//! beyond `CRASH_TILT_DEG`, or a distance to the demanded position beyond `CRASH_DISTANCE_M`.
//! A car follows no demand: it has neither figure.

use crate::config::RunConfig;
use crate::messages::topics::AnyMessage;
use crate::messages::TruthState;
use crate::messages::TICK_NS;
use crate::recording::LoggedMessage;
use crate::scenario::reference_at;
use nalgebra::Vector3;

/// Demanded height above which touching the ground is a crash, m.
pub const CRASH_DEMAND_HEIGHT_M: f64 = 1.0;
/// Tilt of the body's z axis from the local down beyond which the run has crashed, degrees.
pub const CRASH_TILT_DEG: f64 = 60.0;
/// Distance from the demanded position beyond which the run has crashed, m.
pub const CRASH_DISTANCE_M: f64 = 10.0;

/// Which crash condition a run met first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CrashKind {
    /// On the ground while the demand was above `CRASH_DEMAND_HEIGHT_M`.
    GroundContact,
    /// Tilted beyond `CRASH_TILT_DEG`.
    Tilt,
    /// Farther than `CRASH_DISTANCE_M` from the demanded position.
    Distance,
}

impl CrashKind {
    pub fn name(&self) -> &'static str {
        match self {
            Self::GroundContact => "ground-contact",
            Self::Tilt => "tilt",
            Self::Distance => "distance",
        }
    }
}

/// The first crash of a run: when, and which condition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crash {
    pub t_s: f64,
    pub kind: CrashKind,
}

/// One run's tracking figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    /// Mean and largest distance of the truth to the demanded position over the window's
    /// ticks, m (NaN when no tick of the window was seen).
    pub err_mean_m: f64,
    pub err_max_m: f64,
    pub crash: Option<Crash>,
}

impl Tracking {
    pub fn crashed(&self) -> bool {
        self.crash.is_some()
    }

    /// The figures as the summaries name them.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "track_err_mean_m": self.err_mean_m,
            "track_err_max_m": self.err_max_m,
            "crashed": self.crashed(),
            "crash_t_s": self.crash.map(|c| c.t_s),
            "crash_kind": self.crash.map(|c| c.kind.name()),
        })
    }

    /// One line for a run's printed summary.
    pub fn describe(&self, cfg: &RunConfig) -> String {
        let [t0, t1] = cfg.scenario.evaluation_window_s;
        let verdict = match self.crash {
            None => "no crash".to_string(),
            Some(c) => format!("CRASHED at {:.2} s ({})", c.t_s, c.kind.name()),
        };
        format!(
            "tracking: the truth {:.3} m from the demand on average, {:.3} m at most ({t0:.0}–{t1:.0} s); {verdict}",
            self.err_mean_m, self.err_max_m
        )
    }
}

/// Scores truth samples, in time order, against the scenario's demand.
pub struct TrackingMonitor {
    cfg: RunConfig,
    sum_m: f64,
    ticks: usize,
    max_m: f64,
    crash: Option<Crash>,
}

impl TrackingMonitor {
    /// `None` for a car, which follows no demand.
    pub fn new(cfg: &RunConfig) -> Option<Self> {
        (!cfg.scenario.trajectory.is_car()).then(|| Self {
            cfg: cfg.clone(),
            sum_m: 0.0,
            ticks: 0,
            max_m: f64::NAN,
            crash: None,
        })
    }

    /// Takes one truth sample: every sample is checked for a crash, the window's tick samples
    /// are scored as the filters' errors are.
    pub fn observe(&mut self, truth: &TruthState) {
        let t_s = truth.t_valid_ns as f64 * 1e-9;
        let demand = reference_at(&self.cfg, truth.t_valid_ns);
        let distance = (Vector3::from(truth.p_n_m) - demand.p_n).norm();
        if self.crash.is_none() {
            let kind = if truth.on_ground != 0 && -demand.p_n.z > CRASH_DEMAND_HEIGHT_M {
                Some(CrashKind::GroundContact)
            } else if tilt_deg(truth.q_nb) > CRASH_TILT_DEG {
                Some(CrashKind::Tilt)
            } else if distance > CRASH_DISTANCE_M || !distance.is_finite() {
                Some(CrashKind::Distance)
            } else {
                None
            };
            self.crash = kind.map(|kind| Crash { t_s, kind });
        }
        let [t0, t1] = self.cfg.scenario.evaluation_window_s;
        let in_window = t_s >= t0 - 1e-9 && t_s <= t1 + 1e-9;
        if in_window && truth.t_valid_ns.is_multiple_of(TICK_NS) {
            self.sum_m += distance;
            self.ticks += 1;
            self.max_m = self.max_m.max(distance);
        }
    }

    pub fn result(&self) -> Tracking {
        Tracking {
            err_mean_m: if self.ticks > 0 {
                self.sum_m / self.ticks as f64
            } else {
                f64::NAN
            },
            err_max_m: self.max_m,
            crash: self.crash,
        }
    }
}

/// Angle between the body's z axis and the local down, degrees, for a body → NED quaternion
/// [w, x, y, z]: the down component of body z is 1 − 2(x² + y²) of a unit quaternion.
pub fn tilt_deg(q_nb: [f64; 4]) -> f64 {
    let [w, x, y, z] = q_nb;
    let norm2 = w * w + x * x + y * y + z * z;
    let cos_tilt = 1.0 - 2.0 * (x * x + y * y) / norm2;
    cos_tilt.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The tracking figures of a recorded run's truth; `None` for a car or a log without truth.
pub fn tracking_of_log(cfg: &RunConfig, messages: &[LoggedMessage]) -> Option<Tracking> {
    let mut monitor = TrackingMonitor::new(cfg)?;
    let mut seen = false;
    for m in messages {
        if let AnyMessage::TruthState(t) = m.message {
            monitor.observe(&t);
            seen = true;
        }
    }
    seen.then(|| monitor.result())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::trajectory::takeoff_landing_v1;

    /// A truth sample at the demand of `takeoff-landing-v1` at `t_s`, level, on the ground in
    /// its ground phases, moved by `offset`.
    fn sample(t_s: f64, offset: Vector3<f64>) -> TruthState {
        let t_valid_ns = (t_s * 1e9).round() as u64;
        let demand = takeoff_landing_v1(t_s);
        TruthState {
            t_valid_ns,
            p_n_m: (demand.p_n + offset).into(),
            q_nb: [1.0, 0.0, 0.0, 0.0],
            on_ground: (-demand.p_n.z < 0.01) as u8,
            ..Default::default()
        }
    }

    fn fly(change: impl Fn(&mut TruthState)) -> Tracking {
        let cfg = RunConfig::builtin("takeoff-landing-v1").expect("built-in scenario");
        let mut monitor = TrackingMonitor::new(&cfg).expect("a quadrotor scenario");
        // 500 Hz, as the truth simulator publishes.
        for i in 0..=(130 * 500) {
            let mut truth = sample(i as f64 * 2e-3, Vector3::new(0.3, 0.0, 0.0));
            change(&mut truth);
            monitor.observe(&truth);
        }
        monitor.result()
    }

    #[test]
    fn a_truth_that_follows_the_demand_has_not_crashed() {
        let tracking = fly(|_| {});
        assert_eq!(tracking.crash, None);
        assert!((tracking.err_mean_m - 0.3).abs() < 1e-9, "{}", tracking.err_mean_m);
        assert!((tracking.err_max_m - 0.3).abs() < 1e-9, "{}", tracking.err_max_m);
    }

    #[test]
    fn a_truth_that_falls_tilts_or_strays_has_crashed() {
        // Down on the ground at 30 s, in the box at 10 m.
        let fell = fly(|t| {
            if t.t_valid_ns >= 30_000_000_000 && t.t_valid_ns < 100_000_000_000 {
                t.p_n_m[2] = 0.0;
                t.on_ground = 1;
            }
        });
        assert_eq!(fell.crash.map(|c| c.kind), Some(CrashKind::GroundContact));
        assert!((fell.crash.map_or(0.0, |c| c.t_s) - 30.0).abs() < 1e-9);
        // Rolled 61° at 25 s, the position right.
        let tilted = fly(|t| {
            if t.t_valid_ns == 25_000_000_000 {
                let half = 61f64.to_radians() / 2.0;
                t.q_nb = [half.cos(), half.sin(), 0.0, 0.0];
            }
        });
        assert_eq!(tilted.crash.map(|c| c.kind), Some(CrashKind::Tilt));
        // 10.5 m from the demand for one sample at 90 s.
        let strayed = fly(|t| {
            if t.t_valid_ns == 90_000_000_000 {
                t.p_n_m[1] += 10.5;
            }
        });
        assert_eq!(strayed.crash.map(|c| c.kind), Some(CrashKind::Distance));
        assert!(strayed.err_max_m > 10.0, "{}", strayed.err_max_m);
    }

    #[test]
    fn standing_on_the_ground_below_the_crash_height_is_no_crash() {
        // Still on its feet for the first 2 s of each climb (the demand is below 1 m until
        // ≈ 12.5 s and ≈ 82.5 s), and landing early at each touch-down.
        let tracking = fly(|t| {
            let t_s = t.t_valid_ns as f64 * 1e-9;
            let demand = takeoff_landing_v1(t_s).p_n;
            if -demand.z < 0.9 {
                t.p_n_m[2] = 0.0;
                t.on_ground = 1;
            }
        });
        assert_eq!(tracking.crash, None);
    }

    #[test]
    fn tilt_is_the_angle_from_the_local_down() {
        let half = 30f64.to_radians() / 2.0;
        let pitched = [half.cos(), 0.0, half.sin(), 0.0];
        assert!((tilt_deg(pitched) - 30.0).abs() < 1e-9);
        // Heading alone tilts nothing.
        let yawed = [half.cos(), 0.0, 0.0, half.sin()];
        assert!(tilt_deg(yawed).abs() < 1e-6);
        assert!((tilt_deg([0.0, 1.0, 0.0, 0.0]) - 180.0).abs() < 1e-9);
    }

    #[test]
    fn a_car_has_no_tracking_figures() {
        let mut cfg = RunConfig::builtin("reference-flight-v1").expect("built-in scenario");
        cfg.scenario.trajectory = crate::config::TrajectoryKind::GroundDriveV1;
        assert!(TrackingMonitor::new(&cfg).is_none());
    }
}
