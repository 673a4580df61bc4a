//! `relu(x + b)` with a per-channel bias, fused, forward and backward written out.
//!
//! Every convolution in the network is followed by its bias and a ReLU. Through candle's autograd
//! the bias gradient of a (1, C, 1, 1) broadcast is a strided sum over three dimensions (one
//! division per element) and the ReLU is a separate pass each way; together they cost about a
//! tenth of a training step. Here the forward is one pass, and the backward masks the gradient
//! with the output in one pass and sums it per channel along contiguous rows.

use super::cpu::contiguous;
use candle_core::{backend::BackendStorage, CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use num_traits::Float;
use rayon::prelude::*;

/// `max(0, x[b, c, ..] + bias[c])` for `x` (B, C, H, W) and `bias` (C).
///
/// # Errors
/// Shape mismatches (named), dtypes other than f32 / f64.
pub fn bias_relu(x: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (_, c, _, _) = x.dims4()?;
    if bias.dims() != [c] {
        candle_core::bail!(
            "bias_relu: bias must be ({c}) for {c} channels, got {:?}",
            bias.dims()
        );
    }
    x.contiguous()?.apply_op2(&bias.contiguous()?, BiasRelu)
}

struct BiasRelu;

fn forward<F: Float + Send + Sync>(x: &[F], bias: &[F], plane: usize) -> Vec<F> {
    let c = bias.len();
    let mut out = vec![F::zero(); x.len()];
    out.par_chunks_mut(plane)
        .zip(x.par_chunks(plane))
        .enumerate()
        .for_each(|(i, (o, xp))| {
            let b = bias[i % c];
            for (o, &v) in o.iter_mut().zip(xp) {
                *o = (v + b).max(F::zero());
            }
        });
    out
}

/// The input gradient: `grad` where the output was positive.
fn mask<F: Float + Send + Sync>(res: &[F], grad: &[F]) -> Vec<F> {
    res.par_iter()
        .zip(grad.par_iter())
        .map(|(&r, &g)| if r > F::zero() { g } else { F::zero() })
        .collect()
}

impl CustomOp2 for BiasRelu {
    fn name(&self) -> &'static str {
        "bias-relu"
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
            (CpuStorage::F32(_), CpuStorage::F32(_)) => CpuStorage::F32(forward(
                contiguous::<f32>(s1, l1, "bias_relu")?,
                contiguous(s2, l2, "bias_relu")?,
                h * w,
            )),
            (CpuStorage::F64(_), CpuStorage::F64(_)) => CpuStorage::F64(forward(
                contiguous::<f64>(s1, l1, "bias_relu")?,
                contiguous(s2, l2, "bias_relu")?,
                h * w,
            )),
            _ => candle_core::bail!(
                "bias_relu: only f32 / f64 of one dtype, got {:?}",
                s1.dtype()
            ),
        };
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, c, h, w) = res.dims4()?;
        let dx = res.apply_op2_no_bwd(&grad_res.contiguous()?, &ReluMask)?;
        // Contiguous last-axis sum first (candle's fast path), then the small batch sum.
        let db = dx.reshape((b, c, h * w))?.sum(2)?.sum(0)?;
        Ok((Some(dx), Some(db)))
    }
}

struct ReluMask;

impl CustomOp2 for ReluMask {
    fn name(&self) -> &'static str {
        "bias-relu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => CpuStorage::F32(mask(
                contiguous::<f32>(s1, l1, "bias_relu")?,
                contiguous(s2, l2, "bias_relu")?,
            )),
            (CpuStorage::F64(_), CpuStorage::F64(_)) => CpuStorage::F64(mask(
                contiguous::<f64>(s1, l1, "bias_relu")?,
                contiguous(s2, l2, "bias_relu")?,
            )),
            _ => candle_core::bail!("bias_relu backward: mismatched or unsupported dtypes"),
        };
        Ok((out, l1.shape().clone()))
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

    #[test]
    fn matches_candle_autograd() {
        let x = Var::from_tensor(&rand64(&[2, 3, 4, 5])).unwrap();
        let b = Var::from_tensor(&rand64(&[3])).unwrap();
        let w = rand64(&[2, 3, 4, 5]);
        let ours = bias_relu(x.as_tensor(), b.as_tensor()).unwrap();
        let reference = x
            .as_tensor()
            .broadcast_add(&b.as_tensor().reshape((1, 3, 1, 1)).unwrap())
            .unwrap()
            .relu()
            .unwrap();
        let d: f64 = (&ours - &reference)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert_eq!(d, 0.0);
        let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (reference * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in [&x, &b] {
            let a: Vec<f64> = g1.get(v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let r: Vec<f64> = g2.get(v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            for (a, r) in a.iter().zip(&r) {
                assert!((a - r).abs() < 1e-12, "{a} vs {r}");
            }
        }
    }

    #[test]
    fn a_wrong_bias_shape_is_named() {
        let x = Tensor::zeros((1, 4, 2, 2), DType::F32, &Device::Cpu).unwrap();
        let b = Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap();
        let e = bias_relu(&x, &b).unwrap_err().to_string();
        assert!(e.contains("bias must be (4)"), "{e}");
    }
}
