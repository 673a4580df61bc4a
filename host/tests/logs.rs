//! The host's logs as a service manager collects them: plain text without colour codes when
//! standard output is not a terminal, and one JSON object a line with `--log-format json`.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The first `n` lines `host run` writes to its (piped) standard output.
fn first_lines(format: &str, n: usize) -> Vec<String> {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys");
    std::fs::create_dir_all(&keys).unwrap();
    // Keys for the example site's three units, so the first lines are the start-up ones.
    for (i, k) in ["22", "23", "24"].iter().enumerate() {
        std::fs::write(keys.join(format!("unit-000{}.key", i + 1)), k.repeat(32)).unwrap();
    }
    let state = dir.path().join("state");
    let exe = env!("CARGO_BIN_EXE_host");
    let init = Command::new(exe)
        .args(["init-state", "--state-dir"])
        .arg(&state)
        .output()
        .unwrap();
    assert!(init.status.success(), "{init:?}");
    let site = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/site.toml");
    let mut child = Command::new(exe)
        .args(["--log-format", format, "run", "--site", site])
        .args(["--listen", "127.0.0.1:0", "--no-mqtt", "--keys"])
        .arg(&keys)
        .arg("--state-dir")
        .arg(&state)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        BufReader::new(out)
            .lines()
            .take(n)
            .map_while(Result::ok)
            .collect::<Vec<_>>()
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    while !reader.is_finished() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    reader.join().unwrap()
}

#[test]
fn host_logs_have_no_colour_codes_off_a_terminal_and_json_lines_on_request() {
    let text = first_lines("text", 2);
    assert_eq!(text.len(), 2, "{text:?}");
    for l in &text {
        assert!(!l.contains('\x1b'), "colour codes in {l:?}");
        assert!(l.contains("INFO"), "{l}");
    }
    let json = first_lines("json", 2);
    assert_eq!(json.len(), 2, "{json:?}");
    for l in &json {
        let v: serde_json::Value = serde_json::from_str(l).expect(l);
        assert_eq!(v["level"], "INFO", "{l}");
        assert!(v["fields"]["message"].is_string(), "{l}");
    }
}
