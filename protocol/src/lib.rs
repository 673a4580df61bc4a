//! The ceiling-pose wire format, shared by edge units and the host.
//!
//! This crate is the interface document: message types, the frame layout, sealing, replay
//! windows and stream framing. It does no I/O, never allocates, and never panics on input.
//!
//! ```text
//!  unit                                                     host
//!  Uplink msg ─ postcard ─ seal(unit key, ↑) ── UDP/COBS ──▶ open_frame(keyring) ─ Uplink msg
//!  Downlink msg ◀─ open_frame(single peer) ◀── UDP ── seal(unit key, ↓) ─ Downlink msg
//! ```
//!
//! # Frames
//! `header (13 bytes) || ChaCha20-Poly1305(payload) || tag (16 bytes)`, the header in clear but
//! authenticated; see [`header`] and [`seal`]. The nonce is (unit id, boot epoch, sequence),
//! and each direction has its own subkey, so a nonce never repeats as long as a unit bumps its
//! persisted boot epoch on every boot (and when a sequence counter runs out). Every frame fits
//! one 508-byte UDP payload ([`MAX_UDP_PAYLOAD`]); this is checked at compile time.
//!
//! # Boot epochs
//! Each sender's epoch is a counter it **persists and bumps** before it seals the first frame
//! of a start: read the state file, add one, write it to a temporary file, fsync it, rename it
//! over the old one and fsync the directory; only then seal. The wall clock plays no part (a
//! board without a real-time clock boots with the same time again, and two starts within a
//! second would share an epoch and so repeat nonces). A missing, unreadable or unwritable
//! state file is an error, never a guess: a lost file means the key's nonce history is lost,
//! and the unit is enrolled again with a new key. The unit keeps its epoch in its state
//! directory (`edge::epoch`), the host its downlink epoch (`host::state`). A sender whose
//! sequence counter runs out ([`Error::SequenceExhausted`]) bumps its epoch the same way.
//!
//! Replay windows live in memory, so a receiver that restarts loses them. The host therefore
//! also persists, per unit, the highest epoch it accepted (written before the first frame of
//! a new epoch is accepted), and after a restart refuses everything of that epoch or earlier
//! ([`ReplayKind::ClosedEpoch`], [`Peer::resuming`]) and answers such an authentic frame with
//! [`Downlink::StartEpoch`]: the unit bumps its epoch and is accepted at once. A captured frame
//! can thus never be replayed into a later host run. A unit's own restart needs nothing of the
//! kind: its new epoch is higher than any the host has seen. Downlink replays into a unit that
//! restarted are possible but harmless (a clock request answered, a `Hello` sent, an epoch
//! started early).
//!
//! # Versioning
//! The header carries `major.minor`. Within one major version:
//! - a minor version may only **append** fields at the end of a top-level message struct, or
//!   append variants to [`Uplink`] / [`Downlink`], or define new codes of the open `u8` codes
//!   ([`SensorState`], [`ModelFamily`]);
//! - a receiver **decodes** frames of a newer minor version, ignoring the appended bytes after
//!   the fields it knows, and keeps unknown open codes as they are;
//! - a message kind it does not know is refused with
//!   [`Malformed::UnknownMessage`], naming the kind;
//! - for its own minor version, trailing bytes are an error ([`Malformed::TrailingBytes`]).
//!
//! Anything else (reordering, removing or changing a field, changing nested types such as
//! [`Person`]) needs a new major version, which older receivers refuse with
//! [`Error::UnsupportedVersion`], naming the version seen.
//!
//! # Features
//! - `std`: `Sealer::seal_to_vec` and a [`Keyring`] for `std::collections::HashMap`.
//! - `defmt`: `defmt::Format` on every public type.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod error;
pub mod header;
pub mod joints;
pub mod msg;
pub mod replay;
pub mod seal;
pub mod stream;
pub mod time;

use postcard::experimental::max_size::MaxSize;

pub use error::{Error, Malformed, ReplayKind};
pub use header::{Header, UnitId, HEADER_LEN, MAGIC};
pub use joints::{Joint, Joints, VisibilityMask, BONES, JOINT_COUNT};
pub use msg::{
    Direction, Downlink, Hello, Intrinsics, Message, ModelFamily, ModelVersion, Person, SemVer,
    SensorState, Skeletons, Status, TimeRequest, TimeResponse, Uplink, MAX_PEOPLE,
};
pub use replay::{ReplayWindow, REPLAY_WINDOW};
pub use seal::{
    decode_payload, open, open_frame, seal_payload, seal_with_header, Frame, Keyring, Peer, Sealer,
    SinglePeer, UnitKey, MIN_FRAME_LEN, TAG_LEN,
};
pub use stream::{cobs_encode, CobsDecoder, MAX_COBS_RECORD};
pub use time::TimeSample;

/// A protocol version, `major.minor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Version {
    /// Incompatible changes.
    pub major: u8,
    /// Compatible, append-only changes.
    pub minor: u8,
}

/// The version this build writes.
pub const VERSION: Version = Version { major: 1, minor: 1 };

/// Largest UDP payload that is never fragmented on any IPv4 path (576-byte minimum
/// reassembly size less the IP and UDP headers).
pub const MAX_UDP_PAYLOAD: usize = 508;

/// Longest uplink frame this version can produce.
pub const MAX_UPLINK_FRAME: usize = HEADER_LEN + Uplink::POSTCARD_MAX_SIZE + TAG_LEN;

/// Longest downlink frame this version can produce.
pub const MAX_DOWNLINK_FRAME: usize = HEADER_LEN + Downlink::POSTCARD_MAX_SIZE + TAG_LEN;

// The compile-time proof that the largest frame of either direction fits one datagram.
const _: () = assert!(MAX_UPLINK_FRAME <= MAX_UDP_PAYLOAD);
const _: () = assert!(MAX_DOWNLINK_FRAME <= MAX_UDP_PAYLOAD);
