//! The quadrotor of the dissertation (ch. 4.1–4.2, eq. 4.1, 4.8–4.18), generic over the
//! scalar so that the truth (f64) and the FSVD filter (dual numbers, for its Jacobians) run
//! the very same equations.
//!
//! Motors 1–4 sit at front, right, back, left: r_1 = l[1,0,0], r_2 = l[0,1,0],
//! r_3 = −l[1,0,0], r_4 = −l[0,1,0] (eq. 4.17).

use super::rotation::{dcm_nb, quaternion_rate};
use crate::config::VehicleConfig;
use nalgebra::{Quaternion, RealField, Vector3, Vector4};

/// Parameters of Table 4.1 in the scalar type of the computation.
#[derive(Debug, Clone, Copy)]
pub struct QuadrotorParams<T> {
    pub armature_resistance: T,
    pub motor_inertia: T,
    pub motor_flux: T,
    pub torque_per_thrust: T,
    pub bearing_friction: T,
    pub rot_drag: Vector3<T>,
    pub mass: T,
    pub arm: T,
    pub inertia: Vector3<T>,
    pub ct0: T,
    pub ct1: T,
    pub ct2: T,
    pub drag: Vector3<T>,
}

impl QuadrotorParams<f64> {
    pub fn from_config(c: &VehicleConfig) -> Self {
        Self {
            armature_resistance: c.armature_resistance_ohm,
            motor_inertia: c.motor_inertia_kgm2,
            motor_flux: c.motor_flux_vs,
            torque_per_thrust: c.torque_per_thrust_m,
            bearing_friction: c.bearing_friction_nms,
            rot_drag: Vector3::new(c.rot_drag_xy, c.rot_drag_xy, c.rot_drag_z),
            mass: c.mass_kg,
            arm: c.arm_m,
            inertia: Vector3::new(c.inertia_xy_kgm2, c.inertia_xy_kgm2, c.inertia_z_kgm2),
            ct0: c.thrust_ct0,
            ct1: c.thrust_ct1,
            ct2: c.thrust_ct2,
            drag: Vector3::new(c.drag_xy, c.drag_xy, c.drag_z),
        }
    }

    /// The same parameters in another scalar type (dual numbers for Jacobians).
    pub fn cast<T: RealField + Copy + From<f64>>(&self) -> QuadrotorParams<T> {
        let s = |x: f64| T::from(x);
        let v = |x: &Vector3<f64>| Vector3::new(s(x.x), s(x.y), s(x.z));
        QuadrotorParams {
            armature_resistance: s(self.armature_resistance),
            motor_inertia: s(self.motor_inertia),
            motor_flux: s(self.motor_flux),
            torque_per_thrust: s(self.torque_per_thrust),
            bearing_friction: s(self.bearing_friction),
            rot_drag: v(&self.rot_drag),
            mass: s(self.mass),
            arm: s(self.arm),
            inertia: v(&self.inertia),
            ct0: s(self.ct0),
            ct1: s(self.ct1),
            ct2: s(self.ct2),
            drag: v(&self.drag),
        }
    }

    /// Rotor speed at which a motor holds `thrust` with inflow `v1`, by inverting eq. 4.16.
    pub fn speed_for_thrust(&self, thrust: f64, v1: f64) -> f64 {
        let rhs = thrust.max(0.0) + self.ct2 * v1.abs() * v1;
        let b = self.ct1 * v1;
        let disc = (b * b + 4.0 * self.ct0 * rhs.max(0.0)).max(0.0);
        ((-b + disc.sqrt()) / (2.0 * self.ct0)).max(0.0)
    }

    /// Steady-state voltage that holds a rotor at `omega` producing `thrust` (ω̇ = 0 in eq. 4.12).
    pub fn steady_state_voltage(&self, omega: f64, thrust: f64) -> f64 {
        let current = (self.torque_per_thrust * thrust + self.bearing_friction * omega) / self.motor_flux;
        self.armature_resistance * current + self.motor_flux * omega
    }

    /// Steady-state rotor speed for a constant voltage with inflow `v1`.
    pub fn steady_state_speed(&self, voltage: f64, v1: f64) -> f64 {
        // Ψ(U − Ψω)/R_A = k_T (C_T0 ω² + C_T1 v1 ω − C_T2 |v1| v1) + k_m ω, a quadratic in ω.
        let a = self.torque_per_thrust * self.ct0;
        let b = self.torque_per_thrust * self.ct1 * v1
            + self.bearing_friction
            + self.motor_flux.powi(2) / self.armature_resistance;
        let c =
            -(self.motor_flux * voltage / self.armature_resistance + self.torque_per_thrust * self.ct2 * v1.abs() * v1);
        ((-b + (b * b - 4.0 * a * c).max(0.0).sqrt()) / (2.0 * a)).max(0.0)
    }

    /// Rotor speed and voltage of a hover at weight `mass · g`, per motor.
    pub fn hover(&self, g: f64) -> (f64, f64) {
        let thrust = self.mass * g / 4.0;
        let omega = self.speed_for_thrust(thrust, 0.0);
        (omega, self.steady_state_voltage(omega, thrust))
    }
}

/// Body-frame position of rotor i (0-based), eq. 4.17.
pub fn rotor_position<T: RealField + Copy>(arm: T, i: usize) -> Vector3<T> {
    let z = T::zero();
    match i {
        0 => Vector3::new(arm, z, z),
        1 => Vector3::new(z, arm, z),
        2 => Vector3::new(-arm, z, z),
        _ => Vector3::new(z, -arm, z),
    }
}

/// What the rotors and the air do to the body at one instant.
#[derive(Debug, Clone, Copy)]
pub struct RotorOutput<T> {
    /// Thrust per rotor F_i, N (eq. 4.16).
    pub thrust: Vector4<T>,
    /// Motor currents I_i, A (eq. 4.8).
    pub current: Vector4<T>,
    /// dω_i/dt, rad/s² (eq. 4.12).
    pub motor_accel: Vector4<T>,
    /// F_M + drag, body frame, N (eq. 4.18, 4.1b).
    pub force_b: Vector3<T>,
    /// M_M − C_m ω∘|ω|, body frame, N m (eq. 4.18, 4.1d).
    pub moment_b: Vector3<T>,
}

/// Rotor thrusts, motor dynamics, aerodynamic force and moment (eq. 4.8–4.18, 4.1b, 4.1d).
pub fn rotor_output<T: RealField + Copy>(
    p: &QuadrotorParams<T>,
    v_b: &Vector3<T>,
    omega_b: &Vector3<T>,
    motor_omega: &Vector4<T>,
    voltage: &Vector4<T>,
) -> RotorOutput<T> {
    let mut thrust = Vector4::zeros();
    let mut current = Vector4::zeros();
    let mut motor_accel = Vector4::zeros();
    for i in 0..4 {
        let r = rotor_position(p.arm, i);
        // Inflow: the rotor's velocity along body −z (positive when climbing), eq. 4.17.
        let v1 = -(v_b + omega_b.cross(&r)).z;
        let w = motor_omega[i];
        thrust[i] = p.ct0 * w * w + p.ct1 * v1 * w - p.ct2 * v1.abs() * v1;
        current[i] = (voltage[i] - p.motor_flux * w) / p.armature_resistance;
        motor_accel[i] =
            (p.motor_flux * current[i] - p.torque_per_thrust * thrust[i] - p.bearing_friction * w) / p.motor_inertia;
    }
    let total = thrust[0] + thrust[1] + thrust[2] + thrust[3];
    let drag = -p.drag.component_mul(&v_b.component_mul(&v_b.abs()));
    let force_b = Vector3::new(T::zero(), T::zero(), -total) + drag;
    let reaction = current * p.motor_flux; // M_i = Ψ I_i, eq. 4.9
    let moment_m = Vector3::new(
        p.arm * (thrust[3] - thrust[1]),
        p.arm * (thrust[0] - thrust[2]),
        -reaction[0] + reaction[1] - reaction[2] + reaction[3],
    );
    let moment_b = moment_m - p.rot_drag.component_mul(&omega_b.component_mul(&omega_b.abs()));
    RotorOutput {
        thrust,
        current,
        motor_accel,
        force_b,
        moment_b,
    }
}

/// Time derivative of the rigid-body and motor state, eq. 4.1a–d with 4.12.
#[derive(Debug, Clone, Copy)]
pub struct Derivative<T> {
    pub p_n: Vector3<T>,
    pub v_b: Vector3<T>,
    pub q: Quaternion<T>,
    pub omega_b: Vector3<T>,
    pub motor_omega: Vector4<T>,
    /// Specific force (all non-gravitational forces over mass), body frame: what an ideal
    /// accelerometer measures. Equal to v̇_b + ω × v_b − C_bn g_n (docs/design.md, "Sensors").
    pub specific_force_b: Vector3<T>,
}

/// Forces and moments from outside the model (ground contact, a disturbance moment).
#[derive(Debug, Clone, Copy)]
pub struct External<T> {
    pub force_b: Vector3<T>,
    pub moment_b: Vector3<T>,
}

impl<T: RealField + Copy> External<T> {
    pub fn none() -> Self {
        Self {
            force_b: Vector3::zeros(),
            moment_b: Vector3::zeros(),
        }
    }
}

#[allow(clippy::too_many_arguments)]
pub fn derivative<T: RealField + Copy>(
    p: &QuadrotorParams<T>,
    gravity: T,
    q: &Quaternion<T>,
    v_b: &Vector3<T>,
    omega_b: &Vector3<T>,
    motor_omega: &Vector4<T>,
    voltage: &Vector4<T>,
    external: &External<T>,
) -> Derivative<T> {
    let c_nb = dcm_nb(q);
    let rotors = rotor_output(p, v_b, omega_b, motor_omega, voltage);
    let specific_force_b = (rotors.force_b + external.force_b) / p.mass;
    let g_n = Vector3::new(T::zero(), T::zero(), gravity);
    let v_b_dot = specific_force_b + c_nb.transpose() * g_n - omega_b.cross(v_b);
    let j_omega = p.inertia.component_mul(omega_b);
    let omega_dot = (rotors.moment_b + external.moment_b - omega_b.cross(&j_omega)).component_div(&p.inertia);
    Derivative {
        p_n: c_nb * v_b,
        v_b: v_b_dot,
        q: quaternion_rate(q, omega_b),
        omega_b: omega_dot,
        motor_omega: rotors.motor_accel,
        specific_force_b,
    }
}
