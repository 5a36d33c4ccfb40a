//! What a replay publishes, tick by tick, from a recorded log (docs/design.md, "Uses"): the inputs
//! of the estimators (motor commands, sensors) and what evaluates them (truth, the truth's
//! sensor errors, a reference), never the recorded estimates. Knows nothing of the bus: the
//! replayer process walks the plan and publishes it.

use super::{logged_filters, LoggedMessage, McapLog, MetadataRecord, ReadError};
use crate::config::{clip, QUOTE_CHARS};
use crate::messages::topics::{self, AnyMessage};
use crate::messages::READABLE_CONTRACT_VERSIONS;
use crate::messages::TICK_NS;
use std::collections::BTreeMap;

/// Topics a replay republishes, in the order the recording's own producers publish them
/// within a tick; each with the one message type the contract gives it.
pub const REPLAYED_TOPICS: [(&str, &str); 11] = [
    (topics::TRUTH_STATE, "fsvd_msgs/TruthState"),
    (topics::TRUTH_IMU_ERROR, "fsvd_msgs/TruthImuError"),
    (topics::TRUTH_BARO_ERROR, "fsvd_msgs/TruthBaroError"),
    (topics::REFERENCE_STATE, "fsvd_msgs/ReferenceState"),
    (topics::IMU, "fsvd_msgs/Imu"),
    (topics::MOTOR_SPEED, "fsvd_msgs/MotorSpeed"),
    (topics::BARO, "fsvd_msgs/Baro"),
    (topics::MAG, "fsvd_msgs/Mag"),
    (topics::GPS, "fsvd_msgs/Gps"),
    (topics::ODOMETER, "fsvd_msgs/Odometer"),
    (topics::MOTOR_COMMAND, "fsvd_msgs/MotorCommand"),
];

/// What the estimators and the recorder wrote, which a replay makes anew.
fn is_output(topic: &str) -> bool {
    topic.starts_with("/estimate/")
        || topic.starts_with("/innovation/")
        || topic.starts_with("/health/")
        || topic == topics::CLOCK
        || topic == topics::ACK
}

/// What was published within the live estimator's grace after a tick was there when that
/// tick was estimated.
const LIVE_GRACE_NS: u64 = (crate::runtime::clock::DEFAULT_GRACE_MS * 1e6) as u64;

/// The windows a replay withholds samples in (`--gnss-outage`, `--aid-outage`).
pub use crate::config::{Outage, OutageError};

/// What a replay withholds: the fixes of `gnss` ([start, end]), the fixes and barometer
/// samples of `aids` ([start, end)), each valid in its window from the log's start.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Withheld {
    pub gnss: Option<Outage>,
    pub aids: Option<Outage>,
}

/// The recorded inputs by the tick that publishes them.
#[derive(Debug)]
pub struct ReplayPlan {
    /// `(t_k, index into REPLAYED_TOPICS, message)`, in tick order, and within a tick in the
    /// order the topics are listed (the canonical order the recording's producers kept).
    pub messages: Vec<(u64, usize, AnyMessage)>,
    /// The last tick with input: the replay runs 0 ..= last_tick_ns.
    pub last_tick_ns: u64,
    /// Filters the log holds estimates of.
    pub recorded_filters: Vec<String>,
    /// Messages per replayed topic (index as in REPLAYED_TOPICS).
    pub counts: [u64; REPLAYED_TOPICS.len()],
    /// One line per thing the replay left out or could not trust, saying what and where.
    pub warnings: Vec<String>,
    /// The run's metadata record of the log (empty when it has none).
    pub metadata: MetadataRecord,
}

impl ReplayPlan {
    /// Reads `log` and plans its replay. A message or a channel that cannot be decoded is
    /// left out with a warning per topic, a chunk that cannot be read is skipped, a damaged
    /// file is replayed up to the damage (with a warning); a log of a contract version this one
    /// does not read (`READABLE_CONTRACT_VERSIONS`) is refused.
    pub fn from_log(log: &McapLog, withheld: Withheld) -> Result<Self, ReadError> {
        let contents = log.read();
        let metadata = contents.run_metadata().cloned().unwrap_or_default();
        if let Some(version) = metadata.get("contract_version") {
            if !version
                .parse::<u32>()
                .is_ok_and(|v| READABLE_CONTRACT_VERSIONS.contains(&v))
            {
                return Err(ReadError::Contract {
                    path: log.path().to_path_buf(),
                    found: version.clone(),
                });
            }
        }
        let mut plan = Self::from_messages(&contents.messages, withheld);
        plan.metadata = metadata;
        let mut warnings = contents.warnings();
        for (topic, (schema, n)) in &contents.foreign {
            warnings.push(format!(
                "topic {} carries `{}` ({n} messages), a schema outside the contract: not replayed",
                clip(topic, QUOTE_CHARS),
                clip(schema, QUOTE_CHARS)
            ));
        }
        warnings.append(&mut plan.warnings);
        if let Some(e) = &contents.damage {
            // Everything before the damage is whole: replay it, and say where it ends.
            warnings.push(format!(
                "{e}; replaying the {} messages before it (to t = {:.2} s)",
                contents.messages.len(),
                plan.last_tick_ns as f64 * 1e-9
            ));
        }
        plan.warnings = warnings;
        Ok(plan)
    }

    /// Plans the replay of messages in file order.
    pub fn from_messages(messages: &[LoggedMessage], withheld: Withheld) -> Self {
        let start_ns = messages.iter().map(|m| m.log_time_ns).min().unwrap_or(0);
        let mut warnings = Vec::new();
        let mut unknown: BTreeMap<&str, u64> = BTreeMap::new();
        let mut mistyped: BTreeMap<&str, (u64, &'static str)> = BTreeMap::new();
        let mut backwards: BTreeMap<usize, (u64, u64)> = BTreeMap::new();
        let mut last_valid: [Option<u64>; REPLAYED_TOPICS.len()] = [None; REPLAYED_TOPICS.len()];
        let mut counts = [0; REPLAYED_TOPICS.len()];
        // GPS samples of the GNSS outage; GPS and barometer samples of the aid outage.
        let (mut gnss_withheld, mut aids_withheld) = (0, [0, 0]);
        let mut planned = Vec::new();
        for m in messages {
            let Some(index) = REPLAYED_TOPICS.iter().position(|(t, _)| *t == m.topic) else {
                if !is_output(&m.topic) {
                    *unknown.entry(&m.topic).or_default() += 1;
                }
                continue;
            };
            if m.message.schema_name() != REPLAYED_TOPICS[index].1 {
                mistyped.entry(&m.topic).or_insert((0, m.message.schema_name())).0 += 1;
                continue;
            }
            // A time that runs backwards on a topic cannot be fused in order: left out, counted.
            let t_valid = m.message.t_valid_ns();
            if last_valid[index].is_some_and(|last| t_valid < last) {
                backwards.entry(index).or_insert((0, t_valid)).0 += 1;
                continue;
            }
            last_valid[index] = Some(t_valid);
            let since_start_ns = t_valid.saturating_sub(start_ns);
            if let (Some(o), AnyMessage::Gps(_)) = (withheld.gnss, &m.message) {
                let t_s = since_start_ns as f64 * 1e-9;
                if t_s >= o.start_s && t_s <= o.end_s {
                    gnss_withheld += 1;
                    continue;
                }
            }
            let aid = match m.message {
                AnyMessage::Gps(_) => Some(0),
                AnyMessage::Baro(_) => Some(1),
                _ => None,
            };
            if let Some(aid) = aid.filter(|_| withheld.aids.is_some_and(|o| o.withholds_aid(since_start_ns))) {
                aids_withheld[aid] += 1;
                continue;
            }
            // Available from its publication time (its log time where a writer left that 0):
            // live, the estimator of tick t_k takes what was published by t_k + its grace, so
            // the replay publishes it at that tick. A stepped log's times are its ticks already.
            let available = match m.message.t_pub_ns() {
                0 => m.log_time_ns,
                t_pub => t_pub,
            };
            let t_k = available
                .saturating_sub(start_ns)
                .saturating_sub(LIVE_GRACE_NS)
                .div_ceil(TICK_NS)
                * TICK_NS;
            counts[index] += 1;
            planned.push((t_k, index, m.message));
        }
        for (topic, n) in unknown {
            warnings.push(format!(
                "topic {} ({n} messages) is not one the replay knows: not replayed",
                clip(topic, QUOTE_CHARS)
            ));
        }
        for (topic, (n, schema)) in mistyped {
            warnings.push(format!(
                "topic {} carries {schema} ({n} messages), not its contract type: not replayed",
                clip(topic, QUOTE_CHARS)
            ));
        }
        for (index, (n, first)) in backwards {
            warnings.push(format!(
                "topic {}: time runs backwards {n} times (first at t_valid = {:.3} s): those samples left out",
                REPLAYED_TOPICS[index].0,
                first as f64 * 1e-9
            ));
        }
        if let Some(o) = withheld.gnss {
            warnings.push(format!(
                "GNSS outage {}–{} s: {gnss_withheld} GPS samples withheld",
                o.start_s, o.end_s
            ));
        }
        if let Some(o) = withheld.aids {
            warnings.push(format!(
                "aid outage {}–{} s: {} GPS and {} barometer samples withheld",
                o.start_s, o.end_s, aids_withheld[0], aids_withheld[1]
            ));
        }
        // Stable: within a tick, file order per topic and the canonical topic order.
        planned.sort_by_key(|&(t_k, index, _)| (t_k, index));
        // A command is valid from the tick after the one that sends it: the last one does
        // not lengthen the run.
        let last_tick_ns = planned
            .iter()
            .rev()
            .find(|p| !matches!(p.2, AnyMessage::MotorCommand(_)))
            .or(planned.last())
            .map(|p| p.0)
            .unwrap_or(0);
        Self {
            last_tick_ns,
            messages: planned,
            recorded_filters: logged_filters(messages),
            counts,
            warnings,
            metadata: MetadataRecord::new(),
        }
    }

    /// Messages of tick `t_k`, given a cursor that walks the plan once.
    pub fn tick<'a>(&'a self, cursor: &mut usize, t_k: u64) -> &'a [(u64, usize, AnyMessage)] {
        let start = *cursor;
        while *cursor < self.messages.len() && self.messages[*cursor].0 <= t_k {
            *cursor += 1;
        }
        &self.messages[start..*cursor]
    }

    pub fn has(&self, topic: &str) -> bool {
        REPLAYED_TOPICS
            .iter()
            .position(|(t, _)| *t == topic)
            .is_some_and(|i| self.counts[i] > 0)
    }
}
