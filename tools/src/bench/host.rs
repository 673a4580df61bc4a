//! `tools bench host`: the host's throughput and the latency it adds, on simulated units
//! ([`crate::sim::bench`]: simulated time on one core; with `--loopback`,
//! [`crate::sim::load`]: real UDP into the real service in real time).

use anyhow::Result;

use crate::sim::bench::{self, BenchConfig};
use crate::sim::load::{self, LoadConfig};

/// The scene of the host benchmark.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostBench {
    /// Units on a square grid 3 m apart.
    pub units: usize,
    /// People walking through the site.
    pub people: usize,
    /// Frame rate of every unit, Hz.
    pub fps: f64,
    /// Simulated seconds (with `loopback`: seconds of streaming).
    pub seconds: f64,
    /// Real UDP into the real service instead of simulated time.
    pub loopback: bool,
}

/// Runs and prints the benchmark.
///
/// # Errors
/// With `loopback`: sockets that cannot be bound, a task that panicked.
pub fn run(b: HostBench) -> Result<()> {
    let HostBench {
        units,
        people,
        fps,
        seconds,
        loopback,
    } = b;
    anyhow::ensure!(
        units > 0 && units <= usize::from(u16::MAX),
        "--units must be 1 to 65535, got {units}"
    );
    anyhow::ensure!(
        fps.is_finite() && fps > 0.0 && seconds.is_finite() && seconds > 0.0,
        "--fps and --seconds must be positive, got {fps} and {seconds}"
    );
    if loopback {
        let rt = tokio::runtime::Runtime::new()?;
        let r = rt.block_on(load::run(LoadConfig {
            units,
            people,
            fps,
            seconds,
            seed: 1,
        }))?;
        println!(
        "tools bench host --loopback: {units} units at {fps} Hz over loopback UDP, {people} people, {seconds} s"
    );
        println!(
            "  datagrams sent: {}, handled by the host: {}, lost in the socket: {}",
            r.sent,
            r.handled,
            r.socket_drops()
        );
        println!(
            "  skeleton frames sent: {}, fused: {}, fusion backlog drops: {}, ingest drops: {:?}",
            r.frames_sent, r.frames_fused, r.fusion_backlog_drops, r.drops
        );
        println!(
        "  latency added (arrival to fused update), {} updates: p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        r.updates_timed, r.p50_us, r.p99_us, r.max_us
    );
        return Ok(());
    }
    let r = bench::run(BenchConfig {
        units,
        people,
        fps,
        seconds,
        seed: 1,
    });
    println!("tools bench host: {units} units at {fps} Hz, {people} people, {seconds} s simulated");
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
