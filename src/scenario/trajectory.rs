//! The scenarios' demanded trajectories, frozen, as their files under `config/scenarios/`
//! describe them: `reference-flight-v1` (ch. 5.3, Fig. 5.4) and `takeoff-landing-v1`. Each is
//! written once as a function of time over any dual number, so the reference velocity and
//! acceleration are the exact derivatives of the reference position.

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

/// `reference-flight-v1` at time `t_s`.
pub fn reference_flight_v1(t_s: f64) -> Reference {
    reference_of(reference_flight, t_s, t_s < TAKEOFF_TIME_S)
}

/// `trajectory`'s [north, east, down, yaw] at `t_s` with their exact first derivatives (and
/// the position's second).
fn reference_of(trajectory: fn(D) -> [D; 4], t_s: f64, on_ground_phase: bool) -> Reference {
    let out = trajectory(Dual2_64::from_re(t_s).derivative());
    Reference {
        p_n: Vector3::new(out[0].re, out[1].re, out[2].re),
        v_n: Vector3::new(out[0].v1, out[1].v1, out[2].v1),
        a_n: Vector3::new(out[0].v2, out[1].v2, out[2].v2),
        yaw: out[3].re,
        yaw_rate: out[3].v1,
        on_ground_phase,
    }
}

/// `takeoff-landing-v1`'s cruise height, m, and side of its square box, m.
pub const TAKEOFF_LANDING_HEIGHT_M: f64 = 10.0;
pub const TAKEOFF_LANDING_BOX_M: f64 = 20.0;
/// Duration of each of the box's four legs, s (≈ 3 m/s mean).
pub const TAKEOFF_LANDING_LEG_S: f64 = 20.0 / 3.0;
/// `takeoff-landing-v1`'s ground phases [start, end), s: the vehicle is to stand landed with
/// its motors at idle. The last lasts to the scenario's end.
pub const TAKEOFF_LANDING_GROUND_PHASES_S: [[f64; 2]; 3] = [[0.0, 10.0], [70.0, 80.0], [120.0, f64::INFINITY]];

/// A min-jerk move by `distance` over [start, start + duration], flat outside it.
fn move_by(t: D, start: f64, duration: f64, distance: f64) -> D {
    minimum_jerk((t - start) / duration) * distance
}

/// [north, east, down, yaw] of `takeoff-landing-v1` at time t: up to 10 m at 10–20 s, the box
/// north, east, south, west from 20 s, down at 50–70 s; up again at 80–90 s, down at 100–120 s.
fn takeoff_landing(t: D) -> [D; 4] {
    let (h, side, leg) = (TAKEOFF_LANDING_HEIGHT_M, TAKEOFF_LANDING_BOX_M, TAKEOFF_LANDING_LEG_S);
    let box_start = 20.0;
    let north = move_by(t, box_start, leg, side) + move_by(t, box_start + 2.0 * leg, leg, -side);
    let east = move_by(t, box_start + leg, leg, side) + move_by(t, box_start + 3.0 * leg, leg, -side);
    let down = move_by(t, 10.0, 10.0, -h)
        + move_by(t, 50.0, 20.0, h)
        + move_by(t, 80.0, 10.0, -h)
        + move_by(t, 100.0, 20.0, h);
    [north, east, down, D::from(0.0)]
}

/// `takeoff-landing-v1` at time `t_s`.
pub fn takeoff_landing_v1(t_s: f64) -> Reference {
    let on_ground = TAKEOFF_LANDING_GROUND_PHASES_S
        .iter()
        .any(|[start, end]| (*start..*end).contains(&t_s));
    reference_of(takeoff_landing, t_s, on_ground)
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

    #[test]
    fn takeoff_landing_matches_its_definition() {
        let at = |t: f64| takeoff_landing_v1(t).p_n;
        let close = |t: f64, expected: [f64; 3]| {
            let d = (at(t) - Vector3::from(expected)).norm();
            assert!(d < 1e-9, "at {t} s: {:?}, expected {expected:?}", at(t));
        };
        let leg = TAKEOFF_LANDING_LEG_S;
        for (t, p) in [
            (0.0, [0.0, 0.0, 0.0]),
            (10.0, [0.0, 0.0, 0.0]),
            (15.0, [0.0, 0.0, -5.0]),
            (20.0, [0.0, 0.0, -10.0]),
            (20.0 + leg, [20.0, 0.0, -10.0]),
            (20.0 + 2.0 * leg, [20.0, 20.0, -10.0]),
            (20.0 + 3.0 * leg, [0.0, 20.0, -10.0]),
            (20.0 + 4.0 * leg, [0.0, 0.0, -10.0]),
            (48.0, [0.0, 0.0, -10.0]),
            (50.0, [0.0, 0.0, -10.0]),
            (60.0, [0.0, 0.0, -5.0]),
            (70.0, [0.0, 0.0, 0.0]),
            (75.0, [0.0, 0.0, 0.0]),
            (90.0, [0.0, 0.0, -10.0]),
            (95.0, [0.0, 0.0, -10.0]),
            (100.0, [0.0, 0.0, -10.0]),
            (120.0, [0.0, 0.0, 0.0]),
            (130.0, [0.0, 0.0, 0.0]),
        ] {
            close(t, p);
        }
        // The box's legs at their middle: the min-jerk peak speed, 20 m · 1.875 / (20/3 s) = 5.625 m/s.
        let mid_north = takeoff_landing_v1(20.0 + 0.5 * leg);
        assert!(
            (mid_north.v_n - Vector3::new(5.625, 0.0, 0.0)).norm() < 1e-9,
            "{}",
            mid_north.v_n
        );
        let mid_west = takeoff_landing_v1(20.0 + 3.5 * leg);
        assert!(
            (mid_west.v_n - Vector3::new(0.0, -5.625, 0.0)).norm() < 1e-9,
            "{}",
            mid_west.v_n
        );
        // Touching down at rest: no demanded speed at 70 s and 120 s.
        for t in [70.0, 120.0] {
            assert!(takeoff_landing_v1(t).v_n.norm() < 1e-12, "moving at {t} s");
        }
        for t in [0.0, 5.0, 12.0, 33.0, 47.0, 61.0, 85.0, 110.0, 125.0] {
            let r = takeoff_landing_v1(t);
            assert_eq!((r.yaw, r.yaw_rate), (0.0, 0.0), "heading held at {t} s");
        }
    }

    #[test]
    fn takeoff_landing_stands_on_the_ground_only_in_its_ground_phases() {
        for (t, landed) in [
            (0.0, true),
            (9.99, true),
            (10.0, false),
            (45.0, false),
            (69.99, false),
            (70.0, true),
            (79.99, true),
            (80.0, false),
            (119.99, false),
            (120.0, true),
            (130.0, true),
        ] {
            assert_eq!(takeoff_landing_v1(t).on_ground_phase, landed, "at {t} s");
        }
    }

    #[test]
    fn takeoff_landing_derivatives_agree_with_finite_differences() {
        for t in [12.0, 17.5, 23.1, 29.0, 35.5, 44.0, 55.0, 66.6, 83.3, 104.0, 118.0] {
            let h = 1e-4;
            let (a, b, c) = (
                takeoff_landing_v1(t - h),
                takeoff_landing_v1(t),
                takeoff_landing_v1(t + h),
            );
            let v_fd = (c.p_n - a.p_n) / (2.0 * h);
            let a_fd = (c.p_n - 2.0 * b.p_n + a.p_n) / (h * h);
            assert!((v_fd - b.v_n).norm() < 1e-6, "v at {t}: {} against {}", b.v_n, v_fd);
            assert!((a_fd - b.a_n).norm() < 1e-3, "a at {t}: {} against {}", b.a_n, a_fd);
        }
    }
}
