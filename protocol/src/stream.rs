//! COBS framing of sealed frames for stream transports (TCP, serial).
//!
//! Each sealed frame is COBS-encoded (so it holds no zero byte) and followed by one `0x00`.
//! A receiver that joins mid-stream, or sees corruption, resynchronises at the next zero. A
//! record longer than [`MAX_COBS_RECORD`] is discarded up to its terminating zero and reported,
//! so a broken peer cannot make the receiver buffer without bound.

use crate::error::{len16, Error};
use crate::MAX_UDP_PAYLOAD;

/// Longest COBS record this format produces, terminator included.
pub const MAX_COBS_RECORD: usize = cobs::max_encoding_length(MAX_UDP_PAYLOAD) + 1;

/// Writes `frame` COBS-encoded plus the `0x00` terminator into `out`; returns the length.
///
/// # Errors
/// [`Error::FrameTooLong`] for frames over the UDP payload limit, [`Error::BufferTooSmall`].
pub fn cobs_encode(frame: &[u8], out: &mut [u8]) -> Result<usize, Error> {
    if frame.len() > MAX_UDP_PAYLOAD {
        return Err(Error::FrameTooLong {
            len: len16(frame.len()),
            max: MAX_UDP_PAYLOAD as u16,
        });
    }
    let needed = cobs::max_encoding_length(frame.len()) + 1;
    if out.len() < needed {
        return Err(Error::BufferTooSmall {
            needed: len16(needed),
            got: len16(out.len()),
        });
    }
    let n = cobs::try_encode(frame, out).map_err(|_| Error::BufferTooSmall {
        needed: len16(needed),
        got: len16(out.len()),
    })?;
    out[n] = 0;
    Ok(n + 1)
}

/// Reassembles frames from a byte stream.
pub struct CobsDecoder {
    buf: [u8; MAX_COBS_RECORD],
    len: usize,
    /// Set while skipping the rest of an over-long record.
    overflowed: bool,
}

impl Default for CobsDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl CobsDecoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        CobsDecoder {
            buf: [0; MAX_COBS_RECORD],
            len: 0,
            overflowed: false,
        }
    }

    /// Consumes bytes from the front of `input` up to the end of the next record.
    ///
    /// Returns `None` when `input` is used up without completing a record (the partial record
    /// is kept for the next call), `Some(Ok(frame))` for a decoded frame, or `Some(Err(_))`
    /// for a record that was too long ([`Error::FrameTooLong`]) or not valid COBS
    /// ([`Error::BadCobs`]). Empty records (consecutive zeros) are skipped. Call again with
    /// the rest of `input` until it returns `None`.
    pub fn feed<'a>(&'a mut self, input: &mut &[u8]) -> Option<Result<&'a [u8], Error>> {
        loop {
            let (&byte, rest) = input.split_first()?;
            *input = rest;
            if byte != 0 {
                if self.overflowed {
                    continue;
                }
                if let Some(slot) = self.buf.get_mut(self.len) {
                    *slot = byte;
                    self.len += 1;
                } else {
                    self.overflowed = true;
                }
                continue;
            }
            // End of a record.
            let len = core::mem::take(&mut self.len);
            if core::mem::take(&mut self.overflowed) {
                return Some(Err(Error::FrameTooLong {
                    len: u16::MAX,
                    max: MAX_COBS_RECORD as u16,
                }));
            }
            if len == 0 {
                continue;
            }
            let record = &mut self.buf[..len];
            return Some(match cobs::decode_in_place(record) {
                Ok(n) if n <= MAX_UDP_PAYLOAD => Ok(&self.buf[..n]),
                Ok(n) => Err(Error::FrameTooLong {
                    len: len16(n),
                    max: MAX_UDP_PAYLOAD as u16,
                }),
                Err(_) => Err(Error::BadCobs),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_survive_a_stream_split_anywhere() {
        let frames: [&[u8]; 3] = [&[1, 0, 2, 0, 0, 3], &[0xff; 300], &[0]];
        let mut stream = [0u8; 2048];
        let mut n = 0;
        for f in frames {
            n += cobs_encode(f, &mut stream[n..]).unwrap();
        }
        for split in 0..n {
            let mut dec = CobsDecoder::new();
            let mut got = 0;
            for part in [&stream[..split], &stream[split..n]] {
                let mut input = part;
                while let Some(r) = dec.feed(&mut input) {
                    assert_eq!(r.unwrap(), frames[got]);
                    got += 1;
                }
            }
            assert_eq!(got, frames.len());
        }
    }

    #[test]
    fn garbage_and_over_long_records_resynchronise() {
        let mut stream = [0x55u8; 1200];
        stream[1100] = 0; // an over-long garbage record ends here
        let mut n = 1101;
        n += cobs_encode(&[9, 8, 7], &mut stream[n..]).unwrap();
        let mut dec = CobsDecoder::new();
        let mut input = &stream[..n];
        assert!(matches!(
            dec.feed(&mut input),
            Some(Err(Error::FrameTooLong { .. }))
        ));
        assert_eq!(dec.feed(&mut input), Some(Ok(&[9u8, 8, 7][..])));
        assert_eq!(dec.feed(&mut input), None);
        // A code byte pointing past the record is bad COBS.
        let mut bad: &[u8] = &[5, 1, 0];
        assert_eq!(dec.feed(&mut bad), Some(Err(Error::BadCobs)));
    }
}
