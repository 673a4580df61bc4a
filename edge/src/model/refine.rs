//! The refinement loop: T iterations of glimpse -> network -> visibility-gated update.
//!
//! `y_t = y_{t-1} + alpha_t (.) delta_t` (with the configured gate floor, see
//! [`super::ref_net::gate`]), starting from `y_0`, the training set's mean pose placed
//! at the person (see [`place_mean_pose`]). Glimpses of iteration t are cut at `y_{t-1}` on the
//! CPU, so gradients do not flow through the glimpse positions (as in IEF); they flow through
//! the LSTM state from iteration to iteration.

use candle_core::{Device, Result, Tensor};

use super::config::{InputKind, JOINTS};
use super::input::{glimpse_inputs, heatmap_inputs, Pose};
use super::ref_net::{apply_feedback, gate, visibility, RefNet, StepOutput};
use crate::image::IntegralImage;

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
    frames: &[&IntegralImage],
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
    frames: &[&IntegralImage],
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
        let g = gate(&visibility(&out.vis_logits)?, cfg.gate_floor)?;
        // The estimate that the next glimpses are cut at is a constant for the graph.
        y = apply_feedback(&y.detach(), &g, &out.delta)?;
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
    use crate::image::Camera;
    use crate::model::config::Config;
    use candle_core::DType;
    use candle_nn::{VarBuilder, VarMap};

    fn wall_frame() -> IntegralImage {
        let (w, h) = (320, 240);
        let mut d = vec![3.0f32; w * h];
        for v in 60..200 {
            for u in 140..180 {
                d[v * w + u] = 2.6;
            }
        }
        IntegralImage::new(&d, w, h, Camera::ITOP).unwrap()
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
    fn the_gate_floor_moves_occluded_joints_part_of_their_step() {
        let dev = Device::Cpu;
        let alpha = Tensor::new(&[[0f32, 1.0, 0.5]], &dev).unwrap();
        let delta = Tensor::new(
            &[[[1f32, 2.0, -4.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]],
            &dev,
        )
        .unwrap();
        let y0 = Tensor::zeros((1, 3, 3), DType::F32, &dev).unwrap();
        let step = |floor: f32| -> Vec<Vec<f32>> {
            let g = gate(&alpha, floor).unwrap();
            apply_feedback(&y0, &g, &delta)
                .unwrap()
                .squeeze(0)
                .unwrap()
                .to_vec2()
                .unwrap()
        };
        // The paper's gate: the occluded joint stays, the visible one takes its whole step.
        assert_eq!(
            step(0.0),
            vec![
                vec![0.0, 0.0, 0.0],
                vec![1.0, 0.0, 0.0],
                vec![0.0, 0.0, 1.0]
            ]
        );
        // Floor 0.25: gates 0.25, 1 and 0.625.
        let s = step(0.25);
        let want = [[0.25f32, 0.5, -1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.25]];
        for (row, w) in s.iter().zip(want) {
            for (a, b) in row.iter().zip(w) {
                assert!((a - b).abs() < 1e-6, "{s:?}");
            }
        }
    }

    #[test]
    fn a_gate_floor_outside_zero_to_one_is_refused() {
        for bad in [-0.1f32, 1.5, f32::NAN] {
            let cfg = Config {
                gate_floor: bad,
                ..Config::edge()
            };
            let e = cfg.validate().unwrap_err();
            assert!(e.contains("gate_floor"), "{e}");
        }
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
