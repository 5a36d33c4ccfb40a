//! Command-line shells. Errors end here: one line on stderr, a non-zero exit, never a panic.

mod montecarlo;
mod sim;

use clap::{Parser, Subcommand};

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
}

pub fn main() -> i32 {
    let cli = Cli::parse();
    init_logging();
    let result = match cli.command {
        Command::Sim(args) => sim::run(args),
        Command::Montecarlo(args) => montecarlo::run(args),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("fsvd: error: {}", one_line(&e));
            2
        }
    }
}

/// The error and its causes on one line.
fn one_line(e: &anyhow::Error) -> String {
    e.chain()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(": ")
        .replace('\n', " ")
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("FSVD_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}
