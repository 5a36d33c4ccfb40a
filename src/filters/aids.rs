//! The aids every filter shares, each written once (as PX4's aid sources are): a measurement
//! model on any `NavState`, its noise and its gate (the shell's), and its innovation record.
//! The measurement models themselves are in `aiding` and `ground`; a filter lists the aids it
//! fuses each sample with.

use super::aiding::*;
use super::ekf::Measurement;
use super::shell::{NavState, Outcome, Shell};
use super::AidingSet;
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
        let model = Barometer {
            position: S::POSITION,
            offset: S::BARO_OFFSET,
            origin_height_m: sh.ctx.frame.origin.height_m,
        };
        let m = model.measurement(x.p_n().z, x.baro_offset_pa(), baro, &sh.ctx.sensors);
        sh.apply(m, out)
    }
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
        let q = x.q_nb();
        let m = match sh.ctx.aiding {
            AidingSet::Thesis => {
                let c = q.to_rotation_matrix().into_inner();
                let p_att_n = c * sh.ekf.block3(S::ATTITUDE, S::ATTITUDE) * c.transpose();
                let Some(m) = mag_heading_measurement(S::ATTITUDE, &q, &p_att_n, mag, &sh.ctx.sensors) else {
                    return Outcome::default();
                };
                m
            }
            AidingSet::Full => mag_vector_measurement(S::ATTITUDE, &q, mag, &sh.ctx.sensors),
            AidingSet::Ground | AidingSet::GroundNoOdometer => return Outcome::default(),
        };
        sh.apply(m, out)
    }
}

/// A flight's GNSS: horizontal position (thesis) or position and velocity (full). A car's
/// GNSS, with its latencies, is `ground::CarAiding`'s.
pub fn fuse_gnss<S: NavState, const N: usize>(sh: &mut Shell<S, N>, gps: &Gps, out: &mut Vec<Innovation>) -> Outcome {
    let Some(x) = sh.x.as_ref() else {
        return Outcome::default();
    };
    let full = sh.ctx.aiding == AidingSet::Full;
    let dims = if full { 3 } else { 2 };
    let m = gps_position_measurement(S::POSITION, &x.p_n(), &sh.ctx.frame, gps, &sh.ctx.sensors, dims);
    let mut outcome = sh.apply(m, out);
    if full && gps.flags & GPS_FLAG_VELOCITY != 0 {
        let Some(x) = sh.x.as_ref() else { return outcome };
        let sv = gps_velocity_sigma(gps, &sh.ctx.sensors);
        let mut m = Measurement::new(
            SensorRank::Gps as u32,
            gps.seq,
            sh.t_ns,
            &gps.vel_n_mps,
            x.v_n().as_slice(),
            sv * sv,
        );
        m.h = x.v_n_jacobian();
        outcome |= sh.apply(m, out);
    }
    outcome
}

/// Extra standard deviation of the zero-rate aid beyond gyro noise, rad/s.
const ZERO_RATE_SIGMA: f64 = 1e-3;

/// A vehicle at rest: its velocity zero (to `LANDED_VELOCITY_SIGMA`) and its gyroscope
/// reading its bias, ω̃ = b_ω + noise — the INS's ground aids while landed.
pub fn fuse_at_rest<S: NavState, const N: usize>(
    sh: &mut Shell<S, N>,
    imu: &Imu,
    out: &mut Vec<Innovation>,
) -> Outcome {
    let Some(x) = sh.x.as_ref() else {
        return Outcome::default();
    };
    let mut zv = Measurement::new(
        AID_ZERO_VELOCITY,
        imu.seq,
        sh.t_ns,
        &[0.0; 3],
        x.v_n().as_slice(),
        LANDED_VELOCITY_SIGMA.powi(2),
    );
    zv.h = x.v_n_jacobian();
    let mut outcome = sh.apply(zv, out);
    let Some(x) = sh.x.as_ref() else { return outcome };
    let r = sh.ctx.sensors.imu.gyro.noise.powi(2) + ZERO_RATE_SIGMA.powi(2);
    let zr = Measurement::new(
        AID_ZERO_RATE,
        imu.seq,
        sh.t_ns,
        &imu.gyro_b_radps,
        x.gyro_bias().as_slice(),
        r,
    )
    .observes(S::GYRO_BIAS);
    outcome |= sh.apply(zr, out);
    outcome
}
