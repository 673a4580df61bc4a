//! The real-hardware backend: [`UsbTransport`] and [`UsbConnector`] on libusb through `rusb`.
//!
//! This is the only module that names a `rusb` type. It finds PrimeSense devices
//! (VID 0x1d27, PIDs 0x0500 / 0x0600 / 0x0601 / 0x0609), optionally the one with a given USB
//! serial string (stable across re-plugs, unlike bus addresses), opens it without
//! `set_configuration` and lets libusb detach a kernel driver where one is bound.
//!
//! Reads are synchronous. libusb splits a long bulk read into URBs that are submitted together,
//! so the driver's transfer length sets how much is in flight; isochronous mode is not used
//! (rusb has no API for it, and bulk is the firmware's default on Linux).

use std::time::Duration;

use super::usb::{ControlSetup, UsbConnector, UsbError, UsbTransport, PRODUCT_IDS, VENDOR_ID};

fn map_err(e: rusb::Error) -> UsbError {
    match e {
        rusb::Error::Timeout => UsbError::Timeout,
        rusb::Error::NoDevice => UsbError::NoDevice,
        rusb::Error::Pipe => UsbError::Pipe,
        rusb::Error::Overflow => UsbError::Overflow,
        e => UsbError::Other(e.to_string()),
    }
}

/// A PS1080 seen on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundDevice {
    /// Bus number.
    pub bus: u8,
    /// Address on the bus.
    pub address: u8,
    /// USB product id.
    pub product_id: u16,
    /// The USB serial string, if the device could be opened to read it.
    pub serial: Option<String>,
}

/// Finds and opens a PS1080 with libusb.
pub struct RusbConnector {
    context: rusb::Context,
    serial: Option<String>,
}

impl RusbConnector {
    /// A connector that opens the first PS1080 found.
    ///
    /// # Errors
    /// [`UsbError`] if libusb cannot be initialised.
    pub fn new() -> Result<Self, UsbError> {
        Ok(Self {
            context: rusb::Context::new().map_err(map_err)?,
            serial: None,
        })
    }

    /// A connector that opens only the PS1080 whose USB serial string is `serial`.
    ///
    /// # Errors
    /// [`UsbError`] if libusb cannot be initialised.
    pub fn with_serial(serial: impl Into<String>) -> Result<Self, UsbError> {
        Ok(Self {
            serial: Some(serial.into()),
            ..Self::new()?
        })
    }

    /// Every PS1080 attached now.
    ///
    /// # Errors
    /// [`UsbError`] if the bus cannot be listed.
    pub fn list(&self) -> Result<Vec<FoundDevice>, UsbError> {
        use rusb::UsbContext;
        let mut out = Vec::new();
        for dev in self.context.devices().map_err(map_err)?.iter() {
            let Ok(desc) = dev.device_descriptor() else {
                continue;
            };
            if desc.vendor_id() != VENDOR_ID || !PRODUCT_IDS.contains(&desc.product_id()) {
                continue;
            }
            // Without permission to open (no udev rule) the serial stays unknown.
            let serial = dev
                .open()
                .ok()
                .and_then(|h| h.read_serial_number_string_ascii(&desc).ok());
            out.push(FoundDevice {
                bus: dev.bus_number(),
                address: dev.address(),
                product_id: desc.product_id(),
                serial,
            });
        }
        Ok(out)
    }
}

impl UsbConnector for RusbConnector {
    type Transport = RusbTransport;

    fn connect(&mut self) -> Result<RusbTransport, UsbError> {
        use rusb::UsbContext;
        let mut last_err = None;
        for dev in self.context.devices().map_err(map_err)?.iter() {
            let Ok(desc) = dev.device_descriptor() else {
                continue;
            };
            if desc.vendor_id() != VENDOR_ID || !PRODUCT_IDS.contains(&desc.product_id()) {
                continue;
            }
            let handle = match dev.open() {
                Ok(h) => h,
                Err(e) => {
                    last_err = Some(map_err(e));
                    continue;
                }
            };
            if let Some(want) = &self.serial {
                match handle.read_serial_number_string_ascii(&desc) {
                    Ok(s) if &s == want => {}
                    _ => continue,
                }
            }
            // Not every platform can detach kernel drivers; claiming reports a real conflict.
            let _ = handle.set_auto_detach_kernel_driver(true);
            return Ok(RusbTransport {
                handle,
                product_id: desc.product_id(),
            });
        }
        Err(last_err.unwrap_or(UsbError::NoDevice))
    }
}

/// An opened PS1080.
pub struct RusbTransport {
    handle: rusb::DeviceHandle<rusb::Context>,
    product_id: u16,
}

impl RusbTransport {
    /// The USB product id of the device.
    pub fn product_id(&self) -> u16 {
        self.product_id
    }
}

impl UsbTransport for RusbTransport {
    fn control_out(
        &self,
        setup: ControlSetup,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .write_control(
                setup.request_type,
                setup.request,
                setup.value,
                setup.index,
                data,
                timeout,
            )
            .map_err(map_err)
    }

    fn control_in(
        &self,
        setup: ControlSetup,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .read_control(
                setup.request_type,
                setup.request,
                setup.value,
                setup.index,
                buf,
                timeout,
            )
            .map_err(map_err)
    }

    fn bulk_in(&self, endpoint: u8, buf: &mut [u8], timeout: Duration) -> Result<usize, UsbError> {
        self.handle
            .read_bulk(endpoint, buf, timeout)
            .map_err(map_err)
    }

    fn claim_interface(&self, interface: u8) -> Result<(), UsbError> {
        self.handle.claim_interface(interface).map_err(map_err)
    }

    fn set_alternate_setting(&self, interface: u8, alt: u8) -> Result<(), UsbError> {
        self.handle
            .set_alternate_setting(interface, alt)
            .map_err(map_err)
    }
}
