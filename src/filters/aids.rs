//! The aids every filter shares, each written once (as PX4's aid sources are): a measurement
//! model on any `NavState`, its noise and its gate (the shell's), and its innovation record.
//! The measurement models themselves are in `aiding` and `ground`; a filter lists the aids it
//! fuses each sample with.

use super::aiding::*;
use super::ekf::{Ekf, Measurement};
use super::shell::{NavState, Outcome, Shell};
use super::{AidingSet, FilterContext};
use crate::messages::topics::{SensorRank, AID_ZERO_RATE, AID_ZERO_VELOCITY};
use crate::messages::*;

/// The barometer against its weather offset (`aiding::Barometer`); it keeps the first sample,
/// which the filter's start calibrates the offset from.
#[derive(Debug, Clone, Default)]
pub struct BaroAid {
    first: Option<Baro>,
}

impl BaroAid {
    pub fn first(&self) -> Option<&Baro> {
        self.first.as_ref()
    }

    pub fn fuse<S: NavState, const N: usize>(
        &mut self,
        sh: &mut Shell<S, N>,
        baro: &Baro,
        out: &mut Vec<Innovation>,
    ) -> Outcome {
        // The offset's start needs a pressure; a NaN one is left to the core to refuse.
        if self.first.is_none() && baro.pressure_pa.is_finite() {
            self.first = Some(*baro);
        }
        let Some(x) = sh.x.as_ref() else {
            return Outcome::default();
        };
        let m = barometer(x, &sh.ctx, baro);
        sh.apply(m, out)
    }
}

/// The barometer's measurement at state `x` (`aiding::Barometer`).
pub fn barometer<S: NavState, const N: usize>(x: &S, ctx: &FilterContext, baro: &Baro) -> Measurement<N> {
    let model = Barometer {
        position: S::POSITION,
        offset: S::BARO_OFFSET,
        origin_height_m: ctx.frame.origin.height_m,
    };
    model.measurement(x.p_n().z, x.baro_offset_pa(), baro, &ctx.sensors)
}

/// The magnetometer as the aiding set has it: a heading (thesis) or a 3-D vector (full); a
/// car's (the ground sets) sees the car and is not fused. It keeps the first sample, which the
/// filter's start heads from.
#[derive(Debug, Clone, Default)]
pub struct MagAid {
    first: Option<Mag>,
}

impl MagAid {
    pub fn first(&self) -> Option<&Mag> {
        self.first.as_ref()
    }

    /// Keeps the first finite sample for the start, fusing nothing.
    pub fn saw(&mut self, mag: &Mag) {
        // The heading's start needs a field; a NaN one is left to the core to refuse.
        if self.first.is_none() && mag.field_b.iter().all(|v| v.is_finite()) {
            self.first = Some(*mag);
        }
    }

    pub fn fuse<S: NavState, const N: usize>(
        &mut self,
        sh: &mut Shell<S, N>,
        mag: &Mag,
        out: &mut Vec<Innovation>,
    ) -> Outcome {
        self.saw(mag);
        let Some(x) = sh.x.as_ref() else {
            return Outcome::default();
        };
        match magnetometer(x, &sh.ekf, &sh.ctx, mag) {
            Some(m) => sh.apply(m, out),
            None => Outcome::default(),
        }
    }
}

/// The magnetometer's measurement at state `x` with covariance `ekf`, as the aiding set has
/// it; `None` where it is not fused (a car's, or a heading while the tilt is too uncertain).
pub fn magnetometer<S: NavState, const N: usize>(
    x: &S,
    ekf: &Ekf<N>,
    ctx: &FilterContext,
    mag: &Mag,
) -> Option<Measurement<N>> {
    let q = x.q_nb();
    match ctx.aiding {
        AidingSet::Thesis => {
            let c = q.to_rotation_matrix().into_inner();
            let p_att_n = c * ekf.block3(S::ATTITUDE, S::ATTITUDE) * c.transpose();
            mag_heading_measurement(S::ATTITUDE, &q, &p_att_n, mag, &ctx.sensors)
        }
        AidingSet::Full => Some(mag_vector_measurement(S::ATTITUDE, &q, mag, &ctx.sensors)),
        AidingSet::Ground | AidingSet::GroundNoOdometer => None,
    }
}

/// A flight's GNSS: horizontal position (thesis) or position and velocity (full). A car's
/// GNSS, with its latencies, is `ground::CarAiding`'s.
pub fn fuse_gnss<S: NavState, const N: usize>(sh: &mut Shell<S, N>, gps: &Gps, out: &mut Vec<Innovation>) -> Outcome {
    let Some(x) = sh.x.as_ref() else {
        return Outcome::default();
    };
    let m = gnss_position(x, &sh.ctx, gps);
    let mut outcome = sh.apply(m, out);
    let Some(x) = sh.x.as_ref() else { return outcome };
    if let Some(m) = gnss_velocity(x, &sh.ctx, gps, sh.t_ns) {
        outcome |= sh.apply(m, out);
    }
    outcome
}

/// A fix's position: north and east (thesis), or all three axes (full).
pub fn gnss_position<S: NavState, const N: usize>(x: &S, ctx: &FilterContext, gps: &Gps) -> Measurement<N> {
    let dims = if ctx.aiding == AidingSet::Full { 3 } else { 2 };
    gps_position_measurement(S::POSITION, &x.p_n(), &ctx.frame, gps, &ctx.sensors, dims)
}

/// A fix's NED velocity (full aiding, where the fix has one) at `t_ns`.
pub fn gnss_velocity<S: NavState, const N: usize>(
    x: &S,
    ctx: &FilterContext,
    gps: &Gps,
    t_ns: u64,
) -> Option<Measurement<N>> {
    if ctx.aiding != AidingSet::Full || gps.flags & GPS_FLAG_VELOCITY == 0 {
        return None;
    }
    let sv = gps_velocity_sigma(gps, &ctx.sensors);
    let mut m = Measurement::new(
        SensorRank::Gps as u32,
        gps.seq,
        t_ns,
        &gps.vel_n_mps,
        x.v_n().as_slice(),
        sv * sv,
    );
    m.h = x.v_n_jacobian();
    Some(m)
}

/// Extra standard deviation of the zero-rate aid beyond gyro noise, rad/s.
const ZERO_RATE_SIGMA: f64 = 1e-3;

/// A vehicle at rest: its velocity zero (to `LANDED_VELOCITY_SIGMA`) and its gyroscope
/// reading its bias, ω̃ = b_ω + noise — the ground aids while landed, from one sample (the
/// INS/GPS) or an interval's mean (the ExVD's and EmVD's, whose noise is σ²/m).
pub fn fuse_at_rest<S: NavState, const N: usize>(
    sh: &mut Shell<S, N>,
    interval: &ImuInterval,
    out: &mut Vec<Innovation>,
) -> Outcome {
    let Some(x) = sh.x.as_ref() else {
        return Outcome::default();
    };
    let mut outcome = sh.apply(zero_velocity(x, &interval.imu, sh.t_ns), out);
    let Some(x) = sh.x.as_ref() else { return outcome };
    outcome |= sh.apply(zero_rate(x, &sh.ctx, interval, sh.t_ns), out);
    outcome
}

/// The velocity of a vehicle at rest: zero, to `LANDED_VELOCITY_SIGMA`.
pub fn zero_velocity<S: NavState, const N: usize>(x: &S, imu: &Imu, t_ns: u64) -> Measurement<N> {
    let mut m = Measurement::new(
        AID_ZERO_VELOCITY,
        imu.seq,
        t_ns,
        &[0.0; 3],
        x.v_n().as_slice(),
        LANDED_VELOCITY_SIGMA.powi(2),
    );
    m.h = x.v_n_jacobian();
    m
}

/// The IMU over one interval as an aid reads it: the mean of its samples, stamped as the last
/// one, and how many there were.
#[derive(Debug, Clone, Copy)]
pub struct ImuInterval {
    pub imu: Imu,
    pub samples: u32,
}

impl ImuInterval {
    /// One sample as it is.
    pub fn single(imu: Imu) -> Self {
        Self { imu, samples: 1 }
    }

    /// The variance of the mean of white noise of σ per sample: σ²/m.
    pub fn variance(&self, sigma: f64) -> f64 {
        sigma.powi(2) / f64::from(self.samples)
    }
}

/// The gyroscope of a vehicle at rest (the interval's mean) reads its bias.
pub fn zero_rate<S: NavState, const N: usize>(
    x: &S,
    ctx: &FilterContext,
    interval: &ImuInterval,
    t_ns: u64,
) -> Measurement<N> {
    let r = interval.variance(ctx.sensors.imu.gyro.noise) + ZERO_RATE_SIGMA.powi(2);
    let imu = &interval.imu;
    Measurement::new(
        AID_ZERO_RATE,
        imu.seq,
        t_ns,
        &imu.gyro_b_radps,
        x.gyro_bias().as_slice(),
        r,
    )
    .observes(S::GYRO_BIAS)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::RunConfig;
    use crate::filters::ground::{
        gnss_position_with_latency, gnss_velocity_with_latency, nonholonomic_measurement, odometer_measurement,
        CarNavState, CarParams, GnssLag,
    };
    use crate::filters::shell::NavCore;
    use crate::filters::{filter_context, fsvd, ins, navbus};
    use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3, Vector4};

    /// H against central differences of the innovation, which moves by −H δx when the
    /// estimate moves by δx, in every error-state direction of the filter's state.
    pub(crate) fn assert_jacobian<S: NavState, const N: usize>(label: &str, x: &S, m: impl Fn(&S) -> Measurement<N>) {
        let at = m(x);
        assert!(at.dim > 0, "{label}: no axes");
        let eps = 1e-6;
        for j in 0..N {
            let mut d = SVector::<f64, N>::zeros();
            d[j] = eps;
            let (plus, minus) = (m(&x.boxplus(&d)), m(&x.boxplus(&-d)));
            for a in 0..at.dim {
                let fd = -(plus.innovation[a] - minus.innovation[a]) / (2.0 * eps);
                let h = at.h[(a, j)];
                assert!(
                    (fd - h).abs() < 1e-5 * (1.0 + fd.abs()),
                    "{label}: H[{a}, {j}] = {h}, finite differences {fd}"
                );
            }
        }
    }

    pub(crate) fn context(aiding: AidingSet) -> FilterContext {
        filter_context(&RunConfig::builtin("reference-flight-v1").expect("built-in"), aiding)
    }

    pub(crate) fn nav() -> NavCore {
        NavCore {
            p: Vector3::new(12.0, -7.0, -25.0),
            v: Vector3::new(6.0, 3.5, -0.4),
            q: UnitQuaternion::from_euler_angles(0.12, -0.08, 2.2),
            ba: Vector3::new(0.05, -0.03, 0.02),
            bw: Vector3::new(0.002, -0.001, 0.003),
        }
    }

    fn car_params() -> CarParams {
        CarParams {
            odometer_scale: 0.98,
            mount: [-0.06, 0.02],
            gnss_lag: GnssLag {
                position_s: 0.1,
                velocity_s: 0.16,
            },
        }
    }

    fn ins_state() -> ins::Nominal {
        ins::Nominal {
            nav: nav(),
            baro_offset_pa: 35.0,
            car: car_params(),
        }
    }

    fn fsvd_state() -> fsvd::State<f64> {
        let q = UnitQuaternion::from_euler_angles(-0.2, 0.15, -1.1);
        fsvd::State {
            p: Vector3::new(3.0, 8.0, -40.0),
            v_b: Vector3::new(2.5, -1.5, 0.3),
            q: *q.quaternion(),
            ba: Vector3::new(0.04, 0.01, -0.02),
            bw: Vector3::new(0.001, 0.002, -0.001),
            w: Vector3::new(0.1, -0.2, 0.05),
            wm: Vector4::repeat(480.0),
            baro_offset_pa: -20.0,
            prop: Vector3::zeros(),
        }
    }

    fn navbus_state() -> navbus::Nominal {
        navbus::Nominal {
            nav: nav(),
            a: Vector3::new(0.4, -0.2, -9.7),
            w: Vector3::new(0.01, -0.02, 0.15),
            baro_offset_pa: 35.0,
            car: car_params(),
        }
    }

    /// A fix 1.8 m off `p_n`, its velocity 0.2 m/s off `v_n` on each axis.
    fn fix(ctx: &FilterContext, p_n: Vector3<f64>, v_n: Vector3<f64>) -> Gps {
        let g = ctx.frame.to_geodetic(&(p_n + Vector3::new(1.5, -1.0, 0.5)));
        let v = v_n.add_scalar(0.2);
        Gps {
            lat_deg: g.lat_rad.to_degrees(),
            lon_deg: g.lon_rad.to_degrees(),
            height_m: g.height_m,
            vel_n_mps: v.into(),
            flags: GPS_FLAG_VELOCITY,
            std_horizontal_m: f64::NAN,
            std_vertical_m: f64::NAN,
            std_velocity_mps: f64::NAN,
            ..Default::default()
        }
    }

    /// The magnetometer sample attitude `q` reads: the heading's H is its sensitivity at the
    /// estimate, and its curvature through the field's dip is large (a 0.02 rad offset moves
    /// the tilt columns by 5 %).
    fn mag(ctx: &FilterContext, q: &UnitQuaternion<f64>) -> Mag {
        Mag {
            field_b: (q.inverse() * field_n(&ctx.sensors)).into(),
            ..Default::default()
        }
    }

    fn imu() -> Imu {
        Imu {
            accel_b_mps2: [0.1, -0.2, -9.8],
            gyro_b_radps: [0.01, 0.003, -0.002],
            ..Default::default()
        }
    }

    /// Every flight aid on the INS's state (NED velocity) and the FSVD's (body velocity, a
    /// plain quaternion).
    #[test]
    fn the_flight_aids_match_finite_differences_on_every_filter_state() {
        let (thesis, full) = (context(AidingSet::Thesis), context(AidingSet::Full));
        let baro = Baro {
            pressure_pa: 100_500.0,
            ..Default::default()
        };
        // A covariance whose tilt allows a heading.
        let ekf_ins = Ekf::<16>::new(SMatrix::identity() * 1e-6);
        let ekf_fsvd = Ekf::<23>::new(SMatrix::identity() * 1e-6);
        let x = ins_state();
        let gps = fix(&full, x.p_n(), x.v_n());
        let sample = mag(&thesis, &x.q_nb());
        assert_jacobian::<_, 16>("INS barometer", &x, |x| barometer(x, &thesis, &baro));
        assert_jacobian::<_, 16>("INS GNSS position (thesis)", &x, |x| gnss_position(x, &thesis, &gps));
        assert_jacobian::<_, 16>("INS GNSS position (full)", &x, |x| gnss_position(x, &full, &gps));
        assert_jacobian::<_, 16>("INS GNSS velocity", &x, |x| {
            gnss_velocity(x, &full, &gps, 0).expect("full aiding, a velocity")
        });
        assert_jacobian::<_, 16>("INS magnetometer heading", &x, |x| {
            magnetometer(x, &ekf_ins, &thesis, &sample).expect("fusable")
        });
        assert_jacobian::<_, 16>("INS magnetometer vector", &x, |x| {
            magnetometer(x, &ekf_ins, &full, &sample).expect("full")
        });
        assert_jacobian::<_, 16>("INS zero velocity", &x, |x| zero_velocity(x, &imu(), 0));
        assert_jacobian::<_, 16>("INS zero rate", &x, |x| {
            zero_rate(x, &thesis, &ImuInterval::single(imu()), 0)
        });

        let x = fsvd_state();
        let gps = fix(&full, x.p_n(), x.v_n());
        let sample = mag(&thesis, &x.q_nb());
        assert_jacobian::<_, 23>("FSVD barometer", &x, |x| barometer(x, &thesis, &baro));
        assert_jacobian::<_, 23>("FSVD GNSS position", &x, |x| gnss_position(x, &full, &gps));
        assert_jacobian::<_, 23>("FSVD GNSS velocity (body velocity)", &x, |x| {
            gnss_velocity(x, &full, &gps, 0).expect("full aiding, a velocity")
        });
        assert_jacobian::<_, 23>("FSVD magnetometer heading", &x, |x| {
            magnetometer(x, &ekf_fsvd, &thesis, &sample).expect("fusable")
        });
        assert_jacobian::<_, 23>("FSVD magnetometer vector", &x, |x| {
            magnetometer(x, &ekf_fsvd, &full, &sample).expect("full")
        });
        assert_jacobian::<_, 23>("FSVD zero velocity (body velocity)", &x, |x| {
            zero_velocity(x, &imu(), 0)
        });
    }

    fn car_aids_match<S: CarNavState, const N: usize>(name: &str, x: &S) {
        let ctx = context(AidingSet::Ground);
        let a_n = Vector3::new(0.8, -0.3, 0.05);
        let odo = Odometer {
            speed_mps: 7.0,
            ..Default::default()
        };
        let gps = fix(&ctx, x.p_n(), x.v_n());
        assert_jacobian::<_, N>(&format!("{name} GNSS position with latency"), x, |x| {
            gnss_position_with_latency(x, &ctx, &gps)
        });
        assert_jacobian::<_, N>(&format!("{name} GNSS velocity with latency"), x, |x| {
            gnss_velocity_with_latency(x, &a_n, &ctx, &gps).expect("moving")
        });
        assert_jacobian::<_, N>(&format!("{name} odometer"), x, |x| {
            odometer_measurement(&S::CAR, &x.car(), &odo, &ctx.sensors)
        });
        assert_jacobian::<_, N>(&format!("{name} non-holonomic constraint"), x, |x| {
            nonholonomic_measurement(&S::CAR, &x.car(), 0, 0)
        });
    }

    #[test]
    fn the_car_aids_match_finite_differences_on_both_car_filters() {
        car_aids_match::<_, 23>("INS", &ins_state());
        car_aids_match::<_, 27>("NavBus", &navbus_state());
    }
}
