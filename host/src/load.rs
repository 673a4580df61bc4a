//! Load on loopback: many simulated units streaming sealed skeleton frames over real UDP
//! sockets to the real service (socket, ingest task, fusion task, broadcast), in real time.
//!
//! Unlike [`crate::bench`], which times the host's work in simulated time on one core, this
//! measures what a site sees: whether the service keeps up with every unit at its frame rate
//! (a datagram the socket buffer had to drop is one the host never counts), and the latency it
//! adds, from a frame's arrival on the socket to its fused update on the broadcast channel.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use protocol::{Uplink, JOINT_COUNT};
use tokio::net::UdpSocket;

use crate::bench::{grid_site, grid_walkers};
use crate::fusion::{Fusion, FusionConfig, TrackState};
use crate::ingest::{DropReason, Ingest, IngestConfig};
use crate::pipeline::Input;
use crate::service::{self, HostClock, Outputs, ServiceConfig};
use crate::sim::{SimUnit, Walker};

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

#[allow(clippy::too_many_arguments)] // one unit's whole world, passed once
async fn unit_task(
    mut unit: SimUnit,
    host: SocketAddr,
    clock: HostClock,
    walkers: Arc<Vec<Walker>>,
    seconds: f64,
    sent: Arc<AtomicU64>,
    frames: Arc<AtomicU64>,
) -> std::io::Result<()> {
    let sock = UdpSocket::bind("127.0.0.1:0").await?;
    let hello = unit.hello();
    sock.send_to(&unit.seal(&hello), host).await?;
    sent.fetch_add(1, Ordering::Relaxed);
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / unit.cfg.fps.max(1.0)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut status = tokio::time::interval(Duration::from_secs(1));
    let end = tokio::time::Instant::now() + Duration::from_secs_f64(seconds);
    let mut buf = [0u8; 1500];
    loop {
        tokio::select! {
            () = tokio::time::sleep_until(end) => break,
            _ = tick.tick() => {
                let now = clock.now_us();
                let t = now as f64 * 1e-6;
                let truth: Vec<[[f64; 3]; JOINT_COUNT]> =
                    walkers.iter().map(|w| w.joints_at(t)).collect();
                if let Some(sk) = unit.capture(now, &truth) {
                    let bytes = unit.seal(&Uplink::Skeletons(sk));
                    if sock.send_to(&bytes, host).await.is_ok() {
                        sent.fetch_add(1, Ordering::Relaxed);
                        frames.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            _ = status.tick() => {
                let s = unit.status(clock.now_us());
                if sock.send_to(&unit.seal(&s), host).await.is_ok() {
                    sent.fetch_add(1, Ordering::Relaxed);
                }
            }
            r = sock.recv_from(&mut buf) => {
                if let Ok((n, _)) = r {
                    let received = clock.now_us();
                    if let Some(reply) = unit.answer(&buf[..n], received, clock.now_us()) {
                        if sock.send_to(&reply, host).await.is_ok() {
                            sent.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }
        }
    }
    Ok(())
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
    let socket = UdpSocket::bind("127.0.0.1:0").await?;
    let host_addr = socket.local_addr()?;
    let clock = HostClock::start();
    let outputs = Outputs::new(1 << 14);
    let mut inputs = outputs.inputs.subscribe();
    let mut updates = outputs.updates.subscribe();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let service = tokio::spawn(service::run(
        socket,
        Ingest::new(&keys, 3, IngestConfig::default()),
        Fusion::new(&site, FusionConfig::default()),
        outputs.clone(),
        ServiceConfig::default(),
        clock,
        async move {
            let _ = stop_rx.await;
        },
    ));

    // Arrival of every fused frame, by (unit, capture time), then the update's delay after it.
    let timer = tokio::spawn(async move {
        let mut arrival: HashMap<(u16, i64), i64> = HashMap::new();
        let mut lat = Vec::new();
        loop {
            tokio::select! {
                biased;
                i = inputs.recv() => match i {
                    Ok(i) => {
                        if let Input::Frame(v) = &*i {
                            arrival.insert((v.unit.0, v.capture_us), v.arrival_us);
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                    Err(_) => break,
                },
                u = updates.recv() => match u {
                    Ok(u) => {
                        let now = clock.now_us() as i64;
                        if let Some(unit) = u.unit {
                            if let Some(a) = arrival.remove(&(unit.0, u.time_us)) {
                                lat.push(u64::try_from(now - a).unwrap_or(0));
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

    let sent = Arc::new(AtomicU64::new(0));
    let frames = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    for mut u in unit_cfgs {
        u.fps = cfg.fps;
        tasks.push(tokio::spawn(unit_task(
            SimUnit::new(u, cfg.seed),
            host_addr,
            clock,
            walkers.clone(),
            cfg.seconds,
            sent.clone(),
            frames.clone(),
        )));
    }
    for t in tasks {
        t.await??;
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
        sent: sent.load(Ordering::Relaxed),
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
        frames_sent: frames.load(Ordering::Relaxed),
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
