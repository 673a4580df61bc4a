//! Shared by the host's integration tests: a test ward and scripted people seen by simulated
//! units, as pipeline inputs.

#![allow(dead_code)] // each test crate uses its own part

pub mod live;

use std::path::Path;
use std::sync::Arc;

use host::events::Event;
use host::ingest::ViewFrame;
use host::pipeline::{Input, Pipeline};
use host::service::HostClock;
use host::site::Site;
use protocol::JOINT_COUNT;
use tools::sim::live::run_unit;
use tools::sim::script::Script;
use tools::sim::{SimUnit, SimUnitConfig};

/// One simulated unit on a real socket: hello, 30 Hz skeletons of `people` standing still,
/// and answers to the host's requests on its own (offset) clock, until `stop` is notified.
pub async fn unit_task(
    mut unit: SimUnit,
    host: std::net::SocketAddr,
    clock: HostClock,
    people: Vec<[[f64; 3]; JOINT_COUNT]>,
    stop: Arc<tokio::sync::Notify>,
) {
    // Registered now, so a `notify_waiters` while the unit is busy sending is not missed.
    let stopped = stop.notified_owned();
    let mut stopped = Box::pin(stopped);
    stopped.as_mut().enable();
    let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    run_unit(
        &mut unit,
        &sock,
        host,
        clock,
        move |_| people.clone(),
        stopped,
    )
    .await;
}

/// Simulated unit `id` where `site` places it, sealing under the key `key_hex` in `epoch`,
/// losing no frame and no person, seeing 3 m around; `seed` drives its noise.
pub fn placed_unit(id: u16, key_hex: &str, epoch: u32, site: &Site, seed: u64) -> SimUnit {
    let mut c = SimUnitConfig::new(id, [0.0, 0.0, 0.0]);
    c.pose = site.unit(protocol::UnitId(id)).unwrap().camera_to_world;
    c.key = protocol::UnitKey::from_hex(key_hex).unwrap();
    c.epoch = epoch;
    c.drop_frame = 0.0;
    c.miss_person = 0.0;
    c.view_radius_m = 3.0;
    SimUnit::new(c, seed)
}

/// Host time of script time 0, us.
pub const T0_US: i64 = 1_000_000;

/// The site file of a 6 m x 4 m ward bay seen by two ceiling units, with a bed (its
/// `bed_exit` level and `extra_rules` spliced into its rules), an aisle and a door.
pub fn site_text(bed_level: &str, extra_rules: &str) -> String {
    format!(
        r#"
name = "events-test"
[room]
outline = [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]]
ceiling_m = 2.8

[[unit]]
id = 1
position_m = [1.5, 2.0, 2.8]
rpy_deg = [180.0, 0.0, 0.0]

[[unit]]
id = 2
position_m = [4.5, 2.0, 2.8]
rpy_deg = [180.0, 0.0, 0.0]

[[zone]]
name = "bed-1"
kind = "bed"
polygon = [[0.2, 0.2], [2.2, 0.2], [2.2, 1.2], [0.2, 1.2]]
[zone.rules]
bed_exit = "{bed_level}"
{extra_rules}

[[zone]]
name = "aisle"
kind = "aisle"
polygon = [[1.0, 1.5], [4.0, 1.5], [4.0, 2.5], [1.0, 2.5]]
[zone.rules]
dwell_alert_s = 2.0
max_occupancy = 1

[[zone]]
name = "door"
kind = "door"
polygon = [[4.5, 3.0], [5.5, 3.0], [5.5, 4.0], [4.5, 4.0]]
[zone.rules]
count_line = [[4.5, 3.5], [5.5, 3.5]]
"#
    )
}

/// [`site_text`], parsed.
pub fn site(bed_level: &str, extra_rules: &str) -> Site {
    Site::parse(
        &site_text(bed_level, extra_rules),
        Path::new("events-test.toml"),
    )
    .unwrap()
}

/// The pipeline inputs of `people` acting for `seconds` of script time under the site's
/// units (30 Hz, typical noise, occlusions and dropouts), in arrival order.
pub fn inputs(site: &Site, people: &[Script], seconds: f64, seed: u64) -> Vec<Input> {
    let mut units: Vec<SimUnit> = site
        .units
        .iter()
        .map(|u| {
            let mut c = SimUnitConfig::new(u.id.0, [0.0, 0.0, 0.0]);
            c.pose = u.camera_to_world;
            c.view_radius_m = 2.6;
            SimUnit::new(c, seed)
        })
        .collect();
    // Every capture of every unit, with its arrival time: 15 ms on the unit, 2-4 ms network.
    let mut frames: Vec<ViewFrame> = Vec::new();
    let end_us = T0_US + (seconds * 1e6) as i64;
    for (i, u) in units.iter_mut().enumerate() {
        let mut seq = 0u32;
        let mut t = T0_US + 7_000 * i as i64;
        while t < end_us {
            let truth: Vec<_> = people
                .iter()
                .map(|s| s.joints_at((t - T0_US) as f64 / 1e6))
                .collect();
            if let Some(sk) = u.capture(t as u64, &truth) {
                frames.push(ViewFrame {
                    unit: u.cfg.id,
                    epoch: u.cfg.epoch,
                    seq,
                    capture_us: t,
                    arrival_us: t + 17_000 + 1_000 * i as i64,
                    skeletons: sk,
                    intrinsics: Some(u.cfg.hello().intrinsics),
                });
            }
            seq += 1;
            t += 33_333;
        }
    }
    frames.sort_by_key(|f| (f.arrival_us, f.unit));
    // Lifecycle ticks every 20 ms of host time, between the frames that arrived by then.
    let mut inputs = Vec::with_capacity(frames.len() * 2);
    let mut next_tick = T0_US;
    for f in frames {
        while next_tick <= f.arrival_us {
            inputs.push(Input::Tick(next_tick));
            next_tick += 20_000;
        }
        inputs.push(Input::Frame(f));
    }
    inputs
}

/// A patient lying in bed-1, then sitting up at its edge, standing and walking off.
pub fn bed_exit_script() -> Script {
    use std::f64::consts::FRAC_PI_2;
    use tools::sim::script::{lying, sitting, standing, Ease};
    Script::new(lying([1.2, 0.7], 0.0, 0.55))
        .hold(4.0)
        .move_to(sitting([1.2, 1.05], FRAC_PI_2, 0.55), 1.5, Ease::Smooth)
        .hold(2.0)
        .move_to(standing([1.2, 1.45], FRAC_PI_2), 1.0, Ease::Smooth)
        .hold(1.0)
        .walk_to([3.0, 2.5], 1.0)
        .hold(1.0)
}

/// Runs [`inputs`] through a fresh pipeline; returns every event.
pub fn run(site: &Site, people: &[Script], seconds: f64, seed: u64) -> Vec<Event> {
    let mut p = Pipeline::new(site, Default::default());
    inputs(site, people, seconds, seed)
        .iter()
        .flat_map(|i| p.step(i).events)
        .collect()
}

/// A `host run` process for the tests that drive the binary: its state directory initialised,
/// its log (stdout and stderr) in `host.log` of `dir`, listening on a free loopback port.
pub struct HostProcess {
    /// The process.
    pub child: std::process::Child,
    /// Where it listens.
    pub addr: std::net::SocketAddr,
    log: std::path::PathBuf,
}

impl HostProcess {
    /// Starts `host run --site SITE --keys KEYS --state-dir DIR/state --listen ...` plus
    /// `extra` arguments.
    pub fn start(dir: &Path, site: &Path, keys: &Path, extra: &[&std::ffi::OsStr]) -> Self {
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let addr = format!("127.0.0.1:{port}").parse().unwrap();
        Self::start_on(dir, site, keys, addr, extra)
    }

    /// [`HostProcess::start`] on `addr`.
    pub fn start_on(
        dir: &Path,
        site: &Path,
        keys: &Path,
        addr: std::net::SocketAddr,
        extra: &[&std::ffi::OsStr],
    ) -> Self {
        let host = tests::programs::host();
        let state = dir.join("state");
        if !state.join("host-state.toml").exists() {
            let st = std::process::Command::new(host)
                .args(["init-state", "--state-dir"])
                .arg(&state)
                .output()
                .unwrap();
            assert!(st.status.success(), "{st:?}");
        }
        let log = dir.join("host.log");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .unwrap();
        let child = std::process::Command::new(host)
            .args(["run", "--site"])
            .arg(site)
            .arg("--keys")
            .arg(keys)
            .arg("--state-dir")
            .arg(&state)
            .args(["--listen", &addr.to_string()])
            .args(extra)
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .stdin(std::process::Stdio::null())
            .spawn()
            .unwrap();
        HostProcess { child, addr, log }
    }

    /// Sends `signal` (`-HUP`, `-TERM`).
    pub fn signal(&self, signal: &str) {
        let ok = std::process::Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {signal}");
    }

    /// Stops it with SIGTERM (as systemd does) and returns its log; panics unless it exited
    /// cleanly.
    pub async fn stop(mut self) -> String {
        self.signal("-TERM");
        let status = tokio::task::spawn_blocking(move || self.child.wait())
            .await
            .unwrap()
            .unwrap();
        let log = std::fs::read_to_string(&self.log).unwrap_or_default();
        assert!(status.success(), "{status:?}\n{log}");
        log
    }
}

/// The recording files of `dir`, in name order.
pub fn recording(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}
