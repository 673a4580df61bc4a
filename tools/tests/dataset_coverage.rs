//! `tools coverage`: nearest torso-centred poses between two ITOP labels files.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use tools::dataset::coverage::{coverage, THRESHOLDS};
use tools::dataset::itop::{format_id, write_set, ItopFrame, WriteOptions};
use tools::dataset::{set_paths, Split, PIXELS};
use tools::world::body::{joint, NUM_JOINTS};
use tools::world::camera::View;

/// Held by each test: a child `tools` process inherits the HDF5 file descriptors (and their
/// locks) that another test's thread has open at the moment it is spawned.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Pose `i` of the fixture: joints on a spiral whose radius grows 0.5 m per pose, so any two
/// poses differ by far more than 15 cm on average once centred.
fn pose(i: usize) -> [[f32; 3]; NUM_JOINTS] {
    let mut p = [[0.0f32; 3]; NUM_JOINTS];
    let r = 0.3 + 0.5 * i as f32;
    for (j, q) in p.iter_mut().enumerate() {
        let a = j as f32 * 0.7 + i as f32;
        *q = [r * a.cos(), r * a.sin(), 2.0 + 0.1 * j as f32];
    }
    p
}

fn frame(k: usize, is_valid: bool, joints: [[f32; 3]; NUM_JOINTS]) -> ItopFrame {
    ItopFrame {
        id: format_id(1, k as u32),
        depth: vec![0.0; PIXELS],
        is_valid,
        visible_joints: [true; NUM_JOINTS],
        image_coordinates: [[0; 2]; NUM_JOINTS],
        real_world_coordinates: joints,
        segmentation: vec![-1; PIXELS],
    }
}

fn write(dir: &Path, frames: &[ItopFrame]) -> PathBuf {
    write_set(dir, View::Top, Split::Test, frames, WriteOptions::default()).expect("write");
    set_paths(dir, View::Top, Split::Test).1
}

/// Moves every joint but the torso by `d` metres along a direction of its own (the
/// torso-centred distance is then exactly `d` times 14/15), and the whole pose by `shift`.
fn offset(p: [[f32; 3]; NUM_JOINTS], d: f32, shift: [f32; 3]) -> [[f32; 3]; NUM_JOINTS] {
    let mut q = p;
    for (j, v) in q.iter_mut().enumerate() {
        let a = j as f32 * 1.3;
        let dir = if j == joint::TORSO {
            [0.0; 3]
        } else {
            [a.cos() * 0.6, a.sin() * 0.6, 0.8]
        };
        for k in 0..3 {
            v[k] += d * dir[k] + shift[k];
        }
    }
    q
}

#[test]
fn coverage_counts_the_frames_with_a_near_pose() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir_a = tempfile::tempdir().expect("tmp");
    let dir_b = tempfile::tempdir().expect("tmp");
    // Offsets of B's copy of each valid A pose, metres (centred distance = 14/15 of it).
    let offsets = [0.0, 0.03, 0.06, 0.09, 0.12, 0.15, 0.2, 0.5];
    let mut a = Vec::new();
    let mut b = Vec::new();
    for (i, &d) in offsets.iter().enumerate() {
        a.push(frame(a.len(), true, pose(i)));
        b.push(frame(
            b.len(),
            true,
            offset(pose(i), d, [0.3 * i as f32, -0.2, 0.1]),
        ));
    }
    // An invalid A frame is not counted; an invalid B frame does not cover anything.
    a.push(frame(a.len(), false, pose(20)));
    b.push(frame(b.len(), false, pose(7)));
    let ca = coverage(
        &write(dir_a.path(), &a),
        &write(dir_b.path(), &b),
        &THRESHOLDS,
    )
    .expect("coverage");
    assert_eq!((ca.frames_a, ca.frames_b), (offsets.len(), offsets.len()));
    for (k, &t) in THRESHOLDS.iter().enumerate() {
        let want = offsets.iter().filter(|&&d| d * 14.0 / 15.0 <= t).count();
        assert_eq!(ca.within[k], (t, want), "within {t} m");
    }
    // 0, 3, 6 cm offsets: 0, 2.8, 5.6 cm -> 2 within 5 cm; +9 cm (8.4) -> 4 within 10; +12, 15
    // cm (11.2, 14) -> 6 within 15.
    assert_eq!(
        ca.within.iter().map(|w| w.1).collect::<Vec<_>>(),
        vec![2, 4, 6]
    );
}

fn tools_coverage(a: &Path, b: &Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tools"))
        .args(["coverage", "--a"])
        .arg(a)
        .arg("--b")
        .arg(b)
        .output()
        .expect("run tools");
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

#[test]
fn the_command_prints_the_shares_and_names_bad_files() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().expect("tmp");
    let good = write(dir.path(), &[frame(0, true, pose(1))]);
    let (ok, text) = tools_coverage(&good, &good);
    assert!(ok, "{text}");
    assert!(text.contains("within    5 cm: 100.0 % (1 of 1)"), "{text}");

    // A missing file.
    let missing = dir.path().join("nope_labels.h5");
    let (ok, text) = tools_coverage(&missing, &good);
    assert!(!ok && text.contains("nope_labels.h5"), "{text}");
    assert!(!text.contains("panicked"), "{text}");

    // A NaN joint in a valid frame.
    let nan_dir = tempfile::tempdir().expect("tmp");
    let mut p = pose(2);
    p[joint::R_KNEE][1] = f32::NAN;
    let nan = write(
        nan_dir.path(),
        &[frame(0, true, pose(1)), frame(1, true, p)],
    );
    let (ok, text) = tools_coverage(&good, &nan);
    assert!(!ok, "{text}");
    assert!(
        text.contains(&nan.display().to_string())
            && text.contains("real_world_coordinates")
            && text.contains("joint 11"),
        "{text}"
    );
    assert!(!text.contains("panicked"), "{text}");

    // Wrong shapes: real_world_coordinates with 14 joints.
    let bad = dir.path().join("bad_labels.h5");
    {
        let f = hdf5::File::create(&bad).expect("create");
        let ids = [hdf5::types::FixedAscii::<8>::from_ascii(b"01_00000").expect("id")];
        f.new_dataset_builder()
            .with_data(&ndarray::arr1(&ids))
            .create("id")
            .expect("id");
        f.new_dataset_builder()
            .with_data(&ndarray::arr1(&[1u8]))
            .create("is_valid")
            .expect("valid");
        f.new_dataset_builder()
            .with_data(&ndarray::Array2::<u8>::ones((1, 15)))
            .create("visible_joints")
            .expect("vis");
        f.new_dataset_builder()
            .with_data(&ndarray::Array3::<i64>::zeros((1, 15, 2)))
            .create("image_coordinates")
            .expect("img");
        f.new_dataset_builder()
            .with_data(&ndarray::Array3::<f32>::zeros((1, 14, 3)))
            .create("real_world_coordinates")
            .expect("world");
        f.new_dataset_builder()
            .with_data(&ndarray::Array3::<i8>::zeros((1, 240, 320)))
            .create("segmentation")
            .expect("seg");
    }
    let (ok, text) = tools_coverage(&bad, &good);
    assert!(!ok, "{text}");
    assert!(
        text.contains("bad_labels.h5") && text.contains("real_world_coordinates"),
        "{text}"
    );
    assert!(!text.contains("panicked"), "{text}");
}
