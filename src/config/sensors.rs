//! Sensor models' parameters (dissertation Tables 5.2–5.3; how they are read: docs/design.md,
//! "Sensors").

use super::{ConfigError, Validate, Validator};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorsConfig {
    /// [start, end) s of each window in which the GNSS fixes and the barometer are withheld
    /// from the filters, the magnetometer not (`--aid-outage`): the emulators still sample, so
    /// the other samples stay as they were. First in the struct: TOML writes values before
    /// the sections.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub aid_outages_s: Vec<[f64; 2]>,
    pub imu: ImuConfig,
    pub baro: BaroConfig,
    pub mag: MagConfig,
    pub gps: GpsConfig,
    pub motor_speed: MotorSpeedConfig,
    pub odometer: OdometerConfig,
}

/// A window of seconds from the run's (or the log's) start in which samples are withheld
/// from the filters: `--gnss-outage` (the fixes, valid in [start, end], as the scenario's
/// `gps.outages_s`) and `--aid-outage` (the fixes and the barometer, valid in [start, end)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outage {
    pub start_s: f64,
    pub end_s: f64,
}

impl Outage {
    /// Whether an aid outage withholds a sample valid at `t_ns` from the start: [start, end),
    /// compared in whole nanoseconds so that 70 s is 70 000 000 000 ns on every path.
    pub fn withholds_aid(&self, t_ns: u64) -> bool {
        let ns = |s: f64| (s * 1e9).round() as u64;
        t_ns >= ns(self.start_s) && t_ns < ns(self.end_s)
    }

    /// The outages of `windows` (a configuration's `[start, end]` pairs).
    pub fn all(windows: &[[f64; 2]]) -> Vec<Self> {
        windows
            .iter()
            .map(|&[start_s, end_s]| Self { start_s, end_s })
            .collect()
    }
}

/// The text `FromStr` reads back: `START:END`, each the shortest text of its value.
impl std::fmt::Display for Outage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.start_s, self.end_s)
    }
}

/// Text that is not an outage window.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OutageError {
    #[error("`{0}` is not START:END in seconds with 0 ≤ START < END (e.g. 20:40)")]
    NotAWindow(String),
}

impl std::str::FromStr for Outage {
    type Err = OutageError;
    fn from_str(s: &str) -> Result<Self, OutageError> {
        let parse = |x: &str| x.trim().parse::<f64>().ok().filter(|v| v.is_finite() && *v >= 0.0);
        match s.split_once(':').map(|(a, b)| (parse(a), parse(b))) {
            Some((Some(start_s), Some(end_s))) if start_s < end_s => Ok(Self { start_s, end_s }),
            _ => Err(OutageError::NotAWindow(s.to_string())),
        }
    }
}

/// One inertial axis triple: white noise, a random-constant initial bias, and a first-order
/// Gauss-Markov drift `μ̇ = −μ/τ + w`, w of density `drift_density` (unit/√s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InertialAxisConfig {
    /// White-noise standard deviation per sample.
    pub noise: f64,
    /// Standard deviation of the initial bias, drawn once per run.
    pub initial_bias_sigma: f64,
    /// Correlation time τ of the drift, s.
    pub drift_tau_s: f64,
    /// Density σ_w of the drift's driving noise, unit/√s (Table 5.3's "RW noise 1e-4" is the
    /// σ per 100 Hz sample: 1e-4 · √100 = 1e-3 /√s).
    pub drift_density: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuConfig {
    pub rate_hz: f64,
    /// The emulator's timing jitter, a fraction of the period: sample k is valid at
    /// k·T + u·jitter·T, u uniform in [−1, 1] (0: on the period). Below ½, so the samples
    /// keep their order.
    pub jitter: f64,
    /// Accelerometer, m/s².
    #[serde(deserialize_with = "accel_or_default")]
    pub accel: InertialAxisConfig,
    /// Gyroscope, rad/s.
    #[serde(deserialize_with = "gyro_or_default")]
    pub gyro: InertialAxisConfig,
}

/// An inertial axis triple as a file gives it: a key left out takes its sensor's default,
/// which differs between the accelerometer and the gyroscope (so no one `Default` serves).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PartialAxis {
    noise: Option<f64>,
    initial_bias_sigma: Option<f64>,
    drift_tau_s: Option<f64>,
    drift_density: Option<f64>,
}

impl PartialAxis {
    fn over(self, d: InertialAxisConfig) -> InertialAxisConfig {
        InertialAxisConfig {
            noise: self.noise.unwrap_or(d.noise),
            initial_bias_sigma: self.initial_bias_sigma.unwrap_or(d.initial_bias_sigma),
            drift_tau_s: self.drift_tau_s.unwrap_or(d.drift_tau_s),
            drift_density: self.drift_density.unwrap_or(d.drift_density),
        }
    }
}

fn accel_or_default<'de, D: serde::Deserializer<'de>>(d: D) -> Result<InertialAxisConfig, D::Error> {
    Ok(PartialAxis::deserialize(d)?.over(ImuConfig::default().accel))
}

fn gyro_or_default<'de, D: serde::Deserializer<'de>>(d: D) -> Result<InertialAxisConfig, D::Error> {
    Ok(PartialAxis::deserialize(d)?.over(ImuConfig::default().gyro))
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            jitter: 0.0,
            accel: InertialAxisConfig {
                noise: 5.8e-2,
                initial_bias_sigma: 0.5,
                drift_tau_s: 100.0,
                drift_density: 1e-3,
            },
            gyro: InertialAxisConfig {
                noise: 1.4e-2,
                initial_bias_sigma: 2.0e-2,
                drift_tau_s: 100.0,
                drift_density: 1e-3,
            },
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaroConfig {
    pub rate_hz: f64,
    /// White noise, Pa (5.8 Pa ≙ 0.49 m near the ground).
    pub noise_pa: f64,
    /// Standard deviation of the per-run weather offset, Pa.
    pub offset_sigma_pa: f64,
}

impl Default for BaroConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            noise_pa: 5.8,
            offset_sigma_pa: 100.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MagConfig {
    pub rate_hz: f64,
    /// White noise on the normalised field, per axis.
    pub noise: f64,
    /// Declination, degrees east of north (≈ 3° at Darmstadt).
    pub declination_deg: f64,
    /// Inclination, degrees below the horizon (≈ 65° at Darmstadt).
    pub inclination_deg: f64,
}

impl Default for MagConfig {
    fn default() -> Self {
        Self {
            rate_hz: 20.0,
            noise: 1.29e-2,
            declination_deg: 3.0,
            inclination_deg: 65.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpsConfig {
    pub rate_hz: f64,
    /// White noise per horizontal axis, m.
    pub horizontal_sigma_m: f64,
    /// White noise on height, m.
    pub vertical_sigma_m: f64,
    /// White noise per velocity axis, m/s.
    pub velocity_sigma_mps: f64,
    /// [start, end] s of each GNSS outage the emulator simulates ("buildings"): no fixes.
    pub outages_s: Vec<[f64; 2]>,
    /// Prior mean of the receiver's position latency the ground filters estimate (a fix
    /// stamped on arrival reports the position this long before), s.
    pub latency_s: f64,
    /// Its prior σ, s; 0 pins it at `latency_s` (0 and 0: fixes valid on arrival).
    pub latency_sigma_s: f64,
    /// Prior mean of the latency of the fix's speed and course, s.
    pub velocity_latency_s: f64,
    /// Its prior σ, s; 0 pins it at `velocity_latency_s`.
    pub velocity_latency_sigma_s: f64,
    /// What the emulated receiver's fix lags by, s: it publishes at t the position of
    /// t − this (the simulator's truth for the filters' `latency_s`).
    pub emulated_latency_s: f64,
    /// What its velocity lags by, s.
    pub emulated_velocity_latency_s: f64,
}

impl Default for GpsConfig {
    fn default() -> Self {
        Self {
            rate_hz: 4.0,
            horizontal_sigma_m: 3.0,
            vertical_sigma_m: 4.5,
            velocity_sigma_mps: 0.1,
            outages_s: Vec::new(),
            latency_s: 0.0,
            latency_sigma_s: 0.0,
            velocity_latency_s: 0.0,
            velocity_latency_sigma_s: 0.0,
            emulated_latency_s: 0.0,
            emulated_velocity_latency_s: 0.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorSpeedConfig {
    pub rate_hz: f64,
    pub noise_radps: f64,
}

impl Default for MotorSpeedConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            noise_radps: 1.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometerConfig {
    pub rate_hz: f64,
    pub noise_mps: f64,
    /// True scale factor of the odometer (measured = scale · true speed + noise).
    pub scale: f64,
}

impl Default for OdometerConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            noise_mps: 0.05,
            scale: 1.0,
        }
    }
}

impl InertialAxisConfig {
    /// `largest`: the largest σ a working sensor of this kind has, in its unit.
    fn validate(&self, v: &Validator, largest: f64) -> Result<(), ConfigError> {
        v.in_range("noise", self.noise, 0.0, largest)?;
        v.in_range("initial_bias_sigma", self.initial_bias_sigma, 0.0, largest)?;
        v.above_up_to("drift_tau_s", self.drift_tau_s, 0.0, 1.0e6)?;
        v.in_range("drift_density", self.drift_density, 0.0, largest)?;
        Ok(())
    }
}

impl Validate for SensorsConfig {
    /// Noise figures are σ, at most what a sensor that still measures anything has (an
    /// accelerometer's 100 m/s², a gyroscope's 10 rad/s, a GNSS receiver's 10 km).
    fn validate(&self, v: &Validator) -> Result<(), ConfigError> {
        let imu = v.section("imu");
        imu.imu_rate("rate_hz", self.imu.rate_hz)?;
        if !(0.0..0.5).contains(&self.imu.jitter) {
            return Err(imu.fail(
                "jitter",
                format!(
                    "must lie in [0, 0.5): a fraction of the period, below half so that the samples \
                     keep their order (got {})",
                    crate::config::number(self.imu.jitter)
                ),
            ));
        }
        self.imu.accel.validate(&imu.section("accel"), 100.0)?;
        self.imu.gyro.validate(&imu.section("gyro"), 10.0)?;
        let baro = v.section("baro");
        baro.sensor_rate("rate_hz", self.baro.rate_hz)?;
        baro.in_range("noise_pa", self.baro.noise_pa, 0.0, 1.0e4)?;
        baro.in_range("offset_sigma_pa", self.baro.offset_sigma_pa, 0.0, 1.0e4)?;
        let mag = v.section("mag");
        mag.sensor_rate("rate_hz", self.mag.rate_hz)?;
        mag.in_range("noise", self.mag.noise, 0.0, 10.0)?;
        mag.in_range("declination_deg", self.mag.declination_deg, -180.0, 180.0)?;
        mag.in_range("inclination_deg", self.mag.inclination_deg, -90.0, 90.0)?;
        let gps = v.section("gps");
        gps.gnss_rate("rate_hz", self.gps.rate_hz)?;
        gps.in_range("horizontal_sigma_m", self.gps.horizontal_sigma_m, 0.0, 1.0e4)?;
        gps.in_range("vertical_sigma_m", self.gps.vertical_sigma_m, 0.0, 1.0e4)?;
        gps.in_range("velocity_sigma_mps", self.gps.velocity_sigma_mps, 0.0, 100.0)?;
        gps.in_range("latency_s", self.gps.latency_s, 0.0, 1.0)?;
        gps.in_range("latency_sigma_s", self.gps.latency_sigma_s, 0.0, 1.0)?;
        gps.in_range("velocity_latency_s", self.gps.velocity_latency_s, 0.0, 1.0)?;
        gps.in_range("velocity_latency_sigma_s", self.gps.velocity_latency_sigma_s, 0.0, 1.0)?;
        gps.in_range("emulated_latency_s", self.gps.emulated_latency_s, 0.0, 1.0)?;
        gps.in_range(
            "emulated_velocity_latency_s",
            self.gps.emulated_velocity_latency_s,
            0.0,
            1.0,
        )?;
        for [start, end] in &self.gps.outages_s {
            gps.non_negative("outages_s", *start)?;
            if end.partial_cmp(start) != Some(std::cmp::Ordering::Greater) {
                return Err(gps.fail("outages_s", format!("outage [{start}, {end}] must end after it starts")));
            }
        }
        for &[start_s, end_s] in &self.aid_outages_s {
            v.non_negative("aid_outages_s", start_s)?;
            if end_s.partial_cmp(&start_s) != Some(std::cmp::Ordering::Greater) {
                return Err(v.fail(
                    "aid_outages_s",
                    format!("outage [{start_s}, {end_s}) must end after it starts"),
                ));
            }
        }
        let ms = v.section("motor_speed");
        ms.sensor_rate("rate_hz", self.motor_speed.rate_hz)?;
        ms.in_range("noise_radps", self.motor_speed.noise_radps, 0.0, 1.0e4)?;
        let odo = v.section("odometer");
        odo.sensor_rate("rate_hz", self.odometer.rate_hz)?;
        odo.in_range("noise_mps", self.odometer.noise_mps, 0.0, 100.0)?;
        // A wheel that reads half or twice the speed is broken, not miscalibrated.
        odo.in_range("scale", self.odometer.scale, 0.5, 2.0)?;
        Ok(())
    }
}
