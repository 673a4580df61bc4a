//! The unit's socket to its host: sealed datagrams out, the host's datagrams in, without
//! blocking. What goes into the datagrams is the [`crate::session::UnitSession`]'s business.
//!
//! Nothing is buffered: a frame that cannot be sent now (host down, network unreachable) is
//! counted and dropped, so a unit that loses its host keeps running in constant memory and is
//! current again the moment the host returns.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};

/// Counters of the link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames handed to the network.
    pub sent: u64,
    /// Frames the network refused (counted, dropped).
    pub send_errors: u64,
    /// Downlink frames accepted.
    pub received: u64,
    /// Downlink datagrams rejected (bad tag, replay, unknown unit, malformed).
    pub rejected: u64,
}

/// The socket to one host.
pub struct Link {
    socket: UdpSocket,
    host: SocketAddr,
    /// Counters (`received` and `rejected` are the session's to fill in).
    pub stats: LinkStats,
}

impl Link {
    /// Binds `bind` for sending to `host`.
    ///
    /// # Errors
    /// The socket cannot be bound.
    pub fn new(bind: SocketAddr, host: SocketAddr) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(bind)?;
        socket.set_nonblocking(true)?;
        Ok(Link {
            socket,
            host,
            stats: LinkStats::default(),
        })
    }

    /// The local address (to point a test host at).
    ///
    /// # Errors
    /// The socket has no address.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Sends every datagram of `out` (emptying it). Failures are counted, never retried (see
    /// the module docs).
    pub fn send_all(&mut self, out: &mut Vec<Vec<u8>>) {
        for frame in out.drain(..) {
            match self.socket.send_to(&frame, self.host) {
                Ok(_) => self.stats.sent += 1,
                Err(e) => {
                    if self.stats.send_errors % 100 == 0 {
                        tracing::warn!(
                            "uplink to {} failed: {e} (counting, not buffering)",
                            self.host
                        );
                    }
                    self.stats.send_errors += 1;
                }
            }
        }
    }

    /// The next datagram waiting, if any (never blocks), into `buf`; its length.
    pub fn recv(&mut self, buf: &mut [u8]) -> Option<usize> {
        loop {
            match self.socket.recv_from(buf) {
                Ok((n, _from)) => return Some(n),
                // ICMP "port unreachable" from an earlier send shows up here on Linux: not a
                // datagram, keep reading.
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => continue,
                Err(_) => return None,
            }
        }
    }
}
