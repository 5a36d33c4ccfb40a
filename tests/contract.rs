//! The message contract: pinned layout, and bit-exact round trips through CDR and MCAP.

use fsvd::filters::{AidingSet, FilterKind};
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::*;
use fsvd::recording::{McapLog, McapLogWriter, RunMetadata, RunSetup};
use rand::{Rng, SeedableRng};

const GOLDEN: &str = "tests/golden/contract_layout.txt";

/// Sizes and offsets are a public contract: peers in C++ or Python mirror them. A change here
/// must be deliberate — bump CONTRACT_VERSION and regenerate the golden file with
/// `FSVD_BLESS=1 cargo test --test contract`.
#[test]
fn layout_matches_the_pinned_contract() {
    let actual = layout_document();
    if std::env::var_os("FSVD_BLESS").is_some() {
        std::fs::write(GOLDEN, &actual).expect("write golden layout");
    }
    let pinned = std::fs::read_to_string(GOLDEN).expect("golden layout file");
    assert_eq!(
        actual, pinned,
        "message layout changed: bump CONTRACT_VERSION and regenerate {GOLDEN}"
    );
    assert!(pinned.contains(&format!("contract v{CONTRACT_VERSION}")));
}

#[test]
fn no_type_has_interior_padding_and_names_carry_the_version() {
    for (type_name, _, size, fields) in all_layouts() {
        assert!(
            type_name.starts_with(&format!("fsvd/v{CONTRACT_VERSION}/")),
            "{type_name}"
        );
        let mut end = 0;
        for f in &fields {
            assert_eq!(f.offset, end, "{type_name}.{}: padding before it", f.name);
            end = f.offset + f.size;
        }
        assert!(size - end < 8, "{type_name}: {} bytes of tail padding", size - end);
        assert_eq!(&fields[0].name, &"t_valid_ns");
        assert_eq!(&fields[1].name, &"t_pub_ns");
        assert_eq!(&fields[2].name, &"seq");
    }
}

/// One message of every type, built from random bytes: NaN payloads, infinities, subnormals
/// and extreme integers all occur.
fn random_messages(seed: u64) -> Vec<AnyMessage> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let templates: Vec<AnyMessage> = vec![
        Imu::default().into(),
        Baro::default().into(),
        Mag::default().into(),
        Gps::default().into(),
        MotorSpeed::default().into(),
        Odometer::default().into(),
        MotorCommand::default().into(),
        TruthState::default().into(),
        TruthImuError::default().into(),
        TruthBaroError::default().into(),
        ReferenceState::default().into(),
        Estimate::default().into(),
        Innovation::default().into(),
        Health::default().into(),
        Clock::default().into(),
        Ack::default().into(),
    ];
    templates
        .iter()
        .map(|t| {
            let mut bytes = Vec::new();
            t.encode_cdr(&mut bytes);
            for b in bytes.iter_mut().skip(4) {
                *b = rng.random();
            }
            AnyMessage::decode(t.schema_name(), &bytes).expect("random body decodes")
        })
        .collect()
}

fn encoded(m: &AnyMessage) -> Vec<u8> {
    let mut out = Vec::new();
    m.encode_cdr(&mut out);
    out
}

#[test]
fn cdr_round_trips_every_type_bit_for_bit() {
    for seed in 0..50 {
        for m in random_messages(seed) {
            let bytes = encoded(&m);
            let back = AnyMessage::decode(m.schema_name(), &bytes).expect("decode");
            assert_eq!(encoded(&back), bytes, "{}", m.schema_name());
        }
    }
    // Explicit extremes, NaN with a payload among them.
    let odd = f64::from_bits(0x7ff8_dead_beef_0001);
    let imu = Imu {
        t_valid_ns: u64::MAX,
        t_pub_ns: 0,
        seq: 1 << 63,
        accel_b_mps2: [odd, f64::INFINITY, f64::NEG_INFINITY],
        gyro_b_radps: [f64::MIN_POSITIVE / 2.0, f64::MAX, -0.0],
    };
    let mut bytes = Vec::new();
    imu.encode_cdr(&mut bytes);
    let back = Imu::decode_cdr(&bytes).expect("decode");
    assert_eq!(back.accel_b_mps2[0].to_bits(), odd.to_bits());
    assert_eq!(back.gyro_b_radps[2].to_bits(), (-0.0f64).to_bits());
    assert_eq!(back.t_valid_ns, u64::MAX);
}

#[test]
fn cdr_decoding_refuses_damaged_payloads() {
    let mut bytes = Vec::new();
    Gps::default().encode_cdr(&mut bytes);
    assert!(matches!(
        Gps::decode_cdr(&bytes[..bytes.len() - 1]),
        Err(cdr::CdrError::Truncated { .. })
    ));
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(matches!(Gps::decode_cdr(&longer), Err(cdr::CdrError::TrailingBytes(1))));
    let mut big_endian = bytes.clone();
    big_endian[1] = 0x00;
    assert!(matches!(
        Gps::decode_cdr(&big_endian),
        Err(cdr::CdrError::BadEncapsulation(_))
    ));
    assert!(AnyMessage::decode("fsvd_msgs/Nope", &bytes).is_err());
}

#[test]
fn mcap_round_trips_every_type_bit_for_bit_with_metadata() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("all.mcap");
    let metadata = RunMetadata {
        seed: 42,
        scenario: "test".into(),
        config_toml: "a = 1".into(),
        clock_mode: "offline".into(),
        git_revision: "abc".into(),
        contract_version: CONTRACT_VERSION,
        command_line: "fsvd test".into(),
        feedback: Some("ins".into()),
        setup: RunSetup {
            aiding: Some(AidingSet::Full),
            filters: vec![FilterKind::Fsvd, FilterKind::Ins],
            gnss_outages: Vec::new(),
        },
    };
    let mut writer = McapLogWriter::create(&path, &metadata).expect("create");
    let mut written = Vec::new();
    for seed in 0..20u64 {
        for (i, m) in random_messages(seed).into_iter().enumerate() {
            let topic = format!("/test/{i}");
            let log_time = seed * 1_000_000_000 + i as u64;
            writer.write(&topic, &m, log_time).expect("write");
            written.push((topic, log_time, m));
        }
    }
    writer.finish().expect("finish");
    let log = McapLog::open(&path).expect("open");
    let read = log.messages().expect("read");
    assert_eq!(read.len(), written.len());
    for (r, (topic, log_time, m)) in read.iter().zip(&written) {
        assert_eq!(&r.topic, topic);
        assert_eq!(r.log_time_ns, *log_time);
        assert_eq!(r.publish_time_ns, m.t_pub_ns());
        assert_eq!(encoded(&r.message), encoded(m), "{topic}");
    }
    let meta = log.run_metadata().expect("metadata").expect("has run metadata");
    assert_eq!(meta["seed"], "42");
    assert_eq!(meta["contract_version"], CONTRACT_VERSION.to_string());
    assert_eq!(meta["clock_mode"], "offline");
    assert_eq!(meta["feedback"], "ins");
    assert_eq!(RunSetup::from_record(&meta), Ok(metadata.setup));
}
