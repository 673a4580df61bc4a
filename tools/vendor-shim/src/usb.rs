//! The libusb-1.0 C ABI over the simulated Xtion: the functions `libPS1080.so` imports, and no
//! others.
//!
//! - One device (1d27:0601 on bus 1, address 5) in `libusb_get_device_list`, with a real Xtion
//!   PRO's device and configuration descriptors (interface 0: alt 0 bulk 0x81/0x82/0x83 with
//!   512-byte packets, alt 1 and 2 isochronous).
//! - `libusb_open` connects a [`SimTransport`]; claim and alternate setting go to it.
//! - Vendor control transfers are the PS1080 host protocol and go to the simulated firmware;
//!   standard `GET_DESCRIPTOR` and `GET_INTERFACE` are answered here, as the USB core answers them.
//! - Synchronous bulk/interrupt reads call [`UsbTransport::bulk_in`] directly.
//! - Asynchronous transfers are queued per (handle, endpoint) and served in submission order by
//!   one worker thread per endpoint, which stands in for the host controller. A finished
//!   transfer is only *reported*: its status is written and its callback called from
//!   `libusb_handle_events_timeout`, on the caller's thread, as libusb does. A transfer ends
//!   with the first data the simulator has (as a short packet ends one on the bus). Cancelling a
//!   queued transfer finishes it at once; cancelling the one being filled takes effect within
//!   one polling slice. A transfer's timeout runs from submission.
//!
//! Pointers handed to C (`libusb_device`, `libusb_device_handle`, `libusb_context`) are opaque
//! boxes this module owns; the transfer struct is the public `struct libusb_transfer`, allocated
//! here with room for its isochronous packet descriptors.

use std::collections::{HashMap, VecDeque};
use std::ffi::{c_int, c_uchar, c_uint, c_void};
use std::ptr;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock, PoisonError};
use std::time::{Duration, Instant};

use edge::ps1080::control::{scan_reply, ReplyScan, Request};
use edge::ps1080::{ControlSetup, UsbConnector, UsbError, UsbTransport};
use tools::xtion_sim::SimTransport;

use crate::device::{self, shim, ADDRESS, BUS};
use crate::guard;

/// `LIBUSB_SUCCESS`.
pub const SUCCESS: c_int = 0;
/// `LIBUSB_ERROR_IO`.
pub const ERROR_IO: c_int = -1;
/// `LIBUSB_ERROR_INVALID_PARAM`.
pub const ERROR_INVALID_PARAM: c_int = -2;
/// `LIBUSB_ERROR_NO_DEVICE`.
pub const ERROR_NO_DEVICE: c_int = -4;
/// `LIBUSB_ERROR_NOT_FOUND`.
pub const ERROR_NOT_FOUND: c_int = -5;
/// `LIBUSB_ERROR_BUSY`.
pub const ERROR_BUSY: c_int = -6;
/// `LIBUSB_ERROR_TIMEOUT`.
pub const ERROR_TIMEOUT: c_int = -7;
/// `LIBUSB_ERROR_OVERFLOW`.
pub const ERROR_OVERFLOW: c_int = -8;
/// `LIBUSB_ERROR_PIPE`.
pub const ERROR_PIPE: c_int = -9;
/// `LIBUSB_ERROR_NOT_SUPPORTED`.
pub const ERROR_NOT_SUPPORTED: c_int = -12;
/// `LIBUSB_ERROR_OTHER`.
pub const ERROR_OTHER: c_int = -99;

/// `enum libusb_transfer_status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum TransferStatus {
    /// `LIBUSB_TRANSFER_COMPLETED`.
    Completed = 0,
    /// `LIBUSB_TRANSFER_ERROR`.
    Error = 1,
    /// `LIBUSB_TRANSFER_TIMED_OUT`.
    TimedOut = 2,
    /// `LIBUSB_TRANSFER_CANCELLED`.
    Cancelled = 3,
    /// `LIBUSB_TRANSFER_STALL`.
    Stall = 4,
    /// `LIBUSB_TRANSFER_NO_DEVICE`.
    NoDevice = 5,
    /// `LIBUSB_TRANSFER_OVERFLOW`.
    Overflow = 6,
}

/// `LIBUSB_TRANSFER_TYPE_BULK`.
const TRANSFER_TYPE_BULK: u8 = 2;
/// `LIBUSB_TRANSFER_TYPE_INTERRUPT`.
const TRANSFER_TYPE_INTERRUPT: u8 = 3;
/// `LIBUSB_TRANSFER_FREE_BUFFER`: free the buffer with the transfer.
const TRANSFER_FREE_BUFFER: u8 = 1 << 1;
/// `LIBUSB_TRANSFER_FREE_TRANSFER`: free the transfer after its callback.
const TRANSFER_FREE_TRANSFER: u8 = 1 << 2;

/// How long a worker waits in one simulator read before it looks at cancellation again.
const POLL_SLICE: Duration = Duration::from_millis(50);
/// Stand-in for "no timeout" (libusb's 0) in calls that need a finite one.
const FOREVER: Duration = Duration::from_secs(24 * 3600);

/// `struct libusb_device_descriptor`.
#[repr(C)]
#[allow(non_snake_case, missing_docs)]
pub struct DeviceDescriptor {
    pub bLength: u8,
    pub bDescriptorType: u8,
    pub bcdUSB: u16,
    pub bDeviceClass: u8,
    pub bDeviceSubClass: u8,
    pub bDeviceProtocol: u8,
    pub bMaxPacketSize0: u8,
    pub idVendor: u16,
    pub idProduct: u16,
    pub bcdDevice: u16,
    pub iManufacturer: u8,
    pub iProduct: u8,
    pub iSerialNumber: u8,
    pub bNumConfigurations: u8,
}

/// `struct libusb_endpoint_descriptor`.
#[repr(C)]
#[allow(non_snake_case, missing_docs)]
pub struct EndpointDescriptor {
    pub bLength: u8,
    pub bDescriptorType: u8,
    pub bEndpointAddress: u8,
    pub bmAttributes: u8,
    pub wMaxPacketSize: u16,
    pub bInterval: u8,
    pub bRefresh: u8,
    pub bSynchAddress: u8,
    pub extra: *const c_uchar,
    pub extra_length: c_int,
}

/// `struct libusb_interface_descriptor`.
#[repr(C)]
#[allow(non_snake_case, missing_docs)]
pub struct InterfaceDescriptor {
    pub bLength: u8,
    pub bDescriptorType: u8,
    pub bInterfaceNumber: u8,
    pub bAlternateSetting: u8,
    pub bNumEndpoints: u8,
    pub bInterfaceClass: u8,
    pub bInterfaceSubClass: u8,
    pub bInterfaceProtocol: u8,
    pub iInterface: u8,
    pub endpoint: *const EndpointDescriptor,
    pub extra: *const c_uchar,
    pub extra_length: c_int,
}

/// `struct libusb_interface`.
#[repr(C)]
#[allow(missing_docs)]
pub struct Interface {
    pub altsetting: *const InterfaceDescriptor,
    pub num_altsetting: c_int,
}

/// `struct libusb_config_descriptor`.
#[repr(C)]
#[allow(non_snake_case, missing_docs)]
pub struct ConfigDescriptor {
    pub bLength: u8,
    pub bDescriptorType: u8,
    pub wTotalLength: u16,
    pub bNumInterfaces: u8,
    pub bConfigurationValue: u8,
    pub iConfiguration: u8,
    pub bmAttributes: u8,
    pub MaxPower: u8,
    pub interface: *const Interface,
    pub extra: *const c_uchar,
    pub extra_length: c_int,
}

/// `struct libusb_iso_packet_descriptor`.
#[repr(C)]
#[allow(missing_docs)]
pub struct IsoPacketDescriptor {
    pub length: c_uint,
    pub actual_length: c_uint,
    pub status: c_int,
}

/// `libusb_transfer_cb_fn`.
pub type TransferCallback = Option<unsafe extern "C" fn(*mut Transfer)>;

/// `struct libusb_transfer` (followed in memory by `num_iso_packets` packet descriptors).
#[repr(C)]
#[allow(missing_docs)]
pub struct Transfer {
    pub dev_handle: *mut DeviceHandle,
    pub flags: u8,
    pub endpoint: c_uchar,
    pub transfer_type: c_uchar,
    pub timeout: c_uint,
    pub status: c_int,
    pub length: c_int,
    pub actual_length: c_int,
    pub callback: TransferCallback,
    pub user_data: *mut c_void,
    pub buffer: *mut c_uchar,
    pub num_iso_packets: c_int,
    pub iso_packet_desc: [IsoPacketDescriptor; 0],
}

/// `libusb_context`: opaque; only its address is used.
pub struct Context {
    _private: u8,
}

/// `libusb_device`: the one simulated device.
pub struct Device {
    _private: u8,
}

/// `libusb_device_handle`: one open of the device.
pub struct DeviceHandle {
    inner: Arc<HandleInner>,
}

/// What a handle and its in-flight transfers share (a transfer may outlive a careless close).
struct HandleInner {
    transport: SimTransport,
    alt: AtomicU8,
    closed: AtomicBool,
    endpoints: Mutex<HashMap<u8, Arc<EndpointQueue>>>,
}

/// `struct timeval`.
#[repr(C)]
#[allow(missing_docs)]
pub struct Timeval {
    pub tv_sec: libc::time_t,
    pub tv_usec: libc::suseconds_t,
}

/// The single device object; C code compares and passes around its address.
fn the_device() -> *mut Device {
    static DEVICE: OnceLock<usize> = OnceLock::new();
    *DEVICE.get_or_init(|| Box::into_raw(Box::new(Device { _private: 0 })) as usize) as *mut Device
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn usb_error_code(e: &UsbError) -> c_int {
    match e {
        UsbError::Timeout => ERROR_TIMEOUT,
        UsbError::NoDevice => ERROR_NO_DEVICE,
        UsbError::Pipe => ERROR_PIPE,
        UsbError::Overflow => ERROR_OVERFLOW,
        _ => ERROR_IO,
    }
}

fn usb_error_status(e: &UsbError) -> TransferStatus {
    match e {
        UsbError::Timeout => TransferStatus::TimedOut,
        UsbError::NoDevice => TransferStatus::NoDevice,
        UsbError::Pipe => TransferStatus::Stall,
        UsbError::Overflow => TransferStatus::Overflow,
        _ => TransferStatus::Error,
    }
}

fn timeout_of(ms: c_uint) -> Duration {
    if ms == 0 {
        FOREVER
    } else {
        Duration::from_millis(u64::from(ms))
    }
}

// ---------------------------------------------------------------------------------------------
// Asynchronous transfers
// ---------------------------------------------------------------------------------------------

/// A submitted transfer, by address (the C struct stays where the caller allocated it).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
struct TransferPtr(usize);

// SAFETY: the address is only dereferenced under libusb's rules: the worker writes the buffer
// while the transfer is in flight (the caller may not touch it then), and only
// `libusb_handle_events_timeout` writes the struct's status fields.
unsafe impl Send for TransferPtr {}

/// One queued or running transfer.
struct Pending {
    ptr: TransferPtr,
    endpoint: u8,
    buffer: usize,
    length: usize,
    deadline: Option<Instant>,
    cancelled: Arc<AtomicBool>,
}

/// The submission-ordered queue of one endpoint of one handle, and its worker.
struct EndpointQueue {
    queue: Mutex<VecDeque<Pending>>,
    wake: Condvar,
}

/// A finished transfer waiting to be reported by `libusb_handle_events_timeout`.
struct Done {
    ptr: TransferPtr,
    status: TransferStatus,
    actual: usize,
}

/// Process-wide transfer bookkeeping.
struct Reactor {
    /// Transfers submitted and not yet reported, with their cancel flags.
    in_flight: Mutex<HashMap<TransferPtr, Arc<AtomicBool>>>,
    done: Mutex<VecDeque<Done>>,
    done_wake: Condvar,
}

fn reactor() -> &'static Reactor {
    static R: OnceLock<Reactor> = OnceLock::new();
    R.get_or_init(|| Reactor {
        in_flight: Mutex::new(HashMap::new()),
        done: Mutex::new(VecDeque::new()),
        done_wake: Condvar::new(),
    })
}

fn finish(ptr: TransferPtr, status: TransferStatus, actual: usize) {
    let r = reactor();
    lock(&r.done).push_back(Done {
        ptr,
        status,
        actual,
    });
    r.done_wake.notify_all();
}

/// The worker of one endpoint: fills transfers in submission order from the simulator.
fn endpoint_worker(handle: Arc<HandleInner>, queue: Arc<EndpointQueue>) {
    loop {
        let job = {
            let mut q = lock(&queue.queue);
            loop {
                if let Some(j) = q.pop_front() {
                    break j;
                }
                if handle.closed.load(Ordering::Acquire) {
                    return;
                }
                q = queue
                    .wake
                    .wait_timeout(q, POLL_SLICE)
                    .unwrap_or_else(PoisonError::into_inner)
                    .0;
            }
        };
        let (status, actual) = run_transfer(&handle, &job);
        finish(job.ptr, status, actual);
    }
}

/// Fills one transfer: the first data the simulator has ends it (a short packet on the bus).
fn run_transfer(handle: &HandleInner, job: &Pending) -> (TransferStatus, usize) {
    loop {
        if job.cancelled.load(Ordering::Acquire) {
            return (TransferStatus::Cancelled, 0);
        }
        if handle.closed.load(Ordering::Acquire) {
            return (TransferStatus::NoDevice, 0);
        }
        let slice = match job.deadline {
            Some(d) => {
                let left = d.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return (TransferStatus::TimedOut, 0);
                }
                left.min(POLL_SLICE)
            }
            None => POLL_SLICE,
        };
        // SAFETY: `buffer` / `length` come from the submitted transfer, whose buffer the caller
        // must keep valid and untouched until the transfer is reported (libusb's contract).
        let buf = unsafe { std::slice::from_raw_parts_mut(job.buffer as *mut u8, job.length) };
        match handle.transport.bulk_in(job.endpoint, buf, slice) {
            Ok(0) | Err(UsbError::Timeout) => continue,
            Ok(n) => return (TransferStatus::Completed, n),
            Err(e) => return (usb_error_status(&e), 0),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Exports
// ---------------------------------------------------------------------------------------------

/// `int libusb_init(libusb_context **ctx)`.
///
/// # Safety
/// `ctx` is null or valid for a pointer write.
#[no_mangle]
pub unsafe extern "C" fn libusb_init(ctx: *mut *mut Context) -> c_int {
    guard(ERROR_OTHER, || {
        shim().called("libusb_init");
        static CTX: OnceLock<usize> = OnceLock::new();
        let c = *CTX.get_or_init(|| Box::into_raw(Box::new(Context { _private: 0 })) as usize);
        if !ctx.is_null() {
            // SAFETY: checked non-null; the caller provides the slot.
            unsafe { *ctx = c as *mut Context };
        }
        SUCCESS
    })
}

/// `void libusb_exit(libusb_context *ctx)`: the simulated bus lives as long as the process.
#[no_mangle]
pub extern "C" fn libusb_exit(_ctx: *mut Context) {
    guard((), || shim().called("libusb_exit"));
}

/// `ssize_t libusb_get_device_list(libusb_context *ctx, libusb_device ***list)`.
///
/// # Safety
/// `list` is valid for a pointer write.
#[no_mangle]
pub unsafe extern "C" fn libusb_get_device_list(
    _ctx: *mut Context,
    list: *mut *mut *mut Device,
) -> isize {
    guard(ERROR_OTHER as isize, || {
        let s = shim();
        s.called("libusb_get_device_list");
        if list.is_null() {
            return ERROR_INVALID_PARAM as isize;
        }
        // A NULL-terminated array, as libusb returns; freed by libusb_free_device_list.
        let n = usize::from(s.present());
        let mut v: Vec<*mut Device> = vec![ptr::null_mut(); 2];
        if n == 1 {
            v[0] = the_device();
        }
        let boxed: Box<[*mut Device]> = v.into_boxed_slice();
        // SAFETY: checked non-null above.
        unsafe { *list = Box::into_raw(boxed) as *mut *mut Device };
        n as isize
    })
}

/// `void libusb_free_device_list(libusb_device **list, int unref_devices)`.
///
/// # Safety
/// `list` is null or came from [`libusb_get_device_list`].
#[no_mangle]
pub unsafe extern "C" fn libusb_free_device_list(list: *mut *mut Device, _unref: c_int) {
    guard((), || {
        shim().called("libusb_free_device_list");
        if !list.is_null() {
            // SAFETY: every list this module hands out is a boxed slice of two pointers.
            drop(unsafe { Box::from_raw(ptr::slice_from_raw_parts_mut(list, 2)) });
        }
    });
}

/// `int libusb_get_device_descriptor(libusb_device *dev, struct libusb_device_descriptor *desc)`.
///
/// # Safety
/// `desc` is valid for a write of the struct.
#[no_mangle]
pub unsafe extern "C" fn libusb_get_device_descriptor(
    dev: *mut Device,
    desc: *mut DeviceDescriptor,
) -> c_int {
    guard(ERROR_OTHER, || {
        shim().called("libusb_get_device_descriptor");
        if dev != the_device() || desc.is_null() {
            return ERROR_INVALID_PARAM;
        }
        let b = device::device_descriptor_bytes();
        let w = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        let d = DeviceDescriptor {
            bLength: b[0],
            bDescriptorType: b[1],
            bcdUSB: w(2),
            bDeviceClass: b[4],
            bDeviceSubClass: b[5],
            bDeviceProtocol: b[6],
            bMaxPacketSize0: b[7],
            idVendor: w(8),
            idProduct: w(10),
            bcdDevice: w(12),
            iManufacturer: b[14],
            iProduct: b[15],
            iSerialNumber: b[16],
            bNumConfigurations: b[17],
        };
        // SAFETY: checked non-null; the caller provides the struct.
        unsafe { desc.write(d) };
        SUCCESS
    })
}

/// The parsed configuration descriptor, built once and shared by every caller (freeing it is a
/// no-op, so no caller can free it under another).
fn config_descriptor() -> *const ConfigDescriptor {
    static CONFIG: OnceLock<usize> = OnceLock::new();
    *CONFIG.get_or_init(|| {
        let alts: Vec<InterfaceDescriptor> = device::alt_settings()
            .into_iter()
            .enumerate()
            .map(|(alt, eps)| {
                let eps: Vec<EndpointDescriptor> = eps
                    .into_iter()
                    .map(|(addr, attr, mps)| EndpointDescriptor {
                        bLength: 7,
                        bDescriptorType: 5,
                        bEndpointAddress: addr,
                        bmAttributes: attr,
                        wMaxPacketSize: mps,
                        bInterval: u8::from(attr == 1),
                        bRefresh: 0,
                        bSynchAddress: 0,
                        extra: ptr::null(),
                        extra_length: 0,
                    })
                    .collect();
                let n = eps.len() as u8;
                InterfaceDescriptor {
                    bLength: 9,
                    bDescriptorType: 4,
                    bInterfaceNumber: 0,
                    bAlternateSetting: alt as u8,
                    bNumEndpoints: n,
                    bInterfaceClass: 0xff,
                    bInterfaceSubClass: 0,
                    bInterfaceProtocol: 0,
                    iInterface: 0,
                    endpoint: Box::leak(eps.into_boxed_slice()).as_ptr(),
                    extra: ptr::null(),
                    extra_length: 0,
                }
            })
            .collect();
        let num = alts.len() as c_int;
        let iface = Box::leak(Box::new(Interface {
            altsetting: Box::leak(alts.into_boxed_slice()).as_ptr(),
            num_altsetting: num,
        }));
        let raw = device::config_descriptor_bytes();
        let cfg = Box::leak(Box::new(ConfigDescriptor {
            bLength: raw[0],
            bDescriptorType: raw[1],
            wTotalLength: u16::from_le_bytes([raw[2], raw[3]]),
            bNumInterfaces: raw[4],
            bConfigurationValue: raw[5],
            iConfiguration: raw[6],
            bmAttributes: raw[7],
            MaxPower: raw[8],
            interface: iface,
            extra: ptr::null(),
            extra_length: 0,
        }));
        cfg as *const ConfigDescriptor as usize
    }) as *const ConfigDescriptor
}

/// `int libusb_get_active_config_descriptor(libusb_device *dev, struct libusb_config_descriptor **config)`.
///
/// # Safety
/// `config` is valid for a pointer write.
#[no_mangle]
pub unsafe extern "C" fn libusb_get_active_config_descriptor(
    dev: *mut Device,
    config: *mut *const ConfigDescriptor,
) -> c_int {
    guard(ERROR_OTHER, || {
        shim().called("libusb_get_active_config_descriptor");
        if dev != the_device() || config.is_null() {
            return ERROR_INVALID_PARAM;
        }
        // SAFETY: checked non-null.
        unsafe { *config = config_descriptor() };
        SUCCESS
    })
}

/// `void libusb_free_config_descriptor(struct libusb_config_descriptor *config)`: the
/// descriptor is shared and static.
#[no_mangle]
pub extern "C" fn libusb_free_config_descriptor(_config: *const ConfigDescriptor) {
    guard((), || shim().called("libusb_free_config_descriptor"));
}

/// `uint8_t libusb_get_bus_number(libusb_device *dev)`.
#[no_mangle]
pub extern "C" fn libusb_get_bus_number(_dev: *mut Device) -> u8 {
    guard(0, || {
        shim().called("libusb_get_bus_number");
        BUS
    })
}

/// `uint8_t libusb_get_device_address(libusb_device *dev)`.
#[no_mangle]
pub extern "C" fn libusb_get_device_address(_dev: *mut Device) -> u8 {
    guard(0, || {
        shim().called("libusb_get_device_address");
        ADDRESS
    })
}

/// `libusb_device *libusb_ref_device(libusb_device *dev)`: the device is never freed.
#[no_mangle]
pub extern "C" fn libusb_ref_device(dev: *mut Device) -> *mut Device {
    guard(dev, || {
        shim().called("libusb_ref_device");
        dev
    })
}

/// `void libusb_unref_device(libusb_device *dev)`.
#[no_mangle]
pub extern "C" fn libusb_unref_device(_dev: *mut Device) {
    guard((), || shim().called("libusb_unref_device"));
}

/// `int libusb_open(libusb_device *dev, libusb_device_handle **handle)`.
///
/// # Safety
/// `handle` is valid for a pointer write.
#[no_mangle]
pub unsafe extern "C" fn libusb_open(dev: *mut Device, handle: *mut *mut DeviceHandle) -> c_int {
    guard(ERROR_OTHER, || {
        let s = shim();
        s.called("libusb_open");
        if dev != the_device() || handle.is_null() {
            return ERROR_INVALID_PARAM;
        }
        match lock(&s.connector).connect() {
            Ok(transport) => {
                let h = Box::new(DeviceHandle {
                    inner: Arc::new(HandleInner {
                        transport,
                        alt: AtomicU8::new(0),
                        closed: AtomicBool::new(false),
                        endpoints: Mutex::new(HashMap::new()),
                    }),
                });
                // SAFETY: checked non-null.
                unsafe { *handle = Box::into_raw(h) };
                s.log(|| "open".into());
                SUCCESS
            }
            Err(e) => usb_error_code(&e),
        }
    })
}

/// `void libusb_close(libusb_device_handle *handle)`.
///
/// # Safety
/// `handle` is null or came from [`libusb_open`] and is not used again.
#[no_mangle]
pub unsafe extern "C" fn libusb_close(handle: *mut DeviceHandle) {
    guard((), || {
        let s = shim();
        s.called("libusb_close");
        if handle.is_null() {
            return;
        }
        // SAFETY: the caller gives the handle back; it came from Box::into_raw in libusb_open.
        let h = unsafe { Box::from_raw(handle) };
        h.inner.closed.store(true, Ordering::Release);
        for q in lock(&h.inner.endpoints).values() {
            q.wake.notify_all();
        }
        s.log(|| "close".into());
    });
}

/// `libusb_device *libusb_get_device(libusb_device_handle *handle)`.
#[no_mangle]
pub extern "C" fn libusb_get_device(_handle: *mut DeviceHandle) -> *mut Device {
    guard(ptr::null_mut(), || {
        shim().called("libusb_get_device");
        the_device()
    })
}

/// The handle behind a C pointer.
///
/// # Safety
/// `handle` is null or a live handle from [`libusb_open`].
unsafe fn handle_ref<'a>(handle: *mut DeviceHandle) -> Option<&'a DeviceHandle> {
    // SAFETY: per the function's contract.
    unsafe { handle.as_ref() }
}

/// `int libusb_claim_interface(libusb_device_handle *handle, int interface_number)`.
///
/// # Safety
/// `handle` is null or a live handle.
#[no_mangle]
pub unsafe extern "C" fn libusb_claim_interface(handle: *mut DeviceHandle, iface: c_int) -> c_int {
    guard(ERROR_OTHER, || {
        let s = shim();
        s.called("libusb_claim_interface");
        // SAFETY: per the function's contract.
        let Some(h) = (unsafe { handle_ref(handle) }) else {
            return ERROR_INVALID_PARAM;
        };
        let Ok(iface) = u8::try_from(iface) else {
            return ERROR_NOT_FOUND;
        };
        let r = h.inner.transport.claim_interface(iface);
        s.log(|| format!("claim_interface {iface} -> {r:?}"));
        match r {
            Ok(()) => SUCCESS,
            Err(UsbError::Other(_)) => ERROR_BUSY,
            Err(e) => usb_error_code(&e),
        }
    })
}

/// `int libusb_release_interface(libusb_device_handle *handle, int interface_number)`: the
/// claim ends with the handle.
#[no_mangle]
pub extern "C" fn libusb_release_interface(_handle: *mut DeviceHandle, _iface: c_int) -> c_int {
    guard(ERROR_OTHER, || {
        shim().called("libusb_release_interface");
        SUCCESS
    })
}

/// `int libusb_set_interface_alt_setting(libusb_device_handle *handle, int interface, int alt)`.
///
/// # Safety
/// `handle` is null or a live handle.
#[no_mangle]
pub unsafe extern "C" fn libusb_set_interface_alt_setting(
    handle: *mut DeviceHandle,
    iface: c_int,
    alt: c_int,
) -> c_int {
    guard(ERROR_OTHER, || {
        let s = shim();
        s.called("libusb_set_interface_alt_setting");
        // SAFETY: per the function's contract.
        let Some(h) = (unsafe { handle_ref(handle) }) else {
            return ERROR_INVALID_PARAM;
        };
        let (Ok(iface), Ok(alt)) = (u8::try_from(iface), u8::try_from(alt)) else {
            return ERROR_NOT_FOUND;
        };
        let r = h.inner.transport.set_alternate_setting(iface, alt);
        s.log(|| format!("set_interface_alt_setting {iface} {alt} -> {r:?}"));
        match r {
            Ok(()) => {
                h.inner.alt.store(alt, Ordering::Release);
                SUCCESS
            }
            Err(UsbError::Other(_)) => ERROR_NOT_FOUND,
            Err(e) => usb_error_code(&e),
        }
    })
}

/// Logs a PS1080 request (OUT) or reply (IN) as hex, with the decoded opcode and error word.
fn log_control(out: bool, setup: ControlSetup, data: &[u8], result: c_int, timeout_ms: c_uint) {
    shim().log(|| {
        let hex: String = data.iter().map(|b| format!("{b:02x}")).collect();
        let what = if out {
            match Request::decode(data) {
                Some(r) => format!(
                    "op={} id={} payload={}",
                    r.opcode.0,
                    r.id,
                    r.payload
                        .iter()
                        .map(|b| format!("{b:02x}"))
                        .collect::<String>()
                ),
                None => "undecodable".into(),
            }
        } else {
            match scan_reply(data) {
                ReplyScan::Found(at, h) => format!(
                    "at={at} op={} id={} error={} data_len={}",
                    h.opcode.0,
                    h.id,
                    h.error.0,
                    h.data_len()
                ),
                _ => "no-reply-header".into(),
            }
        };
        format!(
            "ctrl-{} type={:#04x} req={} timeout={timeout_ms}ms -> {result} {what} bytes={hex}",
            if out { "out" } else { "in" },
            setup.request_type,
            setup.request
        )
    });
}

/// A standard request answered by the (simulated) USB device core, not the PS1080 firmware.
fn standard_request(h: &DeviceHandle, setup: ControlSetup, buf: &mut [u8]) -> c_int {
    const GET_DESCRIPTOR: u8 = 6;
    const GET_CONFIGURATION: u8 = 8;
    const GET_INTERFACE: u8 = 10;
    let reply: Option<Vec<u8>> = match (setup.request_type, setup.request) {
        (0x80, GET_DESCRIPTOR) => {
            let [index, kind] = setup.value.to_le_bytes();
            match kind {
                1 => Some(device::device_descriptor_bytes().to_vec()),
                2 => Some(device::config_descriptor_bytes()),
                3 => device::string_descriptor_bytes(index, &shim().serial()),
                _ => None,
            }
        }
        (0x80, GET_CONFIGURATION) => Some(vec![1]),
        (0x81, GET_INTERFACE) => Some(vec![h.inner.alt.load(Ordering::Acquire)]),
        _ => None,
    };
    match reply {
        Some(r) => {
            let n = r.len().min(buf.len());
            buf[..n].copy_from_slice(&r[..n]);
            n as c_int
        }
        None => ERROR_PIPE,
    }
}

/// `int libusb_control_transfer(libusb_device_handle *dev_handle, uint8_t request_type,
/// uint8_t bRequest, uint16_t wValue, uint16_t wIndex, unsigned char *data, uint16_t wLength,
/// unsigned int timeout)`.
///
/// # Safety
/// `handle` is null or a live handle; `data` is valid for `length` bytes (read for OUT, written
/// for IN) or `length` is 0.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn libusb_control_transfer(
    handle: *mut DeviceHandle,
    request_type: u8,
    request: u8,
    value: u16,
    index: u16,
    data: *mut c_uchar,
    length: u16,
    timeout: c_uint,
) -> c_int {
    guard(ERROR_OTHER, || {
        shim().called("libusb_control_transfer");
        // SAFETY: per the function's contract.
        let Some(h) = (unsafe { handle_ref(handle) }) else {
            return ERROR_INVALID_PARAM;
        };
        let setup = ControlSetup {
            request_type,
            request,
            value,
            index,
        };
        let len = usize::from(length);
        if len > 0 && data.is_null() {
            return ERROR_INVALID_PARAM;
        }
        let mut empty = [0u8; 0];
        let buf: &mut [u8] = if len == 0 {
            &mut empty
        } else {
            // SAFETY: non-null and `length` bytes long per the contract.
            unsafe { std::slice::from_raw_parts_mut(data, len) }
        };
        let t = timeout_of(timeout);
        let is_in = request_type & 0x80 != 0;
        // Type bits 5-6: 0 standard, 2 vendor.
        if (request_type >> 5) & 3 == 0 {
            let r = standard_request(h, setup, buf);
            shim().log(|| {
                format!("ctrl-std type={request_type:#04x} req={request} value={value:#06x} -> {r}")
            });
            return r;
        }
        let r = if is_in {
            h.inner.transport.control_in(setup, buf, t)
        } else {
            h.inner.transport.control_out(setup, buf, t)
        };
        let code = match &r {
            Ok(n) => *n as c_int,
            Err(e) => usb_error_code(e),
        };
        let shown = match r {
            Ok(n) => &buf[..n.min(buf.len())],
            Err(_) => &[][..],
        };
        log_control(
            !is_in,
            setup,
            if is_in { shown } else { buf },
            code,
            timeout,
        );
        code
    })
}

/// A synchronous bulk or interrupt transfer.
///
/// # Safety
/// As [`libusb_bulk_transfer`].
unsafe fn sync_transfer(
    name: &'static str,
    handle: *mut DeviceHandle,
    endpoint: c_uchar,
    data: *mut c_uchar,
    length: c_int,
    transferred: *mut c_int,
    timeout: c_uint,
) -> c_int {
    guard(ERROR_OTHER, || {
        let s = shim();
        s.called(name);
        // SAFETY: per the function's contract.
        let Some(h) = (unsafe { handle_ref(handle) }) else {
            return ERROR_INVALID_PARAM;
        };
        let Ok(len) = usize::try_from(length) else {
            return ERROR_INVALID_PARAM;
        };
        if data.is_null() && len > 0 {
            return ERROR_INVALID_PARAM;
        }
        if !transferred.is_null() {
            // SAFETY: checked non-null.
            unsafe { *transferred = 0 };
        }
        if endpoint & 0x80 == 0 {
            // The device has no OUT data endpoint (its commands go over EP0).
            s.log(|| format!("{name} OUT {endpoint:#04x} -> pipe"));
            return ERROR_PIPE;
        }
        if len == 0 {
            return SUCCESS;
        }
        // SAFETY: non-null and `length` bytes long per the contract.
        let buf = unsafe { std::slice::from_raw_parts_mut(data, len) };
        match h
            .inner
            .transport
            .bulk_in(endpoint, buf, timeout_of(timeout))
        {
            Ok(n) => {
                if !transferred.is_null() {
                    // SAFETY: checked non-null.
                    unsafe { *transferred = n as c_int };
                }
                SUCCESS
            }
            Err(e) => usb_error_code(&e),
        }
    })
}

/// `int libusb_bulk_transfer(libusb_device_handle *dev_handle, unsigned char endpoint,
/// unsigned char *data, int length, int *transferred, unsigned int timeout)`.
///
/// # Safety
/// `handle` is null or a live handle; `data` is valid for `length` bytes; `transferred` is null
/// or valid for a write.
#[no_mangle]
pub unsafe extern "C" fn libusb_bulk_transfer(
    handle: *mut DeviceHandle,
    endpoint: c_uchar,
    data: *mut c_uchar,
    length: c_int,
    transferred: *mut c_int,
    timeout: c_uint,
) -> c_int {
    // SAFETY: same contract.
    unsafe {
        sync_transfer(
            "libusb_bulk_transfer",
            handle,
            endpoint,
            data,
            length,
            transferred,
            timeout,
        )
    }
}

/// `int libusb_interrupt_transfer(...)`, same arguments as [`libusb_bulk_transfer`].
///
/// # Safety
/// As [`libusb_bulk_transfer`].
#[no_mangle]
pub unsafe extern "C" fn libusb_interrupt_transfer(
    handle: *mut DeviceHandle,
    endpoint: c_uchar,
    data: *mut c_uchar,
    length: c_int,
    transferred: *mut c_int,
    timeout: c_uint,
) -> c_int {
    // SAFETY: same contract.
    unsafe {
        sync_transfer(
            "libusb_interrupt_transfer",
            handle,
            endpoint,
            data,
            length,
            transferred,
            timeout,
        )
    }
}

/// `struct libusb_transfer *libusb_alloc_transfer(int iso_packets)`: zeroed, with room for the
/// packet descriptors.
#[no_mangle]
pub extern "C" fn libusb_alloc_transfer(iso_packets: c_int) -> *mut Transfer {
    guard(ptr::null_mut(), || {
        shim().called("libusb_alloc_transfer");
        let Ok(n) = usize::try_from(iso_packets) else {
            return ptr::null_mut();
        };
        let size = std::mem::size_of::<Transfer>() + n * std::mem::size_of::<IsoPacketDescriptor>();
        // SAFETY: calloc of a non-zero size; zeroed memory is a valid `Transfer` (null pointers,
        // no callback, zero counts).
        let t = unsafe { libc::calloc(1, size) } as *mut Transfer;
        if !t.is_null() {
            // SAFETY: freshly allocated and large enough.
            unsafe { (*t).num_iso_packets = iso_packets };
        }
        t
    })
}

/// `void libusb_free_transfer(struct libusb_transfer *transfer)`.
///
/// # Safety
/// `transfer` is null or came from [`libusb_alloc_transfer`] and is not in flight.
#[no_mangle]
pub unsafe extern "C" fn libusb_free_transfer(transfer: *mut Transfer) {
    guard((), || {
        shim().called("libusb_free_transfer");
        if transfer.is_null() {
            return;
        }
        // SAFETY: per the contract the struct is ours and idle.
        unsafe {
            if (*transfer).flags & TRANSFER_FREE_BUFFER != 0 && !(*transfer).buffer.is_null() {
                libc::free((*transfer).buffer as *mut c_void);
            }
            libc::free(transfer as *mut c_void);
        }
    });
}

/// `int libusb_submit_transfer(struct libusb_transfer *transfer)`.
///
/// # Safety
/// `transfer` is null or a valid transfer whose handle is live and whose buffer holds `length`
/// bytes until the transfer is reported.
#[no_mangle]
pub unsafe extern "C" fn libusb_submit_transfer(transfer: *mut Transfer) -> c_int {
    guard(ERROR_OTHER, || {
        let s = shim();
        s.called("libusb_submit_transfer");
        // SAFETY: per the contract.
        let Some(t) = (unsafe { transfer.as_ref() }) else {
            return ERROR_INVALID_PARAM;
        };
        // SAFETY: per the contract the handle is live.
        let Some(h) = (unsafe { handle_ref(t.dev_handle) }) else {
            return ERROR_INVALID_PARAM;
        };
        if t.transfer_type != TRANSFER_TYPE_BULK && t.transfer_type != TRANSFER_TYPE_INTERRUPT {
            s.log(|| format!("submit type {} -> not supported", t.transfer_type));
            return ERROR_NOT_SUPPORTED;
        }
        if t.endpoint & 0x80 == 0 {
            return ERROR_PIPE;
        }
        let Ok(length) = usize::try_from(t.length) else {
            return ERROR_INVALID_PARAM;
        };
        if t.buffer.is_null() && length > 0 {
            return ERROR_INVALID_PARAM;
        }
        if h.inner.closed.load(Ordering::Acquire) || !s.present() {
            return ERROR_NO_DEVICE;
        }
        let p = TransferPtr(transfer as usize);
        let cancelled = Arc::new(AtomicBool::new(false));
        {
            let mut f = lock(&reactor().in_flight);
            if f.contains_key(&p) {
                return ERROR_BUSY;
            }
            f.insert(p, cancelled.clone());
        }
        let job = Pending {
            ptr: p,
            endpoint: t.endpoint,
            buffer: t.buffer as usize,
            length,
            deadline: (t.timeout != 0)
                .then(|| Instant::now() + Duration::from_millis(u64::from(t.timeout))),
            cancelled,
        };
        let q = {
            let mut eps = lock(&h.inner.endpoints);
            eps.entry(t.endpoint)
                .or_insert_with(|| {
                    let q = Arc::new(EndpointQueue {
                        queue: Mutex::new(VecDeque::new()),
                        wake: Condvar::new(),
                    });
                    let (hh, qq) = (h.inner.clone(), q.clone());
                    let ep = t.endpoint;
                    std::thread::Builder::new()
                        .name(format!("shim-ep{ep:02x}"))
                        .spawn(move || endpoint_worker(hh, qq))
                        .map(|_| ())
                        .unwrap_or_else(|e| s.log(|| format!("worker spawn failed: {e}")));
                    q
                })
                .clone()
        };
        lock(&q.queue).push_back(job);
        q.wake.notify_all();
        SUCCESS
    })
}

/// `int libusb_cancel_transfer(struct libusb_transfer *transfer)`.
///
/// # Safety
/// `transfer` is null or a valid transfer.
#[no_mangle]
pub unsafe extern "C" fn libusb_cancel_transfer(transfer: *mut Transfer) -> c_int {
    guard(ERROR_OTHER, || {
        shim().called("libusb_cancel_transfer");
        if transfer.is_null() {
            return ERROR_INVALID_PARAM;
        }
        let p = TransferPtr(transfer as usize);
        let Some(flag) = lock(&reactor().in_flight).get(&p).cloned() else {
            return ERROR_NOT_FOUND;
        };
        if flag.swap(true, Ordering::AcqRel) {
            // Already being cancelled.
            return ERROR_NOT_FOUND;
        }
        // A transfer still queued behind others is finished now; the one being filled sees the
        // flag within one polling slice.
        // SAFETY: the transfer is in flight, so its handle is live.
        if let Some(h) = unsafe { transfer.as_ref().and_then(|t| handle_ref(t.dev_handle)) } {
            // SAFETY: as above.
            let ep = unsafe { (*transfer).endpoint };
            let q = lock(&h.inner.endpoints).get(&ep).cloned();
            if let Some(q) = q {
                let mut queue = lock(&q.queue);
                if let Some(i) = queue.iter().position(|j| j.ptr == p) {
                    queue.remove(i);
                    drop(queue);
                    finish(p, TransferStatus::Cancelled, 0);
                }
            }
        }
        SUCCESS
    })
}

/// `int libusb_handle_events_timeout(libusb_context *ctx, struct timeval *tv)`: waits up to
/// `tv` for finished transfers, then reports every finished one (status, length, callback) on
/// this thread.
///
/// # Safety
/// `tv` is null or valid for a read.
#[no_mangle]
pub unsafe extern "C" fn libusb_handle_events_timeout(
    _ctx: *mut Context,
    tv: *const Timeval,
) -> c_int {
    // Collect under the guard; callbacks run outside it, since a C callback cannot panic and
    // resubmits from inside (which takes the same locks).
    let ready: Vec<Done> = guard(Vec::new(), || {
        shim().called("libusb_handle_events_timeout");
        // SAFETY: per the contract.
        let wait = match unsafe { tv.as_ref() } {
            Some(t) => {
                Duration::from_secs(t.tv_sec.max(0) as u64)
                    + Duration::from_micros(t.tv_usec.max(0) as u64)
            }
            None => Duration::from_secs(60),
        };
        let r = reactor();
        let deadline = Instant::now() + wait;
        let mut done = lock(&r.done);
        while done.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            done = r
                .done_wake
                .wait_timeout(done, left)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
        let ready: Vec<Done> = done.drain(..).collect();
        drop(done);
        let mut f = lock(&r.in_flight);
        for d in &ready {
            f.remove(&d.ptr);
        }
        ready
    });
    for d in ready {
        let t = d.ptr.0 as *mut Transfer;
        // SAFETY: the transfer was submitted and is reported exactly once, here; the caller
        // keeps it allocated until then.
        unsafe {
            (*t).status = d.status as c_int;
            (*t).actual_length = d.actual as c_int;
            let free_after = (*t).flags & TRANSFER_FREE_TRANSFER != 0;
            if let Some(cb) = (*t).callback {
                cb(t);
            }
            if free_after {
                libusb_free_transfer(t);
            }
        }
    }
    SUCCESS
}
