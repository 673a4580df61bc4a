//! A stand-in for libusb-1.0 and libudev that serves the project's loopback Xtion
//! ([`tools::xtion_sim`]) to PrimeSense's own PS1080 driver (`libPS1080.so`, shipped by Debian's
//! `libopenni2-0`).
//!
//! The project's rusb driver and its simulator were written from the same notes, so a misreading
//! shared by both passes every project test. The vendor driver is an independent reading of the
//! protocol: loading this library with `LD_PRELOAD` into a program that opens the Xtion through
//! OpenNI2 makes that driver talk to the simulator, and whatever it asks that the simulator does
//! not know, or decodes differently, is a finding (`docs/vendor-driver.md`).
//!
//! What the library exports, with the C ABI of the real libraries (only what `libPS1080.so`
//! imports, read with `nm -D`):
//! - [`usb`]: `libusb_*` - one simulated Xtion PRO (1d27:0601) on bus 1, its descriptors, control
//!   transfers answered by the simulated firmware, synchronous and asynchronous bulk transfers
//!   (completed from `libusb_handle_events_timeout` on the caller's thread, cancellation and
//!   timeouts honoured);
//! - [`udev`]: `udev_*` - an enumeration that finds the simulated device with the sysattrs a real
//!   one has (`idVendor`, `idProduct`, `busnum`, `devnum`, `serial`), and a monitor that never
//!   reports hot-plug events.
//!
//! The driver's udev references are versioned (`udev_new@LIBUDEV_183`); these exports are not.
//! glibc binds a versioned reference to an unversioned definition (the definition's version index
//! is the global one, which satisfies any non-hidden requirement), and `LD_PRELOAD` puts this
//! library first in the lookup scope, so the driver's calls land here while the real
//! `libudev.so.1` stays loaded (it must: the loader checks that the library named in the
//! driver's version needs provides `LIBUDEV_183`). `LD_DEBUG=bindings` shows each binding.
//!
//! Configuration comes from the environment ([`shared`]): fault injection, pacing, packet size
//! and a log file of every call and control request.
//!
//! No panic may cross into C: every export runs its body under [`guard`], which turns a panic
//! into the function's error value.

pub mod device;
pub mod shared;
pub mod udev;
pub mod usb;

use std::panic::{catch_unwind, AssertUnwindSafe};

/// Runs an export's body, turning a panic into `fallback` (unwinding into C is undefined
/// behaviour). The panic message still reaches the log through the default hook.
pub(crate) fn guard<T>(fallback: T, f: impl FnOnce() -> T) -> T {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or(fallback)
}
