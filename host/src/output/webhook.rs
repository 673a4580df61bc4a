//! The webhook output: every event of the kinds a receiver asked for, POSTed to it as JSON,
//! signed, and delivered at least once through a durable outbox, so an event raised while
//! the receiver is down, or just before the host restarts, arrives later.
//!
//! For each `[[webhook]]` of the site file ([`WebhookSettings`]):
//!
//! - **The outbox** is a folder `<state dir>/webhook-outbox/<name>/`, one file per event not
//!   yet delivered ([`Outbox`]). An event is written there (fsync, rename, fsync of the
//!   folder) before the first attempt and removed only after the receiver answered 2xx; a
//!   host that starts again sends what its folder holds first, oldest first.
//! - **Attempts** go one at a time in the order events were raised (a receiver sees them in
//!   order). Connection errors, timeouts, 408, 429 and 5xx are tried again after waits that
//!   double from 1 s to `retry_max_s`; any other answer is a refusal: the event moves to
//!   `failed/` beside the outbox (kept, logged, counted), as does one still undelivered
//!   `give_up_after_h` after it was raised.
//! - **Each request** is `POST <url>` with the body an `event` message of
//!   [`super::json`] (with `uid` and wall-clock `time`), and the headers
//!   - `Idempotency-Key: <uid>`: the same for every attempt; a receiver drops duplicates by
//!     it (an attempt that timed out may have arrived);
//!   - `X-Ceiling-Pose-Event: <kind>`;
//!   - `X-Ceiling-Pose-Timestamp: <unix seconds of this attempt>`;
//!   - `X-Ceiling-Pose-Signature: sha256=<hex HMAC-SHA256 of "<timestamp>.<body>" under the
//!     secret>` ([`signature`]): the receiver recomputes it, compares in constant time, and
//!     refuses old timestamps (a replayed request).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use hmac::{Hmac, Mac};
use serde::{Deserialize, Serialize};
use sha2::Sha256;
use tokio::sync::broadcast;

use super::json::{EventMessage, Message};
use crate::events::Event;
use crate::metrics::{Metrics, OutputMetrics};
use crate::service::HostClock;
use crate::site::WebhookSettings;

/// Why the webhook output could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum WebhookError {
    /// The secret file could not be read, or holds too short a key.
    #[error("webhook {name}: secret_file {}: {why}", path.display())]
    Secret {
        /// The receiver.
        name: String,
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// The CA file could not be read or parsed.
    #[error("webhook {name}: ca_file {}: {why}", path.display())]
    Ca {
        /// The receiver.
        name: String,
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// The HTTP client could not be built.
    #[error("webhook {name}: {why}")]
    Client {
        /// The receiver.
        name: String,
        /// Why.
        why: String,
    },
    /// The outbox folder could not be made or read.
    #[error("webhook outbox {}: {source}", path.display())]
    Outbox {
        /// The folder or file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// The shortest secret accepted, bytes.
pub const MIN_SECRET: usize = 16;

/// `sha256=<hex>`: HMAC-SHA256 under `secret` of `<timestamp>.<body>`.
pub fn signature(secret: &[u8], timestamp: u64, body: &[u8]) -> String {
    // HMAC takes keys of any length.
    let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(secret).expect("any key length");
    mac.update(timestamp.to_string().as_bytes());
    mac.update(b".");
    mac.update(body);
    format!("sha256={}", hex::encode(mac.finalize().into_bytes()))
}

/// One event waiting for a receiver, as stored in the outbox.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pending {
    /// The event's uid (the idempotency key).
    pub uid: String,
    /// Its kind.
    pub kind: String,
    /// Wall-clock time it was raised, Unix ms.
    pub raised_unix_ms: u64,
    /// The request body, exactly as sent every time.
    pub body: String,
}

/// One receiver's outbox folder: a file per pending event, named so that file order is the
/// order the events were raised in.
#[derive(Debug)]
pub struct Outbox {
    dir: PathBuf,
    next: u64,
}

impl Outbox {
    /// Opens (creating) the folder and finds where its numbering stands.
    ///
    /// # Errors
    /// [`WebhookError::Outbox`] if the folder cannot be made or listed.
    pub fn open(dir: &Path) -> Result<(Outbox, Vec<(PathBuf, Pending)>), WebhookError> {
        let io = |source| WebhookError::Outbox {
            path: dir.to_path_buf(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut files: Vec<(u64, PathBuf)> = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io)? {
            let path = entry.map_err(io)?.path();
            let seq = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix(".json"))
                .and_then(|n| n.parse::<u64>().ok());
            if let Some(seq) = seq {
                files.push((seq, path));
            }
        }
        files.sort();
        let next = files.last().map_or(0, |(s, _)| s + 1);
        let mut pending = Vec::new();
        let outbox = Outbox {
            dir: dir.to_path_buf(),
            next,
        };
        for (_, path) in files {
            match std::fs::read(&path)
                .ok()
                .and_then(|b| serde_json::from_slice::<Pending>(&b).ok())
            {
                Some(p) => pending.push((path, p)),
                None => {
                    // Never lost: set aside where an operator finds it.
                    tracing::warn!(file = %path.display(), "webhook outbox: unreadable entry moved to failed/");
                    outbox.set_aside(&path);
                }
            }
        }
        Ok((outbox, pending))
    }

    /// Stores `p` durably; its path.
    ///
    /// # Errors
    /// The file could not be written.
    pub fn put(&mut self, p: &Pending) -> std::io::Result<PathBuf> {
        let path = self.dir.join(format!("{:020}.json", self.next));
        self.next += 1;
        let mut f = atomic_write_file::AtomicWriteFile::open(&path)?;
        std::io::Write::write_all(&mut f, &serde_json::to_vec(p).unwrap_or_default())?;
        f.commit()?;
        Ok(path)
    }

    /// Removes a delivered entry.
    pub fn done(&self, path: &Path) {
        if let Err(e) = std::fs::remove_file(path) {
            tracing::warn!(file = %path.display(), cause = %e, "webhook outbox: delivered entry not removed (it will be sent again)");
        }
    }

    /// Moves an entry to `failed/`, where it stays.
    pub fn set_aside(&self, path: &Path) {
        let failed = self.dir.join("failed");
        let moved = std::fs::create_dir_all(&failed).and_then(|()| {
            std::fs::rename(path, failed.join(path.file_name().unwrap_or_default()))
        });
        if let Err(e) = moved {
            tracing::warn!(file = %path.display(), cause = %e, "webhook outbox: entry not moved to failed/");
        }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// How one attempt ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Attempt {
    /// 2xx.
    Delivered,
    /// Worth trying again (connection, timeout, 408, 429, 5xx), with why.
    Retry(String),
    /// The receiver refused it for good (another status), with why.
    Refused(String),
}

/// One receiver: its settings, key, client and outbox.
pub struct Receiver {
    settings: WebhookSettings,
    secret: Vec<u8>,
    client: reqwest::Client,
    outbox: Outbox,
    queue: VecDeque<(PathBuf, Pending)>,
    metrics: OutputMetrics,
}

impl std::fmt::Debug for Receiver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Receiver")
            .field("name", &self.settings.name)
            .field("url", &self.settings.url)
            .field("queued", &self.queue.len())
            .finish_non_exhaustive()
    }
}

fn read_secret(s: &WebhookSettings) -> Result<Vec<u8>, WebhookError> {
    let err = |why: String| WebhookError::Secret {
        name: s.name.clone(),
        path: s.secret_file.clone(),
        why,
    };
    let text = std::fs::read_to_string(&s.secret_file).map_err(|e| err(e.to_string()))?;
    let key = text.lines().next().unwrap_or("").trim().as_bytes().to_vec();
    if key.len() < MIN_SECRET {
        return Err(err(format!(
            "the key (first line) has {} bytes, at least {MIN_SECRET} are needed",
            key.len()
        )));
    }
    Ok(key)
}

fn client(s: &WebhookSettings) -> Result<reqwest::Client, WebhookError> {
    // reqwest's rustls needs the process-wide provider.
    super::install_tls_provider();
    let timeout = Duration::from_secs_f64(s.timeout_s.clamp(0.1, 600.0));
    let mut b = reqwest::Client::builder()
        .timeout(timeout)
        .connect_timeout(timeout)
        .user_agent(concat!("ceiling-pose-host/", env!("CARGO_PKG_VERSION")))
        .redirect(reqwest::redirect::Policy::none());
    if let Some(ca) = &s.ca_file {
        let err = |why: String| WebhookError::Ca {
            name: s.name.clone(),
            path: ca.clone(),
            why,
        };
        let pem = std::fs::read(ca).map_err(|e| err(e.to_string()))?;
        let certs = reqwest::Certificate::from_pem_bundle(&pem).map_err(|e| err(e.to_string()))?;
        if certs.is_empty() {
            return Err(err("no certificate in the file".into()));
        }
        for c in certs {
            b = b.add_root_certificate(c);
        }
    }
    b.build().map_err(|e| WebhookError::Client {
        name: s.name.clone(),
        why: e.to_string(),
    })
}

fn unix_now() -> Duration {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
}

impl Receiver {
    /// The receiver of `settings`, with its outbox under `outbox_root` (what an earlier
    /// run left there queued first).
    ///
    /// # Errors
    /// [`WebhookError`] for an unreadable or short secret, a bad CA file, or an outbox that
    /// cannot be opened.
    pub fn new(
        settings: &WebhookSettings,
        outbox_root: &Path,
        metrics: OutputMetrics,
    ) -> Result<Receiver, WebhookError> {
        let secret = read_secret(settings)?;
        let client = client(settings)?;
        let (outbox, pending) = Outbox::open(&outbox_root.join(&settings.name))?;
        if !pending.is_empty() {
            tracing::info!(webhook = %settings.name, pending = pending.len(), "webhook: events of an earlier run still to deliver");
        }
        let r = Receiver {
            settings: settings.clone(),
            secret,
            client,
            outbox,
            queue: pending.into(),
            metrics,
        };
        r.gauge();
        Ok(r)
    }

    fn gauge(&self) {
        self.metrics
            .backlog
            .set(i64::try_from(self.queue.len()).unwrap_or(i64::MAX));
    }

    /// Whether this receiver takes events of `kind`.
    pub fn wants(&self, kind: &str) -> bool {
        self.settings.kinds.is_empty() || self.settings.kinds.iter().any(|k| k == kind)
    }

    /// Stores `e` in the outbox and queues it.
    pub fn push(&mut self, e: &Event, clock: &HostClock) {
        let m = EventMessage::new(e.clone(), clock);
        let p = Pending {
            uid: m.uid.clone(),
            kind: e.kind.name().to_string(),
            raised_unix_ms: clock.unix_ms(e.time_us),
            body: String::from_utf8(Message::Event(m).to_json()).unwrap_or_default(),
        };
        match self.outbox.put(&p) {
            Ok(path) => self.queue.push_back((path, p)),
            Err(e) => {
                // Still sent while this run lasts; a restart before it is delivered loses it.
                tracing::error!(webhook = %self.settings.name, dir = %self.outbox.dir().display(), cause = %e, "webhook outbox not writable: the event is held in memory only");
                self.queue.push_back((PathBuf::new(), p));
            }
        }
        self.gauge();
    }

    /// Events waiting.
    pub fn queued(&self) -> usize {
        self.queue.len()
    }

    /// One attempt at `p`.
    pub async fn attempt(&self, p: &Pending) -> Attempt {
        let ts = unix_now().as_secs();
        let sig = signature(&self.secret, ts, p.body.as_bytes());
        let r = self
            .client
            .post(&self.settings.url)
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .header("Idempotency-Key", &p.uid)
            .header("X-Ceiling-Pose-Event", &p.kind)
            .header("X-Ceiling-Pose-Timestamp", ts.to_string())
            .header("X-Ceiling-Pose-Signature", sig)
            .body(p.body.clone())
            .send()
            .await;
        match r {
            Ok(resp) => {
                let code = resp.status();
                if code.is_success() {
                    Attempt::Delivered
                } else if code.is_server_error()
                    || code == reqwest::StatusCode::REQUEST_TIMEOUT
                    || code == reqwest::StatusCode::TOO_MANY_REQUESTS
                {
                    Attempt::Retry(format!("answered {code}"))
                } else {
                    Attempt::Refused(format!("answered {code}"))
                }
            }
            Err(e) if e.is_timeout() => Attempt::Retry("timed out".into()),
            Err(e) => Attempt::Retry(format!("{e}")),
        }
    }

    /// Works on the head of the queue until it is delivered, refused or given up, or the
    /// queue is empty. Returns how long to wait before the next try (none: nothing left, or
    /// the head went and the next may go at once).
    async fn step(&mut self, wait: &mut Duration) -> Option<Duration> {
        let (path, p) = self.queue.front()?.clone();
        let age_h = unix_now()
            .as_millis()
            .saturating_sub(u128::from(p.raised_unix_ms)) as f64
            / 3.6e6;
        if age_h > self.settings.give_up_after_h {
            tracing::error!(webhook = %self.settings.name, uid = %p.uid, age_h, "webhook: given up on an event (moved to failed/)");
            self.finish(&path, false);
            return None;
        }
        match self.attempt(&p).await {
            Attempt::Delivered => {
                self.metrics.delivered.inc();
                self.metrics.connected.set(1);
                self.finish(&path, true);
                *wait = Duration::from_secs(1);
                None
            }
            Attempt::Refused(why) => {
                self.metrics.failed.inc();
                self.metrics.connected.set(1);
                tracing::error!(webhook = %self.settings.name, uid = %p.uid, %why, "webhook: the receiver refused an event (moved to failed/)");
                self.finish(&path, false);
                None
            }
            Attempt::Retry(why) => {
                self.metrics.failed.inc();
                self.metrics.connected.set(0);
                tracing::warn!(webhook = %self.settings.name, uid = %p.uid, %why, retry_s = wait.as_secs_f64(), "webhook: delivery failed, trying again");
                let now = *wait;
                *wait = (*wait * 2).min(Duration::from_secs_f64(
                    self.settings.retry_max_s.clamp(1.0, 86_400.0),
                ));
                Some(now)
            }
        }
    }

    fn finish(&mut self, path: &Path, delivered: bool) {
        self.queue.pop_front();
        if !path.as_os_str().is_empty() {
            if delivered {
                self.outbox.done(path);
            } else {
                self.outbox.set_aside(path);
            }
        }
        if !delivered {
            self.metrics.dropped.inc();
        }
        self.gauge();
    }
}

/// Counters of one receiver at the end.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WebhookStats {
    /// The receiver's name.
    pub name: String,
    /// Events still in its outbox (delivered by a later run).
    pub pending: usize,
}

/// Builds every receiver of `hooks` (outboxes under `outbox_root`), checking secrets, CA
/// files and outboxes now so a bad file stops the host at start.
///
/// # Errors
/// The first receiver's [`WebhookError`].
pub fn receivers(
    hooks: &[WebhookSettings],
    outbox_root: &Path,
    metrics: Option<&Metrics>,
) -> Result<Vec<Receiver>, WebhookError> {
    hooks
        .iter()
        .map(|h| {
            let m = metrics.map_or_else(OutputMetrics::detached, |m| {
                m.output(&format!("webhook:{}", h.name))
            });
            Receiver::new(h, outbox_root, m)
        })
        .collect()
}

/// Delivers events to `receivers` until the events channel closes, then tries what is
/// queued for up to `drain` more and leaves the rest in the outboxes. Each receiver runs on
/// its own (a slow one delays nobody else). Every receiver reads `events` from where it
/// stands when this is called, not when the future is first polled.
pub fn run(
    receivers: Vec<Receiver>,
    events: broadcast::Receiver<Arc<Event>>,
    clock: HostClock,
    drain: Duration,
) -> impl std::future::Future<Output = Vec<WebhookStats>> + Send {
    let mut feeds = Vec::new();
    let mut events = Some(events);
    let n = receivers.len();
    for (i, r) in receivers.into_iter().enumerate() {
        let rx = if i + 1 == n {
            events.take()
        } else {
            events.as_ref().map(broadcast::Receiver::resubscribe)
        };
        if let Some(rx) = rx {
            feeds.push((r, rx));
        }
    }
    async move {
        let tasks: Vec<_> = feeds
            .into_iter()
            .map(|(r, rx)| tokio::spawn(deliver(r, rx, clock, drain)))
            .collect();
        let mut stats = Vec::new();
        for t in tasks {
            if let Ok(s) = t.await {
                stats.push(s);
            }
        }
        stats
    }
}

async fn deliver(
    mut r: Receiver,
    mut events: broadcast::Receiver<Arc<Event>>,
    clock: HostClock,
    drain: Duration,
) -> WebhookStats {
    let mut wait = Duration::from_secs(1);
    let mut retry_at: Option<tokio::time::Instant> = None;
    let mut open = true;
    let mut deadline: Option<tokio::time::Instant> = None;
    loop {
        let due = retry_at.is_none_or(|t| t <= tokio::time::Instant::now());
        if due && r.queued() > 0 {
            // One attempt (bounded by the client's timeout), taking in what arrived meanwhile.
            retry_at = r
                .step(&mut wait)
                .await
                .map(|d| tokio::time::Instant::now() + d);
            while let Ok(e) = events.try_recv() {
                if r.wants(e.kind.name()) {
                    r.push(&e, &clock);
                }
            }
            continue;
        }
        if !open {
            let end = *deadline.get_or_insert_with(|| tokio::time::Instant::now() + drain);
            if r.queued() == 0 || tokio::time::Instant::now() >= end {
                break;
            }
            let until = retry_at.map_or(end, |t| t.min(end));
            tokio::time::sleep_until(until).await;
            continue;
        }
        let sleep = async {
            match (retry_at, r.queued()) {
                (Some(t), n) if n > 0 => tokio::time::sleep_until(t).await,
                _ => std::future::pending().await,
            }
        };
        tokio::select! {
            e = events.recv() => match e {
                Ok(e) => {
                    if r.wants(e.kind.name()) {
                        r.push(&e, &clock);
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::error!(webhook = %r.settings.name, skipped = n, "webhook output fell behind and lost events");
                    r.metrics.dropped.inc_by(n);
                }
                Err(broadcast::error::RecvError::Closed) => open = false,
            },
            () = sleep => retry_at = None,
        }
    }
    if r.queued() > 0 {
        tracing::info!(webhook = %r.settings.name, pending = r.queued(), "webhook: undelivered events stay in the outbox for the next run");
    }
    WebhookStats {
        name: r.settings.name.clone(),
        pending: r.queued(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_signature_is_hmac_sha256_of_timestamp_dot_body() {
        // RFC 4231 test case 2: key "Jefe", data "what do ya want for nothing?" split as
        // "<timestamp>.<body>" would be; here the whole data is the signed string.
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(b"Jefe").unwrap();
        mac.update(b"what do ya want for nothing?");
        assert_eq!(
            hex::encode(mac.finalize().into_bytes()),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
        // The same construction over "<timestamp>.<body>".
        let mut mac = <Hmac<Sha256> as Mac>::new_from_slice(b"Jefe").unwrap();
        mac.update(b"1700000000.{\"a\":1}");
        let want = format!("sha256={}", hex::encode(mac.finalize().into_bytes()));
        assert_eq!(signature(b"Jefe", 1_700_000_000, br#"{"a":1}"#), want);
        assert_ne!(signature(b"Jefe", 1_700_000_001, br#"{"a":1}"#), want);
    }

    #[test]
    fn the_outbox_keeps_order_across_reopening_and_sets_bad_entries_aside() {
        let dir = std::env::temp_dir().join(format!("cp-outbox-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let p = |i: u64| Pending {
            uid: format!("run:{i}"),
            kind: "fall".into(),
            raised_unix_ms: i,
            body: format!("{{\"id\":{i}}}"),
        };
        let (mut o, pending) = Outbox::open(&dir).unwrap();
        assert!(pending.is_empty());
        let a = o.put(&p(1)).unwrap();
        o.put(&p(2)).unwrap();
        o.done(&a);
        std::fs::write(dir.join("00000000000000000007.json"), "{not json").unwrap();
        let (mut o, pending) = Outbox::open(&dir).unwrap();
        assert_eq!(
            pending
                .iter()
                .map(|(_, p)| p.uid.as_str())
                .collect::<Vec<_>>(),
            ["run:2"]
        );
        assert!(dir.join("failed/00000000000000000007.json").exists());
        // New entries sort after the old ones.
        let c = o.put(&p(3)).unwrap();
        assert_eq!(c.file_name().unwrap(), "00000000000000000008.json");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
