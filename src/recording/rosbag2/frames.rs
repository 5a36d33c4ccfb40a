//! ROS conventions (REP 103/105: world frames east-north-up, bodies forward-left-up) into
//! the contract's (local north-east-down, bodies forward-right-down).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::f64::consts::FRAC_1_SQRT_2;

/// An ENU vector in NED: north = y, east = x, down = −z.
pub fn enu_to_ned(v: [f64; 3]) -> Vector3<f64> {
    Vector3::new(v[1], v[0], -v[2])
}

/// An FLU body vector in FRD: forward stays, right = −left, down = −up.
pub fn flu_to_frd(v: [f64; 3]) -> Vector3<f64> {
    Vector3::new(v[0], -v[1], -v[2])
}

/// The rotation taking ENU vectors into NED (π about the horizontal axis halfway between
/// east and north).
fn ned_from_enu() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2, 0.0))
}

/// The rotation taking FRD vectors into FLU (π about forward).
fn flu_from_frd() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// A ROS orientation (FLU body → ENU world) as the contract's body FRD → NED:
/// q_ned_frd = q_ned_enu · q_enu_flu · q_flu_frd. `None` for a quaternion that is not finite or
/// far from unit length (a damaged or unset orientation).
pub fn orientation_ned_frd(q_enu_flu: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let [w, x, y, z] = q_enu_flu;
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
        return None;
    }
    Some(ned_from_enu() * UnitQuaternion::from_quaternion(q) * flu_from_frd())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn east_north_up_is_north_east_down_swapped_and_negated() {
        assert_eq!(enu_to_ned([1.0, 2.0, 3.0]), Vector3::new(2.0, 1.0, -3.0));
        assert_eq!(flu_to_frd([1.0, 2.0, 3.0]), Vector3::new(1.0, -2.0, -3.0));
        // The fixed rotations are the same maps.
        let v = Vector3::new(0.3, -1.7, 2.9);
        assert!((ned_from_enu() * v - enu_to_ned([v.x, v.y, v.z])).norm() < 1e-15);
        assert!((flu_from_frd() * v - flu_to_frd([v.x, v.y, v.z])).norm() < 1e-15);
    }

    /// Any body vector taken FRD → NED by the converted quaternion lands where the ROS one
    /// takes it FLU → ENU, in NED: checked numerically over attitudes and vectors.
    #[test]
    fn a_ros_orientation_rotates_the_same_vectors_in_the_contracts_frames() {
        for (roll, pitch, yaw) in [(0.0, 0.0, 0.0), (0.1, -0.3, 2.0), (-2.5, 1.2, -0.7), (3.0, 0.01, 1.2)] {
            let q_enu_flu = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
            let c = q_enu_flu.quaternion().coords; // x, y, z, w
            let q = orientation_ned_frd([c[3], c[0], c[1], c[2]]).expect("unit");
            for v_frd in [Vector3::x(), Vector3::y(), Vector3::z(), Vector3::new(0.4, -2.0, 7.5)] {
                let v_flu = flu_to_frd([v_frd.x, v_frd.y, v_frd.z]); // its own inverse
                let via_ros = enu_to_ned((q_enu_flu * v_flu).into());
                assert!((q * v_frd - via_ros).norm() < 1e-12, "{roll} {pitch} {yaw}: {v_frd}");
            }
        }
    }

    /// ROS yaw counts from east anticlockwise, NED heading from north clockwise: facing north
    /// is yaw 90° and heading 0, facing east yaw 0 and heading 90°.
    #[test]
    fn ros_yaw_and_ned_heading_count_from_different_axes() {
        let h = std::f64::consts::FRAC_PI_2;
        let q_enu_flu = UnitQuaternion::from_euler_angles(0.0, 0.0, h);
        let c = q_enu_flu.quaternion().coords;
        let (roll, pitch, yaw) = orientation_ned_frd([c[3], c[0], c[1], c[2]])
            .expect("unit")
            .euler_angles();
        assert!(roll.abs() < 1e-12 && pitch.abs() < 1e-12, "{roll} {pitch}");
        assert!(
            (yaw - 0.0).abs() < 1e-12,
            "ENU yaw 90° (facing north) is heading 0: {yaw}"
        );
        let (_, _, yaw) = orientation_ned_frd([1.0, 0.0, 0.0, 0.0]).expect("unit").euler_angles();
        assert!((yaw - h).abs() < 1e-12, "ENU yaw 0 (facing east) is heading 90°: {yaw}");
        assert!(orientation_ned_frd([0.0, 0.0, 0.0, 0.0]).is_none());
        assert!(orientation_ned_frd([f64::NAN, 0.0, 0.0, 1.0]).is_none());
    }
}
