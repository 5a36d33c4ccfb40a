//! The truth simulator: the quadrotor model of `models::quadrotor` plus what only reality has
//! — a compliant ground, voltage clamping, non-negative rotor speeds and actuator noise —
//! integrated with classical RK4 at 500 Hz.

use super::{SUBSTEPS, SUBSTEP_NS};
use crate::config::{RunConfig, VehicleConfig};
use crate::messages::TruthState;
use crate::models::ground::GroundContact;
use crate::models::quadrotor::{derivative, Derivative, External, QuadrotorParams};
use crate::models::rotation::dcm_nb;
use crate::sensors::noise::{normal, stream, StreamId};
use nalgebra::{Quaternion, SVector, Vector3, Vector4};
use rand_chacha::ChaCha8Rng;

/// The simulator a run starts with: on the ground at the origin, motors at idle.
pub fn initial_truth(cfg: &RunConfig, gravity: f64) -> TruthSimulator {
    TruthSimulator::on_ground(
        &cfg.vehicle,
        gravity,
        cfg.controller.idle_voltage_v,
        cfg.scenario.actuator_noise_v,
        cfg.scenario.seed,
    )
}

/// Packed truth state [p_n(3), v_b(3), q(4: w x y z), ω_b(3), ω_M(4)].
pub type StateVector = SVector<f64, 17>;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyState {
    pub p_n: Vector3<f64>,
    pub v_b: Vector3<f64>,
    pub q_nb: Quaternion<f64>,
    pub omega_b: Vector3<f64>,
    pub motor_omega: Vector4<f64>,
}

impl BodyState {
    pub fn pack(&self) -> StateVector {
        let mut x = StateVector::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&self.p_n);
        x.fixed_rows_mut::<3>(3).copy_from(&self.v_b);
        x[6] = self.q_nb.w;
        x[7] = self.q_nb.i;
        x[8] = self.q_nb.j;
        x[9] = self.q_nb.k;
        x.fixed_rows_mut::<3>(10).copy_from(&self.omega_b);
        x.fixed_rows_mut::<4>(13).copy_from(&self.motor_omega);
        x
    }

    pub fn unpack(x: &StateVector) -> Self {
        Self {
            p_n: x.fixed_rows::<3>(0).into(),
            v_b: x.fixed_rows::<3>(3).into(),
            q_nb: Quaternion::new(x[6], x[7], x[8], x[9]),
            omega_b: x.fixed_rows::<3>(10).into(),
            motor_omega: x.fixed_rows::<4>(13).into(),
        }
    }
}

pub struct TruthSimulator {
    pub params: QuadrotorParams<f64>,
    /// `None` where the vehicle file disables the ground.
    ground: Option<GroundContact<f64>>,
    gravity: f64,
    battery_v: f64,
    actuator_noise_v: f64,
    actuator_rng: ChaCha8Rng,
    state: BodyState,
    t_ns: u64,
    applied_voltage: Vector4<f64>,
}

impl TruthSimulator {
    /// At rest on the ground at the origin with the motors spun up to `idle_voltage_v`: the
    /// feet already carry the weight the idle thrust leaves, so nothing settles after t = 0.
    pub fn on_ground(
        vehicle: &VehicleConfig,
        gravity: f64,
        idle_voltage_v: f64,
        actuator_noise_v: f64,
        seed: u64,
    ) -> Self {
        let params = QuadrotorParams::from_config(vehicle);
        let idle = params.steady_state_speed(idle_voltage_v, 0.0);
        let idle_thrust = 4.0 * params.ct0 * idle * idle;
        let sink = GroundContact::from_config(&vehicle.ground)
            .map_or(0.0, |g| g.rest_sink(params.mass * gravity - idle_thrust));
        let state = BodyState {
            p_n: Vector3::new(0.0, 0.0, sink),
            v_b: Vector3::zeros(),
            q_nb: Quaternion::identity(),
            omega_b: Vector3::zeros(),
            motor_omega: Vector4::repeat(idle),
        };
        Self::from_state(vehicle, gravity, state, actuator_noise_v, seed)
    }

    pub fn from_state(
        vehicle: &VehicleConfig,
        gravity: f64,
        state: BodyState,
        actuator_noise_v: f64,
        seed: u64,
    ) -> Self {
        Self {
            params: QuadrotorParams::from_config(vehicle),
            ground: GroundContact::from_config(&vehicle.ground),
            gravity,
            battery_v: vehicle.battery_v,
            actuator_noise_v,
            actuator_rng: stream(seed, StreamId::Actuator),
            state,
            t_ns: 0,
            applied_voltage: Vector4::zeros(),
        }
    }

    pub fn state(&self) -> &BodyState {
        &self.state
    }

    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    fn eval(&self, x: &StateVector, voltage: &Vector4<f64>) -> (Derivative<f64>, bool) {
        let s = BodyState::unpack(x);
        let (ext, touching) = match &self.ground {
            Some(g) => {
                let c = g.contact(self.params.arm, &s.p_n, &s.v_b, &s.q_nb, &s.omega_b);
                (c.external, c.touching())
            }
            None => (External::none(), false),
        };
        // Speeds are ≥ 0 (docs/design.md, "Models"): a windmilling rotor would otherwise spin
        // backwards.
        let motor = s.motor_omega.map(|w| w.max(0.0));
        (
            derivative(
                &self.params,
                self.gravity,
                &s.q_nb,
                &s.v_b,
                &s.omega_b,
                &motor,
                voltage,
                &ext,
            ),
            touching,
        )
    }

    fn pack_derivative(d: &Derivative<f64>) -> StateVector {
        BodyState {
            p_n: d.p_n,
            v_b: d.v_b,
            q_nb: d.q,
            omega_b: d.omega_b,
            motor_omega: d.motor_omega,
        }
        .pack()
    }

    /// One RK4 step of `dt` with the voltage held.
    fn rk4(&self, x: &StateVector, voltage: &Vector4<f64>, dt: f64) -> StateVector {
        let f = |x: &StateVector| Self::pack_derivative(&self.eval(x, voltage).0);
        let k1 = f(x);
        let k2 = f(&(x + k1 * (dt / 2.0)));
        let k3 = f(&(x + k2 * (dt / 2.0)));
        let k4 = f(&(x + k3 * dt));
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0)
    }

    /// The voltage reality applies for a command: with actuator noise (held for the tick),
    /// clamped to [0, U_bat].
    fn apply(&mut self, command_v: &[f64; 4]) -> Vector4<f64> {
        let mut u = Vector4::from_row_slice(command_v);
        for ui in u.iter_mut() {
            let noise = if self.actuator_noise_v > 0.0 {
                normal(&mut self.actuator_rng) * self.actuator_noise_v
            } else {
                0.0
            };
            let value = if ui.is_finite() { *ui + noise } else { 0.0 };
            *ui = value.clamp(0.0, self.battery_v);
        }
        u
    }

    /// Integrates one 10 ms tick with `command_v` held and returns the five 500 Hz truth
    /// samples, valid at t + 2, 4, 6, 8, 10 ms.
    pub fn step_tick(&mut self, command_v: &[f64; 4]) -> [TruthState; SUBSTEPS as usize] {
        self.applied_voltage = self.apply(command_v);
        let dt = SUBSTEP_NS as f64 * 1e-9;
        std::array::from_fn(|_| {
            self.step_substep(dt);
            self.sample()
        })
    }

    /// Integrates an arbitrary step with the current voltage (for convergence tests).
    pub fn step_with(&mut self, voltage: &Vector4<f64>, dt: f64) {
        self.applied_voltage = *voltage;
        self.step_substep(dt);
    }

    fn step_substep(&mut self, dt: f64) {
        let mut s = BodyState::unpack(&self.rk4(&self.state.pack(), &self.applied_voltage, dt));
        s.q_nb = s.q_nb.normalize();
        s.motor_omega = s.motor_omega.map(|w| w.max(0.0));
        self.state = s;
        self.t_ns += (dt * 1e9).round() as u64;
    }

    /// The truth message for the current state.
    pub fn sample(&self) -> TruthState {
        let s = &self.state;
        let (d, touching) = self.eval(&s.pack(), &self.applied_voltage);
        let c_nb = dcm_nb(&s.q_nb);
        TruthState {
            t_valid_ns: self.t_ns,
            p_n_m: s.p_n.into(),
            v_n_mps: (c_nb * s.v_b).into(),
            v_b_mps: s.v_b.into(),
            q_nb: [s.q_nb.w, s.q_nb.i, s.q_nb.j, s.q_nb.k],
            omega_b_radps: s.omega_b.into(),
            motor_omega_radps: s.motor_omega.into(),
            specific_force_b_mps2: d.specific_force_b.into(),
            applied_voltage_v: self.applied_voltage.into(),
            on_ground: touching as u8,
            ..Default::default()
        }
    }
}
