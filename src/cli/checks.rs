//! Checks a command makes before it starts any work, each refusal one line: outputs that
//! would replace an existing file (refused unless `--force`) or one of the command's own
//! inputs (refused always), and lists of filters that name one twice.

use anyhow::Result;
use fsvd::config::RunConfig;
use fsvd::filters::FilterKind;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// Whether two paths name the same file (device and inode, so a symbolic or hard link, `./x`
/// and `x` are all caught); a path that does not exist is no file's.
fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

fn refuse_if_an_input(out: &Path, inputs: &[PathBuf]) -> Result<()> {
    match inputs.iter().find(|input| same_file(out, input)) {
        Some(input) => anyhow::bail!(
            "the output {} is the input {}: refused, --force or not (give another output)",
            out.display(),
            input.display()
        ),
        None => Ok(()),
    }
}

/// An output file: never one of `inputs`, and not an existing regular file unless `force`
/// (a device such as /dev/null is written to as it is).
pub fn output_file(out: &Path, inputs: &[PathBuf], force: bool) -> Result<()> {
    refuse_if_an_input(out, inputs)?;
    if !force && std::fs::metadata(out).is_ok_and(|m| m.is_file()) {
        anyhow::bail!(
            "{} exists: give another output, or --force to overwrite it",
            out.display()
        );
    }
    Ok(())
}

/// An output folder whose files `writes` recognises by name (the kinds the command writes
/// there): none of them one of `inputs`, and none there already unless `force`.
pub fn output_folder(dir: &Path, writes: &dyn Fn(&str) -> bool, inputs: &[PathBuf], force: bool) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        // Not there yet (created later) or not a folder (its creation says so).
        return Ok(());
    };
    let mut ours: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter(|e| e.file_name().to_str().is_some_and(writes))
        .map(|e| e.path())
        .collect();
    ours.sort();
    for file in &ours {
        refuse_if_an_input(file, inputs)?;
    }
    match ours.first() {
        Some(first) if !force => anyhow::bail!(
            "{} already holds {}{}, which this command would overwrite: give another folder, or --force",
            dir.display(),
            first.display(),
            match ours.len() {
                1 => String::new(),
                n => format!(" and {} more such files", n - 1),
            }
        ),
        _ => Ok(()),
    }
}

/// The files a configuration was read from: the scenario file given and the vehicle, sensor
/// and controller files it names (none for a built-in scenario).
pub fn scenario_inputs(scenario: &str, cfg: &RunConfig) -> Vec<PathBuf> {
    let path = Path::new(scenario);
    if !path.is_file() {
        return Vec::new();
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let s = &cfg.scenario;
    std::iter::once(path.to_path_buf())
        .chain(
            [&s.vehicle_file, &s.sensors_file, &s.controller_file]
                .into_iter()
                .flatten()
                .map(|rel| base.join(rel)),
        )
        .collect()
}

/// Every file under `dir`, for a command whose input is a whole folder.
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut folders = vec![dir.to_path_buf()];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder).into_iter().flatten().flatten() {
            match entry.file_type() {
                Ok(t) if t.is_dir() => folders.push(entry.path()),
                Ok(t) if t.is_file() => files.push(entry.path()),
                _ => {}
            }
        }
    }
    files
}

/// A list of filters naming each at most once: two of one name would publish on one topic.
pub fn distinct_filters(filters: &[FilterKind]) -> Result<()> {
    for (i, f) in filters.iter().enumerate() {
        anyhow::ensure!(
            !filters[..i].contains(f),
            "--filters names `{f}` twice ({}): each filter runs once",
            FilterKind::names(filters).join(",")
        );
    }
    Ok(())
}
