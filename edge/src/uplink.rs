//! The unit's side of the wire: sealed `Uplink` frames to the host over UDP, and the host's
//! `Downlink` requests (clock exchange, hello) read without blocking.
//!
//! Nothing is buffered: a frame that cannot be sent now (host down, network unreachable) is
//! counted and dropped, so a unit that loses its host keeps running in constant memory and is
//! current again the moment the host returns.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};

use protocol::{
    open_frame, Direction, Downlink, Peer, Sealer, SinglePeer, UnitId, UnitKey, Uplink,
};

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

/// The link to one host.
pub struct Link {
    socket: UdpSocket,
    host: SocketAddr,
    sealer: Sealer<Uplink>,
    downlink: SinglePeer,
    /// Counters.
    pub stats: LinkStats,
}

impl Link {
    /// Binds `bind` and prepares frames for `host` as `unit` in boot `epoch`.
    ///
    /// # Errors
    /// The socket cannot be bound.
    pub fn new(
        bind: SocketAddr,
        host: SocketAddr,
        key: UnitKey,
        unit: UnitId,
        epoch: u32,
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(bind)?;
        socket.set_nonblocking(true)?;
        Ok(Link {
            socket,
            host,
            downlink: SinglePeer {
                unit,
                peer: Peer::new(&key, Direction::Downlink),
            },
            sealer: Sealer::new(key, unit, epoch),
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

    /// Seals and sends `msg`; returns whether it left the unit. Failures are counted, never
    /// retried (see the module docs).
    pub fn send(&mut self, msg: &Uplink) -> bool {
        let frame = match self.sealer.seal_to_vec(msg) {
            Ok(f) => f,
            Err(e) => {
                tracing::error!("sealing an uplink frame failed: {e}");
                self.stats.send_errors += 1;
                return false;
            }
        };
        match self.socket.send_to(&frame, self.host) {
            Ok(_) => {
                self.stats.sent += 1;
                true
            }
            Err(e) => {
                if self.stats.send_errors % 100 == 0 {
                    tracing::warn!(
                        "uplink to {} failed: {e} (counting, not buffering)",
                        self.host
                    );
                }
                self.stats.send_errors += 1;
                false
            }
        }
    }

    /// The next valid downlink request waiting, if any (never blocks). Invalid datagrams are
    /// counted and skipped.
    pub fn poll(&mut self) -> Option<Downlink> {
        let mut buf = [0u8; 2048];
        loop {
            match self.socket.recv_from(&mut buf) {
                Ok((n, _from)) => match open_frame::<Downlink, _>(&mut self.downlink, &buf[..n]) {
                    Ok(f) => {
                        self.stats.received += 1;
                        return Some(f.message);
                    }
                    Err(e) => {
                        tracing::debug!("downlink datagram rejected: {e}");
                        self.stats.rejected += 1;
                    }
                },
                // ICMP "port unreachable" from an earlier send shows up here on Linux: not a
                // datagram, keep reading.
                Err(e) if e.kind() == ErrorKind::ConnectionRefused => continue,
                Err(_) => return None,
            }
        }
    }
}
