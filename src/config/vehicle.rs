//! The quadrotor's physical parameters (dissertation Table 4.1, docs/design.md, "Models").

use super::{ConfigError, Validate, Validator};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleConfig {
    /// Armature resistance R_A, Ω.
    pub armature_resistance_ohm: f64,
    /// Rotor + motor inertia J_M, kg m².
    pub motor_inertia_kgm2: f64,
    /// Motor flux constant Ψ, V s/rad (= N m/A).
    pub motor_flux_vs: f64,
    /// Load torque per thrust k_T, m (rotor drag torque = k_T · F).
    pub torque_per_thrust_m: f64,
    /// Bearing friction k_m, N m s/rad (not identified in the dissertation: 0).
    pub bearing_friction_nms: f64,
    /// Rotational drag C_m about x and y, N m s².
    pub rot_drag_xy: f64,
    /// Rotational drag C_m about z, N m s².
    pub rot_drag_z: f64,
    /// Mass m, kg.
    pub mass_kg: f64,
    /// Arm length l (centre to rotor), m.
    pub arm_m: f64,
    /// Inertia J_x = J_y, kg m².
    pub inertia_xy_kgm2: f64,
    /// Inertia J_z, kg m².
    pub inertia_z_kgm2: f64,
    /// Thrust coefficient C_T0, N s².
    pub thrust_ct0: f64,
    /// Inflow coupling C_T1, N s/m.
    pub thrust_ct1: f64,
    /// Inflow drag C_T2, N s²/m².
    pub thrust_ct2: f64,
    /// Translational drag C_w along body x and y, N s²/m².
    pub drag_xy: f64,
    /// Translational drag C_w along body z, N s²/m².
    pub drag_z: f64,
    /// Battery voltage U_bat (4S LiPo), V: commands are clamped to [0, U_bat].
    pub battery_v: f64,
    pub ground: GroundConfig,
}

/// The truth's compliant ground contact: a spring-damper with regularised Coulomb friction at
/// each of the four rotor positions (the feet), so the vehicle rests level without sinking or
/// bouncing. The truth integrates it and the FSVD predicts with it (`models::ground`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GroundConfig {
    pub enabled: bool,
    /// Vertical stiffness per foot, N/m.
    pub stiffness_npm: f64,
    /// Vertical damping per foot, N s/m.
    pub damping_nspm: f64,
    /// Coulomb friction coefficient.
    pub friction_coeff: f64,
    /// Tangential damping per foot below the friction limit, N s/m.
    pub friction_damping_nspm: f64,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            armature_resistance_ohm: 2.2708e-1,
            motor_inertia_kgm2: 5.2553e-5,
            motor_flux_vs: 6.7140e-3,
            torque_per_thrust_m: 3.1130e-2,
            bearing_friction_nms: 0.0,
            rot_drag_xy: 7.4156e-2,
            rot_drag_z: 5.0643e-2,
            mass_kg: 1.4770,
            arm_m: 0.2750,
            inertia_xy_kgm2: 1.152e-2,
            inertia_z_kgm2: 2.180e-2,
            thrust_ct0: 1.5278e-5,
            thrust_ct1: -2.5224e-4,
            thrust_ct2: 1.3077e-2,
            drag_xy: 8.0e-2,
            drag_z: 8.0e-2,
            battery_v: 14.8,
            ground: GroundConfig::default(),
        }
    }
}

impl Default for GroundConfig {
    fn default() -> Self {
        // 4 × 5 kN/m sinks 0.5 mm under the weight left by idle thrust. Every contact mode
        // must stay inside RK4's stability limit (|λ| dt < 2.8 at dt = 2 ms): heave
        // ≈ 116 rad/s and tilt ≈ 256 rad/s oscillations, the roll damping 2 c l²/J_xy
        // ≈ 790 /s, the yaw friction 4 c_t l²/J_z ≈ 555 /s. (At 200 N s/m the yaw mode had
        // |λ| dt = 5.5: actuator noise excited it, the Coulomb cap saturated it, and the
        // chatter spun the parked vehicle at 2°/s.)
        Self {
            enabled: true,
            stiffness_npm: 5.0e3,
            damping_nspm: 60.0,
            friction_coeff: 0.8,
            friction_damping_nspm: 40.0,
        }
    }
}

impl Validate for VehicleConfig {
    /// Every parameter within what an electric multicopter can have, from a 10 g micro drone
    /// to a 1 t carrier, so that a slip of the exponent (a mass of 1e300 kg, whose every
    /// estimate is NaN) is refused here with its key rather than run.
    fn validate(&self, v: &Validator) -> Result<(), ConfigError> {
        v.above_up_to("armature_resistance_ohm", self.armature_resistance_ohm, 0.0, 100.0)?;
        v.above_up_to("motor_inertia_kgm2", self.motor_inertia_kgm2, 0.0, 1.0)?;
        v.above_up_to("motor_flux_vs", self.motor_flux_vs, 0.0, 10.0)?;
        v.above_up_to("torque_per_thrust_m", self.torque_per_thrust_m, 0.0, 1.0)?;
        v.in_range("bearing_friction_nms", self.bearing_friction_nms, 0.0, 1.0)?;
        v.in_range("rot_drag_xy", self.rot_drag_xy, 0.0, 1000.0)?;
        v.in_range("rot_drag_z", self.rot_drag_z, 0.0, 1000.0)?;
        v.above_up_to("mass_kg", self.mass_kg, 0.01, 1000.0)?;
        v.above_up_to("arm_m", self.arm_m, 0.0, 10.0)?;
        v.above_up_to("inertia_xy_kgm2", self.inertia_xy_kgm2, 0.0, 1.0e4)?;
        v.above_up_to("inertia_z_kgm2", self.inertia_z_kgm2, 0.0, 1.0e4)?;
        v.above_up_to("thrust_ct0", self.thrust_ct0, 0.0, 1.0)?;
        v.in_range("thrust_ct1", self.thrust_ct1, -1.0, 1.0)?;
        v.in_range("thrust_ct2", self.thrust_ct2, 0.0, 10.0)?;
        v.in_range("drag_xy", self.drag_xy, 0.0, 1000.0)?;
        v.in_range("drag_z", self.drag_z, 0.0, 1000.0)?;
        v.above_up_to("battery_v", self.battery_v, 0.0, 1000.0)?;
        let g = v.section("ground");
        g.above_up_to("stiffness_npm", self.ground.stiffness_npm, 0.0, 1.0e7)?;
        g.in_range("damping_nspm", self.ground.damping_nspm, 0.0, 1.0e5)?;
        g.in_range("friction_coeff", self.ground.friction_coeff, 0.0, 10.0)?;
        g.in_range("friction_damping_nspm", self.ground.friction_damping_nspm, 0.0, 1.0e5)?;
        // The stiffest contact modes must stay inside RK4's stability region at 2 ms.
        let dt = 0.002;
        let yaw = 4.0 * self.ground.friction_damping_nspm * self.arm_m.powi(2) / self.inertia_z_kgm2 * dt;
        let roll = 2.0 * self.ground.damping_nspm * self.arm_m.powi(2) / self.inertia_xy_kgm2 * dt;
        if yaw > 2.0 {
            return Err(g.fail(
                "friction_damping_nspm",
                format!("makes the yaw friction mode unstable at 500 Hz (|λ|·dt = {yaw:.2} > 2)"),
            ));
        }
        if roll > 2.0 {
            return Err(g.fail(
                "damping_nspm",
                format!("makes the tilt damping mode unstable at 500 Hz (|λ|·dt = {roll:.2} > 2)"),
            ));
        }
        Ok(())
    }
}
