//! `tools ward-eval`: randomized ward scenarios in simulated time through the real unit and
//! host code, scored as a ward buys the system: tracking (CLEAR-MOT, IDF1), fused accuracy
//! against the best single view, and the alarms (recall, precision, latency, false alarms).
//!
//! - [`scenario`]: the scenario families, randomized by seed, with what truly happens;
//! - [`mot`]: CLEAR-MOT and the identity measures, from their papers' definitions;
//! - [`score`]: one run scored as it happens (tracking, fused against single views, alarms);
//! - [`run`]: scenarios through the ward simulation (`crate::sim::ward`);
//! - [`report`]: the suite's figures, table, JSON and the check against recorded floors;
//! - [`cli`]: the command.

pub mod cli;
pub mod mot;
pub mod report;
pub mod run;
pub mod scenario;
pub mod score;
pub mod views;
