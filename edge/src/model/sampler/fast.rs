//! The f32 inner loops of the sampler: the forward projection and theta's gradient, which
//! together are about half of a training step and a quarter of inference.
//!
//! Same arithmetic, in the same order, as the generic code in the parent module (which stays
//! as the f64 oracle and handles the samples near the volume's edge), with what the generic
//! `Float` version cannot do cheaply: floors by integer casts, bounds tests only at the two
//! ends of each ray's interior run, theta's gradient accumulated in registers, and rays taken
//! eight pixels at a time so the interpolation runs lane-parallel (`tools bench model`: 0.84x
//! the time per frame of the one-ray loops at T = 10). The tests check the lanes bit for bit
//! against single rays and both against the generic code.

use super::{corner_values, corners, Geometry};

/// Whether coordinate `v` has the whole trilinear footprint inside an axis of `n >= 2` voxels
/// (`0 <= v <= n - 1`); NaN is outside.
#[inline(always)]
fn inside(v: f32, n: usize) -> bool {
    v >= 0.0 && v <= (n - 1) as f32
}

/// Voxel cell and fraction of an [`inside`] coordinate; the exact upper edge uses the cell
/// below with fraction 1, as the generic `interior` does.
#[inline(always)]
fn cell(v: f32, n: usize) -> (usize, f32) {
    // v >= 0, so truncation is the floor.
    let i = (v as usize).min(n - 2);
    (i, v - i as f32)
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
    fn interior(&self, g: &Geometry, k: usize) -> bool {
        let (x, y, z) = self.at(k);
        inside(x, g.w) && inside(y, g.h) && inside(z, g.d)
    }

    /// The run `lo..hi` of samples whose footprint is wholly inside the volume. Each coordinate
    /// is monotone in `zt` (and rounding is monotone), so the interior samples of a ray are
    /// one run: only its two ends need the bounds tests, not every sample.
    fn interior_run(&self, g: &Geometry) -> (usize, usize) {
        let n = self.zs.len();
        match (0..n).find(|&k| self.interior(g, k)) {
            Some(lo) => {
                let hi = (lo..n).rev().find(|&k| self.interior(g, k)).unwrap_or(lo);
                (lo, hi + 1)
            }
            None => (n, n),
        }
    }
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

/// Pixels of a row sampled together: the interior samples' arithmetic runs lane by lane on
/// fixed-size arrays, which the compiler vectorises; only the corner reads stay scalar.
const LANES: usize = 8;

/// U of one item into `u` (H*W), from its volume `v` (D*H*W) and theta `th` (12).
pub(super) fn forward_item(v: &[f32], th: &[f32], g: &Geometry, u: &mut [f32]) {
    let [rx, ry, rz] = folded_rows(g, th);
    let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
    let r = [rx[2], ry[2], rz[2]];
    let ray = |xt: f32, yt: f32| Ray {
        b: [
            rx[0] * xt + rx[1] * yt + rx[3],
            ry[0] * xt + ry[1] * yt + ry[3],
            rz[0] * xt + rz[1] * yt + rz[3],
        ],
        r,
        zs: &zs,
    };
    for (i, &yt) in ys.iter().enumerate() {
        let row = &mut u[i * g.w..(i + 1) * g.w];
        let mut j = 0;
        while j + LANES <= g.w {
            let rays: [Ray; LANES] = std::array::from_fn(|l| ray(xs[j + l], yt));
            row[j..j + LANES].copy_from_slice(&project_lanes(v, g, &rays));
            j += LANES;
        }
        for (o, &xt) in row[j..].iter_mut().zip(&xs[j..]) {
            *o = project_ray(v, g, &ray(xt, yt));
        }
    }
}

/// Trilinear value of an interior sample.
#[inline(always)]
fn interior_sample(v: &[f32], g: &Geometry, (x, y, z): (f32, f32, f32)) -> f32 {
    let ((xi, fx), (yi, fy), (zi, fz)) = (cell(x, g.w), cell(y, g.h), cell(z, g.d));
    let c = corner_values(v, g, (zi * g.h + yi) * g.w + xi);
    let c00 = c[0] + (c[1] - c[0]) * fx;
    let c10 = c[2] + (c[3] - c[2]) * fx;
    let c01 = c[4] + (c[5] - c[4]) * fx;
    let c11 = c[6] + (c[7] - c[6]) * fx;
    let c0 = c00 + (c10 - c00) * fy;
    let c1 = c01 + (c11 - c01) * fy;
    c0 + (c1 - c0) * fz
}

/// The sum along one ray, in sample order (the generic code's order of summation).
fn project_ray(v: &[f32], g: &Geometry, ray: &Ray) -> f32 {
    let (lo, hi) = ray.interior_run(g);
    let mut acc = 0f32;
    for k in 0..ray.zs.len() {
        acc += if (lo..hi).contains(&k) {
            interior_sample(v, g, ray.at(k))
        } else {
            edge_sample(v, g, ray.at(k))
        };
    }
    acc
}

/// [`project_ray`] for `LANES` rays at once, with the same arithmetic in the same order per
/// ray: the samples interior on every ray go lane-parallel, the rest one by one.
fn project_lanes(v: &[f32], g: &Geometry, rays: &[Ray; LANES]) -> [f32; LANES] {
    let runs: [(usize, usize); LANES] = std::array::from_fn(|l| rays[l].interior_run(g));
    let lo = runs.iter().map(|r| r.0).max().unwrap_or(0);
    let hi = runs.iter().map(|r| r.1).min().unwrap_or(0);
    let mut acc = [0f32; LANES];
    for (k, &zt) in rays[0].zs.iter().enumerate() {
        if k < lo || k >= hi {
            for (l, a) in acc.iter_mut().enumerate() {
                *a += if (runs[l].0..runs[l].1).contains(&k) {
                    interior_sample(v, g, rays[l].at(k))
                } else {
                    edge_sample(v, g, rays[l].at(k))
                };
            }
            continue;
        }
        let (f, c) = gather_lanes(v, g, rays, zt);
        for l in 0..LANES {
            let (fx, fy, fz) = (f[0][l], f[1][l], f[2][l]);
            let c00 = c[0][l] + (c[1][l] - c[0][l]) * fx;
            let c10 = c[2][l] + (c[3][l] - c[2][l]) * fx;
            let c01 = c[4][l] + (c[5][l] - c[4][l]) * fx;
            let c11 = c[6][l] + (c[7][l] - c[6][l]) * fx;
            let c0 = c00 + (c10 - c00) * fy;
            let c1 = c01 + (c11 - c01) * fy;
            acc[l] += c0 + (c1 - c0) * fz;
        }
    }
    acc
}

/// The fractions (x, y, z) and the 8 corner values, lane by lane, of the samples at `zt` of
/// rays that are all interior there.
#[inline(always)]
fn gather_lanes(
    v: &[f32],
    g: &Geometry,
    rays: &[Ray; LANES],
    zt: f32,
) -> ([[f32; LANES]; 3], [[f32; LANES]; 8]) {
    let (sy, sz) = (g.w, g.h * g.w);
    let mut f = [[0f32; LANES]; 3];
    let mut base = [0usize; LANES];
    for l in 0..LANES {
        let ray = &rays[l];
        let (x, y, z) = (
            ray.b[0] + ray.r[0] * zt,
            ray.b[1] + ray.r[1] * zt,
            ray.b[2] + ray.r[2] * zt,
        );
        let ((xi, fx), (yi, fy), (zi, fz)) = (cell(x, g.w), cell(y, g.h), cell(z, g.d));
        base[l] = (zi * g.h + yi) * g.w + xi;
        f[0][l] = fx;
        f[1][l] = fy;
        f[2][l] = fz;
    }
    let mut c = [[0f32; LANES]; 8];
    for l in 0..LANES {
        // One bounds check for the whole footprint.
        let s = &v[base[l]..base[l] + sz + sy + 2];
        c[0][l] = s[0];
        c[1][l] = s[1];
        c[2][l] = s[sy];
        c[3][l] = s[sy + 1];
        c[4][l] = s[sz];
        c[5][l] = s[sz + 1];
        c[6][l] = s[sz + sy];
        c[7][l] = s[sz + sy + 1];
    }
    (f, c)
}

/// A sample whose footprint is partly (or wholly) outside the volume: outside corners read 0.
fn edge_sample(v: &[f32], g: &Geometry, (x, y, z): (f32, f32, f32)) -> f32 {
    let c = corners(g, x, y, z);
    let mut s = 0f32;
    for n in 0..8 {
        if let Some(ix) = c.idx[n] {
            s += v[ix] * c.w[n];
        }
    }
    s
}

/// dU/d(voxel coordinates) of a sample whose footprint is partly outside the volume.
fn edge_sample_grad(v: &[f32], g: &Geometry, (x, y, z): (f32, f32, f32)) -> [f32; 3] {
    let c = corners(g, x, y, z);
    let mut dc = [0f32; 3];
    for n in 0..8 {
        if let Some(ix) = c.idx[n] {
            for (d, w) in dc.iter_mut().zip(c.dw[n]) {
                *d += v[ix] * w;
            }
        }
    }
    dc
}

/// theta's gradient (12) of one item whose volume is data, given dL/dU `gu` (H*W).
pub(super) fn theta_grad_item(v: &[f32], th: &[f32], gu: &[f32], g: &Geometry, gt: &mut [f32]) {
    let [rx, ry, rz] = folded_rows(g, th);
    let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
    let r = [rx[2], ry[2], rz[2]];
    let ray = |xt: f32, yt: f32| Ray {
        b: [
            rx[0] * xt + rx[1] * yt + rx[3],
            ry[0] * xt + ry[1] * yt + ry[3],
            rz[0] * xt + rz[1] * yt + rz[3],
        ],
        r,
        zs: &zs,
    };
    // sum over samples of up * dvoxel_r/dtheta_rc: dvoxel_r = scale_r * t_c.
    let mut acc = [[0f32; 4]; 3];
    let mut add = |up: f32, xt: f32, yt: f32, (d_sum, dz_sum): ([f32; 3], [f32; 3])| {
        for r in 0..3 {
            let s = up * d_sum[r];
            acc[r][0] += s * xt;
            acc[r][1] += s * yt;
            acc[r][2] += up * dz_sum[r];
            acc[r][3] += s;
        }
    };
    for (i, &yt) in ys.iter().enumerate() {
        let row = &gu[i * g.w..(i + 1) * g.w];
        let mut j = 0;
        while j + LANES <= g.w {
            let ups = &row[j..j + LANES];
            if ups.iter().any(|&up| up != 0.0) {
                let rays: [Ray; LANES] = std::array::from_fn(|l| ray(xs[j + l], yt));
                let sums = ray_grads_lanes(v, g, &rays);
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
                add(up, xt, yt, ray_grads(v, g, &ray(xt, yt)));
            }
        }
    }
    let scale = [
        Geometry::half_extent::<f32>(g.w),
        Geometry::half_extent::<f32>(g.h),
        Geometry::half_extent::<f32>(g.d),
    ];
    for r in 0..3 {
        for c in 0..4 {
            gt[4 * r + c] = acc[r][c] * scale[r];
        }
    }
}

/// dU/d(voxel coordinates) of an interior sample, from its fractions and corner values.
#[inline(always)]
fn interior_grad((fx, fy, fz): (f32, f32, f32), c: [f32; 8]) -> [f32; 3] {
    let (gx, gy, gz) = (1.0 - fx, 1.0 - fy, 1.0 - fz);
    [
        gz * (gy * (c[1] - c[0]) + fy * (c[3] - c[2]))
            + fz * (gy * (c[5] - c[4]) + fy * (c[7] - c[6])),
        gz * (gx * (c[2] - c[0]) + fx * (c[3] - c[1]))
            + fz * (gx * (c[6] - c[4]) + fx * (c[7] - c[5])),
        gy * (gx * (c[4] - c[0]) + fx * (c[5] - c[1]))
            + fy * (gx * (c[6] - c[2]) + fx * (c[7] - c[3])),
    ]
}

/// dU/d(voxel coordinates) of any sample of a ray.
#[inline(always)]
fn sample_grad(v: &[f32], g: &Geometry, ray: &Ray, k: usize, run: (usize, usize)) -> [f32; 3] {
    let (x, y, z) = ray.at(k);
    if (run.0..run.1).contains(&k) {
        let ((xi, fx), (yi, fy), (zi, fz)) = (cell(x, g.w), cell(y, g.h), cell(z, g.d));
        interior_grad(
            (fx, fy, fz),
            corner_values(v, g, (zi * g.h + yi) * g.w + xi),
        )
    } else {
        edge_sample_grad(v, g, (x, y, z))
    }
}

/// Per ray: sum_k dcoord_k and sum_k dcoord_k * z_k, in sample order.
fn ray_grads(v: &[f32], g: &Geometry, ray: &Ray) -> ([f32; 3], [f32; 3]) {
    let run = ray.interior_run(g);
    let mut d_sum = [0f32; 3];
    let mut dz_sum = [0f32; 3];
    for (k, &zt) in ray.zs.iter().enumerate() {
        let dc = sample_grad(v, g, ray, k, run);
        for r in 0..3 {
            d_sum[r] += dc[r];
            dz_sum[r] += dc[r] * zt;
        }
    }
    (d_sum, dz_sum)
}

/// [`ray_grads`] for `LANES` rays at once, with the same arithmetic in the same order per ray.
fn ray_grads_lanes(v: &[f32], g: &Geometry, rays: &[Ray; LANES]) -> [([f32; 3], [f32; 3]); LANES] {
    let runs: [(usize, usize); LANES] = std::array::from_fn(|l| rays[l].interior_run(g));
    let lo = runs.iter().map(|r| r.0).max().unwrap_or(0);
    let hi = runs.iter().map(|r| r.1).min().unwrap_or(0);
    let mut d_sum = [[0f32; LANES]; 3];
    let mut dz_sum = [[0f32; LANES]; 3];
    for (k, &zt) in rays[0].zs.iter().enumerate() {
        let mut dc = [[0f32; LANES]; 3];
        if k < lo || k >= hi {
            for l in 0..LANES {
                let d = sample_grad(v, g, &rays[l], k, runs[l]);
                for r in 0..3 {
                    dc[r][l] = d[r];
                }
            }
        } else {
            let (f, c) = gather_lanes(v, g, rays, zt);
            for l in 0..LANES {
                let d = interior_grad(
                    (f[0][l], f[1][l], f[2][l]),
                    std::array::from_fn(|n| c[n][l]),
                );
                for r in 0..3 {
                    dc[r][l] = d[r];
                }
            }
        }
        for r in 0..3 {
            for l in 0..LANES {
                d_sum[r][l] += dc[r][l];
                dz_sum[r][l] += dc[r][l] * zt;
            }
        }
    }
    std::array::from_fn(|l| {
        (
            std::array::from_fn(|r| d_sum[r][l]),
            std::array::from_fn(|r| dz_sum[r][l]),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lane-parallel rows give exactly the one-ray-at-a-time sums, for rays wholly inside,
    /// partly outside and outside the volume.
    #[test]
    fn lanes_equal_single_rays_bit_for_bit() {
        let g = Geometry { d: 8, h: 9, w: 19 };
        let v: Vec<f32> = (0..g.voxels())
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
            .collect();
        for th in [
            [1.0f32, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0.],
            [
                0.9, 0.2, -0.1, 0.05, -0.15, 1.1, 0.1, -0.2, 0.1, 0.05, 0.8, 0.1,
            ],
            [
                1.3, -0.4, 0.3, 0.6, 0.2, 0.7, -0.3, 0.4, -0.2, 0.3, 1.2, -0.5,
            ],
        ] {
            let mut u = vec![0f32; g.h * g.w];
            forward_item(&v, &th, &g, &mut u);
            let [rx, ry, rz] = folded_rows(&g, &th);
            let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
            for (i, &yt) in ys.iter().enumerate() {
                for (j, &xt) in xs.iter().enumerate() {
                    let ray = Ray {
                        b: [
                            rx[0] * xt + rx[1] * yt + rx[3],
                            ry[0] * xt + ry[1] * yt + ry[3],
                            rz[0] * xt + rz[1] * yt + rz[3],
                        ],
                        r: [rx[2], ry[2], rz[2]],
                        zs: &zs,
                    };
                    let one = project_ray(&v, &g, &ray);
                    assert_eq!(u[i * g.w + j].to_bits(), one.to_bits(), "pixel ({i}, {j})");
                }
            }
        }
    }

    /// The lane-parallel gradient equals the one-pixel-at-a-time loop bit for bit.
    #[test]
    fn lane_gradients_equal_single_rays_bit_for_bit() {
        let g = Geometry { d: 8, h: 9, w: 19 };
        let v: Vec<f32> = (0..g.voxels())
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
            .collect();
        let gu: Vec<f32> = (0..g.h * g.w)
            .map(|i| {
                if i % 5 == 0 {
                    0.0
                } else {
                    ((i * 31) % 17) as f32 / 8.0 - 1.0
                }
            })
            .collect();
        let th = [
            0.9f32, 0.2, -0.1, 0.05, -0.15, 1.1, 0.1, -0.2, 0.1, 0.05, 0.8, 0.1,
        ];
        let mut gt = [0f32; 12];
        theta_grad_item(&v, &th, &gu, &g, &mut gt);
        // The same sums one pixel at a time.
        let [rx, ry, rz] = folded_rows(&g, &th);
        let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
        let mut acc = [[0f32; 4]; 3];
        for (i, &yt) in ys.iter().enumerate() {
            for (j, &xt) in xs.iter().enumerate() {
                let up = gu[i * g.w + j];
                if up == 0.0 {
                    continue;
                }
                let ray = Ray {
                    b: [
                        rx[0] * xt + rx[1] * yt + rx[3],
                        ry[0] * xt + ry[1] * yt + ry[3],
                        rz[0] * xt + rz[1] * yt + rz[3],
                    ],
                    r: [rx[2], ry[2], rz[2]],
                    zs: &zs,
                };
                let (d_sum, dz_sum) = ray_grads(&v, &g, &ray);
                for r in 0..3 {
                    let s = up * d_sum[r];
                    acc[r][0] += s * xt;
                    acc[r][1] += s * yt;
                    acc[r][2] += up * dz_sum[r];
                    acc[r][3] += s;
                }
            }
        }
        let scale = [
            Geometry::half_extent::<f32>(g.w),
            Geometry::half_extent::<f32>(g.h),
            Geometry::half_extent::<f32>(g.d),
        ];
        for r in 0..3 {
            for c in 0..4 {
                assert_eq!(gt[4 * r + c].to_bits(), (acc[r][c] * scale[r]).to_bits());
            }
        }
    }
}
