//! The live dashboard: an HTTP server (axum) with one page and a WebSocket feed.
//!
//! ```text
//! Outputs (updates, events, health) -> feed task -> Hub --broadcast--> one task per browser
//!                                       10 Hz tracks |  '- snapshot: site, health, tracks,
//!                                                    |     the last events (new clients,
//!                                                    |     and clients that fell behind)
//! ```
//!
//! This module owns the hub, the feed task that turns the host's outputs into dashboard
//! messages, the HTTP routes and their access rules. The page itself (HTML, JS, CSS, no
//! external resources) lives in `assets/` and is compiled into the binary; [`floor`]
//! computes the floor plan it draws.
//!
//! Every WebSocket message is one [`Message`] of `host::output::json`, as text: `site` first,
//! then `health`, `tracks` and the recent `event`s, then live messages as they come.
//!
//! # A slow browser never stalls the host
//! The hub publishes into a bounded broadcast channel and never waits for a client. Each
//! client's task sends what it receives; if the client reads too slowly its queue overflows,
//! the task is told how many messages it missed and sends the current snapshot instead (it
//! drops to the latest state). A client that accepts nothing for
//! [`ServeConfig::send_timeout`] is disconnected.
//!
//! # Access
//! Bound to a loopback address the dashboard needs no token, but only answers requests whose
//! `Host` is a loopback name (so a web page elsewhere cannot reach it through DNS
//! rebinding). Bound to any other address it refuses to start without a token
//! ([`check_bind`]); the page and the data then need `?token=...` or an
//! `Authorization: Bearer ...` header. Static assets are served to anyone (they are in
//! the public binary and hold no data). A WebSocket whose `Origin` is not the page's own
//! host is refused: another site's script in the same browser cannot read the feed.

pub mod floor;

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use axum::extract::ws::{Message as WsMessage, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use tokio::sync::{broadcast, watch};

use crate::events::Event;
use crate::fusion::FusedUpdate;
use crate::output::json::{EventMessage, HealthMessage, Message, TracksMessage};
use crate::output::udp::TrackTable;
use crate::service::{HostClock, IngestReport};
use crate::site::Site;

/// A client that accepts no message for this long is disconnected (the default of
/// [`ServeConfig::send_timeout`]).
pub const SEND_TIMEOUT: Duration = Duration::from_secs(10);

/// The shortest token accepted: guessing must be hopeless.
pub const MIN_TOKEN_LEN: usize = 16;

const INDEX_HTML: &str = include_str!("assets/index.html");
const APP_JS: &str = include_str!("assets/app.js");
const STYLE_CSS: &str = include_str!("assets/style.css");

/// Why the dashboard will not start.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum AccessError {
    /// Not loopback and no token.
    #[error(
        "the dashboard at {0} would be reachable from other machines: give --dashboard-token \
         or --dashboard-token-file (or bind it to 127.0.0.1)"
    )]
    TokenRequired(SocketAddr),
    /// The token is too short or has characters that do not survive a URL.
    #[error(
        "the dashboard token must be at least {MIN_TOKEN_LEN} characters of A-Z a-z 0-9 - _ . ~"
    )]
    WeakToken,
}

/// Checks that the dashboard may listen on `addr` with `token`: any address other than
/// loopback needs one, and a token must be long and URL-safe.
///
/// # Errors
/// [`AccessError`], saying what to give.
pub fn check_bind(addr: SocketAddr, token: Option<&str>) -> Result<(), AccessError> {
    match token {
        Some(t) => {
            let url_safe = t
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"-_.~".contains(&b));
            if t.len() < MIN_TOKEN_LEN || !url_safe {
                return Err(AccessError::WeakToken);
            }
            Ok(())
        }
        None if addr.ip().is_loopback() => Ok(()),
        None => Err(AccessError::TokenRequired(addr)),
    }
}

#[derive(Debug, Default)]
struct Snapshot {
    site: Option<Utf8Bytes>,
    health: Option<Utf8Bytes>,
    tracks: Option<Utf8Bytes>,
    events: VecDeque<Utf8Bytes>,
}

impl Snapshot {
    fn messages(&self) -> Vec<Utf8Bytes> {
        let mut v: Vec<Utf8Bytes> = [&self.site, &self.health, &self.tracks]
            .into_iter()
            .flatten()
            .cloned()
            .collect();
        v.extend(self.events.iter().cloned());
        v
    }
}

#[derive(Debug)]
struct HubInner {
    tx: broadcast::Sender<Utf8Bytes>,
    snapshot: Mutex<Snapshot>,
    keep_events: usize,
    closed: watch::Sender<bool>,
    clients: AtomicUsize,
}

/// The dashboard's fan-out: the latest state for new clients and a broadcast of every
/// message for connected ones. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Hub(Arc<HubInner>);

impl Hub {
    /// A hub keeping `capacity` messages per client before the client counts as behind, and
    /// the last `keep_events` events for new clients.
    pub fn new(capacity: usize, keep_events: usize) -> Self {
        Hub(Arc::new(HubInner {
            tx: broadcast::channel(capacity.max(1)).0,
            snapshot: Mutex::new(Snapshot::default()),
            keep_events,
            closed: watch::channel(false).0,
            clients: AtomicUsize::new(0),
        }))
    }

    fn lock(&self) -> MutexGuard<'_, Snapshot> {
        // A panic elsewhere while holding the lock leaves a consistent snapshot (every
        // update is one assignment), so a poisoned lock is still good to use.
        self.0.snapshot.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Sends `m` to every client and keeps it for new ones (`update` messages are not kept:
    /// the next `tracks` message supersedes them). Never waits.
    pub fn publish(&self, m: &Message) {
        let text = Utf8Bytes::from(serde_json::to_string(m).unwrap_or_default());
        let mut s = self.lock();
        match m {
            Message::Site(_) => s.site = Some(text.clone()),
            Message::Health(_) => s.health = Some(text.clone()),
            Message::Tracks(_) => s.tracks = Some(text.clone()),
            Message::Event(_) => {
                s.events.push_back(text.clone());
                while s.events.len() > self.0.keep_events {
                    s.events.pop_front();
                }
            }
            Message::Update(_) => {}
        }
        // Sent under the lock, so a client that subscribes gets each message either in its
        // snapshot or from the channel, never neither.
        let _ = self.0.tx.send(text);
    }

    /// The current state as messages: site, health, tracks, then the recent events.
    pub fn snapshot(&self) -> Vec<String> {
        self.lock()
            .messages()
            .iter()
            .map(|m| m.as_str().to_string())
            .collect()
    }

    fn subscribe(&self) -> (Vec<Utf8Bytes>, broadcast::Receiver<Utf8Bytes>) {
        let s = self.lock();
        (s.messages(), self.0.tx.subscribe())
    }

    /// Browsers connected now.
    pub fn clients(&self) -> usize {
        self.0.clients.load(Ordering::Relaxed)
    }

    /// Ends the server and every client connection.
    pub fn close(&self) {
        self.0.closed.send_replace(true);
    }

    async fn closed(&self) {
        let mut rx = self.0.closed.subscribe();
        // Err: the sender is gone, which only happens with the hub itself.
        let _ = rx.wait_for(|c| *c).await;
    }
}

/// Turns the host's outputs into dashboard messages until the updates and events channels
/// close, then closes the hub: the floor plan (again when a unit's intrinsics become
/// known, and when `sites` brings a reloaded site file), every event as raised, health on
/// every report and the tracks `rate_hz` times a second.
#[allow(clippy::too_many_arguments)]
pub async fn feed(
    hub: Hub,
    site: Site,
    mut sites: watch::Receiver<Option<Arc<Site>>>,
    mut updates: broadcast::Receiver<Arc<FusedUpdate>>,
    mut events: broadcast::Receiver<Arc<Event>>,
    mut health: watch::Receiver<IngestReport>,
    clock: HostClock,
    rate_hz: f64,
) {
    let mut site = site;
    let mut intrinsics = BTreeMap::new();
    let mut sites_open = true;
    hub.publish(&Message::Site(floor::site_message(&site, &intrinsics)));
    // A report made before this task subscribed counts too (subscribing marks it seen).
    health.mark_changed();
    let mut table = TrackTable::default();
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz.clamp(0.5, 60.0)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut seq = 0u64;
    let (mut updates_open, mut events_open, mut health_open) = (true, true, true);
    while updates_open || events_open {
        tokio::select! {
            r = updates.recv(), if updates_open => match r {
                Ok(u) => table.apply(&u),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::debug!(skipped = n, "dashboard feed fell behind the tracks");
                }
                Err(broadcast::error::RecvError::Closed) => updates_open = false,
            },
            r = events.recv(), if events_open => match r {
                Ok(e) => hub.publish(&Message::Event(EventMessage::new((*e).clone(), &clock))),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(skipped = n, "dashboard feed lost events");
                }
                Err(broadcast::error::RecvError::Closed) => events_open = false,
            },
            r = sites.changed(), if sites_open => match r {
                Ok(()) => {
                    let reloaded = sites.borrow_and_update().clone();
                    if let Some(s) = reloaded {
                        site = (*s).clone();
                        hub.publish(&Message::Site(floor::site_message(&site, &intrinsics)));
                    }
                }
                Err(_) => sites_open = false,
            },
            r = health.changed(), if health_open => match r {
                Ok(()) => {
                    let report = health.borrow_and_update().clone();
                    let now: BTreeMap<_, _> = report
                        .units
                        .iter()
                        .filter_map(|u| Some((u.unit, u.hello?.intrinsics)))
                        .collect();
                    if now != intrinsics {
                        intrinsics = now;
                        hub.publish(&Message::Site(floor::site_message(&site, &intrinsics)));
                    }
                    hub.publish(&Message::Health(HealthMessage::new(&site, &report)));
                }
                Err(_) => health_open = false,
            },
            _ = tick.tick() => {
                let now = i64::try_from(clock.now_us()).unwrap_or(i64::MAX);
                hub.publish(&Message::Tracks(TracksMessage::at(&site.name, seq, now, &clock, table.current())));
                seq += 1;
            }
        }
    }
    hub.close();
}

/// How the server answers.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// The token clients must show; none: loopback clients only.
    pub token: Option<String>,
    /// Browsers served at once; more are told to come back later (503).
    pub max_clients: usize,
    /// A client that accepts no message for this long is disconnected.
    pub send_timeout: Duration,
    /// Serves `/metrics` (with the same access rules as the data) and `/healthz` (open:
    /// it tells nothing about the ward) too.
    pub metrics: Option<crate::metrics::Metrics>,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            token: None,
            max_clients: 64,
            send_timeout: SEND_TIMEOUT,
            metrics: None,
        }
    }
}

#[derive(Clone)]
struct App {
    hub: Hub,
    cfg: Arc<ServeConfig>,
}

/// Serves the dashboard on `listener` until the hub is closed.
///
/// # Errors
/// Only if accepting connections fails for good.
pub async fn serve(
    listener: tokio::net::TcpListener,
    hub: Hub,
    cfg: ServeConfig,
) -> std::io::Result<()> {
    let app = App {
        hub: hub.clone(),
        cfg: Arc::new(cfg),
    };
    let router = Router::new()
        .route("/", get(index))
        .route("/state.json", get(state))
        .route("/ws", get(ws))
        .route("/assets/app.js", get(|| asset("text/javascript", APP_JS)))
        .route("/assets/style.css", get(|| asset("text/css", STYLE_CSS)))
        .route("/metrics", get(metrics))
        .route("/healthz", get(healthz))
        .with_state(app);
    axum::serve(listener, router)
        .with_graceful_shutdown(async move { hub.closed().await })
        .await
}

type Params = Query<HashMap<String, String>>;

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The host name of a `Host` header value or of an origin's authority, without the port.
fn host_name(authority: &str) -> &str {
    match authority.strip_prefix('[') {
        Some(rest) => rest.split(']').next().unwrap_or(""),
        None => authority.rsplit_once(':').map_or(authority, |(h, _)| h),
    }
}

fn is_loopback_name(name: &str) -> bool {
    name.eq_ignore_ascii_case("localhost")
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

fn refuse(code: StatusCode, why: &'static str) -> Response {
    (
        code,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        why,
    )
        .into_response()
}

/// Whether the request may see the data: the token when there is one, a loopback `Host`
/// when there is none.
fn authorize(app: &App, headers: &HeaderMap, q: &HashMap<String, String>) -> Result<(), Response> {
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    match &app.cfg.token {
        None if is_loopback_name(host_name(host)) => Ok(()),
        None => Err(refuse(
            StatusCode::FORBIDDEN,
            "this dashboard only answers on a loopback address\n",
        )),
        Some(token) => {
            let bearer = headers
                .get(header::AUTHORIZATION)
                .and_then(|h| h.to_str().ok())
                .and_then(|h| h.strip_prefix("Bearer "));
            let given = bearer.or(q.get("token").map(String::as_str));
            match given {
                Some(g) if constant_time_eq(g.as_bytes(), token.as_bytes()) => Ok(()),
                _ => Err(refuse(
                    StatusCode::UNAUTHORIZED,
                    "a valid token is needed: add ?token=... to the address\n",
                )),
            }
        }
    }
}

fn no_store(mut r: Response) -> Response {
    let h = r.headers_mut();
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    // The token may be in the address: never pass it on to another site.
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    r
}

async fn index(State(app): State<App>, headers: HeaderMap, Query(q): Params) -> Response {
    if let Err(r) = authorize(&app, &headers, &q) {
        return r;
    }
    let mut r = (
        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
        INDEX_HTML,
    )
        .into_response();
    r.headers_mut().insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'self'; connect-src 'self'; img-src 'self' data:; frame-ancestors 'none'",
        ),
    );
    no_store(r)
}

async fn state(State(app): State<App>, headers: HeaderMap, Query(q): Params) -> Response {
    if let Err(r) = authorize(&app, &headers, &q) {
        return r;
    }
    // The snapshot's messages are JSON already: join them into an array.
    let body = format!("[{}]", app.hub.snapshot().join(","));
    no_store(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

async fn metrics(State(app): State<App>, headers: HeaderMap, Query(q): Params) -> Response {
    if let Err(r) = authorize(&app, &headers, &q) {
        return r;
    }
    match &app.cfg.metrics {
        Some(m) => no_store(crate::metrics::metrics_response(m)),
        None => refuse(StatusCode::NOT_FOUND, "no metrics on this server\n"),
    }
}

async fn healthz(State(app): State<App>) -> Response {
    no_store(crate::metrics::health_response(app.cfg.metrics.as_ref()))
}

async fn asset(kind: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, kind),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        body,
    )
        .into_response()
}

async fn ws(
    State(app): State<App>,
    headers: HeaderMap,
    Query(q): Params,
    upgrade: WebSocketUpgrade,
) -> Response {
    if let Err(r) = authorize(&app, &headers, &q) {
        return r;
    }
    // Browsers always send Origin on a WebSocket: it must be this server's own page.
    if let Some(origin) = headers.get(header::ORIGIN) {
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
        let authority = origin
            .to_str()
            .ok()
            .and_then(|o| o.split_once("://"))
            .map(|(_, a)| a);
        let same = matches!((authority, host), (Some(a), Some(h)) if a.eq_ignore_ascii_case(h));
        if !same {
            return refuse(
                StatusCode::FORBIDDEN,
                "WebSocket from another site's page refused\n",
            );
        }
    }
    let clients = &app.hub.0.clients;
    if clients.fetch_add(1, Ordering::SeqCst) >= app.cfg.max_clients {
        clients.fetch_sub(1, Ordering::SeqCst);
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            "too many dashboard clients\n",
        );
    }
    let hub = app.hub.clone();
    let timeout = app.cfg.send_timeout;
    upgrade
        .max_message_size(64 * 1024)
        .on_failed_upgrade({
            let hub = hub.clone();
            move |_| {
                hub.0.clients.fetch_sub(1, Ordering::SeqCst);
            }
        })
        .on_upgrade(move |socket| async move {
            client(socket, &hub, timeout).await;
            hub.0.clients.fetch_sub(1, Ordering::SeqCst);
        })
}

/// Sends `m`, giving up on a client that takes longer than `timeout`.
async fn send(socket: &mut WebSocket, m: Utf8Bytes, timeout: Duration) -> bool {
    matches!(
        tokio::time::timeout(timeout, socket.send(WsMessage::Text(m))).await,
        Ok(Ok(()))
    )
}

async fn client(mut socket: WebSocket, hub: &Hub, timeout: Duration) {
    let (first, mut rx) = hub.subscribe();
    for m in first {
        if !send(&mut socket, m, timeout).await {
            return;
        }
    }
    let closed = hub.closed();
    tokio::pin!(closed);
    loop {
        tokio::select! {
            r = rx.recv() => match r {
                Ok(m) => {
                    if !send(&mut socket, m, timeout).await {
                        return;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    // Behind: skip what was missed and catch up from the current state.
                    tracing::debug!(skipped = n, "dashboard client fell behind");
                    let (now, fresh) = hub.subscribe();
                    rx = fresh;
                    for m in now {
                        if !send(&mut socket, m, timeout).await {
                            return;
                        }
                    }
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            m = socket.recv() => match m {
                // The page sends nothing; pings are answered underneath.
                Some(Ok(WsMessage::Close(_))) | Some(Err(_)) | None => return,
                Some(Ok(_)) => {}
            },
            () = &mut closed => break,
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(1), socket.send(WsMessage::Close(None))).await;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tracks(seq: u64) -> Message {
        Message::Tracks(TracksMessage::at(
            "s",
            seq,
            0,
            &HostClock::start(),
            Vec::new(),
        ))
    }

    #[test]
    fn only_loopback_goes_without_a_token() {
        let lo: SocketAddr = "127.0.0.1:8080".parse().unwrap();
        let lo6: SocketAddr = "[::1]:8080".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        let lan: SocketAddr = "192.0.2.7:8080".parse().unwrap();
        assert_eq!(check_bind(lo, None), Ok(()));
        assert_eq!(check_bind(lo6, None), Ok(()));
        assert_eq!(check_bind(any, None), Err(AccessError::TokenRequired(any)));
        assert_eq!(check_bind(lan, None), Err(AccessError::TokenRequired(lan)));
        let good = "0123456789abcdef-XYZ";
        assert_eq!(check_bind(any, Some(good)), Ok(()));
        assert_eq!(check_bind(any, Some("short")), Err(AccessError::WeakToken));
        assert_eq!(
            check_bind(lo, Some("0123456789abcdef&x=1")),
            Err(AccessError::WeakToken)
        );
        let msg = AccessError::TokenRequired(any).to_string();
        assert!(msg.contains("--dashboard-token"), "{msg}");
    }

    #[test]
    fn host_names_and_loopback() {
        assert_eq!(host_name("127.0.0.1:8080"), "127.0.0.1");
        assert_eq!(host_name("[::1]:8080"), "::1");
        assert_eq!(host_name("localhost"), "localhost");
        assert!(is_loopback_name("LOCALHOST") && is_loopback_name("127.3.4.5"));
        assert!(is_loopback_name("::1"));
        assert!(!is_loopback_name("evil.example") && !is_loopback_name("10.0.0.1"));
        assert!(!is_loopback_name(""));
    }

    #[test]
    fn the_snapshot_keeps_the_latest_of_each_and_the_last_events() {
        let hub = Hub::new(8, 2);
        hub.publish(&tracks(1));
        hub.publish(&tracks(2));
        for id in 1..=3 {
            let e = Event {
                id,
                time_us: 0,
                track: Some(1),
                unit: None,
                zone: None,
                kind: crate::events::EventKind::FallCleared {
                    fall_event: 0,
                    down_s: 1.0,
                },
                evidence: Vec::new(),
            };
            hub.publish(&Message::Event(EventMessage::new(e, &HostClock::start())));
        }
        let snap: Vec<serde_json::Value> = hub
            .snapshot()
            .iter()
            .map(|m| serde_json::from_str(m).unwrap())
            .collect();
        assert_eq!(snap.len(), 3, "{snap:?}");
        assert_eq!(
            (snap[0]["type"].as_str(), snap[0]["seq"].as_u64()),
            (Some("tracks"), Some(2))
        );
        assert_eq!(snap[1]["id"], 2);
        assert_eq!(snap[2]["id"], 3);
    }

    #[tokio::test]
    async fn a_lagging_subscriber_is_told_and_the_publisher_never_waits() {
        let hub = Hub::new(4, 10);
        let (first, mut rx) = hub.subscribe();
        assert!(first.is_empty());
        // Nobody reads: publishing still returns at once, a hundred times.
        for seq in 0..100 {
            hub.publish(&tracks(seq));
        }
        match rx.recv().await {
            Err(broadcast::error::RecvError::Lagged(n)) => assert_eq!(n, 96),
            other => panic!("expected a lag, got {other:?}"),
        }
        // What the client task then sends: the snapshot, whose tracks are the latest.
        let (now, _) = hub.subscribe();
        let v: serde_json::Value = serde_json::from_str(now[0].as_str()).unwrap();
        assert_eq!(v["seq"], 99);
    }
}
