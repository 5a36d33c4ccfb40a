//! `fsvd import comma2k19 DIR --out FILE.mcap`: a recorded drive of another format into the
//! project's topics and an MCAP log that `fsvd inspect`, `fsvd replay` and `fsvd eval` read.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use fsvd::recording::comma2k19;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum ImportSource {
    /// A comma2k19 segment folder (processed_log/ and global_pose/ of .npy arrays).
    Comma2k19(ImportArgs),
}

#[derive(Args)]
pub struct ImportArgs {
    /// The segment's folder.
    pub dir: PathBuf,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as one JSON object on one line, the only output on stdout.
    #[arg(long)]
    pub json: bool,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
}

pub fn run(source: ImportSource) -> Result<()> {
    let ImportSource::Comma2k19(args) = source;
    super::checks::output_file(&args.out, &super::checks::files_under(&args.dir), args.force)?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let report = comma2k19::import(&args.dir, &args.out)?;
    if args.json {
        let summary = serde_json::json!({
            "out": report.out.display().to_string(),
            "messages": report.counts,
            "dropped_before_start": report.dropped_before_start,
            "origin": {
                "lat_deg": report.origin_lat_deg,
                "lon_deg": report.origin_lon_deg,
                "height_m": report.origin_height_m,
            },
            "duration_s": report.duration_s,
            "assumptions": report.assumptions,
            "gnss_latency": report.latency.to_json(),
        });
        println!("{summary}");
        return Ok(());
    }
    eprintln!(
        "fsvd import: {} → {}: {:.1} s from the first reference fix (origin {:.6}°, {:.6}°, {:.1} m)",
        args.dir.display(),
        report.out.display(),
        report.duration_s,
        report.origin_lat_deg,
        report.origin_lon_deg,
        report.origin_height_m
    );
    for (topic, n) in &report.counts {
        let dropped = report.dropped_before_start.get(topic).copied().unwrap_or(0);
        eprintln!("  {topic:<20} {n:>6}  ({dropped} before the first reference fix left out)");
    }
    for a in &report.assumptions {
        eprintln!("  assumed: {a}");
    }
    for line in report.latency.lines() {
        eprintln!("  measured: {line}");
    }
    Ok(())
}
