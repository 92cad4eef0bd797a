//! Checkpoints: a folder with `model.safetensors` (loadable by Python's `safetensors`) and
//! `manifest.json` (model spec, representation, whitening statistics, training dataset and
//! its cable length, epoch, seed, validation metrics, crate version).
//!
//! Each file is replaced atomically, weights first; the manifest records the weights' size
//! and hash, so a crash between the two renames is detected as a mismatch instead of loading
//! weights that belong to another epoch.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::features::{Features, Representation};
use crate::model::{Model, ModelSpec};

pub(crate) const WEIGHTS: &str = "model.safetensors";
pub(crate) const MANIFEST: &str = "manifest.json";
pub(crate) const FORMAT: &str = "dlo-checkpoint-1";

/// Validation metrics of a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValMetrics {
    /// The training loss on the validation split [m].
    pub loss: f64,
    /// Median and mean relative L3 error (fractions).
    pub median_rel: f64,
    pub mean_rel: f64,
}

/// The training dataset a checkpoint came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetRef {
    pub path: String,
    pub name: String,
    pub cable: Option<String>,
    /// Cable length [m] (from `meta.json`, else measured): what length scaling scales from.
    pub length_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WeightsRef {
    pub file: String,
    pub bytes: u64,
    /// FNV-1a 64 of the file, hex.
    pub fnv64: String,
    pub parameters: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub crate_version: String,
    pub model: ModelSpec,
    pub representation: Representation,
    pub features: Features,
    pub dataset: DatasetRef,
    pub augment: super::Augment,
    pub epoch: usize,
    pub seed: u64,
    pub val: Option<ValMetrics>,
    /// The full training spec (with budget and optimiser settings).
    pub train: serde_json::Value,
    /// The precision of the products it was trained in (older checkpoints: f32).
    #[serde(default)]
    pub precision: crate::model::fast::bf16::Precision,
    pub weights: WeightsRef,
    /// What trained it: the binary's commit, the training set's content hash, the CPU, the
    /// product path and the threads (older checkpoints: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::provenance::Provenance>,
}

/// Checkpoint problems, each naming the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a checkpoint manifest: {message}", path.display())]
    Manifest { path: PathBuf, message: String },
    #[error("{}: not a valid safetensors file ({message}); the checkpoint is corrupt or truncated", path.display())]
    Weights { path: PathBuf, message: String },
    #[error("{}: does not match its manifest ({message}); it was written by another epoch or damaged", path.display())]
    Mismatch { path: PathBuf, message: String },
    #[error("{}: {message}", path.display())]
    Incompatible { path: PathBuf, message: String },
}

pub(crate) fn fnv64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Writes named tensors as safetensors atomically; returns the reference to the file.
pub fn write_tensors(
    path: &Path,
    tensors: &HashMap<String, Tensor>,
) -> Result<WeightsRef, CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = crate::fsutil::temp_sibling(path);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    candle_core::safetensors::save(tensors, &tmp).map_err(|e| CheckpointError::Weights {
        path: tmp.clone(),
        message: e.to_string(),
    })?;
    let bytes = std::fs::read(&tmp).map_err(io)?;
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)?;
    Ok(WeightsRef {
        file: path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        bytes: bytes.len() as u64,
        fnv64: format!("{:016x}", fnv64(&bytes)),
        parameters: tensors.values().map(|t| t.elem_count()).sum(),
    })
}

/// Reads safetensors, checking size and hash against `expect` when given.
pub fn read_tensors(
    path: &Path,
    expect: Option<&WeightsRef>,
) -> Result<HashMap<String, Tensor>, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if let Some(w) = expect {
        let hash = format!("{:016x}", fnv64(&bytes));
        if bytes.len() as u64 != w.bytes || hash != w.fnv64 {
            return Err(CheckpointError::Mismatch {
                path: path.to_path_buf(),
                message: format!(
                    "{} bytes with hash {hash}, the manifest says {} bytes with hash {}",
                    bytes.len(),
                    w.bytes,
                    w.fnv64
                ),
            });
        }
    }
    candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| {
        CheckpointError::Weights {
            path: path.to_path_buf(),
            message: e.to_string(),
        }
    })
}

/// Saves a model with its manifest into `dir` (weights first, then the manifest).
pub(crate) fn save(
    dir: &Path,
    model: &Model,
    mut manifest: Manifest,
) -> Result<Manifest, CheckpointError> {
    let tensors: HashMap<String, Tensor> = model.params.tensors().into_iter().collect();
    manifest.weights = write_tensors(&dir.join(WEIGHTS), &tensors)?;
    let path = dir.join(MANIFEST);
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| CheckpointError::Manifest {
        path: path.clone(),
        message: e.to_string(),
    })?;
    crate::fsutil::write_atomic_bytes(&path, format!("{text}\n").as_bytes()).map_err(|source| {
        CheckpointError::Io {
            path: path.clone(),
            source,
        }
    })?;
    Ok(manifest)
}

pub(crate) fn read_manifest(dir: &Path) -> Result<Manifest, CheckpointError> {
    let path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&path).map_err(|source| CheckpointError::Io {
        path: path.clone(),
        source,
    })?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| CheckpointError::Manifest {
        path: path.clone(),
        message: format!("line {} column {}: {e}", e.line(), e.column()),
    })?;
    if m.format != FORMAT {
        return Err(CheckpointError::Manifest {
            path,
            message: format!("format {:?}, expected {FORMAT:?}", m.format),
        });
    }
    Ok(m)
}

/// Loads a checkpoint folder.
pub fn load(dir: &Path) -> Result<(Model, Manifest), CheckpointError> {
    let m = read_manifest(dir)?;
    let wpath = dir.join(&m.weights.file);
    let tensors = read_tensors(&wpath, Some(&m.weights))?;
    let model = Model::new(m.model.clone(), m.features.clone(), 0, &Device::Cpu).map_err(|e| {
        CheckpointError::Incompatible {
            path: dir.join(MANIFEST),
            message: e.to_string(),
        }
    })?;
    model
        .params
        .load(&tensors)
        .map_err(|message| CheckpointError::Incompatible {
            path: wpath.clone(),
            message: format!(
                "{message} (the weights are not those of a {} with representation {})",
                m.model.kind().label(),
                m.representation
            ),
        })?;
    Ok((model, m))
}

/// Loads a checkpoint that must have the given architecture and representation.
pub fn load_expecting(
    dir: &Path,
    spec: &ModelSpec,
    rep: &Representation,
) -> Result<(Model, Manifest), CheckpointError> {
    let m = read_manifest(dir)?;
    if &m.model != spec {
        return Err(CheckpointError::Incompatible {
            path: dir.join(MANIFEST),
            message: format!(
                "holds a {} ({:?}), not the requested {} ({:?})",
                m.model.kind().label(),
                m.model,
                spec.kind().label(),
                spec
            ),
        });
    }
    if &m.representation != rep {
        return Err(CheckpointError::Incompatible {
            path: dir.join(MANIFEST),
            message: format!(
                "uses representation {}, not the requested {rep}",
                m.representation
            ),
        });
    }
    load(dir)
}
