//! How well one set of poses covers another: for each valid frame of A, the nearest valid
//! frame of B by the mean per-joint distance of the two torso-centred poses (camera frame),
//! and the share of A's frames whose nearest B pose is within each threshold.
//!
//! Poses are compared where they are in the camera frame after moving each pose's torso to
//! the origin: position does not count, orientation towards the camera does (a test set seen
//! from angles a train set never shows is not covered by it).

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::itop::{read_labels, FrameLabels};
use super::DatasetError;
use crate::world::body::{joint, NUM_JOINTS};

/// The thresholds `tools coverage` reports, metres.
pub const THRESHOLDS: [f32; 3] = [0.05, 0.10, 0.15];

/// A torso-centred pose.
pub type Centred = [[f32; 3]; NUM_JOINTS];

/// What [`coverage`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// Valid frames of A.
    pub frames_a: usize,
    /// Valid frames of B.
    pub frames_b: usize,
    /// Per threshold of the call: the threshold (metres) and how many of A's valid frames
    /// have a B pose within it.
    pub within: Vec<(f32, usize)>,
}

impl Coverage {
    /// The share of A's valid frames covered within threshold `k` of the call.
    pub fn share(&self, k: usize) -> f64 {
        self.within
            .get(k)
            .map_or(0.0, |&(_, n)| n as f64 / self.frames_a.max(1) as f64)
    }
}

/// The torso-centred poses of the valid frames of `labels` (read from `file`); a valid frame
/// with a non-finite joint is an error naming the file, the frame and the joint.
pub fn centred_valid(labels: &[FrameLabels], file: &Path) -> Result<Vec<Centred>, DatasetError> {
    let mut out = Vec::new();
    for (i, l) in labels.iter().enumerate().filter(|(_, l)| l.is_valid) {
        let w = &l.real_world_coordinates;
        if let Some(j) = (0..NUM_JOINTS).find(|&j| w[j].iter().any(|v| !v.is_finite())) {
            return Err(DatasetError::dataset(
                file,
                "real_world_coordinates",
                format!(
                    "valid frame {i} (id {:?}) joint {j} is {:?}; expected finite metres",
                    l.id, w[j]
                ),
            ));
        }
        let t = w[joint::TORSO];
        out.push(w.map(|p| [p[0] - t[0], p[1] - t[1], p[2] - t[2]]));
    }
    if out.is_empty() {
        return Err(DatasetError::file(
            file,
            format!(
                "no valid frames among {} (is_valid is 0 everywhere)",
                labels.len()
            ),
        ));
    }
    Ok(out)
}

/// Mean per-joint distance of two centred poses, or `None` as soon as it must exceed `bound`.
fn distance_below(a: &Centred, b: &Centred, bound: f32) -> Option<f32> {
    let limit = bound * NUM_JOINTS as f32;
    let mut sum = 0.0f32;
    for (p, q) in a.iter().zip(b) {
        let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
        sum += (dx * dx + dy * dy + dz * dz).sqrt();
        if sum > limit {
            return None;
        }
    }
    Some(sum / NUM_JOINTS as f32)
}

/// The nearest distance from `a` to any of `b`, exact up to `cap` (larger distances read as
/// `f32::INFINITY`), stopping once one is within `enough`.
pub fn nearest(a: &Centred, b: &[Centred], enough: f32, cap: f32) -> f32 {
    let mut best = f32::INFINITY;
    let mut bound = cap;
    for q in b {
        if let Some(d) = distance_below(a, q, bound) {
            best = d;
            bound = d;
            if d <= enough {
                break;
            }
        }
    }
    best
}

/// Coverage of the centred poses `a` by `b` at `thresholds` (metres, ascending order not
/// needed).
pub fn coverage_of(a: &[Centred], b: &[Centred], thresholds: &[f32]) -> Coverage {
    let lo = thresholds.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = thresholds.iter().copied().fold(0.0, f32::max);
    let near: Vec<f32> = a.par_iter().map(|p| nearest(p, b, lo, hi)).collect();
    Coverage {
        frames_a: a.len(),
        frames_b: b.len(),
        within: thresholds
            .iter()
            .map(|&t| (t, near.iter().filter(|&&d| d <= t).count()))
            .collect(),
    }
}

/// Coverage of labels file `a`'s valid frames by labels file `b`'s.
pub fn coverage(a: &Path, b: &Path, thresholds: &[f32]) -> Result<Coverage, DatasetError> {
    let pa = centred_valid(&read_labels(a)?, a)?;
    let pb = centred_valid(&read_labels(b)?, b)?;
    Ok(coverage_of(&pa, &pb, thresholds))
}

/// The report `tools coverage` prints.
pub fn report(a: &Path, b: &Path, c: &Coverage) -> String {
    let show = |p: &Path| PathBuf::from(p).display().to_string();
    let mut s = format!(
        "coverage of {} ({} valid frames) by {} ({} valid frames):\n\
         share of A's frames with a B pose within the mean per-joint distance \
         (torso-centred, camera frame)\n",
        show(a),
        c.frames_a,
        show(b),
        c.frames_b
    );
    for (k, &(t, n)) in c.within.iter().enumerate() {
        s += &format!(
            "  within {:>4.0} cm: {:>5.1} % ({n} of {})\n",
            t * 100.0,
            100.0 * c.share(k),
            c.frames_a
        );
    }
    s
}
