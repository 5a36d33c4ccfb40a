//! Helpers the process-level tests share: the binary, unique service prefixes, and the
//! filter outputs of a log in a form two logs can be compared by.
#![allow(dead_code)] // each test file uses its own subset

use fsvd::recording::McapLog;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

pub fn fsvd() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fsvd"))
}

/// Asserts that `out` failed with exactly one line on stderr, `fsvd: error: …` containing
/// `expect`, and no panic.
pub fn assert_one_line_error(out: &Output, expect: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "succeeded: {stderr}");
    assert!(!stderr.contains("panicked"), "panicked: {stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "not one line: {stderr}");
    assert!(
        lines[0].starts_with("fsvd: error: ") && lines[0].contains(expect),
        "`{}` lacks `{expect}`",
        lines[0]
    );
}

/// A service prefix no other test (or run) shares: tests that share one interfere silently.
pub fn unique(test: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("fsvd-test-{test}-{}-{nanos}", std::process::id())
}

/// Runs fsvd with `args`, expects success and exactly one line on stdout: the JSON summary.
pub fn json_of(args: &[&str]) -> serde_json::Value {
    let output = fsvd().args(args).output().expect("run fsvd");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "fsvd {args:?} failed: {stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 1, "--json must print exactly one line: {stdout}");
    serde_json::from_str(lines[0]).expect("one JSON object")
}

/// Every estimate and innovation by (topic, seq), encoded with `t_pub_ns` zeroed.
pub fn filter_outputs(path: &Path) -> BTreeMap<(String, u64), Vec<u8>> {
    let log = McapLog::open(path).expect("open log");
    let mut out = BTreeMap::new();
    for m in log.messages().expect("read log") {
        if !(m.topic.starts_with("/estimate/") || m.topic.starts_with("/innovation/")) {
            continue;
        }
        let mut msg = m.message;
        let seq = msg.seq();
        msg.set_publication(0, seq);
        let mut bytes = Vec::new();
        msg.encode_cdr(&mut bytes);
        out.insert((m.topic.clone(), seq), bytes);
    }
    out
}

/// Asserts two logs hold the same filter outputs, bit for bit.
pub fn assert_same_filter_outputs(a: &Path, b: &Path, at_least: usize) {
    let (a, b) = (filter_outputs(a), filter_outputs(b));
    assert!(a.len() >= at_least, "{} filter messages", a.len());
    assert_eq!(a.len(), b.len(), "message counts differ");
    let differing: Vec<_> = a
        .iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, _)| k.clone())
        .collect();
    assert!(
        differing.is_empty(),
        "{} of {} messages differ, first {:?}",
        differing.len(),
        a.len(),
        differing.first()
    );
}

/// Copies the log at `src` to `dst` as an outside program would, with the `mcap` crate alone:
/// its metadata records, then every message in file order. `encoding` gives each topic's
/// message encoding (`cdr` keeps it), `edit` may change a message's bytes: the ways a log
/// gets damaged one message or one channel at a time.
pub fn rewrite_log(
    src: &Path,
    dst: &Path,
    encoding: &dyn Fn(&str) -> String,
    edit: &mut dyn FnMut(&str, &mut Vec<u8>),
) {
    let source = std::fs::read(src).expect("read source log");
    let file = std::io::BufWriter::new(std::fs::File::create(dst).expect("create"));
    let mut writer = mcap::WriteOptions::new().profile("ros2").create(file).expect("writer");
    let summary = mcap::Summary::read(&source)
        .expect("summary")
        .expect("a finished source log");
    for index in &summary.metadata_indexes {
        let record = mcap::read::metadata(&source, index).expect("metadata");
        writer.write_metadata(&record).expect("write metadata");
    }
    let mut channels = std::collections::HashMap::new();
    for item in mcap::MessageStream::new(&source).expect("stream") {
        let m = item.expect("message");
        let topic = m.channel.topic.clone();
        let mut data = m.data.to_vec();
        edit(&topic, &mut data);
        copy_message(&mut writer, &mut channels, &m, &encoding(&topic), &data);
    }
    writer.finish().expect("finish");
}

/// The channel in `writer` that copies `m`'s, added with its schema the first time its topic
/// is seen (`channels` keeps them by topic).
pub fn copied_channel<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
    channels: &mut std::collections::HashMap<String, u16>,
    m: &mcap::Message,
    encoding: &str,
) -> u16 {
    if let Some(id) = channels.get(&m.channel.topic) {
        return *id;
    }
    let schema = m.channel.schema.as_ref().expect("schema");
    let schema_id = writer
        .add_schema(&schema.name, &schema.encoding, &schema.data)
        .expect("schema");
    let id = writer
        .add_channel(schema_id, &m.channel.topic, encoding, &Default::default())
        .expect("channel");
    channels.insert(m.channel.topic.clone(), id);
    id
}

/// `m` written to its copied channel (`copied_channel`) with `data` for its bytes, its
/// sequence and times kept.
pub fn copy_message<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
    channels: &mut std::collections::HashMap<String, u16>,
    m: &mcap::Message,
    encoding: &str,
    data: &[u8],
) {
    let header = mcap::records::MessageHeader {
        channel_id: copied_channel(writer, channels, m, encoding),
        sequence: m.sequence,
        log_time: m.log_time,
        publish_time: m.publish_time,
    };
    writer.write_to_known_channel(&header, data).expect("write");
}

/// A message's `t_valid_ns` from its CDR bytes (a 4-byte encapsulation header, then the
/// contract's first field).
pub fn t_valid_of(cdr: &[u8]) -> u64 {
    u64::from_le_bytes(cdr[4..12].try_into().expect("t_valid"))
}

/// Runs fsvd; returns whether it succeeded, its stdout and its stderr.
pub fn run_fsvd(args: &[&str]) -> (bool, String, String) {
    let output = fsvd().args(args).output().expect("run fsvd");
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stdout).to_string(),
        String::from_utf8_lossy(&output.stderr).to_string(),
    )
}
