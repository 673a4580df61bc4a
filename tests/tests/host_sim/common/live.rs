//! For the tests of the live outputs (dashboard, MQTT): a recorded scene replayed into the
//! service's broadcast channels, unit health, and the external programs those tests drive.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use host::ingest::UnitHealth;
use host::pipeline::{Pipeline, Step};
use host::record::{Item, RecordConfig, Recorder};
use host::service::{IngestReport, Outputs};
use host::site::Site;
use protocol::SensorState;
use tools::sim::script::{lying, standing, Ease, Script};

use super::{inputs, site_text, T0_US};

/// A fresh, empty directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ceiling-pose-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Script time at which the second person falls, s.
pub const FALL_AT_S: f64 = 2.0;

/// One person walks along the aisle of the test ward to its east end; another stands, falls
/// at [`FALL_AT_S`] and lies still. Recorded to MCAP files in `dir` as the service would,
/// then read back by `host replay`: the steps are what a host fed that recording produces.
/// Returns the site, the site file text and the replayed steps.
pub fn recorded_fall_scene(dir: &Path, seconds: f64) -> (Site, String, Vec<Step>) {
    let text = site_text("rising", "");
    let site = Site::parse(&text, Path::new("events-test.toml")).unwrap();
    let people = [
        Script::new(standing([0.5, 2.0], 0.0))
            .walk_to([5.3, 2.0], 1.0)
            .hold(seconds),
        Script::new(standing([3.5, 2.9], 0.0))
            .hold(FALL_AT_S)
            .move_to(lying([4.0, 2.9], 0.0, 0.0), 0.7, Ease::Fall)
            .hold(seconds),
    ];
    let cfg = RecordConfig::new(dir, "live-test");
    let mut rec = Recorder::create(cfg, &site.name, &text, 1).unwrap();
    let mut live = Pipeline::new(&site, Default::default());
    for input in inputs(&site, &people, seconds, 5) {
        let input = Arc::new(input);
        rec.write(&Item::Input(input.clone()));
        let step = live.step(&input);
        if step.has_update() {
            rec.write(&Item::Update(Arc::new(step.update.clone())));
        }
        for e in &step.events {
            rec.write(&Item::Event(Arc::new(e.clone())));
        }
    }
    let files = rec.finish().files;
    let mut steps = Vec::new();
    let report = host::replay::replay(&files, None, |_, s| steps.push(s.clone())).unwrap();
    assert!(report.same(), "{:?}", report.first_difference);
    (site, text, steps)
}

/// The script time of a step, s.
pub fn step_time_s(s: &Step) -> f64 {
    (s.update.time_us - T0_US) as f64 / 1e6
}

/// Sends the steps' updates and events on the service's channels, as the pipeline task does,
/// letting the consumers run between them.
pub async fn play(outputs: &Outputs, steps: &[Step]) {
    for (i, s) in steps.iter().enumerate() {
        if s.has_update() {
            let _ = outputs.updates.send(Arc::new(s.update.clone()));
        }
        for e in &s.events {
            let _ = outputs.events.send(Arc::new(e.clone()));
        }
        if i % 64 == 0 {
            tokio::task::yield_now().await;
        }
    }
}

/// An ingest report in which units 1 and 2 of the test ward are healthy and unit 3 (a key
/// without a place in the site file) was never heard from, at host time `now_us`.
pub fn health(now_us: u64) -> IngestReport {
    let unit = |id: u16, seen: bool| UnitHealth {
        unit: protocol::UnitId(id),
        addr: None,
        epoch: seen.then_some(1000 + u32::from(id)),
        last_seen_us: seen.then_some(now_us.saturating_sub(20_000)),
        received: if seen { 270 } else { 0 },
        frame_rate_hz: if seen { 29.9 } else { 0.0 },
        loss_network: if seen { 0.02 } else { 0.0 },
        loss_unit: 0.0,
        reported_fps: seen.then_some(30.0),
        sensor: if seen {
            SensorState::STREAMING
        } else {
            SensorState::UNKNOWN
        },
        temperature_c: seen.then_some(42.0),
        latency_us: seen.then_some(17_500.0),
        unit_latency_us: seen.then_some(15_000.0),
        clock_offset_us: seen.then_some(-1250.0),
        clock_drift_ppm: seen.then_some(3.0),
        clock_uncertainty_us: seen.then_some(400.0),
        hello: None,
        dropped_time: 0,
    };
    IngestReport {
        time_us: now_us,
        accepted: 540,
        units: vec![unit(1, true), unit(2, true), unit(3, false)],
        ..IngestReport::default()
    }
}

/// The path of program `name` (on PATH, or in /usr/sbin where Debian puts daemons), or
/// `None` after printing why the test is skipped. Under CI (`CI` set) a missing program
/// fails the test instead: CI installs it (`.ci/apt-packages`).
pub fn program(name: &str, package: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    let found = std::env::split_paths(&path)
        .chain([PathBuf::from("/usr/sbin"), PathBuf::from("/usr/bin")])
        .map(|d| d.join(name))
        .find(|p| p.is_file());
    if found.is_none() {
        if std::env::var_os("CI").is_some() {
            panic!("{name} is not installed, and CI must run this test: apt-get install {package}");
        }
        eprintln!(
            "SKIPPED: {name} is not installed (apt-get install {package}); CI runs this test"
        );
    }
    found
}

/// A TCP port on loopback that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}
