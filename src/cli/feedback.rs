//! `--feedback`: what the run's flight controller flies on, over the controller file's
//! `feedback`, for `fsvd sim`, `fsvd launch` and `fsvd montecarlo` alike.

use anyhow::Result;
use clap::ValueEnum;
use fsvd::config::RunConfig;
use fsvd::filters::FilterKind;

/// The state the flight controller closes its loops on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FeedbackSource {
    /// The simulator's truth (the reproduction's lab condition).
    Truth,
    /// The FSVD's estimate.
    Fsvd,
    /// The FSVD estimating C_T0 and k_T.
    FsvdPe,
    /// The FSVD estimating C_T0, k_T and the mass.
    FsvdPeMass,
    /// The INS/GPS baseline's estimate.
    Ins,
    /// The ExVD's estimate.
    Exvd,
    /// The EmVD's estimate.
    Emvd,
}

impl FeedbackSource {
    /// The name `controller.feedback` takes: `truth` or the filter's.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Truth => "truth",
            Self::Fsvd => "fsvd",
            Self::FsvdPe => "fsvd-pe",
            Self::FsvdPeMass => "fsvd-pe-mass",
            Self::Ins => "ins",
            Self::Exvd => "exvd",
            Self::Emvd => "emvd",
        }
    }

    /// The filter the controller flies on, which must run; none for truth.
    pub fn filter(&self) -> Option<FilterKind> {
        match self {
            Self::Truth => None,
            Self::Fsvd => Some(FilterKind::Fsvd),
            Self::FsvdPe => Some(FilterKind::FsvdPe),
            Self::FsvdPeMass => Some(FilterKind::FsvdPeMass),
            Self::Ins => Some(FilterKind::Ins),
            Self::Exvd => Some(FilterKind::Exvd),
            Self::Emvd => Some(FilterKind::Emvd),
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
