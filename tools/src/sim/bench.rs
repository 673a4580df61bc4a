//! The host's throughput and latency on one core: a simulated site of many units at their
//! frame rate, every datagram run through the real ingest (open, replay check, clock mapping)
//! and fusion, timing only the host's own work.
//!
//! "Latency added by the host" is the time from handing a datagram to [`Ingest::handle`] until
//! fusion has produced its update; the simulation's own work (noise, sealing) is not counted.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use protocol::JOINT_COUNT;

use host::fusion::{Fusion, FusionConfig, TrackState};
use host::ingest::{Ingest, IngestConfig, Outcome, Outgoing};

use super::network::{SimHost, World};
use super::site::{grid_site, grid_walkers};
use super::unit::SimUnit;

/// What to simulate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchConfig {
    /// Units, laid out on a square grid 3 m apart.
    pub units: usize,
    /// People walking through the site.
    pub people: usize,
    /// Frame rate of every unit, Hz.
    pub fps: f64,
    /// Simulated seconds.
    pub seconds: f64,
    /// Seed of the scene.
    pub seed: u64,
}

impl Default for BenchConfig {
    fn default() -> Self {
        BenchConfig {
            units: 64,
            people: 64,
            fps: 30.0,
            seconds: 10.0,
            seed: 1,
        }
    }
}

/// The measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    /// The scene.
    pub config: BenchConfig,
    /// Skeleton frames fused.
    pub frames: u64,
    /// People in those frames.
    pub people_seen: u64,
    /// All datagrams handled (frames, hello, status, time responses).
    pub datagrams: u64,
    /// Host time spent on all of them.
    pub host_time: Duration,
    /// Fused frames per second of host time (one core).
    pub frames_per_s: f64,
    /// Per-frame latency added by the host, median, us.
    pub p50_us: f64,
    /// ... 99th percentile, us.
    pub p99_us: f64,
    /// ... worst, us.
    pub max_us: f64,
    /// Confirmed tracks at the end.
    pub confirmed_tracks: usize,
}

struct Timed {
    ingest: Ingest,
    fusion: Fusion,
    lat_ns: Vec<u64>,
    total: Duration,
    datagrams: u64,
    people: u64,
}

impl SimHost for Timed {
    fn datagram(
        &mut self,
        bytes: &[u8],
        from: SocketAddr,
        now_us: u64,
        out: &mut Vec<Outgoing>,
        _truth: Option<(i64, &[[[f64; 3]; JOINT_COUNT]])>,
    ) {
        let t0 = Instant::now();
        let o = self.ingest.handle(bytes, from, now_us, out);
        let fused = match &o {
            Outcome::View(v) => {
                let u = self.fusion.update(v);
                std::hint::black_box(&u);
                Some(v.skeletons.people.len())
            }
            _ => None,
        };
        let dt = t0.elapsed();
        self.total += dt;
        self.datagrams += 1;
        if let Some(n) = fused {
            self.people += n as u64;
            self.lat_ns.push(dt.as_nanos() as u64);
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>) {
        let t0 = Instant::now();
        self.ingest.poll(now_us, out);
        self.total += t0.elapsed();
    }
}

/// Runs the benchmark.
pub fn run(cfg: BenchConfig) -> BenchReport {
    let (site, units) = grid_site(cfg.units);
    let walkers = grid_walkers(cfg.units, cfg.people, cfg.seed);

    let keys: BTreeMap<_, _> = units.iter().map(|u| (u.id, u.key.clone())).collect();
    let sim_units = units
        .into_iter()
        .map(|mut u| {
            u.fps = cfg.fps;
            SimUnit::new(u, cfg.seed)
        })
        .collect();
    let mut world = World::new(sim_units, walkers, cfg.seed);
    let mut host = Timed {
        ingest: Ingest::new(&keys, 1, IngestConfig::default()),
        fusion: Fusion::new(&site, FusionConfig::default()),
        lat_ns: Vec::new(),
        total: Duration::ZERO,
        datagrams: 0,
        people: 0,
    };
    world.run(&mut host, 1_000_000, 1_000_000 + (cfg.seconds * 1e6) as u64);
    let mut lat = std::mem::take(&mut host.lat_ns);
    lat.sort_unstable();
    let pct = |p: f64| {
        if lat.is_empty() {
            0.0
        } else {
            let i = ((lat.len() - 1) as f64 * p).round() as usize;
            lat[i.min(lat.len() - 1)] as f64 / 1000.0
        }
    };
    let frames = lat.len() as u64;
    BenchReport {
        config: cfg,
        frames,
        people_seen: host.people,
        datagrams: host.datagrams,
        host_time: host.total,
        frames_per_s: frames as f64 / host.total.as_secs_f64().max(1e-9),
        p50_us: pct(0.5),
        p99_us: pct(0.99),
        max_us: pct(1.0),
        confirmed_tracks: host
            .fusion
            .tracks()
            .iter()
            .filter(|t| t.state == TrackState::Confirmed)
            .count(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_bench_runs_and_fuses() {
        let r = run(BenchConfig {
            units: 4,
            people: 3,
            fps: 30.0,
            seconds: 1.0,
            seed: 3,
        });
        // Four units at 30 Hz for a second, less drops and the time before the first sync.
        assert!(r.frames > 80, "{r:?}");
        assert!(r.frames_per_s > 0.0 && r.p99_us >= r.p50_us);
    }
}
