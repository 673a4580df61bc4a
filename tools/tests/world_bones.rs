//! Bone lengths of the labels the dataset path generates, held against real ITOP's medians.

use std::collections::BTreeMap;

use tools::dataset::generate::{Generator, SetSpec};
use tools::dataset::Split;
use tools::world::body::{itop_bone_lengths, NUM_JOINTS};
use tools::world::camera::View;

use nalgebra::Point3;

/// Real ITOP's median label bone lengths (4,863 valid test frames per view), metres.
const REAL: [(&str, f32); 8] = [
    ("head-neck", 0.246),
    ("shoulder width", 0.365),
    ("shoulder-elbow", 0.324),
    ("elbow-hand", 0.329),
    ("neck-torso", 0.250),
    ("hip width", 0.231),
    ("hip-knee", 0.504),
    ("knee-foot", 0.484),
];

/// The bone lengths of one frame in [`REAL`] order (both sides of paired bones).
fn bones(j: &[Point3<f32>; NUM_JOINTS]) -> [Vec<f32>; 8] {
    let mut b = itop_bone_lengths(j);
    // itop_bone_lengths gives neck to hip centre; the torso joint is its midpoint.
    b[4] = vec![0.5 * b[4][0]];
    b
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

/// Median bones of frames `0..n` of the default train and test sets of both views, from the
/// dataset generator's own scenes (labels are a rigid move of these joints).
fn generated_medians(n: u64) -> ([f32; 8], BTreeMap<String, [f32; 8]>) {
    let mut all: Vec<Vec<f32>> = vec![Vec::new(); 8];
    let mut by_action: BTreeMap<String, Vec<Vec<f32>>> = BTreeMap::new();
    for (view, split, seed) in [
        (View::Top, Split::Train, 1),
        (View::Side, Split::Train, 2),
        (View::Top, Split::Test, 3),
        (View::Side, Split::Test, 4),
    ] {
        let gen = Generator::new(SetSpec::new(view, split, n as usize, seed)).expect("gen");
        for i in 0..n {
            let spec = gen.scene(i).expect("scene");
            let j = spec.scene_at(0.0).people[0].joints;
            let a = by_action
                .entry(format!("{:?}", spec.actors[0].motion.action))
                .or_insert_with(|| vec![Vec::new(); 8]);
            for (k, v) in bones(&j).iter().enumerate() {
                all[k].extend_from_slice(v);
                a[k].extend_from_slice(v);
            }
        }
    }
    let med = |v: &mut Vec<Vec<f32>>| {
        let mut m = [0.0; 8];
        for (m, v) in m.iter_mut().zip(v.iter_mut()) {
            *m = median(v);
        }
        m
    };
    let by = by_action
        .iter_mut()
        .map(|(k, v)| (k.clone(), med(v)))
        .collect();
    (med(&mut all), by)
}

#[test]
fn generated_label_bone_medians_match_real_itop() {
    let (got, by_action) = generated_medians(1500);
    print!("{:<14}", "cm");
    for (name, _) in REAL {
        print!(" {:>8}", &name[..name.len().min(8)]);
    }
    println!();
    let row = |name: &str, m: &[f32; 8]| {
        print!("{name:<14}");
        for v in m {
            print!(" {:>8.1}", v * 100.0);
        }
        println!();
    };
    for (a, m) in &by_action {
        row(a, m);
    }
    row("all frames", &got);
    row("real ITOP", &REAL.map(|(_, v)| v));
    for (k, (name, want)) in REAL.iter().enumerate() {
        assert!(
            (got[k] - want).abs() <= 0.02,
            "{name}: generated median {:.1} cm, real ITOP {:.1} cm",
            got[k] * 100.0,
            want * 100.0
        );
    }
}

#[test]
fn bone_fix_keeps_the_variety_of_statures() {
    // The pools still span the adult range evenly enough, with ITOP's median in the middle.
    for split in [Split::Train, Split::Test] {
        let gen = Generator::new(SetSpec::new(View::Top, split, 0, 1)).expect("gen");
        let mut st: Vec<f32> = gen
            .subjects()
            .iter()
            .map(|s| s.body.shape.stature)
            .collect();
        st.sort_by(f32::total_cmp);
        let (lo, hi, med) = (st[0], st[st.len() - 1], median(&mut st));
        println!("{split}: statures {lo:.3}-{hi:.3} m, median {med:.3} m");
        assert!(lo < 1.5 && hi > 1.95, "{split}: {lo}-{hi}");
        assert!((med - 1.77).abs() < 0.03, "{split}: median {med}");
    }
}

/// The measurement behind the fixture above on rendered frames, valid ones only (as real
/// ITOP's medians are): `cargo test --release -p tools --test integration world_bones:: -- --ignored
/// --nocapture`.
#[test]
#[ignore = "renders a few thousand frames; a measurement, not a check"]
fn measure_valid_frame_bone_medians() {
    for view in [View::Top, View::Side] {
        let n = 1500u64;
        let gen = Generator::new(SetSpec::new(view, Split::Train, n as usize, 1)).expect("gen");
        let frames = gen.batch(0..n).expect("frames");
        let mut valid: Vec<Vec<f32>> = vec![Vec::new(); 8];
        let mut all: Vec<Vec<f32>> = vec![Vec::new(); 8];
        let (mut st_valid, mut st_all) = (Vec::new(), Vec::new());
        for (i, f) in frames.iter().enumerate() {
            let j = f
                .real_world_coordinates
                .map(|p| Point3::new(p[0], p[1], p[2]));
            let st = gen.subject_of(i as u64).0.body.shape.stature;
            st_all.push(st);
            if f.is_valid {
                st_valid.push(st);
            }
            for (k, v) in bones(&j).iter().enumerate() {
                all[k].extend_from_slice(v);
                if f.is_valid {
                    valid[k].extend_from_slice(v);
                }
            }
        }
        println!(
            "{view:?} train, {n} frames, {} valid; median stature all {:.3} m, valid {:.3} m",
            st_valid.len(),
            median(&mut st_all),
            median(&mut st_valid)
        );
        for (k, (name, want)) in REAL.iter().enumerate() {
            println!(
                "  {name:<15} all {:>5.1}  valid {:>5.1}  real {:>5.1} cm",
                median(&mut all[k]) * 100.0,
                median(&mut valid[k]) * 100.0,
                want * 100.0
            );
        }
    }
}
