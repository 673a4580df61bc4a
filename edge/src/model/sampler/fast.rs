//! The f32 inner loops of the sampler: the forward projection and theta's gradient, which
//! together are about half of a training step and a quarter of inference.
//!
//! Same arithmetic as the generic code in the parent module (which stays as the f64 oracle),
//! with what the generic `Float` version cannot do cheaply:
//! - the volume gets a one-voxel border of zeros ([`Padded`]), so a sample whose footprint is
//!   partly outside reads its eight corners like any other (outside corners read 0, the
//!   generic rule) instead of testing each corner; a third of a training step's samples lie
//!   there once theta leaves the identity (the first and last depth samples of every ray);
//! - floors by integer casts, bounds tests only at the two ends of each ray's run of samples
//!   that touch the volume (each coordinate is monotone along the ray);
//! - rays taken eight pixels at a time so the interpolation runs lane-parallel, every sample
//!   without a branch (one that misses the volume is masked to 0); with AVX2 (detected at run
//!   time) the eight corners are read by gathers;
//! - theta's gradient accumulated in registers.
//!
//! Samples wholly inside give the generic code's interior arithmetic bit for bit; samples at
//! the edge agree with its corner-weight sums to rounding. The tests check the lanes bit for
//! bit against single rays and both against the generic code.

use super::{lerp3, lerp3_grad, Geometry};
use crate::model::conv::pad_plane;

/// A copy of one item's volume with a border of zeros one voxel wide on every side.
struct Padded<'a> {
    v: &'a [f32],
    /// Strides of y and z in the padded volume.
    sy: usize,
    sz: usize,
}

impl<'a> Padded<'a> {
    /// The padded copy of `v`, written into `buf` (resized; its old contents do not matter:
    /// every element is written, the border with zeros).
    fn new(v: &[f32], g: &Geometry, buf: &'a mut Vec<f32>) -> Padded<'a> {
        let (pw, ph) = (g.w + 2, g.h + 2);
        let sz = pw * ph;
        buf.resize(sz * (g.d + 2), 0.0);
        buf[..sz].fill(0.0);
        buf[(g.d + 1) * sz..].fill(0.0);
        for (k, plane) in v.chunks(g.h * g.w).enumerate() {
            pad_plane(plane, g.h, g.w, &mut buf[(k + 1) * sz..][..sz]);
        }
        Padded {
            v: buf,
            sy: pw,
            sz: pw * ph,
        }
    }

    /// The 8 corner values at padded cell `base`, in the order (x, y, z) = 000, 100, 010,
    /// 110, 001, 101, 011, 111.
    #[inline(always)]
    fn corners(&self, base: usize) -> [f32; 8] {
        let (sy, sz) = (self.sy, self.sz);
        // One bounds check for the whole footprint.
        let s = &self.v[base..base + sz + sy + 2];
        [
            s[0],
            s[1],
            s[sy],
            s[sy + 1],
            s[sz],
            s[sz + 1],
            s[sz + sy],
            s[sz + sy + 1],
        ]
    }
}

/// Whether the footprint of coordinate `v` touches an axis of `n >= 2` voxels
/// (`-1 <= v <= n`); NaN does not.
#[inline(always)]
fn touches(v: f32, n: usize) -> bool {
    v >= -1.0 && v <= n as f32
}

/// Padded cell and fraction of a touching coordinate: the floor's cell, except that the exact
/// upper edge `n - 1` uses the cell below with fraction 1, as the generic `interior` does.
#[inline(always)]
fn cell(v: f32, n: usize) -> (usize, f32) {
    let (n, last) = (n as i32, (n - 1) as f32);
    // v >= 0 in the middle case, so truncation is the floor there. Integer selects rather
    // than branches, and one float-to-integer conversion.
    let i = (v.max(0.0) as i32).min(n - 2);
    let c = if v < 0.0 {
        0
    } else if v > last {
        n
    } else {
        i + 1
    };
    (c as usize, v - (c - 1) as f32)
}

/// Padded cell index and fractions of a touching sample.
#[inline(always)]
fn locate(g: &Geometry, p: &Padded, (x, y, z): (f32, f32, f32)) -> (usize, [f32; 3]) {
    let ((xi, fx), (yi, fy), (zi, fz)) = (cell(x, g.w), cell(y, g.h), cell(z, g.d));
    (zi * p.sz + yi * p.sy + xi, [fx, fy, fz])
}

/// theta's rows folded with the normalised-to-voxel scale: `voxel_r = row_r . (x, y, z, 1)`.
fn folded_rows(g: &Geometry, th: &[f32]) -> [[f32; 4]; 3] {
    let scale = [
        Geometry::half_extent::<f32>(g.w),
        Geometry::half_extent::<f32>(g.h),
        Geometry::half_extent::<f32>(g.d),
    ];
    let mut rows = [[0f32; 4]; 3];
    for (r, row) in rows.iter_mut().enumerate() {
        let s = scale[r];
        *row = [
            th[4 * r] * s,
            th[4 * r + 1] * s,
            th[4 * r + 2] * s,
            (th[4 * r + 3] + 1.0) * s,
        ];
    }
    rows
}

fn axis(n: usize) -> Vec<f32> {
    (0..n).map(|i| Geometry::norm::<f32>(i, n)).collect()
}

/// Whether the fast loops apply (every axis at least two voxels, a whole item).
pub(super) fn applies(g: &Geometry) -> bool {
    g.d >= 2 && g.h >= 2 && g.w >= 2
}

/// The samples of one ray along depth: voxel coordinates `b + r * zt` for each `zt`.
struct Ray<'a> {
    b: [f32; 3],
    r: [f32; 3],
    zs: &'a [f32],
}

impl Ray<'_> {
    #[inline(always)]
    fn at(&self, k: usize) -> (f32, f32, f32) {
        let zt = self.zs[k];
        (
            self.b[0] + self.r[0] * zt,
            self.b[1] + self.r[1] * zt,
            self.b[2] + self.r[2] * zt,
        )
    }

    #[inline(always)]
    fn touches(&self, g: &Geometry, k: usize) -> bool {
        let (x, y, z) = self.at(k);
        touches(x, g.w) && touches(y, g.h) && touches(z, g.d)
    }

    /// The run `lo..hi` of samples whose footprint touches the volume; the others read only
    /// outside corners and add 0. Each coordinate is monotone in `zt` (and rounding is
    /// monotone), so the touching samples of a ray are one run: only its two ends need the
    /// bounds tests, not every sample.
    fn run(&self, g: &Geometry) -> (usize, usize) {
        let n = self.zs.len();
        match (0..n).find(|&k| self.touches(g, k)) {
            Some(lo) => {
                let hi = (lo..n).rev().find(|&k| self.touches(g, k)).unwrap_or(lo);
                (lo, hi + 1)
            }
            None => (n, n),
        }
    }
}

/// Builds the ray of output pixel (`xt`, `yt`).
fn ray_of<'a>(rows: &[[f32; 4]; 3], zs: &'a [f32], xt: f32, yt: f32) -> Ray<'a> {
    let [rx, ry, rz] = rows;
    Ray {
        b: [
            rx[0] * xt + rx[1] * yt + rx[3],
            ry[0] * xt + ry[1] * yt + ry[3],
            rz[0] * xt + rz[1] * yt + rz[3],
        ],
        r: [rx[2], ry[2], rz[2]],
        zs,
    }
}

/// Pixels of a row sampled together: the arithmetic runs lane by lane on fixed-size arrays,
/// which the compiler vectorises; only the corner reads stay scalar.
const LANES: usize = 8;

/// The fractions (x, y, z) and the 8 corner values, lane by lane (one array per quantity, so
/// the arithmetic on them vectorises), of the samples at `zt` of rays that all touch the
/// volume there ([`gather_masked`], whose clamp leaves touching coordinates as they are).
#[inline(always)]
fn gather_lanes(
    p: &Padded,
    g: &Geometry,
    rays: &[Ray; LANES],
    zt: f32,
) -> ([[f32; LANES]; 3], [[f32; LANES]; 8]) {
    let (f, c, _) = gather_masked(p, g, rays, zt);
    (f, c)
}

/// Lane `l` of [`gather_lanes`]' output.
#[inline(always)]
fn lane(f: &[[f32; LANES]; 3], c: &[[f32; LANES]; 8], l: usize) -> ([f32; 3], [f32; 8]) {
    (
        [f[0][l], f[1][l], f[2][l]],
        [
            c[0][l], c[1][l], c[2][l], c[3][l], c[4][l], c[5][l], c[6][l], c[7][l],
        ],
    )
}

/// U of one item into `u` (H*W), from its volume `v` (D*H*W) and theta `th` (12); `buf` holds
/// the padded volume (reused by a caller that runs many items).
pub(super) fn forward_item(v: &[f32], th: &[f32], g: &Geometry, u: &mut [f32], buf: &mut Vec<f32>) {
    let p = Padded::new(v, g, buf);
    let rows = folded_rows(g, th);
    let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
    for (i, &yt) in ys.iter().enumerate() {
        let row = &mut u[i * g.w..(i + 1) * g.w];
        let mut j = 0;
        while j + LANES <= g.w {
            let rays: [Ray; LANES] = std::array::from_fn(|l| ray_of(&rows, &zs, xs[j + l], yt));
            row[j..j + LANES].copy_from_slice(&project_lanes(&p, g, &rays));
            j += LANES;
        }
        for (o, &xt) in row[j..].iter_mut().zip(&xs[j..]) {
            *o = project_ray(&p, g, &ray_of(&rows, &zs, xt, yt));
        }
    }
}

/// Value of sample `k` of a ray whose touching run is `run`.
#[inline(always)]
fn sample(p: &Padded, g: &Geometry, ray: &Ray, k: usize, run: (usize, usize)) -> f32 {
    if (run.0..run.1).contains(&k) {
        let (base, f) = locate(g, p, ray.at(k));
        lerp3(f, p.corners(base))
    } else {
        0.0
    }
}

/// The sum along one ray, in sample order (the generic code's order of summation).
fn project_ray(p: &Padded, g: &Geometry, ray: &Ray) -> f32 {
    let run = ray.run(g);
    (0..ray.zs.len()).fold(0f32, |acc, k| acc + sample(p, g, ray, k, run))
}

/// [`project_ray`] for `LANES` rays at once, with the same arithmetic in the same order per
/// ray. Every sample is computed lane-parallel, without a branch: a sample whose footprint
/// misses the volume is located at a clamped coordinate and its value multiplied by 0, which
/// adds exactly what the one-ray code adds (the padded corners are finite).
fn project_lanes(p: &Padded, g: &Geometry, rays: &[Ray; LANES]) -> [f32; LANES] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 is present (checked at run time).
        return unsafe { x86::project_lanes(p, g, rays) };
    }
    #[cfg(target_arch = "aarch64")]
    return neon::project_lanes(p, g, rays);
    #[allow(unreachable_code)]
    project_lanes_portable(p, g, rays)
}

/// [`project_lanes`] in portable code (what aarch64 and x86-64 without AVX2 run).
fn project_lanes_portable(p: &Padded, g: &Geometry, rays: &[Ray; LANES]) -> [f32; LANES] {
    let mut acc = [0f32; LANES];
    for &zt in rays[0].zs {
        let (f, c, m) = gather_masked(p, g, rays, zt);
        for (l, a) in acc.iter_mut().enumerate() {
            let (fl, cl) = lane(&f, &c, l);
            *a += if m[l] != 0.0 { lerp3(fl, cl) } else { 0.0 };
        }
    }
    acc
}

/// [`gather_lanes`] for rays that may miss the volume at `zt`: also the mask (1 where the
/// sample's footprint touches the volume, else 0, the sample then located at its coordinates
/// clamped into the padded volume).
#[inline(always)]
fn gather_masked(
    p: &Padded,
    g: &Geometry,
    rays: &[Ray; LANES],
    zt: f32,
) -> ([[f32; LANES]; 3], [[f32; LANES]; 8], [f32; LANES]) {
    let mut f = [[0f32; LANES]; 3];
    let mut m = [0f32; LANES];
    let mut base = [0usize; LANES];
    let (nw, nh, nd) = (g.w as f32, g.h as f32, g.d as f32);
    for l in 0..LANES {
        let ray = &rays[l];
        let (x, y, z) = (
            ray.b[0] + ray.r[0] * zt,
            ray.b[1] + ray.r[1] * zt,
            ray.b[2] + ray.r[2] * zt,
        );
        m[l] = if touches(x, g.w) && touches(y, g.h) && touches(z, g.d) {
            1.0
        } else {
            0.0
        };
        // max before min: NaN becomes -1 (and is masked).
        let at = (
            x.max(-1.0).min(nw),
            y.max(-1.0).min(nh),
            z.max(-1.0).min(nd),
        );
        let (b, [fx, fy, fz]) = locate(g, p, at);
        base[l] = b;
        f[0][l] = fx;
        f[1][l] = fy;
        f[2][l] = fz;
    }
    let mut c = [[0f32; LANES]; 8];
    for l in 0..LANES {
        let v = p.corners(base[l]);
        for n in 0..8 {
            c[n][l] = v[n];
        }
    }
    (f, c, m)
}

/// [`project_lanes`] with AVX2: the eight rays in one register each way and the corners read
/// by gathers. The same operations in the same order as the portable code (multiplies and
/// adds, no fused multiply-add), so the results are the same bits.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Geometry, Padded, Ray, LANES};
    use std::arch::x86_64::*;

    /// Padded cells and fractions of eight coordinates already clamped into `[-1, n]` (the
    /// portable `cell`).
    #[target_feature(enable = "avx2")]
    fn cells(v: __m256, n: usize) -> (__m256i, __m256) {
        let zero = _mm256_setzero_ps();
        let i = _mm256_min_epi32(
            _mm256_cvttps_epi32(_mm256_max_ps(v, zero)),
            _mm256_set1_epi32(n as i32 - 2),
        );
        let below = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LT_OQ>(v, zero));
        let above = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(
            v,
            _mm256_set1_ps((n - 1) as f32),
        ));
        let mid = _mm256_add_epi32(i, _mm256_set1_epi32(1));
        let c = _mm256_blendv_epi8(mid, _mm256_set1_epi32(n as i32), above);
        let c = _mm256_andnot_si256(below, c);
        let f = _mm256_sub_ps(
            v,
            _mm256_cvtepi32_ps(_mm256_sub_epi32(c, _mm256_set1_epi32(1))),
        );
        (c, f)
    }

    /// Whether `-1 <= v <= n` (false for NaN), and `v` clamped into that range.
    #[target_feature(enable = "avx2")]
    fn touch_clamp(v: __m256, n: usize) -> (__m256, __m256) {
        let (lo, hi) = (_mm256_set1_ps(-1.0), _mm256_set1_ps(n as f32));
        let t = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(v, lo),
            _mm256_cmp_ps::<_CMP_LE_OQ>(v, hi),
        );
        // max_ps returns its second operand for NaN: NaN becomes -1 (and is masked).
        (t, _mm256_min_ps(_mm256_max_ps(v, lo), hi))
    }

    #[target_feature(enable = "avx2")]
    fn lerp(a: __m256, b: __m256, f: __m256) -> __m256 {
        _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), f))
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn project_lanes(p: &Padded, g: &Geometry, rays: &[Ray; LANES]) -> [f32; LANES] {
        let mut lanes = [[0f32; LANES]; 6];
        for (l, r) in rays.iter().enumerate() {
            for a in 0..3 {
                lanes[a][l] = r.b[a];
                lanes[3 + a][l] = r.r[a];
            }
        }
        let mut v = [_mm256_setzero_ps(); 6];
        for (r, a) in v.iter_mut().zip(&lanes) {
            // SAFETY: an array of eight f32.
            *r = unsafe { _mm256_loadu_ps(a.as_ptr()) };
        }
        let [bx, by, bz, rx, ry, rz] = v;
        let (sy, sz) = (p.sy as i32, p.sz as i32);
        let mut acc = _mm256_setzero_ps();
        for &zt in rays[0].zs {
            let t = _mm256_set1_ps(zt);
            let x = _mm256_add_ps(bx, _mm256_mul_ps(rx, t));
            let y = _mm256_add_ps(by, _mm256_mul_ps(ry, t));
            let z = _mm256_add_ps(bz, _mm256_mul_ps(rz, t));
            let (mx, x) = touch_clamp(x, g.w);
            let (my, y) = touch_clamp(y, g.h);
            let (mz, z) = touch_clamp(z, g.d);
            let mask = _mm256_and_ps(_mm256_and_ps(mx, my), mz);
            let (xi, fx) = cells(x, g.w);
            let (yi, fy) = cells(y, g.h);
            let (zi, fz) = cells(z, g.d);
            let base = _mm256_add_epi32(
                _mm256_add_epi32(
                    _mm256_mullo_epi32(zi, _mm256_set1_epi32(sz)),
                    _mm256_mullo_epi32(yi, _mm256_set1_epi32(sy)),
                ),
                xi,
            );
            // Corners come in x-adjacent pairs: four 64-bit gathers of four lanes each way
            // (lanes 0, 1, 4, 5 and 2, 3, 6, 7, which the even / odd shuffles put back in
            // order) read half as many elements as eight 32-bit gathers.
            let lo = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(
                base,
                _mm256_setr_epi32(0, 1, 4, 5, 0, 0, 0, 0),
            ));
            let hi = _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(
                base,
                _mm256_setr_epi32(2, 3, 6, 7, 0, 0, 0, 0),
            ));
            let mut c = [_mm256_setzero_ps(); 8];
            for (pair, &off) in [0, sy, sz, sz + sy].iter().enumerate() {
                let off = _mm_set1_epi32(off);
                let ptr = p.v.as_ptr().cast::<f64>();
                // SAFETY: the clamped cells keep all eight corners inside the padded volume
                // `p.v` (cell <= n on an axis of n + 2 padded voxels); each gather reads the
                // corner at its index and the one after it, the pair's second corner.
                let (a, b) = unsafe {
                    (
                        _mm256_castpd_ps(_mm256_i32gather_pd::<4>(ptr, _mm_add_epi32(lo, off))),
                        _mm256_castpd_ps(_mm256_i32gather_pd::<4>(ptr, _mm_add_epi32(hi, off))),
                    )
                };
                c[2 * pair] = _mm256_shuffle_ps::<0b10_00_10_00>(a, b);
                c[2 * pair + 1] = _mm256_shuffle_ps::<0b11_01_11_01>(a, b);
            }
            let c00 = lerp(c[0], c[1], fx);
            let c10 = lerp(c[2], c[3], fx);
            let c01 = lerp(c[4], c[5], fx);
            let c11 = lerp(c[6], c[7], fx);
            let c0 = lerp(c00, c10, fy);
            let c1 = lerp(c01, c11, fy);
            acc = _mm256_add_ps(acc, _mm256_and_ps(lerp(c0, c1, fz), mask));
        }
        let mut out = [0f32; LANES];
        // SAFETY: an array of eight f32.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), acc) };
        out
    }
}

/// [`project_lanes`] with NEON (the aarch64 baseline): the coordinates, masks and cells of
/// four rays per register, the corners read lane by lane (NEON has no gather), the
/// interpolation four lanes at a time; the same operations in the same order as the portable
/// code (`maxnm` / `minnm` are Rust's `max` / `min`, multiplies and adds unfused), so the same
/// bits.
#[cfg(target_arch = "aarch64")]
mod neon {
    use super::{Geometry, Padded, Ray, LANES};
    use std::arch::aarch64::*;

    /// Padded cells and fractions of four coordinates already clamped into `[-1, n]`.
    fn cells(v: float32x4_t, n: usize) -> (int32x4_t, float32x4_t) {
        // SAFETY (all intrinsics here): NEON is part of the aarch64 baseline; register
        // arithmetic only.
        unsafe {
            let zero = vdupq_n_f32(0.0);
            let i = vminq_s32(
                vcvtq_s32_f32(vmaxnmq_f32(v, zero)),
                vdupq_n_s32(n as i32 - 2),
            );
            let below = vcltq_f32(v, zero);
            let above = vcgtq_f32(v, vdupq_n_f32((n - 1) as f32));
            let mid = vaddq_s32(i, vdupq_n_s32(1));
            let c = vbslq_s32(above, vdupq_n_s32(n as i32), mid);
            let c = vreinterpretq_s32_u32(vbicq_u32(vreinterpretq_u32_s32(c), below));
            let f = vsubq_f32(v, vcvtq_f32_s32(vsubq_s32(c, vdupq_n_s32(1))));
            (c, f)
        }
    }

    /// Whether `-1 <= v <= n` (false for NaN), and `v` clamped into that range (NaN to -1).
    fn touch_clamp(v: float32x4_t, n: usize) -> (uint32x4_t, float32x4_t) {
        // SAFETY: register arithmetic on the aarch64 baseline.
        unsafe {
            let (lo, hi) = (vdupq_n_f32(-1.0), vdupq_n_f32(n as f32));
            let t = vandq_u32(vcgeq_f32(v, lo), vcleq_f32(v, hi));
            (t, vminnmq_f32(vmaxnmq_f32(v, lo), hi))
        }
    }

    fn lerp(a: float32x4_t, b: float32x4_t, f: float32x4_t) -> float32x4_t {
        // SAFETY: register arithmetic on the aarch64 baseline.
        unsafe { vaddq_f32(a, vmulq_f32(vsubq_f32(b, a), f)) }
    }

    fn load(a: &[f32; 4]) -> float32x4_t {
        // SAFETY: an array of four f32.
        unsafe { vld1q_f32(a.as_ptr()) }
    }

    /// Four rays at a time, twice.
    pub(super) fn project_lanes(p: &Padded, g: &Geometry, rays: &[Ray; LANES]) -> [f32; LANES] {
        // The padded volume's shape, which bounds every corner read below: cells are clamped
        // into 0..=n on each axis of n + 2 padded voxels.
        assert!(
            p.sy >= g.w + 2 && p.sz >= (g.h + 2) * p.sy && p.v.len() >= (g.d + 2) * p.sz,
            "sampler: padded volume of {} for a {}x{}x{} item",
            p.v.len(),
            g.d,
            g.h,
            g.w
        );
        let mut out = [0f32; LANES];
        for (half, rays) in rays.chunks(4).enumerate() {
            let axis = |f: &dyn Fn(&Ray) -> f32| load(&std::array::from_fn(|l| f(&rays[l])));
            let (bx, by, bz) = (axis(&|r| r.b[0]), axis(&|r| r.b[1]), axis(&|r| r.b[2]));
            let (rx, ry, rz) = (axis(&|r| r.r[0]), axis(&|r| r.r[1]), axis(&|r| r.r[2]));
            // SAFETY: NEON is the aarch64 baseline. The stores write four values into arrays
            // of four (`ix`) and of eight at 0 or 4 (`out`). Each corner pair read is at a
            // padded cell whose indices are at most n on each axis (`cells`), plus at most
            // sz + sy, and reads two f32: the last is at most
            // (d + 1) sz + (h + 1) sy + w + 1 < (d + 2) sz <= p.v.len() (asserted above).
            unsafe {
                let mut acc = vdupq_n_f32(0.0);
                for &zt in rays[0].zs {
                    let t = vdupq_n_f32(zt);
                    let (mx, x) = touch_clamp(vaddq_f32(bx, vmulq_f32(rx, t)), g.w);
                    let (my, y) = touch_clamp(vaddq_f32(by, vmulq_f32(ry, t)), g.h);
                    let (mz, z) = touch_clamp(vaddq_f32(bz, vmulq_f32(rz, t)), g.d);
                    let mask = vandq_u32(vandq_u32(mx, my), mz);
                    let (xi, fx) = cells(x, g.w);
                    let (yi, fy) = cells(y, g.h);
                    let (zi, fz) = cells(z, g.d);
                    let base = vmlaq_s32(
                        vmlaq_s32(xi, yi, vdupq_n_s32(p.sy as i32)),
                        zi,
                        vdupq_n_s32(p.sz as i32),
                    );
                    let mut ix = [0i32; 4];
                    vst1q_s32(ix.as_mut_ptr(), base);
                    // The corners in x-adjacent pairs, one 64-bit load each: lanes 0 and 1
                    // side by side, then 2 and 3, and the even / odd unzip puts each corner's
                    // four lanes in one register.
                    let ptr = p.v.as_ptr();
                    let mut c = [vdupq_n_f32(0.0); 8];
                    for (pair, off) in [0, p.sy, p.sz, p.sz + p.sy].into_iter().enumerate() {
                        let at = |l: usize| ptr.add(ix[l] as usize + off);
                        let lo = vcombine_f32(vld1_f32(at(0)), vld1_f32(at(1)));
                        let hi = vcombine_f32(vld1_f32(at(2)), vld1_f32(at(3)));
                        c[2 * pair] = vuzp1q_f32(lo, hi);
                        c[2 * pair + 1] = vuzp2q_f32(lo, hi);
                    }
                    let c00 = lerp(c[0], c[1], fx);
                    let c10 = lerp(c[2], c[3], fx);
                    let c01 = lerp(c[4], c[5], fx);
                    let c11 = lerp(c[6], c[7], fx);
                    let c0 = lerp(c00, c10, fy);
                    let c1 = lerp(c01, c11, fy);
                    let v = lerp(c0, c1, fz);
                    acc = vaddq_f32(
                        acc,
                        vreinterpretq_f32_u32(vandq_u32(vreinterpretq_u32_f32(v), mask)),
                    );
                }
                vst1q_f32(out[4 * half..].as_mut_ptr(), acc);
            }
        }
        out
    }
}

/// dU/d(voxel coordinates) of sample `k` of a ray whose touching run is `run`.
#[inline(always)]
fn sample_grad(p: &Padded, g: &Geometry, ray: &Ray, k: usize, run: (usize, usize)) -> [f32; 3] {
    if (run.0..run.1).contains(&k) {
        let (base, f) = locate(g, p, ray.at(k));
        lerp3_grad(f, p.corners(base))
    } else {
        [0.0; 3]
    }
}

/// Per ray: sum_k dcoord_k and sum_k dcoord_k * z_k, in sample order.
fn ray_grads(p: &Padded, g: &Geometry, ray: &Ray) -> ([f32; 3], [f32; 3]) {
    let run = ray.run(g);
    let mut d_sum = [0f32; 3];
    let mut dz_sum = [0f32; 3];
    for (k, &zt) in ray.zs.iter().enumerate() {
        let dc = sample_grad(p, g, ray, k, run);
        for r in 0..3 {
            d_sum[r] += dc[r];
            dz_sum[r] += dc[r] * zt;
        }
    }
    (d_sum, dz_sum)
}

/// [`ray_grads`] for `LANES` rays at once, with the same arithmetic in the same order per ray.
fn ray_grads_lanes(p: &Padded, g: &Geometry, rays: &[Ray; LANES]) -> [([f32; 3], [f32; 3]); LANES] {
    let runs: [(usize, usize); LANES] = std::array::from_fn(|l| rays[l].run(g));
    let lo = runs.iter().map(|r| r.0).max().unwrap_or(0);
    let hi = runs.iter().map(|r| r.1).min().unwrap_or(0);
    let mut d_sum = [[0f32; 3]; LANES];
    let mut dz_sum = [[0f32; 3]; LANES];
    for (k, &zt) in rays[0].zs.iter().enumerate() {
        let dc: [[f32; 3]; LANES] = if k < lo || k >= hi {
            std::array::from_fn(|l| sample_grad(p, g, &rays[l], k, runs[l]))
        } else {
            let (f, c) = gather_lanes(p, g, rays, zt);
            std::array::from_fn(|l| {
                let (fl, cl) = lane(&f, &c, l);
                lerp3_grad(fl, cl)
            })
        };
        for l in 0..LANES {
            for r in 0..3 {
                d_sum[l][r] += dc[l][r];
                dz_sum[l][r] += dc[l][r] * zt;
            }
        }
    }
    std::array::from_fn(|l| (d_sum[l], dz_sum[l]))
}

/// theta's gradient (12) of one item whose volume is data, given dL/dU `gu` (H*W).
pub(super) fn theta_grad_item(v: &[f32], th: &[f32], gu: &[f32], g: &Geometry, gt: &mut [f32]) {
    let mut buf = Vec::new();
    let p = Padded::new(v, g, &mut buf);
    let rows = folded_rows(g, th);
    let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
    // sum over samples of up * dvoxel_r/dtheta_rc: dvoxel_r = scale_r * t_c.
    let mut acc = [[0f32; 4]; 3];
    let mut add = |up, xt, yt, sums| accumulate(&mut acc, up, xt, yt, sums);
    for (i, &yt) in ys.iter().enumerate() {
        let row = &gu[i * g.w..(i + 1) * g.w];
        let mut j = 0;
        while j + LANES <= g.w {
            let ups = &row[j..j + LANES];
            if ups.iter().any(|&up| up != 0.0) {
                let rays: [Ray; LANES] = std::array::from_fn(|l| ray_of(&rows, &zs, xs[j + l], yt));
                let sums = ray_grads_lanes(&p, g, &rays);
                // Pixels in order, skipping dL/dU = 0 as the one-ray code does.
                for (l, &up) in ups.iter().enumerate() {
                    if up != 0.0 {
                        add(up, xs[j + l], yt, sums[l]);
                    }
                }
            }
            j += LANES;
        }
        for (&up, &xt) in row[j..].iter().zip(&xs[j..]) {
            if up != 0.0 {
                add(up, xt, yt, ray_grads(&p, g, &ray_of(&rows, &zs, xt, yt)));
            }
        }
    }
    gt.copy_from_slice(&unfold(g, &acc));
}

/// Adds one pixel's ray sums (`sum_k dcoord_k`, `sum_k dcoord_k z_k`), weighted by its dL/dU
/// `up`, to the per-row sums of theta's gradient: `dvoxel_r/dtheta_rc = scale_r t_c`.
fn accumulate(
    acc: &mut [[f32; 4]; 3],
    up: f32,
    xt: f32,
    yt: f32,
    (d_sum, dz_sum): ([f32; 3], [f32; 3]),
) {
    for r in 0..3 {
        let s = up * d_sum[r];
        acc[r][0] += s * xt;
        acc[r][1] += s * yt;
        acc[r][2] += up * dz_sum[r];
        acc[r][3] += s;
    }
}

/// theta's gradient from the sums over samples in voxel units: each row times its axis'
/// normalised-to-voxel scale (the chain rule through [`folded_rows`]).
fn unfold(g: &Geometry, acc: &[[f32; 4]; 3]) -> [f32; 12] {
    let scale = [
        Geometry::half_extent::<f32>(g.w),
        Geometry::half_extent::<f32>(g.h),
        Geometry::half_extent::<f32>(g.d),
    ];
    std::array::from_fn(|i| acc[i / 4][i % 4] * scale[i / 4])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume(g: &Geometry) -> Vec<f32> {
        (0..g.voxels())
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
            .collect()
    }

    const THETAS: [[f32; 12]; 3] = [
        [1.0, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0.],
        [
            0.9, 0.2, -0.1, 0.05, -0.15, 1.1, 0.1, -0.2, 0.1, 0.05, 0.8, 0.1,
        ],
        [
            1.3, -0.4, 0.3, 0.6, 0.2, 0.7, -0.3, 0.4, -0.2, 0.3, 1.2, -0.5,
        ],
    ];

    /// The lane-parallel rows give exactly the one-ray-at-a-time sums, for rays wholly inside,
    /// partly outside and outside the volume.
    #[test]
    fn lanes_equal_single_rays_bit_for_bit() {
        let g = Geometry { d: 8, h: 9, w: 19 };
        let v = volume(&g);
        let mut buf = Vec::new();
        let p = Padded::new(&v, &g, &mut buf);
        for th in THETAS {
            let mut u = vec![0f32; g.h * g.w];
            forward_item(&v, &th, &g, &mut u, &mut Vec::new());
            let rows = folded_rows(&g, &th);
            let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
            for (i, &yt) in ys.iter().enumerate() {
                for (j, &xt) in xs.iter().enumerate() {
                    let one = project_ray(&p, &g, &ray_of(&rows, &zs, xt, yt));
                    assert_eq!(u[i * g.w + j].to_bits(), one.to_bits(), "pixel ({i}, {j})");
                }
            }
        }
    }

    /// The portable lanes (aarch64, x86-64 without AVX2) give the same bits as the lanes this
    /// machine dispatches to, including rays that leave the volume and NaN coordinates.
    #[test]
    fn portable_lanes_equal_the_dispatched_lanes() {
        let g = Geometry { d: 8, h: 9, w: 19 };
        let v = volume(&g);
        let mut buf = Vec::new();
        let p = Padded::new(&v, &g, &mut buf);
        let zs = axis(g.d);
        let mut nan = THETAS[1];
        nan[5] = f32::NAN;
        for th in THETAS.iter().chain([&nan]) {
            let rows = folded_rows(&g, th);
            for yt in [-1.0f32, -0.3, 0.0, 0.55, 1.0] {
                let rays: [Ray; LANES] =
                    std::array::from_fn(|l| ray_of(&rows, &zs, l as f32 * 0.31 - 1.2, yt));
                let a = project_lanes(&p, &g, &rays).map(f32::to_bits);
                let b = project_lanes_portable(&p, &g, &rays).map(f32::to_bits);
                assert_eq!(a, b, "theta {th:?}, y {yt}");
            }
        }
    }

    /// The padded volume's samples are the generic corner-weight sums (outside corners read
    /// 0), bit for bit inside and to rounding at the edge, and wholly outside samples add 0.
    #[test]
    fn padded_samples_are_the_generic_corner_sums() {
        let g = Geometry { d: 5, h: 6, w: 7 };
        let v = volume(&g);
        let mut buf = Vec::new();
        let p = Padded::new(&v, &g, &mut buf);
        let (mut edge, mut inside) = (0, 0);
        for n in 0..4000 {
            // Coordinates from -1.5 to n + 0.5 on each axis, lattice points included.
            let t = |m: usize, s: usize| ((n * s) % 40) as f32 / 40.0 * (m as f32 + 2.0) - 1.5;
            let (x, y, z) = (t(g.w, 7), t(g.h, 11), t(g.d, 13));
            let c = super::super::corners(&g, x, y, z);
            let mut expect = 0f32;
            for k in 0..8 {
                if let Some(ix) = c.idx[k] {
                    expect += v[ix] * c.w[k];
                }
            }
            let touching = touches(x, g.w) && touches(y, g.h) && touches(z, g.d);
            let got = if touching {
                let (base, f) = locate(&g, &p, (x, y, z));
                lerp3(f, p.corners(base))
            } else {
                0.0
            };
            let interior = super::super::interior(&g, x, y, z).is_some();
            if interior {
                inside += 1;
                let (b, fx, fy, fz) = super::super::interior(&g, x, y, z).unwrap();
                let want = lerp3([fx, fy, fz], super::super::corner_values(&v, &g, b));
                assert_eq!(got.to_bits(), want.to_bits(), "({x}, {y}, {z})");
            } else {
                edge += 1;
            }
            assert!(
                (got - expect).abs() <= 1e-6,
                "({x}, {y}, {z}): {got} vs {expect}"
            );
        }
        assert!(
            edge > 1000 && inside > 500,
            "{edge} edge and {inside} interior samples"
        );
    }

    /// The lane-parallel gradient equals the one-pixel-at-a-time loop bit for bit.
    #[test]
    fn lane_gradients_equal_single_rays_bit_for_bit() {
        let g = Geometry { d: 8, h: 9, w: 19 };
        let v = volume(&g);
        let mut buf = Vec::new();
        let p = Padded::new(&v, &g, &mut buf);
        let gu: Vec<f32> = (0..g.h * g.w)
            .map(|i| {
                if i % 5 == 0 {
                    0.0
                } else {
                    ((i * 31) % 17) as f32 / 8.0 - 1.0
                }
            })
            .collect();
        for th in THETAS {
            let mut gt = [0f32; 12];
            theta_grad_item(&v, &th, &gu, &g, &mut gt);
            // The same sums one pixel at a time.
            let rows = folded_rows(&g, &th);
            let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
            let mut acc = [[0f32; 4]; 3];
            for (i, &yt) in ys.iter().enumerate() {
                for (j, &xt) in xs.iter().enumerate() {
                    let up = gu[i * g.w + j];
                    if up == 0.0 {
                        continue;
                    }
                    let sums = ray_grads(&p, &g, &ray_of(&rows, &zs, xt, yt));
                    accumulate(&mut acc, up, xt, yt, sums);
                }
            }
            let want = unfold(&g, &acc);
            assert_eq!(gt.map(f32::to_bits), want.map(f32::to_bits));
        }
    }
}
