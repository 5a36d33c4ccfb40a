//! The Monte Carlo campaign: N seeded offline runs of a scenario, each with every filter
//! evaluated against truth at every tick (`eval::montecarlo` sums and summarises them). Runs
//! execute in parallel, but their results are added in run order, so the figures do not
//! depend on `--jobs`.

use super::offline::{OfflineError, OfflineRun};
use crate::config::RunConfig;
use crate::eval::montecarlo::{Case, MonteCarlo, RunResult};
use crate::eval::{TruthEvaluator, TruthParameters};
use crate::filters::{filter_context, make_filter, AidingSet, FilterKind};
use std::collections::BTreeMap;

/// Why a campaign stopped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CampaignError {
    #[error("run {run}")]
    Run {
        run: usize,
        #[source]
        source: OfflineError,
    },
}

/// Runs one seeded flight with the filters beside it.
pub fn run_one(
    base: &RunConfig,
    case: Case,
    aiding: AidingSet,
    filters: &[FilterKind],
    seed: u64,
) -> Result<RunResult, OfflineError> {
    let (truth_cfg, nominal) = case.configure(base, seed);
    let ctx = filter_context(&nominal, aiding);
    let built = filters.iter().map(|f| make_filter(*f, &ctx)).collect();
    let mut run = OfflineRun::with_filters(&truth_cfg, built)?;
    let mut sink = TruthEvaluator::new(&FilterKind::names(filters))
        .with_parameters(TruthParameters {
            ct0: truth_cfg.vehicle.thrust_ct0,
            kt: truth_cfg.vehicle.torque_per_thrust_m,
            mass: truth_cfg.vehicle.mass_kg,
        })
        .with_tracking(&truth_cfg);
    let Ok(()) = run.run(&mut sink);
    Ok(RunResult {
        tracking: sink.tracking(),
        standing: sink.standing,
        errors: sink.errors,
        tick_cpu_ns: run.estimators.iter().map(|e| e.tick_cpu_ns.clone()).collect(),
    })
}

/// Runs `runs` flights (seeds 1..=runs) on `jobs` threads; `progress` is called once per
/// finished run. Results are added in seed order.
pub fn run_monte_carlo(
    base: &RunConfig,
    case: Case,
    aiding: AidingSet,
    filters: &[FilterKind],
    runs: usize,
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<MonteCarlo, CampaignError> {
    run_seeds(base, case, aiding, filters, 1..=runs as u64, jobs, progress)
}

/// Runs the flights of `seeds` (a shard's, or a whole campaign's) on `jobs` threads; `progress`
/// is called once per finished run. Results are added in seed order.
pub fn run_seeds(
    base: &RunConfig,
    case: Case,
    aiding: AidingSet,
    filters: &[FilterKind],
    seeds: std::ops::RangeInclusive<u64>,
    jobs: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<MonteCarlo, CampaignError> {
    let started = std::time::Instant::now();
    let first = *seeds.start();
    let runs = seeds.count();
    let mut mc = MonteCarlo::new(base, case, aiding, &FilterKind::names(filters), runs);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<RunResult, OfflineError>)>();
    let mut failure = None;
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1).min(runs.max(1)) {
            let tx = tx.clone();
            let next = &next;
            scope.spawn(move || loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= runs {
                    break;
                }
                let result = run_one(base, case, aiding, filters, first + i as u64);
                if tx.send((i, result)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        let mut pending: BTreeMap<usize, RunResult> = BTreeMap::new();
        let mut next_to_add = 0;
        for (i, result) in rx {
            progress();
            match result {
                Ok(r) => {
                    pending.insert(i, r);
                }
                Err(source) => {
                    failure.get_or_insert(CampaignError::Run {
                        run: first as usize + i,
                        source,
                    });
                    next.store(runs, std::sync::atomic::Ordering::Relaxed);
                }
            }
            while let Some(r) = pending.remove(&next_to_add) {
                mc.add(first + next_to_add as u64, r);
                next_to_add += 1;
            }
        }
    });
    if let Some(e) = failure {
        return Err(e);
    }
    mc.wall_s = started.elapsed().as_secs_f64();
    Ok(mc)
}
