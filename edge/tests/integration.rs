//! The integration tests of `edge`, one test binary: each module is one
//! file of this directory (one binary builds and links once, not once per file).

#[path = "boot_epoch.rs"]
mod boot_epoch;
mod common;
#[path = "ps1080_control.rs"]
mod ps1080_control;
#[path = "ps1080_parser.rs"]
mod ps1080_parser;
#[path = "replay.rs"]
mod replay;
