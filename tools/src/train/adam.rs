//! Adam with a checkpointable state.
//!
//! candle-nn's `AdamW` keeps its moments private, so a run could not be resumed exactly. This is
//! the same update (Kingma & Ba; identical to `AdamW` with zero weight decay, which a test
//! checks), over the named variables of a `VarMap`, with its moments and step count saved to and
//! restored from safetensors, plus global gradient-norm clipping.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use candle_nn::VarMap;

/// Adam's hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        AdamParams {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

struct Slot {
    name: String,
    /// Multiplier of the learning rate for this variable.
    lr_scale: f64,
    var: Var,
    m: Tensor,
    v: Tensor,
}

/// The optimiser.
pub struct Adam {
    params: AdamParams,
    slots: Vec<Slot>,
    step: u64,
}

impl Adam {
    /// An optimiser over every variable of `vars`, in name order.
    ///
    /// # Errors
    /// Tensor allocation errors.
    pub fn new(vars: &VarMap, params: AdamParams) -> Result<Self> {
        Adam::with_scales(vars, params, &[])
    }

    /// An optimiser whose variables named with one of the `prefixes` learn at
    /// `scale * lr` (the first matching prefix wins); the rest at `lr`.
    ///
    /// # Errors
    /// Tensor allocation errors.
    pub fn with_scales(
        vars: &VarMap,
        params: AdamParams,
        prefixes: &[(&str, f64)],
    ) -> Result<Self> {
        let data = vars
            .data()
            .lock()
            .map_err(|_| anyhow::anyhow!("var map lock poisoned"))?;
        let mut names: Vec<_> = data.keys().cloned().collect();
        names.sort();
        let mut slots = Vec::with_capacity(names.len());
        for name in names {
            let var = data[&name].clone();
            let m = var.zeros_like()?;
            let v = var.zeros_like()?;
            let lr_scale = prefixes
                .iter()
                .find(|(p, _)| name.starts_with(p))
                .map_or(1.0, |(_, s)| *s);
            slots.push(Slot {
                name,
                lr_scale,
                var,
                m,
                v,
            });
        }
        Ok(Adam {
            params,
            slots,
            step: 0,
        })
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The current learning rate.
    pub fn learning_rate(&self) -> f64 {
        self.params.lr
    }

    /// Changes the learning rate (for schedules).
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    /// The global L2 norm of the gradients.
    ///
    /// # Errors
    /// Tensor errors.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut sq = 0f64;
        for s in &self.slots {
            if let Some(g) = grads.get(s.var.as_tensor()) {
                sq += f64::from(
                    g.sqr()?
                        .sum_all()?
                        .to_dtype(candle_core::DType::F32)?
                        .to_scalar::<f32>()?,
                );
            }
        }
        Ok(sq.sqrt())
    }

    /// One update; gradients are first scaled down so their global norm is at most `clip`.
    /// Returns the gradient norm before clipping.
    ///
    /// # Errors
    /// Tensor errors, or a non-finite gradient norm (the update is then skipped).
    pub fn step(&mut self, grads: &GradStore, clip: Option<f64>) -> Result<f64> {
        let norm = self.grad_norm(grads)?;
        if !norm.is_finite() {
            bail!("gradient norm is {norm}: update skipped");
        }
        let scale = match clip {
            Some(c) if norm > c => c / norm,
            _ => 1.0,
        };
        self.step += 1;
        let AdamParams {
            lr,
            beta1,
            beta2,
            eps,
        } = self.params;
        let t = i32::try_from(self.step).unwrap_or(i32::MAX);
        let scale_m = 1.0 / (1.0 - beta1.powi(t));
        let scale_v = 1.0 / (1.0 - beta2.powi(t));
        for s in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                continue;
            };
            let g = if scale < 1.0 { (g * scale)? } else { g.clone() };
            // Detached: the moments must not keep each step's backward graph alive.
            let g = g.detach();
            s.m = ((&s.m * beta1)? + (&g * (1.0 - beta1))?)?.detach();
            s.v = ((&s.v * beta2)? + (g.sqr()? * (1.0 - beta2))?)?.detach();
            let update = ((&s.m * scale_m)? / ((&s.v * scale_v)?.sqrt()? + eps)?)?;
            s.var
                .set(&(s.var.as_tensor() - (update * (lr * s.lr_scale))?)?)?;
        }
        Ok(norm)
    }

    /// Saves moments, step count and learning rate to `path` (safetensors).
    ///
    /// # Errors
    /// I/O errors.
    pub fn save(&self, path: &Path) -> Result<()> {
        let dev = candle_core::Device::Cpu;
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for s in &self.slots {
            map.insert(format!("m.{}", s.name), s.m.clone());
            map.insert(format!("v.{}", s.name), s.v.clone());
        }
        map.insert("step".into(), Tensor::new(&[self.step as f64], &dev)?);
        map.insert("lr".into(), Tensor::new(&[self.params.lr], &dev)?);
        candle_core::safetensors::save(&map, path)
            .with_context(|| format!("writing optimiser state {}", path.display()))
    }

    /// Restores what [`Adam::save`] wrote; every variable must have its moments there.
    ///
    /// # Errors
    /// A missing or mis-shaped moment, named.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let dev = candle_core::Device::Cpu;
        let map = candle_core::safetensors::load(path, &dev)
            .with_context(|| format!("reading optimiser state {}", path.display()))?;
        let get = |k: &str| {
            map.get(k)
                .with_context(|| format!("{}: no tensor {k}", path.display()))
        };
        for s in &mut self.slots {
            let (m, v) = (
                get(&format!("m.{}", s.name))?,
                get(&format!("v.{}", s.name))?,
            );
            if m.dims() != s.var.dims() || v.dims() != s.var.dims() {
                bail!(
                    "{}: moments of {} have shape {:?}, the variable {:?}",
                    path.display(),
                    s.name,
                    m.dims(),
                    s.var.dims()
                );
            }
            s.m = m.clone();
            s.v = v.clone();
        }
        self.step = get("step")?
            .to_vec1::<f64>()?
            .first()
            .copied()
            .unwrap_or(0.0) as u64;
        self.params.lr = get("lr")?
            .to_vec1::<f64>()?
            .first()
            .copied()
            .unwrap_or(self.params.lr);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::{Optimizer, ParamsAdamW};

    fn problem(vars: &VarMap) -> Tensor {
        let vb = candle_nn::VarBuilder::from_varmap(vars, DType::F32, &Device::Cpu);
        vb.get_with_hints((3, 4), "w", candle_nn::Init::Const(0.5))
            .unwrap()
    }

    fn loss(w: &Tensor, k: usize) -> Tensor {
        let target = Tensor::arange(0f32, 12.0, &Device::Cpu)
            .unwrap()
            .reshape((3, 4))
            .unwrap();
        (w - (target * (k as f64 * 0.1)).unwrap())
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
    }

    #[test]
    fn matches_candle_adamw_without_weight_decay() {
        let (a, b) = (VarMap::new(), VarMap::new());
        let (wa, wb) = (problem(&a), problem(&b));
        let mut ours = Adam::new(
            &a,
            AdamParams {
                lr: 0.05,
                ..Default::default()
            },
        )
        .unwrap();
        let mut theirs = candle_nn::AdamW::new(
            b.all_vars(),
            ParamsAdamW {
                lr: 0.05,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        for k in 0..20 {
            ours.step(&loss(&wa, k).backward().unwrap(), None).unwrap();
            theirs.step(&loss(&wb, k).backward().unwrap()).unwrap();
        }
        let d = (wa - wb)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-6, "{d}");
    }

    #[test]
    fn a_resumed_run_continues_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (VarMap::new(), VarMap::new());
        let (wa, wb) = (problem(&a), problem(&b));
        let p = AdamParams {
            lr: 0.05,
            ..Default::default()
        };
        let mut first = Adam::new(&a, p).unwrap();
        for k in 0..10 {
            first
                .step(&loss(&wa, k).backward().unwrap(), Some(1.0))
                .unwrap();
        }
        // Checkpoint: weights and optimiser; restore into a fresh model and optimiser.
        a.save(dir.path().join("w.safetensors")).unwrap();
        first.save(&dir.path().join("opt.safetensors")).unwrap();
        let mut b = b;
        b.load(dir.path().join("w.safetensors")).unwrap();
        let mut second = Adam::new(&b, p).unwrap();
        second.load(&dir.path().join("opt.safetensors")).unwrap();
        assert_eq!(second.steps(), 10);
        for k in 10..20 {
            first
                .step(&loss(&wa, k).backward().unwrap(), Some(1.0))
                .unwrap();
            second
                .step(&loss(&wb, k).backward().unwrap(), Some(1.0))
                .unwrap();
        }
        let d = (wa - wb)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(d, 0.0);
    }

    #[test]
    fn clipping_bounds_the_step_and_bad_state_is_named() {
        let a = VarMap::new();
        let w = problem(&a);
        let mut opt = Adam::new(&a, AdamParams::default()).unwrap();
        let norm = opt
            .step(&loss(&w, 30).backward().unwrap(), Some(1e-3))
            .unwrap();
        assert!(norm > 1.0);
        let dir = tempfile::tempdir().unwrap();
        let empty: HashMap<String, Tensor> = HashMap::new();
        let p = dir.path().join("bad.safetensors");
        candle_core::safetensors::save(&empty, &p).unwrap();
        let e = opt.load(&p).unwrap_err().to_string();
        assert!(e.contains("no tensor m.w"), "{e}");
    }
}
