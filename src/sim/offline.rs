//! The offline run: simulator, controller and sensor emulators stepped tick by tick in one
//! process, with no bus, on the clock of the scenario (0 at its start). Every message goes to
//! a `Sink` — an MCAP file for `fsvd sim`, memory for Monte Carlo. The bus processes run the
//! same library pieces in the same order, so both give the same numbers.

use super::car::{ground_drive_v1, CarDrive, GROUND_DRIVE_V1_START_SPEED_MPS};
use super::controller::{Feedback, FlightController};
use super::trajectory::{reference_flight_v1, takeoff_landing_v1};
use super::truth::TruthSimulator;
use super::TICK_NS;
use crate::config::{RunConfig, SensorsConfig, TrajectoryKind};
use crate::filters::scheduler::TickScheduler;
use crate::filters::{AidingSet, Filter, FilterContext};
use crate::messages::topics::{self, AnyMessage};
use crate::messages::{Estimate, Innovation, MotorCommand, TruthState, STATUS_INITIALISING};
use crate::models::geodesy::{Geodetic, LocalFrame};
use crate::models::gravity::normal_gravity;
use crate::sensors::*;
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
    /// Stamps `msg` with its publication time and the topic's next sequence number.
    pub fn stamp(&mut self, topic: &str, msg: &mut AnyMessage, t_pub_ns: u64) {
        // Look up before inserting: no allocation per message once a topic is known.
        let seq = match self.seq.get_mut(topic) {
            Some(seq) => seq,
            None => self.seq.entry(topic.to_string()).or_insert(0),
        };
        msg.set_publication(t_pub_ns, *seq);
        *seq += 1;
    }
}

/// A filter with its scheduler and topics, as the offline run drives it.
pub struct Estimator {
    pub filter: Box<dyn Filter>,
    scheduler: TickScheduler,
    estimate_topic: String,
    innovation_topic: String,
    pub last_estimate: Option<Estimate>,
    /// Thread CPU time of each tick's fusion, ns — kept for a run's statistics; a daemon that
    /// runs for hours turns it off (`keep_tick_cpu`), or it would grow without bound.
    pub tick_cpu_ns: Vec<u64>,
    pub keep_tick_cpu: bool,
    records: Vec<Innovation>,
}

impl Estimator {
    pub fn new(filter: Box<dyn Filter>) -> Self {
        let name = filter.name();
        Self {
            estimate_topic: topics::estimate(name),
            innovation_topic: topics::innovation(name),
            filter,
            scheduler: TickScheduler::default(),
            last_estimate: None,
            tick_cpu_ns: Vec::new(),
            keep_tick_cpu: true,
            records: Vec::new(),
        }
    }

    /// Samples that came after the filter had fused past their time, so far.
    pub fn late_samples(&self) -> u64 {
        self.scheduler.late_samples
    }

    /// Offers a sample or command to the filter's scheduler; one older than what the filter
    /// has fused becomes an innovation record, published with the next tick's.
    pub fn offer(&mut self, msg: AnyMessage) {
        if let Err(late) = self.scheduler.push(msg) {
            self.records.push(late);
        }
    }

    /// Fuses everything valid up to t_k in canonical order and hands `emit` the innovation
    /// records, then the estimate, in the order they are published.
    pub fn tick<E>(&mut self, t_k: u64, mut emit: impl FnMut(&str, AnyMessage) -> Result<(), E>) -> Result<(), E> {
        let start = self.keep_tick_cpu.then(thread_cpu_ns);
        let estimate = self.scheduler.tick(self.filter.as_mut(), t_k, &mut self.records);
        if let Some(start) = start {
            self.tick_cpu_ns.push(thread_cpu_ns().saturating_sub(start));
        }
        self.last_estimate = Some(estimate);
        for r in self.records.drain(..) {
            emit(&self.innovation_topic, r.into())?;
        }
        emit(&self.estimate_topic, estimate.into())
    }
}

/// CPU time consumed by the calling thread, ns: parallel runs do not inflate it.
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The quadrotor's sensors, each at its own rate — all of them offline, or one per
/// emulator process (each draws from its own stream, so the samples are the same either way).
pub struct SensorSuite {
    imu: Option<ImuEmulator>,
    baro: Option<BaroEmulator>,
    mag: Option<MagEmulator>,
    gps: Option<GpsEmulator>,
    motor_speed: Option<MotorSpeedEmulator>,
    odometer: Option<OdometerEmulator>,
}

impl SensorSuite {
    pub fn new(cfg: &SensorsConfig, frame: LocalFrame, seed: u64) -> Self {
        Self {
            imu: Some(ImuEmulator::new(&cfg.imu, seed)),
            baro: Some(BaroEmulator::new(&cfg.baro, frame.origin.height_m, seed)),
            mag: Some(MagEmulator::new(&cfg.mag, seed)),
            gps: Some(GpsEmulator::new(&cfg.gps, frame, seed)),
            motor_speed: Some(MotorSpeedEmulator::new(&cfg.motor_speed, seed)),
            odometer: None,
        }
    }

    /// A car's sensors (the ground-vehicle issue): IMU, barometer, GNSS and odometer; its
    /// magnetometer would see the car, and it has no rotors.
    pub fn car(cfg: &SensorsConfig, frame: LocalFrame, mount_rad: [f64; 2], seed: u64) -> Self {
        let c_cb = crate::filters::ground::car_from_device(mount_rad[0], mount_rad[1]).0;
        Self {
            mag: None,
            motor_speed: None,
            odometer: Some(OdometerEmulator::new(&cfg.odometer, c_cb, seed)),
            ..Self::new(cfg, frame, seed)
        }
    }

    /// Only the sensor `name` (imu, motor_speed, baro, mag, gps); `None` for another name.
    pub fn only(name: &str, cfg: &SensorsConfig, frame: LocalFrame, seed: u64) -> Option<Self> {
        let mut all = Self::new(cfg, frame, seed);
        let mut one = Self {
            imu: None,
            baro: None,
            mag: None,
            gps: None,
            motor_speed: None,
            odometer: None,
        };
        match name {
            "imu" => one.imu = all.imu.take(),
            "baro" => one.baro = all.baro.take(),
            "mag" => one.mag = all.mag.take(),
            "gps" => one.gps = all.gps.take(),
            "motor_speed" => one.motor_speed = all.motor_speed.take(),
            _ => return None,
        }
        Some(one)
    }

    /// Samples every sensor due at the truth sample's time, in canonical rank order.
    pub fn sample(&mut self, truth: &TruthState, out: &mut Vec<(&'static str, AnyMessage)>) {
        let t = truth.t_valid_ns;
        if let Some(imu) = self.imu.as_mut().filter(|s| is_due(t, s.period_ns)) {
            let (sample, error) = imu.sample(truth);
            out.push((topics::IMU, sample.into()));
            out.push((topics::TRUTH_IMU_ERROR, error.into()));
        }
        if let Some(motor_speed) = self.motor_speed.as_mut().filter(|s| is_due(t, s.period_ns)) {
            out.push((topics::MOTOR_SPEED, motor_speed.sample(truth).into()));
        }
        if let Some(baro) = self.baro.as_mut().filter(|s| is_due(t, s.period_ns)) {
            let (sample, error) = baro.sample(truth);
            out.push((topics::BARO, sample.into()));
            out.push((topics::TRUTH_BARO_ERROR, error.into()));
        }
        if let Some(mag) = self.mag.as_mut().filter(|s| is_due(t, s.period_ns)) {
            out.push((topics::MAG, mag.sample(truth).into()));
        }
        if let Some(gps) = self.gps.as_mut() {
            gps.observe(truth);
        }
        if let Some(fix) = self
            .gps
            .as_mut()
            .filter(|s| is_due(t, s.period_ns))
            .and_then(|g| g.sample(truth))
        {
            out.push((topics::GPS, fix.into()));
        }
        if let Some(odometer) = self.odometer.as_mut().filter(|s| is_due(t, s.period_ns)) {
            out.push((topics::ODOMETER, odometer.sample(truth).into()));
        }
    }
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

/// The local frame at the scenario's origin and the normal gravity there.
pub fn run_frame(cfg: &RunConfig) -> (LocalFrame, f64) {
    let o = &cfg.scenario.origin;
    let origin = Geodetic::from_degrees(o.lat_deg, o.lon_deg, o.height_m);
    (LocalFrame::new(origin), normal_gravity(origin.lat_rad, origin.height_m))
}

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

/// The reference the controller follows at t_k.
pub fn reference_at(cfg: &RunConfig, t_k: u64) -> super::trajectory::Reference {
    match cfg.scenario.trajectory {
        TrajectoryKind::ReferenceFlightV1 => reference_flight_v1(t_k as f64 * 1e-9),
        TrajectoryKind::TakeoffLandingV1 => takeoff_landing_v1(t_k as f64 * 1e-9),
        // A car has no flight controller: the quadrotor's reference stays on the ground.
        TrajectoryKind::GroundDriveV1 => reference_flight_v1(0.0),
    }
}

/// The filters' view of a run: the nominal models of its configuration.
pub fn filter_context(cfg: &RunConfig, aiding: AidingSet) -> FilterContext {
    let o = &cfg.scenario.origin;
    let origin = Geodetic::from_degrees(o.lat_deg, o.lon_deg, o.height_m);
    FilterContext {
        frame: LocalFrame::new(origin),
        gravity: normal_gravity(origin.lat_rad, origin.height_m),
        sensors: cfg.sensors.clone(),
        vehicle: cfg.vehicle.clone(),
        actuator_noise_v: cfg.scenario.actuator_noise_v,
        aiding,
    }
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
    pub fn with_filters(cfg: &RunConfig, filters: Vec<Box<dyn Filter>>) -> Result<Self, String> {
        let mut run = Self::build(cfg);
        run.estimators = filters.into_iter().map(Estimator::new).collect();
        let wanted = cfg.controller.feedback.as_str();
        run.feedback = match wanted {
            "truth" => None,
            name => Some(run.estimators.iter().position(|e| e.filter.name() == name).ok_or_else(|| {
                format!("controller feedback `{name}` is not among the running filters (add it to --filters, or use `truth`)")
            })?),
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
            TrajectoryKind::ReferenceFlightV1 | TrajectoryKind::TakeoffLandingV1 => None,
        };
        let last_truth = car.as_ref().map_or_else(|| truth.sample(), CarDrive::sample);
        let sensors = match car {
            Some(_) => SensorSuite::car(&cfg.sensors, frame, mount_rad, seed),
            None => SensorSuite::new(&cfg.sensors, frame, seed),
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
        } else {
            let command = self
                .commands
                .pop_front()
                .unwrap_or_else(|| self.controller.initial_command());
            for sample in self.truth.step_tick(&command.voltage_v) {
                self.publish(sink, topics::TRUTH_STATE, sample.into(), t_k)?;
                self.last_truth = sample;
            }
        }
        self.sense_and_estimate(sink, t_k)?;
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
        self.sense_and_estimate(sink, t_k)?;
        self.tick += 1;
        Ok(())
    }

    /// Publishes the sensor samples due at t_k from the latest truth, then runs the filters.
    fn sense_and_estimate<S: Sink>(&mut self, sink: &mut S, t_k: u64) -> Result<(), S::Error> {
        let mut outbox = std::mem::take(&mut self.outbox);
        self.sensors.sample(&self.last_truth, &mut outbox);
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
