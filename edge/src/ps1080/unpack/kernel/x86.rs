//! SSSE3 kernels: one 16-byte load per eight pixels, a byte shuffle that puts each pixel's
//! bytes in its 16-bit lane, and per-lane shifts done as multiplies by powers of two (SSSE3 has
//! no variable shift).
//!
//! For the 11-bit format, pixel `i` starts `r = 11 i mod 8` bits into byte `k = 11 i / 8`. Its
//! lane takes bytes `k, k + 1` big-endian, shifted left by `r` (the pixel's first bit on top);
//! the two pixels with `r > 5` end in byte `k + 2`, whose top `r` bits fill the bits the shift
//! emptied. The lane's top 11 bits are the pixel.

use core::arch::x86_64::*;
use core::mem::MaybeUninit;

use super::loadable_steps;

/// `_mm_shuffle_epi8` index that zeroes a byte.
const Z: i8 = -128;

/// 11-bit groups (11 bytes, 8 pixels); returns the groups decoded.
#[target_feature(enable = "ssse3")]
pub(super) fn packed11(src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    let n = loadable_steps(src.len(), 11).min(dst.len() / 8);
    // Little-endian lanes: the low byte is k + 1, the high byte k.
    let pair = _mm_setr_epi8(1, 0, 2, 1, 3, 2, 5, 4, 6, 5, 7, 6, 9, 8, 10, 9);
    let third = _mm_setr_epi8(Z, Z, Z, Z, 4, Z, Z, Z, Z, Z, 8, Z, Z, Z, Z, Z);
    let shift = _mm_setr_epi16(1, 8, 64, 2, 16, 128, 4, 32);
    for g in 0..n {
        // SAFETY: g < loadable_steps(len, 11): bytes 11 g .. 11 g + 16 lie in `src`; pixels
        // 8 g .. 8 g + 8 lie in `dst` (g < dst.len() / 8).
        let v = unsafe { _mm_loadu_si128(src.as_ptr().add(g * 11).cast()) };
        let a = _mm_mullo_epi16(_mm_shuffle_epi8(v, pair), shift);
        let c = _mm_srli_epi16(_mm_mullo_epi16(_mm_shuffle_epi8(v, third), shift), 8);
        let px = _mm_srli_epi16(_mm_or_si128(a, c), 5);
        unsafe { _mm_storeu_si128(dst.as_mut_ptr().add(g * 8).cast(), px) };
    }
    n
}

/// 12-bit groups (3 bytes, 2 pixels), four per step; returns the groups decoded.
#[target_feature(enable = "ssse3")]
pub(super) fn packed12(src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    let steps = loadable_steps(src.len(), 12).min(dst.len() / 8);
    // Pixel i starts 12 i bits in: byte 3 i / 2, bit 0 or 4.
    let pair = _mm_setr_epi8(1, 0, 2, 1, 4, 3, 5, 4, 7, 6, 8, 7, 10, 9, 11, 10);
    let shift = _mm_setr_epi16(1, 16, 1, 16, 1, 16, 1, 16);
    let over = _mm_set1_epi16(super::NO_SHIFT as i16);
    for s in 0..steps {
        // SAFETY: s < loadable_steps(len, 12) and s < dst.len() / 8, as in `packed11`.
        let v = unsafe { _mm_loadu_si128(src.as_ptr().add(s * 12).cast()) };
        let px = _mm_srli_epi16(_mm_mullo_epi16(_mm_shuffle_epi8(v, pair), shift), 4);
        // min(px, NO_SHIFT) in SSE2: px - saturating(px - NO_SHIFT).
        let px = _mm_sub_epi16(px, _mm_subs_epu16(px, over));
        unsafe { _mm_storeu_si128(dst.as_mut_ptr().add(s * 8).cast(), px) };
    }
    steps * 4
}

/// Little-endian 16-bit pixels, eight per step; returns the pixels decoded.
#[target_feature(enable = "ssse3")]
pub(super) fn uncompressed16(src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    let steps = (src.len() / 16).min(dst.len() / 8);
    let over = _mm_set1_epi16(super::NO_SHIFT as i16);
    for s in 0..steps {
        // SAFETY: bytes 16 s .. 16 s + 16 and pixels 8 s .. 8 s + 8 are in bounds.
        let v = unsafe { _mm_loadu_si128(src.as_ptr().add(s * 16).cast()) };
        let px = _mm_sub_epi16(v, _mm_subs_epu16(v, over));
        unsafe { _mm_storeu_si128(dst.as_mut_ptr().add(s * 8).cast(), px) };
    }
    steps * 8
}
