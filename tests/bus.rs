//! The bus layer over iceoryx2 shared memory: typed contract messages, sequence stamping,
//! loss detection, blocking receive, and isolation between runs by prefix. Every test uses
//! its own prefix: services that share a name interfere silently (docs/design.md, "Pitfalls").

use fsvd::bus::{Bus, BusLimits};
use fsvd::messages::{Baro, Imu};
use std::time::{Duration, Instant};

fn prefix(test: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("fsvd-test-{test}-{}-{nanos}", std::process::id())
}

#[test]
fn messages_cross_with_their_sequence_and_publication_time() {
    let bus = Bus::new(&prefix("roundtrip"), BusLimits::default()).expect("bus");
    let mut subscriber = bus.subscriber::<Imu>("/sensor/imu").expect("subscriber");
    let mut publisher = bus.publisher::<Imu>("/sensor/imu").expect("publisher");
    for k in 0..10u64 {
        let imu = Imu {
            t_valid_ns: k * 10_000_000,
            accel_b_mps2: [k as f64, f64::NAN, -9.81],
            ..Default::default()
        };
        publisher.send(imu, k * 10_000_000 + 1_000).expect("send");
    }
    let mut received = Vec::new();
    while let Some(m) = subscriber.try_receive().expect("receive") {
        received.push(m);
    }
    assert_eq!(received.len(), 10);
    for (k, m) in received.iter().enumerate() {
        assert_eq!(
            (m.seq, m.t_valid_ns, m.t_pub_ns),
            (k as u64, k as u64 * 10_000_000, k as u64 * 10_000_000 + 1_000)
        );
        assert_eq!(m.accel_b_mps2[0], k as f64);
        assert!(m.accel_b_mps2[1].is_nan(), "NaN did not survive shared memory");
    }
    assert_eq!(subscriber.lost, 0);
}

#[test]
fn a_slow_subscriber_loses_the_oldest_samples_and_counts_them() {
    let limits = BusLimits {
        subscriber_buffer: 4,
        ..BusLimits::default()
    };
    let bus = Bus::new(&prefix("overflow"), limits).expect("bus");
    let mut subscriber = bus.subscriber::<Baro>("/sensor/baro").expect("subscriber");
    let mut publisher = bus.publisher::<Baro>("/sensor/baro").expect("publisher");
    publisher.send(Baro::default(), 0).expect("send");
    assert!(subscriber.try_receive().expect("receive").is_some());
    // Ten more without reading: the publisher is never blocked, the buffer keeps the newest four.
    for k in 1..=10 {
        publisher
            .send(
                Baro {
                    pressure_pa: k as f64,
                    ..Default::default()
                },
                k,
            )
            .expect("send never blocks");
    }
    let mut last = None;
    while let Some(m) = subscriber.try_receive().expect("receive") {
        last = Some(m);
    }
    assert_eq!(last.map(|m| m.seq), Some(10));
    assert_eq!(subscriber.lost, 6, "lost samples not counted from the sequence gap");
}

#[test]
fn a_subscriber_blocks_until_a_publication_without_polling() {
    let bus = Bus::new(&prefix("wait"), BusLimits::default()).expect("bus");
    let mut subscriber = bus.subscriber::<Imu>("/sensor/imu").expect("subscriber");
    let mut publisher = bus.publisher::<Imu>("/sensor/imu").expect("publisher");
    // Nothing published: the wait ends on its timeout with no notification.
    let start = Instant::now();
    assert_eq!(subscriber.wait(Duration::from_millis(50)).expect("wait"), 0);
    assert!(
        start.elapsed() >= Duration::from_millis(40),
        "returned before its timeout"
    );
    publisher.send(Imu::default(), 0).expect("send");
    assert!(
        subscriber.wait(Duration::from_secs(5)).expect("wait") >= 1,
        "notification not seen"
    );
    assert!(subscriber.try_receive().expect("receive").is_some());
}

#[test]
fn runs_with_different_prefixes_do_not_see_each_other() {
    let a = Bus::new(&prefix("iso-a"), BusLimits::default()).expect("bus a");
    let b = Bus::new(&prefix("iso-b"), BusLimits::default()).expect("bus b");
    assert_ne!(a.service_name("/sensor/imu"), b.service_name("/sensor/imu"));
    let mut sub_a = a.subscriber::<Imu>("/sensor/imu").expect("subscriber a");
    let mut sub_b = b.subscriber::<Imu>("/sensor/imu").expect("subscriber b");
    let mut pub_a = a.publisher::<Imu>("/sensor/imu").expect("publisher a");
    pub_a
        .send(
            Imu {
                t_valid_ns: 7,
                ..Default::default()
            },
            7,
        )
        .expect("send");
    assert_eq!(sub_a.try_receive().expect("receive").map(|m| m.t_valid_ns), Some(7));
    assert!(
        sub_b.try_receive().expect("receive").is_none(),
        "cross-talk between runs"
    );
    assert!(Bus::new("bad prefix/with space", BusLimits::default()).is_err());
}
