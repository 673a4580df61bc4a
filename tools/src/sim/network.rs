//! A network in simulated time: units capturing at their frame rates, datagrams delayed with
//! jitter on the way to the host under test and back, and the host's periodic work, all in
//! one event queue so a run is the same for its seed.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::net::SocketAddr;

use host::ingest::Outgoing;
use protocol::JOINT_COUNT;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::link::{transmit, NetFaults};
use super::script::Pose;
use super::unit::{addr_for, SimUnit, LATENCY_US};
use super::walker::Walker;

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

/// Who is in the room: the true joints of everyone at a host time (us), world metres.
pub type People = Box<dyn Fn(u64) -> Vec<Pose>>;

/// People who walk as `walkers` do.
pub fn walking(walkers: Vec<Walker>) -> People {
    Box::new(move |host_us| {
        let t = host_us as f64 / 1e6;
        walkers.iter().map(|w| w.joints_at(t)).collect()
    })
}

/// Units, people and a network, run in simulated time.
pub struct World {
    /// The units.
    pub units: Vec<SimUnit>,
    /// The people.
    pub people: People,
    /// Every link, both ways (by default clean: 2 ms delay, 1 ms jitter).
    pub link: NetFaults,
    /// Host poll interval, us.
    pub poll_us: u64,
    rng: ChaCha8Rng,
}

impl World {
    /// A world of `walkers` with clean links (2 ms delay, 1 ms jitter).
    pub fn new(units: Vec<SimUnit>, walkers: Vec<Walker>, seed: u64) -> Self {
        Self::with_people(units, walking(walkers), seed)
    }

    /// A world of any `people` with clean links.
    pub fn with_people(
        units: Vec<SimUnit>,
        people: impl Fn(u64) -> Vec<Pose> + 'static,
        seed: u64,
    ) -> Self {
        World {
            units,
            people: Box::new(people),
            link: NetFaults::CLEAN,
            poll_us: 20_000,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// True joints of every person at host time `host_us`.
    pub fn truth_at(&self, host_us: u64) -> Vec<Pose> {
        (self.people)(host_us)
    }

    /// The copies of `bytes` that arrive, with their one-way delays.
    fn transmit(&mut self, bytes: Vec<u8>) -> Vec<(u64, Vec<u8>)> {
        transmit(&self.link, &mut self.rng, bytes, None)
    }

    /// Runs from host time `start_us` to `end_us`: every unit says hello, captures at its
    /// frame rate, reports status every second and answers the host's requests, all through
    /// its session.
    pub fn run<H: SimHost>(&mut self, host: &mut H, start_us: u64, end_us: u64) {
        let mut q: BinaryHeap<Reverse<(u64, u64, Event)>> = BinaryHeap::new();
        let mut order = 0u64;
        let mut push = |q: &mut BinaryHeap<Reverse<(u64, u64, Event)>>, t: u64, e: Event| {
            order += 1;
            q.push(Reverse((t, order, e)));
        };
        let to_host = |unit: usize, truth_us: Option<u64>| {
            move |bytes| Event::ToHost {
                unit,
                bytes,
                truth_us,
            }
        };
        for i in 0..self.units.len() {
            for sent in self.units[i].start(start_us) {
                for (d, bytes) in self.transmit(sent) {
                    push(&mut q, start_us + d, to_host(i, None)(bytes));
                }
            }
            // Units are not in phase with each other.
            let phase = (self.rng.random::<f64>() * 1e6 / self.units[i].cfg.fps) as u64;
            push(&mut q, start_us + 1_000 + phase, Event::Capture(i));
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
                    let ready = t + u64::from(LATENCY_US);
                    for sent in self.units[i].frame(t, &truth) {
                        for (d, bytes) in self.transmit(sent) {
                            push(&mut q, ready + d, to_host(i, Some(t))(bytes));
                        }
                    }
                    for sent in self.units[i].tick(t) {
                        for (d, bytes) in self.transmit(sent) {
                            push(&mut q, t + d, to_host(i, None)(bytes));
                        }
                    }
                    let next = t + (1e6 / self.units[i].cfg.fps) as u64;
                    push(&mut q, next, Event::Capture(i));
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
                    for reply in self.units[unit].answer(&bytes, t, t + 80) {
                        for (d, bytes) in self.transmit(reply) {
                            push(&mut q, t + 80 + d, to_host(unit, None)(bytes));
                        }
                    }
                }
            }
            for o in out.drain(..) {
                if let Some(u) = self.units.iter().position(|u| addr_for(u.cfg.id) == o.to) {
                    for (d, bytes) in self.transmit(o.bytes) {
                        push(&mut q, t + d, Event::ToUnit { unit: u, bytes });
                    }
                }
            }
        }
    }
}
