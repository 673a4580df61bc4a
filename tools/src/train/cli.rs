//! `tools train`: command-line settings of a training run.

use std::path::PathBuf;

use anyhow::{Context, Result};
use edge::model::config::{Config, Feedback, InputKind};
use edge::model::loss::LossConfig;

use super::augment::Augment;
use super::run::{train, TrainSettings};

/// Train the REF model on the synthetic world.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Model preset: `edge` (default) or `paper`.
    #[arg(long, default_value = "edge")]
    pub preset: String,
    /// View: `top` (ceiling) or `side` (front).
    #[arg(long, default_value = "top")]
    pub view: String,
    /// Feedback ablation: direct, iterative or recurrent.
    #[arg(long, value_parser = ["direct", "iterative", "recurrent"])]
    pub feedback: Option<String>,
    /// Input ablation: glimpse or heatmap.
    #[arg(long, value_parser = ["glimpse", "heatmap"])]
    pub input: Option<String>,
    /// Turn the spatial transformer off (ablation).
    #[arg(long)]
    pub no_stn: bool,
    /// Refinement iterations T to train (default: the preset's, 10); the loss sums over them
    /// and the model is evaluated at its T.
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Samples per step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Optimiser steps.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Initial learning rate (the paper's 1e-5 is for GPU-sized batches and days of training).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Learning-rate decay factor per `--lr-decay-every` steps (the paper: 0.99 per 1000).
    #[arg(long, default_value_t = 0.9)]
    pub lr_decay: f64,
    /// Steps between learning-rate decays.
    #[arg(long, default_value_t = 1000)]
    pub lr_decay_every: u64,
    /// Seed of the initial weights.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seed of the synthetic training stream.
    #[arg(long, default_value_t = 1000)]
    pub data_seed: u64,
    /// Longest target step of the offset loss in metres (IEF's bound); 0 = unbounded.
    #[arg(long, default_value_t = 0.3)]
    pub max_step: f32,
    /// Weight of the visibility loss.
    #[arg(long, default_value_t = 0.1)]
    pub lambda_alpha: f64,
    /// Lower bound beta of the visibility gate, `beta + (1 - beta) alpha` (0: the paper's
    /// gate, occluded joints do not move); saved in the model's configuration.
    #[arg(long, default_value_t = 0.0)]
    pub gate_floor: f32,
    /// Weight of the offset loss of joints occluded in the ground truth (0: the paper's,
    /// visible joints only); for use with `--gate-floor`.
    #[arg(long, default_value_t = 0.0)]
    pub occluded_weight: f64,
    /// Global gradient-norm clip.
    #[arg(long, default_value_t = 10.0)]
    pub clip: f64,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: u64,
    /// Train from the ITOP-format files `ITOP_{view}_train_{depth_map,labels}.h5` in this
    /// directory (real ITOP or `gen-dataset` output) instead of the streaming synthetic world.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Turn augmentation off (default: mirror half the samples, rotate +-10 degrees about the
    /// optical axis, scale +-8 % along the rays).
    #[arg(long)]
    pub no_augment: bool,
    /// Learning-rate multiplier of the spatial transformer's localisation network.
    #[arg(long, default_value_t = 1.0)]
    pub loc_lr_scale: f64,
    /// Initialise from another run's `model.safetensors` (tensors of the same name and shape).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Output directory (resumed if it holds a checkpoint of the same settings).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `tools train`.
///
/// # Errors
/// Bad settings or training failures.
pub fn run(args: TrainArgs) -> Result<()> {
    let mut model = Config::preset(&args.preset)
        .with_context(|| format!("unknown preset {:?} (expected edge or paper)", args.preset))?;
    if let Some(f) = &args.feedback {
        model.feedback = match f.as_str() {
            "direct" => Feedback::Direct,
            "iterative" => Feedback::Iterative,
            _ => Feedback::Recurrent,
        };
    }
    if let Some(i) = &args.input {
        model.input = if i == "heatmap" {
            InputKind::Heatmap
        } else {
            InputKind::Glimpse
        };
    }
    if args.no_stn {
        model.spatial_transformer = false;
    }
    // `train` validates the whole configuration (0 iterations included).
    if let Some(t) = args.iterations {
        model.iterations = t;
    }
    model.gate_floor = args.gate_floor;
    let settings = TrainSettings {
        model,
        view: args.view.clone(),
        batch: args.batch,
        steps: args.steps,
        lr: args.lr,
        lr_decay: args.lr_decay,
        lr_decay_every: args.lr_decay_every,
        seed: args.seed,
        data_seed: args.data_seed,
        loss: LossConfig {
            lambda_alpha: args.lambda_alpha,
            lambda_delta: 1.0,
            max_step: (args.max_step > 0.0).then_some(args.max_step),
            occluded_weight: args.occluded_weight,
        },
        clip: args.clip,
        checkpoint_every: args.checkpoint_every,
        command: std::env::args().collect::<Vec<_>>().join(" "),
        data: args.data.clone(),
        augment: if args.no_augment {
            Augment::none()
        } else {
            Augment::default()
        },
        loc_lr_scale: args.loc_lr_scale,
        init: args.init.clone(),
    };
    let model = train(settings, &args.out)?;
    println!("weights: {}.safetensors / .json", model.display());
    Ok(())
}
