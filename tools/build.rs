//! Builds the C baseline of `tools bench edge` (bench-c/unpack.c) with -O3.

fn main() {
    println!("cargo:rerun-if-changed=bench-c/unpack.c");
    cc::Build::new()
        .file("bench-c/unpack.c")
        .opt_level(3)
        .warnings(true)
        .compile("bench_unpack_c");
}
