//! The PS1080 streaming packet layer: the 12-byte packet header, packet types, the encoder the
//! simulator uses, and [`PacketSplitter`], a pure state machine that cuts a bulk byte stream
//! into packets.
//!
//! The bulk endpoint carries a byte stream of packets; headers and payloads straddle USB
//! transfers freely. A packet is
//!
//! | off | size | field | encoding |
//! |---|---|---|---|
//! | 0 | 2 | magic | bytes `52 42` ("RB") |
//! | 2 | 2 | type | LE u16: depth `0x7100` start, `0x7200` middle, `0x7500` end of frame |
//! | 4 | 2 | packet id | LE u16, +1 per packet of a stream, wrapping |
//! | 6 | 2 | size | **big-endian** u16, header included |
//! | 8 | 4 | timestamp | LE u32 device ticks (padding on a start-of-frame packet) |
//!
//! The splitter scans for the magic, checks the header (known type, size at least a header) and
//! hands the payload to a [`PacketSink`] in as many pieces as the transfers cut it into. A header
//! that fails the check is taken for garbage: scanning restarts one byte after its magic, so a
//! stray `52 42` in garbage costs nothing but the bytes it covers.

/// The packet magic, bytes `52 42`.
pub const PACKET_MAGIC: [u8; 2] = [0x52, 0x42];
/// Bytes in a packet header.
pub const PACKET_HEADER_LEN: usize = 12;
/// Largest payload a packet can announce (the size field is a u16 including the header).
pub const MAX_PAYLOAD_LEN: usize = u16::MAX as usize - PACKET_HEADER_LEN;

/// A packet type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PacketType(pub u16);

impl PacketType {
    /// Depth: start of frame.
    pub const DEPTH_START: Self = Self(0x7100);
    /// Depth: middle of frame.
    pub const DEPTH_MIDDLE: Self = Self(0x7200);
    /// Depth: end of frame.
    pub const DEPTH_END: Self = Self(0x7500);
    /// Image: start of frame.
    pub const IMAGE_START: Self = Self(0x8100);
    /// Image: middle of frame.
    pub const IMAGE_MIDDLE: Self = Self(0x8200);
    /// Image: end of frame.
    pub const IMAGE_END: Self = Self(0x8500);
    /// Audio.
    pub const AUDIO: Self = Self(0x9200);
    /// GMC data.
    pub const GMC: Self = Self(0xa200);
    /// Projector-fault event.
    pub const PROJECTOR_FAULT: Self = Self(0xdead);
    /// Overheat event.
    pub const OVERHEAT: Self = Self(0xf31f);

    const KNOWN: [u16; 17] = [
        0x7100, 0x7200, 0x7500, 0x8100, 0x8200, 0x8500, 0x9200, 0xa200, 0xb200, 0xb500, 0xc200,
        0xd200, 0xd201, 0xdb01, 0xdb02, 0xdead, 0xf31f,
    ];

    /// Whether the firmware sends this type; anything else is garbage that happened to follow
    /// a magic.
    pub fn is_known(self) -> bool {
        Self::KNOWN.contains(&self.0)
    }

    /// Whether this is a depth packet.
    pub fn is_depth(self) -> bool {
        matches!(
            self,
            Self::DEPTH_START | Self::DEPTH_MIDDLE | Self::DEPTH_END
        )
    }
}

/// A decoded packet header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacketHeader {
    /// The type.
    pub kind: PacketType,
    /// Per-stream packet counter.
    pub packet_id: u16,
    /// Packet size, header included.
    pub size: u16,
    /// Device ticks; on a depth start-of-frame packet the padding (`start << 16 | end`).
    pub timestamp: u32,
}

impl PacketHeader {
    /// Decodes a header; `None` without the magic.
    pub fn decode(b: &[u8; PACKET_HEADER_LEN]) -> Option<Self> {
        (b[..2] == PACKET_MAGIC).then(|| Self {
            kind: PacketType(u16::from_le_bytes([b[2], b[3]])),
            packet_id: u16::from_le_bytes([b[4], b[5]]),
            size: u16::from_be_bytes([b[6], b[7]]),
            timestamp: u32::from_le_bytes([b[8], b[9], b[10], b[11]]),
        })
    }

    /// Encodes the header.
    pub fn encode(&self) -> [u8; PACKET_HEADER_LEN] {
        let mut b = [0u8; PACKET_HEADER_LEN];
        b[..2].copy_from_slice(&PACKET_MAGIC);
        b[2..4].copy_from_slice(&self.kind.0.to_le_bytes());
        b[4..6].copy_from_slice(&self.packet_id.to_le_bytes());
        b[6..8].copy_from_slice(&self.size.to_be_bytes());
        b[8..].copy_from_slice(&self.timestamp.to_le_bytes());
        b
    }

    /// Payload bytes after the header.
    pub fn payload_len(&self) -> usize {
        usize::from(self.size).saturating_sub(PACKET_HEADER_LEN)
    }
}

/// Appends one packet to `out`. Returns `false` (and appends nothing) if the payload is longer
/// than [`MAX_PAYLOAD_LEN`].
pub fn encode_packet(
    kind: PacketType,
    packet_id: u16,
    timestamp: u32,
    payload: &[u8],
    out: &mut Vec<u8>,
) -> bool {
    if payload.len() > MAX_PAYLOAD_LEN {
        return false;
    }
    let h = PacketHeader {
        kind,
        packet_id,
        size: (payload.len() + PACKET_HEADER_LEN) as u16,
        timestamp,
    };
    out.extend_from_slice(&h.encode());
    out.extend_from_slice(payload);
    true
}

/// Receives the packets a [`PacketSplitter`] finds.
pub trait PacketSink {
    /// A packet header arrived.
    fn start(&mut self, header: &PacketHeader);
    /// The next piece of the current packet's payload.
    fn data(&mut self, header: &PacketHeader, bytes: &[u8]);
    /// The current packet's payload is complete.
    fn end(&mut self, header: &PacketHeader);
}

/// Counters of the packet layer.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SplitterStats {
    /// Bytes received.
    pub bytes: u64,
    /// Packets with a valid header.
    pub packets: u64,
    /// Bytes outside any packet (garbage, the rest of a broken packet).
    pub skipped_bytes: u64,
    /// Magics followed by an impossible header (unknown type or a size below the header's).
    pub bad_headers: u64,
}

#[derive(Debug, Clone, Copy)]
enum State {
    /// Looking for the magic; `true` if the last byte seen was its first byte.
    Seek(bool),
    /// Collecting a header; this many bytes of it are in `header_buf`.
    Header(usize),
    /// Inside a payload; this many bytes are left.
    Payload(PacketHeader, usize),
}

/// Cuts a byte stream into packets. Pure: it never reads a device, so the same code runs on
/// the unit, in the simulator's tests and on recorded streams.
#[derive(Debug, Clone)]
pub struct PacketSplitter {
    state: State,
    header_buf: [u8; PACKET_HEADER_LEN],
    stats: SplitterStats,
}

impl Default for PacketSplitter {
    fn default() -> Self {
        Self::new()
    }
}

impl PacketSplitter {
    /// A splitter waiting for the first magic.
    pub fn new() -> Self {
        Self {
            state: State::Seek(false),
            header_buf: [0; PACKET_HEADER_LEN],
            stats: SplitterStats::default(),
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> SplitterStats {
        self.stats
    }

    /// Feeds the next bytes of the stream.
    pub fn feed(&mut self, data: &[u8], sink: &mut impl PacketSink) {
        self.stats.bytes += data.len() as u64;
        self.step(data, sink);
    }

    fn step(&mut self, mut data: &[u8], sink: &mut impl PacketSink) {
        while !data.is_empty() {
            match self.state {
                State::Seek(half) => {
                    if half && data[0] == PACKET_MAGIC[1] {
                        self.header_buf[..2].copy_from_slice(&PACKET_MAGIC);
                        self.state = State::Header(2);
                        data = &data[1..];
                        continue;
                    }
                    if half {
                        // The lone 0x52 of the previous chunk was garbage.
                        self.stats.skipped_bytes += 1;
                    }
                    match data.windows(2).position(|w| w == PACKET_MAGIC) {
                        Some(k) => {
                            self.stats.skipped_bytes += k as u64;
                            self.header_buf[..2].copy_from_slice(&PACKET_MAGIC);
                            self.state = State::Header(2);
                            data = &data[k + 2..];
                        }
                        None => {
                            let last_half = data[data.len() - 1] == PACKET_MAGIC[0];
                            self.stats.skipped_bytes +=
                                (data.len() - usize::from(last_half)) as u64;
                            self.state = State::Seek(last_half);
                            data = &[];
                        }
                    }
                }
                State::Header(have) => {
                    let take = (PACKET_HEADER_LEN - have).min(data.len());
                    self.header_buf[have..have + take].copy_from_slice(&data[..take]);
                    data = &data[take..];
                    let have = have + take;
                    if have < PACKET_HEADER_LEN {
                        self.state = State::Header(have);
                        continue;
                    }
                    let buf = self.header_buf;
                    let header = PacketHeader::decode(&buf)
                        .filter(|h| h.kind.is_known() && usize::from(h.size) >= PACKET_HEADER_LEN);
                    match header {
                        Some(h) => {
                            self.stats.packets += 1;
                            sink.start(&h);
                            if h.payload_len() == 0 {
                                sink.end(&h);
                                self.state = State::Seek(false);
                            } else {
                                self.state = State::Payload(h, h.payload_len());
                            }
                        }
                        None => {
                            // Not a packet: its first byte is garbage, the rest is scanned
                            // again (it may hold the real magic).
                            self.stats.bad_headers += 1;
                            self.stats.skipped_bytes += 1;
                            self.state = State::Seek(false);
                            self.step(&buf[1..], sink);
                        }
                    }
                }
                State::Payload(h, left) => {
                    let take = left.min(data.len());
                    sink.data(&h, &data[..take]);
                    data = &data[take..];
                    if take == left {
                        sink.end(&h);
                        self.state = State::Seek(false);
                    } else {
                        self.state = State::Payload(h, left - take);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Log(Vec<(PacketHeader, Vec<u8>)>, usize);

    impl PacketSink for Log {
        fn start(&mut self, h: &PacketHeader) {
            self.0.push((*h, Vec::new()));
        }
        fn data(&mut self, _: &PacketHeader, bytes: &[u8]) {
            if let Some(p) = self.0.last_mut() {
                p.1.extend_from_slice(bytes);
            }
        }
        fn end(&mut self, _: &PacketHeader) {
            self.1 += 1;
        }
    }

    #[test]
    fn header_bytes() {
        let h = PacketHeader {
            kind: PacketType::DEPTH_START,
            packet_id: 0x0102,
            size: 0x0310,
            timestamp: 0x0a0b_0c0d,
        };
        let b = h.encode();
        assert_eq!(
            b,
            [0x52, 0x42, 0x00, 0x71, 0x02, 0x01, 0x03, 0x10, 0x0d, 0x0c, 0x0b, 0x0a]
        );
        assert_eq!(PacketHeader::decode(&b), Some(h));
        assert_eq!(h.payload_len(), 0x310 - 12);
    }

    #[test]
    fn garbage_with_fake_magics_is_skipped() {
        let mut s = Vec::new();
        // A fake magic followed by an unknown type, a magic with a size below 12, a lone 0x52.
        s.extend_from_slice(&[1, 2, 0x52, 0x42, 0x34, 0x12, 0, 0, 0, 0x20, 0, 0, 0, 0]);
        s.extend_from_slice(&[0x52, 0x42, 0x00, 0x72, 0, 0, 0, 5, 0, 0, 0, 0, 0x52]);
        encode_packet(PacketType::DEPTH_MIDDLE, 9, 77, &[1, 2, 3], &mut s);
        s.push(0x52);
        for cut in 0..=s.len() {
            let mut sp = PacketSplitter::new();
            let mut log = Log::default();
            sp.feed(&s[..cut], &mut log);
            sp.feed(&s[cut..], &mut log);
            assert_eq!(log.0.len(), 1, "cut {cut}");
            assert_eq!(log.1, 1);
            assert_eq!(log.0[0].0.packet_id, 9);
            assert_eq!(log.0[0].1, [1, 2, 3]);
            assert_eq!(sp.stats().bad_headers, 2);
            assert_eq!(sp.stats().packets, 1);
        }
    }
}
