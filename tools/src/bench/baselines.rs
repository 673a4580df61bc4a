//! `tools bench baselines`: training time and per-frame inference time of the two tree
//! baselines (RTW and the Shotton forest).
//!
//! Frames come from the synthetic world (`SetSpec` top view, training subjects for training,
//! test subjects for inference). Training uses the default settings except the frame count
//! and, to keep the benchmark short, fewer samples and candidate features (printed with the
//! figures); inference uses the defaults (RTW 15 x 300 steps; forest 3 trees + mean shift) in
//! a one-thread rayon pool. Figures are medians over the frames.

use std::time::Instant;

use anyhow::Result;

use crate::baseline::features::TreeParams;
use crate::baseline::forest::{self, ForestTrainParams};
use crate::baseline::rtw::{self as rtw_train, RtwTrainParams};
use crate::baseline::{person_of, BaselineFrame};
use crate::dataset::generate::{Generator, SetSpec};
use crate::dataset::Split;
use crate::world::camera::View;
use edge::image::Camera;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn frames(split: Split, n: usize, seed: u64) -> Result<Vec<BaselineFrame>> {
    let g = Generator::new(SetSpec::new(View::Top, split, n * 2, seed))?;
    let mut out = Vec::new();
    for f in g.batch(0..(n * 2) as u64)? {
        if f.is_valid && out.len() < n {
            out.push(person_of(&f, &Camera::ITOP)?);
        }
    }
    Ok(out)
}

/// Runs the benchmark with `train_frames` training frames and `reps` inference frames.
///
/// # Errors
/// World or training errors.
pub fn run(train_frames: usize, reps: usize) -> Result<()> {
    let train = frames(Split::Train, train_frames.max(1), 11)?;
    let test = frames(Split::Test, reps.max(1), 12)?;
    let threads = rayon::current_num_threads();
    println!(
        "baselines: {} training frames, {} test frames (synthetic top view), training on {threads} rayon threads, inference on 1",
        train.len(),
        test.len()
    );
    let d = RtwTrainParams::default();
    let rp = RtwTrainParams {
        samples_per_joint: 100,
        tree: TreeParams {
            candidates: 100,
            min_leaf: 50,
            ..d.tree
        },
        ..d
    };
    let t = Instant::now();
    let rtw = rtw_train::train(&train, &rp)?;
    let rtw_s = t.elapsed().as_secs_f64();
    let d = ForestTrainParams::default();
    let fp = ForestTrainParams {
        pixels_per_part: 50,
        tree: TreeParams {
            candidates: 200,
            ..d.tree
        },
        ..d
    };
    let t = Instant::now();
    let rf = forest::train(&train, &fp)?;
    let rf_s = t.elapsed().as_secs_f64();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let (rtw_ms, rf_ms) = pool.install(|| -> Result<(Vec<f64>, Vec<f64>)> {
        let mut a = Vec::new();
        let mut b = Vec::new();
        for (i, f) in test.iter().enumerate() {
            let t = Instant::now();
            rtw.estimate(&f.person, i as u64)?;
            a.push(t.elapsed().as_secs_f64() * 1000.0);
            let t = Instant::now();
            rf.estimate(&f.person)?;
            b.push(t.elapsed().as_secs_f64() * 1000.0);
        }
        Ok((a, b))
    })?;
    let pixels = median(
        test.iter()
            .map(|f| f.person.pixels().count() as f64)
            .collect(),
    );
    println!(
        "RTW: training {rtw_s:.2} s ({} samples/joint/frame, {} candidates, min leaf {}; {} nodes); \
         inference {:.3} ms/frame at 1 thread ({} steps x 15 joints)",
        rp.samples_per_joint,
        rp.tree.candidates,
        rp.tree.min_leaf,
        rtw.trees.iter().map(|t| t.nodes.len()).sum::<usize>(),
        median(rtw_ms),
        rtw.walk.steps
    );
    println!(
        "RF: training {rf_s:.2} s ({} trees, {} pixels/part/frame, {} candidates, depth {}; {} nodes); \
         inference {:.3} ms/frame at 1 thread (median {pixels:.0} person pixels)",
        fp.trees,
        fp.pixels_per_part,
        fp.tree.candidates,
        fp.tree.max_depth,
        rf.trees.iter().map(|t| t.nodes.len()).sum::<usize>(),
        median(rf_ms),
    );
    Ok(())
}
