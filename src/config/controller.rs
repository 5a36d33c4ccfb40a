//! Gains of the cascaded flight controller (docs/design.md, "Models"; the dissertation gives none).

use super::{ConfigError, Validate, Validator};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Where the controller takes its state from: `truth`, or the name of a filter.
    pub feedback: String,
    /// Voltage per motor while standing on the ground before take-off, V.
    pub idle_voltage_v: f64,
    /// Largest commanded tilt, degrees.
    pub max_tilt_deg: f64,
    pub position: PositionGains,
    pub attitude: AttitudeGains,
    pub rate: RateGains,
    /// Gain of the per-motor speed loop, 1/s: it speeds the ≈ 80 ms motor up, as an ESC does.
    pub motor_speed_gain_per_s: f64,
}

/// Acceleration demand a = a_ref + kp·(p_ref − p) + kd·(v_ref − v) + ki·∫(p_ref − p).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PositionGains {
    pub kp_xy: f64,
    pub kd_xy: f64,
    pub ki_xy: f64,
    pub kp_z: f64,
    pub kd_z: f64,
    pub ki_z: f64,
    /// Clamp of each integral term's contribution, m/s².
    pub integral_limit_mps2: f64,
}

/// Rate demand per rad of attitude error, 1/s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttitudeGains {
    pub kp_roll_pitch: f64,
    pub kp_yaw: f64,
}

/// Angular acceleration demand per rad/s of rate error, 1/s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RateGains {
    pub kp_roll_pitch: f64,
    pub kp_yaw: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            feedback: "truth".to_string(),
            idle_voltage_v: 3.0,
            max_tilt_deg: 30.0,
            position: PositionGains::default(),
            attitude: AttitudeGains::default(),
            rate: RateGains::default(),
            motor_speed_gain_per_s: 30.0,
        }
    }
}

impl Default for PositionGains {
    fn default() -> Self {
        Self {
            kp_xy: 1.5,
            kd_xy: 2.4,
            ki_xy: 0.2,
            kp_z: 2.0,
            kd_z: 2.8,
            ki_z: 0.3,
            integral_limit_mps2: 1.5,
        }
    }
}

impl Default for AttitudeGains {
    fn default() -> Self {
        Self {
            kp_roll_pitch: 7.0,
            kp_yaw: 3.0,
        }
    }
}

impl Default for RateGains {
    fn default() -> Self {
        Self {
            kp_roll_pitch: 22.0,
            kp_yaw: 8.0,
        }
    }
}

impl Validate for ControllerConfig {
    fn validate(&self, v: &Validator) -> Result<(), ConfigError> {
        if self.feedback.trim().is_empty() {
            return Err(v.fail("feedback", "must be `truth` or a filter name"));
        }
        v.in_range("idle_voltage_v", self.idle_voltage_v, 0.0, 1000.0)?;
        v.in_range("max_tilt_deg", self.max_tilt_deg, 1.0, 80.0)?;
        // Gains above 1000 /s (or /s²) ask for bandwidths far beyond the 100 Hz loop.
        let p = v.section("position");
        for (key, value) in [
            ("kp_xy", self.position.kp_xy),
            ("kd_xy", self.position.kd_xy),
            ("kp_z", self.position.kp_z),
            ("kd_z", self.position.kd_z),
        ] {
            p.above_up_to(key, value, 0.0, 1000.0)?;
        }
        p.in_range("ki_xy", self.position.ki_xy, 0.0, 1000.0)?;
        p.in_range("ki_z", self.position.ki_z, 0.0, 1000.0)?;
        p.in_range("integral_limit_mps2", self.position.integral_limit_mps2, 0.0, 1000.0)?;
        let a = v.section("attitude");
        a.above_up_to("kp_roll_pitch", self.attitude.kp_roll_pitch, 0.0, 1000.0)?;
        a.above_up_to("kp_yaw", self.attitude.kp_yaw, 0.0, 1000.0)?;
        let r = v.section("rate");
        r.above_up_to("kp_roll_pitch", self.rate.kp_roll_pitch, 0.0, 1000.0)?;
        r.above_up_to("kp_yaw", self.rate.kp_yaw, 0.0, 1000.0)?;
        v.in_range("motor_speed_gain_per_s", self.motor_speed_gain_per_s, 0.0, 1000.0)?;
        Ok(())
    }
}
