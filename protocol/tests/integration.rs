//! The integration tests of `protocol`, one test binary: each module is one
//! file of this directory (one binary builds and links once, not once per file).

#[path = "bad_input.rs"]
mod bad_input;
mod common;
#[path = "golden.rs"]
mod golden;
#[path = "roundtrip.rs"]
mod roundtrip;
#[path = "security.rs"]
mod security;
#[path = "size.rs"]
mod size;
#[path = "versioning.rs"]
mod versioning;
