//! The simulated PS1080 firmware's control side: its registers (the SET_PARAM / GET_PARAM
//! parameters) and its answers to every request a depth host sends, as firmware 5.x answers
//! them (`shared/notes/xtion-ps1080.md` §2).
//!
//! What it does on purpose, because hosts depend on it:
//! - SET_MODE is never answered; mode 3 soft-resets the registers and stops the stream.
//! - GET_PARAM is answered for every id PrimeSense's host reads, NACK 5 otherwise.
//! - ALGORITHM_PARAMS replies have the exact sizes hosts check, sliced by the offset in words.
//! - The header's size field may be words or bytes (a known host sends bytes); anything else is
//!   NACK 4.
//! - Streams only formats 0, 3 and 4: format 1 (PS-compressed) is refused with NACK 5 when depth
//!   is switched on, a limitation of the simulator, not of the device.

use std::collections::BTreeMap;

use edge::ps1080::control::{encode_reply, Request, MAX_PACKET_LEN, REPLY_HEADER_LEN};
use edge::ps1080::params::{
    depth_mode_supported, AlgorithmParam, FirmwareVersion, Param, VersionInfo,
};
use edge::ps1080::{DepthFormat, NackCode, Opcode, Resolution};

use super::SimConfig;

/// Most data bytes one reply carries.
const MAX_REPLY_DATA: usize = MAX_PACKET_LEN - REPLY_HEADER_LEN;

/// What a request changed besides the registers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Effect {
    /// Depth switched on with these settings.
    StreamOn {
        format: DepthFormat,
        resolution: Resolution,
        fps: u16,
    },
    /// Depth switched off.
    StreamOff,
    /// Soft reset (stream off, registers to defaults).
    Reset,
}

/// The firmware's answer to one request.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub(crate) struct Answer {
    /// The reply bytes, if the firmware answers.
    pub reply: Option<Vec<u8>>,
    /// What else happened.
    pub effect: Option<Effect>,
}

/// Register ids PrimeSense's host reads with GET_PARAM, for a firmware version.
fn readable_params(fw: FirmwareVersion) -> Vec<u16> {
    let mut ids: Vec<u16> = vec![1, 2];
    ids.extend(5..=27u16);
    ids.extend([30, 36]);
    ids.extend(45..=62u16);
    ids.extend(71..=74u16);
    if fw.at_least(5, 4, 0) {
        ids.extend(76..=82u16);
    } else {
        ids.retain(|&i| i != 15);
    }
    if fw.at_least(5, 6, 0) {
        ids.push(84);
    }
    ids
}

/// The registers after power-up or a soft reset.
fn default_registers(fw: FirmwareVersion) -> BTreeMap<u16, u16> {
    let mut r: BTreeMap<u16, u16> = readable_params(fw).into_iter().map(|i| (i, 0)).collect();
    // Values a real 5.x device reported (DepthGain 42, DepthFormat 1, HoleFilter 1, white
    // balance 1), plus the rate and resolution registers at OpenNI's defaults.
    for (id, v) in [
        (Param::DepthAgc.id(), 42),
        (Param::DepthFormat.id(), 1),
        (Param::HoleFilter.id(), 1),
        (45, 1),
        (Param::DepthFps.id(), 30),
        (14, 30),
        (27, 30),
    ] {
        r.insert(id, v);
    }
    r
}

/// The control side of the simulated device.
#[derive(Debug, Clone)]
pub(crate) struct Firmware {
    cfg: SimConfig,
    registers: BTreeMap<u16, u16>,
    /// Every SET_PARAM accepted, in order (for tests that check the host's sequence).
    pub set_log: Vec<(u16, u16)>,
    /// Every request's opcode that reached the device, in order (kept here so a reboot clears
    /// it; the transport fills it, faulted requests included).
    pub request_log: Vec<Opcode>,
}

impl Firmware {
    pub fn new(cfg: SimConfig) -> Self {
        Self {
            registers: default_registers(cfg.firmware),
            cfg,
            set_log: Vec::new(),
            request_log: Vec::new(),
        }
    }

    /// A register's value.
    pub fn register(&self, id: u16) -> Option<u16> {
        self.registers.get(&id).copied()
    }

    fn reply(req: &Request<'_>, code: NackCode, data: &[u8]) -> Answer {
        Answer {
            reply: Some(encode_reply(req.opcode, req.id, code, data)),
            effect: None,
        }
    }

    fn nack(req: &Request<'_>, code: NackCode) -> Answer {
        Self::reply(req, code, &[])
    }

    /// Answers one control OUT transfer.
    pub fn handle(&mut self, bytes: &[u8]) -> Answer {
        // Without the magic the firmware ignores the packet: the host's read times out.
        let Some(req) = Request::decode(bytes) else {
            return Answer::default();
        };
        let words = req.payload.len() / 2;
        if req.payload.len() % 2 == 1
            || (usize::from(req.size) != words && usize::from(req.size) != req.payload.len())
        {
            return Self::nack(&req, NackCode::BAD_PACKET_SIZE);
        }
        let fw = self.cfg.firmware;
        match req.opcode {
            Opcode::GET_VERSION => {
                let v = VersionInfo {
                    firmware: fw,
                    chip: self.cfg.chip,
                    fpga: 0,
                    system: 0,
                };
                Self::reply(&req, NackCode::ACK, &v.encode())
            }
            Opcode::KEEP_ALIVE => Self::nack(&req, NackCode::ACK),
            // 1 = PS mode, the normal one.
            Opcode::GET_MODE => Self::reply(&req, NackCode::ACK, &1u16.to_le_bytes()),
            Opcode::SET_MODE => {
                let effect = match req.word(0) {
                    Some(3) => {
                        self.registers = default_registers(fw);
                        Some(Effect::Reset)
                    }
                    _ => None,
                };
                let reply = self
                    .cfg
                    .ack_set_mode
                    .then(|| encode_reply(req.opcode, req.id, NackCode::ACK, &[]));
                Answer { reply, effect }
            }
            Opcode::GET_PARAM => match req.word(0).and_then(|id| self.register(id)) {
                Some(v) => Self::reply(&req, NackCode::ACK, &v.to_le_bytes()),
                None => Self::nack(&req, NackCode::BAD_PARAMS),
            },
            Opcode::SET_PARAM => match (req.word(0), req.word(1)) {
                (Some(id), Some(value)) => self.set_param(&req, id, value),
                _ => Self::nack(&req, NackCode::BAD_COMMAND_SIZE),
            },
            Opcode::GET_FIXED_PARAMS => {
                let offset = usize::from(req.word(0).unwrap_or(0)) * 4;
                let block = self.cfg.fixed.encode();
                let data = block.get(offset..).unwrap_or(&[]);
                let take = data
                    .len()
                    .min(self.cfg.fixed_params_chunk.clamp(4, MAX_REPLY_DATA));
                Self::reply(&req, NackCode::ACK, &data[..take])
            }
            Opcode::ALGORITHM_PARAMS => self.algorithm_params(&req),
            Opcode::GET_SERIAL_NUMBER if fw.at_least(5, 4, 0) => {
                let s = self.cfg.serial.clone();
                Self::reply(&req, NackCode::ACK, s.as_bytes())
            }
            Opcode::GET_USB_CORE_TYPE => {
                Self::reply(&req, NackCode::ACK, &self.cfg.usb_core.to_le_bytes())
            }
            Opcode::GET_PLATFORM_STRING if fw.at_least(5, 7, 0) => {
                // One character per word.
                let data: Vec<u8> = "PS1080".bytes().flat_map(|b| [b, 0]).collect();
                Self::reply(&req, NackCode::ACK, &data)
            }
            Opcode::GET_CMOS_PRESETS => {
                // {format, resolution, fps} per mode; cmos 1 lists depth-sensor (IR) modes.
                let modes: &[(u16, u16, u16)] = match req.word(0) {
                    Some(0) => &[(0, 1, 30), (0, 0, 30), (0, 0, 60)],
                    Some(1) => &[(3, 0, 30), (3, 0, 60), (3, 1, 30)],
                    _ => return Self::nack(&req, NackCode::BAD_PARAMS),
                };
                let data: Vec<u8> = modes
                    .iter()
                    .flat_map(|&(a, b, c)| [a, b, c])
                    .flat_map(u16::to_le_bytes)
                    .collect();
                Self::reply(&req, NackCode::ACK, &data)
            }
            _ => Self::nack(&req, NackCode::INVALID_COMMAND),
        }
    }

    fn set_param(&mut self, req: &Request<'_>, id: u16, value: u16) -> Answer {
        let fw = self.cfg.firmware;
        let ok = match id {
            // Stream 1 carries depth only.
            6 => value == 0 || value == 2,
            18 => value <= 4,
            19 => Resolution::from_wire(value)
                .is_some_and(|r| r != Resolution::Qqvga || fw.at_least(5, 6, 2)),
            20 => matches!(value, 25 | 30 | 60),
            1 | 2 | 21..=24 | 36 | 45 | 61 | 73 | 74 | 84 => value <= 255,
            _ => self.registers.contains_key(&id),
        };
        if !ok {
            return Self::nack(req, NackCode::BAD_PARAMS);
        }
        let mut effect = None;
        if id == Param::Stream1Mode.id() {
            if value == 2 {
                let format = DepthFormat::from_wire(self.register(18).unwrap_or(0));
                let resolution = Resolution::from_wire(self.register(19).unwrap_or(0));
                let fps = self.register(20).unwrap_or(0);
                match (format, resolution) {
                    (Some(format), Some(resolution))
                        if depth_mode_supported(fw, resolution, fps) =>
                    {
                        effect = Some(Effect::StreamOn {
                            format,
                            resolution,
                            fps,
                        });
                    }
                    _ => return Self::nack(req, NackCode::BAD_PARAMS),
                }
            } else {
                effect = Some(Effect::StreamOff);
            }
        }
        self.registers.insert(id, value);
        self.set_log.push((id, value));
        Answer {
            reply: Some(encode_reply(req.opcode, req.id, NackCode::ACK, &[])),
            effect,
        }
    }

    fn algorithm_params(&self, req: &Request<'_>) -> Answer {
        let fw = self.cfg.firmware;
        let (Some(id), Some(resolution), Some(offset)) = (req.word(0), req.word(2), req.word(4))
        else {
            return Self::nack(req, NackCode::BAD_COMMAND_SIZE);
        };
        let Some(param) = AlgorithmParam::from_wire(id) else {
            return Self::nack(req, NackCode::BAD_PARAMS);
        };
        let data: Vec<u8> = match param {
            AlgorithmParam::DepthInfo => self.cfg.const_shift.to_le_bytes().to_vec(),
            AlgorithmParam::Padding => {
                let (start, end) = self.cfg.padding;
                // The table holds whole lines; the simulator's assumption is that they are the
                // whole lines of its start-of-frame padding (the notes do not relate the two).
                let w = Resolution::from_wire(resolution).map_or(320, |r| r.size().0) as u32;
                [start as u32 / w, end as u32 / w, 0]
                    .iter()
                    .flat_map(|&v| (v as u16).to_le_bytes())
                    .collect()
            }
            AlgorithmParam::Registration if fw.at_least(5, 4, 0) => registration_block(),
            AlgorithmParam::Blanking if fw.at_least(5, 1, 0) => [0.0f32, 0.0, 0.0, 0.0]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
            AlgorithmParam::DeviceInfo if fw.at_least(5, 3, 25) => {
                let mut d = vec![0u8; 256];
                let (name, vendor) = (b"PS1080", b"PrimeSense");
                d[..name.len()].copy_from_slice(name);
                d[128..128 + vendor.len()].copy_from_slice(vendor);
                d
            }
            AlgorithmParam::Frequency => self.cfg.ticks_per_us.to_le_bytes().to_vec(),
            _ => return Self::nack(req, NackCode::BAD_PARAMS),
        };
        debug_assert_eq!(data.len(), param.reply_len());
        let from = usize::from(offset) * 2;
        let rest = data.get(from..).unwrap_or(&[]);
        let take = rest.len().min(MAX_REPLY_DATA);
        Self::reply(req, NackCode::ACK, &rest[..take])
    }
}

/// A plausible 116-byte registration block (29 i32 coefficients); the simulator has no colour
/// camera to register to, so only the size matters to hosts.
fn registration_block() -> Vec<u8> {
    (0..29i32)
        .flat_map(|i| (i * 1000 - 14_000).to_le_bytes())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use edge::ps1080::control::{encode_request, scan_reply, ReplyScan};

    fn ask(fw: &mut Firmware, opcode: Opcode, payload: &[u8]) -> (NackCode, Vec<u8>) {
        let mut req = Vec::new();
        encode_request(opcode, 9, payload, &mut req);
        let a = fw.handle(&req);
        let r = a.reply.expect("a reply");
        let ReplyScan::Found(0, h) = scan_reply(&r) else {
            panic!("bad reply {r:?}");
        };
        assert_eq!((h.opcode, h.id), (opcode, 9));
        (h.error, r[REPLY_HEADER_LEN..].to_vec())
    }

    #[test]
    fn answers_like_firmware_5_8() {
        let mut fw = Firmware::new(SimConfig::default());
        let (code, v) = ask(&mut fw, Opcode::GET_VERSION, &[]);
        assert_eq!(code, NackCode::ACK);
        assert_eq!(&v[..4], &[8, 5, 0x22, 0x00]);
        for id in readable_params(fw.cfg.firmware) {
            assert_eq!(
                ask(&mut fw, Opcode::GET_PARAM, &id.to_le_bytes()).0,
                NackCode::ACK
            );
        }
        assert_eq!(
            ask(&mut fw, Opcode::GET_PARAM, &200u16.to_le_bytes()).0,
            NackCode::BAD_PARAMS
        );
        // XQ-style byte count in the size field is accepted, nonsense is not.
        let mut req = Vec::new();
        encode_request(Opcode::SET_PARAM, 1, &[6, 0, 0, 0], &mut req);
        req[2] = 4;
        assert!(fw.handle(&req).reply.is_some_and(|r| r[8] == 0));
        req[2] = 3;
        assert!(fw.handle(&req).reply.is_some_and(|r| r[8] == 4));
        // SET_MODE is not answered.
        encode_request(Opcode::SET_MODE, 2, &[3, 0], &mut req);
        let a = fw.handle(&req);
        assert!(a.reply.is_none());
        assert_eq!(a.effect, Some(Effect::Reset));
        // Every ALGORITHM_PARAMS has its exact size.
        for (p, len) in [
            (0u16, 2usize),
            (2, 116),
            (3, 6),
            (6, 16),
            (7, 256),
            (0x80, 4),
        ] {
            let mut payload = Vec::new();
            for w in [p, 0, 1, 30, 0] {
                payload.extend_from_slice(&w.to_le_bytes());
            }
            let (code, d) = ask(&mut fw, Opcode::ALGORITHM_PARAMS, &payload);
            assert_eq!((code, d.len()), (NackCode::ACK, len), "param {p}");
        }
        assert_eq!(ask(&mut fw, Opcode(99), &[]).0, NackCode::INVALID_COMMAND);
    }
}
