//! The JSON stream over UDP: one [`Message`] per datagram to one address (unicast,
//! broadcast or multicast), in the manner of OpenPTrack's tracker output.
//!
//! - A `tracks` message `rate_hz` times a second with every confirmed and lost track; it
//!   doubles as the heartbeat (an empty list says the host is alive and sees nobody). A
//!   message too long for `max_datagram` bytes is split into parts, each a valid message.
//! - An `event` message as soon as each event is raised. Evidence that would overflow the
//!   datagram is thinned (every other sample, keeping the newest) until it fits.
//!
//! Lengths are rounded to the millimetre. UDP may drop datagrams; receivers that need every
//! event should also read the MCAP recording.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::UdpSocket;
use tokio::sync::broadcast;

use super::json::{EventMessage, Message, State, TrackJson, TracksMessage};
use crate::events::Event;
use crate::fusion::{FusedUpdate, Lifecycle, TrackState};
use crate::metrics::OutputMetrics;
use crate::service::HostClock;

/// Where and how often.
#[derive(Debug, Clone, PartialEq)]
pub struct UdpConfig {
    /// Destination.
    pub target: SocketAddr,
    /// `tracks` messages per second.
    pub rate_hz: f64,
    /// Longest datagram, bytes (8192 keeps clear of fragmentation trouble on most LANs
    /// while holding about ten people).
    pub max_datagram: usize,
    /// The site's name, sent in every tracks message.
    pub site: String,
}

impl UdpConfig {
    /// 10 Hz, 8192-byte datagrams.
    pub fn new(target: SocketAddr, site: &str) -> Self {
        UdpConfig {
            target,
            rate_hz: 10.0,
            max_datagram: 8192,
            site: site.to_string(),
        }
    }
}

/// The latest state of every confirmed or lost track, kept from the fused updates.
#[derive(Debug, Default, Clone)]
pub struct TrackTable {
    tracks: BTreeMap<u64, TrackJson>,
}

impl TrackTable {
    /// Applies one update.
    pub fn apply(&mut self, u: &FusedUpdate) {
        for t in &u.tracks {
            if t.state == TrackState::Confirmed {
                self.tracks.insert(t.id, TrackJson::from(t).rounded());
            }
        }
        for c in &u.changes {
            match *c {
                Lifecycle::Lost(id) => {
                    if let Some(t) = self.tracks.get_mut(&id) {
                        t.state = State::Lost;
                    }
                }
                Lifecycle::Deleted(id) | Lifecycle::Merged { from: id, .. } => {
                    self.tracks.remove(&id);
                }
                _ => {}
            }
        }
    }

    /// The tracks, id order.
    pub fn current(&self) -> Vec<TrackJson> {
        self.tracks.values().cloned().collect()
    }
}

/// Encodes one tracks message as datagrams of at most `max` bytes (a single track longer
/// than that still goes alone).
pub fn encode_tracks(
    site: &str,
    seq: u64,
    time_us: i64,
    clock: &HostClock,
    tracks: &[TrackJson],
    max: usize,
) -> Vec<Vec<u8>> {
    let msg = |part: u32, parts: u32, tracks: Vec<TrackJson>| {
        Message::Tracks(TracksMessage {
            part,
            parts,
            ..TracksMessage::at(site, seq, time_us, clock, tracks)
        })
    };
    // The envelope's size with the widest part numbers, then tracks packed greedily.
    let envelope = msg(u32::MAX, u32::MAX, Vec::new()).to_json().len();
    let mut groups: Vec<Vec<TrackJson>> = vec![Vec::new()];
    let mut used = envelope;
    for t in tracks {
        let n = serde_json::to_vec(t).map_or(0, |v| v.len()) + 1;
        let last = groups.len() - 1;
        if used + n > max && !groups[last].is_empty() {
            groups.push(Vec::new());
            used = envelope;
        }
        used += n;
        let last = groups.len() - 1;
        groups[last].push(t.clone());
    }
    let parts = groups.len() as u32;
    groups
        .into_iter()
        .enumerate()
        .map(|(i, g)| msg(i as u32, parts, g).to_json())
        .collect()
}

/// Encodes one event as a datagram of at most `max` bytes, thinning its evidence if needed.
pub fn encode_event(e: &Event, clock: &HostClock, max: usize) -> Vec<u8> {
    let mut m = EventMessage::new(e.clone(), clock);
    loop {
        let bytes = Message::Event(m.clone()).to_json();
        let evidence = &mut m.event.evidence;
        if bytes.len() <= max || evidence.is_empty() {
            return bytes;
        }
        let last = evidence.pop();
        *evidence = evidence.drain(..).step_by(2).collect();
        evidence.extend(last);
        if evidence.len() == 1 && Message::Event(m.clone()).to_json().len() > max {
            m.event.evidence.clear();
        }
    }
}

/// Sends the stream until both channels close. Send errors are counted and logged, never
/// fatal (the receiver may not be up yet).
pub async fn run(
    cfg: UdpConfig,
    socket: UdpSocket,
    mut updates: broadcast::Receiver<Arc<FusedUpdate>>,
    mut events: broadcast::Receiver<Arc<Event>>,
    clock: HostClock,
    metrics: OutputMetrics,
) {
    let _ = socket.set_broadcast(true);
    let mut table = TrackTable::default();
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz.clamp(0.1, 100.0));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut seq = 0u64;
    let mut errors = 0u64;
    let (mut updates_open, mut events_open) = (true, true);
    let mut out: Vec<Vec<u8>> = Vec::new();
    while updates_open || events_open {
        tokio::select! {
            r = updates.recv(), if updates_open => match r {
                Ok(u) => table.apply(&u),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(skipped = n, "JSON output fell behind the tracks");
                }
                Err(broadcast::error::RecvError::Closed) => updates_open = false,
            },
            r = events.recv(), if events_open => match r {
                Ok(e) => out.push(encode_event(&e, &clock, cfg.max_datagram)),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(skipped = n, "JSON output lost events");
                }
                Err(broadcast::error::RecvError::Closed) => events_open = false,
            },
            _ = tick.tick() => {
                let now = i64::try_from(clock.now_us()).unwrap_or(i64::MAX);
                out.extend(encode_tracks(&cfg.site, seq, now, &clock, &table.current(), cfg.max_datagram));
                seq += 1;
            }
        }
        for d in out.drain(..) {
            if let Err(e) = socket.send_to(&d, cfg.target).await {
                errors += 1;
                metrics.failed.inc();
                if errors % 100 == 1 {
                    tracing::warn!(target = %cfg.target, cause = %e, "JSON output send failed");
                }
            } else {
                metrics.delivered.inc();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::{EventKind, TraceSample};
    use crate::fusion::TrackSnapshot;
    use protocol::{VisibilityMask, JOINT_COUNT};

    fn track(id: u64) -> TrackSnapshot {
        TrackSnapshot {
            id,
            state: TrackState::Confirmed,
            time_us: 1_000,
            joints: [[1.234_567, 2.345_678, 1.5]; JOINT_COUNT],
            sigma_m: [0.02; JOINT_COUNT],
            observed: VisibilityMask::ALL,
            velocity: [0.0; 3],
            units: vec![protocol::UnitId(1)],
            hits: 5,
        }
    }

    #[test]
    fn table_follows_lifecycles() {
        let mut t = TrackTable::default();
        t.apply(&FusedUpdate {
            tracks: vec![track(1), track(2)],
            ..Default::default()
        });
        t.apply(&FusedUpdate {
            changes: vec![Lifecycle::Lost(1), Lifecycle::Merged { from: 2, into: 1 }],
            ..Default::default()
        });
        let c = t.current();
        assert_eq!(c.len(), 1);
        assert_eq!((c[0].id, c[0].state), (1, State::Lost));
        assert_eq!(c[0].joints[0], [1.235, 2.346, 1.5]);
    }

    #[test]
    fn long_track_lists_split_into_valid_parts() {
        let tracks: Vec<TrackJson> = (1..=30)
            .map(|i| TrackJson::from(&track(i)).rounded())
            .collect();
        let clock = HostClock::start();
        let grams = encode_tracks("ward", 7, 99, &clock, &tracks, 4096);
        assert!(grams.len() > 1);
        let mut ids = Vec::new();
        for (i, g) in grams.iter().enumerate() {
            assert!(g.len() <= 4096, "{}", g.len());
            let Message::Tracks(m) = Message::from_json(g).unwrap() else {
                panic!("not a tracks message");
            };
            assert_eq!((m.seq, m.part, m.parts), (7, i as u32, grams.len() as u32));
            ids.extend(m.tracks.iter().map(|t| t.id));
        }
        assert_eq!(ids, (1..=30).collect::<Vec<_>>());
        // Nobody there: one message with an empty list, the heartbeat.
        let empty = encode_tracks("ward", 8, 99, &clock, &[], 4096);
        assert_eq!(empty.len(), 1);
    }

    #[test]
    fn big_evidence_is_thinned_to_fit() {
        let e = Event {
            id: 1,
            time_us: 0,
            track: Some(1),
            unit: None,
            zone: None,
            kind: EventKind::FallCleared {
                fall_event: 0,
                down_s: 1.0,
            },
            evidence: (0..500)
                .map(|i| TraceSample {
                    t_us: i * 100_000,
                    head_m: 0.123_456_789,
                    torso_m: 0.1,
                    floor: [1.0, 2.0],
                })
                .collect(),
        };
        let clock = HostClock::start();
        let d = encode_event(&e, &clock, 8192);
        assert!(d.len() <= 8192);
        let Message::Event(EventMessage {
            event: back, uid, ..
        }) = Message::from_json(&d).unwrap()
        else {
            panic!("not an event");
        };
        assert_eq!(uid, clock.event_uid(1));
        assert!(back.evidence.len() > 10 && back.evidence.len() < 500);
        assert_eq!(back.evidence.last().unwrap().t_us, 499 * 100_000);
    }
}
