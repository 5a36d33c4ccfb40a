//! Evaluation (docs/design.md, "Evaluation"): errors against truth per time step in the n
//! frame, NEES per 3-D block, statistics over runs and over the window. Monte Carlo and `fsvd
//! eval` share it.

pub mod exact;
pub mod ground;
pub mod log;
pub mod montecarlo;
pub mod plots;
pub mod report;
pub mod shard;
pub mod stats;
pub mod tracking;

use crate::messages::topics::Sink;
use crate::messages::topics::{self, AnyMessage};
use crate::messages::{Estimate, TruthImuError, TruthState};
use crate::models::rotation::{from_wxyz, log_map};
use nalgebra::{Matrix3, Vector3, Vector4};

/// One filter's errors at one time step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepErrors {
    pub pos_m: f64,
    pub vel_mps: f64,
    pub att_deg: f64,
    /// ‖q − q̂‖ with both quaternions taken with w ≥ 0 (eq. 5.4).
    pub quat: f64,
    pub ba_mps2: f64,
    pub bw_radps: f64,
    pub nees_pos: f64,
    pub nees_vel: f64,
    pub nees_att: f64,
    /// The filter's own σ of the same norms: √trace of the block.
    pub sigma_pos_m: f64,
    pub sigma_vel_mps: f64,
    pub sigma_att_deg: f64,
    pub sigma_ba_mps2: f64,
    pub sigma_bw_radps: f64,
    /// |C_T0 estimate − truth| over the truth, %, and the filter's own σ of it (NaN for a
    /// filter that does not estimate it, or a run whose truth is not known).
    pub ct0_pct: f64,
    pub sigma_ct0_pct: f64,
    /// The same for k_T.
    pub kt_pct: f64,
    pub sigma_kt_pct: f64,
    /// The same for the mass.
    pub mass_pct: f64,
    pub sigma_mass_pct: f64,
}

impl StepErrors {
    /// A step with nothing to score: every metric NaN, so it counts in no statistic.
    pub fn unscored() -> Self {
        let n = f64::NAN;
        Self {
            pos_m: n,
            vel_mps: n,
            att_deg: n,
            quat: n,
            ba_mps2: n,
            bw_radps: n,
            nees_pos: n,
            nees_vel: n,
            nees_att: n,
            sigma_pos_m: n,
            sigma_vel_mps: n,
            sigma_att_deg: n,
            sigma_ba_mps2: n,
            sigma_bw_radps: n,
            ct0_pct: n,
            sigma_ct0_pct: n,
            kt_pct: n,
            sigma_kt_pct: n,
            mass_pct: n,
            sigma_mass_pct: n,
        }
    }
}

/// A metric's name and accessor.
pub type Metric = (&'static str, fn(&StepErrors) -> f64);

/// Names and accessors of every metric, for CSV columns and aggregation.
pub const METRICS: [Metric; 20] = [
    ("pos_err_m", |e| e.pos_m),
    ("vel_err_mps", |e| e.vel_mps),
    ("att_err_deg", |e| e.att_deg),
    ("quat_err", |e| e.quat),
    ("ba_err_mps2", |e| e.ba_mps2),
    ("bw_err_radps", |e| e.bw_radps),
    ("nees_pos", |e| e.nees_pos),
    ("nees_vel", |e| e.nees_vel),
    ("nees_att", |e| e.nees_att),
    ("sigma_pos_m", |e| e.sigma_pos_m),
    ("sigma_vel_mps", |e| e.sigma_vel_mps),
    ("sigma_att_deg", |e| e.sigma_att_deg),
    ("sigma_ba_mps2", |e| e.sigma_ba_mps2),
    ("sigma_bw_radps", |e| e.sigma_bw_radps),
    ("ct0_err_pct", |e| e.ct0_pct),
    ("sigma_ct0_pct", |e| e.sigma_ct0_pct),
    ("kt_err_pct", |e| e.kt_pct),
    ("sigma_kt_pct", |e| e.sigma_kt_pct),
    ("mass_err_pct", |e| e.mass_pct),
    ("sigma_mass_pct", |e| e.sigma_mass_pct),
];

fn sym(u: &[f64; 6]) -> Matrix3<f64> {
    Matrix3::new(u[0], u[1], u[2], u[1], u[3], u[4], u[2], u[4], u[5])
}

/// e ᵀ P⁻¹ e; NaN when P is not positive definite.
pub fn nees(e: &Vector3<f64>, p: &Matrix3<f64>) -> f64 {
    match p.cholesky() {
        Some(c) => e.dot(&c.solve(e)),
        None => f64::NAN,
    }
}

fn wxyz_positive(q: [f64; 4]) -> Vector4<f64> {
    let s = if q[0] < 0.0 { -1.0 } else { 1.0 };
    Vector4::new(q[0], q[1], q[2], q[3]) * s
}

/// The errors of `est` against the truth valid at the same time.
pub fn step_errors(est: &Estimate, truth: &TruthState, imu_error: Option<&TruthImuError>) -> StepErrors {
    let dp = Vector3::from(truth.p_n_m) - Vector3::from(est.p_n_m);
    let dv = Vector3::from(truth.v_n_mps) - Vector3::from(est.v_n_mps);
    let q_true = from_wxyz(truth.q_nb);
    let q_est = from_wxyz(est.q_nb);
    // Body-side attitude error δθ = Log(q̂⁻¹ ⊗ q), the convention of the published covariance.
    let dtheta = log_map(&(q_est.inverse() * q_true));
    let (p_pos, p_vel, p_att) = (sym(&est.cov_p_n), sym(&est.cov_v_n), sym(&est.cov_att));
    let (ba, bw) = match imu_error {
        Some(t) => (
            (Vector3::from(t.accel_bias_b_mps2) - Vector3::from(est.accel_bias_b_mps2)).norm(),
            (Vector3::from(t.gyro_bias_b_radps) - Vector3::from(est.gyro_bias_b_radps)).norm(),
        ),
        None => (f64::NAN, f64::NAN),
    };
    let sum3 = |v: [f64; 3]| (v[0] + v[1] + v[2]).sqrt();
    StepErrors {
        pos_m: dp.norm(),
        vel_mps: dv.norm(),
        att_deg: dtheta.norm().to_degrees(),
        quat: (wxyz_positive(truth.q_nb) - wxyz_positive(est.q_nb)).norm(),
        ba_mps2: ba,
        bw_radps: bw,
        nees_pos: nees(&dp, &p_pos),
        nees_vel: nees(&dv, &p_vel),
        nees_att: nees(&dtheta, &p_att),
        sigma_pos_m: p_pos.trace().sqrt(),
        sigma_vel_mps: p_vel.trace().sqrt(),
        sigma_att_deg: p_att.trace().sqrt().to_degrees(),
        sigma_ba_mps2: sum3(est.var_accel_bias),
        sigma_bw_radps: sum3(est.var_gyro_bias),
        ..StepErrors::unscored()
    }
}

/// The truth's value of the parameters a filter may estimate (`Estimate::param_id`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthParameters {
    pub ct0: f64,
    pub kt: f64,
    pub mass: f64,
}

/// An estimated parameter's |error| and σ in % of the truth's value; NaN when `est` does not
/// carry `id`.
fn parameter_error_pct(est: &Estimate, id: u16, truth: f64) -> (f64, f64) {
    match est.param_id.iter().position(|&p| p == id) {
        Some(i) => (
            100.0 * ((est.param_value[i] - truth) / truth).abs(),
            100.0 * est.param_var[i].sqrt() / truth.abs(),
        ),
        None => (f64::NAN, f64::NAN),
    }
}

/// `errors` with the estimated model parameters' errors filled in.
fn with_parameter_errors(errors: StepErrors, est: &Estimate, truth: &TruthParameters) -> StepErrors {
    use crate::messages::param;
    let (ct0_pct, sigma_ct0_pct) = parameter_error_pct(est, param::THRUST_COEFF_CT0, truth.ct0);
    let (kt_pct, sigma_kt_pct) = parameter_error_pct(est, param::TORQUE_COEFF_KT, truth.kt);
    let (mass_pct, sigma_mass_pct) = parameter_error_pct(est, param::MASS, truth.mass);
    StepErrors {
        ct0_pct,
        sigma_ct0_pct,
        kt_pct,
        sigma_kt_pct,
        mass_pct,
        sigma_mass_pct,
        ..errors
    }
}

/// Seconds a landing must have been away before the next counts as a touch-down (a hop on
/// the feet is part of the touch-down it follows).
pub const TOUCHDOWN_AWAY_S: f64 = 1.0;
/// The span after each touch-down, s, over which a filter must stand still with the truth:
/// the first second is the landing's own transient.
pub const STANDING_SPAN_S: [f64; 2] = [1.0, 10.0];

/// How a filter stood after the truth's touch-downs: over `STANDING_SPAN_S` after each,
/// while the truth stays on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Standing {
    /// Ticks scored, and how many of them the filter did not say *valid*.
    pub ticks: usize,
    pub not_valid_ticks: usize,
    /// The largest velocity error, m/s (NaN while nothing was scored).
    pub vel_err_max_mps: f64,
}

impl Default for Standing {
    fn default() -> Self {
        Self {
            ticks: 0,
            not_valid_ticks: 0,
            vel_err_max_mps: f64::NAN,
        }
    }
}

impl Standing {
    fn score(&mut self, errors: &StepErrors, status: u8) {
        self.ticks += 1;
        self.not_valid_ticks += usize::from(status != crate::messages::STATUS_VALID);
        self.vel_err_max_mps = self.vel_err_max_mps.max(errors.vel_mps);
    }
}

/// The touch-downs of a scenario that lands: the instant a landing is complete, with the
/// demand on the ground and the truth on its feet (whichever comes last: a vehicle that
/// meets the ground early has not landed while its demand still descends).
struct TouchdownDetector {
    cfg: crate::config::RunConfig,
    away_since_ns: Option<u64>,
    last_touchdown_ns: Option<u64>,
    landed: bool,
}

impl TouchdownDetector {
    /// `None` for a car, which does not land.
    fn new(cfg: &crate::config::RunConfig) -> Option<Self> {
        (!cfg.scenario.trajectory.is_car()).then(|| Self {
            cfg: cfg.clone(),
            away_since_ns: None,
            last_touchdown_ns: None,
            landed: false,
        })
    }

    fn observe(&mut self, truth: &TruthState) {
        let demand_down = crate::scenario::reference_at(&self.cfg, truth.t_valid_ns).on_ground_phase;
        self.landed = truth.on_ground != 0 && demand_down;
        if self.landed {
            if let Some(since) = self.away_since_ns.take() {
                if truth.t_valid_ns.saturating_sub(since) as f64 * 1e-9 >= TOUCHDOWN_AWAY_S {
                    self.last_touchdown_ns = Some(truth.t_valid_ns);
                }
            }
        } else if self.away_since_ns.is_none() {
            self.away_since_ns = Some(truth.t_valid_ns);
        }
    }

    /// Whether `t_ns` lies in the standing span of the last touch-down, landed.
    fn standing(&self, t_ns: u64) -> bool {
        self.landed
            && self.last_touchdown_ns.is_some_and(|td| {
                let after_s = t_ns.saturating_sub(td) as f64 * 1e-9;
                t_ns >= td && (STANDING_SPAN_S[0]..=STANDING_SPAN_S[1]).contains(&after_s)
            })
    }
}

/// Evaluates each filter's estimates against the truth valid at the same tick, as a run
/// publishes them (truth and the IMU's true errors come before the tick's estimates).
pub struct TruthEvaluator {
    /// `/estimate/<filter>` per filter, in the order of `errors`.
    estimate_topics: Vec<String>,
    truth: Option<TruthState>,
    imu_error: Option<TruthImuError>,
    /// The truth's propulsion parameters, where the run knows them (simulation).
    parameters: Option<TruthParameters>,
    /// The truth against the demand, where the run has one.
    tracking: Option<tracking::TrackingMonitor>,
    touchdowns: Option<TouchdownDetector>,
    pub errors: Vec<Vec<StepErrors>>,
    /// Per filter, in the order of `errors`: how it stood after the truth's touch-downs.
    pub standing: Vec<Standing>,
}

impl TruthEvaluator {
    pub fn new(filters: &[String]) -> Self {
        Self {
            estimate_topics: filters.iter().map(|f| topics::estimate(f)).collect(),
            truth: None,
            imu_error: None,
            parameters: None,
            tracking: None,
            touchdowns: None,
            errors: vec![Vec::new(); filters.len()],
            standing: vec![Standing::default(); filters.len()],
        }
    }

    /// Also scores the truth against the demand of `cfg`'s scenario, and the filters after
    /// its touch-downs (neither for a car).
    pub fn with_tracking(mut self, cfg: &crate::config::RunConfig) -> Self {
        self.tracking = tracking::TrackingMonitor::new(cfg);
        self.touchdowns = TouchdownDetector::new(cfg);
        self
    }

    /// The tracking figures so far, if scored.
    pub fn tracking(&self) -> Option<tracking::Tracking> {
        self.tracking.as_ref().map(|m| m.result())
    }

    /// Also scores the estimated propulsion parameters against the truth's.
    pub fn with_parameters(mut self, truth: TruthParameters) -> Self {
        self.parameters = Some(truth);
        self
    }

    pub fn observe(&mut self, topic: &str, message: &AnyMessage) {
        match message {
            AnyMessage::TruthState(t) => {
                self.truth = Some(*t);
                if let Some(touchdowns) = self.touchdowns.as_mut() {
                    touchdowns.observe(t);
                }
                if let Some(monitor) = self.tracking.as_mut() {
                    monitor.observe(t);
                }
            }
            AnyMessage::TruthImuError(e) => self.imu_error = Some(*e),
            AnyMessage::Estimate(e) => {
                let filter = self.estimate_topics.iter().position(|t| t == topic);
                if let (Some(i), Some(t)) = (filter, self.truth.filter(|t| t.t_valid_ns == e.t_valid_ns)) {
                    let imu = self.imu_error.filter(|x| x.t_valid_ns == e.t_valid_ns);
                    let mut errors = step_errors(e, &t, imu.as_ref());
                    if let Some(truth) = &self.parameters {
                        errors = with_parameter_errors(errors, e, truth);
                    }
                    if self.touchdowns.as_ref().is_some_and(|d| d.standing(e.t_valid_ns)) {
                        self.standing[i].score(&errors, e.status);
                    }
                    self.errors[i].push(errors);
                }
            }
            _ => {}
        }
    }
}

impl Sink for TruthEvaluator {
    type Error = std::convert::Infallible;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), Self::Error> {
        self.observe(topic, &message);
        Ok(())
    }
}
