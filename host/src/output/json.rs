//! The JSON messages the host sends to other systems, and records to MCAP.
//!
//! Every message is one JSON object with a `"type"` field:
//!
//! - `"tracks"` ([`TracksMessage`]): the people now, sent periodically; one message may be
//!   split into `parts` datagrams, each a valid message with some of the tracks.
//! - `"event"` ([`EventMessage`]: an [`Event`] flattened in, with its wall-clock time and
//!   an id unique across host restarts): one event as it is raised, with its `"kind"`.
//! - `"update"` ([`UpdateMessage`]): what one fused view frame changed (the MCAP `/tracks`
//!   channel).
//! - `"site"` ([`SiteMessage`]): the floor plan (room, zones, units and the floor each one
//!   sees), for the dashboard.
//! - `"health"` ([`HealthMessage`]): ingest counters and every unit's health, for the
//!   dashboard and MQTT.
//!
//! Units: metres in the site's world frame (x, y on the floor, z up), host-clock
//! microseconds (`*_us`, since the host started), with the wall-clock time beside them in
//! events and tracks messages (`time`, RFC 3339 UTC). The field list of each type is in
//! `host/docs/outputs.md`.

use serde::{Deserialize, Serialize};

use crate::events::Event;
use crate::fusion::{FusedUpdate, Lifecycle, TrackSnapshot, TrackState};
use crate::service::HostClock;
use protocol::{VisibilityMask, JOINT_COUNT};

/// Life state of a track, as in [`TrackState`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum State {
    Tentative,
    Confirmed,
    Lost,
    Deleted,
}

impl From<TrackState> for State {
    fn from(s: TrackState) -> Self {
        match s {
            TrackState::Tentative => State::Tentative,
            TrackState::Confirmed => State::Confirmed,
            TrackState::Lost => State::Lost,
            TrackState::Deleted => State::Deleted,
        }
    }
}

impl From<State> for TrackState {
    fn from(s: State) -> Self {
        match s {
            State::Tentative => TrackState::Tentative,
            State::Confirmed => TrackState::Confirmed,
            State::Lost => TrackState::Lost,
            State::Deleted => TrackState::Deleted,
        }
    }
}

/// One tracked person.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackJson {
    /// Stable id (never reused while the host runs).
    pub id: u64,
    /// Life state.
    pub state: State,
    /// Host time of this state, us.
    pub time_us: i64,
    /// Floor position (mean of neck, shoulders, torso and hips), m.
    pub position: [f64; 2],
    /// Torso velocity, m/s.
    pub velocity: [f64; 3],
    /// The 15 joints, ITOP order (head, neck, shoulders R L, elbows R L, hands R L, torso,
    /// hips R L, knees R L, feet R L), world m.
    pub joints: [[f64; 3]; JOINT_COUNT],
    /// Per-joint standard deviation, m.
    pub sigma_m: [f64; JOINT_COUNT],
    /// Bit `j` set: joint `j` was seen by a unit recently (otherwise predicted).
    pub observed: u16,
    /// Units that saw the person in the last second.
    pub units: Vec<u16>,
    /// Updates so far.
    pub hits: u32,
}

impl From<&TrackSnapshot> for TrackJson {
    fn from(t: &TrackSnapshot) -> Self {
        TrackJson {
            id: t.id,
            state: t.state.into(),
            time_us: t.time_us,
            position: t.floor_position(),
            velocity: t.velocity,
            joints: t.joints,
            sigma_m: t.sigma_m,
            observed: t.observed.bits(),
            units: t.units.iter().map(|u| u.0).collect(),
            hits: t.hits,
        }
    }
}

impl TrackJson {
    /// The snapshot this was made from (the floor position is recomputed from the joints).
    pub fn to_snapshot(&self) -> TrackSnapshot {
        TrackSnapshot {
            id: self.id,
            state: self.state.into(),
            time_us: self.time_us,
            joints: self.joints,
            sigma_m: self.sigma_m,
            observed: VisibilityMask::from_bits(self.observed).unwrap_or(VisibilityMask::NONE),
            velocity: self.velocity,
            units: self.units.iter().map(|u| protocol::UnitId(*u)).collect(),
            hits: self.hits,
        }
    }

    /// The same with every length rounded to the millimetre (and speeds to mm/s): what the
    /// network stream sends, a third the size of full precision.
    pub fn rounded(&self) -> TrackJson {
        let mm = |x: f64| (x * 1000.0).round() / 1000.0;
        TrackJson {
            position: self.position.map(mm),
            velocity: self.velocity.map(mm),
            joints: self.joints.map(|j| j.map(mm)),
            sigma_m: self.sigma_m.map(mm),
            ..self.clone()
        }
    }
}

/// A lifecycle change, as in [`Lifecycle`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "change", rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum ChangeJson {
    Created { track: u64 },
    Confirmed { track: u64 },
    Lost { track: u64 },
    Recovered { track: u64 },
    Deleted { track: u64 },
    Merged { from: u64, into: u64 },
}

impl From<Lifecycle> for ChangeJson {
    fn from(c: Lifecycle) -> Self {
        match c {
            Lifecycle::Created(track) => ChangeJson::Created { track },
            Lifecycle::Confirmed(track) => ChangeJson::Confirmed { track },
            Lifecycle::Lost(track) => ChangeJson::Lost { track },
            Lifecycle::Recovered(track) => ChangeJson::Recovered { track },
            Lifecycle::Deleted(track) => ChangeJson::Deleted { track },
            Lifecycle::Merged { from, into } => ChangeJson::Merged { from, into },
        }
    }
}

impl From<ChangeJson> for Lifecycle {
    fn from(c: ChangeJson) -> Self {
        match c {
            ChangeJson::Created { track } => Lifecycle::Created(track),
            ChangeJson::Confirmed { track } => Lifecycle::Confirmed(track),
            ChangeJson::Lost { track } => Lifecycle::Lost(track),
            ChangeJson::Recovered { track } => Lifecycle::Recovered(track),
            ChangeJson::Deleted { track } => Lifecycle::Deleted(track),
            ChangeJson::Merged { from, into } => Lifecycle::Merged { from, into },
        }
    }
}

/// What one fused view frame (or lifecycle tick) changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateMessage {
    /// Capture time of the frame (or the tick's time), host us.
    pub time_us: i64,
    /// The unit whose frame it was; none for a tick.
    pub unit: Option<u16>,
    /// The tracks the frame updated, after the update.
    pub tracks: Vec<TrackJson>,
    /// Lifecycle changes, in order.
    pub changes: Vec<ChangeJson>,
}

impl From<&FusedUpdate> for UpdateMessage {
    fn from(u: &FusedUpdate) -> Self {
        UpdateMessage {
            time_us: u.time_us,
            unit: u.unit.map(|u| u.0),
            tracks: u.tracks.iter().map(TrackJson::from).collect(),
            changes: u.changes.iter().map(|c| ChangeJson::from(*c)).collect(),
        }
    }
}

/// The people now: the periodic message of the network stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TracksMessage {
    /// The site's name.
    pub site: String,
    /// Counts tracks messages from 0 (parts of one message share it).
    pub seq: u64,
    /// Host time of the message, us.
    pub time_us: i64,
    /// Wall-clock time of the message, Unix milliseconds.
    pub unix_ms: u64,
    /// The same as RFC 3339, UTC.
    pub time: String,
    /// This datagram's part, from 0 ...
    pub part: u32,
    /// ... of this many.
    pub parts: u32,
    /// Confirmed and lost tracks (lost ones are predicted, not seen), id order.
    pub tracks: Vec<TrackJson>,
}

/// One event as the outputs send it: the pipeline's event with what a receiver needs to
/// file it (when it happened on the wall clock, an id no other host run gives).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventMessage {
    /// Unique across host restarts and hosts: the run's id and the event's `id`
    /// ([`HostClock::event_uid`]); what receivers drop duplicates by.
    pub uid: String,
    /// Wall-clock time of `time_us`, RFC 3339 UTC.
    pub time: String,
    /// The event.
    #[serde(flatten)]
    pub event: Event,
}

impl EventMessage {
    /// `event` dated and named by `clock`.
    pub fn new(event: Event, clock: &HostClock) -> Self {
        EventMessage {
            uid: clock.event_uid(event.id),
            time: clock.rfc3339(event.time_us),
            event,
        }
    }
}

impl TracksMessage {
    /// The periodic message of `tracks` at host time `time_us`, dated by `clock`, as one
    /// part.
    pub fn at(
        site: &str,
        seq: u64,
        time_us: i64,
        clock: &HostClock,
        tracks: Vec<TrackJson>,
    ) -> Self {
        TracksMessage {
            site: site.to_string(),
            seq,
            time_us,
            unix_ms: clock.unix_ms(time_us),
            time: clock.rfc3339(time_us),
            part: 0,
            parts: 1,
            tracks,
        }
    }
}

/// A zone on the floor plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoneJson {
    /// Its name.
    pub name: String,
    /// What it is (`bed`, `door`, ...).
    pub kind: crate::site::ZoneKind,
    /// Floor polygon, m.
    pub polygon: Vec<[f64; 2]>,
    /// Its count line, if it has one, m.
    pub count_line: Option<[[f64; 2]; 2]>,
}

/// A unit on the floor plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitJson {
    /// Unit id.
    pub id: u16,
    /// The installer's name for it.
    pub name: String,
    /// Camera position, world m.
    pub position: [f64; 3],
    /// The floor it sees: its image outline cast onto the floor, cut at `max_range_m`, m.
    pub fov: Vec<[f64; 2]>,
    /// Range beyond which its joints are not trusted, m.
    pub max_range_m: f64,
    /// Whether `fov` comes from the unit's own intrinsics (its `Hello`) or a nominal Xtion.
    pub intrinsics_known: bool,
}

/// The floor plan: sent to every dashboard client first, and again when it changes (a
/// unit's intrinsics became known).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SiteMessage {
    /// The site's name.
    pub site: String,
    /// Room outline, m.
    pub outline: Vec<[f64; 2]>,
    /// Ceiling height, m.
    pub ceiling_m: f64,
    /// The zones.
    pub zones: Vec<ZoneJson>,
    /// The units.
    pub units: Vec<UnitJson>,
    /// The skeleton's bones as pairs of joint indices (ITOP order), to draw the joints.
    pub bones: Vec<[usize; 2]>,
}

/// One unit's health, as the host sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitHealthJson {
    /// Unit id.
    pub unit: u16,
    /// The site file's name for it (empty if the site does not place it).
    pub name: String,
    /// A frame arrived in the last 3 seconds.
    pub online: bool,
    /// Seconds since its last accepted frame (none: never seen).
    pub age_s: Option<f64>,
    /// Boot epoch.
    pub epoch: Option<u32>,
    /// Skeleton frames per second at the host.
    pub frame_rate_hz: f64,
    /// Share of frames lost on the network, 0..=1.
    pub loss_network: f64,
    /// Share of frames the unit dropped itself, 0..=1.
    pub loss_unit: f64,
    /// Sensor state (`streaming`, `stalled`, `disconnected`, ...).
    pub sensor: String,
    /// Board temperature, degrees Celsius.
    pub temperature_c: Option<f64>,
    /// Capture to arrival, ms.
    pub latency_ms: Option<f64>,
    /// Unit clock minus host clock, ms.
    pub clock_offset_ms: Option<f64>,
    /// Unit clock drift, ppm.
    pub clock_drift_ppm: Option<f64>,
    /// Firmware version from its `Hello`.
    pub firmware: Option<String>,
    /// Frames dropped as unsynchronised, stale or future-dated.
    pub dropped_time: u64,
}

/// Ingest counters and unit health, about once a second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HealthMessage {
    /// The site's name.
    pub site: String,
    /// Host time, us.
    pub time_us: u64,
    /// Frames accepted.
    pub accepted: u64,
    /// Datagrams dropped, by reason (only reasons that occurred).
    pub drops: std::collections::BTreeMap<String, u64>,
    /// View frames fusion could not keep up with.
    pub fusion_backlog_drops: u64,
    /// Every unit the host has a key for, id order.
    pub units: Vec<UnitHealthJson>,
}

impl HealthMessage {
    /// The message for an ingest report, with the unit names of `site`.
    pub fn new(site: &crate::site::Site, r: &crate::service::IngestReport) -> Self {
        let round = |x: f64, k: f64| (x * k).round() / k;
        let units = r
            .units
            .iter()
            .map(|u| {
                let age_s = u
                    .last_seen_us
                    .map(|t| round(r.time_us.saturating_sub(t) as f64 / 1e6, 1e3));
                UnitHealthJson {
                    unit: u.unit.0,
                    name: site
                        .unit(u.unit)
                        .map(|p| p.name.clone())
                        .unwrap_or_default(),
                    online: age_s.is_some_and(|a| a < 3.0),
                    age_s,
                    epoch: u.epoch,
                    frame_rate_hz: round(u.frame_rate_hz, 100.0),
                    loss_network: round(u.loss_network, 1e4),
                    loss_unit: round(u.loss_unit, 1e4),
                    sensor: u.sensor.name().to_string(),
                    temperature_c: u.temperature_c,
                    latency_ms: u.latency_us.map(|l| round(l / 1e3, 100.0)),
                    clock_offset_ms: u.clock_offset_us.map(|o| round(o / 1e3, 100.0)),
                    clock_drift_ppm: u.clock_drift_ppm.map(|d| round(d, 100.0)),
                    firmware: u.hello.map(|h| {
                        let f = h.firmware;
                        format!("{}.{}.{}", f.major, f.minor, f.patch)
                    }),
                    dropped_time: u.dropped_time,
                }
            })
            .collect();
        HealthMessage {
            site: site.name.clone(),
            time_us: r.time_us,
            accepted: r.accepted,
            drops: r
                .drops
                .nonzero()
                .into_iter()
                .map(|(k, n)| (k.name().to_string(), n))
                .collect(),
            fusion_backlog_drops: r.fusion_backlog_drops,
            units,
        }
    }
}

/// Any message of the stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)]
pub enum Message {
    /// The people now.
    Tracks(TracksMessage),
    /// One event.
    Event(EventMessage),
    /// One fused update.
    Update(UpdateMessage),
    /// The floor plan.
    Site(SiteMessage),
    /// Ingest and unit health.
    Health(HealthMessage),
}

impl Message {
    /// The message as one line of JSON (no newline).
    pub fn to_json(&self) -> Vec<u8> {
        // Serialising these plain structs cannot fail: every map key is a string and every
        // float is finite or written as null.
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// Parses one message.
    ///
    /// # Errors
    /// serde_json's error, naming the line and column and what was wrong.
    pub fn from_json(bytes: &[u8]) -> Result<Message, serde_json::Error> {
        serde_json::from_slice(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::{EventKind, TraceSample};
    use protocol::UnitId;

    fn snapshot() -> TrackSnapshot {
        let mut joints = [[0.0; 3]; JOINT_COUNT];
        for (j, p) in joints.iter_mut().enumerate() {
            *p = [1.0 + j as f64 * 0.01, 2.0 / 3.0, 0.1 * j as f64 + 1e-9];
        }
        TrackSnapshot {
            id: 4,
            state: TrackState::Confirmed,
            time_us: 1_234_567,
            joints,
            sigma_m: [0.0123456789; JOINT_COUNT],
            observed: VisibilityMask::from_bits(0b101).unwrap(),
            velocity: [0.3, -0.1, 0.0],
            units: vec![UnitId(1), UnitId(3)],
            hits: 17,
        }
    }

    #[test]
    fn tracks_round_trip_exactly() {
        let s = snapshot();
        let j = TrackJson::from(&s);
        let text = serde_json::to_string(&j).unwrap();
        let back: TrackJson = serde_json::from_str(&text).unwrap();
        assert_eq!(back, j);
        assert_eq!(back.to_snapshot(), s);
        let r = j.rounded();
        assert_eq!(r.joints[0], [1.0, 0.667, 0.0]);
        assert_eq!(r.sigma_m[3], 0.012);
    }

    #[test]
    fn every_message_type_is_tagged_and_parses_back() {
        let u = FusedUpdate {
            time_us: 5,
            unit: Some(UnitId(2)),
            tracks: vec![snapshot()],
            changes: vec![
                Lifecycle::Created(4),
                Lifecycle::Merged { from: 9, into: 4 },
            ],
        };
        let ev = Event {
            id: 1,
            time_us: 9,
            track: Some(4),
            unit: None,
            zone: None,
            kind: EventKind::Fall {
                impact_us: 8,
                drop_m: 1.2,
                peak_speed_m_s: 2.5,
                head_m: 0.15,
                position: [1.0, 2.0],
            },
            evidence: vec![TraceSample {
                t_us: 8,
                head_m: 0.2,
                torso_m: 0.1,
                floor: [1.0, 2.0],
            }],
        };
        // Host time 0 at 2023-11-14T22:13:20Z.
        let run = uuid::Uuid::from_u128(0x0123_4567_89ab_4cde_8f01_2345_6789_abcd);
        let clock = HostClock::recorded(1_700_000_000_000_000_000, run);
        let msgs = [
            Message::Update(UpdateMessage::from(&u)),
            Message::Event(EventMessage::new(ev, &clock)),
            Message::Tracks(TracksMessage::at(
                "s",
                3,
                1_500_000,
                &clock,
                vec![TrackJson::from(&snapshot())],
            )),
        ];
        for (m, ty) in msgs.iter().zip(["update", "event", "tracks"]) {
            let bytes = m.to_json();
            let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            assert_eq!(v["type"], ty);
            assert_eq!(&Message::from_json(&bytes).unwrap(), m);
        }
        let v: serde_json::Value = serde_json::from_slice(&msgs[1].to_json()).unwrap();
        assert_eq!(v["kind"], "fall");
        assert_eq!(v["peak_speed_m_s"], 2.5);
        assert_eq!(v["id"], 1);
        assert_eq!(v["uid"], "01234567-89ab-4cde-8f01-23456789abcd:1");
        assert_eq!(v["time"], "2023-11-14T22:13:20.000Z");
        let v: serde_json::Value = serde_json::from_slice(&msgs[2].to_json()).unwrap();
        assert_eq!(
            (&v["unix_ms"], &v["time"]),
            (
                &serde_json::json!(1_700_000_001_500u64),
                &serde_json::json!("2023-11-14T22:13:21.500Z")
            )
        );
        let v: serde_json::Value = serde_json::from_slice(&msgs[0].to_json()).unwrap();
        assert_eq!(v["changes"][1]["change"], "merged");
        let e = Message::from_json(br#"{"type":"tracks","seq":1}"#).unwrap_err();
        assert!(e.to_string().contains("missing field"), "{e}");
    }
}
