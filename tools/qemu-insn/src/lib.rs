//! A QEMU TCG plugin (`qemu-aarch64 -plugin libqemu_insn.so`) that counts the guest
//! instructions executed, and prints the running count each time the guest makes the marker
//! system call [`MARKER_SYSCALL`] (an unallocated number, so the kernel side answers ENOSYS and
//! nothing else happens): `qemu-insn mark <first argument> <instructions so far>` on stderr, and
//! `qemu-insn total <instructions>` at exit. The guest (`edge/examples/unit_cost.rs`) marks the
//! start and end of each stage; the differences are the stage's instructions.
//!
//! Written against QEMU's plugin API version 1 (QEMU 4.2 to 8.1, Debian 12's 7.2): the
//! declarations below are that C API's, from its documentation. Counts are per translated
//! block (a block that exits early still counts whole), the usual approximation of QEMU's own
//! `insn` example plugin; single-threaded guests only.

use std::ffi::{c_char, c_int, c_void};
use std::sync::atomic::{AtomicU64, Ordering};

/// The marker system call's number.
pub const MARKER_SYSCALL: i64 = 0xce11;

type PluginId = u64;

/// `struct qemu_plugin_tb`, opaque.
#[repr(C)]
pub struct Tb {
    _private: [u8; 0],
}

/// `enum qemu_plugin_op`: `QEMU_PLUGIN_INLINE_ADD_U64`.
const INLINE_ADD_U64: c_int = 0;

extern "C" {
    fn qemu_plugin_register_vcpu_tb_trans_cb(id: PluginId, cb: extern "C" fn(PluginId, *mut Tb));
    fn qemu_plugin_tb_n_insns(tb: *const Tb) -> usize;
    fn qemu_plugin_register_vcpu_tb_exec_inline(tb: *mut Tb, op: c_int, ptr: *mut c_void, imm: u64);
    fn qemu_plugin_register_vcpu_syscall_cb(id: PluginId, cb: SyscallCb);
    fn qemu_plugin_register_atexit_cb(
        id: PluginId,
        cb: extern "C" fn(PluginId, *mut c_void),
        data: *mut c_void,
    );
}

type SyscallCb = extern "C" fn(PluginId, u32, i64, u64, u64, u64, u64, u64, u64, u64, u64);

/// Guest instructions so far; translated code adds to it inline.
static COUNT: AtomicU64 = AtomicU64::new(0);

/// The plugin API version this plugin speaks (QEMU checks it at load).
#[no_mangle]
pub static qemu_plugin_version: c_int = 1;

extern "C" fn on_translate(_id: PluginId, tb: *mut Tb) {
    // SAFETY: `tb` is the block QEMU is translating, valid during this callback; the inline
    // add targets a static that lives as long as the process.
    unsafe {
        let n = qemu_plugin_tb_n_insns(tb) as u64;
        qemu_plugin_register_vcpu_tb_exec_inline(tb, INLINE_ADD_U64, COUNT.as_ptr().cast(), n);
    }
}

#[allow(clippy::too_many_arguments)]
extern "C" fn on_syscall(
    _id: PluginId,
    _vcpu: u32,
    num: i64,
    a1: u64,
    _a2: u64,
    _a3: u64,
    _a4: u64,
    _a5: u64,
    _a6: u64,
    _a7: u64,
    _a8: u64,
) {
    if num == MARKER_SYSCALL {
        eprintln!("qemu-insn mark {a1} {}", COUNT.load(Ordering::Relaxed));
    }
}

extern "C" fn on_exit(_id: PluginId, _data: *mut c_void) {
    eprintln!("qemu-insn total {}", COUNT.load(Ordering::Relaxed));
}

/// Called by QEMU when it loads the plugin.
///
/// # Safety
/// Called by QEMU only, with its own plugin id.
#[no_mangle]
pub unsafe extern "C" fn qemu_plugin_install(
    id: PluginId,
    _info: *const c_void,
    _argc: c_int,
    _argv: *mut *mut c_char,
) -> c_int {
    // SAFETY: registering callbacks with the id QEMU gave this plugin.
    unsafe {
        qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
        qemu_plugin_register_vcpu_syscall_cb(id, on_syscall);
        qemu_plugin_register_atexit_cb(id, on_exit, std::ptr::null_mut());
    }
    0
}
