//! Seeded parameter initialisation.
//!
//! candle's CPU random generator cannot be seeded, so a `VarBuilder` over a plain `VarMap` gives
//! different initial weights on every run. [`seeded_var_builder`] creates each variable from its
//! `Init` hint exactly as candle does (same distributions and fans), but draws from a ChaCha
//! stream keyed by the seed and the variable's name, so the result does not depend on the order
//! in which layers are built either.

use std::sync::Mutex;

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::init::{FanInOut, NormalOrUniform};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Seeded {
    vars: VarMap,
    seed: u64,
    lock: Mutex<()>,
}

/// FNV-1a over the name: a stable stream id per variable.
fn name_stream(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A standard normal draw (Box-Muller; `rand_distr` is not needed for this).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn sample(init: Init, shape: &Shape, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let n = shape.elem_count();
    let uniform = |rng: &mut ChaCha8Rng, lo: f64, up: f64| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..=up) as f32).collect()
    };
    match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(rng, lo, up),
        Init::Randn { mean, stdev } => (0..n)
            .map(|_| (mean + stdev * normal(rng)) as f32)
            .collect(),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            let fan = match fan {
                FanInOut::FanIn => FanInOut::FanIn.for_shape(shape),
                FanInOut::FanOut => FanInOut::FanOut.for_shape(shape),
            };
            let std = non_linearity.gain() / (fan.max(1) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => {
                    let b = 3f64.sqrt() * std;
                    uniform(rng, -b, b)
                }
                NormalOrUniform::Normal => (0..n).map(|_| (std * normal(rng)) as f32).collect(),
            }
        }
    }
}

impl SimpleBackend for Seeded {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let _guard = self
            .lock
            .lock()
            .map_err(|_| candle_core::Error::Msg("seeded init lock poisoned".into()))?;
        let mut data = self
            .vars
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("var map lock poisoned".into()))?;
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!(
                    "shape mismatch for {name}: existing {:?}, requested {:?}",
                    v.shape(),
                    s
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(name_stream(name));
        let t = Tensor::from_vec(sample(h, &s, &mut rng), s, dev)?.to_dtype(dtype)?;
        let v = Var::from_tensor(&t)?;
        let out = v.as_tensor().clone();
        data.insert(name.to_string(), v);
        Ok(out)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        candle_core::bail!("seeded init: `{name}` requested without a shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.vars
            .data()
            .lock()
            .map(|d| d.contains_key(name))
            .unwrap_or(false)
    }
}

/// A `VarBuilder` that creates the variables of `vars` deterministically from `seed`.
pub fn seeded_var_builder(vars: &VarMap, seed: u64, device: &Device) -> VarBuilder<'static> {
    VarBuilder::from_backend(
        Box::new(Seeded {
            vars: vars.clone(),
            seed,
            lock: Mutex::new(()),
        }),
        DType::F32,
        device.clone(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use edge::model::config::Config;
    use edge::model::ref_net::RefNet;

    fn weights(seed: u64) -> Vec<(String, Vec<f32>)> {
        let vars = VarMap::new();
        RefNet::new(
            &Config::edge(),
            seeded_var_builder(&vars, seed, &Device::Cpu),
        )
        .unwrap();
        let data = vars.data().lock().unwrap();
        let mut out: Vec<_> = data
            .iter()
            .map(|(k, v)| (k.clone(), v.flatten_all().unwrap().to_vec1().unwrap()))
            .collect();
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    #[test]
    fn same_seed_same_weights_different_seed_different_weights() {
        let (a, b, c) = (weights(1), weights(1), weights(2));
        assert_eq!(a, b);
        assert_ne!(a, c);
        // Constant-initialised tensors agree whatever the seed.
        let fc = |w: &[(String, Vec<f32>)]| {
            w.iter()
                .find(|(k, _)| k == "loc.fc.weight")
                .unwrap()
                .1
                .clone()
        };
        assert_eq!(fc(&a), fc(&c));
        assert!(fc(&a).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn kaiming_uniform_has_the_right_spread() {
        let s = Shape::from((64, 32, 3, 3));
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let v = sample(candle_nn::init::DEFAULT_KAIMING_UNIFORM, &s, &mut rng);
        let bound = 3f64.sqrt() * 2f64.sqrt() / ((32 * 9) as f64).sqrt();
        assert!(v.iter().all(|&x| f64::from(x).abs() <= bound + 1e-6));
        let var = v.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / v.len() as f64;
        // Uniform(-b, b) has variance b^2 / 3.
        assert!((var / (bound * bound / 3.0) - 1.0).abs() < 0.05, "{var}");
        let n = sample(
            Init::Randn {
                mean: 1.0,
                stdev: 0.5,
            },
            &Shape::from(20000),
            &mut rng,
        );
        let mean = n.iter().map(|&x| f64::from(x)).sum::<f64>() / n.len() as f64;
        assert!((mean - 1.0).abs() < 0.02, "{mean}");
    }
}
