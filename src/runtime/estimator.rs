//! The estimator's core, the same in the live daemon, replay, the offline run and Monte Carlo:
//! a filter behind its tick scheduler, the per-topic stamping of what it publishes, and the
//! thread CPU time its ticks take.

use crate::filters::scheduler::TickScheduler;
use crate::filters::Filter;
use crate::messages::topics::{self, AnyMessage};
use crate::messages::{Estimate, Innovation};
use std::collections::HashMap;

/// Hands out per-topic sequence numbers and stamps publication times.
#[derive(Default)]
pub struct Publisher {
    seq: HashMap<String, u64>,
}

impl Publisher {
    /// Stamps `msg` with its publication time and the topic's next sequence number.
    pub fn stamp(&mut self, topic: &str, msg: &mut AnyMessage, t_pub_ns: u64) {
        // Look up before inserting: no allocation per message once a topic is known.
        let seq = match self.seq.get_mut(topic) {
            Some(seq) => seq,
            None => self.seq.entry(topic.to_string()).or_insert(0),
        };
        msg.set_publication(t_pub_ns, *seq);
        *seq += 1;
    }
}

/// A filter with its scheduler and topics, as every run drives it.
pub struct Estimator {
    pub filter: Box<dyn Filter>,
    scheduler: TickScheduler,
    estimate_topic: String,
    innovation_topic: String,
    pub last_estimate: Option<Estimate>,
    /// Thread CPU time of each tick's fusion, ns — kept for a run's statistics; a daemon that
    /// runs for hours turns it off (`keep_tick_cpu`), or it would grow without bound.
    pub tick_cpu_ns: Vec<u64>,
    pub keep_tick_cpu: bool,
    records: Vec<Innovation>,
}

impl Estimator {
    pub fn new(filter: Box<dyn Filter>) -> Self {
        let name = filter.name();
        Self {
            estimate_topic: topics::estimate(name),
            innovation_topic: topics::innovation(name),
            filter,
            scheduler: TickScheduler::default(),
            last_estimate: None,
            tick_cpu_ns: Vec::new(),
            keep_tick_cpu: true,
            records: Vec::new(),
        }
    }

    /// Samples that came after the filter had fused past their time, so far.
    pub fn late_samples(&self) -> u64 {
        self.scheduler.late_samples
    }

    /// Offers a sample or command to the filter's scheduler; one older than what the filter
    /// has fused becomes an innovation record, published with the next tick's.
    pub fn offer(&mut self, msg: AnyMessage) {
        if let Err(late) = self.scheduler.push(msg) {
            self.records.push(late);
        }
    }

    /// Fuses everything valid up to t_k in canonical order and hands `emit` the innovation
    /// records, then the estimate, in the order they are published.
    pub fn tick<E>(&mut self, t_k: u64, mut emit: impl FnMut(&str, AnyMessage) -> Result<(), E>) -> Result<(), E> {
        let start = self.keep_tick_cpu.then(thread_cpu_ns);
        let estimate = self.scheduler.tick(self.filter.as_mut(), t_k, &mut self.records);
        if let Some(start) = start {
            self.tick_cpu_ns.push(thread_cpu_ns().saturating_sub(start));
        }
        self.last_estimate = Some(estimate);
        for r in self.records.drain(..) {
            emit(&self.innovation_topic, r.into())?;
        }
        emit(&self.estimate_topic, estimate.into())
    }
}

/// CPU time consumed by the calling thread, ns: parallel runs do not inflate it.
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
