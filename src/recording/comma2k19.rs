//! Import of a comma2k19 drive (docs/design.md, "Ground vehicle";
//! `tests/data/comma2k19-example1/NOTES.md`) into the project's topics: IMU, u-blox GNSS, CAN
//! speed, magnetometer and the reference pose, on one time base whose 0 is the first reference
//! fix, in the local NED frame at that fix.
//!
//! Assumptions, each stated in the import's report: the IMU, the camera and the reference's
//! body are one frame, forward-right-down (the device; its mounting in the car is left to the
//! filters); the accelerometer's and the gyroscope's samples share their times; the u-blox
//! altitude is taken as ellipsoidal height; GNSS fixes are stamped with the data set's arrival
//! time `t` (docs/design.md, "Ground vehicle"), the UTC column is not used; no lever arm is
//! applied (the reference is the camera's, the fixes the antenna's: ≈ 1.45 m apart on this
//! drive).

use super::drive::{
    car_sensors, write_drive, DriveMessages, DriveSource, ImportReport, LatencyCalibration, WriteDriveError,
};
use crate::messages::topics::{self, AnyMessage};
use crate::messages::*;
use crate::models::geodesy::{ecef_to_geodetic, ecef_to_ned_rotation, Geodetic, LocalFrame};
use crate::models::rotation::to_wxyz;
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ImportError {
    #[error("{path}: {reason}")]
    Input { path: PathBuf, reason: String },
    #[error("{0}")]
    Mismatch(String),
    #[error(transparent)]
    Write(#[from] WriteDriveError),
}

/// A NumPy `.npy` array of little-endian float64 (the data set's only kind).
#[derive(Debug, Clone, PartialEq)]
pub struct Npy {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl Npy {
    /// Rows of a 1-D or 2-D array (a 1-D array has rows of one).
    pub fn rows(&self) -> usize {
        self.shape.first().copied().unwrap_or(0)
    }

    pub fn cols(&self) -> usize {
        self.shape.get(1).copied().unwrap_or(1)
    }

    pub fn row(&self, i: usize) -> &[f64] {
        let c = self.cols();
        &self.data[i * c..(i + 1) * c]
    }
}

/// Reads an NPY v1–v3 file of `<f8` (C order, or Fortran order up to 2-D); anything else is
/// refused with what and where.
pub fn read_npy(path: &Path) -> Result<Npy, ImportError> {
    let fail = |reason: String| ImportError::Input {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| fail(format!("cannot read: {e}")))?;
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(fail("not a NumPy .npy file (no \\x93NUMPY magic)".into()));
    }
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(fail(format!("NPY format version {v} is not supported"))),
    };
    let header = bytes
        .get(start..start + header_len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| fail("header cut short or not text".into()))?;
    if !header.contains("'descr': '<f8'") {
        return Err(fail(format!("dtype is not little-endian float64: {}", header.trim())));
    }
    let fortran = header.contains("'fortran_order': True");
    let shape_text = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .map(|s| s.trim().trim_start_matches('('))
        .ok_or_else(|| fail(format!("no shape in header {}", header.trim())))?;
    let shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| fail(format!("bad shape `{shape_text}`")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let body = &bytes[start + header_len..];
    // A damaged header may claim any shape: its size is checked, never trusted.
    let needed = shape.iter().try_fold(8usize, |n, &d| n.checked_mul(d));
    if needed != Some(body.len()) {
        return Err(fail(format!(
            "shape {shape:?} does not match the {} bytes of data (truncated or damaged)",
            body.len()
        )));
    }
    let stored: Vec<f64> = body
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    let data = match (fortran, shape.as_slice()) {
        // Column-major 2-D (how this data set stores its arrays): into rows.
        (true, &[rows, cols]) => (0..rows * cols).map(|k| stored[(k % cols) * rows + k / cols]).collect(),
        (true, s) if s.len() > 2 => {
            return Err(fail(format!("Fortran-ordered {}-D arrays are not supported", s.len())))
        }
        _ => stored,
    };
    Ok(Npy { shape, data })
}

pub const ASSUMPTIONS: [&str; 5] = [
    "IMU, camera and reference body are one forward-right-down frame (the device); its mounting in the car is not removed",
    "accelerometer and gyroscope samples share their times",
    "u-blox altitude is ellipsoidal height",
    "GNSS fixes are stamped with their arrival time t; the UTC column is not used",
    "no lever arm applied: the reference is the camera's position, the fixes the antenna's",
];

/// A stream of the data set: `t` and `value` with `cols` columns, on one row count.
struct Stream {
    t: Npy,
    value: Npy,
}

fn stream(dir: &Path, rel: &str, cols: usize) -> Result<Stream, ImportError> {
    let t = read_npy(&dir.join(rel).join("t"))?;
    let value = read_npy(&dir.join(rel).join("value"))?;
    if value.rows() != t.rows() || value.cols() != cols {
        return Err(ImportError::Mismatch(format!(
            "{rel}: {} times but value has shape {:?} (expected {}×{cols})",
            t.rows(),
            value.shape,
            t.rows()
        )));
    }
    Ok(Stream { t, value })
}

fn array(dir: &Path, rel: &str, cols: usize, rows: usize) -> Result<Npy, ImportError> {
    let a = read_npy(&dir.join(rel))?;
    if a.rows() != rows || a.cols() != cols {
        return Err(ImportError::Mismatch(format!(
            "{rel}: shape {:?}, expected {rows}×{cols} (one row per reference frame)",
            a.shape
        )));
    }
    Ok(a)
}

fn v3(r: &[f64]) -> [f64; 3] {
    [r[0], r[1], r[2]]
}

/// Converts the drive in `dir` to `out`.
pub fn import(dir: &Path, out: &Path) -> Result<ImportReport, ImportError> {
    let accel = stream(dir, "processed_log/IMU/accelerometer", 3)?;
    let gyro = stream(dir, "processed_log/IMU/gyro", 3)?;
    let mag = stream(dir, "processed_log/IMU/magnetometer", 3)?;
    let gnss = stream(dir, "processed_log/GNSS/live_gnss_ublox", 6)?;
    let speed = stream(dir, "processed_log/CAN/speed", 1)?;
    let wheels = stream(dir, "processed_log/CAN/wheel_speed", 4)?;
    let frame_t = read_npy(&dir.join("global_pose/frame_times"))?;
    let n_ref = frame_t.rows();
    let positions = array(dir, "global_pose/frame_positions", 3, n_ref)?;
    let velocities = array(dir, "global_pose/frame_velocities", 3, n_ref)?;
    let orientations = array(dir, "global_pose/frame_orientations", 4, n_ref)?;
    if accel.t != gyro.t {
        return Err(ImportError::Mismatch(
            "processed_log/IMU: accelerometer and gyroscope times differ (they are fused as one sample)".into(),
        ));
    }
    let wheels_match = wheels.t == speed.t;
    if n_ref == 0 {
        return Err(ImportError::Mismatch(
            "global_pose/frame_times: no reference fix".into(),
        ));
    }

    // Time 0 and the NED origin: the first reference fix.
    let t0 = frame_t.data[0];
    let origin = ecef_to_geodetic(&Vector3::from(v3(positions.row(0))));
    let frame = LocalFrame::new(origin);
    let r_ne: Matrix3<f64> = ecef_to_ned_rotation(origin.lat_rad, origin.lon_rad);
    let to_ns = |t: f64| -> Option<u64> { (t >= t0 && t.is_finite()).then(|| ((t - t0) * 1e9).round() as u64) };

    let mut drive = DriveMessages::default();
    let mut push = |topic: &'static str, t: f64, make: &dyn Fn(u64) -> AnyMessage| drive.push(topic, to_ns(t), make);
    for i in 0..n_ref {
        let p = frame.to_ned(&ecef_to_geodetic(&Vector3::from(v3(positions.row(i)))));
        let v = r_ne * Vector3::from(v3(velocities.row(i)));
        let o = orientations.row(i);
        let c_ec = UnitQuaternion::from_quaternion(Quaternion::new(o[0], o[1], o[2], o[3]));
        let c_nb = Rotation3::from_matrix_unchecked(r_ne * c_ec.to_rotation_matrix().into_inner());
        let q = to_wxyz(&UnitQuaternion::from_rotation_matrix(&c_nb));
        push(topics::REFERENCE_STATE, frame_t.data[i], &|ns| {
            AnyMessage::ReferenceState(ReferenceState {
                t_valid_ns: ns,
                p_n_m: p.into(),
                v_n_mps: v.into(),
                q_nb: q,
                std_p_n_m: [f64::NAN; 3],
                frame: REFERENCE_FRAME_LOCAL_NED,
                ..Default::default()
            })
        });
    }
    for i in 0..accel.t.rows() {
        let (a, w) = (v3(accel.value.row(i)), v3(gyro.value.row(i)));
        push(topics::IMU, accel.t.data[i], &|ns| {
            AnyMessage::Imu(Imu {
                t_valid_ns: ns,
                accel_b_mps2: a,
                gyro_b_radps: w,
                ..Default::default()
            })
        });
    }
    for i in 0..mag.t.rows() {
        let m = v3(mag.value.row(i));
        push(topics::MAG, mag.t.data[i], &|ns| {
            AnyMessage::Mag(Mag {
                t_valid_ns: ns,
                field_b: m,
                unit: MAG_UNIT_MICROTESLA,
                ..Default::default()
            })
        });
    }
    for i in 0..gnss.t.rows() {
        let g = gnss.value.row(i);
        let (lat, lon, speed_mps, alt, bearing) = (g[0], g[1], g[2], g[4], g[5]);
        push(topics::GPS, gnss.t.data[i], &|ns| {
            AnyMessage::Gps(Gps {
                t_valid_ns: ns,
                lat_deg: lat,
                lon_deg: lon,
                height_m: alt,
                vel_n_mps: [f64::NAN; 3],
                speed_mps,
                course_deg: bearing,
                std_horizontal_m: f64::NAN,
                std_vertical_m: f64::NAN,
                std_velocity_mps: f64::NAN,
                fix_type: GPS_FIX_3D,
                flags: GPS_FLAG_SPEED_COURSE | GPS_FLAG_HEIGHT,
                ..Default::default()
            })
        });
    }
    for i in 0..speed.t.rows() {
        let s = speed.value.data[i];
        let w = if wheels_match {
            let r = wheels.value.row(i);
            [r[0], r[1], r[2], r[3]]
        } else {
            [f64::NAN; 4]
        };
        push(topics::ODOMETER, speed.t.data[i], &|ns| {
            AnyMessage::Odometer(Odometer {
                t_valid_ns: ns,
                speed_mps: s,
                wheel_speed_mps: w,
                ..Default::default()
            })
        });
    }
    let odometer: Vec<(f64, f64)> = (0..speed.t.rows())
        .map(|i| (speed.t.data[i], speed.value.data[i]))
        .collect();
    let rows = 0..gnss.t.rows();
    let fixes: Vec<(f64, f64, f64)> = rows
        .clone()
        .map(|i| {
            let g = gnss.value.row(i);
            let p = frame.to_ned(&Geodetic::from_degrees(g[0], g[1], g[4]));
            (gnss.t.data[i], p.x, p.y)
        })
        .collect();
    let speeds: Vec<(f64, f64)> = rows.map(|i| (gnss.t.data[i], gnss.value.row(i)[2])).collect();
    let latency = LatencyCalibration::measure(&odometer, &fixes, &speeds);
    let source = DriveSource {
        name: "comma2k19-example1",
        command_line: format!("fsvd import comma2k19 {} --out {}", dir.display(), out.display()),
        origin,
        sensors: car_sensors(&latency),
    };
    let written = write_drive(out, source, drive)?;
    Ok(ImportReport {
        written,
        time_zero: "the first reference fix".to_string(),
        origin,
        sources: [
            (topics::IMU, "processed_log/IMU/accelerometer, gyro"),
            (topics::MAG, "processed_log/IMU/magnetometer"),
            (topics::GPS, "processed_log/GNSS/live_gnss_ublox"),
            (topics::ODOMETER, "processed_log/CAN/speed, wheel_speed"),
            (topics::REFERENCE_STATE, "global_pose"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect(),
        assumptions: ASSUMPTIONS.iter().map(|a| a.to_string()).collect(),
        missing: vec![
            "GNSS velocity vector and accuracy: the u-blox log has speed and course only, the sensor priors give the σ"
                .to_string(),
        ],
        unused: BTreeMap::new(),
        latency,
    })
}
