//! The ITOP HDF5 reader and writer: round trips, the dtypes real ITOP and other tools use, and
//! every bad-input case (each error names the file, the dataset and what was expected).

use std::path::{Path, PathBuf};

use half::f16;
use hdf5::types::{FixedAscii, VarLenUnicode};
use ndarray::{Array1, Array2, Array3};
use tools::dataset::generate::{Generator, SetSpec};
use tools::dataset::itop::{
    format_id, parse_id, write_set, ItopFrame, ItopReader, ItopWriter, WriteOptions,
};
use tools::dataset::{set_paths, DatasetError, Split, HEIGHT, PIXELS, WIDTH};
use tools::world::camera::View;

/// A few generated frames (side view, test pool).
fn frames(n: u64) -> Vec<ItopFrame> {
    let gen = Generator::new(SetSpec::new(View::Side, Split::Test, n as usize, 42)).expect("gen");
    gen.batch(0..n).expect("frames")
}

/// A hand-made frame with known values.
fn known_frame(k: usize) -> ItopFrame {
    let mut f = ItopFrame {
        id: format_id(k as u8, 10 + k as u32),
        depth: (0..PIXELS).map(|i| (i % 977) as f32 * 0.005).collect(),
        is_valid: k % 2 == 0,
        visible_joints: [false; 15],
        image_coordinates: [[0; 2]; 15],
        real_world_coordinates: [[0.0; 3]; 15],
        segmentation: (0..PIXELS).map(|i| (i % 16) as i8 - 1).collect(),
    };
    for j in 0..15 {
        f.visible_joints[j] = (j + k) % 3 != 0;
        f.image_coordinates[j] = [10 * j as i32 + k as i32, -3 + j as i32];
        f.real_world_coordinates[j] = [0.1 * j as f32, -0.05 * j as f32, 2.5 + 0.01 * k as f32];
    }
    f
}

fn err_text(e: DatasetError) -> String {
    e.to_string()
}

fn assert_mentions(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "error {msg:?} does not mention {p:?}");
    }
}

#[test]
fn what_the_writer_wrote_the_reader_reads_back_exactly() {
    let dir = tempfile::tempdir().expect("tmp");
    let gen = frames(5);
    for opts in [
        WriteOptions::default(),
        WriteOptions {
            deflate: None,
            shuffle: false,
        },
        WriteOptions {
            deflate: Some(6),
            shuffle: true,
        },
    ] {
        let (d, l) = write_set(dir.path(), View::Side, Split::Test, &gen, opts).expect("write");
        assert!(d.ends_with("ITOP_side_test_depth_map.h5"));
        assert!(l.ends_with("ITOP_side_test_labels.h5"));
        let r = ItopReader::open_dir(dir.path(), View::Side, Split::Test).expect("open");
        assert!(r.depth_is_f16());
        assert_eq!(r.len(), gen.len());
        let back = r.read_all().expect("read");
        for (a, b) in gen.iter().zip(&back) {
            // Depth is stored as float16: exactly the f16-rounded values come back.
            assert_eq!(*b, a.f16_rounded());
            for (x, y) in a.depth.iter().zip(&b.depth) {
                assert!((x - y).abs() <= x.abs() / 2048.0, "{x} vs {y}");
            }
        }
        // Sub-ranges read the same frames.
        assert_eq!(r.read_frames(2..4).expect("range"), back[2..4].to_vec());
        assert!(r.read_frames(3..9).is_err());
    }
}

#[test]
fn known_values_round_trip_and_ids_parse() {
    let dir = tempfile::tempdir().expect("tmp");
    let fr: Vec<ItopFrame> = (0..3).map(known_frame).collect();
    write_set(
        dir.path(),
        View::Top,
        Split::Train,
        &fr,
        WriteOptions::default(),
    )
    .expect("write");
    let r = ItopReader::open_dir(dir.path(), View::Top, Split::Train).expect("open");
    let back = r.read_all().expect("read");
    assert_eq!(back[1].id, "01_00011");
    assert_eq!(parse_id(&back[1].id), Some((1, 11)));
    assert_eq!(parse_id("1_00011"), None);
    assert_eq!(parse_id("ab_00011"), None);
    assert_eq!(back[2].image_coordinates[4], [42, 1]);
    assert_eq!(back[0].segmentation[..17], fr[0].segmentation[..17]);
    assert_eq!(back[0].segmentation[0], -1);
    // 0.005 * 3 = 0.015 in float16 is 0.01499939.
    assert_eq!(back[0].depth[3], f16::from_f32(0.015).to_f32());
    for (a, b) in fr.iter().zip(&back) {
        assert_eq!(*b, a.f16_rounded());
    }
}

/// Writes a depth-map and labels file by hand, in the layout real ITOP and other tools use.
struct Hand {
    n: usize,
    data_f16: bool,
    id_varlen: bool,
    skip: Option<&'static str>,
    labels_frames: Option<usize>,
    data_width: usize,
    world_as_string: bool,
    wrong_label_id: bool,
    seg_value: i64,
}

impl Default for Hand {
    fn default() -> Self {
        Self {
            n: 3,
            data_f16: true,
            id_varlen: false,
            skip: None,
            labels_frames: None,
            data_width: WIDTH,
            world_as_string: false,
            wrong_label_id: false,
            seg_value: 3,
        }
    }
}

impl Hand {
    fn write(&self, dir: &Path) -> (PathBuf, PathBuf) {
        let (dp, lp) = set_paths(dir, View::Side, Split::Test);
        let n = self.n;
        let ids: Vec<String> = (0..n).map(|i| format!("{:02}_{:05}", 4, i)).collect();
        let put_ids = |f: &hdf5::File, n: usize, wrong: bool| {
            let ids: Vec<String> = ids
                .iter()
                .take(n)
                .enumerate()
                .map(|(i, s)| {
                    if wrong && i == 1 {
                        "05_00001".into()
                    } else {
                        s.clone()
                    }
                })
                .collect();
            if self.id_varlen {
                let v: Vec<VarLenUnicode> = ids.iter().map(|s| s.parse().expect("vlen")).collect();
                f.new_dataset_builder()
                    .with_data(&Array1::from_vec(v))
                    .create("id")
                    .expect("id");
            } else {
                let v: Vec<FixedAscii<8>> = ids
                    .iter()
                    .map(|s| FixedAscii::from_ascii(s.as_bytes()).expect("ascii"))
                    .collect();
                f.new_dataset_builder()
                    .with_data(&Array1::from_vec(v))
                    .create("id")
                    .expect("id");
            }
        };
        let df = hdf5::File::create(&dp).expect("create");
        if self.skip != Some("data") {
            let w = self.data_width;
            let vals: Vec<f32> = (0..n * HEIGHT * w)
                .map(|i| 0.5 + (i % 100) as f32 * 0.01)
                .collect();
            if self.data_f16 {
                let v: Vec<f16> = vals.iter().map(|&x| f16::from_f32(x)).collect();
                df.new_dataset_builder()
                    .with_data(&Array3::from_shape_vec((n, HEIGHT, w), v).expect("shape"))
                    .create("data")
                    .expect("data");
            } else {
                df.new_dataset_builder()
                    .with_data(&Array3::from_shape_vec((n, HEIGHT, w), vals).expect("shape"))
                    .create("data")
                    .expect("data");
            }
        }
        put_ids(&df, n, false);
        let lf = hdf5::File::create(&lp).expect("create");
        let m = self.labels_frames.unwrap_or(n);
        put_ids(&lf, m, self.wrong_label_id);
        // Real ITOP-like integer widths differ from what the writer uses.
        lf.new_dataset_builder()
            .with_data(&Array1::from_vec(
                (0..m).map(|i| (i % 2) as i64).collect::<Vec<_>>(),
            ))
            .create("is_valid")
            .expect("is_valid");
        if self.skip != Some("visible_joints") {
            lf.new_dataset_builder()
                .with_data(&Array2::from_shape_fn((m, 15), |(i, j)| {
                    ((i + j) % 2) as i16
                }))
                .create("visible_joints")
                .expect("visible");
        }
        lf.new_dataset_builder()
            .with_data(&Array3::from_shape_fn((m, 15, 2), |(i, j, a)| {
                (i * 100 + j * 2 + a) as f64 + 0.2
            }))
            .create("image_coordinates")
            .expect("image");
        if self.world_as_string {
            let v: Vec<FixedAscii<8>> = (0..m * 45)
                .map(|_| FixedAscii::from_ascii(b"x").expect("ascii"))
                .collect();
            lf.new_dataset_builder()
                .with_data(&Array3::from_shape_vec((m, 15, 3), v).expect("shape"))
                .create("real_world_coordinates")
                .expect("world");
        } else {
            lf.new_dataset_builder()
                .with_data(&Array3::from_shape_fn((m, 15, 3), |(i, j, a)| {
                    (i as f64) + 0.1 * j as f64 + 0.01 * a as f64
                }))
                .create("real_world_coordinates")
                .expect("world");
        }
        let seg = self.seg_value;
        lf.new_dataset_builder()
            .with_data(&Array3::from_shape_fn((m, HEIGHT, WIDTH), |(_, r, c)| {
                if r == 5 && c == 7 {
                    seg
                } else {
                    -1i64
                }
            }))
            .create("segmentation")
            .expect("seg");
        (dp, lp)
    }
}

#[test]
fn reader_accepts_the_dtypes_of_real_itop_and_other_tools() {
    for (data_f16, id_varlen) in [(true, false), (false, true)] {
        let dir = tempfile::tempdir().expect("tmp");
        let (dp, lp) = Hand {
            data_f16,
            id_varlen,
            ..Hand::default()
        }
        .write(dir.path());
        let r = ItopReader::open(&dp, &lp).expect("open");
        assert_eq!(r.depth_is_f16(), data_f16);
        let f = r.read_all().expect("read");
        assert_eq!(f.len(), 3);
        assert_eq!(f[2].id, "04_00002");
        assert!(!f[0].is_valid && f[1].is_valid);
        assert!(f[1].visible_joints[0] && !f[1].visible_joints[1]);
        // Float image coordinates are rounded: 2*100 + 3*2 + 1 + 0.2.
        assert_eq!(f[2].image_coordinates[3], [206, 207]);
        assert!((f[2].real_world_coordinates[4][1] - 2.41).abs() < 1e-6);
        assert_eq!(f[0].segmentation[5 * WIDTH + 7], 3);
        assert_eq!(f[0].segmentation[0], -1);
        // Depth i = 5: 0.55 (as float16 where stored so).
        let want = if data_f16 {
            f16::from_f32(0.55).to_f32()
        } else {
            0.55
        };
        assert_eq!(f[0].depth[5], want);
    }
}

#[test]
fn a_missing_file_names_the_file_and_hints_at_gzip() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand::default().write(dir.path());
    std::fs::rename(&dp, dir.path().join("ITOP_side_test_depth_map.h5.gz")).expect("mv");
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("missing"));
    assert_mentions(
        &msg,
        &["ITOP_side_test_depth_map.h5", "not found", "gunzip"],
    );
}

#[test]
fn a_truncated_or_non_hdf5_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let fr = frames(3);
    let (dp, lp) = write_set(
        dir.path(),
        View::Side,
        Split::Test,
        &fr,
        WriteOptions::default(),
    )
    .expect("w");
    let bytes = std::fs::read(&dp).expect("read");
    for keep in [bytes.len() / 2, bytes.len() - 100, 1000, 10] {
        std::fs::write(&dp, &bytes[..keep]).expect("truncate");
        let r = ItopReader::open(&dp, &lp).and_then(|r| r.read_all());
        let msg = err_text(r.expect_err("truncated"));
        assert_mentions(&msg, &["ITOP_side_test_depth_map.h5"]);
        assert!(
            msg.contains("truncated") || msg.contains("read failed"),
            "{msg}"
        );
    }
    std::fs::write(&lp, b"not an HDF5 file at all").expect("write");
    std::fs::write(&dp, &bytes).expect("restore");
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("not hdf5"));
    assert_mentions(&msg, &["ITOP_side_test_labels.h5", "cannot open as HDF5"]);
}

#[test]
fn a_missing_dataset_names_file_dataset_and_expectation() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand {
        skip: Some("visible_joints"),
        ..Hand::default()
    }
    .write(dir.path());
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("missing"));
    assert_mentions(
        &msg,
        &[
            "ITOP_side_test_labels.h5",
            "`visible_joints`",
            "missing",
            "integer or boolean",
            "(N, 15)",
        ],
    );
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand {
        skip: Some("data"),
        ..Hand::default()
    }
    .write(dir.path());
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("missing"));
    assert_mentions(
        &msg,
        &[
            "ITOP_side_test_depth_map.h5",
            "`data`",
            "missing",
            "(N, 240, 320)",
        ],
    );
}

#[test]
fn a_wrong_shape_names_file_dataset_and_expectation() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand {
        data_width: 321,
        ..Hand::default()
    }
    .write(dir.path());
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("shape"));
    assert_mentions(
        &msg,
        &[
            "ITOP_side_test_depth_map.h5",
            "`data`",
            "wrong shape [3, 240, 321]",
            "(N, 240, 320)",
        ],
    );
}

#[test]
fn a_wrong_dtype_names_file_dataset_and_expectation() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand {
        world_as_string: true,
        ..Hand::default()
    }
    .write(dir.path());
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("dtype"));
    assert_mentions(
        &msg,
        &[
            "ITOP_side_test_labels.h5",
            "`real_world_coordinates`",
            "wrong dtype",
            "float",
            "(N, 15, 3)",
        ],
    );
}

#[test]
fn mismatched_frame_counts_name_both_files() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand {
        labels_frames: Some(2),
        ..Hand::default()
    }
    .write(dir.path());
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("count"));
    assert_mentions(
        &msg,
        &[
            "ITOP_side_test_labels.h5",
            "`id`",
            "2 frames; expected 3",
            "ITOP_side_test_depth_map.h5",
        ],
    );
}

#[test]
fn ids_that_differ_between_the_files_are_an_error() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand {
        wrong_label_id: true,
        ..Hand::default()
    }
    .write(dir.path());
    let msg = err_text(ItopReader::open(&dp, &lp).expect_err("ids"));
    assert_mentions(
        &msg,
        &[
            "ITOP_side_test_labels.h5",
            "`id`",
            "frame 1",
            "\"04_00001\"",
        ],
    );
}

#[test]
fn segmentation_labels_out_of_range_are_an_error() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = Hand {
        seg_value: -7,
        ..Hand::default()
    }
    .write(dir.path());
    let r = ItopReader::open(&dp, &lp).expect("open");
    let msg = err_text(r.read_all().expect_err("seg"));
    assert_mentions(
        &msg,
        &[
            "ITOP_side_test_labels.h5",
            "`segmentation`",
            "label -7",
            "-1",
        ],
    );
}

#[test]
fn the_writer_rejects_bad_frames_and_unfinished_sets() {
    let dir = tempfile::tempdir().expect("tmp");
    let (dp, lp) = set_paths(dir.path(), View::Top, Split::Test);
    assert!(ItopWriter::create(&dp, &lp, 0, WriteOptions::default()).is_err());
    let mut w = ItopWriter::create(&dp, &lp, 2, WriteOptions::default()).expect("create");
    let mut bad = known_frame(0);
    bad.depth.pop();
    assert!(matches!(w.append(&[bad]), Err(DatasetError::Invalid(_))));
    let mut bad = known_frame(0);
    bad.id = "too_long_id".into();
    assert!(matches!(w.append(&[bad]), Err(DatasetError::Invalid(_))));
    assert!(w
        .append(&[known_frame(0), known_frame(1), known_frame(2)])
        .is_err());
    w.append(&[known_frame(0)]).expect("append");
    let msg = err_text(w.finish().expect_err("unfinished"));
    assert_mentions(&msg, &["1 of 2 frames"]);
}
