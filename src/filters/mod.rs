//! Filters: the shared EKF core, the canonical tick scheduler, the measurement models both
//! filters use, and the filters themselves. Nothing here knows about the bus or the clock:
//! samples go in as contract messages, estimates and innovation records come out.

pub mod aided;
pub mod aiding;
pub mod aids;
pub mod ekf;
pub mod emvd;
pub mod exvd;
pub mod fsvd;
pub mod ground;
pub mod ins;
pub mod navbus;
pub mod scheduler;
pub mod shell;
pub mod state;
pub mod strapdown;
pub mod vd;

use crate::config::{RunConfig, SensorsConfig, VehicleConfig};
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::{Estimate, Innovation, STATUS_DEGRADED, STATUS_VALID};
use crate::models::geodesy::{run_frame, LocalFrame};

/// Why a filter or an aiding set is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FilterError {
    #[error("unknown filter `{0}` (known: {known})", known = FilterKind::names(<FilterKind as clap::ValueEnum>::value_variants()).join(", "))]
    Unknown(String),
    #[error("`{0}` predicts from a quadrotor's motor voltages; on a car use `navbus`")]
    NeedsMotors(FilterKind),
    #[error("`{0}` is the ground vehicle's filter; on the quadrotor use `fsvd`")]
    CarOnly(FilterKind),
    #[error("a car is aided by `ground` or `ground-no-odometer`, not `{0}`")]
    NotACarsAiding(AidingSet),
    #[error("`{0}` is a car's aiding set; the quadrotor's are `thesis` and `full`")]
    NotAQuadrotorsAiding(AidingSet),
    #[error("unknown aiding set `{0}` (thesis, full, ground, ground-no-odometer)")]
    UnknownAiding(String),
}

/// Which sensors aid both filters of a comparison (docs/design.md, "Filters").
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum AidingSet {
    /// GPS horizontal position, barometric height, magnetometer heading (+ IMU, motor speed).
    Thesis,
    /// Adds GPS height and velocity and the 3-D magnetometer vector.
    Full,
    /// A car (docs/design.md, "Ground vehicle"): GNSS position (3-D) and speed/course,
    /// barometer where there is one, odometer with a scale state, the non-holonomic constraint;
    /// no magnetometer.
    Ground,
    /// `Ground` without the odometer (and its scale).
    GroundNoOdometer,
}

impl std::str::FromStr for AidingSet {
    type Err = FilterError;
    fn from_str(s: &str) -> Result<Self, FilterError> {
        <Self as clap::ValueEnum>::from_str(s, false).map_err(|_| FilterError::UnknownAiding(s.to_string()))
    }
}

impl std::fmt::Display for AidingSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl AidingSet {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Thesis => "thesis",
            Self::Full => "full",
            Self::Ground => "ground",
            Self::GroundNoOdometer => "ground-no-odometer",
        }
    }

    /// A car's set: the filters start moving and fuse the ground aids.
    pub fn is_ground(&self) -> bool {
        matches!(self, Self::Ground | Self::GroundNoOdometer)
    }
}

/// The filters the library has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum FilterKind {
    /// The FSVD: predicted from the motor voltages through the quadrotor's model.
    Fsvd,
    /// The FSVD estimating C_T0 and k_T.
    FsvdPe,
    /// The FSVD estimating C_T0, k_T and the mass.
    FsvdPeMass,
    /// The INS/GPS baseline.
    Ins,
    /// External Vehicle Dynamics (ch. 2.3): the strapdown and the vehicle dynamics predicted
    /// side by side, tied by pseudo-measurements.
    Exvd,
    /// Embedded Vehicle Dynamics (ch. 2.4): the vehicle dynamics evaluated at the strapdown's
    /// state inside its error-state prediction.
    Emvd,
    /// The ground vehicle's model-based filter.
    Navbus,
}

impl FilterKind {
    /// The filter's name: its topics' last part and its flag value.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Fsvd => "fsvd",
            Self::FsvdPe => "fsvd-pe",
            Self::FsvdPeMass => "fsvd-pe-mass",
            Self::Ins => "ins",
            Self::Exvd => "exvd",
            Self::Emvd => "emvd",
            Self::Navbus => "navbus",
        }
    }

    /// The names of `filters`, in order, as evaluation (which also scores filters it does not
    /// know, from a log) takes them.
    pub fn names(filters: &[Self]) -> Vec<String> {
        filters.iter().map(|f| f.name().to_string()).collect()
    }
}

impl std::str::FromStr for FilterKind {
    type Err = FilterError;
    fn from_str(s: &str) -> Result<Self, FilterError> {
        <Self as clap::ValueEnum>::from_str(s, false).map_err(|_| FilterError::Unknown(s.to_string()))
    }
}

impl std::fmt::Display for FilterKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a filter knows about the world: the nominal models, never the truth's draws.
#[derive(Debug, Clone)]
pub struct FilterContext {
    pub frame: LocalFrame,
    pub gravity: f64,
    pub sensors: SensorsConfig,
    pub vehicle: VehicleConfig,
    /// σ_U of the voltage the FSVD assumes, V.
    pub actuator_noise_v: f64,
    pub aiding: AidingSet,
}

/// The filters' view of a run: the nominal models of its configuration.
pub fn filter_context(cfg: &RunConfig, aiding: AidingSet) -> FilterContext {
    let (frame, gravity) = run_frame(cfg);
    FilterContext {
        frame,
        gravity,
        sensors: cfg.sensors.clone(),
        vehicle: cfg.vehicle.clone(),
        actuator_noise_v: cfg.scenario.actuator_noise_v,
        aiding,
    }
}

/// A navigation filter driven sample by sample in canonical order by the `TickScheduler`.
pub trait Filter: Send {
    fn name(&self) -> &'static str;
    /// Predicts to `t_ns` (never backwards). Before initialisation only the time moves.
    fn predict_to(&mut self, t_ns: u64);
    /// Fuses one sample valid at the filter's current time, appending the innovation records.
    fn fuse(&mut self, sample: &AnyMessage, out: &mut Vec<Innovation>);
    /// The estimate at the filter's current time.
    fn estimate(&self) -> Estimate;
    /// Why the filter has no state yet, in one line; `None` once it has started.
    fn waiting(&self) -> Option<String> {
        None
    }
}

/// The filters a run of this vehicle gets by default.
pub fn default_filters(car: bool) -> Vec<FilterKind> {
    if car {
        vec![FilterKind::Navbus, FilterKind::Ins]
    } else {
        vec![FilterKind::Fsvd, FilterKind::Ins]
    }
}

/// Refuses a filter that cannot run on the vehicle: the quadrotor's FSVD predicts from motor
/// voltages a car does not have, and the NavBus filter starts only on a moving car.
pub fn check_vehicle(filter: FilterKind, car: bool) -> Result<(), FilterError> {
    match (filter, car) {
        (
            FilterKind::Fsvd | FilterKind::FsvdPe | FilterKind::FsvdPeMass | FilterKind::Exvd | FilterKind::Emvd,
            true,
        ) => Err(FilterError::NeedsMotors(filter)),
        (FilterKind::Navbus, false) => Err(FilterError::CarOnly(filter)),
        _ => Ok(()),
    }
}

/// Refuses an aiding set that does not fit the vehicle: a car's are the ground sets, and the
/// quadrotor's are not.
pub fn check_aiding(aiding: AidingSet, car: bool) -> Result<(), FilterError> {
    match (aiding.is_ground(), car) {
        (false, true) => Err(FilterError::NotACarsAiding(aiding)),
        (true, false) => Err(FilterError::NotAQuadrotorsAiding(aiding)),
        _ => Ok(()),
    }
}

/// Builds a filter.
pub fn make_filter(filter: FilterKind, ctx: &FilterContext) -> Box<dyn Filter> {
    match filter {
        FilterKind::Fsvd => Box::<fsvd::Fsvd>::new(fsvd::new(ctx)),
        FilterKind::FsvdPe => Box::<fsvd::FsvdPe>::new(fsvd::new(ctx)),
        FilterKind::FsvdPeMass => Box::<fsvd::FsvdPeMass>::new(fsvd::new(ctx)),
        FilterKind::Ins => ins::new(ctx),
        FilterKind::Exvd => exvd::new(ctx),
        FilterKind::Emvd => emvd::new(ctx),
        FilterKind::Navbus => Box::new(navbus::new(ctx)),
    }
}

/// When each input was last seen, for `Estimate::fresh_inputs`.
#[derive(Debug, Clone, Default)]
pub struct InputFreshness {
    last_ns: [Option<u64>; 7],
}

impl InputFreshness {
    /// An input is fresh while its last sample is at most this old.
    pub const TIMEOUT_NS: u64 = 500_000_000;

    pub fn saw(&mut self, sample: &AnyMessage) {
        if let Some(rank) = sample.sensor_rank() {
            self.last_ns[rank as usize] = Some(sample.t_valid_ns());
        }
    }

    /// Bit per `SensorRank` whose last sample is fresh at `t_ns`.
    pub fn mask(&self, t_ns: u64) -> u32 {
        self.last_ns
            .iter()
            .enumerate()
            .filter(|(_, t)| t.is_some_and(|t| t_ns.saturating_sub(t) <= Self::TIMEOUT_NS))
            .fold(0, |m, (i, _)| m | 1 << i)
    }
}

/// Lets a repeated warning through at most once per interval of the filter's clock, counting
/// what it held back, so a misbehaving input cannot flood the log.
#[derive(Debug, Clone, Default)]
pub struct LogLimiter {
    last_ns: Option<u64>,
    suppressed: u64,
}

impl LogLimiter {
    pub const INTERVAL_NS: u64 = 10_000_000_000;

    /// `Some(n)` when the message may be logged now, with n messages held back since the last.
    pub fn allow(&mut self, t_ns: u64) -> Option<u64> {
        if self.last_ns.is_some_and(|last| t_ns < last + Self::INTERVAL_NS) {
            self.suppressed += 1;
            return None;
        }
        self.last_ns = Some(t_ns);
        Some(std::mem::take(&mut self.suppressed))
    }
}

/// What a fusion came to, for the filter to act on.
pub enum Fusion<const N: usize> {
    /// Fused: apply this error-state correction to the nominal state.
    Fused(nalgebra::SVector<f64, N>),
    /// Refused (gate, NaN, bad variance); the record says why.
    Refused,
    /// The covariance is no longer one: re-initialise.
    Diverged,
}

/// A filter whose gate refuses most of the measurements of a position aid — GNSS, or the
/// barometer that carries the height in the thesis set — over this long a span is coasting
/// on its own prediction and cannot know how far off it is: its estimate says *degraded*.
/// Measured on the *varied* case (propulsion 5 % off, the plain FSVD): on seed 6 the gate
/// refuses every fix and barometer sample from ≈ 40 s on while σ says 0.6 m; on seed 1 it
/// fuses the horizontal fixes but refuses the barometer while its height runs away at 1 m/s.
pub const AID_REFUSED_DEGRADED_NS: u64 = 5_000_000_000;
/// The refusals must span at least this much of it: one refused fix before an outage is not
/// coasting (a silent sensor is `InputFreshness`'s to report).
pub const AID_REFUSED_MIN_SPAN_NS: u64 = 4_000_000_000;

/// The verdicts on one position aid's measurements within `AID_REFUSED_DEGRADED_NS` of its
/// latest: every measurement's time and the refused ones', so that the verdict is O(1) on the
/// 100 Hz path.
#[derive(Debug, Clone)]
struct AidVerdicts {
    all_ns: std::collections::VecDeque<u64>,
    refused_ns: std::collections::VecDeque<u64>,
}

/// Room for the window of a 200 Hz aid, reserved at the start: a window that grows by one
/// entry past its capacity mid-flight would make that tick allocate.
const AID_WINDOW_CAPACITY: usize = 1024;

impl Default for AidVerdicts {
    fn default() -> Self {
        Self {
            all_ns: std::collections::VecDeque::with_capacity(AID_WINDOW_CAPACITY),
            refused_ns: std::collections::VecDeque::with_capacity(AID_WINDOW_CAPACITY),
        }
    }
}

impl AidVerdicts {
    fn push(&mut self, t_ns: u64, fused: bool) {
        self.all_ns.push_back(t_ns);
        if !fused {
            self.refused_ns.push_back(t_ns);
        }
        let expired = |t: &u64| *t + AID_REFUSED_DEGRADED_NS <= t_ns;
        while self.all_ns.front().is_some_and(expired) {
            self.all_ns.pop_front();
        }
        while self.refused_ns.front().is_some_and(expired) {
            self.refused_ns.pop_front();
        }
    }

    /// Most of the window refused, the refusals spanning `AID_REFUSED_MIN_SPAN_NS`.
    fn coasting(&self) -> bool {
        match (self.refused_ns.front(), self.refused_ns.back()) {
            (Some(first), Some(last)) => {
                2 * self.refused_ns.len() > self.all_ns.len() && last - first >= AID_REFUSED_MIN_SPAN_NS
            }
            _ => false,
        }
    }
}

/// The position aids `FusionLedger` watches, with their names for the log.
const WATCHED_AIDS: [(SensorRank, &str); 2] = [(SensorRank::Gps, "GNSS"), (SensorRank::Baro, "barometer")];

/// The counts, records and divergence verdict every filter keeps for its fusions, and the
/// recent verdicts on its position aids.
#[derive(Debug, Clone, Default)]
pub struct FusionLedger {
    pub fused: u32,
    pub rejected: u32,
    divergence_log: LogLimiter,
    /// Per `WATCHED_AIDS` entry.
    aids: [AidVerdicts; 2],
}

impl FusionLedger {
    /// Fuses `m` through the core, records the verdict, and checks the covariance after it.
    pub fn fuse<const N: usize>(
        &mut self,
        ekf: &mut ekf::Ekf<N>,
        m: &ekf::Measurement<N>,
        out: &mut Vec<Innovation>,
        filter: &str,
        t_ns: u64,
    ) -> Fusion<N> {
        self.fuse_gated(ekf, m, true, out, filter, t_ns)
    }

    /// As `fuse`, gated or not (`Ekf::update_gated`).
    pub fn fuse_gated<const N: usize>(
        &mut self,
        ekf: &mut ekf::Ekf<N>,
        m: &ekf::Measurement<N>,
        gated: bool,
        out: &mut Vec<Innovation>,
        filter: &str,
        t_ns: u64,
    ) -> Fusion<N> {
        let (record, dx) = ekf.update_gated(m, gated);
        out.push(record);
        match dx {
            Some(_) => self.fused += 1,
            None => self.rejected += 1,
        }
        if let Some(aid) = WATCHED_AIDS.iter().position(|(rank, _)| m.source == *rank as u32) {
            self.aid_verdict(aid, dx.is_some(), m.t_valid_ns, filter);
        }
        if let Err(divergence) = ekf.check() {
            if let Some(held_back) = self.divergence_log.allow(t_ns) {
                tracing::error!(
                    filter,
                    t_ns,
                    held_back,
                    "{divergence}; re-initialising at the next GPS fix"
                );
            }
            return Fusion::Diverged;
        }
        dx.map_or(Fusion::Refused, Fusion::Fused)
    }

    /// Whether the gate refused most of a position aid's measurements of the last
    /// `AID_REFUSED_DEGRADED_NS`: the filter is coasting.
    pub fn coasting(&self) -> bool {
        self.aids.iter().any(AidVerdicts::coasting)
    }

    /// A filter's own status, made *degraded* while it is coasting.
    pub fn status(&self, own: u8) -> u8 {
        if own == STATUS_VALID && self.coasting() {
            STATUS_DEGRADED
        } else {
            own
        }
    }

    fn aid_verdict(&mut self, aid: usize, fused: bool, t_ns: u64, filter: &str) {
        let was_coasting = self.aids[aid].coasting();
        self.aids[aid].push(t_ns, fused);
        let name = WATCHED_AIDS[aid].1;
        match (was_coasting, self.aids[aid].coasting()) {
            (false, true) => tracing::warn!(
                filter,
                t_ns,
                "most {name} measurements of the last {:.0} s refused: coasting on the prediction, estimate degraded",
                AID_REFUSED_DEGRADED_NS as f64 * 1e-9
            ),
            (true, false) => tracing::info!(filter, t_ns, "{name} measurements are fused again: no longer coasting"),
            _ => {}
        }
    }

    /// A sample refused before fusion.
    pub fn refuse(&mut self, record: Innovation, out: &mut Vec<Innovation>) {
        self.rejected += 1;
        out.push(record);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 4 Hz fixes, `verdict(k)` deciding fix k.
    fn verdicts(fixes: u64, verdict: impl Fn(u64) -> bool) -> AidVerdicts {
        let mut v = AidVerdicts::default();
        for k in 0..fixes {
            v.push(k * 250_000_000, verdict(k));
        }
        v
    }

    /// A name read back (a flag, a log's metadata) is the value it was written from.
    #[test]
    fn filter_and_aiding_names_are_their_flag_values() {
        use clap::ValueEnum;
        for f in FilterKind::value_variants() {
            assert_eq!(f.to_possible_value().expect("a flag value").get_name(), f.name());
            assert_eq!(f.name().parse::<FilterKind>(), Ok(*f));
        }
        for a in AidingSet::value_variants() {
            assert_eq!(a.to_possible_value().expect("a flag value").get_name(), a.name());
            assert_eq!(a.name().parse::<AidingSet>(), Ok(*a));
        }
        assert_eq!(
            "kalman".parse::<FilterKind>().map_err(|e| e.to_string()),
            Err("unknown filter `kalman` (known: fsvd, fsvd-pe, fsvd-pe-mass, ins, exvd, emvd, navbus)".to_string())
        );
    }

    #[test]
    fn an_aid_is_coasting_only_when_most_of_5_s_of_it_is_refused() {
        assert!(verdicts(40, |k| k < 20).coasting(), "the last 5 s all refused");
        assert!(verdicts(40, |k| k < 20 || k % 3 == 0).coasting(), "two thirds refused");
        assert!(
            !verdicts(40, |k| k < 20 || k % 2 == 0).coasting(),
            "half refused is not most"
        );
        assert!(!verdicts(40, |k| k % 10 != 0).coasting(), "an occasional refusal");
        assert!(!verdicts(1, |_| false).coasting(), "one refused fix, then silence");
        assert!(!verdicts(12, |_| false).coasting(), "refusals spanning under 4 s");
        assert!(!verdicts(0, |_| true).coasting(), "nothing heard");
    }
}
