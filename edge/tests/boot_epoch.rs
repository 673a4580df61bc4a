//! The unit's boot epoch as an installer meets it: the `edge` program refuses to start
//! without a good epoch file (naming it and what to do), creates one with `edge init-state`,
//! and takes a new epoch on every start whatever the wall clock says: two starts in a row,
//! the second with the clock set back by a day (libfaketime), never repeat a nonce. Its logs
//! carry no colour codes when they go to a file, and are JSON lines with `--log-format json`.

use std::collections::{BTreeSet, HashMap};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use crate::common;

use common::Ward;
use edge::source::recording::{record, RecordLimit};
use protocol::{open_frame, Direction, Header, Peer, UnitId, UnitKey, Uplink};

/// Environment variables of a child process.
type Env<'a> = &'a [(&'a str, &'a str)];

const LIBFAKETIME: &str = "/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1";

struct Unit {
    dir: tempfile::TempDir,
    cfg: PathBuf,
    key: UnitKey,
    host: UdpSocket,
}

const UNIT: UnitId = UnitId(4);

impl Unit {
    /// A unit configuration streaming a short empty-room recording (at its recorded 30 fps, so
    /// every frame is processed) to a socket of the test.
    fn new() -> Unit {
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("room.cpdepth");
        record(
            // The empty room only.
            &mut Ward {
                next: 0,
                empty: 8,
                count: 8,
            },
            &rec,
            RecordLimit::Frames(100),
        )
        .unwrap();
        let host = UdpSocket::bind("127.0.0.1:0").unwrap();
        host.set_nonblocking(true).unwrap();
        let key_hex = "3e".repeat(32);
        std::fs::write(dir.path().join("unit.key"), &key_hex).unwrap();
        let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/edge-top-q8_0.gguf");
        let cfg = dir.path().join("unit.toml");
        std::fs::write(
            &cfg,
            format!(
                "unit_id = {}\nkey_file = {:?}\nhost = \"{}\"\nstate_dir = {:?}\n\n\
                 [sensor]\nkind = \"replay\"\npath = {:?}\n\n\
                 [model]\npath = {:?}\n\n[people]\nlearn_frames = 3\n",
                UNIT.0,
                dir.path().join("unit.key").display().to_string(),
                host.local_addr().unwrap(),
                dir.path().join("state").display().to_string(),
                rec.display().to_string(),
                model.display().to_string()
            ),
        )
        .unwrap();
        Unit {
            key: UnitKey::from_hex(&key_hex).unwrap(),
            dir,
            cfg,
            host,
        }
    }

    fn epoch_file(&self) -> PathBuf {
        self.dir.path().join("state").join("epoch")
    }

    fn edge(&self, args: &[&str], env: &[(&str, &str)]) -> Output {
        let mut c = Command::new(env!("CARGO_BIN_EXE_edge"));
        c.arg("--config").arg(&self.cfg).args(args);
        for (k, v) in env {
            c.env(k, v);
        }
        c.output().unwrap()
    }

    /// Every datagram waiting on the host socket, opened: (header, message).
    fn received(&self, peer: &mut HashMap<UnitId, Peer>) -> Vec<(Header, Uplink)> {
        let mut buf = [0u8; 2048];
        let mut got = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut idle = 0;
        while Instant::now() < deadline && idle < 20 {
            match self.host.recv_from(&mut buf) {
                Ok((n, _)) => {
                    idle = 0;
                    let f = open_frame::<Uplink, _>(peer, &buf[..n]).expect("authentic frame");
                    got.push((f.header, f.message));
                }
                Err(_) => {
                    idle += 1;
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        got
    }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn the_unit_will_not_start_without_a_good_epoch_file_and_names_it() {
    let u = Unit::new();
    let path = u.epoch_file().display().to_string();
    // No state directory, no file: refused, naming the file and the command.
    for args in [&["run"][..], &["--check"]] {
        let o = u.edge(args, &[]);
        assert!(
            !o.status.success(),
            "{args:?} started without an epoch file"
        );
        let e = stderr(&o);
        assert!(e.contains(&path) && e.contains("edge init-state"), "{e}");
    }
    assert!(u.received(&mut HashMap::new()).is_empty(), "nothing sent");
    std::fs::create_dir_all(u.dir.path().join("state")).unwrap();
    let o = u.edge(&["init-state"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains(&path));
    // A second init keeps the file.
    let o = u.edge(&["init-state"], &[]);
    assert!(!o.status.success() && stderr(&o).contains("exists already"));
    let o = u.edge(&["--check"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::read_to_string(u.epoch_file())
        .unwrap()
        .contains("epoch = 0"));
    // Corrupted: refused, named, and left as it was.
    std::fs::write(u.epoch_file(), "epoch = twelve\n").unwrap();
    let o = u.edge(&["run"], &[]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains(&path) && e.contains("not a boot epoch state file"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_to_string(u.epoch_file()).unwrap(),
        "epoch = twelve\n"
    );
    // Unwritable (the state directory is a file now): refused before anything is sealed.
    std::fs::remove_dir_all(u.dir.path().join("state")).unwrap();
    std::fs::write(u.dir.path().join("state"), "").unwrap();
    let o = u.edge(&["run"], &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(&path), "{}", stderr(&o));
    assert!(u.received(&mut HashMap::new()).is_empty(), "nothing sent");
}

#[test]
fn epoch_of_two_starts_in_a_row_differs_and_a_clock_set_back_by_a_day_changes_nothing() {
    let u = Unit::new();
    std::fs::create_dir_all(u.dir.path().join("state")).unwrap();
    assert!(u.edge(&["init-state"], &[]).status.success());
    let mut peer = HashMap::new();
    peer.insert(UNIT, Peer::new(&u.key, Direction::Uplink));
    let faketime = Path::new(LIBFAKETIME).exists();
    if !faketime {
        eprintln!("skipping the clock set back: {LIBFAKETIME} missing (Debian package faketime)");
    }
    let back_a_day: &[(&str, &str)] = if faketime {
        &[("LD_PRELOAD", LIBFAKETIME), ("FAKETIME", "-1d")]
    } else {
        &[]
    };
    if faketime {
        // The preload really does move this process tree's clock.
        let now = |env: &[(&str, &str)]| -> i64 {
            let mut c = Command::new("date");
            c.arg("+%s");
            for (k, v) in env {
                c.env(k, v);
            }
            String::from_utf8_lossy(&c.output().unwrap().stdout)
                .trim()
                .parse()
                .unwrap()
        };
        let shift = now(&[]) - now(back_a_day);
        assert!(
            (86_000..86_800).contains(&shift),
            "faketime moved {shift} s"
        );
    }
    let mut triples = BTreeSet::new();
    let mut epochs = Vec::new();
    let runs: [(&[&str], Env); 3] = [
        (&["run"], &[]),
        (&["run"], back_a_day),
        (&["--log-format", "json", "run"], &[]),
    ];
    for (args, env) in runs {
        let o = u.edge(args, env);
        assert!(o.status.success(), "{}", stderr(&o));
        // Logs for journald and files: no colour codes off a terminal; JSON lines on request.
        let logs = String::from_utf8_lossy(&o.stdout);
        assert!(!logs.contains('\x1b'), "colour codes in {logs}");
        assert!(!logs.trim().is_empty(), "no log lines");
        if args.contains(&"json") {
            for line in logs.lines() {
                let v: serde_json::Value = serde_json::from_str(line).expect(line);
                assert!(v["level"].is_string() && v["fields"].is_object(), "{line}");
            }
        }
        let got = u.received(&mut peer);
        assert!(
            got.iter().any(|(_, m)| matches!(m, Uplink::Skeletons(_))),
            "{got:?}"
        );
        let run_epochs: BTreeSet<u32> = got.iter().map(|(h, _)| h.epoch).collect();
        assert_eq!(run_epochs.len(), 1, "one epoch per start: {run_epochs:?}");
        epochs.extend(run_epochs);
        for (h, _) in &got {
            assert!(
                triples.insert((h.unit, h.epoch, h.seq)),
                "nonce (unit {}, epoch {}, seq {}) sealed twice",
                h.unit.0,
                h.epoch,
                h.seq
            );
        }
    }
    // The frames of every start were accepted by one receiver in order: none looked stale.
    assert_eq!(epochs, [1, 2, 3]);
    assert!(std::fs::read_to_string(u.epoch_file())
        .unwrap()
        .contains("epoch = 3"));
}

#[test]
fn a_learned_background_is_saved_loaded_at_the_next_start_and_relearned_on_request() {
    let u = Unit::new();
    let bg = u.dir.path().join("state").join("background.bin");
    let text = std::fs::read_to_string(&u.cfg).unwrap();
    std::fs::write(
        &u.cfg,
        format!("{text}background = {:?}\n", bg.display().to_string()),
    )
    .unwrap();
    std::fs::create_dir_all(u.dir.path().join("state")).unwrap();
    assert!(u.edge(&["init-state"], &[]).status.success());
    let o = u.edge(&["run"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("background saved"));
    let saved = edge::people::background::Background::load(&bg).unwrap();
    assert_eq!((saved.width, saved.height), (320, 240));
    // The next start uses it: no learning, so every frame is processed.
    let o = u.edge(&["run"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!String::from_utf8_lossy(&o.stdout).contains("background learned"));
    // A damaged file is relearned and replaced, not a start-up failure.
    std::fs::write(&bg, b"garbage").unwrap();
    let o = u.edge(&["run"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let logs = String::from_utf8_lossy(&o.stdout);
    assert!(logs.contains("learning the background again"), "{logs}");
    assert!(edge::people::background::Background::load(&bg).is_ok());
    // On request, forgotten.
    let o = u.edge(&["relearn-background"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!bg.exists());
}
