//! The sensors of a vehicle sampled together at each truth sample.

use super::*;
use crate::config::{Outage, SensorsConfig};
use crate::messages::topics::{self, AnyMessage};
use crate::messages::TruthState;
use crate::models::geodesy::LocalFrame;
use nalgebra::Matrix3;

/// One of the quadrotor's sensors, each an emulator process of its own on the bus; in
/// canonical rank order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SensorKind {
    Imu,
    #[value(name = "motor_speed")]
    MotorSpeed,
    Baro,
    Mag,
    Gps,
}

impl SensorKind {
    /// The sensor's name: its emulator's `sensor-<name>` and its flag value.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Imu => "imu",
            Self::MotorSpeed => "motor_speed",
            Self::Baro => "baro",
            Self::Mag => "mag",
            Self::Gps => "gps",
        }
    }
}

impl std::fmt::Display for SensorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The quadrotor's sensors, each at its own rate — all of them offline, or one per
/// emulator process (each draws from its own stream, so the samples are the same either way).
pub struct SensorSuite {
    imu: Option<ImuEmulator>,
    baro: Option<BaroEmulator>,
    mag: Option<MagEmulator>,
    gps: Option<GpsEmulator>,
    motor_speed: Option<MotorSpeedEmulator>,
    odometer: Option<OdometerEmulator>,
    /// The configuration's aid outages: the GNSS and barometer samples valid in them are
    /// drawn (the noise streams advance) but not published.
    aid_outages: Vec<Outage>,
    /// The truth sample before: a sensor is due at the first one at or after each multiple
    /// of its period (`is_due`).
    previous_ns: Option<u64>,
}

impl SensorSuite {
    pub fn new(cfg: &SensorsConfig, frame: LocalFrame, seed: u64) -> Self {
        Self {
            imu: Some(ImuEmulator::new(&cfg.imu, seed)),
            baro: Some(BaroEmulator::new(&cfg.baro, frame.origin.height_m, seed)),
            mag: Some(MagEmulator::new(&cfg.mag, seed)),
            gps: Some(GpsEmulator::new(&cfg.gps, frame, seed)),
            motor_speed: Some(MotorSpeedEmulator::new(&cfg.motor_speed, seed)),
            odometer: None,
            aid_outages: Outage::all(&cfg.aid_outages_s),
            previous_ns: None,
        }
    }

    /// A car's sensors (the ground-vehicle issue): IMU, barometer, GNSS and odometer; its
    /// magnetometer would see the car, and it has no rotors. `c_cb` turns the device's axes
    /// into the car's (the mount).
    pub fn car(cfg: &SensorsConfig, frame: LocalFrame, c_cb: Matrix3<f64>, seed: u64) -> Self {
        Self {
            mag: None,
            motor_speed: None,
            odometer: Some(OdometerEmulator::new(&cfg.odometer, c_cb, seed)),
            ..Self::new(cfg, frame, seed)
        }
    }

    /// A rover's sensors (`rover-drive-v1`): IMU, barometer, GNSS and a magnetometer (a small
    /// vehicle's, away from a car's steel), no odometer and no rotors.
    pub fn rover(cfg: &SensorsConfig, frame: LocalFrame, seed: u64) -> Self {
        Self {
            motor_speed: None,
            ..Self::new(cfg, frame, seed)
        }
    }

    /// Only the sensor `kind`.
    pub fn only(kind: SensorKind, cfg: &SensorsConfig, frame: LocalFrame, seed: u64) -> Self {
        let mut all = Self::new(cfg, frame, seed);
        let mut one = Self {
            imu: None,
            baro: None,
            mag: None,
            gps: None,
            motor_speed: None,
            odometer: None,
            aid_outages: Vec::new(),
            previous_ns: None,
        };
        one.aid_outages = std::mem::take(&mut all.aid_outages);
        match kind {
            SensorKind::Imu => one.imu = all.imu.take(),
            SensorKind::Baro => one.baro = all.baro.take(),
            SensorKind::Mag => one.mag = all.mag.take(),
            SensorKind::Gps => one.gps = all.gps.take(),
            SensorKind::MotorSpeed => one.motor_speed = all.motor_speed.take(),
        }
        one
    }

    /// Samples every sensor due at the truth sample's time, in canonical rank order; the IMU
    /// every sample valid since the truth sample before, each at its own time. Call with
    /// every truth sample, in order.
    pub fn sample(&mut self, truth: &TruthState, out: &mut Vec<(&'static str, AnyMessage)>) {
        let t = truth.t_valid_ns;
        let previous = self.previous_ns.replace(t);
        let due = |period_ns: u64| is_due(previous, t, period_ns);
        let aid_withheld = self.aid_outages.iter().any(|o| o.withholds_aid(t));
        if let Some(imu) = self.imu.as_mut() {
            while let Some((sample, error)) = imu.sample_due(truth) {
                out.push((topics::IMU, sample.into()));
                out.push((topics::TRUTH_IMU_ERROR, error.into()));
            }
            imu.passed(truth);
        }
        if let Some(motor_speed) = self.motor_speed.as_mut().filter(|s| due(s.period_ns)) {
            out.push((topics::MOTOR_SPEED, motor_speed.sample(truth).into()));
        }
        if let Some(baro) = self.baro.as_mut().filter(|s| due(s.period_ns)) {
            let (sample, error) = baro.sample(truth);
            // The truth's barometer error is the evaluation's, not an aid: it stays.
            if !aid_withheld {
                out.push((topics::BARO, sample.into()));
            }
            out.push((topics::TRUTH_BARO_ERROR, error.into()));
        }
        if let Some(mag) = self.mag.as_mut().filter(|s| due(s.period_ns)) {
            out.push((topics::MAG, mag.sample(truth).into()));
        }
        if let Some(gps) = self.gps.as_mut() {
            gps.observe(truth);
        }
        if let Some(fix) = self
            .gps
            .as_mut()
            .filter(|s| due(s.period_ns))
            .and_then(|g| g.sample(truth))
            .filter(|_| !aid_withheld)
        {
            out.push((topics::GPS, fix.into()));
        }
        if let Some(odometer) = self.odometer.as_mut().filter(|s| due(s.period_ns)) {
            out.push((topics::ODOMETER, odometer.sample(truth).into()));
        }
    }
}
