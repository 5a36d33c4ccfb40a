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
    for TypeLayout {
        type_name,
        size,
        fields,
        ..
    } in all_layouts()
    {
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

/// A field's name, offset and size.
type Field = (String, usize, usize);

/// A type's name, size and fields.
#[derive(Debug, PartialEq)]
struct Listed {
    name: String,
    size: usize,
    fields: Vec<Field>,
}

/// A layout listing: what the golden file says, and what each generated binding reports of
/// itself.
#[derive(Debug, PartialEq)]
struct Listing(Vec<Listed>);

impl Listing {
    fn push_field(&mut self, field: Field) {
        self.0.last_mut().expect("a type first").fields.push(field);
    }
}

fn golden_listing() -> Listing {
    let text = std::fs::read_to_string(GOLDEN).expect("golden layout file");
    let mut listing = Listing(Vec::new());
    for line in text.lines().filter(|l| !l.is_empty() && !l.starts_with('#')) {
        let words: Vec<&str> = line.split_whitespace().collect();
        if line.starts_with(' ') {
            let number = |i: usize| -> usize { words[i].parse().expect("a number") };
            listing.push_field((words[3].to_string(), number(0), number(1)));
        } else {
            listing.0.push(Listed {
                name: words[0].to_string(),
                size: words.last().expect("size").parse().expect("size"),
                fields: Vec::new(),
            });
        }
    }
    listing
}

/// Parses `type NAME SIZE ALIGN` / `field NAME OFFSET SIZE` lines; checks every alignment is
/// the Rust type's (iceoryx2 compares it too).
fn reported_listing(out: &std::process::Output, what: &str) -> Listing {
    assert!(out.status.success(), "{what}: {}", String::from_utf8_lossy(&out.stderr));
    let rust_align: std::collections::HashMap<_, _> =
        all_layouts().into_iter().map(|t| (t.type_name, t.align)).collect();
    let mut listing = Listing(Vec::new());
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        let number = |i: usize| -> usize { words[i].parse().expect("a number") };
        match words[0] {
            "type" => {
                assert_eq!(
                    Some(&number(3)),
                    rust_align.get(words[1]),
                    "{what}: alignment of {}",
                    words[1]
                );
                listing.0.push(Listed {
                    name: words[1].to_string(),
                    size: number(2),
                    fields: Vec::new(),
                });
            }
            "field" => listing.push_field((words[1].to_string(), number(2), number(3))),
            other => panic!("{what}: unexpected line `{other}`"),
        }
    }
    listing
}

/// The bindings a peer builds on (`fsvd contract`) hold every size, alignment and offset of
/// the pinned contract: the Python module as ctypes lays it out, the C header as `cc` does.
#[test]
fn generated_python_and_c_bindings_match_the_pinned_layout() {
    use fsvd::bus::bindings::{c_header, python_module};
    let golden = golden_listing();
    assert_eq!(golden.0.len(), all_layouts().len());
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("fsvd_contract.py"), python_module()).expect("write module");
    std::fs::write(dir.path().join("fsvd_contract.h"), c_header()).expect("write header");

    let python = std::process::Command::new("python3")
        .current_dir(dir.path())
        .args(["-B", "-c"])
        .arg(
            "import ctypes, fsvd_contract as c\n\
             for t in c.MESSAGE_TYPES:\n\
             \x20   print('type', t.type_name(), ctypes.sizeof(t), ctypes.alignment(t))\n\
             \x20   for name, _ in t._fields_:\n\
             \x20       f = getattr(t, name)\n\
             \x20       print('field', name, f.offset, f.size)\n",
        )
        .output()
        .expect("run python3");
    assert_eq!(
        reported_listing(&python, "python"),
        golden,
        "the Python module's layout"
    );

    let mut program =
        String::from("#include <stdio.h>\n#include <stddef.h>\n#include \"fsvd_contract.h\"\nint main(void) {\n");
    for Listed {
        name: type_name,
        fields,
        ..
    } in &golden.0
    {
        let name = type_name.rsplit('/').next().expect("a name");
        let c = format!("fsvd_{name}");
        program.push_str(&format!(
            "    printf(\"type %s %zu %zu\\n\", FSVD_{}_TYPE_NAME, sizeof({c}), _Alignof({c}));\n",
            name.to_uppercase()
        ));
        for (field, _, _) in fields {
            program.push_str(&format!(
                "    printf(\"field {field} %zu %zu\\n\", offsetof({c}, {field}), sizeof((({c} *)0)->{field}));\n"
            ));
        }
    }
    program.push_str("    return 0;\n}\n");
    std::fs::write(dir.path().join("layout.c"), program).expect("write program");
    let cc = std::process::Command::new("cc")
        .current_dir(dir.path())
        .args([
            "-std=c11",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-o",
            "layout",
            "layout.c",
        ])
        .output()
        .expect("run cc");
    assert!(cc.status.success(), "cc: {}", String::from_utf8_lossy(&cc.stderr));
    let c = std::process::Command::new(dir.path().join("layout"))
        .output()
        .expect("run the C program");
    assert_eq!(reported_listing(&c, "C"), golden, "the C header's layout");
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
            aid_outages: Vec::new(),
            car: false,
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

/// A log recorded under contract v1 (the golden log as it was before the FSVD's closed-form
/// Jacobians), whose `Health` had no per-reason counts: its health topics read by the v1
/// layout (they were another program's type to a reader of v2 only, and left out), with the
/// counts v1 kept and 0 for the rest.
#[test]
fn a_v1_log_reads_its_health_by_the_v1_layout() {
    let log = McapLog::open(std::path::Path::new("tests/data/contract-v1-stepped-4s.mcap")).expect("open");
    let contents = log.read();
    let meta = contents.run_metadata().expect("metadata");
    assert_eq!(meta["contract_version"], "1");
    assert!(
        contents.foreign.is_empty(),
        "left out as foreign: {:?}",
        contents.foreign
    );
    assert!(contents.skipped.is_empty(), "skipped: {:?}", contents.skipped);
    let health: Vec<(&str, Health)> = contents
        .messages
        .iter()
        .filter_map(|m| match m.message {
            AnyMessage::Health(h) => Some((m.topic.as_str(), h)),
            _ => None,
        })
        .collect();
    assert!(health.len() >= 40, "{} health messages", health.len());
    for (topic, h) in &health {
        assert_eq!(h.contract_version, 1, "{topic}");
        assert!(h.pid > 0, "{topic}");
        assert_eq!((h.rejected_future, h.duplicate_by_input), (0, [0; 8]), "{topic}");
    }
    let last_fsvd = health
        .iter()
        .rev()
        .find(|(t, _)| *t == "/health/estimate-fsvd")
        .expect("the FSVD's health");
    assert_eq!(
        last_fsvd.1.ticks, 400,
        "4 s at 100 Hz, the last tick reporting before its count"
    );
}
