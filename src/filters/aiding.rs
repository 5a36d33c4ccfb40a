//! Measurement models both filters share, so that a comparison differs only in the filter:
//! GPS to local NED, barometer calibration and height, accelerometer levelling, and the
//! magnetometer as heading (eq. 4.35–4.38) or as a vector.

use super::ekf::{Block, Ekf, Measurement};
use crate::config::SensorsConfig;
use crate::messages::{topics::SensorRank, Baro, Gps, Mag};
use crate::models::atmosphere::{isa_pressure, isa_pressure_gradient};
use crate::models::geodesy::{Geodetic, LocalFrame};
use crate::models::magnetic::magnetic_field_n;
use crate::models::rotation::dcm_nb;
pub use crate::models::rotation::skew;
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

/// A GPS fix in the local NED frame, with the per-axis standard deviations it claims (the
/// configured values where it claims none).
pub fn gps_position_n(frame: &LocalFrame, gps: &Gps, cfg: &SensorsConfig) -> (Vector3<f64>, Vector3<f64>) {
    let p = frame.to_ned(&Geodetic::from_degrees(gps.lat_deg, gps.lon_deg, gps.height_m));
    let or = |v: f64, d: f64| if v.is_finite() && v > 0.0 { v } else { d };
    let h = or(gps.std_horizontal_m, cfg.gps.horizontal_sigma_m);
    let v = or(gps.std_vertical_m, cfg.gps.vertical_sigma_m);
    (p, Vector3::new(h, h, v))
}

pub fn gps_velocity_sigma(gps: &Gps, cfg: &SensorsConfig) -> f64 {
    if gps.std_velocity_mps.is_finite() && gps.std_velocity_mps > 0.0 {
        gps.std_velocity_mps
    } else {
        cfg.gps.velocity_sigma_mps
    }
}

/// The GPS position fix as a measurement of the position block: north and east (thesis), or
/// all three axes (full aiding).
pub fn gps_position_measurement<const N: usize>(
    p_block: Block,
    estimate_p_n: &Vector3<f64>,
    frame: &LocalFrame,
    gps: &Gps,
    cfg: &SensorsConfig,
    dims: usize,
) -> Measurement<N> {
    let (p, sigma) = gps_position_n(frame, gps, cfg);
    let mut m = Measurement::new(
        SensorRank::Gps as u32,
        gps.seq,
        gps.t_valid_ns,
        &p.as_slice()[..dims],
        &estimate_p_n.as_slice()[..dims],
        0.0,
    )
    .observes(p_block);
    for (r, s) in m.r.iter_mut().zip(sigma.iter()).take(dims) {
        *r = s * s;
    }
    m
}

/// The barometer against its weather offset, which both filters carry as a state, the same way
/// in both: every sample in flight shares the offset's error, so fusing them as independent
/// after a calibration on the ground makes the filter overconfident (docs/tuning.md,
/// "Barometer offset").
///
/// z = p (Pa), h = ISA(h₀ − down) + offset, in Pa: the ISA gradient changes by 0.6 % over
/// 50 m, so a height-domain offset would carry a 5 cm model error at the top of the flight.
pub struct Barometer {
    /// The filter's NED position block (its third row is down).
    pub position: Block,
    /// The filter's one-row offset block, Pa.
    pub offset: Block,
    pub origin_height_m: f64,
}

impl Barometer {
    pub fn measurement<const N: usize>(
        &self,
        estimate_down_m: f64,
        estimate_offset_pa: f64,
        baro: &Baro,
        cfg: &SensorsConfig,
    ) -> Measurement<N> {
        let height = self.origin_height_m - estimate_down_m;
        let predicted = isa_pressure(height) + estimate_offset_pa;
        let mut m = Measurement::new(
            SensorRank::Baro as u32,
            baro.seq,
            baro.t_valid_ns,
            &[baro.pressure_pa],
            &[predicted],
            cfg.baro.noise_pa.powi(2),
        );
        m.h[(0, self.position.start + 2)] = -isa_pressure_gradient(height);
        m.h[(0, self.offset.start)] = 1.0;
        m
    }
}

/// The vehicle starts at the origin of the local frame, whose height is known (ch. 4.4.2);
/// this is how well: the feet settle by their static compression, m g / k = 2.9 mm on the
/// reference quadrotor (Table 4.1's mass on 5 000 N/m). A looser σ makes the barometer offset
/// learnt on the ground look less certain than it is (docs/tuning.md, "Start height").
pub const START_HEIGHT_SIGMA_M: f64 = 0.003;

/// The offset the first sample implies with the vehicle at the start height, and its variance.
pub fn initial_baro_offset(baro: &Baro, origin_height_m: f64, cfg: &SensorsConfig) -> (f64, f64) {
    initial_baro_offset_at(baro, origin_height_m, START_HEIGHT_SIGMA_M, cfg)
}

/// The offset a sample implies at a height known to σ `height_sigma_m` (a car starts where
/// its GNSS fix says, not at a surveyed point), and its variance.
pub fn initial_baro_offset_at(baro: &Baro, height_m: f64, height_sigma_m: f64, cfg: &SensorsConfig) -> (f64, f64) {
    let gradient = isa_pressure_gradient(height_m);
    (
        baro.pressure_pa - isa_pressure(height_m),
        cfg.baro.noise_pa.powi(2) + (gradient * height_sigma_m).powi(2),
    )
}

/// Roll and pitch from a specific force at rest: the accelerometer sees −g along body z.
pub fn level(accel_b: &Vector3<f64>) -> (f64, f64) {
    let roll = (-accel_b.y).atan2(-accel_b.z);
    let pitch = accel_b.x.atan2((accel_b.y * accel_b.y + accel_b.z * accel_b.z).sqrt());
    (roll, pitch)
}

/// The reference field in NED, normalised (the same model the emulator uses; a real system
/// would take it from a geomagnetic model at the origin).
pub fn field_n(cfg: &SensorsConfig) -> Vector3<f64> {
    magnetic_field_n(cfg.mag.declination_deg, cfg.mag.inclination_deg)
}

/// Heading of a body-frame field at a given roll and pitch, rad.
pub fn mag_heading(field_b: &Vector3<f64>, roll: f64, pitch: f64, declination_rad: f64) -> f64 {
    let tilt = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
    let h = tilt * field_b;
    declination_rad - h.y.atan2(h.x)
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// The magnetometer as a heading measurement (eq. 4.35–4.38): the measured field is rotated
/// into NED by the estimated attitude and the direction of its horizontal part is the
/// observation; the reference field's direction is its prediction.
///
/// The measured heading depends on the estimated tilt too (the field dips 65°, so a tilt
/// error moves vertical field into the horizontal plane), and that error is not white: it is
/// the levelling error, tied to the accelerometer bias. H therefore carries the heading's full
/// sensitivity to δθ, tilt included, found by central differences of the heading function;
/// with H on yaw alone the filter takes the tilt leak for noise and becomes overconfident.
///
/// Its second-order terms are as large as the magnetometer's noise after levelling, so R
/// carries them, sized from the attitude covariance `p_att_n` (NED axes); they vanish once the
/// attitude is known (docs/tuning.md, "Magnetometer heading"). `None` while the tilt is too
/// uncertain for a heading (`heading_fusable`).
pub fn mag_heading_measurement<const N: usize>(
    att: Block,
    q_nb: &UnitQuaternion<f64>,
    p_att_n: &Matrix3<f64>,
    mag: &Mag,
    cfg: &SensorsConfig,
) -> Option<Measurement<N>> {
    if !heading_fusable(p_att_n) {
        return None;
    }
    let field = field_n(cfg);
    let heading_in = |q: &UnitQuaternion<f64>, field_b: &Vector3<f64>| {
        let m = q * field_b;
        m.y.atan2(m.x)
    };
    let measured = heading_in(q_nb, &Vector3::from(mag.field_b));
    let predicted = field.y.atan2(field.x);
    // The heading an estimate q₀ would measure if the truth were q₀ ⊗ Exp(δθ).
    let synthetic = |dtheta: &Vector3<f64>| {
        let q = UnitQuaternion::from_quaternion(q_nb.quaternion() * crate::models::rotation::exp_map(dtheta));
        heading_in(q_nb, &(q.inverse() * field))
    };
    let sigma = cfg.mag.noise / field.xy().norm();
    let leak = field.z / field.xy().norm();
    let tilt = 0.5 * (p_att_n[(0, 0)] + p_att_n[(1, 1)]);
    let second_order = leak * leak * (tilt * p_att_n[(2, 2)] + 0.5 * tilt * tilt);
    let mut m = Measurement::with_innovation(
        SensorRank::Mag as u32,
        mag.seq,
        mag.t_valid_ns,
        &[measured],
        &[wrap(measured - predicted)],
        sigma * sigma + second_order,
    );
    let eps = 1e-6;
    for j in 0..3 {
        let mut d = Vector3::zeros();
        d[j] = eps;
        m.h[(0, att.start + j)] = wrap(synthetic(&d) - synthetic(&-d)) / (2.0 * eps);
    }
    Some(m)
}

/// Tilt standard deviation above which the magnetometer heading is not fused, rad.
///
/// Through the field's dip a tilt error leaks into the tilt-compensated heading, nearly
/// constant while the geometry is, which no R can carry; below 1.5° it is under a quarter of
/// the magnetometer's own noise (docs/tuning.md, "Magnetometer heading").
pub const MAG_HEADING_MAX_TILT_SIGMA: f64 = 0.026;

/// Whether the attitude covariance (NED axes) allows a magnetometer heading fusion.
pub fn heading_fusable(p_att_n: &Matrix3<f64>) -> bool {
    0.5 * (p_att_n[(0, 0)] + p_att_n[(1, 1)]) < MAG_HEADING_MAX_TILT_SIGMA.powi(2)
}

/// The magnetometer as a normalised 3-D vector: h = C_bn B_n, ∂h/∂δθ = [ĥ]× for the body-side
/// attitude error.
pub fn mag_vector_measurement<const N: usize>(
    att: Block,
    q_nb: &UnitQuaternion<f64>,
    mag: &Mag,
    cfg: &SensorsConfig,
) -> Measurement<N> {
    let predicted = dcm_nb(q_nb.quaternion()).transpose() * field_n(cfg);
    let mut m: Measurement<N> = Measurement::new(
        SensorRank::Mag as u32,
        mag.seq,
        mag.t_valid_ns,
        &mag.field_b,
        predicted.as_slice(),
        cfg.mag.noise.powi(2),
    );
    m.h.fixed_view_mut::<3, 3>(0, att.start).copy_from(&skew(&predicted));
    m
}

/// Variances of v_b = C_bn v_n for a state of NED velocity and body-side attitude error:
/// δv_b = C_bn δv_n + [v_b]× δθ, so the attitude's share is carried.
pub fn body_velocity_variance<const N: usize>(
    ekf: &Ekf<N>,
    velocity: Block,
    attitude: Block,
    c_bn: &Matrix3<f64>,
    v_b: &Vector3<f64>,
) -> [f64; 3] {
    let mut j = SMatrix::<f64, 3, N>::zeros();
    j.fixed_view_mut::<3, 3>(0, velocity.start).copy_from(c_bn);
    j.fixed_view_mut::<3, 3>(0, attitude.start).copy_from(&skew(v_b));
    let cov = ekf.covariance_of(&j);
    [cov[(0, 0)], cov[(1, 1)], cov[(2, 2)]]
}

/// An estimate's velocity from a NED velocity state: v_n and its covariance as they are, v_b
/// with the attitude's share (`body_velocity_variance`).
pub fn ned_velocity_estimate<const N: usize>(
    e: &mut crate::messages::Estimate,
    ekf: &Ekf<N>,
    velocity: Block,
    attitude: Block,
    v_n: &Vector3<f64>,
    q_nb: &UnitQuaternion<f64>,
) {
    let c_bn = q_nb.to_rotation_matrix().into_inner().transpose();
    let v_b = c_bn * v_n;
    e.v_n_mps = (*v_n).into();
    e.v_b_mps = v_b.into();
    e.cov_v_n = ekf.upper_triangle(velocity);
    e.var_v_b = body_velocity_variance(ekf, velocity, attitude, &c_bn, &v_b);
}

/// The error-state blocks both filters initialise alike.
pub struct SharedBlocks {
    pub position: Block,
    /// NED velocity (INS) or body velocity (FSVD): zero while landed either way.
    pub velocity: Block,
    pub attitude: Block,
    pub accel_bias: Block,
    pub gyro_bias: Block,
}

/// Standard deviation of the zero velocity a landed vehicle starts with, m/s.
pub const LANDED_VELOCITY_SIGMA: f64 = 0.01;

/// P0 of the blocks both filters share (docs/design.md, "Filters"): horizontal position from
/// the fix's σ, height from one barometer sample (5.8 Pa at ≈ 11 Pa/m) plus 0.1 m, velocity
/// zero while landed, attitude and its correlation with the accelerometer bias from the
/// levelling map, the biases from the sensors' initial-bias σ.
pub fn shared_initial_covariance<const N: usize>(
    p0: &mut SMatrix<f64, N, N>,
    b: &SharedBlocks,
    fix_sigma: &Vector3<f64>,
    init: &InitialAttitude,
    cfg: &SensorsConfig,
) {
    for i in 0..2 {
        p0[(b.position.start + i, b.position.start + i)] = fix_sigma[i].powi(2);
    }
    p0[(b.position.start + 2, b.position.start + 2)] = START_HEIGHT_SIGMA_M.powi(2);
    for i in 0..3 {
        p0[(b.velocity.start + i, b.velocity.start + i)] = LANDED_VELOCITY_SIGMA.powi(2);
        p0[(b.accel_bias.start + i, b.accel_bias.start + i)] = cfg.imu.accel.initial_bias_sigma.powi(2);
        p0[(b.gyro_bias.start + i, b.gyro_bias.start + i)] = cfg.imu.gyro.initial_bias_sigma.powi(2);
    }
    p0.fixed_view_mut::<3, 3>(b.attitude.start, b.attitude.start)
        .copy_from(&init.p_att);
    p0.fixed_view_mut::<3, 3>(b.attitude.start, b.accel_bias.start)
        .copy_from(&init.p_att_accel_bias);
    p0.fixed_view_mut::<3, 3>(b.accel_bias.start, b.attitude.start)
        .copy_from(&init.p_att_accel_bias.transpose());
}

/// Levelled attitude from a specific force and a magnetometer sample.
pub fn initial_attitude(accel_b: &Vector3<f64>, mag_b: &Vector3<f64>, cfg: &SensorsConfig) -> UnitQuaternion<f64> {
    let (roll, pitch) = level(accel_b);
    let yaw = mag_heading(mag_b, roll, pitch, cfg.mag.declination_deg.to_radians());
    UnitQuaternion::from_euler_angles(roll, pitch, yaw)
}

/// The initial attitude and its first-order error statistics (docs/design.md, "Filters").
pub struct InitialAttitude {
    pub q_nb: UnitQuaternion<f64>,
    /// Covariance of δθ₀ = Log(q̂₀⁻¹ q).
    pub p_att: Matrix3<f64>,
    /// Cross-covariance of δθ₀ with the accelerometer-bias error δb_a (b̂_a = 0).
    pub p_att_accel_bias: Matrix3<f64>,
}

/// Levels and heads from one IMU and one magnetometer sample, and derives P0 from the
/// Jacobians of that very map: the levelling error is the accelerometer bias seen through g,
/// and the heading error is the magnetometer noise plus that tilt error seen through the
/// field's inclination. Deriving it this way carries every tilt–heading–bias correlation; an
/// uncorrelated P0 lets the first magnetometer updates "learn" a combination that was already
/// zero and leaves the filter overconfident.
pub fn initial_attitude_with_covariance(
    accel_b: &Vector3<f64>,
    mag_b: &Vector3<f64>,
    cfg: &SensorsConfig,
) -> InitialAttitude {
    let q0 = initial_attitude(accel_b, mag_b, cfg);
    let eps = 1e-6;
    // Column j: ∂/∂u_j Log(q₀⁻¹ q₀(u + Δu)), u the accelerometer or magnetometer vector.
    let jacobian = |perturb: &dyn Fn(&Vector3<f64>) -> UnitQuaternion<f64>| {
        let mut j = Matrix3::zeros();
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = eps;
            let plus = crate::models::rotation::log_map(&(q0.inverse() * perturb(&d)));
            let minus = crate::models::rotation::log_map(&(q0.inverse() * perturb(&-d)));
            j.set_column(k, &((plus - minus) / (2.0 * eps)));
        }
        j
    };
    let a = jacobian(&|d| initial_attitude(&(accel_b + d), mag_b, cfg));
    let m = jacobian(&|d| initial_attitude(accel_b, &(mag_b + d), cfg));
    // The truth is what bias- and noise-free inputs would give: δθ₀ ≈ −A (b_a + n_a) − M n_m.
    let imu = &cfg.imu.accel;
    let bias_var = imu.initial_bias_sigma.powi(2);
    let accel_var = bias_var + imu.noise.powi(2);
    let p_att = a * a.transpose() * accel_var + m * m.transpose() * cfg.mag.noise.powi(2);
    InitialAttitude {
        q_nb: q0,
        p_att,
        p_att_accel_bias: -a * bias_var,
    }
}

/// Correlation time given to the linearisation error below, s. Measured on the INS, 200 runs:
/// 2 s left velocity pessimistic (NEES 2.41), 0.5 s attitude overconfident (3.35); 1 s gives
/// 2.99 / 2.81 / 3.10 for position / velocity / attitude.
const LINEARISATION_TAU_S: f64 = 1.0;

/// Velocity process-noise density (m²/s³) for what the first-order error model drops: with a
/// tilt error θ_t and a heading error θ_h, gravity leaks g·θ_t·θ_h + ½ g θ_t² into the
/// velocity error, as large as the first-order signal just after take-off. Sized from the
/// filter's own attitude covariance and modelled as a Gauss-Markov error of correlation time τ
/// (density σ² · 2τ); it scales with the fourth power of the attitude σ, so it shapes the
/// INS's covariance throughout and the FSVD's only at take-off (docs/tuning.md,
/// "Linearisation noise").
pub fn linearisation_noise(p_att: &Matrix3<f64>, q_nb: &UnitQuaternion<f64>, gravity: f64) -> f64 {
    let c = q_nb.to_rotation_matrix().into_inner();
    let p_n = c * p_att * c.transpose();
    let tilt = 0.5 * (p_n[(0, 0)] + p_n[(1, 1)]);
    let heading = p_n[(2, 2)];
    gravity * gravity * (tilt * heading + 0.5 * tilt * tilt) * 2.0 * LINEARISATION_TAU_S
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Mag;
    use crate::models::rotation::{exp_map, log_map};

    /// The barometer's H against central differences of its prediction in down and offset,
    /// at the ground and at the top of the flight.
    #[test]
    fn barometer_jacobian_matches_finite_differences() {
        let cfg = SensorsConfig::default();
        let model = Barometer {
            position: Block::new("p_n", 0, 3),
            offset: Block::new("baro_offset", 3, 1),
            origin_height_m: 160.0,
        };
        let baro = Baro {
            pressure_pa: 99_000.0,
            ..Default::default()
        };
        let predicted = |down: f64, offset_pa: f64| {
            let m: Measurement<4> = model.measurement(down, offset_pa, &baro, &cfg);
            baro.pressure_pa - m.innovation[0]
        };
        for (down, offset_pa) in [(0.0, 0.0), (-50.0, 120.0), (-3.0, -250.0)] {
            let m: Measurement<4> = model.measurement(down, offset_pa, &baro, &cfg);
            let eps = 1e-3;
            let d_down = (predicted(down + eps, offset_pa) - predicted(down - eps, offset_pa)) / (2.0 * eps);
            let d_offset = (predicted(down, offset_pa + eps) - predicted(down, offset_pa - eps)) / (2.0 * eps);
            assert!((m.h[(0, 2)] - d_down).abs() < 1e-6, "{} vs {d_down}", m.h[(0, 2)]);
            assert!((m.h[(0, 3)] - d_offset).abs() < 1e-6);
            assert_eq!(m.h.iter().filter(|v| **v != 0.0).count(), 2);
            assert_eq!(m.r[0], cfg.baro.noise_pa.powi(2));
        }
    }

    fn random_attitudes() -> Vec<UnitQuaternion<f64>> {
        vec![
            UnitQuaternion::identity(),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7),
            UnitQuaternion::from_euler_angles(-0.4, 0.3, -2.5),
            UnitQuaternion::from_euler_angles(0.05, 0.02, 3.0),
        ]
    }

    /// With the truth at q̂ ⊗ Exp(δθ) and a noise-free magnetometer, the innovation must be
    /// H δθ to first order — for small errors in any direction, tilt included.
    #[test]
    fn magnetometer_models_predict_their_innovations() {
        let cfg = SensorsConfig::default();
        let field = field_n(&cfg);
        let att = Block::new("theta", 0, 3);
        for q_est in random_attitudes() {
            for dtheta in [
                Vector3::new(1e-4, 0.0, 0.0),
                Vector3::new(0.0, -2e-4, 0.0),
                Vector3::new(0.0, 0.0, 3e-4),
                Vector3::new(1e-4, 1e-4, -1e-4),
            ] {
                let q_true = UnitQuaternion::from_quaternion(q_est.quaternion() * exp_map(&dtheta));
                assert!((log_map(&(q_est.inverse() * q_true)) - dtheta).norm() < 1e-12);
                let mag = Mag {
                    field_b: (q_true.inverse() * field).into(),
                    ..Default::default()
                };
                let heading: Measurement<3> = mag_heading_measurement(att, &q_est, &Matrix3::zeros(), &mag, &cfg)
                    .expect("fusable at zero tilt σ");
                let predicted = (heading.h * dtheta)[0];
                assert!(
                    (heading.innovation[0] - predicted).abs() < 1e-3 * dtheta.norm(),
                    "heading: {} vs {predicted}",
                    heading.innovation[0]
                );
                let vector: Measurement<3> = mag_vector_measurement(att, &q_est, &mag, &cfg);
                let predicted = vector.h * dtheta;
                assert!(
                    (Vector3::from(vector.innovation) - predicted).norm() < 1e-3 * dtheta.norm(),
                    "vector"
                );
            }
        }
    }

    #[test]
    fn levelling_and_heading_recover_an_attitude_and_p0_predicts_the_bias_effect() {
        let cfg = SensorsConfig::default();
        let field = field_n(&cfg);
        let g = 9.81;
        let q = UnitQuaternion::from_euler_angles(0.05, -0.03, 1.2);
        let accel = q.inverse() * Vector3::new(0.0, 0.0, -g);
        let mag = q.inverse() * field;
        let init = initial_attitude_with_covariance(&accel, &mag, &cfg);
        assert!(log_map(&(init.q_nb.inverse() * q)).norm() < 1e-9);
        // A bias b shifts the levelled attitude by δθ ≈ −A b, where P_θb = −A σ².
        let b = Vector3::new(0.02, -0.03, 0.01);
        let biased = initial_attitude(&(accel + b), &mag, &cfg);
        let dtheta = log_map(&(biased.inverse() * q));
        let sigma2 = cfg.imu.accel.initial_bias_sigma.powi(2);
        let predicted = init.p_att_accel_bias * b / sigma2;
        assert!(
            (dtheta - predicted).norm() < 1e-2 * dtheta.norm(),
            "{dtheta} vs {predicted}"
        );
    }
}
