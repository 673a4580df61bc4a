//! The ASUS Xtion PRO / PrimeSense PS1080 depth driver.
//!
//! The module owns everything between the USB device and a [`DepthFrame`](crate::source::DepthFrame):
//!
//! ```text
//! UsbConnector -> UsbTransport --control--> ControlChannel (GM requests / RB replies)
//!                              --bulk 0x81--> reader thread -> PacketSplitter -> FrameAssembler
//!                                             -> Unpacker (11/12/16-bit) -> ShiftTable (mm)
//!                                             -> bounded channel -> Xtion::next_frame
//! ```
//!
//! - [`usb`]: the transport and connector traits, typed USB errors, VID/PIDs and endpoints.
//! - [`control`]: request and reply framing, opcodes, NACKs, retries and timeouts.
//! - [`params`]: firmware versions, parameter ids and values, the fixed-parameter block.
//! - [`packet`]: the streaming packet header and the byte-stream splitter.
//! - [`frame`]: frame assembly: packet-id gaps, padding, frame size checks.
//! - [`unpack`]: 11-, 12- and 16-bit pixel encodings with their carry across packets.
//! - [`shift`]: the shift-to-millimetre table from the device's constants, and its inverse.
//! - [`device`]: the [`Xtion`] driver, its open sequence and the [`DepthSource`](crate::source::DepthSource) impl.
//! - [`rusb_transport`]: libusb for real hardware; the only place a `rusb` type appears.
//!
//! Parsers and encoders are pure and never panic on input: bad bytes end up in counters or
//! typed errors. The encoders exist for the loopback simulator in `tools::xtion_sim`, so both
//! sides of the wire share one definition.

pub mod control;
pub mod device;
pub mod frame;
pub mod packet;
pub mod params;
mod reader;
pub mod rusb_transport;
pub mod shift;
pub mod unpack;
pub mod usb;

pub use control::{ControlChannel, ControlError, ControlTimings, NackCode, Opcode};
pub use device::{DeviceInfo, Xtion, XtionConfig, XtionError, XtionStats};
pub use frame::{DepthStreamParser, FrameLayout, ShiftFrame, StreamStats};
pub use params::{DepthFormat, FirmwareVersion, FixedParams, Resolution};
pub use reader::ReaderStats;
pub use rusb_transport::{RusbConnector, RusbTransport};
pub use shift::{DepthConstants, ShiftTable};
pub use usb::{ControlSetup, UsbConnector, UsbError, UsbTransport};
