//! The pose model as the unit runs it: a loaded network plus its training-set mean pose, turning
//! the people found in one frame into skeletons with per-joint visibility.
//!
//! Every person of a frame is refined in one batch from the mean pose placed at the centroid of
//! their foreground points (the same placement as in training and evaluation).

use std::path::Path;

use std::sync::Mutex;

use super::config::JOINTS;
use super::engine::{Engine, Scratch};
use super::input::Pose;
use super::refine::place_mean_pose;
use super::weights::{self, ModelMeta, WeightsError};
use crate::image::{DepthImage, IntegralImage};

/// One person's estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Joints, camera frame, metres, ITOP order.
    pub joints: Pose,
    /// Predicted visibility of the last iteration, 0..=1.
    pub visibility: [f32; JOINTS],
}

/// FNV-1a of a weights file, 0 if it cannot be read: lets the host tell builds apart (not a
/// security check).
pub fn file_digest(path: &Path) -> u32 {
    std::fs::read(path)
        .map(|b| {
            b.iter().fold(0x811c_9dc5u32, |h, &x| {
                (h ^ u32::from(x)).wrapping_mul(0x0100_0193)
            })
        })
        .unwrap_or(0)
}

/// A loaded model ready to run, on the engine ([`super::engine`]) in buffers kept between
/// frames.
pub struct Estimator {
    engine: Engine,
    scratch: Mutex<Scratch>,
    meta: ModelMeta,
    digest: u32,
    iterations: usize,
}

impl Estimator {
    /// Loads `base`: a quantised `X.gguf`, or `X` for `X.safetensors` + `X.json`.
    ///
    /// # Errors
    /// A [`WeightsError`] naming the file or tensor.
    pub fn load(base: &Path) -> Result<Self, WeightsError> {
        let gguf = base.extension().is_some_and(|e| e == "gguf");
        let (meta, net) = weights::load_any(base, &candle_core::Device::Cpu)?;
        let engine = net.engine().map_err(|source| WeightsError::Tensors {
            path: base.to_path_buf(),
            source,
        })?;
        let st = if gguf {
            base.to_path_buf()
        } else {
            weights::model_paths(base).0
        };
        let digest = file_digest(&st);
        let iterations = meta.config.effective_iterations();
        Ok(Estimator {
            engine,
            scratch: Mutex::new(Scratch::default()),
            meta,
            digest,
            iterations,
        })
    }

    /// Refinement iterations run per frame.
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// Runs `n` refinement iterations per frame instead of the `n` the model was trained
    /// with, clamped to 1..=trained (the trained number is the default). Stopping early trades
    /// the last refinements for time; `docs/results.md` has the error after each iteration.
    pub fn set_iterations(&mut self, n: usize) {
        self.iterations = n.clamp(1, self.meta.config.effective_iterations());
    }

    /// The first four bytes' worth of a digest of the weights file (sent in `Hello`).
    pub fn weights_digest(&self) -> u32 {
        self.digest
    }

    /// The model's description.
    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    /// Estimates the pose of each person whose foreground centroid is in `centroids`, in
    /// `image`.
    ///
    /// # Errors
    /// A tensor error (named).
    pub fn estimate(
        &self,
        image: &DepthImage,
        centroids: &[[f32; 3]],
    ) -> candle_core::Result<Vec<Estimate>> {
        if centroids.is_empty() {
            return Ok(Vec::new());
        }
        let frame = IntegralImage::of(image);
        let init: Vec<Pose> = centroids
            .iter()
            .map(|&c| place_mean_pose(&self.meta.mean_pose, c))
            .collect();
        // A poisoned lock only means another thread panicked mid-frame: the buffers are
        // overwritten before they are read, so they are still fine to use.
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let refined = self
            .engine
            .refine(&frame, &init, self.iterations, &mut scratch)?;
        Ok(refined
            .into_iter()
            .map(|r| Estimate {
                joints: r.joints,
                visibility: r.visibility,
            })
            .collect())
    }
}
