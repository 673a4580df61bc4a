//! Recording and replay: a recorded scene replays to the same tracks and events, across
//! rotated files; and a real `host run --record --json-udp` killed with SIGKILL leaves a
//! readable MCAP file holding the frames up to about a second before the kill, which
//! `host replay` reruns to the same tracks, after streaming its tracks and events as JSON.

use super::common;

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::{inputs, site, site_text};
use host::output::json::Message;
use host::pipeline::{Input, Pipeline};
use host::record::read::{read, Record};
use host::record::{Item, RecordConfig, Recorder};
use host::replay::replay;
use protocol::UnitKey;
use tools::sim::script::{lying, standing, Ease, Script};
use tools::sim::{SimUnit, SimUnitConfig};

/// A fresh, empty directory for one test.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ceiling-pose-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_recording_replays_to_the_same_tracks_and_events() {
    let dir = scratch("replay");
    let site = site("rising", "");
    let people = [
        Script::new(standing([0.5, 2.0], 0.0))
            .walk_to([5.5, 2.0], 1.0)
            .hold(2.0),
        Script::new(standing([4.0, 2.8], 0.0))
            .hold(2.0)
            .move_to(lying([4.5, 2.8], 0.0, 0.0), 0.7, Ease::Fall)
            .hold(4.0),
    ];
    let mut cfg = RecordConfig::new(&dir, "replay-test");
    // Small files, so the recording spans several and replay must chain them.
    cfg.max_file_bytes = 40_000;
    let mut rec = Recorder::create(cfg, &site.name, &site_text("rising", ""), 1).unwrap();
    // The live run, recorded in the order the service publishes.
    let mut live = Pipeline::new(&site, Default::default());
    let (mut updates, mut events, mut ids) = (0u64, Vec::new(), std::collections::BTreeSet::new());
    for (n, input) in inputs(&site, &people, 8.0, 11).into_iter().enumerate() {
        let input = Arc::new(input);
        rec.write(&Item::Input(input.clone()));
        let step = live.step(&input);
        if step.has_update() {
            updates += 1;
            ids.extend(step.update.tracks.iter().map(|t| t.id));
            rec.write(&Item::Update(Arc::new(step.update.clone())));
        }
        for e in &step.events {
            rec.write(&Item::Event(Arc::new(e.clone())));
        }
        events.extend(step.events);
        // The writer thread flushes once a second; here, every 100 inputs.
        if n % 100 == 99 {
            rec.flush();
        }
    }
    let stats = rec.finish();
    assert!(stats.files.len() >= 3, "{:?}", stats.files);
    assert!(events.iter().any(|e| e.kind.name() == "fall"));
    assert!(events.iter().any(|e| e.kind.name() == "zone_exited"));

    let r = replay(&stats.files, None, |_, _| {}).unwrap();
    assert_eq!(r.sessions, 1);
    assert!(r.notes.is_empty(), "{:?}", r.notes);
    assert_eq!(r.updates, (updates, updates));
    assert_eq!(r.updates_compared, updates);
    assert_eq!(
        (r.updates_differing, r.events_differing),
        (0, 0),
        "{:?}",
        r.first_difference
    );
    assert_eq!(r.events_compared, events.len() as u64);
    assert_eq!(r.replayed_events, events);
    assert_eq!(r.track_ids, ids);
    assert_eq!(r.final_tracks, live.tracks());

    // Another site file (no zones) replays the same tracks but other events, and says so.
    let mut bare = site.clone();
    bare.zones.clear();
    let r = replay(&stats.files, Some(&bare), |_, _| {}).unwrap();
    assert_eq!(r.updates_differing, 0);
    assert!(r.events_differing > 0 || r.events.0 != r.events.1);
    assert!(!r.same() || r.events.0 != r.events.1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn reading_refuses_what_is_not_a_recording_naming_the_file() {
    let dir = scratch("bad");
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file").unwrap();
    let e = read(std::slice::from_ref(&junk))
        .next()
        .unwrap()
        .unwrap_err();
    assert!(e.to_string().contains("junk.mcap"), "{e}");
    let missing = dir.join("missing.mcap");
    let e = replay(&[missing], None, |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("missing.mcap"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The unit's key in the test's key directory.
const KEY: [u8; 32] = [7; 32];

fn write_site_and_keys(dir: &Path) -> (PathBuf, PathBuf) {
    let site = dir.join("site.toml");
    std::fs::write(
        &site,
        r#"
name = "kill-test"
[room]
outline = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]
ceiling_m = 2.8
[[unit]]
id = 1
position_m = [2.0, 2.0, 2.8]
rpy_deg = [180.0, 0.0, 0.0]
[[zone]]
name = "middle"
kind = "area"
polygon = [[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, 3.0]]
"#,
    )
    .unwrap();
    let keys = dir.join("keys");
    std::fs::create_dir_all(&keys).unwrap();
    let hex: String = KEY.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::write(keys.join("unit-1.key"), hex).unwrap();
    (site, keys)
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_killed_host_leaves_a_readable_recording() {
    let dir = scratch("kill");
    let (site, keys) = write_site_and_keys(&dir);
    let rec_dir = dir.join("rec");
    let port = free_udp_port();
    let host_addr: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let log = std::fs::File::create(dir.join("host.log")).unwrap();
    let json = UdpSocket::bind("127.0.0.1:0").unwrap();
    json.set_nonblocking(true).unwrap();
    let state = dir.join("state");
    std::fs::create_dir_all(&state).unwrap();
    host::state::HostState::create(&state).unwrap();
    let mut child = Command::new(tests::programs::host())
        .args(["run", "--site"])
        .arg(&site)
        .arg("--keys")
        .arg(&keys)
        .arg("--state-dir")
        .arg(&state)
        .args(["--listen", &host_addr.to_string(), "--record"])
        .arg(&rec_dir)
        .arg("--json-udp")
        .arg(json.local_addr().unwrap().to_string())
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();

    // One unit, on the test's own clock, answering the host's clock requests.
    let mut cfg = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    cfg.key = UnitKey::from_bytes(KEY);
    cfg.drop_frame = 0.0;
    cfg.miss_person = 0.0;
    cfg.clock_offset_us = 5_000_000;
    let mut unit = SimUnit::new(cfg, 3);
    let person = Script::new(standing([1.5, 2.0], 0.0))
        .walk_to([2.5, 2.0], 0.5)
        .walk_to([1.5, 2.0], 0.5)
        .walk_to([2.5, 2.0], 0.5)
        .walk_to([1.5, 2.0], 0.5);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(2)))
        .unwrap();
    let start = Instant::now();
    let now_us = || start.elapsed().as_micros() as u64;
    let mut sent: Vec<(u32, Instant)> = Vec::new();
    let mut next_frame = Instant::now();
    let mut buf = [0u8; 1024];
    let send = |datagrams: Vec<Vec<u8>>| {
        for d in &datagrams {
            let _ = sock.send_to(d, host_addr);
        }
        !datagrams.is_empty()
    };
    send(unit.start(now_us()));
    // Run until the host has recorded for a while, then 3 s more.
    let mut kill_at: Option<Instant> = None;
    loop {
        if kill_at.is_none() && start.elapsed() > Duration::from_secs(1) {
            let recording = std::fs::read_dir(&rec_dir)
                .map(|d| d.count() > 0)
                .unwrap_or(false);
            if recording {
                kill_at = Some(Instant::now() + Duration::from_secs(4));
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the host never started recording; see {}",
            dir.join("host.log").display()
        );
        if kill_at.is_some_and(|k| Instant::now() >= k) {
            break;
        }
        if Instant::now() >= next_frame {
            next_frame += Duration::from_millis(33);
            let t = now_us();
            let truth = [person.joints_at(t as f64 / 1e6)];
            // One person fits one frame: the frame's sequence number is the next one.
            let seq = unit.session().and_then(|s| s.next_seq()).unwrap();
            if send(unit.frame(t, &truth)) {
                sent.push((seq, Instant::now()));
            }
            send(unit.tick(t));
        }
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            let received = now_us();
            send(unit.answer(&buf[..n], received, now_us()));
        }
    }
    // SIGKILL: no shutdown, no footer, nothing flushed on the way out.
    child.kill().unwrap();
    let killed = Instant::now();
    child.wait().unwrap();

    // The JSON stream: periodic tracks messages with the person, and the zone entry.
    let mut grams = Vec::new();
    let mut jbuf = vec![0u8; 65_536];
    while let Ok(n) = json.recv(&mut jbuf) {
        grams.push(Message::from_json(&jbuf[..n]).unwrap());
    }
    let with_person = grams
        .iter()
        .filter(|m| matches!(m, Message::Tracks(t) if t.site == "kill-test" && t.tracks.len() == 1))
        .count();
    assert!(
        with_person > 10,
        "{with_person} tracks messages with the person"
    );
    assert!(
        grams.iter().any(|m| matches!(m, Message::Event(e)
            if e.event.kind.name() == "zone_entered" && e.event.zone.as_deref() == Some("middle"))),
        "no zone entry on the JSON stream"
    );

    let files = host::record::files_in(&rec_dir).unwrap();
    assert_eq!(files.len(), 1, "{files:?}");
    let mut seqs = Vec::new();
    let mut reader = read(&files);
    let mut session = None;
    for r in &mut reader {
        match r.unwrap() {
            Record::Session(s) => session = Some(s),
            Record::Input(Input::Frame(v)) => seqs.push(v.seq),
            _ => {}
        }
    }
    let session = session.expect("a session message");
    assert_eq!(session.site_name, "kill-test");
    assert!(session.site_toml.contains("kill-test"));
    assert!(seqs.len() > 60, "only {} frames recorded", seqs.len());
    // Every frame the host accepted is there, in order, up to the last flush.
    let first = sent.iter().position(|(s, _)| *s == seqs[0]).unwrap();
    let expected: Vec<u32> = sent[first..first + seqs.len()]
        .iter()
        .map(|(s, _)| *s)
        .collect();
    assert_eq!(seqs, expected);
    // The last recorded frame left the unit at most about a second (the flush interval,
    // plus slack for a busy machine) before the kill.
    let last_sent = sent
        .iter()
        .find(|(s, _)| s == seqs.last().unwrap())
        .unwrap()
        .1;
    let lost = killed.duration_since(last_sent);
    assert!(
        lost < Duration::from_millis(2_000),
        "lost the last {lost:?}"
    );

    // `host replay` reads the cut-short file and gets the tracks the host had.
    let out = Command::new(tests::programs::host())
        .arg("replay")
        .arg(&files[0])
        .arg("--expect-same")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("the replay gives the same tracks"), "{text}");
    assert!(text.contains(" 0 differ"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn foxglove_channels_draw_the_ward_in_foxglove_schemas_read_back_by_the_mcap_reader() {
    let dir = scratch("foxglove");
    let site = site("rising", "");
    let people = [
        Script::new(standing([0.5, 2.0], 0.0))
            .walk_to([5.5, 2.0], 1.0)
            .hold(1.0),
        Script::new(standing([4.0, 2.8], 0.0))
            .hold(1.0)
            .move_to(lying([4.5, 2.8], 0.0, 0.0), 0.7, Ease::Fall)
            .hold(4.0),
    ];
    let run = uuid_of("0d5c7a3e-91b2-4f1a-8c33-5e2a9b7d4c10");
    let mut cfg = RecordConfig::new(&dir, "foxglove-test");
    cfg.run_id = Some(run);
    let mut rec = Recorder::create(cfg, &site.name, &site_text("rising", ""), 1).unwrap();
    let mut live = Pipeline::new(&site, Default::default());
    let (mut updates, mut events) = (0usize, Vec::new());
    for input in inputs(&site, &people, 7.0, 5) {
        let input = Arc::new(input);
        rec.write(&Item::Input(input.clone()));
        let step = live.step(&input);
        if step.has_update() {
            updates += 1;
            rec.write(&Item::Update(Arc::new(step.update.clone())));
        }
        for e in &step.events {
            rec.write(&Item::Event(Arc::new(e.clone())));
        }
        events.extend(step.events);
    }
    let stats = rec.finish();
    assert_eq!(stats.files.len(), 1);
    assert!(events.iter().any(|e| e.kind.name() == "fall"));

    // Foxglove's own schemas, as stored with their source (host/schemas/foxglove/README.md).
    let schema = |name: &str| {
        let path = format!(
            "{}/../host/schemas/foxglove/{name}.json",
            env!("CARGO_MANIFEST_DIR")
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        (jsonschema::validator_for(&v).unwrap(), v)
    };
    let validators = [
        ("foxglove.SceneUpdate", schema("SceneUpdate")),
        ("foxglove.FrameTransforms", schema("FrameTransforms")),
        ("foxglove.Log", schema("Log")),
    ];
    let bytes = std::fs::read(&stats.files[0]).unwrap();
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    let mut scenes = Vec::new();
    let mut logs = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let s = m.channel.schema.as_ref().unwrap();
        *counts
            .entry(format!("{} {}", m.channel.topic, s.name))
            .or_default() += 1;
        assert_eq!(
            (m.channel.message_encoding.as_str(), s.encoding.as_str()),
            ("json", "jsonschema")
        );
        let Some((_, (v, published))) = validators.iter().find(|(n, _)| *n == s.name) else {
            continue;
        };
        // The schema in the file is Foxglove's.
        let stored = serde_json::from_slice::<serde_json::Value>(&s.data).unwrap();
        assert_eq!(&stored, published);
        let msg: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let errors: Vec<String> = v.iter_errors(&msg).map(|e| e.to_string()).collect();
        assert!(errors.is_empty(), "{}: {errors:?}", m.channel.topic);
        match s.name.as_str() {
            "foxglove.SceneUpdate" => scenes.push(msg),
            "foxglove.Log" => logs.push(msg),
            _ => {}
        }
    }
    let count = |k: &str| counts.get(k).copied().unwrap_or(0);
    assert_eq!(
        count("/foxglove/tf foxglove.FrameTransforms"),
        1,
        "{counts:?}"
    );
    assert_eq!(
        count("/foxglove/log foxglove.Log"),
        events.len(),
        "{counts:?}"
    );
    assert_eq!(count("/tracks ceiling_pose.Update"), updates);
    // The people at about 10 Hz over 7 s, plus the site once.
    let n = count("/foxglove/scene foxglove.SceneUpdate");
    assert!((50..=80).contains(&n), "{n} scene updates");
    // The site: the room, its three zones, the bed as a box, the units' fields of view.
    let ids: Vec<&str> = scenes[0]["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert!(
        ids.contains(&"room") && ids.contains(&"zone-bed-1"),
        "{ids:?}"
    );
    assert!(
        ids.contains(&"unit-1-fov") && ids.contains(&"unit-2-fov"),
        "{ids:?}"
    );
    // A person: 15 joints as spheres, 14 bones as a line list, the id as text.
    let person = scenes
        .iter()
        .flat_map(|s| s["entities"].as_array().unwrap())
        .find(|e| e["id"].as_str().unwrap().starts_with("track-"))
        .unwrap();
    assert_eq!(person["spheres"].as_array().unwrap().len(), 15);
    assert_eq!(person["lines"][0]["points"].as_array().unwrap().len(), 28);
    assert!(person["texts"][0]["text"]
        .as_str()
        .unwrap()
        .starts_with('#'));
    // The fall, as a warning naming its uid.
    let fall = events.iter().find(|e| e.kind.name() == "fall").unwrap();
    let uid = format!("0d5c7a3e-91b2-4f1a-8c33-5e2a9b7d4c10:{}", fall.id);
    assert!(logs
        .iter()
        .any(|l| l["level"] == 3 && l["message"].as_str().unwrap().contains(&uid)));
    let _ = std::fs::remove_dir_all(&dir);
}

fn uuid_of(s: &str) -> uuid::Uuid {
    uuid::Uuid::parse_str(s).unwrap()
}
