//! Recording: every fusion input (accepted view frames and lifecycle ticks, in the order
//! fusion took them), every fused update and every event, written to MCAP files that
//! Foxglove opens, rotated by size and age, with a complete chunk on disk at least once a
//! second so that a crash loses at most the last second.
//!
//! This module owns the file format (channels, schemas, message JSON: see
//! `host/docs/outputs.md`), the writer ([`Recorder`], sans-I/O-thread, and [`spawn`], its
//! thread and the task that feeds it from the service's channels) and the reader ([`read`]),
//! which [`crate::replay`] uses. Every file starts with a `/session` message holding the site
//! file, so one file is enough to replay.
//!
//! Messages are JSON (`message_encoding = "json"`, `jsonschema` schemas); MCAP `log_time` is
//! wall-clock nanoseconds (host start plus host-clock time), and every message also carries
//! host-clock microseconds.

pub mod foxglove;
pub mod read;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tokio::sync::broadcast;

use crate::events::Event;
use crate::fusion::FusedUpdate;
use crate::ingest::ViewFrame;
use crate::output::json::UpdateMessage;
use crate::pipeline::Input;
use crate::site::Site;
use protocol::{Joints, Person, Skeletons, UnitId, VisibilityMask, JOINT_COUNT};

/// The `format` of a recording's session message; a reader refuses other majors.
pub const FORMAT: &str = "ceiling-pose-recording/1";

/// Topic names.
pub mod topic {
    /// One [`super::SessionMessage`] at the start of every file.
    pub const SESSION: &str = "/session";
    /// Every accepted view frame ([`super::FrameMessage`]), in fusion's order.
    pub const FRAMES: &str = "/frames";
    /// Every fusion lifecycle tick ([`super::TickMessage`]), in fusion's order.
    pub const TICKS: &str = "/ticks";
    /// Every change of a unit's liveness ([`crate::liveness::UnitSignal`]), in fusion's order.
    pub const UNITS: &str = "/units";
    /// Every reload of the site file ([`super::SiteMessage`]), in fusion's order.
    pub const SITE: &str = "/site";
    /// The saved state a restarted host continued from ([`crate::pipeline::PipelineState`]),
    /// its session's first input.
    pub const RESTORE: &str = "/restore";
    /// Every fused update ([`crate::output::json::UpdateMessage`]).
    pub const TRACKS: &str = "/tracks";
    /// Every event ([`crate::events::Event`]).
    pub const EVENTS: &str = "/events";
}

/// What a recording is of; the first message of every file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionMessage {
    /// [`FORMAT`].
    pub format: String,
    /// The host's version.
    pub host_version: String,
    /// The site's name.
    pub site_name: String,
    /// The site file's text, as loaded.
    pub site_toml: String,
    /// Wall-clock time of host time 0, Unix ns.
    pub started_unix_ns: u64,
    /// This file's place in the session's series, from 0.
    pub file_index: u32,
    /// The host run's id ([`crate::service::HostClock::run_id`]): with an event's `id`, its
    /// `uid` in the outputs. Absent in recordings made before hosts had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_id: Option<String>,
}

impl SessionMessage {
    /// The clock of the recorded run: host time 0 and the run's id (nil when the recording
    /// has none), so a replay dates and names its output as the live host did.
    pub fn clock(&self) -> crate::service::HostClock {
        let run = self
            .run_id
            .as_deref()
            .and_then(|r| uuid::Uuid::parse_str(r).ok())
            .unwrap_or_default();
        crate::service::HostClock::recorded(self.started_unix_ns, run)
    }
}

/// One person of a recorded frame: exactly what the unit sent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersonJson {
    /// The unit's index for the person.
    pub index: u8,
    /// Joints, camera frame, mm.
    pub joints_mm: [[i16; 3]; JOINT_COUNT],
    /// Visibility bits (bit j: joint j).
    pub visible: u16,
    /// Per-joint confidence, 0..=255.
    pub confidence: [u8; JOINT_COUNT],
    /// Person score, 0..=255.
    pub score: u8,
}

/// One accepted view frame (the input of fusion), losslessly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameMessage {
    /// Unit id.
    pub unit: u16,
    /// Unit boot epoch.
    pub epoch: u32,
    /// Frame sequence number.
    pub seq: u32,
    /// Capture time on the host clock, us.
    pub capture_us: i64,
    /// Arrival time on the host clock, us.
    pub arrival_us: i64,
    /// Capture time on the unit's clock, us.
    pub unit_capture_us: u64,
    /// Unit's capture-to-seal latency, us.
    pub latency_us: u32,
    /// The people.
    pub people: Vec<PersonJson>,
    /// The unit's image geometry (absent in recordings made before frames carried it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<protocol::Intrinsics>,
}

impl From<&ViewFrame> for FrameMessage {
    fn from(v: &ViewFrame) -> Self {
        FrameMessage {
            unit: v.unit.0,
            epoch: v.epoch,
            seq: v.seq,
            capture_us: v.capture_us,
            arrival_us: v.arrival_us,
            unit_capture_us: v.skeletons.capture_us,
            latency_us: v.skeletons.latency_us,
            people: v
                .skeletons
                .people
                .iter()
                .map(|p| PersonJson {
                    index: p.index,
                    joints_mm: p.joints.0,
                    visible: p.visible.bits(),
                    confidence: p.confidence,
                    score: p.score,
                })
                .collect(),
            intrinsics: v.intrinsics,
        }
    }
}

impl FrameMessage {
    /// The view frame back.
    ///
    /// # Errors
    /// Names the field that no unit could have sent.
    pub fn to_view(&self) -> Result<ViewFrame, String> {
        let mut people = heapless::Vec::new();
        for (i, p) in self.people.iter().enumerate() {
            let visible = VisibilityMask::from_bits(p.visible).ok_or_else(|| {
                format!(
                    "people[{i}].visible = {:#x} has bits beyond joint {}",
                    p.visible,
                    JOINT_COUNT - 1
                )
            })?;
            people
                .push(Person {
                    index: p.index,
                    joints: Joints(p.joints_mm),
                    visible,
                    confidence: p.confidence,
                    score: p.score,
                })
                .map_err(|_| {
                    format!(
                        "people: {} people, a frame holds at most {}",
                        self.people.len(),
                        protocol::MAX_PEOPLE
                    )
                })?;
        }
        Ok(ViewFrame {
            unit: UnitId(self.unit),
            epoch: self.epoch,
            seq: self.seq,
            capture_us: self.capture_us,
            arrival_us: self.arrival_us,
            skeletons: Skeletons {
                capture_us: self.unit_capture_us,
                latency_us: self.latency_us,
                people,
            },
            intrinsics: self.intrinsics,
        })
    }
}

/// One fusion lifecycle tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TickMessage {
    /// Host time of the tick, us.
    pub time_us: i64,
}

/// The site file reloaded while the host ran.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SiteMessage {
    /// Host time of the reload, us.
    pub time_us: i64,
    /// The new site file's text.
    pub site_toml: String,
}

/// JSON Schemas of the channels, for Foxglove's message views.
mod schema {
    pub const SESSION: &str = r#"{"title":"ceiling_pose.Session","type":"object","properties":{"format":{"type":"string"},"host_version":{"type":"string"},"site_name":{"type":"string"},"site_toml":{"type":"string"},"started_unix_ns":{"type":"integer"},"file_index":{"type":"integer"},"run_id":{"type":"string"}}}"#;
    pub const FRAME: &str = r#"{"title":"ceiling_pose.Frame","type":"object","properties":{"unit":{"type":"integer"},"epoch":{"type":"integer"},"seq":{"type":"integer"},"capture_us":{"type":"integer"},"arrival_us":{"type":"integer"},"unit_capture_us":{"type":"integer"},"latency_us":{"type":"integer"},"people":{"type":"array","items":{"type":"object","properties":{"index":{"type":"integer"},"joints_mm":{"type":"array","items":{"type":"array","items":{"type":"integer"}}},"visible":{"type":"integer"},"confidence":{"type":"array","items":{"type":"integer"}},"score":{"type":"integer"}}}}}}"#;
    pub const TICK: &str = r#"{"title":"ceiling_pose.Tick","type":"object","properties":{"time_us":{"type":"integer"}}}"#;
    pub const UPDATE: &str = r#"{"title":"ceiling_pose.Update","type":"object","properties":{"time_us":{"type":"integer"},"unit":{"type":["integer","null"]},"tracks":{"type":"array","items":{"type":"object","properties":{"id":{"type":"integer"},"state":{"type":"string"},"time_us":{"type":"integer"},"position":{"type":"array","items":{"type":"number"}},"velocity":{"type":"array","items":{"type":"number"}},"joints":{"type":"array","items":{"type":"array","items":{"type":"number"}}},"sigma_m":{"type":"array","items":{"type":"number"}},"observed":{"type":"integer"},"units":{"type":"array","items":{"type":"integer"}},"hits":{"type":"integer"}}}},"changes":{"type":"array","items":{"type":"object","properties":{"change":{"type":"string"},"track":{"type":"integer"},"from":{"type":"integer"},"into":{"type":"integer"}}}}}}"#;
    pub const RESTORE: &str = r#"{"title":"ceiling_pose.Restore","type":"object","properties":{"fusion":{"type":"object"},"events":{"type":"object"}}}"#;
    pub const SITE: &str = r#"{"title":"ceiling_pose.Site","type":"object","properties":{"time_us":{"type":"integer"},"site_toml":{"type":"string"}}}"#;
    pub const UNIT: &str = r#"{"title":"ceiling_pose.Unit","type":"object","properties":{"time_us":{"type":"integer"},"unit":{"type":"integer"},"change":{"type":"string"}},"additionalProperties":true}"#;
    pub const EVENT: &str = r#"{"title":"ceiling_pose.Event","type":"object","properties":{"id":{"type":"integer"},"time_us":{"type":"integer"},"track":{"type":["integer","null"]},"unit":{"type":"integer"},"zone":{"type":["string","null"]},"kind":{"type":"string"},"evidence":{"type":"array","items":{"type":"object","properties":{"t_us":{"type":"integer"},"head_m":{"type":"number"},"torso_m":{"type":"number"},"floor":{"type":"array","items":{"type":"number"}}}}}},"additionalProperties":true}"#;
}

/// Recording settings.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordConfig {
    /// Directory of the files (created if missing).
    pub dir: PathBuf,
    /// File names: `PREFIX-STARTSECONDS-NNNN.mcap`.
    pub prefix: String,
    /// A file is closed and the next one started once it is this big, bytes.
    pub max_file_bytes: u64,
    /// ... or this old.
    pub max_file_age: Duration,
    /// A complete chunk reaches the disk at least this often (what a crash can lose).
    pub flush_every: Duration,
    /// When a file is closed, the oldest files of this prefix in the directory are deleted
    /// until all of them together take at most this many bytes (`None`: keep everything).
    pub max_total_bytes: Option<u64>,
    /// The host run's id, recorded in every `/session` message.
    pub run_id: Option<uuid::Uuid>,
}

impl RecordConfig {
    /// 512 MiB or an hour per file, flushed every second.
    pub fn new(dir: impl Into<PathBuf>, prefix: &str) -> Self {
        let prefix: String = prefix
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        RecordConfig {
            dir: dir.into(),
            prefix: if prefix.is_empty() {
                "ceiling-pose".into()
            } else {
                prefix
            },
            max_file_bytes: 512 << 20,
            max_file_age: Duration::from_secs(3600),
            flush_every: Duration::from_secs(1),
            max_total_bytes: None,
            run_id: None,
        }
    }
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// A file could not be created or written.
    #[error("recording to {}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The MCAP writer refused.
    #[error("recording to {}: {source}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The writer's reason.
        source: mcap::McapError,
    },
}

/// What goes into a recording.
#[derive(Debug, Clone)]
pub enum Item {
    /// A fusion input.
    Input(Arc<Input>),
    /// A fused update.
    Update(Arc<FusedUpdate>),
    /// An event.
    Event(Arc<Event>),
}

#[derive(Debug, Clone, Copy)]
struct Channels {
    frames: u16,
    ticks: u16,
    units: u16,
    site: u16,
    restore: u16,
    tracks: u16,
    events: u16,
    scene: u16,
    transforms: u16,
    log: u16,
}

struct OpenFile {
    w: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    ch: Channels,
    opened: Instant,
    seq: u32,
}

/// Counters of a recording.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordStats {
    /// Messages written (all channels).
    pub messages: u64,
    /// Items that could not be written (I/O errors).
    pub failed: u64,
    /// The files, in order.
    pub files: Vec<PathBuf>,
}

/// Writes MCAP files; one thread owns it.
pub struct Recorder {
    cfg: RecordConfig,
    session: SessionMessage,
    /// The run's clock as recorded (event uids in the Foxglove log).
    clock: crate::service::HostClock,
    people: foxglove::People,
    file: Option<OpenFile>,
    next_index: u32,
    stats: RecordStats,
    last_error: Option<Instant>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("cfg", &self.cfg)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// A recorder for the site named `site_name` whose file text is `site_toml`; host time 0
    /// is `started_unix_ns`. Opens the first file.
    ///
    /// # Errors
    /// If the directory or the first file cannot be created.
    pub fn create(
        cfg: RecordConfig,
        site_name: &str,
        site_toml: &str,
        started_unix_ns: u64,
    ) -> Result<Recorder, RecordError> {
        std::fs::create_dir_all(&cfg.dir).map_err(|source| RecordError::Io {
            path: cfg.dir.clone(),
            source,
        })?;
        let mut r = Recorder {
            cfg: cfg.clone(),
            session: SessionMessage {
                format: FORMAT.to_string(),
                host_version: env!("CARGO_PKG_VERSION").to_string(),
                site_name: site_name.to_string(),
                site_toml: site_toml.to_string(),
                started_unix_ns,
                file_index: 0,
                run_id: cfg.run_id.map(|r| r.to_string()),
            },
            clock: crate::service::HostClock::recorded(
                started_unix_ns,
                cfg.run_id.unwrap_or_default(),
            ),
            people: foxglove::People::default(),
            file: None,
            next_index: 0,
            stats: RecordStats::default(),
            last_error: None,
        };
        r.open()?;
        Ok(r)
    }

    /// The counters so far.
    pub fn stats(&self) -> &RecordStats {
        &self.stats
    }

    fn log_ns(&self, host_us: i64) -> u64 {
        let us = u64::try_from(host_us.max(0)).unwrap_or(0);
        self.session
            .started_unix_ns
            .saturating_add(us.saturating_mul(1000))
    }

    fn open(&mut self) -> Result<(), RecordError> {
        let index = self.next_index;
        let secs = self.session.started_unix_ns / 1_000_000_000;
        let path = self
            .cfg
            .dir
            .join(format!("{}-{secs}-{index:04}.mcap", self.cfg.prefix));
        let io = |source| RecordError::Io {
            path: path.clone(),
            source,
        };
        let mc = |source| RecordError::Mcap {
            path: path.clone(),
            source,
        };
        let f = File::create(&path).map_err(io)?;
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // Compress on the writer's own thread: one more core's worth of threads per file
            // buys nothing at a few hundred kB/s.
            .compression_threads(0)
            .profile("")
            .library(concat!("ceiling-pose-host/", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(f))
            .map_err(mc)?;
        let no_meta = BTreeMap::new();
        let mut channel = |topic: &str, schema: &str, name: &str| -> Result<u16, RecordError> {
            let s = w
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(mc)?;
            w.add_channel(s, topic, "json", &no_meta).map_err(mc)
        };
        let session = channel(topic::SESSION, schema::SESSION, "ceiling_pose.Session")?;
        let ch = Channels {
            frames: channel(topic::FRAMES, schema::FRAME, "ceiling_pose.Frame")?,
            ticks: channel(topic::TICKS, schema::TICK, "ceiling_pose.Tick")?,
            units: channel(topic::UNITS, schema::UNIT, "ceiling_pose.Unit")?,
            site: channel(topic::SITE, schema::SITE, "ceiling_pose.Site")?,
            restore: channel(topic::RESTORE, schema::RESTORE, "ceiling_pose.Restore")?,
            tracks: channel(topic::TRACKS, schema::UPDATE, "ceiling_pose.Update")?,
            events: channel(topic::EVENTS, schema::EVENT, "ceiling_pose.Event")?,
            scene: channel(
                foxglove::SCENE,
                foxglove::schema::SCENE_UPDATE,
                "foxglove.SceneUpdate",
            )?,
            transforms: channel(
                foxglove::TRANSFORMS,
                foxglove::schema::FRAME_TRANSFORMS,
                "foxglove.FrameTransforms",
            )?,
            log: channel(foxglove::LOG, foxglove::schema::LOG, "foxglove.Log")?,
        };
        self.session.file_index = index;
        let data = serde_json::to_vec(&self.session).unwrap_or_default();
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: session,
                sequence: 0,
                log_time: now_ns,
                publish_time: now_ns,
            },
            &data,
        )
        .map_err(mc)?;
        // The session message reaches the disk at once: even a file cut short names its site.
        w.flush().map_err(mc)?;
        self.next_index += 1;
        self.stats.files.push(path.clone());
        tracing::info!(file = %path.display(), "recording");
        self.file = Some(OpenFile {
            w,
            path,
            ch,
            opened: Instant::now(),
            seq: 0,
        });
        // Every file draws the site, so each one opens in Foxglove on its own.
        self.write_site(now_ns);
        Ok(())
    }

    /// The site's drawing and the units' frames, from the site file in force.
    fn write_site(&mut self, ns: u64) {
        let Ok(site) = Site::parse(&self.session.site_toml, Path::new("(recorded site file)"))
        else {
            return;
        };
        let (scene, tf) = foxglove::site(&site, ns);
        let scene = serde_json::to_vec(&scene).unwrap_or_default();
        let tf = serde_json::to_vec(&tf).unwrap_or_default();
        self.put(|c| c.scene, ns, &scene);
        self.put(|c| c.transforms, ns, &tf);
    }

    /// Writes one message on the open file's channel `channel_of`.
    fn put(&mut self, channel_of: fn(&Channels) -> u16, log_time: u64, data: &[u8]) {
        let Some(f) = self.file.as_mut() else {
            return;
        };
        f.seq = f.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel_of(&f.ch),
            sequence: f.seq,
            log_time,
            publish_time: log_time,
        };
        match f.w.write_to_known_channel(&header, data) {
            Ok(()) => self.stats.messages += 1,
            Err(e) => {
                let path = f.path.clone();
                self.fail(RecordError::Mcap { path, source: e });
            }
        }
    }

    /// Writes one item.
    pub fn write(&mut self, item: &Item) {
        if let Item::Input(i) = item {
            if let Input::Site(r) = &**i {
                // Later files of the series start with the site now in force.
                self.session.site_toml = r.text.to_string();
            }
        }
        if self.file.is_none() && !self.retry_open() {
            self.stats.failed += 1;
            return;
        }
        let (channel_of, time_us, data): (fn(&Channels) -> u16, i64, Vec<u8>) = match item {
            Item::Input(i) => match &**i {
                Input::Frame(v) => (
                    |c| c.frames,
                    v.arrival_us,
                    serde_json::to_vec(&FrameMessage::from(v)).unwrap_or_default(),
                ),
                Input::Tick(t) => (
                    |c| c.ticks,
                    *t,
                    serde_json::to_vec(&TickMessage { time_us: *t }).unwrap_or_default(),
                ),
                Input::Unit(u) => (
                    |c| c.units,
                    u.time_us,
                    serde_json::to_vec(u).unwrap_or_default(),
                ),
                Input::Restore(s) => (
                    |c| c.restore,
                    s.fusion.time_us(),
                    serde_json::to_vec(&**s).unwrap_or_default(),
                ),
                Input::Site(r) => (
                    |c| c.site,
                    r.time_us,
                    serde_json::to_vec(&SiteMessage {
                        time_us: r.time_us,
                        site_toml: r.text.to_string(),
                    })
                    .unwrap_or_default(),
                ),
            },
            Item::Update(u) => (
                |c| c.tracks,
                u.time_us,
                serde_json::to_vec(&UpdateMessage::from(&**u)).unwrap_or_default(),
            ),
            Item::Event(e) => (
                |c| c.events,
                e.time_us,
                serde_json::to_vec(&**e).unwrap_or_default(),
            ),
        };
        let log_time = self.log_ns(time_us);
        self.put(channel_of, log_time, &data);
        // The same in Foxglove's schemas.
        match item {
            Item::Update(u) => {
                if let Some(scene) = self.people.update(u, log_time) {
                    let data = serde_json::to_vec(&scene).unwrap_or_default();
                    self.put(|c| c.scene, log_time, &data);
                }
            }
            Item::Event(e) => {
                let uid = self.clock.event_uid(e.id);
                let data =
                    serde_json::to_vec(&foxglove::log(e, &uid, log_time)).unwrap_or_default();
                self.put(|c| c.log, log_time, &data);
            }
            Item::Input(i) => {
                if let Input::Site(_) = &**i {
                    self.write_site(log_time);
                }
            }
        }
    }

    /// After an error: the current file is abandoned (what reached the disk stays readable)
    /// and a new one is tried at most once a second.
    fn fail(&mut self, e: RecordError) {
        tracing::error!("{e}");
        self.stats.failed += 1;
        self.file = None;
        self.last_error = Some(Instant::now());
    }

    fn retry_open(&mut self) -> bool {
        if self
            .last_error
            .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return false;
        }
        match self.open() {
            Ok(()) => true,
            Err(e) => {
                self.fail(e);
                false
            }
        }
    }

    /// Puts everything written so far on disk as complete chunks, then starts the next file
    /// if this one is big or old enough.
    pub fn flush(&mut self) {
        let Some(f) = self.file.as_mut() else {
            return;
        };
        if let Err(e) = f.w.flush() {
            let path = f.path.clone();
            self.fail(RecordError::Mcap { path, source: e });
            return;
        }
        let size = std::fs::metadata(&f.path).map_or(0, |m| m.len());
        if size >= self.cfg.max_file_bytes || f.opened.elapsed() >= self.cfg.max_file_age {
            self.close_file();
            if let Err(e) = self.open() {
                self.fail(e);
            }
            self.prune();
        }
    }

    /// Deletes the oldest recordings of this prefix beyond `max_total_bytes` (never the file
    /// being written).
    fn prune(&mut self) {
        let Some(limit) = self.cfg.max_total_bytes else {
            return;
        };
        let current = self.file.as_ref().map(|f| f.path.clone());
        let prefix = format!("{}-", self.cfg.prefix);
        let Ok(mut files) = files_in(&self.cfg.dir) else {
            return;
        };
        files.retain(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(&prefix))
        });
        let size = |p: &PathBuf| std::fs::metadata(p).map_or(0, |m| m.len());
        let mut total: u64 = files.iter().map(size).sum();
        for old in &files {
            if total <= limit {
                break;
            }
            if Some(old) == current.as_ref() {
                continue;
            }
            let n = size(old);
            match std::fs::remove_file(old) {
                Ok(()) => {
                    total = total.saturating_sub(n);
                    tracing::info!(file = %old.display(), "old recording deleted");
                }
                Err(e) => tracing::warn!(file = %old.display(), "cannot delete old recording: {e}"),
            }
        }
    }

    fn close_file(&mut self) {
        if let Some(mut f) = self.file.take() {
            if let Err(e) = f.w.finish() {
                tracing::error!(file = %f.path.display(), "closing the recording: {e}");
            }
        }
    }

    /// Closes the current file (with its summary and footer) and returns the counters.
    pub fn finish(mut self) -> RecordStats {
        self.close_file();
        std::mem::take(&mut self.stats)
    }
}

/// A recorder running on its own thread.
#[derive(Debug)]
pub struct RecorderHandle {
    tx: mpsc::SyncSender<Item>,
    thread: std::thread::JoinHandle<RecordStats>,
}

/// Items queued for the writer thread before new ones are dropped (a stalled disk must not
/// grow memory without bound).
const QUEUE: usize = 65_536;

impl RecorderHandle {
    /// Queues an item; `false` if the queue is full or the writer is gone.
    pub fn send(&self, item: Item) -> bool {
        self.tx.try_send(item).is_ok()
    }

    /// Stops the writer after it has written what was queued, and returns its counters.
    pub fn finish(self) -> RecordStats {
        drop(self.tx);
        self.thread.join().unwrap_or_default()
    }
}

/// Starts `rec` on a thread of its own: it writes what it is sent and flushes every
/// `flush_every` even when nothing arrives.
pub fn spawn(mut rec: Recorder) -> RecorderHandle {
    let (tx, rx) = mpsc::sync_channel::<Item>(QUEUE);
    let every = rec.cfg.flush_every;
    let thread = std::thread::spawn(move || {
        let mut last = Instant::now();
        loop {
            let wait = every.saturating_sub(last.elapsed());
            match rx.recv_timeout(wait) {
                Ok(item) => rec.write(&item),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            if last.elapsed() >= every {
                last = Instant::now();
                rec.flush();
            }
        }
        rec.finish()
    });
    RecorderHandle { tx, thread }
}

/// Feeds the recorder from the service's channels until all three close. A lagging
/// subscription or a full queue loses items (logged), never slows fusion.
///
/// `metrics` counts the items handed to the writer (`delivered`) and those lost
/// (`dropped`).
pub async fn feed(
    handle: &RecorderHandle,
    mut inputs: broadcast::Receiver<Arc<Input>>,
    mut updates: broadcast::Receiver<Arc<FusedUpdate>>,
    mut events: broadcast::Receiver<Arc<Event>>,
    metrics: crate::metrics::OutputMetrics,
) {
    let (mut i_open, mut u_open, mut e_open) = (true, true, true);
    let mut lost = 0u64;
    let dropped = metrics.dropped.clone();
    let mut note = |n: u64| {
        dropped.inc_by(n);
        lost += n;
        if lost == n || lost % 1000 < n {
            tracing::warn!(lost, "recording fell behind: items lost");
        }
    };
    while i_open || u_open || e_open {
        let item = tokio::select! {
            r = inputs.recv(), if i_open => match r {
                Ok(i) => Some(Item::Input(i)),
                Err(broadcast::error::RecvError::Lagged(n)) => { note(n); None }
                Err(broadcast::error::RecvError::Closed) => { i_open = false; None }
            },
            r = updates.recv(), if u_open => match r {
                Ok(u) => Some(Item::Update(u)),
                Err(broadcast::error::RecvError::Lagged(n)) => { note(n); None }
                Err(broadcast::error::RecvError::Closed) => { u_open = false; None }
            },
            r = events.recv(), if e_open => match r {
                Ok(e) => Some(Item::Event(e)),
                Err(broadcast::error::RecvError::Lagged(n)) => { note(n); None }
                Err(broadcast::error::RecvError::Closed) => { e_open = false; None }
            },
        };
        if let Some(item) = item {
            if handle.send(item) {
                metrics.delivered.inc();
            } else {
                note(1);
            }
        }
    }
}

/// The files of a recording directory for a prefix, in order (for `host replay DIR`).
pub fn files_in(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    v.sort();
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t: i64) -> Item {
        let mut people = heapless::Vec::new();
        let _ = people.push(Person {
            index: 0,
            joints: Joints([[(t % 1000) as i16, 2, 2800]; JOINT_COUNT]),
            visible: VisibilityMask::ALL,
            confidence: [200; JOINT_COUNT],
            score: 220,
        });
        Item::Input(Arc::new(Input::Frame(ViewFrame {
            unit: UnitId(1),
            epoch: 1,
            seq: t as u32,
            capture_us: t,
            arrival_us: t + 20_000,
            skeletons: Skeletons {
                capture_us: t as u64,
                latency_us: 15_000,
                people,
            },
            intrinsics: None,
        })))
    }

    #[test]
    fn rotation_keeps_the_newest_files_within_the_total() {
        let dir = std::env::temp_dir().join(format!("ceiling-pose-prune-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut cfg = RecordConfig::new(&dir, "ward 3/east");
        // Every file starts with its schemas and site drawing (some 25 kB, twice with the
        // summary), so a 4 kB limit rotates at each flush.
        cfg.max_file_bytes = 4_000;
        cfg.max_total_bytes = Some(200_000);
        let mut rec = Recorder::create(cfg, "ward", "name = \"ward\"", 0).unwrap();
        for i in 0..3000 {
            rec.write(&frame(i * 33_333));
            if i % 50 == 49 {
                rec.flush();
            }
        }
        let stats = rec.finish();
        assert!(stats.files.len() > 10, "{}", stats.files.len());
        let left = files_in(&dir).unwrap();
        let total: u64 = left
            .iter()
            .map(|p| std::fs::metadata(p).unwrap().len())
            .sum();
        // The limit is checked at each rotation; the file being written may add one more.
        let biggest = left
            .iter()
            .map(|p| std::fs::metadata(p).unwrap().len())
            .max()
            .unwrap();
        assert!(total <= 200_000 + biggest, "{total}");
        assert!(left.len() < stats.files.len());
        // The newest survive, and the file names are safe.
        assert_eq!(left.last(), stats.files.last());
        assert!(left[0]
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with("ward_3_east-0-"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
