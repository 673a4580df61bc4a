//! The replay source (`[sensor] kind = "replay"`): plays a depth file back through
//! [`DepthSource`], so the unit's pipeline runs unchanged on it.
//!
//! Two kinds of file, told apart by their first bytes:
//!
//! * the unit's own recordings ([`super::recording`], written by `edge record`): frames carry
//!   the device times and frame numbers they were recorded with, and the recorded intrinsics;
//! * ITOP depth maps (`*_depth_map.h5`, real ITOP or the project's synthetic sets; needs the
//!   `itop` feature, [`super::itop`]): frame `i` gets frame number `i` and device time
//!   `round(i * 1e6 / 30)` µs, ITOP's intrinsics, and depth in millimetres rounded from the
//!   file's metres ([`super::itop::metres_to_mm`]).
//!
//! Pacing ([`Pace`]): `Sensor` delivers frames at the rate they were captured: each frame is
//! held back until as much wall time has passed since the first frame as device time did (30
//! fps for ITOP). A consumer that falls more than [`MAX_LAG`] behind is not served a burst of
//! late frames: the schedule restarts from the frame it gets next. Gaps longer than
//! [`MAX_GAP`] in a recording's device times are shortened to it. `Fast` delivers frames as
//! fast as they are asked for.
//!
//! Looping: at the end of the file the replay starts again from its first frame; device
//! times and frame numbers go on increasing across the seam (one frame interval, no dropped
//! frames), as a live sensor's would. Without looping the end is [`SourceError::Ended`].
//!
//! Bad data (a truncated or corrupt record, an unreadable HDF5 chunk) is one
//! [`SourceError::Device`] naming the file, the frame and what was expected, after the frames
//! before it; the replay has then ended ([`SourceError::Ended`] from then on, and
//! [`DepthSource::reopen`] does not start it again: re-reading a broken file would loop the
//! pipeline through the same error). `reopen` of a healthy replay opens the file again and
//! starts from its first frame.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::recording::RecordingReader;
use super::{DepthFrame, DepthSource, SourceError};
use crate::image::Camera;

/// How fast a replay delivers frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// At the recorded rate (device times; 30 fps for ITOP).
    Sensor,
    /// As fast as the consumer asks.
    Fast,
}

impl Pace {
    /// Parses the configuration's value: `sensor` or `fast`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "sensor" => Some(Pace::Sensor),
            "fast" => Some(Pace::Fast),
            _ => None,
        }
    }
}

/// A consumer this far behind the schedule restarts it instead of getting late frames in a
/// burst.
pub const MAX_LAG: Duration = Duration::from_millis(250);
/// Longest wait between two frames of a sensor-paced replay.
pub const MAX_GAP: Duration = Duration::from_secs(2);

/// What to replay and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// The file: a recording or an ITOP `*_depth_map.h5`.
    pub path: PathBuf,
    /// Pacing.
    pub pace: Pace,
    /// Start again at the end.
    pub looping: bool,
}

/// The first bytes of an HDF5 file (at offset 0, where ITOP's and h5py's files have it).
const HDF5_SIGNATURE: [u8; 8] = *b"\x89HDF\r\n\x1a\n";

/// One stored frame, before pacing and loop offsets.
struct Raw {
    device_time_us: u64,
    frame_number: u64,
    depth_mm: Vec<u16>,
}

enum Reader {
    Recording(RecordingReader),
    #[cfg(feature = "itop")]
    Itop(ItopReader),
}

impl Reader {
    fn open(path: &Path) -> Result<Self, SourceError> {
        let mut head = [0u8; 8];
        let n = File::open(path)
            .and_then(|mut f| f.read(&mut head))
            .map_err(|e| boxed(format!("{}: cannot open: {e}", path.display())))?;
        let ext_h5 = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("h5") || e.eq_ignore_ascii_case("hdf5"));
        if (n == 8 && head == HDF5_SIGNATURE) || ext_h5 {
            return Self::open_itop(path);
        }
        Ok(Reader::Recording(RecordingReader::open(path)?))
    }

    #[cfg(feature = "itop")]
    fn open_itop(path: &Path) -> Result<Self, SourceError> {
        Ok(Reader::Itop(ItopReader::open(path)?))
    }

    #[cfg(not(feature = "itop"))]
    fn open_itop(path: &Path) -> Result<Self, SourceError> {
        Err(boxed(format!(
            "{}: an HDF5 (ITOP) file, but this edge was built without the `itop` feature \
             (cargo build -p edge --features itop); expected a ceiling-pose recording",
            path.display()
        )))
    }

    fn size(&self) -> (usize, usize, Camera) {
        match self {
            Reader::Recording(r) => {
                let h = r.header();
                (h.width, h.height, h.camera)
            }
            #[cfg(feature = "itop")]
            Reader::Itop(_) => (super::itop::WIDTH, super::itop::HEIGHT, Camera::ITOP),
        }
    }

    fn next(&mut self) -> Result<Option<Raw>, SourceError> {
        match self {
            Reader::Recording(r) => Ok(r.read_frame()?.map(|f| Raw {
                device_time_us: f.device_time_us,
                frame_number: f.frame_number,
                depth_mm: f.depth_mm,
            })),
            #[cfg(feature = "itop")]
            Reader::Itop(r) => r.next(),
        }
    }

    fn rewind(&mut self) -> Result<(), SourceError> {
        match self {
            Reader::Recording(r) => Ok(r.rewind()?),
            #[cfg(feature = "itop")]
            Reader::Itop(r) => {
                r.rewind();
                Ok(())
            }
        }
    }
}

fn boxed(msg: String) -> SourceError {
    SourceError::Device(msg.into())
}

/// ITOP depth maps, read a few frames at a time.
#[cfg(feature = "itop")]
struct ItopReader {
    file: super::itop::DepthMapFile,
    next: usize,
    batch: std::collections::VecDeque<Raw>,
}

#[cfg(feature = "itop")]
impl ItopReader {
    /// Frames per HDF5 read: amortises the per-read overhead, 2.5 MB of metres at a time.
    const BATCH: usize = 8;

    fn open(path: &Path) -> Result<Self, SourceError> {
        let file =
            super::itop::DepthMapFile::open(path).map_err(|e| SourceError::Device(Box::new(e)))?;
        Ok(Self {
            file,
            next: 0,
            batch: Default::default(),
        })
    }

    fn rewind(&mut self) {
        self.next = 0;
        self.batch.clear();
    }

    fn next(&mut self) -> Result<Option<Raw>, SourceError> {
        use super::itop::{metres_to_mm, FRAME_INTERVAL_US, PIXELS};
        if self.batch.is_empty() && self.next < self.file.len() {
            let (a, b) = (self.next, (self.next + Self::BATCH).min(self.file.len()));
            let metres = self.file.read_depth(a..b).map_err(|e| {
                boxed(format!(
                    "{e} (frames {a}..{b} of {}: expected {} float depth maps)",
                    self.file.len(),
                    b - a
                ))
            })?;
            if metres.len() != (b - a) * PIXELS {
                return Err(boxed(format!(
                    "{}: frames {a}..{b}: {} depth values read; expected {}",
                    self.file.path().display(),
                    metres.len(),
                    (b - a) * PIXELS
                )));
            }
            for (k, m) in metres.chunks_exact(PIXELS).enumerate() {
                let i = (a + k) as u64;
                self.batch.push_back(Raw {
                    device_time_us: (i as f64 * FRAME_INTERVAL_US).round() as u64,
                    frame_number: i,
                    depth_mm: m.iter().map(|&z| metres_to_mm(z)).collect(),
                });
            }
            self.next = b;
        }
        Ok(self.batch.pop_front())
    }
}

/// Plays a recording or an ITOP depth-map file back as a [`DepthSource`].
pub struct ReplaySource {
    cfg: ReplayConfig,
    reader: Reader,
    width: usize,
    height: usize,
    camera: Camera,
    /// Added to the stored (time, number) so both keep increasing across loop seams.
    offset: (u64, u64),
    /// The last frame delivered, after offsets: (time, number), and the interval before it.
    last: Option<(u64, u64)>,
    interval_us: u64,
    /// Set at the end of a pass: the next frame read starts a new one.
    seam: bool,
    frames_this_pass: u64,
    /// Sensor pacing: the device time and wall time the schedule is anchored at.
    anchor: Option<(u64, Instant)>,
    /// Bad data was met: the replay is over.
    failed: bool,
}

impl std::fmt::Debug for ReplaySource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplaySource")
            .field("cfg", &self.cfg)
            .field("size", &(self.width, self.height))
            .field("last", &self.last)
            .field("failed", &self.failed)
            .finish_non_exhaustive()
    }
}

impl ReplaySource {
    /// Opens the file and checks its header (a recording) or its datasets (ITOP).
    ///
    /// # Errors
    /// [`SourceError::Device`] naming the file and what was expected.
    pub fn open(cfg: ReplayConfig) -> Result<Self, SourceError> {
        let reader = Reader::open(&cfg.path)?;
        let (width, height, camera) = reader.size();
        Ok(Self {
            cfg,
            reader,
            width,
            height,
            camera,
            offset: (0, 0),
            last: None,
            interval_us: (1e6 / 30.0) as u64,
            seam: false,
            frames_this_pass: 0,
            anchor: None,
            failed: false,
        })
    }

    /// Frame size and intrinsics of the file.
    pub fn format(&self) -> (usize, usize, Camera) {
        (self.width, self.height, self.camera)
    }

    /// The next stored frame, looping if configured; `None` at the end.
    fn read(&mut self) -> Result<Option<Raw>, SourceError> {
        loop {
            match self.reader.next()? {
                Some(raw) => {
                    if self.seam {
                        self.seam = false;
                        if let Some((t, n)) = self.last {
                            self.offset = (
                                t.wrapping_add(self.interval_us)
                                    .wrapping_sub(raw.device_time_us),
                                n.wrapping_add(1).wrapping_sub(raw.frame_number),
                            );
                        }
                    }
                    self.frames_this_pass += 1;
                    return Ok(Some(raw));
                }
                // A pass without frames would loop forever.
                None if self.cfg.looping && self.frames_this_pass > 0 => {
                    self.reader.rewind()?;
                    self.seam = true;
                    self.frames_this_pass = 0;
                }
                None => return Ok(None),
            }
        }
    }

    /// Sensor pacing: waits until frame time `t` is due.
    fn wait_until_due(&mut self, t: u64) {
        let now = Instant::now();
        let Some((t0, at)) = self.anchor else {
            self.anchor = Some((t, now));
            return;
        };
        let Some(ahead) = t.checked_sub(t0) else {
            // Device time went backwards: start the schedule again here.
            self.anchor = Some((t, now));
            return;
        };
        // Durations only (no `Instant + huge`), so any device time in a file is safe.
        let (ahead, elapsed) = (Duration::from_micros(ahead), now.duration_since(at));
        if let Some(wait) = ahead.checked_sub(elapsed) {
            if wait > MAX_GAP {
                std::thread::sleep(MAX_GAP);
                self.anchor = Some((t, Instant::now()));
            } else {
                std::thread::sleep(wait);
            }
        } else if elapsed - ahead > MAX_LAG {
            self.anchor = Some((t, now));
        }
    }
}

impl DepthSource for ReplaySource {
    fn next_frame(&mut self) -> Result<DepthFrame, SourceError> {
        if self.failed {
            return Err(SourceError::Ended);
        }
        let raw = match self.read() {
            Ok(Some(raw)) => raw,
            Ok(None) => return Err(SourceError::Ended),
            Err(e) => {
                self.failed = true;
                return Err(e);
            }
        };
        let t = raw.device_time_us.wrapping_add(self.offset.0);
        let n = raw.frame_number.wrapping_add(self.offset.1);
        if let Some((lt, _)) = self.last {
            if let Some(dt) = t.checked_sub(lt).filter(|&dt| dt > 0) {
                self.interval_us = dt;
            }
        }
        if self.cfg.pace == Pace::Sensor {
            self.wait_until_due(t);
        }
        self.last = Some((t, n));
        Ok(DepthFrame {
            width: self.width,
            height: self.height,
            depth_mm: raw.depth_mm,
            camera: self.camera,
            device_time_us: t,
            received: Instant::now(),
            frame_number: n,
        })
    }

    fn reopen(&mut self) -> Result<(), SourceError> {
        if self.failed {
            return Ok(());
        }
        *self = Self::open(self.cfg.clone())?;
        Ok(())
    }
}
