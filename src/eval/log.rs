//! Evaluation of a recorded log (`fsvd launch`'s summary, `fsvd replay`, `fsvd inspect`,
//! `fsvd eval`): what traffic it holds, and every estimate in it against the recorded truth or
//! reference — through the same per-step errors and aggregation as Monte Carlo.

use super::ground::Track;
use super::montecarlo::RunResult;
use super::{step_errors, Standing, StepErrors, TouchdownDetector};
use crate::config::RunConfig;
use crate::messages::topics::AnyMessage;
use crate::messages::TICK_NS;
use crate::messages::{TruthImuError, TruthState};
use crate::recording::LoggedMessage;
use std::collections::{BTreeMap, HashMap};

/// Per-topic traffic of a log.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Traffic {
    pub counts: BTreeMap<String, u64>,
    /// Samples missing from each topic's sequence (every recorded topic has one publisher).
    pub sequence_gaps: BTreeMap<String, u64>,
    /// First and last log time per topic, ns.
    pub span_ns: BTreeMap<String, (u64, u64)>,
    /// The largest step between consecutive log times per topic, ns, and where it starts.
    pub largest_gap_ns: BTreeMap<String, (u64, u64)>,
    pub schemas: BTreeMap<String, &'static str>,
}

impl Traffic {
    pub fn of(messages: &[LoggedMessage]) -> Self {
        let mut t = Self::default();
        let mut next_seq: HashMap<&str, u64> = HashMap::new();
        let mut last_time: HashMap<&str, u64> = HashMap::new();
        for m in messages {
            let topic = m.topic.as_str();
            *t.counts.entry(m.topic.clone()).or_default() += 1;
            t.schemas.entry(m.topic.clone()).or_insert(m.message.schema_name());
            let gaps = t.sequence_gaps.entry(m.topic.clone()).or_default();
            let seq = m.message.seq();
            if let Some(expected) = next_seq.insert(topic, seq + 1) {
                *gaps += seq.saturating_sub(expected);
            }
            let span = t
                .span_ns
                .entry(m.topic.clone())
                .or_insert((m.log_time_ns, m.log_time_ns));
            span.0 = span.0.min(m.log_time_ns);
            span.1 = span.1.max(m.log_time_ns);
            if let Some(previous) = last_time.insert(topic, m.log_time_ns) {
                let step = m.log_time_ns.saturating_sub(previous);
                let largest = t.largest_gap_ns.entry(m.topic.clone()).or_insert((0, previous));
                if step > largest.0 {
                    *largest = (step, previous);
                }
            }
        }
        t
    }

    pub fn total_gaps(&self) -> u64 {
        self.sequence_gaps.values().sum()
    }
}

/// What estimates are scored against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Against {
    /// The simulator's truth (`/truth/state`), with the IMU's true errors for bias errors.
    Truth,
    /// A recorded reference solution (`/reference/state`): position, velocity, attitude.
    Reference,
}

impl Against {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Truth => "truth",
            Self::Reference => "reference",
        }
    }
}

/// The truth, or the reference as a truth state (pose and velocity; a reference has no rates
/// or sensor errors), in time order, interpolated across gaps up to `max_gap_ns`.
pub fn track_of(messages: &[LoggedMessage], against: Against, max_gap_ns: u64) -> Track {
    Track::new(
        messages
            .iter()
            .filter_map(|m| match (against, m.message) {
                (Against::Truth, AnyMessage::TruthState(t)) => Some(t),
                (Against::Reference, AnyMessage::ReferenceState(r)) => Some(TruthState {
                    t_valid_ns: r.t_valid_ns,
                    p_n_m: r.p_n_m,
                    v_n_mps: r.v_n_mps,
                    q_nb: r.q_nb,
                    ..Default::default()
                }),
                _ => None,
            })
            .collect(),
    )
    .with_max_gap(max_gap_ns)
}

/// What estimates are scored against, by tick: the truth's own samples, or a recorded
/// reference — which keeps its own times (20 Hz, jittered, on the comma2k19 drive) —
/// interpolated onto the ticks (`Track::on_ticks`) across gaps up to `max_gap_ns`.
pub fn scored_against(messages: &[LoggedMessage], against: Against, max_gap_ns: u64) -> HashMap<u64, TruthState> {
    scored_on(&track_of(messages, against, max_gap_ns), against)
}

/// `scored_against` for a track already read (`track_of`).
pub fn scored_on(track: &Track, against: Against) -> HashMap<u64, TruthState> {
    match against {
        Against::Truth => track.states().iter().map(|t| (t.t_valid_ns, *t)).collect(),
        Against::Reference => track.on_ticks(),
    }
}

/// Every estimate of `filters` against `truth` (as `scored_against` gives it) at the same
/// time; an estimate with no such record is not scored. Scored against the truth, each
/// filter's standing after the touch-downs of `cfg`'s scenario too.
pub fn errors_against(
    cfg: &RunConfig,
    messages: &[LoggedMessage],
    filters: &[String],
    truth: &HashMap<u64, TruthState>,
    against: Against,
) -> RunResult {
    let mut imu_error: HashMap<u64, TruthImuError> = HashMap::new();
    if against == Against::Truth {
        for m in messages {
            if let AnyMessage::TruthImuError(e) = m.message {
                imu_error.insert(e.t_valid_ns, e);
            }
        }
    }
    // Indexed by tick, as Monte Carlo aggregates them: a tick without a scored estimate
    // (no estimate, or nothing to score it against) stays NaN and counts nowhere.
    let mut errors: Vec<Vec<StepErrors>> = vec![Vec::new(); filters.len()];
    let mut standing = vec![Standing::default(); filters.len()];
    let mut touchdowns = TouchdownDetector::new(cfg).filter(|_| against == Against::Truth);
    for m in messages {
        if let (AnyMessage::TruthState(t), Some(touchdowns)) = (&m.message, touchdowns.as_mut()) {
            touchdowns.observe(t);
        }
        let AnyMessage::Estimate(e) = m.message else { continue };
        let filter = m.topic.strip_prefix("/estimate/");
        let Some(i) = filters.iter().position(|f| Some(f.as_str()) == filter) else {
            continue;
        };
        if let Some(t) = truth.get(&e.t_valid_ns) {
            let k = (e.t_valid_ns / TICK_NS) as usize;
            if errors[i].len() <= k {
                errors[i].resize(k + 1, StepErrors::unscored());
            }
            errors[i][k] = step_errors(&e, t, imu_error.get(&e.t_valid_ns));
            if touchdowns.as_ref().is_some_and(|d| d.standing(e.t_valid_ns)) {
                standing[i].score(&errors[i][k], e.status);
            }
        }
    }
    RunResult {
        errors,
        standing,
        // The estimators' tick times stay in their processes and their health topics.
        tick_cpu_ns: vec![Vec::new(); filters.len()],
        tracking: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;

    /// `name` is the flag value it is given by.
    #[test]
    fn against_names_are_their_flag_values() {
        for a in Against::value_variants() {
            assert_eq!(a.to_possible_value().expect("a flag value").get_name(), a.name());
            assert_eq!(serde_json::json!(a), a.name());
        }
    }
}
