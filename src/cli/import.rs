//! `fsvd import comma2k19 DIR --out FILE.mcap`, `fsvd import rosbag2 BAG.mcap --out FILE.mcap`:
//! a recorded drive of another format into the
//! project's topics and an MCAP log that `fsvd inspect`, `fsvd replay` and `fsvd eval` read.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use fsvd::recording::comma2k19;
use fsvd::recording::drive::ImportReport;
use fsvd::recording::rosbag2::{self, Rosbag2Options, TopicMap};
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum ImportSource {
    /// A comma2k19 segment folder (processed_log/ and global_pose/ of .npy arrays).
    Comma2k19(ImportArgs),
    /// A ROS 2 bag in MCAP (CDR) of the standard sensor_msgs / geometry_msgs / nav_msgs types.
    Rosbag2(Rosbag2Args),
}

#[derive(Args)]
pub struct Rosbag2Args {
    /// The bag's .mcap file.
    pub bag: PathBuf,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Topics by key: imu, fix, gnss_velocity, wheel_speed, mag, pressure, reference
    /// (`imu=/imu/data,fix=/gnss/fix`); over the map file's, and over the defaults by type.
    #[arg(long)]
    pub map: Option<String>,
    /// A TOML file of the same keys, and `[frames]` of `frame_id = [w, x, y, z]` rotating a
    /// sensor frame into the vehicle's body (FLU).
    #[arg(long)]
    pub map_file: Option<PathBuf>,
    /// The origin of a reference given in a local ENU frame: LAT,LON,H (degrees, metres
    /// above the ellipsoid); default the first fix.
    #[arg(long, allow_hyphen_values = true)]
    pub datum: Option<String>,
    /// Print the report as one JSON object on one line, the only output on stdout.
    #[arg(long)]
    pub json: bool,
    /// Overwrite an existing output file.
    #[arg(long)]
    pub force: bool,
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
    match source {
        ImportSource::Comma2k19(args) => {
            prepare(&args.out, &super::checks::files_under(&args.dir), args.force)?;
            let report = comma2k19::import(&args.dir, &args.out)?;
            print(&report, &args.dir, args.json);
        }
        ImportSource::Rosbag2(args) => {
            let inputs: Vec<PathBuf> = std::iter::once(args.bag.clone()).chain(args.map_file.clone()).collect();
            prepare(&args.out, &inputs, args.force)?;
            let mut map = match &args.map_file {
                Some(file) => TopicMap::from_file(file)?,
                None => TopicMap::default(),
            };
            if let Some(pairs) = &args.map {
                map = map.with_pairs(pairs)?;
            }
            let options = Rosbag2Options {
                map,
                datum: args.datum.as_deref().map(rosbag2::parse_datum).transpose()?,
            };
            let command_line = std::env::args().collect::<Vec<_>>().join(" ");
            let report = rosbag2::import(&args.bag, &args.out, &options, command_line)?;
            print(&report, &args.bag, args.json);
        }
    }
    Ok(())
}

/// Refuses an output that exists (unless `force`) or is an input, and makes its folder.
fn prepare(out: &Path, inputs: &[PathBuf], force: bool) -> Result<()> {
    super::checks::output_file(out, inputs, force)?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    Ok(())
}

/// The report: one JSON line on stdout with `--json`, else lines for a person on stderr.
fn print(report: &ImportReport, source: &Path, json: bool) {
    if json {
        println!("{}", report.to_json());
        return;
    }
    eprintln!("fsvd import: {} → {}", source.display(), report.summary());
    for line in report.lines() {
        eprintln!("  {line}");
    }
}
