//! The ground aiding set (docs/design.md, "Ground vehicle") both filters share on a car: the
//! start from a moving vehicle, GNSS speed and course as a horizontal velocity, the odometer's
//! speed along the car's axis with a scale state, the car's non-holonomic constraint, and the
//! device's mounting in the car as two estimated angles.
//!
//! Frames: b is the device (the IMU, forward-right-down), c the car (x forward along the
//! wheels, y right, z down). The device's attitude relative to the car is a pitch θ_m and a
//! yaw ψ_m (roll is not observable from the car's motion and is left out):
//! v_c = C_cb v_b with C_cb = R_z(ψ_m) R_y(θ_m). On the comma2k19 drive the reference gives
//! θ_m ≈ −3.8°, ψ_m ≈ 0.9°.

use super::aiding::{gps_position_n, initial_baro_offset_at, level};
use super::ekf::{refused, Block, Measurement};
use super::shell::{NavCore, NavState, Outcome, Shell};
use super::state::Tangent;
use super::AidingSet;
use crate::config::SensorsConfig;
use crate::messages::topics::{SensorRank, AID_NONHOLONOMIC};
use crate::messages::{
    Baro, Estimate, Gps, Innovation, Mag, Odometer, GPS_FLAG_SPEED_COURSE, GPS_FLAG_VELOCITY,
    VERDICT_REJECTED_NOT_FINITE,
};
use crate::models::geodesy::LocalFrame;
use crate::models::rotation::log_map;
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

/// Largest yaw σ a car's filters start with, rad (10°): beyond it the first updates of an
/// error-state filter are no longer small angles. A fix's course has σ = σ_v / speed
/// (`course_sigma`), so with a receiver's 0.05–0.15 m/s a course serves from 0.3–0.9 m/s.
pub const MAX_START_HEADING_SIGMA_RAD: f64 = 0.1745;

/// σ of a car's magnetometer heading beyond the sensor's noise, rad (5°): the vehicle's own
/// steel and currents (soft and hard iron, not calibrated here) turn the field it sees by
/// degrees, changing slowly with heading and load.
pub const CAR_MAG_HEADING_SIGMA_RAD: f64 = 0.087;

/// A car's magnetometer heading is fused at most this often: its soft-iron error is a slowly
/// varying bias, which every sample of a 50 Hz stream would repeat as if independent.
pub const CAR_MAG_PERIOD_NS: u64 = 1_000_000_000;

/// Two fixes give a heading from the line between them only this close in time, s: over
/// longer the car may have turned in between.
pub const CHORD_MAX_SPAN_S: f64 = 20.0;

/// σ of the horizontal velocity at a start whose fix has none and no chord gives one: a car
/// at anything up to motorway speed, m/s. The fixes' positions then find it within seconds.
pub const UNKNOWN_START_VELOCITY_SIGMA_MPS: f64 = 30.0;

/// Prior σ of each mounting angle, rad: a device fixed by hand in a car.
pub const MOUNT_SIGMA_RAD: f64 = 0.087;

/// Prior σ of the odometer scale: a tyre's rolling radius is known to a few per cent.
pub const ODOMETER_SCALE_SIGMA: f64 = 0.02;

/// σ of the car's lateral and vertical velocity, m/s: the constraint "the wheels do not slip
/// sideways or leave the road" is violated by tyre slip and suspension travel of this size.
pub const NONHOLONOMIC_SIGMA_MPS: f64 = 0.1;

/// The constraint is fused at most this often. Its violations (slip in a turn, a bump) last
/// seconds; at the odometer's 100 Hz each sample would be taken for independent evidence.
pub const NONHOLONOMIC_PERIOD_NS: u64 = 100_000_000;

/// C_cb = R_z(ψ) R_y(θ) and its derivatives in θ and ψ.
pub fn car_from_device(pitch: f64, yaw: f64) -> (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let drz = Matrix3::new(-sy, -cy, 0.0, cy, -sy, 0.0, 0.0, 0.0, 0.0);
    let dry = Matrix3::new(-sp, 0.0, cp, 0.0, 0.0, 0.0, -cp, 0.0, -sp);
    (rz * ry, rz * dry, drz * ry)
}

/// Where a filter keeps what the car aids observe.
#[derive(Debug, Clone, Copy)]
pub struct CarBlocks {
    /// NED velocity.
    pub velocity: Block,
    /// Body-side attitude error of the device.
    pub attitude: Block,
    pub odometer_scale: Block,
    /// [pitch, yaw] of the device relative to the car.
    pub mount: Block,
    /// The GNSS receiver's latencies, [position, velocity] (`GnssLatency`).
    pub latency: Block,
}

impl CarBlocks {
    /// The blocks of a state whose `CarParams` field is `params`.
    pub const fn at(velocity: Block, attitude: Block, params: Block) -> Self {
        Self {
            velocity,
            attitude,
            odometer_scale: Block::new("odometer_scale", params.start + ODOMETER_SCALE_ROWS.start, 1),
            mount: Block::new("mount", params.start + MOUNT_ROWS.start, 2),
            latency: Block::new("gnss_latency", params.start + LATENCY_ROWS.start, 2),
        }
    }
}

/// The part of a filter's state the car aids read.
#[derive(Debug, Clone, Copy)]
pub struct CarState {
    pub v_n: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    pub odometer_scale: f64,
    pub mount: [f64; 2],
}

/// The car-frame velocity v_c = C_cb C_bn v_n and its 3×n Jacobian in the error state.
/// With q = q̂ ⊗ Exp(δθ), C_bn v_n ≈ v̂_b + [v̂_b]× δθ.
pub fn car_velocity<const N: usize>(b: &CarBlocks, x: &CarState) -> (Vector3<f64>, SMatrix<f64, 3, N>) {
    let c_bn = x.q_nb.to_rotation_matrix().into_inner().transpose();
    let v_b = c_bn * x.v_n;
    let (c_cb, d_pitch, d_yaw) = car_from_device(x.mount[0], x.mount[1]);
    let mut j = SMatrix::<f64, 3, N>::zeros();
    j.fixed_view_mut::<3, 3>(0, b.velocity.start).copy_from(&(c_cb * c_bn));
    j.fixed_view_mut::<3, 3>(0, b.attitude.start)
        .copy_from(&(c_cb * super::aiding::skew(&v_b)));
    j.set_column(b.mount.start, &(d_pitch * v_b));
    j.set_column(b.mount.start + 1, &(d_yaw * v_b));
    (c_cb * v_b, j)
}

/// The odometer: z = k · v_c,x, k the scale the filter estimates.
pub fn odometer_measurement<const N: usize>(
    b: &CarBlocks,
    x: &CarState,
    odo: &Odometer,
    cfg: &SensorsConfig,
) -> Measurement<N> {
    let (v_c, j) = car_velocity::<N>(b, x);
    let mut m: Measurement<N> = Measurement::new(
        SensorRank::Odometer as u32,
        odo.seq,
        odo.t_valid_ns,
        &[odo.speed_mps],
        &[x.odometer_scale * v_c.x],
        cfg.odometer.noise_mps.powi(2),
    );
    m.h.set_row(0, &(j.row(0) * x.odometer_scale));
    m.h[(0, b.odometer_scale.start)] = v_c.x;
    m
}

/// The car neither slides sideways nor leaves the road: v_c,y = v_c,z = 0.
pub fn nonholonomic_measurement<const N: usize>(
    b: &CarBlocks,
    x: &CarState,
    t_valid_ns: u64,
    seq: u64,
) -> Measurement<N> {
    let (v_c, j) = car_velocity::<N>(b, x);
    let mut m: Measurement<N> = Measurement::new(
        AID_NONHOLONOMIC,
        seq,
        t_valid_ns,
        &[0.0, 0.0],
        &[v_c.y, v_c.z],
        NONHOLONOMIC_SIGMA_MPS.powi(2),
    );
    m.h.fixed_rows_mut::<2>(0).copy_from(&j.fixed_rows::<2>(1));
    m
}

/// A fix's horizontal velocity: its NED vector where it has one, else speed and course;
/// `None` without either. At any speed: a slow fix's course is noise, but as a vector its error
/// is at most twice its small speed, inside the velocity's σ at a standstill; only the start
/// needs the course itself (`course_sigma`).
pub fn gnss_horizontal_velocity(gps: &Gps) -> Option<[f64; 2]> {
    if gps.flags & GPS_FLAG_VELOCITY != 0 && gps.vel_n_mps[..2].iter().all(|v| v.is_finite()) {
        return Some([gps.vel_n_mps[0], gps.vel_n_mps[1]]);
    }
    if gps.flags & GPS_FLAG_SPEED_COURSE == 0 || !gps.speed_mps.is_finite() || !gps.course_deg.is_finite() {
        return None;
    }
    let (s, c) = gps.course_deg.to_radians().sin_cos();
    Some([gps.speed_mps * c, gps.speed_mps * s])
}

/// The σ of a course from a horizontal velocity `v` of σ `sigma_v` per axis, rad: the
/// cross-track σ over the speed (∞ at a standstill).
pub fn course_sigma(v: [f64; 2], sigma_v: f64) -> f64 {
    sigma_v / v[0].hypot(v[1])
}

/// How long a fix stamped on arrival lags what it reports, s: its position by one time, its
/// speed and course by another — a receiver's Doppler velocity is filtered apart from its
/// position. On the comma2k19 drive the two are 0.11 s and 0.16 s against the CAN speed
/// (`recording::latency`), the IMU and CAN themselves leading the reference by 0.035 s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GnssLag {
    pub position_s: f64,
    pub velocity_s: f64,
}

impl GnssLag {
    /// The configuration's prior means (`gps.latency_s`, `gps.velocity_latency_s`).
    pub fn prior(cfg: &SensorsConfig) -> Self {
        Self {
            position_s: cfg.gps.latency_s,
            velocity_s: cfg.gps.velocity_latency_s,
        }
    }
}

/// [τ_p, τ_v] as two error rows.
impl Tangent for GnssLag {
    const DIM: usize = 2;
    fn retract(&self, d: &[f64]) -> Self {
        let [position_s, velocity_s] = [self.position_s, self.velocity_s].retract(d);
        Self { position_s, velocity_s }
    }
    fn local(&self, y: &Self, out: &mut [f64]) {
        [self.position_s, self.velocity_s].local(&[y.position_s, y.velocity_s], out);
    }
}

crate::error_state! {
    /// What a car's aids estimate beside the navigation state: the odometer's scale, the
    /// device's mounting in the car ([pitch, yaw], `car_from_device`) and the receiver's
    /// latencies. Each filter of a car carries it as one field.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct CarParams {
        odometer_scale: f64 => ODOMETER_SCALE_ROWS,
        mount: [f64; 2] => MOUNT_ROWS,
        gnss_lag: GnssLag => LATENCY_ROWS,
    }
}

impl CarParams {
    /// The start's: scale 1, the mounting at its prior (zero), the latencies at their
    /// configured prior means.
    pub fn prior(cfg: &SensorsConfig) -> Self {
        Self {
            gnss_lag: GnssLag::prior(cfg),
            ..Self::default()
        }
    }
}

/// Scale 1, no mounting angles, no latencies: what a flight (no car aids) holds.
impl Default for CarParams {
    fn default() -> Self {
        Self {
            odometer_scale: 1.0,
            mount: [0.0, 0.0],
            gnss_lag: GnssLag::default(),
        }
    }
}

/// What the car aids read of a filter's state beyond any navigation state's.
pub trait CarNavState: NavState {
    const CAR: CarBlocks;
    const GNSS: GnssLatency;
    fn car(&self) -> CarState;
    fn params(&self) -> &CarParams;
}

/// A car's fix position at state `x`, against p − τ_p v (`GnssLatency`).
pub fn gnss_position_with_latency<S: CarNavState, const N: usize>(
    x: &S,
    ctx: &super::FilterContext,
    gps: &Gps,
) -> Measurement<N> {
    let lag = x.params().gnss_lag.position_s;
    S::GNSS.position_measurement(&ctx.frame, (&x.p_n(), &x.v_n(), lag), gps, &ctx.sensors)
}

/// A car's fix velocity at state `x` with acceleration `a_n`, against v − τ_v a_n; `None`
/// below the course speed (`gnss_horizontal_velocity`).
pub fn gnss_velocity_with_latency<S: CarNavState, const N: usize>(
    x: &S,
    a_n: &Vector3<f64>,
    ctx: &super::FilterContext,
    gps: &Gps,
) -> Option<Measurement<N>> {
    let lag = x.params().gnss_lag.velocity_s;
    S::GNSS.velocity_measurement(&x.v_n(), a_n, lag, gps, &ctx.sensors)
}

/// The car's parameters in an estimate's parameter slots 1–5 (slot 0 is the barometer's):
/// their ids always, their values and variances once the filter has a state.
pub fn publish_car_params<const N: usize>(
    e: &mut Estimate,
    ekf: &super::ekf::Ekf<N>,
    b: &CarBlocks,
    params: Option<&CarParams>,
) {
    use crate::messages::param;
    let rows = [
        (param::ODOMETER_SCALE, b.odometer_scale.start),
        (param::MOUNT_PITCH, b.mount.start),
        (param::MOUNT_YAW, b.mount.start + 1),
        (param::GNSS_LATENCY, b.latency.start),
        (param::GNSS_VELOCITY_LATENCY, b.latency.start + 1),
    ];
    for (slot, (id, row)) in rows.into_iter().enumerate() {
        e.param_id[slot + 1] = id;
        if let Some(p) = params {
            let values = [
                p.odometer_scale,
                p.mount[0],
                p.mount[1],
                p.gnss_lag.position_s,
                p.gnss_lag.velocity_s,
            ];
            e.param_value[slot + 1] = values[slot];
            e.param_var[slot + 1] = ekf.var(row);
        }
    }
}

/// P0 of the receiver's two latencies, [position, velocity], from the configuration's prior σ
/// (`gps.latency_sigma_s`, `gps.velocity_latency_sigma_s`). A σ of 0 pins a latency at its
/// prior mean: its variance is then 1e-12 s², since the covariance must stay positive definite.
pub fn initial_latency_variance(cfg: &SensorsConfig) -> [f64; 2] {
    [cfg.gps.latency_sigma_s, cfg.gps.velocity_latency_sigma_s].map(|s| s.powi(2).max(1e-12))
}

/// The GNSS fix's latencies as the ground filters carry them: a fix stamped on arrival at t
/// reports the antenna's position at t − τ_p and its velocity at t − τ_v, so position
/// predicts p − τ_p v and velocity v − τ_v a_n. Both are random constants, observable because
/// the lags grow with speed and acceleration (8–20 m/s on the drive), which a constant lever
/// arm does not.
#[derive(Debug, Clone, Copy)]
pub struct GnssLatency {
    pub position: Block,
    pub velocity: Block,
    /// The two-row latency block [τ_p, τ_v], s.
    pub latency: Block,
}

impl GnssLatency {
    /// The fix's position (3-D) against p − τ v.
    pub fn position_measurement<const N: usize>(
        &self,
        frame: &LocalFrame,
        (p_n, v_n, tau_p_s): (&Vector3<f64>, &Vector3<f64>, f64),
        gps: &Gps,
        cfg: &SensorsConfig,
    ) -> Measurement<N> {
        let (z, sigma) = gps_position_n(frame, gps, cfg);
        let predicted = p_n - v_n * tau_p_s;
        let mut m = Measurement::new(
            SensorRank::Gps as u32,
            gps.seq,
            gps.t_valid_ns,
            z.as_slice(),
            predicted.as_slice(),
            0.0,
        )
        .observes(self.position);
        for i in 0..3 {
            m.h[(i, self.velocity.start + i)] = -tau_p_s;
            m.h[(i, self.latency.start)] = -v_n[i];
            m.r[i] = sigma[i] * sigma[i];
        }
        m
    }

    /// GNSS speed and course (or its NED velocity) against v − τ_v a_n, horizontally; `a_n`
    /// the filter's acceleration, taken as known (its error times τ_v is millimetres per second).
    pub fn velocity_measurement<const N: usize>(
        &self,
        v_n: &Vector3<f64>,
        a_n: &Vector3<f64>,
        tau_v_s: f64,
        gps: &Gps,
        cfg: &SensorsConfig,
    ) -> Option<Measurement<N>> {
        let z = gnss_horizontal_velocity(gps)?;
        let sigma = super::aiding::gps_velocity_sigma(gps, cfg);
        let predicted = v_n - a_n * tau_v_s;
        let mut m = Measurement::new(
            SensorRank::Gps as u32,
            gps.seq,
            gps.t_valid_ns,
            &z,
            &predicted.as_slice()[..2],
            sigma * sigma,
        )
        .observes(self.velocity);
        for i in 0..2 {
            m.h[(i, self.latency.start + 1)] = -a_n[i];
        }
        Some(m)
    }
}

/// How a filter starts on a car, moving or not ("start from the data, not from rest",
/// docs/design.md, "Ground vehicle"): position from the fix moved on by the prior latency
/// (p = fix + τ_p v, so that the first fixes do not drag the latency towards 0), velocity
/// from its speed and course (or a chord, or unknown), roll and pitch from the mean specific
/// force since the start, the device's yaw from the best heading source
/// (`CarAiding::start`) with the mounting at its prior (so the two start fully
/// anti-correlated), the scale at 1.
pub struct MovingStart {
    pub p_n: Vector3<f64>,
    pub v_n: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    /// Position σ per axis, m.
    pub position_sigma: Vector3<f64>,
    /// Horizontal velocity σ, m/s.
    pub velocity_sigma: f64,
    /// ∂δθ/∂f̄: how the levelled attitude's body-side error moves with the mean specific
    /// force it was levelled from. The truth is what f̄ − b_a − d − n̄ would give, so
    /// δθ₀ ≈ −L (b_a + d + n̄): tilt starts correlated with the accelerometer bias, as the
    /// quadrotor's levelling does (`aiding::initial_attitude_with_covariance`).
    pub levelling: Matrix3<f64>,
    /// The mean specific force levelled from, m/s².
    pub mean_accel_b: Vector3<f64>,
    /// Variance of the mean specific force's noise n̄, (m/s²)².
    pub mean_noise_var: f64,
    /// Yaw σ without the mounting's share, rad.
    pub course_sigma: f64,
    /// The barometer's offset its first sample implies at the fix's height (0 without a
    /// barometer), Pa, and its variance.
    pub baro_offset_pa: f64,
    pub baro_offset_var: f64,
}

/// Acceleration a car may have at the start that levelling takes for tilt, m/s².
pub const START_DYNAMICS_MPS2: f64 = 1.0;

/// σ of the vertical velocity at the start, m/s: a car on a road.
pub const START_VERTICAL_VELOCITY_SIGMA_MPS: f64 = 0.3;

/// What the ground aids keep between samples: the specific force gathered before the start,
/// to level with, when the car's constraint was last fused, and the acceleration since the
/// last fix.
#[derive(Debug, Clone, Default)]
pub struct CarAiding {
    accel_sum: Vector3<f64>,
    accel_count: u32,
    last_constraint_ns: Option<u64>,
    accel_n_since_fix: (Vector3<f64>, u32),
    watch: StartWatch,
    last_mag_ns: Option<u64>,
}

/// Where a car's start heading came from (README, "Starting on any drive").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeadingSource {
    /// The fix's own course (its velocity's direction).
    Course,
    /// The tilt-compensated magnetometer, less the declination.
    Magnetometer,
    /// The line from an earlier fix to this one.
    Chord,
}

/// A start's yaw, its σ (rad) and where it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartHeading {
    pub yaw: f64,
    pub sigma: f64,
    pub source: HeadingSource,
}

/// A start's heading with the horizontal velocity and its σ that come with it, if any.
type Candidate = (StartHeading, Option<([f64; 2], f64)>);

/// A fix's position as the chord start keeps it.
#[derive(Debug, Clone, Copy)]
struct Anchor {
    t_ns: u64,
    p: Vector3<f64>,
    sigma_h: f64,
}

/// What the fixes before the start offered as a heading, kept so that a filter that has not
/// started can say why (`CarAiding::waiting`).
#[derive(Debug, Clone, Default)]
struct StartWatch {
    /// Fixes with a position, and of those, fixes with a horizontal velocity.
    fixes: u64,
    with_velocity: u64,
    /// The smallest course σ among them, rad.
    best_course_sigma: Option<f64>,
    /// The fix the chord is measured from: the first, renewed once `CHORD_MAX_SPAN_S` old.
    anchor: Option<Anchor>,
    /// The longest chord seen within `CHORD_MAX_SPAN_S`, m, and the σ of its ends.
    longest_chord: Option<(f64, f64)>,
    /// The latest finite magnetometer sample, and the σ of the last heading it gave, rad.
    mag: Option<Mag>,
    mag_sigma: Option<f64>,
}

impl CarAiding {
    /// An accelerometer sample taken before the start.
    pub fn level_with(&mut self, accel_b: &[f64; 3]) {
        self.accel_sum += Vector3::from(*accel_b);
        self.accel_count += 1;
    }

    /// A magnetometer sample before the start: the latest finite one may give its heading.
    pub fn saw_mag(&mut self, mag: &Mag) {
        if mag.field_b.iter().all(|v| v.is_finite()) && mag.field_b.iter().any(|v| *v != 0.0) {
            self.watch.mag = Some(*mag);
        }
    }

    /// The start at this fix (`MovingStart::from_fix`) with the best heading of its course,
    /// the magnetometer and the chord from an earlier fix, if one is within
    /// `MAX_START_HEADING_SIGMA_RAD`; `None` before any accelerometer sample or without a
    /// position. The velocity is the fix's where it has one, else the chord's, else unknown.
    pub fn start(
        &mut self,
        frame: &LocalFrame,
        gps: &Gps,
        first_baro: Option<&Baro>,
        cfg: &SensorsConfig,
    ) -> Option<MovingStart> {
        if self.accel_count == 0 {
            return None;
        }
        let (p, sigma) = gps_position_n(frame, gps, cfg);
        // A fix without a position (NaN latitude, say) is no start; the next one may be.
        if !p.iter().all(|c| c.is_finite()) {
            return None;
        }
        let mean = self.accel_sum / self.accel_count as f64;
        let w = &mut self.watch;
        w.fixes += 1;
        let sv = super::aiding::gps_velocity_sigma(gps, cfg);
        let mut candidates: Vec<Candidate> = Vec::with_capacity(3);
        let fix_velocity = gnss_horizontal_velocity(gps);
        if let Some(v) = fix_velocity {
            w.with_velocity += 1;
            let sigma = course_sigma(v, sv);
            w.best_course_sigma = Some(w.best_course_sigma.map_or(sigma, |b| b.min(sigma)));
            let heading = StartHeading {
                yaw: v[1].atan2(v[0]),
                sigma,
                source: HeadingSource::Course,
            };
            candidates.push((heading, Some((v, sv))));
        }
        if let Some(mag) = &w.mag {
            let (roll, pitch) = level(&mean);
            let field = super::aiding::field_n(cfg);
            let yaw = super::aiding::mag_heading(&Vector3::from(mag.field_b), roll, pitch, field.y.atan2(field.x));
            // Through the field's dip the levelling's tilt error leaks into the heading,
            // tan(I) times over (2.1 at 65°): with an uncalibrated accelerometer this, not
            // the soft iron, is what usually keeps the magnetometer from giving a start.
            let noise = cfg.mag.noise / field.xy().norm();
            let tilt_var =
                (cfg.imu.accel.initial_bias_sigma.powi(2) + START_DYNAMICS_MPS2.powi(2)) / mean.norm_squared();
            let leak = field.z / field.xy().norm();
            let heading = StartHeading {
                yaw,
                sigma: (noise.powi(2) + CAR_MAG_HEADING_SIGMA_RAD.powi(2) + leak * leak * tilt_var).sqrt(),
                source: HeadingSource::Magnetometer,
            };
            w.mag_sigma = Some(heading.sigma);
            candidates.push((heading, None));
        }
        let here = Anchor {
            t_ns: gps.t_valid_ns,
            p,
            sigma_h: sigma.x,
        };
        match w.anchor {
            Some(a) if gps.t_valid_ns.saturating_sub(a.t_ns) as f64 * 1e-9 <= CHORD_MAX_SPAN_S => {
                let d = (p - a.p).xy();
                let (length, ends) = (d.norm(), a.sigma_h.hypot(sigma.x));
                if w.longest_chord.is_none_or(|(l, _)| length > l) {
                    w.longest_chord = Some((length, ends));
                }
                let dt = gps.t_valid_ns.saturating_sub(a.t_ns) as f64 * 1e-9;
                if length > 0.0 && dt > 0.0 {
                    let heading = StartHeading {
                        yaw: d.y.atan2(d.x),
                        sigma: ends / length,
                        source: HeadingSource::Chord,
                    };
                    // The chord's mean velocity, with the speed's change over it unknown to
                    // a tenth of the speed.
                    let v = [d.x / dt, d.y / dt];
                    let sigma_v = (ends / dt).hypot(0.1 * length / dt);
                    candidates.push((heading, Some((v, sigma_v))));
                }
            }
            _ => w.anchor = Some(here),
        }
        let best = candidates
            .iter()
            .filter(|(h, _)| h.sigma <= MAX_START_HEADING_SIGMA_RAD)
            .min_by(|a, b| a.0.sigma.total_cmp(&b.0.sigma))?;
        let heading = best.0;
        let velocity = fix_velocity
            .map(|v| (v, sv))
            .or(best.1)
            .or_else(|| candidates.iter().find_map(|(_, v)| *v))
            .unwrap_or(([0.0, 0.0], UNKNOWN_START_VELOCITY_SIGMA_MPS));
        Some(MovingStart::from_fix(
            (p, sigma),
            heading,
            velocity,
            (&mean, self.accel_count),
            first_baro.map(|b| (b, frame)),
            cfg,
        ))
    }

    /// Why the filter has not started yet, in one line.
    pub fn waiting(&self) -> String {
        if self.accel_count == 0 {
            return "no IMU sample yet".to_string();
        }
        let w = &self.watch;
        if w.fixes == 0 {
            return "no GNSS fix with a position yet".to_string();
        }
        let max_deg = MAX_START_HEADING_SIGMA_RAD.to_degrees();
        let best = w.best_course_sigma.unwrap_or(f64::INFINITY);
        let usable = if w.with_velocity == 0 {
            "none had a velocity".to_string()
        } else if best.is_infinite() {
            format!("{} had a velocity, all of it zero (standing)", w.with_velocity)
        } else {
            format!(
                "{} had a velocity, the best course to {:.0}° (a start needs {max_deg:.0}°)",
                w.with_velocity,
                best.to_degrees()
            )
        };
        let mag = match w.mag_sigma {
            Some(sigma) => format!("the magnetometer's heading to {:.0}° is too coarse", sigma.to_degrees()),
            None => "no magnetometer".to_string(),
        };
        let chord = match w.longest_chord {
            Some((length, ends)) => format!(
                "fixes at most {length:.1} m apart within {CHORD_MAX_SPAN_S:.0} s (a heading to {max_deg:.0}° needs {:.1} m)",
                ends / MAX_START_HEADING_SIGMA_RAD
            ),
            None => format!("no two fixes within {CHORD_MAX_SPAN_S:.0} s"),
        };
        format!("no heading source yet: of {} fixes {usable}; {mag}; {chord}", w.fixes)
    }

    /// The odometer's speed as a measurement (`None` on the set without it), or the record
    /// refusing a sample that is not finite.
    pub fn odometer<const N: usize>(
        &self,
        b: &CarBlocks,
        x: &CarState,
        odo: &Odometer,
        aiding: AidingSet,
        cfg: &SensorsConfig,
    ) -> Result<Option<Measurement<N>>, Innovation> {
        if !odo.speed_mps.is_finite() {
            return Err(refused(
                SensorRank::Odometer as u32,
                odo.t_valid_ns,
                odo.seq,
                VERDICT_REJECTED_NOT_FINITE,
            ));
        }
        Ok((aiding != AidingSet::GroundNoOdometer).then(|| odometer_measurement(b, x, odo, cfg)))
    }

    /// An IMU sample of a strapdown filter: levelled with before the start (`nav` `None`),
    /// its navigation-frame acceleration kept for `acceleration_since_fix` after.
    pub fn inertial(&mut self, nav: Option<&NavCore>, imu: &crate::messages::Imu, gravity: f64) {
        let Some(x) = nav else {
            return self.level_with(&imu.accel_b_mps2);
        };
        let f_b = Vector3::from(imu.accel_b_mps2) - x.ba;
        self.accel_n_since_fix.0 += x.q * f_b + Vector3::new(0.0, 0.0, gravity);
        self.accel_n_since_fix.1 += 1;
    }

    /// The mean of the accelerations since the last call (a fix's period), `None` without any.
    /// The velocity latency's H column is −a_n: one IMU sample's road vibration (1 m/s² on the
    /// comma2k19 drive) in it would bias τ_v towards 0 as noise in a regressor does (the INS
    /// found 0.11 s against the 0.16 s the CAN speed times); the mean over a fix's ten samples does not.
    pub fn acceleration_since_fix(&mut self) -> Option<Vector3<f64>> {
        let (sum, count) = std::mem::take(&mut self.accel_n_since_fix);
        (count > 0).then(|| sum / count as f64)
    }

    /// A fix of the moving car: its position against p − τ_p v, then its horizontal velocity
    /// against v − τ_v a_n, `acceleration` giving a_n (`GnssLatency`).
    pub fn fuse_gnss<S: CarNavState, const N: usize>(
        &mut self,
        sh: &mut Shell<S, N>,
        gps: &Gps,
        out: &mut Vec<Innovation>,
        acceleration: impl FnOnce(Option<&S>, &mut Self) -> Option<Vector3<f64>>,
    ) -> Outcome {
        if sh.x.is_none() {
            return Outcome::default();
        }
        // Before the fix's height moves the vertical bias (at the fixes' pace, as they fall due).
        vertical_bias_floor(sh);
        let Some(x) = sh.x.as_ref() else {
            return Outcome::default();
        };
        let m = gnss_position_with_latency(x, &sh.ctx, gps);
        let mut outcome = sh.apply(m, out);
        let a_n = acceleration(sh.x.as_ref(), self);
        let (Some(x), Some(a_n)) = (sh.x.as_ref(), a_n) else {
            return outcome;
        };
        if let Some(m) = gnss_velocity_with_latency(x, &a_n, &sh.ctx, gps) {
            outcome |= sh.apply(m, out);
        }
        if sh.ctx.aiding == AidingSet::GroundNoOdometer {
            outcome |= self.fuse_constraint(sh, gps.seq, out);
        }
        outcome
    }

    /// The odometer as a velocity aid along the car's axis (with its scale), then the car's
    /// constraint when it is due (paced by the odometer).
    pub fn fuse_odometer<S: CarNavState, const N: usize>(
        &mut self,
        sh: &mut Shell<S, N>,
        odo: &Odometer,
        out: &mut Vec<Innovation>,
    ) -> Outcome {
        let Some(x) = sh.x.as_ref() else {
            return Outcome::default();
        };
        let mut outcome = match self.odometer(&S::CAR, &x.car(), odo, sh.ctx.aiding, &sh.ctx.sensors) {
            Err(record) => {
                sh.ledger.refuse(record, out);
                return Outcome::default();
            }
            Ok(Some(m)) => sh.apply(m, out),
            Ok(None) => Outcome::default(),
        };
        outcome |= self.fuse_constraint(sh, odo.seq, out);
        outcome
    }

    /// The car's constraint when it is due, paced by the fixes where no odometer is fused
    /// (`ground-no-odometer`): a rover without wheel speed still rolls along its axis.
    fn fuse_constraint<S: CarNavState, const N: usize>(
        &mut self,
        sh: &mut Shell<S, N>,
        seq: u64,
        out: &mut Vec<Innovation>,
    ) -> Outcome {
        if !self.constraint_due(sh.t_ns) {
            return Outcome::default();
        }
        let Some(x) = sh.x.as_ref() else {
            return Outcome::default();
        };
        let m = nonholonomic_measurement(&S::CAR, &x.car(), sh.t_ns, seq);
        sh.apply(m, out)
    }

    /// A car's magnetometer: before the start a heading source (`saw_mag`); after it, on
    /// `ground-no-odometer` only, the tilt-compensated heading with the soft iron's σ
    /// (`CAR_MAG_HEADING_SIGMA_RAD`) at most every `CAR_MAG_PERIOD_NS`. With an odometer the
    /// set keeps its measured figures without it.
    pub fn fuse_mag<S: CarNavState, const N: usize>(
        &mut self,
        sh: &mut Shell<S, N>,
        mag: &Mag,
        out: &mut Vec<Innovation>,
    ) -> Outcome {
        let Some(x) = sh.x.as_ref() else {
            self.saw_mag(mag);
            return Outcome::default();
        };
        if sh.ctx.aiding != AidingSet::GroundNoOdometer
            || self.last_mag_ns.is_some_and(|t| sh.t_ns < t + CAR_MAG_PERIOD_NS)
        {
            return Outcome::default();
        }
        if !mag.field_b.iter().all(|v| v.is_finite()) {
            sh.refuse_not_finite(SensorRank::Mag, mag.t_valid_ns, mag.seq, out);
            return Outcome::default();
        }
        let q = x.q_nb();
        let c = q.to_rotation_matrix().into_inner();
        let p_att_n = c * sh.ekf.block3(S::ATTITUDE, S::ATTITUDE) * c.transpose();
        let Some(mut m) = super::aiding::mag_heading_measurement::<N>(S::ATTITUDE, &q, &p_att_n, mag, &sh.ctx.sensors)
        else {
            return Outcome::default();
        };
        m.r[0] += CAR_MAG_HEADING_SIGMA_RAD.powi(2);
        self.last_mag_ns = Some(sh.t_ns);
        sh.apply(m, out)
    }

    /// Whether the constraint is due at `t_ns` (at most every `NONHOLONOMIC_PERIOD_NS`); a
    /// `true` counts as its fusion.
    pub fn constraint_due(&mut self, t_ns: u64) -> bool {
        if self
            .last_constraint_ns
            .is_some_and(|t| t_ns < t + NONHOLONOMIC_PERIOD_NS)
        {
            return false;
        }
        self.last_constraint_ns = Some(t_ns);
        true
    }
}

/// Keeps the accelerometer bias along the vertical at least as uncertain as what levelling
/// leaves in it, the second-order |e_h|²/2g of the horizontal bias error e_h (across the
/// vertical). Levelling takes a horizontal bias for tilt but cannot take the magnitude it adds
/// to the specific force, √(g² + |e_h|²) ≈ g + |e_h|²/2g, which the first-order model can
/// only give to the vertical bias; the height aids then learn it within seconds and the bias
/// is held to millimetres per second² while it is off by 0.1–0.4 m/s² (1 m/s² of horizontal
/// bias σ). When the turns separate tilt from horizontal bias, that stale vertical bias went
/// into roll through the turn's lateral specific force (measured on `ground-drive-v1`, seeds
/// 1–12, 15–30 s: roll error² / σ² 18, vertical bias 46). The floor is the mean square of
/// |e_h|²/2g for e_h ~ N(0, P_h): tr(P_h²)/2g² + (tr P_h / 2g)², added along the vertical only.
pub fn vertical_bias_floor<S: CarNavState, const N: usize>(sh: &mut Shell<S, N>) {
    let Some(x) = sh.x.as_ref() else { return };
    let g = sh.ctx.gravity;
    // The vertical (down) in body axes; the bias across it is what levelling took for tilt.
    let down = x.q_nb().inverse() * Vector3::z();
    let b = S::ACCEL_BIAS;
    let p_b = sh.ekf.block3(b, b);
    let across = Matrix3::identity() - down * down.transpose();
    let p_h = across * p_b * across;
    let floor = (p_h * p_h).trace() / (2.0 * g * g) + (p_h.trace() / (2.0 * g)).powi(2);
    let along = down.dot(&(p_b * down));
    if floor > along {
        // A positive semi-definite addition to a principal block keeps P positive definite.
        let add = down * down.transpose() * (floor - along);
        let mut block = sh.ekf.p_mut().fixed_view_mut::<3, 3>(b.start, b.start);
        block += add;
    }
}

impl MovingStart {
    /// The start at a fix's position `(p, σ)` (NED, m) with `heading` and the horizontal
    /// velocity `(v, σ_v)`, levelled from the mean specific force of `accel_samples`, the
    /// barometer's offset from its first sample at the fix's height.
    pub fn from_fix(
        (p, sigma): (Vector3<f64>, Vector3<f64>),
        heading: StartHeading,
        (v, sv): ([f64; 2], f64),
        (mean_accel_b, accel_samples): (&Vector3<f64>, u32),
        first_baro: Option<(&Baro, &LocalFrame)>,
        cfg: &SensorsConfig,
    ) -> Self {
        let levelled = |f: &Vector3<f64>| {
            let (roll, pitch) = level(f);
            UnitQuaternion::from_euler_angles(roll, pitch, heading.yaw)
        };
        let q0 = levelled(mean_accel_b);
        let eps = 1e-6;
        let mut levelling = Matrix3::zeros();
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = eps;
            let plus = log_map(&(q0.inverse() * levelled(&(mean_accel_b + d))));
            let minus = log_map(&(q0.inverse() * levelled(&(mean_accel_b - d))));
            levelling.set_column(k, &((plus - minus) / (2.0 * eps)));
        }
        let (baro_offset_pa, baro_offset_var) = match first_baro {
            Some((b, frame)) => initial_baro_offset_at(b, frame.origin.height_m - p.z, sigma.z, cfg),
            None => (0.0, 1.0),
        };
        Self {
            baro_offset_pa,
            baro_offset_var,
            p_n: p + Vector3::new(v[0], v[1], 0.0) * cfg.gps.latency_s,
            v_n: Vector3::new(v[0], v[1], 0.0),
            q_nb: q0,
            position_sigma: sigma,
            velocity_sigma: sv,
            levelling,
            mean_accel_b: *mean_accel_b,
            mean_noise_var: cfg.imu.accel.noise.powi(2) / accel_samples.max(1) as f64,
            course_sigma: heading.sigma,
        }
    }

    /// The navigation state it starts at, the biases zero.
    pub fn nav_core(&self) -> NavCore {
        NavCore {
            p: self.p_n,
            v: self.v_n,
            q: self.q_nb,
            ba: Vector3::zeros(),
            bw: Vector3::zeros(),
        }
    }

    /// Writes P0 of position, velocity, attitude (with its correlation to the accelerometer
    /// bias), the biases, odometer scale, mounting and latency; the attitude's yaw and the
    /// mounting's yaw share the mounting's prior with opposite signs.
    pub fn initial_covariance<const N: usize>(
        &self,
        p0: &mut SMatrix<f64, N, N>,
        position: Block,
        (accel_bias, gyro_bias): (Block, Block),
        b: &CarBlocks,
        cfg: &SensorsConfig,
    ) {
        for i in 0..3 {
            p0[(accel_bias.start + i, accel_bias.start + i)] = cfg.imu.accel.initial_bias_sigma.powi(2);
            p0[(gyro_bias.start + i, gyro_bias.start + i)] = cfg.imu.gyro.initial_bias_sigma.powi(2);
        }
        let latency_var = initial_latency_variance(cfg);
        for (i, var) in latency_var.iter().enumerate() {
            p0[(b.latency.start + i, b.latency.start + i)] = *var;
        }
        // p = fix + τ_p v: the start's position carries the latency's error times the speed.
        for i in 0..3 {
            let v_i = self.v_n[i];
            p0[(position.start + i, position.start + i)] = self.position_sigma[i].powi(2) + v_i * v_i * latency_var[0];
            p0[(position.start + i, b.latency.start)] = v_i * latency_var[0];
            p0[(b.latency.start, position.start + i)] = v_i * latency_var[0];
        }
        for i in 0..2 {
            p0[(b.velocity.start + i, b.velocity.start + i)] = self.velocity_sigma.powi(2);
        }
        p0[(b.velocity.start + 2, b.velocity.start + 2)] = START_VERTICAL_VELOCITY_SIGMA_MPS.powi(2);
        // Tilt from levelling, −L (b_a + d + n̄); yaw from the course and the mounting's prior
        // about the NED vertical, in body axes.
        let bias_var = cfg.imu.accel.initial_bias_sigma.powi(2);
        let l = &self.levelling;
        let c_bn = self.q_nb.to_rotation_matrix().into_inner().transpose();
        let yaw_axis_b = c_bn * Vector3::z();
        let p_att = l * l.transpose() * (bias_var + START_DYNAMICS_MPS2.powi(2) + self.mean_noise_var)
            + yaw_axis_b * yaw_axis_b.transpose() * (self.course_sigma.powi(2) + MOUNT_SIGMA_RAD.powi(2));
        p0.fixed_view_mut::<3, 3>(b.attitude.start, b.attitude.start)
            .copy_from(&p_att);
        let p_att_bias = -l * bias_var;
        p0.fixed_view_mut::<3, 3>(b.attitude.start, accel_bias.start)
            .copy_from(&p_att_bias);
        p0.fixed_view_mut::<3, 3>(accel_bias.start, b.attitude.start)
            .copy_from(&p_att_bias.transpose());
        p0[(b.odometer_scale.start, b.odometer_scale.start)] = ODOMETER_SCALE_SIGMA.powi(2);
        for i in 0..2 {
            p0[(b.mount.start + i, b.mount.start + i)] = MOUNT_SIGMA_RAD.powi(2);
        }
        // ψ_device = course − ψ_m: a mounting yaw error is the device's yaw error, negated.
        for i in 0..3 {
            let c = -MOUNT_SIGMA_RAD.powi(2) * yaw_axis_b[i];
            p0[(b.attitude.start + i, b.mount.start + 1)] = c;
            p0[(b.mount.start + 1, b.attitude.start + i)] = c;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::rotation::exp_map;
    use nalgebra::SVector;

    const BLOCKS: CarBlocks = CarBlocks {
        velocity: Block::new("v_n", 0, 3),
        attitude: Block::new("theta", 3, 3),
        odometer_scale: Block::new("odometer_scale", 6, 1),
        mount: Block::new("mount", 7, 2),
        latency: Block::new("gnss_latency", 9, 2),
    };
    const N: usize = 9;

    fn moved(x: &CarState, d: &SVector<f64, N>) -> CarState {
        CarState {
            v_n: x.v_n + Vector3::new(d[0], d[1], d[2]),
            q_nb: UnitQuaternion::from_quaternion(x.q_nb.quaternion() * exp_map(&Vector3::new(d[3], d[4], d[5]))),
            odometer_scale: x.odometer_scale + d[6],
            mount: [x.mount[0] + d[7], x.mount[1] + d[8]],
        }
    }

    /// H of the odometer and the constraint against central differences of their predictions,
    /// in every error-state direction, at turned, pitched and mounted states.
    #[test]
    fn car_aid_jacobians_match_finite_differences() {
        let cfg = SensorsConfig::default();
        let states = [
            CarState {
                v_n: Vector3::new(15.0, 2.0, -0.3),
                q_nb: UnitQuaternion::from_euler_angles(0.02, -0.066, 0.15),
                odometer_scale: 0.99,
                mount: [-0.066, 0.016],
            },
            CarState {
                v_n: Vector3::new(-3.0, 8.0, 0.1),
                q_nb: UnitQuaternion::from_euler_angles(-0.1, 0.2, 2.5),
                odometer_scale: 1.02,
                mount: [0.1, -0.2],
            },
        ];
        let odo = Odometer::default();
        for x in states {
            let m_odo: Measurement<N> = odometer_measurement(&BLOCKS, &x, &odo, &cfg);
            let m_nhc: Measurement<N> = nonholonomic_measurement(&BLOCKS, &x, 0, 0);
            let eps = 1e-6;
            for j in 0..N {
                let mut d = SVector::<f64, N>::zeros();
                d[j] = eps;
                let predict = |x: &CarState| {
                    let odo_pred = -odometer_measurement::<N>(&BLOCKS, x, &odo, &cfg).innovation[0];
                    let i = nonholonomic_measurement::<N>(&BLOCKS, x, 0, 0).innovation;
                    (odo_pred, Vector3::new(-i[0], -i[1], 0.0))
                };
                let (op, np) = predict(&moved(&x, &d));
                let (om, nm) = predict(&moved(&x, &-d));
                let d_odo = (op - om) / (2.0 * eps);
                assert!(
                    (d_odo - m_odo.h[(0, j)]).abs() < 1e-6,
                    "odometer column {j}: {d_odo} vs {}",
                    m_odo.h[(0, j)]
                );
                let d_nhc = (np - nm) / (2.0 * eps);
                for r in 0..2 {
                    assert!(
                        (d_nhc[r] - m_nhc.h[(r, j)]).abs() < 1e-6,
                        "constraint row {r} column {j}"
                    );
                }
            }
        }
    }

    /// H of the GNSS position (p − τ_p v) and velocity (v − τ_v a) against central differences
    /// of their predictions in p, v and both latencies; each latency moves only its own row.
    #[test]
    fn gnss_latency_jacobians_match_finite_differences() {
        const GNSS: GnssLatency = GnssLatency {
            position: Block::new("p_n", 0, 3),
            velocity: Block::new("v_n", 3, 3),
            latency: Block::new("gnss_latency", 6, 2),
        };
        const N: usize = 8;
        let cfg = SensorsConfig::default();
        let frame = LocalFrame::new(crate::models::geodesy::Geodetic::from_degrees(37.7, -122.5, 30.0));
        let gps = Gps {
            lat_deg: 37.7001,
            lon_deg: -122.4999,
            height_m: 31.0,
            speed_mps: 17.0,
            course_deg: 20.0,
            vel_n_mps: [f64::NAN; 3],
            flags: GPS_FLAG_SPEED_COURSE,
            ..Default::default()
        };
        let a_n = Vector3::new(0.8, -0.3, 0.1);
        let x0 = SVector::<f64, N>::from_column_slice(&[10.0, 9.0, -1.0, 16.0, 5.8, 0.2, 0.1, 0.16]);
        let predict = |x: &SVector<f64, N>| {
            let (p, v) = (Vector3::new(x[0], x[1], x[2]), Vector3::new(x[3], x[4], x[5]));
            let mp: Measurement<N> = GNSS.position_measurement(&frame, (&p, &v, x[6]), &gps, &cfg);
            let mv: Measurement<N> = GNSS
                .velocity_measurement(&v, &a_n, x[7], &gps, &cfg)
                .expect("fast enough");
            let predicted = |m: &Measurement<N>| Vector3::from_fn(|i, _| m.observation[i] - m.innovation[i]);
            (predicted(&mp), predicted(&mv), mp.h, mv.h)
        };
        let (_, _, hp, hv) = predict(&x0);
        let eps = 1e-6;
        for j in 0..N {
            let mut d = SVector::<f64, N>::zeros();
            d[j] = eps;
            let (pp, vp, _, _) = predict(&(x0 + d));
            let (pm, vm, _, _) = predict(&(x0 - d));
            let dp = (pp - pm) / (2.0 * eps);
            let dv = (vp - vm) / (2.0 * eps);
            for r in 0..3 {
                assert!(
                    (dp[r] - hp[(r, j)]).abs() < 1e-6,
                    "position row {r} column {j}: {} vs {}",
                    dp[r],
                    hp[(r, j)]
                );
            }
            for r in 0..2 {
                assert!(
                    (dv[r] - hv[(r, j)]).abs() < 1e-6,
                    "velocity row {r} column {j}: {} vs {}",
                    dv[r],
                    hv[(r, j)]
                );
            }
        }
        assert!(hp[(0, 7)] == 0.0 && hv[(0, 6)] == 0.0, "each latency in its own row");
    }

    /// Speed and course give the velocity at any speed, a slow fix's course a wide σ, and a
    /// fix without either none.
    #[test]
    fn speed_and_course_give_the_velocity_at_any_speed() {
        let gps = Gps {
            speed_mps: 10.0,
            course_deg: 90.0,
            vel_n_mps: [f64::NAN; 3],
            flags: GPS_FLAG_SPEED_COURSE,
            ..Default::default()
        };
        let v = gnss_horizontal_velocity(&gps).expect("a velocity");
        assert!(v[0].abs() < 1e-12 && (v[1] - 10.0).abs() < 1e-12);
        let slow = Gps { speed_mps: 0.3, ..gps };
        let v = gnss_horizontal_velocity(&slow).expect("slow, still a velocity");
        assert!((course_sigma(v, 0.1) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(course_sigma([0.0, 0.0], 0.1), f64::INFINITY);
        let none = Gps { flags: 0, ..gps };
        assert!(gnss_horizontal_velocity(&none).is_none());
    }

    fn fix_at(frame: &LocalFrame, t_s: f64, north_m: f64, east_m: f64, velocity: Option<[f64; 2]>) -> Gps {
        let g = frame.to_geodetic(&Vector3::new(north_m, east_m, 0.0));
        Gps {
            t_valid_ns: (t_s * 1e9) as u64,
            lat_deg: g.lat_rad.to_degrees(),
            lon_deg: g.lon_rad.to_degrees(),
            height_m: g.height_m,
            vel_n_mps: velocity.map_or([f64::NAN; 3], |v| [v[0], v[1], 0.0]),
            flags: if velocity.is_some() { GPS_FLAG_VELOCITY } else { 0 },
            std_horizontal_m: 0.5,
            std_velocity_mps: 0.05,
            speed_mps: f64::NAN,
            course_deg: f64::NAN,
            ..Default::default()
        }
    }

    /// The start's heading rules (README, "Starting on any drive"): a slow fix's course once
    /// its σ is within 10°, never at a standstill; a chord of fixes far enough apart where
    /// the fixes have no velocity; and a filter that has not started says why.
    #[test]
    fn a_car_starts_from_a_slow_course_or_a_chord_and_says_why_not() {
        let cfg = SensorsConfig::default();
        let frame = LocalFrame::new(crate::models::geodesy::Geodetic::from_degrees(49.86, 8.68, 160.0));
        let mut car = CarAiding::default();
        assert!(car.waiting().contains("no IMU sample"), "{}", car.waiting());
        car.level_with(&[0.0, 0.0, -9.81]);
        // Standing, then 0.2 m/s east (σ 14°): no start; 0.4 m/s (7°): a start heading east.
        for v in [[0.0, 0.0], [0.0, 0.2]] {
            let fix = fix_at(&frame, 1.0, 0.0, 0.0, Some(v));
            assert!(car.start(&frame, &fix, None, &cfg).is_none(), "{v:?}");
        }
        let why = car.waiting();
        assert!(
            why.contains("of 2 fixes 2 had a velocity, the best course to 14°"),
            "{why}"
        );
        assert!(why.contains("no magnetometer"), "{why}");
        let start = car
            .start(&frame, &fix_at(&frame, 2.0, 0.0, 0.1, Some([0.0, 0.4])), None, &cfg)
            .expect("0.4 m/s at 0.05 m/s gives a 7° course");
        let yaw = start.q_nb.euler_angles().2;
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-9, "{yaw}");
        assert!((start.course_sigma - 0.125).abs() < 1e-12);

        // Fixes without a velocity, 0.5 m each: north-east, 3 m apart after 10 s is a
        // heading to 13°, no start; 6 m apart (6.7°) is one, with the chord's velocity.
        let mut car = CarAiding::default();
        car.level_with(&[0.0, 0.0, -9.81]);
        let d = std::f64::consts::FRAC_1_SQRT_2;
        assert!(car
            .start(&frame, &fix_at(&frame, 0.0, 0.0, 0.0, None), None, &cfg)
            .is_none());
        assert!(car
            .start(&frame, &fix_at(&frame, 10.0, 3.0 * d, 3.0 * d, None), None, &cfg)
            .is_none());
        let why = car.waiting();
        assert!(why.contains("none had a velocity"), "{why}");
        assert!(
            why.contains("fixes at most 3.0 m apart within 20 s (a heading to 10° needs 4.1 m)"),
            "{why}"
        );
        let start = car
            .start(&frame, &fix_at(&frame, 20.0, 6.0 * d, 6.0 * d, None), None, &cfg)
            .expect("a 6 m chord");
        let yaw = start.q_nb.euler_angles().2;
        assert!((yaw - std::f64::consts::FRAC_PI_4).abs() < 1e-6, "{yaw}");
        assert!((start.v_n.xy().norm() - 0.3).abs() < 1e-6, "{}", start.v_n);
    }

    /// The mounting convention: a device pitched −3.8° and yawed 0.9° in a car driving along
    /// its axis sees the velocity [cos, −sin ψ, sin θ]-wise, as the reference shows on the drive.
    #[test]
    fn a_mounted_device_sees_the_cars_velocity_through_c_cb() {
        let (pitch, yaw) = (-3.8f64.to_radians(), 0.9f64.to_radians());
        let (c_cb, _, _) = car_from_device(pitch, yaw);
        let v_c = Vector3::new(16.8, 0.0, 0.0);
        let v_b = c_cb.transpose() * v_c;
        assert!(v_b.z < -1.0 && v_b.z > -1.2, "{v_b}");
        assert!(v_b.y < 0.0, "{v_b}");
    }
}
