//! The ROS 2 standard messages the import reads, as serde types decoded by the `cdr` crate
//! (OMG CDR, the encoding ROS 2 bags store): each struct lists its message's fields in the
//! order of its `.msg` definition, which is all CDR needs.

use serde::Deserialize;

/// A CDR `string`, read as the sequence of its bytes — the same bytes on the wire (a u32
/// length, then the bytes with their terminating NUL). Through serde's sequence the length
/// is not trusted for an allocation: `cdr` reads a `String` by allocating the length it reads
/// first, which a damaged message can make 4 GB.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(from = "Vec<u8>")]
pub struct RosString(pub String);

impl From<Vec<u8>> for RosString {
    fn from(mut bytes: Vec<u8>) -> Self {
        if bytes.last() == Some(&0) {
            bytes.pop();
        }
        Self(String::from_utf8_lossy(&bytes).into_owned())
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the clock's epoch; `None` for the unset stamp 0 or a negative one.
    pub fn ns(&self) -> Option<i64> {
        let ns = i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec);
        (ns > 0).then_some(ns)
    }
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: RosString,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Vector3 {
    pub fn array(&self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

/// `geometry_msgs/Quaternion`: x, y, z, w (the Hamilton convention, w last on the wire).
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// A 6×6 covariance (`float64[36]`). serde reads fixed arrays only up to 32 elements, and
/// a CDR fixed array is its elements with no length, so two halves of 18 read the same bytes.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Covariance6 {
    first: [f64; 18],
    second: [f64; 18],
}

impl Covariance6 {
    /// Element (row, column), each 0–5.
    pub fn at(&self, row: usize, col: usize) -> f64 {
        let k = row * 6 + col;
        if k < 18 {
            self.first[k]
        } else {
            self.second[k - 18]
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: [f64; 9],
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct NavSatStatus {
    pub status: i8,
    pub service: u16,
}

/// `NavSatStatus.status` below this: no fix.
pub const STATUS_FIX: i8 = 0;
/// `NavSatFix.position_covariance_type`: unknown (the covariance is not to be read).
pub const COVARIANCE_TYPE_UNKNOWN: u8 = 0;

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct NavSatFix {
    pub header: Header,
    pub status: NavSatStatus,
    pub latitude: f64,
    pub longitude: f64,
    pub altitude: f64,
    pub position_covariance: [f64; 9],
    pub position_covariance_type: u8,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Covariance6,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct TwistWithCovarianceStamped {
    pub header: Header,
    pub twist: TwistWithCovariance,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct MagneticField {
    pub header: Header,
    pub magnetic_field: Vector3,
    pub magnetic_field_covariance: [f64; 9],
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct FluidPressure {
    pub header: Header,
    pub fluid_pressure: f64,
    pub variance: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance6,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: RosString,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// Decodes one CDR message (its 4-byte encapsulation header first), bounded by its own
/// length so that nothing in it makes the decoder read or reserve more.
pub fn decode<T: serde::de::DeserializeOwned>(data: &[u8]) -> Result<T, cdr::Error> {
    cdr::deserialize_from(data, cdr::Bounded(data.len() as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bytes of `ty` the PyPI `mcap-ros2-support` writer encoded (tests/rosbag2).
    fn sample(ty: &str) -> Vec<u8> {
        let text = include_str!("../../../tests/rosbag2/cdr_samples.txt");
        let hex = text
            .lines()
            .find_map(|l| l.strip_prefix(ty)?.strip_prefix(' '))
            .unwrap_or_else(|| panic!("no sample of {ty}"));
        (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
            .collect()
    }

    #[test]
    fn an_imu_message_of_another_writer_decodes_field_by_field() {
        let m: Imu = decode(&sample("sensor_msgs/msg/Imu")).expect("decodes");
        assert_eq!(
            m.header.stamp,
            Time {
                sec: 1533198887,
                nanosec: 250_000_000
            }
        );
        assert_eq!(m.header.stamp.ns(), Some(1_533_198_887_250_000_000));
        assert_eq!(m.header.frame_id.0, "imu_link");
        assert_eq!(m.orientation.w, 1.0);
        assert_eq!(m.orientation_covariance[0], -1.0);
        assert_eq!(m.angular_velocity.array(), [0.01, -0.02, 0.5]);
        assert_eq!(m.angular_velocity_covariance[4], 1e-4);
        assert_eq!(m.linear_acceleration.array(), [0.3, -0.1, 9.81]);
        assert_eq!(m.linear_acceleration_covariance[8], 0.04);
    }

    #[test]
    fn a_fix_and_an_odometry_decode_with_their_small_fields_and_long_covariances() {
        let f: NavSatFix = decode(&sample("sensor_msgs/msg/NavSatFix")).expect("decodes");
        assert_eq!(f.header.stamp.ns(), Some(7_000_000_005));
        assert_eq!((f.status.status, f.status.service), (-1, 1));
        assert_eq!((f.latitude, f.longitude, f.altitude), (49.87, 8.65, 160.5));
        assert_eq!(f.position_covariance[4], 0.36);
        assert_eq!(f.position_covariance_type, 2);
        let o: Odometry = decode(&sample("nav_msgs/msg/Odometry")).expect("decodes");
        assert_eq!(
            (o.header.frame_id.0.as_str(), o.child_frame_id.0.as_str()),
            ("map", "base_link")
        );
        assert_eq!(o.pose.pose.position.array(), [1.0, 2.0, 3.0]);
        for k in 0..36 {
            assert_eq!(o.pose.covariance.at(k / 6, k % 6), k as f64, "element {k}");
        }
        assert_eq!(o.twist.twist.linear.x, 4.0);
        assert_eq!(o.twist.covariance.at(5, 5), 35.5);
    }

    /// A message cut short, or whose string length is garbage, is an error, not a panic or
    /// a 4 GB allocation.
    #[test]
    fn a_damaged_message_is_an_error() {
        let bytes = sample("sensor_msgs/msg/Imu");
        for cut in [0, 3, 4, 11, 40, bytes.len() - 1] {
            assert!(decode::<Imu>(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        let mut garbage = bytes.clone();
        garbage[12..16].copy_from_slice(&u32::MAX.to_le_bytes()); // frame_id's length
        assert!(decode::<Imu>(&garbage).is_err());
        assert_eq!(Time { sec: 0, nanosec: 0 }.ns(), None, "an unset stamp");
    }
}
