//! The unpacker's hot loop: whole groups of packed bytes to shift codes, into the frame's
//! spare capacity. A portable scalar kernel runs everywhere; a 128-bit SIMD kernel (SSSE3 on
//! x86-64, found at run time; NEON on aarch64, where it is part of the baseline) decodes eight
//! pixels per step and hands the last few groups, which a 16-byte load would overrun, to the
//! scalar kernel.

use core::mem::MaybeUninit;

use super::super::params::DepthFormat;
use super::NO_SHIFT;

#[cfg(target_arch = "aarch64")]
mod neon;
#[cfg(target_arch = "x86_64")]
mod x86;

/// How whole groups are decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// Portable Rust, one group per step from word loads: every target.
    Scalar,
    /// 128-bit SIMD, eight pixels per step: SSSE3 on x86-64, NEON on aarch64.
    Simd,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn best() -> Self {
        if Self::Simd.available() {
            Self::Simd
        } else {
            Self::Scalar
        }
    }

    /// Whether this CPU runs the kernel.
    pub fn available(self) -> bool {
        match self {
            Self::Scalar => true,
            Self::Simd => simd_available(),
        }
    }

    /// A short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Scalar => "scalar",
            Self::Simd if cfg!(target_arch = "aarch64") => "NEON",
            Self::Simd => "SSSE3",
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn simd_available() -> bool {
    std::is_x86_feature_detected!("ssse3")
}

#[cfg(target_arch = "aarch64")]
fn simd_available() -> bool {
    // NEON (AdvSIMD) is mandatory in ARMv8-A and on in every aarch64 Linux target.
    cfg!(target_feature = "neon")
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn simd_available() -> bool {
    false
}

/// Decodes `groups` whole groups of `format` from the front of `src` into the front of `dst`.
/// `src` must hold at least `groups` groups' bytes and `dst` their pixels; the caller checks.
pub(super) fn decode(
    kernel: Kernel,
    format: DepthFormat,
    src: &[u8],
    dst: &mut [MaybeUninit<u16>],
    groups: usize,
) {
    let (gb, gp) = super::group(format);
    let (src, dst) = (&src[..groups * gb], &mut dst[..groups * gp]);
    let done = if kernel == Kernel::Simd && simd_available() {
        simd(format, src, dst)
    } else {
        0
    };
    scalar(format, &src[done * gb..], &mut dst[done * gp..]);
}

/// The SIMD kernel over as many leading groups as it can load without overrunning `src`;
/// returns how many it decoded.
#[cfg(target_arch = "x86_64")]
fn simd(format: DepthFormat, src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    // SAFETY: only called after `simd_available()` found SSSE3 on this CPU.
    unsafe {
        match format {
            DepthFormat::Packed11 => x86::packed11(src, dst),
            DepthFormat::Packed12 => x86::packed12(src, dst),
            DepthFormat::Uncompressed16 => x86::uncompressed16(src, dst),
        }
    }
}

#[cfg(target_arch = "aarch64")]
fn simd(format: DepthFormat, src: &[u8], dst: &mut [MaybeUninit<u16>]) -> usize {
    match format {
        DepthFormat::Packed11 => neon::packed11(src, dst),
        DepthFormat::Packed12 => neon::packed12(src, dst),
        DepthFormat::Uncompressed16 => neon::uncompressed16(src, dst),
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn simd(_: DepthFormat, _: &[u8], _: &mut [MaybeUninit<u16>]) -> usize {
    0
}

/// How many `step`-byte strides starting every `stride` bytes a 16-byte load may read from a
/// `len`-byte buffer: stride `s` loads bytes `s * stride .. s * stride + 16`.
fn loadable_steps(len: usize, stride: usize) -> usize {
    if len < 16 {
        0
    } else {
        (len - 16) / stride + 1
    }
}

/// The portable kernel; `src` and `dst` hold the same whole number of groups.
fn scalar(format: DepthFormat, src: &[u8], dst: &mut [MaybeUninit<u16>]) {
    match format {
        DepthFormat::Packed11 => {
            for (g, o) in src.chunks_exact(11).zip(dst.chunks_exact_mut(8)) {
                // Bits 0..64 and 24..88 of the group's 88-bit stream, MSB first.
                let hi = u64::from_be_bytes([g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7]]);
                let lo = u64::from_be_bytes([g[3], g[4], g[5], g[6], g[7], g[8], g[9], g[10]]);
                let px = [
                    hi >> 53,
                    hi >> 42,
                    hi >> 31,
                    hi >> 20,
                    hi >> 9,
                    lo >> 22,
                    lo >> 11,
                    lo,
                ];
                for (o, p) in o.iter_mut().zip(px) {
                    o.write((p & 0x7ff) as u16);
                }
            }
        }
        DepthFormat::Packed12 => {
            for (g, o) in src.chunks_exact(3).zip(dst.chunks_exact_mut(2)) {
                let (b0, b1, b2) = (u16::from(g[0]), u16::from(g[1]), u16::from(g[2]));
                o[0].write(((b0 << 4) | (b1 >> 4)).min(NO_SHIFT));
                o[1].write((((b1 & 0x0f) << 8) | b2).min(NO_SHIFT));
            }
        }
        DepthFormat::Uncompressed16 => {
            for (g, o) in src.chunks_exact(2).zip(dst.iter_mut()) {
                o.write(u16::from_le_bytes([g[0], g[1]]).min(NO_SHIFT));
            }
        }
    }
}
