//! Saving and loading models as one safetensors file each.
//!
//! Layout of a file written by [`save_model`]:
//! - one tensor per parameter, named by its module path (`gat1.lin.weight`, …), dtype F32, in
//!   burn's layout (a `Linear` weight is `[in, out]`, unlike PyTorch's `[out, in]`);
//! - header metadata `clothcorr.kind` (the model's [`SavedModel::KIND`], e.g. `"FlowNet3d"`) and
//!   `clothcorr.config` (its config as JSON), so a file alone rebuilds the model.
//!
//! The file can be inspected with any safetensors reader (`safetensors` in Python:
//! `safe_open(path, "np").metadata()`). Loading checks the header, the kind, the config and every
//! tensor's shape, and names the file and the fix in its error.

use std::io::Write;
use std::path::Path;

use burn::module::Module;
use burn::store::{ApplyResult, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use burn::tensor::Device;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{NetsError, Result};

/// Metadata key holding the model kind.
pub const KIND_KEY: &str = "clothcorr.kind";
/// Metadata key holding the model config as JSON.
pub const CONFIG_KEY: &str = "clothcorr.config";

/// A model that can be rebuilt from its config and so saved to and loaded from one file.
pub trait SavedModel: Module + Sized {
    /// The model's serde config.
    type Config: Serialize + DeserializeOwned;
    /// The model's name in the file's metadata.
    const KIND: &'static str;
    /// Builds a freshly initialised model from `config` on `device`.
    fn from_config(config: &Self::Config, device: &Device) -> Result<Self>;
}

/// How the tensor names and layouts in a file relate to the module.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Naming {
    /// Written by [`save_model`]: burn's names and layouts.
    Burn,
    /// Written by PyTorch (`state_dict` names, `Linear` weights `[out, in]`, LayerNorm
    /// `weight`/`bias`): mapped by burn-store's PyTorch adapter.
    PyTorch,
}

/// Writes `model` and its `config` to `path` (atomically: a temporary file, then a rename).
pub fn save_model<M: SavedModel>(model: &M, config: &M::Config, path: &Path) -> Result<()> {
    let config_json = serde_json::to_string(config).map_err(|e| NetsError::Config {
        model: M::KIND,
        reason: format!("cannot serialise the config: {e}"),
    })?;
    let mut store = SafetensorsStore::from_bytes(None)
        .metadata(KIND_KEY, M::KIND)
        .metadata(CONFIG_KEY, config_json);
    let write_err = |reason: String| NetsError::WeightsWrite {
        path: path.to_owned(),
        source: std::io::Error::other(reason),
    };
    model.save_into(&mut store).map_err(|e| write_err(e.to_string()))?;
    let bytes = store.get_bytes().map_err(|e| write_err(e.to_string()))?;
    clothcorr_io::write_atomic(path, |file| file.write_all(&bytes))
        .map_err(|source| NetsError::WeightsWrite { path: path.to_owned(), source })
}

/// Reads a model written by [`save_model`]: rebuilds it from the config in the file and loads
/// every tensor, checking shapes. Returns the model and its config.
pub fn load_model<M: SavedModel>(path: &Path, device: &Device) -> Result<(M, M::Config)> {
    let bytes = read_file(path)?;
    let metadata = read_metadata(path, &bytes)?;
    let corrupt = |reason: String| NetsError::WeightsCorrupt { path: path.to_owned(), reason };
    let kind = metadata
        .get(KIND_KEY)
        .ok_or_else(|| corrupt(format!("no `{KIND_KEY}` entry in the header metadata")))?;
    if kind != M::KIND {
        return Err(NetsError::WrongModel {
            path: path.to_owned(),
            expected: M::KIND,
            found: kind.clone(),
        });
    }
    let config_json = metadata
        .get(CONFIG_KEY)
        .ok_or_else(|| corrupt(format!("no `{CONFIG_KEY}` entry in the header metadata")))?;
    let config: M::Config = serde_json::from_str(config_json)
        .map_err(|e| corrupt(format!("the {} config does not parse: {e}", M::KIND)))?;
    let mut model = M::from_config(&config, device)?;
    apply_bytes(&mut model, path, bytes, Naming::Burn)?;
    Ok((model, config))
}

/// Loads the tensors of the safetensors file at `path` into an existing `module`, e.g. weights
/// written by the PyTorch reference script. Every parameter of the module must be in the file,
/// with its shape, and the file must hold nothing else.
pub fn load_module_weights<M: Module>(module: &mut M, path: &Path, naming: Naming) -> Result<()> {
    let bytes = read_file(path)?;
    read_metadata(path, &bytes)?;
    apply_bytes(module, path, bytes, naming)
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path)
        .map_err(|source| NetsError::WeightsMissing { path: path.to_owned(), source })
}

/// Parses and validates the whole header (offsets included); returns its metadata map.
fn read_metadata(path: &Path, bytes: &[u8]) -> Result<std::collections::HashMap<String, String>> {
    let corrupt = |reason: String| NetsError::WeightsCorrupt { path: path.to_owned(), reason };
    safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| corrupt(format!("not a safetensors file ({e})")))?;
    let (_, metadata) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| corrupt(format!("not a safetensors file ({e})")))?;
    Ok(metadata.metadata().clone().unwrap_or_default())
}

fn apply_bytes<M: Module>(
    module: &mut M,
    path: &Path,
    bytes: Vec<u8>,
    naming: Naming,
) -> Result<()> {
    let mut store = SafetensorsStore::from_bytes(Some(bytes)).validate(false).allow_partial(true);
    if naming == Naming::PyTorch {
        store = store.with_from_adapter(PyTorchToBurnAdapter);
    }
    let result = module
        .load_from(&mut store)
        .map_err(|e| NetsError::WeightsCorrupt { path: path.to_owned(), reason: e.to_string() })?;
    check_applied(path, &result)
}

fn check_applied(path: &Path, result: &ApplyResult) -> Result<()> {
    let mut problems: Vec<String> = result.errors.iter().map(|e| e.to_string()).collect();
    problems.extend(result.missing.iter().map(|(name, _)| format!("tensor '{name}' is missing")));
    problems.extend(
        result.unused.iter().map(|name| format!("tensor '{name}' is not part of the model")),
    );
    if problems.is_empty() {
        Ok(())
    } else {
        Err(NetsError::WeightsMismatch { path: path.to_owned(), details: problems.join("; ") })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::config::Config;
    use burn::nn::{Linear, LinearConfig};

    #[derive(Config, Debug)]
    struct TinyConfig {
        d_in: usize,
        d_out: usize,
    }

    #[derive(Module, Debug)]
    struct Tiny {
        lin: Linear,
    }

    impl SavedModel for Tiny {
        type Config = TinyConfig;
        const KIND: &'static str = "Tiny";
        fn from_config(config: &TinyConfig, device: &Device) -> Result<Self> {
            Ok(Tiny { lin: LinearConfig::new(config.d_in, config.d_out).init(device) })
        }
    }

    #[derive(Module, Debug)]
    struct Other {
        lin: Linear,
    }

    impl SavedModel for Other {
        type Config = TinyConfig;
        const KIND: &'static str = "Other";
        fn from_config(config: &TinyConfig, device: &Device) -> Result<Self> {
            Ok(Other { lin: LinearConfig::new(config.d_in, config.d_out).init(device) })
        }
    }

    fn values(lin: &Linear) -> Vec<f32> {
        lin.weight.val().into_data().try_to_vec().unwrap()
    }

    fn saved(dir: &tempfile::TempDir) -> (std::path::PathBuf, Tiny) {
        let device = Device::default();
        let config = TinyConfig::new(3, 2);
        let model = Tiny::from_config(&config, &device).unwrap();
        let path = dir.path().join("tiny.safetensors");
        save_model(&model, &config, &path).unwrap();
        (path, model)
    }

    #[test]
    fn round_trip_restores_config_and_bits() {
        let dir = tempfile::tempdir().unwrap();
        let (path, model) = saved(&dir);
        let (loaded, config) = load_model::<Tiny>(&path, &Device::default()).unwrap();
        assert_eq!((config.d_in, config.d_out), (3, 2));
        assert_eq!(values(&loaded.lin), values(&model.lin));
        let bias = |m: &Tiny| -> Vec<f32> {
            m.lin.bias.as_ref().unwrap().val().into_data().try_to_vec().unwrap()
        };
        assert_eq!(bias(&loaded), bias(&model));
    }

    #[test]
    fn missing_file_names_the_path() {
        let err = load_model::<Tiny>(Path::new("/nonexistent/x.safetensors"), &Device::default())
            .unwrap_err();
        assert!(matches!(err, NetsError::WeightsMissing { .. }));
        assert!(err.to_string().contains("/nonexistent/x.safetensors"), "{err}");
    }

    #[test]
    fn corrupt_and_truncated_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = saved(&dir);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        let err = load_model::<Tiny>(&path, &Device::default()).unwrap_err();
        assert!(matches!(err, NetsError::WeightsCorrupt { .. }), "{err}");
        std::fs::write(&path, b"definitely not safetensors").unwrap();
        let err = load_model::<Tiny>(&path, &Device::default()).unwrap_err();
        assert!(matches!(err, NetsError::WeightsCorrupt { .. }), "{err}");
        assert!(err.to_string().contains("tiny.safetensors"), "{err}");
    }

    #[test]
    fn wrong_model_kind_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = saved(&dir);
        let err = load_model::<Other>(&path, &Device::default()).unwrap_err();
        assert!(matches!(err, NetsError::WrongModel { .. }), "{err}");
    }

    #[test]
    fn wrong_shapes_are_a_mismatch_naming_the_tensor() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = saved(&dir);
        let mut wide = Tiny::from_config(&TinyConfig::new(4, 2), &Device::default()).unwrap();
        let err = load_module_weights(&mut wide, &path, Naming::Burn).unwrap_err();
        assert!(matches!(err, NetsError::WeightsMismatch { .. }), "{err}");
        assert!(err.to_string().contains("lin.weight"), "{err}");
    }

    #[test]
    fn extra_or_missing_tensors_are_a_mismatch() {
        #[derive(Module, Debug)]
        struct Two {
            lin: Linear,
            more: Linear,
        }
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = saved(&dir);
        let device = Device::default();
        let mut two = Two {
            lin: LinearConfig::new(3, 2).init(&device),
            more: LinearConfig::new(2, 2).init(&device),
        };
        let err = load_module_weights(&mut two, &path, Naming::Burn).unwrap_err();
        assert!(err.to_string().contains("more.weight"), "{err}");
    }
}
