//! Evaluation of the pose models with the ITOP protocol.
//!
//! - [`metric`]: per-joint precision, the paper's part rows, PCKh, the Markdown table.
//! - [`run`]: `tools eval` over an ITOP-format test set (outputs, predictions dump).
//! - [`plot`]: the PNG curves.

pub mod metric;
pub mod plot;
pub mod run;
