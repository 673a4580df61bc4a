//! The pose model of Haque et al. (ECCV 2016), "REF": glimpses around each joint, a learned 3D
//! spatial-transformer embedding, a CNN, an LSTM and iterative, visibility-gated error feedback.
//!
//! This module owns the network and its building blocks; training and evaluation drivers live in
//! `tools` and call into it, so the unit runs exactly the code that was trained.
//!
//! - [`sampler`]: the differentiable trilinear sampler fused with the depth projection.

pub mod sampler;
