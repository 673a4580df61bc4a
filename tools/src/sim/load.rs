//! Load on loopback: many simulated units streaming sealed skeleton frames over real UDP
//! sockets to the real service (socket, ingest task, fusion task, broadcast), in real time.
//!
//! Unlike [`super::bench`], which times the host's work in simulated time on one core, this
//! measures what a site sees: whether the service keeps up with every unit at its frame rate
//! (a datagram the socket buffer had to drop is one the host never counts), and the latency it
//! adds, from a frame's arrival on the socket to its fused update on the broadcast channel.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use tokio::net::UdpSocket;

use host::fusion::TrackState;
use host::ingest::DropReason;
use host::pipeline::Input;
use host::service::{HostClock, Outputs};

use super::live::{run_unit, spawn_host, LiveStats};
use super::site::{grid_site, grid_walkers};
use super::unit::SimUnit;

/// What to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadConfig {
    /// Units, on a 3 m grid.
    pub units: usize,
    /// People walking through the site.
    pub people: usize,
    /// Frame rate of every unit, Hz.
    pub fps: f64,
    /// Seconds of streaming.
    pub seconds: f64,
    /// Seed of the scene.
    pub seed: u64,
}

impl Default for LoadConfig {
    fn default() -> Self {
        LoadConfig {
            units: 64,
            people: 64,
            fps: 30.0,
            seconds: 10.0,
            seed: 1,
        }
    }
}

/// What the run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadReport {
    /// The run.
    pub config: LoadConfig,
    /// Datagrams the units sent.
    pub sent: u64,
    /// Datagrams the host handled (accepted or dropped with a reason).
    pub handled: u64,
    /// Skeleton frames sent.
    pub frames_sent: u64,
    /// Skeleton frames fusion took in.
    pub frames_fused: u64,
    /// Dropped by ingest, by reason.
    pub drops: Vec<(String, u64)>,
    /// Frames fusion could not keep up with.
    pub fusion_backlog_drops: u64,
    /// Fused updates observed on the broadcast, and matched to their frame's arrival.
    pub updates_timed: u64,
    /// Latency added by the host (arrival on the socket to the update on the broadcast),
    /// median, us.
    pub p50_us: f64,
    /// ... 99th percentile, us.
    pub p99_us: f64,
    /// ... worst, us.
    pub max_us: f64,
    /// Confirmed tracks at the end.
    pub confirmed_tracks: usize,
    /// People in the scene.
    pub people: usize,
}

impl LoadReport {
    /// Datagrams lost between the units' sockets and the host's ingest (on loopback: the
    /// socket buffer overflowed because the host fell behind).
    pub fn socket_drops(&self) -> u64 {
        self.sent.saturating_sub(self.handled)
    }
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)] as f64
}

/// Runs the load: the service on a loopback socket, `units` unit tasks for `seconds`, then a
/// short drain, then a summary.
///
/// # Errors
/// Sockets that cannot be bound, a task that panicked.
pub async fn run(cfg: LoadConfig) -> anyhow::Result<LoadReport> {
    let (site, unit_cfgs) = grid_site(cfg.units);
    let walkers = Arc::new(grid_walkers(cfg.units, cfg.people, cfg.seed));
    let keys = unit_cfgs.iter().map(|u| (u.id, u.key.clone())).collect();
    let clock = HostClock::start();
    let outputs = Outputs::new(1 << 14);
    let mut inputs = outputs.inputs.subscribe();
    let mut updates = outputs.updates.subscribe();
    let host = spawn_host(&site, &keys, 3, &outputs, clock).await?;
    let (host_addr, stop_tx, service) = (host.addr, host.stop, host.task);

    // Arrival of every fused frame, by (unit, capture time), then the update's delay after it
    // (a capture of more people than one frame holds arrives as several frames).
    let timer = tokio::spawn(async move {
        let mut arrival: HashMap<(u16, i64), VecDeque<i64>> = HashMap::new();
        let mut lat = Vec::new();
        loop {
            tokio::select! {
                biased;
                i = inputs.recv() => match i {
                    Ok(i) => {
                        if let Input::Frame(v) = &*i {
                            arrival
                                .entry((v.unit.0, v.capture_us))
                                .or_default()
                                .push_back(v.arrival_us);
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                    Err(_) => break,
                },
                u = updates.recv() => match u {
                    Ok(u) => {
                        let now = clock.now_us() as i64;
                        if let Some(unit) = u.unit {
                            let key = (unit.0, u.time_us);
                            if let Some(a) = arrival.get_mut(&key).and_then(VecDeque::pop_front) {
                                lat.push(u64::try_from(now - a).unwrap_or(0));
                            }
                            if arrival.get(&key).is_some_and(VecDeque::is_empty) {
                                arrival.remove(&key);
                            }
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                    Err(_) => break,
                },
            }
        }
        lat
    });

    let mut tasks = Vec::new();
    for mut u in unit_cfgs {
        u.fps = cfg.fps;
        let walkers = walkers.clone();
        let people = move |now: u64| {
            let t = now as f64 * 1e-6;
            walkers.iter().map(|w| w.joints_at(t)).collect()
        };
        let seconds = Duration::from_secs_f64(cfg.seconds);
        let mut unit = SimUnit::new(u, cfg.seed);
        let sock = UdpSocket::bind("127.0.0.1:0").await?;
        tasks.push(tokio::spawn(async move {
            let stop = tokio::time::sleep(seconds);
            run_unit(&mut unit, &sock, host_addr, clock, people, stop).await
        }));
    }
    let mut sent = LiveStats::default();
    for t in tasks {
        let s = t.await?;
        sent.sent += s.sent;
        sent.frames += s.frames;
    }
    // Let the host finish what is in its socket and queues, and publish a last report.
    tokio::time::sleep(Duration::from_millis(1_200)).await;
    let _ = stop_tx.send(());
    let summary = service.await??;
    drop(outputs);
    let mut lat = timer.await?;
    lat.sort_unstable();
    let drops = summary.ingest.drops;
    Ok(LoadReport {
        config: cfg,
        sent: sent.sent,
        // Frames refused after they authenticated were counted as accepted too.
        handled: summary.ingest.accepted
            + drops
                .nonzero()
                .into_iter()
                .filter(|(r, _)| {
                    !matches!(
                        r,
                        DropReason::Unsynced
                            | DropReason::Stale
                            | DropReason::Future
                            | DropReason::BadTimeResponse
                    )
                })
                .map(|(_, n)| n)
                .sum::<u64>(),
        frames_sent: sent.frames,
        frames_fused: summary.fusion.frames,
        drops: drops
            .nonzero()
            .into_iter()
            .map(|(r, n)| (r.name().to_string(), n))
            .collect(),
        fusion_backlog_drops: summary.ingest.fusion_backlog_drops,
        updates_timed: lat.len() as u64,
        p50_us: percentile(&lat, 0.5),
        p99_us: percentile(&lat, 0.99),
        max_us: lat.last().copied().unwrap_or(0) as f64,
        confirmed_tracks: summary
            .tracks
            .iter()
            .filter(|t| t.state == TrackState::Confirmed)
            .count(),
        people: cfg.people,
    })
}
