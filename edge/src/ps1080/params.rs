//! The PS1080's configuration vocabulary: firmware versions, the firmware parameter ids of
//! SET_PARAM / GET_PARAM and their values (stream modes, depth formats, resolutions), the
//! ALGORITHM_PARAMS ids and the fixed-parameter block, each with its wire encoding.
//!
//! Encoders sit next to the decoders so the driver and the simulator in `tools` cannot drift
//! apart.

use std::fmt;

/// A firmware version as GET_VERSION reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FirmwareVersion {
    /// Major version (5 on current Xtions).
    pub major: u8,
    /// Minor version.
    pub minor: u8,
    /// Build, already decoded from its BCD-like form (5.8.22 is sent as build 0x0022).
    pub build: u16,
}

impl FirmwareVersion {
    /// A version from its three parts.
    pub const fn new(major: u8, minor: u8, build: u16) -> Self {
        Self {
            major,
            minor,
            build,
        }
    }

    /// True from `major.minor.build` on.
    pub fn at_least(&self, major: u8, minor: u8, build: u16) -> bool {
        *self >= Self::new(major, minor, build)
    }

    /// The build field as the firmware sends it. From major 5 on the firmware writes the
    /// decimal digits as hex nibbles; builds that do not fit four digits are clamped.
    pub fn wire_build(&self) -> u16 {
        if self.major < 5 {
            return self.build;
        }
        let mut b = self.build.min(9999);
        let mut out = 0u16;
        for shift in [0, 4, 8, 12] {
            out |= (b % 10) << shift;
            b /= 10;
        }
        out
    }

    /// Decodes a wire build field (see [`Self::wire_build`]). Nibbles above 9 cannot come from
    /// the firmware's printing; they are kept as their value so a bad build never panics.
    pub fn build_from_wire(major: u8, raw: u16) -> u16 {
        if major < 5 {
            return raw;
        }
        let mut out = 0u16;
        for shift in [12, 8, 4, 0] {
            out = out * 10 + ((raw >> shift) & 0xf);
        }
        out
    }
}

impl fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.build)
    }
}

/// Chip id of the PS1000.
pub const CHIP_PS1000: u32 = 0x0010_1010;
/// Chip id of the PS1080.
pub const CHIP_PS1080: u32 = 0x0020_2020;
/// Chip id of the PS1080A6.
pub const CHIP_PS1080A6: u32 = 0x0021_2020;

/// The GET_VERSION reply data (12 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VersionInfo {
    /// Firmware version.
    pub firmware: FirmwareVersion,
    /// Chip id ([`CHIP_PS1080`], ...).
    pub chip: u32,
    /// FPGA version.
    pub fpga: u16,
    /// System version.
    pub system: u16,
}

impl VersionInfo {
    /// Length of the reply data.
    pub const LEN: usize = 12;

    /// Decodes the reply data. Byte 0 is the minor and byte 1 the major version (the first
    /// word is byte-swapped relative to the struct OpenNI declares). Returns `None` unless the
    /// data is exactly [`Self::LEN`] bytes.
    pub fn decode(data: &[u8]) -> Option<Self> {
        let d: &[u8; Self::LEN] = data.try_into().ok()?;
        let (minor, major) = (d[0], d[1]);
        let raw_build = u16::from_le_bytes([d[2], d[3]]);
        Some(Self {
            firmware: FirmwareVersion::new(
                major,
                minor,
                FirmwareVersion::build_from_wire(major, raw_build),
            ),
            chip: u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
            fpga: u16::from_le_bytes([d[8], d[9]]),
            system: u16::from_le_bytes([d[10], d[11]]),
        })
    }

    /// Encodes the reply data.
    pub fn encode(&self) -> [u8; Self::LEN] {
        let mut d = [0u8; Self::LEN];
        d[0] = self.firmware.minor;
        d[1] = self.firmware.major;
        d[2..4].copy_from_slice(&self.firmware.wire_build().to_le_bytes());
        d[4..8].copy_from_slice(&self.chip.to_le_bytes());
        d[8..10].copy_from_slice(&self.fpga.to_le_bytes());
        d[10..12].copy_from_slice(&self.system.to_le_bytes());
        d
    }
}

/// Firmware parameter ids (SET_PARAM / GET_PARAM) the depth driver uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum Param {
    /// Frame sync between streams.
    FrameSync = 1,
    /// Depth-to-image registration.
    RegistrationEnable = 2,
    /// Stream 0 (image / IR) mode.
    Stream0Mode = 5,
    /// Stream 1 (depth) mode: [`StreamMode::Off`] or [`StreamMode::Depth`].
    Stream1Mode = 6,
    /// Depth pixel format ([`DepthFormat`]).
    DepthFormat = 18,
    /// Depth resolution ([`Resolution`]).
    DepthResolution = 19,
    /// Depth frames per second.
    DepthFps = 20,
    /// Depth gain.
    DepthAgc = 21,
    /// The firmware hole filter (on by default).
    HoleFilter = 22,
    /// Mirrored depth (FW >= 5.0).
    DepthMirror = 23,
    /// Decimation of the VGA sensor to QVGA.
    DepthDecimation = 24,
    /// Close range mode (FW >= 5.6).
    DepthCloseRange = 84,
}

impl Param {
    /// The wire id.
    pub fn id(self) -> u16 {
        self as u16
    }
}

/// Values of [`Param::Stream0Mode`] / [`Param::Stream1Mode`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum StreamMode {
    /// Stream off.
    Off = 0,
    /// Colour image.
    Color = 1,
    /// Depth.
    Depth = 2,
    /// Infrared image.
    Ir = 3,
}

/// Depth pixel formats ([`Param::DepthFormat`]) this driver decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum DepthFormat {
    /// Uncompressed little-endian 16-bit shift values (format 0).
    Uncompressed16,
    /// Packed 11-bit shift values, 8 pixels per 11 bytes (format 3; OpenNI's default).
    #[default]
    Packed11,
    /// Packed 12-bit shift values, 2 pixels per 3 bytes (format 4).
    Packed12,
}

impl DepthFormat {
    /// The wire value of [`Param::DepthFormat`].
    pub fn wire(self) -> u16 {
        match self {
            Self::Uncompressed16 => 0,
            Self::Packed11 => 3,
            Self::Packed12 => 4,
        }
    }

    /// The format of a wire value, if this driver decodes it (1, PS-compressed, and 2, 10-bit,
    /// are not supported).
    pub fn from_wire(v: u16) -> Option<Self> {
        match v {
            0 => Some(Self::Uncompressed16),
            3 => Some(Self::Packed11),
            4 => Some(Self::Packed12),
            _ => None,
        }
    }

    /// Bytes of `pixels` packed pixels, rounded up to whole bytes.
    pub fn packed_len(self, pixels: usize) -> usize {
        match self {
            Self::Uncompressed16 => pixels * 2,
            Self::Packed11 => (pixels * 11).div_ceil(8),
            Self::Packed12 => (pixels * 12).div_ceil(8),
        }
    }
}

/// Depth resolutions ([`Param::DepthResolution`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Resolution {
    /// 160 x 120 (FW >= 5.6.2).
    Qqvga,
    /// 320 x 240, OpenNI's default.
    #[default]
    Qvga,
    /// 640 x 480, the sensor's native depth resolution.
    Vga,
}

impl Resolution {
    /// The wire value.
    pub fn wire(self) -> u16 {
        match self {
            Self::Qvga => 0,
            Self::Vga => 1,
            Self::Qqvga => 4,
        }
    }

    /// The resolution of a wire value (2 = SXGA is IR / image only).
    pub fn from_wire(v: u16) -> Option<Self> {
        match v {
            0 => Some(Self::Qvga),
            1 => Some(Self::Vga),
            4 => Some(Self::Qqvga),
            _ => None,
        }
    }

    /// Width and height in pixels.
    pub fn size(self) -> (usize, usize) {
        match self {
            Self::Qqvga => (160, 120),
            Self::Qvga => (320, 240),
            Self::Vga => (640, 480),
        }
    }

    /// Pixels per frame.
    pub fn pixels(self) -> usize {
        let (w, h) = self.size();
        w * h
    }
}

/// Whether the firmware streams depth at `res` and `fps` (OpenNI's fixed depth mode table).
pub fn depth_mode_supported(fw: FirmwareVersion, res: Resolution, fps: u16) -> bool {
    let fps25 = fw.at_least(5, 2, 0) && !fw.at_least(5, 6, 0);
    match res {
        Resolution::Qvga => fps == 30 || fps == 60 || (fps == 25 && fps25),
        Resolution::Vga => fps == 30 || (fps == 25 && fps25),
        Resolution::Qqvga => fw.at_least(5, 6, 2) && (fps == 30 || fps == 60),
    }
}

/// [`Param::DepthDecimation`] for a mode: on (1) for QVGA except at 60 fps, as OpenNI does.
pub fn depth_decimation(res: Resolution, fps: u16) -> u16 {
    u16::from(res == Resolution::Qvga && fps != 60)
}

/// ALGORITHM_PARAMS ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum AlgorithmParam {
    /// `u16` constant shift (2 bytes).
    DepthInfo = 0x00,
    /// Registration coefficients (116 bytes).
    Registration = 0x02,
    /// `{u16 start lines, end lines, cropping lines}` (6 bytes).
    Padding = 0x03,
    /// Image and depth CMOS blanking, 2 x `{f32 a, f32 b}` (16 bytes).
    Blanking = 0x06,
    /// `{char name[128], char vendor[128]}` (256 bytes).
    DeviceInfo = 0x07,
    /// Device clock, `f32` ticks per microsecond (4 bytes).
    Frequency = 0x80,
}

impl AlgorithmParam {
    /// The wire id.
    pub fn id(self) -> u16 {
        self as u16
    }

    /// The id of a wire value.
    pub fn from_wire(v: u16) -> Option<Self> {
        Some(match v {
            0x00 => Self::DepthInfo,
            0x02 => Self::Registration,
            0x03 => Self::Padding,
            0x06 => Self::Blanking,
            0x07 => Self::DeviceInfo,
            0x80 => Self::Frequency,
            _ => return None,
        })
    }

    /// The exact reply size the firmware sends; OpenNI fails a reply of any other size.
    pub fn reply_len(self) -> usize {
        match self {
            Self::DepthInfo => 2,
            Self::Registration => 116,
            Self::Padding => 6,
            Self::Blanking => 16,
            Self::DeviceInfo => 256,
            Self::Frequency => 4,
        }
    }
}

/// The fixed-parameter block (`XnFixedParams`, firmware 3.0 and later): 42 little-endian 4-byte
/// fields. The driver keeps the raw words and names the ones it uses.
#[derive(Debug, Clone, PartialEq)]
pub struct FixedParams {
    /// The 42 fields as raw little-endian words.
    pub words: [u32; FixedParams::WORDS],
}

impl FixedParams {
    /// Fields in the block.
    pub const WORDS: usize = 42;
    /// Bytes in the block.
    pub const LEN: usize = Self::WORDS * 4;

    const SERIAL: usize = 0;
    const IMAGE_CMOS_TYPE: usize = 76 / 4;
    const DCMOS_EMITTER_DISTANCE: usize = 92 / 4;
    const DCMOS_RCMOS_DISTANCE: usize = 96 / 4;
    const REFERENCE_DISTANCE: usize = 100 / 4;
    const REFERENCE_PIXEL_SIZE: usize = 104 / 4;

    /// Decodes the first [`Self::LEN`] bytes of `data` (a longer reply is allowed, as Kinect
    /// firmware sends one). `None` if `data` is shorter.
    pub fn decode(data: &[u8]) -> Option<Self> {
        let data = data.get(..Self::LEN)?;
        let mut words = [0u32; Self::WORDS];
        for (w, c) in words.iter_mut().zip(data.chunks_exact(4)) {
            *w = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        }
        Some(Self { words })
    }

    /// Encodes the block.
    pub fn encode(&self) -> [u8; Self::LEN] {
        let mut out = [0u8; Self::LEN];
        for (c, w) in out.chunks_exact_mut(4).zip(self.words) {
            c.copy_from_slice(&w.to_le_bytes());
        }
        out
    }

    /// A block with typical Xtion values: ZPD 120 cm, ZPPS 0.1052 cm, LDDIS 7.5 cm,
    /// depth-to-RGB distance 2.4 cm, no image CMOS, and `serial`.
    pub fn typical(serial: u32) -> Self {
        let mut p = Self {
            words: [0; Self::WORDS],
        };
        p.words[Self::SERIAL] = serial;
        // Watchdog, flash type and size and the clock dividers are not used by the host; keep
        // plausible non-zero values so the block looks like a device's.
        p.words[1] = 2000;
        p.words[2] = 1;
        p.words[3] = 0x0020_0000;
        p.set_f32(Self::DCMOS_EMITTER_DISTANCE, 7.5);
        p.set_f32(Self::DCMOS_RCMOS_DISTANCE, 2.4);
        p.set_f32(Self::REFERENCE_DISTANCE, 120.0);
        p.set_f32(Self::REFERENCE_PIXEL_SIZE, 0.105_2);
        p
    }

    fn f32_at(&self, i: usize) -> f32 {
        f32::from_bits(self.words[i])
    }

    fn set_f32(&mut self, i: usize, v: f32) {
        self.words[i] = v.to_bits();
    }

    /// `nSerialNumber` (what OpenNI prints as the serial before FW 5.4).
    pub fn serial_number(&self) -> u32 {
        self.words[Self::SERIAL]
    }

    /// `nImageCmosType`; 0 means a depth-only device.
    pub fn image_cmos_type(&self) -> u32 {
        self.words[Self::IMAGE_CMOS_TYPE]
    }

    /// `fDCmosEmitterDistance`, LDDIS: the projector-to-depth-camera baseline, cm.
    pub fn dcmos_emitter_distance(&self) -> f32 {
        self.f32_at(Self::DCMOS_EMITTER_DISTANCE)
    }

    /// Sets [`Self::dcmos_emitter_distance`].
    pub fn set_dcmos_emitter_distance(&mut self, cm: f32) {
        self.set_f32(Self::DCMOS_EMITTER_DISTANCE, cm);
    }

    /// `fDCmosRCmosDistance`: depth-to-RGB camera distance, cm (registration only).
    pub fn dcmos_rcmos_distance(&self) -> f32 {
        self.f32_at(Self::DCMOS_RCMOS_DISTANCE)
    }

    /// `fReferenceDistance`, ZPD: distance of the reference plane, cm.
    pub fn reference_distance(&self) -> f32 {
        self.f32_at(Self::REFERENCE_DISTANCE)
    }

    /// Sets [`Self::reference_distance`].
    pub fn set_reference_distance(&mut self, cm: f32) {
        self.set_f32(Self::REFERENCE_DISTANCE, cm);
    }

    /// `fReferencePixelSize`, ZPPS: size of an SXGA pixel at the reference plane, cm.
    pub fn reference_pixel_size(&self) -> f32 {
        self.f32_at(Self::REFERENCE_PIXEL_SIZE)
    }

    /// Sets [`Self::reference_pixel_size`].
    pub fn set_reference_pixel_size(&mut self, cm: f32) {
        self.set_f32(Self::REFERENCE_PIXEL_SIZE, cm);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn version_bytes_are_swapped_and_build_is_bcd() {
        // FW 5.8.22 on a PS1080A6: minor first, build 0x0022.
        let data = [8, 5, 0x22, 0x00, 0x20, 0x20, 0x21, 0x00, 3, 0, 0, 0];
        let v = VersionInfo::decode(&data).expect("12 bytes");
        assert_eq!(v.firmware, FirmwareVersion::new(5, 8, 22));
        assert_eq!(v.chip, CHIP_PS1080A6);
        assert_eq!(v.fpga, 3);
        assert_eq!(v.encode(), data);
        assert_eq!(v.firmware.to_string(), "5.8.22");
        assert!(VersionInfo::decode(&data[..11]).is_none());
        assert!(VersionInfo::decode(&[0; 13]).is_none());
        // Before major 5 the build is plain binary.
        assert_eq!(FirmwareVersion::build_from_wire(4, 0x22), 0x22);
        assert_eq!(FirmwareVersion::new(5, 3, 1234).wire_build(), 0x1234);
        // A nibble above 9 cannot panic.
        assert_eq!(FirmwareVersion::build_from_wire(5, 0x00ff), 165);
    }

    #[test]
    fn fixed_params_offsets() {
        let p = FixedParams::typical(1234);
        let b = p.encode();
        assert_eq!(&b[92..96], &7.5f32.to_le_bytes());
        assert_eq!(&b[100..104], &120.0f32.to_le_bytes());
        assert_eq!(&b[104..108], &0.1052f32.to_le_bytes());
        assert_eq!(&b[0..4], &1234u32.to_le_bytes());
        let mut longer = b.to_vec();
        longer.extend_from_slice(&[0xee; 164]);
        let q = FixedParams::decode(&longer).expect("long enough");
        assert_eq!(q, p);
        assert!(FixedParams::decode(&b[..167]).is_none());
    }

    #[test]
    fn modes_and_decimation() {
        let fw = FirmwareVersion::new(5, 8, 22);
        assert!(depth_mode_supported(fw, Resolution::Qvga, 30));
        assert!(depth_mode_supported(fw, Resolution::Qvga, 60));
        assert!(depth_mode_supported(fw, Resolution::Vga, 30));
        assert!(!depth_mode_supported(fw, Resolution::Vga, 60));
        assert!(!depth_mode_supported(fw, Resolution::Vga, 25));
        assert!(depth_mode_supported(
            FirmwareVersion::new(5, 3, 0),
            Resolution::Vga,
            25
        ));
        assert!(!depth_mode_supported(
            FirmwareVersion::new(5, 6, 1),
            Resolution::Qqvga,
            30
        ));
        assert_eq!(depth_decimation(Resolution::Qvga, 30), 1);
        assert_eq!(depth_decimation(Resolution::Qvga, 60), 0);
        assert_eq!(depth_decimation(Resolution::Vga, 30), 0);
        assert_eq!(DepthFormat::Packed11.packed_len(320 * 240), 105_600);
        assert_eq!(DepthFormat::Packed12.packed_len(640 * 480), 460_800);
        assert_eq!(DepthFormat::Packed11.packed_len(640 * 480), 422_400);
    }
}
