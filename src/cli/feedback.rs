//! `--feedback`: what the run's flight controller flies on, over the controller file's
//! `feedback`, for `fsvd sim`, `fsvd launch` and `fsvd montecarlo` alike.

use anyhow::Result;
use clap::builder::PossibleValue;
use clap::ValueEnum;
use fsvd::config::RunConfig;
use fsvd::filters::{check_vehicle, FilterKind};
use std::sync::OnceLock;

/// The state the flight controller closes its loops on: the simulator's truth (the
/// reproduction's lab condition) or the estimate of a filter that runs on a quadrotor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeedbackSource(pub Option<FilterKind>);

impl FeedbackSource {
    pub const TRUTH: Self = Self(None);

    /// The name `controller.feedback` takes: `truth` or the filter's.
    pub fn name(&self) -> &'static str {
        self.0.map_or("truth", |f| f.name())
    }

    /// The filter the controller flies on, which must run; none for truth.
    pub fn filter(&self) -> Option<FilterKind> {
        self.0
    }
}

impl ValueEnum for FeedbackSource {
    /// Truth, then every filter a quadrotor can fly on, in the filters' own order.
    fn value_variants<'a>() -> &'a [Self] {
        static SOURCES: OnceLock<Vec<FeedbackSource>> = OnceLock::new();
        SOURCES.get_or_init(|| {
            std::iter::once(Self::TRUTH)
                .chain(
                    FilterKind::value_variants()
                        .iter()
                        .filter(|f| check_vehicle(**f, false).is_ok())
                        .map(|f| Self(Some(*f))),
                )
                .collect()
        })
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        match self.0 {
            None => Some(PossibleValue::new("truth").help("The simulator's truth (the reproduction's lab condition)")),
            Some(f) => f.to_possible_value(),
        }
    }
}

/// Sets the controller's feedback in `cfg`; refused for a car, which has no flight controller.
pub fn set_feedback(cfg: &mut RunConfig, source: FeedbackSource) -> Result<()> {
    anyhow::ensure!(
        !cfg.scenario.trajectory.is_car(),
        "--feedback {}: {} is a car drive, which has no flight controller",
        source.name(),
        cfg.scenario.name
    );
    cfg.controller.feedback = source.name().to_string();
    Ok(())
}

/// `filters` with the one the controller flies on appended, when it is missing.
pub fn add_feedback_filter(source: Option<FeedbackSource>, filters: &mut Vec<FilterKind>) {
    if let Some(filter) = source.and_then(|s| s.filter()) {
        if !filters.contains(&filter) {
            filters.push(filter);
        }
    }
}

/// What a log records as the run's feedback: the controller's, when the run has its own
/// flight controller (not a car, a replay or a controller outside the run).
pub fn recorded_feedback(cfg: &RunConfig, own_controller: bool) -> Option<String> {
    (own_controller && !cfg.scenario.trajectory.is_car()).then(|| cfg.controller.feedback.clone())
}
