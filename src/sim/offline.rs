//! The offline run: simulator, controller and sensor emulators stepped tick by tick in one
//! process, with no bus, on the clock of the scenario (0 at its start). Every message goes to
//! a `Sink` — an MCAP file for `fsvd sim`, memory for Monte Carlo. The bus processes run the
//! same library pieces in the same order, so both give the same numbers.

use super::car::{ground_drive_v1, rover_drive_v1, CarDrive, GROUND_DRIVE_V1_START_SPEED_MPS};
use super::controller::{Feedback, FlightController};
use super::truth::{initial_truth, TruthSimulator};
use crate::config::{RunConfig, TrajectoryKind};
use crate::filters::ground::car_from_device;
use crate::filters::Filter;
use crate::messages::topics::Sink;
use crate::messages::topics::{self, AnyMessage};
use crate::messages::TICK_NS;
use crate::messages::{MotorCommand, TruthState, STATUS_INITIALISING};
use crate::models::geodesy::{run_frame, LocalFrame};
use crate::runtime::estimator::{Estimator, Publisher};
use crate::scenario::reference_at;
use crate::sensors::SensorSuite;
use std::collections::VecDeque;

/// Why an offline run cannot be set up.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OfflineError {
    #[error("controller feedback `{0}` is not among the running filters (add it to --filters, or use `truth`)")]
    FeedbackNotRunning(String),
}

/// A scenario being run offline.
pub struct OfflineRun {
    cfg: RunConfig,
    pub gravity: f64,
    pub frame: LocalFrame,
    truth: TruthSimulator,
    /// The car of a ground scenario, which replaces the quadrotor and its controller.
    car: Option<CarDrive>,
    controller: FlightController,
    sensors: SensorSuite,
    publisher: Publisher,
    pub estimators: Vec<Estimator>,
    /// Index of the estimator the controller closes its loop on; truth when `None`.
    feedback: Option<usize>,
    /// Commands not yet applied, oldest first; the front applies to the current tick.
    commands: VecDeque<MotorCommand>,
    last_truth: TruthState,
    tick: u64,
    outbox: Vec<(&'static str, AnyMessage)>,
}

impl OfflineRun {
    /// The scenario alone: truth, controller on truth feedback, sensors.
    pub fn new(cfg: &RunConfig) -> Self {
        let mut run = Self::build(cfg);
        run.feedback = None;
        run
    }

    /// The scenario with filters beside it. The controller takes its feedback from the filter
    /// `cfg.controller.feedback` names, or from truth.
    pub fn with_filters(cfg: &RunConfig, filters: Vec<Box<dyn Filter>>) -> Result<Self, OfflineError> {
        let mut run = Self::build(cfg);
        run.estimators = filters.into_iter().map(Estimator::new).collect();
        let wanted = cfg.controller.feedback.as_str();
        run.feedback = match wanted {
            "truth" => None,
            name => Some(
                run.estimators
                    .iter()
                    .position(|e| e.filter.name() == name)
                    .ok_or_else(|| OfflineError::FeedbackNotRunning(name.to_string()))?,
            ),
        };
        Ok(run)
    }

    fn build(cfg: &RunConfig) -> Self {
        let (frame, gravity) = run_frame(cfg);
        let seed = cfg.scenario.seed;
        let truth = initial_truth(cfg, gravity);
        let controller = FlightController::new(&cfg.controller, &cfg.vehicle, gravity);
        let mount_rad = cfg.scenario.mount_deg.map(f64::to_radians);
        let car = match cfg.scenario.trajectory {
            TrajectoryKind::GroundDriveV1 => Some(CarDrive::new(
                ground_drive_v1,
                GROUND_DRIVE_V1_START_SPEED_MPS,
                mount_rad,
                gravity,
            )),
            TrajectoryKind::RoverDriveV1 => Some(CarDrive::new(rover_drive_v1, 0.0, mount_rad, gravity)),
            TrajectoryKind::ReferenceFlightV1 | TrajectoryKind::TakeoffLandingV1 => None,
        };
        let last_truth = car.as_ref().map_or_else(|| truth.sample(), CarDrive::sample);
        let sensors = match (&car, cfg.scenario.trajectory) {
            (Some(_), TrajectoryKind::RoverDriveV1) => SensorSuite::rover(&cfg.sensors, frame, seed),
            (Some(_), _) => SensorSuite::car(&cfg.sensors, frame, car_from_device(mount_rad[0], mount_rad[1]).0, seed),
            (None, _) => SensorSuite::new(&cfg.sensors, frame, seed),
        };
        Self {
            commands: VecDeque::from([controller.initial_command()]),
            sensors,
            car,
            cfg: cfg.clone(),
            gravity,
            frame,
            truth,
            controller,
            publisher: Publisher::default(),
            estimators: Vec::new(),
            feedback: None,
            last_truth,
            tick: 0,
            outbox: Vec::new(),
        }
    }

    /// Stamps and publishes one message; sensor samples and commands also go to every filter.
    fn publish<S: Sink>(
        &mut self,
        sink: &mut S,
        topic: &'static str,
        mut msg: AnyMessage,
        t_pub: u64,
    ) -> Result<(), S::Error> {
        self.publisher.stamp(topic, &mut msg, t_pub);
        if msg.sensor_rank().is_some() {
            for e in &mut self.estimators {
                e.offer(msg);
            }
        }
        sink.publish(topic, msg)
    }

    /// Each filter fuses everything valid up to t_k and publishes its innovations and estimate.
    fn run_filters<S: Sink>(&mut self, sink: &mut S, t_k: u64) -> Result<(), S::Error> {
        let publisher = &mut self.publisher;
        for e in &mut self.estimators {
            e.tick(t_k, |topic, mut msg| {
                publisher.stamp(topic, &mut msg, t_k);
                sink.publish(topic, msg)
            })?;
        }
        Ok(())
    }

    fn feedback(&self) -> Feedback {
        match self.feedback.and_then(|i| self.estimators[i].last_estimate) {
            Some(e) if e.status != STATUS_INITIALISING => Feedback::from_estimate(&e),
            _ => Feedback::from_truth(&self.last_truth),
        }
    }

    pub fn total_ticks(&self) -> u64 {
        self.cfg.scenario.ticks()
    }

    pub fn done(&self) -> bool {
        self.tick > self.total_ticks()
    }

    /// Runs tick k: integrates (t_{k−1}, t_k] with the command valid at t_{k−1}, publishes the
    /// truth samples, the sensor samples valid at t_k and the command for t_{k+1}.
    pub fn step<S: Sink>(&mut self, sink: &mut S) -> Result<(), S::Error> {
        if self.car.is_some() {
            return self.step_car(sink);
        }
        let t_k = self.tick * TICK_NS;
        if self.tick == 0 {
            let initial = self.commands[0];
            self.publish(sink, topics::MOTOR_COMMAND, initial.into(), 0)?;
            self.publish(sink, topics::TRUTH_STATE, self.last_truth.into(), 0)?;
            let first = [self.last_truth];
            self.sense_and_estimate(sink, t_k, &first)?;
        } else {
            let command = self
                .commands
                .pop_front()
                .unwrap_or_else(|| self.controller.initial_command());
            let states = self.truth.step_tick(&command.voltage_v);
            for sample in states {
                self.publish(sink, topics::TRUTH_STATE, sample.into(), t_k)?;
                self.last_truth = sample;
            }
            self.sense_and_estimate(sink, t_k, &states)?;
        }
        let reference = reference_at(&self.cfg, t_k);
        let feedback = self.feedback();
        let command = self.controller.step(t_k, &reference, &feedback);
        self.publish(sink, topics::MOTOR_COMMAND, command.into(), t_k)?;
        self.commands.push_back(command);
        self.tick += 1;
        Ok(())
    }

    /// A car's tick k: the car driven over (t_{k−1}, t_k], its truth and sensor samples at
    /// t_k, the filters; no commands.
    fn step_car<S: Sink>(&mut self, sink: &mut S) -> Result<(), S::Error> {
        let t_k = self.tick * TICK_NS;
        if let Some(car) = self.car.as_mut() {
            if self.tick > 0 {
                car.step_tick();
            }
            self.last_truth = car.sample();
        }
        self.publish(sink, topics::TRUTH_STATE, self.last_truth.into(), t_k)?;
        let state = [self.last_truth];
        self.sense_and_estimate(sink, t_k, &state)?;
        self.tick += 1;
        Ok(())
    }

    /// Publishes the sensor samples of the tick's truth samples `truth` (every one the truth
    /// integrated to, so a sensor samples at its own rate), then runs the filters.
    fn sense_and_estimate<S: Sink>(&mut self, sink: &mut S, t_k: u64, truth: &[TruthState]) -> Result<(), S::Error> {
        let mut outbox = std::mem::take(&mut self.outbox);
        for state in truth {
            self.sensors.sample(state, &mut outbox);
        }
        for (topic, msg) in outbox.drain(..) {
            self.publish(sink, topic, msg, t_k)?;
        }
        self.outbox = outbox;
        self.run_filters(sink, t_k)
    }

    /// Runs to the end of the scenario.
    pub fn run<S: Sink>(&mut self, sink: &mut S) -> Result<(), S::Error> {
        while !self.done() {
            self.step(sink)?;
        }
        Ok(())
    }
}
