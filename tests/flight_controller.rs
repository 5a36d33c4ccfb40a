//! The flight controller flies reference-flight-v1 on truth feedback (docs/design.md, "Models").

use fsvd::config::RunConfig;
use fsvd::messages::topics::Sink;
use fsvd::messages::topics::{self, AnyMessage};
use fsvd::messages::{MotorCommand, TruthState};
use fsvd::scenario::trajectory::reference_flight_v1;
use fsvd::sim::offline::OfflineRun;
use std::convert::Infallible;

#[derive(Default)]
struct Collect {
    truth: Vec<TruthState>,
    commands: Vec<MotorCommand>,
}

impl Sink for Collect {
    type Error = Infallible;
    fn publish(&mut self, topic: &str, message: AnyMessage) -> Result<(), Infallible> {
        match message {
            AnyMessage::TruthState(t) if topic == topics::TRUTH_STATE => self.truth.push(t),
            AnyMessage::MotorCommand(c) => self.commands.push(c),
            _ => {}
        }
        Ok(())
    }
}

fn fly() -> Collect {
    let cfg = RunConfig::builtin("reference-flight-v1").expect("built-in scenario");
    let mut sink = Collect::default();
    let Ok(()) = OfflineRun::new(&cfg).run(&mut sink);
    sink
}

#[test]
fn tracks_the_reference_flight_within_1_m_rms_after_take_off() {
    let run = fly();
    let lift_off = run
        .truth
        .iter()
        .find(|t| t.on_ground == 0)
        .expect("never lifted off")
        .t_valid_ns as f64
        * 1e-9;
    assert!((25.0..27.0).contains(&lift_off), "lift-off at {lift_off} s");
    let errors: Vec<f64> = run
        .truth
        .iter()
        .filter(|t| t.t_valid_ns as f64 * 1e-9 > lift_off)
        .map(|t| {
            let r = reference_flight_v1(t.t_valid_ns as f64 * 1e-9);
            let d = [t.p_n_m[0] - r.p_n.x, t.p_n_m[1] - r.p_n.y, t.p_n_m[2] - r.p_n.z];
            d.iter().map(|x| x * x).sum::<f64>()
        })
        .collect();
    let rms = (errors.iter().sum::<f64>() / errors.len() as f64).sqrt();
    let worst = errors.iter().cloned().fold(0.0, f64::max).sqrt();
    eprintln!("tracking after lift-off at {lift_off:.2} s: RMS {rms:.3} m, worst {worst:.3} m");
    assert!(rms < 1.0, "tracking RMS {rms} m");
    let last = run.truth.last().expect("truth");
    assert!(
        (last.p_n_m[0] - 120.0).abs() < 1.0 && (last.p_n_m[2] + 50.0).abs() < 1.0,
        "ends at {:?}",
        last.p_n_m
    );
}

#[test]
fn commands_are_stamped_for_the_next_tick_and_landed_clears_at_weight() {
    let run = fly();
    // The initial command applies from t = 0; the one computed at tick k is valid at t_{k+1}.
    for (k, c) in run.commands.iter().enumerate() {
        assert_eq!(c.t_valid_ns, k as u64 * 10_000_000, "command {k}");
        if k > 0 {
            assert_eq!(c.t_pub_ns + 10_000_000, c.t_valid_ns);
        }
        assert!(c.voltage_v.iter().all(|u| (0.0..=14.8).contains(u)));
    }
    let first_airborne = run
        .commands
        .iter()
        .position(|c| c.landed == 0)
        .expect("landed never cleared");
    let t = run.commands[first_airborne].t_valid_ns as f64 * 1e-9;
    assert!(t >= 25.0, "landed cleared before take-off time: {t} s");
    assert!(
        run.commands[first_airborne..].iter().all(|c| c.landed == 0),
        "landed set again in flight"
    );
    // While landed, the vehicle is on the ground.
    let truth_at = |t_ns: u64| run.truth.iter().find(|s| s.t_valid_ns == t_ns).expect("truth sample");
    assert_eq!(truth_at(run.commands[first_airborne - 1].t_valid_ns).on_ground, 1);
}
