//! A unit that stops sending, through the real service on loopback: within 5 s of its last
//! frame a `unit_offline` event is raised (on the events channel every output subscribes to:
//! dashboard, MQTT, JSON, log), the change is an input the recorder stores, so the recording
//! holds it and a replay raises the same event; when the unit is back, `unit_online`; a unit
//! that restarts with a new epoch raises `unit_rebooted`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use host::events::EventKind;

use host::liveness::UnitChange;
use host::pipeline::Input;
use host::record::read::Record;
use host::record::{self, RecordConfig, Recorder};
use host::service::{HostClock, Outputs};
use protocol::{UnitId, UnitKey};
use tokio::net::UdpSocket;
use tools::sim::live::run_unit;
use tools::sim::live::spawn_host;
use tools::sim::{site_for, SimUnit, SimUnitConfig, Walker};

/// Runs `unit` from `sock` at 30 Hz, one person standing under it, until `until` (host
/// clock, us), answering the host's requests.
async fn unit_until(
    unit: &mut SimUnit,
    sock: &UdpSocket,
    host: std::net::SocketAddr,
    clock: HostClock,
    until_us: u64,
) {
    let person = Walker {
        start: [2.0, 2.0],
        velocity: [0.0, 0.0],
        scale: 1.0,
        phase: 0.0,
    }
    .joints_at(0.0);
    let left = Duration::from_micros(until_us.saturating_sub(clock.now_us()));
    let stop = tokio::time::sleep(left);
    run_unit(unit, sock, host, clock, |_| vec![person], stop).await;
}

/// The next event of `kind` within `secs` seconds.
async fn next_event(
    events: &mut tokio::sync::broadcast::Receiver<std::sync::Arc<host::events::Event>>,
    kind: &str,
    secs: u64,
) -> host::events::Event {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let e = tokio::time::timeout_at(deadline.into(), events.recv())
            .await
            .unwrap_or_else(|_| panic!("no {kind} within {secs} s"))
            .unwrap();
        if e.kind.name() == kind {
            return (*e).clone();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_unit_raises_unit_offline_within_5_s_recorded_and_cleared_when_back() {
    let mut cfg = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    cfg.drop_frame = 0.0;
    let site = site_for("liveness", 4.0, 4.0, 2.8, std::slice::from_ref(&cfg));
    let keys: BTreeMap<UnitId, UnitKey> = BTreeMap::from([(cfg.id, cfg.key.clone())]);
    let clock = HostClock::start();
    let outputs = Outputs::new(4096);
    let mut events = outputs.events.subscribe();
    let dir = tempfile::tempdir().unwrap();
    let mut rc = RecordConfig::new(dir.path(), "liveness");
    rc.flush_every = Duration::ZERO;
    let recorder =
        record::spawn(Recorder::create(rc, "liveness", "name = \"liveness\"", 0).unwrap());
    let feed = {
        let (i, u, e) = (
            outputs.inputs.subscribe(),
            outputs.updates.subscribe(),
            outputs.events.subscribe(),
        );
        tokio::spawn(async move {
            record::feed(&recorder, i, u, e, host::metrics::OutputMetrics::detached()).await;
            tokio::task::spawn_blocking(move || recorder.finish())
                .await
                .unwrap()
        })
    };
    let host = spawn_host(&site, &keys, 5, &outputs, clock).await.unwrap();
    let (host_addr, stop_tx, service) = (host.addr, host.stop, host.task);

    let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut unit = SimUnit::new(cfg.clone(), 4);
    unit_until(&mut unit, &sock, host_addr, clock, 2_000_000).await;
    let silent_from = Instant::now();
    // The unit goes silent: offline within 5 s.
    let offline = next_event(&mut events, "unit_offline", 8).await;
    let after = silent_from.elapsed();
    assert!(
        after < Duration::from_secs(5),
        "unit_offline after {after:?}"
    );
    assert_eq!(offline.unit, Some(1));
    assert_eq!(offline.track, None);
    let EventKind::UnitOffline { last_seen_us } = offline.kind else {
        unreachable!()
    };
    assert!(
        last_seen_us.is_some_and(|t| t <= 2_100_000),
        "{last_seen_us:?}"
    );
    // Back, in the same epoch: unit_online.
    unit_until(
        &mut unit,
        &sock,
        host_addr,
        clock,
        clock.now_us() + 1_000_000,
    )
    .await;
    let online = next_event(&mut events, "unit_online", 5).await;
    let EventKind::UnitOnline { silent_since_us } = online.kind else {
        unreachable!()
    };
    assert_eq!(silent_since_us, last_seen_us);
    // A restart of the unit's program: a new epoch, unit_rebooted.
    let mut rebooted_cfg = cfg.clone();
    rebooted_cfg.epoch += 1;
    let mut rebooted = SimUnit::new(rebooted_cfg, 5);
    unit_until(
        &mut rebooted,
        &sock,
        host_addr,
        clock,
        clock.now_us() + 1_000_000,
    )
    .await;
    let rebooted = next_event(&mut events, "unit_rebooted", 5).await;
    assert_eq!(
        rebooted.kind,
        EventKind::UnitRebooted {
            epoch: cfg.epoch + 1,
            previous: cfg.epoch
        }
    );

    let _ = stop_tx.send(());
    service.await.unwrap().unwrap();
    drop(outputs);
    let stats = feed.await.unwrap();
    // The recording holds the changes as inputs and the events they raised.
    let (mut inputs, mut recorded_events) = (Vec::new(), Vec::new());
    for r in record::read::read(&stats.files) {
        match r.unwrap() {
            Record::Input(Input::Unit(s)) => inputs.push(s.change),
            Record::Event(e) if e.unit.is_some() => recorded_events.push(e.kind.name()),
            _ => {}
        }
    }
    assert!(
        matches!(
            inputs[..],
            [
                UnitChange::Offline { .. },
                UnitChange::Online { .. },
                UnitChange::Rebooted { .. }
            ]
        ),
        "{inputs:?}"
    );
    assert_eq!(
        recorded_events,
        ["unit_offline", "unit_online", "unit_rebooted"]
    );
    // Replayed, the recording raises the same events.
    let report = host::replay::replay(&stats.files, Some(&site), |_, _| {}).unwrap();
    assert_eq!(report.unit_changes, 3);
    assert_eq!(report.events_differing, 0, "{:?}", report.first_difference);
}
