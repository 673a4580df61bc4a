//! The one error type of the wire format: every way a frame can fail to seal, open or decode.
//!
//! Expected outcomes (a replay, an unknown unit) have their own variants so a receiver can count
//! them separately; nothing here allocates, and every variant carries the numbers that explain it.

use core::fmt;

use crate::header::UnitId;

/// Why a payload that authenticated correctly still could not be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Malformed {
    /// The payload ended in the middle of a field.
    UnexpectedEnd,
    /// The message kind (the payload's first varint) is not one this version knows.
    UnknownMessage {
        /// The kind number seen on the wire.
        kind: u32,
    },
    /// A varint ran past its type's width, or an `Option`/`bool` tag was not 0 or 1.
    BadEncoding,
    /// A field holds a value outside its allowed range: more people than the format allows,
    /// an inconsistent packed joint block, or visibility bits beyond joint 14.
    InvalidValue,
    /// Bytes follow the message in a frame of this receiver's own minor version.
    TrailingBytes {
        /// How many bytes were left over.
        extra: u16,
    },
}

impl fmt::Display for Malformed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Malformed::UnexpectedEnd => f.write_str("payload ends in the middle of a field"),
            Malformed::UnknownMessage { kind } => write!(f, "unknown message kind {kind}"),
            Malformed::BadEncoding => f.write_str("invalid varint, option or bool encoding"),
            Malformed::InvalidValue => f.write_str(
                "a field is out of range (people count, packed joints or visibility mask)",
            ),
            Malformed::TrailingBytes { extra } => {
                write!(f, "{extra} unexpected bytes after the message")
            }
        }
    }
}

/// Why a replayed or out-of-window frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ReplayKind {
    /// This exact sequence number was already accepted.
    Duplicate,
    /// The sequence number is older than the sliding window.
    TooOld,
    /// The frame belongs to an earlier boot epoch than one already seen.
    StaleEpoch,
    /// The frame belongs to an epoch the receiver closed when it restarted (its replay window
    /// for that epoch was lost, so nothing of it can be told apart from a replay); the sender
    /// must start a new epoch.
    ClosedEpoch,
}

/// Every failure of sealing, opening or decoding a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// The input ended before a complete frame: `needed` bytes at least, `got` present.
    Truncated {
        /// Minimum length for the part being read.
        needed: u16,
        /// Length actually present.
        got: u16,
    },
    /// The first byte is not the frame magic.
    BadMagic {
        /// The byte seen instead.
        found: u8,
    },
    /// The frame's major version differs from this build's.
    UnsupportedVersion {
        /// Major version on the wire.
        major: u8,
        /// Minor version on the wire.
        minor: u8,
    },
    /// No key is known for the unit named in the header.
    UnknownUnit {
        /// The unit id from the (unauthenticated) header.
        unit: UnitId,
    },
    /// The AEAD tag does not verify: forged, corrupted, or sealed under another key.
    BadTag,
    /// The frame authenticated but was already seen or is too old.
    Replay {
        /// Which replay rule refused it.
        kind: ReplayKind,
        /// Boot epoch from the header.
        epoch: u32,
        /// Sequence number from the header.
        seq: u32,
    },
    /// The payload authenticated but does not decode.
    Malformed(Malformed),
    /// The frame is longer than the format allows.
    FrameTooLong {
        /// Length seen.
        len: u16,
        /// Maximum allowed.
        max: u16,
    },
    /// The output buffer cannot hold the encoded frame.
    BufferTooSmall {
        /// Bytes required.
        needed: u16,
        /// Bytes available.
        got: u16,
    },
    /// The sequence counter reached its end: start a new boot epoch before sealing more.
    SequenceExhausted,
    /// A COBS-framed record does not decode.
    BadCobs,
}

impl From<Malformed> for Error {
    fn from(m: Malformed) -> Self {
        Error::Malformed(m)
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Truncated { needed, got } => {
                write!(
                    f,
                    "truncated frame: need at least {needed} bytes, got {got}"
                )
            }
            Error::BadMagic { found } => write!(
                f,
                "bad magic byte 0x{found:02x} (expected 0x{:02x})",
                crate::header::MAGIC
            ),
            Error::UnsupportedVersion { major, minor } => write!(
                f,
                "unsupported protocol version {major}.{minor} (this build speaks {}.{})",
                crate::VERSION.major,
                crate::VERSION.minor
            ),
            Error::UnknownUnit { unit } => write!(f, "no key for unit {}", unit.0),
            Error::BadTag => f.write_str("authentication tag does not verify"),
            Error::Replay { kind, epoch, seq } => {
                let why = match kind {
                    ReplayKind::Duplicate => "duplicate",
                    ReplayKind::TooOld => "older than the replay window",
                    ReplayKind::StaleEpoch => "from an earlier boot epoch",
                    ReplayKind::ClosedEpoch => {
                        "from an epoch closed by the receiver's restart (start a new epoch)"
                    }
                };
                write!(f, "replayed frame (epoch {epoch}, seq {seq}): {why}")
            }
            Error::Malformed(m) => write!(f, "malformed payload: {m}"),
            Error::FrameTooLong { len, max } => {
                write!(f, "frame of {len} bytes exceeds the maximum of {max}")
            }
            Error::BufferTooSmall { needed, got } => {
                write!(
                    f,
                    "output buffer too small: need {needed} bytes, have {got}"
                )
            }
            Error::SequenceExhausted => {
                f.write_str("sequence numbers exhausted for this boot epoch")
            }
            Error::BadCobs => f.write_str("invalid COBS encoding"),
        }
    }
}

impl core::error::Error for Error {}
impl core::error::Error for Malformed {}

/// Saturating conversion for the `u16` length fields of [`Error`].
pub(crate) fn len16(n: usize) -> u16 {
    u16::try_from(n).unwrap_or(u16::MAX)
}
