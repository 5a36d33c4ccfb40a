//! Recording and reading MCAP logs (docs/design.md, "Recording"): one channel per topic, CDR
//! messages with `ros2msg` schemas (lossless, NaN included, and decoded by Foxglove and the
//! PyPI `mcap-ros2-support` reader without this project's code), zstd chunks flushed at least
//! every second of log time, and a metadata record describing the run.

pub mod comma2k19;
pub mod drive;
pub mod latency;
mod reader;
pub mod replay;
pub mod rosbag2;
mod writer;

pub use reader::*;
pub use writer::*;

use crate::config::RunConfig;
use crate::filters::{AidingSet, FilterError, FilterKind};
use replay::{Outage, OutageError};
use std::collections::BTreeMap;

/// Name of the MCAP metadata record that describes a run.
pub const RUN_METADATA: &str = "fsvd.run";

/// A metadata record as MCAP holds it: field names and their texts.
pub type MetadataRecord = BTreeMap<String, String>;

/// What a log says about the run that made it.
#[derive(Debug, Clone, PartialEq)]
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
    pub setup: RunSetup,
}

impl RunMetadata {
    pub fn to_map(&self) -> MetadataRecord {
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
        .chain(self.setup.fields())
        .map(|(k, v)| (k.to_string(), v))
        .collect()
    }
}

/// How the run estimated and which GNSS fixes it withheld: what a replay and an evaluation of
/// its log act on, recorded in fields of their own and read back typed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSetup {
    /// The filters' aiding set; `None` for a run without filters (an imported drive).
    pub aiding: Option<AidingSet>,
    /// The filters that ran, in the run's order; empty for none, or a log from before the field.
    pub filters: Vec<FilterKind>,
    /// The windows the GNSS fixes were withheld in (the scenario's, or a replay's
    /// `--gnss-outage`); empty for none, or a log from before the field.
    pub gnss_outages: Vec<Outage>,
    /// The windows the GNSS fixes and the barometer were withheld in (`--aid-outage`, [start,
    /// end)); empty for none, or a log from before the field.
    pub aid_outages: Vec<Outage>,
    /// The log is a car's, whatever its topics: recorded as `vehicle = car` by an import and
    /// by a run on a ground aiding set, so that a drive without odometer samples replays as a
    /// car's (LOGS.md, "The vehicle").
    pub car: bool,
}

/// A field of the run's metadata record that does not read back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MetadataError {
    #[error("run metadata `aiding`")]
    Aiding(#[source] FilterError),
    #[error("run metadata `filters`")]
    Filters(#[source] FilterError),
    #[error("run metadata `{0}`")]
    Outages(&'static str, #[source] OutageError),
    #[error("run metadata `vehicle`: `{0}` is not a vehicle fsvd knows (`car`; leave it out for the quadrotor)")]
    Vehicle(String),
}

impl RunSetup {
    /// The record's fields: the aiding set's name, the filters' and the outages' (`START:END`)
    /// comma-separated; each left out when there is none.
    fn fields(&self) -> impl Iterator<Item = (&'static str, String)> {
        let list = |items: Vec<String>| (!items.is_empty()).then(|| items.join(","));
        let texts = |outages: &[Outage]| -> Vec<String> { outages.iter().map(|o| o.to_string()).collect() };
        [
            ("aiding", self.aiding.map(|a| a.name().to_string())),
            ("filters", list(FilterKind::names(&self.filters))),
            ("gnss_outages_s", list(texts(&self.gnss_outages))),
            ("aid_outages_s", list(texts(&self.aid_outages))),
            ("vehicle", self.car.then(|| "car".to_string())),
        ]
        .into_iter()
        .filter_map(|(k, v)| Some((k, v?)))
    }

    /// The setup of a run of `filters` aided by `aiding` on `cfg` (whose GNSS outages it has).
    pub fn of_run(cfg: &RunConfig, aiding: AidingSet, filters: &[FilterKind]) -> Self {
        Self {
            // The aiding set is the filters': a run without any records none.
            aiding: (!filters.is_empty()).then_some(aiding),
            filters: filters.to_vec(),
            gnss_outages: Outage::all(&cfg.sensors.gps.outages_s),
            aid_outages: Outage::all(&cfg.sensors.aid_outages_s),
            car: !filters.is_empty() && aiding.is_ground(),
        }
    }

    /// The setup a run's metadata record gives. A log from before the `aiding` field gives the
    /// `--aiding` of the command line it recorded, as evaluation and replay read it then.
    pub fn from_record(record: &MetadataRecord) -> Result<Self, MetadataError> {
        let items = |key: &str| {
            record
                .get(key)
                .into_iter()
                .flat_map(|v| v.split(','))
                .filter(|s| !s.is_empty())
        };
        let outages = |key: &'static str| {
            items(key)
                .map(str::parse)
                .collect::<Result<Vec<Outage>, _>>()
                .map_err(|e| MetadataError::Outages(key, e))
        };
        let aiding = match record.get("aiding") {
            Some(a) => Some(a.parse().map_err(MetadataError::Aiding)?),
            None => record
                .get("command_line")
                .and_then(|c| recorded_flag(c, "--aiding"))
                .and_then(|a| a.parse().ok()),
        };
        Ok(Self {
            aiding,
            filters: items("filters")
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(MetadataError::Filters)?,
            gnss_outages: outages("gnss_outages_s")?,
            aid_outages: outages("aid_outages_s")?,
            car: match record.get("vehicle").map(String::as_str) {
                None => false,
                Some("car") => true,
                Some(other) => return Err(MetadataError::Vehicle(other.to_string())),
            },
        })
    }
}

/// The value of `--flag VALUE` in a recorded command line.
fn recorded_flag<'a>(command_line: &'a str, flag: &str) -> Option<&'a str> {
    let mut words = command_line.split_whitespace();
    while let Some(w) = words.next() {
        if w == flag {
            return words.next();
        }
        if let Some(v) = w.strip_prefix(flag).and_then(|r| r.strip_prefix('=')) {
            return Some(v);
        }
    }
    None
}

/// The git revision this binary was built from (set by build.rs; "unknown" outside git).
pub const GIT_REVISION: &str = env!("FSVD_GIT_REVISION");

#[cfg(test)]
mod tests {
    use super::*;

    fn record(fields: &[(&str, &str)]) -> MetadataRecord {
        fields.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
    }

    #[test]
    fn the_run_setup_reads_back_what_was_recorded() {
        let setup = RunSetup {
            aiding: Some(AidingSet::GroundNoOdometer),
            filters: vec![FilterKind::Navbus, FilterKind::Ins],
            gnss_outages: vec![
                Outage {
                    start_s: 20.0,
                    end_s: 40.5,
                },
                Outage {
                    start_s: 0.1,
                    end_s: 1.0 / 3.0,
                },
            ],
            aid_outages: vec![Outage {
                start_s: 50.0,
                end_s: 70.0,
            }],
            car: true,
        };
        let fields: MetadataRecord = setup.fields().map(|(k, v)| (k.to_string(), v)).collect();
        assert_eq!(fields["filters"], "navbus,ins");
        assert_eq!(fields["vehicle"], "car");
        assert_eq!(fields["aid_outages_s"], "50:70");
        assert_eq!(RunSetup::from_record(&fields), Ok(setup));
        assert_eq!(RunSetup::default().fields().count(), 0, "nothing to record");
        assert_eq!(RunSetup::from_record(&MetadataRecord::new()), Ok(RunSetup::default()));
    }

    /// A log from before the field has its aiding set only on the command line it recorded.
    #[test]
    fn an_older_log_gives_the_aiding_set_of_its_command_line() {
        let old = record(&[("command_line", "fsvd record --out x.mcap --aiding full --clock stepped")]);
        assert_eq!(RunSetup::from_record(&old).map(|s| s.aiding), Ok(Some(AidingSet::Full)));
        let both = record(&[("aiding", "thesis"), ("command_line", "fsvd sim --aiding=full")]);
        assert_eq!(
            RunSetup::from_record(&both).map(|s| s.aiding),
            Ok(Some(AidingSet::Thesis))
        );
        let wrong = record(&[("filters", "fsvd,kalman")]);
        assert_eq!(
            RunSetup::from_record(&wrong),
            Err(MetadataError::Filters(FilterError::Unknown("kalman".into())))
        );
    }
}
