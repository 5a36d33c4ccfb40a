//! A Monte Carlo in shards (`fsvd montecarlo --shard I/K`, `fsvd montecarlo merge`): shard I of
//! K flies the contiguous seeds `shard_seeds(N, I, K)` and writes one file holding its per-run
//! records and its exact per-tick sums (`exact`); merging shards that cover seeds 1..=N once
//! each gives the `MonteCarlo` of one `--runs N` campaign, bit for bit but for timing.
//!
//! The file: `MAGIC`, a little-endian u32 length and the JSON header (what was run: refused
//! when shards differ), a u64 length and the zstd-compressed body (little-endian records and
//! sums), and a CRC-32 of everything before it.

use super::exact::{CpuHistogram, ExactSum};
use super::montecarlo::{Case, FilterAggregate, MonteCarlo};
use super::tracking::{Crash, CrashKind, Tracking};
use super::{Standing, METRICS};
use crate::config::{Outage, RunConfig};
use crate::filters::AidingSet;
use crate::messages::TICK_NS;
use serde::{Deserialize, Serialize};
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};

/// The file a shard writes into its output folder.
pub const SHARD_FILE: &str = "shard.bin";
const MAGIC: &[u8; 8] = b"FSVDMCS\x01";

/// Why a shard could not be written, read or merged.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("cannot write {path}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a Monte Carlo shard, or is damaged: {why}")]
    Damaged { path: PathBuf, why: String },
    #[error("{path} is a shard of another campaign than {first}: its {field} is {theirs}, not {ours}")]
    Mismatch {
        path: PathBuf,
        first: PathBuf,
        field: &'static str,
        ours: String,
        theirs: String,
    },
    #[error("{path} and {other} overlap: both hold seed {seed}")]
    Overlap { path: PathBuf, other: PathBuf, seed: u64 },
    #[error("seeds {first}..={last} of the {runs} runs are in no shard given")]
    Missing { first: u64, last: u64, runs: usize },
    #[error("no shard given")]
    None,
}

/// The contiguous seeds of shard `index` of `count` over `runs` runs (sizes differ by at most 1).
pub fn shard_seeds(runs: usize, index: usize, count: usize) -> RangeInclusive<u64> {
    let edge = |i: usize| (i * runs / count.max(1)) as u64;
    edge(index) + 1..=edge(index + 1)
}

/// What a shard ran: shards merge only when all of it but `shard`, `seeds` and `wall_s` agree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardHeader {
    pub case: String,
    pub aiding: String,
    pub filters: Vec<String>,
    /// The whole campaign's runs, N.
    pub runs: usize,
    /// I and K.
    pub shard: [usize; 2],
    /// The first and last seed this shard flew.
    pub seeds: [u64; 2],
    pub feedback: Option<String>,
    pub window_s: [f64; 2],
    pub ticks: usize,
    /// The scenario as resolved (vehicle, sensors, controller and all), so shards of a
    /// different scenario file are refused even when its name is the same.
    pub config: serde_json::Value,
    pub wall_s: f64,
}

/// One shard read back.
pub struct Shard {
    pub path: PathBuf,
    pub header: ShardHeader,
    pub mc: MonteCarlo,
}

struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u16(&mut self, v: u16) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.buf.len());
        let Some(end) = end else {
            return Err(format!("ends early (at byte {} of {})", self.at, self.buf.len()));
        };
        let bytes = &self.buf[self.at..end];
        self.at = end;
        Ok(bytes)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], String> {
        let mut a = [0; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.array::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, String> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_bits(self.u64()?))
    }
}

fn crash_code(kind: CrashKind) -> u8 {
    match kind {
        CrashKind::GroundContact => 1,
        CrashKind::Tilt => 2,
        CrashKind::Distance => 3,
    }
}

fn encode_body(mc: &MonteCarlo) -> Vec<u8> {
    let mut w = Writer(Vec::new());
    for run in 0..mc.runs {
        match mc.run_tracking[run] {
            None => w.u8(0),
            Some(t) => {
                w.u8(1);
                w.f64(t.err_mean_m);
                w.f64(t.err_max_m);
                match t.crash {
                    None => w.u8(0),
                    Some(c) => {
                        w.u8(crash_code(c.kind));
                        w.f64(c.t_s);
                    }
                }
            }
        }
        for f in &mc.filters {
            w.f64(f.run_window_pos_m[run]);
            for (e, s) in f.run_final_parameters[run] {
                w.f64(e);
                w.f64(s);
            }
            let s = &f.run_standing[run];
            w.u64(s.ticks as u64);
            w.u64(s.not_valid_ticks as u64);
            w.f64(s.vel_err_max_mps);
        }
    }
    for f in &mc.filters {
        for (sums, counts) in f.sums.iter().zip(&f.counts) {
            for (sum, count) in sums.iter().zip(counts) {
                w.u32(*count);
                // At most one partial per 53 bits of f64's exponent range: ≈ 40.
                w.u16(sum.partials().len() as u16);
                for p in sum.partials() {
                    w.f64(*p);
                }
            }
        }
        let bins: Vec<(u32, u64)> = f.tick_cpu.bins().collect();
        w.u32(bins.len() as u32);
        for (bin, count) in bins {
            w.u32(bin);
            w.u64(count);
        }
    }
    w.0
}

/// Writes the shard file of `mc`, flown from `base` as shard `index` of `count` over `runs`.
pub fn write(
    path: &Path,
    mc: &MonteCarlo,
    base: &RunConfig,
    runs: usize,
    index: usize,
    count: usize,
) -> Result<(), ShardError> {
    let write_err = |source| ShardError::Write {
        path: path.to_path_buf(),
        source,
    };
    let seeds = shard_seeds(runs, index, count);
    let header = ShardHeader {
        case: mc.case.name().to_string(),
        aiding: mc.aiding.name().to_string(),
        filters: mc.filters.iter().map(|f| f.name.clone()).collect(),
        runs,
        shard: [index, count],
        seeds: [*seeds.start(), *seeds.end()],
        feedback: mc.feedback.clone(),
        window_s: mc.window_s,
        ticks: mc.t_s.len(),
        config: serde_json::to_value(base).map_err(|e| write_err(std::io::Error::other(e)))?,
        wall_s: mc.wall_s,
    };
    let head = serde_json::to_vec(&header).map_err(|e| write_err(std::io::Error::other(e)))?;
    let body = zstd::encode_all(&encode_body(mc)[..], 3).map_err(write_err)?;
    let mut w = Writer(MAGIC.to_vec());
    w.u32(head.len() as u32);
    w.0.extend_from_slice(&head);
    w.u64(body.len() as u64);
    w.0.extend_from_slice(&body);
    let crc = crc32fast::hash(&w.0);
    w.u32(crc);
    std::fs::write(path, &w.0).map_err(write_err)
}

/// Reads a shard file, or the shard file in a folder.
pub fn read(path: &Path) -> Result<Shard, ShardError> {
    let path = if path.is_dir() {
        path.join(SHARD_FILE)
    } else {
        path.to_path_buf()
    };
    let bytes = std::fs::read(&path).map_err(|source| ShardError::Read {
        path: path.clone(),
        source,
    })?;
    let damaged = |why: String| ShardError::Damaged {
        path: path.clone(),
        why,
    };
    if bytes.len() < MAGIC.len() + 4 || &bytes[..MAGIC.len()] != MAGIC {
        return Err(damaged("no shard header".into()));
    }
    let (content, crc) = bytes.split_at(bytes.len() - 4);
    let mut crc_bytes = [0; 4];
    crc_bytes.copy_from_slice(crc);
    if crc32fast::hash(content) != u32::from_le_bytes(crc_bytes) {
        return Err(damaged("its checksum does not match".into()));
    }
    let mut r = Reader {
        buf: content,
        at: MAGIC.len(),
    };
    let head_len = r.u32().map_err(&damaged)? as usize;
    let header: ShardHeader =
        serde_json::from_slice(r.take(head_len).map_err(&damaged)?).map_err(|e| damaged(format!("header: {e}")))?;
    let body_len = r.u64().map_err(&damaged)? as usize;
    let body = zstd::decode_all(r.take(body_len).map_err(&damaged)?).map_err(|e| damaged(format!("body: {e}")))?;
    let mc = decode_body(&header, &body).map_err(damaged)?;
    Ok(Shard { path, header, mc })
}

fn decode_body(h: &ShardHeader, body: &[u8]) -> Result<MonteCarlo, String> {
    let case = <Case as clap::ValueEnum>::from_str(&h.case, false)?;
    let aiding = <AidingSet as clap::ValueEnum>::from_str(&h.aiding, false)?;
    let [first, last] = h.seeds;
    if first == 0 || last < first || last > h.runs as u64 {
        return Err(format!("seeds {first}..={last} are not runs of 1..={}", h.runs));
    }
    let runs = (last - first + 1) as usize;
    let mut r = Reader { buf: body, at: 0 };
    let mut filters: Vec<FilterAggregate> = h
        .filters
        .iter()
        .map(|name| FilterAggregate {
            name: name.clone(),
            sums: Vec::new(),
            counts: Vec::new(),
            run_window_pos_m: Vec::new(),
            run_final_parameters: Vec::new(),
            run_standing: Vec::new(),
            tick_cpu: CpuHistogram::default(),
        })
        .collect();
    // Nothing is reserved from the header's counts: a file that lies about them ends early.
    let mut run_tracking = Vec::new();
    for _ in 0..runs {
        run_tracking.push(match r.u8()? {
            0 => None,
            1 => {
                let (err_mean_m, err_max_m) = (r.f64()?, r.f64()?);
                let kind = match r.u8()? {
                    0 => None,
                    1 => Some(CrashKind::GroundContact),
                    2 => Some(CrashKind::Tilt),
                    3 => Some(CrashKind::Distance),
                    k => return Err(format!("crash kind {k}")),
                };
                let crash = match kind {
                    Some(kind) => Some(Crash { t_s: r.f64()?, kind }),
                    None => None,
                };
                Some(Tracking {
                    err_mean_m,
                    err_max_m,
                    crash,
                })
            }
            t => return Err(format!("tracking flag {t}")),
        });
        for f in &mut filters {
            f.run_window_pos_m.push(r.f64()?);
            let mut finals = [(0.0, 0.0); 3];
            for p in &mut finals {
                *p = (r.f64()?, r.f64()?);
            }
            f.run_final_parameters.push(finals);
            f.run_standing.push(Standing {
                ticks: r.u64()? as usize,
                not_valid_ticks: r.u64()? as usize,
                vel_err_max_mps: r.f64()?,
            });
        }
    }
    for f in &mut filters {
        for _ in 0..h.ticks {
            let mut sums: [ExactSum; METRICS.len()] = Default::default();
            let mut counts = [0; METRICS.len()];
            for (sum, count) in sums.iter_mut().zip(&mut counts) {
                *count = r.u32()?;
                let n = r.u16()?;
                let mut partials = Vec::with_capacity(n as usize);
                for _ in 0..n {
                    partials.push(r.f64()?);
                }
                if partials.iter().any(|p| !p.is_finite()) {
                    return Err("a sum that is not finite".into());
                }
                *sum = ExactSum::from_values(&partials);
            }
            f.sums.push(sums);
            f.counts.push(counts);
        }
        let n = r.u32()?;
        let mut bins = Vec::new();
        for _ in 0..n {
            bins.push((r.u32()?, r.u64()?));
        }
        f.tick_cpu = CpuHistogram::from_bins(bins);
    }
    if r.at != body.len() {
        return Err(format!("{} bytes after the sums", body.len() - r.at));
    }
    // The campaign's aid outage is part of its configuration (`sensors.aid_outages_s`).
    let aid_outage = match h.config.pointer("/sensors/aid_outages_s") {
        Some(v) => serde_json::from_value::<Vec<[f64; 2]>>(v.clone())
            .map_err(|e| format!("the configuration's sensors.aid_outages_s: {e}"))?
            .first()
            .map(|&[start_s, end_s]| Outage { start_s, end_s }),
        None => None,
    };
    Ok(MonteCarlo {
        case,
        aiding,
        feedback: h.feedback.clone(),
        runs,
        window_s: h.window_s,
        t_s: (0..h.ticks).map(|k| (k as u64 * TICK_NS) as f64 * 1e-9).collect(),
        filters,
        seeds: (first..=last).collect(),
        run_tracking,
        wall_s: h.wall_s,
        aid_outage,
    })
}

/// Merges shards that cover seeds 1..=N once each, all of one campaign, into its `MonteCarlo`
/// (`wall_s` the sum of the shards').
pub fn merge(mut shards: Vec<Shard>) -> Result<MonteCarlo, ShardError> {
    shards.sort_by_key(|s| s.header.seeds[0]);
    let Some(first) = shards.first() else {
        return Err(ShardError::None);
    };
    let same = |s: &Shard| -> Result<(), ShardError> {
        let (a, b) = (&first.header, &s.header);
        let fields: [(&'static str, String, String); 7] = [
            ("case", a.case.clone(), b.case.clone()),
            ("aiding", a.aiding.clone(), b.aiding.clone()),
            ("filters", a.filters.join(","), b.filters.join(",")),
            ("runs", a.runs.to_string(), b.runs.to_string()),
            ("feedback", format!("{:?}", a.feedback), format!("{:?}", b.feedback)),
            ("window_s", format!("{:?}", a.window_s), format!("{:?}", b.window_s)),
            ("ticks", a.ticks.to_string(), b.ticks.to_string()),
        ];
        for (field, ours, theirs) in fields {
            if ours != theirs {
                return Err(ShardError::Mismatch {
                    path: s.path.clone(),
                    first: first.path.clone(),
                    field,
                    ours,
                    theirs,
                });
            }
        }
        if a.config != b.config {
            return Err(ShardError::Mismatch {
                path: s.path.clone(),
                first: first.path.clone(),
                field: "scenario configuration",
                ours: "one".into(),
                theirs: "another".into(),
            });
        }
        Ok(())
    };
    let runs = first.header.runs;
    let mut next = 1u64;
    let mut previous: Option<&Shard> = None;
    for s in &shards {
        same(s)?;
        let [lo, hi] = s.header.seeds;
        if lo < next {
            return Err(ShardError::Overlap {
                path: s.path.clone(),
                other: previous.map_or_else(PathBuf::new, |p| p.path.clone()),
                seed: lo,
            });
        }
        if lo > next {
            return Err(ShardError::Missing {
                first: next,
                last: lo - 1,
                runs,
            });
        }
        next = hi + 1;
        previous = Some(s);
    }
    if next <= runs as u64 {
        return Err(ShardError::Missing {
            first: next,
            last: runs as u64,
            runs,
        });
    }
    let mut shards = shards.into_iter();
    let Some(Shard { mc: mut merged, .. }) = shards.next() else {
        return Err(ShardError::None);
    };
    for Shard { mc, .. } in shards {
        merged.runs += mc.runs;
        merged.wall_s += mc.wall_s;
        merged.seeds.extend(mc.seeds);
        merged.run_tracking.extend(mc.run_tracking);
        for (into, from) in merged.filters.iter_mut().zip(mc.filters) {
            into.run_window_pos_m.extend(from.run_window_pos_m);
            into.run_final_parameters.extend(from.run_final_parameters);
            into.run_standing.extend(from.run_standing);
            into.tick_cpu.merge(&from.tick_cpu);
            for ((sums, counts), (other_sums, other_counts)) in into
                .sums
                .iter_mut()
                .zip(&mut into.counts)
                .zip(from.sums.iter().zip(&from.counts))
            {
                for m in 0..METRICS.len() {
                    sums[m].merge(&other_sums[m]);
                    counts[m] += other_counts[m];
                }
            }
        }
    }
    Ok(merged)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_every_seed_once_in_contiguous_ranges() {
        for runs in 1..40 {
            for count in 1..=runs {
                let mut next = 1;
                for index in 0..count {
                    let seeds = shard_seeds(runs, index, count);
                    assert_eq!(*seeds.start(), next, "{runs} runs, shard {index}/{count}");
                    assert!(seeds.clone().count() >= runs / count);
                    assert!(seeds.clone().count() <= runs.div_ceil(count));
                    next = seeds.end() + 1;
                }
                assert_eq!(next, runs as u64 + 1);
            }
        }
        assert_eq!(shard_seeds(8, 0, 3), 1..=2);
        assert_eq!(shard_seeds(8, 2, 3), 6..=8);
    }
}
