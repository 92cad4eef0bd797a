//! The paper's real recordings: download the authors' archive (`dlo dataset fetch paper`) or
//! take one copied by hand (`dlo dataset import`), find every set in it, identify each cable,
//! check every row, and install the sets under `runs/datasets/` with a `meta.json` that says
//! where they came from.
//!
//! Installing is atomic: the archive is unpacked into a staging folder beside `runs/datasets/`, every
//! set in it is identified and checked there, and only then are the sets renamed into place. A
//! folder that cannot be identified, or a bad row anywhere, installs nothing. A download that
//! breaks off leaves its bytes in a `.part` file that the next run continues with an HTTP range
//! request.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use super::folder::{Meta, Origin, Split};

/// Where the authors publish the archive of their prepared datasets (their `get_data.sh`).
pub const PAPER_DATA_URL: &str = "https://chmura.put.poznan.pl/s/DAezwb61DQaddnS/download";

/// The archive's address: `DLO_PAPER_DATA_URL`, else [`PAPER_DATA_URL`].
pub fn paper_data_url() -> String {
    std::env::var("DLO_PAPER_DATA_URL")
        .ok()
        .filter(|u| !u.is_empty())
        .unwrap_or_else(|| PAPER_DATA_URL.to_string())
}

/// A set the archive is known to hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownSet {
    /// The name it is installed under (as the workbench names its presets, `recorded-` first).
    pub name: &'static str,
    pub cable: &'static str,
    pub length_m: f64,
    pub diameter_m: f64,
    /// The folder name the authors' code reads, where it identifies the set.
    pub folder: Option<&'static str>,
    /// Train / val / test samples (the paper's table), where they identify the set.
    pub sizes: Option<[usize; 3]>,
}

/// The sets of the authors' archive (reference facts, sections 1 and 7). The two-wire sets are
/// identified by their folder names, the solar and braided ones (whose folders, `_p2` and
/// `_p3`, do not say which is which) by their split sizes.
pub const KNOWN_SETS: [KnownSet; 6] = [
    KnownSet {
        name: "recorded-two-wire-50",
        cable: "two-wire",
        length_m: 0.50,
        diameter_m: 0.0069,
        folder: Some("06_09_final_off3cm_50cm"),
        sizes: Some([38698, 9182, 6200]),
    },
    KnownSet {
        name: "recorded-two-wire-45",
        cable: "two-wire",
        length_m: 0.45,
        diameter_m: 0.0069,
        folder: Some("06_09_final_off3cm_45cm"),
        sizes: Some([8848, 3284, 2474]),
    },
    KnownSet {
        name: "recorded-two-wire-40",
        cable: "two-wire",
        length_m: 0.40,
        diameter_m: 0.0069,
        folder: Some("06_09_final_off3cm_40cm"),
        sizes: Some([7414, 2824, 3026]),
    },
    KnownSet {
        name: "recorded-two-wire-55",
        cable: "two-wire",
        length_m: 0.55,
        diameter_m: 0.0069,
        folder: Some("04_17_final_off3cm_55cm"),
        sizes: None,
    },
    KnownSet {
        name: "recorded-solar-50",
        cable: "solar",
        length_m: 0.50,
        diameter_m: 0.0058,
        folder: None,
        sizes: Some([3378, 708, 1258]),
    },
    KnownSet {
        name: "recorded-braided-50",
        cable: "braided",
        length_m: 0.50,
        diameter_m: 0.0058,
        folder: None,
        sizes: Some([3674, 1042, 1420]),
    },
];

/// What installing the recordings can fail on; each names the file, folder or address.
#[derive(Debug, thiserror::Error)]
pub enum RecordedError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("GET {url}: {message}")]
    Http { url: String, message: String },
    #[error(
        "GET {url}: the download broke off after {bytes} bytes ({message}); run the same command again to resume from there"
    )]
    Interrupted {
        url: String,
        bytes: u64,
        message: String,
    },
    #[error("{}: not a zip archive ({message})", path.display())]
    Zip { path: PathBuf, message: String },
    #[error("{}: no folder holding train.tsv, val.tsv and test.tsv", path.display())]
    NoSets { path: PathBuf },
    #[error(
        "{source_name}: folder {folder:?} (train {}, val {}, test {} samples) is not one of the paper's sets: its name is not one the authors' code reads and its sizes are not those of solar 50 or braided 50",
        sizes[0], sizes[1], sizes[2]
    )]
    Unknown {
        source_name: String,
        folder: String,
        sizes: [usize; 3],
    },
    #[error("{source_name}: folder {folder:?} is {first} and so is folder {other:?}")]
    Twice {
        source_name: String,
        folder: String,
        other: String,
        first: &'static str,
    },
    #[error("{source_name}: {message}")]
    BadRow {
        source_name: String,
        message: String,
    },
    #[error("--only {0}: not a set of the paper's archive (they are {1})")]
    NotASet(String, String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RecordedError + '_ {
    move |source| RecordedError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Identifies a set by its folder name, else by its split sizes.
pub fn identify(folder: &str, sizes: [usize; 3]) -> Option<&'static KnownSet> {
    let base = folder.rsplit('/').next().unwrap_or(folder);
    KNOWN_SETS
        .iter()
        .find(|k| k.folder == Some(base))
        .or_else(|| KNOWN_SETS.iter().find(|k| k.sizes == Some(sizes)))
}

/// The SHA-256 of a file, hex.
pub fn file_sha256(path: &Path) -> Result<String, RecordedError> {
    crate::provenance::file_sha256(path).map_err(io(path))
}

/// Downloads `url` to `dest`, continuing a `dest.part` left by an earlier run with a range
/// request. `progress(done, total)` is called as bytes arrive. Nothing is written when the
/// server refuses the request.
pub fn download(
    url: &str,
    dest: &Path,
    progress: &mut dyn FnMut(u64, Option<u64>),
) -> Result<(), RecordedError> {
    let part = PathBuf::from(format!("{}.part", dest.display()));
    let have = std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0);
    // The usual proxy variables (ALL_PROXY, HTTPS_PROXY, HTTP_PROXY, NO_PROXY) are read by the
    // default configuration.
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let mut req = agent.get(url);
    if have > 0 {
        req = req.header("Range", format!("bytes={have}-"));
    }
    let http = |message: String| RecordedError::Http {
        url: url.to_string(),
        message,
    };
    let mut resp = req.call().map_err(|e| http(e.to_string()))?;
    let status = resp.status().as_u16();
    let length: Option<u64> = resp
        .headers()
        .get("content-length")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse().ok());
    let (append, start) = match status {
        206 => (true, have),
        200 => (false, 0),
        // The part file already holds the whole archive.
        416 if have > 0 => {
            std::fs::rename(&part, dest).map_err(io(dest))?;
            return Ok(());
        }
        s => {
            return Err(http(format!(
                "HTTP {s}, expected 200 (nothing was written)"
            )));
        }
    };
    if let Some(dir) = dest.parent() {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(&part)
        .map_err(io(&part))?;
    let total = length.map(|l| l + start);
    let mut done = start;
    progress(done, total);
    let mut reader = resp.body_mut().as_reader();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = match reader.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) => {
                file.flush().map_err(io(&part))?;
                return Err(RecordedError::Interrupted {
                    url: url.to_string(),
                    bytes: done,
                    message: e.to_string(),
                });
            }
        };
        file.write_all(&buf[..n]).map_err(io(&part))?;
        done += n as u64;
        progress(done, total);
    }
    file.sync_all().map_err(io(&part))?;
    if let Some(t) = total.filter(|t| done < *t) {
        return Err(RecordedError::Interrupted {
            url: url.to_string(),
            bytes: done,
            message: format!("{t} bytes expected"),
        });
    }
    std::fs::rename(&part, dest).map_err(io(dest))?;
    Ok(())
}

/// Unpacks a zip archive into `into`.
fn unzip(archive: &Path, into: &Path) -> Result<(), RecordedError> {
    let f = std::fs::File::open(archive).map_err(io(archive))?;
    let zip_err = |e: zip::result::ZipError| RecordedError::Zip {
        path: archive.to_path_buf(),
        message: e.to_string(),
    };
    let mut z = zip::ZipArchive::new(f).map_err(zip_err)?;
    z.extract(into).map_err(zip_err)
}

/// Every folder under `root` that holds the three split files, with its path relative to
/// `root` ('/'-separated), sorted.
fn find_sets(root: &Path) -> Vec<(PathBuf, String)> {
    fn walk(d: &Path, root: &Path, out: &mut Vec<(PathBuf, String)>) {
        if Split::ALL.iter().all(|s| d.join(s.file_name()).is_file()) {
            let rel = d
                .strip_prefix(root)
                .map(|r| r.to_string_lossy().replace('\\', "/"))
                .unwrap_or_default();
            out.push((d.to_path_buf(), rel));
        }
        let Ok(rd) = std::fs::read_dir(d) else {
            return;
        };
        let mut subs: Vec<PathBuf> = rd
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        subs.sort();
        for s in subs {
            walk(&s, root, out);
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out
}

/// Lines of a file (its samples: one a line, blank lines aside), read in blocks: a split of
/// the real two-wire 50 set is about 400 MB.
fn count_lines(path: &Path) -> Result<usize, RecordedError> {
    let mut f = std::fs::File::open(path).map_err(io(path))?;
    let mut buf = vec![0u8; 1 << 20];
    let (mut lines, mut content) = (0usize, false);
    loop {
        let n = f.read(&mut buf).map_err(io(path))?;
        if n == 0 {
            break;
        }
        for &b in &buf[..n] {
            if b == b'\n' {
                lines += usize::from(content);
                content = false;
            } else if !b.is_ascii_whitespace() {
                content = true;
            }
        }
    }
    Ok(lines + usize::from(content))
}

/// Where the sets came from.
#[derive(Debug, Clone)]
pub enum Source {
    /// Downloaded from this address into this archive, whose SHA-256 is known.
    Download {
        url: String,
        archive: PathBuf,
        sha256: String,
    },
    /// A zip archive copied by hand.
    Archive(PathBuf),
    /// A folder (an unpacked archive, or sets copied by hand).
    Folder(PathBuf),
}

/// What happened to each set.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    Installed,
    Replaced,
    AlreadyThere,
}

/// One set of the archive and what was done with it.
#[derive(Debug, Clone)]
pub struct InstalledSet {
    pub name: &'static str,
    pub folder: String,
    pub sizes: [usize; 3],
    pub dir: PathBuf,
    pub outcome: Outcome,
}

/// What an install did: the archive's SHA-256 (none for a folder) and each set.
#[derive(Debug, Clone)]
pub struct Installed {
    pub archive_sha256: Option<String>,
    pub sets: Vec<InstalledSet>,
}

/// Refuses a name in `--only` that is not one of the archive's sets.
fn check_only(only: &[String]) -> Result<(), RecordedError> {
    for o in only {
        if !KNOWN_SETS.iter().any(|k| k.name == o) {
            let names: Vec<&str> = KNOWN_SETS.iter().map(|k| k.name).collect();
            return Err(RecordedError::NotASet(o.clone(), names.join(", ")));
        }
    }
    Ok(())
}

/// Unpacks (or reads) `source`, identifies and checks every set in it, and installs those
/// named in `only` (all when empty) under `datasets`. A set already there is left as it is
/// unless `force`.
pub fn install(
    source: &Source,
    datasets: &Path,
    only: &[String],
    force: bool,
) -> Result<Installed, RecordedError> {
    check_only(only)?;
    std::fs::create_dir_all(datasets).map_err(io(datasets))?;
    // Beside the datasets folder (so on its file system, for the renames), not in it: nothing
    // appears there until it is whole and checked.
    let staging = datasets.with_file_name(format!(".recorded-staging-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&staging);
    std::fs::create_dir_all(&staging).map_err(io(&staging))?;
    let result = install_staged(source, datasets, &staging, only, force);
    let _ = std::fs::remove_dir_all(&staging);
    result
}

fn install_staged(
    source: &Source,
    datasets: &Path,
    staging: &Path,
    only: &[String],
    force: bool,
) -> Result<Installed, RecordedError> {
    let unpacked = staging.join("unpacked");
    let (root, source_name, archive, url, archive_sha256) = match source {
        Source::Download {
            url,
            archive,
            sha256,
        } => {
            unzip(archive, &unpacked)?;
            let name = archive.display().to_string();
            (
                unpacked,
                name,
                Some(archive),
                Some(url.clone()),
                Some(sha256.clone()),
            )
        }
        Source::Archive(a) => {
            unzip(a, &unpacked)?;
            let sha = file_sha256(a)?;
            (unpacked, a.display().to_string(), Some(a), None, Some(sha))
        }
        Source::Folder(d) => (d.clone(), d.display().to_string(), None, None, None),
    };
    let found = find_sets(&root);
    if found.is_empty() {
        return Err(RecordedError::NoSets {
            path: PathBuf::from(&source_name),
        });
    }
    // Identify every set before touching any.
    let mut ids: Vec<(&'static KnownSet, PathBuf, String, [usize; 3])> = Vec::new();
    for (dir, rel) in found {
        let mut sizes = [0; 3];
        for (i, s) in Split::ALL.iter().enumerate() {
            sizes[i] = count_lines(&dir.join(s.file_name()))?;
        }
        let Some(k) = identify(&rel, sizes) else {
            return Err(RecordedError::Unknown {
                source_name,
                folder: rel,
                sizes,
            });
        };
        if let Some((_, _, other, _)) = ids.iter().find(|(o, ..)| o.name == k.name) {
            return Err(RecordedError::Twice {
                source_name,
                folder: rel,
                other: other.clone(),
                first: k.name,
            });
        }
        ids.push((k, dir, rel, sizes));
    }
    ids.retain(|(k, ..)| only.is_empty() || only.iter().any(|o| o == k.name));
    // Check and stage each wanted set that is to be (re)installed.
    let mut plan = Vec::new();
    for (k, dir, rel, sizes) in ids {
        let target = datasets.join(k.name);
        if target.exists() && !force {
            plan.push((k, rel, sizes, target, None));
            continue;
        }
        let stage = staging.join("sets").join(k.name);
        std::fs::create_dir_all(&stage).map_err(io(&stage))?;
        for s in Split::ALL {
            let from = dir.join(s.file_name());
            let to = stage.join(s.file_name());
            // A rename within the staging folder, a copy from a folder given by hand.
            if archive.is_some() {
                std::fs::rename(&from, &to).map_err(io(&to))?;
            } else {
                std::fs::copy(&from, &to).map_err(io(&to))?;
            }
        }
        super::check(&stage).map_err(|e| RecordedError::BadRow {
            source_name: source_name.clone(),
            message: e.to_string().replace(&stage.display().to_string(), &rel),
        })?;
        let meta = Meta {
            cable: k.cable.into(),
            length_m: k.length_m,
            diameter_m: k.diameter_m,
            origin: Origin::Recorded,
            generator: None,
            seed: None,
            notes: Some(format!(
                "the paper's real recordings, folder {rel:?} of {source_name}"
            )),
            source: Some(super::folder::RecordedSource {
                url: url.clone(),
                archive_sha256: archive_sha256.clone(),
                folder: rel.clone(),
            }),
        };
        meta.write(&stage).map_err(|e| RecordedError::BadRow {
            source_name: source_name.clone(),
            message: e.to_string(),
        })?;
        plan.push((k, rel, sizes, target, Some(stage)));
    }
    // Every wanted set is whole and checked: move them into place.
    let mut sets = Vec::new();
    for (k, folder, sizes, target, stage) in plan {
        let outcome = match stage {
            None => Outcome::AlreadyThere,
            Some(stage) => {
                let replaced = target.exists();
                if replaced {
                    std::fs::remove_dir_all(&target).map_err(io(&target))?;
                }
                std::fs::rename(&stage, &target).map_err(io(&target))?;
                if replaced {
                    Outcome::Replaced
                } else {
                    Outcome::Installed
                }
            }
        };
        sets.push(InstalledSet {
            name: k.name,
            folder,
            sizes,
            dir: target,
            outcome,
        });
    }
    Ok(Installed {
        archive_sha256,
        sets,
    })
}

/// What `dlo dataset fetch paper` did: whether the archive was already downloaded, and the
/// install.
#[derive(Debug, Clone)]
pub struct Fetched {
    pub url: String,
    pub archive: PathBuf,
    pub already_downloaded: bool,
    pub installed: Installed,
}

/// Downloads the authors' archive into `runs/downloads/paper-data.zip` (continuing a broken
/// download; `force` downloads it again), records its SHA-256 beside it, and installs its sets
/// under `runs/datasets/` ([`install`]). `progress(done, total)` follows the download.
pub fn fetch_paper(
    runs: &Path,
    only: &[String],
    force: bool,
    progress: &mut dyn FnMut(u64, Option<u64>),
) -> Result<Fetched, RecordedError> {
    // Before any download: a misspelt name should not cost the archive's gigabytes.
    check_only(only)?;
    let url = paper_data_url();
    let downloads = runs.join("downloads");
    let archive = downloads.join("paper-data.zip");
    if force && archive.exists() {
        std::fs::remove_file(&archive).map_err(io(&archive))?;
    }
    let already_downloaded = archive.exists();
    if !already_downloaded {
        download(&url, &archive, progress)?;
    }
    let sha = file_sha256(&archive)?;
    let record = downloads.join("paper-data.zip.sha256");
    crate::fsutil::write_atomic_bytes(&record, format!("{sha}  paper-data.zip\n").as_bytes())
        .map_err(io(&record))?;
    let installed = install(
        &Source::Download {
            url: url.clone(),
            archive: archive.clone(),
            sha256: sha,
        },
        &super::registry::datasets_dir(runs),
        only,
        force,
    )?;
    Ok(Fetched {
        url,
        archive,
        already_downloaded,
        installed,
    })
}

/// One line per set: what was done with it.
pub fn summary(i: &Installed) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(h) = &i.archive_sha256 {
        out.push(format!("archive SHA-256 {h}"));
    }
    for s in &i.sets {
        let what = match s.outcome {
            Outcome::Installed => "installed",
            Outcome::Replaced => "replaced",
            Outcome::AlreadyThere => "already there (--force replaces it)",
        };
        out.push(format!(
            "{:<22} {what}: {} (from {:?}; train {}, val {}, test {})",
            s.name,
            s.dir.display(),
            s.folder,
            s.sizes[0],
            s.sizes[1],
            s.sizes[2]
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_are_told_apart_by_name_then_by_size() {
        let n = |f: &str, s: [usize; 3]| identify(f, s).map(|k| k.name);
        assert_eq!(
            n("data/06_09_final_off3cm_45cm", [1, 1, 1]),
            Some("recorded-two-wire-45")
        );
        assert_eq!(
            n("x/06_09_final_off3cm_p2", [3674, 1042, 1420]),
            Some("recorded-braided-50")
        );
        assert_eq!(
            n("06_09_final_off3cm_p3", [3378, 708, 1258]),
            Some("recorded-solar-50")
        );
        assert_eq!(n("06_09_final_off3cm_p3", [3378, 708, 1257]), None);
    }
}
