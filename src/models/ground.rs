//! The compliant ground a quadrotor stands on: at each of the four feet (the rotor positions)
//! a spring-damper normal force that can only push, and tangential damping capped by Coulomb
//! friction. The ground is the level plane z = 0 of the local NED frame (down positive, so a
//! foot penetrates where its z > 0). It is part of the vehicle model: the truth integrates it,
//! and the FSVD predicts with it, so standing, sliding, tipping, lift-off and touch-down are
//! all the same equations.

use super::quadrotor::{rotor_position, External};
use super::rotation::dcm_nb;
use crate::config::GroundConfig;
use nalgebra::{Quaternion, RealField, Vector3};

/// The contact's parameters in any scalar (f64, or dual numbers for Jacobians).
#[derive(Debug, Clone, Copy)]
pub struct GroundContact<T> {
    /// Vertical stiffness per foot, N/m.
    pub stiffness: T,
    /// Vertical damping per foot, N s/m.
    pub damping: T,
    pub friction_coeff: T,
    /// Tangential damping per foot below the friction limit, N s/m.
    pub friction_damping: T,
}

/// The contact's force and moment on the body, and whether any foot touches.
#[derive(Debug, Clone, Copy)]
pub struct Contact<T> {
    pub external: External<T>,
    pub touching: bool,
}

impl GroundContact<f64> {
    /// The vehicle file's ground; `None` where it is disabled (a vehicle that never lands).
    pub fn from_config(c: &GroundConfig) -> Option<Self> {
        c.enabled.then_some(Self {
            stiffness: c.stiffness_npm,
            damping: c.damping_nspm,
            friction_coeff: c.friction_coeff,
            friction_damping: c.friction_damping_nspm,
        })
    }

    pub fn cast<T: RealField + Copy + From<f64>>(&self) -> GroundContact<T> {
        GroundContact {
            stiffness: T::from(self.stiffness),
            damping: T::from(self.damping),
            friction_coeff: T::from(self.friction_coeff),
            friction_damping: T::from(self.friction_damping),
        }
    }

    /// How far a level vehicle at rest sinks in when its feet carry `load_n`, m.
    pub fn rest_sink(&self, load_n: f64) -> f64 {
        (load_n / (4.0 * self.stiffness)).max(0.0)
    }
}

impl<T: RealField + Copy> GroundContact<T> {
    /// The reaction at the feet of a body at `p_n` with attitude `q_nb`, body velocity `v_b`
    /// and rate `omega_b`; `arm` is the feet's distance from the centre.
    pub fn contact(
        &self,
        arm: T,
        p_n: &Vector3<T>,
        v_b: &Vector3<T>,
        q_nb: &Quaternion<T>,
        omega_b: &Vector3<T>,
    ) -> Contact<T> {
        let zero = T::zero();
        let mut external = External::none();
        let mut touching = false;
        // No foot is lower than `arm` below the centre: high above the ground (twice that,
        // clear of rounding) nothing touches, and the per-foot work is skipped.
        if p_n.z + arm + arm < zero {
            return Contact { external, touching };
        }
        let c_nb = dcm_nb(q_nb);
        for i in 0..4 {
            let r = rotor_position(arm, i);
            let foot_n = p_n + c_nb * r;
            if foot_n.z <= zero {
                continue;
            }
            touching = true;
            let foot_vel_n = c_nb * (v_b + omega_b.cross(&r));
            let pressed = self.stiffness * foot_n.z + self.damping * foot_vel_n.z;
            let normal_force = if pressed > zero { pressed } else { zero };
            let mut tangential = -foot_vel_n.xy() * self.friction_damping;
            let limit = self.friction_coeff * normal_force;
            // Compared squared: the norm of a zero dual vector has no derivative.
            if tangential.norm_squared() > limit * limit {
                tangential *= limit / tangential.norm();
            }
            let force_b = c_nb.transpose() * Vector3::new(tangential.x, tangential.y, -normal_force);
            external.force_b += force_b;
            external.moment_b += r.cross(&force_b);
        }
        Contact { external, touching }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn ground() -> GroundContact<f64> {
        GroundContact::from_config(&GroundConfig::default()).unwrap()
    }

    #[test]
    fn a_level_vehicle_sunk_in_is_pushed_up_without_a_moment() {
        let g = ground();
        let sink = g.rest_sink(10.0);
        let c = g.contact(
            0.275,
            &Vector3::new(0.0, 0.0, sink),
            &Vector3::zeros(),
            &Quaternion::identity(),
            &Vector3::zeros(),
        );
        assert!(c.touching);
        assert!((c.external.force_b.z + 10.0).abs() < 1e-9, "{}", c.external.force_b);
        assert!(c.external.moment_b.norm() < 1e-9);
    }

    #[test]
    fn above_the_ground_nothing_touches() {
        let c = ground().contact(
            0.275,
            &Vector3::new(0.0, 0.0, -0.01),
            &Vector3::zeros(),
            &Quaternion::identity(),
            &Vector3::zeros(),
        );
        assert!(!c.touching);
        assert_eq!(c.external.force_b, Vector3::zeros());
    }

    #[test]
    fn a_tilted_vehicle_is_righted_and_a_sliding_one_braked() {
        let g = ground();
        let roll = *UnitQuaternion::from_euler_angles(0.01, 0.0, 0.0).quaternion();
        let c = g.contact(
            0.275,
            &Vector3::new(0.0, 0.0, 0.001),
            &Vector3::zeros(),
            &roll,
            &Vector3::zeros(),
        );
        // Rolled right (foot 1 down), the ground pushes it back: a negative roll moment.
        assert!(c.external.moment_b.x < 0.0, "{}", c.external.moment_b);
        let c = g.contact(
            0.275,
            &Vector3::new(0.0, 0.0, 0.001),
            &Vector3::new(0.1, 0.0, 0.0),
            &Quaternion::identity(),
            &Vector3::zeros(),
        );
        assert!(c.external.force_b.x < 0.0);
        // Capped by Coulomb friction: |F_t| ≤ μ N.
        let fast = g.contact(
            0.275,
            &Vector3::new(0.0, 0.0, 0.001),
            &Vector3::new(100.0, 0.0, 0.0),
            &Quaternion::identity(),
            &Vector3::zeros(),
        );
        let n = -fast.external.force_b.z;
        assert!((fast.external.force_b.x.abs() - g.friction_coeff * n).abs() < 1e-9);
    }
}
