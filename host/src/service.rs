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

/// The host's time axis for one run: monotonic microseconds since the service started (or
/// since an earlier run started, when this one continues its tracks: [`HostClock::resume`]),
/// their mapping to wall-clock time, and the run's id, which makes event ids unique across
/// restarts ([`HostClock::event_uid`]).
#[derive(Debug, Clone, Copy)]
pub struct HostClock {
    origin: Instant,
    offset_us: u64,
    /// Wall-clock time of host time 0, Unix ns.
    zero_unix_ns: u64,
    run: uuid::Uuid,
}

fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

impl HostClock {
    /// A clock reading zero now, with a new run id.
    pub fn start() -> Self {
        Self::resume(0)
    }

    /// A clock reading `now_us` now, with a new run id: a restarted host continues the time
    /// axis its saved tracks are on.
    pub fn resume(now_us: u64) -> Self {
        HostClock {
            origin: Instant::now(),
            offset_us: now_us,
            zero_unix_ns: unix_now_ns().saturating_sub(now_us.saturating_mul(1000)),
            run: uuid::Uuid::new_v4(),
        }
    }

    /// The clock of a recorded run (host time 0 at `zero_unix_ns`, the run's id): what a
    /// replay dates its output by. Its [`HostClock::now_us`] counts from now.
    pub fn recorded(zero_unix_ns: u64, run: uuid::Uuid) -> Self {
        HostClock {
            origin: Instant::now(),
            offset_us: 0,
            zero_unix_ns,
            run,
        }
    }

    /// Microseconds since start.
    pub fn now_us(&self) -> u64 {
        u64::try_from(self.origin.elapsed().as_micros())
            .unwrap_or(u64::MAX)
            .saturating_add(self.offset_us)
    }

    /// Wall-clock time of host time 0, Unix ns.
    pub fn zero_unix_ns(&self) -> u64 {
        self.zero_unix_ns
    }

    /// This run's id.
    pub fn run_id(&self) -> uuid::Uuid {
        self.run
    }

    /// Wall-clock time of host time `time_us`, Unix ns (host times before 1970 read 0).
    pub fn unix_ns(&self, time_us: i64) -> u64 {
        let ns = i128::from(self.zero_unix_ns) + i128::from(time_us) * 1000;
        u64::try_from(ns.max(0)).unwrap_or(u64::MAX)
    }

    /// Wall-clock time of host time `time_us`, Unix ms.
    pub fn unix_ms(&self, time_us: i64) -> u64 {
        self.unix_ns(time_us) / 1_000_000
    }

    /// Wall-clock time of host time `time_us` as RFC 3339 in UTC, to the millisecond
    /// (`2026-12-25T14:28:52.123Z`).
    pub fn rfc3339(&self, time_us: i64) -> String {
        let t = std::time::UNIX_EPOCH + Duration::from_nanos(self.unix_ns(time_us));
        humantime::format_rfc3339_millis(t).to_string()
    }

    /// An id for the event numbered `id` by this run's pipeline that no other run of any
    /// host gives: the run's id and the number (`<uuid>:<id>`). A restarted host continues
    /// its tracks but not its run id, so its events never repeat an earlier run's.
    pub fn event_uid(&self, id: u64) -> String {
        format!("{}:{id}", self.run)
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
    /// View frames waiting for fusion.
    pub fusion_queue: usize,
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
    /// Fusion's counters, at every lifecycle tick.
    pub fusion: watch::Sender<FusionStats>,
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
            fusion: watch::channel(FusionStats::default()).0,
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
            if let Input::Tick(_) = &*input {
                out.fusion.send_replace(pipeline.fusion().stats());
            }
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
        let report = |ing: &Ingest, backlog: u64, send: u64, queue: usize| IngestReport {
            time_us: clock.now_us(),
            accepted: ing.accepted(),
            drops: ing.drops(),
            units: ing.health(),
            fusion_backlog_drops: backlog,
            send_errors: send,
            fusion_queue: queue,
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
                let queued = tx.max_capacity() - tx.capacity();
                health.send_replace(report(&ingest, backlog_drops, send_errors, queued));
            }
        }
        let r = report(
            &ingest,
            backlog_drops,
            send_errors,
            tx.max_capacity() - tx.capacity(),
        );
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_maps_host_time_to_the_wall_and_names_events_per_run() {
        let run = uuid::Uuid::from_u128(0x5a5a_0000_0000_4000_8000_0000_0000_0001);
        // Host time 0 at 2026-12-25T14:00:00Z.
        let c = HostClock::recorded(1_798_207_200_000_000_000, run);
        assert_eq!(c.rfc3339(0), "2026-12-25T14:00:00.000Z");
        assert_eq!(c.rfc3339(61_234_567), "2026-12-25T14:01:01.234Z");
        assert_eq!(c.unix_ms(-1_000_000), 1_798_207_199_000);
        assert_eq!(c.unix_ns(i64::MIN), 0);
        assert_eq!(c.event_uid(7), "5a5a0000-0000-4000-8000-000000000001:7");
        // Every run of a host, resumed or not, names its events apart.
        let (a, b) = (HostClock::start(), HostClock::resume(5_000_000));
        assert_ne!(a.event_uid(1), b.event_uid(1));
        assert!(b.now_us() >= 5_000_000);
        let wall = |c: &HostClock, t: i64| c.unix_ns(t) as i128;
        // A resumed clock's host times map to the same wall time as before the restart.
        assert!((wall(&b, 5_000_000) - wall(&a, 0)).abs() < 1_000_000_000);
    }
}
