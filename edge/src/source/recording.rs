//! The unit's own depth recordings: the file format, its writer ([`RecordingWriter`], used by
//! `edge record`) and its reader ([`RecordingReader`], used by the replay source).
//!
//! A recording is written on the unit's own disk and stays there: it holds depth images, and no
//! image ever leaves the unit (only skeletons go on the wire). Copying one off a unit is a
//! deliberate act of whoever administers it, not something the software does.
//!
//! # Format, version 1
//!
//! Everything little-endian. A 40-byte header, then frame records back to back until the end
//! of the file (there is no frame count, so a recording cut short by a crash or a full disk is
//! still readable up to its last whole frame).
//!
//! Header:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `CPDEPTH\0` (`43 50 44 45 50 54 48 00`) |
//! | 8 | 2 | format version, u16 = 1 |
//! | 10 | 2 | header length in bytes, u16 = 40 (a reader skips to it; later versions may append fields) |
//! | 12 | 2 | width in pixels, u16, 1..=4096 |
//! | 14 | 2 | height in pixels, u16, 1..=4096 |
//! | 16 | 16 | intrinsics fx, fy, cx, cy: f32 each (pixels) |
//! | 32 | 4 | reserved, 0 |
//! | 36 | 4 | CRC-32 (IEEE, as `crc32fast`) of bytes 0..36 |
//!
//! Frame record (`24 + 2 * width * height` bytes):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | record magic `CPFR` (`43 50 46 52`) |
//! | 4 | 8 | device time, µs, u64 ([`DepthFrame::device_time_us`]) |
//! | 12 | 8 | frame number, u64 ([`DepthFrame::frame_number`]) |
//! | 20 | 2·w·h | depth, u16 millimetres, row-major, 0 = no reading |
//! | 20 + 2·w·h | 4 | CRC-32 of the record's bytes before it (magic included) |
//!
//! A reader refuses another magic, another major version, a header CRC that does not match,
//! and sizes out of range; in the frames, a record that stops short (truncated), a wrong
//! record magic or a CRC mismatch is a [`RecordingError`] naming the file, the frame index
//! (0-based, in file order) and what was expected. Frames before it are delivered.

use std::fs::File;
use std::io::{BufReader, BufWriter, ErrorKind, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::{DepthFrame, DepthSource, SourceError};
use crate::image::Camera;

/// File magic.
pub const MAGIC: [u8; 8] = *b"CPDEPTH\0";
/// Frame record magic.
pub const FRAME_MAGIC: [u8; 4] = *b"CPFR";
/// The version this module writes and reads.
pub const VERSION: u16 = 1;
/// Header length of version 1.
pub const HEADER_LEN: u16 = 40;
/// Largest width or height accepted (a 4096 x 4096 frame is 32 MiB).
pub const MAX_SIDE: u16 = 4096;

/// Bytes of one frame record at `width` x `height`.
pub fn record_len(width: usize, height: usize) -> usize {
    24 + 2 * width * height
}

/// What went wrong with a recording: the file, the frame (if the problem is in one) and what
/// was expected.
#[derive(Debug, thiserror::Error)]
#[error("{}: {}{problem}", path.display(), frame.map(|i| format!("frame {i}: ")).unwrap_or_default())]
pub struct RecordingError {
    /// The file.
    pub path: PathBuf,
    /// 0-based index of the frame at fault, if any.
    pub frame: Option<u64>,
    /// What was found and what was expected.
    pub problem: String,
}

impl RecordingError {
    fn new(path: &Path, frame: Option<u64>, problem: impl Into<String>) -> Self {
        Self {
            path: path.to_path_buf(),
            frame,
            problem: problem.into(),
        }
    }
}

impl From<RecordingError> for SourceError {
    fn from(e: RecordingError) -> Self {
        SourceError::Device(Box::new(e))
    }
}

/// The header's content.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordingHeader {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// The camera's intrinsics at this resolution.
    pub camera: Camera,
}

impl RecordingHeader {
    fn encode(&self) -> [u8; HEADER_LEN as usize] {
        let mut b = [0u8; HEADER_LEN as usize];
        b[0..8].copy_from_slice(&MAGIC);
        b[8..10].copy_from_slice(&VERSION.to_le_bytes());
        b[10..12].copy_from_slice(&HEADER_LEN.to_le_bytes());
        // Sizes are checked to fit 1..=MAX_SIDE before a header is built.
        b[12..14].copy_from_slice(&(self.width as u16).to_le_bytes());
        b[14..16].copy_from_slice(&(self.height as u16).to_le_bytes());
        let k = self.camera;
        for (i, v) in [k.fx, k.fy, k.cx, k.cy].into_iter().enumerate() {
            b[16 + 4 * i..20 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        let crc = crc32fast::hash(&b[..36]);
        b[36..40].copy_from_slice(&crc.to_le_bytes());
        b
    }
}

fn check_size(path: &Path, width: usize, height: usize) -> Result<(), RecordingError> {
    let ok = |n: usize| (1..=usize::from(MAX_SIDE)).contains(&n);
    if ok(width) && ok(height) {
        Ok(())
    } else {
        Err(RecordingError::new(
            path,
            None,
            format!("frame size {width}x{height}; expected 1..={MAX_SIDE} pixels per side"),
        ))
    }
}

fn u16_at(b: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([b[i], b[i + 1]])
}
fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}
fn u64_at(b: &[u8], i: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[i..i + 8]);
    u64::from_le_bytes(a)
}
fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_bits(u32_at(b, i))
}

/// Writes a recording: [`create`](Self::create) writes the header, each
/// [`write_frame`](Self::write_frame) one record, [`finish`](Self::finish) flushes and syncs.
/// A writer dropped unfinished leaves whatever was flushed, which reads back as far as it is
/// whole.
#[derive(Debug)]
pub struct RecordingWriter {
    path: PathBuf,
    out: BufWriter<File>,
    header: RecordingHeader,
    frames: u64,
    record: Vec<u8>,
}

impl RecordingWriter {
    /// Creates (or replaces) `path` and writes the header.
    ///
    /// # Errors
    /// A size out of range, or the file cannot be created or written.
    pub fn create(path: &Path, header: RecordingHeader) -> Result<Self, RecordingError> {
        check_size(path, header.width, header.height)?;
        let io = |e: std::io::Error| RecordingError::new(path, None, format!("cannot write: {e}"));
        let file = File::create(path).map_err(io)?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        out.write_all(&header.encode()).map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            out,
            header,
            frames: 0,
            record: Vec::with_capacity(record_len(header.width, header.height)),
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The header this file was created with.
    pub fn header(&self) -> RecordingHeader {
        self.header
    }

    /// Appends one frame.
    ///
    /// # Errors
    /// A frame of another size or with other intrinsics than the header's (one recording is
    /// one stream), or a write error.
    pub fn write_frame(&mut self, f: &DepthFrame) -> Result<(), RecordingError> {
        let h = self.header;
        let i = Some(self.frames);
        if (f.width, f.height) != (h.width, h.height) || f.depth_mm.len() != h.width * h.height {
            return Err(RecordingError::new(
                &self.path,
                i,
                format!(
                    "{}x{} frame with {} pixels; expected {}x{} like the recording's first",
                    f.width,
                    f.height,
                    f.depth_mm.len(),
                    h.width,
                    h.height
                ),
            ));
        }
        if f.camera != h.camera {
            return Err(RecordingError::new(
                &self.path,
                i,
                format!(
                    "camera {:?}; expected the recording's {:?}",
                    f.camera, h.camera
                ),
            ));
        }
        let r = &mut self.record;
        r.clear();
        r.extend_from_slice(&FRAME_MAGIC);
        r.extend_from_slice(&f.device_time_us.to_le_bytes());
        r.extend_from_slice(&f.frame_number.to_le_bytes());
        for d in &f.depth_mm {
            r.extend_from_slice(&d.to_le_bytes());
        }
        let crc = crc32fast::hash(r);
        r.extend_from_slice(&crc.to_le_bytes());
        self.out
            .write_all(r)
            .map_err(|e| RecordingError::new(&self.path, i, format!("cannot write: {e}")))?;
        self.frames += 1;
        Ok(())
    }

    /// Flushes and syncs the file; returns the number of frames written.
    ///
    /// # Errors
    /// The file cannot be flushed or synced.
    pub fn finish(self) -> Result<u64, RecordingError> {
        let io = |e: std::io::Error| {
            RecordingError::new(&self.path, None, format!("cannot flush or sync: {e}"))
        };
        let file = self.out.into_inner().map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        Ok(self.frames)
    }
}

/// How much [`record`] records.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RecordLimit {
    /// This many frames.
    Frames(u64),
    /// Frames until this much time has passed since the first one arrived.
    Duration(Duration),
}

/// What [`record`] wrote.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordSummary {
    /// Frames in the file.
    pub frames: u64,
    /// Whether the source ended ([`SourceError::Ended`]) before the limit.
    pub source_ended: bool,
    /// Size of the file, bytes.
    pub bytes: u64,
}

/// Records frames from `source` to `path` (the unit's own disk) until `limit`, or the end of a
/// finite source. The header takes the first frame's size and intrinsics. Timeouts are
/// waited out; any other source error stops the recording and is returned after the frames
/// so far are flushed (they stay readable).
///
/// # Errors
/// The source failed, or the file cannot be written; also when the source ended before
/// giving any frame (an empty recording would have no header to write).
pub fn record(
    source: &mut dyn DepthSource,
    path: &Path,
    limit: RecordLimit,
) -> Result<RecordSummary, Box<dyn std::error::Error + Send + Sync>> {
    let mut writer: Option<RecordingWriter> = None;
    let mut started: Option<Instant> = None;
    let mut source_ended = false;
    let mut failure: Option<SourceError> = None;
    loop {
        let done = match (limit, &writer, started) {
            (RecordLimit::Frames(n), Some(w), _) => w.frames() >= n,
            (RecordLimit::Frames(n), None, _) => n == 0,
            (RecordLimit::Duration(d), _, Some(t)) => t.elapsed() >= d,
            (RecordLimit::Duration(_), _, None) => false,
        };
        if done {
            break;
        }
        let f = match source.next_frame() {
            Ok(f) => f,
            Err(SourceError::Timeout { .. }) => continue,
            Err(SourceError::Ended) => {
                source_ended = true;
                break;
            }
            Err(e) => {
                failure = Some(e);
                break;
            }
        };
        started.get_or_insert_with(Instant::now);
        let w = match &mut writer {
            Some(w) => w,
            None => writer.insert(RecordingWriter::create(
                path,
                RecordingHeader {
                    width: f.width,
                    height: f.height,
                    camera: f.camera,
                },
            )?),
        };
        w.write_frame(&f)?;
    }
    let Some(w) = writer else {
        return Err(match failure {
            Some(e) => e.into(),
            None => format!("{}: the source gave no frame to record", path.display()).into(),
        });
    };
    let frames = w.finish()?;
    if let Some(e) = failure {
        return Err(format!(
            "{}: recording stopped after {frames} frames: {e}",
            path.display()
        )
        .into());
    }
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(RecordSummary {
        frames,
        source_ended,
        bytes,
    })
}

/// One frame as stored (without the arrival time, which belongs to the replay).
#[derive(Debug, Clone, PartialEq)]
pub struct StoredFrame {
    /// Device time, µs.
    pub device_time_us: u64,
    /// Frame number.
    pub frame_number: u64,
    /// Depth, mm, row-major.
    pub depth_mm: Vec<u16>,
}

/// Reads a recording frame by frame.
#[derive(Debug)]
pub struct RecordingReader {
    path: PathBuf,
    input: BufReader<File>,
    header: RecordingHeader,
    header_len: u64,
    next_index: u64,
    record: Vec<u8>,
}

impl RecordingReader {
    /// Opens `path` and checks its header.
    ///
    /// # Errors
    /// The file is missing or unreadable, or its header is not a version-1 recording header.
    pub fn open(path: &Path) -> Result<Self, RecordingError> {
        let err = |p: String| RecordingError::new(path, None, p);
        let file = File::open(path).map_err(|e| err(format!("cannot open: {e}")))?;
        let mut input = BufReader::with_capacity(1 << 20, file);
        let mut b = [0u8; HEADER_LEN as usize];
        let got = read_full(&mut input, &mut b).map_err(|e| err(format!("cannot read: {e}")))?;
        if got < 8 || b[..8] != MAGIC {
            return Err(err(format!(
                "not a ceiling-pose depth recording: expected the magic {:?} at byte 0",
                String::from_utf8_lossy(&MAGIC[..7])
            )));
        }
        if got < b.len() {
            return Err(err(format!(
                "truncated header: {got} bytes; expected {HEADER_LEN}"
            )));
        }
        let version = u16_at(&b, 8);
        if version != VERSION {
            return Err(err(format!(
                "format version {version}; this build reads version {VERSION}"
            )));
        }
        let header_len = u16_at(&b, 10);
        if header_len < HEADER_LEN {
            return Err(err(format!(
                "header length {header_len}; expected at least {HEADER_LEN}"
            )));
        }
        let (want, have) = (crc32fast::hash(&b[..36]), u32_at(&b, 36));
        if want != have {
            return Err(err(format!(
                "header CRC {have:08x}; expected {want:08x} (corrupt header)"
            )));
        }
        let (width, height) = (usize::from(u16_at(&b, 12)), usize::from(u16_at(&b, 14)));
        check_size(path, width, height)?;
        let camera = Camera {
            fx: f32_at(&b, 16),
            fy: f32_at(&b, 20),
            cx: f32_at(&b, 24),
            cy: f32_at(&b, 28),
        };
        if [camera.fx, camera.fy, camera.cx, camera.cy]
            .iter()
            .any(|v| !v.is_finite())
            || camera.fx <= 0.0
            || camera.fy <= 0.0
        {
            return Err(err(format!(
                "camera {camera:?}; expected finite values and positive focal lengths"
            )));
        }
        let mut r = Self {
            path: path.to_path_buf(),
            input,
            header: RecordingHeader {
                width,
                height,
                camera,
            },
            header_len: u64::from(header_len),
            next_index: 0,
            record: vec![0; record_len(width, height)],
        };
        r.rewind()?;
        Ok(r)
    }

    /// The header.
    pub fn header(&self) -> RecordingHeader {
        self.header
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Index of the frame the next [`read_frame`](Self::read_frame) reads.
    pub fn next_index(&self) -> u64 {
        self.next_index
    }

    /// Goes back to the first frame.
    ///
    /// # Errors
    /// The file cannot be seeked.
    pub fn rewind(&mut self) -> Result<(), RecordingError> {
        self.input
            .seek(SeekFrom::Start(self.header_len))
            .map_err(|e| RecordingError::new(&self.path, None, format!("cannot seek: {e}")))?;
        self.next_index = 0;
        Ok(())
    }

    /// The next frame; `Ok(None)` at the end of the file (after the last whole record).
    ///
    /// # Errors
    /// A truncated record, a wrong record magic, a CRC mismatch or a read error, naming the
    /// frame.
    pub fn read_frame(&mut self) -> Result<Option<StoredFrame>, RecordingError> {
        let i = self.next_index;
        let len = self.record.len();
        let err = |p: String| RecordingError::new(&self.path, Some(i), p);
        let got = read_full(&mut self.input, &mut self.record)
            .map_err(|e| err(format!("cannot read: {e}")))?;
        if got == 0 {
            return Ok(None);
        }
        let offset = self.header_len + i * len as u64;
        if got < len {
            return Err(err(format!(
                "truncated: {got} bytes at byte {offset}; expected a {len}-byte record \
                 ({}x{} pixels); the frames before it are whole",
                self.header.width, self.header.height
            )));
        }
        let b = &self.record;
        if b[..4] != FRAME_MAGIC {
            return Err(err(format!(
                "record magic {:02x?} at byte {offset}; expected {:?} (corrupt or not a record boundary)",
                &b[..4],
                String::from_utf8_lossy(&FRAME_MAGIC)
            )));
        }
        let (want, have) = (crc32fast::hash(&b[..len - 4]), u32_at(b, len - 4));
        if want != have {
            return Err(err(format!(
                "CRC {have:08x}; expected {want:08x} (corrupt record at byte {offset})"
            )));
        }
        let depth_mm = b[20..len - 4]
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        self.next_index += 1;
        Ok(Some(StoredFrame {
            device_time_us: u64_at(b, 4),
            frame_number: u64_at(b, 12),
            depth_mm,
        }))
    }
}

/// Reads until `buf` is full or the end of the input; returns the bytes read.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> RecordingHeader {
        RecordingHeader {
            width: 4,
            height: 3,
            camera: Camera {
                fx: 285.5,
                fy: 285.25,
                cx: 2.0,
                cy: 1.5,
            },
        }
    }

    #[test]
    fn the_header_is_laid_out_as_documented() {
        let b = header().encode();
        assert_eq!(&b[..8], b"CPDEPTH\0");
        assert_eq!(b[8..12], [1, 0, 40, 0]);
        assert_eq!(b[12..16], [4, 0, 3, 0]);
        assert_eq!(b[16..20], 285.5f32.to_le_bytes());
        assert_eq!(b[28..32], 1.5f32.to_le_bytes());
        assert_eq!(b[32..36], [0; 4]);
        assert_eq!(u32_at(&b, 36), crc32fast::hash(&b[..36]));
        assert_eq!(record_len(4, 3), 48);
    }

    #[test]
    fn a_frame_round_trips_byte_for_byte() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.cpdepth");
        let mut w = RecordingWriter::create(&p, header()).unwrap();
        let f = DepthFrame {
            width: 4,
            height: 3,
            depth_mm: (0..12).map(|i| i * 1000 + 7).collect(),
            camera: header().camera,
            device_time_us: 0x0102_0304_0506_0708,
            received: Instant::now(),
            frame_number: 42,
        };
        w.write_frame(&f).unwrap();
        assert_eq!(w.finish().unwrap(), 1);
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(bytes.len(), 40 + 48);
        let rec = &bytes[40..];
        assert_eq!(&rec[..4], b"CPFR");
        assert_eq!(rec[4..12], 0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(rec[12..20], 42u64.to_le_bytes());
        assert_eq!(rec[20..22], 7u16.to_le_bytes());
        assert_eq!(u32_at(rec, 44), crc32fast::hash(&rec[..44]));
        let mut r = RecordingReader::open(&p).unwrap();
        assert_eq!(r.header(), header());
        let s = r.read_frame().unwrap().unwrap();
        assert_eq!(
            (s.device_time_us, s.frame_number, s.depth_mm),
            (f.device_time_us, 42, f.depth_mm.clone())
        );
        assert!(r.read_frame().unwrap().is_none());
    }

    #[test]
    fn bad_headers_say_what_was_expected() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.cpdepth");
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"hello world, not a recording at all".to_vec(), "magic"),
            (header().encode()[..20].to_vec(), "truncated header"),
            (
                {
                    let mut b = header().encode().to_vec();
                    b[8] = 2;
                    b
                },
                "version 2",
            ),
            (
                {
                    let mut b = header().encode().to_vec();
                    b[20] ^= 1;
                    b
                },
                "header CRC",
            ),
        ];
        for (bytes, want) in cases {
            std::fs::write(&p, bytes).unwrap();
            let e = RecordingReader::open(&p).unwrap_err().to_string();
            assert!(e.contains("bad.cpdepth") && e.contains(want), "{e}");
        }
        let e = RecordingReader::open(&dir.path().join("missing"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing") && e.contains("cannot open"), "{e}");
    }
}
