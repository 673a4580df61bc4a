//! Training the Random Tree Walk model (Jung et al. 2015) of `edge::baseline::rtw`.
//!
//! This module owns how the per-joint regression trees are made. For every frame and joint,
//! `samples_per_joint` 3D points are drawn around the true joint (uniform direction in the
//! image plane at a uniform radius up to `offset_px` pixels at the joint's depth, and a
//! uniform depth offset up to `offset_depth` metres); each sample's target is the unit
//! direction from it to the joint. A tree per joint is grown on these samples
//! ([`super::features::grow`], sum of squared direction deviations as impurity, `min_leaf`
//! samples per leaf, no depth limit beyond a guard), and each leaf keeps the k-means centres
//! (K = `clusters`) of its samples' directions, weighted by cluster size. Joints train in
//! parallel (rayon), each from its own ChaCha8 stream of the seed: same seed, same model, bit
//! for bit, at any thread count.

use edge::baseline::rtw::{DirectionLeaf, RtwModel, WalkParams};
use edge::baseline::Tree;
use edge::image::Camera;
use edge::model::config::JOINTS;
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::features::{grow, Targets, TreeParams};
use super::{camera_array, mean_pose, BaselineFrame};

/// Settings of RTW training (defaults: the ITOP authors' code, see `docs/baselines.md`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RtwTrainParams {
    /// Tree growing.
    pub tree: TreeParams,
    /// Samples per joint per frame.
    pub samples_per_joint: usize,
    /// Largest image-plane offset of a sample from its joint, pixels at the joint's depth.
    pub offset_px: f32,
    /// Largest depth offset of a sample from its joint, metres.
    pub offset_depth: f32,
    /// Directions kept per leaf (k-means centres).
    pub clusters: usize,
    /// k-means iterations.
    pub kmeans_iters: usize,
    /// Most samples a leaf's k-means looks at.
    pub kmeans_samples: usize,
    /// The walk stored with the model.
    pub walk: WalkParams,
    /// Seed.
    pub seed: u64,
}

impl Default for RtwTrainParams {
    fn default() -> Self {
        Self {
            tree: TreeParams {
                candidates: 500,
                thresholds: 20,
                max_offset: 150.0,
                own_depth_share: 0.5,
                max_depth: 64,
                min_leaf: 400,
                max_node_samples: 4000,
            },
            samples_per_joint: 500,
            offset_px: 60.0,
            offset_depth: 0.3,
            clusters: 20,
            kmeans_iters: 10,
            kmeans_samples: 2000,
            walk: WalkParams::default(),
            seed: 1,
        }
    }
}

/// One training point: where it is and which frame it belongs to.
#[derive(Debug, Clone, Copy)]
struct Point {
    frame: u32,
    u: f32,
    v: f32,
    z: f32,
}

/// Trains the model on `frames` (at least one).
///
/// # Errors
/// No frames, or settings that cannot work (no samples, no clusters).
pub fn train(frames: &[BaselineFrame], p: &RtwTrainParams) -> anyhow::Result<RtwModel> {
    if frames.is_empty() {
        anyhow::bail!("RTW training needs at least one frame");
    }
    if p.samples_per_joint == 0 || p.clusters == 0 || p.tree.candidates == 0 {
        anyhow::bail!("RTW training needs samples, clusters and candidate features (all > 0)");
    }
    let camera = Camera::ITOP;
    let trees: Vec<Tree<DirectionLeaf>> = (0..JOINTS)
        .into_par_iter()
        .map(|j| train_joint(frames, j, p, &camera))
        .collect();
    let model = RtwModel {
        trees,
        walk: p.walk,
        mean_pose: mean_pose(frames),
        camera: camera_array(&camera),
        provenance: format!(
            "RTW trained on {} frames; {}",
            frames.len(),
            serde_json::to_string(p).unwrap_or_default()
        ),
    };
    model.validate()?;
    Ok(model)
}

fn train_joint(
    frames: &[BaselineFrame],
    j: usize,
    p: &RtwTrainParams,
    cam: &Camera,
) -> Tree<DirectionLeaf> {
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    rng.set_stream(j as u64);
    let mut points = Vec::with_capacity(frames.len() * p.samples_per_joint);
    let mut dirs = Vec::with_capacity(points.capacity());
    for (fi, f) in frames.iter().enumerate() {
        let joint = f.joints[j];
        let radius = p.offset_px * joint[2].max(0.1) / cam.fx;
        for _ in 0..p.samples_per_joint {
            let a = rng.random_range(0.0..std::f32::consts::TAU);
            let r = radius * rng.random::<f32>();
            let dz = p.offset_depth * rng.random_range(-1.0f32..=1.0);
            let q = [
                joint[0] + r * a.cos(),
                joint[1] + r * a.sin(),
                (joint[2] + dz).max(0.1),
            ];
            let d = [joint[0] - q[0], joint[1] - q[1], joint[2] - q[2]];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if n < 1e-6 {
                continue;
            }
            let (u, v) = cam.project(q);
            points.push(Point {
                frame: fi as u32,
                u,
                v,
                z: q[2],
            });
            dirs.push(d.map(|x| x / n));
        }
    }
    let value = |f: &edge::baseline::DepthFeature, i: usize| {
        let pt = points[i];
        f.eval(&frames[pt.frame as usize].person, pt.u, pt.v, pt.z)
    };
    let mut leaf = |idx: &[usize], rng: &mut ChaCha8Rng| direction_leaf(&dirs, idx, p, rng);
    grow(
        points.len(),
        &value,
        Targets::Directions(&dirs),
        &p.tree,
        &mut rng,
        &mut leaf,
    )
}

/// The k-means centres of the leaf's directions, normalised, weighted by cluster size.
fn direction_leaf(
    dirs: &[[f32; 3]],
    idx: &[usize],
    p: &RtwTrainParams,
    rng: &mut ChaCha8Rng,
) -> DirectionLeaf {
    let pts: Vec<[f32; 3]> = if idx.len() > p.kmeans_samples {
        let mut k: Vec<usize> = sample(rng, idx.len(), p.kmeans_samples).into_vec();
        k.sort_unstable();
        k.into_iter().map(|k| dirs[idx[k]]).collect()
    } else {
        idx.iter().map(|&i| dirs[i]).collect()
    };
    if pts.is_empty() {
        return DirectionLeaf::new(vec![[0.0; 3]], &[1.0]);
    }
    let (centres, counts) = kmeans(&pts, p.clusters, p.kmeans_iters, rng);
    let mut out = Vec::new();
    let mut w = Vec::new();
    for (c, n) in centres.into_iter().zip(counts) {
        if n == 0 {
            continue;
        }
        let len = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        out.push(if len > 1e-6 {
            c.map(|x| x / len)
        } else {
            [0.0; 3]
        });
        w.push(n as f32);
    }
    DirectionLeaf::new(out, &w)
}

fn d2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// Lloyd's k-means with k-means++ seeding: centres and cluster sizes.
pub fn kmeans(
    pts: &[[f32; 3]],
    k: usize,
    iters: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<[f32; 3]>, Vec<usize>) {
    let k = k.min(pts.len()).max(1);
    let mut centres = vec![pts[rng.random_range(0..pts.len())]];
    let mut near: Vec<f32> = pts.iter().map(|p| d2(p, &centres[0])).collect();
    while centres.len() < k {
        let total: f32 = near.iter().sum();
        if total <= 0.0 {
            break;
        }
        let mut r = rng.random::<f32>() * total;
        let mut pick = pts.len() - 1;
        for (i, &d) in near.iter().enumerate() {
            if r < d {
                pick = i;
                break;
            }
            r -= d;
        }
        let c = pts[pick];
        for (n, p) in near.iter_mut().zip(pts) {
            *n = n.min(d2(p, &c));
        }
        centres.push(c);
    }
    let mut assign = vec![0usize; pts.len()];
    for _ in 0..iters.max(1) {
        for (a, p) in assign.iter_mut().zip(pts) {
            *a = (0..centres.len())
                .min_by(|&x, &y| d2(p, &centres[x]).total_cmp(&d2(p, &centres[y])))
                .unwrap_or(0);
        }
        let mut sums = vec![[0f64; 3]; centres.len()];
        let mut counts = vec![0usize; centres.len()];
        for (&a, p) in assign.iter().zip(pts) {
            counts[a] += 1;
            for d in 0..3 {
                sums[a][d] += f64::from(p[d]);
            }
        }
        for ((c, s), &n) in centres.iter_mut().zip(&sums).zip(&counts) {
            if n > 0 {
                *c = s.map(|v| (v / n as f64) as f32);
            }
        }
    }
    let mut counts = vec![0usize; centres.len()];
    for &a in &assign {
        counts[a] += 1;
    }
    (centres, counts)
}
