//! Sealing and opening frames: ChaCha20-Poly1305 over the postcard payload, with the header as
//! associated data, under a per-unit 256-bit key.
//!
//! ```text
//! frame = header (13 bytes, clear, authenticated) || ciphertext (postcard payload) || tag (16)
//! ```
//!
//! Each unit key is split into two direction subkeys with HChaCha20 (the key derivation step of
//! XChaCha20), so an uplink frame can never be reflected back to the unit as a downlink one and
//! the two directions' sequence counters may overlap without ever reusing a nonce.
//!
//! Opening verifies the tag before anything else is trusted, then the replay window, then
//! decodes. Nothing here allocates or panics on any input.

use core::fmt;
use core::marker::PhantomData;

use chacha20::cipher::consts::U10;
use chacha20poly1305::aead::generic_array::GenericArray;
use chacha20poly1305::aead::{AeadInPlace, KeyInit};
use chacha20poly1305::ChaCha20Poly1305;

use crate::error::{len16, Error, Malformed};
use crate::header::{Header, UnitId, HEADER_LEN};
use crate::msg::{Direction, Message};
use crate::replay::ReplayWindow;
use crate::{Version, MAX_UDP_PAYLOAD, VERSION};

/// Length of the Poly1305 tag that ends every frame.
pub const TAG_LEN: usize = 16;

/// Shortest possible frame: a header, a one-byte payload, a tag.
pub const MIN_FRAME_LEN: usize = HEADER_LEN + 1 + TAG_LEN;

const LABEL_UP: &[u8; 16] = b"ceiling-pose/up\0";
const LABEL_DOWN: &[u8; 16] = b"ceiling-pose/dn\0";

/// A unit's 256-bit secret, shared by the unit and the host's key directory.
#[derive(Clone, PartialEq, Eq)]
pub struct UnitKey([u8; 32]);

impl fmt::Debug for UnitKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("UnitKey(<redacted>)")
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for UnitKey {
    fn format(&self, f: defmt::Formatter) {
        defmt::write!(f, "UnitKey(<redacted>)")
    }
}

impl UnitKey {
    /// A key from its 32 bytes.
    pub const fn from_bytes(bytes: [u8; 32]) -> Self {
        UnitKey(bytes)
    }

    /// A key from 64 hexadecimal digits (surrounding whitespace allowed); `None` otherwise.
    pub fn from_hex(s: &str) -> Option<Self> {
        let s = s.trim().as_bytes();
        if s.len() != 64 {
            return None;
        }
        let mut out = [0u8; 32];
        for (o, pair) in out.iter_mut().zip(s.chunks_exact(2)) {
            let hi = char::from(pair[0]).to_digit(16)?;
            let lo = char::from(pair[1]).to_digit(16)?;
            *o = (hi * 16 + lo) as u8;
        }
        Some(UnitKey(out))
    }

    /// The raw key bytes (for writing a key file).
    pub const fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// The AEAD keyed with this key's subkey for one direction.
    fn cipher(&self, dir: Direction) -> ChaCha20Poly1305 {
        let label = match dir {
            Direction::Uplink => LABEL_UP,
            Direction::Downlink => LABEL_DOWN,
        };
        let sub = chacha20::hchacha::<U10>(
            GenericArray::from_slice(&self.0),
            GenericArray::from_slice(label),
        );
        ChaCha20Poly1305::new(&sub)
    }
}

/// An opened frame: the authenticated header and the decoded message.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Frame<M> {
    /// Version, unit, epoch and sequence, as authenticated by the tag.
    pub header: Header,
    /// The message.
    pub message: M,
}

/// Seals raw payload bytes under `header`. Used by [`Sealer`]; public so tools and tests can
/// build frames of other versions.
///
/// # Errors
/// [`Error::BufferTooSmall`] if `out` cannot hold the frame, [`Error::FrameTooLong`] past the
/// UDP payload limit.
pub fn seal_payload(
    key: &UnitKey,
    dir: Direction,
    header: &Header,
    payload: &[u8],
    out: &mut [u8],
) -> Result<usize, Error> {
    let total = HEADER_LEN + payload.len() + TAG_LEN;
    if total > MAX_UDP_PAYLOAD {
        return Err(Error::FrameTooLong {
            len: len16(total),
            max: MAX_UDP_PAYLOAD as u16,
        });
    }
    let Some(buf) = out.get_mut(..total) else {
        return Err(Error::BufferTooSmall {
            needed: len16(total),
            got: len16(out.len()),
        });
    };
    let hb = header.to_bytes();
    let (head, rest) = buf.split_at_mut(HEADER_LEN);
    head.copy_from_slice(&hb);
    let (body, tag_out) = rest.split_at_mut(payload.len());
    body.copy_from_slice(payload);
    let tag = key
        .cipher(dir)
        .encrypt_in_place_detached(GenericArray::from_slice(&header.nonce()), &hb, body)
        // Only fails for plaintexts beyond 256 GiB.
        .map_err(|_| Error::FrameTooLong {
            len: len16(total),
            max: MAX_UDP_PAYLOAD as u16,
        })?;
    tag_out.copy_from_slice(&tag);
    Ok(total)
}

/// Encodes `msg` with postcard and seals it under `header`.
///
/// # Errors
/// As [`seal_payload`].
pub fn seal_with_header<M: Message>(
    key: &UnitKey,
    header: &Header,
    msg: &M,
    out: &mut [u8],
) -> Result<usize, Error> {
    let mut payload = [0u8; MAX_UDP_PAYLOAD];
    let used = postcard::to_slice(msg, &mut payload)
        // Every message's maximum size fits (checked at compile time in lib.rs).
        .map_err(|_| Error::BufferTooSmall {
            needed: len16(M::POSTCARD_MAX_SIZE),
            got: MAX_UDP_PAYLOAD as u16,
        })?
        .len();
    seal_payload(key, M::DIRECTION, header, &payload[..used], out)
}

/// The sending side of one unit (or of the host towards one unit): owns the epoch and the
/// sequence counter so a nonce is never reused.
pub struct Sealer<M> {
    key: UnitKey,
    unit: UnitId,
    epoch: u32,
    next_seq: Option<u32>,
    _m: PhantomData<fn(&M)>,
}

impl<M: Message> Sealer<M> {
    /// A sealer starting at sequence 0 of `epoch`. The caller must never create two sealers
    /// with the same key, unit, epoch and direction: persist and bump the epoch on every boot.
    pub fn new(key: UnitKey, unit: UnitId, epoch: u32) -> Self {
        Sealer {
            key,
            unit,
            epoch,
            next_seq: Some(0),
            _m: PhantomData,
        }
    }

    /// A sealer continuing an epoch at `next_seq`, for a sender that persists its counter.
    /// The same rule as [`Sealer::new`] applies: `next_seq` must be past every sequence
    /// number already used in this epoch.
    pub fn resume(key: UnitKey, unit: UnitId, epoch: u32, next_seq: u32) -> Self {
        Sealer {
            next_seq: Some(next_seq),
            ..Sealer::new(key, unit, epoch)
        }
    }

    /// Seals under `key` from the next frame on, continuing this epoch's sequence: the
    /// sender of a peer whose key was rotated. Counting on means no (epoch, sequence) is used
    /// twice even if a key comes back.
    pub fn rekey(&mut self, key: UnitKey) {
        self.key = key;
    }

    /// The unit id this sealer writes into headers.
    pub fn unit(&self) -> UnitId {
        self.unit
    }

    /// The boot epoch this sealer writes into headers.
    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// The sequence number the next frame will carry, or `None` once exhausted.
    pub fn next_seq(&self) -> Option<u32> {
        self.next_seq
    }

    /// Seals `msg` into `out` with the next sequence number; returns the frame length.
    ///
    /// # Errors
    /// [`Error::SequenceExhausted`] after 2^32 frames (start a new epoch),
    /// [`Error::BufferTooSmall`] if `out` is shorter than the frame. A failed call does not
    /// consume a sequence number.
    pub fn seal(&mut self, msg: &M, out: &mut [u8]) -> Result<usize, Error> {
        let seq = self.next_seq.ok_or(Error::SequenceExhausted)?;
        let header = Header {
            version: VERSION,
            unit: self.unit,
            epoch: self.epoch,
            seq,
        };
        let n = seal_with_header(&self.key, &header, msg, out)?;
        self.next_seq = seq.checked_add(1);
        Ok(n)
    }

    /// Seals `msg` into a new `Vec`.
    ///
    /// # Errors
    /// As [`Sealer::seal`].
    #[cfg(feature = "std")]
    pub fn seal_to_vec(&mut self, msg: &M) -> Result<std::vec::Vec<u8>, Error> {
        let mut buf = [0u8; MAX_UDP_PAYLOAD];
        let n = self.seal(msg, &mut buf)?;
        Ok(buf[..n].to_vec())
    }
}

/// Verifies and decrypts `frame` into `plain`, returning the header and the plaintext length.
fn decrypt(
    cipher: &ChaCha20Poly1305,
    frame: &[u8],
    plain: &mut [u8; MAX_UDP_PAYLOAD],
) -> Result<(Header, usize), Error> {
    let header = Header::parse(frame)?;
    if frame.len() > MAX_UDP_PAYLOAD {
        return Err(Error::FrameTooLong {
            len: len16(frame.len()),
            max: MAX_UDP_PAYLOAD as u16,
        });
    }
    if frame.len() < MIN_FRAME_LEN {
        return Err(Error::Truncated {
            needed: MIN_FRAME_LEN as u16,
            got: len16(frame.len()),
        });
    }
    let (aad, rest) = frame.split_at(HEADER_LEN);
    let (body, tag) = rest.split_at(rest.len() - TAG_LEN);
    let n = body.len();
    let buf = &mut plain[..n];
    buf.copy_from_slice(body);
    cipher
        .decrypt_in_place_detached(
            GenericArray::from_slice(&header.nonce()),
            aad,
            buf,
            GenericArray::from_slice(tag),
        )
        .map_err(|_| Error::BadTag)?;
    Ok((header, n))
}

/// Reads the leading varint (the message kind) without trusting the rest.
fn leading_kind(payload: &[u8]) -> Result<u32, Malformed> {
    let mut v: u64 = 0;
    for (i, b) in payload.iter().take(5).enumerate() {
        v |= u64::from(b & 0x7f) << (7 * i);
        if b & 0x80 == 0 {
            return u32::try_from(v).map_err(|_| Malformed::BadEncoding);
        }
    }
    if payload.len() < 5 {
        Err(Malformed::UnexpectedEnd)
    } else {
        Err(Malformed::BadEncoding)
    }
}

/// Decodes an authenticated payload written with protocol version `version`.
///
/// Frames of a newer minor version may carry fields appended to the end of the message: they
/// are ignored. For this build's own (or an older) minor version, leftover bytes are an error.
///
/// # Errors
/// [`Error::Malformed`] with the reason.
pub fn decode_payload<M: Message>(version: Version, payload: &[u8]) -> Result<M, Error> {
    let kind = leading_kind(payload)?;
    if kind >= M::KINDS {
        return Err(Malformed::UnknownMessage { kind }.into());
    }
    let (msg, rest) = postcard::take_from_bytes::<M>(payload).map_err(|e| {
        use postcard::Error as P;
        Error::Malformed(match e {
            P::DeserializeUnexpectedEnd => Malformed::UnexpectedEnd,
            P::SerdeDeCustom => Malformed::InvalidValue,
            _ => Malformed::BadEncoding,
        })
    })?;
    // While this build is at minor 0 the comparison is an equality; it must stay `<=` for later.
    #[allow(clippy::absurd_extreme_comparisons)]
    let own_or_older = version.minor <= VERSION.minor;
    if !rest.is_empty() && own_or_older {
        return Err(Malformed::TrailingBytes {
            extra: len16(rest.len()),
        }
        .into());
    }
    Ok(msg)
}

/// Opens a frame statelessly: verifies the tag under `key` and decodes it. No replay check;
/// receivers of live traffic use [`open_frame`] with a [`Keyring`].
///
/// # Errors
/// Header errors, [`Error::BadTag`], [`Error::Malformed`].
pub fn open<M: Message>(key: &UnitKey, frame: &[u8]) -> Result<Frame<M>, Error> {
    let mut plain = [0u8; MAX_UDP_PAYLOAD];
    let (header, n) = decrypt(&key.cipher(M::DIRECTION), frame, &mut plain)?;
    let message = decode_payload(header.version, &plain[..n])?;
    Ok(Frame { header, message })
}

/// What a receiver keeps per peer: the direction's cipher and the replay window, and during a
/// key rotation the peer's next key.
///
/// A rotation: the receiver is given the peer's next key with [`Peer::rotate_to`] and accepts
/// frames under either key; the first authentic frame under the next key makes it the only
/// key ([`Peer::take_rotation`] tells the receiver once), so a retired key opens nothing more.
/// One replay window spans both keys: the peer's epochs keep rising across its change of key.
#[derive(Clone)]
pub struct Peer {
    dir: Direction,
    cipher: ChaCha20Poly1305,
    next: Option<ChaCha20Poly1305>,
    rotated: bool,
    window: ReplayWindow,
}

impl fmt::Debug for Peer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Peer")
            .field("dir", &self.dir)
            .field("rotating", &self.next.is_some())
            .field("window", &self.window)
            .finish_non_exhaustive()
    }
}

impl Peer {
    /// A peer whose frames travel in direction `dir` (the host keeps `Uplink` peers, a unit
    /// keeps one `Downlink` peer for its host).
    pub fn new(key: &UnitKey, dir: Direction) -> Self {
        Peer {
            dir,
            cipher: key.cipher(dir),
            next: None,
            rotated: false,
            window: ReplayWindow::new(),
        }
    }

    /// A peer for a receiver that restarted: frames of `epoch` (the highest it had accepted
    /// from this peer before, persisted) and earlier are refused, see
    /// [`ReplayWindow::closed_through`].
    pub fn resuming(key: &UnitKey, dir: Direction, epoch: u32) -> Self {
        Peer {
            window: ReplayWindow::closed_through(epoch),
            ..Peer::new(key, dir)
        }
    }

    /// Starts a key rotation: frames under `next` are accepted beside those under the current
    /// key until the first of them arrives. `None` ends a rotation that never completed.
    pub fn rotate_to(&mut self, next: Option<&UnitKey>) {
        self.next = next.map(|k| k.cipher(self.dir));
    }

    /// Replaces the key outright (a re-enrolled peer); the replay window is kept.
    pub fn set_key(&mut self, key: &UnitKey) {
        self.cipher = key.cipher(self.dir);
        self.next = None;
    }

    /// Whether a rotation is under way (a next key waits for its first frame).
    pub fn rotating(&self) -> bool {
        self.next.is_some()
    }

    /// Whether a frame under the next key completed a rotation since the last call.
    pub fn take_rotation(&mut self) -> bool {
        core::mem::take(&mut self.rotated)
    }

    /// The replay window, e.g. to report the newest sequence seen.
    pub fn window(&self) -> &ReplayWindow {
        &self.window
    }
}

/// Where a receiver looks up the peer named by a frame header.
pub trait Keyring {
    /// The peer state for `unit`, if the unit is known.
    fn peer(&mut self, unit: UnitId) -> Option<&mut Peer>;
}

/// A unit's view of its one host: frames addressed to any other unit id are refused.
#[derive(Debug, Clone)]
pub struct SinglePeer {
    /// The unit id frames must be addressed to.
    pub unit: UnitId,
    /// The host's peer state.
    pub peer: Peer,
}

impl Keyring for SinglePeer {
    fn peer(&mut self, unit: UnitId) -> Option<&mut Peer> {
        (unit == self.unit).then_some(&mut self.peer)
    }
}

impl<const N: usize> Keyring for heapless::index_map::FnvIndexMap<UnitId, Peer, N> {
    fn peer(&mut self, unit: UnitId) -> Option<&mut Peer> {
        self.get_mut(&unit)
    }
}

#[cfg(feature = "std")]
impl<S: std::hash::BuildHasher> Keyring for std::collections::HashMap<UnitId, Peer, S> {
    fn peer(&mut self, unit: UnitId) -> Option<&mut Peer> {
        self.get_mut(&unit)
    }
}

/// Opens a live frame: finds the peer, verifies the tag, refuses replays, decodes.
///
/// The replay window only moves for frames whose tag verified.
///
/// # Errors
/// Header errors, [`Error::UnknownUnit`], [`Error::BadTag`], [`Error::Replay`],
/// [`Error::Malformed`].
pub fn open_frame<M: Message, K: Keyring + ?Sized>(
    keyring: &mut K,
    frame: &[u8],
) -> Result<Frame<M>, Error> {
    let header = Header::parse(frame)?;
    let peer = keyring
        .peer(header.unit)
        .ok_or(Error::UnknownUnit { unit: header.unit })?;
    let mut plain = [0u8; MAX_UDP_PAYLOAD];
    let (header, n, under_next) = match (decrypt(&peer.cipher, frame, &mut plain), &peer.next) {
        (Ok((h, n)), _) => (h, n, false),
        (Err(Error::BadTag), Some(next)) => {
            let (h, n) = decrypt(next, frame, &mut plain)?;
            (h, n, true)
        }
        (Err(e), _) => return Err(e),
    };
    peer.window
        .accept(header.epoch, header.seq)
        .map_err(|kind| Error::Replay {
            kind,
            epoch: header.epoch,
            seq: header.seq,
        })?;
    if under_next {
        if let Some(next) = peer.next.take() {
            peer.cipher = next;
            peer.rotated = true;
        }
    }
    let message = decode_payload(header.version, &plain[..n])?;
    Ok(Frame { header, message })
}
