//! The INS/GPS baseline (ch. 2.1–2.2, docs/design.md, "Filters"): the strapdown prediction
//! with the IMU as input (`strapdown`), an error-state EKF over [δp_n, δv_n, δθ, δb_a, δb_ω]
//! (15) and the barometer's weather offset (Pa) as a 16th state shared in form with the FSVD,
//! and the aids of the chosen set. Done right where the dissertation is not: the
//! mechanisation is v̇_n = C_nb (f̃ − b_a) + g_n with gravity pointing down (+z in NED), and
//! the attitude error is body-side, q = q̂ ⊗ Exp(δθ).

use super::aiding::*;
use super::aids::{fuse_at_rest, fuse_gnss, BaroAid, ImuInterval, MagAid};
use super::ground::*;
use super::shell::{Design, ErrorStateFilter, NavCore, Outcome, Shell, ATT, BA, BW, P, V};
use super::strapdown::{standing_start, Strapdown};
use super::{Filter, FilterContext};
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::*;
use nalgebra::SMatrix;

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
        Box::new(ErrorStateFilter::new("ins", ctx, InsGps::<N_GROUND>::new(ctx)))
    } else {
        Box::new(ErrorStateFilter::new("ins", ctx, InsGps::<N>::new(ctx)))
    }
}

/// The INS/GPS design: the strapdown prediction and its aids.
#[derive(Clone)]
pub struct InsGps<const N: usize> {
    strapdown: Strapdown<Nominal, N>,
    baro: BaroAid,
    mag: MagAid,
    /// A car's levelling before its start, its GNSS, odometer and constraint (ground sets).
    car: CarAiding,
}

impl<const N: usize> InsGps<N> {
    fn new(ctx: &FilterContext) -> Self {
        Self {
            // A car has no motor commands to say it landed: it starts moving.
            strapdown: Strapdown::new(ctx, !ctx.aiding.is_ground()),
            baro: BaroAid::default(),
            mag: MagAid::default(),
            car: CarAiding::default(),
        }
    }

    /// Starts standing at the first fix once an IMU, a magnetometer and a barometer sample
    /// are in (`strapdown::standing_start`).
    fn start_standing(&mut self, sh: &mut Shell<Nominal, N>, gps: &Gps) {
        let (Some(imu), Some(mag), Some(baro)) = (self.strapdown.imu(), self.mag.first(), self.baro.first()) else {
            return;
        };
        let Some(start) = standing_start::<N>(&sh.ctx, gps, imu, mag, baro, BARO) else {
            return;
        };
        self.strapdown.started_at_rest(start.nav.q);
        let x = Nominal {
            nav: start.nav,
            baro_offset_pa: start.baro_offset_pa,
            car: CarParams::default(),
        };
        sh.start(x, start.p0);
    }

    /// A car's start at a fix of the moving vehicle (`MovingStart`), the same as the NavBus
    /// filter's: biases zero with the sensors' initial-bias σ, the barometer's offset (where
    /// there is one) from its first sample at the fix's height.
    fn start_moving(&mut self, sh: &mut Shell<Nominal, N>, gps: &Gps) {
        let s = &sh.ctx.sensors;
        let Some(start) = self.car.start(&sh.ctx.frame, gps, self.baro.first(), s) else {
            return;
        };
        if self.strapdown.imu().is_none() {
            return;
        }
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

    fn fuse_imu(&mut self, sh: &mut Shell<Nominal, N>, imu: &Imu, out: &mut Vec<Innovation>) -> Outcome {
        if !imu.accel_b_mps2.iter().chain(&imu.gyro_b_radps).all(|v| v.is_finite()) {
            self.strapdown.settle(sh);
            sh.refuse_not_finite(SensorRank::Imu, imu.t_valid_ns, imu.seq, out);
            return Outcome::default();
        }
        let closed = self.strapdown.take(sh, imu);
        if sh.ctx.aiding.is_ground() {
            self.car.inertial(sh.x.as_ref().map(|x| &x.nav), imu, sh.ctx.gravity);
        }
        // Once per interval, at the sample that closes it: the pseudo-measurements' information
        // per second must not grow with the IMU's rate.
        if self.strapdown.landed() && closed {
            return fuse_at_rest(sh, &ImuInterval::single(*imu), out);
        }
        Outcome::default()
    }

    fn fuse_gps(&mut self, sh: &mut Shell<Nominal, N>, gps: &Gps, out: &mut Vec<Innovation>) -> Outcome {
        match (sh.x.is_some(), sh.ctx.aiding.is_ground()) {
            (false, false) => self.start_standing(sh, gps),
            (false, true) => self.start_moving(sh, gps),
            (true, false) => return fuse_gnss(sh, gps, out),
            (true, true) => return self.car.fuse_gnss(sh, gps, out, |_, car| car.acceleration_since_fix()),
        }
        Outcome::default()
    }
}

impl<const N: usize> Design<N> for InsGps<N> {
    type State = Nominal;

    fn predict(&mut self, sh: &mut Shell<Nominal, N>, t_ns: u64) {
        // Every reader of the state below settles it first, or asks the strapdown for it.
        self.strapdown.predict_deferred(sh, t_ns);
    }

    fn fuse(&mut self, sh: &mut Shell<Nominal, N>, sample: &AnyMessage, out: &mut Vec<Innovation>) -> Outcome {
        // Anything read or fused but the IMU needs the held prediction's covariance.
        if matches!(
            sample,
            AnyMessage::Gps(_) | AnyMessage::Baro(_) | AnyMessage::Mag(_) | AnyMessage::Odometer(_)
        ) {
            self.strapdown.settle(sh);
        }
        let outcome = match sample {
            AnyMessage::MotorCommand(c) => {
                self.strapdown.set_landed(sh, c.landed != 0);
                Outcome::default()
            }
            AnyMessage::Imu(imu) => self.fuse_imu(sh, imu, out),
            AnyMessage::Gps(gps) => self.fuse_gps(sh, gps, out),
            AnyMessage::Baro(baro) => self.baro.fuse(sh, baro, out),
            // A car's magnetometer is its own aid (`CarAiding::fuse_mag`).
            AnyMessage::Mag(mag) if sh.ctx.aiding.is_ground() => self.car.fuse_mag(sh, mag, out),
            // Standing still, every sample repeats the initial heading's geometry: the
            // first-order model's error (tan I · δθ²/2, ≈ 8 mrad at a 3.7° levelling error) is
            // then constant, and 500 repetitions would make the filter believe the heading–tilt
            // combination to 1.4 mrad (measured: attitude NEES 35 at lift-off). The start took
            // one sample; fusion resumes in flight.
            AnyMessage::Mag(mag) if self.strapdown.landed() => {
                self.mag.saw(mag);
                Outcome::default()
            }
            AnyMessage::Mag(mag) => self.mag.fuse(sh, mag, out),
            AnyMessage::Odometer(odo) if sh.ctx.aiding.is_ground() => self.car.fuse_odometer(sh, odo, out),
            _ => Outcome::default(),
        };
        self.strapdown.fused(sh, outcome);
        outcome
    }

    fn reset(&mut self) {
        self.strapdown.reset();
        self.car = CarAiding::default();
    }

    fn waiting(&self, sh: &Shell<Nominal, N>) -> String {
        let car = sh.ctx.aiding.is_ground().then_some(&self.car);
        self.strapdown.waiting(car, &self.mag, &self.baro)
    }

    fn estimate(&self, sh: &Shell<Nominal, N>) -> Estimate {
        let (x, ekf) = self.strapdown.current(sh);
        let mut e = sh.estimate_at(x.as_ref(), &ekf, sh.ledger.status(sh.status));
        e.landed = self.strapdown.landed() as u8;
        e.motor_omega_radps = [f64::NAN; 4];
        e.var_motor_omega = [f64::NAN; 4];
        let Some(x) = x.as_ref() else { return e };
        ned_velocity_estimate(&mut e, &ekf, V, ATT, &x.nav.v, &x.nav.q);
        e.omega_b_radps = self.strapdown.rate(x);
        e.var_omega_b = ekf.diagonal(BW);
        if N == N_GROUND {
            publish_car_params(&mut e, &ekf, &Nominal::CAR, Some(&x.car));
        }
        e
    }
}
