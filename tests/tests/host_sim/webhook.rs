//! The webhook output against a local HTTP receiver that fails, stalls past the timeout,
//! goes away and comes back, across a restart of the host's output: every event of the
//! kinds asked for arrives at least once, in order, signed as documented (checked here with
//! HMAC-SHA256 computed independently), with one idempotency key per event.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use axum::routing::post;
use axum::Router;
use hmac::{Hmac, Mac};
use host::events::{Event, EventKind};
use host::output::webhook::{self, receivers};
use host::service::HostClock;
use host::site::Site;
use sha2::Sha256;
use tokio::sync::broadcast;

const SECRET: &str = "0123456789abcdef-webhook-secret";

/// What the receiver does with the next request.
#[derive(Debug, Clone, Copy)]
enum Behave {
    Fail,
    /// Answers 200, but only after the host's timeout.
    Stall,
}

#[derive(Debug, Clone)]
struct Got {
    key: String,
    kind: String,
    signature_ok: bool,
    body: serde_json::Value,
    answered: u16,
}

#[derive(Default)]
struct Receiver {
    script: Mutex<VecDeque<Behave>>,
    got: Mutex<Vec<Got>>,
}

async fn hook(State(r): State<Arc<Receiver>>, headers: HeaderMap, body: String) -> StatusCode {
    let h = |k: &str| {
        headers
            .get(k)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string()
    };
    let ts = h("x-ceiling-pose-timestamp");
    let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(SECRET.as_bytes()).unwrap();
    mac.update(format!("{ts}.{body}").as_bytes());
    let want = format!("sha256={}", hex::encode(mac.finalize().into_bytes()));
    let fresh = ts.parse::<u64>().is_ok_and(|t| {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs();
        now.abs_diff(t) < 60
    });
    let behave = r.script.lock().unwrap().pop_front();
    let answered = match behave {
        Some(Behave::Fail) => 503,
        _ => 200,
    };
    // Taken in on arrival: a stalled answer's event was received all the same.
    r.got.lock().unwrap().push(Got {
        key: h("idempotency-key"),
        kind: h("x-ceiling-pose-event"),
        signature_ok: h("x-ceiling-pose-signature") == want && fresh,
        body: serde_json::from_str(&body).unwrap(),
        answered,
    });
    if let Some(Behave::Stall) = behave {
        tokio::time::sleep(Duration::from_millis(2500)).await;
    }
    StatusCode::from_u16(answered).unwrap()
}

/// Serves the receiver on `addr` (port 0: any) until the handle is aborted.
async fn serve(addr: SocketAddr, r: Arc<Receiver>) -> (SocketAddr, tokio::task::JoinHandle<()>) {
    let listener = tokio::net::TcpListener::bind(addr).await.unwrap();
    let addr = listener.local_addr().unwrap();
    let app = Router::new().route("/hook", post(hook)).with_state(r);
    let task = tokio::spawn(async move {
        let _ = axum::serve(listener, app).await;
    });
    (addr, task)
}

fn event(id: u64, kind: EventKind) -> Arc<Event> {
    Arc::new(Event {
        id,
        time_us: i64::try_from(id).unwrap() * 1_000_000,
        track: Some(1),
        unit: None,
        zone: Some("bed-1".into()),
        kind,
        evidence: Vec::new(),
    })
}

fn fall() -> EventKind {
    EventKind::Fall {
        impact_us: 0,
        drop_m: 1.1,
        peak_speed_m_s: 2.9,
        head_m: 0.2,
        position: [1.0, 2.0],
    }
}

fn fall_cleared() -> EventKind {
    EventKind::FallCleared {
        fall_event: 1,
        down_s: 4.0,
    }
}

/// Waits until `ok(delivered uids)` holds.
async fn until(r: &Receiver, what: &str, ok: impl Fn(&[String]) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let delivered: Vec<String> = r
            .got
            .lock()
            .unwrap()
            .iter()
            .filter(|g| g.answered == 200)
            .map(|g| g.key.clone())
            .collect();
        if ok(&delivered) {
            return;
        }
        assert!(Instant::now() < deadline, "{what}: delivered {delivered:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_reach_a_failing_stalling_restarting_receiver_at_least_once_in_order() {
    let dir = std::env::temp_dir().join(format!("cp-webhook-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("hook.secret"), format!("{SECRET}\n")).unwrap();
    let rx = Arc::new(Receiver::default());
    rx.script
        .lock()
        .unwrap()
        .extend([Behave::Fail, Behave::Stall]);
    let (addr, server) = serve("127.0.0.1:0".parse().unwrap(), rx.clone()).await;
    let text = format!(
        "{}\n[[webhook]]\nname = \"nurse-call\"\nurl = \"http://{addr}/hook\"\nkinds = [\"fall\", \"fall_cleared\"]\nsecret_file = \"hook.secret\"\ntimeout_s = 1.0\nretry_max_s = 2.0\n",
        include_str!("../../../host/examples/site.toml")
    );
    let site = Site::parse(&text, &dir.join("site.toml")).unwrap();
    let outbox = dir.join("outbox");

    // First run: a fall (refused once, then stalled past the timeout, then delivered), a zone
    // entry nobody asked for, a fall cleared.
    let clock_a = HostClock::start();
    let (tx, events) = broadcast::channel(64);
    let hooks = receivers(&site.webhooks, &outbox, None).unwrap();
    let out = tokio::spawn(webhook::run(hooks, events, clock_a, Duration::from_secs(1)));
    tx.send(event(1, fall())).unwrap();
    tx.send(event(
        2,
        EventKind::ZoneEntered {
            entered_us: 0,
            occupancy: 1,
        },
    ))
    .unwrap();
    tx.send(event(3, fall_cleared())).unwrap();
    let (a1, a3) = (clock_a.event_uid(1), clock_a.event_uid(3));
    until(&rx, "the first run's events", |d| {
        d.contains(&a1) && d.contains(&a3)
    })
    .await;

    // The receiver goes away; a fall is raised; the host's output stops before it is back.
    server.abort();
    let _ = server.await;
    tx.send(event(4, fall())).unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    drop(tx);
    let stats = out.await.unwrap();
    assert_eq!(stats.len(), 1);
    assert_eq!(
        (stats[0].name.as_str(), stats[0].pending),
        ("nurse-call", 1)
    );
    let in_outbox = std::fs::read_dir(outbox.join("nurse-call"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().is_file())
        .count();
    assert_eq!(in_outbox, 1, "the undelivered fall is on disk");

    // The host starts again (a new run id) and so does the receiver: the stored fall goes
    // first, then the new run's event.
    let clock_b = HostClock::start();
    let (tx, events) = broadcast::channel(64);
    let hooks = receivers(&site.webhooks, &outbox, None).unwrap();
    let out = tokio::spawn(webhook::run(hooks, events, clock_b, Duration::from_secs(1)));
    let (_, server) = serve(addr, rx.clone()).await;
    tx.send(event(1, fall())).unwrap();
    let (a4, b1) = (clock_a.event_uid(4), clock_b.event_uid(1));
    until(&rx, "the stored and the new event", |d| {
        d.contains(&a4) && d.contains(&b1)
    })
    .await;
    drop(tx);
    let stats = out.await.unwrap();
    assert_eq!(stats[0].pending, 0);
    server.abort();

    let got = rx.got.lock().unwrap().clone();
    // Every request signed as documented, its key the event's uid, its kind asked for.
    for g in &got {
        assert!(g.signature_ok, "{g:?}");
        assert_eq!(g.body["uid"], g.key.as_str());
        assert_eq!(g.body["kind"], g.kind.as_str());
        assert_eq!(g.body["type"], "event");
        assert!(g.body["time"].as_str().unwrap().ends_with('Z'));
    }
    // In order, each event delivered; the stalled attempt arrived too: a duplicate with the
    // same key and body, as at-least-once allows.
    let mut first: Vec<&str> = Vec::new();
    for g in got.iter().filter(|g| g.answered == 200) {
        if !first.contains(&g.key.as_str()) {
            first.push(&g.key);
        }
    }
    assert_eq!(first, [&a1, &a3, &a4, &b1]);
    let of_a1: Vec<&Got> = got.iter().filter(|g| g.key == a1).collect();
    assert_eq!(
        of_a1.iter().map(|g| g.answered).collect::<Vec<_>>(),
        [503, 200, 200],
        "{of_a1:?}"
    );
    assert!(of_a1.iter().all(|g| g.body == of_a1[0].body));
    assert!(got.iter().all(|g| g.kind != "zone_entered"));
    let left = std::fs::read_dir(outbox.join("nurse-call"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().is_file())
        .count();
    assert_eq!(left, 0, "delivered events leave the outbox");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_webhook_settings_name_their_key_and_a_short_secret_stops_the_start() {
    let base = include_str!("../../../host/examples/site.toml");
    let hook = |extra: &str| {
        format!("{base}\n[[webhook]]\nname = \"a\"\nurl = \"https://x.example/h\"\nsecret_file = \"s\"\n{extra}")
    };
    let cases = [
        (
            hook("kinds = [\"falls\"]"),
            "webhook[0].kinds",
            "no event kind",
        ),
        (hook("timeout_s = 0.0"), "webhook[0].timeout_s", "> 0"),
        (
            hook("").replace("https://x.example/h", "ftp://x.example/h"),
            "webhook[0].url",
            "no http",
        ),
        (
            hook("").replace("name = \"a\"", "name = \"a/b\""),
            "webhook[0].name",
            "letters",
        ),
        (
            format!(
                "{}\n[[webhook]]\nname = \"a\"\nurl = \"http://y.example/\"\nsecret_file = \"t\"\n",
                hook("")
            ),
            "webhook[1].name",
            "used twice",
        ),
    ];
    for (text, key, what) in cases {
        let e = Site::parse(&text, std::path::Path::new("site.toml")).unwrap_err();
        assert_eq!(e.key(), Some(key), "{e}");
        assert!(e.to_string().contains(what), "{e}");
    }
    let dir = std::env::temp_dir().join(format!("cp-webhook-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("s"), "short\n").unwrap();
    let site = Site::parse(&hook(""), &dir.join("site.toml")).unwrap();
    assert_eq!(site.webhooks[0].secret_file, dir.join("s"));
    let e = receivers(&site.webhooks, &dir.join("outbox"), None).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("webhook a: secret_file") && msg.contains("at least 16"),
        "{msg}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
