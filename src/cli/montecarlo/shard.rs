//! `fsvd montecarlo --shard I/K` writes one shard; `fsvd montecarlo merge` makes the campaign's
//! outputs from shards (`fsvd::eval::shard`).

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use fsvd::config::RunConfig;
use fsvd::eval::montecarlo::MonteCarlo;
use fsvd::eval::shard::{self, SHARD_FILE};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum MergeCommand {
    /// Merge the shards of one campaign (`--shard I/K` outputs) into its summary, curves and
    /// plots, as one `--runs N` run gives them.
    Merge(MergeArgs),
}

#[derive(Args)]
pub struct MergeArgs {
    /// Shard output folders (or their shard.bin files), in any order.
    #[arg(required = true, value_name = "DIR")]
    shards: Vec<PathBuf>,
    /// Output folder of the merged campaign.
    #[arg(long)]
    out: PathBuf,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Overwrite the results of an earlier run in the output folder.
    #[arg(long)]
    force: bool,
}

/// `I/K` with 0 ≤ I < K.
pub fn parse_shard(text: &str) -> Result<(usize, usize), String> {
    let parsed = text
        .split_once('/')
        .and_then(|(i, k)| Some((i.trim().parse::<usize>().ok()?, k.trim().parse::<usize>().ok()?)));
    match parsed {
        Some((i, k)) if i < k => Ok((i, k)),
        _ => Err(format!("`{text}` is not I/K with 0 ≤ I < K (e.g. 0/4)")),
    }
}

/// Writes shard `index` of `count` into `out` and says so.
pub fn write(
    out: &Path,
    mc: &MonteCarlo,
    base: &RunConfig,
    runs: usize,
    index: usize,
    count: usize,
    json: bool,
) -> Result<()> {
    let file = out.join(SHARD_FILE);
    shard::write(&file, mc, base, runs, index, count)?;
    let seeds = shard::shard_seeds(runs, index, count);
    if json {
        println!(
            "{}",
            serde_json::json!({
                "shard": [index, count],
                "seeds": [seeds.start(), seeds.end()],
                "runs": runs,
                "file": file,
                "wall_s": mc.wall_s,
            })
        );
    } else {
        eprintln!(
            "wrote {} (shard {index}/{count}: seeds {}..={} of {runs}, {:.1} s)",
            file.display(),
            seeds.start(),
            seeds.end(),
            mc.wall_s
        );
    }
    Ok(())
}

pub fn merge(args: MergeArgs) -> Result<()> {
    super::super::checks::output_folder(&args.out, &super::writes, &[], args.force)?;
    let bar = ProgressBar::new(args.shards.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} shards  {elapsed} elapsed")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix("montecarlo merge");
    let mut shards = Vec::with_capacity(args.shards.len());
    for path in &args.shards {
        shards.push(shard::read(path)?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mc = shard::merge(shards)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output folder {}", args.out.display()))?;
    super::write_results(&mc, &args.out, args.json)
}
