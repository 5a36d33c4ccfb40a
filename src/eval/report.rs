//! The figures of one run or one log, as `fsvd sim`, `fsvd launch`, `fsvd replay` and
//! `fsvd eval` report them: the run as a Monte Carlo of one, so that a run and a Monte Carlo
//! name and compute their figures the same way; and for a log, each filter's RMS, σ-fractions
//! and innovation statistics, a car's ground, GNSS and parameter figures, and the plots.

use super::ground::{
    gnss_error_series, gnss_figures, ground_figures, horizontal_error_series, GnssFigures, GroundFigures, Track,
    DEFAULT_REFERENCE_GAP_NS,
};
use super::log::{errors_against, scored_on, track_of, Against};
use super::montecarlo::{Case, MonteCarlo, RunResult};
use super::plots::{write_plots, write_series, write_track, PlotError, Series};
use super::stats::{mean, percentile};
use crate::config::RunConfig;
use crate::filters::AidingSet;
use crate::messages::topics::{self, AnyMessage};
use crate::messages::{param, Estimate, Gps, TruthState, VERDICT_FUSED};
use crate::models::geodesy::{run_frame, LocalFrame};
use crate::recording::{logged_filters, LoggedMessage};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// One filter's window figures, by the names the JSON summaries give them
/// (`MonteCarlo::figures`).
pub type WindowFigures = BTreeMap<&'static str, f64>;

/// One run as a Monte Carlo of one: its curves are the run's, its figures a run's figures.
pub fn one_run(cfg: &RunConfig, aiding: AidingSet, filters: &[String], result: RunResult) -> MonteCarlo {
    let mut evaluation = MonteCarlo::new(cfg, Case::Identical, aiding, filters, 1);
    evaluation.add(cfg.scenario.seed, result);
    evaluation
}

/// The window figures of a one-run evaluation per filter, without `tick_us_*` when no tick
/// was timed (the estimators of a bus run time theirs in their own processes).
pub fn run_figures(evaluation: &MonteCarlo) -> BTreeMap<String, WindowFigures> {
    let timed = evaluation.filters.iter().any(|f| !f.tick_cpu.is_empty());
    evaluation
        .filters
        .iter()
        .map(|f| {
            let mut figures = evaluation.figures(f);
            if !timed {
                figures.retain(|k, _| !k.starts_with("tick_us"));
            }
            (f.name.clone(), figures)
        })
        .collect()
}

/// When each of `filters` first gave an estimate with a position in `messages` (its start),
/// s; `None` for one that never did.
pub fn init_times(messages: &[LoggedMessage], filters: &[String]) -> BTreeMap<String, Option<f64>> {
    let mut first: BTreeMap<String, Option<f64>> = filters.iter().map(|f| (f.clone(), None)).collect();
    for m in messages {
        let AnyMessage::Estimate(e) = &m.message else { continue };
        let Some(name) = m.topic.strip_prefix("/estimate/") else {
            continue;
        };
        if let Some(slot @ None) = first.get_mut(name) {
            if e.p_n_m.iter().all(|v| v.is_finite()) {
                *slot = Some(e.t_valid_ns as f64 * 1e-9);
            }
        }
    }
    first
}

/// Why a log cannot be evaluated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EvalError {
    #[error(
        "{}: no {} and no {} to score the estimates against",
        file.display(),
        topics::TRUTH_STATE,
        topics::REFERENCE_STATE
    )]
    NothingToScoreAgainst { file: PathBuf },
    #[error("{}: the log has no {topic}", file.display())]
    NoScoringTopic { file: PathBuf, topic: &'static str },
    #[error("{}: the log holds no estimates", file.display())]
    NoEstimates { file: PathBuf },
}

/// What a log's estimates are scored against, settled before anything is computed: a log
/// that cannot be scored is refused before its configuration is read.
#[derive(Debug, Clone, PartialEq)]
pub struct Scoring {
    pub against: Against,
    /// The filters the log holds estimates of, in order of first appearance.
    pub filters: Vec<String>,
    /// The latest estimate's time: the evaluated run lasts until then.
    pub end_ns: u64,
    /// The largest gap between reference samples that is interpolated across, ns
    /// (`DEFAULT_REFERENCE_GAP_NS` unless `with_reference_gap` sets it).
    pub reference_gap_ns: u64,
}

impl Scoring {
    /// `against` as asked, else the truth where the log has it, else its reference.
    pub fn of(file: &Path, messages: &[LoggedMessage], against: Option<Against>) -> Result<Self, EvalError> {
        let has = |topic: &str| messages.iter().any(|m| m.topic == topic);
        let file = file.to_path_buf();
        let against = match against {
            Some(a) => a,
            None if has(topics::TRUTH_STATE) => Against::Truth,
            None if has(topics::REFERENCE_STATE) => Against::Reference,
            None => return Err(EvalError::NothingToScoreAgainst { file }),
        };
        let topic = match against {
            Against::Truth => topics::TRUTH_STATE,
            Against::Reference => topics::REFERENCE_STATE,
        };
        if !has(topic) {
            return Err(EvalError::NoScoringTopic { file, topic });
        }
        let filters = logged_filters(messages);
        if filters.is_empty() {
            return Err(EvalError::NoEstimates { file });
        }
        let end_ns = messages
            .iter()
            .filter(|m| m.topic.starts_with("/estimate/"))
            .map(|m| m.message.t_valid_ns())
            .max()
            .unwrap_or(0);
        Ok(Self {
            against,
            filters,
            end_ns,
            reference_gap_ns: DEFAULT_REFERENCE_GAP_NS,
        })
    }

    /// The same scoring with reference samples up to `gap_ns` apart interpolated between.
    pub fn with_reference_gap(self, gap_ns: u64) -> Self {
        Self {
            reference_gap_ns: gap_ns,
            ..self
        }
    }

    /// Every estimate of the log against what it is scored on, with `cfg` the run's
    /// configuration (its window and touch-downs), `outage` the GNSS outage the run had, and
    /// `complete` whether the whole file was read.
    pub fn evaluate(
        &self,
        cfg: &RunConfig,
        messages: &[LoggedMessage],
        aiding: AidingSet,
        outage: Option<[f64; 2]>,
        complete: bool,
    ) -> LogReport {
        let against = self.against;
        let track = track_of(messages, against, self.reference_gap_ns);
        let reference = scored_on(&track, against);
        let evaluation = one_run(
            cfg,
            aiding,
            &self.filters,
            errors_against(cfg, messages, &self.filters, &reference, against),
        );
        let window = cfg.scenario.evaluation_window_s;
        // A car's log (odometer samples, or a car's aiding set: a drive without a wheel-speed
        // sensor) gets the ground figures and the GNSS fixes' own.
        let is_car = aiding.is_ground() || messages.iter().any(|m| m.topic == topics::ODOMETER);
        let frame = run_frame(cfg).0;
        let fixes: Vec<Gps> = messages
            .iter()
            .filter_map(|m| match m.message {
                AnyMessage::Gps(g) => Some(g),
                _ => None,
            })
            .collect();
        let gnss = is_car.then(|| gnss_figures(&fixes, &frame, &track, window));

        // Pairs of estimate and what it is scored against, per filter; tracks; innovations.
        let mut pairs: BTreeMap<String, Vec<(Estimate, TruthState)>> = BTreeMap::new();
        let mut tracks: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        let mut innovations: BTreeMap<String, BTreeMap<String, Vec<InnovationPoint>>> = BTreeMap::new();
        let mut lateness: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for m in messages {
            match &m.message {
                AnyMessage::Estimate(e) => {
                    let f = m.topic.trim_start_matches("/estimate/");
                    tracks.entry(f.to_string()).or_default().push((e.p_n_m[1], e.p_n_m[0]));
                    if let Some(t) = reference.get(&e.t_valid_ns) {
                        pairs.entry(f.to_string()).or_default().push((*e, *t));
                    }
                }
                AnyMessage::Innovation(i) => {
                    let f = m.topic.trim_start_matches("/innovation/");
                    innovations
                        .entry(f.to_string())
                        .or_default()
                        .entry(topics::source_name(i.source).to_string())
                        .or_default()
                        .push((i.t_valid_ns as f64 * 1e-9, i.test_ratio, i.verdict == VERDICT_FUSED));
                }
                AnyMessage::Health(h) => {
                    let p = m.topic.trim_start_matches("/health/");
                    lateness
                        .entry(p.to_string())
                        .or_default()
                        .push((h.t_valid_ns as f64 * 1e-9, h.wake_late_p99_ns as f64 * 1e-3));
                }
                _ => {}
            }
        }
        let names: Vec<String> = evaluation.filters.iter().map(|f| f.name.clone()).collect();
        let started = init_times(messages, &names);
        let filters = run_figures(&evaluation)
            .into_iter()
            .map(|(name, window_figures)| {
                let p = pairs.get(&name).map(Vec::as_slice).unwrap_or(&[]);
                let figures = FilterFigures {
                    init_time_s: started.get(&name).copied().flatten(),
                    window: window_figures,
                    errors: ErrorFigures::of(p, window),
                    innovations: innovations
                        .get(&name)
                        .into_iter()
                        .flatten()
                        .map(|(sensor, v)| (sensor.clone(), InnovationFigures::of(v)))
                        .collect(),
                    ground: is_car.then(|| ground_figures(p, window, outage, &track)),
                    parameters: is_car.then(|| parameters_at_end(messages, &name)),
                };
                (name, figures)
            })
            .collect();
        LogReport {
            figures: LogFigures {
                against,
                complete,
                window_s: window,
                filters,
                gnss,
                gnss_outage_s: outage,
            },
            evaluation,
            reference: reference_track(&reference),
            pairs,
            tracks,
            innovations,
            lateness,
            fixes,
            frame,
            track,
        }
    }
}

/// A log's figures, as `fsvd eval --json` prints them.
#[derive(Debug, Clone, Serialize)]
pub struct LogFigures {
    pub against: Against,
    pub complete: bool,
    pub window_s: [f64; 2],
    pub filters: BTreeMap<String, FilterFigures>,
    /// A car's GNSS fixes against the same track: the floor a filter has to hold.
    pub gnss: Option<GnssFigures>,
    pub gnss_outage_s: Option<[f64; 2]>,
}

/// One filter's figures over the window.
#[derive(Debug, Clone, Serialize)]
pub struct FilterFigures {
    /// When the filter started (its first estimate with a position), s; null if never.
    pub init_time_s: Option<f64>,
    /// What a run and a Monte Carlo give (`run_figures`).
    #[serde(flatten)]
    pub window: WindowFigures,
    #[serde(flatten)]
    pub errors: ErrorFigures,
    /// Per sensor (`topics::source_name`).
    pub innovations: BTreeMap<String, InnovationFigures>,
    /// A car's.
    #[serde(flatten)]
    pub ground: Option<GroundFigures>,
    /// A car's: the parameters the filter estimated, at its last estimate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parameters: Option<BTreeMap<&'static str, ParameterFigure>>,
}

/// Position and velocity errors over the window, against the filter's own σ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorFigures {
    /// Per-axis position and velocity errors inside the filter's own ±1σ and ±2σ (a
    /// consistent filter: 0.683 and 0.954); NaN with no finite error of finite σ.
    pub frac_in_1sigma: f64,
    pub frac_in_2sigma: f64,
    pub pos_err_rms_m: f64,
    pub vel_err_rms_mps: f64,
}

impl ErrorFigures {
    /// `pairs`: each estimate with the truth or reference at its time.
    pub fn of(pairs: &[(Estimate, TruthState)], window: [f64; 2]) -> Self {
        let (frac_in_1sigma, frac_in_2sigma) = sigma_fractions(pairs, window);
        let in_window: Vec<&(Estimate, TruthState)> = pairs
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
        Self {
            frac_in_1sigma,
            frac_in_2sigma,
            pos_err_rms_m: rms(&|(e, t)| norm3(e.p_n_m, t.p_n_m)),
            vel_err_rms_mps: rms(&|(e, t)| norm3(e.v_n_mps, t.v_n_mps)),
        }
    }
}

/// Per-axis position and velocity errors inside the filter's own ±1σ and ±2σ, over the window.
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

/// One sensor's innovations over the whole log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InnovationFigures {
    pub count: usize,
    pub fused: usize,
    pub test_ratio_median: f64,
    pub test_ratio_p99: f64,
    /// Test ratios above 1: the gate's refusals.
    pub frac_over_gate: f64,
}

impl InnovationFigures {
    fn of(points: &[InnovationPoint]) -> Self {
        let ratios: Vec<f64> = points.iter().map(|x| x.1).collect();
        Self {
            count: points.len(),
            fused: points.iter().filter(|x| x.2).count(),
            test_ratio_median: percentile(&ratios, 50.0),
            test_ratio_p99: percentile(&ratios, 99.0),
            frac_over_gate: ratios.iter().filter(|r| **r > 1.0).count() as f64 / ratios.len().max(1) as f64,
        }
    }
}

/// An estimated parameter and its σ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ParameterFigure {
    pub value: f64,
    pub sigma: f64,
}

/// The filter's estimated parameters in its last estimate, by name.
fn parameters_at_end(messages: &[LoggedMessage], filter: &str) -> BTreeMap<&'static str, ParameterFigure> {
    let topic = topics::estimate(filter);
    let Some(last) = messages.iter().rev().find_map(|m| match m.message {
        AnyMessage::Estimate(e) if m.topic == topic => Some(e),
        _ => None,
    }) else {
        return BTreeMap::new();
    };
    (0..last.param_id.len())
        .filter_map(|k| {
            let figure = ParameterFigure {
                value: last.param_value[k],
                sigma: last.param_var[k].sqrt(),
            };
            param::name_of(last.param_id[k]).map(|name| (name, figure))
        })
        .collect()
}

/// The scored-against track in time order, east and north, for the track plot.
fn reference_track(reference: &HashMap<u64, TruthState>) -> Vec<(f64, f64)> {
    let mut points: Vec<(u64, (f64, f64))> = reference.iter().map(|(t, s)| (*t, (s.p_n_m[1], s.p_n_m[0]))).collect();
    points.sort_by_key(|p| p.0);
    points.into_iter().map(|p| p.1).collect()
}

/// A log's evaluation: its figures, and what its plots draw.
pub struct LogReport {
    pub figures: LogFigures,
    evaluation: MonteCarlo,
    reference: Vec<(f64, f64)>,
    pairs: BTreeMap<String, Vec<(Estimate, TruthState)>>,
    tracks: BTreeMap<String, Vec<(f64, f64)>>,
    innovations: BTreeMap<String, BTreeMap<String, Vec<InnovationPoint>>>,
    lateness: BTreeMap<String, Vec<(f64, f64)>>,
    fixes: Vec<Gps>,
    frame: LocalFrame,
    track: Track,
}

impl LogReport {
    /// Writes the plots into `dir` (which must exist), each titled with `subtitle`: the Monte
    /// Carlo's figures of the one run, the horizontal track, a car's horizontal error beside
    /// its fixes', each filter's innovation test ratios and the processes' lateness. Returns
    /// the files written.
    pub fn write_plots(&self, dir: &Path, subtitle: &str) -> Result<Vec<PathBuf>, PlotError> {
        let figures = &self.figures;
        let window = figures.window_s;
        let mut plots = write_plots(&self.evaluation, dir, subtitle)?;
        let mut lines: Vec<Series> = vec![(figures.against.name().to_string(), self.reference.clone())];
        lines.extend(self.tracks.iter().map(|(f, p)| (f.clone(), p.clone())));
        let path = dir.join("track.png");
        write_track(&path, &format!("Horizontal track — {subtitle}"), &lines)?;
        plots.push(path);
        if let Some(g) = &figures.gnss {
            // A car's horizontal error against time, each mean offset removed.
            let mut series: Vec<Series> = figures
                .filters
                .iter()
                .filter_map(|(name, f)| {
                    let pairs = self.pairs.get(name).map(Vec::as_slice).unwrap_or(&[]);
                    let offset = f.ground.as_ref()?.mean_offset_ne_m;
                    Some((name.clone(), horizontal_error_series(pairs, window, offset)))
                })
                .collect();
            series.push((
                "GNSS fixes".to_string(),
                gnss_error_series(&self.fixes, &self.frame, &self.track, window, g.mean_offset_ne_m),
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
        for (f, sensors) in &self.innovations {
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
        let series: Vec<Series> = self.lateness.iter().map(|(p, v)| (p.clone(), v.clone())).collect();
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
        Ok(plots)
    }
}
