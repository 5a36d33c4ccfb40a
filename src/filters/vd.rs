//! The vehicle-dynamics block of the two model-aided INS variants (ExVD, EmVD; ch. 2.3–2.4):
//! eq. 2.16 — the body velocity, attitude, body rate and rotor speeds of the quadrotor under
//! its motor voltages, by the very equations the truth integrates (`models::quadrotor`) — and
//! their Jacobians: in closed form (`quadrotor::flight_jacobian`), the voltages' by dual
//! numbers.
//!
//! The block flies without the ground: eq. 2.16 has none, and its velocity has no position to
//! stand on. On the ground the strapdown's standing rules hold (the controller's *landed*
//! flag, the zero-velocity and zero-rate aids, README "ExVD and EmVD"), and each filter starts
//! its block from the strapdown when the vehicle lifts off.

use super::fsvd::substeps;
use super::FilterContext;
use crate::models::quadrotor::{
    derivative, flight_jacobian, rotor_output, External, QuadrotorParams, JAC_ATT, JAC_LN_CT0, JAC_ROWS, JAC_ROW_F,
    JAC_ROW_V, JAC_ROW_W, JAC_ROW_WM, JAC_V, JAC_W, JAC_WM,
};
use nalgebra::{Quaternion, RealField, SMatrix, SVector, Vector3, Vector4};
use num_dual::{jacobian, DualSVec64};

/// The block's state: what eq. 2.16 integrates.
#[derive(Debug, Clone, Copy)]
pub struct Body<T> {
    pub v_b: Vector3<T>,
    pub q: Quaternion<T>,
    pub w: Vector3<T>,
    pub wm: Vector4<T>,
}

/// Columns of `VehicleDynamics::jacobian`: the error of the body velocity, the body-side
/// attitude error q ⊗ Exp(δθ), the body rate and the rotor speeds.
pub const COL_V: usize = JAC_V;
pub const COL_ATT: usize = JAC_ATT;
pub const COL_W: usize = JAC_W;
pub const COL_WM: usize = JAC_WM;
pub const COLUMNS: usize = JAC_LN_CT0;
/// Rows of `VehicleDynamics::jacobian`: v̇_b, ω̇_b, the rotor accelerations and the specific
/// force (what an ideal accelerometer reads, eq. 2.2 without bias and gravity).
pub const ROW_V: usize = JAC_ROW_V;
pub const ROW_W: usize = JAC_ROW_W;
pub const ROW_WM: usize = JAC_ROW_WM;
pub const ROW_F: usize = JAC_ROW_F;
pub const ROWS: usize = JAC_ROWS;

type DualU = DualSVec64<4>;

/// What the block's prediction integrates over one step, per component.
#[derive(Debug, Clone, Copy)]
pub struct Increment {
    pub v_b: Vector3<f64>,
    pub q: Quaternion<f64>,
    pub w: Vector3<f64>,
    pub wm: Vector4<f64>,
}

/// The quadrotor's model as the vehicle-dynamics block evaluates it.
#[derive(Debug, Clone)]
pub struct VehicleDynamics {
    params: QuadrotorParams<f64>,
    dual_u: QuadrotorParams<DualU>,
    gravity: f64,
    /// The motors' supply: a voltage beyond it is what the controller asked, not what the
    /// motors get.
    pub battery_v: f64,
}

impl VehicleDynamics {
    pub fn new(ctx: &FilterContext) -> Self {
        let params = QuadrotorParams::from_config(&ctx.vehicle);
        Self {
            params,
            dual_u: params.cast(),
            gravity: ctx.gravity,
            battery_v: ctx.vehicle.battery_v,
        }
    }

    pub fn params(&self) -> &QuadrotorParams<f64> {
        &self.params
    }

    /// The rates of eq. 2.16 at `x` under voltages `u`.
    fn rates(&self, x: &Body<f64>, u: &Vector4<f64>) -> Body<f64> {
        rates(&self.params, self.gravity, x, u)
    }

    /// The specific force the model gives at `x` (rotors and drag over the mass).
    pub fn specific_force(&self, x: &Body<f64>, u: &Vector4<f64>) -> Vector3<f64> {
        rotor_output(&self.params, &x.v_b, &x.w, &x.wm, u).force_b / self.params.mass
    }

    /// The state `dt` after `x` and the increments that took it there, by RK4 in sub-steps of
    /// the truth's 2 ms, the voltages held. With `hold_body` the body velocity, attitude and
    /// rate stay at `x` throughout (the EmVD's block, evaluated at the strapdown's state): only
    /// the rotor speeds move, and the increments of the others are their rates integrated.
    pub fn integrate(&self, x: &Body<f64>, u: &Vector4<f64>, dt: f64, hold_body: bool) -> (Body<f64>, Increment) {
        let (steps, h) = substeps(dt);
        let mut s = *x;
        let mut total = Increment {
            v_b: Vector3::zeros(),
            q: Quaternion::new(0.0, 0.0, 0.0, 0.0),
            w: Vector3::zeros(),
            wm: Vector4::zeros(),
        };
        for _ in 0..steps {
            let moved = |k: &Body<f64>, a: f64| Body {
                v_b: if hold_body { s.v_b } else { s.v_b + k.v_b * a },
                q: if hold_body { s.q } else { s.q + k.q * a },
                w: if hold_body { s.w } else { s.w + k.w * a },
                wm: s.wm + k.wm * a,
            };
            let k1 = self.rates(&s, u);
            let k2 = self.rates(&moved(&k1, 0.5 * h), u);
            let k3 = self.rates(&moved(&k2, 0.5 * h), u);
            let k4 = self.rates(&moved(&k3, h), u);
            let sum =
                |f: &dyn Fn(&Body<f64>) -> SVector<f64, 4>| (f(&k1) + f(&k2) * 2.0 + f(&k3) * 2.0 + f(&k4)) * (h / 6.0);
            let v3 = |v: Vector3<f64>| SVector::<f64, 4>::new(v.x, v.y, v.z, 0.0);
            let dv = sum(&|k| v3(k.v_b)).xyz();
            let dw = sum(&|k| v3(k.w)).xyz();
            let dq = sum(&|k| SVector::<f64, 4>::new(k.q.w, k.q.i, k.q.j, k.q.k));
            let dq = Quaternion::new(dq[0], dq[1], dq[2], dq[3]);
            let dwm = sum(&|k| k.wm);
            total.v_b += dv;
            total.w += dw;
            total.q += dq;
            total.wm += dwm;
            s.wm = (s.wm + dwm).map(|w| w.max(0.0));
            if !hold_body {
                s.v_b += dv;
                s.w += dw;
                s.q = (s.q + dq).normalize();
            }
        }
        (s, total)
    }

    /// The state `lag_s` before `x` to first order (x − ẋ lag), the voltages held: where the
    /// block was at the mean time of an interval's IMU samples, which it is predicted past.
    /// No lag is `x` itself, to the bit.
    pub fn earlier(&self, x: &Body<f64>, u: &Vector4<f64>, lag_s: f64) -> Body<f64> {
        if lag_s == 0.0 {
            return *x;
        }
        let r = self.rates(x, u);
        Body {
            v_b: x.v_b - r.v_b * lag_s,
            q: (x.q - r.q * lag_s).normalize(),
            w: x.w - r.w * lag_s,
            wm: x.wm - r.wm * lag_s,
        }
    }

    /// ∂[v̇_b, ω̇_b, ω̇_M, f_b] / ∂[δv_b, δθ, δω_b, δω_M] at `x` (`ROW_*`, `COL_*`).
    pub fn jacobian(&self, x: &Body<f64>, u: &Vector4<f64>) -> SMatrix<f64, ROWS, COLUMNS> {
        flight_jacobian(&self.params, self.gravity, &x.q, &x.v_b, &x.w, &x.wm, u)
            .fixed_columns::<COLUMNS>(0)
            .into_owned()
    }

    /// ∂[v̇_b, ω̇_b, ω̇_M] / ∂u at `x`: a voltage moves the rotor speeds and, through the
    /// motor current's reaction torque (eq. 4.18), the yaw rate at once.
    pub fn input_jacobian(&self, x: &Body<f64>, u: &Vector4<f64>) -> SMatrix<f64, 10, 4> {
        let p = &self.dual_u;
        let g = DualU::from(self.gravity);
        let s = Body {
            v_b: x.v_b.map(DualU::from),
            q: Quaternion::from_vector(x.q.coords.map(DualU::from)),
            w: x.w.map(DualU::from),
            wm: x.wm.map(DualU::from),
        };
        let (_, jac) = jacobian(
            |u: SVector<DualU, 4>| {
                let r = rates(p, g, &s, &u);
                let mut out = SVector::<DualU, 10>::zeros();
                out.fixed_rows_mut::<3>(0).copy_from(&r.v_b);
                out.fixed_rows_mut::<3>(3).copy_from(&r.w);
                out.fixed_rows_mut::<4>(6).copy_from(&r.wm);
                out
            },
            u,
        );
        jac
    }
}

/// eq. 2.16 (eq. 4.1 with the motors, eq. 4.12) in any scalar, with no ground.
fn rates<T: RealField + Copy>(p: &QuadrotorParams<T>, gravity: T, x: &Body<T>, u: &Vector4<T>) -> Body<T> {
    let d = derivative(p, gravity, &x.q, &x.v_b, &x.w, &x.wm, u, &External::none());
    Body {
        v_b: d.v_b,
        q: d.q,
        w: d.omega_b,
        wm: d.motor_omega,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::aided::tests::VOLTAGES;
    use crate::filters::aids::tests::context;
    use crate::filters::AidingSet;
    use crate::models::rotation::exp_map;
    use nalgebra::UnitQuaternion;

    fn body(q: UnitQuaternion<f64>) -> Body<f64> {
        Body {
            v_b: Vector3::new(2.5, -1.2, 0.4),
            q: *q.quaternion(),
            w: Vector3::new(0.3, -0.5, 0.2),
            wm: Vector4::new(470.0, 500.0, 490.0, 480.0),
        }
    }

    fn moved(x: &Body<f64>, d: &SVector<f64, COLUMNS>) -> Body<f64> {
        let seg = |c: usize| Vector3::new(d[c], d[c + 1], d[c + 2]);
        Body {
            v_b: x.v_b + seg(COL_V),
            q: x.q * exp_map(&seg(COL_ATT)),
            w: x.w + seg(COL_W),
            wm: x.wm + Vector4::new(d[COL_WM], d[COL_WM + 1], d[COL_WM + 2], d[COL_WM + 3]),
        }
    }

    /// `earlier` undoes the model's own integration over a few milliseconds to first order
    /// (the residual is second order in the lag), and a lag of 0 is the state to the bit.
    #[test]
    fn the_state_a_lag_before_is_the_integration_undone() {
        let vd = VehicleDynamics::new(&context(AidingSet::Thesis));
        let u = VOLTAGES;
        let x0 = body(UnitQuaternion::from_euler_angles(0.2, -0.15, 1.3));
        let same = vd.earlier(&x0, &u, 0.0);
        assert_eq!((same.v_b, same.q, same.w, same.wm), (x0.v_b, x0.q, x0.w, x0.wm));
        for lag in [0.002, 0.004] {
            let (x1, _) = vd.integrate(&x0, &u, lag, false);
            let back = vd.earlier(&x1, &u, lag);
            let r = vd.rates(&x0, &u);
            // The first-order step leaves ½ ẍ lag²: bounded here by the rates' size times lag².
            let tol = |rate: f64| 10.0 * rate.abs().max(1.0) * lag * lag * 100.0;
            assert!((back.v_b - x0.v_b).norm() < tol(r.v_b.norm()), "v_b at {lag}");
            assert!((back.w - x0.w).norm() < tol(r.w.norm()), "w at {lag}");
            assert!((back.wm - x0.wm).norm() < tol(r.wm.norm()), "wm at {lag}");
            assert!(
                (back.q - x0.q).norm() < tol(r.q.norm()),
                "q at {lag}: {}",
                (back.q - x0.q).norm()
            );
            // And it moves: the lag is not lost.
            assert!(
                (x1.wm - x0.wm).norm() > 3.0 * (back.wm - x0.wm).norm(),
                "wm moved at {lag}"
            );
        }
    }

    /// The dual-number Jacobian against central differences of the rates and the specific
    /// force, and the input Jacobian against differences in the voltages.
    #[test]
    fn the_jacobians_match_finite_differences() {
        let vd = VehicleDynamics::new(&context(AidingSet::Thesis));
        let u = VOLTAGES;
        let flatten = |x: &Body<f64>, u: &Vector4<f64>| {
            let r = vd.rates(x, u);
            let f = vd.specific_force(x, u);
            let mut out = SVector::<f64, ROWS>::zeros();
            out.fixed_rows_mut::<3>(ROW_V).copy_from(&r.v_b);
            out.fixed_rows_mut::<3>(ROW_W).copy_from(&r.w);
            out.fixed_rows_mut::<4>(ROW_WM).copy_from(&r.wm);
            out.fixed_rows_mut::<3>(ROW_F).copy_from(&f);
            out
        };
        for q in [
            UnitQuaternion::identity(),
            UnitQuaternion::from_euler_angles(0.2, -0.15, 1.3),
        ] {
            let x = body(q);
            let jac = vd.jacobian(&x, &u);
            let eps = 1e-6;
            for j in 0..COLUMNS {
                let mut d = SVector::<f64, COLUMNS>::zeros();
                d[j] = eps;
                let fd = (flatten(&moved(&x, &d), &u) - flatten(&moved(&x, &-d), &u)) / (2.0 * eps);
                let err = (fd - jac.column(j)).norm();
                assert!(err < 1e-6 * (1.0 + fd.norm()), "column {j}: {fd} vs {}", jac.column(j));
            }
            let b = vd.input_jacobian(&x, &u);
            for j in 0..4 {
                let mut du = Vector4::zeros();
                du[j] = eps;
                let fd = (flatten(&x, &(u + du)) - flatten(&x, &(u - du))) / (2.0 * eps);
                let fd = fd.fixed_rows::<10>(0).into_owned();
                assert!((fd - b.column(j)).norm() < 1e-6 * (1.0 + fd.norm()), "input {j}");
            }
        }
    }
}
