//! The messages: what a unit tells the host ([`Uplink`]) and what the host asks of a unit
//! ([`Downlink`]).
//!
//! Every message travels inside a sealed frame whose authenticated header already names the
//! unit, its boot epoch, the sequence number and the protocol version (see [`crate::Frame`]),
//! so those are not repeated in the payload.
//!
//! Wire rules that keep old and new peers talking (see the crate docs for the full policy):
//! variants and fields are never reordered or removed; a minor version may only append fields
//! at the end of a top-level message struct or append enum variants; codes that may grow
//! ([`SensorState`], [`ModelFamily`]) are open `u8` newtypes, not enums.

use heapless::Vec;
use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize};

use crate::joints::{Joints, VisibilityMask, JOINT_COUNT};

/// Most people in one `Skeletons` frame. A unit that sees more sends further `Skeletons`
/// frames with the same capture timestamp, so the largest frame still fits one UDP datagram.
pub const MAX_PEOPLE: usize = 4;

/// A semantic version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[allow(missing_docs)]
pub struct SemVer {
    pub major: u16,
    pub minor: u16,
    pub patch: u16,
}

/// Which kind of pose model a unit runs (an open code: unknown values are kept, not refused).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ModelFamily(pub u8);

impl ModelFamily {
    /// No model loaded.
    pub const NONE: ModelFamily = ModelFamily(0);
    /// The recurrent error-feedback model of Haque et al. (REF).
    pub const REF: ModelFamily = ModelFamily(1);
    /// Random tree walk (Jung et al.).
    pub const RANDOM_TREE_WALK: ModelFamily = ModelFamily(2);
    /// Per-pixel random forest with mean-shift (Shotton et al.).
    pub const RANDOM_FOREST: ModelFamily = ModelFamily(3);

    /// A short name, `"unknown"` for codes this version does not know.
    pub const fn name(self) -> &'static str {
        match self.0 {
            0 => "none",
            1 => "ref",
            2 => "rtw",
            3 => "rf",
            _ => "unknown",
        }
    }
}

/// The model a unit runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ModelVersion {
    /// Model kind.
    pub family: ModelFamily,
    /// First four bytes of the weights file's digest, so the host can tell builds apart.
    pub weights_digest: u32,
}

/// Pinhole intrinsics of the depth image the unit's skeletons were computed from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Intrinsics {
    /// Focal length along image columns, pixels.
    pub fx: f32,
    /// Focal length along image rows, pixels.
    pub fy: f32,
    /// Principal point column, pixels.
    pub cx: f32,
    /// Principal point row, pixels.
    pub cy: f32,
    /// Image width, pixels.
    pub width: u16,
    /// Image height, pixels.
    pub height: u16,
}

impl Intrinsics {
    /// All zero: not known yet (a unit's `Hello` before its first frame).
    pub const UNKNOWN: Intrinsics = Intrinsics {
        fx: 0.0,
        fy: 0.0,
        cx: 0.0,
        cy: 0.0,
        width: 0,
        height: 0,
    };
}

/// Sent by a unit at boot and periodically, so a host that (re)starts learns what it talks to.
/// The unit id, boot epoch and protocol version are those of the frame header.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Hello {
    /// Edge firmware version.
    pub firmware: SemVer,
    /// Pose model in use.
    pub model: ModelVersion,
    /// Depth camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Frame rate the sensor is configured for, frames per second.
    pub nominal_fps: u8,
}

/// One person as a unit saw them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Person {
    /// The unit's own index for this person, stable while the unit keeps seeing them.
    pub index: u8,
    /// Joint positions, millimetres, camera frame (X right, Y up, Z forward), ITOP order.
    pub joints: Joints,
    /// Which joints the model judged visible.
    pub visible: VisibilityMask,
    /// Per-joint confidence, 0 = none, 255 = certain.
    pub confidence: [u8; JOINT_COUNT],
    /// Confidence that this is one whole person, 0..=255: lower for a region too small to
    /// be surely a person, and for one the image's border cuts (only part of the person is
    /// in view, yet the joints are a whole skeleton's).
    pub score: u8,
}

/// The skeletons found in one depth frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Skeletons {
    /// When the depth frame was captured, unit clock, microseconds.
    pub capture_us: u64,
    /// Time from capture to sealing this frame, microseconds.
    pub latency_us: u32,
    /// Up to [`MAX_PEOPLE`] people.
    pub people: Vec<Person, MAX_PEOPLE>,
}

/// State of the unit's depth sensor (an open code).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SensorState(pub u8);

impl SensorState {
    /// Not known.
    pub const UNKNOWN: SensorState = SensorState(0);
    /// Opening the device and configuring streams.
    pub const STARTING: SensorState = SensorState(1);
    /// Frames are arriving.
    pub const STREAMING: SensorState = SensorState(2);
    /// Open, but no frame within the expected time.
    pub const STALLED: SensorState = SensorState(3);
    /// The device is gone from the bus; the unit is waiting for it to come back.
    pub const DISCONNECTED: SensorState = SensorState(4);
    /// The device reported an error the unit could not recover from by itself.
    pub const FAULT: SensorState = SensorState(5);

    /// A short name, `"unknown"` for codes this version does not know.
    pub const fn name(self) -> &'static str {
        match self.0 {
            1 => "starting",
            2 => "streaming",
            3 => "stalled",
            4 => "disconnected",
            5 => "fault",
            _ => "unknown",
        }
    }
}

/// Periodic health report of a unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Status {
    /// Frame rate achieved over the last report interval, in hundredths of a hertz.
    pub fps_centi_hz: u16,
    /// Frames captured since boot.
    pub frames_captured: u32,
    /// Frames lost or skipped since boot (sensor, parser or processing).
    pub frames_dropped: u32,
    /// Depth sensor state.
    pub sensor: SensorState,
    /// Seconds since boot.
    pub uptime_s: u32,
    /// Board temperature in tenths of a degree Celsius, if the unit can read it.
    pub temperature_decidegc: Option<i16>,
}

/// The host asks for the unit's clock (first half of an NTP-style exchange).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TimeRequest {
    /// Host clock when the request was sent, microseconds (t1).
    pub origin_us: u64,
}

/// The unit's answer: the host's t1 echoed, and the unit clock on receipt (t2) and on sending
/// (t3). The host stamps arrival (t4) and has the four timestamps of a
/// [`TimeSample`](crate::TimeSample).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TimeResponse {
    /// t1, echoed from the request.
    pub origin_us: u64,
    /// t2: unit clock when the request arrived, microseconds.
    pub receive_us: u64,
    /// t3: unit clock when this response was sent, microseconds.
    pub transmit_us: u64,
}

/// Messages from a unit to the host. The variant order is the wire tag: append only.
// No allocator to box `Skeletons` into; a decoded frame is moved once or twice at most.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Uplink {
    /// Tag 0.
    Hello(Hello),
    /// Tag 1.
    Skeletons(Skeletons),
    /// Tag 2.
    Status(Status),
    /// Tag 3.
    TimeResponse(TimeResponse),
}

/// Messages from the host to a unit. The variant order is the wire tag: append only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Downlink {
    /// Tag 0: start a clock exchange.
    TimeRequest(TimeRequest),
    /// Tag 1: send a `Hello` now (the host has just started, or lost track of the unit).
    HelloRequest,
    /// Tag 2 (since 1.1): start a new boot epoch now. The host restarted and closed the epoch
    /// the unit is sealing in (see the crate docs, "Boot epochs"), so it refuses those frames;
    /// the unit persists and bumps its epoch and carries on from sequence 0.
    StartEpoch,
}

/// Which way a message family travels; each direction is sealed under its own subkey.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Direction {
    /// Unit to host.
    Uplink,
    /// Host to unit.
    Downlink,
}

/// A message family that can be sealed into frames.
pub trait Message: Serialize + serde::de::DeserializeOwned + MaxSize {
    /// The direction this family travels.
    const DIRECTION: Direction;
    /// How many variants (wire tags) this version knows.
    const KINDS: u32;
}

impl Message for Uplink {
    const DIRECTION: Direction = Direction::Uplink;
    const KINDS: u32 = 4;
}

impl Message for Downlink {
    const DIRECTION: Direction = Direction::Downlink;
    const KINDS: u32 = 3;
}
