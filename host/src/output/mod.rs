//! Outputs for other systems: the JSON message types ([`json`]), the UDP stream that sends
//! them ([`udp`]) and the MQTT publisher ([`mqtt`]). The dashboard ([`crate::dashboard`])
//! reuses the same message types over its WebSocket.
//!
//! Consumers only read the broadcast channels of [`crate::service::Outputs`]: an output that
//! falls behind skips updates and never slows fusion.

pub mod json;
pub mod mqtt;
pub mod udp;
