//! The INS/GPS baseline (ch. 2.1–2.2, docs/design.md, "Filters"): strapdown mechanisation with
//! the IMU as input, an error-state EKF over [δp_n, δv_n, δθ, δb_a, δb_ω] (15), and the aiding
//! of the chosen set, and the barometer's weather offset (Pa) as a 16th state shared in form
//! with the FSVD. Done right where the dissertation is not: the mechanisation is v̇_n = C_nb
//! (f̃ − b_a) + g_n with gravity pointing down (+z in NED), and the attitude error is
//! body-side, q = q̂ ⊗ Exp(δθ).
//!
//! Process noise is specified as densities and discretised with each step's dt, so a
//! different IMU rate needs no retuning: white accelerometer/gyro noise of σ per sample at the
//! IMU period T is a density σ²T; bias random walks take the drift's density σ_w².
//! Between IMU samples the inputs are integrated with the trapezoidal rule: the filter
//! predicts with the last sample held, and when the next sample arrives with nothing fused in
//! between it re-integrates that interval from its snapshot with the mean of both samples. A
//! held sample acts as a half-period lag of the specific force (measured: 10 cm and 6 cm/s in
//! the noise-free case, against < 1 cm with the trapezoid). The held prediction's covariance
//! is only computed when something reads it before the next sample: otherwise the
//! re-integration would throw it away, and the covariance is propagated once per interval.

use super::aiding::*;
use super::ekf::{refused, Block, Ekf, Measurement};
use super::ground::*;
use super::{AidingSet, Filter, FilterContext, Fusion, FusionLedger, InputFreshness};
use crate::messages::topics::{AnyMessage, SensorRank, AID_ZERO_RATE, AID_ZERO_VELOCITY};
use crate::messages::*;
use crate::models::rotation::{exp_map, to_wxyz};
use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};

const P: Block = Block::new("p_n", 0, 3);
const V: Block = P.then("v_n", 3);
const ATT: Block = V.then("theta", 3);
const BA: Block = ATT.then("accel_bias", 3);
const BW: Block = BA.then("gyro_bias", 3);
const BARO: Block = BW.then("baro_offset", 1);
const N: usize = BARO.end();
const _: () = assert!(N == 16);
// On a car (the ground aiding sets) the odometer's scale and the device's mounting follow.
const ODO: Block = BARO.then("odometer_scale", 1);
const MOUNT: Block = ODO.then("mount", 2);
const LATENCY: Block = MOUNT.then("gnss_latency", 2);
const N_GROUND: usize = LATENCY.end();
const CAR: CarBlocks = CarBlocks {
    velocity: V,
    attitude: ATT,
    odometer_scale: ODO,
    mount: MOUNT,
    latency: LATENCY,
};
const GNSS: GnssLatency = GnssLatency {
    position: P,
    velocity: V,
    latency: LATENCY,
};

/// Extra standard deviation of the zero-rate aid beyond gyro noise, rad/s.
const ZERO_RATE_SIGMA: f64 = 1e-3;

#[derive(Debug, Clone)]
struct Nominal {
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: UnitQuaternion<f64>,
    ba: Vector3<f64>,
    bw: Vector3<f64>,
    baro_offset_pa: f64,
    /// Ground sets only.
    odometer_scale: f64,
    mount: [f64; 2],
    gnss_lag: GnssLag,
}

impl Nominal {
    fn car(&self) -> CarState {
        CarState {
            v_n: self.v,
            q_nb: self.q,
            odometer_scale: self.odometer_scale,
            mount: self.mount,
        }
    }
}

/// The INS/GPS: an error state of `N` in flight, `N_GROUND` on a car (the ground sets).
/// The variants differ by their covariance's size; a filter is built once (and boxed by
/// `make_filter`), so a box per variant would only add an indirection to every call.
#[allow(clippy::large_enum_variant)]
#[derive(Clone)]
pub enum InsGps {
    Flight(Ins<N>),
    Car(Ins<N_GROUND>),
}

impl InsGps {
    pub fn new(ctx: &FilterContext) -> Self {
        if ctx.aiding.is_ground() {
            Self::Car(Ins::new(ctx))
        } else {
            Self::Flight(Ins::new(ctx))
        }
    }
}

impl Filter for InsGps {
    fn name(&self) -> &'static str {
        "ins"
    }

    fn predict_to(&mut self, t_ns: u64) {
        match self {
            Self::Flight(f) => f.predict_to(t_ns),
            Self::Car(f) => f.predict_to(t_ns),
        }
    }

    fn fuse(&mut self, sample: &AnyMessage, out: &mut Vec<Innovation>) {
        match self {
            Self::Flight(f) => f.fuse(sample, out),
            Self::Car(f) => f.fuse(sample, out),
        }
    }

    fn estimate(&self) -> Estimate {
        match self {
            Self::Flight(f) => f.estimate(),
            Self::Car(f) => f.estimate(),
        }
    }
}

/// The state right after the last IMU sample, while only prediction has happened since: the
/// start of the trapezoidal re-integration.
#[derive(Clone)]
struct Snapshot<const N: usize> {
    x: Nominal,
    /// The covariance there; `None` while the filter's own still is it (the held prediction's
    /// covariance not yet computed).
    p: Option<SMatrix<f64, N, N>>,
    t_ns: u64,
}

/// The INS/GPS with an error state of N.
#[derive(Clone)]
pub struct Ins<const N: usize> {
    ctx: FilterContext,
    /// A car's levelling before its start and the constraint's pacing (ground sets).
    car: CarAiding,
    t_ns: u64,
    x: Option<Nominal>,
    ekf: Ekf<N>,
    /// The last finite IMU sample, held as the mechanisation's input.
    imu: Option<Imu>,
    snapshot: Option<Snapshot<N>>,
    imu_period_s: f64,
    first_mag: Option<Mag>,
    first_baro: Option<Baro>,
    landed: bool,
    /// The attitude the filter initialised with: the linearisation point while landed.
    rest_attitude: Option<UnitQuaternion<f64>>,
    status: u8,
    freshness: InputFreshness,
    ledger: FusionLedger,
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// The nominal state after `dt` with the IMU sample held: v̇_n = C_nb (f̃ − b_a) + g_n,
/// q̇ = ½ q ⊗ [0, ω̃ − b_ω], ṗ_n = v_n. The specific force is rotated with the mid-step
/// attitude, which makes the step second order and exactly the map `transition` linearises.
fn mechanise(x: &Nominal, imu: &Imu, gravity: f64, dt: f64) -> Nominal {
    let f = v3(imu.accel_b_mps2) - x.ba;
    let w = v3(imu.gyro_b_radps) - x.bw;
    let q_mid = UnitQuaternion::from_quaternion(x.q.quaternion() * exp_map(&(w * (0.5 * dt))));
    let a_n = q_mid * f + Vector3::new(0.0, 0.0, gravity);
    Nominal {
        p: x.p + x.v * dt + a_n * (0.5 * dt * dt),
        v: x.v + a_n * dt,
        q: UnitQuaternion::from_quaternion(x.q.quaternion() * exp_map(&(w * dt))),
        ba: x.ba,
        bw: x.bw,
        baro_offset_pa: x.baro_offset_pa,
        odometer_scale: x.odometer_scale,
        mount: x.mount,
        gnss_lag: x.gnss_lag,
    }
}

/// Error-state transition Φ = exp(F dt) to second order, with
/// δṗ = δv, δv̇ = −C_nb [f]× δθ − C_nb δb_a, δθ̇ = −[ω]× δθ − δb_ω, ḃ = 0.
/// C_nb is taken at mid-step, as the mechanisation takes it: a C_nb frozen at the start
/// misses the ½ C [ω]×[f]× dt² of the attitude turning during the step.
///
/// `rest` (landed): the Jacobian is taken at rest — f = −C_bn(q₀) g_n and ω = 0 at the
/// attitude the filter initialised with (first-estimate Jacobians), not at the noisy samples
/// and the moving estimate. At rest tilt and horizontal accelerometer bias are observable
/// only together, along δb_a = −[f]× δθ; a Jacobian that moves with noise turns that
/// direction a little every step, and the zero-velocity aid, which pins the combination very
/// precisely, then "observes" each half — measured: the σ of tilt shrinking from 2.1° to 1.0°
/// over 25 s on the ground while its error stayed at 3.7°.
fn transition<const N: usize>(
    x: &Nominal,
    imu: &Imu,
    gravity: f64,
    rest: Option<&UnitQuaternion<f64>>,
    dt: f64,
) -> SMatrix<f64, N, N> {
    let (f, w) = match rest {
        Some(q0) => (q0.inverse() * Vector3::new(0.0, 0.0, -gravity), Vector3::zeros()),
        None => (v3(imu.accel_b_mps2) - x.ba, v3(imu.gyro_b_radps) - x.bw),
    };
    let c_nb = UnitQuaternion::from_quaternion(x.q.quaternion() * exp_map(&(w * (0.5 * dt))))
        .to_rotation_matrix()
        .into_inner();
    // F's blocks and F²'s (products of the nonzero blocks only), for I + F dt + F² dt²/2.
    let (i3, cf, wx) = (Matrix3::identity(), c_nb * skew(&f), skew(&w));
    let f1 = [
        (P, V, i3),
        (V, ATT, -cf),
        (V, BA, -c_nb),
        (ATT, ATT, -wx),
        (ATT, BW, -i3),
    ];
    let f2 = [
        (P, ATT, -cf),
        (P, BA, -c_nb),
        (V, ATT, cf * wx),
        (V, BW, cf),
        (ATT, ATT, wx * wx),
        (ATT, BW, wx),
    ];
    let mut phi = SMatrix::<f64, N, N>::identity();
    for (blocks, scale) in [(&f1[..], dt), (&f2[..], 0.5 * dt * dt)] {
        for (row, col, m) in blocks {
            let mut view = phi.fixed_view_mut::<3, 3>(row.start, col.start);
            view += m * scale;
        }
    }
    phi
}

/// x ⊕ δx: the nominal state moved by an error-state vector (attitude on the body side).
fn retract<const N: usize>(x: &Nominal, dx: &SVector<f64, N>) -> Nominal {
    let seg = |b: Block| Vector3::new(dx[b.start], dx[b.start + 1], dx[b.start + 2]);
    Nominal {
        p: x.p + seg(P),
        v: x.v + seg(V),
        q: UnitQuaternion::from_quaternion(x.q.quaternion() * exp_map(&seg(ATT))),
        ba: x.ba + seg(BA),
        bw: x.bw + seg(BW),
        baro_offset_pa: x.baro_offset_pa + dx[BARO.start],
        odometer_scale: x.odometer_scale + dx.get(ODO.start).copied().unwrap_or(0.0),
        mount: [
            x.mount[0] + dx.get(MOUNT.start).copied().unwrap_or(0.0),
            x.mount[1] + dx.get(MOUNT.start + 1).copied().unwrap_or(0.0),
        ],
        gnss_lag: if N >= LATENCY.end() {
            x.gnss_lag.moved(dx, LATENCY)
        } else {
            x.gnss_lag
        },
    }
}

impl<const N: usize> Ins<N> {
    pub fn new(ctx: &FilterContext) -> Self {
        Self {
            imu_period_s: 1.0 / ctx.sensors.imu.rate_hz,
            ctx: ctx.clone(),
            car: CarAiding::default(),
            t_ns: 0,
            x: None,
            ekf: Ekf::new(SMatrix::identity()),
            imu: None,
            snapshot: None,
            first_mag: None,
            first_baro: None,
            // A car has no motor commands to say it landed: it starts moving.
            landed: !ctx.aiding.is_ground(),
            rest_attitude: None,
            status: STATUS_INITIALISING,
            freshness: InputFreshness::default(),
            ledger: FusionLedger::default(),
        }
    }

    /// Initialises at the first GPS fix once an IMU, a magnetometer and a barometer sample
    /// are in (docs/design.md, "Filters"): position from the fix and the known start height,
    /// the barometer's offset from its first sample there, attitude from levelling and
    /// magnetometer heading, velocity zero while landed, biases zero with P0 from the sensors'
    /// initial-bias σ — the levelling error is that bias seen through g, so tilt and horizontal
    /// accelerometer bias start correlated.
    fn initialise(&mut self, gps: &Gps) {
        let (Some(imu), Some(mag), Some(baro)) = (self.imu, self.first_mag, self.first_baro) else {
            return;
        };
        let s = &self.ctx.sensors;
        let (p_gps, sigma) = gps_position_n(&self.ctx.frame, gps, s);
        // A fix without a position is no start; the next one may be.
        if !p_gps.iter().all(|c| c.is_finite()) {
            return;
        }
        let (baro_offset_pa, baro_offset_var) = initial_baro_offset(&baro, self.ctx.frame.origin.height_m, s);
        let init = initial_attitude_with_covariance(&v3(imu.accel_b_mps2), &v3(mag.field_b), s);
        self.x = Some(Nominal {
            p: Vector3::new(p_gps.x, p_gps.y, 0.0),
            v: Vector3::zeros(),
            q: init.q_nb,
            ba: Vector3::zeros(),
            bw: Vector3::zeros(),
            baro_offset_pa,
            odometer_scale: 1.0,
            mount: [0.0, 0.0],
            gnss_lag: GnssLag::default(),
        });
        let mut p0 = SMatrix::<f64, N, N>::zeros();
        let blocks = SharedBlocks {
            position: P,
            velocity: V,
            attitude: ATT,
            accel_bias: BA,
            gyro_bias: BW,
        };
        shared_initial_covariance(&mut p0, &blocks, &sigma, &init, s);
        p0[(BARO.start, BARO.start)] = baro_offset_var;
        self.rest_attitude = Some(init.q_nb);
        self.ekf = Ekf::new(p0);
        self.status = STATUS_VALID;
    }

    /// A car's start at a fix of the moving vehicle (`MovingStart`), the same as the NavBus
    /// filter's: biases zero with the sensors' initial-bias σ, the barometer's offset (where
    /// there is one) from its first sample at the fix's height.
    fn initialise_moving(&mut self, gps: &Gps) {
        if self.imu.is_none() {
            return;
        }
        let s = &self.ctx.sensors;
        let Some(start) = self.car.start(&self.ctx.frame, gps, self.first_baro.as_ref(), s) else {
            return;
        };
        let mut p0 = SMatrix::<f64, N, N>::zeros();
        start.initial_covariance(&mut p0, P, (BA, BW), &CAR, s);
        p0[(BARO.start, BARO.start)] = start.baro_offset_var;
        self.x = Some(Nominal {
            p: start.p_n,
            v: start.v_n,
            q: start.q_nb,
            ba: Vector3::zeros(),
            bw: Vector3::zeros(),
            baro_offset_pa: start.baro_offset_pa,
            odometer_scale: 1.0,
            mount: [0.0, 0.0],
            gnss_lag: GnssLag::prior(s),
        });
        self.ekf = Ekf::new(p0);
        self.status = STATUS_VALID;
    }

    /// Strapdown mechanisation over `dt` with an IMU sample held, and covariance propagation.
    fn mechanise(&mut self, imu: Imu, dt: f64) {
        let Some(x) = self.x.as_ref() else {
            return;
        };
        let before = x.clone();
        let after = mechanise(x, &imu, self.ctx.gravity, dt);
        self.propagate_covariance(&before, &after, &imu, dt);
        self.x = Some(after);
    }

    /// P over `dt` from the nominal state `before` to `after` with an IMU sample held.
    fn propagate_covariance(&mut self, before: &Nominal, after: &Nominal, imu: &Imu, dt: f64) {
        let mut ekf = self.ekf.clone();
        self.propagate(&mut ekf, before, after, imu, dt);
        self.ekf = ekf;
    }

    /// `propagate_covariance` on a given core: the estimate's copy of a put-off one.
    fn propagate(&self, ekf: &mut Ekf<N>, before: &Nominal, after: &Nominal, imu: &Imu, dt: f64) {
        let g = self.ctx.gravity;
        let rest = self.rest_attitude.filter(|_| self.landed);
        let phi = transition::<N>(before, imu, g, rest.as_ref(), dt);
        let s = &self.ctx.sensors.imu;
        let mut q = SMatrix::<f64, N, N>::zeros();
        let accel_density = s.accel.noise.powi(2) * self.imu_period_s;
        let gyro_density = s.gyro.noise.powi(2) * self.imu_period_s;
        for i in 0..3 {
            q[(V.start + i, V.start + i)] = accel_density * dt;
            q[(ATT.start + i, ATT.start + i)] = gyro_density * dt;
            q[(BA.start + i, BA.start + i)] = s.accel.drift_density.powi(2) * dt;
            q[(BW.start + i, BW.start + i)] = s.gyro.drift_density.powi(2) * dt;
            // Floor: position takes a trace of discretisation error (documented, tiny).
            q[(P.start + i, P.start + i)] = 1e-8 * dt;
        }
        let nl = linearisation_noise(&ekf.block3(ATT, ATT), &after.q, g) * dt;
        for i in 0..3 {
            q[(V.start + i, V.start + i)] += nl;
        }
        ekf.propagate(&phi, &q);
    }

    /// Computes the held prediction's covariance where it was put off: before anything reads
    /// or changes the covariance, or the held prediction goes on past this interval.
    fn settle(&mut self) {
        let (Some(snapshot), Some(imu), Some(x)) = (self.snapshot.as_mut(), self.imu, self.x.as_ref()) else {
            return;
        };
        if snapshot.p.is_some() {
            return;
        }
        snapshot.p = Some(*self.ekf.p());
        let before = snapshot.x.clone();
        let dt = (self.t_ns - snapshot.t_ns) as f64 * 1e-9;
        let after = x.clone();
        self.propagate_covariance(&before, &after, &imu, dt);
    }

    /// Fuses one measurement and applies its correction to the nominal state.
    fn apply(&mut self, m: Measurement<N>, out: &mut Vec<Innovation>) {
        match self.ledger.fuse(&mut self.ekf, &m, out, "ins", self.t_ns) {
            Fusion::Fused(dx) => {
                if let Some(x) = self.x.as_mut() {
                    *x = retract(x, &dx);
                }
                // A fusion inside the interval ends the chance to re-integrate it.
                if self.snapshot.as_ref().is_some_and(|s| s.t_ns < self.t_ns) {
                    self.snapshot = None;
                }
            }
            Fusion::Refused => {}
            Fusion::Diverged => {
                self.x = None;
                self.snapshot = None;
                self.car = CarAiding::default();
                self.status = STATUS_INVALID;
            }
        }
    }

    /// Redoes the interval since the last IMU sample with the mean of it and `next`.
    fn reintegrate(&mut self, next: &Imu) {
        let (Some(snapshot), Some(prev)) = (self.snapshot.take(), self.imu) else {
            return;
        };
        let Snapshot { x, p, t_ns: t0 } = snapshot;
        if t0 >= self.t_ns {
            return;
        }
        let mean = |a: [f64; 3], b: [f64; 3]| std::array::from_fn(|i| 0.5 * (a[i] + b[i]));
        let averaged = Imu {
            accel_b_mps2: mean(prev.accel_b_mps2, next.accel_b_mps2),
            gyro_b_radps: mean(prev.gyro_b_radps, next.gyro_b_radps),
            ..prev
        };
        self.x = Some(x);
        if let Some(p) = p {
            *self.ekf.p_mut() = p;
        }
        self.mechanise(averaged, (self.t_ns - t0) as f64 * 1e-9);
    }

    fn landed_aids(&mut self, imu: &Imu, out: &mut Vec<Innovation>) {
        let Some(x) = self.x.as_ref() else { return };
        let zv = Measurement::new(
            AID_ZERO_VELOCITY,
            imu.seq,
            self.t_ns,
            &[0.0; 3],
            x.v.as_slice(),
            LANDED_VELOCITY_SIGMA.powi(2),
        )
        .observes(V);
        self.apply(zv, out);
        let Some(x) = self.x.as_ref() else { return };
        // At rest the gyro reads its bias: ω̃ = b_ω + noise.
        let r = self.ctx.sensors.imu.gyro.noise.powi(2) + ZERO_RATE_SIGMA.powi(2);
        let zr =
            Measurement::new(AID_ZERO_RATE, imu.seq, self.t_ns, &imu.gyro_b_radps, x.bw.as_slice(), r).observes(BW);
        self.apply(zr, out);
    }

    fn fuse_gps(&mut self, gps: &Gps, out: &mut Vec<Innovation>) {
        let Some(x) = self.x.as_ref() else {
            if self.ctx.aiding.is_ground() {
                self.initialise_moving(gps);
            } else {
                self.initialise(gps);
            }
            return;
        };
        if self.ctx.aiding.is_ground() {
            let m = GNSS.position_measurement(
                &self.ctx.frame,
                (&x.p, &x.v, x.gnss_lag.position_s),
                gps,
                &self.ctx.sensors,
            );
            self.apply(m, out);
            let a_n = self.car.acceleration_since_fix();
            let (Some(x), Some(a_n)) = (self.x.as_ref(), a_n) else {
                return;
            };
            if let Some(m) = GNSS.velocity_measurement(&x.v, &a_n, x.gnss_lag.velocity_s, gps, &self.ctx.sensors) {
                self.apply(m, out);
            }
            return;
        }
        let sv = gps_velocity_sigma(gps, &self.ctx.sensors);
        let full = self.ctx.aiding == AidingSet::Full;
        let dims = if full { 3 } else { 2 };
        let m = gps_position_measurement(P, &x.p, &self.ctx.frame, gps, &self.ctx.sensors, dims);
        self.apply(m, out);
        if full && gps.flags & GPS_FLAG_VELOCITY != 0 {
            let Some(x) = self.x.as_ref() else { return };
            let m = Measurement::new(
                SensorRank::Gps as u32,
                gps.seq,
                self.t_ns,
                &gps.vel_n_mps,
                x.v.as_slice(),
                sv * sv,
            )
            .observes(V);
            self.apply(m, out);
        }
    }

    fn fuse_baro(&mut self, baro: &Baro, out: &mut Vec<Innovation>) {
        // The offset's start needs a pressure; a NaN one is left to the core to refuse.
        if self.first_baro.is_none() && baro.pressure_pa.is_finite() {
            self.first_baro = Some(*baro);
        }
        let Some(x) = self.x.as_ref() else { return };
        let model = Barometer {
            position: P,
            offset: BARO,
            origin_height_m: self.ctx.frame.origin.height_m,
        };
        let m = model.measurement(x.p.z, x.baro_offset_pa, baro, &self.ctx.sensors);
        self.apply(m, out);
    }

    fn fuse_mag(&mut self, mag: &Mag, out: &mut Vec<Innovation>) {
        // The heading's start needs a field; a NaN one is left to the core to refuse.
        if self.first_mag.is_none() && mag.field_b.iter().all(|v| v.is_finite()) {
            self.first_mag = Some(*mag);
        }
        let Some(x) = self.x.as_ref() else { return };
        if self.landed {
            // Standing still, every sample repeats the initial heading's geometry: the
            // first-order model's error (tan I · δθ²/2, ≈ 8 mrad at a 3.7° levelling error) is
            // then constant, and 500 repetitions would make the filter believe the heading–tilt
            // combination to 1.4 mrad (measured: attitude NEES 35 at lift-off). The
            // initialisation took one sample; fusion resumes in flight.
            return;
        }
        let m = match self.ctx.aiding {
            AidingSet::Thesis => {
                let c = x.q.to_rotation_matrix().into_inner();
                let p_att_n = c * self.ekf.block3(ATT, ATT) * c.transpose();
                let Some(m) = mag_heading_measurement(ATT, &x.q, &p_att_n, mag, &self.ctx.sensors) else {
                    return;
                };
                m
            }
            AidingSet::Full => mag_vector_measurement(ATT, &x.q, mag, &self.ctx.sensors),
            // The ground sets are a car's: its magnetometer sees the car.
            AidingSet::Ground | AidingSet::GroundNoOdometer => return,
        };
        self.apply(m, out);
    }
}

impl<const N: usize> Ins<N> {
    /// The odometer as a velocity aid along the car's axis (with its scale), and the car's
    /// constraint paced by it — the NavBus filter's aids, from the same functions.
    fn fuse_odometer(&mut self, odo: &Odometer, out: &mut Vec<Innovation>) {
        if !self.ctx.aiding.is_ground() {
            return;
        }
        let Some(x) = self.x.as_ref() else { return };
        match self
            .car
            .odometer(&CAR, &x.car(), odo, self.ctx.aiding, &self.ctx.sensors)
        {
            Err(record) => return self.ledger.refuse(record, out),
            Ok(Some(m)) => self.apply(m, out),
            Ok(None) => {}
        }
        if !self.car.constraint_due(self.t_ns) {
            return;
        }
        let Some(x) = self.x.as_ref() else { return };
        let m = nonholonomic_measurement(&CAR, &x.car(), self.t_ns, odo.seq);
        self.apply(m, out);
    }
}

impl<const N: usize> Ins<N> {
    fn predict_to(&mut self, t_ns: u64) {
        if t_ns <= self.t_ns {
            return;
        }
        if let Some(imu) = self.imu {
            let dt = (t_ns - self.t_ns) as f64 * 1e-9;
            match self.x.as_ref() {
                Some(x) if imu.t_valid_ns == self.t_ns => {
                    // Leaving the sample's time with everything valid there fused: the
                    // nominal state moves on, its covariance waits (`settle`).
                    self.snapshot = Some(Snapshot {
                        x: x.clone(),
                        p: None,
                        t_ns: self.t_ns,
                    });
                    self.x = Some(mechanise(x, &imu, self.ctx.gravity, dt));
                }
                _ => {
                    self.settle();
                    self.mechanise(imu, dt);
                }
            }
        }
        self.t_ns = t_ns;
    }

    fn fuse(&mut self, sample: &AnyMessage, out: &mut Vec<Innovation>) {
        self.freshness.saw(sample);
        match sample {
            AnyMessage::MotorCommand(c) => {
                // The landed flag selects the held prediction's Jacobian: computed with the
                // flag it was predicted under.
                let landed = c.landed != 0;
                if landed != self.landed {
                    self.settle();
                }
                self.landed = landed;
            }
            AnyMessage::Imu(imu) => {
                if imu.accel_b_mps2.iter().chain(&imu.gyro_b_radps).all(|v| v.is_finite()) {
                    self.reintegrate(imu);
                    self.imu = Some(*imu);
                    if self.ctx.aiding.is_ground() {
                        match self.x.as_ref() {
                            None => self.car.level_with(&imu.accel_b_mps2),
                            Some(x) => self.car.accelerated(
                                x.q * (v3(imu.accel_b_mps2) - x.ba) + Vector3::new(0.0, 0.0, self.ctx.gravity),
                            ),
                        }
                    }
                    if self.landed {
                        self.landed_aids(imu, out);
                    }
                } else {
                    self.settle();
                    let record = refused(
                        SensorRank::Imu as u32,
                        imu.t_valid_ns,
                        imu.seq,
                        VERDICT_REJECTED_NOT_FINITE,
                    );
                    self.ledger.refuse(record, out);
                }
            }
            AnyMessage::Gps(gps) => {
                self.settle();
                self.fuse_gps(gps, out)
            }
            AnyMessage::Baro(baro) => {
                self.settle();
                self.fuse_baro(baro, out)
            }
            AnyMessage::Mag(mag) => {
                self.settle();
                self.fuse_mag(mag, out)
            }
            AnyMessage::Odometer(odo) => {
                self.settle();
                self.fuse_odometer(odo, out)
            }
            _ => {}
        }
    }

    /// The estimate at the filter's time; a covariance still put off is computed on a copy of
    /// the core (a plain copy: the filter's configuration would be cloned on the heap).
    fn estimate(&self) -> Estimate {
        if let (Some(s), Some(imu), Some(x)) = (self.snapshot.as_ref(), self.imu, self.x.as_ref()) {
            if s.p.is_none() && s.t_ns < self.t_ns {
                let mut ekf = self.ekf.clone();
                self.propagate(&mut ekf, &s.x, x, &imu, (self.t_ns - s.t_ns) as f64 * 1e-9);
                return self.estimate_with(&ekf);
            }
        }
        self.estimate_with(&self.ekf)
    }

    fn estimate_with(&self, ekf: &Ekf<N>) -> Estimate {
        let mut e = Estimate {
            t_valid_ns: self.t_ns,
            status: self.ledger.status(self.status),
            landed: self.landed as u8,
            ..Default::default()
        };
        e.fresh_inputs = self.freshness.mask(self.t_ns);
        e.fused_count = self.ledger.fused;
        e.rejected_count = self.ledger.rejected;
        e.motor_omega_radps = [f64::NAN; 4];
        e.var_motor_omega = [f64::NAN; 4];
        e.param_value = [f64::NAN; 8];
        e.param_var = [f64::NAN; 8];
        e.param_id[0] = param::BARO_OFFSET;
        let Some(x) = self.x.as_ref() else {
            e.p_n_m = [f64::NAN; 3];
            e.q_nb = [f64::NAN; 4];
            return e;
        };
        let c_bn = x.q.to_rotation_matrix().into_inner().transpose();
        let v_b = c_bn * x.v;
        e.p_n_m = x.p.into();
        e.v_n_mps = x.v.into();
        e.v_b_mps = v_b.into();
        e.q_nb = to_wxyz(&x.q);
        e.omega_b_radps = self
            .imu
            .map(|i| (v3(i.gyro_b_radps) - x.bw).into())
            .unwrap_or([f64::NAN; 3]);
        e.accel_bias_b_mps2 = x.ba.into();
        e.gyro_bias_b_radps = x.bw.into();
        e.cov_p_n = ekf.upper_triangle(P);
        e.cov_v_n = ekf.upper_triangle(V);
        e.cov_att = ekf.upper_triangle(ATT);
        e.var_accel_bias = ekf.diagonal(BA);
        e.var_gyro_bias = ekf.diagonal(BW);
        e.param_value[0] = x.baro_offset_pa;
        e.param_var[0] = ekf.var(BARO.start);
        if N == N_GROUND {
            let params = [
                (param::ODOMETER_SCALE, x.odometer_scale, ODO.start),
                (param::MOUNT_PITCH, x.mount[0], MOUNT.start),
                (param::MOUNT_YAW, x.mount[1], MOUNT.start + 1),
                (param::GNSS_LATENCY, x.gnss_lag.position_s, LATENCY.start),
                (param::GNSS_VELOCITY_LATENCY, x.gnss_lag.velocity_s, LATENCY.start + 1),
            ];
            for (slot, (id, value, index)) in params.into_iter().enumerate() {
                e.param_id[slot + 1] = id;
                e.param_value[slot + 1] = value;
                e.param_var[slot + 1] = ekf.var(index);
            }
        }
        e.var_omega_b = ekf.diagonal(BW);
        e.var_v_b = body_velocity_variance(ekf, V, ATT, &c_bn, &v_b);
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::rotation::log_map;

    /// y ⊖ x: the error-state vector from x to y.
    fn local(y: &Nominal, x: &Nominal) -> SVector<f64, N> {
        let mut d = SVector::<f64, N>::zeros();
        d.fixed_rows_mut::<3>(P.start).copy_from(&(y.p - x.p));
        d.fixed_rows_mut::<3>(V.start).copy_from(&(y.v - x.v));
        d.fixed_rows_mut::<3>(ATT.start)
            .copy_from(&log_map(&(x.q.inverse() * y.q)));
        d.fixed_rows_mut::<3>(BA.start).copy_from(&(y.ba - x.ba));
        d.fixed_rows_mut::<3>(BW.start).copy_from(&(y.bw - x.bw));
        d[BARO.start] = y.baro_offset_pa - x.baro_offset_pa;
        d
    }

    /// Φ against central finite differences of the mechanisation at random states, the
    /// attitude error starting at exactly zero.
    #[test]
    fn transition_matches_finite_differences_of_the_mechanisation() {
        let states = [
            (UnitQuaternion::identity(), [0.0, 0.0, -9.81], [0.0; 3]),
            (
                UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
                [1.5, -0.7, -10.2],
                [0.4, -0.3, 0.8],
            ),
            (
                UnitQuaternion::from_euler_angles(-0.1, 0.5, -2.9),
                [-2.0, 3.0, -8.0],
                [-1.0, 0.2, 0.1],
            ),
        ];
        let dt = 0.01;
        for (q, f, w) in states {
            let x = Nominal {
                p: Vector3::new(5.0, -3.0, -20.0),
                v: Vector3::new(2.0, -1.0, 0.5),
                q,
                ba: Vector3::new(0.1, -0.2, 0.05),
                bw: Vector3::new(0.01, 0.0, -0.02),
                baro_offset_pa: 80.0,
                odometer_scale: 1.0,
                mount: [0.0, 0.0],
                gnss_lag: GnssLag::default(),
            };
            let imu = Imu {
                accel_b_mps2: f,
                gyro_b_radps: w,
                ..Default::default()
            };
            let phi = transition::<N>(&x, &imu, 9.81, None, dt);
            let base = mechanise(&x, &imu, 9.81, dt);
            let eps = 1e-6;
            for j in 0..N {
                let mut d = SVector::<f64, N>::zeros();
                d[j] = eps;
                let plus = local(&mechanise(&retract(&x, &d), &imu, 9.81, dt), &base);
                let minus = local(&mechanise(&retract(&x, &-d), &imu, 9.81, dt), &base);
                let column = (plus - minus) / (2.0 * eps);
                let err = (column - phi.column(j)).norm();
                // Φ is exp(F dt) to second order: the remainder is O(dt³ |F|³), ≈ 1e-5 here
                // against entries of order g·dt = 0.1; a sign or factor error is ≥ 1e-3.
                assert!(err < 5e-5, "column {j} ({}): {err:e}\n{column}\n{}", j, phi.column(j));
            }
        }
    }
}
