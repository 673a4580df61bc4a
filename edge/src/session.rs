//! The unit's side of the conversation with its host, as one sans-I/O type: the twin of the
//! host's `Ingest`.
//!
//! [`UnitSession`] owns the sealer of the uplink and the replay window of the downlink. It has
//! no clock and no socket: it is handed the unit time, the boot epoch (from
//! [`crate::epoch::EpochFile`]) and the unit's counters, and appends the sealed datagrams to
//! send to an `out` vector. The live unit ([`crate::pipeline`]) wraps it in a socket and a
//! clock; simulations drive the very same type in simulated time.
//!
//! What it sends: `Hello` at start, every `hello_every_us` and when asked; `Status` every
//! `status_every_us`; the `Skeletons` of each frame (several frames with one capture time when
//! more people are in view than one message holds); answers to clock requests. When the host
//! asks for a new epoch (`Downlink::StartEpoch`, after its restart), or a sequence counter
//! runs out, [`UnitSession::wants_new_epoch`] turns true: the shell persists the next epoch
//! and hands it to [`UnitSession::start_epoch`]. Until then the session keeps sealing in its
//! current epoch, which repeats no nonce.

use protocol::{
    open_frame, Direction, Downlink, Error as WireError, Hello, Intrinsics, Peer, Person, Sealer,
    SensorState, SinglePeer, Skeletons, Status, TimeResponse, UnitId, UnitKey, Uplink, MAX_PEOPLE,
};

/// Fixed parts of a session.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// This unit.
    pub unit: UnitId,
    /// Its key.
    pub key: UnitKey,
    /// What `Hello` announces (intrinsics may be updated as frames arrive).
    pub hello: Hello,
    /// Interval of `Hello` messages, us.
    pub hello_every_us: u64,
    /// Interval of `Status` messages, us.
    pub status_every_us: u64,
}

/// What the unit has counted, for `Status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnitCounters {
    /// Frames the sensor delivered.
    pub frames_captured: u64,
    /// Frames lost by the sensor or dropped by the unit.
    pub frames_dropped: u64,
    /// Frames the unit has finished (learned or estimated), for the frame rate.
    pub frames_done: u64,
    /// The sensor's state.
    pub sensor: SensorState,
    /// Board temperature, 0.1 degC.
    pub temperature_decidegc: Option<i16>,
}

/// Counters of the session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SessionStats {
    /// Frames sealed.
    pub sealed: u64,
    /// Messages that could not be sealed (the sequence counter ran out), dropped.
    pub seal_errors: u64,
    /// Downlink frames accepted.
    pub received: u64,
    /// Downlink datagrams refused (bad tag, replay, another unit's, malformed).
    pub rejected: u64,
    /// Epochs started after the first (host restarts, exhausted counters).
    pub epochs_started: u64,
    /// People sent in `Skeletons` frames.
    pub people_sent: u64,
}

/// Why an epoch could not be started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("epoch {offered} is not after the current epoch {current}: epochs only grow")]
pub struct EpochNotNewer {
    /// The epoch offered.
    pub offered: u32,
    /// The epoch in force.
    pub current: u32,
}

/// The unit's conversation with its host.
pub struct UnitSession {
    cfg: SessionConfig,
    sealer: Sealer<Uplink>,
    downlink: SinglePeer,
    next_hello_us: u64,
    next_status_us: u64,
    status_window: Option<(u64, u64)>,
    started_us: u64,
    wants_new_epoch: bool,
    /// Counters.
    pub stats: SessionStats,
}

impl std::fmt::Debug for UnitSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UnitSession")
            .field("unit", &self.cfg.unit)
            .field("epoch", &self.sealer.epoch())
            .field("next_seq", &self.sealer.next_seq())
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl UnitSession {
    /// A session sealing in `epoch` (persisted by the caller before this call), started at
    /// unit time `now_us`: its `Hello` goes into `out`.
    pub fn start(cfg: SessionConfig, epoch: u32, now_us: u64, out: &mut Vec<Vec<u8>>) -> Self {
        let mut s = UnitSession {
            sealer: Sealer::new(cfg.key.clone(), cfg.unit, epoch),
            downlink: SinglePeer {
                unit: cfg.unit,
                peer: Peer::new(&cfg.key, Direction::Downlink),
            },
            next_hello_us: 0,
            next_status_us: now_us.saturating_add(cfg.status_every_us),
            status_window: None,
            started_us: now_us,
            wants_new_epoch: false,
            stats: SessionStats::default(),
            cfg,
        };
        s.hello(now_us, out);
        s
    }

    /// This unit.
    pub fn unit(&self) -> UnitId {
        self.cfg.unit
    }

    /// The epoch frames are sealed in.
    pub fn epoch(&self) -> u32 {
        self.sealer.epoch()
    }

    /// The sequence number the next frame gets (`None`: this epoch is used up).
    pub fn next_seq(&self) -> Option<u32> {
        self.sealer.next_seq()
    }

    /// Whether the session needs a new epoch: persist one and call [`Self::start_epoch`].
    pub fn wants_new_epoch(&self) -> bool {
        self.wants_new_epoch
    }

    /// Continues in `epoch` (persisted by the caller, greater than the current one) from
    /// sequence 0, announcing it with a `Hello`.
    ///
    /// # Errors
    /// `epoch` is not greater than the current one; nothing changes.
    pub fn start_epoch(
        &mut self,
        epoch: u32,
        now_us: u64,
        out: &mut Vec<Vec<u8>>,
    ) -> Result<(), EpochNotNewer> {
        let current = self.sealer.epoch();
        if epoch <= current {
            return Err(EpochNotNewer {
                offered: epoch,
                current,
            });
        }
        self.sealer = Sealer::new(self.cfg.key.clone(), self.cfg.unit, epoch);
        self.wants_new_epoch = false;
        self.stats.epochs_started += 1;
        self.hello(now_us, out);
        Ok(())
    }

    /// Updates what `Hello` announces as the sensor's intrinsics (they are known once frames
    /// arrive); a change is announced at once.
    pub fn set_intrinsics(&mut self, intrinsics: Intrinsics, now_us: u64, out: &mut Vec<Vec<u8>>) {
        if self.cfg.hello.intrinsics != intrinsics {
            self.cfg.hello.intrinsics = intrinsics;
            self.hello(now_us, out);
        }
    }

    /// Seals `msg` into `out`; false if it could not be sealed (counted, and a new epoch is
    /// asked for when the counter ran out).
    pub fn seal(&mut self, msg: &Uplink, out: &mut Vec<Vec<u8>>) -> bool {
        match self.sealer.seal_to_vec(msg) {
            Ok(bytes) => {
                out.push(bytes);
                self.stats.sealed += 1;
                true
            }
            Err(e) => {
                if matches!(e, WireError::SequenceExhausted) {
                    self.wants_new_epoch = true;
                }
                self.stats.seal_errors += 1;
                tracing::error!(
                    unit = self.cfg.unit.0,
                    "sealing an uplink frame failed: {e}"
                );
                false
            }
        }
    }

    /// Sends `Hello` now.
    pub fn hello(&mut self, now_us: u64, out: &mut Vec<Vec<u8>>) {
        let msg = Uplink::Hello(self.cfg.hello);
        self.seal(&msg, out);
        self.next_hello_us = now_us.saturating_add(self.cfg.hello_every_us);
    }

    /// Sends `Status` now: the frame rate since the last one, and `counters`.
    pub fn status(&mut self, now_us: u64, counters: &UnitCounters, out: &mut Vec<Vec<u8>>) {
        let fps = match self.status_window {
            Some((t, done)) if now_us > t => {
                counters.frames_done.saturating_sub(done) as f64 * 1e6 / (now_us - t) as f64
            }
            _ => {
                let span = now_us.saturating_sub(self.started_us);
                if span > 0 {
                    counters.frames_done as f64 * 1e6 / span as f64
                } else {
                    0.0
                }
            }
        };
        self.status_window = Some((now_us, counters.frames_done));
        let msg = Uplink::Status(Status {
            fps_centi_hz: (fps * 100.0).round().min(f64::from(u16::MAX)) as u16,
            frames_captured: counters.frames_captured.min(u64::from(u32::MAX)) as u32,
            frames_dropped: counters.frames_dropped.min(u64::from(u32::MAX)) as u32,
            sensor: counters.sensor,
            uptime_s: (now_us.saturating_sub(self.started_us) / 1_000_000) as u32,
            temperature_decidegc: counters.temperature_decidegc,
        });
        self.seal(&msg, out);
        self.next_status_us = now_us.saturating_add(self.cfg.status_every_us);
    }

    /// Sends whatever periodic message is due at `now_us` (`Status`, `Hello`).
    pub fn tick(&mut self, now_us: u64, counters: &UnitCounters, out: &mut Vec<Vec<u8>>) {
        if now_us >= self.next_status_us {
            self.status(now_us, counters, out);
        }
        if now_us >= self.next_hello_us {
            self.hello(now_us, out);
        }
    }

    /// Sends the people of one frame captured at unit time `capture_us`: one `Skeletons`
    /// frame per [`MAX_PEOPLE`] people, all with that capture time (and one empty frame when
    /// nobody is in view, so the host knows the view is empty). Returns the frames sealed.
    pub fn skeletons(
        &mut self,
        capture_us: u64,
        latency_us: u32,
        people: &[Person],
        out: &mut Vec<Vec<u8>>,
    ) -> usize {
        let mut sent = 0;
        let mut chunks = people.chunks(MAX_PEOPLE).peekable();
        if chunks.peek().is_none() {
            let empty = Skeletons {
                capture_us,
                latency_us,
                people: heapless::Vec::new(),
            };
            return usize::from(self.seal(&Uplink::Skeletons(empty), out));
        }
        for chunk in chunks {
            let mut msg = Skeletons {
                capture_us,
                latency_us,
                people: heapless::Vec::new(),
            };
            for p in chunk {
                // `chunks(MAX_PEOPLE)` never yields more than the message holds.
                let _ = msg.people.push(*p);
            }
            if self.seal(&Uplink::Skeletons(msg), out) {
                sent += 1;
                self.stats.people_sent += chunk.len() as u64;
            }
        }
        sent
    }

    /// Handles one datagram from the host, received at unit time `received_us`; the answer,
    /// if any, is stamped as leaving at `transmit_us` (a second reading of the clock on a real
    /// unit) and goes into `out`. Returns the request, if the datagram was a valid one.
    pub fn downlink(
        &mut self,
        datagram: &[u8],
        received_us: u64,
        transmit_us: u64,
        out: &mut Vec<Vec<u8>>,
    ) -> Option<Downlink> {
        let req = match open_frame::<Downlink, _>(&mut self.downlink, datagram) {
            Ok(f) => f.message,
            Err(e) => {
                tracing::debug!(unit = self.cfg.unit.0, "downlink datagram rejected: {e}");
                self.stats.rejected += 1;
                return None;
            }
        };
        self.stats.received += 1;
        match req {
            Downlink::TimeRequest(t) => {
                let msg = Uplink::TimeResponse(TimeResponse {
                    origin_us: t.origin_us,
                    receive_us: received_us,
                    transmit_us: transmit_us.max(received_us),
                });
                self.seal(&msg, out);
            }
            Downlink::HelloRequest => self.hello(transmit_us, out),
            Downlink::StartEpoch => self.wants_new_epoch = true,
        }
        Some(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{open, Header, Joints, ModelFamily, ModelVersion, SemVer, TimeRequest};

    fn key() -> UnitKey {
        UnitKey::from_bytes([9; 32])
    }

    fn cfg() -> SessionConfig {
        SessionConfig {
            unit: UnitId(5),
            key: key(),
            hello: Hello {
                firmware: SemVer {
                    major: 0,
                    minor: 1,
                    patch: 0,
                },
                model: ModelVersion {
                    family: ModelFamily::REF,
                    weights_digest: 1,
                },
                intrinsics: Intrinsics::UNKNOWN,
                nominal_fps: 30,
            },
            hello_every_us: 10_000_000,
            status_every_us: 1_000_000,
        }
    }

    fn opened(bytes: &[u8]) -> (Header, Uplink) {
        let f = open::<Uplink>(&key(), bytes).unwrap();
        (f.header, f.message)
    }

    fn person(i: u8) -> Person {
        Person {
            index: i,
            joints: Joints::from_metres(&[[0.1, 0.2, 1.5]; protocol::JOINT_COUNT]),
            visible: protocol::VisibilityMask::from_flags(&[true; protocol::JOINT_COUNT]),
            confidence: [200; protocol::JOINT_COUNT],
            score: 200,
        }
    }

    fn host_frame(epoch: u32, msg: &Downlink) -> Vec<u8> {
        Sealer::<Downlink>::new(key(), UnitId(5), epoch)
            .seal_to_vec(msg)
            .unwrap()
    }

    #[test]
    fn six_people_go_out_as_two_frames_with_one_capture_time() {
        let mut out = Vec::new();
        let mut s = UnitSession::start(cfg(), 1, 0, &mut out);
        out.clear();
        let people: Vec<_> = (0..6).map(person).collect();
        assert_eq!(s.skeletons(777, 5, &people, &mut out), 2);
        let got: Vec<_> = out.iter().map(|b| opened(b).1).collect();
        let mut indices = Vec::new();
        for m in got {
            let Uplink::Skeletons(m) = m else {
                panic!("not skeletons: {m:?}")
            };
            assert_eq!(m.capture_us, 777);
            indices.extend(m.people.iter().map(|p| p.index));
        }
        assert_eq!(indices, [0, 1, 2, 3, 4, 5]);
        assert_eq!(s.stats.people_sent, 6);
        // Nobody in view is still one (empty) frame.
        out.clear();
        assert_eq!(s.skeletons(800, 5, &[], &mut out), 1);
    }

    #[test]
    fn a_start_epoch_request_is_honoured_only_with_a_newer_persisted_epoch() {
        let mut out = Vec::new();
        let mut s = UnitSession::start(cfg(), 4, 0, &mut out);
        let req = host_frame(100, &Downlink::StartEpoch);
        assert_eq!(
            s.downlink(&req, 10, 10, &mut out),
            Some(Downlink::StartEpoch)
        );
        assert!(s.wants_new_epoch());
        // A replay of the request is refused by the downlink window.
        assert_eq!(s.downlink(&req, 11, 11, &mut out), None);
        assert_eq!(
            s.start_epoch(4, 20, &mut out),
            Err(EpochNotNewer {
                offered: 4,
                current: 4
            })
        );
        out.clear();
        s.start_epoch(5, 20, &mut out).unwrap();
        assert!(!s.wants_new_epoch());
        let (h, m) = opened(&out[0]);
        assert_eq!((h.epoch, h.seq), (5, 0));
        assert!(matches!(m, Uplink::Hello(_)));
    }

    #[test]
    fn clock_requests_are_answered_with_the_times_handed_in() {
        let mut out = Vec::new();
        let mut s = UnitSession::start(cfg(), 1, 0, &mut out);
        out.clear();
        let req = host_frame(9, &Downlink::TimeRequest(TimeRequest { origin_us: 42 }));
        s.downlink(&req, 1_000, 1_050, &mut out);
        assert_eq!(
            opened(&out[0]).1,
            Uplink::TimeResponse(TimeResponse {
                origin_us: 42,
                receive_us: 1_000,
                transmit_us: 1_050
            })
        );
        // Another unit's frame or garbage: refused, counted, nothing sent.
        out.clear();
        let other = Sealer::<Downlink>::new(key(), UnitId(6), 9)
            .seal_to_vec(&Downlink::HelloRequest)
            .unwrap();
        assert_eq!(s.downlink(&other, 2_000, 2_000, &mut out), None);
        assert_eq!(s.downlink(b"junk", 2_000, 2_000, &mut out), None);
        assert!(out.is_empty());
        assert_eq!(s.stats.rejected, 2);
    }

    #[test]
    fn status_and_hello_are_sent_when_due_with_the_frame_rate_of_the_interval() {
        let mut out = Vec::new();
        let mut s = UnitSession::start(cfg(), 1, 0, &mut out);
        out.clear();
        let mut c = UnitCounters {
            frames_captured: 10,
            frames_dropped: 1,
            frames_done: 10,
            sensor: SensorState::STREAMING,
            temperature_decidegc: None,
        };
        s.tick(999_999, &c, &mut out);
        assert!(out.is_empty());
        s.tick(1_000_000, &c, &mut out);
        c.frames_done = 40;
        s.tick(2_000_000, &c, &mut out);
        let fps: Vec<_> = out
            .iter()
            .map(|b| match opened(b).1 {
                Uplink::Status(st) => st.fps_centi_hz,
                m => panic!("{m:?}"),
            })
            .collect();
        assert_eq!(fps, [1000, 3000]);
        out.clear();
        s.tick(10_000_000, &c, &mut out);
        let kinds: Vec<_> = out
            .iter()
            .map(|b| matches!(opened(b).1, Uplink::Hello(_)))
            .collect();
        assert_eq!(kinds, [false, true]);
    }
}
