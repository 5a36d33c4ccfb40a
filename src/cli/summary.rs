//! The per-filter figures a run prints, shared by `fsvd sim` and `fsvd launch`: one run
//! through the Monte Carlo's aggregation, so a single run and a Monte Carlo name and compute
//! their figures the same way.

use fsvd::config::RunConfig;
use fsvd::eval::log::Against;
use fsvd::eval::montecarlo::{Case, MonteCarlo, RunResult};
use fsvd::eval::tracking::Tracking;
use fsvd::filters::AidingSet;

pub type Figures = serde_json::Map<String, serde_json::Value>;

/// Window figures per filter from one run's per-tick errors (and tick CPU times, if measured:
/// without them the `tick_us_*` figures are left out).
pub fn window_figures(cfg: &RunConfig, aiding: AidingSet, filters: &[String], result: RunResult) -> Figures {
    figures_of(&one_run(cfg, aiding, filters, result))
}

/// One run as a Monte Carlo of one: its curves are the run's, its figures a run's figures.
pub fn one_run(cfg: &RunConfig, aiding: AidingSet, filters: &[String], result: RunResult) -> MonteCarlo {
    let mut evaluation = MonteCarlo::new(cfg, Case::Identical, aiding, filters, 1);
    evaluation.add(result);
    evaluation
}

/// The window figures of a one-run evaluation (without `tick_us_*` when no tick was timed).
pub fn figures_of(evaluation: &MonteCarlo) -> Figures {
    let timed = evaluation.filters.iter().any(|f| !f.tick_cpu_ns.is_empty());
    evaluation
        .filters
        .iter()
        .map(|f| {
            let mut fig = evaluation.figures(f);
            if !timed {
                fig.retain(|k, _| !k.starts_with("tick_us"));
            }
            (f.name.clone(), serde_json::json!(fig))
        })
        .collect()
}

/// One line per filter on stderr: errors against truth (or the reference) over the window,
/// NEES, tick time.
pub fn print_filter_lines(cfg: &RunConfig, figures: &Figures, against: Against) {
    let [t0, t1] = cfg.scenario.evaluation_window_s;
    for (name, f) in figures {
        let v = |k: &str| f[k].as_f64().unwrap_or(f64::NAN);
        let tick = f
            .get("tick_us_median")
            .and_then(|t| t.as_f64())
            .map(|t| format!("; {t:.0} µs per tick"))
            .unwrap_or_default();
        let standing = f
            .get("standing_vel_err_max_mps")
            .and_then(|s| s.as_f64())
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
