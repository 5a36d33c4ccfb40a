//! The simulated ground vehicle (the ground-vehicle issue, docs/design.md, "Models"): a
//! kinematic car on a flat road, driven by a speed and yaw-rate profile with turns, a stop and
//! a stretch "among buildings" where the scenario takes the GNSS away. The device (IMU) sits in
//! the car with a mounting pitch and yaw, as on the comma2k19 drive, so the filters' mounting
//! states are validated against a known truth.
//!
//! Kinematics in the car frame c (x forward, y right, z down): v_n = s·[cos ψ, sin ψ, 0],
//! ω_c = [0, 0, r], and the specific force the IMU feels is f_c = [ṡ, s·r, −g] (NED gravity
//! down); the device sees f_b = C_cbᵀ f_c and ω_b = C_cbᵀ ω_c (no lever arm: the IMU is at the
//! car's reference point, which is also its GNSS antenna's).

use crate::filters::ground::car_from_device;
use crate::messages::TruthState;
use crate::messages::TICK_NS;
use crate::models::rotation::to_wxyz;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// What the driver does at time t: longitudinal acceleration (m/s²) and yaw rate (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveInput {
    pub accel_mps2: f64,
    pub yaw_rate_radps: f64,
}

/// Speed at the start of `ground_drive_v1`: the car is already moving, m/s.
pub const GROUND_DRIVE_V1_START_SPEED_MPS: f64 = 12.0;

/// The frozen ground drive (120 s, ≈ 1.54 km): cruise north at 12 m/s, speed up to 15, a
/// 90° right turn, east, brake to a 7.5 s stop at a light, away again, a 90° left turn,
/// north past the "buildings" (the scenario's GNSS outage, 75–95 s), an S-bend, cruise.
pub fn ground_drive_v1(t_s: f64) -> DriveInput {
    let turn = std::f64::consts::FRAC_PI_2 / 10.0;
    let (accel_mps2, yaw_rate_radps) = match t_s {
        t if t < 10.0 => (0.0, 0.0),
        t if t < 15.0 => (0.6, 0.0),
        t if t < 25.0 => (0.0, turn),
        t if t < 40.0 => (0.0, 0.0),
        t if t < 47.5 => (-2.0, 0.0),
        t if t < 55.0 => (0.0, 0.0),
        t if t < 62.5 => (2.0, 0.0),
        t if t < 72.5 => (0.0, -turn),
        t if t < 100.0 => (0.0, 0.0),
        t if t < 110.0 => (0.0, 0.12 * (2.0 * std::f64::consts::PI * (t - 100.0) / 10.0).sin()),
        _ => (0.0, 0.0),
    };
    DriveInput {
        accel_mps2,
        yaw_rate_radps,
    }
}

/// When `rover_drive_v1` first moves, s: it stands before.
pub const ROVER_DRIVE_V1_FIRST_MOTION_S: f64 = 5.0;

/// The frozen rover drive (300 s, ≈ 170 m): standing 5 s, away north to 0.5 m/s, a 90° right
/// turn, up to 1.0 m/s, a 90° left turn, down to a 0.2 m/s crawl, up to 0.8 m/s, a 180° right
/// turn, an S-bend, down to 0.2 m/s with a gentle 45° left turn to the end. Slow enough that
/// a fix's course alone is a poor heading, and no odometer: the start and the heading lean on
/// the GNSS velocity, the magnetometer and the car's constraint.
pub fn rover_drive_v1(t_s: f64) -> DriveInput {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    let (accel_mps2, yaw_rate_radps) = match t_s {
        t if t < ROVER_DRIVE_V1_FIRST_MOTION_S => (0.0, 0.0),
        t if t < 10.0 => (0.1, 0.0),
        t if t < 40.0 => (0.0, 0.0),
        t if t < 60.0 => (0.0, FRAC_PI_2 / 20.0),
        t if t < 70.0 => (0.05, 0.0),
        t if t < 100.0 => (0.0, 0.0),
        t if t < 120.0 => (0.0, -FRAC_PI_2 / 20.0),
        t if t < 136.0 => (-0.05, 0.0),
        t if t < 166.0 => (0.0, 0.0),
        t if t < 176.0 => (0.06, 0.0),
        t if t < 206.0 => (0.0, PI / 30.0),
        t if t < 240.0 => (0.0, 0.0),
        t if t < 260.0 => (0.0, 0.1 * (2.0 * PI * (t - 240.0) / 20.0).sin()),
        t if t < 270.0 => (-0.06, 0.0),
        _ => (0.0, -FRAC_PI_4 / 30.0),
    };
    DriveInput {
        accel_mps2,
        yaw_rate_radps,
    }
}

/// Integration steps per 10 ms tick.
const SUBSTEPS: u32 = 4;

/// The car's state, integrated exactly for piecewise-constant inputs up to the trapezoid in
/// position.
pub struct CarDrive {
    t_ns: u64,
    p_n: Vector3<f64>,
    speed_mps: f64,
    yaw_rad: f64,
    gravity: f64,
    c_cb: Matrix3<f64>,
    profile: fn(f64) -> DriveInput,
}

impl CarDrive {
    /// At the origin heading north at `speed_mps`, the device mounted at (pitch, yaw) rad.
    pub fn new(profile: fn(f64) -> DriveInput, speed_mps: f64, mount_rad: [f64; 2], gravity: f64) -> Self {
        Self {
            t_ns: 0,
            p_n: Vector3::zeros(),
            speed_mps,
            yaw_rad: 0.0,
            gravity,
            c_cb: car_from_device(mount_rad[0], mount_rad[1]).0,
            profile,
        }
    }

    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    /// Advances one 10 ms tick. A car does not reverse: braking stops at zero speed.
    pub fn step_tick(&mut self) {
        let dt = TICK_NS as f64 * 1e-9 / SUBSTEPS as f64;
        for _ in 0..SUBSTEPS {
            let input = (self.profile)(self.t_ns as f64 * 1e-9);
            let v0 = self.velocity_n();
            self.speed_mps = (self.speed_mps + input.accel_mps2 * dt).max(0.0);
            self.yaw_rad += input.yaw_rate_radps * dt;
            self.p_n += (v0 + self.velocity_n()) * (0.5 * dt);
            self.t_ns += TICK_NS / SUBSTEPS as u64;
        }
    }

    fn velocity_n(&self) -> Vector3<f64> {
        Vector3::new(self.yaw_rad.cos(), self.yaw_rad.sin(), 0.0) * self.speed_mps
    }

    /// The truth of the device at the current time.
    pub fn sample(&self) -> TruthState {
        let input = (self.profile)(self.t_ns as f64 * 1e-9);
        // At a standstill the driver's brake holds the car: no acceleration.
        let accel = if self.speed_mps > 0.0 {
            input.accel_mps2
        } else {
            input.accel_mps2.max(0.0)
        };
        let f_c = Vector3::new(accel, self.speed_mps * input.yaw_rate_radps, -self.gravity);
        let omega_c = Vector3::new(0.0, 0.0, input.yaw_rate_radps);
        let c_nc = Rotation3::from_axis_angle(&Vector3::z_axis(), self.yaw_rad).into_inner();
        let c_nb = c_nc * self.c_cb;
        let q_nb = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_nb));
        let v_n = self.velocity_n();
        TruthState {
            t_valid_ns: self.t_ns,
            p_n_m: self.p_n.into(),
            v_n_mps: v_n.into(),
            v_b_mps: (c_nb.transpose() * v_n).into(),
            q_nb: to_wxyz(&q_nb),
            omega_b_radps: (self.c_cb.transpose() * omega_c).into(),
            specific_force_b_mps2: (self.c_cb.transpose() * f_c).into(),
            motor_omega_radps: [f64::NAN; 4],
            applied_voltage_v: [f64::NAN; 4],
            on_ground: 1,
            ..Default::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The profile's geometry: back to heading north after the two turns, stopped at 50 s,
    /// and the specific force's horizontal part is the velocity's rate of change.
    #[test]
    fn the_drive_turns_stops_and_its_specific_force_is_its_acceleration() {
        let g = 9.81;
        let mut car = CarDrive::new(ground_drive_v1, GROUND_DRIVE_V1_START_SPEED_MPS, [-0.066, 0.016], g);
        let mut previous = car.sample();
        let mut worst: f64 = 0.0;
        while car.time_ns() < 120 * 1_000_000_000 {
            car.step_tick();
            let s = car.sample();
            let t = s.t_valid_ns as f64 * 1e-9;
            if t == 50.0 {
                assert!(Vector3::from(s.v_n_mps).norm() < 1e-9, "stopped at the light");
            }
            // Away from the profile's switching instants, f_n + g_n = dv/dt.
            let q = crate::models::rotation::from_wxyz(s.q_nb);
            let a_n = q * Vector3::from(s.specific_force_b_mps2) + Vector3::new(0.0, 0.0, g);
            let dv = (Vector3::from(s.v_n_mps) - Vector3::from(previous.v_n_mps)) / 0.01;
            let switching = [10.0, 15.0, 25.0, 40.0, 47.5, 55.0, 62.5, 72.5, 100.0, 110.0]
                .iter()
                .any(|x| (t - x).abs() < 0.02);
            if !switching {
                worst = worst.max((a_n - dv).norm());
            }
            previous = s;
        }
        assert!(worst < 0.02, "specific force against dv/dt: {worst}");
        let yaw = crate::eval::ground::yaw_of(previous.q_nb);
        // The device's yaw is the car's (north, 0) plus its mounting yaw.
        assert!((yaw - 0.016).abs() < 1e-6, "{yaw}");
    }

    /// The rover stands its first 5 s, then never leaves 0.2–1.0 m/s, and covers ≈ 170 m.
    #[test]
    fn the_rover_stands_then_drives_between_0_2_and_1_m_s() {
        let mut car = CarDrive::new(rover_drive_v1, 0.0, [0.0, 0.0], 9.81);
        let mut distance = 0.0;
        while car.time_ns() < 300 * 1_000_000_000 {
            car.step_tick();
            let s = car.sample();
            let t = s.t_valid_ns as f64 * 1e-9;
            let speed = Vector3::from(s.v_n_mps).norm();
            distance += speed * 0.01;
            if t <= ROVER_DRIVE_V1_FIRST_MOTION_S {
                assert_eq!(speed, 0.0, "standing at {t} s");
            } else if t > 10.0 {
                assert!((0.2 - 1e-6..=1.0 + 1e-6).contains(&speed), "{speed} m/s at {t} s");
            }
        }
        assert!((150.0..190.0).contains(&distance), "{distance} m");
    }
}
