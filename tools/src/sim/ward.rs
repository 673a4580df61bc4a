//! The simulated ward in simulated time: the whole system, deterministic, whatever the speed
//! of the machine.
//!
//! ```text
//! Ward (tools::world) -> XtionSim (USB level) -> edge PS1080 driver -> edge FrameProcessor
//!   (background, people, quantised model) -> sealed Uplink frames -> network (faults)
//!   -> host Ingest (keys, replay, clock) -> host Pipeline (fusion, events) -> MCAP recorder
//! ```
//!
//! Every piece is the product's own code; only time is simulated. Each unit's simulator is
//! stepped by hand ([`XtionSim::allow_frames`]): at a unit's capture tick the scene is posed
//! at that instant and exactly one frame goes through the simulated USB device and the real
//! driver. The network is an event queue with delay, jitter, loss, duplication and
//! corruption; the host answers clock requests and hello requests through it. Faults are
//! scripted at simulated times: a USB unplug and re-plug, a host restart, forged datagrams.
//!
//! The report scores the fused tracks (and, for comparison, every single view) against the
//! ward's ground truth, counts the events raised and reads the recordings back. With
//! `WARD_DEBUG` set in the environment, every single view's pairing with the truth is printed
//! (per-joint errors and height errors, in cm), which is where to look when accuracy drops.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BTreeSet, BinaryHeap};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use super::link::{transmit, NetFaults, NetStats};
use super::score::{mpjpe, score, truth_in_host, Score};
use super::ward_site::{demo_key, site_toml};
use crate::world::body::joint::TORSO;
use crate::world::camera::Intrinsics;
use crate::world::pose::Action;
use crate::world::render::render;
use crate::world::sensor::SensorParams;
use crate::world::ward::Ward;
use crate::xtion_sim::{device_intrinsics, device_sensor, SimConfig, XtionSim};
use anyhow::{Context, Result};
use edge::epoch::EpochFile;
use edge::model::estimator::Estimator;
use edge::people::FinderConfig;
use edge::ps1080::{DepthConstants, Xtion, XtionConfig};
use edge::session::{SessionConfig, UnitCounters, UnitSession};
use edge::skeletons::{FrameConfig, FrameProcessor, Processed};
use edge::source::{DepthSource, SourceError};
use host::events::{Event, EventKind};
use host::fusion::{FusionConfig, TrackSnapshot, TrackState};
use host::ingest::{DropCounts, DropReason, Ingest, IngestConfig, Outcome, Outgoing, UnitHealth};
use host::pipeline::{Input, Pipeline};
use host::record::{self, Item, RecordConfig, Recorder};
use host::site::Site;
use host::state::HostState;
use nalgebra::Point3;
use protocol::{
    Hello, ModelFamily, ModelVersion, Sealer, SemVer, SensorState, UnitId, UnitKey, Uplink,
    JOINT_COUNT,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Something scripted to happen at a simulated time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// Pull unit `i`'s USB cable.
    Unplug(usize),
    /// Plug it back in.
    Replug(usize),
    /// Stop the host and start a new one (new boot epoch, new recording file; the units carry
    /// on).
    RestartHost,
    /// An attacker sends garbage, a frame under a wrong key for unit 1, a frame from an
    /// unknown unit, and a replay of a real frame.
    Attack,
    /// Unit `i`'s link from now on.
    Link(usize, NetFaults),
}

/// The run.
#[derive(Debug, Clone)]
pub struct WardConfig {
    /// Units on the ward's first cameras (at most 3).
    pub units: usize,
    /// Which of the ward's people take part (0 patient, 1 visitor, 2 nurse).
    pub actors: Vec<usize>,
    /// Seconds of empty room first (the units learn their background).
    pub empty_s: f64,
    /// Timeline second at which the people appear after the empty room.
    pub timeline_from_s: f64,
    /// Simulated seconds with people.
    pub duration_s: f64,
    /// Frames each unit processes per second.
    pub unit_hz: f64,
    /// Each unit's clock minus the host's, us (units booted at different times).
    pub clock_offsets_us: Vec<i64>,
    /// Seed of noise and faults.
    pub seed: u64,
    /// The pose model.
    pub model: PathBuf,
    /// Refinement iterations per frame (`None`: as trained).
    pub iterations: Option<usize>,
    /// Where the host records.
    pub record_dir: PathBuf,
    /// Scripted faults, at simulated seconds.
    pub script: Vec<(f64, Fault)>,
    /// The links at the start.
    pub net: NetFaults,
    /// Frames a unit's processing adds to its capture-to-send latency, us.
    pub processing_us: u64,
    /// Tracks are scored from this many seconds after the people appear (a track needs a few
    /// frames to be confirmed).
    pub warmup_s: f64,
    /// `Some(n)`: the shop floor of `n` people under one unit ([`Ward::crowd`]) instead of
    /// the ward (`actors` then picks among its people).
    pub crowd: Option<usize>,
    /// A world of one's own (a scenario's room, units and people) instead of the ward or the
    /// shop floor; `actors` then picks among its people.
    pub world: Option<Arc<Ward>>,
    /// The bed zone's alarm level in the site file (`any-movement`, `rising`, `out-of-bed`).
    pub bed_exit: String,
}

impl WardConfig {
    /// The ward's scripted scene for the tests: three units, the patient and the nurse, from
    /// 8 s into the timeline (the patient lies in bed, sits up at t = 18 s, stands and walks
    /// out at 26-31 s; the nurse falls at about 19 s) for 26 s, at 10 frames per unit and
    /// second, with the units' clocks tens of seconds apart from the host's.
    pub fn scripted(model: PathBuf, record_dir: PathBuf) -> Self {
        WardConfig {
            units: 3,
            actors: vec![0, 2],
            empty_s: 3.5,
            timeline_from_s: 8.0,
            duration_s: 26.0,
            unit_hz: 10.0,
            clock_offsets_us: vec![41_000_000, 17_500_000, 63_200_000],
            seed: 7,
            model,
            // As the shipped unit configuration (deploy/unit.toml.example).
            iterations: Some(3),
            record_dir,
            script: Vec::new(),
            net: NetFaults::CLEAN,
            processing_us: 40_000,
            warmup_s: 2.0,
            crowd: None,
            world: None,
            bed_exit: "rising".into(),
        }
    }

    /// Simulated seconds from start to end.
    pub fn end_s(&self) -> f64 {
        self.empty_s + self.duration_s
    }

    /// Ward scene time (seconds since its start) at simulated second `s`.
    pub fn scene_time(&self, s: f64) -> f32 {
        if s < self.empty_s {
            // The ward's room is empty before its timeline starts.
            (s * f64::from(Ward::EMPTY_S) / self.empty_s.max(1e-3) * 0.999) as f32
        } else {
            Ward::EMPTY_S + (self.timeline_from_s + s - self.empty_s) as f32
        }
    }
}

/// One unit's counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct UnitReport {
    /// Capture ticks.
    pub ticks: u64,
    /// Frames the driver delivered.
    pub frames: u64,
    /// Skeleton messages sent.
    pub skeletons_sent: u64,
    /// People sent.
    pub people_sent: u64,
    /// `Skeletons` datagrams sent (more than one per frame with more than 4 people).
    pub skeleton_datagrams: u64,
    /// Ticks with the sensor disconnected (including the one that found it gone).
    pub disconnected_ticks: u64,
    /// Successful re-opens.
    pub reopens: u64,
    /// Ticks the driver timed out.
    pub timeouts: u64,
}

/// What a run measured.
#[derive(Debug, Clone, Default)]
pub struct WardReport {
    /// Fused confirmed tracks against the truth, after warm-up.
    pub fused: Score,
    /// The same, per host instance (a restarted host starts a new entry).
    pub fused_by_host: Vec<Score>,
    /// Every single view's skeletons against the truth, after warm-up.
    pub single_view: Score,
    /// Events raised, in order (from every host instance).
    pub events: Vec<Event>,
    /// Track ids each actor was paired with (confirmed, after warm-up).
    pub ids_of_actor: BTreeMap<usize, BTreeSet<u64>>,
    /// Actors each track id was paired with.
    pub actors_of_id: BTreeMap<u64, BTreeSet<usize>>,
    /// Frames the host accepted for fusion (all host instances).
    pub accepted_frames: u64,
    /// Frames found in the recordings.
    pub recorded_frames: u64,
    /// Recording files.
    pub record_files: Vec<PathBuf>,
    /// Drops by reason, summed over host instances.
    pub drops: BTreeMap<String, u64>,
    /// Per unit.
    pub units: Vec<UnitReport>,
    /// Unit health at the end (last host instance).
    pub health: Vec<UnitHealth>,
    /// Largest error of a mapped capture time (host instance, after its first second), us.
    pub max_capture_error_us: i64,
    /// The same per unit.
    pub max_capture_error_us_by_unit: Vec<i64>,
    /// Frames whose capture time could be checked.
    pub capture_checked: u64,
    /// Host instances run.
    pub hosts: u32,
    /// The network's doings.
    pub net: NetStats,
    /// Confirmed tracks per update, after warm-up, when two people are in view: the most
    /// seen at once.
    pub max_confirmed_tracks: usize,
}

impl WardReport {
    /// Events of one kind.
    pub fn count(&self, f: impl Fn(&EventKind) -> bool) -> usize {
        self.events.iter().filter(|e| f(&e.kind)).count()
    }

    /// Dropped datagrams of `reason`.
    pub fn drops_of(&self, reason: DropReason) -> u64 {
        self.drops.get(reason.name()).copied().unwrap_or(0)
    }
}

fn addr_of(unit: usize) -> SocketAddr {
    SocketAddr::V4(SocketAddrV4::new(
        Ipv4Addr::new(10, 0, 0, unit as u8 + 1),
        7000,
    ))
}

/// One ceiling unit: the simulated device, the real driver and frame processing.
struct Unit {
    id: UnitId,
    sim: XtionSim,
    xtion: Xtion<crate::xtion_sim::SimConnector>,
    connected: bool,
    scene_time: Arc<Mutex<f32>>,
    processor: FrameProcessor,
    /// The shipped session logic: sealing, hello, status, clock answers, epochs.
    session: UnitSession,
    epoch: EpochFile,
    offset_us: i64,
    net: NetFaults,
    next_reopen_s: f64,
    report: UnitReport,
    digest: u32,
}

impl Unit {
    fn clock(&self, host_us: u64) -> u64 {
        (host_us as i64 + self.offset_us).max(0) as u64
    }

    fn counters(&self) -> UnitCounters {
        UnitCounters {
            frames_captured: self.report.frames,
            frames_dropped: self.report.timeouts,
            frames_done: self.report.frames,
            sensor: if self.connected {
                SensorState::STREAMING
            } else {
                SensorState::DISCONNECTED
            },
            temperature_decidegc: None,
        }
    }

    /// Starts the next epoch if the host asked for one (persisted first, as on a unit).
    fn renew_epoch(&mut self, unit_us: u64, out: &mut Vec<Vec<u8>>) -> Result<()> {
        if self.session.wants_new_epoch() {
            let e = self.epoch.advance()?;
            self.session.start_epoch(e, unit_us, out)?;
        }
        Ok(())
    }
}

fn hello(digest: u32) -> Hello {
    Hello {
        firmware: SemVer {
            major: 0,
            minor: 1,
            patch: 0,
        },
        model: ModelVersion {
            family: ModelFamily::REF,
            weights_digest: digest,
        },
        intrinsics: protocol::Intrinsics::UNKNOWN,
        nominal_fps: 30,
    }
}

#[derive(Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Ev {
    Capture(usize),
    Status(usize),
    HostPoll,
    ToHost { from: SocketAddr, bytes: Vec<u8> },
    ToUnit { unit: usize, bytes: Vec<u8> },
    Script(usize),
}

struct Queue {
    heap: BinaryHeap<Reverse<(u64, u64, Ev)>>,
    order: u64,
    net: NetStats,
}

impl Queue {
    fn push(&mut self, t: u64, e: Ev) {
        self.order += 1;
        self.heap.push(Reverse((t, self.order, e)));
    }
}

/// One host instance: ingest, fusion and events, the recorder.
struct Host {
    ingest: Ingest,
    pipeline: Pipeline,
    recorder: Recorder,
    started_us: u64,
}

impl Host {
    fn start(
        keys: &BTreeMap<UnitId, UnitKey>,
        site: &Site,
        site_text: &str,
        dir: &std::path::Path,
        n: u32,
        now_us: u64,
    ) -> Result<Host> {
        let mut rc = RecordConfig::new(dir, &format!("host-run{n}"));
        // A simulated run is short: flush every chunk so the files are complete at once.
        rc.flush_every = Duration::ZERO;
        // The host's state directory outlives its runs, as on a real host: a restarted host
        // takes a new downlink epoch and closes the epochs the last run accepted.
        let state_dir = dir.join("state").join("host");
        std::fs::create_dir_all(&state_dir)
            .with_context(|| format!("creating {}", state_dir.display()))?;
        if n == 1 && !HostState::path_in(&state_dir).exists() {
            HostState::create(&state_dir)?;
        }
        let state = HostState::begin(&state_dir)?;
        let (epoch, closed) = (state.downlink_epoch(), state.closed_epochs().clone());
        Ok(Host {
            ingest: Ingest::resume(
                keys,
                epoch,
                &closed,
                Box::new(state),
                IngestConfig::default(),
            ),
            pipeline: Pipeline::new(site, FusionConfig::default()),
            recorder: Recorder::create(rc, &site.name, site_text, 0)
                .context("creating the recorder")?,
            started_us: now_us,
        })
    }
}

/// Where a datagram goes.
#[derive(Clone, Copy)]
enum Dest {
    /// To the host, from the unit at this address.
    Host { from: SocketAddr },
    /// To unit `i`.
    Unit(usize),
}

impl Dest {
    fn event(self, bytes: Vec<u8>) -> Ev {
        match self {
            Dest::Host { from } => Ev::ToHost { from, bytes },
            Dest::Unit(unit) => Ev::ToUnit { unit, bytes },
        }
    }
}

/// Sends `datagrams` over a link with `net`'s faults; what the host is sent is counted.
fn send(
    q: &mut Queue,
    rng: &mut ChaCha8Rng,
    net: &NetFaults,
    t: u64,
    dest: Dest,
    datagrams: impl IntoIterator<Item = Vec<u8>>,
) {
    for bytes in datagrams {
        let stats = matches!(dest, Dest::Host { .. }).then_some(&mut q.net);
        for (delay, b) in transmit(net, rng, bytes, stats) {
            q.push(t + delay, dest.event(b));
        }
    }
}

/// Runs the ward.
///
/// # Errors
/// The model or the site failing to load, a unit's simulated device failing to open, the
/// recorder failing: set-up problems, not the faults under test.
pub fn run(cfg: &WardConfig) -> Result<WardReport> {
    run_observed(cfg, &mut ())
}

/// One person's truth as an observer sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthPerson {
    /// Index of the actor in the run's world.
    pub actor: usize,
    /// What they are doing.
    pub action: Action,
    /// The 15 joints, host frame (metres, z up).
    pub joints: [[f64; 3]; JOINT_COUNT],
    /// Units whose image holds at least [`SEEN_JOINTS`] of the joints.
    pub seen_by: Vec<UnitId>,
    /// Whether the torso is in some unit's image.
    pub torso_seen: bool,
}

/// A unit sees a person whose image holds at least this many of their 15 joints.
pub const SEEN_JOINTS: usize = 8;

/// The truth and the host's tracks at one moment.
#[derive(Clone, Copy)]
pub struct Sample<'a> {
    /// Host time, us.
    pub host_us: i64,
    /// Everyone in the room.
    pub truth: &'a [TruthPerson],
    /// Every track of the host, whatever its state.
    pub tracks: &'a [TrackSnapshot],
    /// Everyone in the room at another host time, us (a track's state is as of its own
    /// time).
    pub truth_at: &'a dyn Fn(i64) -> Vec<TruthPerson>,
}

/// One unit's frame, as the host accepted it.
#[derive(Debug, Clone, Copy)]
pub struct ViewSample<'a> {
    /// The unit.
    pub unit: UnitId,
    /// Its true capture time on the host clock, us.
    pub capture_us: i64,
    /// Everyone in the room at that time.
    pub truth: &'a [TruthPerson],
    /// The people the unit reported, host frame.
    pub seen: &'a [[[f64; 3]; JOINT_COUNT]],
    /// The same people as the unit sent them (camera frame, visibility, confidence).
    pub reported: &'a [protocol::Person],
    /// The unit's camera frame to the host frame (as the site file places it).
    pub camera_to_host: nalgebra::Isometry3<f64>,
}

/// Watches a run as it happens, for scoring beyond what [`WardReport`] keeps. Only what
/// comes after the warm-up is shown, except events, which are all shown.
pub trait WardObserver {
    /// Host time between samples, us (`None`: no samples).
    fn sample_every_us(&self) -> Option<u64> {
        None
    }
    /// The truth and the tracks, every [`WardObserver::sample_every_us`].
    fn sample(&mut self, _s: &Sample<'_>) {}
    /// Every frame the host accepted.
    fn view(&mut self, _v: &ViewSample<'_>) {}
    /// Every event raised, at host time `host_us`.
    fn event(&mut self, _e: &Event, _host_us: i64) {}
}

/// No observer.
impl WardObserver for () {}

/// Everyone in `ward` at scene time `t`, in the host frame, with the units that see them.
fn truth_people(ward: &Ward, t: f32, units: usize, k: Intrinsics) -> Vec<TruthPerson> {
    let truth = ward.truth_at(t);
    let joints = truth_in_host(&truth);
    truth
        .iter()
        .zip(joints)
        .map(|(g, joints)| TruthPerson {
            actor: g.actor,
            action: g.action,
            joints,
            seen_by: (0..units)
                .filter(|&i| {
                    g.joints
                        .iter()
                        .filter(|j| ward.in_unit_view(j, i, k))
                        .count()
                        >= SEEN_JOINTS
                })
                .map(|i| UnitId(i as u16 + 1))
                .collect(),
            torso_seen: ward.in_view(&g.joints[TORSO], units, k),
        })
        .collect()
}

/// Runs the ward, showing `obs` what happens.
///
/// # Errors
/// As [`run`].
pub fn run_observed(cfg: &WardConfig, obs: &mut dyn WardObserver) -> Result<WardReport> {
    let mut estimator = Estimator::load(&cfg.model)
        .with_context(|| format!("loading the model {}", cfg.model.display()))?;
    if let Some(n) = cfg.iterations {
        estimator.set_iterations(n);
    }
    let mut ward = match (&cfg.world, cfg.crowd) {
        (Some(w), _) => Ward::clone(w),
        (None, Some(n)) => Ward::crowd(n).context("building the shop floor")?,
        (None, None) => Ward::standard().context("building the ward")?,
    };
    let keep: Vec<_> = ward
        .actors
        .iter()
        .enumerate()
        .filter(|(i, _)| cfg.actors.contains(i))
        .map(|(_, a)| a.clone())
        .collect();
    ward.actors = keep;
    let ward = Arc::new(ward);
    let units_n = cfg.units.min(ward.units.len());
    let site_text = site_toml(&ward, units_n, &cfg.bed_exit);
    let site = Site::parse(&site_text, std::path::Path::new("ward-site.toml"))
        .context("the ward's site file")?;
    let keys: BTreeMap<UnitId, UnitKey> = (0..units_n)
        .map(|i| {
            let id = UnitId(i as u16 + 1);
            (id, demo_key(cfg.seed, id))
        })
        .collect();

    let mut units = Vec::new();
    let mut first_hellos = Vec::new();
    for i in 0..units_n {
        let id = UnitId(i as u16 + 1);
        let sim_cfg = SimConfig::fast();
        let constants = DepthConstants::from_device(&sim_cfg.fixed, sim_cfg.const_shift);
        let scene_time = Arc::new(Mutex::new(0.0f32));
        let scene = {
            let (ward, scene_time) = (ward.clone(), scene_time.clone());
            let seed = cfg.seed ^ (i as u64) << 40;
            move |index: u64, w: usize, h: usize| -> Vec<f32> {
                let t = *scene_time.lock().unwrap_or_else(PoisonError::into_inner);
                let k = device_intrinsics(&constants, w, h);
                let Some(camera) = ward.camera(i, k) else {
                    return vec![0.0; w * h];
                };
                let sensor = device_sensor(&constants, SensorParams::default());
                let (scene, _) = ward.scene_at(t);
                render(&scene, &camera)
                    .and_then(|r| {
                        sensor.apply(
                            &camera.intrinsics,
                            &r.depth,
                            seed ^ index.wrapping_mul(0x9e37_79b9),
                        )
                    })
                    .unwrap_or_else(|_| vec![0.0; w * h])
            }
        };
        let sim = XtionSim::new(sim_cfg, scene);
        sim.allow_frames(0);
        let xtion = Xtion::open(sim.connector(), XtionConfig::fast())
            .with_context(|| format!("unit {}: opening the simulated Xtion", id.0))?;
        let key = keys[&id].clone();
        let offset_us = cfg.clock_offsets_us.get(i).copied().unwrap_or(0);
        // The unit's state directory: its boot epoch file, as on a real unit.
        let state = cfg.record_dir.join("state").join(format!("unit-{}", id.0));
        std::fs::create_dir_all(&state).with_context(|| format!("creating {}", state.display()))?;
        let epoch_path = EpochFile::path_in(&state);
        if !epoch_path.exists() {
            EpochFile::create(&epoch_path)?;
        }
        let epoch = EpochFile::begin(&epoch_path)?;
        let mut first = Vec::new();
        let session = UnitSession::start(
            SessionConfig {
                unit: id,
                key: key.clone(),
                hello: hello(estimator.weights_digest()),
                hello_every_us: 10_000_000,
                status_every_us: 1_000_000,
            },
            epoch.current(),
            offset_us.max(0) as u64,
            &mut first,
        );
        first_hellos.push(first);
        units.push(Unit {
            id,
            sim,
            xtion,
            connected: true,
            scene_time,
            processor: FrameProcessor::new(FrameConfig {
                finder: FinderConfig::ceiling(),
                background: None,
                learn_frames: 30,
                max_people: edge::pipeline::MAX_PEOPLE_PER_FRAME,
                adapt: Some(Default::default()),
            }),
            session,
            epoch,
            offset_us,
            net: cfg.net,
            next_reopen_s: 0.0,
            report: UnitReport::default(),
            digest: estimator.weights_digest(),
        });
    }

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7761_7264);
    let mut report = WardReport::default();
    let mut hosts_run = 1u32;
    let mut host = Host::start(&keys, &site, &site_text, &cfg.record_dir, hosts_run, 0)?;
    let mut drops: BTreeMap<String, u64> = BTreeMap::new();
    let mut files: Vec<PathBuf> = Vec::new();
    let poses: BTreeMap<UnitId, _> = site
        .units
        .iter()
        .map(|u| (u.id, u.camera_to_world))
        .collect();
    let intr = Intrinsics::itop();

    let mut q = Queue {
        heap: BinaryHeap::new(),
        order: 0,
        net: NetStats::default(),
    };
    let end_us = (cfg.end_s() * 1e6) as u64;
    let period = (1e6 / cfg.unit_hz.max(0.1)) as u64;
    for (i, (u, first)) in units.iter_mut().zip(first_hellos).enumerate() {
        send(
            &mut q,
            &mut rng,
            &u.net,
            0,
            Dest::Host { from: addr_of(i) },
            first,
        );
        // Units are not in phase with each other.
        let phase = period * i as u64 / units_n.max(1) as u64;
        q.push(1_000 + phase, Ev::Capture(i));
        q.push(1_000_000 + phase, Ev::Status(i));
    }
    q.push(0, Ev::HostPoll);
    for (k, (t, _)) in cfg.script.iter().enumerate() {
        q.push((t * 1e6) as u64, Ev::Script(k));
    }
    let debug = std::env::var_os("WARD_DEBUG").is_some();
    let warmup_us = ((cfg.empty_s + cfg.warmup_s) * 1e6) as i64;
    let mut out: Vec<Outgoing> = Vec::new();
    let mut attacker_copy: Option<Vec<u8>> = None;
    let mut next_sample_us = 0u64;

    while let Some(Reverse((t, _, ev))) = q.heap.pop() {
        if t > end_us {
            break;
        }
        match ev {
            Ev::Capture(i) => {
                let u = &mut units[i];
                u.report.ticks += 1;
                q.push(t + period, Ev::Capture(i));
                let s = t as f64 * 1e-6;
                if !u.connected {
                    u.report.disconnected_ticks += 1;
                    if s >= u.next_reopen_s {
                        u.next_reopen_s = s + 0.5;
                        if u.xtion.reopen().is_ok() {
                            u.connected = true;
                            u.report.reopens += 1;
                        }
                    }
                    continue;
                }
                *u.scene_time.lock().unwrap_or_else(PoisonError::into_inner) = cfg.scene_time(s);
                u.sim.allow_frames(1);
                let frame = match u.xtion.next_frame() {
                    Ok(f) => f,
                    Err(SourceError::Timeout { .. }) => {
                        u.report.timeouts += 1;
                        continue;
                    }
                    Err(_) => {
                        u.report.disconnected_ticks += 1;
                        u.connected = false;
                        u.next_reopen_s = s + 0.5;
                        continue;
                    }
                };
                u.report.frames += 1;
                let capture = u.clock(t);
                let Processed::People { capture_us, people } =
                    u.processor.process(&estimator, &frame, capture)
                else {
                    continue;
                };
                u.report.skeletons_sent += 1;
                u.report.people_sent += people.len() as u64;
                let mut datagrams = Vec::new();
                let intrinsics = u.processor.intrinsics();
                u.session
                    .set_intrinsics(intrinsics, capture, &mut datagrams);
                let latency_us = cfg.processing_us as u32;
                let before = datagrams.len();
                u.session
                    .skeletons(capture_us, latency_us, &people, &mut datagrams);
                u.report.skeleton_datagrams += (datagrams.len() - before) as u64;
                if attacker_copy.is_none() {
                    attacker_copy = datagrams.last().cloned();
                }
                let net = u.net;
                send(
                    &mut q,
                    &mut rng,
                    &net,
                    t + cfg.processing_us,
                    Dest::Host { from: addr_of(i) },
                    datagrams,
                );
            }
            Ev::Status(i) => {
                let u = &mut units[i];
                q.push(t + 1_000_000, Ev::Status(i));
                let mut datagrams = Vec::new();
                let counters = u.counters();
                u.session.tick(u.clock(t), &counters, &mut datagrams);
                let net = u.net;
                send(
                    &mut q,
                    &mut rng,
                    &net,
                    t,
                    Dest::Host { from: addr_of(i) },
                    datagrams,
                );
            }
            Ev::HostPoll => {
                q.push(t + 20_000, Ev::HostPoll);
                host.ingest.poll(t, &mut out);
                let input = Input::Tick(t as i64);
                let step = host.pipeline.step(&input);
                host.recorder.write(&Item::Input(Arc::new(input)));
                for e in step.events {
                    host.recorder.write(&Item::Event(Arc::new(e.clone())));
                    obs.event(&e, t as i64);
                    report.events.push(e);
                }
                if let Some(every) = obs.sample_every_us() {
                    if t as i64 > warmup_us && t >= next_sample_us {
                        next_sample_us = t + every.max(1);
                        let truth_at = |us: i64| {
                            truth_people(&ward, cfg.scene_time(us as f64 * 1e-6), units_n, intr)
                        };
                        let truth = truth_at(t as i64);
                        let tracks = host.pipeline.tracks();
                        obs.sample(&Sample {
                            host_us: t as i64,
                            truth: &truth,
                            tracks: &tracks,
                            truth_at: &truth_at,
                        });
                    }
                }
            }
            Ev::ToHost { from, bytes } => {
                let outcome = host.ingest.handle(&bytes, from, t, &mut out);
                let Outcome::View(v) = outcome else {
                    continue;
                };
                report.accepted_frames += 1;
                let Some(i) = units.iter().position(|u| u.id == v.unit) else {
                    continue;
                };
                // The clock model's job: capture times land on the host clock.
                let true_capture = v.skeletons.capture_us as i64 - units[i].offset_us;
                if t > host.started_us + 1_000_000 {
                    report.capture_checked += 1;
                    let e = (v.capture_us - true_capture).abs();
                    report.max_capture_error_us = report.max_capture_error_us.max(e);
                    let by = &mut report.max_capture_error_us_by_unit;
                    if by.len() < units_n {
                        by.resize(units_n, 0);
                    }
                    by[i] = by[i].max(e);
                }
                let truth_time = cfg.scene_time(true_capture as f64 * 1e-6);
                let truth = ward.truth_at(truth_time);
                let in_view: Vec<_> = truth
                    .iter()
                    .filter(|g| ward.in_view(&g.joints[TORSO], units_n, intr))
                    .cloned()
                    .collect();
                let people = truth_in_host(&in_view);
                let scored = true_capture > warmup_us;
                if scored {
                    let pose = poses[&v.unit];
                    let seen: Vec<[[f64; 3]; JOINT_COUNT]> = v
                        .skeletons
                        .people
                        .iter()
                        .map(|p| {
                            p.joints.to_metres().map(|c| {
                                let w = pose
                                    * Point3::new(
                                        f64::from(c[0]),
                                        f64::from(c[1]),
                                        f64::from(c[2]),
                                    );
                                [w.x, w.y, w.z]
                            })
                        })
                        .collect();
                    report.single_view.add(&score(&people, &[], &seen));
                    obs.view(&ViewSample {
                        unit: v.unit,
                        capture_us: true_capture,
                        truth: &truth_people(&ward, truth_time, units_n, intr),
                        seen: &seen,
                        reported: &v.skeletons.people,
                        camera_to_host: pose,
                    });
                    if debug {
                        for sk in &seen {
                            for (g, p) in in_view.iter().zip(&people) {
                                let d = |j: usize| {
                                    let (a, b) = (sk[j], p[j]);
                                    ((a[0] - b[0]).powi(2)
                                        + (a[1] - b[1]).powi(2)
                                        + (a[2] - b[2]).powi(2))
                                    .sqrt()
                                };
                                if d(8) < 0.6 {
                                    eprintln!(
                                        "view t={:.2} unit={} actor={} doing={:?} mpjpe={:.3} head={:.3} torso={:.3} feet={:.3} joints={:?} dz={:?}",
                                        truth_time, v.unit.0, g.actor, g.action, mpjpe(sk, p), d(0), d(8), d(13), (0..15).map(|j| (d(j) * 100.0).round() as i32).collect::<Vec<_>>(), (0..15).map(|j| ((sk[j][2] - p[j][2]) * 100.0).round() as i32).collect::<Vec<_>>()
                                    );
                                }
                            }
                        }
                    }
                }
                let input = Input::Frame(v);
                let step = host.pipeline.step(&input);
                host.recorder.write(&Item::Input(Arc::new(input)));
                for e in step.events {
                    host.recorder.write(&Item::Event(Arc::new(e.clone())));
                    obs.event(&e, t as i64);
                    report.events.push(e);
                }
                if !scored {
                    continue;
                }
                let confirmed: Vec<_> = host
                    .pipeline
                    .tracks()
                    .into_iter()
                    .filter(|t| t.state == TrackState::Confirmed)
                    .collect();
                report.max_confirmed_tracks = report.max_confirmed_tracks.max(confirmed.len());
                let joints: Vec<_> = confirmed.iter().map(|t| t.joints).collect();
                let sc = score(&people, &[], &joints);
                report.fused.add(&sc);
                let h = hosts_run as usize - 1;
                if report.fused_by_host.len() <= h {
                    report.fused_by_host.resize(h + 1, Score::default());
                }
                report.fused_by_host[h].add(&sc);
                // Who each confirmed track is: the nearest person within 0.5 m (torso).
                for tr in &confirmed {
                    let best = in_view
                        .iter()
                        .zip(&people)
                        .map(|(g, p)| (g.actor, mpjpe(p, &tr.joints)))
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    if let Some((actor, e)) = best {
                        if e < 0.5 {
                            report.ids_of_actor.entry(actor).or_default().insert(tr.id);
                            report.actors_of_id.entry(tr.id).or_default().insert(actor);
                        }
                    }
                }
            }
            Ev::ToUnit { unit, bytes } => {
                let u = &mut units[unit];
                let (received, transmit) = (u.clock(t), u.clock(t + 100));
                let mut datagrams = Vec::new();
                u.session
                    .downlink(&bytes, received, transmit, &mut datagrams);
                u.renew_epoch(transmit, &mut datagrams)?;
                let net = u.net;
                send(
                    &mut q,
                    &mut rng,
                    &net,
                    t + 100,
                    Dest::Host {
                        from: addr_of(unit),
                    },
                    datagrams,
                );
            }
            Ev::Script(k) => match cfg.script[k].1 {
                Fault::Unplug(i) => {
                    if let Some(u) = units.get(i) {
                        u.sim.unplug();
                    }
                }
                Fault::Replug(i) => {
                    if let Some(u) = units.get(i) {
                        u.sim.replug();
                        u.sim.allow_frames(0);
                    }
                }
                Fault::Link(i, net) => {
                    if let Some(u) = units.get_mut(i) {
                        u.net = net;
                    }
                }
                Fault::RestartHost => {
                    add_drops(&mut drops, &host.ingest.drops());
                    files.extend(host.recorder.finish().files);
                    hosts_run += 1;
                    host = Host::start(&keys, &site, &site_text, &cfg.record_dir, hosts_run, t)?;
                    // The datagrams in flight to the old host are lost with it.
                    let pending: Vec<_> = std::mem::take(&mut q.heap).into_vec();
                    let before = pending.len();
                    q.heap = pending
                        .into_iter()
                        .filter(|Reverse((_, _, e))| !matches!(e, Ev::ToHost { .. }))
                        .collect();
                    q.net.lost_in_restart += (before - q.heap.len()) as u64;
                }
                Fault::Attack => {
                    let evil = SocketAddr::V4(SocketAddrV4::new(Ipv4Addr::new(10, 9, 9, 9), 6666));
                    let garbage = b"not a ceiling-pose frame, only bytes".to_vec();
                    q.push(
                        t + 1_000,
                        Ev::ToHost {
                            from: evil,
                            bytes: garbage,
                        },
                    );
                    let hello = Uplink::Hello(hello(units[0].digest));
                    let mut forger =
                        Sealer::<Uplink>::new(UnitKey::from_bytes([7; 32]), units[0].id, 9);
                    let f = forger.seal_to_vec(&hello).context("forging")?;
                    q.push(
                        t + 1_100,
                        Ev::ToHost {
                            from: evil,
                            bytes: f,
                        },
                    );
                    let mut stranger =
                        Sealer::<Uplink>::new(UnitKey::from_bytes([8; 32]), UnitId(77), 1);
                    let f = stranger.seal_to_vec(&hello).context("forging")?;
                    q.push(
                        t + 1_200,
                        Ev::ToHost {
                            from: evil,
                            bytes: f,
                        },
                    );
                    if let Some(copy) = attacker_copy.clone() {
                        q.push(
                            t + 1_300,
                            Ev::ToHost {
                                from: evil,
                                bytes: copy,
                            },
                        );
                    }
                }
            },
        }
        for o in out.drain(..) {
            if let Some(i) = (0..units.len()).find(|&i| addr_of(i) == o.to) {
                let net = units[i].net;
                send(&mut q, &mut rng, &net, t, Dest::Unit(i), [o.bytes]);
            }
        }
    }

    add_drops(&mut drops, &host.ingest.drops());
    report.health = host.ingest.health();
    files.extend(host.recorder.finish().files);
    for r in record::read::read(&files) {
        if let Ok(record::read::Record::Input(Input::Frame(_))) = r {
            report.recorded_frames += 1;
        }
    }
    report.record_files = files;
    report.drops = drops;
    report.units = units.into_iter().map(|u| u.report).collect();
    report.hosts = hosts_run;
    report.net = q.net;
    if debug {
        eprintln!("fusion {:?}", host.pipeline.fusion().stats());
    }
    Ok(report)
}

fn add_drops(total: &mut BTreeMap<String, u64>, d: &DropCounts) {
    for (r, n) in d.nonzero() {
        *total.entry(r.name().to_string()).or_insert(0) += n;
    }
}
