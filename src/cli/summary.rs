//! The per-filter lines a run prints, shared by `fsvd sim`, `fsvd launch` and `fsvd eval`;
//! the figures are the library's (`eval::report`), a run's computed as a Monte Carlo's.

use fsvd::config::RunConfig;
use fsvd::eval::log::Against;
use fsvd::eval::montecarlo::RunResult;
use fsvd::eval::report::{one_run, run_figures, WindowFigures};
use fsvd::eval::tracking::Tracking;
use fsvd::filters::{filter_context, make_filter, AidingSet, FilterKind};
use fsvd::messages::TICK_NS;
use fsvd::recording::LoggedMessage;
use fsvd::runtime::estimator::Estimator;
use std::collections::BTreeMap;

/// Window figures per filter from one run's per-tick errors (and tick CPU times, if measured:
/// without them the `tick_us_*` figures are left out).
pub fn window_figures(
    cfg: &RunConfig,
    aiding: AidingSet,
    filters: &[String],
    result: RunResult,
) -> BTreeMap<String, WindowFigures> {
    run_figures(&one_run(cfg, aiding, filters, result))
}

/// One line per filter on stderr: errors against truth (or the reference) over the window,
/// NEES, tick time.
pub fn print_filter_lines<'a>(
    cfg: &RunConfig,
    figures: impl IntoIterator<Item = (&'a String, &'a WindowFigures)>,
    against: Against,
) {
    let [t0, t1] = cfg.scenario.evaluation_window_s;
    for (name, f) in figures {
        let v = |k: &str| f.get(k).copied().unwrap_or(f64::NAN);
        // A figure that is not a finite number is left out, as the JSON summary has it null.
        let finite = |k: &str| f.get(k).copied().filter(|x| x.is_finite());
        let started = finite("init_time_s")
            .map(|t| format!("; started at {t:.1} s"))
            .unwrap_or_default();
        let tick = finite("tick_us_median")
            .map(|t| format!("; {t:.0} µs per tick"))
            .unwrap_or_default();
        let standing = finite("standing_vel_err_max_mps")
            .map(|s| {
                format!(
                    "; standing after touch-down: velocity error ≤ {s:.3} m/s, {} ticks not valid",
                    v("standing_not_valid_ticks")
                )
            })
            .unwrap_or_default();
        eprintln!(
            "  {name:>5}: position {:.3} m, velocity {:.3} m/s, attitude {:.3}° against {} ({t0:.0}–{t1:.0} s); NEES {:.1}/{:.1}/{:.1}{started}{tick}{standing}",
            v("pos_err_mean_m"),
            v("vel_err_mean_mps"),
            v("att_err_mean_deg"),
            against.name(),
            v("nees_pos_median"),
            v("nees_vel_median"),
            v("nees_att_median"),
        );
    }
}

/// The truth against the demand, on stderr, for a run that has one.
pub fn print_tracking_line(cfg: &RunConfig, tracking: Option<&Tracking>) {
    if let Some(t) = tracking {
        eprintln!("  {}", t.describe(cfg));
    }
}

/// Each filter's start (`init_time_s`, s; NaN, null in JSON, for one that never started) into
/// its figures, and for each that never started, why: the filter itself, run again offline
/// over the log's inputs in the same canonical order, says what it still waits for
/// (`Filter::waiting`).
pub fn starts(
    cfg: &RunConfig,
    aiding: AidingSet,
    filters: &[FilterKind],
    messages: &[LoggedMessage],
    figures: &mut BTreeMap<String, WindowFigures>,
) -> BTreeMap<String, String> {
    let names = FilterKind::names(filters);
    let started = fsvd::eval::report::init_times(messages, &names);
    let mut reasons = BTreeMap::new();
    for (kind, name) in filters.iter().zip(&names) {
        let at = started.get(name).copied().flatten();
        figures
            .entry(name.clone())
            .or_default()
            .insert("init_time_s", at.unwrap_or(f64::NAN));
        if at.is_none() {
            reasons.insert(name.clone(), why_not_started(cfg, aiding, *kind, messages));
        }
    }
    reasons
}

/// Why filter `kind` never started on `messages`: it runs again over their inputs, offline,
/// and says what it still waits for.
pub fn why_not_started(cfg: &RunConfig, aiding: AidingSet, kind: FilterKind, messages: &[LoggedMessage]) -> String {
    let mut estimator = Estimator::new(make_filter(kind, &filter_context(cfg, aiding)));
    estimator.keep_tick_cpu = false;
    let mut inputs: Vec<_> = messages.iter().filter(|m| m.message.sensor_rank().is_some()).collect();
    inputs.sort_by_key(|m| m.message.t_valid_ns());
    let mut t_k = 0;
    for m in inputs {
        while t_k < m.message.t_valid_ns() {
            let _ = estimator.tick(t_k, |_, _| Ok::<(), ()>(()));
            t_k += TICK_NS;
        }
        estimator.offer(m.message);
    }
    let _ = estimator.tick(t_k, |_, _| Ok::<(), ()>(()));
    estimator.filter.waiting().unwrap_or_else(|| {
        "it starts when run over the log's inputs offline: the bus run lost what it needed".to_string()
    })
}
