//! The PS1080 pixel unpacker against a bit-by-bit reader written here, for every kernel this
//! CPU runs (SIMD and scalar), any bytes, any packet splits and any pixel limit. CI also runs it
//! on ARM under `qemu-aarch64`, where the SIMD kernel is NEON.

use edge::ps1080::unpack::{pack, Kernel, Unpacker, NO_SHIFT};
use edge::ps1080::DepthFormat;
use proptest::prelude::*;

const FORMATS: [DepthFormat; 3] = [
    DepthFormat::Packed11,
    DepthFormat::Packed12,
    DepthFormat::Uncompressed16,
];

/// Every whole pixel in `bytes`, read one bit at a time (MSB first for the packed formats).
fn oracle(format: DepthFormat, bytes: &[u8]) -> Vec<u16> {
    let bits = match format {
        DepthFormat::Packed11 => 11,
        DepthFormat::Packed12 => 12,
        DepthFormat::Uncompressed16 => {
            return bytes
                .chunks_exact(2)
                .map(|b| (u16::from(b[0]) | (u16::from(b[1]) << 8)).min(NO_SHIFT))
                .collect();
        }
    };
    let bit = |i: usize| (bytes[i / 8] >> (7 - i % 8)) & 1;
    (0..bytes.len() * 8 / bits)
        .map(|p| {
            let v = (0..bits).fold(0u16, |v, b| (v << 1) | u16::from(bit(p * bits + b)));
            v.min(NO_SHIFT)
        })
        .collect()
}

fn kernels() -> Vec<Kernel> {
    [Kernel::Simd, Kernel::Scalar]
        .into_iter()
        .filter(|k| k.available())
        .collect()
}

/// Pushes `bytes` cut at `cuts` with `limit`, then finishes the frame; the pixels and the
/// pixels that did not fit.
fn unpack(
    kernel: Kernel,
    format: DepthFormat,
    bytes: &[u8],
    cuts: &[usize],
    limit: usize,
) -> (Vec<u16>, usize) {
    let mut u = Unpacker::with_kernel(format, kernel);
    assert_eq!(u.kernel(), kernel);
    let mut out = Vec::new();
    let mut over = 0;
    let mut at = 0;
    let mut cuts: Vec<usize> = cuts.iter().map(|c| c % (bytes.len() + 1)).collect();
    cuts.sort_unstable();
    for c in cuts.into_iter().chain([bytes.len()]) {
        over += u.push(&bytes[at..c], &mut out, limit);
        at = c;
    }
    let left = limit.saturating_sub(out.len());
    over += u.finish(left, &mut out, limit);
    (out, over)
}

/// Pixels in whole groups of `bytes` (what `push` decodes; `finish` adds the rest).
fn whole_group_pixels(format: DepthFormat, len: usize) -> usize {
    match format {
        DepthFormat::Packed11 => len / 11 * 8,
        DepthFormat::Packed12 => len / 3 * 2,
        DepthFormat::Uncompressed16 => len / 2,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn every_kernel_reads_what_the_bits_say(
        bytes in prop::collection::vec(any::<u8>(), 0..700),
        cuts in prop::collection::vec(any::<usize>(), 0..6),
        limit in 0usize..600,
    ) {
        for format in FORMATS {
            let want = oracle(format, &bytes);
            let kept = want.len().min(limit);
            let over = whole_group_pixels(format, bytes.len()).saturating_sub(limit);
            for kernel in kernels() {
                let (got, got_over) = unpack(kernel, format, &bytes, &cuts, limit);
                prop_assert_eq!(&got[..], &want[..kept], "{:?} {:?}", format, kernel);
                prop_assert_eq!(got_over, over, "{:?} {:?}", format, kernel);
            }
        }
    }

    #[test]
    fn packed_pixels_come_back(
        px in prop::collection::vec(0u16..2048, 0..500),
        cuts in prop::collection::vec(any::<usize>(), 0..4),
    ) {
        for format in FORMATS {
            let bytes = pack(format, &px);
            for kernel in kernels() {
                let (got, over) = unpack(kernel, format, &bytes, &cuts, px.len());
                prop_assert_eq!(&got, &px, "{:?} {:?}", format, kernel);
                prop_assert_eq!(over, 0);
            }
        }
    }
}

/// A whole VGA frame in USB-sized packets (1,920 bytes: groups straddle every boundary), with
/// every shift code and the codes past `NO_SHIFT` the 12- and 16-bit formats can carry.
#[test]
fn a_vga_frame_in_packets_decodes_the_same_on_every_kernel() {
    let n = 640 * 480;
    for format in FORMATS {
        let max = if format == DepthFormat::Packed11 {
            2048
        } else {
            4096
        };
        let px: Vec<u16> = (0..n as u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 7) as u16 % max)
            .collect();
        let bytes = pack(format, &px);
        let want: Vec<u16> = px.iter().map(|&p| p.min(NO_SHIFT)).collect();
        for kernel in kernels() {
            let mut u = Unpacker::with_kernel(format, kernel);
            let mut out = Vec::with_capacity(n);
            for chunk in bytes.chunks(1920) {
                assert_eq!(u.push(chunk, &mut out, n), 0);
            }
            u.finish(n - out.len(), &mut out, n);
            assert!(out == want, "{format:?} {kernel:?}");
        }
    }
}

/// The kernel the unpacker picks is the SIMD one on the targets that have it.
#[test]
fn simd_is_chosen_where_the_cpu_has_it() {
    #[cfg(target_arch = "x86_64")]
    let simd = std::is_x86_feature_detected!("ssse3");
    #[cfg(target_arch = "aarch64")]
    let simd = true;
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    let simd = false;
    assert_eq!(Kernel::Simd.available(), simd);
    let want = if simd { Kernel::Simd } else { Kernel::Scalar };
    assert_eq!(Unpacker::new(DepthFormat::Packed11).kernel(), want);
}
