//! Physical facts about the truth model that a wrong sign or unit would break (docs/design.md,
//! "Models").

use fsvd::config::VehicleConfig;
use fsvd::models::geodesy::normal_gravity;
use fsvd::models::quadrotor::QuadrotorParams;
use fsvd::models::rotation::dcm_nb;
use fsvd::sim::truth::{BodyState, TruthSimulator};
use nalgebra::{Quaternion, Vector3, Vector4};

fn gravity() -> f64 {
    normal_gravity(49.861f64.to_radians(), 160.0)
}

fn airborne() -> VehicleConfig {
    let mut v = VehicleConfig::default();
    v.ground.enabled = false;
    v
}

fn at_rest(motor: f64, z: f64) -> BodyState {
    BodyState {
        p_n: Vector3::new(0.0, 0.0, z),
        v_b: Vector3::zeros(),
        q_nb: Quaternion::identity(),
        omega_b: Vector3::zeros(),
        motor_omega: Vector4::repeat(motor),
    }
}

fn run(sim: &mut TruthSimulator, voltage: [f64; 4], seconds: f64) {
    for _ in 0..(seconds * 100.0).round() as usize {
        sim.step_tick(&voltage);
    }
}

#[test]
fn hover_needs_487_rad_s_and_7_1_v_and_holds_still() {
    let params = QuadrotorParams::from_config(&VehicleConfig::default());
    let (omega, voltage) = params.hover(gravity());
    assert!((omega - 487.0).abs() < 1.5, "hover speed {omega}");
    assert!((voltage - 7.1).abs() < 0.05, "hover voltage {voltage}");
    let mut sim = TruthSimulator::from_state(&airborne(), gravity(), at_rest(omega, -10.0), 0.0, 1);
    run(&mut sim, [voltage; 4], 5.0);
    let s = sim.state();
    assert!(s.v_b.norm() < 1e-6, "drifted to {}", s.v_b);
    assert!((s.motor_omega - Vector4::repeat(omega)).norm() < 1e-6);
}

#[test]
fn motor_time_constant_is_about_80_ms() {
    let params = QuadrotorParams::from_config(&VehicleConfig::default());
    let (omega0, u0) = params.hover(gravity());
    let u1 = u0 + 0.1;
    let target = params.steady_state_speed(u1, 0.0);
    let mut sim = TruthSimulator::from_state(&airborne(), gravity(), at_rest(omega0, -10.0), 0.0, 1);
    let threshold = omega0 + (1.0 - (-1.0f64).exp()) * (target - omega0);
    let mut t_cross = None;
    for k in 1..=1000 {
        sim.step_with(&Vector4::repeat(u1), 0.0005);
        if sim.state().motor_omega[0] >= threshold {
            t_cross = Some(k as f64 * 0.0005);
            break;
        }
    }
    let tau = t_cross.expect("motor never reached 63 % of its step");
    assert!((tau - 0.080).abs() < 0.008, "time constant {tau} s");
}

#[test]
fn with_motors_off_it_falls_at_g_then_at_a_drag_limited_speed() {
    let vehicle = airborne();
    let g = gravity();
    let mut sim = TruthSimulator::from_state(&vehicle, g, at_rest(0.0, -5000.0), 0.0, 1);
    run(&mut sim, [0.0; 4], 0.1);
    let accel = sim.state().v_b.z / 0.1;
    assert!((accel - g).abs() < 0.01 * g, "initial fall acceleration {accel}");
    run(&mut sim, [0.0; 4], 19.9);
    // Drag and the windmilling rotors' inflow drag (C_T2 per rotor) balance the weight.
    let expected = (vehicle.mass_kg * g / (vehicle.drag_z + 4.0 * vehicle.thrust_ct2)).sqrt();
    let v = sim.state().v_b.z;
    assert!(
        (v - expected).abs() < 0.01 * expected,
        "terminal speed {v}, expected {expected}"
    );
    assert!(
        sim.state().motor_omega.iter().all(|&w| w >= 0.0),
        "rotors spun backwards"
    );
}

/// Body rates after 0.2 s with motor `i` given `delta` volts more than hover.
fn response(extra: [f64; 4]) -> Vector3<f64> {
    let params = QuadrotorParams::from_config(&VehicleConfig::default());
    let (omega, u) = params.hover(gravity());
    let mut sim = TruthSimulator::from_state(&airborne(), gravity(), at_rest(omega, -10.0), 0.0, 1);
    run(&mut sim, [u + extra[0], u + extra[1], u + extra[2], u + extra[3]], 0.2);
    sim.state().omega_b
}

#[test]
fn voltage_differences_turn_the_vehicle_the_right_way() {
    // Eq. 4.18: more thrust on the left rotor (4) rolls right wing down: ω_x > 0.
    // (One rotor alone also yaws, and gyroscopic coupling then leaks a little into the third
    // axis, so the test asks for the dominant axis and its sign.)
    let roll = response([0.0, 0.0, 0.0, 0.5]);
    assert!(roll.x > 0.1 && roll.y.abs() < 0.05 * roll.x, "roll {roll}");
    // More thrust on the front rotor (1) pitches the nose up: ω_y > 0.
    let pitch = response([0.5, 0.0, 0.0, 0.0]);
    assert!(pitch.y > 0.1 && pitch.x.abs() < 0.05 * pitch.y, "pitch {pitch}");
    // More current in rotors 2 and 4 yaws clockwise seen from above (M_z = −M1 + M2 − M3 + M4).
    let yaw = response([0.0, 0.5, 0.0, 0.5]);
    assert!(yaw.z > 0.01 && yaw.x.abs() < 1e-9 && yaw.y.abs() < 1e-9, "yaw {yaw}");
}

#[test]
fn torque_free_rotation_conserves_angular_momentum_and_energy() {
    let mut vehicle = airborne();
    vehicle.rot_drag_xy = 0.0;
    vehicle.rot_drag_z = 0.0;
    vehicle.drag_xy = 0.0;
    vehicle.drag_z = 0.0;
    vehicle.thrust_ct1 = 0.0;
    vehicle.thrust_ct2 = 0.0;
    vehicle.inertia_xy_kgm2 = 1.152e-2;
    vehicle.inertia_z_kgm2 = 2.180e-2;
    let mut state = at_rest(0.0, -100.0);
    state.omega_b = Vector3::new(1.0, -2.0, 3.0);
    let j = Vector3::new(vehicle.inertia_xy_kgm2, vehicle.inertia_xy_kgm2, vehicle.inertia_z_kgm2);
    let momentum = |s: &BodyState| dcm_nb(&s.q_nb) * j.component_mul(&s.omega_b);
    let energy = |s: &BodyState| 0.5 * s.omega_b.dot(&j.component_mul(&s.omega_b));
    let mut sim = TruthSimulator::from_state(&vehicle, gravity(), state, 0.0, 1);
    let (l0, e0) = (momentum(sim.state()), energy(sim.state()));
    run(&mut sim, [0.0; 4], 10.0);
    let (l1, e1) = (momentum(sim.state()), energy(sim.state()));
    assert!((l1 - l0).norm() / l0.norm() < 1e-6, "momentum {l0} → {l1}");
    assert!((e1 - e0).abs() / e0 < 1e-6, "energy {e0} → {e1}");
    // And it really precessed: the body rate changed direction.
    assert!((sim.state().omega_b - state.omega_b).norm() > 0.1);
}

#[test]
fn it_rests_on_the_ground_at_idle_and_lifts_off_above_hover_thrust() {
    let vehicle = VehicleConfig::default();
    let g = gravity();
    let mut sim = TruthSimulator::on_ground(&vehicle, g, 3.0, 0.0, 1);
    let idle = sim.state().motor_omega[0];
    assert!((idle - 270.0).abs() < 10.0, "idle speed {idle}");
    let mut deepest: f64 = 0.0;
    let mut highest: f64 = 0.0;
    for _ in 0..2500 {
        for s in sim.step_tick(&[3.0; 4]) {
            deepest = deepest.max(s.p_n_m[2]);
            highest = highest.min(s.p_n_m[2]);
            assert_eq!(s.on_ground, 1);
        }
    }
    assert!(deepest < 2e-3, "sank {deepest} m");
    assert!(highest > -1e-4, "bounced to {highest} m");
    assert!(sim.state().v_b.norm() < 1e-6 && sim.state().omega_b.norm() < 1e-6);
    // The accelerometer sees the contact force: the specific force is −g along body z.
    let f = sim.sample().specific_force_b_mps2;
    assert!(
        (f[2] + g).abs() < 1e-6 && f[0].abs() < 1e-9,
        "specific force at rest {f:?}"
    );
    // Above hover voltage it lifts off and climbs.
    let (_, hover_u) = QuadrotorParams::from_config(&vehicle).hover(g);
    run(&mut sim, [hover_u + 1.0; 4], 2.0);
    assert!(sim.state().p_n.z < -0.5, "did not lift off: z = {}", sim.state().p_n.z);
    assert_eq!(sim.sample().on_ground, 0);
}

#[test]
fn actuator_noise_does_not_move_the_parked_vehicle() {
    let mut sim = TruthSimulator::on_ground(&VehicleConfig::default(), gravity(), 3.0, 0.010, 4);
    run(&mut sim, [3.0; 4], 25.0);
    let s = sim.state();
    let yaw = 2.0 * s.q_nb.k.atan2(s.q_nb.w);
    assert!(
        yaw.abs() < 1e-3,
        "parked vehicle turned {:.3}° in 25 s",
        yaw.to_degrees()
    );
    assert!(s.p_n.xy().norm() < 1e-4, "parked vehicle slid {} m", s.p_n.xy().norm());
}

#[test]
fn rk4_converges_at_fourth_order() {
    let params = QuadrotorParams::from_config(&VehicleConfig::default());
    let (omega, u) = params.hover(gravity());
    let mut start = at_rest(omega, -100.0);
    start.v_b = Vector3::new(2.0, 1.5, -1.0);
    start.omega_b = Vector3::new(0.3, -0.2, 0.25);
    let voltage = Vector4::new(u + 0.4, u - 0.3, u + 0.2, u - 0.1);
    let integrate = |dt: f64| {
        let mut sim = TruthSimulator::from_state(&airborne(), gravity(), start, 0.0, 1);
        for _ in 0..(0.2 / dt).round() as usize {
            sim.step_with(&voltage, dt);
        }
        *sim.state()
    };
    let reference = integrate(0.000_25);
    let error = |dt: f64| {
        let s = integrate(dt);
        (s.p_n - reference.p_n).norm()
            + (s.v_b - reference.v_b).norm()
            + (s.motor_omega - reference.motor_omega).norm() * 1e-3
    };
    let (e1, e2) = (error(0.01), error(0.005));
    let order = (e1 / e2).log2();
    assert!(
        (3.5..4.6).contains(&order),
        "observed order {order} (errors {e1:e}, {e2:e})"
    );
}
