//! A simulated ceiling unit at the skeleton level: it sees ground-truth joints with the noise,
//! occlusions, misses and lost frames of a real unit, on its own offset and drifting clock,
//! and talks to the host through the unit's shipped session ([`edge::session::UnitSession`]),
//! so every datagram it sends is what a real unit would seal. It does not render depth or run
//! the pose model: [`crate::demo`] and the ward scenes do that.

use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};

use edge::session::{SessionConfig, UnitCounters, UnitSession};
use nalgebra::{Isometry3, Point3};
use protocol::{
    Hello, Intrinsics, Joints, ModelFamily, ModelVersion, Person, SemVer, SensorState, Skeletons,
    UnitId, UnitKey, VisibilityMask, JOINT_COUNT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::walker::ceiling_pose;

/// How one simulated unit behaves.
#[derive(Debug, Clone)]
pub struct SimUnitConfig {
    /// Its id.
    pub id: UnitId,
    /// Its key.
    pub key: UnitKey,
    /// Camera to world.
    pub pose: Isometry3<f64>,
    /// Unit clock minus host clock at host time 0, us.
    pub clock_offset_us: i64,
    /// Unit clock drift, ppm.
    pub drift_ppm: f64,
    /// Joint noise per axis for visible joints, m (occluded joints get three times this).
    pub noise_m: f64,
    /// Probability that a frame is lost (on the unit or the network).
    pub drop_frame: f64,
    /// Probability that a person in view is missed in a frame.
    pub miss_person: f64,
    /// Probability that a joint is judged occluded.
    pub occlude_joint: f64,
    /// People within this floor distance of the point below the unit are seen, m.
    pub view_radius_m: f64,
    /// Frame rate, Hz.
    pub fps: f64,
    /// Boot epoch of the first session.
    pub epoch: u32,
}

impl SimUnitConfig {
    /// A unit at `pos` looking down, with typical noise and no clock error.
    pub fn new(id: u16, pos: [f64; 3]) -> Self {
        SimUnitConfig {
            id: UnitId(id),
            key: key_for(id),
            pose: ceiling_pose(pos),
            clock_offset_us: 0,
            drift_ppm: 0.0,
            noise_m: 0.03,
            drop_frame: 0.02,
            miss_person: 0.02,
            occlude_joint: 0.1,
            view_radius_m: 2.2,
            fps: 30.0,
            epoch: 1000 + u32::from(id),
        }
    }

    /// What the unit's `Hello` announces. The simulated unit is an idealised sensor that sees
    /// the whole disc of `view_radius_m` below it; its intrinsics say so (a 320 x 240 image
    /// about 150 degrees wide), so the host does not take its joints for guesses outside a
    /// real Xtion's image.
    pub fn hello(&self) -> Hello {
        Hello {
            firmware: SemVer {
                major: 0,
                minor: 1,
                patch: 0,
            },
            model: ModelVersion {
                family: ModelFamily::REF,
                weights_digest: 0x5151_0000 | u32::from(self.id.0),
            },
            intrinsics: Intrinsics {
                fx: 40.0,
                fy: 40.0,
                cx: 160.0,
                cy: 120.0,
                width: 320,
                height: 240,
            },
            nominal_fps: self.fps.round() as u8,
        }
    }
}

/// The key the simulation gives unit `id`.
pub fn key_for(id: u16) -> UnitKey {
    let mut b = [0u8; 32];
    b[..2].copy_from_slice(&id.to_le_bytes());
    b[2..]
        .iter_mut()
        .enumerate()
        .for_each(|(i, x)| *x = (i as u8).wrapping_mul(37) ^ 0x5a);
    UnitKey::from_bytes(b)
}

/// The (fictitious) address a simulated unit sends from.
pub fn addr_for(id: UnitId) -> SocketAddr {
    SocketAddr::V4(SocketAddrV4::new(
        Ipv4Addr::new(10, 0, (id.0 >> 8) as u8, id.0 as u8),
        7000,
    ))
}

/// How often a simulated unit sends `Status` (as a shipped unit does by default).
const STATUS_EVERY_US: u64 = 1_000_000;
/// How often it repeats `Hello` unasked.
const HELLO_EVERY_US: u64 = 10_000_000;
/// What a capture costs on the unit before its frame is sealed, us.
pub const LATENCY_US: u32 = 15_000;

/// A simulated ceiling unit.
pub struct SimUnit {
    /// Its behaviour.
    pub cfg: SimUnitConfig,
    session: Option<UnitSession>,
    rng: ChaCha8Rng,
    counters: UnitCounters,
}

impl SimUnit {
    /// A unit from its configuration; `seed` drives its noise. Its session starts with the
    /// first datagram it sends (or [`SimUnit::start`]).
    pub fn new(cfg: SimUnitConfig, seed: u64) -> Self {
        SimUnit {
            session: None,
            rng: ChaCha8Rng::seed_from_u64(
                seed ^ u64::from(cfg.id.0).wrapping_mul(0x1234_5678_9abc_def1),
            ),
            counters: UnitCounters {
                frames_captured: 0,
                frames_dropped: 0,
                frames_done: 0,
                sensor: SensorState::STREAMING,
                temperature_decidegc: Some(420),
            },
            cfg,
        }
    }

    /// The unit clock at host time `host_us`.
    pub fn unit_clock(&self, host_us: u64) -> u64 {
        let t =
            host_us as f64 * (1.0 + self.cfg.drift_ppm * 1e-6) + self.cfg.clock_offset_us as f64;
        t.max(0.0).round() as u64
    }

    /// The epoch it seals in (the configured one until the host asks for a new one).
    pub fn epoch(&self) -> u32 {
        self.session
            .as_ref()
            .map_or(self.cfg.epoch, UnitSession::epoch)
    }

    /// The shipped session inside, once started.
    pub fn session(&self) -> Option<&UnitSession> {
        self.session.as_ref()
    }

    /// Starts its session at host time `host_us` (a unit booting): its `Hello`. A second call
    /// sends `Hello` again.
    pub fn start(&mut self, host_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let now = self.unit_clock(host_us);
        match &mut self.session {
            Some(s) => s.hello(now, &mut out),
            None => {
                self.started(host_us, &mut out);
            }
        }
        out
    }

    fn started(&mut self, host_us: u64, out: &mut Vec<Vec<u8>>) -> &mut UnitSession {
        let now = self.unit_clock(host_us);
        let cfg = SessionConfig {
            unit: self.cfg.id,
            key: self.cfg.key.clone(),
            hello: self.cfg.hello(),
            hello_every_us: HELLO_EVERY_US,
            status_every_us: STATUS_EVERY_US,
        };
        let epoch = self.cfg.epoch;
        self.session
            .get_or_insert_with(|| UnitSession::start(cfg, epoch, now, out))
    }

    /// What the unit reports for a capture at host time `host_us` of people whose true joints
    /// are `people` (world metres); `None` when the frame is lost. Counted as captured.
    pub fn capture(
        &mut self,
        host_us: u64,
        people: &[[[f64; 3]; JOINT_COUNT]],
    ) -> Option<Skeletons> {
        let people = self.observe(people)?;
        let mut out = Skeletons {
            capture_us: self.unit_clock(host_us),
            latency_us: LATENCY_US,
            people: heapless::Vec::new(),
        };
        for p in people {
            if out.people.push(p).is_err() {
                break;
            }
        }
        Some(out)
    }

    /// One capture: counted, lost with the configured probability, else the people in view.
    fn observe(&mut self, people: &[[[f64; 3]; JOINT_COUNT]]) -> Option<Vec<Person>> {
        self.counters.frames_captured += 1;
        if self.rng.random::<f64>() < self.cfg.drop_frame {
            self.counters.frames_dropped += 1;
            return None;
        }
        self.counters.frames_done += 1;
        Some(self.see(people))
    }

    /// The people in view, as the unit's pose model would report them.
    fn see(&mut self, people: &[[[f64; 3]; JOINT_COUNT]]) -> Vec<Person> {
        let below = self.cfg.pose.translation.vector;
        let to_cam = self.cfg.pose.inverse();
        let mut seen = Vec::new();
        for (i, joints) in people.iter().enumerate() {
            let torso = joints[protocol::Joint::Torso.index()];
            let d = (torso[0] - below.x).hypot(torso[1] - below.y);
            if d > self.cfg.view_radius_m || self.rng.random::<f64>() < self.cfg.miss_person {
                continue;
            }
            let mut flags = [true; JOINT_COUNT];
            let mut cam = [[0f32; 3]; JOINT_COUNT];
            let mut confidence = [0u8; JOINT_COUNT];
            for j in 0..JOINT_COUNT {
                flags[j] = self.rng.random::<f64>() >= self.cfg.occlude_joint;
                let sigma = if flags[j] {
                    self.cfg.noise_m
                } else {
                    3.0 * self.cfg.noise_m
                };
                let p = to_cam * Point3::from(joints[j]);
                for a in 0..3 {
                    let n: f64 = self.rng.sample(StandardNormal);
                    cam[j][a] = (p[a] + sigma * n) as f32;
                }
                confidence[j] = if flags[j] { 230 } else { 60 };
            }
            seen.push(Person {
                index: i.min(usize::from(u8::MAX)) as u8,
                joints: Joints::from_metres(&cam),
                visible: VisibilityMask::from_flags(&flags),
                confidence,
                // Whole in view, as the real unit scores a region its image's border does not cut.
                score: u8::MAX,
            });
        }
        seen
    }

    /// Captures a frame at host time `host_us` and seals it through the session: the
    /// datagrams to send (none when the frame is lost; several `Skeletons` frames when more
    /// people are in view than one holds).
    pub fn frame(&mut self, host_us: u64, people: &[[[f64; 3]; JOINT_COUNT]]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        self.started(host_us, &mut out);
        let Some(seen) = self.observe(people) else {
            return out;
        };
        let capture_us = self.unit_clock(host_us);
        self.started(host_us, &mut out)
            .skeletons(capture_us, LATENCY_US, &seen, &mut out);
        out
    }

    /// The periodic messages due at host time `host_us` (`Status` every second, `Hello`
    /// every 10 s).
    pub fn tick(&mut self, host_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let now = self.unit_clock(host_us);
        let counters = self.counters;
        self.started(host_us, &mut out)
            .tick(now, &counters, &mut out);
        out
    }

    /// `Status` now, at host time `host_us`.
    pub fn status(&mut self, host_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let now = self.unit_clock(host_us);
        let counters = self.counters;
        self.started(host_us, &mut out)
            .status(now, &counters, &mut out);
        out
    }

    /// Answers a host datagram that arrived at host time `received_us`, the answer leaving at
    /// host time `transmit_us`, as the shipped unit does. Callers on real sockets pass two
    /// readings of the clock; an invented processing time would make the measured round trip
    /// shorter than the unit's claimed hold time, which the host rightly refuses. A host that
    /// asks for a new epoch gets the next one (a simulation keeps its epochs in memory; a
    /// real unit persists them, `edge::epoch`).
    pub fn answer(&mut self, datagram: &[u8], received_us: u64, transmit_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let (rx, tx) = (
            self.unit_clock(received_us),
            self.unit_clock(transmit_us.max(received_us)),
        );
        let session = self.started(received_us, &mut out);
        session.downlink(datagram, rx, tx, &mut out);
        if session.wants_new_epoch() {
            let next = session.epoch().wrapping_add(1);
            // Epochs only grow; one that wrapped is refused and the unit keeps its own.
            let _ = session.start_epoch(next, tx, &mut out);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{open, Downlink, Frame, Sealer, Uplink};

    fn opened(key: &UnitKey, datagrams: &[Vec<u8>]) -> Vec<Frame<Uplink>> {
        datagrams.iter().map(|d| open(key, d).unwrap()).collect()
    }

    #[test]
    fn a_simulated_unit_seals_through_the_session_and_takes_the_next_epoch_when_asked() {
        let mut cfg = SimUnitConfig::new(3, [1.0, 1.0, 2.8]);
        cfg.drop_frame = 0.0;
        cfg.miss_person = 0.0;
        let key = cfg.key.clone();
        let mut unit = SimUnit::new(cfg, 1);
        let person = crate::sim::script::standing([1.2, 1.0], 0.0);

        let hello = opened(&key, &unit.start(0));
        assert!(matches!(
            hello[..],
            [Frame {
                message: Uplink::Hello(_),
                ..
            }]
        ));
        assert_eq!((hello[0].header.epoch, hello[0].header.seq), (1003, 0));
        let frame = opened(&key, &unit.frame(33_000, &[person]));
        let [Frame {
            header,
            message: Uplink::Skeletons(sk),
        }] = &frame[..]
        else {
            panic!("one Skeletons frame, got {frame:?}")
        };
        assert_eq!((header.seq, sk.people.len()), (1, 1));
        // The camera looks down from 2.8 m: the head is about 1.2 m in front of it.
        let head = sk.people[0].joints.to_metres()[protocol::Joint::Head.index()];
        assert!(
            (f64::from(head[2]) - (2.8 - person[0][2])).abs() < 0.2,
            "{head:?}"
        );
        // Nothing else is due before a second has passed; then Status.
        assert!(unit.tick(500_000).is_empty());
        let status = opened(&key, &unit.tick(1_000_000));
        assert!(matches!(
            status[..],
            [Frame {
                message: Uplink::Status(_),
                ..
            }]
        ));

        // The host asks for a new epoch: the next one, from sequence 0, announced by Hello.
        let mut host = Sealer::<Downlink>::new(key.clone(), UnitId(3), 7);
        let ask = host.seal_to_vec(&Downlink::StartEpoch).unwrap();
        let hello = opened(&key, &unit.answer(&ask, 1_100_000, 1_100_080));
        assert!(matches!(
            hello[..],
            [Frame {
                message: Uplink::Hello(_),
                ..
            }]
        ));
        assert_eq!((hello[0].header.epoch, hello[0].header.seq), (1004, 0));
        assert_eq!(unit.epoch(), 1004);
        // A replayed request changes nothing.
        assert!(unit.answer(&ask, 1_200_000, 1_200_080).is_empty());
        assert_eq!(unit.epoch(), 1004);
    }
}
