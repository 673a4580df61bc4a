//! The paper's two non-neural baselines: training, the Shotton forest, data and evaluation.
//!
//! - [`features`]: growing a decision tree over depth-difference features (both methods).
//! - [`rtw`]: training the Random Tree Walk model of `edge::baseline::rtw` (whose inference
//!   lives in `edge`, so the unit can run it).
//! - [`forest`]: Shotton et al.'s per-pixel body-part forest, training and inference.
//! - [`meanshift`]: the forest's joint proposals.
//! - [`cli`]: `tools baseline train` and `tools baseline eval`.
//!
//! Both methods see one person per frame as a [`PersonDepth`]: the frame's `segmentation >= 0`
//! pixels (ITOP's person mask), everything else background, as the ITOP authors' baseline code
//! does. `docs/baselines.md` describes the algorithms, settings and file formats.

pub mod cli;
pub mod features;
pub mod forest;
pub mod meanshift;
pub mod rtw;

use std::path::Path;

use anyhow::{Context, Result};
use edge::baseline::{BaselineError, PersonDepth};
use edge::image::Camera;
use edge::model::config::JOINTS;
use edge::model::input::Pose;

use crate::dataset::itop::{ItopFrame, ItopReader};
use crate::dataset::{Split, HEIGHT, PIXELS, WIDTH};
use crate::world::camera::View;

/// One labelled person as the baselines use it.
#[derive(Debug, Clone)]
pub struct BaselineFrame {
    /// ITOP id.
    pub id: String,
    /// The person's depth (crop; off-person pixels read as background).
    pub person: PersonDepth,
    /// Part labels of the crop's pixels (same layout as `person.depth`), -1 = none.
    pub parts: Vec<i8>,
    /// Ground-truth joints, camera frame, metres.
    pub joints: Pose,
    /// Centroid of the person's points.
    pub centroid: [f32; 3],
}

/// The person of an ITOP frame: its `segmentation >= 0` pixels, or every depth reading when
/// the frame has no segmented pixel with depth (as `tools eval` does, so no frame is skipped).
///
/// # Errors
/// Wrong image sizes, or no depth reading at all.
pub fn person_of(f: &ItopFrame, camera: &Camera) -> Result<BaselineFrame, BaselineError> {
    if f.depth.len() != PIXELS || f.segmentation.len() != PIXELS {
        return Err(BaselineError::Input(format!(
            "frame {}: {} depth and {} segmentation pixels; expected {PIXELS} each",
            f.id,
            f.depth.len(),
            f.segmentation.len()
        )));
    }
    let person = PersonDepth::new(&f.depth, WIDTH, HEIGHT, |i| f.segmentation[i] >= 0)
        .or_else(|_| PersonDepth::new(&f.depth, WIDTH, HEIGHT, |_| true))
        .map_err(|e| BaselineError::Input(format!("frame {}: {e}", f.id)))?;
    let mut parts = vec![-1i8; person.depth.len()];
    for r in 0..person.h {
        for c in 0..person.w {
            let k = r * person.w + c;
            if person.depth[k] > 0.0 {
                parts[k] = f.segmentation[(person.y0 + r) * WIDTH + person.x0 + c];
            }
        }
    }
    if !f
        .real_world_coordinates
        .iter()
        .flatten()
        .all(|x| x.is_finite())
    {
        return Err(BaselineError::Input(format!(
            "frame {}: non-finite joint coordinates",
            f.id
        )));
    }
    Ok(BaselineFrame {
        id: f.id.clone(),
        centroid: person.centroid(camera),
        person,
        parts,
        joints: f.real_world_coordinates,
    })
}

/// Reads the valid frames of an ITOP set (at most `limit`), in file order, as baseline frames.
///
/// # Errors
/// Unreadable files (named), frames without depth.
pub fn load_frames(
    dir: &Path,
    view: View,
    split: Split,
    limit: Option<usize>,
) -> Result<Vec<BaselineFrame>> {
    let reader = ItopReader::open_dir(dir, view, split)
        .with_context(|| format!("opening the ITOP set in {}", dir.display()))?;
    let mut valid: Vec<usize> = (0..reader.len())
        .filter(|&i| reader.labels()[i].is_valid)
        .collect();
    if let Some(n) = limit {
        valid.truncate(n);
    }
    let camera = Camera::ITOP;
    let mut out = Vec::with_capacity(valid.len());
    // Contiguous runs of valid frames are read in blocks of up to 64: far fewer HDF5 calls.
    let mut k = 0;
    while k < valid.len() {
        let start = valid[k];
        let mut len = 1;
        while len < 64 && k + len < valid.len() && valid[k + len] == start + len {
            len += 1;
        }
        let frames = reader
            .read_frames(start..start + len)
            .with_context(|| format!("reading frames {start}..{}", start + len))?;
        for f in &frames {
            out.push(person_of(f, &camera)?);
        }
        k += len;
    }
    Ok(out)
}

/// The mean-pose baseline: mean of (joints - centroid) over `frames`.
pub fn mean_pose(frames: &[BaselineFrame]) -> Pose {
    let mut m = [[0f64; 3]; JOINTS];
    for f in frames {
        for (mj, j) in m.iter_mut().zip(&f.joints) {
            for a in 0..3 {
                mj[a] += f64::from(j[a] - f.centroid[a]);
            }
        }
    }
    let n = frames.len().max(1) as f64;
    m.map(|j| j.map(|v| (v / n) as f32))
}

/// `mean` placed at `centroid`.
pub fn place(mean: &Pose, centroid: [f32; 3]) -> Pose {
    mean.map(|j| [j[0] + centroid[0], j[1] + centroid[1], j[2] + centroid[2]])
}

/// The camera as the model files store it.
pub fn camera_array(c: &Camera) -> [f32; 4] {
    [c.fx, c.fy, c.cx, c.cy]
}

#[cfg(test)]
mod tests;
