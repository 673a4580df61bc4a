//! The pose model of Haque et al. (ECCV 2016), "REF": glimpses around each joint, a learned 3D
//! spatial-transformer embedding, a CNN, an LSTM and iterative, visibility-gated error feedback.
//!
//! This module owns the network and its building blocks; training and evaluation drivers live in
//! `tools` and call into it, so the unit runs exactly the code that was trained.
//!
//! - [`config`]: the `paper` and `edge` presets and the ablation switches.
//! - [`glimpse`]: retina-like glimpses cut from the depth image around each joint estimate.
//! - [`input`]: glimpses, occupancy volumes and heatmaps as input tensors.
//! - [`sampler`]: the differentiable trilinear sampler fused with the depth projection.
//! - [`conv`]: 3x3 convolutions as row-copy im2col and a matmul.
//! - [`dense`]: dense layers in f32 or quantised (GGUF).
//! - [`bias_relu`]: the fused per-channel bias and ReLU after every convolution.
//! - [`pool`]: 2x2 max-pooling with a correct, fast backward.
//! - [`ref_net`]: the network (localisation net, CNN trunk, dense layers, LSTM, heads).
//! - [`refine`]: the T-iteration refinement loop from the placed mean pose.
//! - [`loss`]: the multi-task loss (visibility cross-entropy, visibility-masked offsets).
//! - [`engine`]: the forward pass as the unit runs it, on plain buffers, from the same weights.
//! - [`estimator`]: the loaded model as the unit runs it, people in, skeletons out.
//! - [`gguf`]: the quantised model file (dense and LSTM weights Q8_0 / Q4K).
//! - [`weights`]: model files (safetensors + JSON description) and their loading.

pub mod bias_relu;
pub mod config;
pub mod conv;
mod cpu;
pub mod dense;
pub mod engine;
pub mod estimator;
pub mod gguf;
pub mod glimpse;
pub mod input;
pub mod loss;
pub mod pool;
pub mod ref_net;
pub mod refine;
pub mod sampler;
pub mod weights;
