//! The offline run: simulator, controller and sensor emulators stepped tick by tick in one
//! process, with no bus, on the clock of the scenario (0 at its start). Every message goes to
//! a `Sink` — an MCAP file for `fsvd sim`, memory for Monte Carlo. The bus processes run the
//! same library pieces in the same order, so both give the same numbers.

use super::controller::{Feedback, FlightController};
use super::trajectory::reference_flight_v1;
use super::truth::TruthSimulator;
use super::TICK_NS;
use crate::config::{RunConfig, SensorsConfig, TrajectoryKind};
use crate::messages::topics::{self, AnyMessage};
use crate::messages::{Message, MotorCommand, TruthState};
use crate::models::geodesy::{Geodetic, LocalFrame};
use crate::models::gravity::normal_gravity;
use crate::models::rotation::from_wxyz;
use crate::sensors::*;
use nalgebra::{Vector3, Vector4};
use std::collections::{HashMap, VecDeque};

/// Where an offline run's messages go.
pub trait Sink {
    type Error;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), Self::Error>;
}

/// Hands out per-topic sequence numbers and stamps publication times.
#[derive(Default)]
pub struct Publisher {
    seq: HashMap<String, u64>,
}

impl Publisher {
    pub fn publish<S: Sink, M: Message + Into<AnyMessage>>(
        &mut self,
        sink: &mut S,
        topic: &str,
        mut msg: M,
        t_pub_ns: u64,
    ) -> Result<(), S::Error> {
        let seq = self.seq.entry(topic.to_string()).or_insert(0);
        msg.set_publication(t_pub_ns, *seq);
        *seq += 1;
        sink.publish(topic, msg.into())
    }
}

impl Feedback {
    pub fn from_truth(t: &TruthState) -> Self {
        let v3 = |a: [f64; 3]| Vector3::new(a[0], a[1], a[2]);
        Feedback {
            p_n: v3(t.p_n_m),
            v_n: v3(t.v_n_mps),
            q_nb: from_wxyz(t.q_nb),
            omega_b: v3(t.omega_b_radps),
            motor_omega: Some(Vector4::from_row_slice(&t.motor_omega_radps)),
        }
    }
}

/// The quadrotor's sensors, each at its own rate.
pub struct SensorSuite {
    imu: ImuEmulator,
    baro: BaroEmulator,
    mag: MagEmulator,
    gps: GpsEmulator,
    motor_speed: MotorSpeedEmulator,
}

impl SensorSuite {
    pub fn new(cfg: &SensorsConfig, frame: LocalFrame, seed: u64) -> Self {
        Self {
            imu: ImuEmulator::new(&cfg.imu, seed),
            baro: BaroEmulator::new(&cfg.baro, frame.origin.height_m, seed),
            mag: MagEmulator::new(&cfg.mag, seed),
            gps: GpsEmulator::new(&cfg.gps, frame, seed),
            motor_speed: MotorSpeedEmulator::new(&cfg.motor_speed, seed),
        }
    }

    /// Samples every sensor due at the truth sample's time, in canonical rank order.
    pub fn sample<S: Sink>(
        &mut self,
        truth: &TruthState,
        publisher: &mut Publisher,
        sink: &mut S,
        t_pub: u64,
    ) -> Result<(), S::Error> {
        let t = truth.t_valid_ns;
        if is_due(t, self.imu.period_ns) {
            let (imu, error) = self.imu.sample(truth);
            publisher.publish(sink, topics::IMU, imu, t_pub)?;
            publisher.publish(sink, topics::TRUTH_IMU_ERROR, error, t_pub)?;
        }
        if is_due(t, self.motor_speed.period_ns) {
            publisher.publish(
                sink,
                topics::MOTOR_SPEED,
                self.motor_speed.sample(truth),
                t_pub,
            )?;
        }
        if is_due(t, self.baro.period_ns) {
            let (baro, error) = self.baro.sample(truth);
            publisher.publish(sink, topics::BARO, baro, t_pub)?;
            publisher.publish(sink, topics::TRUTH_BARO_ERROR, error, t_pub)?;
        }
        if is_due(t, self.mag.period_ns) {
            publisher.publish(sink, topics::MAG, self.mag.sample(truth), t_pub)?;
        }
        if is_due(t, self.gps.period_ns) {
            publisher.publish(sink, topics::GPS, self.gps.sample(truth), t_pub)?;
        }
        Ok(())
    }
}

/// A scenario being run offline.
pub struct OfflineRun {
    cfg: RunConfig,
    pub gravity: f64,
    pub frame: LocalFrame,
    truth: TruthSimulator,
    controller: FlightController,
    sensors: SensorSuite,
    publisher: Publisher,
    /// Commands not yet applied, oldest first; the front applies to the current tick.
    commands: VecDeque<MotorCommand>,
    last_truth: TruthState,
    tick: u64,
}

impl OfflineRun {
    pub fn new(cfg: &RunConfig) -> Self {
        let o = &cfg.scenario.origin;
        let origin = Geodetic::from_degrees(o.lat_deg, o.lon_deg, o.height_m);
        let gravity = normal_gravity(origin.lat_rad, origin.height_m);
        let frame = LocalFrame::new(origin);
        let seed = cfg.scenario.seed;
        let truth = TruthSimulator::on_ground(
            &cfg.vehicle,
            gravity,
            cfg.controller.idle_voltage_v,
            cfg.scenario.actuator_noise_v,
            seed,
        );
        let controller = FlightController::new(&cfg.controller, &cfg.vehicle, gravity);
        let last_truth = truth.sample();
        Self {
            commands: VecDeque::from([controller.initial_command()]),
            sensors: SensorSuite::new(&cfg.sensors, frame, seed),
            cfg: cfg.clone(),
            gravity,
            frame,
            truth,
            controller,
            publisher: Publisher::default(),
            last_truth,
            tick: 0,
        }
    }

    pub fn total_ticks(&self) -> u64 {
        self.cfg.scenario.ticks()
    }

    pub fn done(&self) -> bool {
        self.tick > self.total_ticks()
    }

    pub fn current_tick(&self) -> u64 {
        self.tick
    }

    /// Runs tick k: integrates (t_{k−1}, t_k] with the command valid at t_{k−1}, publishes the
    /// truth samples, the sensor samples valid at t_k and the command for t_{k+1}.
    pub fn step<S: Sink>(&mut self, sink: &mut S) -> Result<(), S::Error> {
        let t_k = self.tick * TICK_NS;
        if self.tick == 0 {
            let initial = self.commands[0];
            self.publisher
                .publish(sink, topics::MOTOR_COMMAND, initial, 0)?;
            self.publisher
                .publish(sink, topics::TRUTH_STATE, self.last_truth, 0)?;
        } else {
            let command = self
                .commands
                .pop_front()
                .unwrap_or_else(|| self.controller.initial_command());
            for sample in self.truth.step_tick(&command.voltage_v) {
                self.publisher
                    .publish(sink, topics::TRUTH_STATE, sample, t_k)?;
                self.last_truth = sample;
            }
        }
        self.sensors
            .sample(&self.last_truth, &mut self.publisher, sink, t_k)?;
        let reference = match self.cfg.scenario.trajectory {
            TrajectoryKind::ReferenceFlightV1 => reference_flight_v1(t_k as f64 * 1e-9),
        };
        let command =
            self.controller
                .step(t_k, &reference, &Feedback::from_truth(&self.last_truth));
        self.publisher
            .publish(sink, topics::MOTOR_COMMAND, command, t_k)?;
        self.commands.push_back(command);
        self.tick += 1;
        Ok(())
    }

    /// Runs to the end of the scenario.
    pub fn run<S: Sink>(&mut self, sink: &mut S) -> Result<(), S::Error> {
        while !self.done() {
            self.step(sink)?;
        }
        Ok(())
    }
}
