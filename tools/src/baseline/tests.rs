//! Tests of the baselines with known answers: a forest on two depth-separated parts, seeded
//! determinism, file round trips and refusals, and RTW and the forest trained and scored end to
//! end on a tiny synthetic ITOP set against the mean-pose baseline.

use std::path::Path;

use edge::baseline::rtw::RtwModel;
use edge::baseline::{encode_model, BaselineError};
use edge::image::{Camera, DepthImage};
use edge::model::config::JOINTS;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::cli::{self, EvalArgs, Method, TrainArgs, ViewArg};
use super::features::TreeParams;
use super::forest::{self, ForestModel, ForestTrainParams};
use super::rtw::{self as rtw_train, RtwTrainParams};
use super::{person_of, BaselineFrame};
use crate::dataset::generate::{Generator, SetSpec};
use crate::dataset::itop::{write_set, ItopFrame, WriteOptions};
use crate::dataset::{Split, PIXELS, WIDTH};
use crate::world::camera::View;

/// A frame whose person is a rectangle: the upper half part 0 at depth `d`, the lower half
/// part 1 at `d + 0.3`; size, place and depth vary with the seed. Joint 0 sits at the upper
/// half's centre, every other joint at the lower half's centre.
fn two_part_frame(rng: &mut ChaCha8Rng, i: usize) -> ItopFrame {
    let d = rng.random_range(1.8f32..2.6);
    let (w, h) = (rng.random_range(30..60), rng.random_range(40..80usize));
    let (x0, y0) = (rng.random_range(20..200), rng.random_range(20..140usize));
    let mut depth = vec![0f32; PIXELS];
    let mut seg = vec![-1i8; PIXELS];
    for r in y0..y0 + h {
        for c in x0..x0 + w {
            let lower = r >= y0 + h / 2;
            depth[r * WIDTH + c] = if lower { d + 0.3 } else { d };
            seg[r * WIDTH + c] = i8::from(lower);
        }
    }
    let cam = Camera::ITOP;
    let cu = (x0 + w / 2) as f32;
    let upper = cam.unproject(cu, (y0 + h / 4) as f32, d + 0.05);
    let lower = cam.unproject(cu, (y0 + 3 * h / 4) as f32, d + 0.35);
    let mut joints = [lower; JOINTS];
    joints[0] = upper;
    ItopFrame {
        id: format!("00_{i:05}"),
        depth,
        is_valid: true,
        visible_joints: [true; JOINTS],
        image_coordinates: [[0, 0]; JOINTS],
        real_world_coordinates: joints,
        segmentation: seg,
    }
}

fn two_part_set(n: usize, seed: u64) -> Vec<BaselineFrame> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| person_of(&two_part_frame(&mut rng, i), &Camera::ITOP).unwrap())
        .collect()
}

fn small_forest() -> ForestTrainParams {
    ForestTrainParams {
        trees: 2,
        tree: TreeParams {
            candidates: 50,
            thresholds: 10,
            max_depth: 8,
            min_leaf: 2,
            ..ForestTrainParams::default().tree
        },
        pixels_per_part: 50,
        ..ForestTrainParams::default()
    }
}

fn small_rtw() -> RtwTrainParams {
    let d = RtwTrainParams::default();
    RtwTrainParams {
        samples_per_joint: 60,
        tree: TreeParams {
            candidates: 40,
            min_leaf: 20,
            ..d.tree
        },
        clusters: 5,
        walk: edge::baseline::rtw::WalkParams {
            steps: 60,
            ..d.walk
        },
        ..d
    }
}

#[test]
fn a_forest_separates_two_parts_at_distinct_depths() {
    let train = two_part_set(20, 1);
    let test = two_part_set(10, 2);
    let model = forest::train(&train, &small_forest()).unwrap();
    let (mut right, mut all) = (0usize, 0usize);
    for f in &test {
        let labels = model.label_pixels(&f.person);
        for (l, t) in labels.iter().zip(&f.parts) {
            if *t >= 0 {
                all += 1;
                right += usize::from(l == t);
            }
        }
    }
    let acc = right as f64 / all as f64;
    assert!(acc > 0.98, "pixel accuracy {acc}");
    // Joint 0 lies 5 cm behind the upper part's surface: the learned push-back says so, and
    // the proposal (a mode of the flat part, pushed back) is well within the 10 cm threshold.
    assert!(
        (model.push_back[0] - 0.05).abs() < 0.015,
        "push-back {}",
        model.push_back[0]
    );
    let e = model.estimate(&test[0].person).unwrap();
    let t = test[0].joints[0];
    let err = (0..3)
        .map(|a| (e.joints[0][a] - t[a]).powi(2))
        .sum::<f32>()
        .sqrt();
    assert!(err < 0.08, "joint 0 off by {err} m");
}

#[test]
fn training_with_a_seed_is_bit_identical_at_any_thread_count() {
    let train = two_part_set(8, 3);
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let p = small_rtw();
    let a = pool(1).install(|| rtw_train::train(&train, &p).unwrap());
    let b = pool(2).install(|| rtw_train::train(&train, &p).unwrap());
    let bytes = |m: &RtwModel| encode_model(b"x\0\0\0\0\0\0\0", 1, m).unwrap();
    assert_eq!(bytes(&a), bytes(&b));
    let other = rtw_train::train(&train, &RtwTrainParams { seed: 9, ..p }).unwrap();
    assert_ne!(bytes(&a), bytes(&other));
    let fp = small_forest();
    let fa = pool(1).install(|| forest::train(&train, &fp).unwrap());
    let fb = pool(2).install(|| forest::train(&train, &fp).unwrap());
    assert_eq!(
        encode_model(b"x\0\0\0\0\0\0\0", 1, &fa).unwrap(),
        encode_model(b"x\0\0\0\0\0\0\0", 1, &fb).unwrap()
    );
}

fn load_err(r: Result<impl Sized, BaselineError>) -> String {
    match r {
        Ok(_) => panic!("a bad file loaded"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn model_files_round_trip_and_refuse_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let train = two_part_set(8, 4);
    let test = two_part_set(3, 5);
    let rtw = rtw_train::train(&train, &small_rtw()).unwrap();
    let rf = forest::train(&train, &small_forest()).unwrap();
    let (rp, fp) = (dir.path().join("m.rtw"), dir.path().join("m.rf"));
    rtw.save(&rp).unwrap();
    rf.save(&fp).unwrap();
    let rtw2 = RtwModel::load(&rp).unwrap();
    let rf2 = ForestModel::load(&fp).unwrap();
    for (i, f) in test.iter().enumerate() {
        assert_eq!(
            rtw.estimate(&f.person, i as u64).unwrap(),
            rtw2.estimate(&f.person, i as u64).unwrap()
        );
        assert_eq!(
            rf.estimate(&f.person).unwrap(),
            rf2.estimate(&f.person).unwrap()
        );
    }
    let bytes = std::fs::read(&rp).unwrap();
    let bad = dir.path().join("bad");
    let write = |b: &[u8]| std::fs::write(&bad, b).unwrap();
    write(&bytes[..bytes.len() / 2]);
    let e = load_err(RtwModel::load(&bad));
    assert!(e.contains("truncated") && e.contains("bad"), "{e}");
    write(&bytes[..10]);
    assert!(load_err(RtwModel::load(&bad)).contains("truncated"));
    let mut flipped = bytes.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 1;
    write(&flipped);
    assert!(load_err(RtwModel::load(&bad)).contains("checksum"));
    let e = load_err(ForestModel::load(&rp));
    assert!(e.contains("not a RF model file"), "{e}");
    let e = load_err(RtwModel::load(&fp));
    assert!(e.contains("not a RTW model file"), "{e}");
    let mut v2 = bytes.clone();
    v2[8] = 2;
    write(&v2);
    assert!(load_err(RtwModel::load(&bad)).contains("version 2"));
    let e = load_err(RtwModel::load(Path::new("/nonexistent/m.rtw")));
    assert!(e.contains("cannot read"), "{e}");
    // A well-formed file of an inconsistent model (a tree too few) is refused too.
    let mut short = rtw.clone();
    short.trees.pop();
    short.save(&bad).unwrap();
    assert!(load_err(RtwModel::load(&bad)).contains("trees"));
}

#[test]
fn bad_frames_are_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut f = two_part_frame(&mut rng, 0);
    f.depth.iter_mut().for_each(|z| *z = f32::NAN);
    assert!(person_of(&f, &Camera::ITOP).is_err());
    let mut f = two_part_frame(&mut rng, 0);
    f.depth.truncate(100);
    assert!(person_of(&f, &Camera::ITOP).is_err());
    let mut f = two_part_frame(&mut rng, 0);
    f.real_world_coordinates[3][1] = f32::NAN;
    assert!(person_of(&f, &Camera::ITOP).is_err());
    // NaN inside the person reads as background, not as a panic or a NaN estimate.
    let mut f = two_part_frame(&mut rng, 0);
    let k = f.segmentation.iter().position(|&s| s >= 0).unwrap();
    f.depth[k] = f32::NAN;
    let b = person_of(&f, &Camera::ITOP).unwrap();
    let rtw = rtw_train::train(&two_part_set(4, 7), &small_rtw()).unwrap();
    let e = rtw.estimate(&b.person, 0).unwrap();
    assert!(e.joints.iter().flatten().all(|x| x.is_finite()));
    assert!(forest::train(&[], &small_forest()).is_err());
    assert!(rtw_train::train(&[], &small_rtw()).is_err());
}

/// Writes a tiny synthetic ITOP set of the top view, with synthetic-v2's bodies: the margins
/// below were set on these few frames, and other bodies draw other scenes.
fn write_synthetic(dir: &Path, split: Split, frames: usize, seed: u64) {
    let spec = SetSpec::new(View::Top, split, frames, seed)
        .with_shapes(crate::world::body::ShapeRanges::synthetic_v2());
    let g = Generator::new(spec).unwrap();
    let f = g.batch(0..frames as u64).unwrap();
    write_set(dir, View::Top, split, &f, WriteOptions::default()).unwrap();
}

#[test]
fn trained_baselines_beat_the_mean_pose_on_the_synthetic_world() {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(dir.path(), Split::Train, 150, 21);
    write_synthetic(dir.path(), Split::Test, 40, 22);
    let train = |method, out: &str, samples| TrainArgs {
        method,
        data: dir.path().to_path_buf(),
        view: ViewArg::Top,
        out: dir.path().join(out),
        frames: None,
        seed: 1,
        trees: Some(2),
        candidates: Some(60),
        thresholds: None,
        min_leaf: Some(if method == Method::Rtw { 40 } else { 2 }),
        max_depth: None,
        max_node_samples: Some(2000),
        samples: Some(samples),
        clusters: Some(8),
        offset_depth: None,
        steps: Some(100),
        step: None,
    };
    let eval = |method, model: &str| EvalArgs {
        method,
        model: dir.path().join(model),
        data: dir.path().to_path_buf(),
        view: ViewArg::Top,
        split: "test".into(),
        out: dir.path().join(format!("eval-{model}")),
        limit: None,
        threshold: 0.10,
        steps: None,
        step: None,
        derive_midpoints: false,
    };
    // The synthetic world turns people to any yaw, so left and right are hard for both
    // methods and the mean pose scores only ~5 mAP; the head, which needs no side, is where a
    // working method shows most clearly.
    cli::train(&train(Method::Rtw, "m.rtw", 80)).unwrap();
    let written = cli::evaluate(&eval(Method::Rtw, "m.rtw")).unwrap();
    assert!(dir.path().join("eval-m.rtw/results.md").exists());
    assert!(dir.path().join("eval-m.rtw/predictions.npy").exists());
    cli::train(&train(Method::Rf, "m.rf", 40)).unwrap();
    let test = super::load_frames(dir.path(), View::Top, Split::Test, None).unwrap();
    for (method, file) in [(Method::Rtw, "m.rtw"), (Method::Rf, "m.rf")] {
        let model = cli::Loaded::load(method, &dir.path().join(file)).unwrap();
        let (r, mean, _) = cli::score_frames(&model, &test, 0.10).unwrap();
        if method == Method::Rtw {
            assert_eq!(r.rows, written.rows, "the CLI scores the same");
        }
        let (full, head) = (r.rows[11], r.rows[0]);
        let (mean_full, mean_head) = (mean.rows[11], mean.rows[0]);
        assert!(
            full > 2.0 * mean_full && full > mean_full + 5.0,
            "{method:?}: {full:.1} mAP vs mean pose {mean_full:.1}"
        );
        assert!(
            head > mean_head + 30.0,
            "{method:?}: head {head:.1} vs mean pose {mean_head:.1}"
        );
    }
}

#[test]
fn the_unit_runs_a_saved_tree_walk_as_its_pose_model() {
    let dir = tempfile::tempdir().unwrap();
    let rtw = rtw_train::train(&two_part_set(12, 4), &small_rtw()).unwrap();
    let path = dir.path().join("walk.rtw");
    rtw.save(&path).unwrap();
    let model = edge::pose_model::load(&path, Some(3)).unwrap();
    assert_eq!(model.family(), protocol::ModelFamily::RANDOM_TREE_WALK);
    assert_ne!(model.weights_digest(), 0);
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let (mut sum, mut n) = (0.0f32, 0);
    for i in 0..4 {
        let f = two_part_frame(&mut rng, i);
        // The person as the unit's people finder hands it over: its pixels and centroid.
        let pixels: Vec<usize> = (0..PIXELS).filter(|&k| f.segmentation[k] >= 0).collect();
        let pd = edge::baseline::PersonDepth::new(&f.depth, WIDTH, PIXELS / WIDTH, |k| {
            f.segmentation[k] >= 0
        })
        .unwrap();
        let person = edge::people::Region {
            centroid: pd.centroid(&Camera::ITOP),
            area: 0.1,
            bbox: (0, 0, 0, 0),
            pixels,
        };
        let est = model
            .estimate_people(
                &DepthImage::new(f.depth.clone(), WIDTH, PIXELS / WIDTH, Camera::ITOP).unwrap(),
                &[person],
            )
            .unwrap();
        assert_eq!(est.len(), 1);
        assert_eq!(est[0].visibility, [1.0; JOINTS]);
        for (p, t) in est[0].joints.iter().zip(&f.real_world_coordinates) {
            sum += (0..3).map(|a| (p[a] - t[a]).powi(2)).sum::<f32>().sqrt();
            n += 1;
        }
    }
    // The walk lands on the two parts' centres (known answers), as `rtw.estimate` does.
    let mean = sum / n as f32;
    assert!(mean < 0.12, "mean joint error {mean} m");
    // A missing file is an error naming it, not a panic.
    let err = edge::pose_model::load(&dir.path().join("none.rtw"), None)
        .err()
        .unwrap();
    assert!(err.to_string().contains("none.rtw"), "{err}");
}
