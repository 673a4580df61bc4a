//! Growing one decision tree over depth-difference features: the shared training machinery
//! of both baselines.
//!
//! This module owns the random candidate features, the split search and the recursion. At
//! each node, `candidates` random [`DepthFeature`]s are drawn; each is evaluated on up to
//! `max_node_samples` of the node's samples (a seeded random subset, as Shotton et al. do to
//! bound the cost of large nodes), `thresholds` of its values drawn at random are the candidate
//! thresholds, and the split with the largest impurity decrease wins (entropy of the part
//! labels for the forest, the sum of squared deviations of the unit directions for RTW). Ties
//! go to the first candidate, features are scored in parallel (rayon) but reduced in order,
//! so a seed gives a bit-identical tree for any thread count.

use edge::baseline::{DepthFeature, Node, Tree};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Settings of one tree.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TreeParams {
    /// Random features tried per node.
    pub candidates: usize,
    /// Thresholds tried per feature.
    pub thresholds: usize,
    /// Largest feature offset per axis, pixel-metres (divided by the query depth).
    pub max_offset: f32,
    /// Share of features that compare one probe with the query's own depth.
    pub own_depth_share: f32,
    /// Deepest node (root = 0).
    pub max_depth: usize,
    /// Fewest samples a child may get.
    pub min_leaf: usize,
    /// Most samples a node's split search looks at.
    pub max_node_samples: usize,
}

/// What the samples are labelled with.
#[derive(Debug, Clone, Copy)]
pub enum Targets<'a> {
    /// Class labels `0..classes` (the forest's body parts).
    Classes {
        /// One label per sample.
        labels: &'a [u8],
        /// Number of classes.
        classes: usize,
    },
    /// Unit directions (RTW).
    Directions(&'a [[f32; 3]]),
}

impl Targets<'_> {
    fn dim(&self) -> usize {
        match self {
            Targets::Classes { classes, .. } => *classes,
            Targets::Directions(_) => 4,
        }
    }

    #[inline]
    fn add(&self, stats: &mut [f64], i: usize) {
        match self {
            Targets::Classes { labels, .. } => stats[labels[i] as usize] += 1.0,
            Targets::Directions(d) => {
                stats[0] += 1.0;
                for a in 0..3 {
                    stats[1 + a] += f64::from(d[i][a]);
                }
            }
        }
    }

    fn count(&self, stats: &[f64]) -> f64 {
        match self {
            Targets::Classes { .. } => stats.iter().sum(),
            Targets::Directions(_) => stats[0],
        }
    }

    /// Impurity times sample count: n * entropy, or the sum of squared deviations.
    fn cost(&self, stats: &[f64]) -> f64 {
        let n = self.count(stats);
        if n <= 0.0 {
            return 0.0;
        }
        match self {
            Targets::Classes { .. } => {
                n * n.ln()
                    - stats
                        .iter()
                        .filter(|&&c| c > 0.0)
                        .map(|&c| c * c.ln())
                        .sum::<f64>()
            }
            Targets::Directions(_) => {
                let s2: f64 = stats[1..4].iter().map(|s| s * s).sum();
                (n - s2 / n).max(0.0)
            }
        }
    }

    fn stats_of(&self, idx: &[usize]) -> Vec<f64> {
        let mut s = vec![0.0; self.dim()];
        for &i in idx {
            self.add(&mut s, i);
        }
        s
    }
}

/// A random feature.
pub fn random_feature(rng: &mut ChaCha8Rng, p: &TreeParams) -> DepthFeature {
    let mut off = || {
        [
            rng.random_range(-p.max_offset..=p.max_offset),
            rng.random_range(-p.max_offset..=p.max_offset),
        ]
    };
    let (t1, t2) = (off(), off());
    DepthFeature {
        t1,
        t2,
        own_depth: rng.random::<f32>() < p.own_depth_share,
    }
}

/// Grows a tree over samples `0..n`. `value(f, i)` is feature `f` of sample `i`;
/// `make_leaf(samples, rng)` makes the leaf of a node's samples.
pub fn grow<L, V, M>(
    n: usize,
    value: &V,
    targets: Targets<'_>,
    p: &TreeParams,
    rng: &mut ChaCha8Rng,
    make_leaf: &mut M,
) -> Tree<L>
where
    V: Fn(&DepthFeature, usize) -> f32 + Sync,
    M: FnMut(&[usize], &mut ChaCha8Rng) -> L,
{
    let idx: Vec<usize> = (0..n).collect();
    let mut nodes = Vec::new();
    let mut g = Grower {
        value,
        targets,
        p,
        make_leaf,
    };
    g.build(&idx, 0, rng, &mut nodes);
    Tree { nodes }
}

struct Grower<'a, V, M> {
    value: &'a V,
    targets: Targets<'a>,
    p: &'a TreeParams,
    make_leaf: &'a mut M,
}

/// The best split of one candidate feature: (gain, threshold).
type Scored = Option<(f64, f32)>;

impl<V, M> Grower<'_, V, M>
where
    V: Fn(&DepthFeature, usize) -> f32 + Sync,
{
    fn build<L>(
        &mut self,
        idx: &[usize],
        depth: usize,
        rng: &mut ChaCha8Rng,
        nodes: &mut Vec<Node<L>>,
    ) -> u32
    where
        M: FnMut(&[usize], &mut ChaCha8Rng) -> L,
    {
        let me = nodes.len();
        let split = if depth < self.p.max_depth && idx.len() >= 2 * self.p.min_leaf.max(1) {
            self.best_split(idx, rng)
        } else {
            None
        };
        let Some((feature, threshold)) = split else {
            nodes.push(Node::Leaf((self.make_leaf)(idx, rng)));
            return me as u32;
        };
        // Stable partition: deterministic child order.
        let (l, r): (Vec<usize>, Vec<usize>) = idx
            .iter()
            .copied()
            .partition(|&i| (self.value)(&feature, i) < threshold);
        if l.is_empty() || r.is_empty() {
            nodes.push(Node::Leaf((self.make_leaf)(idx, rng)));
            return me as u32;
        }
        nodes.push(Node::Split {
            feature,
            threshold,
            left: 0,
            right: 0,
        });
        let left = self.build(&l, depth + 1, rng, nodes);
        let right = self.build(&r, depth + 1, rng, nodes);
        if let Node::Split {
            left: nl,
            right: nr,
            ..
        } = &mut nodes[me]
        {
            *nl = left;
            *nr = right;
        }
        me as u32
    }

    fn best_split(&self, idx: &[usize], rng: &mut ChaCha8Rng) -> Option<(DepthFeature, f32)> {
        let t = self.targets;
        let parent = t.stats_of(idx);
        let parent_cost = t.cost(&parent);
        if parent_cost <= 1e-9 {
            return None;
        }
        let sub: Vec<usize> = if idx.len() > self.p.max_node_samples {
            let mut s: Vec<usize> = sample(rng, idx.len(), self.p.max_node_samples)
                .into_iter()
                .map(|k| idx[k])
                .collect();
            s.sort_unstable();
            s
        } else {
            idx.to_vec()
        };
        let scale = idx.len() as f64 / sub.len() as f64;
        let sub_stats = t.stats_of(&sub);
        let sub_cost = t.cost(&sub_stats);
        let min_leaf = self.p.min_leaf as f64 / scale;
        let cands: Vec<(DepthFeature, u64)> = (0..self.p.candidates)
            .map(|_| (random_feature(rng, self.p), rng.random()))
            .collect();
        let (value, p) = (self.value, self.p);
        let scored: Vec<Scored> = cands
            .par_iter()
            .map(|(f, seed)| {
                let values: Vec<f32> = sub.iter().map(|&i| value(f, i)).collect();
                score_feature(t, p, &values, *seed, &sub, &sub_stats, sub_cost, min_leaf)
            })
            .collect();
        let mut best: Option<(f64, usize, f32)> = None;
        for (k, s) in scored.into_iter().enumerate() {
            if let Some((gain, thr)) = s {
                if gain > 1e-12 && best.is_none_or(|(g, _, _)| gain > g) {
                    best = Some((gain, k, thr));
                }
            }
        }
        best.map(|(_, k, thr)| (cands[k].0, thr))
    }
}

#[allow(clippy::too_many_arguments)]
fn score_feature(
    t: Targets<'_>,
    p: &TreeParams,
    values: &[f32],
    seed: u64,
    sub: &[usize],
    total: &[f64],
    total_cost: f64,
    min_leaf: f64,
) -> Scored {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut thr: Vec<f32> = (0..p.thresholds)
        .map(|_| values[rng.random_range(0..values.len())])
        .collect();
    thr.sort_unstable_by(f32::total_cmp);
    thr.dedup();
    let d = t.dim();
    // bins[b]: samples with exactly b thresholds <= their value, i.e. left of thr[b..].
    let mut bins = vec![0.0f64; (thr.len() + 1) * d];
    for (k, &v) in values.iter().enumerate() {
        let b = thr.partition_point(|&x| x <= v);
        t.add(&mut bins[b * d..(b + 1) * d], sub[k]);
    }
    let mut left = vec![0.0f64; d];
    let mut right = vec![0.0f64; d];
    let mut best: Scored = None;
    for (b, &th) in thr.iter().enumerate() {
        // Left of thr[b] (value < thr[b]) = bins 0..=b.
        for (l, x) in left.iter_mut().zip(&bins[b * d..(b + 1) * d]) {
            *l += x;
        }
        for ((r, tot), l) in right.iter_mut().zip(total).zip(&left) {
            *r = tot - l;
        }
        let (nl, nr) = (t.count(&left), t.count(&right));
        if nl < min_leaf.max(1.0) || nr < min_leaf.max(1.0) {
            continue;
        }
        let gain = total_cost - t.cost(&left) - t.cost(&right);
        if best.is_none_or(|(g, _)| gain > g) {
            best = Some((gain, th));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn impurities_are_the_known_values() {
        let labels = [0u8, 0, 1, 1];
        let t = Targets::Classes {
            labels: &labels,
            classes: 2,
        };
        let s = t.stats_of(&[0, 1, 2, 3]);
        assert!((t.cost(&s) - 4.0 * 2f64.ln()).abs() < 1e-12);
        assert_eq!(t.cost(&t.stats_of(&[0, 1])), 0.0);
        let d = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let t = Targets::Directions(&d);
        // Two opposite unit vectors: mean 0, squared deviations 1 + 1.
        assert!((t.cost(&t.stats_of(&[0, 1])) - 2.0).abs() < 1e-12);
        assert!(t.cost(&t.stats_of(&[0, 2])).abs() < 1e-12);
    }
}
