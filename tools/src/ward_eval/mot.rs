//! Multi-object tracking metrics from their papers' definitions: CLEAR-MOT (Bernardin and
//! Stiefelhagen, "Evaluating Multiple Object Tracking Performance: The CLEAR MOT Metrics",
//! 2008) and the identity measures IDF1 / IDP / IDR (Ristani et al., "Performance Measures and
//! a Data Set for Multi-Target, Multi-Camera Tracking", 2016).
//!
//! Per frame, [`MotAccumulator::update`] takes the ground-truth objects, the tracker's
//! hypotheses and their distances (NaN: farther than the match threshold, never a pair):
//! 1. an object's last correspondence is kept while that hypothesis is present and within the
//!    threshold (the paper keeps the previous frame's; like py-motmetrics, an object missed
//!    for a while that comes back beside its hypothesis keeps it too);
//! 2. the remaining objects and hypotheses are paired by a minimum-cost assignment among the
//!    valid pairs (as many pairs as possible, then the least total distance);
//! 3. a pair whose object was last paired with another hypothesis is an identity switch.
//!
//! Unpaired objects are misses, unpaired hypotheses false positives. MOTA = 1 − (misses +
//! false positives + switches) / objects; MOTP = mean distance of the pairs. The identity
//! measures pair whole trajectories once for the sequence (the pairing that maximises the
//! frames where paired trajectories are within the threshold, IDTP); IDF1 = 2 IDTP / (objects
//! + hypotheses, counted per frame).

use std::collections::BTreeMap;

use host::fusion::hungarian::assign;
use serde::Serialize;

/// One frame: ground-truth object ids, hypothesis ids and their distances (row-major,
/// objects × hypotheses; NaN where a pair is not allowed).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MotFrame {
    /// Ground-truth object ids present in the frame.
    pub objects: Vec<u64>,
    /// Hypothesis (track) ids present in the frame.
    pub hypotheses: Vec<u64>,
    /// `objects.len() × hypotheses.len()` distances, NaN beyond the threshold.
    pub distances: Vec<f64>,
}

impl MotFrame {
    /// A frame of floor positions paired by Euclidean distance, valid below `threshold`.
    pub fn from_positions(
        objects: &[(u64, [f64; 2])],
        hypotheses: &[(u64, [f64; 2])],
        threshold: f64,
    ) -> Self {
        let mut distances = Vec::with_capacity(objects.len() * hypotheses.len());
        for (_, o) in objects {
            for (_, h) in hypotheses {
                let d = (o[0] - h[0]).hypot(o[1] - h[1]);
                distances.push(if d < threshold { d } else { f64::NAN });
            }
        }
        MotFrame {
            objects: objects.iter().map(|(id, _)| *id).collect(),
            hypotheses: hypotheses.iter().map(|(id, _)| *id).collect(),
            distances,
        }
    }

    fn distance(&self, i: usize, j: usize) -> f64 {
        self.distances[i * self.hypotheses.len() + j]
    }
}

/// What a frame's pairing counted, for callers that want per-frame detail.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounts {
    /// Objects paired with their previous hypothesis or a new one.
    pub matches: u64,
    /// Pairs whose object was last paired with another hypothesis.
    pub switches: u64,
    /// Objects left unpaired.
    pub misses: u64,
    /// Hypotheses left unpaired.
    pub false_positives: u64,
}

/// The summary of a sequence.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MotSummary {
    /// Frames.
    pub frames: u64,
    /// Ground-truth objects over all frames.
    pub objects: u64,
    /// Hypotheses over all frames.
    pub hypotheses: u64,
    /// Pairs (including switches).
    pub matches: u64,
    /// Identity switches.
    pub switches: u64,
    /// Misses (false negatives).
    pub misses: u64,
    /// False positives.
    pub false_positives: u64,
    /// 1 − (misses + false positives + switches) / objects.
    pub mota: f64,
    /// Mean distance of the pairs (the unit of the distances).
    pub motp: f64,
    /// Frames where globally paired trajectories are within the threshold.
    pub idtp: u64,
    /// Hypothesis frames not so paired.
    pub idfp: u64,
    /// Object frames not so paired.
    pub idfn: u64,
    /// 2 IDTP / (2 IDTP + IDFP + IDFN).
    pub idf1: f64,
    /// IDTP / (IDTP + IDFP).
    pub idp: f64,
    /// IDTP / (IDTP + IDFN).
    pub idr: f64,
    /// Distinct ground-truth objects.
    pub unique_objects: u64,
    /// Distinct hypotheses.
    pub unique_hypotheses: u64,
}

/// Accumulates frames of one sequence.
#[derive(Debug, Clone, Default)]
pub struct MotAccumulator {
    frame: u64,
    /// Per object: the hypothesis it was last paired with.
    last: BTreeMap<u64, u64>,
    counts: FrameCounts,
    objects: u64,
    hypotheses: u64,
    distance_sum: f64,
    /// Frames per object and per hypothesis.
    object_frames: BTreeMap<u64, u64>,
    hypothesis_frames: BTreeMap<u64, u64>,
    /// Frames where (object, hypothesis) were within the threshold.
    together: BTreeMap<(u64, u64), u64>,
    /// The last frame's pairs (object, hypothesis).
    pairs: Vec<(u64, u64)>,
}

/// Leaving an object unpaired costs more than any set of valid pairs, so the assignment
/// makes as many pairs as it can before it minimises distance.
const UNPAIRED: f64 = 1e9;

impl MotAccumulator {
    /// An empty sequence.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the next frame; returns what it counted.
    ///
    /// # Panics
    /// Never on well-formed frames; a frame whose `distances` has the wrong length is
    /// counted as having no valid pair.
    pub fn update(&mut self, f: &MotFrame) -> FrameCounts {
        let (no, nh) = (f.objects.len(), f.hypotheses.len());
        let shaped = f.distances.len() == no * nh;
        let valid = |i: usize, j: usize| shaped && f.distance(i, j).is_finite();
        self.frame += 1;
        self.objects += no as u64;
        self.hypotheses += nh as u64;
        for &o in &f.objects {
            *self.object_frames.entry(o).or_default() += 1;
        }
        for &h in &f.hypotheses {
            *self.hypothesis_frames.entry(h).or_default() += 1;
        }
        for i in 0..no {
            for j in 0..nh {
                if valid(i, j) {
                    *self
                        .together
                        .entry((f.objects[i], f.hypotheses[j]))
                        .or_default() += 1;
                }
            }
        }

        let mut counts = FrameCounts::default();
        self.pairs.clear();
        let mut object_paired = vec![false; no];
        let mut hypothesis_paired = vec![false; nh];
        // 1. Last correspondences that are still valid are kept.
        for (i, paired) in object_paired.iter_mut().enumerate() {
            let Some(&h) = self.last.get(&f.objects[i]) else {
                continue;
            };
            if let Some(j) = (0..nh).find(|&j| !hypothesis_paired[j] && f.hypotheses[j] == h) {
                if valid(i, j) {
                    *paired = true;
                    hypothesis_paired[j] = true;
                    self.pair(f, i, j, false, &mut counts);
                }
            }
        }
        // 2. The rest by a minimum-cost assignment among the valid pairs.
        let rows: Vec<usize> = (0..no).filter(|&i| !object_paired[i]).collect();
        let cols: Vec<usize> = (0..nh).filter(|&j| !hypothesis_paired[j]).collect();
        let mut costs = Vec::with_capacity(rows.len() * cols.len());
        for &i in &rows {
            for &j in &cols {
                costs.push(if valid(i, j) {
                    f.distance(i, j)
                } else {
                    f64::NAN
                });
            }
        }
        for (r, c) in assign(&costs, rows.len(), cols.len(), UNPAIRED)
            .into_iter()
            .enumerate()
        {
            let Some(c) = c else { continue };
            let (i, j) = (rows[r], cols[c]);
            // 3. A switch: the object was last paired with another hypothesis.
            let switch = self
                .last
                .get(&f.objects[i])
                .is_some_and(|&h| h != f.hypotheses[j]);
            object_paired[i] = true;
            hypothesis_paired[j] = true;
            self.pair(f, i, j, switch, &mut counts);
        }
        counts.misses = object_paired.iter().filter(|p| !**p).count() as u64;
        counts.false_positives = hypothesis_paired.iter().filter(|p| !**p).count() as u64;
        self.counts.matches += counts.matches;
        self.counts.switches += counts.switches;
        self.counts.misses += counts.misses;
        self.counts.false_positives += counts.false_positives;
        counts
    }

    fn pair(&mut self, f: &MotFrame, i: usize, j: usize, switch: bool, c: &mut FrameCounts) {
        c.matches += 1;
        c.switches += u64::from(switch);
        self.distance_sum += f.distance(i, j);
        self.last.insert(f.objects[i], f.hypotheses[j]);
        self.pairs.push((f.objects[i], f.hypotheses[j]));
    }

    /// The pairs (object, hypothesis) of the last frame.
    pub fn last_pairs(&self) -> &[(u64, u64)] {
        &self.pairs
    }

    /// The metrics of the frames so far.
    pub fn summary(&self) -> MotSummary {
        let c = self.counts;
        let ratio = |n: f64, d: u64| if d > 0 { n / d as f64 } else { f64::NAN };
        let idtp = self.identity_true_positives();
        let idfp = self.hypotheses - idtp;
        let idfn = self.objects - idtp;
        MotSummary {
            frames: self.frame,
            objects: self.objects,
            hypotheses: self.hypotheses,
            matches: c.matches,
            switches: c.switches,
            misses: c.misses,
            false_positives: c.false_positives,
            mota: 1.0
                - ratio(
                    (c.misses + c.false_positives + c.switches) as f64,
                    self.objects,
                ),
            motp: ratio(self.distance_sum, c.matches),
            idtp,
            idfp,
            idfn,
            idf1: ratio(2.0 * idtp as f64, self.objects + self.hypotheses),
            idp: ratio(idtp as f64, self.hypotheses),
            idr: ratio(idtp as f64, self.objects),
            unique_objects: self.object_frames.len() as u64,
            unique_hypotheses: self.hypothesis_frames.len() as u64,
        }
    }

    /// IDTP: the one-to-one pairing of object and hypothesis trajectories with the most frames
    /// within the threshold (a maximum-weight bipartite matching).
    fn identity_true_positives(&self) -> u64 {
        let objects: Vec<u64> = self.object_frames.keys().copied().collect();
        let hypotheses: Vec<u64> = self.hypothesis_frames.keys().copied().collect();
        let (no, nh) = (objects.len(), hypotheses.len());
        if no == 0 || nh == 0 {
            return 0;
        }
        // Negated frame counts: the assignment minimises, and a pair worth nothing (cost 0)
        // is never preferred to leaving both unpaired.
        let mut costs = vec![0.0; no * nh];
        let col: BTreeMap<u64, usize> = hypotheses
            .iter()
            .enumerate()
            .map(|(j, h)| (*h, j))
            .collect();
        let row: BTreeMap<u64, usize> = objects.iter().enumerate().map(|(i, o)| (*o, i)).collect();
        for (&(o, h), &n) in &self.together {
            costs[row[&o] * nh + col[&h]] = -(n as f64);
        }
        assign(&costs, no, nh, 0.0)
            .into_iter()
            .enumerate()
            .filter_map(|(i, j)| j.map(|j| self.together[&(objects[i], hypotheses[j])]))
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(objects: &[(u64, f64)], hypotheses: &[(u64, f64)]) -> MotFrame {
        let o: Vec<_> = objects.iter().map(|&(id, x)| (id, [x, 0.0])).collect();
        let h: Vec<_> = hypotheses.iter().map(|&(id, x)| (id, [x, 0.0])).collect();
        MotFrame::from_positions(&o, &h, 0.5)
    }

    #[test]
    fn a_perfect_tracker_scores_one_and_a_swap_is_one_switch_per_object() {
        let mut acc = MotAccumulator::new();
        for _ in 0..10 {
            acc.update(&frame(&[(1, 0.0), (2, 5.0)], &[(10, 0.1), (20, 5.1)]));
        }
        let s = acc.summary();
        assert_eq!(
            (s.matches, s.switches, s.misses, s.false_positives),
            (20, 0, 0, 0)
        );
        assert!((s.mota - 1.0).abs() < 1e-12 && (s.idf1 - 1.0).abs() < 1e-12);
        assert!((s.motp - 0.1).abs() < 1e-9);
        // The tracker swaps its ids for the next 10 frames.
        for _ in 0..10 {
            acc.update(&frame(&[(1, 0.0), (2, 5.0)], &[(20, 0.1), (10, 5.1)]));
        }
        let s = acc.summary();
        assert_eq!((s.matches, s.switches), (40, 2));
        assert!((s.mota - (1.0 - 2.0 / 40.0)).abs() < 1e-12);
        // Half of each trajectory is with the other hypothesis.
        assert_eq!((s.idtp, s.idfp, s.idfn), (20, 20, 20));
        assert!((s.idf1 - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_kept_correspondence_beats_a_nearer_newcomer_and_far_pairs_are_misses() {
        let mut acc = MotAccumulator::new();
        acc.update(&frame(&[(1, 0.0)], &[(10, 0.3)]));
        // Hypothesis 11 is nearer now, but 10 is still valid: no switch.
        let c = acc.update(&frame(&[(1, 0.0)], &[(10, 0.4), (11, 0.05)]));
        assert_eq!((c.matches, c.switches, c.false_positives), (1, 0, 1));
        // Beyond the threshold: a miss and a false positive, not a pair.
        let c = acc.update(&frame(&[(1, 0.0)], &[(10, 0.9)]));
        assert_eq!((c.matches, c.misses, c.false_positives), (0, 1, 1));
        // Back within it, with another hypothesis: a switch.
        let c = acc.update(&frame(&[(1, 0.0)], &[(12, 0.1)]));
        assert_eq!((c.matches, c.switches), (1, 1));
        // An empty frame and a malformed one count what they hold.
        assert_eq!(acc.update(&MotFrame::default()), FrameCounts::default());
        let bad = MotFrame {
            objects: vec![1],
            hypotheses: vec![12],
            distances: vec![],
        };
        let c = acc.update(&bad);
        assert_eq!((c.matches, c.misses, c.false_positives), (0, 1, 1));
    }
}
