//! synthetic-v2 is frozen: its frames are made with sensor model rev 1 and must stay byte for
//! byte what they were when the benchmark's results were published. The hashes below were
//! recorded from the code before sensor model rev 2 existed (the first frames of each of the
//! four sets, written to HDF5 through the benchmark's own path).

use tools::dataset::benchmark::SETS;
use tools::dataset::generate::write_set_files;
use tools::dataset::itop::WriteOptions;

/// FNV-1a, 64 bits.
fn fnv1a(bytes: &[u8], mut h: u64) -> u64 {
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Frames written per set.
const FRAMES: usize = 6;

/// Hash of both files of each set, in `SETS` order, recorded before rev 2.
const WANT: [u64; 4] = [
    4258925638176425566,
    9688653845314418587,
    3124264567199780705,
    7918062887107716578,
];

#[test]
fn synthetic_v2_frames_are_unchanged() {
    let mut got = [0u64; 4];
    for (g, set) in got.iter_mut().zip(SETS) {
        let dir = tempfile::tempdir().expect("tmp");
        let mut spec = set.spec();
        spec.frames = FRAMES;
        let r = write_set_files(&spec, dir.path(), WriteOptions::default(), &mut |_| {})
            .expect("write");
        let mut h = 0xcbf2_9ce4_8422_2325;
        for p in [&r.depth_path, &r.labels_path] {
            h = fnv1a(&std::fs::read(p).expect("read"), h);
        }
        *g = h;
    }
    println!("synthetic-v2 hashes: {got:#018x?}");
    assert_eq!(got, WANT, "synthetic-v2's bytes changed");
}
