//! The vehicle flown on the FSVD's own estimate, offline: a seed that came down within seconds
//! of take-off before the ground was in the FSVD's model now flies the reference, a vehicle
//! whose thrust the model underrates by 2σ lifts off and flies on `fsvd-pe`, and after a
//! touch-down the estimate stands still with the truth.

use fsvd::config::RunConfig;
use fsvd::eval::montecarlo::Case;
use fsvd::eval::tracking::TrackingMonitor;
use fsvd::filters::{filter_context, make_filter, AidingSet, FilterKind};
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::topics::Sink;
use fsvd::messages::{Estimate, TruthState, STATUS_VALID};
use fsvd::sim::offline::OfflineRun;
use nalgebra::Vector3;

/// The truth's tracking, and every estimate of the flying filter with the truth valid at its
/// time.
struct Recorder {
    topic: String,
    tracking: TrackingMonitor,
    truth: Option<TruthState>,
    pairs: Vec<(Estimate, TruthState)>,
}

impl Sink for Recorder {
    type Error = std::convert::Infallible;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), Self::Error> {
        match message {
            AnyMessage::TruthState(t) => {
                self.tracking.observe(&t);
                self.truth = Some(t);
            }
            AnyMessage::Estimate(e) if topic == self.topic => {
                if let Some(t) = self.truth.filter(|t| t.t_valid_ns == e.t_valid_ns) {
                    self.pairs.push((e, t));
                }
            }
            _ => {}
        }
        Ok(())
    }
}

fn fly_on_the_fsvd(scenario: &str, seed: u64) -> Recorder {
    fly_on(scenario, seed, Case::Identical, FilterKind::Fsvd)
}

/// One offline run of `case` flown on `filter`'s estimate.
fn fly_on(scenario: &str, seed: u64, case: Case, filter: FilterKind) -> Recorder {
    let mut base = RunConfig::builtin(scenario).expect("built-in scenario");
    base.controller.feedback = filter.name().to_string();
    let (cfg, nominal) = case.configure(&base, seed);
    let ctx = filter_context(&nominal, AidingSet::Thesis);
    let mut run = OfflineRun::with_filters(&cfg, vec![make_filter(filter, &ctx)]).expect("run");
    let mut recorder = Recorder {
        topic: format!("/estimate/{}", filter.name()),
        tracking: TrackingMonitor::new(&cfg).expect("a quadrotor follows a demand"),
        truth: None,
        pairs: Vec::new(),
    };
    let Ok(()) = run.run(&mut recorder);
    recorder
}

fn position_error(e: &Estimate, t: &TruthState) -> f64 {
    (Vector3::from(e.p_n_m) - Vector3::from(t.p_n_m)).norm()
}

#[test]
fn a_seed_that_came_down_on_its_own_estimate_now_flies_the_reference() {
    // Seed 1 tilted past 60° at 25.9 s when the FSVD held the vehicle still on the ground.
    let r = fly_on_the_fsvd("reference-flight-v1", 1);
    let tracking = r.tracking.result();
    assert!(!tracking.crashed(), "crashed: {:?}", tracking.crash);
    assert!(
        tracking.err_mean_m < 1.0,
        "tracked the demand to {} m",
        tracking.err_mean_m
    );
    let window: Vec<f64> = r
        .pairs
        .iter()
        .filter(|(e, _)| e.t_valid_ns >= 30_000_000_000)
        .map(|(e, t)| position_error(e, t))
        .collect();
    let mean = window.iter().sum::<f64>() / window.len() as f64;
    assert!(mean < 0.6, "FSVD window mean {mean} m");
}

#[test]
fn a_vehicle_stronger_than_its_model_lifts_off_and_flies_on_fsvd_pe() {
    // Seed 55 of the estimated case: the truth left the ground at 93 % of the model's weight
    // while the model stood with the gyroscope refused, and tipped to 30° in 1.5 s.
    let r = fly_on("reference-flight-v1", 55, Case::Estimated, FilterKind::FsvdPe);
    let tracking = r.tracking.result();
    assert!(!tracking.crashed(), "crashed: {:?}", tracking.crash);
    let errors: Vec<f64> = r
        .pairs
        .iter()
        .filter(|(e, _)| e.t_valid_ns >= 25_000_000_000)
        .map(|(e, t)| position_error(e, t))
        .collect();
    let worst = errors.iter().copied().fold(0.0, f64::max);
    assert!(worst < 2.0, "fsvd-pe position error up to {worst} m from 25 s");
}

#[test]
fn after_a_touch_down_the_estimate_stands_still_with_the_truth() {
    let r = fly_on_the_fsvd("takeoff-landing-v1", 2);
    assert!(
        !r.tracking.result().crashed(),
        "crashed: {:?}",
        r.tracking.result().crash
    );
    // The first touch-down: the demand reaches the ground at 70 s, the second take-off is at
    // 80 s; the truth stands from the touch-down on.
    let touchdown = r
        .pairs
        .iter()
        .find(|(e, t)| e.t_valid_ns >= 69_000_000_000 && t.on_ground != 0)
        .map(|(e, _)| e.t_valid_ns)
        .expect("the truth touches down");
    let standing: Vec<&(Estimate, TruthState)> = r
        .pairs
        .iter()
        .filter(|(e, _)| e.t_valid_ns >= touchdown + 1_000_000_000 && e.t_valid_ns < 80_000_000_000)
        .collect();
    assert!(standing.len() > 500, "{} standing ticks", standing.len());
    for (e, t) in standing {
        let dv = (Vector3::from(e.v_n_mps) - Vector3::from(t.v_n_mps)).norm();
        let at = e.t_valid_ns as f64 * 1e-9;
        assert!(t.on_ground != 0, "the truth left the ground at {at} s");
        assert!(dv < 0.05, "velocity error {dv} m/s at {at} s");
        assert_eq!(e.status, STATUS_VALID, "status at {at} s");
        assert_eq!(e.landed, 1, "the estimate does not stand at {at} s");
    }
}
