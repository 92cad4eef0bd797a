//! What made a result: the binary's git commit, the dataset's content hash, the CPU, the
//! product path and the thread count. Recorded in checkpoint manifests and sweep results, so a
//! number can be traced to the code, data and machine that produced it.

use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// The git commit the binary was built from ("unknown" outside a checkout).
pub const GIT_COMMIT: &str = env!("DLO_GIT_COMMIT");
/// "clean" or "dirty": whether tracked files differed from that commit; "unknown" without git.
pub const GIT_TREE: &str = env!("DLO_GIT_TREE");

/// `dlo --version`: the crate version, the commit and the work tree's state.
pub fn version() -> String {
    format!(
        "{} (commit {}, {} tree)",
        env!("CARGO_PKG_VERSION"),
        GIT_COMMIT,
        GIT_TREE
    )
}

/// The commit, with `+dirty` where the tree had changes.
pub fn commit() -> String {
    match GIT_TREE {
        "dirty" => format!("{GIT_COMMIT}+dirty"),
        _ => GIT_COMMIT.to_string(),
    }
}

/// The CPU's model name (`/proc/cpuinfo`), or the architecture where it is not known.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// The three split files whose content names a dataset.
pub const SPLIT_FILES: [&str; 3] = ["train.tsv", "val.tsv", "test.tsv"];

/// The dataset's content hash: SHA-256 of what `sha256sum train.tsv val.tsv test.tsv` prints
/// in its folder, so that `cd D && sha256sum train.tsv val.tsv test.tsv | sha256sum` checks it.
pub fn dataset_sha256(dir: &Path) -> std::io::Result<String> {
    let mut listing = String::new();
    for f in SPLIT_FILES {
        listing.push_str(&format!("{}  {f}\n", file_sha256(&dir.join(f))?));
    }
    Ok(hex(&Sha256::digest(listing.as_bytes())))
}

/// The SHA-256 of a file, hex, read in 1 MB blocks; an error names the file.
pub fn file_sha256(path: &Path) -> std::io::Result<String> {
    let named =
        |e: std::io::Error| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()));
    let mut file = std::fs::File::open(path).map_err(named)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(named)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex(&h.finalize()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// What produced a checkpoint or a result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The binary's git commit (`+dirty` where its tree had changes).
    pub git_commit: String,
    /// [`dataset_sha256`] of the training set; `None` where its files could not be read.
    pub dataset_sha256: Option<String>,
    /// The CPU's model name.
    pub cpu: String,
    /// What ran the matrix products (the line `describe` prints).
    pub product_path: String,
    /// Threads the work was split over.
    pub threads: usize,
}

impl Provenance {
    /// The provenance of work on `dataset` (its folder) with `threads` threads, the products
    /// run as `product_path` says.
    pub fn now(dataset: Option<&Path>, product_path: String, threads: usize) -> Provenance {
        Provenance {
            git_commit: commit(),
            dataset_sha256: dataset.and_then(|d| dataset_sha256(d).ok()),
            cpu: cpu_model(),
            product_path,
            threads,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dataset_hash_is_sha256sum_of_sha256sums_listing() {
        let d = tempfile::tempdir().unwrap();
        for (f, body) in SPLIT_FILES.iter().zip(["a\n", "b\n", "c\n"]) {
            std::fs::write(d.path().join(f), body).unwrap();
        }
        // sha256sum of each, as `sha256sum train.tsv val.tsv test.tsv` prints it.
        let listing = "87428fc522803d31065e7bce3cf03fe475096631e5e07bbd7a0fde60c4cf25c7  train.tsv\n\
                       0263829989b6fd954f72baaf2fc64bc2e2f01d692d4de72986ea808f6e99813f  val.tsv\n\
                       a3a5e715f0cc574a73c3f9bebb6bc24f32ffd5b67b387244c2c909da779a1478  test.tsv\n";
        assert_eq!(
            dataset_sha256(d.path()).unwrap(),
            hex(&Sha256::digest(listing.as_bytes()))
        );
        std::fs::write(d.path().join("val.tsv"), "B\n").unwrap();
        assert_ne!(
            dataset_sha256(d.path()).unwrap(),
            hex(&Sha256::digest(listing.as_bytes()))
        );
    }
}
