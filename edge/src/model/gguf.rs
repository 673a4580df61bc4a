//! The quantised model file: one GGUF (candle's writer and reader) holding every tensor of a
//! model plus its JSON description (`ceiling_pose.meta`).
//!
//! Dense and LSTM weights are quantised (Q8_0, or Q4K where the input width is a multiple of
//! 256 and Q8_0 otherwise); convolutions, biases and everything else stay f32, because candle has
//! no quantised convolution and im2col through `QMatMul` is slower than f32 convolution here.
//! LSTM weights are stored transposed, (4h, in), the layout `QMatMul` multiplies with.

use std::collections::HashMap;
use std::path::Path;

use candle_core::quantized::{gguf_file, GgmlDType, QTensor};
use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;

use super::ref_net::RefNet;
use super::weights::{model_paths, read_meta, ModelMeta, WeightsError};

/// Metadata key of the JSON model description.
pub const META_KEY: &str = "ceiling_pose.meta";

/// Quantisation of the dense and LSTM weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quant {
    /// 8-bit blocks of 32.
    Q8_0,
    /// 4-bit K-quant (super-blocks of 256); layers narrower than that use Q8_0.
    Q4K,
}

impl Quant {
    /// Parses `q8_0` or `q4k`.
    pub fn parse(s: &str) -> Option<Quant> {
        match s.to_ascii_lowercase().as_str() {
            "q8_0" | "q8" => Some(Quant::Q8_0),
            "q4k" | "q4_k" => Some(Quant::Q4K),
            _ => None,
        }
    }
}

fn is_lstm(name: &str) -> bool {
    name == "lstm.w_ih" || name == "lstm.w_hh"
}

/// The GGUF dtype a 2-D weight with `input` columns gets under `q`.
fn dtype_for(q: Quant, input: usize) -> GgmlDType {
    match q {
        Quant::Q4K if input % 256 == 0 => GgmlDType::Q4K,
        _ if input % 32 == 0 => GgmlDType::Q8_0,
        _ => GgmlDType::F32,
    }
}

/// What [`quantize`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantReport {
    /// (tensor, dtype) of every tensor.
    pub tensors: Vec<(String, String)>,
    /// Size of the f32 safetensors file, bytes.
    pub f32_bytes: u64,
    /// Size of the GGUF file, bytes.
    pub gguf_bytes: u64,
}

fn tensors_err(path: &Path) -> impl Fn(candle_core::Error) -> WeightsError + '_ {
    move |source| WeightsError::Tensors {
        path: path.to_path_buf(),
        source,
    }
}

/// Quantises the model `base` (`.safetensors` + `.json`) into the GGUF file `out`.
///
/// # Errors
/// Unreadable inputs or an unwritable output (named).
pub fn quantize(base: &Path, out: &Path, q: Quant) -> Result<QuantReport, WeightsError> {
    let meta = read_meta(base)?;
    let (st, _) = model_paths(base);
    let f32_tensors =
        candle_core::safetensors::load(&st, &Device::Cpu).map_err(tensors_err(&st))?;
    let mut names: Vec<&String> = f32_tensors.keys().collect();
    names.sort();
    let mut qs = Vec::new();
    let mut report = Vec::new();
    for name in names {
        let t = &f32_tensors[name];
        let qt = match t.dims() {
            [_, _] => {
                let w = if is_lstm(name) {
                    t.t().and_then(|x| x.contiguous())
                } else {
                    Ok(t.clone())
                }
                .map_err(tensors_err(&st))?;
                let dtype = dtype_for(q, w.dim(1).map_err(tensors_err(&st))?);
                QTensor::quantize(&w, dtype)
            }
            _ => QTensor::quantize(t, GgmlDType::F32),
        }
        .map_err(|e| WeightsError::Tensors {
            path: st.clone(),
            source: candle_core::Error::Msg(format!("{name}: {e}")),
        })?;
        report.push((name.clone(), format!("{:?}", qt.dtype())));
        qs.push((name.clone(), qt));
    }
    let json = serde_json::to_string(&meta).map_err(|source| WeightsError::Meta {
        path: out.to_path_buf(),
        source,
    })?;
    let io = |source| WeightsError::Io {
        path: out.to_path_buf(),
        source,
    };
    let mut file = std::fs::File::create(out).map_err(io)?;
    let value = gguf_file::Value::String(json);
    let refs: Vec<(&str, &QTensor)> = qs.iter().map(|(n, t)| (n.as_str(), t)).collect();
    gguf_file::write(&mut file, &[(META_KEY, &value)], &refs).map_err(tensors_err(out))?;
    let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    Ok(QuantReport {
        tensors: report,
        f32_bytes: size(&st),
        gguf_bytes: size(out),
    })
}

/// Loads a GGUF model written by [`quantize`]: the network runs its dense and LSTM layers on
/// the quantised weights.
///
/// # Errors
/// A file that is not such a model, or tensors that do not fit its configuration (named).
pub fn load(path: &Path, device: &Device) -> Result<(ModelMeta, RefNet), WeightsError> {
    let io = |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let content = gguf_file::Content::read(&mut file).map_err(tensors_err(path))?;
    let meta: ModelMeta = match content.metadata.get(META_KEY) {
        Some(gguf_file::Value::String(s)) => {
            serde_json::from_str(s).map_err(|source| WeightsError::Meta {
                path: path.to_path_buf(),
                source,
            })?
        }
        _ => {
            return Err(WeightsError::Tensors {
                path: path.to_path_buf(),
                source: candle_core::Error::Msg(format!(
                    "not a ceiling-pose model: no {META_KEY} metadata"
                )),
            })
        }
    };
    let mut f32s: HashMap<String, Tensor> = HashMap::new();
    let mut quant: HashMap<String, QTensor> = HashMap::new();
    let names: Vec<String> = content.tensor_infos.keys().cloned().collect();
    for name in names {
        let qt = content
            .tensor(&mut file, &name, device)
            .map_err(tensors_err(path))?;
        let mut t = qt.dequantize(device).map_err(tensors_err(path))?;
        if is_lstm(&name) {
            t = t
                .t()
                .and_then(|x| x.contiguous())
                .map_err(tensors_err(path))?;
        }
        f32s.insert(name.clone(), t);
        quant.insert(name, qt);
    }
    let vb = VarBuilder::from_tensors(f32s, DType::F32, device);
    let mut net = RefNet::new(&meta.config, vb).map_err(tensors_err(path))?;
    net.quantize_from(quant).map_err(tensors_err(path))?;
    Ok((meta, net))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::{Config, JOINTS};
    use candle_nn::VarMap;

    fn saved(dir: &Path) -> std::path::PathBuf {
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu);
        RefNet::new(&Config::edge(), vb).unwrap();
        // Deterministic weights of the initialiser's scale, a function of each tensor's name
        // and shape only: weights drawn from (or scaled by) candle's random initialiser gave
        // another output scale, and so another relative quantisation error, on every run.
        for (name, var) in vars.data().lock().unwrap().iter() {
            let t = var.as_tensor();
            let dims = t.dims();
            let fan_in: usize = if dims.len() >= 2 {
                dims[1..].iter().product()
            } else {
                dims.iter().product()
            };
            let bound = (1.0 / fan_in.max(1) as f32).sqrt();
            let salt = name
                .bytes()
                .fold(0f32, |h, b| (h * 0.618 + f32::from(b)) % 1000.0);
            let values: Vec<f32> = (0..t.elem_count())
                .map(|i| {
                    let x = ((i as f32 * 12.9898 + salt).sin() * 43_758.547).fract();
                    bound * x
                })
                .collect();
            var.set(&Tensor::from_vec(values, t.shape(), &Device::Cpu).unwrap())
                .unwrap();
        }
        let base = dir.join("m");
        let meta = ModelMeta {
            config: Config::edge(),
            mean_pose: [[0.0; 3]; JOINTS],
            view: "top".into(),
            command: "test".into(),
        };
        super::super::weights::save(&base, &vars, &meta).unwrap();
        base
    }

    fn step_outputs(net: &RefNet) -> Vec<f32> {
        let g = net.config().glimpse.size;
        let x = Tensor::rand(0f32, 1.0, (2, JOINTS, g, g), &Device::Cpu).unwrap();
        // Fixed input: the same pseudo-random tensor for both networks.
        let x = (x * 0.0)
            .unwrap()
            .broadcast_add(
                &Tensor::arange(0f32, (g * g) as f32, &Device::Cpu)
                    .unwrap()
                    .reshape((g, g))
                    .unwrap()
                    .affine(1.0 / (g * g) as f64, 0.0)
                    .unwrap(),
            )
            .unwrap();
        let out = net.step(&x, None).unwrap();
        let mut v: Vec<f32> = out.vis_logits.flatten_all().unwrap().to_vec1().unwrap();
        v.extend(out.delta.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        v
    }

    #[test]
    fn quantised_models_load_and_stay_close_to_f32() {
        let dir = tempfile::tempdir().unwrap();
        let base = saved(dir.path());
        let (_, f32_net) = super::super::weights::load(&base, &Device::Cpu).unwrap();
        let reference = step_outputs(&f32_net);
        let scale = reference.iter().map(|v| v.abs()).fold(0f32, f32::max);
        // Measured: 0.06 % (Q8_0) and 0.28 % (Q4K) of the output scale; the bounds leave room
        // for another platform's summation order, not for a broken quantisation.
        for (q, tol) in [(Quant::Q8_0, 0.005f32), (Quant::Q4K, 0.03)] {
            let out = dir.path().join(format!("m-{q:?}.gguf"));
            let rep = quantize(&base, &out, q).unwrap();
            assert!(rep.gguf_bytes < rep.f32_bytes, "{rep:?}");
            let dtype = |n: &str| rep.tensors.iter().find(|t| t.0 == n).unwrap().1.clone();
            assert_eq!(dtype("trunk.s0c0.weight"), "F32", "convolutions stay f32");
            assert_eq!(dtype("trunk.fc0.bias"), "F32");
            if q == Quant::Q4K {
                assert_eq!(dtype("lstm.w_ih"), "Q4K");
                // 576 inputs is not a multiple of 256.
                assert_eq!(dtype("trunk.fc0.weight"), "Q8_0");
            } else {
                assert_eq!(dtype("lstm.w_hh"), "Q8_0");
            }
            let (meta, net) = load(&out, &Device::Cpu).unwrap();
            assert_eq!(meta.config, Config::edge());
            let got = step_outputs(&net);
            let worst = got
                .iter()
                .zip(&reference)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(worst <= tol * scale, "{q:?}: off by {worst} of {scale}");
            assert!(worst > 0.0, "{q:?}: the quantised layers are in use");
        }
    }

    #[test]
    fn a_foreign_gguf_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("other.gguf");
        let mut f = std::fs::File::create(&p).unwrap();
        let t = QTensor::quantize(
            &Tensor::zeros(32, DType::F32, &Device::Cpu).unwrap(),
            GgmlDType::F32,
        )
        .unwrap();
        gguf_file::write(&mut f, &[], &[("x", &t)]).unwrap();
        drop(f);
        let e = load(&p, &Device::Cpu).err().unwrap().to_string();
        assert!(e.contains(META_KEY) && e.contains("other.gguf"), "{e}");
        let e = load(&dir.path().join("missing.gguf"), &Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("missing.gguf"), "{e}");
    }
}
