//! Renderer throughput: single-person 320x240 frames per second (the issue asks for at least
//! 500 on the 2-core build machine), plus the sensor model (rev 2, and rev 1, the default and
//! synthetic-v2's) and a whole labelled frame.
//!
//! Run with `cargo bench -p tools --bench render`.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tools::world::camera::{Camera, View};
use tools::world::generate_frame;
use tools::world::labels::ValidityRule;
use tools::world::render::render;
use tools::world::scene::{Scene, SceneConfig, SceneSpec};
use tools::world::sensor::{Sensor, SensorParams};

fn scenes(view: View, n: u64) -> Vec<(Scene, Camera)> {
    let cfg = SceneConfig {
        max_bystanders: 0,
        ..SceneConfig::new(view)
    };
    (0..n)
        .map(|i| {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + i);
            let spec = SceneSpec::random(&mut rng, &cfg).expect("scene");
            (spec.scene_at(0.0), spec.camera)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("render_320x240_single_person");
    g.throughput(Throughput::Elements(1));
    for view in [View::Side, View::Top] {
        let set = scenes(view, 64);
        let mut i = 0;
        g.bench_function(format!("{view:?}"), |b| {
            b.iter(|| {
                let (s, cam) = &set[i % set.len()];
                i += 1;
                render(s, cam).expect("render")
            })
        });
    }
    g.finish();

    let set = scenes(View::Side, 16);
    let clean: Vec<_> = set
        .iter()
        .map(|(s, cam)| render(s, cam).expect("render"))
        .collect();
    let sensor = Sensor::new(SensorParams::rev2());
    let mut g = c.benchmark_group("sensor_320x240");
    g.throughput(Throughput::Elements(1));
    for (name, s) in [
        ("ps1080_rev2", sensor.clone()),
        ("ps1080_rev1", Sensor::new(SensorParams::synthetic_v2())),
    ] {
        let mut i = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                let r = &clean[i as usize % clean.len()];
                i += 1;
                s.apply_with_reflectance(&r.intrinsics, &r.depth, Some(&r.reflectance), i)
                    .expect("sensor")
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("generate_frame_320x240");
    g.throughput(Throughput::Elements(1));
    let rule = ValidityRule::default();
    for view in [View::Side, View::Top] {
        let cfg = SceneConfig::new(view);
        let mut i = 0u64;
        g.bench_function(format!("{view:?}"), |b| {
            b.iter(|| {
                i += 1;
                generate_frame(&cfg, &sensor, &rule, 7, i).expect("frame")
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
