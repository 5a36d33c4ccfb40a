//! The Foxglove view of a run: contract messages turned into Foxglove's well-known schemas, so
//! that a map shows the GNSS fixes, the truth and every estimate, a 3D panel the vehicle's
//! frames, and plots the errors against truth. The live bridge (`fsvd bridge --foxglove`) and
//! the exporter of a recorded log (`fsvd export foxglove`, `export`) derive the same messages
//! here; neither the bus nor the clock is known to this module.
//!
//! Derived channels (README, "Watching a run in Foxglove"):
//! - `/foxglove/fix/<source>` (`foxglove.LocationFix`) for `gps`, `truth`, `reference` and each
//!   filter's estimate, with the estimate's position covariance (ENU);
//! - `/foxglove/pose/<source>` (`foxglove.PoseInFrame`) in the frame `ned`;
//! - `/foxglove/tf` (`foxglove.FrameTransform`): `ned` → `<source>` (the body, FRD) per state,
//!   and `world` (east-north-up, Foxglove's z-up) → `ned` once per second of run time;
//! - `/foxglove/error/<filter>` (JSON, `fsvd.EstimateError`): the estimate's errors against the
//!   truth valid at the same time, NEES and σ, where the log or the run has a truth.

pub mod export;

use crate::config::RunConfig;
use crate::eval::step_errors;
use crate::messages::topics::AnyMessage;
use crate::messages::TICK_NS;
use crate::messages::{Estimate, Gps, TruthState};
use crate::models::geodesy::{run_frame, LocalFrame};
use ::foxglove::messages::location_fix::PositionCovarianceType;
use ::foxglove::messages::{Color, FrameTransform, LocationFix, Pose, PoseInFrame, Quaternion, Timestamp, Vector3};
use ::foxglove::{Encode, Schema};
use nalgebra::Vector3 as V3;
use serde::Serialize;
use std::collections::VecDeque;
use thiserror::Error;

/// The channel of every frame transform.
pub const TF: &str = "/foxglove/tf";
/// The parent of every pose: local NED at the run's origin.
pub const NED_FRAME: &str = "ned";
/// East-north-up above `ned`: Foxglove's 3D panel is z-up, so with this as its display frame
/// a climbing vehicle goes up.
pub const WORLD_FRAME: &str = "world";
/// The source name of the GNSS fixes, the truth and a recorded reference on derived channels.
pub const GPS_SOURCE: &str = "gps";
pub const TRUTH_SOURCE: &str = "truth";
pub const REFERENCE_SOURCE: &str = "reference";

/// `/foxglove/fix/<source>`.
pub fn fix_topic(source: &str) -> String {
    format!("/foxglove/fix/{source}")
}
/// `/foxglove/pose/<source>`.
pub fn pose_topic(source: &str) -> String {
    format!("/foxglove/pose/{source}")
}
/// `/foxglove/error/<filter>`.
pub fn error_topic(filter: &str) -> String {
    format!("/foxglove/error/{filter}")
}

/// Why a derived message could not be encoded.
#[derive(Debug, Error)]
pub enum ViewError {
    #[error("encoding a {schema}")]
    Protobuf {
        schema: &'static str,
        #[source]
        source: <LocationFix as Encode>::Error,
    },
    #[error("encoding a {ERROR_SCHEMA_NAME}")]
    Json(#[source] serde_json::Error),
}

/// Schema name of the error channels' JSON.
pub const ERROR_SCHEMA_NAME: &str = "fsvd.EstimateError";

/// One estimate's errors against the truth valid at the same time, as the error channel
/// carries it (JSON: NaN is written as `null`). The error is truth − estimate, NED.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimateError {
    /// The estimate's `t_valid_ns`, as Foxglove reads a stamp.
    pub timestamp: Stamp,
    pub t_valid_ns: u64,
    /// The estimate's `STATUS_*`.
    pub status: u8,
    pub pos_err_m: f64,
    pub vel_err_mps: f64,
    pub att_err_deg: f64,
    pub pos_err_n_m: [f64; 3],
    pub vel_err_n_mps: [f64; 3],
    pub nees_pos: f64,
    pub nees_vel: f64,
    pub nees_att: f64,
    /// The filter's own σ of the norms: √trace of its covariance block.
    pub sigma_pos_m: f64,
    pub sigma_vel_mps: f64,
    pub sigma_att_deg: f64,
}

/// A time as seconds and nanoseconds, the form Foxglove takes as a message's stamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Stamp {
    pub sec: u64,
    pub nsec: u32,
}

impl Stamp {
    fn of(t_ns: u64) -> Self {
        Self {
            sec: t_ns / 1_000_000_000,
            nsec: (t_ns % 1_000_000_000) as u32,
        }
    }
}

/// The JSON schema of `EstimateError`, for the channel's schema record.
const ERROR_JSON_SCHEMA: &str = r#"{
  "title": "fsvd.EstimateError",
  "description": "An estimate's errors against the truth valid at the same time (truth - estimate, NED), its NEES and its own sigma; null where undefined.",
  "type": "object",
  "properties": {
    "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
    "t_valid_ns": {"type": "integer"},
    "status": {"type": "integer", "description": "0 valid, 1 degraded, 2 invalid, 3 initialising"},
    "pos_err_m": {"type": ["number", "null"]},
    "vel_err_mps": {"type": ["number", "null"]},
    "att_err_deg": {"type": ["number", "null"]},
    "pos_err_n_m": {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 3, "maxItems": 3},
    "vel_err_n_mps": {"type": "array", "items": {"type": ["number", "null"]}, "minItems": 3, "maxItems": 3},
    "nees_pos": {"type": ["number", "null"]},
    "nees_vel": {"type": ["number", "null"]},
    "nees_att": {"type": ["number", "null"]},
    "sigma_pos_m": {"type": ["number", "null"]},
    "sigma_vel_mps": {"type": ["number", "null"]},
    "sigma_att_deg": {"type": ["number", "null"]}
  }
}"#;

/// A derived message in one of the view's schemas.
#[derive(Debug, Clone, PartialEq)]
pub enum ViewMessage {
    Fix(LocationFix),
    Pose(PoseInFrame),
    Transform(FrameTransform),
    Error(EstimateError),
}

impl ViewMessage {
    /// The schema its channel is advertised and recorded with.
    pub fn schema(&self) -> Option<Schema> {
        match self {
            Self::Fix(_) => LocationFix::get_schema(),
            Self::Pose(_) => PoseInFrame::get_schema(),
            Self::Transform(_) => FrameTransform::get_schema(),
            Self::Error(_) => Some(Schema::new(
                ERROR_SCHEMA_NAME,
                "jsonschema",
                ERROR_JSON_SCHEMA.as_bytes(),
            )),
        }
    }

    /// The message encoding of its channel.
    pub fn message_encoding(&self) -> &'static str {
        match self {
            Self::Error(_) => "json",
            _ => "protobuf",
        }
    }

    /// Appends the encoded message to `buf`.
    pub fn encode(&self, buf: &mut Vec<u8>) -> Result<(), ViewError> {
        let protobuf = |schema| move |source| ViewError::Protobuf { schema, source };
        match self {
            Self::Fix(m) => m.encode(buf).map_err(protobuf("foxglove.LocationFix")),
            Self::Pose(m) => m.encode(buf).map_err(protobuf("foxglove.PoseInFrame")),
            Self::Transform(m) => m.encode(buf).map_err(protobuf("foxglove.FrameTransform")),
            Self::Error(m) => serde_json::to_writer(buf, m).map_err(ViewError::Json),
        }
    }
}

/// A derived message and the channel it goes on.
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    pub topic: String,
    pub message: ViewMessage,
}

/// How long the truth is kept to score the estimates that follow it: an estimate is never
/// that much later than the truth of its time.
const TRUTH_KEPT_NS: u64 = 2_000_000_000;
/// How often the `world` → `ned` transform is repeated, so that a viewer joining late has it.
const WORLD_TF_EVERY_NS: u64 = 1_000_000_000;

/// Derives the view's messages from contract messages in the order they were received (a
/// recording's order, or the bus's).
pub struct Deriver {
    frame: LocalFrame,
    /// The truth on the tick grid, the latest `TRUTH_KEPT_NS`.
    truth: VecDeque<TruthState>,
    world_tf_next_ns: Option<u64>,
}

impl Deriver {
    /// For a run whose local NED frame is `cfg`'s origin.
    pub fn new(cfg: &RunConfig) -> Self {
        Self {
            frame: run_frame(cfg).0,
            truth: VecDeque::new(),
            world_tf_next_ns: None,
        }
    }

    /// Appends to `out` what `msg`, received on `topic`, shows: nothing for a topic without a
    /// derived view, or a state without a finite position and attitude (a filter that has
    /// not initialised).
    pub fn derive(&mut self, topic: &str, msg: &AnyMessage, out: &mut Vec<Derived>) {
        match msg {
            AnyMessage::Gps(g) => self.gps(g, out),
            // The truth runs at 500 Hz; the estimates at 100 Hz, on the tick grid. The view
            // keeps the grid: a map or a 3D panel gains nothing from five times the points.
            AnyMessage::TruthState(t) if t.t_valid_ns.is_multiple_of(TICK_NS) => {
                while self
                    .truth
                    .front()
                    .is_some_and(|f| f.t_valid_ns + TRUTH_KEPT_NS < t.t_valid_ns)
                {
                    self.truth.pop_front();
                }
                self.truth.push_back(*t);
                self.state(TRUTH_SOURCE, t.t_valid_ns, t.p_n_m, t.q_nb, None, out);
            }
            AnyMessage::ReferenceState(r) => {
                self.state(REFERENCE_SOURCE, r.t_valid_ns, r.p_n_m, r.q_nb, None, out);
            }
            AnyMessage::Estimate(e) => {
                let Some(filter) = topic.strip_prefix("/estimate/") else {
                    return;
                };
                if self.state(filter, e.t_valid_ns, e.p_n_m, e.q_nb, Some(&e.cov_p_n), out) {
                    self.error(filter, e, out);
                }
            }
            _ => {}
        }
    }

    fn gps(&self, g: &Gps, out: &mut Vec<Derived>) {
        if !(g.lat_deg.is_finite() && g.lon_deg.is_finite()) {
            return;
        }
        let (h, v) = (g.std_horizontal_m, g.std_vertical_m);
        let (covariance, kind) = if h.is_finite() && v.is_finite() {
            (
                vec![h * h, 0.0, 0.0, 0.0, h * h, 0.0, 0.0, 0.0, v * v],
                PositionCovarianceType::DiagonalKnown,
            )
        } else {
            (vec![0.0; 9], PositionCovarianceType::Unknown)
        };
        out.push(Derived {
            topic: fix_topic(GPS_SOURCE),
            message: ViewMessage::Fix(LocationFix {
                timestamp: timestamp(g.t_valid_ns),
                frame_id: GPS_SOURCE.to_string(),
                latitude: g.lat_deg,
                longitude: g.lon_deg,
                altitude: g.height_m,
                position_covariance: covariance,
                position_covariance_type: kind as i32,
                color: Some(color_of(GPS_SOURCE)),
                ..Default::default()
            }),
        });
    }

    /// The fix, pose and transform of a state; `false` (nothing derived) when its position or
    /// attitude is not finite.
    fn state(
        &mut self,
        source: &str,
        t_ns: u64,
        p_n: [f64; 3],
        q_nb: [f64; 4],
        cov_p_n: Option<&[f64; 6]>,
        out: &mut Vec<Derived>,
    ) -> bool {
        if !(p_n.iter().all(|x| x.is_finite()) && q_nb.iter().all(|x| x.is_finite())) {
            return false;
        }
        let g = self.frame.to_geodetic(&V3::from(p_n));
        let (covariance, kind) = match cov_p_n {
            Some(c) => (enu_covariance(c), PositionCovarianceType::Known),
            None => (vec![0.0; 9], PositionCovarianceType::Unknown),
        };
        let stamp = timestamp(t_ns);
        let position = Vector3 {
            x: p_n[0],
            y: p_n[1],
            z: p_n[2],
        };
        // q_nb rotates body vectors into NED: it is the body frame's pose in `ned`.
        let orientation = Quaternion {
            w: q_nb[0],
            x: q_nb[1],
            y: q_nb[2],
            z: q_nb[3],
        };
        out.push(Derived {
            topic: fix_topic(source),
            message: ViewMessage::Fix(LocationFix {
                timestamp: stamp,
                frame_id: source.to_string(),
                latitude: g.lat_rad.to_degrees(),
                longitude: g.lon_rad.to_degrees(),
                altitude: g.height_m,
                position_covariance: covariance,
                position_covariance_type: kind as i32,
                color: Some(color_of(source)),
                ..Default::default()
            }),
        });
        out.push(Derived {
            topic: pose_topic(source),
            message: ViewMessage::Pose(PoseInFrame {
                timestamp: stamp,
                frame_id: NED_FRAME.to_string(),
                pose: Some(Pose {
                    position: Some(position),
                    orientation: Some(orientation),
                }),
            }),
        });
        out.push(Derived {
            topic: TF.to_string(),
            message: ViewMessage::Transform(FrameTransform {
                timestamp: stamp,
                parent_frame_id: NED_FRAME.to_string(),
                child_frame_id: source.to_string(),
                translation: Some(position),
                rotation: Some(orientation),
            }),
        });
        if self.world_tf_next_ns.is_none_or(|next| t_ns >= next) {
            self.world_tf_next_ns = Some(t_ns.saturating_add(WORLD_TF_EVERY_NS));
            out.push(Derived {
                topic: TF.to_string(),
                message: ViewMessage::Transform(world_to_ned(stamp)),
            });
        }
        true
    }

    fn error(&self, filter: &str, e: &Estimate, out: &mut Vec<Derived>) {
        let Some(truth) = self.truth.iter().rev().find(|t| t.t_valid_ns == e.t_valid_ns) else {
            return;
        };
        let s = step_errors(e, truth, None);
        let diff = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        out.push(Derived {
            topic: error_topic(filter),
            message: ViewMessage::Error(EstimateError {
                timestamp: Stamp::of(e.t_valid_ns),
                t_valid_ns: e.t_valid_ns,
                status: e.status,
                pos_err_m: s.pos_m,
                vel_err_mps: s.vel_mps,
                att_err_deg: s.att_deg,
                pos_err_n_m: diff(truth.p_n_m, e.p_n_m),
                vel_err_n_mps: diff(truth.v_n_mps, e.v_n_mps),
                nees_pos: s.nees_pos,
                nees_vel: s.nees_vel,
                nees_att: s.nees_att,
                sigma_pos_m: s.sigma_pos_m,
                sigma_vel_mps: s.sigma_vel_mps,
                sigma_att_deg: s.sigma_att_deg,
            }),
        });
    }
}

/// Whether `topic` is one of the view's derived channels (the exporter refuses a log that
/// already has them rather than write them twice).
pub fn is_derived(topic: &str) -> bool {
    topic.starts_with("/foxglove/")
}

/// A run time as Foxglove's stamp; `None` past 2106, which no run reaches.
fn timestamp(t_ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(t_ns / 1_000_000_000).ok()?;
    Timestamp::new_checked(sec, (t_ns % 1_000_000_000) as u32)
}

/// The NED position covariance (upper triangle xx, xy, xz, yy, yz, zz) as LocationFix's ENU
/// row-major 3 × 3: east is y, north x, up −z.
fn enu_covariance(c: &[f64; 6]) -> Vec<f64> {
    let [nn, ne, nd, ee, ed, dd] = *c;
    let (en, eu, nu, uu) = (ne, -ed, -nd, dd);
    vec![ee, en, eu, en, nn, nu, eu, nu, uu]
}

/// `world` (east-north-up) → `ned`: a half turn about the axis (1, 1, 0)/√2, which swaps
/// north and east and turns down into up.
fn world_to_ned(stamp: Option<Timestamp>) -> FrameTransform {
    FrameTransform {
        timestamp: stamp,
        parent_frame_id: WORLD_FRAME.to_string(),
        child_frame_id: NED_FRAME.to_string(),
        translation: Some(Vector3 { x: 0.0, y: 0.0, z: 0.0 }),
        rotation: Some(Quaternion {
            x: std::f64::consts::FRAC_1_SQRT_2,
            y: std::f64::consts::FRAC_1_SQRT_2,
            z: 0.0,
            w: 0.0,
        }),
    }
}

/// One colour per source on the map, so that the tracks can be told apart without a legend.
fn color_of(source: &str) -> Color {
    let (r, g, b) = match source {
        GPS_SOURCE => (0.6, 0.6, 0.6),
        TRUTH_SOURCE | REFERENCE_SOURCE => (0.1, 0.7, 0.2),
        "ins" => (0.9, 0.3, 0.1),
        _ => (0.1, 0.4, 0.9),
    };
    Color { r, g, b, a: 1.0 }
}

#[cfg(test)]
mod tests;
