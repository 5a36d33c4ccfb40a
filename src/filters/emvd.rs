//! The EmVD, Embedded Vehicle Dynamics (ch. 2.4, eq. 2.26–2.33, after Vasconcelos et al.): the
//! vehicle dynamics are not a second copy of the motion but are evaluated at the strapdown's
//! state — its velocity in body axes, its attitude, its rate ω̃ − b_ω — inside the
//! error-state prediction, so that the block's rows of F are the model's partial derivatives
//! with respect to the strapdown's errors (eq. 2.26, 2.30). The block keeps only what the
//! strapdown has no copy of: the body rate the model's moments integrate to and the rotor
//! speeds. Its measurements (eq. 2.27): the accelerometer against the model's specific force
//! at the strapdown's state, with the state-dependent covariance of eq. 2.33 (the gyroscope's
//! noise reaches the model through ω̃); the gyroscope against the block's rate; the
//! motor-speed sensor against its rotor speeds. The aids of the chosen set are the INS/GPS's.
//!
//! Error state (23): the INS/GPS's 16, then [δω_VD, δω_M]. Nominal, as Table 5.1 counts it:
//! 16 + 3 (+4 rotor speeds). The text's own implementation also integrates the block's
//! velocity (f_v), which none of eq. 2.27's measurements reads; Vasconcelos et al. eliminate
//! it (README, "ExVD and EmVD").

use super::aided::{add_spin_floors, BlockState, BlockStep, Command, ModelAided, Spin, Ties, VdBlock};
use super::aiding::skew;
use super::aids::ImuInterval;
use super::ekf::{expm, Block, Measurement};
use super::shell::{ErrorStateFilter, NavCore, Outcome, Shell, ATT, BA, BW, V};
use super::vd::{self, Body, VehicleDynamics};
use super::{Filter, FilterContext};
use crate::messages::topics::SensorRank;
use crate::messages::*;
use nalgebra::{Matrix3, SMatrix, Vector3, Vector4};

crate::error_state! {
    #[derive(Debug, Clone, Copy)]
    pub struct Nominal {
        nav: NavCore => NAV,
        baro_offset_pa: f64 => BARO,
        /// The body rate the model's moments integrate to, and the rotor speeds.
        spin: Spin => VD_SPIN,
    }
}
crate::block_state!(Nominal, core nav, spin spin => VD_SPIN);
pub const N: usize = VD_SPIN.end();
const VD_W: Block = <Nominal as BlockState>::RATE;
const VD_WM: Block = <Nominal as BlockState>::ROTORS;
const _: () = assert!(N == 23);

/// σ_zv of eq. 2.33: what the accelerometer's model leaves beyond the sensor's noise, m/s².
const ACCEL_MODEL_SIGMA: f64 = 1e-3;

/// The EmVD on the shared shell.
pub fn new(ctx: &FilterContext) -> Box<dyn Filter> {
    Box::new(ErrorStateFilter::new(Emvd::NAME, ctx, ModelAided::new(ctx, Emvd)))
}

/// The EmVD's vehicle-dynamics block: the model evaluated at the strapdown's state.
#[derive(Clone)]
pub struct Emvd;

type EmvdShell = Shell<Nominal, N>;

/// Where eq. 2.16 is evaluated: the strapdown's velocity in body axes, its attitude and its
/// rate ω̃ − b_ω, with the block's rotor speeds.
fn body(x: &Nominal, imu: &Imu) -> Body<f64> {
    let c_bn = x.nav.q.to_rotation_matrix().into_inner().transpose();
    Body {
        v_b: c_bn * x.nav.v,
        q: *x.nav.q.quaternion(),
        w: Vector3::from(imu.gyro_b_radps) - x.nav.bw,
        wm: x.spin.wm,
    }
}

/// Rows `row..row + R` of the model's Jacobian (`vd::VehicleDynamics::jacobian`) with respect
/// to the filter's error state, through the strapdown's state: v_b = C_bn v_n moves with δv_n
/// and with the attitude error (δv_b = C_bn δv_n + [v_b]× δθ), the rate ω̃ − b_ω with −δb_ω.
fn through_strapdown<const R: usize>(
    jac: &SMatrix<f64, { vd::ROWS }, { vd::COLUMNS }>,
    row: usize,
    at: &Body<f64>,
    c_bn: &Matrix3<f64>,
) -> SMatrix<f64, R, N> {
    let mut h = SMatrix::<f64, R, N>::zeros();
    let jv = jac.fixed_view::<R, 3>(row, vd::COL_V);
    h.fixed_view_mut::<R, 3>(0, V.start).copy_from(&(jv * c_bn));
    h.fixed_view_mut::<R, 3>(0, ATT.start)
        .copy_from(&(jv * skew(&at.v_b) + jac.fixed_view::<R, 3>(row, vd::COL_ATT)));
    h.fixed_view_mut::<R, 3>(0, BW.start)
        .copy_from(&-jac.fixed_view::<R, 3>(row, vd::COL_W));
    h.fixed_view_mut::<R, 4>(0, VD_WM.start)
        .copy_from(&jac.fixed_view::<R, 4>(row, vd::COL_WM));
    h
}

impl VdBlock<N> for Emvd {
    type State = Nominal;
    const NAME: &'static str = "emvd";
    const EMBEDDED: bool = true;

    fn standing(nav: NavCore, baro_offset_pa: f64, spin: Spin) -> Nominal {
        Nominal {
            nav,
            baro_offset_pa,
            spin,
        }
    }

    fn model_state(x: &Nominal, imu: &Imu) -> Body<f64> {
        body(x, imu)
    }

    /// The block's rate moves as the model's moments at the strapdown's state say.
    fn rate_at(vd: &VehicleDynamics, x: &Nominal, command: &Command, imu: &Imu, lag_s: f64) -> Vector3<f64> {
        let at = body(x, imu);
        x.spin.w + (vd.earlier(&at, &command.voltage, lag_s).w - at.w)
    }

    /// eq. 2.26: the block's rate and rotor speeds integrate the model's rates at the
    /// strapdown's state; while landed the rate is held and only the rotors move.
    fn predict(&self, sh: &mut EmvdShell, step: &BlockStep) {
        let Some(x) = sh.x.as_mut() else { return };
        if !step.command.landed {
            x.spin.w += step.increment.w;
        }
        x.spin.wm = step.end.wm;
        let (u, dt) = (&step.command.voltage, step.dt);
        let (phi, g, b) = block_matrices(step.vd, &step.mid, u, step.command.landed, dt);
        let s = &sh.ctx.sensors.imu.gyro;
        // The gyroscope's white noise reaches the block through ω̃ (eq. 2.31 G_VD), a density
        // σ² T integrated over the step (G σ² T Gᵀ dt); the voltages' σ_U is held over it
        // (B Σ_U Bᵀ dt², b being B dt).
        let gyro_density = s.noise.powi(2) / step.imu_rate_hz;
        let mut q = g * g.transpose() * (gyro_density * dt) + b * b.transpose() * sh.ctx.actuator_noise_v.powi(2);
        add_spin_floors::<Nominal, N>(&mut q, dt);
        sh.ekf.propagate(&phi, &q);
    }

    fn fuse_ties(&self, sh: &mut EmvdShell, ties: &Ties, out: &mut Vec<Innovation>) -> Outcome {
        let Some(x) = sh.x.as_ref() else {
            return Outcome::default();
        };
        let u = &ties.command.voltage;
        sh.apply(
            accelerometer_measurement(ties.vd, x, &sh.ctx, u, ties.imu, ties.lag_s, sh.t_ns),
            out,
        )
    }
}

/// Φ = exp(F dt) of the block's rows (eq. 2.30), the strapdown held over the step, G (eq.
/// 2.31: the gyroscope's noise through ω̃, per unit of rate, not times dt) and B dt (the
/// voltages'), at `mid`.
fn block_matrices(
    vd: &VehicleDynamics,
    mid: &Body<f64>,
    u: &Vector4<f64>,
    landed: bool,
    dt: f64,
) -> (SMatrix<f64, N, N>, SMatrix<f64, N, 3>, SMatrix<f64, N, 4>) {
    let c_bn = dcm_bn(mid);
    let jac = vd.jacobian(mid, u);
    let input = vd.input_jacobian(mid, u) * dt;
    let mut f = SMatrix::<f64, N, N>::zeros();
    let mut g = SMatrix::<f64, N, 3>::zeros();
    let mut b = SMatrix::<f64, N, 4>::zeros();
    f.fixed_rows_mut::<4>(VD_WM.start)
        .copy_from(&through_strapdown::<4>(&jac, vd::ROW_WM, mid, &c_bn));
    g.fixed_rows_mut::<4>(VD_WM.start)
        .copy_from(&-jac.fixed_view::<4, 3>(vd::ROW_WM, vd::COL_W));
    b.fixed_rows_mut::<4>(VD_WM.start).copy_from(&input.fixed_rows::<4>(6));
    if !landed {
        f.fixed_rows_mut::<3>(VD_W.start)
            .copy_from(&through_strapdown::<3>(&jac, vd::ROW_W, mid, &c_bn));
        g.fixed_rows_mut::<3>(VD_W.start)
            .copy_from(&-jac.fixed_view::<3, 3>(vd::ROW_W, vd::COL_W));
        b.fixed_rows_mut::<3>(VD_W.start).copy_from(&input.fixed_rows::<3>(3));
    }
    (expm(&(f * dt)), g, b)
}

fn dcm_bn(at: &Body<f64>) -> Matrix3<f64> {
    crate::models::rotation::dcm_nb(&at.q).transpose()
}

/// g_a (eq. 2.27a): the accelerometer reads the model's specific force at the strapdown's
/// state plus its bias. R (eq. 2.33) is the sensor's noise, the gyroscope's noise through the
/// model's rate dependence (J_ω σ_ω² J_ωᵀ: only the rotors' inflow depends on the rate, and
/// only along body z, so it is diagonal) and σ_zv. Both sensors' noise is that of the
/// interval's mean, σ²/m, and the model's force is taken back to where that mean is valid,
/// `lag_s` before the strapdown's state (the Jacobian stays the one at that state).
pub fn accelerometer_measurement(
    vd: &VehicleDynamics,
    x: &Nominal,
    ctx: &FilterContext,
    u: &Vector4<f64>,
    mean: &ImuInterval,
    lag_s: f64,
    t_ns: u64,
) -> Measurement<N> {
    let imu = &mean.imu;
    let at = body(x, imu);
    let predicted = vd.specific_force(&vd.earlier(&at, u, lag_s), u) + x.nav.ba;
    let s = &ctx.sensors.imu;
    let mut m = Measurement::new(
        SensorRank::Imu as u32,
        imu.seq,
        t_ns,
        &imu.accel_b_mps2,
        predicted.as_slice(),
        mean.variance(s.accel.noise) + ACCEL_MODEL_SIGMA.powi(2),
    );
    let jac = vd.jacobian(&at, u);
    m.h = through_strapdown::<3>(&jac, vd::ROW_F, &at, &dcm_bn(&at));
    m.h.fixed_view_mut::<3, 3>(0, BA.start).fill_with_identity();
    let j_w = jac.fixed_view::<3, 3>(vd::ROW_F, vd::COL_W);
    for (i, r) in m.r.iter_mut().enumerate() {
        *r += mean.variance(s.gyro.noise) * j_w.row(i).norm_squared();
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::aided::tests::{assert_block_transitions, assert_rate_and_motor_speed_jacobians, VOLTAGES};
    use crate::filters::aids::tests::{assert_jacobian, context, nav};
    use crate::filters::AidingSet;

    fn state() -> Nominal {
        Nominal {
            nav: nav(),
            baro_offset_pa: 35.0,
            spin: Spin {
                w: Vector3::new(0.3, -0.5, 0.2),
                wm: Vector4::new(470.0, 500.0, 490.0, 480.0),
            },
        }
    }

    fn imu() -> Imu {
        Imu {
            accel_b_mps2: [0.4, -0.3, -9.6],
            gyro_b_radps: [0.31, -0.49, 0.21],
            ..Default::default()
        }
    }

    #[test]
    fn the_measurements_match_finite_differences() {
        let ctx = context(AidingSet::Thesis);
        let vd = VehicleDynamics::new(&ctx);
        let u = VOLTAGES;
        let x = state();
        assert_jacobian::<_, N>("g_a", &x, |x| {
            accelerometer_measurement(&vd, x, &ctx, &u, &ImuInterval::single(imu()), 0.0, 0)
        });
        assert_rate_and_motor_speed_jacobians::<Emvd, N>(&x, &imu());
    }

    /// eq. 2.33's R is diagonal, as the core needs it: the specific force depends on the rate
    /// along body z only; and the gyroscope's share is there (non-zero) when the rotors turn.
    #[test]
    fn the_accelerometer_covariance_is_diagonal_and_carries_the_gyroscope() {
        let ctx = context(AidingSet::Thesis);
        let vd = VehicleDynamics::new(&ctx);
        let u = VOLTAGES;
        let at = body(&state(), &imu());
        let jac = vd.jacobian(&at, &u);
        let j_w = jac.fixed_view::<3, 3>(vd::ROW_F, vd::COL_W);
        assert_eq!(j_w.row(0).norm(), 0.0);
        assert_eq!(j_w.row(1).norm(), 0.0);
        let m = accelerometer_measurement(&vd, &state(), &ctx, &u, &ImuInterval::single(imu()), 0.0, 0);
        assert!(m.r[2] > m.r[0], "{:?}", m.r);
    }

    /// Φ against central differences of the block's integration at the strapdown's state (the
    /// strapdown held over the step), in flight and standing.
    #[test]
    fn the_block_transition_matches_finite_differences() {
        let (u, dt) = (VOLTAGES, 0.01);
        let step = |vd: &VehicleDynamics, x: &Nominal, landed| {
            let (end, increment) = vd.integrate(&body(x, &imu()), &u, dt, true);
            Nominal {
                spin: Spin {
                    w: if landed { x.spin.w } else { x.spin.w + increment.w },
                    wm: end.wm,
                },
                ..*x
            }
        };
        assert_block_transitions::<_, N>(&state(), step, |vd, landed| {
            let (mid, _) = vd.integrate(&body(&state(), &imu()), &u, 0.5 * dt, true);
            block_matrices(vd, &mid, &u, landed, dt).0
        });
    }
}
