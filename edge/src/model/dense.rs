//! A dense layer that is either f32 (training, and the reference at inference) or quantised
//! (GGUF weights on the unit: Q8_0 or a 4-bit K-quant through candle's `QMatMul`).

use candle_core::quantized::{QMatMul, QTensor};
use candle_core::{Module, Result, Tensor};
use candle_nn::Linear;

/// `y = x W^T + b`.
#[derive(Debug, Clone)]
pub enum Dense {
    /// Full precision, differentiable.
    F32(Linear),
    /// Quantised weights (inference only), f32 bias.
    Quant {
        /// The weights, (out, in) as candle stores them.
        weight: QMatMul,
        /// The bias.
        bias: Option<Tensor>,
    },
}

impl Dense {
    /// Applies the layer to (N, in).
    ///
    /// # Errors
    /// Shape mismatches.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            Dense::F32(l) => l.forward(x),
            Dense::Quant { weight, bias } => {
                let y = weight.forward(x)?;
                match bias {
                    Some(b) => y.broadcast_add(b),
                    None => Ok(y),
                }
            }
        }
    }

    /// This layer with its weights replaced by `q` (same shape, any GGUF dtype); the bias
    /// stays f32.
    ///
    /// # Errors
    /// A shape that differs from the layer's.
    pub fn with_quantized(&self, q: QTensor) -> Result<Dense> {
        let (weight, bias) = match self {
            Dense::F32(l) => (l.weight().dims().to_vec(), l.bias().cloned()),
            Dense::Quant { bias, .. } => (q.shape().dims().to_vec(), bias.clone()),
        };
        if q.shape().dims() != weight.as_slice() {
            candle_core::bail!(
                "quantised weight of shape {:?} for a layer of {:?}",
                q.shape().dims(),
                weight
            );
        }
        Ok(Dense::Quant {
            weight: QMatMul::from_qtensor(q)?,
            bias,
        })
    }

    /// Whether the weights are quantised.
    pub fn is_quantized(&self) -> bool {
        matches!(self, Dense::Quant { .. })
    }
}
