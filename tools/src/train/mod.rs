//! Training of the pose models in `edge`: the optimiser, the data pipeline, the loop.
//!
//! - [`adam`]: Adam with a state that checkpoints and resumes exactly.
//! - [`init`]: seeded, order-independent parameter initialisation.
//! - [`sample`]: training examples from the synthetic world, centroids, the mean pose.
//! - [`run`]: the training loop, checkpoints and exact resume.
//! - [`cli`]: the `tools train` command line.

pub mod adam;
pub mod augment;
pub mod cli;
pub mod files;
pub mod init;
pub mod run;
pub mod sample;
