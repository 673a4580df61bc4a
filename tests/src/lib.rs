//! Workspace integration tests: simulated ceiling units, the network on loopback and the host,
//! end to end. The tests themselves are in `tests/tests/` (the simulations they drive are
//! `tools::sim`); this library holds what they share.

pub mod programs;
