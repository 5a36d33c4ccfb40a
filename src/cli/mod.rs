//! Command-line shells. Errors end here: one line on stderr, a non-zero exit, never a panic.

/// Set by `fsvd launch` on its children, to its pid: they wait out the connection phase, where
/// a process started by hand that hears nobody ends at `--duration`, and they end with it.
const LAUNCHED_ENV: &str = "FSVD_LAUNCHED";

/// A child of `fsvd launch` ends with it: the kernel sends it SIGTERM when the launcher dies,
/// even by SIGKILL, and the stop handlers turn that into a clean end (the recorder closes
/// its log).
fn end_with_the_launcher() {
    let Some(launcher) = std::env::var(LAUNCHED_ENV).ok().and_then(|v| v.parse::<i32>().ok()) else {
        return;
    };
    // SAFETY: prctl(PR_SET_PDEATHSIG), getppid and raise concern this process only.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
        // The launcher died before the call: nothing will signal, so stop now.
        if libc::getppid() != launcher {
            libc::raise(libc::SIGTERM);
        }
    }
}

mod bridge;
mod checks;
mod contract;
mod eval;
mod export;
mod feedback;
mod import;
mod inspect;
mod launch;
mod montecarlo;
mod nodes;
mod replay;
mod side_process;
mod sim;
mod summary;

use clap::{Parser, Subcommand};
use fsvd::runtime::Participant;

#[derive(Parser)]
#[command(
    name = "fsvd",
    version,
    about = "Full State Vehicle Dynamics navigation beside an INS/GPS baseline"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario offline in one process (no bus) and record it to MCAP.
    Sim(sim::SimArgs),
    /// Monte Carlo over seeded flights: every filter against truth, with plots.
    Montecarlo(montecarlo::MonteCarloArgs),
    /// Start a whole run as separate processes on the bus, supervise it, summarise it.
    Launch(launch::LaunchArgs),
    /// Replay a recorded log's inputs through the estimators on the bus into a new log.
    Replay(replay::ReplayArgs),
    /// What a log holds: metadata, topics and rates, gaps, deadlines, rejections, damage.
    Inspect(inspect::InspectArgs),
    /// Convert a recorded drive of another format into an MCAP log of the contract's topics.
    #[command(subcommand)]
    Import(import::ImportSource),
    /// Every estimate in a log against its truth or reference: figures, JSON, plots.
    Eval(eval::EvalArgs),
    /// The bus contract as a Python module or a C header, for a peer in another language.
    Contract(contract::ContractArgs),
    /// A recorded log with the Foxglove view's channels beside its own (map, 3D, errors).
    #[command(subcommand)]
    Export(export::ExportFormat),
    /// Process: a run's bus served to a viewer (Foxglove) or forwarded to Zenoh, beside the run,
    /// never holding it back.
    Bridge(bridge::BridgeArgs),
    /// Process: the truth simulator (500 Hz) and coordinator of the stepped clock.
    Truth(nodes::NodeArgs),
    /// Process: one sensor emulator.
    Sensor(nodes::sensor::SensorArgs),
    /// Process: the flight controller (100 Hz).
    Control(nodes::NodeArgs),
    /// Process: the replayer of a recorded log, coordinator of a replay's stepped clock.
    Play(nodes::replay::PlayArgs),
    /// Process: the estimator daemon for one filter.
    Estimate(nodes::estimate::EstimateArgs),
    /// Process: the recorder of every topic to MCAP.
    Record(nodes::record::RecordArgs),
}

pub fn main() -> i32 {
    let cli = Cli::parse();
    // A process of a run logs to stderr and to its file in the run's log folder.
    let node: Option<(&nodes::NodeArgs, String)> = match &cli.command {
        Command::Truth(a) => Some((a, Participant::Truth.name())),
        Command::Control(a) => Some((a, Participant::Control.name())),
        Command::Record(a) => Some((&a.node, Participant::Record.name())),
        Command::Play(a) => Some((&a.node, Participant::Replayer.name())),
        Command::Sensor(a) => Some((&a.node, Participant::Sensor(a.kind).name())),
        Command::Estimate(a) => Some((&a.node, Participant::Estimator(a.filter).name())),
        Command::Bridge(a) => Some((&a.node, bridge::process_name(a).to_string())),
        _ => None,
    };
    let name = node
        .as_ref()
        .map(|(_, n)| n.clone())
        .unwrap_or_else(|| "fsvd".to_string());
    let file = match node.as_ref().map(|(a, n)| nodes::log_file(a, n)) {
        Some(Ok(f)) => f,
        Some(Err(e)) => {
            eprintln!("fsvd: error: {}", one_line(&e));
            return 2;
        }
        None => None,
    };
    init_logging(file, node.is_some().then_some(name.as_str()));
    if matches!(
        cli.command,
        Command::Sim(_)
            | Command::Montecarlo(_)
            | Command::Inspect(_)
            | Command::Eval(_)
            | Command::Import(_)
            | Command::Export(_)
            | Command::Contract(_)
    ) {
        end_quietly_when_stdout_closes();
    }
    if node.is_some() {
        fsvd::runtime::install_stop_handlers();
        end_with_the_launcher();
    }
    let result = match cli.command {
        Command::Sim(args) => sim::run(args),
        Command::Montecarlo(args) => montecarlo::run(args),
        Command::Launch(args) => launch::run(args),
        Command::Truth(args) => nodes::truth::run(args),
        Command::Sensor(args) => nodes::sensor::run(args),
        Command::Control(args) => nodes::control::run(args),
        Command::Estimate(args) => nodes::estimate::run(args),
        Command::Record(args) => nodes::record::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Import(source) => import::run(source),
        Command::Play(args) => nodes::replay::run(args),
        Command::Contract(args) => contract::run(args),
        Command::Export(format) => export::run(format),
        Command::Bridge(args) => bridge::run(args),
    };
    match result {
        Ok(()) => 0,
        Err(e) if is_requested_stop(&e) => {
            // SIGINT/SIGTERM asked this process to stop: a clean end, files closed.
            tracing::info!("stopped on request (SIGINT/SIGTERM)");
            0
        }
        Err(e) => {
            let line = one_line(&e);
            // Into the process's log file; stderr gets the line below once.
            tracing::error!(target: "exit", "{line}");
            eprintln!(
                "fsvd{}: error: {line}",
                if name == "fsvd" {
                    String::new()
                } else {
                    format!(" {name}")
                }
            );
            2
        }
    }
}

/// A command that only prints ends at its first write into a pipe whose reader has gone
/// (`| head -1`), by SIGPIPE's default action — quietly, status 141 in a shell — where Rust's
/// ignored SIGPIPE made `println!` panic. Commands that supervise processes keep it ignored
/// and write their summary with `print_line`, so they never die half-way through a run.
fn end_quietly_when_stdout_closes() {
    // SAFETY: resets one signal's disposition to the default before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// One line on stdout; nobody left to read it (a closed pipe) is no error.
pub fn print_line(line: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{line}").and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        result => Ok(result?),
    }
}

fn is_requested_stop(e: &anyhow::Error) -> bool {
    matches!(
        e.downcast_ref::<fsvd::runtime::stepped::SteppedError>(),
        Some(fsvd::runtime::stepped::SteppedError::Stopped)
    )
}

/// The error and its causes on one line, any quoted input in it cut short.
fn one_line(e: &anyhow::Error) -> String {
    let line = e.chain().map(|c| c.to_string()).collect::<Vec<_>>().join(": ");
    fsvd::config::clip_quoted(&line.replace('\n', " "), fsvd::config::QUOTE_CHARS)
}

/// Logging through `tracing` only: stderr (warnings and errors for a process of a run, whose
/// stderr the launcher shares) and, for a process, its log file at `FSVD_LOG` (default info).
fn init_logging(file: Option<std::fs::File>, process: Option<&str>) {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::{fmt, EnvFilter, Layer};
    let level = || EnvFilter::try_from_env("FSVD_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    // iceoryx2 warns in every process that it runs on its default configuration, which is
    // this project's choice: its log file keeps that, stderr only its errors.
    let stderr_level = if process.is_some() {
        EnvFilter::new("warn,exit=off,iceoryx2_bb_loggers=error")
    } else {
        EnvFilter::new("info,exit=off,iceoryx2_bb_loggers=error")
    };
    let stderr = fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .with_filter(stderr_level);
    let file = file.map(|f| {
        fmt::layer()
            .with_writer(std::sync::Mutex::new(f))
            .with_ansi(false)
            .with_target(false)
            .with_filter(level())
    });
    tracing_subscriber::registry().with(stderr).with(file).init();
}
