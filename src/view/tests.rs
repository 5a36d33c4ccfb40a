use super::*;
use crate::messages::Estimate;
use ::foxglove::Decode;
use nalgebra::{UnitQuaternion, Vector3 as V};

fn cfg() -> RunConfig {
    RunConfig::builtin("reference-flight-v1").expect("built-in scenario")
}

fn estimate(t_ns: u64, p: [f64; 3]) -> Estimate {
    Estimate {
        t_valid_ns: t_ns,
        p_n_m: p,
        v_n_mps: [1.0, 0.0, 0.0],
        q_nb: [1.0, 0.0, 0.0, 0.0],
        cov_p_n: [4.0, 0.5, 0.25, 9.0, 0.125, 16.0],
        cov_v_n: [0.01, 0.0, 0.0, 0.01, 0.0, 0.01],
        cov_att: [1e-4, 0.0, 0.0, 1e-4, 0.0, 1e-4],
        ..Default::default()
    }
}

fn truth(t_ns: u64, p: [f64; 3]) -> TruthState {
    TruthState {
        t_valid_ns: t_ns,
        p_n_m: p,
        v_n_mps: [1.1, 0.0, 0.0],
        q_nb: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    }
}

fn derive(d: &mut Deriver, topic: &str, msg: AnyMessage) -> Vec<Derived> {
    let mut out = Vec::new();
    d.derive(topic, &msg, &mut out);
    out
}

fn topics_of(out: &[Derived]) -> Vec<&str> {
    out.iter().map(|d| d.topic.as_str()).collect()
}

/// An estimate is a point on the map where the run's frame puts it, with its covariance turned
/// from NED into LocationFix's east-north-up; a pose and a transform in `ned`.
#[test]
fn an_estimate_becomes_a_fix_a_pose_and_a_transform_at_its_place() {
    let cfg = cfg();
    let mut d = Deriver::new(&cfg);
    let p = [120.0, -10.0, -50.0];
    let out = derive(
        &mut d,
        "/estimate/fsvd",
        AnyMessage::Estimate(estimate(30 * TICK_NS, p)),
    );
    assert_eq!(
        topics_of(&out),
        ["/foxglove/fix/fsvd", "/foxglove/pose/fsvd", TF, TF],
        "the first state also sends world → ned"
    );
    let ViewMessage::Fix(fix) = &out[0].message else {
        panic!("not a fix")
    };
    let g = run_frame(&cfg).0.to_geodetic(&V::from(p));
    assert_eq!(
        (fix.latitude, fix.longitude, fix.altitude),
        (g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.height_m)
    );
    // 50 m up, less the Earth's curvature over 120 m (≈ 1 mm).
    assert!((fix.altitude - (cfg.scenario.origin.height_m + 50.0)).abs() < 1e-2);
    assert_eq!(fix.timestamp.map(|t| t.total_nanos()), Some(30 * TICK_NS));
    // NED upper triangle [nn, ne, nd, ee, ed, dd] = [4, 0.5, 0.25, 9, 0.125, 16].
    assert_eq!(
        fix.position_covariance,
        [9.0, 0.5, -0.125, 0.5, 4.0, -0.25, -0.125, -0.25, 16.0]
    );
    assert_eq!(fix.position_covariance_type, PositionCovarianceType::Known as i32);
    let ViewMessage::Transform(tf) = &out[2].message else {
        panic!("not a transform")
    };
    assert_eq!(
        (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
        (NED_FRAME, "fsvd")
    );
    assert_eq!(tf.translation.map(|v| [v.x, v.y, v.z]), Some(p));
    // Nothing without a position: a filter that has not initialised.
    let nan = estimate(31 * TICK_NS, [f64::NAN; 3]);
    assert!(derive(&mut d, "/estimate/fsvd", AnyMessage::Estimate(nan)).is_empty());
}

/// `world` is east-north-up over `ned`: north is world's y, down its −z.
#[test]
fn the_world_frame_is_east_north_up() {
    let ViewMessage::Transform(tf) = ViewMessage::Transform(world_to_ned(None)) else {
        unreachable!()
    };
    let r = tf.rotation.expect("rotation");
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r.w, r.x, r.y, r.z));
    let close = |a: V<f64>, b: V<f64>| (a - b).norm() < 1e-12;
    assert!(close(q * V::new(1.0, 0.0, 0.0), V::new(0.0, 1.0, 0.0)), "north");
    assert!(close(q * V::new(0.0, 1.0, 0.0), V::new(1.0, 0.0, 0.0)), "east");
    assert!(close(q * V::new(0.0, 0.0, 1.0), V::new(0.0, 0.0, -1.0)), "down");
}

/// The truth keeps the estimates' 100 Hz grid on the view and scores the estimate of its time:
/// the error channel's figures are the evaluation's.
#[test]
fn an_estimate_with_a_truth_of_its_time_gets_its_errors() {
    let mut d = Deriver::new(&cfg());
    let t = 10 * TICK_NS;
    assert!(derive(
        &mut d,
        "/truth/state",
        AnyMessage::TruthState(truth(t + 2_000_000, [0.0; 3]))
    )
    .is_empty());
    let truth_out = derive(
        &mut d,
        "/truth/state",
        AnyMessage::TruthState(truth(t, [1.0, 2.0, -3.0])),
    );
    assert_eq!(
        topics_of(&truth_out),
        ["/foxglove/fix/truth", "/foxglove/pose/truth", TF, TF]
    );
    let e = estimate(t, [1.5, 2.0, -3.0]);
    let out = derive(&mut d, "/estimate/ins", AnyMessage::Estimate(e));
    assert_eq!(
        topics_of(&out),
        ["/foxglove/fix/ins", "/foxglove/pose/ins", TF, "/foxglove/error/ins"],
        "world → ned only once a second"
    );
    let ViewMessage::Error(err) = &out[3].message else {
        panic!("not an error")
    };
    let expected = step_errors(&e, &truth(t, [1.0, 2.0, -3.0]), None);
    assert_eq!(err.pos_err_n_m, [-0.5, 0.0, 0.0]);
    assert!((err.pos_err_m - 0.5).abs() < 1e-12);
    assert_eq!((err.nees_pos, err.nees_vel), (expected.nees_pos, expected.nees_vel));
    // An estimate without a truth of its time has no error message.
    let later = derive(
        &mut d,
        "/estimate/ins",
        AnyMessage::Estimate(estimate(t + TICK_NS, [0.0; 3])),
    );
    assert_eq!(topics_of(&later), ["/foxglove/fix/ins", "/foxglove/pose/ins", TF]);
}

/// A GNSS fix is put on the map as received, with its σ on the diagonal; one without a
/// position is not.
#[test]
fn a_gnss_fix_keeps_its_coordinates_and_sigma() {
    let mut d = Deriver::new(&cfg());
    let gps = Gps {
        t_valid_ns: 250_000_000,
        lat_deg: 49.861,
        lon_deg: 8.681,
        height_m: 161.0,
        std_horizontal_m: 3.0,
        std_vertical_m: 5.0,
        ..Default::default()
    };
    let out = derive(&mut d, "/sensor/gps", AnyMessage::Gps(gps));
    assert_eq!(topics_of(&out), ["/foxglove/fix/gps"]);
    let ViewMessage::Fix(fix) = &out[0].message else {
        panic!("not a fix")
    };
    assert_eq!((fix.latitude, fix.longitude, fix.altitude), (49.861, 8.681, 161.0));
    assert_eq!(fix.position_covariance[0], 9.0);
    assert_eq!(fix.position_covariance[8], 25.0);
    let no_fix = Gps {
        lat_deg: f64::NAN,
        ..gps
    };
    assert!(derive(&mut d, "/sensor/gps", AnyMessage::Gps(no_fix)).is_empty());
}

/// The encoded messages decode with their schemas' types; the error JSON writes NaN as null.
#[test]
fn derived_messages_encode_in_their_channels_encoding() {
    let mut d = Deriver::new(&cfg());
    let t = 5 * TICK_NS;
    derive(&mut d, "/truth/state", AnyMessage::TruthState(truth(t, [0.0; 3])));
    let mut e = estimate(t, [0.0, 0.0, -1.0]);
    e.cov_v_n = [f64::NAN; 6];
    for msg in derive(&mut d, "/estimate/fsvd", AnyMessage::Estimate(e)) {
        let mut buf = Vec::new();
        msg.message.encode(&mut buf).expect("encode");
        let schema = msg.message.schema().expect("schema");
        match &msg.message {
            ViewMessage::Fix(f) => {
                assert_eq!(schema.name, "foxglove.LocationFix");
                assert_eq!(&LocationFix::decode(&buf[..]).expect("decode"), f);
            }
            ViewMessage::Pose(p) => assert_eq!(&PoseInFrame::decode(&buf[..]).expect("decode"), p),
            ViewMessage::Transform(f) => assert_eq!(&FrameTransform::decode(&buf[..]).expect("decode"), f),
            ViewMessage::Error(_) => {
                assert_eq!(
                    (schema.encoding.as_str(), msg.message.message_encoding()),
                    ("jsonschema", "json")
                );
                let v: serde_json::Value = serde_json::from_slice(&buf).expect("JSON");
                assert!(v["nees_vel"].is_null(), "{v}");
                assert_eq!(v["t_valid_ns"], t);
                assert_eq!(v["timestamp"]["nsec"], 50_000_000);
            }
        }
    }
}
