//! The simulated depth stream: depth in metres to shift codes through the inverse of the
//! device's own table, packing, packetising with ids, padding and device timestamps, and the
//! link faults that hit packets on their way to the host.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use edge::ps1080::packet::{encode_packet, PacketType};
use edge::ps1080::unpack::{pack, NO_SHIFT};
use edge::ps1080::{DepthConstants, DepthFormat, Resolution, ShiftTable};
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;

use super::faults::FaultConfig;
use super::{SimConfig, SimStats};

/// One running depth stream (between SET_PARAM 6 = 2 and 6 = 0).
#[derive(Debug)]
pub(crate) struct DepthStream {
    pub format: DepthFormat,
    pub resolution: Resolution,
    pub fps: u16,
    pub table: ShiftTable,
    /// Index of the next frame to send, counted from the stream's start.
    pub next_frame: u64,
    packet_id: u16,
    /// Packets the last frame took (what a frame lost in the device's FIFO would have used).
    packets_per_frame: u16,
    started: Instant,
    /// Bytes sent but not yet read by the host.
    pub out: VecDeque<u8>,
}

impl DepthStream {
    pub fn new(
        cfg: &SimConfig,
        format: DepthFormat,
        resolution: Resolution,
        fps: u16,
        now: Instant,
    ) -> Self {
        // At 60 fps the firmware references shifts to VGA pixels (pixel-size factor 2).
        let psf = if fps == 60 { 2 } else { 1 };
        let constants =
            DepthConstants::from_device(&cfg.fixed, cfg.const_shift).with_pixel_size_factor(psf);
        Self {
            format,
            resolution,
            fps,
            table: ShiftTable::new(constants),
            next_frame: 0,
            packet_id: cfg.first_packet_id,
            packets_per_frame: 0,
            started: now,
            out: VecDeque::new(),
        }
    }

    /// When the next frame leaves the device at the configured rate.
    pub fn due(&self) -> Instant {
        let period = Duration::from_secs_f64(1.0 / f64::from(self.fps.max(1)));
        self.started + period.mul_f64(self.next_frame as f64)
    }

    /// Frames whose time has passed while the host was not reading: a real PS1080 keeps
    /// capturing on its own clock and loses what its FIFO cannot hold, so the stream jumps to
    /// the frame due now, and the packet ids jump by what the lost frames used. Returns the
    /// number of frames lost. Only whole periods late count: one frame late is still sent.
    pub fn skip_overrun(&mut self, now: Instant) -> u64 {
        let period = 1.0 / f64::from(self.fps.max(1));
        let due_now = (now.saturating_duration_since(self.started).as_secs_f64() / period) as u64;
        let lost = due_now.saturating_sub(self.next_frame + 1);
        if lost > 0 {
            self.next_frame += lost;
            let ids = (lost * u64::from(self.packets_per_frame)) % 65_536;
            self.packet_id = self.packet_id.wrapping_add(ids as u16);
        }
        lost
    }

    /// Device ticks at the end of frame `index`.
    pub fn ticks_of(&self, cfg: &SimConfig, index: u64) -> u32 {
        let per_frame = f64::from(cfg.ticks_per_us) * 1e6 / f64::from(self.fps.max(1));
        let t = (index as f64 * per_frame).round() as u64;
        cfg.first_tick.wrapping_add(t as u32)
    }

    /// Converts a frame (metres, 0 = no reading) to shift codes as the device measures them.
    pub fn shifts_of(&self, metres: &[f32]) -> Vec<u16> {
        metres
            .iter()
            .map(|&z| {
                if z.is_finite() && z > 0.0 {
                    self.table.shift_for_mm(f64::from(z) * 1000.0)
                } else {
                    NO_SHIFT
                }
            })
            .collect()
    }

    /// Sends one frame: packs its pixels, cuts them into packets and queues the bytes that
    /// survive the link's faults.
    pub fn send_frame(
        &mut self,
        cfg: &SimConfig,
        metres: &[f32],
        faults: &FaultConfig,
        rng: &mut ChaCha8Rng,
        stats: &mut SimStats,
    ) {
        let shifts = self.shifts_of(metres);
        let n = shifts.len();
        let pad_start = usize::from(cfg.padding.0).min(n);
        let pad_end = usize::from(cfg.padding.1).min(n - pad_start);
        let packed = pack(self.format, &shifts[pad_start..n - pad_end]);
        let ticks = self.ticks_of(cfg, self.next_frame);
        // From 5.1 on the start packet's timestamp field carries the padding.
        let sof_field = if cfg.firmware.at_least(5, 1, 0) {
            ((pad_start as u32) << 16) | pad_end as u32
        } else {
            ticks
        };
        let size = cfg
            .packet_payload
            .clamp(1, edge::ps1080::packet::MAX_PAYLOAD_LEN);
        let mut chunks: Vec<&[u8]> = packed.chunks(size).collect();
        if chunks.len() < 2 {
            // A frame always has a start and an end packet.
            chunks.resize(2, &[]);
        }
        let last = chunks.len() - 1;
        self.packets_per_frame = u16::try_from(chunks.len()).unwrap_or(u16::MAX);
        let mut pkt = Vec::with_capacity(size + 12);
        for (i, chunk) in chunks.into_iter().enumerate() {
            let (kind, ts) = match i {
                0 => (PacketType::DEPTH_START, sof_field),
                i if i == last => (PacketType::DEPTH_END, ticks),
                _ => (PacketType::DEPTH_MIDDLE, ticks),
            };
            pkt.clear();
            encode_packet(kind, self.packet_id, ts, chunk, &mut pkt);
            self.packet_id = self.packet_id.wrapping_add(1);
            stats.packets += 1;
            if faults.lost_packets > 0.0 && rng.random_bool(faults.lost_packets.min(1.0)) {
                stats.lost_packets += 1;
                continue;
            }
            if faults.garbage > 0.0 && rng.random_bool(faults.garbage.min(1.0)) {
                let len = rng.random_range(1..=64usize);
                let mut junk = vec![0u8; len];
                rng.fill_bytes(&mut junk);
                if len >= 4 && rng.random_bool(0.25) {
                    // A fake magic, the hardest garbage for a parser.
                    let at = rng.random_range(0..len - 1);
                    junk[at] = 0x52;
                    junk[at + 1] = 0x42;
                }
                stats.garbage_bytes += len as u64;
                self.out.extend(junk);
            }
            if faults.corrupt_packets > 0.0 && rng.random_bool(faults.corrupt_packets.min(1.0)) {
                let at = rng.random_range(0..pkt.len());
                pkt[at] ^= rng.random_range(1..=255u8);
                stats.corrupted_packets += 1;
            }
            self.out.extend(pkt.iter().copied());
        }
        self.next_frame += 1;
        stats.frames += 1;
    }
}
