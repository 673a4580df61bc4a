//! End to end on loopback: the real tokio service (UDP socket, ingest task, fusion task,
//! broadcast) receives protocol-sealed frames from three simulated units whose clocks are
//! ±200 ms off, answers their clock requests, and refuses an attacker's datagrams.

use super::common;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use host::fusion::TrackState;
use host::ingest::DropReason;
use host::service::{HostClock, Outputs};
use protocol::{Sealer, UnitId, UnitKey, Uplink};
use tokio::net::UdpSocket;
use tools::sim::live::spawn_host;
use tools::sim::{site_for, SimUnit, SimUnitConfig, Walker};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_units_and_an_attacker_over_loopback() {
    let mut cfgs = vec![
        SimUnitConfig::new(1, [1.5, 2.0, 2.8]),
        SimUnitConfig::new(2, [3.0, 2.0, 2.8]),
        SimUnitConfig::new(3, [2.2, 3.0, 2.8]),
    ];
    let offsets = [200_000i64, -200_000, 120_000];
    for (c, o) in cfgs.iter_mut().zip(offsets) {
        // Units booted long before the host; their clocks are then ±200 ms off it.
        c.clock_offset_us = 50_000_000 + o;
        c.drop_frame = 0.0;
        c.miss_person = 0.0;
    }
    let site = site_for("e2e", 5.0, 5.0, 2.8, &cfgs);
    let keys: BTreeMap<UnitId, UnitKey> = cfgs.iter().map(|c| (c.id, c.key.clone())).collect();
    let clock = HostClock::start();
    let outputs = Outputs::new(4096);
    let mut updates = outputs.updates.subscribe();
    let host = spawn_host(&site, &keys, 5, &outputs, clock).await.unwrap();
    let (host_addr, stop_tx, service) = (host.addr, host.stop, host.task);

    let person = Walker {
        start: [2.2, 2.2],
        velocity: [0.0, 0.0],
        scale: 1.0,
        phase: 0.0,
    }
    .joints_at(0.0);
    let stop = Arc::new(tokio::sync::Notify::new());
    let mut units = Vec::new();
    for c in cfgs.clone() {
        units.push(tokio::spawn(common::unit_task(
            SimUnit::new(c, 9),
            host_addr,
            clock,
            vec![person],
            stop.clone(),
        )));
    }

    // The attacker: garbage, a frame under a wrong key, an unknown unit, and a replay.
    let evil = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    evil.send_to(b"not a frame at all, just bytes", host_addr)
        .await
        .unwrap();
    let mut forger = Sealer::<Uplink>::new(UnitKey::from_bytes([7; 32]), UnitId(1), 9_999);
    let hello = Uplink::Hello(cfgs[0].hello());
    evil.send_to(&forger.seal_to_vec(&hello).unwrap(), host_addr)
        .await
        .unwrap();
    let mut stranger = Sealer::<Uplink>::new(UnitKey::from_bytes([8; 32]), UnitId(77), 1);
    evil.send_to(&stranger.seal_to_vec(&hello).unwrap(), host_addr)
        .await
        .unwrap();
    let mut real = SimUnit::new(
        {
            let mut c = cfgs[0].clone();
            c.epoch = 1;
            c
        },
        2,
    );
    let frame = real.start(0).remove(0);
    evil.send_to(&frame, host_addr).await.unwrap();
    evil.send_to(&frame, host_addr).await.unwrap();

    tokio::time::sleep(Duration::from_millis(1700)).await;
    stop.notify_waiters();
    for u in units {
        u.await.unwrap();
    }
    stop_tx.send(()).unwrap();
    let summary = service.await.unwrap().unwrap();

    let d = summary.ingest.drops;
    assert!(
        d.get(DropReason::Truncated) + d.get(DropReason::BadMagic) >= 1,
        "{:?}",
        d.nonzero()
    );
    assert_eq!(d.get(DropReason::BadTag), 1, "{:?}", d.nonzero());
    assert_eq!(d.get(DropReason::UnknownUnit), 1, "{:?}", d.nonzero());
    assert!(d.get(DropReason::Replay) >= 1, "{:?}", d.nonzero());
    for (h, c) in summary.ingest.units.iter().zip(&cfgs) {
        let Some(off) = h.clock_offset_us else {
            panic!(
                "unit {} never synchronised: {h:?} drops {:?}",
                c.id.0,
                d.nonzero()
            );
        };
        // Loopback: the exchange takes tens of microseconds, the offset is pinned to well
        // under a millisecond.
        assert!(
            (off - c.clock_offset_us as f64).abs() < 2_000.0,
            "unit {}: {off}",
            c.id.0
        );
        assert!(h.hello.is_some());
        assert!(h.received > 30, "{h:?}");
    }
    assert!(summary.fusion.frames > 90, "{:?}", summary.fusion);
    // One person under three overlapping units: one confirmed track fed by all three.
    let confirmed: Vec<_> = summary
        .tracks
        .iter()
        .filter(|t| t.state == TrackState::Confirmed)
        .collect();
    assert_eq!(confirmed.len(), 1, "{:?}", summary.tracks);
    assert_eq!(confirmed[0].units.len(), 3);
    let [x, y] = confirmed[0].floor_position();
    assert!((x - 2.2).abs() < 0.05 && (y - 2.2).abs() < 0.05, "{x} {y}");
    // The broadcast carried the fused updates.
    let mut got = 0;
    while let Ok(u) = updates.try_recv() {
        got += u.tracks.len();
    }
    assert!(got > 50, "{got} track updates broadcast");
}
