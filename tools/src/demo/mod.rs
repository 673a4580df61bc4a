//! `tools demo`: the simulated ward from one command.
//!
//! Three ceiling units watch the scripted ward (`world::ward`): each is the real edge pipeline
//! (loopback Xtion at the USB level, PS1080 driver, background and people finding, the shipped
//! quantised model, sealed UDP) in a thread of this process; the host is its own process (the
//! `host` binary, as on a real site) with its dashboard. The demo listens to the host's JSON
//! stream and prints, every few seconds, the live accuracy of the fused tracks against the
//! ward's ground truth, the units' sensor counters and the events the host raised.
//!
//! `DEMO_DEBUG=1` also prints, for every tracks message, where everyone in the room is (`!`:
//! torso out of every unit's image) and each confirmed track's torso, units and hits (stderr):
//! the way to see where a false track or a miss comes from.

pub mod unit;

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use edge::pipeline::PipelineReport;
use protocol::{UnitId, JOINT_COUNT};
use serde_json::Value;

use crate::sim::score::{score, truth_in_host, Score};
use crate::sim::ward_site as site;
use crate::world::body::joint::TORSO;
use crate::world::ward::Ward;
use unit::{SceneClock, Unit, UnitSetup};

/// The model the demo loads unless told otherwise (relative to the workspace root).
pub const DEFAULT_MODEL: &str = "models/edge-top-q8_0.gguf";

/// Options of `tools demo`.
#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Ceiling units (1-3, on the ward's cameras in order).
    #[arg(long, default_value_t = 3)]
    pub units: usize,
    /// People (1-3: the patient, the visitor, the nurse who falls).
    #[arg(long, default_value_t = 3)]
    pub people: usize,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Scene seconds per real second (the sensors still stream at 30 fps).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f32,
    /// Seed of the sensor noise and the units' keys.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The pose model (`.gguf`, or the base path of `.safetensors` + `.json`).
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Model threads per unit.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Refinement iterations per frame (the shipped weights are most accurate after 2-3 of
    /// their 10; docs/eval/edge-top/results.md), as in deploy/unit.toml.example.
    #[arg(long, default_value_t = 3)]
    pub iterations: usize,
    /// Have the host record every frame, track and event to MCAP files here.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Where the host serves its dashboard.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub dashboard: SocketAddr,
    /// The host binary (default: `host` beside this program, built with cargo if missing).
    #[arg(long)]
    pub host_bin: Option<PathBuf>,
    /// Seconds between reports.
    #[arg(long, default_value_t = 5.0)]
    pub report_every: f64,
    /// Directory for the site file, keys and the host's log (default: a temporary one).
    #[arg(long)]
    pub workdir: Option<PathBuf>,
}

/// What a demo run measured (people out of every unit's view are not scored).
#[derive(Debug, Default)]
pub struct DemoReport {
    /// Accuracy over the whole run (people in the room only).
    pub score: Score,
    /// Events the host raised, as received (JSON).
    pub events: Vec<Value>,
    /// Tracks messages received.
    pub tracks_messages: u64,
    /// Track ids that were ever confirmed.
    pub track_ids: Vec<u64>,
    /// Each unit's pipeline report (or its error).
    pub units: Vec<(UnitId, Option<Result<PipelineReport, String>>)>,
}

/// Resolves a path relative to the workspace root when it is not found as given.
fn workspace_path(p: &Path) -> PathBuf {
    if p.exists() || p.is_absolute() {
        return p.to_path_buf();
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let q = root.join(p);
    if q.exists() {
        q
    } else {
        p.to_path_buf()
    }
}

/// The host binary: given, or beside this executable, or built by cargo into that place.
fn host_binary(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let exe = std::env::current_exe().context("locating this program")?;
    let dir = exe.parent().context("this program has no directory")?;
    let dir = if dir.ends_with("deps") {
        dir.parent().unwrap_or(dir)
    } else {
        dir
    };
    let candidate = dir.join(format!("host{}", std::env::consts::EXE_SUFFIX));
    if candidate.exists() {
        return Ok(candidate);
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let release = dir.ends_with("release");
    eprintln!(
        "building the host binary ({cargo} build{} -p host) ...",
        if release { " --release" } else { "" }
    );
    let mut cmd = Command::new(&cargo);
    cmd.args(["build", "-p", "host"])
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join(".."));
    if release {
        cmd.arg("--release");
    }
    let status = cmd.status().with_context(|| format!("running {cargo}"))?;
    if !status.success() || !candidate.exists() {
        bail!(
            "no host binary at {}: build it with `cargo build --release -p host` or pass --host-bin",
            candidate.display()
        );
    }
    Ok(candidate)
}

fn free_udp_port() -> Result<u16> {
    let s = UdpSocket::bind("127.0.0.1:0").context("finding a free UDP port")?;
    Ok(s.local_addr()?.port())
}

fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Stops the host process the way a service manager does (SIGTERM: it closes its recording
/// cleanly), then makes sure it is gone.
fn stop_host(child: &mut Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
}

fn joints_of(track: &Value) -> Option<[[f64; 3]; JOINT_COUNT]> {
    let arr = track.get("joints")?.as_array()?;
    let mut out = [[0.0; 3]; JOINT_COUNT];
    for (o, j) in out.iter_mut().zip(arr) {
        let j = j.as_array()?;
        for (oa, v) in o.iter_mut().zip(j) {
            *oa = v.as_f64()?;
        }
    }
    (arr.len() == JOINT_COUNT).then_some(out)
}

fn describe_event(e: &Value) -> String {
    let kind = e.get("kind").and_then(Value::as_str).unwrap_or("?");
    let track = e.get("track").and_then(Value::as_u64).unwrap_or(0);
    let zone = e
        .get("zone")
        .and_then(Value::as_str)
        .map(|z| format!(" in {z}"))
        .unwrap_or_default();
    format!("{kind} (track {track}{zone})")
}

/// Runs the demo until `stop` is set or the duration has passed.
///
/// # Errors
/// A missing model or host binary, or a unit that cannot start; named in the message.
pub fn run(args: &DemoArgs, stop: Arc<AtomicBool>) -> Result<DemoReport> {
    if !(1..=3).contains(&args.units) || !(1..=3).contains(&args.people) {
        bail!("--units and --people must be 1 to 3 (the ward has three cameras and three people)");
    }
    if !(args.speed > 0.0 && args.speed <= 10.0) {
        bail!("--speed must be in (0, 10], got {}", args.speed);
    }
    let model = workspace_path(&args.model);
    std::env::set_var("CANDLE_NUM_THREADS", args.threads.max(1).to_string());
    let estimator: Arc<dyn edge::pose_model::PoseModel> =
        edge::pose_model::load(&model, Some(args.iterations))
            .map_err(|e| {
                anyhow::anyhow!(
            "loading the pose model {} (train one with `tools train`, or pass --model): {e}",
            model.display()
        )
            })?
            .into();
    let mut ward = Ward::standard().context("building the ward")?;
    ward.actors.truncate(args.people);
    let ward = Arc::new(ward);

    let temp;
    let dir = match &args.workdir {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            d.clone()
        }
        None => {
            temp = tempfile::tempdir().context("creating a work directory")?;
            temp.path().to_path_buf()
        }
    };
    let files = site::write(&dir, &ward, args.units)?;

    let json = UdpSocket::bind("127.0.0.1:0").context("binding the JSON listener")?;
    json.set_read_timeout(Some(Duration::from_millis(100)))?;
    let host_addr = SocketAddr::from(([127, 0, 0, 1], free_udp_port()?));
    let host_bin = host_binary(args.host_bin.as_deref())?;
    let log_path = dir.join("host.log");
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("creating {}", log_path.display()))?;
    let mut cmd = Command::new(&host_bin);
    cmd.arg("run")
        .arg("--site")
        .arg(dir.join("site.toml"))
        .arg("--keys")
        .arg(dir.join("keys"))
        .arg("--state-dir")
        .arg(&files.host_state)
        .arg("--listen")
        .arg(host_addr.to_string())
        .arg("--json-udp")
        .arg(json.local_addr()?.to_string())
        .arg("--dashboard")
        .arg(args.dashboard.to_string())
        .arg("--no-mqtt")
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log);
    if let Some(r) = &args.record {
        cmd.arg("--record").arg(r);
    }
    let mut host = cmd
        .spawn()
        .with_context(|| format!("starting {}", host_bin.display()))?;

    let clock = SceneClock {
        started: Instant::now(),
        speed: args.speed,
    };
    let start_unix_ms = unix_ms();
    let unit_stop = Arc::new(AtomicBool::new(false));
    let mut units = Vec::new();
    for i in 0..args.units {
        let id = UnitId(u16::try_from(i + 1).unwrap_or(u16::MAX));
        let setup = UnitSetup {
            camera: i,
            id,
            key: files.keys[i].1.clone(),
            epoch_file: files.epoch_files[i].clone(),
            host: host_addr,
            seed: args.seed.wrapping_mul(31).wrapping_add(i as u64),
        };
        match Unit::start(
            setup,
            ward.clone(),
            clock,
            estimator.clone(),
            unit_stop.clone(),
        ) {
            Ok(u) => units.push(u),
            Err(e) => {
                unit_stop.store(true, Ordering::Relaxed);
                stop_host(&mut host);
                return Err(e);
            }
        }
    }
    println!(
        "ceiling-pose demo: {} units, {} people in the simulated ward, model {}",
        args.units,
        args.people,
        model.display()
    );
    println!(
        "dashboard: http://{}/   host log: {}{}",
        args.dashboard,
        log_path.display(),
        args.record
            .as_ref()
            .map(|r| format!("   recording: {}", r.display()))
            .unwrap_or_default()
    );
    println!("Ctrl-C stops.");

    // The units' image geometry (the simulated device at QVGA), for who is in view.
    let view_k = {
        let cfg = crate::xtion_sim::SimConfig::default();
        let c = edge::ps1080::DepthConstants::from_device(&cfg.fixed, cfg.const_shift);
        crate::xtion_sim::device_intrinsics(&c, 320, 240)
    };
    let mut report = DemoReport::default();
    let mut window = Score::default();
    let mut window_events: Vec<String> = Vec::new();
    let mut ids = BTreeMap::new();
    let started = Instant::now();
    let debug = std::env::var_os("DEMO_DEBUG").is_some();
    let mut next_report = Duration::from_secs_f64(args.report_every.max(0.5));
    let mut buf = vec![0u8; 65536];
    let mut parts: BTreeMap<u64, Vec<Value>> = BTreeMap::new();
    while !stop.load(Ordering::Relaxed)
        && args
            .duration
            .is_none_or(|d| started.elapsed().as_secs_f64() < d)
    {
        if let Ok(Some(status)) = host.try_wait() {
            eprintln!("the host exited ({status}); see {}", log_path.display());
            break;
        }
        if let Ok(n) = json.recv(&mut buf) {
            if let Ok(msg) = serde_json::from_slice::<Value>(&buf[..n]) {
                match msg.get("type").and_then(Value::as_str) {
                    Some("tracks") => {
                        let seq = msg.get("seq").and_then(Value::as_u64).unwrap_or(0);
                        let part = msg.get("part").and_then(Value::as_u64).unwrap_or(0);
                        let of = msg.get("parts").and_then(Value::as_u64).unwrap_or(1);
                        let entry = parts.entry(seq).or_default();
                        if let Some(t) = msg.get("tracks").and_then(Value::as_array) {
                            entry.extend(t.iter().cloned());
                        }
                        if part + 1 >= of {
                            let tracks = parts.remove(&seq).unwrap_or_default();
                            parts.retain(|s, _| *s > seq);
                            report.tracks_messages += 1;
                            let at_ms = msg.get("unix_ms").and_then(Value::as_u64).unwrap_or(0);
                            let t =
                                at_ms.saturating_sub(start_unix_ms) as f32 / 1000.0 * args.speed;
                            let confirmed: Vec<[[f64; 3]; JOINT_COUNT]> = tracks
                                .iter()
                                .filter(|t| {
                                    t.get("state").and_then(Value::as_str) == Some("confirmed")
                                })
                                .inspect(|t| {
                                    if let Some(id) = t.get("id").and_then(Value::as_u64) {
                                        ids.insert(id, ());
                                    }
                                })
                                .filter_map(joints_of)
                                .collect();
                            // Only people some unit can see can be tracked.
                            let (truth, unseen): (Vec<_>, Vec<_>) = ward
                                .truth_at(t)
                                .into_iter()
                                .partition(|g| ward.in_view(&g.joints[TORSO], args.units, view_k));
                            if debug && (!truth.is_empty() || !confirmed.is_empty()) {
                                let all = ward.truth_at(t);
                                let th = truth_in_host(&all);
                                let people: Vec<String> = th
                                    .iter()
                                    .zip(&all)
                                    .map(|(j, g)| {
                                        format!(
                                            "({:.2},{:.2},{:.2}){}",
                                            j[TORSO][0],
                                            j[TORSO][1],
                                            j[TORSO][2],
                                            if ward.in_view(&g.joints[TORSO], args.units, view_k) {
                                                ""
                                            } else {
                                                "!"
                                            }
                                        )
                                    })
                                    .collect();
                                let tr: Vec<String> = tracks
                                    .iter()
                                    .filter(|t| {
                                        t.get("state").and_then(Value::as_str) == Some("confirmed")
                                    })
                                    .filter_map(|t| {
                                        let j = joints_of(t)?;
                                        Some(format!(
                                            "#{} ({:.2},{:.2},{:.2}) u{} h{}",
                                            t.get("id")?,
                                            j[TORSO][0],
                                            j[TORSO][1],
                                            j[TORSO][2],
                                            t.get("units")?,
                                            t.get("hits")?
                                        ))
                                    })
                                    .collect();
                                eprintln!(
                                    "DBG t={t:.2} people {} tracks {}",
                                    people.join(" "),
                                    tr.join(" ")
                                );
                            }
                            if !truth.is_empty() || !confirmed.is_empty() {
                                let s = score(
                                    &truth_in_host(&truth),
                                    &truth_in_host(&unseen),
                                    &confirmed,
                                );
                                window.add(&s);
                                report.score.add(&s);
                            }
                        }
                    }
                    Some("event") => {
                        window_events.push(describe_event(&msg));
                        report.events.push(msg);
                    }
                    _ => {}
                }
            }
        }
        if started.elapsed() >= next_report {
            next_report += Duration::from_secs_f64(args.report_every.max(0.5));
            let t = clock.now();
            let people = ward.truth_at(t).len();
            let seen = ward
                .truth_at(t)
                .iter()
                .filter(|g| ward.in_view(&g.joints[TORSO], args.units, view_k))
                .count();
            let acc = match (window.mean_error_m(), window.within_10cm_share()) {
                (Some(e), Some(w)) => format!(
                    "mean joint error {:.1} cm, {:.0} % of joints within 10 cm",
                    e * 100.0,
                    w * 100.0
                ),
                _ => "no person tracked yet".into(),
            };
            let sensors: Vec<String> = units
                .iter()
                .map(|u| {
                    let s = u.sim.stats();
                    if s.overrun_frames > 0 {
                        // The simulator renders the ward on the same CPUs as the units' models:
                        // frames it could not make in time are lost as a real device's would be.
                        format!(
                            "unit {}: {} frames ({} not rendered in time)",
                            u.id.0, s.frames, s.overrun_frames
                        )
                    } else {
                        format!("unit {}: {} frames", u.id.0, s.frames)
                    }
                })
                .collect();
            println!(
                "[{:>6.1} s] {people} in the room ({seen} in view), tracked pairs {} / missed {} / false {}; {acc}",
                t, window.pairs, window.missed, window.false_tracks
            );
            println!("          sensors: {}", sensors.join(", "));
            if !window_events.is_empty() {
                println!("          events: {}", window_events.join("; "));
            }
            window = Score::default();
            window_events.clear();
        }
    }
    unit_stop.store(true, Ordering::Relaxed);
    report.units = units.into_iter().map(|u| (u.id, u.join())).collect();
    stop_host(&mut host);
    report.track_ids = ids.into_keys().collect();
    Ok(report)
}

/// Prints the end-of-run summary.
pub fn print_summary(r: &DemoReport) {
    println!("--- demo summary ---");
    match (r.score.mean_error_m(), r.score.within_10cm_share()) {
        (Some(e), Some(w)) => println!(
            "fused accuracy: mean joint error {:.1} cm, {:.1} % of joints within 10 cm ({} person-track pairs, {} misses, {} false tracks)",
            e * 100.0,
            w * 100.0,
            r.score.pairs,
            r.score.missed,
            r.score.false_tracks
        ),
        _ => println!("fused accuracy: nothing tracked"),
    }
    println!(
        "tracks messages {}, confirmed track ids {:?}",
        r.tracks_messages, r.track_ids
    );
    for e in &r.events {
        println!("event: {}", describe_event(e));
    }
    for (id, rep) in &r.units {
        match rep {
            Some(Ok(p)) => println!(
                "unit {}: captured {}, processed {}, dropped (queue) {}, people sent {}, reopens {}",
                id.0, p.captured, p.processed, p.dropped_by_queue, p.people_sent, p.reopens
            ),
            Some(Err(e)) => println!("unit {}: stopped with an error: {e}", id.0),
            None => println!("unit {}: no report", id.0),
        }
    }
}
