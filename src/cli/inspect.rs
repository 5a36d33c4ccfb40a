//! `fsvd inspect FILE.mcap`: what a person asks first of a log — how long, made how, which
//! topics at what rate with which gaps, how the processes kept their deadlines, what the
//! filters rejected and when their status changed, and where the file is damaged.

use anyhow::Result;
use clap::Args;
use fsvd::eval::log::Traffic;
use fsvd::messages::topics::{self, AnyMessage, SensorRank};
use fsvd::messages::{Health, STATUS_DEGRADED, STATUS_INVALID, STATUS_VALID, VERDICT_FUSED};
use fsvd::recording::{McapLog, ReadError};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Args)]
pub struct InspectArgs {
    /// The log.
    pub file: PathBuf,
    /// Print exactly one JSON object on one line, the only output on stdout.
    #[arg(long)]
    pub json: bool,
}

fn status_name(s: u8) -> &'static str {
    match s {
        STATUS_VALID => "valid",
        STATUS_DEGRADED => "degraded",
        STATUS_INVALID => "invalid",
        _ => "initialising",
    }
}

fn verdict_name(v: u8) -> &'static str {
    match v {
        fsvd::messages::VERDICT_REJECTED_GATE => "gate",
        fsvd::messages::VERDICT_REJECTED_NOT_FINITE => "not_finite",
        fsvd::messages::VERDICT_REJECTED_LATE => "late",
        fsvd::messages::VERDICT_REJECTED_BAD_VARIANCE => "bad_variance",
        fsvd::messages::VERDICT_NOT_INITIALISED => "not_initialised",
        _ => "other",
    }
}

/// The latest and the worst of a process's health reports.
#[derive(Default)]
struct HealthSummary {
    reports: u64,
    last: Health,
    wake_late_p99_max_ns: u64,
    wake_late_max_ns: u64,
}

pub fn run(args: InspectArgs) -> Result<()> {
    let log = McapLog::open(&args.file)?;
    let contents = log.read();
    if contents.nothing_readable() {
        let why = match &contents.damage {
            Some(ReadError::Damaged { source, .. }) => source.to_string(),
            Some(other) => other.to_string(),
            None => "an MCAP file without messages or metadata".to_string(),
        };
        anyhow::bail!("{}: nothing in it is readable ({why})", args.file.display());
    }
    let metadata = contents.run_metadata();
    let (messages, damage) = (&contents.messages, &contents.damage);
    let summary_count = log.summary_message_count();
    for w in contents.warnings().iter().chain(&contents.time_reversal_warnings()) {
        eprintln!("fsvd inspect: warning: {w}");
    }
    let traffic = Traffic::of(messages);
    let first = messages.iter().map(|m| m.log_time_ns).min().unwrap_or(0);
    let last = messages.iter().map(|m| m.log_time_ns).max().unwrap_or(0);

    let mut health: BTreeMap<String, HealthSummary> = BTreeMap::new();
    let mut status_changes: BTreeMap<String, Vec<(f64, &'static str)>> = BTreeMap::new();
    let mut last_status: BTreeMap<String, u8> = BTreeMap::new();
    // filter → source → verdict → count
    let mut rejected: BTreeMap<String, BTreeMap<String, BTreeMap<&'static str, u64>>> = BTreeMap::new();
    let mut fused: BTreeMap<String, u64> = BTreeMap::new();
    for m in messages {
        match &m.message {
            AnyMessage::Health(h) => {
                let process = m.topic.trim_start_matches("/health/").to_string();
                let s = health.entry(process).or_default();
                s.reports += 1;
                s.last = *h;
                s.wake_late_p99_max_ns = s.wake_late_p99_max_ns.max(h.wake_late_p99_ns);
                s.wake_late_max_ns = s.wake_late_max_ns.max(h.wake_late_max_ns);
            }
            AnyMessage::Estimate(e) => {
                let filter = m.topic.trim_start_matches("/estimate/").to_string();
                if last_status.insert(filter.clone(), e.status) != Some(e.status) {
                    status_changes
                        .entry(filter)
                        .or_default()
                        .push((e.t_valid_ns as f64 * 1e-9, status_name(e.status)));
                }
            }
            AnyMessage::Innovation(i) => {
                let filter = m.topic.trim_start_matches("/innovation/").to_string();
                if i.verdict == VERDICT_FUSED {
                    *fused.entry(filter).or_default() += 1;
                } else {
                    *rejected
                        .entry(filter)
                        .or_default()
                        .entry(topics::source_name(i.source).to_string())
                        .or_default()
                        .entry(verdict_name(i.verdict))
                        .or_default() += 1;
                }
            }
            _ => {}
        }
    }
    let damage_line = damage.as_ref().map(|e| {
        format!(
            "{e}; {} messages before it are readable (to log time {:.2} s)",
            messages.len(),
            last as f64 * 1e-9
        )
    });
    let topics: serde_json::Map<String, serde_json::Value> = traffic
        .counts
        .iter()
        .map(|(topic, &n)| {
            let (t0, t1) = traffic.span_ns[topic];
            let span_s = (t1 - t0) as f64 * 1e-9;
            let rate = if span_s > 0.0 {
                (n - 1) as f64 / span_s
            } else {
                f64::NAN
            };
            let (gap, at) = traffic.largest_gap_ns.get(topic).copied().unwrap_or((0, t0));
            (
                topic.clone(),
                json!({
                    "schema": traffic.schemas[topic],
                    "count": n,
                    "rate_hz": rate,
                    "largest_gap_s": gap as f64 * 1e-9,
                    "largest_gap_at_s": at as f64 * 1e-9,
                    "sequence_gaps": traffic.sequence_gaps[topic],
                }),
            )
        })
        .collect();
    let health_json: serde_json::Map<String, serde_json::Value> = health
        .iter()
        .map(|(p, s)| {
            let h = &s.last;
            (
                p.clone(),
                json!({
                    "reports": s.reports,
                    "pid": h.pid,
                    "ticks": h.ticks,
                    "deadline_missed": h.deadline_missed,
                    "missed_late_wake": h.missed_late_wake,
                    "missed_long_compute": h.missed_long_compute,
                    "missed_late_input": h.missed_late_input,
                    "wake_late_p50_ns": h.wake_late_p50_ns,
                    "wake_late_p99_ns": s.wake_late_p99_max_ns,
                    "wake_late_max_ns": s.wake_late_max_ns,
                    "input_timeouts": h.input_timeouts,
                    "late_samples": h.late_samples,
                    "rejected_samples": h.rejected_samples,
                    "rejected": h.rejected_by_reason().into_iter().collect::<serde_json::Value>(),
                    "rejected_by_input": rejected_by_input(h),
                    "input_to_estimate_p50_ns": h.input_to_estimate_p50_ns,
                    "input_to_estimate_p99_ns": h.input_to_estimate_p99_ns,
                    "input_to_estimate_max_ns": h.input_to_estimate_max_ns,
                    "drops": h.drops,
                    "sequence_gaps": h.sequence_gaps,
                }),
            )
        })
        .collect();
    let meta = |k: &str| metadata.and_then(|m| m.get(k)).cloned();
    let summary = json!({
        "file": args.file.display().to_string(),
        "bytes": log.len_bytes(),
        "complete": contents.complete(),
        "damage": damage_line,
        "skipped": contents.skipped.iter().map(|(t, k)| (t.clone(), json!({
            "count": k.count,
            "reason": k.reason,
            "first_log_time_s": k.first_log_time_ns as f64 * 1e-9,
        }))).collect::<serde_json::Map<_, _>>(),
        "lost_chunks": contents.lost_chunks.len(),
        "time_reversals": contents.time_reversals().into_iter().map(|(t, r)| (t.to_string(), json!({
            "count": r.count,
            "first_t_valid_s": r.first_t_valid_ns as f64 * 1e-9,
        }))).collect::<serde_json::Map<_, _>>(),
        "metadata_records": contents.metadata.keys().collect::<Vec<_>>(),
        "messages": messages.len(),
        "start_s": first as f64 * 1e-9,
        "end_s": last as f64 * 1e-9,
        "duration_s": (last - first) as f64 * 1e-9,
        "metadata": {
            "seed": meta("seed"),
            "scenario": meta("scenario"),
            "clock_mode": meta("clock_mode"),
            "git_revision": meta("git_revision"),
            "contract_version": meta("contract_version"),
            "fsvd_version": meta("fsvd_version"),
            "command_line": meta("command_line"),
            "aiding": meta("aiding"),
            "filters": meta("filters"),
            "feedback": meta("feedback"),
            "gnss_outages_s": meta("gnss_outages_s"),
            "aid_outages_s": meta("aid_outages_s"),
            "config_bytes": meta("config").map(|c| c.len()),
        },
        // A finished file's summary section counts every message it holds, foreign ones too.
        "summary_section": summary_count.map(|n| json!({ "message_count": n })),
        "foreign_topics": contents.foreign.iter().map(|(t, (schema, n))| (t.clone(), json!({ "schema": schema, "count": n }))).collect::<serde_json::Map<_, _>>(),
        "sequence_gaps": traffic.total_gaps(),
        "topics": topics,
        "health": health_json,
        "filters": fused.keys().chain(rejected.keys()).collect::<std::collections::BTreeSet<_>>().into_iter().map(|f| {
            (f.clone(), json!({
                "fused": fused.get(f).copied().unwrap_or(0),
                "rejected": rejected.get(f).cloned().unwrap_or_default(),
                "status_changes": status_changes.get(f).cloned().unwrap_or_default(),
            }))
        }).collect::<serde_json::Map<_, _>>(),
    });
    if args.json {
        println!("{summary}");
        return Ok(());
    }
    print_human(&summary);
    Ok(())
}

fn print_human(s: &serde_json::Value) {
    let str_of = |v: &serde_json::Value| v.as_str().map(str::to_string).unwrap_or_else(|| "—".to_string());
    let m = &s["metadata"];
    println!(
        "{} — {:.2} s of log ({:.2}–{:.2} s), {} messages, {:.1} MB, {}",
        str_of(&s["file"]),
        s["duration_s"].as_f64().unwrap_or(0.0),
        s["start_s"].as_f64().unwrap_or(0.0),
        s["end_s"].as_f64().unwrap_or(0.0),
        s["messages"],
        s["bytes"].as_f64().unwrap_or(0.0) / 1e6,
        if s["complete"].as_bool() == Some(true) {
            "complete"
        } else {
            "DAMAGED"
        }
    );
    if let Some(d) = s["damage"].as_str() {
        println!("  damage: {d}");
    }
    println!(
        "  scenario {} seed {}, {} clock, revision {}, contract v{}",
        str_of(&m["scenario"]),
        str_of(&m["seed"]),
        str_of(&m["clock_mode"]),
        str_of(&m["git_revision"]),
        str_of(&m["contract_version"])
    );
    if let Some(c) = m["command_line"].as_str() {
        println!("  made by: {c}");
    }
    match s["summary_section"]["message_count"].as_u64() {
        Some(n) => println!("  summary section: {n} messages"),
        None => println!("  no summary section (the writer did not finish the file)"),
    }
    if let Some(f) = s["foreign_topics"].as_object().filter(|f| !f.is_empty()) {
        for (t, v) in f {
            println!(
                "  foreign topic {t}: {} messages of `{}` (outside the contract, skipped)",
                v["count"],
                str_of(&v["schema"])
            );
        }
    }
    println!("  {} sequence gaps", s["sequence_gaps"]);
    println!(
        "  {:<24} {:<26} {:>8} {:>9} {:>14} {:>5}",
        "topic", "schema", "count", "rate Hz", "largest gap s", "gaps"
    );
    if let Some(topics) = s["topics"].as_object() {
        for (t, v) in topics {
            println!(
                "  {t:<24} {:<26} {:>8} {:>9.2} {:>8.3} at {:>6.2} {:>5}",
                str_of(&v["schema"]),
                v["count"].as_u64().unwrap_or(0),
                v["rate_hz"].as_f64().unwrap_or(f64::NAN),
                v["largest_gap_s"].as_f64().unwrap_or(0.0),
                v["largest_gap_at_s"].as_f64().unwrap_or(0.0),
                v["sequence_gaps"].as_u64().unwrap_or(0)
            );
        }
    }
    if let Some(h) = s["health"].as_object() {
        println!("  health (last report; lateness worst over reports):");
        for (p, v) in h {
            println!(
                "    {p:<16} pid {:<7} ticks {:<6} missed {} (wake {}, compute {}, input {}), wake late p50/p99/max {}/{}/{} µs, timeouts {}, late {}, rejected {}, drops {}",
                v["pid"], v["ticks"], v["deadline_missed"], v["missed_late_wake"], v["missed_long_compute"],
                v["missed_late_input"],
                v["wake_late_p50_ns"].as_u64().unwrap_or(0) / 1000,
                v["wake_late_p99_ns"].as_u64().unwrap_or(0) / 1000,
                v["wake_late_max_ns"].as_u64().unwrap_or(0) / 1000,
                v["input_timeouts"], v["late_samples"], v["rejected_samples"], v["drops"]
            );
            let reasons: Vec<String> = v["rejected"]
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(_, n)| n.as_u64().unwrap_or(0) > 0)
                .map(|(reason, n)| format!("{} {n}", reason.replace('_', " ")))
                .collect();
            if !reasons.is_empty() {
                println!("      rejected by reason: {}", reasons.join(", "));
            }
            for (reason, inputs) in v["rejected_by_input"].as_object().into_iter().flatten() {
                let by: Vec<String> = inputs
                    .as_object()
                    .into_iter()
                    .flatten()
                    .map(|(input, n)| format!("{input} {n}"))
                    .collect();
                println!("      {} by input: {}", reason.replace('_', " "), by.join(", "));
            }
            if v["input_to_estimate_max_ns"].as_u64().unwrap_or(0) > 0 {
                println!(
                    "      input → estimate p50/p99/max {}/{}/{} µs",
                    v["input_to_estimate_p50_ns"].as_u64().unwrap_or(0) / 1000,
                    v["input_to_estimate_p99_ns"].as_u64().unwrap_or(0) / 1000,
                    v["input_to_estimate_max_ns"].as_u64().unwrap_or(0) / 1000
                );
            }
        }
    }
    if let Some(f) = s["filters"].as_object() {
        for (name, v) in f {
            let changes: Vec<String> = v["status_changes"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .map(|c| format!("{} at {:.2} s", str_of(&c[1]), c[0].as_f64().unwrap_or(0.0)))
                        .collect()
                })
                .unwrap_or_default();
            println!(
                "  filter {name}: {} fused, rejected {}; status {}",
                v["fused"],
                v["rejected"],
                changes.join(", ")
            );
        }
    }
}

/// The per-input refusals (copies, out of order, flood), each by the input's name; only the
/// inputs with any.
fn rejected_by_input(h: &Health) -> serde_json::Value {
    let named = |counts: &[u64; 8]| -> serde_json::Map<String, serde_json::Value> {
        counts
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(rank, n)| {
                let name = SensorRank::name_of(rank as u32).map_or_else(|| format!("input {rank}"), str::to_string);
                (name, json!(n))
            })
            .collect()
    };
    let mut out = serde_json::Map::new();
    for (reason, counts) in [
        ("duplicate", &h.duplicate_by_input),
        ("out_of_order", &h.out_of_order_by_input),
        ("flood", &h.flood_by_input),
    ] {
        let by = named(counts);
        if !by.is_empty() {
            out.insert(reason.to_string(), serde_json::Value::Object(by));
        }
    }
    serde_json::Value::Object(out)
}
