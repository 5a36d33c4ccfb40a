//! `fsvd montecarlo`: N seeded flights, every filter against truth, summary, CSV and plots;
//! or one shard of them (`--shard I/K`), merged later by `fsvd montecarlo merge` (`shard`).

mod shard;

use super::feedback::{add_feedback_filter, set_feedback, FeedbackSource};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::config::{Outage, RunConfig};
use fsvd::eval::montecarlo::{Case, MonteCarlo};
use fsvd::eval::plots::write_plots;
use fsvd::filters::{check_aiding, check_vehicle, AidingSet, FilterKind};
use fsvd::sim::campaign::run_seeds;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct MonteCarloArgs {
    #[command(subcommand)]
    merge: Option<shard::MergeCommand>,
    /// Number of runs (seeds 1..=N).
    #[arg(long, default_value_t = 200)]
    runs: usize,
    /// Parallel jobs (default: all cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Comma-separated filters (default: the case's, for the vehicle).
    #[arg(long, value_enum, value_delimiter = ',')]
    filters: Option<Vec<FilterKind>>,
    /// Which randomness the truth has (varied and estimated: C_T0 and k_T drawn per run, 5 % σ).
    #[arg(long, value_enum, default_value_t = Case::Identical)]
    case: Case,
    /// Aiding set of the filters: thesis or full on the quadrotor, ground or ground-no-odometer on a car.
    #[arg(long, value_enum, default_value_t = AidingSet::Thesis)]
    aiding: AidingSet,
    /// What the flight controller flies on, over the controller file's `feedback`; the named
    /// filter joins the filters when missing.
    #[arg(long, value_enum)]
    feedback: Option<FeedbackSource>,
    /// Withhold the GNSS and barometer samples valid in [START, END) s from the filters (the
    /// magnetometer stays); the summary gives each filter's drift over it.
    #[arg(long)]
    aid_outage: Option<Outage>,
    /// Built-in scenario name or scenario file.
    #[arg(long, default_value = "reference-flight-v1")]
    scenario: String,
    /// Output folder (default logs/montecarlo-<case>-<aiding>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Overwrite the results of an earlier run in the output folder.
    #[arg(long)]
    force: bool,
    /// Fly only shard I of K (0 ≤ I < K ≤ N): the contiguous seeds ⌊I·N/K⌋+1..=⌊(I+1)·N/K⌋,
    /// written with their per-tick sums to OUT/shard.bin for `fsvd montecarlo merge`.
    #[arg(long, value_name = "I/K", value_parser = shard::parse_shard)]
    shard: Option<(usize, usize)>,
}

/// The dissertation's figures with the parameters right (ch. 5.3, Fig. 5.5, 5.8, 5.18;
/// docs/design.md, "Evaluation").
const DISSERTATION: &[(&str, &str, &str)] = &[
    ("pos_err_mean_m", "≈ 1.4", "< 0.5"),
    ("vel_err_mean_mps", "≈ 0.6", "< 0.1"),
    ("quat_err_mean", "≥ 2× FSVD", "—"),
    ("ba_err_mean_mps2", "≈ 0.04", "a few 1e-3"),
];

/// With C_T0 and k_T 5 % off and not estimated (ch. 5.3.6, Fig. 5.29–5.31; docs/design.md,
/// "Evaluation").
const DISSERTATION_VARIED: &[(&str, &str, &str)] = &[
    ("pos_err_mean_m", "≈ 1.4", "worse than the GPS's (Fig. 5.6, 5.31)"),
    (
        "vel_err_mean_mps",
        "≈ 0.6",
        "vertical velocity with big error (Fig. 5.30)",
    ),
    (
        "ba_err_mean_mps2",
        "up to 0.05, consistent",
        "drifting, not consistent (Fig. 5.29)",
    ),
];

/// With C_T0 and k_T 5 % off and estimated by the FSVD (ch. 5.3.7, Fig. 5.7, 5.10, 5.13, 5.20,
/// 5.23, 5.33; docs/design.md, "Evaluation"). The dissertation's FSVD column is its `fsvd-pe`.
const DISSERTATION_ESTIMATED: &[(&str, &str, &str)] = &[
    ("pos_err_mean_m", "≈ 1.4", "as identical, < 0.5 (Fig. 5.7)"),
    ("vel_err_mean_mps", "≈ 0.6", "as identical, < 0.1 (Fig. 5.10)"),
    ("quat_err_mean", "as identical", "as identical (Fig. 5.13)"),
    ("ba_err_mean_mps2", "≈ 0.04", "almost as identical (Fig. 5.20)"),
    ("bw_err_mean_radps", "as identical", "as identical (Fig. 5.23)"),
    (
        "ct0_err_final_pct",
        "—",
        "estimated accurately (Fig. 5.33; no figure given)",
    ),
    (
        "kt_err_final_pct",
        "—",
        "estimated accurately (Fig. 5.33; no figure given)",
    ),
];

fn markdown(mc: &MonteCarlo) -> String {
    let mut out = format!(
        "# Monte Carlo: {} runs, case `{}`, aiding `{}`\n\nWindow {:?} s; wall time {:.1} s. Errors are means over runs and over the window; NEES medians over the window of the run-averaged NEES (3 is ideal; 95 % band for {} runs: [{:.2}, {:.2}]).\n\n",
        mc.runs,
        mc.case.name(),
        mc.aiding.name(),
        mc.window_s,
        mc.wall_s,
        mc.runs,
        fsvd::eval::stats::nees_band(3.0, mc.runs.max(1)).0,
        fsvd::eval::stats::nees_band(3.0, mc.runs.max(1)).1
    );
    out.push_str(&flight_lines(mc));
    if let Some(o) = mc.aid_outage {
        let t = o.end_s - o.start_s;
        out.push_str(&format!(
            "GNSS and barometer withheld {a}–{b} s (the magnetometer not). Drift: Δe(τ) = e({a} s + τ) − e({a} s), e the mean position error at the last tick before; `outage_drift_half_m` Δe({h} s), `outage_drift_m` Δe({t} s), `outage_drift_ratio` r = Δe({t} s) / Δe({h} s) (2 for a linear drift, 4 for a quadratic one; Table 5.1).\n\n",
            a = o.start_s,
            b = o.end_s,
            h = 0.5 * t,
        ));
    }
    let figures: Vec<_> = mc.filters.iter().map(|f| (f.name.clone(), mc.figures(f))).collect();
    out.push_str("| figure |");
    for (name, _) in &figures {
        out.push_str(&format!(" {name} |"));
    }
    out.push_str(" dissertation INS/GPS | dissertation FSVD |\n|---|");
    for _ in &figures {
        out.push_str("---|");
    }
    out.push_str("---|---|\n");
    // Every figure any filter has, in order; a filter without one (only `fsvd-pe` estimates
    // the propulsion parameters) shows a dash.
    let keys: std::collections::BTreeSet<&str> = figures.iter().flat_map(|(_, f)| f.keys().copied()).collect();
    for key in keys {
        out.push_str(&format!("| `{key}` |"));
        for (_, f) in &figures {
            match f.get(key) {
                Some(v) => out.push_str(&format!(" {v:.4} |")),
                None => out.push_str(" — |"),
            }
        }
        let dissertation = match mc.case {
            Case::Varied => DISSERTATION_VARIED,
            Case::Estimated | Case::EstimatedMass => DISSERTATION_ESTIMATED,
            _ => DISSERTATION,
        };
        let (ins, fsvd) = dissertation
            .iter()
            .find(|(k, _, _)| *k == key)
            .map(|(_, a, b)| (*a, *b))
            .unwrap_or(("", ""));
        out.push_str(&format!(" {ins} | {fsvd} |\n"));
    }
    out
}

/// What the controller flew on, the crashed runs and the truth's tracking of the demand (a
/// quadrotor's runs only: a car follows no demand).
fn flight_lines(mc: &MonteCarlo) -> String {
    let Some(feedback) = &mc.feedback else {
        return String::new();
    };
    let crashed = mc.crashed_seeds();
    let seeds = if crashed.is_empty() {
        String::new()
    } else {
        let list: Vec<String> = crashed.iter().map(u64::to_string).collect();
        format!(" (seeds {})", list.join(", "))
    };
    let (mean, max) = mc.tracking_means();
    format!(
        "Flown on `{feedback}`. Crashed runs: {} of {}{seeds}. The truth's distance to the demanded position over the window, mean over runs of each run's mean / largest: {mean:.3} m / {max:.3} m.\n\n",
        crashed.len(),
        mc.runs,
    )
}

/// The files a campaign's results are, which an earlier run's are not overwritten by.
fn writes(name: &str) -> bool {
    name.ends_with(".png")
        || [
            "summary.md",
            "summary.json",
            "mean_curves.csv",
            fsvd::eval::shard::SHARD_FILE,
        ]
        .contains(&name)
}

pub fn run(args: MonteCarloArgs) -> Result<()> {
    if let Some(shard::MergeCommand::Merge(merge)) = args.merge {
        return shard::merge(merge);
    }
    anyhow::ensure!(args.runs > 0, "--runs must be at least 1");
    if let Some((_, count)) = args.shard {
        anyhow::ensure!(
            count <= args.runs,
            "--shard of {count} shards over {} runs: a shard would hold no run",
            args.runs
        );
    }
    let mut base = RunConfig::resolve(&args.scenario)?;
    let car = base.scenario.trajectory.is_car();
    let mut filters = args.filters.unwrap_or_else(|| args.case.default_filters(car));
    if let Some(source) = args.feedback {
        set_feedback(&mut base, source)?;
        add_feedback_filter(Some(source), &mut filters);
    }
    for f in &filters {
        check_vehicle(*f, car)?;
    }
    check_aiding(args.aiding, car)?;
    super::checks::distinct_filters(&filters)?;
    if let Some(o) = args.aid_outage {
        let duration = base.scenario.duration_s;
        anyhow::ensure!(
            o.start_s * 1e9 >= fsvd::messages::TICK_NS as f64 && o.end_s <= duration,
            "--aid-outage {o}: the drift needs the window inside the run, from its second tick (0.01 s) to its end ({duration} s)"
        );
        base.sensors.aid_outages_s.push([o.start_s, o.end_s]);
    }
    anyhow::ensure!(args.jobs != Some(0), "--jobs must be at least 1");
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let out = args.out.unwrap_or_else(|| {
        let shard = args.shard.map_or(String::new(), |(i, k)| format!("-shard-{i}-of-{k}"));
        PathBuf::from(format!(
            "logs/montecarlo-{}-{}{shard}",
            args.case.name(),
            args.aiding.name()
        ))
    });
    super::checks::output_folder(
        &out,
        &writes,
        &super::checks::scenario_inputs(&args.scenario, &base),
        args.force,
    )?;
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create output folder {}", out.display()))?;

    let seeds = args.shard.map_or(1..=args.runs as u64, |(i, k)| {
        fsvd::eval::shard::shard_seeds(args.runs, i, k)
    });
    let bar = ProgressBar::new(seeds.clone().count() as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} runs  {elapsed} elapsed, ~{eta} left")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("montecarlo {} {}", args.case.name(), args.aiding.name()));
    let mc = run_seeds(&base, args.case, args.aiding, &filters, seeds, jobs, &|| bar.inc(1))?;
    bar.finish_and_clear();
    match args.shard {
        Some((index, count)) => shard::write(&out, &mc, &base, args.runs, index, count, args.json),
        None => write_results(&mc, &out, args.json),
    }
}

/// Writes a campaign's summary, curves, per-run rows and plots, and prints the summary.
fn write_results(mc: &MonteCarlo, out: &Path, print_json: bool) -> Result<()> {
    let summary = markdown(mc);
    std::fs::write(out.join("summary.md"), &summary)
        .with_context(|| format!("cannot write {}/summary.md", out.display()))?;
    std::fs::write(out.join("mean_curves.csv"), mc.to_csv())
        .with_context(|| format!("cannot write {}/mean_curves.csv", out.display()))?;
    std::fs::write(out.join("runs.csv"), mc.to_runs_csv())
        .with_context(|| format!("cannot write {}/runs.csv", out.display()))?;
    let json = mc.to_json();
    std::fs::write(out.join("summary.json"), json.to_string())
        .with_context(|| format!("cannot write {}/summary.json", out.display()))?;
    let flown_on = mc
        .feedback
        .as_ref()
        .map(|f| format!(", flown on {f}"))
        .unwrap_or_default();
    let subtitle = format!(
        "{} runs, {} case, {} aiding{flown_on}",
        mc.runs,
        mc.case.name(),
        mc.aiding.name()
    );
    let plots = write_plots(mc, out, &subtitle)?;
    if print_json {
        println!("{json}");
    } else {
        println!("{summary}");
        eprintln!(
            "wrote {}/summary.md, mean_curves.csv, runs.csv, summary.json and {} plots",
            out.display(),
            plots.len()
        );
    }
    Ok(())
}
