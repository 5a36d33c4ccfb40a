use super::noise::{normal, normal3, stream, GaussMarkov3, StreamId};
use crate::config::{BaroConfig, GpsConfig, ImuConfig, MagConfig, MotorSpeedConfig, OdometerConfig};
use crate::messages::*;
use crate::models::atmosphere::isa_pressure;
use crate::models::geodesy::LocalFrame;
use crate::models::magnetic::magnetic_field_n;
use crate::models::rotation::dcm_nb;
use nalgebra::{Quaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

/// Sample period of a rate, ns (rounded to the nanosecond).
pub fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round() as u64
}

/// Whether a sensor with this period samples at the truth sample `t_ns`, the one before it at
/// `previous_ns`: at the first truth sample at or after each multiple of the period, stamped
/// with the truth's time, so a period that is a whole number of truth steps samples exactly
/// on its multiples and any other at the truth step that follows each.
pub fn is_due(previous_ns: Option<u64>, t_ns: u64, period_ns: u64) -> bool {
    match previous_ns {
        Some(p) if p < t_ns => t_ns / period_ns > p / period_ns,
        _ => t_ns.is_multiple_of(period_ns),
    }
}

fn vec3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn c_bn(q_nb: [f64; 4]) -> nalgebra::Matrix3<f64> {
    dcm_nb(&Quaternion::new(q_nb[0], q_nb[1], q_nb[2], q_nb[3])).transpose()
}

/// Accelerometer and gyroscope: specific force (ground contact included) and body rate, each
/// with white noise, an initial bias and a Gauss-Markov drift (eq. 4.40–4.41), at their own
/// times of validity: on the period, or jittered about it (`ImuConfig::jitter`). A time
/// between two truth samples reads the truth interpolated linearly between them (the truth's
/// 2 ms step: 1e-4 of the specific force's swing at the flight's 2 Hz motions).
pub struct ImuEmulator {
    pub period_ns: u64,
    cfg: ImuConfig,
    accel_bias0: Vector3<f64>,
    gyro_bias0: Vector3<f64>,
    accel_drift: GaussMarkov3,
    gyro_drift: GaussMarkov3,
    accel_rng: ChaCha8Rng,
    gyro_rng: ChaCha8Rng,
    timing_rng: ChaCha8Rng,
    /// The truth sample before the latest: the interpolation's other end.
    previous: Option<TruthState>,
    /// The next sample's index and its time of validity.
    next_k: u64,
    next_ns: u64,
}

impl ImuEmulator {
    pub fn new(cfg: &ImuConfig, seed: u64) -> Self {
        let mut accel_rng = stream(seed, StreamId::Accelerometer);
        let mut gyro_rng = stream(seed, StreamId::Gyroscope);
        let dt = 1.0 / cfg.rate_hz;
        Self {
            period_ns: period_ns(cfg.rate_hz),
            accel_bias0: normal3(&mut accel_rng, cfg.accel.initial_bias_sigma),
            gyro_bias0: normal3(&mut gyro_rng, cfg.gyro.initial_bias_sigma),
            accel_drift: GaussMarkov3::new(cfg.accel.drift_tau_s, cfg.accel.drift_density, dt),
            gyro_drift: GaussMarkov3::new(cfg.gyro.drift_tau_s, cfg.gyro.drift_density, dt),
            cfg: cfg.clone(),
            accel_rng,
            gyro_rng,
            timing_rng: stream(seed, StreamId::ImuTiming),
            previous: None,
            next_k: 0,
            next_ns: 0,
        }
    }

    /// The next sample valid at or before the truth sample `truth`, if one is; call until
    /// `None`, then `passed`.
    pub fn sample_due(&mut self, truth: &TruthState) -> Option<(Imu, TruthImuError)> {
        if self.next_ns > truth.t_valid_ns {
            return None;
        }
        let t = self.next_ns;
        let (f, w) = match self.previous.filter(|p| p.t_valid_ns < t && t < truth.t_valid_ns) {
            Some(p) => {
                let u = (t - p.t_valid_ns) as f64 / (truth.t_valid_ns - p.t_valid_ns) as f64;
                let lerp = |a: [f64; 3], b: [f64; 3]| vec3(a) + (vec3(b) - vec3(a)) * u;
                (
                    lerp(p.specific_force_b_mps2, truth.specific_force_b_mps2),
                    lerp(p.omega_b_radps, truth.omega_b_radps),
                )
            }
            None => (vec3(truth.specific_force_b_mps2), vec3(truth.omega_b_radps)),
        };
        self.next_k += 1;
        let nominal = self.next_k * self.period_ns;
        self.next_ns = if self.cfg.jitter > 0.0 {
            let u: f64 = rand::Rng::random_range(&mut self.timing_rng, -1.0..=1.0);
            (nominal as f64 + u * self.cfg.jitter * self.period_ns as f64).round() as u64
        } else {
            nominal
        };
        Some(self.sample_at(t, f, w))
    }

    /// The truth sample `truth` has been sampled up to.
    pub fn passed(&mut self, truth: &TruthState) {
        self.previous = Some(*truth);
    }

    /// The measurement and the true bias at `t_ns` of specific force `f` and rate `w`.
    fn sample_at(&mut self, t_ns: u64, f: Vector3<f64>, w: Vector3<f64>) -> (Imu, TruthImuError) {
        let accel_bias = self.accel_bias0 + self.accel_drift.step(&mut self.accel_rng);
        let gyro_bias = self.gyro_bias0 + self.gyro_drift.step(&mut self.gyro_rng);
        let accel = f + accel_bias + normal3(&mut self.accel_rng, self.cfg.accel.noise);
        let gyro = w + gyro_bias + normal3(&mut self.gyro_rng, self.cfg.gyro.noise);
        let imu = Imu {
            t_valid_ns: t_ns,
            accel_b_mps2: accel.into(),
            gyro_b_radps: gyro.into(),
            ..Default::default()
        };
        let error = TruthImuError {
            t_valid_ns: t_ns,
            accel_bias_b_mps2: accel_bias.into(),
            gyro_bias_b_radps: gyro_bias.into(),
            ..Default::default()
        };
        (imu, error)
    }
}

/// ISA pressure of the true height, plus the run's weather offset and white noise (eq. 4.43).
pub struct BaroEmulator {
    pub period_ns: u64,
    noise_pa: f64,
    offset_pa: f64,
    origin_height_m: f64,
    rng: ChaCha8Rng,
}

impl BaroEmulator {
    pub fn new(cfg: &BaroConfig, origin_height_m: f64, seed: u64) -> Self {
        let mut rng = stream(seed, StreamId::Barometer);
        let offset_pa = normal(&mut rng) * cfg.offset_sigma_pa;
        Self {
            period_ns: period_ns(cfg.rate_hz),
            noise_pa: cfg.noise_pa,
            offset_pa,
            origin_height_m,
            rng,
        }
    }

    pub fn sample(&mut self, truth: &TruthState) -> (Baro, TruthBaroError) {
        let height = self.origin_height_m - truth.p_n_m[2];
        let pressure = isa_pressure(height) + self.offset_pa + normal(&mut self.rng) * self.noise_pa;
        let baro = Baro {
            t_valid_ns: truth.t_valid_ns,
            pressure_pa: pressure,
            temperature_k: f64::NAN,
            ..Default::default()
        };
        let error = TruthBaroError {
            t_valid_ns: truth.t_valid_ns,
            offset_pa: self.offset_pa,
            ..Default::default()
        };
        (baro, error)
    }
}

/// Normalised field in the body frame with white noise (eq. 4.33–4.34, 4.42).
pub struct MagEmulator {
    pub period_ns: u64,
    field_n: Vector3<f64>,
    noise: f64,
    rng: ChaCha8Rng,
}

impl MagEmulator {
    pub fn new(cfg: &MagConfig, seed: u64) -> Self {
        Self {
            period_ns: period_ns(cfg.rate_hz),
            field_n: magnetic_field_n(cfg.declination_deg, cfg.inclination_deg),
            noise: cfg.noise,
            rng: stream(seed, StreamId::Magnetometer),
        }
    }

    pub fn sample(&mut self, truth: &TruthState) -> Mag {
        let field = c_bn(truth.q_nb) * self.field_n + normal3(&mut self.rng, self.noise);
        Mag {
            t_valid_ns: truth.t_valid_ns,
            field_b: field.into(),
            unit: MAG_UNIT_NORMALISED,
            ..Default::default()
        }
    }
}

/// WGS84 position and NED velocity with white noise (eq. 4.30–4.32 done exactly, ch. 4.4.2).
pub struct GpsEmulator {
    pub period_ns: u64,
    cfg: GpsConfig,
    frame: LocalFrame,
    rng: ChaCha8Rng,
    /// The truth's recent (t, position, velocity), for a receiver that lags
    /// (`emulated_latency_s`, `emulated_velocity_latency_s`); empty when it does not.
    history: VecDeque<(u64, Vector3<f64>, Vector3<f64>)>,
}

impl GpsEmulator {
    pub fn new(cfg: &GpsConfig, frame: LocalFrame, seed: u64) -> Self {
        Self {
            period_ns: period_ns(cfg.rate_hz),
            cfg: cfg.clone(),
            frame,
            rng: stream(seed, StreamId::Gps),
            history: VecDeque::new(),
        }
    }

    /// A truth sample, due or not: what a lagging receiver reports later.
    pub fn observe(&mut self, truth: &TruthState) {
        let lag_s = self.cfg.emulated_latency_s.max(self.cfg.emulated_velocity_latency_s);
        if lag_s <= 0.0 {
            return;
        }
        self.history
            .push_back((truth.t_valid_ns, vec3(truth.p_n_m), vec3(truth.v_n_mps)));
        // Keep one sample at or before the oldest time a fix can ask for.
        let oldest = truth.t_valid_ns.saturating_sub((lag_s * 1e9).ceil() as u64);
        while self.history.len() > 2 && self.history[1].0 <= oldest {
            self.history.pop_front();
        }
    }

    /// The truth's (position, velocity) `lag_s` before `truth`, linear between the samples
    /// observed; the oldest one before the history reaches back that far.
    fn lagged(&self, truth: &TruthState, lag_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let now = (vec3(truth.p_n_m), vec3(truth.v_n_mps));
        if lag_s <= 0.0 {
            return now;
        }
        let t = truth.t_valid_ns as f64 * 1e-9 - lag_s;
        let at = |i: usize| {
            let (ts, p, v) = self.history[i];
            (ts as f64 * 1e-9, p, v)
        };
        let i = self.history.partition_point(|h| (h.0 as f64 * 1e-9) <= t);
        match i {
            0 => self.history.front().map_or(now, |h| (h.1, h.2)),
            i if i == self.history.len() => self.history.back().map_or(now, |h| (h.1, h.2)),
            i => {
                let ((ta, pa, va), (tb, pb, vb)) = (at(i - 1), at(i));
                let w = (t - ta) / (tb - ta);
                (pa + (pb - pa) * w, va + (vb - va) * w)
            }
        }
    }

    /// The fix published at the truth's time — of the position `emulated_latency_s` and the
    /// velocity `emulated_velocity_latency_s` before it; `None` inside one of the
    /// configuration's outages (the noise stream still advances, so an outage leaves the
    /// other fixes as they were).
    pub fn sample(&mut self, truth: &TruthState) -> Option<Gps> {
        let c = &self.cfg;
        let noise = Vector3::new(
            normal(&mut self.rng) * c.horizontal_sigma_m,
            normal(&mut self.rng) * c.horizontal_sigma_m,
            normal(&mut self.rng) * c.vertical_sigma_m,
        );
        let p = self.lagged(truth, c.emulated_latency_s).0;
        let v = self.lagged(truth, c.emulated_velocity_latency_s).1;
        let geo = self.frame.to_geodetic(&(p + noise));
        let vel = v + normal3(&mut self.rng, c.velocity_sigma_mps);
        let t = truth.t_valid_ns as f64 * 1e-9;
        if c.outages_s.iter().any(|[start, end]| t >= *start && t <= *end) {
            return None;
        }
        Some(Gps {
            t_valid_ns: truth.t_valid_ns,
            lat_deg: geo.lat_rad.to_degrees(),
            lon_deg: geo.lon_rad.to_degrees(),
            height_m: geo.height_m,
            vel_n_mps: vel.into(),
            speed_mps: vel.xy().norm(),
            course_deg: vel.y.atan2(vel.x).to_degrees().rem_euclid(360.0),
            std_horizontal_m: c.horizontal_sigma_m,
            std_vertical_m: c.vertical_sigma_m,
            std_velocity_mps: c.velocity_sigma_mps,
            fix_type: GPS_FIX_3D,
            flags: GPS_FLAG_VELOCITY | GPS_FLAG_SPEED_COURSE | GPS_FLAG_HEIGHT,
            num_satellites: 9,
            ..Default::default()
        })
    }
}

/// Rotor speeds with white noise.
pub struct MotorSpeedEmulator {
    pub period_ns: u64,
    noise: f64,
    rng: ChaCha8Rng,
}

impl MotorSpeedEmulator {
    pub fn new(cfg: &MotorSpeedConfig, seed: u64) -> Self {
        Self {
            period_ns: period_ns(cfg.rate_hz),
            noise: cfg.noise_radps,
            rng: stream(seed, StreamId::MotorSpeed),
        }
    }

    pub fn sample(&mut self, truth: &TruthState) -> MotorSpeed {
        let mut omega = truth.motor_omega_radps;
        for w in omega.iter_mut() {
            *w += normal(&mut self.rng) * self.noise;
        }
        MotorSpeed {
            t_valid_ns: truth.t_valid_ns,
            omega_radps: omega,
            ..Default::default()
        }
    }
}

/// Speed along the car's x axis with a scale factor and white noise (ground vehicle, ch. 4.3).
/// The truth is the device's; `c_cb` turns its velocity into the car's frame.
pub struct OdometerEmulator {
    pub period_ns: u64,
    cfg: OdometerConfig,
    c_cb: nalgebra::Matrix3<f64>,
    rng: ChaCha8Rng,
}

impl OdometerEmulator {
    pub fn new(cfg: &OdometerConfig, c_cb: nalgebra::Matrix3<f64>, seed: u64) -> Self {
        Self {
            period_ns: period_ns(cfg.rate_hz),
            cfg: cfg.clone(),
            c_cb,
            rng: stream(seed, StreamId::Odometer),
        }
    }

    pub fn sample(&mut self, truth: &TruthState) -> Odometer {
        let v_c = self.c_cb * vec3(truth.v_b_mps);
        let speed = self.cfg.scale * v_c.x + normal(&mut self.rng) * self.cfg.noise_mps;
        Odometer {
            t_valid_ns: truth.t_valid_ns,
            speed_mps: speed,
            wheel_speed_mps: [f64::NAN; 4],
            ..Default::default()
        }
    }
}
