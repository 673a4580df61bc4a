//! What the vendor tests share: where cargo put the shim and the test binaries, and the
//! vendor driver's location.

use std::path::{Path, PathBuf};

/// The vendor driver's location in Debian's `libopenni2-0`.
pub const PS1080_DRIVER: &str = "/usr/lib/x86_64-linux-gnu/OpenNI2/Drivers/libPS1080.so.0";

/// `target/<profile>/`, where cargo put the shim next to this test's `deps/` folder.
pub fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/<test>")
        .to_path_buf()
}

/// The shim: cargo builds it (in `deps/`) as the library of this test's package.
pub fn shim_path() -> PathBuf {
    let dir = profile_dir();
    [dir.join("deps"), dir.clone()]
        .iter()
        .map(|d| d.join("libvendor_shim.so"))
        .find(|p| p.exists())
        .unwrap_or_else(|| panic!("libvendor_shim.so is not in {}", dir.display()))
}
