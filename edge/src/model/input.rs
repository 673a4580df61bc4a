//! Builds the network's input tensors from depth frames and the current pose estimates.
//!
//! Glimpse input: for every joint of every frame, the glimpse (relative depth / range and the
//! valid fraction, for the localisation network) and its occupancy volume. The volume is
//! "solid behind the surface": voxel k of a pixel is occupied by the share of its depth bin
//! that lies behind the observed surface, times the pixel's valid fraction. Summing it along
//! depth therefore gives back the relative depth linearly (`U / D = (R - r) / 2R`), so the
//! identity transform already shows the network the glimpse itself; rotated volumes show the
//! surface from elsewhere. No-reading pixels have an empty column, like open space.
//!
//! Heatmap input (the ablation): the whole image box-averaged to G x G relative to the pose's
//! mean depth, plus one Gaussian indicator per joint at its current image position.

use candle_core::{Device, Result, Tensor};

use super::config::{Config, JOINTS};
use crate::image::IntegralImage;

/// A skeleton: J joints, camera frame, metres.
pub type Pose = [[f32; 3]; JOINTS];

/// One item's glimpse input, `rel` (relative depth / range) and `frac` (valid fraction), and
/// occupancy volume `vol` (D, G*G) from a glimpse's `depth` (metres relative to the joint,
/// already clipped to +-`range`) and `valid` (G*G each). Voxel k of a pixel holds the share of
/// its depth bin that lies behind the surface, times the valid fraction.
pub(crate) fn glimpse_item(
    range: f32,
    depth: &[f32],
    valid: &[f32],
    (rel, frac): (&mut [f32], &mut [f32]),
    vol: &mut [f32],
) {
    let gg = depth.len();
    for ((r, f), (&z, &v)) in rel.iter_mut().zip(frac).zip(depth.iter().zip(valid)) {
        *r = z / range;
        *f = v;
    }
    // Plane by plane: the same arithmetic as [`column`], in an order that vectorises.
    let d = vol.len() / gg;
    let bin = 2.0 * range / d as f32;
    for (k, plane) in vol.chunks_mut(gg).enumerate() {
        let centre = -range + (k as f32 + 0.5) * bin;
        for ((o, &z), &v) in plane.iter_mut().zip(depth).zip(valid) {
            *o = ((centre - z) / bin + 0.5).clamp(0.0, 1.0) * v;
        }
    }
}

fn same_batch(frames: &[&IntegralImage], poses: &[Pose]) -> Result<()> {
    if frames.len() != poses.len() {
        candle_core::bail!(
            "input: {} frames but {} pose estimates",
            frames.len(),
            poses.len()
        );
    }
    Ok(())
}

/// Glimpse tensors for a batch: `(glimpses (B*J, 2, G, G), volume (B*J, D, G, G))`.
///
/// # Errors
/// Mismatched lengths of `frames` and `poses`, or glimpse errors (named in the message).
pub fn glimpse_inputs(
    cfg: &Config,
    frames: &[&IntegralImage],
    poses: &[Pose],
    device: &Device,
) -> Result<(Tensor, Tensor)> {
    same_batch(frames, poses)?;
    let g = cfg.glimpse.size;
    let gg = g * g;
    let d = cfg.depth_bins;
    let n = frames.len() * JOINTS;
    let range = cfg.glimpse.depth_range;
    let mut gl = vec![0f32; n * 2 * gg];
    let mut vol = vec![0f32; n * d * gg];
    let mut depth = vec![0f32; gg];
    let mut valid = vec![0f32; gg];
    for (b, (frame, pose)) in frames.iter().zip(poses).enumerate() {
        for (j, joint) in pose.iter().enumerate() {
            let item = b * JOINTS + j;
            frame
                .glimpse(&cfg.glimpse, *joint, &mut depth, &mut valid)
                .map_err(candle_core::Error::Msg)?;
            let (rel, frac) = gl[item * 2 * gg..][..2 * gg].split_at_mut(gg);
            glimpse_item(
                range,
                &depth,
                &valid,
                (rel, frac),
                &mut vol[item * d * gg..][..d * gg],
            );
        }
    }
    Ok((
        Tensor::from_vec(gl, (n, 2, g, g), device)?,
        Tensor::from_vec(vol, (n, d, g, g), device)?,
    ))
}

/// Heatmap tensors for a batch: (B, J + 1, G, G).
///
/// # Errors
/// Mismatched lengths of `frames` and `poses`.
pub fn heatmap_inputs(
    cfg: &Config,
    frames: &[&IntegralImage],
    poses: &[Pose],
    device: &Device,
) -> Result<Tensor> {
    same_batch(frames, poses)?;
    let g = cfg.glimpse.size;
    let gg = g * g;
    let c = JOINTS + 1;
    let mut out = vec![0f32; frames.len() * c * gg];
    let range = 1.0;
    for (b, (frame, pose)) in frames.iter().zip(poses).enumerate() {
        let base = b * c * gg;
        let mean_z = pose.iter().map(|p| p[2]).sum::<f32>() / JOINTS as f32;
        let img = frame.downsample(g, mean_z, range);
        for (o, v) in out[base..base + gg].iter_mut().zip(&img) {
            *o = v / range;
        }
        let (w, h) = frame.size();
        let cam = frame.camera();
        for (j, p) in pose.iter().enumerate() {
            let z = p[2].max(0.3);
            let (u, v) = cam.project([p[0], p[1], z]);
            // Joint position in heatmap pixels; a Gaussian of one heatmap pixel.
            let (x, y) = (u * g as f32 / w as f32, v * g as f32 / h as f32);
            let hm = &mut out[base + (j + 1) * gg..base + (j + 2) * gg];
            for (i, row) in hm.chunks_mut(g).enumerate() {
                for (k, o) in row.iter_mut().enumerate() {
                    let dx = k as f32 + 0.5 - x;
                    let dy = i as f32 + 0.5 - y;
                    *o = (-(dx * dx + dy * dy) / 2.0).exp();
                }
            }
        }
    }
    Tensor::from_vec(out, (frames.len(), c, g, g), device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_column_sums_back_to_the_relative_depth() {
        let (mut rel, mut frac, mut col) = ([0f32], [0f32], [0f32; 8]);
        for r in [-0.5f32, -0.31, 0.0, 0.07, 0.44, 0.5] {
            glimpse_item(0.5, &[r], &[1.0], (&mut rel, &mut frac), &mut col);
            let u: f32 = col.iter().sum::<f32>() / 8.0;
            assert!((u - (0.5 - r) / 1.0).abs() < 1e-5, "r {r}: U/D {u}");
            assert_eq!((rel, frac), ([r / 0.5], [1.0]));
        }
        glimpse_item(0.5, &[0.2], &[0.0], (&mut rel, &mut frac), &mut col);
        assert!(col.iter().all(|&c| c == 0.0));
    }
}
