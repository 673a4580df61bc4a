//! The workspace's programs, for the tests that run them as processes.
//!
//! Cargo hands a package's integration tests only that package's own binaries
//! (`CARGO_BIN_EXE_*`), so the tests here find the host's next to their own build: the
//! README's `cargo test --workspace` builds it in the same run. When it is missing, or older
//! than the host's sources (`cargo test -p tests` after an edit), it is built first with the
//! cargo that built these tests, in the same profile and target directory.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::SystemTime;

/// The `host` binary, built from the current sources.
pub fn host() -> &'static Path {
    static HOST: OnceLock<PathBuf> = OnceLock::new();
    HOST.get_or_init(|| current("host", "host"))
}

/// `bin` of `package`, rebuilt when it is missing or older than the package's sources.
fn current(package: &str, bin: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary's own path");
    // target/<profile>/deps/<test binary>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test binary lies in <target>/<profile>/deps");
    let path = profile_dir.join(bin);
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate lies in the workspace");
    let built = std::fs::metadata(&path).and_then(|m| m.modified()).ok();
    let sources = newest(&workspace.join(package).join("src"));
    if built.is_some_and(|b| sources.is_none_or(|s| s <= b)) {
        return path;
    }
    let mut cmd = Command::new(env!("CARGO"));
    cmd.current_dir(workspace)
        .args(["build", "--locked", "--package", package, "--bin", bin])
        .arg("--target-dir")
        .arg(profile_dir.parent().expect("<target>/<profile>"));
    match profile_dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") | None => {}
        Some("release") => {
            cmd.arg("--release");
        }
        Some(other) => {
            cmd.args(["--profile", other]);
        }
    }
    let status = cmd.status().expect("running cargo to build the host");
    assert!(
        status.success(),
        "building {bin} failed ({status}): run `cargo build -p {package}` and look at its errors"
    );
    path
}

/// The newest modification time of the files under `dir`.
fn newest(dir: &Path) -> Option<SystemTime> {
    let mut newest = None;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).ok()?.flatten() {
            let p = entry.path();
            if p.is_dir() {
                stack.push(p);
            } else if let Ok(t) = entry.metadata().and_then(|m| m.modified()) {
                newest = newest.max(Some(t));
            }
        }
    }
    newest
}
