//! `tools bench edge`: the unit's path per frame, stage by stage, on the threads rayon is given
//! (`RAYON_NUM_THREADS=1` for the one-core goal): USB decode (PS1080 packets of a QVGA 11-bit
//! frame to millimetres), people finding, the pose model with T = 10 and T = 3 (as the units run
//! the shipped weights) for one person, and encoding + sealing the `Skeletons` frame. Inputs are synthetic-world ceiling frames sent
//! through the simulator's packetiser. Median of the repetitions.

use std::time::Instant;

use anyhow::Result;
use candle_core::Device;
use candle_nn::VarMap;
use edge::model::config::Config;
use edge::model::gguf::{self, Quant};
use edge::model::glimpse::DepthFrame;
use edge::model::ref_net::RefNet;
use edge::model::refine::{place_mean_pose, refine_for};
use edge::model::weights::ModelMeta;
use edge::people::background::BackgroundLearner;
use edge::people::{FinderConfig, PeopleFinder};
use edge::ps1080::{DepthFormat, DepthStreamParser, FrameLayout, Resolution};
use protocol::{Joints, Person, Sealer, Skeletons, UnitId, UnitKey, Uplink, VisibilityMask};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::train::init::seeded_var_builder;
use crate::train::sample::{mean_pose, WorldStream};
use crate::world::camera::View;
use crate::world::render::render;
use crate::world::scene::{SceneConfig, SceneSpec};
use crate::world::sensor::{Sensor, SensorParams};
use crate::xtion_sim::stream::DepthStream;
use crate::xtion_sim::{FaultConfig, SimConfig, SimStats};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn time_ms(f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64() * 1000.0
}

/// Runs the benchmark with `reps` frames and prints a Markdown table.
///
/// # Errors
/// World, model or protocol errors.
pub fn run(reps: usize) -> Result<()> {
    let reps = reps.max(3);
    // Quantised matmuls use candle's own pool (CANDLE_NUM_THREADS, default all cores): give it
    // rayon's count, as the edge binary does, so the rows compare like for like.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var(
            "CANDLE_NUM_THREADS",
            rayon::current_num_threads().to_string(),
        );
    }
    let cfg = SceneConfig::new(View::Top);
    let k = cfg.intrinsics;
    let sensor = Sensor::new(SensorParams::default());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let spec = SceneSpec::random(&mut rng, &cfg)?;
    let scene = spec.scene_at(0.0);
    let mut empty = scene.clone();
    empty.people.clear();
    let bg_depth = render(&empty, &spec.camera)?.depth;
    let mut learner = BackgroundLearner::new(k.width, k.height);
    for n in 0..10 {
        learner.add(&sensor.apply(&k, &bg_depth, 100 + n)?, k.width, k.height)?;
    }
    let finder = PeopleFinder::new(FinderConfig::ceiling(), learner.finish()?);
    let clean = render(&scene, &spec.camera)?.depth;
    let frames: Vec<Vec<f32>> = (0..reps as u64)
        .map(|i| sensor.apply(&k, &clean, i))
        .collect::<Result<_, _>>()?;
    let camera = k.model_camera();

    // USB decode: the simulator's packets of each frame, parsed and converted to millimetres.
    let sim = SimConfig::fast();
    let mut stream = DepthStream::new(
        &sim,
        DepthFormat::Packed11,
        Resolution::Qvga,
        30,
        Instant::now(),
    );
    let layout = FrameLayout {
        width: k.width,
        height: k.height,
        format: DepthFormat::Packed11,
        sof_padding: true,
    };
    let mut parser = DepthStreamParser::new(layout);
    let mut stats = SimStats::default();
    let mut decode = Vec::new();
    let mut mm = Vec::new();
    for f in &frames {
        stream.send_frame(&sim, f, &FaultConfig::default(), &mut rng, &mut stats);
        let bytes: Vec<u8> = stream.out.drain(..).collect();
        let mut out = Vec::new();
        decode.push(time_ms(|| {
            parser.push(&bytes, &mut out);
            if let Some(sf) = out.first() {
                stream.table.convert(&sf.shifts, &mut mm);
            }
        }));
    }

    let mut people_ms = Vec::new();
    let mut found = 0;
    for f in &frames {
        people_ms.push(time_ms(|| {
            found = finder
                .find(f, k.width, k.height, &camera)
                .map_or(0, |p| p.len());
        }));
    }

    let dev = Device::Cpu;
    let vars = VarMap::new();
    let net = RefNet::new(&Config::edge(), seeded_var_builder(&vars, 1, &dev))?;
    let mut ws = WorldStream::new(cfg.clone(), sensor.clone(), 3, 0);
    let mean = mean_pose(&ws.next_batch(32)?);
    let people = finder.find(&frames[0], k.width, k.height, &camera)?;
    let centroid = people.first().map_or([0.0, 0.0, 2.0], |p| p.centroid);
    // The same weights quantised: saved, converted to GGUF and loaded as the unit does.
    let dir = tempfile::tempdir()?;
    let base = dir.path().join("m");
    let meta = ModelMeta {
        config: Config::edge(),
        mean_pose: mean,
        view: "top".into(),
        command: "tools bench edge".into(),
    };
    edge::model::weights::save(&base, &vars, &meta)?;
    let mut nets = vec![("f32", net)];
    for (name, q) in [("Q8_0", Quant::Q8_0), ("Q4K", Quant::Q4K)] {
        let out = dir.path().join(format!("m-{name}.gguf"));
        gguf::quantize(&base, &out, q)?;
        nets.push((name, gguf::load(&out, &dev)?.1));
    }
    // T = 10 as trained, and T = 3 as the units run the shipped weights (deploy/unit.toml.example,
    // chosen on the validation set: docs/results.md).
    let mut model_rows = Vec::new();
    let mut last = [[0f32; 3]; 15];
    for iterations in [10, 3] {
        for (name, net) in &nets {
            let mut model_ms = Vec::new();
            for f in &frames {
                let df =
                    DepthFrame::new(f, k.width, k.height, camera).map_err(anyhow::Error::msg)?;
                let init = place_mean_pose(&mean, centroid);
                let t = Instant::now();
                let r = refine_for(net, &[&df], &[init], &dev, iterations)?;
                let p: Vec<Vec<Vec<f32>>> = r.poses[r.poses.len() - 1].to_vec3()?;
                model_ms.push(t.elapsed().as_secs_f64() * 1000.0);
                for (o, j) in last.iter_mut().zip(&p[0]) {
                    o.copy_from_slice(j);
                }
            }
            model_rows.push((iterations, *name, median(model_ms)));
        }
    }

    let key = UnitKey::from_hex(&"11".repeat(32)).ok_or_else(|| anyhow::anyhow!("key"))?;
    let mut sealer = Sealer::<Uplink>::new(key, UnitId(1), 1);
    let mut seal_ms = Vec::new();
    let mut bytes = 0;
    for i in 0..reps.max(100) {
        seal_ms.push(time_ms(|| {
            let mut people = heapless::Vec::new();
            let _ = people.push(Person {
                index: 0,
                joints: Joints::from_metres(&last),
                visible: VisibilityMask::ALL,
                confidence: [200; 15],
                score: 255,
            });
            let msg = Uplink::Skeletons(Skeletons {
                capture_us: i as u64,
                latency_us: 0,
                people,
            });
            bytes = sealer.seal_to_vec(&msg).map_or(0, |v| v.len());
        }));
    }

    let (decode, people, seal) = (median(decode), median(people_ms), median(seal_ms));
    let threads = rayon::current_num_threads();
    println!("edge path per frame, {threads} thread(s), median of {reps} frames ({found} people found, {bytes}-byte frame):");
    println!("| stage | ms/frame |\n|---|---:|");
    println!("| USB decode (QVGA 11-bit packets -> mm) | {decode:.2} |");
    println!("| people finding | {people:.2} |");
    for (t, name, ms) in &model_rows {
        println!("| pose model, T = {t}, one person, dense+LSTM {name} | {ms:.2} |");
    }
    println!("| encode + seal Skeletons | {seal:.3} |");
    for (t, name, ms) in &model_rows {
        let f32_ms = model_rows
            .iter()
            .find(|r| r.0 == *t)
            .map_or(f64::NAN, |r| r.2);
        let total = decode + people + ms + seal;
        println!(
            "| **total, T = {t}, {name}** | **{total:.2}** ({:.0} % of the 33.3 ms frame period; model {:.2}x of f32 at T = {t}) |",
            100.0 * total / 33.333,
            ms / f32_ms
        );
    }
    Ok(())
}
