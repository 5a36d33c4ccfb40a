//! `fsvd bridge --foxglove`: a run's bus served to Foxglove over its WebSocket protocol
//! (`foxglove.websocket.v1`, the Foxglove SDK's server). Every contract topic goes out as it is
//! (CDR, `ros2msg` schema, as in the logs), and beside them the view's derived channels
//! (`fsvd::view`: map fixes, poses, frame transforms, errors against truth).
//!
//! Two threads and the SDK's runtime: the bus thread owns the iceoryx2 ports (they are
//! `!Send`), drains every topic each millisecond and hands the samples to the viewer thread
//! over a bounded queue; the viewer thread derives, encodes and logs them to the SDK, whose
//! server runs on a tokio runtime of its own. Nothing waits on a viewer: a full queue drops the
//! new sample (counted), the SDK drops a slow client's oldest messages, and the bus's own
//! subscribers lose their oldest samples when the bridge falls behind (counted from sequence
//! gaps). The bridge takes no part in the stepped clock's acks, so it never holds a run back,
//! and it takes no claim on the run's prefix: it watches a run, it is not one of its
//! participants. Its counts go out on `/health/bridge` at 1 Hz of run time.

use super::bus_side::{cpu_seconds, tap, RunWatch};
use crate::cli::nodes::NodeArgs;
use crate::cli::side_process::SideProcess;
use anyhow::{Context as _, Result};
use clap::Args;
use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use fsvd::bus::{AnySubscriber, BusPublisher};
use fsvd::config::RunConfig;
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::TICK_NS;
use fsvd::messages::*;
use fsvd::view::{Derived, Deriver};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

/// The bridge's name in a run: its health topic and its log file.
pub const PROCESS: &str = "bridge";
/// Foxglove's own default port for its WebSocket protocol.
pub const DEFAULT_PORT: u16 = 8765;

/// The flags that ask for the Foxglove bridge, shared by `fsvd bridge`, `fsvd launch` and
/// `fsvd replay`.
#[derive(Args, Debug, Clone, Copy, PartialEq, Eq)]
pub struct FoxgloveArgs {
    /// Serve the run to Foxglove (WebSocket, `foxglove.websocket.v1`) while it goes.
    #[arg(long)]
    pub foxglove: bool,
    /// Port of the Foxglove WebSocket server on 127.0.0.1 (0: any free one, printed at start).
    #[arg(long, default_value_t = DEFAULT_PORT)]
    pub foxglove_port: u16,
}

impl FoxgloveArgs {
    /// The extra process a launch or a replay starts beside its roster, if asked for: its
    /// subcommand and flags, before the run's common ones. The port is tried first, so a port
    /// in use is one clear line before any process starts rather than a bridge that dies.
    pub fn side_process(&self) -> Result<Option<SideProcess>> {
        if !self.foxglove {
            return Ok(None);
        }
        if self.foxglove_port != 0 {
            std::net::TcpListener::bind(("127.0.0.1", self.foxglove_port)).with_context(|| {
                format!(
                    "--foxglove-port {0}: cannot listen on 127.0.0.1:{0} (choose another port)",
                    self.foxglove_port
                )
            })?;
        }
        Ok(Some(SideProcess {
            name: PROCESS.to_string(),
            // A viewer joins a run in progress: the run need not wait for it.
            ready_first: false,
            args: vec![
                "bridge".to_string(),
                "--foxglove".to_string(),
                "--foxglove-port".to_string(),
                self.foxglove_port.to_string(),
            ],
        }))
    }
}

/// One sample handed to the viewer thread: its topic (an index into the topic table), the
/// message and the time the bridge received it by, on the run's clock.
struct Sample {
    topic: usize,
    message: AnyMessage,
    log_time_ns: u64,
}

/// Serves the run on `node`'s bus to Foxglove until it ends, handing at most `queue` samples to
/// the viewer thread at a time.
pub fn run(node: &NodeArgs, foxglove: &FoxgloveArgs, queue: usize) -> Result<()> {
    node.run.validate()?;
    let cfg = node.run.config()?;
    let (bus, mut inputs) = tap(PROCESS, node)?;
    let names: Arc<Vec<String>> = Arc::new(inputs.iter().map(|i| i.topic().to_string()).collect());
    let mut health = bus.publisher::<Health>(&topics::health(PROCESS))?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bridge-ws")
        .enable_all()
        .build()
        .context("cannot start the WebSocket server's runtime")?;
    let ctx = Context::new();
    let server = runtime
        .block_on(
            WebSocketServer::new()
                .name(format!("fsvd {}", node.prefix))
                .bind("127.0.0.1", foxglove.foxglove_port)
                .context(&ctx)
                .start(),
        )
        .with_context(|| format!("cannot serve Foxglove on 127.0.0.1:{}", foxglove.foxglove_port))?;
    eprintln!(
        "fsvd bridge: Foxglove on ws://127.0.0.1:{} (run `{}`)",
        server.port(),
        node.prefix
    );
    tracing::info!(port = server.port(), "serving Foxglove");

    let (tx, rx) = bounded::<Sample>(queue);
    let viewer = {
        let (ctx, names, cfg) = (ctx.clone(), names.clone(), cfg.clone());
        std::thread::Builder::new()
            .name("bridge-view".to_string())
            .spawn(move || view_thread(&ctx, &names, &cfg, &rx))
            .context("cannot start the viewer thread")?
    };
    let result = bus_loop(node, &cfg, &mut inputs, &mut health, &tx);
    drop(tx);
    let logged = viewer.join().unwrap_or_else(|_| {
        tracing::error!("bridge: its viewer thread panicked");
        0
    });
    // Clients are told the server goes; their tasks end with the runtime.
    drop(server.stop());
    runtime.shutdown_timeout(Duration::from_secs(1));
    let counts = result?;
    tracing::info!(
        handed = counts.handed,
        logged,
        queue_drops = counts.queue_drops,
        bus_gaps = counts.bus_gaps,
        cpu_s = cpu_seconds(),
        "bridge closed"
    );
    if counts.drops() > 0 {
        tracing::warn!(
            "bridge: {} samples not shown: {} dropped at its queue to the viewer thread, {} lost on the bus to its full buffers",
            counts.drops(),
            counts.queue_drops,
            counts.bus_gaps
        );
    }
    Ok(())
}

/// What the bus thread did with the samples it received.
#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    handed: u64,
    /// Refused by the full queue to the viewer thread.
    queue_drops: u64,
    /// Lost to the bridge's own full subscriber buffers (sequence gaps).
    bus_gaps: u64,
    ticks: u64,
}

impl Counts {
    fn drops(&self) -> u64 {
        self.queue_drops + self.bus_gaps
    }
}

/// Drains the bus every millisecond into the queue until the run's last tick has passed (and
/// its last outputs with it), a stop is asked for, or the run's `/clock` falls silent.
fn bus_loop(
    node: &NodeArgs,
    cfg: &RunConfig,
    inputs: &mut [Box<dyn AnySubscriber>],
    health: &mut BusPublisher<Health>,
    tx: &Sender<Sample>,
) -> Result<Counts> {
    let mut watch = RunWatch::new(PROCESS, node, cfg.scenario.ticks() * TICK_NS)?;
    let mut counts = Counts::default();
    let mut received = Vec::new();
    let mut round: Vec<(usize, AnyMessage)> = Vec::new();
    loop {
        let previous = watch.latest_tick_ns();
        for (i, input) in inputs.iter_mut().enumerate() {
            input.drain(&mut received)?;
            round.extend(received.drain(..).map(|m| (i, m)));
        }
        counts.bus_gaps = inputs.iter().map(|i| i.lost()).sum();
        for (_, m) in &round {
            watch.saw(m);
        }
        let log_time_ns = watch.now_ns();
        for (topic, message) in round.drain(..) {
            match tx.try_send(Sample {
                topic,
                message,
                log_time_ns,
            }) {
                Ok(()) => counts.handed += 1,
                Err(TrySendError::Full(_)) => counts.queue_drops += 1,
                Err(TrySendError::Disconnected(_)) => anyhow::bail!("the viewer thread has stopped"),
            }
        }
        if let Some((t, report_due)) = watch.new_tick(previous) {
            counts.ticks += 1;
            if report_due {
                report(health, &counts, t, log_time_ns)?;
            }
        }
        if watch.over() {
            return Ok(counts);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// `/health/bridge`: the ticks seen and the samples not shown (`drops`: the queue's and the
/// bus's; `sequence_gaps`: the bus's alone).
fn report(health: &mut BusPublisher<Health>, counts: &Counts, t_k: u64, t_pub: u64) -> Result<()> {
    let h = Health {
        t_valid_ns: t_k,
        ticks: counts.ticks,
        drops: counts.drops(),
        sequence_gaps: counts.bus_gaps,
        pid: std::process::id(),
        contract_version: CONTRACT_VERSION,
        ..Default::default()
    };
    health.send(h, t_pub)?;
    Ok(())
}

/// The viewer thread: each sample out on its contract channel and, derived, on the view's
/// channels; encoded only for channels a client has subscribed to. Returns the messages logged.
fn view_thread(ctx: &Arc<Context>, names: &[String], cfg: &RunConfig, rx: &Receiver<Sample>) -> u64 {
    let mut deriver = Deriver::new(cfg);
    let mut channels: HashMap<String, Option<Arc<RawChannel>>> = HashMap::new();
    let mut derived: Vec<Derived> = Vec::new();
    let mut buf = Vec::with_capacity(1024);
    let mut logged = 0;
    while let Ok(s) = rx.recv() {
        let topic = &names[s.topic];
        let meta = PartialMetadata::with_log_time(s.log_time_ns);
        let contract = channel(ctx, &mut channels, topic, || {
            (
                Some(Schema::new(
                    s.message.schema_name(),
                    "ros2msg",
                    s.message.schema_text().into_bytes(),
                )),
                "cdr",
            )
        });
        if let Some(c) = contract.filter(|c| c.has_sinks()) {
            buf.clear();
            s.message.encode_cdr(&mut buf);
            c.log_with_meta(&buf, meta);
            logged += 1;
        }
        deriver.derive(topic, &s.message, &mut derived);
        for d in derived.drain(..) {
            let message = &d.message;
            let Some(c) = channel(ctx, &mut channels, &d.topic, || {
                (message.schema(), message.message_encoding())
            })
            .filter(|c| c.has_sinks()) else {
                continue;
            };
            buf.clear();
            match message.encode(&mut buf) {
                Ok(()) => {
                    c.log_with_meta(&buf, meta);
                    logged += 1;
                }
                Err(e) => tracing::warn!("bridge: {}: {e}", d.topic),
            }
        }
    }
    logged
}

/// The SDK channel of `topic`, advertised to clients when first seen; `None` (and one warning)
/// if the SDK refuses it.
fn channel(
    ctx: &Arc<Context>,
    channels: &mut HashMap<String, Option<Arc<RawChannel>>>,
    topic: &str,
    schema: impl FnOnce() -> (Option<Schema>, &'static str),
) -> Option<Arc<RawChannel>> {
    if let Some(c) = channels.get(topic) {
        return c.clone();
    }
    let (schema, encoding) = schema();
    let built = ChannelBuilder::new(topic)
        .context(ctx)
        .schema(schema)
        .message_encoding(encoding)
        .build_raw();
    let c = match built {
        Ok(c) => Some(c),
        Err(e) => {
            tracing::warn!("bridge: topic `{topic}` not served: {e}");
            None
        }
    };
    channels.insert(topic.to_string(), c.clone());
    c
}
