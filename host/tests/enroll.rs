//! `host enroll` as an installer runs it: the key reaches the key directory and the bundle,
//! and is never printed.

use std::process::Command;

#[test]
fn host_enroll_never_prints_the_key_and_refuses_a_unit_enrolled_already() {
    let dir = tempfile::tempdir().unwrap();
    let run = |out: &str| {
        Command::new(env!("CARGO_BIN_EXE_host"))
            .args(["enroll", "--unit", "12", "--name", "room 4 bed 2"])
            .args(["--host-addr", "10.1.2.3:7700", "--keys"])
            .arg(dir.path().join("keys"))
            .arg("--state-dir")
            .arg(dir.path().join("state"))
            .arg("--out")
            .arg(dir.path().join(out))
            .output()
            .unwrap()
    };
    let o = run("bundle");
    assert!(o.status.success(), "{o:?}");
    let key = std::fs::read_to_string(dir.path().join("keys/unit-0012.key")).unwrap();
    let key = key.trim();
    assert_eq!(key.len(), 64);
    for text in [&o.stdout, &o.stderr] {
        let text = String::from_utf8_lossy(text);
        assert!(!text.contains(key), "the key was printed: {text}");
        assert!(
            !text.contains(&key[..16]),
            "part of the key was printed: {text}"
        );
    }
    let o = run("bundle-again");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unit-0012.key"));
}
