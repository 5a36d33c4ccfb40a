//! Records the git revision in the binary for the MCAP metadata (docs/design.md, "Recording").
use std::process::Command;

/// The trimmed output of `git args`, if git ran and said something.
fn git(args: &[&str]) -> Option<String> {
    Command::new("git")
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
}

fn main() {
    let revision = git(&["describe", "--always", "--dirty", "--abbrev=12"]).unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=FSVD_GIT_REVISION={revision}");
    // In a linked worktree `.git` is a file; its HEAD and index live in the directory git
    // names, and watching paths that do not exist would rerun this script on every build.
    let git_dir = git(&["rev-parse", "--git-dir"]).unwrap_or_else(|| ".git".to_string());
    println!("cargo:rerun-if-changed={git_dir}/HEAD");
    println!("cargo:rerun-if-changed={git_dir}/index");
}
