//! `tools ward-eval`: randomized ward scenarios in simulated time through the real unit and
//! host code, scored as a ward buys the system: tracking (CLEAR-MOT, IDF1), fused accuracy
//! against the best single view, and the alarms (recall, precision, latency, false alarms).
//!
//! - [`mot`]: CLEAR-MOT and the identity measures, from their papers' definitions.

pub mod mot;
