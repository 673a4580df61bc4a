//! `GET /metrics` and `GET /healthz`: what the host is doing, for Prometheus and for service
//! managers and load balancers.
//!
//! [`Metrics`] owns a Prometheus registry (the `prometheus` crate, text exposition format
//! 0.0.4) and the families below; [`feed`] keeps them current from the host's own channels
//! (the ingest report about once a second, fused updates, events, fusion's counters), and
//! each output keeps its own [`OutputMetrics`]. Every family is named `ceiling_pose_...`;
//! units are labelled by `unit` (id) and `name` (the site file's name). The full list is in
//! `host/docs/outputs.md`.
//!
//! Counters mirror totals the host keeps anyway: a unit's frame counter starts again with
//! each boot epoch (Prometheus's `rate()` reads a drop as a reset).

use std::sync::Arc;

use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use prometheus::{Encoder, Gauge, GaugeVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec};
use prometheus::{Opts, Registry, TextEncoder};
use tokio::sync::{broadcast, watch};

use crate::events::Event;
use crate::fusion::{FusedUpdate, FusionStats, Lifecycle};
use crate::ingest::DropReason;
use crate::output::json::State as TrackState;
use crate::output::udp::TrackTable;
use crate::service::{HostClock, IngestReport};
use crate::site::Site;

/// The content type of the exposition format.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// Metrics older than this make `/healthz` fail: the ingest task reports every second, so
/// a report this old means it is stuck.
pub const STALE_REPORT_S: f64 = 10.0;

/// Sets counter `c` to the total `n` (a smaller total than before is a reset).
fn mirror(c: &IntCounter, n: u64) {
    let have = c.get();
    if n >= have {
        c.inc_by(n - have);
    } else {
        c.reset();
        c.inc_by(n);
    }
}

fn counter(r: &Registry, name: &str, help: &str, labels: &[&str]) -> IntCounterVec {
    let c = IntCounterVec::new(Opts::new(name, help), labels).expect("a valid metric name");
    r.register(Box::new(c.clone()))
        .expect("each metric registered once");
    c
}

fn gauge(r: &Registry, name: &str, help: &str, labels: &[&str]) -> GaugeVec {
    let g = GaugeVec::new(Opts::new(name, help), labels).expect("a valid metric name");
    r.register(Box::new(g.clone()))
        .expect("each metric registered once");
    g
}

fn int_gauge(r: &Registry, name: &str, help: &str, labels: &[&str]) -> IntGaugeVec {
    let g = IntGaugeVec::new(Opts::new(name, help), labels).expect("a valid metric name");
    r.register(Box::new(g.clone()))
        .expect("each metric registered once");
    g
}

struct Families {
    ingest_accepted: IntCounter,
    ingest_drops: IntCounterVec,
    fusion_backlog_drops: IntCounter,
    downlink_send_errors: IntCounter,
    queue_depth: IntGaugeVec,
    report_age: Gauge,
    unit_online: IntGaugeVec,
    unit_frames: IntCounterVec,
    unit_frame_rate: GaugeVec,
    unit_reported_fps: GaugeVec,
    unit_loss: GaugeVec,
    unit_latency: GaugeVec,
    unit_processing: GaugeVec,
    unit_clock_offset: GaugeVec,
    unit_clock_drift: GaugeVec,
    unit_clock_uncertainty: GaugeVec,
    unit_temperature: GaugeVec,
    unit_age: GaugeVec,
    unit_epoch: IntGaugeVec,
    unit_sensor: IntGaugeVec,
    unit_dropped_time: IntCounterVec,
    fusion: IntCounterVec,
    fusion_updates: IntCounter,
    track_changes: IntCounterVec,
    tracks: IntGaugeVec,
    events: IntCounterVec,
    outputs: OutputFamilies,
}

#[derive(Clone)]
struct OutputFamilies {
    backlog: IntGaugeVec,
    delivered: IntCounterVec,
    failed: IntCounterVec,
    dropped: IntCounterVec,
    connected: IntGaugeVec,
}

/// The host's metrics: cheap to clone (one registry behind an `Arc`).
#[derive(Clone)]
pub struct Metrics {
    registry: Registry,
    f: Arc<Families>,
    /// Host time of the latest ingest report, us, and the clock it is on.
    last_report: Arc<std::sync::Mutex<Option<u64>>>,
    clock: HostClock,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics").finish_non_exhaustive()
    }
}

const SENSOR_STATES: [&str; 6] = [
    "unknown",
    "starting",
    "streaming",
    "stalled",
    "disconnected",
    "fault",
];
const FUSION_COUNTERS: [&str; 10] = [
    "frames",
    "people",
    "matched",
    "unplaced",
    "late",
    "too_few_joints",
    "created",
    "merged",
    "sides_exchanged",
    "tracks_turned",
];
const CHANGES: [&str; 6] = [
    "created",
    "confirmed",
    "lost",
    "recovered",
    "deleted",
    "merged",
];

impl Metrics {
    /// Every family, registered, for the host of `site` running on `clock`; the host's
    /// `info` series (version, site, run id) and start time are set now.
    pub fn new(site: &str, clock: HostClock) -> Self {
        let r = Registry::new_custom(Some("ceiling_pose".into()), None).expect("a valid prefix");
        let info = int_gauge(
            &r,
            "host_info",
            "The host: version, site and run id (always 1).",
            &["version", "site", "run_id"],
        );
        info.with_label_values(&[env!("CARGO_PKG_VERSION"), site, &clock.run_id().to_string()])
            .set(1);
        let start = gauge(
            &r,
            "host_start_time_seconds",
            "Wall-clock time of host time 0, Unix seconds.",
            &[],
        );
        start
            .with_label_values::<&str>(&[])
            .set(clock.zero_unix_ns() as f64 / 1e9);
        let unit = &["unit", "name"];
        let one = |c: IntCounterVec| c.with_label_values::<&str>(&[]);
        let f = Families {
            ingest_accepted: one(counter(
                &r,
                "ingest_frames_accepted_total",
                "Skeleton frames accepted from all units.",
                &[],
            )),
            ingest_drops: counter(
                &r,
                "ingest_drops_total",
                "Datagrams dropped by ingest, by reason.",
                &["reason"],
            ),
            fusion_backlog_drops: one(counter(
                &r,
                "fusion_backlog_drops_total",
                "View frames dropped because fusion's queue was full.",
                &[],
            )),
            downlink_send_errors: one(counter(
                &r,
                "downlink_send_errors_total",
                "Datagrams to units that could not be sent.",
                &[],
            )),
            queue_depth: int_gauge(
                &r,
                "queue_depth",
                "Messages waiting: `fusion` (view frames for fusion), `inputs`, `updates`, \
                 `events` (the host's broadcasts, for the slowest consumer).",
                &["queue"],
            ),
            report_age: gauge(
                &r,
                "ingest_report_age_seconds",
                "Age of the latest ingest report (every second while the host runs).",
                &[],
            )
            .with_label_values::<&str>(&[]),
            unit_online: int_gauge(
                &r,
                "unit_online",
                "1 if a frame of the unit arrived in the last 3 s.",
                unit,
            ),
            unit_frames: counter(
                &r,
                "unit_frames_total",
                "Skeleton frames accepted from the unit in its current boot epoch.",
                unit,
            ),
            unit_frame_rate: gauge(
                &r,
                "unit_frame_rate_hz",
                "Skeleton frames per second arriving from the unit.",
                unit,
            ),
            unit_reported_fps: gauge(
                &r,
                "unit_reported_fps",
                "The unit's own frame rate, from its status.",
                unit,
            ),
            unit_loss: gauge(
                &r,
                "unit_loss_ratio",
                "Share of frames lost: `network` (sequence gaps), `unit` (dropped on the unit).",
                &["unit", "name", "where"],
            ),
            unit_latency: gauge(
                &r,
                "unit_latency_seconds",
                "Capture to arrival at the host, smoothed.",
                unit,
            ),
            unit_processing: gauge(
                &r,
                "unit_processing_seconds",
                "Capture to sealing on the unit, smoothed.",
                unit,
            ),
            unit_clock_offset: gauge(
                &r,
                "unit_clock_offset_seconds",
                "Unit clock minus host clock.",
                unit,
            ),
            unit_clock_drift: gauge(
                &r,
                "unit_clock_drift_ppm",
                "Unit clock drift against the host's.",
                unit,
            ),
            unit_clock_uncertainty: gauge(
                &r,
                "unit_clock_uncertainty_seconds",
                "Bound on the clock offset's error.",
                unit,
            ),
            unit_temperature: gauge(&r, "unit_temperature_celsius", "Board temperature.", unit),
            unit_age: gauge(
                &r,
                "unit_last_frame_age_seconds",
                "Seconds since the unit's last accepted frame.",
                unit,
            ),
            unit_epoch: int_gauge(&r, "unit_epoch", "The unit's boot epoch.", unit),
            unit_sensor: int_gauge(
                &r,
                "unit_sensor_state",
                "1 for the unit's sensor state now, 0 for the others.",
                &["unit", "name", "state"],
            ),
            unit_dropped_time: counter(
                &r,
                "unit_dropped_time_total",
                "The unit's frames dropped as unsynchronised, stale or future-dated.",
                unit,
            ),
            fusion: counter(
                &r,
                "fusion_total",
                "Fusion's counters (`frames` fused, `people` in them, `matched` to a track, \
                 `unplaced` and `late` frames dropped, ...).",
                &["counter"],
            ),
            fusion_updates: one(counter(
                &r,
                "fusion_updates_total",
                "Fused updates that changed a track.",
                &[],
            )),
            track_changes: counter(
                &r,
                "track_changes_total",
                "Track lifecycle changes, by change.",
                &["change"],
            ),
            tracks: int_gauge(
                &r,
                "tracks",
                "Tracks now, by state (`confirmed`, `lost`).",
                &["state"],
            ),
            events: counter(&r, "events_total", "Events raised, by kind.", &["kind"]),
            outputs: OutputFamilies {
                backlog: int_gauge(
                    &r,
                    "output_backlog",
                    "Messages an output holds for later delivery.",
                    &["output"],
                ),
                delivered: counter(
                    &r,
                    "output_delivered_total",
                    "Messages an output handed on (to the broker, socket, file or receiver).",
                    &["output"],
                ),
                failed: counter(
                    &r,
                    "output_failures_total",
                    "Failed attempts of an output (send errors, refused deliveries).",
                    &["output"],
                ),
                dropped: counter(
                    &r,
                    "output_dropped_total",
                    "Messages an output gave up on.",
                    &["output"],
                ),
                connected: int_gauge(
                    &r,
                    "output_connected",
                    "1 while an output reaches its counterpart.",
                    &["output"],
                ),
            },
        };
        // Every reason, state and kind shows from the start (a zero, not an absent series).
        for reason in DropReason::ALL {
            f.ingest_drops.with_label_values(&[reason.name()]);
        }
        for c in FUSION_COUNTERS {
            f.fusion.with_label_values(&[c]);
        }
        for c in CHANGES {
            f.track_changes.with_label_values(&[c]);
        }
        for s in ["confirmed", "lost"] {
            f.tracks.with_label_values(&[s]);
        }
        for q in ["fusion", "inputs", "updates", "events"] {
            f.queue_depth.with_label_values(&[q]);
        }
        Metrics {
            registry: r,
            f: Arc::new(f),
            last_report: Arc::new(std::sync::Mutex::new(None)),
            clock,
        }
    }

    /// The handles of one output (`mqtt`, `json_udp`, `recorder`, `webhook`, ...).
    pub fn output(&self, name: &str) -> OutputMetrics {
        let o = &self.f.outputs;
        OutputMetrics {
            backlog: o.backlog.with_label_values(&[name]),
            delivered: o.delivered.with_label_values(&[name]),
            failed: o.failed.with_label_values(&[name]),
            dropped: o.dropped.with_label_values(&[name]),
            connected: o.connected.with_label_values(&[name]),
        }
    }

    /// Takes in one ingest report, naming units by `site`.
    pub fn observe_report(&self, site: &Site, r: &IngestReport) {
        let f = &self.f;
        mirror(&f.ingest_accepted, r.accepted);
        for reason in DropReason::ALL {
            mirror(
                &f.ingest_drops.with_label_values(&[reason.name()]),
                r.drops.get(reason),
            );
        }
        mirror(&f.fusion_backlog_drops, r.fusion_backlog_drops);
        mirror(&f.downlink_send_errors, r.send_errors);
        f.queue_depth
            .with_label_values(&["fusion"])
            .set(i64::try_from(r.fusion_queue).unwrap_or(i64::MAX));
        for u in &r.units {
            let id = u.unit.0.to_string();
            let name = site
                .unit(u.unit)
                .map(|p| p.name.clone())
                .unwrap_or_default();
            let l = [id.as_str(), name.as_str()];
            let age = u
                .last_seen_us
                .map(|t| r.time_us.saturating_sub(t) as f64 / 1e6);
            f.unit_online
                .with_label_values(&l)
                .set(i64::from(age.is_some_and(|a| a < 3.0)));
            mirror(&f.unit_frames.with_label_values(&l), u.received);
            mirror(&f.unit_dropped_time.with_label_values(&l), u.dropped_time);
            f.unit_frame_rate.with_label_values(&l).set(u.frame_rate_hz);
            for (w, v) in [("network", u.loss_network), ("unit", u.loss_unit)] {
                f.unit_loss.with_label_values(&[&id, &name, w]).set(v);
            }
            let optional = [
                (&f.unit_reported_fps, u.reported_fps),
                (&f.unit_latency, u.latency_us.map(|v| v / 1e6)),
                (&f.unit_processing, u.unit_latency_us.map(|v| v / 1e6)),
                (&f.unit_clock_offset, u.clock_offset_us.map(|v| v / 1e6)),
                (&f.unit_clock_drift, u.clock_drift_ppm),
                (
                    &f.unit_clock_uncertainty,
                    u.clock_uncertainty_us.map(|v| v / 1e6),
                ),
                (&f.unit_temperature, u.temperature_c),
                (&f.unit_age, age),
            ];
            for (g, v) in optional {
                match v {
                    Some(v) => g.with_label_values(&l).set(v),
                    // Unknown is no sample, not a zero that reads as a measurement.
                    None => {
                        let _ = g.remove_label_values(&l);
                    }
                }
            }
            match u.epoch {
                Some(e) => f.unit_epoch.with_label_values(&l).set(i64::from(e)),
                None => {
                    let _ = f.unit_epoch.remove_label_values(&l);
                }
            }
            for s in SENSOR_STATES {
                f.unit_sensor
                    .with_label_values(&[&id, &name, s])
                    .set(i64::from(u.sensor.name() == s));
            }
        }
        if let Ok(mut last) = self.last_report.lock() {
            *last = Some(r.time_us);
        }
    }

    /// Takes in fusion's counters.
    pub fn observe_fusion(&self, s: &FusionStats) {
        let values = [
            s.frames,
            s.people,
            s.matched,
            s.unplaced,
            s.late,
            s.too_few_joints,
            s.created,
            s.merged,
            s.sides_exchanged,
            s.tracks_turned,
        ];
        for (name, v) in FUSION_COUNTERS.iter().zip(values) {
            mirror(&self.f.fusion.with_label_values(&[name]), v);
        }
    }

    /// Takes in one fused update.
    pub fn observe_update(&self, u: &FusedUpdate) {
        self.f.fusion_updates.inc();
        for c in &u.changes {
            let name = match c {
                Lifecycle::Created(_) => "created",
                Lifecycle::Confirmed(_) => "confirmed",
                Lifecycle::Lost(_) => "lost",
                Lifecycle::Recovered(_) => "recovered",
                Lifecycle::Deleted(_) => "deleted",
                Lifecycle::Merged { .. } => "merged",
            };
            self.f.track_changes.with_label_values(&[name]).inc();
        }
    }

    /// Sets the tracks gauges from the current table.
    fn observe_tracks(&self, table: &TrackTable) {
        let now = table.current();
        for (name, state) in [
            ("confirmed", TrackState::Confirmed),
            ("lost", TrackState::Lost),
        ] {
            let n = now.iter().filter(|t| t.state == state).count();
            self.f
                .tracks
                .with_label_values(&[name])
                .set(i64::try_from(n).unwrap_or(i64::MAX));
        }
    }

    /// Takes in one event.
    pub fn observe_event(&self, e: &Event) {
        self.f.events.with_label_values(&[e.kind.name()]).inc();
    }

    /// Sets the depths of the host's broadcasts.
    pub fn observe_queues(&self, inputs: usize, updates: usize, events: usize) {
        for (q, n) in [("inputs", inputs), ("updates", updates), ("events", events)] {
            self.f
                .queue_depth
                .with_label_values(&[q])
                .set(i64::try_from(n).unwrap_or(i64::MAX));
        }
    }

    /// Seconds since the latest ingest report (none: no report yet).
    pub fn report_age_s(&self) -> Option<f64> {
        let last = (*self.last_report.lock().ok()?)?;
        Some(self.clock.now_us().saturating_sub(last) as f64 / 1e6)
    }

    /// Everything, in the text exposition format.
    pub fn render(&self) -> String {
        self.f.report_age.set(self.report_age_s().unwrap_or(-1.0));
        let mut out = Vec::new();
        // Encoding plain gathered families into a Vec cannot fail.
        let _ = TextEncoder::new().encode(&self.registry.gather(), &mut out);
        String::from_utf8(out).unwrap_or_default()
    }

    /// Whether the host is healthy: its ingest task reported within [`STALE_REPORT_S`]
    /// (none yet counts as healthy for that long after the start), and why not.
    pub fn health(&self) -> Result<(), String> {
        match self.report_age_s() {
            Some(a) if a > STALE_REPORT_S => Err(format!(
                "the ingest task last reported {a:.1} s ago (stuck?)"
            )),
            None if self.clock.now_us() as f64 / 1e6 > STALE_REPORT_S => {
                Err("the ingest task has not reported since the host started".into())
            }
            _ => Ok(()),
        }
    }
}

/// One output's metrics handles.
#[derive(Debug, Clone)]
pub struct OutputMetrics {
    /// Messages held for later.
    pub backlog: IntGauge,
    /// Messages handed on.
    pub delivered: IntCounter,
    /// Failed attempts.
    pub failed: IntCounter,
    /// Messages given up on.
    pub dropped: IntCounter,
    /// 1 while connected.
    pub connected: IntGauge,
}

impl OutputMetrics {
    /// Handles registered nowhere (an output run without metrics).
    pub fn detached() -> Self {
        OutputMetrics {
            backlog: IntGauge::new("backlog", "-").expect("a valid name"),
            delivered: IntCounter::new("delivered", "-").expect("a valid name"),
            failed: IntCounter::new("failed", "-").expect("a valid name"),
            dropped: IntCounter::new("dropped", "-").expect("a valid name"),
            connected: IntGauge::new("connected", "-").expect("a valid name"),
        }
    }
}

/// Keeps `metrics` current from the host's channels until the updates and events channels
/// close. `depths` reads the broadcasts' queue depths (inputs, updates, events) at each
/// report.
#[allow(clippy::too_many_arguments)]
pub async fn feed(
    metrics: Metrics,
    site: Site,
    mut sites: watch::Receiver<Option<Arc<Site>>>,
    mut health: watch::Receiver<IngestReport>,
    mut fusion: watch::Receiver<FusionStats>,
    mut updates: broadcast::Receiver<Arc<FusedUpdate>>,
    mut events: broadcast::Receiver<Arc<Event>>,
    depths: impl Fn() -> (usize, usize, usize) + Send,
) {
    let mut site = site;
    let mut table = TrackTable::default();
    health.mark_changed();
    let (mut updates_open, mut events_open) = (true, true);
    let (mut health_open, mut fusion_open, mut sites_open) = (true, true, true);
    while updates_open || events_open {
        tokio::select! {
            r = updates.recv(), if updates_open => match r {
                Ok(u) => {
                    metrics.observe_update(&u);
                    table.apply(&u);
                    metrics.observe_tracks(&table);
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::debug!(skipped = n, "metrics fell behind the tracks");
                }
                Err(broadcast::error::RecvError::Closed) => updates_open = false,
            },
            r = events.recv(), if events_open => match r {
                Ok(e) => metrics.observe_event(&e),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(skipped = n, "metrics lost events");
                }
                Err(broadcast::error::RecvError::Closed) => events_open = false,
            },
            r = health.changed(), if health_open => match r {
                Ok(()) => {
                    let report = health.borrow_and_update().clone();
                    metrics.observe_report(&site, &report);
                    let (i, u, e) = depths();
                    metrics.observe_queues(i, u, e);
                }
                Err(_) => health_open = false,
            },
            r = fusion.changed(), if fusion_open => match r {
                Ok(()) => {
                    let s = *fusion.borrow_and_update();
                    metrics.observe_fusion(&s);
                }
                Err(_) => fusion_open = false,
            },
            r = sites.changed(), if sites_open => match r {
                Ok(()) => {
                    if let Some(s) = sites.borrow_and_update().clone() {
                        site = (*s).clone();
                    }
                }
                Err(_) => sites_open = false,
            },
        }
    }
}

/// The `/metrics` answer: everything in the exposition format.
pub fn metrics_response(m: &Metrics) -> Response {
    ([(header::CONTENT_TYPE, CONTENT_TYPE)], m.render()).into_response()
}

/// The `/healthz` answer: 200 `ok`, or 503 and why (`None`: no metrics, nothing to judge by).
pub fn health_response(m: Option<&Metrics>) -> Response {
    let text = |s: String| ([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], s);
    match m.map(Metrics::health) {
        Some(Err(why)) => (
            StatusCode::SERVICE_UNAVAILABLE,
            text(format!("unhealthy: {why}\n")),
        )
            .into_response(),
        _ => (StatusCode::OK, text("ok\n".into())).into_response(),
    }
}

async fn metrics_page(State(m): State<Metrics>) -> Response {
    metrics_response(&m)
}

async fn healthz_page(State(m): State<Metrics>) -> Response {
    health_response(Some(&m))
}

/// `GET /metrics` (the exposition format) and `GET /healthz` (200 `ok`, or 503 and why).
pub fn router(metrics: Metrics) -> Router {
    Router::new()
        .route("/metrics", get(metrics_page))
        .route("/healthz", get(healthz_page))
        .with_state(metrics)
}

/// Serves [`router`] on `listener` until `shutdown` completes.
///
/// # Errors
/// Only if accepting connections fails for good.
pub async fn serve(
    listener: tokio::net::TcpListener,
    metrics: Metrics,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, router(metrics))
        .with_graceful_shutdown(shutdown)
        .await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site() -> Site {
        Site::parse(
            include_str!("../examples/site.toml"),
            std::path::Path::new("site.toml"),
        )
        .unwrap()
    }

    #[test]
    fn healthz_fails_once_the_ingest_task_stops_reporting() {
        // The host has run 30 s.
        let m = Metrics::new("w", HostClock::resume(30_000_000));
        let e = m.health().unwrap_err();
        assert!(e.contains("not reported since the host started"), "{e}");
        let report = |t: u64| IngestReport {
            time_us: t,
            ..Default::default()
        };
        m.observe_report(&site(), &report(29_000_000));
        assert_eq!(m.health(), Ok(()));
        m.observe_report(&site(), &report(15_000_000));
        let e = m.health().unwrap_err();
        assert!(e.contains("last reported 15.0 s ago"), "{e}");
        // A fresh host has its grace time.
        assert_eq!(Metrics::new("w", HostClock::start()).health(), Ok(()));
    }

    #[test]
    fn counters_mirror_totals_and_read_a_smaller_one_as_a_reset() {
        let m = Metrics::new("w", HostClock::start());
        let mut r = IngestReport {
            accepted: 10,
            ..Default::default()
        };
        m.observe_report(&site(), &r);
        r.accepted = 25;
        m.observe_report(&site(), &r);
        assert_eq!(m.f.ingest_accepted.get(), 25);
        r.accepted = 4;
        m.observe_report(&site(), &r);
        assert_eq!(m.f.ingest_accepted.get(), 4);
        let text = m.render();
        assert!(
            text.contains("\nceiling_pose_ingest_frames_accepted_total 4\n"),
            "{text}"
        );
        assert!(
            text.contains("# TYPE ceiling_pose_ingest_drops_total counter"),
            "{text}"
        );
    }
}
