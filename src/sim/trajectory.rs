//! `reference-flight-v1` (DESIGN §6.1, ch. 5.3 Fig. 5.4), frozen: written once as a function
//! of time over any dual number, so the reference velocity and acceleration are the exact
//! derivatives of the reference position.

use nalgebra::Vector3;
use num_dual::{Dual2_64, DualNum};

/// Time with its first and second derivative carried along.
type D = Dual2_64;

/// Demanded position (NED, m), velocity, acceleration, heading (rad) and heading rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    pub p_n: Vector3<f64>,
    pub v_n: Vector3<f64>,
    pub a_n: Vector3<f64>,
    pub yaw: f64,
    pub yaw_rate: f64,
    /// Still in the on-ground phase: motors idle, the vehicle is to stay landed.
    pub on_ground_phase: bool,
}

/// End of the on-ground phase, s.
pub const TAKEOFF_TIME_S: f64 = 25.0;

fn smoothstep(s: D) -> D {
    let s = clamp01(s);
    s * s * (D::from(3.0) - s * 2.0)
}

/// 10s³ − 15s⁴ + 6s⁵ on s ∈ [0, 1], constant outside.
fn minimum_jerk(s: D) -> D {
    let s = clamp01(s);
    let s3 = s * s * s;
    s3 * (D::from(10.0) - s * 15.0 + s * s * 6.0)
}

/// Clamps the value to [0, 1]; outside, the derivative parts are dropped (the curve is flat).
fn clamp01(s: D) -> D {
    if s.re <= 0.0 {
        D::from(0.0)
    } else if s.re >= 1.0 {
        D::from(1.0)
    } else {
        s
    }
}

/// [north, east, down, yaw] at time t.
fn reference_flight(t: D) -> [D; 4] {
    use std::f64::consts::PI;
    let down = minimum_jerk((t - 25.0) / 60.0) * -50.0;
    let north = minimum_jerk((t - 30.0) / 60.0) * 120.0;
    let window = smoothstep((t - 30.0) / 5.0) * smoothstep((t * -1.0 + 90.0) / 5.0);
    let east = if t.re < 30.0 || t.re > 90.0 {
        D::from(0.0)
    } else {
        ((t - 30.0) * (2.0 * PI / 20.0)).sin() * window * 10.0
    };
    let yaw = if t.re < 30.0 {
        D::from(0.0)
    } else {
        ((t - 30.0) * (2.0 * PI / 10.0)).sin() * smoothstep((t - 30.0) / 5.0) * 30f64.to_radians()
    };
    [north, east, down, yaw]
}

/// The reference at time `t_s`.
pub fn reference_flight_v1(t_s: f64) -> Reference {
    let out = reference_flight(Dual2_64::from_re(t_s).derivative());
    Reference {
        p_n: Vector3::new(out[0].re, out[1].re, out[2].re),
        v_n: Vector3::new(out[0].v1, out[1].v1, out[2].v1),
        a_n: Vector3::new(out[0].v2, out[1].v2, out[2].v2),
        yaw: out[3].re,
        yaw_rate: out[3].v1,
        on_ground_phase: t_s < TAKEOFF_TIME_S,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_flight_matches_its_definition() {
        let r0 = reference_flight_v1(10.0);
        assert_eq!(r0.p_n, Vector3::zeros());
        assert!(r0.on_ground_phase);
        let end = reference_flight_v1(95.0);
        assert!((end.p_n - Vector3::new(120.0, 0.0, -50.0)).norm() < 1e-9);
        // Peak northward speed of the minimum-jerk profile: 120 m · 1.875 / 60 s = 3.75 m/s.
        let mid = reference_flight_v1(60.0);
        assert!((mid.v_n.x - 3.75).abs() < 1e-9, "{}", mid.v_n.x);
        // Slalom: 10 m amplitude inside the window; heading ±30°, period 10 s.
        // sin(2π·5/20) = 1 at 35 s, where the window has just risen to 1; −1 at 45 s.
        assert!((reference_flight_v1(35.0).p_n.y - 10.0).abs() < 1e-9);
        assert!((reference_flight_v1(45.0).p_n.y + 10.0).abs() < 1e-9);
        // sin(2π·12.5/10) = 1 at 42.5 s.
        assert!((reference_flight_v1(42.5).yaw - 30f64.to_radians()).abs() < 1e-9);
    }

    #[test]
    fn derivatives_agree_with_finite_differences() {
        for t in [26.0, 33.3, 47.1, 86.2, 92.0] {
            let h = 1e-4;
            let (a, b, c) = (
                reference_flight_v1(t - h),
                reference_flight_v1(t),
                reference_flight_v1(t + h),
            );
            let v_fd = (c.p_n - a.p_n) / (2.0 * h);
            let a_fd = (c.p_n - 2.0 * b.p_n + a.p_n) / (h * h);
            assert!((v_fd - b.v_n).norm() < 1e-6, "v at {t}");
            assert!((a_fd - b.a_n).norm() < 1e-3, "a at {t}");
            assert!(((c.yaw - a.yaw) / (2.0 * h) - b.yaw_rate).abs() < 1e-6);
        }
    }
}
