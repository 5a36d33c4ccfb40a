//! Recording and reading MCAP logs (docs/design.md, "Recording"): one channel per topic, CDR
//! messages with `ros2msg` schemas (lossless, NaN included, and decoded by Foxglove and the
//! PyPI `mcap-ros2-support` reader without this project's code), zstd chunks flushed at least
//! every second of log time, and a metadata record describing the run.

pub mod comma2k19;
pub mod latency;
mod reader;
pub mod replay;
mod writer;

pub use reader::*;
pub use writer::*;

/// Name of the MCAP metadata record that describes a run.
pub const RUN_METADATA: &str = "fsvd.run";

/// What a log says about the run that made it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunMetadata {
    pub seed: u64,
    pub scenario: String,
    /// The whole run configuration as TOML.
    pub config_toml: String,
    pub clock_mode: String,
    pub git_revision: String,
    pub contract_version: u32,
    pub command_line: String,
    /// What the run's own flight controller flew on (`truth` or a filter); `None` for a run
    /// without one (a car, a replay, an imported drive, a controller outside the run).
    pub feedback: Option<String>,
}

impl RunMetadata {
    pub fn to_map(&self) -> std::collections::BTreeMap<String, String> {
        [
            ("seed", self.seed.to_string()),
            ("scenario", self.scenario.clone()),
            ("config", self.config_toml.clone()),
            ("clock_mode", self.clock_mode.clone()),
            ("git_revision", self.git_revision.clone()),
            ("contract_version", self.contract_version.to_string()),
            ("command_line", self.command_line.clone()),
            ("fsvd_version", env!("CARGO_PKG_VERSION").to_string()),
        ]
        .into_iter()
        .chain(self.feedback.clone().map(|f| ("feedback", f)))
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// The git revision this binary was built from (set by build.rs; "unknown" outside git).
pub const GIT_REVISION: &str = env!("FSVD_GIT_REVISION");
