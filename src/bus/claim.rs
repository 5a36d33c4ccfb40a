//! Who runs on a prefix. iceoryx2 lets any process open a run's services, so a second run
//! started on a prefix in use would join the first one's topics and mix the two runs' samples.
//! A run claims its prefix before any participant joins: a launch or a replay holds it whole,
//! a participant started by hand holds its own name on it. The claims are advisory file locks,
//! which the kernel releases when their holder dies, however it dies.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ClaimError {
    #[error("prefix `{prefix}` is in use by {holder}: choose another --prefix, or end that run first")]
    InUse { prefix: String, holder: String },
    #[error("prefix `{prefix}`: cannot claim it at {}", path.display())]
    Io {
        prefix: String,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A held claim; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct PrefixClaim {
    _locks: Vec<File>,
}

/// Where the claims live: beside iceoryx2's own files, one directory for every user's runs.
fn claims_dir() -> PathBuf {
    std::env::temp_dir().join("fsvd-prefixes")
}

impl PrefixClaim {
    /// The whole prefix, for a launch or a replay: refused while anything else holds any claim
    /// on it.
    pub fn whole_run(prefix: &str) -> Result<Self, ClaimError> {
        Self::whole_run_in(&claims_dir(), prefix)
    }

    /// One participant's name on the prefix, for a process started by hand (an estimator next
    /// to a simulator outside the run, say): refused while a launch holds the prefix or the
    /// same participant already runs on it.
    pub fn participant(prefix: &str, name: &str) -> Result<Self, ClaimError> {
        Self::participant_in(&claims_dir(), prefix, name)
    }

    fn whole_run_in(dir: &Path, prefix: &str) -> Result<Self, ClaimError> {
        let path = dir.join(format!("{prefix}.lock"));
        let mut run = open(dir, &path, prefix)?;
        match run.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                return Err(ClaimError::InUse {
                    prefix: prefix.to_string(),
                    holder: holders(dir, prefix, &mut run),
                })
            }
            Err(TryLockError::Error(source)) => return Err(io(prefix, &path, source)),
        }
        sign(&mut run).map_err(|source| io(prefix, &path, source))?;
        Ok(Self { _locks: vec![run] })
    }

    fn participant_in(dir: &Path, prefix: &str, name: &str) -> Result<Self, ClaimError> {
        let run_path = dir.join(format!("{prefix}.lock"));
        let mut run = open(dir, &run_path, prefix)?;
        match run.try_lock_shared() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                return Err(ClaimError::InUse {
                    prefix: prefix.to_string(),
                    holder: signature(&mut run).unwrap_or_else(|| "another run".to_string()),
                })
            }
            Err(TryLockError::Error(source)) => return Err(io(prefix, &run_path, source)),
        }
        let own_path = dir.join(format!("{prefix}@{}.lock", name.replace('/', "-")));
        let mut own = open(dir, &own_path, prefix)?;
        match own.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let holder = signature(&mut own).unwrap_or_else(|| "another process".to_string());
                return Err(ClaimError::InUse {
                    prefix: prefix.to_string(),
                    holder: format!("{name} already running there ({holder})"),
                });
            }
            Err(TryLockError::Error(source)) => return Err(io(prefix, &own_path, source)),
        }
        sign(&mut own).map_err(|source| io(prefix, &own_path, source))?;
        Ok(Self { _locks: vec![run, own] })
    }
}

fn io(prefix: &str, path: &Path, source: std::io::Error) -> ClaimError {
    ClaimError::Io {
        prefix: prefix.to_string(),
        path: path.to_path_buf(),
        source,
    }
}

fn open(dir: &Path, path: &Path, prefix: &str) -> Result<File, ClaimError> {
    std::fs::create_dir_all(dir).map_err(|source| io(prefix, dir, source))?;
    OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|source| io(prefix, path, source))
}

/// Writes who holds the lock: the process id and its command line.
fn sign(file: &mut File) -> std::io::Result<()> {
    let pid = std::process::id();
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    file.set_len(0)?;
    file.rewind()?;
    write!(file, "pid {pid} (`{command}`)")?;
    file.flush()
}

fn signature(file: &mut File) -> Option<String> {
    let mut text = String::new();
    file.rewind().ok()?;
    file.read_to_string(&mut text).ok()?;
    let text = text.trim();
    (!text.is_empty()).then(|| text.chars().take(200).collect())
}

/// Who holds a prefix: the run that holds it whole, or the participants started by hand.
fn holders(dir: &Path, prefix: &str, run: &mut File) -> String {
    // Held whole, the shared lock is refused too; held by participants only, it is granted.
    if matches!(run.try_lock_shared(), Err(TryLockError::WouldBlock)) {
        return signature(run).unwrap_or_else(|| "another run".to_string());
    }
    let _ = run.unlock();
    let mut held = Vec::new();
    let own = format!("{prefix}@");
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let file_name = entry.file_name().to_string_lossy().into_owned();
        let Some(name) = file_name.strip_prefix(&own).and_then(|n| n.strip_suffix(".lock")) else {
            continue;
        };
        let Ok(mut file) = File::open(entry.path()) else {
            continue;
        };
        if matches!(file.try_lock_shared(), Err(TryLockError::WouldBlock)) {
            held.push(format!("{name} ({})", signature(&mut file).unwrap_or_default()));
        }
    }
    if held.is_empty() {
        "another process".to_string()
    } else {
        held.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fsvd-claims-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_prefix_held_whole_refuses_a_second_run_and_any_participant() {
        let d = dir("whole");
        let first = PrefixClaim::whole_run_in(&d, "run-a").expect("first run");
        let second = PrefixClaim::whole_run_in(&d, "run-a").expect_err("second run on the same prefix");
        assert!(
            second.to_string().contains(&format!("pid {}", std::process::id())),
            "{second}"
        );
        assert!(PrefixClaim::participant_in(&d, "run-a", "estimate-fsvd").is_err());
        assert!(PrefixClaim::whole_run_in(&d, "run-b").is_ok(), "another prefix is free");
        drop(first);
        assert!(
            PrefixClaim::whole_run_in(&d, "run-a").is_ok(),
            "released with its holder"
        );
    }

    #[test]
    fn participants_by_hand_share_a_prefix_but_not_a_name() {
        let d = dir("hand");
        let _fsvd = PrefixClaim::participant_in(&d, "run-a", "estimate-fsvd").expect("fsvd");
        let _ins = PrefixClaim::participant_in(&d, "run-a", "estimate-ins").expect("ins beside it");
        let twice = PrefixClaim::participant_in(&d, "run-a", "estimate-fsvd").expect_err("fsvd twice");
        assert!(twice.to_string().contains("estimate-fsvd already running"), "{twice}");
        let launch = PrefixClaim::whole_run_in(&d, "run-a").expect_err("a launch over them");
        let text = launch.to_string();
        assert!(
            text.contains("estimate-fsvd") && text.contains("estimate-ins"),
            "{text}"
        );
    }
}
