//! The REF network: spatial-transformer embedding of each joint's glimpse, a CNN trunk over the
//! stacked embeddings, dense layers, an LSTM, and the visibility and offset heads.
//!
//! Haque et al., *Towards Viewpoint Invariant 3D Human Pose Estimation*, ECCV 2016, Section 3.
//! One call of [`RefNet::step`] is one refinement iteration; the loop that cuts new glimpses at
//! the updated pose lives in [`super::refine`].
//!
//! Tensor names follow the struct tree (`loc.conv0.weight`, `trunk.s1c0.bias`, `lstm.w_ih`,
//! `vis.weight`, ...), so one constructor serves safetensors at inference, a `VarMap` in training
//! and zeros in tests.

use std::collections::HashMap;

use candle_core::quantized::{QMatMul, QTensor};
use candle_core::{Module, Result, Tensor, D};
use candle_nn::{Init, Linear, VarBuilder};

use super::bias_relu::bias_relu;
use super::config::{Config, Feedback, JOINTS};
use super::conv::conv3x3;
use super::dense::Dense;
use super::engine;
use super::pool::max_pool2;
use super::sampler;

/// A 3x3 convolution (padding 1) always followed by its bias and a ReLU, fused in
/// [`bias_relu`], computed by [`conv3x3`]. Parameters and their initialisation are candle-nn's `conv2d`.
struct Conv3 {
    weight: Tensor,
    bias: Tensor,
}

impl Conv3 {
    fn new(cin: usize, cout: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(
            (cout, cin, 3, 3),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_NORMAL,
        )?;
        let bound = 1. / (cin as f64).sqrt();
        let bias = vb.get_with_hints(
            cout,
            "bias",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        Ok(Conv3 { weight, bias })
    }

    /// `relu(conv(x) + b)`.
    fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        bias_relu(&conv3x3(x, &self.weight)?, &self.bias)
    }
}

/// The localisation network: conv-ReLU-pool blocks and a dense layer to the 12 parameters of a
/// 3D affine transform, initialised to the identity.
struct LocNet {
    convs: Vec<Conv3>,
    fc: Dense,
}

impl LocNet {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let mut convs = Vec::new();
        let mut cin = 2; // relative depth and valid fraction
        for (i, &c) in cfg.loc_channels.iter().enumerate() {
            convs.push(Conv3::new(cin, c, vb.pp(format!("conv{i}")))?);
            cin = c;
        }
        let side = cfg.glimpse.size >> cfg.loc_channels.len();
        let fin = cin * side * side;
        // Zero-initialised and read as a deviation from the identity (see `forward`), so
        // training starts from the plain depth sum, as the paper's identity initialisation.
        let w = vb.get_with_hints((12, fin), "fc.weight", Init::Const(0.0))?;
        let b = vb.get_with_hints(12, "fc.bias", Init::Const(0.0))?;
        Ok(LocNet {
            convs,
            fc: Dense::F32(Linear::new(w, Some(b))),
        })
    }

    /// (N, 2, G, G) glimpses -> (N, 3, 4) transforms.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for c in &self.convs {
            h = max_pool2(&c.forward_relu(&h)?)?;
        }
        let n = h.dim(0)?;
        let theta = self.fc.forward(&h.flatten_from(1)?)?;
        let id = Tensor::new(
            &[1f32, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0.],
            x.device(),
        )?
        .to_dtype(x.dtype())?;
        theta.broadcast_add(&id)?.reshape((n, 3, 4))
    }
}

/// The trunk: VGG-style stages of 3x3 convolutions, each stage ending in a 2x2 max-pool.
struct Trunk {
    stages: Vec<Vec<Conv3>>,
    dense: Vec<Dense>,
}

impl Trunk {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let mut cin = cfg.trunk_channels();
        let mut stages = Vec::new();
        for (s, &(c, n)) in cfg.cnn_stages.iter().enumerate() {
            let mut convs = Vec::new();
            for i in 0..n {
                convs.push(Conv3::new(cin, c, vb.pp(format!("s{s}c{i}")))?);
                cin = c;
            }
            stages.push(convs);
        }
        let side = cfg.glimpse.size >> cfg.cnn_stages.len();
        let mut fin = cin * side * side;
        let mut dense = Vec::new();
        for (i, &w) in cfg.dense.iter().enumerate() {
            dense.push(Dense::F32(candle_nn::linear(
                fin,
                w,
                vb.pp(format!("fc{i}")),
            )?));
            fin = w;
        }
        Ok(Trunk { stages, dense })
    }

    /// (B, C, G, G) -> (B, dense[-1]).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for stage in &self.stages {
            for c in stage {
                h = c.forward_relu(&h)?;
            }
            h = max_pool2(&h)?;
        }
        let mut h = h.flatten_from(1)?;
        for d in &self.dense {
            h = d.forward(&h)?.relu()?;
        }
        Ok(h)
    }
}

/// A single-layer LSTM cell with weights stored (in, 4h) so both passes are plain matmuls
/// (about 1.8x faster to train than candle-nn's transposed layout). Gate order i, f, g, o.
struct Lstm {
    w_ih: LstmWeight,
    w_hh: LstmWeight,
    bias: Tensor,
    hidden: usize,
}

/// An LSTM weight: f32 stored (in, 4h) for plain matmuls in training, or quantised (4h, in)
/// as `QMatMul` wants it.
enum LstmWeight {
    F32(Tensor),
    Quant(QMatMul),
}

impl LstmWeight {
    fn apply(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            LstmWeight::F32(w) => x.matmul(w),
            LstmWeight::Quant(q) => q.forward(x),
        }
    }
}

/// The LSTM's hidden and cell state, (B, hidden) each.
#[derive(Clone, Debug)]
pub struct LstmState {
    /// Hidden state h.
    pub h: Tensor,
    /// Cell state c.
    pub c: Tensor,
}

impl Lstm {
    fn new(input: usize, hidden: usize, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (hidden as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let w_ih = vb.get_with_hints((input, 4 * hidden), "w_ih", init)?;
        let w_hh = vb.get_with_hints((hidden, 4 * hidden), "w_hh", init)?;
        let bias = vb.get_with_hints(4 * hidden, "bias", Init::Const(0.0))?;
        Ok(Lstm {
            w_ih: LstmWeight::F32(w_ih),
            w_hh: LstmWeight::F32(w_hh),
            bias,
            hidden,
        })
    }

    fn step(&self, x: &Tensor, state: Option<&LstmState>) -> Result<LstmState> {
        let b = x.dim(0)?;
        let mut gates = self.w_ih.apply(x)?.broadcast_add(&self.bias)?;
        if let Some(s) = state {
            gates = (gates + self.w_hh.apply(&s.h)?)?;
        }
        let h = self.hidden;
        let i = candle_nn::ops::sigmoid(&gates.narrow(1, 0, h)?)?;
        // A constant +1 on the forget gate keeps the memory open early in training.
        let f = candle_nn::ops::sigmoid(&(gates.narrow(1, h, h)? + 1.0)?)?;
        let g = gates.narrow(1, 2 * h, h)?.tanh()?;
        let o = candle_nn::ops::sigmoid(&gates.narrow(1, 3 * h, h)?)?;
        let c = match state {
            Some(s) => ((f * &s.c)? + (i * g)?)?,
            None => (i * g)?,
        };
        let hn = (o * c.tanh()?)?;
        debug_assert_eq!(hn.dims(), &[b, h]);
        Ok(LstmState { h: hn, c })
    }
}

/// What one iteration predicts.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// Visibility logits, (B, J).
    pub vis_logits: Tensor,
    /// Offsets delta, (B, J, 3), metres.
    pub delta: Tensor,
    /// The recurrent state to pass to the next iteration (recurrent feedback only).
    pub state: Option<LstmState>,
}

/// The network.
pub struct RefNet {
    cfg: Config,
    loc: Option<LocNet>,
    trunk: Trunk,
    lstm: Option<Lstm>,
    vis: Dense,
    delta: Dense,
}

impl RefNet {
    /// Builds the network; tensors come from (or are created in) `vb`.
    ///
    /// # Errors
    /// An invalid configuration, or a tensor missing or of the wrong shape in `vb` (the error
    /// names the tensor).
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        cfg.validate().map_err(candle_core::Error::Msg)?;
        let loc = if cfg.spatial_transformer && cfg.input == super::config::InputKind::Glimpse {
            Some(LocNet::new(cfg, vb.pp("loc"))?)
        } else {
            None
        };
        let trunk = Trunk::new(cfg, vb.pp("trunk"))?;
        let feat = cfg.dense.last().copied().unwrap_or(1);
        let (lstm, head_in) = if cfg.feedback == Feedback::Recurrent {
            (
                Some(Lstm::new(feat, cfg.hidden, vb.pp("lstm"))?),
                cfg.hidden,
            )
        } else {
            (None, feat)
        };
        let vis = candle_nn::linear(head_in, JOINTS, vb.pp("vis"))?;
        // Small initial offsets: the first iterations should not throw the pose away.
        let dw = vb.get_with_hints(
            (3 * JOINTS, head_in),
            "delta.weight",
            Init::Randn {
                mean: 0.0,
                stdev: 1e-3,
            },
        )?;
        let db = vb.get_with_hints(3 * JOINTS, "delta.bias", Init::Const(0.0))?;
        Ok(RefNet {
            cfg: cfg.clone(),
            loc,
            trunk,
            lstm,
            vis: Dense::F32(vis),
            delta: Dense::F32(Linear::new(dw, Some(db))),
        })
    }

    /// Replaces the dense and LSTM weights named in `q` (tensor names as in the safetensors
    /// file; LSTM weights transposed to (4h, in)) by quantised ones, for inference. Returns how
    /// many layers were replaced; tensors of f32 / f16 dtype are left as they are.
    ///
    /// # Errors
    /// A tensor whose shape does not fit its layer (named).
    pub fn quantize_from(&mut self, mut q: HashMap<String, QTensor>) -> Result<usize> {
        use candle_core::quantized::GgmlDType;
        let mut take = |name: &str| {
            q.remove(name)
                .filter(|t| !matches!(t.dtype(), GgmlDType::F32 | GgmlDType::F16))
        };
        let mut dense: Vec<(&mut Dense, String)> = Vec::new();
        if let Some(loc) = &mut self.loc {
            dense.push((&mut loc.fc, "loc.fc.weight".into()));
        }
        for (i, d) in self.trunk.dense.iter_mut().enumerate() {
            dense.push((d, format!("trunk.fc{i}.weight")));
        }
        dense.push((&mut self.vis, "vis.weight".into()));
        dense.push((&mut self.delta, "delta.weight".into()));
        let mut n = 0;
        for (layer, name) in dense {
            if let Some(t) = take(&name) {
                *layer = layer
                    .with_quantized(t)
                    .map_err(|e| candle_core::Error::Msg(format!("{name}: {e}")))?;
                n += 1;
            }
        }
        if let Some(l) = &mut self.lstm {
            for (w, name) in [(&mut l.w_ih, "lstm.w_ih"), (&mut l.w_hh, "lstm.w_hh")] {
                if let Some(t) = take(name) {
                    *w = LstmWeight::Quant(QMatMul::from_qtensor(t)?);
                    n += 1;
                }
            }
        }
        Ok(n)
    }

    /// The configuration the network was built with.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The viewpoint-invariant embedding U of each glimpse: (N, G, G), scaled to [0, 1].
    ///
    /// `glimpses` is (N, 2, G, G) (relative depth / range, valid fraction), `volume` is
    /// (N, D, G, G) occupancy. Without the spatial transformer U is the plain depth sum.
    ///
    /// # Errors
    /// Shape mismatches.
    pub fn embed(&self, glimpses: &Tensor, volume: &Tensor) -> Result<Tensor> {
        let d = self.cfg.depth_bins as f64;
        let u = match &self.loc {
            Some(loc) => sampler::project(volume, &loc.forward(glimpses)?)?,
            None => volume.sum(1)?,
        };
        u / d
    }

    /// One refinement iteration on trunk input `x` (B, C, G, G).
    ///
    /// # Errors
    /// Shape mismatches.
    pub fn step(&self, x: &Tensor, state: Option<&LstmState>) -> Result<StepOutput> {
        let b = x.dim(0)?;
        let feat = self.trunk.forward(x)?;
        let (head_in, state) = match &self.lstm {
            Some(l) => {
                let s = l.step(&feat, state)?;
                (s.h.clone(), Some(s))
            }
            None => (feat, None),
        };
        let vis_logits = self.vis.forward(&head_in)?;
        let delta = self.delta.forward(&head_in)?.reshape((b, JOINTS, 3))?;
        Ok(StepOutput {
            vis_logits,
            delta,
            state,
        })
    }
}

/// A tensor's values as f32, row-major.
fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?
        .to_dtype(candle_core::DType::F32)?
        .to_vec1()
}

/// A quantised (or plain) weight matrix as f32 values.
fn qvalues(q: &QMatMul) -> Result<Vec<f32>> {
    match q {
        QMatMul::QTensor(t) => values(&t.dequantize(&candle_core::Device::Cpu)?),
        QMatMul::Tensor(t) | QMatMul::TensorF16(t) => values(t),
    }
}

impl Dense {
    /// The layer for the engine: weights (out, in) and bias as f32 (dequantised if quantised).
    fn export(&self) -> Result<engine::Linear> {
        let (weight, bias) = match self {
            Dense::F32(l) => (values(l.weight())?, l.bias().map(values).transpose()?),
            Dense::Quant { weight, bias } => {
                (qvalues(weight)?, bias.as_ref().map(values).transpose()?)
            }
        };
        engine_linear(weight, bias)
    }
}

fn engine_linear(weight: Vec<f32>, bias: Option<Vec<f32>>) -> Result<engine::Linear> {
    let outs = bias.as_ref().map_or(0, Vec::len);
    if outs == 0 || weight.len() % outs != 0 {
        candle_core::bail!("engine: a dense layer without its bias");
    }
    Ok(engine::Linear {
        ins: weight.len() / outs,
        outs,
        weight,
        bias: bias.unwrap_or_default(),
    })
}

impl Conv3 {
    fn export(&self) -> Result<engine::Conv> {
        let (cout, cin, _, _) = self.weight.dims4()?;
        Ok(engine::Conv::new(
            values(&self.weight)?,
            values(&self.bias)?,
            cin,
            cout,
        ))
    }
}

impl LstmWeight {
    /// (4h, in) values: the f32 weight is stored (in, 4h) for training.
    fn export(&self) -> Result<Vec<f32>> {
        match self {
            LstmWeight::F32(w) => values(&w.t()?.contiguous()?),
            LstmWeight::Quant(q) => qvalues(q),
        }
    }
}

impl RefNet {
    /// The network as the unit's engine runs it (the same weights; quantised layers
    /// dequantised).
    ///
    /// # Errors
    /// The heatmap input (not run by the engine), tensor errors.
    pub fn engine(&self) -> Result<engine::Engine> {
        let loc = match &self.loc {
            Some(l) => Some(engine::LocParams {
                convs: l.convs.iter().map(Conv3::export).collect::<Result<_>>()?,
                fc: l.fc.export()?,
            }),
            None => None,
        };
        let stages = self
            .trunk
            .stages
            .iter()
            .map(|s| s.iter().map(Conv3::export).collect::<Result<Vec<_>>>())
            .collect::<Result<_>>()?;
        let dense = self
            .trunk
            .dense
            .iter()
            .map(Dense::export)
            .collect::<Result<_>>()?;
        let lstm = match &self.lstm {
            Some(l) => {
                let bias = values(&l.bias)?;
                let zeros = vec![0f32; bias.len()];
                Some(engine::Lstm {
                    w_ih: engine_linear(l.w_ih.export()?, Some(bias))?,
                    w_hh: engine_linear(l.w_hh.export()?, Some(zeros))?,
                    hidden: l.hidden,
                })
            }
            None => None,
        };
        let params = engine::Params {
            loc,
            stages,
            dense,
            lstm,
            vis: self.vis.export()?,
            delta: self.delta.export()?,
        };
        engine::Engine::new(&self.cfg, params)
    }
}

/// Sigmoid visibility from logits, as used to gate the offsets.
///
/// # Errors
/// Tensor errors.
pub fn visibility(logits: &Tensor) -> Result<Tensor> {
    candle_nn::ops::sigmoid(logits)
}

/// The gate of each joint's step: `beta + (1 - beta) alpha`, or alpha itself for the paper's
/// gate (beta = 0, computed exactly as before).
///
/// # Errors
/// Tensor errors.
pub fn gate(alpha: &Tensor, floor: f32) -> Result<Tensor> {
    if floor == 0.0 {
        return Ok(alpha.clone());
    }
    (alpha * f64::from(1.0 - floor))? + f64::from(floor)
}

/// `y_t = y_{t-1} + g (.) delta`, broadcasting the gate g (see [`gate`]) over the 3
/// coordinates.
///
/// # Errors
/// Shape mismatches.
pub fn apply_feedback(y_prev: &Tensor, gate: &Tensor, delta: &Tensor) -> Result<Tensor> {
    y_prev + delta.broadcast_mul(&gate.unsqueeze(D::Minus1)?)?
}

/// Number of parameters in a var map (for reports).
pub fn parameter_count(vars: &candle_nn::VarMap) -> usize {
    vars.all_vars().iter().map(|v| v.elem_count()).sum()
}
