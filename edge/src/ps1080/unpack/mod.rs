//! Depth pixel encodings: packed 11-bit (8 pixels in 11 bytes, MSB first), packed 12-bit
//! (2 pixels in 3 bytes, MSB first) and little-endian 16-bit shift values, with the unpacker's
//! carry across packet boundaries and the matching packers the simulator uses.
//!
//! Every encoding carries shift (disparity) codes, not millimetres. Code
//! [`NO_SHIFT`] (2047) means "no reading"; the 12- and 16-bit paths force every larger value to
//! it, as the 11-bit path cannot express one.
//!
//! Whole groups go through a [`Kernel`] (SIMD where the CPU has it, `kernel`); the groups that
//! straddle a packet boundary and the end of a frame through the per-group decoder here.

mod kernel;

pub use kernel::Kernel;

use super::params::DepthFormat;

/// The shift code of a pixel without a reading.
pub const NO_SHIFT: u16 = 2047;

/// Bytes of one unpacking group of a format, and the pixels it holds.
fn group(format: DepthFormat) -> (usize, usize) {
    match format {
        DepthFormat::Packed11 => (11, 8),
        DepthFormat::Packed12 => (3, 2),
        DepthFormat::Uncompressed16 => (2, 1),
    }
}

/// Decodes one whole group into `px`; returns the pixels written.
#[inline]
fn decode_group(format: DepthFormat, b: &[u8], px: &mut [u16; 8]) -> usize {
    match format {
        DepthFormat::Packed11 => {
            let w = |i: usize| u16::from(b[i]);
            px[0] = (w(0) << 3) | (w(1) >> 5);
            px[1] = ((w(1) & 0x1f) << 6) | (w(2) >> 2);
            px[2] = ((w(2) & 0x03) << 9) | (w(3) << 1) | (w(4) >> 7);
            px[3] = ((w(4) & 0x7f) << 4) | (w(5) >> 4);
            px[4] = ((w(5) & 0x0f) << 7) | (w(6) >> 1);
            px[5] = ((w(6) & 0x01) << 10) | (w(7) << 2) | (w(8) >> 6);
            px[6] = ((w(8) & 0x3f) << 5) | (w(9) >> 3);
            px[7] = ((w(9) & 0x07) << 8) | w(10);
            8
        }
        DepthFormat::Packed12 => {
            let (b0, b1, b2) = (u16::from(b[0]), u16::from(b[1]), u16::from(b[2]));
            px[0] = ((b0 << 4) | (b1 >> 4)).min(NO_SHIFT);
            px[1] = (((b1 & 0x0f) << 8) | b2).min(NO_SHIFT);
            2
        }
        DepthFormat::Uncompressed16 => {
            px[0] = u16::from_le_bytes([b[0], b[1]]).min(NO_SHIFT);
            1
        }
    }
}

/// Streaming unpacker of one frame's pixel bytes.
///
/// Groups straddle packet boundaries, so the bytes of an unfinished group are kept until the
/// next [`Unpacker::push`]. Output never grows past the `limit` passed in; the pixels that would
/// not fit are counted instead.
#[derive(Debug, Clone)]
pub struct Unpacker {
    format: DepthFormat,
    kernel: Kernel,
    carry: [u8; 11],
    carry_len: usize,
}

impl Unpacker {
    /// An unpacker for `format` with the fastest kernel this CPU runs.
    pub fn new(format: DepthFormat) -> Self {
        Self::with_kernel(format, Kernel::best())
    }

    /// An unpacker for `format` with `kernel` (the scalar one where the CPU lacks it); the
    /// output is the same whichever runs.
    pub fn with_kernel(format: DepthFormat, kernel: Kernel) -> Self {
        let kernel = if kernel.available() {
            kernel
        } else {
            Kernel::Scalar
        };
        Self {
            format,
            kernel,
            carry: [0; 11],
            carry_len: 0,
        }
    }

    /// The kernel that decodes whole groups.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// The format.
    pub fn format(&self) -> DepthFormat {
        self.format
    }

    /// Forgets any carried bytes (start of a frame).
    pub fn reset(&mut self) {
        self.carry_len = 0;
    }

    /// Bytes of an unfinished group waiting for the next chunk.
    pub fn pending_bytes(&self) -> usize {
        self.carry_len
    }

    fn emit(px: &[u16], out: &mut Vec<u16>, limit: usize) -> usize {
        let room = limit.saturating_sub(out.len());
        let take = px.len().min(room);
        out.extend_from_slice(&px[..take]);
        px.len() - take
    }

    /// Unpacks `data`, appending pixels to `out` while `out.len() < limit`. Returns how many
    /// pixels did not fit.
    pub fn push(&mut self, mut data: &[u8], out: &mut Vec<u16>, limit: usize) -> usize {
        let (gb, _) = group(self.format);
        let mut px = [0u16; 8];
        let mut overflow = 0;
        if self.carry_len > 0 {
            let need = gb - self.carry_len;
            let take = need.min(data.len());
            self.carry[self.carry_len..self.carry_len + take].copy_from_slice(&data[..take]);
            self.carry_len += take;
            data = &data[take..];
            if self.carry_len < gb {
                return 0;
            }
            let g = self.carry;
            let n = decode_group(self.format, &g[..gb], &mut px);
            overflow += Self::emit(&px[..n], out, limit);
            self.carry_len = 0;
        }
        let (_, gp) = group(self.format);
        let groups = data.len() / gb;
        // The groups whose pixels all fit go straight into `out`'s spare room; at most one
        // more straddles the limit, and the rest only count.
        let room = limit.saturating_sub(out.len());
        let fit = groups.min(room / gp);
        out.reserve(fit * gp);
        let start = out.len();
        kernel::decode(
            self.kernel,
            self.format,
            data,
            out.spare_capacity_mut(),
            fit,
        );
        // SAFETY: `kernel::decode` initialised the first `fit * gp` spare elements.
        unsafe { out.set_len(start + fit * gp) };
        for g in data[fit * gb..groups * gb].chunks_exact(gb) {
            let n = decode_group(self.format, g, &mut px);
            overflow += Self::emit(&px[..n], out, limit);
        }
        let rest = &data[groups * gb..];
        self.carry[..rest.len()].copy_from_slice(rest);
        self.carry_len = rest.len();
        overflow
    }

    /// Ends a frame: decodes the whole pixels left in an unfinished group (a frame whose pixel
    /// count is not a multiple of the group's ends in one), at most `max_pixels` of them, then
    /// resets. Returns how many pixels did not fit under `limit`.
    pub fn finish(&mut self, max_pixels: usize, out: &mut Vec<u16>, limit: usize) -> usize {
        let (gb, gp) = group(self.format);
        let have = self.carry_len;
        self.carry_len = 0;
        if have == 0 {
            return 0;
        }
        let bits_per_px = gb * 8 / gp;
        let whole = (have * 8 / bits_per_px).min(max_pixels).min(gp);
        let mut g = [0u8; 11];
        g[..have].copy_from_slice(&self.carry[..have]);
        let mut px = [0u16; 8];
        decode_group(self.format, &g[..gb], &mut px);
        Self::emit(&px[..whole], out, limit)
    }
}

/// Packs shift codes in `format` (the device side). Values above [`NO_SHIFT`] are sent as
/// [`NO_SHIFT`] in the 11-bit format, which cannot hold them, and as they are otherwise. The
/// 11- and 12-bit bit streams are padded with zero bits to a whole byte.
pub fn pack(format: DepthFormat, px: &[u16]) -> Vec<u8> {
    let mut out = Vec::with_capacity(format.packed_len(px.len()));
    match format {
        DepthFormat::Uncompressed16 => {
            for &p in px {
                out.extend_from_slice(&p.to_le_bytes());
            }
        }
        DepthFormat::Packed11 | DepthFormat::Packed12 => {
            let (bits, mask) = if format == DepthFormat::Packed11 {
                (11u32, 0x7ffu32)
            } else {
                (12, 0xfff)
            };
            let mut acc = 0u32;
            let mut n = 0u32;
            for &p in px {
                let v = if format == DepthFormat::Packed11 {
                    u32::from(p.min(NO_SHIFT))
                } else {
                    u32::from(p) & mask
                };
                acc = (acc << bits) | v;
                n += bits;
                while n >= 8 {
                    n -= 8;
                    out.push((acc >> n) as u8);
                }
                acc &= (1 << n) - 1;
            }
            if n > 0 {
                out.push((acc << (8 - n)) as u8);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eleven_bit_hand_computed() {
        // p0..p7 = 1, 2, 4, 8, 0x7ff, 0, 0x555, 0x2aa as an MSB-first 88-bit stream:
        // 00000000001 00000000010 00000000100 00000001000 11111111111 00000000000 10101010101
        // 01010101010
        let bytes = [
            0b0000_0000,
            0b0010_0000,
            0b0000_1000,
            0b0000_0010,
            0b0000_0000,
            0b1000_1111,
            0b1111_1110,
            0b0000_0000,
            0b0010_1010,
            0b1010_1010,
            0b1010_1010,
        ];
        let want = [1, 2, 4, 8, 0x7ff, 0, 0x555, 0x2aa];
        let mut u = Unpacker::new(DepthFormat::Packed11);
        let mut out = Vec::new();
        assert_eq!(u.push(&bytes, &mut out, 100), 0);
        assert_eq!(out, want);
        assert_eq!(pack(DepthFormat::Packed11, &want), bytes);
    }

    #[test]
    fn twelve_and_sixteen_bit_hand_computed() {
        // 0x123, 0x7fe | 0xabc (>= 2047: no reading), 0x001
        let bytes = [0x12, 0x37, 0xfe, 0xab, 0xc0, 0x01];
        let mut u = Unpacker::new(DepthFormat::Packed12);
        let mut out = Vec::new();
        u.push(&bytes, &mut out, 100);
        assert_eq!(out, [0x123, 0x7fe, NO_SHIFT, 0x001]);
        assert_eq!(
            pack(DepthFormat::Packed12, &[0x123, 0x7fe, 0xabc, 1]),
            bytes
        );

        let bytes = [0x34, 0x12, 0xfe, 0x07, 0xff, 0x07, 0x00, 0x80];
        let mut u = Unpacker::new(DepthFormat::Uncompressed16);
        let mut out = Vec::new();
        u.push(&bytes, &mut out, 100);
        assert_eq!(out, [NO_SHIFT, 0x7fe, NO_SHIFT, NO_SHIFT]);
        let bytes = [0x34, 0x02, 0x01, 0x00];
        out.clear();
        u.push(&bytes, &mut out, 100);
        assert_eq!(out, [0x234, 1]);
    }

    #[test]
    fn carry_across_every_split_and_limit() {
        let px: Vec<u16> = (0..61u16).map(|i| (i * 37) % 2047).collect();
        for format in [
            DepthFormat::Packed11,
            DepthFormat::Packed12,
            DepthFormat::Uncompressed16,
        ] {
            let bytes = pack(format, &px);
            for cut in 0..=bytes.len() {
                let mut u = Unpacker::new(format);
                let mut out = Vec::new();
                u.push(&bytes[..cut], &mut out, px.len());
                u.push(&bytes[cut..], &mut out, px.len());
                u.finish(px.len() - out.len(), &mut out, px.len());
                assert_eq!(out, px, "{format:?} cut at {cut}");
            }
            let mut u = Unpacker::new(format);
            let mut out = Vec::new();
            let over = u.push(&bytes, &mut out, 10);
            assert_eq!(out, &px[..10]);
            assert!(over > 0);
        }
    }
}
