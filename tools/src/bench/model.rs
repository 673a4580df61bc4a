//! `tools bench model`: the pose model's cost per frame and in training.
//!
//! Inference: milliseconds per frame for the configured T iterations, batch 1, f32, for each
//! preset, on the threads rayon is given (`RAYON_NUM_THREADS`). Training: samples per second of
//! full steps (refinement, loss, backward, Adam) at batch 8. Inputs are synthetic-world frames.

use std::time::Instant;

use anyhow::Result;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use edge::image::IntegralImage;
use edge::model::config::{Config, JOINTS};
use edge::model::input::{glimpse_inputs, Pose};
use edge::model::loss::{loss, LossConfig};
use edge::model::ref_net::RefNet;
use edge::model::refine::{place_mean_pose, refine};

use crate::train::adam::{Adam, AdamParams};
use crate::train::init::seeded_var_builder;
use crate::train::sample::{mean_pose, TrainSample, WorldStream};
use crate::world::camera::View;
use crate::world::scene::SceneConfig;
use crate::world::sensor::{Sensor, SensorParams};

/// One measured row.
#[derive(Debug, Clone)]
pub struct ModelBench {
    /// Preset name.
    pub preset: String,
    /// Rayon threads.
    pub threads: usize,
    /// Median milliseconds per frame, T iterations, batch 1.
    pub infer_ms: f64,
    /// Of which: building glimpse inputs (CPU), per frame.
    pub input_ms: f64,
    /// Training samples per second (batch 8), if measured.
    pub train_sps: Option<f64>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Measures one preset with `reps` inference frames and `train_steps` training steps.
///
/// # Errors
/// Model or world errors.
pub fn bench_preset(cfg: &Config, reps: usize, train_steps: usize) -> Result<ModelBench> {
    let dev = Device::Cpu;
    let mut stream = WorldStream::new(
        SceneConfig::new(View::Top),
        Sensor::new(SensorParams::default()),
        99,
        0,
    );
    let samples: Vec<TrainSample> = stream.next_batch(8)?;
    let mean = mean_pose(&samples);
    let frames: Vec<IntegralImage> = samples
        .iter()
        .map(TrainSample::frame)
        .collect::<Result<_, _>>()
        .map_err(anyhow::Error::msg)?;
    let init: Vec<Pose> = samples
        .iter()
        .map(|s| place_mean_pose(&mean, s.centroid))
        .collect();
    let vars = VarMap::new();
    let net = RefNet::new(cfg, seeded_var_builder(&vars, 1, &dev))?;

    let mut infer = Vec::new();
    let mut input = Vec::new();
    for i in 0..reps.max(1) {
        let k = i % frames.len();
        let t = Instant::now();
        let r = refine(&net, &[&frames[k]], &init[k..=k], &dev)?;
        let _ = r.poses.last().map(|p| p.to_vec3::<f32>());
        infer.push(t.elapsed().as_secs_f64() * 1000.0);
        let t = Instant::now();
        for _ in 0..cfg.effective_iterations() {
            glimpse_inputs(cfg, &[&frames[k]], &init[k..=k], &dev)?;
        }
        input.push(t.elapsed().as_secs_f64() * 1000.0);
    }

    let train_sps = if train_steps > 0 {
        let mut opt = Adam::new(&vars, AdamParams::default())?;
        let refs: Vec<&IntegralImage> = frames.iter().collect();
        let gt = Tensor::from_vec(
            samples
                .iter()
                .flat_map(|s| s.joints.into_iter().flatten())
                .collect::<Vec<f32>>(),
            (samples.len(), JOINTS, 3),
            &dev,
        )?;
        let vis = Tensor::ones((samples.len(), JOINTS), candle_core::DType::F32, &dev)?;
        let t = Instant::now();
        for _ in 0..train_steps {
            let r = refine(&net, &refs, &init, &dev)?;
            let l = loss(&r, &gt, &vis, &LossConfig::default())?;
            opt.step(&l.total.backward()?, Some(10.0))?;
        }
        Some((train_steps * samples.len()) as f64 / t.elapsed().as_secs_f64())
    } else {
        None
    };
    Ok(ModelBench {
        preset: cfg.preset.clone(),
        threads: rayon::current_num_threads(),
        infer_ms: median(infer),
        input_ms: median(input),
        train_sps,
    })
}

/// Runs the benchmark for both presets at the current thread count and prints a table.
///
/// # Errors
/// As [`bench_preset`].
pub fn run(reps: usize, train_steps: usize, paper: bool) -> Result<()> {
    let mut rows = vec![bench_preset(&Config::edge(), reps, train_steps)?];
    if paper {
        rows.push(bench_preset(&Config::paper(), 2, 0)?);
    }
    println!("| preset | threads | ms/frame (T iterations) | of which glimpse inputs | train samples/s |");
    println!("|---|---|---|---|---|");
    for r in rows {
        println!(
            "| {} | {} | {:.1} | {:.1} | {} |",
            r.preset,
            r.threads,
            r.infer_ms,
            r.input_ms,
            r.train_sps
                .map_or_else(|| "-".to_string(), |s| format!("{s:.1}"))
        );
    }
    Ok(())
}
