//! What is flown: trajectory, duration, origin, seed, actuator noise.

use super::{ConfigError, Validate, Validator};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrajectoryKind {
    /// Frozen: on the ground 0–25 s, climb to 50 m, northward slalom, hover.
    #[serde(rename = "reference-flight-v1")]
    ReferenceFlightV1,
    /// The ground-vehicle issue, frozen: a kinematic car, 120 s, turns, a stop, a GNSS
    /// outage among "buildings" (`sim::car::ground_drive_v1`).
    #[serde(rename = "ground-drive-v1")]
    GroundDriveV1,
    /// Frozen: a slow rover, 300 s at 0.2–1.0 m/s with turns, standing its first 5 s; GNSS
    /// with velocity and a magnetometer, no odometer (`sim::car::rover_drive_v1`).
    #[serde(rename = "rover-drive-v1")]
    RoverDriveV1,
    /// Frozen: two take-offs to 10 m, a 20 m square box, two touch-downs
    /// (`scenario::trajectory::takeoff_landing_v1`).
    #[serde(rename = "takeoff-landing-v1")]
    TakeoffLandingV1,
}

impl TrajectoryKind {
    /// Whether the vehicle is a car (no motors, no controller; the ground aiding set).
    pub fn is_car(&self) -> bool {
        matches!(self, Self::GroundDriveV1 | Self::RoverDriveV1)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    pub name: String,
    pub trajectory: TrajectoryKind,
    pub duration_s: f64,
    /// Seed of every random stream of the run (each sensor derives its own from it).
    pub seed: u64,
    pub origin: OriginConfig,
    /// White noise σ_U added per motor to the applied voltage, held per 10 ms tick, V.
    pub actuator_noise_v: f64,
    /// [start, end] of the evaluation window, s from the scenario's start.
    pub evaluation_window_s: [f64; 2],
    /// A car's device mounting: its pitch and yaw relative to the car, degrees.
    pub mount_deg: [f64; 2],
    /// Vehicle parameters file, relative to this file; built-in defaults when absent.
    pub vehicle_file: Option<PathBuf>,
    pub sensors_file: Option<PathBuf>,
    pub controller_file: Option<PathBuf>,
}

/// The origin of the local NED frame: the start point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OriginConfig {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Height above the WGS84 ellipsoid, m.
    pub height_m: f64,
}

impl Default for OriginConfig {
    /// TU Darmstadt, Lichtwiese: the dissertation's test site.
    fn default() -> Self {
        Self {
            lat_deg: 49.861,
            lon_deg: 8.681,
            height_m: 160.0,
        }
    }
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            name: "reference-flight-v1".to_string(),
            trajectory: TrajectoryKind::ReferenceFlightV1,
            duration_s: 100.0,
            seed: 1,
            origin: OriginConfig::default(),
            actuator_noise_v: 0.0,
            evaluation_window_s: [30.0, 100.0],
            mount_deg: [0.0, 0.0],
            vehicle_file: None,
            sensors_file: None,
            controller_file: None,
        }
    }
}

impl ScenarioConfig {
    /// A run of `duration_s`, its evaluation window cut to fit; a run shorter than the
    /// window's start is scored over the whole run.
    pub fn set_duration(&mut self, duration_s: f64) {
        self.duration_s = duration_s;
        let window = &mut self.evaluation_window_s;
        window[1] = window[1].min(duration_s);
        if window[0] >= window[1] {
            window[0] = 0.0;
        }
    }

    /// Number of 10 ms ticks in the run.
    pub fn ticks(&self) -> u64 {
        (self.duration_s * 100.0).round() as u64
    }
}

impl Validate for ScenarioConfig {
    fn validate(&self, v: &Validator) -> Result<(), ConfigError> {
        if self.name.trim().is_empty() {
            return Err(v.fail("name", "must not be empty"));
        }
        v.in_range("duration_s", self.duration_s, 0.01, 86_400.0)?;
        let o = v.section("origin");
        o.in_range("lat_deg", self.origin.lat_deg, -89.0, 89.0)?;
        o.in_range("lon_deg", self.origin.lon_deg, -180.0, 180.0)?;
        o.in_range("height_m", self.origin.height_m, -500.0, 9_000.0)?;
        v.non_negative("actuator_noise_v", self.actuator_noise_v)?;
        for angle in self.mount_deg {
            v.in_range("mount_deg", angle, -45.0, 45.0)?;
        }
        let [start, end] = self.evaluation_window_s;
        v.non_negative("evaluation_window_s", start)?;
        v.finite("evaluation_window_s", end)?;
        if start >= end {
            return Err(v.fail(
                "evaluation_window_s",
                format!("start {start} s must be before end {end} s"),
            ));
        }
        if end > self.duration_s + 1e-9 {
            return Err(v.fail(
                "evaluation_window_s",
                format!(
                    "end {end} s lies after the scenario's end (duration_s = {})",
                    self.duration_s
                ),
            ));
        }
        Ok(())
    }
}
