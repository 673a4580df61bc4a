//! Benchmarks reported by `tools bench ...` (figures, never assertions).
//!
//! - [`model`]: the pose model's inference and training cost.
//! - [`edge`]: the unit's path per frame, stage by stage, and [`unpack`] (its pixel unpacker against C).
//! - [`unit_rss`]: the unit binary's resident set while it runs (printed by `bench edge`).
//! - [`baselines`]: training and inference time of the tree baselines (RTW, forest).
//! - [`host`]: the host's throughput and added latency on simulated units.

pub mod baselines;
pub mod edge;
pub mod host;
pub mod model;
pub mod unit_rss;
pub mod unpack;
