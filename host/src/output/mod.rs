//! Outputs for other systems: the JSON message types ([`json`]), the UDP stream that sends
//! them ([`udp`]), the MQTT publisher ([`mqtt`]) with its Home Assistant discovery ([`ha`]), and the webhook deliveries ([`webhook`]). The dashboard ([`crate::dashboard`])
//! reuses the same message types over its WebSocket.
//!
//! Consumers only read the broadcast channels of [`crate::service::Outputs`]: an output that
//! falls behind skips updates and never slows fusion.

pub mod ha;
pub mod json;
pub mod mqtt;
pub mod udp;
pub mod webhook;

/// Installs rustls's process-wide crypto provider (once; later calls do nothing): *ring*,
/// which builds with the C compiler alone, where aws-lc-rs would add a long CMake build on
/// small machines. *ring* has no post-quantum key exchange, hence rustls's deprecation.
pub fn install_tls_provider() {
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let _ = provider.install_default();
}
