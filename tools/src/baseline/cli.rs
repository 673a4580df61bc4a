//! `tools baseline train` and `tools baseline eval`.
//!
//! Training reads the valid frames of an ITOP-format set and writes one model file (`.rtw` or
//! `.rf`, see `docs/baselines.md`). Evaluation scores a model with the same protocol and
//! outputs as `tools eval` (`crate::eval`): in `--out`, `results.md` (the Table 1 layout, this
//! model next to the mean-pose baseline and the paper's figures for the method), `results.json`
//! (iteration 0 = the mean pose at the person's centroid, iteration 1 = the method),
//! `predictions.npy` (N, 15, 3) metres with `predictions_ids.txt`, `pckh.png` and
//! `precision_vs_threshold.png`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use edge::baseline::rtw::{RtwModel, WalkParams};
use edge::model::config::JOINTS;
use edge::model::input::Pose;
use rayon::prelude::*;

use super::forest::{self, ForestModel, ForestTrainParams};
use super::rtw::{self as rtw_train, RtwTrainParams};
use super::{load_frames, place, BaselineFrame};
use crate::dataset::Split;
use crate::eval::metric::{markdown_table, PartScores};
use crate::eval::run::{score, write_curve_plots, EvalReport};
use crate::world::camera::View;

/// `tools baseline ...`.
#[derive(Debug, Clone, Subcommand)]
pub enum BaselineCommand {
    /// Train RTW or the Shotton forest on an ITOP-format set.
    Train(TrainArgs),
    /// Score a trained baseline on an ITOP-format set (ITOP protocol, like `tools eval`).
    Eval(EvalArgs),
}

/// Which baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Method {
    /// Random Tree Walk (Jung et al. 2015).
    Rtw,
    /// Shotton et al. 2011 per-pixel forest + mean shift.
    Rf,
}

/// Camera view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ViewArg {
    /// Ceiling view.
    Top,
    /// Front view.
    Side,
}

impl From<ViewArg> for View {
    fn from(v: ViewArg) -> Self {
        match v {
            ViewArg::Top => View::Top,
            ViewArg::Side => View::Side,
        }
    }
}

/// `tools baseline train`.
#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// `rtw` or `rf`.
    #[arg(long, value_enum)]
    pub method: Method,
    /// Directory holding `ITOP_{view}_train_{depth_map,labels}.h5`.
    #[arg(long)]
    pub data: PathBuf,
    /// View.
    #[arg(long, value_enum)]
    pub view: ViewArg,
    /// Output model file.
    #[arg(long)]
    pub out: PathBuf,
    /// Use only the first N valid frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// Seed (same seed, same data: bit-identical model).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// RF: number of trees [default: 3].
    #[arg(long)]
    pub trees: Option<usize>,
    /// Candidate features per node [default: RTW 500, RF 2000].
    #[arg(long)]
    pub candidates: Option<usize>,
    /// Thresholds tried per feature [default: 20].
    #[arg(long)]
    pub thresholds: Option<usize>,
    /// Fewest samples per leaf [default: RTW 400, RF 1].
    #[arg(long)]
    pub min_leaf: Option<usize>,
    /// Depth limit [default: RTW 64 (a guard only), RF 20].
    #[arg(long)]
    pub max_depth: Option<usize>,
    /// Most samples a node's split search looks at [default: 4000].
    #[arg(long)]
    pub max_node_samples: Option<usize>,
    /// RTW: samples per joint per frame [default: 500]; RF: pixels per part per frame
    /// [default: 200].
    #[arg(long)]
    pub samples: Option<usize>,
    /// RTW: directions per leaf (k-means K) [default: 20].
    #[arg(long)]
    pub clusters: Option<usize>,
    /// RTW: depth offset of training samples from the joint, metres [default: 0.3].
    #[arg(long)]
    pub offset_depth: Option<f32>,
    /// RTW: walk steps stored with the model [default: 300].
    #[arg(long)]
    pub steps: Option<u32>,
    /// RTW: walk step length, metres [default: 0.03].
    #[arg(long)]
    pub step: Option<f32>,
}

/// `tools baseline eval`.
#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// `rtw` or `rf`.
    #[arg(long, value_enum)]
    pub method: Method,
    /// Model file from `tools baseline train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Directory holding `ITOP_{view}_{split}_{depth_map,labels}.h5`.
    #[arg(long)]
    pub data: PathBuf,
    /// View of the test set.
    #[arg(long, value_enum)]
    pub view: ViewArg,
    /// Split to score (`test` or `train`).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Score only the first N valid frames.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Distance threshold of the table, metres.
    #[arg(long, default_value_t = 0.10)]
    pub threshold: f32,
    /// RTW: walk steps (default: the model's).
    #[arg(long)]
    pub steps: Option<u32>,
    /// RTW: walk step length, metres (default: the model's).
    #[arg(long)]
    pub step: Option<f32>,
    /// RF: always derive the neck (shoulder midpoint) and torso (midpoint of neck and hip
    /// centre) from the other proposals, as ITOP defines them.
    #[arg(long)]
    pub derive_midpoints: bool,
}

/// Runs a `tools baseline` command and prints its summary.
///
/// # Errors
/// Bad arguments, unreadable data or models, unwritable outputs.
pub fn run(cmd: BaselineCommand) -> Result<()> {
    match cmd {
        BaselineCommand::Train(a) => {
            let r = train(&a)?;
            println!(
                "{}: {} trained on {} frames in {:.1} s ({} nodes); {} bytes",
                a.out.display(),
                r.method,
                r.frames,
                r.seconds,
                r.nodes,
                r.bytes
            );
            Ok(())
        }
        BaselineCommand::Eval(a) => {
            let r = evaluate(&a)?;
            println!(
                "{} frames: Full Body {:.1} mAP at {:.0} cm (mean pose {:.1}), mean error {:.1} cm, \
                 {:.2} ms/frame; outputs in {}",
                r.frames,
                r.rows[11],
                r.threshold * 100.0,
                r.map_per_iteration.first().copied().unwrap_or(f64::NAN),
                r.error_per_iteration.last().copied().unwrap_or(f64::NAN) * 100.0,
                1000.0 * r.seconds / r.frames.max(1) as f64,
                a.out.display()
            );
            Ok(())
        }
    }
}

/// What training did.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// `RTW` or `RF`.
    pub method: &'static str,
    /// Frames used.
    pub frames: usize,
    /// Wall time of training (not loading), seconds.
    pub seconds: f64,
    /// Tree nodes in all.
    pub nodes: usize,
    /// File size.
    pub bytes: u64,
}

/// The RTW settings of `a` over the defaults.
pub fn rtw_params(a: &TrainArgs) -> RtwTrainParams {
    let mut p = RtwTrainParams {
        seed: a.seed,
        ..RtwTrainParams::default()
    };
    let t = &mut p.tree;
    t.candidates = a.candidates.unwrap_or(t.candidates);
    t.thresholds = a.thresholds.unwrap_or(t.thresholds);
    t.min_leaf = a.min_leaf.unwrap_or(t.min_leaf);
    t.max_depth = a.max_depth.unwrap_or(t.max_depth);
    t.max_node_samples = a.max_node_samples.unwrap_or(t.max_node_samples);
    p.samples_per_joint = a.samples.unwrap_or(p.samples_per_joint);
    p.clusters = a.clusters.unwrap_or(p.clusters);
    p.offset_depth = a.offset_depth.unwrap_or(p.offset_depth);
    p.walk.steps = a.steps.unwrap_or(p.walk.steps);
    p.walk.step = a.step.unwrap_or(p.walk.step);
    p
}

/// The forest settings of `a` over the defaults.
pub fn rf_params(a: &TrainArgs) -> ForestTrainParams {
    let mut p = ForestTrainParams {
        seed: a.seed,
        ..ForestTrainParams::default()
    };
    p.trees = a.trees.unwrap_or(p.trees);
    let t = &mut p.tree;
    t.candidates = a.candidates.unwrap_or(t.candidates);
    t.thresholds = a.thresholds.unwrap_or(t.thresholds);
    t.min_leaf = a.min_leaf.unwrap_or(t.min_leaf);
    t.max_depth = a.max_depth.unwrap_or(t.max_depth);
    t.max_node_samples = a.max_node_samples.unwrap_or(t.max_node_samples);
    p.pixels_per_part = a.samples.unwrap_or(p.pixels_per_part);
    p
}

/// `tools baseline train`.
///
/// # Errors
/// As [`run`].
pub fn train(a: &TrainArgs) -> Result<TrainReport> {
    let frames = load_frames(&a.data, a.view.into(), Split::Train, a.frames)?;
    if frames.is_empty() {
        bail!("{}: no valid training frames", a.data.display());
    }
    let started = Instant::now();
    let (method, nodes) = match a.method {
        Method::Rtw => {
            let m = rtw_train::train(&frames, &rtw_params(a))?;
            m.save(&a.out)?;
            ("RTW", m.trees.iter().map(|t| t.nodes.len()).sum())
        }
        Method::Rf => {
            let m = forest::train(&frames, &rf_params(a))?;
            m.save(&a.out)?;
            ("RF", m.trees.iter().map(|t| t.nodes.len()).sum())
        }
    };
    Ok(TrainReport {
        method,
        frames: frames.len(),
        seconds: started.elapsed().as_secs_f64(),
        nodes,
        bytes: std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0),
    })
}

/// A loaded baseline.
pub enum Loaded {
    /// RTW with the walk to use.
    Rtw(RtwModel, WalkParams),
    /// The forest, and whether to always derive neck and torso.
    Rf(ForestModel, bool),
}

impl Loaded {
    /// Loads `path` as `method`.
    ///
    /// # Errors
    /// The model file's error.
    pub fn load(method: Method, path: &Path) -> Result<Self> {
        Ok(match method {
            Method::Rtw => {
                let m = RtwModel::load(path)?;
                let w = m.walk;
                Loaded::Rtw(m, w)
            }
            Method::Rf => Loaded::Rf(ForestModel::load(path)?, false),
        })
    }

    /// The training mean pose.
    pub fn mean_pose(&self) -> &Pose {
        match self {
            Loaded::Rtw(m, _) => &m.mean_pose,
            Loaded::Rf(m, _) => &m.mean_pose,
        }
    }

    /// One frame's estimate; `seed` fixes RTW's walk.
    ///
    /// # Errors
    /// An invalid model.
    pub fn estimate(&self, f: &BaselineFrame, seed: u64) -> Result<Pose> {
        Ok(match self {
            Loaded::Rtw(m, w) => m.estimate_with(&f.person, seed, w)?.joints,
            Loaded::Rf(m, derive) => m.estimate_with(&f.person, *derive)?.joints,
        })
    }
}

/// Scores `model` on `frames`: returns the report (iteration 0 the mean pose, 1 the model),
/// the mean pose's own report and the predictions. Frames run in parallel; RTW's walk for frame i uses seed i.
///
/// # Errors
/// An invalid model.
pub fn score_frames(
    model: &Loaded,
    frames: &[BaselineFrame],
    threshold: f32,
) -> Result<(EvalReport, EvalReport, Vec<Pose>)> {
    let started = Instant::now();
    let preds: Vec<Pose> = frames
        .par_iter()
        .enumerate()
        .map(|(i, f)| model.estimate(f, i as u64))
        .collect::<Result<_>>()?;
    let seconds = started.elapsed().as_secs_f64();
    let mean: Vec<Pose> = frames
        .iter()
        .map(|f| place(model.mean_pose(), f.centroid))
        .collect();
    let truths: Vec<Pose> = frames.iter().map(|f| f.joints).collect();
    let mean_report = score(std::slice::from_ref(&mean), &truths, threshold);
    let mut r = score(&[mean, preds.clone()], &truths, threshold);
    r.seconds = seconds;
    Ok((r, mean_report, preds))
}

/// The paper's Table 1 figures for a method (RTW, RF) and view, in `PartScores` row order.
pub fn paper_rows(method: Method, view: ViewArg) -> [f64; 12] {
    match (method, view) {
        (Method::Rtw, ViewArg::Side) => [
            97.8, 95.8, 94.1, 77.9, 70.5, 93.8, 80.3, 68.8, 68.4, 84.8, 72.5, 80.5,
        ],
        (Method::Rtw, ViewArg::Top) => [
            98.4, 82.2, 91.8, 80.1, 76.9, 68.2, 55.7, 53.9, 28.7, 84.8, 46.1, 68.2,
        ],
        (Method::Rf, ViewArg::Side) => [
            63.8, 86.4, 83.3, 73.2, 51.3, 65.0, 50.8, 65.7, 61.3, 70.7, 59.3, 65.8,
        ],
        (Method::Rf, ViewArg::Top) => [
            95.4, 98.5, 89.0, 57.4, 49.1, 80.5, 20.0, 2.6, 0.0, 73.1, 7.5, 47.4,
        ],
    }
}

/// `tools baseline eval`.
///
/// # Errors
/// As [`run`].
pub fn evaluate(a: &EvalArgs) -> Result<EvalReport> {
    let split = match a.split.as_str() {
        "test" => Split::Test,
        "train" => Split::Train,
        other => bail!("--split must be train or test, got {other:?}"),
    };
    let mut model = Loaded::load(a.method, &a.model)
        .with_context(|| format!("loading model {}", a.model.display()))?;
    if let Loaded::Rf(_, derive) = &mut model {
        *derive = a.derive_midpoints;
    }
    if let Loaded::Rtw(_, w) = &mut model {
        w.steps = a.steps.unwrap_or(w.steps);
        w.step = a.step.unwrap_or(w.step);
        if w.steps == 0 || !(w.step > 0.0 && w.step.is_finite()) {
            bail!("--steps must be at least 1 and --step a positive length");
        }
    }
    let frames = load_frames(&a.data, a.view.into(), split, a.limit)?;
    if frames.is_empty() {
        bail!("{}: no valid frames to score", a.data.display());
    }
    let (report, mean, preds) = score_frames(&model, &frames, a.threshold)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let flat: Vec<f32> = preds.iter().flatten().flatten().copied().collect();
    let arr = ndarray::Array3::from_shape_vec((preds.len(), JOINTS, 3), flat)?;
    let npy = a.out.join("predictions.npy");
    ndarray_npy::write_npy(&npy, &arr).with_context(|| format!("writing {}", npy.display()))?;
    let ids: Vec<&str> = frames.iter().map(|f| f.id.as_str()).collect();
    std::fs::write(a.out.join("predictions_ids.txt"), ids.join("\n") + "\n")?;
    std::fs::write(
        a.out.join("results.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    std::fs::write(a.out.join("results.md"), markdown(a, &report, &mean))?;
    write_curve_plots(&a.out, &report)?;
    Ok(report)
}

fn markdown(a: &EvalArgs, r: &EvalReport, mean_pose: &EvalReport) -> String {
    let name = match a.method {
        Method::Rtw => "RTW",
        Method::Rf => "RF",
    };
    let ours = PartScores {
        rows: r.rows.clone().try_into().unwrap_or([f64::NAN; 12]),
    };
    let mean = PartScores {
        rows: mean_pose.rows.clone().try_into().unwrap_or([f64::NAN; 12]),
    };
    let paper = PartScores {
        rows: paper_rows(a.method, a.view),
    };
    let view = match a.view {
        ViewArg::Top => "top",
        ViewArg::Side => "side",
    };
    let mut s = format!(
        "# Evaluation: {name} {} on {} ({view} view, {} split)\n\n\
         {} valid frames, all 15 joints, precision at {:.0} cm.{}\n\n",
        a.model.display(),
        a.data.display(),
        a.split,
        r.frames,
        r.threshold * 100.0,
        if a.derive_midpoints && a.method == Method::Rf {
            " Neck and torso derived from the shoulders and hips (`--derive-midpoints`)."
        } else {
            ""
        },
    );
    s.push_str(&markdown_table(&[
        ("this model", &ours),
        ("mean pose", &mean),
        (&format!("{name}, paper (real ITOP)"), &paper),
    ]));
    s.push_str(&format!(
        "\nMean-pose baseline (training mean pose at the person's centroid): Full Body {:.1} \
         mAP, mean error {:.1} cm. This model: mean error {:.1} cm.\n",
        r.map_per_iteration.first().copied().unwrap_or(f64::NAN),
        r.error_per_iteration.first().copied().unwrap_or(f64::NAN) * 100.0,
        r.error_per_iteration.last().copied().unwrap_or(f64::NAN) * 100.0,
    ));
    s.push_str(&format!(
        "\nInference took {:.1} s ({:.2} ms per frame, {} rayon threads).\n",
        r.seconds,
        1000.0 * r.seconds / r.frames.max(1) as f64,
        rayon::current_num_threads()
    ));
    s
}
