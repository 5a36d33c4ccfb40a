//! The tick scheduler (docs/design.md, "Clocks"): samples are fused in the canonical order
//! (t_valid, sensor rank, seq), never in order of arrival; the filter predicts to each sample's
//! time, fuses it, and at the end predicts to the tick. The offline run, the bus estimator and
//! replay all drive their filters through this one piece, so they give the same bits.

use super::ekf::refused;
use super::Filter;
use crate::messages::topics::{AnyMessage, SensorRank};
use crate::messages::{Estimate, Innovation, VERDICT_REJECTED_LATE};

/// A due sample's canonical key and its place in `pending`: the place breaks ties as the
/// stable sort of the samples themselves did, and a sample is never copied to be sorted.
type DueKey = (u64, Option<SensorRank>, u64, usize);

#[derive(Default, Clone)]
pub struct TickScheduler {
    pending: Vec<AnyMessage>,
    /// The keys of the tick's due samples, kept so that a tick reuses their capacity.
    due: Vec<DueKey>,
    /// Everything valid up to here has been fused: an older sample is late.
    fused_until_ns: Option<u64>,
    pub late_samples: u64,
}

impl TickScheduler {
    /// Queues a sample. A sample valid at or before the last tick is late: it is not fused,
    /// and its record says so.
    pub fn push(&mut self, sample: AnyMessage) -> Result<(), Innovation> {
        let Some(rank) = sample.sensor_rank() else {
            return Ok(());
        };
        if self.fused_until_ns.is_some_and(|t| sample.t_valid_ns() <= t) {
            self.late_samples += 1;
            return Err(refused(
                rank as u32,
                sample.t_valid_ns(),
                sample.seq(),
                VERDICT_REJECTED_LATE,
            ));
        }
        self.pending.push(sample);
        Ok(())
    }

    /// Fuses every queued sample valid up to `t_k_ns` in canonical order, predicts to the tick
    /// and returns the estimate valid at it.
    pub fn tick(&mut self, filter: &mut dyn Filter, t_k_ns: u64, out: &mut Vec<Innovation>) -> Estimate {
        self.due.clear();
        for (i, m) in self.pending.iter().enumerate() {
            let t = m.t_valid_ns();
            if t <= t_k_ns {
                self.due.push((t, m.sensor_rank(), m.seq(), i));
            }
        }
        self.due.sort_unstable();
        for &(t, _, _, i) in &self.due {
            filter.predict_to(t);
            filter.fuse(&self.pending[i], out);
        }
        if self.due.len() == self.pending.len() {
            self.pending.clear();
        } else {
            self.pending.retain(|m| m.t_valid_ns() > t_k_ns);
        }
        filter.predict_to(t_k_ns);
        self.fused_until_ns = Some(t_k_ns);
        filter.estimate()
    }
}
