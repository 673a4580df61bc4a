//! Shotton et al. (CVPR 2011): a per-pixel body-part forest and mean-shift joint proposals.
//!
//! This module owns the forest baseline end to end. Training: up to `pixels_per_part` pixels
//! per part per frame, drawn at random from the frame's part labels (ITOP `segmentation`,
//! labels 0-14 = the ITOP joint whose part the pixel shows; larger labels are ignored), each
//! described by depth-difference features `I(x + t1 / I(x)) - I(x + t2 / I(x))`; `trees` trees
//! (entropy criterion, depth limit) train in parallel, tree t from ChaCha8 stream t of the
//! seed, so a seed gives a bit-identical forest. Leaves keep the normalised part histogram.
//!
//! Inference: every person pixel gets the trees' mean part distribution; for each part, the
//! pixels with probability above `prob_threshold` become 3D points weighted by
//! `probability * depth^2` (depth^2 makes the weight proportional to the surface area a pixel
//! covers), the densest mean-shift mode ([`super::meanshift`]) is the proposal, and it is
//! pushed back along its view ray by the part's learned offset (the surface lies in front of
//! the joint; learned at training time as the median over frames of the joint's distance
//! behind its part's pixels, like Shotton's per-part z offset; the configured 0.039 m is the
//! fallback for parts without training pixels).
//!
//! Joints whose part gets no pixel above the threshold (or, with `derive_midpoints`, always)
//! are derived, in this order: the neck as
//! the midpoint of the two shoulders and the torso as the midpoint of the neck and the hip
//! centre (ITOP's own definitions of those two joints), and any joint still missing from the
//! training mean pose placed at the person's centroid.
//!
//! The file (`.rf`) is the container of `edge::baseline::write_model_file` with magic
//! `CPRF\0\0\0\0` and version [`RF_FORMAT_VERSION`] around the postcard encoding of
//! [`ForestModel`]; loading checks every tree.

use std::path::Path;

use edge::baseline::{read_model_file, write_model_file, BaselineError, PersonDepth, Tree};
use edge::image::Camera;
use edge::model::config::JOINTS;
use edge::model::input::Pose;
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::features::{grow, Targets, TreeParams};
use super::meanshift::{densest_mode, push_back, MeanShiftParams};
use super::{camera_array, mean_pose, place, BaselineFrame};

/// Magic of `.rf` files.
pub const RF_MAGIC: &[u8; 8] = b"CPRF\0\0\0\0";
/// Version of the `.rf` format this build reads and writes.
pub const RF_FORMAT_VERSION: u32 = 1;

/// Settings of forest training (defaults: the ITOP authors' code, see `docs/baselines.md`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForestTrainParams {
    /// Trees.
    pub trees: usize,
    /// Tree growing.
    pub tree: TreeParams,
    /// Most training pixels per part per frame.
    pub pixels_per_part: usize,
    /// Joint proposals (stored with the model).
    pub meanshift: MeanShiftParams,
    /// Seed.
    pub seed: u64,
}

impl Default for ForestTrainParams {
    fn default() -> Self {
        Self {
            trees: 3,
            tree: TreeParams {
                candidates: 2000,
                thresholds: 20,
                max_offset: 100.0,
                own_depth_share: 0.0,
                max_depth: 20,
                min_leaf: 1,
                max_node_samples: 4000,
            },
            pixels_per_part: 200,
            meanshift: MeanShiftParams::default(),
            seed: 1,
        }
    }
}

/// The trained forest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForestModel {
    /// Trees; each leaf is a probability per part.
    pub trees: Vec<Tree<Vec<f32>>>,
    /// Parts (= ITOP joints, 15).
    pub parts: usize,
    /// Joint proposal settings.
    pub meanshift: MeanShiftParams,
    /// Learned push-back per part, metres: the median over training frames of how far the
    /// joint lies behind its part's visible surface along the view ray (`meanshift.push_back`
    /// for parts without training pixels).
    pub push_back: Vec<f32>,
    /// Training mean of (joints - centroid): the fallback for joints without proposals.
    pub mean_pose: Pose,
    /// Camera intrinsics of the training frames.
    pub camera: [f32; 4],
    /// Free-form description of the training run.
    pub provenance: String,
}

/// One person's forest estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct ForestEstimate {
    /// Joints, camera frame, metres.
    pub joints: Pose,
    /// How each joint was found.
    pub source: [JointSource; JOINTS],
}

/// Where a forest joint came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointSource {
    /// Mean shift over its part's pixels.
    Part,
    /// Derived from other joints (neck, torso).
    Derived,
    /// The training mean pose at the centroid.
    MeanPose,
}

/// Trains a forest on `frames`.
///
/// # Errors
/// No frames with part labels, or settings that cannot work.
pub fn train(frames: &[BaselineFrame], p: &ForestTrainParams) -> anyhow::Result<ForestModel> {
    if p.trees == 0 || p.pixels_per_part == 0 || p.tree.candidates == 0 {
        anyhow::bail!("forest training needs trees, pixels and candidate features (all > 0)");
    }
    let parts = JOINTS;
    let trees: Vec<Tree<Vec<f32>>> = (0..p.trees)
        .into_par_iter()
        .map(|t| train_tree(frames, t, parts, p))
        .collect::<anyhow::Result<_>>()?;
    let camera = Camera::ITOP;
    let model = ForestModel {
        trees,
        parts,
        meanshift: p.meanshift,
        push_back: learn_push_back(frames, parts, &camera, p.meanshift.push_back),
        mean_pose: mean_pose(frames),
        camera: camera_array(&camera),
        provenance: format!(
            "RF trained on {} frames; {}",
            frames.len(),
            serde_json::to_string(p).unwrap_or_default()
        ),
    };
    model.validate()?;
    Ok(model)
}

/// Per part, the median over frames of (joint distance - mean distance of the part's pixels)
/// along the view ray: Shotton's learned per-part offset.
fn learn_push_back(frames: &[BaselineFrame], parts: usize, cam: &Camera, default: f32) -> Vec<f32> {
    let norm = |p: [f32; 3]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    let mut per_part: Vec<Vec<f32>> = vec![Vec::new(); parts];
    for f in frames {
        let mut sum = vec![0f64; parts];
        let mut n = vec![0usize; parts];
        for (k, &l) in f.parts.iter().enumerate() {
            let z = f.person.depth[k];
            if l >= 0 && (l as usize) < parts && z > 0.0 {
                let (u, v) = (f.person.x0 + k % f.person.w, f.person.y0 + k / f.person.w);
                sum[l as usize] += f64::from(norm(cam.unproject(u as f32, v as f32, z)));
                n[l as usize] += 1;
            }
        }
        for c in 0..parts.min(JOINTS) {
            if n[c] > 0 {
                let d = norm(f.joints[c]) - (sum[c] / n[c] as f64) as f32;
                per_part[c].push(d);
            }
        }
    }
    per_part
        .into_iter()
        .map(|mut v| {
            if v.is_empty() {
                return default;
            }
            v.sort_unstable_by(f32::total_cmp);
            v[v.len() / 2]
        })
        .collect()
}

/// A training pixel.
#[derive(Debug, Clone, Copy)]
struct Pixel {
    frame: u32,
    u: f32,
    v: f32,
    z: f32,
}

fn train_tree(
    frames: &[BaselineFrame],
    t: usize,
    parts: usize,
    p: &ForestTrainParams,
) -> anyhow::Result<Tree<Vec<f32>>> {
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    rng.set_stream(t as u64);
    let mut pixels = Vec::new();
    let mut labels = Vec::new();
    let mut by_part: Vec<Vec<usize>> = vec![Vec::new(); parts];
    for (fi, f) in frames.iter().enumerate() {
        by_part.iter_mut().for_each(Vec::clear);
        for (k, &l) in f.parts.iter().enumerate() {
            if l >= 0 && (l as usize) < parts && f.person.depth[k] > 0.0 {
                by_part[l as usize].push(k);
            }
        }
        for (c, ks) in by_part.iter().enumerate() {
            let take: Vec<usize> = if ks.len() > p.pixels_per_part {
                let mut s = sample(&mut rng, ks.len(), p.pixels_per_part).into_vec();
                s.sort_unstable();
                s.into_iter().map(|i| ks[i]).collect()
            } else {
                ks.clone()
            };
            for k in take {
                let w = f.person.w;
                pixels.push(Pixel {
                    frame: fi as u32,
                    u: (f.person.x0 + k % w) as f32,
                    v: (f.person.y0 + k / w) as f32,
                    z: f.person.depth[k],
                });
                labels.push(c as u8);
            }
        }
    }
    if pixels.is_empty() {
        anyhow::bail!("no training pixel with a part label (segmentation >= 0) and a depth");
    }
    let value = |f: &edge::baseline::DepthFeature, i: usize| {
        let px = pixels[i];
        f.eval(&frames[px.frame as usize].person, px.u, px.v, px.z)
    };
    let mut leaf = |idx: &[usize], _: &mut ChaCha8Rng| {
        let mut h = vec![0f32; parts];
        for &i in idx {
            h[labels[i] as usize] += 1.0;
        }
        let n = idx.len().max(1) as f32;
        h.iter_mut().for_each(|x| *x /= n);
        h
    };
    Ok(grow(
        pixels.len(),
        &value,
        Targets::Classes {
            labels: &labels,
            classes: parts,
        },
        &p.tree,
        &mut rng,
        &mut leaf,
    ))
}

impl ForestModel {
    /// The intrinsics as a [`Camera`].
    pub fn camera(&self) -> Camera {
        let [fx, fy, cx, cy] = self.camera;
        Camera { fx, fy, cx, cy }
    }

    /// Checks the model's structure (done by [`ForestModel::load`]).
    ///
    /// # Errors
    /// What is wrong.
    pub fn validate(&self) -> Result<(), BaselineError> {
        if self.trees.is_empty() || self.parts != JOINTS {
            return Err(BaselineError::Model(format!(
                "{} trees over {} parts; expected at least one tree over {JOINTS} parts",
                self.trees.len(),
                self.parts
            )));
        }
        for (t, tree) in self.trees.iter().enumerate() {
            tree.validate(|h| {
                if h.len() != self.parts || !h.iter().all(|x| x.is_finite() && *x >= 0.0) {
                    Err(format!(
                        "a histogram of {} values; expected {} non-negative",
                        h.len(),
                        self.parts
                    ))
                } else {
                    Ok(())
                }
            })
            .map_err(|e| BaselineError::Model(format!("tree {t}: {e}")))?;
        }
        if self.push_back.len() != self.parts || !self.push_back.iter().all(|x| x.is_finite()) {
            return Err(BaselineError::Model(format!(
                "{} push-back offsets; expected {} finite",
                self.push_back.len(),
                self.parts
            )));
        }
        let m = &self.meanshift;
        if !(m.bandwidth > 0.0 && m.bandwidth.is_finite() && m.push_back.is_finite()) {
            return Err(BaselineError::Model(
                "mean shift bandwidth must be positive and push-back finite".into(),
            ));
        }
        let cam_ok = self.camera.iter().all(|x| x.is_finite()) && self.camera[0] > 0.0;
        if !cam_ok || !self.mean_pose.iter().flatten().all(|x| x.is_finite()) {
            return Err(BaselineError::Model(
                "non-finite camera or mean pose".into(),
            ));
        }
        Ok(())
    }

    /// Saves the model (see the module docs for the format).
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn save(&self, path: &Path) -> Result<(), BaselineError> {
        write_model_file(path, RF_MAGIC, RF_FORMAT_VERSION, self)
    }

    /// Loads and checks a model.
    ///
    /// # Errors
    /// A missing, truncated, corrupt or foreign file, another format version, an invalid
    /// model: each named in the error.
    pub fn load(path: &Path) -> Result<Self, BaselineError> {
        let m: Self = read_model_file(path, RF_MAGIC, RF_FORMAT_VERSION, "RF model")?;
        m.validate().map_err(|e| BaselineError::File {
            path: path.display().to_string(),
            problem: e.to_string(),
        })?;
        Ok(m)
    }

    /// The mean part distribution of the pixel at (u, v) with depth z.
    pub fn classify(&self, img: &PersonDepth, u: f32, v: f32, z: f32, out: &mut [f32]) {
        out.iter_mut().for_each(|x| *x = 0.0);
        let k = 1.0 / self.trees.len() as f32;
        for t in &self.trees {
            if let Some(h) = t.leaf(|f| f.eval(img, u, v, z)) {
                for (o, x) in out.iter_mut().zip(h) {
                    *o += k * x;
                }
            }
        }
    }

    /// The most likely part of every person pixel (for pixel accuracy), crop layout, -1 off
    /// the person.
    pub fn label_pixels(&self, img: &PersonDepth) -> Vec<i8> {
        let mut probs = vec![0f32; self.parts];
        let mut out = vec![-1i8; img.depth.len()];
        for (k, &z) in img.depth.iter().enumerate() {
            if z > 0.0 {
                let (u, v) = ((img.x0 + k % img.w) as f32, (img.y0 + k / img.w) as f32);
                self.classify(img, u, v, z, &mut probs);
                out[k] = (0..self.parts)
                    .max_by(|&a, &b| probs[a].total_cmp(&probs[b]).then(b.cmp(&a)))
                    .unwrap_or(0) as i8;
            }
        }
        out
    }

    /// Estimates one person's joints (neck and torso from their own parts where found).
    ///
    /// # Errors
    /// Only for a model that fails [`ForestModel::validate`].
    pub fn estimate(&self, img: &PersonDepth) -> Result<ForestEstimate, BaselineError> {
        self.estimate_with(img, false)
    }

    /// As [`ForestModel::estimate`]; with `derive_midpoints`, the neck and torso are always
    /// derived from the shoulders and hips when those are found (ITOP's definitions of the two
    /// joints; a midpoint does not change when the sides are swapped).
    ///
    /// # Errors
    /// As [`ForestModel::estimate`].
    pub fn estimate_with(
        &self,
        img: &PersonDepth,
        derive_midpoints: bool,
    ) -> Result<ForestEstimate, BaselineError> {
        if self.trees.is_empty() || self.parts != JOINTS || self.push_back.len() != JOINTS {
            return Err(BaselineError::Model(
                "a forest of at least one tree over the 15 parts".into(),
            ));
        }
        let cam = self.camera();
        let ms = &self.meanshift;
        let mut points: Vec<Vec<[f32; 3]>> = vec![Vec::new(); self.parts];
        let mut weights: Vec<Vec<f32>> = vec![Vec::new(); self.parts];
        let mut probs = vec![0f32; self.parts];
        for (u, v, z) in img.pixels() {
            let (u, v) = (u as f32, v as f32);
            self.classify(img, u, v, z, &mut probs);
            for (c, &pc) in probs.iter().enumerate() {
                if pc > ms.prob_threshold {
                    points[c].push(cam.unproject(u, v, z));
                    weights[c].push(pc * z * z);
                }
            }
        }
        let mut joints: [Option<[f32; 3]>; JOINTS] = [None; JOINTS];
        let mut source = [JointSource::MeanPose; JOINTS];
        for c in 0..self.parts {
            if let Some(m) = densest_mode(&points[c], &weights[c], ms) {
                joints[c] = Some(push_back(m.at, self.push_back[c]));
                source[c] = JointSource::Part;
            }
        }
        let mid = |a: Option<[f32; 3]>, b: Option<[f32; 3]>| match (a, b) {
            (Some(a), Some(b)) => Some([0, 1, 2].map(|k| 0.5 * (a[k] + b[k]))),
            _ => None,
        };
        if joints[1].is_none() || derive_midpoints {
            if let Some(n) = mid(joints[2], joints[3]) {
                joints[1] = Some(n);
                source[1] = JointSource::Derived;
            }
        }
        if joints[8].is_none() || derive_midpoints {
            if let Some(t) = mid(joints[1], mid(joints[9], joints[10])) {
                joints[8] = Some(t);
                source[8] = JointSource::Derived;
            }
        }
        let fallback = place(&self.mean_pose, img.centroid(&cam));
        let mut out = [[0f32; 3]; JOINTS];
        for j in 0..JOINTS {
            out[j] = joints[j].unwrap_or(fallback[j]);
        }
        Ok(ForestEstimate {
            joints: out,
            source,
        })
    }
}
