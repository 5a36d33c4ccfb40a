//! Run configuration: TOML files with a default for every field, unknown keys rejected, and
//! values validated with an error that names the file, the key and the reason.
//!
//! A run is described by a scenario file; it may name the vehicle, sensor and controller
//! files it uses (relative to itself), and whatever it does not name takes the built-in
//! defaults, which are the files under `config/` compiled into the binary (a test keeps the
//! two equal).

mod controller;
mod scenario;
mod sensors;
mod vehicle;

pub use controller::*;
pub use scenario::*;
pub use sensors::*;
pub use vehicle::*;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A configuration problem, always one line: where, which key, why.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum ConfigError {
    #[error("{file}: cannot read: {reason}")]
    Unreadable { file: String, reason: String },
    #[error("{file}:{line}:{column}: {reason}")]
    Syntax {
        file: String,
        line: usize,
        column: usize,
        reason: String,
    },
    #[error("{file}: `{key}`: {reason}")]
    Invalid { file: String, key: String, reason: String },
    #[error("unknown scenario `{0}`: give a built-in name ({names}) or a path to a .toml file", names = BUILTIN_SCENARIOS.join(", "))]
    UnknownScenario(String),
}

/// A number as a message shows it: in exponent form where plain digits would run long (Rust
/// writes 1e300 as 301 digits).
pub fn number(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-4..1e6).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// Collects the first invalid value of a section, with its dotted key.
pub struct Validator<'a> {
    file: &'a str,
    prefix: String,
}

impl<'a> Validator<'a> {
    pub fn new(file: &'a str) -> Self {
        Self {
            file,
            prefix: String::new(),
        }
    }

    /// A validator for a nested table `name`.
    pub fn section(&self, name: &str) -> Validator<'a> {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        };
        Validator {
            file: self.file,
            prefix,
        }
    }

    pub fn fail(&self, key: &str, reason: impl Into<String>) -> ConfigError {
        let key = if self.prefix.is_empty() {
            key.to_string()
        } else {
            format!("{}.{key}", self.prefix)
        };
        ConfigError::Invalid {
            file: self.file.to_string(),
            key,
            reason: reason.into(),
        }
    }

    pub fn finite(&self, key: &str, value: f64) -> Result<f64, ConfigError> {
        if value.is_finite() {
            Ok(value)
        } else {
            Err(self.fail(key, format!("must be a finite number (got {})", number(value))))
        }
    }

    pub fn positive(&self, key: &str, value: f64) -> Result<f64, ConfigError> {
        self.finite(key, value)?;
        if value > 0.0 {
            Ok(value)
        } else {
            Err(self.fail(key, format!("must be > 0 (got {})", number(value))))
        }
    }

    pub fn non_negative(&self, key: &str, value: f64) -> Result<f64, ConfigError> {
        self.finite(key, value)?;
        if value >= 0.0 {
            Ok(value)
        } else {
            Err(self.fail(key, format!("must be ≥ 0 (got {})", number(value))))
        }
    }

    pub fn in_range(&self, key: &str, value: f64, lo: f64, hi: f64) -> Result<f64, ConfigError> {
        self.finite(key, value)?;
        if (lo..=hi).contains(&value) {
            Ok(value)
        } else {
            Err(self.fail(
                key,
                format!("must lie in [{}, {}] (got {})", number(lo), number(hi), number(value)),
            ))
        }
    }

    /// A value above `lo` and at most `hi`: a quantity that must be positive (or above a
    /// floor) and has a largest plausible size.
    pub fn above_up_to(&self, key: &str, value: f64, lo: f64, hi: f64) -> Result<f64, ConfigError> {
        self.finite(key, value)?;
        if value > lo && value <= hi {
            Ok(value)
        } else {
            Err(self.fail(
                key,
                format!("must lie in ({}, {}] (got {})", number(lo), number(hi), number(value)),
            ))
        }
    }

    /// An IMU's rate: any, from 1 Hz to a kilohertz. The filters take every sample at its own
    /// time and integrate the samples' own intervals (`filters::strapdown`), so a log at any
    /// rate replays; the emulator samples the truth at its 2 ms steps, exactly where a sample
    /// falls on one (rates that divide 500 Hz) and linearly between two steps otherwise.
    pub fn imu_rate(&self, key: &str, rate_hz: f64) -> Result<f64, ConfigError> {
        self.rate_within(
            key,
            rate_hz,
            1000.0,
            ": any rate the filters take, the emulator exact at the divisors of the truth's 500 Hz \
             (500, 250, 166.67, 125, 100, …) and interpolating between its steps otherwise",
        )
    }

    /// A GNSS receiver's rate: any from 1 to 20 Hz, as receivers have. The scheduler fuses a
    /// fix at its own time; the emulator stamps each at the first truth step (2 ms) at or after
    /// its nominal time, so its time of validity is the truth's own.
    pub fn gnss_rate(&self, key: &str, rate_hz: f64) -> Result<f64, ConfigError> {
        self.rate_within(key, rate_hz, 20.0, ", a GNSS receiver's rates")
    }

    /// The barometer's, magnetometer's, odometer's or motor-speed sensor's rate: any from 1 to
    /// 500 Hz. The scheduler fuses each sample at its own time, so nothing needs it on the 10 ms
    /// grid; the emulator samples the truth at its 2 ms steps (the first at or after each
    /// multiple of the period), which is why 500 Hz is the most it can give.
    pub fn sensor_rate(&self, key: &str, rate_hz: f64) -> Result<f64, ConfigError> {
        self.rate_within(
            key,
            rate_hz,
            500.0,
            ": each sample is fused at its own time, and the emulator samples the truth at its 2 ms steps",
        )
    }

    /// A rate in [1 Hz, `max_hz`], or the refusal with `why` after the range.
    fn rate_within(&self, key: &str, rate_hz: f64, max_hz: f64, why: &str) -> Result<f64, ConfigError> {
        self.finite(key, rate_hz)?;
        if (1.0..=max_hz).contains(&rate_hz) {
            return Ok(rate_hz);
        }
        Err(self.fail(
            key,
            format!("must lie in [1, {}] Hz{why} (got {})", number(max_hz), number(rate_hz)),
        ))
    }
}

/// Sections implement this to check their values after parsing.
pub trait Validate {
    fn validate(&self, v: &Validator) -> Result<(), ConfigError>;
}

/// Parses and validates one TOML section file. `label` names it in errors.
pub fn parse_toml<T: DeserializeOwned + Serialize + Validate>(label: &str, text: &str) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|e| syntax_error(label, text, &e))?;
    arrays_kept_whole(label, text, &value)?;
    value.validate(&Validator::new(label))?;
    Ok(value)
}

/// Longest piece of a file's own text a message quotes: a 10 MB key is not echoed whole.
pub const QUOTE_CHARS: usize = 80;

/// `text` cut to `max_chars` characters, an ellipsis marking the cut.
pub fn clip(text: &str, max_chars: usize) -> String {
    match text.char_indices().nth(max_chars) {
        Some((end, _)) => format!("{}…", &text[..end]),
        None => text.to_string(),
    }
}

/// `message` with every part quoted in backticks or double quotes (the offending input, as
/// TOML and this project quote it) cut to `max_chars`.
pub fn clip_quoted(message: &str, max_chars: usize) -> String {
    let mut out = String::with_capacity(message.len().min(4 * max_chars));
    let mut rest = message;
    while let Some(open) = rest.find(['`', '"']) {
        let quote = &rest[open..open + 1];
        let Some(len) = rest[open + 1..].find(quote) else { break };
        out.push_str(&rest[..=open]);
        out.push_str(&clip(&rest[open + 1..open + 1 + len], max_chars));
        out.push_str(quote);
        rest = &rest[open + 1 + len + 1..];
    }
    out.push_str(rest);
    out
}

/// A parse error as one line: where, the key whose value it is about (TOML names only the
/// line), what.
fn syntax_error(label: &str, text: &str, e: &toml::de::Error) -> ConfigError {
    let span = e.span();
    let (line, column) = span
        .as_ref()
        .map(|span| {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
            (line, column)
        })
        .unwrap_or((1, 1));
    let mut reason = clip_quoted(&e.message().replace('\n', " "), QUOTE_CHARS);
    if let Some(key) = span.and_then(|span| key_at(text, span.start)) {
        reason = format!("`{}`: {reason}", clip(&key, QUOTE_CHARS));
    }
    ConfigError::Syntax {
        file: label.to_string(),
        line,
        column,
        reason,
    }
}

/// The dotted key whose value covers byte `pos` of `text`.
fn key_at(text: &str, pos: usize) -> Option<String> {
    fn walk(table: &toml::de::DeTable, pos: usize, path: &mut Vec<String>) -> bool {
        for (key, value) in table.iter() {
            path.push(key.get_ref().to_string());
            let found = match value.get_ref() {
                // A table's own span may be its header alone: look inside every one.
                toml::de::DeValue::Table(inner) => walk(inner, pos, path),
                _ => value.span().contains(&pos),
            };
            if found {
                return true;
            }
            path.pop();
        }
        false
    }
    let document = toml::de::DeTable::parse(text).ok()?;
    let mut path = Vec::new();
    walk(document.get_ref(), pos, &mut path).then(|| path.join("."))
}

/// Refuses an array the parsed value holds fewer (or more) elements of than the file gave:
/// serde fills a fixed-size array such as `evaluation_window_s` from the first elements and
/// drops the rest without a word.
fn arrays_kept_whole(label: &str, text: &str, value: &impl Serialize) -> Result<(), ConfigError> {
    let (Ok(given), Ok(toml::Value::Table(kept))) = (toml::from_str::<toml::Table>(text), toml::Value::try_from(value))
    else {
        return Ok(());
    };
    fn tables(label: &str, prefix: &str, given: &toml::Table, kept: &toml::Table) -> Result<(), ConfigError> {
        for (k, g) in given {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            if let Some(kv) = kept.get(k) {
                values(label, &key, g, kv)?;
            }
        }
        Ok(())
    }
    fn values(label: &str, key: &str, given: &toml::Value, kept: &toml::Value) -> Result<(), ConfigError> {
        match (given, kept) {
            (toml::Value::Table(g), toml::Value::Table(k)) => tables(label, key, g, k),
            (toml::Value::Array(g), toml::Value::Array(k)) if g.len() != k.len() => Err(ConfigError::Invalid {
                file: label.to_string(),
                key: clip(key, QUOTE_CHARS),
                reason: format!("has {} elements where it takes {}", g.len(), k.len()),
            }),
            (toml::Value::Array(g), toml::Value::Array(k)) => {
                g.iter().zip(k).try_for_each(|(g, k)| values(label, key, g, k))
            }
            _ => Ok(()),
        }
    }
    tables(label, "", &given, &kept)
}

pub fn read_file(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|e| ConfigError::Unreadable {
        file: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// Everything one run needs, after validation. Read whole from a log's metadata record, where
/// a section left out takes its built-in defaults: a log written outside fsvd (LOGS.md) gives
/// the scenario's origin and its sensors, not the quadrotor's vehicle and controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    #[serde(default)]
    pub scenario: ScenarioConfig,
    #[serde(default)]
    pub vehicle: VehicleConfig,
    #[serde(default)]
    pub sensors: SensorsConfig,
    #[serde(default)]
    pub controller: ControllerConfig,
}

impl Validate for RunConfig {
    fn validate(&self, v: &Validator) -> Result<(), ConfigError> {
        self.scenario.validate(&v.section("scenario"))?;
        self.vehicle.validate(&v.section("vehicle"))?;
        self.sensors.validate(&v.section("sensors"))?;
        self.controller.validate(&v.section("controller"))
    }
}

/// Built-in scenarios, compiled from `config/`.
pub const BUILTIN_SCENARIOS: &[&str] = &[
    "reference-flight-v1",
    "takeoff-landing-v1",
    "ground-drive-v1",
    "rover-drive-v1",
];

const BUILTIN_FILES: &[(&str, &str)] = &[
    (
        "config/scenarios/reference-flight-v1.toml",
        include_str!("../../config/scenarios/reference-flight-v1.toml"),
    ),
    (
        "config/scenarios/takeoff-landing-v1.toml",
        include_str!("../../config/scenarios/takeoff-landing-v1.toml"),
    ),
    (
        "config/scenarios/ground-drive-v1.toml",
        include_str!("../../config/scenarios/ground-drive-v1.toml"),
    ),
    (
        "config/ground-drive-sensors.toml",
        include_str!("../../config/ground-drive-sensors.toml"),
    ),
    (
        "config/scenarios/rover-drive-v1.toml",
        include_str!("../../config/scenarios/rover-drive-v1.toml"),
    ),
    (
        "config/rover-drive-sensors.toml",
        include_str!("../../config/rover-drive-sensors.toml"),
    ),
    (
        "config/vehicles/quadrotor.toml",
        include_str!("../../config/vehicles/quadrotor.toml"),
    ),
    ("config/sensors.toml", include_str!("../../config/sensors.toml")),
    ("config/controller.toml", include_str!("../../config/controller.toml")),
];

impl RunConfig {
    /// A scenario given by built-in name or by path to a scenario file.
    pub fn resolve(name_or_path: &str) -> Result<Self, ConfigError> {
        if BUILTIN_SCENARIOS.contains(&name_or_path) {
            return Self::builtin(name_or_path);
        }
        let path = Path::new(name_or_path);
        if path.extension().is_some_and(|e| e == "toml") || path.exists() {
            return Self::load(path);
        }
        Err(ConfigError::UnknownScenario(name_or_path.to_string()))
    }

    /// The built-in scenario `name`, from the copies of `config/` compiled into the binary.
    pub fn builtin(name: &str) -> Result<Self, ConfigError> {
        let file = format!("config/scenarios/{name}.toml");
        let text = builtin_text(&file).ok_or_else(|| ConfigError::UnknownScenario(name.to_string()))?;
        let scenario: ScenarioConfig = parse_toml(&file, text)?;
        let base = Path::new("config/scenarios");
        let load = |rel: &Option<PathBuf>| -> Option<(String, &'static str)> {
            let rel = rel.as_ref()?;
            let label = normalise(&base.join(rel));
            builtin_text(&label).map(|t| (label, t))
        };
        let vehicle = match load(&scenario.vehicle_file) {
            Some((label, text)) => parse_toml(&label, text)?,
            None => VehicleConfig::default(),
        };
        let sensors = match load(&scenario.sensors_file) {
            Some((label, text)) => parse_toml(&label, text)?,
            None => SensorsConfig::default(),
        };
        let controller = match load(&scenario.controller_file) {
            Some((label, text)) => parse_toml(&label, text)?,
            None => ControllerConfig::default(),
        };
        Ok(Self {
            scenario,
            vehicle,
            sensors,
            controller,
        })
    }

    /// A scenario file on disk; the files it names are read relative to it. A file whose
    /// top level has a `[scenario]` table is a whole run's configuration as a log records it
    /// (`to_toml`), so a replay runs with exactly the configuration that was recorded.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let label = path.display().to_string();
        let text = read_file(path)?;
        if toml::from_str::<toml::Table>(&text).is_ok_and(|t| t.get("scenario").is_some_and(|s| s.is_table())) {
            return Self::from_recorded(&label, &text);
        }
        let scenario: ScenarioConfig = parse_toml(&label, &text)?;
        let base = path.parent().unwrap_or(Path::new("."));
        fn section<T: DeserializeOwned + Serialize + Validate + Default>(
            base: &Path,
            rel: &Option<PathBuf>,
        ) -> Result<T, ConfigError> {
            match rel {
                Some(rel) => {
                    let path = base.join(rel);
                    parse_toml(&path.display().to_string(), &read_file(&path)?)
                }
                None => Ok(T::default()),
            }
        }
        Ok(Self {
            vehicle: section(base, &scenario.vehicle_file)?,
            sensors: section(base, &scenario.sensors_file)?,
            controller: section(base, &scenario.controller_file)?,
            scenario,
        })
    }

    /// A whole run's configuration as `to_toml` wrote it, every section validated.
    pub fn from_recorded(label: &str, text: &str) -> Result<Self, ConfigError> {
        Self::from_recorded_over(label, text, &Self::default())
    }

    /// A recorded configuration whose every key left out takes `base`'s value (a car's
    /// defaults for a car's log, LOGS.md): checked key by key as a scenario file is, then
    /// laid over `base` and validated whole.
    pub fn from_recorded_over(label: &str, text: &str, base: &Self) -> Result<Self, ConfigError> {
        let cfg: Self = parse_toml(label, text)?;
        if base == &Self::default() {
            return Ok(cfg);
        }
        let invalid = |reason: String| ConfigError::Invalid {
            file: label.to_string(),
            key: "(whole configuration)".to_string(),
            reason,
        };
        let given: toml::Table = toml::from_str(text).map_err(|e| syntax_error(label, text, &e))?;
        let mut merged = match toml::Value::try_from(base) {
            Ok(toml::Value::Table(t)) => t,
            Ok(_) | Err(_) => return Err(invalid("the defaults do not serialise as a table".to_string())),
        };
        lay_over(&mut merged, given);
        let cfg: Self = toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| invalid(e.message().to_string()))?;
        cfg.validate(&Validator::new(label))?;
        Ok(cfg)
    }

    /// Which of `sections` (dotted table paths such as `sensors.gps`) a recorded
    /// configuration leaves out: all of them for an empty text or one that does not parse.
    pub fn sections_left_out<'a>(text: &str, sections: &[&'a str]) -> Vec<&'a str> {
        let given = toml::from_str::<toml::Table>(text).unwrap_or_default();
        let has = |path: &str| {
            let mut table = &given;
            path.split('.').all(|key| match table.get(key) {
                Some(toml::Value::Table(t)) => {
                    table = t;
                    true
                }
                _ => false,
            })
        };
        sections.iter().copied().filter(|s| !has(s)).collect()
    }

    /// The whole configuration as TOML, for the MCAP metadata record.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# configuration not serialisable: {e}"))
    }
}

/// `over`'s keys laid onto `base`, tables key by key, anything else replaced whole.
fn lay_over(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => lay_over(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

fn builtin_text(label: &str) -> Option<&'static str> {
    BUILTIN_FILES
        .iter()
        .find(|(name, _)| *name == label)
        .map(|(_, text)| *text)
}

/// `config/scenarios/../sensors.toml` → `config/sensors.toml`, for built-in look-up.
fn normalise(path: &Path) -> String {
    let mut parts: Vec<&str> = Vec::new();
    for part in path.iter().filter_map(|p| p.to_str()) {
        match part {
            "." => {}
            ".." => {
                parts.pop();
            }
            other => parts.push(other),
        }
    }
    parts.join("/")
}
