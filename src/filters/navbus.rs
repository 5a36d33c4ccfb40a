//! The FSVD for a ground vehicle whose inputs are unknown, "NavBus" (ch. 4.3, eq. 4.19–4.20,
//! docs/design.md, "Ground vehicle"). The vehicle model is a random walk of the body's specific
//! force and rate, so that every IMU sample is a measurement (fused one by one), as in the
//! quadrotor's FSVD:
//!
//!   ṗ_n = v_n,  v̇_n = C_nb a_b + g_n,  q̇ = ½ q ⊗ [0, ω_b],  ȧ_b = ω̇_b = 0 (random walks),
//!   ḃ_a = ḃ_ω = 0 (Gauss-Markov drift as the sensors model it),
//!
//! with the accelerometer measuring a_b + b_a and the gyroscope ω_b + b_ω, and the ground
//! aids of `ground` (GNSS position, speed/course, odometer, non-holonomic constraint).
//!
//! What is changed from the dissertation for real data (docs/design.md, "Ground vehicle"), on
//! purpose:
//! - position is local NED metres about the run's origin, not latitude/longitude in radians
//!   (P entries near 1e-14 rad² are numerically poor), converted with the one exact WGS84
//!   function every part uses (`LocalFrame`);
//! - attitude is a quaternion with a 3-D body-side tangent-space error, as in §8, instead of
//!   Euler angles (no singularity);
//! - Q is a density, discretised with each step's dt, so the IMU's rate (100 Hz simulated,
//!   104 Hz on the comma2k19 drive) needs no retuning; Table 5.6's Q for a_b, diag[6 1 1]
//!   (m/s²)², and for ω_b, diag[0.2 0.2 0.4] (rad/s)², are read as densities per second;
//! - the filter starts from the data, moving (`MovingStart`), with the biases' P0 from the
//!   sensors' initial-bias σ, not Table 5.6's calibrated P0;
//! - the odometer has a scale state, and the device's mounting in the car is estimated (two
//!   angles), since the odometer measures along the car's axis, not the device's.

use super::aiding::{linearisation_noise, ned_velocity_estimate, skew};
use super::aids::BaroAid;
use super::ekf::{mul, Block, Measurement};
use super::ground::*;
use super::shell::{Design, ErrorStateFilter, NavCore, Outcome, Shell, ATT, BA, BW, P, V};
use super::FilterContext;
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::*;
use crate::models::rotation::exp_map;
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

crate::error_state! {
    #[derive(Debug, Clone, Copy)]
    pub struct Nominal {
        nav: NavCore => NAV,
        /// The body's specific force and rate: the random-walk model's states.
        a: Vector3<f64> => A,
        w: Vector3<f64> => W,
        baro_offset_pa: f64 => BARO,
        car: CarParams => CAR_PARAMS,
    }
}
crate::nav_state!(Nominal, core nav, car => CAR_PARAMS);
const N: usize = CAR_PARAMS.end();
const _: () = assert!(N == 27);

/// Random-walk densities of the body's specific force, (m/s²)²/s (Table 5.6 as a density).
const SPECIFIC_FORCE_DENSITY: [f64; 3] = [6.0, 1.0, 1.0];
/// Random-walk densities of the body rate, (rad/s)²/s (Table 5.6 as a density).
const BODY_RATE_DENSITY: [f64; 3] = [0.2, 0.2, 0.4];

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// The nominal state after dt: the specific force turned with the mid-step attitude.
fn propagate(x: &Nominal, gravity: f64, dt: f64) -> Nominal {
    let q_mid = UnitQuaternion::from_quaternion(x.nav.q.quaternion() * exp_map(&(x.w * (0.5 * dt))));
    let a_n = q_mid * x.a + Vector3::new(0.0, 0.0, gravity);
    Nominal {
        nav: NavCore {
            p: x.nav.p + x.nav.v * dt + a_n * (0.5 * dt * dt),
            v: x.nav.v + a_n * dt,
            q: UnitQuaternion::from_quaternion(x.nav.q.quaternion() * exp_map(&(x.w * dt))),
            ..x.nav
        },
        ..*x
    }
}

/// Φ = exp(F dt) to second order with δṗ = δv, δv̇ = −C_nb [a]× δθ + C_nb δa,
/// δθ̇ = −[ω]× δθ + δω, everything else constant (C_nb at mid-step, as `propagate` takes it).
fn transition(x: &Nominal, dt: f64) -> SMatrix<f64, N, N> {
    let c_nb = UnitQuaternion::from_quaternion(x.nav.q.quaternion() * exp_map(&(x.w * (0.5 * dt))))
        .to_rotation_matrix()
        .into_inner();
    let mut f = SMatrix::<f64, N, N>::zeros();
    f.fixed_view_mut::<3, 3>(P.start, V.start)
        .copy_from(&Matrix3::identity());
    f.fixed_view_mut::<3, 3>(V.start, ATT.start)
        .copy_from(&(-c_nb * skew(&x.a)));
    f.fixed_view_mut::<3, 3>(V.start, A.start).copy_from(&c_nb);
    f.fixed_view_mut::<3, 3>(ATT.start, ATT.start).copy_from(&(-skew(&x.w)));
    f.fixed_view_mut::<3, 3>(ATT.start, W.start)
        .copy_from(&Matrix3::identity());
    SMatrix::<f64, N, N>::identity() + f * dt + mul(&f, &f) * (0.5 * dt * dt)
}

/// The NavBus design: the random-walk prediction, the IMU as a measurement and the car aids.
#[derive(Clone, Default)]
pub struct RandomWalk {
    /// The levelling before the start, the GNSS, odometer and constraint.
    car: CarAiding,
    last_gyro: Option<Vector3<f64>>,
    baro: BaroAid,
}

pub type NavBus = ErrorStateFilter<RandomWalk, N>;

pub fn new(ctx: &FilterContext) -> NavBus {
    ErrorStateFilter::new("navbus", ctx, RandomWalk::default())
}

impl RandomWalk {
    /// Starts at a fix of a moving car once the IMU has been seen (`MovingStart`); a and ω
    /// start at the mean specific force and the last rate, which share the biases' errors.
    fn initialise(&mut self, sh: &mut Shell<Nominal, N>, gps: &Gps) {
        let Some(gyro) = self.last_gyro else { return };
        let s = &sh.ctx.sensors;
        let Some(start) = self.car.start(&sh.ctx.frame, gps, self.baro.first(), s) else {
            return;
        };
        let mut p0 = SMatrix::<f64, N, N>::zeros();
        start.initial_covariance(&mut p0, P, (BA, BW), &Nominal::CAR, s);
        let (ba_var, bw_var) = (
            s.imu.accel.initial_bias_sigma.powi(2),
            s.imu.gyro.initial_bias_sigma.powi(2),
        );
        for i in 0..3 {
            p0[(A.start + i, A.start + i)] = ba_var + s.imu.accel.noise.powi(2) + START_DYNAMICS_MPS2.powi(2);
            p0[(W.start + i, W.start + i)] = bw_var + s.imu.gyro.noise.powi(2);
            // a = f̃ − b_a − n: the start's a errs by minus the bias error.
            p0[(A.start + i, BA.start + i)] = -ba_var;
            p0[(BA.start + i, A.start + i)] = -ba_var;
            p0[(W.start + i, BW.start + i)] = -bw_var;
            p0[(BW.start + i, W.start + i)] = -bw_var;
        }
        // The start's a = f̄ errs by −(b_a + n̄), the levelled tilt by −L (b_a + d + n̄).
        let p_att_a = start.levelling * (ba_var + start.mean_noise_var);
        p0.fixed_view_mut::<3, 3>(ATT.start, A.start).copy_from(&p_att_a);
        p0.fixed_view_mut::<3, 3>(A.start, ATT.start)
            .copy_from(&p_att_a.transpose());
        p0[(BARO.start, BARO.start)] = start.baro_offset_var;
        let x = Nominal {
            nav: start.nav_core(),
            a: start.mean_accel_b,
            w: gyro,
            baro_offset_pa: start.baro_offset_pa,
            car: CarParams::prior(s),
        };
        sh.start(x, p0);
    }

    /// One inertial axis set as a measurement: z = state + bias.
    ///
    /// Its noise is the sensor's σ, inflated per axis where the innovation is beyond two of
    /// its predicted σ (R ← R·ν²/(4S)): a car's IMU sees road bumps — 1.4 to 2.4 m/s² of
    /// vibration for half a second on the comma2k19 drive, against 0.3–0.6 elsewhere — and
    /// taking them at the nominal σ lets the velocity aids' correlation turn them into
    /// attitude (measured: 4° of heading within 2 s at a bump, inside a GNSS outage).
    fn inertial(
        sh: &Shell<Nominal, N>,
        imu: &Imu,
        z: [f64; 3],
        predicted: Vector3<f64>,
        (state, bias): (Block, Block),
        sigma: f64,
    ) -> Measurement<N> {
        let mut m = Measurement::new(
            SensorRank::Imu as u32,
            imu.seq,
            sh.t_ns,
            &z,
            predicted.as_slice(),
            sigma * sigma,
        )
        .observes(state);
        let p = sh.ekf.p();
        for i in 0..3 {
            m.h[(i, bias.start + i)] = 1.0;
            let (a, b) = (state.start + i, bias.start + i);
            let s = p[(a, a)] + p[(b, b)] + 2.0 * p[(a, b)] + m.r[i];
            m.r[i] *= (m.innovation[i] * m.innovation[i] / (4.0 * s)).max(1.0);
        }
        m
    }

    fn fuse_imu(&mut self, sh: &mut Shell<Nominal, N>, imu: &Imu, out: &mut Vec<Innovation>) -> Outcome {
        if !imu.accel_b_mps2.iter().chain(&imu.gyro_b_radps).all(|v| v.is_finite()) {
            sh.refuse_not_finite(SensorRank::Imu, imu.t_valid_ns, imu.seq, out);
            return Outcome::default();
        }
        self.last_gyro = Some(v3(imu.gyro_b_radps));
        let Some(x) = sh.x.as_ref() else {
            self.car.level_with(&imu.accel_b_mps2);
            return Outcome::default();
        };
        let (accel_sigma, gyro_sigma) = (sh.ctx.sensors.imu.accel.noise, sh.ctx.sensors.imu.gyro.noise);
        // Not gated: the IMU is the random-walk model's only news of a manoeuvre (a bump, a
        // swerve); a rejected sample makes the filter coast on a stale rate and the next
        // accepted one jump (measured on the comma2k19 drive: 11° of heading in one step 38 s
        // in, inside a GNSS outage). The INS, too, takes every finite sample as its input.
        let m = Self::inertial(sh, imu, imu.accel_b_mps2, x.a + x.nav.ba, (A, BA), accel_sigma);
        let mut outcome = sh.apply_gated(m, false, out);
        let Some(x) = sh.x.as_ref() else { return outcome };
        let m = Self::inertial(sh, imu, imu.gyro_b_radps, x.w + x.nav.bw, (W, BW), gyro_sigma);
        outcome |= sh.apply_gated(m, false, out);
        outcome
    }
}

impl Design<N> for RandomWalk {
    type State = Nominal;

    fn predict(&mut self, sh: &mut Shell<Nominal, N>, t_ns: u64) {
        let dt = (t_ns - sh.t_ns) as f64 * 1e-9;
        let Some(x) = sh.x.as_mut() else { return };
        let g = sh.ctx.gravity;
        let phi = transition(x, dt);
        *x = propagate(x, g, dt);
        let s = &sh.ctx.sensors.imu;
        let mut q = SMatrix::<f64, N, N>::zeros();
        let nl = linearisation_noise(&sh.ekf.block3(ATT, ATT), &x.nav.q, g);
        for i in 0..3 {
            q[(A.start + i, A.start + i)] = SPECIFIC_FORCE_DENSITY[i] * dt;
            q[(W.start + i, W.start + i)] = BODY_RATE_DENSITY[i] * dt;
            q[(BA.start + i, BA.start + i)] = s.accel.drift_density.powi(2) * dt;
            q[(BW.start + i, BW.start + i)] = s.gyro.drift_density.powi(2) * dt;
            // Floor: position takes a trace of discretisation error (documented, tiny).
            q[(P.start + i, P.start + i)] = 1e-8 * dt;
            q[(V.start + i, V.start + i)] = nl * dt;
        }
        sh.ekf.propagate(&phi, &q);
    }

    fn fuse(&mut self, sh: &mut Shell<Nominal, N>, sample: &AnyMessage, out: &mut Vec<Innovation>) -> Outcome {
        match sample {
            AnyMessage::Imu(imu) => self.fuse_imu(sh, imu, out),
            AnyMessage::Gps(gps) if sh.x.is_none() => {
                self.initialise(sh, gps);
                Outcome::default()
            }
            AnyMessage::Gps(gps) => {
                let g = sh.ctx.gravity;
                self.car.fuse_gnss(sh, gps, out, |x, _| {
                    x.map(|x| x.nav.q * x.a + Vector3::new(0.0, 0.0, g))
                })
            }
            AnyMessage::Baro(baro) => self.baro.fuse(sh, baro, out),
            AnyMessage::Odometer(odo) => self.car.fuse_odometer(sh, odo, out),
            AnyMessage::Mag(mag) => self.car.fuse_mag(sh, mag, out),
            // Motor commands and rotor speeds are the quadrotor's.
            _ => Outcome::default(),
        }
    }

    fn waiting(&self, _sh: &Shell<Nominal, N>) -> String {
        if self.last_gyro.is_none() {
            return "no IMU sample yet".to_string();
        }
        self.car.waiting()
    }

    fn reset(&mut self) {
        self.car = CarAiding::default();
    }

    fn estimate(&self, sh: &Shell<Nominal, N>) -> Estimate {
        let mut e = sh.estimate(&sh.ekf, sh.ledger.status(sh.status));
        e.motor_omega_radps = [f64::NAN; 4];
        e.var_motor_omega = [f64::NAN; 4];
        publish_car_params(&mut e, &sh.ekf, &Nominal::CAR, sh.x.as_ref().map(|x| &x.car));
        let Some(x) = sh.x.as_ref() else { return e };
        ned_velocity_estimate(&mut e, &sh.ekf, V, ATT, &x.nav.v, &x.nav.q);
        e.omega_b_radps = x.w.into();
        e.var_omega_b = sh.ekf.diagonal(W);
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::state::ErrorState;
    use crate::filters::Filter;
    use nalgebra::SVector;

    /// A NaN barometer sample or a fix without a position before the start neither starts
    /// the filter nor poisons it: the next good fix starts it with a finite state.
    #[test]
    fn bad_samples_before_the_start_are_not_taken_for_it() {
        let cfg = crate::config::RunConfig::builtin("reference-flight-v1").expect("built-in");
        let ctx = crate::filters::filter_context(&cfg, crate::filters::AidingSet::Ground);
        let mut f = new(&ctx);
        let mut out = Vec::new();
        let imu = Imu {
            t_valid_ns: 10_000_000,
            accel_b_mps2: [0.0, 0.0, -9.81],
            gyro_b_radps: [0.0; 3],
            ..Default::default()
        };
        let baro = |t_valid_ns: u64, pressure_pa: f64| Baro {
            t_valid_ns,
            pressure_pa,
            ..Default::default()
        };
        let fix = |t_valid_ns: u64, lat_deg: f64| Gps {
            t_valid_ns,
            lat_deg,
            lon_deg: cfg.scenario.origin.lon_deg,
            height_m: cfg.scenario.origin.height_m,
            vel_n_mps: [10.0, 0.0, 0.0],
            flags: GPS_FLAG_VELOCITY,
            std_horizontal_m: f64::NAN,
            std_vertical_m: f64::NAN,
            std_velocity_mps: f64::NAN,
            ..Default::default()
        };
        let o = &cfg.scenario.origin;
        let good_pressure = crate::models::atmosphere::isa_pressure(o.height_m);
        let steps = [
            AnyMessage::Imu(imu),
            AnyMessage::Baro(baro(20_000_000, f64::NAN)),
            AnyMessage::Gps(fix(30_000_000, f64::NAN)),
            AnyMessage::Baro(baro(40_000_000, good_pressure)),
        ];
        for m in &steps {
            f.predict_to(m.t_valid_ns());
            f.fuse(m, &mut out);
        }
        assert_eq!(f.estimate().status, STATUS_INITIALISING, "a NaN fix is no start");
        let good = AnyMessage::Gps(fix(50_000_000, o.lat_deg));
        f.predict_to(good.t_valid_ns());
        f.fuse(&good, &mut out);
        let e = f.estimate();
        assert_eq!(e.status, STATUS_VALID);
        assert!(
            e.p_n_m.iter().chain(&e.param_value[..5]).all(|v| v.is_finite()),
            "{e:?}"
        );
        assert!(
            e.param_value[0].abs() < 1.0,
            "offset from the good sample: {}",
            e.param_value[0]
        );
    }

    /// Φ against central finite differences of the propagation at turning, accelerating states.
    #[test]
    fn transition_matches_finite_differences_of_the_propagation() {
        let dt = 0.01;
        for (q, a, w) in [
            (UnitQuaternion::identity(), [0.0, 0.0, -9.81], [0.0; 3]),
            (
                UnitQuaternion::from_euler_angles(0.05, -0.07, 1.3),
                [1.5, 2.0, -9.9],
                [0.02, -0.01, 0.3],
            ),
            (
                UnitQuaternion::from_euler_angles(-0.1, 0.2, -2.9),
                [-3.0, -1.0, -9.0],
                [-0.1, 0.2, -0.5],
            ),
        ] {
            let x = Nominal {
                nav: NavCore {
                    p: Vector3::new(100.0, -30.0, 2.0),
                    v: Vector3::new(15.0, -4.0, 0.2),
                    q,
                    ba: Vector3::new(0.1, -0.2, 0.05),
                    bw: Vector3::new(0.01, 0.0, -0.02),
                },
                a: v3(a),
                w: v3(w),
                baro_offset_pa: 50.0,
                car: CarParams {
                    odometer_scale: 0.99,
                    mount: [-0.066, 0.016],
                    gnss_lag: GnssLag {
                        position_s: 0.07,
                        velocity_s: 0.15,
                    },
                },
            };
            let phi = transition(&x, dt);
            let base = propagate(&x, 9.81, dt);
            let eps = 1e-6;
            for j in 0..N {
                let mut d = SVector::<f64, N>::zeros();
                d[j] = eps;
                let plus = propagate(&x.boxplus(&d), 9.81, dt).boxminus::<N>(&base);
                let minus = propagate(&x.boxplus(&-d), 9.81, dt).boxminus::<N>(&base);
                let column = (plus - minus) / (2.0 * eps);
                let err = (column - phi.column(j)).norm();
                // Second order in dt: the remainder is O(dt³ |F|³); a sign error is ≥ 1e-3.
                assert!(err < 5e-5, "column {j}: {err:e}\n{column}\n{}", phi.column(j));
            }
        }
    }
}
