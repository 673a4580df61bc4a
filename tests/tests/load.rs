//! Load: 64 simulated units at 30 Hz for a few seconds over loopback UDP into the real host
//! service. The host must keep up: every datagram a unit sent is handled (none lost in the
//! socket buffer), every skeleton frame reaches fusion and none is dropped for lack of time.
//! Latency is reported, not asserted (`tools bench host --loopback` measures it; see
//! docs/results.md).

use tools::sim::load::{run, LoadConfig};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sixty_four_units_at_30_hz_on_loopback() {
    let cfg = LoadConfig {
        seconds: 4.0,
        ..LoadConfig::default()
    };
    let r = run(cfg).await.unwrap();
    eprintln!(
        "{r:?}\nsocket drops {}, latency p50 {:.0} us p99 {:.0} us",
        r.socket_drops(),
        r.p50_us,
        r.p99_us
    );
    // 64 units x 30 Hz x 4 s, less the 2 % of frames the simulated units lose on purpose
    // and what a loaded scheduler skips: most of them.
    assert!(r.frames_sent > 64 * 30 * 3, "{r:?}");
    assert_eq!(r.socket_drops(), 0, "{r:?}");
    assert_eq!(r.fusion_backlog_drops, 0, "{r:?}");
    // Frames before a unit's first clock exchange cannot be placed in time; nothing else is
    // refused.
    let unsynced: u64 = r
        .drops
        .iter()
        .filter(|(n, _)| n == "unsynced")
        .map(|(_, n)| n)
        .sum();
    let all: u64 = r.drops.iter().map(|(_, n)| n).sum();
    assert_eq!(all, unsynced, "{r:?}");
    assert!(unsynced < 64 * 3, "{r:?}");
    assert_eq!(r.frames_fused + unsynced, r.frames_sent, "{r:?}");
    assert!(r.updates_timed > r.frames_fused / 2, "{r:?}");
}
