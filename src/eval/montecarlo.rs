//! Monte Carlo (docs/design.md, "Evaluation", ch. 5.3): N seeded flights of the scenario, every
//! filter evaluated against truth at every tick, errors and NEES averaged over runs. Per-tick
//! sums are exact (`exact`), so they do not depend on `--jobs` nor on how a campaign is split
//! into shards (`shard`); the per-run records are kept in seed order.

use super::exact::{CpuHistogram, ExactSum};
use super::stats::{mean, median, nees_band};
use super::tracking::Tracking;
use super::{Standing, StepErrors, METRICS};
use crate::config::{Outage, RunConfig};
use crate::filters::{default_filters, AidingSet, FilterKind};
use crate::messages::TICK_NS;
use crate::sensors::noise::{normal, stream, StreamId};
use std::collections::BTreeMap;

/// Which randomness the truth has (the filters always keep their nominal R, Q and P0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Case {
    /// Every random source zeroed (ch. 5.3.1): model, integrator and filter must agree.
    Systematic,
    /// Filter and truth parameters equal, σ_U = 0: the reproduction.
    Identical,
    /// As identical, with σ_U = 10 mV on every motor, known to the filters.
    ActuatorNoise,
    /// As identical, but the truth's thrust coefficient C_T0 and torque coefficient k_T are
    /// drawn per run with `PARAMETER_SIGMA` (ch. 5.3.6); the filters keep the nominal values.
    Varied,
    /// As varied, with `fsvd-pe` (the FSVD estimating C_T0 and k_T, ch. 5.3.7) beside the
    /// others.
    Estimated,
    /// As estimated, the truth's mass drawn too, with `fsvd-pe-mass` (estimating it as well).
    EstimatedMass,
}

/// The figures of each estimated parameter a summary gives: mean |error| and mean σ at the
/// window's end (%), and the fraction of runs inside their own 2σ.
const PARAMETERS: [(&str, &str, &str); 3] = [
    ("ct0_err_final_pct", "ct0_sigma_final_pct", "ct0_inside_2sigma_frac"),
    ("kt_err_final_pct", "kt_sigma_final_pct", "kt_inside_2sigma_frac"),
    ("mass_err_final_pct", "mass_sigma_final_pct", "mass_inside_2sigma_frac"),
];

/// σ of the per-run relative draws of the truth's C_T0 and k_T (ch. 5.3.6: ±5 %).
pub const PARAMETER_SIGMA: f64 = 0.05;

impl Case {
    pub fn name(&self) -> &'static str {
        match self {
            Self::Systematic => "systematic",
            Self::Identical => "identical",
            Self::ActuatorNoise => "actuator-noise",
            Self::Varied => "varied",
            Self::Estimated => "estimated",
            Self::EstimatedMass => "estimated-mass",
        }
    }

    /// Whether the truth's propulsion parameters are drawn per run.
    pub fn varies_propulsion(&self) -> bool {
        matches!(self, Self::Varied | Self::Estimated | Self::EstimatedMass)
    }

    /// The filters a case runs by default: `estimated` is the one with `fsvd-pe` beside them.
    pub fn default_filters(&self, car: bool) -> Vec<FilterKind> {
        let mut filters = default_filters(car);
        if !car {
            match self {
                Self::Estimated => filters.insert(0, FilterKind::FsvdPe),
                Self::EstimatedMass => filters[0] = FilterKind::FsvdPeMass,
                _ => {}
            }
        }
        filters
    }

    /// The truth's configuration for run `seed` and the filters' nominal one.
    pub fn configure(&self, base: &RunConfig, seed: u64) -> (RunConfig, RunConfig) {
        let mut nominal = base.clone();
        nominal.scenario.seed = seed;
        if *self == Self::ActuatorNoise {
            nominal.scenario.actuator_noise_v = 0.010;
        }
        let mut truth = nominal.clone();
        if *self == Self::Systematic {
            let s = &mut truth.sensors;
            for axis in [&mut s.imu.accel, &mut s.imu.gyro] {
                axis.noise = 0.0;
                axis.initial_bias_sigma = 0.0;
                axis.drift_density = 0.0;
            }
            s.baro.noise_pa = 0.0;
            s.baro.offset_sigma_pa = 0.0;
            s.mag.noise = 0.0;
            s.gps.horizontal_sigma_m = 0.0;
            s.gps.vertical_sigma_m = 0.0;
            s.gps.velocity_sigma_mps = 0.0;
            s.motor_speed.noise_radps = 0.0;
            s.odometer.noise_mps = 0.0;
            truth.scenario.actuator_noise_v = 0.0;
        }
        if self.varies_propulsion() {
            // A stream of its own: run i's sensor noise is the same as in the identical case.
            let mut rng = stream(seed, StreamId::VehicleParameters);
            truth.vehicle.thrust_ct0 *= 1.0 + PARAMETER_SIGMA * normal(&mut rng);
            truth.vehicle.torque_per_thrust_m *= 1.0 + PARAMETER_SIGMA * normal(&mut rng);
            // Drawn after the two, so they are the varied case's.
            if *self == Self::EstimatedMass {
                truth.vehicle.mass_kg *= 1.0 + PARAMETER_SIGMA * normal(&mut rng);
            }
        }
        (truth, nominal)
    }
}

/// One run's per-tick errors and per-tick filter CPU times, per filter, and how the truth
/// followed the demand (none for a car, or where the truth is not known).
pub struct RunResult {
    pub errors: Vec<Vec<StepErrors>>,
    /// Per filter: how it stood after the truth's touch-downs.
    pub standing: Vec<Standing>,
    pub tick_cpu_ns: Vec<Vec<u64>>,
    pub tracking: Option<Tracking>,
}

/// Sums over runs, per filter and tick.
pub struct FilterAggregate {
    pub name: String,
    /// Per tick, per metric: exact sum over runs of finite values, and their count.
    pub(crate) sums: Vec<[ExactSum; METRICS.len()]>,
    pub(crate) counts: Vec<[u32; METRICS.len()]>,
    /// Per run: the window mean of the position error.
    pub run_window_pos_m: Vec<f64>,
    /// Per run: the error and σ of each estimated parameter at the window's end, in the
    /// order of `PARAMETERS` (NaN if not estimated).
    pub run_final_parameters: Vec<[(f64, f64); PARAMETERS.len()]>,
    /// Per run: how the filter stood after the truth's touch-downs.
    pub run_standing: Vec<Standing>,
    /// Every tick's filter CPU time over every run.
    pub(crate) tick_cpu: CpuHistogram,
}

impl FilterAggregate {
    /// Mean over runs of metric `m` at every tick.
    pub fn mean_curve(&self, m: usize) -> Vec<f64> {
        self.sums
            .iter()
            .zip(&self.counts)
            .map(|(s, c)| if c[m] > 0 { s[m].value() / c[m] as f64 } else { f64::NAN })
            .collect()
    }
}

pub struct MonteCarlo {
    pub case: Case,
    pub aiding: AidingSet,
    /// What the flight controller flew on (`controller.feedback`); `None` for a car, which has
    /// no flight controller.
    pub feedback: Option<String>,
    pub runs: usize,
    pub window_s: [f64; 2],
    pub t_s: Vec<f64>,
    pub filters: Vec<FilterAggregate>,
    /// Per run, in the order added (seed order): its seed.
    pub seeds: Vec<u64>,
    /// Per run, in the order added: the truth against the demand (`None` for a car).
    pub run_tracking: Vec<Option<Tracking>>,
    pub wall_s: f64,
    /// The aid outage the runs had (the configuration's first), whose drift the figures give.
    pub aid_outage: Option<Outage>,
}

impl MonteCarlo {
    pub fn new(base: &RunConfig, case: Case, aiding: AidingSet, filters: &[String], runs: usize) -> Self {
        let ticks = base.scenario.ticks() as usize + 1;
        Self {
            case,
            aiding,
            feedback: (!base.scenario.trajectory.is_car()).then(|| base.controller.feedback.clone()),
            runs: 0,
            window_s: base.scenario.evaluation_window_s,
            t_s: (0..ticks).map(|k| (k as u64 * TICK_NS) as f64 * 1e-9).collect(),
            filters: filters
                .iter()
                .map(|name| FilterAggregate {
                    name: name.clone(),
                    sums: vec![Default::default(); ticks],
                    counts: vec![[0; METRICS.len()]; ticks],
                    run_window_pos_m: Vec::with_capacity(runs),
                    run_final_parameters: Vec::with_capacity(runs),
                    run_standing: Vec::with_capacity(runs),
                    tick_cpu: CpuHistogram::default(),
                })
                .collect(),
            seeds: Vec::with_capacity(runs),
            run_tracking: Vec::with_capacity(runs),
            wall_s: 0.0,
            aid_outage: Outage::all(&base.sensors.aid_outages_s).first().copied(),
        }
    }

    /// The drift of the mean position error `pos` over the aid outage [a, b), T = b − a:
    /// Δe(T/2), Δe(T) and the growth ratio r = Δe(T)/Δe(T/2) (Table 5.1's drift: 2 linear, 4
    /// quadratic), Δe(τ) = e(a + τ) − e(a). e(t) is the mean at the last tick before t: the
    /// estimate that has gone τ without aid, since the tick at b fuses the first fix after
    /// it. `None` without an outage, or one that does not lie inside the run after its first tick.
    pub fn outage_drift(&self, pos: &[f64]) -> Option<[f64; 3]> {
        let o = self.aid_outage?;
        let before = |t_s: f64| {
            let k = (t_s * 1e9 / TICK_NS as f64).round() as usize;
            k.checked_sub(1).and_then(|k| pos.get(k)).copied()
        };
        let e0 = before(o.start_s)?;
        let half = before(0.5 * (o.start_s + o.end_s))? - e0;
        let full = before(o.end_s)? - e0;
        Some([half, full, full / half])
    }

    fn in_window(&self, k: usize) -> bool {
        let t = self.t_s[k];
        t >= self.window_s[0] - 1e-9 && t <= self.window_s[1] + 1e-9
    }

    /// Adds run `seed`; runs are added in seed order, so the per-run records are in seed order.
    pub fn add(&mut self, seed: u64, result: RunResult) {
        self.runs += 1;
        self.seeds.push(seed);
        self.run_tracking.push(result.tracking);
        for (f, ((errors, cpu), standing)) in result
            .errors
            .into_iter()
            .zip(result.tick_cpu_ns)
            .zip(result.standing)
            .enumerate()
        {
            let mut window = Vec::new();
            let mut last = StepErrors::unscored();
            for (k, e) in errors.iter().enumerate().take(self.t_s.len()) {
                if self.in_window(k) {
                    window.push(e.pos_m);
                    last = *e;
                }
                let agg = &mut self.filters[f];
                for (m, (_, get)) in METRICS.iter().enumerate() {
                    let v = get(e);
                    if v.is_finite() {
                        agg.sums[k][m].add(v);
                        agg.counts[k][m] += 1;
                    }
                }
            }
            let agg = &mut self.filters[f];
            agg.run_window_pos_m.push(mean(&window));
            agg.run_final_parameters.push([
                (last.ct0_pct, last.sigma_ct0_pct),
                (last.kt_pct, last.sigma_kt_pct),
                (last.mass_pct, last.sigma_mass_pct),
            ]);
            agg.run_standing.push(standing);
            for ns in cpu {
                agg.tick_cpu.add(ns);
            }
        }
    }

    fn window_values(&self, curve: &[f64]) -> Vec<f64> {
        curve
            .iter()
            .enumerate()
            .filter(|(k, _)| self.in_window(*k))
            .map(|(_, v)| *v)
            .collect()
    }

    /// The figures of one filter, as the JSON summary names them.
    pub fn figures(&self, f: &FilterAggregate) -> BTreeMap<&'static str, f64> {
        let metric = |name: &str| METRICS.iter().position(|(n, _)| *n == name).unwrap_or(0);
        let window_mean = |name: &str| mean(&self.window_values(&f.mean_curve(metric(name))));
        let (lo, hi) = nees_band(3.0, self.runs.max(1));
        let nees = |name: &str| {
            let w = self.window_values(&f.mean_curve(metric(name)));
            let inside = w.iter().filter(|v| (lo..=hi).contains(*v)).count();
            let scored = w.iter().filter(|v| v.is_finite()).count();
            (median(&w), inside as f64 / scored.max(1) as f64)
        };
        let (np, npf) = nees("nees_pos");
        let (nv, nvf) = nees("nees_vel");
        let (na, naf) = nees("nees_att");
        let run_means: Vec<f64> = f.run_window_pos_m.iter().copied().filter(|v| v.is_finite()).collect();
        let mut figures = BTreeMap::from([
            ("pos_err_mean_m", window_mean("pos_err_m")),
            ("vel_err_mean_mps", window_mean("vel_err_mps")),
            ("att_err_mean_deg", window_mean("att_err_deg")),
            ("quat_err_mean", window_mean("quat_err")),
            ("ba_err_mean_mps2", window_mean("ba_err_mps2")),
            ("bw_err_mean_radps", window_mean("bw_err_radps")),
            ("pos_err_run_min_m", run_means.iter().copied().fold(f64::NAN, f64::min)),
            ("pos_err_run_max_m", run_means.iter().copied().fold(f64::NAN, f64::max)),
            ("nees_pos_median", np),
            ("nees_vel_median", nv),
            ("nees_att_median", na),
            ("nees_pos_frac_in_95", npf),
            ("nees_vel_frac_in_95", nvf),
            ("nees_att_frac_in_95", naf),
            ("tick_us_median", f.tick_cpu.percentile(50.0) * 1e-3),
            ("tick_us_p99", f.tick_cpu.percentile(99.0) * 1e-3),
        ]);
        // A filter that estimates model parameters: their errors at the window's end, the mean
        // over runs, and how many runs end inside their own 2σ.
        let mut all_inside: Option<Vec<bool>> = None;
        for (p, (err_key, sigma_key, inside_key)) in PARAMETERS.iter().enumerate() {
            let finals: Vec<(f64, f64)> = f
                .run_final_parameters
                .iter()
                .map(|run| run[p])
                .filter(|(e, s)| e.is_finite() && s.is_finite())
                .collect();
            if finals.is_empty() {
                continue;
            }
            let runs = finals.len() as f64;
            let inside: Vec<bool> = finals.iter().map(|(e, s)| *e <= 2.0 * s).collect();
            figures.insert(*err_key, finals.iter().map(|(e, _)| e).sum::<f64>() / runs);
            figures.insert(*sigma_key, finals.iter().map(|(_, s)| s).sum::<f64>() / runs);
            figures.insert(*inside_key, inside.iter().filter(|i| **i).count() as f64 / runs);
            all_inside = Some(match all_inside {
                None => inside,
                Some(all) => all.iter().zip(&inside).map(|(a, b)| *a && *b).collect(),
            });
        }
        // A scenario that lands: the largest velocity error standing after a touch-down, over
        // every run, and the ticks there not *valid*.
        let standing: Vec<&Standing> = f.run_standing.iter().filter(|s| s.ticks > 0).collect();
        if !standing.is_empty() {
            let largest = standing.iter().map(|s| s.vel_err_max_mps).fold(f64::NAN, f64::max);
            figures.insert("standing_vel_err_max_mps", largest);
            figures.insert(
                "standing_not_valid_ticks",
                standing.iter().map(|s| s.not_valid_ticks).sum::<usize>() as f64,
            );
        }
        if let Some([half, full, ratio]) = self.outage_drift(&f.mean_curve(metric("pos_err_m"))) {
            figures.insert("outage_drift_half_m", half);
            figures.insert("outage_drift_m", full);
            figures.insert("outage_drift_ratio", ratio);
        }
        if let Some(all) = all_inside {
            figures.insert(
                "params_inside_2sigma_frac",
                all.iter().filter(|i| **i).count() as f64 / all.len() as f64,
            );
        }
        figures
    }

    /// Runs that crashed, by seed, in seed order.
    pub fn crashed_seeds(&self) -> Vec<u64> {
        self.seeds
            .iter()
            .copied()
            .zip(&self.run_tracking)
            .filter(|(_, t)| t.is_some_and(|t| t.crashed()))
            .map(|(seed, _)| seed)
            .collect()
    }

    /// Mean over runs of the truth's window-mean and window-largest distance to the demand, m;
    /// NaN when no run has a demand.
    pub fn tracking_means(&self) -> (f64, f64) {
        let tracked: Vec<&Tracking> = self.run_tracking.iter().flatten().collect();
        let of = |f: fn(&Tracking) -> f64| mean(&tracked.iter().map(|t| f(t)).collect::<Vec<_>>());
        (of(|t| t.err_mean_m), of(|t| t.err_max_m))
    }

    /// Whether any run had a demand to follow (a quadrotor), so the tracking figures mean something.
    pub fn tracked(&self) -> bool {
        self.run_tracking.iter().any(Option::is_some)
    }

    /// The one-line JSON object of `fsvd montecarlo --json`: the tracking figures are null
    /// where no run had a demand (a car).
    pub fn to_json(&self) -> serde_json::Value {
        let filters: serde_json::Map<String, serde_json::Value> = self
            .filters
            .iter()
            .map(|f| (f.name.clone(), serde_json::json!(self.figures(f))))
            .collect();
        let (track_mean, track_max) = self.tracking_means();
        let tracked = self.tracked();
        serde_json::json!({
            "case": self.case.name(),
            "aiding": self.aiding.name(),
            "feedback": self.feedback,
            "runs": self.runs,
            "window_s": self.window_s,
            "wall_s": self.wall_s,
            "aid_outage_s": self.aid_outage.map(|o| [o.start_s, o.end_s]),
            "nees_band_95": nees_band(3.0, self.runs.max(1)),
            "crashed_runs": tracked.then(|| self.crashed_seeds().len()),
            "crashed_seeds": tracked.then(|| self.crashed_seeds()),
            "track_err_mean_m": tracked.then_some(track_mean),
            "track_err_max_m": tracked.then_some(track_max),
            "filters": filters,
        })
    }

    /// One row per run, in seed order: whether and how it crashed, the truth's tracking
    /// figures, and each filter's window mean of the position error.
    pub fn to_runs_csv(&self) -> String {
        let mut out = String::from("seed,crashed,crash_t_s,crash_kind,track_err_mean_m,track_err_max_m");
        for f in &self.filters {
            out.push_str(&format!(",{0}.pos_err_mean_m,{0}.standing_vel_err_max_mps", f.name));
        }
        out.push('\n');
        for (run, tracking) in self.run_tracking.iter().enumerate() {
            let crash = tracking.and_then(|t| t.crash);
            let cell = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
            out.push_str(&format!(
                "{},{},{},{},{},{}",
                self.seeds[run],
                tracking.map_or(String::new(), |t| t.crashed().to_string()),
                crash.map_or(String::new(), |c| format!("{:.3}", c.t_s)),
                crash.map_or("", |c| c.kind.name()),
                cell(tracking.map(|t| t.err_mean_m)),
                cell(tracking.map(|t| t.err_max_m)),
            ));
            for f in &self.filters {
                let standing = f.run_standing.get(run).filter(|s| s.ticks > 0);
                out.push_str(&format!(
                    ",{},{}",
                    cell(f.run_window_pos_m.get(run).copied()),
                    cell(standing.map(|s| s.vel_err_max_mps))
                ));
            }
            out.push('\n');
        }
        out
    }

    /// Per-tick mean curves: one row per tick, columns per filter and metric.
    pub fn to_csv(&self) -> String {
        let mut out = String::from("t_s");
        for f in &self.filters {
            for (m, _) in METRICS.iter() {
                out.push_str(&format!(",{}.{m}", f.name));
            }
        }
        out.push('\n');
        let curves: Vec<Vec<Vec<f64>>> = self
            .filters
            .iter()
            .map(|f| (0..METRICS.len()).map(|m| f.mean_curve(m)).collect())
            .collect();
        for (k, t) in self.t_s.iter().enumerate() {
            out.push_str(&format!("{t:.2}"));
            for c in &curves {
                for m in c {
                    out.push_str(&format!(",{}", m[k]));
                }
            }
            out.push('\n');
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `name` is the flag value a case is given by.
    #[test]
    fn case_names_are_their_flag_values() {
        use clap::ValueEnum;
        for case in Case::value_variants() {
            assert_eq!(case.to_possible_value().expect("a flag value").get_name(), case.name());
        }
    }

    /// *varied* moves only the truth's C_T0 and k_T, by 5 % σ over runs, from a stream of its
    /// own: the filters' configuration stays nominal and run i's sensors are the identical
    /// case's; *estimated* flies the same vehicles.
    #[test]
    fn varied_draws_the_truths_propulsion_parameters_and_nothing_else() {
        let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
        let (mut ct, mut kt) = (Vec::new(), Vec::new());
        for seed in 1..=400 {
            let (truth, nominal) = Case::Varied.configure(&base, seed);
            let (same_truth, _) = Case::Identical.configure(&base, seed);
            assert_eq!(
                Case::Estimated.configure(&base, seed),
                (truth.clone(), nominal.clone()),
                "estimated flies the varied case's vehicles"
            );
            assert_eq!(nominal, same_truth, "the filters keep the nominal model");
            assert_eq!(truth.sensors, same_truth.sensors);
            assert_eq!(truth.scenario, same_truth.scenario);
            ct.push(truth.vehicle.thrust_ct0 / base.vehicle.thrust_ct0 - 1.0);
            kt.push(truth.vehicle.torque_per_thrust_m / base.vehicle.torque_per_thrust_m - 1.0);
            let mut rest = truth.vehicle.clone();
            rest.thrust_ct0 = base.vehicle.thrust_ct0;
            rest.torque_per_thrust_m = base.vehicle.torque_per_thrust_m;
            assert_eq!(rest, base.vehicle, "only C_T0 and k_T move");
        }
        let sd = |x: &[f64]| (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
        for (name, x) in [("C_T0", &ct), ("k_T", &kt)] {
            assert!((sd(x) - PARAMETER_SIGMA).abs() < 0.006, "{name}: σ {}", sd(x));
        }
    }
}
