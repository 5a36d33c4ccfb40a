//! The contract as a Python module and a C header (`fsvd contract --python | --c-header`), for
//! a peer written in another language (CONTRACT.md, "Connecting").
//!
//! Everything here is read from the definitions that make the Rust side: the field lists of
//! the message structs (`Message::layout`, offsets by `offset_of!`), the constant tables that
//! `contract_constants!` builds beside the constants, the topic names, and the service settings
//! every fsvd process opens with (`BusLimits::default`, `SAFE_OVERFLOW`). `tests/contract.rs`
//! compiles both outputs and holds every size and offset to `tests/golden/contract_layout.txt`.

use super::{BusLimits, SAFE_OVERFLOW};
use crate::messages::cdr::Scalar;
use crate::messages::topics::{self, SensorRank};
use crate::messages::*;
use std::fmt::Write;

/// A number, a string or a flag of the contract, as both bindings spell it.
enum Value {
    Int(u64),
    Text(String),
    Flag(bool),
}

struct Item {
    name: String,
    value: Value,
    doc: String,
}

struct Section {
    title: String,
    items: Vec<Item>,
}

fn item(name: impl Into<String>, value: Value, doc: impl Into<String>) -> Item {
    Item {
        name: name.into(),
        value,
        doc: doc.into(),
    }
}

/// The constant tables, in the order CONTRACT.md explains them.
const GROUPS: [ConstantGroup; 11] = [
    SIZES,
    STATUSES,
    VERDICTS,
    topics::AIDS,
    param::PARAM_IDS,
    MAG_UNITS,
    GPS_FLAGS,
    GPS_FIX_TYPES,
    COMMAND_MODES,
    REFERENCE_FRAMES,
    CLOCK_MODES,
];

/// Every named value of the contract, in sections.
fn sections() -> Vec<Section> {
    let limits = BusLimits::default();
    let mut out = vec![Section {
        title: "contract version: part of every type name; also in Health.contract_version".into(),
        items: vec![item(
            "CONTRACT_VERSION",
            Value::Int(CONTRACT_VERSION.into()),
            "Bumped on any change of a type's layout or meaning.",
        )],
    }];
    out.push(Section {
        title: "service settings every fsvd process opens each service with (CONTRACT.md, \"Services\")".into(),
        items: vec![
            item(
                "SERVICE_MAX_PUBLISHERS",
                Value::Int(limits.max_publishers as u64),
                "publish-subscribe: max publishers",
            ),
            item(
                "SERVICE_MAX_SUBSCRIBERS",
                Value::Int(limits.max_subscribers as u64),
                "publish-subscribe: max subscribers",
            ),
            item(
                "SERVICE_MAX_NODES",
                Value::Int(limits.max_nodes as u64),
                "publish-subscribe: max nodes",
            ),
            item(
                "SERVICE_SUBSCRIBER_MAX_BUFFER_SIZE",
                Value::Int(limits.subscriber_buffer as u64),
                "publish-subscribe: subscriber_max_buffer_size, and each fsvd subscriber's buffer_size",
            ),
            item(
                "SERVICE_SAFE_OVERFLOW",
                Value::Flag(SAFE_OVERFLOW),
                "publish-subscribe: enable_safe_overflow (must be equal, not only at least)",
            ),
            item(
                "EVENT_MAX_NOTIFIERS",
                Value::Int(limits.max_notifiers as u64),
                "event: max notifiers",
            ),
            item(
                "EVENT_MAX_LISTENERS",
                Value::Int(limits.max_listeners as u64),
                "event: max listeners",
            ),
            item(
                "EVENT_MAX_NODES",
                Value::Int(limits.max_nodes as u64),
                "event: max nodes",
            ),
        ],
    });
    let mut fixed = vec![
        ("TOPIC_MOTOR_COMMAND", topics::MOTOR_COMMAND, MotorCommand::TYPE_NAME),
        ("TOPIC_IMU", topics::IMU, Imu::TYPE_NAME),
        ("TOPIC_MOTOR_SPEED", topics::MOTOR_SPEED, MotorSpeed::TYPE_NAME),
        ("TOPIC_BARO", topics::BARO, Baro::TYPE_NAME),
        ("TOPIC_MAG", topics::MAG, Mag::TYPE_NAME),
        ("TOPIC_GPS", topics::GPS, Gps::TYPE_NAME),
        ("TOPIC_ODOMETER", topics::ODOMETER, Odometer::TYPE_NAME),
        ("TOPIC_CLOCK", topics::CLOCK, Clock::TYPE_NAME),
        ("TOPIC_ACK", topics::ACK, Ack::TYPE_NAME),
        ("TOPIC_TRUTH_STATE", topics::TRUTH_STATE, TruthState::TYPE_NAME),
        (
            "TOPIC_TRUTH_IMU_ERROR",
            topics::TRUTH_IMU_ERROR,
            TruthImuError::TYPE_NAME,
        ),
        (
            "TOPIC_TRUTH_BARO_ERROR",
            topics::TRUTH_BARO_ERROR,
            TruthBaroError::TYPE_NAME,
        ),
        (
            "TOPIC_REFERENCE_STATE",
            topics::REFERENCE_STATE,
            ReferenceState::TYPE_NAME,
        ),
    ]
    .into_iter()
    .map(|(name, topic, ty)| item(name, Value::Text(topic.into()), format!("carries {ty}")))
    .collect::<Vec<_>>();
    fixed.extend([
        item(
            "TOPIC_ESTIMATE_PREFIX",
            Value::Text(topics::estimate("")),
            format!("+ filter name (fsvd, ins, ...): carries {}", Estimate::TYPE_NAME),
        ),
        item(
            "TOPIC_INNOVATION_PREFIX",
            Value::Text(topics::innovation("")),
            format!("+ filter name: carries {}", Innovation::TYPE_NAME),
        ),
        item(
            "TOPIC_HEALTH_PREFIX",
            Value::Text(topics::health("")),
            format!(
                "+ process name (truth, estimate-ins, ...): carries {}",
                Health::TYPE_NAME
            ),
        ),
    ]);
    out.push(Section {
        title: "topics: the service name is the run's prefix followed by the topic".into(),
        items: fixed,
    });
    out.push(Section {
        title: "Innovation.source (sensors), and the bit (1 << value) of Estimate.fresh_inputs".into(),
        items: (0..)
            .map_while(|rank| SensorRank::name_of(rank).map(|name| (rank, name)))
            .map(|(rank, name)| {
                item(
                    format!("SOURCE_{}", name.to_uppercase()),
                    Value::Int(rank.into()),
                    format!("{name}: fusion rank {rank} among samples of the same time"),
                )
            })
            .collect(),
    });
    for group in GROUPS {
        out.push(Section {
            title: group.title.into(),
            items: group
                .items
                .iter()
                .map(|c| {
                    item(
                        format!("{}{}", group.prefix, c.name),
                        Value::Int(c.value),
                        one_line(c.doc),
                    )
                })
                .collect(),
        });
    }
    out
}

/// A doc comment (one `///` line per line, each with its leading space) as one line.
fn one_line(doc: &str) -> String {
    doc.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The Rust struct's name, which both bindings use: the type name's last part.
fn struct_name(type_name: &str) -> &str {
    type_name.rsplit('/').next().unwrap_or(type_name)
}

fn python_scalar(s: Scalar) -> &'static str {
    match s {
        Scalar::U8 => "ctypes.c_uint8",
        Scalar::U16 => "ctypes.c_uint16",
        Scalar::U32 => "ctypes.c_uint32",
        Scalar::U64 => "ctypes.c_uint64",
        Scalar::I32 => "ctypes.c_int32",
        Scalar::I64 => "ctypes.c_int64",
        Scalar::F32 => "ctypes.c_float",
        Scalar::F64 => "ctypes.c_double",
    }
}

fn c_scalar(s: Scalar) -> &'static str {
    match s {
        Scalar::U8 => "uint8_t",
        Scalar::U16 => "uint16_t",
        Scalar::U32 => "uint32_t",
        Scalar::U64 => "uint64_t",
        Scalar::I32 => "int32_t",
        Scalar::I64 => "int64_t",
        Scalar::F32 => "float",
        Scalar::F64 => "double",
    }
}

/// A string as a literal both Python and C read the same (the contract's are ASCII).
fn quoted(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' | '\\' => {
                out.push('\\');
                out.push(c);
            }
            c if c.is_ascii_graphic() || c == ' ' => out.push(c),
            c => {
                let _ = write!(out, "\\x{:02x}", c as u32);
            }
        }
    }
    out.push('"');
    out
}

/// The Python module: one `ctypes.Structure` per type, with `type_name()` as the PyPI
/// `iceoryx2` package asks a payload type for it, the constants, and service openers that
/// apply the settings.
pub fn python_module() -> String {
    let mut py = String::new();
    let _ = writeln!(
        py,
        "\"\"\"The fsvd bus contract v{CONTRACT_VERSION} for Python peers (CONTRACT.md).

Generated by `fsvd contract --python` from the definitions that make fsvd's own types: do not
edit, generate it anew. Needs only ctypes; the service openers import the PyPI `iceoryx2`
package (same version as fsvd's, 0.10) when called.
\"\"\"

import ctypes
"
    );
    for section in sections() {
        let _ = writeln!(py, "# {}", section.title);
        for it in section.items {
            let value = match it.value {
                Value::Int(v) => v.to_string(),
                Value::Text(t) => quoted(&t),
                Value::Flag(b) => if b { "True" } else { "False" }.to_string(),
            };
            let _ = writeln!(py, "{} = {value}  # {}", it.name, it.doc);
        }
        py.push('\n');
    }
    let all = all_layouts();
    for t in &all {
        let name = struct_name(t.type_name);
        py.push('\n');
        for line in t.doc.lines() {
            let _ = writeln!(py, "#{line}");
        }
        let _ = writeln!(py, "class {name}(ctypes.Structure):");
        let _ = writeln!(py, "    _fields_ = [");
        for f in &t.fields {
            let ty = match f.len {
                None => python_scalar(f.scalar).to_string(),
                Some(n) => format!("{} * {n}", python_scalar(f.scalar)),
            };
            let doc = one_line(f.doc);
            let comment = if doc.is_empty() {
                String::new()
            } else {
                format!("  # {doc}")
            };
            let _ = writeln!(py, "        (\"{}\", {ty}),{comment}", f.name);
        }
        let _ = writeln!(py, "    ]\n");
        let _ = writeln!(py, "    @staticmethod");
        let _ = writeln!(py, "    def type_name() -> str:");
        let _ = writeln!(
            py,
            "        \"\"\"The iceoryx2 type name; iceoryx2 also compares the size ({}) and alignment.\"\"\"",
            t.size
        );
        let _ = writeln!(py, "        return {}\n", quoted(t.type_name));
    }
    let names: Vec<&str> = all.iter().map(|t| struct_name(t.type_name)).collect();
    let _ = writeln!(
        py,
        "
# Every message type, in the order of tests/golden/contract_layout.txt.
MESSAGE_TYPES = ({},)


def open_publish_subscribe(node, service_name, message_type):
    \"\"\"The publish-subscribe service `service_name` (run prefix + topic) of `message_type`,
    opened or created with the settings every fsvd process uses, so that whichever side comes
    first creates a service the other can open.\"\"\"
    import iceoryx2 as iox2

    return (
        node.service_builder(iox2.ServiceName.new(service_name))
        .publish_subscribe(message_type)
        .max_publishers(SERVICE_MAX_PUBLISHERS)
        .max_subscribers(SERVICE_MAX_SUBSCRIBERS)
        .max_nodes(SERVICE_MAX_NODES)
        .subscriber_max_buffer_size(SERVICE_SUBSCRIBER_MAX_BUFFER_SIZE)
        .enable_safe_overflow(SERVICE_SAFE_OVERFLOW)
        .open_or_create()
    )


def open_event(node, service_name):
    \"\"\"The event service of the same name, notified after every publication: what a
    subscriber blocks on (iceoryx2 subscribers have no file descriptor).\"\"\"
    import iceoryx2 as iox2

    return (
        node.service_builder(iox2.ServiceName.new(service_name))
        .event()
        .max_notifiers(EVENT_MAX_NOTIFIERS)
        .max_listeners(EVENT_MAX_LISTENERS)
        .max_nodes(EVENT_MAX_NODES)
        .open_or_create()
    )",
        names.join(", ")
    );
    py
}

/// The C header: one plain struct per type (with `IOX2_TYPE_NAME` for iceoryx2's C++
/// bindings), its size checked at compile time, and the constants as macros.
pub fn c_header() -> String {
    let mut h = String::new();
    let _ = writeln!(
        h,
        "/* The fsvd bus contract v{CONTRACT_VERSION} for C and C++ peers (CONTRACT.md).
 *
 * Generated by `fsvd contract --c-header` from the definitions that make fsvd's own types: do
 * not edit, generate it anew. Every struct has natural alignment and no interior padding; the
 * iceoryx2 type name of struct fsvd_X is FSVD_X_TYPE_NAME (and X::IOX2_TYPE_NAME in C++). */

#ifndef FSVD_CONTRACT_H
#define FSVD_CONTRACT_H

#include <stdint.h>

#ifdef __cplusplus
#define FSVD_STATIC_ASSERT(condition, message) static_assert(condition, message)
#else
#define FSVD_STATIC_ASSERT(condition, message) _Static_assert(condition, message)
#endif
"
    );
    for section in sections() {
        let _ = writeln!(h, "/* {} */", comment_safe(&section.title));
        for it in section.items {
            let value = match it.value {
                Value::Int(v) if v > u64::from(u32::MAX) => format!("{v}ULL"),
                Value::Int(v) => format!("{v}u"),
                Value::Text(t) => quoted(&t),
                Value::Flag(b) => u8::from(b).to_string(),
            };
            let _ = writeln!(h, "#define FSVD_{} {value} /* {} */", it.name, comment_safe(&it.doc));
        }
        h.push('\n');
    }
    for t in all_layouts() {
        let name = struct_name(t.type_name);
        let _ = writeln!(
            h,
            "/*{} */",
            comment_safe(&t.doc.replace('\n', "\n *")).trim_end_matches(" *")
        );
        let _ = writeln!(h, "typedef struct fsvd_{name} {{");
        for f in &t.fields {
            let array = f.len.map(|n| format!("[{n}]")).unwrap_or_default();
            let doc = one_line(f.doc);
            let comment = if doc.is_empty() {
                String::new()
            } else {
                format!(" /* {} */", comment_safe(&doc))
            };
            let _ = writeln!(h, "    {} {}{array};{comment}", c_scalar(f.scalar), f.name);
        }
        let _ = writeln!(
            h,
            "#ifdef __cplusplus\n    static constexpr const char* IOX2_TYPE_NAME = {};\n#endif",
            quoted(t.type_name)
        );
        let _ = writeln!(h, "}} fsvd_{name};");
        let _ = writeln!(
            h,
            "#define FSVD_{}_TYPE_NAME {}",
            name.to_uppercase(),
            quoted(t.type_name)
        );
        let _ = writeln!(
            h,
            "FSVD_STATIC_ASSERT(sizeof(fsvd_{name}) == {}, \"fsvd_{name} must be {} bytes, as the Rust side\");\n",
            t.size, t.size
        );
    }
    h.push_str("#endif /* FSVD_CONTRACT_H */\n");
    h
}

/// Text that cannot end a C comment early.
fn comment_safe(s: &str) -> String {
    s.replace("*/", "* /")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_constant_table_and_type_appears_in_both_bindings() {
        let (py, h) = (python_module(), c_header());
        for group in GROUPS {
            for c in group.items {
                let name = format!("{}{}", group.prefix, c.name);
                assert!(py.contains(&format!("\n{name} = {} ", c.value)), "{name} in Python");
                assert!(h.contains(&format!("#define FSVD_{name} {}", c.value)), "{name} in C");
            }
        }
        for t in all_layouts() {
            assert!(py.contains(&format!("return \"{}\"", t.type_name)));
            assert!(h.contains(&format!("IOX2_TYPE_NAME = \"{}\"", t.type_name)));
        }
        assert!(py.contains("SOURCE_ODOMETER = 6 "));
        assert!(py.contains("AID_ZERO_RATE = 101 "));
        assert!(py.contains("VERDICT_REJECTED_LATE = 3 "));
    }
}
