//! Benchmarks reported by `tools bench ...` (figures, never assertions).
//!
//! - [`model`]: the pose model's inference and training cost.

pub mod model;
