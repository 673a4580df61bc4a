//! 3x3 convolution with padding 1 and stride 1, as `im2col` + one batched matmul.
//!
//! Every convolution of the network has this shape. candle's CPU `conv2d` builds its im2col one
//! element at a time and its backward runs a direct `conv_transpose2d`; for the small channel
//! counts of the `edge` preset those dominated a training step. Here [`im2col3`] is a custom op
//! that copies whole shifted rows (its backward, col2im, adds them back), and the product with the
//! weights is a plain candle matmul, so autograd does the rest.

use super::cpu::contiguous;
use candle_core::{backend::BackendStorage, CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use num_traits::Float;
use rayon::prelude::*;

/// `conv2d(x, weight, padding 1)`: `x` (B, Cin, H, W), `weight` (Cout, Cin, 3, 3) ->
/// (B, Cout, H, W), without bias.
///
/// # Errors
/// Shape mismatches (named), dtypes other than f32 / f64.
pub fn conv3x3(x: &Tensor, weight: &Tensor) -> Result<Tensor> {
    let (b, cin, h, w) = x.dims4()?;
    let (cout, wcin, kh, kw) = weight.dims4()?;
    if wcin != cin || kh != 3 || kw != 3 {
        candle_core::bail!(
            "conv3x3: weight must be ({cout}, {cin}, 3, 3) for {cin} input channels, got {:?}",
            weight.dims()
        );
    }
    let cols = im2col3(x)?; // (B, Cin*9, H*W)
    weight
        .reshape((cout, cin * 9))?
        .broadcast_left(b)?
        // candle 0.11's batched matmul gives wrong results for a stride-0 (broadcast) batch:
        // copy the small weight matrix per item.
        .contiguous()?
        .matmul(&cols)?
        .reshape((b, cout, h, w))
}

/// (B, C, H, W) -> (B, C*9, H*W): row `c*9 + 3*ky + kx` holds the input shifted by
/// (ky - 1, kx - 1), zero outside.
///
/// # Errors
/// A tensor that is not 4-D, or a dtype other than f32 / f64.
pub fn im2col3(x: &Tensor) -> Result<Tensor> {
    x.dims4()?;
    x.contiguous()?.apply_op1(Im2Col3)
}

struct Im2Col3;

/// For a kernel offset `o` in {0, 1, 2} along an axis of `n`: the output range that reads
/// inside the input, and the input index of its first element.
fn span(o: usize, n: usize) -> (usize, usize, usize) {
    match o {
        0 => (1, n, 0),
        1 => (0, n, 0),
        _ => (0, n.saturating_sub(1), 1),
    }
}

fn im2col<F: Float + Send + Sync>(x: &[F], h: usize, w: usize) -> Vec<F> {
    let hw = h * w;
    let mut out = vec![F::zero(); x.len() * 9];
    // One chunk per (batch, channel) plane: 9 rows of H*W.
    out.par_chunks_mut(9 * hw)
        .zip(x.par_chunks(hw))
        .for_each(|(rows, plane)| shifted_rows(plane, h, w, rows, hw));
    out
}

/// One H x W `plane` with a border of zeros one value wide, into `out` ((H + 2) x (W + 2));
/// every element of `out` is written.
pub(crate) fn pad_plane<F: Float>(plane: &[F], h: usize, w: usize, out: &mut [F]) {
    let pw = w + 2;
    out[..pw].fill(F::zero());
    out[(h + 1) * pw..(h + 2) * pw].fill(F::zero());
    for (row, line) in plane[..h * w].chunks(w).zip(out[pw..].chunks_mut(pw)) {
        line[0] = F::zero();
        line[1..=w].copy_from_slice(row);
        line[w + 1] = F::zero();
    }
}

/// The 9 shifted copies of one H x W `plane`: copy `3*ky + kx` at `out[(3*ky + kx) * stride..]`
/// holds the plane shifted by (ky - 1, kx - 1), zero outside (every element of the nine
/// copies is written, so `out` may hold anything before).
pub(crate) fn shifted_rows<F: Float>(
    plane: &[F],
    h: usize,
    w: usize,
    out: &mut [F],
    stride: usize,
) {
    let hw = h * w;
    for ky in 0..3 {
        let (y0, y1, iy) = span(ky, h);
        for kx in 0..3 {
            let (x0, x1, ix) = span(kx, w);
            let row = &mut out[(3 * ky + kx) * stride..][..hw];
            row[..y0 * w].fill(F::zero());
            row[y1 * w..].fill(F::zero());
            for (k, y) in (y0..y1).enumerate() {
                let src = &plane[(iy + k) * w + ix..][..x1 - x0];
                let dst = &mut row[y * w..(y + 1) * w];
                dst[..x0].fill(F::zero());
                dst[x0..x1].copy_from_slice(src);
                dst[x1..].fill(F::zero());
            }
        }
    }
}

fn col2im<F: Float + Send + Sync>(cols: &[F], h: usize, w: usize) -> Vec<F> {
    let hw = h * w;
    let mut out = vec![F::zero(); cols.len() / 9];
    out.par_chunks_mut(hw)
        .zip(cols.par_chunks(9 * hw))
        .for_each(|(plane, rows)| {
            for ky in 0..3 {
                let (y0, y1, iy) = span(ky, h);
                for kx in 0..3 {
                    let (x0, x1, ix) = span(kx, w);
                    let row = &rows[(3 * ky + kx) * hw..][..hw];
                    for (k, y) in (y0..y1).enumerate() {
                        let dst = &mut plane[(iy + k) * w + ix..][..x1 - x0];
                        for (d, s) in dst.iter_mut().zip(&row[y * w + x0..y * w + x1]) {
                            *d = *d + *s;
                        }
                    }
                }
            }
        });
    out
}

impl CustomOp1 for Im2Col3 {
    fn name(&self) -> &'static str {
        "im2col-3x3"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l.shape().dims4()?;
        let out = match s {
            CpuStorage::F32(_) => {
                CpuStorage::F32(im2col(contiguous::<f32>(s, l, "im2col3")?, h, w))
            }
            CpuStorage::F64(_) => {
                CpuStorage::F64(im2col(contiguous::<f64>(s, l, "im2col3")?, h, w))
            }
            _ => candle_core::bail!("im2col3: only f32 and f64, got {:?}", s.dtype()),
        };
        Ok((out, Shape::from((b, c * 9, h * w))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let (_, _, h, w) = arg.dims4()?;
        Ok(Some(
            grad_res
                .contiguous()?
                .apply_op1_no_bwd(&Col2Im3 { h, w })?
                .reshape(arg.shape())?,
        ))
    }
}

/// The adjoint of [`Im2Col3`]: (B, C*9, H*W) -> (B, C, H, W) summed back.
struct Col2Im3 {
    h: usize,
    w: usize,
}

impl CustomOp1 for Col2Im3 {
    fn name(&self) -> &'static str {
        "col2im-3x3"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c9, _) = l.shape().dims3()?;
        let (h, w) = (self.h, self.w);
        let out = match s {
            CpuStorage::F32(_) => {
                CpuStorage::F32(col2im(contiguous::<f32>(s, l, "im2col3")?, h, w))
            }
            CpuStorage::F64(_) => {
                CpuStorage::F64(col2im(contiguous::<f64>(s, l, "im2col3")?, h, w))
            }
            _ => candle_core::bail!("col2im3: only f32 and f64, got {:?}", s.dtype()),
        };
        Ok((out, Shape::from((b, c9 / 9, h, w))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    fn rand64(shape: &[usize]) -> Tensor {
        Tensor::randn(0f32, 1., shape, &Device::Cpu)
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
    }

    fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    #[test]
    fn matches_candle_conv2d_forward_and_backward() {
        for (b, cin, cout, h, w) in [(2, 3, 4, 5, 7), (1, 1, 2, 1, 1), (3, 2, 1, 2, 3)] {
            let x = Var::from_tensor(&rand64(&[b, cin, h, w])).unwrap();
            let k = Var::from_tensor(&rand64(&[cout, cin, 3, 3])).unwrap();
            let probe = rand64(&[b, cout, h, w]);
            let ours = conv3x3(x.as_tensor(), k.as_tensor()).unwrap();
            let reference = x.as_tensor().conv2d(k.as_tensor(), 1, 1, 1, 1).unwrap();
            assert!(max_abs(&ours, &reference) < 1e-12);
            let g1 = (ours * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let g2 = (reference * &probe)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for v in [&x, &k] {
                let d = max_abs(g1.get(v).unwrap(), g2.get(v).unwrap());
                assert!(
                    d < 1e-10,
                    "{b}x{cin}x{h}x{w} -> {cout}: gradient off by {d}"
                );
            }
        }
    }

    #[test]
    fn a_single_pixel_spreads_into_the_flipped_kernel() {
        // Cross-correlation: a unit impulse at the centre of a 3x3 image reproduces the kernel
        // rotated by 180 degrees.
        let dev = Device::Cpu;
        let mut img = vec![0f32; 9];
        img[4] = 1.0;
        let x = Tensor::from_vec(img, (1, 1, 3, 3), &dev).unwrap();
        let k: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        let kt = Tensor::from_vec(k, (1, 1, 3, 3), &dev).unwrap();
        let y: Vec<f32> = conv3x3(&x, &kt)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(y, [9., 8., 7., 6., 5., 4., 3., 2., 1.]);
    }

    #[test]
    fn a_wrong_kernel_shape_is_named() {
        let x = Tensor::zeros((1, 2, 4, 4), DType::F32, &Device::Cpu).unwrap();
        let k = Tensor::zeros((3, 5, 3, 3), DType::F32, &Device::Cpu).unwrap();
        let e = conv3x3(&x, &k).unwrap_err().to_string();
        assert!(e.contains("(3, 2, 3, 3)"), "{e}");
    }
}
