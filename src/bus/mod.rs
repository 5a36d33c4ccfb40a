//! The bus: the contract's topics as iceoryx2 shared-memory services (docs/design.md,
//! "Processes", "Pitfalls").
//!
//! - Every topic is a publish-subscribe service named `<prefix><topic>` (`run-7/sensor/imu`), so
//!   two runs or two tests with different prefixes never see each other's samples — services
//!   that share a name interfere silently.
//! - Every service is opened with the same explicit limits (`BusLimits`): on `open_or_create`
//!   they are minimums an existing service must meet, and iceoryx2's defaults are small.
//! - Subscribers have no file descriptor: each topic is paired with an event service of the
//!   same name, the publisher notifies after each send, and a subscriber blocks on its listener.
//! - Safe overflow stays on, so a slow subscriber never blocks a publisher; the subscriber
//!   counts what it lost from gaps in the per-publisher sequence numbers.
//! - `ipc::Service` ports are `!Send`: a bus and its ports live on one thread.

pub mod bindings;
pub mod claim;

use crate::messages::topics::AnyMessage;
use crate::messages::Message;
use core::fmt::Debug;
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::service_name::ServiceNameError;
use std::time::Duration;
use thiserror::Error;

/// What failed on the bus and where; iceoryx2's own error is the source.
#[derive(Debug, Error)]
pub enum BusError {
    #[error("bus: run prefix `{0}` must be letters, digits, `-` or `_`")]
    Prefix(String),
    #[error("bus: cannot create the iceoryx2 node")]
    Node(#[source] NodeCreationFailure),
    #[error("bus: service `{service}`: not a service name")]
    ServiceName {
        service: String,
        #[source]
        source: ServiceNameError,
    },
    #[error("bus: service `{service}`")]
    PublishSubscribe {
        service: String,
        #[source]
        source: PublishSubscribeOpenOrCreateError,
    },
    #[error("bus: service `{service}`: event")]
    Event {
        service: String,
        #[source]
        source: EventOpenOrCreateError,
    },
    #[error("bus: `{service}`: publisher")]
    Publisher {
        service: String,
        #[source]
        source: PublisherCreateError,
    },
    #[error("bus: `{service}`: notifier")]
    Notifier {
        service: String,
        #[source]
        source: NotifierCreateError,
    },
    #[error("bus: `{service}`: subscriber")]
    Subscriber {
        service: String,
        #[source]
        source: SubscriberCreateError,
    },
    #[error("bus: `{service}`: listener")]
    Listener {
        service: String,
        #[source]
        source: ListenerCreateError,
    },
    #[error("bus: `{service}`: send")]
    Send {
        service: String,
        #[source]
        source: SendError,
    },
    #[error("bus: `{service}`: notify")]
    Notify {
        service: String,
        #[source]
        source: NotifierNotifyError,
    },
    #[error("bus: `{service}`: receive")]
    Receive {
        service: String,
        #[source]
        source: ReceiveError,
    },
    #[error("bus: `{service}`: wait")]
    Wait {
        service: String,
        #[source]
        source: ListenerWaitError,
    },
    #[error("bus: `{service}`: a {schema} is not this topic's type")]
    WrongType { service: String, schema: &'static str },
}

/// Safe overflow on every publish-subscribe service: a slow subscriber loses its oldest
/// samples and never blocks a publisher. A peer that opens with the other setting is refused.
pub const SAFE_OVERFLOW: bool = true;

/// Limits every service is opened with.
#[derive(Debug, Clone, Copy)]
pub struct BusLimits {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    /// Samples a subscriber buffers before the oldest is dropped. A replay on the scaled
    /// clock at 10× delivers ten ticks of traffic in 10 ms (an FSVD's innovations: ~90), and a
    /// recorder on a loaded two-core machine may be descheduled for tens of ms.
    pub subscriber_buffer: usize,
    /// Notifiers and listeners per event service.
    pub max_notifiers: usize,
    pub max_listeners: usize,
}

impl Default for BusLimits {
    fn default() -> Self {
        Self {
            // `/ack` has one publisher and one subscriber per participant (≈ 11).
            max_publishers: 16,
            max_subscribers: 16,
            max_nodes: 32,
            subscriber_buffer: 256,
            max_notifiers: 16,
            max_listeners: 16,
        }
    }
}

/// One process's view of the bus of a run.
pub struct Bus {
    node: Node<ipc::Service>,
    prefix: String,
    limits: BusLimits,
}

impl Bus {
    /// The bus of the run `prefix` (letters, digits, `-`, `_`).
    pub fn new(prefix: &str, limits: BusLimits) -> Result<Self, BusError> {
        if prefix.is_empty()
            || !prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(BusError::Prefix(prefix.to_string()));
        }
        // The configuration is built here, not searched for on disk: every process of a run
        // must agree on it, and the service limits that matter are set per service below.
        let config = iceoryx2::config::Config::default();
        let node = NodeBuilder::new()
            .config(&config)
            .create::<ipc::Service>()
            .map_err(BusError::Node)?;
        Ok(Self {
            node,
            prefix: prefix.to_string(),
            limits,
        })
    }

    /// The iceoryx2 service name of a topic on this run's bus.
    pub fn service_name(&self, topic: &str) -> String {
        format!("{}{}", self.prefix, topic)
    }

    fn name(&self, topic: &str) -> Result<(String, ServiceName), BusError> {
        let service = self.service_name(topic);
        let name = ServiceName::new(&service).map_err(|source| BusError::ServiceName {
            service: service.clone(),
            source,
        })?;
        Ok((service, name))
    }

    fn event(
        &self,
        topic: &str,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
        ),
        BusError,
    > {
        let (service, name) = self.name(topic)?;
        let event = self
            .node
            .service_builder(&name)
            .event()
            .max_notifiers(self.limits.max_notifiers)
            .max_listeners(self.limits.max_listeners)
            .max_nodes(self.limits.max_nodes)
            .open_or_create()
            .map_err(|source| BusError::Event {
                service: service.clone(),
                source,
            })?;
        Ok((service, event))
    }

    fn pubsub<M: Message + Debug + ZeroCopySend>(
        &self,
        topic: &str,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, M, ()>,
        ),
        BusError,
    > {
        let (service, name) = self.name(topic)?;
        let factory = self
            .node
            .service_builder(&name)
            .publish_subscribe::<M>()
            .max_publishers(self.limits.max_publishers)
            .max_subscribers(self.limits.max_subscribers)
            .max_nodes(self.limits.max_nodes)
            .subscriber_max_buffer_size(self.limits.subscriber_buffer)
            .enable_safe_overflow(SAFE_OVERFLOW)
            .open_or_create()
            .map_err(|source| BusError::PublishSubscribe {
                service: service.clone(),
                source,
            })?;
        Ok((service, factory))
    }

    pub fn publisher<M: Message + Debug + ZeroCopySend>(&self, topic: &str) -> Result<BusPublisher<M>, BusError> {
        let (service, factory) = self.pubsub::<M>(topic)?;
        let publisher = factory
            .publisher_builder()
            .create()
            .map_err(|source| BusError::Publisher {
                service: service.clone(),
                source,
            })?;
        let (_, event) = self.event(topic)?;
        let notifier = event.notifier_builder().create().map_err(|source| BusError::Notifier {
            service: service.clone(),
            source,
        })?;
        Ok(BusPublisher {
            service,
            publisher,
            notifier,
            seq: 0,
        })
    }

    pub fn subscriber<M: Message + Debug + ZeroCopySend>(&self, topic: &str) -> Result<BusSubscriber<M>, BusError> {
        let (service, factory) = self.pubsub::<M>(topic)?;
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(self.limits.subscriber_buffer)
            .create()
            .map_err(|source| BusError::Subscriber {
                service: service.clone(),
                source,
            })?;
        let (_, event) = self.event(topic)?;
        let listener = event.listener_builder().create().map_err(|source| BusError::Listener {
            service: service.clone(),
            source,
        })?;
        Ok(BusSubscriber {
            service,
            subscriber,
            listener,
            publishers: Default::default(),
            lost: 0,
            duplicates: 0,
            out_of_order: 0,
            flooded: 0,
            keep_repeats: false,
            rate_limit: None,
        })
    }
}

/// Publishes one topic: stamps `t_pub_ns` and the sequence number, sends, notifies.
pub struct BusPublisher<M: Message + Debug + ZeroCopySend> {
    service: String,
    publisher: Publisher<ipc::Service, M, ()>,
    notifier: Notifier<ipc::Service>,
    seq: u64,
}

impl<M: Message + Debug + ZeroCopySend> BusPublisher<M> {
    pub fn send(&mut self, mut msg: M, t_pub_ns: u64) -> Result<(), BusError> {
        msg.set_publication(t_pub_ns, self.seq);
        self.publisher.send_copy(msg).map_err(|source| BusError::Send {
            service: self.service.clone(),
            source,
        })?;
        self.seq += 1;
        self.notifier.notify().map_err(|source| BusError::Notify {
            service: self.service.clone(),
            source,
        })?;
        Ok(())
    }
}

/// A publisher's sequence numbers and rate as one subscriber has seen them.
#[derive(Debug, Clone, Copy, Default)]
struct PublisherTrack {
    /// The highest sequence number received.
    last_seq: u64,
    /// Bit i set: sequence number `last_seq − i` was received (the last 64 numbers), so a
    /// copy is told from a sample that comes after later ones; 0 before the first sample.
    seen: u64,
    /// The rate limit's theoretical arrival time of the publisher's next sample, ns.
    tat_ns: u64,
    /// Its samples are refused as a flood until this time, ns (on the rate limit's clock).
    flooding_until_ns: u64,
}

/// How many of the last sequence numbers a subscriber remembers per publisher: an older
/// number is counted out of order, whether or not it was received before.
const SEQ_WINDOW: u64 = 64;

/// A per-publisher rate limit on arrivals (the generic cell rate algorithm): a publisher may
/// send one sample per `interval_ns` on average, with bursts of `burst_ns / interval_ns` (a
/// subscriber that was descheduled finds its backlog at once). A publisher over it floods the
/// topic: all its samples are refused until `hold_ns` after its last sample over the limit.
#[derive(Debug, Clone, Copy)]
pub struct RateLimit {
    pub interval_ns: u64,
    pub burst_ns: u64,
    pub hold_ns: u64,
    /// The arrivals' clock, ns: injected, since the transport keeps no time of its own (the
    /// live estimator gives the host's monotonic clock).
    pub clock: fn() -> u64,
}

/// What a subscriber did with a sample before handing it on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Admission {
    Accepted,
    Duplicate,
    OutOfOrder,
    Flood,
}

/// Receives one topic, counting samples lost to overflow from sequence gaps.
pub struct BusSubscriber<M: Message + Debug + ZeroCopySend> {
    service: String,
    subscriber: Subscriber<ipc::Service, M, ()>,
    listener: Listener<ipc::Service>,
    publishers: std::collections::HashMap<iceoryx2::identifiers::UniquePublisherId, PublisherTrack>,
    /// Samples skipped by the publisher's sequence since this subscriber started.
    pub lost: u64,
    /// Samples whose sequence number their publisher had sent already (a copy). Dropped
    /// unless `keep_repeats`.
    pub duplicates: u64,
    /// Samples whose sequence number their publisher had passed without sending it (they
    /// come after later ones). Dropped unless `keep_repeats`.
    pub out_of_order: u64,
    /// Samples refused by `rate_limit`.
    pub flooded: u64,
    /// The recorder keeps repeats: its log is what was on the bus.
    pub keep_repeats: bool,
    /// Refuses the samples of a publisher sending faster than this (the live estimators';
    /// none by default).
    pub rate_limit: Option<RateLimit>,
}

impl<M: Message + Debug + ZeroCopySend> BusSubscriber<M> {
    /// The next buffered sample, if any; a repeated one is counted and skipped (unless
    /// `keep_repeats`), so a filter never fuses one sample twice, and so is a flooding
    /// publisher's.
    pub fn try_receive(&mut self) -> Result<Option<M>, BusError> {
        loop {
            let Some(sample) = self.subscriber.receive().map_err(|source| BusError::Receive {
                service: self.service.clone(),
                source,
            })?
            else {
                return Ok(None);
            };
            let msg = *sample.payload();
            // Sequence numbers are per publisher, and a topic like `/ack` has many.
            let publisher = sample.header().publisher_id();
            let now_ns = self.rate_limit.map_or(0, |limit| (limit.clock)());
            let track = self.publishers.entry(publisher).or_default();
            let admission = admit(track, msg.seq(), self.rate_limit, now_ns, &mut self.lost);
            match admission {
                Admission::Accepted => return Ok(Some(msg)),
                Admission::Duplicate => self.duplicates += 1,
                Admission::OutOfOrder => self.out_of_order += 1,
                Admission::Flood => {
                    self.flooded += 1;
                    continue;
                }
            }
            if self.keep_repeats {
                return Ok(Some(msg));
            }
        }
    }

    /// The file descriptor that becomes readable when a publisher notifies, for a loop that
    /// waits on several topics at once (`runtime::realtime::wait_readable_until_ns`).
    pub fn notification_fd(&self) -> i32 {
        // SAFETY: the descriptor stays owned by the listener, which lives as long as `self`;
        // the caller only polls it.
        unsafe { self.listener.file_descriptor().native_handle() }
    }

    /// Takes the notifications delivered so far, so the descriptor is readable again only
    /// for later ones.
    pub fn clear_notifications(&mut self) -> Result<(), BusError> {
        match self.listener.try_wait(|_| {}) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(source) => Err(BusError::Wait {
                service: self.service.clone(),
                source,
            }),
        }
    }

    /// Until when (on the rate limit's clock, ns) a publisher of this topic is refused as a flood; 0
    /// if none ever was.
    pub fn flooded_until_ns(&self) -> u64 {
        self.publishers.values().map(|t| t.flooding_until_ns).max().unwrap_or(0)
    }

    /// Blocks until a publisher notifies or `timeout` passes, without polling; returns the
    /// number of notifications seen (0 on timeout).
    /// A signal that interrupts the wait (SIGCONT after a SIGSTOP, SIGCHLD…) is a wake-up
    /// like a timeout: the caller checks for a stop and waits on.
    pub fn wait(&mut self, timeout: Duration) -> Result<u64, BusError> {
        match self.listener.timed_wait(|_| {}, timeout) {
            Ok(n) => Ok(n),
            Err(ListenerWaitError::InterruptSignal) => Ok(0),
            Err(source) => Err(BusError::Wait {
                service: self.service.clone(),
                source,
            }),
        }
    }
}

/// Judges one sample of a publisher by its sequence number and, with a limit, its rate;
/// updates what is known of the publisher and adds any gap to `lost`.
fn admit(track: &mut PublisherTrack, seq: u64, limit: Option<RateLimit>, now_ns: u64, lost: &mut u64) -> Admission {
    if track.seen == 0 {
        track.seen = 1;
    } else if seq <= track.last_seq {
        let behind = track.last_seq - seq;
        let bit = (behind < SEQ_WINDOW).then(|| 1u64 << behind);
        return match bit {
            Some(bit) if track.seen & bit != 0 => Admission::Duplicate,
            Some(bit) => {
                track.seen |= bit;
                Admission::OutOfOrder
            }
            None => Admission::OutOfOrder,
        };
    } else {
        let ahead = seq - track.last_seq;
        *lost += ahead - 1;
        track.seen = if ahead < SEQ_WINDOW { track.seen << ahead } else { 0 } | 1;
    }
    track.last_seq = seq;
    let Some(limit) = limit else {
        return Admission::Accepted;
    };
    let next = track.tat_ns.max(now_ns).saturating_add(limit.interval_ns);
    if next > now_ns.saturating_add(limit.burst_ns) {
        // Held at the burst's edge, so the limit lets the publisher in again as soon as it
        // keeps its rate, once the hold has passed.
        track.tat_ns = now_ns.saturating_add(limit.burst_ns);
        track.flooding_until_ns = now_ns.saturating_add(limit.hold_ns);
    } else {
        track.tat_ns = next;
    }
    if now_ns < track.flooding_until_ns {
        Admission::Flood
    } else {
        Admission::Accepted
    }
}

/// A subscriber of any contract type, for the recorder: samples come out as `AnyMessage`.
pub trait AnySubscriber {
    fn topic(&self) -> &str;
    /// Appends every buffered sample.
    fn drain(&mut self, out: &mut Vec<AnyMessage>) -> Result<(), BusError>;
    fn lost(&self) -> u64;
    /// Samples a publisher sent twice (`BusSubscriber::duplicates`).
    fn duplicates(&self) -> u64;
    /// Samples a publisher sent after later ones (`BusSubscriber::out_of_order`).
    fn out_of_order(&self) -> u64;
    /// Samples refused as a flood (`BusSubscriber::flooded`).
    fn flooded(&self) -> u64;
    /// `BusSubscriber::flooded_until_ns`.
    fn flooded_until_ns(&self) -> u64;
    /// `BusSubscriber::notification_fd`.
    fn notification_fd(&self) -> i32;
    /// `BusSubscriber::clear_notifications`.
    fn clear_notifications(&mut self) -> Result<(), BusError>;
    /// Passes repeated samples on instead of dropping them.
    fn keep_repeats(&mut self);
    /// Refuses the samples of a publisher faster than `limit`.
    fn limit_rate(&mut self, limit: RateLimit);
}

struct Tagged<M: Message + Debug + ZeroCopySend> {
    topic: String,
    subscriber: BusSubscriber<M>,
}

impl<M: Message + Debug + ZeroCopySend> AnySubscriber for Tagged<M>
where
    AnyMessage: From<M>,
{
    fn topic(&self) -> &str {
        &self.topic
    }

    fn drain(&mut self, out: &mut Vec<AnyMessage>) -> Result<(), BusError> {
        while let Some(msg) = self.subscriber.try_receive()? {
            out.push(msg.into());
        }
        Ok(())
    }

    fn lost(&self) -> u64 {
        self.subscriber.lost
    }

    fn duplicates(&self) -> u64 {
        self.subscriber.duplicates
    }

    fn out_of_order(&self) -> u64 {
        self.subscriber.out_of_order
    }

    fn flooded(&self) -> u64 {
        self.subscriber.flooded
    }

    fn flooded_until_ns(&self) -> u64 {
        self.subscriber.flooded_until_ns()
    }

    fn notification_fd(&self) -> i32 {
        self.subscriber.notification_fd()
    }

    fn clear_notifications(&mut self) -> Result<(), BusError> {
        self.subscriber.clear_notifications()
    }

    fn keep_repeats(&mut self) {
        self.subscriber.keep_repeats = true;
    }

    fn limit_rate(&mut self, limit: RateLimit) {
        self.subscriber.rate_limit = Some(limit);
    }
}

impl Bus {
    /// A type-erased subscriber of `topic`, carrying `M`.
    pub fn any_subscriber<M: Message + Debug + ZeroCopySend>(
        &self,
        topic: &str,
    ) -> Result<Box<dyn AnySubscriber>, BusError>
    where
        AnyMessage: From<M>,
    {
        Ok(Box::new(Tagged {
            topic: topic.to_string(),
            subscriber: self.subscriber::<M>(topic)?,
        }))
    }
}

/// A publisher of any contract type, for the replayer: a message of another type than the
/// topic's is refused, not sent.
pub trait AnyPublisher {
    fn topic(&self) -> &str;
    fn send(&mut self, msg: AnyMessage, t_pub_ns: u64) -> Result<(), BusError>;
}

struct TaggedPublisher<M: Message + Debug + ZeroCopySend> {
    topic: String,
    publisher: BusPublisher<M>,
}

impl<M: Message + Debug + ZeroCopySend> AnyPublisher for TaggedPublisher<M>
where
    M: TryFrom<AnyMessage>,
{
    fn topic(&self) -> &str {
        &self.topic
    }

    fn send(&mut self, msg: AnyMessage, t_pub_ns: u64) -> Result<(), BusError> {
        let schema = msg.schema_name();
        let typed = M::try_from(msg).map_err(|_| BusError::WrongType {
            service: self.publisher.service.clone(),
            schema,
        })?;
        self.publisher.send(typed, t_pub_ns)
    }
}

impl Bus {
    /// A type-erased publisher of `topic`, carrying `M`.
    pub fn any_publisher<M>(&self, topic: &str) -> Result<Box<dyn AnyPublisher>, BusError>
    where
        M: Message + Debug + ZeroCopySend + TryFrom<AnyMessage>,
    {
        Ok(Box::new(TaggedPublisher {
            topic: topic.to_string(),
            publisher: self.publisher::<M>(topic)?,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Imu;

    /// A publisher that repeats a sequence number (a copy) or sends one after later ones: the
    /// subscriber counts each by its kind and passes it on only when asked to keep repeats.
    #[test]
    fn a_repeated_sequence_number_is_counted_as_a_copy_or_out_of_order_and_dropped() {
        let bus = Bus::new(
            &format!("fsvd-unit-repeats-{}", std::process::id()),
            BusLimits::default(),
        )
        .expect("bus");
        let mut publisher = bus.publisher::<Imu>("/sensor/imu").expect("publisher");
        let mut dropping = bus.subscriber::<Imu>("/sensor/imu").expect("subscriber");
        let mut keeping = bus.subscriber::<Imu>("/sensor/imu").expect("subscriber");
        keeping.keep_repeats = true;
        // 1 again is a copy; 3 comes after 4, out of order; 3 once more is then a copy.
        for seq in [0, 1, 2, 1, 4, 3, 3, 5] {
            publisher.seq = seq;
            let sample = Imu {
                t_valid_ns: seq * 10_000_000,
                ..Default::default()
            };
            publisher.send(sample, 0).expect("send");
        }
        let seqs = |s: &mut BusSubscriber<Imu>| {
            let mut got = Vec::new();
            while let Some(m) = s.try_receive().expect("receive") {
                got.push(m.seq);
            }
            got
        };
        assert_eq!(seqs(&mut dropping), [0, 1, 2, 4, 5]);
        assert_eq!((dropping.duplicates, dropping.out_of_order, dropping.lost), (2, 1, 1));
        assert_eq!(seqs(&mut keeping), [0, 1, 2, 1, 4, 3, 3, 5]);
        assert_eq!((keeping.duplicates, keeping.out_of_order, keeping.lost), (2, 1, 1));
    }

    const MS: u64 = 1_000_000;
    const LIMIT: RateLimit = RateLimit {
        interval_ns: 5 * MS,
        burst_ns: 500 * MS,
        hold_ns: 1000 * MS,
        clock: || 0,
    };

    /// A publisher at its rate, or catching up a backlog, passes; one at 10 kHz floods: all its
    /// samples are refused from the burst's end to a second after its last one over the rate.
    #[test]
    fn a_publisher_over_the_rate_limit_floods_until_it_keeps_its_rate_for_the_hold() {
        let mut lost = 0;
        let mut honest = PublisherTrack::default();
        let mut seq = 0;
        // 100 Hz for 10 s, and a backlog of 60 samples found at once after a stall.
        for k in 0..1000u64 {
            assert_eq!(
                admit(&mut honest, seq, Some(LIMIT), k * 10 * MS, &mut lost),
                Admission::Accepted
            );
            seq += 1;
        }
        for _ in 0..60 {
            assert_eq!(
                admit(&mut honest, seq, Some(LIMIT), 10_600 * MS, &mut lost),
                Admission::Accepted
            );
            seq += 1;
        }
        // 10 kHz from t = 20 s to 22 s.
        let mut flood = PublisherTrack::default();
        let verdicts: Vec<(u64, Admission)> = (0..20_000u64)
            .map(|i| {
                let t = 20_000 * MS + i * MS / 10;
                (t, admit(&mut flood, i, Some(LIMIT), t, &mut lost))
            })
            .collect();
        let accepted = verdicts.iter().filter(|(_, a)| *a == Admission::Accepted).count();
        // The burst (100 samples at 5 ms) lets in about a hundred, then nothing.
        assert!((95..=110).contains(&accepted), "{accepted} accepted");
        assert!(verdicts[1000..].iter().all(|(_, a)| *a == Admission::Flood));
        // Quiet, then 100 Hz again: refused within the hold, accepted after it.
        assert_eq!(
            admit(&mut flood, 20_000, Some(LIMIT), 22_500 * MS, &mut lost),
            Admission::Flood
        );
        assert_eq!(
            admit(&mut flood, 20_001, Some(LIMIT), 23_100 * MS, &mut lost),
            Admission::Accepted
        );
        assert_eq!(lost, 0);
    }
}
