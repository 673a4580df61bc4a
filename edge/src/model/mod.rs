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
//! - [`ref_net`]: the network (localisation net, CNN trunk, dense layers, LSTM, heads).
//! - [`refine`]: the T-iteration refinement loop from the placed mean pose.
//! - [`loss`]: the multi-task loss (visibility cross-entropy, visibility-masked offsets).
//! - [`weights`]: model files (safetensors + JSON description) and their loading.

pub mod config;
pub mod glimpse;
pub mod input;
pub mod loss;
pub mod ref_net;
pub mod refine;
pub mod sampler;
pub mod weights;
