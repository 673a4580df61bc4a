//! Synthetic sets: determinism (same seed, same bytes), the streaming generator, subjects and
//! the synthetic-v2 benchmark's disjointness and ITOP coverage.

use nalgebra::Point3;
use tools::dataset::benchmark::{self, SETS, TEST_FRAMES, TRAIN_FRAMES};
use tools::dataset::generate::{
    itop_frame, subject_frame, write_set_files, Generator, SetSpec, SubjectPool, DEFAULT_SHAPE_SEED,
};
use tools::dataset::itop::{parse_id, ItopReader, WriteOptions};
use tools::dataset::Split;
use tools::world::body::{itop_bone_lengths, joint, ShapeRanges, Skeleton};
use tools::world::camera::View;
use tools::world::generate_frame;
use tools::world::pose::Pose;
use tools::world::sensor::{Sensor, SensorParams};

#[test]
fn same_seed_same_bytes_different_seed_different_frames() {
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().expect("tmp")).collect();
    for (d, seed) in dirs.iter().zip([5u64, 5, 6]) {
        let spec = SetSpec::new(View::Top, Split::Train, 10, seed);
        let r =
            write_set_files(&spec, d.path(), WriteOptions::default(), &mut |_| {}).expect("write");
        assert_eq!(r.frames, 10);
        assert!(r.depth_bytes > 0 && r.labels_bytes > 0);
    }
    for name in ["ITOP_top_train_depth_map.h5", "ITOP_top_train_labels.h5"] {
        let a = std::fs::read(dirs[0].path().join(name)).expect("a");
        let b = std::fs::read(dirs[1].path().join(name)).expect("b");
        let c = std::fs::read(dirs[2].path().join(name)).expect("c");
        assert!(a == b, "{name}: same seed, different bytes");
        assert!(a != c, "{name}: different seeds, same bytes");
    }
    let a = ItopReader::open_dir(dirs[0].path(), View::Top, Split::Train)
        .and_then(|r| r.read_all())
        .expect("read");
    let c = ItopReader::open_dir(dirs[2].path(), View::Top, Split::Train)
        .and_then(|r| r.read_all())
        .expect("read");
    for (x, y) in a.iter().zip(&c) {
        assert_eq!(x.id, y.id, "ids depend on the index only");
        assert_ne!(x.depth, y.depth);
        assert_ne!(x.real_world_coordinates, y.real_world_coordinates);
    }
}

#[test]
fn the_stream_matches_single_frames_in_order() {
    let gen = Generator::new(SetSpec::new(View::Side, Split::Train, 0, 9)).expect("gen");
    let streamed: Vec<_> = gen
        .stream(3..14, 4)
        .collect::<Result<Vec<_>, _>>()
        .expect("stream");
    assert_eq!(
        streamed.iter().map(Vec::len).collect::<Vec<_>>(),
        vec![4, 4, 3]
    );
    let flat: Vec<_> = streamed.into_iter().flatten().collect();
    for (k, f) in flat.iter().enumerate() {
        let i = 3 + k as u64;
        assert_eq!(*f, gen.frame(i).expect("frame"), "frame {i}");
    }
    // A second generator built from the same spec makes the same frames.
    let again = Generator::new(SetSpec::new(View::Side, Split::Train, 0, 9)).expect("gen");
    assert_eq!(again.batch(3..14).expect("batch"), flat);
}

#[test]
fn without_a_subject_frames_are_exactly_the_worlds() {
    let spec = SetSpec::new(View::Side, Split::Test, 1, 77);
    let sensor = Sensor::new(spec.sensor);
    for i in [0u64, 5] {
        let a = subject_frame(&spec.scene, &sensor, &spec.rule, 77, i, None).expect("a");
        let b = generate_frame(&spec.scene, &sensor, &spec.rule, 77, i).expect("b");
        assert_eq!(a, b);
    }
}

#[test]
fn frames_show_their_subject_with_its_body() {
    let gen = Generator::new(SetSpec::new(View::Side, Split::Test, 0, 3)).expect("gen");
    let n = gen.subjects().len() as u64;
    assert_eq!(n, 20);
    for i in [0u64, 7, 20, 27] {
        let (subject, id) = gen.subject_of(i);
        assert_eq!(parse_id(&id), Some((subject.id, (i / n) as u32)));
        assert_eq!(subject.id, 80 + (i % n) as u8);
        let sample = gen.sample(i).expect("sample");
        // The shoulder width is rigid (pose-independent): the frame's joints have the
        // subject's.
        let sk = Skeleton::pose(&subject.body, &Pose::standing());
        let want = itop_bone_lengths(&sk.itop_joints(&subject.body.dims));
        let got = itop_bone_lengths(&sample.labels.real_world);
        let (w, g) = (want[1][0], got[1][0]);
        assert!((w - g).abs() < 1e-4, "frame {i} shoulder width: {w} vs {g}");
        let other = &gen.subjects()[((i + 1) % n) as usize];
        let sk = Skeleton::pose(&other.body, &Pose::standing());
        let o = itop_bone_lengths(&sk.itop_joints(&other.body.dims))[1][0];
        assert!(
            (o - g).abs() > 1e-3,
            "frame {i}: another subject has the same shoulders"
        );
        // Segmentation holds the subject's parts only.
        let f = itop_frame(&sample, id.clone()).expect("itop");
        assert_eq!(f.id, id);
        let subject_instance = sample.scene.people[0].instance;
        for (k, &s) in f.segmentation.iter().enumerate() {
            if s >= 0 {
                assert_eq!(sample.render.instance[k], subject_instance);
                assert_eq!(sample.render.part[k], s);
            } else if sample.render.instance[k] == subject_instance {
                assert!(sample.render.part[k] < 0);
            }
        }
    }
}

#[test]
fn subject_pools_are_deterministic_disjoint_and_cover_the_statures() {
    let train = SubjectPool::for_split(Split::Train, DEFAULT_SHAPE_SEED)
        .subjects()
        .expect("train");
    let test = SubjectPool::for_split(Split::Test, DEFAULT_SHAPE_SEED)
        .subjects()
        .expect("test");
    assert_eq!((train.len(), test.len()), (80, 20));
    assert_eq!(
        train,
        SubjectPool::for_split(Split::Train, DEFAULT_SHAPE_SEED)
            .subjects()
            .expect("again")
    );
    for s in &test {
        assert!(!train.iter().any(|t| t.id == s.id));
        assert!(!train.iter().any(|t| t.body.shape == s.body.shape));
        assert!(!train.iter().any(|t| t.style == s.style));
    }
    for pool in [&train, &test] {
        let mut st: Vec<f32> = pool.iter().map(|s| s.body.shape.stature).collect();
        st.sort_by(f32::total_cmp);
        let n = st.len() as f32;
        let r = ShapeRanges::adults();
        let (lo, hi) = r.stature;
        assert_eq!((lo, hi), (1.45, 2.0));
        // One subject per stratum of the 1.45-2.0 m range (strata of the uniform draw that
        // `stature_of` maps to statures).
        for (k, s) in st.iter().enumerate() {
            let a = r.stature_of(lo + (hi - lo) * k as f32 / n);
            let b = r.stature_of(lo + (hi - lo) * (k + 1) as f32 / n);
            assert!(
                *s >= a - 1e-5 && *s <= b + 1e-5,
                "stature {s} outside [{a}, {b}]"
            );
        }
    }
    assert!(SubjectPool {
        ids: 90..101,
        ..SubjectPool::for_split(Split::Test, 1)
    }
    .subjects()
    .is_err());
}

#[test]
fn synthetic_v2_is_fixed_disjoint_and_sized() {
    assert_eq!(benchmark::NAME, "synthetic-v2");
    const { assert!(TRAIN_FRAMES >= 20_000 && TEST_FRAMES >= 2_000) };
    let mut seeds: Vec<u64> = SETS.iter().map(|s| s.frame_seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    assert_eq!(seeds.len(), 4, "frame seeds must differ");
    for view in [View::Side, View::Top] {
        for split in [Split::Train, Split::Test] {
            let s = benchmark::set(view, split);
            assert_eq!((s.view, s.split), (view, split));
            // gen-benchmark is gen-dataset with these seeds and sizes, the default
            // `--sensor rev1` (the frozen sensor model rev 1) and `--body v2` (the frozen
            // bodies); tests/benchmark_frozen.rs holds its bytes.
            let want = SetSpec {
                sensor: SensorParams::synthetic_v2(),
                ..SetSpec::new(view, split, s.frames, s.frame_seed)
            }
            .with_shapes(ShapeRanges::synthetic_v2());
            assert_eq!(s.spec(), want);
            assert_ne!(s.spec().sensor, SensorParams::rev2());
            assert_ne!(s.spec().subjects.shapes, ShapeRanges::adults());
        }
    }
    let tr = benchmark::TRAIN_SUBJECTS;
    let te = benchmark::TEST_SUBJECTS;
    assert!(tr.end <= te.start && te.end <= 100);
}

/// Torso positions (camera frame) of the first `n` frames of a benchmark test set.
fn torsos(view: View, n: u64) -> Vec<Point3<f32>> {
    let s = benchmark::set(view, Split::Test);
    let gen = Generator::new(s.spec()).expect("gen");
    (0..n)
        .map(|i| gen.sample(i).expect("sample").labels.real_world[joint::TORSO])
        .collect()
}

#[test]
fn synthetic_v2_contains_itop_camera_placements() {
    // ITOP: front view torso 2.78-3.15 m from the camera at its height (+-0.07 m); top view
    // torso 1.45-1.57 m below the camera.
    let side = torsos(View::Side, 120);
    let d: Vec<f32> = side.iter().map(|p| p.coords.norm()).collect();
    let inside = side
        .iter()
        .zip(&d)
        .filter(|(p, &d)| (2.78..=3.15).contains(&d) && p.y.abs() <= 0.07)
        .count();
    println!(
        "side: {inside} of 120 frames ITOP-like; distance {:?}",
        minmax(&d)
    );
    assert!(minmax(&d).0 < 2.78 && minmax(&d).1 > 3.15);
    assert!(inside >= 3);
    let top = torsos(View::Top, 120);
    let z: Vec<f32> = top.iter().map(|p| p.z).collect();
    let inside = z.iter().filter(|z| (1.45..=1.57).contains(*z)).count();
    println!(
        "top: {inside} of 120 frames ITOP-like; torso depth {:?}",
        minmax(&z)
    );
    assert!(minmax(&z).0 < 1.45 && minmax(&z).1 > 1.57);
    assert!(inside >= 3);
}

fn minmax(v: &[f32]) -> (f32, f32) {
    v.iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)))
}

/// Throughput of the generator alone and of generating + writing (run with `--ignored
/// --nocapture`; numbers depend on the machine's load).
#[test]
#[ignore]
fn generation_and_write_throughput() {
    use std::time::Instant;
    for view in [View::Side, View::Top] {
        let n = 512u64;
        let gen = Generator::new(SetSpec::new(view, Split::Train, 0, 1)).expect("gen");
        let t = Instant::now();
        let mut frames = 0;
        for b in gen.stream(0..n, 64) {
            frames += b.expect("batch").len();
        }
        let gen_fps = frames as f64 / t.elapsed().as_secs_f64();
        let dir = tempfile::tempdir().expect("tmp");
        let spec = SetSpec::new(view, Split::Train, n as usize, 1);
        let r = write_set_files(&spec, dir.path(), WriteOptions::default(), &mut |_| {})
            .expect("write");
        println!(
            "{view:?}: generate only {gen_fps:.0} frames/s; generate + write {:.0} frames/s; {:.1} MB per 1000 frames",
            r.frames as f64 / r.seconds,
            (r.depth_bytes + r.labels_bytes) as f64 / 1e6 * 1000.0 / r.frames as f64
        );
    }
}
