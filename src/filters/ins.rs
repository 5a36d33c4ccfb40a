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
use super::aids::{fuse_at_rest, fuse_gnss, BaroAid, MagAid};
use super::ekf::Ekf;
use super::ground::*;
use super::shell::{Design, ErrorStateFilter, NavCore, Outcome, Shell, ATT, BA, BW, P, V};
use super::{Filter, FilterContext};
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::*;
use crate::models::rotation::exp_map;
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

crate::error_state! {
    #[derive(Debug, Clone, Copy)]
    pub struct Nominal {
        nav: NavCore => NAV,
        baro_offset_pa: f64 => BARO,
        /// On a car (the ground aiding sets); held in flight.
        car: CarParams => CAR_PARAMS,
    }
}
crate::nav_state!(Nominal, core nav, car => CAR_PARAMS);
const N: usize = BARO.end();
const _: () = assert!(N == 16);
const N_GROUND: usize = CAR_PARAMS.end();

/// The INS/GPS: an error state of `N` in flight, `N_GROUND` on a car (the ground sets).
pub fn new(ctx: &FilterContext) -> Box<dyn Filter> {
    if ctx.aiding.is_ground() {
        Box::new(ErrorStateFilter::new("ins", ctx, Strapdown::<N_GROUND>::new(ctx)))
    } else {
        Box::new(ErrorStateFilter::new("ins", ctx, Strapdown::<N>::new(ctx)))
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

/// The INS/GPS design: the strapdown prediction from the held IMU sample and its aids.
#[derive(Clone)]
pub struct Strapdown<const N: usize> {
    /// The last finite IMU sample, held as the mechanisation's input.
    imu: Option<Imu>,
    snapshot: Option<Snapshot<N>>,
    imu_period_s: f64,
    landed: bool,
    /// The attitude the filter initialised with: the linearisation point while landed.
    rest_attitude: Option<UnitQuaternion<f64>>,
    baro: BaroAid,
    mag: MagAid,
    /// A car's levelling before its start, its GNSS, odometer and constraint (ground sets).
    car: CarAiding,
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// The nominal state after `dt` with the IMU sample held: v̇_n = C_nb (f̃ − b_a) + g_n,
/// q̇ = ½ q ⊗ [0, ω̃ − b_ω], ṗ_n = v_n. The specific force is rotated with the mid-step
/// attitude, which makes the step second order and exactly the map `transition` linearises.
fn mechanise(x: &Nominal, imu: &Imu, gravity: f64, dt: f64) -> Nominal {
    let f = v3(imu.accel_b_mps2) - x.nav.ba;
    let w = v3(imu.gyro_b_radps) - x.nav.bw;
    let q_mid = UnitQuaternion::from_quaternion(x.nav.q.quaternion() * exp_map(&(w * (0.5 * dt))));
    let a_n = q_mid * f + Vector3::new(0.0, 0.0, gravity);
    Nominal {
        nav: NavCore {
            p: x.nav.p + x.nav.v * dt + a_n * (0.5 * dt * dt),
            v: x.nav.v + a_n * dt,
            q: UnitQuaternion::from_quaternion(x.nav.q.quaternion() * exp_map(&(w * dt))),
            ..x.nav
        },
        ..*x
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
        None => (v3(imu.accel_b_mps2) - x.nav.ba, v3(imu.gyro_b_radps) - x.nav.bw),
    };
    let c_nb = UnitQuaternion::from_quaternion(x.nav.q.quaternion() * exp_map(&(w * (0.5 * dt))))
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

impl<const N: usize> Strapdown<N> {
    fn new(ctx: &FilterContext) -> Self {
        Self {
            imu: None,
            snapshot: None,
            imu_period_s: 1.0 / ctx.sensors.imu.rate_hz,
            // A car has no motor commands to say it landed: it starts moving.
            landed: !ctx.aiding.is_ground(),
            rest_attitude: None,
            baro: BaroAid::default(),
            mag: MagAid::default(),
            car: CarAiding::default(),
        }
    }

    /// Initialises at the first GPS fix once an IMU, a magnetometer and a barometer sample
    /// are in (docs/design.md, "Filters"): position from the fix and the known start height,
    /// the barometer's offset from its first sample there, attitude from levelling and
    /// magnetometer heading, velocity zero while landed, biases zero with P0 from the sensors'
    /// initial-bias σ — the levelling error is that bias seen through g, so tilt and horizontal
    /// accelerometer bias start correlated.
    fn initialise(&mut self, sh: &mut Shell<Nominal, N>, gps: &Gps) {
        let (Some(imu), Some(mag), Some(baro)) = (self.imu, self.mag.first(), self.baro.first()) else {
            return;
        };
        let s = &sh.ctx.sensors;
        let (p_gps, sigma) = gps_position_n(&sh.ctx.frame, gps, s);
        // A fix without a position is no start; the next one may be.
        if !p_gps.iter().all(|c| c.is_finite()) {
            return;
        }
        let (baro_offset_pa, baro_offset_var) = initial_baro_offset(baro, sh.ctx.frame.origin.height_m, s);
        let init = initial_attitude_with_covariance(&v3(imu.accel_b_mps2), &v3(mag.field_b), s);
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
        let x = Nominal {
            nav: NavCore {
                p: Vector3::new(p_gps.x, p_gps.y, 0.0),
                v: Vector3::zeros(),
                q: init.q_nb,
                ba: Vector3::zeros(),
                bw: Vector3::zeros(),
            },
            baro_offset_pa,
            car: CarParams::default(),
        };
        sh.start(x, p0);
    }

    /// A car's start at a fix of the moving vehicle (`MovingStart`), the same as the NavBus
    /// filter's: biases zero with the sensors' initial-bias σ, the barometer's offset (where
    /// there is one) from its first sample at the fix's height.
    fn initialise_moving(&mut self, sh: &mut Shell<Nominal, N>, gps: &Gps) {
        if self.imu.is_none() {
            return;
        }
        let s = &sh.ctx.sensors;
        let Some(start) = self.car.start(&sh.ctx.frame, gps, self.baro.first(), s) else {
            return;
        };
        let mut p0 = SMatrix::<f64, N, N>::zeros();
        start.initial_covariance(&mut p0, P, (BA, BW), &Nominal::CAR, s);
        p0[(BARO.start, BARO.start)] = start.baro_offset_var;
        let x = Nominal {
            nav: start.nav_core(),
            baro_offset_pa: start.baro_offset_pa,
            car: CarParams::prior(s),
        };
        sh.start(x, p0);
    }

    /// Strapdown mechanisation over `dt` with an IMU sample held, and covariance propagation.
    fn mechanise(&self, sh: &mut Shell<Nominal, N>, imu: Imu, dt: f64) {
        let Some(x) = sh.x.as_ref() else {
            return;
        };
        let after = mechanise(x, &imu, sh.ctx.gravity, dt);
        self.propagate(&sh.ctx, &mut sh.ekf, x, &after, &imu, dt);
        sh.x = Some(after);
    }

    /// P over `dt` from the nominal state `before` to `after` with an IMU sample held.
    fn propagate(&self, ctx: &FilterContext, ekf: &mut Ekf<N>, before: &Nominal, after: &Nominal, imu: &Imu, dt: f64) {
        let g = ctx.gravity;
        let rest = self.rest_attitude.filter(|_| self.landed);
        let phi = transition::<N>(before, imu, g, rest.as_ref(), dt);
        let s = &ctx.sensors.imu;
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
        let nl = linearisation_noise(&ekf.block3(ATT, ATT), &after.nav.q, g) * dt;
        for i in 0..3 {
            q[(V.start + i, V.start + i)] += nl;
        }
        ekf.propagate(&phi, &q);
    }

    /// Computes the held prediction's covariance where it was put off: before anything reads
    /// or changes the covariance, or the held prediction goes on past this interval.
    fn settle(&mut self, sh: &mut Shell<Nominal, N>) {
        let (Some(snapshot), Some(imu), Some(x)) = (self.snapshot.as_mut(), self.imu, sh.x.as_ref()) else {
            return;
        };
        if snapshot.p.is_some() {
            return;
        }
        snapshot.p = Some(*sh.ekf.p());
        let before = snapshot.x.clone();
        let dt = (sh.t_ns - snapshot.t_ns) as f64 * 1e-9;
        self.propagate(&sh.ctx, &mut sh.ekf, &before, x, &imu, dt);
    }

    /// Redoes the interval since the last IMU sample with the mean of it and `next`.
    fn reintegrate(&mut self, sh: &mut Shell<Nominal, N>, next: &Imu) {
        let (Some(snapshot), Some(prev)) = (self.snapshot.take(), self.imu) else {
            return;
        };
        let Snapshot { x, p, t_ns: t0 } = snapshot;
        if t0 >= sh.t_ns {
            return;
        }
        let mean = |a: [f64; 3], b: [f64; 3]| std::array::from_fn(|i| 0.5 * (a[i] + b[i]));
        let averaged = Imu {
            accel_b_mps2: mean(prev.accel_b_mps2, next.accel_b_mps2),
            gyro_b_radps: mean(prev.gyro_b_radps, next.gyro_b_radps),
            ..prev
        };
        sh.x = Some(x);
        if let Some(p) = p {
            *sh.ekf.p_mut() = p;
        }
        self.mechanise(sh, averaged, (sh.t_ns - t0) as f64 * 1e-9);
    }

    fn fuse_imu(&mut self, sh: &mut Shell<Nominal, N>, imu: &Imu, out: &mut Vec<Innovation>) -> Outcome {
        if !imu.accel_b_mps2.iter().chain(&imu.gyro_b_radps).all(|v| v.is_finite()) {
            self.settle(sh);
            sh.refuse_not_finite(SensorRank::Imu, imu.t_valid_ns, imu.seq, out);
            return Outcome::default();
        }
        self.reintegrate(sh, imu);
        self.imu = Some(*imu);
        if sh.ctx.aiding.is_ground() {
            match sh.x.as_ref() {
                None => self.car.level_with(&imu.accel_b_mps2),
                Some(x) => self
                    .car
                    .accelerated(x.nav.q * (v3(imu.accel_b_mps2) - x.nav.ba) + Vector3::new(0.0, 0.0, sh.ctx.gravity)),
            }
        }
        if self.landed {
            return fuse_at_rest(sh, imu, out);
        }
        Outcome::default()
    }

    fn fuse_gps(&mut self, sh: &mut Shell<Nominal, N>, gps: &Gps, out: &mut Vec<Innovation>) -> Outcome {
        match (sh.x.is_some(), sh.ctx.aiding.is_ground()) {
            (false, false) => self.initialise(sh, gps),
            (false, true) => self.initialise_moving(sh, gps),
            (true, false) => return fuse_gnss(sh, gps, out),
            (true, true) => return self.car.fuse_gnss(sh, gps, out, |_, car| car.acceleration_since_fix()),
        }
        Outcome::default()
    }
}

impl<const N: usize> Design<N> for Strapdown<N> {
    type State = Nominal;

    fn predict(&mut self, sh: &mut Shell<Nominal, N>, t_ns: u64) {
        let Some(imu) = self.imu else { return };
        let dt = (t_ns - sh.t_ns) as f64 * 1e-9;
        match sh.x.as_ref() {
            Some(x) if imu.t_valid_ns == sh.t_ns => {
                // Leaving the sample's time with everything valid there fused: the nominal
                // state moves on, its covariance waits (`settle`).
                self.snapshot = Some(Snapshot {
                    x: x.clone(),
                    p: None,
                    t_ns: sh.t_ns,
                });
                sh.x = Some(mechanise(x, &imu, sh.ctx.gravity, dt));
            }
            _ => {
                self.settle(sh);
                self.mechanise(sh, imu, dt);
            }
        }
    }

    fn fuse(&mut self, sh: &mut Shell<Nominal, N>, sample: &AnyMessage, out: &mut Vec<Innovation>) -> Outcome {
        // Anything read or fused but the IMU needs the held prediction's covariance.
        if matches!(
            sample,
            AnyMessage::Gps(_) | AnyMessage::Baro(_) | AnyMessage::Mag(_) | AnyMessage::Odometer(_)
        ) {
            self.settle(sh);
        }
        let outcome = match sample {
            AnyMessage::MotorCommand(c) => {
                // The landed flag selects the held prediction's Jacobian: computed with the
                // flag it was predicted under.
                let landed = c.landed != 0;
                if landed != self.landed {
                    self.settle(sh);
                }
                self.landed = landed;
                Outcome::default()
            }
            AnyMessage::Imu(imu) => self.fuse_imu(sh, imu, out),
            AnyMessage::Gps(gps) => self.fuse_gps(sh, gps, out),
            AnyMessage::Baro(baro) => self.baro.fuse(sh, baro, out),
            // Standing still, every sample repeats the initial heading's geometry: the
            // first-order model's error (tan I · δθ²/2, ≈ 8 mrad at a 3.7° levelling error) is
            // then constant, and 500 repetitions would make the filter believe the heading–tilt
            // combination to 1.4 mrad (measured: attitude NEES 35 at lift-off). The
            // initialisation took one sample; fusion resumes in flight.
            AnyMessage::Mag(mag) if self.landed => {
                self.mag.saw(mag);
                Outcome::default()
            }
            AnyMessage::Mag(mag) => self.mag.fuse(sh, mag, out),
            AnyMessage::Odometer(odo) if sh.ctx.aiding.is_ground() => self.car.fuse_odometer(sh, odo, out),
            _ => Outcome::default(),
        };
        // A fusion inside the interval ends the chance to re-integrate it.
        if outcome.fused && self.snapshot.as_ref().is_some_and(|s| s.t_ns < sh.t_ns) {
            self.snapshot = None;
        }
        outcome
    }

    fn reset(&mut self) {
        self.snapshot = None;
        self.car = CarAiding::default();
    }

    /// The estimate at the filter's time; a covariance still put off is computed on a copy of
    /// the core.
    fn estimate(&self, sh: &Shell<Nominal, N>) -> Estimate {
        if let (Some(s), Some(imu), Some(x)) = (self.snapshot.as_ref(), self.imu, sh.x.as_ref()) {
            if s.p.is_none() && s.t_ns < sh.t_ns {
                let mut ekf = sh.ekf.clone();
                self.propagate(&sh.ctx, &mut ekf, &s.x, x, &imu, (sh.t_ns - s.t_ns) as f64 * 1e-9);
                return self.estimate_with(sh, &ekf);
            }
        }
        self.estimate_with(sh, &sh.ekf)
    }
}

impl<const N: usize> Strapdown<N> {
    fn estimate_with(&self, sh: &Shell<Nominal, N>, ekf: &Ekf<N>) -> Estimate {
        let mut e = sh.estimate(ekf, sh.ledger.status(sh.status));
        e.landed = self.landed as u8;
        e.motor_omega_radps = [f64::NAN; 4];
        e.var_motor_omega = [f64::NAN; 4];
        let Some(x) = sh.x.as_ref() else { return e };
        ned_velocity_estimate(&mut e, ekf, V, ATT, &x.nav.v, &x.nav.q);
        e.omega_b_radps = self
            .imu
            .map(|i| (v3(i.gyro_b_radps) - x.nav.bw).into())
            .unwrap_or([f64::NAN; 3]);
        e.var_omega_b = ekf.diagonal(BW);
        if N == N_GROUND {
            publish_car_params(&mut e, ekf, &Nominal::CAR, Some(&x.car));
        }
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::state::ErrorState;
    use nalgebra::SVector;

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
                nav: NavCore {
                    p: Vector3::new(5.0, -3.0, -20.0),
                    v: Vector3::new(2.0, -1.0, 0.5),
                    q,
                    ba: Vector3::new(0.1, -0.2, 0.05),
                    bw: Vector3::new(0.01, 0.0, -0.02),
                },
                baro_offset_pa: 80.0,
                car: CarParams::default(),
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
                let plus = mechanise(&x.boxplus(&d), &imu, 9.81, dt).boxminus::<N>(&base);
                let minus = mechanise(&x.boxplus(&-d), &imu, 9.81, dt).boxminus::<N>(&base);
                let column = (plus - minus) / (2.0 * eps);
                let err = (column - phi.column(j)).norm();
                // Φ is exp(F dt) to second order: the remainder is O(dt³ |F|³), ≈ 1e-5 here
                // against entries of order g·dt = 0.1; a sign or factor error is ≥ 1e-3.
                assert!(err < 5e-5, "column {j} ({}): {err:e}\n{column}\n{}", j, phi.column(j));
            }
        }
    }
}
