//! The PS1080 host protocol on the control endpoint: request ("GM") and reply ("RB") framing,
//! opcodes, NACK codes, and [`ControlChannel`], which runs one command at a time over a
//! [`UsbTransport`] with the firmware's retry rules.
//!
//! A request is an 8-byte header `{u16 magic 0x4d47, u16 size, u16 opcode, u16 id}` followed by
//! the payload, `size` counting 16-bit words of payload. A reply is `{u16 magic 0x4252, u16 size,
//! u16 opcode, u16 id, u16 error}` followed by data, `size` counting words after the 8-byte
//! header, the error word included. All fields are little-endian. The encoders and decoders of
//! both directions live here, so the simulator in `tools` answers exactly what the driver
//! parses.

use std::fmt;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::usb::{ControlSetup, UsbError, UsbTransport};

/// Request magic, bytes `47 4d` ("GM").
pub const REQUEST_MAGIC: u16 = 0x4d47;
/// Reply magic, bytes `52 42` ("RB"); the streaming packets use the same magic.
pub const REPLY_MAGIC: u16 = 0x4252;
/// Bytes in a request header.
pub const REQUEST_HEADER_LEN: usize = 8;
/// Bytes in a reply header, the error word included.
pub const REPLY_HEADER_LEN: usize = 10;
/// Largest control packet of firmware 5.0 and later.
pub const MAX_PACKET_LEN: usize = 512;

/// A host-protocol opcode (firmware 3.0 and later numbering).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Opcode(pub u16);

impl Opcode {
    /// Firmware version and chip.
    pub const GET_VERSION: Self = Self(0);
    /// No-op that the firmware ACKs.
    pub const KEEP_ALIVE: Self = Self(1);
    /// Reads one firmware parameter.
    pub const GET_PARAM: Self = Self(2);
    /// Writes one firmware parameter.
    pub const SET_PARAM: Self = Self(3);
    /// Reads the fixed-parameter block.
    pub const GET_FIXED_PARAMS: Self = Self(4);
    /// Reads the operating mode.
    pub const GET_MODE: Self = Self(5);
    /// Changes the operating mode (soft reset ...); never ACKed.
    pub const SET_MODE: Self = Self(6);
    /// Reads calibration and stream tables.
    pub const ALGORITHM_PARAMS: Self = Self(22);
    /// Lists the CMOS modes.
    pub const GET_CMOS_PRESETS: Self = Self(36);
    /// ASCII serial number (FW >= 5.4).
    pub const GET_SERIAL_NUMBER: Self = Self(37);
    /// Platform string, one character per word (FW >= 5.7).
    pub const GET_PLATFORM_STRING: Self = Self(39);
    /// USB core type: 0 Jango, 1 GadgetFS.
    pub const GET_USB_CORE_TYPE: Self = Self(40);

    /// The opcode's name, if it is one the driver knows.
    pub fn name(self) -> Option<&'static str> {
        Some(match self.0 {
            0 => "GET_VERSION",
            1 => "KEEP_ALIVE",
            2 => "GET_PARAM",
            3 => "SET_PARAM",
            4 => "GET_FIXED_PARAMS",
            5 => "GET_MODE",
            6 => "SET_MODE",
            22 => "ALGORITHM_PARAMS",
            36 => "GET_CMOS_PRESETS",
            37 => "GET_SERIAL_NUMBER",
            39 => "GET_PLATFORM_STRING",
            40 => "GET_USB_CORE_TYPE",
            _ => return None,
        })
    }
}

impl fmt::Display for Opcode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(n) => write!(f, "{n} ({})", self.0),
            None => write!(f, "opcode {}", self.0),
        }
    }
}

/// The error word of a reply; 0 is the ACK.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct NackCode(pub u16);

impl NackCode {
    /// Success.
    pub const ACK: Self = Self(0);
    /// Unknown failure.
    pub const UNKNOWN: Self = Self(1);
    /// The firmware does not know the command.
    pub const INVALID_COMMAND: Self = Self(2);
    /// Bad CRC (pre-1.2 framing).
    pub const BAD_CRC: Self = Self(3);
    /// The header's size does not match the packet.
    pub const BAD_PACKET_SIZE: Self = Self(4);
    /// A parameter value the firmware refuses.
    pub const BAD_PARAMS: Self = Self(5);
    /// An I2C transfer to a CMOS failed.
    pub const I2C_FAILED: Self = Self(6);
    /// Bad command size.
    pub const BAD_COMMAND_SIZE: Self = Self(12);
    /// The firmware is busy; retry after a second.
    pub const NOT_READY: Self = Self(13);
    /// Overflow.
    pub const OVERFLOW: Self = Self(14);

    /// The code's name from the firmware's table, if it has one.
    pub fn name(self) -> Option<&'static str> {
        Some(match self.0 {
            0 => "ACK",
            1 => "unknown",
            2 => "invalid command",
            3 => "bad CRC",
            4 => "bad packet size",
            5 => "bad params",
            6 => "I2C failed",
            7 => "file not found",
            8 => "file create failed",
            9 => "file write failed",
            10 => "file delete failed",
            11 => "file read failed",
            12 => "bad command size",
            13 => "not ready",
            14 => "overflow",
            15 => "overlay not loaded",
            16 => "file system locked",
            _ => return None,
        })
    }
}

impl fmt::Display for NackCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(n) => write!(f, "{} ({n})", self.0),
            None => write!(f, "{} (unlisted)", self.0),
        }
    }
}

/// Encodes a request into `out` (cleared first). An odd-length payload gets a zero pad byte:
/// the size field counts whole words.
pub fn encode_request(opcode: Opcode, id: u16, payload: &[u8], out: &mut Vec<u8>) {
    out.clear();
    let words = payload.len().div_ceil(2);
    out.extend_from_slice(&REQUEST_MAGIC.to_le_bytes());
    out.extend_from_slice(&(words as u16).to_le_bytes());
    out.extend_from_slice(&opcode.0.to_le_bytes());
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(payload);
    if payload.len() % 2 == 1 {
        out.push(0);
    }
}

/// A request as the device sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Request<'a> {
    /// The opcode.
    pub opcode: Opcode,
    /// The id the reply must echo.
    pub id: u16,
    /// The header's size field as sent (words from a correct host).
    pub size: u16,
    /// The bytes after the header.
    pub payload: &'a [u8],
}

impl<'a> Request<'a> {
    /// Decodes a request; `None` if it is shorter than a header or lacks the magic.
    pub fn decode(bytes: &'a [u8]) -> Option<Self> {
        let h = bytes.get(..REQUEST_HEADER_LEN)?;
        let word = |i: usize| u16::from_le_bytes([h[i], h[i + 1]]);
        (word(0) == REQUEST_MAGIC).then(|| Self {
            size: word(2),
            opcode: Opcode(word(4)),
            id: word(6),
            payload: &bytes[REQUEST_HEADER_LEN..],
        })
    }

    /// Payload word `i`, if present.
    pub fn word(&self, i: usize) -> Option<u16> {
        let b = self.payload.get(2 * i..2 * i + 2)?;
        Some(u16::from_le_bytes([b[0], b[1]]))
    }
}

/// Encodes a reply (the device side). Odd-length data gets a zero pad byte.
pub fn encode_reply(opcode: Opcode, id: u16, error: NackCode, data: &[u8]) -> Vec<u8> {
    let words = 1 + data.len().div_ceil(2);
    let mut out = Vec::with_capacity(REPLY_HEADER_LEN + data.len() + 1);
    out.extend_from_slice(&REPLY_MAGIC.to_le_bytes());
    out.extend_from_slice(&(words as u16).to_le_bytes());
    out.extend_from_slice(&opcode.0.to_le_bytes());
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(&error.0.to_le_bytes());
    out.extend_from_slice(data);
    if data.len() % 2 == 1 {
        out.push(0);
    }
    out
}

/// A reply header found in a buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReplyHeader {
    /// Words after the 8-byte header, the error word included.
    pub size: u16,
    /// Echoed opcode.
    pub opcode: Opcode,
    /// Echoed id.
    pub id: u16,
    /// ACK or NACK code.
    pub error: NackCode,
}

impl ReplyHeader {
    /// Bytes of data after the error word.
    pub fn data_len(&self) -> usize {
        usize::from(self.size.saturating_sub(1)) * 2
    }
}

/// Where a reply starts in a buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplyScan {
    /// A whole header at this offset.
    Found(usize, ReplyHeader),
    /// The magic at this offset, but the header is cut short: read more.
    Partial(usize),
    /// No magic anywhere.
    Missing,
}

/// Scans `buf` byte by byte for the reply magic, as the firmware's hosts do.
pub fn scan_reply(buf: &[u8]) -> ReplyScan {
    let magic = REPLY_MAGIC.to_le_bytes();
    let Some(k) = buf.windows(2).position(|w| w == magic) else {
        return ReplyScan::Missing;
    };
    let Some(h) = buf.get(k..k + REPLY_HEADER_LEN) else {
        return ReplyScan::Partial(k);
    };
    let word = |i: usize| u16::from_le_bytes([h[i], h[i + 1]]);
    ReplyScan::Found(
        k,
        ReplyHeader {
            size: word(2),
            opcode: Opcode(word(4)),
            id: word(6),
            error: NackCode(word(8)),
        },
    )
}

/// Why a command failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    /// The firmware refused the command.
    #[error("device answered {opcode} with NACK {code}")]
    Nack {
        /// The command.
        opcode: Opcode,
        /// The error word.
        code: NackCode,
    },
    /// No reply arrived in time.
    #[error("no reply to {opcode} within {waited:?}")]
    Timeout {
        /// The command.
        opcode: Opcode,
        /// How long the driver waited.
        waited: Duration,
    },
    /// Only replies to other requests arrived before the deadline.
    #[error(
        "reply to {opcode} never came: expected id {expected}, the device kept answering id {got}"
    )]
    ReplyIdMismatch {
        /// The command.
        opcode: Opcode,
        /// The id sent.
        expected: u16,
        /// The last id received.
        got: u16,
    },
    /// A reply with our id but another opcode.
    #[error("sent {sent}, the reply with its id is for {got}")]
    OpcodeMismatch {
        /// The command.
        sent: Opcode,
        /// The opcode in the reply.
        got: Opcode,
    },
    /// A reply the command cannot use (wrong data length, bad content).
    #[error("bad reply to {opcode}: {reason}")]
    BadReply {
        /// The command.
        opcode: Opcode,
        /// What is wrong with it.
        reason: String,
    },
    /// The device is gone.
    #[error("device disconnected during {opcode}")]
    Disconnected {
        /// The command in flight.
        opcode: Opcode,
    },
    /// A USB failure that retrying does not cure.
    #[error("USB failure during {opcode}: {source}")]
    Usb {
        /// The command in flight.
        opcode: Opcode,
        /// The transport's error.
        source: UsbError,
    },
}

/// Delays, timeouts and retry counts of the control protocol.
///
/// The defaults are what PrimeSense's driver uses for firmware 5.3.16 and later on the Jango USB
/// core (the Xtion's); [`ControlTimings::legacy`] gives the older, slower firmware's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlTimings {
    /// Deadline for the reply of one command attempt.
    pub command_timeout: Duration,
    /// Timeout of one control transfer, capped by what is left of the deadline.
    pub transfer_timeout: Duration,
    /// Sleep before each send.
    pub pre_send_delay: Duration,
    /// Sleep after each send.
    pub post_send_delay: Duration,
    /// Sleep between reply reads that found nothing.
    pub receive_delay: Duration,
    /// Attempts of one USB send on timeout or stall.
    pub send_attempts: u32,
    /// Sleep between send attempts.
    pub send_retry_delay: Duration,
    /// Attempts of a whole command answered NACK 13 (not ready).
    pub not_ready_attempts: u32,
    /// Sleep before repeating a command answered NACK 13.
    pub not_ready_delay: Duration,
    /// Attempts of a SET_PARAM in all.
    pub set_param_attempts: u32,
}

impl Default for ControlTimings {
    fn default() -> Self {
        Self {
            command_timeout: Duration::from_secs(5),
            transfer_timeout: Duration::from_millis(500),
            pre_send_delay: Duration::ZERO,
            post_send_delay: Duration::ZERO,
            receive_delay: Duration::from_millis(1),
            send_attempts: 5,
            send_retry_delay: Duration::from_millis(100),
            not_ready_attempts: 3,
            not_ready_delay: Duration::from_secs(1),
            set_param_attempts: 5,
        }
    }
}

impl ControlTimings {
    /// Firmware before 5.3.16, or any firmware on the GadgetFS USB core: 1 ms before and
    /// 10 ms after each send, 100 ms between empty reads.
    pub fn legacy() -> Self {
        Self {
            pre_send_delay: Duration::from_millis(1),
            post_send_delay: Duration::from_millis(10),
            receive_delay: Duration::from_millis(100),
            ..Self::default()
        }
    }

    /// Short deadlines and no sleeps, for a simulator that answers at once. The deadline still
    /// leaves room for a loaded test machine to schedule the threads.
    pub fn fast() -> Self {
        Self {
            command_timeout: Duration::from_millis(500),
            transfer_timeout: Duration::from_millis(50),
            pre_send_delay: Duration::ZERO,
            post_send_delay: Duration::ZERO,
            receive_delay: Duration::ZERO,
            send_attempts: 5,
            send_retry_delay: Duration::from_millis(1),
            not_ready_attempts: 3,
            not_ready_delay: Duration::from_millis(1),
            set_param_attempts: 5,
        }
    }
}

/// Counters of the control channel, for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControlStats {
    /// Commands sent (every attempt).
    pub commands: u64,
    /// USB sends repeated after a timeout or stall.
    pub send_retries: u64,
    /// Reads that returned nothing usable (timeout, empty, no magic).
    pub empty_reads: u64,
    /// Replies dropped because they carried another request's id.
    pub stale_replies: u64,
    /// Commands repeated after NACK 13 or a failed SET_PARAM.
    pub command_retries: u64,
}

/// One PS1080's control channel: numbers requests, sends them, and collects the replies.
pub struct ControlChannel<T: UsbTransport> {
    usb: Arc<T>,
    timings: ControlTimings,
    next_id: u16,
    stats: ControlStats,
    request: Vec<u8>,
}

fn sleep(d: Duration) {
    if !d.is_zero() {
        std::thread::sleep(d);
    }
}

impl<T: UsbTransport> ControlChannel<T> {
    /// A channel on an opened device. Request ids start at 0, as the firmware's own host does.
    pub fn new(usb: Arc<T>, timings: ControlTimings) -> Self {
        Self {
            usb,
            timings,
            next_id: 0,
            stats: ControlStats::default(),
            request: Vec::with_capacity(MAX_PACKET_LEN),
        }
    }

    /// The timings in use.
    pub fn timings(&self) -> ControlTimings {
        self.timings
    }

    /// Replaces the timings (the firmware version decides them).
    pub fn set_timings(&mut self, timings: ControlTimings) {
        self.timings = timings;
    }

    /// The counters so far.
    pub fn stats(&self) -> ControlStats {
        self.stats
    }

    /// Runs a command and returns the reply's data (without header and error word).
    ///
    /// A NACK 13 (not ready) repeats the whole command up to
    /// [`ControlTimings::not_ready_attempts`] times in all.
    ///
    /// # Errors
    /// [`ControlError`] naming the opcode and what failed.
    pub fn execute(&mut self, opcode: Opcode, payload: &[u8]) -> Result<Vec<u8>, ControlError> {
        let attempts = self.timings.not_ready_attempts.max(1);
        let mut attempt = 1;
        loop {
            match self.execute_once(opcode, payload) {
                Err(ControlError::Nack { code, .. })
                    if code == NackCode::NOT_READY && attempt < attempts =>
                {
                    attempt += 1;
                    self.stats.command_retries += 1;
                    sleep(self.timings.not_ready_delay);
                }
                r => return r,
            }
        }
    }

    /// Sends a command whose reply never comes (SET_MODE): the firmware does not ACK mode
    /// changes, so waiting for one would only time out.
    ///
    /// # Errors
    /// [`ControlError`] if the send itself fails.
    pub fn send_only(&mut self, opcode: Opcode, payload: &[u8]) -> Result<(), ControlError> {
        let id = self.take_id();
        self.send(opcode, id, payload)
    }

    /// SET_PARAM `param = value`, with the firmware's retry rule: up to
    /// [`ControlTimings::set_param_attempts`] in all, stopping at once on ACK, NACK 2 (invalid
    /// command), NACK 5 (bad params) or a disconnect.
    ///
    /// # Errors
    /// The last attempt's [`ControlError`].
    pub fn set_param(&mut self, param: u16, value: u16) -> Result<(), ControlError> {
        let mut payload = [0u8; 4];
        payload[..2].copy_from_slice(&param.to_le_bytes());
        payload[2..].copy_from_slice(&value.to_le_bytes());
        let attempts = self.timings.set_param_attempts.max(1);
        let mut attempt = 1;
        loop {
            let r = self.execute(Opcode::SET_PARAM, &payload).map(drop);
            let final_answer = match &r {
                Ok(()) => true,
                Err(ControlError::Nack { code, .. }) => {
                    *code == NackCode::BAD_PARAMS || *code == NackCode::INVALID_COMMAND
                }
                Err(ControlError::Disconnected { .. }) => true,
                Err(_) => false,
            };
            if final_answer || attempt >= attempts {
                return r;
            }
            attempt += 1;
            self.stats.command_retries += 1;
        }
    }

    /// GET_PARAM `param`.
    ///
    /// # Errors
    /// [`ControlError`]; [`ControlError::BadReply`] unless the reply holds exactly one word.
    pub fn get_param(&mut self, param: u16) -> Result<u16, ControlError> {
        let data = self.execute(Opcode::GET_PARAM, &param.to_le_bytes())?;
        match data[..] {
            [lo, hi] => Ok(u16::from_le_bytes([lo, hi])),
            _ => Err(ControlError::BadReply {
                opcode: Opcode::GET_PARAM,
                reason: format!("expected 2 data bytes, got {}", data.len()),
            }),
        }
    }

    fn take_id(&mut self) -> u16 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        id
    }

    fn execute_once(&mut self, opcode: Opcode, payload: &[u8]) -> Result<Vec<u8>, ControlError> {
        let id = self.take_id();
        self.send(opcode, id, payload)?;
        self.receive(opcode, id)
    }

    fn send(&mut self, opcode: Opcode, id: u16, payload: &[u8]) -> Result<(), ControlError> {
        encode_request(opcode, id, payload, &mut self.request);
        self.stats.commands += 1;
        let attempts = self.timings.send_attempts.max(1);
        let mut attempt = 1;
        loop {
            sleep(self.timings.pre_send_delay);
            let r = self.usb.control_out(
                ControlSetup::PS1080_OUT,
                &self.request,
                self.timings.transfer_timeout,
            );
            match r {
                Ok(_) => {
                    sleep(self.timings.post_send_delay);
                    return Ok(());
                }
                Err(UsbError::NoDevice) => return Err(ControlError::Disconnected { opcode }),
                Err(e @ (UsbError::Timeout | UsbError::Pipe)) => {
                    if attempt >= attempts {
                        return Err(ControlError::Usb { opcode, source: e });
                    }
                    attempt += 1;
                    self.stats.send_retries += 1;
                    sleep(self.timings.send_retry_delay);
                }
                Err(e) => return Err(ControlError::Usb { opcode, source: e }),
            }
        }
    }

    /// Reads into `buf` (appending) once, within the deadline. `Ok(false)` means nothing came.
    fn read_more(
        &mut self,
        opcode: Opcode,
        buf: &mut Vec<u8>,
        deadline: Instant,
    ) -> Result<bool, ControlError> {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(false);
        }
        let timeout = left.min(self.timings.transfer_timeout);
        let start = buf.len();
        buf.resize(start + MAX_PACKET_LEN, 0);
        let r = self
            .usb
            .control_in(ControlSetup::PS1080_IN, &mut buf[start..], timeout);
        match r {
            Ok(n) => {
                buf.truncate(start + n.min(MAX_PACKET_LEN));
                Ok(n > 0)
            }
            Err(UsbError::Timeout) => {
                buf.truncate(start);
                Ok(false)
            }
            Err(UsbError::NoDevice) => Err(ControlError::Disconnected { opcode }),
            // A stalled control IN is a failed receive, not retried (libusb on Linux).
            Err(e) => Err(ControlError::Usb { opcode, source: e }),
        }
    }

    fn receive(&mut self, opcode: Opcode, id: u16) -> Result<Vec<u8>, ControlError> {
        let started = Instant::now();
        let deadline = started + self.timings.command_timeout;
        let mut stale_id = None;
        let mut buf = Vec::with_capacity(MAX_PACKET_LEN);
        loop {
            if Instant::now() >= deadline {
                return Err(match stale_id {
                    Some(got) => ControlError::ReplyIdMismatch {
                        opcode,
                        expected: id,
                        got,
                    },
                    None => ControlError::Timeout {
                        opcode,
                        waited: started.elapsed(),
                    },
                });
            }
            buf.clear();
            if !self.read_more(opcode, &mut buf, deadline)? {
                self.stats.empty_reads += 1;
                sleep(self.timings.receive_delay);
                continue;
            }
            // Find a whole header; a reply cut inside its header is completed by the next read.
            let (k, header) = loop {
                match scan_reply(&buf) {
                    ReplyScan::Found(k, h) => break (k, Some(h)),
                    ReplyScan::Partial(k) => {
                        if Instant::now() >= deadline {
                            break (k, None);
                        }
                        if !self.read_more(opcode, &mut buf, deadline)? {
                            sleep(self.timings.receive_delay);
                        }
                    }
                    ReplyScan::Missing => break (0, None),
                }
            };
            let Some(header) = header else {
                self.stats.empty_reads += 1;
                sleep(self.timings.receive_delay);
                continue;
            };
            if header.id != id {
                // An answer to an earlier request (one we stopped waiting for, or a SET_MODE
                // the firmware answered after all): drop it and read again.
                self.stats.stale_replies += 1;
                stale_id = Some(header.id);
                continue;
            }
            if header.opcode != opcode {
                return Err(ControlError::OpcodeMismatch {
                    sent: opcode,
                    got: header.opcode,
                });
            }
            if header.error != NackCode::ACK {
                return Err(ControlError::Nack {
                    opcode,
                    code: header.error,
                });
            }
            // Replies longer than one packet continue in further reads.
            let want = k + REPLY_HEADER_LEN + header.data_len();
            while buf.len() < want {
                if !self.read_more(opcode, &mut buf, deadline)? {
                    if Instant::now() >= deadline {
                        return Err(ControlError::BadReply {
                            opcode,
                            reason: format!(
                                "reply announces {} data bytes, only {} arrived",
                                header.data_len(),
                                buf.len() - k - REPLY_HEADER_LEN
                            ),
                        });
                    }
                    sleep(self.timings.receive_delay);
                }
            }
            return Ok(buf[k + REPLY_HEADER_LEN..want].to_vec());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_bytes_match_the_worked_examples() {
        let mut out = Vec::new();
        encode_request(Opcode::GET_VERSION, 1, &[], &mut out);
        assert_eq!(out, [0x47, 0x4d, 0, 0, 0, 0, 1, 0]);
        encode_request(Opcode::SET_PARAM, 0x1234, &[6, 0, 2, 0], &mut out);
        assert_eq!(out, [0x47, 0x4d, 2, 0, 3, 0, 0x34, 0x12, 6, 0, 2, 0]);
        let r = Request::decode(&out).expect("request");
        assert_eq!(r.opcode, Opcode::SET_PARAM);
        assert_eq!((r.id, r.size), (0x1234, 2));
        assert_eq!((r.word(0), r.word(1), r.word(2)), (Some(6), Some(2), None));
        // Odd payloads are padded to a whole word.
        encode_request(Opcode::GET_PARAM, 0, &[7], &mut out);
        assert_eq!(out, [0x47, 0x4d, 1, 0, 2, 0, 0, 0, 7, 0]);
        assert!(Request::decode(&[0x47, 0x4d, 0, 0]).is_none());
        assert!(Request::decode(&[0x4d, 0x47, 0, 0, 0, 0, 0, 0]).is_none());
    }

    #[test]
    fn reply_bytes_and_scan() {
        let ack = encode_reply(Opcode::SET_PARAM, 0x1234, NackCode::ACK, &[]);
        assert_eq!(ack, [0x52, 0x42, 1, 0, 3, 0, 0x34, 0x12, 0, 0]);
        let mut buf = vec![0x00, 0x52, 0x11];
        buf.extend_from_slice(&encode_reply(Opcode::GET_PARAM, 7, NackCode::ACK, &[42, 0]));
        let ReplyScan::Found(k, h) = scan_reply(&buf) else {
            panic!("reply not found in {buf:?}");
        };
        assert_eq!(k, 3);
        assert_eq!(h.size, 2);
        assert_eq!(h.data_len(), 2);
        assert_eq!(
            (h.opcode, h.id, h.error),
            (Opcode::GET_PARAM, 7, NackCode::ACK)
        );
        assert_eq!(scan_reply(&[0x52, 0x42, 1, 0]), ReplyScan::Partial(0));
        assert_eq!(scan_reply(&[0x42, 0x52]), ReplyScan::Missing);
        assert_eq!(scan_reply(&[]), ReplyScan::Missing);
    }

    #[test]
    fn names_in_messages() {
        let e = ControlError::Nack {
            opcode: Opcode::SET_PARAM,
            code: NackCode::BAD_PARAMS,
        };
        assert_eq!(
            e.to_string(),
            "device answered SET_PARAM (3) with NACK 5 (bad params)"
        );
        assert_eq!(Opcode(99).to_string(), "opcode 99");
        assert_eq!(NackCode(77).to_string(), "77 (unlisted)");
    }
}
