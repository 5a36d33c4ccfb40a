//! The compliant ground a quadrotor stands on: at each of the four feet (the rotor positions)
//! a spring-damper normal force that can only push, and tangential damping capped by Coulomb
//! friction. The ground is the level plane z = 0 of the local NED frame (down positive, so a
//! foot penetrates where its z > 0). It is part of the vehicle model: the truth integrates it,
//! and the FSVD predicts with it, so standing, sliding, tipping, lift-off and touch-down are
//! all the same equations.

use super::quadrotor::{rotor_position, External};
use super::rotation::{dcm_nb, skew};
use crate::config::GroundConfig;
use nalgebra::{Matrix3, Quaternion, RealField, SMatrix, Vector3};
use std::ops::AddAssign;

/// Columns of `GroundContact::jacobian`: the position, the body velocity, the body-side
/// attitude error q ⊗ Exp(δθ) and the body rate; its rows are the force, then the moment.
pub const CONTACT_P: usize = 0;
pub const CONTACT_V: usize = 3;
pub const CONTACT_ATT: usize = 6;
pub const CONTACT_W: usize = 9;
pub const CONTACT_COLUMNS: usize = 12;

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

/// The contact's force and moment on the body, and its mode.
#[derive(Debug, Clone, Copy)]
pub struct Contact<T> {
    pub external: External<T>,
    /// Which branch of its piecewise law each foot is on: bits 3i, 3i + 1 and 3i + 2 say that
    /// foot i touches, that its spring pushes, that it slides on the friction cone. Within one
    /// mode the reaction is smooth in the state; its kinks are where the mode changes.
    pub mode: u16,
}

/// `Contact::mode`'s bits of foot i.
pub const fn foot_touches(i: usize) -> u16 {
    1 << (3 * i)
}
pub const fn foot_pushes(i: usize) -> u16 {
    2 << (3 * i)
}
pub const fn foot_slides(i: usize) -> u16 {
    4 << (3 * i)
}
/// Every foot's sliding bit.
pub const ANY_FOOT_SLIDES: u16 = foot_slides(0) | foot_slides(1) | foot_slides(2) | foot_slides(3);

impl<T> Contact<T> {
    /// Whether any foot touches (a foot pushes or slides only where it touches).
    pub fn touching(&self) -> bool {
        self.mode != 0
    }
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

    /// The contact and ∂[force_b; moment_b] / ∂[δp_n, δv_b, δθ, δω_b] (`CONTACT_*`) in
    /// closed form, foot by foot as `contact` sums them.
    pub fn jacobian(
        &self,
        arm: f64,
        p_n: &Vector3<f64>,
        v_b: &Vector3<f64>,
        q_nb: &Quaternion<f64>,
        omega_b: &Vector3<f64>,
    ) -> (Contact<f64>, SMatrix<f64, 6, CONTACT_COLUMNS>) {
        let contact = self.contact(arm, p_n, v_b, q_nb, omega_b);
        let mut jac = SMatrix::<f64, 6, CONTACT_COLUMNS>::zeros();
        if !contact.touching() {
            return (contact, jac);
        }
        let c_nb = dcm_nb(q_nb);
        for i in 0..4 {
            let r = rotor_position(arm, i);
            let foot_n = p_n + c_nb * r;
            if foot_n.z <= 0.0 {
                continue;
            }
            let foot_vel_b = v_b + omega_b.cross(&r);
            let foot_vel_n = c_nb * foot_vel_b;
            // The foot's position and velocity move with C_nb → Ĉ_nb (I + [δθ]×).
            let mut d_pos = SMatrix::<f64, 3, CONTACT_COLUMNS>::zeros();
            d_pos
                .fixed_view_mut::<3, 3>(0, CONTACT_P)
                .copy_from(&Matrix3::identity());
            d_pos
                .fixed_view_mut::<3, 3>(0, CONTACT_ATT)
                .copy_from(&(-c_nb * skew(&r)));
            let mut d_vel = SMatrix::<f64, 3, CONTACT_COLUMNS>::zeros();
            d_vel.fixed_view_mut::<3, 3>(0, CONTACT_V).copy_from(&c_nb);
            d_vel
                .fixed_view_mut::<3, 3>(0, CONTACT_W)
                .copy_from(&(-c_nb * skew(&r)));
            d_vel
                .fixed_view_mut::<3, 3>(0, CONTACT_ATT)
                .copy_from(&(-c_nb * skew(&foot_vel_b)));
            let pressed = self.stiffness * foot_n.z + self.damping * foot_vel_n.z;
            let (normal_force, d_normal) = if pressed > 0.0 {
                (pressed, d_pos.row(2) * self.stiffness + d_vel.row(2) * self.damping)
            } else {
                (0.0, SMatrix::<f64, 1, CONTACT_COLUMNS>::zeros())
            };
            let mut tangential = -foot_vel_n.xy() * self.friction_damping;
            let mut d_tangential = d_vel.fixed_rows::<2>(0) * -self.friction_damping;
            let limit = self.friction_coeff * normal_force;
            if tangential.norm_squared() > limit * limit {
                // t L / |t|: its derivative L/|t| (dt − t̂ t̂ᵀ dt) + t̂ dL.
                let norm = tangential.norm();
                let unit = tangential / norm;
                let d_limit = d_normal * self.friction_coeff;
                d_tangential =
                    (d_tangential - unit * (unit.transpose() * d_tangential)) * (limit / norm) + unit * d_limit;
                tangential *= limit / norm;
            }
            let force_n = Vector3::new(tangential.x, tangential.y, -normal_force);
            let mut d_force_n = SMatrix::<f64, 3, CONTACT_COLUMNS>::zeros();
            d_force_n.fixed_rows_mut::<2>(0).copy_from(&d_tangential);
            d_force_n.row_mut(2).copy_from(&-d_normal);
            // force_b = C_bn force_n, C_bn → (I − [δθ]×) Ĉ_bn.
            let force_b = c_nb.transpose() * force_n;
            let mut d_force_b = c_nb.transpose() * d_force_n;
            d_force_b
                .fixed_view_mut::<3, 3>(0, CONTACT_ATT)
                .add_assign(&skew(&force_b));
            let d_moment_b = skew(&r) * d_force_b;
            jac.fixed_rows_mut::<3>(0).add_assign(&d_force_b);
            jac.fixed_rows_mut::<3>(3).add_assign(&d_moment_b);
        }
        (contact, jac)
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
        let mut mode = 0;
        // No foot is lower than `arm` below the centre: high above the ground (twice that,
        // clear of rounding) nothing touches, and the per-foot work is skipped.
        if p_n.z + arm + arm < zero {
            return Contact { external, mode };
        }
        let c_nb = dcm_nb(q_nb);
        for i in 0..4 {
            let r = rotor_position(arm, i);
            let foot_n = p_n + c_nb * r;
            if foot_n.z <= zero {
                continue;
            }
            mode |= foot_touches(i);
            let foot_vel_n = c_nb * (v_b + omega_b.cross(&r));
            let pressed = self.stiffness * foot_n.z + self.damping * foot_vel_n.z;
            let normal_force = if pressed > zero {
                mode |= foot_pushes(i);
                pressed
            } else {
                zero
            };
            let mut tangential = -foot_vel_n.xy() * self.friction_damping;
            let limit = self.friction_coeff * normal_force;
            // Compared squared: the norm of a zero dual vector has no derivative.
            if tangential.norm_squared() > limit * limit {
                mode |= foot_slides(i);
                tangential *= limit / tangential.norm();
            }
            let force_b = c_nb.transpose() * Vector3::new(tangential.x, tangential.y, -normal_force);
            external.force_b += force_b;
            external.moment_b += r.cross(&force_b);
        }
        Contact { external, mode }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::rotation::exp_map;
    use nalgebra::{SVector, UnitQuaternion};

    /// Every column against central differences: standing sunk in, sliding on the friction
    /// cone while tipping, and a foot that touches while it lifts faster than its spring
    /// pushes (no normal force).
    #[test]
    fn the_contact_jacobian_matches_finite_differences() {
        let g = ground();
        let arm = 0.275;
        let tilted = *UnitQuaternion::from_euler_angles(0.05, -0.03, 0.7).quaternion();
        for (p, v, q, w) in [
            (
                Vector3::new(1.0, 2.0, 0.003),
                Vector3::new(0.001, -0.002, 0.0),
                Quaternion::identity(),
                Vector3::zeros(),
            ),
            (
                Vector3::new(0.0, 0.0, 0.004),
                Vector3::new(0.8, -0.5, 0.01),
                tilted,
                Vector3::new(0.2, -0.1, 0.3),
            ),
            (
                Vector3::new(0.0, 0.0, -0.01),
                Vector3::new(0.1, 0.0, -0.6),
                tilted,
                Vector3::new(0.0, 0.5, 0.0),
            ),
        ] {
            let (c, jac) = g.jacobian(arm, &p, &v, &q, &w);
            assert!(c.touching());
            let eval = |d: &SVector<f64, CONTACT_COLUMNS>| {
                let seg = |k: usize| Vector3::new(d[k], d[k + 1], d[k + 2]);
                let c = g.contact(
                    arm,
                    &(p + seg(CONTACT_P)),
                    &(v + seg(CONTACT_V)),
                    &(q * exp_map(&seg(CONTACT_ATT))),
                    &(w + seg(CONTACT_W)),
                );
                let mut out = SVector::<f64, 6>::zeros();
                out.fixed_rows_mut::<3>(0).copy_from(&c.external.force_b);
                out.fixed_rows_mut::<3>(3).copy_from(&c.external.moment_b);
                out
            };
            let eps = 1e-7;
            for j in 0..CONTACT_COLUMNS {
                let mut d = SVector::<f64, CONTACT_COLUMNS>::zeros();
                d[j] = eps;
                let fd = (eval(&d) - eval(&-d)) / (2.0 * eps);
                let err = (fd - jac.column(j)).norm();
                assert!(err < 1e-5 * (1.0 + fd.norm()), "column {j}: {fd} vs {}", jac.column(j));
            }
        }
    }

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
        assert!(c.touching());
        assert_eq!(
            c.mode,
            (0..4).map(|i| foot_touches(i) | foot_pushes(i)).fold(0, |m, b| m | b)
        );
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
        assert!(!c.touching());
        assert_eq!(c.mode, 0);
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
        assert_eq!(fast.mode & ANY_FOOT_SLIDES, ANY_FOOT_SLIDES);
        assert_eq!(c.mode & ANY_FOOT_SLIDES, 0);
        let n = -fast.external.force_b.z;
        assert!((fast.external.force_b.x.abs() - g.friction_coeff * n).abs() < 1e-9);
    }
}
