//! The paper's real recordings, without internet: an archive in the authors' layout (their
//! folder names one level down in the zip; solar and braided at the paper's sizes, told apart
//! by them; the two-wire sets smaller) served from a loopback HTTP server that the test starts,
//! `DLO_PAPER_DATA_URL` pointing at it. `dlo dataset fetch paper` installs every set, resumes a
//! download the server broke off, refuses a 404, a corrupt zip, a bad row and a folder it
//! cannot identify with nothing installed; `dlo dataset import` does the same from a copy.
//! `dlo dataset compare` moves each statistic the right way on generated sets.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

fn dlo(runs: &Path, url: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .arg("--runs")
        .arg(runs)
        .args(args)
        .env("DLO_PAPER_DATA_URL", url)
        .env_remove("ALL_PROXY")
        .env_remove("HTTPS_PROXY")
        .env_remove("HTTP_PROXY")
        .env_remove("https_proxy")
        .env_remove("http_proxy")
        .env_remove("all_proxy")
        .output()
        .expect("run dlo")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// One valid row of the paper's format (a synthetic sample, as numpy writes it).
fn row() -> &'static str {
    static ROW: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    ROW.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.tsv");
        dlo::dataset::tsv::write_split(&p, &common::synthetic_samples(1, 3)).unwrap();
        std::fs::read_to_string(&p).unwrap()
    })
}

/// A split of `n` rows (the same valid row repeated).
fn split(n: usize) -> String {
    row().repeat(n)
}

/// An archive in the authors' layout: `prepared_datasets/<folder>/{train,val,test}.tsv`.
fn archive(sets: &[(&str, [usize; 3])], bad_row: Option<&str>) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (folder, sizes) in sets {
        for (f, n) in ["train.tsv", "val.tsv", "test.tsv"].iter().zip(sizes) {
            z.start_file(format!("prepared_datasets/{folder}/{f}"), opts)
                .unwrap();
            let mut body = split(*n);
            if bad_row == Some(folder) && *f == "val.tsv" {
                // A row of 425 columns on line 3.
                let mut lines: Vec<String> = body.lines().map(str::to_string).collect();
                let cut = lines[2].rfind('\t').unwrap();
                lines[2].truncate(cut);
                body = lines.join("\n") + "\n";
            }
            z.write_all(body.as_bytes()).unwrap();
        }
    }
    z.finish().unwrap().into_inner()
}

/// The paper's sets: the two-wire ones small (identified by name), solar and braided at the
/// sizes that identify them.
fn paper_sets() -> Vec<(&'static str, [usize; 3])> {
    vec![
        ("06_09_final_off3cm_50cm", [30, 8, 6]),
        ("06_09_final_off3cm_45cm", [12, 4, 4]),
        ("06_09_final_off3cm_40cm", [10, 4, 4]),
        ("04_17_final_off3cm_55cm", [10, 3, 3]),
        ("06_09_final_off3cm_p2", [3378, 708, 1258]),
        ("06_09_final_off3cm_p3", [3674, 1042, 1420]),
    ]
}

#[derive(Clone, Copy)]
enum Mode {
    /// Serve the archive (ranges honoured).
    Serve,
    /// The first request gets half the body, then the connection drops; later ones are served.
    DropFirst,
    /// 404 for everything.
    NotFound,
}

/// A loopback HTTP server for `body` on an ephemeral port; returns its URL and the count of
/// requests that asked for a range.
fn serve(body: Vec<u8>, mode: Mode) -> (String, Arc<AtomicUsize>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!(
        "http://127.0.0.1:{}/download",
        l.local_addr().unwrap().port()
    );
    let ranges = Arc::new(AtomicUsize::new(0));
    let r = ranges.clone();
    std::thread::spawn(move || {
        for (n, stream) in l.incoming().enumerate() {
            let Ok(mut s) = stream else { continue };
            let mut reader = BufReader::new(s.try_clone().unwrap());
            let mut start = 0usize;
            loop {
                let mut line = String::new();
                if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
                    break;
                }
                let lower = line.to_ascii_lowercase();
                if let Some(v) = lower.strip_prefix("range: bytes=") {
                    start = v.trim().trim_end_matches('-').parse().unwrap_or(0);
                    r.fetch_add(1, Ordering::SeqCst);
                }
            }
            match mode {
                Mode::NotFound => {
                    let _ = s.write_all(
                        b"HTTP/1.1 404 Not Found\r\nContent-Length: 9\r\nConnection: close\r\n\r\nnot found",
                    );
                }
                _ => {
                    let rest = &body[start.min(body.len())..];
                    let head = if start > 0 {
                        format!(
                            "HTTP/1.1 206 Partial Content\r\nContent-Length: {}\r\nContent-Range: bytes {start}-{}/{}\r\nConnection: close\r\n\r\n",
                            rest.len(),
                            body.len() - 1,
                            body.len()
                        )
                    } else {
                        format!(
                            "HTTP/1.1 200 OK\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                            rest.len()
                        )
                    };
                    let _ = s.write_all(head.as_bytes());
                    if matches!(mode, Mode::DropFirst) && n == 0 {
                        let _ = s.write_all(&rest[..rest.len() / 2]);
                        let _ = s.flush();
                        let _ = s.shutdown(std::net::Shutdown::Both);
                        continue;
                    }
                    let _ = s.write_all(rest);
                }
            }
        }
    });
    (url, ranges)
}

fn installed(runs: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(runs.join("datasets"))
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn sha256(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

const ALL: [&str; 6] = [
    "recorded-braided-50",
    "recorded-solar-50",
    "recorded-two-wire-40",
    "recorded-two-wire-45",
    "recorded-two-wire-50",
    "recorded-two-wire-55",
];

#[test]
fn fetch_installs_every_set_and_a_second_run_says_what_is_there() {
    let zip = archive(&paper_sets(), None);
    let hash = sha256(&zip);
    let (url, _) = serve(zip, Mode::Serve);
    let d = tempfile::tempdir().unwrap();
    let runs = d.path().join("runs");
    let o = dlo(&runs, &url, &["dataset", "fetch", "paper", "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains(&format!("archive SHA-256 {hash}")),
        "{}",
        text(&o)
    );
    assert_eq!(installed(&runs), ALL);
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(runs.join("datasets/recorded-solar-50/meta.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["origin"], "recorded");
    assert_eq!(meta["cable"], "solar");
    assert_eq!(meta["length_m"], 0.5);
    assert_eq!(meta["source"]["url"], url.as_str());
    assert_eq!(meta["source"]["archive_sha256"], hash.as_str());
    // Solar's sizes are in folder _p2 of this archive: identified by them.
    assert_eq!(
        meta["source"]["folder"],
        "prepared_datasets/06_09_final_off3cm_p2"
    );
    let braided = runs.join("datasets/recorded-braided-50");
    assert_eq!(
        std::fs::read_to_string(braided.join("val.tsv"))
            .unwrap()
            .lines()
            .count(),
        1042
    );
    let m45: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(runs.join("datasets/recorded-two-wire-45/meta.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(m45["length_m"], 0.45);
    // Checked sets that the workbench reads.
    let c = dlo(&runs, &url, &["dataset", "check", "recorded-two-wire-45"]);
    assert!(c.status.success(), "{}", text(&c));
    // A second run downloads nothing and says what is there; --force replaces.
    let o = dlo(&runs, &url, &["dataset", "fetch", "paper", "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("already downloaded") && t.matches("already there").count() == 6,
        "{t}"
    );
    let o = dlo(
        &runs,
        &url,
        &[
            "dataset",
            "fetch",
            "paper",
            "--quiet",
            "--force",
            "--only",
            "recorded-two-wire-40",
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("recorded-two-wire-40") && text(&o).contains("replaced"));
    assert!(!text(&o).contains("recorded-solar-50"));
    // Nothing is left of the staging folders.
    assert_eq!(installed(&runs), ALL);
}

#[test]
fn a_broken_download_resumes_with_a_range_request() {
    let zip = archive(&paper_sets(), None);
    let hash = sha256(&zip);
    let (url, ranges) = serve(zip, Mode::DropFirst);
    let d = tempfile::tempdir().unwrap();
    let runs = d.path().join("runs");
    let o = dlo(&runs, &url, &["dataset", "fetch", "paper", "--quiet"]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("broke off") && text(&o).contains("resume"),
        "{}",
        text(&o)
    );
    assert!(runs.join("downloads/paper-data.zip.part").is_file());
    assert!(
        installed(&runs).is_empty(),
        "nothing installed: {:?}",
        installed(&runs)
    );
    let o = dlo(&runs, &url, &["dataset", "fetch", "paper", "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        ranges.load(Ordering::SeqCst),
        1,
        "the second run asked for the rest"
    );
    assert!(
        text(&o).contains(&format!("archive SHA-256 {hash}")),
        "{}",
        text(&o)
    );
    assert_eq!(
        std::fs::read_to_string(runs.join("downloads/paper-data.zip.sha256")).unwrap(),
        format!("{hash}  paper-data.zip\n")
    );
    assert_eq!(installed(&runs), ALL);
}

#[test]
fn a_404_is_a_clear_error_with_nothing_written() {
    let (url, _) = serve(Vec::new(), Mode::NotFound);
    let d = tempfile::tempdir().unwrap();
    let runs = d.path().join("runs");
    let o = dlo(&runs, &url, &["dataset", "fetch", "paper", "--quiet"]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains(&url) && t.contains("HTTP 404"), "{t}");
    assert!(!runs.join("downloads/paper-data.zip.part").exists());
    assert!(!runs.join("downloads/paper-data.zip").exists());
    assert!(installed(&runs).is_empty());
}

#[test]
fn a_corrupt_zip_is_refused() {
    let mut zip = archive(&paper_sets()[..2], None);
    zip.truncate(zip.len() / 2);
    let (url, _) = serve(zip, Mode::Serve);
    let d = tempfile::tempdir().unwrap();
    let runs = d.path().join("runs");
    let o = dlo(&runs, &url, &["dataset", "fetch", "paper", "--quiet"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("not a zip archive"), "{}", text(&o));
    assert!(installed(&runs).is_empty(), "{:?}", installed(&runs));
}

#[test]
fn a_row_of_425_columns_names_its_file_and_line_and_installs_nothing() {
    let zip = archive(&paper_sets(), Some("06_09_final_off3cm_45cm"));
    let (url, _) = serve(zip, Mode::Serve);
    let d = tempfile::tempdir().unwrap();
    let runs = d.path().join("runs");
    let o = dlo(&runs, &url, &["dataset", "fetch", "paper", "--quiet"]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("prepared_datasets/06_09_final_off3cm_45cm/val.tsv:3")
            && t.contains("expected 426 columns, found 425"),
        "{t}"
    );
    assert!(installed(&runs).is_empty(), "{:?}", installed(&runs));
}

#[test]
fn a_folder_of_unknown_sizes_is_refused_and_named() {
    let mut sets = paper_sets();
    sets.push(("06_09_final_off3cm_p4", [11, 5, 7]));
    let zip = archive(&sets, None);
    let d = tempfile::tempdir().unwrap();
    let runs = d.path().join("runs");
    let path = d.path().join("copy.zip");
    std::fs::write(&path, zip).unwrap();
    // From a copy, with `import`: the same checks.
    let o = dlo(&runs, "", &["dataset", "import", path.to_str().unwrap()]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("\"prepared_datasets/06_09_final_off3cm_p4\"")
            && t.contains("train 11, val 5, test 7"),
        "{t}"
    );
    assert!(installed(&runs).is_empty(), "{:?}", installed(&runs));
}

#[test]
fn import_takes_an_unpacked_folder() {
    let zip = archive(&paper_sets()[..2], None);
    let d = tempfile::tempdir().unwrap();
    let unpacked = d.path().join("data");
    zip::ZipArchive::new(std::io::Cursor::new(zip))
        .unwrap()
        .extract(&unpacked)
        .unwrap();
    let runs = d.path().join("runs");
    let o = dlo(
        &runs,
        "",
        &["dataset", "import", unpacked.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        installed(&runs),
        ["recorded-two-wire-45", "recorded-two-wire-50"]
    );
    // The folder given is left as it was.
    assert!(
        unpacked
            .join("prepared_datasets/06_09_final_off3cm_50cm/train.tsv")
            .is_file()
    );
}

/// A small generated set: `len` m of two-wire cable, `train` training samples.
fn generated(dir: &Path, length: f64, train: usize) -> PathBuf {
    let mut overrides = std::collections::BTreeMap::new();
    overrides.insert("length".to_string(), length);
    let mut spec = dlo::sim::generate::GeneratorSpec::new(
        dlo::sim::preset("two-wire-50").unwrap(),
        overrides,
        1.0,
        4,
    )
    .unwrap();
    spec.split_sizes = [train, 96, 96];
    spec.moves.moves_per_sequence = 8;
    dlo::sim::generate::generate(
        &spec,
        &dlo::robot::Rig::builtin(),
        dir,
        2,
        true,
        &dlo::progress::Reporter::silent(),
    )
    .expect("generated");
    dir.to_path_buf()
}

#[test]
fn compare_moves_each_statistic_the_right_way() {
    let d = tempfile::tempdir().unwrap();
    let few = generated(&d.path().join("few"), 0.5, 112);
    let many = generated(&d.path().join("many"), 0.5, 896);
    let short = generated(&d.path().join("short"), 0.4, 896);
    let runs = d.path().join("runs");
    let cmp = |a: &Path, b: &Path| -> serde_json::Value {
        let o = dlo(
            &runs,
            "",
            &[
                "dataset",
                "compare",
                a.to_str().unwrap(),
                b.to_str().unwrap(),
                "--json",
            ],
        );
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let med = |v: &serde_json::Value, split: usize, side: usize, key: &str| -> f64 {
        v["splits"][split][side][key]["q"][2].as_f64().unwrap()
    };
    // More training sequences: more sequences recovered, and every held-out state closer to
    // one it was trained on.
    let v = cmp(&few, &many);
    let seqs = |side: usize| v["splits"][0][side]["sequences"].as_u64().unwrap();
    assert!(seqs(1) > 3 * seqs(0), "{v}");
    for split in [1, 2] {
        assert!(
            med(&v, split, 1, "coverage_cm") < med(&v, split, 0, "coverage_cm"),
            "split {split}: coverage does not improve with more sequences"
        );
        assert!(
            v["splits"][split][0]["coverage_cm"]["q"][0]
                .as_f64()
                .unwrap()
                > 0.0
        );
    }
    assert!(
        v["splits"][0][0]["coverage_cm"].is_null(),
        "no coverage for train"
    );
    // A shorter cable (the same moves, from the same seed): shorter, and sagging less, over
    // the training split's states.
    let v = cmp(&many, &short);
    assert!((v["length_m"][0].as_f64().unwrap() - 0.5).abs() < 1e-9);
    assert!((v["length_m"][1].as_f64().unwrap() - 0.4).abs() < 1e-9);
    assert!(med(&v, 0, 1, "cable_length_m") < med(&v, 0, 0, "cable_length_m"));
    assert!(med(&v, 0, 1, "sag_cm") < med(&v, 0, 0, "sag_cm"), "{v}");
    // The figure: SVG and PNG.
    let fig = d.path().join("fig");
    let o = dlo(
        &runs,
        "",
        &[
            "dataset",
            "compare",
            few.to_str().unwrap(),
            many.to_str().unwrap(),
            "--figure",
            fig.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("coverage"));
    let svg = std::fs::read_to_string(fig.with_extension("svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("coverage, test"));
    let png = std::fs::read(fig.with_extension("png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
}
