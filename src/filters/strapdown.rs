//! The strapdown prediction of a filter driven by its IMU (the INS/GPS, ch. 2.1; the
//! strapdown side of the model-aided designs), on any state whose first field is a
//! `NavCore`: mechanisation with the IMU as input, the error-state transition, and the
//! process noise as densities, discretised with each step's dt, so a different IMU rate needs
//! no retuning — white accelerometer/gyro noise of σ per sample at the IMU period T is a
//! density σ²T; bias random walks take the drift's density σ_w².
//!
//! Between IMU samples the inputs are integrated with the trapezoidal rule: the filter
//! predicts with the last sample held, and when the next sample arrives with nothing fused in
//! between it re-integrates that stretch from its snapshot with the mean of both samples. A
//! held sample acts as a half-period lag of the specific force (measured: 10 cm and 6 cm/s in
//! the noise-free case, against < 1 cm with the trapezoid).
//!
//! An IMU faster than the 100 Hz grid gives several samples per tick interval (t_{k−1}, t_k]:
//! their trapezoids are summed as delta angle and delta velocity with the coning and sculling
//! terms (`Increments`), and the interval is mechanised and its covariance propagated once, when
//! the first sample at or after the tick boundary closes it. With one sample per interval this
//! is the trapezoid itself, bit for bit. The held prediction's covariance is only computed
//! when something reads it before the interval closes: otherwise the re-integration would
//! throw it away. The noise densities take each sample's own interval as its period, so a log
//! at any rate, or with irregular intervals, needs no configured rate.

use super::aiding::{
    gps_position_n, initial_attitude_with_covariance, initial_baro_offset, linearisation_noise,
    shared_initial_covariance, skew, SharedBlocks,
};
use super::aids::{BaroAid, MagAid};
use super::ekf::{Block, Ekf};
use super::shell::{NavCore, NavState, Outcome, Shell, ATT, BA, BW, P, V};
use super::FilterContext;
use crate::messages::TICK_NS;
use crate::messages::{Baro, Gps, Imu, Mag};
use crate::models::rotation::exp_map;
use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};
use std::borrow::Cow;

/// A state the strapdown prediction moves: its `NavCore`, the rest held.
pub trait Inertial: NavState + Copy {
    fn nav(&self) -> &NavCore;
    fn with_nav(&self, nav: NavCore) -> Self;
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// The navigation core after `dt` with the IMU sample held: v̇_n = C_nb (f̃ − b_a) + g_n,
/// q̇ = ½ q ⊗ [0, ω̃ − b_ω], ṗ_n = v_n. The specific force is rotated with the mid-step
/// attitude, which makes the step second order and exactly the map `transition` linearises.
pub fn mechanise(x: &NavCore, imu: &Imu, gravity: f64, dt: f64) -> NavCore {
    mechanise_mid(x, imu, gravity, dt).0
}

/// `mechanise` and its mid-step attitude, which `transition` in flight takes as C_nb.
fn mechanise_mid(x: &NavCore, imu: &Imu, gravity: f64, dt: f64) -> (NavCore, UnitQuaternion<f64>) {
    let f = v3(imu.accel_b_mps2) - x.ba;
    let w = v3(imu.gyro_b_radps) - x.bw;
    let q_mid = UnitQuaternion::from_quaternion(x.q.quaternion() * exp_map(&(w * (0.5 * dt))));
    let a_n = q_mid * f + Vector3::new(0.0, 0.0, gravity);
    let nav = NavCore {
        p: x.p + x.v * dt + a_n * (0.5 * dt * dt),
        v: x.v + a_n * dt,
        q: UnitQuaternion::from_quaternion(x.q.quaternion() * exp_map(&(w * dt))),
        ..*x
    };
    (nav, q_mid)
}

/// Error-state transition Φ = exp(F dt) to second order, with
/// δṗ = δv, δv̇ = −C_nb [f]× δθ − C_nb δb_a, δθ̇ = −[ω]× δθ − δb_ω, ḃ = 0.
/// C_nb is taken at mid-step, as the mechanisation takes it: a C_nb frozen at the start
/// misses the ½ C [ω]×[f]× dt² of the attitude turning during the step.
///
/// `rest` (landed): the Jacobian is taken at rest — f = −C_bn(q₀) g_n and ω = 0 at the
/// attitude the filter initialised with (first-estimate Jacobians), not at the noisy samples
/// and the moving estimate. At rest tilt and horizontal accelerometer bias are observable
/// only together, along δb_a = −[f]× δθ; a Jacobian that moves with noise turns that
/// direction a little every step, and the zero-velocity aid, which pins the combination very
/// precisely, then "observes" each half — measured: the σ of tilt shrinking from 2.1° to 1.0°
/// over 25 s on the ground while its error stayed at 3.7°.
pub fn transition<const N: usize>(
    x: &NavCore,
    imu: &Imu,
    gravity: f64,
    rest: Option<&UnitQuaternion<f64>>,
    dt: f64,
) -> SMatrix<f64, N, N> {
    let (f, w) = match rest {
        Some(q0) => (q0.inverse() * Vector3::new(0.0, 0.0, -gravity), Vector3::zeros()),
        None => (v3(imu.accel_b_mps2) - x.ba, v3(imu.gyro_b_radps) - x.bw),
    };
    let q_mid = UnitQuaternion::from_quaternion(x.q.quaternion() * exp_map(&(w * (0.5 * dt))));
    transition_at(&f, &w, &q_mid, dt)
}

/// `transition` at specific force `f`, rate `w` and mid-step attitude `q_mid`.
fn transition_at<const N: usize>(
    f: &Vector3<f64>,
    w: &Vector3<f64>,
    q_mid: &UnitQuaternion<f64>,
    dt: f64,
) -> SMatrix<f64, N, N> {
    let c_nb = q_mid.to_rotation_matrix().into_inner();
    // F's blocks and F²'s (products of the nonzero blocks only), for I + F dt + F² dt²/2.
    let (i3, cf, wx) = (Matrix3::identity(), c_nb * skew(f), skew(w));
    let f1 = [
        (P, V, i3),
        (V, ATT, -cf),
        (V, BA, -c_nb),
        (ATT, ATT, -wx),
        (ATT, BW, -i3),
    ];
    let f2 = [
        (P, ATT, -cf),
        (P, BA, -c_nb),
        (V, ATT, cf * wx),
        (V, BW, cf),
        (ATT, ATT, wx * wx),
        (ATT, BW, wx),
    ];
    let mut phi = SMatrix::<f64, N, N>::identity();
    for (blocks, scale) in [(&f1[..], dt), (&f2[..], 0.5 * dt * dt)] {
        for (row, col, m) in blocks {
            let mut view = phi.fixed_view_mut::<3, 3>(row.start, col.start);
            view += m * scale;
        }
    }
    phi
}

/// The columns `transition` can make nonzero, row by row (`Ekf::propagate_structured`): the
/// diagonal, δp on δv's own axis, on δθ and on δb_a; δv on δθ, δb_a and δb_ω; δθ on δθ and
/// δb_ω. Known from F's blocks, so that Φ's entries need not be searched for them.
pub fn transition_rows<const N: usize>() -> [u64; N] {
    let bits = |b: Block| ((1u64 << b.dim) - 1) << b.start;
    let mut rows: [u64; N] = std::array::from_fn(|i| 1 << i);
    for i in 0..3 {
        rows[P.start + i] |= 1 << (V.start + i) | bits(ATT) | bits(BA);
        rows[V.start + i] |= bits(ATT) | bits(BA) | bits(BW);
        rows[ATT.start + i] |= bits(ATT) | bits(BW);
    }
    rows
}

/// Where a standing strapdown filter starts: its navigation core, the barometer's offset,
/// and P0 of both.
pub struct StandingStart<const N: usize> {
    pub nav: NavCore,
    pub baro_offset_pa: f64,
    pub p0: SMatrix<f64, N, N>,
}

/// The start at fix `gps` (docs/design.md, "Filters"): position from the fix and the known
/// start height, the barometer's offset (block `baro`) from its first sample there, attitude
/// from levelling and magnetometer heading, velocity zero while landed, biases zero with P0
/// from the sensors' initial-bias σ — the levelling error is that bias seen through g, so tilt
/// and horizontal accelerometer bias start correlated. `None` for a fix without a position.
pub fn standing_start<const N: usize>(
    ctx: &FilterContext,
    gps: &Gps,
    imu: &Imu,
    mag: &Mag,
    baro: &Baro,
    baro_block: Block,
) -> Option<StandingStart<N>> {
    let s = &ctx.sensors;
    let (p_gps, sigma) = gps_position_n(&ctx.frame, gps, s);
    if !p_gps.iter().all(|c| c.is_finite()) {
        return None;
    }
    let (baro_offset_pa, baro_offset_var) = initial_baro_offset(baro, ctx.frame.origin.height_m, s);
    let init = initial_attitude_with_covariance(&v3(imu.accel_b_mps2), &v3(mag.field_b), s);
    let mut p0 = SMatrix::<f64, N, N>::zeros();
    let blocks = SharedBlocks {
        position: P,
        velocity: V,
        attitude: ATT,
        accel_bias: BA,
        gyro_bias: BW,
    };
    shared_initial_covariance(&mut p0, &blocks, &sigma, &init, s);
    p0[(baro_block.start, baro_block.start)] = baro_offset_var;
    let nav = NavCore {
        p: Vector3::new(p_gps.x, p_gps.y, 0.0),
        v: Vector3::zeros(),
        q: init.q_nb,
        ba: Vector3::zeros(),
        bw: Vector3::zeros(),
    };
    Some(StandingStart {
        nav,
        baro_offset_pa,
        p0,
    })
}

/// The end of the tick interval (t_{k−1}, t_k] that follows `t_ns`: the first sample at or
/// after it closes an interval that holds a sample at `t_ns`.
fn interval_end(t_ns: u64) -> u64 {
    (t_ns / TICK_NS + 1) * TICK_NS
}

/// The IMU's stretches of one interval, summed as increments (Savage's form, bias-corrected at
/// the interval's start): Δθ = Σ δθ_i + ½ Σ α_{i−1} × δθ_i (coning) and
/// Δv = Σ δv_i + ½ Σ (α_{i−1} × δv_i + ν_{i−1} × δθ_i) (sculling), α and ν the sums before
/// stretch i. `input` turns them into the one sample that the mechanisation, whose mid-step
/// attitude gives the rotation term ½ Δθ × Δv, integrates to the same increments.
#[derive(Clone, Copy)]
struct Increments {
    /// The input of a single stretch, used as it is: one sample per interval is today's
    /// arithmetic exactly.
    first: Imu,
    stretches: u32,
    dt: f64,
    /// The noise period of the stretches, weighted by their length (`Strapdown::propagate`).
    noise_period_s: f64,
    alpha: Vector3<f64>,
    nu: Vector3<f64>,
    coning: Vector3<f64>,
    sculling: Vector3<f64>,
}

impl Increments {
    fn new(input: Imu, dt: f64, noise_period_s: f64, nav: &NavCore) -> Self {
        Self {
            first: input,
            stretches: 1,
            dt,
            noise_period_s,
            alpha: (v3(input.gyro_b_radps) - nav.bw) * dt,
            nu: (v3(input.accel_b_mps2) - nav.ba) * dt,
            coning: Vector3::zeros(),
            sculling: Vector3::zeros(),
        }
    }

    /// The increments with one more stretch of `dt` under `input`.
    fn then(&self, input: &Imu, dt: f64, noise_period_s: f64, nav: &NavCore) -> Self {
        let dtheta = (v3(input.gyro_b_radps) - nav.bw) * dt;
        let dv = (v3(input.accel_b_mps2) - nav.ba) * dt;
        let total = self.dt + dt;
        Self {
            stretches: self.stretches + 1,
            dt: total,
            noise_period_s: (self.noise_period_s * self.dt + noise_period_s * dt) / total,
            coning: self.coning + self.alpha.cross(&dtheta) * 0.5,
            sculling: self.sculling + (self.alpha.cross(&dv) + self.nu.cross(&dtheta)) * 0.5,
            alpha: self.alpha + dtheta,
            nu: self.nu + dv,
            ..*self
        }
    }

    /// The sample held over the whole interval that gives these increments.
    fn input(&self, nav: &NavCore) -> Imu {
        if self.stretches == 1 {
            return self.first;
        }
        Imu {
            gyro_b_radps: ((self.alpha + self.coning) / self.dt + nav.bw).into(),
            accel_b_mps2: ((self.nu + self.sculling) / self.dt + nav.ba).into(),
            ..self.first
        }
    }
}

/// The state where the interval being integrated starts, while only prediction has happened
/// since: the start of the re-integration.
#[derive(Clone)]
struct Snapshot<S, const N: usize> {
    x: S,
    /// The covariance there; `None` while the filter's own still is it (the interval's
    /// covariance not yet computed).
    p: Option<SMatrix<f64, N, N>>,
    t_ns: u64,
    /// The stretches between the samples taken since `t_ns` (none: only the held sample's).
    taken: Option<Increments>,
    /// The last sample taken: where the held sample's stretch begins.
    last_ns: u64,
}

/// The strapdown prediction of a state S of N error rows.
#[derive(Clone)]
pub struct Strapdown<S, const N: usize> {
    /// The last finite IMU sample, held as the mechanisation's input.
    imu: Option<Imu>,
    snapshot: Option<Snapshot<S, N>>,
    /// The held sample's own interval, from the sample before it: its noise period (the
    /// configured rate's only until a second sample gives one).
    imu_interval_ns: u64,
    /// Standing still (the controller's *landed*): the Jacobian is taken at rest.
    landed: bool,
    /// The attitude the filter started with: the linearisation point while landed.
    rest_attitude: Option<UnitQuaternion<f64>>,
    /// The nominal state is the snapshot's, its held prediction to the filter's time put off
    /// (`predict_deferred`) until something reads it (`settle`, `nominal`).
    behind: bool,
}

impl<S: Inertial, const N: usize> Strapdown<S, N> {
    /// `landed`: whether the vehicle starts standing (a quadrotor) or moving (a car).
    pub fn new(ctx: &FilterContext, landed: bool) -> Self {
        Self {
            imu: None,
            snapshot: None,
            imu_interval_ns: crate::sensors::period_ns(ctx.sensors.imu.rate_hz),
            landed,
            rest_attitude: None,
            behind: false,
        }
    }

    /// The IMU sample held as the input.
    /// Why the filter has not started: a car's from its aids (`CarAiding::waiting`); a
    /// standing start's from whether an IMU, a magnetometer and a barometer sample have been
    /// seen, since it needs all three and then a fix.
    pub fn waiting(&self, car: Option<&super::ground::CarAiding>, mag: &MagAid, baro: &BaroAid) -> String {
        if let Some(car) = car {
            return car.waiting();
        }
        let seen = [self.imu().is_some(), mag.first().is_some(), baro.first().is_some()];
        let missing: Vec<&str> = seen
            .into_iter()
            .zip(["an IMU", "a magnetometer", "a barometer"])
            .filter_map(|(seen, what)| (!seen).then_some(what))
            .collect();
        if missing.is_empty() {
            "no GNSS fix with a position yet".to_string()
        } else {
            format!("a standing start needs a sample of {}", missing.join(", "))
        }
    }

    pub fn imu(&self) -> Option<&Imu> {
        self.imu.as_ref()
    }

    pub fn landed(&self) -> bool {
        self.landed
    }

    /// The attitude a standing start levelled to: the Jacobian's point while landed.
    pub fn started_at_rest(&mut self, q0: UnitQuaternion<f64>) {
        self.rest_attitude = Some(q0);
    }

    /// The controller's *landed* flag: the held prediction's Jacobian is computed with the
    /// flag it was predicted under.
    pub fn set_landed(&mut self, sh: &mut Shell<S, N>, landed: bool) {
        if landed != self.landed {
            self.settle(sh);
        }
        self.landed = landed;
    }

    /// Predicts from `sh.t_ns` to `t_ns` with the held sample.
    pub fn predict(&mut self, sh: &mut Shell<S, N>, t_ns: u64) {
        self.predict_held(sh, t_ns, false);
    }

    /// As `predict`, but a prediction inside the interval leaves the nominal state where the
    /// interval started until something reads it: the sample that closes the interval
    /// re-integrates it from there, so a held prediction nothing read is never made. For a
    /// design whose every reader of the state goes through `settle` (which catches up) or
    /// `nominal`.
    pub fn predict_deferred(&mut self, sh: &mut Shell<S, N>, t_ns: u64) {
        self.predict_held(sh, t_ns, true);
    }

    fn predict_held(&mut self, sh: &mut Shell<S, N>, t_ns: u64, defer: bool) {
        let (Some(imu), Some(x)) = (self.imu, sh.x.as_ref()) else {
            return;
        };
        if self.snapshot.is_none() && imu.t_valid_ns == sh.t_ns {
            // Leaving the sample's time with everything valid there fused: the nominal state
            // moves on, its covariance waits (`settle`).
            self.snapshot = Some(Snapshot {
                x: *x,
                p: None,
                t_ns: sh.t_ns,
                taken: None,
                last_ns: sh.t_ns,
            });
        }
        match self.snapshot.as_ref() {
            Some(s) if s.p.is_none() && s.last_ns == imu.t_valid_ns && t_ns <= interval_end(s.t_ns) => {
                if defer {
                    self.behind = true;
                } else {
                    sh.x = Some(self.held(s, &imu, &sh.ctx, t_ns));
                }
            }
            _ => {
                self.settle(sh);
                let dt = (t_ns - sh.t_ns) as f64 * 1e-9;
                self.mechanise(sh, imu, dt, self.noise_period_s());
            }
        }
    }

    /// The held prediction from the snapshot's state to `t_ns`.
    fn held(&self, s: &Snapshot<S, N>, imu: &Imu, ctx: &FilterContext, t_ns: u64) -> S {
        let (input, dt, _) = self.span(s, imu, t_ns);
        s.x.with_nav(mechanise(s.x.nav(), &input, ctx.gravity, dt))
    }

    /// The nominal state at `sh.t_ns`: the held prediction where it was put off, else the
    /// filter's own.
    pub fn nominal(&self, sh: &Shell<S, N>) -> Option<S> {
        match (self.behind, self.snapshot.as_ref(), self.imu, sh.x) {
            (true, Some(s), Some(imu), Some(_)) => Some(self.held(s, &imu, &sh.ctx, sh.t_ns)),
            (_, _, _, x) => x,
        }
    }

    /// Makes the held prediction that `predict_deferred` put off.
    fn catch_up(&mut self, sh: &mut Shell<S, N>) {
        if self.behind {
            sh.x = self.nominal(sh);
            self.behind = false;
        }
    }

    /// A finite IMU sample at `sh.t_ns`: the stretch before it re-integrated with the mean of
    /// both samples, then held. True when it closes its interval (the first sample at or after
    /// the tick boundary that follows the last one): the interval is then mechanised and its
    /// covariance propagated, and what is due once per interval follows it.
    pub fn take(&mut self, sh: &mut Shell<S, N>, imu: &Imu) -> bool {
        let closes = self
            .imu
            .is_none_or(|prev| imu.t_valid_ns >= interval_end(prev.t_valid_ns));
        self.reintegrate(sh, imu, closes);
        if let Some(prev) = self.imu.filter(|p| p.t_valid_ns < imu.t_valid_ns) {
            self.imu_interval_ns = imu.t_valid_ns - prev.t_valid_ns;
        }
        self.imu = Some(*imu);
        closes
    }

    /// The held sample's rate, Hz: the reciprocal of its own interval.
    pub fn imu_rate_hz(&self) -> f64 {
        1e9 / self.imu_interval_ns as f64
    }

    /// The held sample's noise period, s.
    fn noise_period_s(&self) -> f64 {
        self.imu_interval_ns as f64 / 1e9
    }

    /// The input, length and noise period of the snapshot's interval up to `t_ns`: the
    /// stretches taken, and the held sample's from the last of them.
    fn span(&self, s: &Snapshot<S, N>, held: &Imu, t_ns: u64) -> (Imu, f64, f64) {
        let dt = (t_ns - s.t_ns) as f64 * 1e-9;
        let nav = s.x.nav();
        let increments = match (s.taken, t_ns > s.last_ns) {
            (Some(taken), false) => taken,
            (Some(taken), true) => taken.then(held, (t_ns - s.last_ns) as f64 * 1e-9, self.noise_period_s(), nav),
            (None, _) => return (*held, dt, self.noise_period_s()),
        };
        (increments.input(nav), dt, increments.noise_period_s)
    }

    /// After the fusions of a sample: one inside the interval ends the chance to
    /// re-integrate it.
    pub fn fused(&mut self, sh: &Shell<S, N>, outcome: Outcome) {
        if outcome.fused {
            self.interrupted(sh);
        }
    }

    /// Something other than the strapdown moved the state inside the interval since the last
    /// IMU sample (a fusion, or another block's prediction): the interval can no longer be
    /// re-integrated.
    pub fn interrupted(&mut self, sh: &Shell<S, N>) {
        if self.snapshot.as_ref().is_some_and(|s| s.t_ns < sh.t_ns) {
            self.snapshot = None;
        }
    }

    /// The state diverged: nothing to re-integrate.
    pub fn reset(&mut self) {
        self.snapshot = None;
        self.behind = false;
    }

    /// The covariance at `sh.t_ns`: a copy brought up to date where it was put off, else
    /// the filter's own.
    pub fn covariance<'a>(&self, sh: &'a Shell<S, N>) -> Cow<'a, Ekf<N>> {
        self.covariance_at(sh, self.nominal(sh).as_ref())
    }

    /// The nominal state and the covariance at `sh.t_ns` (`nominal`, `covariance`).
    pub fn current<'a>(&self, sh: &'a Shell<S, N>) -> (Option<S>, Cow<'a, Ekf<N>>) {
        let x = self.nominal(sh);
        let ekf = self.covariance_at(sh, x.as_ref());
        (x, ekf)
    }

    /// `covariance` given the nominal state at `sh.t_ns`.
    fn covariance_at<'a>(&self, sh: &'a Shell<S, N>, x: Option<&S>) -> Cow<'a, Ekf<N>> {
        if let (Some(s), Some(imu), Some(x)) = (self.snapshot.as_ref(), self.imu, x) {
            if s.p.is_none() && s.t_ns < sh.t_ns {
                let mut ekf = sh.ekf.clone();
                let (input, dt, noise_period_s) = self.span(s, &imu, sh.t_ns);
                self.propagate(&sh.ctx, &mut ekf, &s.x, x, &input, None, dt, noise_period_s);
                return Cow::Owned(ekf);
            }
        }
        Cow::Borrowed(&sh.ekf)
    }

    /// The body rate the held sample gives at state `x`.
    pub fn rate(&self, x: &S) -> [f64; 3] {
        self.imu
            .map(|i| (v3(i.gyro_b_radps) - x.nav().bw).into())
            .unwrap_or([f64::NAN; 3])
    }

    /// Mechanisation over `dt` with an IMU sample held, and covariance propagation.
    fn mechanise(&self, sh: &mut Shell<S, N>, imu: Imu, dt: f64, noise_period_s: f64) {
        let Some(x) = sh.x.as_ref() else {
            return;
        };
        let (nav, q_mid) = mechanise_mid(x.nav(), &imu, sh.ctx.gravity, dt);
        let after = x.with_nav(nav);
        self.propagate(&sh.ctx, &mut sh.ekf, x, &after, &imu, Some(&q_mid), dt, noise_period_s);
        sh.x = Some(after);
    }

    /// P over `dt` from the nominal state `before` to `after` with an IMU sample held; the
    /// white noise of σ per sample is a density σ² T at the samples' own period T. `q_mid`
    /// is the mechanisation's mid-step attitude where the caller has it, which Φ in flight
    /// takes rather than the same exponential computed again.
    #[allow(clippy::too_many_arguments)]
    fn propagate(
        &self,
        ctx: &FilterContext,
        ekf: &mut Ekf<N>,
        before: &S,
        after: &S,
        imu: &Imu,
        q_mid: Option<&UnitQuaternion<f64>>,
        dt: f64,
        noise_period_s: f64,
    ) {
        let g = ctx.gravity;
        let rest = self.rest_attitude.filter(|_| self.landed);
        let phi = match (rest, q_mid) {
            (None, Some(q_mid)) => {
                let x = before.nav();
                let (f, w) = (v3(imu.accel_b_mps2) - x.ba, v3(imu.gyro_b_radps) - x.bw);
                transition_at::<N>(&f, &w, q_mid, dt)
            }
            _ => transition::<N>(before.nav(), imu, g, rest.as_ref(), dt),
        };
        let s = &ctx.sensors.imu;
        // Q is diagonal: its diagonal alone.
        let mut q = SVector::<f64, N>::zeros();
        let accel_density = s.accel.noise.powi(2) * noise_period_s;
        let gyro_density = s.gyro.noise.powi(2) * noise_period_s;
        for i in 0..3 {
            q[V.start + i] = accel_density * dt;
            q[ATT.start + i] = gyro_density * dt;
            q[BA.start + i] = s.accel.drift_density.powi(2) * dt;
            q[BW.start + i] = s.gyro.drift_density.powi(2) * dt;
            // Floor: position takes a trace of discretisation error (documented, tiny).
            q[P.start + i] = 1e-8 * dt;
        }
        let nl = linearisation_noise(&ekf.block3(ATT, ATT), &after.nav().q, g) * dt;
        for i in 0..3 {
            q[V.start + i] += nl;
        }
        ekf.propagate_structured(&phi, &transition_rows::<N>(), &q);
    }

    /// Computes the interval's covariance where it was put off (and the held prediction where
    /// `predict_deferred` put it off): before anything reads or changes the state or the
    /// covariance, or the held prediction goes on past this interval.
    pub fn settle(&mut self, sh: &mut Shell<S, N>) {
        self.catch_up(sh);
        let (Some(snapshot), Some(imu), Some(x)) = (self.snapshot.as_ref(), self.imu, sh.x.as_ref()) else {
            return;
        };
        if snapshot.p.is_some() {
            return;
        }
        let (input, dt, noise_period_s) = self.span(snapshot, &imu, sh.t_ns);
        let before = snapshot.x;
        let p0 = *sh.ekf.p();
        self.propagate(&sh.ctx, &mut sh.ekf, &before, x, &input, None, dt, noise_period_s);
        if let Some(s) = self.snapshot.as_mut() {
            s.p = Some(p0);
        }
    }

    /// Redoes the stretch since the last IMU sample with the mean of it and `next`; the
    /// interval is mechanised from its start and, when `next` closes it, its covariance
    /// propagated.
    fn reintegrate(&mut self, sh: &mut Shell<S, N>, next: &Imu, closes: bool) {
        let (Some(snapshot), Some(prev)) = (self.snapshot.take(), self.imu) else {
            return;
        };
        let Snapshot {
            x,
            p,
            t_ns: t0,
            taken,
            last_ns,
        } = snapshot;
        // The interval is mechanised from its start below: a put-off prediction is not needed.
        self.behind = false;
        if t0 >= sh.t_ns {
            return;
        }
        let mean = |a: [f64; 3], b: [f64; 3]| std::array::from_fn(|i| 0.5 * (a[i] + b[i]));
        let averaged = Imu {
            accel_b_mps2: mean(prev.accel_b_mps2, next.accel_b_mps2),
            gyro_b_radps: mean(prev.gyro_b_radps, next.gyro_b_radps),
            ..prev
        };
        // The stretch's own length is its noise period: its two samples' white noise spread
        // over it.
        let stretch_ns = sh.t_ns - last_ns;
        let (stretch_dt, stretch_period_s) = (stretch_ns as f64 * 1e-9, stretch_ns as f64 / 1e9);
        let increments = match taken {
            None => Increments::new(averaged, stretch_dt, stretch_period_s, x.nav()),
            Some(taken) => taken.then(&averaged, stretch_dt, stretch_period_s, x.nav()),
        };
        let input = increments.input(x.nav());
        let dt = (sh.t_ns - t0) as f64 * 1e-9;
        sh.x = Some(x);
        if let Some(p) = p {
            *sh.ekf.p_mut() = p;
        }
        if closes {
            self.mechanise(sh, input, dt, increments.noise_period_s);
        } else {
            sh.x = Some(x.with_nav(mechanise(x.nav(), &input, sh.ctx.gravity, dt)));
            self.snapshot = Some(Snapshot {
                x,
                p: None,
                t_ns: t0,
                taken: Some(increments),
                last_ns: sh.t_ns,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::state::{ErrorState, Tangent};
    use nalgebra::SVector;

    const N: usize = <NavCore as Tangent>::DIM;

    /// An interval of five IMU stretches (500 Hz in a 10 ms tick) on a coning and sculling
    /// motion — the rate turning about z while it points in the x–y plane, the specific force
    /// swinging with it — against the mechanisation in 10 000 steps: the increments with their
    /// coning and sculling terms land far closer than the stretches' mean sample, and one
    /// stretch is that stretch's sample exactly.
    #[test]
    fn an_intervals_increments_carry_coning_and_sculling() {
        let (a, big_omega) = (5.0, 2.0 * std::f64::consts::PI * 5.0);
        let rate = |t: f64| [a * (big_omega * t).cos(), a * (big_omega * t).sin(), 0.3];
        let force = |t: f64| [2.0 * (big_omega * t).sin(), 0.0, -9.8 + (big_omega * t).cos()];
        let imu = |t: f64| Imu {
            accel_b_mps2: force(t),
            gyro_b_radps: rate(t),
            ..Default::default()
        };
        let x0 = NavCore {
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            q: UnitQuaternion::identity(),
            ba: Vector3::new(0.01, -0.02, 0.03),
            bw: Vector3::new(1e-3, 2e-3, -1e-3),
        };
        let g = 9.81;
        let (t_end, fine) = (0.01, 10_000);
        let h = t_end / fine as f64;
        let mut reference = x0;
        for i in 0..fine {
            reference = mechanise(&reference, &imu((i as f64 + 0.5) * h), g, h);
        }
        let dt = t_end / 5.0;
        let stretch = |i: usize| {
            let (a, b) = (imu(i as f64 * dt), imu((i + 1) as f64 * dt));
            Imu {
                accel_b_mps2: std::array::from_fn(|j| 0.5 * (a.accel_b_mps2[j] + b.accel_b_mps2[j])),
                gyro_b_radps: std::array::from_fn(|j| 0.5 * (a.gyro_b_radps[j] + b.gyro_b_radps[j])),
                ..Default::default()
            }
        };
        let one = Increments::new(stretch(0), dt, dt, &x0);
        assert_eq!(
            one.input(&x0).gyro_b_radps.map(f64::to_bits),
            stretch(0).gyro_b_radps.map(f64::to_bits)
        );
        let increments = (1..5).fold(one, |acc, i| acc.then(&stretch(i), dt, dt, &x0));
        let corrected = mechanise(&x0, &increments.input(&x0), g, t_end);
        let mean = Imu {
            accel_b_mps2: std::array::from_fn(|j| (0..5).map(|i| stretch(i).accel_b_mps2[j]).sum::<f64>() / 5.0),
            gyro_b_radps: std::array::from_fn(|j| (0..5).map(|i| stretch(i).gyro_b_radps[j]).sum::<f64>() / 5.0),
            ..Default::default()
        };
        let plain = mechanise(&x0, &mean, g, t_end);
        let att = |x: &NavCore| (x.q.inverse() * reference.q).scaled_axis().norm();
        let vel = |x: &NavCore| (x.v - reference.v).norm();
        eprintln!(
            "attitude {:.2e} rad against {:.2e}, velocity {:.2e} m/s against {:.2e}",
            att(&corrected),
            att(&plain),
            vel(&corrected),
            vel(&plain)
        );
        assert!(att(&corrected) < 0.3 * att(&plain), "coning");
        assert!(vel(&corrected) < 0.2 * vel(&plain), "sculling");
    }

    /// Φ against central finite differences of the mechanisation at random states, the
    /// attitude error starting at exactly zero.
    #[test]
    fn transition_matches_finite_differences_of_the_mechanisation() {
        let states = [
            (UnitQuaternion::identity(), [0.0, 0.0, -9.81], [0.0; 3]),
            (
                UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
                [1.5, -0.7, -10.2],
                [0.4, -0.3, 0.8],
            ),
            (
                UnitQuaternion::from_euler_angles(-0.1, 0.5, -2.9),
                [-2.0, 3.0, -8.0],
                [-1.0, 0.2, 0.1],
            ),
        ];
        let dt = 0.01;
        for (q, f, w) in states {
            let x = NavCore {
                p: Vector3::new(5.0, -3.0, -20.0),
                v: Vector3::new(2.0, -1.0, 0.5),
                q,
                ba: Vector3::new(0.1, -0.2, 0.05),
                bw: Vector3::new(0.01, 0.0, -0.02),
            };
            let imu = Imu {
                accel_b_mps2: f,
                gyro_b_radps: w,
                ..Default::default()
            };
            let phi = transition::<N>(&x, &imu, 9.81, None, dt);
            let rows = transition_rows::<N>();
            for (i, found) in crate::filters::ekf::nonzero_rows(&phi).iter().enumerate() {
                assert_eq!(found & !rows[i], 0, "row {i}: a nonzero outside transition_rows");
            }
            let base = mechanise(&x, &imu, 9.81, dt);
            let eps = 1e-6;
            for j in 0..N {
                let mut d = SVector::<f64, N>::zeros();
                d[j] = eps;
                let plus = mechanise(&x.boxplus(&d), &imu, 9.81, dt).boxminus::<N>(&base);
                let minus = mechanise(&x.boxplus(&-d), &imu, 9.81, dt).boxminus::<N>(&base);
                let column = (plus - minus) / (2.0 * eps);
                let err = (column - phi.column(j)).norm();
                // Φ is exp(F dt) to second order: the remainder is O(dt³ |F|³), ≈ 1e-5 here
                // against entries of order g·dt = 0.1; a sign or factor error is ≥ 1e-3.
                assert!(err < 5e-5, "column {j} ({}): {err:e}\n{column}\n{}", j, phi.column(j));
            }
        }
    }
}
