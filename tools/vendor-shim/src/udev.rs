//! The libudev C ABI that `libPS1080.so` imports: an enumeration of the `usb` subsystem that
//! finds the simulated Xtion with the sysattrs a real one has, its `udev_device` (sysattrs,
//! device node), and a monitor whose file descriptor becomes readable only when the simulated
//! device is unplugged (`XTION_SHIM_FAULTS=disconnect=N`, or `XtionSim::unplug`): it then
//! delivers one `remove` event for the device, as udev does on a real unplug.
//!
//! The vendor driver enumerates with `udev_enumerate_add_match_subsystem("usb")` and
//! `udev_enumerate_add_match_sysattr` on `idVendor`, `idProduct`, `busnum` and `devnum` (value
//! NULL: the attribute must exist), builds the URI `vvvv/pppp@bus/devnum` from those attributes,
//! and watches a `udev` netlink monitor with `select()` on its fd, so the fd must be a real one.
//!
//! Objects handed to C are boxes owned here; `*_unref` frees them and returns NULL, as libudev's
//! do once the last reference is gone (the driver never takes a second reference).

use std::ffi::{c_char, c_int, CStr, CString};
use std::ptr;
use std::sync::{Mutex, Once, PoisonError};
use std::time::Duration;

use edge::ps1080::usb::VENDOR_ID;

use crate::device::{shim, ADDRESS, BUS, DEVNODE, MANUFACTURER, PRODUCT, PRODUCT_ID, SYSPATH};
use crate::guard;

/// `struct udev`: opaque.
pub struct Udev {
    _private: u8,
}

/// `struct udev_list_entry`: one name in a list.
pub struct ListEntry {
    name: CString,
    next: *mut ListEntry,
}

/// `struct udev_enumerate`: the filters and, after scanning, the matching syspaths.
pub struct Enumerate {
    subsystems: Vec<String>,
    sysattrs: Vec<(String, Option<String>)>,
    entries: Vec<*mut ListEntry>,
}

/// `struct udev_device`: the simulated Xtion's sysfs view.
pub struct UdevDevice {
    attrs: Vec<(CString, CString)>,
    devnode: CString,
    /// `remove` for a device from the monitor; none for an enumerated one.
    action: Option<CString>,
}

fn the_device(action: Option<&str>) -> *mut UdevDevice {
    let attrs = sysattrs()
        .iter()
        .map(|(k, v)| (cstring(k), cstring(v)))
        .collect();
    Box::into_raw(Box::new(UdevDevice {
        attrs,
        devnode: cstring(DEVNODE),
        action: action.map(cstring),
    }))
}

/// Write ends of the live monitors' pipes: one byte per pending `remove` event. Written and
/// closed under the lock, so no write reaches a descriptor number reused after a close.
static MONITOR_WRITERS: Mutex<Vec<c_int>> = Mutex::new(Vec::new());

/// Watches the simulated device and queues a `remove` event on every monitor when it leaves
/// the bus (once per unplug). Started with the first monitor.
fn watch_for_unplug() {
    static STARTED: Once = Once::new();
    STARTED.call_once(|| {
        let spawned = std::thread::Builder::new()
            .name("shim-udev".into())
            .spawn(|| {
                let mut was_present = shim().present();
                loop {
                    std::thread::sleep(Duration::from_millis(20));
                    let present = shim().present();
                    if was_present && !present {
                        let fds = MONITOR_WRITERS
                            .lock()
                            .unwrap_or_else(PoisonError::into_inner);
                        shim().log(|| format!("udev remove event to {} monitor(s)", fds.len()));
                        for &fd in fds.iter() {
                            // SAFETY: `fd` is an open pipe write end (closed only under this
                            // lock), the buffer one byte.
                            unsafe { libc::write(fd, b"r".as_ptr().cast(), 1) };
                        }
                    }
                    was_present = present;
                }
            });
        if spawned.is_err() {
            shim().log(|| "udev: cannot start the unplug watcher".into());
        }
    });
}

/// `struct udev_monitor`: a pipe whose read end is handed out as the netlink fd.
pub struct Monitor {
    fds: [c_int; 2],
}

/// The simulated device's sysattrs, as sysfs spells them.
fn sysattrs() -> Vec<(String, String)> {
    vec![
        ("idVendor".into(), format!("{VENDOR_ID:04x}")),
        ("idProduct".into(), format!("{PRODUCT_ID:04x}")),
        ("busnum".into(), BUS.to_string()),
        ("devnum".into(), ADDRESS.to_string()),
        ("serial".into(), shim().serial()),
        ("manufacturer".into(), MANUFACTURER.into()),
        ("product".into(), PRODUCT.into()),
        ("speed".into(), "480".into()),
    ]
}

fn cstring(s: &str) -> CString {
    // The strings here never hold NUL; an empty string is the harmless fallback.
    CString::new(s).unwrap_or_default()
}

/// The string behind a C pointer.
///
/// # Safety
/// `p` is null or a NUL-terminated string.
unsafe fn text(p: *const c_char) -> Option<String> {
    if p.is_null() {
        return None;
    }
    // SAFETY: per the contract.
    Some(unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
}

/// `struct udev *udev_new(void)`.
#[no_mangle]
pub extern "C" fn udev_new() -> *mut Udev {
    guard(ptr::null_mut(), || {
        shim().called("udev_new");
        Box::into_raw(Box::new(Udev { _private: 0 }))
    })
}

/// `struct udev *udev_unref(struct udev *udev)`.
///
/// # Safety
/// `udev` is null or came from [`udev_new`].
#[no_mangle]
pub unsafe extern "C" fn udev_unref(udev: *mut Udev) -> *mut Udev {
    guard(ptr::null_mut(), || {
        shim().called("udev_unref");
        if !udev.is_null() {
            // SAFETY: per the contract, a box from udev_new given back.
            drop(unsafe { Box::from_raw(udev) });
        }
        ptr::null_mut()
    })
}

/// `struct udev_enumerate *udev_enumerate_new(struct udev *udev)`.
#[no_mangle]
pub extern "C" fn udev_enumerate_new(_udev: *mut Udev) -> *mut Enumerate {
    guard(ptr::null_mut(), || {
        shim().called("udev_enumerate_new");
        Box::into_raw(Box::new(Enumerate {
            subsystems: Vec::new(),
            sysattrs: Vec::new(),
            entries: Vec::new(),
        }))
    })
}

/// `int udev_enumerate_add_match_subsystem(struct udev_enumerate *e, const char *subsystem)`.
///
/// # Safety
/// `e` is null or a live enumerate; `subsystem` is null or a C string.
#[no_mangle]
pub unsafe extern "C" fn udev_enumerate_add_match_subsystem(
    e: *mut Enumerate,
    subsystem: *const c_char,
) -> c_int {
    guard(-libc::EINVAL, || {
        shim().called("udev_enumerate_add_match_subsystem");
        // SAFETY: per the contract.
        match (unsafe { e.as_mut() }, unsafe { text(subsystem) }) {
            (Some(e), Some(s)) => {
                shim().log(|| format!("udev match subsystem {s}"));
                e.subsystems.push(s);
                0
            }
            _ => -libc::EINVAL,
        }
    })
}

/// `int udev_enumerate_add_match_sysattr(struct udev_enumerate *e, const char *sysattr,
/// const char *value)`; a NULL value matches any device that has the attribute.
///
/// # Safety
/// `e` is null or a live enumerate; the strings are null or C strings.
#[no_mangle]
pub unsafe extern "C" fn udev_enumerate_add_match_sysattr(
    e: *mut Enumerate,
    sysattr: *const c_char,
    value: *const c_char,
) -> c_int {
    guard(-libc::EINVAL, || {
        shim().called("udev_enumerate_add_match_sysattr");
        // SAFETY: per the contract.
        let (e, name, value) = unsafe { (e.as_mut(), text(sysattr), text(value)) };
        match (e, name) {
            (Some(e), Some(n)) => {
                shim().log(|| format!("udev match sysattr {n}={value:?}"));
                e.sysattrs.push((n, value));
                0
            }
            _ => -libc::EINVAL,
        }
    })
}

/// Whether the simulated device passes an enumerate's filters.
fn matches(e: &Enumerate) -> bool {
    let attrs = sysattrs();
    let subsystem_ok = e.subsystems.is_empty() || e.subsystems.iter().any(|s| s == "usb");
    let attrs_ok = e.sysattrs.iter().all(|(n, v)| {
        attrs
            .iter()
            .any(|(an, av)| an == n && v.as_ref().is_none_or(|v| v == av))
    });
    subsystem_ok && attrs_ok
}

fn free_entries(e: &mut Enumerate) {
    for p in e.entries.drain(..) {
        // SAFETY: every entry is a box this module made for this enumerate.
        drop(unsafe { Box::from_raw(p) });
    }
}

/// `int udev_enumerate_scan_devices(struct udev_enumerate *e)`.
///
/// # Safety
/// `e` is null or a live enumerate.
#[no_mangle]
pub unsafe extern "C" fn udev_enumerate_scan_devices(e: *mut Enumerate) -> c_int {
    guard(-libc::EINVAL, || {
        let s = shim();
        s.called("udev_enumerate_scan_devices");
        // SAFETY: per the contract.
        let Some(e) = (unsafe { e.as_mut() }) else {
            return -libc::EINVAL;
        };
        free_entries(e);
        if s.present() && matches(e) {
            e.entries.push(Box::into_raw(Box::new(ListEntry {
                name: cstring(SYSPATH),
                next: ptr::null_mut(),
            })));
        }
        s.log(|| format!("udev scan -> {} device(s)", e.entries.len()));
        0
    })
}

/// `struct udev_list_entry *udev_enumerate_get_list_entry(struct udev_enumerate *e)`.
///
/// # Safety
/// `e` is null or a live enumerate.
#[no_mangle]
pub unsafe extern "C" fn udev_enumerate_get_list_entry(e: *mut Enumerate) -> *mut ListEntry {
    guard(ptr::null_mut(), || {
        shim().called("udev_enumerate_get_list_entry");
        // SAFETY: per the contract.
        unsafe { e.as_ref() }
            .and_then(|e| e.entries.first().copied())
            .unwrap_or(ptr::null_mut())
    })
}

/// `struct udev_enumerate *udev_enumerate_unref(struct udev_enumerate *e)`.
///
/// # Safety
/// `e` is null or came from [`udev_enumerate_new`]; its list entries are not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn udev_enumerate_unref(e: *mut Enumerate) -> *mut Enumerate {
    guard(ptr::null_mut(), || {
        shim().called("udev_enumerate_unref");
        if !e.is_null() {
            // SAFETY: per the contract, a box from udev_enumerate_new given back.
            let mut b = unsafe { Box::from_raw(e) };
            free_entries(&mut b);
        }
        ptr::null_mut()
    })
}

/// `const char *udev_list_entry_get_name(struct udev_list_entry *entry)`.
///
/// # Safety
/// `entry` is null or a live list entry.
#[no_mangle]
pub unsafe extern "C" fn udev_list_entry_get_name(entry: *mut ListEntry) -> *const c_char {
    guard(ptr::null(), || {
        shim().called("udev_list_entry_get_name");
        // SAFETY: per the contract.
        unsafe { entry.as_ref() }.map_or(ptr::null(), |e| e.name.as_ptr())
    })
}

/// `struct udev_list_entry *udev_list_entry_get_next(struct udev_list_entry *entry)`.
///
/// # Safety
/// `entry` is null or a live list entry.
#[no_mangle]
pub unsafe extern "C" fn udev_list_entry_get_next(entry: *mut ListEntry) -> *mut ListEntry {
    guard(ptr::null_mut(), || {
        shim().called("udev_list_entry_get_next");
        // SAFETY: per the contract.
        unsafe { entry.as_ref() }.map_or(ptr::null_mut(), |e| e.next)
    })
}

/// `struct udev_device *udev_device_new_from_syspath(struct udev *udev, const char *syspath)`.
///
/// # Safety
/// `syspath` is null or a C string.
#[no_mangle]
pub unsafe extern "C" fn udev_device_new_from_syspath(
    _udev: *mut Udev,
    syspath: *const c_char,
) -> *mut UdevDevice {
    guard(ptr::null_mut(), || {
        shim().called("udev_device_new_from_syspath");
        // SAFETY: per the contract.
        if unsafe { text(syspath) }.as_deref() != Some(SYSPATH) {
            return ptr::null_mut();
        }
        the_device(None)
    })
}

/// `const char *udev_device_get_sysattr_value(struct udev_device *dev, const char *sysattr)`.
///
/// # Safety
/// `dev` is null or a live device; `sysattr` is null or a C string.
#[no_mangle]
pub unsafe extern "C" fn udev_device_get_sysattr_value(
    dev: *mut UdevDevice,
    sysattr: *const c_char,
) -> *const c_char {
    guard(ptr::null(), || {
        let s = shim();
        s.called("udev_device_get_sysattr_value");
        // SAFETY: per the contract.
        let (Some(d), Some(name)) = (unsafe { dev.as_ref() }, unsafe { text(sysattr) }) else {
            return ptr::null();
        };
        let v = d
            .attrs
            .iter()
            .find(|(k, _)| k.to_bytes() == name.as_bytes())
            .map_or(ptr::null(), |(_, v)| v.as_ptr());
        s.log(|| {
            format!(
                "udev sysattr {name} -> {}",
                if v.is_null() { "NULL" } else { "set" }
            )
        });
        v
    })
}

/// `const char *udev_device_get_devnode(struct udev_device *dev)`.
///
/// # Safety
/// `dev` is null or a live device.
#[no_mangle]
pub unsafe extern "C" fn udev_device_get_devnode(dev: *mut UdevDevice) -> *const c_char {
    guard(ptr::null(), || {
        shim().called("udev_device_get_devnode");
        // SAFETY: per the contract.
        unsafe { dev.as_ref() }.map_or(ptr::null(), |d| d.devnode.as_ptr())
    })
}

/// `const char *udev_device_get_action(struct udev_device *dev)`: `remove` for the monitor's
/// event, none for enumerated devices.
///
/// # Safety
/// `dev` is null or a live device.
#[no_mangle]
pub unsafe extern "C" fn udev_device_get_action(dev: *mut UdevDevice) -> *const c_char {
    guard(ptr::null(), || {
        shim().called("udev_device_get_action");
        // SAFETY: per the contract.
        unsafe { dev.as_ref() }
            .and_then(|d| d.action.as_ref())
            .map_or(ptr::null(), |a| a.as_ptr())
    })
}

/// `struct udev_device *udev_device_unref(struct udev_device *dev)`.
///
/// # Safety
/// `dev` is null or came from this module.
#[no_mangle]
pub unsafe extern "C" fn udev_device_unref(dev: *mut UdevDevice) -> *mut UdevDevice {
    guard(ptr::null_mut(), || {
        shim().called("udev_device_unref");
        if !dev.is_null() {
            // SAFETY: per the contract, a box from udev_device_new_from_syspath given back.
            drop(unsafe { Box::from_raw(dev) });
        }
        ptr::null_mut()
    })
}

/// `struct udev_monitor *udev_monitor_new_from_netlink(struct udev *udev, const char *name)`.
#[no_mangle]
pub extern "C" fn udev_monitor_new_from_netlink(
    _udev: *mut Udev,
    _name: *const c_char,
) -> *mut Monitor {
    guard(ptr::null_mut(), || {
        shim().called("udev_monitor_new_from_netlink");
        let mut fds = [-1; 2];
        // SAFETY: `fds` has room for the two descriptors pipe2 writes.
        if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC | libc::O_NONBLOCK) } != 0 {
            return ptr::null_mut();
        }
        MONITOR_WRITERS
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .push(fds[1]);
        watch_for_unplug();
        Box::into_raw(Box::new(Monitor { fds }))
    })
}

/// `int udev_monitor_filter_add_match_subsystem_devtype(struct udev_monitor *m,
/// const char *subsystem, const char *devtype)`.
///
/// # Safety
/// The strings are null or C strings.
#[no_mangle]
pub unsafe extern "C" fn udev_monitor_filter_add_match_subsystem_devtype(
    _m: *mut Monitor,
    subsystem: *const c_char,
    devtype: *const c_char,
) -> c_int {
    guard(-libc::EINVAL, || {
        let s = shim();
        s.called("udev_monitor_filter_add_match_subsystem_devtype");
        // SAFETY: per the contract.
        let (a, b) = unsafe { (text(subsystem), text(devtype)) };
        s.log(|| format!("udev monitor filter {a:?}/{b:?}"));
        0
    })
}

/// `int udev_monitor_enable_receiving(struct udev_monitor *m)`.
#[no_mangle]
pub extern "C" fn udev_monitor_enable_receiving(_m: *mut Monitor) -> c_int {
    guard(-libc::EINVAL, || {
        shim().called("udev_monitor_enable_receiving");
        0
    })
}

/// `int udev_monitor_get_fd(struct udev_monitor *m)`: the pipe's read end (written only on an
/// unplug, so until then a `select()` on it just times out).
///
/// # Safety
/// `m` is null or a live monitor.
#[no_mangle]
pub unsafe extern "C" fn udev_monitor_get_fd(m: *mut Monitor) -> c_int {
    guard(-libc::EINVAL, || {
        shim().called("udev_monitor_get_fd");
        // SAFETY: per the contract.
        unsafe { m.as_ref() }.map_or(-libc::EINVAL, |m| m.fds[0])
    })
}

/// `struct udev_device *udev_monitor_receive_device(struct udev_monitor *m)`: the pending
/// `remove` event, if the device was unplugged; NULL otherwise (as libudev's non-blocking
/// receive with nothing queued).
///
/// # Safety
/// `m` is null or a live monitor.
#[no_mangle]
pub unsafe extern "C" fn udev_monitor_receive_device(m: *mut Monitor) -> *mut UdevDevice {
    guard(ptr::null_mut(), || {
        shim().called("udev_monitor_receive_device");
        // SAFETY: per the contract.
        let Some(m) = (unsafe { m.as_ref() }) else {
            return ptr::null_mut();
        };
        let mut b = [0u8; 1];
        // SAFETY: the monitor's own non-blocking read end, a one-byte buffer.
        if unsafe { libc::read(m.fds[0], b.as_mut_ptr().cast(), 1) } == 1 {
            shim().log(|| "udev monitor: remove".into());
            the_device(Some("remove"))
        } else {
            ptr::null_mut()
        }
    })
}

/// `struct udev_monitor *udev_monitor_unref(struct udev_monitor *m)`.
///
/// # Safety
/// `m` is null or came from [`udev_monitor_new_from_netlink`].
#[no_mangle]
pub unsafe extern "C" fn udev_monitor_unref(m: *mut Monitor) -> *mut Monitor {
    guard(ptr::null_mut(), || {
        shim().called("udev_monitor_unref");
        if !m.is_null() {
            // SAFETY: per the contract, a box from udev_monitor_new_from_netlink given back.
            let b = unsafe { Box::from_raw(m) };
            let mut writers = MONITOR_WRITERS
                .lock()
                .unwrap_or_else(PoisonError::into_inner);
            writers.retain(|&fd| fd != b.fds[1]);
            for fd in b.fds {
                // SAFETY: both descriptors are the pipe's, owned by this monitor.
                unsafe { libc::close(fd) };
            }
        }
        ptr::null_mut()
    })
}
