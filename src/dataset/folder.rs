//! A dataset folder: `train.tsv`, `val.tsv`, `test.tsv` and an optional `meta.json`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::DatasetError;
use super::sample::Sample;
use super::tsv;

/// The three splits of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    pub fn file_name(self) -> &'static str {
        match self {
            Split::Train => "train.tsv",
            Split::Val => "val.tsv",
            Split::Test => "test.tsv",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "val" | "validation" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            _ => Err(format!("unknown split {s:?} (train, val or test)")),
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where the samples came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Origin {
    /// Recorded on real robots (the paper's published sets).
    Recorded,
    /// Produced by this workbench's simulator.
    Simulated,
}

/// `meta.json`: what a dataset is. Every field the generator used is in `generator`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    /// Cable type, e.g. `two-wire`, `solar`, `braided`.
    pub cable: String,
    /// Cable length [m].
    pub length_m: f64,
    /// Cable diameter [m].
    pub diameter_m: f64,
    pub origin: Origin,
    /// Generator parameters (preset, overrides, sensing noise, move sizes), free-form.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<serde_json::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Free-text notes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
    /// Where recorded sets were installed from (`dlo dataset fetch` and `import`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<RecordedSource>,
}

/// Where a recorded set came from: the address it was downloaded from, the archive's SHA-256
/// and the folder it was in there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedSource {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub archive_sha256: Option<String>,
    /// The set's folder in the archive (or the folder given), as the authors named it.
    pub folder: String,
}

impl Meta {
    pub(crate) const FILE: &'static str = "meta.json";

    /// Reads `dir/meta.json` if present.
    pub fn read(dir: &Path) -> Result<Option<Meta>, DatasetError> {
        let path = dir.join(Meta::FILE);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
        let meta: Meta = serde_json::from_str(&text).map_err(|e| DatasetError::Meta {
            path: path.clone(),
            message: format!("line {} column {}: {e}", e.line(), e.column()),
        })?;
        if !(meta.length_m.is_finite() && meta.length_m > 0.0) {
            return Err(DatasetError::Meta {
                path,
                message: format!("field length_m: {} is not a positive length", meta.length_m),
            });
        }
        Ok(Some(meta))
    }

    /// Writes `dir/meta.json` atomically.
    pub fn write(&self, dir: &Path) -> Result<(), DatasetError> {
        let path = dir.join(Meta::FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| DatasetError::Meta {
            path: path.clone(),
            message: e.to_string(),
        })?;
        crate::fsutil::write_atomic_bytes(&path, format!("{text}\n").as_bytes())
            .map_err(|e| DatasetError::io(&path, e))
    }
}

/// A loaded dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub meta: Option<Meta>,
    pub train: Vec<Sample>,
    pub val: Vec<Sample>,
    pub test: Vec<Sample>,
}

impl Dataset {
    /// Loads and validates all three splits and `meta.json`.
    pub fn load(dir: &Path) -> Result<Dataset, DatasetError> {
        check_folder(dir)?;
        let meta = Meta::read(dir)?;
        let train = load_split(dir, Split::Train)?;
        let val = load_split(dir, Split::Val)?;
        let test = load_split(dir, Split::Test)?;
        Ok(Dataset {
            dir: dir.to_path_buf(),
            meta,
            train,
            val,
            test,
        })
    }

    pub fn split(&self, split: Split) -> &[Sample] {
        match split {
            Split::Train => &self.train,
            Split::Val => &self.val,
            Split::Test => &self.test,
        }
    }

    /// Name shown in lists: the folder name.
    pub fn name(&self) -> String {
        folder_name(&self.dir)
    }

    /// Cable length [m] from `meta.json`, else the median arc length of the training states.
    pub fn cable_length(&self) -> f64 {
        match &self.meta {
            Some(m) => m.length_m,
            None => super::stats::median_cable_length(&self.train),
        }
    }

    /// Writes the three splits and `meta.json` (each file atomically).
    pub fn write(&self) -> Result<(), DatasetError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| DatasetError::io(&self.dir, e))?;
        for split in Split::ALL {
            tsv::write_split(&self.dir.join(split.file_name()), self.split(split))?;
        }
        if let Some(meta) = &self.meta {
            meta.write(&self.dir)?;
        }
        Ok(())
    }
}

pub(crate) fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string())
}

fn check_folder(dir: &Path) -> Result<(), DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::NotAFolder {
            path: dir.to_path_buf(),
        });
    }
    Ok(())
}

/// Loads one split of the dataset in `dir`.
pub fn load_split(dir: &Path, split: Split) -> Result<Vec<Sample>, DatasetError> {
    let path = dir.join(split.file_name());
    if !path.exists() {
        return Err(DatasetError::MissingSplit {
            dir: dir.to_path_buf(),
            file: split.file_name().into(),
        });
    }
    tsv::read_split(&path)
}

/// The metadata and the sample count of each split of a validated dataset.
pub(crate) type CheckedDataset = (Option<Meta>, Vec<(Split, usize)>);

/// Sample counts of a validated dataset, split by split. Stops at the first bad file.
pub fn check(dir: &Path) -> Result<CheckedDataset, DatasetError> {
    check_folder(dir)?;
    for split in Split::ALL {
        if !dir.join(split.file_name()).exists() {
            return Err(DatasetError::MissingSplit {
                dir: dir.to_path_buf(),
                file: split.file_name().into(),
            });
        }
    }
    let meta = Meta::read(dir)?;
    let mut counts = Vec::new();
    for split in Split::ALL {
        counts.push((split, load_split(dir, split)?.len()));
    }
    Ok((meta, counts))
}

/// The joint values of a generated dataset's samples (`joints/<split>.tsv`: right and left
/// arm before the move, then after; 24 numbers per line), if the folder has them.
pub(crate) fn read_joints(dir: &Path, split: Split) -> Option<Vec<[f64; 24]>> {
    let text = std::fs::read_to_string(dir.join("joints").join(split.file_name())).ok()?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split('\t')
                .filter_map(|x| x.trim().parse().ok())
                .collect();
            (v.len() == 24).then(|| std::array::from_fn(|i| v[i]))
        })
        .collect()
}

/// Where each sample of a generated dataset came from (`provenance/<split>.tsv`): the
/// sequence id and the indices of its two states in that sequence.
pub(crate) fn read_provenance(dir: &Path, split: Split) -> Option<Vec<(u64, usize, usize)>> {
    let text = std::fs::read_to_string(dir.join("provenance").join(split.file_name())).ok()?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<&str> = l.split('\t').collect();
            Some((
                v.first()?.parse().ok()?,
                v.get(1)?.parse().ok()?,
                v.get(2)?.parse().ok()?,
            ))
        })
        .collect()
}
