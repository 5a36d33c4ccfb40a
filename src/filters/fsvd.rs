//! The Full State Vehicle Dynamics filter for the quadrotor (ch. 3, eq. 3.1–3.8):
//! the prediction is driven only by the four motor voltages through the vehicle model — the
//! same generic equations the truth integrates (`models::quadrotor`) — and every sensor, the
//! IMU too, is a measurement: the accelerometer sees the model's specific force plus its bias,
//! the gyroscope the body rate plus its bias, the motor-speed sensor the rotor speeds.
//!
//! Error state (23): [δp_n, δv_b, δθ, δb_a, δb_ω, δω_b, δω_M, δ barometer offset]; the
//! barometer's weather offset is a state in both filters (see `aiding::baro_measurement`). The
//! attitude error is
//! body-side, q = q̂ ⊗ Exp(δθ). F and the accelerometer's H are exact Jacobians of the model
//! in closed form — the flight model's (`quadrotor::flight_jacobian`) plus the feet's while one
//! touches (`GroundContact::jacobian`) — taken over the states the model reads only
//! (`model_index`): the biases and the barometer offset do not enter it, so their columns of
//! F are zero and Φ is the identity there.
//!
//! The ground is part of that model (`models::ground`, the contact the truth integrates): the
//! vehicle standing, sliding or tipping on its feet, lifting off and touching down is predicted
//! by the same equations as flight, and the accelerometer sees the feet's reaction. There is no
//! landed mode, no held state and no zero-velocity aid: the motor command's *landed* flag only
//! times `fsvd-pe`'s consider window. On level ground the contact fixes the tilt, so the
//! accelerometer's horizontal reading at rest is its bias: the tilt–bias ambiguity an INS
//! keeps after levelling does not arise.
//!
//! Process noise is only what the truth injects — the bias drift and σ_U on the voltages,
//! held per 10 ms tick as the truth holds it (eq. 3.6, B Σ_A Bᵀ) — plus a small floor for
//! discretisation, stated below as densities.

use super::aiding::*;
use super::aids::{fuse_gnss, BaroAid, MagAid};
use super::ekf::{expm_with_constants, mul, Block, Measurement};
use super::shell::{Design, ErrorStateFilter, NavState, Outcome, Shell};
use super::FilterContext;
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::*;
use crate::models::ground::{
    GroundContact, ANY_FOOT_SLIDES, CONTACT_ATT, CONTACT_COLUMNS, CONTACT_P, CONTACT_V, CONTACT_W,
};
use crate::models::quadrotor::{
    derivative, flight_jacobian, rotor_output, rotor_position, External, QuadrotorParams, JAC_LN_MASS, JAC_ROWS,
    JAC_ROW_F, JAC_ROW_V, JAC_ROW_W, JAC_ROW_WM,
};
use crate::models::rotation::{dcm_nb, skew};
use nalgebra::{Matrix3, Quaternion, RealField, SMatrix, SVector, UnitQuaternion, Vector3, Vector4};
use num_dual::{jacobian, DualSVec64};

crate::error_state! {
    /// The nominal state in any scalar (f64, or dual numbers for Jacobians).
    #[derive(Debug, Clone, Copy)]
    pub struct State<T> {
        p: Vector3<T> => P,
        v_b: Vector3<T> => VB,
        q: Quaternion<T> => ATT,
        ba: Vector3<T> => BA,
        bw: Vector3<T> => BW,
        w: Vector3<T> => W,
        wm: Vector4<T> => WM,
        baro_offset_pa: T => BARO,
        /// [δ₀, δ₁, δₘ]: ln of C_T0, k_T and the mass over the model's; zero where not
        /// estimated (`fsvd-pe` has the first two rows, `fsvd-pe-mass` all three).
        prop: Vector3<T> => PARAMS,
    }
    constrain(x) {
        x.wm = x.wm.map(|w| w.max(0.0));
    }
}
/// The plain FSVD's error state: the model's parameters are taken as right.
pub const PLAIN_N: usize = BARO.end();
const _: () = assert!(PLAIN_N == 23);
/// `fsvd-pe` (ch. 5.3.7) appends the errors of the model's C_T0 and k_T as random constants —
/// the filter's values are C_T0·e^δ₀, k_T·e^δ₁ (`with_propulsion`); every other part is the
/// same filter.
const PROP: Block = Block::new("propulsion_error", PARAMS.start, 2);
pub const PE_N: usize = PROP.end();
/// `fsvd-pe-mass` appends the vehicle's mass, m·e^δₘ, the same way.
const MASS: Block = PROP.then("mass_error", 1);
pub const PE_MASS_N: usize = MASS.end();
const _: () = assert!(PE_MASS_N == PARAMS.end());
/// The states the model does not read: the two biases and the barometer offset.
const NOT_IN_MODEL: usize = BA.dim + BW.dim + BARO.dim;
/// The model's columns (`model_index`) of each filter: what its Jacobians are taken over.
pub const PLAIN_M: usize = PLAIN_N - NOT_IN_MODEL;
pub const PE_M: usize = PE_N - NOT_IN_MODEL;
pub const PE_MASS_M: usize = PE_MASS_N - NOT_IN_MODEL;

/// The error state's index of model column c: p, v_b, θ (0..9), ω_b (9..12), the rotor speeds
/// (12..16), then the estimated parameters.
const fn model_index(c: usize) -> usize {
    match c {
        0..9 => c,
        9..12 => W.start + c - 9,
        12..16 => WM.start + c - 12,
        _ => PROP.start + c - 16,
    }
}
/// The model's column of the mass's logarithm (`fsvd-pe-mass`).
const MASS_COLUMN: usize = 16 + 2;
const _: () = assert!(
    CONTACT_P == 0 && CONTACT_V == 3 && CONTACT_ATT == 6 && CONTACT_W == 9 && JAC_LN_MASS + 3 == MASS_COLUMN,
    "the contact's columns are the model's first twelve, the flight model's the model's from the velocity on"
);
/// P0 σ of `fsvd-pe`'s relative C_T0 and k_T errors (and `fsvd-pe-mass`'s mass): the 5 % the
/// *varied* case draws with (ch. 5.3.6), as a user who knows them to a few percent would set it.
pub const PROPULSION_PRIOR_SIGMA: f64 = 0.05;
/// From the command to climb until this long after the prediction leaves the ground, the
/// propulsion errors are only *considered* (their doubt widens every other state's
/// covariance; no measurement moves them): the lift-off is where the model is furthest from
/// the truth, and a random constant would learn its errors for good (docs/tuning.md).
const LIFT_OFF_NS: u64 = 15_000_000_000;

/// Process-noise floors (densities) for what discretisation and rounding leave; the truth
/// itself injects no process noise but the voltage noise and the bias drift, and the filter
/// integrates the same model with the same step. The model pins some directions so well that
/// any floor one can see dominates them: these only keep the covariance from collapsing in
/// exact arithmetic (docs/tuning.md, "FSVD floors").
const FLOOR_P: f64 = 1e-14; // m²/s
const FLOOR_VB: f64 = 1e-14; // m²/s³
const FLOOR_ATT: f64 = 1e-14; // rad²/s
const FLOOR_W: f64 = 1e-14; // rad²/s³
const FLOOR_WM: f64 = 1e-12; // rad²/s³
/// `fsvd-pe`'s C_T0 and k_T are constants in the truth, but what the filter learns them from
/// carries errors it does not model (what the lift-off leaves in the other states), and as
/// pure random constants they became overconfident (docs/tuning.md, "FSVD floors").
const FLOOR_PROPULSION: f64 = 1e-10; // 1/s, on the logarithms
/// The truth's integration step; the filter integrates its model with the same.
const SUBSTEP_S: f64 = 0.002;
/// How far F dt may move over a standing step for one exponential to serve (`settled`): a
/// thousandth of Φ's entries, ten times below the Jacobian test's tolerance on its feet.
const SETTLED_F_DT: f64 = 1e-3;
/// P0 σ of the body rate at the start, rad/s: the vehicle stands still.
const INITIAL_RATE_SIGMA: f64 = 1e-3;
/// Loss of the prediction's input (CONTRACT.md): a command is stamped for the next tick, so
/// one older than five ticks is missing. The filter then holds the last voltages with this
/// σ (a controller's commands move by about that within a second of hover) and says
/// *degraded*; after a second without one it says *invalid*.
const COMMAND_STALE_NS: u64 = 50_000_000;
const COMMAND_LOST_NS: u64 = 1_000_000_000;
const HELD_VOLTAGE_SIGMA_V: f64 = 0.5;

/// Random-walk densities of the body rate (rad²/s³) and velocity (m²/s³) while a foot
/// touches, scaled by how likely the linearisation crosses one of the contact's kinks
/// (`contact_kink_doubt`): what linearising misses when feet leave or meet the ground at
/// other instants than the model's. Standing firmly the contact is linear and the truth's
/// rate exactly zero, so a constant density there was doubt no truth had (docs/tuning.md,
/// "Contact noise only near a kink").
const CONTACT_RATE_DENSITY: f64 = 1e-5;
const CONTACT_VELOCITY_DENSITY: f64 = 1e-5;
/// The same densities while the vehicle touches down (`update_touching_down`): its height is
/// known to centimetres, so the truth's feet meet the ground before or after the model's, and
/// the gyroscope and accelerometer see an impact the model has not predicted yet. The rate's
/// is the larger: at 1e-3 the gyroscope was refused for 0.3 s while the truth rocked on one
/// foot, and the attitude left it by 1.5°. A take-off needs neither: it leaves the ground the
/// model stands on, where the heights agree.
const TRANSITION_RATE_DENSITY: f64 = 1e-2;
const TRANSITION_VELOCITY_DENSITY: f64 = 1e-3;
/// A touch-down begins with a foot coming down faster than this inside the band of
/// `TRANSITION_HEIGHT_M` plus 3σ of the height above the ground, rotors carrying at least
/// half the weight.
const TOUCHDOWN_SINK_MPS: f64 = 0.05;
const TRANSITION_HEIGHT_M: f64 = 0.02;
/// Gyroscope samples refused in a row, while lifting off, that contradict the standing model
/// (`contact_evidence`): 30 ms, the first refusals of a truth already tipping.
const CONTRADICTED_GYRO_SAMPLES: u32 = 3;
/// What the contact had pinned, doubted again when it is contradicted: rates to 0.3 rad/s,
/// attitude to 1.8°, velocity to 0.3 m/s — the scale of a vehicle tipping off one foot.
const RELEASED_RATE_VAR: f64 = 0.1; // (rad/s)²
const RELEASED_ATTITUDE_VAR: f64 = 1e-3; // rad²
const RELEASED_VELOCITY_VAR: f64 = 0.1; // (m/s)²

/// The model's parameters with the state's propulsion errors applied: C_T0·e^δ₀, k_T·e^δ₁
/// (exactly the model's own while they are zero). Logarithms, because the motors' load is
/// k_T·C_T0·ω² — the product the spinning rotors pin down long before the flight separates
/// the factors — and in logarithms that constraint is linear, δ₀ + δ₁: with relative errors
/// (1 + δ) its curvature δ₀δ₁ left C_T0 0.15–1 % off at 40 s with σ 0.02 % when the truth was
/// 8–12 % off (4 of 20 runs).
fn with_propulsion<T: RealField + Copy>(params: &QuadrotorParams<T>, prop: &Vector3<T>) -> QuadrotorParams<T> {
    QuadrotorParams {
        ct0: params.ct0 * prop.x.exp(),
        torque_per_thrust: params.torque_per_thrust * prop.y.exp(),
        mass: params.mass * prop.z.exp(),
        ..*params
    }
}

/// The rotors' thrust without inflow (C_T0 ω² summed): what standing or hovering rotors carry.
fn static_thrust(p: &QuadrotorParams<f64>, wm: &Vector4<f64>) -> f64 {
    wm.iter().map(|w| p.ct0 * w * w).sum()
}

/// What the prediction integrates: the vehicle's parameters, its ground and gravity.
#[derive(Debug, Clone, Copy)]
struct Model<T> {
    params: QuadrotorParams<T>,
    /// `None` where the vehicle file disables the ground.
    ground: Option<GroundContact<T>>,
    gravity: T,
}

impl Model<f64> {
    fn cast<T: RealField + Copy + From<f64>>(&self) -> Model<T> {
        Model {
            params: self.params.cast(),
            ground: self.ground.map(|g| g.cast()),
            gravity: T::from(self.gravity),
        }
    }
}

impl<T: RealField + Copy> Model<T> {
    /// The feet's reaction on the vehicle in state `x`, and whether any foot touches.
    fn contact(&self, x: &State<T>) -> (External<T>, bool) {
        match &self.ground {
            Some(g) => {
                let c = g.contact(self.params.arm, &x.p, &x.v_b, &x.q, &x.w);
                (c.external, c.touching())
            }
            None => (External::none(), false),
        }
    }

    /// `Contact::mode` in state `x` (0 without a ground).
    fn contact_mode(&self, x: &State<T>) -> u16 {
        self.ground
            .as_ref()
            .map_or(0, |g| g.contact(self.params.arm, &x.p, &x.v_b, &x.q, &x.w).mode)
    }

    /// eq. 4.1 with the motors (eq. 4.12) and the ground's reaction; `params` are the model's
    /// with x's propulsion errors applied (`with_propulsion`), which an integration keeps
    /// constant, so it takes their exponentials once rather than at every stage.
    fn rates(&self, params: &QuadrotorParams<T>, x: &State<T>, u: &Vector4<T>) -> Rates<T> {
        let (ground, _) = self.contact(x);
        let d = derivative(params, self.gravity, &x.q, &x.v_b, &x.w, &x.wm, u, &ground);
        Rates {
            p: d.p_n,
            v_b: d.v_b,
            q: d.q,
            w: d.omega_b,
            wm: d.motor_omega,
        }
    }

    /// The accelerometer's model: the specific force of the model (eq. 4.1b) — rotors, drag
    /// and the feet's reaction — plus its bias.
    fn specific_force(&self, x: &State<T>, u: &Vector4<T>) -> Vector3<T> {
        let params = &with_propulsion(&self.params, &x.prop);
        let (ground, _) = self.contact(x);
        (rotor_output(params, &x.v_b, &x.w, &x.wm, u).force_b + ground.force_b) / params.mass + x.ba
    }
}

/// What the model says about the vehicle at one instant.
struct Rates<T: RealField + Copy> {
    p: Vector3<T>,
    v_b: Vector3<T>,
    q: Quaternion<T>,
    w: Vector3<T>,
    wm: Vector4<T>,
}

fn axpy(x: &State<f64>, k: &Rates<f64>, h: f64) -> State<f64> {
    State {
        p: x.p + k.p * h,
        v_b: x.v_b + k.v_b * h,
        q: x.q + k.q * h,
        ba: x.ba,
        bw: x.bw,
        w: x.w + k.w * h,
        wm: x.wm + k.wm * h,
        baro_offset_pa: x.baro_offset_pa,
        prop: x.prop,
    }
}

/// RK4 over `dt` in sub-steps of the truth's 2 ms, the voltage held (zero-order hold).
fn integrate(model: &Model<f64>, x: &State<f64>, u: &Vector4<f64>, dt: f64) -> State<f64> {
    let (steps, h) = substeps(dt);
    let params = with_propulsion(&model.params, &x.prop);
    (0..steps).fold(*x, |s, _| rk4_step(model, &params, &s, u, h))
}

/// How many of the truth's 2 ms sub-steps `dt` takes, and their length: every model the
/// filters integrate steps as the truth does.
pub(crate) fn substeps(dt: f64) -> (usize, f64) {
    let steps = (dt / SUBSTEP_S).ceil().max(1.0) as usize;
    (steps, dt / steps as f64)
}

/// One RK4 step of `h`; `params` as `Model::rates` takes them (x's propulsion errors, which
/// the step keeps).
fn rk4_step(model: &Model<f64>, params: &QuadrotorParams<f64>, x: &State<f64>, u: &Vector4<f64>, h: f64) -> State<f64> {
    let mut s = *x;
    let k1 = model.rates(params, &s, u);
    let k2 = model.rates(params, &axpy(&s, &k1, h / 2.0), u);
    let k3 = model.rates(params, &axpy(&s, &k2, h / 2.0), u);
    let k4 = model.rates(params, &axpy(&s, &k3, h), u);
    let sum = |a: &dyn Fn(&Rates<f64>) -> SVector<f64, 4>| (a(&k1) + a(&k2) * 2.0 + a(&k3) * 2.0 + a(&k4)) * (h / 6.0);
    let v3 = |v: Vector3<f64>| SVector::<f64, 4>::new(v.x, v.y, v.z, 0.0);
    let dp = sum(&|k| v3(k.p));
    let dv = sum(&|k| v3(k.v_b));
    let dw = sum(&|k| v3(k.w));
    let dq = sum(&|k| SVector::<f64, 4>::new(k.q.w, k.q.i, k.q.j, k.q.k));
    let dwm = sum(&|k| k.wm);
    s.p += dp.xyz();
    s.v_b += dv.xyz();
    s.w += dw.xyz();
    s.q = (s.q + Quaternion::new(dq[0], dq[1], dq[2], dq[3])).normalize();
    s.wm = (s.wm + dwm).map(|w| w.max(0.0));
    s
}

/// The FSVD's design with an error state of N: `PLAIN_N` (`Fsvd`), `PE_N` (`FsvdPe`) or
/// `PE_MASS_N` (`FsvdPeMass`), of which M (`PLAIN_M`, …) enter the model.
#[derive(Clone)]
pub struct VehicleModel<const N: usize, const M: usize> {
    model: Model<f64>,
    battery_v: f64,
    /// The voltages of the latest command, clamped as reality clamps them.
    input: Vector4<f64>,
    first_imu: Option<Imu>,
    first_motor_speed: Option<MotorSpeed>,
    baro: BaroAid,
    mag: MagAid,
    /// The command's *landed* flag: it only times `fsvd-pe`'s consider window.
    landed: bool,
    /// `t_valid` of the latest usable motor command.
    last_command_ns: Option<u64>,
    /// When the prediction last left the ground after the command to climb.
    airborne_since_ns: Option<u64>,
    /// Whether the vehicle is touching down (`update_touching_down`).
    touching_down: bool,
    /// Whether the model stands while its rotors may carry the weight (`update_touching_down`).
    lifting_off: bool,
    /// The vehicle file's ground, kept while the prediction flies without it
    /// (`contact_evidence`).
    ground: Option<GroundContact<f64>>,
    /// Gyroscope samples refused in a row while lifting off.
    gyro_refusals_lifting_off: u32,
}

/// The FSVD filter of N states, M of them in the model.
pub type FsvdFilter<const N: usize, const M: usize> = ErrorStateFilter<VehicleModel<N, M>, N>;
/// The shell an FSVD of N states runs on.
type FsvdShell<const N: usize> = Shell<State<f64>, N>;

/// Builds the FSVD of N states.
pub fn new<const N: usize, const M: usize>(ctx: &FilterContext) -> FsvdFilter<N, M> {
    ErrorStateFilter::new(VehicleModel::<N, M>::NAME, ctx, VehicleModel::new(ctx))
}

/// The plain FSVD (`fsvd`).
pub type Fsvd = FsvdFilter<PLAIN_N, PLAIN_M>;
/// The FSVD estimating C_T0 and k_T (`fsvd-pe`).
pub type FsvdPe = FsvdFilter<PE_N, PE_M>;
/// The FSVD estimating C_T0, k_T and the mass (`fsvd-pe-mass`).
pub type FsvdPeMass = FsvdFilter<PE_MASS_N, PE_MASS_M>;

impl<const N: usize, const M: usize> VehicleModel<N, M> {
    /// How many model parameters the state carries after the barometer offset.
    const PARAMETERS: usize = {
        assert!(
            N == PLAIN_N || N == PE_N || N == PE_MASS_N,
            "the FSVD's error state is PLAIN_N, PE_N or PE_MASS_N"
        );
        assert!(M + NOT_IN_MODEL == N, "M is the model's columns of N");
        N - PLAIN_N
    };
    const ESTIMATES_PROPULSION: bool = Self::PARAMETERS > 0;
    const NAME: &'static str = match Self::PARAMETERS {
        0 => "fsvd",
        2 => "fsvd-pe",
        _ => "fsvd-pe-mass",
    };
    /// The estimated parameters' block.
    const PARAMETER_BLOCK: Block = Block::new("model_parameters", PROP.start, Self::PARAMETERS);

    fn new(ctx: &FilterContext) -> Self {
        let model = Model {
            params: QuadrotorParams::from_config(&ctx.vehicle),
            ground: GroundContact::from_config(&ctx.vehicle.ground),
            gravity: ctx.gravity,
        };
        Self {
            model,
            battery_v: ctx.vehicle.battery_v,
            input: Vector4::zeros(),
            first_imu: None,
            first_motor_speed: None,
            baro: BaroAid::default(),
            mag: MagAid::default(),
            landed: true,
            last_command_ns: None,
            airborne_since_ns: None,
            touching_down: false,
            lifting_off: false,
            ground: model.ground,
            gyro_refusals_lifting_off: 0,
        }
    }

    /// A touch-down begins when a foot moves down into the band near the ground (the vehicle
    /// sinking, or tipping towards it) with the rotors carrying at least half the weight, and
    /// lasts, through any bounce, until the vehicle rests on its feet or climbs out of the
    /// band. A level take-off is none: it leaves the ground the model stands on, where the
    /// heights agree.
    fn update_touching_down(&mut self, sh: &FsvdShell<N>) {
        let Some(x) = sh.x else { return };
        // Without a ground (none in the vehicle file, or let go of on evidence) nothing touches
        // down, and a released lift-off stays one.
        if self.model.ground.is_none() {
            self.touching_down = false;
            return;
        }
        let p = &with_propulsion(&self.model.params, &x.prop);
        let carried = static_thrust(p, &x.wm) > 0.5 * p.mass * sh.ctx.gravity;
        let c_nb = dcm_nb(&x.q);
        let band = TRANSITION_HEIGHT_M + 3.0 * sh.ekf.var(P.start + 2).sqrt();
        let (mut in_band, mut a_foot_comes_down) = (false, false);
        for i in 0..4 {
            let r = rotor_position(p.arm, i);
            if (x.p + c_nb * r).z > -band {
                in_band = true;
                a_foot_comes_down |= (c_nb * (x.v_b + x.w.cross(&r))).z > TOUCHDOWN_SINK_MPS;
            }
        }
        self.touching_down = carried && in_band && (self.touching_down || a_foot_comes_down);
        // The band first: it is a constant `false` for the plain FSVD, the contact is not.
        self.lifting_off = self.may_carry_weight(sh, &x) && self.model.contact(&x).1;
    }

    /// Whether the rotors may carry the weight: their thrust within 3σ of the propulsion's
    /// doubt (C_T0 and, where estimated, the mass) of it. Only a filter that doubts its
    /// propulsion has such a band; the plain FSVD lifts off where its model does.
    fn may_carry_weight(&self, sh: &FsvdShell<N>, x: &State<f64>) -> bool {
        if !Self::ESTIMATES_PROPULSION {
            return false;
        }
        let p = &with_propulsion(&self.model.params, &x.prop);
        let thrust_to_weight = static_thrust(p, &x.wm) / (p.mass * sh.ctx.gravity);
        let b = PROP.start;
        let p = sh.ekf.p();
        let mut var = p[(b, b)];
        if Self::PARAMETERS > 2 {
            let m = MASS.start;
            var += p[(m, m)] - 2.0 * p[(b, m)];
        }
        thrust_to_weight > 1.0 - 3.0 * var.max(0.0).sqrt()
    }

    /// The gyroscope's verdict on the standing model: refused `CONTRADICTED_GYRO_SAMPLES`
    /// times in a row while lifting off, the truth has left the ground the model stands on
    /// (its thrust was short), so the prediction lets go of the ground and the states the
    /// contact pinned are doubted again (docs/tuning.md, "Lift-off on evidence").
    fn contact_evidence(&mut self, sh: &mut FsvdShell<N>, gyro_refused: bool) {
        if self.model.ground.is_none() {
            return;
        }
        self.gyro_refusals_lifting_off = if gyro_refused && self.lifting_off && self.touching(sh) {
            self.gyro_refusals_lifting_off + 1
        } else {
            0
        };
        if self.gyro_refusals_lifting_off >= CONTRADICTED_GYRO_SAMPLES {
            self.set_ground(None);
            let p = sh.ekf.p_mut();
            for i in 0..3 {
                p[(W.start + i, W.start + i)] += RELEASED_RATE_VAR;
                p[(ATT.start + i, ATT.start + i)] += RELEASED_ATTITUDE_VAR;
                p[(VB.start + i, VB.start + i)] += RELEASED_VELOCITY_VAR;
            }
        }
    }

    /// The ground comes back once the model's vehicle is above it, or the controller says it
    /// is down, or the rotors no longer may carry the weight.
    fn restore_ground(&mut self, sh: &FsvdShell<N>) {
        let Some(x) = sh.x else { return };
        if !self.ground_released() {
            return;
        }
        let full = Model {
            ground: self.ground,
            ..self.model
        };
        if !full.contact(&x).1 || self.landed || !self.may_carry_weight(sh, &x) {
            self.set_ground(self.ground);
        }
    }

    fn ground_released(&self) -> bool {
        self.model.ground.is_none() && self.ground.is_some()
    }

    fn set_ground(&mut self, ground: Option<GroundContact<f64>>) {
        self.model.ground = ground;
    }

    /// Whether the predicted vehicle stands on any of its feet.
    fn touching(&self, sh: &FsvdShell<N>) -> bool {
        sh.x.is_some_and(|x| self.model.contact(&x).1)
    }

    /// Initialises at the first GPS fix with the same rules as the INS (docs/design.md), plus the
    /// rotor speeds from the first motor-speed sample.
    fn initialise(&mut self, sh: &mut FsvdShell<N>, gps: &Gps) {
        let (Some(imu), Some(mag), Some(baro), Some(ms)) = (
            self.first_imu,
            self.mag.first().copied(),
            self.baro.first().copied(),
            self.first_motor_speed,
        ) else {
            return;
        };
        let s = &sh.ctx.sensors;
        let (p_gps, sigma) = gps_position_n(&sh.ctx.frame, gps, s);
        // A fix without a position is no start; the next one may be.
        if !p_gps.iter().all(|c| c.is_finite()) {
            return;
        }
        let (baro_offset_pa, baro_offset_var) = initial_baro_offset(&baro, sh.ctx.frame.origin.height_m, s);
        let field = Vector3::from(mag.field_b);
        let wm = Vector4::from(ms.omega_radps);
        // Standing on level ground the feet set the tilt: the vehicle starts level, sunk in as
        // far as the weight its idling rotors leave, and the accelerometer's horizontal reading
        // is its bias. Without a ground the accelerometer levels it, as in the INS.
        let (init, height) = match self.model.ground {
            Some(ground) => {
                let level = Vector3::new(0.0, 0.0, -sh.ctx.gravity);
                let mut init = initial_attitude_with_covariance(&level, &field, s);
                init.p_att_accel_bias = Matrix3::zeros();
                let p = &self.model.params;
                (init, ground.rest_sink(p.mass * sh.ctx.gravity - static_thrust(p, &wm)))
            }
            None => (
                initial_attitude_with_covariance(&Vector3::from(imu.accel_b_mps2), &field, s),
                0.0,
            ),
        };
        let x = State {
            p: Vector3::new(p_gps.x, p_gps.y, height),
            v_b: Vector3::zeros(),
            q: *init.q_nb.quaternion(),
            ba: Vector3::zeros(),
            bw: Vector3::zeros(),
            w: Vector3::zeros(),
            wm,
            baro_offset_pa,
            prop: Vector3::zeros(),
        };
        let mut p0 = SMatrix::<f64, N, N>::zeros();
        let blocks = SharedBlocks {
            position: P,
            velocity: VB,
            attitude: ATT,
            accel_bias: BA,
            gyro_bias: BW,
        };
        shared_initial_covariance(&mut p0, &blocks, &sigma, &init, s);
        for i in 0..3 {
            p0[(W.start + i, W.start + i)] = INITIAL_RATE_SIGMA.powi(2);
        }
        for i in 0..4 {
            p0[(WM.start + i, WM.start + i)] = s.motor_speed.noise_radps.powi(2);
        }
        p0[(BARO.start, BARO.start)] = baro_offset_var;
        for i in 0..Self::PARAMETERS {
            p0[(PROP.start + i, PROP.start + i)] = PROPULSION_PRIOR_SIGMA.powi(2);
        }
        sh.start(x, p0);
    }

    /// Φ = exp(F dt) on the model's columns (the identity on the others), with F the model's
    /// Jacobian at `x` (mid-step). F's rows of the biases, the offset and the parameters are
    /// zero, and so are its columns of the states the model does not read: Φ is exp of the
    /// model's M × M block and the identity elsewhere.
    fn model_transition(&self, x: &State<f64>, dt: f64) -> SMatrix<f64, M, M> {
        let mut f = self.model_jacobian(x);
        // δθ̇ = δω_b − [ω̂]× δθ for the body-side error.
        f.fixed_view_mut::<3, 3>(6, 6).copy_from(&-skew(&x.w));
        f.fixed_view_mut::<3, 3>(6, 9).copy_from(&Matrix3::identity());
        // The feet's springs and dampers are stiff (tilt poles near −700 /s): a series in
        // F dt alone would not converge, so `expm` scales and squares. The estimated
        // parameters after the plain FSVD's columns are constants: their rows of F are zero.
        expm_with_constants::<M, PLAIN_M>(&(f * dt))
    }

    /// ∂(ṗ, v̇_b, ω̇_b, ω̇_M) over the model's columns at `x` (the attitude's rows left zero).
    fn model_jacobian(&self, x: &State<f64>) -> SMatrix<f64, M, M> {
        let d = self.model_partials(x);
        let mut f = SMatrix::<f64, M, M>::zeros();
        // ṗ = C_nb v_b, C_nb → Ĉ_nb (I + [δθ]×).
        let c_nb = dcm_nb(&x.q);
        f.fixed_view_mut::<3, 3>(0, 3).copy_from(&c_nb);
        f.fixed_view_mut::<3, 3>(0, 6).copy_from(&(-c_nb * skew(&x.v_b)));
        f.fixed_rows_mut::<3>(3).copy_from(&d.fixed_rows::<3>(JAC_ROW_V));
        f.fixed_rows_mut::<3>(9).copy_from(&d.fixed_rows::<3>(JAC_ROW_W));
        f.fixed_rows_mut::<4>(12).copy_from(&d.fixed_rows::<4>(JAC_ROW_WM));
        f
    }

    /// ∂[v̇_b, ω̇_b, ω̇_M, f_b] over the model's columns at `x`, in closed form: the flight
    /// model's (`flight_jacobian`, with the state's propulsion errors applied) plus the feet's
    /// (`GroundContact::jacobian`) while one touches.
    fn model_partials(&self, x: &State<f64>) -> SMatrix<f64, JAC_ROWS, M> {
        let params = with_propulsion(&self.model.params, &x.prop);
        let flight = flight_jacobian(&params, self.model.gravity, &x.q, &x.v_b, &x.w, &x.wm, &self.input);
        let mut d = SMatrix::<f64, JAC_ROWS, M>::zeros();
        // The flight model's columns are the model's from the body velocity on.
        for c in 3..M {
            d.set_column(c, &flight.column(c - 3));
        }
        let Some(ground) = &self.model.ground else { return d };
        let (contact, jac) = ground.jacobian(params.arm, &x.p, &x.v_b, &x.q, &x.w);
        if !contact.touching() {
            return d;
        }
        // The contact's columns are the model's first twelve (`CONTACT_*`).
        for c in 0..CONTACT_COLUMNS {
            for k in 0..3 {
                let force = jac[(k, c)] / params.mass;
                d[(JAC_ROW_V + k, c)] += force;
                d[(JAC_ROW_F + k, c)] += force;
                d[(JAC_ROW_W + k, c)] += jac[(3 + k, c)] / params.inertia[k];
            }
        }
        if M > MASS_COLUMN {
            for k in 0..3 {
                let force = -contact.external.force_b[k] / params.mass;
                d[(JAC_ROW_V + k, MASS_COLUMN)] += force;
                d[(JAC_ROW_F + k, MASS_COLUMN)] += force;
            }
        }
        d
    }

    /// The error state's Φ of a transition on the model's columns.
    fn full_transition(e: &SMatrix<f64, M, M>) -> SMatrix<f64, N, N> {
        let mut phi = SMatrix::<f64, N, N>::identity();
        for j in 0..M {
            for i in 0..M {
                phi[(model_index(i), model_index(j))] = e[(i, j)];
            }
        }
        phi
    }

    /// The state `dt` after `x` and the transition Φ over that step, taken at mid-step: a
    /// Jacobian frozen at the start misses how the state moves within the step (0.4 % on the
    /// rotor rows). Where the feet's contact changes its mode within the step (a foot meets
    /// or leaves the ground, its spring stops pushing, it slides), F jumps at the kink, so
    /// there Φ is the product of one per 2 ms sub-step; so it is on the feet until F has
    /// settled (`settled`). Within one mode in flight, and standing settled, F barely moves
    /// over the step, so one exponential at mid-step serves, stiff (contact poles near
    /// −700 /s) as it is.
    /// Also returns the mid-step state, where the process noise is evaluated.
    fn propagation(&self, x: &State<f64>, dt: f64) -> (State<f64>, SMatrix<f64, N, N>, State<f64>) {
        let mid = integrate(&self.model, x, &self.input, 0.5 * dt);
        let end = integrate(&self.model, x, &self.input, dt);
        let mode = self.model.contact_mode(x);
        let one_mode = mode & ANY_FOOT_SLIDES == 0
            && self.model.contact_mode(&end) == mode
            && (mode == 0 || self.model.contact_mode(&mid) == mode && self.settled(x, &end, dt));
        if one_mode {
            return (end, Self::full_transition(&self.model_transition(&mid, dt)), mid);
        }
        let (steps, h) = substeps(dt);
        let params = with_propulsion(&self.model.params, &x.prop);
        let mut s = *x;
        // The product of block-diagonal [E, I] is [∏E, I]: multiplied on the model's block,
        // the first factor taken as it is (its product with I is itself, to the bit).
        let mut e: Option<SMatrix<f64, M, M>> = None;
        for step in 0..steps {
            let mid = rk4_step(&self.model, &params, &s, &self.input, 0.5 * h);
            let phi = self.model_transition(&mid, h);
            e = Some(e.map_or(phi, |e| mul(&phi, &e)));
            // The last step's end is `end`, integrated above by the same steps.
            if step + 1 < steps {
                s = rk4_step(&self.model, &params, &s, &self.input, h);
            }
        }
        let e = e.unwrap_or_else(SMatrix::identity);
        (end, Self::full_transition(&e), mid)
    }

    /// Whether F moves so little from `x` to `end` that one exponential at mid-step is the
    /// product of the sub-steps' (F dt changes by at most `SETTLED_F_DT` in any entry). On its
    /// feet after a correction the feet's velocities die out within a few ms, and F's terms
    /// in them with it: one F at mid-step then misses Φ by a tenth in the yaw column.
    fn settled(&self, x: &State<f64>, end: &State<f64>, dt: f64) -> bool {
        let change = self.model_jacobian(end) - self.model_jacobian(x);
        change.amax() * dt <= SETTLED_F_DT
    }

    /// B = ∂f/∂u (N × 4) at `x` by dual numbers: a voltage moves the rotor speeds and, through
    /// the motor current's reaction torque (eq. 4.18, M_i = Ψ I_i), the yaw rate at once.
    fn input_jacobian(&self, x: &State<f64>) -> SMatrix<f64, N, 4> {
        type DualU = DualSVec64<4>;
        let model = self.model.cast::<DualU>();
        let state = State {
            p: x.p.map(DualU::from),
            v_b: x.v_b.map(DualU::from),
            q: Quaternion::from_vector(x.q.coords.map(DualU::from)),
            ba: x.ba.map(DualU::from),
            bw: x.bw.map(DualU::from),
            w: x.w.map(DualU::from),
            wm: x.wm.map(DualU::from),
            baro_offset_pa: DualU::from(x.baro_offset_pa),
            prop: x.prop.map(DualU::from),
        };
        let params = with_propulsion(&model.params, &state.prop);
        let (_, jac) = jacobian(
            |u: SVector<DualU, 4>| {
                let r = model.rates(&params, &state, &u);
                let mut out = SVector::<DualU, 10>::zeros();
                out.fixed_rows_mut::<3>(0).copy_from(&r.v_b);
                out.fixed_rows_mut::<3>(3).copy_from(&r.w);
                out.fixed_rows_mut::<4>(6).copy_from(&r.wm);
                out
            },
            &self.input,
        );
        let mut b = SMatrix::<f64, N, 4>::zeros();
        b.fixed_rows_mut::<3>(VB.start).copy_from(&jac.fixed_rows::<3>(0));
        b.fixed_rows_mut::<3>(W.start).copy_from(&jac.fixed_rows::<3>(3));
        b.fixed_rows_mut::<4>(WM.start).copy_from(&jac.fixed_rows::<4>(6));
        b
    }

    /// How long the filter has been predicting past its latest command, ns (0 before any).
    fn command_age_ns(&self, sh: &FsvdShell<N>) -> u64 {
        self.last_command_ns.map_or(0, |t| sh.t_ns.saturating_sub(t))
    }

    /// The estimate's status: the filter's own, made *degraded* or *invalid* by a lost input,
    /// *degraded* while it is coasting (`FusionLedger::coasting`).
    fn status(&self, sh: &FsvdShell<N>) -> u8 {
        match self.command_age_ns(sh) {
            _ if sh.status != STATUS_VALID => sh.status,
            age if age > COMMAND_LOST_NS => STATUS_INVALID,
            age if age > COMMAND_STALE_NS => STATUS_DEGRADED,
            _ => sh.ledger.status(STATUS_VALID),
        }
    }

    fn process_noise(&self, sh: &FsvdShell<N>, x: &State<f64>, dt: f64) -> SMatrix<f64, N, N> {
        let s = &sh.ctx.sensors.imu;
        let mut q = SMatrix::<f64, N, N>::zeros();
        // Voltage noise σ_U, held over the step as the truth holds it: B Σ_A Bᵀ dt² (eq. 3.6);
        // with the commands missing, the held voltages' own doubt.
        let sigma_u = if self.command_age_ns(sh) > COMMAND_STALE_NS {
            HELD_VOLTAGE_SIGMA_V.max(sh.ctx.actuator_noise_v)
        } else {
            sh.ctx.actuator_noise_v
        };
        if sigma_u > 0.0 {
            let b = self.input_jacobian(x) * dt;
            q += mul(&b, &b.transpose()) * sigma_u.powi(2);
        }
        for i in 0..3 {
            q[(P.start + i, P.start + i)] += FLOOR_P * dt;
            q[(VB.start + i, VB.start + i)] += FLOOR_VB * dt;
            q[(ATT.start + i, ATT.start + i)] += FLOOR_ATT * dt;
            q[(W.start + i, W.start + i)] += FLOOR_W * dt;
            q[(BA.start + i, BA.start + i)] += s.accel.drift_density.powi(2) * dt;
            q[(BW.start + i, BW.start + i)] += s.gyro.drift_density.powi(2) * dt;
        }
        for i in 0..4 {
            q[(WM.start + i, WM.start + i)] += FLOOR_WM * dt;
        }
        for i in 0..Self::PARAMETERS {
            q[(PROP.start + i, PROP.start + i)] += FLOOR_PROPULSION * dt;
        }
        let (rate_density, velocity_density) = if self.touching_down || self.lifting_off {
            (TRANSITION_RATE_DENSITY, TRANSITION_VELOCITY_DENSITY)
        } else if self.model.contact(x).1 {
            let doubt = self.contact_kink_doubt(sh, x);
            (CONTACT_RATE_DENSITY * doubt, CONTACT_VELOCITY_DENSITY * doubt)
        } else {
            (0.0, 0.0)
        };
        for i in 0..3 {
            q[(W.start + i, W.start + i)] += rate_density * dt;
            q[(VB.start + i, VB.start + i)] += velocity_density * dt;
        }
        // Gravity's second-order leak through a large attitude error, as in the INS: in body
        // axes the FSVD's v̇_b carries C_bn g_n, so the same term enters δv_b.
        if let Some(x) = sh.x {
            let q_nb = UnitQuaternion::from_quaternion(x.q);
            let nl = linearisation_noise(&sh.ekf.block3(ATT, ATT), &q_nb, sh.ctx.gravity) * dt;
            for i in 0..3 {
                q[(VB.start + i, VB.start + i)] += nl;
            }
        }
        q
    }

    /// How likely the contact's linearisation crosses one of its kinks: the largest, over the
    /// feet, of exp(−d²/2σ²), where d is the foot's distance from where its normal force
    /// starts or stops (its spring's compression plus damping over stiffness times its sink
    /// rate, or its height above the ground) and σ that distance's σ under P. Standing
    /// firmly the contact is linear and pins the rate exactly as the truth's does.
    fn contact_kink_doubt(&self, sh: &FsvdShell<N>, x: &State<f64>) -> f64 {
        let Some(g) = self.model.ground else { return 0.0 };
        let p = &with_propulsion(&self.model.params, &x.prop);
        let c_nb = dcm_nb(&x.q);
        let cov = sh.ekf.p();
        let mut doubt: f64 = 0.0;
        for i in 0..4 {
            let r = rotor_position(p.arm, i);
            let z = (x.p + c_nb * r).z;
            let v_foot_b = x.v_b + x.w.cross(&r);
            let z_dot = (c_nb * v_foot_b).z;
            let tau = if z > 0.0 { g.damping / g.stiffness } else { 0.0 };
            let d = z + tau * z_dot;
            let down = c_nb.row(2);
            let d_att = -(down * skew(&r)) - (down * skew(&v_foot_b)) * tau;
            let d_w = -(down * skew(&r)) * tau;
            // d's gradient has ten nonzero entries: its variance over them only.
            let mut grad = [(P.start + 2, 1.0); 10];
            for k in 0..3 {
                grad[1 + k] = (ATT.start + k, d_att[k]);
                grad[4 + k] = (VB.start + k, tau * down[k]);
                grad[7 + k] = (W.start + k, d_w[k]);
            }
            let var: f64 = grad
                .iter()
                .map(|&(i, gi)| gi * grad.iter().map(|&(j, gj)| cov[(i, j)] * gj).sum::<f64>())
                .sum();
            if var > 0.0 {
                doubt = doubt.max((-0.5 * d * d / var).exp());
            }
        }
        doubt
    }

    /// The accelerometer's H: the model's specific force over the model's columns, plus the
    /// bias it adds.
    fn accelerometer_h(&self, x: &State<f64>) -> SMatrix<f64, 3, N> {
        let d = self.model_partials(x);
        let mut h = SMatrix::<f64, 3, N>::zeros();
        for c in 0..M {
            h.set_column(model_index(c), &d.fixed_view::<3, 1>(JAC_ROW_F, c));
        }
        h.fixed_view_mut::<3, 3>(0, BA.start).copy_from(&Matrix3::identity());
        h
    }

    fn fuse_imu(&mut self, sh: &mut FsvdShell<N>, imu: &Imu, out: &mut Vec<Innovation>) -> Outcome {
        let Some(x) = sh.x else {
            return Outcome::default();
        };
        let (gyro_var, accel_var) = (
            sh.ctx.sensors.imu.gyro.noise.powi(2),
            sh.ctx.sensors.imu.accel.noise.powi(2),
        );
        let source = SensorRank::Imu as u32;
        // Gyroscope: ω_b + b_ω.
        let predicted = x.w + x.bw;
        let m = Measurement::new(
            source,
            imu.seq,
            sh.t_ns,
            &imu.gyro_b_radps,
            predicted.as_slice(),
            gyro_var,
        )
        .observes(W)
        .observes(BW);
        let mut outcome = sh.apply(m, out);
        let refused = out.last().is_some_and(|i| i.verdict == VERDICT_REJECTED_GATE);
        self.contact_evidence(sh, refused);
        // Accelerometer: the model's specific force + b_a.
        let Some(x) = sh.x else { return outcome };
        let predicted = self.model.specific_force(&x, &self.input);
        let mut m = Measurement::new(
            source,
            imu.seq,
            sh.t_ns,
            &imu.accel_b_mps2,
            predicted.as_slice(),
            accel_var,
        );
        m.h = self.accelerometer_h(&x);
        outcome |= sh.apply(m, out);
        outcome
    }

    fn fuse_motor_speed(&mut self, sh: &mut FsvdShell<N>, ms: &MotorSpeed, out: &mut Vec<Innovation>) -> Outcome {
        let r = sh.ctx.sensors.motor_speed.noise_radps.powi(2);
        let mut outcome = Outcome::default();
        for i in 0..4 {
            let Some(x) = sh.x else { return outcome };
            let mut m = Measurement::new(
                SensorRank::MotorSpeed as u32,
                ms.seq,
                sh.t_ns,
                &[ms.omega_radps[i]],
                &[x.wm[i]],
                r,
            );
            m.h[(0, WM.start + i)] = 1.0;
            outcome |= sh.apply(m, out);
        }
        outcome
    }
}

crate::nav_state!(State<f64>, body);

impl<const N: usize, const M: usize> Design<N> for VehicleModel<N, M> {
    type State = State<f64>;

    fn predict(&mut self, sh: &mut FsvdShell<N>, t_ns: u64) {
        let dt = (t_ns - sh.t_ns) as f64 * 1e-9;
        if let Some(x) = sh.x {
            let (next, phi, mid) = self.propagation(&x, dt);
            let q = self.process_noise(sh, &mid, dt);
            sh.x = Some(next);
            sh.ekf.propagate(&phi, &q);
            self.update_touching_down(sh);
            self.restore_ground(sh);
            if !self.touching(sh) {
                self.airborne_since_ns.get_or_insert(t_ns);
            }
        }
        if self.landed {
            self.airborne_since_ns = None;
        }
        if Self::ESTIMATES_PROPULSION {
            // Let go of the ground on evidence, the thrust model is short: the accelerometer
            // may say by how much.
            let considering = !self.ground_released()
                && !self.landed
                && self.airborne_since_ns.is_none_or(|t0| t_ns < t0 + LIFT_OFF_NS);
            sh.ekf.consider = considering.then_some(Self::PARAMETER_BLOCK);
        }
    }

    fn fuse(&mut self, sh: &mut FsvdShell<N>, sample: &AnyMessage, out: &mut Vec<Innovation>) -> Outcome {
        match sample {
            AnyMessage::MotorCommand(c) => {
                if c.voltage_v.iter().all(|u| u.is_finite()) {
                    self.last_command_ns = Some(c.t_valid_ns);
                    self.input = Vector4::from(c.voltage_v).map(|u| u.clamp(0.0, self.battery_v));
                } else {
                    sh.refuse_not_finite(SensorRank::MotorCommand, c.t_valid_ns, c.seq, out);
                }
                self.landed = c.landed != 0;
                Outcome::default()
            }
            AnyMessage::Imu(imu) => {
                if !imu.accel_b_mps2.iter().chain(&imu.gyro_b_radps).all(|v| v.is_finite()) {
                    sh.refuse_not_finite(SensorRank::Imu, imu.t_valid_ns, imu.seq, out);
                    return Outcome::default();
                }
                if self.first_imu.is_none() {
                    self.first_imu = Some(*imu);
                }
                self.fuse_imu(sh, imu, out)
            }
            AnyMessage::MotorSpeed(ms) => {
                if self.first_motor_speed.is_none() && ms.omega_radps.iter().all(|w| w.is_finite()) {
                    self.first_motor_speed = Some(*ms);
                }
                self.fuse_motor_speed(sh, ms, out)
            }
            AnyMessage::Gps(gps) if sh.x.is_none() => {
                self.initialise(sh, gps);
                Outcome::default()
            }
            AnyMessage::Gps(gps) => fuse_gnss(sh, gps, out),
            AnyMessage::Baro(baro) => self.baro.fuse(sh, baro, out),
            AnyMessage::Mag(mag) => self.mag.fuse(sh, mag, out),
            _ => Outcome::default(),
        }
    }

    fn estimate(&self, sh: &FsvdShell<N>) -> Estimate {
        let mut e = sh.estimate(&sh.ekf, self.status(sh));
        e.landed = self.touching(sh) as u8;
        let Some(x) = sh.x else { return e };
        let v_n = x.v_n();
        e.v_n_mps = v_n.into();
        e.v_b_mps = x.v_b.into();
        e.omega_b_radps = x.w.into();
        e.motor_omega_radps = x.wm.into();
        // v_n = C_nb v_b: its covariance through the full Jacobian, attitude included.
        let cov_vn = sh.ekf.covariance_of(&x.v_n_jacobian());
        e.cov_v_n = [
            cov_vn[(0, 0)],
            cov_vn[(0, 1)],
            cov_vn[(0, 2)],
            cov_vn[(1, 1)],
            cov_vn[(1, 2)],
            cov_vn[(2, 2)],
        ];
        e.var_v_b = sh.ekf.diagonal(VB);
        e.var_omega_b = sh.ekf.diagonal(W);
        e.var_motor_omega = sh.ekf.diagonal(WM);
        let published = [
            (param::THRUST_COEFF_CT0, self.model.params.ct0),
            (param::TORQUE_COEFF_KT, self.model.params.torque_per_thrust),
            (param::MASS, self.model.params.mass),
        ];
        for (i, (id, nominal)) in published.into_iter().enumerate().take(Self::PARAMETERS) {
            e.param_id[1 + i] = id;
            let value = nominal * x.prop[i].exp();
            e.param_value[1 + i] = value;
            e.param_var[1 + i] = value.powi(2) * sh.ekf.var(PROP.start + i);
        }
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RunConfig;
    use crate::filters::filter_context;
    use crate::filters::state::ErrorState;
    use crate::filters::AidingSet;

    fn filter<const N: usize, const M: usize>() -> VehicleModel<N, M> {
        let cfg = RunConfig::builtin("reference-flight-v1").expect("scenario");
        let mut f = VehicleModel::<N, M>::new(&filter_context(&cfg, AidingSet::Thesis));
        f.input = Vector4::new(7.3, 7.0, 6.9, 7.2);
        f
    }

    /// A state just above the ground, one standing tilted and sliding on its feet, and one in
    /// manoeuvre; `fsvd-pe`'s with its propulsion errors off zero.
    fn states<const N: usize>() -> Vec<State<f64>> {
        let q = |r, p, y| *UnitQuaternion::from_euler_angles(r, p, y).quaternion();
        vec![
            State {
                p: Vector3::new(0.0, 0.0, -0.01),
                v_b: Vector3::zeros(),
                q: Quaternion::identity(),
                ba: Vector3::zeros(),
                bw: Vector3::zeros(),
                w: Vector3::zeros(),
                wm: Vector4::repeat(487.0),
                baro_offset_pa: 0.0,
                prop: Vector3::zeros(),
            },
            State {
                p: Vector3::new(1.0, 2.0, 0.002),
                v_b: Vector3::new(0.01, -0.02, 0.003),
                q: q(0.004, -0.003, 0.7),
                ba: Vector3::new(0.3, -0.2, 0.1),
                bw: Vector3::zeros(),
                w: Vector3::new(0.01, 0.02, -0.01),
                wm: Vector4::repeat(350.0),
                baro_offset_pa: 0.0,
                prop: Vector3::zeros(),
            },
            State {
                p: Vector3::new(10.0, -4.0, -30.0),
                v_b: Vector3::new(2.5, -1.2, 0.4),
                q: q(0.2, -0.15, 1.3),
                ba: Vector3::new(0.3, -0.2, 0.1),
                bw: Vector3::new(0.01, -0.02, 0.005),
                w: Vector3::new(0.3, -0.5, 0.2),
                wm: Vector4::new(470.0, 500.0, 490.0, 480.0),
                baro_offset_pa: -120.0,
                prop: Vector3::from_fn(|i, _| if i < N - PLAIN_N { [0.04, -0.03, 0.02][i] } else { 0.0 }),
            },
        ]
    }

    /// Φ against central finite differences of the integrated model, at zero attitude error.
    #[test]
    fn transition_matches_finite_differences_of_the_model() {
        transition_matches_finite_differences::<PLAIN_N, PLAIN_M>();
        transition_matches_finite_differences::<PE_N, PE_M>();
        transition_matches_finite_differences::<PE_MASS_N, PE_MASS_M>();
    }

    fn transition_matches_finite_differences<const N: usize, const M: usize>() {
        let f = filter::<N, M>();
        let dt = 0.01;
        for x in states::<N>() {
            // On its feet the state moves fastest within a step, and its sub-step product
            // is least exact.
            let tolerance = if f.model.contact(&x).1 { 1e-2 } else { 1e-3 };
            let (base, phi, _) = f.propagation(&x, dt);
            let eps = 1e-6;
            for j in 0..N {
                let mut d = SVector::<f64, N>::zeros();
                d[j] = eps;
                let plus = integrate(&f.model, &x.boxplus(&d), &f.input, dt).boxminus::<N>(&base);
                let minus = integrate(&f.model, &x.boxplus(&-d), &f.input, dt).boxminus::<N>(&base);
                let column = (plus - minus) / (2.0 * eps);
                let scale = phi.column(j).norm().max(1.0);
                let err = (column - phi.column(j)).norm();
                // Φ at mid-step: what remains is the state moving within the step, ≤ 3e-4 in
                // flight; a dropped term or a sign error is ≥ 1e-2 of the column.
                assert!(
                    err < tolerance * scale,
                    "column {j} off by {err:e}: fd {column:?} phi {:?}",
                    phi.column(j).as_slice()
                );
            }
        }
    }

    /// The accelerometer's H against central finite differences of its model.
    #[test]
    fn accelerometer_jacobian_matches_finite_differences() {
        accelerometer_jacobian_matches::<PLAIN_N, PLAIN_M>();
        accelerometer_jacobian_matches::<PE_N, PE_M>();
        accelerometer_jacobian_matches::<PE_MASS_N, PE_MASS_M>();
    }

    fn accelerometer_jacobian_matches<const N: usize, const M: usize>() {
        let f = filter::<N, M>();
        for x in states::<N>() {
            let h = f.accelerometer_h(&x);
            let eps = 1e-6;
            for j in 0..N {
                let mut d = SVector::<f64, N>::zeros();
                d[j] = eps;
                let fd = (f.model.specific_force(&x.boxplus(&d), &f.input)
                    - f.model.specific_force(&x.boxplus(&-d), &f.input))
                    / (2.0 * eps);
                assert!(
                    (fd - h.column(j)).norm() < 1e-6 * (1.0 + fd.norm()),
                    "column {j}: {fd} vs {}",
                    h.column(j)
                );
            }
        }
    }

    #[test]
    fn the_model_stands_on_its_feet_at_idle_and_hovers_at_hover_voltage() {
        let f = filter::<PLAIN_N, PLAIN_M>();
        let x = states::<PLAIN_N>()[0];
        let p = &f.model.params;
        let idle_u = Vector4::repeat(3.0);
        let idle = p.steady_state_speed(3.0, 0.0);
        let ground = f.model.ground.expect("the vehicle file has a ground");
        let sink = ground.rest_sink(p.mass * f.model.gravity - static_thrust(p, &Vector4::repeat(idle)));
        let standing = State {
            p: Vector3::new(0.0, 0.0, sink),
            wm: Vector4::repeat(idle),
            ..x
        };
        let rest = integrate(&f.model, &standing, &idle_u, 2.0);
        assert!((rest.p - standing.p).norm() < 1e-6, "moved on the ground: {}", rest.p);
        assert!(rest.v_b.norm() < 1e-6 && rest.w.norm() < 1e-6);
        // At rest the accelerometer sees the feet carry what the rotors leave of the weight.
        let f_b = f.model.specific_force(&rest, &idle_u);
        assert!((f_b.z + f.model.gravity).abs() < 1e-3, "{f_b}");
        let (hover_speed, hover_u) = p.hover(f.model.gravity);
        let hover = integrate(
            &f.model,
            &State {
                p: Vector3::new(0.0, 0.0, -10.0),
                wm: Vector4::repeat(hover_speed),
                ..x
            },
            &Vector4::repeat(hover_u),
            1.0,
        );
        assert!(hover.v_b.norm() < 1e-6, "hover drifted: {}", hover.v_b);
    }
}
