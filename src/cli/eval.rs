//! `fsvd eval FILE.mcap`: every estimate in a log against its truth or reference, through the
//! same evaluation as Monte Carlo and the launch summary (`eval::report`), with the plots a
//! navigation engineer looks at first. The figures are the library's; this only prints them.

use super::replay::log_config;
use super::summary::print_filter_lines;
use anyhow::{Context, Result};
use clap::Args;
use fsvd::eval::log::Against;
use fsvd::eval::report::{LogFigures, Scoring};
use fsvd::filters::AidingSet;
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::recording::{LoggedMessage, McapLog, RunSetup};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalArgs {
    /// The log.
    pub file: PathBuf,
    /// What the estimates are scored against (default: truth when the log has it, else the
    /// reference).
    #[arg(long, value_enum)]
    pub against: Option<Against>,
    /// Folder for the PNG plots.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// Print exactly one JSON object on one line, the only output on stdout.
    #[arg(long)]
    pub json: bool,
    /// Overwrite the plots of an earlier evaluation in the `--plots` folder.
    #[arg(long)]
    pub force: bool,
    /// The largest gap between two reference samples that is interpolated across, ms (above
    /// 0, at most 10 000); a tick inside a longer gap is not scored (LOGS.md).
    #[arg(long = "reference-gap-ms", value_name = "MS", default_value = "200", value_parser = fsvd::eval::ground::parse_reference_gap_ms)]
    pub reference_gap_ns: u64,
}

/// `fsvd eval --json`: the log's figures, with where the log is and the plots went.
#[derive(Serialize)]
struct Report<'a> {
    file: String,
    plots: Vec<String>,
    /// The filters of the log that never produced an estimate (every one *initialising*):
    /// they have no figures, and `fsvd eval` exits 2.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    no_estimate: Vec<String>,
    #[serde(flatten)]
    figures: &'a LogFigures,
}

pub fn run(args: EvalArgs) -> Result<()> {
    if let Some(dir) = &args.plots {
        let plot = |name: &str| name.ends_with(".png");
        super::checks::output_folder(dir, &plot, std::slice::from_ref(&args.file), args.force)?;
    }
    let log = McapLog::open(&args.file)?;
    let contents = log.read();
    for w in contents.warnings().iter().chain(&contents.time_reversal_warnings()) {
        eprintln!("fsvd eval: warning: {w}");
    }
    if let Some(e) = &contents.damage {
        eprintln!(
            "fsvd eval: warning: {e}; evaluating the {} messages before it",
            contents.messages.len()
        );
    }
    let metadata = contents.run_metadata().cloned().unwrap_or_default();
    let messages = &contents.messages;
    let scoring = Scoring::of(&args.file, messages, args.against)?.with_reference_gap(args.reference_gap_ns);
    let setup = RunSetup::from_record(&metadata).with_context(|| args.file.display().to_string())?;
    let cfg = log_config(&metadata, &args.file, scoring.end_ns, "fsvd eval", setup.car)?;
    // The aiding set only names the evaluated run; no figure depends on it.
    let aiding = setup.aiding.unwrap_or(AidingSet::Thesis);
    // A log from before the outage field: the configuration it recorded has the same outages.
    let outage = match setup.gnss_outages.first() {
        Some(o) => Some([o.start_s, o.end_s]),
        None => cfg.sensors.gps.outages_s.first().copied(),
    };
    let report = scoring.evaluate(&cfg, messages, aiding, outage, contents.complete());
    let figures = &report.figures;
    let never = never_started(figures.filters.keys(), messages, |name| {
        // In the filter's own words: it runs again over the log's inputs.
        let kind = name.parse::<fsvd::filters::FilterKind>().ok()?;
        Some(super::summary::why_not_started(&cfg, aiding, kind, messages))
    });
    let against = figures.against;

    let mut plots = Vec::new();
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let file_name = args
            .file
            .file_name()
            .map(|f| f.to_string_lossy().to_string())
            .unwrap_or_default();
        plots = report.write_plots(dir, &format!("{file_name}, against {}", against.name()))?;
    }

    if args.json {
        let summary = Report {
            file: args.file.display().to_string(),
            plots: plots.iter().map(|p| p.display().to_string()).collect(),
            no_estimate: never.iter().map(|(name, _, _)| name.clone()).collect(),
            figures,
        };
        // Through a `Value`, whose maps keep their keys sorted: the order this has always had.
        println!("{}", serde_json::to_value(&summary)?);
        return no_estimate(&never);
    }
    let window = figures.window_s;
    eprintln!(
        "fsvd eval: {} against {}, window {:.0}–{:.0} s",
        args.file.display(),
        against.name(),
        window[0],
        window[1]
    );
    let started = |name: &String| !never.iter().any(|(n, _, _)| n == name);
    let scored = || figures.filters.iter().filter(|(n, _)| started(n));
    // The window figures with each filter's start, as a run's summary prints them.
    let windows: Vec<(&String, fsvd::eval::report::WindowFigures)> = scored()
        .map(|(n, f)| {
            let mut w = f.window.clone();
            w.insert("init_time_s", f.init_time_s.unwrap_or(f64::NAN));
            (n, w)
        })
        .collect();
    print_filter_lines(&cfg, windows.iter().map(|(n, w)| (*n, w)), against);
    for (name, f) in scored() {
        let e = &f.errors;
        eprintln!(
            "  {name:>5}: RMS {:.3} m / {:.3} m/s; per axis inside ±1σ {:.2}, ±2σ {:.2} (0.68, 0.95 if consistent)",
            e.pos_err_rms_m, e.vel_err_rms_mps, e.frac_in_1sigma, e.frac_in_2sigma,
        );
    }
    if let Some(g) = &figures.gnss {
        eprintln!(
            "  GNSS fixes ({}): horizontal RMS {:.3} m, {:.3} m offset removed; course vs device yaw RMS {:.2}°",
            g.fixes, g.hor_rms_m, g.hor_rms_offset_removed_m, g.course_heading_rms_deg
        );
        for (name, f) in scored() {
            let Some(ground) = &f.ground else { continue };
            let num = |v: Option<f64>| v.unwrap_or(f64::NAN);
            eprintln!(
                "  {name:>6}: horizontal RMS {:.3} m, {:.3} m offset removed; heading RMS {:.2}°{}",
                ground.hor_rms_m,
                ground.hor_rms_offset_removed_m,
                ground.heading_rms_deg,
                match figures.gnss_outage_s {
                    Some([a, b]) => format!(
                        "; outage {a}–{b} s: max {:.2} m ({:.2} m raw) over {:.0} m",
                        num(ground.outage_hor_err_max_m),
                        num(ground.outage_hor_err_max_raw_m),
                        num(ground.outage_distance_m)
                    ),
                    None => String::new(),
                }
            );
        }
    }
    for p in &plots {
        eprintln!("  plot {}", p.display());
    }
    no_estimate(&never)
}

/// A filter that never started: its name, how many estimates it published and, where its
/// kind is known, why it did not start.
type NeverStarted = (String, usize, Option<String>);

/// The filters among `names` whose every estimate in `messages` is without a position (the
/// filter never started), with how many estimates they published and `why`.
fn never_started<'a>(
    names: impl Iterator<Item = &'a String>,
    messages: &[LoggedMessage],
    why: impl Fn(&str) -> Option<String>,
) -> Vec<NeverStarted> {
    names
        .filter_map(|name| {
            let topic = topics::estimate(name);
            let estimates = messages.iter().filter_map(|m| match &m.message {
                AnyMessage::Estimate(e) if m.topic == topic => Some(e),
                _ => None,
            });
            let (mut count, mut started) = (0, false);
            for e in estimates {
                count += 1;
                started |= e.p_n_m.iter().all(|v| v.is_finite());
            }
            (!started).then(|| (name.clone(), count, why(name)))
        })
        .collect()
}

/// A filter that never produced an estimate is an error of the evaluation, not NaN figures.
fn no_estimate(never: &[NeverStarted]) -> Result<()> {
    match never {
        [] => Ok(()),
        _ => {
            let each: Vec<String> = never
                .iter()
                .map(|(name, n, why)| match why {
                    Some(why) => format!("{name} (all {n} of its estimates initialising: {why})"),
                    None => format!("{name} (all {n} of its estimates initialising)"),
                })
                .collect();
            anyhow::bail!("no estimate from {}", each.join(", "))
        }
    }
}
