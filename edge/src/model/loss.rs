//! The multi-task loss of Section 3.2, summed over the refinement iterations:
//!
//! ```text
//! L = sum_t  lambda_alpha * BCE(alpha_hat_t, alpha) + lambda_delta * sum_j alpha_j ||delta_hat_tj - delta_tj||^2
//! delta_tj = y_j - y_{t-1, j}
//! ```
//!
//! averaged over the batch. Only joints visible in the ground truth receive offset gradients
//! (the indicator in Eq. 4), unless `occluded_weight` gives the others a weight of their own. The target step may be bounded in length as in IEF
//! (`max_step`); with `None` it is the full remaining error, as in the paper.

use candle_core::{Result, Tensor, D};

use super::refine::Refinement;

/// Loss weights and the optional step bound.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossConfig {
    /// lambda_alpha: weight of the visibility cross-entropy.
    pub lambda_alpha: f64,
    /// lambda_delta: weight of the offset regression.
    pub lambda_delta: f64,
    /// Longest target step in metres (IEF's bounded correction), or `None` for the full error.
    pub max_step: Option<f32>,
    /// Weight of the offset regression of joints occluded in the ground truth: 0 (the
    /// paper's indicator) gives them no offset gradient; use with `Config::gate_floor` > 0,
    /// without which their steps are gated away.
    #[serde(default)]
    pub occluded_weight: f64,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig {
            lambda_alpha: 0.1,
            lambda_delta: 1.0,
            max_step: None,
            occluded_weight: 0.0,
        }
    }
}

/// The loss and its parts, as scalars (the total keeps its graph for `backward`).
pub struct LossParts {
    /// Total loss, a scalar tensor.
    pub total: Tensor,
    /// Visibility cross-entropy summed over iterations, batch mean.
    pub visibility: f32,
    /// Offset regression summed over iterations, batch mean.
    pub offsets: f32,
}

/// Binary cross-entropy with logits, summed over the last axis: stable for large |z|.
fn bce_with_logits(z: &Tensor, target: &Tensor) -> Result<Tensor> {
    // max(z, 0) - z * a + log(1 + exp(-|z|))
    let pos = z.relu()?;
    let soft = (z.abs()?.neg()?.exp()? + 1.0)?.log()?;
    ((pos - (z * target)?)? + soft)?.sum(D::Minus1)
}

/// The loss of one refinement against ground-truth joints (B, J, 3) and visibility (B, J) in
/// {0, 1}, as f32.
///
/// # Errors
/// Shape mismatches.
pub fn loss(
    r: &Refinement,
    joints: &Tensor,
    visible: &Tensor,
    cfg: &LossConfig,
) -> Result<LossParts> {
    let b = joints.dim(0)? as f64;
    let mut total = Tensor::zeros((), joints.dtype(), joints.device())?;
    let (mut lv, mut ld) = (0f32, 0f32);
    for (t, step) in r.steps.iter().enumerate() {
        let prev = r.poses[t].detach();
        let mut target = (joints - &prev)?;
        if let Some(m) = cfg.max_step {
            // Scale each joint's step to at most `m` metres.
            let norm = target.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?;
            let scale = (norm.clamp(m, f32::MAX)?.recip()? * f64::from(m))?;
            target = target.broadcast_mul(&scale)?;
        }
        let sq = (&step.delta - &target)?.sqr()?.sum(D::Minus1)?; // (B, J)
        let weight = if cfg.occluded_weight == 0.0 {
            visible.clone()
        } else {
            // visible + w (1 - visible)
            ((visible * (1.0 - cfg.occluded_weight))? + cfg.occluded_weight)?
        };
        let off = ((sq * weight)?.sum_all()? / b)?;
        let vis = (bce_with_logits(&step.vis_logits, visible)?.sum_all()? / b)?;
        lv += vis.to_scalar::<f32>()?;
        ld += off.to_scalar::<f32>()?;
        total = ((total + (vis * cfg.lambda_alpha)?)? + (off * cfg.lambda_delta)?)?;
    }
    Ok(LossParts {
        total,
        visibility: lv,
        offsets: ld,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::JOINTS;
    use crate::model::ref_net::StepOutput;
    use candle_core::{Device, Var};

    fn setup() -> (Refinement, Var, Var, Tensor) {
        let dev = Device::Cpu;
        let y0 = Tensor::zeros((1, JOINTS, 3), candle_core::DType::F32, &dev).unwrap();
        let delta = Var::ones((1, JOINTS, 3), candle_core::DType::F32, &dev).unwrap();
        let logits = Var::zeros((1, JOINTS), candle_core::DType::F32, &dev).unwrap();
        let r = Refinement {
            poses: vec![y0.clone(), (y0 + delta.as_tensor()).unwrap()],
            steps: vec![StepOutput {
                vis_logits: logits.as_tensor().clone(),
                delta: delta.as_tensor().clone(),
                state: None,
            }],
        };
        let joints =
            (Tensor::ones((1, JOINTS, 3), candle_core::DType::F32, &dev).unwrap() * 3.0).unwrap();
        (r, delta, logits, joints)
    }

    /// The loss with joint 6 (right hand) occluded, and its gradient w.r.t. the offsets.
    fn with_hand_occluded(cfg: &LossConfig) -> (LossParts, Vec<Vec<f32>>) {
        let (r, delta, _, joints) = setup();
        let mut vis = vec![1f32; JOINTS];
        vis[6] = 0.0;
        let visible = Tensor::from_vec(vis, (1, JOINTS), &Device::Cpu).unwrap();
        let l = loss(&r, &joints, &visible, cfg).unwrap();
        let g = l.total.backward().unwrap();
        let gd = g
            .get(delta.as_tensor())
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec2()
            .unwrap();
        (l, gd)
    }

    #[test]
    fn an_occluded_joint_contributes_no_offset_gradient() {
        let (l, gd) = with_hand_occluded(&LossConfig::default());
        assert_eq!(gd[6], [0.0, 0.0, 0.0]);
        // Visible joints: d/d delta of (delta - 3)^2 = 2 (1 - 3) = -4 per coordinate.
        for (j, row) in gd.iter().enumerate() {
            if j != 6 {
                for v in row {
                    assert!((v + 4.0).abs() < 1e-5, "joint {j}: {v}");
                }
            }
        }
        // 14 visible joints x 3 coordinates x (1 - 3)^2.
        assert!((l.offsets - 14.0 * 3.0 * 4.0).abs() < 1e-3);
    }

    #[test]
    fn an_occluded_weight_gives_occluded_joints_that_share_of_the_gradient() {
        let (l, gd) = with_hand_occluded(&LossConfig {
            lambda_alpha: 0.0,
            occluded_weight: 0.25,
            ..LossConfig::default()
        });
        // Visible joints -4 per coordinate as before; the occluded one a quarter of it.
        for (j, row) in gd.iter().enumerate() {
            let want = if j == 6 { -1.0 } else { -4.0 };
            for v in row {
                assert!((v - want).abs() < 1e-5, "joint {j}: {v}, expected {want}");
            }
        }
        assert!((l.offsets - (14.0 + 0.25) * 3.0 * 4.0).abs() < 1e-3);
    }

    #[test]
    fn visibility_cross_entropy_has_the_known_value_and_gradient() {
        let (r, _, logits, joints) = setup();
        let visible = Tensor::ones((1, JOINTS), candle_core::DType::F32, &Device::Cpu).unwrap();
        let cfg = LossConfig {
            lambda_alpha: 1.0,
            lambda_delta: 0.0,
            max_step: None,
            occluded_weight: 0.0,
        };
        let l = loss(&r, &joints, &visible, &cfg).unwrap();
        // Logit 0: -log(0.5) per joint.
        assert!((l.visibility - JOINTS as f32 * std::f32::consts::LN_2).abs() < 1e-4);
        let g = l.total.backward().unwrap();
        let gl: Vec<f32> = g
            .get(logits.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // d/dz BCE = sigmoid(z) - a = -0.5.
        assert!(gl.iter().all(|v| (v + 0.5).abs() < 1e-5));
    }

    #[test]
    fn the_bounded_step_limits_the_target() {
        let (r, _, _, joints) = setup();
        let visible = Tensor::ones((1, JOINTS), candle_core::DType::F32, &Device::Cpu).unwrap();
        let cfg = LossConfig {
            lambda_alpha: 0.0,
            lambda_delta: 1.0,
            max_step: Some(0.5),
            occluded_weight: 0.0,
        };
        let l = loss(&r, &joints, &visible, &cfg).unwrap();
        // Target: (3,3,3) scaled to length 0.5; prediction (1,1,1).
        let t = 0.5 / 3f32.sqrt();
        let expect = JOINTS as f32 * 3.0 * (1.0 - t).powi(2);
        assert!(
            (l.offsets - expect).abs() < 1e-3,
            "{} vs {expect}",
            l.offsets
        );
    }
}
