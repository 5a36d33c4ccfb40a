//! `fsvd replay FILE.mcap`: a recorded run's inputs back onto the bus — the replayer in place
//! of truth, sensors and controller — with the named estimator daemons and a recorder writing
//! a new log; then the same summary as `fsvd launch`, from the new log.

use super::launch::{run_roster, summarise, unique_run_name, RunProgress, Summary};
use super::nodes::{ClockMode, Inputs, NodeArgs, RunArgs};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::bus::{Bus, BusLimits};
use fsvd::config::RunConfig;
use fsvd::filters::{check_aiding, check_vehicle, default_filters, AidingSet, FilterKind};
use fsvd::messages::topics;
use fsvd::recording::replay::{Outage, ReplayPlan, Withheld, REPLAYED_TOPICS};
use fsvd::recording::{McapLog, MetadataRecord, RunSetup};
use fsvd::runtime::Participant;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct ReplayArgs {
    /// The recorded log.
    pub file: PathBuf,
    /// Clock of the replay: stepped (deterministic, as fast as the machine allows) or scaled
    /// (the recorded timing at `--speed` times real time).
    #[arg(long, value_enum, default_value_t = ClockMode::Stepped)]
    pub clock: ClockMode,
    /// Speed of the scaled clock: run seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Filters to run (default: those the log holds estimates of).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub filters: Option<Vec<FilterKind>>,
    /// The vehicle the log is of (default: the one its metadata or configuration says;
    /// required for a log that says neither).
    #[arg(long, value_enum)]
    pub vehicle: Option<Vehicle>,
    /// Aiding set (default: the recorded run's, else thesis).
    #[arg(long, value_enum)]
    pub aiding: Option<AidingSet>,
    /// Withhold the GNSS samples valid in START:END, seconds from the log's start.
    #[arg(long)]
    pub gnss_outage: Option<Outage>,
    /// Withhold the GNSS and barometer samples valid in [START, END), seconds from the log's
    /// start (the magnetometer stays).
    #[arg(long)]
    pub aid_outage: Option<Outage>,
    /// The new log (default `logs/<run>/<run>.mcap`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seconds a participant may take to ack a tick before the replay aborts.
    #[arg(long, default_value_t = 5.0)]
    pub ack_timeout: f64,
    /// The largest gap between two reference samples the summary interpolates across, ms
    /// (above 0, at most 10 000), as `fsvd eval --reference-gap-ms`.
    #[arg(long = "reference-gap-ms", value_name = "MS", default_value = "200", value_parser = fsvd::eval::ground::parse_reference_gap_ms)]
    pub reference_gap_ns: u64,
    /// Print the summary as one JSON object on one line, the only output on stdout.
    #[arg(long)]
    pub json: bool,
    /// Overwrite an existing output file (never the log replayed).
    #[arg(long)]
    pub force: bool,
    #[command(flatten)]
    pub foxglove: super::bridge::foxglove::FoxgloveArgs,
    #[command(flatten)]
    pub zenoh: super::bridge::zenoh::ZenohArgs,
}

/// What a log is of (LOGS.md, "The vehicle").
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Vehicle {
    Quadrotor,
    Car,
}

/// Whether the log is a car's: `--vehicle` where given, else its metadata's `vehicle`, else
/// its configuration's trajectory; a log with neither a `vehicle` nor a configuration says
/// nothing, and then `--vehicle` is required.
pub fn log_vehicle(metadata: &MetadataRecord, setup: &RunSetup, given: Option<Vehicle>, file: &Path) -> Result<bool> {
    if let Some(v) = given {
        return Ok(v == Vehicle::Car);
    }
    if setup.car {
        return Ok(true);
    }
    match metadata.get("config") {
        Some(text) => Ok(RunConfig::from_recorded("", text).is_ok_and(|c| c.scenario.trajectory.is_car())),
        None => anyhow::bail!(
            "{}: the log records no configuration and no vehicle: say which with --vehicle quadrotor or --vehicle car",
            file.display()
        ),
    }
}

/// The defaults of a car's log where it gives none (LOGS.md): the built-in origin and window,
/// the car's sensors as measured on the comma2k19 drive (`drive::car_sensors`), the GNSS
/// latencies not timed (0 ± 0.1 s).
fn car_defaults() -> Result<RunConfig> {
    let mut cfg = RunConfig::builtin("reference-flight-v1")?;
    cfg.scenario.name = "car".to_string();
    cfg.sensors =
        fsvd::recording::drive::car_sensors(&fsvd::recording::drive::LatencyCalibration::measure(&[], &[], &[]));
    Ok(cfg)
}

/// The run configuration a log recorded, every key it leaves out at its vehicle's default,
/// lasting until `end_ns`, its evaluation window cut to fit. A log without one, or with an
/// empty or section-less one, runs on the defaults with a warning that says so.
pub fn log_config(metadata: &MetadataRecord, file: &Path, end_ns: u64, who: &str, car: bool) -> Result<RunConfig> {
    let base = if car {
        car_defaults()?
    } else {
        RunConfig::builtin("reference-flight-v1")?
    };
    let kind = if car { "a car's" } else { "the quadrotor's" };
    let mut cfg = match metadata.get("config") {
        Some(text) => {
            // What the vehicle's filters read (LOGS.md, "The metadata record").
            let read: &[&str] = if car {
                &[
                    "scenario.origin",
                    "sensors.imu",
                    "sensors.gps",
                    "sensors.baro",
                    "sensors.mag",
                    "sensors.odometer",
                ]
            } else {
                &["scenario", "vehicle", "sensors", "controller"]
            };
            let missing = RunConfig::sections_left_out(text, read);
            if !missing.is_empty() {
                eprintln!(
                    "{who}: warning: {}'s configuration leaves out [{}]: those run on {kind} defaults (LOGS.md, \"The metadata record\")",
                    file.display(),
                    missing.join("], [")
                );
            }
            RunConfig::from_recorded_over(&format!("{} (recorded configuration)", file.display()), text, &base)?
        }
        None => {
            eprintln!(
                "{who}: warning: {} records no configuration: running on {kind} defaults (origin, window and sensors of LOGS.md)",
                file.display()
            );
            base
        }
    };
    cfg.scenario.set_duration((end_ns as f64 * 1e-9).max(0.01));
    Ok(cfg)
}

pub fn run(args: ReplayArgs) -> Result<()> {
    anyhow::ensure!(
        args.clock != ClockMode::Wall,
        "--clock wall is not a replay's clock: use stepped (deterministic) or scaled --speed X"
    );
    let log = McapLog::open(&args.file)?;
    let withheld = Withheld {
        gnss: args.gnss_outage,
        aids: args.aid_outage,
    };
    let plan = ReplayPlan::from_log(&log, withheld)?;
    for w in &plan.warnings {
        eprintln!("fsvd replay: warning: {w}");
    }
    anyhow::ensure!(
        !plan.messages.is_empty(),
        "{}: no motor command, sensor or truth message to replay",
        args.file.display()
    );
    let metadata = &plan.metadata;
    let setup = RunSetup::from_record(metadata).with_context(|| args.file.display().to_string())?;
    let is_car = log_vehicle(metadata, &setup, args.vehicle, &args.file)?;
    // The replay lasts as long as the log has input.
    let mut cfg = log_config(metadata, &args.file, plan.last_tick_ns, "fsvd replay", is_car)?;
    // The outage goes into the configuration every process and the recording read, so that
    // `fsvd eval` scores the drift inside it.
    if let Some(o) = args.gnss_outage {
        cfg.sensors.gps.outages_s = vec![[o.start_s, o.end_s]];
    }
    // Beside those the log's own run withheld: the new log says all that its filters lacked.
    if let Some(o) = args.aid_outage {
        cfg.sensors.aid_outages_s.push([o.start_s, o.end_s]);
    }
    // A car's log defaults to the car's filters and, without odometer samples, the aiding
    // set without the odometer (LOGS.md, "The vehicle").
    let count = |topic: &str| {
        REPLAYED_TOPICS
            .iter()
            .position(|(t, _)| *t == topic)
            .map_or(0, |i| plan.counts[i])
    };
    let filters = match args.filters.clone() {
        Some(f) => f,
        None if !setup.filters.is_empty() => setup.filters,
        // A log from before the `filters` field, or from outside fsvd: the filters it holds
        // estimates of.
        None if !plan.recorded_filters.is_empty() => plan
            .recorded_filters
            .iter()
            .map(|f| f.parse())
            .collect::<Result<Vec<FilterKind>, _>>()?,
        None => default_filters(is_car),
    };
    let aiding = args
        .aiding
        .or(setup.aiding)
        .unwrap_or(match (is_car, count(topics::ODOMETER) > 0) {
            (true, true) => AidingSet::Ground,
            (true, false) => AidingSet::GroundNoOdometer,
            (false, _) => AidingSet::Thesis,
        });
    check_aiding(aiding, is_car)?;
    for f in &filters {
        check_vehicle(*f, is_car)?;
    }

    let mut run = RunArgs {
        scenario: String::new(),
        seed: None,
        duration: None,
        filters: filters.clone(),
        aiding,
        clock: args.clock,
        speed: args.speed,
        inputs: Inputs::Replay,
        grace_ms: fsvd::runtime::clock::DEFAULT_GRACE_MS,
        budget_ms: fsvd::runtime::clock::DEFAULT_BUDGET_MS,
        future_horizon_ms: super::nodes::DEFAULT_FUTURE_HORIZON_MS,
        rt_priority: None,
        lock_memory: false,
        timer_slack_ns: None,
        external_controller: false,
        feedback: None,
        ack_timeout: args.ack_timeout,
    };
    run.validate()?;
    let run_name = format!(
        "replay-{}",
        unique_run_name(&run, &cfg.scenario.name, cfg.scenario.seed)
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("logs").join(&run_name).join(format!("{run_name}.mcap")));
    super::checks::output_file(&out, std::slice::from_ref(&args.file), args.force)?;
    let log_dir = out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&log_dir).with_context(|| format!("cannot create {}", log_dir.display()))?;
    // Every process reads the configuration the log recorded, from one file.
    let config_path = log_dir.join(format!("{run_name}.run.toml"));
    std::fs::write(&config_path, cfg.to_toml()).with_context(|| format!("cannot write {}", config_path.display()))?;
    run.scenario = config_path.display().to_string();
    let prefix = format!("fsvd-{}", run_name.replace('.', "_"));
    let observer = Bus::new(&prefix, BusLimits::default())?;
    let _claim = fsvd::bus::claim::PrefixClaim::whole_run(&prefix)?;
    let roster = fsvd::runtime::Roster::replay(&filters);
    let side = super::bridge::side_processes(&args.foxglove, &args.zenoh)?;
    let common = NodeArgs {
        run: run.clone(),
        prefix,
        log_dir: Some(log_dir.clone()),
    };
    let started = Instant::now();
    let processes = run_roster(
        &roster,
        |p, cmd| match p {
            Participant::Replayer => {
                cmd.arg("--log").arg(&args.file);
                if let Some(o) = args.gnss_outage {
                    cmd.arg(format!("--gnss-outage={o}"));
                }
                if let Some(o) = args.aid_outage {
                    cmd.arg(format!("--aid-outage={o}"));
                }
            }
            Participant::Record => {
                cmd.arg("--out").arg(&out);
            }
            _ => {}
        },
        &side,
        &common,
        &observer,
        &RunProgress {
            who: "fsvd replay",
            filters: &filters,
            survivable: &|_| false,
            ticks: cfg.scenario.ticks(),
            label: format!("replay of {} ({})", args.file.display(), args.clock.name()),
            hidden: args.json,
            out: &out,
            log_dir: &log_dir,
        },
    )?;
    let wall_s = started.elapsed().as_secs_f64();
    summarise(&Summary {
        clock: args.clock,
        header: format!(
            "fsvd replay: {} — {:.0} s {}",
            args.file.display(),
            cfg.scenario.duration_s,
            match args.clock {
                ClockMode::Scaled => format!("on the scaled clock at {}×", args.speed),
                other => other.name().to_string(),
            }
        ),
        json: args.json,
        cfg: &cfg,
        aiding,
        filters: &filters,
        out: &out,
        processes: &processes,
        wall_s,
        reference_gap_ns: args.reference_gap_ns,
    })
}
