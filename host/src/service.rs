//! The running host: the UDP socket loop around [`Ingest`], the pipeline task (fusion, then
//! events), and the broadcasts that every consumer subscribes to.
//!
//! ```text
//! UdpSocket -> ingest task (open, count, clock,  --mpsc--> pipeline task --broadcast--> consumers
//!               unit liveness, key reloads)      (+ site reloads, in order)
//!                 |  clock / hello requests back to units   | inputs, updates, events  (log,
//!                 '-> watch: unit health and drop counts    '  MCAP recorder, JSON output,
//!                                                              dashboard, MQTT)
//! ```
//!
//! Each task owns its state and ends when told to: the ingest task on the shutdown future,
//! the pipeline task when the ingest task's channel closes, after fusing what was queued.
//! [`run`] returns the final state of both for the caller to report. A consumer that falls
//! behind loses old updates (broadcast semantics), never slows ingest.

use std::collections::VecDeque;
use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::net::UdpSocket;
use tokio::sync::{broadcast, mpsc, watch};

use crate::events::{Event, EventKind};
use crate::fusion::{FusedUpdate, FusionStats, Lifecycle, TrackSnapshot};
use crate::ingest::{DropCounts, Ingest, Outcome, UnitHealth};
use crate::keys::KeyStore;
use crate::liveness::{Liveness, LivenessConfig};
use crate::pipeline::{Input, Pipeline, PipelineState, SiteReload};
use crate::site::Site;

fn ids(units: &[protocol::UnitId]) -> Vec<u16> {
    units.iter().map(|u| u.0).collect()
}

/// The host's monotonic clock, microseconds since the service started, or since an earlier
/// run started when this one continues its tracks ([`HostClock::resume`]).
#[derive(Debug, Clone, Copy)]
pub struct HostClock(Instant, u64);

impl HostClock {
    /// A clock reading zero now.
    pub fn start() -> Self {
        HostClock(Instant::now(), 0)
    }

    /// A clock reading `now_us` now: a restarted host continues the time axis its saved
    /// tracks are on.
    pub fn resume(now_us: u64) -> Self {
        HostClock(Instant::now(), now_us)
    }

    /// Microseconds since start.
    pub fn now_us(&self) -> u64 {
        u64::try_from(self.0.elapsed().as_micros())
            .unwrap_or(u64::MAX)
            .saturating_add(self.1)
    }
}

/// What the ingest side publishes for health views.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IngestReport {
    /// Host time of the report, us.
    pub time_us: u64,
    /// Frames accepted.
    pub accepted: u64,
    /// Drops by reason.
    pub drops: DropCounts,
    /// Per-unit health.
    pub units: Vec<UnitHealth>,
    /// View frames fusion could not keep up with (dropped at the queue).
    pub fusion_backlog_drops: u64,
    /// Send errors on downlink datagrams.
    pub send_errors: u64,
}

/// Channels consumers attach to.
#[derive(Debug, Clone)]
pub struct Outputs {
    /// Every fusion input (view frames and ticks), in fusion's order: the recorder's feed.
    pub inputs: broadcast::Sender<Arc<Input>>,
    /// Every fused update that changed a track (for a tick: `time_us` is the tick's time).
    pub updates: broadcast::Sender<Arc<FusedUpdate>>,
    /// Every event, as raised.
    pub events: broadcast::Sender<Arc<Event>>,
    /// The latest ingest report (about once a second).
    pub health: watch::Sender<IngestReport>,
    /// The site file in force when it was reloaded while the host runs; `None` until then.
    pub site: watch::Sender<Option<Arc<Site>>>,
    /// The pipeline's state every [`ServiceConfig::save_every`], with the host time it was
    /// taken at: what a host saves to continue its tracks after a restart.
    pub saved: watch::Sender<Option<(u64, Arc<PipelineState>)>>,
}

/// What the operator changed while the host runs (SIGHUP), each checked before it is sent:
/// a file that does not load is refused where it is read and the old one stays in force.
#[derive(Debug, Clone)]
pub enum Reload {
    /// The key directory: new units, removed units, rotations.
    Keys(KeyStore),
    /// The site file: placements, zones, beds, thresholds.
    Site {
        /// The checked site.
        site: Arc<Site>,
        /// Its text, for the recording.
        text: Arc<str>,
    },
}

impl Outputs {
    /// Fresh channels; `capacity` updates are kept for slow consumers.
    pub fn new(capacity: usize) -> Self {
        Outputs {
            // Inputs arrive at the sum of all units' frame rates: more room for the recorder.
            inputs: broadcast::channel(capacity.max(1) * 4).0,
            updates: broadcast::channel(capacity.max(1)).0,
            events: broadcast::channel(capacity.max(1)).0,
            health: watch::channel(IngestReport::default()).0,
            site: watch::channel(None).0,
            saved: watch::channel(None).0,
        }
    }
}

/// How often units' liveness is checked.
const LIVENESS_EVERY: Duration = Duration::from_millis(250);

/// Service timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServiceConfig {
    /// Interval of clock-request polling and fusion lifecycle ticks.
    pub tick: Duration,
    /// Interval of health reports.
    pub report_every: Duration,
    /// View frames queued between ingest and fusion before new ones are dropped.
    pub queue: usize,
    /// When units count as offline or their sensors as faulty.
    pub liveness: LivenessConfig,
    /// Interval of the pipeline's state on [`Outputs::saved`].
    pub save_every: Duration,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            tick: Duration::from_millis(20),
            report_every: Duration::from_secs(1),
            queue: 4096,
            liveness: LivenessConfig::default(),
            save_every: Duration::from_secs(5),
        }
    }
}

/// The state the service ends with.
#[derive(Debug)]
pub struct Summary {
    /// The last ingest report.
    pub ingest: IngestReport,
    /// Fusion counters.
    pub fusion: FusionStats,
    /// Events raised.
    pub events: u64,
    /// Tracks alive at the end.
    pub tracks: Vec<TrackSnapshot>,
    /// The pipeline's state at the end, for a restart to continue from.
    pub state: PipelineState,
}

/// What the service takes besides the datagrams: reloads while it runs, and the state a
/// restarted host continues from (fused first, and published, so it is recorded first).
#[derive(Debug)]
pub struct Control {
    /// Reloads (SIGHUP).
    pub reloads: mpsc::Receiver<Reload>,
    /// The saved state to continue from.
    pub restore: Option<Arc<PipelineState>>,
}

impl Control {
    /// No reloads, nothing to continue from.
    pub fn none() -> Self {
        Control {
            // The sender is dropped at once: the channel reads as closed.
            reloads: mpsc::channel(1).1,
            restore: None,
        }
    }
}

/// Runs ingest and the pipeline (fusion and events; a bare [`crate::fusion::Fusion`] gets
/// default event thresholds and no zones) on `socket` until `shutdown` completes.
///
/// # Errors
/// Only if a task panicked; socket errors are logged and survived.
pub async fn run(
    socket: UdpSocket,
    ingest: Ingest,
    pipeline: impl Into<Pipeline>,
    outputs: Outputs,
    cfg: ServiceConfig,
    clock: HostClock,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<Summary> {
    run_controlled(
        socket,
        ingest,
        pipeline,
        outputs,
        cfg,
        clock,
        Control::none(),
        shutdown,
    )
    .await
}

/// [`run`], under `control`: it first continues from the saved state if there is one, then
/// takes [`Reload`]s while it runs: keys apply at once in ingest (no unit loses its state), a
/// site goes to the pipeline in order with the frames (no track is dropped) and is published
/// on [`Outputs::site`].
///
/// # Errors
/// Only if a task panicked; socket errors are logged and survived.
#[allow(clippy::too_many_arguments)]
pub async fn run_controlled(
    socket: UdpSocket,
    mut ingest: Ingest,
    pipeline: impl Into<Pipeline>,
    outputs: Outputs,
    cfg: ServiceConfig,
    clock: HostClock,
    control: Control,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<Summary> {
    let Control {
        mut reloads,
        restore,
    } = control;
    let (tx, mut rx) = mpsc::channel::<Input>(cfg.queue.max(1));
    let mut pipeline: Pipeline = pipeline.into();
    let out = outputs.clone();
    let fusion_task = tokio::spawn(async move {
        let mut tick = tokio::time::interval(cfg.tick);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut save = tokio::time::interval(cfg.save_every.max(Duration::from_millis(100)));
        save.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut raised = 0u64;
        let mut first = restore.map(Input::Restore);
        loop {
            let input = match first.take() {
                Some(input) => input,
                None => tokio::select! {
                    v = rx.recv() => match v {
                        Some(input) => input,
                        None => break,
                    },
                    _ = tick.tick() => Input::Tick(i64::try_from(clock.now_us()).unwrap_or(i64::MAX)),
                    _ = save.tick() => {
                        out.saved.send_replace(Some((clock.now_us(), Arc::new(pipeline.state()))));
                        continue;
                    }
                },
            };
            // Published before it is fused, so the recorder has every input in fusion's order.
            let input = Arc::new(input);
            // No subscriber is not an error, on any channel.
            let _ = out.inputs.send(input.clone());
            let step = pipeline.step(&input);
            if let Input::Site(r) = &*input {
                out.site.send_replace(Some(r.site.clone()));
            }
            let publish = step.has_update();
            if publish {
                let _ = out.updates.send(Arc::new(step.update));
            }
            for e in step.events {
                raised += 1;
                let _ = out.events.send(Arc::new(e));
            }
        }
        (pipeline, raised)
    });

    let health = outputs.health.clone();
    let ingest_task = tokio::spawn(async move {
        let mut buf = vec![0u8; 2048];
        let mut out = Vec::new();
        let mut tick = tokio::time::interval(cfg.tick);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut last_report = Instant::now();
        let mut backlog_drops = 0u64;
        let mut send_errors = 0u64;
        let mut recv_errors = 0u64;
        let mut liveness = Liveness::new(cfg.liveness, clock.now_us());
        let mut last_liveness = Instant::now();
        // Liveness changes and site reloads wait here if fusion's queue is full: an alarm or
        // a reload is never dropped.
        let mut control: VecDeque<Input> = VecDeque::new();
        let mut reloads_open = true;
        tokio::pin!(shutdown);
        let report = |ing: &Ingest, backlog: u64, send: u64| IngestReport {
            time_us: clock.now_us(),
            accepted: ing.accepted(),
            drops: ing.drops(),
            units: ing.health(),
            fusion_backlog_drops: backlog,
            send_errors: send,
        };
        loop {
            tokio::select! {
                biased;
                () = &mut shutdown => break,
                r = socket.recv_from(&mut buf) => match r {
                    Ok((n, from)) => {
                        let now = clock.now_us();
                        if let Outcome::View(v) = ingest.handle(&buf[..n], from, now, &mut out) {
                            if tx.try_send(Input::Frame(v)).is_err() {
                                backlog_drops += 1;
                            }
                        }
                    }
                    Err(e) => {
                        // ICMP errors from earlier sends surface here on Linux; nothing a
                        // peer sends may stop the loop. Back off briefly on anything else.
                        if e.kind() != std::io::ErrorKind::ConnectionRefused {
                            recv_errors += 1;
                            if recv_errors % 100 == 1 {
                                tracing::warn!(cause = %e, "UDP receive failed");
                            }
                            tokio::time::sleep(Duration::from_millis(5)).await;
                        }
                    }
                },
                _ = tick.tick() => {
                    let now = clock.now_us();
                    ingest.poll(now, &mut out);
                    if last_liveness.elapsed() >= LIVENESS_EVERY {
                        last_liveness = Instant::now();
                        control.extend(liveness.poll(now, &ingest.health()).into_iter().map(Input::Unit));
                    }
                }
                r = reloads.recv(), if reloads_open => match r {
                    None => reloads_open = false,
                    Some(Reload::Keys(keys)) => {
                        let c = ingest.set_keys(&keys.current, &keys.next);
                        tracing::info!(
                            added = ?ids(&c.added),
                            removed = ?ids(&c.removed),
                            replaced = ?ids(&c.replaced),
                            rotation_changed = ?ids(&c.rotation),
                            rotating = ?ids(&ingest.rotating()),
                            "keys reloaded"
                        );
                    }
                    Some(Reload::Site { site, text }) => {
                        control.push_back(Input::Site(SiteReload {
                            time_us: i64::try_from(clock.now_us()).unwrap_or(i64::MAX),
                            site,
                            text,
                        }));
                    }
                },
            }
            while let Some(input) = control.pop_front() {
                if let Err(e) = tx.try_send(input) {
                    control.push_front(e.into_inner());
                    break;
                }
            }
            for o in out.drain(..) {
                if let Err(e) = socket.send_to(&o.bytes, o.to).await {
                    send_errors += 1;
                    tracing::debug!(to = %o.to, cause = %e, "downlink send failed");
                }
            }
            if last_report.elapsed() >= cfg.report_every {
                last_report = Instant::now();
                health.send_replace(report(&ingest, backlog_drops, send_errors));
            }
        }
        let r = report(&ingest, backlog_drops, send_errors);
        health.send_replace(r.clone());
        // Dropping the sender lets the fusion task finish the queue and end.
        drop(tx);
        r
    });

    let ingest_report = ingest_task.await?;
    let (pipeline, events) = fusion_task.await?;
    Ok(Summary {
        ingest: ingest_report,
        fusion: pipeline.fusion().stats(),
        events,
        tracks: pipeline.tracks(),
        state: pipeline.state(),
    })
}

/// A consumer that logs lifecycle changes and, about once a second, every confirmed track.
/// The template for later consumers (events, dashboard, recorder, MQTT): subscribe, skip on
/// lag, end when the sender is gone.
pub async fn log_tracks(mut rx: broadcast::Receiver<Arc<FusedUpdate>>) {
    let mut last: std::collections::HashMap<u64, Instant> = std::collections::HashMap::new();
    loop {
        match rx.recv().await {
            Ok(u) => {
                for c in &u.changes {
                    match c {
                        Lifecycle::Merged { from, into } => {
                            tracing::info!(track = into, merged = from, "duplicate track merged")
                        }
                        other => tracing::info!(change = ?other, "track"),
                    }
                }
                for t in &u.tracks {
                    let due = last
                        .get(&t.id)
                        .is_none_or(|at| at.elapsed() >= Duration::from_secs(1));
                    if due && t.state == crate::fusion::TrackState::Confirmed {
                        last.insert(t.id, Instant::now());
                        let [x, y] = t.floor_position();
                        let head = t.joints[protocol::Joint::Head.index()][2];
                        tracing::info!(
                            track = t.id,
                            x = format_args!("{x:.2}"),
                            y = format_args!("{y:.2}"),
                            head_z = format_args!("{head:.2}"),
                            units = ?t.units.iter().map(|u| u.0).collect::<Vec<_>>(),
                            "person"
                        );
                    }
                }
                last.retain(|_, at| at.elapsed() < Duration::from_secs(30));
            }
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!(skipped = n, "track log fell behind");
            }
            Err(broadcast::error::RecvError::Closed) => break,
        }
    }
}

/// A consumer that logs every event (falls and bed exits as warnings: someone must go).
pub async fn log_events(mut rx: broadcast::Receiver<Arc<Event>>) {
    loop {
        match rx.recv().await {
            Ok(e) => {
                let zone = e.zone.as_deref().unwrap_or("-");
                match &e.kind {
                    EventKind::Fall { position, .. } => tracing::warn!(
                        track = e.track,
                        zone,
                        x = format_args!("{:.2}", position[0]),
                        y = format_args!("{:.2}", position[1]),
                        "FALL"
                    ),
                    EventKind::BedExit { stage, .. } => {
                        tracing::warn!(track = e.track, zone, stage = ?stage, "BED EXIT")
                    }
                    EventKind::UnitOffline { last_seen_us } => {
                        tracing::warn!(unit = e.unit, last_seen_us, "UNIT OFFLINE")
                    }
                    EventKind::SensorFault { sensor } => {
                        tracing::warn!(unit = e.unit, sensor, "SENSOR FAULT")
                    }
                    EventKind::UnitRebooted { epoch, previous } => {
                        tracing::warn!(unit = e.unit, epoch, previous, "unit rebooted")
                    }
                    other if e.unit.is_some() => {
                        tracing::info!(unit = e.unit, event = other.name(), "unit event")
                    }
                    other => tracing::info!(track = e.track, zone, event = other.name(), "event"),
                }
            }
            Err(broadcast::error::RecvError::Lagged(n)) => {
                tracing::warn!(skipped = n, "event log fell behind");
            }
            Err(broadcast::error::RecvError::Closed) => break,
        }
    }
}
