//! `fsvd bridge --zenoh`: a run's bus on Zenoh, for a peer on another host. Every contract
//! topic goes out on the key `<zenoh-prefix><topic>` (`fsvd/estimate/fsvd`) with the topic's
//! CDR bytes exactly as a log records them; motor commands put on `<zenoh-prefix>/cmd/motor_voltage`
//! by a remote controller come into the bus as a flight controller's.
//!
//! Threads as the Foxglove bridge's: the bus thread owns the iceoryx2 ports (`!Send`), drains
//! every topic each millisecond and hands the samples to the forwarder thread over a bounded
//! queue; the forwarder encodes and puts them on Zenoh, whose runtime (tokio) runs threads of
//! its own. Commands from Zenoh come back to the bus thread over a second bounded queue. A full
//! queue drops the new sample (counted), the bridge's bus subscribers lose their oldest samples
//! when it falls behind (counted from sequence gaps); it takes no part in the stepped clock's
//! acks and no claim on the run's prefix. Its counts go out on `/health/bridge-zenoh` at 1 Hz.

use super::bus_side::{cpu_seconds, tap, RunWatch};
use crate::cli::nodes::NodeArgs;
use crate::cli::side_process::SideProcess;
use anyhow::{Context as _, Result};
use clap::Args;
use crossbeam_channel::{bounded, Receiver, RecvTimeoutError, Sender, TrySendError};
use fsvd::bus::{AnySubscriber, BusPublisher};
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::TICK_NS;
use fsvd::messages::{Health, Message, MotorCommand, CONTRACT_VERSION};
use std::collections::VecDeque;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::config::EndPoint;
use zenoh::qos::CongestionControl;
use zenoh::sample::Locality;
use zenoh::Wait;

/// The Zenoh bridge's name in a run: its health topic and its log file.
pub const PROCESS: &str = "bridge-zenoh";
/// The keys' default prefix: `fsvd/estimate/fsvd`, the same on every run, so that a remote
/// peer needs no run name.
pub const DEFAULT_PREFIX: &str = "fsvd";
/// Commands from Zenoh the bus thread may not have taken yet: a second of a 100 Hz controller.
const COMMAND_QUEUE: usize = 128;
/// How long the bridge waits for a peer it was told to connect to before it forwards anyway.
const PEER_WAIT: Duration = Duration::from_secs(5);
/// How many of its own commands the bridge remembers, to keep them from going back out.
const ECHO_MEMORY: usize = 256;

/// The flags that ask for the Zenoh bridge, shared by `fsvd bridge`, `fsvd launch` and
/// `fsvd replay`.
#[derive(Args, Debug, Clone, PartialEq, Eq)]
pub struct ZenohArgs {
    /// Forward the run to Zenoh (every contract topic out, motor commands in) while it goes.
    #[arg(long)]
    pub zenoh: bool,
    /// A Zenoh endpoint to connect to (`tcp/10.0.0.2:7447`); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_connect: Vec<String>,
    /// A Zenoh endpoint to listen on (`tcp/0.0.0.0:7447`); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// Prefix of every key: `<P><topic>`, e.g. `fsvd/estimate/fsvd`.
    #[arg(long, value_name = "P", default_value = DEFAULT_PREFIX)]
    pub zenoh_prefix: String,
}

/// What is wrong with the Zenoh flags, said before any process starts.
#[derive(Debug, thiserror::Error)]
pub enum ZenohFlagError {
    #[error("--zenoh needs somewhere to meet its peers: --zenoh-connect ENDPOINT or --zenoh-listen ENDPOINT")]
    NoEndpoint,
    #[error("{flag} {endpoint}: not a Zenoh endpoint ({reason}; e.g. tcp/127.0.0.1:7447)")]
    BadEndpoint {
        flag: &'static str,
        endpoint: String,
        reason: String,
    },
    #[error("--zenoh-prefix {prefix}: `{key}` is not a plain Zenoh key ({reason})")]
    BadPrefix {
        prefix: String,
        key: String,
        reason: String,
    },
    // `error`, not `source`: the reason is in the line already, not repeated as its cause.
    #[error("--zenoh-listen {endpoint}: cannot listen on {address} ({error}; choose another port)")]
    PortInUse {
        endpoint: String,
        address: String,
        error: std::io::Error,
    },
}

impl ZenohArgs {
    /// The key a topic goes out on.
    pub fn key(&self, topic: &str) -> String {
        format!("{}{topic}", self.zenoh_prefix)
    }

    /// Every flag checked: the endpoints parse, the keys are plain (no wildcard), and a TCP
    /// port to listen on is free now.
    pub fn validate(&self) -> Result<(), ZenohFlagError> {
        if self.zenoh_connect.is_empty() && self.zenoh_listen.is_empty() {
            return Err(ZenohFlagError::NoEndpoint);
        }
        let flagged = self
            .zenoh_connect
            .iter()
            .map(|e| ("--zenoh-connect", e))
            .chain(self.zenoh_listen.iter().map(|e| ("--zenoh-listen", e)));
        for (flag, endpoint) in flagged {
            EndPoint::from_str(endpoint).map_err(|e| ZenohFlagError::BadEndpoint {
                flag,
                endpoint: endpoint.clone(),
                reason: e.to_string(),
            })?;
        }
        let key = self.key(topics::MOTOR_COMMAND);
        let plain = zenoh::key_expr::KeyExpr::try_from(key.clone())
            .map_err(|e| e.to_string())
            .and_then(|k| {
                if k.as_str().contains(['*', '$']) {
                    Err("a wildcard".to_string())
                } else {
                    Ok(())
                }
            });
        plain.map_err(|reason| ZenohFlagError::BadPrefix {
            prefix: self.zenoh_prefix.clone(),
            key,
            reason,
        })?;
        for endpoint in &self.zenoh_listen {
            let Some(address) = endpoint.strip_prefix("tcp/") else {
                continue;
            };
            let address = address.split('#').next().unwrap_or(address);
            if address.ends_with(":0") {
                continue;
            }
            std::net::TcpListener::bind(address).map_err(|error| ZenohFlagError::PortInUse {
                endpoint: endpoint.clone(),
                address: address.to_string(),
                error,
            })?;
        }
        Ok(())
    }

    /// The extra process a launch or a replay starts beside its roster, if asked for.
    pub fn side_process(&self) -> Result<Option<SideProcess>> {
        if !self.zenoh {
            return Ok(None);
        }
        self.validate()?;
        let mut args = vec!["bridge".to_string(), "--zenoh".to_string()];
        for e in &self.zenoh_connect {
            args.extend(["--zenoh-connect".to_string(), e.clone()]);
        }
        for e in &self.zenoh_listen {
            args.extend(["--zenoh-listen".to_string(), e.clone()]);
        }
        args.extend(["--zenoh-prefix".to_string(), self.zenoh_prefix.clone()]);
        Ok(Some(SideProcess {
            name: PROCESS.to_string(),
            args,
            ready_first: true,
        }))
    }

    /// The session's configuration: a peer on the endpoints given and nowhere else (no
    /// multicast scouting, so that two runs on one machine never find each other by chance).
    fn config(&self) -> Result<zenoh::Config> {
        let mut config = zenoh::Config::default();
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("Zenoh configuration {key} = {value}: {e}"))
        };
        set(&mut config, "mode", "\"peer\"".to_string())?;
        set(&mut config, "scouting/multicast/enabled", "false".to_string())?;
        set(
            &mut config,
            "connect/endpoints",
            serde_json::to_string(&self.zenoh_connect)?,
        )?;
        set(
            &mut config,
            "listen/endpoints",
            serde_json::to_string(&self.zenoh_listen)?,
        )?;
        Ok(config)
    }
}

/// What the bridge did with the samples, both ways.
#[derive(Debug, Default)]
struct Counts {
    /// Bus samples handed to the forwarder thread.
    handed: u64,
    /// Bus samples refused by the full queue to the forwarder thread.
    queue_drops: u64,
    /// Lost to the bridge's own full subscriber buffers (sequence gaps).
    bus_gaps: u64,
    /// The bridge's own commands seen again on the bus, not sent back out.
    echoes: u64,
    /// Commands from Zenoh put on the bus.
    commands_in: u64,
    ticks: u64,
}

/// Counts the Zenoh side keeps, shared with its callback and the forwarder thread.
#[derive(Debug, Default)]
struct Shared {
    /// Commands from Zenoh refused by the full queue to the bus thread.
    command_drops: AtomicU64,
    /// Samples on the command key that are not a MotorCommand's CDR.
    malformed: AtomicU64,
    /// Puts Zenoh refused.
    put_errors: AtomicU64,
}

impl Counts {
    fn drops(&self, shared: &Shared) -> u64 {
        self.queue_drops
            + self.bus_gaps
            + shared.command_drops.load(Ordering::Relaxed)
            + shared.put_errors.load(Ordering::Relaxed)
    }
}

/// Forwards the run on `node`'s bus to Zenoh and a peer's commands back until the run ends,
/// handing at most `queue` samples to the forwarder thread at a time.
pub fn run(node: &NodeArgs, z: &ZenohArgs, queue: usize) -> Result<()> {
    z.validate()?;
    node.run.validate()?;
    let cfg = node.run.config()?;
    // The bus first: its subscribers hold what the run publishes while the session opens.
    let (bus, mut inputs) = tap(PROCESS, node)?;
    let mut health = bus.publisher::<Health>(&topics::health(PROCESS))?;
    let mut commands = bus.publisher::<MotorCommand>(topics::MOTOR_COMMAND)?;

    let session = zenoh::open(z.config()?)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))?;
    if !z.zenoh_connect.is_empty() {
        wait_for_a_peer(&session, &z.zenoh_connect);
    }
    let mut publishers = Vec::with_capacity(inputs.len());
    for input in &inputs {
        let key = z.key(input.topic());
        // Block, not drop: a put waits for Zenoh's queue on the forwarder thread, so what
        // Zenoh cannot take shows up as drops counted at the bridge's own queue. Express: each
        // sample goes out at once rather than waiting to fill a batch.
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare the Zenoh publisher `{key}`: {e}"))?;
        publishers.push(publisher);
    }
    let shared = Arc::new(Shared::default());
    let (command_tx, command_rx) = bounded::<MotorCommand>(COMMAND_QUEUE);
    let command_key = z.key(topics::MOTOR_COMMAND);
    let _command_in = {
        let (shared, key) = (shared.clone(), command_key.clone());
        session
            .declare_subscriber(command_key.clone())
            // Its own puts of the bus's commands are not commands from a peer.
            .allowed_origin(Locality::Remote)
            .callback(move |sample| command_from_zenoh(&key, &sample.payload().to_bytes(), &command_tx, &shared))
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot subscribe to `{command_key}` on Zenoh: {e}"))?
    };
    // Ready: a launch starts the run's participants on this first health sample.
    let ready = Health {
        pid: std::process::id(),
        contract_version: CONTRACT_VERSION,
        ..Default::default()
    };
    health.send(ready, 0)?;
    eprintln!(
        "fsvd bridge: Zenoh keys {}/… (connect {:?}, listen {:?}; run `{}`)",
        z.zenoh_prefix, z.zenoh_connect, z.zenoh_listen, node.prefix
    );

    let (tx, rx) = bounded::<(usize, AnyMessage)>(queue);
    let forwarder = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("bridge-zenoh-put".to_string())
            .spawn(move || forward(&publishers, &rx, &shared))
            .context("cannot start the forwarder thread")?
    };
    let mut ports = Ports {
        inputs: &mut inputs,
        health: &mut health,
        commands: &mut commands,
        command_rx: &command_rx,
        tx: &tx,
        shared: &shared,
    };
    let result = bus_loop(node, cfg.scenario.ticks() * TICK_NS, &mut ports);
    drop(tx);
    let put = forwarder.join().unwrap_or_else(|_| {
        tracing::error!("bridge-zenoh: its forwarder thread panicked");
        0
    });
    if let Err(e) = session.close().wait() {
        tracing::warn!("bridge-zenoh: closing the Zenoh session: {e}");
    }
    let counts = result?;
    tracing::info!(
        handed = counts.handed,
        put,
        commands_in = counts.commands_in,
        echoes = counts.echoes,
        queue_drops = counts.queue_drops,
        bus_gaps = counts.bus_gaps,
        command_drops = shared.command_drops.load(Ordering::Relaxed),
        malformed = shared.malformed.load(Ordering::Relaxed),
        put_errors = shared.put_errors.load(Ordering::Relaxed),
        cpu_s = cpu_seconds(),
        "bridge closed"
    );
    let drops = counts.drops(&shared);
    if drops > 0 {
        tracing::warn!(
            "bridge-zenoh: {drops} samples not forwarded: {} at its queue to Zenoh, {} lost on the bus to its full buffers, {} commands at its queue to the bus, {} puts refused by Zenoh",
            counts.queue_drops,
            counts.bus_gaps,
            shared.command_drops.load(Ordering::Relaxed),
            shared.put_errors.load(Ordering::Relaxed)
        );
    }
    Ok(())
}

/// Waits for a peer of `connect` to be connected, at most `PEER_WAIT`: the session opens before
/// its connections, and what is put before a peer is there reaches nobody. The bus subscribers
/// hold the run's samples meanwhile (a stepped run that outruns them loses its oldest, counted).
fn wait_for_a_peer(session: &zenoh::Session, connect: &[String]) {
    let deadline = Instant::now() + PEER_WAIT;
    while session.info().peers_zid().wait().next().is_none() {
        if Instant::now() >= deadline {
            tracing::warn!(
                "bridge-zenoh: no Zenoh peer at {connect:?} after {} s: forwarding anyway (Zenoh keeps trying; what goes out before a peer connects reaches nobody)",
                PEER_WAIT.as_secs()
            );
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A sample on the command key, on one of Zenoh's threads: decoded and queued for the bus
/// thread, or counted and said (on the first and every power of two, so a peer sending garbage
/// at 100 Hz does not flood the log).
fn command_from_zenoh(key: &str, payload: &[u8], tx: &Sender<MotorCommand>, shared: &Shared) {
    match MotorCommand::decode_cdr(payload) {
        Ok(c) => {
            if tx.try_send(c).is_err() {
                shared.command_drops.fetch_add(1, Ordering::Relaxed);
            }
        }
        Err(e) => {
            let n = shared.malformed.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                tracing::warn!(
                    "bridge-zenoh: {key}: a sample of {} bytes is not a {} ({e}); dropped ({n} so far)",
                    payload.len(),
                    MotorCommand::SCHEMA_NAME
                );
            }
        }
    }
}

/// The forwarder thread: each sample encoded as the log records it and put on its key.
/// Returns the samples put.
fn forward(
    publishers: &[zenoh::pubsub::Publisher<'static>],
    rx: &Receiver<(usize, AnyMessage)>,
    shared: &Shared,
) -> u64 {
    let mut put = 0;
    while let Ok((topic, message)) = rx.recv() {
        let mut buf = Vec::with_capacity(1024);
        message.encode_cdr(&mut buf);
        match publishers[topic].put(buf).wait() {
            Ok(()) => put += 1,
            Err(e) => {
                let n = shared.put_errors.fetch_add(1, Ordering::Relaxed) + 1;
                if n.is_power_of_two() {
                    tracing::warn!(
                        "bridge-zenoh: put on `{}`: {e} ({n} so far)",
                        publishers[topic].key_expr()
                    );
                }
            }
        }
    }
    put
}

/// The bus thread's ports and queues.
struct Ports<'a> {
    inputs: &'a mut [Box<dyn AnySubscriber>],
    health: &'a mut BusPublisher<Health>,
    commands: &'a mut BusPublisher<MotorCommand>,
    command_rx: &'a Receiver<MotorCommand>,
    tx: &'a Sender<(usize, AnyMessage)>,
    shared: &'a Shared,
}

/// Drains the bus every millisecond into the queue to Zenoh, and puts Zenoh's commands on the
/// bus as they come, until the run's last tick has passed (and its last outputs with it), a
/// stop is asked for, or the run's `/clock` falls silent.
fn bus_loop(node: &NodeArgs, last_tick: u64, ports: &mut Ports) -> Result<Counts> {
    let mut watch = RunWatch::new(PROCESS, node, last_tick)?;
    let mut counts = Counts::default();
    let mut received = Vec::new();
    // (t_valid, t_pub, seq) of the commands the bridge put on the bus itself.
    let mut own: VecDeque<(u64, u64, u64)> = VecDeque::with_capacity(ECHO_MEMORY);
    let mut next_seq = 0;
    loop {
        let previous = watch.latest_tick_ns();
        for (i, input) in ports.inputs.iter_mut().enumerate() {
            input.drain(&mut received)?;
            for message in received.drain(..) {
                watch.saw(&message);
                if let AnyMessage::MotorCommand(c) = &message {
                    if own.contains(&(c.t_valid_ns, c.t_pub_ns, c.seq)) {
                        counts.echoes += 1;
                        continue;
                    }
                }
                match ports.tx.try_send((i, message)) {
                    Ok(()) => counts.handed += 1,
                    Err(TrySendError::Full(_)) => counts.queue_drops += 1,
                    Err(TrySendError::Disconnected(_)) => anyhow::bail!("the forwarder thread has stopped"),
                }
            }
        }
        counts.bus_gaps = ports.inputs.iter().map(|i| i.lost()).sum();
        if let Some((t, report_due)) = watch.new_tick(previous) {
            counts.ticks += 1;
            if report_due {
                report(ports, &counts, t, watch.now_ns())?;
            }
        }
        if watch.over() {
            return Ok(counts);
        }
        // Waits for a command from Zenoh instead of sleeping, so a command reaches the bus as
        // soon as it arrives; the bus is drained again within a millisecond either way.
        match ports.command_rx.recv_timeout(Duration::from_millis(1)) {
            Ok(first) => {
                for c in std::iter::once(first).chain(ports.command_rx.try_iter()) {
                    let t_pub = watch.now_ns();
                    ports.commands.send(c, t_pub)?;
                    if own.len() == ECHO_MEMORY {
                        own.pop_front();
                    }
                    own.push_back((c.t_valid_ns, t_pub, next_seq));
                    next_seq += 1;
                    counts.commands_in += 1;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => anyhow::bail!("the Zenoh command subscriber has gone"),
        }
    }
}

/// `/health/bridge-zenoh`: the ticks seen, the samples not forwarded either way (`drops`), the
/// bus's share of them (`sequence_gaps`) and the malformed commands (`rejected_samples`).
fn report(ports: &mut Ports, counts: &Counts, t_k: u64, t_pub: u64) -> Result<()> {
    let h = Health {
        t_valid_ns: t_k,
        ticks: counts.ticks,
        drops: counts.drops(ports.shared),
        sequence_gaps: counts.bus_gaps,
        rejected_samples: ports.shared.malformed.load(Ordering::Relaxed),
        pid: std::process::id(),
        contract_version: CONTRACT_VERSION,
        ..Default::default()
    };
    ports.health.send(h, t_pub)?;
    Ok(())
}
