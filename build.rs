//! Records the git commit the binary is built from (and whether the work tree had changes) for
//! `dlo --version` and the provenance of checkpoints and sweep results. Outside a git checkout
//! (a source tarball) both are "unknown".

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    // Rerun when the commit, the index or any source changes (a directory is scanned whole).
    for p in [
        ".git/HEAD",
        ".git/index",
        ".git/refs",
        "src",
        "tests",
        "Cargo.toml",
        "build.rs",
    ] {
        println!("cargo:rerun-if-changed={p}");
    }
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty = match git(&["status", "--porcelain", "--untracked-files=no"]) {
        Some(s) if s.is_empty() => "clean",
        Some(_) => "dirty",
        None => "unknown",
    };
    println!("cargo:rustc-env=DLO_GIT_COMMIT={commit}");
    println!("cargo:rustc-env=DLO_GIT_TREE={dirty}");
}
