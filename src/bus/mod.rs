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
            next_seq: Default::default(),
            lost: 0,
            repeated: 0,
            keep_repeats: false,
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

/// Receives one topic, counting samples lost to overflow from sequence gaps.
pub struct BusSubscriber<M: Message + Debug + ZeroCopySend> {
    service: String,
    subscriber: Subscriber<ipc::Service, M, ()>,
    listener: Listener<ipc::Service>,
    next_seq: std::collections::HashMap<iceoryx2::identifiers::UniquePublisherId, u64>,
    /// Samples skipped by the publisher's sequence since this subscriber started.
    pub lost: u64,
    /// Samples whose sequence number a publisher had already passed: a duplicate, or one
    /// out of order. Dropped unless `keep_repeats`.
    pub repeated: u64,
    /// The recorder keeps them: its log is what was on the bus.
    pub keep_repeats: bool,
}

impl<M: Message + Debug + ZeroCopySend> BusSubscriber<M> {
    /// The next buffered sample, if any; a repeated one is counted and skipped (unless
    /// `keep_repeats`), so a filter never fuses one sample twice.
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
            let seq = msg.seq();
            // Sequence numbers are per publisher, and a topic like `/ack` has many.
            let publisher = sample.header().publisher_id();
            match self.next_seq.get(&publisher).copied() {
                Some(expected) if seq < expected => {
                    self.repeated += 1;
                    if !self.keep_repeats {
                        continue;
                    }
                }
                Some(expected) => {
                    self.lost += seq - expected;
                    self.next_seq.insert(publisher, seq + 1);
                }
                None => {
                    self.next_seq.insert(publisher, seq.saturating_add(1));
                }
            }
            return Ok(Some(msg));
        }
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

/// A subscriber of any contract type, for the recorder: samples come out as `AnyMessage`.
pub trait AnySubscriber {
    fn topic(&self) -> &str;
    /// Appends every buffered sample.
    fn drain(&mut self, out: &mut Vec<AnyMessage>) -> Result<(), BusError>;
    fn lost(&self) -> u64;
    /// Samples a publisher repeated or sent out of order (`BusSubscriber::repeated`).
    fn repeated(&self) -> u64;
    /// Passes repeated samples on instead of dropping them.
    fn keep_repeats(&mut self);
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

    fn repeated(&self) -> u64 {
        self.subscriber.repeated
    }

    fn keep_repeats(&mut self) {
        self.subscriber.keep_repeats = true;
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

    /// A publisher that repeats a sequence number (a duplicate, or a sample out of order):
    /// the subscriber counts it and passes it on only when asked to keep repeats.
    #[test]
    fn a_repeated_sequence_number_is_counted_and_dropped() {
        let bus = Bus::new(
            &format!("fsvd-unit-repeats-{}", std::process::id()),
            BusLimits::default(),
        )
        .expect("bus");
        let mut publisher = bus.publisher::<Imu>("/sensor/imu").expect("publisher");
        let mut dropping = bus.subscriber::<Imu>("/sensor/imu").expect("subscriber");
        let mut keeping = bus.subscriber::<Imu>("/sensor/imu").expect("subscriber");
        keeping.keep_repeats = true;
        for seq in [0, 1, 2, 1, 3] {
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
        assert_eq!(seqs(&mut dropping), [0, 1, 2, 3]);
        assert_eq!((dropping.repeated, dropping.lost), (1, 0));
        assert_eq!(seqs(&mut keeping), [0, 1, 2, 1, 3]);
        assert_eq!((keeping.repeated, keeping.lost), (1, 0));
    }
}
