//! The quadrotor of the dissertation (ch. 4.1–4.2, eq. 4.1, 4.8–4.18), generic over the
//! scalar so that the truth (f64) and the FSVD filter (dual numbers, for its Jacobians) run
//! the very same equations.
//!
//! Motors 1–4 sit at front, right, back, left: r_1 = l[1,0,0], r_2 = l[0,1,0],
//! r_3 = −l[1,0,0], r_4 = −l[0,1,0] (eq. 4.17).

use super::rotation::{dcm_nb, quaternion_rate, skew};
use crate::config::VehicleConfig;
use nalgebra::{Matrix3, Quaternion, RealField, SMatrix, Vector3, Vector4};
use std::ops::AddAssign;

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

/// Columns of `flight_jacobian`: the body velocity, the body-side attitude error
/// q ⊗ Exp(δθ), the body rate, the rotor speeds, then the logarithms of C_T0, k_T and the mass
/// (a relative change of each).
pub const JAC_V: usize = 0;
pub const JAC_ATT: usize = 3;
pub const JAC_W: usize = 6;
pub const JAC_WM: usize = 9;
pub const JAC_LN_CT0: usize = 13;
pub const JAC_LN_KT: usize = 14;
pub const JAC_LN_MASS: usize = 15;
pub const JAC_COLUMNS: usize = 16;
/// Rows of `flight_jacobian`: v̇_b, ω̇_b, the rotor accelerations and the specific force.
pub const JAC_ROW_V: usize = 0;
pub const JAC_ROW_W: usize = 3;
pub const JAC_ROW_WM: usize = 6;
pub const JAC_ROW_F: usize = 10;
pub const JAC_ROWS: usize = 13;

/// ∂[v̇_b, ω̇_b, ω̇_M, f_b] / ∂[δv_b, δθ, δω_b, δω_M, δln C_T0, δln k_T, δln m] of `derivative`
/// with no external force, in closed form: the filters take it every tick, and 16-wide dual
/// numbers through the same equations cost several times more (the tests hold the two equal).
/// The position does not enter the flight model.
#[allow(clippy::too_many_arguments)]
pub fn flight_jacobian(
    p: &QuadrotorParams<f64>,
    gravity: f64,
    q: &Quaternion<f64>,
    v_b: &Vector3<f64>,
    omega_b: &Vector3<f64>,
    motor_omega: &Vector4<f64>,
    voltage: &Vector4<f64>,
) -> SMatrix<f64, JAC_ROWS, JAC_COLUMNS> {
    let mut jac = SMatrix::<f64, JAC_ROWS, JAC_COLUMNS>::zeros();
    let rotors = rotor_output(p, v_b, omega_b, motor_omega, voltage);
    let (j_m, psi, r_a) = (p.motor_inertia, p.motor_flux, p.armature_resistance);
    // Moment arms of each rotor's thrust about x and y, and the sign of its reaction about z
    // (eq. 4.18).
    let arm_x = [0.0, -p.arm, 0.0, p.arm];
    let arm_y = [p.arm, 0.0, -p.arm, 0.0];
    let reaction_z = [-1.0, 1.0, -1.0, 1.0];
    // Specific force and moment by the rotors, before the division by mass and inertia.
    let mut df = SMatrix::<f64, 3, JAC_COLUMNS>::zeros();
    let mut dm = SMatrix::<f64, 3, JAC_COLUMNS>::zeros();
    for i in 0..4 {
        let r = rotor_position(p.arm, i);
        let v1 = -(v_b + omega_b.cross(&r)).z;
        let w = motor_omega[i];
        // ∂v1/∂v_b = −e_z, ∂v1/∂ω_b = (−r_y, r_x, 0).
        let dv1_dw = Vector3::new(-r.y, r.x, 0.0);
        let dt_dw = 2.0 * p.ct0 * w + p.ct1 * v1;
        let dt_dv1 = p.ct1 * w - 2.0 * p.ct2 * v1.abs();
        let dt_dln_ct0 = p.ct0 * w * w;
        // The thrust's row: ∂F_i over the columns it depends on.
        let mut dt = SMatrix::<f64, 1, JAC_COLUMNS>::zeros();
        dt[JAC_V + 2] = -dt_dv1;
        for k in 0..3 {
            dt[JAC_W + k] = dt_dv1 * dv1_dw[k];
        }
        dt[JAC_WM + i] = dt_dw;
        dt[JAC_LN_CT0] = dt_dln_ct0;
        for c in 0..JAC_COLUMNS {
            df[(2, c)] -= dt[c];
            dm[(0, c)] += arm_x[i] * dt[c];
            dm[(1, c)] += arm_y[i] * dt[c];
        }
        // Reaction Ψ I_i with I_i = (U_i − Ψ ω_i) / R_A.
        dm[(2, JAC_WM + i)] += reaction_z[i] * -psi * psi / r_a;
        // ω̇_i = (Ψ I_i − k_T F_i − k_m ω_i) / J_M.
        let mut da = dt * (-p.torque_per_thrust / j_m);
        da[JAC_WM + i] += (-psi * psi / r_a - p.bearing_friction) / j_m;
        da[JAC_LN_KT] = -p.torque_per_thrust * rotors.thrust[i] / j_m;
        jac.row_mut(JAC_ROW_WM + i).copy_from(&da);
    }
    for k in 0..3 {
        df[(k, JAC_V + k)] += -2.0 * p.drag[k] * v_b[k].abs();
        dm[(k, JAC_W + k)] += -2.0 * p.rot_drag[k] * omega_b[k].abs();
    }
    let f = df / p.mass;
    let mut f_full = f;
    for k in 0..3 {
        f_full[(k, JAC_LN_MASS)] = -rotors.force_b[k] / p.mass;
    }
    jac.fixed_rows_mut::<3>(JAC_ROW_F).copy_from(&f_full);
    // v̇_b = f + C_bn g_n − ω × v: gravity turns with the attitude error, C_bn g_n → g_b + [g_b]× δθ.
    let g_b = dcm_nb(q).transpose() * Vector3::new(0.0, 0.0, gravity);
    let mut dv = f_full;
    dv.fixed_view_mut::<3, 3>(0, JAC_V).add_assign(&-skew(omega_b));
    dv.fixed_view_mut::<3, 3>(0, JAC_ATT).copy_from(&skew(&g_b));
    dv.fixed_view_mut::<3, 3>(0, JAC_W).add_assign(&skew(v_b));
    jac.fixed_rows_mut::<3>(JAC_ROW_V).copy_from(&dv);
    // ω̇_b = (M − ω × Jω) ⊘ J; ∂(ω × Jω)/∂ω = [ω]× J − [Jω]×.
    let j = &p.inertia;
    let gyroscopic = skew(omega_b) * Matrix3::from_diagonal(j) - skew(&j.component_mul(omega_b));
    dm.fixed_view_mut::<3, 3>(0, JAC_W).add_assign(&-gyroscopic);
    for k in 0..3 {
        jac.row_mut(JAC_ROW_W + k).copy_from(&(dm.row(k) / j[k]));
    }
    jac
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::VehicleConfig;
    use crate::models::rotation::exp_map;
    use nalgebra::{SVector, UnitQuaternion};

    /// [v̇_b, ω̇_b, ω̇_M, f_b] at the state moved by `d` over the columns of `flight_jacobian`.
    fn flattened(
        p: &QuadrotorParams<f64>,
        q: &Quaternion<f64>,
        x: (&Vector3<f64>, &Vector3<f64>, &Vector4<f64>),
        u: &Vector4<f64>,
        d: &SVector<f64, JAC_COLUMNS>,
    ) -> SVector<f64, JAC_ROWS> {
        let seg = |c: usize| Vector3::new(d[c], d[c + 1], d[c + 2]);
        let moved = QuadrotorParams {
            ct0: p.ct0 * d[JAC_LN_CT0].exp(),
            torque_per_thrust: p.torque_per_thrust * d[JAC_LN_KT].exp(),
            mass: p.mass * d[JAC_LN_MASS].exp(),
            ..*p
        };
        let wm = x.2 + Vector4::new(d[JAC_WM], d[JAC_WM + 1], d[JAC_WM + 2], d[JAC_WM + 3]);
        let r = derivative(
            &moved,
            9.81,
            &(q * exp_map(&seg(JAC_ATT))),
            &(x.0 + seg(JAC_V)),
            &(x.1 + seg(JAC_W)),
            &wm,
            u,
            &External::none(),
        );
        let mut out = SVector::<f64, JAC_ROWS>::zeros();
        out.fixed_rows_mut::<3>(JAC_ROW_V).copy_from(&r.v_b);
        out.fixed_rows_mut::<3>(JAC_ROW_W).copy_from(&r.omega_b);
        out.fixed_rows_mut::<4>(JAC_ROW_WM).copy_from(&r.motor_omega);
        out.fixed_rows_mut::<3>(JAC_ROW_F).copy_from(&r.specific_force_b);
        out
    }

    /// Every column against central differences, climbing and sinking (the inflow's |v1| on
    /// both sides), level and banked.
    #[test]
    fn the_flight_jacobian_matches_finite_differences() {
        let p = QuadrotorParams::from_config(&VehicleConfig::default());
        let u = Vector4::new(7.3, 7.0, 6.9, 7.2);
        let wm = Vector4::new(470.0, 500.0, 490.0, 480.0);
        for (v, w, q) in [
            (
                Vector3::new(2.5, -1.2, 0.4),
                Vector3::new(0.3, -0.5, 0.2),
                UnitQuaternion::identity(),
            ),
            (
                Vector3::new(-1.0, 3.0, -2.0),
                Vector3::new(-0.2, 0.4, -0.7),
                UnitQuaternion::from_euler_angles(0.2, -0.15, 1.3),
            ),
        ] {
            let q = *q.quaternion();
            let jac = flight_jacobian(&p, 9.81, &q, &v, &w, &wm, &u);
            let eps = 1e-6;
            for j in 0..JAC_COLUMNS {
                let mut d = SVector::<f64, JAC_COLUMNS>::zeros();
                d[j] = eps;
                let fd = (flattened(&p, &q, (&v, &w, &wm), &u, &d) - flattened(&p, &q, (&v, &w, &wm), &u, &-d))
                    / (2.0 * eps);
                let err = (fd - jac.column(j)).norm();
                assert!(err < 1e-6 * (1.0 + fd.norm()), "column {j}: {fd} vs {}", jac.column(j));
            }
        }
    }
}
