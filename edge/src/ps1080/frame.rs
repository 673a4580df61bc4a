//! Depth frame assembly from PS1080 packets: start / middle / end-of-frame handling, packet-id
//! gap detection, start and end padding, and unpacking into shift-code frames. Pure: bytes in,
//! frames and counters out.
//!
//! Rules, as the firmware's own host applies them:
//! - The packet id of the depth stream must advance by one per packet (wrapping); id 0 is
//!   always accepted, so a counter that restarts is not a gap. A gap marks the frame in progress
//!   corrupt and it is dropped at its end. The check runs before a start-of-frame packet is
//!   handled, and the start clears the mark, so a gap just before a start costs only the frame
//!   before it.
//! - On firmware 5.1 and later a non-zero timestamp field of the start-of-frame packet is the
//!   padding, `start << 16 | end`: that many no-reading pixels precede and follow the packed
//!   pixels.
//! - The frame's device time is the end-of-frame packet's timestamp; the frame ends once that
//!   packet's whole payload has arrived, and is delivered only if it holds exactly
//!   width x height pixels.

use super::packet::{PacketHeader, PacketSink, PacketSplitter, PacketType, SplitterStats};
use super::params::DepthFormat;
use super::unpack::{Unpacker, NO_SHIFT};

/// What the depth stream is configured to carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Pixel encoding.
    pub format: DepthFormat,
    /// Whether a start-of-frame timestamp is padding (firmware 5.1 and later).
    pub sof_padding: bool,
}

impl FrameLayout {
    /// Pixels per frame.
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }
}

/// One assembled frame of shift codes ([`NO_SHIFT`] = no reading).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShiftFrame {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major shift codes.
    pub shifts: Vec<u16>,
    /// Device ticks of the end-of-frame packet (32 bits, wrapping).
    pub timestamp: u32,
    /// Number of this frame among all frames whose start was seen, from 0; a jump means frames
    /// were dropped.
    pub index: u64,
}

/// Counters of the depth stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Packet-layer counters.
    pub splitter: SplitterStats,
    /// Depth packets seen.
    pub depth_packets: u64,
    /// Packets of other streams (image, audio, debug, events), skipped.
    pub other_packets: u64,
    /// Depth packets missing according to the packet ids.
    pub lost_packets: u64,
    /// Middle or end packets outside a frame (its start was lost or corrupted).
    pub orphan_packets: u64,
    /// Frames delivered.
    pub frames: u64,
    /// Frames dropped because packets were lost.
    pub dropped_gap: u64,
    /// Frames dropped because their pixel count was wrong.
    pub dropped_size: u64,
    /// Frames abandoned because the next start came before their end.
    pub dropped_unterminated: u64,
}

impl StreamStats {
    /// All dropped frames.
    pub fn dropped(&self) -> u64 {
        self.dropped_gap + self.dropped_size + self.dropped_unterminated
    }
}

/// Turns depth packets into [`ShiftFrame`]s (the [`PacketSink`] half of [`DepthStreamParser`]).
#[derive(Debug, Clone)]
pub struct FrameAssembler {
    layout: FrameLayout,
    unpacker: Unpacker,
    last_id: Option<u16>,
    in_frame: bool,
    corrupt: bool,
    pad_start: usize,
    pad_end: usize,
    /// Packed pixel bytes received for the frame.
    payload_bytes: usize,
    /// The start packet announced more padding than the frame has pixels.
    bad_padding: bool,
    shifts: Vec<u16>,
    index: u64,
    started: u64,
    stats: StreamStats,
    ready: Vec<ShiftFrame>,
}

impl FrameAssembler {
    /// An assembler for `layout`.
    pub fn new(layout: FrameLayout) -> Self {
        Self {
            layout,
            unpacker: Unpacker::new(layout.format),
            last_id: None,
            in_frame: false,
            corrupt: false,
            pad_start: 0,
            pad_end: 0,
            payload_bytes: 0,
            bad_padding: false,
            shifts: Vec::with_capacity(layout.pixels()),
            index: 0,
            started: 0,
            stats: StreamStats::default(),
            ready: Vec::new(),
        }
    }

    /// The layout.
    pub fn layout(&self) -> FrameLayout {
        self.layout
    }

    /// The counters so far (the splitter's are filled in by [`DepthStreamParser`]).
    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    /// Moves the finished frames into `out`.
    pub fn drain_into(&mut self, out: &mut Vec<ShiftFrame>) {
        out.append(&mut self.ready);
    }

    fn start_frame(&mut self, h: &PacketHeader) {
        if self.in_frame {
            self.stats.dropped_unterminated += 1;
        }
        self.in_frame = true;
        self.corrupt = false;
        self.payload_bytes = 0;
        self.bad_padding = false;
        self.index = self.started;
        self.started += 1;
        self.unpacker.reset();
        self.shifts.clear();
        let n = self.layout.pixels();
        let (pad_start, pad_end) = if self.layout.sof_padding && h.timestamp != 0 {
            (
                (h.timestamp >> 16) as usize,
                (h.timestamp & 0xffff) as usize,
            )
        } else {
            (0, 0)
        };
        if pad_start + pad_end > n {
            // Padding larger than the frame: the header is damaged.
            self.bad_padding = true;
            self.pad_start = 0;
            self.pad_end = 0;
            return;
        }
        self.pad_start = pad_start;
        self.pad_end = pad_end;
        self.shifts.resize(pad_start, NO_SHIFT);
    }

    fn end_frame(&mut self, h: &PacketHeader) {
        self.in_frame = false;
        let n = self.layout.pixels();
        let limit = n - self.pad_end.min(n);
        let missing = limit.saturating_sub(self.shifts.len());
        self.unpacker.finish(missing, &mut self.shifts, limit);
        self.shifts
            .resize(self.shifts.len() + self.pad_end, NO_SHIFT);
        if self.corrupt {
            self.stats.dropped_gap += 1;
            return;
        }
        // The packed bit stream ends on a byte boundary; a sender that fills the last group
        // (8 pixels of 11 bits, 2 of 12) sends a few bytes more. Anything else is a bad frame.
        let packed_px = n.saturating_sub(self.pad_start + self.pad_end);
        let (group_bytes, group_px) = match self.layout.format {
            DepthFormat::Packed11 => (11, 8),
            DepthFormat::Packed12 => (3, 2),
            DepthFormat::Uncompressed16 => (2, 1),
        };
        let min_bytes = self.layout.format.packed_len(packed_px);
        let max_bytes = packed_px.div_ceil(group_px) * group_bytes;
        let bytes_ok = (min_bytes..=max_bytes).contains(&self.payload_bytes);
        if self.shifts.len() != n || !bytes_ok || self.bad_padding {
            self.stats.dropped_size += 1;
            return;
        }
        let mut shifts = Vec::with_capacity(n);
        std::mem::swap(&mut shifts, &mut self.shifts);
        self.stats.frames += 1;
        self.ready.push(ShiftFrame {
            width: self.layout.width,
            height: self.layout.height,
            shifts,
            timestamp: h.timestamp,
            index: self.index,
        });
    }
}

impl PacketSink for FrameAssembler {
    fn start(&mut self, h: &PacketHeader) {
        if !h.kind.is_depth() {
            self.stats.other_packets += 1;
            return;
        }
        self.stats.depth_packets += 1;
        if let Some(last) = self.last_id {
            let next = last.wrapping_add(1);
            if h.packet_id != next && h.packet_id != 0 {
                self.stats.lost_packets += u64::from(h.packet_id.wrapping_sub(next));
                self.corrupt = true;
            }
        }
        self.last_id = Some(h.packet_id);
        if h.kind == PacketType::DEPTH_START {
            self.start_frame(h);
        } else if !self.in_frame {
            self.stats.orphan_packets += 1;
        }
    }

    fn data(&mut self, h: &PacketHeader, bytes: &[u8]) {
        if !h.kind.is_depth() || !self.in_frame || self.corrupt {
            return;
        }
        // Past the limit the pixels are not kept; the byte count below judges the frame.
        let limit = self.layout.pixels() - self.pad_end;
        self.payload_bytes = self.payload_bytes.saturating_add(bytes.len());
        self.unpacker.push(bytes, &mut self.shifts, limit);
    }

    fn end(&mut self, h: &PacketHeader) {
        if h.kind == PacketType::DEPTH_END && self.in_frame {
            self.end_frame(h);
        }
    }
}

/// The whole pure depth-stream parser: bulk bytes in, [`ShiftFrame`]s out.
#[derive(Debug, Clone)]
pub struct DepthStreamParser {
    splitter: PacketSplitter,
    frames: FrameAssembler,
}

impl DepthStreamParser {
    /// A parser for `layout`.
    pub fn new(layout: FrameLayout) -> Self {
        Self {
            splitter: PacketSplitter::new(),
            frames: FrameAssembler::new(layout),
        }
    }

    /// Feeds bulk bytes and appends the frames they complete to `out`.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<ShiftFrame>) {
        self.splitter.feed(bytes, &mut self.frames);
        self.frames.drain_into(out);
    }

    /// The counters so far.
    pub fn stats(&self) -> StreamStats {
        StreamStats {
            splitter: self.splitter.stats(),
            ..self.frames.stats()
        }
    }

    /// The layout.
    pub fn layout(&self) -> FrameLayout {
        self.frames.layout()
    }
}
