//! The message contract: every type that crosses the bus or lands in an MCAP file.
//!
//! This module is a public contract (CONTRACT.md). A flight controller in C, C++ or Python
//! mirrors these structs byte for byte, so:
//! - every type is `#[repr(C)]`, fixed size, and carries an explicit iceoryx2 type name that
//!   includes the contract version (`fsvd/v2/Imu`): a peer built against another version is
//!   refused by iceoryx2 (`IncompatibleTypes`) instead of misreading the bytes;
//! - fields are ordered largest first (u64/f64, then u32, then u8), so the layout has no
//!   interior padding and the CDR body in the MCAP file equals the struct's bytes;
//! - units and frames are in the field names: `_n` local NED navigation frame, `_b` FRD body
//!   frame, `q_nb` Hamilton quaternion `[w, x, y, z]` rotating body vectors into NED, SI units,
//!   radians, pressure in Pa, times in u64 nanoseconds on the run's clock;
//! - every message starts with `t_valid_ns` (when its content is true), `t_pub_ns` (when it
//!   was published) and `seq` (per publisher, from 0, gap = loss).
//!
//! `tests/contract.rs` pins every size and offset against `tests/golden/contract_layout.txt`;
//! the Python and C bindings (`fsvd contract`, `bus::bindings`) are generated from the same
//! field lists and constant tables as these types, and the same test holds them to that file.

/// One named number of the contract, for the generated bindings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Constant {
    pub name: &'static str,
    pub value: u64,
    pub doc: &'static str,
}

/// The constants that belong together (one field's codes), for the generated bindings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConstantGroup {
    pub title: &'static str,
    /// Put before each name in the bindings where the Rust name is scoped by a module
    /// (`param::MASS` is `PARAM_MASS`).
    pub prefix: &'static str,
    pub items: &'static [Constant],
}

/// Defines constants and, in `$group`, the table of them that the bindings are made from, so
/// that a code cannot be added to the Rust side and missed by the Python or C side.
macro_rules! contract_constants {
    (
        $group:ident, $title:literal, prefix = $prefix:literal;
        $( $(#[doc = $doc:literal])* pub const $name:ident : $ty:ty = $value:expr; )+
    ) => {
        $( $(#[doc = $doc])* pub const $name: $ty = $value; )+

        #[doc = concat!("`", $title, "`: the table of these constants, for the generated bindings.")]
        pub const $group: $crate::messages::ConstantGroup = $crate::messages::ConstantGroup {
            title: $title,
            prefix: $prefix,
            items: &[ $( $crate::messages::Constant {
                name: stringify!($name),
                value: $name as u64,
                doc: concat!($($doc, "\n",)*),
            }, )+ ],
        };
    };
}

pub mod cdr;
pub mod topics;

use cdr::{CdrError, CdrField, CdrReader, CdrWriter, Scalar};
use iceoryx2::prelude::ZeroCopySend;

/// Version of this contract. Bumped on any change of a type's layout or meaning.
pub const CONTRACT_VERSION: u32 = 2;

/// The versions whose logs this one reads: v1 differs only in `Health` (`v1::Health`).
pub const READABLE_CONTRACT_VERSIONS: [u32; 2] = [1, 2];

/// One tick of the estimator's grid, 10 ms: every estimate and motor command is valid at a
/// multiple of it (docs/design.md, "Clocks"); the samples need not be.
pub const TICK_NS: u64 = 10_000_000;

/// One field's place in a struct, for the layout document, its pinning test and the bindings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldLayout {
    pub name: &'static str,
    pub ros2_type: String,
    pub offset: usize,
    pub size: usize,
    /// The primitive, alone or as the array's element.
    pub scalar: Scalar,
    /// The array's length; `None` for a primitive.
    pub len: Option<usize>,
    /// The field's doc comment, one line per `///` line.
    pub doc: &'static str,
}

/// What every contract type offers beyond its fields.
pub trait Message: Copy + Sized + 'static {
    /// iceoryx2 type name (also checked across processes).
    const TYPE_NAME: &'static str;
    /// `ros2msg` schema name in MCAP files.
    const SCHEMA_NAME: &'static str;
    /// The type's doc comment, for the bindings.
    const DOC: &'static str;
    fn t_valid_ns(&self) -> u64;
    fn t_pub_ns(&self) -> u64;
    fn seq(&self) -> u64;
    fn set_publication(&mut self, t_pub_ns: u64, seq: u64);
    /// The `ros2msg` schema text (one `type name` line per field).
    fn schema_text() -> String;
    fn layout() -> Vec<FieldLayout>;
    fn encode_cdr(&self, out: &mut Vec<u8>);
    fn decode_cdr(data: &[u8]) -> Result<Self, CdrError>;
}

macro_rules! contract_message {
    (
        $(#[doc = $doc:literal])*
        type_name = $type_name:literal, schema = $schema:literal;
        pub struct $name:ident {
            $( $(#[doc = $fdoc:literal])* pub $field:ident : $ty:ty, )+
        }
    ) => {
        $(#[doc = $doc])*
        #[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
        #[type_name($type_name)]
        #[repr(C)]
        pub struct $name {
            $( $(#[doc = $fdoc])* pub $field: $ty, )+
        }

        impl Message for $name {
            const TYPE_NAME: &'static str = $type_name;
            const SCHEMA_NAME: &'static str = $schema;
            const DOC: &'static str = concat!($($doc, "\n",)*);
            fn t_valid_ns(&self) -> u64 { self.t_valid_ns }
            fn t_pub_ns(&self) -> u64 { self.t_pub_ns }
            fn seq(&self) -> u64 { self.seq }
            fn set_publication(&mut self, t_pub_ns: u64, seq: u64) {
                self.t_pub_ns = t_pub_ns;
                self.seq = seq;
            }
            fn schema_text() -> String {
                let mut text = String::new();
                $(
                    text.push_str(&<$ty as CdrField>::ros2_type());
                    text.push(' ');
                    text.push_str(stringify!($field));
                    text.push('\n');
                )+
                text
            }
            fn layout() -> Vec<FieldLayout> {
                vec![$(FieldLayout {
                    name: stringify!($field),
                    ros2_type: <$ty as CdrField>::ros2_type(),
                    offset: core::mem::offset_of!($name, $field),
                    size: core::mem::size_of::<$ty>(),
                    scalar: <$ty as CdrField>::SCALAR,
                    len: <$ty as CdrField>::LEN,
                    doc: concat!($($fdoc, "\n",)*),
                },)+]
            }
            fn encode_cdr(&self, out: &mut Vec<u8>) {
                let mut w = CdrWriter::new(out);
                $( CdrField::write(&self.$field, &mut w); )+
            }
            fn decode_cdr(data: &[u8]) -> Result<Self, CdrError> {
                let mut r = CdrReader::new(data)?;
                let msg = Self { $( $field: <$ty as CdrField>::read(&mut r)?, )+ };
                r.finish()?;
                Ok(msg)
            }
        }

        impl Default for $name {
            /// Every field zero.
            fn default() -> Self {
                Self { $( $field: Default::default(), )+ }
            }
        }
    };
}

contract_message! {
    /// Inertial measurement: specific force and angular rate in the body frame (FRD).
    type_name = "fsvd/v2/Imu", schema = "fsvd_msgs/Imu";
    pub struct Imu {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Specific force (non-gravitational acceleration), body FRD, m/s². At rest ≈ [0, 0, −g].
        pub accel_b_mps2: [f64; 3],
        /// Angular rate of the body against NED, body FRD, rad/s.
        pub gyro_b_radps: [f64; 3],
    }
}

contract_message! {
    /// Static pressure from a barometer.
    type_name = "fsvd/v2/Baro", schema = "fsvd_msgs/Baro";
    pub struct Baro {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Static pressure, Pa.
        pub pressure_pa: f64,
        /// Sensor temperature, K; NaN when the sensor gives none (the emulator gives none). No
        /// filter reads it.
        pub temperature_k: f64,
    }
}

contract_constants! {
    MAG_UNITS, "Mag.unit", prefix = "";
    /// `Mag::unit`: the field is normalised to length 1.
    pub const MAG_UNIT_NORMALISED: u8 = 0;
    /// `Mag::unit`: the field is in microtesla.
    pub const MAG_UNIT_MICROTESLA: u8 = 1;
}

contract_message! {
    /// Magnetic field in the body frame (FRD).
    type_name = "fsvd/v2/Mag", schema = "fsvd_msgs/Mag";
    pub struct Mag {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Field, body FRD; normalised or µT as `unit` says.
        pub field_b: [f64; 3],
        /// `MAG_UNIT_NORMALISED` (0) or `MAG_UNIT_MICROTESLA` (1). The filters do not read it:
        /// the heading aid uses the direction only, the vector aid (full aiding) compares the
        /// field with a unit-length model, so send it normalised.
        pub unit: u8,
    }
}

contract_constants! {
    GPS_FLAGS, "Gps.flags (bits)", prefix = "";
    /// `Gps::flags` bit: `vel_n_mps` holds a measured NED velocity.
    pub const GPS_FLAG_VELOCITY: u8 = 1;
    /// `Gps::flags` bit: `speed_mps` and `course_deg` hold ground speed and course over ground.
    pub const GPS_FLAG_SPEED_COURSE: u8 = 2;
    /// `Gps::flags` bit: `height_m` is valid.
    pub const GPS_FLAG_HEIGHT: u8 = 4;
}

contract_constants! {
    GPS_FIX_TYPES, "Gps.fix_type", prefix = "";
    /// `Gps::fix_type`: no fix. The filters do not read `fix_type`: a fix without a position
    /// has NaN in `lat_deg`/`lon_deg`, which they refuse.
    pub const GPS_FIX_NONE: u8 = 0;
    /// `Gps::fix_type`: a two-dimensional fix.
    pub const GPS_FIX_2D: u8 = 2;
    /// `Gps::fix_type`: a three-dimensional fix.
    pub const GPS_FIX_3D: u8 = 3;
}

contract_message! {
    /// A GNSS fix: WGS84 geodetic position, NED velocity, their standard deviations.
    type_name = "fsvd/v2/Gps", schema = "fsvd_msgs/Gps";
    pub struct Gps {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Geodetic latitude, degrees (WGS84).
        pub lat_deg: f64,
        /// Longitude, degrees (WGS84).
        pub lon_deg: f64,
        /// Height above the WGS84 ellipsoid, m.
        pub height_m: f64,
        /// Velocity, NED, m/s (valid with `GPS_FLAG_VELOCITY`).
        pub vel_n_mps: [f64; 3],
        /// Ground speed, m/s (valid with `GPS_FLAG_SPEED_COURSE`).
        pub speed_mps: f64,
        /// Course over ground, degrees clockwise from north (valid with `GPS_FLAG_SPEED_COURSE`).
        pub course_deg: f64,
        /// One-sigma horizontal position error per axis (north, east), m; NaN if unknown.
        pub std_horizontal_m: f64,
        /// One-sigma height error, m; NaN if unknown.
        pub std_vertical_m: f64,
        /// One-sigma velocity error per axis, m/s; NaN if unknown.
        pub std_velocity_mps: f64,
        /// `GPS_FIX_*`: 0 no fix, 2 two-dimensional, 3 three-dimensional.
        pub fix_type: u8,
        /// `GPS_FLAG_*` bits.
        pub flags: u8,
        /// Satellites used; 0 if unknown.
        pub num_satellites: u8,
    }
}

contract_message! {
    /// Measured rotor speeds.
    type_name = "fsvd/v2/MotorSpeed", schema = "fsvd_msgs/MotorSpeed";
    pub struct MotorSpeed {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Rotor speeds of motors 0–3 (front, right, rear, left: the "+" layout), rad/s.
        pub omega_radps: [f64; 4],
    }
}

contract_message! {
    /// Odometer of a ground vehicle.
    type_name = "fsvd/v2/Odometer", schema = "fsvd_msgs/Odometer";
    pub struct Odometer {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Speed along the vehicle's forward axis, m/s (negative when reversing).
        pub speed_mps: f64,
        /// Wheel speeds front-left, front-right, rear-left, rear-right, m/s; NaN if absent.
        pub wheel_speed_mps: [f64; 4],
    }
}

contract_constants! {
    COMMAND_MODES, "MotorCommand.mode", prefix = "";
    /// `MotorCommand::mode`: `voltage_v` is what the motors are to get.
    pub const COMMAND_MODE_VOLTAGE: u8 = 0;
    /// `MotorCommand::mode`: `pwm` with `battery_v` is the command (ESC model, docs/design.md,
    /// "Models").
    pub const COMMAND_MODE_PWM: u8 = 1;
}

contract_message! {
    /// The flight controller's motor command. `t_valid_ns` is the start of the tick it
    /// applies to: a zero-order hold over [t_valid, t_valid + 10 ms) (docs/design.md, "Clocks").
    type_name = "fsvd/v2/MotorCommand", schema = "fsvd_msgs/MotorCommand";
    pub struct MotorCommand {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Voltages for motors 0–3 (front, right, rear, left: the "+" layout), V, held over
        /// [t_valid, t_valid + 10 ms); clamped to [0, the vehicle file's battery_v].
        pub voltage_v: [f64; 4],
        /// PWM duty 0–255 per motor (mode `COMMAND_MODE_PWM`, reserved); NaN otherwise.
        pub pwm: [f64; 4],
        /// Battery voltage, V; NaN if unknown. Not read today (the clamp is the vehicle file's).
        pub battery_v: f64,
        /// The controller's own "on the ground, motors idle" state, 1 from the start until
        /// it commands the climb and again after its land detector saw a touch-down. The INS
        /// applies zero-velocity and zero-rate aids while it is 1.
        pub landed: u8,
        /// 1 when the motors are armed (recorded, not read).
        pub armed: u8,
        /// `COMMAND_MODE_VOLTAGE` (the only one flown) or `COMMAND_MODE_PWM`.
        pub mode: u8,
    }
}

contract_message! {
    /// The simulator's true state, for evaluation and for truth feedback.
    type_name = "fsvd/v2/TruthState", schema = "fsvd_msgs/TruthState";
    pub struct TruthState {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Position, local NED about the scenario origin, m.
        pub p_n_m: [f64; 3],
        /// Velocity, NED, m/s.
        pub v_n_mps: [f64; 3],
        /// Velocity, body FRD, m/s.
        pub v_b_mps: [f64; 3],
        /// Attitude, Hamilton [w, x, y, z], body → NED.
        pub q_nb: [f64; 4],
        /// Angular rate, body FRD, rad/s.
        pub omega_b_radps: [f64; 3],
        /// Rotor speeds, rad/s.
        pub motor_omega_radps: [f64; 4],
        /// True specific force, body FRD, m/s² (ground contact included).
        pub specific_force_b_mps2: [f64; 3],
        /// Voltage applied to each motor after clamping and actuator noise, V.
        pub applied_voltage_v: [f64; 4],
        /// 1 while any foot touches the ground.
        pub on_ground: u8,
    }
}

contract_message! {
    /// The IMU emulator's true errors at its sample time (total bias: initial + drift).
    type_name = "fsvd/v2/TruthImuError", schema = "fsvd_msgs/TruthImuError";
    pub struct TruthImuError {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        pub accel_bias_b_mps2: [f64; 3],
        pub gyro_bias_b_radps: [f64; 3],
    }
}

contract_message! {
    /// The barometer emulator's true weather offset.
    type_name = "fsvd/v2/TruthBaroError", schema = "fsvd_msgs/TruthBaroError";
    pub struct TruthBaroError {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// Pressure offset added to the ISA pressure, Pa.
        pub offset_pa: f64,
    }
}

contract_constants! {
    REFERENCE_FRAMES, "ReferenceState.frame", prefix = "";
    /// `ReferenceState::frame`: position is local NED about the log's origin, attitude is of the
    /// reference's own body frame (FRD) into NED.
    pub const REFERENCE_FRAME_LOCAL_NED: u32 = 0;
}

contract_message! {
    /// A recorded drive's outside reference solution (e.g. a fused reference pose).
    type_name = "fsvd/v2/ReferenceState", schema = "fsvd_msgs/ReferenceState";
    pub struct ReferenceState {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        pub p_n_m: [f64; 3],
        pub v_n_mps: [f64; 3],
        pub q_nb: [f64; 4],
        /// One-sigma position error per NED axis, m; NaN if the reference gives none.
        pub std_p_n_m: [f64; 3],
        /// `REFERENCE_FRAME_*`.
        pub frame: u32,
    }
}

contract_constants! {
    SIZES, "array sizes", prefix = "";
    /// Number of named-parameter slots in an estimate.
    pub const MAX_PARAMETERS: usize = 8;
}

contract_constants! {
    STATUSES, "Estimate.status, Health.status", prefix = "";
    /// Estimate status: usable.
    pub const STATUS_VALID: u8 = 0;
    /// Estimate status: usable with care (an input is missing; covariance inflated).
    pub const STATUS_DEGRADED: u8 = 1;
    /// Estimate status: not to be used.
    pub const STATUS_INVALID: u8 = 2;
    /// Estimate status: the filter has not initialised yet.
    pub const STATUS_INITIALISING: u8 = 3;
}

/// Parameter ids for `Estimate::param_id` (0 = empty slot).
pub mod param {
    contract_constants! {
        PARAM_IDS, "Estimate.param_id", prefix = "PARAM_";
        /// An empty slot.
        pub const NONE: u16 = 0;
        /// Thrust coefficient C_T0, N s².
        pub const THRUST_COEFF_CT0: u16 = 1;
        /// Motor load-torque coefficient k_T, m.
        pub const TORQUE_COEFF_KT: u16 = 2;
        /// Odometer scale factor, 1.
        pub const ODOMETER_SCALE: u16 = 3;
        /// Mounting roll of the IMU against the vehicle, rad.
        pub const MOUNT_ROLL: u16 = 4;
        /// Mounting pitch, rad.
        pub const MOUNT_PITCH: u16 = 5;
        /// Mounting yaw, rad.
        pub const MOUNT_YAW: u16 = 6;
        /// Vehicle mass, kg.
        pub const MASS: u16 = 7;
        /// Drag coefficient C_w, N s²/m².
        pub const DRAG_COEFF: u16 = 8;
        /// Barometer offset, Pa.
        pub const BARO_OFFSET: u16 = 9;
        /// GNSS latency: how long a fix stamped on arrival lags the position it reports, s.
        pub const GNSS_LATENCY: u16 = 10;
        /// How long the fix's speed and course lag it, s.
        pub const GNSS_VELOCITY_LATENCY: u16 = 11;
    }

    /// The name of a parameter id, for summaries; `None` for `NONE` or an unknown id.
    pub fn name_of(id: u16) -> Option<&'static str> {
        Some(match id {
            THRUST_COEFF_CT0 => "thrust_coeff_ct0",
            TORQUE_COEFF_KT => "torque_coeff_kt",
            ODOMETER_SCALE => "odometer_scale",
            MOUNT_ROLL => "mount_roll_rad",
            MOUNT_PITCH => "mount_pitch_rad",
            MOUNT_YAW => "mount_yaw_rad",
            MASS => "mass_kg",
            DRAG_COEFF => "drag_coeff",
            BARO_OFFSET => "baro_offset_pa",
            GNSS_LATENCY => "gnss_latency_s",
            GNSS_VELOCITY_LATENCY => "gnss_velocity_latency_s",
            _ => return None,
        })
    }
}

contract_message! {
    /// A filter's navigation estimate valid at `t_valid_ns`, with its covariance.
    /// Covariance blocks are upper triangles in the order xx, xy, xz, yy, yz, zz. The attitude
    /// block is of the body-side tangent error δθ = Log(q̂⁻¹ ⊗ q), rad².
    type_name = "fsvd/v2/Estimate", schema = "fsvd_msgs/Estimate";
    pub struct Estimate {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        pub p_n_m: [f64; 3],
        pub v_n_mps: [f64; 3],
        pub v_b_mps: [f64; 3],
        pub q_nb: [f64; 4],
        /// Estimated angular rate (bias-corrected), body FRD, rad/s; NaN if not estimated.
        pub omega_b_radps: [f64; 3],
        pub accel_bias_b_mps2: [f64; 3],
        pub gyro_bias_b_radps: [f64; 3],
        /// Estimated rotor speeds, rad/s; NaN if not estimated.
        pub motor_omega_radps: [f64; 4],
        pub cov_p_n: [f64; 6],
        pub cov_v_n: [f64; 6],
        pub cov_att: [f64; 6],
        pub var_v_b: [f64; 3],
        pub var_accel_bias: [f64; 3],
        pub var_gyro_bias: [f64; 3],
        pub var_omega_b: [f64; 3],
        pub var_motor_omega: [f64; 4],
        pub param_value: [f64; 8],
        pub param_var: [f64; 8],
        /// Measurements fused since the filter started.
        pub fused_count: u32,
        /// Measurements refused by the filter since it started (late samples not included:
        /// they never reach it).
        pub rejected_count: u32,
        /// Bit (1 << `SOURCE_*`) per input whose latest sample is at most 0.5 s older than
        /// this estimate.
        pub fresh_inputs: u32,
        /// `PARAM_*` id per slot, 0 = empty.
        pub param_id: [u16; 8],
        /// `STATUS_*` (CONTRACT.md, "Status").
        pub status: u8,
        /// FSVD: 1 while its model vehicle stands on a foot; INS: the last command's `landed`.
        pub landed: u8,
    }
}

contract_constants! {
    VERDICTS, "Innovation.verdict", prefix = "";
    /// `Innovation::verdict`: fused.
    pub const VERDICT_FUSED: u8 = 0;
    /// Rejected: the χ² test ratio exceeded the gate.
    pub const VERDICT_REJECTED_GATE: u8 = 1;
    /// Rejected: the measurement held a NaN or infinity.
    pub const VERDICT_REJECTED_NOT_FINITE: u8 = 2;
    /// Rejected: older than what the filter had already fused.
    pub const VERDICT_REJECTED_LATE: u8 = 3;
    /// Rejected: the innovation covariance was not positive definite.
    pub const VERDICT_REJECTED_BAD_VARIANCE: u8 = 4;
    /// Not fused: the filter was not initialised.
    pub const VERDICT_NOT_INITIALISED: u8 = 5;
}

contract_message! {
    /// One fusion of one measurement, as PX4's `estimator_aid_src_*`.
    type_name = "fsvd/v2/Innovation", schema = "fsvd_msgs/Innovation";
    pub struct Innovation {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        /// `seq` of the sample this fusion used.
        pub sample_seq: u64,
        /// Observation (up to 3 components; unused components NaN).
        pub observation: [f64; 3],
        /// Innovation z − h(x̂) (unused components NaN).
        pub innovation: [f64; 3],
        /// Diagonal of the innovation covariance S (unused components NaN).
        pub innovation_var: [f64; 3],
        /// Normalised innovation squared over the gate threshold; > 1 means rejected by the gate.
        pub test_ratio: f64,
        /// `topics::SensorRank` of the source, or an aid id ≥ 100 (`topics::AID_*`).
        pub source: u32,
        /// Number of used components, 1–3.
        pub dim: u8,
        /// `VERDICT_*`.
        pub verdict: u8,
    }
}

contract_message! {
    /// Process health, published by every process on `/health/<process>` at 1 Hz.
    /// The per-input arrays are indexed by `SOURCE_*` (0 motor command … 6 odometer; 7 unused).
    type_name = "fsvd/v2/Health", schema = "fsvd_msgs/Health";
    pub struct Health {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        pub ticks: u64,
        pub deadline_missed: u64,
        pub missed_late_wake: u64,
        pub missed_long_compute: u64,
        pub missed_late_input: u64,
        pub overruns: u64,
        pub skipped_ticks: u64,
        pub wake_late_p50_ns: u64,
        pub wake_late_p99_ns: u64,
        pub wake_late_max_ns: u64,
        pub compute_p99_ns: u64,
        pub compute_max_ns: u64,
        pub input_timeouts: u64,
        /// Samples valid at or before a tick already fused (the past): not fused.
        pub late_samples: u64,
        /// Every sample refused: the sum of the `rejected_*` counts below.
        pub rejected_samples: u64,
        pub drops: u64,
        pub sequence_gaps: u64,
        /// Wall clock: stamped beyond `--future-horizon-ms` ahead of the run's time.
        pub rejected_future: u64,
        /// A sequence number its publisher had already sent (a copy).
        pub rejected_duplicate: u64,
        /// A sequence number its publisher had passed without sending it (out of order).
        pub rejected_out_of_order: u64,
        /// Wall clock: from a publisher flooding the input beyond its rate.
        pub rejected_flood: u64,
        /// Refused by the filter: the sample held a NaN or infinity (`VERDICT_REJECTED_NOT_FINITE`).
        pub rejected_not_finite: u64,
        /// Refused by the filter's χ² gate (`VERDICT_REJECTED_GATE`).
        pub rejected_gate: u64,
        /// Refused by the filter: innovation covariance not positive definite.
        pub rejected_bad_variance: u64,
        /// Wall-clock estimators: from the receipt of the last input due at t_k to the
        /// estimate's publication, percentiles over the run so far.
        pub input_to_estimate_p50_ns: u64,
        pub input_to_estimate_p99_ns: u64,
        pub input_to_estimate_max_ns: u64,
        /// `rejected_duplicate` per input.
        pub duplicate_by_input: [u64; 8],
        /// `rejected_out_of_order` per input.
        pub out_of_order_by_input: [u64; 8],
        /// `rejected_flood` per input.
        pub flood_by_input: [u64; 8],
        pub pid: u32,
        pub contract_version: u32,
        /// `STATUS_*` of the process's output: an estimator's is its latest estimate's; the
        /// other processes publish no status of their own and say valid.
        pub status: u8,
    }
}

impl Health {
    /// The refusals by reason, named as summaries and `fsvd inspect` name them; they sum to
    /// `rejected_samples` (`late_samples` is counted apart).
    pub fn rejected_by_reason(&self) -> [(&'static str, u64); 7] {
        [
            ("future", self.rejected_future),
            ("duplicate", self.rejected_duplicate),
            ("out_of_order", self.rejected_out_of_order),
            ("flood", self.rejected_flood),
            ("not_finite", self.rejected_not_finite),
            ("gate", self.rejected_gate),
            ("bad_variance", self.rejected_bad_variance),
        ]
    }
}

/// The types of earlier contract versions that stored logs hold, read and converted to this
/// version's: only those whose layout changed.
pub mod v1 {
    use super::*;

    contract_message! {
        /// Contract v1's Health (176 bytes): no per-reason counts, no input-to-estimate times.
        type_name = "fsvd/v1/Health", schema = "fsvd_msgs/Health";
        pub struct Health {
            pub t_valid_ns: u64,
            pub t_pub_ns: u64,
            pub seq: u64,
            pub ticks: u64,
            pub deadline_missed: u64,
            pub missed_late_wake: u64,
            pub missed_long_compute: u64,
            pub missed_late_input: u64,
            pub overruns: u64,
            pub skipped_ticks: u64,
            pub wake_late_p50_ns: u64,
            pub wake_late_p99_ns: u64,
            pub wake_late_max_ns: u64,
            pub compute_p99_ns: u64,
            pub compute_max_ns: u64,
            pub input_timeouts: u64,
            pub late_samples: u64,
            pub rejected_samples: u64,
            pub drops: u64,
            pub sequence_gaps: u64,
            pub pid: u32,
            pub contract_version: u32,
            pub status: u8,
        }
    }

    impl From<Health> for super::Health {
        /// What v1 counted, in the same fields; the counts it did not keep stay 0, and
        /// `contract_version` keeps saying 1.
        fn from(h: Health) -> Self {
            Self {
                t_valid_ns: h.t_valid_ns,
                t_pub_ns: h.t_pub_ns,
                seq: h.seq,
                ticks: h.ticks,
                deadline_missed: h.deadline_missed,
                missed_late_wake: h.missed_late_wake,
                missed_long_compute: h.missed_long_compute,
                missed_late_input: h.missed_late_input,
                overruns: h.overruns,
                skipped_ticks: h.skipped_ticks,
                wake_late_p50_ns: h.wake_late_p50_ns,
                wake_late_p99_ns: h.wake_late_p99_ns,
                wake_late_max_ns: h.wake_late_max_ns,
                compute_p99_ns: h.compute_p99_ns,
                compute_max_ns: h.compute_max_ns,
                input_timeouts: h.input_timeouts,
                late_samples: h.late_samples,
                rejected_samples: h.rejected_samples,
                drops: h.drops,
                sequence_gaps: h.sequence_gaps,
                pid: h.pid,
                contract_version: h.contract_version,
                status: h.status,
                ..Default::default()
            }
        }
    }
}

contract_constants! {
    CLOCK_MODES, "Clock.mode", prefix = "";
    /// `Clock::mode`: CLOCK_MONOTONIC.
    pub const CLOCK_MODE_WALL: u8 = 0;
    /// `Clock::mode`: lockstep.
    pub const CLOCK_MODE_STEPPED: u8 = 1;
    /// `Clock::mode`: the replayer's clock at `speed ×` real time.
    pub const CLOCK_MODE_SCALED: u8 = 2;
}

contract_message! {
    /// Tick k of the run's clock: every sample valid in (t_{k−1}, t_k] has been published.
    type_name = "fsvd/v2/Clock", schema = "fsvd_msgs/Clock";
    pub struct Clock {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        pub tick: u64,
        /// Replay speed factor (1 for live runs).
        pub speed: f64,
        /// `CLOCK_MODE_*`.
        pub mode: u8,
    }
}

contract_message! {
    /// A participant's watermark in stepped mode: done with everything valid up to `watermark_ns`.
    type_name = "fsvd/v2/Ack", schema = "fsvd_msgs/Ack";
    pub struct Ack {
        pub t_valid_ns: u64,
        pub t_pub_ns: u64,
        pub seq: u64,
        pub watermark_ns: u64,
        pub pid: u32,
        /// Index of the participant in the run's participant list.
        pub participant: u32,
    }
}

/// One contract type's layout and description, for documents, bindings and tests.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeLayout {
    pub type_name: &'static str,
    pub schema: &'static str,
    pub size: usize,
    /// Its alignment: iceoryx2 compares it across processes, as it does the size.
    pub align: usize,
    pub doc: &'static str,
    pub fields: Vec<FieldLayout>,
}

/// Every contract type, for documents, bindings and tests that walk them all.
pub fn all_layouts() -> Vec<TypeLayout> {
    fn entry<M: Message>() -> TypeLayout {
        TypeLayout {
            type_name: M::TYPE_NAME,
            schema: M::SCHEMA_NAME,
            size: core::mem::size_of::<M>(),
            align: core::mem::align_of::<M>(),
            doc: M::DOC,
            fields: M::layout(),
        }
    }
    vec![
        entry::<Imu>(),
        entry::<Baro>(),
        entry::<Mag>(),
        entry::<Gps>(),
        entry::<MotorSpeed>(),
        entry::<Odometer>(),
        entry::<MotorCommand>(),
        entry::<TruthState>(),
        entry::<TruthImuError>(),
        entry::<TruthBaroError>(),
        entry::<ReferenceState>(),
        entry::<Estimate>(),
        entry::<Innovation>(),
        entry::<Health>(),
        entry::<Clock>(),
        entry::<Ack>(),
    ]
}

/// A human-readable dump of every type's layout: the pinned contract document.
pub fn layout_document() -> String {
    let mut doc = format!("# fsvd message contract v{CONTRACT_VERSION}: sizes and offsets in bytes\n");
    for t in all_layouts() {
        doc.push_str(&format!("\n{} ({}) size {}\n", t.type_name, t.schema, t.size));
        for f in t.fields {
            doc.push_str(&format!(
                "  {:>4} {:>3} {:<12} {}\n",
                f.offset, f.size, f.ros2_type, f.name
            ));
        }
    }
    doc
}
