//! The training loop: world stream -> refinement -> multi-task loss -> Adam, with a CSV log,
//! checkpoints every N steps and exact resume.
//!
//! Files in the output directory:
//! - `model.safetensors` + `model.json`: the latest weights and their description (what
//!   `edge` loads);
//! - `optimizer.safetensors`, `state.json`: what a resume needs besides the weights;
//! - `log.csv`: one row per logged step.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use edge::image::IntegralImage;
use edge::model::config::{Config, JOINTS};
use edge::model::input::Pose;
use edge::model::loss::{loss, LossConfig};
use edge::model::ref_net::RefNet;
use edge::model::refine::{place_mean_pose, refine};
use edge::model::weights::ModelMeta;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use super::adam::{Adam, AdamParams};
use super::augment::Augment;
use super::files::ItopStream;
use super::init::seeded_var_builder;
use super::sample::{mean_pose, TrainSample, WorldStream};
use crate::world::camera::View;
use crate::world::scene::SceneConfig;
use crate::world::sensor::{Sensor, SensorParams};

/// Everything that defines a run (saved in `state.json`, checked on resume).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Network configuration.
    pub model: Config,
    /// `top` or `side`.
    pub view: String,
    /// Samples per step.
    pub batch: usize,
    /// Total optimiser steps.
    pub steps: u64,
    /// Initial learning rate.
    pub lr: f64,
    /// Learning-rate decay factor...
    pub lr_decay: f64,
    /// ...applied every this many steps.
    pub lr_decay_every: u64,
    /// Seed of the initial weights.
    pub seed: u64,
    /// Seed of the synthetic training set.
    pub data_seed: u64,
    /// Loss weights and step bound.
    pub loss: LossConfig,
    /// Global gradient-norm clip.
    pub clip: f64,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
    /// The command line, recorded in the model description.
    pub command: String,
    /// Train from the ITOP-format set `ITOP_{view}_train_*` in this directory instead of the
    /// streaming synthetic world.
    #[serde(default)]
    pub data: Option<PathBuf>,
    /// Augmentation (runs from before augmentation existed resume with none).
    #[serde(default = "Augment::none")]
    pub augment: Augment,
    /// Learning-rate multiplier of the localisation network (`loc.*`). Adam's normalised
    /// steps move every weight of theta's dense layer by about `lr` per step, which at the
    /// trunk's rate scrambles the transform before the trunk has learnt anything; spatial
    /// transformers are usually trained with a smaller rate for this part.
    #[serde(default = "one")]
    pub loc_lr_scale: f64,
    /// Start from these weights (a `model.safetensors` of another run, e.g. a cheaper
    /// ablation): every tensor with the same name and shape is copied, the rest keep their
    /// seeded initialisation.
    #[serde(default)]
    pub init: Option<PathBuf>,
}

fn one() -> f64 {
    1.0
}

/// Where training samples come from.
enum Source {
    World(Box<WorldStream>),
    Files(Box<ItopStream>),
}

impl Source {
    fn open(settings: &TrainSettings, view: View, start: u64, seed: u64) -> Result<Source> {
        Ok(match &settings.data {
            Some(dir) => Source::Files(Box::new(ItopStream::open(dir, view, seed, start)?)),
            None => Source::World(Box::new(WorldStream::new(
                SceneConfig::new(view),
                Sensor::new(SensorParams::default()),
                seed,
                start,
            ))),
        })
    }

    fn next_batch(&mut self, n: usize) -> Result<Vec<TrainSample>> {
        match self {
            Source::World(w) => Ok(w.next_batch(n)?),
            Source::Files(f) => f.next_batch(n),
        }
    }

    fn position(&self) -> u64 {
        match self {
            Source::World(w) => w.next_index,
            Source::Files(f) => f.next_index,
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct RunState {
    settings: TrainSettings,
    step: u64,
    next_index: u64,
    mean_pose: Pose,
}

fn view_of(name: &str) -> Result<View> {
    match name {
        "top" => Ok(View::Top),
        "side" => Ok(View::Side),
        v => bail!("unknown view {v:?} (expected top or side)"),
    }
}

/// Writes `bytes` to `path` atomically (temporary file + rename), so a crash mid-write never
/// leaves a truncated checkpoint.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}

fn save_checkpoint(dir: &Path, vars: &VarMap, opt: &Adam, state: &RunState) -> Result<()> {
    let tmp = dir.join("model.safetensors.tmp");
    vars.save(&tmp)?;
    std::fs::rename(&tmp, dir.join("model.safetensors"))?;
    let tmp = dir.join("optimizer.safetensors.tmp");
    opt.save(&tmp)?;
    std::fs::rename(&tmp, dir.join("optimizer.safetensors"))?;
    let meta = ModelMeta {
        config: state.settings.model.clone(),
        mean_pose: state.mean_pose,
        view: state.settings.view.clone(),
        command: format!("{} (step {})", state.settings.command, state.step),
    };
    write_atomic(&dir.join("model.json"), &serde_json::to_vec_pretty(&meta)?)?;
    write_atomic(&dir.join("state.json"), &serde_json::to_vec_pretty(state)?)
}

/// Copies every tensor of `path` whose name and shape match a variable of `vars`. Returns the
/// number copied and the names of the variables left as they were.
fn warm_start(vars: &VarMap, path: &Path) -> Result<(usize, Vec<String>)> {
    let saved = candle_core::safetensors::load(path, &Device::Cpu)
        .with_context(|| format!("reading initial weights {}", path.display()))?;
    let data = vars
        .data()
        .lock()
        .map_err(|_| anyhow::anyhow!("var map lock poisoned"))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let (mut copied, mut fresh) = (0, Vec::new());
    for name in names {
        match saved.get(name.as_str()) {
            Some(t) if t.dims() == data[name].dims() => {
                data[name].set(t)?;
                copied += 1;
            }
            _ => fresh.push(name.clone()),
        }
    }
    if copied == 0 {
        bail!(
            "{}: no tensor matches this model by name and shape",
            path.display()
        );
    }
    Ok((copied, fresh))
}

fn poses_tensor(p: impl Iterator<Item = Pose>, n: usize, dev: &Device) -> Result<Tensor> {
    let flat: Vec<f32> = p.flat_map(|q| q.into_iter().flatten()).collect();
    Ok(Tensor::from_vec(flat, (n, JOINTS, 3), dev)?)
}

/// Trains (or resumes, if `out` holds a checkpoint of the same settings).
///
/// # Errors
/// Bad settings, I/O, or a checkpoint of different settings.
pub fn train(settings: TrainSettings, out: &Path) -> Result<PathBuf> {
    settings.model.validate().map_err(anyhow::Error::msg)?;
    let w = settings.loss.occluded_weight;
    if !(w.is_finite() && w >= 0.0) {
        bail!("occluded_weight must be a finite number of at least 0, got {w}");
    }
    let view = view_of(&settings.view)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let dev = Device::Cpu;
    let vars = VarMap::new();
    let net = RefNet::new(
        &settings.model,
        seeded_var_builder(&vars, settings.seed, &dev),
    )?;
    let mut opt = Adam::with_scales(
        &vars,
        AdamParams {
            lr: settings.lr,
            ..Default::default()
        },
        &[("loc.", settings.loc_lr_scale)],
    )?;

    let state_path = out.join("state.json");
    let mut state = if state_path.exists() {
        let s: RunState = serde_json::from_slice(&std::fs::read(&state_path)?)
            .with_context(|| format!("reading {}", state_path.display()))?;
        let mut theirs = s.settings.clone();
        theirs.steps = settings.steps;
        theirs.command.clone_from(&settings.command);
        if theirs != settings {
            bail!(
                "{} holds a run with other settings; use another --out or the same settings",
                out.display()
            );
        }
        vars.clone().load(out.join("model.safetensors"))?;
        opt.load(&out.join("optimizer.safetensors"))?;
        println!(
            "resuming at step {} (stream index {})",
            s.step, s.next_index
        );
        RunState {
            settings: settings.clone(),
            ..s
        }
    } else {
        if let Some(init) = &settings.init {
            let (copied, fresh) = warm_start(&vars, init)?;
            println!(
                "initialised {copied} tensors from {}; {} fresh: {}",
                init.display(),
                fresh.len(),
                fresh.join(", ")
            );
        }
        // The mean pose from a stream disjoint from the training frames' start (for files:
        // another shuffle of the same frames).
        let mut probe = Source::open(&settings, view, 1 << 40, settings.data_seed ^ 1)?;
        let probe_samples = probe.next_batch(512)?;
        RunState {
            settings: settings.clone(),
            step: 0,
            next_index: 0,
            mean_pose: mean_pose(&probe_samples),
        }
    };
    let mut stream = Source::open(&settings, view, state.next_index, settings.data_seed)?;
    let log_path = out.join("log.csv");
    let new_log = !log_path.exists();
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    if new_log {
        writeln!(
            log,
            "step,loss,visibility_loss,offset_loss,lr,grad_norm,samples_per_s,mean_error_cm,first_error_cm"
        )?;
    }
    let started = Instant::now();
    let first_step = state.step;
    let bar = ProgressBar::new(settings.steps).with_position(state.step);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps, eta {eta} | {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    while state.step < settings.steps {
        let t0 = Instant::now();
        let lr = settings.lr
            * settings
                .lr_decay
                .powf((state.step / settings.lr_decay_every.max(1)) as f64);
        opt.set_learning_rate(lr);
        let base = stream.position();
        let mut batch: Vec<TrainSample> = stream.next_batch(settings.batch)?;
        if !settings.augment.is_none() {
            for (i, s) in batch.iter_mut().enumerate() {
                *s = settings
                    .augment
                    .draw(settings.data_seed, base + i as u64)
                    .apply(s);
            }
        }
        let frames: Vec<IntegralImage> = batch
            .iter()
            .map(TrainSample::frame)
            .collect::<Result<_, _>>()
            .map_err(anyhow::Error::msg)?;
        let frame_refs: Vec<&IntegralImage> = frames.iter().collect();
        let init: Vec<Pose> = batch
            .iter()
            .map(|s| place_mean_pose(&state.mean_pose, s.centroid))
            .collect();
        let n = batch.len();
        let gt = poses_tensor(batch.iter().map(|s| s.joints), n, &dev)?;
        let vis: Vec<f32> = batch
            .iter()
            .flat_map(|s| s.visible.map(|v| if v { 1.0 } else { 0.0 }))
            .collect();
        let visible = Tensor::from_vec(vis, (n, JOINTS), &dev)?;
        let r = refine(&net, &frame_refs, &init, &dev)?;
        let l = loss(&r, &gt, &visible, &settings.loss)?;
        let grads = l.total.backward()?;
        let norm = match opt.step(&grads, Some(settings.clip)) {
            Ok(n) => n,
            Err(e) => {
                eprintln!("step {}: {e}", state.step);
                f64::NAN
            }
        };
        state.step += 1;
        state.next_index = stream.position();
        let err = |t: &Tensor| -> Result<f32> {
            Ok((t - &gt)?
                .sqr()?
                .sum(2)?
                .sqrt()?
                .mean_all()?
                .to_dtype(DType::F32)?
                .to_scalar::<f32>()?)
        };
        let (first, last) = (
            err(&r.poses[0])?,
            err(r.poses.last().unwrap_or(&r.poses[0]))?,
        );
        let sps = n as f64 / t0.elapsed().as_secs_f64();
        writeln!(
            log,
            "{},{:.5},{:.5},{:.5},{:.3e},{:.4},{:.2},{:.2},{:.2}",
            state.step,
            l.total.to_scalar::<f32>()?,
            l.visibility,
            l.offsets,
            lr,
            norm,
            sps,
            last * 100.0,
            first * 100.0
        )?;
        let done = (state.step - first_step) as f64;
        let rate = done * settings.batch as f64 / started.elapsed().as_secs_f64();
        let line = format!(
            "loss {:.4}, error {:.1} cm (start {:.1} cm), lr {:.2e}, {:.1} samples/s",
            l.total.to_scalar::<f32>()?,
            last * 100.0,
            first * 100.0,
            lr,
            rate
        );
        if bar.is_hidden() {
            // Not a terminal (a background run): a plain line every 10 steps.
            if state.step % 10 == 0 || state.step == settings.steps {
                println!(
                    "step {}/{}: {line}, {:.0} s elapsed",
                    state.step,
                    settings.steps,
                    started.elapsed().as_secs_f64()
                );
            }
        } else {
            bar.set_position(state.step);
            bar.set_message(line);
        }
        if state.step % settings.checkpoint_every.max(1) == 0 || state.step == settings.steps {
            log.flush()?;
            save_checkpoint(out, &vars, &opt, &state)?;
        }
    }
    bar.finish();
    Ok(out.join("model"))
}
