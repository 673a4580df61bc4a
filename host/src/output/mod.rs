//! Outputs for other systems: the JSON message types ([`json`]) and the UDP stream that
//! sends them ([`udp`]). The dashboard reuses the same message types over its WebSocket.
//!
//! Consumers only read the broadcast channels of [`crate::service::Outputs`]: an output that
//! falls behind skips updates and never slows fusion.

pub mod json;
pub mod udp;
