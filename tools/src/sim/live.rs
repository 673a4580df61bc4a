//! A simulated unit on a real UDP socket, in real time: the load benchmark's units and the
//! tests that talk to a running host (in this process or a `host run` child) use it; and the
//! real host service on a loopback socket in this process, for them to talk to.

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use std::collections::BTreeMap;

use host::fusion::{Fusion, FusionConfig};
use host::ingest::{Ingest, IngestConfig};
use host::service::{self, HostClock, Outputs, ServiceConfig, Summary};
use host::site::Site;
use protocol::{UnitId, UnitKey};
use tokio::net::UdpSocket;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

use super::script::Pose;
use super::unit::SimUnit;

/// The real host service, running in this process on a loopback socket.
pub struct LiveHost {
    /// Where it listens.
    pub addr: SocketAddr,
    /// Send (or drop) to stop it.
    pub stop: oneshot::Sender<()>,
    /// The service task; its summary once stopped.
    pub task: JoinHandle<anyhow::Result<Summary>>,
}

/// Starts the host service for `site` and the units of `keys` (downlink epoch
/// `downlink_epoch`, default configurations) on a free loopback port, publishing on
/// `outputs`, on `clock`.
///
/// # Errors
/// The socket cannot be bound.
pub async fn spawn_host(
    site: &Site,
    keys: &BTreeMap<UnitId, UnitKey>,
    downlink_epoch: u32,
    outputs: &Outputs,
    clock: HostClock,
) -> std::io::Result<LiveHost> {
    let socket = UdpSocket::bind("127.0.0.1:0").await?;
    let addr = socket.local_addr()?;
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(service::run(
        socket,
        Ingest::new(keys, downlink_epoch, IngestConfig::default()),
        Fusion::new(site, FusionConfig::default()),
        outputs.clone(),
        ServiceConfig::default(),
        clock,
        async move {
            let _ = stopped.await;
        },
    ));
    Ok(LiveHost { addr, stop, task })
}

/// What one live unit sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LiveStats {
    /// Datagrams sent (all kinds).
    pub sent: u64,
    /// `Skeletons` datagrams among them.
    pub frames: u64,
}

/// Runs `unit` from `sock` towards `host` until `stop` resolves: at its frame rate it
/// captures the people `people(host_us)` puts in the room, sends what its session has due
/// (`Status`, `Hello`) and answers the host's requests. `clock` is the host clock (the
/// unit's own is offset from it as configured). A unit that goes silent and comes back runs
/// again; its session continues.
pub async fn run_unit(
    unit: &mut SimUnit,
    sock: &UdpSocket,
    host: SocketAddr,
    clock: HostClock,
    mut people: impl FnMut(u64) -> Vec<Pose>,
    stop: impl Future<Output = ()>,
) -> LiveStats {
    let mut stats = LiveStats::default();
    tokio::pin!(stop);
    stats.sent += send(sock, host, unit.start(clock.now_us())).await;
    let mut frame = tokio::time::interval(Duration::from_secs_f64(1.0 / unit.cfg.fps.max(1.0)));
    frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut buf = [0u8; 1500];
    loop {
        tokio::select! {
            () = &mut stop => break,
            _ = frame.tick() => {
                let now = clock.now_us();
                let truth = people(now);
                let frames = send(sock, host, unit.frame(now, &truth)).await;
                stats.frames += frames;
                stats.sent += frames + send(sock, host, unit.tick(now)).await;
            }
            r = sock.recv_from(&mut buf) => {
                if let Ok((n, _)) = r {
                    let received = clock.now_us();
                    let replies = unit.answer(&buf[..n], received, clock.now_us());
                    stats.sent += send(sock, host, replies).await;
                }
            }
        }
    }
    stats
}

/// Sends `datagrams` to `host`; how many left.
async fn send(sock: &UdpSocket, host: SocketAddr, datagrams: Vec<Vec<u8>>) -> u64 {
    let mut n = 0;
    for d in datagrams {
        if sock.send_to(&d, host).await.is_ok() {
            n += 1;
        }
    }
    n
}
