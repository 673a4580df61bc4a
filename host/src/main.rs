//! `host`: run the site host, or measure it.
//!
//! ```sh
//! host run --site site.toml --keys keys/ --listen 0.0.0.0:7700
//! host bench --units 64 --fps 30 --seconds 10
//! ```

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

use host::fusion::{Fusion, FusionConfig};
use host::ingest::{Ingest, IngestConfig};
use host::service::{self, HostClock, Outputs, ServiceConfig};
use host::site::Site;

#[derive(Parser)]
#[command(name = "host", about = "The ceiling-pose site host")]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Receive the units' frames, fuse them into tracks and log the tracks.
    Run {
        /// The site file.
        #[arg(long)]
        site: PathBuf,
        /// Directory of unit-<id>.key files.
        #[arg(long)]
        keys: PathBuf,
        /// UDP address to receive on.
        #[arg(long, default_value = "0.0.0.0:7700")]
        listen: SocketAddr,
    },
    /// Measure fused frames per second on one core and the latency the host adds.
    Bench {
        /// Units in the simulated site (a square grid, 3 m apart).
        #[arg(long, default_value_t = 64)]
        units: usize,
        /// People walking through it.
        #[arg(long, default_value_t = 64)]
        people: usize,
        /// Frame rate of each unit.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// Simulated seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .init();
    match Args::parse().cmd {
        Cmd::Run { site, keys, listen } => run(site, keys, listen),
        Cmd::Bench {
            units,
            people,
            fps,
            seconds,
        } => {
            let r = host::bench::run(host::bench::BenchConfig {
                units,
                people,
                fps,
                seconds,
                seed: 1,
            });
            println!(
                "host bench: {units} units at {fps} Hz, {people} people, {seconds} s simulated"
            );
            println!(
                "  fused frames: {} ({} people in them), datagrams handled: {}",
                r.frames, r.people_seen, r.datagrams
            );
            println!(
                "  host time: {:.3} s on one core -> {:.0} fused frames/s",
                r.host_time.as_secs_f64(),
                r.frames_per_s
            );
            println!(
                "  latency added per frame: p50 {:.1} us, p99 {:.1} us, max {:.1} us",
                r.p50_us, r.p99_us, r.max_us
            );
            println!("  confirmed tracks at the end: {}", r.confirmed_tracks);
            Ok(())
        }
    }
}

fn run(site: PathBuf, keys: PathBuf, listen: SocketAddr) -> anyhow::Result<()> {
    let site = Site::load(&site)?;
    let keys = host::keys::load_dir(&keys)?;
    for u in &site.units {
        if !keys.contains_key(&u.id) {
            tracing::warn!(
                unit = u.id.0,
                "the site places this unit but there is no key for it"
            );
        }
    }
    // The host epoch must grow from start to start so units accept its new downlink frames.
    let epoch = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as u32)
        .unwrap_or(1);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let socket = tokio::net::UdpSocket::bind(listen)
            .await
            .with_context(|| format!("binding UDP {listen}"))?;
        tracing::info!(%listen, site = %site.name, units = keys.len(), "host listening");
        let outputs = Outputs::new(1024);
        let logger = tokio::spawn(service::log_tracks(outputs.updates.subscribe()));
        let mut health = outputs.health.subscribe();
        let health_log = tokio::spawn(async move {
            let mut last = std::time::Instant::now();
            while health.changed().await.is_ok() {
                if last.elapsed().as_secs() < 10 {
                    continue;
                }
                last = std::time::Instant::now();
                let r = health.borrow().clone();
                let drops: Vec<String> = r
                    .drops
                    .nonzero()
                    .iter()
                    .map(|(k, n)| format!("{}={n}", k.name()))
                    .collect();
                tracing::info!(accepted = r.accepted, drops = %drops.join(" "), "ingest");
                for u in r.units.iter().filter(|u| u.last_seen_us.is_some()) {
                    tracing::info!(
                        unit = u.unit.0,
                        fps = format_args!("{:.1}", u.frame_rate_hz),
                        loss = format_args!("{:.3}", u.loss_network),
                        latency_ms = format_args!("{:.1}", u.latency_us.unwrap_or(0.0) / 1e3),
                        offset_ms = format_args!("{:.1}", u.clock_offset_us.unwrap_or(0.0) / 1e3),
                        "unit"
                    );
                }
            }
        });
        let ingest = Ingest::new(&keys, epoch, IngestConfig::default());
        let fusion = Fusion::new(&site, FusionConfig::default());
        let shutdown = async {
            let _ = tokio::signal::ctrl_c().await;
            tracing::info!("shutting down");
        };
        let summary = service::run(
            socket,
            ingest,
            fusion,
            outputs.clone(),
            ServiceConfig::default(),
            HostClock::start(),
            shutdown,
        )
        .await?;
        drop(outputs);
        let _ = logger.await;
        health_log.abort();
        tracing::info!(
            accepted = summary.ingest.accepted,
            dropped = summary.ingest.drops.total(),
            frames = summary.fusion.frames,
            tracks = summary.tracks.len(),
            "host stopped"
        );
        Ok(())
    })
}
