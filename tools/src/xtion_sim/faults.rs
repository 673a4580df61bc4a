//! Fault injection for the Xtion simulator: what can go wrong on a real USB link and in a real
//! firmware, each switchable and drawn from one seeded random stream so a failing test replays
//! bit for bit.

use edge::ps1080::{NackCode, Opcode};

/// A misbehaviour of the control protocol, applied to the next `times` requests with `opcode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlFault {
    /// Answer with this NACK instead of the real reply.
    Nack {
        /// Requests affected.
        opcode: Opcode,
        /// The error word sent.
        code: NackCode,
        /// How many more requests it hits (`u32::MAX`: all).
        times: u32,
    },
    /// Do not answer at all (the host's reads time out).
    Silent {
        /// Requests affected.
        opcode: Opcode,
        /// How many more requests it hits.
        times: u32,
    },
    /// Send a reply carrying an older request id (as after a reply the host stopped waiting
    /// for), then the real one if `then_answer`.
    StaleReply {
        /// Requests affected.
        opcode: Opcode,
        /// How many more requests it hits.
        times: u32,
        /// Whether the real reply follows the stale one.
        then_answer: bool,
    },
    /// Answer with the request's id but another opcode.
    WrongOpcode {
        /// Requests affected.
        opcode: Opcode,
        /// How many more requests it hits.
        times: u32,
    },
}

impl ControlFault {
    pub(crate) fn opcode(&self) -> Opcode {
        match *self {
            Self::Nack { opcode, .. }
            | Self::Silent { opcode, .. }
            | Self::StaleReply { opcode, .. }
            | Self::WrongOpcode { opcode, .. } => opcode,
        }
    }

    pub(crate) fn times(&self) -> u32 {
        match *self {
            Self::Nack { times, .. }
            | Self::Silent { times, .. }
            | Self::StaleReply { times, .. }
            | Self::WrongOpcode { times, .. } => times,
        }
    }

    pub(crate) fn times_mut(&mut self) -> &mut u32 {
        match self {
            Self::Nack { times, .. }
            | Self::Silent { times, .. }
            | Self::StaleReply { times, .. }
            | Self::WrongOpcode { times, .. } => times,
        }
    }
}

/// Faults of the simulated link and firmware. The default injects none.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultConfig {
    /// Seed of the random stream every probabilistic fault draws from.
    pub seed: u64,
    /// Probability that a depth packet never reaches the host (its id is still used up).
    pub lost_packets: f64,
    /// Probability that one byte of a packet (header or payload) is flipped.
    pub corrupt_packets: f64,
    /// Probability that 1 to 64 garbage bytes precede a packet; a quarter of them hold a fake
    /// magic.
    pub garbage: f64,
    /// Probability that a bulk read returns a timeout without data.
    pub stalls: f64,
    /// Cut bulk transfers at random lengths instead of filling the host's buffer.
    pub split_transfers: bool,
    /// Unplug the device after this many frames have been sent (once).
    pub disconnect_after_frames: Option<u64>,
    /// Control-protocol faults, applied in order.
    pub control: Vec<ControlFault>,
}
