//! `fsvd eval FILE.mcap`: every estimate in a log against its truth or reference, through the
//! same evaluation as Monte Carlo and the launch summary, with the plots a navigation engineer
//! looks at first.

use super::replay::{log_config, recorded_flag};
use super::summary::{figures_of, one_run, print_filter_lines};
use anyhow::{Context, Result};
use clap::Args;
use fsvd::eval::ground::{gnss_error_series, gnss_figures, ground_figures, horizontal_error_series};
use fsvd::eval::log::{errors_against, scored_on, track_of, Against};
use fsvd::eval::plots::{write_plots, write_series, write_track, Series};
use fsvd::eval::stats::{mean, percentile};
use fsvd::filters::AidingSet;
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::{Estimate, Gps, TruthState, VERDICT_FUSED};
use fsvd::models::geodesy::run_frame;
use fsvd::recording::replay::Outage;
use fsvd::recording::{logged_filters, McapLog};
use serde_json::json;
use std::collections::{BTreeMap, HashMap};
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
}

/// Per-axis position and velocity errors inside the filter's own ±1σ and ±2σ, over the
/// window (a consistent filter: 0.683 and 0.954).
fn sigma_fractions(pairs: &[(Estimate, TruthState)], window: [f64; 2]) -> (f64, f64) {
    let (mut n, mut one, mut two) = (0u64, 0u64, 0u64);
    for (e, t) in pairs {
        let ts = e.t_valid_ns as f64 * 1e-9;
        if ts < window[0] || ts > window[1] {
            continue;
        }
        // Diagonals of the packed upper triangles: indices 0, 3, 5.
        for (est, tru, cov) in [(e.p_n_m, t.p_n_m, e.cov_p_n), (e.v_n_mps, t.v_n_mps, e.cov_v_n)] {
            for (i, d) in [0, 3, 5].into_iter().enumerate() {
                let (err, sigma) = ((tru[i] - est[i]).abs(), cov[d].sqrt());
                if !(err.is_finite() && sigma.is_finite()) {
                    continue;
                }
                n += 1;
                one += (err <= sigma) as u64;
                two += (err <= 2.0 * sigma) as u64;
            }
        }
    }
    if n == 0 {
        // No finite error with a finite σ: no fraction to give (a NaN estimate is not inside).
        return (f64::NAN, f64::NAN);
    }
    let n = n as f64;
    (one as f64 / n, two as f64 / n)
}

/// One fusion of a sensor: time, s; test ratio; fused or rejected.
type InnovationPoint = (f64, f64, bool);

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
    let complete = contents.complete();
    let metadata = contents.run_metadata().cloned().unwrap_or_default();
    let messages = contents.messages;
    let has = |topic: &str| messages.iter().any(|m| m.topic == topic);
    let against = match args.against {
        Some(a) => a,
        None if has(topics::TRUTH_STATE) => Against::Truth,
        None if has(topics::REFERENCE_STATE) => Against::Reference,
        None => anyhow::bail!(
            "{}: no {} and no {} to score the estimates against",
            args.file.display(),
            topics::TRUTH_STATE,
            topics::REFERENCE_STATE
        ),
    };
    let against_topic = match against {
        Against::Truth => topics::TRUTH_STATE,
        Against::Reference => topics::REFERENCE_STATE,
    };
    anyhow::ensure!(
        has(against_topic),
        "{}: the log has no {against_topic}",
        args.file.display()
    );
    let filters = logged_filters(&messages);
    anyhow::ensure!(
        !filters.is_empty(),
        "{}: the log holds no estimates",
        args.file.display()
    );
    let end_ns = messages
        .iter()
        .filter(|m| m.topic.starts_with("/estimate/"))
        .map(|m| m.message.t_valid_ns())
        .max()
        .unwrap_or(0);
    let cfg = log_config(&metadata, &args.file, end_ns, "fsvd eval")?;
    let aiding = metadata
        .get("command_line")
        .and_then(|c| recorded_flag(c, "--aiding"))
        .and_then(|a| a.parse().ok())
        .unwrap_or(AidingSet::Thesis);
    let track = track_of(&messages, against);
    let reference = scored_on(&track, against);
    let evaluation = one_run(
        &cfg,
        aiding,
        &filters,
        errors_against(&cfg, &messages, &filters, &reference, against),
    );
    let mut figures = figures_of(&evaluation);
    let window = cfg.scenario.evaluation_window_s;
    // A car's log (odometer samples) gets the ground figures and the GNSS fixes' own.
    let is_car = has(topics::ODOMETER);
    let outage = gnss_outage(&metadata, &cfg);
    let fixes: Vec<Gps> = messages
        .iter()
        .filter_map(|m| match m.message {
            AnyMessage::Gps(g) => Some(g),
            _ => None,
        })
        .collect();
    let gnss = is_car.then(|| gnss_figures(&fixes, &run_frame(&cfg).0, &track, window));

    // Pairs of estimate and what it is scored against, per filter; tracks; innovations.
    let mut pairs: BTreeMap<&str, Vec<(Estimate, TruthState)>> = BTreeMap::new();
    let mut tracks: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    let mut innovations: BTreeMap<&str, BTreeMap<String, Vec<InnovationPoint>>> = BTreeMap::new();
    let mut lateness: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    for m in &messages {
        match &m.message {
            AnyMessage::Estimate(e) => {
                let f = m.topic.trim_start_matches("/estimate/");
                tracks.entry(f).or_default().push((e.p_n_m[1], e.p_n_m[0]));
                if let Some(t) = reference.get(&e.t_valid_ns) {
                    pairs.entry(f).or_default().push((*e, *t));
                }
            }
            AnyMessage::Innovation(i) => {
                let f = m.topic.trim_start_matches("/innovation/");
                innovations
                    .entry(f)
                    .or_default()
                    .entry(topics::source_name(i.source).to_string())
                    .or_default()
                    .push((i.t_valid_ns as f64 * 1e-9, i.test_ratio, i.verdict == VERDICT_FUSED));
            }
            AnyMessage::Health(h) => {
                let p = m.topic.trim_start_matches("/health/");
                lateness
                    .entry(p)
                    .or_default()
                    .push((h.t_valid_ns as f64 * 1e-9, h.wake_late_p99_ns as f64 * 1e-3));
            }
            _ => {}
        }
    }
    // A car's horizontal error against time, each mean offset removed, for its plot.
    let mut horizontal_errors: Vec<Series> = Vec::new();
    for (name, fig) in figures.iter_mut() {
        let Some(obj) = fig.as_object_mut() else { continue };
        let p = pairs.get(name.as_str()).map(Vec::as_slice).unwrap_or(&[]);
        let (one, two) = sigma_fractions(p, window);
        obj.insert("frac_in_1sigma".into(), json!(one));
        obj.insert("frac_in_2sigma".into(), json!(two));
        let in_window: Vec<&(Estimate, TruthState)> = p
            .iter()
            .filter(|(e, _)| {
                let t = e.t_valid_ns as f64 * 1e-9;
                t >= window[0] && t <= window[1]
            })
            .collect();
        let rms = |f: &dyn Fn(&(Estimate, TruthState)) -> f64| {
            (mean(&in_window.iter().map(|x| f(x).powi(2)).collect::<Vec<_>>())).sqrt()
        };
        let norm3 =
            |a: [f64; 3], b: [f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        obj.insert("pos_err_rms_m".into(), json!(rms(&|(e, t)| norm3(e.p_n_m, t.p_n_m))));
        obj.insert(
            "vel_err_rms_mps".into(),
            json!(rms(&|(e, t)| norm3(e.v_n_mps, t.v_n_mps))),
        );
        let mut sensors = serde_json::Map::new();
        for (sensor, v) in innovations.get(name.as_str()).into_iter().flatten() {
            let ratios: Vec<f64> = v.iter().map(|x| x.1).collect();
            sensors.insert(
                sensor.clone(),
                json!({
                    "count": v.len(),
                    "fused": v.iter().filter(|x| x.2).count(),
                    "test_ratio_median": percentile(&ratios, 50.0),
                    "test_ratio_p99": percentile(&ratios, 99.0),
                    "frac_over_gate": ratios.iter().filter(|r| **r > 1.0).count() as f64 / ratios.len().max(1) as f64,
                }),
            );
        }
        obj.insert("innovations".into(), serde_json::Value::Object(sensors));
        if is_car {
            let g = ground_figures(p, window, outage, &track);
            if args.plots.is_some() {
                horizontal_errors.push((name.clone(), horizontal_error_series(p, window, g.mean_offset_ne_m)));
            }
            if let Ok(serde_json::Value::Object(m)) = serde_json::to_value(&g) {
                obj.extend(m);
            }
            obj.insert("parameters".into(), parameters_at_end(&messages, name));
        }
    }

    let mut plots = Vec::new();
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let file_name = args
            .file
            .file_name()
            .map(|f| f.to_string_lossy().to_string())
            .unwrap_or_default();
        let subtitle = format!("{file_name}, against {}", against.name());
        plots.extend(write_plots(&evaluation, dir, &subtitle)?);
        let mut lines: Vec<Series> = vec![(against.name().to_string(), reference_track(&reference))];
        lines.extend(tracks.into_iter().map(|(f, p)| (f.to_string(), p)));
        let path = dir.join("track.png");
        write_track(&path, &format!("Horizontal track — {subtitle}"), &lines)?;
        plots.push(path);
        if let Some(g) = &gnss {
            let mut series = horizontal_errors;
            series.push((
                "GNSS fixes".to_string(),
                gnss_error_series(&fixes, &run_frame(&cfg).0, &track, window, g.mean_offset_ne_m),
            ));
            let path = dir.join("horizontal_error.png");
            write_series(
                &path,
                &format!("Horizontal error, each mean offset removed — {subtitle}"),
                "horizontal error [m]",
                &series,
                false,
                None,
            )?;
            plots.push(path);
        }
        for (f, sensors) in &innovations {
            let series: Vec<Series> = sensors
                .iter()
                .map(|(s, v)| (s.clone(), v.iter().map(|x| (x.0, x.1)).collect()))
                .collect();
            let path = dir.join(format!("innovation_test_ratio_{f}.png"));
            write_series(
                &path,
                &format!("{f}: innovation test ratio per sensor (> 1 rejected by the gate) — {subtitle}"),
                "NIS / gate",
                &series,
                true,
                Some(1.0),
            )?;
            plots.push(path);
        }
        let series: Vec<Series> = lateness.into_iter().map(|(p, v)| (p.to_string(), v)).collect();
        if !series.is_empty() {
            let path = dir.join("loop_lateness.png");
            write_series(
                &path,
                &format!("Wake-up lateness p99 per process — {subtitle}"),
                "lateness p99 [µs]",
                &series,
                false,
                None,
            )?;
            plots.push(path);
        }
    }

    if args.json {
        let summary = json!({
            "file": args.file.display().to_string(),
            "against": against.name().to_string(),
            "window_s": window,
            "complete": complete,
            "plots": plots.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
            "filters": figures,
            "gnss": gnss,
            "gnss_outage_s": outage,
        });
        println!("{summary}");
        return Ok(());
    }
    eprintln!(
        "fsvd eval: {} against {}, window {:.0}–{:.0} s",
        args.file.display(),
        against.name(),
        window[0],
        window[1]
    );
    print_filter_lines(&cfg, &figures, against);
    for (name, f) in &figures {
        eprintln!(
            "  {name:>5}: RMS {:.3} m / {:.3} m/s; per axis inside ±1σ {:.2}, ±2σ {:.2} (0.68, 0.95 if consistent)",
            f["pos_err_rms_m"].as_f64().unwrap_or(f64::NAN),
            f["vel_err_rms_mps"].as_f64().unwrap_or(f64::NAN),
            f["frac_in_1sigma"].as_f64().unwrap_or(f64::NAN),
            f["frac_in_2sigma"].as_f64().unwrap_or(f64::NAN),
        );
    }
    if let Some(g) = &gnss {
        eprintln!(
            "  GNSS fixes ({}): horizontal RMS {:.3} m, {:.3} m offset removed; course vs device yaw RMS {:.2}°",
            g.fixes, g.hor_rms_m, g.hor_rms_offset_removed_m, g.course_heading_rms_deg
        );
        for (name, f) in &figures {
            let num = |k: &str| f[k].as_f64().unwrap_or(f64::NAN);
            eprintln!(
                "  {name:>6}: horizontal RMS {:.3} m, {:.3} m offset removed; heading RMS {:.2}°{}",
                num("hor_rms_m"),
                num("hor_rms_offset_removed_m"),
                num("heading_rms_deg"),
                match outage {
                    Some([a, b]) => format!(
                        "; outage {a}–{b} s: max {:.2} m ({:.2} m raw) over {:.0} m",
                        num("outage_hor_err_max_m"),
                        num("outage_hor_err_max_raw_m"),
                        num("outage_distance_m")
                    ),
                    None => String::new(),
                }
            );
        }
    }
    for p in &plots {
        eprintln!("  plot {}", p.display());
    }
    Ok(())
}

/// The GNSS outage the log was made with: a replay's `--gnss-outage`, or the scenario's.
fn gnss_outage(metadata: &BTreeMap<String, String>, cfg: &fsvd::config::RunConfig) -> Option<[f64; 2]> {
    metadata
        .get("command_line")
        .and_then(|c| recorded_flag(c, "--gnss-outage"))
        .and_then(|o| o.parse::<Outage>().ok())
        .map(|o| [o.start_s, o.end_s])
        .or_else(|| cfg.sensors.gps.outages_s.first().copied())
}

/// The filter's estimated parameters in its last estimate, by name, with their σ.
fn parameters_at_end(messages: &[fsvd::recording::LoggedMessage], filter: &str) -> serde_json::Value {
    let topic = topics::estimate(filter);
    let Some(last) = messages.iter().rev().find_map(|m| match m.message {
        AnyMessage::Estimate(e) if m.topic == topic => Some(e),
        _ => None,
    }) else {
        return json!({});
    };
    let mut out = serde_json::Map::new();
    for k in 0..last.param_id.len() {
        if let Some(name) = fsvd::messages::param::name_of(last.param_id[k]) {
            out.insert(
                name.to_string(),
                json!({"value": last.param_value[k], "sigma": last.param_var[k].sqrt()}),
            );
        }
    }
    serde_json::Value::Object(out)
}

fn reference_track(reference: &HashMap<u64, TruthState>) -> Vec<(f64, f64)> {
    let mut points: Vec<(u64, (f64, f64))> = reference.iter().map(|(t, s)| (*t, (s.p_n_m[1], s.p_n_m[0]))).collect();
    points.sort_by_key(|p| p.0);
    points.into_iter().map(|p| p.1).collect()
}
