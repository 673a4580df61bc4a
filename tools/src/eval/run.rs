//! `tools eval`: runs a model over an ITOP-format test set and writes the protocol's figures.
//!
//! Each valid frame's refinement starts from the model's mean pose placed at the centroid of
//! the person's depth points, the person being the frame's `segmentation >= 0` pixels (both real
//! ITOP and the synthetic sets carry it). A valid frame without segmented pixels starts at the
//! centroid of all its depth readings, so that no scored frame is skipped.
//!
//! Outputs in `--out`: `results.md` (the Table 1 layout next to the paper's figures, mean error
//! per iteration), `results.json`, `predictions.npy` (N, 15, 3) metres in frame order with
//! `predictions_ids.txt`, `iterations.json` (error per iteration over the visible and the
//! occluded joints, mean step length: where a refinement drifts), and `pckh.png`,
//! `precision_vs_threshold.png`, `error_vs_iteration.png`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::Device;
use edge::image::Camera;
use edge::image::IntegralImage;
use edge::model::config::JOINTS;
use edge::model::input::Pose;
use edge::model::refine::{place_mean_pose, refine};
use edge::model::weights;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::metric::{
    joint_errors, joint_precision, markdown_table, mean_error, pckh, PartScores, PAPER_REF_SIDE,
    PAPER_REF_TOP,
};
use super::plot::{line_chart, Series};
use crate::dataset::itop::ItopReader;
use crate::dataset::Split;
use crate::train::sample::foreground_centroid;
use crate::world::camera::View;

/// What to evaluate.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Model: `X` for `X.safetensors` + `X.json`, or a quantised `X.gguf`.
    #[arg(long)]
    pub weights: PathBuf,
    /// Directory holding `ITOP_{view}_{split}_{depth_map,labels}.h5`.
    #[arg(long)]
    pub data: PathBuf,
    /// View of the test set: `side` (front) or `top`.
    #[arg(long)]
    pub view: String,
    /// Split to score.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Frames per refinement batch.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Score only the first N valid frames (quick checks; the report states N).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Distance threshold of the table, metres.
    #[arg(long, default_value_t = 0.10)]
    pub threshold: f32,
}

/// The figures of one evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Valid frames scored.
    pub frames: usize,
    /// Threshold of `rows`, metres.
    pub threshold: f32,
    /// Per-joint precision, percent, ITOP joint order.
    pub joints: Vec<f64>,
    /// The table's rows: 9 parts, Upper, Lower, Full Body.
    pub rows: Vec<f64>,
    /// Mean joint error after each iteration (index 0 = the placed mean pose), metres.
    pub error_per_iteration: Vec<f64>,
    /// Full Body mAP after each iteration.
    pub map_per_iteration: Vec<f64>,
    /// PCKh fractions and values (percent).
    pub pckh: Vec<(f32, f64)>,
    /// Precision (percent) of all joints against the threshold (metres).
    pub precision_curve: Vec<(f32, f64)>,
    /// Wall time of the refinement, seconds.
    pub seconds: f64,
}

fn parse_view(s: &str) -> Result<View> {
    match s {
        "side" | "front" => Ok(View::Side),
        "top" => Ok(View::Top),
        other => bail!("--view must be side or top, got {other:?}"),
    }
}

fn parse_split(s: &str) -> Result<Split> {
    match s {
        "test" => Ok(Split::Test),
        "train" => Ok(Split::Train),
        other => bail!("--split must be train or test, got {other:?}"),
    }
}

/// Writes an (N, 15, 3) f32 array.
fn write_npy(path: &Path, poses: &[Pose]) -> Result<()> {
    let flat: Vec<f32> = poses.iter().flatten().flatten().copied().collect();
    let arr = ndarray::Array3::from_shape_vec((poses.len(), JOINTS, 3), flat)?;
    ndarray_npy::write_npy(path, &arr).with_context(|| format!("writing {}", path.display()))
}

/// Scores predictions `per_iter[t][i]` (iteration t, frame i) against `truths`.
pub fn score(per_iter: &[Vec<Pose>], truths: &[Pose], threshold: f32) -> EvalReport {
    let errs = |preds: &[Pose]| -> Vec<[f32; JOINTS]> {
        preds
            .iter()
            .zip(truths)
            .map(|(p, t)| joint_errors(p, t))
            .collect()
    };
    let last = per_iter.last().map(Vec::as_slice).unwrap_or(&[]);
    let final_errors = errs(last);
    let joints = joint_precision(&final_errors, threshold);
    let rows = PartScores::from_joints(&joints);
    let mut error_per_iteration = Vec::new();
    let mut map_per_iteration = Vec::new();
    for preds in per_iter {
        let e = errs(preds);
        error_per_iteration.push(mean_error(&e));
        map_per_iteration.push(PartScores::from_joints(&joint_precision(&e, threshold)).full());
    }
    let fractions: Vec<f32> = (0..=20).map(|i| i as f32 * 0.05).collect();
    let pckh_values = pckh(last, truths, &fractions);
    let precision_curve = (0..=20)
        .map(|i| {
            let t = i as f32 * 0.01;
            let p = joint_precision(&final_errors, t);
            (t, p.iter().sum::<f64>() / JOINTS as f64)
        })
        .collect();
    EvalReport {
        frames: truths.len(),
        threshold,
        joints: joints.to_vec(),
        rows: rows.rows.to_vec(),
        error_per_iteration,
        map_per_iteration,
        pckh: fractions.into_iter().zip(pckh_values).collect(),
        precision_curve,
        seconds: 0.0,
    }
}

/// How a refinement moves, iteration by iteration, split by the labels' visibility: the joints
/// that drift and how far each iteration steps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IterationDetail {
    /// Joints labelled visible over all scored frames.
    pub visible_joints: usize,
    /// Joints labelled occluded over all scored frames.
    pub occluded_joints: usize,
    /// Mean error after each iteration (index 0 = the placed mean pose) of the visible joints,
    /// metres (NaN where there are none).
    pub visible_error: Vec<f64>,
    /// The same over the occluded joints.
    pub occluded_error: Vec<f64>,
    /// Mean length of iteration t's step `|y_t - y_{t-1}|` (index 0 is 0) of the visible
    /// joints, metres.
    pub visible_step: Vec<f64>,
    /// The same over the occluded joints.
    pub occluded_step: Vec<f64>,
}

/// The [`IterationDetail`] of predictions `per_iter[t][i]` against `truths` with the labels'
/// per-joint `visible` flags.
pub fn iteration_detail(
    per_iter: &[Vec<Pose>],
    truths: &[Pose],
    visible: &[[bool; JOINTS]],
) -> IterationDetail {
    // Distances of every joint of frames `a[i]` from `b[i]`.
    let distances = |a: &[Pose], b: &[Pose]| -> Vec<[f32; JOINTS]> {
        a.iter().zip(b).map(|(p, q)| joint_errors(p, q)).collect()
    };
    // Mean of per-joint values over the joints whose label is `want`.
    let mean_over = |want: bool, values: &[[f32; JOINTS]]| -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for (vis, vals) in visible.iter().zip(values) {
            for (_, &v) in vis.iter().zip(vals).filter(|(&l, _)| l == want) {
                sum += f64::from(v);
                n += 1;
            }
        }
        if n == 0 {
            f64::NAN
        } else {
            sum / n as f64
        }
    };
    let errors: Vec<_> = per_iter.iter().map(|p| distances(p, truths)).collect();
    let steps: Vec<_> = per_iter
        .windows(2)
        .map(|w| distances(&w[1], &w[0]))
        .collect();
    let error = |want: bool| -> Vec<f64> { errors.iter().map(|e| mean_over(want, e)).collect() };
    // Index 0 (the placed mean pose) has no step.
    let step = |want: bool| -> Vec<f64> {
        std::iter::repeat_n(0.0, per_iter.len().min(1))
            .chain(steps.iter().map(|s| mean_over(want, s)))
            .collect()
    };
    let visible_joints = visible.iter().flatten().filter(|&&v| v).count();
    IterationDetail {
        visible_joints,
        occluded_joints: visible.len() * JOINTS - visible_joints,
        visible_error: error(true),
        occluded_error: error(false),
        visible_step: step(true),
        occluded_step: step(false),
    }
}

/// Runs the evaluation and writes its outputs.
///
/// # Errors
/// Unreadable model or data (the error names the file), bad arguments, unwritable outputs.
pub fn evaluate(args: &EvalArgs) -> Result<EvalReport> {
    let view = parse_view(&args.view)?;
    let split = parse_split(&args.split)?;
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    let dev = Device::Cpu;
    let (meta, net) = weights::load_any(&args.weights, &dev)
        .with_context(|| format!("loading model {}", args.weights.display()))?;
    let reader = ItopReader::open_dir(&args.data, view, split)
        .with_context(|| format!("opening the ITOP set in {}", args.data.display()))?;
    let mut valid: Vec<usize> = (0..reader.len())
        .filter(|&i| reader.labels()[i].is_valid)
        .collect();
    if let Some(n) = args.limit {
        valid.truncate(n);
    }
    if valid.is_empty() {
        bail!("{}: no valid frames to score", args.data.display());
    }
    let iterations = meta.config.effective_iterations();
    let mut per_iter: Vec<Vec<Pose>> = vec![Vec::with_capacity(valid.len()); iterations + 1];
    let mut truths = Vec::with_capacity(valid.len());
    let mut visible = Vec::with_capacity(valid.len());
    let mut ids = Vec::with_capacity(valid.len());
    let bar = ProgressBar::new(valid.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let camera = Camera::ITOP;
    let started = Instant::now();
    for chunk in valid.chunks(args.batch) {
        let mut frames = Vec::with_capacity(chunk.len());
        let mut init = Vec::with_capacity(chunk.len());
        for &i in chunk {
            let f = reader
                .read_frames(i..i + 1)
                .with_context(|| format!("reading frame {i}"))?
                .pop()
                .context("reader returned no frame")?;
            let w = 320;
            let person = foreground_centroid(&f.depth, w, &camera, |k| f.segmentation[k] >= 0);
            let centroid = person
                .or_else(|| foreground_centroid(&f.depth, w, &camera, |_| true))
                .with_context(|| format!("frame {} ({}) has no depth readings", i, f.id))?;
            init.push(place_mean_pose(&meta.mean_pose, centroid));
            truths.push(f.real_world_coordinates);
            visible.push(f.visible_joints);
            ids.push(f.id.clone());
            frames.push(IntegralImage::new(&f.depth, w, 240, camera).map_err(anyhow::Error::msg)?);
        }
        let refs: Vec<&IntegralImage> = frames.iter().collect();
        let r = refine(&net, &refs, &init, &dev)?;
        for (t, p) in r.poses.iter().enumerate() {
            let v: Vec<Vec<Vec<f32>>> = p.to_vec3()?;
            for frame in v {
                let mut pose = [[0f32; 3]; JOINTS];
                for (o, j) in pose.iter_mut().zip(frame) {
                    o.copy_from_slice(&j);
                }
                per_iter[t].push(pose);
            }
        }
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    let mut report = score(&per_iter, &truths, args.threshold);
    report.seconds = started.elapsed().as_secs_f64();
    let detail = iteration_detail(&per_iter, &truths, &visible);

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let last = per_iter.last().map(Vec::as_slice).unwrap_or(&[]);
    write_npy(&args.out.join("predictions.npy"), last)?;
    std::fs::write(args.out.join("predictions_ids.txt"), ids.join("\n") + "\n")?;
    std::fs::write(
        args.out.join("results.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    std::fs::write(
        args.out.join("iterations.json"),
        serde_json::to_string_pretty(&detail)?,
    )?;
    std::fs::write(
        args.out.join("results.md"),
        report_markdown(args, &meta, &report, &detail),
    )?;
    write_plots(&args.out, &report)?;
    Ok(report)
}

fn report_markdown(
    args: &EvalArgs,
    meta: &weights::ModelMeta,
    r: &EvalReport,
    d: &IterationDetail,
) -> String {
    let ours = PartScores {
        rows: r.rows.clone().try_into().unwrap_or([f64::NAN; 12]),
    };
    let paper = PartScores {
        rows: if args.view == "top" {
            PAPER_REF_TOP
        } else {
            PAPER_REF_SIDE
        },
    };
    let mut s = format!(
        "# Evaluation: {} on {} ({} view, {} split)\n\n\
         {} valid frames, all 15 joints, precision at {:.0} cm. Model preset `{}`, trained on \
         the {} view.\n\n",
        args.weights.display(),
        args.data.display(),
        args.view,
        args.split,
        r.frames,
        r.threshold * 100.0,
        meta.config.preset,
        meta.view,
    );
    s.push_str(&markdown_table(&[
        ("this model", &ours),
        ("REF, paper (real ITOP)", &paper),
    ]));
    s.push_str(&format!(
        "\nBy iteration (0 = the placed mean pose); visible / occluded as labelled ({} / {} \
         joints); step = mean length of the iteration's move.\n\n\
         | iteration | mean error (cm) | Full Body mAP | visible: error (cm) | step (cm) | \
         occluded: error (cm) | step (cm) |\n|---:|---:|---:|---:|---:|---:|---:|\n",
        d.visible_joints, d.occluded_joints
    ));
    for (t, (e, m)) in r
        .error_per_iteration
        .iter()
        .zip(&r.map_per_iteration)
        .enumerate()
    {
        let cm = |v: &[f64]| {
            v.get(t)
                .map_or("–".to_string(), |x| format!("{:.1}", x * 100.0))
        };
        s.push_str(&format!(
            "| {t} | {:.1} | {m:.1} | {} | {} | {} | {} |\n",
            e * 100.0,
            cm(&d.visible_error),
            cm(&d.visible_step),
            cm(&d.occluded_error),
            cm(&d.occluded_step)
        ));
    }
    s.push_str(&format!(
        "\nRefinement took {:.1} s ({:.1} ms per frame).\n",
        r.seconds,
        1000.0 * r.seconds / r.frames.max(1) as f64
    ));
    s
}

fn write_plots(out: &Path, r: &EvalReport) -> Result<()> {
    write_curve_plots(out, r)?;
    let max_e = r
        .error_per_iteration
        .iter()
        .copied()
        .fold(0.0, f64::max)
        .max(0.01);
    line_chart(
        &out.join("error_vs_iteration.png"),
        "Mean joint error against iteration",
        "iteration",
        "mean error (cm)",
        (0.0, (r.error_per_iteration.len().max(2) - 1) as f64),
        (0.0, max_e * 110.0),
        &[Series {
            label: "this model",
            points: r
                .error_per_iteration
                .iter()
                .enumerate()
                .map(|(t, &e)| (t as f64, e * 100.0))
                .collect(),
        }],
    )
}

/// The PCKh and precision-against-threshold plots of `r` (`pckh.png`,
/// `precision_vs_threshold.png`), shared by every method's evaluation.
///
/// # Errors
/// A plot that cannot be written.
pub fn write_curve_plots(out: &Path, r: &EvalReport) -> Result<()> {
    line_chart(
        &out.join("pckh.png"),
        "PCKh",
        "fraction of the head segment",
        "joints within (%)",
        (0.0, 1.0),
        (0.0, 100.0),
        &[Series {
            label: "this model",
            points: r.pckh.iter().map(|&(f, v)| (f64::from(f), v)).collect(),
        }],
    )?;
    line_chart(
        &out.join("precision_vs_threshold.png"),
        "Precision against the distance threshold",
        "threshold (cm)",
        "mean precision (%)",
        (0.0, 20.0),
        (0.0, 100.0),
        &[Series {
            label: "this model",
            points: r
                .precision_curve
                .iter()
                .map(|&(t, v)| (f64::from(t) * 100.0, v))
                .collect(),
        }],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iteration_detail_splits_errors_and_steps_by_visibility() {
        // Two frames, truth at the origin. Joint 0 visible in both frames, joint 1 visible in
        // frame 0 only; every other joint occluded. Iteration 0 puts every joint 0.3 m off in
        // x, iteration 1 moves the visible ones to 0.1 m and the occluded ones to 0.4 m.
        let truths = vec![[[0f32; 3]; JOINTS]; 2];
        let mut visible = vec![[false; JOINTS]; 2];
        visible[0][0] = true;
        visible[0][1] = true;
        visible[1][0] = true;
        let at = |x: f32| [[x, 0.0, 0.0]; JOINTS];
        let mut it1 = vec![at(0.4), at(0.4)];
        it1[0][0] = [0.1, 0.0, 0.0];
        it1[0][1] = [0.1, 0.0, 0.0];
        it1[1][0] = [0.1, 0.0, 0.0];
        let d = iteration_detail(&[vec![at(0.3), at(0.3)], it1], &truths, &visible);
        assert_eq!((d.visible_joints, d.occluded_joints), (3, 2 * JOINTS - 3));
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(close(&d.visible_error, &[0.3, 0.1]), "{d:?}");
        assert!(close(&d.occluded_error, &[0.3, 0.4]), "{d:?}");
        assert!(close(&d.visible_step, &[0.0, 0.2]), "{d:?}");
        assert!(close(&d.occluded_step, &[0.0, 0.1]), "{d:?}");
        // No occluded joint at all: NaN, not a division by zero's inf or a panic.
        let all = vec![[true; JOINTS]; 2];
        let d = iteration_detail(&[vec![at(0.3), at(0.3)]], &truths, &all);
        assert!(d.occluded_error[0].is_nan() && (d.visible_error[0] - 0.3).abs() < 1e-6);
    }
}
