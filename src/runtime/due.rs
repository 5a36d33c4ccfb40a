//! Which inputs a wall-clock tick waits for. An estimate is worth most the moment its inputs are
//! in, so the estimator ticks when every input due at t_k has delivered its sample, and at the
//! grace deadline at the latest. An input is due at t_k when a sample is expected in
//! (t_{k−1}, t_k] on the grid of its period from its latest sample, and it is alive (it
//! delivered a sample within two periods, or two ticks for one faster than the grid): a sensor
//! that falls silent or runs slower than its period holds a tick until the grace deadline at
//! most, never longer. This
//! holds at any rate — a 250 Hz IMU's sample at 8 ms is waited for at the 10 ms tick, a 3 Hz
//! receiver's fixes only at the ticks they fall before. The period starts as the configuration's
//! and becomes the shortest interval the input is seen to keep, so a faster or jittering peer is
//! waited for until the sample after the tick is in rather than lost as late.

use crate::messages::TICK_NS;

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
                input.period_ns = Some(period.min(t_valid_ns - latest));
            }
        }
        input.latest_ns = Some(input.latest_ns.map_or(t_valid_ns, |l| l.max(t_valid_ns)));
    }

    fn due(input: &Input, t_k: u64) -> bool {
        match (input.period_ns, input.latest_ns) {
            (Some(period), Some(latest)) => {
                // A sample is expected in (t_k − 1 tick, t_k] on the grid its latest sets.
                let since = t_k.saturating_sub(latest);
                since >= period && since % period < TICK_NS && since <= 2 * period.max(TICK_NS)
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

    #[test]
    fn an_input_off_the_tick_grid_is_waited_for_at_the_ticks_its_samples_fall_before() {
        // A 250 Hz IMU: at the 10 ms tick the sample at 8 ms is due, the one at 12 ms is not.
        let mut due = DueInputs::new([Some(4 * MS)]);
        for t in [0, 4] {
            due.arrived(0, t * MS);
        }
        assert!(!due.complete(10 * MS), "the 8 ms sample");
        due.arrived(0, 8 * MS);
        assert!(due.complete(10 * MS));
        // A 3 Hz receiver, stamped at the truth's steps: due only at the tick after each fix.
        let mut due = DueInputs::new([Some(333_333_333)]);
        due.arrived(0, 0);
        due.arrived(0, 334 * MS);
        assert!(due.complete(660 * MS) && due.complete(650 * MS));
        assert!(!due.complete(670 * MS), "the fix at 668 ms");
        due.arrived(0, 668 * MS);
        assert!(due.complete(670 * MS) && due.complete(990 * MS));
        // Intervals jittering 4-6 ms: the shortest seen is its period, so the tick waits for
        // the sample after it rather than leave one that falls before it to come in late.
        let mut due = DueInputs::new([Some(5 * MS)]);
        for t in [0, 6, 10] {
            due.arrived(0, t * MS);
        }
        assert!(due.complete(10 * MS));
        assert!(!due.complete(20 * MS), "the sample after 10 ms may be valid at 14 ms");
        due.arrived(0, 15 * MS);
        assert!(
            !due.complete(20 * MS),
            "nor is the 4 ms period past: one may come at 19 ms"
        );
        due.arrived(0, 21 * MS);
        assert!(due.complete(20 * MS));
    }
}
