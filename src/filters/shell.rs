//! The error-state filter every filter is (docs/design.md, "Filters"): `ErrorStateFilter` owns
//! the time, the nominal state, the covariance, the fusion ledger, the inputs' freshness and
//! the status, applies corrections and resets on divergence; a filter is a `Design` — its
//! prediction and the aids it fuses each sample with (`aids`).

use super::ekf::{refused, Block, Ekf, Measurement};
use super::state::ErrorState;
use super::{Filter, FilterContext, Fusion, FusionLedger, InputFreshness};
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::*;
use crate::models::rotation::to_wxyz;
use nalgebra::{SMatrix, UnitQuaternion, Vector3};

/// What every aid reads of a navigation state, wherever a filter keeps it.
pub trait NavState: ErrorState {
    /// NED position, m.
    const POSITION: Block;
    /// Body-side attitude error, q = q̂ ⊗ Exp(δθ).
    const ATTITUDE: Block;
    const ACCEL_BIAS: Block;
    const GYRO_BIAS: Block;
    /// The barometer's weather offset, Pa (`aiding::Barometer`).
    const BARO_OFFSET: Block;
    fn p_n(&self) -> Vector3<f64>;
    fn q_nb(&self) -> UnitQuaternion<f64>;
    fn accel_bias(&self) -> Vector3<f64>;
    fn gyro_bias(&self) -> Vector3<f64>;
    fn baro_offset_pa(&self) -> f64;
    /// NED velocity, m/s.
    fn v_n(&self) -> Vector3<f64>;
    /// ∂v_n/∂δx: the identity on a NED velocity block, or a body velocity turned by the
    /// attitude.
    fn v_n_jacobian<const N: usize>(&self) -> SMatrix<f64, 3, N>;
}

crate::error_state! {
    /// The strapdown navigation core of a filter that keeps a NED velocity (the INS/GPS, the
    /// NavBus filter): position, velocity, attitude and the IMU's two biases, the first field
    /// of its state (`NavState`'s blocks are these).
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct NavCore {
        p: Vector3<f64> => P,
        v: Vector3<f64> => V,
        q: UnitQuaternion<f64> => ATT,
        ba: Vector3<f64> => BA,
        bw: Vector3<f64> => BW,
    }
}

/// Implements `NavState` (and, given the field of its `ground::CarParams`,
/// `ground::CarNavState`) for a state declared with `error_state!`: either a `NavCore` first
/// field (`core FIELD`) or, for a body velocity (v_n = C_nb v_b), the fields `p`, `v_b`, `q`,
/// `ba`, `bw` in blocks `P`, `VB`, `ATT`, `BA`, `BW` (`body`); the barometer's offset is
/// field `baro_offset_pa` in block `BARO` either way.
///
/// ```text
/// nav_state!(Nominal, core nav, car => CAR_PARAMS);
/// nav_state!(State<f64>, body);
/// ```
#[macro_export]
macro_rules! nav_state {
    ($ty:ty, core $nav:ident $(, $car:ident => $carb:ident)?) => {
        const _: () = assert!(NAV.start == 0, "the navigation core is the state's first field");
        impl $crate::filters::shell::NavState for $ty {
            const POSITION: $crate::filters::ekf::Block = $crate::filters::shell::P;
            const ATTITUDE: $crate::filters::ekf::Block = $crate::filters::shell::ATT;
            const ACCEL_BIAS: $crate::filters::ekf::Block = $crate::filters::shell::BA;
            const GYRO_BIAS: $crate::filters::ekf::Block = $crate::filters::shell::BW;
            const BARO_OFFSET: $crate::filters::ekf::Block = BARO;
            fn p_n(&self) -> nalgebra::Vector3<f64> {
                self.$nav.p
            }
            fn q_nb(&self) -> nalgebra::UnitQuaternion<f64> {
                self.$nav.q
            }
            fn accel_bias(&self) -> nalgebra::Vector3<f64> {
                self.$nav.ba
            }
            fn gyro_bias(&self) -> nalgebra::Vector3<f64> {
                self.$nav.bw
            }
            fn baro_offset_pa(&self) -> f64 {
                self.baro_offset_pa
            }
            fn v_n(&self) -> nalgebra::Vector3<f64> {
                self.$nav.v
            }
            fn v_n_jacobian<const K: usize>(&self) -> nalgebra::SMatrix<f64, 3, K> {
                let mut j = nalgebra::SMatrix::<f64, 3, K>::zeros();
                j.fixed_view_mut::<3, 3>(0, $crate::filters::shell::V.start).fill_with_identity();
                j
            }
        }
        impl $crate::filters::strapdown::Inertial for $ty {
            fn nav(&self) -> &$crate::filters::shell::NavCore {
                &self.$nav
            }
            fn with_nav(&self, $nav: $crate::filters::shell::NavCore) -> Self {
                Self { $nav, ..*self }
            }
        }
        $(
            impl $crate::filters::ground::CarNavState for $ty {
                const CAR: $crate::filters::ground::CarBlocks = $crate::filters::ground::CarBlocks::at(
                    $crate::filters::shell::V,
                    $crate::filters::shell::ATT,
                    $carb,
                );
                const GNSS: $crate::filters::ground::GnssLatency = $crate::filters::ground::GnssLatency {
                    position: $crate::filters::shell::P,
                    velocity: $crate::filters::shell::V,
                    latency: Self::CAR.latency,
                };
                fn car(&self) -> $crate::filters::ground::CarState {
                    $crate::filters::ground::CarState {
                        v_n: self.$nav.v,
                        q_nb: self.$nav.q,
                        odometer_scale: self.$car.odometer_scale,
                        mount: self.$car.mount,
                    }
                }
                fn params(&self) -> &$crate::filters::ground::CarParams {
                    &self.$car
                }
            }
        )?
    };
    ($ty:ty, body) => {
        impl $crate::filters::shell::NavState for $ty {
            const POSITION: $crate::filters::ekf::Block = P;
            const ATTITUDE: $crate::filters::ekf::Block = ATT;
            const ACCEL_BIAS: $crate::filters::ekf::Block = BA;
            const GYRO_BIAS: $crate::filters::ekf::Block = BW;
            const BARO_OFFSET: $crate::filters::ekf::Block = BARO;
            fn p_n(&self) -> nalgebra::Vector3<f64> {
                self.p
            }
            fn q_nb(&self) -> nalgebra::UnitQuaternion<f64> {
                nalgebra::UnitQuaternion::from_quaternion(self.q)
            }
            fn accel_bias(&self) -> nalgebra::Vector3<f64> {
                self.ba
            }
            fn gyro_bias(&self) -> nalgebra::Vector3<f64> {
                self.bw
            }
            fn baro_offset_pa(&self) -> f64 {
                self.baro_offset_pa
            }
            fn v_n(&self) -> nalgebra::Vector3<f64> {
                $crate::models::rotation::dcm_nb(&self.q) * self.v_b
            }
            /// v_n = C_nb v_b: ∂/∂δv_b = C_nb, ∂/∂δθ = −C_nb [v_b]×.
            fn v_n_jacobian<const K: usize>(&self) -> nalgebra::SMatrix<f64, 3, K> {
                let c = $crate::models::rotation::dcm_nb(&self.q);
                let mut j = nalgebra::SMatrix::<f64, 3, K>::zeros();
                j.fixed_view_mut::<3, 3>(0, VB.start).copy_from(&c);
                j.fixed_view_mut::<3, 3>(0, ATT.start)
                    .copy_from(&(-c * $crate::filters::aiding::skew(&self.v_b)));
                j
            }
        }
    };
}

/// What the fusions of one sample did, for the filter's own bookkeeping.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[must_use]
pub struct Outcome {
    /// At least one measurement was fused.
    pub fused: bool,
    /// The covariance broke: the state is gone and the filter re-initialises.
    pub diverged: bool,
}

impl std::ops::BitOr for Outcome {
    type Output = Self;
    fn bitor(self, o: Self) -> Self {
        Self {
            fused: self.fused || o.fused,
            diverged: self.diverged || o.diverged,
        }
    }
}

impl std::ops::BitOrAssign for Outcome {
    fn bitor_assign(&mut self, o: Self) {
        *self = *self | o;
    }
}

/// The part of a filter every design shares.
#[derive(Clone)]
pub struct Shell<S, const N: usize> {
    pub name: &'static str,
    pub ctx: FilterContext,
    /// The filter's time: everything valid up to it is fused.
    pub t_ns: u64,
    /// `None` until the filter has started, and again after a divergence.
    pub x: Option<S>,
    pub ekf: Ekf<N>,
    /// The filter's own status (initialising, valid, invalid).
    pub status: u8,
    pub freshness: InputFreshness,
    pub ledger: FusionLedger,
}

impl<S: ErrorState, const N: usize> Shell<S, N> {
    pub fn new(name: &'static str, ctx: &FilterContext) -> Self {
        Self {
            name,
            ctx: ctx.clone(),
            t_ns: 0,
            x: None,
            ekf: Ekf::new(SMatrix::identity()),
            status: STATUS_INITIALISING,
            freshness: InputFreshness::default(),
            ledger: FusionLedger::default(),
        }
    }

    /// Starts (or restarts) at `x` with covariance `p0`.
    pub fn start(&mut self, x: S, p0: SMatrix<f64, N, N>) {
        self.x = Some(x);
        self.ekf = Ekf::new(p0);
        self.status = STATUS_VALID;
    }

    /// Gates and fuses one measurement and moves the nominal state by its correction.
    pub fn apply(&mut self, m: Measurement<N>, out: &mut Vec<Innovation>) -> Outcome {
        self.apply_gated(m, true, out)
    }

    /// As `apply`, gated or not (`Ekf::update_gated`).
    pub fn apply_gated(&mut self, m: Measurement<N>, gated: bool, out: &mut Vec<Innovation>) -> Outcome {
        match self
            .ledger
            .fuse_gated(&mut self.ekf, &m, gated, out, self.name, self.t_ns)
        {
            Fusion::Fused(dx) => {
                if let Some(x) = self.x.as_mut() {
                    *x = x.boxplus(&dx);
                }
                Outcome {
                    fused: true,
                    diverged: false,
                }
            }
            Fusion::Refused => Outcome::default(),
            Fusion::Diverged => {
                self.x = None;
                self.status = STATUS_INVALID;
                Outcome {
                    fused: false,
                    diverged: true,
                }
            }
        }
    }

    /// Refuses a sample that is not finite, before any fusion.
    pub fn refuse_not_finite(&mut self, source: SensorRank, t_valid_ns: u64, seq: u64, out: &mut Vec<Innovation>) {
        self.ledger.refuse(
            refused(source as u32, t_valid_ns, seq, VERDICT_REJECTED_NOT_FINITE),
            out,
        );
    }
}

impl<S: NavState, const N: usize> Shell<S, N> {
    /// The estimate's parts every filter has, from covariance `ekf` (the filter's own, or a
    /// copy brought up to date): time, status, counts, position, attitude, biases and the
    /// barometer offset; NaN where the filter has no state. The design adds its velocity,
    /// rates, rotor speeds and parameters.
    pub fn estimate(&self, ekf: &Ekf<N>, status: u8) -> Estimate {
        self.estimate_at(self.x.as_ref(), ekf, status)
    }

    /// `estimate` of nominal state `x` (the filter's own, or one brought up to date).
    pub fn estimate_at(&self, x: Option<&S>, ekf: &Ekf<N>, status: u8) -> Estimate {
        let mut e = Estimate {
            t_valid_ns: self.t_ns,
            status,
            fresh_inputs: self.freshness.mask(self.t_ns),
            fused_count: self.ledger.fused,
            rejected_count: self.ledger.rejected,
            param_value: [f64::NAN; 8],
            param_var: [f64::NAN; 8],
            ..Default::default()
        };
        e.param_id[0] = param::BARO_OFFSET;
        let Some(x) = x else {
            e.p_n_m = [f64::NAN; 3];
            e.q_nb = [f64::NAN; 4];
            return e;
        };
        e.p_n_m = x.p_n().into();
        e.q_nb = to_wxyz(&x.q_nb());
        e.accel_bias_b_mps2 = x.accel_bias().into();
        e.gyro_bias_b_radps = x.gyro_bias().into();
        e.cov_p_n = ekf.upper_triangle(S::POSITION);
        e.cov_att = ekf.upper_triangle(S::ATTITUDE);
        e.var_accel_bias = ekf.diagonal(S::ACCEL_BIAS);
        e.var_gyro_bias = ekf.diagonal(S::GYRO_BIAS);
        e.param_value[0] = x.baro_offset_pa();
        e.param_var[0] = ekf.var(S::BARO_OFFSET.start);
        e
    }
}

/// A filter: its prediction and its aids, on the shell.
pub trait Design<const N: usize>: Clone + Send {
    type State: NavState + Send;
    /// Predicts from `sh.t_ns` to `t_ns` (later); the shell then moves its time.
    fn predict(&mut self, sh: &mut Shell<Self::State, N>, t_ns: u64);
    /// Fuses one sample valid at `sh.t_ns` through the design's aids.
    fn fuse(&mut self, sh: &mut Shell<Self::State, N>, sample: &AnyMessage, out: &mut Vec<Innovation>) -> Outcome;
    /// Forgets what the design kept of the state that diverged.
    fn reset(&mut self) {}
    /// Why the design has not started yet, in one line (asked only while it has no state).
    fn waiting(&self, _sh: &Shell<Self::State, N>) -> String {
        "its start has not come yet".to_string()
    }
    /// The estimate at `sh.t_ns` (`Shell::estimate` and the design's own fields).
    fn estimate(&self, sh: &Shell<Self::State, N>) -> Estimate;
}

/// A `Design` on its shell: what `make_filter` builds.
#[derive(Clone)]
pub struct ErrorStateFilter<D: Design<N>, const N: usize> {
    pub shell: Shell<D::State, N>,
    pub design: D,
}

impl<D: Design<N>, const N: usize> ErrorStateFilter<D, N> {
    pub fn new(name: &'static str, ctx: &FilterContext, design: D) -> Self {
        Self {
            shell: Shell::new(name, ctx),
            design,
        }
    }
}

impl<D: Design<N>, const N: usize> Filter for ErrorStateFilter<D, N>
where
    D::State: Send,
{
    fn name(&self) -> &'static str {
        self.shell.name
    }

    fn predict_to(&mut self, t_ns: u64) {
        if t_ns > self.shell.t_ns {
            self.design.predict(&mut self.shell, t_ns);
            self.shell.t_ns = t_ns;
        }
    }

    fn fuse(&mut self, sample: &AnyMessage, out: &mut Vec<Innovation>) {
        self.shell.freshness.saw(sample);
        if self.design.fuse(&mut self.shell, sample, out).diverged {
            self.design.reset();
        }
    }

    fn estimate(&self) -> Estimate {
        self.design.estimate(&self.shell)
    }

    fn waiting(&self) -> Option<String> {
        self.shell.x.is_none().then(|| self.design.waiting(&self.shell))
    }
}
