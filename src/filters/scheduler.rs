//! The tick scheduler (docs/design.md, "Clocks"): samples are fused in the canonical order
//! (t_valid, sensor rank, seq), never in order of arrival; the filter predicts to each sample's
//! time, fuses it, and at the end predicts to the tick. The offline run, the bus estimator and
//! replay all drive their filters through this one piece, so they give the same bits.

use super::ekf::refused;
use super::Filter;
use crate::messages::topics::AnyMessage;
use crate::messages::{Estimate, Innovation, VERDICT_REJECTED_LATE};

#[derive(Default, Clone)]
pub struct TickScheduler {
    pending: Vec<AnyMessage>,
    /// The samples of the tick being fused, kept so that a tick reuses its capacity.
    due: Vec<AnyMessage>,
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
        let due = &mut self.due;
        due.clear();
        self.pending.retain(|m| {
            if m.t_valid_ns() <= t_k_ns {
                due.push(*m);
                false
            } else {
                true
            }
        });
        due.sort_by_key(|m| (m.t_valid_ns(), m.sensor_rank(), m.seq()));
        for sample in due.iter() {
            filter.predict_to(sample.t_valid_ns());
            filter.fuse(sample, out);
        }
        filter.predict_to(t_k_ns);
        self.fused_until_ns = Some(t_k_ns);
        filter.estimate()
    }
}
