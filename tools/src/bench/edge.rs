//! `tools bench edge`: the unit's path per frame, stage by stage, on the threads rayon is given
//! (`RAYON_NUM_THREADS=1` for the one-core goal): USB decode (PS1080 packets of a QVGA 11-bit
//! frame to millimetres), people finding, the pose model with T = 10 and T = 3 (as the units run
//! the shipped weights) for one person, and encoding + sealing the `Skeletons` frame. Inputs are synthetic-world ceiling frames sent
//! through the simulator's packetiser. Median of the repetitions. Then the pixel unpacker
//! against C ([`super::unpack`]), and with `--against BIN` every stage as a ratio to an earlier
//! build run first in the same command.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::Device;
use candle_nn::VarMap;
use edge::image::{DepthImage, IntegralImage};
use edge::model::config::Config;
use edge::model::engine::Scratch;
use edge::model::gguf::{self, Quant};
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

/// Runs the benchmark with `reps` frames and prints Markdown tables; with `against` (an
/// earlier build's `tools` binary), runs that build's `bench edge` first and prints each stage's
/// ratio to it.
///
/// # Errors
/// World, model or protocol errors.
pub fn run(reps: usize, against: Option<&Path>, write_recording: Option<&Path>) -> Result<()> {
    let reps = reps.max(3);
    // The earlier build runs first, alone, with the same repetitions and environment.
    let before = against
        .map(|bin| earlier_build(bin, reps).map(|rows| (bin, rows)))
        .transpose()?;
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
    let empty_frames: Vec<Vec<f32>> = (0..EMPTY_FRAMES)
        .map(|n| sensor.apply(&k, &bg_depth, 100 + n))
        .collect::<Result<_, _>>()?;
    let mut learner = BackgroundLearner::new(k.width, k.height);
    for f in &empty_frames {
        learner.add(f, k.width, k.height)?;
    }
    let finder = PeopleFinder::new(FinderConfig::ceiling(), learner.finish()?);
    let clean = render(&scene, &spec.camera)?.depth;
    let camera = k.pinhole;
    let frames: Vec<DepthImage> = (0..reps as u64)
        .map(|i| -> Result<DepthImage> {
            Ok(DepthImage::new(
                sensor.apply(&k, &clean, i)?,
                k.width,
                k.height,
                camera,
            )?)
        })
        .collect::<Result<_>>()?;
    if let Some(path) = write_recording {
        let all = empty_frames
            .iter()
            .map(Vec::as_slice)
            .chain(frames.iter().map(DepthImage::metres));
        write_frames(path, k.width, k.height, camera, all)?;
        println!(
            "wrote {} ({EMPTY_FRAMES} empty frames, then {reps} with people)",
            path.display()
        );
        return Ok(());
    }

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
        stream.send_frame(
            &sim,
            f.metres(),
            &FaultConfig::default(),
            &mut rng,
            &mut stats,
        );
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
            found = finder.find(f).map_or(0, |p| p.len());
        }));
    }

    let dev = Device::Cpu;
    let vars = VarMap::new();
    let net = RefNet::new(&Config::edge(), seeded_var_builder(&vars, 1, &dev))?;
    let mut ws = WorldStream::new(cfg.clone(), sensor.clone(), 3, 0);
    let mean = mean_pose(&ws.next_batch(32)?);
    let people = finder.find(&frames[0])?;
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
    // chosen on the validation set: docs/results.md). Each network twice: through candle (as
    // training and evaluation run it) and on the unit's engine (what `Estimator` runs).
    let engines = nets
        .iter()
        .map(|(name, net)| Ok((*name, net.engine()?)))
        .collect::<Result<Vec<_>>>()?;
    let mut scratch = Scratch::default();
    let init = place_mean_pose(&mean, centroid);
    let mut model_rows = Vec::new();
    let mut engine_rows = Vec::new();
    let mut last = [[0f32; 3]; 15];
    for iterations in [10, 3] {
        for (name, net) in &nets {
            let mut model_ms = Vec::new();
            for f in &frames {
                let df = IntegralImage::of(f);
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
        for (name, engine) in &engines {
            for people in [1, 4] {
                let mut ms = Vec::new();
                for f in &frames {
                    let df = IntegralImage::of(f);
                    let t = Instant::now();
                    let r = engine.refine(&df, &vec![init; people], iterations, &mut scratch)?;
                    ms.push(t.elapsed().as_secs_f64() * 1000.0);
                    last = r[0].joints;
                }
                engine_rows.push((iterations, *name, people, median(ms)));
            }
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

    let (decode, people_ms, seal) = (median(decode), median(people_ms), median(seal_ms));
    let threads = rayon::current_num_threads();
    // (stage, ms, note): the stage names are what `--against` matches an earlier build's rows by.
    let mut rows: Vec<(String, f64, String)> = vec![
        (
            "USB decode (QVGA 11-bit packets -> mm)".into(),
            decode,
            String::new(),
        ),
        ("people finding".into(), people_ms, String::new()),
    ];
    for (t, name, ms) in &model_rows {
        rows.push((
            format!("pose model, T = {t}, one person, dense+LSTM {name}"),
            *ms,
            "candle network (training, evaluation)".into(),
        ));
    }
    for (t, name, people, ms) in &engine_rows {
        let candle = model_rows
            .iter()
            .find(|r| r.0 == *t && r.1 == *name)
            .map_or(f64::NAN, |r| r.2);
        let note = if *people == 1 {
            format!("{:.2}x of the candle network's time", ms / candle)
        } else {
            format!("{:.2} ms per person", ms / *people as f64)
        };
        rows.push((
            format!("pose model on the unit's engine, T = {t}, {people} person(s), {name} weights"),
            *ms,
            note,
        ));
    }
    rows.push(("encode + seal Skeletons".into(), seal, String::new()));
    // The unit's path: the engine. Quantised weights run dequantised on it (f32 products).
    for (t, name, people, ms) in &engine_rows {
        let f32_ms = engine_rows
            .iter()
            .find(|r| r.0 == *t && r.2 == *people && r.1 == "f32")
            .map_or(f64::NAN, |r| r.3);
        let total = decode + people_ms + ms + seal;
        let who = if *people == 1 {
            String::new()
        } else {
            format!(", {people} people")
        };
        rows.push((
            format!("total, T = {t}, {name}{who}"),
            total,
            format!(
                "{:.0} % of the 33.3 ms frame period; model {:.2}x of f32 at T = {t}",
                100.0 * total / 33.333,
                ms / f32_ms
            ),
        ));
    }
    println!("edge path per frame, {threads} thread(s), median of {reps} frames ({found} people found, {bytes}-byte frame):");
    println!("| stage | ms/frame | |\n|---|---:|---|");
    for (stage, ms, note) in &rows {
        if stage.starts_with("total") {
            println!("| **{stage}** | **{ms:.3}** | {note} |");
        } else {
            println!("| {stage} | {ms:.3} | {note} |");
        }
    }

    let rounds = (reps * 10).max(50);
    let unpack = super::unpack::measure(rounds)?;
    super::unpack::print(&unpack, rounds);

    // The unit binary itself, as it runs: the shipped model at the shipped T, and the paper's
    // T = 10 on a model of the same size.
    match super::unit_rss::sibling_unit() {
        Some(unit) => {
            let rec_dir = tempfile::tempdir()?;
            let rec = rec_dir.path().join("frames.cpdepth");
            let all = empty_frames
                .iter()
                .map(Vec::as_slice)
                .chain(frames.iter().map(DepthImage::metres));
            write_frames(&rec, k.width, k.height, camera, all)?;
            println!("\nthe unit's resident set ({}, replaying these frames at 30 fps, one thread, 6 s):", unit.display());
            println!("| model | T | VmRSS while running, MB | peak (VmHWM), MB | datagrams sent |\n|---|---:|---:|---:|---:|");
            for (model, t) in [("models/edge-top-q8_0.gguf", 3), ("models/ablation/top-ref-7050", 10)] {
                match super::unit_rss::measure(&unit, &rec, Path::new(model), t, 6.0) {
                    Ok(r) => println!(
                        "| {model} | {t} | {:.1} | {:.1} | {} |",
                        r.steady_kib as f64 / 1024.0,
                        r.peak_kib as f64 / 1024.0,
                        r.datagrams
                    ),
                    Err(e) => println!("| {model} | {t} | not measured: {e:#} | | |"),
                }
            }
        }
        None => println!("\nthe unit's resident set: not measured (no unit binary `edge` beside this `tools`: cargo build --release -p edge)"),
    }

    if let Some((bin, before)) = before {
        println!("\nagainst {} (run first, same command):", bin.display());
        println!("| stage | before ms | now ms | now / before |\n|---|---:|---:|---:|");
        for (stage, ms, _) in &rows {
            if let Some(b) = before.get(stage) {
                println!("| {stage} | {b:.3} | {ms:.3} | {:.2} |", ms / b);
            } else {
                println!("| {stage} | - | {ms:.3} | - |");
            }
        }
    }
    Ok(())
}

/// Frames of the empty room the background is learned from.
pub const EMPTY_FRAMES: u64 = 10;

/// Writes millimetre frames as a unit recording (`.cpdepth`).
fn write_frames<'a>(
    path: &Path,
    width: usize,
    height: usize,
    camera: edge::image::Camera,
    frames: impl Iterator<Item = &'a [f32]>,
) -> Result<()> {
    use edge::source::recording::{RecordingHeader, RecordingWriter};
    let header = RecordingHeader {
        width,
        height,
        camera,
    };
    let mut w = RecordingWriter::create(path, header)?;
    let now = Instant::now();
    for (i, f) in frames.enumerate() {
        let frame = edge::source::DepthFrame {
            width,
            height,
            depth_mm: f
                .iter()
                .map(|&z| (z * 1000.0).round().clamp(0.0, 65535.0) as u16)
                .collect(),
            camera,
            device_time_us: i as u64 * 33_333,
            received: now,
            frame_number: i as u64,
        };
        w.write_frame(&frame)?;
    }
    w.finish()?;
    Ok(())
}

/// Runs `bin bench edge --reps N` and reads its stage rows (`| stage | ms | ...`, bold or not).
fn earlier_build(bin: &Path, reps: usize) -> Result<HashMap<String, f64>> {
    let out = Command::new(bin)
        .args(["bench", "edge", "--reps", &reps.to_string()])
        .output()
        .with_context(|| format!("running {} bench edge", bin.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "{} bench edge failed: {}",
        bin.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = stage_rows(&String::from_utf8_lossy(&out.stdout));
    anyhow::ensure!(
        !rows.is_empty(),
        "{} bench edge printed no stage rows",
        bin.display()
    );
    Ok(rows)
}

/// The first table's rows: stage name -> milliseconds.
fn stage_rows(text: &str) -> HashMap<String, f64> {
    let mut rows = HashMap::new();
    for line in text.lines() {
        if line.is_empty() && !rows.is_empty() {
            break;
        }
        let cells: Vec<&str> = line
            .split('|')
            .map(|c| c.trim().trim_matches('*'))
            .collect();
        if cells.len() < 3 {
            continue;
        }
        let ms = cells[2]
            .split_whitespace()
            .next()
            .and_then(|v| v.trim_matches('*').parse::<f64>().ok());
        if let Some(ms) = ms {
            rows.insert(cells[1].trim().to_string(), ms);
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::stage_rows;

    #[test]
    fn an_earlier_builds_table_is_read_by_stage() {
        let text = "edge path per frame, 1 thread(s):\n| stage | ms/frame |\n|---|---:|\n\
            | USB decode (QVGA 11-bit packets -> mm) | 0.25 |\n\
            | **total, T = 3, f32** | **19.70** (59 % of the 33.3 ms frame period) |\n\n\
            | later table | 3.0 |\n";
        let rows = stage_rows(text);
        assert_eq!(rows.len(), 2);
        assert_eq!(rows["USB decode (QVGA 11-bit packets -> mm)"], 0.25);
        assert_eq!(rows["total, T = 3, f32"], 19.70);
    }
}
