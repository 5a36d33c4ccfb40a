//! The per-filter lines a run prints, shared by `fsvd sim`, `fsvd launch` and `fsvd eval`;
//! the figures are the library's (`eval::report`), a run's computed as a Monte Carlo's.

use fsvd::config::RunConfig;
use fsvd::eval::log::Against;
use fsvd::eval::montecarlo::RunResult;
use fsvd::eval::report::{one_run, run_figures, WindowFigures};
use fsvd::eval::tracking::Tracking;
use fsvd::filters::AidingSet;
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
            "  {name:>5}: position {:.3} m, velocity {:.3} m/s, attitude {:.3}° against {} ({t0:.0}–{t1:.0} s); NEES {:.1}/{:.1}/{:.1}{tick}{standing}",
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
