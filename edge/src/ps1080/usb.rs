//! The USB boundary of the PS1080 driver: the [`UsbTransport`] trait the driver talks to, the
//! [`UsbConnector`] that (re-)opens a device, their typed errors and the device's USB constants.
//!
//! Everything above this module sees only these traits, so the same driver runs on real hardware
//! (`rusb_transport`) and on the loopback simulator in `tools::xtion_sim`.
//!
//! # Call sequence a transport must expect
//!
//! 1. [`UsbConnector::connect`] finds and opens the device (no `set_configuration`).
//! 2. [`UsbTransport::claim_interface`]`(0)`.
//! 3. Control traffic: vendor OUT transfers with `bmRequestType` [`REQUEST_TYPE_OUT`], then
//!    vendor IN transfers with [`REQUEST_TYPE_IN`], both with `bRequest`, `wValue` and `wIndex` 0.
//!    The driver re-reads after a timeout or an empty read until its own deadline passes.
//! 4. [`UsbTransport::set_alternate_setting`]`(0, alt)` with the firmware's bulk setting.
//! 5. [`UsbTransport::bulk_in`] on the depth endpoint in a loop, on a reader thread, while the
//!    control thread keeps sending commands: a transport is shared between two threads and takes
//!    `&self` everywhere.
//! 6. After [`UsbError::NoDevice`] the transport is dead; the driver calls
//!    [`UsbConnector::connect`] again for a fresh one.

use std::fmt;
use std::time::Duration;

/// PrimeSense's USB vendor id.
pub const VENDOR_ID: u16 = 0x1d27;

/// Product ids PrimeSense's PS1080 driver accepts: a reference-design PID, the Xtion with old
/// firmware, the Xtion with new firmware and the PrimeSense-branded Carmine.
pub const PRODUCT_IDS: [u16; 4] = [0x0500, 0x0600, 0x0601, 0x0609];

/// `bmRequestType` of a control command: vendor, host to device, recipient device.
pub const REQUEST_TYPE_OUT: u8 = 0x40;
/// `bmRequestType` of a control reply read: vendor, device to host, recipient device.
pub const REQUEST_TYPE_IN: u8 = 0xc0;

/// The interface the PS1080 streams on.
pub const INTERFACE: u8 = 0;

/// Bulk IN endpoint of the depth stream on firmware 5.2 and later.
pub const DEPTH_ENDPOINT: u8 = 0x81;
/// Bulk IN endpoint of the depth stream on firmware 5.0 and 5.1 (the image stream is on 0x81
/// there).
pub const DEPTH_ENDPOINT_FW50: u8 = 0x82;

/// What went wrong in one USB call.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum UsbError {
    /// The transfer did not complete within its timeout. Expected on an idle bulk endpoint and
    /// while the firmware prepares a control reply.
    Timeout,
    /// The device is gone (unplugged, reset or re-enumerated): reconnect.
    NoDevice,
    /// The endpoint stalled (`EPIPE`): the device refused the request.
    Pipe,
    /// The device offered more data than the buffer holds.
    Overflow,
    /// Anything else, with the backend's description.
    Other(String),
}

impl fmt::Display for UsbError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Timeout => f.write_str("USB transfer timed out"),
            Self::NoDevice => f.write_str("USB device disconnected"),
            Self::Pipe => f.write_str("USB endpoint stalled"),
            Self::Overflow => f.write_str("USB transfer overflowed its buffer"),
            Self::Other(m) => write!(f, "USB error: {m}"),
        }
    }
}

impl std::error::Error for UsbError {}

/// The setup stage of a control transfer, besides its data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlSetup {
    /// `bmRequestType`: [`REQUEST_TYPE_OUT`] or [`REQUEST_TYPE_IN`] for the PS1080.
    pub request_type: u8,
    /// `bRequest`.
    pub request: u8,
    /// `wValue`.
    pub value: u16,
    /// `wIndex`.
    pub index: u16,
}

impl ControlSetup {
    /// The PS1080 command write: vendor OUT, request 0, value 0, index 0.
    pub const PS1080_OUT: Self = Self {
        request_type: REQUEST_TYPE_OUT,
        request: 0,
        value: 0,
        index: 0,
    };
    /// The PS1080 reply read: vendor IN, request 0, value 0, index 0.
    pub const PS1080_IN: Self = Self {
        request_type: REQUEST_TYPE_IN,
        request: 0,
        value: 0,
        index: 0,
    };
}

/// The primitive USB operations the PS1080 driver needs, on one opened device.
///
/// All methods take `&self`: the control thread and the bulk reader thread use the same device
/// at once, as libusb allows.
pub trait UsbTransport: Send + Sync {
    /// Control transfer to the device; returns the bytes written.
    ///
    /// # Errors
    /// [`UsbError`] as the backend reports it.
    fn control_out(
        &self,
        setup: ControlSetup,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, UsbError>;

    /// Control transfer from the device into `buf`; returns the bytes read (0 is possible when
    /// the firmware has nothing ready).
    ///
    /// # Errors
    /// [`UsbError`] as the backend reports it.
    fn control_in(
        &self,
        setup: ControlSetup,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError>;

    /// Bulk read from `endpoint` into `buf`; returns the bytes read.
    ///
    /// # Errors
    /// [`UsbError::Timeout`] when nothing arrived in time, others as the backend reports them.
    fn bulk_in(&self, endpoint: u8, buf: &mut [u8], timeout: Duration) -> Result<usize, UsbError>;

    /// Claims `interface` for this process.
    ///
    /// # Errors
    /// [`UsbError`] as the backend reports it (busy, access denied, gone).
    fn claim_interface(&self, interface: u8) -> Result<(), UsbError>;

    /// Selects alternate setting `alt` of `interface` (bulk or isochronous endpoints).
    ///
    /// # Errors
    /// [`UsbError`] as the backend reports it.
    fn set_alternate_setting(&self, interface: u8, alt: u8) -> Result<(), UsbError>;
}

/// Finds and opens a PS1080, again after every disconnect.
pub trait UsbConnector: Send {
    /// The opened device.
    type Transport: UsbTransport + 'static;

    /// Opens the device.
    ///
    /// # Errors
    /// [`UsbError::NoDevice`] when none is attached; others as the backend reports them.
    fn connect(&mut self) -> Result<Self::Transport, UsbError>;
}
