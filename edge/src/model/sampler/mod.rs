//! The differentiable 3D spatial-transformer sampler, fused with the projection along depth.
//!
//! For each glimpse volume `x'` (D x H x W) and its affine transform `theta` (3 x 4), this computes
//! the paper's Eq. (1) and (2) in one pass:
//!
//! ```text
//! U[i, j] = sum_k  sum_abc x'[c, a, b] ker(a - y_s) ker(b - x_s) ker(c - z_s),   ker(t) = max(0, 1 - |t|)
//! (x_s, y_s, z_s) = voxel coordinates of theta . (x_t, y_t, z_t, 1)
//! ```
//!
//! where (x_t, y_t, z_t) runs over the regular output grid in normalised coordinates [-1, 1]
//! (corner-aligned: -1 and 1 are the centres of the first and last voxels) and samples outside
//! the volume read zero. With `theta = [I | 0]` every sample lands on a voxel centre and `U` is
//! the plain sum of the volume over depth.
//!
//! candle has no grid-sample op and its autograd cannot see inside a custom op, so both the
//! forward pass and the gradients (with respect to the volume and to theta) are written here,
//! parallel over the batch, for f32 and f64. Gradients are checked against finite differences in
//! the tests.

mod fast;

use super::cpu::contiguous;
use candle_core::{
    backend::BackendStorage, CpuStorage, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor,
};
use num_traits::Float;
use rayon::prelude::*;

/// Resamples `volume` (B, D, H, W) under `theta` (B, 3, 4) and sums along depth: (B, H, W).
///
/// # Errors
/// Shape or dtype mismatches (named in the message); only f32 and f64 are supported.
pub fn project(volume: &Tensor, theta: &Tensor) -> Result<Tensor> {
    let (b, _, _, _) = volume.dims4()?;
    let (tb, r, c) = theta.dims3()?;
    if tb != b || r != 3 || c != 4 {
        candle_core::bail!(
            "sampler: theta must be ({b}, 3, 4) for a volume batch of {b}, got {:?}",
            theta.dims()
        );
    }
    if volume.dtype() != theta.dtype() {
        candle_core::bail!(
            "sampler: volume is {:?} but theta is {:?}",
            volume.dtype(),
            theta.dtype()
        );
    }
    volume
        .contiguous()?
        .apply_op2(&theta.contiguous()?, ProjectedSampler)
}

struct ProjectedSampler;

/// Sizes and the per-axis scale from normalised to voxel coordinates.
#[derive(Clone, Copy)]
struct Geometry {
    d: usize,
    h: usize,
    w: usize,
}

impl Geometry {
    fn from_layout(l: &Layout) -> Result<(usize, Geometry)> {
        let (b, d, h, w) = l.shape().dims4()?;
        Ok((b, Geometry { d, h, w }))
    }

    fn voxels(&self) -> usize {
        self.d * self.h * self.w
    }

    /// Normalised coordinate of output index `i` along an axis of `n` samples.
    fn norm<F: Float>(i: usize, n: usize) -> F {
        if n <= 1 {
            F::zero()
        } else {
            F::from(2 * i).unwrap_or(F::zero()) / F::from(n - 1).unwrap_or(F::one()) - F::one()
        }
    }

    /// Scale from normalised to voxel units along an axis of `n` voxels.
    fn half_extent<F: Float>(n: usize) -> F {
        F::from(n.saturating_sub(1)).unwrap_or(F::zero()) / (F::one() + F::one())
    }
}

/// One trilinear sample's 8 corners: flat voxel indices (or `None` outside) and weights, plus
/// the weights' derivatives with respect to the voxel coordinates (x, y, z).
struct Corners<F> {
    idx: [Option<usize>; 8],
    w: [F; 8],
    dw: [[F; 3]; 8],
}

fn corners<F: Float>(g: &Geometry, x: F, y: F, z: F) -> Corners<F> {
    let (x0, y0, z0) = (x.floor(), y.floor(), z.floor());
    let (fx, fy, fz) = (x - x0, y - y0, z - z0);
    let one = F::one();
    let mut out = Corners {
        idx: [None; 8],
        w: [F::zero(); 8],
        dw: [[F::zero(); 3]; 8],
    };
    let inside = |v: F, n: usize| -> Option<usize> {
        let i = v.to_i64()?;
        (i >= 0 && (i as usize) < n).then_some(i as usize)
    };
    for c in 0..8 {
        let (ox, oy, oz) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
        let (wx, dwx) = if ox == 1 { (fx, one) } else { (one - fx, -one) };
        let (wy, dwy) = if oy == 1 { (fy, one) } else { (one - fy, -one) };
        let (wz, dwz) = if oz == 1 { (fz, one) } else { (one - fz, -one) };
        let xi = inside(x0 + F::from(ox).unwrap_or(one), g.w);
        let yi = inside(y0 + F::from(oy).unwrap_or(one), g.h);
        let zi = inside(z0 + F::from(oz).unwrap_or(one), g.d);
        out.idx[c] = match (xi, yi, zi) {
            (Some(xi), Some(yi), Some(zi)) => Some((zi * g.h + yi) * g.w + xi),
            _ => None,
        };
        out.w[c] = wx * wy * wz;
        out.dw[c] = [dwx * wy * wz, wx * dwy * wz, wx * wy * dwz];
    }
    out
}

/// Visits every sample of one batch item: `f(out_pixel, target (x, y, z, 1), voxel coords)`.
///
/// The target grid is fixed, so its normalised coordinates are computed once per axis, and
/// theta is folded with the normalised-to-voxel scale so each sample costs 9 multiply-adds.
fn for_each_sample<F: Float>(
    g: &Geometry,
    theta: &[F],
    mut f: impl FnMut(usize, [F; 4], (F, F, F)),
) {
    let scale = [
        Geometry::half_extent::<F>(g.w),
        Geometry::half_extent::<F>(g.h),
        Geometry::half_extent::<F>(g.d),
    ];
    // voxel_r = scale_r * (theta_r . t + 1)
    let row = |r: usize| -> [F; 4] {
        let s = scale[r];
        [
            theta[4 * r] * s,
            theta[4 * r + 1] * s,
            theta[4 * r + 2] * s,
            (theta[4 * r + 3] + F::one()) * s,
        ]
    };
    let (rx, ry, rz) = (row(0), row(1), row(2));
    let xs: Vec<F> = (0..g.w).map(|j| Geometry::norm::<F>(j, g.w)).collect();
    let ys: Vec<F> = (0..g.h).map(|i| Geometry::norm::<F>(i, g.h)).collect();
    let zs: Vec<F> = (0..g.d).map(|k| Geometry::norm::<F>(k, g.d)).collect();
    let one = F::one();
    for (i, &yt) in ys.iter().enumerate() {
        for (j, &xt) in xs.iter().enumerate() {
            let bx = rx[0] * xt + rx[1] * yt + rx[3];
            let by = ry[0] * xt + ry[1] * yt + ry[3];
            let bz = rz[0] * xt + rz[1] * yt + rz[3];
            for &zt in &zs {
                f(
                    i * g.w + j,
                    [xt, yt, zt, one],
                    (bx + rx[2] * zt, by + ry[2] * zt, bz + rz[2] * zt),
                );
            }
        }
    }
}

/// `floor(v)` as an integer without a libm call (the baseline x86-64 target has no SSE4.1
/// `roundss`, so `f32::floor` is a function call); `None` for NaN or out of range.
#[inline(always)]
fn floor_int<F: Float>(v: F) -> Option<i64> {
    let t = v.to_i64()?; // truncates toward zero
    Some(if F::from(t)? > v { t - 1 } else { t })
}

/// The fast path: a sample whose 8 corners all lie inside the volume (most of them). Returns
/// the flat index of the (x0, y0, z0) corner and the fractional offsets. A sample exactly on
/// the last voxel centre of an axis uses the cell below it with offset 1, so the plain depth
/// sum (identity theta) never leaves this path.
#[inline(always)]
fn interior<F: Float>(g: &Geometry, x: F, y: F, z: F) -> Option<(usize, F, F, F)> {
    let cell = |v: F, n: usize| -> Option<(usize, F)> {
        let i = floor_int(v)?;
        let last = n as i64 - 1;
        if i < 0 || i > last || n < 2 {
            return None;
        }
        if i == last {
            // Only the exact upper edge is inside (v == n - 1).
            let lo = last - 1;
            let f = v - F::from(lo)?;
            return (f <= F::one()).then_some((lo as usize, f));
        }
        Some((i as usize, v - F::from(i)?))
    };
    let (xi, fx) = cell(x, g.w)?;
    let (yi, fy) = cell(y, g.h)?;
    let (zi, fz) = cell(z, g.d)?;
    Some(((zi * g.h + yi) * g.w + xi, fx, fy, fz))
}

/// Flat indices of the 8 corners of an interior sample, in the order (x, y, z) = 000, 100,
/// 010, 110, 001, 101, 011, 111.
#[inline(always)]
fn corner_indices(g: &Geometry, base: usize) -> [usize; 8] {
    let (sy, sz) = (g.w, g.h * g.w);
    [
        base,
        base + 1,
        base + sy,
        base + sy + 1,
        base + sz,
        base + sz + 1,
        base + sz + sy,
        base + sz + sy + 1,
    ]
}

/// Trilinear value from the fractions (x, y, z) and the corner values in
/// [`corner_indices`] order.
#[inline(always)]
fn lerp3<F: Float>([fx, fy, fz]: [F; 3], c: [F; 8]) -> F {
    let c00 = c[0] + (c[1] - c[0]) * fx;
    let c10 = c[2] + (c[3] - c[2]) * fx;
    let c01 = c[4] + (c[5] - c[4]) * fx;
    let c11 = c[6] + (c[7] - c[6]) * fx;
    let c0 = c00 + (c10 - c00) * fy;
    let c1 = c01 + (c11 - c01) * fy;
    c0 + (c1 - c0) * fz
}

/// dU/d(voxel coordinates) of [`lerp3`].
#[inline(always)]
fn lerp3_grad<F: Float>([fx, fy, fz]: [F; 3], c: [F; 8]) -> [F; 3] {
    let one = F::one();
    let (gx, gy, gz) = (one - fx, one - fy, one - fz);
    [
        gz * (gy * (c[1] - c[0]) + fy * (c[3] - c[2]))
            + fz * (gy * (c[5] - c[4]) + fy * (c[7] - c[6])),
        gz * (gx * (c[2] - c[0]) + fx * (c[3] - c[1]))
            + fz * (gx * (c[6] - c[4]) + fx * (c[7] - c[5])),
        gy * (gx * (c[4] - c[0]) + fx * (c[5] - c[1]))
            + fy * (gx * (c[6] - c[2]) + fx * (c[7] - c[3])),
    ]
}

/// The 8 corner values of an interior sample, in [`corner_indices`] order.
#[inline(always)]
fn corner_values<F: Float>(v: &[F], g: &Geometry, base: usize) -> [F; 8] {
    corner_indices(g, base).map(|i| v[i])
}

fn forward<F: Float + Send + Sync>(vol: &[F], theta: &[F], b: usize, g: Geometry) -> Vec<F> {
    let hw = g.h * g.w;
    let mut out = vec![F::zero(); b * hw];
    out.par_chunks_mut(hw)
        .zip(vol.par_chunks(g.voxels()))
        .zip(theta.par_chunks(12))
        .for_each(|((u, v), th)| forward_item(v, th, &g, u));
    out
}

/// U of one item added into `u` (H*W), from its volume `v` (D*H*W) and theta `th` (12).
fn forward_item<F: Float>(v: &[F], th: &[F], g: &Geometry, u: &mut [F]) {
    for_each_sample(g, th, |p, _, (x, y, z)| {
        if let Some((base, fx, fy, fz)) = interior(g, x, y, z) {
            u[p] = u[p] + lerp3([fx, fy, fz], corner_values(v, g, base));
            return;
        }
        let c = corners(g, x, y, z);
        let mut s = F::zero();
        for n in 0..8 {
            if let Some(ix) = c.idx[n] {
                s = s + v[ix] * c.w[n];
            }
        }
        u[p] = u[p] + s;
    });
}

/// [`project`] of one item on the calling thread, without tensors: U (H*W) into `u` from the
/// item's volume (D*H*W, sizes `(d, h, w)`) and theta (12), `buf` the padded volume's memory
/// (kept by the caller). What the unit's inference engine runs per glimpse; the same
/// arithmetic as [`project`] for f32.
///
/// # Panics
/// Slices shorter than the sizes say (the engine sizes them from the configuration).
pub(crate) fn project_item(
    volume: &[f32],
    theta: &[f32],
    (d, h, w): (usize, usize, usize),
    u: &mut [f32],
    buf: &mut Vec<f32>,
) {
    let g = Geometry { d, h, w };
    if fast::applies(&g) {
        fast::forward_item(volume, theta, &g, u, buf);
    } else {
        u.fill(0.0);
        forward_item(volume, theta, &g, u);
    }
}

/// [`forward`] for f32 through the fast loops.
fn forward_f32(vol: &[f32], theta: &[f32], b: usize, g: Geometry) -> Vec<f32> {
    if !fast::applies(&g) {
        return forward(vol, theta, b, g);
    }
    let hw = g.h * g.w;
    let mut out = vec![0f32; b * hw];
    out.par_chunks_mut(hw)
        .zip(vol.par_chunks(g.voxels()))
        .zip(theta.par_chunks(12))
        .for_each_init(Vec::new, |buf, ((u, v), th)| {
            fast::forward_item(v, th, &g, u, buf);
        });
    out
}

/// [`backward`] for f32: the fast loops when only theta needs a gradient (training: the
/// volume is data), the generic code otherwise.
fn backward_f32(
    vol: &[f32],
    theta: &[f32],
    grad_u: &[f32],
    b: usize,
    g: Geometry,
    with_volume: bool,
) -> Vec<f32> {
    if with_volume || !fast::applies(&g) {
        return backward(vol, theta, grad_u, b, g, with_volume);
    }
    let hw = g.h * g.w;
    let mut out = vec![0f32; b * 12];
    out.par_chunks_mut(12)
        .zip(vol.par_chunks(g.voxels()))
        .zip(theta.par_chunks(12))
        .zip(grad_u.par_chunks(hw))
        .for_each(|(((o, v), th), gu)| fast::theta_grad_item(v, th, gu, &g, o));
    out
}

/// The general (slow) backward step of one sample near or outside the volume's edge.
fn accumulate_edge<F: Float>(
    g: &Geometry,
    v: &[F],
    up: F,
    (x, y, z): (F, F, F),
    gv: &mut [F],
    dcoord: &mut [F; 3],
) {
    let c = corners(g, x, y, z);
    for n in 0..8 {
        if let Some(ix) = c.idx[n] {
            if let Some(gvi) = gv.get_mut(ix) {
                *gvi = *gvi + up * c.w[n];
            }
            for (dc, dw) in dcoord.iter_mut().zip(c.dw[n]) {
                *dc = *dc + v[ix] * dw;
            }
        }
    }
}

/// Gradients for one batch item into `out`: `[grad_volume (D*H*W) ..., grad_theta (12)]`, or
/// only `grad_theta` when `out` has 12 elements (the volume is data, not a parameter).
fn backward_item<F: Float>(v: &[F], th: &[F], gu: &[F], g: &Geometry, out: &mut [F]) {
    let with_volume = out.len() > 12;
    let (gv, gt) = out.split_at_mut(if with_volume { g.voxels() } else { 0 });
    let scale = [
        Geometry::half_extent::<F>(g.w),
        Geometry::half_extent::<F>(g.h),
        Geometry::half_extent::<F>(g.d),
    ];
    for_each_sample(g, th, |p, t, (x, y, z)| {
        let up = gu[p];
        if up == F::zero() {
            return;
        }
        let mut dcoord = [F::zero(); 3];
        if let Some((base, fx, fy, fz)) = interior(g, x, y, z) {
            let one = F::one();
            let (gx, gy, gz) = (one - fx, one - fy, one - fz);
            let c = corner_values(v, g, base);
            let w = [
                gx * gy * gz,
                fx * gy * gz,
                gx * fy * gz,
                fx * fy * gz,
                gx * gy * fz,
                fx * gy * fz,
                gx * fy * fz,
                fx * fy * fz,
            ];
            if with_volume {
                for (ix, wn) in corner_indices(g, base).iter().zip(w) {
                    gv[*ix] = gv[*ix] + up * wn;
                }
            }
            dcoord = lerp3_grad([fx, fy, fz], c);
        } else {
            accumulate_edge(g, v, up, (x, y, z), gv, &mut dcoord);
        }
        for r in 0..3 {
            let d = up * dcoord[r] * scale[r];
            for (cix, tc) in t.iter().enumerate() {
                gt[4 * r + cix] = gt[4 * r + cix] + d * *tc;
            }
        }
    });
}

fn backward<F: Float + Send + Sync>(
    vol: &[F],
    theta: &[F],
    grad_u: &[F],
    b: usize,
    g: Geometry,
    with_volume: bool,
) -> Vec<F> {
    let per = if with_volume { g.voxels() + 12 } else { 12 };
    let hw = g.h * g.w;
    let mut out = vec![F::zero(); b * per];
    out.par_chunks_mut(per)
        .zip(vol.par_chunks(g.voxels()))
        .zip(theta.par_chunks(12))
        .zip(grad_u.par_chunks(hw))
        .for_each(|(((o, v), th), gu)| backward_item(v, th, gu, &g, o));
    out
}

impl CustomOp2 for ProjectedSampler {
    fn name(&self) -> &'static str {
        "projected-trilinear-sampler"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, g) = Geometry::from_layout(l1)?;
        let shape = Shape::from((b, g.h, g.w));
        let out = match s1.dtype() {
            DType::F32 => CpuStorage::F32(forward_f32(
                contiguous(s1, l1, "sampler")?,
                contiguous(s2, l2, "sampler")?,
                b,
                g,
            )),
            DType::F64 => CpuStorage::F64(forward(
                contiguous(s1, l1, "sampler")?,
                contiguous(s2, l2, "sampler")?,
                b,
                g,
            )),
            dt => candle_core::bail!("sampler: unsupported dtype {dt:?}"),
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        vol: &Tensor,
        theta: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, d, h, w) = vol.dims4()?;
        // In training the volume is input data: skip its (large) gradient.
        let with_volume = vol.track_op();
        let op = SamplerGrad { with_volume };
        let flat = vol.apply_op3_no_bwd(theta, &grad_res.contiguous()?, &op)?;
        let n = if with_volume { d * h * w } else { 0 };
        let gv = if with_volume {
            Some(flat.narrow(1, 0, n)?.reshape((b, d, h, w))?)
        } else {
            None
        };
        let gt = flat.narrow(1, n, 12)?.reshape((b, 3, 4))?;
        Ok((gv, Some(gt)))
    }
}

struct SamplerGrad {
    with_volume: bool,
}

impl CustomOp3 for SamplerGrad {
    fn name(&self) -> &'static str {
        "projected-trilinear-sampler-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, g) = Geometry::from_layout(l1)?;
        let per = if self.with_volume {
            g.voxels() + 12
        } else {
            12
        };
        let shape = Shape::from((b, per));
        let out = match s1.dtype() {
            DType::F32 => CpuStorage::F32(backward_f32(
                contiguous(s1, l1, "sampler")?,
                contiguous(s2, l2, "sampler")?,
                contiguous(s3, l3, "sampler")?,
                b,
                g,
                self.with_volume,
            )),
            DType::F64 => CpuStorage::F64(backward(
                contiguous(s1, l1, "sampler")?,
                contiguous(s2, l2, "sampler")?,
                contiguous(s3, l3, "sampler")?,
                b,
                g,
                self.with_volume,
            )),
            dt => candle_core::bail!("sampler: unsupported dtype {dt:?}"),
        };
        Ok((out, shape))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn identity(b: usize) -> Tensor {
        let id = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0f64,
        ];
        Tensor::from_slice(&id, (1, 3, 4), &Device::Cpu)
            .unwrap()
            .repeat((b, 1, 1))
            .unwrap()
    }

    #[test]
    fn identity_theta_is_the_plain_depth_sum() {
        let vol = Tensor::rand(0f64, 1.0, (3, 5, 6, 7), &Device::Cpu).unwrap();
        let u = project(&vol, &identity(3)).unwrap();
        let plain = vol.sum(1).unwrap();
        let diff = (u - plain)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!(diff < 1e-12, "max difference {diff}");
    }

    #[test]
    fn a_translation_by_one_voxel_shifts_the_projection() {
        // Shifting x by 2/(W-1) in normalised units reads the neighbouring column.
        let (d, h, w) = (4, 5, 9);
        let vol = Tensor::rand(0f64, 1.0, (1, d, h, w), &Device::Cpu).unwrap();
        let mut th = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0f64,
        ];
        th[3] = 2.0 / (w as f64 - 1.0);
        let theta = Tensor::from_slice(&th, (1, 3, 4), &Device::Cpu).unwrap();
        let u = project(&vol, &theta).unwrap();
        let plain = vol.sum(1).unwrap();
        let shifted = u.narrow(2, 0, w - 1).unwrap();
        let expect = plain.narrow(2, 1, w - 1).unwrap();
        let diff = (shifted - expect)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!(diff < 1e-12);
        // The last column samples outside the volume and reads zero.
        let last = u
            .narrow(2, w - 1, 1)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap();
        assert!(last.to_scalar::<f64>().unwrap() < 1e-12);
    }

    /// Autograd through the custom op against central finite differences, for both inputs.
    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let (b, d, h, w) = (2, 4, 5, 6);
        let vol = Var::rand(0f64, 1.0, (b, d, h, w), &dev).unwrap();
        // Near-identity transforms with a rotation, off the lattice (autograd is one-sided there).
        let th: Vec<f64> = (0..b)
            .flat_map(|i| {
                let a = 0.3 + 0.1 * i as f64;
                [
                    a.cos(),
                    -a.sin(),
                    0.05,
                    0.031,
                    a.sin(),
                    a.cos(),
                    0.02,
                    -0.047,
                    0.03,
                    -0.04,
                    0.9,
                    0.013,
                ]
            })
            .collect();
        let theta = Var::from_slice(&th, (b, 3, 4), &dev).unwrap();
        let weights = Tensor::rand(-1f64, 1.0, (b, h, w), &dev).unwrap();
        let loss = |v: &Tensor, t: &Tensor| -> f64 {
            (project(v, t).unwrap() * &weights)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap()
        };
        let l = (project(vol.as_tensor(), theta.as_tensor()).unwrap() * &weights)
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = l.backward().unwrap();
        let gv: Vec<f64> = grads
            .get(vol.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let gt: Vec<f64> = grads
            .get(theta.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let eps = 1e-6;
        let v0: Vec<f64> = vol.flatten_all().unwrap().to_vec1().unwrap();
        let t = theta.as_tensor().clone();
        for idx in (0..v0.len()).step_by(7) {
            let mut p = v0.clone();
            p[idx] += eps;
            let mut m = v0.clone();
            m[idx] -= eps;
            let vp = Tensor::from_vec(p, (b, d, h, w), &dev).unwrap();
            let vm = Tensor::from_vec(m, (b, d, h, w), &dev).unwrap();
            let fd = (loss(&vp, &t) - loss(&vm, &t)) / (2.0 * eps);
            assert!(
                (fd - gv[idx]).abs() < 1e-6,
                "volume[{idx}]: fd {fd} vs {}",
                gv[idx]
            );
        }
        let vt = vol.as_tensor().clone();
        for (idx, g) in gt.iter().enumerate() {
            let mut p = th.clone();
            p[idx] += eps;
            let mut m = th.clone();
            m[idx] -= eps;
            let tp = Tensor::from_vec(p, (b, 3, 4), &dev).unwrap();
            let tm = Tensor::from_vec(m, (b, 3, 4), &dev).unwrap();
            let fd = (loss(&vt, &tp) - loss(&vt, &tm)) / (2.0 * eps);
            assert!(
                (fd - g).abs() < 1e-5 * (1.0 + fd.abs()),
                "theta[{idx}]: fd {fd} vs {g}"
            );
        }
    }

    /// Random thetas around the identity, some reaching outside the volume.
    fn thetas(b: usize, spread: f32) -> Vec<f32> {
        let r: Vec<f32> = Tensor::rand(-spread, spread, (b, 12), &Device::Cpu)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let id = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        r.chunks(12)
            .flat_map(|c| c.iter().zip(id).map(|(a, i)| a + i).collect::<Vec<_>>())
            .collect()
    }

    #[test]
    fn the_f32_fast_loops_agree_with_the_generic_code() {
        let (b, d, h, w) = (6, 8, 12, 10);
        let g = Geometry { d, h, w };
        let vol: Vec<f32> = Tensor::rand(0f32, 1.0, (b, d, h, w), &Device::Cpu)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let gu: Vec<f32> = Tensor::rand(-1f32, 1.0, (b, h, w), &Device::Cpu)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for spread in [0.001, 0.05, 0.4] {
            let mut th = thetas(b, spread);
            // One item exactly on the lattice: every sample on the fast path's upper edges.
            th[..12].copy_from_slice(&[1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0.]);
            let fast = forward_f32(&vol, &th, b, g);
            let slow = forward(&vol, &th, b, g);
            for (a, e) in fast.iter().zip(&slow) {
                assert!(
                    (a - e).abs() <= 1e-5 * (1.0 + e.abs()),
                    "spread {spread}: {a} vs {e}"
                );
            }
            let fast = backward_f32(&vol, &th, &gu, b, g, false);
            let slow = backward(&vol, &th, &gu, b, g, false);
            let scale = slow.iter().fold(0f32, |m, v| m.max(v.abs()));
            for (a, e) in fast.iter().zip(&slow) {
                assert!((a - e).abs() <= 1e-4 * scale, "spread {spread}: {a} vs {e}");
            }
        }
    }

    #[test]
    fn bad_shapes_are_named() {
        let vol = Tensor::zeros((2, 3, 4, 5), DType::F32, &Device::Cpu).unwrap();
        let theta = Tensor::zeros((3, 3, 4), DType::F32, &Device::Cpu).unwrap();
        let e = project(&vol, &theta).unwrap_err().to_string();
        assert!(e.contains("theta must be (2, 3, 4)"), "{e}");
        let theta64 = Tensor::zeros((2, 3, 4), DType::F64, &Device::Cpu).unwrap();
        assert!(project(&vol, &theta64).is_err());
    }

    #[test]
    fn a_data_volume_gets_no_gradient_and_theta_the_same() {
        let dev = Device::Cpu;
        let vol = Tensor::rand(0f64, 1.0, (3, 4, 5, 6), &dev).unwrap();
        let mut th = Vec::new();
        for i in 0..3 {
            let e = 0.03 * i as f64;
            th.extend([
                1.0 + e,
                0.1,
                -0.05,
                0.2,
                -0.1,
                0.9,
                0.07,
                e,
                0.02,
                0.1,
                1.1,
                -0.3,
            ]);
        }
        let theta = Var::from_slice(&th, (3, 3, 4), &dev).unwrap();
        let vvar = Var::from_tensor(&vol).unwrap();
        let g_data = project(&vol, theta.as_tensor())
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g_var = project(vvar.as_tensor(), theta.as_tensor())
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        assert!(g_data.get(&vol).is_none());
        assert!(g_var.get(vvar.as_tensor()).is_some());
        let a: Vec<f64> = g_data
            .get(&theta)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let b: Vec<f64> = g_var
            .get(&theta)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(a, b);
    }
}
