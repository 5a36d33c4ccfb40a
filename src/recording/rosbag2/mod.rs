//! Import of a ROS 2 bag in MCAP (CDR messages of the standard types) into the project's
//! topics (LOGS.md, "Importing a ROS 2 bag"): each input is a topic of the bag, mapped by key
//! (`--map imu=/imu/data,…`, a TOML file, or by message type where only one key takes the type
//! and the bag has one topic of it), on one time base whose 0 is the first reference message
//! (the first message of any mapped topic without a reference), in the local NED frame at the
//! datum (`--datum`, else the first fix). Header stamps are the time of validity; ENU world and
//! FLU body vectors become NED and FRD; a sensor frame given a static rotation in the map file
//! is rotated into the body first. As the comma2k19 import, the receiver's latencies are timed
//! against the wheel speed where one is mapped.

pub mod frames;
pub mod msgs;

use super::drive::{
    car_sensors, write_drive, DriveMessages, DriveSource, ImportReport, LatencyCalibration, Unused, WriteDriveError,
};
use super::{ForeignMessage, McapLog, ReadError};
use crate::config::{ConfigError, SensorsConfig, Validator};
use crate::messages::topics::{self, AnyMessage};
use crate::messages::*;
use crate::models::geodesy::{Geodetic, LocalFrame};
use crate::models::rotation::to_wxyz;
use frames::{enu_to_ned, flu_to_frd, orientation_ned_frd};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum Rosbag2Error {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{bag}: nothing readable in it (not an MCAP file, or empty){detail}")]
    Unreadable { bag: PathBuf, detail: String },
    #[error("--map `{0}`: {1}")]
    Map(String, String),
    #[error("{file}: {reason}")]
    MapFile { file: PathBuf, reason: String },
    #[error("{bag}: topic `{topic}` (mapped as `{key}`) is not in the bag, or has no message")]
    NoSuchTopic {
        bag: PathBuf,
        key: &'static str,
        topic: String,
    },
    #[error("{bag}: topic `{topic}` (mapped as `{key}`) carries `{found}`, not {expected}")]
    WrongType {
        bag: PathBuf,
        key: &'static str,
        topic: String,
        found: String,
        expected: String,
    },
    #[error("{bag}: no `{key}` topic: {why}")]
    Required {
        bag: PathBuf,
        key: &'static str,
        why: String,
    },
    #[error("{bag}: no usable message on `{topic}` (`{key}`): {count} left out, the first because {reason}")]
    NothingUsable {
        bag: PathBuf,
        key: &'static str,
        topic: String,
        count: u64,
        reason: String,
    },
    #[error("{bag}: `{topic}` (`{key}`) comes at {rate_hz} Hz (its median sample period), which a sensors file cannot state: {reason}")]
    Rate {
        bag: PathBuf,
        key: &'static str,
        topic: String,
        rate_hz: f64,
        reason: String,
    },
    #[error("--datum `{0}`: {1}")]
    Datum(String, String),
    #[error(transparent)]
    Write(#[from] WriteDriveError),
}

/// What a topic of the bag is to the import.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Key {
    Imu,
    Fix,
    GnssVelocity,
    WheelSpeed,
    Mag,
    Pressure,
    Reference,
}

const IMU: &str = "sensor_msgs/msg/Imu";
const NAV_SAT_FIX: &str = "sensor_msgs/msg/NavSatFix";
const MAGNETIC_FIELD: &str = "sensor_msgs/msg/MagneticField";
const FLUID_PRESSURE: &str = "sensor_msgs/msg/FluidPressure";
const TWIST_STAMPED: &str = "geometry_msgs/msg/TwistStamped";
const TWIST_WITH_COVARIANCE_STAMPED: &str = "geometry_msgs/msg/TwistWithCovarianceStamped";
const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
const ODOMETRY: &str = "nav_msgs/msg/Odometry";

impl Key {
    pub const ALL: [Key; 7] = [
        Key::Imu,
        Key::Fix,
        Key::GnssVelocity,
        Key::WheelSpeed,
        Key::Mag,
        Key::Pressure,
        Key::Reference,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Key::Imu => "imu",
            Key::Fix => "fix",
            Key::GnssVelocity => "gnss_velocity",
            Key::WheelSpeed => "wheel_speed",
            Key::Mag => "mag",
            Key::Pressure => "pressure",
            Key::Reference => "reference",
        }
    }

    fn parse(name: &str) -> Option<Key> {
        Key::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The message types the key takes.
    pub fn types(self) -> &'static [&'static str] {
        match self {
            Key::Imu => &[IMU],
            Key::Fix => &[NAV_SAT_FIX],
            Key::GnssVelocity => &[TWIST_WITH_COVARIANCE_STAMPED, TWIST_STAMPED],
            Key::WheelSpeed => &[ODOMETRY, TWIST_STAMPED],
            Key::Mag => &[MAGNETIC_FIELD],
            Key::Pressure => &[FLUID_PRESSURE],
            Key::Reference => &[ODOMETRY, POSE_STAMPED],
        }
    }

    /// The contract topic the key's messages become.
    fn topic(self) -> &'static str {
        match self {
            Key::Imu => topics::IMU,
            Key::Fix | Key::GnssVelocity => topics::GPS,
            Key::WheelSpeed => topics::ODOMETER,
            Key::Mag => topics::MAG,
            Key::Pressure => topics::BARO,
            Key::Reference => topics::REFERENCE_STATE,
        }
    }
}

/// A schema name as ROS 2 writes it (`pkg/msg/Type`); ROS 1 style `pkg/Type` is taken too.
fn ros2_type(schema: &str) -> String {
    match schema.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => schema.to_string(),
    }
}

/// Which topic each key reads, and the static rotations of sensor frames into the body.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TopicMap {
    pub topics: BTreeMap<Key, String>,
    /// `frame_id` → the rotation taking that frame's vectors into the vehicle's FLU body.
    pub frames: BTreeMap<String, UnitQuaternion<f64>>,
}

/// The map file: the same keys as `--map`, and `[frames]` of `frame_id = [w, x, y, z]`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    imu: Option<String>,
    fix: Option<String>,
    gnss_velocity: Option<String>,
    wheel_speed: Option<String>,
    mag: Option<String>,
    pressure: Option<String>,
    reference: Option<String>,
    #[serde(default)]
    frames: BTreeMap<String, [f64; 4]>,
}

impl TopicMap {
    /// `key=topic,key=topic,…` on top of `self` (a later key wins).
    pub fn with_pairs(mut self, text: &str) -> Result<Self, Rosbag2Error> {
        for pair in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let fail = |why: String| Rosbag2Error::Map(pair.to_string(), why);
            let (key, topic) = pair
                .split_once('=')
                .ok_or_else(|| fail("not `key=topic`".to_string()))?;
            let key =
                Key::parse(key.trim()).ok_or_else(|| fail(format!("unknown key `{}`; {}", key.trim(), keys())))?;
            let topic = topic.trim();
            if topic.is_empty() {
                return Err(fail("no topic".to_string()));
            }
            self.topics.insert(key, topic.to_string());
        }
        Ok(self)
    }

    /// The map file at `path`.
    pub fn from_file(path: &Path) -> Result<Self, Rosbag2Error> {
        let fail = |reason: String| Rosbag2Error::MapFile {
            file: path.to_path_buf(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| fail(format!("cannot read: {e}")))?;
        let file: MapFile = toml::from_str(&text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            let at = line.map(|l| format!("line {l}: ")).unwrap_or_default();
            fail(format!("{at}{}", e.message().replace('\n', " ")))
        })?;
        let mut map = TopicMap::default();
        for (key, topic) in [
            (Key::Imu, file.imu),
            (Key::Fix, file.fix),
            (Key::GnssVelocity, file.gnss_velocity),
            (Key::WheelSpeed, file.wheel_speed),
            (Key::Mag, file.mag),
            (Key::Pressure, file.pressure),
            (Key::Reference, file.reference),
        ] {
            if let Some(t) = topic {
                map.topics.insert(key, t);
            }
        }
        for (frame, [w, x, y, z]) in file.frames {
            let q = Quaternion::new(w, x, y, z);
            if !q.norm().is_finite() || (q.norm() - 1.0).abs() > 1e-3 {
                return Err(fail(format!(
                    "frames.{frame}: [{w}, {x}, {y}, {z}] is not a unit quaternion [w, x, y, z]"
                )));
            }
            map.frames.insert(frame, UnitQuaternion::from_quaternion(q));
        }
        Ok(map)
    }
}

fn keys() -> String {
    let names: Vec<&str> = Key::ALL.iter().map(|k| k.name()).collect();
    format!("the keys are {}", names.join(", "))
}

/// `LAT,LON,H` in degrees and metres above the ellipsoid.
pub fn parse_datum(text: &str) -> Result<Geodetic, Rosbag2Error> {
    let fail = |why: &str| Rosbag2Error::Datum(text.to_string(), why.to_string());
    let v = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| fail("not three numbers LAT,LON,H"))?;
    let [lat, lon, h] = v.as_slice() else {
        return Err(fail("not three numbers LAT,LON,H"));
    };
    if !(lat.abs() <= 90.0 && lon.abs() <= 180.0 && h.abs() < 1e5) {
        return Err(fail(
            "latitude within ±90°, longitude within ±180°, height within ±100 km",
        ));
    }
    Ok(Geodetic::from_degrees(*lat, *lon, *h))
}

/// How the import is asked to run.
#[derive(Debug, Clone, Default)]
pub struct Rosbag2Options {
    pub map: TopicMap,
    pub datum: Option<Geodetic>,
}

/// One decoded sample of a source topic: its time of validity, ns on the bag's clock.
#[derive(Debug, Clone)]
struct Stamped<T> {
    ns: i64,
    value: T,
}

/// What the import takes from each type, in the contract's frames (body FLU already rotated
/// by a mapped static frame).
#[derive(Debug, Clone)]
struct ImuSample {
    accel_flu: [f64; 3],
    gyro_flu: [f64; 3],
    accel_var: Option<f64>,
    gyro_var: Option<f64>,
}

#[derive(Debug, Clone)]
struct FixSample {
    lat_deg: f64,
    lon_deg: f64,
    height_m: f64,
    has_fix: bool,
    /// σ horizontal and vertical, m, where the covariance is known.
    sigma: Option<(f64, f64)>,
}

#[derive(Debug, Clone)]
struct VelocitySample {
    v_n: Vector3<f64>,
    /// σ per horizontal axis, m/s, where given.
    sigma: Option<f64>,
}

#[derive(Debug, Clone)]
struct SpeedSample {
    speed_mps: f64,
    var: Option<f64>,
}

#[derive(Debug, Clone)]
struct ReferenceSample {
    p_n: Vector3<f64>,
    v_n: Vector3<f64>,
    q_nb: UnitQuaternion<f64>,
    std_p_n: [f64; 3],
}

/// Every source topic's messages decoded, and what was left out per topic.
struct Decoder<'a> {
    frames: &'a BTreeMap<String, UnitQuaternion<f64>>,
    unused: BTreeMap<String, Unused>,
    /// Messages without a header stamp, stamped by their log time instead, per topic.
    log_stamped: BTreeMap<String, u64>,
    /// Frame ids seen without a static rotation in the map (taken as the body), per key.
    body_frames: BTreeMap<&'static str, std::collections::BTreeSet<String>>,
}

/// A variance from a ROS covariance diagonal element: ROS writes 0 for unknown and −1 for
/// "no such estimate".
fn known_var(v: f64) -> Option<f64> {
    (v.is_finite() && v > 0.0).then_some(v)
}

impl Decoder<'_> {
    fn leave_out(&mut self, topic: &str, reason: String) {
        self.unused
            .entry(topic.to_string())
            .or_insert(Unused { count: 0, reason })
            .count += 1;
    }

    /// The messages of `topic`, decoded as `T` and converted by `convert` (`Err` says why a
    /// decoded message is of no use), in time order.
    fn stream<T: serde::de::DeserializeOwned, U>(
        &mut self,
        messages: &[&ForeignMessage],
        topic: &str,
        mut convert: impl FnMut(&mut Self, &T) -> Result<(msgs::Header, U), String>,
    ) -> Vec<Stamped<U>> {
        let mut out = Vec::new();
        for m in messages {
            if m.encoding != "cdr" {
                self.leave_out(topic, format!("its message encoding is `{}`, not `cdr`", m.encoding));
                continue;
            }
            let decoded = match msgs::decode::<T>(&m.data) {
                Ok(d) => d,
                Err(e) => {
                    self.leave_out(topic, format!("it cannot be decoded as {}: {e}", ros2_type(&m.schema)));
                    continue;
                }
            };
            let (header, value) = match convert(self, &decoded) {
                Ok(v) => v,
                Err(why) => {
                    self.leave_out(topic, why);
                    continue;
                }
            };
            let ns = match header.stamp.ns() {
                Some(ns) => ns,
                None => {
                    *self.log_stamped.entry(topic.to_string()).or_default() += 1;
                    i64::try_from(m.log_time_ns).unwrap_or(i64::MAX)
                }
            };
            out.push(Stamped { ns, value });
        }
        out.sort_by_key(|s| s.ns);
        out
    }

    /// The rotation of `frame_id` into the body, identity for a frame the map does not give.
    fn body_rotation(&mut self, key: Key, frame_id: &str) -> UnitQuaternion<f64> {
        match self.frames.get(frame_id) {
            Some(q) => *q,
            None => {
                self.body_frames
                    .entry(key.name())
                    .or_default()
                    .insert(frame_id.to_string());
                UnitQuaternion::identity()
            }
        }
    }
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// A stream's rate from its median sample period, to three significant figures (a recorder's
/// clock puts 100.02 Hz on a 100 Hz IMU); `None` for fewer than two samples.
fn measured_rate<T>(samples: &[Stamped<T>]) -> Option<f64> {
    let mut periods: Vec<i64> = samples
        .windows(2)
        .map(|w| w[1].ns - w[0].ns)
        .filter(|d| *d > 0)
        .collect();
    periods.sort_unstable();
    let rate = 1e9 / *periods.get(periods.len() / 2)? as f64;
    // Scaled by a power of ten that is exact in f64, so 4 Hz stays 4.0, not 4.000000000000001.
    let digits = 2 - rate.log10().floor() as i32;
    Some(if digits >= 0 {
        let k = 10f64.powi(digits);
        (rate * k).round() / k
    } else {
        let k = 10f64.powi(-digits);
        (rate / k).round() * k
    })
}

/// A sensors file's check of a rate at a key of its section.
type RateRule = fn(&Validator, &str, f64) -> Result<f64, ConfigError>;

/// A stream's measured rate as the sensors file will state it, or why it cannot: the
/// configuration's own check of its section (`config::Validator::imu_rate`, `gnss_rate`,
/// `sensor_rate`).
fn stated_rate<T>(
    bag: &Path,
    mapping: &BTreeMap<Key, String>,
    key: Key,
    samples: &[Stamped<T>],
    (section, check): (&str, RateRule),
) -> Result<Option<f64>, Rosbag2Error> {
    let Some(rate_hz) = measured_rate(samples) else {
        return Ok(None);
    };
    let file = bag.display().to_string();
    check(&Validator::new(&file).section(section), "rate_hz", rate_hz)
        .map(Some)
        .map_err(|e| Rosbag2Error::Rate {
            bag: bag.to_path_buf(),
            key: key.name(),
            topic: mapping.get(&key).cloned().unwrap_or_default(),
            rate_hz,
            reason: match e {
                ConfigError::Invalid { reason, .. } => reason,
                other => other.to_string(),
            },
        })
}

/// The median of the values given.
fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// Converts the bag at `bag` into the drive log `out`.
pub fn import(
    bag: &Path,
    out: &Path,
    options: &Rosbag2Options,
    command_line: String,
) -> Result<ImportReport, Rosbag2Error> {
    let log = McapLog::open(bag)?;
    let contents = log.read_foreign();
    if contents.foreign_messages.is_empty() {
        let detail = contents.damage.as_ref().map(|e| format!(": {e}")).unwrap_or_default();
        return Err(Rosbag2Error::Unreadable {
            bag: bag.to_path_buf(),
            detail,
        });
    }
    let mut by_topic: BTreeMap<&str, Vec<&ForeignMessage>> = BTreeMap::new();
    for m in &contents.foreign_messages {
        by_topic.entry(m.topic.as_str()).or_default().push(m);
    }
    let types: BTreeMap<&str, String> = by_topic.iter().map(|(t, ms)| (*t, ros2_type(&ms[0].schema))).collect();
    let (mapping, mut missing) = resolve(bag, &options.map, &types)?;

    let mut dec = Decoder {
        frames: &options.map.frames,
        unused: BTreeMap::new(),
        log_stamped: BTreeMap::new(),
        body_frames: BTreeMap::new(),
    };
    let messages_of = |key: Key| mapping.get(&key).map(|t| (t.as_str(), by_topic[t.as_str()].as_slice()));

    let imu = match messages_of(Key::Imu) {
        Some((topic, ms)) => dec.stream(ms, topic, |d, m: &msgs::Imu| {
            let q = d.body_rotation(Key::Imu, &m.header.frame_id.0);
            let (a, w) = (m.linear_acceleration.array(), m.angular_velocity.array());
            if !finite(&a) || !finite(&w) {
                return Err("its acceleration or rate is not finite".to_string());
            }
            let diag =
                |c: &[f64; 9]| known_var(c[0]).and_then(|x| Some((x + known_var(c[4])? + known_var(c[8])?) / 3.0));
            Ok((
                m.header.clone(),
                ImuSample {
                    accel_flu: (q * Vector3::from(a)).into(),
                    gyro_flu: (q * Vector3::from(w)).into(),
                    accel_var: diag(&m.linear_acceleration_covariance),
                    gyro_var: diag(&m.angular_velocity_covariance),
                },
            ))
        }),
        None => Vec::new(),
    };
    let fixes = match messages_of(Key::Fix) {
        Some((topic, ms)) => dec.stream(ms, topic, |_, m: &msgs::NavSatFix| {
            let c = &m.position_covariance;
            let sigma = (m.position_covariance_type != msgs::COVARIANCE_TYPE_UNKNOWN)
                .then(|| {
                    Some((
                        ((known_var(c[0])? + known_var(c[4])?) / 2.0).sqrt(),
                        known_var(c[8])?.sqrt(),
                    ))
                })
                .flatten();
            Ok((
                m.header.clone(),
                FixSample {
                    lat_deg: m.latitude,
                    lon_deg: m.longitude,
                    height_m: m.altitude,
                    has_fix: m.status.status >= msgs::STATUS_FIX && finite(&[m.latitude, m.longitude, m.altitude]),
                    sigma,
                },
            ))
        }),
        None => Vec::new(),
    };
    let velocities = match messages_of(Key::GnssVelocity) {
        Some((topic, ms)) if types[topic] == TWIST_STAMPED => dec.stream(ms, topic, |_, m: &msgs::TwistStamped| {
            Ok((
                m.header.clone(),
                VelocitySample {
                    v_n: enu_to_ned(m.twist.linear.array()),
                    sigma: None,
                },
            ))
        }),
        Some((topic, ms)) => dec.stream(ms, topic, |_, m: &msgs::TwistWithCovarianceStamped| {
            let c = &m.twist.covariance;
            let sigma = known_var(c.at(0, 0)).and_then(|e| Some(((e + known_var(c.at(1, 1))?) / 2.0).sqrt()));
            Ok((
                m.header.clone(),
                VelocitySample {
                    v_n: enu_to_ned(m.twist.twist.linear.array()),
                    sigma,
                },
            ))
        }),
        None => Vec::new(),
    };
    let speeds = match messages_of(Key::WheelSpeed) {
        Some((topic, ms)) if types[topic] == TWIST_STAMPED => dec.stream(ms, topic, |d, m: &msgs::TwistStamped| {
            let q = d.body_rotation(Key::WheelSpeed, &m.header.frame_id.0);
            let speed_mps = (q * Vector3::from(m.twist.linear.array())).x;
            Ok((m.header.clone(), SpeedSample { speed_mps, var: None }))
        }),
        Some((topic, ms)) => dec.stream(ms, topic, |d, m: &msgs::Odometry| {
            let q = d.body_rotation(Key::WheelSpeed, &m.child_frame_id.0);
            let speed_mps = (q * Vector3::from(m.twist.twist.linear.array())).x;
            let var = known_var(m.twist.covariance.at(0, 0));
            Ok((m.header.clone(), SpeedSample { speed_mps, var }))
        }),
        None => Vec::new(),
    };
    let mags = match messages_of(Key::Mag) {
        Some((topic, ms)) => dec.stream(ms, topic, |d, m: &msgs::MagneticField| {
            let q = d.body_rotation(Key::Mag, &m.header.frame_id.0);
            let b = q * Vector3::from(m.magnetic_field.array());
            Ok((m.header.clone(), b.into()))
        }),
        None => Vec::new(),
    };
    let pressures = match messages_of(Key::Pressure) {
        Some((topic, ms)) => dec.stream(ms, topic, |_, m: &msgs::FluidPressure| {
            Ok((m.header.clone(), (m.fluid_pressure, known_var(m.variance))))
        }),
        None => Vec::new(),
    };
    let references = match messages_of(Key::Reference) {
        Some((topic, ms)) if types[topic] == POSE_STAMPED => dec.stream(ms, topic, |_, m: &msgs::PoseStamped| {
            let reference = reference_sample(&m.pose, None, None)?;
            Ok((m.header.clone(), reference))
        }),
        Some((topic, ms)) => dec.stream(ms, topic, |_, m: &msgs::Odometry| {
            let reference = reference_sample(
                &m.pose.pose,
                Some(&m.pose.covariance),
                Some(m.twist.twist.linear.array()),
            )?;
            Ok((m.header.clone(), reference))
        }),
        None => Vec::new(),
    };

    // The two inputs without which no filter starts must have given something.
    for (key, n) in [(Key::Imu, imu.len()), (Key::Fix, fixes.len())] {
        if n == 0 {
            let topic = mapping.get(&key).cloned().unwrap_or_default();
            let u = dec.unused.get(&topic).cloned().unwrap_or(Unused {
                count: 0,
                reason: "it has none".to_string(),
            });
            return Err(Rosbag2Error::NothingUsable {
                bag: bag.to_path_buf(),
                key: key.name(),
                topic,
                count: u.count,
                reason: u.reason,
            });
        }
    }

    // Every sensor at the rate measured, where a sensors file can state it.
    let rates = StatedRates {
        imu: stated_rate(bag, &mapping, Key::Imu, &imu, ("imu", |v, k, r| v.imu_rate(k, r)))?,
        fix: stated_rate(bag, &mapping, Key::Fix, &fixes, ("gps", |v, k, r| v.gnss_rate(k, r)))?,
        odometer: stated_rate(
            bag,
            &mapping,
            Key::WheelSpeed,
            &speeds,
            ("odometer", |v, k, r| v.sensor_rate(k, r)),
        )?,
        mag: stated_rate(bag, &mapping, Key::Mag, &mags, ("mag", |v, k, r| v.sensor_rate(k, r)))?,
        baro: stated_rate(
            bag,
            &mapping,
            Key::Pressure,
            &pressures,
            ("baro", |v, k, r| v.sensor_rate(k, r)),
        )?,
    };

    // Time 0 and the origin.
    let t0 = match references.first() {
        Some(r) => r.ns,
        None => [imu.first().map(|s| s.ns), fixes.first().map(|s| s.ns)]
            .into_iter()
            .chain([
                velocities.first().map(|s| s.ns),
                speeds.first().map(|s| s.ns),
                mags.first().map(|s| s.ns),
                pressures.first().map(|s| s.ns),
            ])
            .flatten()
            .min()
            .unwrap_or(0),
    };
    let first_fix = fixes.iter().find(|f| f.value.has_fix);
    let origin = match (options.datum, first_fix) {
        (Some(d), _) => d,
        (None, Some(f)) => Geodetic::from_degrees(f.value.lat_deg, f.value.lon_deg, f.value.height_m),
        (None, None) => {
            return Err(Rosbag2Error::Required {
                bag: bag.to_path_buf(),
                key: Key::Fix.name(),
                why: "no message of it has a fix (status NO_FIX or no finite position), and no --datum was given"
                    .to_string(),
            })
        }
    };
    let frame = LocalFrame::new(origin);
    let at = |ns: i64| -> Option<u64> { ns.checked_sub(t0).and_then(|d| u64::try_from(d).ok()) };
    let secs = |ns: i64| (ns - t0) as f64 * 1e-9;

    let mut drive = DriveMessages::default();
    for s in &imu {
        drive.push(topics::IMU, at(s.ns), |ns| {
            AnyMessage::Imu(Imu {
                t_valid_ns: ns,
                accel_b_mps2: flu_to_frd(s.value.accel_flu).into(),
                gyro_b_radps: flu_to_frd(s.value.gyro_flu).into(),
                ..Default::default()
            })
        });
    }
    // Each fix takes the velocity of its own epoch: the nearest within half the fix period.
    let fix_period_ns = rates.fix.map_or(100_000_000, |r| (1e9 / r) as i64);
    let mut paired = 0usize;
    let mut fix_speeds: Vec<(f64, f64)> = Vec::new();
    for f in &fixes {
        let v = nearest(&velocities, f.ns, fix_period_ns / 2).map(|v| &v.value);
        paired += usize::from(v.is_some());
        let (vel_n, speed, course, sigma_v) = match v {
            Some(v) => {
                let speed = v.v_n.x.hypot(v.v_n.y);
                fix_speeds.push((secs(f.ns), speed));
                let course = v.v_n.y.atan2(v.v_n.x).to_degrees().rem_euclid(360.0);
                (v.v_n.into(), speed, course, v.sigma.unwrap_or(f64::NAN))
            }
            None => ([f64::NAN; 3], f64::NAN, f64::NAN, f64::NAN),
        };
        let g = &f.value;
        let (sh, sv) = g.sigma.unwrap_or((f64::NAN, f64::NAN));
        let position = if g.has_fix {
            [g.lat_deg, g.lon_deg, g.height_m]
        } else {
            // The contract's "no fix": a NaN position, which the filters refuse.
            [f64::NAN; 3]
        };
        drive.push(topics::GPS, at(f.ns), |ns| {
            AnyMessage::Gps(Gps {
                t_valid_ns: ns,
                lat_deg: position[0],
                lon_deg: position[1],
                height_m: position[2],
                vel_n_mps: vel_n,
                speed_mps: speed,
                course_deg: course,
                std_horizontal_m: sh,
                std_vertical_m: sv,
                std_velocity_mps: sigma_v,
                fix_type: if g.has_fix { GPS_FIX_3D } else { GPS_FIX_NONE },
                flags: if v.is_some() {
                    GPS_FLAG_VELOCITY | GPS_FLAG_SPEED_COURSE | GPS_FLAG_HEIGHT
                } else {
                    GPS_FLAG_HEIGHT
                },
                ..Default::default()
            })
        });
    }
    for s in &speeds {
        drive.push(topics::ODOMETER, at(s.ns), |ns| {
            AnyMessage::Odometer(Odometer {
                t_valid_ns: ns,
                speed_mps: s.value.speed_mps,
                wheel_speed_mps: [f64::NAN; 4],
                ..Default::default()
            })
        });
    }
    for s in &mags {
        // ROS gives tesla; the contract's unit is µT.
        let field_b: [f64; 3] = (flu_to_frd(s.value) * 1e6).into();
        drive.push(topics::MAG, at(s.ns), |ns| {
            AnyMessage::Mag(Mag {
                t_valid_ns: ns,
                field_b,
                unit: MAG_UNIT_MICROTESLA,
                ..Default::default()
            })
        });
    }
    for s in &pressures {
        drive.push(topics::BARO, at(s.ns), |ns| {
            AnyMessage::Baro(Baro {
                t_valid_ns: ns,
                pressure_pa: s.value.0,
                temperature_k: f64::NAN,
                ..Default::default()
            })
        });
    }
    for r in &references {
        let v = &r.value;
        drive.push(topics::REFERENCE_STATE, at(r.ns), |ns| {
            AnyMessage::ReferenceState(ReferenceState {
                t_valid_ns: ns,
                p_n_m: v.p_n.into(),
                v_n_mps: v.v_n.into(),
                q_nb: to_wxyz(&v.q_nb),
                std_p_n_m: v.std_p_n,
                frame: REFERENCE_FRAME_LOCAL_NED,
                ..Default::default()
            })
        });
    }

    // The receiver's latencies, timed against the wheel speed as the comma2k19 import does.
    let odometer: Vec<(f64, f64)> = speeds.iter().map(|s| (secs(s.ns), s.value.speed_mps)).collect();
    let fix_positions: Vec<(f64, f64, f64)> = fixes
        .iter()
        .filter(|f| f.value.has_fix)
        .map(|f| {
            let p = frame.to_ned(&Geodetic::from_degrees(
                f.value.lat_deg,
                f.value.lon_deg,
                f.value.height_m,
            ));
            (secs(f.ns), p.x, p.y)
        })
        .collect();
    let latency = LatencyCalibration::measure(&odometer, &fix_positions, &fix_speeds);
    let sensors = bag_sensors(&latency, &rates, &imu, &fixes, &velocities, &speeds, &pressures);

    // What the report says.
    if velocities.is_empty() {
        missing.push(
            "GNSS velocity: the fixes carry no speed or course; the ground filters (navbus, ins) start at a fix's speed and \
             course, so without it they stay initialising"
                .to_string(),
        );
    } else if paired < velocities.len() {
        missing.push(format!(
            "GNSS velocity at a fix's time for {} of {} velocity messages (paired within {:.0} ms of a fix)",
            velocities.len() - paired,
            velocities.len(),
            fix_period_ns as f64 * 0.5e-6
        ));
    }
    if speeds.is_empty() {
        missing.push(
            "wheel speed: no odometer; replay with --aiding ground-no-odometer, and the GNSS latencies are not timed"
                .to_string(),
        );
    }
    if references.is_empty() {
        missing.push("reference: nothing to score the filters against (fsvd eval needs /reference/state)".to_string());
    } else if references.iter().any(|r| !finite(r.value.v_n.as_slice())) {
        missing.push("reference velocity: a PoseStamped has none, so velocity errors are not scored".to_string());
    }
    let no_fix = fixes.iter().filter(|f| !f.value.has_fix).count();
    if no_fix > 0 {
        missing.push(format!(
            "a fix in {no_fix} NavSatFix message(s) (status NO_FIX): written with a NaN position"
        ));
    }

    let mut assumptions = vec![
        "header stamps are each message's time of validity".to_string(),
        "world frames are east-north-up (REP 103), converted to NED; bodies forward-left-up, converted to forward-right-down"
            .to_string(),
        "NavSatFix altitude is height above the WGS84 ellipsoid; its position_covariance (east, north, up) gives the fix's σ"
            .to_string(),
        "GNSS velocity is east-north-up, of the fix with the nearest stamp".to_string(),
        "wheel speed is the forward (x) component of the twist, in the vehicle's body frame".to_string(),
        "magnetic field in tesla, written in µT".to_string(),
        "no lever arm applied between the sensors, the antenna and the reference's body".to_string(),
    ];
    match (options.datum, mapping.contains_key(&Key::Reference)) {
        (Some(_), _) => {
            assumptions.push("the reference's position is ENU about the --datum, the log's origin".to_string())
        }
        (None, true) => assumptions.push(
            "the reference's position is ENU about the first fix (no --datum given), the log's origin".to_string(),
        ),
        (None, false) => assumptions.push("the log's origin is the first fix".to_string()),
    }
    for (key, frames) in &dec.body_frames {
        let ids: Vec<&str> = frames
            .iter()
            .map(|f| if f.is_empty() { "\"\"" } else { f.as_str() })
            .collect();
        assumptions.push(format!(
            "{key}: frame_id {} taken as the body (no static rotation in the map)",
            ids.join(", ")
        ));
    }
    for (topic, n) in &dec.log_stamped {
        assumptions.push(format!(
            "{topic}: {n} message(s) without a header stamp, stamped by their log time"
        ));
    }
    let mut unused = dec.unused;
    if let Some(e) = &contents.damage {
        unused.insert(
            "(the bag)".to_string(),
            Unused {
                count: 1,
                reason: format!("{e}; what came before it is imported"),
            },
        );
    }
    for c in &contents.lost_chunks {
        unused
            .entry("(the bag's chunks)".to_string())
            .or_insert(Unused {
                count: 0,
                reason: format!("a chunk could not be read: {}", c.reason),
            })
            .count += 1;
    }

    let name = bag
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let source = DriveSource {
        name: &name,
        command_line,
        origin,
        sensors,
    };
    let written = write_drive(out, source, drive)?;
    let sources = mapping
        .iter()
        .map(|(k, t)| {
            let contract = if *k == Key::GnssVelocity {
                format!("{} (velocity)", k.topic())
            } else {
                k.topic().to_string()
            };
            (contract, format!("{t} ({})", types[t.as_str()]))
        })
        .collect();
    Ok(ImportReport {
        written,
        time_zero: if references.is_empty() {
            "the first message of a mapped topic".to_string()
        } else {
            "the first reference message".to_string()
        },
        origin,
        sources,
        assumptions,
        missing,
        unused,
        latency,
    })
}

/// The sample of `samples` (in time order) nearest `ns`, if within `tolerance_ns`.
fn nearest<T>(samples: &[Stamped<T>], ns: i64, tolerance_ns: i64) -> Option<&Stamped<T>> {
    let i = samples.partition_point(|s| s.ns < ns);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|k| samples.get(k))
        .filter(|s| (s.ns - ns).abs() <= tolerance_ns)
        .min_by_key(|s| (s.ns - ns).abs())
}

/// A reference pose (ENU about the datum, body FLU) and its body-frame velocity, where given,
/// in the contract's frames.
fn reference_sample(
    pose: &msgs::Pose,
    covariance: Option<&msgs::Covariance6>,
    v_flu: Option<[f64; 3]>,
) -> Result<ReferenceSample, String> {
    let o = pose.orientation;
    let q_nb = orientation_ned_frd([o.w, o.x, o.y, o.z]).ok_or_else(|| {
        format!(
            "its orientation [{}, {}, {}, {}] (x, y, z, w) is not a unit quaternion",
            o.x, o.y, o.z, o.w
        )
    })?;
    let p = pose.position.array();
    if !finite(&p) {
        return Err("its position is not finite".to_string());
    }
    let v_n = v_flu.map_or(Vector3::from_element(f64::NAN), |v| q_nb * flu_to_frd(v));
    // ENU variances (east, north, up) as NED σ.
    let std_p_n = covariance.map_or([f64::NAN; 3], |c| {
        let sd = |k: usize| known_var(c.at(k, k)).map_or(f64::NAN, f64::sqrt);
        [sd(1), sd(0), sd(2)]
    });
    Ok(ReferenceSample {
        p_n: enu_to_ned(p),
        v_n,
        q_nb,
        std_p_n,
    })
}

/// Which topic each key reads: the map's, checked against the bag, else the one topic of a
/// type only this key takes. Returns what is left unmapped for the report, and refuses a
/// mapping the bag cannot serve, or a bag without an IMU or fix topic.
fn resolve(
    bag: &Path,
    map: &TopicMap,
    types: &BTreeMap<&str, String>,
) -> Result<(BTreeMap<Key, String>, Vec<String>), Rosbag2Error> {
    let mut mapping = BTreeMap::new();
    let mut notes = Vec::new();
    // A topic the map gives to one key is no other key's default.
    let taken: Vec<&str> = map.topics.values().map(String::as_str).collect();
    let expected = |key: Key| {
        let t: Vec<String> = key.types().iter().map(|t| format!("`{t}`")).collect();
        t.join(" or ")
    };
    // The map's topics first, each checked, so that a topic mapped to a key it does not fit
    // is refused as such rather than taken from the key that would have defaulted to it.
    for (&key, topic) in &map.topics {
        let found = types.get(topic.as_str()).ok_or_else(|| Rosbag2Error::NoSuchTopic {
            bag: bag.to_path_buf(),
            key: key.name(),
            topic: topic.clone(),
        })?;
        if !key.types().contains(&found.as_str()) {
            return Err(Rosbag2Error::WrongType {
                bag: bag.to_path_buf(),
                key: key.name(),
                topic: topic.clone(),
                found: found.clone(),
                expected: expected(key),
            });
        }
        mapping.insert(key, topic.clone());
    }
    for key in Key::ALL {
        if mapping.contains_key(&key) {
            continue;
        }
        // A type another key takes too (TwistStamped, Odometry) is never guessed.
        let only_here = |ty: &str| Key::ALL.iter().filter(|k| k.types().contains(&ty)).count() == 1;
        let free = types
            .iter()
            .filter(|(t, ty)| key.types().contains(&ty.as_str()) && !taken.contains(t));
        let candidates: Vec<&str> = free.clone().filter(|(_, ty)| only_here(ty)).map(|(t, _)| *t).collect();
        let ambiguous: Vec<&str> = free.map(|(t, _)| *t).filter(|t| !candidates.contains(t)).collect();
        match candidates.as_slice() {
            [one] if ambiguous.is_empty() => {
                mapping.insert(key, one.to_string());
            }
            [] if ambiguous.is_empty() => {
                if matches!(key, Key::Imu | Key::Fix) {
                    return Err(Rosbag2Error::Required {
                        bag: bag.to_path_buf(),
                        key: key.name(),
                        why: format!("the bag has no {} topic", expected(key)),
                    });
                }
                // The GNSS velocity, wheel speed and reference get a line of their own below.
                let use_of = match key {
                    Key::Mag => "no filter reads one on a car",
                    Key::Pressure => "the ground filters use a barometer where there is one",
                    _ => continue,
                };
                notes.push(format!(
                    "{}: no {} topic in the bag ({use_of})",
                    key.name(),
                    expected(key)
                ));
            }
            _ => {
                let all: Vec<&str> = candidates.iter().chain(&ambiguous).copied().collect();
                let why = format!(
                    "not mapped: the bag's {} could be it; map one with --map {}=TOPIC",
                    all.join(", "),
                    key.name()
                );
                if matches!(key, Key::Imu | Key::Fix) {
                    return Err(Rosbag2Error::Required {
                        bag: bag.to_path_buf(),
                        key: key.name(),
                        why,
                    });
                }
                notes.push(format!("{}: {why}", key.name()));
            }
        }
    }
    Ok((mapping, notes))
}

/// Each sensor's rate as measured (`stated_rate`); `None` where the bag has too few samples.
struct StatedRates {
    imu: Option<f64>,
    fix: Option<f64>,
    odometer: Option<f64>,
    mag: Option<f64>,
    baro: Option<f64>,
}

/// The car defaults (`drive::car_sensors`) with what the bag states better: the covariances
/// its messages carry (the median over the messages) and the rates they come at.
fn bag_sensors(
    latency: &LatencyCalibration,
    rates: &StatedRates,
    imu: &[Stamped<ImuSample>],
    fixes: &[Stamped<FixSample>],
    velocities: &[Stamped<VelocitySample>],
    speeds: &[Stamped<SpeedSample>],
    pressures: &[Stamped<(f64, Option<f64>)>],
) -> SensorsConfig {
    let mut s = car_sensors(latency);
    let sd = |v: Vec<f64>| median(v).map(f64::sqrt);
    if let Some(x) = sd(imu.iter().filter_map(|i| i.value.accel_var).collect()) {
        s.imu.accel.noise = x;
    }
    if let Some(x) = sd(imu.iter().filter_map(|i| i.value.gyro_var).collect()) {
        s.imu.gyro.noise = x;
    }
    let fix_sigmas: Vec<(f64, f64)> = fixes.iter().filter_map(|f| f.value.sigma).collect();
    if let Some(h) = median(fix_sigmas.iter().map(|p| p.0).collect()) {
        s.gps.horizontal_sigma_m = h;
    }
    if let Some(v) = median(fix_sigmas.iter().map(|p| p.1).collect()) {
        s.gps.vertical_sigma_m = v;
    }
    if let Some(v) = median(velocities.iter().filter_map(|v| v.value.sigma).collect()) {
        s.gps.velocity_sigma_mps = v;
    }
    if let Some(x) = sd(speeds.iter().filter_map(|v| v.value.var).collect()) {
        s.odometer.noise_mps = x;
    }
    if let Some(x) = sd(pressures.iter().filter_map(|p| p.value.1).collect()) {
        s.baro.noise_pa = x;
    }
    for (rate, field) in [
        (rates.imu, &mut s.imu.rate_hz),
        (rates.fix, &mut s.gps.rate_hz),
        (rates.odometer, &mut s.odometer.rate_hz),
        (rates.mag, &mut s.mag.rate_hz),
        (rates.baro, &mut s.baro.rate_hz),
    ] {
        if let Some(r) = rate {
            *field = r;
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bytes of `ty` the PyPI `mcap-ros2-support` writer encoded (tests/rosbag2), with
    /// the header stamp set to `ns`.
    fn sample(ty: &str, ns: i64) -> Vec<u8> {
        let text = include_str!("../../../tests/rosbag2/cdr_samples.txt");
        let hex = text
            .lines()
            .find_map(|l| l.strip_prefix(ty)?.strip_prefix(' '))
            .unwrap_or_else(|| panic!("no sample of {ty}"));
        let mut bytes: Vec<u8> = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
            .collect();
        // The stamp follows the 4-byte encapsulation header: sec (i32), nanosec (u32).
        bytes[4..8].copy_from_slice(&((ns / 1_000_000_000) as i32).to_le_bytes());
        bytes[8..12].copy_from_slice(&((ns % 1_000_000_000) as u32).to_le_bytes());
        bytes
    }

    /// A bag of 2 s: IMU at 100 Hz (one message of it cut short), fixes at 10 Hz (the
    /// sample's status set to a fix), and an Odometry topic, which could be the wheel speed
    /// or the reference.
    fn bag(dir: &Path) -> PathBuf {
        bag_at(dir, "bag.mcap", 1, 10, 10)
    }

    /// `bag`'s 2 s with `imu_per_10ms` IMU samples every 10 ms, a fix every `fix_every` IMU
    /// samples and an Odometry message every `odom_every`.
    fn bag_at(dir: &Path, name: &str, imu_per_10ms: i64, fix_every: i64, odom_every: i64) -> PathBuf {
        let path = dir.join(name);
        let file = std::io::BufWriter::new(std::fs::File::create(&path).expect("create"));
        let mut w = mcap::WriteOptions::new().profile("ros2").create(file).expect("writer");
        let mut channel = |topic: &str, ty: &str| {
            let schema = w.add_schema(ty, "ros2msg", b"").expect("schema");
            w.add_channel(schema, topic, "cdr", &Default::default())
                .expect("channel")
        };
        let (imu, fix, odom) = (
            channel("/imu/data", IMU),
            channel("/gnss/fix", NAV_SAT_FIX),
            channel("/odom", ODOMETRY),
        );
        let t0 = 1_700_000_000_000_000_000i64;
        let mut write = |channel_id, ns: i64, data: &[u8]| {
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: 0,
                log_time: ns as u64,
                publish_time: ns as u64,
            };
            w.write_to_known_channel(&header, data).expect("write");
        };
        for k in 0..200 * imu_per_10ms {
            let ns = t0 + k * 10_000_000 / imu_per_10ms;
            let mut m = sample(IMU, ns);
            if k == 50 {
                m.truncate(40);
            }
            write(imu, ns, &m);
            if k % fix_every == 0 {
                let mut f = sample(NAV_SAT_FIX, ns);
                f[21] = 0; // status: STATUS_FIX
                write(fix, ns, &f);
            }
            if k % odom_every == 0 {
                write(odom, ns, &sample(ODOMETRY, ns));
            }
        }
        w.finish().expect("finish");
        path
    }

    fn import_with(bag: &Path, out: &Path, map: &str) -> Result<ImportReport, Rosbag2Error> {
        let options = Rosbag2Options {
            map: TopicMap::default().with_pairs(map)?,
            datum: None,
        };
        import(bag, out, &options, "test".to_string())
    }

    #[test]
    fn types_only_one_key_takes_are_mapped_by_default_and_a_damaged_message_is_counted() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bag = bag(dir.path());
        let report = import_with(&bag, &dir.path().join("out.mcap"), "").expect("imports");
        let counts = &report.written.counts;
        assert_eq!(counts.get(topics::IMU), Some(&199), "{counts:?}");
        assert_eq!(counts.get(topics::GPS), Some(&20), "{counts:?}");
        assert_eq!(counts.get(topics::ODOMETER), None, "Odometry is not guessed");
        assert_eq!(report.unused["/imu/data"].count, 1);
        assert!(
            report.unused["/imu/data"].reason.contains("cannot be decoded"),
            "{:?}",
            report.unused
        );
        let said = report.missing.join("\n");
        for what in [
            "wheel_speed: not mapped: the bag's /odom",
            "reference: not mapped",
            "GNSS velocity",
        ] {
            assert!(said.contains(what), "{what}: {said}");
        }
        assert!(report.latency.position.is_err(), "no wheel speed: not timed");
        // The log is a car's whatever its topics, and replays on the car's filters.
        let log = McapLog::open(&report.written.out).expect("log");
        let record = log.run_metadata().expect("metadata").expect("record");
        assert_eq!(record.get("vehicle").map(String::as_str), Some("car"));
        // Odometry mapped as the wheel speed: its forward twist.
        let report = import_with(&bag, &dir.path().join("odo.mcap"), "wheel_speed=/odom").expect("imports");
        assert_eq!(report.written.counts.get(topics::ODOMETER), Some(&20));
        assert!(report.sources[topics::ODOMETER].starts_with("/odom (nav_msgs/msg/Odometry)"));
    }

    #[test]
    fn a_map_the_bag_cannot_serve_is_refused_in_one_line_saying_what_and_where() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bag = bag(dir.path());
        let out = dir.path().join("never.mcap");
        for (map, says) in [
            ("speed=/odom", "unknown key `speed`; the keys are imu, fix"),
            ("imu", "not `key=topic`"),
            ("fix=/gps", "topic `/gps` (mapped as `fix`) is not in the bag"),
            (
                "imu=/gnss/fix",
                "carries `sensor_msgs/msg/NavSatFix`, not `sensor_msgs/msg/Imu`",
            ),
            (
                "reference=/imu/data",
                "not `nav_msgs/msg/Odometry` or `geometry_msgs/msg/PoseStamped`",
            ),
        ] {
            let e = import_with(&bag, &out, map).expect_err(map).to_string();
            assert!(e.contains(says), "{map}: {e}");
            assert_eq!(e.lines().count(), 1, "{e}");
        }
        assert!(!out.exists());
        let e = parse_datum("49.8,8.6").expect_err("two numbers").to_string();
        assert!(e.contains("three numbers"), "{e}");
        assert!(parse_datum("91,0,0").is_err());
        let d = parse_datum("49.8, -8.6, 160").expect("datum");
        assert!((d.lon_rad.to_degrees() + 8.6).abs() < 1e-12);
    }

    /// Every sensor's rate is stated as measured (a 200 Hz IMU, a 25 Hz receiver, a 28.6 Hz
    /// wheel speed were snapped to 100 Hz's divisors once), and a rate no sensors file takes
    /// is refused in one line naming the topic, the rate and the range.
    #[test]
    fn every_rate_is_stated_as_measured_or_refused_in_one_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bag = bag_at(dir.path(), "fast.mcap", 2, 40, 7);
        let report = import_with(&bag, &dir.path().join("fast-out.mcap"), "wheel_speed=/odom").expect("imports");
        let log = McapLog::open(&report.written.out).expect("log");
        let record = log.run_metadata().expect("metadata").expect("record");
        let cfg: toml::Value = toml::from_str(&record["config"]).expect("config");
        let rate = |sensor: &str| cfg["sensors"][sensor]["rate_hz"].as_float();
        assert_eq!(rate("imu"), Some(200.0), "{cfg}");
        assert_eq!(rate("gps"), Some(5.0), "{cfg}");
        assert_eq!(rate("odometer"), Some(28.6), "{cfg}");

        let bag = bag_at(dir.path(), "odom1k.mcap", 10, 100, 1);
        let out = dir.path().join("odom1k-out.mcap");
        let e = import_with(&bag, &out, "wheel_speed=/odom")
            .expect_err("1 kHz wheel speed")
            .to_string();
        for says in ["`/odom` (`wheel_speed`) comes at 1000 Hz", "[1, 500] Hz"] {
            assert!(e.contains(says), "{says}: {e}");
        }
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(!out.exists());

        let bag = bag_at(dir.path(), "fix25.mcap", 1, 4, 4);
        let out = dir.path().join("fix25-out.mcap");
        let e = import_with(&bag, &out, "").expect_err("25 Hz fixes").to_string();
        for says in ["`/gnss/fix` (`fix`) comes at 25 Hz", "[1, 20] Hz"] {
            assert!(e.contains(says), "{says}: {e}");
        }
        assert_eq!(e.lines().count(), 1, "{e}");
        assert!(!out.exists());

        // A recorder's clock: 100 Hz with a period of 9.998 ms is stated 100 Hz.
        let jittered: Vec<Stamped<()>> = (0..50)
            .map(|k| Stamped {
                ns: k * 9_998_000,
                value: (),
            })
            .collect();
        assert_eq!(measured_rate(&jittered), Some(100.0));
        let slow: Vec<Stamped<()>> = (0..5)
            .map(|k| Stamped {
                ns: k * 250_000_000,
                value: (),
            })
            .collect();
        assert_eq!(measured_rate(&slow), Some(4.0));
    }

    #[test]
    fn a_map_file_gives_topics_and_static_frames_and_its_errors_name_the_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("map.toml");
        std::fs::write(
            &file,
            "imu = \"/imu/data\"\n[frames]\nimu_link = [0.0, 0.0, 0.0, 1.0]\n",
        )
        .expect("write");
        let map = TopicMap::from_file(&file).expect("map");
        assert_eq!(map.topics[&Key::Imu], "/imu/data");
        // The sample IMU message is in `imu_link`: rotated by π about z into the body.
        let q = map.frames["imu_link"];
        assert!((q * Vector3::x() + Vector3::x()).norm() < 1e-12);
        let map = map.with_pairs("imu=/other").expect("pairs");
        assert_eq!(map.topics[&Key::Imu], "/other", "--map over the file");
        std::fs::write(&file, "imu = \"/a\"\nwheel = \"/b\"\n").expect("write");
        let e = TopicMap::from_file(&file).expect_err("unknown key").to_string();
        assert!(e.contains("map.toml: line 2: unknown field `wheel`"), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        std::fs::write(&file, "[frames]\nimu_link = [1.0, 1.0, 0.0, 0.0]\n").expect("write");
        let e = TopicMap::from_file(&file).expect_err("not unit").to_string();
        assert!(e.contains("frames.imu_link"), "{e}");
    }

    #[test]
    fn a_mapped_static_frame_rotates_the_imu_into_the_body() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bag = bag(dir.path());
        let read_first_imu = |out: &Path| {
            let log = McapLog::open(out).expect("log");
            log.messages()
                .expect("read")
                .into_iter()
                .find_map(|m| match m.message {
                    AnyMessage::Imu(i) => Some(i),
                    _ => None,
                })
                .expect("an IMU sample")
        };
        let plain = dir.path().join("plain.mcap");
        import_with(&bag, &plain, "").expect("imports");
        // FLU [0.3, −0.1, 9.81] is FRD [0.3, 0.1, −9.81].
        assert_eq!(read_first_imu(&plain).accel_b_mps2, [0.3, 0.1, -9.81]);
        let mut map = TopicMap::default();
        map.frames.insert(
            "imu_link".to_string(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        );
        let rotated = dir.path().join("rotated.mcap");
        import(&bag, &rotated, &Rosbag2Options { map, datum: None }, "test".to_string()).expect("imports");
        let a = read_first_imu(&rotated).accel_b_mps2;
        assert!(
            (Vector3::from(a) - Vector3::new(-0.3, -0.1, -9.81)).norm() < 1e-12,
            "{a:?}"
        );
    }
}
