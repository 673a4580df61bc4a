//! Synthetic scenes with ground truth, for the host's tests and benchmark: people walking
//! through a room, ceiling units that see them with noise, occlusions and dropouts, unit
//! clocks that are offset and drift, and a network with delay and jitter.
//!
//! This module owns only what the host's own checks need, built from the same wire types as a
//! real unit (sealed [`Uplink`] frames, [`Downlink`] requests answered on the unit clock), so
//! everything the host does downstream of the socket runs exactly as in the field. It does not
//! model depth images or the pose network (that is the `tools` crate's synthetic world).

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use protocol::{
    open_frame, Direction, Downlink, Hello, Intrinsics, Joints, ModelFamily, ModelVersion, Peer,
    Person, Sealer, SemVer, SensorState, SinglePeer, Skeletons, Status, TimeResponse, UnitId,
    UnitKey, Uplink, VisibilityMask, JOINT_COUNT, MAX_PEOPLE,
};

use crate::ingest::Outgoing;
use crate::site::{Room, Site, UnitPlacement};

/// A site for simulated units: a `width` x `depth` m room (corner at the origin) under a
/// `ceiling_m` ceiling, each unit placed at its configured pose (6 m range, normal noise), no
/// zones or events. The scenes and tests of the host and the workspace share it.
pub fn site_for(
    name: &str,
    width: f64,
    depth: f64,
    ceiling_m: f64,
    units: &[SimUnitConfig],
) -> Site {
    Site {
        name: name.into(),
        room: Room {
            outline: vec![
                nalgebra::Point2::new(0.0, 0.0),
                nalgebra::Point2::new(width, 0.0),
                nalgebra::Point2::new(width, depth),
                nalgebra::Point2::new(0.0, depth),
            ],
            ceiling_m,
        },
        units: units
            .iter()
            .map(|u| UnitPlacement {
                id: u.id,
                name: format!("u{}", u.id.0),
                camera_to_world: u.pose,
                max_range_m: 6.0,
                noise_scale: 1.0,
            })
            .collect(),
        zones: Vec::new(),
        events: Default::default(),
        mqtt: None,
    }
}

/// A small deterministic generator (splitmix64), so scenes are the same on every run.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A person walking in a straight line at constant speed, swinging arms and legs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walker {
    /// Floor position at t = 0, m.
    pub start: [f64; 2],
    /// Floor velocity, m/s.
    pub velocity: [f64; 2],
    /// Body scale (1.0 is a 1.7 m adult).
    pub scale: f64,
    /// Gait phase at t = 0, rad.
    pub phase: f64,
}

impl Walker {
    /// Floor position at time `t` seconds.
    pub fn floor_at(&self, t: f64) -> [f64; 2] {
        [
            self.start[0] + self.velocity[0] * t,
            self.start[1] + self.velocity[1] * t,
        ]
    }

    /// The 15 ITOP joints at time `t` seconds, world metres. Limbs are rigid segments, so the
    /// true bone lengths are constant.
    pub fn joints_at(&self, t: f64) -> [[f64; 3]; JOINT_COUNT] {
        let p = self.floor_at(t);
        let speed = self.velocity[0].hypot(self.velocity[1]);
        let walking = (speed / 1.2).min(1.0);
        let heading = if speed > 1e-6 {
            self.velocity[1].atan2(self.velocity[0])
        } else {
            self.phase
        };
        let (fx, fy) = (heading.cos(), heading.sin());
        let (lx, ly) = (-fy, fx);
        let phi = std::f64::consts::TAU * 0.9 * t + self.phase;
        let bob = 0.015 * (2.0 * phi).sin() * walking;
        let s = self.scale;
        let arm = 0.4 * phi.sin() * walking;
        let leg = 0.35 * phi.sin() * walking;
        // (forward, left, up) in the body frame.
        let seg = |from: [f64; 3], len: f64, angle: f64| {
            [
                from[0] + len * angle.sin(),
                from[1],
                from[2] - len * angle.cos(),
            ]
        };
        let rsho = [0.0, -0.19, 1.43];
        let lsho = [0.0, 0.19, 1.43];
        let rhip = [0.0, -0.1, 0.95];
        let lhip = [0.0, 0.1, 0.95];
        let relb = seg(rsho, 0.28, arm);
        let lelb = seg(lsho, 0.28, -arm);
        let rkne = seg(rhip, 0.45, -leg);
        let lkne = seg(lhip, 0.45, leg);
        let local = [
            [0.02, 0.0, 1.62],
            [0.0, 0.0, 1.47],
            rsho,
            lsho,
            relb,
            lelb,
            seg(relb, 0.27, arm + 0.25),
            seg(lelb, 0.27, -arm + 0.25),
            [0.0, 0.0, 1.17],
            rhip,
            lhip,
            rkne,
            lkne,
            seg(rkne, 0.45, -leg - 0.2),
            seg(lkne, 0.45, leg - 0.2),
        ];
        local.map(|[f, l, u]| {
            let (f, l, u) = (f * s, l * s, (u + bob) * s);
            [p[0] + f * fx + l * lx, p[1] + f * fy + l * ly, u]
        })
    }
}

/// A unit looking straight down from `pos` (the top of its image towards world −y), as in
/// the example site file's `rpy_deg = [180, 0, 0]`.
pub fn ceiling_pose(pos: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pos[0], pos[1], pos[2]),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    )
}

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
    /// Boot epoch.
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

/// A simulated ceiling unit.
pub struct SimUnit {
    /// Its behaviour.
    pub cfg: SimUnitConfig,
    sealer: Sealer<Uplink>,
    downlink: SinglePeer,
    rng: Rng,
    captured: u32,
    dropped: u32,
}

impl SimUnit {
    /// A unit from its configuration; `seed` drives its noise.
    pub fn new(cfg: SimUnitConfig, seed: u64) -> Self {
        SimUnit {
            sealer: Sealer::new(cfg.key.clone(), cfg.id, cfg.epoch),
            downlink: SinglePeer {
                unit: cfg.id,
                peer: Peer::new(&cfg.key, Direction::Downlink),
            },
            rng: Rng::new(seed ^ u64::from(cfg.id.0).wrapping_mul(0x1234_5678_9abc_def1)),
            captured: 0,
            dropped: 0,
            cfg,
        }
    }

    /// The unit clock at host time `host_us`.
    pub fn unit_clock(&self, host_us: u64) -> u64 {
        let t =
            host_us as f64 * (1.0 + self.cfg.drift_ppm * 1e-6) + self.cfg.clock_offset_us as f64;
        t.max(0.0).round() as u64
    }

    /// Seals a message as this unit.
    pub fn seal(&mut self, msg: &Uplink) -> Vec<u8> {
        // Sequence numbers cannot run out in a simulation's lifetime.
        self.sealer.seal_to_vec(msg).unwrap_or_default()
    }

    /// The unit's `Hello`.
    pub fn hello(&self) -> Uplink {
        Uplink::Hello(Hello {
            firmware: SemVer {
                major: 0,
                minor: 1,
                patch: 0,
            },
            model: ModelVersion {
                family: ModelFamily::REF,
                weights_digest: 0x5151_0000 | u32::from(self.cfg.id.0),
            },
            intrinsics: Intrinsics {
                fx: 285.0,
                fy: 285.0,
                cx: 160.0,
                cy: 120.0,
                width: 320,
                height: 240,
            },
            nominal_fps: self.cfg.fps.round() as u8,
        })
    }

    /// The unit's `Status` at host time `host_us`.
    pub fn status(&self, host_us: u64) -> Uplink {
        Uplink::Status(Status {
            fps_centi_hz: (self.cfg.fps * 100.0) as u16,
            frames_captured: self.captured,
            frames_dropped: self.dropped,
            sensor: SensorState::STREAMING,
            uptime_s: (host_us / 1_000_000) as u32,
            temperature_decidegc: Some(420),
        })
    }

    /// What the unit reports for a capture at host time `host_us` of people whose true joints
    /// are `people` (world metres); `None` when the frame is lost.
    pub fn capture(
        &mut self,
        host_us: u64,
        people: &[[[f64; 3]; JOINT_COUNT]],
    ) -> Option<Skeletons> {
        self.captured += 1;
        if self.rng.uniform() < self.cfg.drop_frame {
            self.dropped += 1;
            return None;
        }
        let below = self.cfg.pose.translation.vector;
        let to_cam = self.cfg.pose.inverse();
        let mut out = Skeletons {
            capture_us: self.unit_clock(host_us),
            latency_us: 15_000,
            people: heapless::Vec::new(),
        };
        for (i, joints) in people.iter().enumerate() {
            let torso = joints[protocol::Joint::Torso.index()];
            let d = (torso[0] - below.x).hypot(torso[1] - below.y);
            if d > self.cfg.view_radius_m || self.rng.uniform() < self.cfg.miss_person {
                continue;
            }
            let mut flags = [true; JOINT_COUNT];
            let mut cam = [[0f32; 3]; JOINT_COUNT];
            let mut confidence = [0u8; JOINT_COUNT];
            for j in 0..JOINT_COUNT {
                flags[j] = self.rng.uniform() >= self.cfg.occlude_joint;
                let sigma = if flags[j] {
                    self.cfg.noise_m
                } else {
                    3.0 * self.cfg.noise_m
                };
                let p = to_cam * Point3::from(joints[j]);
                for a in 0..3 {
                    cam[j][a] = (p[a] + sigma * self.rng.normal()) as f32;
                }
                confidence[j] = if flags[j] { 230 } else { 60 };
            }
            let person = Person {
                index: i as u8,
                joints: Joints::from_metres(&cam),
                visible: VisibilityMask::from_flags(&flags),
                confidence,
                score: 220,
            };
            if out.people.len() < MAX_PEOPLE && out.people.push(person).is_err() {
                break;
            }
        }
        Some(out)
    }

    /// Answers a host datagram that arrived at host time `received_us`, the answer leaving at
    /// host time `transmit_us`, as the edge pipeline does. Callers on real sockets pass two
    /// readings of the clock; an invented processing time would make the measured round trip
    /// shorter than the unit's claimed hold time, which the host rightly refuses.
    pub fn answer(
        &mut self,
        datagram: &[u8],
        received_us: u64,
        transmit_us: u64,
    ) -> Option<Vec<u8>> {
        let req = open_frame::<Downlink, _>(&mut self.downlink, datagram)
            .ok()?
            .message;
        let msg = match req {
            Downlink::TimeRequest(t) => Uplink::TimeResponse(TimeResponse {
                origin_us: t.origin_us,
                receive_us: self.unit_clock(received_us),
                transmit_us: self.unit_clock(transmit_us.max(received_us)),
            }),
            Downlink::HelloRequest => self.hello(),
            // The host restarted and closed this epoch: continue in the next one. (A
            // simulation's epochs live in memory; a real unit persists them, edge::epoch.)
            Downlink::StartEpoch => {
                let next = self.sealer.epoch().wrapping_add(1);
                self.sealer = Sealer::new(self.cfg.key.clone(), self.cfg.id, next);
                self.hello()
            }
        };
        Some(self.seal(&msg))
    }
}

/// What the simulated network delivers to the host under test.
pub trait SimHost {
    /// A datagram arrived at host time `now_us`. `truth` is, for skeleton frames, the true
    /// host capture time and the true joints of every person at that time.
    fn datagram(
        &mut self,
        bytes: &[u8],
        from: SocketAddr,
        now_us: u64,
        out: &mut Vec<Outgoing>,
        truth: Option<(i64, &[[[f64; 3]; JOINT_COUNT]])>,
    );
    /// Periodic host work at `now_us` (clock requests).
    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>);
}

#[derive(Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Event {
    Capture(usize),
    Status(usize),
    HostPoll,
    ToHost {
        unit: usize,
        bytes: Vec<u8>,
        truth_us: Option<u64>,
    },
    ToUnit {
        unit: usize,
        bytes: Vec<u8>,
    },
}

/// Units, people and a network, run in simulated time.
pub struct World {
    /// The units.
    pub units: Vec<SimUnit>,
    /// The people.
    pub walkers: Vec<Walker>,
    /// One-way network delay, us.
    pub net_delay_us: u64,
    /// Extra one-way delay, uniform in 0..jitter, us.
    pub jitter_us: u64,
    /// Host poll interval, us.
    pub poll_us: u64,
    rng: Rng,
}

impl World {
    /// A world with 2 ms network delay and 1 ms jitter.
    pub fn new(units: Vec<SimUnit>, walkers: Vec<Walker>, seed: u64) -> Self {
        World {
            units,
            walkers,
            net_delay_us: 2_000,
            jitter_us: 1_000,
            poll_us: 20_000,
            rng: Rng::new(seed),
        }
    }

    /// True joints of every person at host time `host_us`.
    pub fn truth_at(&self, host_us: u64) -> Vec<[[f64; 3]; JOINT_COUNT]> {
        let t = host_us as f64 / 1e6;
        self.walkers.iter().map(|w| w.joints_at(t)).collect()
    }

    fn delay(&mut self) -> u64 {
        self.net_delay_us + (self.rng.uniform() * self.jitter_us as f64) as u64
    }

    /// Runs from host time `start_us` to `end_us`: every unit says hello, captures at its
    /// frame rate, reports status every second and answers the host's requests.
    pub fn run<H: SimHost>(&mut self, host: &mut H, start_us: u64, end_us: u64) {
        let mut q: BinaryHeap<Reverse<(u64, u64, Event)>> = BinaryHeap::new();
        let mut order = 0u64;
        let mut push = |q: &mut BinaryHeap<Reverse<(u64, u64, Event)>>, t: u64, e: Event| {
            order += 1;
            q.push(Reverse((t, order, e)));
        };
        for i in 0..self.units.len() {
            let hello = self.units[i].hello();
            let bytes = self.units[i].seal(&hello);
            let at = start_us + self.delay();
            push(
                &mut q,
                at,
                Event::ToHost {
                    unit: i,
                    bytes,
                    truth_us: None,
                },
            );
            // Units are not in phase with each other.
            let phase = (self.rng.uniform() * 1e6 / self.units[i].cfg.fps) as u64;
            push(&mut q, start_us + 1_000 + phase, Event::Capture(i));
            push(&mut q, start_us + 1_000_000 + phase, Event::Status(i));
        }
        push(&mut q, start_us, Event::HostPoll);
        let mut out = Vec::new();
        while let Some(Reverse((t, _, ev))) = q.pop() {
            if t > end_us {
                break;
            }
            match ev {
                Event::Capture(i) => {
                    let truth = self.truth_at(t);
                    if let Some(sk) = self.units[i].capture(t, &truth) {
                        let bytes = self.units[i].seal(&Uplink::Skeletons(sk));
                        let at = t + 15_000 + self.delay();
                        push(
                            &mut q,
                            at,
                            Event::ToHost {
                                unit: i,
                                bytes,
                                truth_us: Some(t),
                            },
                        );
                    }
                    let next = t + (1e6 / self.units[i].cfg.fps) as u64;
                    push(&mut q, next, Event::Capture(i));
                }
                Event::Status(i) => {
                    let s = self.units[i].status(t);
                    let bytes = self.units[i].seal(&s);
                    let at = t + self.delay();
                    push(
                        &mut q,
                        at,
                        Event::ToHost {
                            unit: i,
                            bytes,
                            truth_us: None,
                        },
                    );
                    push(&mut q, t + 1_000_000, Event::Status(i));
                }
                Event::HostPoll => {
                    host.poll(t, &mut out);
                    push(&mut q, t + self.poll_us, Event::HostPoll);
                }
                Event::ToHost {
                    unit,
                    bytes,
                    truth_us,
                } => {
                    let from = addr_for(self.units[unit].cfg.id);
                    match truth_us {
                        Some(tt) => {
                            let truth = self.truth_at(tt);
                            host.datagram(&bytes, from, t, &mut out, Some((tt as i64, &truth)));
                        }
                        None => host.datagram(&bytes, from, t, &mut out, None),
                    }
                }
                Event::ToUnit { unit, bytes } => {
                    if let Some(reply) = self.units[unit].answer(&bytes, t, t + 80) {
                        let at = t + 80 + self.delay();
                        push(
                            &mut q,
                            at,
                            Event::ToHost {
                                unit,
                                bytes: reply,
                                truth_us: None,
                            },
                        );
                    }
                }
            }
            for o in out.drain(..) {
                if let Some(u) = self.units.iter().position(|u| addr_for(u.cfg.id) == o.to) {
                    let at = t + self.delay();
                    push(
                        &mut q,
                        at,
                        Event::ToUnit {
                            unit: u,
                            bytes: o.bytes,
                        },
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walker_bones_are_rigid() {
        let w = Walker {
            start: [0.0, 0.0],
            velocity: [1.2, 0.3],
            scale: 1.0,
            phase: 0.4,
        };
        let len = |j: &[[f64; 3]; JOINT_COUNT], a: protocol::Joint, b: protocol::Joint| {
            let (p, q) = (j[a.index()], j[b.index()]);
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        };
        let j0 = w.joints_at(0.0);
        for k in 1..50 {
            let j = w.joints_at(f64::from(k) * 0.037);
            for (a, b) in protocol::BONES {
                assert!((len(&j, a, b) - len(&j0, a, b)).abs() < 1e-9);
            }
        }
        // Standing height and feet on the floor.
        assert!((j0[0][2] - 1.62).abs() < 0.03 && j0[13][2] < 0.12);
    }

    #[test]
    fn a_downward_unit_sees_the_floor_below_it_at_its_height() {
        let u = SimUnit::new(SimUnitConfig::new(1, [2.0, 3.0, 2.8]), 1);
        let p = u.cfg.pose.inverse() * Point3::new(2.0, 3.0, 0.0);
        assert!((p.coords - nalgebra::Vector3::new(0.0, 0.0, 2.8)).norm() < 1e-9);
    }
}
