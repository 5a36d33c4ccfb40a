//! Which inputs a wall-clock tick waits for. An estimate is worth most the moment its inputs are
//! in, so the estimator ticks when every input due at t_k has delivered its sample, and at the
//! grace deadline at the latest. An input is due at t_k when its period divides t_k and it is
//! alive (it delivered a sample within its last two periods): a sensor that falls silent or
//! runs slower than its period holds a tick until the grace deadline at most, never longer.
//! The period starts as the configuration's and becomes the shortest interval the input is seen
//! to keep, so a peer faster than the configuration is waited for too.

use super::clock::TICK_NS;

#[derive(Debug, Clone, Copy)]
struct Input {
    /// None: no known rate (motor commands, stamped a tick ahead, are in before their tick).
    period_ns: Option<u64>,
    latest_ns: Option<u64>,
}

#[derive(Debug, Clone, Default)]
pub struct DueInputs {
    inputs: Vec<Input>,
}

impl DueInputs {
    /// One entry per input, with its configured period (None: it never holds a tick).
    pub fn new(periods_ns: impl IntoIterator<Item = Option<u64>>) -> Self {
        Self {
            inputs: periods_ns
                .into_iter()
                .map(|period_ns| Input {
                    period_ns: period_ns.filter(|p| *p > 0),
                    latest_ns: None,
                })
                .collect(),
        }
    }

    /// Input `i` delivered a sample valid at `t_valid_ns`.
    pub fn arrived(&mut self, i: usize, t_valid_ns: u64) {
        let Some(input) = self.inputs.get_mut(i) else { return };
        if let (Some(period), Some(latest)) = (input.period_ns, input.latest_ns) {
            if t_valid_ns > latest {
                // Off the tick grid (an irregular sensor), it is due at every tick.
                let gap = t_valid_ns - latest;
                let seen = if gap.is_multiple_of(TICK_NS) { gap } else { TICK_NS };
                input.period_ns = Some(period.min(seen));
            }
        }
        input.latest_ns = Some(input.latest_ns.map_or(t_valid_ns, |l| l.max(t_valid_ns)));
    }

    fn due(input: &Input, t_k: u64) -> bool {
        match (input.period_ns, input.latest_ns) {
            (Some(period), Some(latest)) => {
                t_k.is_multiple_of(period) && latest < t_k && latest.saturating_add(2 * period) >= t_k
            }
            _ => false,
        }
    }

    /// Whether every input due at `t_k` has delivered its sample.
    pub fn complete(&self, t_k: u64) -> bool {
        !self.inputs.iter().any(|input| Self::due(input, t_k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_tick_waits_for_the_inputs_due_at_it_and_no_others() {
        // An IMU every tick, a magnetometer every 5, commands with no rate.
        let mut due = DueInputs::new([Some(10 * MS), Some(50 * MS), None]);
        assert!(due.complete(0), "nothing has been heard of yet");
        due.arrived(0, 0);
        due.arrived(1, 0);
        assert!(!due.complete(10 * MS), "the IMU's sample for 10 ms");
        due.arrived(0, 10 * MS);
        assert!(due.complete(10 * MS), "the magnetometer is not due at 10 ms");
        for k in 2..=5 {
            due.arrived(0, k * 10 * MS);
        }
        assert!(!due.complete(50 * MS), "the magnetometer is due at 50 ms");
        due.arrived(1, 50 * MS);
        assert!(due.complete(50 * MS));
        due.arrived(2, 60 * MS);
        assert!(!due.complete(60 * MS), "a command never completes a tick's IMU");
    }

    #[test]
    fn a_silent_input_stops_holding_ticks_and_a_faster_one_is_learnt() {
        let mut due = DueInputs::new([Some(10 * MS), Some(50 * MS)]);
        due.arrived(0, 0);
        assert!(!due.complete(10 * MS) && !due.complete(20 * MS));
        assert!(due.complete(30 * MS), "silent for two periods: no longer waited for");
        // Configured at 20 Hz, seen at 100 Hz: due at every tick from then on.
        due.arrived(1, 100 * MS);
        due.arrived(1, 110 * MS);
        assert!(!due.complete(120 * MS));
        due.arrived(1, 120 * MS);
        assert!(due.complete(120 * MS), "the IMU, silent since 0 ms, holds nothing");
    }
}
