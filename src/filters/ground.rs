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
    Baro, Estimate, Gps, Innovation, Odometer, GPS_FLAG_SPEED_COURSE, GPS_FLAG_VELOCITY, VERDICT_REJECTED_NOT_FINITE,
};
use crate::models::geodesy::LocalFrame;
use crate::models::rotation::log_map;
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

/// The GNSS course is used, and the filters start, only above this speed: below it the
/// course of a receiver is noise.
pub const MIN_COURSE_SPEED_MPS: f64 = 3.0;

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

/// A fix's horizontal velocity: its NED vector where it has one, else speed and course —
/// `None` below `MIN_COURSE_SPEED_MPS` or without either.
pub fn gnss_horizontal_velocity(gps: &Gps) -> Option<[f64; 2]> {
    if gps.flags & GPS_FLAG_VELOCITY != 0 && gps.vel_n_mps[..2].iter().all(|v| v.is_finite()) {
        let v = [gps.vel_n_mps[0], gps.vel_n_mps[1]];
        return (v[0].hypot(v[1]) >= MIN_COURSE_SPEED_MPS).then_some(v);
    }
    if gps.flags & GPS_FLAG_SPEED_COURSE == 0 || !gps.speed_mps.is_finite() || !gps.course_deg.is_finite() {
        return None;
    }
    if gps.speed_mps < MIN_COURSE_SPEED_MPS {
        return None;
    }
    let (s, c) = gps.course_deg.to_radians().sin_cos();
    Some([gps.speed_mps * c, gps.speed_mps * s])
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

/// How a filter starts on a car that is already moving ("start from the data, not from
/// rest", docs/design.md, "Ground vehicle"): position from the fix moved on by the prior
/// latency (p = fix + τ_p v, so that the first fixes do not drag the latency towards 0),
/// velocity from its speed and course, roll and pitch from the mean specific force since the
/// start, the device's yaw from the course with the mounting at its prior (so the two start
/// fully anti-correlated), the scale at 1.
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
}

impl CarAiding {
    /// An accelerometer sample taken before the start.
    pub fn level_with(&mut self, accel_b: &[f64; 3]) {
        self.accel_sum += Vector3::from(*accel_b);
        self.accel_count += 1;
    }

    /// The start at this fix (`MovingStart::from_fix`); `None` before any accelerometer sample.
    pub fn start(
        &self,
        frame: &LocalFrame,
        gps: &Gps,
        first_baro: Option<&Baro>,
        cfg: &SensorsConfig,
    ) -> Option<MovingStart> {
        if self.accel_count == 0 {
            return None;
        }
        let mean = self.accel_sum / self.accel_count as f64;
        MovingStart::from_fix(frame, gps, &mean, self.accel_count, first_baro, cfg)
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
        if !self.constraint_due(sh.t_ns) {
            return outcome;
        }
        let Some(x) = sh.x.as_ref() else { return outcome };
        let m = nonholonomic_measurement(&S::CAR, &x.car(), sh.t_ns, odo.seq);
        outcome |= sh.apply(m, out);
        outcome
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

impl MovingStart {
    /// `None` until the fix has a horizontal velocity above `MIN_COURSE_SPEED_MPS`.
    pub fn from_fix(
        frame: &LocalFrame,
        gps: &Gps,
        mean_accel_b: &Vector3<f64>,
        accel_samples: u32,
        first_baro: Option<&Baro>,
        cfg: &SensorsConfig,
    ) -> Option<Self> {
        let v = gnss_horizontal_velocity(gps)?;
        let (p, sigma) = gps_position_n(frame, gps, cfg);
        // A fix without a position (NaN latitude, say) is no start; the next one may be.
        if !p.iter().all(|c| c.is_finite()) {
            return None;
        }
        let course = v[1].atan2(v[0]);
        let speed = v[0].hypot(v[1]);
        let sv = super::aiding::gps_velocity_sigma(gps, cfg);
        let levelled = |f: &Vector3<f64>| {
            let (roll, pitch) = level(f);
            UnitQuaternion::from_euler_angles(roll, pitch, course)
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
            Some(b) => initial_baro_offset_at(b, frame.origin.height_m - p.z, sigma.z, cfg),
            None => (0.0, 1.0),
        };
        Some(Self {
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
            course_sigma: sv / speed,
        })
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

    #[test]
    fn speed_and_course_give_the_velocity_and_slow_fixes_none() {
        let gps = Gps {
            speed_mps: 10.0,
            course_deg: 90.0,
            vel_n_mps: [f64::NAN; 3],
            flags: GPS_FLAG_SPEED_COURSE,
            ..Default::default()
        };
        let v = gnss_horizontal_velocity(&gps).expect("fast enough");
        assert!(v[0].abs() < 1e-12 && (v[1] - 10.0).abs() < 1e-12);
        let slow = Gps { speed_mps: 1.0, ..gps };
        assert!(gnss_horizontal_velocity(&slow).is_none());
        let none = Gps { flags: 0, ..gps };
        assert!(gnss_horizontal_velocity(&none).is_none());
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
