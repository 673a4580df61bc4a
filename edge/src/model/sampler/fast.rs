//! The f32 inner loops of the sampler: the forward projection and theta's gradient, which
//! together are about half of a training step and a fifth of inference.
//!
//! Same arithmetic as the generic code in the parent module (which stays as the f64 oracle
//! and handles the samples near the volume's edge), with what the generic `Float` version
//! cannot do cheaply: floors by integer casts, the depth loop's per-pixel terms hoisted, and
//! theta's gradient accumulated in registers. The tests check it against the generic code.

use super::{corner_values, corners, Geometry};

/// Voxel cell and fraction of coordinate `v` along an axis of `n >= 2` voxels when the whole
/// trilinear footprint is inside (`0 <= v <= n - 1`); the exact upper edge uses the cell below
/// with fraction 1, as the generic `interior` does. NaN is outside.
#[inline(always)]
fn cell(v: f32, n: usize) -> Option<(usize, f32)> {
    let last = (n - 1) as f32;
    if !(v >= 0.0 && v <= last) {
        return None;
    }
    // v >= 0, so truncation is the floor.
    let i = (v as usize).min(n - 2);
    Some((i, v - i as f32))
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

/// U of one item into `u` (H*W), from its volume `v` (D*H*W) and theta `th` (12).
pub(super) fn forward_item(v: &[f32], th: &[f32], g: &Geometry, u: &mut [f32]) {
    let [rx, ry, rz] = folded_rows(g, th);
    let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
    for (i, &yt) in ys.iter().enumerate() {
        for (j, &xt) in xs.iter().enumerate() {
            let bx = rx[0] * xt + rx[1] * yt + rx[3];
            let by = ry[0] * xt + ry[1] * yt + ry[3];
            let bz = rz[0] * xt + rz[1] * yt + rz[3];
            let mut acc = 0f32;
            for &zt in &zs {
                let (x, y, z) = (bx + rx[2] * zt, by + ry[2] * zt, bz + rz[2] * zt);
                match (cell(x, g.w), cell(y, g.h), cell(z, g.d)) {
                    (Some((xi, fx)), Some((yi, fy)), Some((zi, fz))) => {
                        let base = (zi * g.h + yi) * g.w + xi;
                        let c = corner_values(v, g, base);
                        let c00 = c[0] + (c[1] - c[0]) * fx;
                        let c10 = c[2] + (c[3] - c[2]) * fx;
                        let c01 = c[4] + (c[5] - c[4]) * fx;
                        let c11 = c[6] + (c[7] - c[6]) * fx;
                        let c0 = c00 + (c10 - c00) * fy;
                        let c1 = c01 + (c11 - c01) * fy;
                        acc += c0 + (c1 - c0) * fz;
                    }
                    _ => {
                        let c = corners(g, x, y, z);
                        let mut s = 0f32;
                        for n in 0..8 {
                            if let Some(ix) = c.idx[n] {
                                s += v[ix] * c.w[n];
                            }
                        }
                        acc += s;
                    }
                }
            }
            u[i * g.w + j] = acc;
        }
    }
}

/// theta's gradient (12) of one item whose volume is data, given dL/dU `gu` (H*W).
pub(super) fn theta_grad_item(v: &[f32], th: &[f32], gu: &[f32], g: &Geometry, gt: &mut [f32]) {
    let [rx, ry, rz] = folded_rows(g, th);
    let (xs, ys, zs) = (axis(g.w), axis(g.h), axis(g.d));
    // sum over samples of up * dvoxel_r/dtheta_rc: dvoxel_r = scale_r * t_c.
    let mut acc = [[0f32; 4]; 3];
    for (i, &yt) in ys.iter().enumerate() {
        for (j, &xt) in xs.iter().enumerate() {
            let up = gu[i * g.w + j];
            if up == 0.0 {
                continue;
            }
            let bx = rx[0] * xt + rx[1] * yt + rx[3];
            let by = ry[0] * xt + ry[1] * yt + ry[3];
            let bz = rz[0] * xt + rz[1] * yt + rz[3];
            // Per pixel: sum_k dcoord_k and sum_k dcoord_k * z_k (x_t, y_t are constant).
            let mut d_sum = [0f32; 3];
            let mut dz_sum = [0f32; 3];
            for &zt in &zs {
                let (x, y, z) = (bx + rx[2] * zt, by + ry[2] * zt, bz + rz[2] * zt);
                let dc = match (cell(x, g.w), cell(y, g.h), cell(z, g.d)) {
                    (Some((xi, fx)), Some((yi, fy)), Some((zi, fz))) => {
                        let base = (zi * g.h + yi) * g.w + xi;
                        let c = corner_values(v, g, base);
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
                    _ => {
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
                };
                for r in 0..3 {
                    d_sum[r] += dc[r];
                    dz_sum[r] += dc[r] * zt;
                }
            }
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
            gt[4 * r + c] = acc[r][c] * scale[r];
        }
    }
}
