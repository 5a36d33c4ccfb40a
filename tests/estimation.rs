//! The estimation core: gating, bad input, divergence, canonical order, determinism.

use fsvd::config::RunConfig;
use fsvd::eval::montecarlo::Case;
use fsvd::filters::ekf::{Block, Ekf, Measurement};
use fsvd::filters::scheduler::TickScheduler;
use fsvd::filters::{filter_context, make_filter, AidingSet, Filter, FilterKind};
use fsvd::messages::topics::Sink;
use fsvd::messages::topics::{self, AnyMessage, SensorRank};
use fsvd::messages::*;
use fsvd::sim::campaign::run_monte_carlo;
use fsvd::sim::offline::OfflineRun;
use nalgebra::SMatrix;
use std::convert::Infallible;

fn measurement(z: f64, r: f64) -> Measurement<2> {
    Measurement::new(1, 0, 0, &[z], &[0.0], r).observes(Block::new("x", 0, 1))
}

#[test]
fn the_gate_rejects_outliers_and_bad_input_without_touching_the_covariance() {
    let mut ekf = Ekf::new(SMatrix::<f64, 2, 2>::identity());
    let before = *ekf.p();
    let (record, dx) = ekf.update(&measurement(100.0, 1.0));
    assert_eq!(record.verdict, VERDICT_REJECTED_GATE);
    assert!(record.test_ratio > 1.0 && dx.is_none() && *ekf.p() == before);
    let (record, dx) = ekf.update(&measurement(f64::NAN, 1.0));
    assert_eq!(record.verdict, VERDICT_REJECTED_NOT_FINITE);
    assert!(dx.is_none() && *ekf.p() == before);
    let (record, _) = ekf.update(&measurement(0.1, -5.0));
    assert_eq!(record.verdict, VERDICT_REJECTED_BAD_VARIANCE);
    // A good one is fused; the covariance shrinks and stays symmetric positive definite.
    let (record, dx) = ekf.update(&measurement(0.5, 1.0));
    assert_eq!(record.verdict, VERDICT_FUSED);
    assert!((dx.expect("fused")[0] - 0.25).abs() < 1e-12);
    assert!((ekf.p()[(0, 0)] - 0.5).abs() < 1e-12 && *ekf.p() == ekf.p().transpose());
    assert!(ekf.check().is_ok());
    ekf.p_mut()[(1, 1)] = f64::NAN;
    assert!(ekf.check().is_err(), "NaN covariance not reported");
    ekf.p_mut()[(1, 1)] = -1.0;
    assert!(ekf.check().is_err(), "negative variance not reported");
}

/// Runs the scenario with the INS and lets `tamper` change samples before the filter sees them.
struct Tamper<F: FnMut(&str, AnyMessage) -> Option<AnyMessage>> {
    filter: Box<dyn Filter>,
    scheduler: TickScheduler,
    tamper: F,
    records: Vec<Innovation>,
    estimates: Vec<Estimate>,
    truth: Vec<TruthState>,
}

impl<F: FnMut(&str, AnyMessage) -> Option<AnyMessage>> Sink for Tamper<F> {
    type Error = Infallible;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), Infallible> {
        if let AnyMessage::TruthState(t) = message {
            if t.t_valid_ns.is_multiple_of(10_000_000) {
                self.truth.push(t);
            }
        }
        if message.sensor_rank().is_some() {
            if let Some(m) = (self.tamper)(topic, message) {
                if let Err(late) = self.scheduler.push(m) {
                    self.records.push(late);
                }
            }
        }
        // The clean run's estimate arrives right after the tick's sensor samples.
        if topic == topics::estimate("ins") {
            let e = self
                .scheduler
                .tick(self.filter.as_mut(), message.t_valid_ns(), &mut self.records);
            self.estimates.push(e);
        }
        Ok(())
    }
}

fn run_tampered<F: FnMut(&str, AnyMessage) -> Option<AnyMessage>>(tamper: F) -> Tamper<F> {
    run_tampered_filter(FilterKind::Ins, tamper)
}

/// As `run_tampered`, with `filter` seeing the tampered samples.
fn run_tampered_filter<F: FnMut(&str, AnyMessage) -> Option<AnyMessage>>(filter: FilterKind, tamper: F) -> Tamper<F> {
    let cfg = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let ctx = filter_context(&cfg, AidingSet::Thesis);
    let mut sink = Tamper {
        filter: make_filter(filter, &ctx),
        scheduler: TickScheduler::default(),
        tamper,
        records: Vec::new(),
        estimates: Vec::new(),
        truth: Vec::new(),
    };
    let mut run = OfflineRun::with_filters(&cfg, vec![make_filter(FilterKind::Ins, &ctx)]).expect("run");
    let Ok(()) = run.run(&mut sink);
    sink
}

fn final_error(t: &Tamper<impl FnMut(&str, AnyMessage) -> Option<AnyMessage>>) -> f64 {
    let (e, truth) = (t.estimates.last().expect("estimate"), t.truth.last().expect("truth"));
    (0..3)
        .map(|i| (e.p_n_m[i] - truth.p_n_m[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// The first fix, pressure and field a filter starts from may be NaN: neither filter takes
/// them for its start, and both start from the next good ones with a finite state.
#[test]
fn nan_first_samples_do_not_poison_the_start() {
    for filter in [FilterKind::Ins, FilterKind::Fsvd] {
        for poisoned in [topics::GPS, topics::BARO, topics::MAG] {
            let mut done = false;
            let t = run_tampered_filter(filter, |topic, m| {
                if topic != poisoned || done {
                    return Some(m);
                }
                done = true;
                Some(match m {
                    AnyMessage::Gps(mut g) => {
                        g.lat_deg = f64::NAN;
                        AnyMessage::Gps(g)
                    }
                    AnyMessage::Baro(mut b) => {
                        b.pressure_pa = f64::NAN;
                        AnyMessage::Baro(b)
                    }
                    AnyMessage::Mag(mut g) => {
                        g.field_b = [f64::NAN; 3];
                        AnyMessage::Mag(g)
                    }
                    other => other,
                })
            });
            let last = t.estimates.last().expect("estimates");
            assert_eq!(
                last.status, STATUS_VALID,
                "{filter}, first {poisoned} NaN: did not start"
            );
            assert!(
                // Slot 0 is the barometer's offset in both filters.
                t.estimates.iter().filter(|e| e.status == STATUS_VALID).all(|e| e
                    .p_n_m
                    .iter()
                    .chain(&e.q_nb)
                    .chain(&e.param_value[..1])
                    .all(|v| v.is_finite())),
                "{filter}, first {poisoned} NaN: NaN reached the state"
            );
            assert!(
                final_error(&t) < 5.0,
                "{filter}, first {poisoned} NaN: {} m",
                final_error(&t)
            );
        }
    }
}

#[test]
fn nan_samples_and_far_outliers_are_rejected_with_their_reason_and_do_not_poison_the_state() {
    let clean = run_tampered(|_, m| Some(m));
    let mut count = 0u64;
    let tampered = run_tampered(|_, m| {
        count += 1;
        Some(match m {
            AnyMessage::Gps(mut g) if count.is_multiple_of(7) => {
                g.lat_deg += 0.01; // 1.1 km off
                AnyMessage::Gps(g)
            }
            AnyMessage::Baro(mut b) if count.is_multiple_of(11) => {
                b.pressure_pa = f64::NAN;
                AnyMessage::Baro(b)
            }
            AnyMessage::Imu(mut i) if count.is_multiple_of(13) => {
                i.gyro_b_radps[1] = f64::NAN;
                AnyMessage::Imu(i)
            }
            other => other,
        })
    });
    let verdict = |v: u8, source: SensorRank| {
        tampered
            .records
            .iter()
            .filter(|r| r.verdict == v && r.source == source as u32)
            .count()
    };
    assert!(
        verdict(VERDICT_REJECTED_GATE, SensorRank::Gps) >= 10,
        "far GPS fixes not gated"
    );
    assert!(
        verdict(VERDICT_REJECTED_NOT_FINITE, SensorRank::Baro) >= 100,
        "NaN pressures not rejected"
    );
    assert!(
        verdict(VERDICT_REJECTED_NOT_FINITE, SensorRank::Imu) >= 100,
        "NaN IMU samples not rejected"
    );
    assert!(
        tampered.estimates.iter().all(|e| e.p_n_m.iter().all(|v| v.is_finite())),
        "NaN reached the state"
    );
    let (clean_err, tampered_err) = (final_error(&clean), final_error(&tampered));
    assert!(
        tampered_err < clean_err + 2.0,
        "outliers dragged the estimate: {tampered_err} m against {clean_err} m"
    );
    assert_eq!(tampered.estimates.last().map(|e| e.status), Some(STATUS_VALID));
}

#[test]
fn a_diverging_filter_says_so() {
    let run = run_tampered(|_, m| {
        Some(match m {
            // An absurd but finite rate drives the covariance to infinity.
            AnyMessage::Imu(mut i) if i.t_valid_ns == 40_000_000_000 => {
                i.gyro_b_radps = [1e300; 3];
                AnyMessage::Imu(i)
            }
            other => other,
        })
    });
    let after: Vec<&Estimate> = run
        .estimates
        .iter()
        .filter(|e| e.t_valid_ns > 40_000_000_000)
        .take(30)
        .collect();
    assert!(
        after.iter().any(|e| e.status == STATUS_INVALID),
        "divergence not flagged"
    );
}

/// Records the order in which samples reach it.
#[derive(Default)]
struct Recorder {
    order: Vec<(u64, Option<SensorRank>, u64)>,
    t: u64,
}

impl Filter for Recorder {
    fn name(&self) -> &'static str {
        "recorder"
    }
    fn predict_to(&mut self, t_ns: u64) {
        assert!(t_ns >= self.t, "predicted backwards");
        self.t = t_ns;
    }
    fn fuse(&mut self, sample: &AnyMessage, _: &mut Vec<Innovation>) {
        assert_eq!(sample.t_valid_ns(), self.t, "fused away from its time");
        self.order
            .push((sample.t_valid_ns(), sample.sensor_rank(), sample.seq()));
    }
    fn estimate(&self) -> Estimate {
        Estimate {
            t_valid_ns: self.t,
            ..Default::default()
        }
    }
}

#[test]
fn the_scheduler_fuses_in_canonical_order_whatever_the_arrival_order() {
    let at = |t: u64, seq: u64| (t * 10_000_000, seq);
    let (t1, s1) = at(1, 1);
    let (t2, s2) = at(2, 2);
    let arrivals: Vec<AnyMessage> = vec![
        Gps {
            t_valid_ns: t2,
            seq: s2,
            ..Default::default()
        }
        .into(),
        Imu {
            t_valid_ns: t2,
            seq: s2,
            ..Default::default()
        }
        .into(),
        Baro {
            t_valid_ns: t1,
            seq: s1,
            ..Default::default()
        }
        .into(),
        MotorCommand {
            t_valid_ns: t2,
            seq: s2,
            ..Default::default()
        }
        .into(),
        Imu {
            t_valid_ns: t1,
            seq: s1,
            ..Default::default()
        }
        .into(),
        Mag {
            t_valid_ns: t2,
            seq: s2,
            ..Default::default()
        }
        .into(),
        Imu {
            t_valid_ns: t2,
            seq: s2 + 1,
            ..Default::default()
        }
        .into(),
    ];
    let mut scheduler = TickScheduler::default();
    for m in arrivals {
        scheduler.push(m).expect("not late");
    }
    let mut filter = Recorder::default();
    let mut out = Vec::new();
    let e = scheduler.tick(&mut filter, 30_000_000, &mut out);
    assert_eq!(e.t_valid_ns, 30_000_000, "did not predict to the tick");
    let ranks: Vec<_> = filter
        .order
        .iter()
        .map(|(t, r, s)| (*t / 10_000_000, r.expect("rank"), *s))
        .collect();
    use SensorRank as R;
    assert_eq!(
        ranks,
        vec![
            (1, R::Imu, 1),
            (1, R::Baro, 1),
            (2, R::MotorCommand, 2),
            (2, R::Imu, 2),
            (2, R::Imu, 3),
            (2, R::Mag, 2),
            (2, R::Gps, 2)
        ]
    );
    // A sample older than the tick just fused is late: refused with its reason.
    let late = scheduler
        .push(
            Baro {
                t_valid_ns: 20_000_000,
                seq: 9,
                ..Default::default()
            }
            .into(),
        )
        .expect_err("accepted late");
    assert_eq!(
        (late.verdict, late.source, late.sample_seq),
        (VERDICT_REJECTED_LATE, SensorRank::Baro as u32, 9)
    );
    assert_eq!(scheduler.late_samples, 1);
}

#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: Monte Carlo")]
fn monte_carlo_figures_do_not_depend_on_the_number_of_jobs() {
    let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let filters = vec![FilterKind::Ins];
    let figures = |jobs| {
        let mc = run_monte_carlo(&base, Case::Identical, AidingSet::Thesis, &filters, 3, jobs, &|| {}).expect("runs");
        let mut f = mc.figures(&mc.filters[0]);
        f.remove("tick_us_median");
        f.remove("tick_us_p99");
        f.into_iter().map(|(k, v)| (k, v.to_bits())).collect::<Vec<_>>()
    };
    assert_eq!(figures(1), figures(2));
}

#[test]
fn the_controller_can_fly_on_the_ins_estimate() {
    let mut cfg = RunConfig::builtin("reference-flight-v1").expect("scenario");
    cfg.controller.feedback = "ins".into();
    let ctx = filter_context(&cfg, AidingSet::Thesis);
    struct Last(Option<TruthState>);
    impl Sink for Last {
        type Error = Infallible;
        fn publish(&mut self, _: &str, m: AnyMessage) -> Result<(), Infallible> {
            if let AnyMessage::TruthState(t) = m {
                self.0 = Some(t);
            }
            Ok(())
        }
    }
    let mut sink = Last(None);
    let mut run = OfflineRun::with_filters(&cfg, vec![make_filter(FilterKind::Ins, &ctx)]).expect("run");
    let Ok(()) = run.run(&mut sink);
    let end = sink.0.expect("truth").p_n_m;
    // Flying on the estimate, the truth ends within the INS's few-metre error of the goal.
    assert!(
        (end[0] - 120.0).abs() < 6.0 && (end[2] + 50.0).abs() < 6.0,
        "ended at {end:?}"
    );
    cfg.controller.feedback = "fsvd-unknown".into();
    assert!(
        OfflineRun::with_filters(&cfg, vec![]).is_err(),
        "unknown feedback source accepted"
    );
}

/// The cheapest proof that model, integrator and filter agree (docs/design.md, "Evaluation"):
/// with every random source zeroed the filters follow truth (FSVD < 1 cm, < 1 cm/s; INS/GPS < 5 cm, < 5 cm/s).
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: Monte Carlo")]
fn noise_free_flights_are_followed_to_millimetres() {
    let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let filters = vec![FilterKind::Fsvd, FilterKind::Ins];
    let mc = run_monte_carlo(&base, Case::Systematic, AidingSet::Thesis, &filters, 1, 2, &|| {}).expect("runs");
    let fsvd = mc.figures(&mc.filters[0]);
    let ins = mc.figures(&mc.filters[1]);
    assert!(
        fsvd["pos_err_mean_m"] < 0.01 && fsvd["vel_err_mean_mps"] < 0.01,
        "fsvd {fsvd:?}"
    );
    assert!(
        ins["pos_err_mean_m"] < 0.05 && ins["vel_err_mean_mps"] < 0.05,
        "ins {ins:?}"
    );
}

/// The dissertation's claim in small: on the same sensors the FSVD beats the INS/GPS by more
/// than 2× in position and 4× in velocity (10 runs; the README has the 200-run figures).
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: Monte Carlo")]
fn the_fsvd_beats_the_ins_on_the_same_sensors() {
    let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let filters = vec![FilterKind::Fsvd, FilterKind::Ins];
    let mc = run_monte_carlo(&base, Case::Identical, AidingSet::Thesis, &filters, 10, 2, &|| {}).expect("runs");
    let fsvd = mc.figures(&mc.filters[0]);
    let ins = mc.figures(&mc.filters[1]);
    assert!(
        fsvd["pos_err_mean_m"] * 2.0 < ins["pos_err_mean_m"],
        "position: fsvd {} ins {}",
        fsvd["pos_err_mean_m"],
        ins["pos_err_mean_m"]
    );
    assert!(
        fsvd["vel_err_mean_mps"] * 4.0 < ins["vel_err_mean_mps"],
        "velocity: fsvd {} ins {}",
        fsvd["vel_err_mean_mps"],
        ins["vel_err_mean_mps"]
    );
    // Identical, the truth is deterministic given the voltages and the FSVD follows its rate
    // and body velocity to rounding, far under the floors that set σ there (docs/tuning.md,
    // "Contact noise only near a kink"): not optimistic is all its NEES can show. With the
    // truth's voltages noisy (σ_U known to the filter) its covariance is measured consistent:
    // the band for the medians (2–4.5), here on 10 runs.
    for key in ["nees_pos_median", "nees_vel_median", "nees_att_median"] {
        assert!(fsvd[key] < 4.5, "fsvd {key} = {}", fsvd[key]);
        assert!((1.0..6.0).contains(&ins[key]), "ins {key} = {}", ins[key]);
    }
    let noisy = run_monte_carlo(
        &base,
        Case::ActuatorNoise,
        AidingSet::Thesis,
        &filters[..1],
        10,
        2,
        &|| {},
    )
    .expect("runs");
    let fsvd = noisy.figures(&noisy.filters[0]);
    for key in ["nees_pos_median", "nees_vel_median", "nees_att_median"] {
        assert!(
            (2.0..4.5).contains(&fsvd[key]),
            "fsvd, actuator noise: {key} = {}",
            fsvd[key]
        );
    }
}

#[test]
fn the_fsvd_without_motor_commands_holds_then_says_degraded_then_invalid_and_recovers() {
    // Commands stop at 40 s (in flight) and come back at 45 s.
    let silent = 40_000_000_000..45_000_000_000u64;
    let t = run_tampered_filter(FilterKind::Fsvd, |_, m| match m {
        AnyMessage::MotorCommand(c) if silent.contains(&c.t_valid_ns) => None,
        other => Some(other),
    });
    let status_at = |t_s: f64| {
        let k = t
            .estimates
            .iter()
            .position(|e| e.t_valid_ns as f64 * 1e-9 >= t_s - 1e-9)
            .expect("tick");
        t.estimates[k].status
    };
    assert_eq!(status_at(39.99), STATUS_VALID);
    assert_eq!(status_at(40.04), STATUS_VALID, "a command is expected only once a tick");
    assert_eq!(status_at(40.10), STATUS_DEGRADED);
    assert_eq!(status_at(40.95), STATUS_DEGRADED);
    assert_eq!(status_at(41.05), STATUS_INVALID);
    assert_eq!(status_at(44.99), STATUS_INVALID);
    assert_eq!(status_at(45.01), STATUS_VALID, "the filter recovers with its input");
    // Held voltages with inflated input noise: the filter does not fly off while degraded.
    let k = t
        .estimates
        .iter()
        .position(|e| e.t_valid_ns >= 40_900_000_000)
        .expect("tick");
    let truth = t
        .truth
        .iter()
        .find(|s| s.t_valid_ns == t.estimates[k].t_valid_ns)
        .expect("truth");
    let err = (0..3)
        .map(|i| (t.estimates[k].p_n_m[i] - truth.p_n_m[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(err < 2.0, "{err} m after 0.9 s without commands");
    assert!(final_error(&t) < 1.0, "{} m at the end", final_error(&t));
}

/// Status per second of a filter's estimates in one offline run of `case`, seed 1.
fn status_per_second(case: Case, filter: FilterKind) -> Vec<u8> {
    struct Statuses(Vec<u8>, String);
    impl Sink for Statuses {
        type Error = Infallible;
        fn publish(&mut self, topic: &str, m: AnyMessage) -> Result<(), Infallible> {
            if let AnyMessage::Estimate(e) = m {
                if topic == self.1 && e.t_valid_ns % 1_000_000_000 == 0 {
                    self.0.push(e.status);
                }
            }
            Ok(())
        }
    }
    let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let (truth, nominal) = case.configure(&base, 1);
    let ctx = filter_context(&nominal, AidingSet::Thesis);
    let filters = vec![make_filter(filter, &ctx)];
    let mut run = OfflineRun::with_filters(&truth, filters).expect("run");
    let mut sink = Statuses(Vec::new(), format!("/estimate/{filter}"));
    let Ok(()) = run.run(&mut sink);
    sink.0
}

/// With the propulsion model 5 % off (*varied*, seed 1) the FSVD's gate refuses the barometer
/// from ≈ 40 s on while its height runs away and its σ stays small: the estimate must say
/// *degraded*, not *valid*. On the identical case it stays valid through the whole flight.
#[test]
fn an_fsvd_whose_every_fix_is_refused_says_degraded() {
    let varied = status_per_second(Case::Varied, FilterKind::Fsvd);
    assert_eq!(varied[20], STATUS_VALID, "on the ground");
    assert!(varied[60..].iter().all(|s| *s == STATUS_DEGRADED), "{varied:?}");
    let identical = status_per_second(Case::Identical, FilterKind::Fsvd);
    assert!(identical[1..].iter().all(|s| *s == STATUS_VALID), "{identical:?}");
}

/// Per whole second of one offline run of `case`, seed `seed`, with `filter` alone: its
/// estimate's status and, of the GNSS's and the barometer's fusions of the last 5 s, the
/// fraction its gate refused.
fn status_and_refusals(case: Case, filter: FilterKind, seed: u64) -> Vec<(f64, u8, [f64; 2])> {
    struct Verdicts {
        estimate: String,
        innovation: String,
        /// (t, source, refused by the gate) of every GNSS and barometer fusion.
        fusions: Vec<(u64, usize, bool)>,
        seconds: Vec<(f64, u8, [f64; 2])>,
    }
    impl Sink for Verdicts {
        type Error = Infallible;
        fn publish(&mut self, topic: &str, m: AnyMessage) -> Result<(), Infallible> {
            match m {
                AnyMessage::Innovation(i) if topic == self.innovation => {
                    let aid = [SensorRank::Gps as u32, SensorRank::Baro as u32]
                        .iter()
                        .position(|s| *s == i.source);
                    if let Some(aid) = aid {
                        self.fusions
                            .push((i.t_valid_ns, aid, i.verdict == VERDICT_REJECTED_GATE));
                    }
                }
                AnyMessage::Estimate(e) if topic == self.estimate && e.t_valid_ns % 1_000_000_000 == 0 => {
                    let recent = |aid: usize| {
                        let window = self
                            .fusions
                            .iter()
                            .filter(|(t, a, _)| *a == aid && *t + 5_000_000_000 > e.t_valid_ns && *t <= e.t_valid_ns);
                        let (n, refused) = window.fold((0, 0), |(n, r), f| (n + 1, r + f.2 as usize));
                        refused as f64 / n.max(1) as f64
                    };
                    self.seconds
                        .push((e.t_valid_ns as f64 * 1e-9, e.status, [recent(0), recent(1)]));
                }
                _ => {}
            }
            Ok(())
        }
    }
    let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let (truth, nominal) = case.configure(&base, seed);
    let ctx = filter_context(&nominal, AidingSet::Thesis);
    let mut run = OfflineRun::with_filters(&truth, vec![make_filter(filter, &ctx)]).expect("run");
    let mut sink = Verdicts {
        estimate: format!("/estimate/{filter}"),
        innovation: format!("/innovation/{filter}"),
        fusions: Vec::new(),
        seconds: Vec::new(),
    };
    let Ok(()) = run.run(&mut sink);
    sink.seconds
}

/// With the propulsion 5 % off (*varied*) the ExVD and the EmVD are lost as the FSVD is, and
/// their estimates say so as its does: in flight, *degraded* wherever the gate refused nine
/// in ten of a position aid's fusions of the last 5 s, *valid* wherever it refused at most a
/// quarter of each. Seeds 1 and 5: each filter coasts somewhere in them.
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: six offline flights")]
fn the_model_based_filters_say_degraded_where_their_gates_refuse_the_position_aids() {
    for filter in [FilterKind::Fsvd, FilterKind::Exvd, FilterKind::Emvd] {
        let mut degraded = 0;
        for seed in [1, 5] {
            for (t, status, refused) in status_and_refusals(Case::Varied, filter, seed) {
                if t < 30.0 {
                    continue;
                }
                let worst = refused[0].max(refused[1]);
                if worst >= 0.9 {
                    assert_eq!(
                        status, STATUS_DEGRADED,
                        "{filter} seed {seed} at {t} s: {refused:?} refused"
                    );
                    degraded += 1;
                } else if worst <= 0.25 {
                    assert_eq!(
                        status, STATUS_VALID,
                        "{filter} seed {seed} at {t} s: {refused:?} refused"
                    );
                }
            }
        }
        assert!(degraded > 0, "{filter}: never coasting in seeds 1 and 5");
    }
}

/// ch. 5.3.7 in small: with the truth's C_T0 and k_T 5 % off (*estimated*, 10 runs) the FSVD
/// that estimates them flies at its identical-case figures and finds both to well under 1 %,
/// inside its own 2σ, while the FSVD that takes the model as right is lost (the README has
/// the 200-run figures).
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: Monte Carlo")]
fn the_fsvd_estimating_its_propulsion_recovers_its_identical_case_figures() {
    let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let filters = Case::Estimated.default_filters(false);
    assert_eq!(filters, [FilterKind::FsvdPe, FilterKind::Fsvd, FilterKind::Ins]);
    let mc = run_monte_carlo(&base, Case::Estimated, AidingSet::Thesis, &filters, 10, 2, &|| {}).expect("runs");
    let pe = mc.figures(&mc.filters[0]);
    let plain = mc.figures(&mc.filters[1]);
    // 200 runs, identical case, plain FSVD: 0.327 m, 0.0195 m/s; the bounds allow 10 runs' scatter.
    assert!(pe["pos_err_mean_m"] < 0.45, "fsvd-pe position {}", pe["pos_err_mean_m"]);
    assert!(
        pe["vel_err_mean_mps"] < 0.035,
        "fsvd-pe velocity {}",
        pe["vel_err_mean_mps"]
    );
    assert!(
        plain["pos_err_mean_m"] > 5.0 * pe["pos_err_mean_m"],
        "the plain FSVD should be lost: {} m",
        plain["pos_err_mean_m"]
    );
    for key in ["nees_pos_median", "nees_vel_median", "nees_att_median"] {
        assert!((1.5..5.0).contains(&pe[key]), "fsvd-pe {key} = {}", pe[key]);
    }
    assert!(pe["ct0_err_final_pct"] < 0.1, "C_T0 {} %", pe["ct0_err_final_pct"]);
    assert!(pe["kt_err_final_pct"] < 0.1, "k_T {} %", pe["kt_err_final_pct"]);
    assert!(
        pe["params_inside_2sigma_frac"] >= 0.8,
        "{}",
        pe["params_inside_2sigma_frac"]
    );
    assert!(
        !plain.contains_key("ct0_err_final_pct"),
        "the plain FSVD estimates no parameters"
    );
    // Its estimate stays valid through the flight (the plain one's says degraded from ≈ 40 s).
    let status = status_per_second(Case::Estimated, FilterKind::FsvdPe);
    assert!(status[1..].iter().all(|s| *s == STATUS_VALID), "{status:?}");
}

/// The same mechanism with the mass as a third state (*estimated-mass*: the truth's mass 5 %
/// off too, 6 runs): the FSVD that takes the mass as right puts its error into C_T0 and is
/// overconfident; the one estimating it finds all three to well under 1 % (200 runs: 0.09 %).
#[test]
#[cfg_attr(not(feature = "slow-tests"), ignore = "slow: Monte Carlo")]
fn the_fsvd_estimating_its_mass_too_finds_it() {
    let base = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let filters = vec![FilterKind::FsvdPeMass, FilterKind::FsvdPe];
    assert_eq!(
        Case::EstimatedMass.default_filters(false),
        [FilterKind::FsvdPeMass, FilterKind::Ins]
    );
    let mc = run_monte_carlo(&base, Case::EstimatedMass, AidingSet::Thesis, &filters, 6, 2, &|| {}).expect("runs");
    let with_mass = mc.figures(&mc.filters[0]);
    let without = mc.figures(&mc.filters[1]);
    for key in ["ct0_err_final_pct", "kt_err_final_pct", "mass_err_final_pct"] {
        assert!(with_mass[key] < 0.5, "fsvd-pe-mass {key} = {}", with_mass[key]);
    }
    assert!(with_mass["pos_err_mean_m"] < 0.45, "{}", with_mass["pos_err_mean_m"]);
    assert!(with_mass["nees_vel_median"] < 5.0, "{}", with_mass["nees_vel_median"]);
    assert!(
        without["ct0_err_final_pct"] > 1.0,
        "C_T0 absorbs the mass: {}",
        without["ct0_err_final_pct"]
    );
    assert!(without["nees_vel_median"] > 20.0, "{}", without["nees_vel_median"]);
}
