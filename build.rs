//! Records the git commit the binary is built from, for `hmdkit --version`.

use std::path::Path;
use std::process::Command;

fn main() {
    let commit = Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown (not built from a git checkout)".into());
    // A file rather than `rustc-env`: incremental compilation did not always notice a changed
    // variable behind `env!` (a commit made after a build left the old one in `--version`),
    // while an `include_str!`ed file is tracked by its contents.
    let out = std::env::var("OUT_DIR").expect("cargo sets OUT_DIR");
    std::fs::write(Path::new(&out).join("git_commit.txt"), &commit).expect("write OUT_DIR");
    // Rebuild when HEAD moves: HEAD itself (a branch switch) and the branch it names.
    println!("cargo:rerun-if-changed=build.rs");
    if Path::new(".git/HEAD").exists() {
        println!("cargo:rerun-if-changed=.git/HEAD");
        if let Ok(head) = std::fs::read_to_string(".git/HEAD")
            && let Some(r) = head.trim().strip_prefix("ref: ")
            && Path::new(".git").join(r).exists()
        {
            println!("cargo:rerun-if-changed=.git/{r}");
        }
    }
}
