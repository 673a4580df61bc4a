//! Benchmarks reported by `tools bench ...` (figures, never assertions).
//!
//! - [`model`]: the pose model's inference and training cost.
//! - [`edge`]: the unit's path per frame, stage by stage.

pub mod edge;
pub mod model;
