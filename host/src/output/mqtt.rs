//! The MQTT output: tracks, events and unit health published to a broker, for sites with
//! many rooms and wards whose systems already share one bus.
//!
//! Topics, under `<prefix>/<site>/<room>` (`ceiling-pose/ward-3-east/bay-1` for example):
//!
//! | topic | payload | QoS | retained |
//! |---|---|---|---|
//! | `.../status` | `{"state": "online" / "offline", ...}` ([`StatusPayload`]); the broker publishes the offline one as the host's last will | `qos_health` | yes |
//! | `.../tracks` | a `tracks` message of [`super::json`], `tracks_rate_hz` times a second | `qos_tracks` (0) | no |
//! | `.../events/<kind>` | an `event` message, as it is raised | `qos_events` (1) | no |
//! | `.../health` | a `health` message (ingest counters, every unit) | `qos_health` | yes |
//! | `.../units/<unit id>/health` | one unit's health ([`UnitHealthPayload`]) | `qos_health` | yes |
//!
//! This module owns the topic layout, the payloads and the connection (TCP, or TLS with
//! rustls: the broker checked against `ca_file` or the system's CAs, an optional client
//! certificate): one task drives
//! rumqttc's event loop and reconnects by itself (waits doubling from 0.5 s to
//! `reconnect_max_s`); the publishing loop never waits for the broker. While the broker is
//! away, tracks are dropped (the next ones supersede them), events are kept (the newest
//! [`EVENT_BACKLOG`]) and sent on reconnection, and after every (re)connection the status
//! and the latest health are published again, since a restarted broker may have lost its
//! retained messages.
//!
//! Events are delivered at least once: a connection can die with events handed over but not
//! yet acknowledged, and the host notices only when the socket fails (at once when the
//! broker closes it, up to 1.5 keep-alives on a silent network). So on every reconnection
//! the events of that last stretch ([`resend_window`]) are sent again; receivers drop
//! duplicates by the event's `uid` (unique across host restarts).

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use rumqttc::{AsyncClient, Event as MqttEvent, LastWill, MqttOptions, Packet, QoS};
use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, watch};

use super::json::{EventMessage, HealthMessage, Message, TracksMessage, UnitHealthJson};
use super::udp::{encode_event, TrackTable};
use crate::events::Event;
use crate::fusion::FusedUpdate;
use crate::metrics::OutputMetrics;
use crate::service::{HostClock, IngestReport};
use crate::site::{MqttSettings, Site};

/// Events kept while the broker is unreachable; older ones are dropped first.
pub const EVENT_BACKLOG: usize = 1000;

/// Largest payload sent, bytes (an event's evidence is thinned to fit).
pub const MAX_PAYLOAD: usize = 64 * 1024;

/// How far back events are sent again after a reconnection: the longest a dead connection
/// can go unnoticed (1.5 keep-alives) and a margin.
pub fn resend_window(settings: &MqttSettings) -> Duration {
    Duration::from_secs_f64(1.5 * f64::from(settings.keep_alive_s) + 5.0)
}

/// Why the MQTT output could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum MqttError {
    /// The password file could not be read.
    #[error("mqtt.password_file {}: {source}", path.display())]
    Password {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A TLS file (CA, client certificate or key) could not be read or used.
    #[error("mqtt.{key} {}: {why}", path.display())]
    Tls {
        /// The site file's key.
        key: &'static str,
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        why: String,
    },
    /// No CA to check the broker against: no `ca_file` and an empty system store.
    #[error("mqtt.tls: no ca_file and no CA certificates in the system store")]
    NoRoots,
}

/// The rustls client configuration of `settings`: the broker checked against `ca_file` (or
/// the system's CAs), the client certificate if given.
///
/// # Errors
/// [`MqttError::Tls`] naming the file that could not be read or used.
pub fn tls_config(settings: &MqttSettings) -> Result<rustls::ClientConfig, MqttError> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let certs = |key: &'static str, path: &std::path::Path| {
        let err = |why: String| MqttError::Tls {
            key,
            path: path.to_path_buf(),
            why,
        };
        let certs = CertificateDer::pem_file_iter(path)
            .map_err(|e| err(e.to_string()))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| err(e.to_string()))?;
        if certs.is_empty() {
            return Err(err("no certificate in the file".into()));
        }
        Ok(certs)
    };
    let mut roots = rustls::RootCertStore::empty();
    match &settings.ca_file {
        Some(path) => {
            for c in certs("ca_file", path)? {
                roots.add(c).map_err(|e| MqttError::Tls {
                    key: "ca_file",
                    path: path.clone(),
                    why: e.to_string(),
                })?;
            }
        }
        None => {
            let found = rustls_native_certs::load_native_certs();
            roots.add_parsable_certificates(found.certs);
            if roots.is_empty() {
                return Err(MqttError::NoRoots);
            }
        }
    }
    #[allow(deprecated)] // *ring*: see `crate::output::install_tls_provider`.
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let builder = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| MqttError::Tls {
            key: "tls",
            path: Default::default(),
            why: e.to_string(),
        })?
        .with_root_certificates(roots);
    match (&settings.client_cert_file, &settings.client_key_file) {
        (Some(cert), Some(key)) => {
            let chain = certs("client_cert_file", cert)?;
            let k = PrivateKeyDer::from_pem_file(key).map_err(|e| MqttError::Tls {
                key: "client_key_file",
                path: key.clone(),
                why: e.to_string(),
            })?;
            builder
                .with_client_auth_cert(chain, k)
                .map_err(|e| MqttError::Tls {
                    key: "client_key_file",
                    path: key.clone(),
                    why: format!("does not fit the client certificate: {e}"),
                })
        }
        _ => Ok(builder.with_no_client_auth()),
    }
}

/// The topics of one host (one room of a site).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    base: String,
}

impl Topics {
    /// The topics of `site` under `settings`' prefix and room.
    pub fn new(settings: &MqttSettings, site: &str) -> Self {
        Topics {
            base: format!("{}/{site}/{}", settings.topic_prefix, settings.room),
        }
    }

    /// `<prefix>/<site>/<room>`.
    pub fn base(&self) -> &str {
        &self.base
    }

    /// The host's online / offline status (retained; also the last will).
    pub fn status(&self) -> String {
        format!("{}/status", self.base)
    }

    /// The periodic tracks.
    pub fn tracks(&self) -> String {
        format!("{}/tracks", self.base)
    }

    /// Events of one kind (`fall`, `bed_exit`, ...).
    pub fn event(&self, kind: &str) -> String {
        format!("{}/events/{kind}", self.base)
    }

    /// Ingest counters and every unit's health (retained).
    pub fn health(&self) -> String {
        format!("{}/health", self.base)
    }

    /// One unit's health (retained).
    pub fn unit_health(&self, unit: u16) -> String {
        format!("{}/units/{unit}/health", self.base)
    }
}

/// The host's status message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusPayload {
    /// `online` or `offline`.
    pub state: String,
    /// The site's name.
    pub site: String,
    /// The room's topic level.
    pub room: String,
    /// The host's version.
    pub host_version: String,
    /// Why offline: `stopped` (a clean shutdown) or `connection_lost` (the last will).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Wall-clock time of the message, Unix ms (none in the last will: it was written at
    /// connection time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unix_ms: Option<u64>,
}

/// One unit's health on its own topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitHealthPayload {
    /// The site's name.
    pub site: String,
    /// The room's topic level.
    pub room: String,
    /// Wall-clock time, Unix ms.
    pub unix_ms: u64,
    /// The health.
    #[serde(flatten)]
    pub health: UnitHealthJson,
}

fn qos(level: u8) -> QoS {
    match level {
        0 => QoS::AtMostOnce,
        1 => QoS::AtLeastOnce,
        _ => QoS::ExactlyOnce,
    }
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

fn status(settings: &MqttSettings, site: &str, state: &str, reason: Option<&str>) -> Vec<u8> {
    let s = StatusPayload {
        state: state.to_string(),
        site: site.to_string(),
        room: settings.room.clone(),
        host_version: env!("CARGO_PKG_VERSION").to_string(),
        reason: reason.map(str::to_string),
        unix_ms: (state == "online" || reason == Some("stopped")).then(unix_ms),
    };
    serde_json::to_vec(&s).unwrap_or_default()
}

/// The client options for `settings`: client id, keep-alive, TLS, credentials (the password
/// read from its file) and the last will.
///
/// # Errors
/// [`MqttError::Password`] if the password file cannot be read, [`MqttError::Tls`] or
/// [`MqttError::NoRoots`] for TLS that cannot be set up.
pub fn options(settings: &MqttSettings, site: &str) -> Result<MqttOptions, MqttError> {
    let mut o = MqttOptions::new(
        settings.client_id_for(site),
        settings.host.clone(),
        settings.port,
    );
    // The site file's check keeps this at 5 s or more (rumqttc refuses under 1 s).
    o.set_keep_alive(Duration::from_secs(u64::from(settings.keep_alive_s.max(5))));
    o.set_clean_session(true);
    o.set_max_packet_size(MAX_PAYLOAD * 2, MAX_PAYLOAD * 2);
    let topics = Topics::new(settings, site);
    o.set_last_will(LastWill::new(
        topics.status(),
        status(settings, site, "offline", Some("connection_lost")),
        qos(settings.qos_health),
        true,
    ));
    if settings.tls {
        let cfg = tls_config(settings)?;
        o.set_transport(rumqttc::Transport::tls_with_config(
            rumqttc::TlsConfiguration::Rustls(Arc::new(cfg)),
        ));
    }
    if let Some(user) = &settings.username {
        let password = match &settings.password_file {
            Some(path) => std::fs::read_to_string(path)
                .map_err(|source| MqttError::Password {
                    path: path.clone(),
                    source,
                })?
                .lines()
                .next()
                .unwrap_or("")
                .to_string(),
            None => String::new(),
        };
        o.set_credentials(user.clone(), password);
    }
    Ok(o)
}

/// Counters of the MQTT output, for the log at the end.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MqttStats {
    /// Connections made (the first and every reconnection).
    pub connections: u64,
    /// Messages handed to the client.
    pub published: u64,
    /// Messages dropped: the client's queue was full, or events beyond the backlog.
    pub dropped: u64,
}

/// Drives the connection: polls the event loop, and on failure waits and polls again (which
/// reconnects). Every connection bumps `connected`'s generation; a lost one sets it to none.
/// Ends after our own DISCONNECT, or as soon as the publishing loop is gone (ended or
/// aborted): dropping the event loop then closes the socket without a DISCONNECT, so the
/// broker publishes the last will.
async fn drive(
    mut eventloop: rumqttc::EventLoop,
    connected: watch::Sender<Option<u64>>,
    reconnect_max: Duration,
) {
    let mut generation = 0u64;
    let mut wait = Duration::from_millis(500);
    loop {
        let polled = tokio::select! {
            r = eventloop.poll() => r,
            () = connected.closed() => return,
        };
        match polled {
            Ok(MqttEvent::Incoming(Packet::ConnAck(ack))) => {
                if ack.code == rumqttc::ConnectReturnCode::Success {
                    generation += 1;
                    wait = Duration::from_millis(500);
                    tracing::info!(generation, "MQTT connected");
                    connected.send_replace(Some(generation));
                } else {
                    tracing::warn!(code = ?ack.code, "MQTT broker refused the connection");
                }
            }
            Ok(MqttEvent::Outgoing(rumqttc::Outgoing::Disconnect)) => {
                // Our own clean disconnect: flush it, then stop.
                let _ = tokio::time::timeout(Duration::from_secs(2), eventloop.poll()).await;
                connected.send_replace(None);
                return;
            }
            Ok(_) => {}
            Err(e) => {
                if connected.borrow().is_some() {
                    tracing::warn!(cause = %e, "MQTT connection lost; reconnecting");
                } else {
                    tracing::debug!(cause = %e, wait_ms = wait.as_millis() as u64, "MQTT connect failed");
                }
                connected.send_replace(None);
                tokio::select! {
                    () = tokio::time::sleep(wait) => {}
                    () = connected.closed() => return,
                }
                wait = (wait * 2).min(reconnect_max);
            }
        }
    }
}

/// Publishes until the updates and events channels close, then says offline (retained) and
/// disconnects. Reconnects by itself; never blocks the host.
///
/// # Errors
/// Only [`MqttError`] from setting up the options; broker trouble is logged and survived.
pub async fn run(
    site: Site,
    settings: MqttSettings,
    mut updates: broadcast::Receiver<Arc<FusedUpdate>>,
    mut events: broadcast::Receiver<Arc<Event>>,
    mut health: watch::Receiver<IngestReport>,
    clock: HostClock,
    metrics: OutputMetrics,
) -> Result<MqttStats, MqttError> {
    let opts = options(&settings, &site.name)?;
    let topics = Topics::new(&settings, &site.name);
    tracing::info!(
        broker = %format_args!("{}:{}", settings.host, settings.port),
        topics = %format_args!("{}/#", topics.base()),
        "MQTT output"
    );
    // Room for a burst of events and a round of health between two polls of the event loop.
    let (client, eventloop) = AsyncClient::new(opts, 1024);
    let (conn_tx, mut conn) = watch::channel(None);
    let reconnect_max = Duration::from_secs_f64(settings.reconnect_max_s.clamp(0.5, 3600.0));
    let driver = tokio::spawn(drive(eventloop, conn_tx, reconnect_max));

    let mut out = Publisher {
        client,
        stats: MqttStats::default(),
        metrics,
    };
    let mut table = TrackTable::default();
    let mut ha = settings
        .discovery
        .then(|| super::ha::Discovery::new(&site, &settings));
    let mut backlog: VecDeque<Arc<Event>> = VecDeque::new();
    // Events handed to the client lately, to send again after a reconnection.
    let mut recent: VecDeque<(tokio::time::Instant, Arc<Event>)> = VecDeque::new();
    let window = resend_window(&settings);
    let mut backlog_dropped = 0u64;
    // A report made before this task subscribed counts too (subscribing marks it seen).
    let mut latest: Option<IngestReport> =
        Some(health.borrow_and_update().clone()).filter(|r| *r != IngestReport::default());
    let period = |hz: f64| Duration::from_secs_f64(1.0 / hz.clamp(0.01, 100.0));
    let mut tracks_tick = tokio::time::interval(period(settings.tracks_rate_hz));
    let mut health_tick = tokio::time::interval(period(1.0 / settings.health_every_s));
    tracks_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    health_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut seq = 0u64;
    let (mut updates_open, mut events_open, mut health_open) = (true, true, true);
    let event_payload = |e: &Event| encode_event(e, &clock, MAX_PAYLOAD);
    let health_payloads = |r: &IngestReport| {
        let h = HealthMessage::new(&site, r);
        let now = unix_ms();
        let mut out = vec![(topics.health(), Message::Health(h.clone()).to_json())];
        for u in h.units {
            let p = UnitHealthPayload {
                site: site.name.clone(),
                room: settings.room.clone(),
                unix_ms: now,
                health: u,
            };
            out.push((
                topics.unit_health(p.health.unit),
                serde_json::to_vec(&p).unwrap_or_default(),
            ));
        }
        out
    };
    while updates_open || events_open {
        let online = conn.borrow().is_some();
        out.metrics.connected.set(i64::from(online));
        out.metrics
            .backlog
            .set(i64::try_from(backlog.len()).unwrap_or(i64::MAX));
        tokio::select! {
            r = updates.recv(), if updates_open => match r {
                Ok(u) => table.apply(&u),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::debug!(skipped = n, "MQTT output fell behind the tracks");
                }
                Err(broadcast::error::RecvError::Closed) => updates_open = false,
            },
            r = events.recv(), if events_open => match r {
                Ok(e) if online => {
                    if let Some(ha) = ha.as_mut() {
                        for (t, p) in ha.on_event(&e, &clock) {
                            out.publish(t, settings.qos_health, true, p);
                        }
                    }
                    out.publish(topics.event(e.kind.name()), settings.qos_events, false, event_payload(&e));
                    let now = tokio::time::Instant::now();
                    recent.push_back((now, e));
                    while recent.front().is_some_and(|(t, _)| now.duration_since(*t) > window) {
                        recent.pop_front();
                    }
                }
                Ok(e) => {
                    // The states catch up at the next connection.
                    if let Some(ha) = ha.as_mut() {
                        ha.on_event(&e, &clock);
                    }
                    backlog.push_back(e);
                    if backlog.len() > EVENT_BACKLOG {
                        backlog.pop_front();
                        backlog_dropped += 1;
                        out.metrics.dropped.inc();
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(skipped = n, "MQTT output lost events");
                }
                Err(broadcast::error::RecvError::Closed) => events_open = false,
            },
            r = health.changed(), if health_open => match r {
                Ok(()) => latest = Some(health.borrow_and_update().clone()),
                Err(_) => health_open = false,
            },
            r = conn.changed() => {
                if r.is_err() {
                    // The driver ended (it only does on our disconnect): nothing more to do.
                    break;
                }
                let generation = *conn.borrow_and_update();
                if generation.is_some() {
                    out.stats.connections += 1;
                    out.publish(topics.status(), settings.qos_health, true, status(&settings, &site.name, "online", None));
                    if let Some(ha) = &ha {
                        for (t, p) in ha.configs().into_iter().chain(ha.states(&clock)) {
                            out.publish(t, settings.qos_health, true, p);
                        }
                    }
                    if let Some(r) = &latest {
                        for (t, p) in health_payloads(r) {
                            out.publish(t, settings.qos_health, true, p);
                        }
                    }
                    let now = tokio::time::Instant::now();
                    while recent.front().is_some_and(|(t, _)| now.duration_since(*t) > window) {
                        recent.pop_front();
                    }
                    if !(backlog.is_empty() && recent.is_empty()) {
                        tracing::info!(
                            again = recent.len(),
                            held = backlog.len(),
                            "MQTT: sending the events of the last connection again and those raised while disconnected"
                        );
                    }
                    for (_, e) in &recent {
                        out.publish(topics.event(e.kind.name()), settings.qos_events, false, event_payload(e));
                    }
                    while let Some(e) = backlog.pop_front() {
                        out.publish(topics.event(e.kind.name()), settings.qos_events, false, event_payload(&e));
                        recent.push_back((now, e));
                    }
                }
            }
            _ = tracks_tick.tick() => {
                if online {
                    let now = i64::try_from(clock.now_us()).unwrap_or(i64::MAX);
                    let m = Message::Tracks(TracksMessage::at(&site.name, seq, now, &clock, table.current()));
                    out.publish(topics.tracks(), settings.qos_tracks, false, m.to_json());
                }
                // Counted whether sent or not: a gap in seq shows what a subscriber missed.
                seq += 1;
            }
            _ = health_tick.tick() => {
                if let (true, Some(r)) = (online, &latest) {
                    for (t, p) in health_payloads(r) {
                        out.publish(t, settings.qos_health, true, p);
                    }
                }
            }
        }
    }
    out.stats.dropped += backlog_dropped;
    if conn.borrow().is_some() {
        out.publish(
            topics.status(),
            settings.qos_health,
            true,
            status(&settings, &site.name, "offline", Some("stopped")),
        );
    }
    // Sends what is queued, then the DISCONNECT (so the broker does not publish the will).
    let _ = out.client.try_disconnect();
    if tokio::time::timeout(Duration::from_secs(3), driver)
        .await
        .is_err()
    {
        tracing::warn!("MQTT: the broker did not take the last messages in time");
    }
    Ok(out.stats)
}

/// The client and its counters.
struct Publisher {
    client: AsyncClient,
    stats: MqttStats,
    metrics: OutputMetrics,
}

impl Publisher {
    /// Hands one message to the client without waiting: a full queue drops it.
    fn publish(&mut self, topic: String, q: u8, retain: bool, payload: Vec<u8>) {
        match self.client.try_publish(topic, qos(q), retain, payload) {
            Ok(()) => {
                self.stats.published += 1;
                self.metrics.delivered.inc();
            }
            Err(_) => {
                self.stats.dropped += 1;
                self.metrics.dropped.inc();
            }
        }
    }
}

/// The topics and payloads a subscriber sees, parsed back: for tests and tools.
#[derive(Debug, Clone, PartialEq)]
pub enum Received {
    /// `.../status`.
    Status(StatusPayload),
    /// `.../tracks`.
    Tracks(TracksMessage),
    /// `.../events/<kind>`.
    Event(Box<EventMessage>),
    /// `.../health`.
    Health(HealthMessage),
    /// `.../units/<id>/health`.
    UnitHealth(u16, UnitHealthPayload),
}

impl Topics {
    /// Parses a message on one of these topics; none for other topics or bad payloads.
    pub fn parse(&self, topic: &str, payload: &[u8]) -> Option<Received> {
        let rest = topic.strip_prefix(&self.base)?.strip_prefix('/')?;
        let parts: Vec<&str> = rest.split('/').collect();
        let msg = || Message::from_json(payload).ok();
        match parts.as_slice() {
            ["status"] => serde_json::from_slice(payload).ok().map(Received::Status),
            ["tracks"] => match msg()? {
                Message::Tracks(t) => Some(Received::Tracks(t)),
                _ => None,
            },
            ["events", kind] => match msg()? {
                Message::Event(e) if e.event.kind.name() == *kind => {
                    Some(Received::Event(Box::new(e)))
                }
                _ => None,
            },
            ["health"] => match msg()? {
                Message::Health(h) => Some(Received::Health(h)),
                _ => None,
            },
            ["units", id, "health"] => {
                let id: u16 = id.parse().ok()?;
                let p: UnitHealthPayload = serde_json::from_slice(payload).ok()?;
                (p.health.unit == id).then_some(Received::UnitHealth(id, p))
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn settings() -> MqttSettings {
        let text = include_str!("../../examples/site.toml").to_string()
            + "\n[mqtt]\nhost = \"broker.invalid\"\nroom = \"bay-1\"\n";
        Site::parse(&text, Path::new("/etc/ceiling-pose/site.toml"))
            .unwrap()
            .mqtt
            .unwrap()
    }

    #[test]
    fn the_topic_layout() {
        let s = settings();
        let t = Topics::new(&s, "ward-3-east");
        assert_eq!(t.base(), "ceiling-pose/ward-3-east/bay-1");
        assert_eq!(t.status(), "ceiling-pose/ward-3-east/bay-1/status");
        assert_eq!(t.tracks(), "ceiling-pose/ward-3-east/bay-1/tracks");
        assert_eq!(
            t.event("fall"),
            "ceiling-pose/ward-3-east/bay-1/events/fall"
        );
        assert_eq!(t.health(), "ceiling-pose/ward-3-east/bay-1/health");
        assert_eq!(
            t.unit_health(12),
            "ceiling-pose/ward-3-east/bay-1/units/12/health"
        );
        assert_eq!(t.parse("other/topic", b"{}"), None);
        assert_eq!(t.parse(&t.tracks(), b"not json"), None);
        assert_eq!(t.parse(&t.unit_health(3), b"{}"), None);
    }

    #[test]
    fn settings_defaults_and_the_will() {
        let s = settings();
        assert_eq!(
            (s.port, s.qos_tracks, s.qos_events, s.qos_health),
            (1883, 0, 1, 1)
        );
        assert_eq!(
            s.client_id_for("ward-3-east"),
            "ceiling-pose-ward-3-east-bay-1"
        );
        let o = options(&s, "ward-3-east").unwrap();
        let will = o.last_will().unwrap();
        assert_eq!(will.topic, "ceiling-pose/ward-3-east/bay-1/status");
        assert!(will.retain);
        let p: StatusPayload = serde_json::from_slice(&will.message).unwrap();
        assert_eq!(
            (p.state.as_str(), p.reason.as_deref()),
            ("offline", Some("connection_lost"))
        );
        assert_eq!(o.keep_alive(), Duration::from_secs(30));
    }

    #[test]
    fn a_missing_password_file_is_named() {
        let mut s = settings();
        s.username = Some("host".into());
        s.password_file = Some("/nonexistent/mqtt.pass".into());
        let e = options(&s, "w").unwrap_err().to_string();
        assert!(
            e.contains("mqtt.password_file /nonexistent/mqtt.pass"),
            "{e}"
        );
    }

    #[test]
    fn bad_mqtt_settings_name_their_key() {
        let base = include_str!("../../examples/site.toml");
        let cases = [
            ("[mqtt]\nport = 1883\n", "mqtt", "missing field `host`"),
            (
                "[mqtt]\nhost = \"b\"\nqos_events = 3\n",
                "mqtt.qos_events",
                "QoS",
            ),
            (
                "[mqtt]\nhost = \"b\"\nroom = \"a/b\"\n",
                "mqtt.room",
                "topic level",
            ),
            (
                "[mqtt]\nhost = \"b\"\ntopic_prefix = \"x/#\"\n",
                "mqtt.topic_prefix",
                "topic level",
            ),
            (
                "[mqtt]\nhost = \"b\"\ntracks_rate_hz = 0.0\n",
                "mqtt.tracks_rate_hz",
                "> 0",
            ),
            (
                "[mqtt]\nhost = \"b\"\npassword = \"x\"\n",
                "mqtt.password",
                "unknown field",
            ),
        ];
        for (extra, key, what) in cases {
            let text = format!("{base}\n{extra}");
            let e = Site::parse(&text, Path::new("site.toml")).unwrap_err();
            assert_eq!(e.key(), Some(key), "{e}");
            assert!(e.to_string().contains(what), "{e}");
        }
        // A relative password file is relative to the site file.
        let text = format!(
            "{base}\n[mqtt]\nhost = \"b\"\nusername = \"u\"\npassword_file = \"mqtt.pass\"\n"
        );
        let s = Site::parse(&text, Path::new("/etc/cp/site.toml")).unwrap();
        assert_eq!(
            s.mqtt.unwrap().password_file.unwrap(),
            Path::new("/etc/cp/mqtt.pass")
        );
        // A site name that is no topic level is refused only when MQTT is on.
        let renamed = base.replacen("name = \"ward-3-east\"", "name = \"ward 3/east\"", 1);
        assert!(Site::parse(&renamed, Path::new("s.toml")).is_ok());
        let e = Site::parse(
            &format!("{renamed}\n[mqtt]\nhost = \"b\"\n"),
            Path::new("s.toml"),
        )
        .unwrap_err();
        assert_eq!(e.key(), Some("name"));
    }
}
