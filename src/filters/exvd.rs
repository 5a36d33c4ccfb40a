//! The ExVD, External Vehicle Dynamics (ch. 2.3, eq. 2.16–2.25, after Koifman/Bar-Itzhack and
//! Vasconcelos et al.): the strapdown (the IMU as input, `strapdown`) and the vehicle dynamics
//! (the motor voltages as input, `vd`) predicted side by side, each its own copy of the
//! vehicle's motion; the vehicle dynamics act as one more sensor of the strapdown through the
//! pseudo-measurements g_v, g_ω and g_q at every IMU sample (100 Hz, Table 5.1, eq. 2.22), and
//! the motor-speed sensor measures the block's rotor speeds (eq. 2.22d). The aids of the
//! chosen set are the INS/GPS's (`aids`).
//!
//! Error state (29): the INS/GPS's 16 — [δp_n, δv_n, δθ, δb_a, δb_ω] and the barometer's
//! offset — then the block's [δv_b, δθ_VD, δω_b, δω_M] (eq. 2.20). Nominal, as Table 5.1
//! counts it: 16 + 10 (+4 rotor speeds). The transition is block diagonal (eq. 2.18): the
//! strapdown's Φ and the block's exp(F_VD dt), F_VD by dual numbers.

use super::aided::{add_spin_floors, BlockState, BlockStep, Command, ModelAided, Spin, Ties, VdBlock};
use super::aiding::*;
use super::ekf::{expm, Block, Measurement};
use super::shell::{ErrorStateFilter, NavCore, Outcome, Shell, ATT, V};
use super::vd::{self, Body, VehicleDynamics};
use super::{Filter, FilterContext};
use crate::messages::topics::{AID_VD_ATTITUDE, AID_VD_VELOCITY};
use crate::messages::*;
use crate::models::rotation::log_map;
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3, Vector4};

crate::error_state! {
    #[derive(Debug, Clone, Copy)]
    pub struct Nominal {
        nav: NavCore => NAV,
        baro_offset_pa: f64 => BARO,
        /// The block's body velocity, attitude, body rate and rotor speeds (eq. 2.20).
        v_vd: Vector3<f64> => VD_V,
        q_vd: UnitQuaternion<f64> => VD_ATT,
        spin: Spin => VD_SPIN,
    }
}
crate::block_state!(Nominal, core nav, spin spin => VD_SPIN);
pub const N: usize = VD_SPIN.end();
const VD_W: Block = <Nominal as BlockState>::RATE;
const VD_WM: Block = <Nominal as BlockState>::ROTORS;
const _: () = assert!(N == 29);
/// The block's error rows, and the order of `vd::VehicleDynamics::jacobian`'s columns in them.
const VD: usize = VD_V.start;
const _: () =
    assert!(VD_ATT.start - VD == vd::COL_ATT && VD_W.start - VD == vd::COL_W && VD_WM.start - VD == vd::COL_WM);

/// σ_zv, σ_zq of eq. 2.24: the pseudo-measurements compare two estimates of one motion, so
/// their noise is only what linearising leaves. Measured (identical case, 200 runs, error and
/// NEES median velocity / attitude): these 0.0230 m/s, 2.32 / 2.09; 5 mm/s and 0.25 mrad
/// 0.0257 m/s, 3.75 / 4.10; 3 mm/s and 0.15 mrad 0.0265 m/s, 3.53 / 4.99. A tighter tie makes
/// the covariance confident faster than the errors fall.
const VD_VELOCITY_SIGMA: f64 = 0.01; // m/s
const VD_ATTITUDE_SIGMA: f64 = 5e-4; // rad
/// The process-noise floor of the block's velocity and attitude (densities, eq. 2.21 Q_VD),
/// beside the rate's and rotors' (`add_spin_floors`).
const FLOOR_V: f64 = 1e-10; // m²/s³
const FLOOR_ATT: f64 = 1e-10; // rad²/s
/// The doubt added to the block's velocity when it starts from the strapdown at lift-off: the
/// block has no ground, and until the rotors carry the weight the truth stands while the block
/// sinks (≈ (1 − T/W) g for the motors' lag).
const LIFT_OFF_VELOCITY_VAR: f64 = 0.01; // (m/s)²
/// The floor on a copied block's velocity and attitude variance, (m/s)² and rad².
const SEED_FLOOR: f64 = 1e-8;

/// The ExVD on the shared shell.
pub fn new(ctx: &FilterContext) -> Box<dyn Filter> {
    Box::new(ErrorStateFilter::new(Exvd::NAME, ctx, ModelAided::new(ctx, Exvd)))
}

/// The ExVD's vehicle-dynamics block: a second copy of the vehicle's motion.
#[derive(Clone)]
pub struct Exvd;

type ExvdShell = Shell<Nominal, N>;

/// The block's state as eq. 2.16 reads it.
fn body(x: &Nominal) -> Body<f64> {
    Body {
        v_b: x.v_vd,
        q: *x.q_vd.quaternion(),
        w: x.spin.w,
        wm: x.spin.wm,
    }
}

impl VdBlock<N> for Exvd {
    type State = Nominal;
    const NAME: &'static str = "exvd";
    const EMBEDDED: bool = false;

    fn standing(nav: NavCore, baro_offset_pa: f64, spin: Spin) -> Nominal {
        Nominal {
            nav,
            baro_offset_pa,
            v_vd: Vector3::zeros(),
            q_vd: nav.q,
            spin,
        }
    }

    fn model_state(x: &Nominal, _imu: &Imu) -> Body<f64> {
        body(x)
    }

    fn rate_at(vd: &VehicleDynamics, x: &Nominal, command: &Command, _imu: &Imu, lag_s: f64) -> Vector3<f64> {
        vd.earlier(&body(x), &command.voltage, lag_s).w
    }

    /// The block's body velocity and attitude become the strapdown's, their errors theirs:
    /// δv_b = C_bn δv_n + [v_b]× δθ, δθ_VD = δθ.
    fn seed(&self, sh: &mut ExvdShell, lift_off: bool) {
        let Some(x) = sh.x.as_mut() else { return };
        let c_bn = x.nav.q.to_rotation_matrix().into_inner().transpose();
        let v_b = c_bn * x.nav.v;
        x.v_vd = v_b;
        x.q_vd = x.nav.q;
        let mut t = SMatrix::<f64, N, N>::identity();
        for (block, col, m) in [
            (VD_V, V.start, c_bn),
            (VD_V, ATT.start, skew(&v_b)),
            (VD_ATT, ATT.start, Matrix3::identity()),
        ] {
            t.fixed_view_mut::<3, 3>(block.start, block.start).fill(0.0);
            t.fixed_view_mut::<3, 3>(block.start, col).copy_from(&m);
        }
        let v_var = if lift_off { LIFT_OFF_VELOCITY_VAR } else { 0.0 };
        let mut q = SMatrix::<f64, N, N>::zeros();
        for i in 0..3 {
            // A copy's covariance is singular: the floor keeps it one.
            q[(VD_V.start + i, VD_V.start + i)] = v_var + SEED_FLOOR;
            q[(VD_ATT.start + i, VD_ATT.start + i)] = SEED_FLOOR;
        }
        sh.ekf.propagate(&t, &q);
    }

    fn predict(&self, sh: &mut ExvdShell, step: &BlockStep) {
        let Some(x) = sh.x.as_mut() else { return };
        x.v_vd = step.end.v_b;
        x.q_vd = UnitQuaternion::from_quaternion(step.end.q);
        x.spin = Spin {
            w: step.end.w,
            wm: step.end.wm,
        };
        let (u, landed) = (&step.command.voltage, step.command.landed);
        let phi = block_transition(step.vd, &step.mid, u, landed, step.dt);
        let q = block_noise(step.vd, sh, &step.mid, u, landed, step.dt);
        sh.ekf.propagate(&phi, &q);
    }

    /// g_v and g_q read no IMU value: they compare the strapdown with the block.
    fn fuse_ties(&self, sh: &mut ExvdShell, ties: &Ties, out: &mut Vec<Innovation>) -> Outcome {
        let mut outcome = Outcome::default();
        let Some(x) = sh.x.as_ref() else { return outcome };
        outcome |= sh.apply(velocity_measurement(x, &ties.imu.imu, sh.t_ns), out);
        let Some(x) = sh.x.as_ref() else { return outcome };
        outcome |= sh.apply(attitude_measurement(x, &ties.imu.imu, sh.t_ns), out);
        outcome
    }
}

/// Φ of the block (eq. 2.20), exp(F_VD dt) at mid-step, the identity elsewhere. While landed
/// the block holds its body still and only its rotors move.
fn block_transition(
    vd: &VehicleDynamics,
    mid: &Body<f64>,
    u: &Vector4<f64>,
    landed: bool,
    dt: f64,
) -> SMatrix<f64, N, N> {
    const C: usize = vd::COLUMNS;
    let jac = vd.jacobian(mid, u);
    let mut f = SMatrix::<f64, C, C>::zeros();
    f.fixed_rows_mut::<4>(vd::COL_WM)
        .copy_from(&jac.fixed_rows::<4>(vd::ROW_WM));
    if !landed {
        f.fixed_rows_mut::<3>(vd::COL_V)
            .copy_from(&jac.fixed_rows::<3>(vd::ROW_V));
        f.fixed_rows_mut::<3>(vd::COL_W)
            .copy_from(&jac.fixed_rows::<3>(vd::ROW_W));
        // δθ̇ = δω − [ω]× δθ for the body-side error.
        f.fixed_view_mut::<3, 3>(vd::COL_ATT, vd::COL_ATT)
            .copy_from(&-skew(&mid.w));
        f.fixed_view_mut::<3, 3>(vd::COL_ATT, vd::COL_W)
            .copy_from(&Matrix3::identity());
    }
    let e = expm(&(f * dt));
    let mut phi = SMatrix::<f64, N, N>::identity();
    phi.fixed_view_mut::<C, C>(VD, VD).copy_from(&e);
    phi
}

/// Q_VD (eq. 2.21): the voltages' noise σ_U held over the step, B Σ_U Bᵀ dt², gravity's
/// second-order leak through the block's attitude error (as in the INS), and the floors.
fn block_noise(
    vd: &VehicleDynamics,
    sh: &ExvdShell,
    mid: &Body<f64>,
    u: &Vector4<f64>,
    landed: bool,
    dt: f64,
) -> SMatrix<f64, N, N> {
    let mut q = SMatrix::<f64, N, N>::zeros();
    let sigma_u = sh.ctx.actuator_noise_v;
    if sigma_u > 0.0 {
        // B's rows v̇_b, ω̇, ω̇_M are the block's rows VD_V, VD_W, VD_WM; standing, only the
        // rotors move.
        let mut b = SMatrix::<f64, N, 4>::zeros();
        let jac = vd.input_jacobian(mid, u) * dt;
        b.fixed_rows_mut::<4>(VD_WM.start).copy_from(&jac.fixed_rows::<4>(6));
        if !landed {
            b.fixed_rows_mut::<3>(VD_V.start).copy_from(&jac.fixed_rows::<3>(0));
            b.fixed_rows_mut::<3>(VD_W.start).copy_from(&jac.fixed_rows::<3>(3));
        }
        q += b * b.transpose() * sigma_u.powi(2);
    }
    let nl = if landed {
        0.0
    } else {
        let q_vd = UnitQuaternion::from_quaternion(mid.q);
        linearisation_noise(&sh.ekf.block3(VD_ATT, VD_ATT), &q_vd, sh.ctx.gravity)
    };
    for i in 0..3 {
        q[(VD_V.start + i, VD_V.start + i)] += (FLOOR_V + nl) * dt;
        q[(VD_ATT.start + i, VD_ATT.start + i)] += FLOOR_ATT * dt;
    }
    add_spin_floors::<Nominal, N>(&mut q, dt);
    q
}

/// g_v (eq. 2.22b): the strapdown's velocity in body axes is the block's, z = 0 for
/// h = C_bn v_n − v_b,VD.
pub fn velocity_measurement(x: &Nominal, imu: &Imu, t_ns: u64) -> Measurement<N> {
    let c_bn = x.nav.q.to_rotation_matrix().into_inner().transpose();
    let v_b = c_bn * x.nav.v;
    let predicted = v_b - x.v_vd;
    let mut m = Measurement::<N>::new(
        AID_VD_VELOCITY,
        imu.seq,
        t_ns,
        &[0.0; 3],
        predicted.as_slice(),
        VD_VELOCITY_SIGMA.powi(2),
    );
    m.h.fixed_view_mut::<3, 3>(0, V.start).copy_from(&c_bn);
    m.h.fixed_view_mut::<3, 3>(0, ATT.start).copy_from(&skew(&v_b));
    m.h.fixed_view_mut::<3, 3>(0, VD_V.start)
        .copy_from(&-Matrix3::identity());
    m
}

/// g_q (eq. 2.22c): the strapdown's attitude is the block's, z = 0 for h = Log(q_VD⁻¹ q). With
/// D = q_VD⁻¹ q and r = Log D: h(δθ, δθ_VD) ≈ r + J_r⁻¹(r) (δθ − R(D)ᵀ δθ_VD).
pub fn attitude_measurement(x: &Nominal, imu: &Imu, t_ns: u64) -> Measurement<N> {
    let d = x.q_vd.inverse() * x.nav.q;
    let r = log_map(&d);
    let jr_inv = right_jacobian_inverse(&r);
    let mut m = Measurement::<N>::new(
        AID_VD_ATTITUDE,
        imu.seq,
        t_ns,
        &[0.0; 3],
        r.as_slice(),
        VD_ATTITUDE_SIGMA.powi(2),
    );
    m.h.fixed_view_mut::<3, 3>(0, ATT.start).copy_from(&jr_inv);
    m.h.fixed_view_mut::<3, 3>(0, VD_ATT.start)
        .copy_from(&(-jr_inv * d.to_rotation_matrix().into_inner().transpose()));
    m
}

/// J_r⁻¹(r) of SO(3): Log(Exp(r) Exp(δ)) ≈ r + J_r⁻¹(r) δ.
fn right_jacobian_inverse(r: &Vector3<f64>) -> Matrix3<f64> {
    let theta = r.norm();
    let k = skew(r);
    // 1/θ² − (1 + cos θ)/(2θ sin θ), → 1/12 as θ → 0.
    let c = if theta < 1e-4 {
        1.0 / 12.0 + theta * theta / 720.0
    } else {
        1.0 / (theta * theta) - (1.0 + theta.cos()) / (2.0 * theta * theta.sin())
    };
    Matrix3::identity() + k * 0.5 + k * k * c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::aided::tests::{assert_block_transitions, assert_rate_and_motor_speed_jacobians, VOLTAGES};
    use crate::filters::aids::tests::{assert_jacobian, nav};
    use crate::models::rotation::exp_map;

    fn state() -> Nominal {
        let nav = nav();
        // The block a little off the strapdown, as it is between fusions.
        let q_vd = UnitQuaternion::from_quaternion(nav.q.quaternion() * exp_map(&Vector3::new(0.01, -0.02, 0.015)));
        Nominal {
            nav,
            baro_offset_pa: 35.0,
            v_vd: Vector3::new(2.0, -1.0, 0.3),
            q_vd,
            spin: Spin {
                w: Vector3::new(0.3, -0.5, 0.2),
                wm: Vector4::new(470.0, 500.0, 490.0, 480.0),
            },
        }
    }

    #[test]
    fn the_pseudo_measurements_match_finite_differences() {
        let x = state();
        let imu = Imu {
            gyro_b_radps: [0.31, -0.49, 0.21],
            ..Default::default()
        };
        assert_rate_and_motor_speed_jacobians::<Exvd, N>(&x, &imu);
        assert_jacobian::<_, N>("g_v", &x, |x| velocity_measurement(x, &imu, 0));
        assert_jacobian::<_, N>("g_q", &x, |x| attitude_measurement(x, &imu, 0));
    }

    /// The block's Φ against central differences of its integration; standing, only the
    /// rotors move.
    #[test]
    fn the_block_transition_matches_finite_differences() {
        let (u, dt) = (VOLTAGES, 0.01);
        let step = |vd: &VehicleDynamics, x: &Nominal, landed| {
            let (end, _) = vd.integrate(&body(x), &u, dt, landed);
            Nominal {
                v_vd: end.v_b,
                q_vd: UnitQuaternion::from_quaternion(end.q),
                spin: Spin { w: end.w, wm: end.wm },
                ..*x
            }
        };
        assert_block_transitions::<_, N>(&state(), step, |vd, landed| {
            let (mid, _) = vd.integrate(&body(&state()), &u, 0.5 * dt, landed);
            block_transition(vd, &mid, &u, landed, dt)
        });
    }

    #[test]
    fn the_right_jacobian_inverse_inverts_the_composition() {
        for r in [
            Vector3::new(0.02, -0.01, 0.03),
            Vector3::new(0.4, 0.2, -0.7),
            Vector3::zeros(),
        ] {
            let q = UnitQuaternion::from_scaled_axis(r);
            let jr_inv = right_jacobian_inverse(&r);
            let eps = 1e-6;
            for j in 0..3 {
                let mut d = Vector3::zeros();
                d[j] = eps;
                let plus = log_map(&(q * UnitQuaternion::from_scaled_axis(d)));
                let minus = log_map(&(q * UnitQuaternion::from_scaled_axis(-d)));
                let fd = (plus - minus) / (2.0 * eps);
                assert!((fd - jr_inv.column(j)).norm() < 1e-6, "{fd} vs {}", jr_inv.column(j));
            }
        }
    }
}
