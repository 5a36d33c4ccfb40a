//! `fsvd export foxglove FILE.mcap --out VIEW.mcap`: a recorded log with the Foxglove view's
//! derived channels beside its own (`fsvd::view::export`), for the same layout as a live run
//! (docs/foxglove-layout.json).

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use fsvd::recording::McapLog;
use fsvd::view::export::export;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum ExportFormat {
    /// The log with map fixes, poses, frame transforms and errors in Foxglove's schemas.
    Foxglove(ExportArgs),
}

#[derive(Args)]
pub struct ExportArgs {
    /// The recorded log.
    pub file: PathBuf,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as one JSON object on one line, the only output on stdout.
    #[arg(long)]
    pub json: bool,
    /// Overwrite an existing output file (never the log exported).
    #[arg(long)]
    pub force: bool,
}

pub fn run(format: ExportFormat) -> Result<()> {
    let ExportFormat::Foxglove(args) = format;
    super::checks::output_file(&args.out, std::slice::from_ref(&args.file), args.force)?;
    let log = McapLog::open(&args.file)?;
    let contents = log.read();
    anyhow::ensure!(
        !contents.nothing_readable(),
        "{}: nothing readable in it (not an MCAP log?)",
        args.file.display()
    );
    let mut warnings = contents.warnings();
    if let Some(damage) = &contents.damage {
        warnings.push(format!("{damage}: the messages before it are exported"));
    }
    let end_ns = contents
        .messages
        .iter()
        .map(|m| m.message.t_valid_ns())
        .max()
        .unwrap_or(0);
    let metadata = contents.run_metadata().cloned().unwrap_or_default();
    // The recorded configuration gives the origin of the log's NED frame.
    let car = fsvd::recording::RunSetup::from_record(&metadata).is_ok_and(|s| s.car);
    let cfg = super::replay::log_config(&metadata, &args.file, end_ns, "fsvd export", car)?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let report = export(&contents, &cfg, &args.out).with_context(|| args.file.display().to_string())?;
    for (topic, n) in &report.not_copied {
        warnings.push(format!(
            "topic {topic}: {n} messages of a schema outside the contract, not copied"
        ));
    }
    if args.json {
        let summary = serde_json::json!({
            "file": args.file.display().to_string(),
            "out": args.out.display().to_string(),
            "copied": report.copied,
            "derived": report.derived,
            "warnings": warnings,
        });
        return super::print_line(&summary.to_string());
    }
    for w in &warnings {
        eprintln!("fsvd export: warning: {w}");
    }
    let derived: u64 = report.derived.values().sum();
    eprintln!(
        "fsvd export: {} → {}: {} messages copied, {} derived on {} channels",
        args.file.display(),
        args.out.display(),
        report.copied,
        derived,
        report.derived.len()
    );
    for (topic, n) in &report.derived {
        eprintln!("  {topic:<24} {n:>7}");
    }
    Ok(())
}
