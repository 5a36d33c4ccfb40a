//! Topic names (shared by MCAP channels and, with a run prefix, iceoryx2 services), the
//! canonical fusion rank of each sensor, and a tagged union over every contract type.

use super::*;

pub const TRUTH_STATE: &str = "/truth/state";
pub const TRUTH_IMU_ERROR: &str = "/truth/imu_error";
pub const TRUTH_BARO_ERROR: &str = "/truth/baro_error";
pub const REFERENCE_STATE: &str = "/reference/state";
pub const MOTOR_COMMAND: &str = "/cmd/motor_voltage";
pub const IMU: &str = "/sensor/imu";
pub const BARO: &str = "/sensor/baro";
pub const MAG: &str = "/sensor/mag";
pub const GPS: &str = "/sensor/gps";
pub const MOTOR_SPEED: &str = "/sensor/motor_speed";
pub const ODOMETER: &str = "/sensor/odometer";
pub const CLOCK: &str = "/clock";
/// Stepped-clock watermarks of every participant (docs/design.md, "Clocks").
pub const ACK: &str = "/ack";

pub fn estimate(filter: &str) -> String {
    format!("/estimate/{filter}")
}
pub fn innovation(filter: &str) -> String {
    format!("/innovation/{filter}")
}
pub fn health(process: &str) -> String {
    format!("/health/{process}")
}

/// Canonical fusion order among samples with the same `t_valid_ns` (docs/design.md, "Clocks").
/// The discriminant is also the bit in `Estimate::fresh_inputs` and `Innovation::source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u32)]
pub enum SensorRank {
    MotorCommand = 0,
    Imu = 1,
    MotorSpeed = 2,
    Baro = 3,
    Mag = 4,
    Gps = 5,
    Odometer = 6,
}

impl SensorRank {
    /// The sensor of an `Innovation::source` value, by name.
    pub fn name_of(source: u32) -> Option<&'static str> {
        Some(match source {
            0 => "motor_command",
            1 => "imu",
            2 => "motor_speed",
            3 => "baro",
            4 => "mag",
            5 => "gps",
            6 => "odometer",
            _ => return None,
        })
    }
}

/// The name of an `Innovation::source`: a sensor or a pseudo-measurement.
pub fn source_name(source: u32) -> &'static str {
    match source {
        AID_ZERO_VELOCITY => "zero_velocity",
        AID_ZERO_RATE => "zero_rate",
        AID_NONHOLONOMIC => "nonholonomic",
        AID_VD_VELOCITY => "vd_velocity",
        AID_VD_ATTITUDE => "vd_attitude",
        s => SensorRank::name_of(s).unwrap_or("unknown"),
    }
}

contract_constants! {
    AIDS, "Innovation.source (pseudo-measurements)", prefix = "";
    /// `Innovation::source` of the zero-velocity pseudo-measurement while landed.
    pub const AID_ZERO_VELOCITY: u32 = 100;
    /// `Innovation::source` of the zero-rate pseudo-measurement while landed.
    pub const AID_ZERO_RATE: u32 = 101;
    /// `Innovation::source` of a car's non-holonomic constraint (no sideways or vertical motion).
    pub const AID_NONHOLONOMIC: u32 = 102;
    /// `Innovation::source` of the ExVD's pseudo-measurement g_v: the strapdown's body velocity
    /// against the vehicle-dynamics block's.
    pub const AID_VD_VELOCITY: u32 = 103;
    /// `Innovation::source` of the ExVD's pseudo-measurement g_q: the strapdown's attitude
    /// against the vehicle-dynamics block's.
    pub const AID_VD_ATTITUDE: u32 = 104;
}

/// Where a run's messages go: an MCAP file, an evaluator in memory.
pub trait Sink {
    type Error;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), Self::Error>;
}

/// Any contract message, tagged by type. Filters, schedulers and recorders pass these.
// Variants differ in size (an Estimate is ~10 Imus), but they are fixed-size Copy structs:
// boxing would cost an allocation per sample on the 100 Hz path for no gain.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AnyMessage {
    Imu(Imu),
    Baro(Baro),
    Mag(Mag),
    Gps(Gps),
    MotorSpeed(MotorSpeed),
    Odometer(Odometer),
    MotorCommand(MotorCommand),
    TruthState(TruthState),
    TruthImuError(TruthImuError),
    TruthBaroError(TruthBaroError),
    ReferenceState(ReferenceState),
    Estimate(Estimate),
    Innovation(Innovation),
    Health(Health),
    Clock(Clock),
    Ack(Ack),
}

/// Applies `$body` to the message inside any variant, bound as `$m` (a `Message`).
#[macro_export]
macro_rules! with_message {
    ($any:expr, $m:ident => $body:expr) => {
        match $any {
            $crate::messages::topics::AnyMessage::Imu($m) => $body,
            $crate::messages::topics::AnyMessage::Baro($m) => $body,
            $crate::messages::topics::AnyMessage::Mag($m) => $body,
            $crate::messages::topics::AnyMessage::Gps($m) => $body,
            $crate::messages::topics::AnyMessage::MotorSpeed($m) => $body,
            $crate::messages::topics::AnyMessage::Odometer($m) => $body,
            $crate::messages::topics::AnyMessage::MotorCommand($m) => $body,
            $crate::messages::topics::AnyMessage::TruthState($m) => $body,
            $crate::messages::topics::AnyMessage::TruthImuError($m) => $body,
            $crate::messages::topics::AnyMessage::TruthBaroError($m) => $body,
            $crate::messages::topics::AnyMessage::ReferenceState($m) => $body,
            $crate::messages::topics::AnyMessage::Estimate($m) => $body,
            $crate::messages::topics::AnyMessage::Innovation($m) => $body,
            $crate::messages::topics::AnyMessage::Health($m) => $body,
            $crate::messages::topics::AnyMessage::Clock($m) => $body,
            $crate::messages::topics::AnyMessage::Ack($m) => $body,
        }
    };
}

impl AnyMessage {
    pub fn t_valid_ns(&self) -> u64 {
        with_message!(self, m => m.t_valid_ns())
    }
    pub fn seq(&self) -> u64 {
        with_message!(self, m => m.seq())
    }
    pub fn schema_name(&self) -> &'static str {
        fn name<M: Message>(_: &M) -> &'static str {
            M::SCHEMA_NAME
        }
        with_message!(self, m => name(m))
    }
    pub fn encode_cdr(&self, out: &mut Vec<u8>) {
        with_message!(self, m => m.encode_cdr(out))
    }

    /// The fusion rank of a sensor or command sample; `None` for everything else.
    pub fn sensor_rank(&self) -> Option<SensorRank> {
        Some(match self {
            AnyMessage::MotorCommand(_) => SensorRank::MotorCommand,
            AnyMessage::Imu(_) => SensorRank::Imu,
            AnyMessage::MotorSpeed(_) => SensorRank::MotorSpeed,
            AnyMessage::Baro(_) => SensorRank::Baro,
            AnyMessage::Mag(_) => SensorRank::Mag,
            AnyMessage::Gps(_) => SensorRank::Gps,
            AnyMessage::Odometer(_) => SensorRank::Odometer,
            _ => return None,
        })
    }

    /// Whether `schema_name` is one of the contract's types.
    pub fn knows_schema(schema_name: &str) -> bool {
        Self::contract_schema_text(schema_name).is_some()
    }

    /// Decodes a CDR payload by its `ros2msg` schema name.
    pub fn decode(schema_name: &str, data: &[u8]) -> Result<Self, DecodeError> {
        macro_rules! by_schema {
            ($($t:ident),+) => {
                $( if schema_name == $t::SCHEMA_NAME {
                    return Ok(AnyMessage::$t($t::decode_cdr(data)?));
                } )+
            };
        }
        by_schema!(
            Imu,
            Baro,
            Mag,
            Gps,
            MotorSpeed,
            Odometer,
            MotorCommand,
            TruthState,
            TruthImuError,
            TruthBaroError,
            ReferenceState,
            Estimate,
            Innovation,
            Health,
            Clock,
            Ack
        );
        Err(DecodeError::UnknownSchema(schema_name.to_string()))
    }
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    #[error("unknown schema `{0}` (not in contract v{CONTRACT_VERSION})")]
    UnknownSchema(String),
    #[error(transparent)]
    Cdr(#[from] CdrError),
}

macro_rules! any_from {
    ($($t:ident),+) => {
        $( impl From<$t> for AnyMessage {
            fn from(m: $t) -> Self { AnyMessage::$t(m) }
        }
        impl TryFrom<AnyMessage> for $t {
            type Error = AnyMessage;
            fn try_from(m: AnyMessage) -> Result<Self, AnyMessage> {
                match m { AnyMessage::$t(x) => Ok(x), other => Err(other) }
            }
        } )+
        impl AnyMessage {
            /// The contract's `ros2msg` definition of `schema_name`, if it has that type.
            pub fn contract_schema_text(schema_name: &str) -> Option<String> {
                $( if schema_name == $t::SCHEMA_NAME {
                    return Some($t::schema_text());
                } )+
                None
            }
        }
    };
}
any_from!(
    Imu,
    Baro,
    Mag,
    Gps,
    MotorSpeed,
    Odometer,
    MotorCommand,
    TruthState,
    TruthImuError,
    TruthBaroError,
    ReferenceState,
    Estimate,
    Innovation,
    Health,
    Clock,
    Ack
);

impl AnyMessage {
    pub fn schema_text(&self) -> String {
        fn text<M: Message>(_: &M) -> String {
            M::schema_text()
        }
        with_message!(self, m => text(m))
    }

    pub fn set_publication(&mut self, t_pub_ns: u64, seq: u64) {
        with_message!(self, m => m.set_publication(t_pub_ns, seq))
    }

    pub fn t_pub_ns(&self) -> u64 {
        with_message!(self, m => m.t_pub_ns())
    }
}
