//! What a user of `cargo`, `git` or `kubectl` expects of a command line: `--version` with the
//! commit, shell completions and a manual page from the command tree, `--json` where a command
//! prints results, and the committed results pages generated from the committed results.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dlo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .args(args)
        .output()
        .expect("run dlo")
}

fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn json(o: Output) -> serde_json::Value {
    let text = ok(o);
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn version_names_the_commit_and_the_tree() {
    let v = ok(dlo(&["--version"]));
    assert!(
        v.starts_with(&format!("dlo {} (commit ", env!("CARGO_PKG_VERSION"))),
        "{v}"
    );
    assert!(v.contains(" tree)"), "{v}");
    let head = Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(repo())
        .output();
    if let Some(h) = head.ok().filter(|h| h.status.success()) {
        let head = String::from_utf8_lossy(&h.stdout).trim().to_string();
        assert!(v.contains(&head), "{v} does not name HEAD {head}");
    }
}

#[test]
fn completions_are_valid_shell_and_the_manual_page_renders() {
    let dir = tempfile::tempdir().unwrap();
    let bash = dir.path().join("dlo.bash");
    let text = ok(dlo(&["completions", "bash"]));
    assert!(
        text.contains("dlo") && text.contains("--dataset"),
        "bash completion"
    );
    std::fs::write(&bash, &text).unwrap();
    let n = Command::new("bash").arg("-n").arg(&bash).output().unwrap();
    assert!(
        n.status.success(),
        "bash -n: {}",
        String::from_utf8_lossy(&n.stderr)
    );
    for shell in ["zsh", "fish"] {
        let t = ok(dlo(&["completions", shell]));
        assert!(
            t.contains("dlo") && t.contains("dataset"),
            "{shell} completion"
        );
    }
    let page = dir.path().join("dlo.1");
    std::fs::write(&page, ok(dlo(&["man"]))).unwrap();
    let man = Command::new("man")
        .arg("-l")
        .arg(&page)
        .env("MANPAGER", "cat")
        .env("MANWIDTH", "100")
        .output()
        .expect("man (scripts/test installs man-db)");
    let rendered = String::from_utf8_lossy(&man.stdout);
    assert!(
        man.status.success(),
        "man -l: {}",
        String::from_utf8_lossy(&man.stderr)
    );
    assert!(
        rendered.contains("dlo") && rendered.contains("SUBCOMMANDS"),
        "{rendered}"
    );
    // A page per command.
    let pages = dir.path().join("man");
    ok(dlo(&["man", "--out", pages.to_str().unwrap()]));
    for p in ["dlo.1", "dlo-train.1", "dlo-dataset-check.1"] {
        assert!(pages.join(p).is_file(), "{p}");
    }
}

#[test]
fn dataset_commands_print_json_and_take_dash_dash_dataset() {
    let ds = common::tiny_dataset();
    let d = ds.dir.to_str().unwrap();
    let runs = tempfile::tempdir().unwrap();
    let r = runs.path().to_str().unwrap();
    let check = json(dlo(&[
        "--runs",
        r,
        "dataset",
        "check",
        "--dataset",
        d,
        "--json",
    ]));
    assert_eq!(check["ok"], true);
    assert_eq!(check["samples"]["train"], ds.train.len());
    assert_eq!(check["samples"]["test"], ds.test.len());
    // The positional form names the same set.
    let positional = json(dlo(&["--runs", r, "dataset", "check", d, "--json"]));
    assert_eq!(positional, check);
    let list = json(dlo(&["--runs", r, "dataset", "list", d, "--json"]));
    let rows = list.as_array().unwrap();
    assert_eq!(rows.len(), 1, "{list}");
    assert_eq!(rows[0]["train"], ds.train.len());
    assert_eq!(rows[0]["cable"], "two-wire");
    let info = json(dlo(&[
        "--runs",
        r,
        "dataset",
        "info",
        "--dataset",
        d,
        "--json",
    ]));
    assert!(info.is_object());
}

#[test]
fn metric_and_benchmarks_print_json() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.txt"), dir.path().join("b.txt"));
    std::fs::write(&a, "0 0 0\n1 0 0\n").unwrap();
    std::fs::write(&b, "0 0 0.5\n1 0 0.5\n").unwrap();
    let l3 = json(dlo(&[
        "metric",
        "l3",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--json",
    ]));
    let plain: f64 = ok(dlo(&[
        "metric",
        "l3",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
    ]))
    .trim()
    .parse()
    .unwrap();
    assert!((l3["l3_m"].as_f64().unwrap() - plain).abs() < 1e-9, "{l3}");
    assert_eq!(l3["points"], 2);

    let io = json(dlo(&["bench", "io", "--megabytes", "0.5", "--json"]));
    assert_eq!(io["bench"], "io");
    assert!(io["read_s"].as_f64().unwrap() > 0.0 && io["cpu"].is_string());
    let sim = json(dlo(&["bench", "sim", "--solves", "3", "--json"]));
    assert!(sim["median_ms"].as_f64().unwrap() > 0.0);
    let train = json(dlo(&["bench", "train", "--steps", "2", "--json"]));
    assert_eq!(train["model"], "MLP");
    assert!(
        train["runs"][0]["samples_per_s"].as_f64().unwrap() > 0.0,
        "{train}"
    );
    let infer = json(dlo(&["bench", "infer", "--model", "mlp", "--json"]));
    let rows = infer["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "batches 1, 16, 128, 512: {infer}");
    assert!(rows.iter().all(|r| r["fast_ms"].as_f64().unwrap() > 0.0));
    let plan = json(dlo(&["bench", "plan", "--plans", "3", "--json"]));
    assert!(plan["median_ms"].as_f64().unwrap() > 0.0, "{plan}");
}

#[test]
fn train_prints_its_summary_as_json_and_records_provenance() {
    let ds = common::tiny_dataset();
    let runs = tempfile::tempdir().unwrap();
    let out = runs.path().join("ckpt");
    let v = json(dlo(&[
        "--runs",
        runs.path().to_str().unwrap(),
        "train",
        "--dataset",
        ds.dir.to_str().unwrap(),
        "--model",
        "mlp",
        "--epochs",
        "1",
        "--no-rrd",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(v["epochs"], 1);
    assert!(v["val_median_rel"].as_f64().unwrap() > 0.0, "{v}");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let p = &m["provenance"];
    assert_eq!(
        p["dataset_sha256"],
        dlo::provenance::dataset_sha256(&ds.dir).unwrap()
    );
    assert_eq!(p["git_commit"], dlo::provenance::commit());
    assert!(p["cpu"].as_str().is_some_and(|c| !c.is_empty()));
    assert!(
        p["product_path"].as_str().unwrap().contains("f32 products"),
        "{p}"
    );
    assert_eq!(p["threads"], 2);
    // A manifest from before provenance was recorded still loads.
    let mut old = m.clone();
    old.as_object_mut().unwrap().remove("provenance");
    std::fs::write(
        out.join("manifest.json"),
        serde_json::to_string_pretty(&old).unwrap(),
    )
    .unwrap();
    let (_, loaded) = dlo::train::checkpoint::load(&out).unwrap();
    assert!(loaded.provenance.is_none());
}

/// Copies what `dlo docs results` reads and writes into a scratch root.
fn scratch_root() -> tempfile::TempDir {
    fn copy(from: &Path, to: &Path) {
        if from.is_dir() {
            std::fs::create_dir_all(to).unwrap();
            for e in std::fs::read_dir(from).unwrap().flatten() {
                copy(&e.path(), &to.join(e.file_name()));
            }
        } else {
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(from, to).unwrap();
        }
    }
    let d = tempfile::tempdir().unwrap();
    for p in ["README.md", "docs/results.md", "experiments/measured"] {
        copy(&repo().join(p), &d.path().join(p));
    }
    d
}

#[test]
fn the_committed_results_pages_are_what_the_results_generate() {
    let root = repo();
    let o = dlo(&[
        "docs",
        "results",
        "--check",
        "--root",
        root.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_number_edited_by_hand_fails_the_check() {
    // In the page: the MLP's zero-motion baseline as the results give it, changed.
    let d = scratch_root();
    let page = d.path().join("docs/results.md");
    let text = std::fs::read_to_string(&page).unwrap();
    let edited = text.replacen("17.36", "17.35", 1);
    assert_ne!(text, edited, "the page shows 17.36");
    std::fs::write(&page, edited).unwrap();
    let root = d.path().to_str().unwrap();
    let o = dlo(&["docs", "results", "--check", "--root", root]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("docs/results.md:") && err.contains("differs"),
        "{err}"
    );
    // Generating again mends it, and the check then passes.
    ok(dlo(&["docs", "results", "--root", root]));
    ok(dlo(&["docs", "results", "--check", "--root", root]));
    assert_eq!(std::fs::read_to_string(&page).unwrap(), text);

    // In the results: a committed number changed, and the README's glance table is stale.
    let csv = d
        .path()
        .join("experiments/measured/baseline-mlp-jacmlp/results.csv");
    let t = std::fs::read_to_string(&csv).unwrap();
    std::fs::write(&csv, t.replacen("0.173402", "0.163402", 1)).unwrap();
    let o = dlo(&["docs", "results", "--check", "--root", root]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("README.md:") && err.contains("docs/results.md:"),
        "{err}"
    );
}

/// Every example in docs/sweeps.md is a spec the workbench accepts, with cells.
#[test]
fn the_sweep_examples_in_the_docs_parse() {
    let page = std::fs::read_to_string(repo().join("docs/sweeps.md")).unwrap();
    let mut n = 0;
    for block in page.split("```toml\n").skip(1) {
        let body = block.split("```").next().unwrap();
        let spec = dlo::experiment::spec::ExperimentSpec::parse(body)
            .unwrap_or_else(|e| panic!("{e}:\n{body}"));
        assert!(!spec.cells().is_empty(), "{body}");
        n += 1;
    }
    assert_eq!(n, 6, "one example per kind, and sim-to-real");
}
