//! `GET /metrics` and `GET /healthz` of a live host over loopback, scraped and parsed as
//! Prometheus does, against what the host's own report and summary say: two units, one
//! person, and an attacker whose datagrams are counted by reason.

use super::common;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use host::ingest::DropReason;
use host::metrics::Metrics;
use host::service::{HostClock, Outputs};
use prometheus_parse::{Scrape, Value};
use protocol::{Sealer, UnitId, UnitKey, Uplink};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tools::sim::live::spawn_host;
use tools::sim::{site_for, SimUnit, SimUnitConfig, Walker};

/// One HTTP/1.1 GET: the status code, the content type and the body.
async fn get(addr: std::net::SocketAddr, path: &str) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let req = format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let mut raw = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut raw))
        .await
        .expect("an answer in time")
        .unwrap();
    let text = String::from_utf8(raw).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let code = head.split(' ').nth(1).unwrap().parse().unwrap();
    let kind = head
        .lines()
        .find_map(|l| l.strip_prefix("content-type: "))
        .unwrap_or("")
        .to_string();
    (code, kind, body.to_string())
}

/// The value of the sample `name` whose labels include `labels`.
fn value(s: &Scrape, name: &str, labels: &[(&str, &str)]) -> f64 {
    let hits: Vec<f64> = s
        .samples
        .iter()
        .filter(|m| m.metric == name && labels.iter().all(|(k, v)| m.labels.get(k) == Some(*v)))
        .map(|m| match m.value {
            Value::Counter(v) | Value::Gauge(v) | Value::Untyped(v) => v,
            _ => f64::NAN,
        })
        .collect();
    assert_eq!(hits.len(), 1, "{name} {labels:?}: {hits:?}");
    hits[0]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_are_scraped_and_match_the_hosts_own_counts() {
    let mut cfgs = vec![
        SimUnitConfig::new(1, [1.5, 2.0, 2.8]),
        SimUnitConfig::new(2, [3.0, 2.0, 2.8]),
    ];
    for c in &mut cfgs {
        c.drop_frame = 0.0;
        c.miss_person = 0.0;
    }
    let site = site_for("metrics-test", 5.0, 5.0, 2.8, &cfgs);
    let keys: BTreeMap<UnitId, UnitKey> = cfgs.iter().map(|c| (c.id, c.key.clone())).collect();
    let clock = HostClock::start();
    let outputs = Outputs::new(4096);
    let metrics = Metrics::new(&site.name, clock);
    let feed = tokio::spawn(host::metrics::feed(
        metrics.clone(),
        site.clone(),
        outputs.site.subscribe(),
        outputs.health.subscribe(),
        outputs.fusion.subscribe(),
        outputs.updates.subscribe(),
        outputs.events.subscribe(),
        || (0, 0, 0),
    ));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = listener.local_addr().unwrap();
    let (stop_http, http_stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(host::metrics::serve(listener, metrics.clone(), async {
        let _ = http_stopped.await;
    }));
    let host = spawn_host(&site, &keys, 5, &outputs, clock).await.unwrap();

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
            host.addr,
            clock,
            vec![person],
            stop.clone(),
        )));
    }
    // The attacker: a frame under a wrong key (bad tag), a unit nobody enrolled.
    let evil = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let hello = Uplink::Hello(cfgs[0].hello());
    let mut forger = Sealer::<Uplink>::new(UnitKey::from_bytes([7; 32]), UnitId(1), 9_999);
    evil.send_to(&forger.seal_to_vec(&hello).unwrap(), host.addr)
        .await
        .unwrap();
    let mut stranger = Sealer::<Uplink>::new(UnitKey::from_bytes([8; 32]), UnitId(77), 1);
    evil.send_to(&stranger.seal_to_vec(&hello).unwrap(), host.addr)
        .await
        .unwrap();

    // Healthy while it runs, and one person under two units is one confirmed track.
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let (code, _, body) = get(http, "/healthz").await;
    assert_eq!((code, body.as_str()), (200, "ok\n"));
    let (_, _, body) = get(http, "/metrics").await;
    let live = Scrape::parse(body.lines().map(|l| Ok(l.to_string()))).unwrap();
    assert_eq!(
        value(&live, "ceiling_pose_tracks", &[("state", "confirmed")]),
        1.0
    );
    // The units stop; one more report (every second) and the counts hold still.
    stop.notify_waiters();
    for u in units {
        u.await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(2200)).await;
    let (code, kind, body) = get(http, "/metrics").await;
    assert_eq!(code, 200);
    assert_eq!(kind, host::metrics::CONTENT_TYPE);
    let report = outputs.health.borrow().clone();
    let scrape = Scrape::parse(body.lines().map(|l| Ok(l.to_string()))).unwrap();

    let m = |name: &str, labels: &[(&str, &str)]| value(&scrape, name, labels);
    assert_eq!(
        m("ceiling_pose_ingest_frames_accepted_total", &[]),
        report.accepted as f64
    );
    assert!(report.accepted > 40, "{report:?}");
    let drops = |r: DropReason| m("ceiling_pose_ingest_drops_total", &[("reason", r.name())]);
    assert_eq!(drops(DropReason::BadTag), 1.0);
    assert_eq!(drops(DropReason::UnknownUnit), 1.0);
    assert_eq!(drops(DropReason::Replay), 0.0, "every reason is listed");
    for u in &report.units {
        let id = u.unit.0.to_string();
        let name = site.unit(u.unit).unwrap().name.clone();
        let l = [("unit", id.as_str()), ("name", name.as_str())];
        assert_eq!(m("ceiling_pose_unit_frames_total", &l), u.received as f64);
        assert!(u.received > 20, "{u:?}");
        assert_eq!(m("ceiling_pose_unit_frame_rate_hz", &l), u.frame_rate_hz);
        assert_eq!(m("ceiling_pose_unit_online", &l), 1.0);
        assert_eq!(
            m("ceiling_pose_unit_clock_offset_seconds", &l),
            u.clock_offset_us.unwrap() / 1e6
        );
        assert_eq!(
            m("ceiling_pose_unit_epoch", &l),
            f64::from(u.epoch.unwrap())
        );
        let streaming = [("unit", id.as_str()), ("state", "streaming")];
        assert_eq!(
            m("ceiling_pose_unit_sensor_state", &streaming),
            f64::from(u.sensor.name() == "streaming")
        );
    }
    // The person's track was confirmed once (and is lost now the units are silent).
    assert!(m("ceiling_pose_track_changes_total", &[("change", "created")]) >= 1.0);
    assert_eq!(
        m(
            "ceiling_pose_track_changes_total",
            &[("change", "confirmed")]
        ),
        1.0
    );
    let run = clock.run_id().to_string();
    assert_eq!(
        m(
            "ceiling_pose_host_info",
            &[("site", "metrics-test"), ("run_id", run.as_str())]
        ),
        1.0
    );
    let age = m("ceiling_pose_ingest_report_age_seconds", &[]);
    assert!((0.0..1.5).contains(&age), "{age}");

    host.stop.send(()).unwrap();
    let summary = host.task.await.unwrap().unwrap();
    // Fusion's counters as of the last tick before the stop: nothing came after the units did.
    let fused = m("ceiling_pose_fusion_total", &[("counter", "frames")]);
    assert_eq!(fused, summary.fusion.frames as f64);
    // The feed ends with the host's channels.
    drop(outputs);
    feed.await.unwrap();
    let _ = stop_http.send(());
    server.await.unwrap().unwrap();
}
