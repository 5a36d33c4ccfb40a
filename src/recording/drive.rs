//! What every import of a recorded drive shares (`fsvd import comma2k19`, `fsvd import
//! rosbag2`): one time base whose 0 the source chooses, the receiver's latencies timed against
//! the vehicle's speed, the drive's sensor priors, the log's configuration and metadata, and the
//! report of what was written, assumed, measured and missing.

use super::latency::{latency_against, speed_of_positions, LatencyError, LatencyFit};
use super::{McapLogWriter, RecordError, RunMetadata, RunSetup, GIT_REVISION};
use crate::config::{ConfigError, RunConfig, SensorsConfig};
use crate::messages::topics::AnyMessage;
use crate::messages::CONTRACT_VERSION;
use crate::models::geodesy::Geodetic;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a drive's log could not be written.
#[derive(Debug, Error)]
pub enum WriteDriveError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("the built-in configuration a drive starts from: {0}")]
    Config(#[from] ConfigError),
}

/// Prior σ of a latency the import measured: the fit's own σ, but not below 10 ms — the
/// speed sensor it is timed against is stamped on arrival too, and its lag is not known
/// better. On the comma2k19 drive: 15.6 ms for the position, 10 ms (fit 4.2 ms) for the speed.
pub fn calibrated_prior_sigma(fit: &LatencyFit) -> f64 {
    fit.sigma_s.max(0.01)
}

/// Prior σ of a latency the import could not measure (the filters then start it at 0), s.
pub const UNCALIBRATED_LATENCY_SIGMA_S: f64 = 0.1;

/// The receiver's two latencies, measured on the drive against the vehicle's speed sensor
/// (`recording::latency`): of its positions (the speed their differences imply) and of its
/// reported speed. The reference is not read.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyCalibration {
    pub position: Result<LatencyFit, LatencyError>,
    pub velocity: Result<LatencyFit, LatencyError>,
}

impl LatencyCalibration {
    /// From the speed sensor's samples (t s, m/s), the fixes (t s, north m, east m) and the
    /// receiver's speeds (t s, m/s), each in time order; either latency is not measured when
    /// what it needs is absent.
    pub fn measure(odometer: &[(f64, f64)], fixes: &[(f64, f64, f64)], speeds: &[(f64, f64)]) -> Self {
        if odometer.is_empty() {
            return Self {
                position: Err(LatencyError::NoOdometer),
                velocity: Err(LatencyError::NoOdometer),
            };
        }
        Self {
            position: latency_against(odometer, &speed_of_positions(fixes)),
            velocity: if speeds.is_empty() {
                Err(LatencyError::NoGnssSpeed)
            } else {
                latency_against(odometer, speeds)
            },
        }
    }

    /// One line per latency, for the import's report.
    pub fn lines(&self) -> Vec<String> {
        [("position", &self.position), ("speed and course", &self.velocity)]
            .into_iter()
            .map(|(what, fit)| match fit {
                Ok(f) => format!(
                    "GNSS {what}: {:.0} ms behind the vehicle's speed (σ {:.1} ms, {} samples, residual {:.2} m/s, \
                     scale {:.4}): the filters start from it with σ {:.0} ms",
                    f.latency_s * 1e3,
                    f.sigma_s * 1e3,
                    f.pairs,
                    f.rms_mps,
                    f.scale,
                    calibrated_prior_sigma(f) * 1e3
                ),
                Err(e) => format!(
                    "GNSS {what} latency not timed ({e}): the filters start it at 0 with σ {:.0} ms",
                    UNCALIBRATED_LATENCY_SIGMA_S * 1e3
                ),
            })
            .collect()
    }

    /// As JSON: per latency its fit, or the reason it has none.
    pub fn to_json(&self) -> serde_json::Value {
        let one = |fit: &Result<LatencyFit, LatencyError>| match fit {
            Ok(f) => serde_json::json!({
                "latency_s": f.latency_s,
                "sigma_s": f.sigma_s,
                "prior_sigma_s": calibrated_prior_sigma(f),
                "correlation_factor": f.correlation_factor,
                "pairs": f.pairs,
                "rms_mps": f.rms_mps,
                "scale": f.scale,
            }),
            Err(e) => serde_json::json!({ "error": e.to_string(), "prior_sigma_s": UNCALIBRATED_LATENCY_SIGMA_S }),
        };
        serde_json::json!({ "position": one(&self.position), "velocity": one(&self.velocity) })
    }
}

/// A car's sensors as the filters should take them where a drive says no better, with the
/// receiver's latency priors from `latency`. Measured on the comma2k19 drive, the one real
/// drive these figures come from (half the standard deviation of successive differences, which
/// removes the slow motion): the phone's accelerometer shows 0.64/0.28/0.43 m/s² per sample (the car's vibration, not
/// the sensor's noise), its gyroscope 0.006/0.023/0.003 rad/s, the CAN speed 0.02 m/s. The
/// accelerometer is given 1.0 m/s²: road bumps reach 1.4–2.4 m/s² for half a second (at 0.5
/// the NavBus filter's drift over a 20 s GNSS outage is 5.8 m against 5.4 m). The
/// biases take Table 5.5's σ (docs/design.md, "Ground vehicle"). The u-blox reports no
/// accuracy: 0.5 m horizontally and 1 m vertically are what it shows against the reference once
/// the mean offset is removed (0.28 m RMS) with room for its time correlation, 0.15 m/s its
/// speed (−0.01 ± 0.12 m/s against the reference); its two latencies start from what the import
/// measured against the CAN speed (`LatencyCalibration`) and are estimated on from there. The
/// CAN speed is taken at 0.2 m/s: against the reference it errs by 0.07 m/s RMS, but
/// consecutive samples are not independent (correlation 0.92 at one sample, 0.66 at one
/// second), and at 0.05 m/s the filters took 89 such samples a second for news — the NavBus
/// filter's drift over a 20 s GNSS outage was 11.1 m against 5.4 m at 0.2. The comma2k19
/// drive's rates are stated round (the IMU runs at 104 Hz, the CAN at ≈ 89 Hz, the u-blox at
/// 10 Hz): the filters take each sample at its own time and its own interval, so only a live
/// replay's wait for an input reads them. An import replaces what its drive states better (a
/// ROS 2 bag's covariances, its rates).
pub fn car_sensors(latency: &LatencyCalibration) -> SensorsConfig {
    let mut s = SensorsConfig::default();
    s.imu.rate_hz = 100.0;
    s.imu.accel.noise = 1.0;
    s.imu.accel.initial_bias_sigma = 1.0;
    s.imu.gyro.noise = 0.015;
    s.imu.gyro.initial_bias_sigma = 0.02;
    s.gps.rate_hz = 10.0;
    s.gps.horizontal_sigma_m = 0.5;
    s.gps.vertical_sigma_m = 1.0;
    s.gps.velocity_sigma_mps = 0.15;
    for (fit, (mean, sigma)) in [
        (&latency.position, (&mut s.gps.latency_s, &mut s.gps.latency_sigma_s)),
        (
            &latency.velocity,
            (&mut s.gps.velocity_latency_s, &mut s.gps.velocity_latency_sigma_s),
        ),
    ] {
        (*mean, *sigma) = match fit {
            Ok(f) => (f.latency_s, calibrated_prior_sigma(f)),
            Err(_) => (0.0, UNCALIBRATED_LATENCY_SIGMA_S),
        };
    }
    s.odometer.rate_hz = 100.0;
    s.odometer.noise_mps = 0.2;
    s
}

/// The contract's messages of a drive on its time base, before they are written: each stamped
/// in ns from the drive's time 0; samples before it are left out and counted.
#[derive(Debug, Default)]
pub struct DriveMessages {
    messages: Vec<(u64, &'static str, AnyMessage)>,
    dropped: BTreeMap<&'static str, u64>,
}

impl DriveMessages {
    /// Adds the message `make` builds for its time `at` (ns from time 0), or counts it as
    /// before the start when `at` is `None`.
    pub fn push(&mut self, topic: &'static str, at: Option<u64>, make: impl FnOnce(u64) -> AnyMessage) {
        match at {
            Some(ns) => self.messages.push((ns, topic, make(ns))),
            None => *self.dropped.entry(topic).or_default() += 1,
        }
    }
}

/// Where a drive came from, for its log's configuration and metadata.
pub struct DriveSource<'a> {
    /// The scenario name the log records.
    pub name: &'a str,
    /// The command that made it.
    pub command_line: String,
    /// The local NED frame's origin.
    pub origin: Geodetic,
    pub sensors: SensorsConfig,
}

/// What writing a drive gave.
#[derive(Debug, Clone)]
pub struct WrittenDrive {
    pub out: PathBuf,
    pub counts: BTreeMap<&'static str, u64>,
    pub dropped_before_start: BTreeMap<&'static str, u64>,
    pub duration_s: f64,
}

/// Writes the drive to `out`: its messages in time order, per topic numbered from 0 and
/// published when valid, under a configuration whose window is the whole drive and a metadata
/// record that says it is a car's (so that a drive without odometer samples replays as one).
pub fn write_drive(out: &Path, source: DriveSource<'_>, drive: DriveMessages) -> Result<WrittenDrive, WriteDriveError> {
    let DriveMessages { mut messages, dropped } = drive;
    messages.sort_by_key(|m| m.0);
    let end_ns = messages.last().map(|m| m.0).unwrap_or(0);
    let mut cfg = RunConfig::builtin("reference-flight-v1")?;
    cfg.scenario.name = source.name.to_string();
    cfg.scenario.origin.lat_deg = source.origin.lat_rad.to_degrees();
    cfg.scenario.origin.lon_deg = source.origin.lon_rad.to_degrees();
    cfg.scenario.origin.height_m = source.origin.height_m;
    cfg.scenario.duration_s = (end_ns as f64 * 1e-9).max(0.01);
    cfg.scenario.evaluation_window_s = [0.0, cfg.scenario.duration_s];
    cfg.sensors = source.sensors;
    let metadata = RunMetadata {
        seed: 0,
        scenario: cfg.scenario.name.clone(),
        config_toml: cfg.to_toml(),
        clock_mode: "recorded".to_string(),
        git_revision: GIT_REVISION.to_string(),
        contract_version: CONTRACT_VERSION,
        command_line: source.command_line,
        feedback: None,
        // A recorded drive: no filter has run on it yet.
        setup: RunSetup {
            car: true,
            ..RunSetup::default()
        },
    };
    let mut writer = McapLogWriter::create(out, &metadata)?;
    let mut seq: BTreeMap<&'static str, u64> = BTreeMap::new();
    for (ns, topic, mut msg) in messages {
        let s = seq.entry(topic).or_default();
        msg.set_publication(ns, *s);
        *s += 1;
        writer.write(topic, &msg, ns)?;
    }
    Ok(WrittenDrive {
        out: writer.finish()?,
        counts: seq,
        dropped_before_start: dropped,
        duration_s: end_ns as f64 * 1e-9,
    })
}

/// Messages of one source topic an import could not use, and why the first of them.
#[derive(Debug, Clone, PartialEq)]
pub struct Unused {
    pub count: u64,
    pub reason: String,
}

/// What an import wrote, assumed, measured and found missing.
#[derive(Debug, Clone)]
pub struct ImportReport {
    pub written: WrittenDrive,
    /// What time 0 is (the first reference fix, …).
    pub time_zero: String,
    pub origin: Geodetic,
    /// Which source topic (or file) each of the log's inputs came from.
    pub sources: BTreeMap<String, String>,
    pub assumptions: Vec<String>,
    /// What the drive lacks that the filters or the scoring would use, one line each.
    pub missing: Vec<String>,
    /// Per source topic: messages left out (damaged, of no use) and why.
    pub unused: BTreeMap<String, Unused>,
    /// The receiver's latencies the filters start from.
    pub latency: LatencyCalibration,
}

impl ImportReport {
    pub fn to_json(&self) -> serde_json::Value {
        let w = &self.written;
        serde_json::json!({
            "out": w.out.display().to_string(),
            "messages": w.counts,
            "dropped_before_start": w.dropped_before_start,
            "time_zero": self.time_zero,
            "origin": {
                "lat_deg": self.origin.lat_rad.to_degrees(),
                "lon_deg": self.origin.lon_rad.to_degrees(),
                "height_m": self.origin.height_m,
            },
            "duration_s": w.duration_s,
            "sources": self.sources,
            "assumptions": self.assumptions,
            "missing": self.missing,
            "unused": self.unused.iter().map(|(topic, u)| {
                (topic.clone(), serde_json::json!({ "count": u.count, "reason": u.reason }))
            }).collect::<serde_json::Map<_, _>>(),
            "gnss_latency": self.latency.to_json(),
        })
    }

    /// The report for a person, after its first line (`summary`).
    pub fn lines(&self) -> Vec<String> {
        let w = &self.written;
        let mut lines = Vec::new();
        for (topic, n) in &w.counts {
            let dropped = w.dropped_before_start.get(topic).copied().unwrap_or(0);
            let from = self
                .sources
                .get(*topic)
                .map(|s| format!(" from {s}"))
                .unwrap_or_default();
            lines.push(format!("{topic:<20} {n:>6}{from}  ({dropped} before time 0 left out)"));
        }
        lines.extend(self.assumptions.iter().map(|a| format!("assumed: {a}")));
        lines.extend(self.latency.lines().into_iter().map(|l| format!("measured: {l}")));
        lines.extend(self.missing.iter().map(|m| format!("missing: {m}")));
        lines.extend(
            self.unused
                .iter()
                .map(|(topic, u)| format!("left out: {} message(s) of {topic}: {}", u.count, u.reason)),
        );
        lines
    }

    /// One line: what was written, how long, from when, where.
    pub fn summary(&self) -> String {
        format!(
            "{}: {:.1} s from {} (origin {:.6}°, {:.6}°, {:.1} m)",
            self.written.out.display(),
            self.written.duration_s,
            self.time_zero,
            self.origin.lat_rad.to_degrees(),
            self.origin.lon_rad.to_degrees(),
            self.origin.height_m
        )
    }
}
