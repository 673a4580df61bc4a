//! Random Tree Walk (Jung et al., CVPR 2015): the model, its inference and its file.
//!
//! This module owns the RTW model as the unit runs it: one regression tree per joint whose
//! leaves hold K representative unit directions towards the joint (k-means centres of the
//! training directions, with their shares as probabilities), and the walk. A joint's walk
//! starts at its parent's estimate in the kinematic tree ([`WALK_ORDER`], [`WALK_PARENT`]; the
//! torso starts at the person's foreground centroid); each step evaluates the tree at the
//! current 3D point (depth-difference features with offsets normalised by the point's depth),
//! draws one of the reached leaf's directions by its probability and moves `step` metres
//! along it; the estimate is the mean of the positions after each step.
//!
//! Training is in `tools::baseline::rtw`. The file (`.rtw`) is the container of
//! [`super::write_model_file`] with magic `CPRTW\0\0\0` and version [`RTW_FORMAT_VERSION`]
//! around the postcard encoding of [`RtwModel`]; loading checks every tree, so a model that
//! loads never panics at inference.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{read_model_file, write_model_file, BaselineError, PersonDepth, Tree};
use crate::image::Camera;
use crate::model::config::JOINTS;
use crate::model::input::Pose;

/// Magic of `.rtw` files.
pub const RTW_MAGIC: &[u8; 8] = b"CPRTW\0\0\0";
/// Version of the `.rtw` format this build reads and writes.
pub const RTW_FORMAT_VERSION: u32 = 1;

/// The order in which joints are walked (the ITOP authors' kinematic order: torso, neck,
/// head, hips, shoulders, elbows, hands, knees, feet).
pub const WALK_ORDER: [usize; JOINTS] = [8, 1, 0, 9, 10, 2, 3, 4, 5, 6, 7, 11, 12, 13, 14];
/// Parent of each joint of [`WALK_ORDER`] (same position), `None` for the torso.
pub const WALK_PARENT: [Option<usize>; JOINTS] = [
    None,
    Some(8),
    Some(1),
    Some(8),
    Some(8),
    Some(1),
    Some(1),
    Some(2),
    Some(3),
    Some(4),
    Some(5),
    Some(9),
    Some(10),
    Some(11),
    Some(12),
];

/// A leaf: representative unit directions towards the joint and their probabilities.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DirectionLeaf {
    /// Unit vectors (or zero where the cluster's directions cancel out), camera frame.
    pub directions: Vec<[f32; 3]>,
    /// Cumulative probabilities, ascending, the last one 1.
    pub cumulative: Vec<f32>,
}

impl DirectionLeaf {
    /// A leaf from directions and their (non-negative, not all zero) weights.
    pub fn new(directions: Vec<[f32; 3]>, weights: &[f32]) -> Self {
        let total: f32 = weights.iter().sum();
        let mut acc = 0.0;
        let mut cumulative: Vec<f32> = weights
            .iter()
            .map(|w| {
                acc += w / total;
                acc
            })
            .collect();
        if let Some(last) = cumulative.last_mut() {
            *last = 1.0;
        }
        Self {
            directions,
            cumulative,
        }
    }

    /// The direction for a uniform draw `r` in [0, 1).
    #[inline]
    pub fn pick(&self, r: f32) -> [f32; 3] {
        let k = self.cumulative.partition_point(|&c| c <= r);
        // An empty leaf (refused by `validate`) does not move the walk.
        self.directions
            .get(k.min(self.directions.len().saturating_sub(1)))
            .copied()
            .unwrap_or([0.0; 3])
    }

    fn check(&self) -> Result<(), String> {
        if self.directions.is_empty() || self.directions.len() != self.cumulative.len() {
            return Err(format!(
                "{} directions and {} probabilities",
                self.directions.len(),
                self.cumulative.len()
            ));
        }
        if !self.directions.iter().flatten().all(|x| x.is_finite()) {
            return Err("non-finite direction".into());
        }
        let mut prev = 0.0;
        for &c in &self.cumulative {
            if !(c >= prev && c <= 1.0) {
                return Err("cumulative probabilities not ascending in [0, 1]".into());
            }
            prev = c;
        }
        if prev != 1.0 {
            return Err("cumulative probabilities do not end at 1".into());
        }
        Ok(())
    }
}

/// Settings of the walk (test time).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WalkParams {
    /// Steps per joint (ITOP authors: 300).
    pub steps: u32,
    /// Step length, metres (ITOP authors: 3 cm).
    pub step: f32,
}

impl Default for WalkParams {
    fn default() -> Self {
        Self {
            steps: 300,
            step: 0.03,
        }
    }
}

/// The trained model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RtwModel {
    /// One tree per joint, ITOP joint order.
    pub trees: Vec<Tree<DirectionLeaf>>,
    /// The walk's default settings.
    pub walk: WalkParams,
    /// Mean of (joints - foreground centroid) over the training frames (the mean-pose
    /// baseline, and where a walk would start if the torso had no tree).
    pub mean_pose: Pose,
    /// Camera intrinsics of the training frames.
    pub camera: [f32; 4],
    /// Free-form description of the training run (settings, data, seed).
    pub provenance: String,
}

/// One person's RTW estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct RtwEstimate {
    /// Joints, camera frame, metres, ITOP order.
    pub joints: Pose,
    /// Where the torso walk started (the foreground centroid).
    pub start: [f32; 3],
}

impl RtwModel {
    /// The intrinsics as a [`Camera`].
    pub fn camera(&self) -> Camera {
        let [fx, fy, cx, cy] = self.camera;
        Camera { fx, fy, cx, cy }
    }

    /// Checks the model's structure (done by [`RtwModel::load`]).
    ///
    /// # Errors
    /// What is wrong.
    pub fn validate(&self) -> Result<(), BaselineError> {
        if self.trees.len() != JOINTS {
            return Err(BaselineError::Model(format!(
                "{} trees; expected one per joint ({JOINTS})",
                self.trees.len()
            )));
        }
        for (j, t) in self.trees.iter().enumerate() {
            t.validate(DirectionLeaf::check)
                .map_err(|e| BaselineError::Model(format!("tree of joint {j}: {e}")))?;
        }
        let w = self.walk;
        if w.steps == 0 || !(w.step.is_finite() && w.step > 0.0) {
            return Err(BaselineError::Model(format!(
                "walk of {} steps of {} m",
                w.steps, w.step
            )));
        }
        let finite = self.camera.iter().all(|x| x.is_finite())
            && self.camera[0] > 0.0
            && self.camera[1] > 0.0;
        if !finite || !self.mean_pose.iter().flatten().all(|x| x.is_finite()) {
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
        write_model_file(path, RTW_MAGIC, RTW_FORMAT_VERSION, self)
    }

    /// Loads and checks a model.
    ///
    /// # Errors
    /// A missing, truncated, corrupt or foreign file, another format version, an invalid
    /// model: each named in the error.
    pub fn load(path: &Path) -> Result<Self, BaselineError> {
        let m: Self = read_model_file(path, RTW_MAGIC, RTW_FORMAT_VERSION, "RTW model")?;
        m.validate().map_err(|e| BaselineError::File {
            path: path.display().to_string(),
            problem: e.to_string(),
        })?;
        Ok(m)
    }

    /// The direction leaf joint `j`'s tree reaches at 3D point `p` (camera frame).
    #[inline]
    fn leaf_at(
        &self,
        j: usize,
        img: &PersonDepth,
        cam: &Camera,
        p: [f32; 3],
    ) -> Option<&DirectionLeaf> {
        // Points at or behind the camera plane are clamped in front of it: features need z > 0.
        let z = p[2].max(0.05);
        let (u, v) = cam.project([p[0], p[1], z]);
        // `validate` guarantees a leaf for every query of a loaded model.
        self.trees.get(j)?.leaf(|f| f.eval(img, u, v, z))
    }

    /// Walks joint `j` from `start`: returns the mean of the positions after each step (a
    /// joint without a tree, or a malformed tree, stays at `start`).
    pub fn walk_joint(
        &self,
        j: usize,
        img: &PersonDepth,
        start: [f32; 3],
        walk: &WalkParams,
        rng: &mut ChaCha8Rng,
    ) -> [f32; 3] {
        let cam = self.camera();
        let mut p = start;
        let mut sum = [0f64; 3];
        for _ in 0..walk.steps {
            let r = rng.random::<f32>();
            let d = self
                .leaf_at(j, img, &cam, p)
                .map_or([0.0; 3], |l| l.pick(r));
            for a in 0..3 {
                p[a] += walk.step * d[a];
                sum[a] += f64::from(p[a]);
            }
        }
        sum.map(|s| (s / f64::from(walk.steps.max(1))) as f32)
    }

    /// Estimates one person's joints with the model's walk settings; `seed` fixes the walk.
    ///
    /// # Errors
    /// Only for a model that fails [`RtwModel::validate`].
    pub fn estimate(&self, img: &PersonDepth, seed: u64) -> Result<RtwEstimate, BaselineError> {
        self.estimate_with(img, seed, &self.walk)
    }

    /// As [`RtwModel::estimate`] with other walk settings.
    ///
    /// # Errors
    /// An invalid model or walk settings.
    pub fn estimate_with(
        &self,
        img: &PersonDepth,
        seed: u64,
        walk: &WalkParams,
    ) -> Result<RtwEstimate, BaselineError> {
        if self.trees.len() != JOINTS || walk.steps == 0 || !walk.step.is_finite() {
            return Err(BaselineError::Model(
                "a model with one tree per joint and a walk of at least one finite step".into(),
            ));
        }
        let start = img.centroid(&self.camera());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut joints = [[0f32; 3]; JOINTS];
        for (k, &j) in WALK_ORDER.iter().enumerate() {
            let from = WALK_PARENT[k].map_or(start, |p| joints[p]);
            joints[j] = self.walk_joint(j, img, from, walk, &mut rng);
        }
        Ok(RtwEstimate { joints, start })
    }
}

#[cfg(test)]
mod tests {
    use super::super::{DepthFeature, Node};
    use super::*;

    /// A tree that points along +X where the query is on the person and along -X elsewhere:
    /// a walk settles on the person's right edge.
    fn edge_tree() -> Tree<DirectionLeaf> {
        Tree {
            nodes: vec![
                Node::Split {
                    feature: DepthFeature {
                        t1: [0.0, 0.0],
                        t2: [0.0, 0.0],
                        own_depth: true,
                    },
                    threshold: 10.0,
                    left: 1,
                    right: 2,
                },
                // On the person (depth - z small): move towards +X.
                Node::Leaf(DirectionLeaf::new(vec![[1.0, 0.0, 0.0]], &[1.0])),
                // Off the person (background - z large): move towards -X.
                Node::Leaf(DirectionLeaf::new(vec![[-1.0, 0.0, 0.0]], &[1.0])),
            ],
        }
    }

    #[test]
    fn a_walk_converges_to_the_boundary_it_is_pushed_towards() {
        let cam = Camera::ITOP;
        let (w, h) = (320, 240);
        let z = 2.0;
        // The person covers columns < 200; column 200 at 2 m is X = 40 * 2 / f.
        let d: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 200 { z } else { 0.0 })
            .collect();
        let img = PersonDepth::new(&d, w, h, |_| true).unwrap();
        let model = RtwModel {
            trees: vec![edge_tree(); JOINTS],
            walk: WalkParams {
                steps: 400,
                step: 0.01,
            },
            mean_pose: [[0.0; 3]; JOINTS],
            camera: [cam.fx, cam.fy, cam.cx, cam.cy],
            provenance: String::new(),
        };
        model.validate().unwrap();
        let target_x = (199.5 - cam.cx) * z / cam.fx;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // Starting 1 m to either side, the walk reaches the edge and oscillates on it.
        for x0 in [target_x - 1.0, target_x + 1.0] {
            let p = model.walk_joint(0, &img, [x0, 0.0, z], &model.walk, &mut rng);
            let travel = 1.0 / 0.01;
            // The mean includes the approach (100 of 400 steps), so bound it accordingly.
            let bound = 0.5 * travel / 400.0 + 0.02;
            assert!((p[0] - target_x).abs() < bound, "{x0}: {p:?} vs {target_x}");
            assert_eq!(p[1], 0.0);
        }
        // A longer walk gets closer still: the approach weighs less in the mean.
        let long = WalkParams {
            steps: 4000,
            step: 0.01,
        };
        let p = model.walk_joint(0, &img, [target_x - 1.0, 0.0, z], &long, &mut rng);
        assert!((p[0] - target_x).abs() < 0.02, "{p:?}");
    }

    #[test]
    fn leaves_pick_directions_by_probability() {
        let l = DirectionLeaf::new(vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], &[3.0, 1.0]);
        assert_eq!(l.pick(0.0), [1.0, 0.0, 0.0]);
        assert_eq!(l.pick(0.74), [1.0, 0.0, 0.0]);
        assert_eq!(l.pick(0.76), [0.0, 1.0, 0.0]);
        assert_eq!(l.pick(0.999), [0.0, 1.0, 0.0]);
    }

    #[test]
    fn invalid_models_are_refused() {
        let cam = Camera::ITOP;
        let mut m = RtwModel {
            trees: vec![edge_tree(); JOINTS],
            walk: WalkParams::default(),
            mean_pose: [[0.0; 3]; JOINTS],
            camera: [cam.fx, cam.fy, cam.cx, cam.cy],
            provenance: String::new(),
        };
        m.validate().unwrap();
        m.trees[3].nodes[0] = Node::Split {
            feature: DepthFeature {
                t1: [0.0; 2],
                t2: [0.0; 2],
                own_depth: false,
            },
            threshold: 0.0,
            left: 0,
            right: 9,
        };
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("joint 3"), "{e}");
        m.trees.pop();
        assert!(m.validate().is_err());
    }
}
