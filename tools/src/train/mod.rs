//! Training of the pose models in `edge`: the optimiser, the data pipeline, the loop.
//!
//! - [`adam`]: Adam with a state that checkpoints and resumes exactly.

pub mod adam;
