//! The unit's choice of pose model: the REF network ([`Estimator`], the default) or a random
//! tree walk ([`RtwModel`], cheap enough for the smallest boards), behind one trait so the
//! frame processing and the pipeline run either.
//!
//! The file decides: `X.rtw` is a tree walk (`tools baseline train --method rtw`), anything
//! else REF weights (`X.gguf`, or `X` for `X.safetensors` + `X.json`).

use std::path::Path;

use protocol::ModelFamily;

use crate::baseline::rtw::RtwModel;
use crate::baseline::PersonDepth;
use crate::model::config::JOINTS;
use crate::model::estimator::{file_digest, Estimate, Estimator};
use crate::model::glimpse::Camera;
use crate::people::Person;

/// A model that turns the people found in a frame into joints.
pub trait PoseModel: Send + Sync {
    /// What `Hello` announces.
    fn family(&self) -> ModelFamily;

    /// A digest of the weights file (sent in `Hello`).
    fn weights_digest(&self) -> u32;

    /// One estimate per person of `people`, in order, from `depth` (metres, row-major,
    /// 0 = no reading) seen through `camera`.
    ///
    /// # Errors
    /// A frame of the wrong size or the model failing, in words.
    fn estimate_people(
        &self,
        depth: &[f32],
        width: usize,
        height: usize,
        camera: Camera,
        people: &[Person],
    ) -> Result<Vec<Estimate>, String>;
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
        depth: &[f32],
        width: usize,
        height: usize,
        camera: Camera,
        people: &[Person],
    ) -> Result<Vec<Estimate>, String> {
        let centroids: Vec<[f32; 3]> = people.iter().map(|p| p.centroid).collect();
        self.estimate(depth, width, height, camera, &centroids)
            .map_err(|e| e.to_string())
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
    pub fn load(path: &Path) -> Result<Self, String> {
        let model = RtwModel::load(path).map_err(|e| e.to_string())?;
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
        depth: &[f32],
        width: usize,
        height: usize,
        _camera: Camera,
        people: &[Person],
    ) -> Result<Vec<Estimate>, String> {
        let mut mask = vec![false; depth.len()];
        people
            .iter()
            .map(|p| {
                mask.iter_mut().for_each(|m| *m = false);
                for &i in &p.pixels {
                    if let Some(m) = mask.get_mut(i) {
                        *m = true;
                    }
                }
                let img = PersonDepth::new(depth, width, height, |i| mask[i])
                    .map_err(|e| e.to_string())?;
                // The walk's seed from where the person is: the same frame gives the same
                // answer, and neighbouring frames do not share their random steps.
                let seed = p
                    .centroid
                    .iter()
                    .fold(0u64, |h, c| h.rotate_left(21) ^ u64::from(c.to_bits()));
                let e = self.model.estimate(&img, seed).map_err(|e| e.to_string())?;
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
/// The file missing or not a model of its kind, in words naming it.
pub fn load(path: &Path, iterations: Option<usize>) -> Result<Box<dyn PoseModel>, String> {
    if path.extension().is_some_and(|e| e == "rtw") {
        return Ok(Box::new(TreeWalk::load(path)?));
    }
    let mut est = Estimator::load(path).map_err(|e| e.to_string())?;
    if let Some(n) = iterations {
        est.set_iterations(n);
    }
    Ok(Box::new(est))
}
