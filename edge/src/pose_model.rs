//! The unit's choice of pose model: the REF network ([`Estimator`], the default) or a random
//! tree walk ([`RtwModel`], cheap enough for the smallest boards), behind one trait so the
//! frame processing and the pipeline run either.
//!
//! The file decides: `X.rtw` is a tree walk (`tools baseline train --method rtw`), anything
//! else REF weights (`X.gguf`, or `X` for `X.safetensors` + `X.json`).

use std::path::Path;

use protocol::ModelFamily;

use crate::baseline::rtw::RtwModel;
use crate::baseline::{BaselineError, PersonDepth};
use crate::image::{DepthImage, ShapeError};
use crate::model::config::JOINTS;
use crate::model::estimator::{file_digest, Estimate, Estimator};
use crate::model::weights::WeightsError;
use crate::people::Region;

/// Why a pose model could not be loaded or run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The REF weights file is missing, truncated or not a model (named in the error).
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A REF model's tensors failed on the frame.
    #[error("REF model: {0}")]
    Net(#[from] candle_core::Error),
    /// A tree walk's file or input.
    #[error("tree walk: {0}")]
    TreeWalk(#[from] BaselineError),
    /// An image whose pixels do not match its size.
    #[error(transparent)]
    Shape(#[from] ShapeError),
}

/// A model that turns the people found in a frame into joints.
pub trait PoseModel: Send + Sync {
    /// What `Hello` announces.
    fn family(&self) -> ModelFamily;

    /// A digest of the weights file (sent in `Hello`).
    fn weights_digest(&self) -> u32;

    /// One estimate per region of `regions` (people found in `image`), in order.
    ///
    /// # Errors
    /// [`ModelError`]: the model failing on the image.
    fn estimate_people(
        &self,
        image: &DepthImage,
        regions: &[Region],
    ) -> Result<Vec<Estimate>, ModelError>;
}

impl PoseModel for Estimator {
    fn family(&self) -> ModelFamily {
        ModelFamily::REF
    }

    fn weights_digest(&self) -> u32 {
        Estimator::weights_digest(self)
    }

    fn estimate_people(
        &self,
        image: &DepthImage,
        regions: &[Region],
    ) -> Result<Vec<Estimate>, ModelError> {
        let centroids: Vec<[f32; 3]> = regions.iter().map(|p| p.centroid).collect();
        Ok(self.estimate(image, &centroids)?)
    }
}

/// A tree walk with the digest of its file.
#[derive(Debug, Clone)]
pub struct TreeWalk {
    /// The model.
    pub model: RtwModel,
    digest: u32,
}

impl TreeWalk {
    /// Loads an `.rtw` file.
    ///
    /// # Errors
    /// A missing, truncated or corrupt file, named.
    pub fn load(path: &Path) -> Result<Self, BaselineError> {
        let model = RtwModel::load(path)?;
        let digest = file_digest(path);
        Ok(TreeWalk { model, digest })
    }
}

impl PoseModel for TreeWalk {
    fn family(&self) -> ModelFamily {
        ModelFamily::RANDOM_TREE_WALK
    }

    fn weights_digest(&self) -> u32 {
        self.digest
    }

    fn estimate_people(
        &self,
        image: &DepthImage,
        regions: &[Region],
    ) -> Result<Vec<Estimate>, ModelError> {
        let (depth, width, height) = (image.metres(), image.width(), image.height());
        let mut mask = vec![false; depth.len()];
        regions
            .iter()
            .map(|p| {
                mask.iter_mut().for_each(|m| *m = false);
                for &i in &p.pixels {
                    if let Some(m) = mask.get_mut(i) {
                        *m = true;
                    }
                }
                let img = PersonDepth::new(depth, width, height, |i| mask[i])?;
                // The walk's seed from where the person is: the same frame gives the same
                // answer, and neighbouring frames do not share their random steps.
                let seed = p
                    .centroid
                    .iter()
                    .fold(0u64, |h, c| h.rotate_left(21) ^ u64::from(c.to_bits()));
                let e = self.model.estimate(&img, seed)?;
                // A walk predicts no visibility: every joint is reported as seen.
                Ok(Estimate {
                    joints: e.joints,
                    visibility: [1.0; JOINTS],
                })
            })
            .collect()
    }
}

/// Loads the model at `path` (see the module docs); `iterations` applies to REF only.
///
/// # Errors
/// [`ModelError`]: the file missing or not a model of its kind, naming it.
pub fn load(path: &Path, iterations: Option<usize>) -> Result<Box<dyn PoseModel>, ModelError> {
    if path.extension().is_some_and(|e| e == "rtw") {
        return Ok(Box::new(TreeWalk::load(path)?));
    }
    let mut est = Estimator::load(path)?;
    if let Some(n) = iterations {
        est.set_iterations(n);
    }
    Ok(Box::new(est))
}
