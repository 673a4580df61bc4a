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
    rng: ChaCha8Rng,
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
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// True joints of every person at host time `host_us`.
    pub fn truth_at(&self, host_us: u64) -> Vec<[[f64; 3]; JOINT_COUNT]> {
        let t = host_us as f64 / 1e6;
        self.walkers.iter().map(|w| w.joints_at(t)).collect()
    }

    fn delay(&mut self) -> u64 {
        self.net_delay_us + (self.rng.random::<f64>() * self.jitter_us as f64) as u64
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
        for i in 0..self.units.len() {
            for bytes in self.units[i].start(start_us) {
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
                    for bytes in self.units[i].frame(t, &truth) {
                        let at = ready + self.delay();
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
                    for bytes in self.units[i].tick(t) {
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
