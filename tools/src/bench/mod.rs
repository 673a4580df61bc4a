//! Benchmarks reported by `tools bench ...` (figures, never assertions).
//!
//! - [`model`]: the pose model's inference and training cost.
//! - [`edge`]: the unit's path per frame, stage by stage.
//! - [`baselines`]: training and inference time of the tree baselines (RTW, forest).

pub mod baselines;
pub mod edge;
pub mod model;
