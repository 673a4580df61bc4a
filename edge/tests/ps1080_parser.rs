//! The PS1080 depth-stream parser against hand-built byte streams: every cut, lost packets,
//! garbage, wrong sizes, padding, packet-id wrap and the three pixel encodings.

use edge::ps1080::frame::{DepthStreamParser, FrameLayout, ShiftFrame};
use edge::ps1080::packet::{encode_packet, PacketType};
use edge::ps1080::unpack::{pack, NO_SHIFT};
use edge::ps1080::DepthFormat;

const W: usize = 16;
const H: usize = 6;

fn layout(format: DepthFormat) -> FrameLayout {
    FrameLayout {
        width: W,
        height: H,
        format,
        sof_padding: true,
    }
}

/// Shift codes of test frame `k`: every pixel distinct, all below 2047.
fn pixels(k: u16) -> Vec<u16> {
    (0..(W * H) as u16)
        .map(|i| (k * 97 + i * 13) % 2047)
        .collect()
}

/// Packets of one frame: `px` minus the padding, packed and cut into `payload`-byte packets.
struct FrameSpec<'a> {
    px: &'a [u16],
    format: DepthFormat,
    pad: (usize, usize),
    payload: usize,
    ticks: u32,
}

fn packets(f: &FrameSpec<'_>, first_id: u16) -> Vec<Vec<u8>> {
    let n = f.px.len();
    let bytes = pack(f.format, &f.px[f.pad.0..n - f.pad.1]);
    let mut chunks: Vec<&[u8]> = bytes.chunks(f.payload).collect();
    if chunks.len() < 2 {
        chunks.resize(2, &[]);
    }
    let last = chunks.len() - 1;
    chunks
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let (kind, ts) = match i {
                0 => (
                    PacketType::DEPTH_START,
                    ((f.pad.0 as u32) << 16) | f.pad.1 as u32,
                ),
                i if i == last => (PacketType::DEPTH_END, f.ticks),
                _ => (PacketType::DEPTH_MIDDLE, f.ticks),
            };
            let mut out = Vec::new();
            assert!(encode_packet(
                kind,
                first_id.wrapping_add(i as u16),
                ts,
                c,
                &mut out
            ));
            out
        })
        .collect()
}

fn spec(px: &[u16], format: DepthFormat, ticks: u32) -> FrameSpec<'_> {
    FrameSpec {
        px,
        format,
        pad: (0, 0),
        payload: 40,
        ticks,
    }
}

fn run(parser: &mut DepthStreamParser, chunks: &[&[u8]]) -> Vec<ShiftFrame> {
    let mut out = Vec::new();
    for c in chunks {
        parser.push(c, &mut out);
    }
    out
}

#[test]
fn every_cut_of_a_two_frame_stream_gives_both_frames() {
    for format in [
        DepthFormat::Packed11,
        DepthFormat::Packed12,
        DepthFormat::Uncompressed16,
    ] {
        let (a, b) = (pixels(1), pixels(2));
        let mut stream = packets(&spec(&a, format, 1000), 7).concat();
        let n1 = packets(&spec(&a, format, 1000), 7).len() as u16;
        stream.extend(packets(&spec(&b, format, 3000), 7 + n1).concat());
        for cut in 0..=stream.len() {
            for cut2 in [cut, (cut + 5).min(stream.len()), stream.len()] {
                let mut p = DepthStreamParser::new(layout(format));
                let frames = run(
                    &mut p,
                    &[&stream[..cut], &stream[cut..cut2], &stream[cut2..]],
                );
                assert_eq!(frames.len(), 2, "{format:?} cut {cut}/{cut2}");
                assert_eq!(frames[0].shifts, a);
                assert_eq!(frames[1].shifts, b);
                assert_eq!((frames[0].timestamp, frames[1].timestamp), (1000, 3000));
                assert_eq!((frames[0].index, frames[1].index), (0, 1));
                let s = p.stats();
                assert_eq!((s.frames, s.dropped(), s.lost_packets), (2, 0, 0));
                assert_eq!(s.splitter.skipped_bytes, 0);
            }
        }
        // Byte by byte.
        let mut p = DepthStreamParser::new(layout(format));
        let one: Vec<&[u8]> = stream.chunks(1).collect();
        assert_eq!(run(&mut p, &one).len(), 2);
    }
}

#[test]
fn a_lost_packet_drops_its_frame_only() {
    let (a, b, c) = (pixels(1), pixels(2), pixels(3));
    let f = DepthFormat::Packed11;
    let pa = packets(&spec(&a, f, 10), 100);
    let pb = packets(&spec(&b, f, 20), 100 + pa.len() as u16);
    let pc = packets(&spec(&c, f, 30), 100 + (pa.len() + pb.len()) as u16);
    assert!(pb.len() >= 4, "need a middle packet to lose");
    // Lose the second packet of frame b (a middle packet).
    let mut stream = pa.concat();
    for (i, p) in pb.iter().enumerate() {
        if i != 1 {
            stream.extend_from_slice(p);
        }
    }
    stream.extend(pc.concat());
    for cut in (0..stream.len()).step_by(7) {
        let mut p = DepthStreamParser::new(layout(f));
        let frames = run(&mut p, &[&stream[..cut], &stream[cut..]]);
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0].shifts, a);
        assert_eq!(frames[1].shifts, c);
        // The frame numbers show the gap.
        assert_eq!((frames[0].index, frames[1].index), (0, 2));
        let s = p.stats();
        assert_eq!((s.dropped_gap, s.lost_packets, s.frames), (1, 1, 2));
    }
    // Losing a start packet: the rest of that frame is orphaned, and the gap is counted.
    let mut stream = pa.concat();
    stream.extend(pb[1..].concat());
    stream.extend(pc.concat());
    let mut p = DepthStreamParser::new(layout(f));
    let frames = run(&mut p, &[&stream]);
    assert_eq!(frames.len(), 2);
    let s = p.stats();
    assert_eq!(s.orphan_packets, pb.len() as u64 - 1);
    assert_eq!(s.lost_packets, 1);
    // Losing an end packet: the frame is abandoned when the next one starts.
    let mut stream = pa.concat();
    stream.extend(pb[..pb.len() - 1].concat());
    stream.extend(pc.concat());
    let mut p = DepthStreamParser::new(layout(f));
    let frames = run(&mut p, &[&stream]);
    assert_eq!(frames.iter().map(|f| f.index).collect::<Vec<_>>(), [0, 2]);
    assert_eq!(p.stats().dropped_unterminated, 1);
}

#[test]
fn garbage_between_packets_is_skipped() {
    let (a, b) = (pixels(4), pixels(5));
    let f = DepthFormat::Packed12;
    let pa = packets(&spec(&a, f, 1), 0);
    let pb = packets(&spec(&b, f, 2), pa.len() as u16);
    let junk: [&[u8]; 4] = [
        &[0x00, 0xff, 0x52],
        &[0x52, 0x42, 0x99, 0x99, 1, 2, 3],
        // A magic with a known type but a size below the header's.
        &[0x52, 0x42, 0x00, 0x72, 0, 0, 0, 3, 0, 0, 0, 0],
        &[0x42, 0x42, 0x52, 0x52],
    ];
    let mut stream = Vec::new();
    let mut junk_len = 0;
    for (i, p) in pa.iter().chain(pb.iter()).enumerate() {
        let j = junk[i % junk.len()];
        stream.extend_from_slice(j);
        junk_len += j.len();
        stream.extend_from_slice(p);
    }
    for cut in 0..stream.len() {
        let mut p = DepthStreamParser::new(layout(f));
        let frames = run(&mut p, &[&stream[..cut], &stream[cut..]]);
        assert_eq!(frames.len(), 2, "cut {cut}");
        assert_eq!((&frames[0].shifts, &frames[1].shifts), (&a, &b));
        let s = p.stats();
        assert_eq!(s.splitter.skipped_bytes, junk_len as u64, "cut {cut}");
        assert_eq!(s.dropped(), 0);
    }
}

#[test]
fn wrong_sizes_are_dropped_and_counted() {
    let a = pixels(6);
    let f = DepthFormat::Uncompressed16;
    // One pixel short.
    let short = packets(&spec(&a[..a.len() - 1], f, 5), 0);
    // One pixel too many.
    let mut long_px = a.clone();
    long_px.push(9);
    let long = packets(&spec(&long_px, f, 6), short.len() as u16);
    let good = packets(&spec(&a, f, 7), (short.len() + long.len()) as u16);
    let stream = [short.concat(), long.concat(), good.concat()].concat();
    let mut p = DepthStreamParser::new(layout(f));
    let frames = run(&mut p, &[&stream]);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].shifts, a);
    assert_eq!(frames[0].timestamp, 7);
    assert_eq!(p.stats().dropped_size, 2);
    // 11-bit: one pixel too many is caught by the byte count (97 pixels need 134 bytes, the
    // frame at most 132).
    let f11 = DepthFormat::Packed11;
    let long = packets(&spec(&long_px, f11, 8), 0);
    let mut p = DepthStreamParser::new(layout(f11));
    assert!(run(&mut p, &[&long.concat()]).is_empty());
    assert_eq!(p.stats().dropped_size, 1);
    // ... while a sender that fills the last 11-byte group is accepted: 91 packed pixels
    // (padding 3 + 2) need 126 bytes, a whole-group sender sends 132.
    let mut bytes = pack(f11, &a[3..a.len() - 2]);
    assert_eq!(bytes.len(), 126);
    bytes.resize(132, 0);
    let mut stream = Vec::new();
    encode_packet(
        PacketType::DEPTH_START,
        0,
        (3 << 16) | 2,
        &bytes[..50],
        &mut stream,
    );
    encode_packet(PacketType::DEPTH_END, 1, 9, &bytes[50..], &mut stream);
    let mut p = DepthStreamParser::new(layout(f11));
    let frames = run(&mut p, &[&stream]);
    assert_eq!(frames.len(), 1);
    assert_eq!(&frames[0].shifts[3..a.len() - 2], &a[3..a.len() - 2]);
    assert_eq!(frames[0].shifts[..3], [NO_SHIFT; 3]);
    // Padding bigger than the frame.
    let mut bad = Vec::new();
    encode_packet(PacketType::DEPTH_START, 0, 0xffff_ffff, &[1, 2], &mut bad);
    encode_packet(PacketType::DEPTH_END, 1, 9, &[], &mut bad);
    let mut p = DepthStreamParser::new(layout(f));
    assert!(run(&mut p, &[&bad]).is_empty());
    assert_eq!(p.stats().dropped_size, 1);
}

#[test]
fn padding_pixels_read_no_depth() {
    let a = pixels(7);
    for format in [
        DepthFormat::Packed11,
        DepthFormat::Packed12,
        DepthFormat::Uncompressed16,
    ] {
        // 5 pixels before, 3 after: 88 packed pixels, not a multiple of the 11-bit group... of
        // 8, but 5 + 3 = 8, so also try 3 + 2 (91 pixels).
        for pad in [(5usize, 3usize), (3, 2), (0, 17), (W * H, 0)] {
            let s = FrameSpec {
                pad,
                ..spec(&a, format, 44)
            };
            let stream = packets(&s, 0).concat();
            let mut want = a.clone();
            want[..pad.0].fill(NO_SHIFT);
            let n = want.len();
            want[n - pad.1..].fill(NO_SHIFT);
            for cut in 0..=stream.len() {
                let mut p = DepthStreamParser::new(layout(format));
                let frames = run(&mut p, &[&stream[..cut], &stream[cut..]]);
                assert_eq!(frames.len(), 1, "{format:?} {pad:?} cut {cut}");
                assert_eq!(frames[0].shifts, want);
            }
        }
    }
    // Before firmware 5.1 the start packet's timestamp is a time, not padding.
    let s = FrameSpec {
        pad: (0, 0),
        ..spec(&a, DepthFormat::Packed11, 44)
    };
    let mut pk = packets(&s, 0);
    pk[0][8..12].copy_from_slice(&0x0001_0002u32.to_le_bytes());
    let mut p = DepthStreamParser::new(FrameLayout {
        sof_padding: false,
        ..layout(DepthFormat::Packed11)
    });
    let frames = run(&mut p, &[&pk.concat()]);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].shifts, a);
}

#[test]
fn packet_ids_wrap_and_may_restart_at_zero() {
    let (a, b) = (pixels(8), pixels(9));
    let f = DepthFormat::Packed11;
    let n = packets(&spec(&a, f, 1), 0).len() as u16;
    // Frame a ends exactly at 0xffff, frame b starts at 0.
    let pa = packets(&spec(&a, f, 1), 0u16.wrapping_sub(n));
    let pb = packets(&spec(&b, f, 2), 0);
    // Then the counter restarts at 0 in the middle of the stream (accepted, as the firmware's
    // host does).
    let pc = packets(&spec(&a, f, 3), 0);
    let stream = [pa.concat(), pb.concat(), pc.concat()].concat();
    let mut p = DepthStreamParser::new(layout(f));
    let frames = run(&mut p, &[&stream]);
    assert_eq!(frames.len(), 3);
    assert_eq!(p.stats().lost_packets, 0);
}

#[test]
fn other_streams_are_skipped() {
    let a = pixels(10);
    let f = DepthFormat::Packed11;
    let pa = packets(&spec(&a, f, 1), 0);
    let mut stream = Vec::new();
    for (i, p) in pa.iter().enumerate() {
        // Image packets have their own counter: they never make a depth gap.
        encode_packet(
            PacketType::IMAGE_MIDDLE,
            500 + i as u16 * 3,
            0,
            &[1; 30],
            &mut stream,
        );
        stream.extend_from_slice(p);
    }
    encode_packet(PacketType::OVERHEAT, 0, 0, &[], &mut stream);
    let mut p = DepthStreamParser::new(layout(f));
    let frames = run(&mut p, &[&stream]);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].shifts, a);
    let s = p.stats();
    assert_eq!((s.other_packets, s.lost_packets), (pa.len() as u64 + 1, 0));
}

#[test]
fn hand_computed_frames_in_each_encoding() {
    // A 8x1 frame: values written out bit by bit below.
    let px = [0u16, 1, 2046, 2047, 0x400, 0x3ff, 0x155, 0x2aa];
    let lay = |format| FrameLayout {
        width: 8,
        height: 1,
        format,
        sof_padding: true,
    };
    // 11-bit, MSB first:
    // 00000000000 00000000001 11111111110 11111111111 10000000000 01111111111 00101010101
    // 01010101010
    // = 00000000 00000000 00000111 11111111 01111111 11111000 00000000 11111111 11001010
    //   10101010 10101010
    let b11 = [
        0x00, 0x00, 0x07, 0xff, 0x7f, 0xf8, 0x00, 0xff, 0xca, 0xaa, 0xaa,
    ];
    // 12-bit: 000 001 | 7fe 7ff | 400 3ff | 155 2aa
    let b12 = [
        0x00, 0x00, 0x01, 0x7f, 0xe7, 0xff, 0x40, 0x03, 0xff, 0x15, 0x52, 0xaa,
    ];
    // 16-bit little-endian, with one out-of-range value (0x0900 reads as no depth).
    let b16 = [
        0x00, 0x00, 0x01, 0x00, 0xfe, 0x07, 0x00, 0x09, 0x00, 0x04, 0xff, 0x03, 0x55, 0x01, 0xaa,
        0x02,
    ];
    for (format, bytes) in [
        (DepthFormat::Packed11, &b11[..]),
        (DepthFormat::Packed12, &b12[..]),
        (DepthFormat::Uncompressed16, &b16[..]),
    ] {
        let mut stream = Vec::new();
        // Cut mid-group: 5 bytes in the start packet, the rest in the end packet.
        encode_packet(PacketType::DEPTH_START, 0, 0, &bytes[..5], &mut stream);
        encode_packet(PacketType::DEPTH_END, 1, 77, &bytes[5..], &mut stream);
        let mut p = DepthStreamParser::new(lay(format));
        let frames = run(&mut p, &[&stream]);
        assert_eq!(frames.len(), 1, "{format:?}");
        assert_eq!(frames[0].shifts, px, "{format:?}");
    }
    assert_eq!(pack(DepthFormat::Packed11, &px), b11);
    assert_eq!(pack(DepthFormat::Packed12, &px), b12);
}

#[test]
fn random_bytes_never_panic() {
    // A fixed xorshift stream: noise, noise with magics sprinkled in, and real packets cut up.
    let mut x = 0x1234_5678_9abc_def0u64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for format in [
        DepthFormat::Packed11,
        DepthFormat::Packed12,
        DepthFormat::Uncompressed16,
    ] {
        let mut p = DepthStreamParser::new(layout(format));
        let mut out = Vec::new();
        for round in 0..300 {
            let mut buf: Vec<u8> = (0..(next() % 300) as usize).map(|_| next() as u8).collect();
            if round % 3 == 0 && buf.len() > 14 {
                let at = (next() as usize) % (buf.len() - 12);
                buf[at..at + 2].copy_from_slice(&[0x52, 0x42]);
                buf[at + 2..at + 4].copy_from_slice(&[0x00, [0x71, 0x72, 0x75][round % 3]]);
            }
            p.push(&buf, &mut out);
        }
        for f in &out {
            assert_eq!(f.shifts.len(), W * H);
        }
        // After all that, a clean frame still comes through.
        let a = pixels(11);
        let mut clean = packets(&spec(&a, format, 5), 0).concat();
        // A maximum-size bogus packet may still be swallowing bytes: flush it first.
        clean.splice(0..0, std::iter::repeat_n(0u8, 70_000));
        let before = out.len();
        p.push(&clean, &mut out);
        assert_eq!(out.len(), before + 1);
        assert_eq!(out[before].shifts, a);
    }
}
