//! The 13-byte cleartext frame header and the AEAD nonce derived from it.
//!
//! ```text
//! offset size field
//!      0    1 magic        0xC7
//!      1    1 major        protocol major version (must match)
//!      2    1 minor        protocol minor version (newer minors decode, see crate docs)
//!      3    2 unit id      u16 little-endian
//!      5    4 boot epoch   u32 little-endian, bumped by the sender on every boot
//!      9    4 sequence     u32 little-endian, per (unit, epoch, direction), never reused
//! ```
//!
//! The header is sent in clear (the receiver needs the unit id to pick a key) but is bound to
//! the payload as AEAD associated data, so any change to it fails the tag.

use crate::error::{len16, Error};
use crate::Version;

/// First byte of every frame.
pub const MAGIC: u8 = 0xC7;

/// Length of the cleartext header in bytes.
pub const HEADER_LEN: usize = 13;

/// Identifies one ceiling unit within a site (assigned by the installer, unique per host).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct UnitId(pub u16);

/// The cleartext, authenticated part of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Header {
    /// Protocol version the sender wrote the payload with.
    pub version: Version,
    /// The unit this frame is from (uplink) or addressed to (downlink); selects the key.
    pub unit: UnitId,
    /// Sender's boot epoch: a counter the sender persists and bumps on each boot, so that
    /// sequence numbers restarting at zero never repeat a nonce.
    pub epoch: u32,
    /// Sender's frame counter within the epoch.
    pub seq: u32,
}

impl Header {
    /// The header bytes exactly as sent.
    pub fn to_bytes(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0] = MAGIC;
        b[1] = self.version.major;
        b[2] = self.version.minor;
        b[3..5].copy_from_slice(&self.unit.0.to_le_bytes());
        b[5..9].copy_from_slice(&self.epoch.to_le_bytes());
        b[9..13].copy_from_slice(&self.seq.to_le_bytes());
        b
    }

    /// Parses and checks the header at the start of `frame` without authenticating anything.
    ///
    /// # Errors
    /// [`Error::Truncated`] if fewer than [`HEADER_LEN`] bytes, [`Error::BadMagic`],
    /// [`Error::UnsupportedVersion`] for another major version.
    pub fn parse(frame: &[u8]) -> Result<Header, Error> {
        let Some(b) = frame.first_chunk::<HEADER_LEN>() else {
            return Err(Error::Truncated {
                needed: HEADER_LEN as u16,
                got: len16(frame.len()),
            });
        };
        if b[0] != MAGIC {
            return Err(Error::BadMagic { found: b[0] });
        }
        let version = Version {
            major: b[1],
            minor: b[2],
        };
        if version.major != crate::VERSION.major {
            return Err(Error::UnsupportedVersion {
                major: version.major,
                minor: version.minor,
            });
        }
        Ok(Header {
            version,
            unit: UnitId(u16::from_le_bytes([b[3], b[4]])),
            epoch: u32::from_le_bytes([b[5], b[6], b[7], b[8]]),
            seq: u32::from_le_bytes([b[9], b[10], b[11], b[12]]),
        })
    }

    /// The 96-bit ChaCha20-Poly1305 nonce: unit id, two zero bytes, epoch, sequence (all LE).
    ///
    /// Unique per key as long as the sender never reuses a (epoch, seq) pair; the direction is
    /// separated by using a different subkey per direction (see [`crate::seal`]).
    pub fn nonce(&self) -> [u8; 12] {
        let mut n = [0u8; 12];
        n[0..2].copy_from_slice(&self.unit.0.to_le_bytes());
        n[4..8].copy_from_slice(&self.epoch.to_le_bytes());
        n[8..12].copy_from_slice(&self.seq.to_le_bytes());
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_bytes_are_exact() {
        let h = Header {
            version: Version { major: 1, minor: 0 },
            unit: UnitId(0x0102),
            epoch: 0x0a0b0c0d,
            seq: 0x11223344,
        };
        assert_eq!(
            h.to_bytes(),
            [0xC7, 1, 0, 0x02, 0x01, 0x0d, 0x0c, 0x0b, 0x0a, 0x44, 0x33, 0x22, 0x11]
        );
        assert_eq!(Header::parse(&h.to_bytes()), Ok(h));
        assert_eq!(
            h.nonce(),
            [0x02, 0x01, 0, 0, 0x0d, 0x0c, 0x0b, 0x0a, 0x44, 0x33, 0x22, 0x11]
        );
    }

    #[test]
    fn header_errors_name_the_problem() {
        assert_eq!(
            Header::parse(&[MAGIC, 1, 0]),
            Err(Error::Truncated { needed: 13, got: 3 })
        );
        let mut b = [0u8; HEADER_LEN];
        assert_eq!(Header::parse(&b), Err(Error::BadMagic { found: 0 }));
        b[0] = MAGIC;
        b[1] = 2;
        b[2] = 7;
        assert_eq!(
            Header::parse(&b),
            Err(Error::UnsupportedVersion { major: 2, minor: 7 })
        );
    }
}
