//! NEON kernels, the same scheme as the SSSE3 ones (see `x86.rs`): one 16-byte load per eight
//! pixels, a table lookup (`tbl`) that puts each pixel's bytes in its 16-bit lane, and per-lane
//! shifts (`ushl`, which NEON has).

use core::arch::aarch64::*;
use core::mem::MaybeUninit;

use super::loadable_steps;

/// `tbl` index that zeroes a byte (any index past the table's 16 bytes).
const Z: u8 = 0xff;

/// 11-bit groups (11 bytes, 8 pixels); returns the groups decoded.
pub(super) fn packed11(src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    let n = loadable_steps(src.len(), 11).min(dst.len() / 8);
    let pair: [u8; 16] = [1, 0, 2, 1, 3, 2, 5, 4, 6, 5, 7, 6, 9, 8, 10, 9];
    let third: [u8; 16] = [Z, Z, Z, Z, 4, Z, Z, Z, Z, Z, 8, Z, Z, Z, Z, Z];
    let shift: [i16; 8] = [0, 3, 6, 1, 4, 7, 2, 5];
    // SAFETY: the constant tables are 16 bytes; load g reads bytes 11 g .. 11 g + 16 of `src`
    // (g < loadable_steps) and stores pixels 8 g .. 8 g + 8 of `dst` (g < dst.len() / 8).
    unsafe {
        let (pair, third, shift) = (
            vld1q_u8(pair.as_ptr()),
            vld1q_u8(third.as_ptr()),
            vld1q_s16(shift.as_ptr()),
        );
        for g in 0..n {
            let v = vld1q_u8(src.as_ptr().add(g * 11));
            let a = vshlq_u16(vreinterpretq_u16_u8(vqtbl1q_u8(v, pair)), shift);
            let c = vshlq_u16(vreinterpretq_u16_u8(vqtbl1q_u8(v, third)), shift);
            let px = vshrq_n_u16::<5>(vorrq_u16(a, vshrq_n_u16::<8>(c)));
            vst1q_u16(dst.as_mut_ptr().add(g * 8).cast(), px);
        }
    }
    n
}

/// 12-bit groups (3 bytes, 2 pixels), four per step; returns the groups decoded.
pub(super) fn packed12(src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    let steps = loadable_steps(src.len(), 12).min(dst.len() / 8);
    let pair: [u8; 16] = [1, 0, 2, 1, 4, 3, 5, 4, 7, 6, 8, 7, 10, 9, 11, 10];
    let shift: [i16; 8] = [0, 4, 0, 4, 0, 4, 0, 4];
    // SAFETY: as in `packed11`, with 12-byte strides.
    unsafe {
        let (pair, shift) = (vld1q_u8(pair.as_ptr()), vld1q_s16(shift.as_ptr()));
        let over = vdupq_n_u16(super::NO_SHIFT);
        for s in 0..steps {
            let v = vld1q_u8(src.as_ptr().add(s * 12));
            let a = vshlq_u16(vreinterpretq_u16_u8(vqtbl1q_u8(v, pair)), shift);
            let px = vminq_u16(vshrq_n_u16::<4>(a), over);
            vst1q_u16(dst.as_mut_ptr().add(s * 8).cast(), px);
        }
    }
    steps * 4
}

/// Little-endian 16-bit pixels, eight per step; returns the pixels decoded.
pub(super) fn uncompressed16(src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    let steps = (src.len() / 16).min(dst.len() / 8);
    // SAFETY: bytes 16 s .. 16 s + 16 and pixels 8 s .. 8 s + 8 are in bounds; aarch64 Linux is
    // little-endian, so the bytes load as the lanes they encode.
    unsafe {
        let over = vdupq_n_u16(super::NO_SHIFT);
        for s in 0..steps {
            let v = vreinterpretq_u16_u8(vld1q_u8(src.as_ptr().add(s * 16)));
            vst1q_u16(dst.as_mut_ptr().add(s * 8).cast(), vminq_u16(v, over));
        }
    }
    steps * 8
}
