//! The integration tests of `host`, one test binary: each module is one
//! file of this directory (one binary builds and links once, not once per file). The tests
//! that need simulated units are in the workspace's `tests` crate (`tests/tests/host_sim/`).

#[path = "enroll.rs"]
mod enroll;
#[path = "logs.rs"]
mod logs;
