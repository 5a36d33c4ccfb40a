//! Cascaded flight controller (ch. 4.2.5, Fig. 4.9–4.10): position → acceleration → thrust
//! vector and attitude → body rates → moments; the inverse mixer of eq. 4.18 turns force and
//! moments into four thrusts, and the inverse of eq. 4.16 with the steady-state motor turns
//! thrusts into voltages, with the current inflow. A per-motor speed loop (as an ESC runs)
//! shortens the ≈ 80 ms motor lag.
//!
//! At tick k it computes from the state valid at t_k and stamps its command t_{k+1}: the
//! command applies as a zero-order hold over [t_{k+1}, t_{k+2}) (docs/design.md, "Clocks").
//!
//! Take-off and landing as autopilots fly them on an estimate: until the vehicle has climbed
//! clear of the ground it climbs level, with no horizontal position feedback and no integrator
//! running, so an estimate's error cannot drag it across the ground; when the demand says
//! *be on the ground* while it still flies, it descends at a fixed speed over the demanded
//! point until its land detector (low collective, no motion, for a while) says it has landed,
//! and only then idles the motors and sets *landed*.

use crate::config::{ControllerConfig, VehicleConfig};
use crate::messages::TICK_NS;
use crate::messages::{Estimate, MotorCommand, TruthState, COMMAND_MODE_VOLTAGE};
use crate::models::quadrotor::{rotor_position, QuadrotorParams};
use crate::models::rotation::{from_wxyz, log_map};
use crate::scenario::trajectory::Reference;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3, Vector4};

/// The state the controller closes its loops on (from truth or from an estimate).
#[derive(Debug, Clone, Copy)]
pub struct Feedback {
    pub p_n: Vector3<f64>,
    pub v_n: Vector3<f64>,
    pub q_nb: UnitQuaternion<f64>,
    pub omega_b: Vector3<f64>,
    /// Rotor speeds, when the source knows them (truth, FSVD); the speed loop is off otherwise.
    pub motor_omega: Option<Vector4<f64>>,
}

impl Feedback {
    pub fn from_truth(t: &TruthState) -> Self {
        Feedback {
            p_n: Vector3::from(t.p_n_m),
            v_n: Vector3::from(t.v_n_mps),
            q_nb: from_wxyz(t.q_nb),
            omega_b: Vector3::from(t.omega_b_radps),
            motor_omega: Some(Vector4::from(t.motor_omega_radps)),
        }
    }

    /// From a filter's estimate: rotor speeds only where the filter estimates them.
    pub fn from_estimate(e: &Estimate) -> Self {
        let omega = Vector3::from(e.omega_b_radps);
        let motors = Vector4::from(e.motor_omega_radps);
        Feedback {
            p_n: Vector3::from(e.p_n_m),
            v_n: Vector3::from(e.v_n_mps),
            q_nb: from_wxyz(e.q_nb),
            omega_b: if omega.iter().all(|w| w.is_finite()) {
                omega
            } else {
                Vector3::zeros()
            },
            motor_omega: motors.iter().all(|w| w.is_finite()).then_some(motors),
        }
    }
}

pub struct FlightController {
    cfg: ControllerConfig,
    params: QuadrotorParams<f64>,
    battery_v: f64,
    gravity: f64,
    integral: Vector3<f64>,
    landed: bool,
    /// Where and when (down m, ns) the current take-off left the ground, until the vehicle is
    /// clear of it.
    takeoff_from: Option<(f64, u64)>,
    /// Since when the land detector has seen a landed vehicle, ns.
    touchdown_since_ns: Option<u64>,
}

/// Height above the take-off point at which the vehicle counts as clear of the ground, m, or
/// the time after the command to climb, ns: a slow climb must not fly long without horizontal
/// feedback, where an estimate's tilt error would carry it away.
const CLEARANCE_M: f64 = 0.3;
const CLEARANCE_NS: u64 = 2_500_000_000;
/// Descent speed of a landing once the demand has reached the ground, m/s.
const LANDING_SPEED_MPS: f64 = 0.4;
/// The land detector: collective below this fraction of the weight and speed below
/// `LANDED_SPEED_MPS`, for `LANDED_FOR_NS`.
const LANDED_COLLECTIVE: f64 = 0.92;
const LANDED_SPEED_MPS: f64 = 0.15;
const LANDED_FOR_NS: u64 = 500_000_000;

impl FlightController {
    pub fn new(cfg: &ControllerConfig, vehicle: &VehicleConfig, gravity: f64) -> Self {
        Self {
            cfg: cfg.clone(),
            params: QuadrotorParams::from_config(vehicle),
            battery_v: vehicle.battery_v,
            gravity,
            integral: Vector3::zeros(),
            landed: true,
            takeoff_from: None,
            touchdown_since_ns: None,
        }
    }

    /// The command that applies from t = 0 until the first computed one (t_1): idle, landed.
    pub fn initial_command(&self) -> MotorCommand {
        self.command(0, [self.cfg.idle_voltage_v; 4])
    }

    fn command(&self, t_valid_ns: u64, voltage_v: [f64; 4]) -> MotorCommand {
        MotorCommand {
            t_valid_ns,
            voltage_v,
            pwm: [f64::NAN; 4],
            battery_v: self.battery_v,
            landed: self.landed as u8,
            armed: 1,
            mode: COMMAND_MODE_VOLTAGE,
            ..Default::default()
        }
    }

    /// The command computed at tick `t_k_ns`, valid from `t_k_ns + 10 ms`.
    pub fn step(&mut self, t_k_ns: u64, reference: &Reference, fb: &Feedback) -> MotorCommand {
        let t_valid = t_k_ns + TICK_NS;
        if self.landed && reference.on_ground_phase {
            self.integral = Vector3::zeros();
            return self.command(t_valid, [self.cfg.idle_voltage_v; 4]);
        }
        let p = &self.params;
        let gains = &self.cfg.position;
        let dt = TICK_NS as f64 * 1e-9;
        let kp = Vector3::new(gains.kp_xy, gains.kp_xy, gains.kp_z);
        let kd = Vector3::new(gains.kd_xy, gains.kd_xy, gains.kd_z);
        let ki = Vector3::new(gains.ki_xy, gains.ki_xy, gains.ki_z);

        // Position loop → acceleration demand (NED).
        let mut e_p = reference.p_n - fb.p_n;
        let mut e_v = reference.v_n - fb.v_n;
        let mut a_ref = reference.a_n;
        let landing = reference.on_ground_phase;
        if landing {
            // The demand is on the ground but the vehicle is not: sink at the landing speed.
            e_p.z = 0.0;
            e_v.z = LANDING_SPEED_MPS - fb.v_n.z;
            a_ref = Vector3::zeros();
        }
        if self.landed {
            self.takeoff_from = Some((fb.p_n.z, t_k_ns));
        }
        let clear = self
            .takeoff_from
            .is_none_or(|(down, t0)| fb.p_n.z < down - CLEARANCE_M || t_k_ns >= t0 + CLEARANCE_NS);
        if clear {
            self.takeoff_from = None;
            self.integral += e_p * dt;
        } else {
            // Still on or near the ground: climb level, whatever the estimate says of the
            // horizontal position.
            e_p.x = 0.0;
            e_p.y = 0.0;
            e_v.x = 0.0;
            e_v.y = 0.0;
            a_ref.x = 0.0;
            a_ref.y = 0.0;
        }
        let limit = gains.integral_limit_mps2;
        let integral_term = ki.component_mul(&self.integral).map(|a| a.clamp(-limit, limit));
        // Anti-windup: keep the stored integral at the clamp.
        for i in 0..3 {
            if ki[i] > 0.0 {
                self.integral[i] = integral_term[i] / ki[i];
            }
        }
        let a_cmd = a_ref + kp.component_mul(&e_p) + kd.component_mul(&e_v) + integral_term;

        // Thrust vector: m (a − g) minus the drag the air applies at the current velocity.
        let c_nb = fb.q_nb.to_rotation_matrix().into_inner();
        let v_b = c_nb.transpose() * fb.v_n;
        let drag_n = c_nb * -p.drag.component_mul(&v_b.component_mul(&v_b.abs()));
        let mut f_des = (a_cmd - Vector3::new(0.0, 0.0, self.gravity)) * p.mass - drag_n;
        // Tilt limit: keep the vertical part, shrink the horizontal part.
        let max_tilt = self.cfg.max_tilt_deg.to_radians();
        let up = (-f_des.z).max(0.1 * p.mass * self.gravity);
        let horizontal = f_des.xy();
        let max_h = up * max_tilt.tan();
        let h = if horizontal.norm() > max_h {
            horizontal * (max_h / horizontal.norm())
        } else {
            horizontal
        };
        f_des = Vector3::new(h.x, h.y, -up);

        // Desired attitude: body z against the thrust, body x towards the demanded heading.
        let b3 = -f_des.normalize();
        let heading = Vector3::new(reference.yaw.cos(), reference.yaw.sin(), 0.0);
        let b2 = b3.cross(&heading).normalize();
        let b1 = b2.cross(&b3);
        let q_des = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
            b1, b2, b3,
        ])));

        // Attitude loop → body-rate demand, with the heading rate fed forward.
        let e_att = log_map(&(fb.q_nb.inverse() * q_des));
        let k_att = Vector3::new(
            self.cfg.attitude.kp_roll_pitch,
            self.cfg.attitude.kp_roll_pitch,
            self.cfg.attitude.kp_yaw,
        );
        let omega_des = k_att.component_mul(&e_att) + c_nb.transpose() * Vector3::new(0.0, 0.0, reference.yaw_rate);

        // Rate loop → moments, cancelling gyroscopic and rotational-drag moments.
        let k_rate = Vector3::new(
            self.cfg.rate.kp_roll_pitch,
            self.cfg.rate.kp_roll_pitch,
            self.cfg.rate.kp_yaw,
        );
        let alpha = k_rate.component_mul(&(omega_des - fb.omega_b));
        let w = fb.omega_b;
        let moment = p.inertia.component_mul(&alpha)
            + w.cross(&p.inertia.component_mul(&w))
            + p.rot_drag.component_mul(&w.component_mul(&w.abs()));

        // Collective thrust along the actual body axis.
        let thrust_axis = c_nb * Vector3::new(0.0, 0.0, -1.0);
        let total = f_des.dot(&thrust_axis).max(0.0);
        let weight = p.mass * self.gravity;
        if self.landed && total >= weight {
            self.landed = false;
        }
        if landing && total < LANDED_COLLECTIVE * weight && fb.v_n.norm() < LANDED_SPEED_MPS {
            let since = *self.touchdown_since_ns.get_or_insert(t_k_ns);
            if t_k_ns >= since + LANDED_FOR_NS {
                self.landed = true;
                self.touchdown_since_ns = None;
                self.integral = Vector3::zeros();
                return self.command(t_valid, [self.cfg.idle_voltage_v; 4]);
            }
        } else {
            self.touchdown_since_ns = None;
        }

        // Inverse mixer (eq. 4.18 with M_i ≈ k_T F_i in steady state).
        let (l, kt) = (p.arm, p.torque_per_thrust);
        let base = total / 4.0;
        let mut thrust = Vector4::new(
            base + moment.y / (2.0 * l) - moment.z / (4.0 * kt),
            base - moment.x / (2.0 * l) + moment.z / (4.0 * kt),
            base - moment.y / (2.0 * l) - moment.z / (4.0 * kt),
            base + moment.x / (2.0 * l) + moment.z / (4.0 * kt),
        );
        let max_speed = p.steady_state_speed(self.battery_v, 0.0);
        let max_thrust = p.ct0 * max_speed * max_speed;
        thrust = thrust.map(|f| f.clamp(0.0, max_thrust));

        // Thrust → voltage with each rotor's inflow, plus the motor-speed loop.
        let mut voltage = [0.0; 4];
        for i in 0..4 {
            let v1 = -(v_b + fb.omega_b.cross(&rotor_position(l, i))).z;
            let omega_des = p.speed_for_thrust(thrust[i], v1);
            let mut u = p.steady_state_voltage(omega_des, thrust[i]);
            if let Some(measured) = fb.motor_omega {
                let gain = p.armature_resistance * p.motor_inertia * self.cfg.motor_speed_gain_per_s / p.motor_flux;
                u += gain * (omega_des - measured[i]);
            }
            voltage[i] = u.clamp(0.0, self.battery_v);
        }
        self.command(t_valid, voltage)
    }
}
