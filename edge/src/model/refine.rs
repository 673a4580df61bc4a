//! The refinement loop: T iterations of glimpse -> network -> visibility-gated update.
//!
//! `y_t = y_{t-1} + alpha_t (.) delta_t`, starting from `y_0`, the training set's mean pose placed
//! at the person (see [`place_mean_pose`]). Glimpses of iteration t are cut at `y_{t-1}` on the
//! CPU, so gradients do not flow through the glimpse positions (as in IEF); they flow through
//! the LSTM state from iteration to iteration.

use candle_core::{Device, Result, Tensor};

use super::config::{InputKind, JOINTS};
use super::glimpse::DepthFrame;
use super::input::{glimpse_inputs, heatmap_inputs, Pose};
use super::ref_net::{apply_feedback, visibility, RefNet, StepOutput};

/// Everything one refinement produced.
pub struct Refinement {
    /// `y_0 ..= y_T`, each (B, J, 3) metres; `poses[t]` is the estimate after iteration t.
    pub poses: Vec<Tensor>,
    /// The network's outputs of iterations 1..=T.
    pub steps: Vec<StepOutput>,
}

fn to_poses(t: &Tensor) -> Result<Vec<Pose>> {
    let v: Vec<Vec<Vec<f32>>> = t.to_vec3()?;
    Ok(v.into_iter()
        .map(|p| {
            let mut out = [[0f32; 3]; JOINTS];
            for (o, j) in out.iter_mut().zip(p) {
                for (oa, ja) in o.iter_mut().zip(j) {
                    *oa = ja;
                }
            }
            out
        })
        .collect())
}

fn from_poses(poses: &[Pose], device: &Device) -> Result<Tensor> {
    let flat: Vec<f32> = poses.iter().flatten().flatten().copied().collect();
    Tensor::from_vec(flat, (poses.len(), JOINTS, 3), device)
}

/// Runs the configured number of iterations from `init` on `frames`.
///
/// # Errors
/// Mismatched batch sizes, tensor errors.
pub fn refine(
    net: &RefNet,
    frames: &[&DepthFrame],
    init: &[Pose],
    device: &Device,
) -> Result<Refinement> {
    refine_for(
        net,
        frames,
        init,
        device,
        net.config().effective_iterations(),
    )
}

/// Runs `iterations` iterations from `init` on `frames` (at most the configured number: the
/// LSTM and the heads were trained for those; fewer stop the refinement early).
///
/// # Errors
/// Mismatched batch sizes, tensor errors.
pub fn refine_for(
    net: &RefNet,
    frames: &[&DepthFrame],
    init: &[Pose],
    device: &Device,
    iterations: usize,
) -> Result<Refinement> {
    let cfg = net.config();
    let iterations = iterations.clamp(1, cfg.effective_iterations());
    let mut y = from_poses(init, device)?;
    let mut host = init.to_vec();
    let mut poses = vec![y.clone()];
    let mut steps = Vec::new();
    let mut state = None;
    let (b, g) = (frames.len(), cfg.glimpse.size);
    for _ in 0..iterations {
        let x = match cfg.input {
            InputKind::Glimpse => {
                let (gl, vol) = glimpse_inputs(cfg, frames, &host, device)?;
                net.embed(&gl, &vol)?.reshape((b, JOINTS, g, g))?
            }
            InputKind::Heatmap => heatmap_inputs(cfg, frames, &host, device)?,
        };
        let out = net.step(&x, state.as_ref())?;
        let alpha = visibility(&out.vis_logits)?;
        // The estimate that the next glimpses are cut at is a constant for the graph.
        y = apply_feedback(&y.detach(), &alpha, &out.delta)?;
        host = to_poses(&y)?;
        state.clone_from(&out.state);
        poses.push(y.clone());
        steps.push(out);
    }
    Ok(Refinement { poses, steps })
}

/// The initial estimate for a person: the mean pose (relative to the centroid of the person's
/// depth points, as measured on the training set) moved to the centroid of this person's
/// foreground points.
pub fn place_mean_pose(mean_offsets: &Pose, centroid: [f32; 3]) -> Pose {
    let mut p = *mean_offsets;
    for j in &mut p {
        for (a, c) in j.iter_mut().zip(centroid) {
            *a += c;
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::Config;
    use crate::model::glimpse::Camera;
    use candle_core::DType;
    use candle_nn::{VarBuilder, VarMap};

    fn wall_frame() -> DepthFrame {
        let (w, h) = (320, 240);
        let mut d = vec![3.0f32; w * h];
        for v in 60..200 {
            for u in 140..180 {
                d[v * w + u] = 2.6;
            }
        }
        DepthFrame::new(&d, w, h, Camera::ITOP).unwrap()
    }

    fn standing() -> Pose {
        let mut p = [[0f32; 3]; JOINTS];
        for (j, q) in p.iter_mut().enumerate() {
            *q = [0.02 * j as f32 - 0.15, 0.8 - 0.11 * j as f32, 2.7];
        }
        p
    }

    #[test]
    fn the_edge_preset_runs_ten_iterations_and_stays_finite() {
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu);
        let net = RefNet::new(&Config::edge(), vb).unwrap();
        let f = wall_frame();
        let r = refine(&net, &[&f, &f], &[standing(), standing()], &Device::Cpu).unwrap();
        assert_eq!(r.poses.len(), 11);
        assert_eq!(r.steps.len(), 10);
        let last: Vec<f32> = r.poses[10].flatten_all().unwrap().to_vec1().unwrap();
        assert!(last.iter().all(|v| v.is_finite()));
        assert_eq!(r.poses[10].dims(), &[2, JOINTS, 3]);
    }

    #[test]
    fn the_paper_preset_builds_and_runs_a_forward_pass() {
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu);
        let cfg = Config {
            iterations: 1,
            ..Config::paper()
        };
        let net = RefNet::new(&cfg, vb).unwrap();
        let f = wall_frame();
        let r = refine(&net, &[&f], &[standing()], &Device::Cpu).unwrap();
        assert_eq!(r.poses[1].dims(), &[1, JOINTS, 3]);
        assert_eq!(r.steps[0].vis_logits.dims(), &[1, JOINTS]);
    }
}
