//! The unit's main loop: capture thread -> drop-oldest queue -> people -> pose model -> sealed
//! frames -> UDP, with `Hello` at start and periodically, `Status` every second and the clock
//! exchange with the host.
//!
//! The capture thread owns the depth source. A disconnected sensor is re-opened with a backoff
//! until it returns (the sensor state in `Status` says `disconnected` meanwhile); a finite
//! source (a recording) ends the run. Inference always takes the newest frame: when it falls
//! behind, the queue drops the oldest and counts it.
//!
//! What is said to the host is the [`UnitSession`]'s: this loop is the I/O shell around it (the
//! socket, the clock, the capture thread). The unit clock of `capture_us` and the clock exchange
//! is microseconds since the pipeline started. The boot epoch comes from the state file
//! ([`EpochFile`]), bumped and synced before the first frame is sealed and again whenever the
//! host asks for a new one.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use std::path::PathBuf;

use protocol::{Hello, ModelVersion, SemVer, SensorState, UnitId, UnitKey};

use crate::epoch::{EpochError, EpochFile};
use crate::people::background::{AdaptConfig, Background};
use crate::people::FinderConfig;
use crate::pose_model::PoseModel;
use crate::queue::{DropOldest, Pop};
use crate::session::{SessionConfig, UnitCounters, UnitSession};
use crate::skeletons::{FrameConfig, FrameProcessor, Processed};
use crate::source::{DepthFrame, DepthSource, SourceError};
use crate::uplink::{Link, LinkStats};

/// Most people a unit reports per frame by default: more than fit under a ceiling sensor's
/// view (about 3 x 2 m of floor at 2.8 m), sent as several `Skeletons` messages of 4.
pub const MAX_PEOPLE_PER_FRAME: usize = 16;

/// Everything the loop needs besides the source and the model.
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// This unit.
    pub unit: UnitId,
    /// Its key.
    pub key: UnitKey,
    /// Where the host listens.
    pub host: SocketAddr,
    /// Local address to bind.
    pub bind: SocketAddr,
    /// The boot epoch state file (`STATE_DIR/epoch`, [`EpochFile`]).
    pub epoch_file: PathBuf,
    /// People finding.
    pub finder: FinderConfig,
    /// A saved background; `None` learns one from the first `learn_frames` frames.
    pub background: Option<Background>,
    /// Where a learned background is saved, to be loaded at the next start.
    pub background_file: Option<PathBuf>,
    /// Frames to learn the background from.
    pub learn_frames: usize,
    /// How the background adapts to the room changing; `None`: never.
    pub adapt: Option<AdaptConfig>,
    /// Most people per frame sent (largest first; beyond 4, further `Skeletons` frames with
    /// the same capture time carry them).
    pub max_people: usize,
    /// Capacity of the capture queue.
    pub queue: usize,
    /// Interval of `Status` messages.
    pub status_every: Duration,
    /// Interval of `Hello` messages.
    pub hello_every: Duration,
    /// Wait between attempts to re-open a lost sensor.
    pub reopen_backoff: Duration,
    /// The sensor's frame rate, for `Hello`.
    pub nominal_fps: u8,
    /// Stop after this many processed frames (benchmarks and tests); `None` runs until the
    /// source ends or `stop` is set.
    pub max_frames: Option<u64>,
}

impl PipelineConfig {
    /// Defaults for a ceiling unit talking to `host`, its boot epoch kept in `epoch_file`.
    pub fn new(unit: UnitId, key: UnitKey, host: SocketAddr, epoch_file: PathBuf) -> Self {
        PipelineConfig {
            unit,
            key,
            host,
            bind: SocketAddr::from(([0, 0, 0, 0], 0)),
            epoch_file,
            finder: FinderConfig::ceiling(),
            background: None,
            background_file: None,
            learn_frames: 30,
            adapt: Some(AdaptConfig::default()),
            max_people: MAX_PEOPLE_PER_FRAME,
            queue: 2,
            status_every: Duration::from_secs(1),
            hello_every: Duration::from_secs(10),
            reopen_backoff: Duration::from_millis(500),
            nominal_fps: 30,
            max_frames: None,
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PipelineReport {
    /// Frames the source delivered.
    pub captured: u64,
    /// Frames the source lost (gaps in its frame numbers).
    pub dropped_by_source: u64,
    /// Frames dropped because inference was behind.
    pub dropped_by_queue: u64,
    /// Frames that went through people finding and the model.
    pub processed: u64,
    /// Frames used to learn the background.
    pub learning: u64,
    /// People sent in `Skeletons` messages.
    pub people_sent: u64,
    /// Times the sensor was re-opened after a loss.
    pub reopens: u64,
    /// Link counters.
    pub link: LinkStats,
    /// The boot epoch the run ended in.
    pub epoch: u32,
    /// Epochs started during the run at the host's request.
    pub epochs_started: u64,
}

/// Why the loop could not run.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The socket could not be bound.
    #[error("uplink socket on {bind}: {source}")]
    Socket {
        /// Address.
        bind: SocketAddr,
        /// Cause.
        source: std::io::Error,
    },
    /// The capture thread could not start.
    #[error("capture thread: {0}")]
    Thread(std::io::Error),
    /// The boot epoch could not be read and bumped: nothing was sealed.
    #[error(transparent)]
    Epoch(#[from] EpochError),
}

#[derive(Default)]
struct Shared {
    captured: AtomicU64,
    dropped_by_source: AtomicU64,
    reopens: AtomicU64,
    sensor: AtomicU8,
}

fn capture<S: DepthSource>(
    mut source: S,
    queue: &DropOldest<DepthFrame>,
    shared: &Shared,
    stop: &AtomicBool,
    backoff: Duration,
) {
    let set = |s: SensorState| shared.sensor.store(s.0, Ordering::Relaxed);
    set(SensorState::STARTING);
    let mut last_number: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) {
        match source.next_frame() {
            Ok(f) => {
                set(SensorState::STREAMING);
                shared.captured.fetch_add(1, Ordering::Relaxed);
                if let Some(n) = last_number {
                    let gap = f.frame_number.saturating_sub(n).saturating_sub(1);
                    shared.dropped_by_source.fetch_add(gap, Ordering::Relaxed);
                }
                last_number = Some(f.frame_number);
                queue.push(f);
            }
            Err(SourceError::Timeout { .. }) => set(SensorState::STALLED),
            Err(SourceError::Ended) => break,
            Err(e) => {
                let disconnected = matches!(e, SourceError::Disconnected);
                set(if disconnected {
                    SensorState::DISCONNECTED
                } else {
                    SensorState::FAULT
                });
                tracing::warn!("depth source: {e}; re-opening");
                while !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(backoff);
                    match source.reopen() {
                        Ok(()) => {
                            shared.reopens.fetch_add(1, Ordering::Relaxed);
                            tracing::info!("depth source re-opened");
                            set(SensorState::STARTING);
                            last_number = None;
                            break;
                        }
                        Err(e) => tracing::debug!("re-open failed: {e}"),
                    }
                }
            }
        }
    }
    queue.close();
}

/// Saves a background the processor learned or adapted, if a file is configured.
fn save_background(processor: &mut FrameProcessor, path: Option<&std::path::Path>) {
    if let (Some(bg), Some(path)) = (processor.take_learned(), path) {
        match bg.save(path) {
            Ok(()) => tracing::info!(path = %path.display(), "background saved"),
            Err(e) => tracing::error!("saving the background: {e}"),
        }
    }
}

fn board_temperature() -> Option<i16> {
    let s = std::fs::read_to_string("/sys/class/thermal/thermal_zone0/temp").ok()?;
    let milli: i32 = s.trim().parse().ok()?;
    i16::try_from(milli / 100).ok()
}

/// Runs the unit until the source ends, `stop` is set, or `max_frames` frames are processed.
///
/// # Errors
/// The socket cannot be bound or the capture thread cannot start. Everything after that
/// (sensor loss, host loss, bad frames) is handled and counted, not returned.
pub fn run<S: DepthSource + Send + 'static>(
    source: S,
    estimator: &dyn PoseModel,
    cfg: PipelineConfig,
    stop: Arc<AtomicBool>,
) -> Result<PipelineReport, PipelineError> {
    let started = Instant::now();
    let now_us = || started.elapsed().as_micros() as u64;
    // Before anything can be sealed: the epoch of this start, persisted.
    let mut epoch = EpochFile::begin(&cfg.epoch_file)?;
    let mut link = Link::new(cfg.bind, cfg.host).map_err(|source| PipelineError::Socket {
        bind: cfg.bind,
        source,
    })?;
    let queue = Arc::new(DropOldest::new(cfg.queue));
    let shared = Arc::new(Shared::default());
    let capture_thread = {
        let (q, s, st) = (queue.clone(), shared.clone(), stop.clone());
        let backoff = cfg.reopen_backoff;
        std::thread::Builder::new()
            .name("capture".into())
            .spawn(move || capture(source, &q, &s, &st, backoff))
            .map_err(PipelineError::Thread)?
    };

    let mut report = PipelineReport::default();
    let mut processor = FrameProcessor::new(FrameConfig {
        finder: cfg.finder,
        background: cfg.background.clone(),
        learn_frames: cfg.learn_frames,
        max_people: cfg.max_people,
        adapt: cfg.adapt,
    });
    let mut out = Vec::new();
    let mut session = UnitSession::start(
        SessionConfig {
            unit: cfg.unit,
            key: cfg.key.clone(),
            hello: Hello {
                firmware: SemVer {
                    major: env!("CARGO_PKG_VERSION_MAJOR").parse().unwrap_or(0),
                    minor: env!("CARGO_PKG_VERSION_MINOR").parse().unwrap_or(0),
                    patch: env!("CARGO_PKG_VERSION_PATCH").parse().unwrap_or(0),
                },
                model: ModelVersion {
                    family: estimator.family(),
                    weights_digest: estimator.weights_digest(),
                },
                intrinsics: processor.intrinsics(),
                nominal_fps: cfg.nominal_fps,
            },
            hello_every_us: cfg.hello_every.as_micros() as u64,
            status_every_us: cfg.status_every.as_micros() as u64,
        },
        epoch.current(),
        now_us(),
        &mut out,
    );
    link.send_all(&mut out);
    let mut buf = [0u8; 2048];
    let mut epoch_failures = 0u64;
    let mut epoch_tried: Option<Instant> = None;
    let mut temperature = (Instant::now(), board_temperature());

    loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Some(n) = cfg.max_frames {
            if report.processed >= n {
                break;
            }
        }
        while let Some(n) = link.recv(&mut buf) {
            let received = now_us();
            session.downlink(&buf[..n], received, now_us(), &mut out);
            link.send_all(&mut out);
        }
        // A failing state file is tried again once a second, not on every frame.
        if session.wants_new_epoch()
            && epoch_tried.is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            epoch_tried = Some(Instant::now());
            match epoch.advance() {
                Ok(e) => {
                    tracing::info!(epoch = e, "started a new boot epoch at the host's request");
                    // `advance` only ever moves forward, so the session accepts it.
                    let _ = session.start_epoch(e, now_us(), &mut out);
                }
                Err(e) => {
                    // The current epoch stays in force (no nonce repeats); the host refuses it
                    // until the file can be written.
                    if epoch_failures % 100 == 0 {
                        tracing::error!("cannot start a new boot epoch: {e}");
                    }
                    epoch_failures += 1;
                }
            }
        }
        match queue.pop(Duration::from_millis(20)) {
            Pop::Closed => break,
            Pop::Empty => {}
            Pop::Item(frame) => match processor.process(
                estimator,
                &frame,
                frame
                    .received
                    .saturating_duration_since(started)
                    .as_micros() as u64,
            ) {
                Processed::Learning => {
                    report.learning += 1;
                    save_background(&mut processor, cfg.background_file.as_deref());
                }
                Processed::Skipped => {}
                Processed::People { capture_us, people } => {
                    session.set_intrinsics(processor.intrinsics(), now_us(), &mut out);
                    let latency_us =
                        u32::try_from(frame.received.elapsed().as_micros()).unwrap_or(u32::MAX);
                    session.skeletons(capture_us, latency_us, &people, &mut out);
                    report.people_sent += people.len() as u64;
                    report.processed += 1;
                    save_background(&mut processor, cfg.background_file.as_deref());
                }
            },
        }
        if temperature.0.elapsed() >= cfg.status_every {
            temperature = (Instant::now(), board_temperature());
        }
        let counters = UnitCounters {
            frames_captured: shared.captured.load(Ordering::Relaxed),
            frames_dropped: shared.dropped_by_source.load(Ordering::Relaxed) + queue.dropped(),
            frames_done: report.processed + report.learning,
            sensor: SensorState(shared.sensor.load(Ordering::Relaxed)),
            temperature_decidegc: temperature.1,
        };
        session.tick(now_us(), &counters, &mut out);
        link.send_all(&mut out);
    }
    stop.store(true, Ordering::Relaxed);
    queue.close();
    let _ = capture_thread.join();
    report.captured = shared.captured.load(Ordering::Relaxed);
    report.dropped_by_source = shared.dropped_by_source.load(Ordering::Relaxed);
    report.dropped_by_queue = queue.dropped();
    report.reopens = shared.reopens.load(Ordering::Relaxed);
    report.link = LinkStats {
        received: session.stats.received,
        rejected: session.stats.rejected,
        ..link.stats
    };
    report.epoch = session.epoch();
    report.epochs_started = session.stats.epochs_started;
    Ok(report)
}
