//! `fsvd sim`: the scenario offline, recorded to one MCAP file.

use anyhow::{Context, Result};
use clap::Args;
use fsvd::eval::montecarlo::{Case, MonteCarlo, RunResult};
use fsvd::eval::TruthEvaluator;
use fsvd::filters::{make_filter, AidingSet};
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::CONTRACT_VERSION;
use fsvd::recording::{McapLogWriter, RecordError, RunMetadata, GIT_REVISION};
use fsvd::sim::offline::{filter_context, OfflineRun, Sink};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct SimArgs {
    /// Built-in scenario name or path to a scenario TOML file.
    #[arg(long, default_value = "reference-flight-v1")]
    scenario: String,
    /// Seed of every random stream (overrides the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Duration in seconds (overrides the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// Output MCAP file.
    #[arg(long, default_value = "logs/sim.mcap")]
    out: PathBuf,
    /// Comma-separated filters to run beside the simulation (e.g. `ins`).
    #[arg(long, value_delimiter = ',')]
    filters: Vec<String>,
    /// Aiding set of the filters: thesis | full.
    #[arg(long, default_value = "thesis")]
    aiding: AidingSet,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Records every message and evaluates the filters against truth on the way.
struct McapSink {
    writer: McapLogWriter,
    evaluator: TruthEvaluator,
}

impl Sink for McapSink {
    type Error = RecordError;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), RecordError> {
        self.evaluator.observe(topic, &message);
        // Offline the recorder receives each message when it is published.
        let log_time = message.t_pub_ns();
        self.writer.write(topic, &message, log_time)
    }
}

pub fn run(args: SimArgs) -> Result<()> {
    let cfg = super::nodes::resolve_config(&args.scenario, args.seed, args.duration)?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create output folder {}", dir.display()))?;
    }
    let metadata = RunMetadata {
        seed: cfg.scenario.seed,
        scenario: cfg.scenario.name.clone(),
        config_toml: cfg.to_toml(),
        clock_mode: "offline".to_string(),
        git_revision: GIT_REVISION.to_string(),
        contract_version: CONTRACT_VERSION,
        command_line: std::env::args().collect::<Vec<_>>().join(" "),
    };
    let started = Instant::now();
    let mut sink = McapSink {
        writer: McapLogWriter::create(&args.out, &metadata)?,
        evaluator: TruthEvaluator::new(&args.filters),
    };
    let ctx = filter_context(&cfg, args.aiding);
    let filters = args
        .filters
        .iter()
        .map(|f| make_filter(f, &ctx))
        .collect::<Result<Vec<_>, _>>()
        .map_err(anyhow::Error::msg)?;
    let mut run = OfflineRun::with_filters(&cfg, filters).map_err(anyhow::Error::msg)?;
    run.run(&mut sink)?;
    let messages = sink.writer.messages_written();
    let path = sink.writer.finish()?;
    let wall_s = started.elapsed().as_secs_f64();
    // One run through the Monte Carlo's aggregation gives the same window figures.
    let mut evaluation = MonteCarlo::new(&cfg, Case::Identical, args.aiding, &args.filters, 1);
    evaluation.add(RunResult {
        errors: std::mem::take(&mut sink.evaluator.errors),
        tick_cpu_ns: run.estimators.iter().map(|e| e.tick_cpu_ns.clone()).collect(),
    });
    let figures: serde_json::Map<String, serde_json::Value> = evaluation
        .filters
        .iter()
        .map(|f| (f.name.clone(), serde_json::json!(evaluation.figures(f))))
        .collect();
    if args.json {
        let summary = serde_json::json!({
            "scenario": cfg.scenario.name,
            "seed": cfg.scenario.seed,
            "duration_s": cfg.scenario.duration_s,
            "messages": messages,
            "wall_s": wall_s,
            "out": path.display().to_string(),
            "window_s": cfg.scenario.evaluation_window_s,
            "filters": figures,
        });
        println!("{summary}");
    } else {
        eprintln!(
            "fsvd sim: {} seed {} — {:.0} s simulated in {:.2} s wall, {} messages → {}",
            cfg.scenario.name,
            cfg.scenario.seed,
            cfg.scenario.duration_s,
            wall_s,
            messages,
            path.display()
        );
        let [t0, t1] = cfg.scenario.evaluation_window_s;
        for (name, f) in &figures {
            let v = |k: &str| f[k].as_f64().unwrap_or(f64::NAN);
            eprintln!(
                "  {name:>5}: position {:.3} m, velocity {:.3} m/s, attitude {:.3}° against truth ({t0:.0}–{t1:.0} s); NEES {:.1}/{:.1}/{:.1}; {:.0} µs per tick",
                v("pos_err_mean_m"),
                v("vel_err_mean_mps"),
                v("att_err_mean_deg"),
                v("nees_pos_median"),
                v("nees_vel_median"),
                v("nees_att_median"),
                v("tick_us_median")
            );
        }
    }
    Ok(())
}
