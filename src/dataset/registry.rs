//! Finds datasets: every folder under `runs/datasets/` plus folders named on the command line.

use std::path::{Path, PathBuf};

use super::folder::{Meta, Split, folder_name};

/// A dataset folder found on disk, described without parsing its splits.
#[derive(Debug, Clone)]
pub struct DatasetEntry {
    pub name: String,
    pub dir: PathBuf,
    pub meta: Option<Meta>,
    /// Why `meta.json` could not be read, if it could not.
    pub meta_error: Option<String>,
    /// Sample lines in train / val / test (None when the file is missing).
    pub lines: [Option<usize>; 3],
}

impl DatasetEntry {
    pub fn describe(dir: &Path) -> DatasetEntry {
        let (meta, meta_error) = match Meta::read(dir) {
            Ok(m) => (m, None),
            Err(e) => (None, Some(e.to_string())),
        };
        let lines = Split::ALL.map(|s| count_lines(&dir.join(s.file_name())));
        DatasetEntry {
            name: folder_name(dir),
            dir: dir.to_path_buf(),
            meta,
            meta_error,
            lines,
        }
    }

    /// All three splits are present.
    pub fn is_complete(&self) -> bool {
        self.lines.iter().all(|l| l.is_some())
    }
}

/// Where datasets live inside a runs folder.
pub(crate) fn datasets_dir(runs: &Path) -> PathBuf {
    runs.join("datasets")
}

/// A dataset argument: an existing folder, or the name of one under `runs/datasets/`.
pub(crate) fn resolve(arg: &str, runs: &Path) -> PathBuf {
    let p = PathBuf::from(arg);
    if p.is_dir() {
        return p;
    }
    let named = datasets_dir(runs).join(arg);
    if named.is_dir() { named } else { p }
}

fn looks_like_dataset(dir: &Path) -> bool {
    dir.is_dir()
        && (dir.join(Meta::FILE).exists()
            || Split::ALL.iter().any(|s| dir.join(s.file_name()).exists()))
}

/// Datasets under `runs/datasets/` (sorted by name) followed by `extra` folders.
pub fn discover(runs: &Path, extra: &[PathBuf]) -> Vec<DatasetEntry> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(datasets_dir(runs))
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| looks_like_dataset(p))
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    for e in extra {
        if looks_like_dataset(e) && !dirs.iter().any(|d| same_dir(d, e)) {
            dirs.push(e.clone());
        }
    }
    dirs.iter().map(|d| DatasetEntry::describe(d)).collect()
}

fn same_dir(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// Non-empty, non-comment lines of a file: the sample count of a valid split.
fn count_lines(path: &Path) -> Option<usize> {
    let text = std::fs::read(path).ok()?;
    Some(
        text.split(|b| *b == b'\n')
            .filter(|l| {
                let t = l.trim_ascii();
                !t.is_empty() && t[0] != b'#'
            })
            .count(),
    )
}
