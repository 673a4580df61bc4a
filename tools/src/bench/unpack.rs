//! `tools bench edge`'s unpack table: one VGA frame of each encoding pushed through the unit's
//! [`Unpacker`] in 1,920-byte packets (groups straddle every packet boundary, as on the wire),
//! with every kernel this CPU runs, against plain C loops over the same bytes built with -O3
//! (`tools/bench-c/unpack.c`). Every implementation runs once per round, in turn, so the ratios
//! share the machine's load; the figures are medians over the rounds.

use std::time::Instant;

use edge::ps1080::unpack::{pack, Kernel, Unpacker};
use edge::ps1080::DepthFormat;

unsafe extern "C" {
    fn bench_unpack11_c(input: *const u8, groups: usize, out: *mut u16);
    fn bench_unpack12_c(input: *const u8, groups: usize, out: *mut u16);
    fn bench_unpack16_c(input: *const u8, pixels: usize, out: *mut u16);
}

const WIDTH: usize = 640;
const HEIGHT: usize = 480;
const PACKET: usize = 1920;

/// One implementation's figure for one encoding.
#[derive(Debug, Clone)]
pub struct UnpackRow {
    /// The encoding.
    pub format: DepthFormat,
    /// `C -O3` or the kernel's name.
    pub implementation: String,
    /// Median microseconds per VGA frame.
    pub us_per_frame: f64,
    /// The C loop's median over this one's (above 1: faster than C).
    pub speedup_vs_c: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The C loop over a whole frame's bytes.
fn unpack_c(format: DepthFormat, bytes: &[u8], out: &mut [u16]) {
    let px = out.len();
    // SAFETY: `bytes` holds `px` pixels of `format` (`pack` made it) and `out` has room for
    // them; the C loops read and write exactly those.
    unsafe {
        match format {
            DepthFormat::Packed11 => {
                assert!(bytes.len() >= px / 8 * 11);
                bench_unpack11_c(bytes.as_ptr(), px / 8, out.as_mut_ptr());
            }
            DepthFormat::Packed12 => {
                assert!(bytes.len() >= px / 2 * 3);
                bench_unpack12_c(bytes.as_ptr(), px / 2, out.as_mut_ptr());
            }
            DepthFormat::Uncompressed16 => {
                assert!(bytes.len() >= px * 2);
                bench_unpack16_c(bytes.as_ptr(), px, out.as_mut_ptr());
            }
        }
    }
}

fn time_us(f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64() * 1e6
}

/// Times every implementation on `rounds` frames of each encoding.
///
/// # Errors
/// An implementation whose pixels differ from the C loop's (the comparison would be void).
pub fn measure(rounds: usize) -> anyhow::Result<Vec<UnpackRow>> {
    let n = WIDTH * HEIGHT;
    let kernels: Vec<Kernel> = [Kernel::Scalar, Kernel::Simd]
        .into_iter()
        .filter(|k| k.available())
        .collect();
    let mut rows = Vec::new();
    for format in [
        DepthFormat::Packed11,
        DepthFormat::Packed12,
        DepthFormat::Uncompressed16,
    ] {
        // Depth-like codes: smooth ramps with a hole every so often.
        let px: Vec<u16> = (0..n)
            .map(|i| {
                let (x, y) = (i % WIDTH, i / WIDTH);
                if (x * 7 + y * 3) % 97 == 0 {
                    2047
                } else {
                    (600 + x / 2 + y) as u16
                }
            })
            .collect();
        let bytes = pack(format, &px);
        let mut c_out = vec![0u16; n];
        let mut outs: Vec<Vec<u16>> = kernels.iter().map(|_| Vec::with_capacity(n)).collect();
        let mut unpackers: Vec<Unpacker> = kernels
            .iter()
            .map(|&k| Unpacker::with_kernel(format, k))
            .collect();
        let mut c_us = Vec::new();
        let mut k_us = vec![Vec::new(); kernels.len()];
        for _ in 0..rounds.max(5) {
            c_us.push(time_us(|| unpack_c(format, &bytes, &mut c_out)));
            for ((u, out), us) in unpackers.iter_mut().zip(&mut outs).zip(&mut k_us) {
                out.clear();
                us.push(time_us(|| {
                    for chunk in bytes.chunks(PACKET) {
                        u.push(chunk, out, n);
                    }
                    let left = n - out.len();
                    u.finish(left, out, n);
                }));
            }
        }
        for (k, out) in kernels.iter().zip(&outs) {
            anyhow::ensure!(
                *out == c_out,
                "the {} unpacker and the C loop disagree on {format:?}",
                k.name()
            );
        }
        let c = median(c_us);
        rows.push(UnpackRow {
            format,
            implementation: "C -O3".into(),
            us_per_frame: c,
            speedup_vs_c: 1.0,
        });
        for (k, us) in kernels.iter().zip(k_us) {
            let us = median(us);
            rows.push(UnpackRow {
                format,
                implementation: k.name().into(),
                us_per_frame: us,
                speedup_vs_c: c / us,
            });
        }
    }
    Ok(rows)
}

/// Prints the rows as a Markdown table.
pub fn print(rows: &[UnpackRow], rounds: usize) {
    println!(
        "\nPS1080 unpack, one VGA frame in {PACKET}-byte packets, median of {} rounds (C: one loop over the frame's bytes, -O3):",
        rounds.max(5)
    );
    println!("| encoding | implementation | us/frame | VGA frames/s | speed-up vs C |");
    println!("|---|---|---:|---:|---:|");
    for r in rows {
        let name = match r.format {
            DepthFormat::Packed11 => "11-bit packed",
            DepthFormat::Packed12 => "12-bit packed",
            DepthFormat::Uncompressed16 => "16-bit",
        };
        println!(
            "| {name} | {} | {:.1} | {:.0} | {:.2}x |",
            r.implementation,
            r.us_per_frame,
            1e6 / r.us_per_frame,
            r.speedup_vs_c
        );
    }
}
