//! 2x2 max-pooling with stride 2, forward and backward written out.
//!
//! candle's `max_pool2d` backward is 4x too small, and the exact workaround (a 6-D reshape and two
//! `max` reductions) runs through candle's strided reduce and a broadcast-compare backward that
//! cost about a sixth of a training step. This op does one contiguous pass each way: the forward
//! keeps the window maximum, the backward sends each output gradient to the window's first
//! maximal element (ties split nothing, as in PyTorch).

use super::cpu::contiguous;
use candle_core::{
    backend::BackendStorage, CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor,
};
use num_traits::Float;
use rayon::prelude::*;

/// (B, C, H, W) -> (B, C, H/2, W/2); H and W must be even.
///
/// # Errors
/// A tensor that is not 4-D, odd spatial sizes, or a dtype other than f32 / f64.
pub fn max_pool2(x: &Tensor) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    if h % 2 != 0 || w % 2 != 0 {
        candle_core::bail!("max_pool2: spatial size must be even, got {h}x{w}");
    }
    x.contiguous()?.apply_op1(MaxPool2)
}

struct MaxPool2;

/// Offset (0..4) of the first maximum within the 2x2 window whose top-left element is `i`.
fn argmax<F: Float>(x: &[F], i: usize, w: usize) -> usize {
    let c = [x[i], x[i + 1], x[i + w], x[i + w + 1]];
    let mut best = 0;
    for k in 1..4 {
        if c[k] > c[best] {
            best = k;
        }
    }
    [i, i + 1, i + w, i + w + 1][best]
}

fn forward<F: Float + Send + Sync>(x: &[F], h: usize, w: usize) -> Vec<F> {
    let (ho, wo) = (h / 2, w / 2);
    let mut out = vec![F::zero(); x.len() / 4];
    out.par_chunks_mut(ho * wo)
        .zip(x.par_chunks(h * w))
        .for_each(|(o, plane)| pool_plane(plane, h, w, o));
    out
}

/// The 2x2 maxima of one H x W `plane` into `out` (H/2 x W/2).
fn pool_plane<F: Float>(plane: &[F], h: usize, w: usize, out: &mut [F]) {
    let wo = w / 2;
    for r in 0..h / 2 {
        for c in 0..wo {
            out[r * wo + c] = plane[argmax(plane, 2 * r * w + 2 * c, w)];
        }
    }
}

fn backward<F: Float + Send + Sync>(x: &[F], g: &[F], h: usize, w: usize) -> Vec<F> {
    let (ho, wo) = (h / 2, w / 2);
    let mut dx = vec![F::zero(); x.len()];
    dx.par_chunks_mut(h * w)
        .zip(x.par_chunks(h * w).zip(g.par_chunks(ho * wo)))
        .for_each(|(d, (plane, gp))| {
            for r in 0..ho {
                for c in 0..wo {
                    d[argmax(plane, 2 * r * w + 2 * c, w)] = gp[r * wo + c];
                }
            }
        });
    dx
}

impl CustomOp1 for MaxPool2 {
    fn name(&self) -> &'static str {
        "max-pool-2x2"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l.shape().dims4()?;
        let shape = Shape::from((b, c, h / 2, w / 2));
        let out = match s {
            CpuStorage::F32(_) => {
                CpuStorage::F32(forward(contiguous::<f32>(s, l, "max_pool2")?, h, w))
            }
            CpuStorage::F64(_) => {
                CpuStorage::F64(forward(contiguous::<f64>(s, l, "max_pool2")?, h, w))
            }
            _ => candle_core::bail!("max_pool2: only f32 and f64, got {:?}", s.dtype()),
        };
        Ok((out, shape))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(arg.apply_op2_no_bwd(
            &grad_res.contiguous()?,
            &MaxPool2Grad,
        )?))
    }
}

struct MaxPool2Grad;

impl CustomOp2 for MaxPool2Grad {
    fn name(&self) -> &'static str {
        "max-pool-2x2-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (_, _, h, w) = l1.shape().dims4()?;
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => CpuStorage::F32(backward(
                contiguous::<f32>(s1, l1, "max_pool2")?,
                contiguous(s2, l2, "max_pool2")?,
                h,
                w,
            )),
            (CpuStorage::F64(_), CpuStorage::F64(_)) => CpuStorage::F64(backward(
                contiguous::<f64>(s1, l1, "max_pool2")?,
                contiguous(s2, l2, "max_pool2")?,
                h,
                w,
            )),
            _ => candle_core::bail!("max_pool2 backward: mismatched or unsupported dtypes"),
        };
        Ok((out, l1.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    #[test]
    fn matches_the_reshape_reference_forward_and_backward() {
        let dev = Device::Cpu;
        // Distinct values, so the maximum of every window is unique.
        let x = Var::from_tensor(
            &Tensor::randn(0f32, 1., (2, 3, 6, 8), &dev)
                .unwrap()
                .to_dtype(DType::F64)
                .unwrap(),
        )
        .unwrap();
        let w = Tensor::randn(0f32, 1., (2, 3, 3, 4), &dev)
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap();
        let ours = max_pool2(x.as_tensor()).unwrap();
        let reference = x
            .as_tensor()
            .reshape((2, 3, 3, 2, 4, 2))
            .unwrap()
            .max(5)
            .unwrap()
            .max(3)
            .unwrap();
        let diff: f64 = (&ours - &reference)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert_eq!(diff, 0.0);
        let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (reference * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let a: Vec<f64> = g1
            .get(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let b: Vec<f64> = g2
            .get(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(a, b);
        // Each window passes exactly one gradient: a quarter of the entries are non-zero.
        assert_eq!(a.iter().filter(|v| **v != 0.0).count(), a.len() / 4);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let x0: Vec<f64> = (0..16).map(|i| ((i * 7) % 16) as f64 * 0.1).collect();
        let f = |v: &[f64]| -> f64 {
            let t = Tensor::from_slice(v, (1, 1, 4, 4), &dev).unwrap();
            let y = max_pool2(&t).unwrap();
            let w = Tensor::new(&[1.0f64, -2.0, 0.5, 3.0], &dev)
                .unwrap()
                .reshape((1, 1, 2, 2))
                .unwrap();
            (y * w).unwrap().sum_all().unwrap().to_scalar().unwrap()
        };
        let x = Var::from_slice(&x0, (1, 1, 4, 4), &dev).unwrap();
        let w = Tensor::new(&[1.0f64, -2.0, 0.5, 3.0], &dev)
            .unwrap()
            .reshape((1, 1, 2, 2))
            .unwrap();
        let g = (max_pool2(x.as_tensor()).unwrap() * w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let analytic: Vec<f64> = g.get(&x).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        for i in 0..16 {
            let (mut p, mut m) = (x0.clone(), x0.clone());
            p[i] += 1e-4;
            m[i] -= 1e-4;
            let fd = (f(&p) - f(&m)) / 2e-4;
            assert!(
                (fd - analytic[i]).abs() < 1e-6,
                "{i}: fd {fd} vs {}",
                analytic[i]
            );
        }
    }

    #[test]
    fn odd_sizes_are_refused() {
        let t = Tensor::zeros((1, 1, 5, 4), DType::F32, &Device::Cpu).unwrap();
        let e = max_pool2(&t).unwrap_err().to_string();
        assert!(e.contains("5x4"), "{e}");
    }
}
