//! The README's listing of the INS/GPS is the filter's code as it is: `src/filters/ins.rs`
//! without its comments, blank lines and imports, in under 150 lines.

use std::path::Path;

fn read(path: &str) -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(path)).expect("a file of the repository")
}

#[test]
fn the_readme_shows_the_whole_ins_definition_as_it_is() {
    let code: Vec<String> = read("src/filters/ins.rs")
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.trim().starts_with("//") && !l.starts_with("use "))
        .map(str::to_string)
        .collect();
    let readme = read("README.md");
    let start = readme
        .find("The INS/GPS's whole definition")
        .and_then(|i| readme[i..].find("```rust\n").map(|j| i + j + "```rust\n".len()))
        .expect("the README lists the INS/GPS");
    let end = start + readme[start..].find("\n```").expect("the listing ends");
    let listed: Vec<&str> = readme[start..end].lines().collect();
    assert_eq!(listed, code, "README's listing differs from src/filters/ins.rs");
    assert!(code.len() < 150, "the INS/GPS is {} lines", code.len());
    assert!(
        readme.contains(&format!("({} lines)", code.len())),
        "the README gives the listing's length"
    );
}
