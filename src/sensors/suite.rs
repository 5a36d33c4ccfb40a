//! The sensors of a vehicle sampled together at each truth sample.

use super::*;
use crate::config::SensorsConfig;
use crate::messages::topics::{self, AnyMessage};
use crate::messages::TruthState;
use crate::models::geodesy::LocalFrame;
use nalgebra::Matrix3;

/// The quadrotor's sensors, each at its own rate — all of them offline, or one per
/// emulator process (each draws from its own stream, so the samples are the same either way).
pub struct SensorSuite {
    imu: Option<ImuEmulator>,
    baro: Option<BaroEmulator>,
    mag: Option<MagEmulator>,
    gps: Option<GpsEmulator>,
    motor_speed: Option<MotorSpeedEmulator>,
    odometer: Option<OdometerEmulator>,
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

    /// Only the sensor `name` (imu, motor_speed, baro, mag, gps); `None` for another name.
    pub fn only(name: &str, cfg: &SensorsConfig, frame: LocalFrame, seed: u64) -> Option<Self> {
        let mut all = Self::new(cfg, frame, seed);
        let mut one = Self {
            imu: None,
            baro: None,
            mag: None,
            gps: None,
            motor_speed: None,
            odometer: None,
        };
        match name {
            "imu" => one.imu = all.imu.take(),
            "baro" => one.baro = all.baro.take(),
            "mag" => one.mag = all.mag.take(),
            "gps" => one.gps = all.gps.take(),
            "motor_speed" => one.motor_speed = all.motor_speed.take(),
            _ => return None,
        }
        Some(one)
    }

    /// Samples every sensor due at the truth sample's time, in canonical rank order.
    pub fn sample(&mut self, truth: &TruthState, out: &mut Vec<(&'static str, AnyMessage)>) {
        let t = truth.t_valid_ns;
        if let Some(imu) = self.imu.as_mut().filter(|s| is_due(t, s.period_ns)) {
            let (sample, error) = imu.sample(truth);
            out.push((topics::IMU, sample.into()));
            out.push((topics::TRUTH_IMU_ERROR, error.into()));
        }
        if let Some(motor_speed) = self.motor_speed.as_mut().filter(|s| is_due(t, s.period_ns)) {
            out.push((topics::MOTOR_SPEED, motor_speed.sample(truth).into()));
        }
        if let Some(baro) = self.baro.as_mut().filter(|s| is_due(t, s.period_ns)) {
            let (sample, error) = baro.sample(truth);
            out.push((topics::BARO, sample.into()));
            out.push((topics::TRUTH_BARO_ERROR, error.into()));
        }
        if let Some(mag) = self.mag.as_mut().filter(|s| is_due(t, s.period_ns)) {
            out.push((topics::MAG, mag.sample(truth).into()));
        }
        if let Some(gps) = self.gps.as_mut() {
            gps.observe(truth);
        }
        if let Some(fix) = self
            .gps
            .as_mut()
            .filter(|s| is_due(t, s.period_ns))
            .and_then(|g| g.sample(truth))
        {
            out.push((topics::GPS, fix.into()));
        }
        if let Some(odometer) = self.odometer.as_mut().filter(|s| is_due(t, s.period_ns)) {
            out.push((topics::ODOMETER, odometer.sample(truth).into()));
        }
    }
}
