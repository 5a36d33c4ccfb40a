//! The design the two model-aided INS variants share (ExVD, EmVD; ch. 2.3–2.4): the
//! INS/GPS's strapdown, start and aids, plus a vehicle-dynamics block driven by the motor
//! voltages (`vd`) whose rotor speeds the motor-speed sensor measures. What the block is — its
//! states, its prediction and the pseudo-measurements it gives the strapdown at each IMU
//! sample — is the filter's `Block`.
//!
//! The block is predicted after the strapdown's trapezoidal re-integration, when the IMU
//! sample that closes the interval arrives: the strapdown restores its snapshot then and would
//! undo a block predicted before it. A sample other than the IMU brings the block up to the
//! filter's time first (the interval is then no longer re-integrated).

use super::aids::{fuse_at_rest, fuse_gnss, BaroAid, ImuInterval, MagAid};
use super::ekf::{Block, Ekf, Measurement};
use super::shell::{Design, NavCore, NavState, Outcome, Shell, ATT, BW, V};
use super::strapdown::{standing_start, Inertial, Strapdown};
use super::vd::{Body, Increment, VehicleDynamics};
use super::FilterContext;
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::*;
use nalgebra::{Matrix3, SMatrix, Vector3, Vector4};

/// A motor command as the block integrates it: the voltages (clamped to the supply) and the
/// controller's *landed* flag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub voltage: Vector4<f64>,
    pub landed: bool,
}

crate::error_state! {
    /// What both blocks carry last: the body rate the model's moments integrate to and the
    /// rotor speeds the motor-speed sensor measures.
    #[derive(Debug, Clone, Copy)]
    pub struct Spin {
        w: Vector3<f64> => SPIN_RATE,
        wm: Vector4<f64> => SPIN_ROTORS,
    }
    constrain(x) {
        x.wm = x.wm.map(|w| w.max(0.0));
    }
}

/// A model-aided filter's state: the strapdown's (`Inertial`) and the block's `Spin`, its
/// `SPIN` rows (`block_state!`).
pub trait BlockState: Inertial + Send {
    const SPIN: Block;
    const RATE: Block = Block::new("w_vd", Self::SPIN.start + SPIN_RATE.start, SPIN_RATE.dim);
    const ROTORS: Block = Block::new("wm", Self::SPIN.start + SPIN_ROTORS.start, SPIN_ROTORS.dim);
    fn spin(&self) -> &Spin;
    fn spin_mut(&mut self) -> &mut Spin;
}

/// `NavState` and `BlockState` for a state declared with `error_state!`, from its navigation
/// core's and its spin's fields.
#[macro_export]
macro_rules! block_state {
    ($ty:ty, core $nav:ident, spin $spin:ident => $block:ident) => {
        $crate::nav_state!($ty, core $nav);
        impl $crate::filters::aided::BlockState for $ty {
            const SPIN: $crate::filters::ekf::Block = $block;
            fn spin(&self) -> &$crate::filters::aided::Spin {
                &self.$spin
            }
            fn spin_mut(&mut self) -> &mut $crate::filters::aided::Spin {
                &mut self.$spin
            }
        }
    };
}

/// One prediction of the block over `dt`: the model integrated under `command` from where the
/// block evaluates it (`VdBlock::model_state`), to the end and to mid-step (where Φ is taken),
/// with an IMU at `imu_rate_hz` (its own interval's) as the strapdown's input.
pub struct BlockStep<'a> {
    pub vd: &'a VehicleDynamics,
    pub command: &'a Command,
    pub end: Body<f64>,
    pub increment: Increment,
    pub mid: Body<f64>,
    pub imu_rate_hz: f64,
    pub dt: f64,
}

/// The ties at the IMU sample that closes an interval in flight: `imu` the mean of the
/// interval's samples, valid `lag_s` before that sample (`ImuMean::lag_s`), where what a tie
/// predicts from the block is taken back.
pub struct Ties<'a> {
    pub vd: &'a VehicleDynamics,
    pub command: &'a Command,
    pub imu: &'a ImuInterval,
    pub lag_s: f64,
}

/// What makes a model-aided filter: its state and its vehicle-dynamics block.
pub trait VdBlock<const N: usize>: Clone + Send {
    type State: BlockState;
    const NAME: &'static str;
    /// The block has no body of its own (the EmVD's is the strapdown's): only its rate and
    /// rotors move.
    const EMBEDDED: bool;
    /// The state of a standing start: the strapdown's, the barometer's offset and the block's
    /// spin (its rate `seed_rate`'s); the rest is `seed`'s.
    fn standing(nav: NavCore, baro_offset_pa: f64, spin: Spin) -> Self::State;
    /// Where the block's model is evaluated, `imu` the strapdown's input.
    fn model_state(x: &Self::State, imu: &Imu) -> Body<f64>;
    /// The block's body rate where the interval's mean is valid, `lag_s` before its state.
    fn rate_at(vd: &VehicleDynamics, x: &Self::State, command: &Command, imu: &Imu, lag_s: f64) -> Vector3<f64>;
    /// The block's states other than its rate start from the strapdown (nominal state and
    /// errors), at the start and at each lift-off, with `lift_off` doubt added where the block
    /// has no ground.
    fn seed(&self, _sh: &mut Shell<Self::State, N>, _lift_off: bool) {}
    /// The block's nominal state and covariance over `step`, the strapdown already at the
    /// interval's end.
    fn predict(&self, sh: &mut Shell<Self::State, N>, step: &BlockStep);
    /// The block's ties beside g_ω.
    fn fuse_ties(&self, sh: &mut Shell<Self::State, N>, ties: &Ties, out: &mut Vec<Innovation>) -> Outcome;
}

/// Process-noise floors of the block's rate and rotor speeds (densities, eq. 2.21 and 2.32
/// Q_VD): the block's model is the truth's, so these only keep its covariance from
/// collapsing, as the FSVD's floors do.
const FLOOR_W: f64 = 1e-10; // rad²/s³
const FLOOR_WM: f64 = 1e-8; // rad²/s³
/// The doubt added to the block's rate when it starts from the strapdown at lift-off.
const LIFT_OFF_RATE_VAR: f64 = 1e-3; // (rad/s)²

/// The floors on the block's rate and rotor speeds, added to `q` over `dt`.
pub fn add_spin_floors<S: BlockState, const N: usize>(q: &mut SMatrix<f64, N, N>, dt: f64) {
    for i in 0..3 {
        q[(S::RATE.start + i, S::RATE.start + i)] += FLOOR_W * dt;
    }
    for i in 0..4 {
        q[(S::ROTORS.start + i, S::ROTORS.start + i)] += FLOOR_WM * dt;
    }
}

/// The block's rate becomes the strapdown's, ω̃ − b_ω, its error −δb_ω plus the gyroscope's
/// noise (and the lift-off doubt).
fn seed_rate<S: BlockState, const N: usize>(sh: &mut Shell<S, N>, imu: &Imu, lift_off: bool) {
    let Some(x) = sh.x.as_mut() else { return };
    x.spin_mut().w = Vector3::from(imu.gyro_b_radps) - x.gyro_bias();
    let mut t = SMatrix::<f64, N, N>::identity();
    t.fixed_view_mut::<3, 3>(S::RATE.start, S::RATE.start).fill(0.0);
    t.fixed_view_mut::<3, 3>(S::RATE.start, BW.start)
        .copy_from(&-Matrix3::identity());
    let extra = if lift_off { LIFT_OFF_RATE_VAR } else { 0.0 };
    let mut q = SMatrix::<f64, N, N>::zeros();
    for i in 0..3 {
        q[(S::RATE.start + i, S::RATE.start + i)] = extra + sh.ctx.sensors.imu.gyro.noise.powi(2);
    }
    sh.ekf.propagate(&t, &q);
}

/// A model-aided filter's design: the strapdown, the block and the aids.
#[derive(Clone)]
pub struct ModelAided<B: VdBlock<N>, const N: usize> {
    strapdown: Strapdown<B::State, N>,
    pub vd: VehicleDynamics,
    pub block: B,
    /// Everything up to here is predicted in the block.
    block_t_ns: u64,
    /// What the block integrates from `block_t_ns` on.
    command: Command,
    /// A command valid inside the block's pending interval, and its time: the block is
    /// predicted up to it under the command before.
    next: Option<(Command, u64)>,
    baro: BaroAid,
    mag: MagAid,
    first_motor_speed: Option<MotorSpeed>,
    /// The IMU samples since `block_t_ns`, the block's input over its pending interval.
    pending_imu: ImuMean,
    /// The IMU samples since the last sample that closed an interval: what the ties read.
    interval_imu: ImuMean,
}

/// The mean of the IMU samples over an interval: one sample held over it would carry its whole
/// noise into the block, m samples' mean the σ²/m of m independent samples (one sample is that
/// sample, as it is).
#[derive(Clone, Default)]
struct ImuMean {
    last: Option<Imu>,
    sum: (Vector3<f64>, Vector3<f64>),
    /// The samples' times of validity, summed: where the mean is valid.
    t_sum_ns: u128,
    count: u32,
}

impl ImuMean {
    fn add(&mut self, imu: &Imu) {
        self.last = Some(*imu);
        self.sum.0 += Vector3::from(imu.accel_b_mps2);
        self.sum.1 += Vector3::from(imu.gyro_b_radps);
        self.t_sum_ns += u128::from(imu.t_valid_ns);
        self.count += 1;
    }

    /// How long before the last sample the mean is valid, s: the samples' mean time, (m − 1)/2
    /// periods back for m evenly spaced ones, 0 for one sample.
    fn lag_s(&self) -> f64 {
        match (self.last, self.count) {
            (Some(last), n) if n > 1 => {
                let n = u128::from(n);
                (u128::from(last.t_valid_ns) * n).saturating_sub(self.t_sum_ns) as f64 * 1e-9 / n as f64
            }
            _ => 0.0,
        }
    }

    /// The mean, `None` where no sample came; the sums start again.
    fn take(&mut self) -> Option<ImuInterval> {
        let mean = std::mem::take(self);
        match (mean.last, mean.count) {
            (Some(last), n) if n > 1 => Some(ImuInterval {
                imu: Imu {
                    accel_b_mps2: (mean.sum.0 / f64::from(n)).into(),
                    gyro_b_radps: (mean.sum.1 / f64::from(n)).into(),
                    ..last
                },
                samples: n,
            }),
            (Some(last), _) => Some(ImuInterval::single(last)),
            (None, _) => None,
        }
    }
}

impl<B: VdBlock<N>, const N: usize> ModelAided<B, N> {
    pub fn new(ctx: &FilterContext, block: B) -> Self {
        Self {
            strapdown: Strapdown::new(ctx, true),
            vd: VehicleDynamics::new(ctx),
            block,
            block_t_ns: 0,
            // Standing, the motors unpowered until the first command.
            command: Command {
                voltage: Vector4::zeros(),
                landed: true,
            },
            next: None,
            baro: BaroAid::default(),
            mag: MagAid::default(),
            first_motor_speed: None,
            pending_imu: ImuMean::default(),
            interval_imu: ImuMean::default(),
        }
    }

    /// Starts standing at the first fix as the INS/GPS does, the rotor speeds from the first
    /// motor-speed sample, the rest of the block from the strapdown.
    fn start(&mut self, sh: &mut Shell<B::State, N>, gps: &Gps) {
        let (Some(imu), Some(mag), Some(baro), Some(ms)) = (
            self.strapdown.imu().copied(),
            self.mag.first(),
            self.baro.first(),
            self.first_motor_speed,
        ) else {
            return;
        };
        let Some(start) = standing_start::<N>(&sh.ctx, gps, &imu, mag, baro, <B::State as NavState>::BARO_OFFSET)
        else {
            return;
        };
        self.strapdown.started_at_rest(start.nav.q);
        let mut p0 = start.p0;
        for i in 0..4 {
            let r = B::State::ROTORS.start + i;
            p0[(r, r)] = sh.ctx.sensors.motor_speed.noise_radps.powi(2);
        }
        sh.start(
            B::standing(
                start.nav,
                start.baro_offset_pa,
                Spin {
                    w: Vector3::zeros(),
                    wm: Vector4::from(ms.omega_radps),
                },
            ),
            p0,
        );
        seed_rate(sh, &imu, false);
        self.block.seed(sh, false);
    }

    /// A command from here on: at a lift-off the block starts from the strapdown.
    fn apply(&mut self, sh: &mut Shell<B::State, N>, c: Command) {
        let lift_off = self.command.landed && !c.landed;
        self.command = c;
        if let (true, Some(imu)) = (lift_off, self.strapdown.imu().copied()) {
            // The seed reads and changes the covariance: the held prediction's first.
            self.strapdown.settle(sh);
            seed_rate(sh, &imu, true);
            self.block.seed(sh, true);
            self.strapdown.interrupted(sh);
            // A copy of the strapdown is at the strapdown's time.
            self.block_t_ns = self.block_t_ns.max(sh.t_ns);
        }
    }

    /// Predicts the block over its pending interval, after the strapdown, a command that came
    /// inside it applying from its own time. Held to the interval's end, it would act late by
    /// up to an IMU period wherever no other sample splits the interval at the command.
    fn predict_block(&mut self, sh: &mut Shell<B::State, N>) {
        let input = self
            .pending_imu
            .take()
            .map(|mean| mean.imu)
            .or(self.strapdown.imu().copied());
        if let Some((c, t_ns)) = self.next.take() {
            self.predict_block_to(sh, t_ns.min(sh.t_ns), input.as_ref());
            self.apply(sh, c);
        }
        self.predict_block_to(sh, sh.t_ns, input.as_ref());
    }

    /// Predicts the block from its time to `t_ns` under the command in force, `input` the
    /// interval's mean IMU sample.
    fn predict_block_to(&mut self, sh: &mut Shell<B::State, N>, t_ns: u64, input: Option<&Imu>) {
        let dt = t_ns.saturating_sub(self.block_t_ns) as f64 * 1e-9;
        self.block_t_ns = self.block_t_ns.max(t_ns);
        let (true, Some(x), Some(imu)) = (dt > 0.0, sh.x.as_ref(), input) else {
            return;
        };
        let at = B::model_state(x, imu);
        let u = &self.command.voltage;
        let hold_body = self.command.landed || B::EMBEDDED;
        let (end, increment) = self.vd.integrate(&at, u, dt, hold_body);
        let (mid, _) = self.vd.integrate(&at, u, 0.5 * dt, hold_body);
        let step = BlockStep {
            vd: &self.vd,
            command: &self.command,
            end,
            increment,
            mid,
            imu_rate_hz: self.strapdown.imu_rate_hz(),
            dt,
        };
        self.block.predict(sh, &step);
    }

    /// The strapdown settled and the block brought up to the filter's time, before a sample
    /// other than the IMU reads or changes the state.
    fn current(&mut self, sh: &mut Shell<B::State, N>) {
        self.strapdown.settle(sh);
        if self.block_t_ns < sh.t_ns {
            self.predict_block(sh);
            self.strapdown.interrupted(sh);
        }
    }

    fn fuse_command(&mut self, sh: &mut Shell<B::State, N>, c: &MotorCommand, out: &mut Vec<Innovation>) {
        self.strapdown.set_landed(sh, c.landed != 0);
        if !c.voltage_v.iter().all(|u| u.is_finite()) {
            sh.refuse_not_finite(SensorRank::MotorCommand, c.t_valid_ns, c.seq, out);
            return;
        }
        let command = Command {
            voltage: Vector4::from(c.voltage_v).map(|u| u.clamp(0.0, self.vd.battery_v)),
            landed: c.landed != 0,
        };
        // One command already waits in the pending interval (the IMU samples stopped): the
        // interval is predicted before a second takes its place.
        if self.block_t_ns < sh.t_ns && self.next.is_some() {
            self.current(sh);
        }
        if self.block_t_ns < sh.t_ns {
            self.next = Some((command, sh.t_ns));
        } else {
            self.apply(sh, command);
        }
    }

    fn fuse_imu(&mut self, sh: &mut Shell<B::State, N>, imu: &Imu, out: &mut Vec<Innovation>) -> Outcome {
        if !imu.accel_b_mps2.iter().chain(&imu.gyro_b_radps).all(|v| v.is_finite()) {
            self.strapdown.settle(sh);
            sh.refuse_not_finite(SensorRank::Imu, imu.t_valid_ns, imu.seq, out);
            return Outcome::default();
        }
        self.pending_imu.add(imu);
        self.interval_imu.add(imu);
        if !self.strapdown.take(sh, imu) {
            // Inside the interval: the block and its ties wait for the sample that closes it,
            // so the ties are fused once per interval from the mean of its samples.
            return Outcome::default();
        }
        self.predict_block(sh);
        let lag_s = self.interval_imu.lag_s();
        let interval = self.interval_imu.take().unwrap_or(ImuInterval::single(*imu));
        let mut outcome = Outcome::default();
        if self.strapdown.landed() {
            outcome |= fuse_at_rest(sh, &interval, out);
        }
        if let (false, Some(x)) = (self.command.landed, sh.x.as_ref()) {
            // g_ω first, then the block's own ties.
            let rate = B::rate_at(&self.vd, x, &self.command, &interval.imu, lag_s);
            outcome |= sh.apply(rate_measurement::<B, N>(x, &sh.ctx, &interval, &rate, sh.t_ns), out);
            let ties = Ties {
                vd: &self.vd,
                command: &self.command,
                imu: &interval,
                lag_s,
            };
            outcome |= self.block.fuse_ties(sh, &ties, out);
        }
        outcome
    }

    fn fuse_motor_speed(&mut self, sh: &mut Shell<B::State, N>, ms: &MotorSpeed, out: &mut Vec<Innovation>) -> Outcome {
        if self.first_motor_speed.is_none() && ms.omega_radps.iter().all(|w| w.is_finite()) {
            self.first_motor_speed = Some(*ms);
        }
        let mut outcome = Outcome::default();
        for i in 0..4 {
            let Some(x) = sh.x.as_ref() else { return outcome };
            outcome |= sh.apply(motor_speed_measurement::<B, N>(x, &sh.ctx, ms, i, sh.t_ns), out);
        }
        outcome
    }

    /// The estimate's body rate: the block's in flight, the strapdown's while landed.
    fn rate(&self, x: &B::State, ekf: &Ekf<N>) -> ([f64; 3], [f64; 3]) {
        if self.command.landed {
            (self.strapdown.rate(x), ekf.diagonal(BW))
        } else {
            (x.spin().w.into(), ekf.diagonal(B::State::RATE))
        }
    }
}

/// σ_zω of eq. 2.24 and 2.32, beyond the gyroscope's own noise: what integrating the block's
/// rate leaves.
const VD_RATE_SIGMA: f64 = 1e-3; // rad/s

/// g_ω (eq. 2.22a, 2.27b): the gyroscope (the interval's mean) reads the block's body rate
/// plus the strapdown's bias; `rate` is the block's where the mean is valid.
pub fn rate_measurement<B: VdBlock<N>, const N: usize>(
    x: &B::State,
    ctx: &FilterContext,
    imu: &ImuInterval,
    rate: &Vector3<f64>,
    t_ns: u64,
) -> Measurement<N> {
    let r = imu.variance(ctx.sensors.imu.gyro.noise) + VD_RATE_SIGMA.powi(2);
    let predicted = rate + x.gyro_bias();
    Measurement::new(
        SensorRank::Imu as u32,
        imu.imu.seq,
        t_ns,
        &imu.imu.gyro_b_radps,
        predicted.as_slice(),
        r,
    )
    .observes(B::State::RATE)
    .observes(<B::State as NavState>::GYRO_BIAS)
}

/// The motor-speed sensor reads the block's rotor speed i (eq. 2.22d, 2.27c).
pub fn motor_speed_measurement<B: VdBlock<N>, const N: usize>(
    x: &B::State,
    ctx: &FilterContext,
    ms: &MotorSpeed,
    i: usize,
    t_ns: u64,
) -> Measurement<N> {
    let mut m = Measurement::new(
        SensorRank::MotorSpeed as u32,
        ms.seq,
        t_ns,
        &[ms.omega_radps[i]],
        &[x.spin().wm[i]],
        ctx.sensors.motor_speed.noise_radps.powi(2),
    );
    m.h[(0, B::State::ROTORS.start + i)] = 1.0;
    m
}

impl<B: VdBlock<N>, const N: usize> Design<N> for ModelAided<B, N> {
    type State = B::State;

    fn predict(&mut self, sh: &mut Shell<B::State, N>, t_ns: u64) {
        self.strapdown.predict(sh, t_ns);
    }

    fn fuse(&mut self, sh: &mut Shell<B::State, N>, sample: &AnyMessage, out: &mut Vec<Innovation>) -> Outcome {
        if matches!(
            sample,
            AnyMessage::Gps(_) | AnyMessage::Baro(_) | AnyMessage::Mag(_) | AnyMessage::MotorSpeed(_)
        ) {
            self.current(sh);
        }
        let outcome = match sample {
            AnyMessage::MotorCommand(c) => {
                self.fuse_command(sh, c, out);
                Outcome::default()
            }
            AnyMessage::Imu(imu) => self.fuse_imu(sh, imu, out),
            AnyMessage::MotorSpeed(ms) => self.fuse_motor_speed(sh, ms, out),
            AnyMessage::Gps(gps) if sh.x.is_none() => {
                self.start(sh, gps);
                self.block_t_ns = sh.t_ns;
                self.pending_imu = ImuMean::default();
                self.interval_imu = ImuMean::default();
                Outcome::default()
            }
            AnyMessage::Gps(gps) => fuse_gnss(sh, gps, out),
            AnyMessage::Baro(baro) => self.baro.fuse(sh, baro, out),
            // Standing, the INS/GPS's rule: the start took one sample, fusion resumes in flight.
            AnyMessage::Mag(mag) if self.strapdown.landed() => {
                self.mag.saw(mag);
                Outcome::default()
            }
            AnyMessage::Mag(mag) => self.mag.fuse(sh, mag, out),
            _ => Outcome::default(),
        };
        self.strapdown.fused(sh, outcome);
        outcome
    }

    fn reset(&mut self) {
        self.strapdown.reset();
    }

    fn estimate(&self, sh: &Shell<B::State, N>) -> Estimate {
        let ekf = self.strapdown.covariance(sh);
        let mut e = sh.estimate(&ekf, sh.ledger.status(sh.status));
        e.landed = self.strapdown.landed() as u8;
        let Some(x) = sh.x.as_ref() else {
            e.motor_omega_radps = [f64::NAN; 4];
            e.var_motor_omega = [f64::NAN; 4];
            return e;
        };
        let nav = x.nav();
        super::aiding::ned_velocity_estimate(&mut e, &ekf, V, ATT, &nav.v, &nav.q);
        (e.omega_b_radps, e.var_omega_b) = self.rate(x, &ekf);
        e.motor_omega_radps = x.spin().wm.into();
        e.var_motor_omega = ekf.diagonal(B::State::ROTORS);
        e
    }
}

/// What the two model-aided filters' tests check alike (the motor-speed sensor's H and the
/// block's Φ against finite differences), and the interval's IMU mean.
#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::filters::aids::tests::{assert_jacobian, context};
    use crate::filters::state::ErrorState;
    use crate::filters::AidingSet;
    use nalgebra::SVector;

    /// Voltages that hold the reference vehicle near the hover, each rotor a little apart.
    pub(crate) const VOLTAGES: Vector4<f64> = Vector4::new(7.3, 7.0, 6.9, 7.2);

    /// g_ω's and the motor-speed sensor's H against finite differences, `imu` the gyroscope's
    /// sample.
    pub(crate) fn assert_rate_and_motor_speed_jacobians<B: VdBlock<N>, const N: usize>(x: &B::State, imu: &Imu) {
        let ctx = context(AidingSet::Thesis);
        let mean = ImuInterval::single(*imu);
        assert_jacobian::<_, N>("g_ω", x, |x| rate_measurement::<B, N>(x, &ctx, &mean, &x.spin().w, 0));
        let ms = MotorSpeed {
            omega_radps: [471.0, 499.0, 492.0, 478.0],
            ..Default::default()
        };
        for i in 0..4 {
            assert_jacobian::<_, N>("motor speed", x, |x| {
                motor_speed_measurement::<B, N>(x, &ctx, &ms, i, 0)
            });
        }
    }

    /// The block's Φ (`phi`) against central differences of its integration over the step
    /// (`step`), in flight and standing.
    pub(crate) fn assert_block_transitions<S: ErrorState, const N: usize>(
        x: &S,
        step: impl Fn(&VehicleDynamics, &S, bool) -> S,
        phi: impl Fn(&VehicleDynamics, bool) -> SMatrix<f64, N, N>,
    ) {
        let vd = VehicleDynamics::new(&context(AidingSet::Thesis));
        for landed in [false, true] {
            let label = format!("landed {landed}");
            assert_transition::<_, N>(&label, x, &phi(&vd, landed), |x| step(&vd, x, landed));
        }
    }

    /// Φ's columns against central differences of `step`, the block's integration over the
    /// step Φ is for.
    fn assert_transition<S: ErrorState, const N: usize>(
        label: &str,
        x: &S,
        phi: &SMatrix<f64, N, N>,
        step: impl Fn(&S) -> S,
    ) {
        let base = step(x);
        let eps = 1e-6;
        for j in 0..N {
            let mut d = SVector::<f64, N>::zeros();
            d[j] = eps;
            let column =
                (step(&x.boxplus(&d)).boxminus::<N>(&base) - step(&x.boxplus(&-d)).boxminus::<N>(&base)) / (2.0 * eps);
            let err = (column - phi.column(j)).norm();
            // Φ at mid-step: what remains is the state moving within the step (≤ 1e-4 of a
            // column here); a dropped term or a sign is ≥ 1e-2.
            assert!(
                err < 1e-3 * phi.column(j).norm().max(1.0),
                "{label}, column {j}: {err:e}\n{column}\n{}",
                phi.column(j)
            );
        }
    }

    fn sample(t_ns: u64) -> Imu {
        Imu {
            t_valid_ns: t_ns,
            gyro_b_radps: [t_ns as f64 * 1e-9, 0.0, 0.0],
            ..Default::default()
        }
    }

    /// The mean of m samples is valid at their mean time: (m − 1)/2 periods before the last
    /// for even spacing, wherever they fall for uneven, and at the sample itself for one.
    #[test]
    fn an_intervals_mean_is_valid_at_its_samples_mean_time() {
        for (times, lag) in [
            (vec![4_000_000, 8_000_000, 12_000_000], 0.004),
            (vec![16_000_000, 20_000_000], 0.002),
            (vec![2_000_000, 4_000_000, 6_000_000, 8_000_000, 10_000_000], 0.004),
            (vec![5_100_000, 9_700_000], 0.0023),
            (vec![10_000_000], 0.0),
        ] {
            let mut mean = ImuMean::default();
            for &t in &times {
                mean.add(&sample(t));
            }
            assert!((mean.lag_s() - lag).abs() < 1e-12, "{times:?}: {}", mean.lag_s());
            // The gyroscope reads its time here, so the mean reads the mean time.
            let last = *times.last().expect("a sample") as f64 * 1e-9;
            let taken = mean.take().expect("samples came");
            assert!((taken.imu.gyro_b_radps[0] - (last - lag)).abs() < 1e-12);
            assert_eq!(taken.samples as usize, times.len());
        }
        assert_eq!(ImuMean::default().lag_s(), 0.0);
    }
}
