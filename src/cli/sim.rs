//! `fsvd sim`: the scenario offline, recorded to one MCAP file.

use super::feedback::{add_feedback_filter, recorded_feedback, set_feedback, FeedbackSource};
use super::summary::{print_filter_lines, print_tracking_line, window_figures};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::config::Outage;
use fsvd::eval::montecarlo::RunResult;
use fsvd::eval::TruthEvaluator;
use fsvd::filters::filter_context;
use fsvd::filters::{check_aiding, check_vehicle, make_filter, AidingSet, FilterKind};
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::topics::Sink;
use fsvd::messages::CONTRACT_VERSION;
use fsvd::recording::{McapLogWriter, RecordError, RunMetadata, RunSetup, GIT_REVISION};
use fsvd::sim::offline::OfflineRun;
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
    #[arg(long, value_enum, value_delimiter = ',')]
    filters: Vec<FilterKind>,
    /// What the flight controller flies on, over the controller file's `feedback`; the named
    /// filter joins `--filters` when missing.
    #[arg(long, value_enum)]
    feedback: Option<FeedbackSource>,
    /// Aiding set of the filters: thesis or full on the quadrotor, ground or ground-no-odometer on a car.
    #[arg(long, value_enum, default_value_t = AidingSet::Thesis)]
    aiding: AidingSet,
    /// Withhold the GNSS and barometer samples valid in [START, END) s from the filters (the
    /// magnetometer stays).
    #[arg(long)]
    aid_outage: Option<Outage>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Overwrite an existing output file.
    #[arg(long)]
    force: bool,
}

/// Records every message and evaluates the filters against truth on the way.
struct McapSink {
    writer: McapLogWriter,
    evaluator: TruthEvaluator,
    /// Per filter (`/estimate/<filter>`): when it first gave an estimate with a position, s
    /// (`init_time_s`, as `eval::report::init_times` reads it from a log).
    starts: Vec<(String, Option<f64>)>,
}

impl Sink for McapSink {
    type Error = RecordError;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), RecordError> {
        self.evaluator.observe(topic, &message);
        if let AnyMessage::Estimate(e) = &message {
            if let Some((_, start @ None)) = self.starts.iter_mut().find(|(t, _)| t == topic) {
                if e.p_n_m.iter().all(|v| v.is_finite()) {
                    *start = Some(e.t_valid_ns as f64 * 1e-9);
                }
            }
        }
        // Offline the recorder receives each message when it is published.
        let log_time = message.t_pub_ns();
        self.writer.write(topic, &message, log_time)
    }
}

pub fn run(mut args: SimArgs) -> Result<()> {
    let mut cfg = super::nodes::resolve_config(&args.scenario, args.seed, args.duration)?;
    if let Some(o) = args.aid_outage {
        cfg.sensors.aid_outages_s.push([o.start_s, o.end_s]);
    }
    if let Some(source) = args.feedback {
        set_feedback(&mut cfg, source)?;
        add_feedback_filter(Some(source), &mut args.filters);
    }
    let car = cfg.scenario.trajectory.is_car();
    if !args.filters.is_empty() {
        check_aiding(args.aiding, car)?;
    }
    for f in &args.filters {
        check_vehicle(*f, car)?;
    }
    super::checks::distinct_filters(&args.filters)?;
    super::checks::output_file(
        &args.out,
        &super::checks::scenario_inputs(&args.scenario, &cfg),
        args.force,
    )?;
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
        feedback: recorded_feedback(&cfg, true),
        setup: RunSetup::of_run(&cfg, args.aiding, &args.filters),
    };
    let names = FilterKind::names(&args.filters);
    let started = Instant::now();
    let mut sink = McapSink {
        writer: McapLogWriter::create(&args.out, &metadata)?,
        evaluator: TruthEvaluator::new(&names).with_tracking(&cfg),
        starts: names
            .iter()
            .map(|n| (fsvd::messages::topics::estimate(n), None))
            .collect(),
    };
    let ctx = filter_context(&cfg, args.aiding);
    let filters = args.filters.iter().map(|f| make_filter(*f, &ctx)).collect();
    let mut run = OfflineRun::with_filters(&cfg, filters)?;
    run.run(&mut sink)?;
    let messages = sink.writer.messages_written();
    let path = sink.writer.finish()?;
    let wall_s = started.elapsed().as_secs_f64();
    let tracking = sink.evaluator.tracking();
    let result = RunResult {
        errors: std::mem::take(&mut sink.evaluator.errors),
        standing: std::mem::take(&mut sink.evaluator.standing),
        tick_cpu_ns: run.estimators.iter().map(|e| e.tick_cpu_ns.clone()).collect(),
        tracking,
    };
    let mut figures = window_figures(&cfg, args.aiding, &names, result);
    // Each filter's start, as `fsvd eval` and the replay's summary give it (NaN, null in
    // JSON, for one that never started).
    for (name, (_, start)) in names.iter().zip(&sink.starts) {
        figures
            .entry(name.clone())
            .or_default()
            .insert("init_time_s", start.unwrap_or(f64::NAN));
    }
    if args.json {
        let summary = serde_json::json!({
            "scenario": cfg.scenario.name,
            "seed": cfg.scenario.seed,
            "duration_s": cfg.scenario.duration_s,
            "messages": messages,
            "wall_s": wall_s,
            "out": path.display().to_string(),
            "window_s": cfg.scenario.evaluation_window_s,
            "feedback": metadata.feedback,
            "tracking": tracking.map(|t| t.to_json()),
            "filters": figures,
        });
        println!("{summary}");
    } else {
        let flown_on = metadata
            .feedback
            .as_ref()
            .map(|f| format!(", flown on {f}"))
            .unwrap_or_default();
        eprintln!(
            "fsvd sim: {} seed {} — {:.0} s simulated in {:.2} s wall{flown_on}, {} messages → {}",
            cfg.scenario.name,
            cfg.scenario.seed,
            cfg.scenario.duration_s,
            wall_s,
            messages,
            path.display()
        );
        print_filter_lines(&cfg, &figures, fsvd::eval::log::Against::Truth);
        print_tracking_line(&cfg, tracking.as_ref());
    }
    Ok(())
}
