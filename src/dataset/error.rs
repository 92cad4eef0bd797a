//! Everything that can be wrong with a dataset folder, each with the file, line and field.

use std::path::PathBuf;

/// A dataset problem. Lines and columns are 1-based, as editors and `awk` count them.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a folder", path.display())]
    NotAFolder { path: PathBuf },
    #[error("{}: missing split {file} (a dataset needs train.tsv, val.tsv and test.tsv)", dir.display())]
    MissingSplit { dir: PathBuf, file: String },
    #[error("{}: empty split (no samples)", path.display())]
    EmptySplit { path: PathBuf },
    #[error("{}: no points", path.display())]
    NoPoints { path: PathBuf },
    #[error("{}:{line}: expected {expected} columns, found {found}{hint}", path.display())]
    ColumnCount {
        path: PathBuf,
        line: usize,
        found: usize,
        expected: usize,
        hint: String,
    },
    #[error("{}:{line}: column {column} ({field}): {text:?} is not a number", path.display())]
    NotANumber {
        path: PathBuf,
        line: usize,
        column: usize,
        field: String,
        text: String,
    },
    #[error("{}:{line}: column {column} ({field}): {value} is not finite", path.display())]
    NonFinite {
        path: PathBuf,
        line: usize,
        column: usize,
        field: String,
        value: f64,
    },
    #[error(
        "{}:{line}: columns {first}-{last} ({field}): not a rotation matrix \
         (max |R^T R - I| = {defect:.3e}, det = {det:.6}; tolerance {tolerance:.0e})",
        path.display()
    )]
    NotARotation {
        path: PathBuf,
        line: usize,
        first: usize,
        last: usize,
        field: String,
        defect: f64,
        det: f64,
        tolerance: f64,
    },
    #[error("{}: {message}", path.display())]
    Meta { path: PathBuf, message: String },
}

impl DatasetError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.into(),
            source,
        }
    }
}
