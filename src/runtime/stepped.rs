//! The stepped clock (docs/design.md, "Clocks"): lockstep ticks of 10 ms, each participant
//! publishing an ack — a watermark "done with everything valid up to t_k" — on `/ack`, and
//! waiting for the watermarks of the producers it depends on before it handles t_k. The
//! coordinator (the truth simulator) starts tick k+1 only when every participant has acked t_k,
//! so no sample is in flight when it does and nothing can be lost.
//!
//! Before time starts every participant announces that its ports exist (`ACK_READY`); a
//! sample published before a subscriber exists would not reach it.

use super::{stop_requested, Roster};
use crate::bus::{Bus, BusError, BusPublisher, BusSubscriber};
use crate::messages::topics::ACK;
use crate::messages::Ack;
use std::time::{Duration, Instant};
use thiserror::Error;

/// `Ack::watermark_ns` of the announcement that a participant's ports exist.
pub const ACK_READY: u64 = u64::MAX;

#[derive(Debug, Error)]
pub enum SteppedError {
    #[error("stepped clock: `{participant}` did not ack {what} within {timeout_s} s — it stopped acking or died")]
    Timeout {
        participant: String,
        what: String,
        timeout_s: f64,
    },
    #[error("stepped clock: stop requested (SIGINT/SIGTERM)")]
    Stopped,
    #[error("stepped clock: nobody else joined within {limit_s:.1} s")]
    Alone { limit_s: f64 },
    #[error("stepped clock: {0} acks lost to a full buffer (a loss is an error in stepped mode)")]
    Lost(u64),
    #[error("stepped clock: `{participant}` is not a participant of this run ({roster})")]
    NotParticipant { participant: String, roster: String },
    #[error(transparent)]
    Bus(#[from] BusError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Progress {
    Unheard,
    Ready,
    Done(u64),
}

/// One participant's end of the protocol. The roster's first participant is the coordinator.
pub struct Stepped {
    roster: Roster,
    me: u32,
    pid: u32,
    acks_out: BusPublisher<Ack>,
    acks_in: BusSubscriber<Ack>,
    progress: Vec<Progress>,
    /// This participant's limit per wait, and its limit while the others connect.
    timeout: Duration,
    connect_timeout: Duration,
    /// How long to wait when nobody else joins at all (`end_alone_after`).
    alone_limit: Option<Duration>,
    announced: bool,
    last_announcement: Instant,
}

/// Pace of the repeated announcement while time has not started.
const ANNOUNCE_EVERY: Duration = Duration::from_millis(200);

/// How long a participant that hears nobody waits before it says what it waits for.
const ALONE_NOTICE_AFTER: Duration = Duration::from_millis(500);

/// How long a participant waits for the others to connect before time starts.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);

impl Stepped {
    pub fn new(bus: &Bus, roster: &Roster, me: &str, timeout: Duration) -> Result<Self, SteppedError> {
        let index = roster.index(me).ok_or_else(|| SteppedError::NotParticipant {
            participant: me.to_string(),
            roster: roster.names().join(", "),
        })?;
        Ok(Self {
            acks_out: bus.publisher::<Ack>(ACK)?,
            acks_in: bus.subscriber::<Ack>(ACK)?,
            progress: vec![Progress::Unheard; roster.len()],
            roster: roster.clone(),
            me: index as u32,
            pid: std::process::id(),
            // The coordinator waits on everyone, so its diagnosis names the participant that
            // stopped; the others wait twice as long so that diagnosis comes first. Starting
            // ten processes that open some seventy services each takes seconds on a loaded
            // two-core machine, so the connection phase has its own, longer limit.
            timeout: if index == 0 { timeout } else { timeout * 2 },
            connect_timeout: timeout.max(CONNECT_TIMEOUT) * if index == 0 { 1 } else { 2 },
            alone_limit: None,
            announced: false,
            last_announcement: Instant::now(),
        })
    }

    fn send(&mut self, watermark_ns: u64, t_pub_ns: u64) -> Result<(), SteppedError> {
        let ack = Ack {
            t_valid_ns: if watermark_ns == ACK_READY { 0 } else { watermark_ns },
            watermark_ns,
            pid: self.pid,
            participant: self.me,
            ..Default::default()
        };
        self.acks_out.send(ack, t_pub_ns)?;
        Ok(())
    }

    /// Announces that this participant's ports exist. A sample reaches only subscribers that
    /// exist when it is sent, so the announcement is repeated while time has not started.
    pub fn ready(&mut self) -> Result<(), SteppedError> {
        self.announced = true;
        self.send(ACK_READY, 0)
    }

    /// Repeats the announcement when it is due: a participant that waits on something else
    /// than acks until time starts (the scaled clock's `/clock`) calls this while it waits.
    pub fn announce_if_due(&mut self) -> Result<(), SteppedError> {
        if self.announced && self.last_announcement.elapsed() >= ANNOUNCE_EVERY {
            self.send(ACK_READY, 0)?;
            self.last_announcement = Instant::now();
        }
        Ok(())
    }

    /// Gives up with `SteppedError::Alone` once `limit` has passed in the connection phase
    /// without a word from any other participant: a process started by itself.
    pub fn end_alone_after(&mut self, limit: Duration) {
        self.alone_limit = Some(limit);
    }

    /// This participant's limit while the others connect.
    pub fn connect_timeout(&self) -> Duration {
        self.connect_timeout
    }

    /// This participant's limit per wait once time runs.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Publishes the watermark t_k: everything valid up to t_k is handled and published.
    pub fn ack(&mut self, t_k: u64) -> Result<(), SteppedError> {
        self.send(t_k, t_k)
    }

    fn absorb(&mut self) -> Result<(), SteppedError> {
        while let Some(ack) = self.acks_in.try_receive()? {
            let Some(slot) = self.progress.get_mut(ack.participant as usize) else {
                continue;
            };
            *slot = match (ack.watermark_ns, *slot) {
                (ACK_READY, Progress::Unheard) => Progress::Ready,
                (ACK_READY, other) => other,
                (t, _) => Progress::Done(t),
            };
        }
        if self.acks_in.lost > 0 {
            return Err(SteppedError::Lost(self.acks_in.lost));
        }
        Ok(())
    }

    fn wait(
        &mut self,
        who: &[usize],
        what: &str,
        timeout: Duration,
        connecting: bool,
        done: impl Fn(Progress) -> bool,
    ) -> Result<(), SteppedError> {
        let started = Instant::now();
        let mut told = false;
        loop {
            self.absorb()?;
            let Some(&missing) = who.iter().find(|&&i| !done(self.progress[i])) else {
                return Ok(());
            };
            // Started alone, a participant would otherwise wait out the connection limit
            // without a word (CONTRACT.md, "Running the estimator alone").
            if connecting && !told && started.elapsed() >= ALONE_NOTICE_AFTER && !self.heard_any_other() {
                told = true;
                let names: Vec<String> = who.iter().map(|&i| self.roster.participants[i].name()).collect();
                tracing::warn!(
                    "{}: waiting on the stepped clock for {} (nobody else has joined: a stepped participant runs under `fsvd launch`; alone, use --clock wall); giving up after {:.1} s",
                    self.roster.participants[self.me as usize].name(),
                    names.join(", "),
                    self.alone_limit.unwrap_or(timeout).min(timeout).as_secs_f64()
                );
            }
            if stop_requested() {
                return Err(SteppedError::Stopped);
            }
            let elapsed = started.elapsed();
            if let Some(limit) = self
                .alone_limit
                .filter(|&l| connecting && elapsed >= l && !self.heard_any_other())
            {
                return Err(SteppedError::Alone {
                    limit_s: limit.as_secs_f64(),
                });
            }
            if elapsed >= timeout {
                return Err(SteppedError::Timeout {
                    participant: self.roster.participants[missing].name(),
                    what: what.to_string(),
                    timeout_s: timeout.as_secs_f64(),
                });
            }
            // Wakes on any participant's ack; the slice bounds how late a stop is noticed.
            // Every ack wakes every participant: repeat at a fixed pace, not on each wake-up,
            // or the repeats feed each other.
            if connecting {
                self.announce_if_due()?;
            }
            let slice = (timeout - elapsed).min(Duration::from_millis(100));
            if let Err(e) = self.acks_in.wait(slice) {
                // A signal interrupts the wait; a stop is then the reason, not the bus.
                return Err(if stop_requested() {
                    SteppedError::Stopped
                } else {
                    e.into()
                });
            }
        }
    }

    /// Waits until every participant in `who` has announced its ports.
    pub fn wait_ready(&mut self, who: &[usize]) -> Result<(), SteppedError> {
        self.wait(who, "that it is connected", self.connect_timeout, true, |p| {
            p != Progress::Unheard
        })
    }

    /// Waits until every participant in `who` has acked t_k.
    pub fn wait_done(&mut self, who: &[usize], t_k: u64) -> Result<(), SteppedError> {
        let what = format!("t = {:.2} s", t_k as f64 * 1e-9);
        // Tick 0 follows the connection phase, which may still be under way.
        let timeout = if t_k == 0 { self.connect_timeout } else { self.timeout };
        self.wait(
            who,
            &what,
            timeout,
            t_k == 0,
            |p| matches!(p, Progress::Done(t) if t >= t_k),
        )
    }

    /// Whether any other participant has announced itself yet: a process started by the
    /// launcher hears the others connecting, one started alone hears nobody.
    pub fn heard_from_others(&mut self) -> Result<bool, SteppedError> {
        self.absorb()?;
        Ok(self.heard_any_other())
    }

    fn heard_any_other(&self) -> bool {
        let me = self.me as usize;
        self.progress
            .iter()
            .enumerate()
            .any(|(i, p)| i != me && *p != Progress::Unheard)
    }

    /// Every participant but this one.
    pub fn others(&self) -> Vec<usize> {
        (0..self.roster.len()).filter(|&i| i != self.me as usize).collect()
    }

    pub fn roster(&self) -> &Roster {
        &self.roster
    }
}
