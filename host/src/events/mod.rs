//! Events: what staff act on, derived from the fused tracks and nothing else.
//!
//! ```text
//! FusedUpdate (tracks + lifecycle changes) -> Events::update -> [Event]
//!                                               |- zones:    entry, exit, dwell, occupancy
//!                                               |- lines:    count-line crossings, in / out
//!                                               |- fall:     rapid drop to the floor, then still
//!                                               '- bed_exit: lying in bed -> edge -> standing
//! ```
//!
//! This module owns the per-track history the detectors share (head and torso height and
//! floor position over the last seconds, which is also the evidence an event carries), the
//! [`Event`] type and its id sequence. Each detector owns its own state in its own module. The
//! engine is sans-I/O and deterministic: the same updates give the same events, so a replayed
//! recording reproduces them.
//!
//! Only confirmed tracks raise events (a tentative track may be noise). Every event is
//! debounced: a state must hold for a while (site-file thresholds) before it is reported, and
//! each episode is reported once.

pub mod bed_exit;
pub mod fall;
pub mod lines;
pub mod zones;

use std::collections::{BTreeMap, VecDeque};

use protocol::Joint;
use serde::{Deserialize, Serialize};

use crate::fusion::{FusedUpdate, Lifecycle, TrackId, TrackSnapshot, TrackState};
use crate::liveness::{UnitChange, UnitSignal};
use crate::site::{BedExitLevel, Site};

/// One event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Sequence number, from 1, unique for the life of the engine.
    pub id: u64,
    /// Host time at which the event was decided, us (a capture time of the frame that
    /// settled it, so it does not depend on when the host got round to it).
    pub time_us: i64,
    /// The person (`None` for a unit's event).
    pub track: Option<TrackId>,
    /// The unit, for a unit's event (`unit_offline`, `sensor_fault`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<u16>,
    /// The zone concerned, if any.
    pub zone: Option<String>,
    /// What happened, with its own numbers.
    #[serde(flatten)]
    pub kind: EventKind,
    /// The track's recent history that led to it (head height, torso height, floor
    /// position), oldest first, about 10 samples a second.
    pub evidence: Vec<TraceSample>,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// The person entered the zone (stayed inside for the debounce time).
    ZoneEntered {
        /// When they first crossed into it, us.
        entered_us: i64,
        /// People in the zone after the entry.
        occupancy: u32,
    },
    /// The person left the zone, or their track ended while in it.
    ZoneExited {
        /// When they entered, us.
        entered_us: i64,
        /// When they left (for a lost track: when it was last seen), us.
        exited_us: i64,
        /// Time spent inside, seconds.
        dwell_s: f64,
        /// People in the zone after the exit.
        occupancy: u32,
        /// Why.
        reason: ExitReason,
    },
    /// The person has been in the zone longer than its `dwell_alert_s`.
    DwellExceeded {
        /// When they entered, us.
        entered_us: i64,
        /// Time inside so far, seconds.
        dwell_s: f64,
        /// The zone's limit, seconds.
        limit_s: f64,
    },
    /// More people in the zone than its `max_occupancy` (the event's track is the one whose
    /// entry made it so). Raised again only after the count has come back down.
    OccupancyExceeded {
        /// People in the zone.
        occupancy: u32,
        /// The zone's limit.
        max: u32,
        /// Everyone inside, in id order.
        occupants: Vec<TrackId>,
    },
    /// The person crossed the zone's count line.
    LineCrossed {
        /// Which way.
        direction: Direction,
        /// When, interpolated between the two positions either side, us.
        crossed_us: i64,
        /// Where on the floor, m.
        point: [f64; 2],
        /// Crossings inwards so far on this line.
        count_in: u64,
        /// Crossings outwards so far on this line.
        count_out: u64,
    },
    /// A fall: a rapid drop of head and torso to the floor, then lying still.
    Fall {
        /// When the head went below the "down" height, us.
        impact_us: i64,
        /// How far the head dropped, m.
        drop_m: f64,
        /// Peak downward speed of the head, m/s.
        peak_speed_m_s: f64,
        /// Head height now, m.
        head_m: f64,
        /// Where the person lies, floor m.
        position: [f64; 2],
    },
    /// A person who fell is up again (head back above the recovery height).
    FallCleared {
        /// The fall event this ends.
        fall_event: u64,
        /// Time spent down, seconds.
        down_s: f64,
    },
    /// A bed exit reached the bed zone's reporting level.
    BedExit {
        /// The zone's level.
        level: BedExitLevel,
        /// The furthest stage reached when it was raised.
        stage: BedStage,
        /// Every stage reached in this exit, with when, oldest first.
        stages: Vec<(BedStage, i64)>,
    },
    /// A unit has sent nothing for a while (dead board, cable, crashed process, network):
    /// nobody under it is watched.
    UnitOffline {
        /// Host time of its last accepted frame, us (`None`: never heard from since the host
        /// started).
        last_seen_us: Option<u64>,
    },
    /// An offline unit is heard from again.
    UnitOnline {
        /// Its last frame before the silence, us.
        silent_since_us: Option<u64>,
    },
    /// A unit reports its depth sensor disconnected, stalled or failing.
    SensorFault {
        /// The sensor state it reports (`disconnected`, `stalled`, `fault`, ...).
        sensor: String,
    },
    /// The unit's sensor streams again.
    SensorRecovered,
    /// A unit started a new boot epoch (a reboot or a restart of its program).
    UnitRebooted {
        /// The new epoch.
        epoch: u32,
        /// The one before.
        previous: u32,
    },
}

impl EventKind {
    /// Every kind's [`EventKind::name`].
    pub const NAMES: [&'static str; 13] = [
        "zone_entered",
        "zone_exited",
        "dwell_exceeded",
        "occupancy_exceeded",
        "line_crossed",
        "fall",
        "fall_cleared",
        "bed_exit",
        "unit_offline",
        "unit_online",
        "sensor_fault",
        "sensor_recovered",
        "unit_rebooted",
    ];

    /// Short snake-case name, as in the JSON.
    pub const fn name(&self) -> &'static str {
        match self {
            EventKind::ZoneEntered { .. } => "zone_entered",
            EventKind::ZoneExited { .. } => "zone_exited",
            EventKind::DwellExceeded { .. } => "dwell_exceeded",
            EventKind::OccupancyExceeded { .. } => "occupancy_exceeded",
            EventKind::LineCrossed { .. } => "line_crossed",
            EventKind::Fall { .. } => "fall",
            EventKind::FallCleared { .. } => "fall_cleared",
            EventKind::BedExit { .. } => "bed_exit",
            EventKind::UnitOffline { .. } => "unit_offline",
            EventKind::UnitOnline { .. } => "unit_online",
            EventKind::SensorFault { .. } => "sensor_fault",
            EventKind::SensorRecovered => "sensor_recovered",
            EventKind::UnitRebooted { .. } => "unit_rebooted",
        }
    }
}

/// Why a person left a zone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExitReason {
    /// They walked out.
    Left,
    /// Their track was deleted (not seen for a long time).
    TrackEnded,
    /// Their track turned out to duplicate another one and was merged into it.
    Merged,
}

/// Direction of a count-line crossing: from the left of the line (seen along its direction,
/// from above) to its right is `In`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Left to right.
    In,
    /// Right to left.
    Out,
}

/// Stages of a bed exit, in the order they happen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BedStage {
    /// Part of the body past the bed's outline.
    Movement,
    /// Sitting up at the edge, legs over it.
    Rising,
    /// Standing beside the bed, or gone from it.
    OutOfBed,
}

impl BedStage {
    /// The stage a bed zone's level reports at.
    pub const fn of_level(level: BedExitLevel) -> BedStage {
        match level {
            BedExitLevel::AnyMovement => BedStage::Movement,
            BedExitLevel::Rising => BedStage::Rising,
            BedExitLevel::OutOfBed => BedStage::OutOfBed,
        }
    }
}

/// One point of a track's history.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TraceSample {
    /// Host time, us.
    pub t_us: i64,
    /// Head height above the floor, m.
    pub head_m: f64,
    /// Torso height above the floor, m.
    pub torso_m: f64,
    /// Floor position (mean of the body-core joints), m.
    pub floor: [f64; 2],
}

impl TraceSample {
    fn of(t: &TrackSnapshot) -> TraceSample {
        TraceSample {
            t_us: t.time_us,
            head_m: t.joints[Joint::Head.index()][2],
            torso_m: t.joints[Joint::Torso.index()][2],
            floor: t.floor_position(),
        }
    }
}

/// A lost track hands over to a younger one that began at most this long before or after it
/// was last seen, us ...
const TAKE_OVER_WITHIN_US: i64 = 2_000_000;
/// ... within this distance on the floor, m.
const TAKE_OVER_M: f64 = 1.0;

/// How much history is kept per track, us (the longest detector window plus evidence).
const HISTORY_US: i64 = 15_000_000;

/// One track's recent samples, oldest first, one per update.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct History {
    samples: VecDeque<TraceSample>,
}

impl History {
    fn push(&mut self, s: TraceSample) {
        // Updates from several views can carry the same or (after a late view) no newer time;
        // keep the history in time order.
        if self.samples.back().is_some_and(|b| b.t_us > s.t_us) {
            return;
        }
        self.samples.push_back(s);
        self.trim();
    }

    /// Drops the samples more than [`HISTORY_US`] older than the newest.
    fn trim(&mut self) {
        let Some(newest) = self.samples.back().map(|b| b.t_us) else {
            return;
        };
        while self
            .samples
            .front()
            .is_some_and(|f| newest - f.t_us > HISTORY_US)
        {
            self.samples.pop_front();
        }
    }

    /// The newest sample.
    pub fn last(&self) -> Option<&TraceSample> {
        self.samples.back()
    }

    /// The oldest sample.
    pub fn first(&self) -> Option<&TraceSample> {
        self.samples.front()
    }

    /// This history continues `older` (the same person's earlier track): its samples from
    /// before this one's first go in front.
    fn follow(&mut self, older: &History) {
        let from = self.samples.front().map_or(i64::MAX, |f| f.t_us);
        for s in older.samples.iter().rev().filter(|s| s.t_us < from) {
            self.samples.push_front(*s);
        }
        self.trim();
    }

    /// Samples at or after `from_us`, oldest first.
    pub fn since(&self, from_us: i64) -> impl DoubleEndedIterator<Item = &TraceSample> + '_ {
        let start = self.samples.partition_point(|s| s.t_us < from_us);
        self.samples.range(start..)
    }

    /// Whether the history reaches back to `from_us`.
    pub fn covers(&self, from_us: i64) -> bool {
        self.samples.front().is_some_and(|f| f.t_us <= from_us)
    }

    /// The history from `from_us` on, thinned to about one sample per 100 ms: the evidence
    /// attached to an event.
    pub fn evidence(&self, from_us: i64) -> Vec<TraceSample> {
        let mut out: Vec<TraceSample> = Vec::new();
        for s in self.since(from_us) {
            if out.last().is_none_or(|l| s.t_us - l.t_us >= 90_000) {
                out.push(*s);
            }
        }
        if let (Some(l), Some(last)) = (out.last(), self.last()) {
            if l.t_us != last.t_us {
                out.push(*last);
            }
        }
        out
    }
}

/// Where detectors put the events they raise; hands out ids in order.
#[derive(Debug)]
pub struct Sink {
    next_id: u64,
    out: Vec<Event>,
}

impl Sink {
    /// Raises an event; returns its id.
    pub fn emit(
        &mut self,
        time_us: i64,
        track: TrackId,
        zone: Option<&str>,
        kind: EventKind,
        evidence: Vec<TraceSample>,
    ) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        self.out.push(Event {
            id,
            time_us,
            track: Some(track),
            unit: None,
            zone: zone.map(str::to_string),
            kind,
            evidence,
        });
        id
    }
}

/// Why a track's state is being dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Forget {
    /// Deleted at host time `at_us`.
    Deleted {
        /// When.
        at_us: i64,
    },
    /// Merged into `into` at host time `at_us`.
    Merged {
        /// The surviving track.
        into: TrackId,
        /// When.
        at_us: i64,
    },
}

/// What the event engine knows about the tracks, saved so a restarted host carries on:
/// histories, zone and bed occupants, falls under way, count lines, the next event id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventsState {
    histories: BTreeMap<TrackId, History>,
    zones: zones::ZonesState,
    lines: lines::LinesState,
    falls: fall::FallsState,
    beds: bed_exit::BedsState,
    next_id: u64,
}

/// The event engine of one site.
#[derive(Debug)]
pub struct Events {
    histories: BTreeMap<TrackId, History>,
    zones: zones::Zones,
    lines: lines::Lines,
    falls: fall::Falls,
    beds: bed_exit::Beds,
    sink: Sink,
}

impl Events {
    /// An engine for the zones, rules and thresholds of `site`.
    pub fn new(site: &Site) -> Self {
        Events {
            histories: BTreeMap::new(),
            zones: zones::Zones::new(site),
            lines: lines::Lines::new(site),
            falls: fall::Falls::new(site),
            beds: bed_exit::Beds::new(site),
            sink: Sink {
                next_id: 1,
                out: Vec::new(),
            },
        }
    }

    /// What to save.
    pub fn state(&self) -> EventsState {
        EventsState {
            histories: self.histories.clone(),
            zones: self.zones.state(),
            lines: self.lines.state(),
            falls: self.falls.state(),
            beds: self.beds.state(),
            next_id: self.sink.next_id,
        }
    }

    /// Resumes from `state` (this engine's site decides which zones and beds exist).
    pub fn restore(&mut self, state: EventsState) {
        self.histories = state.histories;
        self.zones.restore(state.zones);
        self.lines.restore(state.lines);
        self.falls.restore(state.falls);
        self.beds.restore(state.beds);
        self.sink.next_id = self.sink.next_id.max(state.next_id);
    }

    /// Takes the zones, rules and thresholds of `site` (a reloaded site file) without losing
    /// what is under way: track histories, who is in which zone and bed, falls in progress.
    pub fn reload(&mut self, site: &Site) {
        self.zones.reload(site);
        self.lines.reload(site);
        self.falls.reload(site);
        self.beds.reload(site);
    }

    /// The event of a change in a unit's liveness.
    pub fn unit(&mut self, s: &UnitSignal) -> Event {
        let kind = match s.change {
            UnitChange::Offline { last_seen_us } => EventKind::UnitOffline { last_seen_us },
            UnitChange::Online { silent_since_us } => EventKind::UnitOnline { silent_since_us },
            UnitChange::SensorFault { state } => EventKind::SensorFault {
                sensor: protocol::SensorState(state).name().to_string(),
            },
            UnitChange::SensorRecovered => EventKind::SensorRecovered,
            UnitChange::Rebooted { epoch, previous } => EventKind::UnitRebooted { epoch, previous },
        };
        let id = self.sink.next_id;
        self.sink.next_id += 1;
        Event {
            id,
            time_us: s.time_us,
            track: None,
            unit: Some(s.unit),
            zone: None,
            kind,
            evidence: Vec::new(),
        }
    }

    /// The events one fused update raises, in order.
    pub fn update(&mut self, u: &FusedUpdate) -> Vec<Event> {
        for t in &u.tracks {
            if t.state != TrackState::Confirmed {
                continue;
            }
            let h = self.histories.entry(t.id).or_default();
            h.push(TraceSample::of(t));
            self.zones.observe(t, h, &mut self.sink);
            self.lines.observe(t, h, &mut self.sink);
            self.falls.observe(t, h, &mut self.sink);
            self.beds.observe(t, h, &mut self.sink);
        }
        for c in &u.changes {
            let (id, why) = match *c {
                Lifecycle::Lost(id) => {
                    self.hand_over(id);
                    continue;
                }
                Lifecycle::Deleted(id) => (id, Forget::Deleted { at_us: u.time_us }),
                Lifecycle::Merged { from, into } => {
                    // The survivor is the same person: a fall the merged track saw goes on.
                    let head_m = self
                        .histories
                        .get(&into)
                        .and_then(|h| h.last())
                        .map_or(f64::INFINITY, |s| s.head_m);
                    self.falls.take_over(from, into, head_m);
                    (
                        from,
                        Forget::Merged {
                            into,
                            at_us: u.time_us,
                        },
                    )
                }
                _ => continue,
            };
            let h = self.histories.remove(&id).unwrap_or_default();
            self.zones.forget(id, why, &h, &mut self.sink);
            self.lines.forget(id);
            self.falls.forget(id);
            self.beds.forget(id, why);
        }
        std::mem::take(&mut self.sink.out)
    }

    /// A track lost where a younger one began around the moment it was last seen (within
    /// [`TAKE_OVER_WITHIN_US`] and [`TAKE_OVER_M`]) was that person: tracking broke, as it does
    /// when a body changes shape fast (a fall). The younger track takes the lost one's earlier
    /// history, and its fall if the younger one is down too, so a fall seen half by each track
    /// still raises its alarm. A track that lives on (a fragment began beside it) hands
    /// nothing over.
    fn hand_over(&mut self, lost: TrackId) {
        let Some(last) = self.histories.get(&lost).and_then(|h| h.last().copied()) else {
            return;
        };
        let to = self
            .histories
            .iter()
            .filter(|(id, _)| **id > lost)
            .filter_map(|(id, h)| {
                let first = h.first()?;
                let gap = (first.t_us - last.t_us).abs();
                let d = (last.floor[0] - first.floor[0]).hypot(last.floor[1] - first.floor[1]);
                (gap <= TAKE_OVER_WITHIN_US && d <= TAKE_OVER_M).then_some((*id, d))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(id, _)| id);
        let Some(to) = to else {
            return;
        };
        let older = self.histories[&lost].clone();
        let Some(h) = self.histories.get_mut(&to) else {
            return;
        };
        h.follow(&older);
        let head_m = h.last().map_or(f64::INFINITY, |s| s.head_m);
        self.falls.take_over(lost, to, head_m);
    }

    /// Crossings so far of each count line: (zone name, in, out), in file order.
    pub fn line_counts(&self) -> Vec<(String, u64, u64)> {
        self.lines.counts()
    }

    /// People in each zone now: (zone name, track ids), in file order.
    pub fn occupancy(&self) -> Vec<(String, Vec<TrackId>)> {
        self.zones.occupancy()
    }
}

/// Seconds between two host times in us.
pub(crate) fn secs(from_us: i64, to_us: i64) -> f64 {
    (to_us - from_us) as f64 / 1e6
}

/// Seconds to us.
pub(crate) fn us(s: f64) -> i64 {
    (s * 1e6).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_us: i64, head_m: f64) -> TraceSample {
        TraceSample {
            t_us,
            head_m,
            torso_m: head_m / 2.0,
            floor: [0.0, 0.0],
        }
    }

    #[test]
    fn history_is_time_ordered_bounded_and_thinned() {
        let mut h = History::default();
        let last = 599 * 33_333;
        for i in 0..600 {
            h.push(sample(i * 33_333, 1.6));
        }
        // An out-of-order (older) sample is ignored.
        h.push(sample(0, 0.0));
        assert_eq!(h.last().unwrap().t_us, last);
        // 20 s pushed, the last 15 s kept.
        assert!(h.covers(last - HISTORY_US + 33_333));
        assert!(!h.covers(last - HISTORY_US - 33_333));
        let e = h.evidence(last - 1_000_000);
        // 30 samples a second thinned to 10 a second (every third), plus the newest.
        assert!((10..=12).contains(&e.len()), "{}", e.len());
        assert_eq!(e.last().unwrap().t_us, last);
        assert!(e.windows(2).all(|w| w[1].t_us - w[0].t_us >= 33_333));
    }

    /// A confirmed track standing at floor point `p` at time `t_us`.
    fn at(id: TrackId, t_us: i64, p: [f64; 2]) -> FusedUpdate {
        let mut joints = [[p[0], p[1], 1.0]; protocol::JOINT_COUNT];
        joints[Joint::Head.index()][2] = 1.62;
        FusedUpdate {
            time_us: t_us,
            unit: None,
            tracks: vec![TrackSnapshot {
                id,
                state: TrackState::Confirmed,
                time_us: t_us,
                joints,
                sigma_m: [0.02; protocol::JOINT_COUNT],
                observed: protocol::VisibilityMask::ALL,
                velocity: [0.0; 3],
                units: Vec::new(),
                hits: 10,
            }],
            changes: Vec::new(),
        }
    }

    fn test_site() -> Site {
        let text = include_str!("../../examples/site.toml");
        Site::parse(text, std::path::Path::new("site.toml")).unwrap()
    }

    #[test]
    fn swaying_on_a_boundary_or_a_count_line_raises_nothing() {
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        // The example's door zone is x 8..9, y 3..4 with its count line along y = 3.5. A
        // person stands right on the line, swaying 10 cm either side of it (inside the
        // hysteresis), and steps over the zone's lower edge (y = 3.0) for 0.3 s at a time
        // (inside the debounce).
        for i in 0..300i64 {
            let t = i * 33_333;
            let sway = if i % 2 == 0 { 0.1 } else { -0.1 };
            out.extend(ev.update(&at(1, t, [8.5, 3.5 + sway])));
        }
        let names: Vec<&str> = out.iter().map(|e| e.kind.name()).collect();
        assert_eq!(names, ["zone_entered"], "{out:#?}");
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        for i in 0..300i64 {
            let t = i * 33_333;
            // 9 frames of every 30 below the edge.
            let y = if i % 30 < 9 { 2.9 } else { 3.1 };
            out.extend(ev.update(&at(1, t, [8.5, y])));
        }
        let names: Vec<&str> = out.iter().map(|e| e.kind.name()).collect();
        assert_eq!(names, ["zone_entered"], "{out:#?}");
        assert_eq!(ev.occupancy()[2], ("door".to_string(), vec![1]));
        assert_eq!(ev.line_counts(), [("door".to_string(), 0, 0)]);
    }

    #[test]
    fn a_deleted_track_leaves_its_zones_as_of_when_last_seen() {
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        for i in 0..60i64 {
            out.extend(ev.update(&at(5, i * 33_333, [4.0, 2.0])));
        }
        let last_seen = 59 * 33_333;
        out.extend(ev.update(&FusedUpdate {
            time_us: last_seen + 8_000_000,
            changes: vec![Lifecycle::Lost(5), Lifecycle::Deleted(5)],
            ..FusedUpdate::default()
        }));
        let exit = out.last().unwrap();
        let EventKind::ZoneExited {
            exited_us,
            reason,
            occupancy,
            ..
        } = exit.kind
        else {
            panic!("{out:#?}");
        };
        assert_eq!(exit.zone.as_deref(), Some("aisle"));
        assert_eq!(
            (exited_us, reason, occupancy),
            (last_seen, ExitReason::TrackEnded, 0)
        );
        assert!(ev.occupancy().iter().all(|(_, ids)| ids.is_empty()));
    }

    /// `at` with the head at `head_m` (and no joint above it).
    fn posed(id: TrackId, t_us: i64, p: [f64; 2], head_m: f64) -> FusedUpdate {
        let mut u = at(id, t_us, p);
        for j in &mut u.tracks[0].joints {
            j[2] = j[2].min(head_m);
        }
        u.tracks[0].joints[Joint::Head.index()][2] = head_m;
        u
    }

    fn bed_exits(out: &[Event]) -> Vec<TrackId> {
        out.iter()
            .filter(|e| e.kind.name() == "bed_exit")
            .filter_map(|e| e.track)
            .collect()
    }

    #[test]
    fn a_patient_whose_track_breaks_while_getting_up_still_raises_the_bed_exit() {
        // bed-1 of the example site is x 0.2..2.2, y 0.2..1.2. The patient lies in it for 3 s
        // (track 1), a visitor stands at its side (track 3); track 1 ends, and 0.5 s later a new
        // track (4) starts standing at the bed's edge and walks off.
        let lying = |ev: &mut Events, out: &mut Vec<Event>| {
            for i in 0..90i64 {
                let t = i * 33_333;
                out.extend(ev.update(&posed(1, t, [1.2, 0.7], 0.7)));
                out.extend(ev.update(&posed(3, t, [1.2, 1.4], 1.62)));
            }
        };
        let getting_up = |ev: &mut Events, out: &mut Vec<Event>, id: TrackId, start_us: i64| {
            for i in 0..45i64 {
                let t = start_us + i * 33_333;
                out.extend(ev.update(&posed(id, t, [1.2, 1.3 + 0.02 * i as f64], 1.62)));
                out.extend(ev.update(&posed(3, t, [1.2, 1.4], 1.62)));
            }
        };
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        lying(&mut ev, &mut out);
        getting_up(&mut ev, &mut out, 4, 3_500_000);
        assert_eq!(bed_exits(&out), [4], "{out:#?}");

        // The new track often starts before the occupant's is lost (here 0.1 s after its last
        // update, which its coasting state goes on reporting): it takes the bed over once the
        // occupant has been unseen long enough.
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        lying(&mut ev, &mut out);
        let last_us = 89 * 33_333;
        for i in 0..45i64 {
            let t = last_us + 100_000 + i * 33_333;
            if t < last_us + 600_000 {
                out.extend(ev.update(&posed(1, last_us, [1.2, 0.7], 0.7)));
            }
            out.extend(ev.update(&posed(4, t, [1.2, 1.3 + 0.02 * i as f64], 1.62)));
            out.extend(ev.update(&posed(3, t, [1.2, 1.4], 1.62)));
        }
        assert_eq!(bed_exits(&out), [4], "{out:#?}");

        // Without a new track the visitor at the bedside, tracked all along, never takes over.
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        lying(&mut ev, &mut out);
        for i in 0..90i64 {
            out.extend(ev.update(&posed(3, 3_000_000 + i * 33_333, [1.2, 1.3], 1.62)));
        }
        assert!(bed_exits(&out).is_empty(), "{out:#?}");

        // A new track long after the occupant vanished (8 s) is someone else.
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        lying(&mut ev, &mut out);
        getting_up(&mut ev, &mut out, 4, 11_000_000);
        assert!(bed_exits(&out).is_empty(), "{out:#?}");
    }

    #[test]
    fn tracks_that_swap_at_the_bedside_raise_no_bed_exit_and_the_bed_goes_with_the_patient() {
        // bed-1 of the example site is x 0.2..2.2, y 0.2..1.2. The patient lies in it 3 s
        // (track 1), a visitor stands 0.4 m from its side (track 3: out of bed, were they
        // its occupant). Then the tracks swap: track 1 has the visitor standing there, track 3
        // the patient lying in the bed.
        let swap = |ev: &mut Events, out: &mut Vec<Event>| {
            for i in 0..90i64 {
                let t = i * 33_333;
                out.extend(ev.update(&posed(1, t, [1.2, 0.7], 0.7)));
                out.extend(ev.update(&posed(3, t, [1.2, 1.6], 1.62)));
            }
            for i in 90..180i64 {
                let t = i * 33_333;
                out.extend(ev.update(&posed(1, t, [1.2, 1.6], 1.62)));
                out.extend(ev.update(&posed(3, t, [1.2, 0.7], 0.7)));
            }
        };
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        swap(&mut ev, &mut out);
        assert!(bed_exits(&out).is_empty(), "{out:#?}");
        // The patient, now track 3, gets up: that is the bed's exit.
        for i in 180..270i64 {
            let t = i * 33_333;
            let y = (0.7 + 0.02 * (i - 180) as f64).min(1.8);
            out.extend(ev.update(&posed(3, t, [1.2, y], 1.62)));
        }
        assert_eq!(bed_exits(&out), [3], "{out:#?}");

        // Out of bed at once with nobody left lying in it is an exit, raised after the
        // longer hold.
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        let mut raised_at = None;
        for i in 0..180i64 {
            let t = i * 33_333;
            let (p, head) = if i < 90 {
                ([1.2, 0.7], 0.7)
            } else {
                ([1.2, 1.7], 1.62)
            };
            let got = ev.update(&posed(1, t, p, head));
            if raised_at.is_none() && !bed_exits(&got).is_empty() {
                raised_at = Some(t);
            }
            out.extend(got);
        }
        assert_eq!(bed_exits(&out), [1], "{out:#?}");
        let up = 90 * 33_333;
        let at = raised_at.unwrap();
        assert!(
            (up + bed_exit::AT_ONCE_HOLD_US..up + bed_exit::AT_ONCE_HOLD_US + 200_000)
                .contains(&at),
            "raised at {at} us, out of bed at {up} us"
        );
    }

    #[test]
    fn one_fall_seen_as_two_tracks_raises_one_alarm_and_another_persons_fall_its_own() {
        // Standing 1 s, down in 0.3 s, then still: what a fall looks like to the detector.
        let fall = |ev: &mut Events, out: &mut Vec<Event>, id: TrackId, p: [f64; 2], from: i64| {
            for i in 0..120i64 {
                let s = i as f64 * 0.033_333;
                let head = if s < 1.0 {
                    1.7
                } else {
                    (1.7 - (s - 1.0) / 0.3 * 1.5).max(0.2)
                };
                out.extend(ev.update(&posed(id, from + i * 33_333, p, head)));
            }
        };
        let falls = |out: &[Event]| out.iter().filter(|e| e.kind.name() == "fall").count();
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        // One person in the aisle, seen as two tracks 0.4 m apart.
        fall(&mut ev, &mut out, 1, [4.0, 2.0], 0);
        fall(&mut ev, &mut out, 2, [4.3, 2.27], 10_000);
        assert_eq!(falls(&out), 1, "{out:#?}");
        // Someone else, 3 m away, falls too.
        fall(&mut ev, &mut out, 3, [7.0, 2.0], 20_000);
        assert_eq!(falls(&out), 2, "{out:#?}");
        // The same spot a minute later is a new fall.
        fall(&mut ev, &mut out, 4, [4.0, 2.0], 60_000_000);
        assert_eq!(falls(&out), 3, "{out:#?}");
    }

    #[test]
    fn a_tall_patient_sitting_on_the_edge_is_not_out_of_bed_until_standing() {
        // bed-1 (x 0.2..2.2, y 0.2..1.2) alarming at out-of-bed. The patient lies in it 3 s,
        // then sits on its edge with the head at 1.45 m (above `standing_head_above_m`) for
        // 5 s, the thighs level; then stands.
        let text = include_str!("../../examples/site.toml")
            .replace("bed_exit = \"rising\"", "bed_exit = \"out-of-bed\"");
        let site = Site::parse(&text, std::path::Path::new("site.toml")).unwrap();
        let body = |id: TrackId, t_us: i64, head: f64, hips: f64, knees: f64, y: f64| {
            let mut u = posed(id, t_us, [1.2, y], head);
            let j = &mut u.tracks[0].joints;
            for (jt, z) in [(Joint::RHip, hips), (Joint::LHip, hips)] {
                j[jt.index()][2] = z;
            }
            for jt in [Joint::RKnee, Joint::LKnee, Joint::RFoot, Joint::LFoot] {
                j[jt.index()] = [1.2, y + 0.4, if jt.index() < 13 { knees } else { 0.1 }];
            }
            u
        };
        let mut ev = Events::new(&site);
        let mut out = Vec::new();
        for i in 0..90i64 {
            out.extend(ev.update(&posed(1, i * 33_333, [1.2, 0.7], 0.7)));
        }
        for i in 90..240i64 {
            out.extend(ev.update(&body(1, i * 33_333, 1.45, 0.62, 0.50, 1.1)));
        }
        assert!(bed_exits(&out).is_empty(), "sitting: {out:#?}");
        for i in 240..270i64 {
            out.extend(ev.update(&body(1, i * 33_333, 1.62, 0.95, 0.52, 1.25)));
        }
        assert_eq!(bed_exits(&out), [1], "standing: {out:#?}");
    }

    #[test]
    fn a_fall_whose_track_breaks_on_the_way_down_still_raises_one_alarm() {
        // Track 1 stands 1 s and drops in 0.3 s; its last update is just after the drop, and
        // fusion calls it lost 0.6 s later. Track 2 begins `gap_us` after that last update
        // where it lay and lies still: the same person.
        let head = |s: f64| {
            if s < 1.0 {
                1.7
            } else {
                (1.7 - (s - 1.0) / 0.3 * 1.5).max(0.2)
            }
        };
        let run = |gap_us: i64, to: [f64; 2]| {
            let mut ev = Events::new(&test_site());
            let mut out = Vec::new();
            for i in 0..42i64 {
                out.extend(ev.update(&posed(1, i * 33_333, [4.0, 2.0], head(i as f64 / 30.0))));
            }
            let last = 41 * 33_333;
            let mut lost = false;
            for i in 0..150i64 {
                let t = last + gap_us + i * 33_333;
                let mut u = posed(2, t, to, 0.2);
                if !lost && t >= last + 600_000 {
                    u.changes.push(Lifecycle::Lost(1));
                    lost = true;
                }
                out.extend(ev.update(&u));
            }
            out.iter().filter(|e| e.kind.name() == "fall").count()
        };
        assert_eq!(run(400_000, [4.2, 2.1]), 1);
        // The new track begins one frame after the old one's last update.
        assert_eq!(run(33_333, [4.2, 2.1]), 1);
        // A track beginning far away, or long after, is someone else lying there.
        assert_eq!(run(400_000, [6.0, 2.0]), 0);
        assert_eq!(run(5_000_000, [4.2, 2.1]), 0);

        // A fragment (a seated patient's legs found as a person) beside a track that lives
        // on takes nothing over: no fall.
        let mut ev = Events::new(&test_site());
        let mut out = Vec::new();
        for i in 0..150i64 {
            out.extend(ev.update(&posed(1, i * 33_333, [4.0, 2.0], 1.3)));
            if i >= 40 {
                out.extend(ev.update(&posed(2, i * 33_333 + 1, [4.2, 2.1], 0.45)));
            }
        }
        assert_eq!(out.iter().filter(|e| e.kind.name() == "fall").count(), 0);
    }

    #[test]
    fn lying_down_on_an_exercise_mat_is_no_fall_but_a_fall_onto_it_is() {
        // The example site with its exercise mat uncommented: x 5.5..7.5, y 2.6..3.6.
        let text = include_str!("../../examples/site.toml").to_string()
            + "\n[[zone]]\nname = \"physio-mat\"\nkind = \"mat\"\n\
               polygon = [[5.5, 2.6], [7.5, 2.6], [7.5, 3.6], [5.5, 3.6]]\n\
               [zone.rules]\nfall_min_speed_m_s = 2.0\n";
        let site = Site::parse(&text, std::path::Path::new("site.toml")).unwrap();
        // The head from 1.7 m to 0.2 m with a cosine ease over `secs`, then still for 3 s.
        let down = |p: [f64; 2], secs: f64| {
            let mut ev = Events::new(&site);
            let mut out = Vec::new();
            for i in 0..150i64 {
                let s = i as f64 * 0.033_333 - 1.0;
                let u = (s / secs).clamp(0.0, 1.0);
                let head = 1.7 - 1.5 * (0.5 - 0.5 * (std::f64::consts::PI * u).cos());
                out.extend(ev.update(&posed(1, i * 33_333, p, head)));
            }
            out.iter().filter(|e| e.kind.name() == "fall").count()
        };
        // Down in 2 s: a peak of 1.18 m/s, past the site's 1.0 but short of the mat's 2.0.
        assert_eq!(down([6.5, 3.1], 2.0), 0, "lying down on the mat");
        assert_eq!(down([4.0, 3.1], 2.0), 1, "the same off the mat");
        // Down in 0.6 s (3.9 m/s at the peak) on the mat.
        assert_eq!(down([6.5, 3.1], 0.6), 1, "a fall onto the mat");
    }

    #[test]
    fn events_serialise_flat_with_their_kind() {
        let e = Event {
            id: 3,
            time_us: 5_000_000,
            track: Some(7),
            unit: None,
            zone: Some("door".into()),
            kind: EventKind::LineCrossed {
                direction: Direction::In,
                crossed_us: 4_900_000,
                point: [8.5, 3.5],
                count_in: 1,
                count_out: 0,
            },
            evidence: vec![sample(4_800_000, 1.6)],
        };
        let j = serde_json::to_value(&e).unwrap();
        assert_eq!(j["kind"], "line_crossed");
        assert_eq!(j["direction"], "in");
        assert_eq!(j["zone"], "door");
        assert_eq!(j["evidence"][0]["head_m"], 1.6);
        let back: Event = serde_json::from_value(j).unwrap();
        assert_eq!(back, e);
    }
}
