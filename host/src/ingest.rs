//! Ingest: every datagram from the network opened, checked, counted, and turned into a
//! [`ViewFrame`] on the host clock, plus the host's side of the unit conversation (clock
//! requests, hello requests) and per-unit health.
//!
//! This is the sans-I/O core: [`Ingest::handle`] takes the bytes, the sender's address and the
//! host time, and returns what came of it; datagrams the host must send go into an outbox.
//! The tokio socket loop around it is in [`crate::service`]; tests and the benchmark drive the
//! same core directly with simulated time.
//!
//! Nothing a datagram holds can stop the host: unknown units, bad tags, replays, malformed
//! payloads, unsynchronised, stale or future-dated frames are dropped and counted by reason.

use std::collections::{BTreeMap, VecDeque};
use std::net::SocketAddr;

use protocol::{
    open_frame, Direction, Downlink, Error as WireError, Hello, Intrinsics, Keyring, Peer,
    ReplayKind, Sealer, SensorState, Skeletons, TimeRequest, TimeSample, UnitId, UnitKey, Uplink,
};

use crate::clock::{ClockConfig, ClockModel};

/// One unit's skeleton frame, accepted and placed on the host clock: fusion's input.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewFrame {
    /// The unit that saw it.
    pub unit: UnitId,
    /// The unit's boot epoch.
    pub epoch: u32,
    /// The frame's sequence number.
    pub seq: u32,
    /// Capture time mapped to the host clock, us.
    pub capture_us: i64,
    /// Host time the datagram arrived, us.
    pub arrival_us: i64,
    /// What the unit sent (joints still in its camera frame).
    pub skeletons: Skeletons,
    /// The image the joints were estimated in, as the unit's `Hello` announced it (`None`
    /// before its first `Hello`, and in recordings made before frames carried it).
    pub intrinsics: Option<Intrinsics>,
}

/// Why a datagram or frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum DropReason {
    /// Shorter than a frame.
    Truncated,
    /// Not a ceiling-pose frame.
    BadMagic,
    /// Another major protocol version.
    UnsupportedVersion,
    /// Longer than any frame.
    TooLong,
    /// No key for the unit id in the header.
    UnknownUnit,
    /// Forged, corrupted, or sealed under another key.
    BadTag,
    /// Seen before, or older than the replay window.
    Replay,
    /// Of a unit epoch this host closed when it restarted (a frame sent before the restart
    /// reaching it late, or a replay of one); the unit is asked to start a new epoch.
    ClosedEpoch,
    /// Authentic, but the payload does not decode.
    Malformed,
    /// Any other wire error.
    OtherWire,
    /// A skeleton frame from a unit whose clock is not known yet.
    Unsynced,
    /// A skeleton frame older than the stale bound.
    Stale,
    /// A skeleton frame dated in the future beyond tolerance (a clock jump).
    Future,
    /// A time response that answers no request of ours, or is impossible.
    BadTimeResponse,
    /// The first frame of a unit's new epoch, refused because the epoch could not be
    /// recorded in the host's state file (accepting it unrecorded would let it be replayed
    /// after a restart).
    StateWrite,
}

impl DropReason {
    /// Every reason, in report order.
    pub const ALL: [DropReason; 15] = [
        DropReason::Truncated,
        DropReason::BadMagic,
        DropReason::UnsupportedVersion,
        DropReason::TooLong,
        DropReason::UnknownUnit,
        DropReason::BadTag,
        DropReason::Replay,
        DropReason::ClosedEpoch,
        DropReason::Malformed,
        DropReason::OtherWire,
        DropReason::Unsynced,
        DropReason::Stale,
        DropReason::Future,
        DropReason::BadTimeResponse,
        DropReason::StateWrite,
    ];

    /// Short name for logs and metrics.
    pub const fn name(self) -> &'static str {
        match self {
            DropReason::Truncated => "truncated",
            DropReason::BadMagic => "bad_magic",
            DropReason::UnsupportedVersion => "unsupported_version",
            DropReason::TooLong => "too_long",
            DropReason::UnknownUnit => "unknown_unit",
            DropReason::BadTag => "bad_tag",
            DropReason::Replay => "replay",
            DropReason::ClosedEpoch => "closed_epoch",
            DropReason::Malformed => "malformed",
            DropReason::OtherWire => "other_wire",
            DropReason::Unsynced => "unsynced",
            DropReason::Stale => "stale",
            DropReason::Future => "future",
            DropReason::BadTimeResponse => "bad_time_response",
            DropReason::StateWrite => "state_write",
        }
    }

    fn of(e: &WireError) -> DropReason {
        match e {
            WireError::Truncated { .. } => DropReason::Truncated,
            WireError::BadMagic { .. } => DropReason::BadMagic,
            WireError::UnsupportedVersion { .. } => DropReason::UnsupportedVersion,
            WireError::FrameTooLong { .. } => DropReason::TooLong,
            WireError::UnknownUnit { .. } => DropReason::UnknownUnit,
            WireError::BadTag => DropReason::BadTag,
            WireError::Replay {
                kind: ReplayKind::ClosedEpoch,
                ..
            } => DropReason::ClosedEpoch,
            WireError::Replay { .. } => DropReason::Replay,
            WireError::Malformed(_) => DropReason::Malformed,
            _ => DropReason::OtherWire,
        }
    }

    fn slot(self) -> usize {
        DropReason::ALL
            .iter()
            .position(|r| *r == self)
            .unwrap_or(DropReason::ALL.len() - 1)
    }
}

/// Drop counters, one per [`DropReason`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DropCounts([u64; DropReason::ALL.len()]);

impl DropCounts {
    /// The count for one reason.
    pub fn get(&self, r: DropReason) -> u64 {
        self.0[r.slot()]
    }

    /// All drops.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }

    /// The non-zero counts, in report order.
    pub fn nonzero(&self) -> Vec<(DropReason, u64)> {
        DropReason::ALL
            .iter()
            .map(|r| (*r, self.get(*r)))
            .filter(|(_, n)| *n > 0)
            .collect()
    }

    fn bump(&mut self, r: DropReason) {
        self.0[r.slot()] += 1;
    }
}

/// Ingest tuning.
#[derive(Debug, Clone, PartialEq)]
pub struct IngestConfig {
    /// Interval of clock requests to each unit once synchronised, us.
    pub time_sync_every_us: u64,
    /// Interval of the first requests after a unit appears or reboots, us.
    pub time_sync_fast_us: u64,
    /// How many fast requests to send first.
    pub time_sync_fast_count: u32,
    /// A `HelloRequest` is repeated at most this often until a `Hello` arrives, us.
    pub hello_retry_us: u64,
    /// Skeleton frames captured longer ago than this are dropped, us (SceneScape uses 1 s).
    pub stale_us: i64,
    /// Skeleton frames dated further than this into the future are dropped, us.
    pub future_us: i64,
    /// Units silent for longer than this get no more requests until they speak again, us.
    pub silent_us: u64,
    /// The clock model's tuning.
    pub clock: ClockConfig,
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            time_sync_every_us: 1_000_000,
            time_sync_fast_us: 100_000,
            time_sync_fast_count: 5,
            hello_retry_us: 2_000_000,
            stale_us: 1_000_000,
            future_us: 100_000,
            silent_us: 30_000_000,
            clock: ClockConfig::default(),
        }
    }
}

/// A datagram the host must send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outgoing {
    /// Where to.
    pub to: SocketAddr,
    /// The sealed frame.
    pub bytes: Vec<u8>,
}

/// What one datagram came to.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // one per datagram, moved straight into fusion
pub enum Outcome {
    /// A skeleton frame for fusion.
    View(ViewFrame),
    /// An accepted control message (hello, status, time response).
    Control(UnitId),
    /// Dropped, for this reason.
    Dropped(DropReason),
}

/// A unit's health, as the host sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitHealth {
    /// The unit.
    pub unit: UnitId,
    /// Where its datagrams come from.
    pub addr: Option<SocketAddr>,
    /// Its current boot epoch.
    pub epoch: Option<u32>,
    /// Host time of its last accepted frame, us.
    pub last_seen_us: Option<u64>,
    /// Frames accepted in this epoch.
    pub received: u64,
    /// Skeleton frames per second, measured at the host over the last second or so.
    pub frame_rate_hz: f64,
    /// Share of this epoch's frames that never arrived (from sequence gaps), 0..=1.
    pub loss_network: f64,
    /// Share of captured frames the unit itself dropped (from its `Status`), 0..=1.
    pub loss_unit: f64,
    /// The unit's own measured frame rate (from `Status`), Hz.
    pub reported_fps: Option<f64>,
    /// Sensor state (from `Status`).
    pub sensor: SensorState,
    /// Board temperature, degrees Celsius (from `Status`).
    pub temperature_c: Option<f64>,
    /// Capture to arrival at the host, smoothed, us.
    pub latency_us: Option<f64>,
    /// Capture to sealing on the unit, smoothed, us.
    pub unit_latency_us: Option<f64>,
    /// Unit clock minus host clock, us.
    pub clock_offset_us: Option<f64>,
    /// Unit clock drift, ppm.
    pub clock_drift_ppm: Option<f64>,
    /// Bound on the clock offset error, us.
    pub clock_uncertainty_us: Option<f64>,
    /// Its latest `Hello`.
    pub hello: Option<Hello>,
    /// Skeleton frames dropped as unsynchronised, stale or future-dated.
    pub dropped_time: u64,
}

struct UnitState {
    unit: UnitId,
    /// The key the unit uses (what downlink frames are sealed under).
    key: UnitKey,
    /// During a rotation, the key the unit is moving to.
    next_key: Option<UnitKey>,
    /// One sequence counter for the unit's downlink over this run, whatever its key: a key
    /// that comes back (a rotation undone) never sees a (host epoch, sequence) twice.
    sealer: Sealer<Downlink>,
    addr: Option<SocketAddr>,
    epoch: Option<u32>,
    /// The highest epoch known to be in the journal (closed at start, or recorded since).
    journaled: Option<u32>,
    /// Host time of the last `StartEpoch` sent in answer to a closed epoch's frame.
    start_epoch_sent_us: Option<u64>,
    first_seq: u32,
    max_seq: u32,
    received: u64,
    last_seen_us: Option<u64>,
    clock: ClockModel,
    outstanding: VecDeque<u64>,
    next_sync_us: u64,
    fast_left: u32,
    hello: Option<Hello>,
    hello_requested_us: Option<u64>,
    rate_window_start: u64,
    rate_window_count: u32,
    frame_rate_hz: f64,
    status: Option<protocol::Status>,
    latency_us: Option<f64>,
    unit_latency_us: Option<f64>,
    dropped_time: u64,
}

fn ewma(old: Option<f64>, x: f64) -> Option<f64> {
    Some(old.map_or(x, |o| o + 0.05 * (x - o)))
}

impl UnitState {
    fn new(
        unit: UnitId,
        key: &UnitKey,
        host_epoch: u32,
        journaled: Option<u32>,
        cfg: &IngestConfig,
    ) -> Self {
        UnitState {
            unit,
            key: key.clone(),
            next_key: None,
            sealer: Sealer::new(key.clone(), unit, host_epoch),
            addr: None,
            epoch: None,
            journaled,
            start_epoch_sent_us: None,
            first_seq: 0,
            max_seq: 0,
            received: 0,
            last_seen_us: None,
            clock: ClockModel::new(cfg.clock),
            outstanding: VecDeque::new(),
            next_sync_us: 0,
            fast_left: cfg.time_sync_fast_count,
            hello: None,
            hello_requested_us: None,
            rate_window_start: 0,
            rate_window_count: 0,
            frame_rate_hz: 0.0,
            status: None,
            latency_us: None,
            unit_latency_us: None,
            dropped_time: 0,
        }
    }

    /// Seals the downlink under `key` from now on, continuing the sequence.
    fn seal_under(&mut self, key: &UnitKey) {
        self.sealer.rekey(key.clone());
        self.key = key.clone();
    }

    fn restart_epoch(&mut self, epoch: u32, seq: u32, cfg: &IngestConfig) {
        self.epoch = Some(epoch);
        self.first_seq = seq;
        self.max_seq = seq;
        self.received = 0;
        self.clock.reset();
        self.outstanding.clear();
        self.hello = None;
        self.hello_requested_us = None;
        self.fast_left = cfg.time_sync_fast_count;
        self.next_sync_us = 0;
        self.status = None;
        self.rate_window_count = 0;
        self.frame_rate_hz = 0.0;
    }

    fn health(&self) -> UnitHealth {
        let expected = u64::from(self.max_seq.wrapping_sub(self.first_seq)) + 1;
        let loss_network = if self.received == 0 {
            0.0
        } else {
            (1.0 - self.received as f64 / expected as f64).max(0.0)
        };
        let (loss_unit, reported_fps, sensor, temperature_c) = match &self.status {
            Some(s) => (
                if s.frames_captured > 0 {
                    (f64::from(s.frames_dropped) / f64::from(s.frames_captured)).min(1.0)
                } else {
                    0.0
                },
                Some(f64::from(s.fps_centi_hz) / 100.0),
                s.sensor,
                s.temperature_decidegc.map(|d| f64::from(d) / 10.0),
            ),
            None => (0.0, None, SensorState::UNKNOWN, None),
        };
        UnitHealth {
            unit: self.unit,
            addr: self.addr,
            epoch: self.epoch,
            last_seen_us: self.last_seen_us,
            received: self.received,
            frame_rate_hz: self.frame_rate_hz,
            loss_network,
            loss_unit,
            reported_fps,
            sensor,
            temperature_c,
            latency_us: self.latency_us,
            unit_latency_us: self.unit_latency_us,
            clock_offset_us: self.clock.offset_us(),
            clock_drift_ppm: self.clock.drift_ppm(),
            clock_uncertainty_us: self.clock.uncertainty_us(),
            hello: self.hello,
            dropped_time: self.dropped_time,
        }
    }
}

/// The keyring `open_frame` looks units up in.
#[derive(Debug, Default)]
struct Peers(std::collections::HashMap<UnitId, Peer>);

impl Keyring for Peers {
    fn peer(&mut self, unit: UnitId) -> Option<&mut Peer> {
        self.0.get_mut(&unit)
    }
}

/// Where the ingest keeps, across host restarts, the highest epoch accepted from each unit
/// (protocol crate docs, "Boot epochs"; the host's file is [`crate::state::HostState`]).
pub trait EpochJournal: Send {
    /// Records durably that `epoch` is now the highest accepted from `unit`; called before
    /// the first frame of that epoch is accepted. An error refuses the frame.
    ///
    /// # Errors
    /// What went wrong, for the log.
    fn record(&mut self, unit: UnitId, epoch: u32) -> Result<(), String>;

    /// Records that `unit` completed a key rotation: its next key is now its only key (the
    /// host's key directory, [`crate::keys::promote`]). An error is logged; the rotation
    /// stands in memory and completes again after a restart.
    ///
    /// # Errors
    /// What went wrong, for the log.
    fn rotated(&mut self, unit: UnitId) -> Result<(), String> {
        let _ = unit;
        Ok(())
    }
}

/// What [`Ingest::set_keys`] changed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KeyChanges {
    /// Units with a key now that had none.
    pub added: Vec<UnitId>,
    /// Units whose key was removed: their frames are refused from now on.
    pub removed: Vec<UnitId>,
    /// Units whose current key changed outright (enrolled again).
    pub replaced: Vec<UnitId>,
    /// Units whose rotation started (a next key given) or was withdrawn.
    pub rotation: Vec<UnitId>,
}

impl KeyChanges {
    /// Whether nothing changed.
    pub fn is_empty(&self) -> bool {
        self.added.is_empty()
            && self.removed.is_empty()
            && self.replaced.is_empty()
            && self.rotation.is_empty()
    }
}

/// The ingest core for all units of a site.
pub struct Ingest {
    cfg: IngestConfig,
    journal: Option<Box<dyn EpochJournal>>,
    host_epoch: u32,
    /// Highest recorded epochs of units without a key now (removed by a reload, or closed at
    /// start and not enrolled): a key that comes back resumes from them.
    closed: BTreeMap<UnitId, u32>,
    peers: Peers,
    units: BTreeMap<UnitId, UnitState>,
    drops: DropCounts,
    unknown_units: BTreeMap<UnitId, u64>,
    accepted: u64,
}

impl std::fmt::Debug for Ingest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ingest")
            .field("units", &self.units.len())
            .field("accepted", &self.accepted)
            .field("drops", &self.drops)
            .finish_non_exhaustive()
    }
}

/// Most distinct unknown unit ids remembered (a flood of forged ids must not grow memory).
const MAX_UNKNOWN_IDS: usize = 256;

impl Ingest {
    /// An ingest for the units of `keys` that remembers nothing across restarts (simulations
    /// and tests of one host run); downlink frames carry `host_epoch`, which must never repeat
    /// under these keys. A service uses [`Ingest::resume`].
    pub fn new(keys: &BTreeMap<UnitId, UnitKey>, host_epoch: u32, cfg: IngestConfig) -> Self {
        Self::build(keys, host_epoch, &BTreeMap::new(), None, cfg)
    }

    /// An ingest that resumes after a host restart: every unit's epochs up to `closed` (the
    /// highest accepted before, from `journal`'s store) are refused and the unit is asked
    /// for a new epoch; each new epoch is recorded in `journal` before its first frame is
    /// accepted. `host_epoch` is this run's persisted downlink epoch.
    pub fn resume(
        keys: &BTreeMap<UnitId, UnitKey>,
        host_epoch: u32,
        closed: &BTreeMap<UnitId, u32>,
        journal: Box<dyn EpochJournal>,
        cfg: IngestConfig,
    ) -> Self {
        Self::build(keys, host_epoch, closed, Some(journal), cfg)
    }

    fn build(
        keys: &BTreeMap<UnitId, UnitKey>,
        host_epoch: u32,
        closed: &BTreeMap<UnitId, u32>,
        journal: Option<Box<dyn EpochJournal>>,
        cfg: IngestConfig,
    ) -> Self {
        let mut peers = Peers::default();
        let mut units = BTreeMap::new();
        for (unit, key) in keys {
            let journaled = closed.get(unit).copied();
            let peer = match journaled {
                Some(e) => Peer::resuming(key, Direction::Uplink, e),
                None => Peer::new(key, Direction::Uplink),
            };
            peers.0.insert(*unit, peer);
            units.insert(
                *unit,
                UnitState::new(*unit, key, host_epoch, journaled, &cfg),
            );
        }
        Ingest {
            cfg,
            journal,
            host_epoch,
            closed: closed.clone(),
            peers,
            units,
            drops: DropCounts::default(),
            unknown_units: BTreeMap::new(),
            accepted: 0,
        }
    }

    /// Takes a new set of keys (the key directory reloaded) without losing any unit's state:
    /// a unit keeps its replay window, clock model and health; a removed unit's frames are
    /// refused from now on; `next` starts (or withdraws) each unit's key rotation.
    pub fn set_keys(
        &mut self,
        current: &BTreeMap<UnitId, UnitKey>,
        next: &BTreeMap<UnitId, UnitKey>,
    ) -> KeyChanges {
        let mut changes = KeyChanges::default();
        let gone: Vec<UnitId> = self
            .units
            .keys()
            .filter(|u| !current.contains_key(u))
            .copied()
            .collect();
        for unit in gone {
            if let Some(u) = self.units.remove(&unit) {
                if let Some(j) = u.journaled {
                    self.closed.insert(unit, j);
                }
            }
            self.peers.0.remove(&unit);
            changes.removed.push(unit);
        }
        for (unit, key) in current {
            let next_key = next.get(unit);
            match self.units.get_mut(unit) {
                None => {
                    let journaled = self.closed.remove(unit);
                    let mut peer = match journaled {
                        Some(e) => Peer::resuming(key, Direction::Uplink, e),
                        None => Peer::new(key, Direction::Uplink),
                    };
                    peer.rotate_to(next_key);
                    self.peers.0.insert(*unit, peer);
                    let mut u = UnitState::new(*unit, key, self.host_epoch, journaled, &self.cfg);
                    u.next_key = next_key.cloned();
                    self.units.insert(*unit, u);
                    changes.added.push(*unit);
                }
                Some(u) => {
                    let Some(peer) = self.peers.0.get_mut(unit) else {
                        continue;
                    };
                    if u.key.as_bytes() != key.as_bytes() {
                        peer.set_key(key);
                        u.seal_under(key);
                        changes.replaced.push(*unit);
                    }
                    let same_next = match (&u.next_key, next_key) {
                        (None, None) => true,
                        (Some(a), Some(b)) => a.as_bytes() == b.as_bytes(),
                        _ => false,
                    };
                    if !same_next {
                        peer.rotate_to(next_key);
                        u.next_key = next_key.cloned();
                        changes.rotation.push(*unit);
                    }
                }
            }
        }
        changes
    }

    /// Units rotating their key now (a next key waits for its first frame).
    pub fn rotating(&self) -> Vec<UnitId> {
        self.units
            .values()
            .filter(|u| u.next_key.is_some())
            .map(|u| u.unit)
            .collect()
    }

    /// Drop counters.
    pub fn drops(&self) -> DropCounts {
        self.drops
    }

    /// Frames accepted (all kinds).
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Unit ids seen without a key, with how many datagrams each (the first few hundred ids).
    pub fn unknown_units(&self) -> &BTreeMap<UnitId, u64> {
        &self.unknown_units
    }

    /// Health of every unit with a key.
    pub fn health(&self) -> Vec<UnitHealth> {
        self.units.values().map(UnitState::health).collect()
    }

    /// Health of one unit.
    pub fn unit_health(&self, unit: UnitId) -> Option<UnitHealth> {
        self.units.get(&unit).map(UnitState::health)
    }

    /// A unit's clock model.
    pub fn clock(&self, unit: UnitId) -> Option<&ClockModel> {
        self.units.get(&unit).map(|u| &u.clock)
    }

    fn drop(&mut self, r: DropReason) -> Outcome {
        self.drops.bump(r);
        Outcome::Dropped(r)
    }

    /// Handles one datagram from `from`, arrived at host time `now_us`. Requests the host
    /// must send in answer are appended to `out`.
    pub fn handle(
        &mut self,
        datagram: &[u8],
        from: SocketAddr,
        now_us: u64,
        out: &mut Vec<Outgoing>,
    ) -> Outcome {
        let frame = match open_frame::<Uplink, _>(&mut self.peers, datagram) {
            Ok(f) => f,
            Err(e) => {
                if let WireError::Replay {
                    kind: ReplayKind::ClosedEpoch,
                    epoch,
                    ..
                } = e
                {
                    self.ask_for_new_epoch(datagram, epoch, from, now_us, out);
                }
                if let WireError::UnknownUnit { unit } = e {
                    if self.unknown_units.len() < MAX_UNKNOWN_IDS
                        || self.unknown_units.contains_key(&unit)
                    {
                        *self.unknown_units.entry(unit).or_insert(0) += 1;
                    }
                }
                tracing::debug!(%from, "datagram dropped: {e}");
                return self.drop(DropReason::of(&e));
            }
        };
        let cfg = &self.cfg;
        let h = frame.header;
        // The keyring and the unit table are built from the same keys.
        let Some(u) = self.units.get_mut(&h.unit) else {
            return self.drop(DropReason::UnknownUnit);
        };
        let rotated = self
            .peers
            .0
            .get_mut(&h.unit)
            .is_some_and(Peer::take_rotation);
        if let Some(next) = rotated.then(|| u.next_key.take()).flatten() {
            // The unit spoke under its new key: the old one is retired, here and on disk.
            u.seal_under(&next);
            tracing::info!(
                unit = h.unit.0,
                "unit now uses its new key; the old key is retired"
            );
            if let Some(journal) = self.journal.as_mut() {
                if let Err(e) = journal.rotated(h.unit) {
                    tracing::error!(
                        unit = h.unit.0,
                        "cannot retire the unit's old key file (the rotation completes again \
                         after a restart): {e}"
                    );
                }
            }
        }
        if u.journaled.is_none_or(|j| h.epoch > j) {
            if let Some(journal) = self.journal.as_mut() {
                if let Err(e) = journal.record(h.unit, h.epoch) {
                    tracing::error!(
                        unit = h.unit.0,
                        epoch = h.epoch,
                        "cannot record the unit's new epoch, refusing its frames: {e}"
                    );
                    return self.drop(DropReason::StateWrite);
                }
            }
            u.journaled = Some(h.epoch);
        }
        self.accepted += 1;
        if u.epoch != Some(h.epoch) {
            if u.epoch.is_some() {
                tracing::info!(
                    unit = h.unit.0,
                    epoch = h.epoch,
                    "unit rebooted: resetting its clock"
                );
            }
            u.restart_epoch(h.epoch, h.seq, cfg);
        }
        u.first_seq = u.first_seq.min(h.seq);
        u.max_seq = u.max_seq.max(h.seq);
        u.received += 1;
        u.addr = Some(from);
        u.last_seen_us = Some(now_us);
        if u.next_sync_us == 0 {
            // First frame of this epoch: ask for the clock at once.
            u.next_sync_us = now_us;
        }
        let mut result = Outcome::Control(h.unit);
        let mut drop_reason = None;
        match frame.message {
            Uplink::Hello(hello) => {
                u.hello = Some(hello);
            }
            Uplink::Status(s) => u.status = Some(s),
            Uplink::TimeResponse(r) => {
                if let Some(pos) = u.outstanding.iter().position(|o| *o == r.origin_us) {
                    u.outstanding.remove(pos);
                    let sample = TimeSample {
                        t1: r.origin_us,
                        t2: r.receive_us,
                        t3: r.transmit_us,
                        t4: now_us,
                    };
                    if let Err(e) = u.clock.add(sample) {
                        tracing::debug!(unit = h.unit.0, "time sample refused: {e}");
                        drop_reason = Some(DropReason::BadTimeResponse);
                    }
                } else {
                    drop_reason = Some(DropReason::BadTimeResponse);
                }
            }
            Uplink::Skeletons(s) => {
                // Frame rate over windows of about a second.
                u.rate_window_count += 1;
                let span = now_us.saturating_sub(u.rate_window_start);
                if span >= 1_000_000 {
                    if u.rate_window_start > 0 {
                        u.frame_rate_hz = f64::from(u.rate_window_count) * 1e6 / span as f64;
                    }
                    u.rate_window_start = now_us;
                    u.rate_window_count = 0;
                }
                u.unit_latency_us = ewma(u.unit_latency_us, f64::from(s.latency_us));
                match u.clock.unit_to_host(s.capture_us) {
                    None => drop_reason = Some(DropReason::Unsynced),
                    Some(capture) => {
                        let now = i64::try_from(now_us).unwrap_or(i64::MAX);
                        let age = now - capture;
                        if age > cfg.stale_us {
                            drop_reason = Some(DropReason::Stale);
                        } else if -age > cfg.future_us {
                            drop_reason = Some(DropReason::Future);
                        } else {
                            u.latency_us = ewma(u.latency_us, age as f64);
                            result = Outcome::View(ViewFrame {
                                unit: h.unit,
                                epoch: h.epoch,
                                seq: h.seq,
                                capture_us: capture,
                                arrival_us: now,
                                skeletons: s,
                                intrinsics: u.hello.map(|h| h.intrinsics),
                            });
                        }
                    }
                }
                if drop_reason.is_some() {
                    u.dropped_time += 1;
                }
            }
        }
        // A unit we know nothing about (the host restarted, or the unit did): ask who it is.
        if u.hello.is_none()
            && u.hello_requested_us
                .is_none_or(|t| now_us.saturating_sub(t) >= cfg.hello_retry_us)
        {
            u.hello_requested_us = Some(now_us);
            if let Some(o) = seal_downlink(u, &Downlink::HelloRequest, from) {
                out.push(o);
            }
        }
        // Answer promptly when a clock request is due (the first one especially).
        poll_unit(u, cfg, now_us, out);
        match drop_reason {
            Some(r) => self.drop(r),
            None => result,
        }
    }

    /// An authentic frame of an epoch this host closed at its restart: unless the unit has
    /// started a newer one since (then this is a late frame or a replay), it is asked to start
    /// one, at most once per `hello_retry_us`.
    fn ask_for_new_epoch(
        &mut self,
        datagram: &[u8],
        epoch: u32,
        from: SocketAddr,
        now_us: u64,
        out: &mut Vec<Outgoing>,
    ) {
        let Ok(h) = protocol::Header::parse(datagram) else {
            return;
        };
        let Some(u) = self.units.get_mut(&h.unit) else {
            return;
        };
        let due = u.epoch.is_none()
            && u.start_epoch_sent_us
                .is_none_or(|t| now_us.saturating_sub(t) >= self.cfg.hello_retry_us);
        if !due {
            return;
        }
        tracing::info!(
            unit = h.unit.0,
            epoch,
            "frame of an epoch closed by the host's restart: asking for a new epoch"
        );
        u.start_epoch_sent_us = Some(now_us);
        if let Some(o) = seal_downlink(u, &Downlink::StartEpoch, from) {
            out.push(o);
        }
    }

    /// Sends the clock requests that are due at host time `now_us`.
    pub fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>) {
        for u in self.units.values_mut() {
            poll_unit(u, &self.cfg, now_us, out);
        }
    }
}

fn seal_downlink(u: &mut UnitState, msg: &Downlink, to: SocketAddr) -> Option<Outgoing> {
    match u.sealer.seal_to_vec(msg) {
        Ok(bytes) => Some(Outgoing { to, bytes }),
        Err(e) => {
            tracing::error!(unit = u.unit.0, "cannot seal a downlink frame: {e}");
            None
        }
    }
}

fn poll_unit(u: &mut UnitState, cfg: &IngestConfig, now_us: u64, out: &mut Vec<Outgoing>) {
    let (Some(addr), Some(seen)) = (u.addr, u.last_seen_us) else {
        return;
    };
    if now_us.saturating_sub(seen) > cfg.silent_us || u.next_sync_us == 0 || now_us < u.next_sync_us
    {
        return;
    }
    let msg = Downlink::TimeRequest(TimeRequest { origin_us: now_us });
    if let Some(o) = seal_downlink(u, &msg, addr) {
        out.push(o);
        // Unanswered requests are forgotten after a few more, so a lost response costs nothing.
        if u.outstanding.len() >= 8 {
            u.outstanding.pop_front();
        }
        u.outstanding.push_back(now_us);
    }
    let every = if u.fast_left > 0 {
        u.fast_left -= 1;
        cfg.time_sync_fast_us
    } else {
        cfg.time_sync_every_us
    };
    u.next_sync_us = now_us + every.max(1);
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{open, SinglePeer, Status, TimeResponse};

    fn key(b: u8) -> UnitKey {
        UnitKey::from_bytes([b; 32])
    }

    fn addr() -> SocketAddr {
        "10.0.0.7:7000".parse().unwrap()
    }

    #[test]
    fn counts_every_kind_of_bad_datagram() {
        let keys = BTreeMap::from([(UnitId(7), key(7))]);
        let mut ing = Ingest::new(&keys, 1, IngestConfig::default());
        let mut out = Vec::new();
        let mut good = Sealer::<Uplink>::new(key(7), UnitId(7), 3);
        let mut stranger = Sealer::<Uplink>::new(key(9), UnitId(9), 3);
        let mut forger = Sealer::<Uplink>::new(key(1), UnitId(7), 3);
        let status = Uplink::Status(Status {
            fps_centi_hz: 3000,
            frames_captured: 100,
            frames_dropped: 5,
            sensor: SensorState::STREAMING,
            uptime_s: 4,
            temperature_decidegc: Some(451),
        });
        let ok = good.seal_to_vec(&status).unwrap();
        assert!(matches!(
            ing.handle(&ok, addr(), 10, &mut out),
            Outcome::Control(UnitId(7))
        ));
        assert_eq!(
            ing.handle(&ok, addr(), 11, &mut out),
            Outcome::Dropped(DropReason::Replay)
        );
        let f = stranger.seal_to_vec(&status).unwrap();
        assert_eq!(
            ing.handle(&f, addr(), 12, &mut out),
            Outcome::Dropped(DropReason::UnknownUnit)
        );
        let f = forger.seal_to_vec(&status).unwrap();
        assert_eq!(
            ing.handle(&f, addr(), 13, &mut out),
            Outcome::Dropped(DropReason::BadTag)
        );
        let mut flipped = good.seal_to_vec(&status).unwrap();
        let last = flipped.len() - 1;
        flipped[last] ^= 1;
        assert_eq!(
            ing.handle(&flipped, addr(), 14, &mut out),
            Outcome::Dropped(DropReason::BadTag)
        );
        assert_eq!(
            ing.handle(b"garbage", addr(), 15, &mut out),
            Outcome::Dropped(DropReason::Truncated)
        );
        assert_eq!(
            ing.handle(&[0u8; 40], addr(), 16, &mut out),
            Outcome::Dropped(DropReason::BadMagic)
        );
        assert_eq!(
            ing.handle(&[0xC7; 600], addr(), 17, &mut out),
            Outcome::Dropped(DropReason::UnsupportedVersion)
        );
        // Authentic but undecodable: a payload of an unknown message kind.
        let h = protocol::Header {
            version: protocol::VERSION,
            unit: UnitId(7),
            epoch: 3,
            seq: 100,
        };
        let mut buf = [0u8; 64];
        let n = protocol::seal_payload(&key(7), Direction::Uplink, &h, &[9], &mut buf).unwrap();
        assert_eq!(
            ing.handle(&buf[..n], addr(), 18, &mut out),
            Outcome::Dropped(DropReason::Malformed)
        );
        // A skeleton frame before any clock sample.
        let sk = Uplink::Skeletons(Skeletons {
            capture_us: 5,
            latency_us: 1000,
            people: heapless::Vec::new(),
        });
        let f = good.seal_to_vec(&sk).unwrap();
        assert_eq!(
            ing.handle(&f, addr(), 19, &mut out),
            Outcome::Dropped(DropReason::Unsynced)
        );

        let d = ing.drops();
        for (r, n) in [
            (DropReason::Replay, 1),
            (DropReason::UnknownUnit, 1),
            (DropReason::BadTag, 2),
            (DropReason::Truncated, 1),
            (DropReason::BadMagic, 1),
            (DropReason::UnsupportedVersion, 1),
            (DropReason::Malformed, 1),
            (DropReason::Unsynced, 1),
        ] {
            assert_eq!(d.get(r), n, "{}", r.name());
        }
        assert_eq!(d.total(), 9);
        assert_eq!(ing.unknown_units().get(&UnitId(9)), Some(&1));
        let hl = ing.unit_health(UnitId(7)).unwrap();
        assert_eq!(hl.sensor, SensorState::STREAMING);
        assert!((hl.loss_unit - 0.05).abs() < 1e-9);
        assert_eq!(hl.temperature_c, Some(45.1));
        // Accepted: seq 0 (status) and seq 2 (skeletons); seq 1 was the corrupted copy.
        assert_eq!(hl.received, 2);
        assert!(
            (hl.loss_network - 1.0 / 3.0).abs() < 1e-9,
            "{}",
            hl.loss_network
        );
    }

    #[test]
    fn asks_for_hello_and_clock_and_uses_the_answer() {
        let keys = BTreeMap::from([(UnitId(7), key(7))]);
        let mut ing = Ingest::new(&keys, 42, IngestConfig::default());
        let mut unit = Sealer::<Uplink>::new(key(7), UnitId(7), 3);
        let mut downlink = SinglePeer {
            unit: UnitId(7),
            peer: Peer::new(&key(7), Direction::Downlink),
        };
        let mut out = Vec::new();
        let status = Uplink::Status(Status {
            fps_centi_hz: 0,
            frames_captured: 0,
            frames_dropped: 0,
            sensor: SensorState::STARTING,
            uptime_s: 0,
            temperature_decidegc: None,
        });
        let host0 = 5_000_000u64;
        ing.handle(&unit.seal_to_vec(&status).unwrap(), addr(), host0, &mut out);
        let msgs: Vec<Downlink> = out
            .iter()
            .map(|o| {
                assert_eq!(o.to, addr());
                open_frame::<Downlink, _>(&mut downlink, &o.bytes)
                    .unwrap()
                    .message
            })
            .collect();
        assert_eq!(msgs[0], Downlink::HelloRequest);
        let Downlink::TimeRequest(req) = msgs[1] else {
            panic!("expected a time request, got {msgs:?}");
        };
        assert_eq!(req.origin_us, host0);
        // Downlink frames carry the host epoch.
        let hdr = open::<Downlink>(&key(7), &out[1].bytes).unwrap().header;
        assert_eq!(hdr.epoch, 42);
        // The unit is 200 ms ahead; 2 ms each way.
        let resp = Uplink::TimeResponse(TimeResponse {
            origin_us: req.origin_us,
            receive_us: host0 + 2_000 + 200_000,
            transmit_us: host0 + 2_100 + 200_000,
        });
        out.clear();
        let o = ing.handle(
            &unit.seal_to_vec(&resp).unwrap(),
            addr(),
            host0 + 4_100,
            &mut out,
        );
        assert_eq!(o, Outcome::Control(UnitId(7)));
        // An unsolicited response is refused.
        let o = ing.handle(
            &unit.seal_to_vec(&resp).unwrap(),
            addr(),
            host0 + 5_000,
            &mut out,
        );
        assert_eq!(o, Outcome::Dropped(DropReason::BadTimeResponse));
        let off = ing.unit_health(UnitId(7)).unwrap().clock_offset_us.unwrap();
        assert!((off - 200_000.0).abs() < 1.0, "{off}");
        // A frame captured 10 ms ago on the unit clock lands 10 ms ago on the host clock.
        let now = host0 + 100_000;
        let sk = Uplink::Skeletons(Skeletons {
            capture_us: now - 10_000 + 200_000,
            latency_us: 3_000,
            people: heapless::Vec::new(),
        });
        let Outcome::View(v) = ing.handle(&unit.seal_to_vec(&sk).unwrap(), addr(), now, &mut out)
        else {
            panic!("expected a view");
        };
        assert!(
            (v.capture_us - (now as i64 - 10_000)).abs() <= 1,
            "{}",
            v.capture_us
        );
        // Stale and future frames are dropped and counted.
        let old = Uplink::Skeletons(Skeletons {
            capture_us: now - 2_000_000 + 200_000,
            latency_us: 0,
            people: heapless::Vec::new(),
        });
        let o = ing.handle(&unit.seal_to_vec(&old).unwrap(), addr(), now, &mut out);
        assert_eq!(o, Outcome::Dropped(DropReason::Stale));
        let fut = Uplink::Skeletons(Skeletons {
            capture_us: now + 1_000_000 + 200_000,
            latency_us: 0,
            people: heapless::Vec::new(),
        });
        let o = ing.handle(&unit.seal_to_vec(&fut).unwrap(), addr(), now, &mut out);
        assert_eq!(o, Outcome::Dropped(DropReason::Future));
        assert_eq!(ing.unit_health(UnitId(7)).unwrap().dropped_time, 2);
        // A reboot (new epoch) forgets the clock.
        let mut rebooted = Sealer::<Uplink>::new(key(7), UnitId(7), 4);
        ing.handle(
            &rebooted.seal_to_vec(&status).unwrap(),
            addr(),
            now + 1,
            &mut out,
        );
        assert!(!ing.clock(UnitId(7)).unwrap().is_synced());
    }
}
