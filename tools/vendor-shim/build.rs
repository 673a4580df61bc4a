//! Link setting of the shim.
//!
//! The shim links the simulator (`tools`), which links the project's driver (`edge`), which
//! links `rusb` with a vendored, static libusb. That libusb defines the very `libusb_*` symbols
//! the shim exports, and the linker pulls its objects in for the references `rusb` makes, so
//! the definitions collide. `--allow-multiple-definition` keeps the first one, and the shim's
//! own objects come first on the link line, so the exports are the shim's; the vendored libusb
//! objects are dead weight in the shared object (nothing in the shim calls `rusb`).
fn main() {
    println!("cargo:rustc-cdylib-link-arg=-Wl,--allow-multiple-definition");
}
