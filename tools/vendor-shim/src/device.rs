//! The one simulated Xtion behind the shim: the simulator instance, the identity a real Xtion PRO
//! shows on the bus (descriptors, bus position, sysfs attributes) and the shim's log.
//!
//! The simulator is created on first use from the environment ([`crate::shared::sim_config`]),
//! because the shim is loaded into a process that knows nothing about it.

use std::collections::HashSet;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::sync::{Mutex, OnceLock, PoisonError};

use edge::ps1080::usb::{DEPTH_ENDPOINT, VENDOR_ID};
use tools::xtion_sim::{SimConnector, XtionSim};

use crate::shared;

/// Product id of the simulated device: the Xtion with new firmware.
pub const PRODUCT_ID: u16 = 0x0601;
/// Bus number the device sits on.
pub const BUS: u8 = 1;
/// Device address (udev `devnum`).
pub const ADDRESS: u8 = 5;
/// The device's sysfs path, as udev reports it.
pub const SYSPATH: &str = "/sys/devices/pci0000:00/0000:00:14.0/usb1/1-5";
/// Its device node (`/dev/bus/usb/BBB/DDD`).
pub const DEVNODE: &str = "/dev/bus/usb/001/005";
/// Manufacturer string (string descriptor 1), as a real Xtion reports it.
pub const MANUFACTURER: &str = "PrimeSense";
/// Product string (string descriptor 2), as a real Xtion reports it.
pub const PRODUCT: &str = "PrimeSense Device";
/// Bulk max packet size of every data endpoint (high speed).
pub const BULK_MAX_PACKET: u16 = 512;
/// Image and misc endpoints; they exist in the descriptors but carry nothing here.
pub const OTHER_ENDPOINTS: [u8; 2] = [0x82, 0x83];

/// The process-wide shim state.
pub struct Shim {
    /// The simulated device.
    pub sim: XtionSim,
    /// Opens it (one handle per `libusb_open`).
    pub connector: Mutex<SimConnector>,
    log: Option<Mutex<File>>,
    seen: Mutex<HashSet<&'static str>>,
}

static SHIM: OnceLock<Shim> = OnceLock::new();

/// The shim, created on first use.
pub fn shim() -> &'static Shim {
    SHIM.get_or_init(|| {
        let cfg = shared::sim_config(|k| std::env::var(k).ok());
        let sim = XtionSim::new(cfg, shared::ramp);
        let log = std::env::var_os(shared::ENV_LOG).and_then(|p| {
            OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .ok()
                .map(Mutex::new)
        });
        Shim {
            connector: Mutex::new(sim.connector()),
            sim,
            log,
            seen: Mutex::new(HashSet::new()),
        }
    })
}

impl Shim {
    /// Appends one line to the log file, if there is one.
    pub fn log(&self, line: impl FnOnce() -> String) {
        if let Some(f) = &self.log {
            let mut f = f.lock().unwrap_or_else(PoisonError::into_inner);
            // A failed log write must not change what the driver sees.
            let _ = writeln!(f, "{}", line());
        }
    }

    /// Logs the first call of each exported function (the evidence of what the driver uses).
    pub fn called(&self, name: &'static str) {
        let first = self
            .seen
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(name);
        if first {
            self.log(|| format!("call {name}"));
        }
    }

    /// Whether the device is on the bus.
    pub fn present(&self) -> bool {
        self.sim.is_plugged()
    }

    /// The serial number string (udev `serial`, the iSerial descriptor).
    pub fn serial(&self) -> String {
        self.sim.config().serial
    }
}

/// The 18-byte device descriptor a real Xtion PRO reports (USB 2.0, vendor-specific class, one
/// configuration, strings 1-3).
pub fn device_descriptor_bytes() -> [u8; 18] {
    let [vl, vh] = VENDOR_ID.to_le_bytes();
    let [pl, ph] = PRODUCT_ID.to_le_bytes();
    [
        18, 1, 0x00, 0x02, 0, 0, 0, 64, vl, vh, pl, ph, 0x01, 0x00, 1, 2, 3, 1,
    ]
}

/// One endpoint of an alternate setting: address, attributes (transfer type), max packet size.
pub type EndpointSpec = (u8, u8, u16);

/// Interface 0's alternate settings for firmware 5.8.16 and later: 0 bulk (the firmware's bulk
/// setting from 5.5 on), 1 isochronous, 2 low-bandwidth isochronous depth.
pub fn alt_settings() -> Vec<Vec<EndpointSpec>> {
    let eps = [DEPTH_ENDPOINT, OTHER_ENDPOINTS[0], OTHER_ENDPOINTS[1]];
    let bulk = eps.iter().map(|&e| (e, 2, BULK_MAX_PACKET)).collect();
    // High-bandwidth isochronous: 3 transactions of 1024 bytes per microframe (bits 11-12 = 2).
    let iso = eps.iter().map(|&e| (e, 1, 0x1400)).collect();
    let iso_low = eps.iter().map(|&e| (e, 1, 0x0400)).collect();
    vec![bulk, iso, iso_low]
}

/// The whole configuration descriptor (configuration, interface and endpoint descriptors), as a
/// `GET_DESCRIPTOR(CONFIGURATION)` control read returns it.
pub fn config_descriptor_bytes() -> Vec<u8> {
    let mut body = Vec::new();
    for (alt, eps) in alt_settings().iter().enumerate() {
        body.extend_from_slice(&[9, 4, 0, alt as u8, eps.len() as u8, 0xff, 0, 0, 0]);
        for &(addr, attr, mps) in eps {
            let [l, h] = mps.to_le_bytes();
            body.extend_from_slice(&[7, 5, addr, attr, l, h, if attr == 1 { 1 } else { 0 }]);
        }
    }
    let total = (9 + body.len()) as u16;
    let [tl, th] = total.to_le_bytes();
    // Bus powered, 500 mA (250 x 2 mA).
    let mut out = vec![9, 2, tl, th, 1, 1, 0, 0x80, 250];
    out.extend_from_slice(&body);
    out
}

/// String descriptor `index` (0: the language list), UTF-16LE as USB sends it.
pub fn string_descriptor_bytes(index: u8, serial: &str) -> Option<Vec<u8>> {
    let text = match index {
        0 => return Some(vec![4, 3, 0x09, 0x04]),
        1 => MANUFACTURER.to_string(),
        2 => PRODUCT.to_string(),
        3 => serial.to_string(),
        _ => return None,
    };
    let mut out = vec![0, 3];
    out.extend(text.encode_utf16().flat_map(u16::to_le_bytes));
    out[0] = out.len().min(255) as u8;
    Some(out)
}
