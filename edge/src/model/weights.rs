//! A trained model on disk: `NAME.safetensors` (the tensors) next to `NAME.json` (the
//! configuration, the training set's mean pose and where the weights came from).
//!
//! Loading checks every tensor the configuration needs: a missing tensor or one of the wrong
//! shape is an error that names it.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::config::Config;
use super::input::Pose;
use super::ref_net::RefNet;

/// The JSON side of a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Network configuration.
    pub config: Config,
    /// Mean pose of the training set relative to the person's depth-point centroid, metres.
    pub mean_pose: Pose,
    /// The view it was trained for (`top` or `side`).
    pub view: String,
    /// The command that produced the weights.
    pub command: String,
}

/// Errors of loading a model file.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// A file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The JSON is not a model description.
    #[error("{path} is not a model description: {source}")]
    Meta {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// The safetensors file does not fit the configuration.
    #[error("{path}: {source}")]
    Tensors {
        /// The file.
        path: PathBuf,
        /// candle's message, which names the tensor.
        source: candle_core::Error,
    },
}

/// The two paths of a model called `base` (with or without an extension).
pub fn model_paths(base: &Path) -> (PathBuf, PathBuf) {
    (
        base.with_extension("safetensors"),
        base.with_extension("json"),
    )
}

/// Reads the JSON side of a model.
///
/// # Errors
/// [`WeightsError::Io`] or [`WeightsError::Meta`].
pub fn read_meta(base: &Path) -> Result<ModelMeta, WeightsError> {
    let (_, json) = model_paths(base);
    let text = std::fs::read_to_string(&json).map_err(|source| WeightsError::Io {
        path: json.clone(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| WeightsError::Meta { path: json, source })
}

/// Loads a model: its description and the network with its weights.
///
/// # Errors
/// A [`WeightsError`] naming the file and, for tensors, the tensor.
pub fn load(base: &Path, device: &Device) -> Result<(ModelMeta, RefNet), WeightsError> {
    let meta = read_meta(base)?;
    let (st, _) = model_paths(base);
    let tensors =
        candle_core::safetensors::load(&st, device).map_err(|source| WeightsError::Tensors {
            path: st.clone(),
            source,
        })?;
    let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
    let net = RefNet::new(&meta.config, vb).map_err(|source| WeightsError::Tensors {
        path: st.clone(),
        source,
    })?;
    Ok((meta, net))
}

/// Writes a model: the variables of `vars` to `base.safetensors` and `meta` to `base.json`.
///
/// # Errors
/// A file that cannot be written (named).
pub fn save(base: &Path, vars: &candle_nn::VarMap, meta: &ModelMeta) -> Result<(), WeightsError> {
    let (st, json) = model_paths(base);
    vars.save(&st).map_err(|source| WeightsError::Tensors {
        path: st.clone(),
        source,
    })?;
    let text = serde_json::to_string_pretty(meta).map_err(|source| WeightsError::Meta {
        path: json.clone(),
        source,
    })?;
    std::fs::write(&json, text).map_err(|source| WeightsError::Io { path: json, source })
}

/// Loads either kind of model file: `X.gguf` (quantised, see [`super::gguf`]) or `X` for
/// `X.safetensors` + `X.json`.
///
/// # Errors
/// As [`load`] and [`super::gguf::load`].
pub fn load_any(path: &Path, device: &Device) -> Result<(ModelMeta, RefNet), WeightsError> {
    if path.extension().is_some_and(|e| e == "gguf") {
        super::gguf::load(path, device)
    } else {
        load(path, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::JOINTS;
    use candle_nn::VarMap;

    fn save(dir: &Path, cfg: &Config) -> PathBuf {
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu);
        RefNet::new(cfg, vb).unwrap();
        let base = dir.join("m");
        let meta = ModelMeta {
            config: cfg.clone(),
            mean_pose: [[0.0; 3]; JOINTS],
            view: "top".into(),
            command: "test".into(),
        };
        super::save(&base, &vars, &meta).unwrap();
        base
    }

    #[test]
    fn a_saved_model_loads_back() {
        let dir = tempfile::tempdir().unwrap();
        let base = save(dir.path(), &Config::edge());
        let (meta, net) = load(&base, &Device::Cpu).unwrap();
        assert_eq!(meta.config, Config::edge());
        assert_eq!(net.config().preset, "edge");
    }

    #[test]
    fn wrong_shapes_and_missing_tensors_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let base = save(dir.path(), &Config::edge());
        // The JSON now claims a wider dense layer than the tensors hold.
        let mut meta = read_meta(&base).unwrap();
        meta.config.dense = vec![128];
        std::fs::write(
            base.with_extension("json"),
            serde_json::to_string(&meta).unwrap(),
        )
        .unwrap();
        let e = load(&base, &Device::Cpu).err().unwrap().to_string();
        assert!(e.contains("trunk.fc0.weight"), "{e}");
        // A configuration with a spatial transformer the tensors lack.
        let base2 = {
            let d2 = dir.path().join("b");
            std::fs::create_dir(&d2).unwrap();
            save(
                &d2,
                &Config {
                    spatial_transformer: false,
                    ..Config::edge()
                },
            )
        };
        let mut meta = read_meta(&base2).unwrap();
        meta.config.spatial_transformer = true;
        std::fs::write(
            base2.with_extension("json"),
            serde_json::to_string(&meta).unwrap(),
        )
        .unwrap();
        let e = load(&base2, &Device::Cpu).err().unwrap().to_string();
        assert!(e.contains("loc.conv0.weight"), "{e}");
        // Garbage JSON and a missing file name the file.
        std::fs::write(base.with_extension("json"), "{not json").unwrap();
        let e = load(&base, &Device::Cpu).err().unwrap().to_string();
        assert!(e.contains("m.json"), "{e}");
        let e = load(&dir.path().join("absent"), &Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("absent.json"), "{e}");
    }
}
